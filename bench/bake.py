"""Texture bake benchmark: 2048 x 2048 from 6 synthetic 12 MP photos, ours against Cycles (issue 5, section 2).

The scene is the test suite's textured cube (``tests/solver/test_bake.py``: analytic smooth
checker + gradients per face, per-face atlas UVs) and, unless ``--no-occluder``, a red box on
the way from photo 0 to the cube (``test_bake.occluder_for``): it hides most of two cube faces
in that photo, so visibility matters, as it does on any real model. 6 cameras of 4000 x 3000
pixels through a distorted lens (k1 = -0.05, k2 = 0.01) photograph it; the photos are ray-cast
here (not timed): every pixel centre's ray, undistorted, takes the analytic texture at its
nearest hit, so the true texture of every texel is known.

In one process, the same mesh and the same float32 photos go to

* ours: ``solver.bake.bake_texture`` in mode ``"blend"`` (the add-on's default: per-texel
  visibility against a depth buffer, view-angle/resolution/border weights, weighted mean) and
  in mode ``"best"`` (per face the photo with the best score, blending only where it does
  not see);
* Cycles doing the same job as ours blend (``cycles_visibility_blend_bake``): Cycles has no
  shader test for "is this point visible from that camera", but a light's shadow ray is one,
  so each photo gets a point light at its camera centre and a material projecting it;
  visibility by shadow rays, weight ``cos / d^2`` times ours' border feather, two DIFFUSE
  bakes per photo (colour x weight, weight), summed and divided. This is the comparison the issue's goal is about;
* Cycles' single projection bake (``cycles_projection_bake``): one EMIT bake, each face
  projected from the photo ours chose for it in mode ``"best"``; no visibility test, no
  weights, no blending: less than the job (it paints the red box onto the cube), but the
  fastest thing Cycles can do with these photos, so it is reported too.

Both Cycles bakes apply the same lens distortion in shader math nodes (``bench/bake_cycles.py``;
checked against the true texture by ``tests/addon/test_bake_cycles_peer.py``).

Timed (wall clock): ours, the ``bake_texture`` call; Cycles single, the faster of 2 identical
``bpy.ops.object.bake`` calls (scene sync, image upload, BVH, kernels, margin); Cycles same job,
its 12 bake calls plus reading them back and summing. Not timed for either: making the photos
and handing them over (NumPy arrays for ours; for Cycles, creating the Blender images, mesh,
materials and lights, reported as "setup"). Threads: Cycles ``threads_mode='FIXED', threads=2``
(CPU: no GPU here); ours NumPy on one thread and, in the "2 threads" rows,
``bake_texture(workers=2)``. Peak memory of ours: the ``tracemalloc`` peak of separate, traced
blend bakes. Quality: PSNR against the true texture over texels all cover (inside a seen face,
1 texel inset, ours' coverage > 0, Cycles' colour not black), and "wrong", the texels off by
more than 0.1 in a channel (the red box painted on the cube, silhouettes).

Measured (2-core machine, quiet, 2026-12-13; ``make bench-bake``, bpy 4.5.4, NumPy 1.26):

    with the box     time s  same/this  single/this  PSNR dB  wrong
    ours blend 1 th    4.00      20.0       0.95       60.0     182
    ours blend 2 th    2.81      28.5       1.36       60.0     182
    ours best 2 th     3.09      25.8       1.23       60.1     182
    Cycles single      3.81      21.0       1.00       48.7     449
    Cycles same job   79.84      1.00       0.05       48.8    1517
    --no-occluder
    ours blend 2 th    1.70      22.2       1.37       83.0       0
    ours best 2 th     1.36      27.7       1.71      111.4       0
    Cycles single      2.32      16.2       1.00      105.6       0
    Cycles same job   37.64      1.00       0.06       82.1       0

Ours blend is 22-28x faster than Cycles doing the same job (20x on one thread), at better PSNR
(60.0 against 48.8 dB; 83.0 against 82.1 without the box): the Cycles same-job result has no
eroded-edge rule, so texels next to an occluding silhouette take a mix of both colours, and
faces seen at grazing angles keep weight. Against the single projection bake, which does less,
ours is 1.4x (blend) to 1.2-1.7x (best) faster, and 11 dB better with the box (the single bake
paints it onto the cube; on the lone cube the single bake's 105.6 dB and ours' 83.0 dB are both
far beyond visible). The same job's 6 colour bakes alone take about half of it (a later run:
35.0 s of 66.2 s, 10.3x ours blend on 2 threads): a bound for any Cycles setup that needs one
such bake per photo, even one that could do without the weight bakes. Times vary by up to 1.5x
between runs on this shared machine (other runs: Cycles same job 53.9 s to 71.2 s, ours blend
on 2 threads 3.0 s to 3.4 s, same-job ratios 16x to 24x); the ratios within a run are what to
compare. Memory: ours 144 MiB peak with the 64 MiB of outputs (195 MiB with 2 threads);
Blender 2.9 GiB (its RGBA copies of the photos) and 0.8 GiB of Cycles device memory (what the
single bake reports; the DIFFUSE bakes' status line gives none). A run after the same-job
materials got their facing mask (same textures on 4.5): ours blend 1.99 s on 2 threads, Cycles
single 2.78 s (1.39x), same job 43.3 s (21.7x; its colour bakes 22.0 s, 11.0x).
``--small`` (512^2 from 1 MP): ours blend 0.95 s, Cycles single 0.19 s, Cycles same job 4.8 s
(fixed costs dominate there).

    make bench-bake                                    # .venv/bpy45/bin/python bench/bake.py
    .venv/bpy45/bin/python bench/bake.py --small       # 512^2 from 6 x 1 MP, quick check
    .venv/bpy45/bin/python bench/bake.py --no-occluder # the cube alone
    .venv/solver/bin/python bench/bake.py --no-cycles  # ours only, without bpy
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "2")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "solver"))
sys.path.insert(0, str(ROOT / "bench"))

from solver.bake import bake_texture  # noqa: E402
from solver.camera import intrinsic_matrix  # noqa: E402
from solver.synthetic import camera_looking_at  # noqa: E402
import test_bake as scene  # noqa: E402

DIST = (-0.05, 0.01)


def render_quads(quads, cam, rows=250):
    """Ray-cast a photo of closed boxes given as ``quads`` (outward ``eu x ev``), bounded memory at 12 MP.

    Each pixel centre's ray (through the lens distortion) is intersected with the planes of
    the front-facing quads and takes the nearest hit inside one (bands of ``rows`` rows). Same
    colours as ``test_bake.render`` (checked by ``--check-render``), ~10x faster.
    """
    img = np.empty((cam.height, cam.width, 3), dtype=np.float32)
    C = cam.center
    front = []
    for k, (c, eu, ev) in enumerate(quads):
        c, eu, ev = (np.asarray(x, dtype=np.float64) for x in (c, eu, ev))
        n = np.cross(eu, ev)
        if n @ (C - c) > 0:
            front.append((k, c, eu, ev, n))
    ii = np.arange(cam.width) + 0.5
    for r0 in range(0, cam.height, rows):
        r1 = min(cam.height, r0 + rows)
        px = np.stack(np.broadcast_arrays(ii[None, :], np.arange(r0, r1)[:, None] + 0.5), axis=-1).reshape(-1, 2)
        xn = cam.normalized_from_pixels(px)
        dirs = np.column_stack([xn, np.ones(len(xn))]) @ cam.R
        band = np.full((len(px), 3), scene.BACKGROUND)
        nearest = np.full(len(px), np.inf)
        for k, c, eu, ev, n in front:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((c - C) @ n) / (dirs @ n)
            P = C + t[:, None] * dirs - c
            a = P @ eu / (eu @ eu)
            b = P @ ev / (ev @ ev)
            m = (t > 0) & (t < nearest) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
            nearest[m] = t[m]
            band[m] = scene.quad_texture(k, a[m], b[m])
        img[r0:r1] = band.reshape(r1 - r0, cam.width, 3)
    return img


def psnr(x, y):
    return 10 * np.log10(1.0 / np.mean((np.asarray(x, np.float64) - y) ** 2))


def timed_bake(V, F, UV, photos, size, tile, mode, workers, trace=False):
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    tex, cov, rep = bake_texture(V, F, UV, photos, size, tile=tile, mode=mode, workers=workers)
    seconds = time.perf_counter() - t0
    peak = 0
    if trace:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return tex, cov, rep, seconds, peak


def bench_scene(cams, occluder):
    """The quads of the scene: the cube, and with ``occluder`` a small box on the way from
    photo 0 to the cube (``test_bake.occluder_for``): it hides part of two cube faces in that
    photo, so a bake that does not test visibility paints its red on them."""
    return scene.CUBE + (scene.occluder_for(cams[0]) if occluder else [])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="512^2 texture from 6 photos of 1200 x 900 (1 MP)")
    ap.add_argument("--tile", type=int, default=512)
    ap.add_argument("--no-cycles", action="store_true", help="ours only (no bpy needed)")
    ap.add_argument("--no-distortion", action="store_true", help="photos through an ideal lens")
    ap.add_argument("--no-occluder", action="store_true", help="the cube alone (nothing to hide anything)")
    ap.add_argument("--check-render", action="store_true",
                    help="compare the fast renderer with test_bake.render on one 320 x 240 photo, then exit")
    args = ap.parse_args()
    dist = () if args.no_distortion else DIST
    if args.check_render:
        K = intrinsic_matrix(300.0, 300.0, 160.0, 120.0)
        cam = camera_looking_at([4.0, -3.0, 3.0], [0, 0, 0], K, dist=dist, width=320, height=240)
        quads = bench_scene([cam], not args.no_occluder)
        a, b = render_quads(quads, cam), scene.render(quads, cam)
        print(f"fast renderer vs test_bake.render: max |diff| {np.abs(a - b).max():.3g}, "
              f"{np.count_nonzero(np.abs(a - b).max(axis=2) > 1e-5)} pixels differ")
        return
    w, h, size = (1200, 900, 512) if args.small else (4000, 3000, 2048)
    f = 300.0 * w / 320
    K = intrinsic_matrix(f, f, w / 2, h / 2)
    cams = []
    for az in np.radians(np.arange(6) * 60.0 + 10.0):
        el = np.radians(30.0)
        C = 6.0 * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        cams.append(camera_looking_at(C, [0, 0, 0], K, dist=dist, width=w, height=h))
    quads = bench_scene(cams, not args.no_occluder)
    t0 = time.perf_counter()
    photos = [(c, render_quads(quads, c)) for c in cams]
    print(f"rendered 6 photos of {w} x {h} (lens {dist or 'ideal'}, {len(quads)} quads) in "
          f"{time.perf_counter() - t0:.1f} s")
    V, F, UV = scene.build_mesh(quads)
    W = H = size
    scene.CELL = size // 4  # true_texture's 1-texel inset uses the cell size
    truth, inside, q, _, _ = scene.true_texture(quads, W, H)
    inside &= (q % 6) != 5  # the bottom faces are seen by no photo

    # one-time imports the bake does lazily (SciPy's ndimage, the sampler): not bake work
    import scipy.ndimage  # noqa: F401

    import solver.panorama_render  # noqa: F401

    runs = [("ours blend, 1 thread", "blend", 1), ("ours blend, 2 threads", "blend", 2),
            ("ours best, 2 threads", "best", 2)]
    results = [timed_bake(V, F, UV, photos, (W, H), args.tile, mode, workers) for _, mode, workers in runs]
    peaks = {workers: timed_bake(V, F, UV, photos, (W, H), args.tile, "blend", workers, trace=True)[4]
             for workers in (1, 2)}
    rep_best = results[2][2]
    masks = [inside & (cov > 0) for _, cov, _, _, _ in results]
    rows = [(name, res[3], res[0]) for (name, _, _), res in zip(runs, results, strict=True)]
    single = same = None
    if not args.no_cycles:
        from bake_cycles import cycles_projection_bake, cycles_visibility_blend_bake

        face_photo = np.where(rep_best["best_photo"] >= 0, rep_best["best_photo"], 0)
        cyc, single = cycles_projection_bake(V, F, UV, photos, (W, H), face_photo, margin=4, threads=2)
        masks.append(inside & (cyc.max(axis=2) > 0))
        rows.append(("Cycles projection, best photo per face", single["bake"], cyc))
        cyc, same = cycles_visibility_blend_bake(V, F, UV, photos, (W, H), margin=4, threads=2)
        masks.append(inside & (cyc.max(axis=2) > 0))
        rows.append(("Cycles lights, visibility blend", same["bake"], cyc))
    both = np.logical_and.reduce(masks)

    print(f"\nbake {W} x {H} from 6 x {w * h / 1e6:.1f} MP, tile {args.tile}; PSNR against the true texture over "
          f"{both.sum()} texels covered by all ({both.sum() / inside.sum():.1%} of the seen faces' inner texels); "
          "wrong: texels off by more than 0.1 in a channel")
    print(f"{'':40s} {'time s':>7s} {'single/this':>11s} {'same/this':>9s} {'PSNR dB':>8s} {'wrong':>7s}")
    for name, sec, tex in rows:
        r1 = f"{single['bake'] / sec:.2f}" if single is not None else "-"
        r2 = f"{same['bake'] / sec:.2f}" if same is not None else "-"
        wrong = int(np.count_nonzero(np.abs(tex[both] - truth[both]).max(axis=1) > 0.1))
        print(f"{name:40s} {sec:7.2f} {r1:>11s} {r2:>9s} {psnr(tex[both], truth[both]):8.1f} {wrong:7d}")
    print("single = Cycles' one projection bake (no visibility test, no blending); same = Cycles doing the same "
          "job as ours blend (a light per photo: visibility by shadow rays, weights, blend; 2 bakes per photo)")
    out_mib = (W * H * 4 * 4) / 2**20
    print(f"peak memory of ours (blend, tracemalloc; output arrays {out_mib:.0f} MiB included, photos "
          f"{sum(p.nbytes for _, p in photos) / 2**20:.0f} MiB not): 1 thread {peaks[1] / 2**20:.0f} MiB, "
          f"2 threads {peaks[2] / 2**20:.0f} MiB")
    print(f"ours best: {rep_best['fallback_texels']} texels fell back to blending")
    if single is not None:
        print(f"Cycles single: {len(single['calls'])} bake calls of {', '.join(f'{t:.2f}' for t in single['calls'])} s "
              f"(the fastest is in the table); peak memory Blender {single['blender_peak_mib']:.0f} MiB, "
              f"Cycles device {single['cycles_peak_mib']:.0f} MiB; not timed: setup {single['setup']:.1f} s, "
              f"readback {single['readback']:.2f} s")
        colour_only = sum(same["calls"][0::2])  # the colour x weight bakes; the weight bakes are the others
        device = same["cycles_peak_mib"]
        print(f"Cycles same job: {len(same['calls'])} bake calls, {sum(same['calls']):.2f} s of "
              f"{same['bake']:.2f} s (the rest: read-backs and sums); its {len(same['calls']) // 2} colour bakes "
              f"alone {colour_only:.2f} s ({colour_only / results[1][3]:.1f}x ours blend on 2 threads: a bound "
              f"for any Cycles setup that needs one such bake per photo); peak memory Blender "
              f"{same['blender_peak_mib']:.0f} MiB, Cycles device "
              f"{f'{device:.0f} MiB' if device > 0 else 'not reported'}; not timed: setup {same['setup']:.1f} s")


if __name__ == "__main__":
    main()
