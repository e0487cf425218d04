"""The Solve operator on a synthetic scene with known cameras: Blender's own projection of the
solved points lands on the marks; undo, bad input, reload, orthographic photos, show mark."""

import os

import numpy as np
import pytest
from epipole_helpers import Reports, addon_module, blender_pixels, census, write_image
from solve_helpers import PHOTOS, build_scene, solved_xyz, start_undo, true_scene

MARK_TOL_PX = 0.5  # the bound; noiseless marks are met to ~1e-3 px (float32 in Blender)


def state(bpy):
    """Everything a solve may change: counts, poses, lens, solve results."""
    ep = bpy.context.scene.epipole
    return {
        **census(bpy),
        "poses": [np.round(np.array(p.camera.matrix_world), 9).tolist() for p in ep.photos],
        "lens": [(p.camera.data.lens, p.camera.data.shift_x, p.camera.data.shift_y, p.camera.data.type)
                 for p in ep.photos],
        "solved": (ep.solved, ep.rms, [p.solved for p in ep.photos], [p.solved for p in ep.points]),
        "results": (len(ep.mark_results), [w.name for w in ep.warnings]),
    }


def reprojection_errors(bpy, marks):
    """``{photo: max px error}`` of the solved points seen through each photo's Blender camera
    after "Look through photo" (world_to_camera_view, the scene's resolution)."""
    ep = bpy.context.scene.epipole
    xyz = solved_xyz(bpy)
    errors = {}
    for photo in ep.photos:
        assert bpy.ops.epipole.look_through_photo(photo=photo.name) == {"FINISHED"}
        r = bpy.context.scene.render
        assert (r.resolution_x, r.resolution_y) == (photo.width, photo.height)
        keys = [k for k in marks if k[0] == photo.name]
        got = blender_pixels(bpy, photo.camera, np.array([xyz[k[1]] for k in keys]))
        errors[photo.name] = float(np.hypot(*(got - np.array([marks[k] for k in keys])).T).max())
    return errors


@pytest.mark.parametrize("display", ["EMPTIES", "POINT_CLOUD"])
def test_solve_operator_blender_cameras_show_every_point_on_its_mark(fresh, tmp_path, display):
    bpy = fresh
    cameras, X, names, marks = build_scene(bpy, tmp_path)
    ep = bpy.context.scene.epipole
    assert len({(p.width, p.height) for p in ep.photos}) == 2 and len(ep.groups) == 2
    ep.settings.point_display = display
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    assert ep.solved and all(p.solved for p in ep.photos) and all(p.solved for p in ep.points)
    assert 0 <= ep.rms < 0.05
    assert len(ep.mark_results) == len(marks)
    if display == "POINT_CLOUD":
        cloud = bpy.data.objects["Epipole Point Cloud"]
        assert len(cloud.data.vertices) == len(names)
        assert sorted(g.name for g in cloud.vertex_groups) == names
        assert all(p.empty is None for p in ep.points)
        attr = cloud.data.attributes["point_name"]  # named per vertex as well (bytes)
        assert sorted(d.value.decode() for d in attr.data) == names
    else:
        assert all(p.empty is not None and p.empty.name == p.name for p in ep.points)
        assert bpy.data.objects.get("Epipole Point Cloud") is None
    errors = reprojection_errors(bpy, marks)
    assert max(errors.values()) < MARK_TOL_PX, errors
    # Lens and sensor: the Blender lens over the sensor is the true focal length per pixel.
    for photo, cam in zip(ep.photos, cameras, strict=True):
        data = photo.camera.data
        f_px = data.lens / data.sensor_width * max(photo.width, photo.height)
        assert f_px == pytest.approx(cam.K[0, 0], rel=2e-3), photo.name
    # Solving again with the other display swaps empties and point cloud.
    ep.settings.point_display = "EMPTIES" if display == "POINT_CLOUD" else "POINT_CLOUD"
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    assert (bpy.data.objects.get("Epipole Point Cloud") is None) == (display == "POINT_CLOUD")
    assert max(reprojection_errors(bpy, marks).values()) < MARK_TOL_PX


def test_invoke_falls_back_to_execute_in_background_mode(fresh, tmp_path):
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    assert bpy.app.background
    assert bpy.ops.epipole.solve("INVOKE_DEFAULT") == {"FINISHED"}
    assert all(p.solved for p in bpy.context.scene.epipole.photos)


