"""refine_essential (the vectorised Levenberg-Marquardt on the pixel Sampson error) against a
peer: SciPy's least_squares on the same residuals over ``E = [t]x exp([w]x) R0``, from the
same start. Both must reach the same minimum (same cost to 1e-9 relative, same E to 1e-6);
the weighted form must equal leaving the zero-weight pairs out and scaling the residuals."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from helpers import homogeneous_error
from solver.essential import decompose_essential, fit_essential, refine_essential
from solver.fundamental import sampson_distance
from solver.linalg import normalize_sign_frobenius, skew
from solver.so3 import rotation_from_vector
from solver.synthetic import project_all, random_scene


def noisy_pairs(seed, n=60, noise=0.7):
    cams, X = random_scene(n, 2, seed=seed)
    x = project_all(cams, X, noise=noise, seed=900 + seed)
    return cams[0].K, cams[1].K, x[0], x[1]


def sampson_cost(E, K1, K2, x1, x2, w=None):
    d = sampson_distance(np.linalg.inv(K2).T @ E @ np.linalg.inv(K1), x1, x2)
    return float(np.sum(d**2 if w is None else w * d**2))


def scipy_refine(E0, K1, K2, x1, x2, w=None):
    R0, t0 = decompose_essential(E0)[0]
    sw = 1.0 if w is None else np.sqrt(w)
    A, B = np.linalg.inv(K2).T, np.linalg.inv(K1)
    h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]

    def res(p):
        t = p[3:] / np.linalg.norm(p[3:])
        F = A @ skew(t) @ rotation_from_vector(p[:3]) @ R0 @ B
        Fx1, Ftx2 = h1 @ F.T, h2 @ F
        num = (h2 * Fx1).sum(axis=1)
        return sw * num / np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)

    p = least_squares(res, np.r_[np.zeros(3), t0], xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    t = p[3:] / np.linalg.norm(p[3:])
    return normalize_sign_frobenius(skew(t) @ rotation_from_vector(p[:3]) @ R0)


@pytest.mark.parametrize("seed", range(3))
def test_refine_reaches_the_scipy_minimum(seed):
    K1, K2, x1, x2 = noisy_pairs(seed)
    E0 = fit_essential(x1, x2, K1, K2, refine=False)
    ours, peer = refine_essential(E0, x1, x2, K1, K2), scipy_refine(E0, K1, K2, x1, x2)
    c_ours, c_peer, c0 = (sampson_cost(E, K1, K2, x1, x2) for E in (ours, peer, E0))
    assert c_ours < c0  # the start is not already the minimum: the test can fail
    assert c_ours <= c_peer * (1 + 1e-9)
    assert homogeneous_error(ours, peer) < 1e-6


def test_weighted_refine_is_the_scaled_subset_fit():
    K1, K2, x1, x2 = noisy_pairs(5)
    rng = np.random.default_rng(0)
    w = rng.uniform(0.2, 1.0, len(x1))
    w[rng.permutation(len(x1))[:15]] = 0.0
    E0 = fit_essential(x1, x2, K1, K2, refine=False)
    ours = refine_essential(E0, x1, x2, K1, K2, weights=w)
    keep = w > 0
    peer = scipy_refine(E0, K1, K2, x1[keep], x2[keep], w[keep])
    assert sampson_cost(ours, K1, K2, x1, x2, w) <= sampson_cost(peer, K1, K2, x1, x2, w) * (1 + 1e-9)
    assert homogeneous_error(ours, peer) < 1e-6
    # and the weights matter: the unweighted minimum is elsewhere
    assert homogeneous_error(ours, refine_essential(E0, x1, x2, K1, K2)) > 1e-6
