# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels: View3D > Sidebar > Mocap IK.

Laid out for Blender's default sidebar width (about 230 px at UI scale 1): short labels, one number
per row, the full wording in the properties' tooltips. ``draw()`` only reads stored state (the chain's
bones and the last bake's summary are written by the operators and the settings' update callbacks);
it never resolves the chain or parses text.
"""

from __future__ import annotations

import textwrap

import bpy

from .dependencies import NUMPY_MISSING_LINES, missing
from .op_common import armature_of

#: Characters per label line that fit the default sidebar width.
LINE_CHARS = 30
#: The end of a helper bone's role (``blender.rig.RIDES_ALONG``: spelled here, the panel must not import bpy logic)
RIDES_ALONG = "(rides along)"


class _MocapIKPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap IK"


class _ArmaturePanel(_MocapIKPanel):
    """Sub-panels that only make sense with an armature (or its target) selected, and numpy present."""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return armature_of(context) is not None and not missing()


def _wrapped(layout: bpy.types.UILayout, text: str, icon: str = 'NONE') -> None:
    for i, line in enumerate(textwrap.wrap(text, LINE_CHARS) or [""]):
        layout.label(text=line, icon=icon if i == 0 else 'BLANK1' if icon != 'NONE' else 'NONE')


class VIEW3D_PT_mocap_ik(_MocapIKPanel, bpy.types.Panel):
    """Import, armature and target."""

    bl_label = "Mocap IK"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        if missing():
            col = layout.column(align=True)
            col.alert = True
            for i, line in enumerate(NUMPY_MISSING_LINES):
                col.label(text=line, icon='ERROR' if i == 0 else 'BLANK1')
            return
        layout.operator("mocap_ik.import_bvh", text="Import BVH", icon='IMPORT')
        obj = armature_of(context)
        if obj is None:
            col = layout.column(align=True)
            col.label(text="Select an armature", icon='INFO')
            col.label(text="or its target", icon='BLANK1')
            return
        settings = obj.mocap_ik
        if obj != context.object:  # the active object is this armature's target
            col = layout.column(align=True)
            col.label(text="Target of:", icon='EMPTY_AXIS')
            col.label(text=obj.name, icon='ARMATURE_DATA')
        col = layout.column()
        col.prop(settings, "chain", text="")
        if settings.chain == 'CUSTOM':
            for name in ("thorax_bone", "shoulder_bone", "elbow_bone", "wrist_bone"):
                col.prop_search(settings, name, obj.data, "bones")
        box = layout.box()
        if settings.chain_error:
            _wrapped(box, settings.chain_error, 'ERROR')
        elif not len(settings.chain_bones):
            box.label(text="Chain not looked up yet", icon='QUESTION')
            box.operator("mocap_ik.detect_axes", text="Find Chain", icon='VIEWZOOM')
        else:
            col = box.column(align=True)
            greyed = False
            for item in settings.chain_bones:
                if item.fixed or item.role.endswith(RIDES_ALONG):
                    # a fixed bone (the clavicle) or a twist/helper bone keeps its motion: greyed, the whole row
                    # for its name (helper names are the longest: DEF-shoulder_blade.L)
                    row = col.row()
                    row.active = greyed = True
                    row.label(text=item.bone, icon='LOCKED' if item.fixed else 'BONE_DATA')
                    continue
                col.label(text=f"{item.role}:")  # (the role above its bone: the bone gets the whole row)
                col.label(text=item.bone, icon='BONE_DATA')
            if greyed:
                row = col.row()
                row.active = False
                row.label(text="Greyed: keeps its motion", icon='INFO')
        col = layout.column(align=True)
        col.label(text="Target")
        col.prop(settings, "target", text="")
        col.operator_menu_enum("mocap_ik.add_target", "placement", text="Add Target", icon='EMPTY_AXIS')


class VIEW3D_PT_mocap_ik_solver(_ArmaturePanel, bpy.types.Panel):
    """Solver settings (closed at first: the defaults bake; Bake and its report stay in view above)."""

    bl_label = "Solver"
    bl_parent_id = "VIEW3D_PT_mocap_ik"
    bl_options = {'DEFAULT_CLOSED'}
    bl_order = 3

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        settings = armature_of(context).mocap_ik
        layout.row().prop(settings, "mode", expand=True)
        col = layout.column(align=True)
        col.prop(settings, "damping")
        col.prop(settings, "max_iterations", text="Iterations")
        col = layout.column(align=True)
        col.prop(settings, "tolerance")
        col.prop(settings, "angle_tolerance", text="Angle Tol.")
        layout.prop(settings, "use_orientation")
        sub = layout.row()
        sub.active = settings.use_orientation
        sub.prop(settings, "orientation_weight", text="Weight")
        layout.prop(settings, "use_joint_limits")
        if settings.chain.startswith("THORAX"):
            layout.prop(settings, "lean_limit")
        layout.prop(settings, "use_twist_distribution", text="Forearm Twist")
        sub = layout.row()
        sub.active = settings.use_twist_distribution
        sub.prop(settings, "twist_share", text="Share")


class VIEW3D_PT_mocap_ik_hinges(_ArmaturePanel, bpy.types.Panel):
    """Elbow and wrist hinge axes and limits (derived from the motion, editable)."""

    bl_label = "Hinges"
    bl_parent_id = "VIEW3D_PT_mocap_ik_solver"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        settings = armature_of(context).mocap_ik
        for role in ("elbow", "wrist"):
            col = layout.column(align=True)
            col.prop(settings, f"{role}_axis")
            col.prop(settings, f"{role}_limits")
        layout.operator("mocap_ik.detect_axes", icon='ORIENTATION_GIMBAL')


class VIEW3D_PT_mocap_ik_solve(_ArmaturePanel, bpy.types.Panel):
    """Solve the current frame, live follow, bake and restore."""

    bl_label = "Solve and Bake"
    bl_parent_id = "VIEW3D_PT_mocap_ik"
    bl_order = 1

    def draw(self, context: bpy.types.Context) -> None:
        from . import live

        layout = self.layout
        obj = armature_of(context)
        settings = obj.mocap_ik
        col = layout.column(align=True)
        col.operator("mocap_ik.solve_frame", icon='CON_KINEMATIC')
        col.prop(settings, "use_live", text="Live Follow", toggle=True, icon='REC')
        if settings.use_live and not live.handlers_installed():
            # Blender drops the handlers when a file is loaded or after undo; the toggle still shows on.
            col = layout.column(align=True)
            col.label(text="Live follow is paused:", icon='PAUSE')
            col.label(text="toggle it to resume", icon='BLANK1')
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(context.scene, "frame_start", text="Start")
        row.prop(context.scene, "frame_end", text="End")
        row = col.row(align=True)
        row.prop(settings, "key_mode", expand=True)
        if settings.key_mode == 'SPARSE':
            col.prop(settings, "key_tolerance", text="Hand Tol. mm")
            if settings.use_orientation:
                col.prop(settings, "key_angle_tolerance", text="Hand Tol. °")
        col.operator("mocap_ik.bake", icon='KEYINGSET')
        if report_is_current(obj):  # (directly under Bake: where the eye is after pressing it)
            _draw_report(layout, settings.last_bake)
        row = layout.row()
        row.enabled = settings.original_action is not None
        row.operator("mocap_ik.restore_original", icon='LOOP_BACK')


class MOCAP_IK_UL_edits(bpy.types.UIList):
    """The edit stack: name and window per row (later rows apply on top of earlier ones)."""

    def draw_item(self, _context, layout, _data, item, _icon, _active_data, _active_propname, _index=0) -> None:
        split = layout.split(factor=0.55, align=True)
        split.active = item.influence > 0.0 and item.target is not None
        # the edit's name and its window (its target and blends are below the list, for the selected edit)
        split.label(text=item.name, icon='EMPTY_AXIS' if item.target is not None else 'ERROR')
        split.label(text=f"{item.frame_start}-{item.frame_end}")


class VIEW3D_PT_mocap_ik_edits(_ArmaturePanel, bpy.types.Panel):
    """The edit stack: windows that pull the hand to a target, blended in and out, and their bake."""

    bl_label = "Edits"
    bl_parent_id = "VIEW3D_PT_mocap_ik"
    bl_order = 2

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = armature_of(context)
        settings = obj.mocap_ik
        row = layout.row()
        row.template_list("MOCAP_IK_UL_edits", "", settings, "edits", settings, "active_edit", rows=3)
        col = row.column(align=True)
        col.operator("mocap_ik.add_edit", text="", icon='ADD')
        col.operator("mocap_ik.remove_edit", text="", icon='REMOVE')
        col.separator()
        col.operator("mocap_ik.move_edit", text="", icon='TRIA_UP').direction = 'UP'
        col.operator("mocap_ik.move_edit", text="", icon='TRIA_DOWN').direction = 'DOWN'
        if 0 <= settings.active_edit < len(settings.edits):
            edit = settings.edits[settings.active_edit]
            col = layout.column(align=True)
            col.prop(edit, "name", text="")
            col.prop(edit, "target", text="")
            col = layout.column(align=True)
            col.prop(edit, "frame_start")
            col.prop(edit, "frame_end")
            col = layout.column(align=True)
            col.prop(edit, "blend_in")
            col.prop(edit, "blend_out")
            layout.prop(edit, "influence", slider=True)
            layout.prop(edit, "use_orientation")
            layout.operator("mocap_ik.jump_to_edit", icon='TIME').index = settings.active_edit
        if len(settings.edits):
            layout.operator("mocap_ik.bake_edits", icon='KEYINGSET')


def report_is_current(obj: bpy.types.Object) -> bool:
    """The last bake's report belongs to the action the armature plays now (not after Restore or undo)."""
    baked = obj.mocap_ik.baked_action
    adt = obj.animation_data
    return baked is not None and adt is not None and adt.action == baked and obj.mocap_ik.last_bake.frames > 0


