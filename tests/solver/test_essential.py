"""fit_essential, decompose_essential and relative_pose against synthetic scenes with known
cameras (ground truth ``E = [t]x R`` from the true relative pose, compared after the
contract's normalisation).

Noise bound. As for F (see test_fundamental.py) but with the 5 degrees of freedom of E: over
n pairs with Gaussian noise sigma per coordinate in both images, the least-squares E leaves a
Sampson residual sum (in pixels) of ``sigma^2 chi2(n - 5)`` and an estimation error sum on the
noise-free pairs of ``sigma^2 chi2(5)``. fit_essential refines the linear estimate by
minimising exactly that Sampson error, so averaged over 30 scenes the two must be within
10 % of n - 5 and 35 % of 5 (3 standard errors of the mean: 2.6 % and 11.5 %). The linear
estimate alone, projected to singular values (1, 1, 0), fails the second bound by far
(measured: ~100 times 5), which is why the refinement is on by default.
"""

import numpy as np
import pytest

from helpers import homogeneous_error, relative_pose_of
from solver.camera import intrinsic_matrix
from solver.errors import CheiralityError, DegenerateInput, InvalidInput, NotEnoughData
from solver.essential import decompose_essential, essential_from_pose, fit_essential, relative_pose
from solver.fundamental import sampson_distance
from solver.linalg import skew
from solver.so3 import rotation_angle_deg
from solver.synthetic import camera_looking_at, project_all, random_scene


def scene(seed=0, n=50, noise=0.0, **kwargs):
    cams, X = random_scene(n, 2, seed=seed, **kwargs)
    return cams, X, project_all(cams, X), project_all(cams, X, noise=noise, seed=700 + seed)


def pixel_sampson(E, cams, x1, x2):
    F = np.linalg.inv(cams[1].K).T @ E @ np.linalg.inv(cams[0].K)
    return sampson_distance(F, x1, x2)


@pytest.mark.parametrize("seed", range(4))
def test_noise_free_gives_true_essential_and_pose(seed):
    cams, _, x, _ = scene(seed, arc_deg=40.0 + 25 * seed)
    R_true, t_true = relative_pose_of(*cams)
    E = fit_essential(x[0], x[1], cams[0].K, cams[1].K)
    assert homogeneous_error(E, essential_from_pose(R_true, t_true)) < 1e-8
    np.testing.assert_allclose(np.linalg.svd(E, compute_uv=False), [2**-0.5, 2**-0.5, 0.0], atol=1e-12)
    assert E.flat[np.argmax(np.abs(E))] > 0
    R, t = relative_pose(x[0], x[1], cams[0].K, cams[1].K)
    assert np.max(np.abs(R - R_true)) < 1e-8
    assert np.max(np.abs(t - t_true)) < 1e-8
    assert abs(np.linalg.norm(t) - 1.0) < 1e-12 and abs(np.linalg.det(R) - 1.0) < 1e-12


def test_forward_motion_and_general_intrinsics():
    """Camera 2 straight ahead of camera 1 (epipole inside the image), skewed K, 8 pairs."""
    rng = np.random.default_rng(11)
    X = rng.uniform(-1.5, 1.5, size=(8, 3)) + [0, 8, 0]
    K1 = intrinsic_matrix(1100.0, 1050.0, 600.0, 420.0, skew=2.0)
    K2 = intrinsic_matrix(900.0, 930.0, 650.0, 470.0)
    cams = [camera_looking_at([0, 0, 0], [0, 8, 0], K1), camera_looking_at([0.1, 2, 0.05], [0.2, 8, 0], K2)]
    x = project_all(cams, X)
    R_true, t_true = relative_pose_of(*cams)
    R, t = relative_pose(x[0], x[1], K1, K2)
    assert np.max(np.abs(R - R_true)) < 1e-8 and np.max(np.abs(t - t_true)) < 1e-8


def test_decompose_essential_gives_four_distinct_proper_candidates():
    cams, _, _, _ = scene(3)
    R_true, t_true = relative_pose_of(*cams)
    E = essential_from_pose(R_true, t_true)
    candidates = decompose_essential(E)
    assert len(candidates) == 4
    for R, t in candidates:
        assert abs(np.linalg.det(R) - 1.0) < 1e-12
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert abs(np.linalg.norm(t) - 1.0) < 1e-12
        assert homogeneous_error(skew(t) @ R, E) < 1e-12 or homogeneous_error(-skew(t) @ R, E) < 1e-12
    matches = [np.max(np.abs(R - R_true)) < 1e-10 and np.max(np.abs(t - t_true)) < 1e-10 for R, t in candidates]
    assert sum(matches) == 1
    rotations = [R for R, _ in candidates]
    assert rotation_angle_deg(rotations[0], rotations[2]) > 1.0  # the twisted pair differs
    np.testing.assert_allclose(candidates[0][1], -candidates[1][1])


