"""Texture bake (notes 3.2) against ray-cast ground truth: boxes with analytic textures.

The photos are rendered here by an independent vectorised ray-triangle caster (Moller-Trumbore)
that samples each face's analytic texture at the hit point of every pixel-centre ray (through
the lens distortion), so the true texture of every texel is known exactly.
"""

import numpy as np
import pytest

from solver.bake import bake_texture, pad_seams
from solver.camera import intrinsic_matrix
from solver.errors import Cancelled, InvalidInput
from solver.synthetic import camera_looking_at

GRID = (4, 3)  # atlas cells (columns, rows)
CELL = 48  # texels per cell side
MARGIN = 0.06  # inset of each face's square in its cell (fraction of the cell)
BACKGROUND = 0.1


def box_quads(lo, hi):
    """Six outward-facing quads ``(corner, eu, ev)`` of an axis-aligned box (eu x ev = outward)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    lx, ly, lz = x1 - x0, y1 - y0, z1 - z0
    return [
        ((x1, y0, z0), (0, ly, 0), (0, 0, lz)),
        ((x0, y1, z0), (0, -ly, 0), (0, 0, lz)),
        ((x1, y1, z0), (-lx, 0, 0), (0, 0, lz)),
        ((x0, y0, z0), (lx, 0, 0), (0, 0, lz)),
        ((x0, y0, z1), (lx, 0, 0), (0, ly, 0)),
        ((x0, y1, z0), (lx, 0, 0), (0, -ly, 0)),
    ]


def quad_texture(q, a, b):
    """Analytic colour ``(n, 3)`` of quad ``q`` at its local coordinates ``a, b`` in [0, 1]:
    a smooth checker plus gradients (smooth so the photos resolve it: >= ~25 pixels a period)."""
    if q >= 6:  # the occluder: saturated red, far from every cube colour
        return np.tile([1.0, 0.0, 0.0], (len(a), 1))
    r = 0.5 + 0.3 * np.sin(2 * np.pi * 2 * a + q) * np.sin(2 * np.pi * 2 * b)
    g = 0.3 + 0.4 * a
    bl = 0.3 + 0.3 * b + 0.1 * np.cos(q + 3 * a)
    return np.stack([r, g, bl], axis=1)


def build_mesh(quads):
    """Triangle mesh, per-corner atlas UVs and per-triangle (quad, local coords) of the quads."""
    V, Fc, UV = [], [], []
    for q, (c, eu, ev) in enumerate(quads):
        c, eu, ev = (np.asarray(x, dtype=np.float64) for x in (c, eu, ev))
        ab = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
        base = len(V)
        V.extend(c + ab[:, :1] * eu + ab[:, 1:] * ev)
        col, row = q % GRID[0], q // GRID[0]
        u = (col + MARGIN + ab[:, 0] * (1 - 2 * MARGIN)) / GRID[0]
        v = (GRID[1] - 1 - row + MARGIN + ab[:, 1] * (1 - 2 * MARGIN)) / GRID[1]
        uv = np.stack([u, v], axis=1)
        for tri in ((0, 1, 2), (0, 2, 3)):
            Fc.append([base + i for i in tri])
            UV.append(uv[list(tri)])
    return np.array(V), np.array(Fc), np.array(UV)


def true_texture(quads, W, H):
    """Ground-truth texture and the mask of texels inside some face's square (inset by 1 texel)."""
    s, t = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    u, v = s / W, 1 - t / H
    col, row = np.floor(u * GRID[0]).astype(int), GRID[1] - 1 - np.floor(v * GRID[1]).astype(int)
    q = row * GRID[0] + col
    a = (u * GRID[0] - col - MARGIN) / (1 - 2 * MARGIN)
    b = (v * GRID[1] - (GRID[1] - 1 - row) - MARGIN) / (1 - 2 * MARGIN)
    pad = 1.0 / (CELL * (1 - 2 * MARGIN))
    inside = (a > pad) & (a < 1 - pad) & (b > pad) & (b < 1 - pad) & (q < len(quads))
    truth = np.full((H, W, 3), 0.5)
    for k in range(len(quads)):
        m = inside & (q == k)
        truth[m] = quad_texture(k, a[m], b[m])
    return truth, inside, q, a, b


