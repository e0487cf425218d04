"""Clip Editor overlays: epipolar lines of the active point and residual vectors after a solve.

Split in two so that everything but the GPU calls runs (and is tested) headless:

* **Geometry** (pure NumPy, contract pixels: origin top-left, y down):
  :func:`epipolar_polyline` (one line in a photo from a mark in another photo),
  :func:`clip_line_to_rect`, :func:`epipolar_overlays` and :func:`residual_overlays`
  (everything drawn on one photo, read from ``scene.epipole``).
* **Drawing**: :func:`draw_callback`, registered with
  ``SpaceClipEditor.draw_handler_add(..., 'WINDOW', 'POST_PIXEL')``; it converts contract
  pixels to the clip's normalised frame coordinates (:func:`clip_view_coords`: ``u = x / W``,
  ``v = 1 - y / H``, which are the Clip Editor's ``view2d`` coordinates: Blender's
  ``movieclip_main_area_set_view2d`` (space_clip.cc) sets ``v2d.cur`` from zoom and offset
  and then "normalize 0.0..1.0" divides it by the frame size) and those to region pixels with
  ``region.view2d.view_to_region``. 2D stabilisation (``stabmat``) is not applied: photos
  are not stabilised. It returns at once in background mode (the
  ``gpu`` module raises there) and never raises (a failing draw callback would print a
  traceback on every redraw).

Epipolar line (notes 2.4, eq. 126 and 2.8; Hartley & Zisserman 9.2.2): for a mark ``x1`` in a
solved photo 1 and the current solved photo 2, ``F = [e2]x P2 P1^+``
(``solver.fundamental.fundamental_from_cameras``) and the corresponding point ``x2`` lies on
``l2 = F x1`` (``x2^T F x1 = 0``). Both photos may have lens distortion: the mark is
undistorted to ideal (pinhole) pixels of photo 1 first, the line is computed and clipped in
ideal pixels of photo 2, then sampled and distorted, so in a distorted photo the "line" is
the curve the artist's click belongs on.
"""

import bpy
import numpy as np

# Residual colours (RGBA) by size of the reprojection error in pixels.
GREEN, YELLOW, RED = (0.1, 0.9, 0.2, 1.0), (1.0, 0.85, 0.1, 1.0), (1.0, 0.15, 0.1, 1.0)
GREEN_BELOW_PX, YELLOW_BELOW_PX = 1.0, 3.0
EPIPOLAR_COLOUR = (0.2, 0.7, 1.0, 0.9)
EPIPOLAR_SAMPLES = 32
CROSS_PX = 3.0  # half size of the cross at a reprojected mark, in clip pixels

_handle = None


# --------------------------------------------------------------------------- geometry


def residual_colour(error_px):
    """Green below 1 px, yellow below 3 px, red above."""
    if error_px < GREEN_BELOW_PX:
        return GREEN
    if error_px < YELLOW_BELOW_PX:
        return YELLOW
    return RED


def clip_line_to_rect(line, width, height):
    """The segment ``((x0, y0), (x1, y1))`` of the homogeneous line ``a x + b y + c = 0``
    inside the rectangle ``[0, width] x [0, height]``, or None if the line misses it.

    Intersects the line with the four sides (Liang-Barsky in effect) and keeps the two
    extreme points inside the rectangle.
    """
    a, b, c = (float(v) for v in line)
    n = np.hypot(a, b)
    if n == 0.0 or not np.isfinite(n):
        return None
    a, b, c = a / n, b / n, c / n
    eps = 1e-9 * max(width, height)
    hits = []
    if abs(b) > 1e-15:  # the verticals x = 0 and x = width
        for x in (0.0, float(width)):
            y = -(a * x + c) / b
            if -eps <= y <= height + eps:
                hits.append((x, min(max(y, 0.0), float(height))))
    if abs(a) > 1e-15:  # the horizontals y = 0 and y = height
        for y in (0.0, float(height)):
            x = -(b * y + c) / a
            if -eps <= x <= width + eps:
                hits.append((min(max(x, 0.0), float(width)), y))
    if len(hits) < 2:
        return None
    pts = np.array(hits)
    direction = np.array([b, -a])
    s = pts @ direction
    p0, p1 = pts[np.argmin(s)], pts[np.argmax(s)]
    if np.hypot(*(p1 - p0)) <= eps:
        return None
    return (tuple(p0), tuple(p1))


