"""fit_fundamental (8- and 7-point), projective_cameras and the projective-to-metric pipeline of
notes 2.12, against synthetic scenes with known cameras.

Ground truth: ``F = K2^-T [t]x R K1^-1`` from the true relative pose, cross-checked against
``[e2]x P2 P1^+`` from the true camera matrices; compared after the contract's normalisation.

Noise bound. With Gaussian noise of sigma per coordinate in both images, the squared Sampson
distance of a pair to the true F is ``sigma^2 chi2(1)``. The least-squares F (7 parameters)
then leaves a residual sum over n pairs of ``sigma^2 chi2(n - 7)`` and, measured on the
noise-free pairs, an estimation error sum of ``sigma^2 chi2(7)`` (Hartley & Zisserman Result
5.2). The normalised 8-point estimate is close to that (H&Z 11.2); averaged over 30 scenes the
sums must be within 10 % of n - 7 and 30 % of 7, about 3 standard errors of the mean (2.7 %
and 10 %), so only an estimate clearly worse than least squares fails.
"""

import numpy as np
import pytest

from helpers import homogeneous_error, relative_pose_of
from solver.camera import Camera, intrinsic_matrix
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData
from solver.fundamental import (
    epipoles,
    fit_fundamental,
    fundamental_7point,
    fundamental_from_cameras,
    fundamental_from_pose,
    projective_cameras,
    sampson_distance,
)
from solver.space_homography import apply_space_homography, fit_space_homography
from solver.synthetic import camera_looking_at, project_all, random_scene
from solver.triangulation import niter2, triangulate


def scene(seed=0, n=50, noise=0.0, **kwargs):
    """``(cams, X, x, x_noisy)`` of a random two-view scene."""
    cams, X = random_scene(n, 2, seed=seed, **kwargs)
    return cams, X, project_all(cams, X), project_all(cams, X, noise=noise, seed=500 + seed)


def true_fundamental(cams):
    R, t = relative_pose_of(*cams)
    return fundamental_from_pose(cams[0].K, cams[1].K, R, t)


@pytest.mark.parametrize("seed", range(4))
def test_noise_free_gives_true_fundamental(seed):
    cams, _, x, _ = scene(seed)
    F_true = true_fundamental(cams)
    assert homogeneous_error(fundamental_from_cameras(cams[0].P, cams[1].P), F_true) < 1e-12
    F = fit_fundamental(x[0], x[1])
    assert homogeneous_error(F, F_true) < 1e-8
    assert abs(np.linalg.norm(F) - 1.0) < 1e-12
    assert F.flat[np.argmax(np.abs(F))] > 0
    assert np.linalg.svd(F, compute_uv=False)[2] < 1e-12  # rank 2


