"""Triangulation: 3D points from their marks in two or more photos with known cameras.

The linear method is the DLT of notes 2.1 (eq. 72-73): every visible mark ``(x, y)`` of a point
in a camera ``P`` gives the two rows ``x P_3 - P_1`` and ``y P_3 - P_2``, and the point is the
unit vector ``X`` minimising the sum of squares of all rows applied to ``X`` (5.2.2). Everything
is vectorised over points: the rows are summed into one symmetric 4 x 4 matrix ``B = A^T A``
per point and its smallest eigenvector is taken in closed form (below), so there is no Python
loop over points and no per-point LAPACK call.

Weighting and conditioning:

* every camera is scaled to ``||P[2, :3]|| = 1`` (the contract's normalisation), so the
  algebraic residual of a mark is its depth times its reprojection error in pixels: the
  weighting OpenCV's DLT has with well-scaled cameras, and the nearest a linear method comes
  to the reprojection error (measured: a slightly lower 3D error than weighting every mark's
  rows to unit norm, and than OpenCV). The result does not depend on the scale of each ``P``
  nor on a similarity change applied to all images alike; scaling one image more than
  another changes the weights, as it changes the reprojection error;
* the world frame is moved so the camera centres have centroid 0 and mean distance 1 from it
  (when every centre is finite), which makes the result invariant to world similarities and
  keeps geo-referenced coordinates (say 1e6 m) well conditioned.

Refinements (keyword ``refine``):

* ``"optimal"`` (two views): Lindstrom's ``niter2`` ("Triangulation made easy", CVPR 2010)
  moves both marks the least distance (in pixels) onto a pair of corresponding epipolar lines,
  then intersects the rays. It gives the minimiser of the two-view reprojection error, the
  same point as the polynomial method of Hartley & Zisserman 12.5, in closed form and vectorised.
* ``"iterative"`` (any number of views): a few vectorised Levenberg-Marquardt steps per point
  on the reprojection error in pixels over its visible views (Hartley & Zisserman 12.4), from
  the linear result.
"""

import numpy as np

from .errors import InvalidInput, NotEnoughData
from .fundamental import fundamental_from_cameras

REFINE_METHODS = ("none", "iterative", "optimal")


def _check_inputs(P, x, visible, func):
    """Checked ``(P, x0, x1, visible)``: the mark coordinates split into contiguous ``(M, N)``
    arrays (invisible marks set to 0) and ``visible (M, N)`` bool."""
    try:
        P = np.asarray(P, dtype=np.float64)
        x = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{func}: P and x must be numbers") from exc
    if P.ndim != 3 or P.shape[1:] != (3, 4):
        raise InvalidInput(f"{func}: P must have shape (M, 3, 4) (one camera matrix per photo), got {P.shape}")
    M = P.shape[0]
    if x.ndim != 3 or x.shape[0] != M or x.shape[2] != 2:
        raise InvalidInput(f"{func}: x must have shape (M, N, 2) = ({M}, N, 2) for the {M} cameras, got {x.shape}")
    if M < 2:
        raise NotEnoughData(f"{func} needs 2 cameras, got {M}")
    if not np.isfinite(P).all():
        raise InvalidInput(f"{func}: P contains NaN or infinite values")
    ranks = np.linalg.matrix_rank(P)
    if (ranks < 3).any():
        raise InvalidInput(f"{func}: P[{int(np.argmax(ranks < 3))}] has rank below 3; it is not a camera")
    x0, x1 = x[..., 0].copy(), x[..., 1].copy()
    finite = np.isfinite(x0) & np.isfinite(x1)
    all_finite = bool(finite.all())
    if not all_finite and (np.isinf(x0) | np.isinf(x1)).any():
        m, n = np.argwhere(np.isinf(x0) | np.isinf(x1))[0]
        raise InvalidInput(f"{func}: x[{m}, {n}] is infinite; remove or fix that mark")
    if visible is None:
        visible = finite  # NaN marks count as not visible
    else:
        visible = np.asarray(visible)
        if visible.shape != x.shape[:2]:
            raise InvalidInput(f"{func}: visible must have shape {x.shape[:2]}, got {visible.shape}")
        if visible.dtype != bool:
            raise InvalidInput(f"{func}: visible must be a boolean array, got dtype {visible.dtype}")
        if not all_finite:
            bad = visible & ~finite
            if bad.any():
                m, n = np.argwhere(bad)[0]
                raise InvalidInput(
                    f"{func}: x[{m}, {n}] is NaN but marked visible; fix the mark or set visible[{m}, {n}] = False"
                )
    if not visible.all():
        x0[~visible] = 0.0
        x1[~visible] = 0.0
    return P, x0, x1, visible


