"""Surfaces from solved points: Delaunay meshes (notes 3.1, 3.1.1) and planar faces (3.3).

Winding convention of every face this module outputs: **counter-clockwise as the triangle is
seen from the side its normal points to** (Blender's rule, right-hand normal
``(X2 - X1) x (X3 - X1)``). Faces built from a photo are oriented so that their normal points
towards that photo's camera. In the contract's y-down pixel coordinates such a face has a
*negative* signed area ``(x2 - x1)(y3 - y1) - (y2 - y1)(x3 - x1) < 0`` in the photo: with
``x = X/Z, y = Y/Z`` and the camera looking along +z, a normal with negative camera-z (towards
the camera) is exactly a negative 2D cross product in the image, i.e. the triangle looks
counter-clockwise on screen.
"""

from dataclasses import dataclass

import numpy as np

from .errors import DegenerateInput, InvalidInput, NotEnoughData
from .validation import as_points


# ---------------------------------------------------------------------------------------------
# Delaunay meshes (3.1, 3.1.1)


def signed_area_2d(xy, faces):
    """Twice the signed area ``(F,)`` of each face in 2D (negative = counter-clockwise on a
    y-down screen)."""
    a, b, c = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def face_normals(vertices, faces):
    """Unnormalised right-hand normals ``(F, 3)`` (length = twice the area)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return np.cross(b - a, c - a)


def min_angles_deg(vertices, faces):
    """Smallest interior angle ``(F,)`` in degrees of each triangle (0 for degenerate ones)."""
    p = vertices[faces]  # (F, 3, k)
    angles = []
    for i in range(3):
        u = p[:, (i + 1) % 3] - p[:, i]
        v = p[:, (i + 2) % 3] - p[:, i]
        nu, nv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = np.einsum("ij,ij->i", u, v) / (nu * nv)
        angles.append(np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=1.0), -1.0, 1.0))))
    return np.min(angles, axis=0)


def edge_neighbours(faces):
    """Pairs ``(P, 2)`` of face indices sharing an edge."""
    f = faces.shape[0]
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges.sort(axis=1)
    owner = np.tile(np.arange(f), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    same = (e[1:] == e[:-1]).all(axis=1)
    return np.stack([o[:-1][same], o[1:][same]], axis=1)


def _long_edge_outliers(vertices, faces, ratio):
    """Faces whose longest 3D edge exceeds ``ratio`` times the median longest edge of their
    edge neighbours (faces with no neighbour are kept)."""
    p = vertices[faces]
    longest = np.max(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2), axis=1)
    pairs = edge_neighbours(faces)
    if pairs.size == 0:
        return np.zeros(len(faces), dtype=bool)
    # each face has at most 3 neighbours: pad to 3 with NaN and take a nan-median
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    slot = np.arange(len(both)) - np.searchsorted(both[:, 0], both[:, 0])
    table = np.full((len(faces), 3), np.nan)
    table[both[:, 0], slot] = longest[both[:, 1]]
    has = np.isfinite(table).any(axis=1)
    med = np.full(len(faces), np.inf)
    med[has] = np.nanmedian(table[has], axis=1)
    return longest > ratio * med


def _orient(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _segments_cross(p, q, r, s):
    """Proper crossing of segments pq and rs (touching at an end point does not count)."""
    return _orient(p, q, r) * _orient(p, q, s) < 0 and _orient(r, s, p) * _orient(r, s, q) < 0


def insert_constrained_edges(xy, faces, edges):
    """Force ``edges (E, 2)`` into the triangulation ``faces (F, 3)`` of ``xy (N, 2)`` by flips.

    Sloan's edge insertion (Sloan 1993, "A fast algorithm for generating constrained Delaunay
    triangulations"): the edges crossing a constrained segment are flipped, one convex quad at a
    time, until none crosses it. The result is a triangulation containing every constrained edge
    (same vertices and face count); the Delaunay property is not restored around the inserted
    edges (mathutils' ``delaunay_2d_cdt`` gives the true CDT). Python loops: meant for the few
    hundred points an artist marks. Raises :class:`InvalidInput` when an edge passes through
    another mark or two constrained edges cross.
    """
    func = "delaunay_mesh"
    faces = [list(map(int, f)) for f in faces]
    pts = [tuple(p) for p in np.asarray(xy, dtype=np.float64).tolist()]
    fixed = set()

    def edge_faces():
        m = {}
        for fi, f in enumerate(faces):
            for i in range(3):
                m.setdefault(frozenset((f[i], f[(i + 1) % 3])), []).append(fi)
        return m

    for a, b in np.asarray(edges, dtype=np.int64).reshape(-1, 2).tolist():
        if a == b:
            raise InvalidInput(f"{func}: constrained edge ({a}, {b}) joins a point to itself")
        pa, pb = pts[a], pts[b]
        for c, pc in enumerate(pts):
            if c not in (a, b) and _orient(pa, pb, pc) == 0 and min(pa[0], pb[0]) <= pc[0] <= max(pa[0], pb[0]) \
                    and min(pa[1], pb[1]) <= pc[1] <= max(pa[1], pb[1]):
                raise InvalidInput(f"{func}: constrained edge ({a}, {b}) passes through mark {c}; split it there")
        emap = edge_faces()
        if frozenset((a, b)) in emap:
            fixed.add(frozenset((a, b)))
            continue
        queue = [tuple(e) for e in emap if not (e & {a, b}) and _segments_cross(pa, pb, *(pts[i] for i in e))]
        if any(frozenset(e) in fixed for e in queue):
            raise InvalidInput(f"{func}: constrained edge ({a}, {b}) crosses another constrained edge")
        guard = 50 * (len(queue) + 1) ** 2
        while queue:
            guard -= 1
            if guard < 0:
                raise DegenerateInput(f"{func}: could not insert constrained edge ({a}, {b}); check the marks")
            u, v = queue.pop(0)
            f1, f2 = emap[frozenset((u, v))]
            p = next(i for i in faces[f1] if i not in (u, v))
            q = next(i for i in faces[f2] if i not in (u, v))
            if not _segments_cross(pts[p], pts[q], pts[u], pts[v]):  # quad not strictly convex yet
                queue.append((u, v))
                continue
            faces[f1] = [p, q, u]
            faces[f2] = [q, p, v]
            emap = edge_faces()
            if p not in (a, b) and q not in (a, b) and _segments_cross(pa, pb, pts[p], pts[q]):
                queue.append((p, q))
        fixed.add(frozenset((a, b)))
    return np.array(faces, dtype=np.int64)


def delaunay_mesh(
    marks_xy,
    points_xyz,
    *,
    camera=None,
    min_angle_deg=1.0,
    max_edge_ratio=None,
    constrained_edges=None,
    faces=None,
    select=None,
):
    """Triangulate the marks of one photo (Delaunay in the image, 3.1.1) and lift to 3D (eq. 149).

    ``marks_xy (N, 2)`` pixel marks of the points in the chosen photo, ``points_xyz (N, 3)``
    their solved 3D points (rows matching). Returns ``(faces (F, 3) int, info)``, face indices
    into the input rows, wound counter-clockwise seen from the photo (module docstring), so the
    normals face the camera.

    Options: ``min_angle_deg`` drops triangles whose smallest 3D angle is below it (degenerate:
    tiny area relative to their edge lengths; slivers from nearly collinear points in depth);
    ``max_edge_ratio`` (None = off) drops triangles whose longest 3D edge is more than that many
    times the median longest edge of their neighbours (bridges across depth jumps); ``camera``
    (the photo's :class:`Camera`) additionally drops faces whose 3D normal points away from its
    centre (possible only when the 3D points disagree with the marks, e.g. outliers).

    Constrained edges ``(E, 2)`` (point index pairs the artist drew): SciPy has no constrained
    Delaunay, so they are forced into the Delaunay triangulation by edge flips
    (:func:`insert_constrained_edges`). The add-on may instead triangulate with
    ``mathutils.geometry.delaunay_2d_cdt`` and pass the result as ``faces``; this function then
    applies the same lifting, filtering and orientation, and checks that the constrained edges
    are there (:class:`InvalidInput` otherwise).

    ``select`` (indices into the rows) keeps only those points; faces, constrained edges and
    ``info`` still use the original row indices.

    ``info`` holds ``dropped_degenerate``, ``dropped_long``, ``dropped_backfacing`` (face
    arrays), ``unused_points`` (indices in no kept face, e.g. duplicate marks).
    """
    func = "delaunay_mesh"
    xy = as_points(marks_xy, 2, "marks_xy", func=func)
    X = as_points(points_xyz, 3, "points_xyz", func=func)
    if len(xy) != len(X):
        raise InvalidInput(f"{func}: {len(xy)} marks but {len(X)} points; give one 3D point per mark")
    if select is not None:
        sel = np.unique(np.asarray(select, dtype=np.int64).ravel())
        if sel.size and (sel[0] < 0 or sel[-1] >= len(xy)):
            raise InvalidInput(f"{func}: select indexes points outside 0..{len(xy) - 1}")
        local = np.full(len(xy), -1, dtype=np.int64)
        local[sel] = np.arange(sel.size)

        def to_local(index_array, name):
            arr = np.asarray(index_array, dtype=np.int64)
            if arr.size and (arr.min() < 0 or arr.max() >= len(xy) or (local[arr] < 0).any()):
                raise InvalidInput(f"{func}: {name} use points that are not selected")
            return local[arr]

        sub_faces, sub_info = delaunay_mesh(
            xy[sel], X[sel], camera=camera, min_angle_deg=min_angle_deg, max_edge_ratio=max_edge_ratio,
            constrained_edges=None if constrained_edges is None else to_local(constrained_edges, "constrained_edges"),
            faces=None if faces is None else to_local(faces, "faces"),
        )
        return sel[sub_faces], {k: sel[v] for k, v in sub_info.items()}
    n = len(xy)
    given_faces = faces is not None
    if faces is None:
        if n < 3:
            raise NotEnoughData(f"{func} needs 3 marked points, got {n}")
        from scipy.spatial import Delaunay, QhullError

        try:
            tri = Delaunay(xy)
        except QhullError as exc:
            raise DegenerateInput(
                f"{func}: the {n} marks are collinear or coincident; mark points spread over the photo"
            ) from exc
        faces = tri.simplices.astype(np.int64)
    else:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.size == 0:
            raise InvalidInput(f"{func}: faces must have shape (F, 3), got {faces.shape}")
        if faces.min() < 0 or faces.max() >= n:
            raise InvalidInput(f"{func}: faces index points outside 0..{n - 1}")
        faces = faces.astype(np.int64)
    if constrained_edges is not None and not given_faces:
        faces = insert_constrained_edges(xy, faces, constrained_edges)
    if constrained_edges is not None:
        ce = np.sort(np.asarray(constrained_edges, dtype=np.int64).reshape(-1, 2), axis=1)
        have = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        have_set = set(map(tuple, have.tolist()))
        missing = [e for e in map(tuple, ce.tolist()) if e not in have_set]
        if missing:
            raise InvalidInput(
                f"{func}: constrained edges {missing[:5]} are not in the given faces; triangulate with "
                "mathutils.geometry.delaunay_2d_cdt including them, or pass no faces"
            )

    # orientation in the image: counter-clockwise on the y-down screen = negative signed area
    area2d = signed_area_2d(xy, faces)
    flip = area2d > 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    info = {"dropped_degenerate": np.empty((0, 3), np.int64), "dropped_long": np.empty((0, 3), np.int64),
            "dropped_backfacing": np.empty((0, 3), np.int64)}
    # zero-area triangles in the image (duplicate marks) cannot be oriented: degenerate
    bad = (area2d == 0) | (min_angles_deg(X, faces) < float(min_angle_deg))
    info["dropped_degenerate"] = faces[bad]
    faces = faces[~bad]
    if camera is not None and len(faces):
        normals = face_normals(X, faces)
        towards = camera.center - X[faces].mean(axis=1)
        back = np.einsum("ij,ij->i", normals, towards) <= 0
        info["dropped_backfacing"] = faces[back]
        faces = faces[~back]
    if max_edge_ratio is not None and len(faces):
        long = _long_edge_outliers(X, faces, float(max_edge_ratio))
        info["dropped_long"] = faces[long]
        faces = faces[~long]
    used = np.zeros(n, dtype=bool)
    used[faces.ravel()] = True
    info["unused_points"] = np.flatnonzero(~used)
    return faces, info


# ---------------------------------------------------------------------------------------------
# Planar faces (3.3)


@dataclass
class PlaneFrame:
    """A plane ``n . X + d = 0`` with an orthonormal frame: ``X = origin + a u + b v``.

    ``(u, v, normal)`` is right-handed, so a polygon counter-clockwise in ``(a, b)`` is
    counter-clockwise seen from the side ``normal`` points to.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray
    d: float

    def to_world(self, ab):
        """Plane coordinates ``(n, 2)`` -> world points ``(n, 3)`` (eq. 159-160)."""
        ab = np.asarray(ab, dtype=np.float64)
        return self.origin + ab[:, :1] * self.u + ab[:, 1:2] * self.v

    def to_plane(self, X):
        """World points ``(n, 3)`` -> plane coordinates ``(n, 2)`` of their orthogonal projections."""
        D = np.asarray(X, dtype=np.float64) - self.origin
        return np.stack([D @ self.u, D @ self.v], axis=1)


def fit_plane(X):
    """Least-squares plane through ``X (N, 3)``, N >= 3 (SVD of the centred points).

    Returns ``(normal (3,), d, residuals (N,))`` with ``normal . X + d = 0``, ``||normal|| = 1``
    and ``residuals`` the signed distances of the points to the plane. Raises
    :class:`DegenerateInput` for collinear or coincident points.
    """
    func = "fit_plane"
    X = as_points(X, 3, "X", func=func, min_count=3)
    centroid = X.mean(axis=0)
    _, s, vt = np.linalg.svd(X - centroid)
    if s[0] == 0 or s[1] <= 1e-9 * s[0]:
        raise DegenerateInput(
            f"{func}: the {len(X)} points are collinear or coincident; select points spanning a plane"
        )
    normal = vt[2]
    d = -float(normal @ centroid)
    return normal, d, X @ normal + d


def _convex_hull_order(ab):
    """Counter-clockwise (in the (a, b) frame) convex-hull vertex indices."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return ConvexHull(ab).vertices.astype(np.int64)  # 2D hulls are counter-clockwise
    except QhullError as exc:
        raise DegenerateInput("planar_polygon: the points are collinear in their plane") from exc


def planar_polygon(X, order=None, *, camera=None):
    """One planar polygon from ``X (N, 3)`` (N >= 3): fit the plane, project onto it (3.3).

    Returns ``(vertices (N, 3), polygon (k,) int, frame)``: every point orthogonally projected
    onto the least-squares plane (planar to rounding), the polygon's vertex indices (the 2D
    convex hull, counter-clockwise around ``frame.normal``, or ``order`` as given), and the
    :class:`PlaneFrame` (origin at the centroid, ``u`` along the largest spread). With
    ``camera``, the normal is chosen to face that camera (and a given ``order`` is reversed
    if needed so the polygon stays counter-clockwise seen from it); without, a given ``order``
    fixes the normal by the right-hand rule.
    """
    func = "planar_polygon"
    X = as_points(X, 3, "X", func=func, min_count=3)
    normal, d, _ = fit_plane(X)
    centroid = X.mean(axis=0)
    _, _, vt = np.linalg.svd(X - centroid)
    u = vt[0]
    if camera is not None and normal @ (camera.center - centroid) < 0:
        normal = -normal
        d = -d
    v = np.cross(normal, u)
    frame = PlaneFrame(centroid, u, v, normal, d)
    ab = frame.to_plane(X)
    vertices = frame.to_world(ab)
    if order is None:
        polygon = _convex_hull_order(ab)
    else:
        polygon = np.asarray(order, dtype=np.int64).ravel()
        distinct = len(set(polygon.tolist())) == polygon.size
        if polygon.size < 3 or polygon.min() < 0 or polygon.max() >= len(X) or not distinct:
            raise InvalidInput(f"{func}: order must list >= 3 distinct indices into X, got {polygon.tolist()}")
        p = ab[polygon]
        shoelace = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        if shoelace < 0:
            if camera is not None:
                polygon = polygon[::-1].copy()
            else:  # no camera: the normal follows the given order (right-hand rule)
                frame = PlaneFrame(centroid, u, -v, -normal, -d)
    return vertices, polygon, frame


def texel_to_plane_matrix(extent, size):
    """3 x 3 affine map from texture pixels ``(s, t, 1)`` to plane coordinates ``(a, b, 1)``.

    ``extent = (a0, b0, a1, b1)`` is the rectangle of the plane shown, ``size = (W, H)``. The
    texture is upright: column s grows with a, row t (y down) *decreases* b, so row 0 is b1.
    """
    a0, b0, a1, b1 = (float(e) for e in extent)
    W, H = size
    return np.array([[(a1 - a0) / W, 0.0, a0], [0.0, -(b1 - b0) / H, b1], [0.0, 0.0, 1.0]])


def plane_rectifying_homography(camera, frame, extent, size):
    """Homography ``H (3, 3)``: texture pixel ``(s, t)`` -> image pixel (without lens distortion).

    Eq. 158-162 with the plane's orthonormal frame in place of two triangle edges:
    ``H = K [R u | R v | R o + t] A`` where ``A`` = :func:`texel_to_plane_matrix`. Exact for a
    camera without distortion; :func:`rectify_plane_texture` applies the distortion itself.
    Normalised as the contract's homographies (``||H||_F = 1``, largest entry positive).
    """
    from .linalg import normalize_sign_frobenius

    M = np.column_stack([camera.R @ frame.u, camera.R @ frame.v, camera.R @ frame.origin + camera.t])
    H = camera.K @ M @ texel_to_plane_matrix(extent, size)
    if abs(np.linalg.det(H)) < 1e-12 * np.linalg.norm(H) ** 3:
        raise DegenerateInput("plane_rectifying_homography: the camera sees the plane edge-on (or lies in it)")
    return normalize_sign_frobenius(H)


def rectify_plane_texture(image, camera, frame, extent, size, *, fill=0.5, rows_per_block=256):
    """The plane's texture ``(H, W, C)`` float32 rectified from one photo (3.3, eq. 153-157).

    Inverse mapping: each texel centre ``(s + 0.5, t + 0.5)`` goes to its plane point
    (:func:`texel_to_plane_matrix`), then through :meth:`Camera.project` (so lens distortion is
    applied and the photo needs no undistortion), and the photo is sampled bilinearly (eq. 157).
    Texels outside the photo or behind the camera get ``fill``. Processed in blocks of rows.
    """
    from .panorama_render import sample_bilinear

    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3:
        raise InvalidInput(f"rectify_plane_texture: image must be (H, W) or (H, W, C), got {np.shape(image)}")
    h_img, w_img = img.shape[:2]
    W, H = (int(s) for s in size)
    if W <= 0 or H <= 0:
        raise InvalidInput(f"rectify_plane_texture: size must be positive, got {size}")
    A = texel_to_plane_matrix(extent, (W, H))
    out = np.empty((H, W, img.shape[2]), dtype=np.float32)
    cols = np.arange(W) + 0.5
    for r0 in range(0, H, rows_per_block):
        r1 = min(H, r0 + rows_per_block)
        s, t = np.meshgrid(cols, np.arange(r0, r1) + 0.5)
        ab = np.stack([A[0, 0] * s.ravel() + A[0, 2], A[1, 1] * t.ravel() + A[1, 2]], axis=1)
        px = camera.project(frame.to_world(ab))
        ok = np.isfinite(px).all(axis=1) & (px[:, 0] >= 0) & (px[:, 0] <= w_img) & (px[:, 1] >= 0) & (px[:, 1] <= h_img)
        block = np.full((ab.shape[0], img.shape[2]), fill, dtype=np.float32)
        if ok.any():
            block[ok] = sample_bilinear(img, px[ok, 0], px[ok, 1])
        out[r0:r1] = block.reshape(r1 - r0, W, -1)
    return out


def place_on_plane(cameras, marks, plane):
    """A point marked in one or more photos and known to lie on ``plane`` ("extend", 3.3).

    ``cameras`` a list of :class:`Camera` (or one), ``marks (M, 2)`` its pixel marks in them,
    ``plane`` a :class:`PlaneFrame` or ``(normal, d)``. One photo: the ray through the mark
    meets the plane. Several: the point of the plane minimising the sum of squared distances to
    the rays (linear least squares in plane coordinates; the standard midpoint method of H&Z
    12.x restricted to the plane). Returns ``X (3,)``. Raises :class:`DegenerateInput` when the
    rays are parallel to the plane.
    """
    func = "place_on_plane"
    if not isinstance(cameras, (list, tuple)):
        cameras = [cameras]
    marks = as_points(marks, 2, "marks", func=func, min_count=1)
    if len(marks) != len(cameras):
        raise InvalidInput(f"{func}: {len(cameras)} cameras but {len(marks)} marks; give one mark per camera")
    if not isinstance(plane, PlaneFrame):
        normal, d = plane
        normal = np.asarray(normal, dtype=np.float64)
        scale = np.linalg.norm(normal)
        if not np.isfinite(scale) or scale == 0:
            raise InvalidInput(f"{func}: plane normal must be a non-zero vector")
        normal, d = normal / scale, float(d) / scale
        u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        plane = PlaneFrame(-d * normal, u, np.cross(normal, u), normal, d)
    rows, rhs = [], []
    for cam, x in zip(cameras, marks, strict=True):
        xn = cam.normalized_from_pixels(x[None])[0]
        ray = cam.R.T @ np.array([xn[0], xn[1], 1.0])
        ray /= np.linalg.norm(ray)
        if abs(ray @ plane.normal) < 1e-9:
            raise DegenerateInput(f"{func}: the ray through mark {x.tolist()} is parallel to the plane")
        Pperp = np.eye(3) - np.outer(ray, ray)
        # distance to the ray of origin + a u + b v:  Pperp (origin - C) + Pperp [u v] (a, b)
        rows.append(Pperp @ np.column_stack([plane.u, plane.v]))
        rhs.append(-Pperp @ (plane.origin - cam.center))
    A = np.concatenate(rows)
    b = np.concatenate(rhs)
    ab, *_ = np.linalg.lstsq(A, b, rcond=None)
    return plane.to_world(ab[None])[0]


# ---------------------------------------------------------------------------------------------
# UVs for meshes that have none


def projected_uvs(camera, vertices, faces):
    """Per-corner UVs ``(F, 3, 2)`` projecting the mesh from one photo (the photo is the texture).

    ``u = x / width``, ``v = 1 - y / height`` (Blender's v is up, the image's y is down), lens
    distortion applied, so the photo itself can be used as the image texture unchanged. Needs the
    camera's ``width`` and ``height``; vertices behind the camera raise :class:`DegenerateInput`.
    """
    func = "projected_uvs"
    if camera.width <= 0 or camera.height <= 0:
        raise InvalidInput(f"{func}: the camera needs its image width and height")
    X = as_points(vertices, 3, "vertices", func=func)
    faces = np.asarray(faces, dtype=np.int64)
    px = camera.project(X)
    if not np.isfinite(px).all():
        raise DegenerateInput(f"{func}: {int(np.isnan(px[:, 0]).sum())} vertices are behind the camera; "
                              "use an atlas (atlas_uvs) instead")
    uv = np.stack([px[:, 0] / camera.width, 1.0 - px[:, 1] / camera.height], axis=1)
    return uv[faces]


def atlas_uvs(vertices, faces, *, margin=0.05):
    """A simple UV atlas ``(F, 3, 2)``: every triangle its own chart, in a square grid of cells.

    Each triangle is laid flat without distortion (its longest edge along u, counter-clockwise
    in UV as it is around its normal), scaled to fill its cell minus ``margin`` (fraction of
    the cell on each side, room for the bake's seam padding). Every triangle gets about the
    same number of texels, whatever its size: good for the meshes of :func:`delaunay_mesh`,
    whose triangles are of similar size; for others Blender's Smart UV Project packs better.
    """
    func = "atlas_uvs"
    X = as_points(vertices, 3, "vertices", func=func)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.size == 0:
        raise InvalidInput(f"{func}: faces must have shape (F, 3), got {faces.shape}")
    F = len(faces)
    p = X[faces]
    # rotate the corners so that the longest edge is 0 -> 1 (keeps the winding)
    lengths = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2)
    start = np.argmax(lengths, axis=1)
    roll = (start[:, None] + np.arange(3)) % 3
    q = np.take_along_axis(p, roll[:, :, None], axis=1)
    e1 = q[:, 1] - q[:, 0]
    e2 = q[:, 2] - q[:, 0]
    L = np.linalg.norm(e1, axis=1)
    if np.any(L == 0):
        raise DegenerateInput(f"{func}: a face has coincident vertices; remove degenerate faces first")
    x2 = np.einsum("ij,ij->i", e2, e1) / L
    y2 = np.linalg.norm(np.cross(e1, e2), axis=1) / L  # >= 0: counter-clockwise in UV
    flat = np.zeros((F, 3, 2))
    flat[:, 1, 0] = L
    flat[:, 2, 0] = x2
    flat[:, 2, 1] = y2
    lo = flat.min(axis=1)
    extent = np.maximum((flat.max(axis=1) - lo).max(axis=1), 1e-300)
    n = int(np.ceil(np.sqrt(F)))
    cell = 1.0 / n
    scale = cell * (1.0 - 2.0 * margin) / extent
    k = np.arange(F)
    origin = np.stack([(k % n) * cell, 1.0 - (k // n + 1) * cell], axis=1) + cell * margin
    local = (flat - lo[:, None, :]) * scale[:, None, None] + origin[:, None, :]
    # undo the corner rotation so corner i of the output is corner i of the face
    out = np.empty_like(local)
    np.put_along_axis(out, roll[:, :, None], local, axis=1)
    return out


def _shelf_pack(sizes, scale, gap):
    """Origins ``(C, 2)`` of boxes ``sizes * scale`` packed in rows ("shelves", tallest first) into
    the unit square with ``gap`` around each, or None if they do not fit."""
    order = np.argsort(-sizes[:, 1], kind="stable")
    origins = np.empty_like(sizes)
    x = y = shelf = 0.0
    for i in order:
        w, h = sizes[i] * scale + 2 * gap
        if x + w > 1.0:  # next shelf
            x, y, shelf = 0.0, y + shelf, 0.0
        if w > 1.0 or y + h > 1.0:
            return None
        origins[i] = (x + gap, 1.0 - y - h + gap)  # shelves from the top, v up
        x += w
        shelf = max(shelf, h)
    return origins


def polygon_atlas_uvs(vertices, polygons, *, margin_texels=4, size=1024):
    """A UV atlas with one chart per polygon, at one texel density for the whole mesh.

    ``vertices (V, 3)``, ``polygons`` a list of vertex-index sequences (3 or more each, planar or
    nearly: each is laid flat on its least-squares plane, :func:`fit_plane`, so a planar polygon
    keeps its true shape). Charts are turned so that their longest edge runs along u, scaled by one
    common factor (texels per metre equal everywhere, unlike :func:`atlas_uvs`), and packed in
    shelves into the unit square, leaving ``margin_texels`` texels of a ``size``-texel texture
    around each chart for the bake's seam padding; the largest common scale that fits is found by
    bisection. Returns a list of ``(k_i, 2)`` arrays, one per polygon, corners in input order,
    counter-clockwise in UV when the polygon is counter-clockwise around its normal.

    A per-face atlas with a shelf packer is a standard simple choice (no chart merging across
    polygons, so every polygon edge is a seam; Blender's Smart UV Project merges charts).
    """
    func = "polygon_atlas_uvs"
    X = as_points(vertices, 3, "vertices", func=func)
    polys = [np.asarray(p, dtype=np.int64).ravel() for p in polygons]
    if not polys:
        raise InvalidInput(f"{func}: no polygons")
    for k, p in enumerate(polys):
        if len(p) < 3 or p.min() < 0 or p.max() >= len(X):
            raise InvalidInput(f"{func}: polygon {k} needs 3 or more valid vertex indices, got {p.tolist()}")
    flats, sizes = [], []
    for k, p in enumerate(polys):
        P = X[p]
        # Newell's normal keeps the polygon's winding (fit_plane's SVD normal has an arbitrary sign)
        nrm = np.sum(np.cross(P, np.roll(P, -1, axis=0)), axis=0)
        if np.linalg.norm(nrm) == 0:
            raise DegenerateInput(f"{func}: polygon {k} has no area; remove degenerate faces first")
        nrm /= np.linalg.norm(nrm)
        edges = np.roll(P, -1, axis=0) - P
        u = edges[np.argmax(np.linalg.norm(edges, axis=1))]
        u = u - (u @ nrm) * nrm
        u /= np.linalg.norm(u)
        v = np.cross(nrm, u)
        flat = np.stack([(P - P[0]) @ u, (P - P[0]) @ v], axis=1)
        flat -= flat.min(axis=0)
        flats.append(flat)
        sizes.append(flat.max(axis=0))
    sizes = np.maximum(np.array(sizes), 1e-12 * max(np.array(sizes).max(), 1e-300))
    gap = margin_texels / float(size)
    lo, hi = 0.0, 1.0 / sizes.max()  # hi: the largest chart alone fills the width
    origins = None
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        packed = _shelf_pack(sizes, mid, gap)
        if packed is None:
            hi = mid
        else:
            lo, origins = mid, packed
    if origins is None:
        raise DegenerateInput(f"{func}: {len(polys)} charts do not fit a {size}-texel texture with "
                              f"{margin_texels}-texel margins; bake a larger texture or lower the margin")
    return [flat * lo + origins[k] for k, flat in enumerate(flats)]
