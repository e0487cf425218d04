"""Build Panorama in Blender on a synthetic rotating set with known rotations and focal length.

The photos (8 x 160 x 120, focal 120 px, 45 degrees apart, pitch up to 4 degrees, no roll)
are pictures of the analytic pattern on the sphere of ``tests/solver/panorama_scene.py``,
written as 8-bit PNG files with Blender's image API and imported with the import operator;
marks are tracks at the projections (0.2 px noise) of directions shared by neighbours (about
1200 marks: on photos this small, 0.1 degree is 0.2 px, so the rotations need many marks).
"""

import importlib.util
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from epipole_helpers import Reports, addon_module, blender_pixels, census

from solver.blender_camera import solver_rotation_from_blender
from solver.so3 import rotation_angle_deg

_spec = importlib.util.spec_from_file_location(
    "panorama_scene", Path(__file__).resolve().parents[1] / "solver" / "panorama_scene.py")
scene_lib = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scene_lib)

W, H, FOCAL = 160, 120, 120.0
NAMES = [f"ring_{c}.png" for c in "abcdefgh"]  # letters: a trailing number would open a sequence
ROTATION_TOL_DEG = 0.1  # the bound
PANO_W = 512


def true_rotations(seed=1):
    rng = np.random.default_rng(seed)
    yaws = np.arange(len(NAMES)) * 360.0 / len(NAMES) + rng.uniform(-3, 3, len(NAMES))
    return np.stack([scene_lib.rotation_xyz(y, rng.uniform(-4, 4), 0.0) for y in yaws])


def write_png(bpy, path, rgb):
    """An (H, W, 3) float image (top row first) as an 8-bit PNG through Blender."""
    h, w, _ = rgb.shape
    img = bpy.data.images.new("epipole-test-photo", w, h)
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = rgb
    img.pixels.foreach_set(rgba[::-1].ravel())
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)


def build_ring(bpy, folder, *, centers=None, depths_seed=None, noise=0.2, n_directions=1500, gains=None):
    """Write and import the photos, insert the marks; returns the true rotations and the marks
    ``{(photo, point): (x, y)}``."""
    R = true_rotations()
    gains = np.ones(len(NAMES)) if gains is None else gains
    for name, Rj, g in zip(NAMES, R, gains, strict=True):
        write_png(bpy, folder / name, scene_lib.render_photo(Rj, FOCAL, W, H, gain=g))
    assert bpy.ops.epipole.import_photos(directory=str(folder), files=[{"name": n} for n in NAMES]) == {"FINISHED"}
    rng = np.random.default_rng(7)
    d = scene_lib.random_directions(n_directions, rng, max_lat_deg=30.0)
    depths = None if depths_seed is None else np.random.default_rng(depths_seed).uniform(1.0, 3.0, len(d))
    photo, point, xy = scene_lib.marks_for(R, FOCAL, W, H, d, noise=noise, seed=2, centers=centers, depths=depths)
    bridge = addon_module("bridge")
    ep = bpy.context.scene.epipole
    marks = {}
    for j, q, (x, y) in zip(photo, point, xy, strict=True):
        name = f"p{q:04d}"
        bridge.set_mark(ep.photos[NAMES[j]], name, float(x), float(y))
        marks[(NAMES[j], name)] = (float(x), float(y))
    return R, marks


def world_from_true(bpy, R_true):
    """Per photo ``T_j = R_b_j^T R_true_j``: the rotation from the true world to Blender's world
    implied by photo j's Blender camera (all equal for a correct solve)."""
    ep = bpy.context.scene.epipole
    out = []
    for name, Rt in zip(NAMES, R_true, strict=True):
        M = np.array(ep.photos[name].camera.matrix_world)
        assert np.allclose(M[:3, 3], 0.0, atol=1e-9), "the photo cameras must share the centre (origin)"
        out.append(solver_rotation_from_blender(M[:3, :3]).T @ Rt)
    return np.array(out)


def blender_env_directions(width, height):
    """World directions (Z up) of the pixel centres of an equirectangular image (top row first)
    by Blender's environment mapping inverted: ``phi = pi - 2 pi u``, ``theta = pi (1 - v)``
    (Cycles ``equirectangular_range_to_direction`` with range ``(-2 pi, pi, -pi, pi)``)."""
    u = (np.arange(width) + 0.5) / width
    v = 1.0 - (np.arange(height) + 0.5) / height
    phi = np.pi - 2.0 * np.pi * u[None, :]
    theta = np.pi * (1.0 - v[:, None])
    phi, theta = np.broadcast_arrays(phi, theta)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


