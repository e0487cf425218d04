"""Bundle adjustment: Levenberg-Marquardt on the reduced camera system (notes 4.1, eq. 166-167).

:func:`bundle_adjust` refines camera poses, optionally shared intrinsics, and 3D points so
that the sum of (robustified) squared reprojection errors of eq. 167 is least. The notes
define the cost; the method is the standard one (Hartley & Zisserman A6; Triggs et al.,
"Bundle adjustment - a modern synthesis"; the trust-region rules of Ceres Solver):

* analytic Jacobians, vectorised over observations (:mod:`solver.projection_jacobian`);
* each step solves the damped normal equations by eliminating the points (Schur
  complement) and factorising the reduced camera system, dense Cholesky or sparse LU
  depending on its size (:mod:`solver.bundle_schur`);
* robust losses by iteratively reweighted least squares (weights ``rho'(s)``, no Triggs
  correction), Ceres' definitions: with ``s = |r|^2`` and scale ``a`` pixels,
  huber ``rho = s`` for ``s <= a^2`` else ``2 a sqrt(s) - a^2``; cauchy
  ``rho = a^2 log(1 + s / a^2)``; the cost is ``0.5 * sum(rho(s))``.

Gauge. Without fixed cameras or points the cost is invariant under a 7-dof similarity of
the whole scene. Unless ``gauge="free"``, it is fixed without changing the optimum: the
pose of the first observed camera is held, and so is one translation coordinate of the
camera whose centre is farthest from it (the coordinate along which the baseline,
expressed in that camera's frame, is longest: this removes the scale). With exactly one
fixed camera and no fixed point only that scale coordinate is held. In all other cases
(fixed points, several fixed cameras, affine cameras) what freedom is left is handled by the
Levenberg-Marquardt damping.

SciPy is imported lazily (inside functions): the add-on imports the solver at start-up.
"""

import time

import numpy as np

from .bundle_schur import ReducedCameraSystem
from .camera import Camera
from .distortion import full_coefficients
from .errors import InvalidInput, NotEnoughData
from .projection_jacobian import (
    INTRINSIC_NAMES,
    affine_jacobians,
    affine_residuals,
    perspective_jacobians,
    perspective_residuals,
)
from .so3 import rotation_from_vector
from .validation import as_matrix, as_points

FUNC = "bundle_adjust"

#: Names accepted by ``refine_intrinsics`` and the parameters each one stands for.
REFINABLE = {
    "focal": ("focal",),
    "principal_point": ("cx", "cy"),
    "k1": ("k1",),
    "k2": ("k2",),
    "k3": ("k3",),
    "p1": ("p1",),
    "p2": ("p2",),
}

#: Length of the distortion tuple a refined coefficient needs (prefix of k1, k2, p1, p2, k3).
_DIST_LENGTH = {"k1": 1, "k2": 2, "p1": 4, "p2": 4, "k3": 5}
_DIST_SLOT = {"k1": 0, "k2": 1, "p1": 2, "p2": 3, "k3": 4}

LOSSES = ("linear", "huber", "cauchy")

STOP_REASONS = ("gradient", "step", "cost", "max_iterations", "cancelled")

#: Observations evaluated per block (temporaries of a few tens of kB stay in cache).
BLOCK = 4096


class BundleResult:
    """What :func:`bundle_adjust` returns.

    Attributes: ``cameras`` (new :class:`Camera` objects, or ``(2, 4)`` arrays for affine
    cameras, in input order), ``points (N, 3)``, ``initial_rms`` and ``final_rms`` (pixels,
    see :func:`rms`), ``iterations`` (Levenberg-Marquardt steps tried, accepted or not),
    ``accepted_steps``, ``stop_reason`` (one of :data:`STOP_REASONS`), ``residuals (K, 2)``
    (projection minus observation, input order), ``weights (K,)`` (final robust-loss weights,
    1 for the linear loss), ``cost_history`` (cost ``0.5 * sum(rho)`` after each accepted
    step, the first entry at the start), ``initial_cost``, ``final_cost``, ``gauge`` (a
    sentence saying how the gauge was fixed), ``linear_solver`` ("dense" or "sparse"),
    ``seconds``, ``behind`` (input indices of the observations whose point ends up behind its
    perspective camera: the caller should treat those marks as outliers).
    """

    def __init__(self, **fields):
        for key, value in fields.items():
            setattr(self, key, value)

    def __repr__(self):
        return (
            f"BundleResult(rms {self.initial_rms:.4g} -> {self.final_rms:.4g} px, "
            f"{self.iterations} iterations, stop_reason={self.stop_reason!r})"
        )


