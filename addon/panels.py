# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels: View3D > Sidebar > Mocap IK."""

from __future__ import annotations

import json

import bpy


def _armature(context: bpy.types.Context) -> bpy.types.Object | None:
    obj = context.object
    return obj if obj is not None and obj.type == 'ARMATURE' else None


class _MocapIKPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap IK"


class _ArmaturePanel(_MocapIKPanel):
    """Sub-panels that only make sense with an armature selected."""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _armature(context) is not None


class VIEW3D_PT_mocap_ik(_MocapIKPanel, bpy.types.Panel):
    """Import, armature and target."""

    bl_label = "Mocap IK"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.operator("mocap_ik.import_bvh", text="Import BVH", icon='IMPORT')
        obj = _armature(context)
        if obj is None:
            layout.label(text="Select an armature to set up its chain", icon='INFO')
            return
        settings = obj.mocap_ik
        col = layout.column()
        col.prop(settings, "chain")
        if settings.chain == 'CUSTOM':
            for name in ("thorax_bone", "shoulder_bone", "elbow_bone", "wrist_bone"):
                col.prop_search(settings, name, obj.data, "bones")
        names, error = _chain_names(obj)
        box = layout.box()
        if error:
            box.label(text=error, icon='ERROR')
        else:
            for role, bone in names:
                row = box.row()
                row.active = not role.endswith("(rides along)")  # twist/helper bones: not solved, keep their motion
                row.label(text=role)
                row.label(text=bone, icon='BONE_DATA')
        row = layout.row(align=True)
        row.prop(settings, "target")
        row.operator("mocap_ik.add_target", text="", icon='EMPTY_AXIS')


def _chain_names(obj: bpy.types.Object) -> tuple[list[tuple[str, str]], str]:
    """(role, bone) pairs of the resolved chain, or an error message. Cheap enough for draw()."""
    from .blender import rig
    from .core.errors import MocapIKError

    try:
        chain = rig.resolve_chain(obj, remember=False)  # draw() may not write to ID data
    except MocapIKError as err:
        return [], str(err)
    return list(zip(chain.roles, chain.bones)), ""


class VIEW3D_PT_mocap_ik_solver(_ArmaturePanel, bpy.types.Panel):
    """Solver settings."""

    bl_label = "Solver"
    bl_parent_id = "VIEW3D_PT_mocap_ik"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = _armature(context).mocap_ik
        layout.prop(settings, "mode")
        layout.prop(settings, "damping")
        layout.prop(settings, "max_iterations")
        row = layout.row()
        row.active = settings.mode == 'ROBUST'
        row.prop(settings, "settle_iterations")
        layout.prop(settings, "tolerance")
        layout.prop(settings, "angle_tolerance")
        layout.prop(settings, "use_orientation")
        sub = layout.column()
        sub.active = settings.use_orientation
        sub.prop(settings, "orientation_weight")
        layout.prop(settings, "use_joint_limits")


class VIEW3D_PT_mocap_ik_hinges(_ArmaturePanel, bpy.types.Panel):
    """Elbow and wrist hinge axes and limits (derived from the motion, editable)."""

    bl_label = "Hinges"
    bl_parent_id = "VIEW3D_PT_mocap_ik_solver"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = _armature(context).mocap_ik
        col = layout.column(align=True)
        col.prop(settings, "elbow_axis")
        col.prop(settings, "elbow_limits")
        col = layout.column(align=True)
        col.prop(settings, "wrist_axis")
        col.prop(settings, "wrist_limits")
        layout.operator("mocap_ik.detect_axes", icon='ORIENTATION_GIMBAL')


class VIEW3D_PT_mocap_ik_solve(_ArmaturePanel, bpy.types.Panel):
    """Solve the current frame, live follow, bake and restore."""

    bl_label = "Solve and Bake"
    bl_parent_id = "VIEW3D_PT_mocap_ik"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = _armature(context)
        settings = obj.mocap_ik
        row = layout.row(align=True)
        row.operator("mocap_ik.solve_frame", icon='CON_KINEMATIC')
        row.prop(settings, "use_live", toggle=True, icon='REC')
        from . import live

        if settings.use_live and not live.handlers_installed():
            # Blender drops the handlers when a file is loaded or after undo; the toggle still shows on.
            layout.label(text="Live follow is paused: toggle Live to resume", icon='PAUSE')
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(context.scene, "frame_start", text="Start")
        row.prop(context.scene, "frame_end", text="End")
        col.operator("mocap_ik.bake", icon='KEYINGSET')
        row = layout.row()
        row.enabled = settings.original_action is not None
        row.operator("mocap_ik.restore_original", icon='LOOP_BACK')
        _draw_report(layout, settings)


def _draw_report(layout: bpy.types.UILayout, settings) -> None:
    if not settings.report_json:
        return
    report = json.loads(settings.report_json)
    box = layout.box()
    box.label(text="Last bake", icon='INFO')
    box.label(text=f"{report['converged']} / {report['frames']} frames converged")
    box.label(text=f"position error: max {report['max_position_error_mm']:.3f} mm, "
                   f"mean {report['mean_position_error_mm']:.3f} mm")
    if report.get("max_orientation_error_deg") is not None:
        box.label(text=f"orientation error: max {report['max_orientation_error_deg']:.3f}°")
    box.label(text=f"{report['seconds']:.2f} s")
    failed = report.get("not_converged_frames", [])
    if failed:
        shown = ", ".join(str(f) for f in failed[:8]) + (" …" if len(failed) > 8 else "")
        box.label(text=f"not converged: {shown}", icon='ERROR')
    op = box.operator("mocap_ik.jump_to_worst_frame", icon='FRAME_NEXT')
    op.frame = int(report["worst_frame"])


classes = (VIEW3D_PT_mocap_ik, VIEW3D_PT_mocap_ik_solver, VIEW3D_PT_mocap_ik_hinges, VIEW3D_PT_mocap_ik_solve)

register, unregister = bpy.utils.register_classes_factory(classes)
