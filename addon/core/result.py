# SPDX-License-Identifier: GPL-3.0-or-later
"""What every solve gives back (:class:`IKResult`) and the check of what it is given (:func:`validate_inputs`), shared
by the whole-clip solver and the write-up's loop (numpy only)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .chain import ArmChain, ChainFrames
from .errors import SolverError

__all__ = ["IKResult", "validate_inputs"]


class IKResult(NamedTuple):
    """Per-frame IK results (F frames, n chain joints, n_dof DOF).

    Attributes:
        q: ``(F, n_dof)`` joint values: a ball gives 3 (the rotation vector of its local rotation; seed: Euler
            XYZ), a hinge 1 (its angle). Radians.
        local_rotations: ``(F, n, 3, 3)`` full local rotation of each chain joint (the basis rotation).
        converged: ``(F,)`` True when the frame met the tolerances (seed: the write-up's test).
        iterations: ``(F,)`` iterations of the returned solution's solve.
        position_error: ``(F,)`` ``|p_target - p_end|`` at the returned pose, chain units.
        position_error_m: ``(F,)`` the same in metres.
        angle_error: ``(F,)`` radians between target and hand rotations (0 without a target).
        end_position: ``(F, 3)`` end effector at the returned pose (chain units).
        end_rotation: ``(F, 3, 3)`` last joint's world rotation at the returned pose.
        reachable: ``(F,)`` False where the target lies beyond the chain's reach.
        beyond_reach_m: ``(F,)`` how far beyond it, metres (0 where reachable).
        warnings: non-fatal notes (frames out of reach, unconverged frames).
        held: ``(F,)`` True where Max Lean held the thorax short of the target (None: the seed loop).
        energy: ``clip`` mode: E after each iteration of its last solve (the first: at its start), or None.
    """

    q: np.ndarray
    local_rotations: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    position_error: np.ndarray
    position_error_m: np.ndarray
    angle_error: np.ndarray
    end_position: np.ndarray
    end_rotation: np.ndarray
    reachable: np.ndarray
    beyond_reach_m: np.ndarray
    warnings: tuple[str, ...] = ()
    held: np.ndarray | None = None
    energy: np.ndarray | None = None


def validate_inputs(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None
              ) -> tuple[np.ndarray, np.ndarray | None]:
    f = frames.frame_count
    tp = np.asarray(target_pos, dtype=np.float64)
    if tp.shape != (f, 3):
        raise SolverError(f"target_pos must have shape ({f}, 3), got {tp.shape}")
    tr = None if target_rot is None else np.asarray(target_rot, dtype=np.float64)
    if tr is not None and tr.shape != (f, 3, 3):
        raise SolverError(f"target_rot must have shape ({f}, 3, 3), got {tr.shape}")
    if not np.isfinite(tp).all() or (tr is not None and not np.isfinite(tr).all()):
        bad = ~np.isfinite(tp).all(axis=1)
        if tr is not None:
            bad |= ~np.isfinite(tr).all(axis=(1, 2))
        raise SolverError(f"the target is NaN or infinite on {int(bad.sum())} of {f} frames "
                          f"(first: frame index {int(np.flatnonzero(bad)[0])})")
    for name, arr in zip(ChainFrames._fields, frames):
        if not np.isfinite(np.asarray(arr)).all():
            raise SolverError(f"chain frames: {name} contains NaN or inf")
    if not np.isfinite(np.asarray(chain.end_offset, dtype=np.float64)).all():
        raise SolverError("chain end_offset contains NaN or inf")
    lim = np.asarray(chain.limits, dtype=np.float64)
    if lim.shape != (chain.n_dof, 2) or np.isnan(lim).any() or (lim[:, 0] > lim[:, 1]).any():
        raise SolverError(f"limits must be ({chain.n_dof}, 2) lower <= upper bounds without NaN, got {lim.tolist()}")
    return tp, tr
