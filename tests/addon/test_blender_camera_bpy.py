"""The Blender <-> solver camera conversion checked against Blender itself (bpy only, no add-on).

Solver cameras are converted with ``solver.blender_camera``, set up as real Blender cameras, and
points projected by Blender are compared with the solver's projection -- never the conversion
with itself. Blender projects in two independent places, and both are checked:

* ``bpy_extras.object_utils.world_to_camera_view`` (built on ``Camera.view_frame``, the camera
  frame the viewport draws), normalised (u, v) from the bottom-left -> pixels
  ``x = u * W``, ``y = (1 - v) * H``;
* ``Object.calc_matrix_camera`` (the projection matrix of ``BKE_camera_params_*``, as viewport
  and render engines build it),
  NDC in [-1, 1] -> pixels ``x = (1 + ndc_x) W / 2``, ``y = (1 - ndc_y) H / 2``.

Tolerance: Blender holds lens, sensor, shift, pixel aspect and matrices as float32 and
``world_to_camera_view`` computes in float32, so agreement is limited to about 1e-7 of the
pixel coordinates: the measured worst case over these tests is 6e-4 px (bpy 4.5.4 and 5.0.1,
points up to 2300 px from the corner). We test ``TOL_PX = 3e-3`` px, five times that, while
every convention error (a sign, the fit rule, the unit of shift, the pixel aspect) moves points
by pixels or more.
"""

import os
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="epipole-bcam-"))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

bpy = pytest.importorskip("bpy")

from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Euler, Matrix, Vector  # noqa: E402

from solver.blender_camera import (  # noqa: E402
    CAMERA_DATA_KEYS,
    ORTHO_CAMERA_DATA_KEYS,
    RENDER_KEYS,
    affine_from_blender_ortho,
    blender_camera_settings,
    blender_ortho_from_affine,
    camera_from_blender,
)
from solver.camera import Camera, intrinsic_matrix  # noqa: E402
from solver.synthetic import camera_looking_at, look_at  # noqa: E402

TOL_PX = 3e-3


@pytest.fixture
def blender_camera():
    """A fresh camera object linked to the current scene; render settings restored after."""
    scene = bpy.context.scene
    saved = {key: getattr(scene.render, key) for key in RENDER_KEYS}
    data = bpy.data.cameras.new("epipole-test-camera")
    obj = bpy.data.objects.new("epipole-test-camera", data)
    scene.collection.objects.link(obj)
    yield scene, obj
    bpy.data.objects.remove(obj)
    bpy.data.cameras.remove(data)
    for key, value in saved.items():
        setattr(scene.render, key, value)


def apply_settings(scene, obj, settings, data_keys=CAMERA_DATA_KEYS):
    """What "look through photo" does: camera data, render settings, pose."""
    for key in data_keys:
        setattr(obj.data, key, settings[key])
    for key in RENDER_KEYS:
        setattr(scene.render, key, settings[key])
    obj.matrix_world = Matrix(settings["matrix_world"].tolist())
    bpy.context.view_layer.update()


def render_size(scene):
    r = scene.render
    return r.resolution_x * r.resolution_percentage // 100, r.resolution_y * r.resolution_percentage // 100


def blender_pixels_view_frame(scene, obj, X):
    """Pixels (top-left origin, y down) of world points through world_to_camera_view."""
    W, H = render_size(scene)
    uvz = np.array([tuple(world_to_camera_view(scene, obj, Vector(p))) for p in X])
    assert (uvz[:, 2] > 0).all(), "test points must be in front of the camera"
    return np.stack([uvz[:, 0] * W, (1.0 - uvz[:, 1]) * H], axis=1)


def blender_pixels_render(scene, obj, X):
    """Pixels of world points through the render's projection matrix (calc_matrix_camera)."""
    W, H = render_size(scene)
    r = scene.render
    depsgraph = bpy.context.evaluated_depsgraph_get()
    P = np.array(
        obj.calc_matrix_camera(depsgraph, x=W, y=H, scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y)
    )
    V = np.linalg.inv(np.array(obj.matrix_world.normalized()))
    clip = np.hstack([X, np.ones((len(X), 1))]) @ (P @ V).T
    ndc = clip[:, :2] / clip[:, 3:4]
    return np.stack([(1.0 + ndc[:, 0]) * W / 2.0, (1.0 - ndc[:, 1]) * H / 2.0], axis=1)


def points_in_view(camera, n=7, depths=(4.0, 9.0)):
    """World points whose images cover the photo (and a margin beyond), at two depths."""
    u, v = np.meshgrid(np.linspace(-0.2, 1.2, n) * camera.width, np.linspace(-0.2, 1.2, n) * camera.height)
    x = np.stack([u.ravel(), v.ravel()], axis=1)
    xn = camera.normalized_from_pixels(x)
    rays = np.hstack([xn, np.ones((len(xn), 1))])
    Xc = np.vstack([rays * d for d in depths])
    return (Xc - camera.t) @ camera.R  # x_cam = R X + t  ->  X = R^T (x_cam - t)


