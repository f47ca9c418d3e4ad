# SPDX-License-Identifier: GPL-3.0-or-later
"""What a bake found, in the user's terms (stdlib only): the solver's notes with scene frame numbers, and the
short clauses of a bake's one-line summary (the status bar, the batch command's progress line).

The solver names frames by their index in the arrays it solved (``"frame index 3"``); the Blender layer knows
which scene frame each index is and rewrites the notes with :func:`scene_frames`. :func:`finding_clauses` reads
a bake report as a plain dict (``blender.solve.last_report``: the ``BakeReport``'s fields).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

__all__ = ["FIRST_FRAMES", "scene_frames", "frame_list", "finding_clauses"]

#: How many frames a summary names before "...".
FIRST_FRAMES = 5

_FRAME_INDEX = re.compile(r"\bframe index (\d+(?:, \d+)*)")


def _frame(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{float(value):g}"


def frame_list(frames: Sequence[float], total: int | None = None) -> str:
    """``"frame 12"`` or ``"frames 12, 13, 14, ..."``: the first :data:`FIRST_FRAMES` of ``frames`` (scene frames),
    with ``"..."`` when there are more (``total``: how many there are, when ``frames`` holds only the first)."""
    total = len(frames) if total is None else total
    shown = ", ".join(_frame(f) for f in list(frames)[:FIRST_FRAMES])
    return ("frame " if total == 1 else "frames ") + shown + (", ..." if total > FIRST_FRAMES else "")


def scene_frames(text: str, frames: Sequence[float]) -> str:
    """``text`` with each ``frame index i[, j, ...]`` (indices into the solved frames) written as the scene frames
    ``frames[i]``: ``"frame 101"``, ``"frames 101, 102, 103"``. An index outside ``frames`` is left as it is."""

    def scene(match: re.Match) -> str:
        idx = [int(s) for s in match.group(1).split(", ")]
        if any(i >= len(frames) for i in idx):
            return match.group(0)
        return ("frame " if len(idx) == 1 else "frames ") + ", ".join(_frame(frames[i]) for i in idx)

    return _FRAME_INDEX.sub(scene, text)


def finding_clauses(report: dict) -> list[str]:
    """The bake report's findings as short clauses, each with its count, size and first frames: out of reach (how
    far beyond), held by Max Lean (how far short), not converged. Empty when every frame converged."""
    out = []
    unreachable = report.get("unreachable_frames") or []
    if unreachable:
        out.append(f"{len(unreachable)} out of reach (up to {report.get('max_beyond_reach_mm', 0.0):.1f} mm beyond, "
                   f"first: {frame_list(unreachable)})")
    held = int(report.get("held") or 0)
    if held:
        out.append(f"{held} held by Max Lean (up to {report.get('max_held_short_mm', 0.0):.1f} mm short, first: "
                   f"{frame_list(report.get('first_held_frames') or [], held)})")
    failed = report.get("not_converged_frames") or []
    if failed:
        out.append(f"{len(failed)} not converged (first: {frame_list(failed)})")
    return out
