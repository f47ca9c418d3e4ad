# SPDX-License-Identifier: GPL-3.0-or-later
"""Screenshot of the Mocap IK sidebar panel, taken by a real (windowed) Blender under Xvfb.

    BLENDER_USER_RESOURCES=$(mktemp -d) xvfb-run -a -s "-screen 0 1600x1600x24" \
        blender --factory-startup --enable-event-simulate --python-exit-code 1 --python tools/ui_screenshot.py \
        -- --zip ZIP --out PNG [--bvh FILE] [--bake [--placement PATH|HAND] [--lift M]] [--select-target]
        [--crop sidebar|area|window] [--ui-scale 1.5] [--sidebar-width 230]

The zip is installed into the throwaway ``BLENDER_USER_RESOURCES``. The script enables the add-on, imports
the BVH (or builds a small SNU-named armature), optionally adds a target and bakes (and makes the target
active), maximizes the 3D View, opens its sidebar on the "Mocap IK" tab, sets its width (230 px at UI
scale 1 is Blender's default), waits for the panels to draw, saves the screenshot and writes ``PNG.json``:
how often each panel's ``draw()`` ran and the exceptions it raised. Exit code 0 when every panel drew
without an error, 1 otherwise, 2 on timeout. ``tools/ui_screenshot.sh`` wraps it all.

Blender 3.4 has neither ``Region.active_panel_category`` nor a writable region width, so both are done
the way a user would, with simulated events (hence ``--enable-event-simulate``): the wheel over the tab
strip until our main panel draws, and a drag of the sidebar's edge.
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import windowed  # noqa: E402  (tools/windowed.py, shared with undo_check.py)

CATEGORY = "Mocap IK"
#: the panels open at first (the Solver settings start closed, below Bake and the Edits)
PANELS = ("VIEW3D_PT_mocap_ik", "VIEW3D_PT_mocap_ik_solve", "VIEW3D_PT_mocap_ik_edits")
TICK = 0.25  # seconds between timer steps
DRAG_OFFSETS = (0, -1, 1, -2, 2, -4, 4)  # pixels around the computed edge of the sidebar
MAX_ERRORS = 20  # draw() exceptions kept in the report (a broken panel raises on every redraw)
MAX_TABS = 8  # wheel events in each direction before giving up on finding the tab
SNU_ARM = (("thorax", None, (0, 0, 1.2), (0, 0, 1.45)), ("lclavicle", "thorax", (0, 0, 1.45), (0.15, 0, 1.5)),
           ("lhumerus", "lclavicle", (0.15, 0, 1.5), (0.45, 0, 1.5)),
           ("lradius", "lhumerus", (0.45, 0, 1.5), (0.7, 0, 1.5)), ("lhand", "lradius", (0.7, 0, 1.5), (0.8, 0, 1.5)))


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Arguments after Blender's ``--``."""
    parser = argparse.ArgumentParser(prog="ui_screenshot.py")
    parser.add_argument("--zip", required=True, type=Path, help="legacy add-on zip to install")
    parser.add_argument("--out", required=True, type=Path, help="PNG to write (the report goes to PNG.json)")
    parser.add_argument("--bvh", type=Path, help="BVH clip to import (default: build a small armature)")
    parser.add_argument("--crop", choices=("sidebar", "area", "window"), default="sidebar")
    parser.add_argument("--ui-scale", type=float, default=1.5)
    parser.add_argument("--timeout", type=float, default=90.0,
                        help="seconds before giving up (a watchdog thread kills Blender 10 s later)")
    parser.add_argument("--bake", action="store_true", help="add a target and bake, so the bake report shows")
    parser.add_argument("--placement", choices=("PATH", "HAND"), default="PATH",
                        help="Add Target's placement before the bake (HAND: a target that stands still)")
    parser.add_argument("--lift", type=float, default=0.03,
                        help="metres the target is raised before the bake (1.0 with HAND: most frames fail, "
                             "the longest report)")
    parser.add_argument("--select-target", action="store_true",
                        help="make the target Empty the active object (the panels must show its armature)")
    parser.add_argument("--sidebar-width", type=int, default=230,
                        help="sidebar width in unscaled UI pixels (Blender's default is about 230)")
    return parser.parse_args(argv[argv.index("--") + 1:] if "--" in argv else [])


