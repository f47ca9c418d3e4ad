# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH export of an armature: exact for clips our importer made, generic for any other armature.

**Source export** (the armature has ``obj.mocap_ik.source``, written by the importer): the
source file is re-read when it is still at the recorded path with the recorded size and SHA-256.
Its HIERARCHY, ``Frame Time:`` line and every untouched MOTION value are then copied exactly; the
joints whose keys differ from the source on a frame (beyond float32 rounding) get new values on that
frame, from the keys, in the joint's own Euler order (see :mod:`addon.core.bvh_export`). When the
source is gone or changed, the hierarchy kept at import is written and every channel comes from the
keys (float32 precision); the result says which happened.

**Generic export** (any other armature: Blender's own BVH import, a metarig): the hierarchy from the
bones, offsets from the rest pose, each bone's channel order from its rotation mode, positions on the
roots; the motion is sampled with ``frame_set``, so constraints and drivers are honoured. Coordinates
are converted from Blender's axes to the file's (``to_bvh``), as Blender's importer converts back.

Files are written to a temporary file in the target folder and renamed over the target, so a
failure never leaves a partial file.
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import bpy
import numpy as np

from ..core import bvh_export
from ..core.bvh import parse_bvh
from ..core.bvh_writer import format_bvh
from ..core.errors import MocapIKError
from ..core.skeleton import Joint, Motion, Skeleton, absolute_positions, file_positions, tree_diameter
from ..core.transforms import make_euler_continuous, matrix_to_euler
from . import armature, importer, sampling

_POSITIONS = ("Xposition", "Yposition", "Zposition")

__all__ = ["record_source", "export_armature", "write_text_atomic", "source_info"]

_VERSION = 1
#: the header's lines an exact export writes as the source had them
_LAYOUT = ("hierarchy", "newline", "motion_line", "frames_line", "frame_time_line")


def _no_report(_type: set[str], _message: str) -> None:
    pass


def _decode(data: bytes) -> tuple[str, str]:
    """Text and encoding, as the importer decodes (UTF-8, else Latin-1)."""
    try:
        return data.decode("utf-8-sig"), "utf-8"
    except UnicodeDecodeError:
        return data.decode("latin-1"), "latin-1"


def record_source(obj: bpy.types.Object, path: str | os.PathLike[str], *, scale: float, rotation_mode: str,
                  frame_count: int, positions: str = "REPLACE") -> None:
    """Remember on ``obj`` (``obj.mocap_ik.source``) what an exact export needs later.

    Kept: the file's absolute path, size and SHA-256 (to re-read it only when unchanged), the import
    scale, how its position channels were read (``positions``), the frames the rows were keyed on, and the
    HIERARCHY and MOTION header text verbatim (a few kilobytes), so the hierarchy can be written as the source
    had it even without the file.
    """
    path = Path(path).resolve()
    data = path.read_bytes()
    text, encoding = _decode(data)
    layout = bvh_export.split_source(text, rows=False)
    frames = _keyed_frames(obj)
    out = obj.mocap_ik.source
    out.version, out.path, out.size, out.sha256 = _VERSION, str(path), str(len(data)), hashlib.sha256(data).hexdigest()
    out.encoding, out.scale, out.rotation_mode, out.positions = encoding, repr(float(scale)), rotation_mode, positions
    out.first_frame, out.frame_step, out.frames = repr(float(frames[0])), repr(float(frames[1])), int(frame_count)
    out.has_layout = layout is not None
    for name in _LAYOUT:
        setattr(out, name, "" if layout is None else getattr(layout, name))


def _keyed_frames(obj: bpy.types.Object) -> tuple[float, float]:
    """``(first frame, step)`` of the import's keys, read from one of its F-curves."""
    from .animation import iter_fcurves, read_curve

    adt = obj.animation_data
    if adt is None or adt.action is None:
        return 1.0, 1.0
    for fc in iter_fcurves(obj, adt.action):
        co = read_curve(fc)
        if len(co) >= 2:
            return float(co[0, 0]), float((co[-1, 0] - co[0, 0]) / (len(co) - 1))
        if len(co) == 1:
            return float(co[0, 0]), 1.0
    return 1.0, 1.0


def source_info(obj: bpy.types.Object) -> dict | None:
    """The import record of ``obj`` (see :func:`record_source`), or None for armatures we did not import."""
    rec = getattr(obj.mocap_ik, "source", None)
    if rec is None or rec.version != _VERSION:
        return None
    return {"version": rec.version, "path": rec.path, "size": int(rec.size or 0), "sha256": rec.sha256,
            "encoding": rec.encoding, "scale": float(rec.scale), "rotation_mode": rec.rotation_mode,
            "positions": rec.positions, "first_frame": float(rec.first_frame), "frame_step": float(rec.frame_step),
            "frames": rec.frames, "layout": {name: getattr(rec, name) for name in _LAYOUT} if rec.has_layout else None}


def write_text_atomic(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and an atomic rename.

    Raises:
        MocapIKError: the path is empty, a folder, in a folder that does not exist, or not writable;
            nothing is left behind (the temporary file is removed).
    """
    return write_bytes_atomic(path, text.encode(encoding, errors="replace"))


def check_output_path(path: str | os.PathLike[str]) -> Path:
    """The absolute target path, or a MocapIKError saying why a file cannot be written there."""
    if not str(path):
        raise MocapIKError("no file path given")
    target = Path(bpy.path.abspath(str(path))).absolute()
    if target.is_dir():
        raise MocapIKError(f"{target} is a folder: give a file name")
    folder = target.parent
    if not folder.exists():
        raise MocapIKError(f"cannot write {target.name}: the folder {folder} does not exist")
    if not folder.is_dir():
        raise MocapIKError(f"cannot write {target.name}: {folder} is not a folder")
    return target


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Bytes version of :func:`write_text_atomic`.

    A symlink is written through (the file it points to is replaced, the link stays); a file that exists keeps
    its permission bits, a new one gets ``0o666`` less the umask.
    """
    target = check_output_path(path)
    if target.is_symlink():
        target = check_output_path(os.path.realpath(target))
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mode = 0o666 & ~_umask()
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        raise MocapIKError(f"cannot write to {target.parent}: {err.strerror or err}") from err
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except OSError as err:
        _remove_quietly(tmp)
        raise MocapIKError(f"cannot write {target}: {err.strerror or err}") from err
    except BaseException:
        _remove_quietly(tmp)
        raise
    return target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _remove_quietly(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


# ------------------------------------------------------------------------------------------- source export


class _Source(NamedTuple):
    skeleton: Skeleton
    values: np.ndarray | None  # (F, C) the source's float64 values; None when the file could not be re-read
    layout: bvh_export.SourceLayout | None  # None: the text is laid out in a way we write ourselves
    how: str  # "source" (re-read) or "keys"
    frame_time: float


def _source_skeleton(info: dict, report: Callable) -> _Source:
    """The source from the re-read file when it is unchanged, else from the import record."""
    path = Path(info["path"])
    why = ""
    try:
        data = path.read_bytes()
    except OSError as err:
        data, why = None, f"cannot be read ({err.strerror or err})"
    if data is not None and (len(data) != info["size"] or hashlib.sha256(data).hexdigest() != info["sha256"]):
        data, why = None, "has changed since the import"
    if data is not None:
        text, _enc = _decode(data)
        parsed = parse_bvh(text, source=path.name)
        layout = bvh_export.split_source(text)
        if layout is not None and len(layout.rows) != parsed.motion.frame_count:
            layout = layout._replace(rows=[])  # rows we cannot match one to one: every value written with repr
        return _Source(parsed.skeleton, parsed.motion.values, layout, "source", parsed.motion.frame_time)
    stored = info.get("layout")
    if stored is None:
        raise MocapIKError(f"the source file {path} {why}, and its hierarchy was not kept: re-import it to export")
    layout = bvh_export.SourceLayout(rows=[], **stored)
    skeleton = _skeleton_from_hierarchy(layout.hierarchy, path.name)
    report({'WARNING'}, f"the source file {path} {why}: every channel is written from the keys (float32 "
                        "precision), the hierarchy as it was imported")
    return _Source(skeleton, None, layout, "keys", _frame_time(layout.frame_time_line))


def _skeleton_from_hierarchy(hierarchy: str, source: str) -> Skeleton:
    count = sum(int(n) for n in re.findall(r"CHANNELS\s+(\d+)", hierarchy, flags=re.IGNORECASE))
    probe = parse_bvh(hierarchy + "\nMOTION\nFrames: 1\nFrame Time: 1\n" + " ".join(["0"] * count) + "\n",
                      source=source)
    return probe.skeleton


def _export_source(scene: bpy.types.Scene, obj: bpy.types.Object, info: dict, frame_start: int | None,
                   frame_end: int | None, report: Callable) -> tuple[str, str, dict]:
    """BVH text, encoding and a summary for an armature our importer made."""
    skeleton, values, layout, how, frame_time = _source_skeleton(info, report)
    names = armature.bone_names(skeleton)
    count = values.shape[0] if values is not None else int(info["frames"])
    frames = (info["first_frame"] + info["frame_step"] * np.arange(count)).astype(np.float32).astype(np.float64)
    lo = -np.inf if frame_start is None else frame_start - 1e-6
    hi = np.inf if frame_end is None else frame_end + 1e-6
    rows = np.flatnonzero((frames >= lo) & (frames <= hi))
    if not rows.size:
        raise MocapIKError(f"no frames of {obj.name!r} in {frame_start}..{frame_end} (its keys span "
                           f"{frames[0]:g}..{frames[-1]:g})")
    frames = frames[rows]
    scale = float(info["scale"])
    c = skeleton.channel_count
    src = values[rows] if values is not None else np.zeros((len(rows), c))
    out = src.copy()
    edited = np.zeros(out.shape, dtype=bool)

    rest = armature.rest_rotations(obj.data, names)  # (J, 3, 3)
    positions = info.get("positions", "REPLACE")
    keyed = None if values is None else _import_keys(skeleton, absolute_positions(skeleton, values, positions), rest,
                                                     scale, info["rotation_mode"], rows)
    size = (tree_diameter(skeleton) or 1.0) * scale
    action = obj.animation_data.action if obj.animation_data is not None else None
    edited_joints = []
    for i, joint in enumerate(skeleton.joints):
        order = joint.rotation_order
        axes = [a for a, ch in enumerate(_POSITIONS) if ch in joint.channels]
        if keyed is not None and _keys_unchanged(obj, action, names[i], keyed[i], frames):
            continue  # the import's keys, bit for bit: the source values stand (the common case, and fast)
        basis = sampling.pose_basis_matrices(obj, [names[i]], frames)[:, 0]  # (F, 4, 4) from the keys now
        rb = rest[i]
        touched = False
        if order:
            cols = [skeleton.channel_column(i, f"{a}rotation") for a in order]
            if keyed is None:
                mask = np.ones(len(rows), dtype=bool)
            else:
                mask = bvh_export.rotations_differ(keyed[i].rotation_matrices, basis[:, :3, :3])
            if mask.any():
                local_rot = rb @ basis[:, :3, :3] @ rb.T  # Rb @ B @ Rb^-1
                out[:, cols] = bvh_export.merge_rotation_channels(src[:, cols], order, local_rot, mask)
                edited[:, cols] = mask[:, None]
                touched = True
        if axes:
            cols = [skeleton.channel_column(i, _POSITIONS[a]) for a in axes]
            if keyed is None:
                mask = np.ones(len(rows), dtype=bool)
            else:
                mask = bvh_export.positions_differ(keyed[i].location, basis[:, :3, 3], size)
            if mask.any():
                local_pos = (skeleton.offsets[i] * scale + basis[:, :3, 3] @ rb.T) / scale  # (o + Rb t) / scale
                # as the file's channels read them (IGNORE: the file's own values, which the import did not read)
                written = file_positions(skeleton, i, local_pos, positions)[:, axes]
                written = np.where(np.isnan(written), src[:, cols], written)
                block = out[:, cols]
                block[mask] = written[mask]
                out[:, cols] = block
                edited[:, cols] |= mask[:, None]
                touched = True
        if touched:
            edited_joints.append(joint.name)
    source_rows = None if layout is None or not layout.rows else [layout.rows[r] for r in rows.tolist()]
    text_rows = bvh_export.format_rows(out, edited, source_rows)
    if layout is None:  # the source's layout was not one we can copy: write the hierarchy ourselves
        motion = Motion(frame_time=frame_time, values=out)
        text = format_bvh(skeleton, motion)
    else:
        text = bvh_export.assemble_bvh(layout, text_rows)
    summary = {
        "mode": how,
        "frames": int(len(rows)),
        "edited_joints": edited_joints,
        "edited_frames": int(edited.any(axis=1).sum()),
        "source": info["path"],
    }
    return text, info.get("encoding", "utf-8"), summary


class _Keyed(NamedTuple):
    """What the import keyed for one joint (float32 values read back as float64)."""

    mode: str  # the bone's rotation mode at import
    rotation: np.ndarray | None  # (F, 3|4) rotation_euler (x, y, z) or rotation_quaternion (w, x, y, z)
    location: np.ndarray | None  # (F, 3)

    @property
    def rotation_matrices(self) -> np.ndarray:
        f = len(self.rotation)
        return sampling.basis_matrix(np.zeros((f, 3)), self.rotation, np.ones((f, 3)), self.mode)[:, :3, :3]


def _import_keys(skeleton: Skeleton, values: np.ndarray, rest: np.ndarray, scale: float,
                 rotation_mode: str, rows: np.ndarray) -> list[_Keyed]:
    """Per joint, the keys the import wrote for ``values`` (the whole clip, as the import converted it), on ``rows``.

    Runs the importer's own conversion again, so the result is the import's float32 keys bit for bit.
    """
    rot_idx, rotations, loc_idx, locations = importer.pose_channels(skeleton, values, rest, scale=scale,
                                                                    rotation_mode=rotation_mode)
    rot_of = {i: n for n, i in enumerate(rot_idx)}
    loc_of = {i: n for n, i in enumerate(loc_idx)}
    out = []
    for i, joint in enumerate(skeleton.joints):
        mode = 'QUATERNION' if rotation_mode == "QUATERNION" else importer.native_rotation_mode(joint.rotation_order)
        rot = rotations[rot_of[i]][:, rows].T.astype(np.float32).astype(np.float64) if i in rot_of else None
        loc = locations[loc_of[i]][:, rows].T.astype(np.float32).astype(np.float64) if i in loc_of else None
        out.append(_Keyed(mode, rot, loc))
    return out


def _keys_unchanged(obj: bpy.types.Object, action, bone: str, keyed: _Keyed, frames: np.ndarray) -> bool:
    """True when the bone's curves give exactly the import's key values on ``frames`` (same rotation mode)."""
    from .animation import find_fcurve

    if action is None or obj.pose.bones[bone].rotation_mode != keyed.mode:
        return False
    prefix = f'pose.bones["{bpy.utils.escape_identifier(bone)}"].'
    path = "rotation_quaternion" if keyed.mode == 'QUATERNION' else "rotation_euler"
    for what, data in ((path, keyed.rotation), ("location", keyed.location)):
        if data is None:
            continue
        for k in range(data.shape[1]):
            fc = find_fcurve(obj, action, prefix + what, k)
            if fc is None or not np.array_equal(sampling.evaluate_fcurve(fc, frames), data[:, k]):
                return False
    return True


def _frame_time(line: str) -> float:
    """Seconds per frame from a ``Frame Time:`` line (1/30 if it cannot be read)."""
    try:
        return float(line.split(":", 1)[1])
    except (IndexError, ValueError):
        return 1.0 / 30.0


def _missing_source_bones(obj: bpy.types.Object, info: dict) -> list[str]:
    """Bones of the recorded hierarchy that the armature no longer has (renamed, deleted)."""
    layout = info.get("layout")
    if not layout:
        return []
    try:
        skeleton = _skeleton_from_hierarchy(layout["hierarchy"], Path(info["path"]).name)
    except MocapIKError:
        return []
    bones = obj.data.bones
    names = armature.bone_names(skeleton)
    return [n for n in names if n not in bones] + ([] if len(bones) == len(names) else ["(extra bones)"])


# ------------------------------------------------------------------------------------------ generic export


def _generic_rotation_order(pose_bone: bpy.types.PoseBone, ours: bool) -> str:
    """BVH channel order (multiplication order) for a pose bone.

    An armature our importer made keys each joint in the Euler mode that multiplies as the file's channels do (a
    ``ZXY`` file's joint turns in mode ``'YXZ'``): its mode reversed gives the file's order back. Any other
    armature (Blender's own importer names the mode after the file's channels as they are, a rig made by hand)
    follows Blender's exporter: the mode's letters are the channel order (``'XYZ'`` for quaternion bones).
    """
    mode = pose_bone.rotation_mode
    euler = mode in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
    if ours:
        return mode[::-1] if euler else "ZYX"  # (Blender's default 'XYZ' reversed for quaternion bones)
    return mode if euler else "XYZ"


def _orthonormal(m: np.ndarray) -> np.ndarray:
    """Nearest rotations of ``(..., 3, 3)`` matrices (removes pose scale)."""
    u, _s, vt = np.linalg.svd(m)
    r = u @ vt
    flip = np.linalg.det(r) < 0
    if flip.any():
        u[flip, :, -1] *= -1
        r = u @ vt
    return r


def _export_generic(scene: bpy.types.Scene, obj: bpy.types.Object, frame_start: int, frame_end: int,
                    to_bvh: np.ndarray, global_scale: float, report: Callable) -> tuple[str, str, dict]:
    """BVH text, encoding and a summary for any armature."""
    bones = obj.data.bones
    if not len(bones):
        raise MocapIKError(f"armature {obj.name!r} has no bones")
    if frame_end < frame_start:
        raise MocapIKError(f"empty frame range {frame_start}..{frame_end}: the end must not be before the start")
    names = [b.name for b in bones]
    index = {n: k for k, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    # Parents first, children in bone order (as Blender's exporter keeps the order).
    order: list[int] = []

    def visit(k: int) -> None:
        order.append(k)
        for c, p in enumerate(parents):
            if p == k:
                visit(c)

    roots = [k for k, p in enumerate(parents) if p < 0]
    for r in roots:
        visit(r)
    # World space (the object's transform applied), then the file's axes: rotations are conjugated by
    # g @ R_obj, lengths go through g @ L_obj (L_obj = R_obj @ scale).
    g = np.asarray(to_bvh, dtype=np.float64)[:3, :3]
    obj_m = np.array(obj.matrix_world)
    lin, shift = obj_m[:3, :3], obj_m[:3, 3]
    gr = g @ _orthonormal(lin[None])[0]
    gl = g @ lin
    s = float(global_scale)
    rest = np.array([np.array(bones[names[k]].matrix_local) for k in order])  # (B, 4, 4)
    tails = np.array([np.array(bones[names[k]].tail_local) for k in order])
    pos_of = {k: n for n, k in enumerate(order)}
    frames = np.arange(frame_start, frame_end + 1, dtype=np.float64)
    _w, pose, _b = sampling.sample_scene(scene, frames, [], arm=obj, bone_names=[names[k] for k in order])
    rest_rot, heads = rest[:, :3, :3], rest[:, :3, 3]
    world_rot = _orthonormal(pose[:, :, :3, :3]) @ np.swapaxes(rest_rot, -1, -2)[None]  # (F, B, 3, 3)
    posed_heads = pose[:, :, :3, 3]
    dummy = len(roots) > 1
    joints: list[Joint] = []
    columns: list[np.ndarray] = []
    if dummy:
        taken = set(names)
        k = 0
        while f"__{k}" in taken:
            k += 1
        joints.append(Joint(f"__{k}", -1, np.zeros(3), ()))
    size = max(float(np.ptp(np.concatenate([heads, tails]), axis=0).max()), 1e-9)
    drift = 0.0
    ours = obj.mocap_ik.last_import.done
    for n, k in enumerate(order):
        p = parents[k]
        pn = pos_of[p] if p >= 0 else -1
        rotation_order = _generic_rotation_order(obj.pose.bones[names[k]], ours)
        if pn >= 0:
            offset = heads[n] - heads[pn]
            local = np.swapaxes(world_rot[:, pn], -1, -2) @ world_rot[:, n]
            expected = posed_heads[:, pn] + np.einsum("fab,b->fa", world_rot[:, pn], offset)
            drift = max(drift, float(np.abs(posed_heads[:, n] - expected).max()))
            channels = tuple(f"{a}rotation" for a in rotation_order)
        else:
            offset = heads[n]
            local = world_rot[:, n]
            channels = ("Xposition", "Yposition", "Zposition") + tuple(f"{a}rotation" for a in rotation_order)
            columns.append(s * (posed_heads[:, n] @ lin.T + shift) @ g.T)
        angles = make_euler_continuous(matrix_to_euler(gr @ local @ gr.T, rotation_order))
        columns.append(np.degrees(angles))
        has_child = any(parents[c] == k for c in range(len(parents)))
        end = None if has_child else s * gl @ (tails[n] - heads[n])
        parent_index = pn + (1 if dummy else 0) if pn >= 0 else (0 if dummy else -1)
        rest_offset = s * (gl @ offset + (shift @ g.T if pn < 0 else 0.0))
        joints.append(Joint(names[k], parent_index, rest_offset, channels, end))
    if drift > 1e-5 * size:
        report({'WARNING'}, f"some bones move away from their parent (up to {drift:.4g} scene units); BVH joints "
                            "below the root have no position channels here, so that motion is not exported")
    fps = scene.render.fps / scene.render.fps_base
    motion = Motion(frame_time=1.0 / fps, values=np.concatenate(columns, axis=1))
    text = format_bvh(Skeleton(tuple(joints)), motion)
    return text, "utf-8", {"mode": "generic", "frames": int(len(frames)), "edited_joints": [], "edited_frames": 0,
                           "source": ""}


# ---------------------------------------------------------------------------------------------- entry point


def export_armature(scene: bpy.types.Scene, obj: bpy.types.Object, filepath: str, *,
                    frame_start: int | None = None, frame_end: int | None = None,
                    to_bvh: np.ndarray | None = None, global_scale: float = 1.0,
                    report: Callable[[set[str], str], None] | None = None) -> dict:
    """Write ``obj``'s motion as a BVH file (see the module docstring for the two kinds of export).

    Args:
        scene: scene whose frames are sampled (generic export) and whose frame rate it writes.
        obj: the armature.
        filepath: target file; written atomically.
        frame_start, frame_end: scene frames to write. None: every frame of the source (an armature
            we imported), or the scene's range (any other armature).
        to_bvh: ``(3, 3)`` rotation from Blender's axes to the file's (generic export only).
        global_scale: file units per scene unit (generic export only).
        report: ``report(type_set, message)`` for warnings.

    Returns:
        ``{"mode": "source" | "keys" | "generic", "frames", "edited_joints", "edited_frames", "path", "source"}``.

    Raises:
        MocapIKError: bad path, no bones, empty range, or the source can neither be read nor rebuilt.
    """
    report = report or _no_report
    if obj is None or obj.type != 'ARMATURE':
        raise MocapIKError(f"{getattr(obj, 'name', 'nothing')!r} is not an armature")
    check_output_path(filepath)
    info = source_info(obj)
    if info is not None:
        missing = _missing_source_bones(obj, info)
        if missing:
            report({'WARNING'}, f"{obj.name!r} no longer has all the bones of its source file (e.g. "
                                f"{missing[0]!r}): exported as a new skeleton from its bones")
            info = None
    if info is not None:
        text, encoding, summary = _export_source(scene, obj, info, frame_start, frame_end, report)
    else:
        start = scene.frame_start if frame_start is None else frame_start
        end = scene.frame_end if frame_end is None else frame_end
        to_bvh = np.eye(3) if to_bvh is None else to_bvh
        if not (global_scale > 0.0 and np.isfinite(global_scale)):
            raise MocapIKError(f"scale must be a finite number > 0, not {global_scale!r}")
        text, encoding, summary = _export_generic(scene, obj, start, end, to_bvh, global_scale, report)
    summary["path"] = str(write_text_atomic(filepath, text, encoding=encoding))
    return summary
