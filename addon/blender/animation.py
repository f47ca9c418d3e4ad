# SPDX-License-Identifier: GPL-3.0-or-later
"""Bulk key writing that works with the three action APIs Blender has had.

One place knows the differences (feature-detected, not version-compared):

* **legacy** (3.4 .. 4.3): keys live in ``action.fcurves``;
  ``action.fcurves.new(path, index=, action_group=)`` creates the group on the fly.
* **slotted without helper** (4.4, 4.5): keys live in
  ``action.layers[0].strips[0].channelbag(slot)``; the channelbag's ``fcurves.new(path, index)``
  has no group argument, so groups come from ``channelbag.groups.new(name)`` and ``fcurve.group``.
  ``action.fcurves`` still exists there, but only as a proxy of the first slot.
* **slotted** (5.0+): ``bpy_extras.anim_utils.action_ensure_channelbag_for_slot(action, slot)`` and
  ``channelbag.fcurves.new(path, index=, group_name=)``; ``action.fcurves`` is gone.

Keys are written with ``keyframe_points.add`` + ``foreach_set`` (never ``keyframe_insert`` in a loop,
which is quadratic in the number of keys), as ``bpy_extras.anim_utils.bake_action`` does.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

import bpy
import numpy as np

__all__ = ["SLOT_NAME", "uses_slots", "new_action_for", "action_slot_for", "write_curves", "key_transform_path",
           "iter_fcurves",
           "find_fcurve", "remove_fcurves", "read_curve", "copy_fcurve", "rename_fcurve"]

#: Slot name of actions made here. Blender's own BVH importer uses one fixed name too, so that
#: actions imported for one character can be swapped while slot auto-assignment keeps working.
SLOT_NAME = "Slot"

#: numpy dtype of ``BezTriple.ipo`` (speed only, see write_curves).
_IPO_DTYPE = np.int8 if bpy.app.version < (4, 0, 0) else np.uint8


def uses_slots(action: bpy.types.Action) -> bool:
    """True for slotted (layered) actions: Blender 4.4 and later."""
    return hasattr(action, "slots")


def new_action_for(obj: bpy.types.Object, name: str, *, slot_name: str = SLOT_NAME) -> bpy.types.Action:
    """Create an action named ``name`` and assign it to ``obj`` (with a new slot on 4.4+)."""
    action = bpy.data.actions.new(name)
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = action
    if uses_slots(action):
        # Assigning an empty action assigns no slot: make one for this ID type and assign it.
        adt.action_slot = action.slots.new(obj.id_type, slot_name)
    return action


def action_slot_for(obj: bpy.types.Object, action: bpy.types.Action) -> bpy.types.ActionSlot | None:
    """The slot of ``action`` that animates ``obj`` (None on legacy actions).

    The assigned slot when ``action`` is ``obj``'s action, otherwise the first slot for ``obj``'s ID type.
    """
    if not uses_slots(action):
        return None
    adt = obj.animation_data
    if adt is not None and adt.action == action and adt.action_slot is not None:
        return adt.action_slot
    for slot in action.slots:
        if slot.target_id_type == obj.id_type:
            return slot
    return None


def _channelbag(action: bpy.types.Action, slot: bpy.types.ActionSlot | None, *, create: bool):
    """Channelbag of ``slot`` (first layer, first keyframe strip), optionally created."""
    if slot is None:
        if not create:
            return None
        raise ValueError(f"action {action.name!r} has no slot for this object")
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    if not create:
        return None
    try:  # 5.0+
        from bpy_extras.anim_utils import action_ensure_channelbag_for_slot
    except ImportError:  # 4.4, 4.5: the same steps by hand
        layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
        strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type='KEYFRAME')
        return strip.channelbag(slot, ensure=True)
    return action_ensure_channelbag_for_slot(action, slot)


def _containers(obj: bpy.types.Object, action: bpy.types.Action, *, create: bool):
    """``(fcurves collection, channelbag or None)`` holding ``obj``'s curves; ``(None, None)`` if absent."""
    if not uses_slots(action):
        return action.fcurves, None
    bag = _channelbag(action, action_slot_for(obj, action), create=create)
    return (None, None) if bag is None else (bag.fcurves, bag)


def iter_fcurves(obj: bpy.types.Object, action: bpy.types.Action) -> Iterator[bpy.types.FCurve]:
    """Every F-curve of ``action`` that animates ``obj``."""
    fcurves, _bag = _containers(obj, action, create=False)
    return iter(() if fcurves is None else tuple(fcurves))


def find_fcurve(obj: bpy.types.Object, action: bpy.types.Action, data_path: str,
                index: int = 0) -> bpy.types.FCurve | None:
    """The F-curve ``(data_path, index)`` of ``obj`` in ``action``, or None."""
    fcurves, _bag = _containers(obj, action, create=False)
    return None if fcurves is None else fcurves.find(data_path, index=index)


