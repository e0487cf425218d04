"""The essential matrix of two calibrated views and the relative pose in it (notes 2.4-2.7, 5.3).

Convention (the contract's, as OpenCV): the relative pose ``(R, t)`` maps camera-1
coordinates to camera-2 coordinates, ``x2_cam = R @ x1_cam + t`` with ``||t|| = 1``, and
``E = [t]x R`` so that ``y2^T E y1 = 0`` for normalised image points ``y = K^-1 [x; 1]``.
The notes write ``E = R [c]x`` (eq. 97) with ``c`` the centre of camera 2 in camera-1
coordinates; the two agree with ``t = -R c``, because ``[R c]x R = R [c]x``.

``E`` is normalised like every homogeneous result, ``||E||_F = 1`` with the largest-magnitude
entry positive; its singular values are then ``(1, 1, 0) / sqrt(2)`` (the "(1, 1, 0)" of the
contract up to that scale).
"""

import math

import numpy as np

from .errors import CheiralityError, DegenerateInput, InvalidInput
from .fundamental import (
    RANK_TOL,
    _check_rank,
    fundamental_design_matrix,
    hartley_normalize_named,
)
from .linalg import homogeneous, normalize_sign_frobenius, null_vector, skew
from .triangulation import triangulate_homogeneous
from .validation import as_matrix, as_point_pairs

_W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _intrinsics(K, name, func):
    K = as_matrix(K, (3, 3), name, func=func)
    if abs(np.linalg.det(K)) <= 1e-12 * max(1.0, np.abs(K).max()) ** 3:
        raise InvalidInput(f"{func}: {name} is singular ({K.tolist()}); give the camera's intrinsic matrix")
    return K


def normalized_coordinates(x, K):
    """Pixels ``(N, 2)`` -> normalised image coordinates ``(N, 2)``, ``K^-1 [x; 1]`` (eq. 124).

    No lens distortion: undistort first (:mod:`.distortion`) if the lens has any.
    """
    y = np.linalg.solve(K, homogeneous(x).T).T
    return y[:, :2] / y[:, 2:3]


def essential_from_pose(R, t):
    """``E = [t]x R``, normalised (``||E||_F = 1``, largest entry positive)."""
    return normalize_sign_frobenius(skew(np.asarray(t, dtype=np.float64)) @ np.asarray(R, dtype=np.float64))


# [e_k]x for the unit vectors e_k: d/dw_k of exp([w]x) R at w = 0 is [e_k]x R
_GENERATORS = skew(np.eye(3))
_EYE3 = np.eye(3)


