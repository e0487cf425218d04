"""The lean homography RANSAC (solver.ransac_h) against its peers.

The loop against the generic one it replaced (``run_ransac`` on ``_homography_problem``: same
models and inliers for the same seed, on real putative matches); each kernel against the
function it re-implements: the component-major 4-point solver against
``homography_4point_batch``, the sampler against ``draw_samples`` (same samples, same
generator state), the MAGSAC++ table against ``_sigma_terms``, the inverse iteration against
``numpy.linalg.eigh``, the preview cut against SciPy's binomial quantile; and the final fit
against the plain DLT on a synthetic scene with known H (it minimises the transfer error).
"""

import numpy as np
import pytest

from solver.homography import apply_homography
from solver.linalg import normalize_sign_frobenius
from solver.minimal import homography_4point_batch
from solver.ransac import (DEFAULT_MAX_ITERATIONS, _homography_problem, _sigma_terms, draw_samples, ransac_homography,
                           run_ransac)
from solver.homography import transfer_error
from solver.ransac_h import (_LUT_NODES, _draw_samples, _interp, _lut_position, _preview_cut, _residuals,
                             _smallest_eigenvectors, _solve_4point, _tables, homography_ransac)


def _putative(shared_data, name):
    data = np.loadtxt(shared_data / "homography-pairs" / f"{name}_pts.txt")
    put = data[data[:, 6] == 0]
    return put[:, 3:5].copy(), put[:, 0:2].copy()


def _lean(src, dst, seed, replay):
    return homography_ransac(src, dst, 3.0, 0.999, seed, DEFAULT_MAX_ITERATIONS, 0, True, None, None, None,
                             replay=replay)


@pytest.mark.parametrize(("name", "seed"), [("adam", 0), ("BruggeSquare", 1), ("BostonLib", 0), ("Eiffel", 1),
                                            ("graf", 2), ("BostonLib", 17)])
def test_lean_loop_gives_the_generic_loops_result(shared_data, name, seed):
    """Same samples, same decisions: with ``replay`` (no skipped local optimisations) the same H
    (to rounding) and the same inliers as ``run_ransac`` with the homography problem of
    ``solver.ransac`` (the implementation the lean loop replaced, kept as this reference)."""
    src, dst = _putative(shared_data, name)
    H, inliers = _lean(src, dst, seed, replay=True)
    peer = run_ransac(_homography_problem(src, dst, "peer"), 3.0, 0.999, seed)
    np.testing.assert_allclose(H, normalize_sign_frobenius(peer.model), atol=1e-6)
    np.testing.assert_array_equal(inliers, peer.inliers)


@pytest.mark.parametrize(("name", "seed", "changes"), [("Eiffel", 1, False), ("graf", 2, False),
                                                       ("BostonLib", 17, True), ("BostonLib", 91, True)])
def test_skipping_repeated_local_optimizations_costs_no_accuracy(shared_data, name, seed, changes):
    """``ransac_homography`` skips the local optimisation of a hypothesis with the best
    model's inlier set; against ground truth (the validation points under the estimate) that
    is as accurate as the reference that runs it (most runs are unchanged: ``changes`` marks
    two of the 8 in 1500 benchmark runs that are not)."""
    data = np.loadtxt(shared_data / "homography-pairs" / f"{name}_pts.txt")
    put, val = data[data[:, 6] == 0], data[data[:, 6] == 1]
    src, dst = put[:, 3:5].copy(), put[:, 0:2].copy()

    def val_rms(H):
        return float(np.sqrt(np.mean(transfer_error(H, val[:, 3:5], val[:, 0:2]) ** 2)))

    H, inliers = ransac_homography(src, dst, 3.0, seed=seed)
    H_ref, inliers_ref = _lean(src, dst, seed, replay=True)
    assert val_rms(H) <= val_rms(H_ref) + 1e-3
    assert abs(int(inliers.sum()) - int(inliers_ref.sum())) <= 2
    assert (np.abs(H - H_ref).max() > 1e-9) == changes


