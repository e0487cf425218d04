"""calibrate_planar (Zhang's method) against synthetic targets and Zhang's own data.

Synthetic: a 10 x 8 grid of 3 cm squares seen by a camera with known K, distortion and poses.
Noise-free views must give K, dist and the poses to 1e-8 (relative). With noise of sigma per
coordinate the least-squares residual RMS is ``sigma * sqrt(2 (2n - P) / (2n))`` (n
observations, P parameters; chi-square), and each parameter error is within a few of its
first-order standard deviations (``result.std``, from ``sigma^2 (J^T J)^-1``), which we also
check against an independent bound.

Real data: ``shared/data/zhang1998`` (5 photos, 256 corners), with Zhang's published
calibration f = 832.5 px, principal point (303.959, 206.585), k1 = -0.228601, k2 = 0.190353.
Zhang's pixel coordinates put pixel centres on integers (OpenCV's convention): we add 0.5 to
read them in the contract's convention, so his principal point is (304.459, 207.085) for us.
With the skew free, as Zhang estimated it, we reproduce his numbers to his printed digits.
"""

import numpy as np
import pytest

from solver.camera import Camera, intrinsic_matrix
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData
from solver.planar_calibration import (
    PlanarCalibration,
    _Layout,
    _residuals_and_jacobian,
    calibrate_planar,
)
from solver.so3 import rotation_angle_deg, vector_from_rotation
from solver.synthetic import camera_looking_at, look_at

W, H = 1280, 960
K_TRUE = intrinsic_matrix(1000.0, 1012.0, 641.3, 478.2)
DIST_TRUE = (-0.21, 0.09)


def _target():
    gx, gy = np.meshgrid(np.arange(10) * 0.03, np.arange(8) * 0.03)
    return np.stack([gx.ravel(), gy.ravel()], axis=1) - [0.135, 0.105]


def _views(K=K_TRUE, dist=DIST_TRUE, n_views=5, seed=0, tilt_deg=(20.0, 45.0), sigma=0.0, parallel=False):
    """Views of the target from cameras ~0.45 m away, tilted by ``tilt_deg`` with random azimuth
    and roll; all points inside the image. ``parallel``: one tilt for all views, the target only
    shifted and turned about its own normal (parallel planes, Zhang's degenerate case)."""
    model = _target()
    X = np.hstack([model, np.zeros((len(model), 1))])
    rng = np.random.default_rng(seed)
    R0 = look_at([0.2, 0.1, -0.4], [0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0])
    cams, views = [], []
    while len(cams) < n_views:
        if parallel:
            a = rng.uniform(0, 2 * np.pi)
            Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
            t = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.4, 0.5)])
            cam = Camera(K, R0 @ Rz, t, dist, W, H)
        else:
            az = rng.uniform(0, 2 * np.pi)
            el = np.radians(rng.uniform(*tilt_deg))
            centre = rng.uniform(0.4, 0.5) * np.array([np.sin(el) * np.cos(az), np.sin(el) * np.sin(az), -np.cos(el)])
            target = np.append(rng.normal(scale=0.01, size=2), 0.0)
            cam = camera_looking_at(centre, target, K, dist, W, H, up=rng.normal(size=3))
        x = cam.project(X)
        if np.isfinite(x).all() and (x > 0).all() and (x[:, 0] < W).all() and (x[:, 1] < H).all():
            cams.append(cam)
            views.append(x + (rng.normal(scale=sigma, size=x.shape) if sigma else 0.0))
    return model, views, cams


def _assert_exact(result, cams, K=K_TRUE, dist=DIST_TRUE, tol=1e-8):
    assert np.abs(result.K - K).max() < tol * K[0, 0]
    assert np.allclose(result.dist, dist, rtol=0, atol=tol)
    for i, cam in enumerate(cams):
        assert np.abs(result.rotations[i] - cam.R).max() < tol
        assert np.linalg.norm(result.translations[i] - cam.t) < tol * np.linalg.norm(cam.t)
    assert result.rms < 1e-6


