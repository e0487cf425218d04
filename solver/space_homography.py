"""Projective transforms of space: ``X_to ~ T @ [X_from; 1]`` with a 4 x 4 ``T`` (notes 2.11).

Used for metric rectification: a projective reconstruction (from :func:`projective_cameras`)
differs from the true scene by such a ``T``, which 5 or more points of known position fix
(eq. 144). The fit is the DLT of the plane homography (notes 1.8) one dimension up, with
Hartley normalisation in 3D (5.3.1: centroid to 0, mean distance ``sqrt(3)``).
"""

import numpy as np

from .errors import DegenerateInput
from .fundamental import RANK_TOL, hartley_normalize_named
from .linalg import homogeneous, normalize_sign_frobenius, null_vector
from .validation import as_point_pairs


def space_homography_design_matrix(X_from, X_to):
    """The ``(3N, 16)`` DLT matrix: for each pair, ``T_i . X - x'_i (T_4 . X) = 0``, i = 1..3.

    ``X`` is ``[X_from; 1]``, ``x'`` the Euclidean ``X_to`` and ``T_i`` the rows of ``T``
    (unknowns in row-major order ``T.ravel()``).
    """
    n = len(X_from)
    Xh = homogeneous(X_from)
    zeros = np.zeros((n, 4))
    blocks = []
    for i in range(3):
        row = [zeros, zeros, zeros, -X_to[:, i : i + 1] * Xh]
        row[i] = Xh
        blocks.append(np.concatenate(row, axis=1))
    return np.concatenate(blocks, axis=0)


def _check_not_coplanar(X, name, func):
    centred = X - X.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0.0 or s[2] <= 1e-9 * s[0]:
        raise DegenerateInput(
            f"{func}: the {len(X)} points in {name} are coplanar (or collinear); a transform of "
            "space needs at least 5 points with no 4 on one plane"
        )


def fit_space_homography(X_from, X_to):
    """4 x 4 ``T`` with ``X_to ~ T @ [X_from; 1]``, from ``N >= 5`` pairs of 3D points.

    Normalised DLT (eq. 144 with Hartley normalisation in 3D), algebraic least squares over all
    pairs. ``T`` is normalised to ``||T||_F = 1`` with its largest-magnitude entry positive
    (the contract's rule for homogeneous results). Map points with
    :func:`apply_space_homography`.

    Raises :class:`NotEnoughData` below 5 pairs, :class:`InvalidInput` for NaN/inf,
    :class:`DegenerateInput` when the points are coplanar, when 4 of 5 are coplanar (or the
    pairs otherwise leave a family of solutions), or when the fit is singular.
    """
    func = "fit_space_homography"
    X_from, X_to = as_point_pairs(X_from, X_to, 3, 3, ("X_from", "X_to"), func=func, min_count=5)
    n_from, T_from = hartley_normalize_named(X_from, "X_from", func)
    n_to, T_to = hartley_normalize_named(X_to, "X_to", func)
    _check_not_coplanar(n_from, "X_from", func)
    _check_not_coplanar(n_to, "X_to", func)
    t, s = null_vector(space_homography_design_matrix(n_from, n_to))
    if s[14] <= RANK_TOL * s[0]:
        raise DegenerateInput(
            f"{func}: the {len(X_from)} point pairs do not determine a unique transform "
            "(4 of 5 points on one plane?); give points with no 4 on one plane"
        )
    # judged in the normalised frames: there the scale of the coordinates does not matter
    sv = np.linalg.svd(t.reshape(4, 4), compute_uv=False)
    if sv[3] <= 1e-10 * sv[0]:
        raise DegenerateInput(
            f"{func}: the fitted transform is singular (points in a degenerate layout); "
            "give points spread out in space, no 4 on one plane"
        )
    return normalize_sign_frobenius(np.linalg.solve(T_to, t.reshape(4, 4) @ T_from))


def apply_space_homography(T, X):
    """Map ``(N, 3)`` points through the 4 x 4 ``T``; points sent to infinity come back as NaN."""
    p = homogeneous(np.asarray(X, dtype=np.float64)) @ np.asarray(T, dtype=np.float64).T
    w = p[:, 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = p[:, :3] / w
    out[~(np.abs(w[:, 0]) > 1e-300)] = np.nan
    return out
