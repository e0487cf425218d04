"""Blender <-> solver cameras: pose, intrinsics (lens, sensor, fit, shift, pixel aspect), ortho.

The one place where the contract's camera conventions meet Blender's (contract,
"Conventions": "The conversion lives in one place and is tested both ways"). Pure NumPy: the
add-on copies the returned values onto ``bpy`` data; nothing here imports Blender.

Solver side (contract): ``x_cam = R @ X + t``, camera looking along +z with x right and y down,
centre ``C = -R.T @ t`` (notes 1.9, eq. 53-54); pixels from the top-left *corner* of the image,
y down, ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (notes 1.7, eq. 28 with ``fx = sigma_x f``,
``fy = sigma_y f``, ``s = gamma``, ``(cx, cy) = (x0, y0)``).

Blender side, as read from Blender's ``BKE_camera_params_compute_viewplane`` and
``BKE_camera_view_frame_ex`` and checked on the bpy 4.5.4 and 5.0.1 wheels through both
``bpy_extras.object_utils.world_to_camera_view`` (built on ``Camera.view_frame``, the camera
frame the viewport draws) and ``Object.calc_matrix_camera`` (the projection matrix of
``BKE_camera_params_compute_viewplane``, which the viewport and render engines build), see
``tests/addon/test_blender_camera_bpy.py``:

* A camera object looks along its local -Z with +Y up and +X right; its world-from-camera
  rotation is ``R.T @ diag(1, -1, -1)`` and its location is ``C``. Object scale is ignored
  (Blender normalises ``matrix_world`` for cameras).
* Let ``W x H`` be the render size in pixels (``resolution_x/y * resolution_percentage / 100``,
  rounded down) and ``ycor = pixel_aspect_y / pixel_aspect_x``; a pixel is displayed
  ``pixel_aspect_x`` wide and ``pixel_aspect_y`` tall. Measured in pixel widths, the frame is
  ``W`` wide and ``ycor * H`` tall.
* **Sensor fit** picks the *fitted dimension*: ``HORIZONTAL`` -> the width, ``VERTICAL`` -> the
  height, ``AUTO`` -> the width if ``W * pixel_aspect_x >= H * pixel_aspect_y`` (the longer
  side *as displayed*), else the height. Its length in pixel widths is
  ``fit = W`` (width) or ``fit = ycor * H`` (height).
* The **sensor size** spanned by the fitted dimension is ``sensor_height`` if
  ``sensor_fit == 'VERTICAL'``, else ``sensor_width`` (also for ``AUTO`` fitted vertically,
  so with ``AUTO`` the "sensor width" is the size of the longer side).
* Then ``fx = lens * fit / sensor`` and ``fy = fx / ycor = fx * pixel_aspect_x / pixel_aspect_y``.
* **Shift** is a fraction of the fitted dimension, the same length for both axes:
  ``shift_x`` moves the frame right by ``shift_x * fit`` pixel widths and ``shift_y`` moves it
  up by ``shift_y * fit`` pixel widths (``shift_y * fit / ycor`` pixel heights). Hence
  ``cx = W / 2 - shift_x * fit`` and ``cy = H / 2 + shift_y * fit / ycor``. With square pixels
  the unit is ``W`` (horizontal fit) or ``H`` (vertical fit); with ``AUTO``, ``max(W, H)``.
* Orthographic cameras: ``ortho_scale`` is the world-unit length of the fitted dimension
  (sensor sizes play no part); shift is a fraction of it exactly as above.

Blender cannot show skew or lens distortion: the conversions drop them and say so in
``warnings``. Blender stores lens, sensor, shift, pixel aspect and ``matrix_world`` as 32-bit
floats, so values read back from Blender agree with these to about 1e-7 relative (a few
1e-4 px on a 4000 px photo), not to float64 precision.
"""

import numpy as np

from .camera import Camera
from .errors import DegenerateInput, InvalidInput
from .linalg import nearest_rotation
from .validation import as_matrix

# Blender's camera frame (-Z forward, +Y up) from the solver's (+z forward, y down).
_FLIP_YZ = np.diag([1.0, -1.0, -1.0])

SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")

