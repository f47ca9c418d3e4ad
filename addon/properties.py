# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-armature settings: ``Object.mocap_ik`` (a pointer to :class:`MOCAP_IK_PG_settings`)."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from .settings import SOLVER_SETTINGS, property_args

CHAIN_ITEMS = (
    ("LEFT_ARM", "Left Arm (5 DOF)", "Shoulder 3 DOF, elbow 1, wrist 1; joints above the shoulder keep their motion"),
    ("THORAX", "Thorax (8 DOF)", "Thorax 3 DOF plus the left arm; the clavicle keeps its motion"),
    ("RIGHT_ARM", "Right Arm (5 DOF)", "The mirror of Left Arm: right shoulder 3 DOF, elbow 1, wrist 1"),
    ("THORAX_RIGHT", "Thorax Right (8 DOF)", "The mirror of Thorax: thorax 3 DOF plus the right arm"),
    ("CUSTOM", "Custom", "Pick the chain's bones yourself"),
)



def _poll_target(_self: bpy.types.PropertyGroup, obj: bpy.types.Object) -> bool:
    # Any object can be a target except an armature (the hand cannot chase its own rig).
    return obj.type != 'ARMATURE'


def forget_derived(settings: bpy.types.PropertyGroup) -> None:
    """Clear what is derived from the chain (hinge axes and limits, resolved bones): found again on the next solve."""
    settings.elbow_axis = (0.0, 0.0, 0.0)
    settings.wrist_axis = (0.0, 0.0, 0.0)
    settings.elbow_limits = (0.0, 0.0)
    settings.wrist_limits = (0.0, 0.0)
    settings.hinge_bones = ""
    settings.resolved.valid = False


def refresh_chain(obj: bpy.types.Object) -> None:
    """Resolve ``obj``'s chain again and store what the panel shows (its bones, or the error)."""
    from .dependencies import missing

    problem = missing()
    if problem:
        obj.mocap_ik.chain_bones.clear()
        obj.mocap_ik.chain_error = problem
        return
    from .blender.rig import describe_chain

    describe_chain(obj)


def _reset_axes(self: bpy.types.PropertyGroup, _context: bpy.types.Context) -> None:
    # Different custom bones bend about different axes.
    forget_derived(self)
    obj = self.id_data
    if isinstance(obj, bpy.types.Object) and obj.type == 'ARMATURE':
        refresh_chain(obj)


def _chain_changed(self: bpy.types.PropertyGroup, _context: bpy.types.Context) -> None:
    # Another preset: resolve its bones again; the hinge axes stay while its elbow and wrist are the same bones
    # (``hinge_bones`` says which ones they belong to).
    self.resolved.valid = False
    obj = self.id_data
    if isinstance(obj, bpy.types.Object) and obj.type == 'ARMATURE':
        refresh_chain(obj)


def _update_live(_self: bpy.types.PropertyGroup, _context: bpy.types.Context) -> None:
    from . import live

    live.sync_handlers()


def _edits_changed(self: bpy.types.PropertyGroup, _context: bpy.types.Context) -> None:
    # The timeline markers show each edit's window: keep them where the window is.
    obj = self.id_data
    if isinstance(obj, bpy.types.Object) and obj.type == 'ARMATURE':
        from .blender.markers import sync_edit_markers

        sync_edit_markers(obj)


class MOCAP_IK_PG_edit(bpy.types.PropertyGroup):
    """One edit of the stack: the hand pulled toward ``target`` over a window, blended in and out.

    Its weight on a frame is ``influence`` times a smoothstep ramp: 0 on the window's edges, 1 after
    ``blend_in`` frames, back to 0 over the last ``blend_out`` frames. A later edit in the list is applied
    on top of the earlier ones.
    """

    name: StringProperty(name="Name", description="Name of the edit (its timeline markers carry it)",
                         default="Edit", update=_edits_changed)
    target: PointerProperty(name="Target", description="Object the hand is pulled toward in the window "
                            "(usually an Empty; a still one pins the hand)", type=bpy.types.Object,
                            poll=_poll_target)
    frame_start: IntProperty(name="Start", description="First frame of the window (the weight is 0 there when it "
                             "blends in)", default=1, update=_edits_changed)
    frame_end: IntProperty(name="End", description="Last frame of the window (the weight is 0 there when it "
                           "blends out)", default=100, update=_edits_changed)
    blend_in: IntProperty(name="Blend In", description="Frames over which the edit eases in from the original "
                          "motion (smoothstep); 0 = a hard edge", default=10, min=0, soft_max=100,
                          update=_edits_changed)
    blend_out: IntProperty(name="Blend Out", description="Frames over which the edit eases back out to the "
                           "original motion (smoothstep); 0 = a hard edge", default=10, min=0, soft_max=100,
                           update=_edits_changed)
    use_orientation: BoolProperty(name="Orientation", description="Also turn the hand toward the target's rotation "
                                  "(slerped by the weight)", default=False)
    influence: FloatProperty(name="Influence", description="Strength of the edit, 0 to 1 (animatable: key it to "
                             "shape the hand's path)", default=1.0, min=0.0, max=1.0, subtype='FACTOR')
    made_pin: BoolProperty(name="Made Its Pin", description="The edit made its target (a pin Empty): removing the "
                           "edit removes it too", default=False)


