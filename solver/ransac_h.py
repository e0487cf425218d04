"""The lean RANSAC loop of :func:`~.ransac.ransac_homography` (LO-RANSAC, MAGSAC++ ranking).

The method is the one of :func:`~.ransac.run_ransac` for homographies (see the module
docstring of :mod:`.ransac`; robust estimation is beyond the lecture notes, which fit clean
data, 1.8 / 5.2: Hartley & Zisserman 4.7, MAGSAC++, LO+): the same samples from the same
random stream, the same MSAC screening, MAGSAC++ ranking of the three best, local optimisation
(inner LO+ samples, then sigma-consensus++) and stopping rule, with one difference: a
hypothesis whose threshold inlier set is the best model's is not locally optimised again (its
optimisation would start from the pairs the best one's started from, and the best is already
polished; on the 15 benchmark pairs x 100 seeds this changes 8 of 1500 runs, all on BostonLib,
by at most 0.01 px and never for the worse). With ``replay=True`` (for the tests) that skip is
off and the models and inlier sets are those of ``run_ransac`` with
``ransac._homography_problem`` (tests/solver/test_ransac_h.py).
It is written for few NumPy calls, because on the usual problem sizes (20 to 500 pairs)
NumPy's per-call overhead (1-3 us a call), not the arithmetic, is most of the cost:

* **One set of coordinates**: both images are Hartley-normalised once (notes 5.3.1, eq.
  240-242, both in one pass), and everything (minimal solutions, residuals, refits) works in
  the normalised coordinates. The transfer error in normalised ``dst`` units is the pixel
  error times the (isotropic) scale of ``dst``, so the threshold is scaled instead of every
  residual; only the returned ``H`` goes back to pixels.
* **Samples** (:func:`_draw_samples`): exactly ``ransac.draw_samples``' samples, with the
  redraw rounds for repeated indices replayed on one reserve draw (seven rounds at 20 pairs).
* **Component-major minimal solutions** (:func:`_solve_4point`, the closed form of
  :func:`~.minimal.homography_4point_batch` with its degeneracy and orientation tests): the
  samples are gathered as ``(4 coordinates, 4 points, B)``, so every operation runs on
  contiguous rows of both images at once, and when most samples are refused (outliers flip
  triangles: 80 % at 26 % inliers) only the others are finished.
* **Residuals** of ``K`` models: one ``(3K, 3) @ (3, n)`` product (rows component-major) and
  seven in-place ufuncs on contiguous rows.
* **Preview** (the bail-out test of ``ransac._preview``): the cut is the exact binomial
  quantile (:func:`_preview_cut`); its normal approximation keeps every model below about 30 %
  inliers. (Same results on the 15 benchmark pairs x 10 seeds; fewer full scorings.)
* **The MAGSAC++ loss and weights** (:func:`~.ransac.sigma_consensus_loss`) from a table of
  4096 nodes over ``x = r^2 / (2 sigma_max^2)`` in ``[0, k^2 / 2]``, linearly interpolated: a
  gather and a multiply-add instead of erfc, exp and a dozen ufuncs; the error is below 2e-7
  of the loss's cap and 1e-5 for the weights, far below what changes a ranking or a fit.
* **The weighted DLT** (the DLT of notes 1.8, eq. 37-41, re-weighted for the transfer error,
  :func:`_make_refit`): the 9 x 9 normal matrices of all weight vectors from one
  ``(K, 6, N) @ (N, 9)`` product, and the smallest eigenvector by inverse
  iteration from the current model (:func:`_smallest_eigenvectors`: LAPACK Cholesky and
  triangular solves for one matrix, a batched inverse for several), with ``eigh`` as the
  fallback when a matrix is not numerically positive definite (``numpy.linalg.eigh`` costs
  25-30 us per 9 x 9 matrix, batched or not).
"""

import math

import numpy as np

from .errors import DegenerateInput, NotEnoughData
from .linalg import normalize_sign_frobenius

_LUT_NODES = 4096
_LUT = {}  # the loss and weight tables, built on first use (SciPy's erfc: imported lazily)

