# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators of the edit stack: add (pin the hand, or pull it to the selected object), remove, move, jump, bake."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty

from .op_common import armature_of, poll_armature, report_bake, reports_errors, run_bake, set_static_hint, show_chain

#: Blend length (frames) of a new edit when none is given; shortened to fit the window.
DEFAULT_BLEND = 10


def _poll_edits(cls, context: bpy.types.Context) -> bool:
    if not poll_armature(cls, context, need_target=False):
        return False
    if not len(armature_of(context).mocap_ik.edits):
        cls.poll_message_set("No edits: use Add Edit")
        return False
    return True


def _picked_target(context: bpy.types.Context, obj: bpy.types.Object) -> bpy.types.Object | None:
    """The object the user picked for the new edit: the active object, else a selected one (not an armature)."""
    candidates = [context.active_object] + list(getattr(context, "selected_objects", None) or ())
    for cand in candidates:
        if cand is not None and cand != obj and cand.type != 'ARMATURE' and cand.select_get():
            return cand
    return None


def _influence_actions(obj: bpy.types.Object) -> list[bpy.types.Action]:
    """The actions that may hold keyed edit influences: the one playing, the original and the baked one."""
    s = obj.mocap_ik
    adt = obj.animation_data
    out = []
    for action in (adt.action if adt is not None else None, s.original_action, s.baked_action):
        if action is not None and action not in out:
            out.append(action)
    return out


def _reindex_influence(obj: bpy.types.Object, mapping: dict[int, int | None]) -> None:
    """Keep keyed influences with their edits when the list changes: curve of edit ``old`` -> ``new``
    (removed for None). Blender does not move animation with collection items."""
    from .blender import animation
    from .blender.edit_bake import influence_path

    for action in _influence_actions(obj):
        moved = []
        for old, new in mapping.items():
            fc = animation.find_fcurve(obj, action, influence_path(old), 0)
            if fc is None:
                continue
            if new is None:
                animation.remove_fcurves(obj, action, [fc])
            else:
                fc.data_path = influence_path(new) + "~"  # a free name first: the new one may still be taken
                moved.append(new)
        for new in moved:
            animation.rename_fcurve(obj, action, influence_path(new) + "~", influence_path(new))


def _sync(obj: bpy.types.Object) -> None:
    from .blender.markers import sync_edit_markers

    sync_edit_markers(obj)


