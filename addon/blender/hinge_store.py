# SPDX-License-Identifier: GPL-3.0-or-later
"""What the import derives of the chain's hinges, kept on the armature's data (``HINGE_PROPERTY``): per elbow|wrist
bone pair the hinge axes and limits and the hinges' captured swing per frame, read back by every solve and bake.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.transforms import quaternion_to_matrix
from . import animation
from .rig import RigChain

__all__ = ["HINGE_PROPERTY", "SWING_PROPERTY", "hinge_bones", "stored_axes", "store_hinges", "captured_swing"]


def hinge_bones(rig: RigChain) -> str:
    return f"{rig.ik_bones[-2]}|{rig.ik_bones[-1]}"


def stored_axes(obj: bpy.types.Object, rig: RigChain) -> dict[str, np.ndarray] | None:
    """Hinge axes and limits of ``rig``'s elbow and wrist keyed by role (``elbow``, ``wrist``, ``elbow_limits``,
    ...), or None: the ones in ``obj.mocap_ik`` when they belong to these bones (or were set by hand), else the
    ones the import stored for these bones (:data:`HINGE_PROPERTY`: every arm of the rig, so switching to the
    other arm after its keys were deleted still bends it about its motion's axes).
    """
    s = obj.mocap_ik
    key = hinge_bones(rig)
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


def store_hinges(obj: bpy.types.Object, key: str, **values: object) -> None:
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


def captured_swing(obj: bpy.types.Object, rig: RigChain, frames: np.ndarray) -> dict[int, np.ndarray] | None:
    """``{k: (F, 3, 3)}`` the captured swing of each hinge whose rotation keys are gone, or None.

    A hinge's kept part (the forearm's twist, the wrist's deviation) comes from its motion; when its keys
    were deleted (a bad capture) it comes from the motion the import saw, frame by frame, so the solved
    flexion sits on the same forearm twist the target was captured with. Only the frames asked for are
    read from the stored array (a drag solves one frame).
    """
    stored = _stored_hinges(obj, hinge_bones(rig))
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
