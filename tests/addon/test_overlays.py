"""Clip Editor overlays: the epipolar lines pass through the true corresponding marks, residual
vectors are reprojection minus mark coloured by size; the draw handler is registered and
harmless headless."""

import numpy as np
import pytest
from epipole_helpers import addon_module
from solve_helpers import PHOTOS, build_scene, true_scene

from solver.camera import Camera
from solver.project import load_project
from solver.result import ReconstructionResult
from solver.so3 import rotation_from_vector

LINE_TOL_PX = 0.5


def distance_to_polyline(p, poly):
    a, b = poly[:-1], poly[1:]
    ab = b - a
    s = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + s[:, None] * ab - p, axis=1)))


def test_clip_line_to_rect(dev_addon):
    clip = addon_module("overlays").clip_line_to_rect
    seg = clip((1.0, 0.0, -100.0), 640, 480)  # x = 100
    assert sorted(seg) == [(100.0, 0.0), (100.0, 480.0)]
    seg = np.array(clip((480.0, -640.0, 0.0), 640, 480))  # the diagonal y = 0.75 x
    assert sorted(map(tuple, seg)) == [pytest.approx((0.0, 0.0)), pytest.approx((640.0, 480.0))]
    assert clip((0.0, 1.0, 10.0), 640, 480) is None  # y = -10: misses the image
    assert clip((0.0, 0.0, 1.0), 640, 480) is None  # the line at infinity


def test_epipolar_lines_of_a_solve_pass_through_the_true_marks(fresh, tmp_path):
    bpy = fresh
    _, _, names, marks = build_scene(bpy, tmp_path, photos=PHOTOS[:4])
    overlays = addon_module("overlays")
    scene = bpy.context.scene
    assert overlays.epipolar_overlays(scene, "a.png", "p03") == []  # nothing solved yet
    assert bpy.ops.epipole.solve() == {"FINISHED"}
    worst, others = 0.0, []
    for photo in scene.epipole.photos:
        for point in names[::3]:
            lines = overlays.epipolar_overlays(scene, photo.name, point)
            assert sorted(src for src, _ in lines) == sorted(p.name for p in scene.epipole.photos if p != photo)
            for _, poly in lines:
                # Inside the image (clipped in ideal pixels; the solve's tiny k1 moves the ends by < 0.05 px).
                assert ((poly >= -0.05) & (poly <= np.array([photo.width, photo.height]) + 0.05)).all()
                worst = max(worst, distance_to_polyline(np.array(marks[(photo.name, point)]), poly))
            # Other points' marks are not on those lines (the test can fail).
            other = np.array(marks[(photo.name, names[(names.index(point) + 1) % len(names)])])
            others.extend(distance_to_polyline(other, poly) for _, poly in lines)
    assert worst < LINE_TOL_PX, worst
    assert np.median(others) > 10.0


def _apply_known(bpy, cameras, X):
    bridge = addon_module("bridge")
    doc = ReconstructionResult(load_project(bridge.project_from_scene(bpy.context)), cameras, X).to_json()
    bridge.apply_result(bpy.context, doc)
    return doc


def test_epipolar_curves_with_lens_distortion_pass_through_the_true_marks(fresh, tmp_path):
    bpy = fresh
    photos = PHOTOS[:3]
    cams, X, names = true_scene(photos=photos)
    cams = [Camera(c.K, c.R, c.t, d, c.width, c.height) for c, d in zip(cams, [(-0.2, 0.05), (0.1,), (-0.15,)],
                                                                          strict=True)]
    build_scene(bpy, tmp_path, photos=photos, marks=False)
    bridge = addon_module("bridge")
    ep = bpy.context.scene.epipole
    marks = {}
    for (name, *_), cam in zip(photos, cams, strict=True):
        for point, xy in zip(names, cam.project(X), strict=True):
            bridge.set_mark(ep.photos[name], point, *map(float, xy))
            marks[(name, point)] = xy
    _apply_known(bpy, cams, X)
    overlays = addon_module("overlays")
    worst, bend = 0.0, 0.0
    for name, *_ in photos:
        for point in names:
            for _, poly in overlays.epipolar_overlays(bpy.context.scene, name, point):
                worst = max(worst, distance_to_polyline(marks[(name, point)], poly))
                chord = poly[-1] - poly[0]
                off = np.abs(np.cross(chord, poly - poly[0])) / np.linalg.norm(chord)
                bend = max(bend, off.max())
    assert worst < LINE_TOL_PX, worst
    assert bend > 2.0  # distortion bends the lines: a straight line would not pass the test


