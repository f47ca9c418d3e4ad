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
from ..core.errors import ChainError, MocapIKError
from ..core.solver import IKResult, SolverOptions, solve_sequence
from ..core.transforms import matrix_to_quaternion, quaternion_to_matrix
from ..core.twist import distribute_forearm_twist
from . import animation, convert, sampling
from .rig import RigChain, check_target, resolve_chain

__all__ = ["ChainInputs", "BakeReport", "chain_inputs", "solver_options", "solve_frame", "bake",
           "restore_original", "ensure_hinge_axes", "derive_hinge_axes", "ERROR_PROPERTY", "CHUNK_FRAMES"]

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


def _ancestors(obj: bpy.types.Object, name: str) -> list[str]:
    """Bone names from the root down to ``name`` (inclusive); empty for ``name == ""``."""
    out = []
    bone = obj.data.bones.get(name) if name else None
    while bone is not None:
        out.append(bone.name)
        bone = bone.parent
    return out[::-1]


def _keys_are_exact(obj: bpy.types.Object, bones: list[str]) -> bool:
    """True when the armature's pose of ``bones`` follows from its action's keys alone."""
    if not sampling.object_keys_are_exact(obj):
        return False
    for name in bones:
        pb = obj.pose.bones[name]
        b = obj.data.bones[name]
        if len(pb.constraints) or not b.use_inherit_rotation or b.inherit_scale != 'FULL' or not b.use_local_location:
            return False
    return True


def _hinge_bones(rig: RigChain) -> str:
    return f"{rig.ik_bones[-2]}|{rig.ik_bones[-1]}"


def _hinge_axes(obj: bpy.types.Object, rig: RigChain) -> dict[str, np.ndarray] | None:
    """Stored hinge axes and limits keyed by role (``elbow``, ``wrist``, ``elbow_limits``, ...), or None.

    None also when they were derived for other elbow and wrist bones than ``rig``'s (another chain preset).
    """
    s = obj.mocap_ik
    if s.hinge_bones and s.hinge_bones != _hinge_bones(rig):
        return None
    elbow, wrist = np.array(s.elbow_axis, dtype=np.float64), np.array(s.wrist_axis, dtype=np.float64)
    if np.linalg.norm(elbow) < 1e-6 or np.linalg.norm(wrist) < 1e-6:
        return None
    out = {"elbow": elbow, "wrist": wrist}
    for role in ("elbow", "wrist"):
        lo, hi = getattr(s, f"{role}_limits")
        if hi > lo:
            out[f"{role}_limits"] = np.array([lo, hi])
    return out


def _build(obj: bpy.types.Object, rig: RigChain, arm_world: np.ndarray, base_pose: np.ndarray | None,
           path_basis: np.ndarray, target: np.ndarray, axes: dict[str, np.ndarray] | None,
           frames: np.ndarray | None = None) -> ChainInputs:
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
                                       hinge_axes=hinge_axes, limits=limits, hinge_swing=swing)
    return ChainInputs(rig, chain, cf, target, path_basis)


def forearm_twist_bones(rig: RigChain) -> tuple[str, ...]:
    """The twist segments of the chain's path between the elbow and the wrist (``lowerarm02.L``), root first."""
    path = list(rig.path)
    elbow, wrist = path.index(rig.ik_bones[-2]), path.index(rig.ik_bones[-1])
    return tuple(b for b in path[elbow + 1:wrist] if b in rig.helpers)


def _distribute_twist(obj: bpy.types.Object, inputs: ChainInputs, rotations: np.ndarray
                      ) -> tuple[tuple[str, ...], np.ndarray] | None:
    """With *Distribute Forearm Twist* on and twist segments in the forearm: their basis rotations ``(F, m, 3, 3)``
    taking the share of the solved wrist's twist, and the wrist's compensated rotation written into ``rotations``
    (``(F, n, 3, 3)``, changed in place). None when the setting is off or the forearm has no twist segment."""
    s = obj.mocap_ik
    rig = inputs.rig
    names = forearm_twist_bones(rig)
    if not s.use_twist_distribution or not names or inputs.path_basis is None:
        return None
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
    return names, out[:, :-1]


#: Custom property on the armature: the hinges' captured swing per frame (see :func:`derive_hinge_axes`).
SWING_PROPERTY = "mocap_ik_hinge_swing"


def _unkeyed_rotations(obj: bpy.types.Object, bones: list[str]) -> list[str]:
    """Those of ``bones`` without a rotation curve in the armature's action (one pass over its curves)."""
    adt = obj.animation_data
    if adt is None or adt.action is None:
        return list(bones)
    prefixes = {f'pose.bones["{bpy.utils.escape_identifier(b)}"].rotation': b for b in bones}
    keyed = {b for fc in animation.iter_fcurves(obj, adt.action) for p, b in prefixes.items()
             if fc.data_path.startswith(p)}
    return [b for b in bones if b not in keyed]