# index maps of the 9 x 9 DLT normal matrix from the six 3 x 3 blocks (see ransac._DLT_BLOCK)
_DLT_BLOCK = np.array([[0, 1, 3], [1, 2, 4], [3, 4, 5]])
_ROW_BLOCK, _ROW_IN = np.arange(9) // 3, np.arange(9) % 3
_M_INDEX = (9 * _DLT_BLOCK[_ROW_BLOCK[:, None], _ROW_BLOCK[None, :]] + 3 * _ROW_IN[:, None] + _ROW_IN[None, :]).ravel()
_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])  # q_i = p_next(i) x p_prev(i)


def _tables():
    """The MAGSAC++ loss (``"loss"``), weight (``"w"``) and both (``"w_loss"``, ``(G, 2)``) at the
    table nodes, each with its ``"_slope"`` to the next node, and ``"per_x"``, nodes per unit of
    ``x = r^2 / (2 sigma_max^2)`` (see the module docstring)."""
    if not _LUT:
        from .ransac import _SIGMA_K, _sigma_terms

        cap = 0.5 * _SIGMA_K**2
        x = np.linspace(0.0, cap, _LUT_NODES)
        w, loss = _sigma_terms(2.0 * x, 1.0)  # sigma_max = 1: r^2 = 2 x
        w = np.maximum(w, 0.0)  # exactly 0 at the cap; no rounding below 0 just before it
        for name, v in (("loss", loss), ("w", w), ("w_loss", np.stack([w, loss], axis=1))):
            _LUT[name] = v
            _LUT[name + "_slope"] = np.append(np.diff(v, axis=0), np.zeros((1,) + v.shape[1:]), axis=0)  # flat beyond
        _LUT["per_x"] = (_LUT_NODES - 1) / cap
    return _LUT


def _lut_position(r2, per_r2):
    """Node index and fraction of squared residuals on the table grid; NaN and inf at the cap."""
    u = np.multiply(r2, per_r2)
    np.fmin(u, _LUT_NODES - 1.0, out=u)  # fmin: NaN becomes the cap too
    i = u.astype(np.intp)
    u -= i
    return i, u


def _interp(tab, slope, i, u):
    """Table values at node ``i`` plus fraction ``u``: ``tab[i] + u * slope[i]`` (a table of
    pairs ``(G, 2)`` gives both columns at once, ``(..., 2)``)."""
    out = slope[i]
    out *= u if tab.ndim == 1 else u[..., None]
    out += tab[i]
    return out


def _repeats(s):
    """Which 4-point samples ``s (4, B)`` repeat an index: a sort of the (B, 4) rows for few
    samples (three calls), six comparisons of contiguous rows for many (a sort of tiny rows
    costs ~0.1 us each: from ~50 samples on the comparisons win)."""
    if s.shape[1] <= 48:
        srt = np.sort(s.T, axis=1)
        return (srt[:, 1:] == srt[:, :-1]).any(axis=1)
    out = s[0] == s[1]
    out |= s[0] == s[2]
    out |= s[0] == s[3]
    out |= s[1] == s[2]
    out |= s[1] == s[3]
    out |= s[2] == s[3]
    return out


