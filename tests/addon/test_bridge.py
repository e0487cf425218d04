"""The bridge: marks <-> tracking markers, project files, results -> Blender cameras and empties.

Ground truth is a synthetic scene with known solver cameras; Blender's own projection
(``world_to_camera_view`` after "look through photo") must land on the true image points.
"""

import json
import os

import numpy as np
import pytest
from epipole_helpers import addon_module, blender_pixels, census, write_image

from solver.camera import Camera, intrinsic_matrix
from solver.project import load_project
from solver.result import ReconstructionResult
from solver.synthetic import camera_looking_at

TOL_PX = 3e-3  # float32 in Blender (see test_blender_camera_bpy.py)
MARK_TOL_PX = 1e-4  # marker co is float32: 1e-7 of 1000 px

# (name, width, height, fx, fy, cx, cy, centre): sizes, off-centre principal points, and one
# photo with non-square pixels (fy != fx -> pixel aspect).
PHOTOS = [
    ("left.jpg", 800, 600, 900.0, 900.0, 410.0, 290.0, (-3.0, -6.0, 1.5)),
    ("right.png", 600, 800, 1000.0, 1000.0, 292.0, 415.0, (3.0, -6.0, 2.0)),
    ("top.tif", 500, 500, 700.0, 770.0, 255.0, 240.0, (0.5, -5.0, 4.0)),
]


