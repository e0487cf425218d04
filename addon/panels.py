"""Sidebar panels of the 3D viewport (N panel, tab "Epipole")."""

import bpy

from . import metadata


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
        layout.label(text="No project yet")


classes = (EPIPOLE_PT_main,)

register, unregister = bpy.utils.register_classes_factory(classes)