def rms(residuals):
    """Root mean square reprojection error of ``(K, 2)`` residuals: ``sqrt(sum(|r|^2) / K)``.

    Per mark (the length of each residual vector), the definition every Epipole report uses
    and the one ``cv2.calibrateCamera`` returns: Gaussian pixel noise of standard deviation
    sigma in x and y gives about ``sigma * sqrt(2)`` (times ``sqrt(1 - dof / (2K))`` after a
    least-squares fit).
    """
    residuals = np.asarray(residuals).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(residuals**2, axis=1)))) if residuals.size else 0.0


def loss_weights(loss, scale, sq_norm):
    """``(rho(s), rho'(s))`` of a robust loss for squared residual norms ``s (K,)``."""
    if loss == "linear":
        return sq_norm, np.ones_like(sq_norm)
    a2 = scale * scale
    if loss == "huber":
        root = np.sqrt(sq_norm)
        outer = sq_norm > a2
        rho = np.where(outer, 2.0 * scale * root - a2, sq_norm)
        weight = np.where(outer, scale / np.where(outer, root, 1.0), 1.0)
        return rho, weight
    # cauchy
    q = sq_norm / a2
    return a2 * np.log1p(q), 1.0 / (1.0 + q)


# ---------------------------------------------------------------------------- validation
def _as_index_array(values, name, upper, what):
    """Integer index array ``(K,)`` with every entry in ``[0, upper)``."""
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise InvalidInput(f"{FUNC}: {name} must be a 1-D array of {what} indices, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            bad = (
                int(np.argmax(~np.isfinite(arr) | (arr != np.round(arr))))
                if np.issubdtype(arr.dtype, np.floating)
                else 0
            )
            raise InvalidInput(f"{FUNC}: {name}[{bad}] is {arr[bad]!r}; {what} indices must be integers")
    arr = arr.astype(np.int64)
    out = (arr < 0) | (arr >= upper)
    if out.any():
        bad = int(np.argmax(out))
        raise InvalidInput(
            f"{FUNC}: {name}[{bad}] = {arr[bad]} is out of range: there are {upper} {what}s "
            f"(valid indices 0..{upper - 1})"
        )
    return arr


def _index_set(values, name, upper, what):
    if values is None:
        return np.zeros(0, np.int64)
    return np.unique(_as_index_array(np.atleast_1d(np.asarray(values)).ravel(), name, upper, what))


def _parse_refine(refine_intrinsics):
    if isinstance(refine_intrinsics, str):
        refine_intrinsics = (refine_intrinsics,)
    names = set()
    for item in refine_intrinsics:
        if item not in REFINABLE:
            raise InvalidInput(f"{FUNC}: refine_intrinsics entry {item!r} is unknown; use any of {sorted(REFINABLE)}")
        names.update(REFINABLE[item])
    return [i for i, n in enumerate(INTRINSIC_NAMES) if n in names], sorted(set(refine_intrinsics))


def _camera_kind(camera, index):
    if isinstance(camera, Camera):
        return "perspective"
    arr = np.asarray(getattr(camera, "A", camera), dtype=object)
    if arr.shape == (2, 4):
        return "affine"
    raise InvalidInput(
        f"{FUNC}: cameras[{index}] is a {type(camera).__name__}; give a solver.Camera or a 2 x 4 "
        "affine matrix A (x = A @ [X; 1])"
    )


