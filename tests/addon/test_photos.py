"""Importing photos: clips, cameras, background images, EXIF lens, groups, look-through, errors, undo.

Expected projections are computed with the solver's ``Camera`` from intrinsics written in the
test and compared with Blender's own ``world_to_camera_view``; the add-on's conversions are
never compared with themselves.
"""

import numpy as np
import pytest
from epipole_helpers import (
    addon_module,
    blender_pixels,
    census,
    contract_pose_from_blender_matrix,
    jpeg_with_exif,
    tiff_structure,
    write_image,
)

from solver.camera import Camera, intrinsic_matrix

# Blender keeps lens, sensor, shift and matrices as float32: ~1e-7 relative (see
# test_blender_camera_bpy.py); a wrong shift or resolution is off by pixels.
TOL_PX = 3e-3

SIZES = [(640, 480, "JPEG", "a.jpg"), (300, 500, "PNG", "b.png"), (256, 256, "TIFF", "c.tif")]


@pytest.fixture
def three_photos(fresh, tmp_path):
    return [write_image(fresh, tmp_path / name, w, h, fmt) for w, h, fmt, name in SIZES]


def import_photos(bpy, paths):
    import os

    directory = os.path.dirname(paths[0])
    return bpy.ops.epipole.import_photos(directory=directory, files=[{"name": os.path.basename(p)} for p in paths])


def test_import_three_sizes_gives_cameras_with_background_clips(fresh, three_photos):
    bpy = fresh
    assert import_photos(bpy, three_photos) == {"FINISHED"}
    ep = bpy.context.scene.epipole
    assert [p.name for p in ep.photos] == ["a.jpg", "b.png", "c.tif"]
    coll = bpy.data.collections["Epipole"]
    assert bpy.context.scene.collection.children.get("Epipole") is not None
    for photo, (w, h, _, _) in zip(ep.photos, SIZES, strict=True):
        assert (photo.width, photo.height) == (w, h)
        assert tuple(photo.clip.size) == (w, h)
        assert photo.clip.frame_duration == 1
        obj = photo.camera
        assert obj.type == "CAMERA" and obj.name in coll.objects
        assert obj.data.show_background_images
        (bg,) = obj.data.background_images
        assert bg.source == "MOVIE_CLIP" and bg.clip == photo.clip
        # No EXIF: the documented guess, 1.2 x the longer side, in a group per image size.
        group = ep.groups[photo.group]
        assert photo.group == f"unknown {w}x{h}"
        assert group.focal_px == 0.0 and group.focal_source.startswith("guess")
        assert obj.data.lens == pytest.approx(1.2 * 36.0) and obj.data.sensor_width == pytest.approx(36.0)
    assert len(ep.groups) == 3


def test_look_through_each_photo_lines_up_with_its_intrinsics(fresh, three_photos):
    """Resolution, pixel aspect and shift per photo: Blender projects as K does."""
    from mathutils import Euler, Matrix

    bpy = fresh
    import_photos(bpy, three_photos)
    ep = bpy.context.scene.epipole
    rng = np.random.default_rng(3)
    X = rng.uniform(-1.0, 1.0, size=(20, 3))
    for i, photo in enumerate(ep.photos):
        W, H = photo.width, photo.height
        # A principal point off the centre (a solve's result): needs a shift to show.
        fx, cx, cy = 1.1 * max(W, H), 0.43 * W, 0.58 * H
        photo.solved = True
        photo.K = (fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0)
        rotation = Euler((np.radians(88.0), 0.0, np.radians(4.0 * i))).to_matrix().to_4x4()
        pose = Matrix.Translation((0.3 * i, -6.0, 0.5)) @ rotation
        photo.camera.matrix_world = pose
        assert bpy.ops.epipole.look_through_photo(photo=photo.name) == {"FINISHED"}
        scene = bpy.context.scene
        assert scene.camera == photo.camera
        r = scene.render
        assert (r.resolution_x, r.resolution_y, r.resolution_percentage) == (W, H, 100)
        assert (r.pixel_aspect_x, r.pixel_aspect_y) == (1.0, 1.0)
        assert photo.camera.data.shift_x != 0.0 and photo.camera.data.shift_y != 0.0
        R, t = contract_pose_from_blender_matrix(pose)
        expected = Camera(intrinsic_matrix(fx, fx, cx, cy), R, t, width=W, height=H).project(X)
        got = blender_pixels(bpy, photo.camera, X)
        assert np.abs(got - expected).max() < TOL_PX, photo.name