def world_normalization(P):
    """Similarity ``S (4, 4)`` putting the camera centres' centroid at 0, mean distance 1.

    Identity if a centre is at infinity (affine or canonical projective cameras) or all
    centres coincide. Cameras in the new frame are ``P @ inv(S)``.
    """
    _, _, vt = np.linalg.svd(P, full_matrices=True)
    C = vt[:, -1, :]  # (M, 4) homogeneous centres
    w = C[:, 3]
    if (np.abs(w) <= 1e-9 * np.linalg.norm(C, axis=1)).any():
        return np.eye(4)
    centres = C[:, :3] / w[:, None]
    centroid = centres.mean(axis=0)
    spread = np.linalg.norm(centres - centroid, axis=1).mean()
    if not spread > 1e-12 * max(1.0, np.abs(centroid).max()):
        return np.eye(4)
    S = np.eye(4)
    S[:3, :3] /= spread
    S[:3, 3] = -centroid / spread
    return S


def camera_row_scales(P):
    """Per camera the factor that scales it to ``||P[2, :3]|| = 1`` (``|P[2, 3]| = 1`` for a
    parallel camera, whose third row is ``(0, 0, 0, p)``)."""
    n3 = np.linalg.norm(P[:, 2, :3], axis=1)
    parallel = n3 <= 1e-12 * np.linalg.norm(P[:, 2], axis=1)
    return 1.0 / np.where(parallel, np.abs(P[:, 2, 3]), n3)


def _normal_matrices(P, x0, x1, visible):
    """Per-point ``B (4, 4, N)``: the sum of ``r r^T`` over the rows ``r`` of eq. 73 of every
    visible mark, each camera scaled to ``||P[2, :3]|| = 1``.

    For one camera with rows ``p0, p1, p2`` a mark ``(x, y)`` contributes
    ``(x p2 - p0)(x p2 - p0)^T + (y p2 - p1)(y p2 - p1)^T
    = alpha + beta x + gamma y + delta (x^2 + y^2)`` with four constant 4 x 4 matrices, so all
    points' ``B`` are one ``(16, 4M) @ (4M, N)`` product of per-camera constants and per-mark
    features ``(1, x, y, x^2 + y^2)`` (0 for invisible marks). The marks are first centred per
    camera, and ``P`` moved with them, which leaves every row unchanged, so that the expansion
    cancels no digits.
    """
    M, n = x0.shape
    coeffs = np.empty((16, 4 * M))
    features = np.empty((4 * M, n))
    P = P * camera_row_scales(P)[:, None, None]
    for m in range(M):
        vis = visible[m]
        count = max(int(vis.sum()), 1)
        cx, cy = x0[m].sum() / count, x1[m].sum() / count  # invisible marks are 0
        p0 = P[m, 0] - cx * P[m, 2]
        p1 = P[m, 1] - cy * P[m, 2]
        p2 = P[m, 2]
        alpha = np.outer(p0, p0) + np.outer(p1, p1)
        beta = -(np.outer(p2, p0) + np.outer(p0, p2))
        gamma = -(np.outer(p2, p1) + np.outer(p1, p2))
        delta = np.outer(p2, p2)
        coeffs[:, 4 * m : 4 * m + 4] = np.stack([alpha.ravel(), beta.ravel(), gamma.ravel(), delta.ravel()], axis=1)
        x = np.subtract(x0[m], cx, out=features[4 * m + 1])
        y = np.subtract(x1[m], cy, out=features[4 * m + 2])
        np.add(x * x, y * y, out=features[4 * m + 3])
        features[4 * m] = 1.0
        if not vis.all():
            features[4 * m : 4 * m + 4, ~vis] = 0.0
    return (coeffs @ features).reshape(4, 4, n)


