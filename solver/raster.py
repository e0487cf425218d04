"""Triangle rasterisation on a pixel grid, vectorised over faces and pixels (notes 3.1-3.2).

Shared by the texture bake (faces rasterised in UV space to texels) and by the per-photo
depth buffers (faces rasterised in a photo's image). Pixel convention of the contract: origin
at the top-left corner, the centre of pixel ``(i, j)`` (column i, row j) at ``(i + 0.5, j + 0.5)``.
A pixel is covered by a triangle when its centre is inside it (edges included, so a centre on
a shared edge is reported for both faces; callers resolve such duplicates).
"""

import numpy as np

# candidate pixels (bounding-box pixels) handled at once; ~60 bytes each in the temporaries
DEFAULT_BUDGET = 1 << 21


def barycentric(points, tri):
    """Affine coordinates of eq. 145-148 as barycentrics ``(n, 3)`` = ``(1 - a - b, a, b)``.

    ``points (n, 2)`` and ``tri (n, 3, 2)`` (one triangle per point). Degenerate triangles
    (D = 0, eq. 148) give NaN.
    """
    p1, p2, p3 = tri[:, 0], tri[:, 1], tri[:, 2]
    e2 = p2 - p1
    e3 = p3 - p1
    D = e2[:, 0] * e3[:, 1] - e2[:, 1] * e3[:, 0]
    d = points - p1
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(D != 0, 1.0 / D, np.nan)
        # eq. 147: (alpha, beta) = 1/D [[y3 - y1, x1 - x3], [y1 - y2, x2 - x1]] (x - x1, y - y1)
        alpha = (e3[:, 1] * d[:, 0] - e3[:, 0] * d[:, 1]) * inv
        beta = (-e2[:, 1] * d[:, 0] + e2[:, 0] * d[:, 1]) * inv
    return np.stack([1.0 - alpha - beta, alpha, beta], axis=1)


def _face_batches(counts, budget):
    """Split faces into consecutive batches whose candidate-pixel counts sum to <= budget."""
    csum = np.cumsum(counts)
    start = 0
    n = len(counts)
    while start < n:
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + budget, side="right"))
        stop = max(stop, start + 1)  # a single face larger than the budget goes alone
        yield start, min(stop, n)
        start = stop


def _row_spans(tri_xy, sf, srow, cmin, cmax):
    """Columns ``[start, stop)`` that can hold covered pixel centres, per (face, row) span.

    ``sf (n,)`` face and ``srow (n,)`` row of each span (rows inside the face's bounding box).
    The triangle's x-extent on the row's centre line is widened by one pixel on each side, so
    the exact inside test that follows (barycentric, with tolerance) decides every pixel as if
    the whole bounding box had been tested; it only skips pixels far outside the triangle.
    """
    y = srow + 0.5
    xs, ys = tri_xy[sf, :, 0], tri_xy[sf, :, 1]
    xb, yb = np.roll(xs, -1, axis=1), np.roll(ys, -1, axis=1)  # the edges (k, k + 1)
    dy = yb - ys
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (y[:, None] - ys) / dy
    valid = (dy != 0) & (t >= -1e-9) & (t <= 1 + 1e-9)
    x = xs + np.clip(np.where(valid, t, 0.0), 0.0, 1.0) * (xb - xs)
    lo = np.where(valid, x, np.inf).min(axis=1)
    hi = np.where(valid, x, -np.inf).max(axis=1)
    none = ~valid.any(axis=1)  # cannot happen for a proper triangle; then test the whole row
    lo, hi = np.where(none, -np.inf, lo), np.where(none, np.inf, hi)
    c0, c1 = cmin[sf], cmax[sf]
    start = np.clip(np.ceil(np.clip(lo, c0 - 2.0, c1 + 2.0) - 0.5) - 1, c0, c1).astype(np.int64)
    stop = np.clip(np.floor(np.clip(hi, c0 - 2.0, c1 + 2.0) - 0.5) + 2, c0, c1).astype(np.int64)
    return start, np.maximum(stop - start, 0)


