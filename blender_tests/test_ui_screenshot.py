# SPDX-License-Identifier: GPL-3.0-or-later
"""A real UI check: a windowed Blender under Xvfb installs the zip, opens our sidebar tab and screenshots it.

The sidebar has Blender's default width (230 px at UI scale 1) and the target Empty is the active object,
as when a user selects it to move it: the panels must still draw the armature's chain and buttons.

Runs only inside a Blender binary (``python3 build.py test --blender /usr/bin/blender``) with ``xvfb-run``
on PATH; tools/ui_screenshot.py does the work in the child Blender and writes a JSON report.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from conftest import ROOT
from helpers import blender_binary, build_legacy_zip, requires_blender_and_xvfb, run_windowed, windowed_env

#: the panels open at first (the Solver settings start closed, below Bake and the Edits)
PANELS = ("VIEW3D_PT_mocap_ik", "VIEW3D_PT_mocap_ik_solve", "VIEW3D_PT_mocap_ik_edits")
TIMEOUT = 150  # seconds for the whole child run; the script itself gives up after --timeout
SCREEN = "1280x1024x24"


def _ui_errors(stderr: str) -> list[str]:
    """Tracebacks that mention mocap_ik, and layout warnings (missing operator/property) pointing into it."""
    found = [block for block in re.split(r"(?=Traceback \(most recent call last\))", stderr)
             if block.startswith("Traceback") and "mocap_ik" in block]
    lines = stderr.splitlines()
    for line, following in zip(lines, lines[1:] + [""]):
        if line.startswith("rna_uiItem") and ("mocap_ik" in line or "mocap_ik" in following):
            found.append(f"{line} ({following.strip()})")
    return found


def _check_png(path: Path) -> tuple[int, int]:
    """Load the PNG with Blender itself; it must be a real picture, not one flat colour."""
    import bpy
    import numpy as np

    image = bpy.data.images.load(str(path), check_existing=False)
    try:
        width, height = image.size
        channels = image.channels
        pixels = np.empty(width * height * channels, dtype=np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    rgb = pixels.reshape(-1, channels)[:, :3]
    assert rgb.std(axis=0).max() > 0.02, "the screenshot is a single flat colour"
    assert len(np.unique((rgb * 255).astype(np.uint8), axis=0)) > 16, "the screenshot has almost no colours"
    return width, height


@requires_blender_and_xvfb
def test_sidebar_panel_draws_and_screenshots(tmp_path):
    zpath = build_legacy_zip(tmp_path / "dist")
    user = tmp_path / "user"
    user.mkdir()
    png = tmp_path / "shot" / "ui_panel.png"
    cmd = ["xvfb-run", "-a", "-f", str(tmp_path / "Xauthority"), "-s", f"-screen 0 {SCREEN}",
           blender_binary(), "--factory-startup", "--enable-event-simulate", "--python-exit-code", "1",
           "--python", str(ROOT / "tools" / "ui_screenshot.py"), "--",
           "--zip", str(zpath), "--out", str(png), "--bvh", str(ROOT / "sample_bvh" / "trial001_like_reach.bvh"),
           "--bake", "--select-target", "--ui-scale", "1.0", "--sidebar-width", "230", "--timeout", str(TIMEOUT - 30)]
    code, out, err = run_windowed(cmd, windowed_env(user), TIMEOUT, "ui_screenshot")
    report_path = png.with_suffix(".json")
    assert report_path.exists(), f"no report (exit {code})\n{out[-2000:]}\n{err[-3000:]}"
    report = json.loads(report_path.read_text())
    detail = json.dumps(report, indent=1)[-4000:] + "\n--- stderr ---\n" + err[-3000:]
    assert code == 0 and report["exit_code"] == 0 and not report["errors"], detail
    # The target Empty is the active object: every panel still draws, for the armature it belongs to.
    assert report["active"].endswith("_hand_target"), detail
    for name in PANELS:
        assert report["draw_calls"][name] >= 1, f"{name}.draw() never ran\n{detail}"
    assert abs(report["sidebar_width"] - 230) <= 12, f"not the default sidebar width\n{detail}"
    assert not report["draw_errors"], detail
    assert not _ui_errors(err), "\n\n".join(_ui_errors(err))
    assert list(user.rglob("mocap_ik/__init__.py")), f"the add-on was not installed under {user}"
    width, height = _check_png(png)
    assert width > 200 and height > 200, (width, height)
    assert (width, height) == (report["png"]["width"], report["png"]["height"])
