"""Operators of the artist's workflow; each is usable from Python through ``execute()``.

Every operator is one undo step (``{'REGISTER', 'UNDO'}``). On bad input it reports the
problem with ``self.report({'ERROR'}, ...)`` naming the photo or point and returns
``{'CANCELLED'}`` with the scene unchanged (from Python: ``RuntimeError('Error: ...')``).
None of them needs Object mode (they change data, not the active object's mesh) and none
touches the scene's unit settings.
"""

import os

import bpy
from bpy.props import CollectionProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from .errors import EpipoleError
from .properties import MARK_FRAME

# ``bridge`` and ``photos`` are imported inside execute(): enabling the add-on then compiles
# and runs only the modules that register classes (the budget is 100 ms; see test_register).

_PHOTO_FILTER = "*.jpg;*.jpeg;*.png;*.tif;*.tiff;*.JPG;*.JPEG;*.PNG;*.TIF;*.TIFF"


def _report_warnings(op, warnings):
    for w in warnings:
        op.report({"WARNING"}, w)


def _photo_by_name_or_active(context, name):
    ep = context.scene.epipole
    if name:
        photo = ep.photos.get(name)
        if photo is None:
            raise EpipoleError(f"photo {name!r} is not in the Epipole project")
        return photo
    if not ep.photos:
        raise EpipoleError("the Epipole project has no photos; import some first")
    return ep.photos[min(max(ep.active_photo_index, 0), len(ep.photos) - 1)]


class EPIPOLE_OT_import_photos(bpy.types.Operator, ImportHelper):
    """Import photos (JPEG, PNG, TIFF): one camera and one clip per photo"""

    bl_idname = "epipole.import_photos"
    bl_label = "Import Photos"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default=_PHOTO_FILTER, options={"HIDDEN"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})

    def execute(self, context):
        from . import photos

        if self.files and any(f.name for f in self.files):
            directory = self.directory or os.path.dirname(self.filepath)
            paths = [os.path.join(directory, f.name) for f in self.files if f.name]
        elif self.filepath and not os.path.isdir(bpy.path.abspath(self.filepath)):
            paths = [self.filepath]
        else:
            paths = []
        try:
            names, warnings = photos.import_photos(context, paths)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _report_warnings(self, warnings)
        self.report({"INFO"}, f"imported {len(names)} photo{'s' if len(names) != 1 else ''}")
        return {"FINISHED"}


class EPIPOLE_OT_look_through_photo(bpy.types.Operator):
    """Look through this photo's camera: scene camera, resolution and pixel aspect of the photo"""

    bl_idname = "epipole.look_through_photo"
    bl_label = "Look Through Photo"
    bl_options = {"REGISTER", "UNDO"}

    photo: StringProperty(name="Photo", description="Photo name; empty = the active photo")

    def execute(self, context):
        from . import bridge

        try:
            photo = _photo_by_name_or_active(context, self.photo)
            warnings = bridge.look_through(context, photo)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _report_warnings(self, warnings)
        return {"FINISHED"}


class EPIPOLE_OT_load_project(bpy.types.Operator, ImportHelper):
    """Load an Epipole project file (JSON): photos, points, marks and constraints"""

    bl_idname = "epipole.load_project"
    bl_label = "Load Epipole Project"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    photo_dir: StringProperty(name="Photo folder", subtype="DIR_PATH",
                              description="Where the photos are (default: as the project file says)")

    def execute(self, context):
        from . import bridge

        try:
            summary = bridge.load_project_into_scene(context, bpy.path.abspath(self.filepath),
                                                     photo_dir=bpy.path.abspath(self.photo_dir) or None)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _report_warnings(self, summary["warnings"])
        self.report({"INFO"}, f"loaded {summary['marks']} marks, imported {len(summary['photos_imported'])} photos")
        return {"FINISHED"}