def image_rgba(image):
    w, h = image.size
    buf = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, image.channels)[::-1]


def psnr(a, b):
    return 10.0 * math.log10(1.0 / float(np.mean((a - b) ** 2)))


def test_build_panorama_cameras_image_and_world(fresh, tmp_path):
    bpy = fresh
    photos_dir = tmp_path / "photos"
    photos_dir.mkdir()
    R_true, marks = build_ring(bpy, photos_dir)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "pano.blend"))
    ep = bpy.context.scene.epipole
    pano = ep.panorama
    pano.projection, pano.width, pano.height, pano.set_world = "EQUIRECTANGULAR", PANO_W, 0, True
    assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
    # residual: 0.2 px noise per coordinate -> about 0.2 sqrt(2) less what the rays absorb
    assert pano.solved and 0.1 < pano.rms < 0.4 and not pano.parallax
    assert pano.focal_px == pytest.approx(FOCAL, rel=0.01)

    # Cameras: one centre, rotations equal to the truth up to one world rotation T.
    T = world_from_true(bpy, R_true)
    spread = max(rotation_angle_deg(T[j], T[0]) for j in range(1, len(T)))
    print(f"rotation error (spread of T): {spread:.4f} degrees")
    assert spread < ROTATION_TOL_DEG, spread
    # ... and T is level: the true up (-y in the contract) is Blender's +Z (no roll in the truth)
    up = T[0] @ np.array([0.0, -1.0, 0.0])
    assert math.degrees(math.acos(min(1.0, up[2]))) < 0.2
    for photo in ep.photos:
        assert photo.camera.data.lens / photo.camera.data.sensor_width * W == pytest.approx(FOCAL, rel=0.01)

    # The image: saved beside the .blend, full sphere.
    image = pano.image
    assert image is not None and image.name == "Epipole Panorama" and tuple(image.size) == (PANO_W, PANO_W // 2)
    assert Path(bpy.path.abspath(image.filepath)) == tmp_path / "epipole_panorama.png"
    assert (tmp_path / "epipole_panorama.png").is_file()
    rgba = image_rgba(image)

    # Blender's mapping: pixel -> Blender direction -> true direction (T^T) -> analytic pattern.
    d_b = blender_env_directions(PANO_W, PANO_W // 2)
    expected = scene_lib.pattern(d_b @ T[0])  # rows: T^T d_b
    covered = rgba[..., 3] > 0.5
    assert covered.mean() > 0.27  # the ring spans latitudes of about +-28 degrees: 0.31 of the rows
    got_psnr = psnr(rgba[..., :3][covered], expected[covered])
    # Reference: the same renderer on the same photos with the *true* cameras (in Blender's
    # world T), quantised to 8 bits like the saved PNG; it carries all the loss of resampling
    # 8-bit 160 x 120 photos and of the 8-bit output (alone ~59 dB). The solved cameras (and
    # the exposure gains, ~1 here) may cost at most 1 dB more (0.1 degree is 0.14 px here).
    pr = addon_module("panorama")
    from solver.panorama_render import equirectangular, render_panorama, sample_bilinear

    photos_px = [addon_module("bridge").read_photo_pixels(ep.photos[n]) for n in NAMES]
    truth = SimpleNamespace(rotations=R_true @ T[0].T, focals=np.full(8, FOCAL),
                            principal_points=np.tile([W / 2, H / 2], (8, 1)), k1=np.zeros(8),
                            sizes=np.tile([W, H], (8, 1)).astype(float), photo_names=NAMES)
    ref, ref_cov = render_panorama(photos_px, truth, equirectangular(PANO_W), frame=pr.PAN_FROM_BLENDER)
    ref = np.round(np.clip(ref, 0, 1) * 255.0) / 255.0  # the saved panorama is an 8-bit PNG too
    ref_psnr = psnr(ref[covered & ref_cov], expected[covered & ref_cov])
    print(f"equirectangular PSNR: solved {got_psnr:.2f} dB, true cameras {ref_psnr:.2f} dB")
    assert ref_psnr > 40.0
    assert got_psnr > ref_psnr - 1.0, (got_psnr, ref_psnr)

    # A mark's ray through its Blender camera lands, by Blender's mapping, where its true
    # direction does, and the panorama there shows the photo's content.
    errs = []
    colour_errs = []
    for (photo_name, _point), (x, y) in list(marks.items())[::7]:
        M = np.array(ep.photos[photo_name].camera.matrix_world)[:3, :3]
        ray = M @ np.array([(x - W / 2) / FOCAL, -(y - H / 2) / FOCAL, -1.0])
        uv = pr.blender_equirectangular_uv(ray)
        col, row = uv[0] * PANO_W, (1.0 - uv[1]) * (PANO_W // 2)
        j = NAMES.index(photo_name)
        xc_true = np.linalg.inv(np.array([[FOCAL, 0, W / 2], [0, FOCAL, H / 2], [0, 0, 1]])) @ [x, y, 1.0]
        d_true = R_true[j].T @ xc_true
        uv_t = pr.blender_equirectangular_uv(T[0] @ d_true)
        du = (uv[0] - uv_t[0] + 0.5) % 1.0 - 0.5
        errs.append(math.hypot(du * PANO_W, (uv[1] - uv_t[1]) * (PANO_W // 2)))
        assert 0 <= col <= PANO_W and 0 <= row <= PANO_W // 2
        seen = sample_bilinear(np.ascontiguousarray(rgba[..., :3]), np.array([col]), np.array([row]))[0]
        colour_errs.append(np.abs(seen - scene_lib.pattern(d_true / np.linalg.norm(d_true))).max())
    print(f"mark colour error: max {max(colour_errs):.4f}")
    assert max(errs) < 0.3, max(errs)  # panorama pixels (1.4 px per degree): < 0.2 degree
    # the pattern changes by up to ~0.05 per panorama pixel (measured max 0.004 with bilinear
    # sampling); a one-pixel misplacement would show as ~0.02-0.05
    assert max(colour_errs) < 0.02, max(colour_errs)

    # World background: Environment Texture (the panorama) -> Background -> World Output.
    world = bpy.context.scene.world
    env = world.node_tree.nodes["Epipole Panorama"]
    assert env.type == "TEX_ENVIRONMENT" and env.image == image and env.projection == "EQUIRECTANGULAR"
    bg = next(link.to_node for link in env.outputs["Color"].links)
    assert bg.type == "BACKGROUND"
    assert any(link.to_node.type == "OUTPUT_WORLD" for link in bg.outputs["Background"].links)

    # Look through each photo: Blender's own projection (world_to_camera_view, lens, sensor,
    # shift, resolution) of the true directions of the marked pixels (through the true
    # cameras, so the marks' noise cancels), taken to Blender's world, lands on the marks up to
    # the solved cameras' error (0.1 degree = 0.2 px here; measured 0.1 px).
    assert hasattr(bpy.types, "EPIPOLE_PT_panorama")  # the sub-panel is registered
    K_inv = np.linalg.inv(np.array([[FOCAL, 0, W / 2], [0, FOCAL, H / 2], [0, 0, 1]]))
    worst = 0.0
    for j, name in enumerate(NAMES):
        assert bpy.ops.epipole.look_through_photo(photo=name) == {"FINISHED"}
        assert bpy.context.scene.camera == ep.photos[name].camera
        keys = [k for k in marks if k[0] == name]
        xy = np.array([marks[k] for k in keys])
        d_true = (np.c_[xy, np.ones(len(xy))] @ K_inv.T) @ R_true[j]  # rows: R^T K^-1 x
        d_true /= np.linalg.norm(d_true, axis=1, keepdims=True)
        got = blender_pixels(bpy, ep.photos[name].camera, 100.0 * d_true @ T[0].T)
        worst = max(worst, float(np.abs(got - xy).max()))
    print(f"Blender projection of true directions vs marks: max {worst:.3f} px")
    assert worst < 0.5, worst


@pytest.mark.parametrize("kind", ["CYLINDRICAL", "PLANAR"])
def test_fitted_projections_unsaved_blend_is_packed_and_subset_used(fresh, tmp_path, kind):
    bpy = fresh
    build_ring(bpy, tmp_path, n_directions=600)
    ep = bpy.context.scene.epipole
    for name in NAMES[:3]:
        ep.photos[name].in_panorama = True
    before = [np.array(ep.photos[n].camera.matrix_world) for n in NAMES[3:]]
    pano = ep.panorama
    pano.projection, pano.width, pano.height, pano.exposure, pano.blend = kind, 256, 0, False, "AVERAGE"
    assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
    image = pano.image
    assert image.packed_file is not None
    w, h = image.size
    # 3 photos about 45 degrees apart, 67 degrees wide: ~157 degrees over 256 px; height fitted
    # (cylindrical: ~56 degrees at ~1.6 px per degree; planar: stretched towards the sides)
    assert w == 256 and 40 < h < 200, (w, h)
    rgba = image_rgba(image)
    assert rgba[..., 3].mean() > (0.6 if kind == "CYLINDRICAL" else 0.3)
    # an explicit height keeps the fitted scale and centre
    pano.height = 100
    assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
    assert tuple(pano.image.size) == (256, 100)
    # photos outside the set keep their cameras
    for n, M in zip(NAMES[3:], before, strict=True):
        assert np.allclose(np.array(ep.photos[n].camera.matrix_world), M)
    assert not any(ep.photos[n].camera.matrix_world.translation.length for n in NAMES[:3])


def test_moved_camera_is_reported_as_not_a_pure_rotation(fresh, tmp_path):
    bpy = fresh
    rng = np.random.default_rng(5)
    centers = rng.normal(scale=0.15, size=(len(NAMES), 3))
    build_ring(bpy, tmp_path, centers=centers, depths_seed=3)
    pano = bpy.context.scene.epipole.panorama
    pano.width = 128
    assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
    assert pano.parallax and pano.rms > 2.0, pano.rms
    assert any("rotation" in w.name or "parallax" in w.name for w in pano.warnings)


def scene_state(bpy):
    ep = bpy.context.scene.epipole
    return {**census(bpy), "images": len(bpy.data.images), "worlds": len(bpy.data.worlds),
            "poses": [np.round(np.array(p.camera.matrix_world), 9).tolist() for p in ep.photos],
            "pano": (ep.panorama.solved, ep.panorama.rms, ep.panorama.image)}


def test_errors_name_the_photo_and_leave_the_scene_unchanged(fresh, tmp_path):
    bpy = fresh
    build_ring(bpy, tmp_path, n_directions=200)
    ep = bpy.context.scene.epipole
    ep.panorama.set_world = True

    ep.photos[NAMES[2]].in_panorama = True  # a set of one photo
    before = scene_state(bpy)
    with pytest.raises(RuntimeError, match=r"at least 2 photos.*ring_c\.png"):
        bpy.ops.epipole.build_panorama()
    assert scene_state(bpy) == before
    ep.photos[NAMES[2]].in_panorama = False

    # Photos a and e do not overlap (180 degrees apart): no shared marks.
    ep.photos[NAMES[0]].in_panorama = ep.photos[NAMES[4]].in_panorama = True
    with pytest.raises(RuntimeError, match=r"ring_e\.png.*share fewer than 4 marks"):
        bpy.ops.epipole.build_panorama()
    assert scene_state(bpy) == before
    ep.photos[NAMES[0]].in_panorama = ep.photos[NAMES[4]].in_panorama = False

    (tmp_path / NAMES[5]).unlink()
    with pytest.raises(RuntimeError, match=r"ring_f\.png.*missing"):
        bpy.ops.epipole.build_panorama()
    assert scene_state(bpy) == before


def test_cycles_render_through_a_photo_camera_of_the_world_panorama_shows_the_photo(fresh, tmp_path):
    """Blender's own mapping, not our reading of it: Cycles renders the World (the panorama as
    environment texture) through a placed photo camera; the render must be the photo.

    Measured 34 dB against the photo and 15 dB against the mirrored photo (a mirrored or turned
    mapping shows another part of the pattern). The threshold 30 dB leaves room for the
    panorama's lower resolution (81 px per radian against the photo's 120, so the render is
    slightly blurred), Cycles' sampling (16 samples, box filter), the sRGB round trip and 8 bits."""
    bpy = fresh
    photos_dir = tmp_path / "photos"
    photos_dir.mkdir()
    build_ring(bpy, photos_dir)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "pano.blend"))
    scene = bpy.context.scene
    pano = scene.epipole.panorama
    pano.width, pano.set_world, pano.exposure = PANO_W, True, False
    assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 16
    scene.cycles.use_denoising = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    scene.render.image_settings.file_format = "PNG"
    for name in (NAMES[0], NAMES[5]):
        assert bpy.ops.epipole.look_through_photo(photo=name) == {"FINISHED"}
        out = tmp_path / f"render_{name}"
        scene.render.filepath = str(out)
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(str(out), check_existing=False)
        got = image_rgba(img)[..., :3]
        bpy.data.images.remove(img)
        photo = addon_module("bridge").read_photo_pixels(scene.epipole.photos[name])
        value = psnr(got, photo)
        mirrored = psnr(got, photo[:, ::-1])
        print(f"Cycles render through {name}: PSNR {value:.2f} dB (mirrored photo: {mirrored:.2f} dB)")
        assert value > 30.0 and mirrored < value - 10.0, (value, mirrored)


def test_build_panorama_is_one_undo_step(fresh, tmp_path):
    from solve_helpers import start_undo

    bpy = fresh
    build_ring(bpy, tmp_path, n_directions=300)
    pano = bpy.context.scene.epipole.panorama
    pano.width, pano.set_world = 128, True
    before = scene_state(bpy)
    start_undo(bpy)
    assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Build Panorama")
    assert bpy.context.scene.epipole.panorama.solved and bpy.data.images.get("Epipole Panorama") is not None
    bpy.ops.ed.undo()
    assert scene_state(bpy) == before
    assert bpy.data.images.get("Epipole Panorama") is None


def test_exposure_compensation_evens_out_photo_gains(fresh, tmp_path):
    """Photos with exposure gains 0.9-1.1: with compensation the panorama is the pattern times
    one overall factor (the gains' prior pulls them to a common level), without it each photo
    keeps its own level. Compared after fitting that one factor."""
    bpy = fresh
    gains = np.array([1.0, 1.1, 0.92, 1.05, 0.9, 1.08, 0.95, 1.02])
    build_ring(bpy, tmp_path, n_directions=600, gains=gains)
    pano = bpy.context.scene.epipole.panorama
    pano.width = 256
    d_b = blender_env_directions(256, 128)
    scores = {}
    for exposure in (False, True):
        pano.exposure = exposure
        assert bpy.ops.epipole.build_panorama() == {"FINISHED"}
        T = world_from_true(bpy, true_rotations())
        rgba = image_rgba(pano.image)
        covered = rgba[..., 3] > 0.5
        got, want = rgba[..., :3][covered], scene_lib.pattern(d_b @ T[0])[covered]
        scale = float(np.sum(got * want) / np.sum(want * want))
        scores[exposure] = psnr(got / scale, want)
    print(f"exposure: PSNR without {scores[False]:.2f} dB, with {scores[True]:.2f} dB")
    # +-10 % gains leave ~31 dB; compensated, only resampling and 8 bits remain (~50 dB)
    assert scores[True] > 45.0 and scores[True] > scores[False] + 10.0, scores


def test_panorama_job_of_the_modal_path_runs_in_a_thread_and_cancels(fresh, tmp_path):
    bpy = fresh
    photos_dir = tmp_path / "photos"
    photos_dir.mkdir()
    build_ring(bpy, photos_dir)
    ep = bpy.context.scene.epipole
    ep.panorama.projection, ep.panorama.width, ep.panorama.height = "EQUIRECTANGULAR", 256, 0
    panorama, jobs = addon_module("panorama"), addon_module("jobs")
    plan = panorama.gather_panorama(bpy.context)
    before = scene_state(bpy)

    def start(cancel_early):
        job = jobs.WorkerJob(lambda progress, cancel: panorama.solve_and_render_panorama(plan, progress, cancel))
        if cancel_early:
            job.cancel()
        job.start()
        job.wait(120)
        return job

    job = start(cancel_early=True)
    op = Reports()
    assert job.failed(op, "panorama") == {"CANCELLED"}
    assert op.reports == [("WARNING", "panorama cancelled; the scene is unchanged")]
    assert scene_state(bpy) == before
    job = start(cancel_early=False)
    assert not job.running and job.error is None and job.fraction > 0.9
    assert scene_state(bpy) == before  # the worker changed nothing
    op = Reports()
    assert panorama.apply_panorama(op, bpy.context, job.result) == {"FINISHED"}
    assert ep.panorama.solved and ep.panorama.image is not None
    assert any(kind == "INFO" and "panorama of" in msg for kind, msg in op.reports)
