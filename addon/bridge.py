"""The one place where Blender data meets the solver's: marks, projects, results, cameras.

* **Marks** are tracking markers on frame :data:`~.properties.MARK_FRAME` of each photo's
  clip; a point is the set of tracks with one name across the clips; a muted marker is not a
  mark. Marker ``co`` is normalised with the origin at the bottom-left and y up; the
  contract's pixels have the origin at the top-left corner and y down:
  ``x = u * W``, ``y = (1 - v) * H`` (and back: ``u = x / W``, ``v = 1 - y / H``).
* :func:`project_from_scene` builds the contract's project dict from the scene;
  :func:`load_project_into_scene` does the reverse (photos are imported as needed);
  :func:`apply_result` places cameras and points from a contract result document;
  :func:`solve_scene` runs the solver on the scene (for the Solve operator and scripts).
* Cameras go through ``solver.blender_camera`` only (tested against Blender's own projection).

Blender's tracking camera (bpy 4.5 and 5.0 alike): ``focal_length`` in mm on
``sensor_width`` mm *along the clip's width* (``focal_length_pixels = focal_length * W /
sensor_width``); ``principal_point`` normalised to [-1, 1] over the frame with (-1, -1) at the
bottom-left corner, ``principal_point_pixels`` in pixels from the bottom-left corner (y up);
``k1, k2, k3`` of the ``POLYNOMIAL`` model act on normalised coordinates like OpenCV's.
"""

import importlib.util
import json
import os

import bpy
from mathutils import Matrix

from . import photos as photos_module
from .errors import EpipoleError
from .properties import MARK_FRAME

POINTS_COLLECTION = "Epipole Points"
_FIXED_DISTORTION = ("k1", "k2", "k3", "p1", "p2")


def _solver():
    from .. import solver

    return solver


def _blender_camera():
    from ..solver import blender_camera

    return blender_camera


# --------------------------------------------------------------------------- marks


def photo_marks(photo):
    """``[(point name, x, y)]`` of a photo's unmuted markers on :data:`MARK_FRAME`, in contract
    pixels."""
    clip = photo.clip
    if clip is None:
        return []
    W, H = photo.width, photo.height
    marks = []
    for track in clip.tracking.tracks:
        marker = track.markers.find_frame(MARK_FRAME, exact=True)
        if marker is None or marker.mute:
            continue
        u, v = marker.co
        marks.append((track.name, u * W, (1.0 - v) * H))
    return marks


def set_mark(photo, point, x, y):
    """Place (or move) the marker of ``point`` on ``photo`` at contract pixel ``(x, y)``."""
    clip = photo.clip
    co = (x / photo.width, 1.0 - y / photo.height)
    track = clip.tracking.tracks.get(point)
    if track is None:
        track = clip.tracking.tracks.new(name=point, frame=MARK_FRAME)
        if track.name != point:  # Blender shortens names beyond its limit
            clip.tracking.tracks.remove(track)
            raise EpipoleError(f"point name {point!r} is too long for a Blender track (at most 63 bytes)")
    marker = track.markers.find_frame(MARK_FRAME, exact=True)
    if marker is None:
        marker = track.markers.insert_frame(MARK_FRAME, co=co)
    marker.co = co
    marker.mute = False
    return track


def point_mark_counts(scene):
    """``{point name: number of photos marking it}``, in project order then first-marked order,
    including points of the project that no photo marks (count 0)."""
    counts = {p.name: 0 for p in scene.epipole.points}
    for photo in scene.epipole.photos:
        for name, _, _ in photo_marks(photo):
            counts[name] = counts.get(name, 0) + 1
    return counts


def sync_points(scene):
    """Add a project point for every track name that has none yet; returns the names added."""
    points = scene.epipole.points
    added = []
    for name in point_mark_counts(scene):
        if points.get(name) is None:
            points.add().name = name
            added.append(name)
    return added