class Recorder:
    """Counts the draw() calls of our panel classes and keeps the exceptions they raise."""

    def __init__(self) -> None:
        self.calls: dict[str, int] = {name: 0 for name in PANELS}
        self.errors: list[dict[str, str]] = []
        self.error_count = 0

    def wrap(self, cls: type) -> None:
        """Replace ``cls.draw`` by a recording wrapper (Blender looks the method up at each call)."""
        original = cls.draw
        name = cls.__name__

        def draw(panel: bpy.types.Panel, context: bpy.types.Context) -> None:
            self.calls[name] += 1
            try:
                original(panel, context)
            except Exception as err:
                self.error_count += 1
                if len(self.errors) < MAX_ERRORS:
                    self.errors.append({"panel": name, "error": repr(err), "traceback": traceback.format_exc()})
                raise

        cls.draw = draw


def build_armature(context: bpy.types.Context) -> bpy.types.Object:
    """A five-bone left arm with SNU bone names, for when no BVH is given."""
    arm = bpy.data.armatures.new("snu_arm")
    obj = bpy.data.objects.new("snu_arm", arm)
    context.collection.objects.link(obj)
    context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for name, parent, head, tail in SNU_ARM:
        bone = arm.edit_bones.new(name)
        bone.head, bone.tail = head, tail
        if parent:
            bone.parent = arm.edit_bones[parent]
            bone.use_connect = True
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def setup_scene(context: bpy.types.Context, bvh: Path | None) -> bpy.types.Object:
    """Empty the startup scene, then import the clip (or build an armature) and make it active."""
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    if bvh is not None:
        result = bpy.ops.mocap_ik.import_bvh(filepath=str(bvh))
        if result != {'FINISHED'}:
            raise RuntimeError(f"mocap_ik.import_bvh returned {result}")
        obj = context.view_layer.objects.active
    else:
        obj = build_armature(context)
    if obj is None or obj.type != 'ARMATURE':
        raise RuntimeError(f"no active armature after the import: {obj!r}")
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


def bake(obj: bpy.types.Object, placement: str, lift: float) -> list[str]:
    """Add a target, raise it by ``lift`` metres and bake the scene's range with the thorax chain.

    ``PATH``: the target is keyed along the hand's path (lifted 3 cm: an edit the bake reaches);
    ``HAND``: it stays where the hand is on the first frame. Returns the operator results.
    """
    chains = obj.mocap_ik.bl_rna.properties["chain"].enum_items.keys()
    if "THORAX" in chains:
        obj.mocap_ik.chain = "THORAX"
    results = [bpy.ops.mocap_ik.add_target(placement=placement)]
    obj.mocap_ik.target.delta_location = (0.0, 0.0, lift)  # on top of the keys, if any
    results.append(bpy.ops.mocap_ik.bake())
    if hasattr(bpy.ops.mocap_ik, "add_edit"):  # one pin in the edit stack, so its list draws a row
        scene = bpy.context.scene
        results.append(bpy.ops.mocap_ik.add_edit(frame_start=scene.frame_start, frame_end=scene.frame_start + 40))
    if any(r != {'FINISHED'} for r in results):
        raise RuntimeError(f"add_target/bake returned {results}")
    return [sorted(r)[0] for r in results]


def view3d(screen: bpy.types.Screen) -> tuple[bpy.types.Area, bpy.types.Region, bpy.types.Region]:
    """The largest 3D View area of the screen, its main region and its sidebar region."""
    area = max((a for a in screen.areas if a.type == 'VIEW_3D'), key=lambda a: a.width * a.height)
    regions = {r.type: r for r in area.regions}
    return area, regions['WINDOW'], regions['UI']


