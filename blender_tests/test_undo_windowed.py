# SPDX-License-Identifier: GPL-3.0-or-later
"""Undo and redo around import and bake, in a windowed Blender under Xvfb (undo needs a window).

Runs only inside a Blender binary (the Debian 3.4 run) with ``xvfb-run`` on PATH, like
test_ui_screenshot.py; tools/undo_check.py does the work in the child Blender and writes a JSON report.
"""

from __future__ import annotations

import json

from conftest import ROOT
from helpers import blender_binary, build_legacy_zip, requires_blender_and_xvfb, run_windowed, windowed_env

TIMEOUT = 120  # seconds for the whole child run; the script itself gives up after --timeout
EXPECTED = (
    "import finished", "undo import: the armature is gone", "undo import: its action is gone",
    "undo import: the scene's frame range as before", "import: the scene takes the file's fps (the default)",
    "undo import: the scene's fps as before", "redo import: the scene plays at the file's fps again",
    "redo import: the armature is back",
    "redo import: identical keys", "bake finished", "one undo: the original action is assigned",
    "one undo: the original keys are identical", "one undo: the baked action is not used",
    "one undo: actions as before the bake", "one undo: no baked/original action recorded",
    "one undo: no error property", "one undo: the target is still there, moved (only the bake was undone)",
    "redo bake: the baked action is assigned", "redo bake: the baked keys are identical",
    "redo bake: baked/original actions recorded", "redo bake: the original keys are still intact",
)


@requires_blender_and_xvfb
def test_undo_and_redo_around_import_and_bake(tmp_path):
    zpath = build_legacy_zip(tmp_path / "dist")
    user = tmp_path / "user"
    user.mkdir()
    out = tmp_path / "undo_report.json"
    cmd = ["xvfb-run", "-a", "-f", str(tmp_path / "Xauthority"), "-s", "-screen 0 1280x1024x24",
           blender_binary(), "--factory-startup", "--python-exit-code", "1",
           "--python", str(ROOT / "tools" / "undo_check.py"), "--",
           "--zip", str(zpath), "--bvh", str(ROOT / "sample_bvh" / "trial001_like_reach.bvh"),
           "--out", str(out), "--timeout", str(TIMEOUT - 30)]
    code, stdout, stderr = run_windowed(cmd, windowed_env(user), TIMEOUT, "undo_check")
    assert out.exists(), f"no report (exit {code})\n{stdout[-2000:]}\n{stderr[-3000:]}"
    report = json.loads(out.read_text())
    detail = json.dumps(report, indent=1)[-4000:] + "\n--- stderr ---\n" + stderr[-3000:]
    assert not report["background"], "the check must run with a window"
    assert code == 0 and report["exit_code"] == 0 and not report["errors"], detail
    checks = {c["name"]: c for c in report["checks"]}
    missing = [name for name in EXPECTED if name not in checks]
    assert not missing, f"checks that never ran: {missing}\n{detail}"
    failed = [c for c in report["checks"] if not c["ok"]]
    assert not failed, json.dumps(failed, indent=1)
    assert "Traceback" not in stderr, stderr[-3000:]
