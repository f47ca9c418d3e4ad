# SPDX-License-Identifier: GPL-3.0-or-later
"""Read transforms for many frames at once: from the keys when that is exact, else via frame_set.

Evaluating F-curves in bulk (numpy on the keys) costs ~0.2 us per frame, a ``scene.frame_set``
loop ~10-100 us per frame. The key path is used only when it gives exactly what Blender would
evaluate: no parent, constraints, drivers, NLA or curve modifiers, and either LINEAR keys or
frames that fall on keys. Everything else (parents, constraints, drivers) goes through
``frame_set``, which honours all of it, and restores the current frame afterwards.
"""

from __future__ import annotations

from collections.abc import Sequence

import bpy
import numpy as np

from ..core import transforms
from .animation import find_fcurve, read_curve

__all__ = ["evaluate_fcurve", "object_keys_are_exact", "object_basis_matrices", "pose_basis_matrices",
           "sample_scene", "basis_matrix"]


def _linear_value() -> int:
    return bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value


def evaluate_fcurve(fcurve: bpy.types.FCurve, frames: np.ndarray) -> np.ndarray:
    """Values ``(F,)`` of ``fcurve`` at ``frames``, exactly as ``fcurve.evaluate`` would give them."""
    frames = np.asarray(frames, dtype=np.float64)
    n = len(fcurve.keyframe_points)
    if n == 0 or len(fcurve.modifiers) or fcurve.mute:
        return np.array([fcurve.evaluate(float(f)) for f in frames])
    co = read_curve(fcurve)
    interp = np.empty(n, dtype=np.int32)
    fcurve.keyframe_points.foreach_get("interpolation", interp)
    constant_ends = fcurve.extrapolation == 'CONSTANT'
    inside = (frames >= co[0, 0]) & (frames <= co[-1, 0])
    exact = constant_ends and (np.all(interp[:-1] == _linear_value()) or np.isin(frames, co[:, 0]).all())
    if exact or (constant_ends and not inside.any()):
        return np.interp(frames, co[:, 0], co[:, 1])
    return np.array([fcurve.evaluate(float(f)) for f in frames])


def _channel(owner_obj: bpy.types.Object, action: bpy.types.Action | None, path: str, current: Sequence[float],
             frames: np.ndarray) -> np.ndarray:
    """``(F, len(current))`` values of an animatable vector property; unanimated components keep ``current``."""
    out = np.tile(np.asarray(current, dtype=np.float64), (len(frames), 1))
    if action is None:
        return out
    for i in range(out.shape[1]):
        fc = find_fcurve(owner_obj, action, path, i)
        if fc is not None:
            out[:, i] = evaluate_fcurve(fc, frames)
    return out


def basis_matrix(location: np.ndarray, rotation: np.ndarray, scale: np.ndarray, rotation_mode: str) -> np.ndarray:
    """``(F, 4, 4)`` T @ R @ S from per-frame location ``(F,3)``, rotation and scale ``(F,3)``.

    ``rotation`` is ``(F, 4)`` wxyz for QUATERNION, ``(F, 4)`` (angle, x, y, z) for AXIS_ANGLE,
    else ``(F, 3)`` Euler angles in radians by axis (x, y, z) with Blender's order ``rotation_mode``.
    """
    f = len(location)
    if rotation_mode == 'QUATERNION':
        rot = transforms.quaternion_to_matrix(rotation)
    elif rotation_mode == 'AXIS_ANGLE':
        angle, axis = rotation[:, 0], rotation[:, 1:]
        norm = np.linalg.norm(axis, axis=1, keepdims=True)
        axis = np.where(norm > 0, axis / np.where(norm > 0, norm, 1.0), [0.0, 1.0, 0.0])
        half = 0.5 * angle[:, None]
        rot = transforms.quaternion_to_matrix(np.concatenate([np.cos(half), np.sin(half) * axis], axis=1))
    else:
        order = rotation_mode[::-1]  # Blender 'XYZ' applies X first: R = Rz @ Ry @ Rx
        angles = np.stack([rotation[:, transforms.AXES[c]] for c in order], axis=1)
        rot = transforms.euler_to_matrix(angles, order)
    out = np.zeros((f, 4, 4))
    out[:, :3, :3] = rot * scale[:, None, :]
    out[:, :3, 3] = location
    out[:, 3, 3] = 1.0
    return out


def _rotation_path(rotation_mode: str) -> tuple[str, str]:
    if rotation_mode == 'QUATERNION':
        return "rotation_quaternion", "rotation_quaternion"
    if rotation_mode == 'AXIS_ANGLE':
        return "rotation_axis_angle", "rotation_axis_angle"
    return "rotation_euler", "rotation_euler"


def _has_drivers(obj: bpy.types.Object) -> bool:
    adt = obj.animation_data
    return adt is not None and len(adt.drivers) > 0


