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


def rasterize(tri_xy, window, *, budget=DEFAULT_BUDGET, tolerance=1e-9):
    """Pixels covered by triangles ``tri_xy (F, 3, 2)`` (pixel coordinates) inside ``window``.

    ``window = (col0, row0, col1, row1)``: the half-open block of pixels considered. Yields
    ``(face, col, row, bary)`` batches: ``face (n,)`` indices into ``tri_xy``, ``col, row (n,)``
    integer pixel indices, ``bary (n, 3)`` barycentric coordinates of the pixel centre (eq.
    145-148). Faces are enumerated by their bounding boxes in batches of at most ``budget``
    candidate pixels, so memory stays bounded whatever the triangle sizes. Degenerate or
    non-finite triangles cover nothing.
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
    for a, b in _face_batches(counts, budget):
        sel = faces[a:b]
        cnt = counts[a:b]
        face = np.repeat(sel, cnt)
        # index of each candidate inside its face's bounding box
        offset = np.arange(face.size, dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        wf = w[face]
        col = cmin[face] + offset % wf
        row = rmin[face] + offset // wf
        centre = np.stack([col + 0.5, row + 0.5], axis=1)
        bary = barycentric(centre, tri_xy[face])
        inside = (bary >= -tolerance).all(axis=1)
        if inside.any():
            yield face[inside], col[inside], row[inside], bary[inside]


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
        pix = row * width + col
        keep = first_per_pixel(pix, z)
        pix, z = pix[keep], z[keep]
        buf[pix] = np.minimum(buf[pix], z)
    return buf.reshape(height, width)
