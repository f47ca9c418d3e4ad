# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators acting on an armature's chain: add target, solve a frame, bake, restore, detect hinge axes, jump to the
worst frame."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty

from .op_common import (
    armature_of,
    poll_armature,
    report_bake,
    reports_errors,
    run_bake,
    set_static_hint,
    show_chain,
    target_is_static,
)

PLACEMENT_ITEMS = (
    ('HAND', "At the Hand", "An Empty where the hand is on this frame; it stays there (move or key it yourself)"),
    ('PATH', "Along the Hand's Path", "An Empty keyed on every frame of the scene range where the hand is: a bake "
                                      "onto it gives the original motion, and editing its keys edits the motion"),
)


#: Share of the baked frames below which a bake onto a target that stands still gets the static-target hint.
STATIC_HINT_BELOW = 0.5


class MOCAP_IK_OT_add_target(bpy.types.Operator):
    """Put an Empty at the hand bone's tail, oriented like the hand, and make it the chain's target"""

    bl_idname = "mocap_ik.add_target"
    bl_label = "Add Target"
    bl_options = {'REGISTER', 'UNDO'}

    placement: EnumProperty(name="Placement", description="Where the target goes", items=PLACEMENT_ITEMS,
                            default='HAND')

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_armature(cls, context, need_target=False)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        import numpy as np

        from .blender import rig

        obj = armature_of(context)
        chain = rig.resolve_chain(obj)
        show_chain(obj)
        collection = obj.users_collection[0] if obj.users_collection else context.scene.collection
        scene = context.scene
        frames = None
        if self.placement == 'PATH':
            frames = np.arange(scene.frame_start, scene.frame_end + 1, dtype=np.float64)
        from . import live

        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            with live.suspended():  # the path is the animated hand's, not a live-solved one
                empty, reused = rig.add_target(obj, chain, collection, scene=scene, frames=frames,
                                               progress=lambda share: wm.progress_update(int(100 * share)))
        finally:
            wm.progress_end()
        verb = "Moved" if reused else "Added"
        where = (f"keyed along the path of {chain.hand!r}, frames {scene.frame_start}-{scene.frame_end}"
                 if frames is not None else f"at the tail of {chain.hand!r}")
        self.report({'INFO'}, f"{verb} target {empty.name!r} {where}")
        return {'FINISHED'}


def _solve_frame_message(converged: bool, position_mm: float, angle_deg: float, iterations: int,
                         use_orientation: bool, reachable: bool = True, beyond_mm: float = 0.0) -> str:
    """Solve Frame's report: the rotation only when it was solved; what the iteration count counts."""
    state = "reached" if converged else ("not reached (joint limits)" if reachable else
                                         f"out of reach ({beyond_mm:.1f} mm beyond the chain's length)")
    rotation = f", rotation {angle_deg:.3f}°" if use_orientation else ""
    return f"Target {state}: {position_mm:.3f} mm{rotation}, {iterations} solver iterations (all attempts)"


class MOCAP_IK_OT_solve_frame(bpy.types.Operator):
    """Solve the current frame and pose the chain so the hand reaches the target (no keys)"""

    bl_idname = "mocap_ik.solve_frame"
    bl_label = "Solve Frame"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_armature(cls, context, need_target=True)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import solve

        obj = armature_of(context)
        res = solve.solve_frame(context.scene, obj)
        show_chain(obj, only_if_missing=True)
        settings = obj.mocap_ik
        use_orientation = settings.use_orientation and settings.orientation_weight > 0.0
        level = {'INFO'} if res.converged else {'WARNING'}
        self.report(level, _solve_frame_message(res.converged, res.position_error_mm, res.angle_error_deg,
                                                res.iterations, use_orientation, res.reachable, res.beyond_reach_mm))
        return {'FINISHED'}


class MOCAP_IK_OT_bake(bpy.types.Operator):
    """Solve every frame of the range and key the chain into a new action (the original is kept)"""

    bl_idname = "mocap_ik.bake"
    bl_label = "Bake"
    bl_options = {'REGISTER', 'UNDO'}

    # SKIP_SAVE: a later click bakes the scene range of then, not the range remembered from this run.
    frame_start: IntProperty(name="Start", description="First frame to bake (default: the scene's start)",
                             options={'SKIP_SAVE'})
    frame_end: IntProperty(name="End", description="Last frame to bake (default: the scene's end)",
                           options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_armature(cls, context, need_target=True)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        scene = context.scene
        props = self.properties
        start = self.frame_start if props.is_property_set("frame_start") else scene.frame_start
        end = self.frame_end if props.is_property_set("frame_end") else scene.frame_end
        self.frame_start, self.frame_end = start, end  # the Adjust Last Operation panel shows the real range
        obj = armature_of(context)
        report = self._bake(context, obj, start, end)
        show_chain(obj)
        target = obj.mocap_ik.target
        hand_moves = obj.mocap_ik.original_action is not None  # the bake started from an animation
        static = (target is not None and hand_moves and report["converged"] < STATIC_HINT_BELOW * report["frames"]
                  and target_is_static(target))
        set_static_hint(obj.mocap_ik, static)
        return report_bake(self, report, static, target)

    @staticmethod
    def _bake(context: bpy.types.Context, obj: bpy.types.Object, start: int, end: int) -> dict:
        """Run ``blender.solve.bake`` with progress and live follow suspended; returns its report."""
        from .blender import solve

        return run_bake(context, obj, lambda progress: solve.bake(context.scene, obj, start, end, progress=progress),
                        long=end - start >= 2000)


class MOCAP_IK_OT_restore_original(bpy.types.Operator):
    """Give the armature back the action it had before the bake"""

    bl_idname = "mocap_ik.restore_original"
    bl_label = "Restore Original"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = armature_of(context)
        if obj is None or obj.mocap_ik.baked_action is None:
            cls.poll_message_set("Nothing baked to restore")
            return False
        return True

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import solve

        obj = armature_of(context)
        solve.restore_original(obj)
        self.report({'INFO'}, f"Restored the original motion of {obj.name!r}")
        return {'FINISHED'}


class MOCAP_IK_OT_detect_axes(bpy.types.Operator):
    """Find the chain and derive the elbow and wrist hinge axes again from the armature's motion"""

    bl_idname = "mocap_ik.detect_axes"
    bl_label = "Detect Hinge Axes"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_armature(cls, context, need_target=False)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import hinge_axes
        from .properties import forget_derived, refresh_chain

        obj = armature_of(context)
        forget_derived(obj.mocap_ik)
        refresh_chain(obj)
        axes = hinge_axes.ensure_hinge_axes(context.scene, obj, fresh=True)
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