# Keys of the returned settings, grouped by the Blender datablock they belong to.
CAMERA_DATA_KEYS = ("type", "lens", "sensor_width", "sensor_height", "sensor_fit", "shift_x", "shift_y")
ORTHO_CAMERA_DATA_KEYS = ("type", "ortho_scale", "sensor_fit", "shift_x", "shift_y")
RENDER_KEYS = ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x", "pixel_aspect_y")

# Hard limits of the Blender properties (bpy 4.5 and 5.0): values outside are clamped silently.
_MIN_LENS_MM = 1.0
_MIN_SENSOR_MM = 1.0
_RESOLUTION_RANGE = (4, 65536)
_MAX_PIXEL_ASPECT = 200.0

_NEGLIGIBLE_PX = 1e-6  # a skew moving no pixel by more than this is rounding noise, not worth a warning
_ROTATION_TOL = 1e-6  # solver rotations are float64
_BLENDER_ROTATION_TOL = 1e-4  # Blender's matrix_world is float32


# --------------------------------------------------------------------------- pose


def _check_rotation(R, name, func, tol):
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > tol or np.linalg.det(R) <= 0:
        raise InvalidInput(
            f"{func}: {name} is not a rotation (|R R^T - I| = {err:.2g}, det = {np.linalg.det(R):.6g}); "
            "pass an orthonormal matrix with determinant +1"
        )


def blender_rotation_from_solver(R):
    """Blender world-from-camera rotation ``(3, 3)`` of a solver camera with rotation ``R``.

    ``R`` maps world to solver camera coordinates (contract; notes 1.9, eq. 53). The Blender
    camera's local axes are the solver's x, -y, -z (contract: ``R.T @ diag(1, -1, -1)``).
    """
    func = "blender_rotation_from_solver"
    R = as_matrix(R, (3, 3), "R", func=func)
    _check_rotation(R, "R", func, _ROTATION_TOL)
    return R.T @ _FLIP_YZ


def solver_rotation_from_blender(M):
    """Solver rotation ``R`` (world -> camera) from a Blender world-from-camera rotation ``M``.

    Inverse of :func:`blender_rotation_from_solver`: ``R = diag(1, -1, -1) @ M.T``.
    """
    func = "solver_rotation_from_blender"
    M = as_matrix(M, (3, 3), "M", func=func)
    _check_rotation(M, "M", func, _ROTATION_TOL)
    return _FLIP_YZ @ M.T


def _pose_of(camera, func):
    if isinstance(camera, Camera):
        return camera.R, camera.t
    try:
        R, t = camera
    except (TypeError, ValueError) as exc:
        raise InvalidInput(
            f"{func}: camera must be a Camera or a pair (R, t), got {type(camera).__name__}"
        ) from exc
    return as_matrix(R, (3, 3), "R", func=func), as_matrix(np.ravel(t), (3,), "t", func=func)


def blender_pose_from_camera(camera):
    """``(location (3,), rotation (3, 3))`` of the Blender camera object for a solver camera.

    ``camera`` is a :class:`~solver.camera.Camera` or a pair ``(R, t)``. ``location`` is the
    centre ``C = -R.T @ t`` (notes 1.9: ``X_0`` of eq. 53), ``rotation`` the Blender
    world-from-camera rotation (:func:`blender_rotation_from_solver`).
    """
    func = "blender_pose_from_camera"
    R, t = _pose_of(camera, func)
    _check_rotation(R, "R", func, _ROTATION_TOL)
    return -R.T @ t, R.T @ _FLIP_YZ


def blender_matrix_world(location, rotation):
    """The 4 x 4 ``matrix_world`` (unit scale) of an object at ``location`` with ``rotation``."""
    func = "blender_matrix_world"
    M = np.eye(4)
    M[:3, :3] = as_matrix(rotation, (3, 3), "rotation", func=func)
    M[:3, 3] = as_matrix(np.ravel(location), (3,), "location", func=func)
    return M


