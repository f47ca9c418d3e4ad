# SPDX-License-Identifier: GPL-3.0-or-later
"""Bake Edits: the armature's edit stack (windows with blends, each with its own target and influence) sampled and
solved in one whole-clip solve, then written as one bake: keys outside every window stay as they were.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import bpy
import numpy as np

from ..core.edits import EditWindow, active_runs, animated_hand, blend_targets, edit_weights, joint_blend
from ..core.errors import EditError
from . import animation, sampling
from .inputs import ChainInputs
from .keys import SparseFit, keyed_rig, write_runs
from .rig import resolve_chain
from .solve import BakeReport, bake_transaction, record_report, solve_range

__all__ = ["influence_path", "checked_edits", "bake_edits"]


def influence_path(index: int) -> str:
    """Data path (on the armature object) of the influence of edit ``index``: what keying it creates."""
    return f"mocap_ik.edits[{index}].influence"


class _EditSpec(NamedTuple):
    index: int
    name: str
    target: bpy.types.Object
    window: EditWindow
    use_orientation: bool


def checked_edits(obj: bpy.types.Object) -> list[_EditSpec]:
    """The edits of ``obj``'s stack, checked: at least one, each with a target that exists and a valid window.

    Raises:
        EditError: no edits, an edit without target (or with a deleted one), a bad window.
    """
    edits = obj.mocap_ik.edits
    if not len(edits):
        raise EditError(f"{obj.name!r} has no edits: use Add Edit (it pins the hand, or pulls it to the selected "
                        f"object) first")
    out = []
    for i, edit in enumerate(edits):
        label = f"edit {i + 1} ({edit.name!r})"
        target = edit.target
        if target is None:
            raise EditError(f"{label} has no target: pick an object for it")
        if bpy.data.objects.get(target.name) != target or not any(target.name in s.objects for s in bpy.data.scenes):
            raise EditError(f"the target of {label} was deleted or is in no scene")
        window = EditWindow(edit.frame_start, edit.frame_end, edit.blend_in, edit.blend_out).check(label)
        out.append(_EditSpec(i, edit.name, target, window, bool(edit.use_orientation)))
    return out


def _sample_influence(scene: bpy.types.Scene, obj: bpy.types.Object, specs: list[_EditSpec], frames: np.ndarray
                      ) -> tuple[np.ndarray, list[bpy.types.FCurve], set[int]]:
    """``(E, F)`` influence of each edit on ``frames``; the curves of the action playing now that it came from
    (the bake carries them into the new action); and the edits whose influence was evaluated frame by frame.

    A curve in the active action alone is read from its keys; an influence with a driver, or on an armature
    whose NLA tracks play (their strips may hold it, or blend with the action), is read as Blender evaluates it,
    with one ``frame_set`` per frame; else the value as set.
    """
    adt = obj.animation_data
    action = adt.action if adt is not None else None
    nla = adt is not None and any(not t.mute and len(t.strips) for t in adt.nla_tracks)
    out = np.empty((len(specs), len(frames)))
    curves, evaluated = [], set()
    for e, spec in enumerate(specs):
        path = influence_path(spec.index)
        fc = animation.find_fcurve(obj, action, path, 0) if action is not None else None
        if fc is not None and len(fc.keyframe_points):
            curves.append(fc)
        if nla or (adt is not None and adt.drivers.find(path) is not None):
            evaluated.add(e)
        elif fc is not None and len(fc.keyframe_points):
            out[e] = sampling.evaluate_fcurve(fc, frames)
        else:
            out[e] = obj.mocap_ik.edits[spec.index].influence
    if evaluated:
        edits = obj.mocap_ik.edits
        current = (scene.frame_current, scene.frame_subframe)
        try:
            for j, frame in enumerate(frames):
                scene.frame_set(int(math.floor(frame)), subframe=float(frame - math.floor(frame)))
                for e in evaluated:
                    out[e, j] = edits[specs[e].index].influence
        finally:
            scene.frame_set(current[0], subframe=current[1])
    return np.clip(out, 0.0, 1.0), curves, evaluated


def _sample_targets(scene: bpy.types.Scene, targets: list[bpy.types.Object], frames: np.ndarray) -> np.ndarray:
    """``(E, F, 4, 4)`` world matrices of the edits' targets (keys when exact, else one ``frame_set`` loop)."""
    out = np.empty((len(targets), len(frames), 4, 4))
    slow = [e for e, t in enumerate(targets) if not sampling.object_keys_are_exact(t)]
    for e, t in enumerate(targets):
        if e not in slow:
            out[e] = sampling.object_basis_matrices(t, frames)
    if slow:
        worlds = sampling.sample_scene(scene, frames, [targets[e] for e in slow])[0]
        for j, e in enumerate(slow):
            out[e] = worlds[:, j]
    return out