def test_noise_free_default_model():
    model, views, cams = _views()
    result = calibrate_planar(model, views, W, H)
    assert isinstance(result, PlanarCalibration)
    _assert_exact(result, cams)
    assert result.dist_terms == ("k1", "k2") and len(result.dist) == 2
    assert result.rotations.shape == (5, 3, 3) and result.translations.shape == (5, 3)
    assert result.per_view_rms.shape == (5,) and result.initial_rms > result.rms
    assert result.iterations >= 1 and isinstance(result.stop_reason, str)
    # The result's cameras reproduce the views.
    X = np.hstack([model, np.zeros((len(model), 1))])
    assert np.abs(result.camera(2).project(X) - views[2]).max() < 1e-6


def test_noise_free_full_model_with_skew():
    K = intrinsic_matrix(950.0, 960.0, 630.0, 490.0, 0.8)
    dist = (-0.18, 0.05, 0.0012, -0.0007, 0.01)
    model, views, cams = _views(K, dist, n_views=6, seed=1)
    result = calibrate_planar(model, views, W, H, dist_terms=("k1", "k2", "p1", "p2", "k3"), fix_skew=False)
    _assert_exact(result, cams, K, dist)


def test_noise_free_fixed_aspect_and_term_subsets():
    K = intrinsic_matrix(1000.0, 1000.0, 650.0, 470.0)
    model, views, cams = _views(K, (-0.2, 0.0, 0.0, 0.0, 0.02), seed=2)
    result = calibrate_planar(model, views, W, H, dist_terms=("k3", "k1"), fix_aspect=True)
    # dist is the OpenCV-order prefix up to the last refined term, unrefined terms 0.
    _assert_exact(result, cams, K, (-0.2, 0.0, 0.0, 0.0, 0.02))
    assert result.dist_terms == ("k1", "k3") and "f" in result.std and "fx" not in result.std
    model, views, cams = _views(K, (), seed=3)
    _assert_exact(calibrate_planar(model, views, W, H, dist_terms=()), cams, K, ())


def test_noise_free_two_views_zero_skew():
    model, views, cams = _views(n_views=2, seed=4)
    _assert_exact(calibrate_planar(model, views, W, H), cams)


def test_unseen_points_are_skipped_per_view():
    model, views, cams = _views(seed=5)
    rng = np.random.default_rng(0)
    for i in (0, 2, 3, 4):
        views[i][rng.choice(len(model), size=30, replace=False)] = np.nan
    keep = np.arange(len(model)) % 7 == 0  # 12 points spread over the grid
    views[1][~keep] = np.nan
    views[3][4, 1] = np.nan  # one coordinate missing: the row is unseen
    result = calibrate_planar(model, np.array(views), W, H)  # (V, N, 2) array works too
    _assert_exact(result, cams)
    assert np.isnan(result.residuals[1][~keep]).all() and np.isfinite(result.residuals[1][keep]).all()
    assert np.isnan(result.residuals[3][4]).all()


def test_sparse_and_dense_jacobian_paths_agree():
    model, views, cams = _views(seed=6, sigma=0.5)
    dense = calibrate_planar(model, views, W, H, sparse=False)
    sparse = calibrate_planar(model, views, W, H, sparse=True)
    assert np.abs(dense.K - sparse.K).max() < 1e-6 * dense.K[0, 0]
    assert np.allclose(dense.dist, sparse.dist, atol=1e-7)
    assert sparse.rms == pytest.approx(dense.rms, rel=1e-9)


