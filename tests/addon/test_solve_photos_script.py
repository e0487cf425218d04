"""samples/solve_photos.py in a subprocess (a fresh bpy interpreter): photos + marks -> solved .blend."""

import json
import os

import numpy as np
import pytest
from addon_helpers import run_sample_script
from epipole_helpers import blender_pixels
from test_bridge import PHOTOS, synthetic


def run_script(tmp_path, *args):
    return run_sample_script("solve_photos.py", tmp_path, *args)


def test_batch_solve_writes_a_blend_whose_cameras_show_the_marks(fresh, tmp_path):
    bpy = fresh
    photos = [p for p in PHOTOS if p[0] != "top.tif"]
    photo_dir = tmp_path / "photos"
    photo_dir.mkdir()
    doc, _, _ = synthetic(photo_dir, bpy, photos=photos, centred=True, focal_known=True)
    doc["constraints"] = [{"type": "distance", "points": ["p00", "p01"], "value": 2.0}]
    project = tmp_path / "marks.json"
    project.write_text(json.dumps(doc))
    out, result = tmp_path / "scene.blend", tmp_path / "result.json"
    proc = run_script(tmp_path, "--photos", photo_dir, "--project", project, "--out", out, "--result", result)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "solve_photos: solved 2/2 photos" in proc.stdout
    assert json.loads(result.read_text())["format"] == "epipole-result"
    bpy.ops.wm.open_mainfile(filepath=str(out))
    ep = bpy.context.scene.epipole
    assert [p.name for p in ep.photos] == ["left.jpg", "right.png"] and all(p.solved for p in ep.photos)
    xyz = {p.name: np.array(p.empty.location) for p in ep.points}
    assert np.linalg.norm(xyz["p00"] - xyz["p01"]) == pytest.approx(2.0, rel=1e-5)
    for photo in ep.photos:
        bpy.ops.epipole.look_through_photo(photo=photo.name)
        marks = [m for m in doc["marks"] if m["photo"] == photo.name]
        got = blender_pixels(bpy, photo.camera, np.array([xyz[m["point"]] for m in marks]))
        assert np.hypot(*(got - [[m["x"], m["y"]] for m in marks]).T).max() < 0.5
    assert bpy.context.scene.unit_settings.scale_length == 1.0


def test_batch_solve_reports_a_missing_photo(fresh, tmp_path):
    photo_dir = tmp_path / "photos"
    photo_dir.mkdir()
    doc, _, _ = synthetic(photo_dir, fresh, photos=PHOTOS[:2], centred=True, focal_known=True)
    os.remove(photo_dir / "right.png")
    project = tmp_path / "marks.json"
    project.write_text(json.dumps(doc))
    proc = run_script(tmp_path, "--photos", photo_dir, "--project", project, "--out", tmp_path / "x.blend")
    assert proc.returncode == 1
    assert "solve_photos: error: photo file 'right.png' of the project not found" in proc.stderr
    assert not (tmp_path / "x.blend").exists()
