"""Build panorama: the ``epipole.build_panorama`` operator and its helpers (issue 6, section 2).

The photos marked as one rotating set (``photo.in_panorama``; none marked = all photos) are
solved as a camera turning about one centre (``solver.panorama.solve_rotations``, notes 1.3-1.8,
eq. 33) from the same marks as the reconstruction (tracks on frame ``MARK_FRAME``, read by
``bridge.photo_marks``). Then:

* the photos' pixels are read (``bpy.data.images.load`` of the photo files; Blender stores
  ``image.pixels`` bottom row first, RGBA: rows are flipped to the renderer's top row first);
* the panorama is rendered (``solver.panorama_render.render_panorama``) with the chosen
  projection and size, in the *level frame* (``level_frame``) so that the horizon is level
  (its centre: photo 0's direction made horizontal; for ``PLANAR`` the set's mean direction);
* it becomes a ``bpy.data.images`` image :data:`IMAGE_NAME` (RGBA, alpha = coverage), saved as
  PNG (``settings.filepath``, else beside the .blend) or packed when the .blend is unsaved;
* optionally (equirectangular only) it is the World background: Environment Texture ->
  Background -> World Output;
* every photo's camera is placed at the common centre (the origin) with the solved rotation
  and focal length (``solver.blender_camera``), so "Look through photo" lines it up.

**Frames.** The solver's world is photo 0's camera frame (contract: x right, y down, z
forward). The panorama frame is ``d_pan = F d_solver`` (``F = level_frame``: x right, y down,
z the panorama's centre). Blender's environment texture (Cycles ``direction_to_equirectangular``
with range ``(-2 pi, pi, -pi, pi)``, the same in EEVEE) maps a world direction ``(x, y, z)``
(Z up) to image coordinates ``u = 0.5 - atan2(y, x) / (2 pi)`` (from the left) and
``v = 1 - acos(z) / pi`` (from the bottom): the image centre looks along +X, +Y is a quarter to
the left, +Z is the top row. The renderer's equirectangular image has column
``W / 2 + atan2(x_p, z_p) W / (2 pi)`` and row ``H / 2 + asin(y_p) H / pi`` (top row first).
They agree when ``z_p = X``, ``x_p = -Y``, ``y_p = -Z``: ``d_pan = P d_blender`` with
:data:`PAN_FROM_BLENDER`. So Blender's world is ``d_blender = G d_solver``, ``G = P^T F``, and a
photo's camera rotation in Blender's world is ``R_j G^T``.

Errors (fewer than 2 photos, photos without enough shared marks, a missing photo file, a
solver failure) are reported naming the photo, and nothing in the scene changes: everything is
computed before the first write. The work is split as for the solve and the bake
(``addon/jobs.py``): :func:`gather_panorama` reads Blender's data on the main thread,
:func:`solve_and_render_panorama` is NumPy only (in a worker thread from the UI, with progress and
Esc to cancel; in the calling thread headless), :func:`apply_panorama` writes the result.
"""

import os

import bpy
import numpy as np
from mathutils import Matrix

from .errors import EpipoleError
from .jobs import ModalJobOperator, WorkerJob, run_in_place

IMAGE_NAME = "Epipole Panorama"
WORLD_NAME = "Epipole Panorama World"
ENV_NODE_NAME = "Epipole Panorama"
DEFAULT_FILENAME = "epipole_panorama.png"

# d_pan = PAN_FROM_BLENDER @ d_blender (module docstring): forward = +X, right = -Y, down = -Z.
PAN_FROM_BLENDER = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _solver():
    from .. import solver

    return solver


# --------------------------------------------------------------------------- Blender's mapping


def blender_equirectangular_uv(d):
    """Blender's environment texture coordinates ``(u, v) (..., 2)`` (u from the left, v from
    the bottom, both in [0, 1]) of world directions ``d (..., 3)`` (Z up); see module docstring."""
    d = np.asarray(d, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = 0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2.0 * np.pi)
    v = 1.0 - np.arccos(np.clip(d[..., 2], -1.0, 1.0)) / np.pi
    return np.stack([u, v], axis=-1)


