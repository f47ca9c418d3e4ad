# SPDX-License-Identifier: GPL-3.0-or-later
"""The chain's hinge axes and limits: derived from the whole motion at import (:func:`derive_hinge_axes`) or on the
first solve (:func:`ensure_hinge_axes`) by ``core.hinges``, and stored on the armature's data (``HINGE_PROPERTY``)
with the hinges' captured swing per frame, so that a one-frame solve and a bake bend about the same axes.
"""

from __future__ import annotations

import math

import bpy
import numpy as np

from ..core.chain import ChainFrames
from ..core.errors import ChainError
from ..core.transforms import matrix_to_quaternion
from . import sampling
from .hinge_store import hinge_bones, store_hinges, stored_axes
from .inputs import build_inputs
from .rig import RigChain, resolve_chain, resolve_preset

__all__ = ["ensure_hinge_axes", "derive_hinge_axes", "DERIVE_FRAMES"]

#: the axes are derived from at most this many frames of the motion, spread evenly over it
DERIVE_FRAMES = 20000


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
    axes = None if fresh else stored_axes(obj, rig)
    if axes is not None and "elbow_limits" in axes and "wrist_limits" in axes:
        _show(obj, rig, axes)
        return axes
    adt = obj.animation_data
    if adt is not None and adt.action is not None:
        lo, hi = adt.action.frame_range
    else:
        lo = hi = scene.frame_current
    _derive(scene, obj, rig, np.unique(np.round(np.linspace(lo, hi, min(DERIVE_FRAMES, int(hi - lo) + 1)))), axes)
    return stored_axes(obj, rig)  # type: ignore[return-value]


def _show(obj: bpy.types.Object, rig: RigChain, axes: dict[str, np.ndarray]) -> None:
    """Put the stored axes of ``rig``'s hinges into ``obj.mocap_ik`` (what the panel shows and the user edits),
    keeping the ones shown so far with the import's record of their own bones."""
    s, key = obj.mocap_ik, hinge_bones(rig)
    if s.hinge_bones == key:
        return
    if s.hinge_bones:
        store_hinges(obj, s.hinge_bones, elbow_axis=list(s.elbow_axis), wrist_axis=list(s.wrist_axis),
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
    inputs = build_inputs(obj, rig, eye, eye if rig.base else None, basis, eye, axes)
    chain, n = inputs.chain, inputs.chain.n_joints
    values = dict(elbow_axis=chain.hinge_axes[n - 2].tolist(), wrist_axis=chain.hinge_axes[n - 1].tolist(),
                  elbow_limits=chain.limits[-2].tolist(), wrist_limits=chain.limits[-1].tolist())
    store_hinges(obj, hinge_bones(rig), **values)
    if show:
        s = obj.mocap_ik
        for name, value in values.items():
            setattr(s, name, value)
        s.hinge_bones = hinge_bones(rig)
    return inputs.frames


#: The presets whose hinges the import derives (the thorax chains share their arm's elbow and wrist).
_ARMS = ("LEFT_ARM", "RIGHT_ARM", "THORAX", "THORAX_RIGHT")


def derive_hinge_axes(scene: bpy.types.Scene, obj: bpy.types.Object) -> bool:
    """At import: derive and store the hinge axes of every arm of ``obj`` from its whole motion, and the
    hinges' captured swing on every frame (used where their keys are deleted later, see
    :func:`captured_swing`), from one sampling of the keys per arm; the chain set in ``obj.mocap_ik`` shows
    its own (the others are used when the user switches to them, :func:`stored_axes`).

    Returns False (nothing stored) when the armature has no arm chain: that is no error for an import.
    """
    try:
        rig = resolve_chain(obj)
    except ChainError:
        obj.mocap_ik.resolved.valid = False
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
        others.setdefault(hinge_bones(other), other)
    others.pop(hinge_bones(rig), None)
    for key, other in [*others.items(), (hinge_bones(rig), rig)]:
        fixed = _derive(scene, obj, other, frames, None, show=other is rig).fixed_rot[:, -2:]
        store_hinges(obj, key, start=float(frames[0]),
                      quaternions=matrix_to_quaternion(fixed).reshape(-1).tolist())
    return True
