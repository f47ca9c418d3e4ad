# SPDX-License-Identifier: GPL-3.0-or-later
"""Damped-least-squares IK over a whole clip: one stated energy, one Levenberg-Marquardt loop (numpy only).

:func:`solve_clip` solves a clip with :class:`SolverOptions` and returns an :class:`IKResult`. The unknowns are the
displacements ``d_f`` ``(n_dof,)`` of the chain from the reference motion ``r_f`` (a ball turns as
``R_r exp([d]x)``, a hinge as ``theta_r + d``), and the solve minimises

    E(d) = sum_f |e_f(d_f)|^2                              the task: hand position (m) and w_o * rotation (rad)
         + mu^2  sum_f |d_f|^2                             stay near the motion (NEAR_WEIGHT, m per rad)
         + rho^2 sum_f |d_{f+1} - d_f|^2                   smooth in time relative to the motion (SMOOTH_WEIGHT)
         + kappa^2 sum_f sum_j max(0, |v_fj| - v_max)^2    the speed limit (SPEED_WEIGHT, SPEED_LIMIT)

with ``v_fj = (r_{f+1} - r_f) + (d_{f+1} - d_f)`` joint j's turn from frame f to f + 1 to first order, subject to the
hinges' limits and, where Max Lean holds, ``|d_thorax| <= L_f`` (kept by projection). Each Gauss-Newton step solves
one block-tridiagonal system (one block per frame) by block cyclic reduction; ``lambda_f`` is each frame's damping,
and a step is kept only where and when it lowers E, so E never rises. Around that one loop: the soft reach
(:mod:`addon.core.reach`), a homotopy in rho down to SMOOTH_WEIGHT, the energy's limit as mu and rho go to 0 (the
polish), an outer re-weighting of the rotation rows and restarts of the frames left unconverged. Each term, weight
and stage is stated, with the reasons and the measurements behind them, in ``docs/solver.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .chain import ArmChain, ChainFrames
from .kernel import (
    _Kernel,
    _q_from_state,
    _reference,
    _rest_state,
    _State,
    _state_from_q,
    _Task,
    block_tridiagonal_solve,
    spd_solve,
)
from .kinematics import chain_arrays, local_rotations
from .options import SolverOptions
from .reach import _reach
from .result import IKResult, validate_inputs
from .transforms import exp_so3, rotation_log

__all__ = ["solve_clip"]

#: mu, metres per radian: a joint 1 rad from its motion weighs like 1 mm of hand error (the null space's anchor)
NEAR_WEIGHT = 1e-3
#: rho, metres per radian: a displacement that changes by 0.1 rad in one frame weighs like 1 mm of hand error
SMOOTH_WEIGHT = 1e-2
#: a start farther than this share of the chain's reach from its targets (a rest start) is far: its hinges near a
#: limit start mid-range, and its motion does not anchor the null space in the homotopy
FAR_REACH = 0.25
#: the homotopy in rho: from RHO_START (metres per radian) down by RHO_STEP per level, at most
#: LEVEL_ITERATIONS iterations a level (and as many for the regularised solve of each outer round)
RHO_START = 10.0
RHO_STEP = 10.0
LEVEL_ITERATIONS = 12
#: a level is done once an iteration lowers its energy by less than this share (it only carries the path on)
LEVEL_FLAT = 0.01
#: an anchored path's levels hold the redundant joints this many times as near the motion (mu): the null space
#: settles where mu puts it within the levels' few iterations (mu's place on the solutions barely depends on its
#: size), which the regularised solve's weaker mu does too slowly
LEVEL_NEAR = 3.0
#: outer rounds that re-weight the energy where its answer breaks a promise (never farther than the motion)
OUTER_ROUNDS = 4
#: the last solve of each round (the regularisation's limit at 0) is damped by at least this (metres)
POLISH_DAMPING = 1e-4
#: position tolerance (metres) on frames whose target the soft reach eased (they are reported out of reach)
EASED_TOLERANCE = 1e-4
#: the curvature (m^2 per rad^2) that freezes a direction held by a bound in a step
FREEZE = 1e6
#: the speed limit: no joint turns faster from one frame to the next than this share of the fastest turn of the
#: motion (joint by joint, of what following the target's departure from the motion's hand path takes, if more) ...
SPEED_LIMIT = 1.25
#: ... beyond which its turn weighs SPEED_WEIGHT metres per radian (0.1 rad over it weighs like 300 mm of hand error; a
#: frame left r short of its target pulls a joint about lever r / SPEED_WEIGHT^2 past the limit: ~0.6 deg out of reach)
SPEED_WEIGHT = 3.0


class _Problem(NamedTuple):
    """One energy over F frames: the task (chain constants, targets, position tolerances and the per-frame factor
    ``wo`` on the orientation rows, as the robust kernel's), the reference motion, weights, bounds, frozen frames."""

    task: _Task
    ref: _State
    near: float  # mu^2 (times the continuation's factor)
    smooth: np.ndarray  # (F - 1,) rho^2 s_f (times the continuation's factor)
    lean: np.ndarray  # (F,) bound on |d_thorax| (inf: none)
    fixed: np.ndarray  # (F,) frames held where they start
    atol: float  # angle tolerance, radians (ignored without a rotation target)
    speed: np.ndarray | float = np.inf  # (F - 1, joints) the speed limit: no joint turns more than this (radians)
    # between frames f and f + 1 (inf: none; joints as :func:`_speeds` orders them)
    turn: np.ndarray | None = None  # (F - 1, n_dof) the motion's own turns between frames (with a speed limit)
    anchored: bool = False  # the motion anchors the null space: the damping is measured mostly in the task's row space


# ----------------------------------------------------------------------------- the energy and its minimiser


def _energy(k: _Kernel, p: _Problem, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Each frame's own terms of E ``(F,)``, the terms between frames ``(F - 1,)`` and the task's evaluation."""
    ev = k.evaluate(p.task, k.state(p.ref, d))
    task = np.einsum("br,br->b", ev[1], ev[1])
    return task + p.near * np.einsum("bi,bi->b", d, d), _smoothness(k, p, d), ev


def _smoothness(k: _Kernel, p: _Problem, d: np.ndarray) -> np.ndarray:
    """The terms between frames ``(F - 1,)``: smoothness relative to the motion, and the speed limit's penalty."""
    diff = d[1:] - d[:-1]
    out = p.smooth * np.einsum("bi,bi->b", diff, diff)
    if np.isfinite(p.speed).any():
        over = np.maximum(_speeds(k, p.turn + diff) - p.speed, 0.0)
        out = out + SPEED_WEIGHT ** 2 * np.einsum("bj,bj->b", over, over)
    return out


def _speeds(k: _Kernel, v: np.ndarray) -> np.ndarray:
    """``(F - 1, joints)`` how far each joint turns (balls, then hinges) given the turns ``v`` ``(F - 1, n_dof)``:
    to first order, the motion's own turn plus the change of the displacement (a ball's local rotation vector)."""
    balls = np.linalg.norm(v[:, k.ball_cols].reshape(len(v), len(k.balls), 3), axis=2)
    return np.concatenate([balls, np.abs(v[:, k.hinge_cols])], axis=1)


def _turns(k: _Kernel, st: _State) -> np.ndarray:
    """``(F - 1, n_dof)`` the turns of a path of poses from each frame to the next (a ball's local rotation vector,
    a hinge's angle)."""
    f = len(st.theta)
    return k.difference(st.take(np.arange(f - 1)), st.take(np.arange(1, f)))


def _shares(own: np.ndarray, sm: np.ndarray) -> np.ndarray:
    """Each frame's share of E: its own terms and half of each smoothness term it is part of."""
    out = own.copy()
    out[1:] += 0.5 * sm
    out[:-1] += 0.5 * sm
    return out


def _normal_equations(k: _Kernel, p: _Problem, d: np.ndarray, ev: tuple
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """The Gauss-Newton model of E at ``d``: the diagonal blocks ``(F, n, n)``, the right-hand side ``(F, n)``
    (``-1/2`` of E's gradient), the blocks coupling the frames ``(F - 1, n, n)`` (None: none) and the damping's
    metric ``M`` ``(F, n, n)``, which each frame's ``lambda_f^2`` scales onto the diagonal blocks."""
    f, n = d.shape
    pose, e, _perr, _ang = ev
    g_task = k.task_jacobian(pose, d, p.task.wo)
    h = np.swapaxes(g_task, 1, 2) @ g_task
    rhs = np.einsum("bri,br->bi", g_task, e) - p.near * d
    coupling = np.zeros(f)
    coupling[1:] += p.smooth
    coupling[:-1] += p.smooth
    diff = d[1:] - d[:-1]
    rhs[1:] -= p.smooth[:, None] * diff
    rhs[:-1] += p.smooth[:, None] * diff
    h += ((p.near + coupling)[:, None, None]) * np.eye(n)
    if p.anchored and p.near > 0.0:
        # the damping measures a step fully in the task's row space (G^T (G G^T)^-1 G) and at mu / lambda_0 of it
        # in the null space, where the energy's own curvature is only mu^2 (+ rho^2): there a step goes most of the
        # way to where mu and rho put the redundant joints (near the motion) each iteration, instead of drifting
        # with the first steps, and a rejected step is still damped in every direction
        gg = g_task @ np.swapaxes(g_task, 1, 2)
        eps = 1e-9 * (1.0 + np.trace(gg, axis1=1, axis2=2))
        metric = np.swapaxes(g_task, 1, 2) @ spd_solve(gg + eps[:, None, None] * np.eye(gg.shape[1]), g_task)
        metric += p.near / k.opts.damping ** 2 * np.eye(n)
    else:
        metric = np.broadcast_to(np.eye(n), (f, n, n))
    sub = -(p.smooth[:, None, None] * np.eye(n)) if p.smooth.any() else None
    if np.isfinite(p.speed).any():
        sub = _speed_limit(k, p, d, h, rhs, sub)
    return h, rhs, sub, metric


def _speed_limit(k: _Kernel, p: _Problem, d: np.ndarray, h: np.ndarray, rhs: np.ndarray,
                 sub: np.ndarray | None) -> np.ndarray | None:
    """The speed limit's penalty ``SPEED_WEIGHT^2 max(0, |v| - speed)^2`` per joint turn ``v`` between frames
    added to the Gauss-Newton model (in place in ``h`` and ``rhs``; returns the coupling blocks, None if none):
    its residual ``SPEED_WEIGHT (|v| - speed) u`` (``u = v / |v|``), with ``dv/dd_{f+1} = -dv/dd_f = I``."""
    v = p.turn + (d[1:] - d[:-1])
    speeds = _speeds(k, v)
    limit = np.broadcast_to(p.speed, speeds.shape)
    active = speeds > limit
    if not active.any():
        return sub
    f, n = d.shape
    if sub is None:
        sub = np.zeros((f - 1, n, n))
    for j in np.flatnonzero(active.any(axis=0)):
        pairs = np.flatnonzero(active[:, j])
        c = k.joint_cols[j]
        vj = v[np.ix_(pairs, c)]
        mag = speeds[pairs, j]
        u = vj / mag[:, None]
        shrink = 1.0 - limit[pairs, j] / mag
        uu = u[:, :, None] * u[:, None, :]
        kk = SPEED_WEIGHT ** 2 * (uu + (shrink ** 2)[:, None, None] * (np.eye(len(c)) - uu))  # K^T K
        kr = SPEED_WEIGHT ** 2 * (mag - limit[pairs, j])[:, None] * u  # K^T r
        block = np.ix_(pairs, c, c)
        h[np.ix_(pairs + 1, c, c)] += kk
        h[block] += kk
        sub[block] -= kk
        rhs[np.ix_(pairs + 1, c)] -= kr
        rhs[np.ix_(pairs, c)] += kr
    return sub


def _minimise(k: _Kernel, p: _Problem, d: np.ndarray, lam0: float | np.ndarray, iterations: int, stop: float,
              floor: float = 1e-9, flat: float = 0.0, trust: float = np.inf, stall: float = 0.0,
              meet: bool = False) -> tuple[np.ndarray, int, np.ndarray, list[float]]:
    """Levenberg-Marquardt on E from ``d`` ``(F, n_dof)``: ``(d, iterations, converged (F,), E per iteration)``.

    Stops when every frame's last step was below ``stop`` radians or its damping reached the cap (it no longer
    improves) or, with ``meet``, it meets its target; when a step kept lowers E by less than ``flat`` of it; or
    after ``iterations``. ``trust``: no frame's step is longer (radians; the polish, whose damping is small, passes
    ``max_step``). ``lam0``: the first damping, one for all frames or ``(F,)``.
    """
    f, n = d.shape
    d = k.clip(p.ref, d.copy())
    own, sm, ev = _energy(k, p, d)
    lam = np.broadcast_to(np.asarray(lam0, dtype=np.float64), (f,)).copy()
    eye = np.eye(n)
    th = k.ball_cols[:3] if len(k.balls) > 1 and np.isfinite(p.lean).any() else None  # Max Lean's columns
    history = [float(own.sum() + sm.sum())]
    last = np.full(f, np.inf)
    it = 0
    with np.errstate(over="ignore", under="ignore", invalid="ignore", divide="ignore"):
        model = None
        for count in range(1, iterations + 1):
            it = count
            if model is None:  # (a rejected step leaves d, and so the model, as they were: only lambda changes)
                model = _normal_equations(k, p, d, ev)
            h0, rhs0, sub0, metric = model
            h = h0 + (lam * lam)[:, None, None] * metric
            rhs = rhs0.copy()
            sub = None if sub0 is None else sub0.copy()
            # bounds the step pushes against are frozen in it: a hinge at its limit, a thorax at Max Lean
            theta = p.ref.theta + d[:, k.hinge_cols]
            g_h = rhs[:, k.hinge_cols]
            blocked = ((theta <= k.lo + 1e-12) & (g_h < 0.0)) | ((theta >= k.hi - 1e-12) & (g_h > 0.0))
            if blocked.any():
                fb, hb = np.nonzero(blocked)
                cols = k.hinge_cols[hb]
                h[fb, cols, cols] += FREEZE
                rhs[fb, cols] = 0.0
            if th is not None:
                v = d[:, th]
                r = np.linalg.norm(v, axis=1)
                u = v / np.maximum(r, 1e-12)[:, None]
                out = np.einsum("bi,bi->b", u, rhs[:, th])
                at = (r >= p.lean * (1.0 - 1e-9)) & (out > 0.0)
                if at.any():
                    h[np.ix_(np.flatnonzero(at), th, th)] += FREEZE * (u[at, :, None] * u[at, None, :])
                    rhs[np.ix_(np.flatnonzero(at), th)] -= out[at, None] * u[at]
            coupled = sub is not None  # (with no term between frames each frame's block is solved on its own)
            if p.fixed.any():
                fx = p.fixed
                h[fx] = eye
                rhs[fx] = 0.0
                if coupled:
                    sub[fx[1:] | fx[:-1]] = 0.0
            step = block_tridiagonal_solve(h, sub, rhs) if coupled else spd_solve(h, rhs)
            # a hinge the step would carry past its limit is stepped onto the limit and held there (an active set)
            t_new = theta + step[:, k.hinge_cols]
            cross = (t_new < k.lo) | (t_new > k.hi)
            if cross.any():
                fb, hb = np.nonzero(cross)
                cols = k.hinge_cols[hb]
                goal = np.clip(t_new, k.lo, k.hi)[fb, hb] - theta[fb, hb]
                h[fb, cols, cols] += FREEZE
                rhs[fb, cols] += FREEZE * goal
                step = block_tridiagonal_solve(h, sub, rhs) if coupled else spd_solve(h, rhs)
            # a trust region where the damping is small (the polish): no frame's step longer than ``trust`` (a step
            # through a singular pose is cut, not lost to a rejection)
            norm = np.linalg.norm(step, axis=1)
            big = norm > trust
            if big.any():
                step[big] *= (trust / norm[big])[:, None]
            trial = k.clip(p.ref, d + step)
            if th is not None:
                r = np.linalg.norm(trial[:, th], axis=1)
                over = r > p.lean
                trial[np.ix_(np.flatnonzero(over), th)] *= (p.lean[over] / r[over])[:, None]
            own_t, sm_t, ev_t = _energy(k, p, trial)
            ok_t = np.isfinite(own_t)
            own_t = np.where(ok_t, own_t, np.inf)
            # the step on the frames whose share of E it lowers, if that lowers E; else the whole step, if that does
            total = own.sum() + sm.sum()
            sm_t = np.where(np.isfinite(sm_t), sm_t, np.inf)
            better = _shares(own_t, sm_t) < _shares(own, sm)
            if better.all():  # (the mixed step is the whole step)
                own_m, sm_m = own_t, sm_t
            else:
                sm_m = _smoothness(k, p, np.where(better[:, None], trial, d))
                own_m = np.where(better, own_t, own)
            if better.any() and own_m.sum() + sm_m.sum() < total:
                keep = better
                lam = np.where(better, np.maximum(lam * 0.3, floor), np.minimum(lam * 4.0, 1e4))
            elif own_t.sum() + sm_t.sum() < total:
                keep, own_m, sm_m = np.ones(f, dtype=bool), own_t, sm_t
                lam = np.maximum(lam * 0.3, floor)
            else:
                keep = np.zeros(f, dtype=bool)
                lam = np.minimum(lam * 4.0, 1e4)
            d_before = d
            share = _shares(own, sm)
            if keep.any():
                model = None
                d = np.where(keep[:, None], trial, d)
                own, sm = own_m, sm_m
                ev = ev_t if keep.all() else _select(keep, ev_t, ev)
            new_total = float(own.sum() + sm.sum())
            history.append(new_total)
            # done: every frame settled (its last step below ``stop``) or stalled (damped to the cap)
            if keep.any():
                moved = np.abs(trial - d_before).max(axis=1)
                if stall > 0.0:  # (a frame whose kept step lowers its share of E by less than ``stall`` of it)
                    moved = np.where(share - _shares(own, sm) < stall * share, 0.0, moved)
                last = np.where(keep, moved, last)
            # (in a limit solve a frame that meets its target, or is damped to the cap, is done)
            done = (_converged(p, ev) | (lam >= 1e4)) if meet else np.zeros(f, dtype=bool)
            flat_step = keep.any() and history[-2] - new_total < flat * new_total
            if ((last < stop) | (lam >= 1e4) | done).all() or flat_step:
                break
            if meet and count < iterations and (~done).sum() * 2 <= f:
                # a limit solve whose frames are mostly done (they meet their target, or stalled): the rest go on
                # alone, their neighbours held as they are
                return _minimise_active(k, p, d, ev, lam, ~done, iterations - count, stop, floor, flat, trust,
                                        stall, meet, it, history)
    return d, it, _converged(p, ev), history


def _minimise_active(k: _Kernel, p: _Problem, d: np.ndarray, ev: tuple, lam: np.ndarray, moving: np.ndarray,
                     iterations: int, stop: float, floor: float, flat: float, trust: float, stall: float,
                     meet: bool, done: int, history: list[float]) -> tuple[np.ndarray, int, np.ndarray, list[float]]:
    """:func:`_minimise` continued on the frames still ``moving``, their neighbours held as they are (the terms of E
    between frames neither of which moves stay as they are, so the same steps lower the same E)."""
    near = moving.copy()
    near[1:] |= moving[:-1]
    near[:-1] |= moving[1:]
    idx = np.flatnonzero(near)
    pair = idx[:-1]
    adjacent = np.diff(idx) == 1
    speed = p.speed
    if np.ndim(speed):
        speed = np.where(adjacent[:, None], speed[pair], np.inf)
    sub = _Problem(p.task.take(idx), p.ref.take(idx), p.near, np.where(adjacent, p.smooth[pair], 0.0),
                   p.lean[idx], p.fixed[idx] | ~moving[idx], p.atol, speed,
                   None if p.turn is None else p.turn[pair], p.anchored)
    own, sm, _ev = _energy(k, sub, d[idx])
    rest = history[-1] - float(own.sum() + sm.sum())  # (the terms that stay as they are)
    part = max(history[-1] - rest, 1e-300)
    d_sub, it, conv_sub, hist_sub = _minimise(k, sub, d[idx], lam[idx], iterations, stop, floor,
                                              flat * history[-1] / part, trust, stall, meet)
    out = d.copy()
    out[idx] = d_sub
    conv = _converged(p, ev)
    conv[idx] = conv_sub
    return out, done + it, conv, history + [rest + e for e in hist_sub[1:]]


def _select(keep: np.ndarray, new: tuple, old: tuple) -> tuple:
    """The evaluation ``new`` on the frames ``keep``, ``old`` elsewhere (nested tuples of arrays)."""
    if isinstance(old, tuple):
        return type(old)(*(_select(keep, a, b) for a, b in zip(new, old))) if hasattr(old, "_fields") \
            else tuple(_select(keep, a, b) for a, b in zip(new, old))
    return np.where(keep.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)


def _converged(p: _Problem, ev: tuple) -> np.ndarray:
    _pose, _e, perr, ang = ev
    return (perr <= p.task.tol) & (ang <= p.atol)


# ----------------------------------------------------------------------------- the clip


def solve_clip(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
               options: SolverOptions | None = None, *, first: np.ndarray | None = None,
               influence: np.ndarray | None = None) -> IKResult:
    """Solve the chain's IK on every frame of a clip: minimise the module's energy E over all frames at once.

    Args:
        chain: the :class:`~addon.core.chain.ArmChain`.
        frames: its per-frame inputs (F frames, chain units); their animated pose is the reference motion.
        target_pos: ``(F, 3)`` end effector targets, chain units (world frame).
        target_rot: ``(F, 3, 3)`` world rotation targets of the last joint, or None for position only.
        options: :class:`SolverOptions` (defaults when None).
        first: ``(n_dof,)`` the pose of frame 0 when it is already solved (robust parametrisation, as
            :attr:`IKResult.q`): a clip solved in chunks passes each chunk's last frame on as the next
            chunk's frame 0, which stays where it is, so the pose path stays continuous across chunks.
        influence: ``(F,)`` in [0, 1]: the solved displacement from the motion is scaled by it per frame (a
            joint-space blend between the motion and the solve, as an edit window blends in and out). The result's
            errors and convergence are the solve's, before the blend; its poses are blended.

    Returns:
        The :class:`IKResult`.

    Raises:
        SolverError: a shape mismatch or NaN/inf in the inputs.
    """
    opts = SolverOptions() if options is None else options
    tp, tr = validate_inputs(chain, frames, target_pos, target_rot)
    scale = float(opts.units_to_metres)
    f = frames.frame_count
    arrays = chain_arrays(chain, frames, scale)
    k = _Kernel(chain, opts, tr is not None)
    goal = tp * scale
    soft_tp, beyond, reach, fade = _reach(k, arrays, goal, opts)
    eased = np.linalg.norm(soft_tp - goal, axis=1) > opts.tolerance
    ref = _reference(k, frames)
    d = k.difference(ref, ref if opts.start == "animated" else _rest_state(k, ref))
    fixed = np.zeros(f, dtype=bool)
    if first is not None:
        fixed[0] = True
        d[0] = k.difference(ref.take([0]), _state_from_q(k, np.asarray(first, dtype=np.float64).reshape(1, -1)))[0]
    smooth = np.full(f - 1, SMOOTH_WEIGHT ** 2)
    thorax = len(k.balls) > 1 and opts.lean_limit < np.pi
    lean = _lean_bounds(fade, opts) if thorax else np.full(f, np.inf)
    task = _Task(arrays, soft_tp, tr, np.where(eased, max(opts.tolerance, EASED_TOLERANCE), opts.tolerance),
                 wo=np.ones(f))
    # the speed limit: no joint turns faster than SPEED_LIMIT times the motion's fastest turn (none: a still motion;
    # nor inside an edit window at full strength, where the hand is pinned however fast the body moves under it)
    turn = _turns(k, ref)
    motion_speed = float(_speeds(k, turn).max(initial=0.0))
    # ... nor, joint by joint, than the fastest turn that joint alone would make to follow the target where it departs
    # from the motion's hand path (a target that jumps, a pin the body moves under): that departure over its lever
    motion = k.pose(arrays, ref)
    lever = np.linalg.norm(motion.end[1:, None] - motion.pos[1:, k.balls + k.hinges], axis=2)
    departs = (np.linalg.norm(np.diff(goal - motion.end, axis=0), axis=1)[:, None] / np.maximum(lever, 1e-9)
               ).max(axis=0, initial=0.0)
    speed = np.broadcast_to(SPEED_LIMIT * np.maximum(motion_speed, departs) if motion_speed > opts.angle_tolerance
                            else np.inf, (f - 1, len(k.joint_cols))).copy()
    if influence is not None:
        full = np.asarray(influence, dtype=np.float64) >= 1.0
        speed[full[1:] & full[:-1]] = np.inf
    p = _Problem(task, ref, NEAR_WEIGHT ** 2, smooth, lean, fixed, float(opts.angle_tolerance), speed, turn)
    # the path first as a heavily smoothed one, then less smoothed level by level (a homotopy in rho), so that every
    # frame settles on the branch of its neighbours (from the motion with the weak rho frames step on their own at
    # first and the path can split between branches, which the small rho cannot join again)
    hand = motion if not d.any() else k.pose(arrays, k.state(ref, d))  # (an animated start is the motion)
    far = bool((np.linalg.norm(soft_tp - hand.end, axis=1) > FAR_REACH * reach).any())
    total = 0
    if far and f > 1:
        # a hinge that starts near a limit (a straight elbow at rest) starts from the middle of its range instead:
        # from there the path bends the way the range allows, not into the stop
        theta = ref.theta + d[:, k.hinge_cols]
        span = k.hi - k.lo
        bounded = np.isfinite(span)
        mid = np.where(bounded, 0.5 * (np.where(bounded, k.lo, 0.0) + np.where(bounded, k.hi, 0.0)), theta)
        near = bounded & (np.minimum(theta - k.lo, k.hi - theta) < 0.25 * span)
        d[:, k.hinge_cols] = np.where(near & ~fixed[:, None], mid, theta) - ref.theta
    # the motion anchors the null space unless it is still (a rest start: its reference is the rest pose), and one
    # frame's pose (a drag) anchors its own (measured: a drag step in 5 iterations instead of 8, no farther from its
    # pose); a start far from its targets is carried there all together from RHO_START, the damping alone keeping its
    # null space; a start near them begins one level lower, at 1 m per rad (a branch flip of 0.1 rad between frames
    # weighs like 10 cm), its motion anchoring the null space already
    anchored = motion_speed > opts.angle_tolerance or f == 1
    carried = far or not anchored
    level = (RHO_START if carried else RHO_START / RHO_STEP) if f > 1 else 0.0
    while level > SMOOTH_WEIGHT * 1.01:
        near = p.near * (1.0 if carried else LEVEL_NEAR ** 2)
        d, it, _c, _h = _minimise(k, p._replace(smooth=np.maximum(p.smooth, level * level), anchored=not carried,
                                                near=near), d, opts.damping, min(LEVEL_ITERATIONS, opts.max_iterations),
                                  opts.null_space_tolerance, flat=LEVEL_FLAT)
        total += it
        level /= RHO_STEP
    if far and not anchored and influence is None and not np.isfinite(lean).any():
        # a still motion far from its targets (a rest start) anchors nothing: from here on mu holds the redundant
        # joints near the path the homotopy carried to the targets, not near that pose, whose nearest solution jumps
        # between frames where the hand moves fast (a held pose near its targets stays the reference; so does the
        # motion where a bound is relative to it, Max Lean, or a blend goes toward it, an edit window)
        ref = k.state(ref, d)
        d = np.zeros_like(d)
        p = p._replace(ref=ref, turn=_turns(k, ref))
    motion_far = np.linalg.norm(goal - motion.end, axis=1)
    for _round in range(OUTER_ROUNDS + 1):
        it = 0
        # (one frame, a drag, too: the near term holds it to the pose it has, its redundant joints settle as a bake's)
        d, it, _c, _h = _minimise(k, p._replace(anchored=anchored), d, opts.damping,
                                           min(LEVEL_ITERATIONS, opts.max_iterations), opts.null_space_tolerance)
        # the limit of the same energy as its regularisation goes to 0 (where the hand pins the pose): the task met
        # to its tolerance by the smallest damped step, the null space left where it is (a weight mu^2 leaves the
        # hand about mu^2 |d| / |J| off); the speed limit stays, so the hand is left short rather than popping
        d, it2, met, history = _minimise(k, p._replace(near=0.0, smooth=np.zeros(f - 1)), d, POLISH_DAMPING,
                                           min(2 * LEVEL_ITERATIONS, opts.max_iterations),
                                           opts.null_space_tolerance, POLISH_DAMPING, trust=opts.max_step,
                                           stall=LEVEL_FLAT, meet=True)
        total += it + it2
        if k.ow is None:
            break
        # never farther from the target than the motion's own pose: there the hand's rotation counts half as much
        worse = (np.linalg.norm(goal - k.pose(arrays, k.state(ref, d)).end, axis=1) > motion_far) & ~fixed
        if not worse.any():
            break
        task.wo[worse] *= 0.5
    if f > 1:  # (a drag keeps its one frame's branch; a frame held by Max Lean is held there from any start)
        d, it = _restart(k, p._replace(task=task), d, ~met & ~eased & ~fixed & ~_at_lean(k, d, lean), opts)
        total += it
    # the residuals are the solve's (what the hand was asked); an influence then blends the pose with the motion
    st = k.state(ref, d)
    pose = k.pose(arrays, st)
    perr = np.linalg.norm(goal - pose.end, axis=1)
    ang = np.zeros(f) if tr is None else np.linalg.norm(rotation_log(tr @ np.swapaxes(pose.rot[:, -1], -1, -2)),
                                                        axis=1)
    conv = (perr <= opts.tolerance) & (ang <= opts.angle_tolerance)
    # frames left short within reach of an oriented solve whose hand's position alone is met from where the solve
    # left them: there the rotation target is what keeps the hand off (reported as the orientation's)
    turn = ~conv & ~eased & (perr <= opts.tolerance) if tr is not None else np.zeros(f, dtype=bool)
    short = ~conv & ~eased & ~turn & ~_at_lean(k, d, lean)
    if tr is not None and k.ow is not None and short.any():
        turn[short] = _position_alone(k, p._replace(task=task), d, np.flatnonzero(short))
    if influence is not None:  # (a frame given as solved, ``first``, is already blended)
        d = d * np.where(fixed, 1.0, np.clip(np.asarray(influence, dtype=np.float64), 0.0, 1.0))[:, None]
        st = k.state(ref, d)
        pose = k.pose(arrays, st)
    held = _at_lean(k, d, lean) & ~conv
    local = local_rotations(chain, arrays, st.ball, st.theta)
    warnings = _report(chain, opts, perr, ang, conv, eased, beyond, held, turn)
    return IKResult(_q_from_state(k, st), local, conv, np.full(f, total, dtype=np.int64), perr / scale, perr, ang,
                    pose.end / scale, pose.rot[:, -1], ~eased, beyond, tuple(warnings), held,
                    np.asarray(history))


def _restart(k: _Kernel, p: _Problem, d: np.ndarray, bad: np.ndarray, opts: SolverOptions
             ) -> tuple[np.ndarray, int]:
    """The frames ``bad`` (left unconverged within reach) solved again one by one from other starts, the polish's
    energy without the terms between frames (hinges at 1/2, 1/100 and 1/4 of their range; the last ball turned 86
    deg about its z), all starts in one batch of at most LEVEL_ITERATIONS iterations: a frame keeps the first start's
    pose where it converges there, that lowers its share of E, and no joint turns past the speed limit to or from its
    neighbours as they are (measured exactly: a restart on another branch can look slow to first order and turn 63
    deg)."""
    bad = np.flatnonzero(bad)
    if not len(bad):
        return d, 0
    f = len(d)
    # the turns a restart may make to or from its neighbours: the speed limit, and between frames where the energy
    # sets none (a still motion; an edit window at full strength) SPEED_LIMIT times the fastest turn of each joint on
    # the path it repairs (a start on another branch must not flip the path where the solve kept it smooth)
    speed = np.broadcast_to(p.speed, (f - 1, len(k.joint_cols)))
    if not np.isfinite(speed).all():
        fastest = _speeds(k, _turns(k, k.state(p.ref, d))).max(axis=0)
        speed = np.where(np.isfinite(speed), speed, SPEED_LIMIT * fastest)
    lo = np.where(np.isfinite(k.lo), k.lo, -np.pi)
    span = np.where(np.isfinite(k.hi - k.lo), k.hi - k.lo, 2.0 * np.pi)
    starts = ((0.5, None), (0.01, None), (0.25, None), (0.5, (0.0, 0.0, 1.5)))
    every = np.tile(bad, len(starts))
    ref = p.ref.take(every)
    st = k.state(ref, d[every])
    theta = np.concatenate([np.broadcast_to(lo + frac * span, (len(bad), len(lo))) for frac, _t in starts])
    ball = st.ball.copy()
    for n, (_frac, turn) in enumerate(starts):
        if turn is not None and k.balls:
            ball[n * len(bad):(n + 1) * len(bad), -1] = ball[n * len(bad):(n + 1) * len(bad), -1] @ exp_so3(
                np.array(turn))
    one = _Problem(p.task.take(every), ref, 0.0, np.zeros(len(every) - 1), p.lean[every],
                   np.zeros(len(every), dtype=bool), p.atol)
    again, total, conv, _h = _minimise(k, one, k.difference(ref, _State(ball, theta)), opts.damping,
                                       min(LEVEL_ITERATIONS, opts.max_iterations), opts.null_space_tolerance,
                                       POLISH_DAMPING, trust=opts.max_step, stall=LEVEL_FLAT, meet=True)
    left = np.ones(len(bad), dtype=bool)
    for n in range(len(starts)):
        ok = conv[n * len(bad):(n + 1) * len(bad)] & left
        if not ok.any():
            continue
        cand = bad[ok]
        trial = d.copy()
        trial[cand] = again[n * len(bad):(n + 1) * len(bad)][ok]
        own, sm, _ev = _energy(k, p, d)
        own_t, sm_t, _ev = _energy(k, p, trial)
        keep = (_shares(own_t, sm_t) < _shares(own, sm))[cand]
        new = k.state(p.ref.take(cand), trial[cand])
        for side, pair in ((-1, cand - 1), (1, cand)):  # the pair (f - 1, f), then (f, f + 1)
            has = (cand + side >= 0) & (cand + side < f)
            nb = cand[has] + side
            old = k.state(p.ref.take(nb), d[nb])
            one_way = (old, new.take(np.flatnonzero(has))) if side < 0 else (new.take(np.flatnonzero(has)), old)
            keep[has] &= ~(_speeds(k, k.difference(*one_way)) > speed[pair[has]]).any(axis=1)
        d = d.copy()
        d[cand[keep]] = trial[cand[keep]]
        left[np.flatnonzero(ok)[keep]] = False
    return d, total


def _position_alone(k: _Kernel, p: _Problem, d: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``(len(idx),)`` whether the hand's position alone (no rotation target) is met on the frames ``idx`` from
    their poses ``d[idx]`` (the polish's energy without the rotation rows, each frame on its own) only with the
    hand's rotation farther off than the angle tolerance: there the rotation target is what keeps the hand off."""
    n = len(idx)
    task = p.task.take(idx)
    one = _Problem(task._replace(tr=None, wo=None), p.ref.take(idx), 0.0, np.zeros(n - 1), p.lean[idx],
                   np.zeros(n, dtype=bool), p.atol)
    opts = k.opts
    alone, _it, met, _h = _minimise(_Kernel(k.chain, opts, False), one, d[idx], opts.damping,
                                    min(LEVEL_ITERATIONS, opts.max_iterations), opts.null_space_tolerance,
                                    POLISH_DAMPING, trust=opts.max_step, stall=LEVEL_FLAT, meet=True)
    return met & (k.evaluate(task, k.state(one.ref, alone))[3] > p.atol)


def _at_lean(k: _Kernel, d: np.ndarray, lean: np.ndarray) -> np.ndarray:
    """``(F,)`` the frames whose thorax is at Max Lean's bound."""
    if len(k.balls) < 2:
        return np.zeros(len(d), dtype=bool)
    return np.isfinite(lean) & (np.linalg.norm(d[:, k.ball_cols[:3]], axis=1) >= lean * (1.0 - 1e-6))


def _lean_bounds(fade: np.ndarray, opts: SolverOptions) -> np.ndarray:
    """``(F,)`` Max Lean's bound on the thorax's turn from its motion: the limit ``L`` where the soft reach fully
    holds (fade 1), rising linearly with the fade's fall to pi (no bound) where it reaches 0: the bound sweeps at most
    ``(pi - L)`` times the fade's change a frame (``L / fade`` swept at ``L dfade / fade^2``, up to 7 deg a frame
    near the fade's low end, and let the thorax go at once there)."""
    return np.where(fade > 0.0, opts.lean_limit + (np.pi - opts.lean_limit) * (1.0 - fade), np.inf)


def _report(chain: ArmChain, opts: SolverOptions, perr: np.ndarray, ang: np.ndarray, conv: np.ndarray,
            eased: np.ndarray, beyond: np.ndarray, held: np.ndarray, turn: np.ndarray) -> list[str]:
    """What the solve found, from its own residuals: one line each, with the frames and sizes (``turn``: the frames
    within reach whose hand's position is met without its rotation target and not with it)."""
    f = len(perr)
    out = []

    def frames_of(mask: np.ndarray) -> str:
        idx = np.flatnonzero(mask)
        shown = ", ".join(str(int(i)) for i in idx[:3])
        return f"frame index {shown}" + (", ..." if len(idx) > 3 else "")

    if held.any():
        out.append(f"{int(held.sum())} of {f} frames would need the {chain.names[0]} turned more than "
                   f"{np.degrees(opts.lean_limit):.0f} deg from its motion ({frames_of(held)}): held within that limit "
                   f"(Max Lean), the hand up to {float(perr[held].max()) * 1000.0:.3g} mm short; raise Max Lean to "
                   "lean farther")
    if eased.any():
        out.append(f"{int(eased.sum())} of {f} frames have the target out of reach or at its edge ({frames_of(eased)}, "
                   f"up to {float(beyond.max()) * 1000.0:.3g} mm beyond): the chain stretches toward it")
    rest = ~conv & ~eased & ~held
    turn = rest & turn
    if turn.any():
        off = float(perr[turn].max()) * 1000.0
        out.append(f"{int(turn.sum())} of {f} frames do not meet the hand's rotation with its position "
                   f"({frames_of(turn)}, " + (f"the hand up to {off:.3g} mm and " if off > opts.tolerance * 1000.0
                                               else "the position met, the rotation up to ")
                   + f"{float(np.degrees(ang[turn].max())):.3g} deg off; from there its position alone is met, with "
                   "the rotation past its tolerance): the rotation target is what holds the hand off; lower the "
                   "Rotation Weight, turn Orientation off, or raise Max Lean")
    stuck = rest & ~turn
    if stuck.any():
        out.append(f"{int(stuck.sum())} of {f} frames did not converge ({frames_of(stuck)}, max position error "
                   f"{float(perr[stuck].max()) * 1000.0:.3g} mm" + (f", up to {float(np.degrees(ang[stuck].max())):.3g}"
                                                                    " deg" if ang.any() else "") + ")")
    return out