def _draw_samples(rng, n, count):
    """``(4, count)`` indices of 4-point samples (one per column), distinct within a sample and
    uniform over the 4-subsets: exactly the samples of ``ransac.draw_samples(rng, n, 4,
    count)`` (same random stream, so the same results as :func:`~.ransac.run_ransac`), in a
    fixed number of calls instead of one round of redraws per repeat (at n = 20 four random
    indices repeat one with probability 0.42: seven rounds for 32 samples).

    ``draw_samples`` draws ``(count, 4)`` indices and redraws the rows with a repeated index,
    ``(r, 4)`` at a time, until none is left. Consecutive ``integers`` calls continue one stream
    of 32-bit words (the generator keeps the spare half of a 64-bit draw in its state), so one
    call for a reserve of rows gives the same values as the rounds' calls; the rounds are then
    replayed on the repeat flags of the reserve (a few tiny index operations per round), and
    the generator is put where the rounds would have left it (its state restored and the rows
    used drawn again in one call). A reserve too small (rare) falls back to ``draw_samples``.
    """
    from .ransac import draw_samples

    if n <= 16:  # random keys: one call already
        return draw_samples(rng, n, 4, count).T
    if n > 64:  # repeats are rare (one or two rounds): draw_samples' own loop, its test written out
        samples = rng.integers(0, n, size=(count, 4))
        redo = np.flatnonzero(_repeats(samples.T))
        while redo.size:
            samples[redo] = rng.integers(0, n, size=(redo.size, 4))
            redo = redo[_repeats(samples[redo].T)]
        return samples.T
    bitgen = rng.bit_generator
    p_repeat = 1.0 - (n - 1) * (n - 2) * (n - 3) / n**3
    reserve = int(count * (1.0 + 1.5 * p_repeat / (1.0 - p_repeat))) + 16
    state = bitgen.state
    rows = rng.integers(0, n, size=(reserve, 4))
    repeat = _repeats(rows.T)
    source = np.arange(count)  # the reserve row that ends up as each sample
    pending = np.flatnonzero(repeat[:count])
    used = count
    while pending.size:
        k = pending.size
        if used + k > reserve:
            bitgen.state = state
            return draw_samples(rng, n, 4, count).T
        source[pending] = np.arange(used, used + k)
        pending = pending[repeat[used:used + k]]
        used += k
    bitgen.state = state
    rng.integers(0, n, size=(used, 4))  # leaves the generator where the old rounds did (buffered half included)
    return rows[source].T


def _preview_cut(ratio, size):
    """The smallest support on a random subset of ``size`` pairs that a model with the inlier
    ratio ``ratio`` reaches with probability above 99.7 % (the binomial quantile, exact: its
    normal approximation less one, the rule of ``ransac._preview``, keeps every model at low
    ratios: at 26 % inliers its cut is below 0 and the exact one 2)."""
    if ratio <= 0.0:
        return 0
    if ratio >= 1.0:
        return size
    cdf, term = 0.0, (1.0 - ratio) ** size
    for c in range(size + 1):
        cdf += term
        if cdf > 0.003:
            return c
        term *= (size - c) / (c + 1) * ratio / (1.0 - ratio)
    return size


def _residuals(H, S, D):
    """Squared transfer errors ``(K, n)`` of models ``H (K, 9)`` (flattened, normalised
    coordinates) for homogeneous sources ``S (3, n)`` and targets ``D (2, n)``. A pair mapped to
    infinity gives inf or NaN, which every consumer counts as an outlier (``<``, fmin, the
    table lookup); run inside ``np.errstate`` (the caller)."""
    K = H.shape[0]
    if K == 1:  # fewest calls
        p = (H.reshape(3, 3) @ S)[None]
        e = p[:, :2]
        e /= p[:, 2:3]
        e -= D
        e *= e
        return e[:, 0] + e[:, 1]
    # many models: the rows of the K models' H component-major, so that the product's
    # (3, K, n) blocks are contiguous and every ufunc runs in place on plain rows (2-3x faster
    # than broadcasting over a (K, 3, n) layout: at 300 x 194 pairs the arithmetic, not the
    # call overhead, is the cost)
    p = (np.ascontiguousarray(H.reshape(K, 3, 3).transpose(1, 0, 2)).reshape(3 * K, 3) @ S).reshape(3, K, -1)
    inv_w = np.divide(1.0, p[2], out=p[2])
    ex = np.multiply(p[0], inv_w, out=p[0])
    ex -= D[0]
    ey = np.multiply(p[1], inv_w, out=p[1])
    ey -= D[1]
    ex *= ex
    ey *= ey
    ex += ey
    return ex