def camera_pose_from_blender(pose):
    """Solver pose ``(R, t)`` of a Blender camera object.

    ``pose`` is the object's ``matrix_world`` (4 x 4, anything NumPy can read, e.g. a
    ``mathutils.Matrix``) or a pair ``(location (3,), rotation (3, 3))``. As Blender does for
    cameras, the object's scale is divided out of the columns; a sheared or mirrored (negative
    scale) matrix raises :class:`InvalidInput`. Float32 noise is removed by projecting onto
    the nearest rotation. Then ``R = diag(1, -1, -1) @ M.T`` and ``t = -R @ location``.
    """
    func = "camera_pose_from_blender"
    try:
        arr = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is not None and arr.shape == (4, 4):
        arr = as_matrix(arr, (4, 4), "matrix_world", func=func)
        if np.abs(arr[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
            raise InvalidInput(f"{func}: matrix_world's last row must be (0, 0, 0, 1), got {arr[3].tolist()}")
        location, M = arr[:3, 3], arr[:3, :3]
    else:
        try:
            location, M = pose
        except (TypeError, ValueError) as exc:
            raise InvalidInput(
                f"{func}: pass a 4 x 4 matrix_world or a pair (location, rotation), got {type(pose).__name__}"
            ) from exc
        location = as_matrix(np.ravel(location), (3,), "location", func=func)
        M = as_matrix(M, (3, 3), "rotation", func=func)
    scale = np.linalg.norm(M, axis=0)
    if scale.min() <= 1e-12 * max(scale.max(), 1e-300):
        raise InvalidInput(
            f"{func}: the camera object has zero scale {scale.tolist()}; give it a non-zero scale"
        )
    M = M / scale
    _check_rotation(M, "the rotation part of matrix_world (scale removed)", func, _BLENDER_ROTATION_TOL)
    R = _FLIP_YZ @ nearest_rotation(M).T
    return R, -R @ location


# --------------------------------------------------------------------------- intrinsics


def _number(value, name, func, *, positive=False, unit=""):
    """``value`` as a finite float (positive if asked), else :class:`InvalidInput` naming it."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = np.nan
    if not np.isfinite(number) or (positive and number <= 0):
        kind = "a positive number" if positive else "a finite number"
        raise InvalidInput(f"{func}: {name} must be {kind}{unit}, got {value!r}")
    return number


def _check_fit(sensor_fit, func):
    if sensor_fit not in SENSOR_FITS:
        raise InvalidInput(f"{func}: sensor_fit must be one of {SENSOR_FITS}, got {sensor_fit!r}")


def _check_resolution(width, height, func, names=("width", "height")):
    sizes = []
    for name, value in zip(names, (width, height), strict=True):
        if isinstance(value, bool) or not _number(value, name, func).is_integer():
            raise InvalidInput(f"{func}: {name} must be a whole number of pixels, got {value!r}")
        value = int(value)
        if not _RESOLUTION_RANGE[0] <= value <= _RESOLUTION_RANGE[1]:
            raise InvalidInput(
                f"{func}: {name} = {value} px is outside Blender's resolution range "
                f"{_RESOLUTION_RANGE[0]}..{_RESOLUTION_RANGE[1]}"
            )
        sizes.append(value)
    return sizes


def resolved_sensor_fit(sensor_fit, width, height, pixel_aspect_x=1.0, pixel_aspect_y=1.0):
    """``'HORIZONTAL'`` or ``'VERTICAL'``: the dimension Blender fits the sensor (and shift) to.

    ``AUTO`` picks the longer side as displayed, ``width * pixel_aspect_x`` against
    ``height * pixel_aspect_y``, horizontal on a tie (Blender's ``BKE_camera_sensor_fit``).
    """
    _check_fit(sensor_fit, "resolved_sensor_fit")
    if sensor_fit != "AUTO":
        return sensor_fit
    return "HORIZONTAL" if width * pixel_aspect_x >= height * pixel_aspect_y else "VERTICAL"


def _fitted_length(fit, width, height, ycor):
    """Length of the fitted dimension in pixel widths (the unit of shift, ``fit`` above)."""
    return float(width) if fit == "HORIZONTAL" else ycor * height


def _render_size(resolution_x, resolution_y, resolution_percentage, func):
    W, H = _check_resolution(resolution_x, resolution_y, func, ("resolution_x", "resolution_y"))
    pct = _number(resolution_percentage, "resolution_percentage", func)
    if pct < 1 or not pct.is_integer():
        raise InvalidInput(
            f"{func}: resolution_percentage must be a whole number >= 1, got {resolution_percentage!r}"
        )
    # Blender's BKE_render_resolution: integer arithmetic, rounded down.
    return (W * int(pct)) // 100, (H * int(pct)) // 100


def _check_pixel_aspect(pixel_aspect_x, pixel_aspect_y, func):
    return (
        _number(pixel_aspect_x, "pixel_aspect_x", func, positive=True),
        _number(pixel_aspect_y, "pixel_aspect_y", func, positive=True),
    )


def K_from_blender_intrinsics(
    lens,
    sensor_width,
    sensor_height,
    sensor_fit,
    shift_x,
    shift_y,
    resolution_x,
    resolution_y,
    pixel_aspect_x=1.0,
    pixel_aspect_y=1.0,
    *,
    resolution_percentage=100,
):
    """Solver ``K (3, 3)`` (notes 1.7, eq. 28; pixels from the top-left corner, y down) of a
    Blender perspective camera rendered at ``resolution_x x resolution_y`` (times
    ``resolution_percentage / 100``, as Blender renders it) with the given pixel aspect.

    ``fx = lens * fit / sensor``, ``fy = fx * pixel_aspect_x / pixel_aspect_y``,
    ``cx = W / 2 - shift_x * fit``, ``cy = H / 2 + shift_y * fit * pixel_aspect_x / pixel_aspect_y``,
    skew 0; ``fit`` and ``sensor`` as in the module docstring.
    """
    func = "K_from_blender_intrinsics"
    _check_fit(sensor_fit, func)
    W, H = _render_size(resolution_x, resolution_y, resolution_percentage, func)
    pax, pay = _check_pixel_aspect(pixel_aspect_x, pixel_aspect_y, func)
    mm = " of millimetres"
    lens = _number(lens, "lens", func, positive=True, unit=mm)
    sensor_width = _number(sensor_width, "sensor_width", func, positive=True, unit=mm)
    sensor_height = _number(sensor_height, "sensor_height", func, positive=True, unit=mm)
    shift_x = _number(shift_x, "shift_x", func)
    shift_y = _number(shift_y, "shift_y", func)
    ycor = pay / pax
    fit = _fitted_length(resolved_sensor_fit(sensor_fit, W, H, pax, pay), W, H, ycor)
    sensor = sensor_height if sensor_fit == "VERTICAL" else sensor_width
    fx = lens * fit / sensor
    return np.array(
        [
            [fx, 0.0, W / 2.0 - shift_x * fit],
            [0.0, fx / ycor, H / 2.0 + shift_y * fit / ycor],
            [0.0, 0.0, 1.0],
        ]
    )


def _checked_K(K, func):
    K = as_matrix(K, (3, 3), "K", func=func)
    if abs(K[1, 0]) + abs(K[2, 0]) + abs(K[2, 1]) > 1e-12 * abs(K).max() or K[2, 2] <= 0:
        raise InvalidInput(f"{func}: K must be upper triangular with K[2, 2] > 0, got {K.tolist()}")
    K = K / K[2, 2]
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidInput(f"{func}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K


def _pixel_aspect_from_ratio(ratio, func):
    """``(pixel_aspect_x, pixel_aspect_y)`` with ``x / y = ratio``, the smaller one 1 (Blender's
    minimum for both)."""
    if not 1.0 / _MAX_PIXEL_ASPECT <= ratio <= _MAX_PIXEL_ASPECT:
        raise InvalidInput(
            f"{func}: pixel aspect fy/fx = {ratio:.6g} is beyond Blender's limit of {_MAX_PIXEL_ASPECT:g}; "
            "check the focal lengths"
        )
    return (ratio, 1.0) if ratio >= 1.0 else (1.0, 1.0 / ratio)


def _skew_warning(skew, K, height, func):
    """A warning for a skew Blender cannot show, or None; dropping ``s`` moves a pixel by
    ``s * (y - cy) / fy``, at most at the top or bottom edge."""
    worst = abs(skew) * max(abs(K[1, 2]), abs(height - K[1, 2])) / K[1, 1]
    if worst < _NEGLIGIBLE_PX:
        return None
    return (
        f"{func}: skew s = {skew:.6g} cannot be shown by a Blender camera and was dropped; "
        f"points move by up to {worst:.3g} px (at the top or bottom edge of the photo)"
    )


def blender_intrinsics_from_K(K, width, height, sensor_width=36.0, sensor_fit="AUTO", *, sensor_height=None):
    """Blender camera and render settings that show a ``width x height`` photo with intrinsics
    ``K`` (notes 1.7, eq. 28; contract pixel convention) exactly, up to skew.

    Returns a dict with the Blender property names as keys: camera data ``type`` ('PERSP'),
    ``lens``, ``sensor_width``, ``sensor_height``, ``sensor_fit``, ``shift_x``, ``shift_y``
    (:data:`CAMERA_DATA_KEYS`); scene render ``resolution_x = width``, ``resolution_y = height``,
    ``resolution_percentage = 100``, ``pixel_aspect_x``, ``pixel_aspect_y``
    (:data:`RENDER_KEYS`) -- the render settings are per photo, set them when looking through
    it; and ``warnings``, a list of strings.

    * Non-square pixels (``fx != fy``) become the pixel aspect ``pixel_aspect_x /
      pixel_aspect_y = fy / fx`` (a pixel is ``1/fx`` wide and ``1/fy`` tall in focal units),
      the smaller of the two set to 1; exact, no warning.
    * Skew cannot be shown: it is dropped and a warning gives the largest pixel error.
    * ``sensor_width`` (mm) is the sensor size of the fitted dimension (for ``AUTO``, the
      longer side); the lens follows from it. ``sensor_height`` defaults to the size that gives
      the sensor the photo's displayed shape (for ``AUTO``: its shorter side), so with the
      default the lens does not depend on ``sensor_fit``. With ``sensor_fit='VERTICAL'``, the
      lens is computed from ``sensor_height``.
    """
    func = "blender_intrinsics_from_K"
    _check_fit(sensor_fit, func)
    K = _checked_K(K, func)
    W, H = _check_resolution(width, height, func)
    fx, skew, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    pax, pay = _pixel_aspect_from_ratio(fy / fx, func)
    ycor = pay / pax  # = fx / fy up to rounding; use the stored values so K comes back exactly
    fit_axis = resolved_sensor_fit(sensor_fit, W, H, pax, pay)
    fit = _fitted_length(fit_axis, W, H, ycor)
    shown_w, shown_h = W * pax, H * pay
    sensor_width = _number(sensor_width, "sensor_width", func, positive=True, unit=" of millimetres")
    if sensor_width < _MIN_SENSOR_MM:
        raise InvalidInput(
            f"{func}: sensor_width = {sensor_width!r} mm is below Blender's minimum of {_MIN_SENSOR_MM:g} mm"
        )
    if sensor_height is None:
        if sensor_fit == "AUTO":
            sensor_height = sensor_width * min(shown_w, shown_h) / max(shown_w, shown_h)
        else:
            sensor_height = sensor_width * shown_h / shown_w
        if sensor_fit != "VERTICAL":  # unused by Blender then: keep it inside Blender's range
            sensor_height = max(sensor_height, _MIN_SENSOR_MM)
    sensor_height = _number(sensor_height, "sensor_height", func, positive=True, unit=" of millimetres")
    if sensor_height < _MIN_SENSOR_MM:
        raise InvalidInput(
            f"{func}: sensor_height = {sensor_height!r} mm is below Blender's minimum of "
            f"{_MIN_SENSOR_MM:g} mm; use a larger sensor_width or sensor_height"
        )
    sensor = sensor_height if sensor_fit == "VERTICAL" else sensor_width
    lens = fx * sensor / fit
    if lens < _MIN_LENS_MM:
        raise InvalidInput(
            f"{func}: the lens would be {lens:.4g} mm, below Blender's minimum of {_MIN_LENS_MM:g} mm "
            f"(fx = {fx:.6g} px is very short for a {W} x {H} photo); use a larger sensor size"
        )
    warnings = [w for w in [_skew_warning(skew, K, H, func)] if w]
    return {
        "type": "PERSP",
        "lens": float(lens),
        "sensor_width": float(sensor_width),
        "sensor_height": float(sensor_height),
        "sensor_fit": sensor_fit,
        "shift_x": float((W / 2.0 - cx) / fit),
        "shift_y": float((cy - H / 2.0) * ycor / fit),
        "resolution_x": W,
        "resolution_y": H,
        "resolution_percentage": 100,
        "pixel_aspect_x": float(pax),
        "pixel_aspect_y": float(pay),
        "warnings": warnings,
    }


# --------------------------------------------------------------------------- whole cameras


def blender_camera_settings(camera, sensor_width=36.0, sensor_fit="AUTO", *, sensor_height=None):
    """Everything "look through photo" needs for a solver :class:`~solver.camera.Camera` with
    its ``width`` and ``height`` set: the dict of :func:`blender_intrinsics_from_K` plus
    ``location (3,)``, ``rotation (3, 3)`` and ``matrix_world (4, 4)``. Lens distortion cannot
    be shown by a Blender camera (it belongs on the clip's tracking camera): a non-zero
    ``camera.dist`` adds a warning.
    """
    func = "blender_camera_settings"
    if not isinstance(camera, Camera):
        raise InvalidInput(f"{func}: camera must be a Camera, got {type(camera).__name__}")
    if camera.width <= 0 or camera.height <= 0:
        raise InvalidInput(
            f"{func}: the camera's width and height are unknown ({camera.width} x {camera.height}); "
            "set them to the photo's size"
        )
    settings = blender_intrinsics_from_K(
        camera.K, camera.width, camera.height, sensor_width, sensor_fit, sensor_height=sensor_height
    )
    location, rotation = blender_pose_from_camera(camera)
    settings["location"], settings["rotation"] = location, rotation
    settings["matrix_world"] = blender_matrix_world(location, rotation)
    if any(camera.dist):
        settings["warnings"].append(
            f"{func}: lens distortion {camera.dist} cannot be shown by a Blender camera; "
            "the camera shows the undistorted (pinhole) projection"
        )
    return settings


def camera_from_blender(
    matrix_world,
    lens,
    sensor_width,
    sensor_height,
    sensor_fit,
    shift_x,
    shift_y,
    resolution_x,
    resolution_y,
    pixel_aspect_x=1.0,
    pixel_aspect_y=1.0,
    *,
    resolution_percentage=100,
    dist=(),
):
    """The solver :class:`~solver.camera.Camera` of a Blender perspective camera:
    :func:`camera_pose_from_blender` and :func:`K_from_blender_intrinsics`, with ``width`` and
    ``height`` the render size."""
    K = K_from_blender_intrinsics(
        lens,
        sensor_width,
        sensor_height,
        sensor_fit,
        shift_x,
        shift_y,
        resolution_x,
        resolution_y,
        pixel_aspect_x,
        pixel_aspect_y,
        resolution_percentage=resolution_percentage,
    )
    R, t = camera_pose_from_blender(matrix_world)
    W, H = _render_size(resolution_x, resolution_y, resolution_percentage, "camera_from_blender")
    return Camera(K, R, t, dist, W, H)


# --------------------------------------------------------------------------- parallel cameras


def blender_ortho_from_affine(A, width, height, sensor_fit="AUTO", *, depth=10.0):
    """Blender orthographic camera for a parallel camera ``x = A @ [X; 1]`` (contract; notes
    4.2, eq. 169), ``A (2, 4)`` in pixels of a ``width x height`` photo.

    ``A[:, :3]`` is factored as ``[[ax, s], [0, ay]] @ [r1; r2]`` with orthonormal rows ``r1``,
    ``r2`` (Gram-Schmidt from the bottom row, the 2 x 3 analogue of the RQ of notes 2.3); the
    camera looks along ``r3 = r1 x r2``. A scaled orthographic camera (``ax == ay``, ``s == 0``)
    is exact; ``ax != ay`` becomes the pixel aspect ``ay / ax`` (exact); skew is dropped with a
    warning. The principal point is put at the image centre (shift 0): for a parallel camera
    it is interchangeable with the camera's sideways position. A parallel projection does not
    depend on the camera's distance: the camera is placed so that the world origin is
    ``depth`` in front of it -- choose ``depth`` (and ``clip_end``) to enclose the scene.

    Returns a dict with ``type`` ('ORTHO'), ``ortho_scale``, ``sensor_fit``, ``shift_x``,
    ``shift_y`` (:data:`ORTHO_CAMERA_DATA_KEYS`), the :data:`RENDER_KEYS`, ``location``,
    ``rotation``, ``matrix_world`` and ``warnings``.
    """
    func = "blender_ortho_from_affine"
    _check_fit(sensor_fit, func)
    A = as_matrix(A, (2, 4), "A", func=func)
    W, H = _check_resolution(width, height, func)
    depth = _number(depth, "depth", func, positive=True)
    M, b = A[:, :3], A[:, 3]
    ay = np.linalg.norm(M[1])
    if ay <= 1e-12 * max(np.abs(M).max(), 1e-300):
        raise DegenerateInput(f"{func}: the second row of A[:, :3] is zero; A is not a camera (rank < 2)")
    r2 = M[1] / ay
    skew = float(M[0] @ r2)
    rest = M[0] - skew * r2
    ax = np.linalg.norm(rest)
    if ax <= 1e-9 * ay:
        raise DegenerateInput(f"{func}: the rows of A[:, :3] are parallel; A is not a camera (rank < 2)")
    r1 = rest / ax
    R = np.stack([r1, r2, np.cross(r1, r2)])
    pax, pay = _pixel_aspect_from_ratio(ay / ax, func)
    ycor = pay / pax
    fit = _fitted_length(resolved_sensor_fit(sensor_fit, W, H, pax, pay), W, H, ycor)
    # b = U @ (tx, ty) + c with c the image centre; solve the upper-triangular 2 x 2 system.
    ty = (b[1] - H / 2.0) / ay
    tx = (b[0] - W / 2.0 - skew * ty) / ax
    t = np.array([tx, ty, depth])
    location, rotation = blender_pose_from_camera((R, t))
    # Dropping the skew moves a point by s * Yc = s * (y - H/2) / ay pixels: as for a K with the
    # principal point at the centre.
    K_like = np.array([[ax, skew, W / 2.0], [0.0, ay, H / 2.0], [0.0, 0.0, 1.0]])
    warning = _skew_warning(skew, K_like, H, func)
    warnings = [warning + " (A is not a scaled orthographic projection)"] if warning else []
    return {
        "type": "ORTHO",
        "ortho_scale": float(fit / ax),
        "sensor_fit": sensor_fit,
        "shift_x": 0.0,
        "shift_y": 0.0,
        "resolution_x": W,
        "resolution_y": H,
        "resolution_percentage": 100,
        "pixel_aspect_x": float(pax),
        "pixel_aspect_y": float(pay),
        "location": location,
        "rotation": rotation,
        "matrix_world": blender_matrix_world(location, rotation),
        "warnings": warnings,
    }


def affine_from_blender_ortho(
    matrix_world,
    ortho_scale,
    sensor_fit,
    shift_x,
    shift_y,
    resolution_x,
    resolution_y,
    pixel_aspect_x=1.0,
    pixel_aspect_y=1.0,
    *,
    resolution_percentage=100,
):
    """The parallel camera ``A (2, 4)`` (contract; notes 4.2, eq. 169), in pixels from the
    top-left corner, of a Blender orthographic camera.

    With ``(R, t)`` from :func:`camera_pose_from_blender`, ``ax = fit / ortho_scale``,
    ``ay = ax * pixel_aspect_x / pixel_aspect_y`` and ``(cx, cy)`` as for
    :func:`K_from_blender_intrinsics`: ``A = [[ax, 0, cx], [0, ay, cy]] @ [[r1, tx], [r2, ty], [0, 1]]``.
    """
    func = "affine_from_blender_ortho"
    _check_fit(sensor_fit, func)
    W, H = _render_size(resolution_x, resolution_y, resolution_percentage, func)
    pax, pay = _check_pixel_aspect(pixel_aspect_x, pixel_aspect_y, func)
    ortho_scale = _number(ortho_scale, "ortho_scale", func, positive=True)
    shift_x = _number(shift_x, "shift_x", func)
    shift_y = _number(shift_y, "shift_y", func)
    ycor = pay / pax
    fit = _fitted_length(resolved_sensor_fit(sensor_fit, W, H, pax, pay), W, H, ycor)
    ax = fit / ortho_scale
    ay = ax / ycor
    cx = W / 2.0 - shift_x * fit
    cy = H / 2.0 + shift_y * fit / ycor
    R, t = camera_pose_from_blender(matrix_world)
    scaled = np.array([[ax, 0.0, cx], [0.0, ay, cy]])
    return scaled @ np.vstack([np.hstack([R[:2], t[:2, None]]), [0.0, 0.0, 0.0, 1.0]])
