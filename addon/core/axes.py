# SPDX-License-Identifier: GPL-3.0-or-later
"""Which way a BVH figure stands in its file: the axis that points up and the one it faces (numpy only).

A BVH file has no up axis in it: most files are Y-up, but Z-up exports (DeepMotion, video-to-BVH tools) import
lying down and camera-space files (Y down) upside down. :func:`detect_axes` reads it from the figure itself:

* **up**: from the feet to the head. The hierarchy branches (below the root, or the first joint with more than
  one child) into the upper body (the largest subtree: spine, head, arms) and the legs; over the motion, the tips
  of the upper body's branches lie above those of the legs. The file axis nearest that direction is up, when it is
  clearly one axis (DETECT_CLEAR of the direction) and the figure is not lying (the offset is at least DETECT_TALL of
  the skeleton's size).
* **facing**: the toes point forward (the last segment of each leg, across the up axis); where they do not say it,
  the sides of the names do (the figure's left is ``up x facing`` in a right-handed file). Toes and names that
  disagree mean a left-handed (mirrored) file (or names seen from the viewer's side): it stands up right, facing
  the way its toes point (``AxesGuess.mirrored`` says so; the report does not, as a viewer's-side naming looks
  the same).

The import turns the file's axes into Blender's with ``axis_conversion(from_forward, from_up)`` (Blender's importer
defaults, ``-Z`` and ``Y``, for a Y-up file: its import does not change), so that the figure faces Blender's front
view (-Y) as a Y-up file facing +Z does with those defaults.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .naming import split_name
from .skeleton import Skeleton, absolute_positions, tree_diameter, world_transforms

__all__ = ["AxesGuess", "detect_axes", "DEFAULT_FORWARD", "DEFAULT_UP"]

#: Blender's importer's axes (a Y-up file facing +Z ends up facing Blender's -Y, the front view)
DEFAULT_FORWARD, DEFAULT_UP = "-Z", "Y"
#: the up direction is one file axis when that axis holds at least this share of it
DETECT_CLEAR = 0.8
#: ... and the head stands at least this share of the skeleton's size above the feet
DETECT_TALL = 0.2
#: frames of the motion sampled (evenly) for the detection
SAMPLE_FRAMES = 64

_AXES = np.eye(3)
_NAMES = "XYZ"


class AxesGuess(NamedTuple):
    """What :func:`detect_axes` found, in the file's axes (``"X"``, ``"-Y"``, ...)."""

    up: str | None  # the file axis pointing up (None: could not tell)
    facing: str | None  # the file axis the figure faces (None: could not tell)
    forward: str  # the import's ``axis_forward`` (``from_forward`` of ``axis_conversion``)
    from_up: str  # the import's ``axis_up``
    mirrored: bool  # the toes and the names' sides disagree: a left-handed file
    why: str  # one line for the import report


def _axis(v: np.ndarray) -> tuple[str, float]:
    """The signed file axis nearest ``v`` and the share of ``v`` along it."""
    k = int(np.argmax(np.abs(v)))
    norm = float(np.linalg.norm(v))
    return ("-" if v[k] < 0 else "") + _NAMES[k], (abs(float(v[k])) / norm if norm > 0 else 0.0)


def _vector(axis: str) -> np.ndarray:
    return (-1.0 if axis.startswith("-") else 1.0) * _AXES[_NAMES.index(axis[-1])]


def _name(v: np.ndarray) -> str:
    return _axis(v)[0]


def _subtrees(skeleton: Skeleton) -> tuple[int, list[int]] | None:
    """``(upper body, [legs])``: the children of the first joint below the root that branches."""
    kids: list[list[int]] = [[] for _ in skeleton.joints]
    for i, j in enumerate(skeleton.joints):
        if j.parent >= 0:
            kids[j.parent].append(i)
    size = [1] * len(kids)
    for i in reversed(range(len(kids))):  # (parents before children)
        if skeleton.joints[i].parent >= 0:
            size[skeleton.joints[i].parent] += size[i]
    at = 0
    while len(kids[at]) == 1:
        at = kids[at][0]
    branches = [c for c in kids[at] if size[c] >= 2]
    if len(branches) < 2:
        return None
    upper = max(branches, key=lambda c: size[c])
    return upper, [c for c in branches if c != upper]


def _members(skeleton: Skeleton, top: int) -> list[int]:
    out = [top]
    for i in range(top + 1, len(skeleton.joints)):
        if skeleton.joints[i].parent in out:
            out.append(i)
    return out


