"""Tests of bundle_adjust (notes 4.1, eq. 166-167) against synthetic ground truth."""

import numpy as np
import pytest

from solver.bundle import BundleResult, bundle_adjust, loss_weights, rms
from solver.bundle_schur import ReducedCameraSystem
from solver.camera import Camera, intrinsic_matrix
from solver.errors import InvalidInput, NotEnoughData, SolverError
from solver.projection_jacobian import (
    INTRINSIC_NAMES,
    affine_jacobians,
    affine_residuals,
    perspective_jacobians,
    perspective_residuals,
)
from solver.so3 import rotation_angle_deg, rotation_from_vector
from solver.synthetic import random_scene


# ---------------------------------------------------------------------------- helpers
def observations(cameras, X, noise=0.0, seed=0, drop=0.0):
    """All projections (optionally a random fraction dropped) as (obs_camera, obs_point, obs_xy)."""
    rng = np.random.default_rng(seed)
    M, N = len(cameras), len(X)
    cam = np.repeat(np.arange(M), N)
    pt = np.tile(np.arange(N), M)
    xy = np.concatenate([c.project(X) for c in cameras])
    keep = rng.random(len(cam)) >= drop
    keep[cam < 2] = True  # cameras 0 and 1 keep every mark: each point has two at least
    cam, pt, xy = cam[keep], pt[keep], xy[keep]
    return cam, pt, xy + rng.normal(scale=noise, size=xy.shape) if noise else xy


def perturbed(cameras, X, seed=1, rot=0.01, trans=0.05, point=0.05):
    rng = np.random.default_rng(seed)
    cams = [
        Camera(
            c.K,
            rotation_from_vector(rng.normal(scale=rot, size=3)) @ c.R,
            c.t + rng.normal(scale=trans, size=3),
            c.dist,
            c.width,
            c.height,
        )
        for c in cameras
    ]
    return cams, X + rng.normal(scale=point, size=X.shape)


def similarity(A, B):
    """(s, R, t) minimising |s R A + t - B| (Umeyama)."""
    ma, mb = A.mean(0), B.mean(0)
    a, b = A - ma, B - mb
    U, S, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (a**2).sum()
    return s, R, mb - s * R @ ma


def aligned_errors(result, cameras, X):
    """Max point error, max rotation error (deg), max centre error after similarity alignment."""
    s, Rg, tg = similarity(result.points, X)
    Xa = s * result.points @ Rg.T + tg
    rot = max(rotation_angle_deg(c.R @ Rg.T, g.R) for c, g in zip(result.cameras, cameras, strict=True))
    centers = np.array([s * Rg @ c.center + tg for c in result.cameras])
    true_centers = np.array([c.center for c in cameras])
    return np.abs(Xa - X).max(), rot, np.abs(centers - true_centers).max()


@pytest.fixture(scope="module")
def scene():
    cameras, X = random_scene(120, 8, seed=3)
    return cameras, X


