# SPDX-License-Identifier: GPL-3.0-or-later
"""Undo and redo around import and bake, checked in a real (windowed) Blender under Xvfb.

    BLENDER_USER_RESOURCES=$(mktemp -d) xvfb-run -a -s "-screen 0 1280x1024x24" \
        blender --factory-startup --python-exit-code 1 --python tools/undo_check.py \
        -- --zip ZIP --bvh FILE --out REPORT.json [--timeout 90]

``bpy.ops.ed.undo()`` needs a window (it fails in ``--background``), and undo steps are only pushed
between event-loop iterations, so the steps run from ``bpy.app.timers``, one per tick, each operator
with a window/area/region override. Operators are called with ``undo=True`` (the third positional
argument of ``bpy.ops``), which pushes their undo step as a click in the UI does. The steps:

1. import the clip (the scene takes the file's fps) -> one undo: the armature and its action are gone,
   the scene's fps and frame range as before -> redo: back, same keys, the file's fps;
2. add a target, move it (own undo step), bake -> one undo: the original action is assigned again
   with identical keys, the baked action is not used, no error property -> redo: the baked action
   is back with the baked keys.
3. add an edit (a pin), bake the edits -> one undo: the previous bake and its report are back, the edit
   stays -> redo: the edits' keys and report are back.

Writes a JSON report (every check with ok/detail) and exits 0 when every check passed, 1 otherwise,
2 on timeout; a watchdog thread exits 10 s after ``--timeout`` even if the main loop hangs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import windowed  # noqa: E402  (tools/windowed.py, shared with ui_screenshot.py)

BAKE_RANGE = (1, 60)
ERROR_PROPERTY = "mocap_ik_error_mm"


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Arguments after Blender's ``--``."""
    parser = argparse.ArgumentParser(prog="undo_check.py")
    parser.add_argument("--zip", required=True, type=Path, help="legacy add-on zip to install")
    parser.add_argument("--bvh", required=True, type=Path, help="BVH clip to import")
    parser.add_argument("--out", required=True, type=Path, help="JSON report to write")
    parser.add_argument("--timeout", type=float, default=90.0, help="seconds before giving up")
    return parser.parse_args(argv[argv.index("--") + 1:] if "--" in argv else [])


def override() -> dict[str, Any]:
    """Window, screen, 3D View area and its main region: what ed.undo/redo and our operators need."""
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == 'VIEW_3D'), key=lambda a: a.width * a.height)
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return {"window": win, "screen": win.screen, "area": area, "region": region}


def call(op: Callable, *args: Any, **kwargs: Any) -> set[str]:
    """Run ``op`` with the window override and ``undo=True`` (pushes an undo step like a UI click)."""
    with bpy.context.temp_override(**override()):
        return op('EXEC_DEFAULT', True, *args, **kwargs)


def last_report(obj: bpy.types.Object) -> dict:
    """The values of the armature's stored bake report (``obj.mocap_ik.last_bake``), collections as lists."""
    def values(group) -> dict:
        out = {}
        for prop in group.bl_rna.properties:
            if prop.identifier == "rna_type":
                continue
            value = getattr(group, prop.identifier)
            out[prop.identifier] = [values(item) for item in value] if prop.type == 'COLLECTION' else value
        return out

    return values(obj.mocap_ik.last_bake)


def action_keys(obj: bpy.types.Object, action: bpy.types.Action | None) -> dict[str, list]:
    """Every F-curve of ``action`` for ``obj`` as ``{"path[index]": [[frame, value], ...]}``."""
    if action is None:
        return {}
    animation = sys.modules[f"{windowed.ADDON}.blender.animation"]
    return {f"{fc.data_path}[{fc.array_index}]": animation.read_curve(fc).tolist()
            for fc in animation.iter_fcurves(obj, action)}


