"""Panoramas from a camera turning about its centre: pairwise and global rotation solves.

Notes 1.3-1.8: photos taken from one standpoint are related by ``x_b ~ K_b R_b R_a^-1 K_a^-1 x_a``
(eq. 33). Here every photo ``j`` has a rotation ``R_j`` (world -> camera, the contract's camera
frame: +z forward, x right, y down), a focal length ``f_j`` in pixels, an optional radial term
``k1`` and a principal point held fixed at the image centre ``(W / 2, H / 2)`` (it is not
observable from a rotating camera with any accuracy, and photos are rarely cropped off-centre).
All camera centres are the world origin (``t = 0``).

* :func:`pairwise_rotations` - for each pair of photos with at least 4 shared marks, the
  homography (``fit_homography``, notes 1.8) and from it the focal length and relative rotation
  (``focal_from_homography``, ``rotation_from_homography``, eq. 33); with ``single_axis=True``
  the pan angle of 1.4.1-1.4.2 (``estimate_pan_angle``) instead.
* :func:`solve_rotations` - the global solve: rotations chained along a maximum-weight spanning
  tree of the pair graph (weight = shared marks), then a rotation-only bundle adjustment
  (returns a :class:`PanoramaSolution`).

Bundle adjustment (beyond the notes, which stop at pairs; Szeliski & Shum 1997, Brown & Lowe
2007, "Automatic panoramic image stitching using invariant features", section 4): each marked
point is a *direction* ``d_p`` (a unit vector, 2 degrees of freedom: its current value plus a
tangent-plane update ``d = normalise(d0 + a e1 + b e2)``), and the residual of a mark is the
pixel distance between the mark and the projection of ``d_p`` into its photo,
``f * distort(R_j d_p) + c``. Parameters: a rotation increment per photo
(``R_j = exp([w_j]x) R_j0``; photo 0 fixed - the gauge: world = photo 0's camera frame), the
log focal length per focal group, optionally ``k1`` per group, and the point directions. Because
every mark is compared to one direction per point, there is no chain of pairwise estimates: a
360 degree set closes without a seam (the loop closure is in the cost). Solved by
``scipy.optimize.least_squares`` (trust-region reflective with LSMR steps, ``x_scale="jac"``)
with an analytic sparse Jacobian (the rotation increments through the left Jacobian of SO(3);
checked against finite differences); robust losses by iteratively re-weighted least squares.

The start: a homography per pair of photos sharing >= 4 marks, a focal length from each
(``focal_from_homography``), and rotations chained from photo 0 along the maximum-weight
spanning tree of the pair graph. Since pairwise focal estimates are fragile (lens distortion,
little rotation, few marks), the start is the best - by the RMS of the marks about their mean
rays - of the median pairwise estimate and 25 focal lengths from ``max(W, H) / 4`` to
``4 max(W, H)``.

A set that is not a pure rotation (the camera moved: parallax) leaves a residual well above the
marking noise after this solve; :func:`solve_rotations` then fits the general two-view model
(a fundamental matrix, notes 2) to the worst pair and, when that fits, reports parallax naming
the pair (a warning, or :class:`DegenerateInput` with ``strict=True``).
"""

from dataclasses import dataclass, field, replace

import numpy as np

from .camera import Camera
from .distortion import undistort
from .errors import Cancelled, DegenerateInput, InvalidInput, NotEnoughData, SolverError
from .homography import fit_homography
from .rotating_camera import estimate_pan_angle, focal_from_homography, rotation_about_y, rotation_from_homography
from .linalg import skew
from .so3 import left_jacobian, rotation_from_vector

MIN_PAIR_MARKS = 4


# --------------------------------------------------------------------------------------------
# Input


@dataclass
class RotatingSet:
    """Marks of a rotating set as arrays: ``obs_photo (K,)``, ``obs_point (K,)`` ints,
    ``obs_xy (K, 2)`` pixels, ``sizes (M, 2)`` image ``(width, height)``, ``focal_groups (M,)``
    ints (photos with one value share a focal length), ``focal_guess (G,)`` (NaN = unknown)."""

    obs_photo: np.ndarray
    obs_point: np.ndarray
    obs_xy: np.ndarray
    sizes: np.ndarray
    focal_groups: np.ndarray
    focal_guess: np.ndarray
    photo_names: list
    point_names: list

    @property
    def n_photos(self):
        return len(self.sizes)

    @property
    def n_points(self):
        return len(self.point_names)


