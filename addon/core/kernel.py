# SPDX-License-Identifier: GPL-3.0-or-later
"""The damped-least-squares (damped pseudoinverse) IK kernel, batched over problems (numpy only).

Model: see :mod:`addon.core.chain`. Per frame the task error is

    e = [p_target - p_end ; w_o * log(R_target @ R_end^T)]        (6,)  or  (3,) position only

and the Jacobian (:func:`addon.core.kinematics.jacobian`) has the columns ``[w_i x (p_end - p_i) ; w_o w_i]``.
A step is

    dq = (J^T J + lambda^2 I)^-1 J^T e     (n_dof <= rows)   or   dq = J^T (J J^T + lambda^2 I)^-1 e   (else),

the same matrix (push-through identity); the smaller system is solved.

``robust`` mode (default) runs one kernel, :func:`_dls`, for a clip and for one frame alike:
lengths in metres; a ball turns as ``R <- R exp([dq]x)`` (no gimbal lock), a hinge as
``theta <- clip(theta + dtheta)`` inside its limits (a hinge held at a limit while the error pushes it
outward leaves the Jacobian). Levenberg-Marquardt damping per frame: a step that does not lower
``E = |e|^2`` is rejected and lambda grows 4x, an accepted one shrinks it 10x (floor 1e-7). In redundant
cases (fewer task rows than DOF) a null-space term pulls toward a pose ``r``:
``dq = z + J^+ (e - J z)``, ``z = s k (r - q)``; the pull's scale ``s`` doubles on an accepted step and
shrinks 4x on a rejected one, which while ``s > 0.05`` is blamed on the pull alone (lambda is kept).
A frame stops when ``|e_p| <= tolerance`` and the angle error ``<= angle_tolerance`` and (redundant) the
pose has settled, when ``E`` stagnates, or at ``max_iterations``.

The kernel's types: :class:`_Task` (B problems: chain constants, targets, tolerances), :class:`_State` (their
poses), :class:`_Solved` (a solve's outcome) and :class:`_Kernel` (the chain's bookkeeping, evaluate and step).
Callers: :mod:`addon.core.solver` (a clip, one frame) and :mod:`addon.core.coherence` (seams, waves, easing).
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import numpy as np

from .chain import BALL, ArmChain, ChainFrames
from .kinematics import ChainArrays, ChainPose, forward_kinematics, jacobian, local_rotations
from .options import SolverOptions
from .transforms import exp_so3, rotation_angle, rotation_log

#: lowest Levenberg-Marquardt damping
LAMBDA_FLOOR = 1e-7
#: spd_solve: up to this many systems go to LAPACK in one call
SMALL_BATCH = 16
#: a rejected step is blamed on the null-space pull (which then shrinks) while the pull's scale exceeds this
PULL_BLAME = 0.05
#: in redundant cases the null-space pull also pushes a hinge back from a limit it is closer to than this (rad)
LIMIT_MARGIN = np.radians(10.0)
#: the weight (metres-equivalent per radian) of a task's prior pose (:attr:`_Task.prior`): 0.05 m per rad, so a joint
#: 1 deg from it counts like 0.9 mm of hand error
PRIOR_WEIGHT = 0.05
#: a frame whose E fell by less than PROGRESS_MIN (relative) over PROGRESS_WINDOW iterations has stagnated
PROGRESS_WINDOW = 12
PROGRESS_MIN = 1e-4

# ----------------------------------------------------------------------------- the kernel


def spd_solve(m: np.ndarray, b: np.ndarray, small_batch: int = SMALL_BATCH) -> np.ndarray:
    """Solve ``m x = b`` for symmetric positive definite ``(B, k, k)`` systems by Cholesky; ``b`` is ``(B, k)`` or
    ``(B, k, r)`` (r right-hand sides per system, as the whole-clip solver's block cyclic reduction has).

    Written out on frames-last rows (each line below runs over all B systems at once; right-looking, so a column's
    update of the rows below it is one call): numpy's batched
    ``linalg.solve`` pays LAPACK's per-matrix overhead and, with a threaded BLAS on two cores, ran 7x
    slower than this (52 ms against 7 ms for 5,000 6x6 systems) while the rest of the process computes.
    A system that is not positive definite (rounding with a tiny damping) gives NaN, which the kernel
    rejects like any step that does not lower the error. A handful of systems (one frame: a live drag) go
    to LAPACK in one call instead (up to ``small_batch`` systems): there the written-out rows' ~60 numpy calls are
    the cost.
    """
    vec = b.ndim == 2
    rhs = b[..., None] if vec else b
    k = m.shape[-1]
    if len(m) <= small_batch:
        try:
            x = np.linalg.solve(m, rhs)
        except np.linalg.LinAlgError:  # singular: NaN, rejected like a non positive definite system
            x = np.full(rhs.shape, np.nan)
        return x[..., 0] if vec else x
    # right-looking: each column's update of the trailing block in one call, the right-hand sides alongside
    a = np.moveaxis(m, 0, -1).copy()  # (k, k, B)
    x = np.moveaxis(rhs, 0, -1).copy()  # (k, r, B)
    inv = np.empty((k, a.shape[-1]))
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(k):
            inv[j] = 1.0 / np.sqrt(a[j, j])
            col = a[j + 1:, j] * inv[j]
            a[j + 1:, j] = col
            a[j + 1:, j + 1:] -= col[:, None] * col[None, :]
            x[j] *= inv[j]
            x[j + 1:] -= col[:, None] * x[j][None]
        for i in reversed(range(k)):
            x[i] *= inv[i]
            x[:i] -= a[i, :i, None] * x[i][None]
    out = np.moveaxis(x, -1, 0)
    return out[..., 0] if vec else out


class _Task(NamedTuple):
    """B independent problems in metres: chain constants, targets and position tolerances."""

    arrays: ChainArrays
    tp: np.ndarray  # (B, 3)
    tr: np.ndarray | None  # (B, 3, 3)
    tol: np.ndarray  # (B,) metres
    hold: np.ndarray | None = None  # (B, 3, 3) where the first ball stays (the lean limit): the rest solves
    prior: _State | None = None  # a pose each problem's joints are kept near (PRIOR_WEIGHT), or None
    wo: np.ndarray | None = None  # (B,) a factor on the orientation weight (solver._no_farther lowers it)

    def take(self, idx: np.ndarray) -> _Task:
        return _Task(self.arrays.take(idx), self.tp[idx], None if self.tr is None else self.tr[idx], self.tol[idx],
                     None if self.hold is None else self.hold[idx],
                     None if self.prior is None else self.prior.take(idx), None if self.wo is None else self.wo[idx])


class _State(NamedTuple):
    """Poses of B problems: ball rotations ``(B, nb, 3, 3)`` and hinge angles ``(B, nh)``."""

    ball: np.ndarray
    theta: np.ndarray

    def take(self, idx: np.ndarray) -> _State:
        return _State(self.ball[idx], self.theta[idx])


class _Solved(NamedTuple):
    state: _State
    converged: np.ndarray
    iterations: np.ndarray
    energy: np.ndarray  # final E


class _Kernel:
    """The chain's index bookkeeping and the kernel's evaluate / step, shared by every solve of one clip."""

    def __init__(self, chain: ArmChain, opts: SolverOptions, use_orientation: bool) -> None:
        self.chain, self.opts, self.use_orientation = chain, opts, use_orientation
        self.ow = float(opts.orientation_weight) if use_orientation and opts.orientation_weight > 0.0 else None
        self.rows = 3 if self.ow is None else 6
        off = chain.dof_offsets
        self.balls = [k for k, t in enumerate(chain.joint_types) if t == BALL]
        self.hinges = [k for k, t in enumerate(chain.joint_types) if t != BALL]
        self.ball_cols = np.array([off[k] + i for k in self.balls for i in range(3)], dtype=np.intp)
        self.hinge_cols = np.array([off[k] for k in self.hinges], dtype=np.intp)
        lim = np.asarray(chain.limits, dtype=np.float64)[self.hinge_cols]
        if not opts.use_limits:
            lim = np.tile([-np.inf, np.inf], (len(self.hinges), 1))
        self.lo, self.hi = lim[:, 0], lim[:, 1]
        self.redundant = self.rows < chain.n_dof and opts.null_space_gain > 0.0

    def capped(self, iterations: int) -> _Kernel:
        """The same kernel with at most ``iterations`` iterations per solve."""
        return _Kernel(self.chain, replace(self.opts, max_iterations=min(self.opts.max_iterations, iterations)),
                       self.use_orientation)

    def evaluate(self, task: _Task, st: _State) -> tuple[ChainPose, np.ndarray, np.ndarray, np.ndarray]:
        """FK and errors: ``(pose, e (B, rows), |e_p| (B,), angle (B,))``."""
        pose = forward_kinematics(task.arrays, local_rotations(self.chain, task.arrays, st.ball, st.theta))
        ep = task.tp - pose.end
        perr = np.sqrt(np.einsum("bi,bi->b", ep, ep))
        if task.tr is None:
            return pose, ep, perr, np.zeros(len(ep))
        eo = rotation_log(task.tr @ np.swapaxes(pose.rot[:, -1], -1, -2))
        ang = np.linalg.norm(eo, axis=1)
        if self.ow is None:  # a rotation target with weight 0: measured (convergence asks for it), not steered
            return pose, ep, perr, ang
        wo = self.ow if task.wo is None else self.ow * task.wo[:, None]
        return pose, np.concatenate([ep, wo * eo], axis=1), perr, ang

    def energy(self, task: _Task, st: _State, e: np.ndarray) -> np.ndarray:
        """``(B,)`` what a step must lower: ``|e|^2``, plus ``PRIOR_WEIGHT^2 |prior - q|^2`` with a prior."""
        out = np.einsum("br,br->b", e, e)
        if task.prior is not None:
            d = self.difference(st, task.prior)
            out = out + PRIOR_WEIGHT ** 2 * np.einsum("bi,bi->b", d, d)
        return out

    def within(self, task: _Task, perr: np.ndarray, ang: np.ndarray) -> np.ndarray:
        return (perr <= task.tol) & (ang <= self.opts.angle_tolerance)

    def difference(self, st: _State, ref: _State) -> np.ndarray:
        """``(B, n_dof)`` the step that would take ``st`` to ``ref`` (ball: local rotation vector)."""
        z = np.empty((len(st.theta), self.chain.n_dof))
        if self.balls:
            rel = np.swapaxes(st.ball, -1, -2) @ ref.ball
            z[:, self.ball_cols] = rotation_log(rel).reshape(len(z), len(self.ball_cols))
        z[:, self.hinge_cols] = ref.theta - st.theta
        return z

    def advance(self, st: _State, dq: np.ndarray, task: _Task) -> _State:
        ball = st.ball
        if self.balls:
            ball = st.ball @ exp_so3(dq[:, self.ball_cols].reshape(len(dq), len(self.balls), 3))
            self.hold_first(ball, task)
        return _State(ball, np.clip(st.theta + dq[:, self.hinge_cols], self.lo, self.hi))

    @staticmethod
    def hold_first(ball: np.ndarray, task: _Task) -> None:
        """The first ball put back where the task holds it, if it does (in place in ``ball``)."""
        if task.hold is not None:
            ball[:, 0] = task.hold

    def step(self, pose: ChainPose, e: np.ndarray, st: _State, pull: _State | None, lam: np.ndarray,
             scale: np.ndarray, task: _Task) -> tuple[np.ndarray, np.ndarray]:
        """The damped step ``dq`` ``(B, n_dof)`` and its norm (before the ``max_step`` clamp): the task's ``wo``
        scales each problem's orientation rows; a held first ball (:attr:`_Task.hold`) takes no part."""
        jac = jacobian(self.chain, pose, self.ow)
        if task.wo is not None and self.rows == 6:
            jac[:, 3:] *= task.wo[:, None, None]
        first = self.ball_cols[:3] if task.hold is not None else None
        if first is not None:
            jac[:, :, first] = 0.0
        grad = np.einsum("bri,br->bi", jac, e)[:, self.hinge_cols]
        blocked = ((st.theta <= self.lo) & (grad < 0.0)) | ((st.theta >= self.hi) & (grad > 0.0))
        if blocked.any():
            keep = np.ones(jac.shape[::2])
            keep[:, self.hinge_cols] = ~blocked
            jac = jac * keep[:, None, :]
        lam2 = (lam * lam)[:, None]
        if task.prior is not None:
            # the task rows and PRIOR_WEIGHT * (prior - q): the normal equations of the stacked least squares
            n = self.chain.n_dof
            m = np.swapaxes(jac, 1, 2) @ jac
            m[:, range(n), range(n)] += lam2 + PRIOR_WEIGHT ** 2
            rhs = np.einsum("bri,br->bi", jac, e) + PRIOR_WEIGHT ** 2 * self.difference(st, task.prior)
            if first is not None:
                rhs[:, first] = 0.0
            dq = spd_solve(m, rhs)
        elif self.rows < self.chain.n_dof:
            rhs = e
            z = None
            if self.redundant and pull is not None:
                z = self.difference(st, pull)
                # hinges near a limit are pushed back from it (LIMIT_MARGIN), so the redundant joints keep
                # the elbow off its stop instead of running it into the stop and then having to jump
                z[:, self.hinge_cols] += np.maximum(LIMIT_MARGIN - (st.theta - self.lo), 0.0) \
                    - np.maximum(LIMIT_MARGIN - (self.hi - st.theta), 0.0)
                z *= (self.opts.null_space_gain * scale)[:, None]
                z[:, self.hinge_cols] *= ~blocked
                if first is not None:
                    z[:, first] = 0.0
                rhs = e - np.einsum("bri,bi->br", jac, z)
            m = jac @ np.swapaxes(jac, 1, 2)
            m[:, range(self.rows), range(self.rows)] += lam2
            dq = np.einsum("bri,br->bi", jac, spd_solve(m, rhs))
            if z is not None:
                dq += z
        else:
            m = np.swapaxes(jac, 1, 2) @ jac
            n = self.chain.n_dof
            m[:, range(n), range(n)] += lam2
            dq = spd_solve(m, np.einsum("bri,br->bi", jac, e))
        norm = np.linalg.norm(dq, axis=1)
        big = norm > self.opts.max_step
        if big.any():
            dq[big] *= (self.opts.max_step / norm[big])[:, None]
        return dq, norm


def _dls(k: _Kernel, task: _Task, start: _State, pull: _State | None) -> _Solved:
    """Solve B problems from ``start`` (null-space pull toward ``pull`` in redundant cases).

    Frames that stop are written out and dropped from the working set (compacted once a fifth of it
    has stopped), so a few slow frames do not keep the whole batch iterating.
    """
    opts = k.opts
    b = len(start.theta)
    out = _State(start.ball.copy(), start.theta.copy())
    conv_out = np.zeros(b, dtype=bool)
    iters_out = np.zeros(b, dtype=np.int64)
    energy_out = np.zeros(b)
    cur = np.arange(b)
    tk, st, pl = task, _State(start.ball.copy(), start.theta.copy()), pull  # st is updated in place
    k.hold_first(st.ball, task)  # (a start carried from a neighbour: its first ball where this frame holds it)
    pose, e, perr, ang = k.evaluate(tk, st)
    energy = k.energy(tk, st, e)
    conv = k.within(tk, perr, ang)
    lam = np.full(b, float(opts.damping))
    scale = np.ones(b)
    settled = np.zeros(b, dtype=np.int64)
    mark = energy.copy()
    done = np.zeros(b, dtype=bool)
    # nothing to do for a frame already on target in a non-redundant case
    done |= conv & (not k.redundant or pull is None)
    settle_limit = opts.settle_limit
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for it in range(opts.max_iterations + 1):
            if done.any():
                fin = np.flatnonzero(done)
                g = cur[fin]
                out.ball[g], out.theta[g] = st.ball[fin], st.theta[fin]
                conv_out[g], iters_out[g], energy_out[g] = conv[fin], it, energy[fin]
                keep = ~done
                if not keep.any():
                    break
                cur = cur[keep]
                tk, st = tk.take(keep), st.take(keep)
                pl = None if pl is None else pl.take(keep)
                pose = ChainPose(pose.rot[keep], pose.pos[keep], pose.end[keep])
                e, energy, conv, lam, scale, settled, mark = (a[keep] for a in (e, energy, conv, lam, scale,
                                                                                 settled, mark))
                done = np.zeros(len(cur), dtype=bool)
            if it == opts.max_iterations:  # the rest stop here (written out above on the way out)
                g = cur
                out.ball[g], out.theta[g] = st.ball, st.theta
                conv_out[g], iters_out[g], energy_out[g] = conv, it, energy
                break
            dq, norm = k.step(pose, e, st, pl, lam, scale, tk)
            trial = k.advance(st, dq, tk)
            pose_t, e_t, perr_t, ang_t = k.evaluate(tk, trial)
            energy_t = k.energy(tk, trial, e_t)
            conv_t = k.within(tk, perr_t, ang_t)
            ok = np.isfinite(energy_t) & ((energy_t < energy) | (conv & conv_t))
            # an accepted step that gains almost nothing off target: the least-squares pose (out of reach)
            flat = ok & ~conv_t & (energy - energy_t <= 1e-10 * energy)
            blame = ~ok & (scale > PULL_BLAME) if (k.redundant and pl is not None) else np.zeros(len(ok), bool)
            if ok.any():
                st.ball[ok], st.theta[ok] = trial.ball[ok], trial.theta[ok]
                pose.rot[ok], pose.pos[ok], pose.end[ok] = pose_t.rot[ok], pose_t.pos[ok], pose_t.end[ok]
                e[ok], energy[ok], conv[ok] = e_t[ok], energy_t[ok], conv_t[ok]
            lam = np.where(ok, np.maximum(lam * 0.1, LAMBDA_FLOOR), np.where(blame, lam, lam * 4.0))
            scale = np.where(ok, np.minimum(scale * 2.0, 1.0), np.where(blame, scale * 0.25, scale))
            settled = np.where(conv, settled + 1, 0)
            if k.redundant and pl is not None:
                done |= conv & ((norm < opts.null_space_tolerance) | (settled >= settle_limit))
            else:
                done |= conv
            done |= flat
            if (it + 1) % PROGRESS_WINDOW == 0:
                done |= ~conv & (energy > mark * (1.0 - PROGRESS_MIN))
                mark = energy.copy()
    return _Solved(out, conv_out, iters_out, energy_out)


# ----------------------------------------------------------------------------- starts, restarts, displacements


def _state_from_q(k: _Kernel, q: np.ndarray) -> _State:
    ball = exp_so3(q[:, k.ball_cols].reshape(len(q), len(k.balls), 3)) if k.balls else np.zeros((len(q), 0, 3, 3))
    return _State(ball, q[:, k.hinge_cols].copy())


def _reference(k: _Kernel, frames: ChainFrames) -> _State:
    """The reference motion: the frames' animated pose, hinges clipped into their limits."""
    ref = _state_from_q(k, np.asarray(frames.q_animated, dtype=np.float64))
    return _State(ref.ball, np.clip(ref.theta, k.lo, k.hi))


def _rest_state(k: _Kernel, like: _State) -> _State:
    """The rest pose for as many problems as ``like``: balls identity, hinges 0 clamped into their limits."""
    return _State(np.broadcast_to(np.eye(3), like.ball.shape).copy(),
                  np.broadcast_to(np.clip(0.0, k.lo, k.hi), like.theta.shape).copy())


def _q_from_state(k: _Kernel, st: _State) -> np.ndarray:
    q = np.empty((len(st.theta), k.chain.n_dof))
    if k.balls:
        q[:, k.ball_cols] = rotation_log(st.ball).reshape(len(q), len(k.ball_cols))
    q[:, k.hinge_cols] = st.theta
    return q


def _compose(k: _Kernel, base: _State, disp: np.ndarray, factor: float | np.ndarray) -> _State:
    """``base + factor * disp`` with ``disp`` ``(B, n_dof)`` from :meth:`_Kernel.difference` (base to pose);
    ``factor`` a number or ``(B,)``."""
    w = np.asarray(factor, dtype=np.float64).reshape(-1, 1)
    step = disp * w
    ball = base.ball
    if k.balls:
        ball = base.ball @ exp_so3(step[:, k.ball_cols].reshape(len(disp), len(k.balls), 3))
    return _State(ball, np.clip(base.theta + step[:, k.hinge_cols], k.lo, k.hi))


def _distance(k: _Kernel, a: _State, b: _State) -> np.ndarray:
    """Largest joint rotation (radians) between two poses of B problems."""
    d = np.abs(a.theta - b.theta).max(axis=1) if k.hinges else np.zeros(len(a.theta))
    if k.balls:
        d = np.maximum(d, rotation_angle(a.ball, b.ball).max(axis=1))
    return d


def _joint_size(k: _Kernel, dq: np.ndarray) -> np.ndarray:
    """``(B,)`` the largest joint rotation (radians) in steps ``dq`` ``(B, n_dof)``."""
    size = np.abs(dq[:, k.hinge_cols]).max(axis=1) if k.hinges else np.zeros(len(dq))
    if k.balls:
        size = np.maximum(size, np.linalg.norm(dq[:, k.ball_cols].reshape(len(dq), len(k.balls), 3), axis=2).max(1))
    return size


def _solve_with_restarts(k: _Kernel, task: _Task, start: _State, pull: _State | None,
                         reachable: np.ndarray) -> _Solved:
    """:func:`_dls`, then frames that stopped unconverged within reach again from other starts (best kept).

    The starts: hinges at 1/2, 1/100 and 1/4 of their range (a straight arm at its stop is a local
    minimum), then the shoulder ball turned 86 degrees about its local z and x.
    """
    res = _dls(k, task, start, pull)
    lo = np.where(np.isfinite(k.lo), k.lo, -np.pi)
    span = np.where(np.isfinite(k.hi - k.lo), k.hi - k.lo, 2.0 * np.pi)
    plan = ((0.5, None), (0.01, None), (0.25, None), (0.5, (0.0, 0.0, 1.5)), (0.5, (1.5, 0.0, 0.0)))
    for frac, turn in plan[:k.opts.restarts]:
        bad = np.flatnonzero(~res.converged & reachable)
        if not len(bad):
            break
        st = start.take(bad)
        theta = np.broadcast_to(lo + frac * span, st.theta.shape).copy()
        ball = st.ball.copy()
        if turn is not None and k.balls:
            ball[:, -1] = ball[:, -1] @ exp_so3(np.array(turn))
        again = _dls(k, task.take(bad), _State(ball, theta), None if pull is None else pull.take(bad))
        better = again.converged | (again.energy < res.energy[bad])
        g = bad[better]
        res.state.ball[g], res.state.theta[g] = again.state.ball[better], again.state.theta[better]
        res.converged[g], res.energy[g] = again.converged[better], again.energy[better]
        res.iterations[g] = again.iterations[better]
    return res
