"""Calibrated resection (PnP): the pose of a camera with known ``K`` from 3D-2D matches.

Pose convention (the contract's): ``x_cam = R @ X + t``, the camera looks along +z, pixels
``x ~ K @ x_cam``. The uncalibrated DLT of notes 2.2 is :func:`~.resect.resect`; with ``K``
known the pose has only 6 degrees of freedom and three points suffice (the notes stop at the
DLT; the methods here are the standard ones beyond them):

* :func:`p3p_batch` / :func:`p3p`: Lambda Twist (Persson & Nordberg, "Lambda Twist: an
  accurate fast robust perspective three point (P3P) solver", ECCV 2018): the three distance
  equations ``|l_i y_i - l_j y_j|^2 = |X_i - X_j|^2`` in the depths ``l`` of the unit rays
  ``y`` are two conics; one root of a cubic makes a degenerate member of their pencil, which
  factors into two lines, each met with a conic by a quadratic: up to 4 poses, found without
  any iteration except a few Newton steps polishing the depths. Vectorised over samples.
* :func:`pnp_dlt`: the DLT of :func:`~.resect.resect` on normalised coordinates ``K^-1 x``,
  projected to the nearest rotation (>= 6 points, not coplanar): a starting pose from many
  points without RANSAC.
* :func:`refine_pose`: Levenberg-Marquardt on the reprojection error in pixels (Hartley &
  Zisserman 7.2, the maximum-likelihood pose under Gaussian pixel noise), with an analytic
  Jacobian, rotation updated as ``exp([w]x) R``.
"""

import numpy as np

from .errors import DegenerateInput, InvalidInput, NotEnoughData
from .linalg import homogeneous, nearest_rotation
from .resect import resect
from .so3 import rotation_from_vector
from .validation import as_matrix, as_points


def _check_K(K, func):
    K = as_matrix(K, (3, 3), "K", func=func)
    if abs(K[2, 2]) < 1e-300 or abs(K[0, 0] * K[1, 1]) < 1e-300 or K[2, 0] != 0 or K[2, 1] != 0:
        raise InvalidInput(
            f"{func}: K must be an intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    return K / K[2, 2]


def bearing_vectors(x, K):
    """Unit rays ``(N, 3)`` in the camera frame of pixels ``x (N, 2)``: ``K^-1 [x; 1]`` normalised."""
    y = np.linalg.solve(K, homogeneous(np.asarray(x, dtype=np.float64)).T).T
    return y / np.linalg.norm(y, axis=1, keepdims=True)


def _eig3x3_known0(M):
    """For symmetric ``M (B, 3, 3)`` of rank 2: the two non-zero eigenvalues ``sig1, sig2``
    (``|sig1| >= |sig2|``) and their unit eigenvectors ``e1, e2 (B, 3)`` (Lambda Twist, Alg. 1;
    the characteristic polynomial is ``s^3 + p1 s^2 + p0 s`` since ``det M = 0``)."""
    m00, m01, m02 = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    m11, m12, m22 = M[:, 1, 1], M[:, 1, 2], M[:, 2, 2]
    p1 = -(m00 + m11 + m22)
    p0 = -m01**2 - m02**2 - m12**2 + m00 * (m11 + m22) + m11 * m22
    disc = np.sqrt(np.maximum(p1 * p1 / 4.0 - p0, 0.0))
    s1, s2 = -p1 / 2.0 + disc, -p1 / 2.0 - disc
    swap = np.abs(s1) < np.abs(s2)
    sig1, sig2 = np.where(swap, s2, s1), np.where(swap, s1, s2)

    def vector(sig):
        # the eigenvector as (a1, a2, 1): from the first two rows of (M - sig I) v = 0
        c = sig * sig + m00 * m11 - sig * (m00 + m11) - m01**2
        with np.errstate(divide="ignore", invalid="ignore"):
            a1 = (sig * m02 + m01 * m12 - m02 * m11) / c
            a2 = (sig * m12 + m01 * m02 - m00 * m12) / c
        n = 1.0 / np.sqrt(1.0 + a1 * a1 + a2 * a2)
        return np.stack([a1 * n, a2 * n, n], axis=1)

    return sig1, sig2, vector(sig1), vector(sig2)


def _largest_cubic_root(c2, c1, c0):
    """A real root of ``g^3 + c2 g^2 + c1 g + c0`` (Cardano with one real root, else the largest of
    three by the trigonometric form), polished by two Newton steps; vectorised."""
    a = c1 - c2 * c2 / 3.0
    b = (2.0 * c2**3 - 9.0 * c2 * c1) / 27.0 + c0
    d = b * b / 4.0 + a**3 / 27.0
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.maximum(d, 0.0))
        one = np.cbrt(-0.5 * b + sq) + np.cbrt(-0.5 * b - sq) - c2 / 3.0
        arg = np.clip(3.0 * b / (2.0 * a) * np.sqrt(np.maximum(-3.0 / a, 0.0)), -1.0, 1.0)
        three = 2.0 * np.sqrt(np.maximum(-a / 3.0, 0.0)) * np.cos(np.arccos(arg) / 3.0) - c2 / 3.0
    g = np.where(d > 0, one, three)
    for _ in range(2):
        f = ((g + c2) * g + c1) * g + c0
        df = (3.0 * g + 2.0 * c2) * g + c1
        g = np.where(df != 0, g - f / np.where(df != 0, df, 1.0), g)
    return g


