"""Solve cameras: the ``epipole.solve`` operator, showing a mark, and how solved points appear.

``epipole.solve`` builds the project from the scene (``bridge.project_from_scene``), runs
``solver.reconstruct`` and applies the result (``bridge.apply_result``: cameras, lens, sensor,
shift, distortion on the clips' tracking cameras, residuals, warnings), as one undo step.

* ``execute()`` (Python, scripts, background mode) solves in the calling thread with the
  window manager's progress bar (a no-op headless).
* ``invoke()`` in the UI is modal (``addon/jobs.py``): the project document is built on the main
  thread, the solver (pure NumPy/SciPy, it never touches Blender data) runs in a worker thread,
  and a timer updates the progress bar and the status text; Esc or right-click cancels (the
  solver polls ``cancel()`` between stages and in bundle adjustment). The result is applied
  on the main thread when the worker ends. ``'INVOKE_DEFAULT'`` cannot run modal in
  background mode, so ``invoke`` falls back to ``execute`` there.

A solver error (``SolverError``: its message names the photo or point) is reported with
``self.report({'ERROR'}, ...)`` and the operator returns ``{'CANCELLED'}`` before anything
in the scene has changed: the result is applied only after the solve succeeded, and
``apply_result`` checks every camera before writing any.

Points appear as empties named after them (what ``apply_result`` makes) or, with
``settings.point_display == 'POINT_CLOUD'``, as one mesh object :data:`POINT_CLOUD_NAME`
with a vertex per solved point, a vertex group per point (its name) and a string attribute
``point_name`` (the point's name per vertex).
"""

import bpy
from bpy.props import StringProperty

from .errors import EpipoleError
from .jobs import ModalJobOperator, WorkerJob, run_in_place
from .properties import MARK_FRAME

POINT_CLOUD_NAME = "Epipole Point Cloud"
POINT_NAME_ATTRIBUTE = "point_name"


# --------------------------------------------------------------------------- point display


def _remove_point_empties(ep):
    for point in ep.points:
        empty = point.empty
        if empty is not None and bpy.data.objects.get(empty.name) is not None:
            bpy.data.objects.remove(empty)
        point.empty = None


def _remove_point_cloud():
    obj = bpy.data.objects.get(POINT_CLOUD_NAME)
    if obj is not None:
        mesh = obj.data if obj.type == "MESH" else None
        bpy.data.objects.remove(obj)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)


def build_point_cloud(scene):
    """One mesh object with a vertex per solved point (replacing an earlier one); returns it.

    Each vertex is named twice: by a vertex group with the point's name (weight 1) and by the
    string attribute :data:`POINT_NAME_ATTRIBUTE` on the point domain.
    """
    from . import bridge

    ep = scene.epipole
    _remove_point_cloud()
    solved = [p for p in ep.points if p.solved]
    mesh = bpy.data.meshes.new(POINT_CLOUD_NAME)
    mesh.from_pydata([tuple(p.xyz) for p in solved], [], [])
    mesh.update()
    obj = bpy.data.objects.new(POINT_CLOUD_NAME, mesh)
    bridge._points_collection(scene).objects.link(obj)
    for i, point in enumerate(solved):
        obj.vertex_groups.new(name=point.name).add([i], 1.0, "REPLACE")
    try:
        attr = mesh.attributes.new(POINT_NAME_ATTRIBUTE, "STRING", "POINT")
        for i, point in enumerate(solved):
            attr.data[i].value = point.name.encode("utf-8")  # a bytes property in 4.5 and 5.0
    except (RuntimeError, TypeError, AttributeError):  # vertex groups still name the points
        pass
    return obj


def show_points(scene):
    """Make the solved points appear as ``settings.point_display`` says (empties made by
    ``apply_result`` are removed for a point cloud, a point cloud for empties)."""
    ep = scene.epipole
    if ep.settings.point_display == "POINT_CLOUD":
        _remove_point_empties(ep)
        build_point_cloud(scene)
    else:
        _remove_point_cloud()


# --------------------------------------------------------------------------- operator


def _finish(op, context, result):
    """Apply a result document; report its warnings. Returns the operator's return set."""
    from . import bridge

    try:
        warnings = bridge.apply_result(context, result)
    except EpipoleError as exc:
        op.report({"ERROR"}, str(exc))
        return {"CANCELLED"}
    show_points(context.scene)
    for w in warnings:
        op.report({"WARNING"}, str(w))
    ep = context.scene.epipole
    solved = sum(p.solved for p in ep.photos)
    rms = f", RMS {ep.rms:.3f} px" if ep.rms >= 0 else ""
    op.report({"INFO"}, f"solved {solved}/{len(ep.photos)} photos, {sum(p.solved for p in ep.points)} points{rms}")
    return {"FINISHED"}


