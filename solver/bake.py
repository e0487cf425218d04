"""Texture bake from solved photos (notes 3.2): UV-space rasterisation, visibility, blending.

Every face is rasterised in UV space to texels (affine / barycentric coordinates, eq.
145-148); a texel's 3D point is the same affine combination of the face's corners (eq. 149).
That point is projected into every photo with :class:`Camera` (lens distortion included, so
photos need no undistortion), tested against a per-photo depth buffer of the mesh itself,
weighted, sampled bilinearly (eq. 154-157) and blended. Texture conventions: the texture is
``(H, W, C)`` with row 0 at the top (v = 1); UV ``(u, v)`` maps to texel coordinates
``(u W, (1 - v) H)`` in the contract's pixel convention. Blender stores image rows bottom-up:
the add-on flips the rows when it writes ``image.pixels``.

Weights (per texel and photo): ``w = cos(theta) * min(1, footprint) * feather`` where theta is
the angle between the face normal and the ray to the camera (view angle), ``footprint`` is the
number of photo pixels one texel covers, ``cos(theta) fx fy A_texel / z^2`` (distance and
resolution: beyond one photo pixel per texel a closer photo adds no detail) and ``feather`` ramps
from 0 to 1 over ``border_px`` pixels from the photo's border (hides seams at photo edges).
Texels with ``cos(theta) < min_cos`` or failing the depth test get weight 0.

Visibility: a depth buffer of the mesh per photo (at most ``depth_resolution`` pixels on the
long side, eroded by one pixel so that texels at an occluding edge count as hidden). Faces that
cross the camera plane (a room's walls and floor, furniture reaching behind the camera) are
clipped to the part in front and inside a slightly widened frustum (Sutherland-Hodgman), not left
out. A texel is visible when its depth is within ``depth_tolerance`` plus a slope-scaled slack
(``2 tan(theta)`` buffer pixels of depth change, as shadow maps do) of the buffer: without it an
obliquely seen surface (a floor) would hide itself behind its own eroded buffer.

Memory: the output is processed in tiles of ``tile x tile`` texels. Per tile the peak is
about ``tile^2 * 48`` bytes of kept rasterisation records, ``2^19 * ~150`` bytes of
rasterisation temporaries and ``batch * (C + 3 M + 20) * 4`` bytes of float32 shading
temporaries, once per worker thread (``workers``); seam padding touches only the texels it
fills. Measured with ``tracemalloc`` (``bench/bake.py``: 2048 x 2048 from 6 photos of 12 MP,
``tile=512``): about 80 MiB above the output arrays on one thread, 128 MiB with 2 workers,
independent of the texture size; the returned arrays themselves take ``W H (4 C + 5)`` bytes
(1.2 GiB for an 8K RGB bake) plus the photos the caller holds.

Speed (``bench/bake.py``): the texel work is NumPy over batches of texels, in float32; a face
whose plane faces away from a photo is not projected into it at all (weight 0 anyway, see
``facing``); tiles and the depth buffers run on ``workers`` threads (NumPy releases the GIL).
"""

import threading
import time

import numpy as np

from .distortion import distort_xy
from .errors import Cancelled, InvalidInput, NotEnoughData
from .raster import DEFAULT_BUDGET, depth_buffer, first_per_pixel, rasterize
from .validation import as_points

NEAR_FRACTION = 1e-6  # depth below this fraction of the scene size counts as "behind the camera"


class _PhotoData:
    """Per-photo state of a bake: camera, image, eroded depth buffer, and the float32 constants
    of the texel projection (:func:`_weights`)."""

    __slots__ = ("camera", "image", "width", "height", "buffer", "sx", "sy", "center", "R32", "t32",
                 "fx", "fy", "skew", "cx", "cy", "plane")

    def __init__(self, camera, image, buffer, sx, sy):
        self.camera = camera
        self.image = image
        self.height, self.width = image.shape[:2]
        self.buffer = np.asarray(buffer, dtype=np.float32)
        self.sx, self.sy = sx, sy
        self.center = camera.center
        self.R32 = np.asarray(camera.R, dtype=np.float32)
        self.t32 = np.asarray(camera.t, dtype=np.float32)[:, None]
        K = camera.K
        self.fx, self.fy, self.skew, self.cx, self.cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 1]),
                                                         float(K[0, 2]), float(K[1, 2]))
        self.plane = None  # (F,) float32 n_f . (C - X): the distance of the camera from each face's plane