def test_lean_loop_without_local_optimization_matches_the_generic_loop(shared_data):
    src, dst = _putative(shared_data, "LePoint2")
    H, inliers = ransac_homography(src, dst, 3.0, seed=3, local_optimization=False)
    peer = run_ransac(_homography_problem(src, dst, "peer"), 3.0, 0.999, 3, local_optimization=False)
    np.testing.assert_allclose(H, normalize_sign_frobenius(peer.model), atol=1e-6)
    np.testing.assert_array_equal(inliers, peer.inliers)


def test_component_major_4point_solver_matches_the_batch_solver(shared_data):
    src, dst = _putative(shared_data, "BostonLib")  # many outliers: most samples are refused
    rng = np.random.default_rng(4)
    samples = draw_samples(rng, len(src), 4, 600)
    samples[:5] = [0, 1, 2, 2]  # repeated points: collinear, refused
    want, owner = homography_4point_batch(src[samples], dst[samples], oriented=True)
    got = _solve_4point(np.concatenate([src.T, dst.T])[:, samples.T])
    assert 50 < len(got) < 500 and len(got) == len(want)
    got = np.array([normalize_sign_frobenius(h.reshape(3, 3)) for h in got])
    np.testing.assert_allclose(got, [normalize_sign_frobenius(h) for h in want], atol=1e-9)
    # and on exact data every sample is accepted and exact
    H_true = np.array([[1.1, 0.05, 3.0], [-0.02, 0.95, -2.0], [1e-4, -2e-4, 1.0]])
    pts = rng.uniform(0, 100, size=(40, 2))
    s = draw_samples(rng, 40, 4, 50)
    s = s[np.ones(50, bool)]
    got = _solve_4point(np.concatenate([pts.T, apply_homography(H_true, pts).T])[:, s.T])
    ok_count = homography_4point_batch(pts[s], apply_homography(H_true, pts)[s], oriented=True)[0].shape[0]
    assert len(got) == ok_count > 40
    for h in got:
        np.testing.assert_allclose(normalize_sign_frobenius(h.reshape(3, 3)), normalize_sign_frobenius(H_true),
                                   atol=1e-9)


def test_residuals_are_squared_transfer_errors():
    rng = np.random.default_rng(3)
    src, dst = rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    H = rng.normal(size=(7, 3, 3))
    H[:, 2, :2] *= 0.1  # mostly finite
    S = np.vstack([src.T, np.ones(50)])
    want = np.stack([transfer_error(h, src, dst) ** 2 for h in H])
    np.testing.assert_allclose(_residuals(H.reshape(7, 9), S, dst.T), want, rtol=1e-10)  # the batched layout
    np.testing.assert_allclose(_residuals(H[3].reshape(1, 9), S, dst.T)[0], want[3], rtol=1e-10)  # one model


@pytest.mark.parametrize("n", [5, 17, 20, 47, 64, 65, 194])
def test_sampler_draws_what_draw_samples_draws(n):
    a, b = np.random.default_rng(n), np.random.default_rng(n)
    for count in (32, 64, 7, 300):
        want = draw_samples(a, n, 4, count)
        got = _draw_samples(b, n, count)
        np.testing.assert_array_equal(got, want.T)
        assert a.bit_generator.state == b.bit_generator.state
        # a draw of 32-bit halves in between (the preview's choice) leaves half a word buffered
        np.testing.assert_array_equal(a.choice(n, min(n, 3), replace=False), b.choice(n, min(n, 3), replace=False))
    assert (np.sort(got, axis=0)[1:] != np.sort(got, axis=0)[:-1]).all()  # distinct within a sample


def test_magsac_table_matches_the_closed_form():
    table = _tables()
    sigma = 2.5
    r2 = np.concatenate([np.linspace(0.0, 100.0, 20001), [1e6, np.inf, np.nan]])
    i, u = _lut_position(r2, table["per_x"] * 0.5 / sigma**2)
    w, loss = _interp(table["w"], table["w_slope"], i, u), _interp(table["loss"], table["loss_slope"], i, u)
    w_ref, loss_ref = _sigma_terms(r2, sigma)
    # the table is for sigma_max = 1; a loss scales with sigma_max^2 (only its ranking matters)
    loss_ref = loss_ref / sigma**2
    cap = loss_ref[-1]
    assert np.abs(loss - loss_ref).max() < 2e-7 * cap
    assert np.abs(w - np.maximum(w_ref, 0.0)).max() < 1e-5
    np.testing.assert_array_equal(w[-3:], 0.0)  # far, inf and NaN: no weight, the cap's loss
    np.testing.assert_allclose(loss[-3:], cap, rtol=1e-12)
    assert (w[r2 < 2.0 * sigma**2 * 0.5 * 3.644**2 * 0.999] > 0).all() and _LUT_NODES >= 1024


