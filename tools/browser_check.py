# SPDX-License-Identifier: GPL-3.0-or-later
"""A failed import, then the file browser again, in a real (windowed) Blender under Xvfb, many times over.

    BLENDER_USER_RESOURCES=$(mktemp -d) xvfb-run -a -s "-screen 0 1280x1024x24" \\
        blender --factory-startup --python-exit-code 1 --python tools/browser_check.py \\
        -- --zip ZIP --bvh FILE --out REPORT.json [--rounds 20] [--timeout 240]

A first-session report once saw Blender end with a segfault (exit 139, empty backtrace) when the file browser
was opened again right after a failed import. Each round here does what that user did: File > Import with a bad
file (the error is reported, the scene stays as it was), then *Import BVH* from the sidebar again (the file
browser opens, ``INVOKE_DEFAULT`` as a click), the good clip picked in it and *Import* pressed
(``file.execute`` in the browser's area): the armature is there. Then the next round, on a scene emptied
again. Every step runs from ``bpy.app.timers`` (one per tick; Blender draws the browser in between).

Writes a JSON report (each check with ok/detail) and exits 0 when every check passed, 1 otherwise, 2 on
timeout; a watchdog exits 10 s after ``--timeout`` if the main loop hangs. A crash ends Blender without a
report: the test says so with the exit status.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import windowed  # noqa: E402  (tools/windowed.py)

BAD = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Zrotation Xrotation Wrotation\n}\n"


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="browser_check.py")
    parser.add_argument("--zip", required=True, type=Path, help="legacy add-on zip to install")
    parser.add_argument("--bvh", required=True, type=Path, help="a good BVH clip to pick in the browser")
    parser.add_argument("--out", required=True, type=Path, help="JSON report to write")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--timeout", type=float, default=240.0, help="seconds before giving up")
    return parser.parse_args(argv[argv.index("--") + 1:] if "--" in argv else [])


def _override(area_type: str = 'VIEW_3D') -> dict[str, Any] | None:
    """The first window with an area of ``area_type``: window, screen, area and its main region."""
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == area_type:
                region = next(r for r in area.regions if r.type == 'WINDOW')
                return {"window": win, "screen": win.screen, "area": area, "region": region}
    return None


class Checker(windowed.Steps):
    """The rounds of a failed import and a good one through the file browser (``windowed.Steps``)."""

    name = "browser_check"

    def __init__(self, args: argparse.Namespace, report: dict[str, Any]) -> None:
        super().__init__(args, report)
        self.bad = Path(tempfile.mkdtemp(prefix="browser_check_")) / "bad.bvh"
        self.bad.write_text(BAD)
        self.steps: list[Callable[[], bool]] = []
        for _round in range(args.rounds):
            self.steps += [self.failed_import, self.open_browser, self.pick_and_import]
        self.round = 0
        self.saved: set[str] = set()

    def where(self) -> str:
        return f" in round {self.round}"

    def finish(self, code: int) -> None:
        self.report["rounds"] = self.round
        super().finish(code)

    def failed_import(self) -> bool:
        self.round += 1
        for obj in list(bpy.data.objects):
            bpy.data.objects.remove(obj)
        before = len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.actions)
        with bpy.context.temp_override(**_override()):
            try:
                result = bpy.ops.mocap_ik.import_bvh('EXEC_DEFAULT', True, filepath=str(self.bad))
            except RuntimeError as err:  # an operator error, as a script sees it
                result = {"ERROR: " + str(err).splitlines()[0][:120]}
        after = len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.actions)
        if self.round == 1:  # (the same every round: checked once, counted every round)
            self.check("the bad file is refused with its line", any("line" in r for r in result), sorted(result))
        self.check(f"round {self.round}: the failed import left the scene as it was", before == after,
                   [before, after])
        return True

    def open_browser(self) -> bool:
        if self.ticks == 1:
            with bpy.context.temp_override(**_override()):
                result = bpy.ops.mocap_ik.import_bvh('INVOKE_DEFAULT')
            if self.round == 1:
                self.check("Import BVH opens the file browser", result == {'RUNNING_MODAL'}, sorted(result))
            return False
        return _override('FILE_BROWSER') is not None or self.ticks > 50

    def pick_and_import(self) -> bool:
        """Pick the good clip and press Import; the import runs once the browser has closed (a later tick)."""
        arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
        if self.ticks == 1:
            where = _override('FILE_BROWSER')
            self.check(f"round {self.round}: the file browser is open", where is not None)
            if where is None:
                return True
            params = where["area"].spaces.active.params
            params.directory = str(self.args.bvh.parent).encode()
            params.filename = self.args.bvh.name
            with bpy.context.temp_override(**where):
                self.saved = bpy.ops.file.execute()
            return False
        if not arms and self.ticks < 50:
            return False
        self.check(f"round {self.round}: the good file imported from the browser",
                   self.saved == {'FINISHED'} and len(arms) == 1 and _override('FILE_BROWSER') is None,
                   [sorted(self.saved), len(arms)])
        return True


def main() -> None:
    """Install the add-on now; the checks run from a timer once the window exists."""
    args = parse_args(sys.argv)
    args.out, args.bvh = args.out.resolve(), args.bvh.resolve()
    windowed.run_checks("browser_check", args, lambda report: Checker(args, report))


main()