# ---------------------------------------------------------------------------- Jacobians
def test_perspective_jacobian_matches_finite_differences_for_every_parameter():
    rng = np.random.default_rng(0)
    M = 4
    R = rotation_from_vector(rng.normal(size=(M, 3)) * 0.3)
    t = np.array([0.0, 0.0, 5.0]) + rng.normal(size=(M, 3)) * 0.1
    intr = np.column_stack(
        [
            rng.uniform(800, 1200, M),
            rng.uniform(300, 400, M),
            rng.uniform(200, 300, M),
            rng.normal(size=(M, 5)) * [0.1, 0.05, 0.01, 0.01, 0.02],
        ]
    )
    aspect, skew = rng.uniform(0.9, 1.1, M), rng.normal(size=M) * 0.01
    cam = np.array([0, 1, 2, 3, 1, 2])
    X = rng.normal(size=(6, 3))
    xy = rng.uniform(0, 600, (6, 2))
    r, depth, Jc, Jp = perspective_jacobians(R, t, intr, aspect, skew, cam, X, xy, list(range(8)))
    assert np.allclose(r, perspective_residuals(R, t, intr, aspect, skew, cam, X, xy)[0])

    def res(R=R, t=t, intr=intr, X=X):
        return perspective_residuals(R, t, intr, aspect, skew, cam, X, xy)[0]

    h = 1e-6
    numeric = np.zeros((14, 6, 2))
    numeric_point = np.zeros((3, 6, 2))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        numeric[j] = (
            res(R=rotation_from_vector(np.tile(e, (M, 1))) @ R) - res(R=rotation_from_vector(np.tile(-e, (M, 1))) @ R)
        ) / (2 * h)
        numeric[3 + j] = (res(t=t + e) - res(t=t - e)) / (2 * h)
        numeric_point[j] = (res(X=X + e) - res(X=X - e)) / (2 * h)
    for j in range(8):
        e = np.zeros(8)
        e[j] = h * max(1.0, abs(intr[0, j]))
        numeric[6 + j] = (res(intr=intr + e) - res(intr=intr - e)) / (2 * e[j])
    scale = np.abs(Jc).max(axis=(1, 2), keepdims=True)
    assert np.abs(numeric - Jc).max(axis=(1, 2)).max() < 1e-5 * scale.max()
    for row, name in enumerate(("rx", "ry", "rz", "tx", "ty", "tz") + INTRINSIC_NAMES):
        assert np.allclose(numeric[row], Jc[row], rtol=1e-5, atol=1e-6 * scale[row, 0, 0]), name
    assert np.allclose(numeric_point, Jp, rtol=1e-6, atol=1e-6)
    # without distortion the fast path gives the same
    intr0 = intr.copy()
    intr0[:, 3:] = 0
    a = perspective_jacobians(R, t, intr0, aspect, skew, cam, X, xy, [0, 1, 2], distorted=True)
    b = perspective_jacobians(R, t, intr0, aspect, skew, cam, X, xy, [0, 1, 2], distorted=False)
    for u, v in zip(a, b, strict=True):
        assert np.allclose(u, v, rtol=1e-13, atol=1e-12)


def test_affine_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(2, 2, 4))
    cam = np.array([0, 1, 1])
    X = rng.normal(size=(3, 3))
    xy = rng.normal(size=(3, 2))
    r, Jc, Jp = affine_jacobians(A, cam, X, xy)
    h = 1e-6
    for j in range(8):
        E = np.zeros((2, 8))
        E[:, j] = h
        num = (
            affine_residuals(A + E.reshape(2, 2, 4), cam, X, xy) - affine_residuals(A - E.reshape(2, 2, 4), cam, X, xy)
        ) / (2 * h)
        assert np.allclose(num, Jc[j], atol=1e-8)
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        num = (affine_residuals(A, cam, X + e, xy) - affine_residuals(A, cam, X - e, xy)) / (2 * h)
        assert np.allclose(num, Jp[j], atol=1e-8)


def test_schur_step_equals_dense_normal_equations():
    """The reduced-camera-system step equals the full damped Gauss-Newton step, with shared and fixed intrinsics."""
    from solver.bundle import _Problem

    cameras, X = random_scene(25, 5, seed=4, dist=(-0.05, 0.01))
    cams0, X0 = perturbed(cameras, X, seed=5)
    oc, op, oxy = observations(cameras, X, noise=0.5, drop=0.2, seed=6)
    options = dict(
        refine_intrinsics=("focal", "k1"),
        intrinsics_groups=[0, 0, 1, 1, 2],
        fixed_groups=[2],
        fixed_points=[3],
        fixed_cameras=[4],
    )
    for solver, method in (("dense", "chunks"), ("dense", "pairs"), ("sparse", "chunks"), ("sparse", "pairs")):
        problem = _Problem(cams0, X0, oc, op, oxy, dict(options))
        state = (problem.R, problem.t, problem.A, problem.group_params, problem.X)
        r, Jc, Jp = problem.evaluate(*state, True)
        system = ReducedCameraSystem(
            problem.obs_camera,
            problem.obs_point,
            5,
            len(X0),
            problem.point_free,
            problem.p,
            problem.ext_to_real,
            problem.n_real,
            solver,
            method,
        )
        assert system.method == method
        system.linearize(Jc, Jp, r)
        dc, dp, predicted = system.solve(1e-3)
        # dense Jacobian of the free parameters
        free_points = np.flatnonzero(problem.point_free)
        col_of_point = -np.ones(len(X0), int)
        col_of_point[free_points] = problem.n_real + 3 * np.arange(len(free_points))
        n = problem.n_real + 3 * len(free_points)
        K = len(r)
        J = np.zeros((2 * K, n))
        for k in range(K):
            c, i = problem.obs_camera[k], problem.obs_point[k]
            for col in range(problem.p):
                target = problem.ext_to_real[c, col]
                if target >= 0:
                    J[2 * k : 2 * k + 2, target] += Jc[col, k]
            if col_of_point[i] >= 0:
                J[2 * k : 2 * k + 2, col_of_point[i] : col_of_point[i] + 3] = Jp[:, k].T
        H = J.T @ J
        g = J.T @ r.ravel()
        D = np.clip(np.diag(H), 1e-6, 1e32)
        step = np.linalg.solve(H + 1e-3 * np.diag(D), -g)
        ours = np.concatenate([dc, dp[free_points].ravel()])
        assert np.allclose(ours, step, rtol=1e-7, atol=1e-10 * np.abs(step).max()), (solver, method)
        assert np.isclose(predicted, -(g @ step) - 0.5 * step @ H @ step, rtol=1e-8)
        assert np.allclose(system.gradient(), g)