def detect_axes(skeleton: Skeleton, values: np.ndarray, positions: str = "REPLACE") -> AxesGuess:
    """The file's up axis and the way the figure faces, from the hierarchy and the motion ``values`` ``(F, C)`` as
    the file has them, its position channels read by ``positions`` (:data:`~.skeleton.POSITION_CONVENTIONS`)."""
    values = np.asarray(values, dtype=np.float64)
    default = AxesGuess(None, None, DEFAULT_FORWARD, DEFAULT_UP, False, "")
    split = _subtrees(skeleton)
    if split is None or not len(values):
        return default._replace(why="the hierarchy has no legs and upper body to tell up by: Y up, as the options")
    upper, legs = split
    rows = absolute_positions(skeleton, values[np.unique(np.linspace(0, len(values) - 1, min(SAMPLE_FRAMES, len(
        values))).astype(int))], positions)
    world = world_transforms(skeleton, rows)  # (S, J, 4, 4)
    tips = world[:, :, :3, 3].copy()  # a leaf's tip: its End Site, else the joint
    for i, j in enumerate(skeleton.joints):
        if j.end_site is not None:
            tips[:, i] = world[:, i, :3, :3] @ j.end_site + world[:, i, :3, 3]
    parents = {j.parent for j in skeleton.joints}
    leaves = [i for i in range(len(skeleton.joints)) if i not in parents]
    upper_leaves = [i for i in _members(skeleton, upper) if i in leaves]
    leg_members = [_members(skeleton, leg) for leg in legs]
    leg_leaves = [i for m in leg_members for i in m if i in leaves]
    rise = (tips[:, upper_leaves].mean(axis=1) - tips[:, leg_leaves].mean(axis=1)).mean(axis=0)
    up, share = _axis(rise)
    size = tree_diameter(skeleton) or 1.0
    if share < DETECT_CLEAR or np.linalg.norm(rise) < DETECT_TALL * size:
        return default._replace(why=f"the head is not clearly above the feet along one axis (nearest {up}, "
                                    f"{share:.0%} of the way): Y up, as the options")
    u = _vector(up)
    flat = np.eye(3) - np.outer(u, u)
    # the toes: each leg's last segment (from the joint above its tip's joint to the tip), across the up axis
    toes = np.zeros(3)
    for m in leg_members:
        tip = max((i for i in m if i in leaves), key=lambda i: len(skeleton.path_to_root(i)))
        base = skeleton.joints[tip].parent if skeleton.joints[tip].parent in m else tip
        toes += flat @ (tips[:, tip] - world[:, base, :3, 3]).mean(axis=0)
    by_toes = _name(toes) if np.linalg.norm(toes) > 0.02 * size else None
    # the names' sides: the figure's left is up x facing (right-handed), so facing = left x up
    sides = {"L": [], "R": []}
    for m in leg_members:
        side = split_name(skeleton.joints[m[0]].name)[0] or next(
            (s for s in (split_name(skeleton.joints[i].name)[0] for i in m) if s), "")
        if side:
            sides[side] += [i for i in m if i in leaves]
    by_names = None
    if sides["L"] and sides["R"]:
        left = flat @ (tips[:, sides["L"]].mean(axis=1) - tips[:, sides["R"]].mean(axis=1)).mean(axis=0)
        if np.linalg.norm(left) > 0.02 * size:
            by_names = _name(np.cross(left, u))
    facing = by_toes or by_names
    mirrored = by_toes is not None and by_names is not None and by_toes != by_names
    how = "its toes" if by_toes else ("the sides of its names" if by_names else "")
    what = f"up {up}" + (f", facing {facing} ({how})" if facing else "")
    if up == DEFAULT_UP:
        return AxesGuess(up, facing, DEFAULT_FORWARD, DEFAULT_UP, mirrored, f"{what}: Blender's default axes")
    if facing is None or _vector(facing) @ u != 0.0:
        forward = _name(_turn(u) @ _vector(DEFAULT_FORWARD))
    else:
        forward = _name(-_vector(facing))
    return AxesGuess(up, facing, forward, up, mirrored, f"{what}: stood up (Forward {forward}, Up {up})")


def _turn(u: np.ndarray) -> np.ndarray:
    """The shortest rotation taking +Y to the unit axis ``u`` (about X where ``u`` is -Y)."""
    y = _AXES[1]
    c = float(y @ u)
    if c < -0.5:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(y, u)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + kx + kx @ kx / (1.0 + c)