def assert_blender_matches(scene, obj, X, expected):
    for name, pixels in (
        ("world_to_camera_view", blender_pixels_view_frame(scene, obj, X)),
        ("calc_matrix_camera", blender_pixels_render(scene, obj, X)),
    ):
        err = np.abs(pixels - expected).max()
        assert err < TOL_PX, f"{name}: {err:.3g} px"


# (width, height, fx, fy, cx, cy, sensor_fit): landscape, portrait, square; centred and shifted
# principal points; square pixels and both kinds of non-square pixels, including fy/fx = 0.7 on
# a 1000 x 800 photo, where the pixel aspect makes AUTO fit the height of a landscape photo.
CASES = [
    (1920, 1080, 2666.0, 2666.0, 960.0, 540.0, "AUTO"),
    (1920, 1080, 1500.0, 1500.0, 1003.25, 497.5, "AUTO"),
    (1920, 1080, 1500.0, 1500.0, 1003.25, 497.5, "HORIZONTAL"),
    (1920, 1080, 1500.0, 1500.0, 1003.25, 497.5, "VERTICAL"),
    (1080, 1920, 1700.0, 1700.0, 480.0, 1010.0, "AUTO"),
    (1080, 1920, 1700.0, 1700.0, 480.0, 1010.0, "HORIZONTAL"),
    (1080, 1920, 1700.0, 1700.0, 480.0, 1010.0, "VERTICAL"),
    (1000, 1000, 900.0, 900.0, 530.0, 470.0, "AUTO"),
    (1000, 1000, 900.0, 900.0, 530.0, 470.0, "VERTICAL"),
    (1600, 1200, 1400.0, 2100.0, 820.0, 590.0, "AUTO"),
    (1600, 1200, 1400.0, 2100.0, 820.0, 590.0, "VERTICAL"),
    (1200, 1600, 1400.0, 1120.0, 580.0, 830.0, "AUTO"),
    (1200, 1600, 1400.0, 1120.0, 580.0, 830.0, "HORIZONTAL"),
    (1000, 800, 1000.0, 700.0, 520.0, 390.0, "AUTO"),
    (1000, 800, 1000.0, 700.0, 520.0, 390.0, "HORIZONTAL"),
]


@pytest.mark.parametrize("width, height, fx, fy, cx, cy, sensor_fit", CASES)
def test_solver_camera_shown_by_blender(blender_camera, width, height, fx, fy, cx, cy, sensor_fit):
    scene, obj = blender_camera
    K = intrinsic_matrix(fx, fy, cx, cy)
    camera = camera_looking_at([2.0, -5.0, 1.5], [0.2, 0.1, 0.3], K, width=width, height=height)
    settings = blender_camera_settings(camera, sensor_width=36.0, sensor_fit=sensor_fit)
    assert settings["warnings"] == []
    apply_settings(scene, obj, settings)
    X = points_in_view(camera)
    assert_blender_matches(scene, obj, X, camera.project(X))


def test_skew_dropped_as_warned(blender_camera):
    """Blender shows the camera without skew, and the warning's bound is the real error."""
    scene, obj = blender_camera
    K = intrinsic_matrix(1500.0, 1500.0, 980.0, 520.0, skew=3.0)
    camera = camera_looking_at([2.0, -5.0, 1.5], [0.0, 0.0, 0.0], K, width=1920, height=1080)
    settings = blender_camera_settings(camera)
    assert len(settings["warnings"]) == 1 and "skew" in settings["warnings"][0]
    apply_settings(scene, obj, settings)
    X = points_in_view(camera, n=9, depths=(6.0,))
    no_skew = Camera(
        intrinsic_matrix(1500.0, 1500.0, 980.0, 520.0), camera.R, camera.t, width=1920, height=1080
    )
    assert_blender_matches(scene, obj, X, no_skew.project(X))
    # The error Blender makes is exactly the dropped skew term s * (y - cy) / fy, and the
    # warning gives its largest value over the photo.
    x_true = camera.project(X)
    error = blender_pixels_view_frame(scene, obj, X) - x_true
    np.testing.assert_allclose(error[:, 0], -3.0 * (x_true[:, 1] - 520.0) / 1500.0, atol=TOL_PX)
    np.testing.assert_allclose(error[:, 1], 0.0, atol=TOL_PX)
    bound = 3.0 * 560.0 / 1500.0  # |s| * max(cy, H - cy) / fy
    assert f"{bound:.3g} px" in settings["warnings"][0]


