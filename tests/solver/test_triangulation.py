"""triangulate (notes 2.1, linear DLT; optimal and iterative refinement) against synthetic
scenes with known cameras.

Noise bounds. With Gaussian noise sigma per coordinate, the point minimising the reprojection
error over M views (3 parameters, 2M measurements) leaves a residual sum of squares per point
of ``sigma^2 chi2(2M - 3)``: per coordinate an RMS of ``sigma sqrt((2M - 3) / (2M))``. Its
error against the true point, weighted by the Fisher information ``J^T J / sigma^2`` (J the
2M x 3 projection Jacobian at the true point), is ``chi2(3)`` (Hartley & Zisserman Result 5.2
and 5.3). Over 3000 points the means of both must be within 8 % of 2M - 3 and 3 (3 to 5
standard errors; the nonlinearity bias at 0.5 px is far smaller). The linear method is not
the least-squares one; for it we test only that it is never better than the optimum and that
it equals the SVD solution of its own algebraic problem.
"""

import numpy as np
import pytest

from solver.camera import intrinsic_matrix
from solver.errors import InvalidInput, NotEnoughData
from solver.synthetic import camera_looking_at, project_all, random_scene
from solver.triangulation import triangulate, triangulate_homogeneous, world_normalization


def scene(n=200, m=2, seed=0, noise=0.0, **kwargs):
    cams, X = random_scene(n, m, seed=seed, **kwargs)
    P = np.stack([c.P for c in cams])
    return cams, P, X, project_all(cams, X, noise=noise, seed=900 + seed)


def max_rel_error(X_est, X):
    return np.max(np.linalg.norm(X_est - X, axis=1)) / np.ptp(X)


def reprojection_sq(P, X, x):
    """Per point and view squared reprojection error ``(M, N)``."""
    h = np.einsum("mij,nj->mni", P, np.hstack([X, np.ones((len(X), 1))]))
    return ((h[..., :2] / h[..., 2:] - x) ** 2).sum(axis=2)


def fisher_distance_sq(P, X_est, X, sigma):
    """``e^T J^T J e / sigma^2`` per point, J the stacked projection Jacobians at the true X."""
    Xh = np.hstack([X, np.ones((len(X), 1))])
    JtJ = np.zeros((len(X), 3, 3))
    for Pm in P:
        p = Xh @ Pm.T
        u = p[:, :2] / p[:, 2:]
        J = (Pm[None, :2, :3] - u[:, :, None] * Pm[None, 2:3, :3]) / p[:, 2, None, None]
        JtJ += np.einsum("nri,nrj->nij", J, J)
    e = X_est - X
    return np.einsum("ni,nij,nj->n", e, JtJ, e) / sigma**2


@pytest.mark.parametrize("refine", ["none", "optimal", "iterative"])
def test_noise_free_two_views_recover_points(refine):
    _, P, X, x = scene(300, 2, seed=1)
    assert max_rel_error(triangulate(P, x, refine=refine), X) < 1e-8


@pytest.mark.parametrize("refine", ["none", "iterative"])
def test_noise_free_many_views_with_mask(refine):
    _, P, X, x = scene(400, 5, seed=2, arc_deg=120.0)
    rng = np.random.default_rng(0)
    visible = rng.random(x.shape[:2]) < 0.5
    visible[:, :5] = False  # unseen
    visible[2, 5:10] = True  # seen once
    visible[:, 5:10] &= np.arange(5)[:, None] == 2
    x_marked = np.where(visible[..., None], x, np.nan)  # whatever is in unseen marks is ignored
    X_est = triangulate(P, x_marked, visible, refine=refine)
    too_few = visible.sum(axis=0) < 2
    assert too_few[:10].all() and too_few.sum() >= 10
    assert np.isnan(X_est[too_few]).all()
    assert max_rel_error(X_est[~too_few], X[~too_few]) < 1e-8
    np.testing.assert_array_equal(triangulate(P, x_marked, refine=refine), X_est)  # NaN = not visible


def test_normalised_coordinates_with_pose_cameras():
    cams, _, X, x = scene(50, 2, seed=3)
    y = np.stack([c.normalized_from_pixels(xm) for c, xm in zip(cams, x, strict=True)])
    P = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cams])
    assert max_rel_error(triangulate(P, y), X) < 1e-8


def test_geo_referenced_coordinates_stay_accurate():
    """World shifted by millions of units (UTM-like): the world normalisation keeps the linear
    result to 1e-8 of the scene size (measured 2e-16; without it the 4 x 4 problem is
    numerically rank-deficient and every point comes back NaN)."""
    shift = np.array([4.5e5, 5.3e6, 120.0])
    cams, X = random_scene(100, 3, seed=4)
    K = cams[0].K
    moved = [camera_looking_at(c.center + shift, shift, K) for c in cams]
    Xs = X + shift
    P = np.stack([c.P for c in moved])
    assert max_rel_error(triangulate(P, project_all(moved, Xs)), Xs) < 1e-8