def rotating_set_from_marks(obs_photo, obs_point, obs_xy, image_sizes, *, focal_groups=None, focal=None,
                            photo_names=None, point_names=None):
    """Check arrays of marks (see :class:`RotatingSet`) and return a :class:`RotatingSet`.

    ``image_sizes (M, 2)`` are ``(width, height)`` in pixels; ``focal_groups`` defaults to one
    group for all photos; ``focal`` is an optional starting (or known) focal length in pixels,
    a number or one per group.
    """
    func = "solve_rotations"
    sizes = np.asarray(image_sizes, dtype=np.float64)
    if sizes.ndim != 2 or sizes.shape[1] != 2 or not np.all(np.isfinite(sizes)) or np.any(sizes <= 0):
        raise InvalidInput(f"{func}: image_sizes must be (M, 2) positive (width, height), got shape {sizes.shape}")
    m = len(sizes)
    obs_xy = np.asarray(obs_xy, dtype=np.float64).reshape(-1, 2)
    obs_photo = np.asarray(obs_photo).astype(np.intp).ravel()
    obs_point = np.asarray(obs_point).astype(np.intp).ravel()
    if not (len(obs_xy) == len(obs_photo) == len(obs_point)):
        raise InvalidInput(f"{func}: obs_photo, obs_point and obs_xy need one row per mark; got "
                           f"{len(obs_photo)}, {len(obs_point)} and {len(obs_xy)}")
    if not np.all(np.isfinite(obs_xy)):
        raise InvalidInput(f"{func}: obs_xy contains NaN or infinite pixel coordinates; remove those marks")
    if len(obs_photo) and (obs_photo.min() < 0 or obs_photo.max() >= m):
        raise InvalidInput(f"{func}: obs_photo must index the {m} photos of image_sizes")
    if len(obs_point) and obs_point.min() < 0:
        raise InvalidInput(f"{func}: obs_point must be non-negative point indices")
    n = int(obs_point.max()) + 1 if len(obs_point) else 0
    key = obs_photo.astype(np.int64) * max(n, 1) + obs_point
    if len(np.unique(key)) != len(key):
        raise InvalidInput(f"{func}: a point is marked twice on one photo; delete one of the marks")
    groups = np.zeros(m, dtype=np.intp) if focal_groups is None else np.asarray(focal_groups).astype(np.intp).ravel()
    if groups.shape != (m,):
        raise InvalidInput(f"{func}: focal_groups must have one entry per photo ({m}), got {groups.shape}")
    _, groups = np.unique(groups, return_inverse=True)
    n_groups = int(groups.max()) + 1
    guess = np.full(n_groups, np.nan)
    if focal is not None:
        f = np.asarray(focal, dtype=np.float64).ravel()
        if f.size not in (1, n_groups) or not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise InvalidInput(
                f"{func}: focal must be a positive number of pixels (or one per focal group), got {focal!r}"
            )
        guess = np.broadcast_to(f, (n_groups,)).copy()
    names = list(photo_names) if photo_names is not None else [f"photo {i}" for i in range(m)]
    pnames = list(point_names) if point_names is not None else [f"point {i}" for i in range(n)]
    if len(pnames) < n:
        raise InvalidInput(f"{func}: point_names has {len(pnames)} names but marks index {n} points")
    return RotatingSet(obs_photo, obs_point, obs_xy, sizes, groups, guess, names, pnames)


def rotating_set_from_project(project, *, shared_focal=True):
    """A :class:`RotatingSet` from a project (dict, path or :class:`~.project.Project`).

    Photos of one camera group share a focal length when ``shared_focal`` (else one each);
    a group's ``focal_px`` is the starting value.
    """
    from .project import Project, load_project

    proj = project if isinstance(project, Project) else load_project(project)
    group_names = [p.camera for p in proj.photos]
    if shared_focal:
        unique = list(dict.fromkeys(group_names))
        groups = np.array([unique.index(g) for g in group_names], dtype=np.intp)
        focal = [proj.cameras[g].focal_px for g in unique]
    else:
        groups = np.arange(len(proj.photos))
        focal = [proj.cameras[g].focal_px for g in group_names]
    focal_arr = np.array([np.nan if f is None else f for f in focal], dtype=np.float64)
    rs = rotating_set_from_marks(
        proj.marks_photo, proj.marks_point, proj.marks_xy,
        [(p.width, p.height) for p in proj.photos], focal_groups=groups,
        photo_names=[p.name for p in proj.photos], point_names=proj.point_names,
    )
    rs.focal_guess = focal_arr
    return rs


def _shared_marks(rs):
    """Dense ``(M, N)`` table of mark rows (-1 where the photo has no mark of the point)."""
    table = np.full((rs.n_photos, rs.n_points), -1, dtype=np.intp)
    table[rs.obs_photo, rs.obs_point] = np.arange(len(rs.obs_photo))
    return table


def _pairs_with_counts(table):
    """``[(i, j, count)]`` for ``i < j``, counts of points marked on both photos."""
    seen = (table >= 0).astype(np.float64)
    counts = seen @ seen.T
    i, j = np.triu_indices(len(table), 1)
    keep = counts[i, j] > 0
    return [(int(a), int(b), int(c)) for a, b, c in zip(i[keep], j[keep], counts[i, j][keep], strict=True)]


# --------------------------------------------------------------------------------------------
# Pairwise estimates


@dataclass
class PairEstimate:
    """One pair of photos ``i < j``: shared marks, ``H`` with ``x_j ~ H x_i``, the focal estimate
    (NaN if not observable) and the relative rotation ``R`` (``x_j_cam = R x_i_cam``)."""

    i: int
    j: int
    count: int
    H: np.ndarray | None = None
    focal: float = np.nan
    R: np.ndarray | None = None
    error: str = ""


def _intrinsics(f, size):
    return np.array([[f, 0.0, size[0] / 2.0], [0.0, f, size[1] / 2.0], [0.0, 0.0, 1.0]])


def pairwise_rotations(rs, focal=None, *, single_axis=False, min_marks=MIN_PAIR_MARKS):
    """Pairwise estimates (:class:`PairEstimate` list) for every pair with ``>= min_marks`` shared marks.

    ``rs`` a :class:`RotatingSet`. ``focal (M,)`` known focal lengths (NaN or ``None``: the
    rotation is not computed, only ``H`` and the focal estimate). General case (notes 1.7-1.8):
    ``H`` by ``fit_homography``, the focal length by ``focal_from_homography`` (same focal when
    the photos are in one focal group) and ``R`` by ``rotation_from_homography`` (eq. 33).
    ``single_axis=True`` (notes 1.4.1-1.4.2): ``R = R_Y(theta)`` with ``theta`` from
    ``estimate_pan_angle`` on the normalised marks (needs ``focal``; at least 1 shared mark).
    Failures of one pair are kept in its ``error`` field, not raised.
    """
    table = _shared_marks(rs)
    out = []
    centres = rs.sizes / 2.0
    for i, j, count in _pairs_with_counts(table):
        if count < (1 if single_axis else min_marks):
            continue
        both = (table[i] >= 0) & (table[j] >= 0)
        xi, xj = rs.obs_xy[table[i, both]], rs.obs_xy[table[j, both]]
        est = PairEstimate(i, j, count)
        have_f = focal is not None and np.isfinite(focal[i]) and np.isfinite(focal[j])
        try:
            if single_axis:
                if not have_f:
                    raise NotEnoughData("single-axis pan angles need the focal length")
                K_i, K_j = _intrinsics(focal[i], rs.sizes[i]), _intrinsics(focal[j], rs.sizes[j])
                theta = estimate_pan_angle(xi, xj, K_i, K2=K_j)
                est.R = rotation_about_y(theta)
            else:
                est.H = fit_homography(xi, xj)
                try:
                    same = rs.focal_groups[i] == rs.focal_groups[j]
                    fr = focal_from_homography(est.H, centres[i], principal_point2=centres[j], same_focal=bool(same))
                    est.focal = float(fr) if np.ndim(fr) == 0 else float(np.sqrt(fr[0] * fr[1]))
                except SolverError as exc:
                    est.error = str(exc)
                if have_f:
                    K_i, K_j = _intrinsics(focal[i], rs.sizes[i]), _intrinsics(focal[j], rs.sizes[j])
                    est.R = rotation_from_homography(est.H, K_i, K_j)
        except SolverError as exc:
            est.error = str(exc)
        out.append(est)
    return out