def _solve_4point(G, min_sine=1e-3):
    """Homographies of ``B`` 4-point samples gathered component-major, ``G (4, 4, B)`` =
    (``x, y`` of the source, ``x, y`` of the target) x (the sample's 4 points) x samples.

    The closed form of :func:`~.minimal.homography_4point_batch` (``H = sum_i s_i p'_i q_i^T``
    with ``q_i`` the cross products of the other two of the first three points and ``s_i`` a
    ratio of doubled triangle areas) and its ``oriented=True`` tests: no model for a sample
    with a (nearly) collinear triple in either image (doubled area at most ``min_sine`` x the
    squared diagonal of the sample's bounding box) or whose four triangles do not all keep or
    all flip their orientation. Returns ``H (K, 9)`` flattened, not normalised (the residuals
    do not care; the refits normalise).
    """
    B = G.shape[2]
    Ga, Gb = G[:, _NEXT], G[:, _PREV]  # (4, 3, B)
    # q_i (components x, y, 1 of p_a x p_b) of both images: Q (3 components, 2 images, 3, B)
    Q = np.empty((3, 2, 3, B))
    np.subtract(Ga[1::2], Gb[1::2], out=Q[0])
    np.subtract(Gb[0::2], Ga[0::2], out=Q[1])
    np.multiply(Ga[0::2], Gb[1::2], out=Q[2])
    Q[2] -= Gb[0::2] * Ga[1::2]
    X, Y = G[0::2], G[1::2]  # (2 images, 4 points, B)
    # doubled signed areas p_4 . q_i (triangles (2,3,4), (3,1,4), (1,2,4)) and p_1 . q_1 = (1,2,3)
    area = np.empty((2, 4, B))
    a3 = area[:, :3]
    np.multiply(Q[0], X[:, 3:4], out=a3)
    a3 += Q[1] * Y[:, 3:4]
    a3 += Q[2]
    area[:, 3] = Q[0, :, 0] * X[:, 0] + Q[1, :, 0] * Y[:, 0] + Q[2, :, 0]
    extent = G.max(axis=1) - G.min(axis=1)  # (4, B)
    extent *= extent
    rel = area / (extent[0::2] + extent[1::2])[:, None]  # area / squared diagonal (NaN: all one point)
    ok = np.abs(rel).min(axis=(0, 1)) > min_sine  # (NaN: refused too)
    prod = rel[0] * rel[1]  # orientation kept (> 0) or flipped (< 0), per triangle ...
    ok &= (prod[1:] * prod[0] > 0).all(axis=0)  # ... the same for all four (none is 0 where ok)
    Qs, area, Pd = Q[:, 0], area[:, :3], G[2:4, :3]  # what the rest needs: source q_i, areas, p'_i
    K = int(np.count_nonzero(ok))
    if K < 0.7 * B:  # many refused samples (outliers flip triangles): finish only the others
        Qs, area, Pd, B = Qs[..., ok], area[..., ok], Pd[..., ok], K
        ok = slice(None)
    sQ = Qs * (area[1] / area[0])  # s_i q_i of the source: (3 components, 3, B)
    # H = sum_i p'_i (s_i q_i)^T, p'_i = (x'_i, y'_i, 1): three terms written out (a sum over a
    # middle axis costs more than the five ufuncs)
    H = np.empty((3, 3, B))
    Hxy = H[:2]
    np.multiply(Pd[:, None, 0], sQ[None, :, 0], out=Hxy)
    Hxy += Pd[:, None, 1] * sQ[None, :, 1]
    Hxy += Pd[:, None, 2] * sQ[None, :, 2]
    np.add(sQ[:, 0], sQ[:, 1], out=H[2])
    H[2] += sQ[:, 2]
    return H.reshape(9, B).T[ok]


_LAPACK = []


def _lapack():
    """SciPy's LAPACK Cholesky factorisation and solve, imported on first use (importing the
    solver must not load SciPy)."""
    if not _LAPACK:
        from scipy.linalg.lapack import dpotrf, dpotrs

        _LAPACK.extend((dpotrf, dpotrs))
    return _LAPACK