# --------------------------------------------------------------------------- project


def _group_doc(group, orthographic=False):
    fixed = []
    if group.fix_focal:
        fixed.append("focal")
    if group.fix_principal_point:
        fixed.append("principal_point")
    if group.fix_distortion:
        fixed.extend(_FIXED_DISTORTION)
    return {
        "model": "orthographic" if orthographic else group.model,
        "focal_px": group.focal_px if group.focal_px > 0 else None,
        "fixed": fixed,
        "sensor_width_mm": group.sensor_width_mm,
    }


def project_from_scene(context):
    """The contract's project dict of ``context.scene`` (photos, groups, points, marks,
    constraints). Photo paths are absolute. Orthographic photos of a perspective group go to a
    group ``"<group> (orthographic)"``. Does not change the scene."""
    ep = context.scene.epipole
    cameras, photos, marks = {}, [], []
    for photo in ep.photos:
        group = ep.groups.get(photo.group)
        group_name = photo.group or photo.name
        ortho = photo.orthographic and (group is None or group.model != "orthographic")
        if ortho:
            group_name = f"{group_name} (orthographic)"
        if group_name not in cameras:
            cameras[group_name] = (
                _group_doc(group, ortho) if group is not None
                else {"model": "orthographic" if ortho else "pinhole-radial", "focal_px": None, "fixed": []}
            )
        photos.append({
            "name": photo.name,
            "path": bpy.path.abspath(photo.filepath) if photo.filepath else None,
            "width": photo.width,
            "height": photo.height,
            "camera": group_name,
        })
        marks.extend({"photo": photo.name, "point": name, "x": x, "y": y} for name, x, y in photo_marks(photo))
    points = []
    for name in point_mark_counts(context.scene):
        entry = {"name": name}
        point = ep.points.get(name)
        if point is not None and point.use_control:
            entry["xyz"] = list(point.control)
        points.append(entry)
    constraints = []
    for c in ep.constraints:
        n = {"distance": 2, "origin": 1, "axis": 2, "floor": 3}[c.type]
        doc = {"type": c.type, "points": [c.point_a, c.point_b, c.point_c][:n]}
        if c.type == "distance":
            doc["value"] = c.value
        if c.type == "axis":
            doc["axis"] = c.axis.lower()
        constraints.append(doc)
    return {
        "format": "epipole-project",
        "version": 1,
        "cameras": cameras,
        "photos": photos,
        "points": points,
        "marks": marks,
        "constraints": constraints,
    }


def save_project_file(context, path):
    """Write the scene's project as JSON; photo paths relative to the file's folder where possible."""
    doc = project_from_scene(context)
    folder = os.path.dirname(os.path.abspath(path))
    for photo in doc["photos"]:
        if photo["path"]:
            try:
                photo["path"] = os.path.relpath(photo["path"], folder).replace(os.sep, "/")
            except ValueError:  # another drive on Windows: keep it absolute
                pass
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
    return doc


def _find_photo_file(entry, base_dir, photo_dir):
    """The file of a project photo: ``photo_dir/<name>``, ``photo_dir/<basename of path>``,
    ``path`` relative to the project file, or ``path`` as is; None if none exists."""
    candidates = []
    path = entry.path
    if photo_dir:
        candidates.append(os.path.join(photo_dir, entry.name))
        if path:
            candidates.append(os.path.join(photo_dir, os.path.basename(path)))
    if path:
        if base_dir and not os.path.isabs(path):
            candidates.append(os.path.join(base_dir, path))
        candidates.append(path)
    return next((c for c in candidates if os.path.isfile(c)), None)