def _precheck(context):
    """Problems the artist can fix before any solving: raises :class:`EpipoleError`."""
    import os

    ep = context.scene.epipole
    if not ep.photos:
        raise EpipoleError("the Epipole project has no photos; import some and mark points first")
    for photo in ep.photos:
        path = bpy.path.abspath(photo.filepath) if photo.filepath else ""
        if not path or not os.path.isfile(path):
            raise EpipoleError(f"photo {photo.name!r}: its file {path!r} is missing; find it or remove the photo")
        if photo.clip is None:
            raise EpipoleError(f"photo {photo.name!r} has no clip (its marks are lost); import it again")


class EPIPOLE_OT_solve(ModalJobOperator, bpy.types.Operator):
    """Solve the cameras and points from the marks (Esc cancels)"""

    bl_idname = "epipole.solve"
    bl_label = "Solve Cameras"
    bl_options = {"REGISTER", "UNDO"}
    job_verb = "solving"

    def execute(self, context):
        from . import bridge

        try:
            _precheck(context)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        result = run_in_place(self, context, "solve", lambda progress: bridge.solve_scene(context, progress=progress))
        return {"CANCELLED"} if result is None else _finish(self, context, result)

    # ---- modal path (UI only)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        from . import bridge

        try:
            _precheck(context)
            project = bridge.project_from_scene(context)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self.run_modal(context, SolveJob(project))

    def job_finished(self, context, job):
        return job.finish(self, context)


class SolveJob(WorkerJob):
    """``solver.reconstruct`` of a project document in a worker thread (the modal path of
    ``epipole.solve``; usable headless, which is how it is tested).

    The worker touches no Blender data: the project is a plain dict built beforehand on the
    main thread, and :meth:`finish` applies the result on the main thread. :meth:`cancel` makes
    the solver raise ``Cancelled`` at its next check (between stages, in bundle adjustment).
    """

    def __init__(self, project):
        def work(progress, cancel):
            from ..solver.reconstruct import reconstruct

            return reconstruct(project, progress=progress, cancel=cancel).to_json()

        super().__init__(work, name="epipole-solve")
        self.project = project

    def finish(self, op, context):
        """Report and apply the outcome (main thread, after the worker ended); returns the
        operator's return set. A cancelled or failed solve leaves the scene unchanged."""
        return self.failed(op, "solve") or _finish(op, context, self.result)


# --------------------------------------------------------------------------- show a mark


def find_clip_editor(context):
    """``(window, area, space)`` of a Clip Editor: the current area if it is one, else the
    first open one; None if no Clip Editor is open."""
    area = getattr(context, "area", None)
    if area is not None and area.type == "CLIP_EDITOR":
        return context.window, area, area.spaces.active
    wm = context.window_manager
    for window in getattr(wm, "windows", ()):
        for area in window.screen.areas:
            if area.type == "CLIP_EDITOR":
                return window, area, area.spaces.active
    return None


def select_track(clip, name):
    """Select track ``name`` alone and make it active; returns it or None."""
    tracks = clip.tracking.tracks
    track = tracks.get(name)
    if track is None:
        return None
    for t in tracks:
        t.select = False
    track.select = True
    tracks.active = track
    return track


class EPIPOLE_OT_show_mark(bpy.types.Operator):
    """Show this mark in the Clip Editor: its photo, the track selected and centred"""

    bl_idname = "epipole.show_mark"
    bl_label = "Show Mark"
    bl_options = {"REGISTER"}

    photo: StringProperty(name="Photo")
    point: StringProperty(name="Point")

    def execute(self, context):
        ep = context.scene.epipole
        photo = ep.photos.get(self.photo)
        if photo is None or photo.clip is None:
            self.report({"ERROR"}, f"photo {self.photo!r} is not in the Epipole project (or has no clip)")
            return {"CANCELLED"}
        if select_track(photo.clip, self.point) is None:
            self.report({"ERROR"}, f"photo {self.photo!r} has no mark of point {self.point!r}")
            return {"CANCELLED"}
        ep.active_point = self.point
        ep.active_photo_index = ep.photos.find(photo.name)
        context.scene.frame_current = MARK_FRAME
        found = find_clip_editor(context)
        if found is None:
            self.report({"WARNING"}, f"no Clip Editor is open: open one to see point {self.point!r} on "
                                     f"photo {self.photo!r} (its track is selected)")
            return {"FINISHED"}
        window, area, space = found
        space.clip = photo.clip
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
        if region is not None:
            try:
                with context.temp_override(window=window, area=area, region=region, space_data=space):
                    bpy.ops.clip.view_selected()
            except RuntimeError:  # centring is a convenience; the photo and track are shown
                pass
        return {"FINISHED"}


classes = (EPIPOLE_OT_solve, EPIPOLE_OT_show_mark)

register, unregister = bpy.utils.register_classes_factory(classes)