def _check_photos(photos, func):
    if not photos:
        raise NotEnoughData(f"{func} needs at least one (camera, image) photo, got none")
    images = []
    channels = None
    for k, item in enumerate(photos):
        try:
            cam, img = item
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"{func}: photos[{k}] must be a (Camera, image) pair") from exc
        img = np.asarray(img)
        if img.ndim == 2:
            img = img[:, :, None]
        if img.ndim != 3 or img.shape[0] < 2 or img.shape[1] < 2:
            raise InvalidInput(f"{func}: photos[{k}] image must be (H, W) or (H, W, C), got {np.shape(item[1])}")
        if channels is None:
            channels = img.shape[2]
        elif img.shape[2] != channels:
            raise InvalidInput(
                f"{func}: photos[{k}] has {img.shape[2]} channels, photo 0 has {channels}; use one format"
            )
        if not hasattr(cam, "project") or not hasattr(cam, "K"):
            raise InvalidInput(f"{func}: photos[{k}] camera must be a solver Camera")
        images.append((cam, img))
    return images, channels


def _project(cam, X, near):
    """Camera depth ``(n,)`` and distorted pixels ``(n, 2)`` (NaN where depth <= near)."""
    Xc = X @ cam.R.T + cam.t
    z = Xc[:, 2]
    front = z > near
    if front.all():  # the usual case: skip the masking passes
        return z, cam.pixels_from_normalized(Xc[:, :2] / z[:, None])
    xn = np.where(front[:, None], Xc[:, :2] / np.where(front, z, 1.0)[:, None], 0.0)
    px = cam.pixels_from_normalized(xn)
    px[~front] = np.nan
    return z, px


def _clip_polygon(P, planes):
    """Sutherland-Hodgman: the part of the convex polygon ``P (k, 3)`` with ``P @ n + d >= 0``
    for every ``(n, d)`` of ``planes``; None when less than a triangle is left."""
    for n, d in planes:
        side = P @ n + d
        out = []
        for i in range(len(P)):
            j = (i + 1) % len(P)
            if side[i] >= 0:
                out.append(P[i])
            if (side[i] >= 0) != (side[j] >= 0):
                out.append(P[i] + side[i] / (side[i] - side[j]) * (P[j] - P[i]))
        if len(out) < 3:
            return None
        P = np.array(out)
    return P


def _clipped_triangles(cam, Xc, faces, near, width, height):
    """Faces crossing the camera plane, clipped to the part in front of it and inside a frustum
    a little wider than the photo (so that no clipped vertex projects far outside, where a lens
    polynomial folds back): ``(tri_xy (T, 3, 2), tri_z (T, 3))`` of the fan-triangulated pieces."""
    corners = np.array([[0, 0], [width, 0], [0, height], [width, height]], dtype=np.float64)
    xn = cam.normalized_from_pixels(corners)
    span = xn.max(axis=0) - xn.min(axis=0)
    (x0, y0), (x1, y1) = xn.min(axis=0) - 0.1 * span, xn.max(axis=0) + 0.1 * span
    planes = [(np.array([0.0, 0.0, 1.0]), -near),  # z >= near
              (np.array([1.0, 0.0, -x0]), 0.0), (np.array([-1.0, 0.0, x1]), 0.0),  # x0 <= x / z <= x1
              (np.array([0.0, 1.0, -y0]), 0.0), (np.array([0.0, -1.0, y1]), 0.0)]
    pieces = []
    for f in faces:
        P = _clip_polygon(Xc[f], planes)
        if P is not None:
            pieces.extend((P[0], P[k], P[k + 1]) for k in range(1, len(P) - 1))
    if not pieces:
        return np.empty((0, 3, 2)), np.empty((0, 3))
    P = np.array(pieces)  # (T, 3, 3) camera coordinates
    px = cam.pixels_from_normalized((P[..., :2] / P[..., 2:]).reshape(-1, 2)).reshape(-1, 3, 2)
    return px, P[..., 2]


