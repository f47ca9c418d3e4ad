# SPDX-License-Identifier: GPL-3.0-or-later
"""The solver's settings, each declared once (pure Python: the panel draws them without numpy).

A :class:`Setting` gives a setting's name (``obj.mocap_ik.<name>``), label and help text, its type, default and range
in the solver's own units (metres, radians), the panel's unit, the :class:`~addon.core.options.SolverOptions` field it
sets and the batch command's flag. Everything else is made from :data:`SOLVER_SETTINGS`:

- ``properties.py``: the Blender properties of ``obj.mocap_ik`` (:func:`property_args`);
- ``core/options.py``: ``SolverOptions``' defaults and its validation (:func:`check`);
- ``blender/solve.py``: ``solver_options``, the adapter from the properties to ``SolverOptions``;
- ``cli.py``: the batch command's flags and their validation; ``batch.py``: the settings a batch recipe records.

To add a solver setting: add a ``Setting`` here and a field of the same name (or ``option``) to ``SolverOptions``;
the panel shows it where ``panels.py`` draws it. ``test_settings.py`` checks that every layer agrees.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

__all__ = ["Setting", "SOLVER_SETTINGS", "SETTINGS", "MODE_ITEMS", "REACH_SECONDS", "check", "property_args"]

#: (a file saved with the earlier Robust mode, number 0, opens with Whole Clip)
MODE_ITEMS = (
    ("CLIP", "Whole Clip", "One energy over the whole clip (the task, near the motion, smooth in time, a speed "
     "limit; the hinge limits and Max Lean as bounds) minimised by one Levenberg-Marquardt loop", 'NONE', 0),
    ("SEED", "Seed", "The original write-up's loop: constant damping, stop when |e_p|^2 + |e_q|^2 < 0.1", 'NONE', 1),
)

#: the soft reach fades in and out over this many seconds around frames out of reach (``reach_window`` in frames)
REACH_SECONDS = 0.25


class Setting(NamedTuple):
    """One setting: its name, type, default and range in the solver's units, and how each layer shows it."""

    name: str  # obj.mocap_ik.<name>
    label: str
    help: str
    kind: type  # float, int, bool, or str (an enum of ``items``)
    default: object  # in the solver's units (metres, radians)
    low: float | None = None  # the smallest value allowed (None: none)
    high: float | None = None  # the largest (None: none)
    open_low: bool = False  # ``low`` itself is refused (then ``ui_min`` is the property's min)
    ui_min: float | None = None
    soft_max: float | None = None
    unit: str = ""  # "LENGTH": metres in the solver, scene units in the panel; "ROTATION": radians
    option: str | None = None  # the SolverOptions field it sets (None: ``name``; "": none, a bake input)
    flag: str | None = None  # the batch command's flag (None: ``--name`` with dashes; "": none)
    items: tuple = ()
    precision: int | None = None

    @property
    def field(self) -> str:
        return self.name if self.option is None else self.option

    @property
    def cli_flag(self) -> str:
        return "--" + self.name.replace("_", "-") if self.flag is None else self.flag

    def range_text(self) -> str:
        """The range as the error messages say it: ``> 0``, ``>= 1``, ``> 0 and <= 3.14159``."""
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.open_low else '>='} {self.low:g}")
        if self.high is not None:
            parts.append(f"<= {self.high:g}")
        return " and ".join(parts)


SOLVER_SETTINGS: tuple[Setting, ...] = (
    Setting("mode", "Mode", "Solver variant", str, "CLIP", items=MODE_ITEMS),
    Setting("damping", "Damping", "Damping factor lambda of the damped pseudoinverse (metres): each solve starts "
            "from it", float, 0.1, low=0.0, open_low=True, ui_min=1e-6, soft_max=1.0, precision=3),
    Setting("max_iterations", "Max Iterations", "Iteration limit per solve of the loop", int, 100, low=1,
            soft_max=500),
    Setting("tolerance", "Tolerance", "Position tolerance of the hand", float, 1e-5, low=0.0, open_low=True,
            ui_min=1e-9, soft_max=0.01, unit="LENGTH", precision=6),
    Setting("angle_tolerance", "Angle Tolerance", "Orientation tolerance of the hand", float, 1.745e-4, low=0.0,
            open_low=True, ui_min=1e-9, soft_max=0.1, unit="ROTATION"),
    Setting("use_orientation", "Orientation", "Also match the target's rotation with the hand", bool, False,
            option="", flag="--orientation"),
    Setting("orientation_weight", "Orientation Weight", "Weight of the orientation error against the position error, "
            "metres per radian (0 = position only)", float, 1.0, low=0.0, soft_max=10.0),
    Setting("use_joint_limits", "Joint Limits", "Keep the elbow and wrist hinges from hyperextending", bool, True,
            option="use_limits", flag="--no-joint-limits"),
    Setting("lean_limit", "Max Lean", "Thorax chains: where the target is out of reach, the farthest the thorax "
            "turns from its motion to chase it (the hand stops short instead; targets within reach are met however "
            "far it turns). 180 degrees: no limit", float, math.radians(20.0), low=0.0, high=math.pi, open_low=True,
            ui_min=math.radians(1.0), unit="ROTATION"),
)

#: the settings by name
SETTINGS = {s.name: s for s in SOLVER_SETTINGS}


def check(setting: Setting, value: object) -> str | None:
    """Why ``value`` is not a valid value of ``setting`` (None: it is): the message names the range."""
    if setting.kind is str:
        ids = tuple(i[0] for i in setting.items)
        return None if isinstance(value, str) and value.upper() in ids else f"must be one of {ids}, got {value!r}"
    if setting.kind is bool:
        ok = type(value).__name__ in ("bool", "bool_")  # (numpy's too)
        return None if ok else f"must be True or False, got {value!r}"
    kind = numbers.Integral if setting.kind is int else numbers.Real  # (numpy's scalars too; not bool)
    ok = isinstance(value, kind) and not isinstance(value, bool) and math.isfinite(float(value)) \
        and (setting.low is None or (value > setting.low if setting.open_low else value >= setting.low)) \
        and (setting.high is None or value <= setting.high)
    what = "an integer" if setting.kind is int else "a finite number"
    return None if ok else f"must be {what} {setting.range_text()}, got {value!r}"


def property_args(setting: Setting) -> dict:
    """The keyword arguments of the setting's Blender property (``bpy.props.<Kind>Property(**args)``)."""
    args: dict = {"name": setting.label, "description": setting.help, "default": setting.default}
    if setting.kind is str:
        args["items"] = setting.items
        return args
    if setting.kind is bool:
        return args
    low = setting.ui_min if setting.ui_min is not None else setting.low
    if low is not None:
        args["min"] = low
    if setting.high is not None:
        args["max"] = setting.high
    if setting.soft_max is not None:
        args["soft_max"] = setting.soft_max
    if setting.precision is not None:
        args["precision"] = setting.precision
    if setting.unit == "LENGTH":
        args.update(subtype='DISTANCE', unit='LENGTH')
    elif setting.unit == "ROTATION":
        args.update(subtype='ANGLE', unit='ROTATION')
    return args
