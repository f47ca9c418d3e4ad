# SPDX-License-Identifier: GPL-3.0-or-later
"""Damped-least-squares (damped pseudoinverse) Jacobian IK, batched over frames (numpy only): the public API.

:func:`solve_sequence` solves a clip (:func:`solve_dls` one frame) with :class:`SolverOptions`
(:mod:`addon.core.options`) and returns an :class:`IKResult`: ``clip`` mode (default) minimises one energy over the
whole clip (:mod:`addon.core.whole_clip`); ``seed`` mode is the write-up's loop, kept as a short separate function
(:func:`_seed_loop`).
"""

from __future__ import annotations

import numpy as np

from .blas import one_thread
from .chain import BALL, ArmChain, ChainFrames
from .errors import SolverError
from .kernel import spd_solve
from .kinematics import ChainArrays, chain_arrays, forward_kinematics, release_caches
from .options import MODES, STARTS, SolverOptions
from .result import IKResult, validate_inputs
from .transforms import axis_angle_matrix, euler_to_matrix, matrix_to_euler, rotation_log
from .whole_clip import solve_clip

__all__ = ["SolverOptions", "IKResult", "solve_sequence", "solve_dls", "MODES", "STARTS"]


# ----------------------------------------------------------------------------- the clip


def solve_sequence(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
                   options: SolverOptions | None = None, *, first: np.ndarray | None = None,
                   influence: np.ndarray | None = None) -> IKResult:
    """Solve the chain's IK on every frame of a clip.

    Args:
        chain: the :class:`~addon.core.chain.ArmChain`.
        frames: its per-frame inputs (F frames, chain units).
        target_pos: ``(F, 3)`` end effector targets, chain units (world frame).
        target_rot: ``(F, 3, 3)`` world rotation targets of the last joint, or None for position only.
        options: :class:`SolverOptions` (defaults when None).
        first: ``(n_dof,)`` the pose of frame 0 when it is already solved (as :attr:`IKResult.q` gives it): a clip
            solved in chunks passes each chunk's last frame on as the next chunk's frame 0, so the pose path stays
            continuous across chunks (the seed loop ignores it).
        influence: ``(F,)`` in [0, 1]: the solve blended in joint space with the motion per frame (an edit window;
            clip mode).

    Returns:
        The :class:`IKResult`.

    Raises:
        SolverError: a shape mismatch or NaN/inf in the inputs.
    """
    opts = SolverOptions() if options is None else options
    if opts.mode == "seed" and influence is not None:  # (a first frame it ignores: it solves each frame alone)
        raise SolverError("influence (a joint-space blend of the solve) needs mode 'clip', got 'seed'")
    try:
        with one_thread():  # (small matrices: OpenBLAS's threads cost more than they bring, see core.blas)
            if opts.mode == "seed":
                tp, tr = validate_inputs(chain, frames, target_pos, target_rot)
                return _seed_loop(chain, frames, tp, tr, opts)
            return solve_clip(chain, frames, target_pos, target_rot, opts, first=first, influence=influence)
    finally:
        release_caches()


def solve_dls(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
              options: SolverOptions | None = None) -> IKResult:
    """One frame: ``target_pos`` ``(3,)``, ``target_rot`` ``(3, 3)`` or None, one-frame ``frames``."""
    if frames.frame_count != 1:
        raise SolverError(f"solve_dls needs one frame, got {frames.frame_count}")
    tp = np.asarray(target_pos, dtype=np.float64).reshape(1, 3)
    tr = None if target_rot is None else np.asarray(target_rot, dtype=np.float64).reshape(1, 3, 3)
    return solve_sequence(chain, frames, tp, tr, options)


# ----------------------------------------------------------------------------- the write-up's loop


