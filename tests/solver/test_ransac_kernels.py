"""The inner kernels of solver.ransac that the speed work replaced, each against a peer.

Blocked Sampson distances against :func:`solver.fundamental.sampson_distance`; the 7-point
solver from precomputed rows against the one from points and the true F; the two-triangulation
cheirality counts and the closed-form candidate choice against
:func:`solver.essential.cheirality_counts`; the MAGSAC++ weights and loss on NaN and inf.
"""

import numpy as np
from helpers import relative_pose_of

from solver import synthetic
from solver.essential import cheirality_counts, decompose_essential, essential_from_pose, normalized_coordinates
from solver.fundamental import fundamental_from_pose, sampson_distance
from solver.linalg import homogeneous, normalize_sign_frobenius
from solver.minimal import fundamental_7point_batch, fundamental_7point_rows
from solver.ransac import (_cheirality_four, _front_counts, _preview, _fundamental_problem, _sampson_squared,
                           sigma_consensus_loss, sigma_consensus_weights)


def _two_view(seed, n=300, outliers=0.3, clean=False):
    cams, X = synthetic.random_scene(n, 2, seed=seed)
    x = synthetic.project_all(cams, X)
    if clean:
        return cams, x
    rng = np.random.default_rng(seed)
    x = x + rng.normal(scale=0.5, size=x.shape)
    bad = rng.permutation(n)[: int(outliers * n)]
    x[1, bad] = rng.uniform([0, 0], [cams[1].width, cams[1].height], size=(len(bad), 2))
    return cams, x


def test_blocked_sampson_matches_sampson_distance():
    cams, x = _two_view(0)
    rng = np.random.default_rng(1)
    F = rng.normal(size=(120, 3, 3))  # 120 x 300 residuals: several blocks of _SAMPSON_CHUNK
    F[0] = fundamental_from_pose(cams[0].K, cams[1].K, *relative_pose_of(cams[0], cams[1]))
    h1, h2 = homogeneous(x[0]), homogeneous(x[1])
    kronT = (h2[:, :, None] * h1[:, None, :]).reshape(-1, 9).T
    got = _sampson_squared(F, np.ascontiguousarray(h1.T), np.ascontiguousarray(h2.T), np.ascontiguousarray(kronT))
    want = np.stack([sampson_distance(f, x[0], x[1]) ** 2 for f in F])
    assert got.shape == (120, 300)
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12)
    assert np.median(np.sqrt(got[0])) < 1.0  # the true F: most pairs within the 0.5 px noise


def test_fundamental_7point_rows_matches_points_and_finds_the_true_F():
    cams, clean = _two_view(2, n=70, clean=True)
    F_true = normalize_sign_frobenius(fundamental_from_pose(cams[0].K, cams[1].K, *relative_pose_of(cams[0], cams[1])))
    # noise-free samples in conditioned coordinates, and F back in pixels for the comparison
    scale = 1.0 / 500.0
    x1, x2 = (clean[0] - 500.0) * scale, (clean[1] - 500.0) * scale
    T = np.array([[scale, 0, -500.0 * scale], [0, scale, -500.0 * scale], [0, 0, 1]])
    samples = np.arange(70).reshape(10, 7)
    F_pts, owner_pts = fundamental_7point_batch(x1[samples], x2[samples])
    h1 = np.concatenate([x1[samples], np.ones((10, 7, 1))], axis=2)
    h2 = np.concatenate([x2[samples], np.ones((10, 7, 1))], axis=2)
    F_rows, owner_rows = fundamental_7point_rows((h2[:, :, :, None] * h1[:, :, None, :]).reshape(10, 7, 9))
    np.testing.assert_array_equal(owner_pts, owner_rows)
    np.testing.assert_allclose(F_pts, F_rows, atol=1e-12)
    for b in range(10):
        cands = [normalize_sign_frobenius(T.T @ f @ T) for f in F_rows[owner_rows == b]]
        assert min(np.linalg.norm(c - F_true) for c in cands) < 1e-6


def test_two_triangulation_cheirality_and_candidate_choice_match_cheirality_counts():
    for seed in range(4):
        cams, x = _two_view(seed)
        K = cams[0].K
        R, t = relative_pose_of(cams[0], cams[1])
        candidates = decompose_essential(essential_from_pose(R, t))
        y1, y2 = normalized_coordinates(x[0], K), normalized_coordinates(x[1], K)
        four = _cheirality_four(candidates, y1, y2)
        plain = [cheirality_counts(Rc, tc, y1, y2) for Rc, tc in candidates]
        for (c4, m4), (cp, mp) in zip(four, plain, strict=True):
            assert c4 == cp
            np.testing.assert_array_equal(m4, mp)
        front = _front_counts(candidates, y1, y2)
        best = int(np.argmax([c for c, _ in plain]))
        assert int(np.argmax(front)) == best and front[best] == plain[best][0]
        assert np.allclose(candidates[best][0], R, atol=1e-9)  # and it is the true pose


def test_sigma_terms_treat_nan_and_inf_as_far_outliers():
    far = np.array([np.nan, np.inf, 1e300, 100.0])
    w = sigma_consensus_weights(far, 1.0)
    loss = sigma_consensus_loss(far, 1.0)
    np.testing.assert_array_equal(w, 0.0)
    np.testing.assert_allclose(loss, loss[-1], rtol=1e-12)  # the constant beyond 3.64 sigma_max
    small = np.array([0.0, 1e-4])
    np.testing.assert_allclose(sigma_consensus_weights(small, 1.0), [1.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(sigma_consensus_loss(small, 1.0), small / 2, rtol=2e-2, atol=1e-12)


def test_preview_with_a_first_look_keeps_the_true_model():
    cams, x = _two_view(5, outliers=0.5)
    problem = _fundamental_problem(x[0], x[1], "test")
    rng = np.random.default_rng(0)
    F = rng.normal(size=(400, 3, 3))  # >= _PRE_PREVIEW_MIN: the two-stage preview
    F /= np.linalg.norm(F, axis=(1, 2), keepdims=True)
    F[123] = normalize_sign_frobenius(fundamental_from_pose(cams[0].K, cams[1].K, *relative_pose_of(cams[0], cams[1])))
    kept_true = 0
    for trial in range(20):
        kept = _preview(problem, F, 0.45, 1.0, np.random.default_rng(trial))
        kept_true += any(np.allclose(k, F[123]) for k in kept)
        assert len(kept) < 40  # random models are dropped
    assert kept_true >= 19