def _adjugate4_sym(m):
    """Adjugate of symmetric 4 x 4 matrices ``m (4, 4, N)`` (Laplace expansion by 2 x 2 minors).

    Only the upper triangle is computed; the adjugate of a symmetric matrix is symmetric.
    """
    s0 = m[0, 0] * m[1, 1] - m[1, 0] * m[0, 1]
    s1 = m[0, 0] * m[1, 2] - m[1, 0] * m[0, 2]
    s2 = m[0, 0] * m[1, 3] - m[1, 0] * m[0, 3]
    s3 = m[0, 1] * m[1, 2] - m[1, 1] * m[0, 2]
    s4 = m[0, 1] * m[1, 3] - m[1, 1] * m[0, 3]
    s5 = m[0, 2] * m[1, 3] - m[1, 2] * m[0, 3]
    c5 = m[2, 2] * m[3, 3] - m[3, 2] * m[2, 3]
    c4 = m[2, 1] * m[3, 3] - m[3, 1] * m[2, 3]
    c3 = m[2, 1] * m[3, 2] - m[3, 1] * m[2, 2]
    c2 = m[2, 0] * m[3, 3] - m[3, 0] * m[2, 3]
    c1 = m[2, 0] * m[3, 2] - m[3, 0] * m[2, 2]
    adj = np.empty_like(m)
    adj[0, 0] = m[1, 1] * c5 - m[1, 2] * c4 + m[1, 3] * c3
    adj[0, 1] = -m[0, 1] * c5 + m[0, 2] * c4 - m[0, 3] * c3
    adj[0, 2] = m[3, 1] * s5 - m[3, 2] * s4 + m[3, 3] * s3
    adj[0, 3] = -m[2, 1] * s5 + m[2, 2] * s4 - m[2, 3] * s3
    adj[1, 1] = m[0, 0] * c5 - m[0, 2] * c2 + m[0, 3] * c1
    adj[1, 2] = -m[3, 0] * s5 + m[3, 2] * s2 - m[3, 3] * s1
    adj[1, 3] = m[2, 0] * s5 - m[2, 2] * s2 + m[2, 3] * s1
    adj[2, 2] = m[3, 0] * s4 - m[3, 1] * s2 + m[3, 3] * s0
    adj[2, 3] = -m[2, 0] * s4 + m[2, 1] * s2 - m[2, 3] * s0
    adj[3, 3] = m[2, 0] * s3 - m[2, 1] * s1 + m[2, 2] * s0
    for a in range(4):
        for b in range(a):
            adj[a, b] = adj[b, a]
    return adj


def smallest_eigenvectors(B, steps=2):
    """Unit eigenvectors ``(4, N)`` of the smallest eigenvalue of symmetric PSD ``B (4, 4, N)``.

    ``adj(B) = sum_i (prod_{j != i} lambda_j) v_i v_i^T`` is dominated by the smallest
    eigenvalue's ``v_1``, so its column with the largest diagonal entry (where ``|v_1|`` is
    largest, at least 1/2) is ``v_1`` up to a relative error ``lambda_1 / lambda_2``; each of
    ``steps`` further products with ``adj(B)`` (inverse iteration, as ``adj(B) ~ B^-1``)
    multiplies that error by ``lambda_1 / lambda_2`` again. Two steps bring even noisy,
    narrow-angle points to the eigenvector to rounding (checked against ``numpy.linalg.svd`` in
    the tests). Columns come back as zero where ``B`` has rank below 3 (the point is not
    determined: its rays lie on one line).
    """
    adj = _adjugate4_sym(B)
    best = adj[0, 0]
    v = adj[:, 0]  # (4, N): the column with the largest diagonal entry, chosen below
    for i in range(1, 4):  # elementwise argmax and gather: cheaper than argmax + fancy indexing
        better = adj[i, i] > best
        best = np.where(better, adj[i, i], best)
        v = np.where(better, adj[:, i], v)
    trace = B[0, 0] + B[1, 1] + B[2, 2] + B[3, 3]
    ok = best > 1e-14 * trace**3
    for _ in range(steps):
        v = v / np.where(ok, np.abs(v).max(axis=0), 1.0)
        v = np.stack([adj[i, 0] * v[0] + adj[i, 1] * v[1] + adj[i, 2] * v[2] + adj[i, 3] * v[3] for i in range(4)])
    norm = np.sqrt((v * v).sum(axis=0))
    return np.where(ok, v / np.where(ok, norm, 1.0), 0.0)