def bake_edits(scene: bpy.types.Scene, obj: bpy.types.Object, *,
               progress: Callable[[float], None] | None = None) -> BakeReport:
    """Bake ``obj.mocap_ik.edits`` in one pass into the non-destructive ``<action>_IK`` action.

    Only the frames where some edit has a weight > 0 are solved, run by run (each run is one sequence that
    starts from the original pose); the hand's target there is the original hand moved toward each edit's
    target by its weight (``core.edits.blend_targets``, in list order). Every other frame keeps the source's
    keys as they are. A run is solved with orientation when an edit active in it uses orientation (and the
    orientation weight is > 0); its frames then also hold the hand's original rotation where no orientation
    edit pulls it. With Mode = Whole Clip the hand is solved toward the edits' targets at full strength and the
    solved pose is blended with the motion in joint space by the strongest edit's weight (``core.edits.joint_blend``),
    as Blender's constraint influence blends. The transaction, report, error curve and restore are :func:`bake`'s.

    Raises:
        EditError: see :func:`checked_edits`; or no frame with a weight > 0 (every influence 0).
    """
    rig = resolve_chain(obj)
    specs = checked_edits(obj)
    t0 = time.perf_counter()
    settings = obj.mocap_ik
    lo = min(s.window.frame_start for s in specs)
    hi = max(s.window.frame_end for s in specs)
    frames = np.arange(lo, hi + 1, dtype=np.float64)
    influence, influence_curves, evaluated = _sample_influence(scene, obj, specs, frames)  # as the user sees it
    weights = edit_weights([s.window for s in specs], influence, frames)
    runs = active_runs((weights > 0.0).any(axis=0))
    if not runs:
        raise EditError("no frame has an edit weight above 0 (every influence is 0 in its window): nothing to bake")
    use_rot = np.array([s.use_orientation for s in specs]) & (settings.orientation_weight > 0.0)
    joint_space = settings.mode == 'CLIP'  # (the whole-clip solver blends an edit in joint space)
    metres = scene.unit_settings.scale_length or 1.0
    total = sum(b - a for a, b in runs)

    def solve(_source: bpy.types.Action | None
              ) -> list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], list[str]]]:
        world = _sample_targets(scene, [s.target for s in specs], frames)
        edit_pos = world[..., :3, 3]
        edit_rot = world[..., :3, :3] / np.linalg.norm(world[..., :3, :3], axis=-2, keepdims=True)
        solved, done = [], 0
        for a, b in runs:
            # orientation is solved on a run when an edit active in it uses orientation
            oriented = bool((use_rot & (weights[:, a:b] > 0.0).any(axis=1)).any())

            def targets(inputs: ChainInputs, idx: np.ndarray, a: int = a, oriented: bool = oriented
                        ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
                hand_pos, hand_rot = animated_hand(inputs.chain, inputs.frames)
                sel = a + idx
                w, influence = weights[:, sel], None
                if joint_space:  # solved toward the targets at full strength, blended with the motion in joint space
                    w, influence = joint_blend(w)
                pos, rot = blend_targets(hand_pos, hand_rot, edit_pos[:, sel], edit_rot[:, sel], w, use_rot)
                return pos, (rot if oriented else None), influence

            def sub(fraction: float, done: int = done, n: int = b - a) -> None:
                if progress is not None:
                    progress((done + fraction * n) / total)

            rotations, res, found = solve_range(scene, obj, frames[a:b], sub, targets=targets)
            res["oriented"] = np.full(b - a, oriented)
            if len(runs) > 1:  # (each run's findings count its own frames)
                found = [f"frames {int(frames[a])}-{int(frames[b - 1])}: {w}" for w in found]
            solved.append((frames[a:b], rotations, res, found))
            done += b - a
        return solved

    def write(source: bpy.types.Action | None, new_action: bpy.types.Action,
              solved: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], list[str]]]) -> list[str]:
        err = np.zeros(len(frames))  # 0 on the frames that keep their keys: the hand is where it was
        for (a, b), (_f, _r, res, _w) in zip(runs, solved):
            err[a:b] = res["position_error"] * metres * 1000.0
        keyed, notes = keyed_rig(obj, rig, solved[0][1])
        warnings = write_runs(obj, source, new_action, keyed, [(f, r) for f, r, _res, _w in solved], frames,
                               err, sparse) + notes
        for fc in influence_curves:  # keyed influence stays with the action that plays (the copy may lack it)
            if fc.id_data != new_action:
                animation.copy_fcurve(obj, fc, new_action)
        return warnings

    sparse = SparseFit(scene, obj, rig) if settings.key_mode == 'SPARSE' else None
    solved, warnings = bake_transaction(obj, solve, write)
    res = {k: np.concatenate([r[k] for _f, _rot, r, _w in solved]) for k in solved[0][2]}
    solved_frames = np.concatenate([f for f, _rot, _r, _w in solved])
    findings = [w for _f, _rot, _r, found in solved for w in found]
    listed = []
    for e, spec in enumerate(specs):
        active = weights[e] > 0.0
        listed.append({"name": spec.name, "target": spec.target.name, "frame_start": int(spec.window.frame_start),
                       "frame_end": int(spec.window.frame_end), "blend_in": int(spec.window.blend_in),
                       "blend_out": int(spec.window.blend_out), "use_orientation": spec.use_orientation,
                       "influence": "animated" if e in evaluated
                       else "keyed" if any(fc.data_path == influence_path(spec.index) for fc in influence_curves)
                       else float(settings.edits[spec.index].influence),
                       "frames_active": int(active.sum()),
                       "frames_full": int((weights[e] >= 1.0).sum())})
    if len(runs) > 1:
        warnings.append(f"solved {len(runs)} separate runs of frames: " +
                        ", ".join(f"{int(frames[a])}-{int(frames[b - 1])}" for a, b in runs))
    return record_report(scene, obj, rig, solved_frames, res, findings, warnings, t0, bool(res["oriented"].any()),
                         listed, sparse)
