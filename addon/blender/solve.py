# SPDX-License-Identifier: GPL-3.0-or-later
"""Solve the chain of an armature on one frame (pose only) or on a frame range (baked to keys).

Three passes, like ``anim_utils.bake_action``: sample (the target's world matrix and the
chain's parent pose, from the keys when that is exact, else with one ``frame_set`` loop),
solve (``core.solve_sequence`` on arrays), write (one new action, keys in bulk). The bake is
non-destructive: the armature's action is copied, the chain bones' rotation curves of the copy
are replaced, and the copy is assigned; the original stays untouched and can be restored.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import bpy
import numpy as np

from ..core.chain import BALL, HINGE, ArmChain, ChainFrames, make_chain_frames
from ..core.errors import MocapIKError
from ..core.single_frame import OneFrameChain, one_frame_arrays, one_frame_chain, solve_one_frame
from ..core.solver import IKResult, solve_sequence
from . import animation, convert, sampling
from .rig import RigChain, check_target, resolve_chain

__all__ = ["ChainInputs", "chain_inputs", "solver_options", "solve_frame", "bake", "restore_original",
           "ERROR_PROPERTY", "CHUNK_FRAMES"]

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


def _rotation_only(m: np.ndarray) -> np.ndarray:
    """Rotation part of ``(..., 3, 3)`` matrices with the scale divided out of each column."""
    return m / np.linalg.norm(m, axis=-2, keepdims=True)


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of a rest matrix (rotation + translation): cheaper and exacter than np.linalg.inv."""
    out = np.eye(4)
    rt = m[:3, :3].T
    out[:3, :3] = rt
    out[:3, 3] = -rt @ m[:3, 3]
    return out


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


def _pose_fk(obj: bpy.types.Object, names: list[str], basis: np.ndarray) -> np.ndarray:
    """``(F, B, 4, 4)`` armature-space pose matrices of an ancestor path ``names`` (root first)."""
    rest = np.array([np.array(obj.data.bones[n].matrix_local) for n in names])
    out = np.empty_like(basis)
    for b in range(len(names)):
        if b == 0:
            out[:, 0] = rest[0] @ basis[:, 0]
        else:
            rel = _rigid_inverse(rest[b - 1]) @ rest[b]
            out[:, b] = out[:, b - 1] @ rel @ basis[:, b]
    return out


def _hinge_axes(obj: bpy.types.Object) -> dict[str, np.ndarray] | None:
    """Stored hinge axes and limits keyed by role (``elbow``, ``wrist``, ``elbow_limits``, ...), or None."""
    s = obj.mocap_ik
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
           path_basis: np.ndarray, target: np.ndarray, axes: dict[str, np.ndarray] | None) -> ChainInputs:
    """Assemble the chain from per-frame armature data.

    Args:
        arm_world: ``(F, 4, 4)`` armature object world matrices.
        base_pose: ``(F, 4, 4)`` armature-space pose of ``rig.base`` (None when the chain starts at a root).
        path_basis: ``(F, P, 4, 4)`` ``matrix_basis`` of every bone in ``rig.path``.
        target: ``(F, 4, 4)`` target world matrices.
    """
    f = arm_world.shape[0]
    base_world = arm_world if base_pose is None else arm_world @ base_pose
    rest = {n: np.array(obj.data.bones[n].matrix_local) for n in rig.path}
    parent_rest = np.array(obj.data.bones[rig.base].matrix_local) if rig.base else np.eye(4)
    n = len(rig.ik_bones)
    pre = np.empty((f, n, 4, 4))
    anim = np.empty((f, n, 3, 3))
    acc = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    prev_rest = parent_rest
    k = 0
    for p, name in enumerate(rig.path):
        rel = _rigid_inverse(prev_rest) @ rest[name]
        basis = path_basis[:, p]
        if name in rig.ik_bones:
            loc = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
            loc[:, :3, 3] = basis[:, :3, 3]
            pre[:, k] = acc @ rel @ loc
            anim[:, k] = _rotation_only(basis[:, :3, :3])
            acc = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
            k += 1
        else:  # a fixed bone between IK joints (the clavicle): fold its animated pose into the next pre
            acc = acc @ rel @ basis
        prev_rest = rest[name]
    types = (BALL,) * (n - 2) + (HINGE, HINGE)
    hinge_axes = None if axes is None else {n - 2: axes["elbow"], n - 1: axes["wrist"]}
    limits = None
    if axes is not None:
        limits = np.full((3 * (n - 2) + 2, 2), np.nan)
        for row, role in ((-2, "elbow"), (-1, "wrist")):
            if f"{role}_limits" in axes:
                limits[row] = axes[f"{role}_limits"]
    hand = obj.data.bones[rig.hand]
    chain, frames = make_chain_frames(base_world, pre, anim, np.array([0.0, hand.length, 0.0]), types,
                                      names=rig.ik_bones, hinge_axes=hinge_axes, limits=limits)
    return ChainInputs(rig, chain, frames, target)