def maximum_spanning_tree(n, edges):
    """Prim's algorithm on ``edges [(i, j, weight)]``: ``[(parent, child)]`` in visiting order
    from photo 0, and the set of reached nodes."""
    adj = {k: [] for k in range(n)}
    for i, j, w in edges:
        adj[i].append((w, j))
        adj[j].append((w, i))
    reached, order = {0}, []
    frontier = [(w, 0, j) for w, j in adj[0]]
    while frontier:
        best = max(range(len(frontier)), key=lambda k: frontier[k][0])
        w, parent, child = frontier.pop(best)
        if child in reached:
            continue
        reached.add(child)
        order.append((parent, child))
        frontier.extend((w2, child, k) for w2, k in adj[child] if k not in reached)
    return order, reached


def _pair_rotation(rs, p, f_photo):
    """``R`` of pair ``p`` from its homography and focal lengths, or None if that fails."""
    try:
        K_i, K_j = _intrinsics(f_photo[p.i], rs.sizes[p.i]), _intrinsics(f_photo[p.j], rs.sizes[p.j])
        return rotation_from_homography(p.H, K_i, K_j)
    except SolverError:
        return None


def _chain_rotations(rs, pairs, f_photo, *, single_axis=False):
    """Rotations ``(M, 3, 3)`` chained from photo 0 along the maximum spanning tree (weight: shared
    marks) of the pairs whose relative rotation is known (from ``H`` and ``f_photo``, or ``p.R``)."""
    m = rs.n_photos
    usable = [p for p in pairs if (p.R is not None if single_axis else p.H is not None)]
    while True:
        order, reached = maximum_spanning_tree(m, [(p.i, p.j, p.count) for p in usable])
        rel, failed = {}, []
        for parent, child in order:  # only the tree's rotations are needed: M - 1 of them
            key = (min(parent, child), max(parent, child))
            p = next(q for q in usable if (q.i, q.j) == key)
            R = p.R if single_axis else _pair_rotation(rs, p, f_photo)
            if R is None:
                failed.append(p)
            rel[key] = (R, p.count)
        if not failed:
            break
        usable = [p for p in usable if p not in failed]
    if len(reached) < m:
        missing = [rs.photo_names[k] for k in range(m) if k not in reached]
        need = 1 if single_axis else MIN_PAIR_MARKS
        raise NotEnoughData(
            f"solve_rotations: photos {', '.join(map(repr, missing))} share fewer than {need} marks with the photos "
            f"linked to {rs.photo_names[0]!r}; mark at least {need} points in common with a neighbouring photo"
        )
    R0 = np.tile(np.eye(3), (m, 1, 1))
    for parent, child in order:
        R = rel[(min(parent, child), max(parent, child))][0]
        R_rel = R if parent < child else R.T  # x_child_cam = R_rel x_parent_cam
        R0[child] = R_rel @ R0[parent]
    return R0


def _start_rms(rs, R, f_photo, pp, n_points):
    """RMS (pixels) of the marks about the projections of their mean rays: a start's quality."""
    k1 = np.zeros(rs.n_photos)
    d = _mean_directions(rs, R, f_photo, pp, k1, n_points)
    ok = np.isfinite(d[rs.obs_point, 0])
    if not ok.any():
        return np.inf
    c = rs.obs_photo[ok]
    x = _project(R[c], d[rs.obs_point[ok]], f_photo[c], pp[c], k1[c])
    xc_z = np.einsum("kj,kj->k", R[c][:, 2], d[rs.obs_point[ok]])
    err = np.sum((x - rs.obs_xy[ok]) ** 2, axis=1)
    err[xc_z <= 0] = 1e12  # behind the camera: a wrong start
    return float(np.sqrt(np.mean(err)))


# --------------------------------------------------------------------------------------------
# Global solve


