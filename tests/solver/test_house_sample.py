"""``samples/house``: the marks against the true cameras, and ``reconstruct`` against the truth.

The sample (``samples/house/make_sample.py``, rendered with Cycles) holds 10 photos of a
textured house in two camera groups with no focal prior, the marks an artist would make
(true projections + 0.3 px Gaussian noise, ~10 % dropped) and the constraints that put the
solve in the model's frame (floor, X axis, origin, a 6 m distance). ``truth.json`` has the
true cameras, read back from the Blender cameras through ``solver.blender_camera``. No Blender
here: the geometry and textures come from ``house_model.py``, which imports bpy lazily.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from solver.alignment import apply_similarity, fit_similarity
from solver.camera import Camera
from solver.reconstruct import reconstruct
from solver.so3 import rotation_angle_deg

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "house"


def _load_module(name):
    spec = importlib.util.spec_from_file_location(f"house_sample_{name}", SAMPLE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


house_model = _load_module("house_model")
png = _load_module("png")


@pytest.fixture(scope="module")
def project():
    return json.loads((SAMPLE / "project.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def truth():
    return json.loads((SAMPLE / "truth.json").read_text(encoding="utf-8"))


def _camera(entry):
    return Camera(np.array(entry["K"]), np.array(entry["R"]), np.array(entry["t"]), (), entry["width"], entry["height"])


@pytest.fixture(scope="module")
def solved(project):
    return reconstruct(project).to_json()


def test_truth_points_are_the_model_points(truth):
    model = house_model.named_points()
    assert set(truth["points"]) == set(model)
    for name, xyz in truth["points"].items():
        np.testing.assert_allclose(xyz, model[name], atol=1e-12, err_msg=name)


def test_truth_intrinsics_follow_the_lenses(project, truth):
    """fx = lens * longer side / 36 mm sensor (sensor fit AUTO), principal point at the centre."""
    groups = {p["name"]: p["camera"] for p in project["photos"]}
    for name, entry in truth["photos"].items():
        spec = truth["cameras"][groups[name]]
        f = spec["lens_mm"] * max(entry["width"], entry["height"]) / spec["sensor_mm"]
        K = np.array(entry["K"])
        np.testing.assert_allclose(K, [[f, 0, entry["width"] / 2], [0, f, entry["height"] / 2], [0, 0, 1]],
                                   rtol=1e-6, atol=1e-4, err_msg=name)
        R = np.array(entry["R"])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(-R.T @ np.array(entry["t"]), entry["center"], atol=1e-9)


def test_marks_agree_with_true_projections_within_the_noise(project, truth):
    """Residuals of the marks against the true projections: RMS per coordinate 0.3 px (the
    noise added), none beyond 5 sigma, each photo with enough marks to be resected."""
    cams = {name: _camera(entry) for name, entry in truth["photos"].items()}
    residuals, per_photo = [], {}
    for m in project["marks"]:
        X = np.array([truth["points"][m["point"]]])
        residuals.append(np.array([m["x"], m["y"]]) - cams[m["photo"]].project(X)[0])
        per_photo[m["photo"]] = per_photo.get(m["photo"], 0) + 1
    residuals = np.array(residuals)
    rms = np.sqrt(np.mean(residuals**2))
    # 2 x ~250 coordinates: the RMS of 0.3 px noise is known to about +-0.01 px.
    assert abs(rms - truth["noise_px"]) < 0.04, rms
    assert np.abs(residuals).max() < 5 * truth["noise_px"]
    assert np.abs(residuals.mean(axis=0)).max() < 0.05  # no half-pixel convention offset
    assert set(per_photo) == {p["name"] for p in project["photos"]}
    assert min(per_photo.values()) >= 15, per_photo
    dropped = len(truth["dropped_marks"])
    assert 0.04 < dropped / (dropped + len(project["marks"])) < 0.2


def test_every_mark_is_in_front_and_inside_its_photo(project, truth):
    sizes = {p["name"]: (p["width"], p["height"]) for p in project["photos"]}
    for m in project["marks"]:
        cam = _camera(truth["photos"][m["photo"]])
        X = np.array([truth["points"][m["point"]]])
        assert cam.to_camera(X)[0, 2] > 1.0
        w, h = sizes[m["photo"]]
        assert 0 <= m["x"] <= w and 0 <= m["y"] <= h


def test_faces_uvs_and_textures_on_disk():
    """Each face's stored UVs are its affine UV map at its corners; corners are named points;
    the PNGs on disk are the generator's arrays (so tests and bakes can use either)."""
    points = house_model.named_points()
    arrays = house_model.texture_arrays()
    for face in house_model.faces():
        A = face["uv_from_xyz"]
        np.testing.assert_allclose(face["xyz"] @ A[:, :3].T + A[:, 3], face["uv"], atol=1e-12)
        for name, xyz in zip(face["points"], face["xyz"], strict=True):
            if name is not None:
                np.testing.assert_allclose(points[name], xyz, atol=1e-12)
        # planar, and the normal faces away from the house's inside
        assert np.abs((face["xyz"] - face["xyz"][0]) @ face["normal"]).max() < 1e-12
        if face["part"] == "house":
            inside = np.array([house_model.WIDTH / 2, house_model.DEPTH / 2, 1.5])
            assert face["normal"] @ (face["xyz"].mean(axis=0) - inside) > 0, face["name"]
    for name, arr in arrays.items():
        np.testing.assert_array_equal(png.read_png(SAMPLE / "textures" / name), arr, err_msg=name)
    # the painted walls are not tiled: one copy of the image per wall
    front = next(f for f in house_model.faces() if f["name"] == "wall_front")
    np.testing.assert_allclose(front["uv"], [[0, 0], [1, 0], [1, 1], [0, 1]], atol=1e-12)


