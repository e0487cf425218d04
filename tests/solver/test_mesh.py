"""Delaunay meshes and planar faces (notes 3.1, 3.3) against synthetic ground truth."""

import numpy as np
import pytest

from solver.camera import intrinsic_matrix
from solver.errors import DegenerateInput, InvalidInput
from solver.mesh import (
    PlaneFrame,
    delaunay_mesh,
    face_normals,
    fit_plane,
    place_on_plane,
    planar_polygon,
    plane_rectifying_homography,
    rectify_plane_texture,
    signed_area_2d,
)
from solver.homography import apply_homography
from solver.synthetic import camera_looking_at


def _terrain(seed=0, n=60):
    """A height field z = f(x, y) (a surface the notes' 3.1 lifting is meant for) seen from above."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1, 1, size=(n, 2))
    X = np.column_stack([xy, 0.2 * np.sin(2 * xy[:, 0]) * np.cos(3 * xy[:, 1])])
    K = intrinsic_matrix(800.0, 800.0, 400.0, 300.0)
    cam = camera_looking_at([0.3, -2.5, 4.0], [0, 0, 0], K, dist=(-0.08, 0.01), width=800, height=600)
    return cam, X, cam.project(X)


def test_delaunay_covers_marks_and_faces_camera():
    cam, X, marks = _terrain()
    faces, info = delaunay_mesh(marks, X, camera=cam)
    # every mark (all are inside or on the convex hull) belongs to a triangle
    assert len(info["unused_points"]) == 0
    assert set(faces.ravel().tolist()) == set(range(len(X)))
    # no flipped face: every normal points towards the camera that took the photo
    n = face_normals(X, faces)
    towards = cam.center - X[faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", n, towards) > 0)
    # and the output winding is counter-clockwise on the y-down screen (negative signed area)
    assert np.all(signed_area_2d(marks, faces) < 0)
    assert len(info["dropped_backfacing"]) == 0


def test_delaunay_drops_degenerate_and_long_triangles():
    cam, X, marks = _terrain(seed=1, n=40)
    # a point pushed far along its viewing ray: same mark, wild 3D position -> its triangles
    # become needles (degenerate) or much longer than their neighbours
    far = 7
    X2 = X.copy()
    X2[far] = cam.center + 6.0 * (X[far] - cam.center)
    faces_ok, _ = delaunay_mesh(marks, X, camera=cam, max_edge_ratio=3.0)
    faces, info = delaunay_mesh(marks, X2, camera=cam, min_angle_deg=2.0, max_edge_ratio=3.0)
    assert far not in faces.ravel()
    dropped = np.concatenate([info["dropped_degenerate"], info["dropped_long"], info["dropped_backfacing"]])
    assert np.any(dropped == far)
    assert far in faces_ok.ravel()
    # three collinear 3D points with distinct marks: a zero-area triangle is dropped as degenerate
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 8.0], [5.0, -8.0]])
    P = np.array([[0.0, 0, 5], [1.0, 0, 5], [0.5, 0, 5], [0.5, -1, 5]])
    f, inf = delaunay_mesh(xy, P)
    assert len(inf["dropped_degenerate"]) == 1 and len(f) == 1


def _edges(faces):
    return {tuple(sorted(e)) for f in faces.tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}


def test_delaunay_constrained_edges_and_given_faces():
    cam, X, marks = _terrain(seed=2, n=20)
    faces, _ = delaunay_mesh(marks, X, min_angle_deg=0)
    edges = _edges(faces)
    # the longest chords that are not Delaunay edges (each crosses several triangles)
    chords = sorted(((np.linalg.norm(marks[i] - marks[j]), (i, j)) for i in range(20) for j in range(i + 1, 20)
                     if (i, j) not in edges), reverse=True)
    new, _ = delaunay_mesh(marks, X, min_angle_deg=0, constrained_edges=[chords[0][1]])
    assert chords[0][1] in _edges(new)
    # still a triangulation of the same hull: same face count, the areas tile the hull exactly
    from scipy.spatial import ConvexHull

    assert len(new) == len(faces)
    assert np.isclose(np.abs(signed_area_2d(marks, new)).sum() / 2, ConvexHull(marks).volume, rtol=1e-9)
    assert np.all(signed_area_2d(marks, new) < 0)
    # two constrained edges crossing each other are refused
    a, b = chords[0][1]
    crossing = next(e for _, e in chords[1:] if not set(e) & {a, b} and _segments_cross_ref(marks, (a, b), e))
    with pytest.raises(InvalidInput, match="crosses"):
        delaunay_mesh(marks, X, constrained_edges=[(a, b), crossing])
    # given faces (as mathutils' delaunay_2d_cdt returns) must contain the constrained edges
    with pytest.raises(InvalidInput, match="delaunay_2d_cdt"):
        delaunay_mesh(marks, X, faces=faces, constrained_edges=[chords[0][1]])
    # a pre-triangulated face list with random winding is re-oriented
    f2, _ = delaunay_mesh(marks, X, faces=faces[:, ::-1].copy())
    assert np.all(signed_area_2d(marks, f2) < 0)


def _segments_cross_ref(xy, e1, e2):
    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    p, q, r, s = xy[e1[0]], xy[e1[1]], xy[e2[0]], xy[e2[1]]
    return orient(p, q, r) * orient(p, q, s) < 0 and orient(r, s, p) * orient(r, s, q) < 0


def test_fit_plane_and_planar_polygon_planar_to_1e9():
    rng = np.random.default_rng(3)
    n_true = np.array([0.3, -0.5, 0.8])
    n_true /= np.linalg.norm(n_true)
    u = np.cross(n_true, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n_true, u)
    ab = rng.uniform(-2, 2, size=(12, 2))
    X = 1.5 * n_true + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(scale=0.01, size=(12, 1)) * n_true
    normal, d, res = fit_plane(X)
    assert abs(abs(normal @ n_true) - 1) < 1e-3
    assert np.allclose(X @ normal + d, res)
    verts, poly, frame = planar_polygon(X)
    dist = verts @ frame.normal + frame.d
    assert np.max(np.abs(dist)) < 1e-9
    # the polygon is the convex hull, counter-clockwise around the normal
    from scipy.spatial import ConvexHull

    assert set(poly.tolist()) == set(ConvexHull(ab).vertices.tolist())
    p = frame.to_plane(verts)[poly]
    assert np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) > 0
    with pytest.raises(DegenerateInput):
        fit_plane(np.outer(np.arange(5.0), [1, 2, 3]))


def _plane_scene():
    """A wall (plane x = 2) with an analytic smooth texture and a distorted camera seeing it."""
    frame = PlaneFrame(np.array([2.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                       np.array([1.0, 0.0, 0.0]), -2.0)
    # right-handed (u, v, n)? u x v = (1, 0, 0) = normal: yes
    K = intrinsic_matrix(500.0, 500.0, 320.0, 240.0)
    cam = camera_looking_at([6.0, 0.8, 1.6], [2.0, 0.0, 1.0], K, dist=(-0.12, 0.03), width=640, height=480)

    def texture(a, b):  # smooth: periods of >= 0.5 plane units (>= ~40 photo pixels)
        r = 0.5 + 0.3 * np.sin(2 * np.pi * a / 0.8) * np.cos(2 * np.pi * b / 0.6)
        g = 0.5 + 0.4 * (a - b) / 4
        bl = 0.5 + 0.3 * np.cos(2 * np.pi * (a + b) / 1.1)
        return np.stack([r, g, bl], axis=-1)

    return frame, cam, texture


def _render_plane(frame, cam, texture):
    """Photo: each pixel centre's ray meets the plane; the analytic texture there (ground truth)."""
    jj, ii = np.mgrid[0:cam.height, 0:cam.width]
    px = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=1)
    xn = cam.normalized_from_pixels(px)
    rays = np.column_stack([xn, np.ones(len(xn))]) @ cam.R  # R.T @ ray for each row
    C = cam.center
    s = -(frame.normal @ C + frame.d) / (rays @ frame.normal)
    ab = frame.to_plane(C + s[:, None] * rays)
    return texture(ab[:, 0], ab[:, 1]).reshape(cam.height, cam.width, 3).astype(np.float32)


