# SPDX-License-Identifier: GPL-3.0-or-later
"""Live follow over the timeline and the Empty active, in a windowed Blender under Xvfb (issue 12).

Runs only inside a Blender binary (the Debian 3.4 run) with ``xvfb-run`` on PATH, like
test_undo_windowed.py; tools/live_check.py does the work in the child Blender and writes a JSON report.
"""

from __future__ import annotations

import json

from conftest import ROOT
from helpers import blender_binary, build_legacy_zip, requires_blender_and_xvfb, run_windowed, windowed_env

TIMEOUT = 240  # seconds for the whole child run (software GL is slow); the script gives up after --timeout
EXPECTED = (
    "import: the scene plays at the file's 120 fps",
    "live on, frame 30: the hand is on the target (frame 30)",
    "screen.frame_offset +30: the hand is on the target (frame 60)",
    "anim.change_frame 200 (timeline): the hand is on the target (frame 200)",
    "still playing before the stop", "playback stopped", "playback moved the frame",
    "the Empty active: Solve Frame runs on its armature", "the Empty active: Bake runs on its armature",
    "the bake reached the lifted target on every frame", "the Bake's redo panel shows the real range",
    "the bake's report shows", "one undo: the bake's report is gone with the bake",
)


@requires_blender_and_xvfb
def test_live_follow_holds_the_hand_on_every_kind_of_frame_change(tmp_path):
    zpath = build_legacy_zip(tmp_path / "dist")
    user = tmp_path / "user"
    user.mkdir()
    out = tmp_path / "live_report.json"
    cmd = ["xvfb-run", "-a", "-f", str(tmp_path / "Xauthority"), "-s", "-screen 0 1024x768x24",
           blender_binary(), "--factory-startup", "--python-exit-code", "1",
           "--python", str(ROOT / "tools" / "live_check.py"), "--",
           "--zip", str(zpath), "--bvh", str(ROOT / "sample_bvh" / "trial001_like_reach.bvh"),
           "--out", str(out), "--timeout", str(TIMEOUT - 30)]
    code, stdout, stderr = run_windowed(cmd, windowed_env(user), TIMEOUT, "live_check")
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
