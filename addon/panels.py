# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panel View3D > Sidebar > Mocap IK."""

from __future__ import annotations

import bpy


class VIEW3D_PT_mocap_ik(bpy.types.Panel):
    """Mocap IK main panel."""

    bl_label = "Mocap IK"
    bl_idname = "VIEW3D_PT_mocap_ik"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap IK"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = context.object
        if obj is None or obj.type != 'ARMATURE':
            layout.label(text="Select an armature", icon='INFO')
            return
        settings = obj.mocap_ik
        layout.prop(settings, "chain")
        layout.prop(settings, "target")


classes = (VIEW3D_PT_mocap_ik,)

register, unregister = bpy.utils.register_classes_factory(classes)
