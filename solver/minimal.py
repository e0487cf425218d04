"""Minimal solvers for two-view relations, batched over many samples at once (for RANSAC).

Every function takes a stack of ``B`` minimal samples and returns the candidate models of all
of them in one array, with ``owner`` telling which sample each candidate came from. Samples
that are degenerate (a singular system, no real root) simply contribute no candidate, so the
caller never sees NaN. Points are expected already conditioned (Hartley-normalised, entries of
order 1): the single-sample public functions (:func:`~.homography.fit_homography`,
:func:`~.fundamental.fundamental_7point`) do that themselves; RANSAC normalises all points once
(except for homographies: the closed-form 4-point solver is exact in pixels too).

* :func:`homography_4point_batch`: the homography of exactly 4 pairs (the DLT of notes 1.8,
  eq. 37-41, has the same solution) in closed form through the projective frames of the two
  quadruples, with the degeneracy and orientation tests on the same triangle areas.
* :func:`fundamental_7point_batch`: Hartley & Zisserman 11.1.2, ``det(F1 + a F2) = 0``, with
  the cubic solved in closed form, batched (:func:`fundamental_7point_rows` from precomputed
  8-point rows).
* :func:`sample_orientation_ok`: the cheap degeneracy test of a 4-point homography sample
  (collinear triples; triangle orientations flipped between the images, Chum & Matas 2005).
"""

import numpy as np

# Triples of a 4-point sample: every triangle whose orientation the oriented test compares.
_TRIPLES = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])


def _triangle_areas(p):
    """Signed doubled areas ``(B, 4)`` of the four triangles of 4-point samples ``p (B, 4, 2)``,
    and the products of their two edge lengths (to make a scale-free collinearity test)."""
    a = p[:, _TRIPLES[:, 1]] - p[:, _TRIPLES[:, 0]]
    b = p[:, _TRIPLES[:, 2]] - p[:, _TRIPLES[:, 0]]
    area = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return area, np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)


def sample_orientation_ok(src, dst, min_sine=1e-3):
    """Which 4-point samples ``src, dst (B, 4, 2)`` can give a plausible homography, ``(B,) bool``.

    Refused: a triangle of three sample points that is (nearly) degenerate in either image (the
    sine of its angle at the first vertex below ``min_sine``: three points on one line do not
    fix a homography), and samples whose four triangles do not all keep or all flip their
    orientation between the images. A homography multiplies every triangle's signed area by
    ``det(H) / (w_i w_j w_k)`` (``w`` the third homogeneous coordinate of the mapped points),
    whose sign is the same for all triangles when the points lie on one side of the line sent
    to infinity, as they do for any photographed plane (Chum & Matas, "Randomized RANSAC with
    T(d,d) test" / the oriented constraint of USAC). Such samples are mismatches for certain.
    """
    area_s, scale_s = _triangle_areas(src)
    area_d, scale_d = _triangle_areas(dst)
    thin = (np.abs(area_s) <= min_sine * scale_s) | (np.abs(area_d) <= min_sine * scale_d)
    sign = np.sign(area_s) * np.sign(area_d)
    same = (sign == sign[:, :1]).all(axis=1)
    return same & ~thin.any(axis=1)


