"""Rotating cameras (notes 1.3-1.4, 1.7): single-axis angle, rotation and focal from H.

Ground truth: points seen by a camera that turns about its centre between two photos.
Noise-free inputs recover the angle / rotation / focal to 1e-8 relative. Noise bounds are
stated at each test.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.camera import intrinsic_matrix
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData, SolverError
from solver.homography import fit_homography
from solver.rotating_camera import (
    _angle_cost,
    _pan_equations,
    estimate_pan_angle,
    estimate_pan_angle_linear,
    focal_from_homography,
    rotation_about_y,
    rotation_and_focal_from_homography,
    rotation_from_homography,
    viewing_angle_from_homography,
)
from solver.so3 import rotation_angle_deg, rotation_from_vector

W, H_IMG = 1280, 960


def _rotated_pair(R, K1, K2=None, n=60, seed=0, sigma=0.0, y_range=None):
    """Pixels ``x1, x2 (n, 2)`` of directions seen by both cameras, ``x2_cam = R @ x1_cam``."""
    K2 = K1 if K2 is None else K2
    rng = np.random.default_rng(seed)
    x1 = np.empty((0, 2))
    x2 = np.empty((0, 2))
    while len(x1) < n:
        u = rng.uniform([0, 0], [W, H_IMG], size=(4 * n, 2))
        if y_range is not None:
            u[:, 1] = K1[1, 2] + rng.uniform(-y_range, y_range, size=4 * n)
        d1 = np.linalg.solve(K1, np.vstack([u.T, np.ones(4 * n)])).T
        d2 = d1 @ R.T
        p2 = d2 @ K2.T
        ok = (d2[:, 2] > 0) & (p2[:, 0] / p2[:, 2] > 0) & (p2[:, 0] / p2[:, 2] < W)
        ok &= (p2[:, 1] / p2[:, 2] > 0) & (p2[:, 1] / p2[:, 2] < H_IMG)
        x1 = np.vstack([x1, u[ok]])
        x2 = np.vstack([x2, p2[ok, :2] / p2[ok, 2:3]])
    x1, x2 = x1[:n], x2[:n]
    if sigma:
        x1 = x1 + rng.normal(scale=sigma, size=x1.shape)
        x2 = x2 + rng.normal(scale=sigma, size=x2.shape)
    return x1, x2


K = intrinsic_matrix(1000.0, 1000.0, W / 2, H_IMG / 2)


# ------------------------------------------------------------------ single-axis angle (1.4)


@pytest.mark.parametrize("theta", [0.0, 0.02, 0.3, -0.45, 0.8])
def test_pan_angle_noise_free(theta):
    x1, x2 = _rotated_pair(rotation_about_y(theta), K, seed=1)
    for estimate in (estimate_pan_angle(x1, x2, K), estimate_pan_angle(x1, x2, K, refine=True),
                     estimate_pan_angle_linear(x1, x2, K)):
        assert estimate == pytest.approx(theta, abs=1e-10)


def test_pan_angle_normalized_coordinates_and_two_K():
    theta = 0.25
    K2 = intrinsic_matrix(1400.0, 1400.0, 600.0, 500.0)
    x1, x2 = _rotated_pair(rotation_about_y(theta), K, K2, seed=2)
    assert estimate_pan_angle(x1, x2, K, K2=K2) == pytest.approx(theta, abs=1e-10)
    n1 = (x1 - K[:2, 2]) / 1000.0
    n2 = (x2 - K2[:2, 2]) / 1400.0
    assert estimate_pan_angle(n1, n2) == pytest.approx(theta, abs=1e-10)
    # The convention: R_Y(theta) maps camera-1 coordinates to camera-2 coordinates.
    d1 = np.array([n1[0, 0], n1[0, 1], 1.0])
    d2 = rotation_about_y(theta) @ d1
    assert d2[:2] / d2[2] == pytest.approx(n2[0], abs=1e-12)


def test_pan_angle_is_the_constrained_minimum():
    """The estimate minimises the cost of eq. 14 on the circle: compare with a dense grid,
    and with the linear (unconstrained) estimate projected onto the circle."""
    x1, x2 = _rotated_pair(rotation_about_y(0.35), K, seed=3, sigma=2.0, n=15)
    n1, n2 = (x1 - K[:2, 2]) / 1000.0, (x2 - K[:2, 2]) / 1000.0
    A, g = _pan_equations(n1, n2)
    M, b, gg = A.T @ A, A.T @ g, g @ g
    theta = estimate_pan_angle(x1, x2, K)
    grid = np.linspace(-np.pi / 2, np.pi / 2, 200_001)
    costs = _angle_cost(grid, M, b, gg)
    assert _angle_cost(theta, M, b, gg) <= costs.min() + 1e-15
    assert abs(theta - grid[np.argmin(costs)]) < 2e-5
    assert _angle_cost(theta, M, b, gg) <= _angle_cost(estimate_pan_angle_linear(x1, x2, K), M, b, gg)
    # Lagrange condition (M - mu I) u = -b for u = (sin, cos): M u + b parallel to u.
    u = np.array([np.sin(theta), np.cos(theta)])
    grad = M @ u + b
    assert abs(grad[0] * u[1] - grad[1] * u[0]) < 1e-9 * np.linalg.norm(M)


def test_pan_angle_points_on_the_horizon_row():
    """Points on the row y = 0 make f_i = 0 in eq. 13: the linear system is singular without
    noise, and with noise on y its solution has a random sign (errors of 180 degrees). The
    constrained estimate stays exact / accurate."""
    theta = 0.3
    x1, x2 = _rotated_pair(rotation_about_y(theta), K, seed=4, y_range=0.0, n=20)
    assert np.allclose(x2[:, 1], K[1, 2])
    assert estimate_pan_angle(x1, x2, K) == pytest.approx(theta, abs=1e-10)
    with pytest.raises(DegenerateInput):
        estimate_pan_angle_linear(x1, x2, K)
    errors_constrained, errors_linear = [], []
    for seed in range(40):
        x1, x2 = _rotated_pair(rotation_about_y(theta), K, seed=100 + seed, y_range=0.0, n=20, sigma=0.5)
        errors_constrained.append(estimate_pan_angle(x1, x2, K) - theta)
        errors_linear.append(estimate_pan_angle_linear(x1, x2, K) - theta)
    errors_constrained, errors_linear = np.abs(errors_constrained), np.abs(errors_linear)
    # 0.5 px noise on 20 points, f = 1000 px: the angle is good to ~1e-4 rad (0.03 px / f
    # averaged); we allow 1e-3. The linear estimate flips by pi in a good part of the trials.
    assert errors_constrained.max() < 1e-3
    assert np.mean(errors_linear > 1.0) > 0.25


def test_pan_angle_with_noise_general_points():
    """0.5 px noise, 40 points over the image, f = 1000 px: each point pair fixes theta to about
    sigma / f * sqrt(2) / |d x / d theta| with |dx/dtheta| = 1 + x^2 >= 1, so 40 pairs give a
    standard deviation below 0.5e-3 / sqrt(40) * 1.5 ~ 1.2e-4 rad; we require 5e-4 on each trial,
    and the refined (geometric) estimate no worse than the algebraic one on average + 5 %."""
    theta = -0.4
    err, err_ref, err_lin = [], [], []
    for seed in range(30):
        x1, x2 = _rotated_pair(rotation_about_y(theta), K, seed=200 + seed, n=40, sigma=0.5)
        err.append(estimate_pan_angle(x1, x2, K) - theta)
        err_ref.append(estimate_pan_angle(x1, x2, K, refine=True) - theta)
        err_lin.append(estimate_pan_angle_linear(x1, x2, K) - theta)
    rms = lambda e: np.sqrt(np.mean(np.square(e)))  # noqa: E731
    assert np.abs(err).max() < 5e-4 and np.abs(err_ref).max() < 5e-4
    assert rms(err_ref) < 1.05 * rms(err)
    assert rms(err) < 1.05 * rms(err_lin)


def test_pan_angle_bad_input():
    with pytest.raises(NotEnoughData):
        estimate_pan_angle(np.empty((0, 2)), np.empty((0, 2)))
    with pytest.raises(InvalidInput, match="row 1"):
        estimate_pan_angle([[0, 0], [np.nan, 0]], [[0, 0], [0, 0]])
    with pytest.raises(InvalidInput, match="K is singular"):
        estimate_pan_angle([[0, 0]], [[0, 0]], K=np.zeros((3, 3)))


# ------------------------------------------------------------- rotation and focal from H (1.7)


ROTATIONS = [np.array([0.0, 0.35, 0.0]), np.array([0.2, -0.3, 0.05]), np.array([0.3, 0.0, 0.1]),
             np.array([-0.1, 0.15, 0.6])]


@pytest.mark.parametrize("rvec", ROTATIONS)
def test_rotation_from_homography_noise_free(rvec):
    R = rotation_from_vector(rvec)
    K1 = intrinsic_matrix(1000.0, 1020.0, 630.0, 470.0, 1.5)
    K2 = intrinsic_matrix(1300.0, 1290.0, 650.0, 490.0)
    x1, x2 = _rotated_pair(R, K1, K2, seed=5)
    H = fit_homography(x1, x2)
    assert np.abs(rotation_from_homography(H, K1, K2) - R).max() < 1e-8
    assert np.abs(rotation_from_homography(-H, K1, K2) - R).max() < 1e-8  # sign of H irrelevant


@pytest.mark.parametrize("rvec", ROTATIONS)
def test_focal_from_homography_noise_free(rvec):
    R = rotation_from_vector(rvec)
    f, pp = 1100.0, (W / 2, H_IMG / 2)
    Kf = intrinsic_matrix(f, f, *pp)
    H = Kf @ R @ np.linalg.inv(Kf)
    assert focal_from_homography(H, pp) == pytest.approx(f, rel=1e-8)
    R_est, f_est = rotation_and_focal_from_homography(3.0 * H, pp)
    assert f_est == pytest.approx(f, rel=1e-8) and np.abs(R_est - R).max() < 1e-8


def test_focal_from_homography_two_focal_lengths():
    R = rotation_from_vector([0.1, 0.3, -0.05])
    K1 = intrinsic_matrix(900.0, 900.0, 640.0, 480.0)
    K2 = intrinsic_matrix(1500.0, 1500.0, 600.0, 450.0)  # zoomed in, other principal point
    H = K2 @ R @ np.linalg.inv(K1)
    f1, f2 = focal_from_homography(H, (640.0, 480.0), principal_point2=(600.0, 450.0), same_focal=False)
    assert f1 == pytest.approx(900.0, rel=1e-8) and f2 == pytest.approx(1500.0, rel=1e-8)
    R_est, g1, g2 = rotation_and_focal_from_homography(H, (640.0, 480.0), principal_point2=(600.0, 450.0),
                                                      same_focal=False)
    assert np.abs(R_est - R).max() < 1e-8 and (g1, g2) == pytest.approx((900.0, 1500.0), rel=1e-8)


def test_focal_from_homography_with_noise():
    """0.5 px noise on 100 pairs, f = 1000 px, a 20 degree pan: a 200-trial Monte Carlo gives a
    relative focal error of RMS 0.13 % (max 0.4 %) and rotation error 0.03 degrees. We require
    1 % and 0.15 degrees on each of 5 trials (about 7 and 4 standard deviations)."""
    R = rotation_from_vector([0.0, 0.35, 0.0])
    for seed in range(5):
        x1, x2 = _rotated_pair(R, K, seed=300 + seed, n=100, sigma=0.5)
        R_est, f_est = rotation_and_focal_from_homography(fit_homography(x1, x2), (W / 2, H_IMG / 2))
        assert f_est == pytest.approx(1000.0, rel=0.01)
        assert rotation_angle_deg(R_est, R) < 0.15


def test_focal_unobservable_without_enough_rotation():
    pp = (W / 2, H_IMG / 2)
    Kf = intrinsic_matrix(1000.0, 1000.0, *pp)
    for rvec in ([0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.005, 0.0]):  # identity, pure roll, 0.3 deg
        H = Kf @ rotation_from_vector(rvec) @ np.linalg.inv(Kf)
        with pytest.raises(DegenerateInput, match="rotate the camera more between photos"):
            focal_from_homography(H, pp)
    # Just above the threshold it works and the measured viewing angle is right.
    H = Kf @ rotation_from_vector([0.0, np.radians(3.0), 0.0]) @ np.linalg.inv(Kf)
    assert viewing_angle_from_homography(H, pp) == pytest.approx(3.0, rel=1e-6)
    assert focal_from_homography(H, pp) == pytest.approx(1000.0, rel=1e-8)


def test_focal_refuses_non_rotation_homography():
    pp = (W / 2, H_IMG / 2)
    # A plane seen under translation: the homography of a tilted plane, not of a rotation.
    H = np.array([[1.2, 0.3, 40.0], [-0.1, 0.9, 10.0], [2e-4, -1e-4, 1.0]])
    with pytest.raises(DegenerateInput):
        focal_from_homography(H, pp)
    with pytest.raises(DegenerateInput, match="singular"):
        rotation_from_homography(np.zeros((3, 3)), K)
    with pytest.raises(InvalidInput):
        focal_from_homography(np.full((3, 3), np.nan), pp)


@settings(max_examples=40, deadline=None)
@given(rvec=st.tuples(*[st.floats(-0.5, 0.5)] * 3), f=st.floats(300.0, 5000.0))
def test_focal_property_exact_or_solver_error(rvec, f):
    """Any rotation: either the exact focal and rotation come back, or a SolverError (too little
    tilt); never a crash or a NaN."""
    pp = (W / 2, H_IMG / 2)
    Kf = intrinsic_matrix(f, f, *pp)
    R = rotation_from_vector(np.array(rvec))
    H = Kf @ R @ np.linalg.inv(Kf)
    try:
        R_est, f_est = rotation_and_focal_from_homography(H, pp)
    except SolverError:
        assert viewing_angle_from_homography(H, pp) < 1.0 + 1e-9
        return
    assert f_est == pytest.approx(f, rel=1e-6)
    assert np.abs(R_est - R).max() < 1e-6
