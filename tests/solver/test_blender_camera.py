"""Blender <-> solver camera conversion without Blender: hand-computed values and round trips.

Agreement with real Blender cameras is tested in ``tests/addon/test_blender_camera_bpy.py``.
Round trips are exact up to float64 rounding: we test 1e-12 relative to the largest entry.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.blender_camera import (
    CAMERA_DATA_KEYS,
    ORTHO_CAMERA_DATA_KEYS,
    RENDER_KEYS,
    K_from_blender_intrinsics,
    affine_from_blender_ortho,
    blender_camera_settings,
    blender_intrinsics_from_K,
    blender_matrix_world,
    blender_ortho_from_affine,
    blender_pose_from_camera,
    blender_rotation_from_solver,
    camera_from_blender,
    camera_pose_from_blender,
    resolved_sensor_fit,
    solver_rotation_from_blender,
)
from solver.camera import Camera, intrinsic_matrix
from solver.errors import DegenerateInput, InvalidInput, SolverError
from solver.so3 import rotation_from_vector
from solver.synthetic import camera_looking_at, look_at

FITS = ("AUTO", "HORIZONTAL", "VERTICAL")


def K_back(settings):
    """K from the settings dict, through the Blender-side formula only."""
    return K_from_blender_intrinsics(
        *(settings[k] for k in ("lens", "sensor_width", "sensor_height", "sensor_fit", "shift_x", "shift_y")),
        *(settings[k] for k in ("resolution_x", "resolution_y", "pixel_aspect_x", "pixel_aspect_y")),
        resolution_percentage=settings["resolution_percentage"],
    )


def assert_close_rel(a, b, rel=1e-12):
    a, b = np.asarray(a), np.asarray(b)
    assert np.abs(a - b).max() <= rel * max(np.abs(b).max(), 1.0), (a, b)


# --------------------------------------------------------------------------- hand-computed values


def test_known_values_full_frame_50mm():
    # 36 mm sensor, 50 mm lens, 1920 x 1080: fx = 50 / 36 * 1920 = 2666.67 px, centred.
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "AUTO", 0.0, 0.0, 1920, 1080)
    np.testing.assert_allclose(
        K, [[2666.6666666666665, 0, 960], [0, 2666.6666666666665, 540], [0, 0, 1]], rtol=1e-15
    )
    s = blender_intrinsics_from_K(K, 1920, 1080)
    assert s["lens"] == pytest.approx(50.0, rel=1e-15)
    assert (s["shift_x"], s["shift_y"], s["pixel_aspect_x"], s["pixel_aspect_y"]) == (0.0, 0.0, 1.0, 1.0)
    assert s["sensor_height"] == pytest.approx(36.0 * 1080 / 1920)  # the photo's shape, 20.25 mm
    assert (s["resolution_x"], s["resolution_y"], s["resolution_percentage"]) == (1920, 1080, 100)


def test_known_values_fit_rules():
    # AUTO fits the longer side: a portrait photo's height gets the 36 mm.
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "AUTO", 0.0, 0.0, 1080, 1920)
    assert K[0, 0] == K[1, 1] == pytest.approx(50 / 36 * 1920)
    # HORIZONTAL always fits the width, whatever the orientation.
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "HORIZONTAL", 0.0, 0.0, 1080, 1920)
    assert K[0, 0] == pytest.approx(50 / 36 * 1080)
    # VERTICAL fits the height to sensor_height (not sensor_width).
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "VERTICAL", 0.0, 0.0, 1920, 1080)
    assert K[1, 1] == pytest.approx(50 / 24 * 1080)  # 2250 px
    # Square photo: AUTO is horizontal (tie), sensor_width.
    assert resolved_sensor_fit("AUTO", 1000, 1000) == "HORIZONTAL"
    # Pixel aspect counts in AUTO: 1000 x 800 pixels 1 wide and 1.5 tall display as 1000 x 1200.
    assert resolved_sensor_fit("AUTO", 1000, 800, 1.0, 1.5) == "VERTICAL"


def test_known_values_shift():
    # Shift is a fraction of the fitted side, for both axes: 0.1 * 1920 = 192 px.
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "AUTO", 0.1, 0.1, 1920, 1080)
    assert (K[0, 2], K[1, 2]) == pytest.approx((960 - 192, 540 + 192))
    # Fitted vertically, the unit is the height: 0.1 * 1080 = 108 px.
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "VERTICAL", 0.1, -0.1, 1920, 1080)
    assert (K[0, 2], K[1, 2]) == pytest.approx((960 - 108, 540 - 108))


def test_known_values_pixel_aspect_and_percentage():
    # Pixels twice as wide as tall (pixel_aspect_x = 2): fy = 2 fx; shift_y counts in pixel
    # widths, which are two pixel heights.
    K = K_from_blender_intrinsics(50.0, 36.0, 24.0, "HORIZONTAL", 0.0, 0.1, 1920, 1080, 2.0, 1.0)
    fx = 50 / 36 * 1920
    assert (K[0, 0], K[1, 1], K[1, 2]) == pytest.approx((fx, 2 * fx, 540 + 2 * 192))
    # Rendering at 50 % halves every pixel quantity.
    K50 = K_from_blender_intrinsics(50.0, 36.0, 24.0, "AUTO", 0.1, 0.0, 1920, 1080, resolution_percentage=50)
    K100 = K_from_blender_intrinsics(50.0, 36.0, 24.0, "AUTO", 0.1, 0.0, 1920, 1080)
    np.testing.assert_allclose(K50[:2], K100[:2] / 2, rtol=1e-15)


def test_pixel_aspect_from_non_square_pixels():
    s = blender_intrinsics_from_K(intrinsic_matrix(1000.0, 1500.0, 500.0, 400.0), 1000, 800)
    assert (s["pixel_aspect_x"], s["pixel_aspect_y"]) == pytest.approx((1.5, 1.0))
    s = blender_intrinsics_from_K(intrinsic_matrix(1000.0, 800.0, 500.0, 400.0), 1000, 800)
    assert (s["pixel_aspect_x"], s["pixel_aspect_y"]) == pytest.approx((1.0, 1.25))
    assert s["warnings"] == []


def test_identity_blender_rotation_is_a_camera_looking_down():
    # A Blender camera with no rotation looks down world -Z with +Y up: in the solver
    # convention its rows (x right, y down, z forward) are X, -Y, -Z.
    R = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_array_equal(blender_rotation_from_solver(R), np.eye(3))
    np.testing.assert_array_equal(solver_rotation_from_blender(np.eye(3)), R)


def test_blender_axes_of_a_camera_looking_at_a_target():
    center, target = np.array([4.0, -3.0, 2.0]), np.array([0.5, 0.2, 0.1])
    cam = camera_looking_at(center, target, intrinsic_matrix(1000.0, cx=500, cy=400), width=1000, height=800)
    location, M = blender_pose_from_camera(cam)
    np.testing.assert_allclose(location, center, atol=1e-12)
    forward = (target - center) / np.linalg.norm(target - center)
    np.testing.assert_allclose(-M[:, 2], forward, atol=1e-12)  # Blender looks along local -Z
    up = np.cross(M[:, 0], -M[:, 2])  # right x forward = up, for a right-handed camera
    np.testing.assert_allclose(M[:, 1], up, atol=1e-12)
    assert M[2, 1] > 0  # the camera is upright: its +Y has a positive world-Z component


# --------------------------------------------------------------------------- round trips


SHAPES = [(1920, 1080), (1080, 1920), (1000, 1000), (1000, 800)]
PIXEL_RATIOS = [1.0, 1.5, 0.7]  # fy / fx


@pytest.mark.parametrize("width, height", SHAPES)
@pytest.mark.parametrize("sensor_fit", FITS)
@pytest.mark.parametrize("ratio", PIXEL_RATIOS)
def test_K_round_trip(width, height, sensor_fit, ratio):
    for cx, cy in [(width / 2, height / 2), (0.43 * width, 0.58 * height), (-30.0, 1.4 * height)]:
        K = intrinsic_matrix(1234.5, 1234.5 * ratio, cx, cy)
        s = blender_intrinsics_from_K(K, width, height, 23.5, sensor_fit)
        assert s["warnings"] == []
        assert_close_rel(K_back(s), K)


@pytest.mark.parametrize("sensor_fit", FITS)
def test_blender_round_trip(sensor_fit):
    # Blender -> K -> Blender gives back lens and shift (the sensor as given).
    K = K_from_blender_intrinsics(35.0, 23.5, 15.6, sensor_fit, 0.12, -0.07, 1600, 1200, 1.0, 1.25)
    s = blender_intrinsics_from_K(K, 1600, 1200, 23.5, sensor_fit, sensor_height=15.6)
    for key, value in dict(
        lens=35.0, shift_x=0.12, shift_y=-0.07, pixel_aspect_x=1.0, pixel_aspect_y=1.25
    ).items():
        assert s[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key


def test_lens_does_not_depend_on_fit_with_default_sensor_height():
    K = intrinsic_matrix(1500.0, 1800.0, 700.0, 420.0)
    lenses = [
        blender_intrinsics_from_K(K, 1280, 800, 36.0, fit)["lens"] for fit in ("HORIZONTAL", "VERTICAL")
    ]
    assert lenses[0] == pytest.approx(lenses[1], rel=1e-14)


@settings(max_examples=60, deadline=None)
@given(
    width=st.integers(4, 8000),
    height=st.integers(4, 8000),
    fx_over_w=st.floats(0.3, 5.0),
    ratio=st.floats(0.2, 5.0),
    cx_frac=st.floats(-0.5, 1.5),
    cy_frac=st.floats(-0.5, 1.5),
    sensor_fit=st.sampled_from(FITS),
    sensor_width=st.floats(1.0, 100.0),
)
def test_K_round_trip_property(width, height, fx_over_w, ratio, cx_frac, cy_frac, sensor_fit, sensor_width):
    fx = fx_over_w * max(width, height)
    K = intrinsic_matrix(fx, fx * ratio, cx_frac * width, cy_frac * height)
    try:
        s = blender_intrinsics_from_K(K, width, height, sensor_width, sensor_fit)
    except InvalidInput as exc:  # only Blender's limits may refuse (lens or sensor under 1 mm)
        assert "minimum" in str(exc)
        return
    assert_close_rel(K_back(s), K)


@settings(max_examples=40, deadline=None)
@given(
    rvec=st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3),
    t=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
)
def test_pose_round_trip_property(rvec, t):
    R, t = rotation_from_vector(np.array(rvec)), np.array(t)
    location, M = blender_pose_from_camera((R, t))
    for pose in ((location, M), blender_matrix_world(location, M)):
        R2, t2 = camera_pose_from_blender(pose)
        np.testing.assert_allclose(R2, R, atol=1e-12)
        np.testing.assert_allclose(t2, t, atol=1e-12 * max(1.0, np.abs(t).max()))
    np.testing.assert_allclose(solver_rotation_from_blender(blender_rotation_from_solver(R)), R, atol=1e-15)


def test_matrix_world_scale_is_ignored_like_blender():
    R = rotation_from_vector([0.3, -1.1, 0.4])
    location, M = blender_pose_from_camera((R, np.array([1.0, 2.0, 3.0])))
    scaled = blender_matrix_world(location, M @ np.diag([2.0, 0.5, 3.0]))
    R2, t2 = camera_pose_from_blender(scaled)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, [1.0, 2.0, 3.0], atol=1e-12)


def test_float32_matrix_world_gives_a_rotation():
    R = rotation_from_vector([0.3, -1.1, 0.4])
    mw = blender_matrix_world(*blender_pose_from_camera((R, np.array([10.0, -2.0, 3.0])))).astype(np.float32)
    R2, t2 = camera_pose_from_blender(mw)
    np.testing.assert_allclose(R2 @ R2.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R2, R, atol=1e-6)


def test_whole_camera_round_trip():
    K = intrinsic_matrix(2100.0, 2300.0, 1900.0, 1600.0)
    cam = camera_looking_at([5.0, -4.0, 2.0], [0.0, 0.0, 0.5], K, width=4000, height=3000)
    s = blender_camera_settings(cam, sensor_width=23.5, sensor_fit="VERTICAL")
    assert set(CAMERA_DATA_KEYS + RENDER_KEYS) <= set(s)
    back = camera_from_blender(
        s["matrix_world"],
        *(s[k] for k in CAMERA_DATA_KEYS[1:]),
        *(s[k] for k in RENDER_KEYS[:2]),
        s["pixel_aspect_x"],
        s["pixel_aspect_y"],
    )
    assert (back.width, back.height) == (4000, 3000)
    X = np.random.default_rng(0).uniform(-1, 1, size=(20, 3))
    np.testing.assert_allclose(back.project(X), cam.project(X), atol=1e-9)


# --------------------------------------------------------------------------- what Blender cannot show


def test_skew_is_dropped_with_a_warning_giving_the_error():
    K = intrinsic_matrix(1500.0, 1500.0, 980.0, 520.0, skew=3.0)
    s = blender_intrinsics_from_K(K, 1920, 1080)
    assert len(s["warnings"]) == 1 and "skew" in s["warnings"][0]
    assert_close_rel(K_back(s), intrinsic_matrix(1500.0, 1500.0, 980.0, 520.0))
    # Largest change over the photo, between the skewed and the skew-free K: at y = H.
    corners = np.array([[0, 0], [1920, 0], [0, 1080], [1920, 1080]], dtype=float)
    rays = np.linalg.solve(
        intrinsic_matrix(1500.0, 1500.0, 980.0, 520.0), np.hstack([corners, np.ones((4, 1))]).T
    )
    moved = np.abs((K @ rays)[0] - corners[:, 0]).max()
    assert f"{moved:.3g} px" in s["warnings"][0]


def test_distortion_is_reported():
    cam = camera_looking_at(
        [5.0, -4.0, 2.0],
        [0, 0, 0],
        intrinsic_matrix(1000.0, cx=500, cy=400),
        dist=(-0.1, 0.02),
        width=1000,
        height=800,
    )
    warnings = blender_camera_settings(cam)["warnings"]
    assert len(warnings) == 1 and "distortion" in warnings[0]


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(1000.0), 640, 480, 36, "DIAGONAL"), "sensor_fit"),
        (
            lambda: blender_intrinsics_from_K([[1000, 0, 320], [5, 1000, 240], [0, 0, 1]], 640, 480),
            "upper triangular",
        ),
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(-1000.0, 1000.0), 640, 480), "positive"),
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(1000.0), 640.5, 480), "whole number"),
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(1000.0), 2, 480), "resolution range"),
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(1000.0, 300000.0), 640, 480), "pixel aspect"),
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(10.0), 6400, 4800), "minimum"),
        (lambda: blender_intrinsics_from_K(intrinsic_matrix(np.nan), 640, 480), "NaN"),
        (lambda: K_from_blender_intrinsics(0.0, 36, 24, "AUTO", 0, 0, 640, 480), "lens"),
        (lambda: K_from_blender_intrinsics(50, 36, 24, "AUTO", np.inf, 0, 640, 480), "shift_x"),
        (lambda: blender_rotation_from_solver(np.diag([1.0, 1.0, -1.0])), "not a rotation"),
        (lambda: blender_pose_from_camera("camera"), "pair"),
        (lambda: camera_pose_from_blender(np.diag([1.0, 1.0, -1.0, 1.0])), "not a rotation"),  # mirrored
        (lambda: camera_pose_from_blender(np.vstack([np.eye(4)[:3], [1, 0, 0, 1]])), "last row"),
        (
            lambda: camera_pose_from_blender([[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
            "not a rotation",
        ),
        (lambda: blender_camera_settings(Camera(np.eye(3), np.eye(3), np.zeros(3))), "width and height"),
    ],
)
def test_bad_input_raises_solver_error(call, message):
    with pytest.raises(SolverError, match=message):
        call()


@pytest.mark.parametrize(
    "A, message", [(np.zeros((2, 4)), "rank"), ([[1, 0, 0, 0], [2, 0, 0, 0]], "parallel")]
)
def test_rank_deficient_parallel_camera_is_degenerate(A, message):
    with pytest.raises(DegenerateInput, match=message):
        blender_ortho_from_affine(A, 640, 480)


# --------------------------------------------------------------------------- parallel cameras


def affine_camera(ax, ay, R, txy, c, skew=0.0):
    return np.array([[ax, skew, c[0]], [0.0, ay, c[1]]]) @ np.vstack(
        [np.hstack([R[:2], np.reshape(txy, (2, 1))]), [0, 0, 0, 1]]
    )


def test_ortho_known_values():
    # ortho_scale 6 across the 1920 px width: 320 px per world unit; a camera with no rotation
    # looking down -Z: image x = 320 X + 960, y = -320 Y + 540.
    A = affine_from_blender_ortho(np.eye(4), 6.0, "AUTO", 0.0, 0.0, 1920, 1080)
    np.testing.assert_allclose(A, [[320, 0, 0, 960], [0, -320, 0, 540]], atol=1e-12)
    s = blender_ortho_from_affine(A, 1920, 1080, depth=5.0)
    assert s["ortho_scale"] == pytest.approx(6.0, rel=1e-14)
    np.testing.assert_allclose(s["rotation"], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(s["location"], [0.0, 0.0, 5.0], atol=1e-12)  # the origin is 5 in front
    assert s["warnings"] == []


@pytest.mark.parametrize("width, height", SHAPES)
@pytest.mark.parametrize("sensor_fit", FITS)
@pytest.mark.parametrize("ratio", PIXEL_RATIOS)
def test_ortho_round_trip(width, height, sensor_fit, ratio):
    R = look_at([3.0, -5.0, 2.0], [0.0, 0.0, 0.0])
    A = affine_camera(140.0, 140.0 * ratio, R, [0.4, -0.7], [0.45 * width, 0.55 * height])
    s = blender_ortho_from_affine(A, width, height, sensor_fit, depth=12.0)
    assert s["warnings"] == [] and set(ORTHO_CAMERA_DATA_KEYS + RENDER_KEYS) <= set(s)
    back = affine_from_blender_ortho(
        s["matrix_world"],
        *(s[k] for k in ORTHO_CAMERA_DATA_KEYS[1:]),
        *(s[k] for k in RENDER_KEYS[:2]),
        s["pixel_aspect_x"],
        s["pixel_aspect_y"],
    )
    assert_close_rel(back, A)
    R2, t2 = camera_pose_from_blender(s["matrix_world"])
    assert t2[2] == pytest.approx(12.0)


def test_ortho_skew_is_dropped_with_a_warning():
    R = look_at([3.0, -5.0, 2.0], [0.0, 0.0, 0.0])
    A = affine_camera(140.0, 140.0, R, [0.4, -0.7], [640, 480], skew=7.0)
    s = blender_ortho_from_affine(A, 1280, 960)
    assert len(s["warnings"]) == 1 and "skew" in s["warnings"][0]
    back = affine_from_blender_ortho(s["matrix_world"], s["ortho_scale"], "AUTO", 0.0, 0.0, 1280, 960)
    X = np.random.default_rng(3).uniform(-2, 2, size=(30, 3))
    Xh = np.hstack([X, np.ones((30, 1))])
    x_true, x_shown = Xh @ A.T, Xh @ back.T
    np.testing.assert_allclose(x_shown[:, 1], x_true[:, 1], atol=1e-9)
    # The difference is the dropped skew term s * (y - cy) / ay.
    np.testing.assert_allclose(x_true[:, 0] - x_shown[:, 0], 7.0 * (x_true[:, 1] - 480) / 140.0, atol=1e-9)
    assert f"{7.0 * 480 / 140.0:.3g} px" in s["warnings"][0]
