"""Two-view geometry against OpenCV, side by side in one process.

Rows: homography (normalised DLT vs ``cv2.findHomography(method=0)``), fundamental matrix
(8-point vs ``cv2.findFundamentalMat(FM_8POINT)``), relative pose (our 8-point essential +
cheirality vs ``cv2.findEssentialMat`` + ``cv2.recoverPose``), triangulation of 100 000
points (vs ``cv2.triangulatePoints``) and planar calibration on Zhang's data (vs
``cv2.calibrateCamera``). Each row reports an accuracy measured against ground truth for
both and the time ratio ours / OpenCV (below 1: we are faster).

OpenCV is a benchmark peer only, never a product dependency. Run with
``make bench-two-view`` (makes ``.venv/bench`` with opencv-python-headless) or
``python bench/two_view.py`` in any environment that has numpy, scipy and cv2.
Threads: OpenCV is left at its default thread count and NumPy at its default BLAS threads;
on the 2-core reference machine both may use both cores.
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from solver import synthetic  # noqa: E402
from solver.essential import relative_pose  # noqa: E402
from solver.fundamental import fit_fundamental  # noqa: E402
from solver.homography import apply_homography, fit_homography  # noqa: E402
from solver.planar_calibration import calibrate_planar  # noqa: E402
from solver.so3 import rotation_angle_deg  # noqa: E402
from solver.triangulation import triangulate  # noqa: E402

SHARED = Path(os.environ.get("EPIPOLE_SHARED", ROOT.parent / "shared"))


def best_time(fn, *args, repeat=5):
    """Best wall time of ``repeat`` calls ``fn(*args)``, and the last return value."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def epipolar_line_distance(F, x1, x2):
    """RMS distance in pixels of ``x2`` to the epipolar lines ``F x1`` (noise-free truth points)."""
    l2 = np.c_[x1, np.ones(len(x1))] @ F.T
    d = np.abs(np.sum(l2 * np.c_[x2, np.ones(len(x2))], axis=1)) / np.hypot(l2[:, 0], l2[:, 1])
    return float(np.sqrt(np.mean(d**2)))


def row(name, metric, ours, cv, t_ours, t_cv):
    """One table line: both accuracies, their ratio (below 1: we are more accurate), both times
    and their ratio (below 1: we are faster)."""
    print(f"{name:<26} {metric:<34} {ours:>12.6g} {cv:>12.6g} {ours / cv:>8.4f}  "
          f"{t_ours * 1e3:>9.3f} {t_cv * 1e3:>9.3f} {t_ours / t_cv:>7.2f}")


def bench_homography():
    """Real data: label-1 points of every pair; accuracy = RMS transfer error vs the GT H."""
    ours_err, cv_err, t_ours, t_cv = [], [], 0.0, 0.0
    for model in sorted((SHARED / "data" / "homography-pairs").glob("*_model.txt")):
        pts = np.loadtxt(str(model).replace("_model", "_pts"))
        pts = pts[pts[:, 6] == 1]
        xa, xb = pts[:, 0:2], pts[:, 3:5]
        H_true = np.loadtxt(model)  # xA ~ H xB
        grid = np.stack(np.meshgrid(np.linspace(xb[:, 0].min(), xb[:, 0].max(), 20),
                                    np.linspace(xb[:, 1].min(), xb[:, 1].max(), 20)), -1).reshape(-1, 2)
        ref = apply_homography(H_true, grid)
        t1, H1 = best_time(fit_homography, xb, xa)
        t2, (H2, _) = best_time(cv2.findHomography, xb, xa, 0)
        t_ours += t1
        t_cv += t2
        ours_err.append(np.sqrt(np.mean(np.sum((apply_homography(H1, grid) - ref) ** 2, 1))))
        cv_err.append(np.sqrt(np.mean(np.sum((apply_homography(H2, grid) - ref) ** 2, 1))))
    row("homography (16 real pairs)", "mean RMS deviation from GT H, px", np.mean(ours_err), np.mean(cv_err),
        t_ours, t_cv)


def noisy_pair(n=200, noise=0.5, seed=1):
    cams, X = synthetic.random_scene(n, 2, seed=seed, arc_deg=40)
    x = synthetic.project_all(cams, X)
    noisy = synthetic.project_all(cams, X, noise=noise, seed=seed)
    return cams, X, x, noisy


def bench_fundamental(trials=20):
    ours, cv, t_ours, t_cv = [], [], 0.0, 0.0
    for seed in range(trials):
        cams, X, x, noisy = noisy_pair(seed=seed)
        t1, F1 = best_time(fit_fundamental, noisy[0], noisy[1], repeat=3)
        t2, (F2, _) = best_time(cv2.findFundamentalMat, noisy[0], noisy[1], cv2.FM_8POINT, repeat=3)
        t_ours += t1
        t_cv += t2
        ours.append(epipolar_line_distance(F1, x[0], x[1]))
        cv.append(epipolar_line_distance(F2, x[0], x[1]))
    row("fundamental 8-point", "RMS true-point epipolar dist, px", np.mean(ours), np.mean(cv), t_ours, t_cv)


