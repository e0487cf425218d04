"""Sidebar panels: the 3D viewport (N panel, tab "Epipole": photos, groups, project files) and
the Movie Clip Editor (tab "Epipole": points with the number of photos marking each, rename,
merge, next/previous photo).

Drawing never writes data (Blender forbids it); counts are computed from the tracks at draw
time, so they are always current.
"""

import bpy

from . import metadata


def _project(context):
    return getattr(context.scene, "epipole", None)


class _Sidebar:
    """The attributes every Epipole panel shares: a sidebar tab of its own (mixin, before Panel)."""

    bl_region_type = "UI"
    bl_category = "Epipole"


class _ViewportSection(_Sidebar):
    """A section of the 3D viewport panel (under EPIPOLE_PT_main)."""

    bl_space_type = "VIEW_3D"
    bl_parent_id = "EPIPOLE_PT_main"


class _ClipSidebar(_Sidebar):
    bl_space_type = "CLIP_EDITOR"


class EPIPOLE_PT_main(_Sidebar, bpy.types.Panel):
    """Entry point of the add-on in the 3D viewport sidebar."""

    bl_idname = "EPIPOLE_PT_main"
    bl_label = "Epipole"
    bl_space_type = "VIEW_3D"

    def draw(self, context):
        layout = self.layout
        layout.label(text=f"Epipole {metadata.version()}")
        ep = _project(context)
        if ep is None or not ep.photos:
            layout.label(text="No project yet")
            return
        text = f"{len(ep.photos)} photos, {len(ep.groups)} groups, {len(ep.points)} points"
        if ep.solved and ep.rms >= 0:
            text += f", RMS {ep.rms:.3f} px"
        layout.label(text=text)


class EPIPOLE_UL_photos(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.name, icon="IMAGE_DATA")
        row.label(text=f"{item.width}x{item.height}")
        row.label(text=item.group)
        if item.solved and item.rms >= 0:
            row.label(text=f"{item.rms:.2f} px")