def blender_from_solver_world(frame):
    """``G (3, 3)``: Blender world directions of solver-world directions (``d_b = G d_s``) for
    the panorama frame ``frame`` (``d_pan = frame d_s``)."""
    return PAN_FROM_BLENDER.T @ np.asarray(frame, dtype=np.float64)


# --------------------------------------------------------------------------- input


def panorama_photos(scene):
    """The photos of the rotating set: those with ``in_panorama``, or all photos if none."""
    photos = list(scene.epipole.photos)
    marked = [p for p in photos if p.in_panorama]
    return marked or photos


def rotating_set_from_photos(scene, photos):
    """A ``solver.panorama.RotatingSet`` of the photos' marks (points by track name); photos of
    one intrinsics group share a focal length, whose ``focal_px`` (if known) is the start."""
    from . import bridge

    panorama = _solver_module("panorama")
    names, obs_photo, obs_point, obs_xy = {}, [], [], []
    for j, photo in enumerate(photos):
        for point, x, y in bridge.photo_marks(photo):
            obs_photo.append(j)
            obs_point.append(names.setdefault(point, len(names)))
            obs_xy.append((x, y))
    group_names = [p.group or p.name for p in photos]
    unique = list(dict.fromkeys(group_names))
    rs = panorama.rotating_set_from_marks(
        np.array(obs_photo, dtype=np.intp), np.array(obs_point, dtype=np.intp),
        np.array(obs_xy, dtype=np.float64).reshape(-1, 2), [(p.width, p.height) for p in photos],
        focal_groups=[unique.index(g) for g in group_names], photo_names=[p.name for p in photos],
        point_names=list(names),
    )
    groups = scene.epipole.groups
    rs.focal_guess = np.array([groups[g].focal_px if groups.get(g) is not None and groups[g].focal_px > 0
                               else np.nan for g in unique])
    return rs


def _solver_module(name):
    import importlib

    return importlib.import_module(f"{__package__.rpartition('.')[0]}.solver.{name}")


# --------------------------------------------------------------------------- computation


def centred_frame(solution, frame):
    """``frame`` turned about its vertical (y) axis so that its forward axis is the mean
    horizontal viewing direction of the photos (for the planar projection, which cannot show
    rays 90 degrees or more from its centre)."""
    forward = (np.asarray(solution.rotations)[:, 2, :] @ np.asarray(frame).T).sum(axis=0)
    fx, fz = forward[0], forward[2]
    norm = np.hypot(fx, fz)
    if norm < 1e-9:
        return frame
    c, s = fz / norm, fx / norm
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]) @ frame


def output_projection(solution, settings, frame):
    """The ``Projection`` of ``settings`` (kind, width, height; 0 = automatic)."""
    pr = _solver_module("panorama_render")
    width = int(settings.width)
    if settings.projection == "EQUIRECTANGULAR":
        return pr.equirectangular(width, int(settings.height) or None)
    kind = settings.projection.lower()
    proj = pr.fit_projection(solution, kind, width, frame=frame)
    if settings.height:  # keep the fitted scale and centre, cut (or pad) to the asked height
        from dataclasses import replace

        proj = replace(proj, height=int(settings.height), cy=proj.cy + (int(settings.height) - proj.height) / 2.0)
    return proj