# ---------------------------------------------------------------------------- the problem
class _Problem:
    """Parameters, structure and evaluation of one bundle-adjustment problem.

    Observations are kept sorted by camera (``self.order`` maps them back to input order).
    """

    def __init__(self, cameras, points, obs_camera, obs_point, obs_xy, options):
        self.cameras_in = list(cameras)
        M = len(self.cameras_in)
        if M == 0:
            raise NotEnoughData(f"{FUNC} needs at least one camera, got none")
        self.kinds = [_camera_kind(c, i) for i, c in enumerate(self.cameras_in)]
        self.is_affine = np.array([k == "affine" for k in self.kinds])
        X = as_points(points, 3, "points", func=FUNC)
        N = len(X)
        obs_xy = as_points(obs_xy, 2, "obs_xy", func=FUNC) if np.size(obs_xy) else np.zeros((0, 2))
        Kn = len(obs_xy)
        obs_camera = _as_index_array(obs_camera, "obs_camera", M, "camera")
        obs_point = _as_index_array(obs_point, "obs_point", N, "point")
        if not (len(obs_camera) == len(obs_point) == Kn):
            raise InvalidInput(
                f"{FUNC}: obs_camera, obs_point and obs_xy must have one row per observation, got "
                f"{len(obs_camera)}, {len(obs_point)} and {Kn} rows"
            )
        if Kn == 0:
            raise NotEnoughData(f"{FUNC} needs observations, got none")
        self._check_duplicates(obs_camera, obs_point, N)

        refine, self.refine_names = _parse_refine(options.pop("refine_intrinsics", ()))
        self.refine = refine
        groups = options.pop("intrinsics_groups", None)
        if groups is None:
            groups = np.arange(M)
        groups = np.asarray(groups)
        if groups.shape != (M,):
            raise InvalidInput(
                f"{FUNC}: intrinsics_groups must have one entry per camera ({M}), got shape {groups.shape}"
            )
        group_values, group_of_camera = np.unique(groups, return_inverse=True)
        self.group_of_camera = group_of_camera.ravel()
        fixed_groups_values = options.pop("fixed_groups", ())
        fixed_groups = np.isin(group_values, np.atleast_1d(np.asarray(fixed_groups_values)))
        fixed_cameras = _index_set(options.pop("fixed_cameras", ()), "fixed_cameras", M, "camera")
        fixed_points = _index_set(options.pop("fixed_points", ()), "fixed_points", N, "point")

        # Cameras and points without observations are held as they are.
        cam_count = np.bincount(obs_camera, minlength=M)
        pt_cam_count = np.bincount(obs_point, minlength=N)
        camera_free = np.ones(M, bool)
        camera_free[fixed_cameras] = False
        camera_free &= cam_count > 0
        point_free = np.ones(N, bool)
        point_free[fixed_points] = False
        point_free &= pt_cam_count > 0
        self._check_counts(camera_free, cam_count, point_free, pt_cam_count, obs_point)

        # ---- sort observations by camera
        order = np.argsort(obs_camera, kind="stable")
        self.order = order
        self.obs_camera = obs_camera[order]
        self.obs_point = obs_point[order]
        self.obs_xy = obs_xy[order]
        self.X = X.copy()
        self.camera_free = camera_free
        self.point_free = point_free
        self.fixed_cameras = fixed_cameras
        self.fixed_points = fixed_points
        self.n_groups = len(group_values)

        # ---- camera state
        self.R = np.tile(np.eye(3), (M, 1, 1))
        self.t = np.zeros((M, 3))
        self.intr = np.zeros((M, 8))
        self.aspect = np.ones(M)
        self.skew_ratio = np.zeros(M)
        self.A = np.zeros((M, 2, 4))
        for i, cam in enumerate(self.cameras_in):
            if self.kinds[i] == "affine":
                self.A[i] = as_matrix(getattr(cam, "A", cam), (2, 4), f"cameras[{i}]", func=FUNC)
                continue
            K = cam.K
            self.R[i] = cam.R
            self.t[i] = cam.t
            k1, k2, p1, p2, k3 = full_coefficients(cam.dist)
            self.intr[i] = (K[0, 0], K[0, 2], K[1, 2], k1, k2, p1, p2, k3)
            self.aspect[i] = K[1, 1] / K[0, 0]
            self.skew_ratio[i] = K[0, 1] / K[0, 0]

        persp = ~self.is_affine
        self.obs_affine = self.is_affine[self.obs_camera]
        self.any_affine = bool(self.is_affine.any())
        self.any_persp = bool(persp.any())
        q = len(refine)
        self.q = q
        self.p = max(6 + q if self.any_persp else 0, 8 if self.any_affine else 0)

        # ---- gauge
        gauge = options.pop("gauge", "auto")
        if gauge not in ("auto", "free"):
            raise InvalidInput(f"{FUNC}: gauge must be 'auto' or 'free', got {gauge!r}")
        pose_mask = np.zeros((M, 6), bool)  # True = held by the gauge choice
        self.gauge = "free: left to the damping"
        if gauge == "auto" and not self.any_affine and len(fixed_points) == 0 and len(fixed_cameras) <= 1:
            self.gauge = self._fix_gauge(pose_mask, cam_count)

        # ---- extended (per camera) -> free parameter map
        p = self.p
        ext_to_real = -np.ones((M, p), np.int64)
        n = 0
        for c in range(M):
            if not camera_free[c]:
                continue
            if self.kinds[c] == "affine":
                ext_to_real[c, :8] = np.arange(n, n + 8)
                n += 8
            else:
                free = np.flatnonzero(~pose_mask[c])
                ext_to_real[c, free] = np.arange(n, n + len(free))
                n += len(free)
        self.n_pose_real = n
        # Intrinsics: one parameter block per group that has observed perspective cameras.
        group_obs = np.bincount(self.group_of_camera[self.obs_camera[~self.obs_affine]], minlength=self.n_groups)
        self.group_real = -np.ones((self.n_groups, q), np.int64)
        for g in range(self.n_groups):
            if q and group_obs[g] > 0 and not fixed_groups[g]:
                self.group_real[g] = np.arange(n, n + q)
                n += q
        for c in range(M):
            if self.kinds[c] == "perspective" and q:
                ext_to_real[c, 6 : 6 + q] = self.group_real[self.group_of_camera[c]]
        self.ext_to_real = ext_to_real
        self.n_real = n
        self.all_points_free = bool(point_free.all())
        self._J = None
        if self.any_affine:
            persp_obs = np.flatnonzero(~self.obs_affine)
            self.persp_blocks = [persp_obs[a : a + BLOCK] for a in range(0, len(persp_obs), BLOCK)]
        else:
            self.persp_blocks = [slice(a, min(a + BLOCK, Kn)) for a in range(0, Kn, BLOCK)]
        # Skip the distortion arithmetic when every coefficient is zero and none is refined.
        self.distorted = bool(np.any(self.intr[:, 3:] != 0) or any(j >= 3 for j in refine))

        # Initial intrinsics of each group: the mean of its perspective cameras' values.
        self.group_params = np.zeros((self.n_groups, q))
        if q:
            for g in range(self.n_groups):
                members = np.flatnonzero((self.group_of_camera == g) & persp)
                if len(members):
                    self.group_params[g] = self.intr[members][:, refine].mean(axis=0)

        self.loss = options.pop("loss", "linear")
        if self.loss not in LOSSES:
            raise InvalidInput(f"{FUNC}: loss must be one of {LOSSES}, got {self.loss!r}")
        self.loss_scale = float(options.pop("loss_scale", 1.0))
        if not np.isfinite(self.loss_scale) or self.loss_scale <= 0:
            raise InvalidInput(f"{FUNC}: loss_scale must be a positive number of pixels, got {self.loss_scale}")

        # A point exactly in a camera's plane (depth 0) has no projection at all. Points behind
        # a camera (depth < 0) still have a well-defined reprojection error and real data
        # has some (BAL problem-49 has 31 such marks): they are refined like the others and
        # listed in the result's ``behind``.
        if self.any_persp:
            depth = self.depths(self.R, self.t, X)
            c, i = self.obs_camera, self.obs_point
            distance = np.linalg.norm(np.einsum("kij,kj->ki", self.R[c], X[i]) + self.t[c], axis=1)
            bad = np.isnan(depth) | (np.abs(depth) <= 1e-12 * distance)
            if bad.any():
                k = int(np.argmax(bad))
                raise InvalidInput(
                    f"{FUNC}: observation {int(order[k])} (camera {int(self.obs_camera[k])}, point "
                    f"{int(self.obs_point[k])}) has the point in the camera's plane (depth 0), where it has no "
                    "projection; move the point or remove the mark"
                )

    def depths(self, R, t, X):
        """Camera-frame depth of every (camera-sorted) observation; +inf for affine cameras."""
        c, i = self.obs_camera, self.obs_point
        depth = np.einsum("kj,kj->k", R[c, 2], X[i]) + t[c, 2]
        depth[self.obs_affine] = np.inf
        return depth

    # ------------------------------------------------------------------ checks
    @staticmethod
    def _check_duplicates(obs_camera, obs_point, N):
        key = obs_camera * N + obs_point
        order = np.argsort(key, kind="stable")
        same = np.flatnonzero(np.diff(key[order]) == 0)
        if len(same):
            a, b = int(order[same[0]]), int(order[same[0] + 1])
            raise InvalidInput(
                f"{FUNC}: observations {a} and {b} both put point {int(obs_point[a])} in camera "
                f"{int(obs_camera[a])}; keep one mark per point and photo"
            )

    @staticmethod
    def _check_counts(camera_free, cam_count, point_free, pt_count, obs_point):
        once = np.flatnonzero(point_free & (pt_count == 1))
        if len(once):
            i = int(once[0])
            k = int(np.flatnonzero(obs_point == i)[0])
            raise NotEnoughData(
                f"{FUNC}: point {i} is seen by one camera only (observation {k}); a free point "
                f"needs marks in two photos: add a mark, fix the point, or drop its observation"
                + (f" ({len(once)} such points)" if len(once) > 1 else "")
            )
        few = np.flatnonzero(camera_free & (cam_count < 3))
        if len(few):
            c = int(few[0])
            raise NotEnoughData(
                f"{FUNC}: camera {c} has {int(cam_count[c])} observations; a free camera needs at "
                "least 3 (6 pose parameters): add marks or fix the camera"
            )

    def _fix_gauge(self, pose_mask, cam_count):
        """Hold the reference pose (if nothing is fixed) and one translation coordinate."""
        M = len(self.cameras_in)
        centers = -np.einsum("mji,mj->mi", self.R, self.t)
        if len(self.fixed_cameras) == 1:
            ref = int(self.fixed_cameras[0])
            words = f"camera {ref} fixed by the caller"
        else:
            ref = int(np.flatnonzero(cam_count > 0)[0])
            pose_mask[ref] = True
            words = f"pose of camera {ref} held"
        others = np.flatnonzero(self.camera_free & (np.arange(M) != ref))
        if len(others) == 0:
            return words
        baseline = np.linalg.norm(centers[others] - centers[ref], axis=1)
        far = int(others[np.argmax(baseline)])
        if baseline.max() <= 1e-12 * (1.0 + np.abs(centers).max()):
            return words + "; no baseline, scale left free"
        in_frame = self.R[far] @ (centers[ref] - centers[far])
        axis = int(np.argmax(np.abs(in_frame)))
        pose_mask[far, 3 + axis] = True
        return words + f"; scale fixed by holding t[{axis}] of camera {far}"

    # ------------------------------------------------------------------ evaluation
    def camera_intrinsics(self, group_params):
        """Per-camera intrinsics ``(M, 8)`` with the refined columns taken from the groups."""
        if not self.q:
            return self.intr
        intr = self.intr.copy()
        persp = ~self.is_affine
        intr[np.ix_(persp, self.refine)] = group_params[self.group_of_camera[persp]]
        return intr

    def evaluate(self, R, t, A, group_params, X, jacobian):
        """Residuals ``(K, 2)`` (camera-sorted) and, if asked, ``(J_camera (p, K, 2), J_point (3, K, 2))``.

        Perspective observations are processed in blocks of :data:`BLOCK` so that the many
        temporaries stay in cache; the Jacobian arrays are reused between calls (the caller
        is done with the previous Jacobian when it asks for a new one).
        """
        c, i = self.obs_camera, self.obs_point
        intr = self.camera_intrinsics(group_params)
        K = len(c)
        residuals = np.empty((K, 2))
        if jacobian:
            if self._J is None:
                self._J = (np.zeros((self.p, K, 2)), np.zeros((3, K, 2)))
            Jc, Jp = self._J
        for sel in self.persp_blocks:
            args = (R, t, intr, self.aspect, self.skew_ratio, c[sel], X[i[sel]], self.obs_xy[sel])
            if jacobian:
                r, _, jc, jp = perspective_jacobians(*args, self.refine, self.distorted)
                residuals[sel] = r
                Jc[: jc.shape[0], sel] = jc
                Jp[:, sel] = jp
            else:
                residuals[sel] = perspective_residuals(*args, self.distorted)[0]
        if self.any_affine:
            am = np.flatnonzero(self.obs_affine)
            args = (A, c[am], X[i[am]], self.obs_xy[am])
            if jacobian:
                r, jc, jp = affine_jacobians(*args)
                residuals[am] = r
                Jc[:8, am] = jc
                Jp[:, am] = jp
            else:
                residuals[am] = affine_residuals(*args)
        if jacobian:
            if not self.all_points_free:
                Jp[:, ~self.point_free[i]] = 0.0
            return residuals, Jc, Jp
        return residuals

    def cost(self, residuals):
        rho, weight = loss_weights(self.loss, self.loss_scale, np.einsum("ka,ka->k", residuals, residuals))
        return 0.5 * float(rho.sum()), weight

    def apply(self, state, dc, dp):
        """New state after the step ``dc (n_real,)``, ``dp (N, 3)``."""
        R, t, A, group_params, X = state
        M, p = len(self.cameras_in), self.p
        dc_ext = np.zeros((M, p))
        keep = self.ext_to_real >= 0
        dc_ext[keep] = dc[self.ext_to_real[keep]]
        R, t, A = R.copy(), t.copy(), A.copy()
        moving = np.flatnonzero(self.camera_free & ~self.is_affine)
        if len(moving):
            R[moving] = rotation_from_vector(dc_ext[moving, :3]) @ R[moving]
            t[moving] = t[moving] + dc_ext[moving, 3:6]
        moving_affine = np.flatnonzero(self.camera_free & self.is_affine)
        if len(moving_affine):
            A[moving_affine] = A[moving_affine] + dc_ext[moving_affine, :8].reshape(-1, 2, 4)
        if self.q:
            group_params = group_params.copy()
            held = self.group_real < 0
            group_params = group_params + np.where(held, 0.0, dc[np.maximum(self.group_real, 0)])
        X = X.copy()
        X[self.point_free] = X[self.point_free] + dp[self.point_free]
        return R, t, A, group_params, X

    def parameter_norm(self, state):
        R, t, A, group_params, X = state
        free_t = t[self.camera_free & ~self.is_affine]
        free_A = A[self.camera_free & self.is_affine]
        return float(
            np.sqrt((free_t**2).sum() + (free_A**2).sum() + (group_params**2).sum() + (X[self.point_free] ** 2).sum())
        )

    def output_cameras(self, state):
        """New Camera objects (or A arrays) in input order; untouched values stay bit-identical."""
        R, t, A, group_params, X = state
        out = []
        for c, cam in enumerate(self.cameras_in):
            if self.kinds[c] == "affine":
                out.append(A[c].copy())
                continue
            K = cam.K.copy()
            dist = list(cam.dist)
            g = self.group_of_camera[c]
            refined = self.q and (self.group_real[g] >= 0).any()
            if refined:
                values = dict(zip((INTRINSIC_NAMES[j] for j in self.refine), group_params[g], strict=True))
                if "focal" in values:
                    fx = values["focal"]
                    K[0, 0], K[1, 1], K[0, 1] = fx, fx * self.aspect[c], fx * self.skew_ratio[c]
                if "cx" in values:
                    K[0, 2], K[1, 2] = values["cx"], values["cy"]
                needed = max([_DIST_LENGTH[n] for n in values if n in _DIST_LENGTH] + [len(dist)])
                dist = dist + [0.0] * (needed - len(dist))
                for name, value in values.items():
                    if name in _DIST_SLOT:
                        dist[_DIST_SLOT[name]] = value
            if self.camera_free[c]:
                out.append(Camera(K, R[c].copy(), t[c].copy(), tuple(dist), cam.width, cam.height))
            else:
                out.append(Camera(K, cam.R.copy(), cam.t.copy(), tuple(dist), cam.width, cam.height))
        return out


