"""Reprojection residuals and their analytic Jacobians, vectorised over observations.

Used by :func:`solver.bundle.bundle_adjust` (notes 4.1, eq. 166-167: the residual of point i
in camera j is the observed pixel minus the projection). Two camera models:

* perspective (the contract's :class:`~solver.camera.Camera`): ``x_cam = R @ X + t``,
  normalised ``(x, y) = x_cam[:2] / x_cam[2]``, Brown-Conrady distortion (OpenCV order, see
  :mod:`solver.distortion`), then ``u = fx * xd + s * yd + cx``, ``v = fy * yd + cy``;
* parallel (affine) projection (notes 4.2, eq. 169): ``x = A @ [X; 1]`` with ``A`` 2 x 4.

Parametrisation of a perspective camera (its "camera-side" parameters, in this order):

* rotation: a local angle-axis update ``delta``, ``R <- exp([delta]x) @ R`` (so the Jacobian
  is taken at ``delta = 0``: ``d x_cam / d delta = -[R @ X]x``);
* translation ``t`` (3);
* intrinsics, any subset of :data:`INTRINSIC_NAMES` in that order: ``focal`` scales ``fx`` and
  keeps the aspect ``fy / fx`` and the skew ratio ``s / fx`` of the camera constant; ``cx``,
  ``cy``; ``k1``, ``k2``, ``p1``, ``p2``, ``k3``.

Residuals are ``projection - observed`` in pixels, shape ``(K, 2)``; Jacobians are
parameter-major ``(n, K, 2)`` so that every arithmetic step runs over contiguous rows.
"""

import numpy as np

#: Intrinsic parameters a perspective camera can refine, in their order in the parameter block.
INTRINSIC_NAMES = ("focal", "cx", "cy", "k1", "k2", "p1", "p2", "k3")

#: Columns of the per-camera intrinsics array ``(M, 8)``: same order as INTRINSIC_NAMES, with
#: ``focal`` standing for ``fx``.
INTRINSIC_COLUMNS = {name: i for i, name in enumerate(INTRINSIC_NAMES)}


def _gather_rotation(R, t, cam, X):
    """Per-observation rotation entries ``(9, K)`` and ``R @ X`` rows ``(3, K)`` plus ``t`` rows."""
    Rk = R.reshape(len(R), 9).T[:, cam]
    tk = t.T[:, cam]
    Xk = X.T
    RX = [Rk[3 * r] * Xk[0] + Rk[3 * r + 1] * Xk[1] + Rk[3 * r + 2] * Xk[2] for r in range(3)]
    return Rk, RX, tk