def test_undo_after_solve_restores_the_scene_before_it(fresh, tmp_path):
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    start_undo(bpy)
    before = state(bpy)
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="after solve")  # what the UI pushes after an UNDO operator
    assert state(bpy) != before
    bpy.ops.ed.undo()
    bpy.context.view_layer.update()
    assert state(bpy) == before


def test_point_marked_once_is_a_warning_named_in_the_report_and_the_panel(fresh, tmp_path):
    bpy = fresh
    names_skip = {(p[0], "p05") for p in PHOTOS[1:3]}
    _, _, _, marks = build_scene(bpy, tmp_path, photos=PHOTOS[:3], skip=names_skip)
    ep = bpy.context.scene.epipole
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    assert not ep.points["p05"].solved and ep.points["p04"].solved
    texts = [w.name for w in ep.warnings]
    assert any("'p05'" in t and "one photo" in t for t in texts), texts
    assert ep.points["p05"].empty is None


def test_photo_without_marks_is_reported_by_name(fresh, tmp_path):
    bpy = fresh
    skip = {("c.png", f"p{j:02d}") for j in range(20)}
    build_scene(bpy, tmp_path, photos=PHOTOS[:4], skip=skip)
    ep = bpy.context.scene.epipole
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    assert not ep.photos["c.png"].solved and ep.photos["d.png"].solved
    assert any("'c.png'" in w.name for w in ep.warnings)


def _bad_input(bpy, tmp_path, case):
    if case == "empty_project":
        return "Error: the Epipole project has no photos"
    if case == "no_marks_two_photos":
        skip = {("b.png", f"p{j:02d}") for j in range(20)}
        build_scene(bpy, tmp_path, photos=PHOTOS[:2], skip=skip)
        return "Error: .*'b.png' \\(0 marks\\)"
    if case == "no_marks_at_all":
        build_scene(bpy, tmp_path, photos=PHOTOS[:3], marks=False)
        return "Error: .*'a.png' \\(0 marks\\)"
    build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    os.remove(tmp_path / "b.png")
    return "Error: photo 'b.png': its file .* is missing"


@pytest.mark.parametrize("case", ["empty_project", "no_marks_two_photos", "no_marks_at_all", "missing_file"])
def test_bad_input_reports_and_leaves_the_scene_as_it_was(fresh, tmp_path, case):
    bpy = fresh
    expected = _bad_input(bpy, tmp_path, case)
    before = state(bpy)
    with pytest.raises(RuntimeError, match=expected):
        bpy.ops.epipole.solve()
    assert state(bpy) == before


def test_failed_solve_after_a_good_one_keeps_the_good_result(fresh, tmp_path):
    """No partial cameras: a solve that fails leaves the previous solve's cameras in place."""
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:2])
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    before = state(bpy)
    clip = bpy.context.scene.epipole.photos["b.png"].clip
    for track in clip.tracking.tracks:
        track.markers.find_frame(1).mute = True  # b.png has no marks now
    with pytest.raises(RuntimeError, match="Error: .*'b.png' \\(0 marks\\)"):
        bpy.ops.epipole.solve()
    for track in clip.tracking.tracks:
        track.markers.find_frame(1).mute = False
    assert state(bpy) == before


def test_save_and_reload_keeps_the_solve(fresh, tmp_path):
    bpy = fresh
    _, _, _, marks = build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    before = state(bpy)
    ep = bpy.context.scene.epipole
    residuals = {m.name: tuple(m.residual) for m in ep.mark_results}
    blend = tmp_path / "solved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    ep = bpy.context.scene.epipole
    assert state(bpy) == before
    assert {m.name: tuple(m.residual) for m in ep.mark_results} == residuals
    assert max(reprojection_errors(bpy, marks).values()) < MARK_TOL_PX


def test_orthographic_photos_become_orthographic_cameras(fresh, tmp_path):
    """Parallel projections of known scaled-orthographic cameras -> ORTHO Blender cameras that
    show every solved point on its mark."""
    bpy = fresh
    photos = PHOTOS[:4]
    cameras, X, names = true_scene(photos=photos)
    bridge = addon_module("bridge")

    for name, W, H, _, _ in photos:
        write_image(bpy, tmp_path / name, W, H)
    bpy.ops.epipole.import_photos(directory=str(tmp_path), files=[{"name": p[0]} for p in photos])
    ep = bpy.context.scene.epipole
    marks = {}
    for (name, W, H, _, _), cam in zip(photos, cameras, strict=True):
        ep.photos[name].orthographic = True
        # Scaled orthographic: 110 px per unit about the image centre, the true orientation.
        xc = (X - np.asarray([0.0, 0.0, 0.6])) @ cam.R.T
        x = 110.0 * xc[:, :2] + [W / 2, H / 2]
        for point, (u, v) in zip(names, x, strict=True):
            bridge.set_mark(ep.photos[name], point, float(u), float(v))
            marks[(name, point)] = (float(u), float(v))
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    assert all(p.solved and p.camera.data.type == "ORTHO" for p in ep.photos)
    errors = reprojection_errors(bpy, marks)
    assert max(errors.values()) < MARK_TOL_PX, errors


