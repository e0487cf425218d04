"""Plane-to-plane homographies: ``dst ~ H @ src`` (notes 1.8, eq. 34-48).

The DLT stacks the two equations (37)-(39) of every pair into ``Q`` (eq. 41) and takes the
unit vector minimising ``||Q h||`` (eq. 43-47) by SVD (5.2.2), after Hartley normalisation of
both point sets (5.3.1) so the result does not depend on where the image origin is.
"""

import numpy as np

from .errors import DegenerateInput
from .linalg import hartley_normalization, homogeneous, normalize_sign_frobenius, null_vector
from .validation import as_point_pairs


def homography_design_matrix(src, dst):
    """The ``(2N, 9)`` matrix ``Q`` of eq. 38-41 for pairs ``src (N, 2) -> dst (N, 2)``."""
    n = src.shape[0]
    xb, yb = src[:, 0], src[:, 1]
    xa, ya = dst[:, 0], dst[:, 1]
    zeros, ones = np.zeros(n), np.ones(n)
    alpha = np.stack([xb, yb, ones, zeros, zeros, zeros, -xb * xa, -yb * xa, -xa], axis=1)
    beta = np.stack([zeros, zeros, zeros, xb, yb, ones, -xb * ya, -yb * ya, -ya], axis=1)
    return np.concatenate([alpha, beta], axis=0)


def _check_not_collinear(points, name, func):
    """Refuse point sets that are (numerically) on one line: they do not fix a homography."""
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0 or s[-1] <= 1e-9 * s[0]:
        raise DegenerateInput(
            f"{func}: the {len(points)} points in {name} are collinear; "
            "a homography needs at least 4 points with no 3 on one line"
        )


def fit_homography(src, dst):
    """Homography ``H (3, 3)`` with ``dst ~ H @ [src; 1]`` by the normalised DLT.

    ``src, dst`` are ``(N, 2)`` pixel coordinates, ``N >= 4``; least squares over all pairs in
    the algebraic sense (eq. 40). ``H`` is normalised to ``||H||_F = 1`` with its
    largest-magnitude entry positive. Raises :class:`NotEnoughData` below 4 pairs and
    :class:`DegenerateInput` for collinear points or a singular result.
    """
    func = "fit_homography"
    src, dst = as_point_pairs(src, dst, 2, 2, ("src", "dst"), func=func, min_count=4)
    _check_not_collinear(src, "src", func)
    _check_not_collinear(dst, "dst", func)
    src_n, T_src = hartley_normalization(src)
    dst_n, T_dst = hartley_normalization(dst)
    h, s = null_vector(homography_design_matrix(src_n, dst_n))
    if s[7] <= 1e-10 * s[0]:
        raise DegenerateInput(
            f"{func}: the {len(src)} point pairs do not determine a unique homography "
            "(three of four points on one line?); mark points spread over the plane"
        )
    H_n = h.reshape(3, 3)
    H = np.linalg.solve(T_dst, H_n @ T_src)
    # judged in the normalised frames, where it does not depend on the size of the coordinates
    svals = np.linalg.svd(H_n, compute_uv=False)
    if svals[2] <= 1e-10 * svals[0]:
        raise DegenerateInput(
            f"{func}: the fitted homography is singular (points in a degenerate layout, e.g. 3 of 4 "
            "on one line); mark points spread over the plane"
        )
    return normalize_sign_frobenius(H)


def apply_homography(H, points):
    """Map ``(N, 2)`` points through ``H``; points sent to infinity come back as NaN."""
    p = homogeneous(np.asarray(points, dtype=np.float64)) @ np.asarray(H).T
    w = p[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = p[:, :2] / w
    out[np.abs(w[:, 0]) < 1e-300] = np.nan
    return out


def transfer_error(H, src, dst):
    """Per-pair distance in pixels between ``H @ src`` and ``dst`` (one-sided transfer error)."""
    return np.linalg.norm(apply_homography(H, src) - dst, axis=1)