def gather_panorama(context):
    """Everything the panorama needs from Blender, read on the main thread: a dict of plain data
    (photo names, the rotating set's marks, the photos' pixels, sensor widths, the settings'
    values). Raises :class:`EpipoleError`; changes nothing."""
    from types import SimpleNamespace

    from .bridge import read_photo_pixels

    scene = context.scene
    settings = scene.epipole.panorama
    photos = panorama_photos(scene)
    if len(photos) < 2:
        which = "marked as the rotating set" if any(p.in_panorama for p in scene.epipole.photos) else "in the project"
        named = f" ({photos[0].name!r})" if photos else ""
        raise EpipoleError(f"a panorama needs at least 2 photos; {len(photos)} {which}{named}: import or mark more")
    for photo in photos:
        if photo.clip is None:
            raise EpipoleError(f"photo {photo.name!r} has no clip (its marks are lost); import it again")
        if photo.camera is None or photo.camera.type != "CAMERA":
            raise EpipoleError(f"photo {photo.name!r} has no camera object; import it again")
        if not photo_marks_count(photo):
            raise EpipoleError(f"photo {photo.name!r} has no marks; mark points it shares with its neighbours")
        path = bpy.path.abspath(photo.filepath) if photo.filepath else ""
        if not path or not os.path.isfile(path):
            raise EpipoleError(f"photo {photo.name!r}: its file {path!r} is missing; find it or remove the photo")
    sensors = []
    for photo in photos:
        group = scene.epipole.groups.get(photo.group)
        sensors.append(group.sensor_width_mm if group is not None else 36.0)
    return {
        "photo_names": [p.name for p in photos],
        "marks": rotating_set_from_photos(scene, photos),
        "images": [read_photo_pixels(p) for p in photos],
        "sensors": sensors,
        "settings": SimpleNamespace(projection=settings.projection, width=settings.width, height=settings.height,
                                    exposure=settings.exposure, blend=settings.blend),
    }


def solve_and_render_panorama(plan, progress=None, cancel=None):
    """Solve the rotating set of :func:`gather_panorama`'s ``plan`` and render it: NumPy/SciPy
    only, safe in a worker thread. Returns a dict: ``photo_names``, ``solution``
    (``PanoramaSolution``), ``frame``, ``G`` (:func:`blender_from_solver_world`), ``projection``,
    ``image (H, W, 3)``, ``coverage (H, W)``, ``gains``, ``camera_settings`` (one
    ``blender_camera_settings`` dict per photo). Raises ``solver.SolverError`` (``Cancelled``)."""
    report = progress or (lambda f, m="": None)
    solver = _solver()
    pr = _solver_module("panorama_render")
    bc = _solver_module("blender_camera")
    settings = plan["settings"]
    sol = _solver_module("panorama").solve_rotations(
        marks=plan["marks"], progress=lambda f, m="": report(0.5 * f, m), cancel=cancel)
    frame = pr.level_frame(sol)
    if settings.projection == "PLANAR":  # the extended plane must face the middle of the set
        frame = centred_frame(sol, frame)
    G = blender_from_solver_world(frame)
    projection = output_projection(sol, settings, frame)
    images = plan["images"]
    gains = pr.exposure_gains(images, sol, frame=frame) if settings.exposure else None
    report(0.6, "exposure")
    image, coverage = pr.render_panorama(images, sol, projection, frame=frame, blend=settings.blend.lower(),
                                         gains=gains, progress=lambda f, m="": report(0.6 + 0.35 * f, m),
                                         cancel=cancel)
    report(0.95, "panorama rendered")
    cams = []
    for j, sensor in enumerate(plan["sensors"]):
        cam = solver.Camera(sol.K(j), sol.rotations[j] @ G.T, np.zeros(3), (), int(sol.sizes[j, 0]),
                            int(sol.sizes[j, 1]))
        cams.append(bc.blender_camera_settings(cam, sensor_width=sensor))
    return {"photo_names": plan["photo_names"], "solution": sol, "frame": frame, "G": G, "projection": projection,
            "image": image, "coverage": coverage, "gains": gains, "camera_settings": cams}


def compute_panorama(context, progress=None, cancel=None):
    """:func:`gather_panorama` then :func:`solve_and_render_panorama`, without changing the scene."""
    return solve_and_render_panorama(gather_panorama(context), progress=progress, cancel=cancel)


