# SPDX-License-Identifier: GPL-3.0-or-later
"""What the operators and the panels share: the armature they act on, the wrapper that turns errors into reports,
and running a bake with its progress and its report."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import bpy

from .dependencies import missing

__all__ = ["armature_of", "poll_armature", "reports_errors", "show_chain", "target_is_static", "set_static_hint",
           "report_bake", "run_bake"]


def armature_of(context: bpy.types.Context) -> bpy.types.Object | None:
    """The armature the sidebar and the operators act on: the active object if it is an armature,
    else the armature whose target (or an edit's target) the active object is (so selecting the Empty to move
    it keeps the chain's buttons working)."""
    obj = context.object
    if obj is None:
        return None
    if obj.type == 'ARMATURE':
        return obj
    scene = context.scene
    if scene is None:
        return None
    for other in scene.objects:
        if other.type == 'ARMATURE' and other.mocap_ik.target == obj:
            return other
    for other in scene.objects:  # the target of one of its edits (a pin, say)
        if other.type == 'ARMATURE' and any(edit.target == obj for edit in other.mocap_ik.edits):
            return other
    return None


def poll_armature(cls, context: bpy.types.Context, *, need_target: bool) -> bool:
    obj = armature_of(context)
    if obj is None:
        cls.poll_message_set("Select an armature or its target")
        return False
    if obj.mode == 'EDIT':
        cls.poll_message_set("Leave Edit Mode first")
        return False
    if need_target and obj.mocap_ik.target is None:
        cls.poll_message_set("Pick a target or use Add Target")
        return False
    return True


def reports_errors(execute: Callable) -> Callable:
    """Wrap an operator's ``execute``: a missing numpy or a :class:`MocapIKError` becomes one ERROR report
    and ``{'CANCELLED'}`` (so ``bpy.ops`` raises RuntimeError in scripts); any other exception is a bug
    and keeps its traceback."""

    @functools.wraps(execute)
    def wrapper(self: bpy.types.Operator, context: bpy.types.Context) -> set[str]:
        problem = missing()
        if problem:
            self.report({'ERROR'}, problem)
            return {'CANCELLED'}
        from .core.errors import MocapIKError

        try:
            return execute(self, context)
        except MocapIKError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}

    return wrapper


def show_chain(obj: bpy.types.Object, *, only_if_missing: bool = False) -> None:
    """Keep the panel's list of the chain's bones in step with the chain the operator just used.

    ``only_if_missing``: only when nothing is listed yet (Solve Frame runs at every drag step; a change
    of the chain settings refreshes the list through their update callback anyway).
    """
    settings = obj.mocap_ik
    if only_if_missing and len(settings.chain_bones) and not settings.chain_error:
        return
    from .blender import rig

    rig.describe_chain(obj)


def target_is_static(target: bpy.types.Object) -> bool:
    """True when nothing moves ``target`` over time: no keys, drivers, parent or constraints."""
    adt = target.animation_data
    animated = adt is not None and (adt.action is not None or len(adt.drivers) > 0 or len(adt.nla_tracks) > 0)
    return not animated and target.parent is None and len(target.constraints) == 0


def set_static_hint(settings, static_target: bool) -> None:
    """Add the operator's static-target hint to the report the bake stored in ``settings.last_bake``."""
    settings.last_bake.static_target = static_target


def report_bake(op: bpy.types.Operator, report: dict, static: bool = False,
                target: bpy.types.Object | None = None, *, what: str = "Baked") -> set[str]:
    """The bake's reports: its warnings (what the solve found, then the bake's notes), then one summary that also
    names each finding in short (a WARNING when frames failed, the hint last)."""
    from .core.reports import finding_clauses

    for warning in report["warnings"]:
        op.report({'WARNING'}, warning)
    msg = (f"{what} {report['frames']} frames ({report['converged']} converged), max error "
           f"{report['max_position_error_mm']:.3f} mm")
    if report["max_orientation_error_deg"] is not None:
        msg += f", {report['max_orientation_error_deg']:.3f}°"
    msg += f", {report['seconds']:.2f} s"
    if report.get("keys"):
        msg += (f"; {report['keys']} sparse keys of {report['every_frame_keys']}, the hand within "
                f"{report['sparse_max_hand_mm']:.3f} mm of the every-frame bake")
    clauses = finding_clauses(report)
    if not clauses:
        op.report({'INFO'}, msg)
        return {'FINISHED'}
    # The status bar shows the last report: the one that says what to do comes last.
    op.report({'WARNING'}, "; ".join([msg, *clauses]))
    if static and target is not None:
        op.report({'WARNING'}, f"The target {target.name!r} stands still while the hand moves: animate or "
                               f"parent it, bake a shorter range, or use Add Target > Along the Hand's Path")
    return {'FINISHED'}


def run_bake(context: bpy.types.Context, obj: bpy.types.Object, bake: Callable, *, long: bool = False) -> dict:
    """Run ``bake(progress)`` (a ``blender.solve`` bake) with progress shown and live follow suspended; its report
    as a dict. ``long``: also print the progress every 10% (a headless batch shows it on the console)."""
    from . import live

    wm = context.window_manager
    wm.progress_begin(0, 100)
    last = [-1]

    def progress(fraction: float) -> None:
        wm.progress_update(int(100 * fraction))
        pct = int(100 * fraction) // 10 * 10
        if long and pct != last[0]:
            last[0] = pct
            print(f"Mocap IK bake {obj.name}: {pct}%", flush=True)

    try:
        with live.suspended():
            return dataclasses.asdict(bake(progress))
    finally:
        wm.progress_end()