class MOCAP_IK_PG_chain_bone(bpy.types.PropertyGroup):
    """One row of the chain as the panel lists it."""

    role: StringProperty(name="Role", description="What the bone does in the chain (Shoulder, Elbow, ...)")
    bone: StringProperty(name="Bone", description="Name of the bone")
    fixed: BoolProperty(name="Fixed", description="The bone keeps its own motion (the solver does not move it)")


class MOCAP_IK_PG_name(bpy.types.PropertyGroup):
    """One name of a list (its ``name``): a bone of a resolved chain, a setting it was resolved with."""


class MOCAP_IK_PG_resolved_chain(bpy.types.PropertyGroup):
    """The chain as last resolved on this armature (``blender.rig.RigChain``), reused while the settings it was
    resolved with and its bones are unchanged (a drag does not match names again)."""

    valid: BoolProperty(name="Valid", description="A chain is kept (cleared when the chain settings change)")
    key: CollectionProperty(name="Settings", description="The chain settings it was resolved with",
                            type=MOCAP_IK_PG_name)
    kind: StringProperty(name="Kind", description="The preset it was resolved as")
    base: StringProperty(name="Base", description="The parent bone of the first IK bone")
    hand: StringProperty(name="Hand", description="The hand bone")
    ik_bones: CollectionProperty(name="IK Bones", description="The chain's joints, base first", type=MOCAP_IK_PG_name)
    path: CollectionProperty(name="Path", description="Every bone from the first IK bone to the hand",
                             type=MOCAP_IK_PG_name)
    roles: CollectionProperty(name="Roles", description="The panel's labels", type=MOCAP_IK_PG_name)
    bones: CollectionProperty(name="Bones", description="The bones the panel lists", type=MOCAP_IK_PG_name)
    helpers: CollectionProperty(name="Helpers", description="Twist and other bones that ride along",
                                type=MOCAP_IK_PG_name)


class MOCAP_IK_PG_marker(bpy.types.PropertyGroup):
    """A timeline marker an edit made (its ``name``), so that a sync removes exactly those."""

    scene: StringProperty(name="Scene", description="The scene the marker is in")
    frame: IntProperty(name="Frame", description="The marker's frame")


class MOCAP_IK_PG_source(bpy.types.PropertyGroup):
    """What an exact BVH export needs of the file the armature was imported from (written by the import)."""

    version: IntProperty(name="Version", description="The record's version (0: none)")
    path: StringProperty(name="Path", description="The source file's absolute path", subtype='FILE_PATH')
    size: StringProperty(name="Size", description="The source file's size in bytes (to re-read it only unchanged)")
    sha256: StringProperty(name="SHA-256", description="The source file's digest (to re-read it only unchanged)")
    encoding: StringProperty(name="Encoding", description="The source file's text encoding")
    # (numbers an exact export divides by are kept as their repr: a float property keeps 24 bits)
    scale: StringProperty(name="Scale", description="The import's scale")
    rotation_mode: StringProperty(name="Rotation Mode", description="The import's rotation mode")
    positions: StringProperty(name="Joint Positions", description="How the position channels were read")
    first_frame: StringProperty(name="First Frame", description="The frame of the first row's keys")
    frame_step: StringProperty(name="Frame Step", description="Frames between two rows' keys")
    frames: IntProperty(name="Frames", description="Rows keyed")
    has_layout: BoolProperty(name="Has Layout", description="The header's text is kept below")
    hierarchy: StringProperty(name="Hierarchy", description="The HIERARCHY text verbatim")
    newline: StringProperty(name="Newline", description="The file's line ending")
    motion_line: StringProperty(name="MOTION Line", description="The MOTION line verbatim")
    frames_line: StringProperty(name="Frames Line", description="The Frames: line verbatim")
    frame_time_line: StringProperty(name="Frame Time Line", description="The Frame Time: line verbatim")