def load_project_into_scene(context, source, photo_dir=None):
    """Load a contract project (dict or path) into ``context.scene``: photos not yet in the
    scene are imported (found via :func:`_find_photo_file`), groups, points with known xyz and
    constraints are set, and every mark becomes a tracking marker. Returns a summary dict
    ``{"photos_imported", "marks", "warnings"}``. Raises :class:`EpipoleError` naming the photo
    and leaves the scene as it was on any problem."""
    solver = _solver()
    try:
        project = solver.load_project(source)
    except solver.SolverError as exc:
        raise EpipoleError(f"the project cannot be loaded: {exc}") from exc
    scene = context.scene
    ep = scene.epipole
    missing, to_import = [], []
    for entry in project.photos:
        existing = ep.photos.get(entry.name)
        if existing is not None:
            if (existing.width, existing.height) != (entry.width, entry.height):
                raise EpipoleError(
                    f"photo {entry.name!r} is {existing.width} x {existing.height} in the scene but "
                    f"{entry.width} x {entry.height} in the project"
                )
            continue
        path = _find_photo_file(entry, project.base_dir, photo_dir)
        if path is None:
            missing.append(entry.name)
        else:
            to_import.append((entry, path))
    if missing:
        where = f" in {photo_dir!r}" if photo_dir else ""
        raise EpipoleError(
            f"photo file{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))} of the project not "
            f"found{where}; give the folder holding the photos"
        )
    imported, warnings = [], []
    n_groups = len(ep.groups)
    try:
        for entry, path in to_import:
            names, w = photos_module.import_photos(context, [path])
            imported.extend(names)
            warnings.extend(w)
            photo = ep.photos[names[0]]
            photo.name = entry.name
            imported[-1] = entry.name
            if (photo.width, photo.height) != (entry.width, entry.height):
                raise EpipoleError(
                    f"photo {entry.name!r} at {path!r} is {photo.width} x {photo.height} pixels, the project "
                    f"says {entry.width} x {entry.height}"
                )
    except Exception:
        for name in reversed(imported):
            photos_module.remove_photo(context.scene, name)
        while len(ep.groups) > n_groups:
            ep.groups.remove(len(ep.groups) - 1)
        raise
    # Nothing below can fail on the artist's input: the project was checked by load_project.
    for name, spec in project.cameras.items():
        group = ep.groups.get(name) or ep.groups.add()
        group.name = name
        group.model = spec.model
        group.focal_px = spec.focal_px or 0.0
        fixed = set(spec.fixed)
        group.fix_focal = "focal" in fixed
        group.fix_principal_point = "principal_point" in fixed
        group.fix_distortion = bool(fixed & set(_FIXED_DISTORTION))
        if spec.extra.get("sensor_width_mm"):
            group.sensor_width_mm = float(spec.extra["sensor_width_mm"])
    for entry in project.photos:
        photo = ep.photos[entry.name]
        photo.group = entry.camera
        photo.orthographic = project.cameras[entry.camera].model == "orthographic"
    for i, name in enumerate(project.point_names):
        point = ep.points.get(name) or ep.points.add()
        point.name = name
        xyz = project.control_xyz[i]
        point.use_control = bool(all(v == v for v in xyz))
        if point.use_control:
            point.control = [float(v) for v in xyz]
    for ph, pt, xy in zip(project.marks_photo, project.marks_point, project.marks_xy, strict=True):
        set_mark(ep.photos[project.photos[int(ph)].name], project.point_names[int(pt)], float(xy[0]), float(xy[1]))
    if project.raw.get("constraints") is not None:
        ep.constraints.clear()
        for c in project.constraints:
            item = ep.constraints.add()
            item.type = c["type"]
            names = list(c["points"]) + ["", "", ""]
            item.point_a, item.point_b, item.point_c = names[:3]
            if "value" in c:
                item.value = float(c["value"])
            if c.get("axis"):
                item.axis = str(c["axis"]).upper()
    return {"photos_imported": imported, "marks": len(project.marks_xy), "warnings": warnings}


# --------------------------------------------------------------------------- cameras


def _K_rows(values):
    return [list(values[0:3]), list(values[3:6]), list(values[6:9])]