def synthetic(tmp_path, bpy, photos=PHOTOS, n_points=24, seed=5, centred=False, focal_known=False):
    """Photo files, a contract project dict with the true marks, the true cameras and points."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-1.5, -1.0, 0.0], [1.5, 1.0, 2.0], size=(n_points, 3))
    cameras, doc_photos, marks, groups = [], [], [], {}
    fmt = {".jpg": "JPEG", ".png": "PNG", ".tif": "TIFF"}
    for name, W, H, fx, fy, cx, cy, centre in photos:
        if centred:
            cx, cy = W / 2.0, H / 2.0
        K = intrinsic_matrix(fx, fy, cx, cy)
        cam = camera_looking_at(centre, [0.0, 0.0, 1.0], K, width=W, height=H)
        cameras.append(cam)
        write_image(bpy, tmp_path / name, W, H, fmt[os.path.splitext(name)[1]])
        group = f"g_{name}"
        groups[group] = {"model": "pinhole", "focal_px": fx if focal_known else None, "fixed": []}
        doc_photos.append({"name": name, "path": name, "width": W, "height": H, "camera": group})
        x = cam.project(X)
        assert ((x > 0) & (x < [W, H])).all()
        marks += [{"photo": name, "point": f"p{j:02d}", "x": float(u), "y": float(v)} for j, (u, v) in enumerate(x)]
    doc = {
        "format": "epipole-project", "version": 1, "cameras": groups, "photos": doc_photos,
        "points": [{"name": f"p{j:02d}"} for j in range(n_points)], "marks": marks, "constraints": [],
    }
    return doc, cameras, X


def marks_by_key(doc):
    return {(m["photo"], m["point"]): (m["x"], m["y"]) for m in doc["marks"]}


def import_files(bpy, tmp_path, names):
    return bpy.ops.epipole.import_photos(directory=str(tmp_path), files=[{"name": n} for n in names])


def test_markers_at_known_pixels_come_out_of_project_from_scene(fresh, tmp_path):
    bpy = fresh
    doc, _, _ = synthetic(tmp_path, bpy)
    import_files(bpy, tmp_path, [p["name"] for p in doc["photos"]])
    ep = bpy.context.scene.epipole
    # Markers placed with Blender's API at normalised co (blender-notes: origin bottom-left,
    # y up): u = x / W, v = 1 - y / H.
    for m in doc["marks"]:
        photo = ep.photos[m["photo"]]
        tracks = photo.clip.tracking.tracks
        track = tracks.get(m["point"]) or tracks.new(name=m["point"], frame=1)
        track.markers.insert_frame(1, co=(m["x"] / photo.width, 1.0 - m["y"] / photo.height))
    # A muted marker is not a mark; a marker on another frame is not one either.
    extra = ep.photos["left.jpg"].clip.tracking.tracks.new(name="muted", frame=1)
    extra.markers.find_frame(1).mute = True
    other = ep.photos["left.jpg"].clip.tracking.tracks.new(name="elsewhere", frame=3)
    other.markers.find_frame(3).co = (0.5, 0.5)
    got = addon_module("bridge").project_from_scene(bpy.context)
    expected = marks_by_key(doc)
    got_marks = marks_by_key(got)
    assert set(got_marks) == set(expected)
    err = max(np.hypot(got_marks[k][0] - v[0], got_marks[k][1] - v[1]) for k, v in expected.items())
    assert err < MARK_TOL_PX
    assert [p["width"] for p in got["photos"]] == [800, 600, 500]
    # The project is valid for the solver as it is.
    project = load_project(got)
    assert len(project.marks_xy) == len(doc["marks"])


def test_project_file_loads_into_the_scene_and_saves_back(fresh, tmp_path):
    bpy = fresh
    doc, _, _ = synthetic(tmp_path, bpy)
    doc["cameras"]["g_left.jpg"] = {"model": "pinhole-radial", "focal_px": 905.0, "fixed": ["focal"]}
    doc["points"][0]["xyz"] = [0.5, -0.25, 1.0]
    doc["constraints"] = [{"type": "distance", "points": ["p00", "p01"], "value": 2.5},
                          {"type": "origin", "points": ["p02"]}]
    photo_dir = tmp_path / "photos"
    photo_dir.mkdir()
    for p in doc["photos"]:
        os.replace(tmp_path / p["name"], photo_dir / p["name"])
        p["path"] = f"photos/{p['name']}"
    path = tmp_path / "marks.json"
    path.write_text(json.dumps(doc))
    assert bpy.ops.epipole.load_project(filepath=str(path)) == {"FINISHED"}
    bridge = addon_module("bridge")
    ep = bpy.context.scene.epipole
    assert [p.name for p in ep.photos] == ["left.jpg", "right.png", "top.tif"]
    assert ep.groups["g_left.jpg"].focal_px == 905.0 and ep.groups["g_left.jpg"].fix_focal
    assert ep.points["p00"].use_control and tuple(ep.points["p00"].control) == pytest.approx((0.5, -0.25, 1.0))
    got = bridge.project_from_scene(bpy.context)
    expected, got_marks = marks_by_key(doc), marks_by_key(got)
    assert set(got_marks) == set(expected)
    assert max(np.hypot(*np.subtract(got_marks[k], v)) for k, v in expected.items()) < MARK_TOL_PX
    assert got["constraints"] == doc["constraints"]
    assert got["points"][0] == {"name": "p00", "xyz": [0.5, -0.25, 1.0]}
    assert got["cameras"]["g_left.jpg"]["focal_px"] == 905.0 and got["cameras"]["g_left.jpg"]["fixed"] == ["focal"]
    # Loading the same project again changes nothing (marks are replaced, not duplicated).
    before = census(bpy)
    bpy.ops.epipole.load_project(filepath=str(path))
    assert census(bpy) == before
    # Written back: the solver reads the same marks, photo paths relative to the file.
    out = tmp_path / "out" / "saved.json"
    out.parent.mkdir()
    assert bpy.ops.epipole.save_project(filepath=str(out)) == {"FINISHED"}
    saved = json.loads(out.read_text())
    assert saved["photos"][0]["path"] == "../photos/left.jpg"
    again = load_project(str(out))
    assert len(again.marks_xy) == len(doc["marks"])


def test_apply_result_places_cameras_blender_projects_the_marks(fresh, tmp_path):
    """Known cameras -> result document -> Blender cameras; Blender's projection = the truth."""
    bpy = fresh
    doc, cameras, X = synthetic(tmp_path, bpy)
    bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    cameras[0] = Camera(cameras[0].K, cameras[0].R, cameras[0].t, (-0.05, 0.01), 800, 600)
    result = ReconstructionResult(load_project(doc), cameras, X).to_json()
    bridge = addon_module("bridge")
    warnings = bridge.apply_result(bpy.context, result)
    assert isinstance(warnings, list)
    ep = bpy.context.scene.epipole
    for photo, cam in zip(ep.photos, cameras, strict=True):
        assert bpy.ops.epipole.look_through_photo(photo=photo.name) == {"FINISHED"}
        r = bpy.context.scene.render
        assert (r.resolution_x, r.resolution_y) == (photo.width, photo.height)
        pinhole = Camera(cam.K, cam.R, cam.t, (), cam.width, cam.height)  # Blender shows no distortion
        err = np.abs(blender_pixels(bpy, photo.camera, X) - pinhole.project(X)).max()
        assert err < TOL_PX, (photo.name, err)
        assert photo.solved
    # Non-square pixels of "top.tif" became the pixel aspect, shown when looking through it.
    bpy.ops.epipole.look_through_photo(photo="top.tif")
    assert bpy.context.scene.render.pixel_aspect_x / bpy.context.scene.render.pixel_aspect_y == pytest.approx(770 / 700)
    # Points: one empty each, in the Epipole collection, at the solved position.
    for j, name in enumerate(f"p{j:02d}" for j in range(len(X))):
        empty = ep.points[name].empty
        assert empty.name == name and empty.type == "EMPTY"
        assert np.allclose(empty.location, X[j], atol=1e-6)
        assert empty.name in bpy.data.collections["Epipole Points"].objects
    assert bpy.data.collections["Epipole"].children.get("Epipole Points") is not None
    # The clip's tracking camera (Blender's units: focal in pixels, principal point from the
    # bottom-left corner, polynomial k1, k2, k3).
    tcam = ep.photos["left.jpg"].clip.tracking.camera
    assert tcam.focal_length_pixels == pytest.approx(900.0, rel=1e-5)
    assert tuple(tcam.principal_point_pixels) == pytest.approx((410.0, 600 - 290.0), rel=1e-5)
    assert tcam.distortion_model == "POLYNOMIAL"
    assert (tcam.k1, tcam.k2, tcam.k3) == (pytest.approx(-0.05), pytest.approx(0.01), 0.0)
    bgs = [p.camera.data.background_images[0].clip_user.use_render_undistorted for p in ep.photos]
    assert bgs == [True, False, False]  # only left.jpg has distortion
    assert ep.rms == pytest.approx(result["summary"]["rms"]) and len(ep.mark_results) == len(doc["marks"])
    worst = max(ep.mark_results, key=lambda m: np.hypot(*m.residual))
    assert worst.photo == "left.jpg" and worst.has_residual  # the only photo with distortion


