# SPDX-License-Identifier: GPL-3.0-or-later
"""Solve the chain of an armature on one frame (pose only) or on a frame range (baked to keys), and the bake's
report.

Three passes, like ``anim_utils.bake_action``: sample (:mod:`.inputs`: the target's world matrix and the chain's
bones, from the keys when that is exact, else with one ``frame_set`` loop), solve (``core.solve_sequence`` on
arrays, in chunks of at most CHUNK_FRAMES), write (:mod:`.keys`: one new action, keys in bulk). The bake is
non-destructive (:func:`bake_transaction`): the armature's action is copied, the chain bones' rotation curves of the
copy are replaced, and the copy is assigned; the original stays untouched and can be restored. The edit stack's bake
is :mod:`.edit_bake`. This module only moves data between bpy and arrays: chains are built by ``core.chain``, solved
by ``core.solver``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import bpy
import numpy as np

from ..core.errors import MocapIKError
from ..core.reports import FIRST_FRAMES, scene_frames
from ..core.solver import IKResult, solve_sequence
from . import animation
from .hinge_axes import ensure_hinge_axes
from .inputs import (
    ChainInputs,
    chain_inputs,
    current_inputs,
    solver_options,
    target_arrays,
    uses_orientation,
)
from .keys import ERROR_PROPERTY, SparseFit, assign_action, keyed_rig, slot_identifier, write_pose, write_runs
from .rig import RigChain, check_target, resolve_chain
from .twist_bones import distribute_twist

#: Frames sampled and solved at once; bounds memory on very long ranges.
CHUNK_FRAMES = 20000

__all__ = ["CHUNK_FRAMES", "FrameResult", "solve_frame", "BakeReport", "TargetsFn", "solve_range", "bake",
           "bake_transaction", "record_report", "restore_original", "last_report"]


class FrameResult(NamedTuple):
    """Result of :func:`solve_frame`."""

    position_error_mm: float
    angle_error_deg: float
    converged: bool
    iterations: int
    reachable: bool = True
    beyond_reach_mm: float = 0.0


def solve_frame(scene: bpy.types.Scene, obj: bpy.types.Object) -> FrameResult:
    """Solve the current frame and pose the chain's bones (no keys), with the bake's own kernel."""
    rig = resolve_chain(obj)
    axes = ensure_hinge_axes(scene, obj, rig=rig)
    inputs = current_inputs(scene, obj, axes=axes, rig=rig)
    pos, rot = target_arrays(inputs, uses_orientation(obj))
    result = solve_sequence(inputs.chain, inputs.frames, pos, rot, solver_options(scene, obj))
    rotations = result.local_rotations[:1].copy()
    twist = distribute_twist(obj, inputs.rig, inputs.path_basis, inputs.side_basis, rotations)
    if twist is None:
        write_pose(obj, inputs.rig, rotations[0])
    else:
        write_pose(obj, inputs.rig._replace(ik_bones=inputs.rig.ik_bones + twist[0]),
                    np.concatenate([rotations[0], twist[1][0]]))
    metres = scene.unit_settings.scale_length or 1.0
    return FrameResult(float(result.position_error[0] * metres * 1000.0), float(np.degrees(result.angle_error[0])),
                       bool(result.converged[0]), int(result.iterations[0]), bool(result.reachable[0]),
                       float(result.beyond_reach_m[0] * 1000.0))


@dataclass(frozen=True)
class BakeReport:
    """What a bake did, kept in ``obj.mocap_ik.last_bake`` (:meth:`store`, :meth:`load`; the panel shows it)."""

    chain: str
    frames: int
    converged: int
    max_position_error_mm: float
    mean_position_error_mm: float
    max_orientation_error_deg: float | None
    not_converged_frames: list[int]
    unreachable_frames: list[int]
    max_beyond_reach_mm: float
    worst_frame: int
    seconds: float
    #: what the solve found, one line per finding (scene frames), then the bake's own notes
    warnings: list[str] = field(default_factory=list)
    #: bake_edits: one entry per edit (name, target, window, blends, orientation, influence, frames solved)
    edits: list[dict] = field(default_factory=list)
    #: frames Max Lean held short of the target (the thorax at its bound), how far short at most, the first few
    held: int = 0
    max_held_short_mm: float = 0.0
    first_held_frames: list[int] = field(default_factory=list)
    #: the Sparse key mode: keys written on the chain's curves, the keys every frame would have been, and the largest
    #: distance (mm) of the hand as the keys play from the every-frame solve's hand (0, 0, 0: every frame keyed)
    keys: int = 0
    every_frame_keys: int = 0
    sparse_max_hand_mm: float = 0.0

    def store(self, out: bpy.types.PropertyGroup) -> None:
        """Keep the report in ``out``, the typed ``obj.mocap_ik.last_bake`` (the one place it is kept; frame lists as
        runs of frames)."""
        out.chain, out.frames, out.converged = self.chain, self.frames, self.converged
        out.max_error_mm, out.mean_error_mm = self.max_position_error_mm, self.mean_position_error_mm
        out.max_angle_deg = -1.0 if self.max_orientation_error_deg is None else self.max_orientation_error_deg
        out.seconds, out.worst_frame = self.seconds, self.worst_frame
        _store_runs(out.not_converged_runs, self.not_converged_frames)
        _store_runs(out.unreachable_runs, self.unreachable_frames)
        _store_runs(out.first_held_runs, self.first_held_frames)
        out.max_beyond_mm = self.max_beyond_reach_mm
        out.held, out.max_held_short_mm = self.held, self.max_held_short_mm
        out.keys, out.every_frame_keys = self.keys, self.every_frame_keys
        out.sparse_max_hand_mm = self.sparse_max_hand_mm
        out.findings = "\n".join(self.warnings)
        out.edits.clear()
        for edit in self.edits:
            item = out.edits.add()
            item.name, item.target = edit["name"], edit["target"]
            item.frame_start, item.frame_end = edit["frame_start"], edit["frame_end"]
            item.blend_in, item.blend_out, item.use_orientation = edit["blend_in"], edit["blend_out"], \
                edit["use_orientation"]
            kind = edit["influence"]
            item.influence_kind, item.influence = (kind, 0.0) if isinstance(kind, str) else ("", float(kind))
            item.frames_active, item.frames_full = edit["frames_active"], edit["frames_full"]

    @classmethod
    def load(cls, stored: bpy.types.PropertyGroup) -> BakeReport | None:
        """The report kept by :meth:`store`, or None (no bake yet)."""
        if stored.frames <= 0:
            return None
        edits = [{"name": e.name, "target": e.target, "frame_start": e.frame_start, "frame_end": e.frame_end,
                  "blend_in": e.blend_in, "blend_out": e.blend_out, "use_orientation": e.use_orientation,
                  "influence": e.influence_kind or e.influence, "frames_active": e.frames_active,
                  "frames_full": e.frames_full} for e in stored.edits]
        return cls(chain=stored.chain, frames=stored.frames, converged=stored.converged,
                   max_position_error_mm=stored.max_error_mm, mean_position_error_mm=stored.mean_error_mm,
                   max_orientation_error_deg=None if stored.max_angle_deg < 0.0 else stored.max_angle_deg,
                   not_converged_frames=_load_runs(stored.not_converged_runs),
                   unreachable_frames=_load_runs(stored.unreachable_runs), max_beyond_reach_mm=stored.max_beyond_mm,
                   worst_frame=stored.worst_frame, seconds=stored.seconds,
                   warnings=stored.findings.split("\n") if stored.findings else [], edits=edits, held=stored.held,
                   max_held_short_mm=stored.max_held_short_mm, first_held_frames=_load_runs(stored.first_held_runs),
                   keys=stored.keys, every_frame_keys=stored.every_frame_keys,
                   sparse_max_hand_mm=stored.sparse_max_hand_mm)


def _store_runs(runs: bpy.types.bpy_prop_collection, frames: list[int]) -> None:
    runs.clear()
    f = np.asarray(frames, dtype=np.int64)
    if not f.size:
        return
    cut = np.flatnonzero(np.diff(f) != 1)
    for first, last in zip(f[np.r_[0, cut + 1]], f[np.r_[cut, f.size - 1]]):
        run = runs.add()
        run.first, run.last = int(first), int(last)


def _load_runs(runs: bpy.types.bpy_prop_collection) -> list[int]:
    return [f for run in runs for f in range(run.first, run.last + 1)]


def last_report(obj: bpy.types.Object) -> dict | None:
    """The armature's last bake report as a dict (the :class:`BakeReport`'s fields), or None: no bake yet."""
    report = BakeReport.load(obj.mocap_ik.last_bake)
    return None if report is None else asdict(report)


#: ``targets(inputs, idx)``: the hand's ``(F, 3)`` target positions, ``(F, 3, 3)`` rotations (or None) and ``(F,)``
#: joint-space blend influence (or None: the solve as it is) for the sampled chunk ``inputs`` of the frames
#: ``all_frames[idx]``.
TargetsFn = Callable[[ChainInputs, np.ndarray], tuple[np.ndarray, "np.ndarray | None", "np.ndarray | None"]]


def solve_range(scene: bpy.types.Scene, obj: bpy.types.Object, all_frames: np.ndarray,
                 progress: Callable[[float], None] | None, *, targets: TargetsFn | None = None
                 ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """Sample and solve ``all_frames`` in chunks: ``(F, n + m, 3, 3)`` basis rotations of the IK bones and of the
    ``m`` twist bones that follow the solved twist (``distributed_twist_bones(obj, rig)[:m]``, see
    :func:`distribute_twist`; usually ``m = 0``), per-frame results (``held``: False where the solver says
    nothing of Max Lean), and the solver's findings (``IKResult.warnings``) with scene frame numbers, each
    prefixed with its chunk's frames when the range took several.

    The targets are the target object's (``obj.mocap_ik.target``), or what ``targets`` makes of each chunk.
    """
    axes = ensure_hinge_axes(scene, obj)
    opts = solver_options(scene, obj)
    total = len(all_frames)
    rotations = None
    per_frame = {k: np.empty(total, dtype=t) for k, t in (("position_error", float), ("angle_error", float),
                                                           ("converged", bool), ("reachable", bool),
                                                           ("beyond_reach_m", float), ("held", bool))}
    findings: list[str] = []
    last = None
    for start in range(0, total, CHUNK_FRAMES):
        # each chunk after the first starts with the previous chunk's last frame, already solved
        lead = 0 if last is None else 1
        chunk = all_frames[start - lead:start + CHUNK_FRAMES]
        inputs = chain_inputs(scene, obj, chunk, axes=axes, use_target=targets is None)
        influence = None
        if targets is None:
            pos, rot = target_arrays(inputs, uses_orientation(obj))
        else:
            pos, rot, influence = targets(inputs, np.arange(start - lead, start - lead + len(chunk)))
        result: IKResult = solve_sequence(inputs.chain, inputs.frames, pos, rot, opts, first=last, influence=influence)
        last = result.q[-1]
        local = result.local_rotations.copy()
        twist = distribute_twist(obj, inputs.rig, inputs.path_basis, inputs.side_basis, local)  # (after the solve)
        if twist is not None:
            local = np.concatenate([local, twist[1]], axis=1)
        if rotations is None:
            rotations = np.empty((total,) + local.shape[1:])
        sl = slice(start, start + len(chunk) - lead)
        rotations[sl] = local[lead:]
        for key, arr in per_frame.items():
            value = getattr(result, key)
            arr[sl] = False if value is None else value[lead:]  # (held: None where the mode does not say)
        prefix = f"frames {int(chunk[lead])}-{int(chunk[-1])}: " if total > CHUNK_FRAMES else ""
        findings += [prefix + scene_frames(w, chunk) for w in result.warnings]
        if progress is not None:
            progress(min(1.0, (start + len(chunk) - lead) / total))
    return rotations, per_frame, findings  # type: ignore[return-value]


def bake(scene: bpy.types.Scene, obj: bpy.types.Object, frame_start: int, frame_end: int, *,
         progress: Callable[[float], None] | None = None) -> BakeReport:
    """Solve every frame of ``[frame_start, frame_end]`` and key the chain into a new action.

    The original action is kept (``obj.mocap_ik.original_action``); a previous bake's action is
    replaced. If anything fails, the armature keeps the action it had and nothing new remains.

    Args:
        progress: called with a fraction in [0, 1].
    """
    if frame_end < frame_start:
        raise MocapIKError(f"empty frame range {frame_start}..{frame_end}: the end must not be before the start")
    rig = resolve_chain(obj)
    check_target(obj)
    t0 = time.perf_counter()
    all_frames = np.arange(frame_start, frame_end + 1, dtype=np.float64)
    metres = scene.unit_settings.scale_length or 1.0

    def solve(_source: bpy.types.Action | None) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
        return solve_range(scene, obj, all_frames, progress)

    def write(source: bpy.types.Action | None, new_action: bpy.types.Action,
              solved: tuple[np.ndarray, dict[str, np.ndarray], list[str]]) -> list[str]:
        rotations, res, _findings = solved
        keyed, notes = keyed_rig(obj, rig, rotations)
        return write_runs(obj, source, new_action, keyed, [(all_frames, rotations)], all_frames,
                           res["position_error"] * metres * 1000.0, sparse) + notes

    sparse = SparseFit(scene, obj, rig) if obj.mocap_ik.key_mode == 'SPARSE' else None
    (_rotations, res, findings), warnings = bake_transaction(obj, solve, write)
    return record_report(scene, obj, rig, all_frames, res, findings, warnings, t0, uses_orientation(obj),
                         sparse=sparse)


def bake_transaction(obj: bpy.types.Object, solve: Callable[[bpy.types.Action | None], object],
                      write: Callable[[bpy.types.Action | None, bpy.types.Action, object], list[str]]
                      ) -> tuple[object, list[str]]:
    """The bake transaction: ``solve(source)`` with the original motion assigned, then ``write(source, new_action,
    solved)`` into a copy of it, ``<action>_IK``, which replaces a previous bake. If anything fails, the armature
    keeps the action it had and nothing new remains. Returns what ``solve`` returned and ``write``'s warnings."""
    settings = obj.mocap_ik
    adt = obj.animation_data
    had_action = adt.action if adt is not None else None
    had_slot = slot_identifier(obj)
    baked_before = settings.baked_action
    had_error = obj.get(ERROR_PROPERTY)  # the previous bake's value (its curve may be in had_action)
    source = had_action
    if baked_before is not None and had_action == baked_before:
        source = settings.original_action  # re-bake from the original motion, not from the last result
    new_action = None
    try:
        if source is not had_action:
            assign_action(obj, source, had_slot)
        solved = solve(source)
        if baked_before is not None:
            # Free the name for the new result; the previous result is removed once this one is in place.
            baked_before.name = baked_before.name + "~previous"
        if source is not None:
            new_action = source.copy()
            new_action.name = f"{source.name}_IK"
        else:
            new_action = bpy.data.actions.new(f"{obj.name}_IK")
        assign_action(obj, new_action, had_slot)
        if animation.uses_slots(new_action) and obj.animation_data.action_slot is None:
            obj.animation_data.action_slot = new_action.slots.new(obj.id_type, animation.SLOT_NAME)
        warnings = write(source, new_action, solved)
    except BaseException:
        # Leave the armature exactly as it was: its action, and no new action.
        assign_action(obj, had_action, had_slot)
        if new_action is not None:
            bpy.data.actions.remove(new_action)
        if baked_before is not None and baked_before.name.endswith("~previous"):
            baked_before.name = baked_before.name[:-len("~previous")]
        if had_error is not None:
            obj[ERROR_PROPERTY] = had_error
        elif ERROR_PROPERTY in obj.keys():
            del obj[ERROR_PROPERTY]
        raise
    settings.original_action = source
    settings.baked_action = new_action
    if baked_before is not None and baked_before != new_action and baked_before.users == 0:
        bpy.data.actions.remove(baked_before)
    return solved, warnings