# ---------------------------------------------------------------------------- convergence
def test_noise_free_start_converges_to_ground_truth_with_auto_gauge(scene):
    cameras, X = scene
    start, X0 = perturbed(cameras, X)
    oc, op, oxy = observations(cameras, X, drop=0.2)
    result = bundle_adjust(start, X0, oc, op, oxy)
    assert isinstance(result, BundleResult)
    assert result.initial_rms > 5.0
    assert result.final_rms < 1e-6
    assert result.stop_reason in ("cost", "gradient", "step")
    point_err, rot_err, center_err = aligned_errors(result, cameras, X)
    assert point_err < 1e-6 and rot_err < 1e-5 and center_err < 1e-6  # arccos resolves ~1e-6 deg
    # the gauge: reference pose and one coordinate of the farthest camera held exactly
    assert np.array_equal(result.cameras[0].R, start[0].R) and np.array_equal(result.cameras[0].t, start[0].t)
    assert "camera 0" in result.gauge and "scale" in result.gauge
    assert len(result.cost_history) == result.accepted_steps + 1
    assert np.all(np.diff(result.cost_history) <= 0)


def test_fixed_cameras_give_ground_truth_directly(scene):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=2)
    start[0], start[1] = cameras[0], cameras[1]
    oc, op, oxy = observations(cameras, X)
    result = bundle_adjust(start, X0, oc, op, oxy, fixed_cameras=[0, 1])
    assert np.abs(result.points - X).max() < 1e-7
    for c, g in zip(result.cameras, cameras, strict=True):
        assert rotation_angle_deg(c.R, g.R) < 1e-5
        assert np.abs(c.t - g.t).max() < 1e-7


def test_noise_gives_the_expected_rms_and_beats_the_truth(scene):
    cameras, X = scene
    sigma = 0.5
    start, X0 = perturbed(cameras, X, seed=7)
    oc, op, oxy = observations(cameras, X, noise=sigma, seed=8)
    result = bundle_adjust(start, X0, oc, op, oxy)
    K, M, N = len(oc), len(cameras), len(X)
    dof = 6 * M - 7 + 3 * N
    # per-mark RMS: sigma * sqrt(2) for 2D noise, less the fitted degrees of freedom
    expected = sigma * np.sqrt(2.0) * np.sqrt(1.0 - dof / (2.0 * K))  # 0.6289 px for K = 960, dof = 401
    # relative standard deviation of a sample RMS: 1 / sqrt(2 (2K - dof)) = 1.8 %; allow 4 sigma
    assert abs(result.final_rms - expected) < 0.07 * expected
    true_residuals = np.array([cameras[c].project(X[p][None])[0] for c, p in zip(oc, op, strict=True)]) - oxy
    assert result.final_cost <= 0.5 * (true_residuals**2).sum()  # the optimum is below the truth
    assert np.isclose(result.final_rms, rms(result.residuals))
    assert result.residuals.shape == (K, 2)
    # residuals come back in input order
    again = np.array([result.cameras[c].project(result.points[p][None])[0] for c, p in zip(oc, op, strict=True)]) - oxy
    assert np.allclose(again, result.residuals, atol=1e-9)


