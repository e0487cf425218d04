"""Robust estimation: RANSAC with MAGSAC++ scoring and local optimisation, batched minimal solvers.

Public functions (the contract's): :func:`ransac_homography`, :func:`ransac_fundamental`,
:func:`ransac_relative_pose`, :func:`ransac_pnp`. The lecture notes fit models to clean data
only (least squares, 5.2); robust estimation is the standard method beyond them (Fischler &
Bolles 1981; Hartley & Zisserman 4.7). Each one is the loop of :func:`run_ransac` with a
problem description (:class:`RobustProblem`); homographies run the same method in a loop of
their own, :func:`.ransac_h.homography_ransac`, written for few NumPy calls (one set of
normalised coordinates, component-major samples, a table for the MAGSAC++ loss, inverse
iteration instead of ``eigh``: 1.4-2.1x faster, the same samples, models and inliers as this
loop with :func:`_homography_problem`, which stays as its reference; only its preview cut is
the exact binomial quantile instead of the normal approximation, which keeps every model at
low inlier ratios):

* **Sampling**: minimal samples drawn uniformly without replacement from
  ``numpy.random.default_rng(seed)``, so a seed gives the same result every run; many samples
  are drawn and solved at once (stacked linear algebra, :mod:`.minimal`,
  :mod:`.essential_5point`, :mod:`.pnp`), in batches of 32, 64, 128, ... samples (96, 192,
  ... for fundamental matrices), at most 1024 (fewer for many points): for small problems
  NumPy's per-call overhead, not the arithmetic, is the cost of a batch. The last batch takes
  what the adaptive count still needs plus 5 % of it (so a slightly changed count does not
  cost a tail batch of a handful of samples). Degenerate 4-point homography samples (collinear or
  orientation-flipped) give no model (tested inside the closed-form solver).
* **Preview**: every batch's hypotheses are first scored on a random subset of 32 points and
  only those whose support there could match the best so far (and the batch's best) are
  scored on all points (:func:`_preview`; for large batches a first look at 8 of the 32 drops
  the models with none of them within the threshold).
* **Scoring**: for homographies, fundamental and essential matrices the MAGSAC++ quality
  (Barath, Noskova, Ivashechkin & Matas 2020; what OpenCV's ``USAC_MAGSAC`` uses), the sum of
  the loss of :func:`sigma_consensus_loss` (noise scale marginalised up to ``sigma_max =
  threshold``): smooth, about ``r^2 / 2`` for small residuals, constant from 3.64 x the
  threshold. MSAC (Torr & Zisserman 2000, the truncated quadratic ``sum min(r^2, t^2)``, one
  ``fmin`` per residual) screens each batch and MAGSAC++ ranks its three best: on flat
  landscapes MSAC prefers wrong models (BruggeSquare: one 12 px off on the validation points
  has a lower MSAC cost than the one 3 px off; MAGSAC++ ranks them the other way). Poses
  (PnP) are scored by MSAC.
* **Adaptive stopping**: after every batch the number of samples needed for ``confidence`` is
  ``log(1 - confidence) / log(1 - w^m)`` with ``w`` the inlier ratio (within ``threshold``)
  of the best model so far and ``m`` the sample size (Hartley & Zisserman eq. 4.18), bounded
  by ``min_iterations`` and ``max_iterations`` (samples drawn, degenerate ones included).
  For essential matrices a new best model gets one step of the accurate final polish first
  when more than 64 samples are still to come (the cheap local-optimisation refit leaves a few
  inliers beyond the threshold, which would cost many samples).
* **Local optimisation** (LO-RANSAC, Chum, Matas & Kittler 2003), run on every hypothesis that
  beats the best *raw* hypothesis so far (for fundamental and essential matrices only if it is
  also within 10 % of the optimised best; so a raw model slightly worse than an optimised one
  still gets its chance to optimise into a better basin; the better model found earlier also
  stops the sampling earlier): for the MAGSAC++ problems
  (:func:`_magsac_local_optimization`) the inner RANSAC of LO+ (Lebeda, Matas & Chum 2012:
  least squares on 10 random halves of the pairs within 1.5 x the threshold, batched), then
  sigma-consensus++ (:func:`_sigma_consensus`): iteratively
  re-weighted least squares with the MAGSAC++ weights (:func:`sigma_consensus_weights`), a
  descent on the loss, so no pair flips the result by falling just inside or outside the
  threshold. That is also the final fit (for essential matrices, whose local optimisation
  uses a linear refit, two more steps with the exact Sampson refit). For poses (PnP): the
  LO+ iterated least squares, then least squares on all inliers until the inlier set is
  stable. The least-squares fits are re-weighted so they minimise the geometric error the
  threshold is about, not the algebraic one: the DLT rows of a pair by ``1 / w^2`` (``w`` the
  third coordinate of the mapped source, which makes them the transfer error), the 8-point
  rows by the Sampson denominator; the essential matrix and the pose are refined by
  Levenberg-Marquardt on the Sampson / reprojection error itself. The returned inlier mask is the hard one (within
  ``threshold``) of the final model.

Errors: :class:`~.errors.NotEnoughData` below the minimal sample (or when no model has enough
inliers: at least ``min(N, 2 m)`` by default, so that more than a minimal sample agrees),
:class:`~.errors.InvalidInput` for NaN, bad shapes or options, :class:`~.errors.DegenerateInput`
when no sample gives a model at all, :class:`~.errors.Cancelled` from the ``cancel`` callback.
"""

import math
from dataclasses import dataclass
from collections.abc import Callable

import numpy as np

from .errors import Cancelled, CheiralityError, DegenerateInput, InvalidInput, NotEnoughData
from .essential import (
    _refine_essential_points,
    cheirality_counts,
    decompose_essential,
    normalized_coordinates,
    refine_essential,
)
from .essential_5point import essential_5point_batch
from .linalg import hartley_normalization, homogeneous, normalize_sign_frobenius
from .minimal import fundamental_7point_rows, homography_4point_batch
from .pnp import _check_K, bearing_vectors, p3p_batch, pose_residuals_squared, refine_pose
from .triangulation import triangulate_homogeneous
from .validation import as_matrix, as_point_pairs, as_points

DEFAULT_MAX_ITERATIONS = 10000
_FIRST_BATCH = 32
# F: 96 7-point samples are solved for not much more than 32 (NumPy overhead), and at 30 %
# outliers they are most of the ~110 needed, which saves a batch and usually a local
# optimisation. (Not for E: a 5-point sample costs a 10 x 10 eigen-decomposition, ~50 us.)
_FIRST_BATCH_F = 96
# F: a raw hypothesis more than 10 % worse (MAGSAC++ quality) than the optimised best is not
# optimised: on the benchmark scenes those optimisations all ended at the model already known
# (50 % outliers: raw 287 and 281 against 238), and each costs about a millisecond
_LO_MARGIN_F = 0.1
# E: the same rule (bench rows: identical results, 1-2 ms less; 24 more scenes: 3 results move
# by under 1 %, both ways, mean error unchanged)
_LO_MARGIN_E = 0.1
_TAIL_MARGIN = 0.05
_ACCURATE_STEP_SAMPLES = 64  # see _run_ransac: about the cost of one accurate refit of E in 5-point samples
_BATCH_GROWTH = 2
_LO_INNER_SKIP = 0.75  # no inner RANSAC when this fraction of the pairs is within 1.5 x the threshold
_MAGSAC_TOP = 3  # models per batch whose MAGSAC++ quality is computed (the best by MSAC)
_MAX_BATCH = 1024
_MAX_RESIDUALS_PER_BATCH = 2_000_000  # (models x points) of one scoring step: ~16 MB of float64
_LO_INNER = 10  # inner RANSAC samples per local optimisation (Lebeda et al. use 10-20)
_LO_STEPS = 3  # iterated least squares: threshold from _LO_MULT x to 1 x in this many steps
# (one step at _LO_MULT x for problems with the sigma-consensus++ final polish, which does the rest)
_LO_MULT = 2.0
_LO_INNER_MULT = 1.5  # the inner samples of _magsac_local_optimization: pairs within 1.5 x the threshold
_FINAL_STEPS = 10
_PREVIEW = 32  # points of the preview subset (see _preview)
_PRE_PREVIEW = 8  # of which a first look at this many (for at least _PRE_PREVIEW_MIN models)
_PRE_PREVIEW_MIN = 256
_CHEIRALITY_SUBSET = 64  # pairs that choose among the four poses of E (ransac_relative_pose)


