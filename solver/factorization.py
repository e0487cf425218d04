"""Tomasi-Kanade factorisation: parallel-projection cameras and 3D points from marks alone.

Notes 4.2-4.4 (eq. 168-180). A parallel (affine) camera is ``x = A @ [X; 1]`` with ``A`` a
2 x 4 matrix (contract; eq. 169), with no free scale factor. With every point marked in every
photo:

1. centre each photo's marks on their centroid; the image centroid is the projection of the 3D
   centroid (eq. 170-171), so the centred marks obey ``x' = C X'`` with the 2 x 3 part ``C``
   (eq. 172-174);
2. stack the centred marks into ``W`` (2M x N, rows x and y of photo 1, then of photo 2...,
   eq. 176) and take its rank-3 SVD ``W ~ U3 D3 V3^T`` (``C* D P*^T``, 4.3);
3. split the singular values symmetrically: cameras ``C = U3 sqrt(D3)`` (2M x 3), points
   ``X = (sqrt(D3) V3^T)^T`` (N x 3) -- Tomasi and Kanade's choice, which gives cameras and
   points the same conditioning; any other split differs by the affine ambiguity of 4.4;
4. the translation column of each camera is its image centroid (eq. 171 with the 3D centroid
   at the origin).

With complete marks and isotropic Gaussian noise this is the maximum-likelihood estimate of
all cameras and points (Hartley & Zisserman 18.2): the rank-3 truncation minimises the
reprojection error over all marks.

The result is an *affine* reconstruction (4.4, eq. 177-180): any ``X -> T X + b`` with
``A[:, :3] -> A[:, :3] T^-1`` (and the translation column adjusted) fits equally well. The
frame returned has the points' centroid at the origin and is otherwise the SVD's.

Missing marks (not in the notes; the standard strategy, Hartley & Zisserman 18.2 "missing
data"): complete the subset seen in all photos first, then add the rest --

* choose the largest block of photos x points with every mark present (greedy: drop the photo
  whose removal completes the most points, see :func:`complete_block`) and factorise it as
  above; the block is centred on the centroids of *its* points only, so the centring is
  consistent (centroids over different point subsets would not be projections of one 3D point);
* grow: triangulate each further point from the solved photos that see it (linear least
  squares, 2 equations per photo, >= 2 photos) and resect each further photo's affine camera
  from the solved points it sees (linear least squares for the 8 entries, >= 4 points not
  coplanar), repeating until nothing more can be added;
* refine by alternation (the classic missing-data factorisation): solve all cameras with the
  points fixed, then all points with the cameras fixed, each a batch of small linear least
  squares problems on the full affine model (the translation column is a parameter, so no
  centring is involved), until the reprojection error over the visible marks stops falling.

Metric upgrade (``metric=True``; H&Z 18.2.1 / Tomasi-Kanade's "metric constraints", not in the
notes): see :func:`metric_upgrade_affine`.
"""

from typing import NamedTuple

import numpy as np

from .errors import DegenerateInput, InvalidInput, NotEnoughData

MIN_POINTS = 4  # an affine camera has 8 entries: 4 points give its 8 equations
MIN_PHOTOS = 2  # two photos give a 4 x N matrix W, enough for rank 3
MIN_METRIC_PHOTOS = 3  # 2 equations per photo for the 5 unknowns of Q (up to scale)

# W's third singular value must exceed its fourth (the noise level) by this much, else the
# marks span only a plane (coplanar points, or every photo looking along one direction).
DEPTH_SIGNAL_RATIO = 2.0
_RANK_TOL = 1e-9  # relative singular-value / eigenvalue floor for exact rank deficiency
_CONDITION_TOL = 1e-10  # relative eigenvalue floor of the small normal matrices


# --------------------------------------------------------------------------- helpers


