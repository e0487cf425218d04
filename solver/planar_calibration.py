"""Camera calibration from several photos of a planar target (Zhang's method).

Zhang, "A flexible new technique for camera calibration", IEEE PAMI 22(11), 2000 (technical
report MSR-TR-98-71, 1998). The target lies on the plane ``Z = 0`` of its own frame, so each
photo sees it through a homography ``H ~ K [r1 r2 t]`` (notes 3.3, eq. 158-162), fitted with
the normalised DLT of notes 1.8 (:func:`~.homography.fit_homography`). Then:

1. closed form for ``B = K^-T K^-1`` (the image of the absolute conic): ``r1, r2`` orthonormal
   gives ``h1^T B h2 = 0`` and ``h1^T B h1 = h2^T B h2`` per photo (Zhang 2000, eq. 3-4 and 8-9,
   the ``v_ij`` vectors); ``K`` from the Cholesky factor of ``B`` (equivalent to Zhang's
   Appendix B formulas);
2. extrinsics per photo, ``r1 = lambda K^-1 h1`` ... (Zhang 2000, 3.1), projected to the nearest
   rotation; radial distortion by linear least squares (Zhang 2000, eq. 13);
3. Levenberg-Marquardt over all parameters minimising the reprojection error (Zhang 2000,
   3.2-3.3), with an analytic Jacobian. Distortion is the contract's Brown-Conrady model,
   OpenCV order ``(k1, k2, p1, p2, k3)`` on normalised coordinates (:mod:`~.distortion`), which
   for zero skew is Zhang's radial model.

SciPy is imported inside :func:`calibrate_planar` only: the add-on imports the solver when it
registers and must not pay for SciPy then.
"""

from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .distortion import DIST_NAMES
from .errors import DegenerateInput, InvalidInput, NotEnoughData, SolverError
from .homography import fit_homography
from .linalg import nearest_rotation, null_vector, skew
from .so3 import left_jacobian, rotation_from_vector, vector_from_rotation
from .validation import as_points

# Views whose target normals are all within this angle are treated as parallel planes, for
# which Zhang's constraints coincide and K is not determined.
MIN_TILT_SPREAD_DEG = 1.0
# Above this many Jacobian entries the refinement uses a sparse Jacobian (lsmr) instead of a
# dense one (MINPACK LM): 4e6 entries = 32 MB.
DENSE_JACOBIAN_LIMIT = 4_000_000

_STOP_REASONS = {
    -1: "improper input",
    0: "iteration limit reached",
    1: "gradient small (gtol)",
    2: "cost change small (ftol)",
    3: "step small (xtol)",
    4: "cost change and step small",
}


@dataclass
class PlanarCalibration:
    """Result of :func:`calibrate_planar`.

    ``K (3, 3)``; ``dist`` the shortest OpenCV-order prefix of ``(k1, k2, p1, p2, k3)`` that
    holds the refined terms (the others zero); ``rotations (V, 3, 3)`` and
    ``translations (V, 3)`` map target coordinates ``(X, Y, 0)`` to each view's camera frame,
    ``x_cam = R @ X + t``; ``rms`` the reprojection error in pixels over all observations
    (``sqrt(mean ||residual||^2)``, the definition OpenCV's ``calibrateCamera`` returns);
    ``per_view_rms (V,)``; ``initial_rms`` that of the closed-form start; ``residuals`` one
    ``(N, 2)`` array per view (predicted - observed pixels, NaN where unseen); ``std`` the
    first-order standard deviations of the intrinsic and distortion parameters (from the
    Jacobian at the solution and the residual variance); ``iterations`` (Jacobian evaluations)
    and ``stop_reason`` of the optimiser.
    """

    K: np.ndarray
    dist: tuple
    rotations: np.ndarray
    translations: np.ndarray
    rms: float
    per_view_rms: np.ndarray
    initial_rms: float
    iterations: int
    stop_reason: str
    width: int
    height: int
    dist_terms: tuple
    std: dict = field(default_factory=dict)
    residuals: list = field(default_factory=list)

    def camera(self, view):
        """The :class:`~.camera.Camera` of one view (target frame as world frame)."""
        return Camera(self.K, self.rotations[view], self.translations[view], self.dist, self.width, self.height)