def _clip_editor(bpy):
    window = bpy.context.window_manager.windows[0]
    area = window.screen.areas[0]
    area.type = "CLIP_EDITOR"
    return area.spaces.active


def test_show_mark_opens_the_photo_and_selects_the_track(fresh, tmp_path):
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    bpy.ops.epipole.solve()
    ep = bpy.context.scene.epipole
    for area in bpy.context.window_manager.windows[0].screen.areas:
        area.type = "VIEW_3D"
    # No Clip Editor open: the track is selected and a warning says what to do.
    assert bpy.ops.epipole.show_mark(photo="c.png", point="p07") == {"FINISHED"}
    tracks = ep.photos["c.png"].clip.tracking.tracks
    assert tracks.active.name == "p07" and [t.name for t in tracks if t.select] == ["p07"]
    space = _clip_editor(bpy)
    assert bpy.ops.epipole.show_mark(photo="b.png", point="p03") == {"FINISHED"}
    assert space.clip == ep.photos["b.png"].clip
    assert space.clip.tracking.tracks.active.name == "p03" and ep.active_point == "p03"
    with pytest.raises(RuntimeError, match="Error: photo 'b.png' has no mark of point 'nope'"):
        bpy.ops.epipole.show_mark(photo="b.png", point="nope")


def test_panels_draw_rms_worst_marks_and_warnings(fresh, tmp_path):
    """The solve panel's draw code runs on a solved scene and lists what the issue asks for."""
    from types import SimpleNamespace

    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:3], skip={("b.png", "p05"), ("c.png", "p05")})
    bpy.ops.epipole.solve()
    texts, ops = [], []

    class Layout:
        def __getattr__(self, name):
            return lambda *a, **k: self

        def label(self, text="", **_):
            texts.append(text)

        def operator(self, idname, text="", **_):
            ops.append((idname, text))
            return SimpleNamespace()

    panels = addon_module("panels")
    panels._draw_solve(Layout(), bpy.context)
    assert any(t.startswith("Overall RMS") for t in texts)
    assert any("one photo" in t for t in texts)  # the warning
    worst = [t for i, t in ops if i == "epipole.show_mark"]
    assert len(worst) == 5 and all(" on " in t and t.endswith("px") for t in worst)


def test_solve_job_of_the_modal_path_runs_in_a_thread_and_applies_on_finish(fresh, tmp_path):
    bpy = fresh
    _, _, _, marks = build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    solve = addon_module("solve")
    job = solve.SolveJob(addon_module("bridge").project_from_scene(bpy.context))
    job.start()
    job.wait(120)
    assert not job.running and job.error is None and job.fraction > 0.5
    assert not bpy.context.scene.epipole.solved  # the worker changed nothing in the scene
    op = Reports()
    assert job.finish(op, bpy.context) == {"FINISHED"}
    assert any(kind == "INFO" and "solved 3/3 photos" in msg for kind, msg in op.reports)
    # Every warning of the solve is reported and kept for the panel.
    stored = [w.name for w in bpy.context.scene.epipole.warnings]
    assert stored and stored == [msg for kind, msg in op.reports if kind == "WARNING"]
    assert max(reprojection_errors(bpy, marks).values()) < MARK_TOL_PX


def test_cancelled_solve_job_leaves_the_scene_unchanged(fresh, tmp_path):
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    before = state(bpy)
    solve = addon_module("solve")
    job = solve.SolveJob(addon_module("bridge").project_from_scene(bpy.context))
    job.cancel()  # Esc: the solver stops at its first check
    job.start()
    job.wait(120)
    op = Reports()
    assert job.finish(op, bpy.context) == {"CANCELLED"}
    assert op.reports == [("WARNING", "solve cancelled; the scene is unchanged")]
    assert state(bpy) == before
