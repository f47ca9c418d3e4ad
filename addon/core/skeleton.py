# SPDX-License-Identifier: GPL-3.0-or-later
"""Skeleton and motion data types and forward kinematics, vectorised over frames (numpy only).

A :class:`Skeleton` is the HIERARCHY of a BVH file: joints in file order (parents before
children), each with its rest OFFSET, its channels and an optional End Site. A
:class:`Motion` is the MOTION block: one row of channel values per frame, rotations in
degrees as in the file, positions in file units.

Local transform of joint ``j`` at a frame: ``T(t_j) @ R_j`` where ``t_j`` is the OFFSET, with
each component that has a position channel replaced by that channel's value (BVH position
channels are absolute, as Blender's importer reads them), and ``R_j`` is the product of the
rotation channels in the order they are listed. World transforms compose parent to child.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .transforms import axis_rotation

__all__ = ["CHANNEL_NAMES", "Joint", "Skeleton", "Motion", "local_transforms", "world_transforms",
           "joint_positions", "end_positions", "tree_diameter", "guess_unit", "UNITS",
           "DIAMETER_PER_STATURE", "POSITION_CONVENTIONS", "detect_position_convention", "absolute_positions",
           "file_positions"]

#: Canonical channel names (the parser maps any capitalisation onto these).
CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


class Joint(NamedTuple):
    """One ROOT or JOINT entry.

    Attributes:
        name: joint name as in the file (may contain spaces or colons).
        parent: index of the parent joint, -1 for a root.
        offset: ``(3,)`` rest OFFSET in file units.
        channels: canonical channel names in file order, e.g. ``("Zrotation", "Xrotation", "Yrotation")``.
        end_site: ``(3,)`` End Site OFFSET, or None when the joint has no End Site; of several (pose-estimation
            writers put a few under a wrist or the head), the one along the joint (its bone's tail).
        more_end_sites: the joint's other End Sites' OFFSETs, in file order.
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    end_site: np.ndarray | None = None
    more_end_sites: tuple[np.ndarray, ...] = ()

    @property
    def rotation_order(self) -> str:
        """Axis letters of the rotation channels in file order, e.g. ``"ZXY"`` (may be shorter than 3)."""
        return "".join(c[0] for c in self.channels if c.endswith("rotation"))

    @property
    def has_position(self) -> bool:
        """True when the joint has at least one position channel."""
        return any(c.endswith("position") for c in self.channels)


@dataclass(frozen=True)
class Skeleton:
    """A joint hierarchy; joints are stored parents-first.

    Attributes:
        joints: the joints in file order.
    """

    joints: tuple[Joint, ...]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)
    _channel_start: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {j.name: i for i, j in enumerate(self.joints)})
        starts, n = [], 0
        for j in self.joints:
            starts.append(n)
            n += len(j.channels)
        object.__setattr__(self, "_channel_start", tuple(starts))

    @property
    def names(self) -> tuple[str, ...]:
        """Joint names in order."""
        return tuple(j.name for j in self.joints)

    @property
    def parents(self) -> np.ndarray:
        """``(J,)`` parent indices (-1 for roots)."""
        return np.array([j.parent for j in self.joints], dtype=np.int64)

    @property
    def offsets(self) -> np.ndarray:
        """``(J, 3)`` rest offsets in file units."""
        return np.array([j.offset for j in self.joints], dtype=np.float64).reshape(-1, 3)

    @property
    def channel_count(self) -> int:
        """Total number of channels (the length of one MOTION row)."""
        return sum(len(j.channels) for j in self.joints)

    def __len__(self) -> int:
        return len(self.joints)

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (exact match); raises KeyError."""
        return self._index[name]

    def children(self, i: int) -> list[int]:
        """Indices of the direct children of joint ``i``."""
        return [k for k, j in enumerate(self.joints) if j.parent == i]

    def channel_start(self, i: int) -> int:
        """Column of joint ``i``'s first channel in a MOTION row."""
        return self._channel_start[i]

    def channel_column(self, i: int, channel: str) -> int | None:
        """Column of channel ``channel`` (canonical name) of joint ``i``, or None."""
        j = self.joints[i]
        if channel not in j.channels:
            return None
        return self._channel_start[i] + j.channels.index(channel)

    def path_to_root(self, i: int) -> list[int]:
        """Joint indices from ``i`` up to its root, ``i`` first."""
        out = []
        while i >= 0:
            out.append(i)
            i = self.joints[i].parent
        return out


