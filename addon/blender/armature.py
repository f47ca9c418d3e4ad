# SPDX-License-Identifier: GPL-3.0-or-later
"""Armature building from a :class:`~addon.core.skeleton.Skeleton` (the only module that uses edit mode).

Bone geometry, in the armature's own space (BVH axes, file units times ``scale``):

* every bone's **head is its joint's rest position** (cumulative OFFSETs), always;
* the **tail** is the single child's head; else the End Site; else, with several children, the
  head of the child whose OFFSET best continues the bone's *reference direction* (its own OFFSET,
  or for a zero OFFSET its parent bone's direction, or +Y, BVH's up, for a root), provided that
  child does not point backwards; the first such child in file order wins ties;
* a bone that would have no length (zero OFFSETs or End Site, no usable child: CMU clavicles,
  Bandai's zero End Site) gets a short tail along its reference direction, 2 % of the skeleton's
  size (:func:`~addon.core.skeleton.tree_diameter`). No joint moves.

Roll is 0, as in Blender's importer; the animation is converted for whatever rest
orientation results (see ``convert.py``).
"""

from __future__ import annotations

import hashlib

import bpy
import numpy as np

from ..core.skeleton import Skeleton, tree_diameter

__all__ = ["MAX_NAME_BYTES", "bone_names", "bone_segments", "build_armature", "rest_rotations"]

#: Blender's name limit in bytes (64 including the terminating NUL).
MAX_NAME_BYTES = 63

#: Length of a bone that would otherwise have none, as a fraction of the skeleton size.
SHORT_BONE_FRACTION = 0.02

#: Below this fraction of the skeleton size a segment counts as zero length.
ZERO_FRACTION = 1e-6


def _blender_name(name: str) -> str:
    raw = name.encode("utf-8")
    if len(raw) <= MAX_NAME_BYTES:
        return name
    # Keep a prefix (cut on a character boundary) and add a hash of the full name, so that two
    # long names sharing a prefix stay distinct and the result is the same on every import.
    digest = hashlib.sha1(raw).hexdigest()[:8]
    prefix = raw[:MAX_NAME_BYTES - len(digest) - 1].decode("utf-8", errors="ignore")
    return f"{prefix}~{digest}"


def bone_names(skeleton: Skeleton) -> tuple[str, ...]:
    """Bone name of each joint: the joint name, or for names over 63 UTF-8 bytes a stable shortened form."""
    names = [_blender_name(j.name) for j in skeleton.joints]
    if len(set(names)) != len(names):  # only possible with hash collisions or odd input
        seen: dict[str, int] = {}
        for i, n in enumerate(names):
            if n in seen:
                names[i] = _blender_name(f"{skeleton.joints[i].name}#{i}")
            seen[names[i]] = i
    return tuple(names)


def _unit(v: np.ndarray, eps: float) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > eps else None