@dataclass
class PanoramaSolution:
    """Result of :func:`solve_rotations`.

    ``rotations (M, 3, 3)`` world -> camera (world = photo 0's camera frame, all centres at
    the origin); ``focals (M,)`` pixels; ``principal_points (M, 2)`` fixed at the image centres;
    ``k1 (M,)`` (zeros unless refined); ``sizes (M, 2)`` (width, height). ``directions (N, 3)``
    the solved unit ray of every point (NaN for points marked on fewer than 2 photos).
    ``residuals (K, 2)`` per mark (projection - mark, pixels; NaN for marks of points marked
    once), ``rms`` the root mean square of the residual *distances* over all used marks (for
    Gaussian noise of sigma px per coordinate, about ``sigma sqrt(2)`` less what the rays
    absorb), ``initial_rms`` the same at the start, ``photo_rms (M,)``,
    ``pair_rms {(i, j): rms}`` the transfer error of the shared marks of each pair under the
    solution (photo i -> photo j and back, averaged), ``worst_pair`` and ``parallax`` (True
    when the set was judged not to be a pure rotation), ``warnings`` strings for the user,
    ``focal_sigma (M,)`` the standard deviation of each photo's focal length (pixels, from the
    Jacobian at the solution; NaN when the focal length was held fixed).
    """

    photo_names: list
    rotations: np.ndarray
    focals: np.ndarray
    principal_points: np.ndarray
    k1: np.ndarray
    sizes: np.ndarray
    directions: np.ndarray
    residuals: np.ndarray
    rms: float
    initial_rms: float
    photo_rms: np.ndarray
    pair_rms: dict
    worst_pair: tuple | None
    parallax: bool
    iterations: int
    stop_reason: str
    warnings: list = field(default_factory=list)
    pairs: list = field(default_factory=list)
    focal_sigma: np.ndarray | None = None

    def K(self, i):
        """Intrinsic matrix of photo ``i``."""
        f, (cx, cy) = self.focals[i], self.principal_points[i]
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def cameras(self):
        """One contract :class:`~.camera.Camera` per photo, centres at the origin."""
        return [
            Camera(self.K(i), self.rotations[i], np.zeros(3), (float(self.k1[i]),) if self.k1[i] else (),
                   int(self.sizes[i, 0]), int(self.sizes[i, 1]))
            for i in range(len(self.rotations))
        ]

    def to_dict(self):
        """A JSON-ready summary in the spirit of the contract's result document: per photo
        ``K``, ``R``, ``t`` (zero), ``dist``, ``rms``; ``summary`` with ``rms``, ``warnings``,
        ``parallax``, ``worst_pair`` (names) and its transfer error."""
        photos = []
        for i, name in enumerate(self.photo_names):
            photos.append({
                "name": name, "solved": True, "K": self.K(i).tolist(), "R": self.rotations[i].tolist(),
                "t": [0.0, 0.0, 0.0], "dist": [float(self.k1[i])] if self.k1[i] else [],
                "rms": None if not np.isfinite(self.photo_rms[i]) else float(self.photo_rms[i]),
            })
        worst = None if self.worst_pair is None else [self.photo_names[k] for k in self.worst_pair]
        return {
            "format": "epipole-panorama", "version": 1, "photos": photos,
            "summary": {
                "rms": self.rms, "initial_rms": self.initial_rms, "parallax": self.parallax, "worst_pair": worst,
                "worst_pair_rms": None if self.worst_pair is None else self.pair_rms[self.worst_pair],
                "warnings": list(self.warnings), "iterations": self.iterations, "stop_reason": self.stop_reason,
            },
        }