def _linear_homogeneous(P, x0, x1, visible):
    """Linear DLT in the conditioned world frame; homogeneous ``(4, N)`` in the caller's frame,
    zero columns for undetermined points."""
    S = world_normalization(P)
    S_inv = np.linalg.inv(S)
    X = smallest_eigenvectors(_normal_matrices(P @ S_inv, x0, x1, visible))
    # back to the caller's frame: S is a similarity, so X[:3] <- X[:3] / scale + centre * X[3]
    X[:3] = X[:3] * S_inv[0, 0] + S_inv[:3, 3, None] * X[3]
    if not visible.all():
        X[:, visible.sum(axis=0) < 2] = 0.0
    return X


def triangulate_homogeneous(P, x, visible=None):
    """Linear triangulation as :func:`triangulate`, returning homogeneous ``(N, 4)`` vectors.

    Unit vectors in the conditioned frame mapped back to the caller's (so not unit there);
    points at infinity have ``X[3] = 0``. Rows are zero where the point is not determined
    (fewer than two visible marks, or all its rays on one line).
    """
    P, x0, x1, visible = _check_inputs(P, x, visible, "triangulate_homogeneous")
    return _linear_homogeneous(P, x0, x1, visible).T


def _euclidean(X):
    """Homogeneous ``(4, N)`` -> Euclidean ``(N, 3)``; NaN for zero or infinitely far points."""
    w = X[3]
    ok = np.abs(w) > 1e-14 * np.sqrt((X * X).sum(axis=0))
    out = X[:3] / np.where(ok, w, 1.0)
    out[:, ~ok] = np.nan
    return out.T


