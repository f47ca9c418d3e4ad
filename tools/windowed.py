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


class Steps:
    """A timer-driven windowed check (``bpy.app.timers``): one step of ``self.steps`` per call, ``tick`` seconds
    apart; a step that returns False is called again on the next tick, any other result moves on. Records the
    steps and the checks in the report; every way out (done, ``args.timeout``, an exception) writes it."""

    name = "check"
    tick = 0.2

    def __init__(self, args: Any, report: dict[str, Any]) -> None:
        self.args, self.report = args, report
        self.start = time.monotonic()
        self.steps: list[Callable[[], Any]] = []
        self.ticks = 0

    def check(self, name: str, ok: bool, detail: Any = "") -> None:
        self.report["checks"].append({"name": name, "ok": bool(ok), "detail": detail if not ok else ""})

    def where(self) -> str:
        """Where a timeout happened, for its message (empty, or e.g. ``" in round 3"``)."""
        return ""

    def __call__(self) -> float | None:
        try:
            if time.monotonic() - self.start > self.args.timeout:
                self.report["errors"].append(f"timed out after {self.args.timeout:.0f} s{self.where()}")
                return self.finish(2)
            if not self.steps:
                return self.finish(0 if all(c["ok"] for c in self.report["checks"]) and not self.report["errors"]
                                   else 1)
            step = self.steps[0]
            self.ticks += 1
            if step() is not False:
                self.steps.pop(0)
                self.report["steps"].append([step.__name__, round(time.monotonic() - self.start, 2)])
                self.ticks = 0
            return self.tick
        except Exception:
            self.report["errors"].append(traceback.format_exc())
            return self.finish(1)

    def finish(self, code: int) -> None:
        exit_with_report(self.args.out, self.report, code, self.name)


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
