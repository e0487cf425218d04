"""Robust estimation against OpenCV's RANSACs, side by side in one process.

Rows (one table):

* **homography**, every dataset of ``shared/data/homography-pairs``: the putative matches
  (label 0; ``src`` = the B points, ``dst`` = the A points, as the ground-truth H maps B to A).
  Ours :func:`solver.ransac.ransac_homography` against ``cv2.findHomography`` with
  ``USAC_MAGSAC`` and with classic ``RANSAC``. Accuracy: RMS transfer error (pixels, in A) of
  the label-1 validation points (manually annotated, exact under the ground-truth H) under
  the estimated H. ``gt-fit`` is what a least-squares fit on the label-0 pairs that the
  ground truth itself accepts reaches: the floor a robust estimator can hope for. Where it
  fails (ExtremeZoom: only 3 label-0 pairs are within 3 px of the ground truth) no 3 px
  model exists and every method's H is arbitrary; the summary also gives the error ratios
  without such rows.
* **fundamental**, synthetic two-view scenes (300 pairs, 0.5 px noise, 30 % and 50 % of the
  pairs replaced by random points): ``ransac_fundamental`` against ``cv2.findFundamentalMat``
  (``USAC_MAGSAC`` / ``FM_RANSAC``). Accuracy: RMS distance (pixels, in view 2) of the
  noise-free true correspondences to the estimated epipolar lines.
* **essential**, the same scenes with one shared ``K``: ``ransac_relative_pose`` against
  ``cv2.findEssentialMat`` (``USAC_MAGSAC`` / ``RANSAC``) + ``cv2.recoverPose``. Accuracy: the
  rotation error and the translation-direction error in degrees (their sum is the row's metric).
* **pnp**, 200 world points, 30 % / 50 % outliers: ``ransac_pnp`` against
  ``cv2.solvePnPRansac`` (default EPnP minimal samples; ``USAC_MAGSAC`` through ``UsacParams``).
  Accuracy: rotation error (degrees) plus camera-centre error relative to the scene distance.

Thresholds are the same for everybody in a row and printed in it: 3 px for homographies (on
the one-sided transfer error in ``dst``, which is what ``findHomography`` thresholds too), 1 px
for F and E (ours: Sampson distance in pixels; OpenCV's USAC: Sampson error; OpenCV's classic
FM_RANSAC: the larger of the two point-to-epipolar-line distances), 2 px reprojection error for
PnP. Everybody gets ``confidence = 0.999`` and at most 10 000 iterations. Times are the best of
several runs, in CPU seconds, with OpenCV (``cv2.setNumThreads(1)``) and NumPy's BLAS both
single-threaded (the machine is shared); the ratio columns are ours / USAC_MAGSAC (below 1: we are
more accurate or faster).

OpenCV is a benchmark peer only, never a product dependency. Run it from the repository root
in an environment with numpy, scipy and opencv-python-headless::

    /tmp/benchvenv/bin/python bench/robust.py            # or: make a venv, pip install opencv-python-headless

``gt-fit`` of the synthetic rows is the least squares on the true inliers started from the
truth: the Sampson-weighted 8-point fit for F, ``refine_essential`` for E, ``refine_pose`` for
PnP. One synthetic scene's error moves by tens of percent with its noise draw (MAGSAC beats
even the gt-fit on about a third of them), so after the table the F, E and PnP errors are
also summarised over ``--scenes`` scenes per outlier level (accuracy only, one run each): the
mean errors, the scenes where ours is at least as accurate, and the geometric mean of ours /
MAGSAC with its paired 95 % interval.

Options: ``--repeat N`` (timing repeats, default 3), ``--only homography|fundamental|essential|pnp``,
``--scenes N`` (default 30; 0 skips the summary).
"""

# ruff: noqa: B023  (the closures below are timed inside the loop iteration that defines them)
import argparse
import os
import sys
import time
from pathlib import Path

