"""Cameras that only rotate about their centre (notes 1.3-1.4 and 1.7, eq. 5-15 and 33).

Naming follows the contract's two-view convention: photo 1 and photo 2, points ``x2 ~ H @ x1``
and the relative rotation ``R`` with ``x2_cam = R @ x1_cam``. In the notes' letters, photo 1
is camera *a* and photo 2 camera *b*: eq. 9 reads ``x^b ~ R_Y(theta) x^a`` and eq. 33 (with
*a* = 2, *b* = 1) ``H = K_2 R K_1^-1``.

* :func:`estimate_pan_angle` - the single-axis angle of 1.4.1-1.4.2, solved with the unit-norm
  constraint ``sin^2 + cos^2 = 1`` enforced exactly (not the linear solution of the notes,
  which is kept as :func:`estimate_pan_angle_linear` for comparison), optionally refined on the
  symmetric transfer error.
* :func:`rotation_from_homography` - ``R`` from ``H`` and both ``K`` (eq. 33).
* :func:`focal_from_homography` - the focal length(s) of a rotating camera with square pixels,
  zero skew and a known principal point, from the constraint that ``K_2^-1 H K_1`` is a scaled
  rotation (Szeliski & Shum, "Creating full view panoramic image mosaics and environment
  maps", SIGGRAPH 1997, section 3.1; Hartley & Zisserman, 2nd ed., 8.8 and 19.6).
"""

import numpy as np

from .errors import DegenerateInput, InvalidInput, NotEnoughData
from .linalg import nearest_rotation
from .validation import as_matrix, as_point_pairs


