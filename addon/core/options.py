# SPDX-License-Identifier: GPL-3.0-or-later
"""The solver's settings: :class:`SolverOptions`, a frozen dataclass validated once when made (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SolverError

__all__ = ["SolverOptions", "MODES", "STARTS"]

MODES = ("clip", "seed")
STARTS = ("animated", "rest")


@dataclass(frozen=True)
class SolverOptions:
    """Solver settings, validated once when made (``SolverError`` names the option and its range).

    Attributes:
        mode: ``"clip"`` (the whole-clip solver, :mod:`addon.core.whole_clip`) or ``"seed"`` (the write-up's loop).
        damping: lambda > 0: the Levenberg-Marquardt damping each solve starts from, metres (seed: constant).
        max_iterations: at most this many iterations per solve of the loop, >= 1.
        tolerance: position tolerance in metres, > 0.
        angle_tolerance: orientation tolerance in radians, > 0.
        orientation_weight: metres per radian of the orientation rows (seed: file units), >= 0.
        units_to_metres: metres per chain unit, > 0.
        start: where the solve starts: ``"animated"`` (the motion) or ``"rest"`` (balls identity, hinges 0 clamped
            into the limits).
        use_limits: enforce the chain's hinge limits.
        null_space_tolerance: a frame has settled once its last step is below this many radians.
        max_step: the polish's trust region: no frame's step longer than this, radians, > 0.
        seed_threshold: seed mode's stop threshold on ``|e_p|^2 + |e_q|^2`` (0.1 in the write-up).
        soft_reach: fraction of the chain's reach over which targets beyond it are pulled in softly, [0, 0.5).
        reach_window: frames over which that soft reach fades in and out around frames out of reach, >= 0.
        lean_limit: radians, in (0, pi]: in chains with more than one ball (THORAX), the farthest the first
            ball (the thorax) turns from the reference pose where the target is out of the chain's reach: the
            hand stops short with the body near its motion instead of leaning far to gain a few centimetres
            (default 20 deg; pi: no limit). The bound fades in and out with the soft reach, over ``reach_window``
            frames around those frames; a target within reach elsewhere is met however far the thorax turns.
    """

    mode: str = "clip"
    damping: float = 0.1
    max_iterations: int = 100
    tolerance: float = 1e-5
    angle_tolerance: float = 1e-4
    orientation_weight: float = 1.0
    units_to_metres: float = 1.0
    start: str = "animated"
    use_limits: bool = True
    null_space_tolerance: float = 1e-4
    max_step: float = 0.6
    seed_threshold: float = 0.1
    soft_reach: float = 0.05
    reach_window: int = 24
    lean_limit: float = float(np.radians(20.0))

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SolverError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.start not in STARTS:
            raise SolverError(f"start must be one of {STARTS}, got {self.start!r}")
        for name in ("damping", "tolerance", "angle_tolerance", "units_to_metres", "max_step", "seed_threshold"):
            _check(name, getattr(self, name), 0.0, np.inf, open_low=True)
        for name in ("orientation_weight", "null_space_tolerance"):
            _check(name, getattr(self, name), 0.0, np.inf)
        _check("lean_limit", self.lean_limit, 0.0, np.pi, open_low=True)
        _check("soft_reach", self.soft_reach, 0.0, 0.5, open_high=True)
        for name, low in (("max_iterations", 1), ("reach_window", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise SolverError(f"{name} must be an integer >= {low}, got {v!r}")


def _check(name: str, value: object, low: float, high: float, *, open_low: bool = False,
           open_high: bool = False) -> None:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) \
        and np.isfinite(value) and (value > low if open_low else value >= low) \
        and (value < high if open_high else value <= high)
    if not ok:
        lo = f"> {low:g}" if open_low else f">= {low:g}"
        hi = "" if high == np.inf else (f" and < {high:g}" if open_high else f" and <= {high:g}")
        raise SolverError(f"{name} must be a finite number {lo}{hi}, got {value!r}")