def test_albedo_at_reads_the_painted_door():
    """The door (painted at s = 2.5..3.5 m, z < 2.1 m on the front wall) is brown wood, the
    window glass blue-grey, the brick red: albedo_at must find them where FEATURES says."""
    images = house_model.texture_arrays()
    front = next(f for f in house_model.faces() if f["name"] == "wall_front")
    door, glass, brick = house_model.albedo_at(front, [[3.2, 0.0, 1.5], [1.05, 0.0, 1.35], [0.4, 0.0, 2.6]], images)
    assert door[0] > door[2] + 0.2 and door[1] < 0.45  # brown
    assert glass[2] > glass[0] + 0.1  # blue
    assert brick[0] > brick[1] + 0.15  # red


def test_reconstruct_recovers_the_true_cameras_in_the_constraint_frame(solved, truth):
    """All 10 photos solved; focal lengths within 1 % (no prior given); camera centres and
    points in the frame the floor / axis / origin / distance constraints set, compared with
    the truth directly; RMS near the noise."""
    photos = {p["name"]: p for p in solved["photos"]}
    assert all(p["solved"] for p in photos.values())
    for group, spec in truth["cameras"].items():
        fx = solved["cameras"][group]["fx"]
        assert abs(fx / spec["focal_px"] - 1) < 0.01, (group, fx, spec["focal_px"])
    centre_err, angle_err = [], []
    for name, entry in truth["photos"].items():
        R, t = np.array(photos[name]["R"]), np.array(photos[name]["t"])
        centre_err.append(np.linalg.norm(-R.T @ t - entry["center"]))
        angle_err.append(rotation_angle_deg(R, np.array(entry["R"])))
    # the house is 6 m wide and the cameras 9-16 m away: 0.1 m is about 1 % of the scene
    assert max(centre_err) < 0.1, centre_err
    assert max(angle_err) < 0.5, angle_err
    solved_pts = {p["name"]: p["xyz"] for p in solved["points"] if p["xyz"] is not None}
    assert len(solved_pts) >= 50
    err = np.array([np.linalg.norm(np.subtract(xyz, truth["points"][n])) for n, xyz in solved_pts.items()])
    assert np.median(err) < 0.02 and np.quantile(err, 0.9) < 0.05, np.sort(err)[-5:]
    # per-mark 2-D RMS of 0.3 px noise per coordinate is ~0.42 px, less what the fit absorbs
    assert 0.25 < solved["summary"]["rms"] < 0.45, solved["summary"]["rms"]


def test_reconstruct_matches_the_truth_after_similarity_alignment(solved, truth):
    """Shape check independent of the constraints: a similarity onto the true points leaves
    camera centres within 5 cm and a scale within 0.5 % of 1 (the distance constraint)."""
    pts = [(p["xyz"], truth["points"][p["name"]]) for p in solved["points"] if p["xyz"] is not None]
    src, dst = (np.array(a) for a in zip(*pts, strict=True))
    s, R, t = fit_similarity(src, dst)
    assert abs(s - 1) < 0.005
    assert rotation_angle_deg(R, np.eye(3)) < 0.3
    photos = {p["name"]: p for p in solved["photos"]}
    for name, entry in truth["photos"].items():
        Rp, tp = np.array(photos[name]["R"]), np.array(photos[name]["t"])
        C = apply_similarity(s, R, t, (-Rp.T @ tp)[None])[0]
        assert np.linalg.norm(C - entry["center"]) < 0.05, name