def test_look_through_unsolved_photo_uses_the_guess(fresh, three_photos):
    bpy = fresh
    import_photos(bpy, three_photos)
    photo = bpy.context.scene.epipole.photos["b.png"]
    bpy.ops.epipole.look_through_photo(photo="b.png")
    W, H = 300, 500
    R, t = contract_pose_from_blender_matrix(photo.camera.matrix_world)
    X = np.array([[0.1, 0.2, -3.0], [-0.4, 0.3, -5.0], [0.0, 0.0, -2.0]])
    expected = Camera(intrinsic_matrix(1.2 * H, 1.2 * H, W / 2, H / 2), R, t, width=W, height=H).project(X)
    assert np.abs(blender_pixels(bpy, photo.camera, X) - expected).max() < TOL_PX


def test_exif_from_jpeg_sets_lens_and_groups(fresh, tmp_path):
    bpy = fresh
    exif = tiff_structure(
        [(0x010F, 2, "Canon"), (0x0110, 2, "EOS 5D"), (0x0112, 3, 1)],
        [(0x920A, 5, (35, 1)), (0xA405, 3, 50)],
    )
    paths = []
    for name in ("e1.jpg", "e2.jpg"):
        plain = write_image(bpy, tmp_path / f"plain_{name}", 400, 300, "JPEG")
        path = tmp_path / name
        path.write_bytes(jpeg_with_exif(open(plain, "rb").read(), exif))
        paths.append(str(path))
    info = addon_module("exif").read_exif(paths[0])
    fields = (info.make, info.model, info.orientation, info.focal_mm, info.focal_35mm)
    assert fields == ("Canon", "EOS 5D", 1, 35.0, 50.0)
    import_photos(bpy, paths)
    ep = bpy.context.scene.epipole
    assert len(ep.groups) == 1
    group = ep.groups[0]
    assert group.name == "Canon EOS 5D 50mm 400x300" and {p.group for p in ep.photos} == {group.name}
    # 35 mm equivalent: 50 mm on the 36 mm long side of full frame.
    assert group.focal_px == pytest.approx(50.0 / 36.0 * 400)
    cam = ep.photos[0].camera.data
    assert cam.lens == pytest.approx(50.0) and cam.sensor_width == pytest.approx(36.0)


def test_exif_tiff_big_endian_sensor_from_focal_plane_resolution(fresh, tmp_path):
    """Focal length plus sensor size (no 35 mm value): the sensor comes from the focal plane."""
    exif = tiff_structure(
        [(0x010F, 2, "NIKON CORPORATION"), (0x0110, 2, "D90"), (0x0112, 3, 6)],
        # 4288 px across at 4288 / 23.6 px per mm -> 23.6 mm; unit 4 = mm (EXIF 2.32 extension).
        [(0x920A, 5, (180, 10)), (0xA002, 4, 4288), (0xA003, 4, 2848), (0xA20E, 5, (4288000, 23600)),
         (0xA20F, 5, (2848000, 15700)), (0xA210, 3, 4)],
        endian=">",
    )
    path = tmp_path / "n.tif"
    path.write_bytes(exif)
    info = addon_module("exif").read_exif(str(path))
    assert info.make == "NIKON CORPORATION" and info.model == "D90" and info.orientation == 6
    assert info.focal_mm == pytest.approx(18.0) and info.focal_35mm is None
    assert info.sensor_width_mm == pytest.approx(23.6) and info.sensor_height_mm == pytest.approx(15.7)
    lens, sensor, focal_px, source = addon_module("photos").lens_from_exif(info, 4288, 2848)
    assert (lens, sensor) == (pytest.approx(18.0), pytest.approx(23.6)) and "sensor" in source
    assert focal_px == pytest.approx(18.0 / 23.6 * 4288)


