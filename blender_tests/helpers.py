# SPDX-License-Identifier: GPL-3.0-or-later
"""Helpers shared by the Blender tests (no fixtures here; see conftest.py)."""

from __future__ import annotations

import functools
import shutil
import subprocess
import sys


@functools.lru_cache(maxsize=1)
def python_with_numpy() -> str:
    """A plain Python interpreter that can import numpy (for subprocess checks of the core).

    Inside a Blender binary ``sys.executable`` may be whatever ``python3.11`` is first on PATH,
    which need not have numpy; try it, then the system interpreters.
    """
    for cand in (sys.executable, "/usr/bin/python3", shutil.which("python3") or ""):
        if cand and subprocess.run([cand, "-c", "import numpy"], capture_output=True).returncode == 0:
            return cand
    raise RuntimeError("no Python interpreter with numpy found")


def blender_subprocess_command(script: str) -> list[str]:
    """Command that runs ``script`` in a fresh Blender of the same version as the running one."""
    import bpy

    if bpy.app.binary_path:  # a real Blender binary
        return [bpy.app.binary_path, "--background", "--factory-startup", "--python-exit-code", "1",
                "--python-expr", script]
    return [sys.executable, "-c", "import bpy\n" + script]  # the pip bpy module


def count_data() -> dict[str, int]:
    """Number of datablocks per collection of bpy.data that an import or bake could touch."""
    import bpy

    names = ("objects", "armatures", "actions", "meshes", "collections", "materials", "cameras", "lights")
    out = {n: len(getattr(bpy.data, n)) for n in names}
    scene = bpy.context.scene
    out["fps"] = scene.render.fps
    out["frame_start"] = scene.frame_start
    out["frame_end"] = scene.frame_end
    return out


def blender_import_bvh(**kwargs) -> set[str]:
    """``bpy.ops.import_anim.bvh(**kwargs)``, working around Blender 3.4 on Python 3.11.

    Blender 3.4's bundled importer opens files with mode ``'rU'``, which Python 3.11 removed
    (Debian 12 builds Blender 3.4 against Python 3.11), so it fails there on every file. The
    importer module gets an ``open`` that drops the ``U``; nothing else changes.
    """
    import builtins

    import bpy

    try:
        import io_anim_bvh.import_bvh as module
    except ImportError:  # not importable as a module: call it as it is
        return bpy.ops.import_anim.bvh(**kwargs)

    def _open(file, mode="r", *args, **kw):
        return builtins.open(file, mode.replace("U", ""), *args, **kw)

    had = "open" in vars(module)
    old = vars(module).get("open")
    module.open = _open
    try:
        return bpy.ops.import_anim.bvh(**kwargs)
    finally:
        if had:
            module.open = old
        else:
            del module.open


# ----------------------------------------------------------------------------- windowed Blender under Xvfb


def blender_binary() -> str:
    """Path of the running Blender binary, or "" under the pip bpy module (or without bpy)."""
    try:
        import bpy
    except ImportError:
        return ""
    return bpy.app.binary_path or ""


def _requires_blender_and_xvfb():
    import pytest

    return pytest.mark.skipif(not (blender_binary() and shutil.which("xvfb-run")),
                              reason="needs a Blender binary and xvfb-run")


requires_blender_and_xvfb = _requires_blender_and_xvfb()


def build_module():
    """build.py loaded as a module (its zip builders are used by the install and windowed tests)."""
    import importlib.util

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("mocap_ik_build", ROOT / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build_legacy_zip(out):
    """Build the legacy add-on zip into ``out``; returns its path."""
    return build_module().build_legacy_zip(out)


def windowed_env(user) -> dict[str, str]:
    """Throwaway user dir; no pyenv/venv Python on PATH (Debian's Blender takes its prefix from it)."""
    import os

    path = os.pathsep.join(p for p in os.environ.get("PATH", "").split(os.pathsep)
                           if "/.pyenv/" not in p and "/venvs/" not in p)
    return dict(os.environ, PATH=path or "/usr/bin:/bin", BLENDER_USER_RESOURCES=str(user))


def run_windowed(cmd: list[str], env: dict[str, str], timeout: float, what: str) -> tuple[int, str, str]:
    """Run in its own process group so a timeout kills Xvfb and Blender too; never leaves a test hanging."""
    import os
    import signal

    import pytest

    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{what} did not finish in {timeout} s\n{out[-2000:]}\n{err[-3000:]}")
    return proc.returncode, out, err


def run_windowed_check(tmp_path, script: str, expected: tuple[str, ...], *, screen: str, timeout: float) -> None:
    """Run ``tools/<script>`` in a windowed Blender under Xvfb with the legacy zip installed and assert its
    JSON report: a window, exit 0, no errors, every ``expected`` check ran and none failed, no traceback."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    zpath = build_legacy_zip(tmp_path / "dist")
    user = tmp_path / "user"
    user.mkdir()
    out = tmp_path / f"{Path(script).stem}_report.json"
    cmd = ["xvfb-run", "-a", "-f", str(tmp_path / "Xauthority"), "-s", f"-screen 0 {screen}",
           blender_binary(), "--factory-startup", "--python-exit-code", "1",
           "--python", str(root / "tools" / script), "--",
           "--zip", str(zpath), "--bvh", str(root / "sample_bvh" / "trial001_like_reach.bvh"),
           "--out", str(out), "--timeout", str(timeout - 30)]
    code, stdout, stderr = run_windowed(cmd, windowed_env(user), timeout, Path(script).stem)
    assert out.exists(), f"no report (exit {code})\n{stdout[-2000:]}\n{stderr[-3000:]}"
    report = json.loads(out.read_text())
    detail = json.dumps(report, indent=1)[-4000:] + "\n--- stderr ---\n" + stderr[-3000:]
    assert not report["background"], "the check must run with a window"
    assert code == 0 and report["exit_code"] == 0 and not report["errors"], detail
    checks = {c["name"]: c for c in report["checks"]}
    missing = [name for name in expected if name not in checks]
    assert not missing, f"checks that never ran: {missing}\n{detail}"
    failed = [c for c in report["checks"] if not c["ok"]]
    assert not failed, json.dumps(failed, indent=1)
    assert "Traceback" not in stderr, stderr[-3000:]


def last_report(obj) -> dict | None:
    """The armature's last bake report as a dict (``addon.blender.solve.last_report``; imported here, under bpy)."""
    from addon.blender.solve import last_report as read

    return read(obj)