def photo_K(scene, photo):
    """The photo's intrinsics ``K`` as nested lists: the last solve's, else the group's
    (solved, or known focal, or the guess of photos.py) with the principal point centred."""
    if photo.solved and photo.K[8] > 0:
        return _K_rows(photo.K)
    group = scene.epipole.groups.get(photo.group)
    W, H = photo.width, photo.height
    if group is not None and group.solved and group.K[8] > 0:
        return _K_rows(group.K)
    if group is not None and group.focal_px > 0:
        f = group.focal_px
    elif group is not None and group.focal_mm > 0:
        f = group.focal_mm / group.sensor_width_mm * max(W, H)
    else:
        f = photos_module.FOCAL_GUESS * max(W, H)
    return [[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]]


def _sensor_width(scene, photo):
    group = scene.epipole.groups.get(photo.group)
    return group.sensor_width_mm if group is not None else photos_module.FULL_FRAME_LONG_SIDE_MM


def look_through(context, photo):
    """Make ``photo``'s camera the scene camera with the render settings (resolution, 100 %,
    pixel aspect) and camera intrinsics (lens, sensor, shift) that line the camera view up
    with the photo. Frame :data:`MARK_FRAME` so the camera background shows this photo. The
    camera's pose is left as it is. Returns the solver's warnings."""
    scene = context.scene
    obj = photo.camera
    if obj is None or obj.type != "CAMERA":
        raise EpipoleError(f"photo {photo.name!r} has no camera object; import it again")
    bc = _blender_camera()
    solver = _solver()
    if obj.data.type == "ORTHO":
        settings = {
            "resolution_x": photo.width, "resolution_y": photo.height, "resolution_percentage": 100,
            "pixel_aspect_x": photo.pixel_aspect_x, "pixel_aspect_y": photo.pixel_aspect_y, "warnings": [],
        }
        data_keys = ()
    else:
        try:
            settings = bc.blender_intrinsics_from_K(photo_K(scene, photo), photo.width, photo.height,
                                                    sensor_width=_sensor_width(scene, photo))
        except solver.SolverError as exc:
            raise EpipoleError(f"photo {photo.name!r}: {exc}") from exc
        data_keys = bc.CAMERA_DATA_KEYS
    for key in data_keys:
        setattr(obj.data, key, settings[key])
    for key in bc.RENDER_KEYS:
        setattr(scene.render, key, settings[key])
    scene.camera = obj
    scene.frame_current = MARK_FRAME
    wm = context.window_manager
    for window in getattr(wm, "windows", ()):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.spaces.active.region_3d.view_perspective = "CAMERA"
    context.view_layer.update()
    return settings["warnings"]


# --------------------------------------------------------------------------- results


def _read_result(result):
    if hasattr(result, "to_json"):
        return result.to_json()
    if isinstance(result, (str, os.PathLike)):
        with open(result, encoding="utf-8") as fh:
            return json.load(fh)
    return result


