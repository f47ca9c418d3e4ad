# SPDX-License-Identifier: GPL-3.0-or-later
"""The chain's inputs from an armature: its bones and per-frame arrays sampled from the keys (exact) or with one
``frame_set`` loop (:class:`ChainInputs`), the target's matrices, and the solver's settings (:func:`solver_options`).

Moves data only: the chain is built by ``core.chain``; the hinge axes come from :mod:`.hinge_axes`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import bpy
import numpy as np

from ..core.chain import ArmChain, ChainFrames, chain_frames_from_pose, pose_matrices
from ..core.hinges import body_front
from ..core.solver import SolverOptions
from ..settings import REACH_SECONDS, SOLVER_SETTINGS
from . import sampling
from .hinge_store import captured_swing
from .rig import RigChain, check_target, resolve_chain
from .twist_bones import sampled_side_bones

__all__ = ["ChainInputs", "chain_inputs", "current_inputs", "solver_options", "uses_orientation", "target_arrays",
           "build_inputs"]


class ChainInputs(NamedTuple):
    """Everything the solver needs for F frames, in world space (scene units)."""

    rig: RigChain
    chain: ArmChain
    frames: ChainFrames
    target: np.ndarray  # (F, 4, 4) target world matrices
    path_basis: np.ndarray | None = None  # (F, P, 4, 4) pose-basis matrices of rig.path, as sampled
    #: (F, K, 4, 4) pose-basis matrices of the K twist bones beside the arm (side_twist_bones), sampled only with
    #: Distribute Forearm Twist on; else None
    side_basis: np.ndarray | None = None


def build_inputs(obj: bpy.types.Object, rig: RigChain, arm_world: np.ndarray, base_pose: np.ndarray | None,
           path_basis: np.ndarray, target: np.ndarray, axes: dict[str, np.ndarray] | None,
           frames: np.ndarray | None = None, side_basis: np.ndarray | None = None) -> ChainInputs:
    """Hand the sampled arrays to ``core.chain_frames_from_pose`` (``(F, 4, 4)``, ``(F, P, 4, 4)`` inputs)."""
    bones = obj.data.bones
    rests = np.array([bones[n].matrix_local for n in rig.path], dtype=np.float64)
    parent_rest = np.array(bones[rig.base].matrix_local, dtype=np.float64) if rig.base else None
    n = len(rig.ik_bones)
    hinge_axes = limits = None
    if axes is not None:
        hinge_axes = {n - 2: axes["elbow"], n - 1: axes["wrist"]}
        limits = np.full((3 * (n - 2) + 2, 2), np.nan)
        for row, role in ((-2, "elbow"), (-1, "wrist")):
            if f"{role}_limits" in axes:
                limits[row] = axes[f"{role}_limits"]
    base_world = arm_world if base_pose is None else arm_world @ base_pose
    swing = None if frames is None or axes is None else captured_swing(obj, rig, frames)
    chain, cf = chain_frames_from_pose(base_world, rests, parent_rest, path_basis,
                                       [name in rig.ik_bones for name in rig.path],
                                       np.array([0.0, bones[rig.hand].length, 0.0]), names=rig.ik_bones,
                                       hinge_axes=hinge_axes, limits=limits, hinge_swing=swing,
                                       front=None if axes is not None else _front(obj, rig, base_world[0], parent_rest))
    return ChainInputs(rig, chain, cf, target, path_basis, side_basis)


def _front(obj: bpy.types.Object, rig: RigChain, base_world: np.ndarray, parent_rest: np.ndarray | None
           ) -> np.ndarray | None:
    """The body's front in the chain's world frame (``base_world``: the chain's parent frame), for hinges the
    motion does not move (see ``core.hinges.body_front``), taken in the rest pose from the root bone's head,
    the tail of the bone the clavicle hangs from and the shoulder."""
    bones = obj.data.bones
    upper = bones[rig.ik_bones[0]] if rig.kind.startswith("THORAX") else bones[rig.base].parent if rig.base else None
    if upper is None:
        return None
    root = upper
    while root.parent is not None:
        root = root.parent
    shoulder = bones[rig.ik_bones[-3]]
    return body_front(np.array(root.head_local), np.array(upper.tail_local), np.array(shoulder.head_local),
                      left="RIGHT" not in rig.kind, parent_rest=parent_rest, base_world=base_world)


def chain_inputs(scene: bpy.types.Scene, obj: bpy.types.Object, frames: np.ndarray, *,
                 axes: dict[str, np.ndarray] | None = None, progress: Callable[[int], None] | None = None,
                 use_target: bool = True) -> ChainInputs:
    """Sample the chain's inputs of ``obj`` on ``frames`` (keys when exact, else ``frame_set``).

    ``use_target=False``: the chain only (the edit stack brings its own targets); ``target`` is identities then.
    """
    rig = resolve_chain(obj)
    target = check_target(obj) if use_target else None
    frames = np.asarray(frames, dtype=np.float64)
    ancestors = sampling.bone_path(obj, rig.base)
    side = sampled_side_bones(obj, rig)
    p = len(rig.path)
    exact = sampling.pose_keys_are_exact(obj, ancestors + list(rig.path) + side)
    if exact and (target is None or sampling.object_keys_are_exact(target)):
        arm_world = sampling.object_basis_matrices(obj, frames)
        basis = sampling.pose_basis_matrices(obj, ancestors + list(rig.path) + side, frames)
        rests = np.array([obj.data.bones[n].matrix_local for n in ancestors], dtype=np.float64)
        base_pose = pose_matrices(rests, basis[:, :len(ancestors)])[:, -1] if ancestors else None
        path_basis = basis[:, len(ancestors):len(ancestors) + p]
        tgt = (sampling.object_basis_matrices(target, frames) if target is not None
               else np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy())
    else:
        bones = ([rig.base] if rig.base else []) + list(rig.path) + side
        objects = [obj] if target is None else [obj, target]
        worlds, pose, basis = sampling.sample_scene(scene, frames, objects, obj, bones, progress=progress)
        arm_world = worlds[:, 0]
        tgt = worlds[:, 1] if target is not None else np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy()
        base_pose = pose[:, 0] if rig.base else None
        lead = 1 if rig.base else 0
        path_basis = basis[:, lead:lead + p]
    side_basis = basis[:, basis.shape[1] - len(side):] if side else None
    return build_inputs(obj, rig, arm_world, base_pose, path_basis, tgt, axes, frames, side_basis)


def current_inputs(scene: bpy.types.Scene, obj: bpy.types.Object, *, axes: dict[str, np.ndarray] | None = None,
                   rig: RigChain | None = None) -> ChainInputs:
    """The chain's inputs on the current, already evaluated frame (no frame change: fast); ``rig``: the
    resolved chain when the caller has it."""
    rig = resolve_chain(obj) if rig is None else rig
    target = check_target(obj)
    pose = obj.pose.bones
    arm_world = np.array(obj.matrix_world, dtype=np.float64)[None]
    base_pose = np.array(pose[rig.base].matrix, dtype=np.float64)[None] if rig.base else None
    path_basis = np.array([pose[n].matrix_basis for n in rig.path], dtype=np.float64)[None]
    side = sampled_side_bones(obj, rig)
    side_basis = np.array([pose[n].matrix_basis for n in side], dtype=np.float64)[None] if side else None
    tgt = np.array(target.matrix_world, dtype=np.float64)[None]
    return build_inputs(obj, rig, arm_world, base_pose, path_basis, tgt, axes, np.array([float(scene.frame_current)]),
                  side_basis)


def solver_options(scene: bpy.types.Scene, obj: bpy.types.Object, **overrides: object) -> SolverOptions:
    """The one adapter from ``obj.mocap_ik`` to ``core.SolverOptions`` (tolerances converted to metres).

    Raises:
        SolverError: a setting out of range (a script can set values the UI would refuse).
    """
    s = obj.mocap_ik
    metres = scene.unit_settings.scale_length or 1.0
    fps = scene.render.fps / (scene.render.fps_base or 1.0)
    opts: dict = {}
    for setting in SOLVER_SETTINGS:  # (each user setting declared once, in addon/settings.py)
        if setting.field:
            value = getattr(s, setting.name)
            opts[setting.field] = value.lower() if setting.kind is str else \
                value * metres if setting.unit == "LENGTH" else value
    # (a float property stores pi a little above it)
    opts.update(units_to_metres=metres, reach_window=max(1, int(round(REACH_SECONDS * fps))),
                lean_limit=min(float(s.lean_limit), float(np.pi)))
    opts.update(overrides)
    return SolverOptions(**opts)  # type: ignore[arg-type]


def uses_orientation(obj: bpy.types.Object) -> bool:
    """Orientation is solved when it is on and has a weight (weight 0 means position only)."""
    s = obj.mocap_ik
    return s.use_orientation and s.orientation_weight > 0.0


def target_arrays(inputs: ChainInputs, use_orientation: bool) -> tuple[np.ndarray, np.ndarray | None]:
    pos = inputs.target[:, :3, 3]
    rot = inputs.target[:, :3, :3]
    return pos, (rot / np.linalg.norm(rot, axis=-2, keepdims=True)) if use_orientation else None