def _depth_buffers(vertices, faces, images, depth_resolution, near, pool=None):
    """One eroded depth buffer per photo at ``depth_resolution`` pixels on the long side
    (the photos on ``pool``'s threads when given).

    The buffer is eroded (3 x 3 minimum) so that a texel near an occluding edge, where the
    coarse buffer cannot say which side it is on, is treated as hidden rather than painted with
    the occluder's colour.
    """
    from scipy.ndimage import minimum_filter

    def one(photo):
        cam, img = photo
        h, w = img.shape[:2]
        scale = min(1.0, depth_resolution / max(w, h))
        bw, bh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
        sx, sy = bw / w, bh / h
        z, px = _project(cam, vertices, near)
        tri_z = z[faces]
        front = tri_z > near
        ok = front.all(axis=1)
        tri_xy, tri_depth = px[faces][ok], tri_z[ok]
        crossing = front.any(axis=1) & ~ok  # clipped at the near plane (a room's walls, a table)
        if crossing.any():
            Xc = vertices @ cam.R.T + cam.t
            clip_xy, clip_z = _clipped_triangles(cam, Xc, faces[crossing], near, w, h)
            tri_xy, tri_depth = np.concatenate([tri_xy, clip_xy]), np.concatenate([tri_depth, clip_z])
        buf = depth_buffer(tri_xy * np.array([sx, sy]), tri_depth, bw, bh)
        return _PhotoData(cam, img, minimum_filter(buf, size=3, mode="nearest"), sx, sy)

    return list(pool.map(one, images) if pool is not None and len(images) > 1 else map(one, images))


def _highest_face_per_texel(pix, face, n_pix):
    """``first_per_pixel(pix, -face)`` (entries sorted by texel, the highest face index per
    texel) without sorting everything: only texels covered more than once (centres on shared
    UV edges, a thin set) go through the sort."""
    counts = np.bincount(pix, minlength=n_pix)
    single = counts[pix] == 1
    owner = np.full(n_pix, -1, dtype=np.int64)
    idx = np.flatnonzero(single)
    owner[pix[idx]] = idx
    dup = np.flatnonzero(~single)
    if dup.size:
        k = dup[first_per_pixel(pix[dup], -face[dup])]
        owner[pix[k]] = k
    return owner[owner >= 0]


def _weights(photo, X, f, texel_area, near, depth_tolerance, min_cos, border_px):
    """Weights ``(n,)`` and pixels ``u, v (n,)`` (float32) of points ``X (n, 3)`` float32 of
    faces ``f (n,)`` in one photo (module docstring).

    Float32 throughout (a 12 MP photo's pixel coordinates keep ~2e-4 px; depth is compared
    with a relative slack of ``depth_tolerance``): half the memory traffic of float64. The
    projection is :meth:`Camera.pixels_from_normalized` written out on the rows of ``R X^T``
    (contiguous, no column views). On a planar face ``n . (C - X)`` is the same at every point
    (``photo.plane``), so ``cos(theta)`` is that over the distance ``|X_c|``.
    """
    n = len(X)
    w = np.zeros(n, dtype=np.float32)
    Xc = photo.R32 @ X.T  # (3, n)
    Xc += photo.t32
    x, y, z = Xc
    front = z > near
    inv_z = np.divide(1.0, z, out=np.full(n, np.nan, dtype=np.float32), where=front)
    xn = x * inv_z
    yn = y * inv_z
    xd, yd = distort_xy(xn, yn, photo.camera.dist)
    u = xd * np.float32(photo.fx)
    if photo.skew:
        u += np.float32(photo.skew) * yd
    u += np.float32(photo.cx)
    v = yd * np.float32(photo.fy)
    v += np.float32(photo.cy)
    dist2 = x * x
    dist2 += y * y
    dist2 += z * z
    cos = photo.plane[f] / np.sqrt(dist2)
    border = np.minimum(np.minimum(u, photo.width - u), np.minimum(v, photo.height - v))
    ok = (border > 0.5) & (cos >= min_cos)  # NaN (behind the camera) compares false
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return w, u, v
    bh, bw = photo.buffer.shape
    bx = np.clip((u[idx] * np.float32(photo.sx)).astype(np.intp), 0, bw - 1)
    by = np.clip((v[idx] * np.float32(photo.sy)).astype(np.intp), 0, bh - 1)
    by *= bw
    by += bx
    # slope-scaled slack (as in shadow mapping): across one buffer pixel a surface seen at
    # incidence alpha changes depth by about z tan(alpha) / (f sx); the buffer is eroded by one
    # pixel, so a surface seen obliquely (a floor) would otherwise hide itself
    c = cos[idx]
    zi = z[idx]
    tan = np.sqrt(np.maximum(1.0 - c * c, 0.0)) / c
    slack = tan * np.float32(2.0 / (photo.fx * photo.sx))
    slack += np.float32(depth_tolerance)
    slack *= zi
    slack += photo.buffer.reshape(-1).take(by)
    visible = zi <= slack
    idx = idx[visible]
    c = c[visible]
    zi = zi[visible]
    footprint = c * np.float32(photo.fx * photo.fy) * texel_area[f[idx]] / (zi * zi)
    wi = c * np.minimum(footprint, np.float32(1.0))
    if border_px > 0:
        wi *= np.clip((border[idx] - np.float32(0.5)) / np.float32(max(border_px, 1e-9)), 0.0, 1.0)
    w[idx] = wi
    return w, u, v