def _ideal(K, dist, x):
    """Ideal (pinhole) pixels of distorted pixels ``x (N, 2)``."""
    from ..solver.distortion import undistort

    K = np.asarray(K, dtype=np.float64)
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if not any(dist):
        return x
    xn = np.linalg.solve(K, np.column_stack([x, np.ones(len(x))]).T).T[:, :2]
    xu = undistort(xn, tuple(dist))
    return (np.column_stack([xu, np.ones(len(xu))]) @ K.T)[:, :2]


def _distorted(K, dist, x):
    """Distorted pixels of ideal pixels ``x (N, 2)``."""
    from ..solver.distortion import distort

    K = np.asarray(K, dtype=np.float64)
    if not any(dist):
        return np.asarray(x, dtype=np.float64)
    xn = np.linalg.solve(K, np.column_stack([x, np.ones(len(x))]).T).T[:, :2]
    xd = distort(xn, tuple(dist))
    return (np.column_stack([xd, np.ones(len(xd))]) @ K.T)[:, :2]


def epipolar_polyline(cam_from, cam_to, x_from, width, height, samples=EPIPOLAR_SAMPLES):
    """``(samples, 2)`` contract pixels of photo ``cam_to`` on the epipolar line of the mark
    ``x_from (2,)`` of photo ``cam_from`` (module docstring), or None if the line misses the
    image. Cameras are :class:`solver.Camera` (``K``, ``R``, ``t``, ``dist``)."""
    from ..solver.fundamental import fundamental_from_cameras

    P1 = cam_from.K @ np.column_stack([cam_from.R, cam_from.t])
    P2 = cam_to.K @ np.column_stack([cam_to.R, cam_to.t])
    F = fundamental_from_cameras(P1, P2)
    x1 = _ideal(cam_from.K, cam_from.dist, x_from)[0]
    line = F @ np.array([x1[0], x1[1], 1.0])
    segment = clip_line_to_rect(line, width, height)
    if segment is None:
        return None
    s = np.linspace(0.0, 1.0, samples)[:, None]
    ideal = (1.0 - s) * np.array(segment[0]) + s * np.array(segment[1])
    return _distorted(cam_to.K, cam_to.dist, ideal)


def photo_camera(photo):
    """The solver camera of a solved perspective photo from the scene (``photo.K``,
    ``photo.dist`` and the camera object's pose), or None."""
    from ..solver.blender_camera import camera_pose_from_blender
    from ..solver.camera import Camera

    obj = photo.camera
    if not photo.solved or obj is None or obj.type != "CAMERA" or obj.data.type != "PERSP" or photo.K[8] <= 0:
        return None
    K = np.array(photo.K, dtype=np.float64).reshape(3, 3)
    R, t = camera_pose_from_blender(np.array(obj.matrix_world, dtype=np.float64))
    dist = tuple(float(d) for d in photo.dist)
    while dist and dist[-1] == 0.0:
        dist = dist[:-1]
    return Camera(K, R, t, dist, photo.width, photo.height)


def epipolar_overlays(scene, photo_name, point_name):
    """``[(other photo name, polyline (n, 2) contract pixels of photo_name)]``: the epipolar
    lines of ``point_name`` in photo ``photo_name`` from every other solved photo marking it."""
    from . import bridge

    ep = scene.epipole
    photo = ep.photos.get(photo_name)
    if photo is None or not point_name:
        return []
    cam_to = photo_camera(photo)
    if cam_to is None:
        return []
    out = []
    for other in ep.photos:
        if other.name == photo_name:
            continue
        mark = next(((x, y) for name, x, y in bridge.photo_marks(other) if name == point_name), None)
        if mark is None:
            continue
        cam_from = photo_camera(other)
        if cam_from is None:
            continue
        if np.linalg.norm(cam_from.center - cam_to.center) < 1e-12:
            continue  # same centre: no epipolar geometry
        poly = epipolar_polyline(cam_from, cam_to, np.array(mark), photo.width, photo.height)
        if poly is not None:
            out.append((other.name, poly))
    return out


