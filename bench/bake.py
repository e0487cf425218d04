"""Texture bake benchmark: a 2048 x 2048 bake from 6 synthetic 12 MP photos (issue 5, section 2).

The scene is the test suite's textured cube (``tests/solver/test_bake.py``: analytic smooth
checker + gradients per face, photos ray-cast through a distorted lens), photographed by 6
cameras of 4000 x 3000 pixels. Reports the bake time, the peak memory the bake allocates on
top of the photos (``tracemalloc``: NumPy registers its buffers there), and the PSNR of the
baked texture against the true texture in the seen texels. The Cycles comparison the issue asks
for is a Blender-side job (not here).

    python bench/bake.py                 # 2048^2 from 6 x 12 MP
    python bench/bake.py --small         # 1024^2 from 6 x 3 MP, for a quick look

Measured (2-core shared machine, nice 19, NumPy 2.4): rendering the photos takes ~8 min (the
test's simple ray caster, not part of the measurement); the bake 20 s, 360 MiB allocated at
peak (64 MiB of it the outputs), PSNR 85 dB (the synthetic texture is smooth and noise-free).
"""

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "solver"))

from solver.bake import bake_texture  # noqa: E402
from solver.camera import intrinsic_matrix  # noqa: E402
from solver.synthetic import camera_looking_at  # noqa: E402
import test_bake as scene  # noqa: E402


def render_rows(quads, cam, rows=200):
    """Ray-cast the photo in bands of rows (bounded memory at 12 MP)."""
    img = np.empty((cam.height, cam.width, 3), dtype=np.float32)
    for r0 in range(0, cam.height, rows):
        r1 = min(cam.height, r0 + rows)
        jj, ii = np.mgrid[r0:r1, 0:cam.width]
        px = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=1)
        xn = cam.normalized_from_pixels(px)
        dirs = np.column_stack([xn, np.ones(len(xn))]) @ cam.R
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        quad, a, b, _ = scene.cast(quads, np.broadcast_to(cam.center, dirs.shape).copy(), dirs)
        band = np.full((len(px), 3), scene.BACKGROUND)
        for k in range(len(quads)):
            m = quad == k
            band[m] = scene.quad_texture(k, a[m], b[m])
        img[r0:r1] = band.reshape(r1 - r0, cam.width, 3)
    return img


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="1024^2 texture from 2000 x 1500 photos")
    ap.add_argument("--tile", type=int, default=1024)
    args = ap.parse_args()
    w, h, size = (2000, 1500, 1024) if args.small else (4000, 3000, 2048)
    f = 300.0 * w / 320
    K = intrinsic_matrix(f, f, w / 2, h / 2)
    cams = []
    for az in np.radians(np.arange(6) * 60.0 + 10.0):
        el = np.radians(30.0)
        C = 6.0 * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        cams.append(camera_looking_at(C, [0, 0, 0], K, dist=(-0.05, 0.01), width=w, height=h))
    t0 = time.perf_counter()
    photos = [(c, render_rows(scene.CUBE, c)) for c in cams]
    print(f"rendered 6 photos of {w} x {h} in {time.perf_counter() - t0:.1f} s")
    V, F, UV = scene.build_mesh(scene.CUBE)
    # the atlas of the tests, scaled: cells of size/4 texels
    W = H = size
    tracemalloc.start()
    t0 = time.perf_counter()
    tex, cov, rep = bake_texture(V, F, UV, photos, (W, H), tile=args.tile)
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    scene.CELL = size // 4  # true_texture's 1-texel inset uses the cell size
    truth, inside, q, _, _ = scene.true_texture(scene.CUBE, W, H)
    seen = inside & (cov > 0) & (q < 5)
    psnr = 10 * np.log10(1.0 / np.mean((tex[seen] - truth[seen]) ** 2))
    out_bytes = tex.nbytes + cov.nbytes
    print(f"bake {W} x {H} from 6 x {w * h / 1e6:.0f} MP, tile {args.tile}: {seconds:.2f} s, "
          f"peak allocated {peak / 2**20:.0f} MiB (of which output arrays {out_bytes / 2**20:.0f} MiB), "
          f"PSNR {psnr:.1f} dB over {seen.sum()} seen texels")


if __name__ == "__main__":
    main()