def remove_fcurves(obj: bpy.types.Object, action: bpy.types.Action, fcurves: Iterable[bpy.types.FCurve]) -> int:
    """Remove the given F-curves of ``obj`` from ``action``; returns how many were removed."""
    collection, _bag = _containers(obj, action, create=False)
    if collection is None:
        return 0
    # Collect (path, index) first: removing a curve invalidates the Python wrappers of the others.
    keys = [(fc.data_path, fc.array_index) for fc in fcurves]
    count = 0
    for path, index in keys:
        fc = collection.find(path, index=index)
        if fc is not None:
            collection.remove(fc)
            count += 1
    return count


class _CurveFactory:
    """Creates grouped F-curves with whichever API the running Blender has."""

    def __init__(self, fcurves, bag) -> None:
        self.fcurves = fcurves
        self.bag = bag
        params = fcurves.bl_rna.functions["new"].parameters
        if "action_group" in params:  # 3.4 .. 4.3 (legacy action.fcurves)
            self.mode = "legacy"
        elif "group_name" in params:  # 5.0+ channelbag
            self.mode = "group_name"
        else:  # 4.4, 4.5 channelbag: groups by hand
            self.mode = "manual"
            self.groups = {g.name: g for g in bag.groups}

    def new(self, data_path: str, index: int, group_name: str) -> bpy.types.FCurve:
        if not group_name:
            return self.fcurves.new(data_path, index=index)
        if self.mode == "legacy":  # finds or creates the group by name
            return self.fcurves.new(data_path, index=index, action_group=group_name)
        if self.mode == "group_name":  # finds or creates the group by name
            return self.fcurves.new(data_path, index=index, group_name=group_name)
        fc = self.fcurves.new(data_path, index=index)
        group = self.groups.get(group_name)
        if group is None:
            group = self.groups[group_name] = self.bag.groups.new(group_name)
        fc.group = group
        return fc


def write_curves(obj: bpy.types.Object, action: bpy.types.Action, curves: Sequence[tuple[str, int, str]],
                 frames: np.ndarray, values: np.ndarray) -> list[bpy.types.FCurve]:
    """Write one F-curve per column of ``values``, all keyed on ``frames``, LINEAR interpolation.

    An F-curve that already exists for ``(data_path, index)`` is replaced.

    Args:
        obj: the animated object (picks the action slot on 4.4+).
        action: the action to write into (usually ``obj``'s action).
        curves: ``(data_path, array_index, group_name)`` per column; ``group_name`` may be ``""``.
        frames: ``(F,)`` frame numbers, increasing, no duplicates.
        values: ``(F, K)`` key values, ``K == len(curves)``.

    Returns:
        The K new F-curves, in the order of ``curves``.
    """
    frames = np.asarray(frames, dtype=np.float64).reshape(-1)
    values = np.asarray(values, dtype=np.float64).reshape(len(frames), -1)
    if values.shape[1] != len(curves):
        raise ValueError(f"values has {values.shape[1]} columns for {len(curves)} curves")
    fcurves, bag = _containers(obj, action, create=True)
    old = [fc for fc in (fcurves.find(path, index=index) for path, index, _g in curves) if fc is not None]
    if old:
        remove_fcurves(obj, action, old)
    factory = _CurveFactory(fcurves, bag)

    n = len(frames)
    # Interleaved (frame, value) pairs, cast to float32 here only (Blender stores keys as float32).
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    # A dtype matching BezTriple.ipo makes foreach_set copy raw memory (any other dtype is ~4x slower,
    # with the same result): uint8 on 4.x and 5.x (uint8_t), int8 on 3.x (char). Measured on 4.2,
    # 4.5, 5.0 and 3.4; a Blender where the guess is wrong is only slower.
    interpolation = np.full(n, linear, dtype=_IPO_DTYPE)
    out = []
    for k, (data_path, index, group_name) in enumerate(curves):
        fc = factory.new(data_path, index, group_name)
        points = fc.keyframe_points
        points.add(n)
        co[:, 1] = values[:, k]
        points.foreach_set("co", co.ravel())
        points.foreach_set("interpolation", interpolation)
        # No fcurve.update(): the keys are sorted, unique and LINEAR, so nothing needs sorting and
        # the Bezier handles are unused (as in anim_utils.bake_action).
        out.append(fc)
    return out