def pad_seams(texture, filled, pixels=4):
    """Dilate filled texels into empty ones by ``pixels`` texels, in place (seam padding).

    ``texture (H, W, C)``, ``filled (H, W)`` bool. Each step gives every empty texel with a
    filled 4-neighbour the mean of those neighbours (float32, neighbours summed in the order
    above, below, left, right). Only the texels of each step's frontier are touched, so the
    cost follows the length of the chart borders, not the texture size. Returns the new filled
    mask.
    """
    H, W = filled.shape
    pixels = int(pixels)
    filled = filled.copy()
    if pixels <= 0 or filled.all() or not filled.any():
        return filled
    work = np.ascontiguousarray(texture)  # a view unless the caller passed a strided array
    flat_tex = work.reshape(H * W, -1)
    flat_mask = filled.reshape(-1)
    near = np.empty_like(filled)
    for _ in range(pixels):
        # empty texels with a filled 4-neighbour (boolean shifts over the whole mask: cheap)
        near[:] = False
        near[1:] |= filled[:-1]
        near[:-1] |= filled[1:]
        near[:, 1:] |= filled[:, :-1]
        near[:, :-1] |= filled[:, 1:]
        idx = np.flatnonzero(near & ~filled)
        if idx.size == 0:
            break
        row, col = np.divmod(idx, W)
        acc = np.zeros((idx.size, flat_tex.shape[1]), dtype=np.float32)
        cnt = np.zeros(idx.size, dtype=np.float32)
        for step, valid in ((-W, row > 0), (W, row < H - 1), (-1, col > 0), (1, col < W - 1)):
            nb = np.where(valid, idx + step, idx)
            ok = valid & flat_mask[nb]
            acc[ok] += flat_tex[nb[ok]].astype(np.float32)
            cnt[ok] += 1.0
        flat_tex[idx] = acc / cnt[:, None]  # values of this step read only the previous mask
        flat_mask[idx] = True
    if work is not texture:
        texture[...] = work
    return filled