def _smallest_eigenvectors(M, h, steps=4):
    """Unit eigenvectors ``(K', 9)`` of the smallest eigenvalue of symmetric positive
    semi-definite ``M (K, 9, 9)``, by inverse iteration from ``h (9,)`` (the current model,
    close to the answer: each step shrinks the error by the ratio of the two smallest
    eigenvalues, at most 0.07 and typically 3e-4 on the benchmark's normal matrices, so four
    steps leave at most ~1e-5 of the unit vector). One matrix: Cholesky and triangular solves
    through LAPACK (NumPy's eigh / solve cost 10-30 us of overhead per call); several: a
    batched Cholesky test and inverse, then a product per step. A matrix that is not
    numerically positive definite (exact data, degenerate sets) falls back to ``eigh``, which
    also refuses a two-dimensional null space. Matrices whose vector is not finite or gives a
    (nearly) singular homography are dropped."""
    K = len(M)
    V = None
    if K == 1:
        dpotrf, dpotrs = _lapack()
        c, info = dpotrf(M[0])
        if info == 0:
            v = h
            for _ in range(steps):
                v, info = dpotrs(c, v)
            if info == 0:  # the checks below in Python floats: a dozen NumPy calls on 9 numbers cost more
                a, b, c_, d, e, f, g, h_, i = v.tolist()
                norm2 = a * a + b * b + c_ * c_ + d * d + e * e + f * f + g * g + h_ * h_ + i * i
                if not 0.0 < norm2 < math.inf:
                    return np.empty((0, 9))
                det = a * (e * i - f * h_) - b * (d * i - f * g) + c_ * (d * h_ - e * g)
                if abs(det) <= 1e-15 * norm2**1.5:
                    return np.empty((0, 9))
                v *= 1.0 / math.sqrt(norm2)
                return v[None]
    else:
        try:
            np.linalg.cholesky(M)  # raises unless all are positive definite, as dpotrf above
            M_inv = np.linalg.inv(M)  # then one inverse and a product per step
        except np.linalg.LinAlgError:
            M_inv = None
        if M_inv is not None:
            # (no rescaling between the steps, as for one matrix: M scales as 1 / |h|^2, so the
            # growth is (|h|^2 / lambda_1)^steps, far from overflow for any model the loop meets)
            V = (M_inv @ h)[:, :, None]  # (K, 9, 1)
            for _ in range(steps - 1):
                V = M_inv @ V
            V = V[:, :, 0]
    if V is None:  # not positive definite: the eigendecomposition, one matrix at a time
        out = []
        for Mk in M:
            vals, vecs = np.linalg.eigh(Mk)
            if vals[1] > 1e-14 * vals[-1]:
                out.append(vecs[:, 0])
        if not out:
            return np.empty((0, 9))
        V = np.array(out)
    norm2 = (V * V).sum(axis=1)
    V = V / np.sqrt(norm2)[:, None]
    keep = np.abs(np.linalg.det(V.reshape(-1, 3, 3))) > 1e-15  # (NaN: dropped too)
    return V[keep & (norm2 > 0)]


def _make_refit(S, D):
    """The weighted DLT of the local optimisation and the final fit, ``refit(weights (K, N),
    h (9,)) -> H (K', 9)`` (unit norm; failed fits dropped).

    Iteratively re-weighted for the transfer error, as ``ransac._homography_problem`` explains:
    the algebraic residual of a pair (notes 1.8, eq. 38-39) is ``w_i`` times its transfer error
    ``dst_i - H(src_i)``, ``w_i`` the third coordinate of ``H s_i``, so weighting it by
    ``1 / w_i^2`` at the current ``h`` minimises (to first order in the change of ``h``) the
    one-sided transfer error that the threshold, the MAGSAC++ loss and ``findHomography``
    measure (Hartley & Zisserman 4.2.6 with noise in ``dst`` only). The normal matrix
    ``sum_i A_i^T A_i / w_i^2`` has 3 x 3 blocks ``sum_i c_i s_i s_i^T`` with six constants
    per pair, ``c_i = (1, 0, 1, -x'_i, -y'_i, x'_i^2 + y'_i^2)`` (``s_i`` the homogeneous
    source, the signs those of ``ransac._DLT_BLOCK_SIGN``), so one ``(K, 6, N) @ (N, 9)``
    product gives the matrices of all weight vectors; the smallest eigenvector is the fit
    (:func:`_smallest_eigenvectors`).
    """
    n = S.shape[1]
    ss = np.ascontiguousarray((S[:, None, :] * S[None, :, :]).reshape(9, n).T)  # s_i s_i^T: (N, 9)
    x, y = D
    coef = np.stack([np.ones(n), np.zeros(n), np.ones(n), -x, -y, x * x + y * y])  # (6, N)

    def normal_matrices(weights, h):
        w = np.dot(h[6:], S)  # third coordinate of H s_i
        w *= w
        np.maximum(w, 1e-12 * w.max(), out=w)  # (a pair sent to infinity has weight 0 anyway)
        blocks = ((weights / w)[:, None, :] * coef) @ ss  # (K, 6, 9)
        return blocks.reshape(len(weights), 54)[:, _M_INDEX].reshape(-1, 9, 9)

    def refit(weights, h):
        return _smallest_eigenvectors(normal_matrices(weights, h), h)

    refit.normal_matrices = normal_matrices
    return refit


