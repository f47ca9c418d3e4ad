# SPDX-License-Identifier: GPL-3.0-or-later
"""Error types raised by the Mocap IK core.

Operators catch :class:`MocapIKError` (and only it) and turn it into an ERROR report.
"""

from __future__ import annotations

__all__ = ["MocapIKError", "BvhParseError", "ChainError", "SolverError", "EditError"]


class MocapIKError(Exception):
    """Base class of every error the user can cause (bad file, bad option, no chain)."""


class BvhParseError(MocapIKError):
    """A BVH text is malformed.

    Attributes:
        line: 1-based line number where the problem was found (0 when unknown).
        message: what was expected or found, without the line prefix.
    """

    def __init__(self, line: int, message: str, *, source: str = "") -> None:
        self.line = int(line)
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}line {self.line}: {message}")


class ChainError(MocapIKError):
    """An IK chain cannot be found on, or built from, a skeleton."""


class SolverError(MocapIKError):
    """Invalid solver input: bad options, NaN/inf targets or offsets, mismatched shapes."""


class EditError(MocapIKError):
    """An edit of the edit stack is invalid: an empty window, a negative blend, blends longer than the window."""
