# SPDX-License-Identifier: GPL-3.0-or-later
"""Turn parsed BVH data into an animated armature, atomically."""

from __future__ import annotations

import math
from collections.abc import Callable

import bpy
import numpy as np

from ..core.skeleton import Skeleton, absolute_positions
from ..core.transforms import blender_euler_order
from . import animation, armature, convert

__all__ = ["ROTATION_MODES", "import_bvh_data", "native_rotation_mode", "pose_channels"]

#: Rotation modes of :func:`import_bvh_data`.
ROTATION_MODES = ("NATIVE", "QUATERNION")

#: Values (joints x frames) converted per numpy pass when computing rotations.
_CHUNK_VALUES = 1 << 15

#: ``bpy.data`` collections an import may add to; all of them are checked when rolling back.
_TRACKED = ("objects", "armatures", "actions")


def _no_report(_type: set[str], _message: str) -> None:
    pass


def native_rotation_mode(channel_order: str) -> str:
    """Blender Euler mode for a joint's rotation channels (``"ZXY"`` -> ``'YXZ'``).

    Joints with fewer than three rotation channels get the missing axes appended (any order is exact,
    as rotations are converted through matrices); joints without any get Blender's default ``'XYZ'``.
    """
    if not channel_order:
        return "XYZ"
    order = channel_order.upper() + "".join(a for a in "XYZ" if a not in channel_order.upper())
    return blender_euler_order(order)


def pose_channels(skeleton: Skeleton, values: np.ndarray, rest: np.ndarray, *, scale: float,
                  rotation_mode: str) -> tuple[list[int], np.ndarray, list[int], np.ndarray]:
    """Pose-bone channel values for every frame, frames last.

    Args:
        skeleton: the hierarchy.
        values: ``(F, C)`` MOTION rows (degrees, file units).
        rest: ``(J, 3, 3)`` rest rotations of the bones.
        scale: scene units per file unit.
        rotation_mode: ``'NATIVE'`` (per-joint Euler, see :func:`native_rotation_mode`) or ``'QUATERNION'``.

    Returns:
        ``(rot_joints, rotations (R, 3|4, F), loc_joints, locations (L, 3, F))``: the joints that have
        rotation channels and their ``rotation_euler``/``rotation_quaternion`` values, the joints that
        have position channels and their ``location`` values.
    """
    joints = skeleton.joints
    values = np.asarray(values, dtype=np.float64)
    by_t = values.T  # (C, F) view: row c is channel c
    f = by_t.shape[1]
    rot_idx = [i for i, j in enumerate(joints) if j.rotation_order]
    loc_idx = [i for i, j in enumerate(joints) if j.has_position]
    width = 4 if rotation_mode == "QUATERNION" else 3
    rotations = np.empty((len(rot_idx), width, f))
    groups: dict[str, list[int]] = {}  # BVH channel order -> positions in rot_idx
    for n, i in enumerate(rot_idx):
        groups.setdefault(joints[i].rotation_order, []).append(n)
    # A joint whose rotation channels never change (fingers, toes, end joints in many files) is
    # converted for one frame and repeated: the values the per-frame conversion gives.
    constant = (values == values[:1]).all(axis=0)  # (C,) per channel
    for order, members in groups.items():
        idx = [rot_idx[n] for n in members]
        cols = np.array([[skeleton.channel_column(i, f"{a}rotation") for a in order] for i in idx])  # (Jg, n)
        group_rest = rest[idx]
        out = rotations if len(members) == len(rot_idx) else np.empty((len(idx), width, f))
        still = constant[cols].all(axis=1)
        if still.any():
            first = np.radians(values[0, cols[still]])[:, :, None]  # (Js, n, 1)
            out[still] = _convert_rows(group_rest[still], first, order, rotation_mode)
        moving = np.flatnonzero(~still)
        if moving.size:
            # One gather + transpose for the group: (Jm, n, F), each channel's frames contiguous.
            gathered = np.take(values, cols[moving].ravel(), axis=1)
            np.radians(gathered, out=gathered)
            angles = gathered.T.copy().reshape(moving.size, len(order), f)
            if moving.size == len(idx):
                _convert_rows(group_rest, angles, order, rotation_mode, out=out)
            else:
                out[moving] = _convert_rows(group_rest[moving], angles, order, rotation_mode)
        if out is not rotations:
            rotations[members] = out
    offsets = skeleton.offsets[loc_idx] * scale
    translations = np.repeat(offsets[:, :, None], f, axis=2)
    for n, i in enumerate(loc_idx):
        for axis, channel in enumerate(("Xposition", "Yposition", "Zposition")):
            col = skeleton.channel_column(i, channel)
            if col is not None:
                translations[n, axis] = by_t[col] * scale
    locations = convert.basis_location_rows(rest[loc_idx], translations, offsets)
    return rot_idx, rotations, loc_idx, locations