class MOCAP_IK_OT_add_edit(bpy.types.Operator):
    """Add an edit: the hand pinned where it is on this frame (a new Empty), or pulled to the selected object"""

    bl_idname = "mocap_ik.add_edit"
    bl_label = "Add Edit"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start", description="First frame of the window (default: the current frame)",
                             options={'SKIP_SAVE'})
    frame_end: IntProperty(name="End", description="Last frame of the window (default: one second later)",
                           options={'SKIP_SAVE'})
    blend_in: IntProperty(name="Blend In", description="Frames to ease in over (default 10, less in a short window)",
                          min=0, options={'SKIP_SAVE'})
    blend_out: IntProperty(name="Blend Out", description="Frames to ease out over (default 10, less in a short "
                           "window)", min=0, options={'SKIP_SAVE'})
    use_orientation: BoolProperty(name="Orientation", description="Also match the target's rotation (default: the "
                                  "armature's Orientation setting)", options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_armature(cls, context, need_target=False)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import rig
        from .core.edits import EditWindow

        obj = armature_of(context)
        scene = context.scene
        settings = obj.mocap_ik
        props = self.properties
        fps = scene.render.fps / (scene.render.fps_base or 1.0)
        start = self.frame_start if props.is_property_set("frame_start") else scene.frame_current
        end = self.frame_end if props.is_property_set("frame_end") else start + int(round(fps))
        room = max(0, (end - start) // 2)
        blend_in = self.blend_in if props.is_property_set("blend_in") else min(DEFAULT_BLEND, room)
        blend_out = self.blend_out if props.is_property_set("blend_out") else min(DEFAULT_BLEND, room)
        use_orientation = (self.use_orientation if props.is_property_set("use_orientation")
                           else settings.use_orientation)
        self.frame_start, self.frame_end, self.blend_in, self.blend_out = start, end, blend_in, blend_out
        self.use_orientation = use_orientation
        EditWindow(start, end, blend_in, blend_out).check("the new edit")  # before anything is made
        chain = rig.resolve_chain(obj)
        target = _picked_target(context, obj)
        if target is None:
            collection = obj.users_collection[0] if obj.users_collection else scene.collection
            name = f"Pin {len(settings.edits) + 1}"
            target = rig.add_pin(obj, chain, collection, f"{obj.name}_{name.replace(' ', '_').lower()}")
            what = f"pins {chain.hand!r} where it is on frame {scene.frame_current} ({target.name!r})"
        else:
            name = target.name
            what = f"pulls {chain.hand!r} to {target.name!r}"
        edit = settings.edits.add()
        edit.name = name
        edit.target = target
        edit.made_pin = what.startswith("pins")
        edit.frame_start, edit.frame_end = start, end
        edit.blend_in, edit.blend_out = blend_in, blend_out
        edit.use_orientation = use_orientation
        settings.active_edit = len(settings.edits) - 1
        _sync(obj)
        self.report({'INFO'}, f"Added edit {name!r}: {what}, frames {start}-{end}, blends {blend_in}/{blend_out}")
        return {'FINISHED'}


class MOCAP_IK_OT_remove_edit(bpy.types.Operator):
    """Remove the selected edit from the stack, and the pin Empty it made (an object you picked stays)"""

    bl_idname = "mocap_ik.remove_edit"
    bl_label = "Remove Edit"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", description="Edit to remove (-1: the selected one)", default=-1, min=-1,
                       options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_edits(cls, context)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .core.errors import EditError

        obj = armature_of(context)
        settings = obj.mocap_ik
        n = len(settings.edits)
        index = settings.active_edit if self.index < 0 else self.index
        if not 0 <= index < n:
            raise EditError(f"no edit {index} to remove ({n} edits)")
        edit = settings.edits[index]
        name, pin = edit.name, (edit.target if edit.made_pin else None)
        _reindex_influence(obj, {i: (None if i == index else i - (i > index)) for i in range(index, n)})
        settings.edits.remove(index)
        settings.active_edit = min(settings.active_edit, max(0, len(settings.edits) - 1))
        _sync(obj)
        # the pin the edit made goes with it, unless something else of ours still uses it
        used = pin is not None and any(settings.target == pin or any(e.target == pin for e in settings.edits)
                                       for settings in (o.mocap_ik for o in bpy.data.objects if o.type == 'ARMATURE'))
        gone = ""
        if pin is not None and not used:
            gone = f" and its pin {pin.name!r}"
            bpy.data.objects.remove(pin)
        self.report({'INFO'}, f"Removed edit {name!r}{gone}")
        return {'FINISHED'}


class MOCAP_IK_OT_move_edit(bpy.types.Operator):
    """Move the selected edit up or down the stack (a later edit applies on top of the earlier ones)"""

    bl_idname = "mocap_ik.move_edit"
    bl_label = "Move Edit"
    bl_options = {'REGISTER', 'UNDO'}

    direction: EnumProperty(name="Direction", description="Which way the edit moves in the stack",
                            items=(('UP', "Up", "Earlier in the stack"), ('DOWN', "Down", "Later in the stack")),
                            default='UP')

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_edits(cls, context)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = armature_of(context)
        settings = obj.mocap_ik
        index = settings.active_edit
        other = index - 1 if self.direction == 'UP' else index + 1
        if not (0 <= index < len(settings.edits) and 0 <= other < len(settings.edits)):
            return {'CANCELLED'}
        _reindex_influence(obj, {index: other, other: index})
        settings.edits.move(index, other)
        settings.active_edit = other
        _sync(obj)
        return {'FINISHED'}


class MOCAP_IK_OT_jump_to_edit(bpy.types.Operator):
    """Go to the first frame of the edit's window and play only the window (the preview range)"""

    bl_idname = "mocap_ik.jump_to_edit"
    bl_label = "Jump to Edit"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", description="Edit to go to (-1: the selected one)", default=-1, min=-1,
                       options={'SKIP_SAVE'})
    use_preview_range: BoolProperty(name="Preview Range", description="Also set the preview range to the window",
                                    default=True)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_edits(cls, context)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .core.errors import EditError

        obj = armature_of(context)
        settings = obj.mocap_ik
        index = settings.active_edit if self.index < 0 else self.index
        if not 0 <= index < len(settings.edits):
            raise EditError(f"no edit {index} ({len(settings.edits)} edits)")
        edit = settings.edits[index]
        scene = context.scene
        if self.use_preview_range and edit.frame_end >= edit.frame_start:
            scene.use_preview_range = True
            scene.frame_preview_start, scene.frame_preview_end = edit.frame_start, edit.frame_end
        scene.frame_set(edit.frame_start)
        return {'FINISHED'}


class MOCAP_IK_OT_bake_edits(bpy.types.Operator):
    """Bake the whole edit stack into a new action: the hand follows the edits in their windows, blended in and
    out; every other frame keeps its keys (the original is kept)"""

    bl_idname = "mocap_ik.bake_edits"
    bl_label = "Bake Edits"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        # not _poll_edits: a script that bakes an empty stack gets the error that says why
        return poll_armature(cls, context, need_target=False)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender import edit_bake

        obj = armature_of(context)
        report = run_bake(context, obj, lambda progress: edit_bake.bake_edits(context.scene, obj, progress=progress))
        show_chain(obj)
        set_static_hint(obj.mocap_ik, False)
        return report_bake(self, report, what=f"Baked {len(report['edits'])} edits:")


classes = (MOCAP_IK_OT_add_edit, MOCAP_IK_OT_remove_edit, MOCAP_IK_OT_move_edit, MOCAP_IK_OT_jump_to_edit,
           MOCAP_IK_OT_bake_edits)

register, unregister = bpy.utils.register_classes_factory(classes)
