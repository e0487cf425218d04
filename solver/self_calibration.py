"""Self-calibration of an unknown focal length shared by the photos of one camera.

Notes 2.11 announce it ("if we have more than two cameras and they all have the same (but
unknown) internal calibration, we can actually find this correcting transformation") without
giving a method. The method here is the simple, robust one: a metric reconstruction is only
consistent with all photos for the right focal length, so

1. take a *core* of photos: the initial pair and up to :data:`CORE_EXTRA` photos that see most
   of its points (at least 3 photos in all: two views with a shared focal length are a
   critical configuration whenever their optical axes meet, as when both aim at one object);
2. for each candidate focal length in :data:`CANDIDATES` (times the larger image side), solve
   the core with the calibrated pipeline (essential matrix, resection, triangulation) and
   bundle-adjust it *with the focal length free* (shared by the group); the sweep stops early
   once the two best candidates end at the same focal length (within :data:`AGREEMENT`), or
   one solves all core photos with :data:`GOOD_FIT` of the marks within ``tau / 2``;
3. keep the candidate with the lowest truncated reprojection error
   ``sum(min(|r|^2, tau^2))`` over all core marks (a mark whose point or photo could not be
   solved counts ``tau^2``, so solves that lost points do not win by shedding marks);
   its bundle-adjusted focal length is the estimate.

Candidates are a factor ~1.6 apart; a bundle adjustment started within that factor
converges to the right focal length in practice, so the sweep finds the basin and the bundle
adjustment the value. Principal points stay at the image centres, pixels square.
"""

import copy

import numpy as np

from .errors import Cancelled, SolverError

CANDIDATES = (1.0, 0.62, 1.6, 2.6, 0.4, 4.0)  # most likely first (see the sweep's early stop)
AGREEMENT = 0.01  # two candidates whose adjusted focal lengths agree this well end the sweep
GOOD_FIT = 0.9  # ... and so does one that solves the whole core with this fraction of marks fitting
CORE_EXTRA = 3
USUAL_FOCAL = (0.4, 3.0)  # focal lengths outside this range (x the image size) get a warning


def core_photos(solve, pair):
    """The pair and up to :data:`CORE_EXTRA` allowed photos seeing most of the pair's points."""
    seen = (solve.mark_at[:, pair.points] >= 0).sum(axis=1)
    seen[[pair.a, pair.b]] = -1
    seen[~solve.allowed] = -1
    order = [int(i) for i in np.argsort(-seen, kind="stable") if seen[i] >= 8][:CORE_EXTRA]
    return [pair.a, pair.b] + order


def self_calibrate(solve, pair):
    """Estimate the focal length of the groups of ``solve`` whose focal is a guess; returns
    whether it did (it needs a core of 3 photos). Adds a warning saying what was found."""
    from .reconstruct import _Solve

    unknown = [gi for gi, g in enumerate(solve.groups) if g.source == "guess"]
    core = core_photos(solve, pair)
    names = [solve.p.photos[i].name for i in core]
    if len(core) < 3:
        solve.warnings.append(
            f"self-calibration needs 3 photos sharing points with {names[0]!r} and {names[1]!r}; the focal length "
            "stays a guess: give focal_px, control points, or more photos"
        )
        return False
    base = {gi: float(solve.size[solve.group_of_photo == gi].max()) for gi in unknown}
    tau = 2.0 * solve.thr
    trials, failures = [], []
    for n, c in enumerate(CANDIDATES):
        solve.check_cancel("self-calibration")
        solve.progress(0.1 + 0.15 * n / len(CANDIDATES), f"self-calibration: trying focal {c:g} x image size")
        groups = copy.deepcopy(solve.groups)
        for gi in unknown:
            groups[gi].f = c * base[gi]
            groups[gi].source = "self-calibration"
        for g in groups:
            g.refine_dist = ()
        sub = _Solve(solve.p, solve.o, cancel=solve.cancel_cb, photos=core, groups=groups)
        try:
            sub.start(pair, reuse_pose=False)
            sub.grow(max_photos=len(core))
            if sub.registered.sum() >= 3:
                sub.bundle(final=False, max_iterations=50)
        except Cancelled:
            raise
        except SolverError as exc:
            failures.append(f"{c:g}: {exc}")
            continue
        if sub.registered.sum() < 3:
            failures.append(f"{c:g}: only {int(sub.registered.sum())} photos solved")
            continue
        cost, inliers = sub.truncated_cost(core, tau)
        trials.append((cost, c, [sub.groups[gi].f for gi in unknown], inliers))
        if inliers >= GOOD_FIT:
            break  # every core photo solved and nearly every mark fits: this is the basin
        if len(trials) >= 2:
            best, second = sorted(trials, key=lambda tr: tr[0])[:2]
            if all(abs(f1 / f2 - 1.0) < AGREEMENT for f1, f2 in zip(best[2], second[2], strict=True)):
                break
    if not trials:
        solve.warnings.append(f"self-calibration on {', '.join(map(repr, names))} failed for every focal candidate; "
                              "the focal length stays a guess")
        return False
    solve.self_calibration_trials = trials, failures
    cost, c, focals, _ = min(trials, key=lambda tr: tr[0])
    lo, hi = 0.1, 20.0
    for gi, f in zip(unknown, focals, strict=True):
        if not (np.isfinite(f) and lo * base[gi] < f < hi * base[gi]):
            continue
        g = solve.groups[gi]
        g.f, g.source = float(f), "self-calibration"
        solve.warnings.append(
            f"camera {g.name!r}: focal length {f:.1f} px found by self-calibration on {len(core)} photos "
            f"({', '.join(map(repr, names))})"
        )
        if not USUAL_FOCAL[0] * base[gi] < f < USUAL_FOCAL[1] * base[gi]:
            solve.warnings.append(
                f"camera {g.name!r}: the self-calibrated focal length is {f / base[gi]:.2f} x the image size, which is "
                "unusual; self-calibration is weak when the photos are close together or see a flat scene: check it "
                "or give focal_px"
            )
    return any(solve.groups[gi].source == "self-calibration" for gi in unknown)
