"""Rotations as angle-axis vectors (Rodrigues), vectorised over a leading batch axis."""

import numpy as np

from .linalg import skew


def rotation_from_vector(rvec):
    """Angle-axis ``(..., 3)`` -> rotation matrices ``(..., 3, 3)`` (Rodrigues' formula)."""
    rvec = np.asarray(rvec, dtype=np.float64)
    theta = np.linalg.norm(rvec, axis=-1)[..., None, None]
    K = skew(rvec)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def vector_from_rotation(R):
    """Rotation matrices ``(..., 3, 3)`` -> angle-axis ``(..., 3)`` with angle in ``[0, pi]``.

    Goes through the unit quaternion (Shepperd's method: the largest of the four diagonal
    combinations is divided by), which stays accurate near 0 and near pi alike.
    """
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = np.trace(R, axis1=-2, axis2=-1)
    diag = np.diagonal(R, axis1=-2, axis2=-1)
    choice = np.argmax(np.concatenate([tr[:, None], diag], axis=1), axis=1)
    q = np.empty((len(R), 4))  # (w, x, y, z)
    r = R
    m = choice == 0
    s = np.sqrt(np.maximum(1.0 + tr[m], 1e-300)) * 2.0
    q[m] = np.stack(
        [0.25 * s, (r[m, 2, 1] - r[m, 1, 2]) / s, (r[m, 0, 2] - r[m, 2, 0]) / s, (r[m, 1, 0] - r[m, 0, 1]) / s], axis=1
    )
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        m = choice == i + 1
        s = np.sqrt(np.maximum(1.0 + r[m, i, i] - r[m, j, j] - r[m, k, k], 1e-300)) * 2.0
        qi = np.empty((int(m.sum()), 4))
        qi[:, 0] = (r[m, k, j] - r[m, j, k]) / s
        qi[:, 1 + i] = 0.25 * s
        qi[:, 1 + j] = (r[m, j, i] + r[m, i, j]) / s
        qi[:, 1 + k] = (r[m, k, i] + r[m, i, k]) / s
        q[m] = qi
    q[q[:, 0] < 0] *= -1.0
    vec = q[:, 1:]
    sin_half = np.linalg.norm(vec, axis=1)
    angle = 2.0 * np.arctan2(sin_half, q[:, 0])
    small = sin_half < 1e-12
    factor = np.where(small, 2.0, angle / np.where(small, 1.0, sin_half))
    return (vec * factor[:, None]).reshape(shape + (3,))


def rotation_angle_deg(R_a, R_b):
    """Angle in degrees of the rotation ``R_a @ R_b.T`` (0 when they are equal)."""
    D = np.asarray(R_a) @ np.swapaxes(np.asarray(R_b), -1, -2)
    cos = np.clip((np.trace(D, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def left_jacobian(rvec):
    """Left Jacobians ``(M, 3, 3)`` of SO(3) at angle-axis vectors ``rvec (M, 3)``:
    ``exp([w + dw]x) ~ exp([J_l(w) dw]x) exp([w]x)`` to first order in ``dw``."""
    rvec = np.asarray(rvec, dtype=np.float64)
    theta = np.linalg.norm(rvec, axis=1)[:, None, None]
    W = skew(rvec)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + a * W + b * (W @ W)