def _write(tmp_path, doc, name="project.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return str(path)


def test_solve_from_markers_reprojects_within_half_a_pixel_through_blender(fresh, tmp_path):
    """Marks inserted as tracking markers, solved through the bridge, shown by Blender cameras."""
    bpy = fresh
    photos = [p for p in PHOTOS if p[0] != "top.tif"]
    doc, cameras, X = synthetic(tmp_path, bpy, photos=photos, centred=True, focal_known=True)
    import_files(bpy, tmp_path, [p[0] for p in photos])
    ep = bpy.context.scene.epipole
    for p, cam in zip(doc["photos"], cameras, strict=True):
        photo = ep.photos[p["name"]]
        ep.groups[photo.group].focal_px = cam.K[0, 0]
        for m in (m for m in doc["marks"] if m["photo"] == p["name"]):
            track = photo.clip.tracking.tracks.new(name=m["point"], frame=1)
            track.markers.insert_frame(1, co=(m["x"] / photo.width, 1.0 - m["y"] / photo.height))
    bridge = addon_module("bridge")
    result = bridge.solve_scene(bpy.context)
    bridge.apply_result(bpy.context, result)
    xyz = {p.name: np.array(p.empty.location) for p in ep.points}
    for p in doc["photos"]:
        photo = ep.photos[p["name"]]
        bpy.ops.epipole.look_through_photo(photo=photo.name)
        marks = [m for m in doc["marks"] if m["photo"] == p["name"]]
        got = blender_pixels(bpy, photo.camera, np.array([xyz[m["point"]] for m in marks]))
        err = np.hypot(*(got - np.array([[m["x"], m["y"]] for m in marks])).T).max()
        assert err < 0.5, (photo.name, err)


def test_reload_blend_keeps_photos_groups_points_constraints_marks_results(fresh, tmp_path):
    bpy = fresh
    doc, cameras, X = synthetic(tmp_path, bpy)
    doc["points"][3]["xyz"] = [1.0, 2.0, 3.0]
    doc["constraints"] = [{"type": "axis", "points": ["p00", "p04"], "axis": "x"}]
    bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    bridge = addon_module("bridge")
    bridge.apply_result(bpy.context, ReconstructionResult(load_project(doc), cameras, X).to_json())
    before = bridge.project_from_scene(bpy.context)
    pose = [list(r) for r in bpy.context.scene.epipole.photos[1].camera.matrix_world]
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert len(bpy.context.scene.epipole.photos) == 0
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    # Loading a file replaces the data, not the add-on: still registered.
    assert hasattr(bpy.types, "EPIPOLE_OT_import_photos") and hasattr(bpy.context.scene, "epipole")
    ep = bpy.context.scene.epipole
    after = addon_module("bridge").project_from_scene(bpy.context)
    assert after["photos"] == before["photos"] and after["cameras"] == before["cameras"]
    assert after["points"] == before["points"] and after["constraints"] == before["constraints"]
    a, b = marks_by_key(after), marks_by_key(before)
    assert set(a) == set(b) and max(np.hypot(*np.subtract(a[k], b[k])) for k in b) < 1e-9
    assert all(p.solved and p.clip is not None and p.camera is not None for p in ep.photos)
    assert np.allclose([list(r) for r in ep.photos[1].camera.matrix_world], pose)
    assert ep.points["p05"].empty is not None and ep.rms >= 0


@pytest.mark.parametrize("case", ["missing_photo", "wrong_size", "unknown_point", "not_a_project"])
def test_bad_project_reports_and_leaves_the_scene_unchanged(fresh, tmp_path, case):
    bpy = fresh
    doc, _, _ = synthetic(tmp_path, bpy)
    import_files(bpy, tmp_path, ["left.jpg"])  # already in the scene
    if case == "missing_photo":
        os.remove(tmp_path / "top.tif")
        expected = "photo file 'top.tif' of the project not found"
    elif case == "wrong_size":
        doc["photos"][1]["width"] = 601
        expected = "photo 'right.png' at .* is 600 x 800 pixels, the project says 601 x 800"
    elif case == "unknown_point":
        doc["marks"][5]["point"] = "nobody"
        expected = "names point 'nobody', which is not in the project's points"
    else:
        doc["format"] = "something"
        expected = "not an Epipole project"
    before = census(bpy)
    with pytest.raises(RuntimeError, match="Error: .*" + expected):
        bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    assert census(bpy) == before


def test_undo_after_loading_a_project(fresh, tmp_path):
    bpy = fresh
    doc, _, _ = synthetic(tmp_path, bpy)
    _start_undo(bpy)
    before = census(bpy)
    bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    bpy.ops.ed.undo_push(message="after")  # what the UI pushes after an UNDO operator
    assert census(bpy) != before
    bpy.ops.ed.undo()
    assert census(bpy) == before


def test_rename_and_merge_points_across_photos(fresh, tmp_path):
    bpy = fresh
    doc, _, _ = synthetic(tmp_path, bpy, n_points=10)
    doc["marks"] = [m for m in doc["marks"] if not (m["point"] == "p09" and m["photo"] == "left.jpg")]
    doc["constraints"] = [{"type": "distance", "points": ["p00", "p09"], "value": 1.0}]
    bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    bridge = addon_module("bridge")
    scene = bpy.context.scene
    assert bpy.ops.epipole.rename_point(point="p00", new_name="corner") == {"FINISHED"}
    counts = bridge.point_mark_counts(scene)
    assert "p00" not in counts and counts["corner"] == 3
    assert scene.epipole.constraints[0].point_a == "corner"
    before = census(bpy)
    with pytest.raises(RuntimeError, match="Error: point 'p01' already exists; use Merge"):
        bpy.ops.epipole.rename_point(point="corner", new_name="p01")
    with pytest.raises(RuntimeError, match="Error: points 'p01' and 'p02' are both marked on photos 'left.jpg'"):
        bpy.ops.epipole.merge_points(source="p01", target="p02")
    assert census(bpy) == before
    # p09 is not on left.jpg: make a one-photo point there and merge it in.
    left = scene.epipole.photos["left.jpg"]
    left.clip.tracking.tracks.new(name="stray", frame=1).markers.find_frame(1).co = (0.3, 0.6)
    assert bpy.ops.epipole.merge_points(source="stray", target="p09") == {"FINISHED"}
    counts = bridge.point_mark_counts(scene)
    assert "stray" not in counts and counts["p09"] == 3
    marks = bridge.project_from_scene(bpy.context)["marks"]
    (mark,) = [m for m in marks if m["photo"] == "left.jpg" and m["point"] == "p09"]
    assert (mark["x"], mark["y"]) == (pytest.approx(0.3 * 800, abs=1e-3), pytest.approx(0.4 * 600, abs=1e-3))


def test_next_and_previous_photo_in_the_clip_editor_keep_the_active_point(fresh, tmp_path):
    bpy = fresh
    doc, _, _ = synthetic(tmp_path, bpy, n_points=9)
    bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    ep = bpy.context.scene.epipole
    window = bpy.context.window_manager.windows[0]
    area = window.screen.areas[0]
    area.type = "CLIP_EDITOR"
    space = area.spaces.active
    space.clip = ep.photos["left.jpg"].clip
    tracks = space.clip.tracking.tracks
    tracks.active = tracks["p04"]
    region = next(r for r in area.regions if r.type == "WINDOW")
    with bpy.context.temp_override(window=window, area=area, region=region, space_data=space):
        assert bpy.ops.epipole.next_photo() == {"FINISHED"}
        assert space.clip == ep.photos["right.png"].clip
        assert space.clip.tracking.tracks.active.name == "p04"
        bpy.ops.epipole.next_photo()
        assert space.clip == ep.photos["top.tif"].clip
        bpy.ops.epipole.next_photo()
        assert space.clip == ep.photos["left.jpg"].clip
        bpy.ops.epipole.previous_photo()
        assert space.clip == ep.photos["top.tif"].clip and space.clip.tracking.tracks.active.name == "p04"
    assert ep.active_point == "p04"


def _start_undo(bpy):
    """Headless (bpy 4.5 and 5.0), an operator called from Python pushes no undo step, and the
    first push only starts the stack: tests push before the operator (twice) and after it, as
    the UI does around every ``UNDO`` operator."""
    bpy.ops.ed.undo_push(message="start undo")
    bpy.ops.ed.undo_push(message="before")


def _solved_scene(bpy, tmp_path):
    doc, cameras, X = synthetic(tmp_path, bpy)
    bpy.ops.epipole.load_project(filepath=_write(tmp_path, doc), photo_dir=str(tmp_path))
    return doc, cameras, X, ReconstructionResult(load_project(doc), cameras, X).to_json()


def test_bad_result_reports_the_photo_and_leaves_the_scene_unchanged(fresh, tmp_path):
    bpy = fresh
    doc, cameras, X, result = _solved_scene(bpy, tmp_path)
    result["photos"][1]["R"] = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]
    before = census(bpy)
    poses = [np.array(p.camera.matrix_world) for p in bpy.context.scene.epipole.photos]
    with pytest.raises(RuntimeError, match="Error: photo 'right.png': the result's camera cannot be used"):
        bpy.ops.epipole.load_result(filepath=_write(tmp_path, result, "result.json"))
    assert census(bpy) == before
    ep = bpy.context.scene.epipole
    assert not any(p.solved for p in ep.photos) and len(ep.mark_results) == 0
    assert all(np.array_equal(np.array(p.camera.matrix_world), m) for p, m in zip(ep.photos, poses, strict=True))


