# SPDX-License-Identifier: GPL-3.0-or-later
"""The solver's settings: :class:`SolverOptions`, a frozen dataclass validated once when made (numpy only).

The settings a user sets (the panel's, the batch command's) are declared once in :mod:`addon.settings`, with their
defaults and ranges: the fields below take their defaults from there and are checked by its rule; the others are the
solver's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..settings import REACH_SECONDS, SOLVER_SETTINGS, check
from .errors import SolverError

__all__ = ["SolverOptions", "MODES", "STARTS", "DEFAULT_FPS"]

_USER = {s.field: s for s in SOLVER_SETTINGS if s.field}
MODES = tuple(item[0].lower() for item in _USER["mode"].items)
STARTS = ("animated", "rest")
#: the frame rate the defaults assume (Blender's default scene): ``reach_window`` is REACH_SECONDS of it
DEFAULT_FPS = 24.0


def _default(field: str) -> object:
    value = _USER[field].default
    return value.lower() if field == "mode" else value


@dataclass(frozen=True)
class SolverOptions:
    """Solver settings, validated once when made (``SolverError`` names the option and its range).

    Attributes (the user's settings, with their help text in :mod:`addon.settings`):
        mode: ``"clip"`` (the whole-clip solver, :mod:`addon.core.whole_clip`) or ``"seed"`` (the write-up's loop).
        damping: lambda > 0: the Levenberg-Marquardt damping each solve starts from, metres (seed: constant).
        max_iterations: at most this many iterations per solve of the loop, >= 1.
        tolerance: position tolerance in metres, > 0.
        angle_tolerance: orientation tolerance in radians, > 0.
        orientation_weight: metres per radian of the orientation rows (seed: file units), >= 0.
        use_limits: enforce the chain's hinge limits (the panel's Joint Limits).
        lean_limit: radians, in (0, pi]: in chains with more than one ball (THORAX), the farthest the first
            ball (the thorax) turns from the reference pose where the target is out of the chain's reach: the
            hand stops short with the body near its motion instead of leaning far to gain a few centimetres
            (default 20 deg; pi: no limit). The bound fades in and out with the soft reach, over ``reach_window``
            frames around those frames; a target within reach elsewhere is met however far the thorax turns.

    The solver's own:
        units_to_metres: metres per chain unit, > 0.
        start: where the solve starts: ``"animated"`` (the motion) or ``"rest"`` (balls identity, hinges 0 clamped
            into the limits).
        null_space_tolerance: a frame has settled once its last step is below this many radians.
        max_step: the polish's trust region: no frame's step longer than this, radians, > 0.
        seed_threshold: seed mode's stop threshold on ``|e_p|^2 + |e_q|^2`` (0.1 in the write-up).
        soft_reach: fraction of the chain's reach over which targets beyond it are pulled in softly, [0, 0.5).
        reach_window: frames over which that soft reach fades in and out around frames out of reach, >= 0
            (REACH_SECONDS of the clip's frame rate: the Blender layer passes it; the default is at DEFAULT_FPS).
    """

    mode: str = _default("mode")
    damping: float = _default("damping")
    max_iterations: int = _default("max_iterations")
    tolerance: float = _default("tolerance")
    angle_tolerance: float = _default("angle_tolerance")
    orientation_weight: float = _default("orientation_weight")
    units_to_metres: float = 1.0
    start: str = "animated"
    use_limits: bool = _default("use_limits")
    null_space_tolerance: float = 1e-4
    max_step: float = 0.6
    seed_threshold: float = 0.1
    soft_reach: float = 0.05
    reach_window: int = int(round(REACH_SECONDS * DEFAULT_FPS))
    lean_limit: float = _default("lean_limit")

    def __post_init__(self) -> None:
        for field, setting in _USER.items():
            why = check(setting, getattr(self, field))
            if why is not None:
                raise SolverError(f"{field} {why}")
        if self.start not in STARTS:
            raise SolverError(f"start must be one of {STARTS}, got {self.start!r}")
        for name in ("units_to_metres", "max_step", "seed_threshold"):
            _check(name, getattr(self, name), 0.0, np.inf, open_low=True)
        _check("null_space_tolerance", self.null_space_tolerance, 0.0, np.inf)
        _check("soft_reach", self.soft_reach, 0.0, 0.5, open_high=True)
        v = self.reach_window
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise SolverError(f"reach_window must be an integer >= 0, got {v!r}")


def _check(name: str, value: object, low: float, high: float, *, open_low: bool = False,
           open_high: bool = False) -> None:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) \
        and np.isfinite(value) and (value > low if open_low else value >= low) \
        and (value < high if open_high else value <= high)
    if not ok:
        lo = f"> {low:g}" if open_low else f">= {low:g}"
        hi = "" if high == np.inf else (f" and < {high:g}" if open_high else f" and <= {high:g}")
        raise SolverError(f"{name} must be a finite number {lo}{hi}, got {value!r}")