def _seed_loop(chain: ArmChain, frames: ChainFrames, tp: np.ndarray, tr: np.ndarray | None,
               opts: SolverOptions) -> IKResult:
    """The write-up's ``solveIKArm``, batched: balls as Euler XYZ (``Rx Ry Rz``), constant lambda, file units.

    Each iteration measures ``error = |e_p|^2 + |e_q|^2`` at the current pose, takes the step anyway,
    counts it, and stops "not converged" at ``max_iterations``, else "converged" once the error is
    below ``seed_threshold``, in that order.
    """
    arrays = chain_arrays(chain, frames, 1.0)
    f, n = frames.frame_count, chain.n_joints
    off = chain.dof_offsets
    q = np.asarray(frames.q_animated, dtype=np.float64).copy()
    anim = np.asarray(frames.anim_rot, dtype=np.float64)
    for j, t in enumerate(chain.joint_types):
        if t == BALL:
            q[:, off[j]:off[j] + 3] = matrix_to_euler(anim[:, j], "XYZ")
    ow = float(opts.orientation_weight)
    conv = np.zeros(f, dtype=bool)
    iters = np.zeros(f, dtype=np.int64)
    idx = np.arange(f)
    lam2 = float(opts.damping) ** 2

    def local(qq: np.ndarray, a: ChainArrays) -> np.ndarray:
        out = np.empty((len(qq), n, 3, 3))
        for j, t in enumerate(chain.joint_types):
            out[:, j] = euler_to_matrix(qq[:, off[j]:off[j] + 3], "XYZ") if t == BALL else \
                a.fixed[:, j] @ axis_angle_matrix(chain.hinge_axes[j], qq[:, off[j]])
        return out

    for it in range(opts.max_iterations):
        a = arrays.take(idx)
        qq = q[idx]
        lr = local(qq, a)
        pose = forward_kinematics(a, lr)
        ep = tp[idx] - pose.end
        err = np.einsum("bi,bi->b", ep, ep)
        cols = []
        for j, t in enumerate(chain.joint_types):
            frame = pose.rot[:, j] @ np.swapaxes(lr[:, j], -1, -2)  # the joint's frame before its rotation
            if t == BALL:
                rx = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), qq[:, off[j]])
                ry = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), qq[:, off[j] + 1])
                cols += [frame[:, :, 0], (frame @ rx)[:, :, 1], (frame @ rx @ ry)[:, :, 2]]
            else:
                cols.append(pose.rot[:, j] @ chain.hinge_axes[j])
        w = np.stack(cols, axis=1)
        joint = np.repeat(np.arange(n), chain.dof_counts)
        jac = np.cross(w, pose.end[:, None] - pose.pos[:, joint])
        e = ep
        if tr is not None:
            eq = rotation_log(tr[idx] @ np.swapaxes(pose.rot[:, -1], -1, -2))
            jac = np.concatenate([jac, ow * w], axis=2)
            e = np.concatenate([ep, ow * eq], axis=1)
            err = err + np.einsum("bi,bi->b", eq, eq)
        jac = np.swapaxes(jac, 1, 2)
        rows, cols_ = jac.shape[1:]
        if cols_ <= rows:
            m = np.swapaxes(jac, 1, 2) @ jac + lam2 * np.eye(cols_)
            dq = spd_solve(m, np.einsum("bri,br->bi", jac, e))
        else:
            m = jac @ np.swapaxes(jac, 1, 2) + lam2 * np.eye(rows)
            dq = np.einsum("bri,br->bi", jac, spd_solve(m, e))
        q[idx] = qq + dq
        iters[idx] = it + 1
        if it + 1 >= opts.max_iterations:  # the write-up tests the iteration count first
            break
        ok = err < opts.seed_threshold
        conv[idx[ok]] = True
        idx = idx[~ok]
        if not len(idx):
            break
    lr = local(q, arrays)
    pose = forward_kinematics(arrays, lr)
    perr = np.linalg.norm(tp - pose.end, axis=1)
    ang = np.zeros(f) if tr is None else np.linalg.norm(rotation_log(tr @ np.swapaxes(pose.rot[:, -1], -1, -2)),
                                                        axis=1)
    warnings = () if conv.all() else (f"{int((~conv).sum())} of {f} frames did not converge",)
    return IKResult(q, lr, conv, iters, perr, perr * opts.units_to_metres, ang, pose.end, pose.rot[:, -1],
                    np.ones(f, dtype=bool), np.zeros(f), warnings)
