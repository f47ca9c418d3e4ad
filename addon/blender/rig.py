# SPDX-License-Identifier: GPL-3.0-or-later
"""The chain on a Blender armature: which bones, their rest frames, and the target Empty."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import bpy
import numpy as np

from ..core.errors import ChainError, MocapIKError
from ..core.naming import find_chain

__all__ = ["RigChain", "resolve_chain", "resolve_preset", "add_target", "add_pin", "check_target", "describe_chain",
           "hand_path", "target_name"]

_FIXED = " (fixed)"  # suffix of the role of a bone in the path that keeps its motion (the clavicle)
_ROLE_LABELS = {"thorax": "Thorax", "clavicle": "Clavicle", "shoulder": "Shoulder", "elbow": "Elbow",
                "wrist": "Wrist"}
#: Label of a helper bone, by the role joint it hangs below.
_HELPER_LABELS = {"thorax": "Girdle", "clavicle": "Girdle", "shoulder": "Upper arm", "elbow": "Forearm",
                  "wrist": "Hand"}
#: Suffix of the panel label of a helper bone.
RIDES_ALONG = " (rides along)"


class RigChain(NamedTuple):
    """A resolved chain on an armature (bone names, never bpy references).

    Attributes:
        kind: ``"LEFT_ARM"``, ``"THORAX"``, ``"RIGHT_ARM"`` or ``"THORAX_RIGHT"``.
        ik_bones: names of the IK bones, base first (shoulder, elbow, wrist; thorax first for THORAX).
        path: every bone from the first IK bone down to the hand, including fixed ones between
            (the clavicle in THORAX).
        base: the parent bone of the first IK bone ("" when it is a root bone).
        roles: display label per entry of ``bones``.
        bones: names shown in the panel, in the order of ``roles``.
        hand: the hand bone; its tail is the end effector.
        helpers: twist, roll, split and girdle bones of the chain that are not IK joints: they keep
            their animated rotation and ride along (those in ``path`` are folded into the next IK
            joint's fixed transform; the others hang beside the chain).
    """

    kind: str
    ik_bones: tuple[str, ...]
    path: tuple[str, ...]
    base: str
    roles: tuple[str, ...]
    bones: tuple[str, ...]
    hand: str
    helpers: tuple[str, ...] = ()


def _bone_parents(arm: bpy.types.Armature) -> tuple[list[str], list[int]]:
    names = [b.name for b in arm.bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in arm.bones]
    return names, parents


def _settings_key(obj: bpy.types.Object) -> list[str]:
    s = obj.mocap_ik
    return [s.chain, s.thorax_bone, s.shoulder_bone, s.elbow_bone, s.wrist_bone]


def _remembered(obj: bpy.types.Object) -> RigChain | None:
    """The chain stored by an earlier resolve, if the settings and the bones still match it."""
    stored = obj.mocap_ik.resolved
    if not stored.valid or [k.name for k in stored.key] != _settings_key(obj):
        return None
    names = {f: tuple(item.name for item in getattr(stored, f)) for f in ("ik_bones", "path", "roles", "bones",
                                                                          "helpers")}
    chain = RigChain(kind=stored.kind, base=stored.base, hand=stored.hand, **names)
    bones = obj.data.bones
    parent = chain.base
    for name in chain.path:  # every bone still there, still hanging from the one before
        bone = bones.get(name)
        if bone is None or (bone.parent.name if bone.parent else "") != parent:
            return None
        parent = name
    return chain


def _remember(obj: bpy.types.Object, chain: RigChain) -> None:
    stored = obj.mocap_ik.resolved
    for field, names in (("key", _settings_key(obj)), ("ik_bones", chain.ik_bones), ("path", chain.path),
                         ("roles", chain.roles), ("bones", chain.bones), ("helpers", chain.helpers)):
        items = getattr(stored, field)
        items.clear()
        for name in names:
            items.add().name = name
    stored.kind, stored.base, stored.hand, stored.valid = chain.kind, chain.base, chain.hand, True


def resolve_chain(obj: bpy.types.Object, *, remember: bool = True) -> RigChain:
    """Resolve ``obj.mocap_ik.chain`` on the armature ``obj``.

    The result is kept in ``obj.mocap_ik.resolved`` (with ``remember``; not possible from a
    panel's draw) and reused while the settings and the chain's bones are unchanged, so solving
    during a drag does not match names again.

    Raises:
        ChainError: not an armature, or no chain found (the message says what was looked for).
    """
    if obj is None or obj.type != 'ARMATURE':
        raise ChainError(f"{getattr(obj, 'name', 'nothing')!r} is not an armature")
    chain = _remembered(obj)
    if chain is None:
        chain = _resolve(obj)
        if remember:
            _remember(obj, chain)
    return chain


def resolve_preset(obj: bpy.types.Object, kind: str) -> RigChain:
    """Resolve the preset ``kind`` (``"LEFT_ARM"``, ``"RIGHT_ARM"``, ...) on ``obj`` whatever its chain setting
    is, without remembering it (the import derives the hinge axes of every arm the rig has).

    Raises:
        ChainError: no such chain on ``obj``.
    """
    return _resolve(obj, kind)


def _resolve(obj: bpy.types.Object, kind: str | None = None) -> RigChain:
    settings = obj.mocap_ik
    names, parents = _bone_parents(obj.data)
    if not names:
        raise ChainError(f"armature {obj.name!r} has no bones")
    kind = kind or settings.chain
    custom = None
    if kind == 'CUSTOM':
        custom = [settings.shoulder_bone, settings.elbow_bone, settings.wrist_bone]
        if settings.thorax_bone:
            custom.insert(0, settings.thorax_bone)
        missing = [n for n in custom if n not in obj.data.bones]
        if missing or not all(custom):
            raise ChainError(f"custom chain of {obj.name!r}: pick existing bones for shoulder, elbow and wrist "
                             f"(missing: {', '.join(repr(m) for m in missing) or 'empty fields'})")
        kind = "THORAX" if settings.thorax_bone else "LEFT_ARM"
    rest = np.array([b.head_local for b in obj.data.bones], dtype=np.float64)
    joints = find_chain(names, parents, kind, custom=custom, rest_positions=rest)
    ik = tuple(names[i] for i in joints.ik_joints(kind))
    path = [ik[-1]]
    bone = obj.data.bones[ik[-1]]
    while bone.name != ik[0]:
        bone = bone.parent
        if bone is None:
            raise ChainError(f"{ik[0]!r} is not an ancestor of {ik[-1]!r} in {obj.name!r}")
        path.append(bone.name)
    path.reverse()
    first = obj.data.bones[ik[0]]
    role_of = {names[getattr(joints, role)]: role for role in _ROLE_LABELS if getattr(joints, role) >= 0}
    helpers = [names[i] for i in joints.helpers]
    shown_helpers = [h for h in helpers if h in path or _parent_name(obj, h) in path]
    roles, shown = [], []
    for name in path:  # path order, each helper hanging beside the chain right after its parent
        if name in role_of:
            roles.append(_ROLE_LABELS[role_of[name]] + ("" if name in ik else _FIXED))
            shown.append(name)
        elif name in shown_helpers:
            roles.append(_helper_label(obj, name, role_of))
            shown.append(name)
        for h in shown_helpers:
            if h not in path and _parent_name(obj, h) == name:
                roles.append(_helper_label(obj, h, role_of))
                shown.append(h)
    return RigChain(kind=kind, ik_bones=ik, path=tuple(path), base=first.parent.name if first.parent else "",
                    roles=tuple(roles), bones=tuple(shown), hand=ik[-1], helpers=tuple(helpers))


def _parent_name(obj: bpy.types.Object, name: str) -> str:
    parent = obj.data.bones[name].parent
    return parent.name if parent is not None else ""


def _helper_label(obj: bpy.types.Object, name: str, role_of: dict[str, str]) -> str:
    """Panel label of a helper bone: the part of the arm it belongs to, and that it rides along."""
    bone = obj.data.bones[name].parent
    while bone is not None and bone.name not in role_of:
        bone = bone.parent
    part = _HELPER_LABELS[role_of[bone.name]] if bone is not None else "Helper"
    return part + RIDES_ALONG


def check_target(obj: bpy.types.Object) -> bpy.types.Object:
    """The target of ``obj``'s chain; raises MocapIKError when it is missing or was deleted."""
    target = obj.mocap_ik.target
    if target is None:
        raise MocapIKError(f"{obj.name!r} has no target: pick an object or use Add Target")
    if target.name not in bpy.data.objects or bpy.data.objects[target.name] != target:
        raise MocapIKError(f"the target of {obj.name!r} was deleted")
    if not any(target.name in s.objects for s in bpy.data.scenes):
        raise MocapIKError(f"the target {target.name!r} of {obj.name!r} is not in any scene")
    return target


def target_name(obj: bpy.types.Object) -> str:
    """Name of the Empty that Add Target makes (and reuses) for ``obj``."""
    return f"{obj.name}_hand_target"


def hand_path(scene: bpy.types.Scene, obj: bpy.types.Object, chain: RigChain, frames: np.ndarray,
              progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(F, 3)`` of the hand bone's tail and its world rotations ``(F, 3, 3)`` on ``frames``:
    from the keys where they alone pose the hand (no ``frame_set``), else sampled frame by frame (``progress``
    gets the share done)."""
    from ..core.chain import pose_matrices
    from . import sampling

    path = sampling.bone_path(obj, chain.hand)
    if sampling.pose_keys_are_exact(obj, path):
        rests = np.array([obj.data.bones[n].matrix_local for n in path], dtype=np.float64)
        pose = pose_matrices(rests, sampling.pose_basis_matrices(obj, path, frames))[:, -1]
        hand = sampling.object_basis_matrices(obj, frames) @ pose
    else:
        worlds, pose, _basis = sampling.sample_scene(
            scene, frames, [obj], obj, [chain.hand],
            progress=None if progress is None else (lambda i: progress(i / max(1, len(frames)))))
        hand = worlds[:, 0] @ pose[:, 0]  # (F, 4, 4) hand bone in world space
    length = obj.data.bones[chain.hand].length
    tails = hand[:, :3, 3] + length * hand[:, :3, 1]  # the tail lies along the bone's local Y axis
    rot = hand[:, :3, :3] / np.linalg.norm(hand[:, :3, :3], axis=-2, keepdims=True)
    return tails, rot


def _drop_animation(empty: bpy.types.Object) -> None:
    """Unassign the Empty's action (removed when nothing else uses it): Add Target keys it afresh."""
    adt = empty.animation_data
    if adt is None:
        return
    action = adt.action
    empty.animation_data_clear()
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def add_target(obj: bpy.types.Object, chain: RigChain, collection: bpy.types.Collection, *,
               scene: bpy.types.Scene | None = None, frames: np.ndarray | None = None,
               progress: Callable[[float], None] | None = None) -> tuple[bpy.types.Object, bool]:
    """Put an Empty at the hand bone's tail, oriented like the hand bone, and make it ``obj``'s target.

    The Empty ``<armature>_hand_target`` is reused when it exists (its old keys are dropped), else it
    is made in ``collection``. It is drawn about a forearm long, so it is easy to grab. With
    ``frames`` (and ``scene``), it is keyed along the hand's path on those frames: a bake onto it
    gives back the original motion, and editing its keys edits the motion; otherwise it stays where
    the hand is on the current frame.

    Returns:
        The Empty, and whether it was reused.
    """
    empty = bpy.data.objects.get(target_name(obj))
    reused = empty is not None and empty.type == 'EMPTY' and empty.library is None
    if reused:
        _drop_animation(empty)
        empty.parent = None
        if not empty.users_collection:
            collection.objects.link(empty)
    else:
        empty = bpy.data.objects.new(target_name(obj), None)
        collection.objects.link(empty)
    empty.empty_display_type = 'ARROWS'
    forearm = obj.data.bones[chain.ik_bones[-2]].length if len(chain.ik_bones) >= 2 else 0.0
    size = (forearm or obj.data.bones[chain.hand].length) * obj.matrix_world.median_scale
    empty.empty_display_size = max(size, 1e-3)
    if frames is not None and scene is not None and len(frames):
        from .animation import key_transform_path

        tails, rot = hand_path(scene, obj, chain, np.asarray(frames, dtype=np.float64), progress)
        empty.matrix_world = np.eye(4).tolist()
        key_transform_path(empty, np.asarray(frames, dtype=np.float64), tails, rot)
    else:
        pb = obj.pose.bones[chain.hand]
        world = obj.matrix_world @ pb.matrix
        rot3 = world.to_3x3().normalized()
        empty.matrix_world = rot3.to_4x4()
        empty.location = obj.matrix_world @ pb.tail
    obj.mocap_ik.target = empty
    return empty, reused


def add_pin(obj: bpy.types.Object, chain: RigChain, collection: bpy.types.Collection, name: str) -> bpy.types.Object:
    """A new, unanimated Empty ``name`` in ``collection`` at the hand bone's tail on the current (evaluated) frame,
    oriented like the hand bone: an edit onto it pins the hand there."""
    empty = bpy.data.objects.new(name, None)
    collection.objects.link(empty)
    empty.empty_display_type = 'SPHERE'
    forearm = obj.data.bones[chain.ik_bones[-2]].length if len(chain.ik_bones) >= 2 else 0.0
    size = 0.25 * (forearm or obj.data.bones[chain.hand].length) * obj.matrix_world.median_scale
    empty.empty_display_size = max(size, 1e-3)
    pb = obj.pose.bones[chain.hand]
    rot3 = (obj.matrix_world @ pb.matrix).to_3x3().normalized()
    empty.matrix_world = rot3.to_4x4()
    empty.location = obj.matrix_world @ pb.tail
    return empty


def describe_chain(obj: bpy.types.Object) -> None:
    """Store the resolved chain's (role, bone) rows, or why it was not found, in ``obj.mocap_ik`` for the panel.

    The panel only reads these (draw() may neither resolve the chain nor write ID data); they are
    written whenever the chain is resolved or its settings change.
    """
    settings = obj.mocap_ik
    rows = settings.chain_bones
    try:
        chain = resolve_chain(obj)
    except MocapIKError as err:
        rows.clear()
        settings.chain_error = str(err)
        return
    shown = [(role.removesuffix(_FIXED), bone, role.endswith(_FIXED)) for role, bone in zip(chain.roles, chain.bones)]
    if settings.chain_error == "" and [(r.role, r.bone, r.fixed) for r in rows] == shown:
        return  # unchanged: no write, no redraw
    rows.clear()
    for role, bone, fixed in shown:
        row = rows.add()
        row.role, row.bone, row.fixed = role, bone, fixed
    settings.chain_error = ""