def test_general_intrinsics_and_wide_arc():
    """Skew, non-square pixels, different cameras, 120 degrees apart, exactly 8 pairs."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, size=(8, 3))
    K1 = intrinsic_matrix(900.0, 950.0, 310.0, 250.0, skew=3.0)
    K2 = intrinsic_matrix(1500.0, 1400.0, 700.0, 500.0, skew=-5.0)
    cams = [camera_looking_at([5, -2, 1], [0, 0, 0], K1), camera_looking_at([-4, -3, 2], [0.1, 0, 0], K2)]
    x = project_all(cams, X)
    assert homogeneous_error(fit_fundamental(x[0], x[1]), true_fundamental(cams)) < 1e-8


def test_epipoles_are_the_other_camera_centres():
    cams, _, x, _ = scene(1)
    e1, e2 = epipoles(fit_fundamental(x[0], x[1]))
    h1 = cams[0].P @ np.append(cams[1].center, 1.0)
    h2 = cams[1].P @ np.append(cams[0].center, 1.0)
    assert min(np.linalg.norm(e1 - h1 / np.linalg.norm(h1)), np.linalg.norm(e1 + h1 / np.linalg.norm(h1))) < 1e-8
    assert min(np.linalg.norm(e2 - h2 / np.linalg.norm(h2)), np.linalg.norm(e2 + h2 / np.linalg.norm(h2))) < 1e-8


@pytest.mark.parametrize("seed", range(6))
def test_seven_point_contains_the_true_fundamental(seed):
    cams, _, x, _ = scene(seed, n=7)
    candidates = fundamental_7point(x[0], x[1])
    assert 1 <= len(candidates) <= 3
    F_true = true_fundamental(cams)
    assert min(homogeneous_error(F, F_true) for F in candidates) < 1e-8
    for F in candidates:  # every candidate fits the 7 pairs exactly and has rank 2
        assert np.max(sampson_distance(F, x[0], x[1])) < 1e-8
        assert np.linalg.svd(F, compute_uv=False)[2] < 1e-12
    assert np.array_equal(fit_fundamental(x[0], x[1], method="7point"), candidates[0])


def test_noisy_fit_is_least_squares_level():
    sigma, n = 0.5, 100
    residual, estimation = [], []
    for seed in range(30):
        _, _, x, xn = scene(seed, n, sigma)
        F = fit_fundamental(xn[0], xn[1])
        residual.append((sampson_distance(F, xn[0], xn[1]) ** 2).sum() / sigma**2)
        estimation.append((sampson_distance(F, x[0], x[1]) ** 2).sum() / sigma**2)
    assert abs(np.mean(residual) / (n - 7) - 1.0) < 0.10
    assert abs(np.mean(estimation) / 7.0 - 1.0) < 0.30


def test_sampson_distance_matches_optimal_correction():
    """Sampson's first-order distance against the exact one (the optimal correction of both
    marks onto the epipolar geometry): for 0.5 px noise, equal to better than 1e-3 relative."""
    cams, _, _, xn = scene(2, 200, 0.5)
    F = true_fundamental(cams)
    c1, c2 = niter2(F, xn[0], xn[1])
    exact = np.sqrt(((c1 - xn[0]) ** 2).sum(axis=1) + ((c2 - xn[1]) ** 2).sum(axis=1))
    np.testing.assert_allclose(sampson_distance(F, xn[0], xn[1]), exact, rtol=1e-3, atol=1e-9)
    assert np.max(sampson_distance(F, c1, c2)) < 1e-9


def test_projective_cameras_reproduce_F_and_metric_rectification_recovers_scene():
    """Notes 2.12 end to end: F, canonical cameras, projective triangulation, then the space
    homography from the 3D points fixes the true scene to 1e-8 (relative)."""
    cams, X, x, _ = scene(4, 30)
    F = fit_fundamental(x[0], x[1])
    P1, P2 = projective_cameras(F)
    np.testing.assert_array_equal(P1, np.hstack([np.eye(3), np.zeros((3, 1))]))
    assert np.linalg.matrix_rank(P2) == 3
    assert abs(np.linalg.norm(P2[:, :3]) - 1.0) < 1e-12 and abs(np.linalg.norm(P2[:, 3]) - 1.0) < 1e-12
    assert homogeneous_error(fundamental_from_cameras(P1, P2), F) < 1e-10
    for a, b in zip(projective_cameras(-3.0 * F), (P1, P2), strict=True):  # scale and sign of F do not matter
        np.testing.assert_allclose(a, b, atol=1e-12)
    X_proj = triangulate(np.stack([P1, P2]), x)
    T = fit_space_homography(X_proj, X)
    assert np.max(np.linalg.norm(apply_space_homography(T, X_proj) - X, axis=1)) < 1e-8 * np.ptp(X)


def test_projective_cameras_refuse_non_fundamental_matrices():
    with pytest.raises(InvalidInput, match="rank 2"):
        projective_cameras(np.eye(3))
    with pytest.raises(DegenerateInput, match="rank 1"):
        projective_cameras(np.outer([1.0, 2, 3], [0.0, 1, 1]))
    with pytest.raises(InvalidInput):
        projective_cameras(np.full((3, 3), np.nan))


def test_errors_name_the_cause():
    _, _, x, _ = scene(0, 20)
    with pytest.raises(NotEnoughData, match="fit_fundamental needs 8 point pairs, got 7"):
        fit_fundamental(x[0][:7], x[1][:7])
    with pytest.raises(NotEnoughData, match="fit_fundamental needs 7 point pairs, got 6"):
        fit_fundamental(x[0][:6], x[1][:6], method="7point")
    with pytest.raises(InvalidInput, match="exactly 7"):
        fit_fundamental(x[0][:8], x[1][:8], method="7point")
    with pytest.raises(InvalidInput, match="method"):
        fit_fundamental(x[0], x[1], method="normalized")
    bad = x[0].copy()
    bad[3] = [np.inf, 0.0]
    with pytest.raises(InvalidInput, match="row 3"):
        fit_fundamental(bad, x[1])
    with pytest.raises(InvalidInput, match="one row per correspondence"):
        fit_fundamental(x[0], x[1][:-1])
    with pytest.raises(DegenerateInput, match="fit_fundamental: x1: all 20 points are at the same place"):
        fit_fundamental(np.ones((20, 2)), x[1])


def test_planar_scene_is_degenerate():
    _, _, x, _ = scene(1, 40, planar=True)
    with pytest.raises(DegenerateInput, match="one plane"):
        fit_fundamental(x[0], x[1])


def test_pure_rotation_is_degenerate():
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, size=(30, 3)) + [0, 0, 5]
    K = intrinsic_matrix(1000.0, 1000.0, 640.0, 480.0)
    centre = [0.0, 0.0, 0.0]
    cams = [camera_looking_at(centre, [0, 0.2, 5], K), camera_looking_at(centre, [0.6, 0, 5], K)]
    x = project_all(cams, X)
    with pytest.raises(DegenerateInput, match="only rotated"):
        fit_fundamental(x[0], x[1])
    with pytest.raises(DegenerateInput):
        fundamental_from_cameras(cams[0].P, cams[1].P)


def test_duplicated_points_are_degenerate():
    _, _, x, _ = scene(2, 7)
    x1 = np.concatenate([x[0], x[0][:3]])
    x2 = np.concatenate([x[1], x[1][:3]])
    with pytest.raises(DegenerateInput):
        fit_fundamental(x1, x2)


def test_camera_helpers_agree_on_a_known_pose():
    K = intrinsic_matrix(800.0, 800.0, 320.0, 240.0)
    c1 = Camera(K, np.eye(3), np.zeros(3))
    c2 = Camera(K, np.eye(3), [-1.0, 0.0, 0.0])  # sideways translation: horizontal epipolar lines
    F = fundamental_from_cameras(c1.P, c2.P)
    assert homogeneous_error(F, np.array([[0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])) < 1e-12
