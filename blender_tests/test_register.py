# SPDX-License-Identifier: GPL-3.0-or-later
"""Registration: the add-on registers and unregisters cleanly, twice in a row."""

from __future__ import annotations

import subprocess
import textwrap

import pytest
from conftest import ROOT, requires_bpy
from helpers import python_with_numpy

OPERATORS = ("import_bvh", "add_target", "solve_frame", "bake")


def _registered_class_names() -> set[str]:
    import bpy

    names = set()
    for base in (bpy.types.Operator, bpy.types.Panel, bpy.types.PropertyGroup):
        for cls in base.__subclasses__():
            if cls.__module__.startswith("addon") and getattr(cls, "is_registered", False):
                names.add(cls.__name__)
    return names


@requires_bpy
def test_unregister_register_twice_leaves_nothing(addon_registered):
    import bpy

    addon = addon_registered
    handlers_before = {name: len(getattr(bpy.app.handlers, name)) for name in dir(bpy.app.handlers)
                       if isinstance(getattr(bpy.app.handlers, name), list)}
    assert hasattr(bpy.types.Object, "mocap_ik")
    for _ in range(2):
        addon.unregister()
        assert not hasattr(bpy.types.Object, "mocap_ik")
        assert _registered_class_names() == set()
        for op in OPERATORS:
            assert not hasattr(bpy.ops.mocap_ik, op) or not _op_exists(op)
        addon.register()
        assert hasattr(bpy.types.Object, "mocap_ik")
    handlers_after = {name: len(getattr(bpy.app.handlers, name)) for name in handlers_before}
    assert handlers_after == handlers_before


def _op_exists(op: str) -> bool:
    import bpy

    try:
        getattr(bpy.ops.mocap_ik, op).get_rna_type()
    except (KeyError, AttributeError):
        return False
    return True


@requires_bpy
def test_settings_live_on_each_object():
    import bpy

    arm = bpy.data.objects.new("A", bpy.data.armatures.new("A"))
    other = bpy.data.objects.new("B", bpy.data.armatures.new("B"))
    arm.mocap_ik.damping = 0.3
    assert other.mocap_ik.damping == pytest.approx(0.1)
    assert arm.mocap_ik.chain == "LEFT_ARM"


def test_core_imports_without_blender():
    """addon.core must import with bpy, mathutils and bpy_extras blocked."""
    code = textwrap.dedent(f"""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('bpy', 'mathutils', 'bpy_extras'):
                    raise ImportError('blocked: ' + name)
                return None
        sys.meta_path.insert(0, Block())
        sys.path.insert(0, {str(ROOT)!r})
        # Import the core as a package without running addon/__init__.py (which needs bpy).
        import types
        pkg = types.ModuleType('addon'); pkg.__path__ = [{str(ROOT / 'addon')!r}]
        sys.modules['addon'] = pkg
        import addon.core
        assert 'bpy' not in sys.modules and 'mathutils' not in sys.modules
        print('ok', len(addon.core.__all__))
    """)
    out = subprocess.run([python_with_numpy(), "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok")