def project_affine(A, X):
    """Marks ``x = A @ [X; 1]`` (contract; notes 4.2, eq. 169) of points ``X (N, 3)``.

    ``A`` is ``(M, 2, 4)`` (returns ``(M, N, 2)``) or one camera ``(2, 4)`` (returns ``(N, 2)``).
    NaN rows of ``X`` (unsolved points) give NaN marks.
    """
    func = "project_affine"
    A = _as_array(A, "A", func)
    X = _as_array(X, "X", func)
    single = A.ndim == 2
    if single:
        A = A[None]
    if A.ndim != 3 or A.shape[1:] != (2, 4):
        raise InvalidInput(f"{func}: A must have shape (M, 2, 4) or (2, 4), got {np.shape(A)}")
    if not np.isfinite(A).all():
        raise InvalidInput(f"{func}: A contains NaN or infinite values")
    if X.ndim == 1 and X.size == 3:
        X = X[None]
    if X.ndim != 2 or X.shape[1] != 3:
        raise InvalidInput(f"{func}: X must have shape (N, 3), got {X.shape}")
    if np.isinf(X).any():
        raise InvalidInput(f"{func}: X contains infinite values")
    x = _project(A, X)
    return x[0] if single else x


def _project(A, X):
    return np.matmul(X, A[:, :, :3].transpose(0, 2, 1)) + A[:, None, :, 3]  # BLAS, not einsum


def _as_array(values, name, func):
    try:
        return np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{func}: {name} must be numbers, got {type(values).__name__}") from exc


class OrthographicCamera(NamedTuple):
    """A parallel camera as a (scaled) orthographic one: see :func:`orthographic_parameters`.

    ``A[:, :3] = [[scale, skew * scale], [0, aspect * scale]] @ R[:2]`` and
    ``A[:, 3] = [[scale, skew * scale], [0, aspect * scale]] @ t2 + principal_point``.
    A scaled orthographic camera has ``aspect == 1`` and ``skew == 0``.
    """

    scale: np.ndarray  # pixels per world unit along the image x axis
    R: np.ndarray  # rotation world -> camera; R[2] = R[0] x R[1] is the viewing direction
    t2: np.ndarray  # (tx, ty) in world units: the camera-frame x, y of the world origin
    aspect: np.ndarray  # (pixels per unit along y) / (pixels per unit along x)
    skew: np.ndarray  # relative skew (0 for a scaled orthographic camera)


def orthographic_parameters(A, principal_point=(0.0, 0.0)):
    """Scaled orthographic parameters of parallel cameras ``A (2, 4)`` or ``(M, 2, 4)``.

    ``A[:, :3]`` is factored as ``U @ [r1; r2]`` with ``U = [[ax, s], [0, ay]]`` upper
    triangular with a positive diagonal and ``r1``, ``r2`` orthonormal (Gram-Schmidt from the
    bottom row, the 2 x 3 analogue of the RQ decomposition of notes 2.3) -- exactly the
    factorisation of :func:`solver.blender_camera.blender_ortho_from_affine`, so both agree on
    the rotation and, with ``principal_point`` at the image centre ``(W/2, H/2)``, on the
    sideways position: the Blender camera's ``t = (t2[0], t2[1], depth)``.

    Returns an :class:`OrthographicCamera` ``(scale, R, t2, aspect, skew)`` with
    ``scale = ax`` (pixels per world unit), ``R = [r1; r2; r1 x r2]`` the solver rotation
    (world -> camera, ``x_cam = R @ X + t``; the camera looks along ``R[2]``, contract),
    ``t2`` with ``A[:, 3] = U @ t2 + principal_point``, ``aspect = ay / ax`` and
    ``skew = s / ax``; batched fields gain a leading ``M`` axis. For a camera of
    :func:`factorize_affine` with ``metric=True``, ``aspect - 1`` and ``skew`` measure how far
    it is from scaled orthographic (0 without noise). A parallel camera has no principal
    point of its own (it trades off with the sideways position), hence the argument.
    """
    func = "orthographic_parameters"
    A = _as_array(A, "A", func)
    single = A.ndim == 2
    if single:
        A = A[None]
    if A.ndim != 3 or A.shape[1:] != (2, 4) or not np.isfinite(A).all():
        raise InvalidInput(f"{func}: A must be finite with shape (2, 4) or (M, 2, 4), got {np.shape(A)}")
    pp = _as_array(principal_point, "principal_point", func).reshape(-1)
    if pp.shape != (2,) or not np.isfinite(pp).all():
        raise InvalidInput(f"{func}: principal_point must be two finite numbers, got {principal_point!r}")
    Mx = A[:, :, :3]
    ay = np.linalg.norm(Mx[:, 1], axis=1)
    big = np.abs(Mx).max(axis=(1, 2))
    if (ay <= 1e-12 * np.maximum(big, 1e-300)).any():
        bad = int(np.argmax(ay <= 1e-12 * np.maximum(big, 1e-300)))
        raise DegenerateInput(f"{func}: the second row of A[{bad}][:, :3] is zero; it is not a camera (rank < 2)")
    r2 = Mx[:, 1] / ay[:, None]
    s = np.einsum("mi,mi->m", Mx[:, 0], r2)
    rest = Mx[:, 0] - s[:, None] * r2
    ax = np.linalg.norm(rest, axis=1)
    if (ax <= 1e-9 * ay).any():
        bad = int(np.argmax(ax <= 1e-9 * ay))
        raise DegenerateInput(f"{func}: the rows of A[{bad}][:, :3] are parallel; it is not a camera (rank < 2)")
    r1 = rest / ax[:, None]
    R = np.stack([r1, r2, np.cross(r1, r2)], axis=1)
    b = A[:, :, 3] - pp
    ty = b[:, 1] / ay
    tx = (b[:, 0] - s * ty) / ax
    out = OrthographicCamera(ax, R, np.stack([tx, ty], axis=1), ay / ax, s / ax)
    return OrthographicCamera(*(v[0] for v in out)) if single else out


