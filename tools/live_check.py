# SPDX-License-Identifier: GPL-3.0-or-later
"""A first session in a real (windowed) Blender under Xvfb: live follow over the timeline, the Empty active.

    BLENDER_USER_RESOURCES=$(mktemp -d) xvfb-run -a -s "-screen 0 1280x1024x24" \\
        blender --factory-startup --python-exit-code 1 --python tools/live_check.py \\
        -- --zip ZIP --bvh FILE --out REPORT.json [--timeout 120]

Installs the zip, imports the clip (the scene takes the file's 120 fps), puts a target on the hand's
path 3 cm higher (``delta_location``: the bake reaches it on every frame), turns Live on and changes the
frame the ways a user does: ``screen.frame_offset`` (Up/Down Arrow), ``anim.change_frame`` in the
timeline (a scrub), playback (``screen.animation_play``, then stop), and as a script's timer does (both
operators called plainly, without an undo push, twice in one call). After each, once Blender has
finished the frame change, the hand must be on the target. Then, with the Empty active (the user
selected it to move it): Solve Frame and Bake run on its armature, the Bake's redo panel holds the real
range, and one undo hides the bake's report. (ui_screenshot.py --select-target shows that the panels
draw the armature's chain and buttons with the Empty active.)

Every step runs from ``bpy.app.timers`` (one per tick; the event loop runs in between), operators with
a window/area/region override and ``undo=True`` as a click would. Writes a JSON report (each check with
ok/detail, the hand's error over playback) and exits 0 when every check passed, 1 otherwise, 2 on
timeout; a watchdog thread exits 10 s after ``--timeout`` even if the main loop hangs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import windowed  # noqa: E402  (tools/windowed.py, shared with ui_screenshot.py and undo_check.py)

SETTLE_TICKS = 3  # ticks after a frame change before the hand is measured (Blender redraws in between)
LIFT = 0.03  # metres the target sits above the hand's path
TOLERANCE_MM = 0.05  # the hand on the target (the solver's tolerance is 0.01 mm)


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Arguments after Blender's ``--``."""
    parser = argparse.ArgumentParser(prog="live_check.py")
    parser.add_argument("--zip", required=True, type=Path, help="legacy add-on zip to install")
    parser.add_argument("--bvh", required=True, type=Path, help="BVH clip to import")
    parser.add_argument("--out", required=True, type=Path, help="JSON report to write")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds before giving up")
    return parser.parse_args(argv[argv.index("--") + 1:] if "--" in argv else [])


def override(area_type: str = 'VIEW_3D') -> dict[str, Any]:
    """Window, screen, the largest area of ``area_type`` and its main region."""
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == area_type), key=lambda a: a.width * a.height)
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return {"window": win, "screen": win.screen, "area": area, "region": region}


def call(op: Callable, *args: Any, area_type: str = 'VIEW_3D', **kwargs: Any) -> set[str]:
    """Run ``op`` with the override and ``undo=True`` (pushes an undo step like a UI click)."""
    with bpy.context.temp_override(**override(area_type)):
        return op('EXEC_DEFAULT', True, *args, **kwargs)