@dataclass(frozen=True)
class Motion:
    """Channel values per frame.

    Attributes:
        frame_time: seconds per frame (> 0).
        values: ``(F, C)`` float64, rotations in degrees, positions in file units.
    """

    frame_time: float
    values: np.ndarray

    @property
    def frame_count(self) -> int:
        """Number of frames F."""
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second (1 / frame_time)."""
        return 1.0 / self.frame_time


def local_translations(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Per-frame local translations ``(F, J, 3)``: OFFSET with position channels substituted."""
    values = np.asarray(values, dtype=np.float64)
    f = values.shape[0]
    out = np.broadcast_to(skeleton.offsets, (f, len(skeleton), 3)).copy()
    for i in range(len(skeleton.joints)):
        for axis in range(3):
            col = skeleton.channel_column(i, CHANNEL_NAMES[axis])
            if col is not None:
                out[:, i, axis] = values[:, col]
    return out


#: How the position channels of a file are read: ``REPLACE`` (the value is the joint's local translation, replacing
#: its OFFSET: most files, and Blender's importer), ``ADD`` (the value is a displacement from the OFFSET: MakeHuman's
#: own export), ``IGNORE`` (the joints below the root stay at their OFFSET; the root's values replace its OFFSET).
POSITION_CONVENTIONS = ("REPLACE", "ADD", "IGNORE")


def _positional(skeleton: Skeleton, below_root: bool) -> list[tuple[int, list[int], list[int]]]:
    """``[(joint, axes, columns)]`` of the joints with position channels (only those below a root: ``below_root``)."""
    out = []
    for i, j in enumerate(skeleton.joints):
        if below_root and j.parent < 0:
            continue
        axes = [a for a in range(3) if skeleton.channel_column(i, CHANNEL_NAMES[a]) is not None]
        if axes:
            out.append((i, axes, [skeleton.channel_column(i, CHANNEL_NAMES[a]) for a in axes]))
    return out


def detect_position_convention(skeleton: Skeleton, values: np.ndarray) -> tuple[str, str]:
    """Which :data:`POSITION_CONVENTIONS` the file's position channels follow, from the data: ``(convention, why)``.

    Only the joints below the root decide (a root's values wander with the figure whatever they mean): over all
    frames, how far their values lie from their OFFSETs against how far from zero. Values that sit on the OFFSET
    (Mixamo-style files) or move away from it (bones that stretch) are translations: ``REPLACE``. Values near zero
    under OFFSETs that are not (MakeHuman's export) are displacements: ``ADD``, when zero is less than half as far
    as the OFFSETs. No position channel below the root: ``REPLACE``, the root's values as every importer reads them.
    """
    joints = _positional(skeleton, below_root=True)
    if not joints:
        return "REPLACE", "no joint below the root has position channels"
    values = np.asarray(values, dtype=np.float64)
    to_offset = to_zero = 0.0
    for i, axes, cols in joints:
        v = values[:, cols]
        to_offset += float(np.linalg.norm(v - skeleton.joints[i].offset[axes], axis=1).mean())
        to_zero += float(np.linalg.norm(v, axis=1).mean())
    n = len(joints)
    if to_zero < 0.5 * to_offset:
        return "ADD", (f"the position channels of {n} joints below the root hold displacements from the OFFSET "
                       f"(mean {to_zero / n:.3g} file units from zero, {to_offset / n:.3g} from the OFFSET)")
    return "REPLACE", (f"the position channels of {n} joints below the root hold the joints' translations "
                       f"(mean {to_offset / n:.3g} file units from the OFFSET)")