def _conditioning(src, dst, func):
    """Hartley normalisation of both images in one pass (notes 5.3.1, eq. 240-242): the
    normalised coordinates ``C (4, N)`` (rows ``x, y`` of ``src``, ``x, y`` of ``dst``), the
    centroids ``(4,)`` and the scales ``(t_src, t_dst)`` (normalised units per pixel)."""
    n = len(src)
    P = np.concatenate((src, dst), axis=1)
    ref = np.abs(P).max(axis=0).tolist()
    centroid = P.sum(axis=0)
    centroid *= 1.0 / n
    P -= centroid
    dist = np.sqrt((P * P).reshape(n, 2, 2).sum(axis=2)).sum(axis=0).tolist()
    scales = []
    for name, d, r in (("src", dist[0] / n, max(ref[:2])), ("dst", dist[1] / n, max(ref[2:]))):
        if not (math.isfinite(d) and d > 1e-12 * max(1.0, r)):
            raise DegenerateInput(f"{func}: {name}: all {n} points are at the same place; "
                                  "mark points spread over the image")
        scales.append(math.sqrt(2.0) / d)
    P *= np.array([scales[0], scales[0], scales[1], scales[1]])
    return np.ascontiguousarray(P.T), centroid, scales


def homography_ransac(src, dst, threshold, confidence, seed, max_iterations, min_iterations, local_optimization,
                      min_inliers, progress, cancel, func="ransac_homography", replay=False):
    """The RANSAC of :func:`~.ransac.ransac_homography` on checked ``src, dst (N, 2)`` pixels;
    returns ``(H (3, 3) pixels, normalised as the contract says, inliers (N,) bool)``.
    ``replay=True`` runs every local optimisation that ``run_ransac`` runs (see the module
    docstring), for the same results as it."""
    from .ransac import _check_options

    threshold, confidence, max_iterations, min_iterations = _check_options(
        func, threshold, confidence, max_iterations, min_iterations)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _homography_ransac(src, dst, threshold, confidence, seed, max_iterations, min_iterations,
                                  local_optimization, min_inliers, progress, cancel, func, replay)