def rotation_about_y(theta):
    """The rotation ``R_Y(theta)`` of eq. 6 (the notes' sign: ``X' = cos X + sin Z``)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# --------------------------------------------------------------------------------------------
# Single-axis rotation (notes 1.4.1-1.4.2)


def _normalized_pairs(x1, x2, K, K2, func):
    """Checked copies of the two point sets, mapped through ``K^-1`` (and ``K2^-1``) if given."""
    x1, x2 = as_point_pairs(x1, x2, 2, 2, ("x1", "x2"), func=func, min_count=1)
    K2 = K if K2 is None else K2
    out = []
    for pts, Km, name in ((x1, K, "K"), (x2, K2, "K2" if K2 is not K else "K")):
        if Km is not None:
            Km = as_matrix(Km, (3, 3), name, func=func)
            if abs(np.linalg.det(Km)) < 1e-300:
                raise InvalidInput(f"{func}: {name} is singular; give the intrinsic matrix of the camera")
            h = np.hstack([pts, np.ones((len(pts), 1))]) @ np.linalg.inv(Km).T
            pts = h[:, :2] / h[:, 2:3]
        out.append(np.array(pts, dtype=np.float64, copy=True))
    return out[0], out[1]


def _pan_equations(x1, x2):
    """Rows of eq. 12-14 as ``A @ [s, c] + g = 0``: ``A (2N, 2)``, ``g (2N,)``.

    ``x1`` are the notes' ``(x^a, y^a)``, ``x2`` their ``(x^b, y^b)``, both normalised.
    """
    xa, ya = x1[:, 0], x1[:, 1]
    xb, yb = x2[:, 0], x2[:, 1]
    a, b, e = xb * xa + 1.0, xa - xb, np.zeros_like(xa)  # eq. 13, first equation
    c, d, f = xb * ya, ya, -yb  # eq. 13, second equation
    A = np.concatenate([np.stack([a, b], axis=1), np.stack([c, d], axis=1)])
    g = np.concatenate([e, f])
    return A, g


def _angle_cost(theta, M, bvec, gg):
    """``||A u + g||^2`` at ``u = (sin, cos)(theta)``, with ``M = A^T A``, ``bvec = A^T g``."""
    s, c = np.sin(theta), np.cos(theta)
    return M[0, 0] * s * s + 2.0 * M[0, 1] * s * c + M[1, 1] * c * c + 2.0 * (bvec[0] * s + bvec[1] * c) + gg


def _stationary_angles(M, bvec, gg):
    """All stationary angles ``(k,)`` and their costs ``(k,)`` of ``u^T M u + 2 b^T u`` on the
    unit circle ``u = (sin t, cos t)``.

    The Lagrange conditions ``(M - mu I) u = -b, u^T u = 1`` (the constrained problem the notes
    pose at the end of 1.4.2, solved as in their eq. 45-51) are the stationary points of the
    cost as a function of the angle. That cost is a trigonometric polynomial of degree 2:
    ``p cos 2t + q sin 2t + 2 b_s sin t + 2 b_c cos t + const`` with ``p = (M11 - M00) / 2``,
    ``q = M01``. Its derivative, multiplied by ``z^2`` with ``z = exp(i t)``, is the quartic
    ``(q + ip) z^4 + (b_s + i b_c) z^3 + (b_s - i b_c) z + (q - ip)``; its roots on the unit
    circle are all the stationary points, so comparing the cost at the (at most four) root
    angles gives the global minimum exactly, with no starting guess and no special "hard case".
    """
    p, q = 0.5 * (M[1, 1] - M[0, 0]), M[0, 1]
    bs, bc = bvec
    coeffs = np.array([q + 1j * p, bs + 1j * bc, 0.0, bs - 1j * bc, q - 1j * p])
    scale = np.abs(coeffs).max()
    if scale == 0.0:
        return np.array([0.0]), np.array([gg])  # cost constant: every angle is a minimiser
    roots = np.roots(coeffs / scale)
    candidates = np.angle(roots) if roots.size else np.array([0.0])
    # Polish each root with Newton steps on the derivative (np.roots loses a few digits).
    for _ in range(3):
        s, c = np.sin(candidates), np.cos(candidates)
        s2, c2 = np.sin(2.0 * candidates), np.cos(2.0 * candidates)
        d1 = -2.0 * p * s2 + 2.0 * q * c2 + 2.0 * (bs * c - bc * s)  # d cost / d theta
        d2 = -4.0 * p * c2 - 4.0 * q * s2 - 2.0 * (bs * s + bc * c)  # d^2 cost / d theta^2
        step = np.where(np.abs(d2) > 1e-300, d1 / np.where(d2 == 0, 1.0, d2), 0.0)
        candidates = candidates - np.clip(step, -0.1, 0.1)
    return candidates, _angle_cost(candidates, M, bvec, gg)


def _wrap(theta):
    return float((theta + np.pi) % (2.0 * np.pi) - np.pi)


def _points_in_front(theta, x1, x2):
    """Fraction of pairs in front of both cameras: positive depth ratios ``cos - sin x^a``
    (depth 2 / depth 1, from eq. 9) and ``sin x^b + cos`` (depth 1 / depth 2, eq. 11)."""
    s, c = np.sin(theta), np.cos(theta)
    return np.mean((c - s * x1[:, 0] > 0) & (s * x2[:, 0] + c > 0))


def _transfer_residuals(theta, x1, x2):
    """Symmetric transfer residuals (4N,) of eq. 11 and its inverse, and their d/dtheta."""
    s, c = np.sin(theta), np.cos(theta)
    xa, ya = x1[:, 0], x1[:, 1]
    xb, yb = x2[:, 0], x2[:, 1]
    den_a = s * xb + c  # photo 2 -> photo 1 (eq. 11)
    pxa, pya = (c * xb - s) / den_a, yb / den_a
    den_b = c - s * xa  # photo 1 -> photo 2 (eq. 9)
    pxb, pyb = (c * xa + s) / den_b, ya / den_b
    r = np.concatenate([pxa - xa, pya - ya, pxb - xb, pyb - yb])
    # d/dtheta: d pxa = -(1 + pxa^2), d pya = -pya pxa, d pxb = 1 + pxb^2, d pyb = pxb pyb
    dr = np.concatenate([-(1.0 + pxa**2), -pya * pxa, 1.0 + pxb**2, pxb * pyb])
    return r, dr


def estimate_pan_angle_linear(x1, x2, K=None, *, K2=None):
    """The notes' linear estimate of 1.4.2: ``s`` and ``c`` solved as independent unknowns.

    Returns ``atan2(s, c)``. Kept as the reference the constrained :func:`estimate_pan_angle`
    is compared with; it ignores ``s^2 + c^2 = 1`` and breaks down when that matters: with all
    points on the horizon row ``y = 0`` the inhomogeneous terms ``f_i`` vanish, the exact system
    has rank 1 (raises :class:`DegenerateInput`) and with noise its solution is a tiny vector of
    random sign (errors of 180 degrees).
    """
    func = "estimate_pan_angle_linear"
    x1, x2 = _normalized_pairs(x1, x2, K, K2, func)
    A, g = _pan_equations(x1, x2)
    M, bvec = A.T @ A, A.T @ g
    if np.linalg.cond(M) > 1e12:
        raise DegenerateInput(f"{func}: the linear system is singular; use estimate_pan_angle")
    s, c = -np.linalg.solve(M, bvec)
    return float(np.arctan2(s, c))


def estimate_pan_angle(x1, x2, K=None, *, K2=None, refine=False, iterations=20):
    """Angle ``theta`` (radians) of a camera turned about its own y axis between two photos.

    ``x1, x2 (N, 2)`` are matching points, ``N >= 1``; photo 2 is photo 1's camera rotated so
    that ``x2_cam = R_Y(theta) @ x1_cam`` with ``R_Y`` of eq. 6 (:func:`rotation_about_y`). In
    the contract's camera frame (y down) a positive ``theta`` turns the view direction towards
    the camera's -x, i.e. to the left of the image. Points are normalised coordinates unless
    ``K`` is given (then they are pixels, normalised with ``K^-1``; ``K2`` for photo 2 if its
    intrinsics differ).

    Method (notes 1.4.1-1.4.2): each pair gives the two equations of eq. 12, linear in
    ``s = sin theta`` and ``c = cos theta`` (eq. 13-14). We minimise their sum of squares *on the
    circle* ``s^2 + c^2 = 1``, the constrained problem the notes state but do not solve,
    exactly (see :func:`_stationary_angles`): of the stationary points on the circle, the one of
    least cost among those that put the most points in front of both cameras (positive
    denominators in eq. 11) - the cost alone barely tells ``theta`` from ``theta + pi`` when
    the points lie near the row ``y = 0``.

    ``refine=True`` then runs Gauss-Newton on the symmetric transfer error (the distances
    between each point and the transfer of its partner by eq. 11 and its inverse), the
    geometric error the algebraic cost of eq. 14 only approximates. With ``K`` the residuals
    are in normalised units, i.e. pixels divided by the focal length.

    Raises :class:`NotEnoughData` without points and :class:`InvalidInput` for NaN/inf.
    """
    func = "estimate_pan_angle"
    x1, x2 = _normalized_pairs(x1, x2, K, K2, func)
    if len(x1) < 1:  # pragma: no cover - as_point_pairs already refuses it
        raise NotEnoughData(f"{func} needs 1 point pair, got 0")
    A, g = _pan_equations(x1, x2)
    M, bvec, gg = A.T @ A, A.T @ g, float(g @ g)
    candidates, costs = _stationary_angles(M, bvec, gg)
    # Cheirality first: with the points near the horizon row the cost barely tells theta from
    # theta + pi (e_i = 0 and f_i ~ 0 make it nearly pi-periodic), and noise decides. The true
    # angle puts the points in front of both cameras (positive denominators in eq. 11).
    in_front = np.array([_points_in_front(t, x1, x2) for t in candidates])
    best = np.lexsort((costs, -in_front))[0]
    theta = candidates[best]
    if refine:
        for _ in range(iterations):
            r, dr = _transfer_residuals(theta, x1, x2)
            if not (np.isfinite(r).all() and np.isfinite(dr).all()):
                break
            step = -(dr @ r) / (dr @ dr)
            theta_new = theta + step
            r_new, _ = _transfer_residuals(theta_new, x1, x2)
            if not np.isfinite(r_new).all() or r_new @ r_new > r @ r:
                break  # Gauss-Newton overshoots only far from the minimum; keep the last good one
            theta = theta_new
            if abs(step) < 1e-15:
                break
    return _wrap(theta)


# --------------------------------------------------------------------------------------------
# General rotation from a homography (notes 1.7, eq. 33)


def rotation_from_homography(H, K1, K2=None):
    """Relative rotation ``R`` (``x2_cam = R @ x1_cam``) of a camera turned about its centre.

    ``H (3, 3)`` maps photo 1 to photo 2, ``x2 ~ H @ x1`` (``fit_homography(x1, x2)``), and
    ``H ~ K2 R K1^-1`` (eq. 33 with *a* = 2, *b* = 1; ``R = R_2 R_1^-1`` in world terms).
    ``K2`` defaults to ``K1``. ``K2^-1 H K1`` is scaled to determinant 1 (which also fixes the
    sign of ``H``) and projected to the nearest rotation (SVD), which absorbs noise in ``H``.
    """
    func = "rotation_from_homography"
    H = as_matrix(H, (3, 3), "H", func=func)
    K1 = as_matrix(K1, (3, 3), "K1", func=func)
    K2 = K1 if K2 is None else as_matrix(K2, (3, 3), "K2", func=func)
    for name, Km in (("K1", K1), ("K2", K2)):
        if abs(np.linalg.det(Km)) < 1e-300:
            raise InvalidInput(f"{func}: {name} is singular; give the intrinsic matrix of the camera")
    A = np.linalg.solve(K2, H @ K1)
    det = np.linalg.det(A)
    if not np.isfinite(det) or abs(det) < 1e-300 * max(1.0, np.abs(A).max() ** 3):
        raise DegenerateInput(f"{func}: H is singular, so it is not the homography of a rotating camera")
    return nearest_rotation(A / np.cbrt(det))


def _centred_homography(H, pp1, pp2):
    """``T2 H T1^-1`` with ``T`` moving the principal point to the origin, scaled to det 1."""
    T1 = np.array([[1.0, 0.0, -pp1[0]], [0.0, 1.0, -pp1[1]], [0.0, 0.0, 1.0]])
    T2 = np.array([[1.0, 0.0, -pp2[0]], [0.0, 1.0, -pp2[1]], [0.0, 0.0, 1.0]])
    Hc = T2 @ H @ np.linalg.inv(T1)
    det = np.linalg.det(Hc)
    if not np.isfinite(det) or abs(det) < 1e-300:
        raise DegenerateInput("focal_from_homography: H is singular, so it is not the homography of a rotating camera")
    return Hc / np.cbrt(det)


def _focal_equations(Hc):
    """Linear equations ``a phi + b = 0`` in ``phi1 = f1^2`` (rows) and ``phi2 = f2^2`` (columns).

    With ``V_k = diag(f_k, f_k, 1)`` and ``Hc ~ V2 R V1^-1``, ``R R^T = I`` gives
    ``Hc diag(f1^2, f1^2, 1) Hc^T ~ diag(f2^2, f2^2, 1)``: the rows ``h_i`` of ``Hc`` are
    orthogonal under the weight ``diag(phi1, phi1, 1)`` and rows 0 and 1 have equal weighted
    norms (Szeliski & Shum 1997, eq. 11-12, in which the last one is the ``m5^2 - m2^2`` formula).
    ``R^T R = I`` gives the same for the columns under ``diag(1, 1, phi2)``. Returns
    ``(a1, b1)`` for ``phi1`` and ``(a2, b2)`` for ``phi2``, each of length 4.
    """
    r, c = Hc, Hc.T  # rows of Hc; columns of Hc as rows of Hc.T
    pairs = ((0, 1), (0, 2), (1, 2))
    a1 = [r[i, 0] * r[j, 0] + r[i, 1] * r[j, 1] for i, j in pairs]
    a1 += [r[0, 0] ** 2 + r[0, 1] ** 2 - r[1, 0] ** 2 - r[1, 1] ** 2]
    b1 = [r[i, 2] * r[j, 2] for i, j in pairs] + [r[0, 2] ** 2 - r[1, 2] ** 2]
    a2 = [c[i, 2] * c[j, 2] for i, j in pairs] + [c[0, 2] ** 2 - c[1, 2] ** 2]
    b2 = [c[i, 0] * c[j, 0] + c[i, 1] * c[j, 1] for i, j in pairs]
    b2 += [c[0, 0] ** 2 + c[0, 1] ** 2 - c[1, 0] ** 2 - c[1, 1] ** 2]
    return (np.array(a1), np.array(b1)), (np.array(a2), np.array(b2))


def viewing_angle_from_homography(H, principal_point=(0.0, 0.0), principal_point2=None):
    """Approximate angle (degrees) between the two viewing directions, without knowing ``f``.

    For ``Hc = V R V^-1`` (equal focal lengths) the products ``Hc[0,2] Hc[2,0]`` and
    ``Hc[1,2] Hc[2,1]`` do not depend on ``f``: ``-(R02 R20 + R12 R21)`` is ``sin^2`` of the pan
    or tilt angle for a rotation about one axis. A roll about the viewing direction gives 0.
    Used to refuse homographies that leave the focal length unobservable.
    """
    pp2 = principal_point if principal_point2 is None else principal_point2
    Hc = _centred_homography(np.asarray(H, dtype=np.float64), principal_point, pp2)
    tilt_sq = -(Hc[0, 2] * Hc[2, 0] + Hc[1, 2] * Hc[2, 1])
    return float(np.degrees(np.arcsin(np.sqrt(np.clip(tilt_sq, 0.0, 1.0))))) + 0.0  # no -0


def _solve_phi(a, b):
    """Least squares ``phi = -sum(a b) / sum(a^2)`` of the equations ``a phi + b = 0``."""
    denom = a @ a
    return -(a @ b) / denom if denom > 0 else np.nan


def focal_from_homography(H, principal_point=(0.0, 0.0), *, principal_point2=None, same_focal=True, min_angle_deg=1.0):
    """Focal length in pixels of a camera that rotated about its centre between two photos.

    ``H (3, 3)`` maps photo 1 to photo 2 (``x2 ~ H @ x1``). Assumes square pixels, zero skew
    and known principal points (the image centre, say; ``principal_point2`` for photo 2 if it
    differs), so ``K_k = [[f_k, 0, cx], [0, f_k, cy], [0, 0, 1]]``.

    Method: with the principal points moved to the origin, ``Hc ~ V2 R V1^-1``,
    ``V = diag(f, f, 1)``; orthogonality and equal norms of the rows of ``R`` (rows of ``Hc``
    weighted by ``diag(f1^2, f1^2, 1)``) and of its columns (columns of ``Hc`` weighted by
    ``diag(1, 1, f2^2)``) give eight equations linear in ``f1^2`` and ``f2^2`` - the constraints
    behind Szeliski & Shum's closed forms (SIGGRAPH 1997, 3.1), see :func:`_focal_equations`.
    ``same_focal=True`` (default) solves all eight for one ``f^2`` in least squares and returns
    ``f``; ``same_focal=False`` solves the row equations for ``f1`` and the column equations for
    ``f2`` and returns ``(f1, f2)``. The problem is rescaled to ``f ~ 1`` and solved twice so the
    equations are balanced; exact for an exact ``H``.

    Raises :class:`DegenerateInput` if the viewing directions differ by less than
    ``min_angle_deg`` (identity or pure roll: ``f`` is then unobservable; see
    :func:`viewing_angle_from_homography`), or if ``H`` is not the homography of a rotating
    camera with such ``K`` (no positive ``f^2`` solves the equations).
    """
    func = "focal_from_homography"
    H = as_matrix(H, (3, 3), "H", func=func)
    pp1 = as_matrix(np.ravel(principal_point), (2,), "principal_point", func=func)
    pp2 = pp1
    if principal_point2 is not None:
        pp2 = as_matrix(np.ravel(principal_point2), (2,), "principal_point2", func=func)
    angle = viewing_angle_from_homography(H, pp1, pp2)
    if angle < min_angle_deg:
        raise DegenerateInput(
            f"{func}: the viewing directions of the two photos differ by only {angle:.3g} degrees, so the "
            "focal length is not observable; rotate the camera more between photos (pan or tilt, not only roll)"
        )
    Hc = _centred_homography(H, pp1, pp2)
    # Starting scale: for Hc ~ V2 R V1^-1, (h02^2 + h12^2) / (h20^2 + h21^2) = (f1 f2)^2 exactly,
    # because column 3 and row 3 of a rotation have equal norms.
    ratio = (Hc[0, 2] ** 2 + Hc[1, 2] ** 2) / max(Hc[2, 0] ** 2 + Hc[2, 1] ** 2, 1e-300)
    scale1 = scale2 = float(ratio**0.25) if np.isfinite(ratio) and ratio > 0 else 1.0
    for _ in range(2):
        # Conjugate by diag(1/s, 1/s, 1) so the unknown focal lengths are ~1: balanced equations.
        S1, S2 = np.diag([scale1, scale1, 1.0]), np.diag([1.0 / scale2, 1.0 / scale2, 1.0])
        Hs = S2 @ Hc @ S1
        Hs = Hs / np.cbrt(np.linalg.det(Hs))
        (a1, b1), (a2, b2) = _focal_equations(Hs)
        if same_focal:
            # Rows give phi1 (focal of photo 1 / scale1), columns phi2 (/ scale2); equal scales.
            phi = _solve_phi(np.concatenate([a1, a2]), np.concatenate([b1, b2]))
            phi1 = phi2 = phi
        else:
            phi1, phi2 = _solve_phi(a1, b1), _solve_phi(a2, b2)
        if not (np.isfinite(phi1) and np.isfinite(phi2)) or phi1 <= 0 or phi2 <= 0:
            raise DegenerateInput(
                f"{func}: H is not the homography of a camera rotating about its centre with square "
                "pixels and the given principal point; check the point pairs and the principal point"
            )
        scale1, scale2 = scale1 * np.sqrt(phi1), scale2 * np.sqrt(phi2)
        if same_focal:
            scale2 = scale1
    if same_focal:
        return float(scale1)
    return float(scale1), float(scale2)


def rotation_and_focal_from_homography(H, principal_point=(0.0, 0.0), **options):
    """``(R, f)`` of a rotating camera with one unknown focal length: :func:`focal_from_homography`,
    then :func:`rotation_from_homography` with ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]``.

    ``options`` are those of :func:`focal_from_homography` (``same_focal=False`` returns
    ``(R, f1, f2)``).
    """
    result = focal_from_homography(H, principal_point, **options)
    pp1 = np.ravel(principal_point)
    pp2 = pp1 if options.get("principal_point2") is None else np.ravel(options["principal_point2"])
    f1, f2 = (result, result) if np.ndim(result) == 0 else result
    K1 = np.array([[f1, 0.0, pp1[0]], [0.0, f1, pp1[1]], [0.0, 0.0, 1.0]])
    K2 = np.array([[f2, 0.0, pp2[0]], [0.0, f2, pp2[1]], [0.0, 0.0, 1.0]])
    R = rotation_from_homography(H, K1, K2)
    return (R, result) if np.ndim(result) == 0 else (R, f1, f2)
