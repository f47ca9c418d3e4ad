# SPDX-License-Identifier: GPL-3.0-or-later
"""Writing a bake's keys: the chain bones' rotation curves in bulk (on every frame, or sparse within a bound on the
hand), merged with the source action's keys outside the baked runs (Euler continuity kept), the per-frame error
property, and assigning the action (legacy actions and layered actions with slots).
"""

from __future__ import annotations

import bpy
import numpy as np

from . import animation, convert, sampling
from .hinge_store import stored_axes
from .inputs import chain_inputs, uses_orientation
from .rig import RigChain
from .twist_bones import distributed_twist_bones

__all__ = ["ERROR_PROPERTY", "SparseFit", "write_pose", "write_runs", "keyed_rig", "assign_action", "slot_identifier"]


#: Custom property on the armature that the bake keys with the per-frame position error (mm).
ERROR_PROPERTY = "mocap_ik_error_mm"


def write_pose(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray) -> None:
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


def assign_action(obj: bpy.types.Object, action: bpy.types.Action | None, slot_identifier: str | None) -> None:
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = action
    if action is not None and animation.uses_slots(action) and getattr(adt, "action_slot", None) is None:
        slots = [s for s in action.slots if s.identifier == slot_identifier] or \
                [s for s in action.slots if s.target_id_type == obj.id_type]
        if slots:
            adt.action_slot = slots[0]


def slot_identifier(obj: bpy.types.Object) -> str | None:
    adt = obj.animation_data
    slot = getattr(adt, "action_slot", None) if adt is not None else None
    return slot.identifier if slot is not None else None


def write_runs(obj: bpy.types.Object, source: bpy.types.Action | None, new_action: bpy.types.Action,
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
        self.turn = float(np.radians(s.key_angle_tolerance)) if uses_orientation(obj) else None
        self.keys = self.every = 0
        self.hand_mm = 0.0

    def fit(self, frames: np.ndarray, curves: list[tuple[str, int, str]], columns: list[np.ndarray]
            ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per bone of ``curves``: its key frames (indices into ``frames``) and its channels' key slopes ``(F, c)``
        (on the key rows; twist bones: every frame, central differences)."""
        from ..core.kinematics import chain_arrays, forward_kinematics
        from ..core.sparse import fit_keys, slopes

        inputs = chain_inputs(self.scene, self.obj, frames, axes=stored_axes(self.obj, self.rig), use_target=False)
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


def keyed_rig(obj: bpy.types.Object, rig: RigChain, rotations: np.ndarray) -> tuple[RigChain, list[str]]:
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
