"""Stitch 8 photos of 12 MP (4000 x 3000) into an 8192 x 4096 equirectangular panorama.

The photos are synthetic: the procedural "room" of ``tests/solver/panorama_scene.py`` seen
from one centre by 8 cameras 45 degrees apart in yaw (random pitch and roll of a few degrees),
60 degree horizontal field of view (f = 3464 px), stored as uint8 (8 x 36 MB = 288 MB; as
float32 they would take 1.15 GB) and sampled from uint8 directly. Marks: projections of random
directions seen by two or more photos, 0.5 px noise.

Timed (wall clock, after generating the photos, which is not timed): the rotation solve
(``solve_rotations``; SciPy imported beforehand), the exposure gains (``exposure_gains``, on a 512-wide render) and the
render (``render_panorama``: the photos box-reduced 2x first - they have 2.66 pixels per
panorama pixel, see ``prefilter_factors`` - then feathering, 512 x 512 tiles, 2 worker
threads). Memory:
``tracemalloc`` peak during the timed part (NumPy reports its allocations to it) and the
process's ``ru_maxrss`` at the end (includes the photos and the Python/NumPy/SciPy runtime).
Accuracy: rotation and focal errors against the truth, and the PSNR of the panorama against
the pattern on 2 million random covered pixels.

Goal (issue 6): under 10 s and under 4 GB on 2 cores.

Run::

    .venv/solver/bin/python bench/mosaic.py                      # generates the photos (~1 min)
    .venv/solver/bin/python bench/mosaic.py --cache /tmp/mosaic  # keep / reuse them as .npy
    .venv/solver/bin/python bench/mosaic.py --save pano.npy      # also write the panorama
"""

import argparse
import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "solver"))

from panorama_scene import marks_for, pattern, random_directions, relative_to_first, render_photo, ring_rotations  # noqa: E402

from solver.panorama import solve_rotations  # noqa: E402
from solver.panorama_render import equirectangular, exposure_gains, render_panorama  # noqa: E402
from solver.so3 import rotation_angle_deg  # noqa: E402

N_PHOTOS, WIDTH, HEIGHT = 8, 4000, 3000
FOCAL = (WIDTH / 2) / np.tan(np.radians(30.0))  # 60 degree horizontal field of view


def photos(rotations, cache):
    out = []
    for j, R in enumerate(rotations):
        path = None if cache is None else Path(cache) / f"photo_{j}.npy"
        if path is not None and path.exists():
            out.append(np.load(path))  # read fully: page faults are not rendering time
            continue
        img = render_photo(R, FOCAL, WIDTH, HEIGHT, dtype=np.uint8, rows=200)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, img)
        out.append(img)
        print(f"  photo {j + 1}/{N_PHOTOS} generated", flush=True)
    return out


def _cpu_counters():
    """``/proc/stat`` cpu line (Linux), or None."""
    try:
        with open("/proc/stat") as fh:
            return [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def _steal_fraction(before):
    after = _cpu_counters()
    if before is None or after is None or len(after) < 8:
        return None
    delta = [b - a for a, b in zip(before, after, strict=True)]
    return delta[7] / max(sum(delta), 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", help="folder to keep the generated photos in (reused when present)")
    ap.add_argument("--save", help="write the panorama (float32 .npy) here")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--width", type=int, default=8192)
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    R_true = ring_rotations(N_PHOTOS, rng)
    directions = random_directions(3000, rng)
    obs_photo, obs_point, obs_xy = marks_for(R_true, FOCAL, WIDTH, HEIGHT, directions, noise=0.5, seed=1)
    print(f"generating {N_PHOTOS} photos of {WIDTH} x {HEIGHT} (uint8)...", flush=True)
    t = time.perf_counter()
    images = photos(R_true, args.cache)
    print(f"  done in {time.perf_counter() - t:.1f} s", flush=True)
    import scipy.optimize  # noqa: F401  (the solver imports SciPy lazily: ~1 s once per process, not timed)

    steal0 = _cpu_counters()
    tracemalloc.start()
    c0, t0 = time.process_time(), time.perf_counter()
    sol = solve_rotations(marks=(obs_photo, obs_point, obs_xy, [(WIDTH, HEIGHT)] * N_PHOTOS))
    c1, t1 = time.process_time(), time.perf_counter()
    frame = R_true[0].T  # the pattern's world (only to compare with it; level_frame(sol) for real sets)
    gains = exposure_gains(images, sol, frame=frame)
    c2, t2 = time.process_time(), time.perf_counter()
    proj = equirectangular(args.width)
    pano, coverage = render_panorama(images, sol, proj, frame=frame, gains=gains, workers=args.workers)
    c3, t3 = time.process_time(), time.perf_counter()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    maxrss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    rot_err = rotation_angle_deg(sol.rotations, relative_to_first(R_true)).max()
    idx = np.flatnonzero(coverage.ravel())
    pick = np.random.default_rng(2).choice(idx, size=min(2_000_000, len(idx)), replace=False)
    v, u = np.divmod(pick, proj.width)
    a = (u + 0.5 - proj.cx) / proj.scale
    b = (v + 0.5 - proj.cy) / proj.scale
    d = np.stack([np.cos(b) * np.sin(a), np.sin(b), np.cos(b) * np.cos(a)], axis=1)
    err = pano.reshape(-1, pano.shape[2])[pick] - pattern(d)
    psnr = 10 * np.log10(1.0 / np.mean(err.astype(np.float64) ** 2))

    print(f"marks: {len(obs_photo)} on {N_PHOTOS} photos; threads for rendering: {args.workers}; "
          f"cpus: {os.cpu_count()}")
    steal = _steal_fraction(steal0)
    print("stage             wall s  CPU s (all threads)")
    print(f"solve_rotations   {t1 - t0:6.2f} {c1 - c0:6.2f}   rms {sol.rms:.3f} px, "
          f"rotation error max {rot_err:.4f} deg, "
          f"focal error {100 * (sol.focals[0] / FOCAL - 1):+.3f} %")
    print(f"exposure_gains    {t2 - t1:6.2f} {c2 - c1:6.2f}   gains {np.round(gains, 4).tolist()}")
    print(f"render_panorama   {t3 - t2:6.2f} {c3 - c2:6.2f}   {proj.width} x {proj.height}, "
          f"coverage {coverage.mean():.3f}, "
          f"PSNR vs pattern {psnr:.1f} dB (2M covered pixels)")
    print(f"total             {t3 - t0:6.2f} {c3 - c0:6.2f}")
    if steal is not None:
        print(f"CPU time stolen by the hypervisor during the timed part: {100 * steal:.0f} % of the machine "
              "(wall times are inflated by that much and by other users' processes)")
    print(f"memory: tracemalloc peak {peak / 2**20:.0f} MB during the timed part; ru_maxrss {maxrss_mb:.0f} MB "
          f"(photos alone: {sum(im.nbytes for im in images) / 2**20:.0f} MB, panorama {pano.nbytes / 2**20:.0f} MB)")
    if args.save:
        np.save(args.save, pano)


if __name__ == "__main__":
    main()