def test_residual_vectors_are_reprojection_minus_mark_coloured_by_size(fresh, tmp_path):
    bpy = fresh
    photos = PHOTOS[:3]
    cams, X, names, marks = build_scene(bpy, tmp_path, photos=photos)
    # b.png's camera is turned about the world origin: residuals of 0.3 to 3.4 px, all colours.
    b = cams[1]
    cams[1] = Camera(b.K, rotation_from_vector([0.0, 0.03, 0.0]) @ b.R, b.t, (), b.width, b.height)
    _apply_known(bpy, cams, X)
    overlays = addon_module("overlays")
    scene = bpy.context.scene
    got = overlays.residual_overlays(scene, "b.png")
    assert sorted(p for p, *_ in got) == names
    expected = dict(zip(names, cams[1].project(X), strict=True))
    colours = set()
    for point, mark, reproj, err, colour in got:
        assert np.allclose(mark, marks[("b.png", point)], atol=1e-3)
        assert np.allclose(reproj, expected[point], atol=1e-3)
        assert err == pytest.approx(np.linalg.norm(expected[point] - mark), abs=1e-3)
        assert colour == (overlays.GREEN if err < 1 else overlays.YELLOW if err < 3 else overlays.RED)
        colours.add(colour)
    assert len(colours) == 3
    assert all(err < 1e-3 for *_, err, _ in overlays.residual_overlays(scene, "a.png"))


def test_overlay_segments_in_clip_coordinates_and_switches(fresh, tmp_path):
    bpy = fresh
    build_scene(bpy, tmp_path, photos=PHOTOS[:3])
    bpy.ops.epipole.solve()
    overlays = addon_module("overlays")
    scene = bpy.context.scene
    ep = scene.epipole
    photo = ep.photos["c.png"]
    space = type("Space", (), {"clip": photo.clip})()
    ep.active_point = "p02"
    batches = overlays.overlay_segments(scene, space)
    lines = [uv for kind, _, uv in batches if kind == "epipolar"]
    assert len(lines) == 1 and len(lines[0]) == 2 * 2 * (overlays.EPIPOLAR_SAMPLES - 1)
    tails = np.array([t for kind, _, uv in batches if kind == "residual" for t in uv[0::2]])
    # The tail of each residual vector is its marker, in Blender's own marker coordinates.
    cos = np.array([tuple(tr.markers.find_frame(1).co) for tr in photo.clip.tracking.tracks])
    assert len(tails) == len(cos)
    assert np.abs(tails[:, None, :] - cos[None, :, :]).max(axis=2).min(axis=1).max() < 1e-6
    # Crosses: centred on the reprojections (= the marks here, a noiseless solve), 3 px arms.
    arms = np.array([uv for kind, _, uv in batches if kind == "reprojection"][0]).reshape(-1, 4, 2)
    centres = arms.mean(axis=1)
    assert np.abs(centres[:, None, :] - cos[None, :, :]).max(axis=2).min(axis=1).max() < 1e-4
    assert np.allclose((arms[:, 1, 0] - arms[:, 0, 0]) * photo.width, 2 * overlays.CROSS_PX)
    ep.settings.show_epipolar_lines = False
    kinds = {kind for kind, _, _ in overlays.overlay_segments(scene, space)}
    assert kinds == {"residual", "reprojection"}
    ep.settings.show_residuals = False
    assert overlays.overlay_segments(scene, space) == []
    ep.settings.show_residuals = ep.settings.show_epipolar_lines = True
    ep.settings.show_overlays = False
    assert overlays.overlay_segments(scene, space) == []


def test_draw_handler_registered_and_harmless_headless(bpy, dev_addon):
    overlays = addon_module("overlays")
    assert overlays._handle is not None
    assert overlays.draw_callback() is None  # background mode: returns before any GPU call
    overlays.unregister()
    assert overlays._handle is None
    overlays.register()
    assert overlays._handle is not None