class EPIPOLE_OT_save_project(bpy.types.Operator, ExportHelper):
    """Save the Epipole project (photos, points, marks, constraints) as JSON"""

    bl_idname = "epipole.save_project"
    bl_label = "Save Epipole Project"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        from . import bridge

        try:
            doc = bridge.save_project_file(context, bpy.path.abspath(self.filepath))
        except OSError as exc:
            self.report({"ERROR"}, f"cannot write {self.filepath!r}: {exc.strerror}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"saved {len(doc['photos'])} photos and {len(doc['marks'])} marks")
        return {"FINISHED"}


class EPIPOLE_OT_load_result(bpy.types.Operator, ImportHelper):
    """Apply a solver result file (JSON): place cameras and points, store residuals"""

    bl_idname = "epipole.load_result"
    bl_label = "Load Epipole Result"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        from . import bridge

        path = bpy.path.abspath(self.filepath)
        try:
            warnings = bridge.apply_result(context, path)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except (OSError, ValueError) as exc:
            self.report({"ERROR"}, f"cannot read the result file {path!r}: {exc}")
            return {"CANCELLED"}
        _report_warnings(self, warnings)
        return {"FINISHED"}


class EPIPOLE_OT_new_group(bpy.types.Operator):
    """Put this photo in an intrinsics group of its own (a copy of its current group)"""

    bl_idname = "epipole.new_group"
    bl_label = "New Intrinsics Group"
    bl_options = {"REGISTER", "UNDO"}

    photo: StringProperty(name="Photo", description="Photo name; empty = the active photo")
    name: StringProperty(name="Group name", description="Empty = the photo's name")

    def execute(self, context):
        ep = context.scene.epipole
        try:
            photo = _photo_by_name_or_active(context, self.photo)
            name = self.name.strip() or photo.name
            if ep.groups.get(name) is not None:
                raise EpipoleError(f"intrinsics group {name!r} already exists; pick another name")
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        old = ep.groups.get(photo.group)
        group = ep.groups.add()
        if old is not None:
            for prop in old.bl_rna.properties:
                if not prop.is_readonly and prop.identifier not in {"name", "rna_type"}:
                    setattr(group, prop.identifier, getattr(old, prop.identifier))
        group.name = name
        photo.group = name
        return {"FINISHED"}


class EPIPOLE_OT_rename_point(bpy.types.Operator):
    """Rename a point in every photo"""

    bl_idname = "epipole.rename_point"
    bl_label = "Rename Point"
    bl_options = {"REGISTER", "UNDO"}

    point: StringProperty(name="Point")
    new_name: StringProperty(name="New name")

    def invoke(self, context, event):
        if not self.new_name:
            self.new_name = self.point
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from . import bridge

        try:
            bridge.rename_point(context.scene, self.point, self.new_name)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class EPIPOLE_OT_merge_points(bpy.types.Operator):
    """Merge a point into another: its marks become the other point's"""

    bl_idname = "epipole.merge_points"
    bl_label = "Merge Points"
    bl_options = {"REGISTER", "UNDO"}

    source: StringProperty(name="Merge", description="The point that disappears")
    target: StringProperty(name="Into", description="The point that stays")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from . import bridge

        try:
            bridge.merge_points(context.scene, self.source, self.target)
        except EpipoleError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class _StepPhoto:
    """Show the next (previous) photo in this Clip Editor, keeping the active point."""

    bl_options = {"REGISTER", "UNDO"}
    step = 1

    @classmethod
    def poll(cls, context):
        space = context.space_data
        return space is not None and space.type == "CLIP_EDITOR" and len(context.scene.epipole.photos) > 0

    def execute(self, context):
        ep = context.scene.epipole
        space = context.space_data
        photos_with_clip = [p for p in ep.photos if p.clip is not None]
        if not photos_with_clip:
            self.report({"ERROR"}, "no photo of the Epipole project has a clip; import the photos again")
            return {"CANCELLED"}
        clip = space.clip
        active = clip.tracking.tracks.active if clip is not None else None
        if active is not None:
            ep.active_point = active.name
        current = next((i for i, p in enumerate(photos_with_clip) if p.clip == clip), -1 if self.step > 0 else 0)
        photo = photos_with_clip[(current + self.step) % len(photos_with_clip)]
        space.clip = photo.clip
        ep.active_photo_index = ep.photos.find(photo.name)
        context.scene.frame_current = MARK_FRAME
        tracks = photo.clip.tracking.tracks
        track = tracks.get(ep.active_point) if ep.active_point else None
        if track is not None:
            for t in tracks:
                t.select = False
            track.select = True
            tracks.active = track
        return {"FINISHED"}


class EPIPOLE_OT_next_photo(_StepPhoto, bpy.types.Operator):
    """Show the next photo in this Clip Editor, keeping the active point"""

    bl_idname = "epipole.next_photo"
    bl_label = "Next Photo"
    step = 1


class EPIPOLE_OT_previous_photo(_StepPhoto, bpy.types.Operator):
    """Show the previous photo in this Clip Editor, keeping the active point"""

    bl_idname = "epipole.previous_photo"
    bl_label = "Previous Photo"
    step = -1


class EPIPOLE_OT_select_point(bpy.types.Operator):
    """Make this point the active one (and the active track where this photo marks it)"""

    bl_idname = "epipole.select_point"
    bl_label = "Select Point"
    bl_options = {"REGISTER", "UNDO"}

    point: StringProperty(name="Point")

    def execute(self, context):
        ep = context.scene.epipole
        ep.active_point = self.point
        space = context.space_data
        if space is not None and space.type == "CLIP_EDITOR" and space.clip is not None:
            tracks = space.clip.tracking.tracks
            track = tracks.get(self.point)
            if track is not None:
                for t in tracks:
                    t.select = False
                track.select = True
                tracks.active = track
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(EPIPOLE_OT_import_photos.bl_idname, text="Photos (Epipole)")


classes = (
    EPIPOLE_OT_import_photos,
    EPIPOLE_OT_look_through_photo,
    EPIPOLE_OT_load_project,
    EPIPOLE_OT_save_project,
    EPIPOLE_OT_load_result,
    EPIPOLE_OT_new_group,
    EPIPOLE_OT_rename_point,
    EPIPOLE_OT_merge_points,
    EPIPOLE_OT_next_photo,
    EPIPOLE_OT_previous_photo,
    EPIPOLE_OT_select_point,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    _unregister_classes()