def _skew3(v):
    """``[v]x (3, 3)`` of one 3-vector, built from Python floats (one NumPy call, not eight:
    :func:`refine_essential` builds several per iteration)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _rotation3(w):
    """``exp([w]x)`` of one angle-axis 3-vector (Rodrigues' formula, as
    :func:`~.so3.rotation_from_vector`, in Python floats for the one small matrix)."""
    theta = math.sqrt(float(w @ w))
    K = _skew3(w)
    if theta < 1e-8:
        a, b = 1.0 - theta * theta / 6.0, 0.5 - theta * theta / 24.0
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    return _EYE3 + a * K + b * (K @ K)


def _tangent_basis(t):
    """Two unit vectors ``(2, 3)`` orthogonal to the unit ``t`` and to each other."""
    return np.linalg.svd(t[None, :])[2][1:]


def refine_essential(E, x1, x2, K1, K2, *, weights=None, max_iterations=50):
    """The essential matrix minimising the Sampson error in pixels, from a starting ``E``.

    Levenberg-Marquardt over the 5 degrees of freedom of ``E = [t]x R`` (a rotation update
    ``exp([w]x) R`` and ``t`` moved in its tangent plane, re-linearised after every step) with
    the analytic Jacobian. The Sampson distance is the first-order geometric (reprojection)
    error of a pair (Hartley & Zisserman 11.4.3), so this is the maximum-likelihood ``E``
    under Gaussian pixel noise to first order. Iterates to a step of ~1e-15, so the result
    does not depend on the order of the pairs beyond rounding. Returns the normalised ``E``.

    ``weights (N,)`` (optional, >= 0) minimise ``sum_i w_i d_i^2`` instead; pairs of weight 0
    are left out (RANSAC's re-weighted final fits use this).
    """
    h1, h2 = homogeneous(x1), homogeneous(x2)
    sw = 1.0
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        keep = weights > 0
        h1, h2, sw = h1[keep], h2[keep], np.sqrt(weights[keep])
    return _refine_essential_points(
        E,
        np.ascontiguousarray(h1.T),
        np.ascontiguousarray(h2.T),
        np.linalg.inv(K2).T,
        np.linalg.inv(K1),
        sw,
        max_iterations,
    )


def _refine_essential_points(E, h1T, h2T, A, B, sw, max_iterations):
    """:func:`refine_essential` on homogeneous pixels ``h1T, h2T (3, N)`` with ``F = A E B``
    (``A = K2^-T``, ``B = K1^-1``) and residual weights ``sw`` (the square roots of the
    weights, ``(N,)`` or 1.0).

    The Jacobian of the five parameters is three matrix products with precomputed outer
    products of the points, not a loop over the parameters: with ``r = num / den``,
    ``num = x2^T F x1`` (linear in ``F``: the rows ``x2 (x) x1``) and ``den^2 = |P F x1|^2 +
    |P F^T x2|^2`` (``P = diag(1, 1, 0)``), the derivative along ``dF`` is ``dnum / den - num
    (x1^T F^T P dF x1 + x2^T F P dF^T x2) / den^3``, whose quadratic forms are the rows
    ``x1 (x) x1`` and ``x2 (x) x2`` times the flattened 3 x 3 matrices. The residuals
    themselves are computed directly (no quadratic form), so the cost is exact.
    """
    R, t = decompose_essential(E)[0]
    n = h1T.shape[1]
    k21 = (h2T[:, None, :] * h1T[None, :, :]).reshape(9, n)  # x2 (x) x1: num = vec(F) @ k21
    quad = np.concatenate(
        [(h1T[:, None, :] * h1T[None, :, :]).reshape(9, n), (h2T[:, None, :] * h2T[None, :, :]).reshape(9, n)]
    )  # (18, N)

    def residuals(R, t):
        F = A @ _skew3(t) @ R @ B
        Fx1, Ftx2 = F[:2] @ h1T, F[:, :2].T @ h2T  # (2, N) each: a, b and c, d
        den = np.sqrt((Fx1 * Fx1).sum(axis=0) + (Ftx2 * Ftx2).sum(axis=0))
        den = np.maximum(den, 1e-300)
        num = F.reshape(9) @ k21
        return sw * num / den, (F, num, den)

    r, terms = residuals(R, t)
    if not np.isfinite(r).all() or np.abs(r).max(initial=0.0) <= 1e-12:
        return normalize_sign_frobenius(E)  # exact already (or a pair at an epipole): keep it
    cost = r @ r
    mu = 1e-3
    eye5 = 1e-300 * np.eye(5)
    for _ in range(max_iterations):
        F, num, den = terms
        basis = _tangent_basis(t)
        # derivatives of E: d/dw_k [t]x exp([w]x) R = [t]x [e_k]x R, d/dbeta_j [t + b_j]x R = [b_j]x R
        dF = A @ np.concatenate([_skew3(t) @ _GENERATORS @ R, skew(basis) @ R]) @ B  # (5, 3, 3)
        forms = np.concatenate(
            [(F[:2].T @ dF[:, :2]).reshape(5, 9), (F[:, :2] @ np.swapaxes(dF[:, :, :2], 1, 2)).reshape(5, 9)], axis=1
        )
        u = sw / den
        Jt = u * (dF.reshape(5, 9) @ k21) - (u * num / (den * den)) * (forms @ quad)  # (5, N)
        JtJ, Jtr = Jt @ Jt.T, Jt @ r
        damping = np.diag(np.diag(JtJ))
        while True:
            step = np.linalg.solve(JtJ + mu * damping + eye5, -Jtr)
            R_new = _rotation3(step[:3]) @ R
            t_new = t + step[3:] @ basis
            t_new /= np.linalg.norm(t_new)
            r_new, terms_new = residuals(R_new, t_new)
            cost_new = r_new @ r_new
            if cost_new <= cost or mu > 1e10:
                break
            mu *= 10.0
        if not cost_new <= cost:
            break
        R, t, r, terms = R_new, t_new, r_new, terms_new
        converged = np.abs(step).max() < 1e-15 or cost - cost_new <= 1e-16 * cost
        cost, mu = cost_new, max(mu * 0.1, 1e-12)
        if converged:
            break
    return normalize_sign_frobenius(_skew3(t) @ R)


def fit_essential(x1, x2, K1, K2, *, refine=True):
    """Essential matrix ``E (3, 3)`` from ``N >= 8`` matching pixel points and the intrinsics.

    The pixels are mapped to normalised coordinates with ``K^-1`` (eq. 124), Hartley-normalised
    (5.3.1), the linear 8-point fit solves the epipolar constraint (2.4, eq. 94; 5.3) in the
    least-squares sense, and the nearest essential matrix is imposed: singular values made
    equal and the smallest zeroed (5.3.2 with the equal-singular-value condition of eq. 109).

    ``refine`` (default True) then minimises the Sampson error in pixels over essential
    matrices (:func:`refine_essential`; Hartley & Zisserman 11.4.3, beyond the notes). The plain
    projection onto singular values ``(1, 1, 0)`` ignores how well the data fix each direction
    of ``E``: on synthetic scenes with 0.5 px noise it raises the error of the epipolar
    geometry about a hundredfold over the least-squares level, which the refinement restores.
    With noise-free pairs both give the exact ``E``.

    The result has ``||E||_F = 1``, largest entry positive, and singular values
    ``(1, 1, 0) / sqrt(2)``. Lens distortion is not handled here: pass undistorted pixels. The
    5-point minimal solver (Nister) that RANSAC needs belongs to the robust estimation (issue 3).

    Raises :class:`NotEnoughData` below 8 pairs, :class:`InvalidInput` for NaN/inf or a
    singular ``K``, :class:`DegenerateInput` for a planar scene, a pure rotation, duplicated or
    collinear points (a family of solutions).
    """
    func = "fit_essential"
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=8)
    K1 = _intrinsics(K1, "K1", func)
    K2 = _intrinsics(K2, "K2", func)
    y1, y2 = normalized_coordinates(x1, K1), normalized_coordinates(x2, K2)
    n1, T1 = hartley_normalize_named(y1, "x1", func)
    n2, T2 = hartley_normalize_named(y2, "x2", func)
    e, s = null_vector(fundamental_design_matrix(n1, n2))
    _check_rank(s, 8, len(x1), func, "essential matrix")
    E = T2.T @ e.reshape(3, 3) @ T1
    u, sv, vt = np.linalg.svd(E)
    if sv[1] <= RANK_TOL * sv[0]:
        raise DegenerateInput(
            f"{func}: the fitted essential matrix has rank 1; the points do not determine the "
            "relative pose; mark points spread over the scene at different depths"
        )
    E = normalize_sign_frobenius((u * np.array([1.0, 1.0, 0.0])) @ vt)
    if refine:
        E = refine_essential(E, x1, x2, K1, K2)
    return E


def decompose_essential(E):
    """The four relative poses ``[(R, t), ...]`` with ``E ~ [t]x R`` (notes 2.5.2, eq. 100-118).

    With ``E = U diag(1, 1, 0) V^T`` (signs of ``U``, ``V`` chosen so both are rotations; the
    last columns multiply the zero singular value, so ``E`` is unchanged), the rotations are
    ``U W V^T`` and ``U W^T V^T`` and the translations ``+-u3`` (the left null vector, since
    in the contract's convention ``t^T E = 0``). ``W`` here is the notes' ``W^T`` (eq. 100), so
    the pair of rotations is the same as eq. 116. Order: ``(R1, t), (R1, -t), (R2, t), (R2, -t)``;
    every ``R`` has ``det = +1`` and every ``||t|| = 1``. Exactly one of them puts the scene in
    front of both cameras: :func:`relative_pose` picks it.

    ``E`` need not have exactly equal singular values (the nearest essential matrix is
    decomposed), but must have rank 2.
    """
    func = "decompose_essential"
    E = as_matrix(E, (3, 3), "E", func=func)
    u, s, vt = np.linalg.svd(E)
    if s[0] == 0.0 or s[1] <= RANK_TOL * s[0]:
        raise DegenerateInput(f"{func}: E has rank below 2 ({s.tolist()}); it is not an essential matrix")
    if s[2] > 1e-3 * s[1]:
        raise InvalidInput(
            f"{func}: E must be singular, but its singular values are {s.tolist()}; "
            "fit it with fit_essential, which enforces the essential-matrix constraints"
        )
    if np.linalg.det(u) < 0:
        u[:, 2] = -u[:, 2]
    if np.linalg.det(vt) < 0:
        vt[2] = -vt[2]
    R1 = u @ _W @ vt
    R2 = u @ _W.T @ vt
    t = u[:, 2]
    return [(R1, t.copy()), (R1.copy(), -t), (R2, t.copy()), (R2.copy(), -t)]


def cheirality_counts(R, t, y1, y2):
    """Number of points in front of both cameras ``[I | 0]`` and ``[R | t]``, and the mask.

    ``y1, y2`` are normalised image coordinates. The points are triangulated linearly; a point's
    depth in a camera ``P`` is ``(P X)_3 * X_4`` for the homogeneous ``X`` (sign-correct for
    either sign of ``X``).
    """
    P = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, t[:, None]])])
    X = triangulate_homogeneous(P, np.stack([y1, y2]))
    w = X[:, 3]
    d1 = X[:, 2] * w
    d2 = (X @ P[1, 2]) * w
    front = (d1 > 0) & (d2 > 0)
    return int(front.sum()), front


def relative_pose(x1, x2, K1, K2):
    """Relative pose ``(R, t)``, ``x2_cam = R @ x1_cam + t``, ``||t|| = 1``, from ``N >= 8`` pairs.

    :func:`fit_essential`, then of the four :func:`decompose_essential` candidates the one with
    the most points in front of both cameras (the cheirality test of 2.5.2 / Hartley &
    Zisserman 9.6.3). For each point exactly one candidate puts it in front of both cameras, so
    a candidate holding more than half of the points is the unique answer.

    Raises :class:`CheiralityError` if no candidate has more than half of the points in front
    of both cameras (mismatched pairs, wrong intrinsics, or a baseline too short for the
    noise), besides the errors of :func:`fit_essential`.
    """
    func = "relative_pose"
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=8)
    K1 = _intrinsics(K1, "K1", func)
    K2 = _intrinsics(K2, "K2", func)
    try:
        E = fit_essential(x1, x2, K1, K2)
    except DegenerateInput as exc:
        raise type(exc)(str(exc).replace("fit_essential:", f"{func}:", 1)) from None
    y1, y2 = normalized_coordinates(x1, K1), normalized_coordinates(x2, K2)
    counts = [cheirality_counts(R, t, y1, y2)[0] for R, t in decompose_essential(E)]
    best = int(np.argmax(counts))
    if 2 * counts[best] <= len(x1):
        raise CheiralityError(
            f"{func}: no relative pose puts more than half of the {len(x1)} points in front of "
            f"both cameras (best: {counts[best]}); check that the rows of x1 and x2 are the same "
            "points, that K1 and K2 are right and that the photos were taken from different places"
        )
    return decompose_essential(E)[best]