def cast(quads, origins, dirs):
    """Nearest hit of rays on the quads: ``(quad (n,) or -1, a, b, distance)`` (Moller-Trumbore)."""
    V, F, _ = build_mesh(quads)
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    n = len(dirs)
    best = np.full(n, np.inf)
    tri = np.full(n, -1)
    for k in range(len(F)):
        pvec = np.cross(dirs, e2[k])
        det = pvec @ e1[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = origins - p0[k]
            uu = np.einsum("ij,ij->i", tvec, pvec) * inv
            qvec = np.cross(tvec, e1[k])
            vv = np.einsum("ij,ij->i", dirs, qvec) * inv
            dist = (qvec @ e2[k]) * inv
        hit = (np.abs(det) > 1e-12) & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (dist > 1e-9) & (dist < best)
        best[hit] = dist[hit]
        tri[hit] = k
    quad = np.where(tri >= 0, tri // 2, -1)
    P = origins + best[:, None] * dirs
    a = np.zeros(n)
    b = np.zeros(n)
    for k, (c, eu, ev) in enumerate(quads):
        m = quad == k
        c, eu, ev = (np.asarray(x, dtype=np.float64) for x in (c, eu, ev))
        a[m] = (P[m] - c) @ eu / (eu @ eu)
        b[m] = (P[m] - c) @ ev / (ev @ ev)
    return quad, a, b, best


def render(quads, cam):
    """The photo: every pixel centre's (distorted) ray, coloured by the analytic texture it hits."""
    jj, ii = np.mgrid[0:cam.height, 0:cam.width]
    px = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=1)
    xn = cam.normalized_from_pixels(px)
    dirs = np.column_stack([xn, np.ones(len(xn))]) @ cam.R
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    quad, a, b, _ = cast(quads, np.broadcast_to(cam.center, dirs.shape).copy(), dirs)
    img = np.full((len(px), 3), BACKGROUND)
    for k in range(len(quads)):
        m = quad == k
        img[m] = quad_texture(k, a[m], b[m])
    return img.reshape(cam.height, cam.width, 3).astype(np.float32)


def cameras(n=5):
    K = intrinsic_matrix(300.0, 300.0, 160.0, 120.0)
    cams = []
    for az in np.radians(np.arange(n) * 360.0 / n + 10.0):
        el = np.radians(30.0)
        C = 6.0 * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        cams.append(camera_looking_at(C, [0, 0, 0], K, dist=(-0.05, 0.01), width=320, height=240))
    return cams


CUBE = box_quads((-1, -1, -1), (1, 1, 1))


def occluder_for(cam):
    """A small box on the segment from ``cam`` to the cube's centre, 40 % of the way."""
    c = 0.6 * cam.center
    return box_quads(c - 0.3, c + 0.3)


@pytest.fixture(scope="module")
def cube_scene():
    cams = cameras()
    photos = [(c, render(CUBE, c)) for c in cams]
    return cams, photos


def psnr(x, y):
    return 10 * np.log10(1.0 / np.mean((np.asarray(x, float) - y) ** 2))


def _seen_texels(coverage, inside, q, quad_ids):
    return inside & (coverage > 0) & np.isin(q, quad_ids)


@pytest.mark.parametrize("mode", ["blend", "best"])
def test_bake_matches_true_texture(cube_scene, mode):
    """PSNR in the seen texels: >= 28 dB (the issue's floor) and, sharper, >= 45 dB here. The
    photos resolve the texture (periods >= ~25 photo pixels, ~2 photo pixels per texel) and
    the compared texels stay >= 1 texel inside each face, so what is left is the bilinear
    interpolation error, ~(pi/25)^2/8 * 0.3 ~ 6e-4 (~64 dB; measured 66 dB). Moving every
    camera's principal point by one pixel drops it to 39 dB, so 45 dB fails any
    misregistration of a pixel (wrong distortion, UV or pixel-centre convention)."""
    _, photos = cube_scene
    W, H = GRID[0] * CELL, GRID[1] * CELL
    V, F, UV = build_mesh(CUBE)
    tex, cov, rep = bake_texture(V, F, UV, photos, (W, H), mode=mode)
    truth, inside, q, _, _ = true_texture(CUBE, W, H)
    seen = _seen_texels(cov, inside, q, range(5))  # the five faces the cameras see
    assert seen.sum() > 0.9 * (inside & (q < 5)).sum()
    value = psnr(tex[seen], truth[seen])
    assert value >= 45, value
    # the bottom face (quad 5, triangles 10 and 11) is seen by no photo: neutral and reported
    assert sorted(rep["unseen_faces"].tolist()) == [10, 11]
    bottom = inside & (q == 5)
    assert np.all(cov[bottom] == 0) and np.allclose(tex[bottom], 0.5)
    if mode == "best":
        assert np.all(rep["best_photo"][:10] >= 0) and np.all(rep["best_photo"][10:] == -1)


def test_tiles_give_the_same_result(cube_scene):
    _, photos = cube_scene
    V, F, UV = build_mesh(CUBE)
    size = (GRID[0] * CELL, GRID[1] * CELL)
    calls = []
    big, cov_big, _ = bake_texture(V, F, UV, photos, size, tile=1024)
    small, cov_small, rep = bake_texture(V, F, UV, photos, size, tile=40, progress=lambda f, m: calls.append(f))
    assert rep["tiles"] == 20
    assert np.allclose(big, small, atol=1e-6) and np.allclose(cov_big, cov_small, rtol=1e-9)
    assert calls[-1] == 1.0 and all(b >= a for a, b in zip(calls, calls[1:], strict=False))
    with pytest.raises(Cancelled):
        bake_texture(V, F, UV, photos, size, tile=40, cancel=lambda: len(calls) > 25,
                     progress=lambda f, m: calls.append(f))


def test_worker_threads_give_the_same_result_and_cancel(cube_scene):
    _, photos = cube_scene
    V, F, UV = build_mesh(CUBE)
    size = (GRID[0] * CELL, GRID[1] * CELL)
    one, cov_one, rep_one = bake_texture(V, F, UV, photos, size, tile=40)
    calls = []
    two, cov_two, rep_two = bake_texture(V, F, UV, photos, size, tile=40, workers=2,
                                         progress=lambda f, m: calls.append(f))
    assert np.array_equal(one, two) and np.array_equal(cov_one, cov_two)
    assert rep_one["texels_covered"] == rep_two["texels_covered"]
    assert calls[-1] == 1.0 and all(b >= a for a, b in zip(calls, calls[1:], strict=False))
    with pytest.raises(Cancelled):
        bake_texture(V, F, UV, photos, size, tile=40, workers=2, cancel=lambda: len(calls) > 25,
                     progress=lambda f, m: calls.append(f))
    with pytest.raises(InvalidInput, match="workers must be >= 1"):
        bake_texture(V, F, UV, photos, size, workers=0)


def test_occlusion_is_respected():
    """A box between camera 0 and the cube: the cube texels it hides from camera 0 are not
    painted from camera 0 (single-photo bake: they stay unseen); with all photos and the
    occluder in the mesh the cube is baked as well as without it, while leaving the occluder
    out of the mesh (so the depth test cannot know) paints it onto the cube (peer check)."""
    cams = cameras()
    quads = CUBE + occluder_for(cams[0])
    photos = [(c, render(quads, c)) for c in cams]
    W, H = GRID[0] * CELL, GRID[1] * CELL
    V, F, UV = build_mesh(quads)
    truth, inside, q, a, b = true_texture(quads, W, H)
    # ground truth of occlusion from camera 0 for every cube texel: cast from the camera
    cube_tex = inside & (q < 6)
    P = np.zeros((H, W, 3))
    for k in range(6):
        m = cube_tex & (q == k)
        c, eu, ev = (np.asarray(x, dtype=np.float64) for x in CUBE[k])
        P[m] = c + a[m][:, None] * eu + b[m][:, None] * ev
    pts = P[cube_tex]
    C = cams[0].center
    d = pts - C
    dist = np.linalg.norm(d, axis=1)
    hit_quad, _, _, hit_dist = cast(quads, np.broadcast_to(C, d.shape).copy(), d / dist[:, None])
    hidden_by_occluder = (hit_quad >= 6) & (hit_dist < dist - 1e-6)
    assert hidden_by_occluder.sum() > 100  # the occluder hides a real part of the cube

    _, cov0, _ = bake_texture(V, F, UV, photos[:1], (W, H))
    painted = cov0[cube_tex] > 0
    assert np.count_nonzero(painted & hidden_by_occluder) == 0
    # ... while the texels camera 0 does see (front-facing, not hidden) are painted from it
    assert np.count_nonzero(painted & ~hidden_by_occluder) > 500

    tex, cov, _ = bake_texture(V, F, UV, photos, (W, H))
    seen = _seen_texels(cov, inside, q, range(5))
    with_occluder = psnr(tex[seen], truth[seen])
    assert with_occluder >= 45, with_occluder  # measured 63 dB; 15 dB without the occluder
    Vc, Fcube, UVc = build_mesh(CUBE)
    tex_bad, cov_bad, _ = bake_texture(Vc, Fcube, UVc, photos, (W, H))
    seen_bad = _seen_texels(cov_bad, inside, q, range(5))
    without = psnr(tex_bad[seen_bad], truth[seen_bad])
    assert without < with_occluder - 5, (without, with_occluder)


def test_pad_seams_fills_a_band_only():
    tex = np.zeros((40, 30, 1), dtype=np.float32)
    filled = np.zeros((40, 30), dtype=bool)
    tex[10:20, 10:20] = 1.0
    filled[10:20, 10:20] = True
    a = tex.copy()
    fa = pad_seams(a, filled, 3)
    # 4-neighbour dilation by 3 texels: a diamond-rounded square of side 16
    assert fa[7:23, 10:20].all() and fa[10:20, 7:23].all() and not fa[6, 15] and not fa[15, 23]
    assert np.allclose(a[fa], 1.0)


def test_bad_input_messages(cube_scene):
    _, photos = cube_scene
    V, F, UV = build_mesh(CUBE)
    with pytest.raises(InvalidInput, match="unwrap"):
        bake_texture(V, F, UV[:, :2], photos, (64, 64))
    with pytest.raises(InvalidInput, match="mode"):
        bake_texture(V, F, UV, photos, (64, 64), mode="median")
    with pytest.raises(InvalidInput, match="faces index"):
        bake_texture(V, F + 100, UV, photos, (64, 64))


def test_mesh_without_uvs_atlas_then_bake(cube_scene):
    """No UVs: atlas_uvs unwraps (one chart per triangle) and the bake still matches the truth,
    evaluated at each texel's 3D point through the analytic texture of its face."""
    from solver.mesh import atlas_uvs
    from solver.raster import rasterize

    _, photos = cube_scene
    V, F, _ = build_mesh(CUBE)
    UV = atlas_uvs(V, F, margin=0.06)
    W = H = 256
    tex, cov, rep = bake_texture(V, F, UV, photos, (W, H))
    tri_uv = np.stack([UV[..., 0] * W, (1 - UV[..., 1]) * H], axis=-1)
    face, col, row, bary = (np.concatenate(x) for x in zip(*rasterize(tri_uv, (0, 0, W, H)), strict=True))
    # interior texels only (>= ~1 texel from the chart's edges), seen, on the five seen quads
    inner = bary.min(axis=1) > 0.08
    quad = face // 2
    X = np.einsum("nk,nkd->nd", bary, V[F[face]])
    truth = np.zeros((len(face), 3))
    for k in range(5):
        m = quad == k
        c, eu, ev = (np.asarray(x, dtype=np.float64) for x in CUBE[k])
        truth[m] = quad_texture(k, (X[m] - c) @ eu / (eu @ eu), (X[m] - c) @ ev / (ev @ ev))
    sel = inner & (quad < 5) & (cov[row, col] > 0)
    assert sel.sum() > 3000
    value = psnr(tex[row[sel], col[sel]], truth[sel])
    assert value >= 45, value
    assert sorted(rep["unseen_faces"].tolist()) == [10, 11]


def test_rasterize_partitions_a_triangulated_square():
    """Every pixel centre of a triangulated square is covered, the barycentrics reproduce it,
    and with tiny batches (budget) the result is the same set."""
    from scipy.spatial import Delaunay

    from solver.raster import first_per_pixel, rasterize

    rng = np.random.default_rng(7)
    pts = np.vstack([[[0, 0], [37, 0], [37, 29], [0, 29]], rng.uniform(0, [37, 29], size=(25, 2))])
    tri = pts[Delaunay(pts).simplices]
    for budget in (1 << 20, 50):
        face, col, row, bary = (np.concatenate(x) for x in zip(*rasterize(tri, (0, 0, 37, 29), budget=budget),
                                                                 strict=True))
        pix = row * 37 + col
        assert np.array_equal(np.unique(pix), np.arange(37 * 29))
        centre = np.einsum("nk,nkd->nd", bary, tri[face])
        assert np.allclose(centre, np.stack([col + 0.5, row + 0.5], axis=1))
        assert len(first_per_pixel(pix, -face)) == 37 * 29
    # a window only yields its own pixels
    _, col, row, _ = (np.concatenate(x) for x in zip(*rasterize(tri, (5, 3, 20, 11)), strict=True))
    assert col.min() >= 5 and col.max() < 20 and row.min() >= 3 and row.max() < 11


def test_depth_buffer_keeps_the_nearest_face():
    from solver.raster import depth_buffer

    big = np.array([[[0.0, 0.0], [20.0, 0.0], [0.0, 20.0]]])
    small = np.array([[[2.0, 2.0], [8.0, 2.0], [2.0, 8.0]]])
    tri = np.concatenate([small, big])
    depth = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    buf = depth_buffer(tri, depth, 24, 24)
    assert buf[3, 3] == 1.0 and buf[12, 3] == 2.0 and np.isinf(buf[20, 20])
    # perspective-correct: 1/z is affine over the face
    ramp = depth_buffer(big, np.array([[1.0, 3.0, 1.0]]), 24, 24)
    a = 10.5 / 20.0  # affine coordinate of the centre of pixel (10, 0) along the z = 3 edge
    assert np.isclose(ramp[0, 10], 1.0 / ((1.0 - a) / 1.0 + a / 3.0), rtol=1e-12)


def test_faces_crossing_the_camera_plane_still_occlude():
    """An interior: a table top that reaches behind the camera (crossing its plane, as a room's
    walls and furniture do) hides the floor under it. The depth buffer clips such faces at the
    near plane instead of leaving them out, so the hidden floor is not painted with the table."""
    floor = ((-3.0, -2.0, 0.0), (6.0, 0.0, 0.0), (0.0, 10.0, 0.0))
    table = ((-0.6, -1.0, 0.8), (1.2, 0.0, 0.0), (0.0, 2.2, 0.0))
    quads = [floor, table]
    K = intrinsic_matrix(200.0, 200.0, 160.0, 120.0)
    cam = camera_looking_at([0.0, 0.0, 1.5], [0.0, 4.0, 0.0], K, width=320, height=240)
    depth = (np.array([[-0.6, -1.0, 0.8], [0.6, -1.0, 0.8]]) - cam.center) @ cam.R[2]
    assert (depth < 0).all()  # the table's back edge is behind the camera
    photo = render(quads, cam)
    W, H = GRID[0] * CELL, GRID[1] * CELL
    V, F, UV = build_mesh(quads)
    truth, inside, q, a, b = true_texture(quads, W, H)
    floor_tex = inside & (q == 0)
    c, eu, ev = (np.asarray(x, dtype=np.float64) for x in floor)
    pts = c + a[floor_tex][:, None] * eu + b[floor_tex][:, None] * ev
    d = pts - cam.center
    dist = np.linalg.norm(d, axis=1)
    hit_quad, _, _, hit_dist = cast(quads, np.broadcast_to(cam.center, d.shape).copy(), d / dist[:, None])
    under_table = (hit_quad == 1) & (hit_dist < dist - 1e-6)
    assert under_table.sum() > 50
    _, cov, _ = bake_texture(V, F, UV, [(cam, photo)], (W, H))
    painted = cov[floor_tex] > 0
    assert np.count_nonzero(painted & under_table) <= 0.02 * under_table.sum()
    # measured: 0 of the 324 hidden texels painted (108 when crossing faces were left out of the
    # depth buffer), 910 visible ones painted (162 before the slope-scaled depth slack: the oblique
    # floor, now in the buffer, hid itself)
    assert np.count_nonzero(painted & ~under_table) > 600
