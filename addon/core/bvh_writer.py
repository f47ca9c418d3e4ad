# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH (Biovision Hierarchy) writing, numpy only: :func:`format_bvh` (reading: :mod:`addon.core.bvh`)."""

from __future__ import annotations

import numpy as np

from .skeleton import Motion, Skeleton

__all__ = ["format_bvh"]


def _number(x: float, precision: int | None) -> str:
    if precision is None:
        return repr(float(x))
    return f"{x:.{precision}f}"


def format_bvh(skeleton: Skeleton, motion: Motion, *, precision: int | None = None) -> str:
    """Write a skeleton and motion as BVH text.

    Joints are written depth first from each root (children in index order); the motion
    columns are permuted to match when the skeleton is not already in that order.

    Args:
        skeleton: the hierarchy (parents before children).
        motion: ``(F, C)`` values matching ``skeleton.channel_count``.
        precision: decimals for offsets and motion values; ``None`` (default) writes the
            shortest text that reads back to the identical float (``repr``), so
            ``parse_bvh(format_bvh(s, m))`` reproduces the values exactly. The frame time is
            always written exactly.

    Returns:
        The BVH text, LF line endings, ending with a newline.

    Raises:
        ValueError: mismatched shapes, or a joint listed before its parent.
    """
    values = np.asarray(motion.values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != skeleton.channel_count:
        raise ValueError(f"motion values have shape {values.shape}, expected (F, {skeleton.channel_count})")
    children: list[list[int]] = [[] for _ in skeleton.joints]
    for i, j in enumerate(skeleton.joints):
        if j.parent >= i:
            raise ValueError(f"joint {j.name!r} (index {i}) comes before its parent {j.parent}")
        if j.parent >= 0:
            children[j.parent].append(i)
    out: list[str] = ["HIERARCHY"]
    order: list[int] = []

    def vec(v: np.ndarray) -> str:
        return " ".join(_number(x, precision) for x in np.asarray(v, dtype=np.float64))

    def write(i: int, depth: int) -> None:
        j = skeleton.joints[i]
        pad = "\t" * depth
        order.append(i)
        out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET {vec(j.offset)}")
        out.append(f"{pad}\tCHANNELS {len(j.channels)}" + "".join(" " + c for c in j.channels))
        for c in children[i]:
            write(c, depth + 1)
        for site in ([] if j.end_site is None else [j.end_site]) + list(j.more_end_sites):
            out.extend([f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET {vec(site)}", pad + "\t}"])
        out.append(pad + "}")

    for i, j in enumerate(skeleton.joints):
        if j.parent < 0:
            write(i, 0)
    columns = [skeleton.channel_start(i) + k for i in order for k in range(len(skeleton.joints[i].channels))]
    if columns != list(range(values.shape[1])):
        values = values[:, columns]
    out += ["MOTION", f"Frames: {len(values)}", f"Frame Time: {float(motion.frame_time)!r}"]
    if precision is None:
        out += [" ".join(map(repr, row)) for row in values.tolist()]
    else:
        fmt = f"%.{int(precision)}f"
        out += [" ".join([fmt % x for x in row]) for row in values.tolist()]
    return "\n".join(out) + "\n"