def perspective_residuals(R, t, intr, aspect, skew_ratio, cam, X, xy, distorted=True):
    """Residuals ``(K, 2)`` and camera-frame depths ``(K,)`` of perspective observations.

    Per camera: ``R (M, 3, 3)``, ``t (M, 3)``, ``intr (M, 8)`` (columns of
    :data:`INTRINSIC_NAMES`, ``focal`` = ``fx``), ``aspect (M,)`` = ``fy / fx``,
    ``skew_ratio (M,)`` = ``s / fx``. Per observation: camera index ``cam (K,)``, world point
    ``X (K, 3)``, observed pixels ``xy (K, 2)``. ``distorted=False`` skips the (all zero)
    distortion terms.
    """
    _, RX, tk = _gather_rotation(R, t, cam, X)
    depth = RX[2] + tk[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / depth
        x = (RX[0] + tk[0]) * inv_z
        y = (RX[1] + tk[1]) * inv_z
    ik = intr.T[:, cam]
    if distorted:
        xd, yd = _distort(x, y, ik)[:2]
    else:
        xd, yd = x, y
    fx = ik[0]
    out = np.empty((len(cam), 2))
    out[:, 0] = fx * (xd + skew_ratio[cam] * yd) + ik[1] - xy[:, 0]
    out[:, 1] = fx * aspect[cam] * yd + ik[2] - xy[:, 1]
    return out, depth


def _distort(x, y, ik):
    """Distorted normalised coordinates and the pieces their derivatives reuse (``ik (8, K)``)."""
    k1, k2, p1, p2, k3 = ik[3], ik[4], ik[5], ik[6], ik[7]
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
    yd = y * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
    return xd, yd, r2, radial, xx, yy, xy


def perspective_jacobians(R, t, intr, aspect, skew_ratio, cam, X, xy, refine, distorted=True):
    """Residuals and analytic Jacobians of perspective observations.

    Arguments as :func:`perspective_residuals`, plus ``refine``: the indices (into
    :data:`INTRINSIC_NAMES`) of the refined intrinsics, in increasing order.

    Returns ``(residuals (K, 2), depth (K,), J_camera (6 + len(refine), K, 2),
    J_point (3, K, 2))``: parameter-major, so that ``J.reshape(n, 2 K)`` is the transposed
    Jacobian with rows ``2 k`` (u) and ``2 k + 1`` (v) of observation k. ``J_camera`` rows
    are rotation update (3), translation (3), then the refined intrinsics in order.
    """
    K = len(cam)
    Rk, RX, tk = _gather_rotation(R, t, cam, X)
    depth = RX[2] + tk[2]
    inv_z = 1.0 / depth
    x = (RX[0] + tk[0]) * inv_z
    y = (RX[1] + tk[1]) * inv_z
    ik = intr.T[:, cam]
    fx = ik[0]
    fy = fx * aspect[cam]
    sr = skew_ratio[cam]
    s = fx * sr
    if distorted:
        xd, yd, r2, radial, xx, yy, xy_ = _distort(x, y, ik)
        k1, k2, p1, p2, k3 = ik[3], ik[4], ik[5], ik[6], ik[7]
        # d(xd, yd) / d(x, y): radial' = d radial / d r2, and d r2 = 2 x dx + 2 y dy.
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        dxd_dx = radial + 2.0 * xx * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        cross_term = 2.0 * xy_ * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        dyd_dy = radial + 2.0 * yy * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        # A = d(u, v) / d(x, y) = [[fx, s], [0, fy]] @ d(xd, yd) / d(x, y)
        a00 = fx * dxd_dx + s * cross_term
        a01 = fx * cross_term + s * dyd_dy
        a10 = fy * cross_term
        a11 = fy * dyd_dy
    else:
        xd, yd = x, y
        a00, a01, a10, a11 = fx, s, 0.0, fy
    residuals = np.empty((K, 2))
    residuals[:, 0] = fx * xd + s * yd + ik[1] - xy[:, 0]
    residuals[:, 1] = fy * yd + ik[2] - xy[:, 1]

    n_cam = 6 + len(refine)
    J_camera = np.empty((n_cam, K, 2))
    J_point = np.empty((3, K, 2))
    # B = d(u, v) / d x_cam = A @ [[1/z, 0, -x/z], [0, 1/z, -y/z]], row by row; the
    # translation Jacobian is B itself.
    Bu = (a00 * inv_z, a01 * inv_z, -(a00 * x + a01 * y) * inv_z)
    Bv = (a10 * inv_z, a11 * inv_z, -(a10 * x + a11 * y) * inv_z)
    for a, b in ((0, Bu), (1, Bv)):
        J_camera[3, :, a] = b[0]
        J_camera[4, :, a] = b[1]
        J_camera[5, :, a] = b[2]
        # d x_cam / d delta = -[R X]x, so b @ (-[RX]x) = RX x b (cross product).
        J_camera[0, :, a] = RX[1] * b[2] - RX[2] * b[1]
        J_camera[1, :, a] = RX[2] * b[0] - RX[0] * b[2]
        J_camera[2, :, a] = RX[0] * b[1] - RX[1] * b[0]
        # d x_cam / d X = R
        for j in range(3):
            J_point[j, :, a] = b[0] * Rk[j] + b[1] * Rk[3 + j] + b[2] * Rk[6 + j]

    row = 6
    for index in refine:
        name = INTRINSIC_NAMES[index]
        if name == "focal":
            J_camera[row, :, 0] = xd + sr * yd
            J_camera[row, :, 1] = aspect[cam] * yd
        elif name == "cx":
            J_camera[row, :, 0] = 1.0
            J_camera[row, :, 1] = 0.0
        elif name == "cy":
            J_camera[row, :, 0] = 0.0
            J_camera[row, :, 1] = 1.0
        else:
            xx, yy, xy_ = x * x, y * y, x * y
            r2 = xx + yy
            if name == "k1":
                gx, gy = x * r2, y * r2
            elif name == "k2":
                r4 = r2 * r2
                gx, gy = x * r4, y * r4
            elif name == "k3":
                r6 = r2 * r2 * r2
                gx, gy = x * r6, y * r6
            elif name == "p1":
                gx, gy = 2.0 * xy_, r2 + 2.0 * yy
            else:  # p2
                gx, gy = r2 + 2.0 * xx, 2.0 * xy_
            J_camera[row, :, 0] = fx * gx + s * gy
            J_camera[row, :, 1] = fy * gy
        row += 1
    return residuals, depth, J_camera, J_point


def affine_residuals(A, cam, X, xy):
    """Residuals ``(K, 2)`` of parallel-projection observations (eq. 169).

    ``A (M, 2, 4)`` per camera, ``cam (K,)``, ``X (K, 3)``, ``xy (K, 2)``.
    """
    Ak = A[cam]
    return np.einsum("kij,kj->ki", Ak[:, :, :3], X) + Ak[:, :, 3] - xy


def affine_jacobians(A, cam, X, xy):
    """Residuals, ``J_camera (8, K, 2)`` (row-major entries of ``A``), ``J_point (3, K, 2)``."""
    residuals = affine_residuals(A, cam, X, xy)
    K = len(X)
    J_camera = np.zeros((8, K, 2))
    J_camera[0:3, :, 0] = X.T
    J_camera[3, :, 0] = 1.0
    J_camera[4:7, :, 1] = X.T
    J_camera[7, :, 1] = 1.0
    J_point = np.transpose(A[cam][:, :, :3], (2, 0, 1)).copy()
    return residuals, J_camera, J_point
