"""fit_space_homography (notes 2.11, eq. 144; normalised DLT in 3D) against known transforms.

Noise bound. With Gaussian noise sigma per coordinate on ``X_to`` and an affine true ``T``
(last row ``(0, 0, 0, 1)``, the case of a metric upgrade from an affine reconstruction and of
any similarity), the algebraic DLT residual is the geometric one up to a constant factor, so
the fit is the least-squares one over the 15 parameters: residual sum ``sigma^2 chi2(3n - 15)``,
estimation error sum on the noise-free points ``sigma^2 chi2(15)``. Averaged over 30 cases they
must be within 6 % and 20 % of 3n - 15 and 15 (3 standard errors: 1.7 % and 6.7 %). For a
strongly projective ``T`` the DLT weights each point by ``|T_4 . X|`` and is not least squares
in ``X_to`` (not tested as such).
"""

import numpy as np
import pytest

from helpers import homogeneous_error
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData
from solver.space_homography import apply_space_homography, fit_space_homography


def random_transform(rng, projective=0.05):
    T = np.eye(4) + 0.3 * rng.normal(size=(4, 4))
    T[3, :3] = projective * rng.normal(size=3)
    T[3, 3] = 1.0
    return T


def points(rng, n):
    return rng.uniform(-2, 2, size=(n, 3))


@pytest.mark.parametrize("n", [5, 6, 50])
def test_noise_free_recovers_transform(n):
    rng = np.random.default_rng(n)
    T_true = random_transform(rng)
    X = points(rng, n)
    Y = apply_space_homography(T_true, X)
    T = fit_space_homography(X, Y)
    assert homogeneous_error(T, T_true) < 1e-8
    assert abs(np.linalg.norm(T) - 1.0) < 1e-12 and T.flat[np.argmax(np.abs(T))] > 0
    np.testing.assert_allclose(apply_space_homography(T, X), Y, atol=1e-8 * np.ptp(Y))


def test_similarity_and_far_away_frame():
    """A similarity to a geo-referenced frame (scale 250, shift of millions): exact as well."""
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T_true = np.eye(4)
    T_true[:3, :3] = 250.0 * q * np.sign(np.linalg.det(q))
    T_true[:3, 3] = [4.5e5, 5.3e6, 120.0]
    X = points(rng, 12)
    Y = apply_space_homography(T_true, X)
    T = fit_space_homography(X, Y)
    assert homogeneous_error(T, T_true) < 1e-8
    assert np.max(np.abs(apply_space_homography(T, X) - Y)) < 1e-8 * np.ptp(Y)


def test_noisy_fit_is_least_squares_level():
    sigma, n = 0.01, 60
    residual, estimation = [], []
    for seed in range(30):
        rng = np.random.default_rng(100 + seed)
        T_true = random_transform(rng, projective=0.0)
        X = points(rng, n)
        Y = apply_space_homography(T_true, X)
        Y_noisy = Y + rng.normal(scale=sigma, size=Y.shape)
        T = fit_space_homography(X, Y_noisy)
        residual.append(((apply_space_homography(T, X) - Y_noisy) ** 2).sum() / sigma**2)
        estimation.append(((apply_space_homography(T, X) - Y) ** 2).sum() / sigma**2)
    assert abs(np.mean(residual) / (3 * n - 15) - 1.0) < 0.06
    assert abs(np.mean(estimation) / 15.0 - 1.0) < 0.20


def test_degenerate_layouts_raise():
    rng = np.random.default_rng(2)
    T_true = random_transform(rng)
    X = points(rng, 5)
    X[:4, 2] = 0.3  # 4 of 5 on the plane z = 0.3
    with pytest.raises(DegenerateInput, match="4 of 5 points on one plane"):
        fit_space_homography(X, apply_space_homography(T_true, X))
    flat = points(rng, 20)
    flat[:, 2] = 2 * flat[:, 0] - flat[:, 1]  # all on one plane
    with pytest.raises(DegenerateInput, match="coplanar"):
        fit_space_homography(flat, apply_space_homography(T_true, flat))
    X = points(rng, 8)
    with pytest.raises(DegenerateInput, match="coplanar"):
        fit_space_homography(X, flat[:8])
    with pytest.raises(DegenerateInput):  # 2 copies of 4 points: only 4 distinct ones
        Xd = np.concatenate([X[:4]] * 2)
        fit_space_homography(Xd, apply_space_homography(T_true, Xd))


def test_errors_name_the_cause():
    rng = np.random.default_rng(3)
    X = points(rng, 6)
    with pytest.raises(NotEnoughData, match="fit_space_homography needs 5 point pairs, got 4"):
        fit_space_homography(X[:4], X[:4])
    bad = X.copy()
    bad[5, 1] = np.nan
    with pytest.raises(InvalidInput, match="X_to row 5"):
        fit_space_homography(X, bad)
    with pytest.raises(InvalidInput, match=r"shape \(N, 3\)"):
        fit_space_homography(X[:, :2], X)
    with pytest.raises(DegenerateInput, match="same place"):
        fit_space_homography(np.ones((6, 3)), X)