def _captured_swing(obj: bpy.types.Object, rig: RigChain, frames: np.ndarray) -> dict[int, np.ndarray] | None:
    """``{k: (F, 3, 3)}`` the captured swing of each hinge whose rotation keys are gone, or None.

    A hinge's kept part (the forearm's twist, the wrist's deviation) comes from its motion; when its keys
    were deleted (a bad capture) it comes from the motion the import saw, frame by frame, so the solved
    flexion sits on the same forearm twist the target was captured with. Only the frames asked for are
    read from the stored array (a drag solves one frame).
    """
    stored = obj.get(SWING_PROPERTY)
    if stored is None or stored.get("bones") != _hinge_bones(rig):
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
                 axes: dict[str, np.ndarray] | None = None, progress: Callable[[int], None] | None = None
                 ) -> ChainInputs:
    """Sample the chain's inputs of ``obj`` on ``frames`` (keys when exact, else ``frame_set``)."""
    rig = resolve_chain(obj)
    target = check_target(obj)
    frames = np.asarray(frames, dtype=np.float64)
    ancestors = _ancestors(obj, rig.base)
    if _keys_are_exact(obj, ancestors + list(rig.path)) and sampling.object_keys_are_exact(target):
        arm_world = sampling.object_basis_matrices(obj, frames)
        basis = sampling.pose_basis_matrices(obj, ancestors + list(rig.path), frames)
        rests = np.array([obj.data.bones[n].matrix_local for n in ancestors], dtype=np.float64)
        base_pose = pose_matrices(rests, basis[:, :len(ancestors)])[:, -1] if ancestors else None
        path_basis = basis[:, len(ancestors):]
        tgt = sampling.object_basis_matrices(target, frames)
    else:
        bones = ([rig.base] if rig.base else []) + list(rig.path)
        worlds, pose, basis = sampling.sample_scene(scene, frames, [obj, target], obj, bones, progress=progress)
        arm_world, tgt = worlds[:, 0], worlds[:, 1]
        base_pose = pose[:, 0] if rig.base else None
        path_basis = basis[:, 1:] if rig.base else basis
    return _build(obj, rig, arm_world, base_pose, path_basis, tgt, axes, frames)


def current_inputs(scene: bpy.types.Scene, obj: bpy.types.Object, *, axes: dict[str, np.ndarray] | None = None
                   ) -> ChainInputs:
    """The chain's inputs on the current, already evaluated frame (no frame change: fast)."""
    rig = resolve_chain(obj)
    target = check_target(obj)
    pose = obj.pose.bones
    arm_world = np.array(obj.matrix_world, dtype=np.float64)[None]
    base_pose = np.array(pose[rig.base].matrix, dtype=np.float64)[None] if rig.base else None
    path_basis = np.array([pose[n].matrix_basis for n in rig.path], dtype=np.float64)[None]
    tgt = np.array(target.matrix_world, dtype=np.float64)[None]
    return _build(obj, rig, arm_world, base_pose, path_basis, tgt, axes, np.array([float(scene.frame_current)]))


def solver_options(scene: bpy.types.Scene, obj: bpy.types.Object, **overrides: object) -> SolverOptions:
    """The one adapter from ``obj.mocap_ik`` to ``core.SolverOptions`` (tolerances converted to metres).

    Raises:
        SolverError: a setting out of range (a script can set values the UI would refuse).
    """
    s = obj.mocap_ik
    metres = scene.unit_settings.scale_length or 1.0
    fps = scene.render.fps / (scene.render.fps_base or 1.0)
    opts = dict(mode=s.mode.lower(), damping=s.damping, max_iterations=s.max_iterations,
                tolerance=s.tolerance * metres, angle_tolerance=s.angle_tolerance,
                orientation_weight=s.orientation_weight, units_to_metres=metres,
                settle_iterations=s.settle_iterations, use_limits=s.use_joint_limits,
                reach_window=max(1, int(round(0.25 * fps))))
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