def bake_texture(
    vertices,
    faces,
    uvs,
    photos,
    size=(1024, 1024),
    *,
    mode="blend",
    tile=1024,
    padding=4,
    depth_resolution=1024,
    depth_tolerance=0.01,
    min_cos=0.05,
    border_px=4.0,
    neutral=0.5,
    batch=1 << 18,
    workers=1,
    progress=None,
    cancel=None,
):
    """Bake an image texture for a mesh from solved photos (notes 3.2).

    ``vertices (V, 3)``, ``faces (F, 3)`` int, ``uvs (F, 3, 2)`` per-corner UVs in [0, 1],
    ``photos`` a list of ``(Camera, image)`` with images float ``(h, w, C)`` in [0, 1] (or
    uint8/uint16), ``size = (W, H)`` of the texture. ``mode``: ``"blend"`` (weighted mean over
    photos) or ``"best"`` (per face, the photo with the largest total weight over the face's
    texels; texels of that face it does not see fall back to blending, counted in the report).

    Returns ``(texture (H, W, C) float32, coverage (H, W) float32, report)``: ``coverage`` the
    weight sum per texel (0 where no photo contributes), ``report`` a dict with
    ``unseen_faces`` (faces with texels but seen by no photo: painted ``neutral``),
    ``faces_without_texels`` (too small in UV to cover a texel centre), ``degenerate_faces``,
    ``photo_texels (M,)`` texels each photo contributed to, ``best_photo (F,)`` (mode "best",
    -1 where none), ``fallback_texels``, ``texels_covered``, ``texels_unseen``, ``seconds``.

    Options: ``tile`` (texels per tile side: memory, module docstring), ``padding`` (seam
    padding in texels), ``depth_resolution`` (long side of the per-photo depth buffers),
    ``depth_tolerance`` (relative depth slack of the visibility test), ``min_cos``,
    ``border_px``, ``neutral`` (colour of unseen texels), ``workers`` (threads baking tiles
    concurrently; the result does not depend on it, the tile temporaries are held once per
    worker), ``progress(fraction, message)`` and ``cancel() -> bool`` (raises
    :class:`Cancelled`); both callbacks are called on the calling thread only.
    """
    func = "bake_texture"
    t_start = time.perf_counter()
    V = as_points(vertices, 3, "vertices", func=func, min_count=3)
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise InvalidInput(f"{func}: faces must have shape (F, 3) with F >= 1, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise InvalidInput(f"{func}: faces must be integer vertex indices, got {faces.dtype}")
    if faces.min() < 0 or faces.max() >= len(V):
        raise InvalidInput(f"{func}: faces index vertices outside 0..{len(V) - 1}")
    F = faces.shape[0]
    uvs = np.asarray(uvs, dtype=np.float64)
    if uvs.shape != (F, 3, 2):
        raise InvalidInput(f"{func}: uvs must have shape ({F}, 3, 2) (one UV per face corner), got {uvs.shape}; "
                           "unwrap the mesh first")
    if not np.isfinite(uvs).all():
        raise InvalidInput(f"{func}: uvs contain NaN or infinite values")
    if mode not in ("blend", "best"):
        raise InvalidInput(f"{func}: mode must be 'blend' or 'best', got {mode!r}")
    try:
        W, H = (int(s) for s in size)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{func}: size must be (width, height), got {size!r}") from exc
    if not (1 <= W <= 16384 and 1 <= H <= 16384):
        raise InvalidInput(f"{func}: texture size must be 1..16384 per side, got {W} x {H}")
    tile = int(tile)
    if tile < 1:
        raise InvalidInput(f"{func}: tile must be >= 1, got {tile}")
    workers = int(workers)
    if workers < 1:
        raise InvalidInput(f"{func}: workers must be >= 1, got {workers}")
    images, C = _check_photos(photos, func)

    scene = float(np.max(np.ptp(V, axis=0))) or 1.0
    near = NEAR_FRACTION * scene
    tri3d = V[faces]
    normals = np.cross(tri3d[:, 1] - tri3d[:, 0], tri3d[:, 2] - tri3d[:, 0])
    area3d = 0.5 * np.linalg.norm(normals, axis=1)
    degenerate = area3d <= 1e-12 * scene * scene
    normals = normals / np.where(degenerate, 1.0, 2.0 * area3d)[:, None]
    tri_uv = np.stack([uvs[..., 0] * W, (1.0 - uvs[..., 1]) * H], axis=-1)
    e1, e2 = tri_uv[:, 1] - tri_uv[:, 0], tri_uv[:, 2] - tri_uv[:, 0]
    area_uv = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    texel_area = area3d / np.maximum(area_uv, 1e-300)  # world area of one texel, per face
    tri_uv_live = np.where(degenerate[:, None, None], np.nan, tri_uv)  # degenerate faces cover nothing

    def report_progress(frac, msg):
        if progress is not None:
            progress(float(frac), msg)

    def check_cancel():
        if cancel is not None and cancel():
            raise Cancelled(f"{func}: cancelled by the caller")

    report_progress(0.0, "depth buffers")
    pool = None
    if workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        # NumPy releases the GIL in its array loops, so tiles (and the depth buffers) overlap
        # well on threads; the callbacks (progress, cancel) stay on the calling thread
        # (Blender's API is not thread-safe)
        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="bake_texture")
    try:
        data = _depth_buffers(V, faces, images, depth_resolution, near, pool)
        check_cancel()
        return _bake_tiles(V, faces, tri3d, normals, degenerate, texel_area, tri_uv_live, data, (W, H), C, mode,
                           tile, padding, near, depth_tolerance, min_cos, border_px, neutral, batch, pool,
                           report_progress, check_cancel, t_start)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _bake_tiles(V, faces, tri3d, normals, degenerate, texel_area, tri_uv_live, data, size, C, mode, tile, padding,
                near, depth_tolerance, min_cos, border_px, neutral, batch, pool, report_progress, check_cancel,
                t_start):
    """The tiles of :func:`bake_texture` (its arguments, checked), then seam padding and the report."""
    W, H = size
    F, M = len(faces), len(data)
    weight_args = (near, depth_tolerance, min_cos, border_px)
    for photo in data:
        # n . (C - X), the same at every point of a planar face: the cos(theta) numerator
        photo.plane = np.einsum("fd,fd->f", normals, photo.center - tri3d[:, 0]).astype(np.float32)
    # (M, F): faces whose plane faces photo j. With min_cos > 0 a face behind it has weight 0
    # at every texel and its texels need not be projected into that photo at all (a cube:
    # half the work).
    if min_cos > 0:
        facing = np.stack([p.plane > 0 for p in data])
    else:
        facing = np.ones((M, F), dtype=bool)
    tri3d32 = tri3d.astype(np.float32)
    texel_area32 = texel_area.astype(np.float32)

    best = None
    if mode == "best":
        # per face and photo: the mean weight at the centroid and three inner points
        bary = np.array([[1 / 3, 1 / 3, 1 / 3], [0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8]])
        pts = np.einsum("sk,fkd->fsd", bary, tri3d).reshape(-1, 3).astype(np.float32)
        rep = np.repeat(np.arange(F), len(bary))
        score = np.stack([_weights(p, pts, rep, texel_area32, *weight_args)[0].reshape(F, -1).mean(axis=1)
                          for p in data], axis=1)
        best = np.where(score.max(axis=1) > 0, np.argmax(score, axis=1), -1)
        best[degenerate] = -1

    texture = np.empty((H, W, C), dtype=np.float32)
    coverage = np.zeros((H, W), dtype=np.float32)
    covered = np.zeros((H, W), dtype=bool)
    face_weight = np.zeros(F)
    face_texels = np.zeros(F, dtype=np.int64)
    photo_texels = np.zeros(M, dtype=np.int64)
    fallback = 0
    from .panorama_render import sample_bilinear

    stop = threading.Event()

    def bake_tile(window):
        """Bake one tile in place (tiles write disjoint blocks); returns its statistics."""
        c0, r0, c1, r1 = window
        tile_weight = np.zeros(F)
        tile_texels = np.zeros(F, dtype=np.int64)
        tile_photo_texels = np.zeros(M, dtype=np.int64)
        tile_fallback = 0
        if stop.is_set():  # cancelled: the remaining tiles of the worker threads do nothing
            return tile_weight, tile_texels, tile_photo_texels, tile_fallback
        tw, th = c1 - c0, r1 - r0
        parts = list(rasterize(tri_uv_live, (c0, r0, c1, r1), budget=DEFAULT_BUDGET >> 2))
        colour_out = np.full((th * tw, C), neutral, dtype=np.float32)
        weight_out = np.zeros(th * tw, dtype=np.float32)
        hit = np.zeros(th * tw, dtype=bool)
        if parts:
            face = np.concatenate([p[0] for p in parts])
            pix = np.concatenate([(p[2] - r0) * tw + (p[1] - c0) for p in parts])
            bary = np.concatenate([p[3] for p in parts])
            del parts
            # a texel centre on an edge shared in UV is covered twice: the higher face index wins
            keep = _highest_face_per_texel(pix, face, th * tw)
            face, pix, bary = face[keep], pix[keep], bary[keep].astype(np.float32)
            hit[pix] = True
            tile_texels += np.bincount(face, minlength=F)
            for b0 in range(0, len(face), batch):
                f = face[b0:b0 + batch]
                p = pix[b0:b0 + batch]
                X = np.einsum("nk,nkd->nd", bary[b0:b0 + batch], tri3d32[f])  # eq. 149
                wts = np.zeros((len(f), M), dtype=np.float32)
                pxs = []
                for j, photo in enumerate(data):
                    rows = np.flatnonzero(facing[j, f])  # the others would get weight 0
                    if rows.size == len(f):
                        rows = slice(None)  # every texel of the batch: no gathers
                        wts[:, j], u, v = _weights(photo, X, f, texel_area32, *weight_args)
                    elif rows.size:
                        wts[rows, j], u, v = _weights(photo, X[rows], f[rows], texel_area32, *weight_args)
                    else:
                        u = v = None
                    pxs.append((rows, u, v))
                tile_weight += np.bincount(f, wts.sum(axis=1), minlength=F)
                if best is not None:
                    bf = best[f]
                    rows = np.flatnonzero(bf >= 0)
                    own = np.zeros(len(f), dtype=bool)
                    own[rows] = wts[rows, bf[rows]] > 0
                    only = np.zeros_like(wts)
                    only[own, bf[own]] = wts[own, bf[own]]
                    wts = np.where(own[:, None], only, wts)
                    tile_fallback += int(np.count_nonzero(~own & (wts.sum(axis=1) > 0)))
                acc = np.zeros((len(f), C), dtype=np.float32)  # sum of w c per texel of the batch
                for j, photo in enumerate(data):
                    rows, u, v = pxs[j]
                    if u is None:
                        continue
                    local = np.flatnonzero(wts[rows, j] > 0)
                    if local.size == 0:
                        continue
                    sel = local if isinstance(rows, slice) else rows[local]
                    tile_photo_texels[j] += sel.size
                    colour = sample_bilinear(photo.image, u[local], v[local])
                    colour *= wts[sel, j][:, None]
                    acc[sel] += colour
                wsum = wts.sum(axis=1)
                seen = np.flatnonzero(wsum > 0)
                colour_out[p[seen]] = acc[seen] / wsum[seen][:, None]
                weight_out[p] = wsum
        texture[r0:r1, c0:c1] = colour_out.reshape(th, tw, C)
        coverage[r0:r1, c0:c1] = weight_out.reshape(th, tw)
        covered[r0:r1, c0:c1] = hit.reshape(th, tw)
        return tile_weight, tile_texels, tile_photo_texels, tile_fallback

    windows = [(c0, r0, min(W, c0 + tile), min(H, r0 + tile)) for r0 in range(0, H, tile) for c0 in range(0, W, tile)]
    results = pool.map(bake_tile, windows) if pool is not None and len(windows) > 1 else map(bake_tile, windows)
    try:
        for k in range(len(windows)):
            check_cancel()
            tile_weight, tile_texels, tile_photo_texels, tile_fallback = next(results)
            face_weight += tile_weight
            face_texels += tile_texels
            photo_texels += tile_photo_texels
            fallback += tile_fallback
            report_progress(0.05 + 0.9 * (k + 1) / len(windows), f"tile {k + 1}/{len(windows)}")
    finally:
        stop.set()

    # empty texels (outside every face) get the neutral colour, then the seams are padded
    texture[~covered] = neutral
    check_cancel()
    pad_seams(texture, covered, padding)
    has_texels = face_texels > 0
    report = {
        "mode": mode,
        "unseen_faces": np.flatnonzero(has_texels & (face_weight <= 0)),
        "faces_without_texels": np.flatnonzero(~has_texels & ~degenerate),
        "degenerate_faces": np.flatnonzero(degenerate),
        "photo_texels": photo_texels,
        "best_photo": best,
        "fallback_texels": fallback,
        "texels_covered": int(covered.sum()),
        "texels_unseen": int(np.count_nonzero(covered & (coverage <= 0))),
        "tiles": len(windows),
        "seconds": time.perf_counter() - t_start,
    }
    report_progress(1.0, "done")
    return texture, coverage, report