def affine_camera_from_orthographic(R, t2, scale, principal_point=(0.0, 0.0), *, aspect=1.0, skew=0.0):
    """The parallel camera ``A (2, 4)`` of a (scaled) orthographic camera; the inverse of
    :func:`orthographic_parameters`: ``A = U @ [R[:2] | t2] + [0 | principal_point]`` with
    ``U = scale * [[1, skew], [0, aspect]]``. ``t2`` may be a full translation ``t (3,)``; its
    depth ``t[2]`` plays no part in a parallel projection."""
    func = "affine_camera_from_orthographic"
    R = _as_array(R, "R", func)
    t2 = _as_array(t2, "t2", func).reshape(-1)
    pp = _as_array(principal_point, "principal_point", func).reshape(-1)
    if R.shape != (3, 3) or t2.shape not in ((2,), (3,)) or pp.shape != (2,):
        raise InvalidInput(
            f"{func}: R must be 3 x 3, t2 of length 2 or 3, principal_point of length 2; "
            f"got {R.shape}, {t2.shape}, {pp.shape}"
        )
    scale, aspect, skew = (float(v) for v in (scale, aspect, skew))
    if not (np.isfinite(R).all() and np.isfinite(t2).all() and np.isfinite(pp).all()) or not (
        np.isfinite([scale, aspect, skew]).all() and scale > 0 and aspect > 0
    ):
        raise InvalidInput(f"{func}: the parameters must be finite with scale > 0 and aspect > 0")
    U = scale * np.array([[1.0, skew], [0.0, aspect]])
    A = U @ np.hstack([R[:2], t2[:2, None]])
    A[:, 3] += pp
    return A


def necker_reversal(A, X, axis=2):
    """The mirror-image solution ``(A', X')`` that fits every mark exactly as ``(A, X)`` does.

    Parallel projection cannot tell a shape from its mirror image in depth (the Necker
    reversal): ``X' = X @ F`` and ``A'[:, :, :3] = A[:, :, :3] @ F`` with ``F`` the reflection
    ``diag(1, 1, -1)`` (``axis`` picks the flipped world axis). With the frame of
    ``factorize_affine(..., metric=True)`` (photo 0 looking along +z) ``axis=2`` reverses
    depth as seen from photo 0, leaving photo 0's camera unchanged.
    """
    A = np.array(A, dtype=np.float64)
    X = np.array(X, dtype=np.float64)
    F = np.ones(3)
    F[axis] = -1.0
    A[..., :3] *= F
    return A, X * F


