"""Calibration from a known 3D object: the DLT camera (notes 2.2) and its factorisation (2.3).

``resect`` solves the ``2n x 12`` homogeneous system of eq. 74 for the projection matrix
``P ~ K R [I | -C]`` of a camera that sees ``n >= 6`` points of known position, after Hartley
normalisation of the image points and of the 3D points (notes 5.3.1; Hartley & Zisserman,
2nd ed., 7.1 and 4.4.4). ``decompose_projection`` splits ``P`` into ``K``, ``R`` and the centre
``C`` by RQ decomposition (eq. 78-88).
"""

import numpy as np

from .errors import DegenerateInput, InvalidInput, NotEnoughData, SolverError
from .linalg import hartley_normalization, normalize_projection, null_vector, rq
from .validation import as_matrix, as_points

MIN_POINTS = 6

# Relative size of the singular values below which we call a configuration degenerate. The
# data are normalised first (Hartley), so these are scale-free.
_COPLANAR_TOL = 1e-9
_RANK_TOL = 1e-9


def resection_design_matrix(X, x):
    """The ``(2N, 12)`` matrix of eq. 74 for world points ``X (N, 3)`` and image points ``x (N, 2)``.

    Row pairs are ``[X^T 1 0 0 -x X^T -x]`` and ``[0 X^T 1 -y X^T -y]`` (with ``X^T 1`` the
    homogeneous world point), so ``A @ P.ravel() = 0`` for the exact camera. The ``x`` rows come
    first, then the ``y`` rows (the order does not change the solution).
    """
    n = X.shape[0]
    Xh = np.hstack([X, np.ones((n, 1))])
    zeros = np.zeros((n, 4))
    rows_x = np.hstack([Xh, zeros, -x[:, :1] * Xh])
    rows_y = np.hstack([zeros, Xh, -x[:, 1:2] * Xh])
    return np.vstack([rows_x, rows_y])


def _check_not_coplanar(X, func):
    """Refuse world points on one plane (or line, or point): they do not fix a 3 x 4 camera."""
    centred = X - X.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0.0 or s[2] <= _COPLANAR_TOL * s[0]:
        raise DegenerateInput(
            f"the {len(X)} points given to {func} are coplanar; mark a point off the plane"
        )


def resect(X, x):
    """Projection matrix ``P (3, 4)`` with ``x ~ P @ [X; 1]``, by the normalised DLT.

    ``X (N, 3)`` world points, ``x (N, 2)`` their pixel coordinates, ``N >= 6`` and the world
    points not coplanar. Least squares over all points in the algebraic sense of eq. 74 (the
    null vector of the design matrix, notes 5.2.2), computed on Hartley-normalised points in
    both spaces and mapped back, ``P = T_x^-1 P_n T_X``.

    ``P`` is normalised as the contract says: ``||P[2, :3]|| = 1`` and ``det(P[:, :3]) > 0``,
    so the points the camera sees have positive depth ``P[2] @ [X; 1]``.

    Raises :class:`NotEnoughData` below 6 points, :class:`InvalidInput` for NaN/inf or
    mismatched arrays, :class:`DegenerateInput` for coplanar world points, and for the other
    critical configuration (points and camera centre on one twisted cubic, H&Z 7.1.1, or
    repeated points) through the rank of the design matrix.
    """
    func = "resect"
    X = as_points(X, 3, "X", func=func)
    x = as_points(x, 2, "x", func=func)
    if X.shape[0] != x.shape[0]:
        raise InvalidInput(
            f"{func}: X has {X.shape[0]} points but x has {x.shape[0]}; give one image point per world point"
        )
    if X.shape[0] < MIN_POINTS:
        raise NotEnoughData(f"{func} needs {MIN_POINTS} points, got {X.shape[0]}")
    _check_not_coplanar(X, func)
    try:
        X_n, T_world = hartley_normalization(X)
        x_n, T_image = hartley_normalization(x)
    except DegenerateInput as exc:
        raise DegenerateInput(f"{func}: {exc}") from None

    p, s = null_vector(resection_design_matrix(X_n, x_n))
    # An exact camera makes s[11] zero; the solution is unique only if s[10] is not.
    if s[10] <= _RANK_TOL * s[0]:
        raise DegenerateInput(
            f"{func}: the {len(X)} points do not determine a unique camera (repeated points, or "
            "points and camera centre on one twisted cubic); mark more points spread in depth"
        )
    P = np.linalg.solve(T_image, p.reshape(3, 4) @ T_world)
    if not np.isfinite(P).all():
        raise DegenerateInput(f"{func}: the camera could not be computed; mark points spread over the image")
    return normalize_projection(P)


def decompose_projection(P):
    """Split a finite camera ``P (3, 4)`` into ``(K (3, 3), R (3, 3), C (3,))``.

    ``P ~ K R [I | -C]`` (notes eq. 75). ``C = -M^-1 p4`` with ``M = P[:, :3]`` (eq. 78);
    ``M = K R`` by RQ decomposition (eq. 79-88, :func:`~.linalg.rq`). ``P`` is homogeneous, so
    its sign is chosen first to make ``det(M) > 0``: then ``K`` has a positive diagonal and
    ``R`` is a proper rotation (``det R = +1``). ``K`` is scaled to ``K[2, 2] = 1``.

    The world -> camera translation of the contract is ``t = -R @ C``.
    Raises :class:`DegenerateInput` when ``M`` is singular (camera centre at infinity: a
    parallel camera, which has no ``K R`` factorisation).
    """
    func = "decompose_projection"
    P = as_matrix(P, (3, 4), "P", func=func)
    M = P[:, :3]
    s = np.linalg.svd(M, compute_uv=False)
    if s[0] == 0.0 or s[2] <= 1e-12 * s[0]:
        raise DegenerateInput(
            f"{func}: the left 3 x 3 block of P is singular, so the camera centre is at infinity "
            "(a parallel camera); use an affine camera model for it"
        )
    if np.linalg.det(M) < 0:
        P = -P
        M = -M
    try:
        K, R = rq(M)
        C = -np.linalg.solve(M, P[:, 3])
    except np.linalg.LinAlgError as exc:  # pragma: no cover - excluded by the rank test above
        raise DegenerateInput(f"{func}: P could not be factorised ({exc})") from None
    K = K / K[2, 2]
    if not (np.isfinite(K).all() and np.isfinite(R).all() and np.isfinite(C).all()):
        raise SolverError(f"{func}: the factorisation of P is not finite; check P")  # pragma: no cover
    return K, R, C