def test_undo_after_applying_a_result_restores_cameras_and_points(fresh, tmp_path):
    bpy = fresh
    _, _, _, result = _solved_scene(bpy, tmp_path)
    _start_undo(bpy)
    before = census(bpy)
    poses = [np.array(p.camera.matrix_world) for p in bpy.context.scene.epipole.photos]
    assert bpy.ops.epipole.load_result(filepath=_write(tmp_path, result, "result.json")) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="after result")  # what the UI pushes after an UNDO operator
    assert census(bpy) != before  # empties were added
    bpy.ops.ed.undo()
    bpy.context.view_layer.update()
    ep = bpy.context.scene.epipole
    assert census(bpy) == before and not any(p.solved for p in ep.photos)
    assert all(np.allclose(np.array(p.camera.matrix_world), m) for p, m in zip(ep.photos, poses, strict=True))


def test_orthographic_photo_exported_and_shown_as_a_parallel_camera(fresh, tmp_path):
    bpy = fresh
    doc, cameras, X, result = _solved_scene(bpy, tmp_path)
    ep = bpy.context.scene.epipole
    ep.photos["top.tif"].orthographic = True
    project = addon_module("bridge").project_from_scene(bpy.context)
    assert project["photos"][2]["camera"] == "g_top.tif (orthographic)"
    assert project["cameras"]["g_top.tif (orthographic)"]["model"] == "orthographic"
    # A scaled orthographic camera: 120 px per unit, looking along the true camera's axis.
    R, t = cameras[2].R, cameras[2].t
    Rt = np.vstack([np.hstack([R[:2], t[:2, None]]), [0, 0, 0, 1]])
    A = np.array([[120.0, 0.0, 240.0], [0.0, 120.0, 260.0]]) @ Rt
    entry = result["photos"][2]
    entry.update(K=None, R=None, t=None, dist=None, A=A.tolist())
    addon_module("bridge").apply_result(bpy.context, result)
    photo = ep.photos["top.tif"]
    assert photo.camera.data.type == "ORTHO"
    bpy.ops.epipole.look_through_photo(photo="top.tif")
    expected = np.hstack([X, np.ones((len(X), 1))]) @ A.T
    assert np.abs(blender_pixels(bpy, photo.camera, X) - expected).max() < TOL_PX