def reprojection_residuals(A, X, x, visible=None):
    """Residuals ``project_affine(A, X) - x`` of the visible marks, ``(K, 2)`` in photo-major
    order (the order of ``np.nonzero(visible)``); unsolved (NaN) points are left out."""
    func = "reprojection_residuals"
    x, visible = _check_marks(x, visible, func)
    proj = project_affine(A, X)
    if proj.shape != x.shape:
        raise InvalidInput(f"{func}: A and X give marks of shape {proj.shape}, x has shape {x.shape}")
    use = visible & np.isfinite(proj).all(axis=2)
    return (proj - x)[use]


# --------------------------------------------------------------------------- input checks


def _check_marks(x, visible, func):
    """``(x (M, N, 2) with 0 where not visible, visible (M, N) bool)``, checked."""
    x = _as_array(x, "x", func)
    if x.ndim != 3 or x.shape[2] != 2:
        raise InvalidInput(f"{func}: x must have shape (M, N, 2) (M photos, N points), got {x.shape}")
    finite = np.isfinite(x).all(axis=2)
    if visible is None:
        visible = finite
    else:
        vis = np.asarray(visible)
        if vis.shape != x.shape[:2]:
            raise InvalidInput(f"{func}: visible must have shape {x.shape[:2]} (photos, points), got {vis.shape}")
        if vis.dtype != bool:
            if not np.isin(vis, (0, 1)).all():
                raise InvalidInput(f"{func}: visible must be booleans (True where a point is marked)")
            vis = vis.astype(bool)
        visible = vis
        bad = visible & ~finite
        if bad.any():
            m, n = (int(i) for i in np.argwhere(bad)[0])
            raise InvalidInput(
                f"{func}: the mark of point {n} in photo {m} is {x[m, n].tolist()} but visible says it "
                "is marked; fix the mark or set visible to False there"
            )
    return np.where(visible[..., None], x, 0.0), visible


def _check_counts(visible, func):
    M, N = visible.shape
    if M < MIN_PHOTOS:
        raise NotEnoughData(f"{func} needs {MIN_PHOTOS} photos, got {M}")
    if N < MIN_POINTS:
        raise NotEnoughData(f"{func} needs {MIN_POINTS} points, got {N}")
    per_photo = visible.sum(axis=1)
    few = np.flatnonzero(per_photo < MIN_POINTS)
    if few.size:
        names = ", ".join(f"photo {i} has {per_photo[i]}" for i in few[:5])
        raise NotEnoughData(
            f"{func} needs {MIN_POINTS} marks in every parallel-projection photo: {names}; "
            "mark more points there or leave the photo out"
        )


# --------------------------------------------------------------------------- the complete block


def complete_block(visible):
    """Photos and points ``(photos (M,) bool, points (N,) bool)`` of a large block with every
    mark present, or ``None`` if there is none with 2 photos and 4 points.

    Greedy: start from all photos and the points they all see; repeatedly drop the photo
    whose removal completes the most further points (ties: the photo missing most marks) and
    keep the block with the most marks (photos x points; ties: more points). One pass over
    the photos, vectorised over points.
    """
    visible = np.asarray(visible, dtype=bool)
    photos = np.ones(visible.shape[0], dtype=bool)
    best, best_score = None, (-1, -1)
    while photos.sum() >= MIN_PHOTOS:
        miss = ~visible[photos]
        n_miss = miss.sum(axis=0)
        points = n_miss == 0
        score = (int(photos.sum() * points.sum()), int(points.sum()))
        if points.sum() >= MIN_POINTS and score > best_score:
            best, best_score = (photos.copy(), points), score
        freed = miss[:, n_miss == 1].sum(axis=1)  # points that dropping this photo completes
        drop = np.lexsort((miss.sum(axis=1), freed))[-1]
        photos[np.flatnonzero(photos)[drop]] = False
    return best


