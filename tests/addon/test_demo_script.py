"""samples/demo.py (what ``make demo`` runs) in a subprocess on the sample house, at small sizes."""

import os
import re

import numpy as np
from addon_helpers import run_sample_script


def run_demo(tmp_path, *args):
    return run_sample_script("demo.py", tmp_path, *args)


def test_demo_solves_meshes_bakes_saves_and_renders(fresh, tmp_path):
    bpy = fresh
    out = tmp_path / "demo"
    proc = run_demo(tmp_path, "--out", out, "--texture", 256, "--face-texture", 32, "--samples", 2,
                    "--resolution", 160, 100)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = proc.stdout
    assert "demo: solved 10/10 photos, 58/58 points" in log
    median = float(re.search(r"camera centres vs truth: median ([0-9.]+)", log).group(1))
    assert median < 0.05  # metres, in the frame the sample's constraints set (the house is 6 m wide)
    assert f"demo: wrote {out / 'demo.blend'}" in log and f"demo: wrote {out / 'preview.png'}" in log
    # the preview is a real render: the model covers part of it, not a blank image
    img = bpy.data.images.load(str(out / "preview.png"))
    assert tuple(img.size) == (160, 100)
    px = np.empty(160 * 100 * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    assert px.reshape(-1, 4)[:, :3].std(axis=0).min() > 0.02
    # the saved file holds the solve, the model with its baked texture beside the .blend, the parts
    bpy.ops.wm.open_mainfile(filepath=str(out / "demo.blend"))
    ep = bpy.context.scene.epipole
    assert sum(p.solved for p in ep.photos) == 10
    model = bpy.data.objects["Model"]
    assert len(model.data.polygons) == 23 and model.data.uv_layers.active is not None
    baked = model.data.materials[0].node_tree.nodes["Image Texture"].image
    assert os.path.isfile(bpy.path.abspath(baked.filepath)) and baked.packed_file is None
    assert sum(o.name.startswith("Face ") for o in bpy.data.objects) == 23
    assert bpy.data.collections["Epipole Demo Parts"].hide_render


def test_demo_reports_a_missing_sample(fresh, tmp_path):
    proc = run_demo(tmp_path, "--sample", tmp_path / "nowhere", "--out", tmp_path / "o")
    assert proc.returncode == 1
    assert "project.json not found" in proc.stdout
