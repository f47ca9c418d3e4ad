# SPDX-License-Identifier: GPL-3.0-or-later
"""The built zip installs and enables through Blender's own install path, in a throwaway user dir."""

from __future__ import annotations

import os
import subprocess
import zipfile
from pathlib import Path

from conftest import requires_bpy
from helpers import blender_subprocess_command, build_module


def _built_zip(out: Path) -> tuple[Path, bool]:
    """Build the zip this Blender installs: the extension on 4.2+, the legacy add-on before."""
    import bpy

    build = build_module()
    if bpy.app.version >= (4, 2, 0):
        cli = Path(bpy.utils.system_resource('SCRIPTS')) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
        return build.build_extension_zip(out, cli=cli), True
    return build.build_legacy_zip(out), False


@requires_bpy
def test_zip_has_no_tests_samples_or_caches(tmp_path):
    zpath, _ = _built_zip(tmp_path)
    names = zipfile.ZipFile(zpath).namelist()
    assert any(n.endswith("__init__.py") for n in names)
    assert not [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".bvh")) or "blender_tests" in n]


@requires_bpy
def test_zip_installs_and_enables(tmp_path):
    zpath, is_extension = _built_zip(tmp_path / "dist")
    user = tmp_path / "user"
    user.mkdir()
    if is_extension:
        script = (
            "import bpy\n"
            f"r = bpy.ops.extensions.package_install_files(filepath={str(zpath)!r}, repo='user_default', "
            "enable_on_install=True)\n"
            "mods = [a.module for a in bpy.context.preferences.addons]\n"
            "assert 'bl_ext.user_default.mocap_ik' in mods, mods\n"
        )
    else:
        script = (
            "import bpy\n"
            f"bpy.ops.preferences.addon_install(filepath={str(zpath)!r})\n"
            "bpy.ops.preferences.addon_enable(module='mocap_ik')\n"
            "mods = [a.module for a in bpy.context.preferences.addons]\n"
            "assert 'mocap_ik' in mods, mods\n"
        )
    script += (
        "assert hasattr(bpy.types.Object, 'mocap_ik')\n"
        "assert 'VIEW3D_PT_mocap_ik' in dir(bpy.types)\n"
        f"assert bpy.utils.resource_path('USER').startswith({str(user)!r}), bpy.utils.resource_path('USER')\n"
        "print('MOCAP_IK_INSTALLED_OK')\n"
    )
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    out = subprocess.run(blender_subprocess_command(script), env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "MOCAP_IK_INSTALLED_OK" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    installed = list(user.rglob("mocap_ik/__init__.py"))
    assert installed, f"nothing installed under {user}"