# One thread each, set before NumPy loads its BLAS: the small matrices here gain nothing from
# threads, and on the shared 2-core machine BLAS threads only fight over the cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from solver import synthetic  # noqa: E402
from solver.camera import Camera  # noqa: E402
from solver.essential import (  # noqa: E402
    cheirality_counts,
    decompose_essential,
    essential_from_pose,
    normalized_coordinates,
    refine_essential,
)
from solver.fundamental import fundamental_from_pose  # noqa: E402
from solver.errors import SolverError  # noqa: E402
from solver.homography import fit_homography, transfer_error  # noqa: E402
from solver.pnp import refine_pose  # noqa: E402
from solver.ransac import (  # noqa: E402
    _fundamental_problem,
    ransac_fundamental,
    ransac_homography,
    ransac_pnp,
    ransac_relative_pose,
)
from solver.so3 import rotation_angle_deg  # noqa: E402

SHARED = Path(os.environ.get("EPIPOLE_SHARED", ROOT.parent / "shared"))
CONFIDENCE = 0.999
MAX_ITERS = 10000


def best_time(fn, repeat):
    """Best CPU time (``time.process_time``: both sides run single-threaded, and on a shared
    machine CPU time is far steadier than wall time) of ``repeat`` calls, and the last result
    (None if it raised SolverError or cv2.error)."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.process_time()
        try:
            out = fn()
        except (SolverError, cv2.error):
            out = None
        best = min(best, time.process_time() - t0)
    return best, out


HEADER = (f"{'problem':<12} {'dataset':<16} {'thr':>4} {'metric':<14} {'ours':>9} {'MAGSAC':>9} {'RANSAC':>9} "
          f"{'gt-fit':>7} {'err o/M':>8} {'inl o/M/R':>13} {'ms ours':>8} {'ms MAG':>7} {'ms RAN':>7} {'t o/M':>6}")


def row(problem, dataset, thr, metric, errs, inliers, times, floor=np.nan, show=True):
    """Print one table row (unless ``show`` is false); returns (error ratio ours / MAGSAC, time
    ratio, gt-fit, error ours, error MAGSAC)."""
    e_o, e_m, e_r = errs

    def fmt(v, w):
        return f"{v:>{w}.3f}" if np.isfinite(v) else f"{'fail':>{w}}"

    ratio = e_o / e_m if np.isfinite(e_o) and np.isfinite(e_m) and e_m > 0 else np.nan
    inl = "/".join(str(int(i)) for i in inliers)
    if show:
        print(f"{problem:<12} {dataset:<16} {thr:>4g} {metric:<14} {fmt(e_o, 9)} {fmt(e_m, 9)} {fmt(e_r, 9)} "
              f"{fmt(floor, 7)} {fmt(ratio, 8)} {inl:>13} {times[0] * 1e3:>8.2f} {times[1] * 1e3:>7.2f} "
              f"{times[2] * 1e3:>7.2f} {times[0] / times[1]:>6.2f}", flush=True)
    return ratio, times[0] / times[1], floor, e_o, e_m


# ------------------------------------------------------------------------------------------------


def homography_rows(repeat, threshold=3.0):
    ratios = []
    for path in sorted((SHARED / "data" / "homography-pairs").glob("*_pts.txt")):
        name = path.name[: -len("_pts.txt")]
        data = np.loadtxt(path)
        H_gt = np.loadtxt(path.with_name(f"{name}_model.txt"))
        put, val = data[data[:, 6] == 0], data[data[:, 6] == 1]
        src, dst = put[:, 3:5].copy(), put[:, 0:2].copy()

        def val_rms(H):
            if H is None:
                return np.nan
            return float(np.sqrt(np.mean(transfer_error(H, val[:, 3:5], val[:, 0:2]) ** 2)))

        gt_inl = transfer_error(H_gt, src, dst) < threshold
        floor = val_rms(fit_homography(src[gt_inl], dst[gt_inl])) if gt_inl.sum() >= 4 else np.nan
        t_o, ours = best_time(lambda: ransac_homography(src, dst, threshold, CONFIDENCE, seed=0), repeat)
        res = [ours]
        times = [t_o]
        for method in (cv2.USAC_MAGSAC, cv2.RANSAC):
            t, out = best_time(lambda: cv2.findHomography(src, dst, method, threshold, maxIters=MAX_ITERS,
                                                          confidence=CONFIDENCE), repeat)
            res.append(None if out is None or out[0] is None else (out[0], out[1].ravel().astype(bool)))
            times.append(t)
        errs = [val_rms(r[0]) if r is not None else np.nan for r in res]
        inliers = [r[1].sum() if r is not None else 0 for r in res]
        ratios.append(row("homography", name, threshold, "val RMS px", errs, inliers, times, floor))
    return ratios


# ------------------------------------------------------------------------------------------------


def two_view_problem(n, outlier_ratio, seed, noise=0.5):
    """Two cameras with one shared K, noisy marks, a fraction of view-2 marks replaced by random points."""
    cams, X = synthetic.random_scene(n, 2, seed=seed)
    cams[1] = Camera(cams[0].K, cams[1].R, cams[1].t, (), cams[1].width, cams[1].height)
    clean = synthetic.project_all(cams, X)
    rng = np.random.default_rng(1000 + seed)
    x = clean + rng.normal(scale=noise, size=clean.shape)
    bad = rng.permutation(n)[: int(round(outlier_ratio * n))]
    x[1, bad] = rng.uniform([0, 0], [cams[1].width, cams[1].height], size=(len(bad), 2))
    good = np.ones(n, dtype=bool)
    good[bad] = False
    return cams, X, clean, x, good


def epipolar_rms(F, clean):
    """RMS distance in pixels of the true view-2 points to the epipolar lines F x1 of the true view-1 points."""
    if F is None:
        return np.nan
    h1 = np.c_[clean[0], np.ones(len(clean[0]))]
    h2 = np.c_[clean[1], np.ones(len(clean[1]))]
    lines = h1 @ F.T
    d = np.abs((lines * h2).sum(axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
    return float(np.sqrt(np.mean(d**2)))


def sampson_fit_fundamental(x1, x2, F, iterations=10):
    """The gt-fit of the F rows: ``ransac_fundamental``'s own refit (the 8-point fit with each
    pair's row divided by its Sampson denominator at the current ``F``, rank 2 imposed) on all
    of ``x1, x2``, iterated from ``F`` (the truth)."""
    refit = _fundamental_problem(x1, x2, "gt-fit").refit
    everything = np.ones(len(x1), dtype=bool)
    for _ in range(iterations):
        F = refit(everything, F)
    return F


def true_inlier_pose(E_true, x1, x2, K):
    """The gt-fit of the E rows: the Sampson least squares over essential matrices
    (``refine_essential``) on the true inliers, started from the truth, and the decomposition
    that puts them in front of both cameras."""
    E = refine_essential(E_true, x1, x2, K, K, max_iterations=50)
    y1, y2 = normalized_coordinates(x1, K), normalized_coordinates(x2, K)
    return max(decompose_essential(E), key=lambda pose: cheirality_counts(pose[0], pose[1], y1, y2)[0])


def fundamental_rows(repeat, threshold=1.0, n=300, seeds=(0, 1, 2), show=True):
    ratios = []
    for outliers in (0.3, 0.5):
        for seed in seeds:
            cams, X, clean, x, good = two_view_problem(n, outliers, seed)
            t_o, ours = best_time(lambda: ransac_fundamental(x[0], x[1], threshold, CONFIDENCE, seed=0), repeat)
            res, times = [ours], [t_o]
            for method in (cv2.USAC_MAGSAC, cv2.FM_RANSAC)[: 2 if show else 1]:  # (the summary: MAGSAC only)
                t, out = best_time(
                    lambda: cv2.findFundamentalMat(x[0], x[1], method, threshold, CONFIDENCE, MAX_ITERS), repeat)
                ok = out is not None and out[0] is not None and out[0].shape == (3, 3)
                res.append((out[0], out[1].ravel().astype(bool)) if ok else None)
                times.append(t)
            res, times = res + [None] * (3 - len(res)), times + [np.nan] * (3 - len(times))
            errs = [epipolar_rms(r[0], clean) if r is not None else np.nan for r in res]
            inliers = [r[1].sum() if r is not None else 0 for r in res]
            F_true = fundamental_from_pose(cams[0].K, cams[1].K, *true_relative_pose(cams))
            floor = epipolar_rms(sampson_fit_fundamental(x[0][good], x[1][good], F_true), clean)
            ratios.append(row("fundamental", f"{int(outliers * 100)}% out s{seed}", threshold, "epi RMS px",
                              errs, inliers, times, floor, show))
    return ratios


def true_relative_pose(cams):
    R = cams[1].R @ cams[0].R.T
    t = cams[1].t - R @ cams[0].t
    return R, t / np.linalg.norm(t)


def pose_errors(R, t, R0, t0):
    """Rotation error plus translation-direction error, degrees."""
    if R is None:
        return np.nan
    t = np.ravel(t) / np.linalg.norm(t)
    return float(rotation_angle_deg(R, R0) + np.degrees(np.arccos(np.clip(t @ t0, -1.0, 1.0))))


def essential_rows(repeat, threshold=1.0, n=300, seeds=(0, 1, 2), show=True):
    ratios = []
    for outliers in (0.3, 0.5):
        for seed in seeds:
            cams, X, clean, x, good = two_view_problem(n, outliers, seed)
            K = cams[0].K
            R0, t0 = true_relative_pose(cams)
            t_o, ours = best_time(lambda: ransac_relative_pose(x[0], x[1], K, K, threshold, CONFIDENCE, seed=0), repeat)
            res, times = [ours], [t_o]
            for method in (cv2.USAC_MAGSAC, cv2.RANSAC)[: 2 if show else 1]:
                def opencv():
                    E, mask = cv2.findEssentialMat(x[0], x[1], K, method, CONFIDENCE, threshold, maxIters=MAX_ITERS)
                    if E is None or E.shape != (3, 3):
                        return None
                    _, R, t, mask_pose = cv2.recoverPose(E, x[0], x[1], K, mask=mask.copy())
                    return R, t.ravel(), mask.ravel().astype(bool)
                t, out = best_time(opencv, repeat)
                res.append(out)
                times.append(t)
            res, times = res + [None] * (3 - len(res)), times + [np.nan] * (3 - len(times))
            errs = [pose_errors(r[0], r[1], R0, t0) if r is not None else np.nan for r in res]
            inliers = [r[2].sum() if r is not None else 0 for r in res]
            floor = pose_errors(*true_inlier_pose(essential_from_pose(R0, t0), x[0][good], x[1][good], K), R0, t0)
            ratios.append(row("essential", f"{int(outliers * 100)}% out s{seed}", threshold, "rot+t deg",
                              errs, inliers, times, floor, show))
    return ratios


def pnp_rows(repeat, threshold=2.0, n=200, seeds=(0, 1, 2), show=True):
    ratios = []
    for outliers in (0.3, 0.5):
        for seed in seeds:
            cams, X, clean, x, good = two_view_problem(n, outliers, seed)
            cam = cams[1]
            K, xs = cam.K, x[1]
            dist_scale = np.linalg.norm(cam.center)

            def err(R, t):
                C = -R.T @ np.ravel(t)
                return float(rotation_angle_deg(R, cam.R) + np.degrees(np.linalg.norm(C - cam.center) / dist_scale))

            t_o, ours = best_time(lambda: ransac_pnp(X, xs, K, threshold, CONFIDENCE, seed=0), repeat)
            res, times = [ours], [t_o]

            def opencv(usac):
                if usac:
                    params = cv2.UsacParams()
                    params.sampler = cv2.SAMPLING_UNIFORM
                    params.score = cv2.SCORE_METHOD_MAGSAC
                    params.threshold = threshold
                    params.confidence = CONFIDENCE
                    params.maxIterations = MAX_ITERS
                    params.loMethod = cv2.LOCAL_OPTIM_SIGMA
                    ok, _, rvec, tvec, inl = cv2.solvePnPRansac(X, xs, K, None, params=params)
                else:
                    ok, rvec, tvec, inl = cv2.solvePnPRansac(X, xs, K, None, iterationsCount=MAX_ITERS,
                                                             reprojectionError=threshold, confidence=CONFIDENCE)
                if not ok:
                    return None
                mask = np.zeros(n, dtype=bool)
                mask[np.ravel(inl)] = True
                return cv2.Rodrigues(rvec)[0], tvec.ravel(), mask

            for usac in (True, False)[: 2 if show else 1]:
                t, out = best_time(lambda: opencv(usac), repeat)
                res.append(out)
                times.append(t)
            res, times = res + [None] * (3 - len(res)), times + [np.nan] * (3 - len(times))
            errs = [err(r[0], r[1]) if r is not None else np.nan for r in res]
            inliers = [r[2].sum() if r is not None else 0 for r in res]
            # gt-fit: the reprojection least squares on the true inliers, from the true pose
            floor = err(*refine_pose(cam.R, cam.t, X[good], xs[good], K, iterations=50))
            ratios.append(row("pnp", f"{int(outliers * 100)}% out s{seed}", threshold, "rot+C deg",
                              errs, inliers, times, floor, show))
    return ratios


def main():
    cv2.setNumThreads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", choices=["homography", "fundamental", "essential", "pnp"])
    parser.add_argument("--scenes", type=int, default=30,
                        help="synthetic scenes per outlier level for the accuracy-only summary (0: none)")
    args = parser.parse_args()
    print(f"OpenCV {cv2.__version__}, NumPy {np.__version__}; confidence {CONFIDENCE}, max {MAX_ITERS} iterations; "
          f"best of {args.repeat} runs")
    print(HEADER)
    sections = {"homography": homography_rows, "fundamental": fundamental_rows, "essential": essential_rows,
                "pnp": pnp_rows}
    summary = {}
    for name, fn in sections.items():
        if args.only in (None, name):
            summary[name] = np.array(fn(args.repeat), dtype=float)
    print()
    for name, r in summary.items():
        err, tim = r[:, 0], r[:, 1]
        fin = np.isfinite(err)
        print(f"{name:<12} error ours/MAGSAC: median {np.median(err[fin]) if fin.any() else np.nan:.3f}, "
              f"worst {np.max(err[fin]) if fin.any() else np.nan:.3f}, "
              f"<= 1.0 on {int((err[fin] <= 1.0).sum())}/{len(err)}; "
              f"time ours/MAGSAC: median {np.median(tim):.2f}, worst {np.max(tim):.2f}")
        if name == "homography":
            # rows where a 3 px model exists at all (gt-fit: at least 4 label-0 pairs agree with
            # the ground truth; ExtremeZoom has 3, so every method returns an arbitrary H there)
            ok = fin & np.isfinite(r[:, 2])
            print(f"{'':<12} where a 3 px model exists ({int(ok.sum())} rows): error ours/MAGSAC median "
                  f"{np.median(err[ok]):.3f}, worst {np.max(err[ok]):.3f}, <= 1.0 on {int((err[ok] <= 1.0).sum())}")

    if args.scenes > 0:
        scenes_summary(sections, args)


def scenes_summary(sections, args):
    """Accuracy over many synthetic scenes: one scene's error ratio moves by tens of percent
    with the noise draw (even the gt-fit, least squares on the true inliers, is beaten by
    MAGSAC on a third of the scenes), so the rows above alone cannot say which estimator is
    more accurate. Per problem and outlier level: the mean errors, how many scenes ours is at
    least as accurate, and the geometric mean of ours / MAGSAC with its 95 % interval (paired
    over the scenes; below 1: ours more accurate)."""
    print(f"\naccuracy over {args.scenes} scenes per outlier level (scene seeds 0-{args.scenes - 1}; one run each):")
    print(f"{'problem':<12} {'outliers':>8} {'ours':>7} {'MAGSAC':>7} {'gt-fit':>7} {'ours<=M':>8} "
          f"{'geo-mean o/M':>13} {'95 % interval':>15}")
    for name in ("fundamental", "essential", "pnp"):
        if args.only not in (None, name):
            continue
        r = np.array(sections[name](1, seeds=range(args.scenes), show=False), dtype=float)
        for level, part in zip(("30 %", "50 %"), (r[: args.scenes], r[args.scenes:]), strict=True):
            floor, e_o, e_m = part[:, 2], part[:, 3], part[:, 4]
            ok = np.isfinite(e_o) & np.isfinite(e_m) & (e_m > 0) & (e_o > 0)
            log_ratio = np.log(e_o[ok] / e_m[ok])
            half = 1.96 * log_ratio.std(ddof=1) / np.sqrt(len(log_ratio))
            mean = log_ratio.mean()
            failed = f"  ({int((~ok).sum())} failed)" if (~ok).any() else ""
            print(f"{name:<12} {level:>8} {np.mean(e_o[ok]):>7.4f} {np.mean(e_m[ok]):>7.4f} "
                  f"{np.nanmean(floor[ok]):>7.4f} {int((e_o[ok] <= e_m[ok]).sum()):>4}/{int(ok.sum()):<3} "
                  f"{np.exp(mean):>13.3f} {np.exp(mean - half):>7.3f}-{np.exp(mean + half):.3f}{failed}", flush=True)


if __name__ == "__main__":
    main()