def _one_frame(obj: bpy.types.Object, rig: RigChain, arm_world: np.ndarray, base_pose: np.ndarray | None,
               path_basis: np.ndarray, axes: dict[str, np.ndarray] | None) -> OneFrameChain | None:
    """:func:`_build` for one frame (``(4, 4)`` / ``(P, 4, 4)`` inputs) on Python floats, or None.

    None (use ``_build``) when the axes or limits are not all stored (they must be derived from the
    motion), or ``core.one_frame_chain`` declines (an input is not finite: ``_build`` raises the error).
    """
    if axes is None or "elbow_limits" not in axes or "wrist_limits" not in axes:
        return None
    if sum(name in rig.ik_bones for name in rig.path) != len(rig.ik_bones):
        return None
    bones = obj.data.bones
    names = list(rig.path) + ([rig.base] if rig.base else [])
    rests = np.array([bones[name].matrix_local for name in names], dtype=np.float64).reshape(len(names), 16).tolist()
    base = None if base_pose is None else base_pose.reshape(16).tolist()
    return one_frame_chain(arm_world.reshape(16).tolist(), base,
                           rests[:len(rig.path)], rests[-1] if rig.base else None,
                           path_basis.reshape(len(rig.path), 16).tolist(), [name in rig.ik_bones for name in rig.path],
                           (axes["elbow"].tolist(), axes["wrist"].tolist()),
                           (axes["elbow_limits"].tolist(), axes["wrist_limits"].tolist()),
                           (0.0, bones[rig.hand].length, 0.0))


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
        base_pose = _pose_fk(obj, ancestors, basis[:, :len(ancestors)])[:, -1] if ancestors else None
        path_basis = basis[:, len(ancestors):]
        tgt = sampling.object_basis_matrices(target, frames)
    else:
        bones = ([rig.base] if rig.base else []) + list(rig.path)
        worlds, pose, basis = sampling.sample_scene(scene, frames, [obj, target], obj, bones, progress=progress)
        arm_world, tgt = worlds[:, 0], worlds[:, 1]
        base_pose = pose[:, 0] if rig.base else None
        path_basis = basis[:, 1:] if rig.base else basis
    return _build(obj, rig, arm_world, base_pose, path_basis, tgt, axes)


def current_inputs(obj: bpy.types.Object, *, axes: dict[str, np.ndarray] | None = None) -> ChainInputs:
    """The chain's inputs on the current, already evaluated frame (no frame change: fast)."""
    return _frame_inputs(*_current_one(obj, axes))


def _frame_inputs(rig: RigChain, one: OneFrameChain | None, tgt: np.ndarray, raw: tuple) -> ChainInputs:
    """The :class:`ChainInputs` of a :func:`_current_one` result."""
    if one is not None:
        return ChainInputs(rig, *one_frame_arrays(one, rig.ik_bones), tgt[None])
    return _build(*raw)


def _current_one(obj: bpy.types.Object, axes: dict[str, np.ndarray] | None
                 ) -> tuple[RigChain, OneFrameChain | None, np.ndarray, tuple]:
    """The current frame's chain on Python floats (None when ``_build`` must do it), the target's
    ``(4, 4)`` world matrix and ``_build``'s arguments."""
    rig = resolve_chain(obj)
    target = check_target(obj)
    pose = obj.pose.bones
    arm_world = np.array(obj.matrix_world, dtype=np.float64)
    base_pose = np.array(pose[rig.base].matrix, dtype=np.float64) if rig.base else None
    path_basis = np.array([pose[n].matrix_basis for n in rig.path], dtype=np.float64)
    tgt = np.array(target.matrix_world, dtype=np.float64)
    one = _one_frame(obj, rig, arm_world, base_pose, path_basis, axes)
    raw = (obj, rig, arm_world[None], None if base_pose is None else base_pose[None], path_basis[None], tgt[None],
           axes)
    return rig, one, tgt, raw


