# SPDX-License-Identifier: GPL-3.0-or-later
"""Damped-least-squares (damped pseudoinverse) Jacobian IK, batched over frames (numpy only): the public API.

:func:`solve_sequence` solves a clip (:func:`solve_dls` one frame) with :class:`SolverOptions`
(:mod:`addon.core.options`) and returns an :class:`IKResult`. ``robust`` mode (default) passes through

- :mod:`addon.core.reach`: targets beyond the chain's reach pulled in softly;
- :mod:`addon.core.kernel`: the one DLS kernel (evaluate, step, accept/reject, stop), for a clip and for one
  frame alike, with restarts;
- :mod:`addon.core.coherence`: temporal coherence (seams healed by waves, what they cannot heal eased).

``seed`` mode is the write-up's loop, kept as a short separate function (:func:`_seed_loop`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .chain import BALL, ArmChain, ChainFrames
from .coherence import _coherent, _ease_rounds, _smooth_path
from .errors import SolverError
from .kernel import (
    _dls,
    _Kernel,
    _q_from_state,
    _reference,
    _rest_state,
    _solve_with_restarts,
    _Solved,
    _State,
    _state_from_q,
    _Task,
    spd_solve,
)
from .kinematics import ChainArrays, chain_arrays, forward_kinematics, local_rotations
from .options import MODES, STARTS, SolverOptions
from .reach import _lean_reach, _reach, _smooth_steps
from .transforms import axis_angle_matrix, euler_to_matrix, exp_so3, matrix_to_euler, rotation_log

__all__ = ["SolverOptions", "IKResult", "solve_sequence", "solve_dls", "MODES", "STARTS"]

#: position tolerance (metres) on frames whose target the soft reach eased (they are reported out of reach)
EASED_TOLERANCE = 1e-4


class IKResult(NamedTuple):
    """Per-frame IK results (F frames, n chain joints, n_dof DOF).

    Attributes:
        q: ``(F, n_dof)`` joint values: a ball gives 3 (robust: rotation vector of its local rotation;
            seed: Euler XYZ), a hinge 1 (its angle). Radians.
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


# ----------------------------------------------------------------------------- the clip