class Shooter:
    """Timer-driven steps: show the sidebar, pick our tab, wait for the draws, screenshot, quit."""

    def __init__(self, args: argparse.Namespace, recorder: Recorder, report: dict[str, Any]) -> None:
        self.args, self.recorder, self.report = args, recorder, report
        self.start = time.monotonic()
        self.step: Callable[[], float | None] = self.maximize
        self.ticks = 0
        self.wheel_events = 0
        self.drag_attempt = 0
        self.drag_end = 0

    def __call__(self) -> float | None:
        """The bpy.app.timers callback: one step per call; never lets an exception escape."""
        try:
            if time.monotonic() - self.start > self.args.timeout:
                self.report["errors"].append(f"timed out after {self.args.timeout:.0f} s in {self.step.__name__}")
                return self.finish(2)
            # Redraw only the sidebar: a software-GL redraw of the 3D viewport costs about a second.
            view3d(bpy.context.window.screen)[2].tag_redraw()
            self.ticks += 1
            step = self.step
            delay = step()
            if self.step is not step:
                self.report["steps"].append([self.step.__name__, round(time.monotonic() - self.start, 2)])
            return delay
        except Exception:
            self.report["errors"].append(traceback.format_exc())
            try:  # a picture of the failure helps more than the traceback alone
                save_screenshot(self.args.out, "window", self.report)
            except Exception:
                self.report["errors"].append(traceback.format_exc())
            return self.finish(1)

    def maximize(self) -> float:
        """Maximize the 3D View (Ctrl Space) so the sidebar gets the window's full height."""
        win = bpy.context.window
        area, _win, _ui = view3d(win.screen)
        with bpy.context.temp_override(window=win, screen=win.screen, area=area):
            bpy.ops.screen.screen_full_area()
        self.step = self.show_sidebar
        return TICK

    def show_sidebar(self) -> float:
        area, window_region, _ui = view3d(bpy.context.window.screen)
        area.spaces.active.show_region_ui = True
        with bpy.context.temp_override(window=bpy.context.window, area=area, region=window_region):
            bpy.ops.view3d.view_selected()
        self.step, self.ticks = self.wait_sidebar, 0
        return TICK

    def wait_sidebar(self) -> float:
        _area, _win, ui = view3d(bpy.context.window.screen)
        if ui.width > 1 and self.ticks >= 3:
            self.step, self.ticks = self.pick_tab, 0
            self.report["sidebar_width_before"] = ui.width
        return TICK

    def widen(self) -> float:
        """Drag the sidebar's left edge to the wanted width (Blender 3.4 has no API for a region's width).

        The edge's action zone sits ``0.4 * widget_unit`` inside an overlapping region (``region_azone_edge``);
        a drag that leaves the width unchanged is retried a pixel or two to either side.
        """
        _area, _win, ui = view3d(bpy.context.window.screen)
        target = int(self.args.sidebar_width * self.args.ui_scale)
        close = abs(ui.width - target) <= target * 0.05
        done = close or self.drag_attempt >= len(DRAG_OFFSETS)
        if self.ticks == 1 and done:  # only between drags: a drag ends with its button release
            self.report["sidebar_width"] = ui.width
            if not close:
                self.report["warnings"].append(f"sidebar is {ui.width} px wide, wanted {target} px")
            self.step, self.ticks = self.settle, 0
            return TICK
        win = bpy.context.window
        system = bpy.context.preferences.system
        widget_unit = round(18 * system.ui_scale) + 2 * int(system.pixel_size)
        x = ui.x + int(0.4 * widget_unit) + DRAG_OFFSETS[self.drag_attempt]
        y = ui.y + ui.height - 4 * widget_unit  # inside our main panel: an overlapping region is only hit there
        moves = 2
        if self.ticks == 1:
            win.event_simulate(type='MOUSEMOVE', value='NOTHING', x=x, y=y)
        elif self.ticks == 2:
            win.event_simulate(type='LEFTMOUSE', value='PRESS', x=x, y=y)
        elif self.ticks < 3 + moves:
            self.drag_end = x - (target - ui.width) * (self.ticks - 2) // moves
            win.event_simulate(type='MOUSEMOVE', value='NOTHING', x=self.drag_end, y=y)
        elif self.ticks == 3 + moves:
            win.event_simulate(type='LEFTMOUSE', value='RELEASE', x=self.drag_end, y=y)
        elif self.ticks > 4 + moves:
            self.drag_attempt += 1
            self.ticks = 0
        return TICK / 3

    def pick_tab(self) -> float:
        """Scroll the tab strip one tab at a time until our main panel draws (it only draws when its tab is on)."""
        if self.recorder.calls[PANELS[0]] > 0:
            self.step, self.ticks = self.widen, 0
            return TICK
        if self.wheel_events >= 2 * MAX_TABS:
            raise RuntimeError(f"the {CATEGORY!r} tab never became active after {self.wheel_events} wheel events")
        _area, _win, ui = view3d(bpy.context.window.screen)
        win = bpy.context.window
        # The tab strip runs along the sidebar's right edge; no button lives there, so the wheel switches tabs.
        x, y = ui.x + ui.width - max(4, int(8 * self.args.ui_scale)), ui.y + ui.height // 2
        win.event_simulate(type='MOUSEMOVE', value='NOTHING', x=x, y=y)
        # The wheel does not wrap around: scroll down through the tabs first, then back up.
        wheel = 'WHEELDOWNMOUSE' if self.wheel_events < MAX_TABS else 'WHEELUPMOUSE'
        win.event_simulate(type=wheel, value='PRESS', x=x, y=y)
        self.wheel_events += 1
        return TICK * 2

    def settle(self) -> float:
        """Let a few more redraws happen so the sub-panels draw too, then take the picture."""
        if self.ticks < 4:
            return TICK
        self.step = self.shoot
        return TICK

    def shoot(self) -> None:
        self.report["draw_calls"] = dict(self.recorder.calls)
        self.report["sidebar_wheel_events"] = self.wheel_events
        save_screenshot(self.args.out, self.args.crop, self.report)
        ok = all(self.recorder.calls[name] > 0 for name in PANELS) and not self.recorder.errors
        return self.finish(0 if ok and not self.report["errors"] else 1)

    def finish(self, code: int) -> None:
        finish(self.args.out, self.report, self.recorder, code)