def rasterize(tri_xy, window, *, budget=DEFAULT_BUDGET, tolerance=1e-9):
    """Pixels covered by triangles ``tri_xy (F, 3, 2)`` (pixel coordinates) inside ``window``.

    ``window = (col0, row0, col1, row1)``: the half-open block of pixels considered. Yields
    ``(face, col, row, bary)`` batches: ``face (n,)`` indices into ``tri_xy``, ``col, row (n,)``
    integer pixel indices, ``bary (n, 3)`` barycentric coordinates of the pixel centre (eq.
    145-148; the arithmetic of :func:`barycentric`, with the per-face terms computed once).
    Faces are enumerated by their bounding boxes in batches of at most ``budget`` candidate
    pixels, so memory stays bounded whatever the triangle sizes; within a face only the
    pixels near each row's span are tested (about half a bounding box is outside a triangle).
    Degenerate or non-finite triangles cover nothing.
    """
    tri_xy = np.asarray(tri_xy, dtype=np.float64)
    c0, r0, c1, r1 = (int(v) for v in window)
    if tri_xy.shape[0] == 0 or c1 <= c0 or r1 <= r0:
        return
    finite = np.isfinite(tri_xy).all(axis=(1, 2))
    lo = np.where(finite[:, None], tri_xy.min(axis=1), 0.0)
    hi = np.where(finite[:, None], tri_xy.max(axis=1), -1.0)
    # pixels whose centre (i + 0.5) can lie in [lo, hi]
    cmin = np.clip(np.ceil(lo[:, 0] - 0.5), c0, c1).astype(np.int64)
    cmax = np.clip(np.floor(hi[:, 0] - 0.5) + 1, c0, c1).astype(np.int64)
    rmin = np.clip(np.ceil(lo[:, 1] - 0.5), r0, r1).astype(np.int64)
    rmax = np.clip(np.floor(hi[:, 1] - 0.5) + 1, r0, r1).astype(np.int64)
    w = np.maximum(cmax - cmin, 0)
    h = np.maximum(rmax - rmin, 0)
    w[~finite] = 0
    counts = w * h
    faces = np.flatnonzero(counts)
    if faces.size == 0:
        return
    counts = counts[faces]
    # the per-face terms of eq. 147 (same operations as barycentric(), so the same bits)
    p1 = tri_xy[:, 0]
    e2 = tri_xy[:, 1] - p1
    e3 = tri_xy[:, 2] - p1
    D = e2[:, 0] * e3[:, 1] - e2[:, 1] * e3[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(D != 0, 1.0 / D, np.nan)
    for a, b in _face_batches(counts, budget):
        sel = faces[a:b]
        hh = h[sel]
        sf = np.repeat(sel, hh)  # one span per (face, row) of the bounding box
        srow = rmin[sf] + np.arange(sf.size, dtype=np.int64) - np.repeat(np.cumsum(hh) - hh, hh)
        start, sw = _row_spans(tri_xy, sf, srow, cmin, cmax)
        span = np.repeat(np.arange(sf.size), sw)
        col = start[span] + np.arange(span.size, dtype=np.int64) - np.repeat(np.cumsum(sw) - sw, sw)
        row = srow[span]
        face = sf[span]
        dx = (col + 0.5) - p1[face, 0]
        dy = (row + 0.5) - p1[face, 1]
        with np.errstate(invalid="ignore"):
            alpha = (e3[face, 1] * dx - e3[face, 0] * dy) * inv[face]
            beta = (-e2[face, 1] * dx + e2[face, 0] * dy) * inv[face]
            gamma = 1.0 - alpha - beta
            inside = (gamma >= -tolerance) & (alpha >= -tolerance) & (beta >= -tolerance)
        if inside.any():
            bary = np.stack([gamma[inside], alpha[inside], beta[inside]], axis=1)
            yield face[inside], col[inside], row[inside], bary


def first_per_pixel(pixel, key):
    """Indices of the entries with the smallest ``key`` for each distinct ``pixel`` id.

    Used as a z-buffer (key = depth) and to make duplicate coverage deterministic (key = -face).
    """
    order = np.lexsort((key, pixel))
    p = pixel[order]
    first = np.ones(p.size, dtype=bool)
    first[1:] = p[1:] != p[:-1]
    return order[first]


def depth_buffer(tri_xy, tri_depth, width, height, *, budget=DEFAULT_BUDGET):
    """Z-buffer ``(height, width)`` float64 of the camera depth of the nearest face per pixel.

    ``tri_xy (F, 3, 2)`` pixel coordinates of the vertices in the buffer's grid, ``tri_depth
    (F, 3)`` their camera depths (> 0). Depth is interpolated perspective-correctly (``1/z`` is
    affine in the image). Pixels covered by no face hold ``inf``.
    """
    buf = np.full(height * width, np.inf)
    inv_depth = 1.0 / np.asarray(tri_depth, dtype=np.float64)
    for face, col, row, bary in rasterize(tri_xy, (0, 0, width, height), budget=budget):
        z = 1.0 / np.einsum("nk,nk->n", bary, inv_depth[face])
        # unbuffered minimum per pixel (NumPy >= 1.25 runs ufunc.at fast; a sort was 50x slower)
        np.minimum.at(buf, row * width + col, z)
    return buf.reshape(height, width)