class EPIPOLE_PT_photos(_ViewportSection, bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_photos"
    bl_label = "Photos"

    def draw(self, context):
        layout = self.layout
        ep = _project(context)
        layout.operator("epipole.import_photos", icon="IMPORT")
        if ep is None or not ep.photos:
            return
        layout.template_list("EPIPOLE_UL_photos", "", ep, "photos", ep, "active_photo_index", rows=4)
        if 0 <= ep.active_photo_index < len(ep.photos):
            photo = ep.photos[ep.active_photo_index]
            layout.operator("epipole.look_through_photo", icon="VIEW_CAMERA").photo = photo.name
            col = layout.column()
            row = col.row(align=True)
            row.prop_search(photo, "group", ep, "groups", text="Group")
            row.operator("epipole.new_group", text="", icon="ADD").photo = photo.name
            col.prop(photo, "orthographic")
            group = ep.groups.get(photo.group)
            if group is not None:
                box = layout.box()
                box.label(text=f"Group {group.name}")
                box.prop(group, "model")
                box.prop(group, "focal_px")
                box.prop(group, "sensor_width_mm")
                row = box.row(align=True)
                row.prop(group, "fix_focal", text="Focal", toggle=True)
                row.prop(group, "fix_principal_point", text="Principal point", toggle=True)
                row.prop(group, "fix_distortion", text="Distortion", toggle=True)
                if group.focal_source:
                    box.label(text=f"Lens: {group.focal_source}")


class EPIPOLE_PT_project_files(_ViewportSection, bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_project_files"
    bl_label = "Project File"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        row = self.layout.row(align=True)
        row.operator("epipole.load_project", icon="FILE_FOLDER", text="Load")
        row.operator("epipole.save_project", icon="FILE_TICK", text="Save")
        self.layout.operator("epipole.load_result", icon="IMPORT", text="Apply Result File")


class EPIPOLE_PT_clip_points(_ClipSidebar, bpy.types.Panel):
    """Points of the project in the Movie Clip Editor sidebar."""

    bl_idname = "EPIPOLE_PT_clip_points"
    bl_label = "Epipole Points"

    def draw(self, context):
        from . import bridge  # not at module level: keeps import of this module light

        layout = self.layout
        ep = _project(context)
        if ep is None or not ep.photos:
            layout.label(text="No photos: import some in the 3D viewport")
            return
        row = layout.row(align=True)
        row.operator("epipole.previous_photo", text="Previous", icon="TRIA_LEFT")
        row.operator("epipole.next_photo", text="Next", icon="TRIA_RIGHT")
        space = context.space_data
        clip = getattr(space, "clip", None)
        current = next((p for p in ep.photos if clip is not None and p.clip == clip), None)
        layout.label(text=f"Photo: {current.name}" if current else "This clip is not an Epipole photo")
        if context.scene.frame_current != bridge.MARK_FRAME:
            layout.label(text=f"Marks count on frame {bridge.MARK_FRAME} only", icon="ERROR")
        if ep.active_point:
            layout.label(text=f"Active point: {ep.active_point}")
        counts = bridge.point_mark_counts(context.scene)
        if not counts:
            layout.label(text="No points: Ctrl+click to mark one")
        col = layout.column(align=True)
        for name, count in counts.items():
            row = col.row(align=True)
            op = row.operator("epipole.select_point", text=name, depress=(name == ep.active_point))
            op.point = name
            row.label(text=f"{count} photo{'s' if count != 1 else ''}")
            row.operator("epipole.rename_point", text="", icon="GREASEPENCIL").point = name
            if ep.active_point and name != ep.active_point:
                op = row.operator("epipole.merge_points", text="", icon="AUTOMERGE_ON")
                op.source, op.target = name, ep.active_point
        layout.prop(ep.settings, "show_overlays")


# --------------------------------------------------------------------------- solve


def _draw_solve(layout, context):
    """Solve button, RMS, per-photo and per-point RMS, worst marks, warnings, frame tools."""
    import math

    ep = _project(context)
    if ep is None or not ep.photos:
        layout.label(text="No photos: import some first")
        return
    row = layout.row(align=True)
    row.operator("epipole.solve", icon="CAMERA_DATA")
    row.prop(ep.settings, "point_display", text="")
    if ep.solved:
        layout.label(text=f"Overall RMS: {ep.rms:.3f} px" if ep.rms >= 0 else "Overall RMS: -")
        box = layout.box()
        box.label(text="Photos")
        col = box.column(align=True)
        for photo in ep.photos:
            row = col.row(align=True)
            row.label(text=photo.name, icon="IMAGE_DATA")
            row.label(text=f"{photo.rms:.2f} px" if photo.solved and photo.rms >= 0 else "not solved")
        box = layout.box()
        box.label(text="Points")
        col = box.column(align=True)
        for point in ep.points:
            row = col.row(align=True)
            row.label(text=point.name)
            row.label(text=f"{point.rms:.2f} px" if point.solved and point.rms >= 0 else "not solved")
        marks = [m for m in ep.mark_results if m.has_residual]
        marks.sort(key=lambda m: -math.hypot(*m.residual))
        if marks and ep.settings.worst_marks_shown:
            box = layout.box()
            box.label(text="Worst marks")
            col = box.column(align=True)
            for m in marks[: ep.settings.worst_marks_shown]:
                err = math.hypot(*m.residual)
                text = f"{m.point} on {m.photo}: {err:.2f} px" + (" (outlier)" if m.outlier else "")
                op = col.operator("epipole.show_mark", text=text, icon="ERROR" if m.outlier else "TRACKER")
                op.photo, op.point = m.photo, m.point
    if ep.warnings:
        box = layout.box()
        box.label(text="Warnings", icon="ERROR")
        col = box.column(align=True)
        for w in ep.warnings:
            col.label(text=w.name)
    box = layout.box()
    box.label(text="Frame and scale (next solve)")
    grid = box.grid_flow(columns=2, align=True)
    grid.operator("epipole.set_origin", icon="OBJECT_ORIGIN")
    grid.operator("epipole.set_axis", icon="EMPTY_ARROWS")
    grid.operator("epipole.set_floor", icon="MESH_PLANE")
    grid.operator("epipole.set_distance", icon="DRIVER_DISTANCE")
    grid.operator("epipole.set_control_point", icon="EMPTY_AXIS")
    grid.operator("epipole.clear_frame", icon="X")
    for c in ep.constraints:
        names = [n for n in (c.point_a, c.point_b, c.point_c) if n]
        extra = f" = {c.value:g}" if c.type == "distance" else (f" along {c.axis}" if c.type == "axis" else "")
        box.label(text=f"{c.type}: {', '.join(names)}{extra}")
    known = [p for p in ep.points if p.use_control]
    for p in known:
        box.label(text=f"known {p.name}: ({p.control[0]:.3g}, {p.control[1]:.3g}, {p.control[2]:.3g})")


class EPIPOLE_PT_solve(_ViewportSection, bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_solve"
    bl_label = "Solve"

    def draw(self, context):
        _draw_solve(self.layout, context)


class EPIPOLE_PT_clip_solve(_ClipSidebar, bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_clip_solve"
    bl_label = "Epipole Solve"

    def draw(self, context):
        ep = _project(context)
        if ep is not None:
            row = self.layout.row(align=True)
            row.prop(ep.settings, "show_overlays")
            sub = row.row(align=True)
            sub.active = ep.settings.show_overlays
            sub.prop(ep.settings, "show_epipolar_lines", text="Lines")
            sub.prop(ep.settings, "show_residuals", text="Residuals")
        _draw_solve(self.layout, context)


# --------------------------------------------------------------------------- panorama


def _draw_panorama(layout, context):
    """Build Panorama: the rotating set, projection and size, options, the last residual."""
    ep = _project(context)
    if ep is None or not ep.photos:
        layout.label(text="No photos: import some first")
        return
    pano = ep.panorama
    box = layout.box()
    marked = [p for p in ep.photos if p.in_panorama]
    box.label(text=f"Rotating set: {len(marked)} marked photos" if marked else "Rotating set: all photos")
    col = box.column(align=True)
    for photo in ep.photos:
        col.prop(photo, "in_panorama", text=photo.name)
    layout.prop(pano, "projection")
    row = layout.row(align=True)
    row.prop(pano, "width")
    row.prop(pano, "height")
    layout.prop(pano, "blend")
    layout.prop(pano, "exposure")
    sub = layout.row()
    sub.active = pano.projection == "EQUIRECTANGULAR"
    sub.prop(pano, "set_world")
    layout.prop(pano, "filepath")
    layout.operator("epipole.build_panorama", icon="IMAGE_BACKGROUND")
    if pano.solved:
        layout.label(text=f"Residual: {pano.rms:.3f} px RMS, focal {pano.focal_px:.1f} px")
        if pano.parallax:
            layout.label(text="Not a pure rotation (parallax or wrong marks)", icon="ERROR")
        for w in pano.warnings:
            layout.label(text=w.name)


class EPIPOLE_PT_panorama(_ViewportSection, bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_panorama"
    bl_label = "Panorama"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        _draw_panorama(self.layout, context)


# --------------------------------------------------------------------------- surfaces


class EPIPOLE_PT_surfaces(_ViewportSection, bpy.types.Panel):
    """Meshes from the solved points and textures baked from the photos (addon/surfaces.py)."""

    bl_idname = "EPIPOLE_PT_surfaces"
    bl_label = "Surfaces"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        ep = _project(context)
        if ep is None or not ep.solved:
            layout.label(text="Solve the cameras first")
        col = layout.column(align=True)
        col.operator("epipole.delaunay_mesh", icon="MESH_DATA")
        col.operator("epipole.planar_face", icon="MESH_PLANE")
        col.operator("epipole.join_faces", icon="AUTOMERGE_ON")
        col.operator("epipole.place_on_plane", icon="SNAP_FACE")
        col.operator("epipole.bake_texture", icon="TEXTURE")


classes = (
    EPIPOLE_PT_main,
    EPIPOLE_UL_photos,
    EPIPOLE_PT_photos,
    EPIPOLE_PT_project_files,
    EPIPOLE_PT_clip_points,
    EPIPOLE_PT_solve,
    EPIPOLE_PT_clip_solve,
    EPIPOLE_PT_panorama,
    EPIPOLE_PT_surfaces,
)

register, unregister = bpy.utils.register_classes_factory(classes)