def solver_options(scene: bpy.types.Scene, obj: bpy.types.Object) -> dict:
    """Keyword options of ``core.solve_sequence`` from ``obj.mocap_ik`` (tolerances converted to metres)."""
    s = obj.mocap_ik
    metres = scene.unit_settings.scale_length or 1.0
    opts = dict(mode=s.mode.lower(), damping=s.damping, max_iterations=s.max_iterations,
                tolerance=s.tolerance * metres, angle_tolerance=s.angle_tolerance,
                orientation_weight=s.orientation_weight if s.use_orientation else 0.0,
                units_to_metres=metres, settle_iterations=s.settle_iterations)
    if s.mode == 'SEED':
        for key in ("tolerance", "angle_tolerance", "settle_iterations"):
            opts.pop(key)
    return opts


def _limit_options(obj: bpy.types.Object, chain: ArmChain) -> dict:
    """``limits`` option: the chain's own hinge limits, or none when the user turned joint limits off."""
    if obj.mocap_ik.use_joint_limits:
        return {}
    return {"limits": np.tile([-np.inf, np.inf], (chain.n_dof, 1))}


def _uses_orientation(obj: bpy.types.Object) -> bool:
    """Orientation is solved when it is on and has a weight (weight 0 means position only)."""
    s = obj.mocap_ik
    return s.use_orientation and s.orientation_weight > 0.0


def _targets(inputs: ChainInputs, use_orientation: bool) -> tuple[np.ndarray, np.ndarray | None]:
    pos = inputs.target[:, :3, 3]
    rot = _rotation_only(inputs.target[:, :3, :3]) if use_orientation else None
    return pos, rot


def ensure_hinge_axes(scene: bpy.types.Scene, obj: bpy.types.Object) -> dict[str, np.ndarray]:
    """Hinge axes of the chain, derived once from the armature's motion and kept in ``obj.mocap_ik``.

    Stored axes (set here or by the user) are used as given, so a single-frame solve and a bake
    bend the elbow about the same axis.
    """
    axes = _hinge_axes(obj)
    if axes is not None and "elbow_limits" in axes and "wrist_limits" in axes:
        return axes
    adt = obj.animation_data
    if adt is not None and adt.action is not None:
        lo, hi = adt.action.frame_range
    else:
        lo = hi = scene.frame_current
    frames = np.unique(np.round(np.linspace(lo, hi, min(CHUNK_FRAMES, int(hi - lo) + 1))))
    if sampling.object_keys_are_exact(obj):
        rig = resolve_chain(obj)
        basis = sampling.pose_basis_matrices(obj, list(rig.path), frames)
        f = len(frames)
        eye = np.broadcast_to(np.eye(4), (f, 4, 4))
        inputs = _build(obj, rig, eye.copy(), None if not rig.base else eye.copy(), basis, eye.copy(), axes)
    else:
        inputs = chain_inputs(scene, obj, frames, axes=axes)
    chain = inputs.chain
    n = chain.n_joints
    s = obj.mocap_ik
    s.elbow_axis = chain.hinge_axes[n - 2]
    s.wrist_axis = chain.hinge_axes[n - 1]
    s.elbow_limits = chain.limits[-2]
    s.wrist_limits = chain.limits[-1]
    return _hinge_axes(obj)


def _write_pose(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray) -> None:
    """Set the IK bones' rotation channels (current frame, no keys) from ``(n, 3, 3)`` basis rotations
    (or n row-major 9-sequences).

    mathutils does the per-bone conversion here: for three bones it is much cheaper than numpy,
    and ``to_euler(order, compat)`` / ``make_compatible`` keep the values next to the current ones,
    so a drag never flips a channel by 360 degrees.
    """
    from mathutils import Matrix

    for name, rot in zip(rig.ik_bones, rotations):
        pb = obj.pose.bones[name]
        m = Matrix(rot.tolist()) if isinstance(rot, np.ndarray) else Matrix((rot[0:3], rot[3:6], rot[6:9]))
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