@pytest.mark.parametrize("arc_deg", [60.0, 2.0])
def test_linear_equals_svd_of_its_algebraic_problem(arc_deg):
    """Peer check of the closed-form eigenvector: numpy's SVD of the same stacked rows (eq. 73
    with each camera scaled to ||P[2, :3]|| = 1, in the normalised world frame), noisy marks,
    wide and very narrow (2 degree) baselines."""
    _, P, X, x = scene(300, 3, seed=5, noise=0.5, arc_deg=arc_deg)
    S = world_normalization(P)
    Pn = P @ np.linalg.inv(S)
    Pn = Pn / np.linalg.norm(Pn[:, 2, :3], axis=1)[:, None, None]
    rows = np.concatenate(
        [x[..., 0, None] * Pn[:, None, 2] - Pn[:, None, 0], x[..., 1, None] * Pn[:, None, 2] - Pn[:, None, 1]], axis=2
    ).reshape(3, -1, 2, 4)
    A = rows.transpose(1, 0, 2, 3).reshape(len(X), -1, 4)
    v = np.linalg.svd(A)[2][:, -1] @ np.linalg.inv(S).T
    X_svd = v[:, :3] / v[:, 3:]
    assert max_rel_error(triangulate(P, x), X_svd) < 1e-9
    H = triangulate_homogeneous(P, x)
    assert max_rel_error(H[:, :3] / H[:, 3:], X_svd) < 1e-9


def test_optimal_two_view_is_least_squares_and_matches_iterative():
    sigma = 0.5
    _, P, X, x = scene(3000, 2, seed=6, noise=sigma)
    X_opt = triangulate(P, x, refine="optimal")
    X_it = triangulate(P, x, refine="iterative")
    X_lin = triangulate(P, x)
    cost_opt = reprojection_sq(P, X_opt, x).sum(axis=0)
    assert abs(cost_opt.mean() / sigma**2 - 1.0) < 0.08  # chi2(2M - 3) = chi2(1)
    assert abs(fisher_distance_sq(P, X_opt, X, sigma).mean() / 3.0 - 1.0) < 0.08
    assert np.max(np.abs(cost_opt - reprojection_sq(P, X_it, x).sum(axis=0))) < 1e-9
    assert max_rel_error(X_it, X_opt) < 1e-7
    assert np.all(reprojection_sq(P, X_lin, x).sum(axis=0) >= cost_opt - 1e-9)


def test_iterative_many_views_is_least_squares():
    sigma, m = 0.5, 4
    _, P, X, x = scene(3000, m, seed=7, noise=sigma, arc_deg=90.0)
    X_it = triangulate(P, x, refine="iterative")
    cost = reprojection_sq(P, X_it, x).sum(axis=0)
    assert abs(cost.mean() / sigma**2 / (2 * m - 3) - 1.0) < 0.08
    assert abs(fisher_distance_sq(P, X_it, X, sigma).mean() / 3.0 - 1.0) < 0.08
    assert np.all(reprojection_sq(P, triangulate(P, x), x).sum(axis=0) >= cost - 1e-9)


def test_points_on_the_baseline_or_at_infinity_are_nan():
    K = intrinsic_matrix(1000.0, 1000.0, 500.0, 500.0)
    cams = [camera_looking_at([0, 0, 0], [0, 10, 0], K), camera_looking_at([0, 1, 0], [0, 11, 0], K)]
    P = np.stack([c.P for c in cams])
    on_baseline = cams[0].project(np.array([[0.0, 5.0, 0.0]]))  # the epipole: same ray in both
    direction = np.array([0.3, 1.0, 0.2])  # a point at infinity: (d, 0), parallel rays
    far = np.stack([(c.K @ c.R @ direction)[:2] / (c.K @ c.R @ direction)[2] for c in cams])
    x = np.stack([np.vstack([on_baseline, far[0]]), np.vstack([cams[1].project(np.array([[0.0, 5.0, 0.0]])), far[1]])])
    X = triangulate(P, x)
    assert np.isnan(X).all()
    H = triangulate_homogeneous(P, x)
    np.testing.assert_array_equal(H[0], 0.0)
    assert abs(H[1, 3]) < 1e-12 * np.linalg.norm(H[1])
    found = H[1, :3] / np.linalg.norm(H[1, :3]) * np.sign(H[1, 1])
    np.testing.assert_allclose(found, direction / np.linalg.norm(direction))


def test_errors_name_the_cause():
    _, P, _, x = scene(10, 3, seed=8)
    with pytest.raises(NotEnoughData, match="triangulate needs 2 cameras, got 1"):
        triangulate(P[:1], x[:1])
    with pytest.raises(InvalidInput, match=r"P must have shape \(M, 3, 4\)"):
        triangulate(P[0], x)
    with pytest.raises(InvalidInput, match=r"x must have shape"):
        triangulate(P, x[:2])
    bad = x.copy()
    bad[1, 4, 0] = np.inf
    with pytest.raises(InvalidInput, match=r"x\[1, 4\] is infinite"):
        triangulate(P, bad)
    bad[1, 4, 0] = np.nan
    with pytest.raises(InvalidInput, match=r"x\[1, 4\] is NaN but marked visible"):
        triangulate(P, bad, np.ones((3, 10), dtype=bool))
    with pytest.raises(InvalidInput, match="boolean"):
        triangulate(P, x, np.ones((3, 10)))
    with pytest.raises(InvalidInput, match="refine must be one of"):
        triangulate(P, x, refine="best")
    with pytest.raises(InvalidInput, match="two-view method"):
        triangulate(P, x, refine="optimal")
    flat = P.copy()
    flat[0, 2] = 0.0
    with pytest.raises(InvalidInput, match=r"P\[0\] has rank below 3"):
        triangulate(flat, x)
    nan_camera = P.copy()
    nan_camera[2, 0, 0] = np.nan
    with pytest.raises(InvalidInput, match="NaN"):
        triangulate(nan_camera, x)
    assert triangulate(P, x[:, :0]).shape == (0, 3)