@dataclass
class RobustProblem:
    """What :func:`run_ransac` needs to know about one kind of model.

    ``solve(samples (B, m) int) -> (models (K, ...), owner (K,))``: minimal solutions;
    ``residuals(models (K, ...), idx=all) -> (K, len(idx))`` squared errors in pixels^2 of the
    points ``idx`` (``inf``/NaN for "no fit"); ``refit(mask (N,) bool, model) -> model or
    None``: least squares on the masked points starting from (or weighted by) ``model``;
    ``refit_batch(masks (K, N) bool, model) -> models (K', ...)`` optional, the same for many
    point sets at once (the inner samples of the local optimisation); ``sample_ok(samples) ->
    (B,) bool`` optional; ``refit_batch`` also takes float weights ``(K, N)`` in [0, 1] instead
    of masks, and ``weighted_final`` says to polish the final model with them
    (:func:`_sigma_consensus`); ``refit_fast`` optional, a cheaper ``refit_batch`` for the
    local optimisation (the final polish then uses ``refit_batch``). ``first_batch``: samples
    of the first batch; ``lo_margin``: a raw hypothesis (MAGSAC++ problems) is optimised only
    if its quality is within this fraction of the optimised best (default: always). ``what``
    names the model and ``unit`` the data in messages.
    """

    func: str
    what: str
    unit: str
    n: int
    sample_size: int
    solve: Callable
    residuals: Callable
    refit: Callable
    refit_min: int
    models_per_sample: int = 1
    sample_ok: Callable | None = None
    lo_inner: int = _LO_INNER
    refit_batch: Callable | None = None
    weighted_final: bool = False
    refit_fast: Callable | None = None
    first_batch: int = _FIRST_BATCH
    lo_margin: float = math.inf


@dataclass
class RansacResult:
    """Outcome of :func:`run_ransac`: the model, its inlier mask, MSAC cost, samples drawn."""

    model: np.ndarray
    inliers: np.ndarray
    cost: float
    iterations: int


def iterations_needed(inlier_ratio, sample_size, confidence):
    """Samples needed to draw one all-inlier sample with probability ``confidence`` (H&Z 4.18)."""
    p_good = inlier_ratio**sample_size
    if p_good <= 0.0:
        return np.inf
    if p_good >= 1.0:
        return 1
    return int(np.ceil(np.log(1.0 - confidence) / np.log1p(-p_good)))


def draw_samples(rng, n, m, count):
    """``(count, m)`` index samples without repetition inside a sample, uniform over subsets."""
    if n <= 4 * m:
        # few points: a random permutation prefix per sample (argpartition needs kth < n)
        keys = rng.random((count, n))
        return np.argsort(keys, axis=1)[:, :m] if m == n else np.argpartition(keys, m - 1, axis=1)[:, :m]
    samples = rng.integers(0, n, size=(count, m))

    def repeats(s):
        srt = np.sort(s, axis=1)
        return (srt[:, 1:] == srt[:, :-1]).any(axis=1)

    redo = np.flatnonzero(repeats(samples))
    while redo.size:  # redraw only the samples with a repeated index (and re-test only those)
        samples[redo] = rng.integers(0, n, size=(redo.size, m))
        redo = redo[repeats(samples[redo])]
    return samples


def _msac_cost(r2, thr2):
    """Truncated quadratic cost per model, ``(K,)``; NaN residuals count as outliers."""
    return np.fmin(r2, thr2).sum(axis=-1)


def _preview(problem, models, best_ratio, thr2, rng):
    """The models worth scoring on all points: those whose support on a random subset of
    ``_PREVIEW`` points is compatible with an inlier ratio at least ``best_ratio`` (the bail-out
    test of Capel 2005 / the T(d,d) pre-test of Chum & Matas 2002, vectorised). The cut is the
    binomial mean less 3 standard deviations (less one point), so a model as good as the best
    so far is dropped with probability below about 0.3 %; dropping one only costs iterations,
    never accuracy. Most hypotheses from contaminated samples fail it, which saves most of the
    residual evaluations when outliers are many. The batch's own best subset support sets a
    second cut, 4 standard deviations below it, which also works before any model is known
    (in the first batches of a problem with many outliers most models are then dropped here).
    """
    subset = rng.choice(problem.n, _PREVIEW, replace=False)
    if len(models) >= _PRE_PREVIEW_MIN:
        # a first look at the first _PRE_PREVIEW points of the subset: a model with none of them
        # within the threshold is dropped (a model with the inlier ratio w survives it with
        # probability 1 - (1 - w)^8: 99.5 % at w = 0.48, and those it drops had no chance of
        # beating the best), which removes most wrong models for a quarter of the cost
        first = (problem.residuals(models, subset[:_PRE_PREVIEW]) < thr2).sum(axis=1)
        models, first = models[first > 0], first[first > 0]
        if not len(models):
            return models
        counts = first + (problem.residuals(models, subset[_PRE_PREVIEW:]) < thr2).sum(axis=1)
    else:
        counts = (problem.residuals(models, subset) < thr2).sum(axis=1)
    mean = best_ratio * _PREVIEW
    cut = mean - 3.0 * np.sqrt(mean * (1.0 - best_ratio)) - 1.0
    top = float(counts.max())
    cut = max(cut, top - 4.0 * np.sqrt(top * (1.0 - top / _PREVIEW)) - 1.0)
    return models[counts >= cut]


