"""Small generic helpers for the solver tests: relative errors, random similarities, scenes.

Kept free of fixtures and of any one estimator so every test module can import them.
"""

import numpy as np

from solver.linalg import normalize_sign_frobenius


def relative_error(estimate, truth):
    """``||estimate - truth|| / ||truth||`` (Frobenius / 2-norm over all entries)."""
    estimate, truth = np.asarray(estimate, dtype=np.float64), np.asarray(truth, dtype=np.float64)
    return float(np.linalg.norm(estimate - truth) / np.linalg.norm(truth))


def homogeneous_error(A, B):
    """Relative difference of two homogeneous matrices after the contract's normalisation
    (``||.||_F = 1``, largest-magnitude entry positive): 0 when ``A ~ B``."""
    return relative_error(normalize_sign_frobenius(A), normalize_sign_frobenius(B))


def random_rotation(rng, dim=3):
    """A uniformly random rotation matrix (QR of a Gaussian matrix, sign-fixed, det +1)."""
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def similarity(scale, rotation, translation):
    """Homogeneous similarity ``(d+1, d+1)``: ``x -> scale * rotation @ x + translation``."""
    rotation = np.asarray(rotation, dtype=np.float64)
    d = rotation.shape[0]
    S = np.eye(d + 1)
    S[:d, :d] = scale * rotation
    S[:d, d] = translation
    return S


def random_similarity(rng, dim=2, *, scale_range=(0.1, 10.0), shift=1e4, reflect=False):
    """A random similarity of ``dim``-space: log-uniform scale, any rotation, shift up to ``shift``."""
    scale = float(np.exp(rng.uniform(np.log(scale_range[0]), np.log(scale_range[1]))))
    Q = random_rotation(rng, dim)
    if reflect:
        Q[:, 0] = -Q[:, 0]
    return similarity(scale, Q, rng.uniform(-shift, shift, size=dim))


def transform_points(T, points):
    """Apply a homogeneous ``(d+1, d+1)`` transform to ``(N, d)`` points."""
    points = np.asarray(points, dtype=np.float64)
    h = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ np.asarray(T).T
    return h[:, :-1] / h[:, -1:]


def relative_pose_of(cam1, cam2):
    """True relative pose ``(R, t)`` with ``x2_cam = R @ x1_cam + t`` and ``||t|| = 1``."""
    R = cam2.R @ cam1.R.T
    t = cam2.t - R @ cam1.t
    return R, t / np.linalg.norm(t)


def align_similarity(X, Y):
    """Least-squares similarity ``(s, R, t)`` with ``s R X_i + t ~ Y_i`` (Umeyama 1991)."""
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    u, d, vt = np.linalg.svd(Yc.T @ Xc / len(X))
    S = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        S[2, 2] = -1.0
    R = u @ S @ vt
    s = float(np.trace(np.diag(d) @ S) / (Xc**2).sum(axis=1).mean())
    return s, R, my - s * R @ mx