def _homography_ransac(src, dst, threshold, confidence, seed, max_iterations, min_iterations, local_optimization,
                       min_inliers, progress, cancel, func, replay):
    from . import ransac as R

    n, m = len(src), 4
    C, centroid, (t_s, t_d) = _conditioning(src, dst, func)
    S = np.empty((3, n))  # homogeneous normalised sources
    S[:2] = C[:2]
    S[2] = 1.0
    D = C[2:]  # normalised targets (2, N)
    thr2 = threshold * threshold * t_d * t_d  # the pixel threshold in normalised dst units
    lut = _tables()
    per_r2 = lut["per_x"] * 0.5 / thr2  # x = r^2 / (2 sigma_max^2), sigma_max = the threshold
    loss_tab, loss_slope, wl_tab, wl_slope = lut["loss"], lut["loss_slope"], lut["w_loss"], lut["w_loss_slope"]
    refit = _make_refit(S, D)
    rng = np.random.default_rng(seed)

    def loss_sum(r2):
        i, u = _lut_position(r2, per_r2)
        return _interp(loss_tab, loss_slope, i, u).sum(axis=-1)

    def weights_and_loss(r2):
        i, u = _lut_position(r2, per_r2)
        both = _interp(wl_tab, wl_slope, i, u)  # (N, 2): weight, loss
        return both[:, 0], float(both[:, 1].sum())

    def sigma_consensus(h, r2, steps=R._SIGMA_STEPS):
        # ransac._sigma_consensus: IRLS with the MAGSAC++ weights, a step kept only when it lowers
        # the loss and keeps nine tenths of the threshold inliers
        count = int(np.count_nonzero(r2 < thr2))
        w, loss = weights_and_loss(r2)
        for _ in range(steps):
            if np.count_nonzero(w) < 5:
                break
            new = refit(w[None], h)
            if not len(new):
                break
            new_r2 = _residuals(new, S, D)[0]
            if np.count_nonzero(new_r2 < thr2) < 0.9 * count:
                break
            new_w, new_loss = weights_and_loss(new_r2)
            if not new_loss < loss:
                break
            gain = loss - new_loss
            h, r2, w, loss = new[0], new_r2, new_w, new_loss
            if gain < R._SIGMA_RTOL * loss:
                break
        return h, r2, loss

    def local_optimization_(h, r2, score):
        # ransac._magsac_local_optimization: the inner RANSAC of LO+ on pairs within 1.5 x the
        # threshold (skipped when three quarters of the pairs are), then sigma-consensus++
        inliers = np.flatnonzero(r2 < R._LO_INNER_MULT**2 * thr2)
        if 10 < len(inliers) < R._LO_INNER_SKIP * n:
            size = max(5, min(len(inliers) // 2, 7 * m))
            picks = np.argsort(rng.random((R._LO_INNER, len(inliers))), axis=1)[:, :size]
            masks = np.zeros((R._LO_INNER, n))
            masks[np.arange(R._LO_INNER)[:, None], inliers[picks]] = 1.0
            candidates = refit(masks, h)
            if len(candidates):
                cand_r2 = _residuals(candidates, S, D)
                scores = loss_sum(cand_r2)
                k = int(np.argmin(scores))
                if scores[k] < score:
                    h, r2, score = candidates[k], cand_r2[k], float(scores[k])
        new, new_r2, new_score = sigma_consensus(h, r2)
        return (new, new_r2, new_score) if new_score <= score else (h, r2, score)

    cuts = {}

    def preview(models, best_ratio):
        # ransac._preview: support on a random subset of 32 pairs (a first look at 8 of them
        # for 256 models or more); the models that could match the best so far survive (the
        # exact binomial cut for the best inlier ratio, and 4 standard deviations below the
        # batch's best support)
        subset = rng.choice(n, R._PREVIEW, replace=False)
        S_sub, D_sub = S[:, subset], D[:, subset]
        if len(models) >= R._PRE_PREVIEW_MIN:
            k = R._PRE_PREVIEW
            first = np.count_nonzero(_residuals(models, S_sub[:, :k], D_sub[:, :k]) < thr2, axis=1)
            keep = first > 0
            models, first = models[keep], first[keep]
            if not len(models):
                return models
            counts = first + np.count_nonzero(_residuals(models, S_sub[:, k:], D_sub[:, k:]) < thr2, axis=1)
        else:
            counts = np.count_nonzero(_residuals(models, S_sub, D_sub) < thr2, axis=1)
        if best_ratio not in cuts:
            cuts[best_ratio] = _preview_cut(best_ratio, R._PREVIEW)
        cut = cuts[best_ratio]
        top = float(counts.max())
        cut = max(cut, top - 4.0 * math.sqrt(top * (1.0 - top / R._PREVIEW)) - 1.0)
        return models[counts >= cut]

    batch_cap = min(max(R._MAX_RESIDUALS_PER_BATCH // n, 8), R._MAX_BATCH)
    best_h, best_score, best_count, best_r2 = None, math.inf, 0, None
    best_raw = math.inf
    needed, drawn, batch = max_iterations, 0, R._FIRST_BATCH
    while drawn < min(max_iterations, max(needed, min_iterations)):
        # batch sizes as run_ransac: doubling, the rest at once (plus 5 %) when it is at most twice the batch
        target = min(max_iterations, max(needed, min_iterations))
        rest = target - drawn
        if rest <= 2 * batch and needed > min_iterations:
            rest = min(max_iterations, target + math.ceil(R._TAIL_MARGIN * target)) - drawn
        count = int(min(batch_cap, rest if rest <= 2 * batch * (1.0 + R._TAIL_MARGIN) + 1 else batch))
        batch *= R._BATCH_GROWTH
        samples = _draw_samples(rng, n, count)
        drawn += count
        models = _solve_4point(C[:, samples])
        if len(models) > 1 and n > 2 * R._PREVIEW:
            models = preview(models, best_count / n)
        if len(models):
            r2 = _residuals(models, S, D)
            costs = np.fmin(r2, thr2).sum(axis=1)  # MSAC screens, MAGSAC++ ranks the best three
            top = np.argsort(costs)[:R._MAGSAC_TOP] if len(costs) > R._MAGSAC_TOP else np.arange(len(costs))
            scores = loss_sum(r2[top])
            k = int(np.argmin(scores))
            improved = False
            if scores[k] < best_raw:
                best_raw = float(scores[k])
                h, h_r2, score = models[top[k]], r2[top[k]], best_raw
                # no local optimisation of a hypothesis with the best model's inlier set: its
                # inner samples come from the same pairs as the best one's did, and the best is
                # already polished (~0.3 ms a time; on the 15 benchmark pairs x 100 seeds 8 runs
                # change, all on BostonLib, each by at most 0.01 px and none for the worse)
                same = (not replay and best_r2 is not None
                        and np.array_equal(h_r2 < thr2, best_r2 < thr2))
                if local_optimization and not same:
                    h, h_r2, score = local_optimization_(h, h_r2, score)
                if score < best_score:
                    best_h, best_score, best_r2, improved = h, score, h_r2, True
            if improved:
                best_count = int(np.count_nonzero(best_r2 < thr2))
                needed = R.iterations_needed(best_count / n, m, confidence)
        R.batch_done(progress, cancel, func, drawn, min(max_iterations, max(needed, min_iterations)), best_count, n,
                     "point pairs")
    if best_h is None:
        raise R.no_model_error(func, drawn, n, "point pairs", "a homography")
    if local_optimization:
        h, r2 = best_h, best_r2  # already polished by sigma-consensus++
    else:
        h, r2, _ = sigma_consensus(best_h, _residuals(best_h[None], S, D)[0])
    inliers = r2 < thr2
    required = min(n, 2 * m) if min_inliers is None else int(min_inliers)
    if inliers.sum() < required:
        raise NotEnoughData(
            f"{func}: only {int(inliers.sum())} of {n} point pairs agree on a homography within "
            f"{threshold:g} px (at least {required} needed); check the marks or raise the threshold"
        )
    # back to pixels: H = T_dst^-1 H_n T_src, T_src = [[t_s, 0, -t_s c_x], [0, t_s, -t_s c_y], [0, 0, 1]],
    # T_dst^-1 = [[1 / t_d, 0, d_x], [0, 1 / t_d, d_y], [0, 0, 1]]
    cx, cy, dx, dy = centroid.tolist()
    rows = []
    for r in h.reshape(3, 3).tolist():  # H_n T_src, row by row
        a, b = r[0] * t_s, r[1] * t_s
        rows.append((a, b, r[2] - a * cx - b * cy))
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = rows
    H = np.array([[a0 / t_d + dx * c0, a1 / t_d + dx * c1, a2 / t_d + dx * c2],
                  [b0 / t_d + dy * c0, b1 / t_d + dy * c1, b2 / t_d + dy * c2], [c0, c1, c2]])
    return normalize_sign_frobenius(H), inliers