class Checker(windowed.Steps):
    """Undo and redo of each step of import, bake and the edit stack (``windowed.Steps``; a tick apart, so the event
    loop runs and pushes undo steps in between)."""

    name = "undo_check"

    def __init__(self, args: argparse.Namespace, report: dict[str, Any]) -> None:
        super().__init__(args, report)
        self.steps: list[Callable[[], None]] = [
            self.do_import, self.undo, self.after_import_undo, self.redo, self.after_import_redo,
            self.add_target, self.move_target, self.bake, self.undo, self.after_bake_undo,
            self.redo, self.after_bake_redo,
            self.add_edit, self.bake_edits, self.undo, self.after_edits_undo, self.redo, self.after_edits_redo]
        self.saved: dict[str, Any] = {}

    # --- import ---
    def do_import(self) -> None:
        before = set(bpy.data.objects.keys())
        scene = bpy.context.scene
        self.saved["range_before"] = [scene.frame_start, scene.frame_end]
        self.saved["fps_before"] = [scene.render.fps, scene.render.fps_base]
        result = call(bpy.ops.mocap_ik.import_bvh, filepath=str(self.args.bvh))
        self.check("import finished", result == {'FINISHED'}, sorted(result))
        (name,) = set(bpy.data.objects.keys()) - before
        obj = bpy.data.objects[name]
        action = obj.animation_data.action
        self.saved.update(armature=name, action=action.name, keys=action_keys(obj, action),
                          objects=len(bpy.data.objects), actions=len(bpy.data.actions))
        self.check("import made an animated armature", obj.type == 'ARMATURE' and len(self.saved["keys"]) > 0)
        self.saved["fps_after"] = [scene.render.fps, scene.render.fps_base]
        self.check("import: the scene takes the file's fps (the default)",
                   self.saved["fps_after"] != self.saved["fps_before"], self.saved["fps_after"])

    def undo(self) -> None:
        with bpy.context.temp_override(**override()):
            result = bpy.ops.ed.undo()
        self.check(f"undo #{len(self.report['steps'])} finished", result == {'FINISHED'}, sorted(result))

    def redo(self) -> None:
        with bpy.context.temp_override(**override()):
            result = bpy.ops.ed.redo()
        self.check(f"redo #{len(self.report['steps'])} finished", result == {'FINISHED'}, sorted(result))

    def after_import_undo(self) -> None:
        s = self.saved
        self.check("undo import: the armature is gone", s["armature"] not in bpy.data.objects,
                   sorted(bpy.data.objects.keys()))
        self.check("undo import: its action is gone", s["action"] not in bpy.data.actions,
                   sorted(bpy.data.actions.keys()))
        self.check("undo import: object count as before", len(bpy.data.objects) == s["objects"] - 1,
                   len(bpy.data.objects))
        scene = bpy.context.scene
        self.check("undo import: the scene's frame range as before",
                   [scene.frame_start, scene.frame_end] == s["range_before"], [scene.frame_start, scene.frame_end])
        fps = [scene.render.fps, scene.render.fps_base]
        self.check("undo import: the scene's fps as before", fps == s["fps_before"], [fps, s["fps_before"]])

    def after_import_redo(self) -> None:
        s = self.saved
        obj = bpy.data.objects.get(s["armature"])
        self.check("redo import: the armature is back", obj is not None and obj.type == 'ARMATURE')
        if obj is None:
            return
        action = obj.animation_data.action if obj.animation_data else None
        self.check("redo import: its action is assigned", action is not None and action.name == s["action"],
                   getattr(action, "name", None))
        self.check("redo import: identical keys", action_keys(obj, action) == s["keys"])
        fps = [bpy.context.scene.render.fps, bpy.context.scene.render.fps_base]
        self.check("redo import: the scene plays at the file's fps again", fps == s["fps_after"], [fps, s["fps_after"]])
        self.check("redo import: counts as after the import",
                   (len(bpy.data.objects), len(bpy.data.actions)) == (s["objects"], s["actions"]))

    # --- bake ---
    def armature(self) -> bpy.types.Object:
        obj = bpy.data.objects[self.saved["armature"]]
        layer = bpy.context.view_layer
        if layer.objects.active != obj:
            layer.objects.active = obj
        return obj

    def add_target(self) -> None:
        self.armature()
        result = call(bpy.ops.mocap_ik.add_target)
        self.check("add_target finished", result == {'FINISHED'}, sorted(result))

    def move_target(self) -> None:
        target = self.armature().mocap_ik.target
        target.location.z += 0.03  # within reach of the left arm on the first frames
        self.saved["target_location"] = list(target.location)
        with bpy.context.temp_override(**override()):
            bpy.ops.ed.undo_push(message="Move target")

    def bake(self) -> None:
        obj = self.armature()
        original = obj.animation_data.action
        self.saved.update(original=original.name, original_keys=action_keys(obj, original),
                          actions_before_bake=sorted(bpy.data.actions.keys()))
        result = call(bpy.ops.mocap_ik.bake, frame_start=BAKE_RANGE[0], frame_end=BAKE_RANGE[1])
        self.check("bake finished", result == {'FINISHED'}, sorted(result))
        baked = obj.animation_data.action
        self.check("bake assigned a new action", baked is not None and baked.name != original.name)
        self.saved.update(baked=baked.name, baked_keys=action_keys(obj, baked),
                          report=last_report(obj))

    def after_bake_undo(self) -> None:
        s = self.saved
        obj = self.armature()
        action = obj.animation_data.action if obj.animation_data else None
        self.check("one undo: the original action is assigned", action is not None and action.name == s["original"],
                   getattr(action, "name", None))
        self.check("one undo: the original keys are identical", action_keys(obj, action) == s["original_keys"])
        baked = bpy.data.actions.get(s["baked"])
        self.check("one undo: the baked action is not used", baked is None or baked.users == 0,
                   None if baked is None else baked.users)
        self.check("one undo: actions as before the bake", sorted(bpy.data.actions.keys()) == s["actions_before_bake"],
                   sorted(bpy.data.actions.keys()))
        settings = obj.mocap_ik
        self.check("one undo: no baked/original action recorded",
                   settings.baked_action is None and settings.original_action is None,
                   [getattr(settings.baked_action, "name", None), getattr(settings.original_action, "name", None)])
        self.check("one undo: no error property", ERROR_PROPERTY not in obj.keys())
        target = settings.target
        self.check("one undo: the target is still there, moved (only the bake was undone)",
                   target is not None and list(target.location) == s["target_location"],
                   None if target is None else list(target.location))

    def after_bake_redo(self) -> None:
        s = self.saved
        obj = self.armature()
        action = obj.animation_data.action if obj.animation_data else None
        self.check("redo bake: the baked action is assigned", action is not None and action.name == s["baked"],
                   getattr(action, "name", None))
        self.check("redo bake: the baked keys are identical", action_keys(obj, action) == s["baked_keys"])
        settings = obj.mocap_ik
        self.check("redo bake: baked/original actions recorded",
                   getattr(settings.baked_action, "name", None) == s["baked"]
                   and getattr(settings.original_action, "name", None) == s["original"])
        self.check("redo bake: the report is back", last_report(obj) == s["report"])
        original = bpy.data.actions.get(s["original"])
        self.check("redo bake: the original keys are still intact",
                   original is not None and action_keys(obj, original) == s["original_keys"])


    # --- the edit stack ---
    def add_edit(self) -> None:
        obj = self.armature()
        for o in bpy.context.view_layer.objects:
            o.select_set(False)
        result = call(bpy.ops.mocap_ik.add_edit, frame_start=BAKE_RANGE[0], frame_end=BAKE_RANGE[0] + 40,
                      blend_in=5, blend_out=5)
        self.check("add_edit finished", result == {'FINISHED'}, sorted(result))
        self.saved.update(edits=len(obj.mocap_ik.edits), pin=obj.mocap_ik.edits[-1].target.name)

    def bake_edits(self) -> None:
        obj = self.armature()
        self.saved.update(before_edits=obj.animation_data.action.name,
                          before_edits_keys=action_keys(obj, obj.animation_data.action),
                          before_edits_report=last_report(obj))
        result = call(bpy.ops.mocap_ik.bake_edits)
        self.check("bake_edits finished", result == {'FINISHED'}, sorted(result))
        action = obj.animation_data.action
        self.saved.update(edits_baked_keys=action_keys(obj, action), edits_report=last_report(obj))

    def after_edits_undo(self) -> None:
        s = self.saved
        obj = self.armature()
        action = obj.animation_data.action if obj.animation_data else None
        self.check("one undo of bake_edits: the previous bake is back",
                   action is not None and action.name == s["before_edits"]
                   and action_keys(obj, action) == s["before_edits_keys"], getattr(action, "name", None))
        self.check("one undo of bake_edits: its report is back", last_report(obj) == s["before_edits_report"])
        self.check("one undo of bake_edits: the edit and its pin stay",
                   len(obj.mocap_ik.edits) == s["edits"] and s["pin"] in bpy.data.objects)

    def after_edits_redo(self) -> None:
        s = self.saved
        obj = self.armature()
        action = obj.animation_data.action if obj.animation_data else None
        self.check("redo bake_edits: the edits' keys are back",
                   action is not None and action_keys(obj, action) == s["edits_baked_keys"])
        self.check("redo bake_edits: its report is back", last_report(obj) == s["edits_report"])


def main() -> None:
    """Install the add-on now; the checks run from a timer once the window exists."""
    args = parse_args(sys.argv)
    args.out = args.out.resolve()
    args.bvh = args.bvh.resolve()
    windowed.run_checks("undo_check", args, lambda report: Checker(args, report))


main()
