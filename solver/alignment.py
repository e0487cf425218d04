"""Similarity alignment of point sets (Umeyama 1991), for frames set by known points.

Not in the lecture notes (2.11 uses a full projective T); a similarity is the right model
once the reconstruction is metric: it changes position, orientation and scale, never shape.
"""

import numpy as np

from .errors import DegenerateInput
from .validation import as_point_pairs


def fit_similarity(src, dst, *, allow_scale=True):
    """``(s, R, t)`` minimising ``sum ||s R src_i + t - dst_i||^2`` over ``(N, 3)`` pairs.

    ``R`` is a proper rotation. ``allow_scale=False`` fixes ``s = 1`` (a rigid motion). Raises
    :class:`DegenerateInput` for fewer than 3 non-collinear points.
    """
    func = "fit_similarity"
    src, dst = as_point_pairs(src, dst, 3, 3, ("src", "dst"), func=func, min_count=3)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    if sig[1] <= 1e-12 * max(sig[0], 1e-300):
        raise DegenerateInput(f"{func}: the {len(src)} points are collinear; give 3 points not on one line")
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    R = u @ d @ vt
    s = float(np.trace(np.diag(sig) @ d) / np.mean(np.sum(a * a, axis=1))) if allow_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def apply_similarity(s, R, t, X):
    """``s R X + t`` for ``(N, 3)`` points."""
    return s * np.asarray(X) @ R.T + t
