"""``reconstruct(project)``: calibrated cameras and 3D points from the marks of many photos.

The pipeline (incremental structure from motion; notes chapters 2 and 4, with the standard
additions of Hartley & Zisserman ch. 18 and of COLMAP / Bundler where the notes stop):

1. **Checks** (:func:`~.project.load_project` plus): photos with fewer than
   :data:`MIN_PHOTO_MARKS` marks and points marked on a single photo are left unsolved with a
   warning naming them; a project with parallel (orthographic) and perspective photos is refused.
2. **Focal lengths**: a camera group's ``focal_px``; else, from a photo that sees 6 or more
   control points (DLT resection, notes 2.2, then 2.3's decomposition); else decided with the
   initial pair (step 4); else a guess of 1.2 x the larger image side, with a warning.
3. **Initial pair** (:mod:`.initial_pair`): the pair with the most marks and parallax;
   homography and epipolar models are compared (GRIC) to recognise a pure rotation (reported:
   orientations and focal length are solved, no 3D points) or a planar scene (solved, with a
   warning).
4. **Unknown focal length** of the pair: with 5 or more control points in both photos, the
   projective reconstruction of notes 2.9-2.10 (``ransac_fundamental``, ``projective_cameras``,
   triangulation) is upgraded to metric by them (2.11, ``fit_space_homography``) and the focal
   length read off the metric cameras (2.3); otherwise self-calibration with shared
   intrinsics (:mod:`.self_calibration`: focal candidates, each bundle-adjusted on a core of
   photos, the lowest error kept).
5. **Two-view start**: robust relative pose (essential matrix, notes 2.4-2.7,
   ``ransac_relative_pose``); for a (nearly) planar pair both poses of the homography's
   twofold ambiguity are tried on a core of photos (:func:`resolve_planar_ambiguity`);
   triangulation of its inliers with the triangulation-angle and cheirality checks, bundle
   adjustment.
6. **Adding photos**, the one seeing most solved points first: calibrated resection
   (``ransac_pnp``, P3P); for a group whose focal length is still a guess the DLT (``resect``,
   notes 2.2) gives it first (kept if the resection then agrees with it). New points are
   triangulated (multi-view, notes 2.1; a mark that disagrees is found by leave-one-out; rays
   meeting at less than ``min_angle_deg`` are left for later); points whose marks in later
   photos disagree are triangulated again from all of them. Bundle adjustment of poses and
   points, robust loss, after each of the first photos and whenever the solved set has grown
   by a quarter.
7. **Final**: all marks given another chance (points triangulated again where possible), a
   robust bundle adjustment with the intrinsics each group allows (focal when not given, k1 k2
   for "pinhole-radial", all five for "pinhole-brown", minus the group's ``fixed`` list), then
   the **outlier test**: a mark whose reprojection error exceeds ``outlier_sigmas`` robust
   standard deviations (and ``min_outlier_px``) is flagged, not deleted, and the solve is
   redone without the flagged marks (linear loss), twice at most.
8. **Frame** (:mod:`.frame`): control points, constraints or the default frame.

Marks pass through the current lens-distortion estimate (``undistort``) before any linear
step (triangulation, resection, epipolar geometry); bundle adjustment works on the marks as
given. Parallel photos (camera model "orthographic") go through
:mod:`.reconstruct_parallel` (Tomasi-Kanade factorisation, notes 4.2-4.4).
"""

import time
from dataclasses import dataclass

import numpy as np

from .bundle import REFINABLE, bundle_adjust
from .camera import Camera, intrinsic_matrix
from .distortion import distort, undistort
from .errors import Cancelled, InvalidInput, NotEnoughData, SolverError
from .frame import Similarity, choose_frame, default_frame
from .fundamental import projective_cameras
from .initial_pair import analyse_pair
from .linalg import nearest_rotation
from .project import load_project
from .ransac import ransac_fundamental, ransac_homography, ransac_pnp, ransac_relative_pose
from .resect import decompose_projection, resect
from .result import ReconstructionResult, triangulation_angles_deg
from .rotating_camera import rotation_from_homography
from .space_homography import fit_space_homography
from .triangulation import triangulate

FUNC = "reconstruct"
FOCAL_GUESS = 1.2  # focal length in units of the larger image side when nothing is known
MIN_PHOTO_MARKS = 6  # fewer marks do not fix a photo's 6 pose parameters robustly
MIN_PAIR_MARKS = 8  # a fundamental matrix needs 8 pairs
MIN_CONTROL_DLT = 6  # notes 2.2: 11 unknowns, 2 equations per point
MIN_CONTROL_PROJECTIVE = 5  # notes 2.11: 15 unknowns, 3 equations per point
MAX_PAIRS_TRIED = 8
PNP_ITERATIONS = 1000  # enough for 25 % inliers at 0.999 confidence (P3P samples of 3)
RAYLEIGH_MEDIAN = 1.1774  # median of |r| / sigma for a 2-D Gaussian residual r
DIST_TERMS = {"pinhole": (), "pinhole-radial": ("k1", "k2"), "pinhole-brown": ("k1", "k2", "p1", "p2", "k3")}
DIST_LENGTH = {"pinhole": 0, "pinhole-radial": 2, "pinhole-brown": 5}
FOCAL_RANGE = (0.1, 20.0)  # plausible focal lengths in units of the larger image side
PLANAR_H_RATIO = 0.9  # a pair whose epipolar inliers are this much homography inliers: check both poses
BA_GROWTH = 1.25  # global bundle adjustment when the number of solved photos grew by this
EARLY_BA_PHOTOS = 5  # ... and after every photo up to this many
FIXABLE = tuple(REFINABLE) + ("dist",)


@dataclass
class Options:
    """Keyword options of :func:`reconstruct` (see there)."""

    threshold_px: float | None = None
    min_angle_deg: float = 1.5
    loss: str = "cauchy"
    outlier_sigmas: float = 5.0
    min_outlier_px: float = 1.5
    max_iterations: int = 100
    seed: int = 0
    self_calibration: bool = True


@dataclass
class GroupState:
    """Current intrinsics of one camera group: focal (px), distortion, where the focal came from."""

    name: str
    model: str
    f: float
    dist: tuple
    source: str  # "given", "control points", "projective + control points", "self-calibration",
    #              "resection", "homography", "guess"
    refine_focal: bool
    refine_dist: tuple