def absolute_positions(skeleton: Skeleton, values: np.ndarray, convention: str) -> np.ndarray:
    """``values`` with every position channel holding the joint's local translation (``REPLACE``'s reading), the
    form the rest of the add-on reads (``values`` itself for ``REPLACE``; a copy otherwise)."""
    if convention not in POSITION_CONVENTIONS:
        raise ValueError(f"convention must be one of {POSITION_CONVENTIONS}, got {convention!r}")
    if convention == "REPLACE":
        return values
    out = np.array(values, dtype=np.float64)
    for i, axes, cols in _positional(skeleton, below_root=convention == "IGNORE"):
        offset = skeleton.joints[i].offset[axes]
        out[:, cols] = offset if convention == "IGNORE" else out[:, cols] + offset
    return out


def file_positions(skeleton: Skeleton, joint: int, translation: np.ndarray, convention: str) -> np.ndarray:
    """The inverse of :func:`absolute_positions` for one joint: its local translations ``(F, 3)`` as the file's
    position channels hold them ``(F, 3)`` (NaN where ``IGNORE`` keeps no reading of the file)."""
    translation = np.asarray(translation, dtype=np.float64)
    if convention == "REPLACE" or (convention == "IGNORE" and skeleton.joints[joint].parent < 0):
        return translation
    if convention == "ADD":
        return translation - skeleton.joints[joint].offset
    return np.full(translation.shape, np.nan)