def test_inverse_iteration_finds_the_smallest_eigenvector():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(12, 40, 9))
    A[:, :, 8] = A[:, :, :8] @ rng.normal(size=8) * 1e-3 + 1e-3 * A[:, :, 8]  # nearly rank 8
    M = np.swapaxes(A, 1, 2) @ A
    vals, vecs = np.linalg.eigh(M)
    start = vecs[:, :, 0] + 0.05 * rng.normal(size=(12, 9))  # a nearby model, as in the refits
    for K in (1, 12):
        got = np.concatenate([_smallest_eigenvectors(M[k:k + K], start[k]) for k in range(0, 12, K)])
        want = vecs[:, :, 0]
        signs = np.sign((got * want).sum(axis=1))
        np.testing.assert_allclose(got * signs[:, None], want, atol=1e-6)
    # exact data: not positive definite, the eigh fallback; a 2-D null space: no fit
    B = rng.normal(size=(40, 9))
    B[:, 8] = B[:, :8] @ rng.normal(size=8)
    B2 = B.copy()
    B2[:, 7] = B2[:, :7] @ rng.normal(size=7)
    B2[:, 8] = B2[:, :7] @ rng.normal(size=7)
    for K in (1, 2):
        got = _smallest_eigenvectors(np.stack([B.T @ B] * K), np.ones(9))
        assert len(got) == K and np.abs(B @ got[0]).max() < 1e-8
        assert len(_smallest_eigenvectors(np.stack([B2.T @ B2] * K), np.ones(9))) == 0


def test_preview_cut_is_the_binomial_quantile():
    from scipy.stats import binom

    for ratio in (0.05, 0.1, 0.258, 0.5, 0.9, 0.99):
        assert _preview_cut(ratio, 32) == int(binom.ppf(0.003, 32, ratio))
    assert _preview_cut(0.0, 32) == 0 and _preview_cut(1.0, 32) == 32


def test_final_fit_minimises_the_transfer_error():
    """The refit weights each pair's DLT residual by 1 / w^2, which turns it into the transfer
    error in ``dst``: with noise in ``dst`` only (1 px) and a strongly projective H (w varies by
    3x over the image) the result has a lower summed squared transfer error on the true
    inliers than the plain DLT of the same pairs (the objective), and lies closer to the
    true H on the noise-free points (over 5 scenes)."""
    from solver.homography import fit_homography

    H_true = np.array([[1.1, 0.2, 30.0], [-0.1, 0.9, 10.0], [1.2e-3, 6e-4, 1.0]])
    ours_err, dlt_err = [], []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        src = rng.uniform(0, 1000, (150, 2))
        exact = apply_homography(H_true, src)
        dst = exact + rng.normal(scale=1.0, size=exact.shape)
        bad = rng.permutation(150)[:30]
        dst[bad] = rng.uniform(0, 1500, (30, 2))
        good = np.ones(150, dtype=bool)
        good[bad] = False
        H, inliers = ransac_homography(src, dst, 3.0, seed=seed)
        H_dlt = fit_homography(src[inliers], dst[inliers])
        assert inliers[bad].sum() <= 2
        assert (transfer_error(H, src[inliers], dst[inliers]) ** 2).sum() < (
            transfer_error(H_dlt, src[inliers], dst[inliers]) ** 2).sum()
        truth = rng.uniform(0, 1000, (200, 2))
        ours_err.append(np.sqrt(np.mean(transfer_error(H, truth, apply_homography(H_true, truth)) ** 2)))
        dlt_err.append(np.sqrt(np.mean(transfer_error(H_dlt, truth, apply_homography(H_true, truth)) ** 2)))
    assert np.mean(ours_err) < np.mean(dlt_err), (ours_err, dlt_err)