def test_rectified_plane_texture_matches_truth():
    """PSNR >= 30 dB. The photo samples a smooth texture (periods >= 40 photo pixels): bilinear
    interpolation error is ~(pi/40)^2/8 of the amplitude (~0.1 %, > 50 dB) and a geometric
    error of only 0.5 pixel would already give ~2 pi 0.5/40 * 0.3 ~ 0.025 RMS (~32 dB), so 30 dB
    passes the correct mapping with a margin and fails any visible misregistration."""
    frame, cam, texture = _plane_scene()
    photo = _render_plane(frame, cam, texture)
    extent, size = (-1.0, -0.8, 1.0, 0.8), (200, 160)
    tex = rectify_plane_texture(photo, cam, frame, extent, size)
    s, t = np.meshgrid(np.arange(size[0]) + 0.5, np.arange(size[1]) + 0.5)
    a = extent[0] + (extent[2] - extent[0]) * s / size[0]
    b = extent[3] - (extent[3] - extent[1]) * t / size[1]
    truth = texture(a, b)
    mse = np.mean((tex - truth) ** 2)
    psnr = 10 * np.log10(1.0 / mse)
    assert psnr >= 30, psnr
    # peer: ignoring the distortion (the homography alone) must be visibly worse here
    Hm = plane_rectifying_homography(cam, frame, extent, size)
    px = apply_homography(Hm, np.column_stack([s.ravel(), t.ravel()]))
    # H gives undistorted pixels: K^-1 H (s, t, 1) are the normalised coordinates of the plane point
    xn = np.column_stack([(px[:, 0] - cam.K[0, 2]) / cam.K[0, 0], (px[:, 1] - cam.K[1, 2]) / cam.K[1, 1]])
    exact = cam.pixels_from_normalized(xn)
    X = frame.to_world(np.column_stack([a.ravel(), b.ravel()]))
    assert np.max(np.linalg.norm(exact - cam.project(X), axis=1)) < 1e-6
    assert np.max(np.linalg.norm(px - cam.project(X), axis=1)) > 1.0  # distortion matters here