def _factorize_complete(x):
    """Notes 4.3 on complete marks ``x (S, P, 2)``: ``(A (S, 2, 4), X (P, 3), singular values)``."""
    S, P = x.shape[:2]
    centroid = x.mean(axis=1)  # eq. 170: (S, 2)
    W = (x - centroid[:, None]).transpose(0, 2, 1).reshape(2 * S, P)  # eq. 173, 176
    U, sigma, Vt = np.linalg.svd(W, full_matrices=False)
    root = np.sqrt(sigma[:3])
    C = (U[:, :3] * root).reshape(S, 2, 3)  # C = U3 sqrt(D3)
    X = Vt[:3].T * root  # X^T = sqrt(D3) V3^T: centroid 0 as W's rows sum to 0
    return np.concatenate([C, centroid[:, :, None]], axis=2), X, sigma  # eq. 171: t = centroid


def _check_rank3(sigma, n_photos, n_points, func):
    s3 = sigma[2] if len(sigma) > 2 else 0.0
    s4 = sigma[3] if len(sigma) > 3 else 0.0
    if s3 <= _RANK_TOL * sigma[0] or s3 < DEPTH_SIGNAL_RATIO * s4:
        raise DegenerateInput(
            f"{func}: the marks of the {n_points} points seen in all of {n_photos} photos span only a "
            f"plane (singular values {sigma[0]:.4g}, {sigma[1]:.4g}, {s3:.4g}, {s4:.4g}): the points are "
            "coplanar or every photo looks from the same direction; mark points off the plane or add "
            "a photo taken from a different direction"
        )


# --------------------------------------------------------------------------- batched least squares


def _resect(X, x, w):
    """Affine cameras from known points: for each photo ``m``, ``A (2, 4)`` minimising the
    squared error of its marks with weight ``w[m] (N,)`` (bool). Returns ``(A (M, 2, 4), ok)``;
    ``ok`` is False where fewer than 4 points or coplanar points are available.

    Solved in centred form (the translation is the image centroid minus ``C`` times the 3D
    centroid, eq. 171), which keeps the 3 x 3 normal matrices well conditioned.
    """
    wf = w.astype(np.float64)
    count = wf.sum(axis=1)
    safe = np.maximum(count, 1.0)
    shift = X.mean(axis=0)  # a common origin near the points keeps the moments below exact enough
    Xs = X - shift
    X_mean = wf @ Xs / safe[:, None]  # (M, 3)
    x_mean = np.einsum("mn,mnk->mk", wf, x) / safe[:, None]  # (M, 2)
    # Second moments as GEMMs (no (M, N, 3) temporaries): sum_n w (X - Xm)(X - Xm)^T, and
    # sum_n w (x - xm) X^T, which needs no 3D centring because sum_n w (x - xm) = 0.
    outer = (Xs[:, :, None] * Xs[:, None, :]).reshape(-1, 9)
    S_XX = (wf @ outer).reshape(-1, 3, 3) - count[:, None, None] * X_mean[:, :, None] * X_mean[:, None, :]
    dx = (x - x_mean[:, None]) * wf[:, :, None]
    S_xX = np.matmul(dx.transpose(0, 2, 1), Xs)  # (M, 2, 3)
    ok = (count >= MIN_POINTS) & _well_conditioned(S_XX)
    S_XX[~ok] = np.eye(3)
    C = np.linalg.solve(S_XX, S_xX.transpose(0, 2, 1)).transpose(0, 2, 1)  # C S_XX = S_xX
    t = x_mean - np.einsum("mij,mj->mi", C, X_mean + shift)
    return np.concatenate([C, t[:, :, None]], axis=2), ok


def _triangulate(A, x, w):
    """Points from known affine cameras: for each point, ``X (3,)`` minimising the squared
    error of its marks in the photos with ``w[:, n]`` True (2 equations per photo). Returns
    ``(X (N, 3), ok)``; ``ok`` is False for points seen in fewer than 2 photos or in photos
    that all look along one direction (depth undetermined)."""
    wf = w.astype(np.float64)
    C, t = A[:, :, :3], A[:, :, 3]
    gram = np.einsum("mki,mkj->mij", C, C).reshape(len(A), 9)
    H = (wf.T @ gram).reshape(-1, 3, 3)  # sum_m C_m^T C_m
    b = np.einsum("mn,mni->ni", wf, np.matmul(x - t[:, None], C))  # sum_m w C_m^T (x - t_m)
    ok = (w.sum(axis=0) >= 2) & _well_conditioned(H)
    H[~ok] = np.eye(3)
    return np.linalg.solve(H, b[:, :, None])[:, :, 0], ok