def test_jacobian_matches_finite_differences():
    model, views, cams = _views(seed=7, n_views=3)
    layout = _Layout(("fx", "fy", "cx", "cy", "skew"), ("k1", "k2", "p1", "p2", "k3"), 3, 1280.0)
    n = len(model)
    obs_view, obs_point = np.repeat(np.arange(3), n), np.tile(np.arange(n), 3)
    obs_xy = np.concatenate(views)
    K = K_TRUE + np.array([[0, 0.7, 0], [0, 0, 0], [0, 0, 0]])
    rvecs = vector_from_rotation(np.array([c.R for c in cams]))
    p = layout.pack(K, [-0.2, 0.08, 0.001, -0.002, 0.01], rvecs, np.array([c.t for c in cams]))
    args = (layout, model, obs_view, obs_point, obs_xy)
    _, J = _residuals_and_jacobian(p, *args)
    J = J.reshape(-1, layout.size)
    J_fd = np.empty_like(J)
    for k in range(layout.size):
        h = 1e-6 * max(1.0, abs(p[k]))
        e = np.zeros(layout.size)
        e[k] = h
        J_fd[:, k] = (_residuals_and_jacobian(p + e, *args, want_jacobian=False)[0]
                      - _residuals_and_jacobian(p - e, *args, want_jacobian=False)[0]) / (2 * h)
    assert np.abs(J - J_fd).max() < 1e-6 * np.abs(J).max()


def test_noise_bounds():
    """0.5 px noise, 5 views x 80 points. Residual RMS per point: sigma sqrt(2 (2n - P) / 2n)
    within 10 % (chi-square with 2n - P = 764 dof has a relative spread of 2.6 %). Each
    intrinsic and distortion error within 4 first-order standard deviations; the standard
    deviations themselves small: 400 points at 0.5 px pin fx, fy, cx, cy to about 2 px (0.2 %).
    (Over 32 seeds, error / std had an RMS of 1.0-1.2 per parameter: the std is honest.)"""
    sigma = 0.5
    model, views, cams = _views(seed=8, sigma=sigma)
    result = calibrate_planar(model, views, W, H)
    n_obs, n_params = 5 * len(model), 4 + 2 + 5 * 6
    expected_rms = sigma * np.sqrt(2.0 * (2 * n_obs - n_params) / (2 * n_obs))
    assert result.rms == pytest.approx(expected_rms, rel=0.10)
    truth = {"fx": K_TRUE[0, 0], "fy": K_TRUE[1, 1], "cx": K_TRUE[0, 2], "cy": K_TRUE[1, 2],
             "k1": DIST_TRUE[0], "k2": DIST_TRUE[1]}
    estimate = {"fx": result.K[0, 0], "fy": result.K[1, 1], "cx": result.K[0, 2], "cy": result.K[1, 2],
                "k1": result.dist[0], "k2": result.dist[1]}
    for name, value in truth.items():
        assert abs(estimate[name] - value) < 4.0 * result.std[name], name
    for name in ("fx", "fy", "cx", "cy"):
        assert 0 < result.std[name] < 3.0, name
    for i, cam in enumerate(cams):
        assert rotation_angle_deg(result.rotations[i], cam.R) < 0.2


# ----------------------------------------------------------------------- Zhang's real data


def _zhang(shared_data):
    folder = shared_data / "zhang1998"
    model = np.loadtxt(folder / "Model.txt").reshape(-1, 2)
    # Pixel centres on integers in Zhang's files -> the contract's convention: + 0.5.
    views = [np.loadtxt(folder / f"data{i}.txt").reshape(-1, 2) + 0.5 for i in range(1, 6)]
    return model, views


ZHANG_F = 832.5
ZHANG_PP = np.array([303.959, 206.585]) + 0.5
ZHANG_K1, ZHANG_K2 = -0.228601, 0.190353


def test_zhang_data_default_model(shared_data):
    model, views = _zhang(shared_data)
    assert model.shape == (256, 2) and all(v.shape == (256, 2) for v in views)
    result = calibrate_planar(model, views, 640, 480)
    assert result.K[0, 0] == pytest.approx(ZHANG_F, rel=0.005)
    assert result.K[1, 1] == pytest.approx(ZHANG_F, rel=0.005)
    assert np.linalg.norm(result.K[:2, 2] - ZHANG_PP) < 3.0
    assert result.dist[0] == pytest.approx(ZHANG_K1, abs=0.005)
    assert result.dist[1] == pytest.approx(ZHANG_K2, abs=0.03)
    # Measured: 0.3369 px (OpenCV's calibrateCamera with the same model: the same to 1e-4).
    assert 0.30 < result.rms < 0.37
    assert result.per_view_rms.max() < 0.6