def test_shared_intrinsics_groups_are_recovered():
    cams_a, X = random_scene(150, 10, seed=11)
    groups = np.array([0] * 5 + [1] * 5)
    truth = {0: (1000.0, 650.0, 470.0, (-0.12, 0.03)), 1: (1400.0, 630.0, 490.0, (-0.05, 0.01))}
    cameras = []
    for c, g in zip(cams_a, groups, strict=True):
        f, cx, cy, dist = truth[g]
        cameras.append(Camera(intrinsic_matrix(f, f, cx, cy), c.R, c.t, dist, 1280, 960))
    oc, op, oxy = observations(cameras, X, drop=0.1, seed=12)
    rng = np.random.default_rng(13)
    start = []
    for c, g in zip(cameras, groups, strict=True):
        f, cx, cy, _ = truth[g]
        K0 = intrinsic_matrix(f * 1.03, f * 1.03, cx + 8 + rng.normal(), cy - 6 + rng.normal())
        start.append(
            Camera(
                K0,
                rotation_from_vector(rng.normal(scale=0.005, size=3)) @ c.R,
                c.t + rng.normal(scale=0.02, size=3),
                (),
                1280,
                960,
            )
        )
    X0 = X + rng.normal(scale=0.02, size=X.shape)
    result = bundle_adjust(
        start,
        X0,
        oc,
        op,
        oxy,
        refine_intrinsics=("focal", "principal_point", "k1", "k2"),
        intrinsics_groups=groups,
        max_iterations=200,
    )
    assert result.final_rms < 1e-6
    for c, g in zip(result.cameras, groups, strict=True):
        f, cx, cy, dist = truth[g]
        assert abs(c.K[0, 0] / f - 1) < 1e-7 and abs(c.K[1, 1] / f - 1) < 1e-7
        assert abs(c.K[0, 2] - cx) < 1e-5 and abs(c.K[1, 2] - cy) < 1e-5
        assert len(c.dist) == 2 and np.allclose(c.dist, dist, atol=1e-7)
    # cameras of one group share exactly the same refined values
    assert np.array_equal(result.cameras[0].K, result.cameras[4].K)


def test_fixed_cameras_and_points_stay_bit_identical(scene):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=14)
    oc, op, oxy = observations(cameras, X, noise=0.3, seed=15)
    fixed_cameras, fixed_points = [0, 3], [1, 5, 7]
    result = bundle_adjust(start, X0, oc, op, oxy, fixed_cameras=fixed_cameras, fixed_points=fixed_points)
    for c in fixed_cameras:
        assert np.array_equal(result.cameras[c].R, start[c].R)
        assert np.array_equal(result.cameras[c].t, start[c].t)
        assert np.array_equal(result.cameras[c].K, start[c].K)
    assert np.array_equal(result.points[fixed_points], X0[fixed_points])
    assert not np.array_equal(result.cameras[1].t, start[1].t)
    assert not np.array_equal(result.points[0], X0[0])
    assert result.gauge.startswith("free")
    # intrinsics of a fixed group stay too
    result = bundle_adjust(start, X0, oc, op, oxy, refine_intrinsics=("focal",), fixed_groups=[2], fixed_cameras=[2])
    assert np.array_equal(result.cameras[2].K, start[2].K) and np.array_equal(result.cameras[2].R, start[2].R)
    assert result.cameras[3].K[0, 0] != start[3].K[0, 0]


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_losses_recover_the_inlier_solution(scene, loss):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=16)
    oc, op, oxy = observations(cameras, X, noise=0.3, seed=17)
    rng = np.random.default_rng(18)
    outlier = rng.random(len(oc)) < 0.05
    angle = rng.uniform(0, 2 * np.pi, outlier.sum())
    bad = oxy.copy()
    bad[outlier] += rng.uniform(20, 60, outlier.sum())[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    inlier = bundle_adjust(start, X0, oc[~outlier], op[~outlier], oxy[~outlier])
    linear = bundle_adjust(start, X0, oc, op, bad)
    robust = bundle_adjust(start, X0, oc, op, bad, loss=loss, loss_scale=1.0)
    linear_gap = np.abs(linear.points - inlier.points).max()
    robust_gap = np.abs(robust.points - inlier.points).max()
    assert linear_gap > 5e-3
    assert robust_gap < (0.1 if loss == "cauchy" else 0.35) * linear_gap
    inlier_rms = rms(robust.residuals[~outlier])
    assert inlier_rms < 1.1 * inlier.final_rms
    assert rms(linear.residuals[~outlier]) > 2 * inlier.final_rms
    assert robust.weights[outlier].max() < 0.1 and robust.weights[~outlier].min() > 0.2


def test_loss_functions_follow_ceres_definitions():
    s = np.array([0.25, 1.0, 9.0])
    rho, w = loss_weights("huber", 2.0, s)
    assert np.allclose(rho, [0.25, 1.0, 2 * 2 * 3 - 4]) and np.allclose(w, [1, 1, 2 / 3])
    rho, w = loss_weights("cauchy", 2.0, s)
    assert np.allclose(rho, 4 * np.log1p(s / 4)) and np.allclose(w, 1 / (1 + s / 4))


@pytest.mark.parametrize("solver", ["dense/chunks", "dense/pairs", "sparse/chunks", "sparse/pairs"])
def test_every_linear_solver_reaches_the_same_solution(scene, solver):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=19)
    oc, op, oxy = observations(cameras, X, noise=0.5, seed=20, drop=0.3)
    options = dict(refine_intrinsics=("focal",), intrinsics_groups=[0] * 8, fixed_points=[2])
    reference = bundle_adjust(start, X0, oc, op, oxy, **options)
    linear_solver, method = solver.split("/")
    result = bundle_adjust(start, X0, oc, op, oxy, linear_solver=linear_solver, schur_method=method, **options)
    assert result.linear_solver == solver
    assert np.isclose(result.final_cost, reference.final_cost, rtol=1e-9)
    assert np.allclose(result.points, reference.points, atol=1e-7)


