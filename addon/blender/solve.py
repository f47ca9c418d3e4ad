# SPDX-License-Identifier: GPL-3.0-or-later
"""Solve the chain of an armature on one frame (pose only) or on a frame range (baked to keys).

Three passes, like ``anim_utils.bake_action``: sample (the target's world matrix and the chain's
bones, from the keys when that is exact, else with one ``frame_set`` loop), solve
(``core.solve_sequence`` on arrays), write (one new action, keys in bulk). The bake is
non-destructive: the armature's action is copied, the chain bones' rotation curves of the copy are
replaced, and the copy is assigned; the original stays untouched and can be restored. This module
only moves data between bpy and arrays: chains are built by ``core.chain``, solved by ``core.solver``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import bpy
import numpy as np

from ..core.chain import ArmChain, ChainFrames, chain_frames_from_pose, pose_matrices
from ..core.edits import EditWindow, active_runs, animated_hand, blend_targets, edit_weights, joint_blend
from ..core.errors import ChainError, EditError, MocapIKError
from ..core.hinges import body_front
from ..core.reports import FIRST_FRAMES, scene_frames
from ..core.solver import IKResult, SolverOptions, solve_sequence
from ..core.transforms import matrix_to_quaternion, quaternion_to_matrix
from ..core.twist import distribute_forearm_twist, follow_twist, joint_twist
from ..settings import REACH_SECONDS, SOLVER_SETTINGS
from . import animation, convert, sampling
from .rig import RigChain, check_target, resolve_chain, resolve_preset

__all__ = ["ChainInputs", "BakeReport", "chain_inputs", "solver_options", "solve_frame", "bake",
           "restore_original", "ensure_hinge_axes", "derive_hinge_axes", "HINGE_PROPERTY", "ERROR_PROPERTY",
           "CHUNK_FRAMES", "bake_edits", "checked_edits", "influence_path"]

#: Custom property on the armature that the bake keys with the per-frame position error (mm).
ERROR_PROPERTY = "mocap_ik_error_mm"
#: Frames sampled and solved at once; bounds memory on very long ranges.
CHUNK_FRAMES = 20000


class ChainInputs(NamedTuple):
    """Everything the solver needs for F frames, in world space (scene units)."""

    rig: RigChain
    chain: ArmChain
    frames: ChainFrames
    target: np.ndarray  # (F, 4, 4) target world matrices
    path_basis: np.ndarray | None = None  # (F, P, 4, 4) pose-basis matrices of rig.path, as sampled
    #: (F, K, 4, 4) pose-basis matrices of the K twist bones beside the arm (side_twist_bones), sampled only with
    #: Distribute Forearm Twist on; else None
    side_basis: np.ndarray | None = None


def _hinge_bones(rig: RigChain) -> str:
    return f"{rig.ik_bones[-2]}|{rig.ik_bones[-1]}"


def _hinge_axes(obj: bpy.types.Object, rig: RigChain) -> dict[str, np.ndarray] | None:
    """Hinge axes and limits of ``rig``'s elbow and wrist keyed by role (``elbow``, ``wrist``, ``elbow_limits``,
    ...), or None: the ones in ``obj.mocap_ik`` when they belong to these bones (or were set by hand), else the
    ones the import stored for these bones (:data:`HINGE_PROPERTY`: every arm of the rig, so switching to the
    other arm after its keys were deleted still bends it about its motion's axes).
    """
    s = obj.mocap_ik
    key = _hinge_bones(rig)
    if s.hinge_bones == key or (not s.hinge_bones and np.linalg.norm(np.array(s.elbow_axis)) > 1e-6):
        return _axes(s.elbow_axis, s.wrist_axis, s.elbow_limits, s.wrist_limits)
    entry = _stored_hinges(obj, key)
    if entry is None or "elbow_axis" not in entry:
        return None
    return _axes(entry["elbow_axis"], entry["wrist_axis"], entry["elbow_limits"], entry["wrist_limits"])


def _axes(elbow, wrist, elbow_limits, wrist_limits) -> dict[str, np.ndarray] | None:
    elbow, wrist = np.array(elbow, dtype=np.float64), np.array(wrist, dtype=np.float64)
    if np.linalg.norm(elbow) < 1e-6 or np.linalg.norm(wrist) < 1e-6:
        return None
    out = {"elbow": elbow, "wrist": wrist}
    for role, (lo, hi) in (("elbow", elbow_limits), ("wrist", wrist_limits)):
        if hi > lo:
            out[f"{role}_limits"] = np.array([lo, hi], dtype=np.float64)
    return out


#: Custom property on the armature's data (``obj.data``, not the object: Blender copies an object's ID properties
#: on every depsgraph update of the object, which made its own ``nla.bake`` of 600 frames 8-17x slower with this
#: store there): per elbow|wrist bone pair (``"lradius|lhand"``), the hinge axes and limits derived at import
#: (``elbow_axis``, ``wrist_axis``, ``elbow_limits``, ``wrist_limits``) and the hinges' captured swing per frame
#: (``start``, ``quaternions``: 2 x 4 per frame), for every arm of the rig. Files saved by earlier versions hold it
#: on the object: read there, moved to the data on the next write.
HINGE_PROPERTY = "mocap_ik_hinges"
#: The same for one pair only, as files saved by earlier versions hold it (read, never written).
SWING_PROPERTY = "mocap_ik_hinge_swing"


def _stored_hinges(obj: bpy.types.Object, key: str):
    """The import's record for the elbow|wrist pair ``key`` (an ID property group), or None."""
    for owner in (obj.data, obj):
        store = owner.get(HINGE_PROPERTY) if owner is not None else None
        if store is not None and key in store:
            return store[key]
    legacy = obj.get(SWING_PROPERTY)
    if legacy is not None and legacy.get("bones") == key:
        return legacy
    return None


def _store_hinges(obj: bpy.types.Object, key: str, **values: object) -> None:
    """Merge ``values`` into the record of ``key`` in :data:`HINGE_PROPERTY` (on the armature's data)."""
    data = obj.data
    if data.get(HINGE_PROPERTY) is None:
        data[HINGE_PROPERTY] = {}
    old = obj.get(HINGE_PROPERTY)
    if old is not None:  # a file saved by an earlier version: its store moves to the data
        for name, entry in old.to_dict().items():
            if name not in data[HINGE_PROPERTY]:
                data[HINGE_PROPERTY][name] = entry
        del obj[HINGE_PROPERTY]
    store = data[HINGE_PROPERTY]
    if key not in store:
        store[key] = values
        return
    entry = store[key]  # in place: the entry's per-frame swing is not copied out and back
    for name, value in values.items():
        entry[name] = value


def _build(obj: bpy.types.Object, rig: RigChain, arm_world: np.ndarray, base_pose: np.ndarray | None,
           path_basis: np.ndarray, target: np.ndarray, axes: dict[str, np.ndarray] | None,
           frames: np.ndarray | None = None, side_basis: np.ndarray | None = None) -> ChainInputs:
    """Hand the sampled arrays to ``core.chain_frames_from_pose`` (``(F, 4, 4)``, ``(F, P, 4, 4)`` inputs)."""
    bones = obj.data.bones
    rests = np.array([bones[n].matrix_local for n in rig.path], dtype=np.float64)
    parent_rest = np.array(bones[rig.base].matrix_local, dtype=np.float64) if rig.base else None
    n = len(rig.ik_bones)
    hinge_axes = limits = None
    if axes is not None:
        hinge_axes = {n - 2: axes["elbow"], n - 1: axes["wrist"]}
        limits = np.full((3 * (n - 2) + 2, 2), np.nan)
        for row, role in ((-2, "elbow"), (-1, "wrist")):
            if f"{role}_limits" in axes:
                limits[row] = axes[f"{role}_limits"]
    base_world = arm_world if base_pose is None else arm_world @ base_pose
    swing = None if frames is None or axes is None else _captured_swing(obj, rig, frames)
    chain, cf = chain_frames_from_pose(base_world, rests, parent_rest, path_basis,
                                       [name in rig.ik_bones for name in rig.path],
                                       np.array([0.0, bones[rig.hand].length, 0.0]), names=rig.ik_bones,
                                       hinge_axes=hinge_axes, limits=limits, hinge_swing=swing,
                                       front=None if axes is not None else _front(obj, rig, base_world[0], parent_rest))
    return ChainInputs(rig, chain, cf, target, path_basis, side_basis)


def forearm_twist_bones(rig: RigChain) -> tuple[str, ...]:
    """The twist segments of the chain's path between the elbow and the wrist (``lowerarm02.L``), root first."""
    path = list(rig.path)
    elbow, wrist = path.index(rig.ik_bones[-2]), path.index(rig.ik_bones[-1])
    return tuple(b for b in path[elbow + 1:wrist] if b in rig.helpers)


def side_twist_bones(obj: bpy.types.Object, rig: RigChain) -> tuple[tuple[str, str], ...]:
    """The twist bones hanging beside the arm (game rigs: ``upperarm_twist_01_l``, ``lowerarm_twist_01_l``), each
    with the part it follows: ``"upper"`` (its parent on the path from the shoulder to the elbow) or ``"forearm"``
    (from the elbow to the wrist); in the order of ``rig.helpers``."""
    path = list(rig.path)
    shoulder, elbow, wrist = (path.index(b) for b in rig.ik_bones[-3:])
    out = []
    for name in rig.helpers:
        bone = obj.data.bones.get(name)
        if name in path or bone is None or bone.parent is None or bone.parent.name not in path:
            continue
        p = path.index(bone.parent.name)
        if shoulder <= p < elbow:
            out.append((name, "upper"))
        elif elbow <= p < wrist:
            out.append((name, "forearm"))
    return tuple(out)


def distributed_twist_bones(obj: bpy.types.Object, rig: RigChain) -> tuple[str, ...]:
    """The bones *Distribute Forearm Twist* keys besides the IK bones, in the order of :func:`_distribute_twist`'s
    columns: the forearm's twist segments in the path, then the twist bones beside the arm."""
    return forearm_twist_bones(rig) + tuple(name for name, _part in side_twist_bones(obj, rig))


def _sampled_side_bones(obj: bpy.types.Object, rig: RigChain) -> list[str]:
    """The side twist bones a sample reads (only with the distribution on: off, nothing changes for them)."""
    if not obj.mocap_ik.use_twist_distribution:
        return []
    return [name for name, _part in side_twist_bones(obj, rig)]


def _rest(obj: bpy.types.Object, name: str) -> np.ndarray:
    return np.array(obj.data.bones[name].matrix_local, dtype=np.float64)


def _rel_rest(obj: bpy.types.Object, name: str) -> np.ndarray:
    """``rest_parent^-1 @ rest`` (``(4, 4)``) of a bone (its armature-space rest for a root bone)."""
    parent = obj.data.bones[name].parent
    rest = _rest(obj, name)
    return rest if parent is None else np.linalg.inv(_rest(obj, parent.name)) @ rest


def _axis(obj: bpy.types.Object, frame: str, toward: str) -> np.ndarray:
    """The direction from bone ``frame``'s head to bone ``toward``'s head, in ``frame``'s rest frame."""
    bones = obj.data.bones
    d = np.array(bones[toward].head_local, dtype=np.float64) - np.array(bones[frame].head_local, dtype=np.float64)
    return _rest(obj, frame)[:3, :3].T @ d


def _follow_side_twist(obj: bpy.types.Object, rig: RigChain, side_basis: np.ndarray, rotations: np.ndarray,
                       share: float) -> np.ndarray:
    """``(F, K, 3, 3)`` basis rotations of the twist bones beside the arm: each keeps its animated swing and takes,
    about its parent's axis toward the next joint, ``share`` of the solved wrist's twist about the forearm (a
    forearm side bone) or ``-share`` of the solved shoulder's twist about the upper arm (an upper-arm side bone,
    the counter-twist). ``rotations``: ``(F, n, 3, 3)`` the solved IK bones' basis rotations."""
    shoulder, elbow, wrist = rig.ik_bones[-3:]
    rw, rs = _rel_rest(obj, wrist), _rel_rest(obj, shoulder)
    phi = {"forearm": joint_twist(rw[:3, :3], rw[:3, 3], rotations[:, -1]),
           "upper": -joint_twist(rs[:3, :3], rs[:3, :3] @ _axis(obj, shoulder, elbow), rotations[:, -3])}
    out = np.empty(side_basis.shape[:2] + (3, 3))
    for k, (name, part) in enumerate(side_twist_bones(obj, rig)):
        rel = _rel_rest(obj, name)
        basis = side_basis[:, k, :3, :3] / np.linalg.norm(side_basis[:, k, :3, :3], axis=-2, keepdims=True)
        axis = _axis(obj, obj.data.bones[name].parent.name, wrist if part == "forearm" else elbow)
        out[:, k] = follow_twist(rel[:3, :3], axis, basis, share * phi[part])
    return out


def _distribute_twist(obj: bpy.types.Object, inputs: ChainInputs, rotations: np.ndarray
                      ) -> tuple[tuple[str, ...], np.ndarray] | None:
    """With *Distribute Forearm Twist* on: the basis rotations ``(F, m + K, 3, 3)`` of the bones that follow the
    solved twist (:func:`distributed_twist_bones`), and the wrist's compensated rotation written into
    ``rotations`` (``(F, n, 3, 3)``, changed in place). None when the setting is off or there is no such bone.

    The forearm's twist segments in the path take the share of the wrist's twist and the wrist is compensated
    (``core.twist.distribute_forearm_twist``); the twist bones beside the arm follow the solved joints
    (:func:`_follow_side_twist`, from the wrist's twist before that compensation): nothing hangs from them."""
    s = obj.mocap_ik
    rig = inputs.rig
    if not s.use_twist_distribution or inputs.path_basis is None:
        return None
    names = forearm_twist_bones(rig)
    side = side_twist_bones(obj, rig) if inputs.side_basis is not None else ()
    if not names and not side:
        return None
    side_rot = _follow_side_twist(obj, rig, inputs.side_basis, rotations, s.twist_share) if side else None
    if not names:
        return tuple(n for n, _p in side), side_rot
    bones = obj.data.bones
    chain = list(names) + [rig.hand]
    rel = np.array([np.linalg.inv(np.array(bones[n].parent.matrix_local)) @ np.array(bones[n].matrix_local)
                    for n in chain], dtype=np.float64)
    path = list(rig.path)
    twist = inputs.path_basis[:, [path.index(n) for n in names], :3, :3]
    twist = twist / np.linalg.norm(twist, axis=-2, keepdims=True)
    basis = np.concatenate([twist, rotations[:, -1:]], axis=1)
    out = distribute_forearm_twist(rel[:, :3, :3], rel[:, :3, 3], basis, s.twist_share)
    rotations[:, -1] = out[:, -1]
    if side_rot is None:
        return names, out[:, :-1]
    return names + tuple(n for n, _p in side), np.concatenate([out[:, :-1], side_rot], axis=1)


def _front(obj: bpy.types.Object, rig: RigChain, base_world: np.ndarray, parent_rest: np.ndarray | None
           ) -> np.ndarray | None:
    """The body's front in the chain's world frame (``base_world``: the chain's parent frame), for hinges the
    motion does not move (see ``core.hinges.body_front``), taken in the rest pose from the root bone's head,
    the tail of the bone the clavicle hangs from and the shoulder."""
    bones = obj.data.bones
    upper = bones[rig.ik_bones[0]] if rig.kind.startswith("THORAX") else bones[rig.base].parent if rig.base else None
    if upper is None:
        return None
    root = upper
    while root.parent is not None:
        root = root.parent
    shoulder = bones[rig.ik_bones[-3]]
    front = body_front(np.array(root.head_local), np.array(upper.tail_local), np.array(shoulder.head_local),
                       left="RIGHT" not in rig.kind)
    if front is None:
        return None
    if parent_rest is not None:  # armature space -> the chain parent's bone frame
        front = np.linalg.solve(parent_rest[:3, :3], front)
    return base_world[:3, :3] @ front


def _unkeyed_rotations(obj: bpy.types.Object, bones: list[str]) -> list[str]:
    """Those of ``bones`` without a rotation curve in the armature's action (one pass over its curves)."""
    adt = obj.animation_data
    if adt is None or adt.action is None:
        return list(bones)
    prefixes = {f'pose.bones["{bpy.utils.escape_identifier(b)}"].rotation': b for b in bones}
    starts = tuple(prefixes)
    keyed = set()
    for fc in animation.iter_fcurves(obj, adt.action):
        path = fc.data_path  # (read once: a property access per curve is this loop's cost)
        if path.startswith(starts):
            keyed.update(b for p, b in prefixes.items() if path.startswith(p))
    return [b for b in bones if b not in keyed]


def _captured_swing(obj: bpy.types.Object, rig: RigChain, frames: np.ndarray) -> dict[int, np.ndarray] | None:
    """``{k: (F, 3, 3)}`` the captured swing of each hinge whose rotation keys are gone, or None.

    A hinge's kept part (the forearm's twist, the wrist's deviation) comes from its motion; when its keys
    were deleted (a bad capture) it comes from the motion the import saw, frame by frame, so the solved
    flexion sits on the same forearm twist the target was captured with. Only the frames asked for are
    read from the stored array (a drag solves one frame).
    """
    stored = _stored_hinges(obj, _hinge_bones(rig))
    if stored is None or "quaternions" not in stored:
        return None
    n = len(rig.ik_bones)
    bare = _unkeyed_rotations(obj, [rig.ik_bones[n - 2], rig.ik_bones[n - 1]])
    if not bare:  # the usual case: the hinges keep their keys and their animated swing
        return None
    flat = stored["quaternions"]
    count = len(flat) // 8
    idx = np.clip(np.round(np.asarray(frames, dtype=np.float64) - float(stored["start"])).astype(int), 0, count - 1)
    if len(idx) == 1:
        quats = np.asarray(flat[8 * idx[0]:8 * idx[0] + 8], dtype=np.float64).reshape(1, 2, 4)
    else:
        quats = np.asarray(flat, dtype=np.float64).reshape(-1, 2, 4)[idx]
    return {k: quaternion_to_matrix(quats[:, j]) for j, k in enumerate((n - 2, n - 1)) if rig.ik_bones[k] in bare}


def chain_inputs(scene: bpy.types.Scene, obj: bpy.types.Object, frames: np.ndarray, *,
                 axes: dict[str, np.ndarray] | None = None, progress: Callable[[int], None] | None = None,
                 use_target: bool = True) -> ChainInputs:
    """Sample the chain's inputs of ``obj`` on ``frames`` (keys when exact, else ``frame_set``).

    ``use_target=False``: the chain only (the edit stack brings its own targets); ``target`` is identities then.
    """
    rig = resolve_chain(obj)
    target = check_target(obj) if use_target else None
    frames = np.asarray(frames, dtype=np.float64)
    ancestors = sampling.bone_path(obj, rig.base)
    side = _sampled_side_bones(obj, rig)
    p = len(rig.path)
    exact = sampling.pose_keys_are_exact(obj, ancestors + list(rig.path) + side)
    if exact and (target is None or sampling.object_keys_are_exact(target)):
        arm_world = sampling.object_basis_matrices(obj, frames)
        basis = sampling.pose_basis_matrices(obj, ancestors + list(rig.path) + side, frames)
        rests = np.array([obj.data.bones[n].matrix_local for n in ancestors], dtype=np.float64)
        base_pose = pose_matrices(rests, basis[:, :len(ancestors)])[:, -1] if ancestors else None
        path_basis = basis[:, len(ancestors):len(ancestors) + p]
        tgt = (sampling.object_basis_matrices(target, frames) if target is not None
               else np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy())
    else:
        bones = ([rig.base] if rig.base else []) + list(rig.path) + side
        objects = [obj] if target is None else [obj, target]
        worlds, pose, basis = sampling.sample_scene(scene, frames, objects, obj, bones, progress=progress)
        arm_world = worlds[:, 0]
        tgt = worlds[:, 1] if target is not None else np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy()
        base_pose = pose[:, 0] if rig.base else None
        lead = 1 if rig.base else 0
        path_basis = basis[:, lead:lead + p]
    side_basis = basis[:, basis.shape[1] - len(side):] if side else None
    return _build(obj, rig, arm_world, base_pose, path_basis, tgt, axes, frames, side_basis)


def current_inputs(scene: bpy.types.Scene, obj: bpy.types.Object, *, axes: dict[str, np.ndarray] | None = None,
                   rig: RigChain | None = None) -> ChainInputs:
    """The chain's inputs on the current, already evaluated frame (no frame change: fast); ``rig``: the
    resolved chain when the caller has it."""
    rig = resolve_chain(obj) if rig is None else rig
    target = check_target(obj)
    pose = obj.pose.bones
    arm_world = np.array(obj.matrix_world, dtype=np.float64)[None]
    base_pose = np.array(pose[rig.base].matrix, dtype=np.float64)[None] if rig.base else None
    path_basis = np.array([pose[n].matrix_basis for n in rig.path], dtype=np.float64)[None]
    side = _sampled_side_bones(obj, rig)
    side_basis = np.array([pose[n].matrix_basis for n in side], dtype=np.float64)[None] if side else None
    tgt = np.array(target.matrix_world, dtype=np.float64)[None]
    return _build(obj, rig, arm_world, base_pose, path_basis, tgt, axes, np.array([float(scene.frame_current)]),
                  side_basis)


def solver_options(scene: bpy.types.Scene, obj: bpy.types.Object, **overrides: object) -> SolverOptions:
    """The one adapter from ``obj.mocap_ik`` to ``core.SolverOptions`` (tolerances converted to metres).

    Raises:
        SolverError: a setting out of range (a script can set values the UI would refuse).
    """
    s = obj.mocap_ik
    metres = scene.unit_settings.scale_length or 1.0
    fps = scene.render.fps / (scene.render.fps_base or 1.0)
    opts: dict = {}
    for setting in SOLVER_SETTINGS:  # (each user setting declared once, in addon/settings.py)
        if setting.field:
            value = getattr(s, setting.name)
            opts[setting.field] = value.lower() if setting.kind is str else \
                value * metres if setting.unit == "LENGTH" else value
    # (a float property stores pi a little above it)
    opts.update(units_to_metres=metres, reach_window=max(1, int(round(REACH_SECONDS * fps))),
                lean_limit=min(float(s.lean_limit), float(np.pi)))
    opts.update(overrides)
    return SolverOptions(**opts)  # type: ignore[arg-type]


def _uses_orientation(obj: bpy.types.Object) -> bool:
    """Orientation is solved when it is on and has a weight (weight 0 means position only)."""
    s = obj.mocap_ik
    return s.use_orientation and s.orientation_weight > 0.0


def _targets(inputs: ChainInputs, use_orientation: bool) -> tuple[np.ndarray, np.ndarray | None]:
    pos = inputs.target[:, :3, 3]
    rot = inputs.target[:, :3, :3]
    return pos, (rot / np.linalg.norm(rot, axis=-2, keepdims=True)) if use_orientation else None


def ensure_hinge_axes(scene: bpy.types.Scene, obj: bpy.types.Object, *, fresh: bool = False,
                      rig: RigChain | None = None) -> dict[str, np.ndarray]:
    """Hinge axes of the chain, derived once from the armature's whole motion and kept in ``obj.mocap_ik``.

    The import derives them for every arm of the rig (:func:`derive_hinge_axes`: the motion is all there
    then); stored axes (set there, by Detect Hinge Axes or by the user) are used as given, so a one-frame
    solve and a bake bend the elbow about the same axis, and deleting the arm's keys later does not change
    them. ``fresh``: derive them again from the motion as it is now (Detect Hinge Axes). ``rig``: the resolved
    chain when the caller has it.
    """
    rig = resolve_chain(obj) if rig is None else rig
    axes = None if fresh else _hinge_axes(obj, rig)
    if axes is not None and "elbow_limits" in axes and "wrist_limits" in axes:
        _show(obj, rig, axes)
        return axes
    adt = obj.animation_data
    if adt is not None and adt.action is not None:
        lo, hi = adt.action.frame_range
    else:
        lo = hi = scene.frame_current
    _derive(scene, obj, rig, np.unique(np.round(np.linspace(lo, hi, min(CHUNK_FRAMES, int(hi - lo) + 1)))), axes)
    return _hinge_axes(obj, rig)  # type: ignore[return-value]


def _show(obj: bpy.types.Object, rig: RigChain, axes: dict[str, np.ndarray]) -> None:
    """Put the stored axes of ``rig``'s hinges into ``obj.mocap_ik`` (what the panel shows and the user edits),
    keeping the ones shown so far with the import's record of their own bones."""
    s, key = obj.mocap_ik, _hinge_bones(rig)
    if s.hinge_bones == key:
        return
    if s.hinge_bones:
        _store_hinges(obj, s.hinge_bones, elbow_axis=list(s.elbow_axis), wrist_axis=list(s.wrist_axis),
                      elbow_limits=list(s.elbow_limits), wrist_limits=list(s.wrist_limits))
    s.elbow_axis, s.wrist_axis = axes["elbow"], axes["wrist"]
    s.elbow_limits, s.wrist_limits = axes["elbow_limits"], axes["wrist_limits"]
    s.hinge_bones = key


def _derive(scene: bpy.types.Scene, obj: bpy.types.Object, rig: RigChain, frames: np.ndarray,
            axes: dict[str, np.ndarray] | None, *, show: bool = True) -> ChainFrames:
    """Derive the hinge axes and limits from the chain's motion on ``frames``, store them (in ``obj.mocap_ik``
    with ``show``, and in the record of their bones), return the chain's frames."""
    if sampling.object_keys_are_exact(obj):
        basis = sampling.pose_basis_matrices(obj, list(rig.path), frames)
    else:
        bones = ([rig.base] if rig.base else []) + list(rig.path)
        basis = sampling.sample_scene(scene, frames, [obj], obj, bones)[2]
        basis = basis[:, 1:] if rig.base else basis
    eye = np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy()
    inputs = _build(obj, rig, eye, eye if rig.base else None, basis, eye, axes)
    chain, n = inputs.chain, inputs.chain.n_joints
    values = dict(elbow_axis=chain.hinge_axes[n - 2].tolist(), wrist_axis=chain.hinge_axes[n - 1].tolist(),
                  elbow_limits=chain.limits[-2].tolist(), wrist_limits=chain.limits[-1].tolist())
    _store_hinges(obj, _hinge_bones(rig), **values)
    if show:
        s = obj.mocap_ik
        for name, value in values.items():
            setattr(s, name, value)
        s.hinge_bones = _hinge_bones(rig)
    return inputs.frames


#: The presets whose hinges the import derives (the thorax chains share their arm's elbow and wrist).
_ARMS = ("LEFT_ARM", "RIGHT_ARM", "THORAX", "THORAX_RIGHT")


def derive_hinge_axes(scene: bpy.types.Scene, obj: bpy.types.Object) -> bool:
    """At import: derive and store the hinge axes of every arm of ``obj`` from its whole motion, and the
    hinges' captured swing on every frame (used where their keys are deleted later, see
    :func:`_captured_swing`), from one sampling of the keys per arm; the chain set in ``obj.mocap_ik`` shows
    its own (the others are used when the user switches to them, :func:`_hinge_axes`).

    Returns False (nothing stored) when the armature has no arm chain: that is no error for an import.
    """
    try:
        rig = resolve_chain(obj)
    except ChainError:
        obj.mocap_ik.resolved_chain = ""
        return False
    adt = obj.animation_data
    if adt is None or adt.action is None or not sampling.object_keys_are_exact(obj):
        ensure_hinge_axes(scene, obj)
        return True
    lo, hi = adt.action.frame_range
    frames = np.arange(math.floor(lo), math.ceil(hi) + 1, dtype=np.float64)
    others = {}
    for kind in _ARMS:
        try:
            other = resolve_preset(obj, kind)
        except ChainError:
            continue
        others.setdefault(_hinge_bones(other), other)
    others.pop(_hinge_bones(rig), None)
    for key, other in [*others.items(), (_hinge_bones(rig), rig)]:
        fixed = _derive(scene, obj, other, frames, None, show=other is rig).fixed_rot[:, -2:]
        _store_hinges(obj, key, start=float(frames[0]),
                      quaternions=matrix_to_quaternion(fixed).reshape(-1).tolist())
    return True


def _write_pose(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray) -> None:
    """Set the IK bones' rotation channels (current frame, no keys) from ``(n, 3, 3)`` basis rotations.

    mathutils does the per-bone conversion here: for three bones it is much cheaper than numpy,
    and ``to_euler(order, compat)`` / ``make_compatible`` keep the values next to the current ones,
    so a drag never flips a channel by 360 degrees.
    """
    from mathutils import Matrix

    for name, rot in zip(rig.ik_bones, rotations):
        pb = obj.pose.bones[name]
        m = Matrix(rot.tolist())
        if pb.rotation_mode == 'QUATERNION':
            q = m.to_quaternion()
            q.make_compatible(pb.rotation_quaternion)
            pb.rotation_quaternion = q
        elif pb.rotation_mode == 'AXIS_ANGLE':
            axis, angle = m.to_quaternion().to_axis_angle()
            pb.rotation_axis_angle = (angle, *axis)
        else:
            pb.rotation_euler = m.to_euler(pb.rotation_mode, pb.rotation_euler)


class FrameResult(NamedTuple):
    """Result of :func:`solve_frame`."""

    position_error_mm: float
    angle_error_deg: float
    converged: bool
    iterations: int
    reachable: bool = True
    beyond_reach_mm: float = 0.0


def solve_frame(scene: bpy.types.Scene, obj: bpy.types.Object) -> FrameResult:
    """Solve the current frame and pose the chain's bones (no keys), with the bake's own kernel."""
    rig = resolve_chain(obj)
    axes = ensure_hinge_axes(scene, obj, rig=rig)
    inputs = current_inputs(scene, obj, axes=axes, rig=rig)
    pos, rot = _targets(inputs, _uses_orientation(obj))
    result = solve_sequence(inputs.chain, inputs.frames, pos, rot, solver_options(scene, obj))
    rotations = result.local_rotations[:1].copy()
    twist = _distribute_twist(obj, inputs, rotations)
    if twist is None:
        _write_pose(obj, inputs.rig, rotations[0])
    else:
        _write_pose(obj, inputs.rig._replace(ik_bones=inputs.rig.ik_bones + twist[0]),
                    np.concatenate([rotations[0], twist[1][0]]))
    metres = scene.unit_settings.scale_length or 1.0
    return FrameResult(float(result.position_error[0] * metres * 1000.0), float(np.degrees(result.angle_error[0])),
                       bool(result.converged[0]), int(result.iterations[0]), bool(result.reachable[0]),
                       float(result.beyond_reach_m[0] * 1000.0))


def _previous_values(obj: bpy.types.Object, source: bpy.types.Action | None, path: str, size: int,
                     frame: float) -> np.ndarray | None:
    """The source's values of the ``size`` channels of ``path`` at ``frame``, or None where a channel is not keyed
    before it (the baked block then continues from those keys without a sign or 2 pi jump)."""
    if source is None:
        return None
    out = np.empty(size)
    for i in range(size):
        fc = animation.find_fcurve(obj, source, path, i)
        keys = animation.read_curve(fc) if fc is not None else np.empty((0, 2))
        if not len(keys) or keys[0, 0] >= frame + 1:
            return None
        out[i] = np.interp(frame, keys[:, 0], keys[:, 1])
    return out


def _source_values(obj: bpy.types.Object, source: bpy.types.Action | None, path: str, frames: np.ndarray
                   ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The source's three channels of ``path`` on ``frames`` ``(F, 3)`` and on the frame after them ``(3,)`` (None
    where a channel has no key on or after that frame), or ``(None, None)`` where a channel is not keyed."""
    if source is None:
        return None, None
    on, after = np.empty((len(frames), 3)), np.empty(3)
    has_after = True
    for i in range(3):
        fc = animation.find_fcurve(obj, source, path, i)
        if fc is None or not len(fc.keyframe_points):
            return None, None
        on[:, i] = sampling.evaluate_fcurve(fc, frames)
        has_after &= fc.keyframe_points[-1].co[0] >= frames[-1] + 1.0
        after[i] = sampling.evaluate_fcurve(fc, np.array([frames[-1] + 1.0]))[0]
    return on, (after if has_after else None)


def _bone_curves(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray, source: bpy.types.Action | None,
                 first_frame: float) -> tuple[list[tuple[str, int, str]], list[np.ndarray], list[str]]:
    """F-curve specs and ``(F,)`` values for the IK bones' rotations, in each bone's rotation mode, continuous
    over the frames and with the source's key just before the range."""
    curves, columns, warnings = [], [], []
    for k, name in enumerate(rig.ik_bones):
        pb = obj.pose.bones[name]
        prefix = f'pose.bones["{bpy.utils.escape_identifier(name)}"].'
        if pb.rotation_mode == 'AXIS_ANGLE':
            pb.rotation_mode = 'QUATERNION'
            warnings.append(f"bone {name!r}: axis-angle rotation switched to quaternion for the bake")
        quaternion = pb.rotation_mode == 'QUATERNION'
        path = prefix + ("rotation_quaternion" if quaternion else "rotation_euler")
        prev = _previous_values(obj, source, path, 4 if quaternion else 3, first_frame - 1)
        prev = None if prev is None else prev[None]
        if quaternion:
            values = convert.rotations_to_quaternion(rotations[:, k:k + 1], prev)[:, 0]
        else:  # (the source's own values on the frames and after them keep the run off the other Euler solution)
            frames = first_frame + np.arange(len(rotations), dtype=np.float64)
            ref, after = _source_values(obj, source, path, frames)
            values = convert.rotations_to_euler(rotations[:, k:k + 1], [pb.rotation_mode], prev,
                                                None if ref is None else ref[:, None],
                                                None if after is None else after[None])[:, 0]
        for i in range(values.shape[1]):
            curves.append((path, i, name))
            columns.append(values[:, i])
    return curves, columns, warnings


def _keys_outside(obj: bpy.types.Object, source: bpy.types.Action | None, spec: tuple[str, int, str],
                  spans: list[tuple[float, float]]) -> np.ndarray:
    """``(N, 2)`` the source's keys of the curve ``spec`` outside every ``(first, last)`` frame span."""
    fc = animation.find_fcurve(obj, source, spec[0], spec[1]) if source is not None else None
    k = animation.read_curve(fc) if fc is not None else np.empty((0, 2))
    inside = np.zeros(len(k), dtype=bool)
    for lo, hi in spans:
        inside |= (k[:, 0] >= lo) & (k[:, 0] <= hi)
    return k[~inside]


def _merge_outside_range(obj: bpy.types.Object, source: bpy.types.Action | None, curves: list[tuple[str, int, str]],
                         columns: list[np.ndarray], frames: np.ndarray,
                         spans: list[tuple[float, float]] | None = None
                         ) -> list[tuple[tuple[str, int, str], np.ndarray, np.ndarray]]:
    """Per curve ``(spec, frames, values)``: the new keys inside the range (or inside each of ``spans``, the
    ``(first, last)`` frames of the solved runs), the source's keys, as they are, everywhere else."""
    spans = [(frames[0], frames[-1])] if spans is None else spans
    out = []
    for spec, values in zip(curves, columns):
        outside = _keys_outside(obj, source, spec, spans)
        f = np.concatenate([outside[:, 0], frames])
        v = np.concatenate([outside[:, 1], values])
        order = np.argsort(f, kind="stable")
        out.append((spec, f[order], v[order]))
    return out


def _assign_action(obj: bpy.types.Object, action: bpy.types.Action | None, slot_identifier: str | None) -> None:
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = action
    if action is not None and animation.uses_slots(action) and getattr(adt, "action_slot", None) is None:
        slots = [s for s in action.slots if s.identifier == slot_identifier] or \
                [s for s in action.slots if s.target_id_type == obj.id_type]
        if slots:
            adt.action_slot = slots[0]


def _slot_identifier(obj: bpy.types.Object) -> str | None:
    adt = obj.animation_data
    slot = getattr(adt, "action_slot", None) if adt is not None else None
    return slot.identifier if slot is not None else None


@dataclass(frozen=True)
class BakeReport:
    """What a bake did (also kept as JSON in ``obj.mocap_ik.report_json`` for the panel)."""

    chain: str
    frames: int
    converged: int
    max_position_error_mm: float
    mean_position_error_mm: float
    max_orientation_error_deg: float | None
    not_converged_frames: list[int]
    unreachable_frames: list[int]
    max_beyond_reach_mm: float
    worst_frame: int
    seconds: float
    #: what the solve found, one line per finding (scene frames), then the bake's own notes
    warnings: list[str] = field(default_factory=list)
    #: bake_edits: one entry per edit (name, target, window, blends, orientation, influence, frames solved)
    edits: list[dict] = field(default_factory=list)
    #: frames Max Lean held short of the target (the thorax at its bound), how far short at most, the first few
    held: int = 0
    max_held_short_mm: float = 0.0
    first_held_frames: list[int] = field(default_factory=list)
    #: the Sparse key mode: keys written on the chain's curves, the keys every frame would have been, and the largest
    #: distance (mm) of the hand as the keys play from the every-frame solve's hand (0, 0, 0: every frame keyed)
    keys: int = 0
    every_frame_keys: int = 0
    sparse_max_hand_mm: float = 0.0

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> BakeReport | None:
        """The report stored by :meth:`to_json`, or None (empty, or written by an older version)."""
        try:
            return cls(**json.loads(text))
        except (TypeError, ValueError):
            return None


#: ``targets(inputs, idx)``: the hand's ``(F, 3)`` target positions, ``(F, 3, 3)`` rotations (or None) and ``(F,)``
#: joint-space blend influence (or None: the solve as it is) for the sampled chunk ``inputs`` of the frames
#: ``all_frames[idx]``.
TargetsFn = Callable[[ChainInputs, np.ndarray], tuple[np.ndarray, "np.ndarray | None", "np.ndarray | None"]]


def _solve_range(scene: bpy.types.Scene, obj: bpy.types.Object, all_frames: np.ndarray,
                 progress: Callable[[float], None] | None, *, targets: TargetsFn | None = None
                 ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """Sample and solve ``all_frames`` in chunks: ``(F, n + m, 3, 3)`` basis rotations of the IK bones and of the
    ``m`` twist bones that follow the solved twist (``distributed_twist_bones(obj, rig)[:m]``, see
    :func:`_distribute_twist`; usually ``m = 0``), per-frame results (``held``: False where the solver says
    nothing of Max Lean), and the solver's findings (``IKResult.warnings``) with scene frame numbers, each
    prefixed with its chunk's frames when the range took several.

    The targets are the target object's (``obj.mocap_ik.target``), or what ``targets`` makes of each chunk.
    """
    axes = ensure_hinge_axes(scene, obj)
    opts = solver_options(scene, obj)
    total = len(all_frames)
    rotations = None
    per_frame = {k: np.empty(total, dtype=t) for k, t in (("position_error", float), ("angle_error", float),
                                                           ("converged", bool), ("reachable", bool),
                                                           ("beyond_reach_m", float), ("held", bool))}
    findings: list[str] = []
    last = None
    for start in range(0, total, CHUNK_FRAMES):
        # each chunk after the first starts with the previous chunk's last frame, already solved
        lead = 0 if last is None else 1
        chunk = all_frames[start - lead:start + CHUNK_FRAMES]
        inputs = chain_inputs(scene, obj, chunk, axes=axes, use_target=targets is None)
        influence = None
        if targets is None:
            pos, rot = _targets(inputs, _uses_orientation(obj))
        else:
            pos, rot, influence = targets(inputs, np.arange(start - lead, start - lead + len(chunk)))
        result: IKResult = solve_sequence(inputs.chain, inputs.frames, pos, rot, opts, first=last, influence=influence)
        last = result.q[-1]
        local = result.local_rotations.copy()
        twist = _distribute_twist(obj, inputs, local)  # after the solve: the next chunk starts from its q
        if twist is not None:
            local = np.concatenate([local, twist[1]], axis=1)
        if rotations is None:
            rotations = np.empty((total,) + local.shape[1:])
        sl = slice(start, start + len(chunk) - lead)
        rotations[sl] = local[lead:]
        for key, arr in per_frame.items():
            value = getattr(result, key)
            arr[sl] = False if value is None else value[lead:]  # (held: None where the mode does not say)
        prefix = f"frames {int(chunk[lead])}-{int(chunk[-1])}: " if total > CHUNK_FRAMES else ""
        findings += [prefix + scene_frames(w, chunk) for w in result.warnings]
        if progress is not None:
            progress(min(1.0, (start + len(chunk) - lead) / total))
    return rotations, per_frame, findings  # type: ignore[return-value]


def _write_runs(obj: bpy.types.Object, source: bpy.types.Action | None, new_action: bpy.types.Action,
                rig: RigChain, runs: list[tuple[np.ndarray, np.ndarray]], err_frames: np.ndarray,
                err_mm: np.ndarray, sparse: SparseFit | None = None) -> list[str]:
    """Key the solved rotations of each run ``(frames (F_r,), rotations (F_r, n, 3, 3))`` into ``new_action``,
    each run continuous with the source's key before it; every source key outside the runs is kept as it is.
    The error property is keyed on ``err_frames``. ``sparse`` (the Sparse key mode): each run keyed on the frames
    it picks per bone instead of every frame."""
    warnings: list[str] = []
    curves: list[tuple[str, int, str]] = []
    per_run = []
    for frames_r, rot_r in runs:
        c, cols, w = _bone_curves(obj, rig, rot_r, source, float(frames_r[0]))
        curves = curves or c
        warnings += w
        per_run.append(cols)
    spans = [(float(f[0]), float(f[-1])) for f, _r in runs]
    if sparse is not None:
        warnings += _write_sparse(obj, source, new_action, curves, runs, per_run, spans, sparse)
        obj[ERROR_PROPERTY] = 0.0
        animation.write_curves(obj, new_action, [(f'["{ERROR_PROPERTY}"]', 0, "Mocap IK")], err_frames,
                               err_mm[:, None])
        return warnings
    all_frames = np.concatenate([f for f, _r in runs])
    columns = [np.concatenate([cols[k] for cols in per_run]) for k in range(len(curves))]
    merged = _merge_outside_range(obj, source, curves, columns, all_frames, spans)
    obj[ERROR_PROPERTY] = 0.0
    total = len(all_frames)
    inside_only = [(spec, v) for spec, f, v in merged if len(f) == total]
    if inside_only:  # the common case (a whole clip): one bulk write
        animation.write_curves(obj, new_action, [spec for spec, _v in inside_only], all_frames,
                               np.stack([v for _spec, v in inside_only], axis=1))
    for spec, f, v in merged:
        if len(f) != total:
            animation.write_curves(obj, new_action, [spec], f, v[:, None])
    animation.write_curves(obj, new_action, [(f'["{ERROR_PROPERTY}"]', 0, "Mocap IK")], err_frames, err_mm[:, None])
    return warnings


class SparseFit:
    """The Sparse key mode of one bake: per run, the frames to key on each bone (:func:`addon.core.sparse.fit_keys`)
    such that the hand stays within ``key_tolerance`` (mm per 1.7 m of body) of the every-frame solve's hand, its
    rotation within ``key_angle_tolerance`` where the bake solves it, and every bone within BONE_ANGLE, as Blender
    plays the keys; it counts the keys and the largest hand error for the report."""

    #: every chain bone within this of its every-frame rotation (radians)
    BONE_ANGLE = float(np.radians(1.0))

    def __init__(self, scene: bpy.types.Scene, obj: bpy.types.Object, rig: RigChain) -> None:
        s = obj.mocap_ik
        self.scene, self.obj, self.rig = scene, obj, rig
        bones = obj.data.bones
        points = np.array([p for b in bones for p in (b.head_local, b.tail_local)], dtype=np.float64)
        height = float(np.ptp(points, axis=0).max() * obj.matrix_world.median_scale) if len(points) else 1.0
        self.tolerance = s.key_tolerance / 1000.0 / (scene.unit_settings.scale_length or 1.0) * height / 1.7
        self.turn = float(np.radians(s.key_angle_tolerance)) if _uses_orientation(obj) else None
        self.keys = self.every = 0
        self.hand_mm = 0.0

    def fit(self, frames: np.ndarray, curves: list[tuple[str, int, str]], columns: list[np.ndarray]
            ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per bone of ``curves``: its key frames (indices into ``frames``) and its channels' key slopes ``(F, c)``
        (on the key rows; twist bones: every frame, central differences)."""
        from ..core.kinematics import chain_arrays, forward_kinematics
        from ..core.sparse import fit_keys, slopes

        inputs = chain_inputs(self.scene, self.obj, frames, axes=_hinge_axes(self.obj, self.rig), use_target=False)
        arrays = chain_arrays(inputs.chain, inputs.frames, 1.0)
        names = list(dict.fromkeys(name for _p, _i, name in curves))
        chans = [np.stack([c for (_p, _i, n), c in zip(curves, columns) if n == name], axis=1) for name in names]
        modes = [self.obj.pose.bones[n].rotation_mode for n in names]
        rotation = [lambda v, m=m: sampling.basis_matrix(np.zeros((len(v), 3)), v, np.ones((len(v), 3)), m)[:, :3, :3]
                    for m in modes]
        ik = [names.index(n) for n in self.rig.ik_bones]
        twist = [k for k in range(len(names)) if k not in ik]  # (twist bones: every frame, the hand's FK has none)

        def hand(rots: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # (the IK bones', in order)
            pose = forward_kinematics(arrays, np.stack(rots, axis=1))
            return pose.end, pose.rot[:, -1], pose.pos

        keys, slope, hand_err, _bone_err = fit_keys([chans[k] for k in ik], [rotation[k] for k in ik], hand,
                                                     self.tolerance, self.BONE_ANGLE, self.turn)
        out = {names[k]: (key, g) for k, key, g in zip(ik, keys, slope)}
        for k in twist:
            out[names[k]] = (np.arange(len(frames)), slopes(chans[k]))
        self.hand_mm = max(self.hand_mm, hand_err * 1000.0 * (self.scene.unit_settings.scale_length or 1.0))
        return out


def _write_sparse(obj: bpy.types.Object, source: bpy.types.Action | None, new_action: bpy.types.Action,
                  curves: list[tuple[str, int, str]], runs: list[tuple[np.ndarray, np.ndarray]],
                  per_run: list[list[np.ndarray]], spans: list[tuple[float, float]], sparse: SparseFit) -> list[str]:
    """The Sparse key mode's keys: each run's picked frames per bone with the handles that play the every-frame
    curve's Hermite fit (:func:`addon.core.sparse.handles`), BEZIER (the run's last key LINEAR, to the source's next
    key), merged with the source's keys outside the runs, as they are (LINEAR)."""
    from ..core.sparse import handles

    picked = [sparse.fit(frames_r, curves, cols) for (frames_r, _r), cols in zip(runs, per_run)]
    channel = [sum(1 for c in curves[:k] if c[2] == spec[2]) for k, spec in enumerate(curves)]  # (within its bone)
    for k, spec in enumerate(curves):
        outside = _keys_outside(obj, source, spec, spans)
        parts = [(outside[:, 0], outside[:, 1], outside, outside, np.zeros(len(outside), dtype=bool))]
        for (frames_r, _r), cols, keys in zip(runs, per_run, picked):
            idx, slope = keys[spec[2]]
            col = cols[k][:, None]
            left, right = handles(idx, col, slope[:, channel[k]:channel[k] + 1])
            f = frames_r[idx]
            v = col[idx, 0]
            bez = np.ones(len(idx), dtype=bool)
            bez[-1] = False
            parts.append((f, v, np.stack([f + left[:, 0, 0], left[:, 0, 1]], 1),
                          np.stack([f + right[:, 0, 0], right[:, 0, 1]], 1), bez))
        f = np.concatenate([p[0] for p in parts])
        order = np.argsort(f, kind="stable")
        animation.write_bezier_curve(obj, new_action, spec, f[order], np.concatenate([p[1] for p in parts])[order],
                                     np.concatenate([p[2] for p in parts])[order],
                                     np.concatenate([p[3] for p in parts])[order],
                                     np.concatenate([p[4] for p in parts])[order])
        sparse.keys += sum(len(keys[spec[2]][0]) for keys in picked)
        sparse.every += sum(len(fr) for fr, _r in runs)
    return []


def bake(scene: bpy.types.Scene, obj: bpy.types.Object, frame_start: int, frame_end: int, *,
         progress: Callable[[float], None] | None = None) -> BakeReport:
    """Solve every frame of ``[frame_start, frame_end]`` and key the chain into a new action.

    The original action is kept (``obj.mocap_ik.original_action``); a previous bake's action is
    replaced. If anything fails, the armature keeps the action it had and nothing new remains.

    Args:
        progress: called with a fraction in [0, 1].
    """
    if frame_end < frame_start:
        raise MocapIKError(f"empty frame range {frame_start}..{frame_end}: the end must not be before the start")
    rig = resolve_chain(obj)
    check_target(obj)
    t0 = time.perf_counter()
    all_frames = np.arange(frame_start, frame_end + 1, dtype=np.float64)
    metres = scene.unit_settings.scale_length or 1.0

    def solve(_source: bpy.types.Action | None) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
        return _solve_range(scene, obj, all_frames, progress)

    def write(source: bpy.types.Action | None, new_action: bpy.types.Action,
              solved: tuple[np.ndarray, dict[str, np.ndarray], list[str]]) -> list[str]:
        rotations, res, _findings = solved
        keyed, notes = _keyed_rig(obj, rig, rotations)
        return _write_runs(obj, source, new_action, keyed, [(all_frames, rotations)], all_frames,
                           res["position_error"] * metres * 1000.0, sparse) + notes

    sparse = SparseFit(scene, obj, rig) if obj.mocap_ik.key_mode == 'SPARSE' else None
    (_rotations, res, findings), warnings = _bake_transaction(obj, solve, write)
    return _store_report(scene, obj, rig, all_frames, res, findings, warnings, t0, _uses_orientation(obj),
                         sparse=sparse)


def _keyed_rig(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray) -> tuple[RigChain, list[str]]:
    """The bones a bake keys (the IK bones, then the twist bones that follow the solved twist: the columns of
    ``rotations`` past the IK bones', see :func:`distributed_twist_bones`), and a note when the distribution
    found no twist bone."""
    twist_names = distributed_twist_bones(obj, rig)[:rotations.shape[1] - len(rig.ik_bones)]
    notes = []
    if obj.mocap_ik.use_twist_distribution and not twist_names:
        notes.append("Distribute Forearm Twist is on, but the forearm has no twist bone between the elbow "
                     f"({rig.ik_bones[-2]!r}) and the hand ({rig.hand!r}) and no twist bone hangs beside the arm: "
                     "nothing to distribute")
    return rig._replace(ik_bones=rig.ik_bones + twist_names), notes


def _bake_transaction(obj: bpy.types.Object, solve: Callable[[bpy.types.Action | None], object],
                      write: Callable[[bpy.types.Action | None, bpy.types.Action, object], list[str]]
                      ) -> tuple[object, list[str]]:
    """The bake transaction: ``solve(source)`` with the original motion assigned, then ``write(source, new_action,
    solved)`` into a copy of it, ``<action>_IK``, which replaces a previous bake. If anything fails, the armature
    keeps the action it had and nothing new remains. Returns what ``solve`` returned and ``write``'s warnings."""
    settings = obj.mocap_ik
    adt = obj.animation_data
    had_action = adt.action if adt is not None else None
    had_slot = _slot_identifier(obj)
    baked_before = settings.baked_action
    had_error = obj.get(ERROR_PROPERTY)  # the previous bake's value (its curve may be in had_action)
    source = had_action
    if baked_before is not None and had_action == baked_before:
        source = settings.original_action  # re-bake from the original motion, not from the last result
    new_action = None
    try:
        if source is not had_action:
            _assign_action(obj, source, had_slot)
        solved = solve(source)
        if baked_before is not None:
            # Free the name for the new result; the previous result is removed once this one is in place.
            baked_before.name = baked_before.name + "~previous"
        if source is not None:
            new_action = source.copy()
            new_action.name = f"{source.name}_IK"
        else:
            new_action = bpy.data.actions.new(f"{obj.name}_IK")
        _assign_action(obj, new_action, had_slot)
        if animation.uses_slots(new_action) and obj.animation_data.action_slot is None:
            obj.animation_data.action_slot = new_action.slots.new(obj.id_type, animation.SLOT_NAME)
        warnings = write(source, new_action, solved)
    except BaseException:
        # Leave the armature exactly as it was: its action, and no new action.
        _assign_action(obj, had_action, had_slot)
        if new_action is not None:
            bpy.data.actions.remove(new_action)
        if baked_before is not None and baked_before.name.endswith("~previous"):
            baked_before.name = baked_before.name[:-len("~previous")]
        if had_error is not None:
            obj[ERROR_PROPERTY] = had_error
        elif ERROR_PROPERTY in obj.keys():
            del obj[ERROR_PROPERTY]
        raise
    settings.original_action = source
    settings.baked_action = new_action
    if baked_before is not None and baked_before != new_action and baked_before.users == 0:
        bpy.data.actions.remove(baked_before)
    return solved, warnings


def _store_report(scene: bpy.types.Scene, obj: bpy.types.Object, rig: RigChain, all_frames: np.ndarray,
                  res: dict[str, np.ndarray], findings: list[str], notes: list[str], t0: float, use_orientation: bool,
                  edits: list[dict] | None = None, sparse: SparseFit | None = None) -> BakeReport:
    """The :class:`BakeReport` of the solved ``all_frames``, also kept as JSON in ``obj.mocap_ik.report_json``.

    Its warnings are the solver's ``findings`` (one line each, scene frames), then the bake's own ``notes``; a
    line of frames out of reach is added only where the solver's findings do not name them.
    """
    metres = scene.unit_settings.scale_length or 1.0
    err_mm = res["position_error"] * metres * 1000.0
    conv, reach, held = res["converged"], res["reachable"], res["held"]
    out = ~reach
    beyond_mm = float(res["beyond_reach_m"].max()) * 1000.0  # (metres already)
    warnings = list(findings)
    if out.any() and not any("out of reach" in w for w in findings):
        warnings.insert(0, f"{int(out.sum())} of {len(all_frames)} frames are out of reach or at its edge (up to "
                           f"{beyond_mm:.1f} mm beyond): the arm stretches toward the target there (first: frame "
                           f"{int(all_frames[out][0])})")
    report = BakeReport(
        chain=rig.kind, frames=len(all_frames), converged=int(conv.sum()),
        max_position_error_mm=float(err_mm.max()), mean_position_error_mm=float(err_mm.mean()),
        max_orientation_error_deg=float(np.degrees(res["angle_error"].max())) if use_orientation else None,
        not_converged_frames=[int(f) for f in all_frames[~conv & reach]],
        unreachable_frames=[int(f) for f in all_frames[out]],
        max_beyond_reach_mm=beyond_mm,
        worst_frame=int(all_frames[int(np.argmax(err_mm))]), seconds=time.perf_counter() - t0,
        warnings=warnings + notes, edits=list(edits or []), held=int(held.sum()),
        max_held_short_mm=float(err_mm[held].max()) if held.any() else 0.0,
        first_held_frames=[int(f) for f in all_frames[held][:FIRST_FRAMES]],
        keys=sparse.keys if sparse is not None else 0, every_frame_keys=sparse.every if sparse is not None else 0,
        sparse_max_hand_mm=sparse.hand_mm if sparse is not None else 0.0)
    obj.mocap_ik.report_json = report.to_json()
    return report


def restore_original(obj: bpy.types.Object) -> None:
    """Give the armature back its original action and drop the baked one."""
    settings = obj.mocap_ik
    baked = settings.baked_action
    if baked is None:
        raise MocapIKError(f"{obj.name!r} has no bake to undo")
    _assign_action(obj, settings.original_action, _slot_identifier(obj))
    settings.baked_action = None
    settings.original_action = None
    if ERROR_PROPERTY in obj.keys():
        del obj[ERROR_PROPERTY]
    if baked.users == 0:
        bpy.data.actions.remove(baked)


# ----------------------------------------------------------------------------- the edit stack


def influence_path(index: int) -> str:
    """Data path (on the armature object) of the influence of edit ``index``: what keying it creates."""
    return f"mocap_ik.edits[{index}].influence"


class _EditSpec(NamedTuple):
    index: int
    name: str
    target: bpy.types.Object
    window: EditWindow
    use_orientation: bool


def checked_edits(obj: bpy.types.Object) -> list[_EditSpec]:
    """The edits of ``obj``'s stack, checked: at least one, each with a target that exists and a valid window.

    Raises:
        EditError: no edits, an edit without target (or with a deleted one), a bad window.
    """
    edits = obj.mocap_ik.edits
    if not len(edits):
        raise EditError(f"{obj.name!r} has no edits: use Add Edit (it pins the hand, or pulls it to the selected "
                        f"object) first")
    out = []
    for i, edit in enumerate(edits):
        label = f"edit {i + 1} ({edit.name!r})"
        target = edit.target
        if target is None:
            raise EditError(f"{label} has no target: pick an object for it")
        if bpy.data.objects.get(target.name) != target or not any(target.name in s.objects for s in bpy.data.scenes):
            raise EditError(f"the target of {label} was deleted or is in no scene")
        window = EditWindow(edit.frame_start, edit.frame_end, edit.blend_in, edit.blend_out).check(label)
        out.append(_EditSpec(i, edit.name, target, window, bool(edit.use_orientation)))
    return out


def _sample_influence(scene: bpy.types.Scene, obj: bpy.types.Object, specs: list[_EditSpec], frames: np.ndarray
                      ) -> tuple[np.ndarray, list[bpy.types.FCurve], set[int]]:
    """``(E, F)`` influence of each edit on ``frames``; the curves of the action playing now that it came from
    (the bake carries them into the new action); and the edits whose influence was evaluated frame by frame.

    A curve in the active action alone is read from its keys; an influence with a driver, or on an armature
    whose NLA tracks play (their strips may hold it, or blend with the action), is read as Blender evaluates it,
    with one ``frame_set`` per frame; else the value as set.
    """
    adt = obj.animation_data
    action = adt.action if adt is not None else None
    nla = adt is not None and any(not t.mute and len(t.strips) for t in adt.nla_tracks)
    out = np.empty((len(specs), len(frames)))
    curves, evaluated = [], set()
    for e, spec in enumerate(specs):
        path = influence_path(spec.index)
        fc = animation.find_fcurve(obj, action, path, 0) if action is not None else None
        if fc is not None and len(fc.keyframe_points):
            curves.append(fc)
        if nla or (adt is not None and adt.drivers.find(path) is not None):
            evaluated.add(e)
        elif fc is not None and len(fc.keyframe_points):
            out[e] = sampling.evaluate_fcurve(fc, frames)
        else:
            out[e] = obj.mocap_ik.edits[spec.index].influence
    if evaluated:
        edits = obj.mocap_ik.edits
        current = (scene.frame_current, scene.frame_subframe)
        try:
            for j, frame in enumerate(frames):
                scene.frame_set(int(math.floor(frame)), subframe=float(frame - math.floor(frame)))
                for e in evaluated:
                    out[e, j] = edits[specs[e].index].influence
        finally:
            scene.frame_set(current[0], subframe=current[1])
    return np.clip(out, 0.0, 1.0), curves, evaluated


def _sample_targets(scene: bpy.types.Scene, targets: list[bpy.types.Object], frames: np.ndarray) -> np.ndarray:
    """``(E, F, 4, 4)`` world matrices of the edits' targets (keys when exact, else one ``frame_set`` loop)."""
    out = np.empty((len(targets), len(frames), 4, 4))
    slow = [e for e, t in enumerate(targets) if not sampling.object_keys_are_exact(t)]
    for e, t in enumerate(targets):
        if e not in slow:
            out[e] = sampling.object_basis_matrices(t, frames)
    if slow:
        worlds = sampling.sample_scene(scene, frames, [targets[e] for e in slow])[0]
        for j, e in enumerate(slow):
            out[e] = worlds[:, j]
    return out


def bake_edits(scene: bpy.types.Scene, obj: bpy.types.Object, *,
               progress: Callable[[float], None] | None = None) -> BakeReport:
    """Bake ``obj.mocap_ik.edits`` in one pass into the non-destructive ``<action>_IK`` action.

    Only the frames where some edit has a weight > 0 are solved, run by run (each run is one sequence that
    starts from the original pose); the hand's target there is the original hand moved toward each edit's
    target by its weight (``core.edits.blend_targets``, in list order). Every other frame keeps the source's
    keys as they are. A run is solved with orientation when an edit active in it uses orientation (and the
    orientation weight is > 0); its frames then also hold the hand's original rotation where no orientation
    edit pulls it. With Mode = Whole Clip the hand is solved toward the edits' targets at full strength and the
    solved pose is blended with the motion in joint space by the strongest edit's weight (``core.edits.joint_blend``),
    as Blender's constraint influence blends. The transaction, report, error curve and restore are :func:`bake`'s.

    Raises:
        EditError: see :func:`checked_edits`; or no frame with a weight > 0 (every influence 0).
    """
    rig = resolve_chain(obj)
    specs = checked_edits(obj)
    t0 = time.perf_counter()
    settings = obj.mocap_ik
    lo = min(s.window.frame_start for s in specs)
    hi = max(s.window.frame_end for s in specs)
    frames = np.arange(lo, hi + 1, dtype=np.float64)
    influence, influence_curves, evaluated = _sample_influence(scene, obj, specs, frames)  # as the user sees it
    weights = edit_weights([s.window for s in specs], influence, frames)
    runs = active_runs((weights > 0.0).any(axis=0))
    if not runs:
        raise EditError("no frame has an edit weight above 0 (every influence is 0 in its window): nothing to bake")
    use_rot = np.array([s.use_orientation for s in specs]) & (settings.orientation_weight > 0.0)
    joint_space = settings.mode == 'CLIP'  # (the whole-clip solver blends an edit in joint space)
    metres = scene.unit_settings.scale_length or 1.0
    total = sum(b - a for a, b in runs)

    def solve(_source: bpy.types.Action | None
              ) -> list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], list[str]]]:
        world = _sample_targets(scene, [s.target for s in specs], frames)
        edit_pos = world[..., :3, 3]
        edit_rot = world[..., :3, :3] / np.linalg.norm(world[..., :3, :3], axis=-2, keepdims=True)
        solved, done = [], 0
        for a, b in runs:
            # orientation is solved on a run when an edit active in it uses orientation
            oriented = bool((use_rot & (weights[:, a:b] > 0.0).any(axis=1)).any())

            def targets(inputs: ChainInputs, idx: np.ndarray, a: int = a, oriented: bool = oriented
                        ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
                hand_pos, hand_rot = animated_hand(inputs.chain, inputs.frames)
                sel = a + idx
                w, influence = weights[:, sel], None
                if joint_space:  # solved toward the targets at full strength, blended with the motion in joint space
                    w, influence = joint_blend(w)
                pos, rot = blend_targets(hand_pos, hand_rot, edit_pos[:, sel], edit_rot[:, sel], w, use_rot)
                return pos, (rot if oriented else None), influence

            def sub(fraction: float, done: int = done, n: int = b - a) -> None:
                if progress is not None:
                    progress((done + fraction * n) / total)

            rotations, res, found = _solve_range(scene, obj, frames[a:b], sub, targets=targets)
            res["oriented"] = np.full(b - a, oriented)
            if len(runs) > 1:  # (each run's findings count its own frames)
                found = [f"frames {int(frames[a])}-{int(frames[b - 1])}: {w}" for w in found]
            solved.append((frames[a:b], rotations, res, found))
            done += b - a
        return solved

    def write(source: bpy.types.Action | None, new_action: bpy.types.Action,
              solved: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], list[str]]]) -> list[str]:
        err = np.zeros(len(frames))  # 0 on the frames that keep their keys: the hand is where it was
        for (a, b), (_f, _r, res, _w) in zip(runs, solved):
            err[a:b] = res["position_error"] * metres * 1000.0
        keyed, notes = _keyed_rig(obj, rig, solved[0][1])
        warnings = _write_runs(obj, source, new_action, keyed, [(f, r) for f, r, _res, _w in solved], frames,
                               err, sparse) + notes
        for fc in influence_curves:  # keyed influence stays with the action that plays (the copy may lack it)
            if fc.id_data != new_action:
                animation.copy_fcurve(obj, fc, new_action)
        return warnings

    sparse = SparseFit(scene, obj, rig) if settings.key_mode == 'SPARSE' else None
    solved, warnings = _bake_transaction(obj, solve, write)
    res = {k: np.concatenate([r[k] for _f, _rot, r, _w in solved]) for k in solved[0][2]}
    solved_frames = np.concatenate([f for f, _rot, _r, _w in solved])
    findings = [w for _f, _rot, _r, found in solved for w in found]
    listed = []
    for e, spec in enumerate(specs):
        active = weights[e] > 0.0
        listed.append({"name": spec.name, "target": spec.target.name, "frame_start": int(spec.window.frame_start),
                       "frame_end": int(spec.window.frame_end), "blend_in": int(spec.window.blend_in),
                       "blend_out": int(spec.window.blend_out), "use_orientation": spec.use_orientation,
                       "influence": "animated" if e in evaluated
                       else "keyed" if any(fc.data_path == influence_path(spec.index) for fc in influence_curves)
                       else float(settings.edits[spec.index].influence),
                       "frames_active": int(active.sum()),
                       "frames_full": int((weights[e] >= 1.0).sum())})
    if len(runs) > 1:
        warnings.append(f"solved {len(runs)} separate runs of frames: " +
                        ", ".join(f"{int(frames[a])}-{int(frames[b - 1])}" for a, b in runs))
    return _store_report(scene, obj, rig, solved_frames, res, findings, warnings, t0, bool(res["oriented"].any()),
                         listed, sparse)