def test_place_on_plane_exact():
    frame, cam, _ = _plane_scene()
    cam2 = camera_looking_at([5.0, -2.0, 2.5], [2.0, 0.0, 1.0], cam.K, dist=(0.05,), width=640, height=480)
    X_true = frame.to_world(np.array([[0.37, -0.21]]))[0]
    x1 = cam.project(X_true[None])[0]
    x2 = cam2.project(X_true[None])[0]
    assert np.allclose(place_on_plane(cam, [x1], frame), X_true, atol=1e-9)
    assert np.allclose(place_on_plane([cam, cam2], [x1, x2], frame), X_true, atol=1e-9)
    assert np.allclose(place_on_plane([cam], [x1], (2 * frame.normal, 2 * frame.d)), X_true, atol=1e-9)
    # noisy marks: least squares lands on the plane, close to the truth
    Xn = place_on_plane([cam, cam2], [x1 + [0.5, -0.3], x2 + [-0.4, 0.2]], frame)
    assert abs(frame.normal @ Xn + frame.d) < 1e-12
    assert np.linalg.norm(Xn - X_true) < 0.01


def test_atlas_and_projected_uvs():
    from solver.mesh import atlas_uvs, projected_uvs

    cam, X, marks = _terrain(seed=4, n=30)
    faces, _ = delaunay_mesh(marks, X, camera=cam)
    uv = atlas_uvs(X, faces, margin=0.05)
    assert uv.shape == (len(faces), 3, 2) and uv.min() >= 0 and uv.max() <= 1
    # each chart is similar to its 3D triangle (same edge-length ratios) and counter-clockwise
    def edges(p):
        return np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2)
    e3, e2 = edges(X[faces]), edges(uv)
    ratio = e2 / e3
    assert np.allclose(ratio, ratio[:, :1], rtol=1e-9)
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    assert np.all(cross > 0)
    # charts are in distinct grid cells: no overlap
    n = int(np.ceil(np.sqrt(len(faces))))
    cells = np.floor(uv.mean(axis=1) * n).astype(int)
    assert len({tuple(c) for c in cells.tolist()}) == len(faces)
    # projected UVs are the marks scaled to [0, 1] with v up
    puv = projected_uvs(cam, X, faces)
    assert np.allclose(puv[..., 0] * cam.width, marks[faces][..., 0])
    assert np.allclose((1 - puv[..., 1]) * cam.height, marks[faces][..., 1])