def _well_conditioned(S):
    """True where the symmetric ``(..., 3, 3)`` positive semi-definite ``S`` is safely invertible."""
    eig = np.linalg.eigvalsh(S)
    return eig[..., 0] > _CONDITION_TOL * np.maximum(eig[..., -1], 1e-300)


def _sum_squares(A, X, x, w):
    r = (_project(A, X) - x)[w]
    return float(np.sum(r * r))


def _grow(A, X, x, visible, photos, points):
    """Add photos (resection) and points (triangulation) to a partial solution until nothing
    more can be added. ``A``, ``X`` hold the solved rows; ``photos``, ``points`` say which."""
    while True:
        todo_pts = ~points
        if todo_pts.any():
            Xn, ok = _triangulate(A, x, visible & photos[:, None] & todo_pts[None])
            new_pts = todo_pts & ok
            X[new_pts] = Xn[new_pts]
            points = points | new_pts
        else:
            new_pts = todo_pts
        todo_cams = ~photos
        if todo_cams.any():
            An, ok = _resect(X, x, visible & points[None] & todo_cams[:, None])
            new_cams = todo_cams & ok
            A[new_cams] = An[new_cams]
            photos = photos | new_cams
        else:
            new_cams = todo_cams
        if not new_pts.any() and not new_cams.any():
            return A, X, photos, points


def _alternate(A, X, x, w, points, max_rounds, tol):
    """Alternation for missing data: cameras given points, then points given cameras, until the
    sum of squared residuals over the marks ``w`` falls by less than ``tol`` (relative)."""
    w = w & points[None]
    cost = _sum_squares(A, X, x, w)
    floor = 1e-24 * max(int(w.sum()), 1)  # RMS 1e-12 px: nothing left to gain in float64
    for _ in range(max_rounds):
        if cost <= floor:
            break
        An, ok_c = _resect(X, x, w)
        A = np.where(ok_c[:, None, None], An, A)
        Xn, ok_p = _triangulate(A, x, w)
        X = np.where((ok_p & points)[:, None], Xn, X)
        new = _sum_squares(A, X, x, w)
        if cost - new <= tol * cost:
            cost = min(cost, new)
            break
        cost = new
    return A, X


# --------------------------------------------------------------------------- metric upgrade


def _symmetric_rows(a, b):
    """Rows ``r (..., 6)`` with ``a Q b^T = r @ q`` for symmetric ``Q`` stored as
    ``q = (q11, q12, q13, q22, q23, q33)``."""
    return np.stack(
        [
            a[..., 0] * b[..., 0],
            a[..., 0] * b[..., 1] + a[..., 1] * b[..., 0],
            a[..., 0] * b[..., 2] + a[..., 2] * b[..., 0],
            a[..., 1] * b[..., 1],
            a[..., 1] * b[..., 2] + a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 2],
        ],
        axis=-1,
    )