def photo_marks_count(photo):
    from . import bridge

    return len(bridge.photo_marks(photo))


# --------------------------------------------------------------------------- writing


def _output_path(settings):
    """Absolute PNG path to save to, or None (pack: the .blend is unsaved and no path given)."""
    if settings.filepath:
        path = bpy.path.abspath(settings.filepath)
        return path if path.lower().endswith(".png") else path + ".png"
    if bpy.data.filepath:
        return os.path.join(os.path.dirname(bpy.data.filepath), DEFAULT_FILENAME)
    return None


def write_image(rgb, coverage, settings):
    """The panorama as the image :data:`IMAGE_NAME` (replaced if it exists): RGBA with alpha =
    coverage, saved as PNG or packed. Returns ``(image, path or None)``."""
    h, w = coverage.shape
    old = bpy.data.images.get(IMAGE_NAME)
    if old is not None:
        old.name = IMAGE_NAME + " (old)"
    image = bpy.data.images.new(IMAGE_NAME, w, h, alpha=True)
    rgba = np.empty((h, w, 4), dtype=np.float32)
    rgba[:, :, :3] = np.clip(rgb, 0.0, 1.0)
    rgba[:, :, 3] = coverage
    image.pixels.foreach_set(rgba[::-1].ravel())  # Blender: bottom row first
    path = _output_path(settings)
    if path is not None:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        image.filepath_raw = path
        image.file_format = "PNG"
        image.save()
        # the saved file, not the generated buffer: what the World and a reload will show
        bpy.data.images.remove(image)
        image = bpy.data.images.load(path, check_existing=False)
        image.name = IMAGE_NAME
    else:
        image.pack()
    if old is not None:
        old.user_remap(image)
        bpy.data.images.remove(old)
    return image, path


def set_world_background(scene, image):
    """Environment Texture (``image``) -> Background -> World Output in the scene's World
    (created as :data:`WORLD_NAME` if the scene has none). Returns the world."""
    world = scene.world
    if world is None:
        world = bpy.data.worlds.new(WORLD_NAME)
        scene.world = world
    # Blender 5.0 deprecates World.use_nodes (worlds always use nodes); 4.5 needs it set
    if world.node_tree is None or (bpy.app.version < (5, 0, 0) and not world.use_nodes):
        world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    output = next((n for n in nodes if n.type == "OUTPUT_WORLD"), None) or nodes.new("ShaderNodeOutputWorld")
    background = next((n for n in nodes if n.type == "BACKGROUND"), None) or nodes.new("ShaderNodeBackground")
    env = nodes.get(ENV_NODE_NAME)
    if env is None or env.type != "TEX_ENVIRONMENT":
        env = nodes.new("ShaderNodeTexEnvironment")
        env.name = ENV_NODE_NAME
        env.location = (background.location.x - 300.0, background.location.y)
    env.image = image
    env.projection = "EQUIRECTANGULAR"
    links.new(env.outputs["Color"], background.inputs["Color"])
    links.new(background.outputs["Background"], output.inputs["Surface"])
    return world


def place_cameras(context, photos, camera_settings, solution):
    """Each photo's camera at the origin with its solved rotation and lens; the photo's K and
    RMS are stored so that "Look through photo" uses the panorama's focal length."""
    for j, (photo, settings) in enumerate(zip(photos, camera_settings, strict=True)):
        obj = photo.camera
        for key in _solver_module("blender_camera").CAMERA_DATA_KEYS:
            setattr(obj.data, key, settings[key])
        obj.matrix_world = Matrix([list(row) for row in settings["matrix_world"]])
        photo.pixel_aspect_x, photo.pixel_aspect_y = settings["pixel_aspect_x"], settings["pixel_aspect_y"]
        photo.solved = True
        photo.K = [float(v) for v in solution.K(j).ravel()]
        photo.dist = (float(solution.k1[j]), 0.0, 0.0, 0.0, 0.0)
        rms = solution.photo_rms[j]
        photo.rms = float(rms) if np.isfinite(rms) else -1.0
    context.view_layer.update()