def niter2(F, x1, x2):
    """Lindstrom's two-iteration optimal correction for ``x2^T F x1 = 0``.

    Returns ``(x1_hat, x2_hat)``, each ``(N, 2)``: the marks moved the least total squared
    distance onto corresponding epipolar lines (Lindstrom 2010, Listing 3, written for his
    ``x^T E x' = 0`` with ``x = x1``, ``x' = x2``, ``E = F^T``). Written out per component:
    small matrix products over many points are slower through BLAS on a busy machine.
    """
    u1, v1 = x1[:, 0], x1[:, 1]
    u2, v2 = x2[:, 0], x2[:, 1]
    f = F
    # n1 = S F^T x2 (gradient of x2^T F x1 w.r.t. x1), n2 = S F x1 (w.r.t. x2); c = x2^T F x1
    Fx1_0 = f[0, 0] * u1 + f[0, 1] * v1 + f[0, 2]
    Fx1_1 = f[1, 0] * u1 + f[1, 1] * v1 + f[1, 2]
    Fx1_2 = f[2, 0] * u1 + f[2, 1] * v1 + f[2, 2]
    n1a = f[0, 0] * u2 + f[1, 0] * v2 + f[2, 0]
    n1b = f[0, 1] * u2 + f[1, 1] * v2 + f[2, 1]
    n2a, n2b = Fx1_0, Fx1_1
    c = u2 * Fx1_0 + v2 * Fx1_1 + Fx1_2
    # Et = S E S^T with E = F^T: a = n1^T Et n2 = n2^T F[:2, :2] n1
    a = n2a * (f[0, 0] * n1a + f[0, 1] * n1b) + n2b * (f[1, 0] * n1a + f[1, 1] * n1b)
    b = 0.5 * (n1a * n1a + n1b * n1b + n2a * n2a + n2b * n2b)
    d = np.sqrt(np.maximum(b * b - a * c, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(b + d > 0, c / (b + d), 0.0)
    dx1a, dx1b = lam * n1a, lam * n1b
    dx2a, dx2b = lam * n2a, lam * n2b
    # n1 -= Et dx2 (Et = F[:2, :2]^T), n2 -= Et^T dx1
    n1a, n1b = n1a - (f[0, 0] * dx2a + f[1, 0] * dx2b), n1b - (f[0, 1] * dx2a + f[1, 1] * dx2b)
    n2a, n2b = n2a - (f[0, 0] * dx1a + f[0, 1] * dx1b), n2b - (f[1, 0] * dx1a + f[1, 1] * dx1b)
    denom = n1a * n1a + n1b * n1b + n2a * n2a + n2b * n2b
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(denom > 0, lam * 2.0 * d / denom, 0.0)
    return (
        np.stack([u1 - lam * n1a, v1 - lam * n1b], axis=1),
        np.stack([u2 - lam * n2a, v2 - lam * n2b], axis=1),
    )


def _solve_sym3(A, b):
    """Solve symmetric 3 x 3 systems ``A (3, 3, N) y = b (3, N)`` by the adjugate (Cramer)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c02 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        y = (
            np.stack(
                [
                    c00 * b[0] + c01 * b[1] + c02 * b[2],
                    c01 * b[0] + c11 * b[1] + c12 * b[2],
                    c02 * b[0] + c12 * b[1] + c22 * b[2],
                ]
            )
            / det
        )
    return y, det


def _project(P, Y):
    """Pixels ``u, v (M, N)`` and depths ``(M, N)`` of points ``Y (3, N)`` in cameras ``P (M, 3, 4)``."""
    p = np.einsum("mij,jn->min", P[:, :, :3], Y) + P[:, :, 3, None]  # (M, 3, N)
    depth = p[:, 2]
    safe = np.where(depth != 0, depth, 1.0)
    return p[:, 0] / safe, p[:, 1] / safe, depth


def _refine_iterative(P, X, x0, x1, visible, iterations):
    """Levenberg-Marquardt on each point's reprojection error, vectorised over points.

    ``X (N, 3)`` Euclidean (NaN rows are left alone). Works in the conditioned world frame of
    :func:`world_normalization` (the reprojection error does not depend on it) and solves the
    3 x 3 damped normal equations of all points at once by Cramer's rule.
    """
    S = world_normalization(P)
    Pn = P @ np.linalg.inv(S)
    todo = np.isfinite(X).all(axis=1)
    Y = np.where(todo[:, None], X @ S[:3, :3].T + S[:3, 3], 0.0).T  # (3, N)
    vis = visible & todo[None]

    def evaluate(Y):
        u, v, depth = _project(Pn, Y)
        ru = np.where(vis, u - x0, 0.0)
        rv = np.where(vis, v - x1, 0.0)
        cost = (ru * ru + rv * rv).sum(axis=0)
        cost[(vis & ~(depth > 0)).any(axis=0)] = np.inf  # a step may not cross a camera plane
        return cost, (u, v, depth, ru, rv)

    cost, state = evaluate(Y)
    mu = np.full(Y.shape[1], 1e-3)
    eye = np.eye(3)[:, :, None]
    for _ in range(iterations):
        u, v, depth, ru, rv = state
        # d(u, v)/dY for camera m: (P_m[0 or 1, :3] - (u or v) P_m[2, :3]) / depth
        inv_depth = np.where(vis, 1.0 / np.where(depth != 0, depth, 1.0), 0.0)  # (M, N)
        Ju = (Pn[:, 0, :3, None] - u[:, None] * Pn[:, 2, :3, None]) * inv_depth[:, None]  # (M, 3, N)
        Jv = (Pn[:, 1, :3, None] - v[:, None] * Pn[:, 2, :3, None]) * inv_depth[:, None]
        JtJ = np.einsum("min,mjn->ijn", Ju, Ju) + np.einsum("min,mjn->ijn", Jv, Jv)
        Jtr = (Ju * ru[:, None]).sum(axis=0) + (Jv * rv[:, None]).sum(axis=0)
        damped = JtJ + mu * (JtJ[[0, 1, 2], [0, 1, 2]] * eye)
        step, det = _solve_sym3(damped, -Jtr)
        step = np.where(np.isfinite(step).all(axis=0) & (det != 0), step, 0.0)
        new_cost, new_state = evaluate(Y + step)
        better = new_cost < cost
        Y = np.where(better, Y + step, Y)
        state = tuple(np.where(better, new, old) for new, old in zip(new_state, state, strict=True))
        cost = np.where(better, new_cost, cost)
        mu = np.where(better, mu * 0.1, mu * 10.0)
        if not (better & (np.abs(step) > 1e-10 * (1.0 + np.abs(Y))).any(axis=0)).any():
            break
    out = (Y.T - S[:3, 3]) @ np.linalg.inv(S[:3, :3]).T
    out[~todo] = np.nan
    return out


def triangulate(P, x, visible=None, *, refine="none", iterations=10):
    """World points ``X (N, 3)`` from cameras ``P (M, 3, 4)`` and marks ``x (M, N, 2)``.

    ``visible (M, N)`` bool says which marks exist; by default every finite mark (NaN marks
    are not visible). A point with fewer than two visible marks comes back as NaN, and so does
    a point the rays leave undetermined (all of them on one line, i.e. the point on the
    baseline) or put exactly at infinity (parallel rays).

    ``refine``:

    * ``"none"`` (default): the linear DLT of notes 2.1 (eq. 73), conditioned as described in
      the module docstring. Minimises an algebraic error, not the reprojection error.
    * ``"optimal"``: two views only (``M == 2``); the point minimising the sum of squared
      reprojection errors in pixels (Lindstrom's ``niter2``, equivalent to Hartley & Zisserman
      12.5), for every point seen in both views.
    * ``"iterative"``: up to ``iterations`` Levenberg-Marquardt steps per point on the
      reprojection error over all its visible views, from the linear result; a point stays
      where it is if no step lowers its error.

    Raises :class:`InvalidInput` for wrong shapes, NaN/inf or rank-deficient cameras, infinite
    marks, NaN marks flagged visible, or an unknown ``refine``; :class:`NotEnoughData` for
    fewer than 2 cameras. Marks are not undistorted here: pass undistorted pixels (or
    normalised coordinates with ``[R | t]`` cameras).
    """
    func = "triangulate"
    if refine not in REFINE_METHODS:
        raise InvalidInput(f"{func}: refine must be one of {REFINE_METHODS}, got {refine!r}")
    P, x0, x1, visible = _check_inputs(P, x, visible, func)
    if refine == "optimal":
        if P.shape[0] != 2:
            raise InvalidInput(
                f"{func}: refine='optimal' is the two-view method, got {P.shape[0]} cameras; "
                "use refine='iterative' for more views"
            )
        F = fundamental_from_cameras(P[0], P[1])
        a, b = niter2(F, np.stack([x0[0], x1[0]], axis=1), np.stack([x0[1], x1[1]], axis=1))
        x0, x1 = np.stack([a[:, 0], b[:, 0]]), np.stack([a[:, 1], b[:, 1]])
        if not visible.all():
            both = visible.all(axis=0)
            visible = np.stack([both, both])
    X = _euclidean(_linear_homogeneous(P, x0, x1, visible))
    if refine == "iterative":
        X = _refine_iterative(P, X, x0, x1, visible, iterations)
    return X