def metric_upgrade_affine(A, X):
    """Upgrade an affine reconstruction of parallel photos to a metric one (up to similarity and
    mirror image): the standard metric constraints of scaled orthographic cameras (square
    pixels, no skew; Tomasi-Kanade 1992, H&Z 18.2.1; not in the lecture notes).

    ``A (M, 2, 4)`` with ``M >= 3``, ``X (N, 3)`` (NaN rows allowed). A scaled orthographic
    camera has 2 x 3 part ``s [r1; r2]`` with orthonormal ``r1``, ``r2``. The affine cameras
    are that times an unknown 3 x 3 ``L`` (eq. 177), so with ``Q = L L^T`` each camera's rows
    ``c1``, ``c2`` satisfy ``c1 Q c1^T = c2 Q c2^T`` (equal scale) and ``c1 Q c2^T = 0``
    (orthogonal rows): 2 linear equations per photo in the 6 entries of ``Q``, solved as a
    homogeneous least-squares problem (smallest singular vector, notes 5.2.2) and scaled so the
    photos' mean squared scale is 1. ``L`` is the Cholesky factor of ``Q``; then
    ``A[:, :, :3] -> A[:, :, :3] L`` and ``X -> L^-1 X``.

    Frame of the result: photo 0 is rotated to ``R = I`` (it looks along +z, image x along the
    world x), the points' centroid is at the origin, and one world unit is the mean pixel
    scale of the photos. What stays undetermined by parallel photos: that rotation and origin
    (a choice), the global scale (a choice: parallel projection gives no absolute size), and a
    **reflection** -- the Necker reversal, the mirror image in depth that fits every mark just as
    well (:func:`necker_reversal` returns the other one). Set them with control points or
    constraints.

    Raises :class:`NotEnoughData` for fewer than 3 photos and :class:`DegenerateInput` when the
    constraints do not fix ``Q`` or give no positive definite ``Q`` (weak or non-orthographic
    geometry; clipping its eigenvalues would only hide a wrong shape).
    """
    func = "metric_upgrade_affine"
    A = np.array(A, dtype=np.float64)
    X = np.array(X, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (2, 4) or not np.isfinite(A).all():
        raise InvalidInput(f"{func}: A must be finite with shape (M, 2, 4), got {A.shape}")
    if X.ndim != 2 or X.shape[1] != 3:
        raise InvalidInput(f"{func}: X must have shape (N, 3), got {X.shape}")
    M = len(A)
    if M < MIN_METRIC_PHOTOS:
        raise NotEnoughData(
            f"{func} needs {MIN_METRIC_PHOTOS} parallel photos for a metric shape, got {M}; two parallel "
            "views leave a one-parameter family of shapes -- add a photo from a different direction"
        )
    C = A[:, :, :3] / np.sqrt(np.mean(A[:, :, :3] ** 2))  # conditioning only: Q is found up to scale
    c1, c2 = C[:, 0], C[:, 1]
    system = np.concatenate([_symmetric_rows(c1, c1) - _symmetric_rows(c2, c2), _symmetric_rows(c1, c2)])
    _, sv, vt = np.linalg.svd(system, full_matrices=True)
    if sv[-2] <= _RANK_TOL * sv[0]:  # a null space of dimension 2 or more: Q not fixed
        raise DegenerateInput(
            f"{func}: the {M} parallel photos do not fix a metric shape (their viewing directions leave "
            "the metric constraints underdetermined); add a photo from a different direction"
        )
    q = vt[-1]
    Q = np.array([[q[0], q[1], q[2]], [q[1], q[3], q[4]], [q[2], q[4], q[5]]])
    scales = 0.5 * (np.einsum("mi,ij,mj->m", c1, Q, c1) + np.einsum("mi,ij,mj->m", c2, Q, c2))
    Q = Q / np.mean(scales)  # mean squared scale 1 (and the sign that makes the scales positive)
    eig = np.linalg.eigvalsh(Q)
    if eig[0] <= _CONDITION_TOL * eig[-1]:
        raise DegenerateInput(
            f"{func}: the parallel photos do not fix a metric shape (no positive definite metric, "
            f"eigenvalues {', '.join(f'{e:.3g}' for e in eig)}); add a photo from a different direction, "
            "or check that the photos are parallel projections with square pixels"
        )
    L = np.linalg.cholesky(Q) * np.sqrt(np.mean(A[:, :, :3] ** 2)) ** -1  # undo the conditioning
    A[:, :, :3] = A[:, :, :3] @ L
    X = X @ np.linalg.inv(L).T  # row by row, so NaN rows (unsolved points) stay NaN rows
    # Frame: photo 0 looks along +z with image x along world x (rotate by its own rotation).
    R0 = orthographic_parameters(A[0]).R
    A[:, :, :3] = A[:, :, :3] @ R0.T
    X = X @ R0.T
    return _centre(A, X)


def _centre(A, X):
    """Move the origin to the centroid of the solved points (the translations follow)."""
    solved = np.isfinite(X).all(axis=1)
    centroid = X[solved].mean(axis=0)
    A = A.copy()
    A[:, :, 3] += A[:, :, :3] @ centroid
    return A, X - centroid


# --------------------------------------------------------------------------- the public solver


def factorize_affine(x, visible=None, metric=False, *, refine=True, max_rounds=200, tol=1e-10):
    """Parallel cameras and 3D points from marks in parallel-projection photos (Tomasi-Kanade
    factorisation, notes 4.3-4.4; missing marks and metric upgrade as in the module docstring).

    Parameters: ``x (M, N, 2)`` pixel marks of N points in M photos; ``visible (M, N)`` bool
    (default: the finite entries of ``x``; entries not visible are ignored, NaN or not);
    ``metric``: upgrade to a metric shape (:func:`metric_upgrade_affine`; needs 3 photos).
    Keyword ``refine``: with missing marks, alternate least squares over all visible marks
    (up to ``max_rounds`` rounds, until the squared error falls by less than ``tol``
    relative); without missing marks the factorisation is already the least-squares optimum.

    Returns ``(A (M, 2, 4), X (N, 3))`` with ``x ~ A @ [X; 1]`` (contract). ``metric=False``:
    an affine reconstruction, in the frame of the factorisation with the points' centroid at
    the origin -- it equals the true shape up to an unknown affine map ``X -> T X + b``
    (notes 4.4, eq. 180). ``metric=True``: up to rotation, scale, translation and mirror image
    (see :func:`metric_upgrade_affine` for the frame chosen). A point marked in fewer than 2
    photos (or only in photos looking along one direction) gets a NaN row, as in
    ``triangulate``.

    Raises :class:`InvalidInput` (bad shapes, a NaN mark flagged visible), :class:`NotEnoughData`
    (fewer than 2 photos or 4 points, a photo with fewer than 4 marks -- named --, no 4 points
    marked in the same 2 photos, a photo sharing fewer than 4 points with the rest) and
    :class:`DegenerateInput` (the marks span a plane: coplanar points or a single viewing
    direction; for ``metric=True``, geometry that fixes no metric shape).
    """
    func = "factorize_affine"
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, int | np.integer) or max_rounds < 0:
        raise InvalidInput(f"{func}: max_rounds must be a whole number >= 0, got {max_rounds!r}")
    if not np.isfinite(tol) or tol < 0:
        raise InvalidInput(f"{func}: tol must be a finite number >= 0, got {tol!r}")
    x, visible = _check_marks(x, visible, func)
    _check_counts(visible, func)
    M, N = visible.shape
    block = complete_block(visible)
    if block is None:
        shared = visible.astype(np.int64) @ visible.T.astype(np.int64)
        np.fill_diagonal(shared, -1)
        i, j = np.unravel_index(np.argmax(shared), shared.shape)
        raise NotEnoughData(
            f"{func} needs {MIN_POINTS} points marked in the same {MIN_PHOTOS} photos to start; the best "
            f"pair, photos {i} and {j}, shares {shared[i, j]}; mark more points in both"
        )
    photos, points = block
    A0, X0, sigma = _factorize_complete(x[np.ix_(photos, points)])
    _check_rank3(sigma, int(photos.sum()), int(points.sum()), func)
    A = np.zeros((M, 2, 4))
    X = np.zeros((N, 3))
    A[photos], X[points] = A0, X0
    complete = bool(visible.all())
    if not complete:
        A, X, photos, points = _grow(A, X, x, visible, photos, points)
        if not photos.all():
            lonely = np.flatnonzero(~photos)
            seen = (visible[lonely] & points[None]).sum(axis=1)
            names = ", ".join(f"photo {i} ({k} usable)" for i, k in zip(lonely[:5], seen[:5], strict=True))
            raise NotEnoughData(
                f"{func}: cannot place {len(lonely)} photo(s), each needs {MIN_POINTS} marked points (not "
                f"coplanar) that are also placed through other photos: {names}; mark more points shared "
                "with the other photos"
            )
        if refine:
            A, X = _alternate(A, X, x, visible, points, max_rounds, tol)
    X[~points] = np.nan
    if metric:
        return metric_upgrade_affine(A, X)
    return (A, X) if complete else _centre(A, X)