def _convert_rows(rest: np.ndarray, angles: np.ndarray, order: str, rotation_mode: str,
                  out: np.ndarray | None = None) -> np.ndarray:
    """Pose rotations ``(J, 3|4, F)`` of joints sharing one BVH channel order (``angles``: ``(J, n, F)`` radians)."""
    j, _n, f = angles.shape
    if out is None:
        out = np.empty((j, 4 if rotation_mode == "QUATERNION" else 3, f))
    # Chunks of frames keep the temporaries small (cache-sized); continuity carries across chunks.
    chunk = max(256, _CHUNK_VALUES // max(1, j))
    for a in range(0, f, chunk):
        b = min(f, a + chunk)
        q = convert.bvh_euler_to_basis_quaternions(rest, angles[:, :, a:b], order)
        previous = out[:, :, a - 1] if a else None
        if rotation_mode == "QUATERNION":
            out[:, :, a:b] = convert.quaternion_rows_continuous(q, previous)
        else:
            out[:, :, a:b] = convert.quaternion_rows_to_euler(q, native_rotation_mode(order), previous)
    return out


def _scene_state(scene: bpy.types.Scene) -> tuple:
    r = scene.render
    return r.fps, r.fps_base, scene.frame_start, scene.frame_end, scene.frame_current


def _restore_scene(scene: bpy.types.Scene, state: tuple) -> None:
    fps, fps_base, start, end, current = state
    scene.render.fps, scene.render.fps_base = fps, fps_base
    # frame_end before frame_start would be clamped, so set them in a safe order.
    scene.frame_end = max(end, scene.frame_start)
    scene.frame_start = start
    scene.frame_end = end
    scene.frame_current = current


def _id_pointers() -> dict[str, set[int]]:
    return {attr: {i.as_pointer() for i in getattr(bpy.data, attr)} for attr in _TRACKED}


def _remove_new_ids(before: dict[str, set[int]]) -> None:
    for attr in _TRACKED:
        coll = getattr(bpy.data, attr)
        for item in [i for i in coll if i.as_pointer() not in before[attr]]:
            coll.remove(item)


def import_bvh_data(scene: bpy.types.Scene, collection: bpy.types.Collection, data, *, name: str,
                    scale: float = 1.0, global_matrix=None, rotation_mode: str = "NATIVE",
                    use_fps_scale: bool = False, scene_fps: tuple[int, float] | None = None,
                    use_frame_range: bool = True, positions: str = "REPLACE",
                    frame_start: int = 1, view_layer: bpy.types.ViewLayer | None = None,
                    report: Callable[[set[str], str], None] | None = None) -> bpy.types.Object:
    """Build an armature for ``data.skeleton`` and key ``data.motion`` on it.

    BVH frame ``i`` is keyed at ``frame_start + i`` (times ``scene fps * frame time`` with
    ``use_fps_scale``). Every joint with rotation channels gets rotation keys, every joint with
    position channels gets location keys (read by ``positions``, one of
    :data:`~addon.core.skeleton.POSITION_CONVENTIONS`: replacing the OFFSET, added to it, or ignored below the
    root), all LINEAR.

    Atomic: on any exception the object, armature and action made here are removed, the scene's
    fps and frame range are restored, and the exception propagates.

    Args:
        scene: scene whose fps / frame range may be updated.
        collection: collection to link the new object into (in ``view_layer``).
        data: parsed BVH, with ``skeleton`` (:class:`Skeleton`) and ``motion`` (:class:`Motion`).
        name: name of the object, armature and action.
        scale: scene units per file unit (> 0).
        global_matrix: 4x4 object matrix (axis conversion); identity when None.
        rotation_mode: ``'NATIVE'`` or ``'QUATERNION'``.
        use_fps_scale: stretch key times from the BVH rate to the scene rate.
        scene_fps: ``(fps, fps_base)`` to give the scene (the file's rate, see
            ``core.skeleton.scene_frame_rate``); then no stretching is needed.
        use_frame_range: set the scene frame range to the keyed frames.
        positions: how the position channels are read (``"REPLACE"``, ``"ADD"``, ``"IGNORE"``).
        frame_start: frame of the first BVH frame.
        view_layer: view layer for edit mode; ``scene.view_layers[0]`` when None.
        report: ``report(type_set, message)`` for warnings (``Operator.report``).

    Returns:
        The armature object (active in ``view_layer``).
    """
    report = report or _no_report
    if rotation_mode not in ROTATION_MODES:
        raise ValueError(f"rotation_mode must be one of {ROTATION_MODES}, not {rotation_mode!r}")
    if not (scale > 0.0 and math.isfinite(scale)):
        raise ValueError(f"scale must be a finite number > 0, not {scale!r}")
    skeleton: Skeleton = data.skeleton
    motion = data.motion
    view_layer = view_layer or scene.view_layers[0]
    values = absolute_positions(skeleton, np.asarray(motion.values, dtype=np.float64), positions)

    before = _id_pointers()
    state = _scene_state(scene)
    previous_active = view_layer.objects.active
    try:
        if scene_fps is not None:
            scene.render.fps, scene.render.fps_base = scene_fps
            use_fps_scale = False  # one BVH frame per scene frame now
        step = scene.render.fps / scene.render.fps_base * motion.frame_time if use_fps_scale else 1.0
        frames = frame_start + step * np.arange(values.shape[0], dtype=np.float64)

        obj = armature.build_armature(collection, skeleton, name, scale=scale, view_layer=view_layer)
        if global_matrix is not None:
            obj.matrix_world = global_matrix
        names = armature.bone_names(skeleton)
        shortened = [j.name for j, n in zip(skeleton.joints, names, strict=True) if j.name != n]
        if shortened:
            report({'WARNING'}, f"{len(shortened)} joint names longer than {armature.MAX_NAME_BYTES} bytes "
                                f"were shortened, e.g. {shortened[0]!r}")
        rest = armature.rest_rotations(obj.data, names)
        rot_idx, rotations, loc_idx, locations = pose_channels(skeleton, values, rest, scale=scale,
                                                               rotation_mode=rotation_mode)
        _write_action(obj, name, names, skeleton, rotation_mode, frames, rot_idx, rotations, loc_idx, locations)

        if use_frame_range:
            end = int(math.ceil(frames[-1] - 1e-6)) if len(frames) else frame_start
            scene.frame_start = frame_start  # frame_end first could be clamped by the old start
            scene.frame_end = max(end, frame_start)
        # The hinge axes come from the whole motion, which is all there now (a later edit that deletes the
        # arm's keys must not make them come from a static pose).
        from .hinge_axes import derive_hinge_axes

        derive_hinge_axes(scene, obj)
    except BaseException:
        view_layer.objects.active = previous_active
        _remove_new_ids(before)
        _restore_scene(scene, state)
        raise
    return obj


def _write_action(obj: bpy.types.Object, name: str, names, skeleton: Skeleton, rotation_mode: str,
                  frames: np.ndarray, rot_idx, rotations: np.ndarray, loc_idx, locations: np.ndarray) -> None:
    """Set rotation modes, create the action and write every curve in one bulk call."""
    from bpy.utils import escape_identifier

    pose_bones = obj.pose.bones
    for i, joint in enumerate(skeleton.joints):
        pose_bones[names[i]].rotation_mode = (
            'QUATERNION' if rotation_mode == "QUATERNION" else native_rotation_mode(joint.rotation_order))
    rot_path = "rotation_quaternion" if rotation_mode == "QUATERNION" else "rotation_euler"
    curves: list[tuple[str, int, str]] = []
    rows: list[np.ndarray] = []
    # Per bone: location first, then rotation, as Blender's importer orders them.
    loc_of = {j: k for k, j in enumerate(loc_idx)}
    rot_of = {j: k for k, j in enumerate(rot_idx)}
    for i in range(len(skeleton)):
        bone = names[i]
        prefix = f'pose.bones["{escape_identifier(bone)}"].'
        if i in loc_of:
            curves += [(prefix + "location", a, bone) for a in range(3)]
            rows.append(locations[loc_of[i]])
        if i in rot_of:
            curves += [(prefix + rot_path, a, bone) for a in range(rotations.shape[1])]
            rows.append(rotations[rot_of[i]])
    action = animation.new_action_for(obj, name)
    if curves:
        # (K, F) transposed: each curve's values are one contiguous row.
        animation.write_curves(obj, action, curves, frames, np.concatenate(rows, axis=0).T)