def _local_optimization(problem, model, cost, thr2, rng):
    """LO+ of Lebeda et al. 2012 around a new best ``model``, scored by MSAC; returns the best
    (model, cost). (Problems with weighted refits use :func:`_sigma_consensus` instead.)"""
    best_model, best_cost = model, cost
    r2 = problem.residuals(model[None])[0]
    inliers = np.flatnonzero(r2 < thr2)
    if problem.lo_inner and len(inliers) > 2 * problem.refit_min:
        # inner RANSAC: least squares on random halves (at most 7 m points) of the inliers
        size = max(problem.refit_min, min(len(inliers) // 2, 7 * problem.sample_size))
        picks = np.argsort(rng.random((problem.lo_inner, len(inliers))), axis=1)[:, :size]
        masks = np.zeros((problem.lo_inner, problem.n), dtype=bool)
        masks[np.arange(problem.lo_inner)[:, None], inliers[picks]] = True
        if problem.refit_batch is not None:
            candidates = problem.refit_batch(masks, model)
        else:
            candidates = [c for c in (problem.refit(mk, model) for mk in masks) if c is not None]
            candidates = np.array(candidates) if candidates else np.empty((0,) + model.shape)
        if len(candidates):
            costs = _msac_cost(problem.residuals(candidates), thr2)
            k = int(np.argmin(costs))
            if costs[k] < best_cost:
                best_model, best_cost = candidates[k], float(costs[k])
                r2 = problem.residuals(best_model[None])[0]
    # iterated least squares with a shrinking threshold, from the best so far (Lebeda et al. run
    # it from every inner sample; from the best one only costs a tenth and loses nothing measurable)
    current = best_model
    for mult in np.linspace(_LO_MULT, 1.0, 1 if problem.weighted_final else _LO_STEPS):
        mask = r2 < mult * mult * thr2
        if mask.sum() < problem.refit_min:
            break
        current = problem.refit(mask, current)
        if current is None:
            break
        r2 = problem.residuals(current[None])[0]
        c = float(_msac_cost(r2, thr2))
        if c < best_cost:
            best_model, best_cost = current, c
    return best_model, best_cost


def _magsac_local_optimization(problem, model, r2, score, thr2, rng):
    """Local optimisation of a new best ``model`` under the MAGSAC++ quality (problems with
    weighted refits): the inner RANSAC of LO+ (Lebeda et al. 2012: least squares on
    ``lo_inner`` random halves, at most 7 m points, of the pairs within ``_LO_INNER_MULT`` x the
    threshold, all in one batched refit) keeps the best-scoring candidate, then
    :func:`_sigma_consensus` polishes it. The inner samples are what moves a model into a
    neighbouring, better basin which the descent alone does not leave (Eiffel, seed 1: 69
    against 79 inliers, 4.4 against 1.7 px); drawing them from within 1.5 x the threshold, not
    1 x, is what reaches it (a model from a noisy minimal sample leaves true inliers just
    beyond the threshold). With three quarters of the pairs within 1.5 x the threshold already
    the inner samples are skipped: the descent alone then ends at the same model (on the
    homography pairs within 2 %, for a third of the cost). Returns ``(model, r2, score)``."""
    refit = problem.refit_batch if problem.refit_fast is None else problem.refit_fast
    inliers = np.flatnonzero(r2 < _LO_INNER_MULT**2 * thr2)
    if problem.lo_inner and len(inliers) > 2 * problem.refit_min and len(inliers) < _LO_INNER_SKIP * problem.n:
        size = max(problem.refit_min, min(len(inliers) // 2, 7 * problem.sample_size))
        picks = np.argsort(rng.random((problem.lo_inner, len(inliers))), axis=1)[:, :size]
        masks = np.zeros((problem.lo_inner, problem.n), dtype=bool)
        masks[np.arange(problem.lo_inner)[:, None], inliers[picks]] = True
        candidates = refit(masks, model)
        if len(candidates):
            cand_r2 = problem.residuals(candidates)
            scores = _sigma_terms(cand_r2, np.sqrt(thr2))[1].sum(axis=1)
            k = int(np.argmin(scores))
            if scores[k] < score:
                model, r2, score = candidates[k], cand_r2[k], float(scores[k])
    new, new_r2, new_score = _sigma_consensus(problem, model, thr2, r2, refit=refit)
    return (new, new_r2, new_score) if new_score <= score else (model, r2, score)


def _final_fit(problem, model, thr2):
    """The final model and its hard inlier mask: the sigma-consensus++ polish of
    :func:`_sigma_consensus` for problems with weighted refits (``weighted_final``), otherwise
    least squares on all inliers, repeated until the inlier set no longer changes."""
    if problem.weighted_final and problem.refit_batch is not None:
        model, r2, _ = _sigma_consensus(problem, model, thr2)
        return model, r2 < thr2
    mask = problem.residuals(model[None])[0] < thr2
    for _ in range(_FINAL_STEPS):
        if mask.sum() < problem.refit_min:
            break
        new = problem.refit(mask, model)
        if new is None:
            break
        new_mask = problem.residuals(new[None])[0] < thr2
        if new_mask.sum() < 0.9 * mask.sum():
            break  # the fit moved away from its own support: keep the RANSAC model
        model = new
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return model, problem.residuals(model[None])[0] < thr2


# MAGSAC++ (Barath, Noskova, Ivashechkin & Matas, CVPR 2020): the residual of an inlier is
# taken as the norm of a nu = 4 dimensional Gaussian (a point pair) of unknown scale sigma,
# uniform on (0, sigma_max]; marginalising over sigma gives the IRLS weight of a residual r
#   w(r) ~ Gamma((nu - 1) / 2, r^2 / (2 sigma_max^2)) - Gamma((nu - 1) / 2, k^2 / 2),  r < k sigma_max,
# Gamma(a, x) the upper incomplete gamma function and k = 3.64 the 0.99 quantile of the chi
# distribution with 4 degrees of freedom (0 beyond k sigma_max). As in MAGSAC++ the user's
# threshold is sigma_max (OpenCV's USAC_MAGSAC seems to read it the same way: with it our inlier
# counts and validation errors on the homography pairs come out next to OpenCV's; with
# sigma_max = threshold / k they do not). So pairs beyond the threshold still count a little:
# weight 0.80 at r = threshold, 0.26 at 2x, 0.03 at 3x, 0 from 3.64x. For a = 3/2 the
# regularised upper incomplete gamma is closed-form: Q(3/2, x) = erfc(sqrt x) + 2 sqrt(x / pi) exp(-x).
_SIGMA_K = 3.644
_SIGMA_STEPS = 6
_SIGMA_RTOL = 1e-3  # stop when a step lowers the loss by less than this fraction
_FINAL_SIGMA_STEPS = 2  # accurate steps after a local optimisation with refit_fast


_SIGMA_TAIL = math.erfc(_SIGMA_K / math.sqrt(2.0)) + _SIGMA_K * math.sqrt(2.0 / math.pi) * math.exp(-0.5 * _SIGMA_K**2)


def sigma_consensus_weights(r2, sigma_max):
    """MAGSAC++ weights ``(N,)`` in [0, 1] of squared residuals ``r2 (N,)`` (pixels^2) for a
    noise scale marginalised over ``(0, sigma_max]`` (see the comment above; 1 at r = 0)."""
    return _sigma_terms(r2, sigma_max)[0]


_GAMMA_5_2 = 0.75 * math.sqrt(math.pi)


def sigma_consensus_loss(r2, sigma_max):
    """MAGSAC++ loss ``rho`` of squared residuals ``r2 (..., N)`` (pixels^2), elementwise: the
    function whose IRLS weights are :func:`sigma_consensus_weights` (``rho'(r) = r w(r)``), so
    about ``r^2 / 2`` for small ``r``, smooth, and constant from ``3.64 sigma_max`` on (NaN and
    inf count as that constant). With ``X = r^2 / (2 sigma_max^2)``, ``a = 3/2``,
    ``rho = sigma_max^2 (X Q(a, X) + a P(a + 1, X) - Q(a, k^2/2) X) / (1 - Q(a, k^2/2))``
    (integrating the weight, using ``int_0^X Q(a, x) dx = X Q(a, X) + a P(a + 1, X)``), with
    ``P(5/2, X) = 1 - Q(3/2, X) - X^(3/2) exp(-X) / Gamma(5/2)``. Summed over the points it is
    MAGSAC++'s model quality (lower is better; Barath et al. 2020, eq. 8 up to constants)."""
    return _sigma_terms(r2, sigma_max)[1]


def _sigma_terms(r2, sigma_max):
    """Weights and loss of :func:`sigma_consensus_weights` / :func:`sigma_consensus_loss` at once
    (they share the incomplete gamma function, the expensive part)."""
    from scipy.special import erfc  # lazily: importing the solver must not load SciPy

    cap = 0.5 * _SIGMA_K**2
    # fmin: NaN (and inf) become the cap, in one pass
    x = np.fmin(np.asarray(r2, dtype=float) * (0.5 / (sigma_max * sigma_max)), cap)
    r = np.sqrt(x)
    e = np.exp(-x)
    e *= r  # r exp(-x)
    q = erfc(r)
    q += (2.0 / np.sqrt(np.pi)) * e
    w = q - _SIGMA_TAIL
    w *= (1.0 / (1.0 - _SIGMA_TAIL)) * (x < cap)  # 0 from the cut x = k^2 / 2 on
    # loss = c (x q + 1.5 p - tail x) with p = 1 - q - x r e / Gamma(5/2)
    loss = q - _SIGMA_TAIL
    loss *= x
    loss += 1.5 * (1.0 - q)
    e *= x
    loss -= (1.5 / _GAMMA_5_2) * e
    loss *= sigma_max * sigma_max / (1.0 - _SIGMA_TAIL)
    return w, loss


def _sigma_consensus(problem, model, thr2, r2=None, refit=None, steps=_SIGMA_STEPS):
    """sigma-consensus++ (MAGSAC++'s local optimisation and final step): iteratively
    re-weighted least squares with the weights of :func:`sigma_consensus_weights`,
    ``sigma_max`` = the threshold, i.e. a descent on :func:`sigma_consensus_loss`. Unlike a fit
    on the hard inlier set it does not depend on which side of the threshold a borderline
    pair falls, which is what makes flat MSAC landscapes (few, noisy inliers) land on a
    different model from run to run. A step is taken only if it lowers the loss and keeps at
    least nine tenths of the threshold inliers (the weights reach beyond the threshold); it
    stops when the loss gains less than ``_SIGMA_RTOL`` relative, or after ``_SIGMA_STEPS``.
    ``refit`` (default ``problem.refit_batch``) fits the weighted models. Returns
    ``(model, r2, loss)``: the residuals and summed loss of the returned model."""
    refit = problem.refit_batch if refit is None else refit
    sigma_max = np.sqrt(thr2)
    if r2 is None:
        r2 = problem.residuals(model[None])[0]
    count = int((r2 < thr2).sum())
    w, loss = _sigma_terms(r2, sigma_max)
    loss = float(loss.sum())
    for _ in range(steps):
        if (w > 0).sum() < problem.refit_min:
            break
        new = refit(w[None], model)
        if not len(new):
            break
        new_r2 = problem.residuals(new[:1])[0]
        if (new_r2 < thr2).sum() < 0.9 * count:
            break
        new_w, new_loss = _sigma_terms(new_r2, sigma_max)
        new_loss = float(new_loss.sum())
        if not new_loss < loss:
            break
        gain = loss - new_loss
        model, r2, w, loss = new[0], new_r2, new_w, new_loss
        if gain < _SIGMA_RTOL * loss:
            break
    return model, r2, loss


def _check_options(func, threshold, confidence, max_iterations, min_iterations):
    threshold = float(threshold)
    if not (np.isfinite(threshold) and threshold > 0):
        raise InvalidInput(f"{func}: threshold must be a positive number of pixels, got {threshold}")
    confidence = float(confidence)
    if not (0.0 < confidence < 1.0):
        raise InvalidInput(f"{func}: confidence must be between 0 and 1 (exclusive), got {confidence}")
    if int(max_iterations) < 1 or int(min_iterations) < 0:
        raise InvalidInput(f"{func}: max_iterations must be >= 1 and min_iterations >= 0")
    return threshold, confidence, int(max_iterations), int(min_iterations)


def run_ransac(problem, threshold, confidence=0.999, seed=0, *, max_iterations=DEFAULT_MAX_ITERATIONS,
               min_iterations=0, local_optimization=True, min_inliers=None, progress=None, cancel=None):
    """The RANSAC loop of the module docstring on ``problem``; returns a :class:`RansacResult`.

    ``threshold`` in pixels (compared with the square root of ``problem.residuals``);
    ``progress(fraction, message)`` is called after every batch, ``cancel()`` polled there
    (raising :class:`~.errors.Cancelled` when it returns true).
    """
    # residuals of wild hypotheses overflow or divide by zero by design (they become inf and
    # count as outliers): silence that once here instead of in every inner function
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _run_ransac(problem, threshold, confidence, seed, max_iterations, min_iterations,
                           local_optimization, min_inliers, progress, cancel)


def _run_ransac(problem, threshold, confidence, seed, max_iterations, min_iterations, local_optimization,
                min_inliers, progress, cancel):
    func = problem.func
    threshold, confidence, max_iterations, min_iterations = _check_options(
        func, threshold, confidence, max_iterations, min_iterations)
    n, m = problem.n, problem.sample_size
    thr2 = threshold * threshold
    rng = np.random.default_rng(seed)
    magsac = problem.weighted_final and problem.refit_batch is not None
    batch_cap = int(np.clip(_MAX_RESIDUALS_PER_BATCH // max(1, n * problem.models_per_sample), 8, _MAX_BATCH))
    best_model, best_score, best_count, best_r2 = None, np.inf, 0, None
    best_raw = np.inf  # the best MAGSAC++ quality of a hypothesis before local optimisation
    needed, drawn, batch = max_iterations, 0, problem.first_batch
    while drawn < min(max_iterations, max(needed, min_iterations)):
        target = min(max_iterations, max(needed, min_iterations))
        # the rest at once when it is at most twice the batch: a tail batch of a few samples
        # costs as much NumPy overhead as a full one
        # (with a margin of _TAIL_MARGIN of the target: the needed count moves a little when the
        # best model changes, and a tail batch of a handful of samples costs a full batch's overhead)
        rest = target - drawn
        if rest <= 2 * batch and needed > min_iterations:
            rest = min(max_iterations, target + math.ceil(_TAIL_MARGIN * target)) - drawn
        count = int(min(batch_cap, rest if rest <= 2 * batch * (1.0 + _TAIL_MARGIN) + 1 else batch))
        batch *= _BATCH_GROWTH  # few batches: each costs ~0.2 ms of NumPy call overhead
        samples = draw_samples(rng, n, m, count)
        drawn += count
        if problem.sample_ok is not None:
            samples = samples[problem.sample_ok(samples)]
        if len(samples):
            models, _ = problem.solve(samples)
            if len(models) > 1 and n > 2 * _PREVIEW:
                models = _preview(problem, models, best_count / n, thr2, rng)
            if len(models):
                r2 = problem.residuals(models)
                costs = _msac_cost(r2, thr2)
                if magsac:
                    # MSAC screens (one fmin per residual), the MAGSAC++ quality of the few
                    # best-screened models decides: it prefers the right model where the MSAC
                    # landscape is flat (BruggeSquare: the model MSAC ranks first is 12 px off).
                    # A hypothesis is optimised when it beats the best *raw* hypothesis so far,
                    # not the best optimised model: a raw model a little worse than an optimised
                    # one may optimise into a better basin (Eiffel, seed 1: raw 1810 against an
                    # optimised 1783, which optimises to 1720 and the right 79 inliers)
                    top = np.argsort(costs)[:_MAGSAC_TOP] if len(costs) > _MAGSAC_TOP else np.arange(len(costs))
                    scores = _sigma_terms(r2[top], threshold)[1].sum(axis=1)
                    k = int(np.argmin(scores))
                    improved = False
                    if scores[k] < best_raw:
                        best_raw = float(scores[k])
                        model, model_r2, score = models[top[k]], r2[top[k]], best_raw
                        # (not when it is far worse than the optimised best: problem.lo_margin)
                        if local_optimization and score < best_score * (1.0 + problem.lo_margin):
                            model, model_r2, score = _magsac_local_optimization(
                                problem, model, model_r2, score, thr2, rng)
                        if score < best_score:
                            best_model, best_score, best_r2, improved = model, score, model_r2, True
                else:
                    k = int(np.argmin(costs))
                    improved = costs[k] < best_score
                    if improved:
                        best_model, best_score, best_r2 = models[k], float(costs[k]), r2[k]
                        if local_optimization:
                            best_model, best_score = _local_optimization(problem, best_model, best_score, thr2, rng)
                            best_r2 = problem.residuals(best_model[None])[0]
                if improved:
                    best_count = int((best_r2 < thr2).sum())
                    needed = iterations_needed(best_count / n, m, confidence)
                    if (magsac and local_optimization and problem.refit_fast is not None
                            and _ACCURATE_STEP_SAMPLES < needed - drawn and needed < max_iterations):
                        # one accurate step now (the final polish would take it anyway) when many
                        # samples are still to come: the cheap refit leaves a few inliers beyond
                        # the threshold (E, 50 % outliers: 136 against 145 after the polish),
                        # which the stopping rule would pay for with up to a third more samples
                        best_model, best_r2, best_score = _sigma_consensus(problem, best_model, thr2, best_r2,
                                                                           steps=1)
                        best_count = int((best_r2 < thr2).sum())
                        needed = iterations_needed(best_count / n, m, confidence)
        batch_done(progress, cancel, func, drawn, min(max_iterations, max(needed, min_iterations)), best_count, n,
                   problem.unit)
    if best_model is None:
        raise no_model_error(func, drawn, n, problem.unit, problem.what)
    if magsac and local_optimization:
        model, r2 = best_model, best_r2  # already polished by sigma-consensus++ ...
        if problem.refit_fast is not None:  # ... with the cheap refit: finish with the accurate one
            model, r2, _ = _sigma_consensus(problem, model, thr2, r2, steps=_FINAL_SIGMA_STEPS)
        inliers = r2 < thr2
    else:
        model, inliers = _final_fit(problem, best_model, thr2)
    required = min(n, 2 * m) if min_inliers is None else int(min_inliers)
    if inliers.sum() < required:
        raise NotEnoughData(
            f"{func}: only {int(inliers.sum())} of {n} {problem.unit} agree on {problem.what} within "
            f"{threshold:g} px (at least {required} needed); check the marks or raise the threshold"
        )
    return RansacResult(model, inliers, float(_msac_cost(problem.residuals(model[None])[0], thr2)), drawn)


def batch_done(progress, cancel, func, drawn, target, best_count, n, unit):
    """After a batch: ``progress`` with the fraction of the ``target`` samples drawn, then
    :class:`~.errors.Cancelled` if ``cancel()`` says so (shared with :mod:`.ransac_h`)."""
    if progress is not None:
        progress(min(1.0, drawn / max(1, target)), f"{func}: {drawn} samples, best {best_count} of {n} {unit} agree")
    if cancel is not None and cancel():
        raise Cancelled(f"{func}: cancelled after {drawn} samples")


def no_model_error(func, drawn, n, unit, what):
    """The :class:`~.errors.DegenerateInput` of a run in which no sample gave a model."""
    return DegenerateInput(
        f"{func}: none of the {drawn} samples of the {n} {unit} gave {what} (the points "
        "are degenerate: all on one line, repeated, or the matches are all wrong); "
        "mark points spread over the image"
    )


def _normalized(points, name, func):
    try:
        return hartley_normalization(points)
    except DegenerateInput as exc:
        raise DegenerateInput(f"{func}: {name}: {exc}") from None


def _check_count(func, n, needed, unit, why=""):
    if n < needed:
        raise NotEnoughData(f"{func} needs {needed} {unit}{why}, got {n}")


# ---------------------------------------------------------------------------------------------
# homography


# The 9 x 9 normal matrix of the weighted DLT in 3 x 3 blocks (row block, column block) =
# sign * sum_i c_i[k] s_i s_i^T with k = _DLT_BLOCK and sign = _DLT_BLOCK_SIGN (eq. 38-39: the
# rows of pair i are (s^T, 0, -x' s^T) and (0, s^T, -y' s^T)); flattened to index maps.
_DLT_BLOCK = np.array([[0, 1, 3], [1, 2, 4], [3, 4, 5]])
_DLT_BLOCK_SIGN = np.array([[1.0, 1.0, -1.0], [1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
_row_block, _row_in = np.arange(9) // 3, np.arange(9) % 3
_DLT_COEF = _DLT_BLOCK[_row_block[:, None], _row_block[None, :]].ravel()
_DLT_SIGN = _DLT_BLOCK_SIGN[_row_block[:, None], _row_block[None, :]].ravel()
_DLT_SS = (3 * _row_in[:, None] + _row_in[None, :]).ravel()


def _homography_problem(src, dst, func):
    """The homography problem of :func:`run_ransac`: the reference implementation of what
    :func:`.ransac_h.homography_ransac` does (``ransac_homography`` runs that lean loop;
    tests/solver/test_ransac_h.py checks that both give the same H and inliers)."""
    n = len(src)
    src_n, T_s = _normalized(src, "src", func)
    dst_n, T_d = _normalized(dst, "dst", func)
    T_d_inv = np.linalg.inv(T_d)
    T_s_inv = np.linalg.inv(T_s)
    src_h = homogeneous(src)
    src_nh = homogeneous(src_n)
    ss = (src_nh[:, :, None] * src_nh[:, None, :]).reshape(n, 9)  # s_i s_i^T, for the normal matrices

    def to_pixels(H_n):
        H = T_d_inv @ H_n @ T_s
        return H / np.linalg.norm(H, axis=(-2, -1), keepdims=True)

    def solve(samples):
        # closed form, exact in any coordinates: pixels directly, no conditioning round trip;
        # the collinearity and orientation tests of sample_orientation_ok are folded in
        return homography_4point_batch(src[samples], dst[samples], oriented=True)

    src_hT = np.ascontiguousarray(src_h.T)  # (3, N): one matmul per batch of models
    dst_x, dst_y = dst[:, 0].copy(), dst[:, 1].copy()
    # per-pair constants of refit_batch's normal matrices (normalised dst coordinates)
    x_d, y_d = dst_n[:, 0].copy(), dst_n[:, 1].copy()
    coef_dlt = np.stack([np.ones(n), np.zeros(n), np.ones(n), x_d, y_d, x_d * x_d + y_d * y_d])

    def residuals(H, idx=slice(None)):
        # the hot loop's cost: in-place arithmetic, no temporaries beyond two (K, N) arrays. A
        # pair mapped to infinity gives inf or NaN (0/0), which every consumer counts as an
        # outlier (fmin in the MSAC cost, ``<`` for inliers), so no isfinite pass is needed
        p = H @ src_hT[:, idx]  # (K, 3, N): batched matmul (no BLAS threads; as fast as one GEMM)
        inv_w = 1.0 / p[:, 2]  # errstate: run_ransac
        ex = p[:, 0] * inv_w
        ex -= dst_x[idx]
        ey = np.multiply(p[:, 1], inv_w, out=inv_w)
        ey -= dst_y[idx]
        ex *= ex
        ey *= ey
        ex += ey
        return ex

    def refit_batch(masks, H):
        # DLT re-weighted for the transfer error: the algebraic residual e_i = A_i h of a pair
        # (eq. 38-39) is w_i (dst_i - H(src_i)) with w_i the third coordinate of H s_i, so the
        # weights 1 / w_i^2 at the current H make sum |e_i|^2 / w_i^2 the one-sided transfer
        # error that the threshold and the MAGSAC++ loss measure (Hartley & Zisserman 4.2.6,
        # noise in dst only). This replaced a Sampson weighting with noise in both images
        # (source derivative terms included): on the 15 benchmark pairs x 100 seeds the sum of
        # the per-pair mean validation errors went from 35.86 to 35.41 px (ransac_h._make_refit).
        # The normal matrix sum A_i^T A_i / w_i^2 has 3 x 3 blocks sum c_i s_i s_i^T
        # (s_i = (x, y, 1)), for 6 constants c_i per pair: one (K, 6, N) @ (N, 9) product gives
        # the six blocks of all K matrices.
        H_n = T_d @ H @ T_s_inv
        H_n = H_n / np.linalg.norm(H_n)
        w2 = (src_nh @ H_n[2]) ** 2
        w2 = np.maximum(w2, 1e-12 * w2.max())  # a pair sent to infinity has weight 0 anyway
        u = 1.0 / w2
        coef = u * coef_dlt  # (6, N)
        blocks = (np.asarray(masks, dtype=float)[:, None, :] * coef) @ ss  # (K, 6, 9)
        M = (blocks[:, _DLT_COEF, _DLT_SS] * _DLT_SIGN).reshape(-1, 9, 9)
        vals, vecs = np.linalg.eigh(M)
        H_new = to_pixels(vecs[:, :, 0].reshape(-1, 3, 3))  # unit Frobenius norm
        ok = (vals[:, 1] > 1e-14 * vals[:, -1]) & np.isfinite(H_new).all(axis=(1, 2))
        ok &= np.abs(np.linalg.det(H_new)) > 1e-15
        return H_new[ok]

    def refit(mask, H):
        H_new = refit_batch(mask[None], H)
        return H_new[0] if len(H_new) else None

    return RobustProblem(func, "a homography", "point pairs", n, 4, solve, residuals, refit, refit_min=5,
                         refit_batch=refit_batch, weighted_final=True)


def ransac_homography(src, dst, threshold=3.0, confidence=0.999, seed=0, *, max_iterations=DEFAULT_MAX_ITERATIONS,
                      min_iterations=0, local_optimization=True, min_inliers=None, progress=None, cancel=None):
    """Robust homography ``H (3, 3)``, ``dst ~ H @ [src; 1]``, and its inlier mask ``(N,) bool``.

    ``src, dst (N, 2)`` pixels, ``N >= 4``. ``threshold`` (pixels) bounds the one-sided
    transfer error ``|dst - H(src)|`` of an inlier (:func:`~.homography.transfer_error`).
    ``H`` is normalised as the contract says (``||H||_F = 1``, largest entry positive). See the
    module docstring for the method and the keyword options; ``min_inliers`` (default
    ``min(N, 8)``) is the support below which :class:`~.errors.NotEnoughData` is raised.
    """
    func = "ransac_homography"
    src, dst = as_point_pairs(src, dst, 2, 2, ("src", "dst"), func=func, min_count=4)
    from .ransac_h import homography_ransac  # (ransac_h imports this module)

    return homography_ransac(src, dst, threshold, confidence, seed, max_iterations, min_iterations,
                             local_optimization, min_inliers, progress, cancel, func)


# ---------------------------------------------------------------------------------------------
# fundamental matrix


def _congruence(left, M, right):
    """``left @ M @ right`` for a stack ``M (K, 3, 3)`` and ``left, right (3, 3)``, as two
    ``(3K, 3) @ (3, 3)`` products: a stack of 3 x 3 products costs a BLAS call per model."""
    K = len(M)
    G = (M.reshape(3 * K, 3) @ right).reshape(K, 3, 3)
    return np.swapaxes((np.swapaxes(G, 1, 2).reshape(3 * K, 3) @ left.T).reshape(K, 3, 3), 1, 2)


_SAMPSON_CHUNK = 16384  # (models x pairs) per block of _sampson_squared: 128 kB temporaries


def _sampson_squared(F, h1T, h2T, kronT):
    """Squared Sampson distances ``(K, N)`` in pixels of models ``F (K, 3, 3)`` for homogeneous
    pixels given transposed, ``h1T, h2T (3, N)`` (third row ones), with ``kronT (9, N)`` the
    rows ``h2 (x) h1`` of the 8-point system transposed (so ``x2^T F x1`` of a block of models
    is one product with the flattened ``F``); ``inf`` or NaN where undefined (a pair exactly at
    both epipoles), which counts as an outlier everywhere.

    Blocks of models of about ``_SAMPSON_CHUNK`` residuals: each block's temporaries stay in
    the cache and below malloc's mmap threshold (fresh multi-megabyte temporaries cost a page
    fault per 4 kB, which made the batched version 3x slower on the preview's thousands of
    models), and each product is small enough never to start BLAS threads (which cost 10x on a
    busy machine). A stack of per-model 3 x 3 products would cost one BLAS call per model."""
    K, N = F.shape[0], h1T.shape[1]
    flat = F.reshape(K, 9)
    # rows 0 and 1 of F x1 and of F^T x2, component-major: (2, K, 3) each
    rows1 = np.swapaxes(F[:, :2, :], 0, 1)
    rows2 = np.transpose(F[:, :, :2], (2, 0, 1))
    out = np.empty((K, N))
    step = max(1, _SAMPSON_CHUNK // max(1, N))
    for i in range(0, K, step):
        j = min(K, i + step)
        c = j - i
        num = flat[i:j] @ kronT  # x2^T F x1: (c, N)
        den = rows1[:, i:j].reshape(2 * c, 3) @ h1T
        den *= den
        tail = rows2[:, i:j].reshape(2 * c, 3) @ h2T
        tail *= tail
        den += tail
        d = den[:c]
        d += den[c:]
        num *= num
        np.divide(num, d, out=out[i:j])  # 0/0 at an epipole: NaN (errstate set by run_ransac)
    return out


def _fundamental_problem(x1, x2, func):
    n = len(x1)
    n1, T1 = _normalized(x1, "x1", func)
    n2, T2 = _normalized(x2, "x2", func)
    h1, h2 = homogeneous(x1), homogeneous(x2)
    h1T, h2T = np.ascontiguousarray(h1.T), np.ascontiguousarray(h2.T)
    kronT = np.ascontiguousarray((h2[:, :, None] * h1[:, None, :]).reshape(n, 9).T)  # pixel 8-point rows
    hn1, hn2 = homogeneous(n1), homogeneous(n2)
    A = (hn2[:, :, None] * hn1[:, None, :]).reshape(n, 9)  # 8-point rows (notes 5.3), normalised
    AA = (A[:, :, None] * A[:, None, :]).reshape(n, 81)  # their outer products, for the normal matrices

    def to_pixels(F_n):
        F = _congruence(T2.T, F_n, T1)
        return F / np.linalg.norm(F, axis=(-2, -1), keepdims=True)

    def solve(samples):
        F_n, owner = fundamental_7point_rows(A[samples])
        return to_pixels(F_n), owner

    def residuals(F, idx=slice(None)):
        return _sampson_squared(F, h1T[:, idx], h2T[:, idx], kronT[:, idx])

    def refit_batch(masks, F):
        # 8-point rows divided by the Sampson denominator of the current F: the weighted
        # algebraic error is then the Sampson error (iteratively re-weighted least squares)
        Fx1 = h1 @ F.T
        Ftx2 = h2 @ F
        den = np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
        if not (np.isfinite(den).all() and (den > 1e-8 * den.max()).all()):
            den = np.ones(n)
        M = ((np.asarray(masks, dtype=float) / (den * den)) @ AA).reshape(-1, 9, 9)
        vals, vecs = np.linalg.eigh(M)  # normal equations: 9 x 9, cheaper than the SVD of A
        u, s, vt = np.linalg.svd(vecs[:, :, 0].reshape(-1, 3, 3))
        s[:, 2] = 0.0  # rank 2 (notes 5.3.2)
        F_new = to_pixels((u * s[:, None, :]) @ vt)
        ok = (vals[:, 1] > 1e-14 * vals[:, -1]) & (s[:, 1] > 1e-9 * s[:, 0]) & np.isfinite(F_new).all(axis=(1, 2))
        return F_new[ok]

    def refit(mask, F):
        F_new = refit_batch(mask[None], F)
        return F_new[0] if len(F_new) else None

    return RobustProblem(func, "a fundamental matrix", "point pairs", n, 7, solve, residuals, refit, refit_min=8,
                         models_per_sample=3, refit_batch=refit_batch, weighted_final=True,
                         first_batch=_FIRST_BATCH_F, lo_margin=_LO_MARGIN_F)


def ransac_fundamental(x1, x2, threshold=1.0, confidence=0.999, seed=0, *, max_iterations=DEFAULT_MAX_ITERATIONS,
                       min_iterations=0, local_optimization=True, min_inliers=None, progress=None, cancel=None):
    """Robust fundamental matrix ``F (3, 3)``, ``x2^T F x1 = 0``, and its inlier mask ``(N,) bool``.

    ``x1, x2 (N, 2)`` pixels, ``N >= 8`` (7 pairs leave up to three exact solutions). An
    inlier has Sampson distance below ``threshold`` pixels: the square root of the Sampson
    error, ``|x2^T F x1| / sqrt((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)``, as
    :func:`~.fundamental.sampson_distance` (the first-order distance of the pair to the nearest
    pair that fits ``F`` exactly, in the joint 4-D pixel space). Minimal samples: 7 points
    (:func:`~.minimal.fundamental_7point_batch`); refits: re-weighted normalised 8-point with
    rank 2 enforced. ``F`` is normalised (``||F||_F = 1``, largest entry positive).
    ``min_inliers`` defaults to ``min(N, 14)``. A planar scene or a pure rotation make ``F``
    ambiguous; that is not detected here (compare with :func:`ransac_homography`).
    """
    func = "ransac_fundamental"
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=0)
    _check_count(func, len(x1), 8, "point pairs", " (7 leave up to three solutions)")
    problem = _fundamental_problem(x1, x2, func)
    result = run_ransac(problem, threshold, confidence, seed, max_iterations=max_iterations,
                        min_iterations=min_iterations, local_optimization=local_optimization,
                        min_inliers=min_inliers, progress=progress, cancel=cancel)
    return normalize_sign_frobenius(result.model), result.inliers


# ---------------------------------------------------------------------------------------------
# essential matrix and relative pose


def _essential_problem(x1, x2, K1, K2, func):
    n = len(x1)
    y1, y2 = normalized_coordinates(x1, K1), normalized_coordinates(x2, K2)
    h1, h2 = homogeneous(x1), homogeneous(x2)
    h1T, h2T = np.ascontiguousarray(h1.T), np.ascontiguousarray(h2.T)
    kronT = np.ascontiguousarray((h2[:, :, None] * h1[:, None, :]).reshape(n, 9).T)
    K1_inv, K2_inv = np.linalg.inv(K1), np.linalg.inv(K2)

    def solve(samples):
        return essential_5point_batch(y1[samples], y2[samples], polish=False)  # LO refines the winners

    def residuals(E, idx=slice(None)):
        # the Sampson distance in pixels of F = K2^-T E K1^-1: exact pixel units, no focal scaling
        return _sampson_squared(_congruence(K2_inv.T, E, K1_inv), h1T[:, idx], h2T[:, idx], kronT[:, idx])

    def refit(mask, E):
        E_new = refine_essential(E, x1[mask], x2[mask], K1, K2, max_iterations=4)
        return E_new if np.isfinite(E_new).all() else None

    def refit_batch(weights, E):
        # weighted Sampson least squares over essential matrices (the final polish):
        # refine_essential on the pairs of positive weight, without its per-call set-up
        out = []
        for w in np.asarray(weights, dtype=float):
            keep = w > 0
            out.append(_refine_essential_points(E, h1T[:, keep], h2T[:, keep], K2_inv.T, K1_inv,
                                                np.sqrt(w[keep]), 3))
        out = [e for e in out if np.isfinite(e).all()]
        return np.array(out) if out else np.empty((0, 3, 3))

    g1, g2 = homogeneous(y1), homogeneous(y2)
    kron = (g2[:, :, None] * g1[:, None, :]).reshape(n, 9)  # y2 (x) y1: rows of y2^T E y1 = 0
    kron_outer = (kron[:, :, None] * kron[:, None, :]).reshape(n, 81)

    def refit_fast(weights, E):
        # the local optimisation's refit, batched: weighted linear 8-point on y = K^-1 x (notes
        # 5.3, eq. 94 rows) with each row divided by the pixel Sampson denominator of the
        # current E (so the weighted algebraic error is the Sampson error, as for F), then
        # projected onto the essential matrices (singular values (1, 1, 0), H&Z 9.6.1);
        # about 20 NumPy calls for all weight vectors instead of a Levenberg-Marquardt each
        F = K2_inv.T @ E @ K1_inv
        Fx1 = h1 @ F.T
        Ftx2 = h2 @ F
        den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
        if not (np.isfinite(den).all() and (den > 1e-16 * den.max()).all()):
            den = np.ones(n)
        M = ((np.asarray(weights, dtype=float) / den) @ kron_outer).reshape(-1, 9, 9)
        vals, vecs = np.linalg.eigh(M)
        u, _, vt = np.linalg.svd(vecs[:, :, 0].reshape(-1, 3, 3))
        E_new = (u[:, :, :2] @ vt[:, :2, :]) / np.sqrt(2.0)  # U diag(1, 1, 0) V^T, unit norm
        ok = (vals[:, 1] > 1e-14 * vals[:, -1]) & np.isfinite(E_new).all(axis=(1, 2))
        ok &= (np.asarray(weights) > 0).sum(axis=1) >= 8  # the linear fit needs 8 pairs
        return E_new[ok]

    return RobustProblem(func, "an essential matrix", "point pairs", n, 5, solve, residuals, refit, refit_min=6,
                         models_per_sample=10, refit_batch=refit_batch, weighted_final=True, refit_fast=refit_fast,
                         lo_margin=_LO_MARGIN_E)


def _intrinsics(K, name, func):
    K = as_matrix(K, (3, 3), name, func=func)
    if abs(np.linalg.det(K)) <= 1e-12 * max(1.0, np.abs(K).max()) ** 3:
        raise InvalidInput(f"{func}: {name} is singular ({K.tolist()}); give the camera's intrinsic matrix")
    return K


def _front_counts(candidates, y1, y2):
    """For each pose ``(R, t)`` of ``candidates``, how many pairs of normalised coordinates
    ``y1, y2 (N, 2)`` have both depths positive, ``(len(candidates),)`` ints: the depths
    ``(l1, l2)`` minimising ``|l1 R y1 + t - l2 y2|`` (the midpoint triangulation, a 2 x 2
    solve in closed form, all poses at once). It agrees with the linear triangulation of
    :func:`~.essential.cheirality_counts` except for pairs whose rays are (nearly) parallel,
    so it only chooses the candidate; the returned mask comes from ``cheirality_counts``."""
    R = np.stack([c[0] for c in candidates])  # (C, 3, 3)
    t = np.stack([c[1] for c in candidates])  # (C, 3)
    a = homogeneous(y1) @ np.swapaxes(R, 1, 2)  # R y1: (C, N, 3)
    b = homogeneous(y2)  # (N, 3)
    aa, bb, ab = (a * a).sum(axis=2), (b * b).sum(axis=1), (a * b).sum(axis=2)
    at, bt = a @ t[:, :, None], (b @ t.T).T[:, :, None]  # (C, N, 1)
    at, bt = at[..., 0], bt[..., 0]
    # normal equations [aa, -ab; -ab, bb] (l1, l2) = (-at, bt); the determinant is >= 0
    det = aa * bb - ab * ab
    l1 = -at * bb + ab * bt
    l2 = aa * bt - ab * at
    return ((l1 * det > 0) & (l2 * det > 0)).sum(axis=1)


def _cheirality_four(candidates, y1, y2):
    """:func:`~.essential.cheirality_counts` of the four poses of :func:`~.essential.decompose_essential`
    (``(R1, t), (R1, -t), (R2, t), (R2, -t)``), a list of ``(count, mask)``, from two
    triangulations instead of four: the linear triangulation ``X = (Xs, w)`` under ``[R | t]``
    is ``(Xs, -w)`` under ``[R | -t]``, which negates both depth products ``(P X)_3 w``, so a
    pair in front of both cameras for one is behind both for the other."""
    out = []
    for (R, t), (R_neg, t_neg) in (candidates[0:2], candidates[2:4]):
        if not (np.array_equal(R, R_neg) and np.array_equal(t, -t_neg)):  # not that layout: plainly
            out += [cheirality_counts(R, t, y1, y2), cheirality_counts(R_neg, t_neg, y1, y2)]
            continue
        P = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, t[:, None]])])
        X = triangulate_homogeneous(P, np.stack([y1, y2]))
        d1 = X[:, 2] * X[:, 3]
        d2 = (X @ P[1, 2]) * X[:, 3]
        front, back = (d1 > 0) & (d2 > 0), (d1 < 0) & (d2 < 0)
        out += [(int(front.sum()), front), (int(back.sum()), back)]
    return out


def ransac_relative_pose(x1, x2, K1, K2, threshold=1.0, confidence=0.999, seed=0, *,
                         max_iterations=DEFAULT_MAX_ITERATIONS, min_iterations=0, local_optimization=True,
                         min_inliers=None, progress=None, cancel=None):
    """Robust relative pose ``(R, t, inliers)``: ``x2_cam = R @ x1_cam + t``, ``||t|| = 1``.

    ``x1, x2 (N, 2)`` undistorted pixels of views 1 and 2, ``K1, K2`` their intrinsics,
    ``N >= 6`` (5 pairs leave up to ten solutions). Minimal samples: the 5-point solver
    (:mod:`.essential_5point`) on ``K^-1 x``. An inlier has Sampson distance below
    ``threshold`` pixels for ``F = K2^-T E K1^-1``, i.e. exactly the pixel-space Sampson
    distance of :func:`ransac_fundamental` (no approximation through a focal length). The
    local optimisation refits by a Sampson-weighted linear 8-point on ``K^-1 x`` projected to
    an essential matrix (cheap, batched); the final fit minimises the weighted Sampson error
    over essential matrices (Levenberg-Marquardt, :func:`~.essential.refine_essential` with the
    sigma-consensus++ weights, module docstring). The pose is the decomposition of ``E``
    (:func:`~.essential.decompose_essential`) that puts the most inliers in front of both
    cameras; ``inliers`` is the epipolar inlier set less the pairs that triangulate behind a
    camera. Raises :class:`~.errors.CheiralityError` if no decomposition puts more than half of
    the epipolar inliers in front. ``min_inliers`` defaults to ``min(N, 10)``.
    """
    func = "ransac_relative_pose"
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=0)
    K1 = _intrinsics(K1, "K1", func)
    K2 = _intrinsics(K2, "K2", func)
    _check_count(func, len(x1), 6, "point pairs", " (5 leave up to ten solutions)")
    problem = _essential_problem(x1, x2, K1, K2, func)
    result = run_ransac(problem, threshold, confidence, seed, max_iterations=max_iterations,
                        min_iterations=min_iterations, local_optimization=local_optimization,
                        min_inliers=min_inliers, progress=progress, cancel=cancel)
    E, inliers = result.model, result.inliers
    y1, y2 = normalized_coordinates(x1[inliers], K1), normalized_coordinates(x2[inliers], K2)
    candidates = decompose_essential(E)
    # each pair is in front of both cameras for exactly one candidate: when one candidate holds
    # 80 % of a spread subset of 64 pairs it is the answer, and only its mask is needed in full
    sub = np.unique(np.linspace(0, len(y1) - 1, min(len(y1), _CHEIRALITY_SUBSET)).astype(int))
    sub_counts = _front_counts(candidates, y1[sub], y2[sub])
    best = int(np.argmax(sub_counts))
    if len(sub) < len(y1) and sub_counts[best] >= 0.8 * len(sub):
        counts = {best: cheirality_counts(*candidates[best], y1, y2)}
    else:
        counts = dict(enumerate(_cheirality_four(candidates, y1, y2)))
        best = max(counts, key=lambda k: counts[k][0])
    if 2 * counts[best][0] <= int(inliers.sum()):
        raise CheiralityError(
            f"{func}: no relative pose puts more than half of the {int(inliers.sum())} epipolar inliers in front "
            f"of both cameras (best: {counts[best][0]}); check K1 and K2 and that the photos were taken from "
            "different places"
        )
    mask = inliers.copy()
    mask[np.flatnonzero(inliers)[~counts[best][1]]] = False
    R, t = candidates[best]
    return R, t, mask


# ---------------------------------------------------------------------------------------------
# calibrated resection


def _pnp_problem(X, x, K, func):
    n = len(X)
    rays = bearing_vectors(x, K)

    def solve(samples):
        R, t, owner = p3p_batch(X[samples], rays[samples])
        return np.concatenate([R, t[:, :, None]], axis=2), owner

    def residuals(P, idx=slice(None)):
        return pose_residuals_squared(P[:, :, :3], P[:, :, 3], X[idx], x[idx], K)

    def refit(mask, P):
        R, t = refine_pose(P[:, :3], P[:, 3], X, x, K, weights=mask.astype(float), iterations=5)
        P_new = np.concatenate([R, t[:, None]], axis=1)
        return P_new if np.isfinite(P_new).all() else None

    return RobustProblem(func, "a camera pose", "points", n, 3, solve, residuals, refit, refit_min=4,
                         models_per_sample=4, lo_inner=0)


def ransac_pnp(X, x, K, threshold=2.0, confidence=0.999, seed=0, *, max_iterations=DEFAULT_MAX_ITERATIONS,
               min_iterations=0, local_optimization=True, min_inliers=None, progress=None, cancel=None):
    """Robust calibrated resection: the pose ``(R, t)`` with ``x_cam = R @ X + t`` and the inliers.

    ``X (N, 3)`` world points, ``x (N, 2)`` their undistorted pixels, ``K`` the intrinsics,
    ``N >= 4`` (3 points leave up to four poses). Minimal samples: P3P (Lambda Twist,
    :func:`~.pnp.p3p_batch`); refits and the final fit: Levenberg-Marquardt on the reprojection
    error (:func:`~.pnp.refine_pose`). An inlier reprojects within ``threshold`` pixels and lies
    in front of the camera. ``min_inliers`` defaults to ``min(N, 6)``. Coplanar points are fine.
    """
    func = "ransac_pnp"
    X = as_points(X, 3, "X", func=func)
    x = as_points(x, 2, "x", func=func)
    if len(X) != len(x):
        raise InvalidInput(f"{func}: X has {len(X)} points but x has {len(x)}; give one image point per world point")
    K = _check_K(K, func)
    _check_count(func, len(X), 4, "points", " (3 leave up to four poses)")
    problem = _pnp_problem(X, x, K, func)
    result = run_ransac(problem, threshold, confidence, seed, max_iterations=max_iterations,
                        min_iterations=min_iterations, local_optimization=local_optimization,
                        min_inliers=min_inliers, progress=progress, cancel=cancel)
    P, inliers = result.model, result.inliers
    R, t = refine_pose(P[:, :3], P[:, 3], X, x, K, weights=inliers.astype(float), iterations=20)
    inliers = pose_residuals_squared(R[None], t[None], X, x, K)[0] < threshold * threshold
    return R, t, inliers