def record_report(scene: bpy.types.Scene, obj: bpy.types.Object, rig: RigChain, all_frames: np.ndarray,
                  res: dict[str, np.ndarray], findings: list[str], notes: list[str], t0: float, use_orientation: bool,
                  edits: list[dict] | None = None, sparse: SparseFit | None = None) -> BakeReport:
    """The :class:`BakeReport` of the solved ``all_frames``, also kept in ``obj.mocap_ik.last_bake``.

    Its warnings are the solver's ``findings`` (one line each, scene frames), then the bake's own ``notes``; a
    line of frames out of reach is added only where the solver's findings do not name them.
    """
    metres = scene.unit_settings.scale_length or 1.0
    err_mm = res["position_error"] * metres * 1000.0
    conv, reach, held = res["converged"], res["reachable"], res["held"]
    out = ~reach
    beyond_mm = float(res["beyond_reach_m"].max()) * 1000.0  # (metres already)
    warnings = list(findings)
    if out.any() and not any("out of reach" in w for w in findings):
        warnings.insert(0, f"{int(out.sum())} of {len(all_frames)} frames are out of reach or at its edge (up to "
                           f"{beyond_mm:.1f} mm beyond): the arm stretches toward the target there (first: frame "
                           f"{int(all_frames[out][0])})")
    report = BakeReport(
        chain=rig.kind, frames=len(all_frames), converged=int(conv.sum()),
        max_position_error_mm=float(err_mm.max()), mean_position_error_mm=float(err_mm.mean()),
        max_orientation_error_deg=float(np.degrees(res["angle_error"].max())) if use_orientation else None,
        not_converged_frames=[int(f) for f in all_frames[~conv & reach]],
        unreachable_frames=[int(f) for f in all_frames[out]],
        max_beyond_reach_mm=beyond_mm,
        worst_frame=int(all_frames[int(np.argmax(err_mm))]), seconds=time.perf_counter() - t0,
        warnings=warnings + notes, edits=list(edits or []), held=int(held.sum()),
        max_held_short_mm=float(err_mm[held].max()) if held.any() else 0.0,
        first_held_frames=[int(f) for f in all_frames[held][:FIRST_FRAMES]],
        keys=sparse.keys if sparse is not None else 0, every_frame_keys=sparse.every if sparse is not None else 0,
        sparse_max_hand_mm=sparse.hand_mm if sparse is not None else 0.0)
    report.store(obj.mocap_ik.last_bake)
    return report


def restore_original(obj: bpy.types.Object) -> None:
    """Give the armature back its original action and drop the baked one."""
    settings = obj.mocap_ik
    baked = settings.baked_action
    if baked is None:
        raise MocapIKError(f"{obj.name!r} has no bake to undo")
    assign_action(obj, settings.original_action, slot_identifier(obj))
    settings.baked_action = None
    settings.original_action = None
    if ERROR_PROPERTY in obj.keys():
        del obj[ERROR_PROPERTY]
    if baked.users == 0:
        bpy.data.actions.remove(baked)
