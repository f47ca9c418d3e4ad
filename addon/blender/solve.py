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
from operator import mul
from typing import NamedTuple

import bpy
import numpy as np

from ..core.chain import BALL, HINGE, ArmChain, ChainFrames, make_chain_frames
from ..core.errors import MocapIKError
from ..core.solver import IKResult, solve_sequence
from ..core.transforms import rotation_log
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


def _quat9(m: tuple[float, ...]) -> tuple[float, float, float, float]:
    """``core.transforms.matrix_to_quaternion`` of one rotation (Shepperd, w >= 0) on Python floats."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    t0, t1 = 1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22
    t2, t3 = 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, g = m01 + m10, m02 + m20, m12 + m21
    rows = ((t0, a, b, c), (a, t1, d, e), (b, d, t2, g), (c, e, g, t3))
    diag = (t0, t1, t2, t3)
    q = rows[diag.index(max(diag))]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    return (-w, -x, -y, -z) if w < 0.0 else (w, x, y, z)


def _axis_angle9(a: tuple[float, float, float], t: float) -> tuple[float, ...]:
    """``core.chain.axis_angle_matrix`` of one unit axis and angle."""
    x, y, z = a
    s, c = math.sin(t), 1.0 - math.cos(t)
    return (1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y,
            c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x,
            c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y))


def _affine(m: list[float]) -> tuple[tuple[float, ...], tuple[float, float, float]]:
    """A row-major 4x4 (last row 0 0 0 1) as ``(3x3 9-tuple, translation)``."""
    return (m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]), (m[3], m[7], m[11])


def _compose(a: tuple, b: tuple) -> tuple[tuple[float, ...], tuple[float, float, float]]:
    """``A @ B`` of two affine ``(R, t)``."""
    ra, ta = a
    rb, tb = b
    v = _mv9(ra, tb)
    return _mm9(ra, rb), (v[0] + ta[0], v[1] + ta[1], v[2] + ta[2])


class _OneFrame(NamedTuple):
    """One frame's chain inputs on Python floats (rotations row-major 9-tuples, affines ``(R, t)``)."""

    rig: RigChain
    base: tuple  # (R, t) chain base to world
    pre: list  # n (R, t)
    anim: list  # n animated local rotations
    fixed: list  # n kept rotations (identity for balls, the swing for hinges)
    q_anim: list  # n_dof animated pose (ball rotation vectors, hinge angles)
    hinge_axes: list  # n unit axes (zero for balls)
    limits: list  # (lower, upper) of the two hinges
    end: tuple  # end offset in the hand's frame
    target: np.ndarray  # (4, 4) target world matrix


