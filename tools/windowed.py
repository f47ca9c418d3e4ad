# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared pieces of the scripts that drive a windowed Blender under Xvfb (ui_screenshot.py, undo_check.py).

Runs inside Blender; the scripts put this folder on ``sys.path`` before importing it.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import bpy

ADDON = "mocap_ik"


def install_addon(zip_path: Path, module: str = ADDON) -> None:
    """Install and enable the zip in the throwaway user dir given by BLENDER_USER_RESOURCES."""
    user = os.environ.get("BLENDER_USER_RESOURCES")
    if not user or not bpy.utils.resource_path('USER').startswith(user):
        raise RuntimeError("set BLENDER_USER_RESOURCES to a throwaway folder: the zip is installed there")
    bpy.ops.preferences.addon_install(filepath=str(zip_path), overwrite=True)
    bpy.ops.preferences.addon_enable(module=module)
    if module not in {a.module for a in bpy.context.preferences.addons}:
        raise RuntimeError(f"add-on {module!r} did not enable")


def exit_with_report(path: Path, report: dict[str, Any], code: int, name: str) -> None:
    """Write the JSON report and leave Blender with ``code`` (os._exit: Blender ignores SystemExit here)."""
    report["exit_code"] = code
    report["seconds"] = round(time.monotonic() - report.pop("_start", time.monotonic()), 2)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2))
    print(f"{name}: exit {code}, report {path}", flush=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def start_watchdog(seconds: float, report: dict[str, Any], finish: Callable[[int], None]) -> None:
    """Last resort if the main loop itself hangs: a thread that records it and calls ``finish(2)``."""
    def fire() -> None:
        report["errors"].append(f"watchdog: Blender's main loop did not finish within {seconds:.0f} s")
        finish(2)

    thread = threading.Timer(seconds, fire)
    thread.daemon = True
    thread.start()


def run_checks(name: str, args: Any, make_checker: Callable[[dict[str, Any]], Callable[[], float | None]],
               **fields: Any) -> None:
    """The start of a timer-driven windowed check (``args.out``, ``args.zip``, ``args.timeout``): its report (with
    ``fields``), a watchdog, the add-on installed (a window is needed), then ``make_checker(report)`` as the timer
    that runs the steps; every way out writes the report (``exit_with_report``)."""
    report: dict[str, Any] = {"_start": time.monotonic(), "blender": bpy.app.version_string,
                              "background": bpy.app.background, "checks": [], "errors": [], "steps": [], **fields}

    def finish(code: int) -> None:
        exit_with_report(args.out, report, code, name)

    start_watchdog(args.timeout + 10, report, finish)
    try:
        if bpy.app.background:
            raise RuntimeError("run Blender with a window (under xvfb-run)")
        install_addon(args.zip.resolve())
        bpy.context.preferences.view.show_splash = False
    except Exception:
        report["errors"].append(traceback.format_exc())
        finish(1)
    bpy.app.timers.register(make_checker(report), first_interval=1.0)