class MOCAP_IK_PG_frame_run(bpy.types.PropertyGroup):
    """A run of consecutive frames of a bake's report (frames not converged, out of reach, held by Max Lean)."""

    first: IntProperty(name="First", description="First frame of the run")
    last: IntProperty(name="Last", description="Last frame of the run")


class MOCAP_IK_PG_edit_report(bpy.types.PropertyGroup):
    """One edit of a Bake Edits: its window, blends and target, and the frames it pulled the hand on."""

    target: StringProperty(name="Target", description="The edit's target object")
    frame_start: IntProperty(name="Start", description="First frame of the window")
    frame_end: IntProperty(name="End", description="Last frame of the window")
    blend_in: IntProperty(name="Blend In", description="Frames of the blend in")
    blend_out: IntProperty(name="Blend Out", description="Frames of the blend out")
    use_orientation: BoolProperty(name="Orientation", description="The edit turned the hand too")
    influence_kind: StringProperty(name="Influence", description="The influence as baked: 'animated', 'keyed', or "
                                   "empty for the value")
    influence: FloatProperty(name="Influence Value", description="The influence's value (when not animated or keyed)")
    frames_active: IntProperty(name="Frames Active", description="Frames where the edit pulled the hand")
    frames_full: IntProperty(name="Frames Full", description="Frames where it pulled at full strength")


class MOCAP_IK_PG_bake_report(bpy.types.PropertyGroup):
    """Summary of the last bake, written by the Bake operator; the panel shows it while the baked action is active."""

    frames: IntProperty(name="Frames", description="Frames baked")
    converged: IntProperty(name="Converged", description="Frames on which the hand reached the target")
    max_error_mm: FloatProperty(name="Max Error", description="Largest distance of the hand from the target (mm)")
    mean_error_mm: FloatProperty(name="Mean Error", description="Mean distance of the hand from the target (mm)")
    max_angle_deg: FloatProperty(name="Max Angle", description="Largest angle between the hand's and the target's "
                                 "rotation (degrees); negative when orientation was not solved", default=-1.0)
    seconds: FloatProperty(name="Seconds", description="Time the bake took")
    worst_frame: IntProperty(name="Worst Frame", description="Frame with the largest position error")
    chain: StringProperty(name="Chain", description="The chain baked")
    not_converged_runs: CollectionProperty(name="Not Converged", description="Frames within reach that did not "
                                           "converge, as runs", type=MOCAP_IK_PG_frame_run)
    unreachable_runs: CollectionProperty(name="Out of Reach Frames", description="Frames whose target is beyond "
                                         "the chain's reach or at its edge, as runs", type=MOCAP_IK_PG_frame_run)
    first_held_runs: CollectionProperty(name="First Held Frames", description="The first frames Max Lean held short "
                                        "of the target, as runs", type=MOCAP_IK_PG_frame_run)
    edits: CollectionProperty(name="Edits", description="Bake Edits: the edits baked", type=MOCAP_IK_PG_edit_report)
    max_beyond_mm: FloatProperty(name="Beyond Reach", description="How far the farthest target lies beyond the "
                                 "chain's reach (mm)")
    static_target: BoolProperty(name="Static Target", description="Most frames failed while the target stood "
                                "still and the hand moved")
    held: IntProperty(name="Held by Max Lean", description="Frames where Max Lean held the thorax at its bound short "
                      "of the target")
    max_held_short_mm: FloatProperty(name="Held Short", description="How far short of the target Max Lean left the "
                                     "hand at most (mm)")
    keys: IntProperty(name="Keys", description="Sparse keys: the keys the bake wrote on the chain's curves (0: "
                      "every frame)")
    every_frame_keys: IntProperty(name="Every-Frame Keys", description="Sparse keys: the keys a key on every frame "
                                  "would have written")
    sparse_max_hand_mm: FloatProperty(name="Sparse Hand Error", description="Sparse keys: the largest distance of "
                                      "the hand, as Blender plays the keys, from the every-frame bake's hand (mm)")
    findings: StringProperty(name="Findings", description="What the solve found and the bake's notes, one per line "
                             "(scene frames)")
    show_findings: BoolProperty(name="Show Findings", description="Show what the solve found, line by line")