def write_bezier_curve(obj: bpy.types.Object, action: bpy.types.Action, curve: tuple[str, int, str],
                       frames: np.ndarray, values: np.ndarray, left: np.ndarray, right: np.ndarray,
                       bezier: np.ndarray) -> bpy.types.FCurve:
    """Write one F-curve with keys at ``frames`` ``(N,)``: ``values``, FREE handles at ``left`` / ``right`` ``(N, 2)``
    (absolute frame, value), BEZIER interpolation where ``bezier`` ``(N,)`` is True, else LINEAR. An F-curve that
    already exists for the same path and index is replaced."""
    fcurves, bag = _containers(obj, action, create=True)
    old = fcurves.find(curve[0], index=curve[1])
    if old is not None:
        remove_fcurves(obj, action, [old])
    fc = _CurveFactory(fcurves, bag).new(*curve)
    points = fc.keyframe_points
    n = len(frames)
    points.add(n)
    co = np.stack([np.asarray(frames, dtype=np.float64), np.asarray(values, dtype=np.float64)], axis=1)
    points.foreach_set("co", co.astype(np.float32).ravel())
    points.foreach_set("handle_left", np.asarray(left, dtype=np.float32).ravel())
    points.foreach_set("handle_right", np.asarray(right, dtype=np.float32).ravel())
    items = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items
    ipo = np.where(np.asarray(bezier, dtype=bool), items["BEZIER"].value, items["LINEAR"].value)
    points.foreach_set("interpolation", ipo.astype(_IPO_DTYPE))
    free = bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items["FREE"].value
    types = np.full(n, free, dtype=_IPO_DTYPE)
    points.foreach_set("handle_left_type", types)
    points.foreach_set("handle_right_type", types)
    return fc


def key_transform_path(obj: bpy.types.Object, frames: np.ndarray, locations: np.ndarray,
                       rotations: np.ndarray | None = None, *, name: str = "") -> bpy.types.Action:
    """Key ``obj`` (an Empty, say) along a path in one new action: location, and rotation as quaternions.

    Args:
        obj: an object without parent (the values are its world transform).
        frames: ``(F,)`` frame numbers.
        locations: ``(F, 3)`` positions.
        rotations: ``(F, 3, 3)`` rotation matrices, or None to key location only. Keyed as
            ``rotation_quaternion`` (``obj.rotation_mode`` is set to QUATERNION) with neighbouring
            keys on the same hemisphere.
        name: the action's name (default ``<obj>_path``).
    """
    from ..core.transforms import make_quaternions_continuous, matrix_to_quaternion

    curves = [("location", i, "Object Transforms") for i in range(3)]
    values = [np.asarray(locations, dtype=np.float64).reshape(-1, 3)]
    if rotations is not None:
        obj.rotation_mode = 'QUATERNION'
        curves += [("rotation_quaternion", i, "Object Transforms") for i in range(4)]
        values.append(make_quaternions_continuous(matrix_to_quaternion(np.asarray(rotations, dtype=np.float64))))
    action = new_action_for(obj, name or f"{obj.name}_path")
    write_curves(obj, action, curves, frames, np.concatenate(values, axis=1))
    return action


def read_curve(fcurve: bpy.types.FCurve) -> np.ndarray:
    """Keys of ``fcurve`` as an ``(N, 2)`` float64 array of ``(frame, value)``."""
    n = len(fcurve.keyframe_points)
    co = np.empty(2 * n, dtype=np.float32)
    fcurve.keyframe_points.foreach_get("co", co)
    return co.reshape(n, 2).astype(np.float64)


def copy_fcurve(obj: bpy.types.Object, fcurve: bpy.types.FCurve, action: bpy.types.Action) -> bpy.types.FCurve:
    """Copy ``fcurve`` (keys, handles, interpolation, easing, extrapolation) into ``obj``'s curves of ``action``,
    replacing the curve of the same path and index there."""
    fcurves, bag = _containers(obj, action, create=True)
    old = fcurves.find(fcurve.data_path, index=fcurve.array_index)
    if old is not None:
        remove_fcurves(obj, action, [old])
    group = fcurve.group.name if fcurve.group is not None else ""
    fc = _CurveFactory(fcurves, bag).new(fcurve.data_path, fcurve.array_index, group)
    src, dst = fcurve.keyframe_points, fc.keyframe_points
    n = len(src)
    dst.add(n)
    for attr in ("co", "handle_left", "handle_right"):
        buf = np.empty(2 * n, dtype=np.float32)
        src.foreach_get(attr, buf)
        dst.foreach_set(attr, buf)
    for attr in ("interpolation", "easing", "handle_left_type", "handle_right_type"):
        buf = np.empty(n, dtype=np.int32)
        src.foreach_get(attr, buf)
        dst.foreach_set(attr, buf)
    fc.extrapolation = fcurve.extrapolation
    fc.update()
    return fc


def rename_fcurve(obj: bpy.types.Object, action: bpy.types.Action, data_path: str, new_path: str,
                  index: int = 0) -> bool:
    """Give ``obj``'s curve ``(data_path, index)`` in ``action`` the path ``new_path``; False when there is none."""
    fc = find_fcurve(obj, action, data_path, index)
    if fc is None:
        return False
    fc.data_path = new_path
    return True
