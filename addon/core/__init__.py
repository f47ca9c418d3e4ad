# SPDX-License-Identifier: GPL-3.0-or-later
"""Mocap IK core: BVH parsing, skeleton kinematics and the DLS IK solver, in numpy only.

This package never imports ``bpy``, ``mathutils`` or ``bpy_extras``; the Blender layer
(``addon.blender``) moves data between Blender and the arrays used here.

Conventions (used by every module of the core):
    * quaternions are ``(w, x, y, z)`` (as Blender and mink);
    * angles are radians, except raw BVH channel values, which stay in degrees as in the file;
    * lengths are in the skeleton's own units (file units) unless a function says metres;
    * transforms are 4x4 matrices acting on column vectors; names read ``<frame>_to_world``;
    * arrays are float64; the Blender layer casts to float32 only when writing keys;
    * Euler orders are written in multiplication order (BVH channel order): ``"ZXY"`` is
      ``Rz @ Rx @ Ry``, which Blender calls ``'YXZ'``.
"""

from .bvh import BvhData, load_bvh, parse_bvh
from .bvh_writer import format_bvh
from .chain import (
    ArmChain,
    ChainFrames,
    ChainModel,
    chain_frames_from_motion,
    chain_frames_from_pose,
    make_chain_frames,
)
from .edits import EditWindow, blend_targets, edit_weights, window_ramp
from .errors import BvhParseError, ChainError, EditError, MocapIKError, SolverError
from .kinematics import forward_kinematics, jacobian
from .naming import ChainJoints, find_chain
from .skeleton import Joint, Motion, Skeleton, guess_unit, joint_positions, world_transforms
from .solver import IKResult, SolverOptions, solve_dls, solve_sequence

__all__ = [
    "MocapIKError", "BvhParseError", "ChainError", "SolverError", "EditError",
    "EditWindow", "window_ramp", "edit_weights", "blend_targets",
    "Joint", "Skeleton", "Motion", "world_transforms", "joint_positions", "guess_unit",
    "BvhData", "parse_bvh", "load_bvh", "format_bvh",
    "ChainJoints", "find_chain", "ArmChain", "ChainFrames", "ChainModel", "chain_frames_from_motion",
    "make_chain_frames", "chain_frames_from_pose", "IKResult", "SolverOptions", "solve_sequence", "solve_dls",
    "jacobian", "forward_kinematics",
]