def _rays_from_pixels(xy, f, pp, k1):
    """Unit camera-frame rays ``(K, 3)`` of pixels ``xy (K, 2)`` (per-row ``f, pp, k1``)."""
    xn = (xy - pp) / f[:, None]
    if np.any(k1 != 0):
        # undistort works per coefficient set; k1 differs per row only by photo group
        out = np.empty_like(xn)
        for value in np.unique(k1):
            sel = k1 == value
            out[sel] = undistort(xn[sel], (float(value),)) if value else xn[sel]
        xn = out
    rays = np.concatenate([xn, np.ones((len(xn), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _project(R_obs, d, f, pp, k1):
    """Pixels ``(K, 2)`` of directions ``d (K, 3)`` through rotations ``R_obs (K, 3, 3)``."""
    xc = np.einsum("kij,kj->ki", R_obs, d)
    z = np.maximum(xc[:, 2], 1e-9)  # behind the camera only far from the solution: keep finite
    xn = xc[:, :2] / z[:, None]
    r2 = np.einsum("ki,ki->k", xn, xn)
    return xn * (f * (1.0 + k1 * r2))[:, None] + pp


def _tangent_bases(d):
    """Two unit vectors ``(N, 3)`` each, orthogonal to ``d (N, 3)`` and to each other."""
    helper = np.zeros_like(d)
    helper[np.arange(len(d)), np.argmin(np.abs(d), axis=1)] = 1.0
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(d, e1)


def _mean_directions(rs, rotations, f, pp, k1, n_points):
    """Mean world ray of every point over its marks (NaN where fewer than 2 marks)."""
    idx = rs.obs_photo
    rays_cam = _rays_from_pixels(rs.obs_xy, f[idx], pp[idx], k1[idx])
    rays_world = np.einsum("kji,kj->ki", rotations[idx], rays_cam)  # R^T ray
    total = np.zeros((n_points, 3))
    np.add.at(total, rs.obs_point, rays_world)
    count = np.bincount(rs.obs_point, minlength=n_points)
    norm = np.linalg.norm(total, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = total / norm
    d[(count < 2) | (norm[:, 0] < 1e-12)] = np.nan
    return d


def _pair_transfer_rms(rs, table, rotations, f, pp, k1):
    """``{(i, j): rms}`` of the symmetric transfer error of each pair's shared marks."""
    out = {}
    rays = _rays_from_pixels(rs.obs_xy, f[rs.obs_photo], pp[rs.obs_photo], k1[rs.obs_photo])
    for i, j, _ in _pairs_with_counts(table):
        both = (table[i] >= 0) & (table[j] >= 0)
        ri, rj = table[i, both], table[j, both]
        errs = []
        for a, b, ra, rb in ((i, j, ri, rj), (j, i, rj, ri)):
            d = rays[ra] @ rotations[a]  # world rays (R_a^T ray as rows)
            R_b = np.broadcast_to(rotations[b], (len(ra), 3, 3))
            x = _project(R_b, d, np.full(len(ra), f[b]), pp[b], np.full(len(ra), k1[b]))
            errs.append(np.sum((x - rs.obs_xy[rb]) ** 2, axis=1))
        out[(i, j)] = float(np.sqrt(np.mean(np.concatenate(errs))))
    return out


def _initial_focals(rs, pairs, default_scale=1.0):
    """Starting focal per group: the given one, else the median of the pairwise estimates
    within the group (and over all pairs if the group has none), else ``max(W, H)``."""
    n_groups = len(rs.focal_guess)
    out = rs.focal_guess.copy()
    warnings = []
    all_estimates = [p.focal for p in pairs if np.isfinite(p.focal)]
    for g in range(n_groups):
        if np.isfinite(out[g]):
            continue
        members = set(np.flatnonzero(rs.focal_groups == g).tolist())
        within = [p.focal for p in pairs if np.isfinite(p.focal) and p.i in members and p.j in members]
        if within:
            out[g] = float(np.median(within))
        elif all_estimates:
            out[g] = float(np.median(all_estimates))
        else:
            out[g] = float(default_scale * rs.sizes[list(members)].max())
            warnings.append(
                f"no pair of photos determines the focal length of group {g} (too little rotation between "
                f"photos?); started from {out[g]:.0f} px"
            )
    return out, warnings


def _check_parallax(rs, table, pair_rms, threshold_px):
    """``(message, is_parallax)`` for the worst pair: does a fundamental matrix fit it?"""
    from .fundamental import fit_fundamental, sampson_distance

    (i, j), worst = max(pair_rms.items(), key=lambda kv: kv[1])
    both = (table[i] >= 0) & (table[j] >= 0)
    names = f"{rs.photo_names[i]!r} - {rs.photo_names[j]!r}"
    general = None
    if both.sum() >= 8:
        xi, xj = rs.obs_xy[table[i, both]], rs.obs_xy[table[j, both]]
        try:
            F = fit_fundamental(xi, xj)
            general = float(np.sqrt(np.mean(sampson_distance(F, xi, xj) ** 2)))
        except SolverError:
            general = None
    if general is not None and general < 0.5 * threshold_px:
        return (
            f"solve_rotations: the marks do not fit a camera turning about one centre: transfer error "
            f"{worst:.3g} px RMS on the worst pair {names}, while a general two-view model (fundamental "
            f"matrix) fits that pair to {general:.3g} px - the camera moved between the photos (parallax). "
            "Turn the camera about its lens's entrance pupil (a panoramic head), mark only distant points, "
            "or reconstruct the scene instead of building a panorama",
            True,
        )
    return (
        f"solve_rotations: the marks fit a rotating camera badly: transfer error {worst:.3g} px RMS on "
        f"the worst pair {names}" + ("" if general is None else f" (a general two-view model: {general:.3g} px)")
        + "; check the marks of these photos for mistakes",
        False,
    )


def _focal_uncertainty(J, res, o_f, n_groups, n_par):
    """Standard deviations ``(G,)`` of the log focal lengths: ``sigma^2 [(J^T J)^-1]_ff`` with the
    noise ``sigma^2`` estimated from the residuals (Hartley & Zisserman A6.4); inf if singular."""
    from scipy.sparse import identity
    from scipy.sparse.linalg import splu

    dof = max(res.size - n_par, 1)
    sigma2 = float(np.sum(res**2)) / dof
    N = (J.T @ J).tocsc()
    scale = max(float(N.diagonal().max()), 1e-300)
    try:
        lu = splu((N + identity(n_par, format="csc") * (1e-12 * scale)).tocsc())
        rhs = np.zeros((n_par, n_groups))
        rhs[o_f + np.arange(n_groups), np.arange(n_groups)] = 1.0
        cov = lu.solve(rhs)[o_f + np.arange(n_groups), np.arange(n_groups)]
    except RuntimeError:  # exactly singular
        return np.full(n_groups, np.inf)
    with np.errstate(invalid="ignore"):
        out = np.sqrt(np.maximum(cov, 0.0) * sigma2)
    out[~np.isfinite(out) | (cov < 0)] = np.inf
    return out


def _robust_weights(z, loss):
    """IRLS weights ``rho'(z^2)`` of SciPy's losses at scaled residual distances ``z``."""
    z2 = z * z
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.maximum(z, 1e-300))
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z2)
    if loss == "cauchy":
        return 1.0 / (1.0 + z2)
    return 1.0 / (1.0 + z2 * z2)  # arctan


def solve_rotations(project=None, *, marks=None, shared_focal=True, refine_focal=True, refine_k1=False,
                    focal=None, single_axis=False, loss="linear", loss_scale=1.0, max_iterations=100,
                    noise_px=0.5, parallax_threshold_px=None, strict=False, progress=None, cancel=None):
    """Rotations, focal length(s) and optionally ``k1`` of a rotating set; a :class:`PanoramaSolution`.

    Give either ``project`` (a project dict, path or :class:`~.project.Project`: its photos are
    taken to share one centre) or ``marks = (obs_photo, obs_point, obs_xy, image_sizes)`` arrays
    (or a :class:`RotatingSet`). ``shared_focal``: photos of one camera group (all photos for
    ``marks``) share one focal length, else one per photo. ``focal``: starting focal in pixels
    (number or one per group; from the project's ``focal_px`` otherwise); ``refine_focal=False``
    holds it fixed (then it must be known). ``refine_k1`` adds the radial term per group.
    ``single_axis``: all photos turn about photo 0's y axis (a levelled tripod, notes 1.4):
    one pan angle per photo, initialised by ``estimate_pan_angle``; needs ``focal``.
    ``loss`` one of SciPy's ``"linear"``, ``"huber"``, ``"soft_l1"``, ``"cauchy"``,
    ``"arctan"`` with ``loss_scale`` in pixels (of a mark's residual distance), solved by
    iteratively re-weighted least squares (``"huber"`` resists a few wrong marks).
    Principal points are the image centres, fixed.

    After the solve, an RMS above ``parallax_threshold_px`` (default ``max(2, 4 noise_px)``)
    adds a warning - naming the worst pair and whether a general two-view model fits it
    (parallax) - and sets ``parallax``; ``strict=True`` raises :class:`DegenerateInput` instead.

    ``progress(fraction, message)`` and ``cancel() -> bool`` callables as in the contract's
    ``bundle_adjust`` (checked at every cost evaluation; ``cancel`` raises :class:`Cancelled`).

    Raises :class:`NotEnoughData` if a photo is not linked to photo 0 by pairs sharing at least
    4 marks (1 for ``single_axis``), :class:`InvalidInput` for bad arrays or options.
    """
    func = "solve_rotations"
    if loss not in ("linear", "huber", "soft_l1", "cauchy", "arctan"):
        raise InvalidInput(f"{func}: loss must be one of linear, huber, soft_l1, cauchy, arctan; got {loss!r}")
    if isinstance(marks, RotatingSet):
        rs = marks
    elif marks is not None:
        if len(marks) != 4:
            raise InvalidInput(f"{func}: marks must be (obs_photo, obs_point, obs_xy, image_sizes)")
        m = len(np.asarray(marks[3]).reshape(-1, 2))
        rs = rotating_set_from_marks(*marks, focal_groups=None if shared_focal else np.arange(m))
    elif project is not None:
        rs = rotating_set_from_project(project, shared_focal=shared_focal)
    else:
        raise InvalidInput(f"{func}: give a project or marks=(obs_photo, obs_point, obs_xy, image_sizes)")
    if focal is not None:  # overrides the project's focal_px or the set's own guess
        f = np.asarray(focal, dtype=np.float64).ravel()
        if f.size not in (1, len(rs.focal_guess)) or not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise InvalidInput(f"{func}: focal must be a positive number of pixels (or one per focal group), "
                               f"got {focal!r}")
        rs = replace(rs, focal_guess=np.broadcast_to(f, rs.focal_guess.shape).copy())
    m, n = rs.n_photos, rs.n_points
    if m < 2:
        raise NotEnoughData(f"{func} needs 2 photos, got {m}")
    pp = rs.sizes / 2.0
    groups = rs.focal_groups
    n_groups = len(rs.focal_guess)
    warnings = []
    if not refine_focal and not np.all(np.isfinite(rs.focal_guess)):
        raise InvalidInput(f"{func}: refine_focal=False needs the focal length of every group (focal=...)")
    if single_axis and not np.all(np.isfinite(rs.focal_guess)):
        raise InvalidInput(f"{func}: single_axis=True needs the focal length (focal=...) to measure pan angles")

    # ---- pairwise estimates, starting focal, spanning tree of rotations
    table = _shared_marks(rs)
    k1_group = np.zeros(n_groups)
    if single_axis:
        f_group = rs.focal_guess.copy()
        pairs = pairwise_rotations(rs, f_group[groups], single_axis=True)
        R0 = _chain_rotations(rs, pairs, None, single_axis=True)
    else:
        pairs = pairwise_rotations(rs)  # homographies and focal estimates
        f_group, w = _initial_focals(rs, pairs)
        # Pairwise focal estimates are fragile (little rotation, lens distortion, few marks), so
        # the start is the best, by the RMS of the marks about their mean rays, of that estimate
        # and a log-spaced range of focal lengths (unknown groups only): one chain of rotations
        # each, cheap next to the bundle adjustment.
        candidates = [f_group]
        unknown = ~np.isfinite(rs.focal_guess)
        if unknown.any():
            base = np.array([rs.sizes[groups == g].max() for g in range(n_groups)])
            for scale in np.geomspace(0.25, 4.0, 25):
                candidates.append(np.where(unknown, scale * base, f_group))
        best, failure = None, None
        for cand in candidates:
            try:
                R_c = _chain_rotations(rs, pairs, cand[groups])
            except NotEnoughData as exc:
                failure = exc
                continue
            score = _start_rms(rs, R_c, cand[groups], pp, n)
            if best is None or score < best[0]:
                best = (score, cand, R_c)
        if best is None:
            raise failure
        if best[1] is candidates[0]:
            warnings += w  # only then is "started from ..." true
        _, f_group, R0 = best
        for p in pairs:  # keep the rotations of the chosen start in the reported pairs
            if p.H is not None:
                p.R = _pair_rotation(rs, p, f_group[groups])
    f_photo = f_group[groups]

    # ---- bundle adjustment
    seen = np.bincount(rs.obs_point, minlength=n)
    good_pt = seen >= 2
    keep = good_pt[rs.obs_point]
    obs_c, obs_p, obs_xy = rs.obs_photo[keep], rs.obs_point[keep], rs.obs_xy[keep]
    pt_ids = np.flatnonzero(good_pt)
    pt_index = np.full(n, -1, dtype=np.intp)
    pt_index[pt_ids] = np.arange(len(pt_ids))
    obs_q = pt_index[obs_p]
    d0 = _mean_directions(rs, R0, f_photo, pp, k1_group[groups], n)[pt_ids]
    e1, e2 = _tangent_bases(d0)
    nq, k = len(pt_ids), len(obs_c)

    n_rot = 1 if single_axis else 3
    free = np.arange(1, m)
    theta0 = np.zeros(m)
    if single_axis:  # absolute pan angles: R_j = R_Y(theta_j), photo 0 at 0
        theta0 = np.arctan2(R0[:, 0, 2], R0[:, 0, 0])
    n_fgroups = n_groups if refine_focal else 0
    n_k1 = n_groups if refine_k1 else 0
    o_rot, o_f = 0, n_rot * (m - 1)
    o_k1 = o_f + n_fgroups
    o_pt = o_k1 + n_k1
    n_par = o_pt + 2 * nq

    def unpack(x):
        if single_axis:
            theta = theta0.copy()
            theta[free] += x[o_rot:o_f]
            c, s = np.cos(theta), np.sin(theta)
            R = np.zeros((m, 3, 3))
            R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
        else:
            wvec = np.zeros((m, 3))
            wvec[free] = x[o_rot:o_f].reshape(-1, 3)
            R = rotation_from_vector(wvec) @ R0
        fg = f_group * np.exp(x[o_f:o_k1]) if refine_focal else f_group
        kg = x[o_k1:o_pt] if refine_k1 else k1_group
        ab = x[o_pt:].reshape(-1, 2)
        d = d0 + ab[:, :1] * e1 + ab[:, 1:] * e2
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return R, fg, kg, d

    def raw_residuals(x):
        R, fg, kg, d = unpack(x)
        g = groups[obs_c]
        return (_project(R[obs_c], d[obs_q], fg[g], pp[obs_c], kg[g]) - obs_xy).ravel()

    sqrt_w = np.ones(2 * k)

    calls = [0]

    def residuals(x):
        if cancel is not None and cancel():
            raise Cancelled(f"{func}: cancelled after {calls[0]} cost evaluations")
        calls[0] += 1
        if progress is not None:
            progress(min(0.99, calls[0] / (max_iterations * (1 if loss == "linear" else 2))), "adjusting rotations")
        return raw_residuals(x) * sqrt_w

    from scipy.sparse import coo_matrix  # lazily: importing solver loads NumPy only

    rows_list, cols_list = [], []
    mark_rows = 2 * np.arange(k)

    def add(cols_per_obs):  # (k, c): the parameter columns each mark's two residuals depend on (-1: none)
        c = cols_per_obs.shape[1]
        r = np.concatenate([np.repeat(mark_rows, c), np.repeat(mark_rows + 1, c)])
        cc = np.concatenate([cols_per_obs.ravel(), cols_per_obs.ravel()])
        rows_list.append(r[cc >= 0])
        cols_list.append(cc[cc >= 0])

    cam_col = np.where(obs_c > 0, o_rot + n_rot * (obs_c - 1), -1)
    add(np.stack([np.where(cam_col >= 0, cam_col + a, -1) for a in range(n_rot)], axis=1))
    if refine_focal:
        add((o_f + groups[obs_c])[:, None])
    if refine_k1:
        add((o_k1 + groups[obs_c])[:, None])
    add(np.stack([o_pt + 2 * obs_q, o_pt + 2 * obs_q + 1], axis=1))
    rr, cc = np.concatenate(rows_list), np.concatenate(cols_list)
    block_masks = []  # per add() block: which of its (2, k, c) entries exist
    cam_cols = np.stack([np.where(cam_col >= 0, cam_col + a, -1) for a in range(n_rot)], axis=1)
    block_masks.append(np.concatenate([cam_cols.ravel(), cam_cols.ravel()]) >= 0)

    def jacobian(x):
        """Analytic sparse Jacobian of :func:`residuals` (same entries as ``rr, cc``)."""
        R, fg, kg, d = unpack(x)
        g = groups[obs_c]
        Rk = R[obs_c]
        xc = np.einsum("kij,kj->ki", Rk, d[obs_q])
        z = np.maximum(xc[:, 2], 1e-9)
        xn, yn = xc[:, 0] / z, xc[:, 1] / z
        f, k1 = fg[g], kg[g]
        r2 = xn * xn + yn * yn
        sc = f * (1.0 + k1 * r2)
        two_fk = 2.0 * f * k1
        du_dx, du_dy = sc + two_fk * xn * xn, two_fk * xn * yn
        dv_dx, dv_dy = du_dy, sc + two_fk * yn * yn
        inv_z = 1.0 / z
        # d(x, y) / d xc: x = X / Z, y = Y / Z
        du = np.stack([du_dx * inv_z, du_dy * inv_z, -(du_dx * xn + du_dy * yn) * inv_z], axis=1)
        dv = np.stack([dv_dx * inv_z, dv_dy * inv_z, -(dv_dx * xn + dv_dy * yn) * inv_z], axis=1)
        blocks_u, blocks_v = [], []
        if single_axis:
            theta = theta0.copy()
            theta[free] += x[o_rot:o_f]
            c_, s_ = np.cos(theta)[obs_c], np.sin(theta)[obs_c]
            dq = d[obs_q]
            dxc = np.stack([-s_ * dq[:, 0] + c_ * dq[:, 2], np.zeros(k), -c_ * dq[:, 0] - s_ * dq[:, 2]], axis=1)
            blocks_u.append(np.einsum("ki,ki->k", du, dxc)[:, None])
            blocks_v.append(np.einsum("ki,ki->k", dv, dxc)[:, None])
        else:
            wvec = np.zeros((m, 3))
            wvec[free] = x[o_rot:o_f].reshape(-1, 3)
            Jl = left_jacobian(wvec)[obs_c]
            A = -np.einsum("kij,kjl->kil", skew(xc), Jl)  # d xc / d w
            blocks_u.append(np.einsum("ki,kij->kj", du, A))
            blocks_v.append(np.einsum("ki,kij->kj", dv, A))
        if refine_focal:
            blocks_u.append((sc * xn)[:, None])
            blocks_v.append((sc * yn)[:, None])
        if refine_k1:
            blocks_u.append((f * r2 * xn)[:, None])
            blocks_v.append((f * r2 * yn)[:, None])
        ab = x[o_pt:].reshape(-1, 2)
        v_pt = d0 + ab[:, :1] * e1 + ab[:, 1:] * e2
        inv_norm = 1.0 / np.linalg.norm(v_pt, axis=1, keepdims=True)
        dd_da = (e1 - d * np.sum(d * e1, axis=1, keepdims=True)) * inv_norm
        dd_db = (e2 - d * np.sum(d * e2, axis=1, keepdims=True)) * inv_norm
        gu = np.einsum("kji,kj->ki", Rk, du)  # R^T du: gradient with respect to the direction
        gv = np.einsum("kji,kj->ki", Rk, dv)
        blocks_u.append(np.stack([np.sum(gu * dd_da[obs_q], 1), np.sum(gu * dd_db[obs_q], 1)], axis=1))
        blocks_v.append(np.stack([np.sum(gv * dd_da[obs_q], 1), np.sum(gv * dd_db[obs_q], 1)], axis=1))
        vals = []
        for b, (bu, bv) in enumerate(zip(blocks_u, blocks_v, strict=True)):
            both = np.concatenate([bu.ravel(), bv.ravel()])
            vals.append(both[block_masks[0]] if b == 0 else both)
        data = np.concatenate(vals) * sqrt_w[rr]
        return coo_matrix((data, (rr, cc)), shape=(2 * k, n_par)).tocsr()

    from scipy.optimize import least_squares

    x0 = np.zeros(n_par)
    r0 = residuals(x0)
    initial_rms = float(np.sqrt(np.mean(r0.reshape(-1, 2) ** 2) * 2.0))
    if not np.all(np.isfinite(r0)):
        raise DegenerateInput(f"{func}: the starting rotations put marks behind the camera; check the marks")
    # Robust losses by iteratively re-weighted least squares, one weight per mark from its
    # residual distance: SciPy's own robust losses stall with the inexact (LSMR) trust-region
    # steps used here (hundreds of evaluations without converging on sets with wrong marks).
    x, nfev, rounds = x0, 0, 1 if loss == "linear" else 8
    for _ in range(rounds):
        sol = least_squares(residuals, x, jac=jacobian, method="trf", tr_solver="lsmr", x_scale="jac",
                            max_nfev=max_iterations, ftol=1e-10, xtol=1e-10, gtol=1e-10)
        x, nfev = sol.x, nfev + sol.nfev
        if loss == "linear":
            break
        dist = np.linalg.norm(raw_residuals(x).reshape(-1, 2), axis=1)
        w_new = np.repeat(_robust_weights(dist / float(loss_scale), loss), 2)
        change = np.max(np.abs(np.sqrt(w_new) - sqrt_w))
        sqrt_w[:] = np.sqrt(w_new)
        if change < 1e-3:
            break
    R, fg, kg, d = unpack(x)
    res = raw_residuals(x).reshape(-1, 2)
    if not np.all(np.isfinite(res)) or not np.all(fg > 0):
        raise DegenerateInput(f"{func}: the bundle adjustment diverged; check the marks and the starting focal length")
    f_photo, k1_photo = fg[groups], kg[groups]
    focal_sigma = np.full(n_groups, np.nan)
    if refine_focal:
        focal_sigma = _focal_uncertainty(jacobian(x), res, o_f, n_groups, n_par) * fg
        for g_ in range(n_groups):
            if not np.isfinite(focal_sigma[g_]) or focal_sigma[g_] > 0.02 * fg[g_]:
                names = [rs.photo_names[i] for i in np.flatnonzero(groups == g_)][:4]
                warnings.append(
                    f"the focal length of {', '.join(map(repr, names))}{' ...' if (groups == g_).sum() > 4 else ''} "
                    f"is poorly determined by the marks ({fg[g_]:.0f} px, uncertainty "
                    f"{'unbounded' if not np.isfinite(focal_sigma[g_]) else f'{focal_sigma[g_]:.0f} px'}): "
                    "the photos turn too little or the marks are too few; give the focal length (focal=...)"
                )
    directions = np.full((n, 3), np.nan)
    directions[pt_ids] = d
    residual_all = np.full((len(rs.obs_photo), 2), np.nan)
    residual_all[keep] = res
    sq = np.sum(res**2, axis=1)
    rms = float(np.sqrt(np.mean(sq))) if len(sq) else 0.0
    photo_sq = np.bincount(obs_c, weights=sq, minlength=m)
    photo_n = np.bincount(obs_c, minlength=m)
    with np.errstate(invalid="ignore", divide="ignore"):
        photo_rms = np.sqrt(photo_sq / photo_n)
    pair_rms = _pair_transfer_rms(rs, table, R, f_photo, pp, k1_photo)
    worst = max(pair_rms, key=pair_rms.get) if pair_rms else None
    threshold = max(2.0, 4.0 * noise_px) if parallax_threshold_px is None else float(parallax_threshold_px)
    parallax = False
    if rms > threshold and pair_rms:
        message, parallax = _check_parallax(rs, table, pair_rms, threshold)
        message = message.replace("transfer error", f"RMS {rms:.3g} px over all marks; transfer error", 1)
        if not parallax:  # name the marks that fit worst: likely the mistakes
            dist = np.linalg.norm(res, axis=1)
            worst_marks = np.argsort(-dist)[:3]
            listed = ", ".join(
                f"point {rs.point_names[obs_p[q]]!r} on {rs.photo_names[obs_c[q]]!r} ({dist[q]:.3g} px)"
                for q in worst_marks
            )
            message += f"; the marks that fit worst: {listed}"
        if strict:
            raise DegenerateInput(message)
        warnings.append(message)
    if n_points_unused := int(np.sum(seen == 1)):
        warnings.append(f"{n_points_unused} points are marked on one photo only and were not used")
    if progress is not None:
        progress(1.0, "rotations solved")
    return PanoramaSolution(
        photo_names=list(rs.photo_names), rotations=R, focals=f_photo, principal_points=pp.copy(), k1=k1_photo,
        sizes=rs.sizes.copy(), directions=directions, residuals=residual_all, rms=rms, initial_rms=initial_rms,
        photo_rms=photo_rms, pair_rms=pair_rms, worst_pair=worst, parallax=parallax, iterations=int(nfev),
        stop_reason=str(sol.message), warnings=warnings, pairs=pairs, focal_sigma=focal_sigma[groups],
    )