def store_result(settings, solution, image):
    settings.solved = True
    settings.rms = float(solution.rms)
    settings.worst_pair_rms = float(solution.pair_rms[solution.worst_pair]) if solution.worst_pair else -1.0
    settings.parallax = not_pure_rotation(solution)
    settings.focal_px = float(np.median(solution.focals))
    settings.image = image
    settings.warnings.clear()
    for w in solution.warnings:
        settings.warnings.add().name = str(w)


def not_pure_rotation(solution):
    """True when the solve says parallax, or its residual is above the solver's threshold (2 px)."""
    return bool(solution.parallax) or solution.rms > 2.0


# --------------------------------------------------------------------------- operator


class EPIPOLE_OT_build_panorama(ModalJobOperator, bpy.types.Operator):
    """Solve the rotating set's photos as a camera turning about one centre, write the panorama
    image and place the photo cameras at that centre"""

    bl_idname = "epipole.build_panorama"
    bl_label = "Build Panorama"
    bl_options = {"REGISTER", "UNDO"}

    job_verb = "building the panorama"

    def execute(self, context):
        result = run_in_place(self, context, "panorama", lambda progress: compute_panorama(context, progress))
        return {"CANCELLED"} if result is None else apply_panorama(self, context, result)

    # ---- modal path (UI only): solve and render in a worker thread, Esc cancels

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            plan = gather_panorama(context)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self.run_modal(context, WorkerJob(lambda progress, cancel: solve_and_render_panorama(
            plan, progress, cancel), name="epipole-panorama"))

    def job_finished(self, context, job):
        return job.failed(self, "panorama") or apply_panorama(self, context, job.result)


def apply_panorama(op, context, result):
    """Write the image, place the cameras, store the result and report (main thread)."""
    settings = context.scene.epipole.panorama
    ep = context.scene.epipole
    photos = [ep.photos.get(n) for n in result["photo_names"]]
    missing = [n for n, p in zip(result["photo_names"], photos, strict=True) if p is None]
    if missing:
        op.report({"ERROR"}, f"photo {missing[0]!r} was removed while the panorama was built; nothing changed")
        return {"CANCELLED"}
    sol = result["solution"]
    try:
        image, path = write_image(result["image"], result["coverage"], settings)
    except (RuntimeError, OSError) as exc:
        op.report({"ERROR"}, f"the panorama image cannot be written: {exc}")
        return {"CANCELLED"}
    place_cameras(context, photos, result["camera_settings"], sol)
    store_result(settings, sol, image)
    if settings.set_world:
        if settings.projection == "EQUIRECTANGULAR":
            set_world_background(context.scene, image)
        else:
            op.report({"WARNING"}, "only an equirectangular panorama can be the World background; "
                                   "the World was left as it was")
    if not_pure_rotation(sol):
        pair = (f" (worst pair {sol.photo_names[sol.worst_pair[0]]!r} - {sol.photo_names[sol.worst_pair[1]]!r}: "
                f"{sol.pair_rms[sol.worst_pair]:.3g} px)") if sol.worst_pair else ""
        op.report({"WARNING"}, f"the set is not a pure rotation: residual {sol.rms:.3g} px RMS{pair}; "
                               "the camera moved between photos (parallax) or marks are wrong")
    for w in sol.warnings:
        op.report({"WARNING"}, str(w))
    where = path if path else "packed in the .blend"
    op.report({"INFO"}, f"panorama of {len(photos)} photos, {image.size[0]} x {image.size[1]} "
                        f"({where}); residual {sol.rms:.3f} px RMS, focal {np.median(sol.focals):.1f} px")
    return {"FINISHED"}


classes = (EPIPOLE_OT_build_panorama,)

register, unregister = bpy.utils.register_classes_factory(classes)