def _one_frame_options(opts: dict) -> dict | None:
    """``opts`` plus ``solve_sequence``'s own defaults of the options the add-on does not set, or None.

    The float solve stands for ``solve_sequence``'s first attempt from the animated pose, so it takes
    those defaults from ``solve_sequence`` itself; None (let ``solve_sequence`` run) when it exposes
    no such defaults (a wrapper, or a test's spy).
    """
    kw = solve_sequence.__kwdefaults__ or {}
    if kw.get("start") != "animated" or kw.get("reference") is not None:
        return None
    keys = ("null_space_gain", "null_space_tolerance", "settle_iterations", "max_step")
    return {**{k: kw[k] for k in keys if k in kw and k not in opts}, **opts}


def solve_frame(scene: bpy.types.Scene, obj: bpy.types.Object) -> FrameResult:
    """Solve the current frame and pose the chain's bones (no keys).

    The usual case (a converged drag step) runs ``core.solve_one_frame`` on Python floats;
    anything else (seed mode, an invalid option, a frame that needs restarts) goes to
    ``core.solve_sequence``.
    """
    axes = ensure_hinge_axes(scene, obj)
    rig, one, tgt, raw = _current_one(obj, axes)
    use_orientation = _uses_orientation(obj)
    opts = solver_options(scene, obj)
    metres = scene.unit_settings.scale_length or 1.0
    fast = _one_frame_options(opts)
    solved = None if one is None or fast is None else solve_one_frame(
        one, tgt.reshape(16).tolist(), use_orientation=use_orientation, use_limits=obj.mocap_ik.use_joint_limits,
        **fast)
    if solved is not None:
        _write_pose(obj, rig, solved.local_rotations)
        return FrameResult(solved.position_error * metres * 1000.0, math.degrees(solved.angle_error), True,
                           solved.iterations)
    inputs = _frame_inputs(rig, one, tgt, raw)
    limit_opts = _limit_options(obj, inputs.chain)
    pos, rot = _targets(inputs, use_orientation)
    result = solve_sequence(inputs.chain, inputs.frames, pos, rot, **opts, **limit_opts)
    _write_pose(obj, inputs.rig, result.local_rotations[0])
    return FrameResult(float(result.position_error[0] * metres * 1000.0), float(np.degrees(result.angle_error[0])),
                       bool(result.converged[0]), int(result.iterations[0]))


def _bone_curves(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray
                 ) -> tuple[list[tuple[str, int, str]], list[np.ndarray], list[str]]:
    """F-curve specs and ``(F,)`` values for the IK bones' rotations, in each bone's rotation mode."""
    curves, columns, warnings = [], [], []
    for k, name in enumerate(rig.ik_bones):
        pb = obj.pose.bones[name]
        prefix = f'pose.bones["{bpy.utils.escape_identifier(name)}"].'
        if pb.rotation_mode == 'AXIS_ANGLE':
            pb.rotation_mode = 'QUATERNION'
            warnings.append(f"bone {name!r}: axis-angle rotation switched to quaternion for the bake")
        if pb.rotation_mode == 'QUATERNION':
            values = convert.rotations_to_quaternion(rotations[:, k:k + 1])[:, 0]
            path = prefix + "rotation_quaternion"
        else:
            values = convert.rotations_to_euler(rotations[:, k:k + 1], [pb.rotation_mode])[:, 0]
            path = prefix + "rotation_euler"
        for i in range(values.shape[1]):
            curves.append((path, i, name))
            columns.append(values[:, i])
    return curves, columns, warnings


def _merge_outside_range(obj: bpy.types.Object, source: bpy.types.Action | None, curves: list[tuple[str, int, str]],
                         columns: list[np.ndarray], frames: np.ndarray
                         ) -> list[tuple[tuple[str, int, str], np.ndarray, np.ndarray]]:
    """Per curve ``(spec, frames, values)``: the new keys inside the range, the source's keys outside it.

    Baking part of a clip must leave the rest of the motion as it was. Each bone's new block is
    first brought next to the source value just before the range (quaternion sign, Euler 2 pi
    turns), so the curve does not jump where old and new keys meet.
    """
    lo, hi = frames[0], frames[-1]
    keys = {}
    for path, index, _group in curves:
        fc = animation.find_fcurve(obj, source, path, index) if source is not None else None
        keys[(path, index)] = animation.read_curve(fc) if fc is not None else np.empty((0, 2))
    out = []
    by_path: dict[str, list[int]] = {}
    for c, (path, _index, _group) in enumerate(curves):
        by_path.setdefault(path, []).append(c)
    for path, cols in by_path.items():
        block = np.stack([columns[c] for c in cols], axis=1)
        before = [keys[curves[c][:2]] for c in cols]
        if all(len(k) and k[0, 0] < lo for k in before):
            prev = np.array([np.interp(lo - 1, k[:, 0], k[:, 1]) for k in before])
            if path.endswith("rotation_quaternion"):
                if prev @ block[0] < 0.0:
                    block = -block
            else:
                block = block + 2.0 * np.pi * np.round((prev - block[0]) / (2.0 * np.pi))
        for j, c in enumerate(cols):
            k = keys[curves[c][:2]]
            outside = k[(k[:, 0] < lo) | (k[:, 0] > hi)]
            f = np.concatenate([outside[:, 0], frames])
            v = np.concatenate([outside[:, 1], block[:, j]])
            order = np.argsort(f, kind="stable")
            out.append((curves[c], f[order], v[order]))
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