HAND_SET = [
    # lens, sensor w, sensor h, fit, shift x, shift y, res x, res y, percentage, aspect x, aspect y
    (35.0, 23.5, 15.6, "AUTO", 0.1, -0.05, 1600, 1200, 100, 1.0, 1.0),
    (35.0, 23.5, 15.6, "HORIZONTAL", 0.1, -0.05, 1200, 1600, 100, 1.0, 1.0),
    (35.0, 23.5, 15.6, "VERTICAL", 0.1, -0.05, 1600, 1200, 100, 1.0, 1.0),
    (24.0, 36.0, 24.0, "AUTO", -0.2, 0.15, 1200, 1600, 50, 1.0, 1.0),
    (50.0, 36.0, 24.0, "AUTO", 0.05, 0.1, 1920, 1080, 100, 2.0, 1.0),
    (50.0, 36.0, 24.0, "VERTICAL", 0.05, 0.1, 1920, 1080, 100, 1.0, 1.5),
    (85.0, 30.0, 20.0, "AUTO", -0.1, -0.12, 1000, 800, 50, 1.0, 1.4),
]


@pytest.mark.parametrize("lens, sw, sh, fit, sx, sy, rx, ry, pct, pax, pay", HAND_SET)
def test_hand_made_blender_camera_read_back(blender_camera, lens, sw, sh, fit, sx, sy, rx, ry, pct, pax, pay):
    """A camera set up by hand in Blender (Euler rotation, even a scale) -> solver Camera."""
    scene, obj = blender_camera
    cam = obj.data
    cam.lens, cam.sensor_width, cam.sensor_height, cam.sensor_fit = lens, sw, sh, fit
    cam.shift_x, cam.shift_y = sx, sy
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = rx, ry, pct
    r.pixel_aspect_x, r.pixel_aspect_y = pax, pay
    obj.location = (3.0, -4.0, 2.0)
    obj.rotation_euler = Euler((np.radians(70.0), np.radians(5.0), np.radians(30.0)), "XYZ")
    obj.scale = (2.0, 2.0, 2.0)  # cameras ignore scale
    bpy.context.view_layer.update()
    camera = camera_from_blender(
        obj.matrix_world,
        cam.lens,
        cam.sensor_width,
        cam.sensor_height,
        cam.sensor_fit,
        cam.shift_x,
        cam.shift_y,
        r.resolution_x,
        r.resolution_y,
        r.pixel_aspect_x,
        r.pixel_aspect_y,
        resolution_percentage=r.resolution_percentage,
    )
    assert (camera.width, camera.height) == render_size(scene)
    X = points_in_view(camera)
    assert_blender_matches(scene, obj, X, camera.project(X))


@pytest.mark.parametrize(
    "width, height, ax, ay, fit",
    [
        (1920, 1080, 150.0, 150.0, "AUTO"),
        (1080, 1920, 150.0, 150.0, "AUTO"),
        (1200, 900, 100.0, 160.0, "VERTICAL"),
    ],
)
def test_parallel_camera_shown_by_blender(blender_camera, width, height, ax, ay, fit):
    scene, obj = blender_camera
    R = look_at([2.0, -5.0, 3.0], [0.0, 0.0, 0.0])
    A = np.array([[ax, 0.0, 610.0], [0.0, ay, 455.0]]) @ np.vstack(
        [np.hstack([R[:2], [[0.3], [-0.2]]]), [0, 0, 0, 1]]
    )
    settings = blender_ortho_from_affine(A, width, height, sensor_fit=fit, depth=20.0)
    assert settings["warnings"] == []
    apply_settings(scene, obj, settings, ORTHO_CAMERA_DATA_KEYS)
    X = np.random.default_rng(1).uniform(-3, 3, size=(40, 3))
    expected = np.hstack([X, np.ones((40, 1))]) @ A.T
    assert_blender_matches(scene, obj, X, expected)


def test_hand_made_parallel_camera_read_back(blender_camera):
    scene, obj = blender_camera
    cam = obj.data
    cam.type, cam.ortho_scale, cam.sensor_fit, cam.shift_x, cam.shift_y = "ORTHO", 7.5, "AUTO", 0.12, -0.3
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x, r.pixel_aspect_y = (
        900,
        1400,
        100,
        1.0,
        1.25,
    )
    obj.location = (1.0, -8.0, 3.0)
    obj.rotation_euler = Euler((np.radians(80.0), 0.0, np.radians(10.0)), "XYZ")
    bpy.context.view_layer.update()
    A = affine_from_blender_ortho(
        obj.matrix_world,
        cam.ortho_scale,
        cam.sensor_fit,
        cam.shift_x,
        cam.shift_y,
        r.resolution_x,
        r.resolution_y,
        r.pixel_aspect_x,
        r.pixel_aspect_y,
    )
    X = np.random.default_rng(2).uniform(-3, 3, size=(40, 3))
    assert_blender_matches(scene, obj, X, np.hstack([X, np.ones((40, 1))]) @ A.T)