# ---------------------------------------------------------------------------- the solver
def bundle_adjust(cameras, points, obs_camera, obs_point, obs_xy, **options):
    """Refine cameras and points to minimise the reprojection error (notes 4.1, eq. 167).

    Arguments (contract): ``cameras`` a list of :class:`~solver.camera.Camera` (or 2 x 4
    affine matrices ``A``, ``x = A @ [X; 1]``, notes 4.2 eq. 169), ``points (N, 3)``, and one
    row per observation: ``obs_camera (K,)``, ``obs_point (K,)`` integer indices, ``obs_xy (K, 2)``
    pixels (origin at the top-left image corner).

    Options:

    * ``refine_intrinsics``: any of "focal" (``fx``, with ``fy / fx`` and ``s / fx`` kept),
      "principal_point", "k1", "k2", "k3", "p1", "p2"; default ``()``: poses and points only.
      Output cameras get a distortion tuple long enough for what was refined.
    * ``intrinsics_groups (M,)``: cameras with equal values share their refined intrinsics
      (starting from the group mean); default each camera its own.
    * ``fixed_cameras``: indices of cameras whose **pose** is held (their output R, t are
      bit-identical); their intrinsics follow their group. ``fixed_groups``: values of
      ``intrinsics_groups`` whose intrinsics are held. ``fixed_points``: indices held.
      Cameras and points without observations are held too.
    * ``loss`` ("linear", "huber", "cauchy") and ``loss_scale`` (pixels), default linear, 1.
    * ``max_iterations`` (default 100), ``function_tolerance`` (relative cost decrease of an
      accepted step, default 1e-6), ``gradient_tolerance`` (largest
      ``|J_j^T r| / (|J_j| |r|)``, default 1e-10), ``step_tolerance`` (``|dx| <= tol (|x| + tol)``,
      default 1e-8).
    * ``gauge``: "auto" (default, see the module docstring) or "free".
    * ``linear_solver``: "auto" (dense Cholesky up to 3000 free camera parameters, sparse LU
      above), "dense" or "sparse"; ``schur_method``: "auto", "chunks" (dense blocks over chunks
      of points: long tracks) or "pairs" (one product per camera pair: short tracks), how the
      reduced camera matrix is assembled (the result is the same).
    * ``progress(fraction, message)`` called after every step; ``cancel() -> bool`` polled
      before every step: when it returns True the best estimate so far is returned with
      ``stop_reason == "cancelled"`` (no exception).

    Returns a :class:`BundleResult`. Raises :class:`~solver.errors.InvalidInput` (bad shapes,
    NaN, indices out of range, duplicate observations, unknown options),
    :class:`~solver.errors.NotEnoughData` (a free point seen once, a free camera with fewer
    than 3 observations). Points behind a camera that observes them are allowed (real data
    has them; their reprojection error is still defined) and reported in ``behind``.
    """
    started = time.perf_counter()
    options = dict(options)
    max_iterations = options.pop("max_iterations", 100)
    if not isinstance(max_iterations, (int, np.integer)) or max_iterations < 0:
        raise InvalidInput(f"{FUNC}: max_iterations must be a non-negative integer, got {max_iterations!r}")
    ftol = float(options.pop("function_tolerance", 1e-6))
    gtol = float(options.pop("gradient_tolerance", 1e-10))
    xtol = float(options.pop("step_tolerance", 1e-8))
    progress = options.pop("progress", None)
    cancel = options.pop("cancel", None)
    linear_solver = options.pop("linear_solver", "auto")
    if linear_solver not in ("auto", "dense", "sparse"):
        raise InvalidInput(f"{FUNC}: linear_solver must be 'auto', 'dense' or 'sparse', got {linear_solver!r}")
    schur_method = options.pop("schur_method", "auto")
    if schur_method not in ("auto", "chunks", "pairs"):
        raise InvalidInput(f"{FUNC}: schur_method must be 'auto', 'chunks' or 'pairs', got {schur_method!r}")
    problem_options = {k: options.pop(k) for k in list(options) if k in _PROBLEM_OPTIONS}
    if options:
        raise InvalidInput(f"{FUNC}: unknown option(s) {sorted(options)}; see the docstring for the accepted ones")
    problem = _Problem(cameras, points, obs_camera, obs_point, obs_xy, problem_options)

    # initial RMS from the cameras exactly as given (before group averaging)
    state = (problem.R, problem.t, problem.A, problem.group_params, problem.X)
    given = _given_residuals(problem)
    initial_rms = rms(given)

    system = ReducedCameraSystem(
        problem.obs_camera,
        problem.obs_point,
        len(problem.cameras_in),
        len(problem.X),
        problem.point_free,
        problem.p,
        problem.ext_to_real,
        problem.n_real,
        linear_solver,
        schur_method,
    )
    residuals, Jc, Jp = problem.evaluate(*state, True)
    cost, weight = problem.cost(residuals)
    robust = problem.loss != "linear"
    if not np.isfinite(cost):
        raise InvalidInput(f"{FUNC}: the reprojection error at the start is not finite; check the cameras and points")
    initial_cost = cost
    history = [cost]
    system.linearize(Jc, Jp, residuals, weight if robust else None)
    n_obs = len(residuals)
    tiny_cost = 0.5 * n_obs * 1e-24  # RMS of 1e-12 px: nothing left to gain in float64

    mu = 1e4  # Ceres' initial trust-region radius; lam = 1 / mu
    nu = 2.0
    iterations = accepted = 0
    stop_reason = "max_iterations"
    if progress is not None:
        progress(0.0, f"bundle adjustment: rms {rms(residuals):.4g} px")
    while True:
        if cancel is not None and cancel():
            stop_reason = "cancelled"
            break
        if cost <= tiny_cost:
            stop_reason = "cost"
            break
        g = system.gradient()
        D = system.diagonal()
        scaled = np.abs(g) / np.sqrt(D)
        if scaled.size == 0 or scaled.max() <= gtol * np.sqrt(2.0 * cost):
            stop_reason = "gradient"
            break
        if iterations >= max_iterations:
            stop_reason = "max_iterations"
            break
        iterations += 1
        lam = 1.0 / mu
        solved = system.solve(lam)
        if solved is None:
            mu /= nu
            nu *= 2.0
            if mu < 1e-32:
                stop_reason = "step"
                break
            continue
        dc, dp, predicted = solved
        step_norm = np.sqrt(dc @ dc + (dp * dp).sum())
        x_norm = problem.parameter_norm(state)
        if step_norm <= xtol * (x_norm + xtol):
            stop_reason = "step"
            break
        trial = problem.apply(state, dc, dp)
        trial_residuals = problem.evaluate(*trial, False)
        trial_cost, _ = problem.cost(trial_residuals)
        ratio = (cost - trial_cost) / predicted if predicted > 0 else -1.0
        if np.isfinite(trial_cost) and ratio > 1e-3:
            accepted += 1
            decrease = (cost - trial_cost) / cost
            state = trial
            residuals, Jc, Jp = problem.evaluate(*state, True)
            cost, weight = problem.cost(residuals)
            history.append(cost)
            system.linearize(Jc, Jp, residuals, weight if robust else None)
            mu = min(mu / max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3), 1e16)
            nu = 2.0
            if progress is not None:
                progress(
                    min(1.0, iterations / max(max_iterations, 1)),
                    f"iteration {iterations}: rms {rms(residuals):.4g} px",
                )
            if decrease <= ftol:
                stop_reason = "cost"
                break
        else:
            mu /= nu
            nu *= 2.0
            if mu < 1e-32:
                stop_reason = "step"
                break
    if progress is not None:
        progress(1.0, f"bundle adjustment done ({stop_reason}): rms {rms(residuals):.4g} px")

    inverse = np.empty_like(problem.order)
    inverse[problem.order] = np.arange(len(problem.order))
    behind = np.sort(problem.order[np.flatnonzero(problem.depths(state[0], state[1], state[4]) <= 0)])
    return BundleResult(
        cameras=problem.output_cameras(state),
        behind=behind,
        points=state[4].copy(),
        initial_rms=initial_rms,
        final_rms=rms(residuals),
        iterations=iterations,
        accepted_steps=accepted,
        stop_reason=stop_reason,
        residuals=residuals[inverse],
        weights=weight[inverse],
        cost_history=history,
        initial_cost=initial_cost,
        final_cost=cost,
        gauge=problem.gauge,
        linear_solver=f"{system.linear_solver}/{system.method}",
        seconds=time.perf_counter() - started,
    )


_PROBLEM_OPTIONS = (
    "refine_intrinsics",
    "intrinsics_groups",
    "fixed_cameras",
    "fixed_points",
    "fixed_groups",
    "loss",
    "loss_scale",
    "gauge",
)


def _given_residuals(problem):
    """Residuals of the cameras exactly as given (per-camera intrinsics, no group mean)."""
    saved = problem.q
    problem.q = 0
    try:
        return problem.evaluate(problem.R, problem.t, problem.A, problem.group_params, problem.X, False)
    finally:
        problem.q = saved