def _run_frames(runs) -> int:
    """How many frames the report's runs of frames hold."""
    return sum(run.last - run.first + 1 for run in runs)


def _draw_report(layout: bpy.types.UILayout, report) -> None:
    box = layout.box()
    col = box.column(align=True)
    col.label(text="Last bake", icon='INFO')
    col.label(text=f"{report.converged} / {report.frames} converged")
    col.label(text=f"Max error: {report.max_error_mm:.3f} mm")
    col.label(text=f"Mean error: {report.mean_error_mm:.3f} mm")
    if report.max_angle_deg >= 0.0:
        col.label(text=f"Max angle: {report.max_angle_deg:.3f}°")
    col.label(text=f"Time: {report.seconds:.2f} s")
    if report.keys:
        col.label(text=f"Keys: {report.keys} of {report.every_frame_keys}")
        col.label(text=f"  hand within {report.sparse_max_hand_mm:.3f} mm")
    unreachable = _run_frames(report.unreachable_runs)
    if unreachable:
        col = box.column(align=True)
        col.label(text=f"Out of reach: {unreachable}", icon='ERROR')
        col.label(text=f"up to {report.max_beyond_mm:.1f} mm beyond", icon='BLANK1')
    if report.held:
        col = box.column(align=True)
        col.label(text=f"Held by Max Lean: {report.held}", icon='ERROR')
        col.label(text=f"up to {report.max_held_short_mm:.1f} mm short", icon='BLANK1')
    runs = report.not_converged_runs
    failed = _run_frames(runs)
    if failed:
        first = [f for run in runs[:3] for f in range(run.first, min(run.last, run.first + 2) + 1)][:3]
        col = box.column(align=True)
        col.label(text="Not converged:", icon='ERROR')
        col.label(text=", ".join(map(str, first)) + (f" (+{failed - 3})" if failed > 3 else ""), icon='BLANK1')
    if report.findings:
        lines = report.findings.split("\n")
        col = box.column(align=True)
        col.prop(report, "show_findings", text=f"Findings ({len(lines)})", emboss=False,
                 icon='TRIA_DOWN' if report.show_findings else 'TRIA_RIGHT')
        if report.show_findings:
            for line in lines:
                _wrapped(col, line, icon='DOT')
    if report.static_target:
        col = box.column(align=True)
        col.alert = True
        for i, line in enumerate(("The target stands still", "while the hand moves:", "animate or parent it,",
                                  "bake fewer frames, or", "add a target along", "the hand's path.")):
            col.label(text=line, icon='ERROR' if i == 0 else 'BLANK1')
    op = box.operator("mocap_ik.jump_to_worst_frame", icon='FRAME_NEXT')
    op.frame = report.worst_frame


classes = (VIEW3D_PT_mocap_ik, VIEW3D_PT_mocap_ik_solve, MOCAP_IK_UL_edits, VIEW3D_PT_mocap_ik_edits,
           VIEW3D_PT_mocap_ik_solver, VIEW3D_PT_mocap_ik_hinges)

register, unregister = bpy.utils.register_classes_factory(classes)