def homography_4point_batch(src, dst, oriented=False, min_sine=1e-3):
    """Homographies of ``B`` 4-point samples, ``dst ~ H @ [src; 1]``.

    ``src, dst`` are ``(B, 4, 2)`` coordinates (conditioned or pixels: the method is exact
    interpolation, invariant to both). Returns ``(H (K, 3, 3), owner (K,))`` with at most one
    ``H`` per sample, of unit Frobenius norm. Closed form through the projective frames of the
    two quadruples (Hartley & Zisserman 2.3 / A4.1 "four points map to the canonical basis";
    the DLT of notes 1.8, eq. 37-41, has the same solution on exactly 4 pairs): with
    ``q_1 = p_2 x p_3, q_2 = p_3 x p_1, q_3 = p_1 x p_2`` (homogeneous ``p_i``) the map
    ``src -> dst`` is ``H = sum_i s_i p'_i q_i^T`` with ``s_i = (p'_4 . q'_i) / (p_4 . q_i)``,
    about 20 elementwise operations per batch instead of an 8 x 8 solve per sample.

    The scalars ``p_4 . q_i`` and ``p_1 . q_1`` are the doubled signed areas of the sample's four
    triangles, so the sample tests of :func:`sample_orientation_ok` come almost for free: with
    ``oriented=True`` samples with a (nearly) collinear triple in either image (doubled area at
    most ``min_sine`` x the squared diagonal of its bounding box) and samples whose triangles do not
    all keep or all flip orientation between the images give no ``H`` (RANSAC's use). Without,
    only exactly degenerate samples (a zero area: no unique ``H``) are dropped.
    """

    # both images at once, (2, B, ...): half the NumPy calls. q_i as rows of Q (2, B, 3, 3) and
    # the doubled signed areas of the triangles (2, 3, 4), (3, 1, 4), (1, 2, 4) (= p_4 . q_i)
    # and (1, 2, 3), written out (np.cross is slow for small stacks)
    p = np.stack([src, dst])
    x1, x2, x3, x4 = p[:, :, 0, 0], p[:, :, 1, 0], p[:, :, 2, 0], p[:, :, 3, 0]
    y1, y2, y3, y4 = p[:, :, 0, 1], p[:, :, 1, 1], p[:, :, 2, 1], p[:, :, 3, 1]
    Q = np.empty(p.shape[:2] + (3, 3))
    Q[..., 0, 0], Q[..., 0, 1], Q[..., 0, 2] = y2 - y3, x3 - x2, x2 * y3 - x3 * y2
    Q[..., 1, 0], Q[..., 1, 1], Q[..., 1, 2] = y3 - y1, x1 - x3, x3 * y1 - x1 * y3
    Q[..., 2, 0], Q[..., 2, 1], Q[..., 2, 2] = y1 - y2, x2 - x1, x1 * y2 - x2 * y1
    area = np.empty(p.shape[:2] + (4,))
    area[..., :3] = Q[..., 0] * x4[..., None] + Q[..., 1] * y4[..., None] + Q[..., 2]
    area[..., 3] = Q[..., 0, 0] * x1 + Q[..., 0, 1] * y1 + Q[..., 0, 2]
    if oriented:  # the squared diagonal of the sample's bounding box: the collinearity scale
        extent = p.max(axis=2) - p.min(axis=2)  # (2, B, 2)
        scale = (extent * extent).sum(axis=2)
        ok = ~(np.abs(area) <= min_sine * scale[..., None]).any(axis=(0, 2))
        sign = np.sign(area[0]) * np.sign(area[1])
        ok &= (sign == sign[:, :1]).all(axis=1)
    else:
        ok = ~(area == 0).any(axis=(0, 2))
    owner = np.flatnonzero(ok)
    s = area[1, ok, :3] / area[0, ok, :3]  # s_i = (p'_4 . q'_i) / (p_4 . q_i): (K, 3)
    Pd = np.ones((len(owner), 3, 3))  # columns p'_1, p'_2, p'_3
    Pd[:, :2, :] = np.swapaxes(dst[ok, :3], 1, 2)
    H = Pd @ (s[:, :, None] * Q[0, ok])
    H /= np.linalg.norm(H, axis=(1, 2), keepdims=True)
    finite = np.isfinite(H).all(axis=(1, 2))
    return H[finite], owner[finite]


def _det3(M):
    """Determinants of stacked 3 x 3 matrices ``(K, 3, 3)``, by the explicit formula."""
    return (M[:, 0, 0] * (M[:, 1, 1] * M[:, 2, 2] - M[:, 1, 2] * M[:, 2, 1])
            - M[:, 0, 1] * (M[:, 1, 0] * M[:, 2, 2] - M[:, 1, 2] * M[:, 2, 0])
            + M[:, 0, 2] * (M[:, 1, 0] * M[:, 2, 1] - M[:, 1, 1] * M[:, 2, 0]))


# det(A + a B) is a cubic in a: its values at a = -1, 0, 1, 2 fix the coefficients through
# this inverse Vandermonde matrix (rows: c3, c2, c1, c0).
_CUBIC_FROM_VALUES = np.linalg.inv(np.vander(np.array([-1.0, 0.0, 1.0, 2.0]), 4))


def cubic_det_coefficients_batch(A, B):
    """``(c3, c2, c1, c0)`` of ``det(A + a B)`` for stacks ``A, B (K, 3, 3)``, shape ``(K, 4)``.

    Exact (the determinant is a cubic polynomial in ``a``): interpolated from its values at
    four points, which costs four explicit 3 x 3 determinants.
    """
    values = np.stack([_det3(A + a * B) for a in (-1.0, 0.0, 1.0, 2.0)], axis=1)
    return values @ _CUBIC_FROM_VALUES.T


def real_cubic_roots(coeffs):
    """Real roots of cubics ``coeffs (K, 4)`` (leading first, leading != 0), in closed form.

    Returns ``(roots (K, 3), real (K, 3) bool)``: Cardano's formula where the discriminant
    leaves one real root, the trigonometric form where there are three; two Newton steps on the
    original cubic polish each root. (``numpy.linalg.eigvals`` of the companion matrices gives
    the same roots but costs several times more for stacks of 3 x 3 matrices.)
    """
    a, b, c = (coeffs[:, 1:] / coeffs[:, :1]).T
    p = b - a * a / 3.0
    q = 2.0 * a**3 / 27.0 - a * b / 3.0 + c
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3
    one = disc > 0
    sq = np.sqrt(np.where(one, disc, 0.0))
    cardano = np.cbrt(-q / 2.0 + sq) + np.cbrt(-q / 2.0 - sq)
    safe_p = np.where(p < 0, p, -1.0)
    r = 2.0 * np.sqrt(-safe_p / 3.0)
    phi = np.arccos(np.clip(3.0 * q / (2.0 * safe_p) * np.sqrt(-3.0 / safe_p), -1.0, 1.0))
    trig = r[:, None] * np.cos((phi[:, None] - 2.0 * np.pi * np.arange(3)) / 3.0)
    roots = np.where(one[:, None], cardano[:, None], trig) - a[:, None] / 3.0
    real = np.ones_like(roots, dtype=bool)
    real[one, 1:] = False  # one real root only
    for _ in range(2):
        f = ((roots + a[:, None]) * roots + b[:, None]) * roots + c[:, None]
        df = (3.0 * roots + 2.0 * a[:, None]) * roots + b[:, None]
        step = np.where(df != 0, f / np.where(df != 0, df, 1.0), 0.0)
        roots = roots - step
    real &= np.isfinite(roots)
    return roots, real


