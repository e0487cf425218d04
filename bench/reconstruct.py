"""Solve time of ``reconstruct`` on synthetic projects, with the accuracy reached.

Scenes (``solver.synthetic.random_scene`` poses, two camera groups with radial distortion,
0.5 px noise, 10 % of the marks missing, 1 % gross outliers of 20-60 px):

* 30 photos x 200 points with known focal lengths (the "interactive" target of issue 3);
* the same with unknown focal lengths (self-calibration first);
* 10 photos x 100 points, known focal lengths (a small project).

Each row: wall time (best of ``--repeat`` runs, default 3), stage timings of the last run,
RMS per mark (2-D norm, pixels), RMS point error after a similarity alignment (percent of
the scene size), largest focal-length error, outliers flagged / planted / planted and found.

Run: ``python bench/reconstruct.py`` (NumPy + SciPy only). Threads: on a loaded 2-core machine
set ``OPENBLAS_NUM_THREADS=1`` (the bundle adjustment's small dense factorisations are many
times slower when OpenBLAS threads compete for the cores); the numbers below the table say
which setting was used.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from solver import synthetic  # noqa: E402
from solver.alignment import apply_similarity, fit_similarity  # noqa: E402
from solver.camera import Camera, intrinsic_matrix  # noqa: E402
from solver.reconstruct import reconstruct  # noqa: E402

WIDTH, HEIGHT = 1920, 1280
GROUPS = (("canon", 1600.0, (-0.05, 0.01)), ("nikon", 2000.0, (0.03, 0.0)))


def make_project(n_photos, n_points, seed, focal_known):
    """``(project dict, cameras, X, planted outlier (photo, point) set)``."""
    rng = np.random.default_rng(seed)
    poses, X = synthetic.random_scene(n_points, n_photos, seed=seed, arc_deg=120.0, width=WIDTH, height=HEIGHT)
    cams = []
    for i, c in enumerate(poses):
        _, f, dist = GROUPS[i % 2]
        cams.append(Camera(intrinsic_matrix(f, f, WIDTH / 2, HEIGHT / 2), c.R, c.t, dist, WIDTH, HEIGHT))
    x = synthetic.project_all(cams, X, noise=0.5, seed=seed)
    visible = rng.random(x.shape[:2]) >= 0.1
    visible &= (x[..., 0] >= 0) & (x[..., 0] <= WIDTH) & (x[..., 1] >= 0) & (x[..., 1] <= HEIGHT)
    idx = np.argwhere(visible)
    bad = idx[rng.choice(len(idx), max(1, len(idx) // 100), replace=False)]
    for i, j in bad:
        x[i, j] += rng.choice([-1.0, 1.0], 2) * rng.uniform(20.0, 60.0, 2)
    names = [f"p{i:02d}.jpg" for i in range(n_photos)]
    doc = {
        "format": "epipole-project",
        "version": 1,
        "cameras": {g: {"model": "pinhole-radial", "focal_px": f if focal_known else None} for g, f, _ in GROUPS},
        "photos": [{"name": names[i], "width": WIDTH, "height": HEIGHT, "camera": GROUPS[i % 2][0]}
                   for i in range(n_photos)],
        "points": [{"name": f"pt{j}"} for j in range(n_points)],
        "marks": [{"photo": names[i], "point": f"pt{j}", "x": float(x[i, j, 0]), "y": float(x[i, j, 1])}
                  for i, j in np.argwhere(visible)],
        "constraints": [],
    }
    return doc, cams, X, {(int(i), int(j)) for i, j in bad}


def run(label, n_photos, n_points, focal_known, repeat, seed=0):
    doc, cams, X, bad = make_project(n_photos, n_points, seed, focal_known)
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = reconstruct(doc)
        best = min(best, time.perf_counter() - t0)
    ok = np.isfinite(result.points).all(axis=1)
    s, R, t = fit_similarity(result.points[ok], X[ok])
    err = np.linalg.norm(apply_similarity(s, R, t, result.points[ok]) - X[ok], axis=1)
    extent = np.ptp(X, axis=0).max()
    focal_err = max(abs(c.K[0, 0] / cams[i].K[0, 0] - 1.0) for i, c in enumerate(result.cameras) if c is not None)
    p = result.project
    flagged = {(int(p.marks_photo[k]), int(p.marks_point[k])) for k in np.flatnonzero(result.outliers)}
    solved = sum(c is not None for c in result.cameras)
    print(f"{label:<34} {best:>7.3f} s  {solved:>3}/{n_photos} photos {int(ok.sum()):>4}/{n_points} pts  "
          f"RMS {result.rms:.3f} px  pts {100 * np.sqrt(np.mean(err**2)) / extent:.4f} %  "
          f"focal {100 * focal_err:.3f} %  outliers {len(flagged)}/{len(bad)} ({len(flagged & bad)} true)")
    print("    stages: " + ", ".join(f"{k} {v:.3f} s" for k, v in result.stats["timings"].items()))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    run("30 photos x 200 points, known f", 30, 200, True, args.repeat)
    run("30 photos x 200 points, unknown f", 30, 200, False, args.repeat)
    run("10 photos x 100 points, known f", 10, 100, True, args.repeat)
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