def test_zhang_data_with_skew_reproduces_published_values(shared_data):
    """Zhang estimated the skew too; with it free we match his printed digits."""
    model, views = _zhang(shared_data)
    result = calibrate_planar(model, views, 640, 480, fix_skew=False)
    assert result.K[0, 0] == pytest.approx(ZHANG_F, abs=0.05)
    assert np.abs(result.K[:2, 2] - ZHANG_PP).max() < 0.005
    assert result.dist[0] == pytest.approx(ZHANG_K1, abs=5e-6)
    assert result.dist[1] == pytest.approx(ZHANG_K2, abs=5e-5)
    assert 0.0 < result.K[0, 1] < 0.5


# ------------------------------------------------------------------------------ bad inputs


def test_too_few_views():
    model, views, _ = _views(n_views=3, seed=9)
    with pytest.raises(NotEnoughData, match="needs 2 views with zero skew, got 1"):
        calibrate_planar(model, views[:1], W, H)
    with pytest.raises(NotEnoughData, match=r"needs 3 views when the skew is estimated \(fix_skew=False\), got 2"):
        calibrate_planar(model, views[:2], W, H, fix_skew=False)
    calibrate_planar(model, views, W, H, fix_skew=False)  # 3 is enough


def test_view_with_too_few_points_is_named():
    model, views, _ = _views(seed=10)
    views[3][3:] = np.nan
    with pytest.raises(NotEnoughData, match="view 3 sees 3 target points, needs at least 4"):
        calibrate_planar(model, views, W, H)


def test_view_with_collinear_points_is_named():
    model, views, _ = _views(seed=11)
    views[2][10:] = np.nan  # the first 10 points: one row of the grid
    with pytest.raises(DegenerateInput, match="view 2: fit_homography"):
        calibrate_planar(model, views, W, H)


def test_parallel_target_planes_are_refused():
    model, views, _ = _views(seed=12, parallel=True, dist=())
    with pytest.raises(DegenerateInput, match="tilt the target between views"):
        calibrate_planar(model, views, W, H, dist_terms=())
    model, views, _ = _views(seed=12, parallel=True, dist=(), sigma=0.5)
    with pytest.raises(DegenerateInput, match="tilt the target between views"):
        calibrate_planar(model, views, W, H, dist_terms=())


def test_bad_arguments():
    model, views, _ = _views(seed=13)
    bad_model = model.copy()
    bad_model[7, 0] = np.nan
    with pytest.raises(InvalidInput, match="model_xy row 7"):
        calibrate_planar(bad_model, views, W, H)
    with pytest.raises(InvalidInput, match="view 1 has 79 rows but model_xy has 80"):
        calibrate_planar(model, [views[0], views[1][:-1], views[2]], W, H)
    inf_views = [v.copy() for v in views]
    inf_views[4][0, 0] = np.inf
    with pytest.raises(InvalidInput, match="view 4 row 0"):
        calibrate_planar(model, inf_views, W, H)
    with pytest.raises(InvalidInput, match="dist_terms"):
        calibrate_planar(model, views, W, H, dist_terms=("k1", "k4"))
    with pytest.raises(InvalidInput, match="dist_terms"):
        calibrate_planar(model, views, W, H, dist_terms=("k1", "k1"))
    with pytest.raises(InvalidInput, match="width and height"):
        calibrate_planar(model, views, 0, H)
    with pytest.raises(DegenerateInput, match="collinear"):
        calibrate_planar(np.stack([np.arange(10.0), 2 * np.arange(10.0)], axis=1), [np.zeros((10, 2))] * 3, W, H)