def save_screenshot(out: Path, crop: str, report: dict[str, Any]) -> None:
    """Screenshot the window, then crop it to the sidebar or the 3D View area (window coords, bottom-left)."""
    import numpy as np

    out.parent.mkdir(parents=True, exist_ok=True)
    full = out.with_name(out.stem + "_window.png")
    win = bpy.context.window
    area, _win, ui = view3d(win.screen)
    with bpy.context.temp_override(window=win, screen=win.screen, area=area):
        bpy.ops.screen.screenshot(filepath=str(full), check_existing=False)
    image = bpy.data.images.load(str(full), check_existing=False)
    width, height = image.size
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(height, width, 4)
    bpy.data.images.remove(image)
    if crop == "window":
        box = (0, 0, width, height)
    else:
        rect = ui if crop == "sidebar" else area
        # The screenshot may be the window's pixel size; scale region coords if it differs.
        sx, sy = width / win.width, height / win.height
        box = (int(rect.x * sx), int(rect.y * sy), int((rect.x + rect.width) * sx), int((rect.y + rect.height) * sy))
    x0, y0, x1, y1 = box
    part = np.ascontiguousarray(pixels[y0:y1, x0:x1])
    shot = bpy.data.images.new("mocap_ik_shot", x1 - x0, y1 - y0, alpha=True)
    shot.pixels.foreach_set(part.ravel())
    shot.filepath_raw = str(out)
    shot.file_format = 'PNG'
    shot.save()
    bpy.data.images.remove(shot)
    if crop != "window" and full.exists():
        full.unlink()
    report["png"] = {"path": str(out), "width": x1 - x0, "height": y1 - y0, "crop": crop, "window": [width, height]}


def finish(out: Path, report: dict[str, Any], recorder: Recorder | None, code: int) -> None:
    """Add the draw records to the report, write it next to the PNG and leave Blender with ``code``."""
    if recorder is not None:
        report["draw_calls"] = dict(recorder.calls)
        report["draw_errors"] = list(recorder.errors)
        report["draw_error_count"] = recorder.error_count
    windowed.exit_with_report(out.with_suffix(".json"), report, code, "ui_screenshot")


def main() -> None:
    """Set everything up now, then let the timer take over once the window is drawn."""
    args = parse_args(sys.argv)
    args.out = args.out.resolve()
    report: dict[str, Any] = {"_start": time.monotonic(), "blender": bpy.app.version_string,
                              "errors": [], "warnings": [], "steps": []}
    windowed.start_watchdog(args.timeout + 10, report, lambda code: finish(args.out, report, None, code))
    recorder = Recorder()
    try:
        if "event_simulate" not in bpy.types.Window.bl_rna.functions or not bpy.app.use_event_simulate:
            raise RuntimeError("run Blender with --enable-event-simulate (the sidebar tab is chosen by wheel events)")
        windowed.install_addon(args.zip.resolve())
        for name in PANELS:
            recorder.wrap(getattr(bpy.types, name))
        bpy.context.preferences.view.ui_scale = args.ui_scale
        bpy.context.preferences.view.show_splash = False  # a popup would take the simulated events
        obj = setup_scene(bpy.context, args.bvh.resolve() if args.bvh else None)
        report["armature"] = {"name": obj.name, "bones": len(obj.data.bones)}
        if args.bake:
            report["bake"] = bake(obj, args.placement, args.lift)
        if args.select_target:
            target = obj.mocap_ik.target
            if target is None:
                raise RuntimeError("--select-target needs a target (use --bake)")
            obj.select_set(False)
            target.select_set(True)
            bpy.context.view_layer.objects.active = target
            report["active"] = target.name
    except Exception:
        report["errors"].append(traceback.format_exc())
        finish(args.out, report, recorder, 1)
    bpy.app.timers.register(Shooter(args, recorder, report), first_interval=TICK)


main()