def _active_action(obj: bpy.types.Object) -> bpy.types.Action | None:
    adt = obj.animation_data
    return None if adt is None else adt.action


def object_keys_are_exact(obj: bpy.types.Object) -> bool:
    """True when ``obj``'s world matrix depends only on its own action's loc/rot/scale keys."""
    adt = obj.animation_data
    if obj.parent is not None or len(obj.constraints) or _has_drivers(obj):
        return False
    if adt is not None and (len(adt.nla_tracks) or adt.action_influence != 1.0 or adt.action_blend_type != 'REPLACE'):
        return False
    deltas = (tuple(obj.delta_location), tuple(obj.delta_rotation_euler), tuple(obj.delta_scale),
              tuple(obj.delta_rotation_quaternion))
    return deltas == ((0, 0, 0), (0, 0, 0), (1, 1, 1), (1, 0, 0, 0))


def bone_path(obj: bpy.types.Object, name: str) -> list[str]:
    """Bone names from the root down to ``name`` (inclusive); empty for ``name == ""``."""
    out = []
    bone = obj.data.bones.get(name) if name else None
    while bone is not None:
        out.append(bone.name)
        bone = bone.parent
    return out[::-1]


def pose_keys_are_exact(obj: bpy.types.Object, bones: Sequence[str]) -> bool:
    """True when the armature's pose of ``bones`` follows from its action's keys alone."""
    if not object_keys_are_exact(obj):
        return False
    for name in bones:
        pb = obj.pose.bones[name]
        b = obj.data.bones[name]
        if len(pb.constraints) or not b.use_inherit_rotation or b.inherit_scale != 'FULL' or not b.use_local_location:
            return False
    return True


def object_basis_matrices(obj: bpy.types.Object, frames: np.ndarray) -> np.ndarray:
    """``(F, 4, 4)`` local matrices of ``obj`` from its keys (world matrices when it has no parent)."""
    action = _active_action(obj)
    path, attr = _rotation_path(obj.rotation_mode)
    loc = _channel(obj, action, "location", obj.location, frames)
    rot = _channel(obj, action, path, getattr(obj, attr), frames)
    scale = _channel(obj, action, "scale", obj.scale, frames)
    return basis_matrix(loc, rot, scale, obj.rotation_mode)


def pose_basis_matrices(obj: bpy.types.Object, bone_names: Sequence[str], frames: np.ndarray) -> np.ndarray:
    """``(F, B, 4, 4)`` ``matrix_basis`` of the named pose bones, evaluated from the keys."""
    action = _active_action(obj)
    out = np.empty((len(frames), len(bone_names), 4, 4))
    for b, name in enumerate(bone_names):
        pb = obj.pose.bones[name]
        prefix = f'pose.bones["{bpy.utils.escape_identifier(name)}"].'
        path, attr = _rotation_path(pb.rotation_mode)
        loc = _channel(obj, action, prefix + "location", pb.location, frames)
        rot = _channel(obj, action, prefix + path, getattr(pb, attr), frames)
        scale = _channel(obj, action, prefix + "scale", pb.scale, frames)
        out[:, b] = basis_matrix(loc, rot, scale, pb.rotation_mode)
    return out


def sample_scene(scene: bpy.types.Scene, frames: np.ndarray, objects: Sequence[bpy.types.Object],
                 arm: bpy.types.Object | None = None, bone_names: Sequence[str] = (),
                 progress=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample world matrices of ``objects`` and pose data of ``arm`` with one ``frame_set`` loop.

    Returns:
        ``(F, O, 4, 4)`` world matrices of ``objects``; ``(F, B, 4, 4)`` armature-space pose matrices
        (``pose_bone.matrix``) and ``(F, B, 4, 4)`` ``matrix_basis`` of ``bone_names`` on ``arm``.
        The scene's current frame (and subframe) is restored afterwards, whatever happens.
    """
    frames = np.asarray(frames)
    f = len(frames)
    worlds = np.empty((f, len(objects), 4, 4))
    pose = np.empty((f, len(bone_names), 4, 4))
    basis = np.empty((f, len(bone_names), 4, 4))
    current, sub = scene.frame_current, scene.frame_subframe
    pbs = [arm.pose.bones[n] for n in bone_names] if arm is not None else []
    try:
        for i, frame in enumerate(frames):
            scene.frame_set(int(frame))
            for o, obj in enumerate(objects):
                worlds[i, o] = np.array(obj.matrix_world)
            for b, pb in enumerate(pbs):
                pose[i, b] = np.array(pb.matrix)
                basis[i, b] = np.array(pb.matrix_basis)
            if progress is not None and i % 256 == 0:
                progress(i)
    finally:
        scene.frame_set(current, subframe=sub)
    return worlds, pose, basis