class MOCAP_IK_PG_import_report(bpy.types.PropertyGroup):
    """What the BVH import found, written by the import (the batch command reports it)."""

    done: BoolProperty(name="Imported", description="Mocap IK's import made this armature")
    frames: IntProperty(name="Frames", description="Frames imported (the file's complete rows)")
    declared_frames: IntProperty(name="Declared Frames", description="Frames the file's header declares")
    joint_positions: StringProperty(name="Joint Positions", description="How the joints' position channels were read "
                                    "(REPLACE, ADD or IGNORE)")
    joint_positions_why: StringProperty(name="Why", description="Why the import read the joint positions that way")
    warnings: StringProperty(name="Warnings", description="The import's warnings, one per line")


class MOCAP_IK_PG_export_report(bpy.types.PropertyGroup):
    """What the last BVH export of this armature found, written by the export (the batch command reports it)."""

    mode: StringProperty(name="Mode", description="How the export was written (from the source file, or the keys)")
    warnings: StringProperty(name="Warnings", description="The export's warnings, one per line")


class MOCAP_IK_PG_settings(bpy.types.PropertyGroup):
    """Mocap IK settings of one armature (the solver's own, from :data:`addon.settings.SOLVER_SETTINGS`, are added
    below the class)."""

    chain: EnumProperty(name="Chain", description="Which joints the solver moves to reach the target",
                        items=CHAIN_ITEMS, default="LEFT_ARM", update=_chain_changed)
    target: PointerProperty(name="Target", description="Object the left hand reaches for (usually an Empty)",
                            type=bpy.types.Object, poll=_poll_target)
    key_mode: EnumProperty(name="Keys", description="Which frames a bake keys",
                           items=(('EVERY_FRAME', "Every Frame", "A key on every frame for every chain bone"),
                                  ('SPARSE', "Sparse", "As few keys as keep the hand within Key Tolerance of where "
                                                       "the every-frame bake puts it, and every chain bone within "
                                                       "1 deg of its every-frame rotation, on every frame, as "
                                                       "Blender plays the keys (Bezier keys, one frame set per "
                                                       "bone)")),
                           default='EVERY_FRAME')
    key_tolerance: FloatProperty(name="Key Tolerance", description="Sparse keys: how far the hand may be from the "
                                 "every-frame bake's hand, millimetres per 1.7 m of body", default=0.5, min=0.001,
                                 soft_max=10.0, precision=3)
    key_angle_tolerance: FloatProperty(name="Key Angle", description="Sparse keys, with Orientation on: how far the "
                                       "hand's rotation may be from the every-frame bake's, degrees", default=0.1,
                                       min=0.001, soft_max=5.0, precision=3)
    use_twist_distribution: BoolProperty(name="Distribute Forearm Twist",
                                         description="Forearm twist bones between the elbow and the hand (roll "
                                                     "bones, split forearms) take a share of the solved wrist's "
                                                     "twist about the forearm; the hand stays where the solver "
                                                     "put it. Twist bones beside the arm (game rigs) follow: the "
                                                     "forearm's takes the share of the wrist's twist, the upper "
                                                     "arm's the counter-share of the upper arm's. Off: they keep "
                                                     "their own motion",
                                         default=False)
    twist_share: FloatProperty(name="Twist Share",
                               description="Share of the wrist's twist the forearm twist bones take (split evenly "
                                           "between them)",
                               default=0.5, min=0.0, max=1.0, subtype='FACTOR')
    shoulder_bone: StringProperty(name="Shoulder", description="Upper-arm bone (custom chain)", update=_reset_axes)
    elbow_bone: StringProperty(name="Elbow", description="Forearm bone (custom chain)", update=_reset_axes)
    wrist_bone: StringProperty(name="Wrist", description="Hand bone (custom chain); its tail is the end effector",
                               update=_reset_axes)
    thorax_bone: StringProperty(name="Thorax", description="Optional thorax bone above the clavicle (custom chain)",
                                update=_reset_axes)
    elbow_axis: FloatVectorProperty(name="Elbow Axis", description="Hinge axis of the elbow in the forearm bone's "
                                    "local frame; zero = derive it from the motion on the next solve",
                                    size=3, default=(0.0, 0.0, 0.0), subtype='XYZ')
    wrist_axis: FloatVectorProperty(name="Wrist Axis", description="Hinge axis of the wrist in the hand bone's local "
                                    "frame; zero = derive it from the motion on the next solve",
                                    size=3, default=(0.0, 0.0, 0.0), subtype='XYZ')
    use_live: BoolProperty(name="Live", description="Re-solve the current frame whenever the target moves or the "
                                                    "frame changes", default=False, update=_update_live)
    original_action: PointerProperty(name="Original Action", description="Action the armature had before the bake",
                                     type=bpy.types.Action)
    elbow_limits: FloatVectorProperty(name="Elbow Limits", description="Lowest and highest elbow hinge angle "
                                      "about its axis (0, 0 = derive from the motion: straight arm to full flexion)",
                                      size=2, default=(0.0, 0.0), subtype='NONE', unit='ROTATION')
    wrist_limits: FloatVectorProperty(name="Wrist Limits", description="Lowest and highest wrist hinge angle "
                                      "about its axis (0, 0 = derive from the motion)",
                                      size=2, default=(0.0, 0.0), subtype='NONE', unit='ROTATION')
    baked_action: PointerProperty(name="Baked Action", description="Action written by the last bake",
                                  type=bpy.types.Action)
    hinge_bones: StringProperty(name="Hinge Bones", description="Elbow and wrist bones the stored hinge axes belong "
                                "to (derived at import, from the whole motion)", options={'HIDDEN'})
    resolved: PointerProperty(name="Resolved Chain", description="The chain as last resolved",
                              type=MOCAP_IK_PG_resolved_chain, options={'HIDDEN'})
    source: PointerProperty(name="Import Record", description="Source file, scale and header of the BVH import, "
                            "for an exact BVH export", type=MOCAP_IK_PG_source, options={'HIDDEN'})
    last_import: PointerProperty(name="Last Import", description="What the BVH import that made this armature "
                                 "found", type=MOCAP_IK_PG_import_report)
    last_export: PointerProperty(name="Last Export", description="What the last BVH export of this armature found",
                                 type=MOCAP_IK_PG_export_report)
    last_bake: PointerProperty(name="Last Bake", description="The last bake's report (the panel shows it)",
                               type=MOCAP_IK_PG_bake_report)
    chain_bones: CollectionProperty(name="Chain Bones", description="The resolved chain's bones, as the panel "
                                    "lists them", type=MOCAP_IK_PG_chain_bone)
    chain_error: StringProperty(name="Chain Error", description="Why no chain was found (empty when one was)")
    edits: CollectionProperty(name="Edits", description="Edit stack: each edit pulls the hand toward its target "
                              "over a window; later edits apply on top of earlier ones", type=MOCAP_IK_PG_edit)
    active_edit: IntProperty(name="Active Edit", description="Edit selected in the list", default=0, min=0)
    # (not ``edit_markers``: files of earlier versions hold a string of that name)
    markers_made: CollectionProperty(name="Edit Markers", description="Timeline markers made for the edits' "
                                     "windows", type=MOCAP_IK_PG_marker, options={'HIDDEN'})


_PROPERTY = {bool: BoolProperty, int: IntProperty, float: FloatProperty, str: EnumProperty}
for _setting in SOLVER_SETTINGS:  # (the solver's settings, each declared once in addon/settings.py)
    MOCAP_IK_PG_settings.__annotations__[_setting.name] = _PROPERTY[_setting.kind](**property_args(_setting))

classes = (MOCAP_IK_PG_edit, MOCAP_IK_PG_chain_bone, MOCAP_IK_PG_name, MOCAP_IK_PG_resolved_chain,
           MOCAP_IK_PG_marker, MOCAP_IK_PG_source, MOCAP_IK_PG_frame_run, MOCAP_IK_PG_edit_report,
           MOCAP_IK_PG_bake_report, MOCAP_IK_PG_import_report,
           MOCAP_IK_PG_export_report, MOCAP_IK_PG_settings)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    """Register the property group and attach it to every Object as ``mocap_ik``."""
    _register_classes()
    bpy.types.Object.mocap_ik = PointerProperty(type=MOCAP_IK_PG_settings)


def unregister() -> None:
    """Remove ``Object.mocap_ik`` first, then the classes."""
    del bpy.types.Object.mocap_ik
    _unregister_classes()
