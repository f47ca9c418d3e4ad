# SPDX-License-Identifier: GPL-3.0-or-later
"""The solver's settings are declared once (addon/settings.py): the Blender properties, SolverOptions, the adapter
between them and the batch command's flags agree with that table, and each refuses what it refuses."""

from __future__ import annotations

import math

import pytest
from conftest import requires_bpy

from addon.settings import SETTINGS, SOLVER_SETTINGS, check

pytestmark = requires_bpy

#: one value outside each numeric setting's range
BAD = {"damping": 0.0, "max_iterations": 0, "tolerance": -1e-5, "angle_tolerance": 0.0, "orientation_weight": -1.0,
       "lean_limit": 4.0}


def _armature():
    import bpy

    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.object.armature_add()
    return bpy.context.object


def test_every_table_setting_is_a_property_with_its_default_range_and_help() -> None:
    import bpy

    props = bpy.types.Object.bl_rna.properties["mocap_ik"].fixed_type.properties
    for s in SOLVER_SETTINGS:
        p = props[s.name]
        assert (p.name, p.description) == (s.label, s.help), s.name
        if s.kind is str:
            assert p.default == s.default and [i.identifier for i in p.enum_items] == [i[0] for i in s.items]
        elif s.kind is bool:
            assert p.type == 'BOOLEAN' and p.default == s.default, s.name
        else:
            assert p.type == ('INT' if s.kind is int else 'FLOAT'), s.name
            assert p.default == pytest.approx(s.default, rel=1e-6), s.name
            low = s.ui_min if s.ui_min is not None else s.low
            assert p.hard_min == pytest.approx(low, rel=1e-6), s.name
            if s.high is not None:
                assert p.hard_max == pytest.approx(s.high, rel=1e-6), s.name
            if s.unit:
                assert p.unit == s.unit, s.name


def test_the_user_defaults_solve_with_the_solver_options_defaults() -> None:
    """A fresh armature's settings (Blender's default scene: 24 fps, 1 m a unit) make ``SolverOptions()``: the
    core's tests solve with the user's defaults."""
    import bpy

    from addon.blender.inputs import solver_options
    from addon.core.options import SolverOptions

    obj = _armature()
    assert bpy.context.scene.render.fps == 24
    got, want = solver_options(bpy.context.scene, obj), SolverOptions()
    for field in SolverOptions.__dataclass_fields__:
        a, b = getattr(got, field), getattr(want, field)
        assert a == (pytest.approx(b, rel=1e-6) if isinstance(b, float) else b), field
    for s in SOLVER_SETTINGS:
        if s.field:
            assert getattr(want, s.field) == (s.default.lower() if s.kind is str else s.default), s.name


def test_solver_options_refuse_each_setting_outside_its_range_with_the_tables_words() -> None:
    from addon.core.errors import SolverError
    from addon.core.options import SolverOptions

    for name, value in BAD.items():
        s = SETTINGS[name]
        with pytest.raises(SolverError, match=f"{s.field} must be .*{s.range_text()}"):
            SolverOptions(**{s.field: value})
        assert check(s, s.default) is None
    with pytest.raises(SolverError, match="mode must be one of"):
        SolverOptions(mode="fast")
    assert check(SETTINGS["lean_limit"], math.pi) is None and check(SETTINGS["max_iterations"], 2.0) is not None


def test_the_panel_settings_reach_the_solver_in_its_units() -> None:
    import bpy

    from addon.blender.inputs import solver_options

    obj = _armature()
    bpy.context.scene.unit_settings.scale_length = 0.01
    s = obj.mocap_ik
    s.mode, s.damping, s.max_iterations, s.tolerance = "SEED", 0.25, 7, 0.5
    s.angle_tolerance, s.orientation_weight, s.use_joint_limits, s.lean_limit = 0.002, 0.3, False, 0.5
    o = solver_options(bpy.context.scene, obj)
    assert (o.mode, o.max_iterations, o.use_limits) == ("seed", 7, False)
    assert (o.damping, o.tolerance, o.angle_tolerance, o.orientation_weight, o.lean_limit) == pytest.approx(
        (0.25, 0.005, 0.002, 0.3, 0.5), rel=1e-6)
    assert o.units_to_metres == pytest.approx(0.01)


def test_the_batch_command_has_a_flag_for_each_setting_and_checks_it_by_the_table(tmp_path) -> None:
    from addon import cli
    from addon.core.batch import UsageError

    clip = tmp_path / "a.bvh"
    clip.write_text("x")
    base = ["bake", str(clip), "--target-offset", "0,0,0", "--output", str(tmp_path / "o")]
    parser = cli.build_parser()
    defaults = parser.parse_args(base)
    for s in SOLVER_SETTINGS:
        assert getattr(defaults, s.name) is None, s.name  # (unset: the clip keeps the add-on's default)
    good = base + ["--mode", "SEED", "--damping", "0.2", "--max-iterations", "9", "--tolerance", "1e-4",
                   "--angle-tolerance", "0.01", "--orientation", "--orientation-weight", "0.5", "--no-joint-limits",
                   "--lean-limit", "0.7"]
    settings = cli._options(parser.parse_args(good))["settings"]
    assert settings == {"mode": "SEED", "damping": 0.2, "max_iterations": 9, "tolerance": 1e-4,
                        "angle_tolerance": 0.01, "use_orientation": True, "orientation_weight": 0.5,
                        "use_joint_limits": False, "lean_limit": 0.7}
    for name, value in BAD.items():
        s = SETTINGS[name]
        with pytest.raises(UsageError, match=f"{s.cli_flag} must be .*{s.range_text()}"):
            cli._options(parser.parse_args(base + [f"{s.cli_flag}={value}"]))
        with pytest.raises(UsageError, match=f"--set {name}: must be"):
            cli._options(parser.parse_args(base + ["--set", f"{name}={value}"]))
