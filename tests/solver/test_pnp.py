"""Calibrated resection: P3P (Lambda Twist), the DLT pose, LM refinement and ransac_pnp."""

import numpy as np
import pytest

from solver import synthetic
from solver.errors import DegenerateInput, InvalidInput, NotEnoughData
from solver.pnp import bearing_vectors, p3p, p3p_batch, pnp_dlt, refine_pose
from solver.ransac import ransac_pnp
from solver.so3 import rotation_angle_deg

from helpers import random_rotation


def random_p3p_samples(rng, count):
    X, y, R, t = [], [], [], []
    for _ in range(count):
        Ri = random_rotation(rng)
        ti = rng.normal(size=3)
        Xc = rng.uniform(-1, 1, (3, 3)) + [0.0, 0.0, 4.0]
        X.append((Xc - ti) @ Ri)  # so that Ri @ X + ti = Xc
        y.append(Xc / np.linalg.norm(Xc, axis=1, keepdims=True))
        R.append(Ri)
        t.append(ti)
    return np.array(X), np.array(y), np.array(R), np.array(t)


def test_p3p_true_pose_is_among_the_candidates():
    rng = np.random.default_rng(11)
    X, y, R_true, t_true = random_p3p_samples(rng, 300)
    R, t, owner = p3p_batch(X, y)
    errors = []
    for b in range(300):
        m = owner == b
        errors.append(np.min(np.linalg.norm(R[m] - R_true[b], axis=(1, 2)) + np.linalg.norm(t[m] - t_true[b], axis=1)))
    assert np.max(errors) < 1e-8
    assert (np.bincount(owner, minlength=300) <= 4).all()
    # every candidate is a rotation and reproduces the three rays with positive depth
    assert np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max() < 1e-8
    Xc = np.einsum("kij,knj->kni", R, X[owner]) + t[:, None, :]
    assert (Xc[..., 2] > 0).all()
    rays = Xc / np.linalg.norm(Xc, axis=2, keepdims=True)
    assert np.abs(rays - y[owner]).max() < 1e-8


def test_p3p_with_pixels_and_collinear_points():
    cams, X = synthetic.random_scene(3, 1, seed=3)
    cam = cams[0]
    poses = p3p(X, cam.project(X), cam.K)
    assert min(rotation_angle_deg(R, cam.R) + np.linalg.norm(t - cam.t) for R, t in poses) < 1e-6
    line = np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2]])
    R, t, owner = p3p_batch(line[None], bearing_vectors(cam.project(line), cam.K)[None])
    assert len(R) == 0  # collinear world points: no unique pose, and no NaN


def scene(n=200, outliers=0.3, noise=0.5, seed=0, planar=False):
    cams, X = synthetic.random_scene(n, 1, seed=seed, planar=planar)
    cam = cams[0]
    rng = np.random.default_rng(seed + 50)
    x = cam.project(X) + rng.normal(scale=noise, size=(n, 2))
    bad = rng.permutation(n)[: int(outliers * n)]
    x[bad] = rng.uniform([0, 0], [cam.width, cam.height], size=(len(bad), 2))
    good = np.ones(n, dtype=bool)
    good[bad] = False
    return cam, X, x, good


def test_dlt_and_refinement_recover_the_pose():
    cam, X, x, _ = scene(50, outliers=0.0, noise=0.0)
    R, t = pnp_dlt(X, x, cam.K)
    assert rotation_angle_deg(R, cam.R) < 1e-7 and np.linalg.norm(t - cam.t) < 1e-7
    cam, X, x, _ = scene(50, outliers=0.0, noise=0.5, seed=1)
    R0, t0 = pnp_dlt(X, x, cam.K)
    R, t = refine_pose(R0, t0, X, x, cam.K)

    def rms(R, t):
        Xc = X @ R.T + t
        p = Xc @ cam.K.T
        return np.sqrt(np.mean(np.sum((p[:, :2] / p[:, 2:] - x) ** 2, axis=1)))

    assert rms(R, t) <= rms(R0, t0) + 1e-12
    assert rms(R, t) < 0.5 * np.sqrt(2) * 1.1  # the noise level (2 coordinates of 0.5 px)
    assert rotation_angle_deg(R, cam.R) < 0.1


@pytest.mark.parametrize("outliers", [0.3, 0.5])
@pytest.mark.parametrize("planar", [False, True])
def test_ransac_pnp_with_outliers(outliers, planar):
    cam, X, x, good = scene(200, outliers=outliers, seed=2, planar=planar)
    R, t, inliers = ransac_pnp(X, x, cam.K, 2.0, seed=0)
    # bounds: 0.5 px noise on ~100-140 points seen from 6 units: ~0.02 deg, ~1 mm in practice
    assert rotation_angle_deg(R, cam.R) < 0.1
    assert np.linalg.norm((-R.T @ t) - cam.center) < 0.01 * np.linalg.norm(cam.center)
    precision = (inliers & good).sum() / inliers.sum()
    recall = (inliers & good).sum() / good.sum()
    assert precision >= 0.99 and recall >= 0.97


def test_ransac_pnp_seeds():
    cam, X, x, _ = scene(150, outliers=0.5, seed=4)
    a = ransac_pnp(X, x, cam.K, seed=3)
    b = ransac_pnp(X, x, cam.K, seed=3)
    c = ransac_pnp(X, x, cam.K, seed=4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert rotation_angle_deg(a[0], c[0]) < 0.05
    assert (a[2] != c[2]).sum() <= 3


def test_ransac_pnp_errors():
    cam, X, x, _ = scene(20, outliers=0.0)
    with pytest.raises(NotEnoughData, match="ransac_pnp needs 4 points"):
        ransac_pnp(X[:3], x[:3], cam.K)
    bad = x.copy()
    bad[5, 1] = np.nan
    with pytest.raises(InvalidInput, match="row 5"):
        ransac_pnp(X, bad, cam.K)
    with pytest.raises(InvalidInput):
        ransac_pnp(X, x[:10], cam.K)
    with pytest.raises(InvalidInput):
        ransac_pnp(X, x, np.zeros((3, 3)))
    rng = np.random.default_rng(0)
    junk = rng.uniform(0, 1000, size=(40, 2))
    with pytest.raises(NotEnoughData, match="agree on a camera pose"):
        ransac_pnp(X[:1].repeat(40, 0) + rng.normal(size=(40, 3)), junk, cam.K, 0.5, max_iterations=300)
    with pytest.raises(DegenerateInput):
        pnp_dlt(np.c_[X[:, :2], np.zeros(len(X))], x, cam.K)  # coplanar: the DLT cannot