def test_distortion_on_the_tracking_camera_is_undone_by_blender_as_the_solver_does(fresh, tmp_path):
    """Blender's own undistortion (an undistorted 100 % proxy of the clip) moves a dot to where
    the solver's pinhole camera puts it: the tracking camera's units, principal point origin
    and k1, k2, k3 agree with the contract's Brown-Conrady model."""
    import time

    from solver.distortion import undistort

    bpy = fresh
    W, H = 200, 100
    K = intrinsic_matrix(150.0, 150.0, 100.0, 70.0)  # principal point off-centre in y
    dist = (-0.3, 0.05)
    dot = np.array([151.5, 19.5])  # distorted position (contract pixels): a pixel centre
    img = bpy.data.images.new("dot", W, H)
    px = np.zeros((H, W, 4), dtype=np.float32)
    px[..., 3] = 1.0
    col, row_from_top = int(dot[0]), int(dot[1])
    row = H - 1 - row_from_top  # Blender's pixel rows count from the bottom
    px[row - 1 : row + 2, col - 1 : col + 2, :3] = 1.0
    img.pixels.foreach_set(px.ravel())
    img.filepath_raw, img.file_format = str(tmp_path / "dot.png"), "PNG"
    img.save()
    bpy.data.images.remove(img)
    import_files(bpy, tmp_path, ["dot.png"])
    doc = {"format": "epipole-result", "version": 1, "cameras": {}, "points": [], "marks": [], "summary": {},
           "photos": [{"name": "dot.png", "solved": True, "K": K.tolist(), "R": np.eye(3).tolist(),
                       "t": [0.0, 0.0, 0.0], "dist": list(dist), "A": None, "rms": 0.0}]}
    addon_module("bridge").apply_result(bpy.context, doc)
    clip = bpy.context.scene.epipole.photos["dot.png"].clip
    bpy.context.scene.frame_end = 1
    clip.proxy.build_undistorted_100 = True
    clip.use_proxy = True
    window = bpy.context.window_manager.windows[0]
    area = window.screen.areas[0]
    area.type = "CLIP_EDITOR"
    area.spaces.active.clip = clip
    region = next(r for r in area.regions if r.type == "WINDOW")
    with bpy.context.temp_override(window=window, area=area, region=region, space_data=area.spaces.active):
        bpy.ops.clip.rebuild_proxy()
    proxy = tmp_path / "BL_proxy" / "dot.png" / "proxy_100_undistorted" / "00000001.jpg"
    for _ in range(200):  # the proxy is written by a background job
        if proxy.exists():
            break
        time.sleep(0.05)
    time.sleep(0.5)
    out = bpy.data.images.load(str(proxy))
    a = np.array(out.pixels[:]).reshape(out.size[1], out.size[0], 4)[..., 0]
    ys, xs = np.nonzero(a > 0.2 * a.max())
    w = a[ys, xs]
    found = np.array([(xs * w).sum() / w.sum() + 0.5, H - ((ys * w).sum() / w.sum() + 0.5)])  # contract pixels
    xn = undistort(((dot - K[:2, 2]) / 150.0)[None], dist)[0]
    expected = K[:2, :2] @ xn + K[:2, 2]
    assert np.linalg.norm(expected - dot) > 4.0  # the distortion moves the dot
    # JPEG proxy and a 3 x 3 dot: agreement to a fraction of a pixel (measured 0.2 px).
    assert np.linalg.norm(found - expected) < 0.5, (found, expected, dot)