class _Solve:
    """State of one incremental solve (a whole project, or a core subset for self-calibration)."""

    def __init__(self, project, options, progress=None, cancel=None, photos=None, groups=None):
        self.p = project
        self.o = options
        self.progress_cb = progress
        self.cancel_cb = cancel
        p = project
        self.M, self.N = len(p.photos), len(p.point_names)
        self.mp, self.mpt, self.xy = p.marks_photo, p.marks_point, p.marks_xy
        self.group_names = list(dict.fromkeys(ph.camera for ph in p.photos))
        self.group_of_photo = np.array([self.group_names.index(ph.camera) for ph in p.photos], dtype=np.intp)
        self.pp = np.array([[ph.width / 2.0, ph.height / 2.0] for ph in p.photos]).reshape(-1, 2)
        self.size = np.array([max(ph.width, ph.height) for ph in p.photos], dtype=np.float64)
        largest = float(self.size.max()) if self.M else 1.0
        self.thr = float(options.threshold_px) if options.threshold_px else max(2.0, 1e-3 * largest)
        self.allowed = np.ones(self.M, bool) if photos is None else np.isin(np.arange(self.M), photos)
        self.groups = groups if groups is not None else self._initial_groups()
        self.R = np.tile(np.eye(3), (self.M, 1, 1))
        self.t = np.zeros((self.M, 3))
        self.registered = np.zeros(self.M, bool)
        self.X = np.full((self.N, 3), np.nan)
        self.use = np.ones(len(self.xy), bool)
        self.mark_at = np.full((self.M, self.N), -1, dtype=np.intp)
        self.mark_at[self.mp, self.mpt] = np.arange(len(self.xy))
        self.warnings = []
        self.pair = None
        self.failed = {}  # photo -> number of solved points it saw when resection failed
        self.low_angle = np.zeros(self.N, bool)
        self.last_ba_photos = 0
        self.timings = {}

    # ------------------------------------------------------------------ plumbing
    def check_cancel(self, stage):
        if self.cancel_cb is not None and self.cancel_cb():
            raise Cancelled(f"{FUNC}: cancelled by the caller during {stage}")

    def progress(self, fraction, message):
        if self.progress_cb is not None:
            self.progress_cb(float(min(max(fraction, 0.0), 1.0)), message)

    def _initial_groups(self):
        groups = []
        for gi, name in enumerate(self.group_names):
            spec = self.p.cameras[name]
            fixed = set(spec.fixed)
            unknown = [f for f in fixed if f not in FIXABLE]
            if unknown:
                raise InvalidInput(
                    f"{FUNC}: camera {name!r}: 'fixed' entry {unknown[0]!r} is unknown; use any of {', '.join(FIXABLE)}"
                )
            dist_terms = () if "dist" in fixed else tuple(d for d in DIST_TERMS[spec.model] if d not in fixed)
            given = spec.focal_px is not None
            members = np.flatnonzero(self.group_of_photo == gi)
            f = spec.focal_px if given else FOCAL_GUESS * float(self.size[members].max())
            groups.append(GroupState(name, spec.model, float(f), (), "given" if given else "guess",
                                     not given and "focal" not in fixed, dist_terms))
        return groups

    def K(self, i):
        f = self.groups[self.group_of_photo[i]].f
        return intrinsic_matrix(f, f, self.pp[i, 0], self.pp[i, 1])

    def camera(self, i):
        ph = self.p.photos[i]
        return Camera(self.K(i), self.R[i], self.t[i], self.groups[self.group_of_photo[i]].dist, ph.width, ph.height)

    def P(self, photos):
        return np.stack([self.K(i) @ np.hstack([self.R[i], self.t[i][:, None]]) for i in photos])

    def centers(self):
        return -np.einsum("mji,mj->mi", self.R, self.t)

    def ideal(self, marks):
        """Undistorted pixels ``(k, 2)`` of marks (current distortion of each photo's group)."""
        xy = self.xy[marks]
        photo = self.mp[marks]
        out = xy.copy()
        for gi, g in enumerate(self.groups):
            if not g.dist:
                continue
            sel = self.group_of_photo[photo] == gi
            if sel.any():
                c = self.pp[photo[sel]]
                out[sel] = undistort((xy[sel] - c) / g.f, g.dist) * g.f + c
        return out

    def residuals(self, marks):
        """Reprojection minus mark ``(k, 2)`` in pixels (distortion applied); NaN behind a camera."""
        photo, point = self.mp[marks], self.mpt[marks]
        Xc = np.einsum("kij,kj->ki", self.R[photo], self.X[point]) + self.t[photo]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[:, :2] / Xc[:, 2:3]
        xn[~(Xc[:, 2] > 0)] = np.nan
        out = np.empty_like(xn)
        for gi, g in enumerate(self.groups):
            sel = self.group_of_photo[photo] == gi
            if sel.any():
                out[sel] = distort(xn[sel], g.dist) * g.f + self.pp[photo[sel]] - self.xy[marks[sel]]
        return out

    def solved_points(self):
        return np.isfinite(self.X).all(axis=1)

    # ------------------------------------------------------------------ focal lengths
    def focal_from_control_resection(self):
        """Focal length of unknown groups from photos seeing >= 6 control points (notes 2.2-2.3)."""
        control = np.isfinite(self.p.control_xyz).all(axis=1)
        for gi, g in enumerate(self.groups):
            if g.source != "guess":
                continue
            estimates, used = [], []
            for i in np.flatnonzero((self.group_of_photo == gi) & self.allowed):
                marks = self.mark_at[i][control]
                marks = marks[marks >= 0]
                if len(marks) < MIN_CONTROL_DLT:
                    continue
                f = self._dlt_focal(self.p.control_xyz[self.mpt[marks]], self.xy[marks], i)
                if f is not None:
                    estimates.append(f)
                    used.append(self.p.photos[i].name)
            if estimates:
                g.f, g.source = float(np.median(estimates)), "control points"
                self.warnings.append(
                    f"camera {g.name!r}: focal length {g.f:.1f} px estimated from the control points seen in "
                    f"{', '.join(map(repr, used[:3]))} (DLT resection)"
                )

    def _dlt_focal(self, X, x, photo):
        """``f`` from the DLT camera of ``X (n, 3)``, ``x (n, 2)`` (robust: refit on the points that
        agree), or ``None`` when the points are degenerate or the camera implausible."""
        try:
            P = resect(X, x)
            err = self._dlt_errors(P, X, x)
            keep = err < max(3.0 * np.median(err), 2.0 * self.thr)
            if keep.sum() >= MIN_CONTROL_DLT and not keep.all():
                P = resect(X[keep], x[keep])
            K, _, _ = decompose_projection(P)
        except SolverError:
            return None
        return self._plausible_focal(K, photo)

    @staticmethod
    def _dlt_errors(P, X, x):
        h = np.hstack([X, np.ones((len(X), 1))]) @ P.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.nan_to_num(np.linalg.norm(h[:, :2] / h[:, 2:3] - x, axis=1), nan=np.inf)

    def _plausible_focal(self, K, photo):
        fx, fy = K[0, 0], K[1, 1]
        f = 0.5 * (fx + fy)
        lo, hi = FOCAL_RANGE
        if not (np.isfinite(f) and lo * self.size[photo] < f < hi * self.size[photo] and 0.5 < fx / fy < 2.0):
            return None
        return float(f)

    def focal_from_projective(self, a, b):
        """Notes 2.9-2.11: projective reconstruction of the pair, upgraded by >= 5 control points.

        Sets the focal length of the pair's groups whose focal is still a guess; returns whether
        it did."""
        ga, gb = self.groups[self.group_of_photo[a]], self.groups[self.group_of_photo[b]]
        if ga.source != "guess" and gb.source != "guess":
            return False
        shared = np.flatnonzero((self.mark_at[a] >= 0) & (self.mark_at[b] >= 0))
        control = np.isfinite(self.p.control_xyz[shared]).all(axis=1)
        if control.sum() < MIN_CONTROL_PROJECTIVE or len(shared) < MIN_PAIR_MARKS:
            return False
        ma, mb = self.mark_at[a, shared], self.mark_at[b, shared]
        x1, x2 = self.ideal(ma), self.ideal(mb)
        try:
            F, inl = ransac_fundamental(x1, x2, threshold=self.thr, seed=self.o.seed)
            P1, P2 = projective_cameras(F)
            Xp = triangulate(np.stack([P1, P2]), np.stack([x1, x2]))
            use = control & inl & np.isfinite(Xp).all(axis=1)
            if use.sum() < MIN_CONTROL_PROJECTIVE:
                return False
            T = fit_space_homography(Xp[use], self.p.control_xyz[shared[use]])
            Tinv = np.linalg.inv(T)
            Ka = decompose_projection(P1 @ Tinv)[0]
            Kb = decompose_projection(P2 @ Tinv)[0]
        except (SolverError, np.linalg.LinAlgError):
            return False
        fa, fb = self._plausible_focal(Ka, a), self._plausible_focal(Kb, b)
        if fa is None or fb is None:
            return False
        if ga is gb:
            fa = fb = 0.5 * (fa + fb)
        for g, f in ((ga, fa), (gb, fb)):
            if g.source == "guess":
                g.f, g.source = f, "projective + control points"
                self.warnings.append(
                    f"camera {g.name!r}: focal length {f:.1f} px from the projective reconstruction of "
                    f"{self.p.photos[a].name!r} and {self.p.photos[b].name!r} upgraded by {int(use.sum())} control "
                    "points (notes 2.11)"
                )
        return True

    # ------------------------------------------------------------------ initial pair
    def candidate_pairs(self):
        """Photo pairs sharing >= 8 marks, most shared first: ``[(shared, a, b), ...]``."""
        V = np.zeros((self.M, self.N), dtype=np.int32)
        V[self.mp, self.mpt] = 1
        V[~self.allowed] = 0
        S = V @ V.T
        a, b = np.nonzero(np.triu(S, 1) >= MIN_PAIR_MARKS)
        order = np.argsort(-S[a, b], kind="stable")
        return [(int(S[a[k], b[k]]), int(a[k]), int(b[k])) for k in order]

    def analyse(self, a, b):
        shared = np.flatnonzero((self.mark_at[a] >= 0) & (self.mark_at[b] >= 0))
        ma, mb = self.mark_at[a, shared], self.mark_at[b, shared]
        ga, gb = self.groups[self.group_of_photo[a]], self.groups[self.group_of_photo[b]]
        known = ga.source != "guess" and gb.source != "guess"
        return analyse_pair(a, b, shared, self.ideal(ma), self.ideal(mb), self.K(a), self.K(b), threshold=self.thr,
                            focal_known=known, same_group=ga is gb, min_angle_deg=self.o.min_angle_deg,
                            seed=self.o.seed)

    def choose_pair(self):
        """Analyse the candidate pairs (best first, stopping when no untried pair can score
        higher) and return ``(chosen PairAnalysis or None, all analyses)``."""
        candidates = self.candidate_pairs()
        if not candidates:
            raise NotEnoughData(self._no_pair_message())
        analyses, best = [], None
        for k, (shared, a, b) in enumerate(candidates[:MAX_PAIRS_TRIED]):
            self.check_cancel("the choice of the initial pair")
            if best is not None and best.score >= shared:
                break  # the score never exceeds the number of shared marks
            res = self.analyse(a, b)
            analyses.append(res)
            self.progress(0.1 * (k + 1) / min(len(candidates), MAX_PAIRS_TRIED), "choosing the initial pair")
            if res.kind == "general" and (best is None or res.score > best.score):
                best = res
        if best is None:
            planar = [r for r in analyses if r.kind == "planar" and r.R is not None]
            if planar:
                best = max(planar, key=lambda r: r.score)
        return best, analyses

    def _no_pair_message(self):
        V = np.zeros((self.M, self.N), dtype=np.int32)
        V[self.mp, self.mpt] = 1
        S = V @ V.T
        np.fill_diagonal(S, -1)
        if self.M < 2:
            return f"{FUNC} needs 2 photos with marks, the project has {self.M}"
        i, j = np.unravel_index(np.argmax(S), S.shape)
        return (
            f"{FUNC}: no two photos share {MIN_PAIR_MARKS} marked points; the best pair, {self.p.photos[i].name!r} "
            f"and {self.p.photos[j].name!r}, shares {max(int(S[i, j]), 0)}: mark more points on both"
        )

    # ------------------------------------------------------------------ two-view start
    def start(self, pair, reuse_pose=True):
        """Register the pair: relative pose, triangulation, bundle adjustment."""
        a, b = pair.a, pair.b
        shared = pair.points
        ma, mb = self.mark_at[a, shared], self.mark_at[b, shared]
        x1, x2 = self.ideal(ma), self.ideal(mb)
        if reuse_pose and pair.R is not None:
            R, t, inl = pair.R, pair.t, pair.inliers
        else:
            R, t, inl = ransac_relative_pose(x1, x2, self.K(a), self.K(b), threshold=self.thr, seed=self.o.seed)
        self.R[a], self.t[a] = np.eye(3), np.zeros(3)
        self.R[b], self.t[b] = R, t
        self.registered[[a, b]] = True
        self.use[ma[~inl]] = False
        self.use[mb[~inl]] = False
        self.pair = (a, b)
        self.triangulate_new()
        if self.solved_points().sum() < 5:
            raise NotEnoughData(
                f"{FUNC}: the initial photos {self.p.photos[a].name!r} and {self.p.photos[b].name!r} give only "
                f"{int(self.solved_points().sum())} points with enough parallax; take photos further apart"
            )
        self.bundle(final=False)

    # ------------------------------------------------------------------ triangulation
    def triangulate_new(self):
        """Triangulate unsolved points with >= 2 usable marks on solved photos (module docstring)."""
        reg = np.flatnonzero(self.registered)
        if len(reg) < 2:
            return 0
        marks = self.mark_at[reg]  # (m, N)
        usable = (marks >= 0) & self.use[np.maximum(marks, 0)]
        todo = ~self.solved_points() & (usable.sum(axis=0) >= 2)
        cols = np.flatnonzero(todo)
        if not len(cols):
            return 0
        vis = usable[:, cols]
        mk = marks[:, cols]
        x = np.full(vis.shape + (2,), np.nan)
        x[vis] = self.ideal(mk[vis])
        P = self.P(reg)
        Rt = np.concatenate([self.R[reg], self.t[reg][:, :, None]], axis=2)
        f = np.array([self.groups[g].f for g in self.group_of_photo[reg]])
        xn = (x - self.pp[reg][:, None, :]) / f[:, None, None]  # normalised marks (NaN where unseen)
        centers = self.centers()[reg]
        limit = 2.0 * self.thr
        accepted = np.zeros(len(cols), bool)
        X_all = np.full((len(cols), 3), np.nan)
        active = np.ones(len(cols), bool)
        for _ in range(3):
            idx = np.flatnonzero(active & (vis.sum(axis=0) >= 2))
            if not len(idx):
                break
            X = triangulate(P, x[:, idx], vis[:, idx], refine="iterative")
            h = np.einsum("mij,nj->mni", P, np.hstack([np.nan_to_num(X), np.ones((len(idx), 1))]))
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.linalg.norm(h[..., :2] / h[..., 2:3] - x[:, idx], axis=2)
            err[~(h[..., 2] > 0)] = np.inf
            err = np.where(vis[:, idx], np.nan_to_num(err, nan=np.inf), 0.0)
            bad = err > limit
            good = np.isfinite(X).all(axis=1) & ~bad.any(axis=0)
            X_all[idx[good]] = X[good]
            accepted[idx[good]] = True
            active[idx[good]] = False
            # points with a bad mark: drop the mark whose removal lets the others agree best
            # (leave-one-out; the largest residual is often on a good mark, since the bad one
            # pulls the point towards itself) and try again while >= 2 marks remain
            retry = np.flatnonzero(~good)
            if not len(retry):
                break
            can = vis[:, idx[retry]].sum(axis=0) >= 3
            active[idx[retry[~can]]] = False
            r_idx = idx[retry[can]]
            if not len(r_idx):
                break
            drop_rows = self._leave_one_out(Rt, xn[:, r_idx], vis[:, r_idx])
            vis[drop_rows, r_idx] = False
            self.use[mk[drop_rows, r_idx]] = False
        if not accepted.any():
            return 0
        # triangulation-angle check (rays from the solved photos that see the point)
        sel = np.flatnonzero(accepted)
        obs_cam, obs_pt = np.nonzero(vis[:, sel])
        angles = triangulation_angles_deg(centers, X_all[sel], obs_cam, obs_pt)
        wide = angles >= self.o.min_angle_deg
        self.low_angle[cols[sel[~wide]]] = True
        keep = cols[sel[wide]]
        self.X[keep] = X_all[sel[wide]]
        self.low_angle[keep] = False
        return len(keep)

    def retriangulate_disputed(self):
        """Take back rejected marks that agree with the solution now, and triangulate again, from
        all their marks, solved points with >= 3 marks of which 2 or more still disagree: a bad
        mark in the photos a point was first triangulated from can slide along the epipolar line
        undetected, and the good marks of later photos then look wrong. A point that cannot be
        triangulated again keeps its position and mark flags."""
        k = np.flatnonzero(self.registered[self.mp] & self.solved_points()[self.mpt] & ~self.use)
        if not len(k):
            return
        # rejected marks that agree with the current solution are simply taken back
        err = np.nan_to_num(np.linalg.norm(self.residuals(k), axis=1), nan=np.inf)
        agree = err <= 2.0 * self.thr
        self.use[k[agree]] = True
        # a point is disputed when two or more of its marks disagree with it: one bad mark is an
        # outlier, several suggest the point itself is wrong
        k = np.flatnonzero(self.registered[self.mp] & self.solved_points()[self.mpt])
        marks = np.bincount(self.mpt[k], minlength=self.N)
        rejected = np.bincount(self.mpt[k[~self.use[k]]], minlength=self.N)
        disputed = self.solved_points() & (marks >= 3) & (rejected >= 2)
        if not disputed.any():
            return
        old_X, old_use = self.X.copy(), self.use.copy()
        self.X[disputed] = np.nan
        self.use[k[disputed[self.mpt[k]]]] = True
        self.triangulate_new()
        failed = disputed & ~self.solved_points()
        self.X[failed] = old_X[failed]
        back = failed[self.mpt]
        self.use[back] = old_use[back]

    @staticmethod
    def _leave_one_out(Rt, xn, vis, chunk=256):
        """For points with >= 3 marks ``vis (m, n)``, the row whose mark to drop: the one
        leaving the smallest largest reprojection error among the remaining marks.

        ``Rt (m, 3, 4)`` cameras ``[R | t]`` and ``xn (m, n, 2)`` normalised marks: the linear
        triangulation of notes 2.1 (eq. 73) without each mark in turn is the smallest
        eigenvector of the point's normal matrix minus that mark's share, all in one batch.
        """
        m, n = vis.shape
        best = np.zeros(n, dtype=np.intp)
        for lo in range(0, n, chunk):
            sl = slice(lo, min(n, lo + chunk))
            v, x = vis[:, sl], xn[:, sl]
            a1 = x[..., 0, None] * Rt[:, None, 2, :] - Rt[:, None, 0, :]  # (m, k, 4) rows of eq. 73
            a2 = x[..., 1, None] * Rt[:, None, 2, :] - Rt[:, None, 1, :]
            C = np.einsum("mki,mkj->mkij", a1, a1) + np.einsum("mki,mkj->mkij", a2, a2)
            C[~v] = 0.0
            _, vec = np.linalg.eigh(C.sum(axis=0)[None] - C)  # (m, k, 4, 4), one per mark left out
            Xh = vec[..., 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                X = Xh[..., :3] / Xh[..., 3:4]  # (r, k, 3)
                Xc = np.einsum("qij,rkj->qrki", Rt[:, :, :3], X) + Rt[:, None, None, :, 3]
                err = np.linalg.norm(Xc[..., :2] / Xc[..., 2:3] - x[:, None], axis=-1)  # (q, r, k)
            err[~(Xc[..., 2] > 0)] = np.inf
            err = np.nan_to_num(err, nan=np.inf)
            others = v[:, None, :] & ~np.eye(m, dtype=bool)[:, :, None]  # mark q used when r is left out
            score = np.where(others, err, 0.0).max(axis=0)  # (r, k)
            score[~v] = np.inf
            best[sl] = np.argmin(score, axis=0)
        return best

    # ------------------------------------------------------------------ resection
    def next_photo(self):
        """The unsolved photo seeing most solved points (``None`` when none sees enough)."""
        solved = self.solved_points()
        counts = ((self.mark_at >= 0) & solved[None]).sum(axis=1)
        counts[self.registered | ~self.allowed] = -1
        for i, seen in self.failed.items():
            if counts[i] < max(seen * 1.2, seen + 3):
                counts[i] = -1  # failed before; retry only when it sees clearly more solved points
        i = int(np.argmax(counts))
        return (i, int(counts[i])) if counts[i] >= MIN_PHOTO_MARKS else (None, 0)

    def register(self, i):
        """Resect photo ``i`` from the solved points it sees; returns whether it worked."""
        solved = self.solved_points()
        marks = self.mark_at[i][solved]
        marks = marks[marks >= 0]
        X = self.X[self.mpt[marks]]
        x = self.ideal(marks)
        g = self.groups[self.group_of_photo[i]]
        tries = [None]
        if g.source == "guess" and len(marks) >= 8:
            f = self._dlt_focal(X, x, i)
            if f is not None:
                tries.insert(0, f)  # the DLT's focal first, the guess if it does not hold up
        guess = g.f
        for f in tries:
            g.f = guess if f is None else f
            try:
                R, t, inl = ransac_pnp(X, self.ideal(marks), self.K(i), threshold=2.0 * self.thr, seed=self.o.seed,
                                       min_inliers=MIN_PHOTO_MARKS, max_iterations=PNP_ITERATIONS)
            except SolverError:
                continue
            # a resection needs a clear majority of the solved points to agree with it
            if inl.sum() >= max(MIN_PHOTO_MARKS, (0.5 if f is not None else 0.25) * len(marks)):
                break
        else:
            g.f = guess
            self.failed[i] = len(marks)
            return False
        if f is not None:
            g.source = "resection"
            self.warnings.append(
                f"camera {g.name!r}: focal length {f:.1f} px estimated by resection (DLT) of photo "
                f"{self.p.photos[i].name!r}"
            )
        self.R[i], self.t[i] = R, t
        self.registered[i] = True
        self.failed.pop(i, None)
        self.use[marks] = inl
        return True

    def grow(self, max_photos=None, fraction=(0.25, 0.75), bundle_each=True):
        """Add photos until none can be added (or ``max_photos`` are solved); bundle-adjust on the
        way (``bundle_each``) when the solved set has grown enough."""
        lo, hi = fraction
        while max_photos is None or self.registered.sum() < max_photos:
            self.check_cancel("adding photos")
            i, seen = self.next_photo()
            if i is None:
                break
            n = int(self.registered.sum())
            self.progress(lo + (hi - lo) * n / max(self.allowed.sum(), 1),
                          f"adding photo {self.p.photos[i].name} ({seen} solved points seen)")
            if not self.register(i):
                continue
            self.triangulate_new()
            n = int(self.registered.sum())
            if bundle_each and (n <= EARLY_BA_PHOTOS or n >= BA_GROWTH * self.last_ba_photos):
                self.retriangulate_disputed()
                self.bundle(final=False)

    # ------------------------------------------------------------------ bundle adjustment
    def bundle_marks(self):
        """Usable marks of solved photos on solved points, pruned to what bundle_adjust accepts
        (points seen twice, photos with >= 3 marks)."""
        k = np.flatnonzero(self.use & self.registered[self.mp] & self.solved_points()[self.mpt])
        while len(k):
            keep = np.bincount(self.mpt[k], minlength=self.N)[self.mpt[k]] >= 2
            keep &= np.bincount(self.mp[k], minlength=self.M)[self.mp[k]] >= 3
            if keep.all():
                break
            k = k[keep]
        return k

    def refine_sets(self, final):
        """Per group, the intrinsics bundle adjustment may refine now."""
        enough = self.registered.sum() >= 3
        sets = []
        for g in self.groups:
            names = []
            if enough and g.refine_focal:
                names.append("focal")
            if enough and (final or self.registered.sum() >= 4):
                names += list(g.refine_dist)
            sets.append(tuple(names))
        return sets

    def bundle(self, final, loss=None, marks=None, max_iterations=None, fraction=None, refine=True):
        """Bundle-adjust solved photos and points on ``marks`` (default :meth:`bundle_marks`)."""
        self.check_cancel("bundle adjustment")
        k = self.bundle_marks() if marks is None else marks
        if not len(k):
            return None
        reg = np.flatnonzero(self.registered)
        cam_index = np.full(self.M, -1, dtype=np.intp)
        cam_index[reg] = np.arange(len(reg))
        pts = np.unique(self.mpt[k])
        pt_index = np.full(self.N, -1, dtype=np.intp)
        pt_index[pts] = np.arange(len(pts))
        cameras = [self.camera(i) for i in reg]
        groups = self.group_of_photo[reg]
        sets = self.refine_sets(final) if refine else [()] * len(self.groups)
        distinct = sorted({sets[g] for g in set(groups.tolist())}, key=len, reverse=True)
        distinct = [s for s in distinct if s] or [()]
        loss = self.o.loss if loss is None else loss
        points = self.X[pts]
        result = None
        lo, hi = fraction if fraction is not None else (None, None)
        for n_pass, names in enumerate(distinct):
            held = [g for g in set(groups.tolist()) if sets[g] != names]

            def relay(frac, message, n_pass=n_pass):
                if lo is not None:
                    self.progress(lo + (hi - lo) * (n_pass + frac) / len(distinct), message)

            result = bundle_adjust(
                cameras, points, cam_index[self.mp[k]], pt_index[self.mpt[k]], self.xy[k],
                refine_intrinsics=names, intrinsics_groups=groups, fixed_groups=held if names else (),
                loss=loss, loss_scale=0.5 * self.thr,
                max_iterations=max_iterations or (self.o.max_iterations if final else 30),
                progress=relay if lo is not None else None, cancel=self.cancel_cb,
            )
            if result.stop_reason == "cancelled":
                raise Cancelled(f"{FUNC}: cancelled by the caller during bundle adjustment")
            cameras, points = result.cameras, result.points
        for j, i in enumerate(reg):
            self.R[i], self.t[i] = cameras[j].R, cameras[j].t
        for gi in set(groups.tolist()):
            cam = cameras[int(np.flatnonzero(groups == gi)[0])]
            self.groups[gi].f = float(cam.K[0, 0])
            self.groups[gi].dist = tuple(cam.dist)
        self.X[pts] = points
        if len(result.behind):
            self.use[k[result.behind]] = False
        self.last_ba_photos = int(self.registered.sum())
        return result

    # ------------------------------------------------------------------ final stage
    def finish(self):
        """Final bundle adjustment, outlier test and re-solve (module docstring, step 7)."""
        t0 = time.perf_counter()
        self.retriangulate_disputed()
        self.use[self.registered[self.mp]] = True
        self.triangulate_new()
        self.use[self.registered[self.mp]] = True
        self.bundle(final=True, fraction=(0.75, 0.88))
        outliers = self.outlier_test()
        for round_ in range(2):
            self.check_cancel("the outlier test")
            self.use = ~outliers
            self.drop_unsupported()
            self.bundle(final=True, loss="linear", fraction=(0.88 + 0.05 * round_, 0.93 + 0.05 * round_))
            new = self.outlier_test()
            if np.array_equal(new, outliers):
                break
            outliers = new
        self.use = ~outliers
        self.drop_unsupported()
        self.timings["final bundle adjustment"] = time.perf_counter() - t0
        return outliers

    def outlier_test(self):
        """``(K,)`` flags of marks (solved photo and point) with a large reprojection error."""
        k = np.flatnonzero(self.registered[self.mp] & self.solved_points()[self.mpt])
        flags = np.zeros(len(self.xy), bool)
        if not len(k):
            return flags
        err = np.linalg.norm(self.residuals(k), axis=1)
        err = np.nan_to_num(err, nan=np.inf)
        used = self.use[k] & np.isfinite(err)
        base = err[used]
        sigma = np.median(base) / RAYLEIGH_MEDIAN if len(base) else 0.0
        # Residuals of a least-squares fit are smaller than the mark noise by sqrt(redundancy)
        # (1 - parameters / residuals); with few photos per point that is a factor ~0.7, and
        # a test on the residuals' own scale would flag good marks.
        n_params = 3 * len(np.unique(self.mpt[k[used]])) + 6 * int(self.registered.sum()) - 7
        redundancy = 1.0 - n_params / max(2 * len(base), 1)
        sigma /= np.sqrt(max(redundancy, 0.1))
        self.outlier_limit = max(self.o.outlier_sigmas * sigma, self.o.min_outlier_px)
        flags[k] = err > self.outlier_limit
        return flags

    def drop_unsupported(self):
        """Points with fewer than 2 usable marks on solved photos become unsolved."""
        k = np.flatnonzero(self.use & self.registered[self.mp])
        count = np.bincount(self.mpt[k], minlength=self.N)
        lost = self.solved_points() & (count < 2)
        self.X[lost] = np.nan
        return lost

    def truncated_cost(self, photos, tau):
        """``(cost, inlier fraction)``: the sum over the marks of ``photos`` on points seen twice
        there of ``min(|r|^2, tau^2)`` (unsolved point or photo: ``tau^2``), a score comparable
        between solves, and the fraction of those marks with ``|r| < tau / 2``."""
        sel = np.isin(self.mp, photos)
        count = np.bincount(self.mpt[sel], minlength=self.N)
        k = np.flatnonzero(sel & (count[self.mpt] >= 2))
        ok = self.registered[self.mp[k]] & self.solved_points()[self.mpt[k]]
        sq = np.full(len(k), tau * tau)
        if ok.any():
            r = np.sum(self.residuals(k[ok]) ** 2, axis=1)
            sq[ok] = np.minimum(np.nan_to_num(r, nan=tau * tau), tau * tau)
        return float(sq.sum()), float(np.mean(sq < 0.25 * tau * tau)) if len(k) else 0.0


# ---------------------------------------------------------------------------- entry point
def reconstruct(project, progress=None, cancel=None, **options):
    """Solve a project: cameras and 3D points from its marks (module docstring for the stages).

    ``project``: the project document (dict), a path to its JSON file, or a
    :class:`~.project.Project`. ``progress(fraction, message)`` is called between stages and
    during bundle adjustment; ``cancel() -> bool`` is polled there and makes the solve raise
    :class:`~.errors.Cancelled`.

    Keyword options: ``threshold_px`` (inlier threshold of the robust estimators, default
    ``max(2, 0.001 x the largest image side)``), ``min_angle_deg`` (1.5: points whose rays meet
    at less are not triangulated), ``loss`` ("cauchy"; robust loss of the intermediate and first
    final bundle adjustments, scale ``threshold_px / 2``), ``outlier_sigmas`` (5) and
    ``min_outlier_px`` (1.5): the outlier test, ``max_iterations`` (100, final bundle
    adjustment), ``seed`` (0, RANSAC), ``self_calibration`` (True).

    Returns a :class:`~.result.ReconstructionResult` whose ``to_json()`` is the contract's
    result document; ``warnings`` say what could not be solved and why, ``stats`` hold the
    initial pair, the geometry found ("general", "planar", "pure rotation"), where each focal
    length came from, the frame and the timings. Raises :class:`~.errors.InvalidInput` for a bad
    project (naming the photo and point), :class:`~.errors.NotEnoughData` when no two photos can
    start a solve (naming them), :class:`~.errors.Cancelled`.
    """
    started = time.perf_counter()
    unknown = set(options) - set(Options.__dataclass_fields__)
    if unknown:
        raise InvalidInput(f"{FUNC}: unknown option(s) {sorted(unknown)}; accepted: "
                           f"{', '.join(Options.__dataclass_fields__)}")
    opts = Options(**options)
    proj = project if hasattr(project, "marks_xy") else load_project(project)
    models = {proj.cameras[ph.camera].model for ph in proj.photos}
    if "orthographic" in models:
        if len(models) > 1:
            ortho = [ph.name for ph in proj.photos if proj.cameras[ph.camera].model == "orthographic"]
            persp = [ph.name for ph in proj.photos if proj.cameras[ph.camera].model != "orthographic"]
            raise InvalidInput(
                f"{FUNC}: the project mixes parallel (orthographic) photos ({', '.join(map(repr, ortho[:3]))}) and "
                f"perspective photos ({', '.join(map(repr, persp[:3]))}); solving both together is not supported: "
                "solve them as separate projects or give all photos one kind of camera"
            )
        from .reconstruct_parallel import reconstruct_parallel

        return reconstruct_parallel(proj, opts, progress, cancel, started)
    return _reconstruct_perspective(proj, opts, progress, cancel, started)


def _input_warnings(solve):
    """Photos with too few marks and points marked once: warnings, and the photos left out."""
    p = solve.p
    warnings = []
    per_photo = np.bincount(p.marks_photo, minlength=solve.M)
    few = np.flatnonzero(per_photo < MIN_PHOTO_MARKS)
    for i in few:
        warnings.append(
            f"photo {p.photos[i].name!r} has {per_photo[i]} marks; a photo needs at least {MIN_PHOTO_MARKS} marks of "
            "points also marked on other photos to be solved: it was left unsolved"
        )
    per_point = np.bincount(p.marks_point, minlength=solve.N)
    once = np.flatnonzero(per_point == 1)
    if len(once):
        where = {int(pt): p.photos[int(ph)].name for ph, pt in zip(p.marks_photo, p.marks_point, strict=True)
                 if per_point[pt] == 1}
        listed = ", ".join(f"{p.point_names[j]!r} (on {where[j]!r})" for j in once[:5])
        more = f" and {len(once) - 5} more" if len(once) > 5 else ""
        warnings.append(f"{len(once)} point(s) marked on one photo only cannot be solved: {listed}{more}; "
                        "mark them on a second photo")
    unmarked = np.flatnonzero(per_point == 0)
    if len(unmarked):
        warnings.append(f"{len(unmarked)} point(s) have no marks: "
                        f"{', '.join(repr(p.point_names[j]) for j in unmarked[:5])}")
    return warnings, few


def _reconstruct_perspective(proj, opts, progress, cancel, started):
    if len(proj.photos) < 2:
        raise NotEnoughData(f"{FUNC} needs at least 2 photos, the project has {len(proj.photos)}")
    solve = _Solve(proj, opts, progress, cancel)
    warnings, few = _input_warnings(solve)
    solve.allowed[few] = False
    if solve.allowed.sum() < 2:
        names = ", ".join(f"{proj.photos[i].name!r} ({int(np.sum(proj.marks_photo == i))} marks)" for i in few[:4])
        raise NotEnoughData(
            f"{FUNC}: fewer than 2 photos have the {MIN_PHOTO_MARKS} marks a solve needs: {names}; mark more points"
        )
    timings = {}
    t0 = time.perf_counter()
    solve.progress(0.0, "checking focal lengths")
    solve.focal_from_control_resection()
    pair, analyses = solve.choose_pair()
    timings["initial pair"] = time.perf_counter() - t0
    if pair is None:
        rotation = [r for r in analyses if r.kind == "rotation"]
        if rotation:
            focals = [r.focal_from_h for r in rotation if r.focal_from_h is not None]
            best = max(rotation, key=lambda r: len(r.points))
            if focals:
                best.focal_from_h = float(np.median(focals))  # every analysed pair votes
            return _rotation_result(solve, best, warnings, timings, started)
        reasons = "; ".join(f"{proj.photos[r.a].name!r}-{proj.photos[r.b].name!r}: {r.reason}" for r in analyses[:3])
        raise NotEnoughData(f"{FUNC}: no pair of photos gives a starting geometry ({reasons}); mark more points "
                            "shared by two photos taken from different places")
    geometry = "general"
    if pair.kind == "planar":
        geometry = "planar"
        warnings.append(
            f"the initial photos {proj.photos[pair.a].name!r} and {proj.photos[pair.b].name!r} are related by a "
            "homography: the marked points lie (nearly) on one plane; the solve assumes the focal lengths are right "
            "and is weaker than with points in depth"
        )

    # focal lengths still unknown for the pair: projective + control points, else self-calibration
    t0 = time.perf_counter()
    ga, gb = (solve.groups[solve.group_of_photo[i]] for i in (pair.a, pair.b))
    changed = False
    if "guess" in (ga.source, gb.source):
        changed = solve.focal_from_projective(pair.a, pair.b)
        if not changed and opts.self_calibration:
            from .self_calibration import self_calibrate

            changed = self_calibrate(solve, pair)
    timings["focal length"] = time.perf_counter() - t0
    for g in solve.groups:
        if g.source == "guess" and np.any(solve.group_of_photo[solve.allowed] == solve.groups.index(g)):
            warnings.append(
                f"camera {g.name!r}: no focal length given and none could be estimated yet; starting from a guess of "
                f"{FOCAL_GUESS} x the larger image side ({g.f:.0f} px)"
                + (" and refining it by bundle adjustment" if g.refine_focal else "")
            )

    t0 = time.perf_counter()
    if pair.kind == "planar" or pair.h_inlier_ratio >= PLANAR_H_RATIO:
        pair, changed = resolve_planar_ambiguity(solve, pair, changed)
    solve.progress(0.25, f"starting from {proj.photos[pair.a].name} and {proj.photos[pair.b].name}")
    solve.start(pair, reuse_pose=not changed)
    solve.grow()
    timings["adding photos"] = time.perf_counter() - t0
    outliers = solve.finish()
    timings["final bundle adjustment"] = solve.timings["final bundle adjustment"]
    warnings += solve.warnings
    warnings += _solution_warnings(solve, outliers)

    solved = solve.solved_points()
    if solved.sum() >= 4:
        Xs = solve.X[solved] - solve.X[solved].mean(axis=0)
        sv = np.linalg.svd(Xs, compute_uv=False)
        if sv[2] < 0.01 * sv[0]:
            geometry = "planar"
            warnings.append("the solved points lie on one plane (planar scene): depth is only as good as the photos' "
                            "spread of viewpoints")

    # frame
    t0 = time.perf_counter()
    a, b = pair.a, pair.b
    C = solve.centers()
    default = default_frame(solve.R[a], C[a], C[b])
    centroid = solve.X[solved].mean(axis=0) if solved.any() else np.zeros(3)
    frame, reports, frame_warnings = choose_frame(solve.X, proj.control_xyz, proj.constraints, proj.point_names,
                                                  default, C[solve.registered] - centroid)
    warnings += frame_warnings
    cameras = []
    for i in range(solve.M):
        if not solve.registered[i]:
            cameras.append(None)
            continue
        R, t = frame.camera(solve.R[i], solve.t[i])
        cam = solve.camera(i)
        cameras.append(Camera(cam.K, R, t, cam.dist, cam.width, cam.height))
    points = frame.apply(solve.X)
    timings["frame"] = time.perf_counter() - t0
    stats = {
        "initial_pair": [proj.photos[a].name, proj.photos[b].name],
        "geometry": geometry,
        "focal_source": {g.name: g.source for g in solve.groups},
        "frame": reports,
        "outlier_limit_px": float(getattr(solve, "outlier_limit", np.nan)),
        "timings": timings,
    }
    solve.progress(1.0, "done")
    return ReconstructionResult(proj, cameras, points, outliers=outliers, warnings=warnings,
                                seconds=time.perf_counter() - started, stats=stats)


def resolve_planar_ambiguity(solve, pair, changed):
    """Two photos of a (nearly) flat scene fit two relative poses equally well (the homography's
    twofold ambiguity, :func:`~.initial_pair.decompose_homography`); a third photo tells them
    apart. Each candidate (and the essential matrix's own pose) starts a solve of the pair and up
    to 2 more photos; the one with the lowest truncated reprojection error is kept. Returns
    ``(pair, changed)`` with ``changed`` False when the pose of the returned pair is to be used."""
    import copy

    from .fundamental import fundamental_from_pose, sampson_distance
    from .initial_pair import decompose_homography
    from .self_calibration import core_photos
    from .so3 import rotation_angle_deg

    a, b = pair.a, pair.b
    ma, mb = solve.mark_at[a, pair.points], solve.mark_at[b, pair.points]
    x1, x2 = solve.ideal(ma), solve.ideal(mb)
    Ka, Kb = solve.K(a), solve.K(b)
    candidates = []
    if not changed and pair.R is not None:
        candidates.append((pair.R, pair.t))
    if pair.H is not None:
        try:
            candidates += [(R, t) for R, t, _ in decompose_homography(pair.H, Ka, Kb, x1)]
        except np.linalg.LinAlgError:
            pass
    distinct = []
    for R, t in candidates:
        if all(rotation_angle_deg(R, R2) > 1.0 or np.linalg.norm(t - t2) > 0.05 for R2, t2 in distinct):
            distinct.append((R, t))
    core = core_photos(solve, pair)[:4]
    if len(distinct) < 2:
        return pair, changed
    if len(core) < 3:
        solve.warnings.append(
            f"{solve.p.photos[a].name!r} and {solve.p.photos[b].name!r} see a (nearly) flat scene, which two photos "
            "leave ambiguous (two relative poses fit); the solution may be the wrong one: add a third photo"
        )
        return pair, changed
    tau = 2.0 * solve.thr
    trials = []
    for R, t in distinct:
        solve.check_cancel("the choice between the two poses of a planar scene")
        trial = copy.copy(pair)
        d = sampson_distance(fundamental_from_pose(Ka, Kb, R, t), x1, x2)
        trial.R, trial.t, trial.inliers = R, t, np.nan_to_num(d, nan=np.inf) < solve.thr
        if trial.inliers.sum() < 8:
            continue
        sub = _Solve(solve.p, solve.o, cancel=solve.cancel_cb, photos=core, groups=copy.deepcopy(solve.groups))
        try:
            sub.start(trial, reuse_pose=True)
            sub.grow(max_photos=len(core))
            sub.bundle(final=False)
        except Cancelled:
            raise
        except SolverError:
            continue
        trials.append((sub.truncated_cost(core, tau)[0], len(trials), trial))
    if not trials:
        return pair, changed
    return min(trials, key=lambda tr: tr[:2])[2], False


def _solution_warnings(solve, outliers):
    """Photos and points left unsolved, and why; weak geometry."""
    p = solve.p
    out = []
    for i in np.flatnonzero(solve.allowed & ~solve.registered):
        seen = int(((solve.mark_at[i] >= 0) & solve.solved_points()).sum())
        out.append(f"photo {p.photos[i].name!r} could not be solved: it sees {seen} solved points (at least "
                   f"{MIN_PHOTO_MARKS} that agree are needed); mark more points shared with the solved photos")
    marked_twice = np.bincount(p.marks_point, minlength=solve.N) >= 2
    unsolved = np.flatnonzero(~solve.solved_points() & marked_twice)
    if len(unsolved):
        low = [j for j in unsolved if solve.low_angle[j]]
        other = [j for j in unsolved if not solve.low_angle[j]]
        if low:
            out.append(f"{len(low)} point(s) not solved because their rays meet at less than {solve.o.min_angle_deg:g} "
                       f"degrees: {', '.join(repr(p.point_names[j]) for j in low[:5])}; mark them on a photo taken "
                       "from further aside")
        if other:
            out.append(f"{len(other)} point(s) not solved (marks disagree, or on unsolved photos): "
                       f"{', '.join(repr(p.point_names[j]) for j in other[:5])}")
    n_out = int(outliers.sum())
    if n_out:
        worst = np.flatnonzero(outliers)[:5]
        out.append(f"{n_out} mark(s) flagged as outliers (reprojection error above "
                   f"{solve.outlier_limit:.2f} px) and left out of the solve: "
                   + ", ".join(f"{p.point_names[p.marks_point[k]]!r} on {p.photos[p.marks_photo[k]].name!r}"
                               for k in worst))
    reg = np.flatnonzero(solve.registered)
    solved = solve.solved_points()
    k = np.flatnonzero(solve.use & solve.registered[solve.mp] & solved[solve.mpt])
    if len(k) and solved.sum() >= 3:
        angles = triangulation_angles_deg(solve.centers(), np.nan_to_num(solve.X), solve.mp[k], solve.mpt[k])
        median = float(np.nanmedian(angles[solved]))
        if median < 5.0:
            out.append(f"weak geometry: the rays of a typical point meet at {median:.1f} degrees; photos taken further "
                       "apart give better depth")
    per_photo = np.bincount(solve.mp[k], minlength=solve.M)
    for i in reg:
        if per_photo[i] < 10:
            out.append(f"photo {p.photos[i].name!r} is solved from only {per_photo[i]} marks: its pose is weak")
    return out


def _rotation_result(solve, pair, warnings, timings, started):
    """Photos taken from one place: orientations (and focal length) from homographies, no points."""
    p = solve.p
    a = pair.a
    g = solve.groups[solve.group_of_photo[a]]
    if g.source == "guess" and pair.focal_from_h is not None:
        g.f, g.source = float(pair.focal_from_h), "homography"
    solve.R[a] = np.eye(3)
    solve.registered[a] = True
    while True:
        reg = np.flatnonzero(solve.registered)
        rest = np.flatnonzero(~solve.registered & solve.allowed)
        if not len(rest):
            break
        shared = ((solve.mark_at[reg][:, None, :] >= 0) & (solve.mark_at[rest][None, :, :] >= 0)).sum(axis=2)
        r, c = np.unravel_index(np.argmax(shared), shared.shape)
        if shared[r, c] < 4:
            break
        i, j = reg[r], rest[c]
        pts = np.flatnonzero((solve.mark_at[i] >= 0) & (solve.mark_at[j] >= 0))
        xi, xj = solve.ideal(solve.mark_at[i, pts]), solve.ideal(solve.mark_at[j, pts])
        try:
            H, inl = ransac_homography(xi, xj, threshold=solve.thr, seed=solve.o.seed)
            R = rotation_from_homography(H, solve.K(i), solve.K(j))
        except SolverError:
            solve.allowed[j] = False
            continue
        # the homography's inliers, then the rotation itself by least squares on the rays
        # (Kabsch: 3 parameters instead of the homography's 8, far less sensitive to noise)
        bi = np.hstack([xi[inl], np.ones((int(inl.sum()), 1))]) @ np.linalg.inv(solve.K(i)).T
        bj = np.hstack([xj[inl], np.ones((int(inl.sum()), 1))]) @ np.linalg.inv(solve.K(j)).T
        bi /= np.linalg.norm(bi, axis=1, keepdims=True)
        bj /= np.linalg.norm(bj, axis=1, keepdims=True)
        if inl.sum() >= 3:
            R = nearest_rotation(bj.T @ bi)
        solve.R[j] = R @ solve.R[i]
        solve.registered[j] = True
    warnings.append(
        f"pure rotation: the photos were taken from one place (the camera turned about its centre; "
        f"{p.photos[pair.a].name!r} and {p.photos[pair.b].name!r}: {pair.reason}); 3D points cannot be triangulated, "
        "only the orientations" + (" and the focal length" if g.source == "homography" else "")
        + " were solved: take photos from different positions to solve points"
    )
    for i in np.flatnonzero(~solve.registered):
        warnings.append(f"photo {p.photos[i].name!r} could not be solved (too few marks shared with the others)")
    frame = Similarity(1.0, default_frame(np.eye(3), np.zeros(3), np.zeros(3)).R, np.zeros(3))
    cameras = []
    for i in range(solve.M):
        if solve.registered[i]:
            R, t = frame.camera(solve.R[i], np.zeros(3))
            cam = solve.camera(i)
            cameras.append(Camera(cam.K, R, t, cam.dist, cam.width, cam.height))
        else:
            cameras.append(None)
    stats = {
        "initial_pair": [p.photos[pair.a].name, p.photos[pair.b].name],
        "geometry": "pure rotation",
        "focal_source": {g.name: g.source for g in solve.groups},
        "frame": ["first photo at the origin looking along +Y, Z up; all photos at the origin"],
        "timings": timings,
    }
    return ReconstructionResult(p, cameras, np.full((solve.N, 3), np.nan), warnings=warnings,
                                seconds=time.perf_counter() - started, stats=stats)