# --------------------------------------------------------------------------------------------
# Input checks


def _check_dist_terms(dist_terms, func):
    terms = tuple(dist_terms)
    unknown = [t for t in terms if t not in DIST_NAMES]
    if unknown or len(set(terms)) != len(terms):
        raise InvalidInput(
            f"{func}: dist_terms must be distinct names among {DIST_NAMES}, got {terms}"
        )
    return tuple(sorted(terms, key=DIST_NAMES.index))


def _check_views(views, n_points, func):
    try:
        views = list(views)
    except TypeError:
        raise InvalidInput(f"{func}: views must be a list of (N, 2) arrays, got {type(views).__name__}") from None
    out = []
    for i, view in enumerate(views):
        arr = as_points(view, 2, f"view {i}", func=func, allow_nan=True)
        if arr.shape[0] != n_points:
            raise InvalidInput(
                f"{func}: view {i} has {arr.shape[0]} rows but model_xy has {n_points}; give one row per "
                "target point, NaN where it is not seen"
            )
        out.append(arr)
    return out


# --------------------------------------------------------------------------------------------
# Closed-form start (Zhang 2000, section 3.1)


def _v(H, i, j):
    """Zhang's ``v_ij (..., 6)`` with ``h_i^T B h_j = v_ij^T b``, ``b = (B11, B12, B22, B13, B23, B33)``."""
    hi, hj = H[..., :, i], H[..., :, j]
    return np.stack(
        [
            hi[..., 0] * hj[..., 0],
            hi[..., 0] * hj[..., 1] + hi[..., 1] * hj[..., 0],
            hi[..., 1] * hj[..., 1],
            hi[..., 2] * hj[..., 0] + hi[..., 0] * hj[..., 2],
            hi[..., 2] * hj[..., 1] + hi[..., 1] * hj[..., 2],
            hi[..., 2] * hj[..., 2],
        ],
        axis=-1,
    )