def bone_segments(skeleton: Skeleton, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest heads and tails of the bones (see the module docstring for the rules).

    Args:
        skeleton: the hierarchy (parents first).
        scale: scene units per file unit.

    Returns:
        ``(heads (J, 3), tails (J, 3), connect (J,) bool)``; ``connect[j]`` is True when the
        parent's tail is exactly joint j's head (the bone can be connected).
    """
    joints = skeleton.joints
    n = len(joints)
    size = tree_diameter(skeleton)
    if not np.isfinite(size) or size <= 0.0:
        size = 1.0
    eps = ZERO_FRACTION * size
    offsets = skeleton.offsets
    heads = np.zeros((n, 3))
    for i, j in enumerate(joints):
        heads[i] = offsets[i] if j.parent < 0 else heads[j.parent] + offsets[i]
    children: list[list[int]] = [[] for _ in range(n)]
    for i, j in enumerate(joints):
        if j.parent >= 0:
            children[j.parent].append(i)

    tails = np.zeros((n, 3))
    direction = np.zeros((n, 3))  # unit direction of each bone, for zero-offset children
    tail_child = np.full(n, -1)
    up = np.array([0.0, 1.0, 0.0])
    for i, j in enumerate(joints):
        ref = _unit(offsets[i], eps) if j.parent >= 0 else None
        if ref is None:
            ref = direction[j.parent] if j.parent >= 0 else up
        kids = children[i]
        tail = None
        if len(kids) == 1:
            tail_child[i] = kids[0]
        elif kids:
            best, best_cos = -1, 0.0
            for k in kids:
                u = _unit(offsets[k], eps)
                if u is not None and float(u @ ref) > best_cos + 1e-12:
                    best, best_cos = k, float(u @ ref)
            tail_child[i] = best
        if tail_child[i] >= 0:
            tail = heads[tail_child[i]]
        elif j.end_site is not None:
            tail = heads[i] + np.asarray(j.end_site, dtype=np.float64)
        if tail is None or np.linalg.norm(tail - heads[i]) <= eps:
            tail = heads[i] + ref * (SHORT_BONE_FRACTION * size)
            tail_child[i] = -1
        tails[i] = tail
        direction[i] = _unit(tail - heads[i], 0.0)

    connect = np.zeros(n, dtype=bool)
    for i, j in enumerate(joints):
        connect[i] = j.parent >= 0 and tail_child[j.parent] == i and not j.has_position
    return heads * scale, tails * scale, connect


def build_armature(collection: bpy.types.Collection, skeleton: Skeleton, name: str, *, scale: float = 1.0,
                   view_layer: bpy.types.ViewLayer) -> bpy.types.Object:
    """Create an armature object with one bone per joint, linked to ``collection``.

    Args:
        collection: where the object is linked; must be in ``view_layer`` (edit mode needs that).
        skeleton: the hierarchy.
        name: object and armature name (Blender may add a ``.001`` suffix).
        scale: scene units per file unit.
        view_layer: view layer used to enter edit mode; the new object is left active in it.

    Returns:
        The armature object, in object mode. Bone names are :func:`bone_names` of the skeleton.
        On failure everything created here is removed again.
    """
    heads, tails, connect = bone_segments(skeleton, scale)
    names = bone_names(skeleton)
    parents = [j.parent for j in skeleton.joints]
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    previous_active = view_layer.objects.active
    try:
        collection.objects.link(obj)
        view_layer.objects.active = obj
        # Bones can only be made in edit mode, and mode_set reads the context: point it at this
        # object and view layer instead of whatever the window shows.
        with bpy.context.temp_override(view_layer=view_layer, active_object=obj, object=obj,
                                       selected_objects=[obj], selected_editable_objects=[obj]):
            bpy.ops.object.mode_set(mode='EDIT', toggle=False)
            try:
                _add_bones(arm, names, parents, heads, tails, connect)
            finally:
                # Leaving edit mode writes the edit bones into arm.bones; EditBone references die here,
                # which is why only names cross this line.
                bpy.ops.object.mode_set(mode='OBJECT', toggle=False)
        missing = [n for n in names if n not in arm.bones]
        if missing:
            raise RuntimeError(f"Blender renamed or dropped bones: {missing[:5]}")
    except BaseException:
        view_layer.objects.active = previous_active
        bpy.data.objects.remove(obj)
        bpy.data.armatures.remove(arm)
        raise
    return obj


def _add_bones(arm: bpy.types.Armature, names, parents, heads: np.ndarray, tails: np.ndarray,
               connect: np.ndarray) -> None:
    """Edit-mode part of :func:`build_armature`."""
    edit_bones = arm.edit_bones
    for name, head, tail in zip(names, heads, tails, strict=True):
        bone = edit_bones.new(name)
        bone.head = head
        bone.tail = tail
        bone.roll = 0.0
    for name, parent, link in zip(names, parents, connect, strict=True):
        if parent >= 0:
            bone = edit_bones[name]
            bone.parent = edit_bones[names[parent]]
            bone.use_connect = bool(link)


def rest_rotations(armature: bpy.types.Armature, names) -> np.ndarray:
    """Armature-space rest rotations ``(J, 3, 3)`` of the named bones (``Bone.matrix_local``)."""
    bones = armature.bones
    return np.array([[list(row)[:3] for row in bones[n].matrix_local[:3]] for n in names], dtype=np.float64)