def ensure_hinge_axes(scene: bpy.types.Scene, obj: bpy.types.Object) -> dict[str, np.ndarray]:
    """Hinge axes of the chain, derived once from the armature's whole motion and kept in ``obj.mocap_ik``.

    The import derives them (:func:`derive_hinge_axes`: the motion is all there then); stored axes (set
    there, by Detect Hinge Axes or by the user) are used as given, so a one-frame solve and a bake bend the
    elbow about the same axis, and deleting the arm's keys later does not change them.
    """
    rig = resolve_chain(obj)
    axes = _hinge_axes(obj, rig)
    if axes is not None and "elbow_limits" in axes and "wrist_limits" in axes:
        return axes
    adt = obj.animation_data
    if adt is not None and adt.action is not None:
        lo, hi = adt.action.frame_range
    else:
        lo = hi = scene.frame_current
    _derive(scene, obj, rig, np.unique(np.round(np.linspace(lo, hi, min(CHUNK_FRAMES, int(hi - lo) + 1)))), axes)
    return _hinge_axes(obj, rig)  # type: ignore[return-value]


def _derive(scene: bpy.types.Scene, obj: bpy.types.Object, rig: RigChain, frames: np.ndarray,
            axes: dict[str, np.ndarray] | None) -> ChainFrames:
    """Derive the hinge axes and limits from the chain's motion on ``frames``, store them, return the frames."""
    if sampling.object_keys_are_exact(obj):
        basis = sampling.pose_basis_matrices(obj, list(rig.path), frames)
    else:
        bones = ([rig.base] if rig.base else []) + list(rig.path)
        basis = sampling.sample_scene(scene, frames, [obj], obj, bones)[2]
        basis = basis[:, 1:] if rig.base else basis
    eye = np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy()
    inputs = _build(obj, rig, eye, eye if rig.base else None, basis, eye, axes)
    chain, n, s = inputs.chain, inputs.chain.n_joints, obj.mocap_ik
    s.elbow_axis = chain.hinge_axes[n - 2]
    s.wrist_axis = chain.hinge_axes[n - 1]
    s.elbow_limits = chain.limits[-2]
    s.wrist_limits = chain.limits[-1]
    s.hinge_bones = _hinge_bones(rig)
    return inputs.frames


def derive_hinge_axes(scene: bpy.types.Scene, obj: bpy.types.Object) -> bool:
    """At import: derive and store the hinge axes of ``obj``'s chain from its whole motion, and the hinges'
    captured swing on every frame (used where their keys are deleted later, see :func:`_captured_swing`),
    both from one sampling of the keys.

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
    fixed = _derive(scene, obj, rig, frames, None).fixed_rot[:, -2:]
    obj[SWING_PROPERTY] = {"bones": _hinge_bones(rig), "start": float(frames[0]),
                           "quaternions": matrix_to_quaternion(fixed).reshape(-1).tolist()}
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
    axes = ensure_hinge_axes(scene, obj)
    inputs = current_inputs(scene, obj, axes=axes)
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
        else:
            values = convert.rotations_to_euler(rotations[:, k:k + 1], [pb.rotation_mode], prev)[:, 0]
        for i in range(values.shape[1]):
            curves.append((path, i, name))
            columns.append(values[:, i])
    return curves, columns, warnings


def _merge_outside_range(obj: bpy.types.Object, source: bpy.types.Action | None, curves: list[tuple[str, int, str]],
                         columns: list[np.ndarray], frames: np.ndarray
                         ) -> list[tuple[tuple[str, int, str], np.ndarray, np.ndarray]]:
    """Per curve ``(spec, frames, values)``: the new keys inside the range, the source's keys outside it."""
    lo, hi = frames[0], frames[-1]
    out = []
    for spec, values in zip(curves, columns):
        fc = animation.find_fcurve(obj, source, spec[0], spec[1]) if source is not None else None
        k = animation.read_curve(fc) if fc is not None else np.empty((0, 2))
        outside = k[(k[:, 0] < lo) | (k[:, 0] > hi)]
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
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> BakeReport | None:
        """The report stored by :meth:`to_json`, or None (empty, or written by an older version)."""
        try:
            return cls(**json.loads(text))
        except (TypeError, ValueError):
            return None


