"""resect (notes 2.2) and decompose_projection (notes 2.3) against synthetic cameras.

Noise-free inputs must give the true camera to 1e-8 (relative). With Gaussian pixel noise of
sigma per coordinate, a least-squares camera (11 parameters) fitted to n points leaves
residuals of RMS ``sigma * sqrt(2 (2n - 11) / (2n))`` per point (chi-square with 2n - 11
degrees of freedom) and moves the predicted points away from the noise-free ones by RMS
``sigma * sqrt(2 * 11 / (2n))`` (the projection of the noise on the 11-dimensional tangent
space of the model). The normalised DLT is not the maximum-likelihood estimate but comes close
(H&Z 7.2), so we test those two numbers with 15 % and 60 % margins respectively.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.camera import Camera, intrinsic_matrix
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData, SolverError
from solver.linalg import normalize_projection
from solver.resect import decompose_projection, resect
from solver.synthetic import camera_looking_at


def _project(P, X):
    h = np.hstack([X, np.ones((len(X), 1))]) @ P.T
    return h[:, :2] / h[:, 2:3]


def _scene(seed=0, n=30, skew=0.0, aspect=1.0):
    """A camera with general K (skew and non-square pixels allowed) looking at a point cloud."""
    rng = np.random.default_rng(seed)
    K = intrinsic_matrix(900.0 + 200 * rng.random(), (900.0 + 200 * rng.random()) * aspect,
                         640 + rng.uniform(-30, 30), 480 + rng.uniform(-30, 30), skew)
    center = rng.normal(size=3)
    center *= 6.0 / np.linalg.norm(center)
    cam = camera_looking_at(center, rng.normal(scale=0.1, size=3), K, (), 1280, 960)
    X = rng.uniform(-1.5, 1.5, size=(n, 3))
    return cam, X


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b)


@pytest.mark.parametrize("seed, skew, aspect", [(0, 0.0, 1.0), (1, 3.5, 1.1), (2, -2.0, 0.9)])
def test_resect_noise_free_recovers_P(seed, skew, aspect):
    cam, X = _scene(seed, skew=skew, aspect=aspect)
    P_true = normalize_projection(cam.P)
    P = resect(X, _project(cam.P, X))
    assert _rel(P, P_true) < 1e-8
    assert np.linalg.norm(P[2, :3]) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.det(P[:, :3]) > 0


def test_resect_minimal_six_points():
    cam, X = _scene(3, n=6)
    assert _rel(resect(X, _project(cam.P, X)), normalize_projection(cam.P)) < 1e-8


@pytest.mark.parametrize("seed, skew, aspect", [(0, 0.0, 1.0), (4, 2.0, 1.05)])
def test_decompose_projection_noise_free(seed, skew, aspect):
    cam, X = _scene(seed, skew=skew, aspect=aspect)
    for scale in (1.0, -3.0, 1e-4):  # P is homogeneous: sign and scale must not matter
        K, R, C = decompose_projection(scale * cam.P)
        assert _rel(K, cam.K) < 1e-8
        assert np.abs(R - cam.R).max() < 1e-8
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        assert _rel(C, cam.center) < 1e-8
        assert K[2, 2] == 1.0 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0
        assert K[0, 0] > 0 and K[1, 1] > 0


def test_resect_then_decompose_gives_camera():
    cam, X = _scene(5, skew=1.0)
    K, R, C = decompose_projection(resect(X, _project(cam.P, X)))
    assert _rel(K, cam.K) < 1e-8 and np.abs(R - cam.R).max() < 1e-8 and _rel(C, cam.center) < 1e-8
    # The contract's t = -R C rebuilds a Camera that projects like the original.
    rebuilt = Camera(K, R, -R @ C)
    assert np.abs(rebuilt.project(X) - cam.project(X)).max() < 1e-6


def test_resect_with_noise_matches_least_squares_statistics():
    sigma, n = 0.5, 200
    cam, X = _scene(6, n=n)
    x_true = _project(cam.P, X)
    rng = np.random.default_rng(7)
    x = x_true + rng.normal(scale=sigma, size=x_true.shape)
    P = resect(X, x)
    x_fit = _project(P, X)
    residual_rms = np.sqrt(np.mean(np.sum((x_fit - x) ** 2, axis=1)))
    expected_residual = sigma * np.sqrt(2.0 * (2 * n - 11) / (2 * n))
    assert residual_rms == pytest.approx(expected_residual, rel=0.15)
    error_rms = np.sqrt(np.mean(np.sum((x_fit - x_true) ** 2, axis=1)))
    expected_error = sigma * np.sqrt(2.0 * 11 / (2 * n))
    assert error_rms < 1.6 * expected_error
    # The camera centre of a 6-unit-away camera seen by 200 points at 0.5 px: well under 1 %.
    _, _, C = decompose_projection(P)
    assert np.linalg.norm(C - cam.center) < 0.01 * np.linalg.norm(cam.center)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.1, 10.0), angle=st.floats(-np.pi, np.pi),
       shift=st.tuples(st.floats(-500, 500), st.floats(-500, 500)))
def test_resect_invariant_to_order_and_image_similarity(seed, scale, angle, shift):
    cam, X = _scene(seed % 50, n=12)
    rng = np.random.default_rng(seed)
    x = _project(cam.P, X) + rng.normal(scale=0.3, size=(12, 2))
    P = resect(X, x)
    order = rng.permutation(12)
    assert _rel(resect(X[order], x[order]), P) < 1e-8
    c, s = np.cos(angle), np.sin(angle)
    S = np.array([[scale * c, -scale * s, shift[0]], [scale * s, scale * c, shift[1]], [0, 0, 1]])
    x_s = x @ S[:2, :2].T + S[:2, 2]
    assert _rel(resect(X, x_s), normalize_projection(S @ P)) < 1e-7


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_decompose_projection_round_trip_random_P(seed):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(3, 4))
    K, R, C = decompose_projection(P)
    rebuilt = K @ R @ np.hstack([np.eye(3), -C[:, None]])
    assert _rel(normalize_projection(rebuilt), normalize_projection(P)) < 1e-9
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    assert np.all(np.diag(K) > 0)


def test_resect_needs_six_points():
    cam, X = _scene(0, n=5)
    with pytest.raises(NotEnoughData, match="resect needs 6 points, got 5"):
        resect(X, _project(cam.P, X))


def test_resect_refuses_coplanar_points():
    cam, X = _scene(0, n=10)
    X[:, 2] = 0.3 * X[:, 0] - 0.2 * X[:, 1] + 0.5  # all on one (tilted) plane
    with pytest.raises(DegenerateInput, match="the 10 points given to resect are coplanar; mark a point off the plane"):
        resect(X, _project(cam.P, X))


def test_resect_refuses_nan_and_mismatch():
    cam, X = _scene(0, n=8)
    x = _project(cam.P, X)
    x[3, 1] = np.nan
    with pytest.raises(InvalidInput, match="row 3"):
        resect(X, x)
    with pytest.raises(InvalidInput, match="X has 8 points but x has 7"):
        resect(X, _project(cam.P, X)[:7])
    X_bad = X.copy()
    X_bad[5] = np.inf
    with pytest.raises(InvalidInput, match="row 5"):
        resect(X_bad, _project(cam.P, X))


def test_resect_refuses_twisted_cubic_through_centre():
    """Points on a twisted cubic through the camera centre: eq. 74 has a 2D null space."""
    cam, _ = _scene(8)
    # X(t) = C + A (t, t^2, t^3): passes through C at t = 0; A maps it in front of the camera.
    A = cam.R.T @ np.array([[1.0, 0.0, 0.3], [0.0, 1.0, 0.2], [0.0, 0.5, 1.0]])[:, [0, 1, 2]] * 4.0
    t = np.linspace(0.6, 1.4, 9)
    X = cam.center + np.stack([t, t**2, t**3], axis=1) @ A.T
    x = _project(cam.P, X)
    assert np.all(cam.to_camera(X)[:, 2] > 0)
    with pytest.raises(DegenerateInput, match="twisted cubic"):
        resect(X, x)


def test_resect_refuses_repeated_points():
    cam, X = _scene(9, n=6)
    X = np.vstack([X[:5], X[:1]])  # 5 distinct points
    with pytest.raises(DegenerateInput, match="resect"):
        resect(X, _project(cam.P, X))


def test_decompose_projection_refuses_camera_at_infinity():
    A = np.array([[800.0, 0, 0, 640], [0, 800.0, 0, 480], [0, 0, 0, 1.0]])  # affine camera
    with pytest.raises(DegenerateInput, match="infinity"):
        decompose_projection(A)
    with pytest.raises(InvalidInput):
        decompose_projection(np.full((3, 4), np.nan))
    with pytest.raises(InvalidInput, match="shape"):
        decompose_projection(np.eye(3))


@settings(max_examples=30, deadline=None)
@given(data=st.lists(st.floats(-1e3, 1e3), min_size=0, max_size=60))
def test_resect_random_input_raises_solver_error_or_returns_finite(data):
    arr = np.array(data, dtype=float)
    n = len(arr) // 5
    X, x = arr[: 3 * n].reshape(n, 3), arr[3 * n : 5 * n].reshape(n, 2)
    try:
        P = resect(X, x)
    except SolverError:
        return
    assert np.isfinite(P).all()