def test_noisy_fit_is_least_squares_level():
    sigma, n = 0.5, 100
    residual, estimation, rot_err = [], [], []
    for seed in range(30):
        cams, _, x, xn = scene(seed, n, sigma)
        E = fit_essential(xn[0], xn[1], cams[0].K, cams[1].K)
        residual.append((pixel_sampson(E, cams, xn[0], xn[1]) ** 2).sum() / sigma**2)
        estimation.append((pixel_sampson(E, cams, x[0], x[1]) ** 2).sum() / sigma**2)
        R, t = relative_pose(xn[0], xn[1], cams[0].K, cams[1].K)
        assert homogeneous_error(essential_from_pose(R, t), E) < 1e-10  # the pose is that E's
        rot_err.append(rotation_angle_deg(R, relative_pose_of(*cams)[0]))
    assert abs(np.mean(residual) / (n - 5) - 1.0) < 0.10
    assert abs(np.mean(estimation) / 5.0 - 1.0) < 0.35
    assert np.max(rot_err) < 0.5  # degrees; a sanity bound, the chi-square ones are the test


def test_linear_only_estimate_is_much_worse_under_noise():
    """Documents why refine=True is the default (and that the switch works)."""
    sigma = 0.5
    est_linear, est_refined = [], []
    for seed in range(5):
        cams, _, x, xn = scene(seed, 100, sigma)
        for refine, out in ((False, est_linear), (True, est_refined)):
            E = fit_essential(xn[0], xn[1], cams[0].K, cams[1].K, refine=refine)
            out.append((pixel_sampson(E, cams, x[0], x[1]) ** 2).sum() / sigma**2)
    assert np.mean(est_linear) > 5 * np.mean(est_refined)


def test_mismatched_rows_raise_cheirality_error():
    cams, _, x, _ = scene(0, 40)
    shuffled = x[1][np.random.default_rng(0).permutation(40)]
    with pytest.raises(CheiralityError, match="relative_pose: no relative pose puts more than half"):
        relative_pose(x[0], shuffled, cams[0].K, cams[1].K)


def test_points_split_around_camera_two_raise_cheirality_error():
    """Half the points behind camera 2 (projected ignoring the sign of depth, as a wrong
    marking could give): no candidate has a majority in front of both cameras."""
    rng = np.random.default_rng(0)
    half = np.column_stack([rng.uniform(0.2, 2, 30), rng.uniform(-2, 2, 30), rng.uniform(4, 8, 30)])
    X = np.concatenate([half, half * [-1, 1, 1]])
    K = intrinsic_matrix(1000.0, 1000.0, 640.0, 480.0)
    cam2 = camera_looking_at([0, 0, 6], [5, 0, 6], K)

    def project_ignoring_sign(R, t):
        h = (X @ R.T + t) @ K.T
        return h[:, :2] / h[:, 2:]

    x1 = project_ignoring_sign(np.eye(3), np.zeros(3))
    x2 = project_ignoring_sign(cam2.R, cam2.t)
    with pytest.raises(CheiralityError):
        relative_pose(x1, x2, K, K)


def test_errors_name_the_cause():
    cams, _, x, _ = scene(0, 20)
    K1, K2 = cams[0].K, cams[1].K
    with pytest.raises(NotEnoughData, match="fit_essential needs 8 point pairs, got 7"):
        fit_essential(x[0][:7], x[1][:7], K1, K2)
    with pytest.raises(NotEnoughData, match="relative_pose needs 8 point pairs, got 5"):
        relative_pose(x[0][:5], x[1][:5], K1, K2)
    with pytest.raises(InvalidInput, match="K2 is singular"):
        fit_essential(x[0], x[1], K1, np.zeros((3, 3)))
    with pytest.raises(InvalidInput, match="K1"):
        relative_pose(x[0], x[1], np.eye(2), K2)
    bad = x[1].copy()
    bad[4, 0] = np.nan
    with pytest.raises(InvalidInput, match="row 4"):
        fit_essential(x[0], bad, K1, K2)
    with pytest.raises(DegenerateInput, match="rank below 2"):
        decompose_essential(np.outer([1.0, 0, 0], [0, 1.0, 0]))
    with pytest.raises(InvalidInput, match="must be singular"):
        decompose_essential(np.eye(3))


def test_planar_scene_is_degenerate():
    cams, _, x, _ = scene(2, 30, planar=True)
    with pytest.raises(DegenerateInput, match="one plane"):
        fit_essential(x[0], x[1], cams[0].K, cams[1].K)
    with pytest.raises(DegenerateInput, match="relative_pose:"):
        relative_pose(x[0], x[1], cams[0].K, cams[1].K)
