# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators acting on an armature's chain: add target, solve a frame, bake, restore, jump to worst frame."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty


def _armature(context: bpy.types.Context) -> bpy.types.Object | None:
    obj = context.object
    return obj if obj is not None and obj.type == 'ARMATURE' else None


def _poll_armature(cls, context: bpy.types.Context, *, need_target: bool) -> bool:
    obj = _armature(context)
    if obj is None:
        cls.poll_message_set("Select an armature")
        return False
    if obj.mode == 'EDIT':
        cls.poll_message_set("Leave Edit Mode first")
        return False
    if need_target and obj.mocap_ik.target is None:
        cls.poll_message_set("Pick a target or use Add Target")
        return False
    return True


class MOCAP_IK_OT_add_target(bpy.types.Operator):
    """Create an Empty at the hand bone's tail, oriented like the hand, and make it the chain's target"""

    bl_idname = "mocap_ik.add_target"
    bl_label = "Add Target"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_armature(cls, context, need_target=False)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import rig
        from .core.errors import MocapIKError

        obj = _armature(context)
        try:
            chain = rig.resolve_chain(obj)
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        collection = obj.users_collection[0] if obj.users_collection else context.scene.collection
        empty = rig.add_target(obj, chain, collection)
        self.report({'INFO'}, f"Added target {empty.name!r} at the tail of {chain.hand!r}")
        return {'FINISHED'}


class MOCAP_IK_OT_solve_frame(bpy.types.Operator):
    """Solve the current frame and pose the chain so the hand reaches the target (no keys)"""

    bl_idname = "mocap_ik.solve_frame"
    bl_label = "Solve Frame"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_armature(cls, context, need_target=True)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import solve
        from .core.errors import MocapIKError

        try:
            res = solve.solve_frame(context.scene, _armature(context))
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        level = {'INFO'} if res.converged else {'WARNING'}
        state = "reached" if res.converged else (
            "not reached (limits or iterations)" if res.reachable else
            f"out of reach ({res.beyond_reach_mm:.1f} mm beyond the arm's length)")
        self.report(level, f"Target {state}: error {res.position_error_mm:.3f} mm, {res.angle_error_deg:.3f}°, "
                           f"{res.iterations} iterations")
        return {'FINISHED'}


class MOCAP_IK_OT_bake(bpy.types.Operator):
    """Solve every frame of the range and key the chain into a new action (the original is kept)"""

    bl_idname = "mocap_ik.bake"
    bl_label = "Bake"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start", description="First frame to bake (default: the scene's start)",
                             default=-(2**31) + 1)
    frame_end: IntProperty(name="End", description="Last frame to bake (default: the scene's end)",
                           default=-(2**31) + 1)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_armature(cls, context, need_target=True)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from . import live
        from .blender import solve
        from .core.errors import MocapIKError

        scene = context.scene
        unset = -(2**31) + 1
        start = scene.frame_start if self.frame_start == unset else self.frame_start
        end = scene.frame_end if self.frame_end == unset else self.frame_end
        obj = _armature(context)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        last = [-1]

        def progress(fraction: float) -> None:
            wm.progress_update(int(100 * fraction))
            pct = int(100 * fraction) // 10 * 10
            if end - start >= 2000 and pct != last[0]:
                last[0] = pct
                print(f"Mocap IK bake {obj.name}: {pct}%", flush=True)

        try:
            with live.suspended():
                report = solve.bake(scene, obj, start, end, progress=progress)
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        for warning in report.warnings:
            self.report({'WARNING'}, warning)
        if report.not_converged_frames:
            failed = report.not_converged_frames
            self.report({'WARNING'}, f"{len(failed)} frames did not converge (first: {failed[:5]})")
        msg = (f"Baked {report.frames} frames ({report.converged} converged), max error "
               f"{report.max_position_error_mm:.3f} mm")
        if report.max_orientation_error_deg is not None:
            msg += f", {report.max_orientation_error_deg:.3f}°"
        self.report({'INFO'}, msg + f", {report.seconds:.2f} s")
        return {'FINISHED'}


class MOCAP_IK_OT_restore_original(bpy.types.Operator):
    """Give the armature back the action it had before the bake"""

    bl_idname = "mocap_ik.restore_original"
    bl_label = "Restore Original"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = _armature(context)
        if obj is None or obj.mocap_ik.baked_action is None:
            cls.poll_message_set("Nothing baked to restore")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import solve
        from .core.errors import MocapIKError

        obj = _armature(context)
        try:
            solve.restore_original(obj)
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Restored the original motion of {obj.name!r}")
        return {'FINISHED'}


class MOCAP_IK_OT_detect_axes(bpy.types.Operator):
    """Derive the elbow and wrist hinge axes again from the armature's motion"""

    bl_idname = "mocap_ik.detect_axes"
    bl_label = "Detect Hinge Axes"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_armature(cls, context, need_target=False)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import solve
        from .core.errors import MocapIKError
        from .properties import forget_derived

        obj = _armature(context)
        forget_derived(obj.mocap_ik)
        try:
            axes = solve.ensure_hinge_axes(context.scene, obj)
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        fmt = ", ".join
        self.report({'INFO'}, f"Elbow axis ({fmt(f'{v:.3f}' for v in axes['elbow'])}), "
                              f"wrist axis ({fmt(f'{v:.3f}' for v in axes['wrist'])})")
        return {'FINISHED'}


class MOCAP_IK_OT_jump_to_worst_frame(bpy.types.Operator):
    """Go to the frame with the largest position error of the last bake"""

    bl_idname = "mocap_ik.jump_to_worst_frame"
    bl_label = "Jump to Worst Frame"

    frame: IntProperty(name="Frame", description="Frame to go to")

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.scene.frame_set(self.frame)
        return {'FINISHED'}


classes = (MOCAP_IK_OT_add_target, MOCAP_IK_OT_solve_frame, MOCAP_IK_OT_bake, MOCAP_IK_OT_restore_original,
           MOCAP_IK_OT_detect_axes, MOCAP_IK_OT_jump_to_worst_frame)

register, unregister = bpy.utils.register_classes_factory(classes)