def test_png_has_no_exif_and_damaged_exif_is_ignored(fresh, tmp_path):
    exif = addon_module("exif")
    png = write_image(fresh, tmp_path / "p.png", 20, 10, "PNG")
    assert exif.read_exif(png) is None
    jpg = write_image(fresh, tmp_path / "plain.jpg", 20, 10, "JPEG")
    assert exif.read_exif(jpg) is None  # a JPEG without APP1 Exif
    broken = tmp_path / "broken.jpg"
    good = tiff_structure([(0x010F, 2, "Make")], [(0x920A, 5, (35, 1))])
    broken.write_bytes(jpeg_with_exif(open(jpg, "rb").read(), good[:30]))  # truncated IFD
    info = exif.read_exif(str(broken))
    assert info is None or info.focal_mm is None


def test_numbered_photos_are_not_swallowed_into_a_sequence(fresh, tmp_path):
    """IMG_0001/IMG_0002 open as one sequence in Blender; each photo still is its own file."""
    bpy = fresh
    first = write_image(bpy, tmp_path / "IMG_0001.png", 120, 80)
    second = write_image(bpy, tmp_path / "IMG_0002.png", 60, 90)
    import_photos(bpy, [first, second])
    ep = bpy.context.scene.epipole
    a, b = ep.photos
    assert (a.width, a.height, b.width, b.height) == (120, 80, 60, 90)
    assert a.clip.frame_duration == 2  # Blender's doing: IMG_0002 is frame 2 of the first clip
    assert a.clip.frame_start == 1 and a.clip.frame_offset == 0
    # Frame 1 of each clip is its own photo: look-through goes to frame 1.
    bpy.context.scene.frame_current = 7
    bpy.ops.epipole.look_through_photo(photo=a.name)
    assert bpy.context.scene.frame_current == 1


@pytest.mark.parametrize("case", ["missing", "damaged", "not_an_image", "good_and_missing", "empty"])
def test_bad_input_reports_and_leaves_the_scene_unchanged(fresh, tmp_path, case):
    bpy = fresh
    good = write_image(bpy, tmp_path / "good.png", 64, 48)
    import_photos(bpy, [good])  # the project already has a photo
    damaged = tmp_path / "damaged.jpg"
    damaged.write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    text = tmp_path / "notes.jpg"
    text.write_text("hello")
    other = write_image(bpy, tmp_path / "other.png", 32, 32)
    paths, expected = {
        "missing": ([str(tmp_path / "nowhere.jpg")], "photo 'nowhere.jpg' not found"),
        "damaged": ([str(damaged)], "photo 'damaged.jpg' cannot be read"),
        "not_an_image": ([str(text)], "photo 'notes.jpg' is not a JPEG, PNG or TIFF"),
        "good_and_missing": ([other, str(tmp_path / "nowhere.jpg")], "photo 'nowhere.jpg' not found"),
        "empty": ([], "no photos selected"),
    }[case]
    before = census(bpy)
    with pytest.raises(RuntimeError, match="Error: " + expected):
        if paths:
            import_photos(bpy, paths)
        else:
            bpy.ops.epipole.import_photos(directory=str(tmp_path), files=[])
    assert census(bpy) == before


def test_units_are_never_changed(fresh, three_photos):
    bpy = fresh
    units = bpy.context.scene.unit_settings
    units.system, units.scale_length, units.length_unit = "IMPERIAL", 0.3048, "FEET"
    import_photos(bpy, three_photos)
    bpy.ops.epipole.look_through_photo(photo="a.jpg")
    assert (units.system, units.scale_length, units.length_unit) == ("IMPERIAL", pytest.approx(0.3048), "FEET")