class Checker(windowed.Steps):
    """Live follow through frame changes, playback, a selected target and undo (``windowed.Steps``)."""

    name = "live_check"
    tick = 0.25

    def __init__(self, args: argparse.Namespace, report: dict[str, Any]) -> None:
        super().__init__(args, report)
        self.steps: list[Callable[[], bool]] = [
            self.do_import, self.add_target, self.live_on, self.settle("live on, frame 30"),
            self.frame_offset, self.settle("screen.frame_offset +30"),
            self.change_frame, self.settle("anim.change_frame 200 (timeline)"),
            self.script_offset, self.settle("a script's timer: screen.frame_offset +1 twice"),
            self.script_change, self.settle("a script's timer: anim.change_frame 150"),
            self.script_steps, self.wait_steps, self.settle("a script's own timer: 20 frame steps, 0.02 s apart"),
            self.play, self.during_playback, self.stop, self.settle("playback stopped"),
            self.select_target, self.solve_with_target_active, self.bake_with_target_active,
            self.undo_bake, self.after_undo]
        self.saved: dict[str, Any] = {}

    # --- helpers ---
    def armature(self) -> bpy.types.Object:
        return bpy.data.objects[self.saved["armature"]]

    def hand_error_mm(self) -> float:
        obj = self.armature()
        target = obj.mocap_ik.target
        hand = obj.pose.bones[self.saved["hand"]]
        return (obj.matrix_world @ hand.tail - target.matrix_world.translation).length * 1000.0

    def settle(self, what: str) -> Callable[[], bool]:
        """A step: wait a few ticks (redraws, the live-follow timer), then the hand must be on the target."""
        def step() -> bool:
            if self.ticks < SETTLE_TICKS:
                return False
            err = self.hand_error_mm()
            frame = bpy.context.scene.frame_current
            self.report["errors_mm"][what] = [frame, round(err, 5)]
            self.check(f"{what}: the hand is on the target (frame {frame})", err < TOLERANCE_MM, f"{err:.3f} mm")
            return True

        step.__name__ = f"settle: {what}"
        return step

    # --- steps ---
    def do_import(self) -> bool:
        scene = bpy.context.scene
        # Software GL under Xvfb: a solid, overlaid viewport costs seconds per redraw; the checks need none of it.
        space = override()["area"].spaces.active
        space.shading.type = 'WIREFRAME'
        space.overlay.show_overlays = False
        for obj in list(bpy.data.objects):
            bpy.data.objects.remove(obj)
        result = call(bpy.ops.mocap_ik.import_bvh, filepath=str(self.args.bvh))
        self.check("import finished", result == {'FINISHED'}, sorted(result))
        obj = bpy.context.view_layer.objects.active
        self.saved["armature"] = obj.name
        rate = [scene.render.fps, scene.render.fps_base]
        self.check("import: the scene plays at the file's 120 fps", rate == [120, 1.0], rate)
        obj.mocap_ik.chain = 'THORAX'
        self.saved["hand"] = obj.mocap_ik.chain_bones[-1].bone
        scene.frame_set(30)
        return True

    def add_target(self) -> bool:
        result = call(bpy.ops.mocap_ik.add_target, placement='PATH')
        self.check("add_target (along the hand's path) finished", result == {'FINISHED'}, sorted(result))
        target = self.armature().mocap_ik.target
        target.delta_location = (0.0, 0.0, LIFT)  # on top of its keys: off the original hand path
        self.saved["target"] = target.name
        return True

    def live_on(self) -> bool:
        self.armature().mocap_ik.use_live = True
        return True

    def frame_offset(self) -> bool:
        result = call(bpy.ops.screen.frame_offset, delta=30)
        self.check("screen.frame_offset finished", result == {'FINISHED'}, sorted(result))
        return True

    def change_frame(self) -> bool:
        result = call(bpy.ops.anim.change_frame, frame=200, area_type='DOPESHEET_EDITOR')
        self.check("anim.change_frame finished", result == {'FINISHED'}, sorted(result))
        return True

    def script_offset(self) -> bool:
        """A script's timer steps the frame twice in one call, without an undo push (no click)."""
        for _ in range(2):
            with bpy.context.temp_override(**override()):
                result = bpy.ops.screen.frame_offset(delta=1)
        self.check("a script's screen.frame_offset finished", result == {'FINISHED'}, sorted(result))
        return True

    def script_change(self) -> bool:
        with bpy.context.temp_override(**override('DOPESHEET_EDITOR')):
            result = bpy.ops.anim.change_frame(frame=150)
        self.check("a script's anim.change_frame finished", result == {'FINISHED'}, sorted(result))
        return True

    def script_steps(self) -> bool:
        """A script registers its own timer that steps the frame 20 times, 0.02 s apart (a custom playback)."""
        self.saved["steps"] = 0

        def step() -> float | None:
            with bpy.context.temp_override(**override()):
                bpy.ops.screen.frame_offset(delta=1)
            self.saved["steps"] += 1
            return 0.02 if self.saved["steps"] < 20 else None

        bpy.app.timers.register(step, first_interval=0.0)
        return True

    def wait_steps(self) -> bool:
        return self.saved["steps"] >= 20

    def play(self) -> bool:
        self.saved["play_from"] = bpy.context.scene.frame_current
        result = call(bpy.ops.screen.animation_play)
        self.check("playback started", result == {'FINISHED'}, sorted(result))
        self.report["playback_mm"] = []
        return True

    def during_playback(self) -> bool:
        """Record the hand's error on the frames the ticks land on (figures only: drawing speed varies)."""
        playing = bpy.context.window_manager.windows[0].screen.is_animation_playing
        self.report["playback_mm"].append([bpy.context.scene.frame_current, round(self.hand_error_mm(), 4), playing])
        return self.ticks >= 6

    def stop(self) -> bool:
        screen = bpy.context.window_manager.windows[0].screen
        self.check("still playing before the stop", screen.is_animation_playing)
        call(bpy.ops.screen.animation_cancel, restore_frame=False)  # returns PASS_THROUGH, stopped or not
        self.check("playback stopped", not screen.is_animation_playing)
        frame = bpy.context.scene.frame_current
        self.check("playback moved the frame", frame != self.saved["play_from"], frame)
        return True

    def select_target(self) -> bool:
        layer = bpy.context.view_layer
        target = bpy.data.objects[self.saved["target"]]
        for obj in layer.objects:
            obj.select_set(False)
        target.select_set(True)
        layer.objects.active = target
        self.armature().mocap_ik.use_live = False
        return True

    def solve_with_target_active(self) -> bool:
        bpy.context.scene.frame_set(100)
        result = call(bpy.ops.mocap_ik.solve_frame)
        self.check("the Empty active: Solve Frame runs on its armature", result == {'FINISHED'}, sorted(result))
        return True

    def bake_with_target_active(self) -> bool:
        obj = self.armature()
        scene = bpy.context.scene
        result = call(bpy.ops.mocap_ik.bake)
        self.check("the Empty active: Bake runs on its armature", result == {'FINISHED'}, sorted(result))
        self.check("the bake's action is assigned", obj.animation_data.action == obj.mocap_ik.baked_action)
        report = obj.mocap_ik.last_bake
        self.check("the bake reached the lifted target on every frame", report.converged == report.frames > 0,
                   [report.converged, report.frames])
        last = bpy.context.window_manager.operators[-1] if bpy.context.window_manager.operators else None
        shown = None if last is None else [last.bl_idname, last.properties.frame_start, last.properties.frame_end]
        self.check("the Bake's redo panel shows the real range", shown == ["MOCAP_IK_OT_bake", scene.frame_start,
                                                                             scene.frame_end], shown)
        panels = sys.modules[f"{windowed.ADDON}.panels"]
        self.check("the bake's report shows", panels.report_is_current(obj))
        return True

    def undo_bake(self) -> bool:
        with bpy.context.temp_override(**override()):
            result = bpy.ops.ed.undo()
        self.check("undo finished", result == {'FINISHED'}, sorted(result))
        return True

    def after_undo(self) -> bool:
        obj = self.armature()
        panels = sys.modules[f"{windowed.ADDON}.panels"]
        self.check("one undo: the bake's report is gone with the bake", not panels.report_is_current(obj),
                   getattr(obj.animation_data.action, "name", None))
        return True


def main() -> None:
    """Install the add-on now; the checks run from a timer once the window exists."""
    args = parse_args(sys.argv)
    args.out = args.out.resolve()
    args.bvh = args.bvh.resolve()
    windowed.run_checks("live_check", args, lambda report: Checker(args, report), errors_mm={})


main()
