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


class EPIPOLE_PT_main(bpy.types.Panel):
    """Entry point of the add-on in the 3D viewport sidebar."""

    bl_idname = "EPIPOLE_PT_main"
    bl_label = "Epipole"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Epipole"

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


class EPIPOLE_PT_photos(bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_photos"
    bl_label = "Photos"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Epipole"
    bl_parent_id = "EPIPOLE_PT_main"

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


class EPIPOLE_PT_project_files(bpy.types.Panel):
    bl_idname = "EPIPOLE_PT_project_files"
    bl_label = "Project File"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Epipole"
    bl_parent_id = "EPIPOLE_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        row = self.layout.row(align=True)
        row.operator("epipole.load_project", icon="FILE_FOLDER", text="Load")
        row.operator("epipole.save_project", icon="FILE_TICK", text="Save")
        self.layout.operator("epipole.load_result", icon="IMPORT", text="Apply Result File")


class EPIPOLE_PT_clip_points(bpy.types.Panel):
    """Points of the project in the Movie Clip Editor sidebar."""

    bl_idname = "EPIPOLE_PT_clip_points"
    bl_label = "Epipole Points"
    bl_space_type = "CLIP_EDITOR"
    bl_region_type = "UI"
    bl_category = "Epipole"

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


classes = (EPIPOLE_PT_main, EPIPOLE_UL_photos, EPIPOLE_PT_photos, EPIPOLE_PT_project_files, EPIPOLE_PT_clip_points)

register, unregister = bpy.utils.register_classes_factory(classes)