def _validate(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None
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
        first: ``(n_dof,)`` the pose of frame 0 when it is already solved (robust parametrisation, as
            :attr:`IKResult.q`): a clip solved in chunks passes each chunk's last frame on as the next
            chunk's frame 0, so the pose path stays continuous across chunks.

    Returns:
        The :class:`IKResult`.

    Raises:
        SolverError: a shape mismatch or NaN/inf in the inputs.
    """
    opts = SolverOptions() if options is None else options
    if influence is not None and opts.mode != "clip":
        raise SolverError(f"influence (a joint-space blend of the solve) needs mode 'clip', got {opts.mode!r}")
    if opts.mode == "clip":
        from .whole_clip import solve_clip  # (it builds on this module's types)
        return solve_clip(chain, frames, target_pos, target_rot, opts, first=first, influence=influence)
    tp, tr = _validate(chain, frames, target_pos, target_rot)
    if opts.mode == "seed":
        return _seed_loop(chain, frames, tp, tr, opts)
    scale = float(opts.units_to_metres)
    arrays = chain_arrays(chain, frames, scale)
    use_orientation = tr is not None  # (a zero weight still asks for the angle: it is just not steered)
    k = _Kernel(chain, opts, use_orientation)
    soft_tp, beyond, reach, fade = _reach(k, arrays, tp * scale, opts)
    # Where the soft reach moved the target the hand is not meant to be on the target: the eased target is
    # met to EASED_TOLERANCE, not to the tolerance (a nearly straight arm converges slowly there).
    eased = np.linalg.norm(soft_tp - tp * scale, axis=1) > opts.tolerance
    ref = _reference(k, frames)
    start = ref if opts.start == "animated" else _rest_state(k, ref)
    given = None if first is None else _state_from_q(k, np.asarray(first, dtype=np.float64).reshape(1, -1))
    # frames beyond the reach whose target stands still need no seam healing between them (the arm points at
    # it; a wave there costs every frame); a target that moves out there is followed smoothly like any other
    moved = np.r_[np.inf, np.linalg.norm(np.diff(tp, axis=0), axis=1) * scale]

    def solve_path(task: _Task, eased: np.ndarray, beyond: np.ndarray, start: _State = start,
                   every_step_smooth: bool = False) -> tuple[_Solved, np.ndarray]:
        """The clip's pose path for ``task`` from ``start``: the solution and the frames eased between branches.
        ``every_step_smooth``: seams are healed also where the target jumps (see the lean limit below)."""
        reachable = ~eased  # out of reach, or eased at its edge by the soft reach
        if opts.coherence and frames.frame_count > 1:
            still_far = (beyond > opts.tolerance) & (moved <= opts.tolerance)
            smooth = np.ones(len(tp), dtype=bool) if every_step_smooth else _smooth_steps(task.tp, reach)
            res = _coherent(k, task, ref, start, reachable, smooth, given, still_far)
            blended = _ease_rounds(k, task, ref, res, reach, smooth)
            _smooth_path(k, task, res, smooth, blended)
            return res, blended
        return _solve_with_restarts(k, task, start, ref, reachable), np.zeros(frames.frame_count, dtype=bool)

    def tolerances(eased: np.ndarray) -> np.ndarray:
        return np.where(eased, max(opts.tolerance, EASED_TOLERANCE), opts.tolerance)

    task = _Task(arrays, soft_tp, tr if use_orientation else None, tolerances(eased))
    # The lean limit holds where the target is out of reach, fading in and out with the soft reach. The clip is
    # solved free first; then the thorax is held on the free solve's path, except where that leans it farther
    # from its motion than the limit allows (the limit going from that lean, fade 0, down to Max Lean, fade 1):
    # there at the free solve's turn scaled back to the allowed lean. That is a smooth path by construction; the
    # arm alone reaches from it (from the free solve: frames not scaled are solved already), its target pulled
    # inside what it reaches from the held shoulder.
    limited = len(k.balls) > 1 and opts.lean_limit < np.pi and bool((fade > 0.0).any())
    f = frames.frame_count
    held = over = None
    if limited:
        free, _ = solve_path(task, eased, beyond)
        turn = rotation_log(np.swapaxes(ref.ball[:, 0], -1, -2) @ free.state.ball[:, 0])
        lean = np.linalg.norm(turn, axis=1)
        allowed = opts.lean_limit + np.maximum(lean - opts.lean_limit, 0.0) * (1.0 - fade)
        hold_at = (fade > 0.0) & (lean > allowed)
        hold = ref.ball[:, 0] @ exp_so3(turn * np.where(hold_at, allowed / np.maximum(lean, 1e-12), 1.0)[:, None])
        soft_tp, over = _lean_reach(k, arrays, tp * scale, soft_tp, _State(np.concatenate(
            [hold[:, None], free.state.ball[:, 1:]], axis=1), free.state.theta), reach, fade, hold_at, opts)
        held = over > opts.tolerance
        beyond = np.maximum(beyond, over)
        eased = np.linalg.norm(soft_tp - tp * scale, axis=1) > opts.tolerance
        task = _Task(arrays, soft_tp, task.tr, tolerances(eased), hold)
        # the frames not scaled keep the free solve's pose: their target is its hand there (an exact solution
        # from where they start), so the arm re-solves only where the thorax moved; and it stays near the free
        # solve's arm (PRIOR_WEIGHT): held, the arm reaching nearly straight while trading position for the hand's
        # rotation would otherwise sit straight (singular) until the target comes far enough in and then bend at
        # once (6 deg in one frame on a clip whose reference moves 1.2)
        done = forward_kinematics(arrays, local_rotations(chain, arrays, free.state.ball, free.state.theta))
        path = task._replace(prior=free.state, tp=np.where(hold_at[:, None], soft_tp, done.end),
                             tol=tolerances(eased & hold_at),
                             tr=None if task.tr is None else np.where(hold_at[:, None, None], task.tr, done.rot[:, -1]))
        # (the free solve has let the pose follow where the target jumps; with the thorax on a smooth path a seam
        # left now is the arm alone changing branch, healed like any other)
        res, blended = solve_path(path, eased & hold_at, np.where(hold_at, beyond, 0.0), free.state, True)
        k.hold_first(res.state.ball, task)  # (a blend between branches may have moved a held thorax)
    else:
        res, blended = solve_path(task, eased, beyond)
    reachable = ~eased
    if use_orientation and opts.coherence:  # (a wave's near miss is what leaves such frames)
        _no_farther(k, task, res, ref, tp * scale, blended)
    local = local_rotations(chain, arrays, res.state.ball, res.state.theta)
    pose = forward_kinematics(arrays, local)
    perr = np.linalg.norm(tp * scale - pose.end, axis=1)
    ang = np.zeros(f) if tr is None else np.linalg.norm(rotation_log(tr @ np.swapaxes(pose.rot[:, -1], -1, -2)),
                                                        axis=1)
    conv = (perr <= opts.tolerance) & (ang <= opts.angle_tolerance if use_orientation else True)
    warnings = []
    leaning = np.zeros(f, dtype=bool)
    if limited:  # held within the lean limit short of the target: out of reach without leaning farther
        leaning = ~conv & held
        if leaning.any():
            lf = np.flatnonzero(leaning)
            warnings.append(f"{len(lf)} of {f} frames would need the {chain.names[0]} turned more than "
                            f"{np.degrees(opts.lean_limit):.0f} deg from its motion to chase a target out of reach "
                            f"(first: frame index {int(lf[0])}): held within that limit (Max Lean), the hand up to "
                            "{:.3g} mm short".format(float(perr[lf].max()) * 1000.0))
    if blended.any():
        bl = np.flatnonzero(blended)
        warnings.append(f"{len(bl)} of {f} frames ease the arm from one solution branch to another (first: frame "
                        f"index {int(bl[0])}, the hand up to {float(perr[bl].max()) * 1000.0:.3g} mm off): no "
                        "smooth pose path reaches the target there")
    if (~reachable).any():
        out = np.flatnonzero(~reachable)
        warnings.append(f"{len(out)} of {f} frames have the target out of reach or at its edge (first: frame index "
                        f"{int(out[0])}, up to {float(beyond.max()) * 1000.0:.3g} mm beyond): the chain stretches "
                        "toward it")
    stuck = ~conv & reachable & ~blended
    if stuck.any():
        bad = np.flatnonzero(stuck)
        warnings.append(f"{len(bad)} of {f} frames did not converge (first: frame index {int(bad[0])}, "
                        f"max position error {float(perr[bad].max()) * 1000.0:.3g} mm)")
    return IKResult(_q_from_state(k, res.state), local, conv, res.iterations, perr / scale, perr, ang,
                    pose.end / scale, pose.rot[:, -1], reachable, beyond, tuple(warnings), leaning)


#: rounds of :func:`_no_farther`, each halving the rotation's weight again
NO_FARTHER_ROUNDS = 6


def _no_farther(k: _Kernel, task: _Task, res: _Solved, ref: _State, tp: np.ndarray, blended: np.ndarray) -> None:
    """Frames the solve leaves farther from their target (``tp`` ``(F, 3)`` metres) than the motion's own pose
    solved again (in place in ``res``), warm from there, with the hand's rotation counting half as much each
    round, until the hand is no farther than in the motion.

    Where position and rotation cannot both be met, the least-squares pose trades a little of one for the
    other; a wave carried through such a frame as a near miss may then end a millimetre farther from the target
    than the pose the user started from, which a user reads as the solver making things worse. Frames eased
    between branches (``blended``) miss on purpose and are left alone.
    """
    arrays = task.arrays

    def distance(st: _State, idx: np.ndarray) -> np.ndarray:
        a = arrays.take(idx)
        return np.linalg.norm(tp[idx] - forward_kinematics(a, local_rotations(k.chain, a, st.ball, st.theta)).end,
                              axis=1)

    every = np.arange(len(tp))
    motion = distance(ref, every)
    now = distance(res.state, every)
    idx = np.flatnonzero((now > motion) & ~blended)
    weight = np.ones(len(tp)) if task.wo is None else task.wo.copy()
    for _ in range(NO_FARTHER_ROUNDS):
        if not len(idx):
            return
        weight[idx] *= 0.5
        again = _dls(k, task.take(idx)._replace(wo=weight[idx]), res.state.take(idx), ref.take(idx))
        d = distance(again.state, idx)
        better = d < now[idx]
        g = idx[better]
        res.state.ball[g], res.state.theta[g] = again.state.ball[better], again.state.theta[better]
        res.iterations[g], now[g] = again.iterations[better], d[better]
        idx = idx[now[idx] > motion[idx]]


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
