"""The 5-point essential-matrix solver against ground truth (random calibrated two-view samples)."""

import numpy as np
import pytest

from solver.errors import InvalidInput, NotEnoughData
from solver.essential_5point import essential_5point, essential_5point_batch
from solver.linalg import skew

from helpers import random_rotation


def random_samples(rng, count, depth=5.0, n=5):
    """``count`` random calibrated samples: normalised points in both views and the true unit E."""
    y1, y2, E = [], [], []
    for _ in range(count):
        R = random_rotation(rng)
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        X = rng.uniform(-1, 1, (n, 3)) + [0.0, 0.0, depth]
        X2 = X @ R.T + t
        y1.append(X[:, :2] / X[:, 2:])
        y2.append(X2[:, :2] / X2[:, 2:])
        e = skew(t) @ R
        E.append(e / np.linalg.norm(e))
    return np.array(y1), np.array(y2), np.array(E)


def closest(candidates, E):
    """Distance from ``E`` to the nearest candidate, up to sign."""
    d = np.minimum(np.linalg.norm(candidates - E, axis=(1, 2)), np.linalg.norm(candidates + E, axis=(1, 2)))
    return d.min() if len(d) else np.inf


def test_true_essential_matrix_is_among_the_candidates():
    rng = np.random.default_rng(5)
    y1, y2, E_true = random_samples(rng, 200)
    E, owner = essential_5point_batch(y1, y2)
    errors = np.array([closest(E[owner == b], E_true[b]) for b in range(len(E_true))])
    assert np.max(errors) < 1e-8
    assert (np.bincount(owner, minlength=200) <= 10).all()


def test_unpolished_candidates_are_close_enough_for_ransac():
    """polish=False (RANSAC's hypotheses) skips the Gauss-Newton steps: the truth is still among
    the candidates to ~1e-6 (measured: ~1e-10 typical), and polishing only moves them closer."""
    rng = np.random.default_rng(8)
    y1, y2, E_true = random_samples(rng, 200)
    E, owner = essential_5point_batch(y1, y2, polish=False)
    errors = np.array([closest(E[owner == b], E_true[b]) for b in range(len(E_true))])
    assert np.median(errors) < 1e-8 and np.max(errors) < 1e-5
    E_p, owner_p = essential_5point_batch(y1, y2)
    errors_p = np.array([closest(E_p[owner_p == b], E_true[b]) for b in range(len(E_true))])
    assert np.max(errors_p) < 1e-8 and np.median(errors_p) <= np.median(errors)


def test_every_candidate_satisfies_the_constraints():
    rng = np.random.default_rng(6)
    y1, y2, _ = random_samples(rng, 50)
    E, owner = essential_5point_batch(y1, y2)
    h1 = np.concatenate([y1, np.ones((50, 5, 1))], axis=2)[owner]
    h2 = np.concatenate([y2, np.ones((50, 5, 1))], axis=2)[owner]
    epipolar = np.einsum("kni,kij,knj->kn", h2, E, h1)
    assert np.abs(epipolar).max() < 1e-9
    s = np.linalg.svd(E, compute_uv=False)
    assert np.abs(s[:, 0] - s[:, 1]).max() < 1e-8  # equal singular values
    assert s[:, 2].max() < 1e-8


def test_single_sample_wrapper_and_errors():
    rng = np.random.default_rng(7)
    y1, y2, E_true = random_samples(rng, 1)
    candidates = essential_5point(y1[0], y2[0])
    assert closest(np.array(candidates), E_true[0]) < 1e-8
    with pytest.raises(InvalidInput, match="exactly 5"):
        essential_5point(np.vstack([y1[0], y1[0][:1] + 0.1]), np.vstack([y2[0], y2[0][:1]]))
    with pytest.raises(NotEnoughData):
        essential_5point(y1[0][:4], y2[0][:4])
    with pytest.raises(InvalidInput):
        bad = y1[0].copy()
        bad[2, 0] = np.nan
        essential_5point(bad, y2[0])


def test_degenerate_sample_gives_no_candidate_instead_of_nan():
    y = np.zeros((1, 5, 2))  # all points at the same place: no constraint
    E, owner = essential_5point_batch(y, y)
    assert np.isfinite(E).all() and len(E) == len(owner)
