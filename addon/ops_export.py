# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH export operator (File > Export > Motion Capture for Mocap IK (.bvh))."""

from __future__ import annotations

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, axis_conversion, orientation_helper

MENU_LABEL = "Motion Capture for Mocap IK (.bvh)"


@orientation_helper(axis_forward='-Z', axis_up='Y')
class MOCAP_IK_OT_export_bvh(bpy.types.Operator, ExportHelper):
    """Export the active armature's motion as a BVH file (exact for clips imported with Mocap IK)"""

    bl_idname = "mocap_ik.export_bvh"
    bl_label = "Export BVH (Mocap IK)"
    bl_options = {'REGISTER', 'PRESET'}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={'HIDDEN'})

    frame_start: IntProperty(
        name="Start Frame",
        description="First scene frame to write (default: the whole imported clip, or the scene's start "
                    "for other armatures)",
        default=1,
    )
    frame_end: IntProperty(
        name="End Frame",
        description="Last scene frame to write (default: the whole imported clip, or the scene's end "
                    "for other armatures)",
        default=250,
    )
    global_scale: FloatProperty(
        name="Scale",
        description="File units per scene unit, for armatures not imported with Mocap IK (those keep the "
                    "source file's units)",
        default=1.0, min=1e-6, max=1e6, soft_min=0.001, soft_max=1000.0, precision=4,
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.object
        if obj is None or obj.type != 'ARMATURE':
            cls.poll_message_set("Select an armature")
            return False
        if obj.mode == 'EDIT':
            cls.poll_message_set("Leave Edit Mode first")
            return False
        return True

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        scene = context.scene
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = scene.frame_start
        if not self.properties.is_property_set("frame_end"):
            self.frame_end = scene.frame_end
        return ExportHelper.invoke(self, context, event)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender.export import export_armature
        from .core.errors import MocapIKError

        props = self.properties
        start = self.frame_start if props.is_property_set("frame_start") else None
        end = self.frame_end if props.is_property_set("frame_end") else None
        # Blender's axes to the file's: the inverse of axis_conversion(from_forward=axis_forward, from_up=axis_up),
        # which importers apply (its default target is Y forward, Z up).
        to_bvh = axis_conversion(from_forward='Y', from_up='Z', to_forward=self.axis_forward, to_up=self.axis_up)
        warnings: list[str] = []

        def report(kind: set[str], message: str) -> None:  # every warning is also kept on the armature
            if 'WARNING' in kind:
                warnings.append(message)
            self.report(kind, message)

        try:
            summary = export_armature(context.scene, context.object, self.filepath, frame_start=start,
                                      frame_end=end, to_bvh=[list(row) for row in to_bvh],
                                      global_scale=self.global_scale, report=report)
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if hasattr(context.object, "mocap_ik"):
            found = context.object.mocap_ik.last_export
            found.mode, found.warnings = summary["mode"], "\n".join(warnings)
        how = {
            "source": "untouched channels exact from the re-read source file",
            "keys": "every channel from the keys (source file not available)",
            "generic": "hierarchy from the bones",
        }[summary["mode"]]
        edited = summary["edited_joints"]
        extra = f"; {len(edited)} joints edited on {summary['edited_frames']} frames" if edited else ""
        self.report({'INFO'}, f"Exported {summary['frames']} frames to {summary['path']} ({how}{extra})")
        return {'FINISHED'}


def menu_func_export(self: bpy.types.Menu, _context: bpy.types.Context) -> None:
    self.layout.operator(MOCAP_IK_OT_export_bvh.bl_idname, text=MENU_LABEL)


def _describe_axes(cls: type) -> type:
    """Give orientation_helper's axis properties tooltips (it creates them without a description)."""
    texts = {"axis_forward": "Axis of the file that points forward, for armatures not imported with Mocap IK",
             "axis_up": "Axis of the file that points up, for armatures not imported with Mocap IK"}
    for name, text in texts.items():
        deferred = cls.__annotations__[name]
        cls.__annotations__[name] = deferred.function(**{**deferred.keywords, "description": text})
    return cls


_describe_axes(MOCAP_IK_OT_export_bvh)

classes = (MOCAP_IK_OT_export_bvh,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    """Register the operator and add it to File > Export."""
    _register_classes()
    bpy.types.TOPBAR_MT_file_export.append(menu_func_export)


def unregister() -> None:
    """Remove the menu entry, then the operator."""
    bpy.types.TOPBAR_MT_file_export.remove(menu_func_export)
    _unregister_classes()