def intrinsics_from_homographies(Hs, *, fix_skew=True, fix_aspect=False, func="calibrate_planar"):
    """Zhang's closed-form ``K`` from target -> image homographies ``Hs (V, 3, 3)``.

    Stacks ``v12^T b = 0`` and ``(v11 - v22)^T b = 0`` for every view (Zhang 2000, eq. 9) and
    takes the null vector (notes 5.2.2). ``fix_skew`` imposes ``B12 = 0`` (zero skew; Zhang's
    suggestion for two views), ``fix_aspect`` also ``B11 = B22`` (``fx = fy``). ``K`` comes from
    the Cholesky factor ``L`` of ``B = L L^T``: ``L ~ K^-T``. The homographies should be in
    well-scaled coordinates (the caller normalises pixels). Raises :class:`DegenerateInput`
    when the constraints do not fix ``B`` (target planes parallel in all views) or ``B`` is not
    positive definite.
    """
    Hs = np.asarray(Hs, dtype=np.float64)
    V = np.concatenate([_v(Hs, 0, 1), _v(Hs, 0, 0) - _v(Hs, 1, 1)], axis=0)
    # Reduced unknowns: b = E @ b_reduced.
    if fix_aspect:
        E = np.array([[1, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float)
    elif fix_skew:
        E = np.delete(np.eye(6), 1, axis=1)
    else:
        E = np.eye(6)
    A = V @ E
    A = A / np.linalg.norm(A, axis=1, keepdims=True).clip(1e-300)  # each constraint weighs the same
    b_red, s = null_vector(A)
    k = E.shape[1]
    advice = "tilt the target between views (by 10 degrees or more), not just move or turn it in its plane"
    if s[0] == 0.0 or s[k - 2] <= 1e-9 * s[0]:
        raise DegenerateInput(
            f"{func}: the views do not determine the intrinsics (the target planes are parallel in all "
            f"views); {advice}"
        )
    b = E @ b_red
    B = np.array([[b[0], b[1], b[3]], [b[1], b[2], b[4]], [b[3], b[4], b[5]]])
    if B[0, 0] < 0:
        B = -B
    try:
        L = np.linalg.cholesky(B)
    except np.linalg.LinAlgError:
        raise DegenerateInput(
            f"{func}: the closed-form intrinsics are not real (B = K^-T K^-1 not positive definite); {advice}"
        ) from None
    K = np.linalg.inv(L.T)
    K = K / K[2, 2]
    if fix_skew:
        K[0, 1] = 0.0
    return K


def pose_from_homography(K, H):
    """Extrinsics ``(R, t)`` of a target view ``H ~ K [r1 r2 t]`` (Zhang 2000, 3.1).

    ``lambda`` is the mean of ``1 / ||K^-1 h1||`` and ``1 / ||K^-1 h2||``, signed so that the
    target is in front of the camera (``t_z > 0``); ``[r1 r2 r1 x r2]`` is projected to the
    nearest rotation (Zhang 2000, Appendix C).
    """
    A = np.linalg.solve(K, H)
    lam = 2.0 / (np.linalg.norm(A[:, 0]) + np.linalg.norm(A[:, 1]))
    if A[2, 2] * lam < 0:
        lam = -lam
    r1, r2, t = lam * A[:, 0], lam * A[:, 1], lam * A[:, 2]
    R = nearest_rotation(np.stack([r1, r2, np.cross(r1, r2)], axis=1))
    return R, t


# --------------------------------------------------------------------------------------------
# Projection model and its Jacobian


@dataclass
class _Layout:
    """Where each quantity sits in the parameter vector of the refinement."""

    intrinsic_names: tuple  # e.g. ("fx", "fy", "cx", "cy") or ("f", "cx", "cy", "skew")
    dist_terms: tuple  # in OpenCV order
    n_views: int
    scale: float  # intrinsics are optimised in units of `scale` pixels (well-conditioned)

    @property
    def n_fixed(self):
        return len(self.intrinsic_names) + len(self.dist_terms)

    @property
    def size(self):
        return self.n_fixed + 6 * self.n_views

    def pack(self, K, dist5, rvecs, tvecs):
        values = {"fx": K[0, 0], "fy": K[1, 1], "f": 0.5 * (K[0, 0] + K[1, 1]),
                  "cx": K[0, 2], "cy": K[1, 2], "skew": K[0, 1]}
        intr = [values[n] / self.scale for n in self.intrinsic_names]
        dist = [dist5[DIST_NAMES.index(t)] for t in self.dist_terms]
        return np.concatenate([intr, dist, np.hstack([rvecs, tvecs]).ravel()])

    def unpack(self, p):
        values = dict(zip(self.intrinsic_names, p[: len(self.intrinsic_names)] * self.scale, strict=True))
        fx = values.get("fx", values.get("f"))
        fy = values.get("fy", values.get("f"))
        K = np.array([[fx, values.get("skew", 0.0), values["cx"]], [0.0, fy, values["cy"]], [0.0, 0.0, 1.0]])
        dist5 = np.zeros(5)
        for name, value in zip(self.dist_terms, p[len(self.intrinsic_names) : self.n_fixed], strict=True):
            dist5[DIST_NAMES.index(name)] = value
        poses = p[self.n_fixed :].reshape(self.n_views, 6)
        return K, dist5, poses[:, :3], poses[:, 3:]


def _residuals_and_jacobian(p, layout, model, obs_view, obs_point, obs_xy, want_jacobian=True):
    """Reprojection residuals ``(2n,)`` (u, v interleaved; predicted - observed) and ``J (n, 2, P)``.

    Chain rule through ``x_cam = R(w) X + t``, ``x = x_cam[:2] / z``, Brown-Conrady distortion
    and ``K``; ``d(R(w) X)/dw = -[R X]x J_l(w)``.
    """
    K, dist5, rvecs, tvecs = layout.unpack(p)
    k1, k2, p1, p2, k3 = dist5
    R = rotation_from_vector(rvecs)
    XY = model[obs_point]
    Rv = R[obs_view]
    RX = Rv[:, :, 0] * XY[:, :1] + Rv[:, :, 1] * XY[:, 1:]  # target points have Z = 0
    Xc = RX + tvecs[obs_view]
    inv_z = 1.0 / Xc[:, 2]
    x, y = Xc[:, 0] * inv_z, Xc[:, 1] * inv_z
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    pred = np.stack([fx * xd + s * yd + cx, fy * yd + cy], axis=1)
    res = (pred - obs_xy).ravel()
    if not want_jacobian:
        return res, None

    n = len(obs_view)
    J = np.zeros((n, 2, layout.size))
    col = 0
    one, zero = np.ones(n), np.zeros(n)
    d_intr = {
        "fx": (xd, zero),
        "fy": (zero, yd),
        "f": (xd, yd),
        "cx": (one, zero),
        "cy": (zero, one),
        "skew": (yd, zero),
    }
    for name in layout.intrinsic_names:
        du, dv = d_intr[name]
        J[:, 0, col], J[:, 1, col] = du * layout.scale, dv * layout.scale
        col += 1
    d_dist = {
        "k1": (x * r2, y * r2),
        "k2": (x * r2**2, y * r2**2),
        "k3": (x * r2**3, y * r2**3),
        "p1": (2.0 * x * y, r2 + 2.0 * y * y),
        "p2": (r2 + 2.0 * x * x, 2.0 * x * y),
    }
    for name in layout.dist_terms:
        dxd, dyd = d_dist[name]
        J[:, 0, col], J[:, 1, col] = fx * dxd + s * dyd, fy * dyd
        col += 1

    # d(xd, yd) / d(x, y)
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    cross = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    # G = [[fx, s], [0, fy]] @ d(xd, yd)/d(x, y)
    Dxx = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    Dyy = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    G = np.empty((n, 2, 2))
    G[:, 0, 0] = fx * Dxx + s * cross
    G[:, 0, 1] = fx * cross + s * Dyy
    G[:, 1, 0] = fy * cross
    G[:, 1, 1] = fy * Dyy
    # A = G @ d(x, y)/d x_cam, with d(x, y)/d x_cam = [[1, 0, -x], [0, 1, -y]] / z
    A = np.empty((n, 2, 3))
    A[:, :, 0] = G[:, :, 0] * inv_z[:, None]
    A[:, :, 1] = G[:, :, 1] * inv_z[:, None]
    A[:, :, 2] = -(G[:, :, 0] * x[:, None] + G[:, :, 1] * y[:, None]) * inv_z[:, None]
    d_rot = -(skew(RX) @ left_jacobian(rvecs)[obs_view])
    J_pose = np.concatenate([A @ d_rot, A], axis=2)  # (n, 2, 6)
    rows = np.arange(n)
    base = layout.n_fixed + 6 * obs_view
    for j in range(6):
        J[rows, :, base + j] = J_pose[:, :, j]
    return res, J


def _sparse_jacobian(J3, layout, obs_view):
    """The same Jacobian as a CSR matrix: dense intrinsic columns, 6 pose columns per row."""
    from scipy.sparse import csr_matrix

    n = J3.shape[0]
    nf = layout.n_fixed
    rows = np.repeat(np.arange(2 * n), nf + 6)
    cols_fixed = np.broadcast_to(np.arange(nf), (2 * n, nf))
    cols_pose = (nf + 6 * np.repeat(obs_view, 2))[:, None] + np.arange(6)
    cols = np.concatenate([cols_fixed, cols_pose], axis=1).ravel()
    pose_idx = (nf + 6 * obs_view)[:, None] + np.arange(6)
    vals_pose = np.take_along_axis(J3, np.broadcast_to(pose_idx[:, None, :], (n, 2, 6)), axis=2)
    vals = np.concatenate([J3[:, :, :nf], vals_pose], axis=2).reshape(2 * n, nf + 6).ravel()
    return csr_matrix((vals, (rows, cols)), shape=(2 * n, layout.size))


def _initial_radial(K, poses, layout, model, obs_view, obs_point, obs_xy):
    """Linear least squares for the radial terms k1, k2 given K and poses (Zhang 2000, eq. 13)."""
    radial_terms = [t for t in layout.dist_terms if t in ("k1", "k2")]
    dist5 = np.zeros(5)
    if not radial_terms:
        return dist5
    rvecs = np.array([vector_from_rotation(R) for R, _ in poses])
    tvecs = np.array([t for _, t in poses])
    Kp = np.array([[K[0, 0], K[0, 1]], [0.0, K[1, 1]]])
    R = rotation_from_vector(rvecs)
    Rv, XY = R[obs_view], model[obs_point]
    Xc = Rv[:, :, 0] * XY[:, :1] + Rv[:, :, 1] * XY[:, 1:] + tvecs[obs_view]
    xy = Xc[:, :2] / Xc[:, 2:3]
    r2 = (xy**2).sum(axis=1)
    ideal_offset = xy @ Kp.T  # ideal pixel minus principal point
    powers = {"k1": r2, "k2": r2**2}
    D = np.stack([(ideal_offset * powers[t][:, None]).ravel() for t in radial_terms], axis=1)
    d = (obs_xy - (ideal_offset + K[:2, 2])).ravel()
    coef, *_ = np.linalg.lstsq(D, d, rcond=None)
    if np.isfinite(coef).all() and np.abs(coef).max() < 10.0:
        for name, value in zip(radial_terms, coef, strict=True):
            dist5[DIST_NAMES.index(name)] = value
    return dist5


# --------------------------------------------------------------------------------------------
# The public function


def calibrate_planar(
    model_xy,
    views,
    width,
    height,
    *,
    dist_terms=("k1", "k2"),
    fix_skew=True,
    fix_aspect=False,
    max_iterations=100,
    sparse=None,
):
    """Calibrate a camera from photos of a planar target (Zhang 2000), refined by LM.

    ``model_xy (N, 2)``: target point coordinates on its plane ``Z = 0`` (any unit; the
    translations come out in it). ``views``: a list of ``(N, 2)`` pixel arrays, rows matching
    ``model_xy``, NaN where a point is not seen (a row with any NaN is skipped in that view).
    ``width, height``: image size in pixels (scales the problem; the principal point is not
    constrained to the centre).

    Options: ``dist_terms`` the refined distortion terms, any subset of
    ``("k1", "k2", "p1", "p2", "k3")`` (default ``("k1", "k2")``; ``()`` for none);
    ``fix_skew`` (default True) keeps the skew at 0, else it is estimated; ``fix_aspect``
    (default False) makes ``fx = fy``; ``max_iterations`` bounds the residual evaluations of
    the optimiser; ``sparse`` forces the sparse (True) or dense (False) Jacobian path (default:
    dense unless the Jacobian is large).

    Views needed: 2 with zero skew (4 unknowns of ``B`` up to scale, 2 equations per view),
    3 when the skew is estimated (Zhang 2000, 3.1). Each view needs 4 seen points (its
    homography). Returns a :class:`PlanarCalibration`.

    Raises :class:`NotEnoughData` (too few views, a view with fewer than 4 points - named by
    its index -, fewer observations than parameters), :class:`InvalidInput` (NaN in
    ``model_xy``, wrong shapes, bad options), :class:`DegenerateInput` (collinear points in a
    view, target parallel in all views: tilt it between views).
    """
    from scipy.optimize import least_squares

    func = "calibrate_planar"
    model = as_points(model_xy, 2, "model_xy", func=func, min_count=4)
    centred = model - model.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0.0 or sv[1] <= 1e-9 * sv[0]:
        raise DegenerateInput(
            f"{func}: the target points in model_xy are collinear; a planar target needs a 2D pattern"
        )
    try:
        width, height = float(width), float(height)
    except (TypeError, ValueError):
        raise InvalidInput(f"{func}: width and height must be numbers, got {width!r}, {height!r}") from None
    if not (np.isfinite(width) and np.isfinite(height) and width > 0 and height > 0):
        raise InvalidInput(f"{func}: width and height must be positive, got {width} x {height}")
    terms = _check_dist_terms(dist_terms, func)
    if int(max_iterations) < 1:
        raise InvalidInput(f"{func}: max_iterations must be at least 1, got {max_iterations}")
    views = _check_views(views, len(model), func)
    min_views = 2 if (fix_skew or fix_aspect) else 3
    if len(views) < min_views:
        what = "with zero skew" if min_views == 2 else "when the skew is estimated (fix_skew=False)"
        raise NotEnoughData(
            f"{func} needs {min_views} views {what}, got {len(views)}; photograph the target from more directions"
        )

    seen = [np.isfinite(v).all(axis=1) for v in views]
    for i, mask in enumerate(seen):
        if mask.sum() < 4:
            raise NotEnoughData(
                f"{func}: view {i} sees {int(mask.sum())} target points, needs at least 4; mark more points "
                "in it or leave the view out"
            )

    # Homographies in pixel coordinates, then mapped to a normalised frame (centre 0, scale ~1)
    # so the v_ij system is well conditioned.
    Hs = []
    for i, (view, mask) in enumerate(zip(views, seen, strict=True)):
        try:
            Hs.append(fit_homography(model[mask], view[mask]))
        except SolverError as exc:
            raise type(exc)(f"{func}: view {i}: {exc}") from None
    Hs = np.array(Hs)
    scale = max(width, height)
    N = np.array([[1.0 / scale, 0.0, -0.5 * width / scale], [0.0, 1.0 / scale, -0.5 * height / scale], [0.0, 0.0, 1.0]])
    K_n = intrinsics_from_homographies(N @ Hs, fix_skew=fix_skew, fix_aspect=fix_aspect, func=func)
    K0 = np.linalg.solve(N, K_n)
    K0 /= K0[2, 2]
    poses = [pose_from_homography(K0, H) for H in Hs]

    normals = np.array([R[:, 2] for R, _ in poses])
    cosines = np.clip(np.abs(normals @ normals.T), 0.0, 1.0)
    spread = np.degrees(np.arccos(cosines.min()))
    if spread < MIN_TILT_SPREAD_DEG:
        raise DegenerateInput(
            f"{func}: the target planes of all {len(views)} views are parallel (within {spread:.2g} degrees), "
            "so the intrinsics are not determined; tilt the target between views (by 10 degrees or more)"
        )

    # Observations, one row per seen (view, point).
    obs_view = np.concatenate([np.full(int(m.sum()), i) for i, m in enumerate(seen)])
    obs_point = np.concatenate([np.flatnonzero(m) for m in seen])
    obs_xy = np.concatenate([v[m] for v, m in zip(views, seen, strict=True)])

    intrinsic_names = ("f",) if fix_aspect else ("fx", "fy")
    intrinsic_names += ("cx", "cy") + (() if fix_skew else ("skew",))
    layout = _Layout(intrinsic_names, terms, len(views), scale)
    if 2 * len(obs_view) < layout.size:
        raise NotEnoughData(
            f"{func}: {len(obs_view)} observed points cannot determine {layout.size} parameters; "
            "add views or mark more target points"
        )
    if fix_aspect:
        K0[0, 0] = K0[1, 1] = 0.5 * (K0[0, 0] + K0[1, 1])
    dist0 = _initial_radial(K0, poses, layout, model, obs_view, obs_point, obs_xy)
    rvecs0 = np.array([vector_from_rotation(R) for R, _ in poses])
    tvecs0 = np.array([t for _, t in poses])
    p0 = layout.pack(K0, dist0, rvecs0, tvecs0)
    res0, _ = _residuals_and_jacobian(p0, layout, model, obs_view, obs_point, obs_xy, want_jacobian=False)
    initial_rms = float(np.sqrt(np.mean(res0.reshape(-1, 2) ** 2) * 2.0))

    use_sparse = (2 * len(obs_view) * layout.size > DENSE_JACOBIAN_LIMIT) if sparse is None else bool(sparse)
    args = (layout, model, obs_view, obs_point, obs_xy)

    def fun(p):
        return _residuals_and_jacobian(p, *args, want_jacobian=False)[0]

    def jac(p):
        J3 = _residuals_and_jacobian(p, *args)[1]
        return _sparse_jacobian(J3, layout, obs_view) if use_sparse else J3.reshape(-1, layout.size)

    if not np.isfinite(res0).all():
        raise DegenerateInput(f"{func}: the closed-form start puts target points behind the camera; check the views")
    with np.errstate(all="ignore"):
        if use_sparse:
            sol = least_squares(fun, p0, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac",
                                tr_options={"atol": 1e-14, "btol": 1e-14},  # default lsmr steps stall
                                ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=int(max_iterations))
        else:
            sol = least_squares(fun, p0, jac=jac, method="lm", x_scale="jac",
                                ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=int(max_iterations))
    K, dist5, rvecs, tvecs = layout.unpack(sol.x)
    res = sol.fun.reshape(-1, 2)
    if not (np.isfinite(sol.x).all() and np.isfinite(res).all()) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DegenerateInput(f"{func}: the refinement diverged; check the views (matching rows, enough tilt)")

    sq = (res**2).sum(axis=1)
    per_view_rms = np.sqrt(np.bincount(obs_view, sq, len(views)) / np.bincount(obs_view, minlength=len(views)))
    residuals = []
    for i, mask in enumerate(seen):
        r = np.full((len(model), 2), np.nan)
        r[mask] = res[obs_view == i]
        residuals.append(r)
    n_dist = max((DIST_NAMES.index(t) + 1 for t in terms), default=0)
    return PlanarCalibration(
        K=K,
        dist=tuple(float(d) for d in dist5[:n_dist]),
        rotations=rotation_from_vector(rvecs),
        translations=tvecs,
        rms=float(np.sqrt(sq.mean())),
        per_view_rms=per_view_rms,
        initial_rms=initial_rms,
        iterations=int(sol.njev if sol.njev is not None else sol.nfev),
        stop_reason=_STOP_REASONS.get(sol.status, str(sol.status)),
        width=int(round(width)),
        height=int(round(height)),
        dist_terms=terms,
        std=_parameter_std(sol, layout, len(obs_view)),
        residuals=residuals,
    )


def _parameter_std(sol, layout, n_obs):
    """First-order standard deviations of the intrinsic and distortion parameters.

    ``Cov = sigma^2 (J^T J)^-1`` with ``sigma^2 = SSR / (2 n - P)`` the residual variance per
    coordinate; only the intrinsic/distortion block is reported, in pixels (and unitless for
    distortion). NaN if the information matrix is singular or there is no redundancy.
    """
    names = layout.intrinsic_names + layout.dist_terms
    dof = 2 * n_obs - layout.size
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return dict.fromkeys(names, float("nan"))
    if dof <= 0:
        return dict.fromkeys(names, float("nan"))
    sigma2 = float(sol.fun @ sol.fun) / dof
    var = np.diag(cov)[: layout.n_fixed] * sigma2
    units = [layout.scale] * len(layout.intrinsic_names) + [1.0] * len(layout.dist_terms)
    return {n: float(np.sqrt(v) * u) if v >= 0 else float("nan") for n, v, u in zip(names, var, units, strict=True)}
