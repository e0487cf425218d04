"""Run bench/bake_cycles.py's two Cycles bakes on a small occluded cube; print a JSON summary.

Used by tests/addon/test_bake_cycles_peer.py in a subprocess of its own (the bakes reset
Blender to factory settings). Scene: ``bench/bake.py``'s (the test suite's textured cube and a
red box between photo 0 and the cube), 6 photos of 320 x 240, a 256 x 256 texture.
"""

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
for sub in ("", "bench", "tests/solver"):
    sys.path.insert(0, str(ROOT / sub))

import bake as bench  # noqa: E402  bench/bake.py
import test_bake as scene  # noqa: E402
from bake_cycles import cycles_projection_bake, cycles_visibility_blend_bake  # noqa: E402

from solver.bake import bake_texture  # noqa: E402
from solver.camera import intrinsic_matrix  # noqa: E402
from solver.synthetic import camera_looking_at  # noqa: E402

SIZE = 256
K = intrinsic_matrix(300.0, 300.0, 160.0, 120.0)
cams = []
for az in np.radians(np.arange(6) * 60.0 + 10.0):
    el = np.radians(30.0)
    C = 6.0 * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
    cams.append(camera_looking_at(C, [0, 0, 0], K, dist=bench.DIST, width=320, height=240))
quads = bench.bench_scene(cams, True)
photos = [(c, bench.render_quads(quads, c)) for c in cams]
V, F, UV = scene.build_mesh(quads)
scene.CELL = SIZE // 4
truth, inside, q, _, _ = scene.true_texture(quads, SIZE, SIZE)
inside &= (q % 6) != 5
ours, coverage, report = bake_texture(V, F, UV, photos, (SIZE, SIZE))
# every face projected from photo 0, the one the red box stands in front of: without a visibility
# test its red lands on the cube
single, _ = cycles_projection_bake(V, F, UV, photos, (SIZE, SIZE), np.zeros(len(F), dtype=int), calls=1)
same, info = cycles_visibility_blend_bake(V, F, UV, photos, (SIZE, SIZE))
cube = inside & (q < 6)


def red(tex):
    """Cube texels painted with the occluder's red (the cube's own colours have g >= 0.3)."""
    return int(np.count_nonzero(cube & (tex[..., 0] > 0.8) & (tex[..., 1] < 0.15)))


out = {"texels": int(inside.sum()), "bake_calls": len(info["calls"])}
for name, tex, seen in (("ours", ours, coverage > 0), ("photo0", single, single.max(axis=2) > 0),
                        ("same", same, same.max(axis=2) > 0)):
    m = inside & seen
    out[name] = {"psnr": float(bench.psnr(tex[m], truth[m])), "covered": int(m.sum()), "red_on_cube": red(tex)}
m = inside & (coverage > 0) & (same.max(axis=2) > 0)
out["ours_vs_same_psnr"] = float(bench.psnr(ours[m], same[m]))
print("RESULT " + json.dumps(out))