def _build_one(obj: bpy.types.Object, rig: RigChain, arm_world: np.ndarray, base_pose: np.ndarray | None,
               path_basis: np.ndarray, target: np.ndarray, axes: dict[str, np.ndarray] | None) -> _OneFrame | None:
    """:func:`_build` for one frame (``(4, 4)`` / ``(P, 4, 4)`` inputs) with stored axes and limits, or None.

    The same math as ``_build`` + ``make_chain_frames`` on their "axes and limits given" path
    (nothing to derive), on Python floats (numpy's per-call cost dominates on one frame).
    None (use ``_build``) when the axes or limits are not all stored, or an input is not finite
    (``make_chain_frames`` then raises its error).
    """
    if axes is None or "elbow_limits" not in axes or "wrist_limits" not in axes:
        return None
    bones = obj.data.bones
    path = rig.path
    n = len(rig.ik_bones)
    ik = [name in rig.ik_bones for name in path]
    if sum(ik) != n or n < 2:
        return None
    mats = [bones[name].matrix_local for name in path] + [bones[rig.base].matrix_local] if rig.base else \
        [bones[name].matrix_local for name in path]
    flat = np.array(mats, dtype=np.float64).reshape(len(mats), 16).tolist()
    rests = [_affine(m) for m in flat[:len(path)]]
    prev = _affine(flat[-1]) if rig.base else ((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    basis = [_affine(m) for m in path_basis.reshape(len(path), 16).tolist()]
    world = _affine(arm_world.reshape(16).tolist())
    base_world = world if base_pose is None else _compose(world, _affine(base_pose.reshape(16).tolist()))
    pre = []
    anim = []
    acc = None
    for p in range(len(path)):
        (pr, pt), (rr, rt) = prev, rests[p]
        rel_r = _mtm9(pr, rr)  # rigid_inverse(prev) @ rest
        d = (rt[0] - pt[0], rt[1] - pt[1], rt[2] - pt[2])
        rel = (rel_r, (pr[0] * d[0] + pr[3] * d[1] + pr[6] * d[2], pr[1] * d[0] + pr[4] * d[1] + pr[7] * d[2],
                       pr[2] * d[0] + pr[5] * d[1] + pr[8] * d[2]))
        br, bt = basis[p]
        if ik[p]:  # an IK bone's pre keeps its basis location; its rotation is the joint's
            v = _mv9(rel_r, bt)
            m = (rel_r, (v[0] + rel[1][0], v[1] + rel[1][1], v[2] + rel[1][2]))
            pre.append(m if acc is None else _compose(acc, m))
            acc = None
            c0 = math.sqrt(br[0] * br[0] + br[3] * br[3] + br[6] * br[6])  # _rotation_only: unit columns
            c1 = math.sqrt(br[1] * br[1] + br[4] * br[4] + br[7] * br[7])
            c2 = math.sqrt(br[2] * br[2] + br[5] * br[5] + br[8] * br[8])
            anim.append((br[0] / c0, br[1] / c1, br[2] / c2, br[3] / c0, br[4] / c1, br[5] / c2,
                         br[6] / c0, br[7] / c1, br[8] / c2))
        else:  # a fixed bone between IK joints (the clavicle): fold its animated pose into the next pre
            m = _compose(rel, basis[p])
            acc = m if acc is None else _compose(acc, m)
        prev = rests[p]
    nb = n - 2
    q_anim: list[float] = []
    for k in range(nb):  # balls: rotation vectors (chain._rotation_vectors)
        w, x, y, z = _quat9(anim[k])
        sn = math.sqrt(x * x + y * y + z * z)
        f = 2.0 * math.atan2(sn, w) / max(sn, 1e-300) if sn > 1e-12 else 2.0
        q_anim += [x * f, y * f, z * f]
    fixed = [(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)] * nb
    hinge_axes = [(0.0, 0.0, 0.0)] * nb
    for k, role in ((nb, "elbow"), (nb + 1, "wrist")):  # hinges: swing-twist about the stored axis
        ax = axes[role].tolist()
        na = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
        a = (ax[0] / na, ax[1] / na, ax[2] / na)
        w, x, y, z = _quat9(anim[k])
        theta = 2.0 * math.atan2(x * a[0] + y * a[1] + z * a[2], w)
        fixed.append(_mmt9(anim[k], _axis_angle9(a, theta)))
        hinge_axes.append(a)
        q_anim.append(theta)
    total = sum(base_world[0]) + sum(base_world[1]) + sum(map(sum, anim)) + \
        sum([sum(m[0]) + sum(m[1]) for m in pre])
    if not math.isfinite(total):  # a NaN or inf anywhere (or an overflow): _build checks and raises
        return None
    limits = [tuple(axes["elbow_limits"].tolist()), tuple(axes["wrist_limits"].tolist())]
    return _OneFrame(rig, base_world, pre, anim, fixed, q_anim, hinge_axes, limits,
                     (0.0, bones[rig.hand].length, 0.0), target)


def _one_inputs(one: _OneFrame) -> ChainInputs:
    """The :class:`ChainInputs` (one frame) of a :func:`_build_one` result."""
    rig = one.rig
    n = len(one.anim)
    nb = n - 2
    pre = np.zeros((1, n, 4, 4))
    pre[0, :, :3, :3] = np.array([m[0] for m in one.pre]).reshape(n, 3, 3)
    pre[0, :, :3, 3] = [m[1] for m in one.pre]
    pre[0, :, 3, 3] = 1.0
    base = np.zeros((1, 4, 4))
    base[0, :3, :3] = np.array(one.base[0]).reshape(3, 3)
    base[0, :3, 3] = one.base[1]
    base[0, 3, 3] = 1.0
    lim = np.full((3 * nb + 2, 2), [-np.inf, np.inf])
    lim[-2:] = one.limits
    chain = ArmChain(tuple(rig.ik_bones), (BALL,) * nb + (HINGE, HINGE), np.array(one.hinge_axes), lim,
                     np.array(one.end), ("",) * nb + ("explicit", "explicit"))
    frames = ChainFrames(base, pre, np.array(one.anim).reshape(1, n, 3, 3), np.array(one.fixed).reshape(1, n, 3, 3),
                         np.array([one.q_anim]))
    return ChainInputs(rig, chain, frames, one.target[None])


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
    one, raw = _current_one(obj, axes)
    if one is not None:
        return _one_inputs(one)
    return _build(*raw)


def _current_one(obj: bpy.types.Object, axes: dict[str, np.ndarray] | None) -> tuple[_OneFrame | None, tuple]:
    """The current frame's inputs on Python floats (None when ``_build`` must do it) and ``_build``'s arguments."""
    rig = resolve_chain(obj)
    target = check_target(obj)
    pose = obj.pose.bones
    arm_world = np.array(obj.matrix_world, dtype=np.float64)
    base_pose = np.array(pose[rig.base].matrix, dtype=np.float64) if rig.base else None
    path_basis = np.array([pose[n].matrix_basis for n in rig.path], dtype=np.float64)
    tgt = np.array(target.matrix_world, dtype=np.float64)
    one = _build_one(obj, rig, arm_world, base_pose, path_basis, tgt, axes)
    raw = (obj, rig, arm_world[None], None if base_pose is None else base_pose[None], path_basis[None], tgt[None],
           axes)
    return one, raw


def solver_options(scene: bpy.types.Scene, obj: bpy.types.Object) -> dict:
    """Keyword options of ``core.solve_sequence`` from ``obj.mocap_ik`` (tolerances converted to metres)."""
    s = obj.mocap_ik
    metres = scene.unit_settings.scale_length or 1.0
    opts = dict(mode=s.mode.lower(), damping=s.damping, max_iterations=s.max_iterations,
                tolerance=s.tolerance * metres, angle_tolerance=s.angle_tolerance,
                orientation_weight=s.orientation_weight if s.use_orientation else 0.0,
                units_to_metres=metres)
    if s.mode == 'SEED':
        opts.pop("tolerance")
        opts.pop("angle_tolerance")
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


# ----------------------------------------------------------------------------- one frame on Python floats
# A drag step solves one frame a few iterations deep; on (3, 3) arrays numpy's per-call cost is most of the
# time. These helpers are the solver's one-frame path (core.solver._robust_single) on Python floats, step for
# step; rotations are row-major 9-tuples. Anything unusual (seed mode, an invalid option, a frame that does
# not converge, so restarts would run) goes to core.solve_sequence instead.


def _mm9(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def _mtm9(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """``a^T @ b``."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
            a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
            a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8)


def _mmt9(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """``a @ b^T``."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b1 + a2 * b2, a0 * b3 + a1 * b4 + a2 * b5, a0 * b6 + a1 * b7 + a2 * b8,
            a3 * b0 + a4 * b1 + a5 * b2, a3 * b3 + a4 * b4 + a5 * b5, a3 * b6 + a4 * b7 + a5 * b8,
            a6 * b0 + a7 * b1 + a8 * b2, a6 * b3 + a7 * b4 + a8 * b5, a6 * b6 + a7 * b7 + a8 * b8)


def _mv9(a: tuple[float, ...], v: tuple[float, ...]) -> tuple[float, float, float]:
    x, y, z = v
    return (a[0] * x + a[1] * y + a[2] * z, a[3] * x + a[4] * y + a[5] * z, a[6] * x + a[7] * y + a[8] * z)


def _rotvec9(m: tuple[float, ...]) -> tuple[float, float, float]:
    """Rotation vector (the solver's ``_rotvec_one``)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    vx, vy, vz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = 0.5 * (m00 + m11 + m22 - 1.0)
    if s > 1e-7:
        f = math.atan2(s, c) / s
        return (vx * f, vy * f, vz * f)
    if c < 0.0:
        return tuple(rotation_log(np.array(m).reshape(1, 3, 3))[0].tolist())
    return (vx, vy, vz)


def _exp9(x: float, y: float, z: float) -> tuple[float, ...]:
    """``exp([v]x)`` (the solver's ``_exp_so3_one``)."""
    t2 = x * x + y * y + z * z
    t = math.sqrt(t2)
    if t < 1e-6:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / (t * t)
    return (1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y,
            b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x,
            b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y))


def _spd_solve_py(s: list[list[float]], b: list[float]) -> list[float]:
    """Cholesky solve of ``S x = b`` (the solver's ``_spd_solve_one``, same operation order)."""
    k = len(b)
    low = [[0.0] * k for _ in range(k)]
    for j in range(k):
        lj = low[j]
        acc = s[j][j]
        for i in range(j):
            acc -= lj[i] * lj[i]
        d = math.sqrt(max(acc, 1e-300))
        lj[j] = d
        for r in range(j + 1, k):
            lr = low[r]
            acc = s[r][j]
            for i in range(j):
                acc -= lr[i] * lj[i]
            lr[j] = acc / d
    y = [0.0] * k
    for j in range(k):
        acc = b[j]
        lj = low[j]
        for i in range(j):
            acc -= lj[i] * y[i]
        y[j] = acc / lj[j]
    x = [0.0] * k
    for j in range(k - 1, -1, -1):
        acc = y[j]
        for i in range(j + 1, k):
            acc -= low[i][j] * x[i]
        x[j] = acc / low[j][j]
    return x


def _spd_solve6(s, b):
    """:func:`_spd_solve_py` for a 6x6 system, unrolled (same operation order; generated, not hand-written)."""
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    s3 = s[3]
    s4 = s[4]
    s5 = s[5]
    d0 = math.sqrt(max(s0[0], 1e-300))
    l00 = d0
    l10 = (s1[0]) / d0
    l20 = (s2[0]) / d0
    l30 = (s3[0]) / d0
    l40 = (s4[0]) / d0
    l50 = (s5[0]) / d0
    d1 = math.sqrt(max(s1[1] - l10 * l10, 1e-300))
    l11 = d1
    l21 = (s2[1] - l20 * l10) / d1
    l31 = (s3[1] - l30 * l10) / d1
    l41 = (s4[1] - l40 * l10) / d1
    l51 = (s5[1] - l50 * l10) / d1
    d2 = math.sqrt(max(s2[2] - l20 * l20 - l21 * l21, 1e-300))
    l22 = d2
    l32 = (s3[2] - l30 * l20 - l31 * l21) / d2
    l42 = (s4[2] - l40 * l20 - l41 * l21) / d2
    l52 = (s5[2] - l50 * l20 - l51 * l21) / d2
    d3 = math.sqrt(max(s3[3] - l30 * l30 - l31 * l31 - l32 * l32, 1e-300))
    l33 = d3
    l43 = (s4[3] - l40 * l30 - l41 * l31 - l42 * l32) / d3
    l53 = (s5[3] - l50 * l30 - l51 * l31 - l52 * l32) / d3
    d4 = math.sqrt(max(s4[4] - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43, 1e-300))
    l44 = d4
    l54 = (s5[4] - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) / d4
    d5 = math.sqrt(max(s5[5] - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54, 1e-300))
    l55 = d5
    y0 = (b[0]) / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    y3 = (b[3] - l30 * y0 - l31 * y1 - l32 * y2) / l33
    y4 = (b[4] - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) / l44
    y5 = (b[5] - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) / l55
    x5 = (y5) / l55
    x4 = (y4 - l54 * x5) / l44
    x3 = (y3 - l43 * x4 - l53 * x5) / l33
    x2 = (y2 - l32 * x3 - l42 * x4 - l52 * x5) / l22
    x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4 - l50 * x5) / l00
    return [x0, x1, x2, x3, x4, x5]


def _valid_options(opts: dict) -> bool:
    """The options ``core.solve_sequence`` would accept (else it runs and raises its own error)."""
    try:
        positive = [float(opts[k]) for k in ("damping", "tolerance", "angle_tolerance", "units_to_metres")]
        ow = float(opts["orientation_weight"])
        it = opts["max_iterations"]
    except (KeyError, TypeError, ValueError):
        return False
    return (all(math.isfinite(v) and v > 0.0 for v in positive) and math.isfinite(ow) and ow >= 0.0
            and not isinstance(it, bool) and int(it) == it and it >= 1)


def _solve_one(one: _OneFrame, use_orientation: bool, opts: dict, use_limits: bool
               ) -> tuple[list, float, float, int] | None:
    """Robust solve of one frame as ``core.solve_sequence`` does it (default start, reference, null-space
    and step options), on Python floats.

    Returns ``(local rotations (n 9-tuples), position error (chain units), angle error (rad), iterations)``
    of a converged frame, or None: then ``solve_sequence`` must run (seed mode, invalid options,
    non-finite target, or an unconverged frame, which gets restarts there).
    """
    if opts.get("mode") != "robust" or not _valid_options(opts):
        return None
    kw = solve_sequence.__kwdefaults__ or {}
    if kw.get("start") != "animated" or kw.get("reference") is not None:
        return None
    target = one.target.reshape(16).tolist()
    if not math.isfinite(sum(target)):
        return None
    nj = len(one.anim)
    nb = nj - 2
    is_ball = [True] * nb + [False, False]
    offs = [3 * k for k in range(nb)] + [3 * nb, 3 * nb + 1]
    n = 3 * nb + 2
    balls = list(range(nb))
    hinges = [nb, nb + 1]
    hcols = [offs[k] for k in hinges]
    nh = len(hcols)
    if use_limits:
        lo = [float(v[0]) for v in one.limits]
        hi = [float(v[1]) for v in one.limits]
        if any(math.isnan(a) or math.isnan(b) or a > b for a, b in zip(lo, hi)):
            return None
    else:
        lo, hi = [-math.inf] * nh, [math.inf] * nh
    scale = float(opts["units_to_metres"])
    damping, max_iter = float(opts["damping"]), int(opts["max_iterations"])
    tol, ang_tol, ow = float(opts["tolerance"]), float(opts["angle_tolerance"]), float(opts["orientation_weight"])
    null_gain, null_tol = float(kw["null_space_gain"]), float(kw["null_space_tolerance"])
    max_step = float(kw["max_step"])
    base_r, base_p0 = one.base
    base_p = (base_p0[0] * scale, base_p0[1] * scale, base_p0[2] * scale)
    pre_r = [m[0] for m in one.pre]
    pre_t0 = [m[1] for m in one.pre]
    pre_t = [(t[0] * scale, t[1] * scale, t[2] * scale) for t in pre_t0]
    end0 = one.end
    end = (end0[0] * scale, end0[1] * scale, end0[2] * scale)
    hax = one.hinge_axes
    hparts = {}
    for k in hinges:
        x, y, z = hax[k]
        kx = (0.0, -z, y, z, 0.0, -x, -y, x, 0.0)
        h0 = one.fixed[k]
        hparts[k] = (h0, _mm9(h0, kx), _mm9(h0, _mm9(kx, kx)))
    tp = (target[3] * scale, target[7] * scale, target[11] * scale)
    tr = None
    if use_orientation:  # _rotation_only: scale divided out of each column
        m3 = (target[0], target[1], target[2], target[4], target[5], target[6], target[8], target[9], target[10])
        cn = [math.sqrt(m3[j] * m3[j] + m3[3 + j] * m3[3 + j] + m3[6 + j] * m3[6 + j]) for j in range(3)]
        tr = tuple(m3[i] / cn[i % 3] for i in range(9))
    rows = 6 if tr is not None else 3
    redundant = rows < n and null_gain > 0.0
    qa = one.q_anim
    rb = [_exp9(*qa[offs[k]:offs[k] + 3]) for k in balls]  # reference = start = the animated pose
    rt = [qa[c] for c in hcols]

    def hinge_local(k: int, t: float) -> list[float]:
        h0, h1, h2 = hparts[k]
        s_, c_ = math.sin(t), 1.0 - math.cos(t)
        return [a + s_ * b + c_ * c for a, b, c in zip(h0, h1, h2)]

    # the first joint's position and pre-rotation frame do not depend on the pose
    rp0 = _mv9(base_r, pre_t[0])
    p_first = (base_p[0] + rp0[0], base_p[1] + rp0[1], base_p[2] + rp0[2])
    cr_first = _mm9(base_r, pre_r[0])
    sin, cos, sqrt = math.sin, math.cos, math.sqrt

    def evaluate(ball: list, theta: list):
        joints = []  # per joint: its position and the world axes of its DOF
        r = base_r
        p = p_first
        for k in range(nj):
            if k:
                rp = _mv9(r, pre_t[k])
                p = (p[0] + rp[0], p[1] + rp[1], p[2] + rp[2])
                cr = _mm9(r, pre_r[k])
            else:
                cr = cr_first
            if k < nb:
                r = _mm9(cr, ball[k])
                joints.append((p, ((r[0], r[3], r[6]), (r[1], r[4], r[7]), (r[2], r[5], r[8]))))
            else:
                h0, h1, h2 = hparts[k]
                t = theta[k - nb]
                s_, c_ = sin(t), 1.0 - cos(t)
                r = _mm9(cr, [a + s_ * b + c_ * c for a, b, c in zip(h0, h1, h2)])
                joints.append((p, (_mv9(r, hax[k]),)))
        re = _mv9(r, end)
        px, py, pz = p[0] + re[0], p[1] + re[1], p[2] + re[2]
        e = [tp[0] - px, tp[1] - py, tp[2] - pz]
        pe2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
        ang = 0.0
        jt = []
        if rows == 6:
            ex, ey, ez = _rotvec9(_mmt9(tr, r))
            e += [ow * ex, ow * ey, ow * ez]
            ang = sqrt(ex * ex + ey * ey + ez * ez)
            for q, ws in joints:
                dx, dy, dz = px - q[0], py - q[1], pz - q[2]
                for wx, wy, wz in ws:
                    jt.append([wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx, ow * wx, ow * wy, ow * wz])
        else:
            for q, ws in joints:
                dx, dy, dz = px - q[0], py - q[1], pz - q[2]
                for wx, wy, wz in ws:
                    jt.append([wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx])
        big_e = sum(map(mul, e, e))
        return e, big_e, math.sqrt(pe2), ang, jt

    def pull(ball: list, theta: list) -> list[float]:
        z = [0.0] * n
        for i, k in enumerate(balls):
            o = offs[k]
            z[o], z[o + 1], z[o + 2] = _rotvec9(_mtm9(ball[i], rb[i]))
        for j, c in enumerate(hcols):
            z[c] = rt[j] - theta[j]
        return z

    rr = range(rows)

    def dls(jt: list, e: list[float], lam2: float, cols: list | None = None) -> list[float]:
        # (only the lower triangle of S is read by the Cholesky solve)
        if n <= rows:
            s = [[sum(map(mul, jt[i], jt[j])) for j in range(i + 1)] for i in range(n)]
            for i in range(n):
                s[i][i] += lam2
            return _spd_solve_py(s, [sum(map(mul, jt[i], e)) for i in range(n)])
        if rows > 3:  # 6x6: the products in numpy (cheaper than Python loops here), the unrolled Cholesky
            j = np.array(jt)
            s = (j.T @ j).tolist()
            for a in rr:
                s[a][a] += lam2
            return (j @ _spd_solve6(s, e)).tolist()
        cols = list(zip(*jt)) if cols is None else cols
        s = [[sum(map(mul, ca, cb)) for cb in cols[:a + 1]] for a, ca in enumerate(cols)]
        for a in rr:
            s[a][a] += lam2
        y = _spd_solve_py(s, e)
        return [sum(map(mul, row, y)) for row in jt]

    ball = [_exp9(*qa[offs[k]:offs[k] + 3]) for k in balls]
    theta = [min(max(qa[c], lo[j]), hi[j]) for j, c in enumerate(hcols)]
    if not math.isfinite(sum(map(sum, ball))):
        return None
    e, big_e, perr, ang, jt = evaluate(ball, theta)
    lam = damping
    lam_min, lam_max = damping * 1e-6, damping * 1e6
    nscale = 1.0
    slow = 0
    band = (0.25 * tol) ** 2 if redundant else 0.0
    task_ok = perr <= tol and ang <= ang_tol
    done = task_ok
    if redundant and done:
        z0 = pull(ball, theta)
        done = math.sqrt(sum(v * v for v in z0)) * null_gain < null_tol
    it_done = 0
    lo_b, hi_b = [v + 1e-12 for v in lo], [v - 1e-12 for v in hi]
    for it in range(1, max_iter + 1):
        if done:
            break
        jt_s = jt
        blocked = [False] * nh
        for j, c in enumerate(hcols):
            g = sum(map(mul, jt[c], e))
            blocked[j] = (theta[j] <= lo_b[j] and g < 0.0) or (theta[j] >= hi_b[j] and g > 0.0)
        if any(blocked):
            jt_s = list(jt)
            for j, c in enumerate(hcols):
                if blocked[j]:
                    jt_s[c] = [0.0] * rows
        if redundant:
            z = pull(ball, theta)
            gain_z = null_gain * nscale
            z = [v * gain_z for v in z]
            for j, c in enumerate(hcols):
                if blocked[j]:
                    z[c] = 0.0
            if rows > 3:  # dq = z + J^T (J J^T + lam^2 I)^-1 (e - J z), the 6x6 system in numpy
                jm, zm = np.array(jt_s), np.array(z)
                s6 = (jm.T @ jm).tolist()
                lam2 = lam * lam
                for a in rr:
                    s6[a][a] += lam2
                dq = (zm + jm @ _spd_solve6(s6, (np.array(e) - zm @ jm).tolist())).tolist()
            else:
                cols = list(zip(*jt_s))
                ez = [e[r] - sum(map(mul, z, cols[r])) for r in rr]
                step = dls(jt_s, ez, lam * lam, cols)
                dq = [z[i] + step[i] for i in range(n)]
        else:
            dq = dls(jt_s, e, lam * lam)
        norm = math.sqrt(sum(map(mul, dq, dq)))
        finite = math.isfinite(norm)
        if not finite:  # numerically singular system: reject the step
            dq = [0.0] * n
        elif norm > 0.0:
            f_ = min(1.0, max_step / max(norm, 1e-300))
            dq = [v * f_ for v in dq]
        new_ball = [_mm9(ball[i], _exp9(*dq[offs[k]:offs[k] + 3])) for i, k in enumerate(balls)]
        new_theta = [min(max(theta[j] + dq[c], lo[j]), hi[j]) for j, c in enumerate(hcols)]
        e2, big_e2, perr2, ang2, jt2 = evaluate(new_ball, new_theta)
        ok = finite and big_e2 <= max(big_e, band) * (1.0 + 1e-12) + 1e-30
        gain = big_e - big_e2
        if ok:
            slow = slow + 1 if (gain <= 1e-9 * big_e and not task_ok) else 0
            ball, theta, e, big_e, jt, perr, ang = new_ball, new_theta, e2, big_e2, jt2, perr2, ang2
        lam = min(max(lam / 3.0 if ok else lam * 4.0, lam_min), lam_max)
        nscale = min(1.0, nscale * 2.0) if ok else nscale * 0.25
        it_done = it
        if ok:
            task_ok = perr2 <= tol and ang2 <= ang_tol
        settled = (task_ok and ok and norm < null_tol) if redundant else task_ok
        stagnated = slow >= 3 or ((not ok) and lam >= lam_max)
        done = settled or stagnated
    if not task_ok:
        return None  # solve_sequence restarts it from other starts
    local = []
    bi = hj = 0
    for k in range(nj):
        if is_ball[k]:
            local.append(ball[bi])
            bi += 1
        else:
            local.append(hinge_local(k, theta[hj]))
            hj += 1
    # the errors of the accepted pose (the same products as forward_kinematics), back in chain units
    return local, perr / scale, ang, it_done


class FrameResult(NamedTuple):
    """Result of :func:`solve_frame`."""

    position_error_mm: float
    angle_error_deg: float
    converged: bool
    iterations: int


def solve_frame(scene: bpy.types.Scene, obj: bpy.types.Object) -> FrameResult:
    """Solve the current frame and pose the chain's bones (no keys)."""
    axes = ensure_hinge_axes(scene, obj)
    one, raw = _current_one(obj, axes)
    use_orientation = _uses_orientation(obj)
    opts = solver_options(scene, obj)
    metres = scene.unit_settings.scale_length or 1.0
    solved = None if one is None else _solve_one(one, use_orientation, opts, obj.mocap_ik.use_joint_limits)
    if solved is not None:  # the usual case (a converged drag step): no array machinery
        local, perr, ang, iterations = solved
        _write_pose(obj, one.rig, local)
        return FrameResult(perr * metres * 1000.0, math.degrees(ang), True, iterations)
    inputs = _one_inputs(one) if one is not None else _build(*raw)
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
         progress: Callable[[float], None] | None = None, fail_after_solve: bool = False) -> dict:
    """Solve every frame of ``[frame_start, frame_end]`` and key the chain into a new action.

    The original action is kept (``obj.mocap_ik.original_action``); a previous bake's action is
    replaced. If anything fails, the armature keeps the action it had and nothing new remains.

    Args:
        progress: called with a fraction in [0, 1].
        fail_after_solve: testing hook: raise after solving, before assigning (checks atomicity).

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
        if fail_after_solve:
            raise RuntimeError("injected failure after solving (test hook)")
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