def bake(scene: bpy.types.Scene, obj: bpy.types.Object, frame_start: int, frame_end: int, *,
         progress: Callable[[float], None] | None = None) -> dict:
    """Solve every frame of ``[frame_start, frame_end]`` and key the chain into a new action.

    The original action is kept (``obj.mocap_ik.original_action``); a previous bake's action is
    replaced. If anything fails, the armature keeps the action it had and nothing new remains.

    Args:
        progress: called with a fraction in [0, 1].

    Returns:
        The bake report (also stored as JSON in ``obj.mocap_ik.report_json``).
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
    try:
        if source is not had_action:
            _assign_action(obj, source, had_slot)
        axes = ensure_hinge_axes(scene, obj)
        all_frames = np.arange(frame_start, frame_end + 1, dtype=np.float64)
        total = len(all_frames)
        opts = solver_options(scene, obj)
        rotations = np.empty((total, len(rig.ik_bones), 3, 3))
        pos_err = np.empty(total)
        ang_err = np.empty(total)
        converged = np.empty(total, dtype=bool)
        warnings: list[str] = []
        for start in range(0, total, CHUNK_FRAMES):
            chunk = all_frames[start:start + CHUNK_FRAMES]
            inputs = chain_inputs(scene, obj, chunk, axes=axes)
            pos, rot = _targets(inputs, _uses_orientation(obj))
            result: IKResult = solve_sequence(inputs.chain, inputs.frames, pos, rot, **opts,
                                              **_limit_options(obj, inputs.chain))
            sl = slice(start, start + len(chunk))
            rotations[sl] = result.local_rotations
            pos_err[sl] = result.position_error
            ang_err[sl] = result.angle_error
            converged[sl] = result.converged
            if progress is not None:
                progress(min(1.0, (start + len(chunk)) / total))
        curves, columns, warn = _bone_curves(obj, rig, rotations)
        warnings += warn
        metres = scene.unit_settings.scale_length or 1.0
        err_mm = pos_err * metres * 1000.0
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
        merged = _merge_outside_range(obj, source, curves, columns, all_frames)
        obj[ERROR_PROPERTY] = 0.0
        inside_only = [(spec, v) for spec, f, v in merged if len(f) == total]
        if inside_only:  # the common case (a whole clip): one bulk write
            animation.write_curves(obj, new_action, [spec for spec, _v in inside_only], all_frames,
                                   np.stack([v for _spec, v in inside_only], axis=1))
        for spec, f, v in merged:
            if len(f) != total:
                animation.write_curves(obj, new_action, [spec], f, v[:, None])
        animation.write_curves(obj, new_action, [(f'["{ERROR_PROPERTY}"]', 0, "Mocap IK")], all_frames,
                               err_mm[:, None])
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
    seconds = time.perf_counter() - t0
    failed = [int(f) for f in all_frames[~converged]]
    report = {
        "chain": rig.kind,
        "frames": total,
        "converged": int(converged.sum()),
        "max_position_error_mm": float(err_mm.max()),
        "mean_position_error_mm": float(err_mm.mean()),
        "max_orientation_error_deg": float(np.degrees(ang_err.max())) if _uses_orientation(obj) else None,
        "not_converged_frames": failed,
        "worst_frame": int(all_frames[int(np.argmax(err_mm))]),
        "seconds": seconds,
        "warnings": warnings,
    }
    settings.report_json = json.dumps(report)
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