def test_planar_polygon_given_order_and_camera():
    frame, cam, _ = _plane_scene()
    ab = np.array([[-0.5, -0.4], [0.6, -0.3], [0.5, 0.5], [-0.4, 0.6], [0.0, 0.1]])
    X = frame.to_world(ab)
    order = [3, 2, 1, 0]  # clockwise around +x (the side the camera is on)
    verts, poly, fr = planar_polygon(X, order=order, camera=cam)
    assert fr.normal @ (cam.center - X.mean(axis=0)) > 0
    assert poly.tolist() == order[::-1]
    assert np.max(np.abs(verts @ fr.normal + fr.d)) < 1e-9
    _, poly2, fr2 = planar_polygon(X, order=order)
    assert poly2.tolist() == order and fr2.normal @ frame.normal < 0  # right-hand rule of the order
    assert np.allclose(np.cross(fr2.u, fr2.v), fr2.normal)


def test_delaunay_on_a_selection_keeps_original_indices():
    cam, X, marks = _terrain(seed=5, n=30)
    select = np.arange(0, 30, 2)
    faces, info = delaunay_mesh(marks, X, camera=cam, select=select)
    ref, _ = delaunay_mesh(marks[select], X[select], camera=cam)
    assert np.array_equal(faces, select[ref])
    assert set(faces.ravel().tolist()) == set(select.tolist()) and len(info["unused_points"]) == 0


@pytest.mark.parametrize("seed", range(6))
def test_constrained_edges_random(seed):
    """Several non-crossing long chords forced into random triangulations: all present, still a
    triangulation of the hull (face count and total area preserved)."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 500, size=(40, 2))
    X = np.column_stack([xy / 100, np.zeros(40)])
    chosen = []
    for _ in range(200):
        e = tuple(sorted(rng.choice(40, 2, replace=False).tolist()))
        if np.linalg.norm(xy[e[0]] - xy[e[1]]) < 250:
            continue
        if all(set(e).isdisjoint(c) and not _segments_cross_ref(xy, e, c) for c in chosen):
            chosen.append(e)
        if len(chosen) == 3:
            break
    assert len(chosen) >= 2
    faces, _ = delaunay_mesh(xy, X, min_angle_deg=0)
    assert not set(chosen) <= _edges(faces)  # something to insert
    new, _ = delaunay_mesh(xy, X, min_angle_deg=0, constrained_edges=chosen)
    assert set(chosen) <= _edges(new)
    assert len(new) == len(faces)
    assert np.isclose(np.abs(signed_area_2d(xy, new)).sum() / 2, ConvexHull(xy).volume, rtol=1e-9)


def test_polygon_atlas_keeps_shapes_at_one_density_without_overlap():
    from solver.mesh import polygon_atlas_uvs

    # a unit cube (6 quads, counter-clockwise seen from outside) and a 3 x 1 slab face
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1],
                  [2, 0, 0], [5, 0, 0], [5, 0, 1], [2, 0, 1]], dtype=float)
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7], [8, 9, 10, 11]]
    size, margin = 256, 4
    uvs = polygon_atlas_uvs(V, quads, margin_texels=margin, size=size)
    # one density: every UV edge is the 3D edge times one scale
    def perimeter_edges(P):
        return np.linalg.norm(np.diff(np.vstack([P, P[:1]]), axis=0), axis=1)

    scale = [perimeter_edges(uv) / perimeter_edges(V[q]) for q, uv in zip(quads, uvs, strict=True)]
    scale = np.concatenate(scale)
    assert np.allclose(scale, scale[0], rtol=1e-9)
    # counter-clockwise in UV (the input winding), inside the square, margins kept between charts
    boxes = []
    for uv in uvs:
        area = 0.5 * np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1])
        assert area > 0
        assert uv.min() >= margin / size - 1e-12 and uv.max() <= 1 - margin / size + 1e-12
        boxes.append((uv.min(axis=0), uv.max(axis=0)))
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (a0, a1), (b0, b1) = boxes[i], boxes[j]
            gap = np.maximum(b0 - a1, a0 - b1).max()  # > 0: separated along some axis
            assert gap >= 2 * margin / size - 1e-9
    # the packing uses the square well: the charts cover a good part of it
    total = sum(np.prod(b1 - b0) for b0, b1 in boxes)
    assert total > 0.35
    with pytest.raises(InvalidInput, match="polygon 0 needs 3"):
        polygon_atlas_uvs(V, [[0, 1]])
