# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH export helpers, numpy only: the source file's layout, edited-channel merging, row text.

An export of a clip our importer made keeps the source file's text wherever the motion was not
edited: the HIERARCHY block verbatim (names with their padding, joint order, OFFSETs, CHANNELS,
End Sites, line endings), the ``Frame Time:`` line verbatim, and every MOTION row of a frame on
which nothing changed verbatim too. A row with edited channels keeps the source's tokens for the
other channels and gets ``repr`` of the new float64 values (the shortest text that parses back to
the same double) for the edited ones. Parsing the export therefore gives the source's own float64
values, bit for bit, on every untouched channel.

Edited rotations are given as matrices and converted to each joint's own Euler order, continuous
with the frame before (no 360 degree jumps, and the same of the two Euler solutions as the motion
around them); see :func:`merge_rotation_channels`.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from .transforms import anchored_euler, make_euler_continuous, matrix_to_euler, rotation_angle

__all__ = ["SourceLayout", "split_source", "merge_rotation_channels", "rotations_differ", "positions_differ",
           "format_rows", "assemble_bvh", "frames_line", "ROTATION_TOLERANCE", "POSITION_TOLERANCE"]

#: A joint's rotation on a frame counts as untouched when the keys give it within this angle (radians)
#: of the rotation the import keyed: float32 keys (and a bake's conversion of untouched Euler keys to
#: quaternions) round a rotation by ~1e-7 rad, a real edit moves it far more.
ROTATION_TOLERANCE = 5e-6

#: Relative tolerance of the same test for positions (float32 rounding is ~6e-8 relative).
POSITION_TOLERANCE = 1e-6

_MOTION = re.compile(r"^[ \t]*MOTION\b", re.IGNORECASE | re.MULTILINE)
_FRAMES_NUMBER = re.compile(r"(frames\s*:\s*)(\S+)", re.IGNORECASE)


class SourceLayout(NamedTuple):
    """The parts of a source BVH text that an export copies.

    Attributes:
        hierarchy: the text from the start up to (not including) the MOTION line, verbatim.
        newline: line ending used for the MOTION block (the one ending the ``Frame Time:`` line).
        motion_line: the MOTION line without its line ending.
        frames_line: the ``Frames:`` line without its line ending.
        frame_time_line: the ``Frame Time:`` line without its line ending.
        rows: the MOTION data lines (non-blank), without line endings, one per frame.
    """

    hierarchy: str
    newline: str
    motion_line: str
    frames_line: str
    frame_time_line: str
    rows: list[str]


_LINE = re.compile(r"([^\r\n]*)(\r\n|\n|\r|$)")


def _lines_with_endings(text: str, pos: int = 0) -> Iterator[tuple[str, str, int]]:
    """``(line, ending, end)`` from ``pos`` on, splitting on LF, CRLF and lone CR as the parser does (``end``: where
    the next line starts)."""
    for m in _LINE.finditer(text, pos):
        if m.start() == len(text) and not m.group(0):
            break
        yield m.group(1), m.group(2), m.end()