def _refine_depths(l1, l2, l3, a12, a13, a23, b12, b13, b23, steps=5):
    """Newton steps on the three distance equations in the depths (closed-form 3 x 3 inverse)."""
    for _ in range(steps):
        r1 = l1 * l1 - 2.0 * l1 * l2 * b12 + l2 * l2 - a12
        r2 = l1 * l1 - 2.0 * l1 * l3 * b13 + l3 * l3 - a13
        r3 = l2 * l2 - 2.0 * l2 * l3 * b23 + l3 * l3 - a23
        x11, x12 = l1 - l2 * b12, l2 - l1 * b12
        x21, x23 = l1 - l3 * b13, l3 - l1 * b13
        x32, x33 = l2 - l3 * b23, l3 - l2 * b23
        det = x11 * x23 * x32 + x12 * x21 * x33
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.where(det != 0, 0.5 / det, 0.0)
        l1 = l1 + (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h
        l2 = l2 + (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h
        l3 = l3 + (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h
    return l1, l2, l3


def p3p_batch(X, y):
    """Poses from ``B`` samples of 3 world points ``X (B, 3, 3)`` and unit rays ``y (B, 3, 3)``.

    Returns ``(R (K, 3, 3), t (K, 3), owner (K,))``: up to 4 poses per sample with every point
    at positive depth, ``l_i y_i = R X_i + t``. Samples with collinear world points (no unique
    pose) or without a real solution contribute none.
    """
    B = X.shape[0]
    d12, d13, d23 = X[:, 0] - X[:, 1], X[:, 0] - X[:, 2], X[:, 1] - X[:, 2]
    a12, a13, a23 = (d12 * d12).sum(1), (d13 * d13).sum(1), (d23 * d23).sum(1)
    b12 = (y[:, 0] * y[:, 1]).sum(1)
    b13 = (y[:, 0] * y[:, 2]).sum(1)
    b23 = (y[:, 1] * y[:, 2]).sum(1)
    z = np.zeros(B)
    # the two conics as symmetric matrices in (l1, l2, l3) (Lambda Twist eq. 5-6)
    D1 = np.stack([np.stack([a23, -a23 * b12, z], 1), np.stack([-a23 * b12, a23 - a12, a12 * b23], 1),
                   np.stack([z, a12 * b23, -a12], 1)], 1)
    D2 = np.stack([np.stack([a23, z, -a23 * b13], 1), np.stack([z, -a13, a13 * b23], 1),
                   np.stack([-a23 * b13, a13 * b23, a23 - a13], 1)], 1)

    def adjugate_columns(D):
        c0, c1, c2 = D[:, :, 0], D[:, :, 1], D[:, :, 2]
        return np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=2)

    DX1, DX2 = adjugate_columns(D1), adjugate_columns(D2)
    c3 = (D2[:, :, 0] * DX2[:, :, 0]).sum(1)  # det D2
    c2 = (D1 * DX2).sum((1, 2))
    c1 = (D2 * DX1).sum((1, 2))
    c0 = (D1[:, :, 0] * DX1[:, :, 0]).sum(1)  # det D1
    ok = np.abs(c3) > 1e-300
    c3s = np.where(ok, c3, 1.0)
    gamma = _largest_cubic_root(c2 / c3s, c1 / c3s, c0 / c3s)
    D0 = D1 + gamma[:, None, None] * D2  # degenerate conic: a pair of lines
    sig1, sig2, e1, e2 = _eig3x3_known0(D0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -sig2 / sig1
    ok &= np.isfinite(ratio) & (ratio >= 0)
    s_abs = np.sqrt(np.where(ok, ratio, 0.0))

    lambdas, valid = [], []
    for sign in (1.0, -1.0):
        s = sign * s_abs
        u1, u2, u3 = e1[:, 0] - s * e2[:, 0], e1[:, 1] - s * e2[:, 1], e1[:, 2] - s * e2[:, 2]
        switch = np.abs(u1) < np.abs(u2)
        with np.errstate(divide="ignore", invalid="ignore"):
            # line through the origin: u . l = 0, solved for whichever of l1, l2 has the larger weight
            w0 = np.where(switch, -u1 / u2, -u2 / u1)
            w1 = np.where(switch, -u3 / u2, -u3 / u1)
        # quadratic in tau (= l3/l1 when switched, l3/l2 otherwise) from meeting the line with a conic
        qa = np.where(switch, -a13 * w1**2 + 2 * a13 * b23 * w1 - a13 + a23,
                      (a13 - a12) * w1**2 + 2.0 * a12 * b13 * w1 - a12)
        qb = np.where(switch, 2 * a13 * b23 * w0 - 2 * a23 * b13 - 2 * a13 * w0 * w1,
                      -2.0 * a13 * b12 * w1 + 2.0 * a12 * b13 * w0 - 2.0 * w0 * w1 * (a12 - a13))
        qc = np.where(switch, -a13 * w0**2 + a23, (a13 - a12) * w0**2 - 2.0 * a13 * b12 * w0 + a13)
        disc = qb * qb - 4.0 * qa * qc
        sq = np.sqrt(np.maximum(disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            tau1 = np.where(qb > 0, 2.0 * qc / (-qb - sq), 2.0 * qc / (-qb + sq))
            tau2 = qc / (qa * tau1)
        for tau in (tau1, tau2):
            with np.errstate(divide="ignore", invalid="ignore"):
                base = np.where(switch, a13 / (tau * (tau - 2.0 * b13) + 1.0), a23 / (tau * (tau - 2.0 * b23) + 1.0))
                lb = np.sqrt(base)
                l3 = tau * lb
                lo = w0 * lb + w1 * l3  # the depth eliminated by the line
            l1 = np.where(switch, lb, lo)
            l2 = np.where(switch, lo, lb)
            good = ok & (disc >= -1e-12) & (tau > 0) & (base > 0) & (l1 > 0) & (l2 > 0) & np.isfinite(l1 + l2 + l3)
            lambdas.append(np.stack([l1, l2, l3], 1))
            valid.append(good)
    lam = np.stack(lambdas, 1)  # (B, 4, 3)
    valid = np.stack(valid, 1)  # (B, 4)
    which, k = np.nonzero(valid)
    if which.size == 0:
        return np.empty((0, 3, 3)), np.empty((0, 3)), np.empty(0, dtype=np.intp)
    l1, l2, l3 = _refine_depths(lam[which, k, 0], lam[which, k, 1], lam[which, k, 2],
                                a12[which], a13[which], a23[which], b12[which], b13[which], b23[which])
    yw, Xw = y[which], X[which]
    v1 = l1[:, None] * yw[:, 0] - l2[:, None] * yw[:, 1]
    v2 = l1[:, None] * yw[:, 0] - l3[:, None] * yw[:, 2]
    YY = np.stack([v1, v2, np.cross(v1, v2)], axis=2)
    XX = np.stack([d12[which], d13[which], np.cross(d12[which], d13[which])], axis=2)
    det = np.linalg.det(XX)
    scale = (np.linalg.norm(XX, axis=1) ** 1).prod(axis=1)
    keep = (np.abs(det) > 1e-10 * scale) & np.isfinite(YY).all(axis=(1, 2))
    R = np.full((which.size, 3, 3), np.nan)
    if keep.any():
        R[keep] = YY[keep] @ np.linalg.inv(XX[keep])
    t = l1[:, None] * yw[:, 0] - np.einsum("kij,kj->ki", R, Xw[:, 0])
    # a rotation up to rounding (a sample with nearly collinear points gives a poor one)
    err = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max(axis=(1, 2))
    keep &= np.isfinite(err) & (err < 1e-4)
    return R[keep], t[keep], which[keep]


def p3p(X, x, K):
    """All poses ``[(R, t), ...]`` (0 to 4) of a camera ``K`` seeing world points ``X (3, 3)``
    at pixels ``x (3, 2)``, every point in front of the camera (Lambda Twist; see the module)."""
    func = "p3p"
    X = as_points(X, 3, "X", func=func)
    x = as_points(x, 2, "x", func=func)
    if len(X) != 3 or len(x) != 3:
        raise InvalidInput(f"{func} takes exactly 3 world points and 3 image points, got {len(X)} and {len(x)}")
    K = _check_K(K, func)
    R, t, _ = p3p_batch(X[None], bearing_vectors(x, K)[None])
    return [(R[i], t[i]) for i in range(len(R))]


def project_poses(R, t, X, K):
    """Pixels ``(M, N, 2)`` and depths ``(M, N)`` of points ``X (N, 3)`` under poses ``R (M, 3, 3)``,
    ``t (M, 3)`` and intrinsics ``K``; points at or behind the camera give NaN pixels."""
    Xc = np.swapaxes(R @ X.T, 1, 2) + t[:, None, :]  # batched matmul (faster than einsum)
    p = Xc @ K.T
    depth = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = p[..., :2] / np.where(depth > 0, depth, np.nan)[..., None]
    return uv, depth


def pose_residuals_squared(R, t, X, x, K):
    """Squared reprojection errors ``(M, N)`` in pixels of poses ``R (M, 3, 3), t (M, 3)``;
    ``inf`` for points at or behind the camera (they cannot be inliers)."""
    uv, _ = project_poses(R, t, X, K)
    r2 = ((uv - x[None]) ** 2).sum(axis=2)
    return np.where(np.isfinite(r2), r2, np.inf)


def refine_pose(R, t, X, x, K, *, weights=None, iterations=10):
    """Levenberg-Marquardt on the reprojection error ``sum_i w_i |x_i - proj(R X_i + t)|^2``.

    ``X (N, 3)``, ``x (N, 2)`` pixels, ``weights (N,)`` (default 1; 0 drops a point). The update
    is ``R <- exp([w]x) R``, ``t <- t + dt``; the Jacobian of a pixel ``u = (K x_cam)_0 / z`` is
    ``(K_0 - u K_2) / z`` times ``[-[R X]x | I]``. Stops when a step no longer lowers the cost
    by a relative 1e-12 or after ``iterations`` steps. Returns ``(R, t)``; a point that would
    cross behind the camera blocks the step (damping is raised instead).
    """
    R = np.array(R, dtype=np.float64)
    t = np.array(t, dtype=np.float64)
    X = np.asarray(X, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=np.float64)
    X, x, w = X[w > 0], x[w > 0], w[w > 0]
    if len(X) < 3:
        return R, t

    def cost_of(R, t):
        Xc = X @ R.T + t
        z = Xc[:, 2]
        if (z <= 0).any():
            return np.inf, None
        p = Xc @ K.T
        r = p[:, :2] / z[:, None] - x
        return float((w * (r * r).sum(1)).sum()), (Xc, z, r)

    cost, state = cost_of(R, t)
    if not np.isfinite(cost):
        return R, t
    mu = 1e-4
    for _ in range(iterations):
        Xc, z, r = state
        uv = r + x
        # d(u, v)/d x_cam: (K[0 or 1] - (u or v) K[2]) / z ; K[2] = (0, 0, 1)
        Ju = (K[0][None, :] - uv[:, :1] * K[2][None, :]) / z[:, None]
        Jv = (K[1][None, :] - uv[:, 1:] * K[2][None, :]) / z[:, None]
        RX = Xc - t  # R @ X
        # d x_cam / d w = -[R X]x, d x_cam / d t = I; a row J times -[RX]x is RX x J
        J = np.concatenate([np.concatenate([np.cross(RX, Ju), Ju], axis=1),
                            np.concatenate([np.cross(RX, Jv), Jv], axis=1)], axis=0)  # (2N, 6)
        res = np.concatenate([r[:, 0], r[:, 1]])
        ww = np.concatenate([w, w])
        JtW = J.T * ww
        A = JtW @ J
        g = JtW @ res
        improved = False
        for _ in range(10):
            try:
                step = -np.linalg.solve(A + mu * np.diag(np.diag(A) + 1e-12), g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            R_new = rotation_from_vector(step[:3]) @ R
            t_new = t + step[3:]
            new_cost, new_state = cost_of(R_new, t_new)
            if new_cost < cost:
                rel = (cost - new_cost) / max(cost, 1e-300)
                R, t, cost, state = R_new, t_new, new_cost, new_state
                mu = max(mu / 10.0, 1e-10)
                improved = rel > 1e-12
                break
            mu *= 10.0
        if not improved:
            break
    return nearest_rotation(R), t


def pnp_dlt(X, x, K):
    """Pose ``(R, t)`` from ``N >= 6`` non-coplanar world points by the DLT on normalised points.

    :func:`~.resect.resect` on ``K^-1 x`` gives ``P ~ [R | t]`` (its sign already puts the
    points in front); the left block is scaled by the mean of its singular values and projected
    to the nearest rotation. Linear, so not optimal: follow with :func:`refine_pose`.
    """
    func = "pnp_dlt"
    X = as_points(X, 3, "X", func=func)
    x = as_points(x, 2, "x", func=func)
    K = _check_K(K, func)
    if len(X) != len(x):
        raise InvalidInput(f"{func}: X has {len(X)} points but x has {len(x)}; give one image point per world point")
    if len(X) < 6:
        raise NotEnoughData(f"{func} needs 6 points, got {len(X)}")
    y = np.linalg.solve(K, homogeneous(x).T).T
    try:
        P = resect(X, y[:, :2] / y[:, 2:])
    except DegenerateInput as exc:
        raise DegenerateInput(str(exc).replace("resect", func)) from None
    scale = np.linalg.svd(P[:, :3], compute_uv=False).mean()
    return nearest_rotation(P[:, :3] / scale), P[:, 3] / scale