def opencv_pose(x1, x2, K):
    """OpenCV's calibrated pipeline: 5-point RANSAC essential matrix, then recoverPose."""
    E, _ = cv2.findEssentialMat(x1, x2, K, method=cv2.RANSAC, prob=0.999, threshold=3.0)
    _, R, t, _ = cv2.recoverPose(E[:3], x1, x2, K)
    return R, t.ravel()


def bench_pose(trials=20):
    rot_o, rot_c, tr_o, tr_c, t_ours, t_cv = [], [], [], [], 0.0, 0.0
    for seed in range(trials):
        cams, X, x, noisy = noisy_pair(seed=seed)
        a, b = cams
        R_true = b.R @ a.R.T
        t_true = b.t - R_true @ a.t
        t_true /= np.linalg.norm(t_true)
        K = a.K  # OpenCV's pose functions take one K: give both cameras the first camera's K
        b_same = synthetic.Camera(K, b.R, b.t)
        x2 = b_same.project(X) + (noisy[1] - x[1])

        t1, (R1, tv1) = best_time(relative_pose, noisy[0], x2, K, K, repeat=3)
        t2, (R2, tv2) = best_time(opencv_pose, noisy[0], x2, K, repeat=3)
        t_ours += t1
        t_cv += t2
        rot_o.append(rotation_angle_deg(R1, R_true))
        rot_c.append(rotation_angle_deg(R2, R_true))
        tr_o.append(np.degrees(np.arccos(np.clip(tv1 @ t_true / np.linalg.norm(tv1), -1, 1))))
        tr_c.append(np.degrees(np.arccos(np.clip(tv2 @ t_true / np.linalg.norm(tv2), -1, 1))))
    row("relative pose", "mean rotation error, deg", np.mean(rot_o), np.mean(rot_c), t_ours, t_cv)
    row("relative pose", "mean translation dir. error, deg", np.mean(tr_o), np.mean(tr_c), t_ours, t_cv)


def bench_triangulation(n=100_000):
    cams, X = synthetic.random_scene(n, 2, seed=3, arc_deg=40)
    x = synthetic.project_all(cams, X, noise=0.5, seed=3)
    P = np.stack([c.P for c in cams])
    t1, X1 = best_time(lambda: triangulate(P, x))
    p1, p2 = np.ascontiguousarray(x[0].T), np.ascontiguousarray(x[1].T)

    def cv_tri():
        Xh = cv2.triangulatePoints(P[0], P[1], p1, p2)
        return (Xh[:3] / Xh[3]).T

    t2, X2 = best_time(cv_tri)
    e1 = np.sqrt(np.mean(np.sum((X1 - X) ** 2, 1)))
    e2 = np.sqrt(np.mean(np.sum((X2 - X) ** 2, 1)))
    row("triangulate 100k, 2 views", "RMS 3D error vs truth", e1, e2, t1, t2)
    t3, X3 = best_time(lambda: triangulate(P, x, refine="optimal"), repeat=3)
    e3 = np.sqrt(np.mean(np.sum((X3 - X) ** 2, 1)))
    row("  ...refine='optimal'", "RMS 3D error vs truth", e3, e2, t3, t2)


def bench_calibration():
    """Zhang's 5 real views. No ground truth: accuracy is the final reprojection RMS."""
    folder = SHARED / "data" / "zhang1998"
    model = np.loadtxt(folder / "Model.txt").reshape(-1, 2)
    views = [np.loadtxt(folder / f"data{i}.txt").reshape(-1, 2) for i in range(1, 6)]
    t1, res = best_time(lambda: calibrate_planar(model, views, 640, 480), repeat=3)
    obj = [np.c_[model, np.zeros(len(model))].astype(np.float32)] * 5
    img = [v.astype(np.float32) for v in views]
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    t2, cv_res = best_time(lambda: cv2.calibrateCamera(obj, img, (640, 480), None, None, flags=flags), repeat=3)
    row("planar calibration (Zhang)", "final reprojection RMS, px", res.rms, cv_res[0], t1, t2)
    K = cv_res[1]
    print(f"{'':<26} ours: f=({res.K[0, 0]:.2f}, {res.K[1, 1]:.2f}) pp=({res.K[0, 2]:.2f}, {res.K[1, 2]:.2f}) "
          f"k={np.round(res.dist, 5).tolist()}")
    print(f"{'':<26} cv2:  f=({K[0, 0]:.2f}, {K[1, 1]:.2f}) pp=({K[0, 2]:.2f}, {K[1, 2]:.2f}) "
          f"k={np.round(cv_res[2].ravel()[:2], 5).tolist()}")


def main():
    print(f"numpy {np.__version__}, opencv {cv2.__version__}, {os.cpu_count()} cores")
    print(f"{'task':<26} {'accuracy metric (lower is better)':<34} {'ours':>12} {'opencv':>12} {'acc.ratio':>8}  "
          f"{'ours ms':>9} {'cv ms':>9} {'t.ratio':>7}")
    bench_homography()
    bench_fundamental()
    bench_pose()
    bench_triangulation()
    bench_calibration()


if __name__ == "__main__":
    main()