def test_free_gauge_reaches_the_same_cost(scene):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=21)
    oc, op, oxy = observations(cameras, X, noise=0.5, seed=22)
    auto = bundle_adjust(start, X0, oc, op, oxy)
    free = bundle_adjust(start, X0, oc, op, oxy, gauge="free", function_tolerance=1e-10)
    assert np.isclose(auto.final_cost, free.final_cost, rtol=1e-6)


def test_affine_cameras_are_refined():
    rng = np.random.default_rng(23)
    X = rng.uniform(-1, 1, size=(60, 3))
    A_true = []
    for _ in range(5):
        R = rotation_from_vector(rng.normal(scale=0.4, size=3))
        A_true.append(np.hstack([300.0 * R[:2], rng.uniform(200, 400, size=(2, 1))]))
    cam = np.repeat(np.arange(5), 60)
    pt = np.tile(np.arange(60), 5)
    xy = np.stack([A[:, :3] @ X[p] + A[:, 3] for A, p in zip([A_true[c] for c in cam], pt, strict=True)])
    start = [A + rng.normal(scale=[[1e-2] * 3 + [2.0]] * 2, size=(2, 4)) * [[30, 30, 30, 1]] for A in A_true]
    X0 = X + rng.normal(scale=0.05, size=X.shape)
    result = bundle_adjust(start, X0, cam, pt, xy, step_tolerance=1e-14)  # noise-free: go all the way
    assert result.initial_rms > 1.0
    assert result.final_rms < 1e-6
    assert all(np.asarray(c).shape == (2, 4) for c in result.cameras)
    # mixed with perspective cameras
    cameras, Xp = random_scene(40, 4, seed=24)
    oc, op, oxy = observations(cameras, Xp)
    A_extra = np.hstack([np.eye(3)[:2] * 200.0, [[600.0], [400.0]]])
    oc = np.concatenate([oc, np.full(40, 4)])
    op = np.concatenate([op, np.arange(40)])
    oxy = np.concatenate([oxy, Xp[:, :2] * 200 + [600, 400]])
    start, X0 = perturbed(cameras, Xp, seed=25, point=0.01)
    start[:2] = cameras[:2]  # held at the truth
    result = bundle_adjust(start + [A_extra + 1.0], X0, oc, op, oxy, fixed_cameras=[0, 1], step_tolerance=1e-14)
    assert result.final_rms < 1e-6


# ---------------------------------------------------------------------------- control
def test_cancel_returns_the_best_estimate_so_far(scene):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=26)
    oc, op, oxy = observations(cameras, X, noise=0.5, seed=27)
    result = bundle_adjust(start, X0, oc, op, oxy, cancel=lambda: True)
    assert result.stop_reason == "cancelled" and result.iterations == 0
    assert np.array_equal(result.points, X0)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2

    messages = []
    result = bundle_adjust(start, X0, oc, op, oxy, cancel=cancel, progress=lambda f, m: messages.append((f, m)))
    assert result.stop_reason == "cancelled" and result.iterations == 2
    assert result.final_rms < result.initial_rms
    fractions = [f for f, _ in messages]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and fractions == sorted(fractions)
    assert "cancelled" in messages[-1][1]