def residual_overlays(scene, photo_name):
    """``[(point, mark (2,), reprojection (2,), error px, colour)]`` of the last solve's marks on
    photo ``photo_name`` (the residual is reprojection minus mark, contract pixels)."""
    from . import bridge

    ep = scene.epipole
    photo = ep.photos.get(photo_name)
    if photo is None or not ep.solved:
        return []
    marks = {name: np.array((x, y)) for name, x, y in bridge.photo_marks(photo)}
    out = []
    for m in ep.mark_results:
        if m.photo != photo_name or not m.has_residual or m.point not in marks:
            continue
        r = np.array(m.residual, dtype=np.float64)
        err = float(np.hypot(*r))
        out.append((m.point, marks[m.point], marks[m.point] + r, err, residual_colour(err)))
    return out


def clip_view_coords(xy, width, height):
    """Contract pixels ``(..., 2)`` -> the clip's normalised frame coordinates (the Clip
    Editor's view2d space): ``u = x / W``, ``v = 1 - y / H``."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy[..., 0] / width, 1.0 - xy[..., 1] / height], axis=-1)


# --------------------------------------------------------------------------- drawing


def _current_photo(scene, space):
    clip = getattr(space, "clip", None)
    if clip is None:
        return None
    return next((p for p in scene.epipole.photos if p.clip == clip), None)


def overlay_segments(scene, space):
    """``[(kind, colour, [(u, v), ...])]`` of line-segment pairs to draw in the Clip Editor
    ``space`` (clip view coordinates), honouring the overlay switches. ``kind``:
    ``"epipolar"`` (the active point's lines), ``"residual"`` (mark -> mark +
    ``residual_scale`` x residual) and ``"reprojection"`` (a small cross at the reprojected
    position itself, :data:`CROSS_PX` clip pixels each way)."""
    ep = getattr(scene, "epipole", None)
    if ep is None or not ep.settings.show_overlays:
        return []
    photo = _current_photo(scene, space)
    if photo is None:
        return []
    W, H = photo.width, photo.height
    batches = []
    if ep.settings.show_epipolar_lines:
        track = photo.clip.tracking.tracks.active
        point = ep.active_point or (track.name if track is not None else "")
        lines = []
        for _, poly in epipolar_overlays(scene, photo.name, point):
            uv = clip_view_coords(poly, W, H)
            lines.extend(p for a, b in zip(uv[:-1], uv[1:], strict=True) for p in (tuple(a), tuple(b)))
        if lines:
            batches.append(("epipolar", EPIPOLAR_COLOUR, lines))
    if ep.settings.show_residuals:
        vectors, crosses = {}, {}
        scale = ep.settings.residual_scale
        c = CROSS_PX
        for _, mark, reproj, _, colour in residual_overlays(scene, photo.name):
            tip = mark + scale * (reproj - mark)
            uv = clip_view_coords(np.array([mark, tip]), W, H)
            vectors.setdefault(colour, []).extend([tuple(uv[0]), tuple(uv[1])])
            arms = reproj + np.array([[-c, 0.0], [c, 0.0], [0.0, -c], [0.0, c]])
            crosses.setdefault(colour, []).extend(map(tuple, clip_view_coords(arms, W, H)))
        batches.extend(("residual", colour, uv) for colour, uv in vectors.items())
        batches.extend(("reprojection", colour, uv) for colour, uv in crosses.items())
    return batches


def draw_callback():
    """The Clip Editor's POST_PIXEL draw handler (never raises; nothing in background mode)."""
    if bpy.app.background:
        return
    try:
        context = bpy.context
        space, region = context.space_data, context.region
        if space is None or region is None or space.type != "CLIP_EDITOR":
            return
        batches = overlay_segments(context.scene, space)
        if not batches:
            return
        import gpu
        from gpu_extras.batch import batch_for_shader

        shader = gpu.shader.from_builtin("UNIFORM_COLOR")
        gpu.state.blend_set("ALPHA")
        gpu.state.line_width_set(2.0)
        v2r = region.view2d.view_to_region
        for _, colour, uv in batches:
            coords = [v2r(u, v, clip=False) for u, v in uv]
            batch = batch_for_shader(shader, "LINES", {"pos": coords})
            shader.uniform_float("color", colour)
            batch.draw(shader)
        gpu.state.line_width_set(1.0)
        gpu.state.blend_set("NONE")
    except Exception:  # noqa: BLE001 -- a draw callback must not raise on every redraw
        return


def register():
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceClipEditor.draw_handler_add(draw_callback, (), "WINDOW", "POST_PIXEL")


def unregister():
    global _handle
    if _handle is not None:
        bpy.types.SpaceClipEditor.draw_handler_remove(_handle, "WINDOW")
        _handle = None