def split_source(text: str, *, rows: bool = True) -> SourceLayout | None:
    """Split a BVH text (already parsed successfully) into the parts an export copies.

    Args:
        text: the whole source text (a leading BOM is dropped).
        rows: split the MOTION rows too (``False``: the header only, ``rows`` empty; what an import records).

    Returns:
        The :class:`SourceLayout`, or None when the text is laid out in a way this does not
        follow (e.g. ``} MOTION`` on one line); the caller then writes everything itself.
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    m = _MOTION.search(text)
    if m is None:
        return None
    hierarchy = text[:m.start()]
    head: list[tuple[str, str]] = []
    end = m.start()
    for line, ending, next_line in _lines_with_endings(text, m.start()):  # MOTION, Frames:, Frame Time:
        end = next_line
        if line.strip() or not head:
            head.append((line, ending))
        if len(head) == 3:
            break
    if len(head) < 3 or head[0][0].strip().upper() != "MOTION":
        return None
    if not head[1][0].strip().lower().startswith("frames") or not head[2][0].strip().lower().startswith("frame"):
        return None
    newline = head[2][1] or "\n"
    data = [line for line, _e, _end in _lines_with_endings(text, end) if line.strip()] if rows else []
    return SourceLayout(hierarchy, newline, head[0][0], head[1][0], head[2][0], data)


def frames_line(template: str, count: int) -> str:
    """The ``Frames:`` line ``template`` with its number replaced by ``count`` (spacing kept)."""
    new, n = _FRAMES_NUMBER.subn(lambda m: m.group(1) + str(int(count)), template, count=1)
    return new if n else f"Frames: {int(count)}"


def rotations_differ(reference: np.ndarray, current: np.ndarray, *,
                     tolerance: float = ROTATION_TOLERANCE) -> np.ndarray:
    """Frames on which two stacks of rotations differ by more than ``tolerance`` radians.

    Args:
        reference: ``(F, 3, 3)`` rotations as the import keyed them.
        current: ``(F, 3, 3)`` rotations the keys give now (any rotation mode).

    Returns:
        ``(F,)`` bool.
    """
    return rotation_angle(np.asarray(reference, dtype=np.float64), np.asarray(current, dtype=np.float64)) > tolerance


def positions_differ(reference: np.ndarray, current: np.ndarray, size: float, *,
                     tolerance: float = POSITION_TOLERANCE) -> np.ndarray:
    """Frames on which two stacks of positions differ by more than float32 rounding.

    Args:
        reference: ``(F, k)`` values as the import keyed them.
        current: ``(F, k)`` values now.
        size: a length of the skeleton's size, in the same units: differences below
            ``tolerance * (size + |reference|)`` count as rounding.

    Returns:
        ``(F,)`` bool.
    """
    reference = np.asarray(reference, dtype=np.float64)
    diff = np.abs(np.asarray(current, dtype=np.float64) - reference)
    return (diff > tolerance * (abs(size) + np.abs(reference))).any(axis=-1)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the runs of True in a 1-D bool array."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def merge_rotation_channels(source_deg: np.ndarray, order: str, rotations: np.ndarray,
                            edited: np.ndarray) -> np.ndarray:
    """A joint's rotation channel values: the source's where untouched, the rotations' elsewhere.

    Each run of edited frames is converted to Euler angles in the joint's own order and made
    continuous starting from the frame before the run (for a run at the start of the clip, from
    the source's own values on that frame), so neither a 2 pi jump nor a switch to the other Euler
    solution ``(a + pi, pi - b, c + pi)`` appears inside the run or where it begins; where that path
    ends on another solution than the frame after the run, each frame takes the triple nearest the
    source's own values instead, if that jumps less (:func:`~.transforms.anchored_euler`).

    Joints with fewer than three rotation channels get the missing axes appended for the
    conversion; the written channels then hold the rotation only when it has no component about
    the missing axes (as the BVH cannot say more).

    Args:
        source_deg: ``(F, n)`` source rotation channel values in degrees, columns in ``order``.
        order: rotation channel letters in file order (``"ZXY"``: ``R = Rz @ Rx @ Ry``).
        rotations: ``(F, 3, 3)`` local rotations now.
        edited: ``(F,)`` bool, the frames to take from ``rotations``.

    Returns:
        ``(F, n)`` degrees, float64; untouched frames are the source's values, unchanged.
    """
    source_deg = np.asarray(source_deg, dtype=np.float64)
    out = source_deg.copy()
    if not np.any(edited):
        return out
    n = len(order)
    full = order.upper() + "".join(a for a in "XYZ" if a not in order.upper())
    rotations = np.asarray(rotations, dtype=np.float64)
    for a, b in _runs(np.asarray(edited, dtype=bool)):
        angles = matrix_to_euler(rotations[a:b], full)  # (k, 3) radians in ``full`` order
        anchor_deg = out[a - 1] if a > 0 else source_deg[a]
        anchor = np.zeros(3)
        anchor[:n] = np.radians(anchor_deg)
        if n < 3:  # the anchor's missing axes are zero; continue from the actual first angles there
            anchor[n:] = angles[0, n:]
        if n == 3:  # (continuous from the frame before, or as near the source's values as the frame after is)
            cont = anchored_euler(angles, anchor, np.radians(source_deg[a:b]),
                                  np.radians(source_deg[b]) if b < len(out) else None)
        else:
            cont = make_euler_continuous(angles, previous=anchor)
        out[a:b] = np.degrees(cont[:, :n])
    return out


def format_rows(values: np.ndarray, edited: np.ndarray, source_rows: list[str] | None) -> list[str]:
    """MOTION row texts.

    Args:
        values: ``(F, C)`` float64 channel values to write where ``edited``.
        edited: ``(F, C)`` bool.
        source_rows: the source's row texts for the same frames, or None to write every value
            with ``repr`` (the shortest text that reads back to the identical double).

    Returns:
        F strings without line endings: a row with nothing edited is the source row verbatim; in an
        edited row the untouched tokens are the source's own.
    """
    values = np.asarray(values, dtype=np.float64)
    if source_rows is None:
        return [" ".join(map(repr, row)) for row in values.tolist()]
    if len(source_rows) != len(values):
        raise ValueError(f"{len(source_rows)} source rows for {len(values)} frames")
    out = list(source_rows)
    edited = np.asarray(edited, dtype=bool)
    columns: dict[bytes, list[int]] = {}  # edited columns per mask pattern (most rows share one)
    for f in np.flatnonzero(edited.any(axis=1)).tolist():
        tokens = source_rows[f].split()
        if len(tokens) != values.shape[1]:
            raise ValueError(f"source row {f} has {len(tokens)} values, expected {values.shape[1]}")
        key = edited[f].tobytes()
        cols = columns.get(key)
        if cols is None:
            cols = columns[key] = np.flatnonzero(edited[f]).tolist()
        row = values[f].tolist()
        for c in cols:
            tokens[c] = repr(row[c])
        out[f] = " ".join(tokens)
    return out


def assemble_bvh(layout: SourceLayout, rows: list[str]) -> str:
    """Source hierarchy, MOTION header (``Frames:`` set to ``len(rows)``) and ``rows``."""
    nl = layout.newline
    header = [layout.motion_line, frames_line(layout.frames_line, len(rows)), layout.frame_time_line]
    return layout.hierarchy + nl.join(header + rows) + nl