def test_iteration_limit_is_reported(scene):
    cameras, X = scene
    start, X0 = perturbed(cameras, X, seed=28)
    oc, op, oxy = observations(cameras, X, noise=0.5, seed=29)
    result = bundle_adjust(start, X0, oc, op, oxy, max_iterations=1)
    assert result.stop_reason == "max_iterations" and result.iterations == 1


# ---------------------------------------------------------------------------- bad input
def _small():
    cameras, X = random_scene(10, 3, seed=30)
    oc, op, oxy = observations(cameras, X)
    return cameras, X, oc, op, oxy


@pytest.mark.parametrize(
    "change, error, words",
    [
        (
            lambda c, X, oc, op, xy: (c, X, np.where(np.arange(len(oc)) == 4, 3, oc), op, xy),
            InvalidInput,
            ["obs_camera[4]", "3 cameras"],
        ),
        (
            lambda c, X, oc, op, xy: (c, X, oc, np.where(np.arange(len(op)) == 2, -1, op), xy),
            InvalidInput,
            ["obs_point[2]", "out of range"],
        ),
        (
            lambda c, X, oc, op, xy: (c, X, oc, op, np.where(np.arange(len(xy))[:, None] == 5, np.nan, xy)),
            InvalidInput,
            ["obs_xy row 5"],
        ),
        (
            lambda c, X, oc, op, xy: (c, np.where(np.arange(len(X))[:, None] == 1, np.inf, X), oc, op, xy),
            InvalidInput,
            ["points row 1"],
        ),
        (lambda c, X, oc, op, xy: (c, X, oc + 0.5, op, xy), InvalidInput, ["integers"]),
        (lambda c, X, oc, op, xy: (c, X, oc[:-1], op, xy), InvalidInput, ["one row per observation"]),
        (
            lambda c, X, oc, op, xy: (c, X, np.append(oc, oc[0]), np.append(op, op[0]), np.vstack([xy, xy[:1]])),
            InvalidInput,
            ["both put point 0 in camera 0"],
        ),
        (
            lambda c, X, oc, op, xy: (
                c,
                X,
                oc[(op != 7) | (oc == 0)],
                op[(op != 7) | (oc == 0)],
                xy[(op != 7) | (oc == 0)],
            ),
            NotEnoughData,
            ["point 7", "one camera"],
        ),
        (
            lambda c, X, oc, op, xy: (
                c,
                X,
                oc[(oc != 2) | (op < 2)],
                op[(oc != 2) | (op < 2)],
                xy[(oc != 2) | (op < 2)],
            ),
            NotEnoughData,
            ["camera 2 has 2 observations"],
        ),
        (lambda c, X, oc, op, xy: (["camera"] + c[1:], X, oc, op, xy), InvalidInput, ["cameras[0]"]),
    ],
)
def test_bad_input_raises_solver_errors_naming_the_culprit(change, error, words):
    args = change(*_small())
    with pytest.raises(error) as info:
        bundle_adjust(*args)
    for w in words:
        assert w in str(info.value)
    assert str(info.value).startswith("bundle_adjust")


def test_points_behind_a_camera_are_refined_and_reported():
    cameras, X, oc, op, oxy = _small()
    X = X.copy()
    X[4] = cameras[1].center - 2.0 * cameras[1].R[2]  # 2 units behind camera 1
    result = bundle_adjust(cameras, X, oc, op, oxy, max_iterations=0)
    assert np.flatnonzero((oc == 1) & (op == 4))[0] in result.behind
    assert len(result.behind) and np.all(op[result.behind] == 4)
    X[4] = cameras[1].center + cameras[1].R[0]  # in camera 1's plane: no projection
    with pytest.raises(InvalidInput, match=r"camera 1, point 4\) has the point in the camera's plane"):
        bundle_adjust(cameras, X, oc, op, oxy)


@pytest.mark.parametrize(
    "options, words",
    [
        ({"refine_intrinsics": ("focus",)}, "focus"),
        ({"loss": "tukey"}, "tukey"),
        ({"loss_scale": 0}, "loss_scale"),
        ({"max_iterations": -1}, "max_iterations"),
        ({"fixed_cameras": [9]}, "fixed_cameras"),
        ({"intrinsics_groups": [0, 1]}, "intrinsics_groups"),
        ({"gauge": "none"}, "gauge"),
        ({"nonsense": 1}, "nonsense"),
    ],
)
def test_bad_options_raise(options, words):
    cameras, X, oc, op, oxy = _small()
    with pytest.raises(SolverError, match=words):
        bundle_adjust(cameras, X, oc, op, oxy, **options)