def _solve_range(scene: bpy.types.Scene, obj: bpy.types.Object, all_frames: np.ndarray,
                 progress: Callable[[float], None] | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Sample and solve ``all_frames`` in chunks: ``(F, n + m, 3, 3)`` basis rotations of the IK bones and of the
    ``m`` forearm twist bones that take a share of the wrist's twist (``forearm_twist_bones(rig)[:m]``, see
    :func:`_distribute_twist`; usually ``m = 0``), and per-frame results."""
    axes = ensure_hinge_axes(scene, obj)
    opts = solver_options(scene, obj)
    total = len(all_frames)
    rotations = None
    per_frame = {k: np.empty(total, dtype=t) for k, t in (("position_error", float), ("angle_error", float),
                                                           ("converged", bool), ("reachable", bool),
                                                           ("beyond_reach_m", float))}
    last = None
    for start in range(0, total, CHUNK_FRAMES):
        # each chunk after the first starts with the previous chunk's last frame, already solved
        lead = 0 if last is None else 1
        chunk = all_frames[start - lead:start + CHUNK_FRAMES]
        inputs = chain_inputs(scene, obj, chunk, axes=axes)
        pos, rot = _targets(inputs, _uses_orientation(obj))
        result: IKResult = solve_sequence(inputs.chain, inputs.frames, pos, rot, opts, first=last)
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
            arr[sl] = getattr(result, key)[lead:]
        if progress is not None:
            progress(min(1.0, (start + len(chunk) - lead) / total))
    return rotations, per_frame  # type: ignore[return-value]


def _write_bake(obj: bpy.types.Object, source: bpy.types.Action | None, new_action: bpy.types.Action,
                rig: RigChain, rotations: np.ndarray, all_frames: np.ndarray, err_mm: np.ndarray) -> list[str]:
    """Key the solved rotations (and the error property) into ``new_action``; frames outside keep the source's."""
    curves, columns, warnings = _bone_curves(obj, rig, rotations, source, float(all_frames[0]))
    merged = _merge_outside_range(obj, source, curves, columns, all_frames)
    obj[ERROR_PROPERTY] = 0.0
    total = len(all_frames)
    inside_only = [(spec, v) for spec, f, v in merged if len(f) == total]
    if inside_only:  # the common case (a whole clip): one bulk write
        animation.write_curves(obj, new_action, [spec for spec, _v in inside_only], all_frames,
                               np.stack([v for _spec, v in inside_only], axis=1))
    for spec, f, v in merged:
        if len(f) != total:
            animation.write_curves(obj, new_action, [spec], f, v[:, None])
    animation.write_curves(obj, new_action, [(f'["{ERROR_PROPERTY}"]', 0, "Mocap IK")], all_frames, err_mm[:, None])
    return warnings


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
    settings = obj.mocap_ik
    rig = resolve_chain(obj)
    check_target(obj)
    t0 = time.perf_counter()
    adt = obj.animation_data
    had_action = adt.action if adt is not None else None
    had_slot = _slot_identifier(obj)
    baked_before = settings.baked_action
    had_error = obj.get(ERROR_PROPERTY)  # the previous bake's value (its curve may be in had_action)
    source = had_action
    if baked_before is not None and had_action == baked_before:
        source = settings.original_action  # re-bake from the original motion, not from the last result
    new_action = None
    all_frames = np.arange(frame_start, frame_end + 1, dtype=np.float64)
    try:
        if source is not had_action:
            _assign_action(obj, source, had_slot)
        rotations, res = _solve_range(scene, obj, all_frames, progress)
        twist_names = forearm_twist_bones(rig)[:rotations.shape[1] - len(rig.ik_bones)]
        metres = scene.unit_settings.scale_length or 1.0
        err_mm = res["position_error"] * metres * 1000.0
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
        keyed = rig._replace(ik_bones=rig.ik_bones + twist_names)  # the twist bones' keys too, when distributed
        warnings = _write_bake(obj, source, new_action, keyed, rotations, all_frames, err_mm)
        if settings.use_twist_distribution and not twist_names:
            warnings.append("Distribute Forearm Twist is on, but the forearm has no twist bone between the elbow "
                            f"({rig.ik_bones[-2]!r}) and the hand ({rig.hand!r}): nothing to distribute")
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
    conv, reach = res["converged"], res["reachable"]
    out = ~reach
    if out.any():
        warnings.insert(0, f"{int(out.sum())} of {len(all_frames)} frames are out of reach or at its edge (up to "
                           f"{float(res['beyond_reach_m'].max()) * metres * 1000.0:.1f} mm beyond): the arm stretches "
                           f"toward the target there (first: frame {int(all_frames[out][0])})")
    report = BakeReport(
        chain=rig.kind, frames=len(all_frames), converged=int(conv.sum()),
        max_position_error_mm=float(err_mm.max()), mean_position_error_mm=float(err_mm.mean()),
        max_orientation_error_deg=float(np.degrees(res["angle_error"].max())) if _uses_orientation(obj) else None,
        not_converged_frames=[int(f) for f in all_frames[~conv & reach]],
        unreachable_frames=[int(f) for f in all_frames[out]],
        max_beyond_reach_mm=float(res["beyond_reach_m"].max() * metres * 1000.0),
        worst_frame=int(all_frames[int(np.argmax(err_mm))]), seconds=time.perf_counter() - t0, warnings=warnings)
    settings.report_json = report.to_json()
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