def _points_collection(scene):
    parent = photos_module.epipole_collection(scene)
    coll = bpy.data.collections.get(POINTS_COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(POINTS_COLLECTION)
    if parent.children.get(coll.name) is None:
        parent.children.link(coll)
    return coll


def _write_tracking_camera(photo, K, dist, sensor_mm):
    """Intrinsics and radial distortion onto the photo's clip's tracking camera (see module
    docstring for Blender's units). Returns a warning or None."""
    clip = photo.clip
    if clip is None:
        return None
    W, H = photo.width, photo.height
    tcam = clip.tracking.camera
    tcam.units = "PIXELS"
    tcam.sensor_width = sensor_mm * W / max(W, H)
    tcam.focal_length_pixels = K[0][0]
    tcam.principal_point_pixels = (K[0][2], H - K[1][2])
    d = list(dist or ()) + [0.0] * 5
    tcam.distortion_model = "POLYNOMIAL"
    tcam.k1, tcam.k2, tcam.k3 = d[0], d[1], d[4]
    # The camera's background shows the clip undistorted by these values, so that the
    # pinhole Blender camera lines up with it.
    obj = photo.camera
    if obj is not None and obj.type == "CAMERA":
        for bg in obj.data.background_images:
            if bg.source == "MOVIE_CLIP" and bg.clip == clip:
                bg.clip_user.use_render_undistorted = any(d)
    if abs(d[2]) + abs(d[3]) > 0:
        return (f"photo {photo.name!r}: tangential distortion p1, p2 = {d[2]:.3g}, {d[3]:.3g} was not written "
                "to the clip's tracking camera (Blender's polynomial model has k1..k3 only)")
    return None


def place_point(scene, point, xyz):
    """Mark ``point`` solved at ``xyz`` and create or move its empty in ``Epipole Points``."""
    point.solved = True
    point.xyz = xyz
    empty = point.empty
    if empty is None or bpy.data.objects.get(empty.name) is None:
        empty = bpy.data.objects.new(point.name, None)
        empty.empty_display_type = "PLAIN_AXES"
        empty.empty_display_size = 0.05
        _points_collection(scene).objects.link(empty)
        point.empty = empty
    empty.location = xyz
    return empty


def apply_result(context, result_json):
    """Apply a contract result (dict, path or an object with ``to_json()``) to the scene.

    Places each solved photo's camera (pose, lens, sensor, shift via
    ``solver.blender_camera``; orthographic if the result has ``A``), creates or moves one
    empty per solved point in the ``Epipole Points`` collection (named after the point),
    writes intrinsics and radial distortion to each photo's clip tracking camera, and stores
    RMS values, residuals and warnings in ``scene.epipole``. All camera conversions are done
    before anything changes: an error (:class:`EpipoleError`, naming the photo) leaves the
    scene as it was. Returns the list of warnings.
    """
    doc = _read_result(result_json)
    if not isinstance(doc, dict) or doc.get("format") != "epipole-result":
        raise EpipoleError('not an Epipole result: expected "format": "epipole-result"')
    scene = context.scene
    ep = scene.epipole
    bc = _blender_camera()
    solver = _solver()
    warnings = list((doc.get("summary") or {}).get("warnings") or [])
    plans = []  # (photo, settings, data keys, K, dist)
    for entry in doc.get("photos") or []:
        photo = ep.photos.get(entry.get("name"))
        if photo is None:
            warnings.append(f"photo {entry.get('name')!r} of the result is not in the scene; skipped")
            continue
        if not entry.get("solved"):
            plans.append((photo, None, (), None, None, entry.get("rms")))
            continue
        try:
            if entry.get("A") is not None:
                settings = bc.blender_ortho_from_affine(entry["A"], photo.width, photo.height)
                keys, K, dist = bc.ORTHO_CAMERA_DATA_KEYS, None, None
            else:
                K, dist = entry["K"], tuple(entry.get("dist") or ())
                camera = solver.Camera(K, entry["R"], entry["t"], dist, photo.width, photo.height)
                settings = bc.blender_camera_settings(camera, sensor_width=_sensor_width(scene, photo))
                keys = bc.CAMERA_DATA_KEYS
        except (solver.SolverError, KeyError, TypeError, ValueError) as exc:
            raise EpipoleError(f"photo {photo.name!r}: the result's camera cannot be used: {exc}") from exc
        if photo.camera is None or photo.camera.type != "CAMERA":
            raise EpipoleError(f"photo {photo.name!r} has no camera object; import it again")
        plans.append((photo, settings, keys, K, dist, entry.get("rms")))

    for photo, settings, keys, K, dist, rms in plans:
        photo.solved = settings is not None
        photo.rms = rms if rms is not None else -1.0
        if settings is None:
            continue
        obj = photo.camera
        for key in keys:
            setattr(obj.data, key, settings[key])
        obj.matrix_world = Matrix([list(row) for row in settings["matrix_world"]])
        photo.pixel_aspect_x, photo.pixel_aspect_y = settings["pixel_aspect_x"], settings["pixel_aspect_y"]
        warnings.extend(w for w in settings["warnings"] if "lens distortion" not in w)
        if K is not None:
            photo.K = [v for row in K for v in row]
            photo.dist = (list(dist) + [0.0] * 5)[:5]
            w = _write_tracking_camera(photo, K, dist, _sensor_width(scene, photo))
            if w:
                warnings.append(w)
    for name, cam in (doc.get("cameras") or {}).items():
        group = ep.groups.get(name)
        if group is None or cam.get("fx") is None:
            continue
        group.solved = True
        group.K = (cam["fx"], cam.get("skew") or 0.0, cam["cx"], 0.0, cam["fy"], cam["cy"], 0.0, 0.0, 1.0)
        group.dist = (list(cam.get("dist") or ()) + [0.0] * 5)[:5]

    for entry in doc.get("points") or []:
        name = entry.get("name")
        point = ep.points.get(name) or ep.points.add()
        point.name = name
        xyz = entry.get("xyz")
        point.solved = xyz is not None
        point.rms = entry["rms"] if entry.get("rms") is not None else -1.0
        point.angle_deg = entry["angle_deg"] if entry.get("angle_deg") is not None else -1.0
        if xyz is not None:
            place_point(scene, point, xyz)

    ep.mark_results.clear()
    for m in doc.get("marks") or []:
        item = ep.mark_results.add()
        item.name = f"{m['photo']}/{m['point']}"
        item.photo, item.point = m["photo"], m["point"]
        item.has_residual = m.get("residual") is not None
        if item.has_residual:
            item.residual = m["residual"]
        item.outlier = bool(m.get("outlier"))
    rms = (doc.get("summary") or {}).get("rms")
    ep.rms = rms if rms is not None else -1.0
    ep.solved = any(p.solved for p in ep.photos)
    ep.warnings.clear()
    for w in warnings:
        ep.warnings.add().name = str(w)
    context.view_layer.update()
    return warnings


def solve_scene(context, progress=None, cancel=None):
    """Run the solver on the scene's project; returns the result document (a dict).

    ``solver.reconstruct.reconstruct`` when that module exists, else
    ``solver.two_view.solve_two_view`` (two photos). Raises ``solver.SolverError`` as the
    solver does; does not change the scene (call :func:`apply_result` with the result).
    """
    project = project_from_scene(context)
    package = __package__.rpartition(".")[0]
    if importlib.util.find_spec(f"{package}.solver.reconstruct") is not None:
        from ..solver.reconstruct import reconstruct

        result = reconstruct(project, progress=progress, cancel=cancel)
    else:
        from ..solver.two_view import solve_two_view

        result = solve_two_view(project)
    return result.to_json()


# --------------------------------------------------------------------------- points


def _tracks_named(scene, name):
    """``[(photo, track)]`` of the tracks called ``name``."""
    found = []
    for photo in scene.epipole.photos:
        if photo.clip is not None:
            track = photo.clip.tracking.tracks.get(name)
            if track is not None:
                found.append((photo, track))
    return found


def _rename_references(ep, old, new):
    for c in ep.constraints:
        for attr in ("point_a", "point_b", "point_c"):
            if getattr(c, attr) == old:
                setattr(c, attr, new)
    if ep.active_point == old:
        ep.active_point = new


def rename_point(scene, old, new):
    """Rename point ``old`` to ``new`` in every photo (tracks), the project and constraints."""
    ep = scene.epipole
    new = new.strip()
    if not new:
        raise EpipoleError("a point needs a name; type one")
    tracks = _tracks_named(scene, old)
    if not tracks and ep.points.get(old) is None:
        raise EpipoleError(f"point {old!r} does not exist")
    if new == old:
        return
    if _tracks_named(scene, new) or ep.points.get(new) is not None:
        raise EpipoleError(f"point {new!r} already exists; use Merge to join {old!r} into it")
    for _, track in tracks:
        track.name = new
    point = ep.points.get(old)
    if point is not None:
        point.name = new
        if point.empty is not None:
            point.empty.name = new
    _rename_references(ep, old, new)


def merge_points(scene, source, target):
    """Join point ``source`` into ``target``: its marks become marks of ``target``. Fails,
    naming the photo, if a photo marks both."""
    ep = scene.epipole
    if source == target:
        raise EpipoleError(f"cannot merge point {source!r} with itself; pick two different points")
    src_tracks = _tracks_named(scene, source)
    if not src_tracks and ep.points.get(source) is None:
        raise EpipoleError(f"point {source!r} does not exist")
    if not _tracks_named(scene, target) and ep.points.get(target) is None:
        raise EpipoleError(f"point {target!r} does not exist")
    both = [photo.name for photo, _ in src_tracks if photo.clip.tracking.tracks.get(target) is not None]
    if both:
        raise EpipoleError(
            f"points {source!r} and {target!r} are both marked on photo{'s' if len(both) > 1 else ''} "
            f"{', '.join(map(repr, both))}; delete one of the two marks there first"
        )
    for _, track in src_tracks:
        track.name = target
    src = ep.points.get(source)
    if src is not None:
        dst = ep.points.get(target)
        if dst is None:
            dst = ep.points.add()
            dst.name = target
        if src.use_control and not dst.use_control:
            dst.use_control, dst.control = True, src.control
        if src.empty is not None:
            bpy.data.objects.remove(src.empty)
        ep.points.remove(ep.points.find(source))
    _rename_references(ep, source, target)


def solve_photos(context, project, photo_dir=None, progress=None, cancel=None):
    """The whole batch workflow on ``context.scene``, for scripts: load the project (dict or
    path; photos found in ``photo_dir`` are imported), solve (:func:`solve_scene`), apply the
    result (:func:`apply_result`) and look through the first solved photo. Returns the result
    document. Raises :class:`EpipoleError` or ``solver.SolverError``."""
    load_project_into_scene(context, project, photo_dir=photo_dir)
    result = solve_scene(context, progress=progress, cancel=cancel)
    apply_result(context, result)
    solved = [p for p in context.scene.epipole.photos if p.solved]
    if solved:
        look_through(context, solved[0])
    return result


def read_photo_pixels(photo):
    """The photo's pixels as ``(H, W, 3)`` float32, top row first (Blender stores bottom row
    first, RGBA). Raises :class:`EpipoleError` naming the photo if its file is missing,
    unreadable or not the size the project says."""
    path = bpy.path.abspath(photo.filepath) if photo.filepath else ""
    if not path or not os.path.isfile(path):
        raise EpipoleError(f"photo {photo.name!r}: its file {path!r} is missing; find it or remove the photo")
    try:
        image = bpy.data.images.load(path, check_existing=False)
    except RuntimeError as exc:
        raise EpipoleError(f"photo {photo.name!r} cannot be read: {exc}") from exc
    import numpy as np

    try:
        w, h = image.size
        if (w, h) != (photo.width, photo.height):
            raise EpipoleError(f"photo {photo.name!r}: its file is {w} x {h} pixels but the project says "
                               f"{photo.width} x {photo.height}; import it again")
        channels = image.channels
        buf = np.empty(w * h * channels, dtype=np.float32)
        image.pixels.foreach_get(buf)
    finally:
        bpy.data.images.remove(image)
    rgba = buf.reshape(h, w, channels)[::-1]
    if channels >= 3:
        return np.ascontiguousarray(rgba[:, :, :3])
    return np.ascontiguousarray(np.repeat(rgba[:, :, :1], 3, axis=2))