def local_rotations(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Per-frame local rotation matrices ``(F, J, 3, 3)`` from the rotation channels (degrees)."""
    values = np.asarray(values, dtype=np.float64)
    f = values.shape[0]
    out = np.broadcast_to(np.eye(3), (f, len(skeleton), 3, 3)).copy()
    for i, j in enumerate(skeleton.joints):
        start = skeleton.channel_start(i)
        r = None
        for n, ch in enumerate(j.channels):
            if ch.endswith("rotation"):
                m = axis_rotation(ch[0], np.radians(values[:, start + n]))
                r = m if r is None else r @ m
        if r is not None:
            out[:, i] = r
    return out


def local_transforms(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Per-frame local 4x4 transforms ``(F, J, 4, 4)`` (``T(t) @ R``), file units.

    Args:
        skeleton: the hierarchy.
        values: ``(F, C)`` MOTION rows.
    """
    values = np.asarray(values, dtype=np.float64)
    f = values.shape[0]
    out = np.zeros((f, len(skeleton), 4, 4))
    out[..., :3, :3] = local_rotations(skeleton, values)
    out[..., :3, 3] = local_translations(skeleton, values)
    out[..., 3, 3] = 1.0
    return out


def world_transforms(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Per-frame joint-to-world 4x4 transforms ``(F, J, 4, 4)`` in file units (BVH space).

    Args:
        skeleton: the hierarchy (parents before children).
        values: ``(F, C)`` MOTION rows; pass ``np.zeros((1, C))`` for the all-zero pose.
    """
    local = local_transforms(skeleton, values)
    out = np.empty_like(local)
    for i, j in enumerate(skeleton.joints):
        out[:, i] = local[:, i] if j.parent < 0 else out[:, j.parent] @ local[:, i]
    return out


def joint_positions(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """World positions ``(F, J, 3)`` of every joint (the bone heads), file units."""
    return world_transforms(skeleton, values)[..., :3, 3]


def end_positions(skeleton: Skeleton, world: np.ndarray) -> dict[int, np.ndarray]:
    """World positions of the End Sites, ``{joint index: (F, 3)}``, from ``world_transforms`` output."""
    out = {}
    for i, j in enumerate(skeleton.joints):
        if j.end_site is not None:
            out[i] = world[:, i, :3, :3] @ np.asarray(j.end_site, dtype=np.float64) + world[:, i, :3, 3]
    return out


def tree_diameter(skeleton: Skeleton) -> float:
    """Longest path, along the bones, between two points of the skeleton (file units).

    For a human this is about the stature (head to foot, or hand to hand across the arm
    span) and it does not depend on the pose, so it is a sound basis for guessing units
    even when the zero-rotation pose is degenerate. End Sites count as points.
    """
    n = len(skeleton)
    lengths = [float(np.linalg.norm(j.offset)) for j in skeleton.joints]
    children: list[list[int]] = [[] for _ in range(n)]
    for i, j in enumerate(skeleton.joints):
        if j.parent >= 0:
            children[j.parent].append(i)
    best = 0.0
    down = [0.0] * n  # longest downward path from joint i to a leaf or End Site
    for i in range(n - 1, -1, -1):
        branches = [down[c] + lengths[c] for c in children[i]]
        end = skeleton.joints[i].end_site
        if end is not None:
            branches.append(float(np.linalg.norm(end)))
        branches.sort(reverse=True)
        down[i] = branches[0] if branches else 0.0
        best = max(best, sum(branches[:2]))
    return best


#: Typical ratio of a human skeleton's :func:`tree_diameter` to its stature (hand to opposite foot).
DIAMETER_PER_STATURE = 1.4

#: Units a BVH file may use, as (name, metres per file unit).
UNITS = (("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254), ("CMU", 0.0254 / 0.45), ("dm", 0.1))


def guess_unit(skeleton: Skeleton, stature_m: float = 1.7) -> tuple[str, float]:
    """Guess the file unit from the skeleton's size.

    Args:
        skeleton: the hierarchy.
        stature_m: expected size of the figure in metres.

    Returns:
        ``(unit name, metres per file unit)``: the unit from :data:`UNITS` that brings the tree
        diameter closest (in log scale) to ``DIAMETER_PER_STATURE * stature_m``.

    The tree diameter of a full human skeleton is the path from one hand (or the head) down
    to the opposite foot, about 1.4 statures: the real files in ``shared/bvh`` measure 1.97 m
    to 2.61 m once converted with their known units. Comparing with the stature itself would
    put inch files (2.6 m) almost halfway between inches and centimetres (1.03 m).
    """
    d = tree_diameter(skeleton)
    if not np.isfinite(d) or d <= 0.0:
        return "m", 1.0
    expected = DIAMETER_PER_STATURE * stature_m
    return min(UNITS, key=lambda u: abs(np.log(d * u[1] / expected)))


#: Frame rates of cameras, mocap systems and video that a BVH frame time may be a rounded form of.
STANDARD_FRAME_RATES = frozenset((8, 10, 12, 15, 16, 20, 24, 25, 30, 40, 48, 50, 60, 72, 75, 90, 96, 100, 120, 125,
                                  144, 150, 180, 200, 240, 250, 300, 360, 400, 480, 500, 600, 960, 1000))
#: Rates that also come as ``N / 1.001`` (NTSC: 23.976, 29.97, 59.94, 119.88 ...).
NTSC_FRAME_RATES = frozenset((24, 30, 48, 60, 120, 240))


def scene_frame_rate(frame_time: float) -> tuple[int, float]:
    """The scene rate ``(fps, fps_base)`` for a BVH ``Frame Time``, snapped to what the file means.

    Files write the frame time rounded (``0.008333`` for 1/120 s), so ``1 / frame_time`` is a
    little off (120.005). When a standard rate (:data:`STANDARD_FRAME_RATES`) or its NTSC variant
    ``N / 1.001`` has a frame time that rounds to the written one (to its last written digit), that
    rate is used:
    0.008333 -> 120, 0.004167 -> 240, 0.0333333 -> 30, 0.008342 -> 120 / 1.001 (119.88).
    Otherwise the exact ``1 / frame_time`` is kept as ``fps / fps_base``.

    Args:
        frame_time: seconds per frame, > 0, as parsed from the file.

    Returns:
        ``(fps, fps_base)`` with ``fps / fps_base`` the frame rate (Blender's two scene settings).
    """
    from decimal import Decimal

    exponent = Decimal(repr(float(frame_time))).as_tuple().exponent
    half_unit = 0.5 * 10.0 ** int(exponent) * (1.0 + 1e-9)  # half of the last written digit
    rate = 1.0 / frame_time
    for base, rates in ((1.0, STANDARD_FRAME_RATES), (1.001, NTSC_FRAME_RATES)):
        whole = round(rate * base)
        if whole in rates and abs(base / whole - frame_time) <= half_unit:
            return whole, base
    fps = max(1, round(rate))
    return fps, fps / rate