def test_import_works_in_edit_mode(fresh, three_photos):
    bpy = fresh
    mesh = bpy.data.meshes.new("m")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("m", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.context.mode == "EDIT_MESH"
    assert import_photos(bpy, three_photos) == {"FINISHED"}
    assert bpy.ops.epipole.look_through_photo(photo="c.tif") == {"FINISHED"}
    assert bpy.context.mode == "EDIT_MESH" and len(bpy.context.scene.epipole.photos) == 3
    bpy.ops.object.mode_set(mode="OBJECT")


def test_undo_restores_the_scene_before_the_import(fresh, three_photos):
    bpy = fresh
    # Headless (4.5 and 5.0) an operator called from Python pushes no undo step and the first
    # push only starts the stack: push before (twice) and after, as the UI does.
    bpy.ops.ed.undo_push(message="start undo")
    bpy.ops.ed.undo_push(message="before import")
    before = census(bpy)
    import_photos(bpy, three_photos)
    bpy.ops.ed.undo_push(message="after import")
    assert len(bpy.context.scene.epipole.photos) == 3
    bpy.ops.ed.undo()
    assert census(bpy) == before


def test_menu_entry_and_panels_registered(fresh):
    bpy = fresh
    operators = addon_module("operators")
    assert operators.menu_import in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    for name in ("EPIPOLE_PT_main", "EPIPOLE_PT_photos", "EPIPOLE_PT_clip_points", "EPIPOLE_UL_photos"):
        assert hasattr(bpy.types, name), name
    assert bpy.types.EPIPOLE_PT_clip_points.bl_space_type == "CLIP_EDITOR"
    for op in ("import_photos", "look_through_photo", "load_project", "save_project", "rename_point",
               "merge_points", "next_photo", "previous_photo"):
        assert getattr(bpy.types, f"EPIPOLE_OT_{op}").bl_options == {"REGISTER", "UNDO"}


def test_panels_draw_with_a_project(fresh, three_photos):
    """Every panel's draw() runs on a project with photos and points (a recording layout)."""
    from types import SimpleNamespace
    from unittest.mock import MagicMock

    bpy = fresh
    import_photos(bpy, three_photos)
    ep = bpy.context.scene.epipole
    ep.photos[0].clip.tracking.tracks.new(name="corner", frame=1)
    ep.active_point = "corner"
    for panel in ("EPIPOLE_PT_main", "EPIPOLE_PT_photos", "EPIPOLE_PT_project_files", "EPIPOLE_PT_clip_points"):
        layout = MagicMock()
        space = SimpleNamespace(clip=ep.photos[0].clip, type="CLIP_EDITOR")
        context = SimpleNamespace(scene=bpy.context.scene, space_data=space)
        getattr(bpy.types, panel).draw(SimpleNamespace(layout=layout), context)
        assert layout.mock_calls, panel
    labels = [c.kwargs.get("text") for c in layout.mock_calls if c[0].endswith("label")]
    assert "Photo: a.jpg" in labels and "1 photo" in labels


def test_same_name_from_another_folder_reimport_and_regrouping(fresh, three_photos, tmp_path):
    bpy = fresh
    import_photos(bpy, three_photos)
    (tmp_path / "other").mkdir()
    again = write_image(bpy, tmp_path / "other" / "a.jpg", 320, 240, "JPEG")
    import_photos(bpy, [again])  # another a.jpg
    import_photos(bpy, [three_photos[1]])  # b.png once more: skipped with a warning
    ep = bpy.context.scene.epipole
    assert [p.name for p in ep.photos] == ["a.jpg", "b.png", "c.tif", "a_2.jpg"]
    assert (ep.photos["a_2.jpg"].width, ep.photos["a_2.jpg"].height) == (320, 240)
    # Regroup: c.tif joins a group of its own, a copy of its old one.
    old = ep.photos["c.tif"].group
    assert bpy.ops.epipole.new_group(photo="c.tif", name="tripod") == {"FINISHED"}
    assert ep.photos["c.tif"].group == "tripod" and ep.groups["tripod"].focal_mm == ep.groups[old].focal_mm
    with pytest.raises(RuntimeError, match="Error: intrinsics group 'tripod' already exists"):
        bpy.ops.epipole.new_group(photo="b.png", name="tripod")
    ep.photos["b.png"].group = "tripod"  # the artist regroups with the group field
    project = addon_module("bridge").project_from_scene(bpy.context)
    assert [p["camera"] for p in project["photos"]][1:3] == ["tripod", "tripod"]