def null_space_two(A):
    """Two vectors spanning the null space of ``A (B, 7, 9)``, as ``(B, 9)`` each, and a mask.

    Fixing the last two unknowns to (1, 0) and (0, 1) turns the homogeneous system into a
    7 x 7 solve with two right-hand sides (10x cheaper than a batched SVD). Samples whose 7 x 7
    block is singular or nearly so are masked out (a measure-zero event for a non-degenerate
    sample).
    """
    M, rhs = A[:, :, :7], -A[:, :, 7:]
    try:
        X = np.linalg.solve(M, rhs)  # (B, 7, 2)
        ok = np.ones(A.shape[0], dtype=bool)
    except np.linalg.LinAlgError:  # an exactly singular sample fails the whole stack: drop it
        ok = np.abs(np.linalg.det(M)) > 1e-12 * np.prod(np.linalg.norm(M, axis=2), axis=1)
        X = np.zeros((A.shape[0], 7, 2))
        if ok.any():
            X[ok] = np.linalg.solve(M[ok], rhs[ok])
    ok &= np.isfinite(X).all(axis=(1, 2)) & (np.abs(X).max(axis=(1, 2)) < 1e8)
    n1 = np.zeros((A.shape[0], 9))
    n2 = np.zeros((A.shape[0], 9))
    n1[:, :7], n1[:, 7] = X[:, :, 0], 1.0
    n2[:, :7], n2[:, 8] = X[:, :, 1], 1.0
    return n1, n2, ok


def fundamental_7point_batch(x1, x2):
    """All fundamental matrices of ``B`` 7-pair samples, ``x2^T F x1 = 0``.

    ``x1, x2`` are ``(B, 7, 2)`` conditioned coordinates. Returns ``(F (K, 3, 3), owner (K,))``
    with 1 to 3 candidates per non-degenerate sample, each of unit Frobenius norm. The cubic
    ``det(F1 + a F2)`` is written in whichever chart has the larger leading coefficient (so no
    root is lost at infinity), as :func:`~.fundamental.fundamental_7point` does.
    """
    B = x1.shape[0]
    h1 = np.concatenate([x1, np.ones((B, 7, 1))], axis=2)
    h2 = np.concatenate([x2, np.ones((B, 7, 1))], axis=2)
    return fundamental_7point_rows((h2[:, :, :, None] * h1[:, :, None, :]).reshape(B, 7, 9))


def fundamental_7point_rows(A):
    """:func:`fundamental_7point_batch` from the 8-point rows ``A (B, 7, 9)`` of the samples
    (row ``h2 (x) h1`` of a pair, conditioned coordinates): RANSAC computes the rows of all
    pairs once and gathers them per sample."""
    f1, f2, ok = null_space_two(A)
    F1, F2 = f1[ok].reshape(-1, 3, 3), f2[ok].reshape(-1, 3, 3)
    samples = np.flatnonzero(ok)
    # det(F1 + a F2) = c3 a^3 + ... + c0 with c3 = det F2, c0 = det F1; the chart F2 + b F1 has
    # the reversed coefficients, so one interpolation serves both charts
    coeffs = cubic_det_coefficients_batch(F1, F2)
    swap = np.abs(coeffs[:, 3]) > np.abs(coeffs[:, 0])  # |det F1| > |det F2|: use F2 + b F1
    coeffs = np.where(swap[:, None], coeffs[:, ::-1], coeffs)
    good = np.abs(coeffs[:, 0]) > 1e-300
    roots, real = real_cubic_roots(coeffs[good])
    which, k = np.nonzero(real)
    idx = np.flatnonzero(good)[which]
    # F = F1 + a F2, or in the other chart F2 + b F1: the scalar weights of F1 and F2 per root
    # (cheaper than choosing between the 3 x 3 matrices)
    r = roots[which, k]
    sw = swap[idx]
    F = np.where(sw, r, 1.0)[:, None, None] * F1[idx]
    F += np.where(sw, 1.0, r)[:, None, None] * F2[idx]
    F /= np.linalg.norm(F, axis=(1, 2), keepdims=True)
    finite = np.isfinite(F).all(axis=(1, 2))
    return F[finite], samples[idx][finite]
