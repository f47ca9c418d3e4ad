# SPDX-License-Identifier: GPL-3.0-or-later
"""Damped-least-squares (damped pseudoinverse) Jacobian IK, batched over frames (numpy only).

Model: see :mod:`addon.core.chain`. Per frame the task error is

    e = [p_target - p_end ; w_o * log(R_target @ R_end^T)]        (6,)  or  (3,) position only

and the Jacobian (:func:`addon.core.chain.jacobian`) has the columns ``[w_i x (p_end - p_i) ; w_o w_i]``.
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

Temporal coherence (:func:`_coherent`): a smooth target path must give a smooth pose path, also where
the clip does not guide the solver (its keys deleted, a target out of reach). Every frame is solved on its
own from the reference (animated) pose; where a frame's solution lies more than :data:`SEAM` from its left
neighbour's carried one frame on along the reference motion (``start = ref(f) + D``, ``D = q(f-1) -
ref(f-1)``, the null-space pull aiming at ``ref(f) + (1 - leak) D``: displacement mapping in time), a wave
carries the left solution on, all waves batched, until it merges into the solution already there. What the
waves cannot heal (a branch that ends, a seam whose wave would lead the pose far away) :func:`_ease` blends
over a window long enough to cross it at the path's own pace, the hand missing the target briefly. Targets
beyond the chain's reach are pulled in softly (:func:`_reach`), so the arm stretches toward them without a
flip or a snap.

``seed`` mode is the write-up's loop, kept as a short separate function (:func:`_seed_loop`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from .chain import (
    BALL,
    ArmChain,
    ChainArrays,
    ChainFrames,
    ChainPose,
    chain_arrays,
    forward_kinematics,
    jacobian,
    local_rotations,
)
from .errors import SolverError
from .transforms import axis_angle_matrix, euler_to_matrix, exp_so3, matrix_to_euler, rotation_angle, rotation_log

__all__ = ["SolverOptions", "IKResult", "solve_sequence", "solve_dls", "MODES", "STARTS"]

MODES = ("robust", "seed")
STARTS = ("animated", "rest")
#: lowest Levenberg-Marquardt damping
LAMBDA_FLOOR = 1e-7
#: spd_solve: up to this many systems go to LAPACK in one call
SMALL_BATCH = 16
#: a rejected step is blamed on the null-space pull (which then shrinks) while the pull's scale exceeds this
PULL_BLAME = 0.05
#: in redundant cases the null-space pull also pushes a hinge back from a limit it is closer to than this (rad)
LIMIT_MARGIN = np.radians(10.0)
#: a frame whose E fell by less than PROGRESS_MIN (relative) over PROGRESS_WINDOW iterations has stagnated
PROGRESS_WINDOW = 12
PROGRESS_MIN = 1e-4
#: two poses closer than this (radians, any joint) are the same pose: a seam wave stops there
MATCH = np.radians(0.05)
#: a frame whose solution lies farther than this from its left neighbour's carried one on (radians) is a seam
SEAM = np.radians(1.0)
#: position tolerance (metres) on frames whose target the soft reach eased (they are reported out of reach)
EASED_TOLERANCE = 1e-4
#: a wave goes on through a frame it misses by less than this (metres, or metres-equivalent with the rotation
#: rows) where staying on the target would take a jump to another branch
NEAR_MISS = 0.1
#: targets beyond the reach are eased to at most this share of it inside (the knee's asymptote, see :func:`_reach`)
REACH_MARGIN = 0.003
#: iterations of a frame solved warm from its neighbour (seam checks and waves): it starts next to its solution
WARM_ITERATIONS = 12
#: rounds of seam detection and healing (a wave that ends on a solution that later pops leaves a seam there)
ROUNDS = 6
#: a seam wave within this of the solution it runs into (radians) merges with it ...
MERGE = np.radians(20.0)
#: ... by this much per frame (radians), or by half of the rest once that is less
MERGE_STEP = np.radians(0.75)
# _ease: a step of the pose path faster than EASE_TRIGGER times the speed limit is eased over a window that
# crosses it at EASE_SHARE of the limit (a smoothstep's steepest step is 1.5x its mean); a re-solved frame
# is kept where it lands within EASE_SLACK of the limit from its blend; the limit is at least EASE_FLOOR, the
# reference motion's fastest step and EASE_CONTEXT times the path's median step around; EASE_ROUNDS passes;
# a window whose steepest step does not fall below EASE_GAIN of what it was is left as it was
EASE_TRIGGER = 1.9
EASE_SHARE = 0.75
EASE_SLACK = 0.25
EASE_FLOOR = np.radians(2.0)
EASE_CONTEXT = 1.5
EASE_AROUND = 12
EASE_UNGUIDED = np.radians(15.0)
EASE_ROUNDS = 3
EASE_GAIN = 0.9


@dataclass(frozen=True)
class SolverOptions:
    """Solver settings, validated once when made (``SolverError`` names the option and its range).

    Attributes:
        mode: ``"robust"`` or ``"seed"`` (the write-up's loop).
        damping: lambda > 0 (seed: constant; robust: the initial adaptive damping, J in metres).
        max_iterations: steps per frame (per solve attempt), >= 1.
        tolerance: position tolerance in metres, > 0 (robust).
        angle_tolerance: orientation tolerance in radians, > 0 (robust).
        orientation_weight: metres per radian of the orientation rows (seed: file units), >= 0.
        units_to_metres: metres per chain unit (robust), > 0.
        start: the pose each segment head (and each frame without coherence) starts from:
            ``"animated"`` or ``"rest"`` (balls identity, hinges 0 clamped into the limits).
        use_limits: enforce the chain's hinge limits.
        null_space_gain: gain k of the null-space pull (redundant cases), >= 0.
        null_space_tolerance: once the task is met, keep settling in the null space until the step
            is below this many radians (or ``settle_iterations`` passed).
        settle_iterations: at most this many settling iterations (0: settle to ``null_space_tolerance``).
        max_step: largest step norm per iteration, radians, > 0.
        seed_threshold: seed mode's stop threshold on ``|e_p|^2 + |e_q|^2`` (0.1 in the write-up).
        restarts: frames that stop unconverged (within reach) are solved again from up to this many
            other starts; the best result is kept (the first solve of each segment head only).
        coherence: solve each frame warm from its neighbour (see the module docstring); off: every
            frame independently from ``start``.
        leak: per frame, the share of the displacement from the reference motion that the null-space
            pull gives back, in [0, 1].
        soft_reach: fraction of the chain's reach over which targets beyond it are pulled in softly, [0, 0.5).
        reach_window: frames over which that soft reach fades in and out around frames out of reach, >= 0.
        lean_limit: radians, in (0, pi]: in chains with more than one ball (THORAX), the farthest the first
            ball (the thorax) turns from the reference pose; a target the chain reaches only by leaning
            farther is out of reach (pi, the default: no limit). A limit also keeps the solver from poses
            it could reach by another branch, so a tight one can leave reachable frames short.
    """

    mode: str = "robust"
    damping: float = 0.1
    max_iterations: int = 100
    tolerance: float = 1e-5
    angle_tolerance: float = 1e-4
    orientation_weight: float = 1.0
    units_to_metres: float = 1.0
    start: str = "animated"
    use_limits: bool = True
    null_space_gain: float = 0.8
    null_space_tolerance: float = 1e-4
    settle_iterations: int = 2
    max_step: float = 0.6
    seed_threshold: float = 0.1
    restarts: int = 5
    coherence: bool = True
    leak: float = 0.05
    soft_reach: float = 0.05
    reach_window: int = 24
    lean_limit: float = float(np.pi)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SolverError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.start not in STARTS:
            raise SolverError(f"start must be one of {STARTS}, got {self.start!r}")
        for name in ("damping", "tolerance", "angle_tolerance", "units_to_metres", "max_step", "seed_threshold"):
            _check(name, getattr(self, name), 0.0, np.inf, open_low=True)
        for name in ("orientation_weight", "null_space_gain", "null_space_tolerance"):
            _check(name, getattr(self, name), 0.0, np.inf)
        _check("leak", self.leak, 0.0, 1.0)
        _check("lean_limit", self.lean_limit, 0.0, np.pi, open_low=True)
        _check("soft_reach", self.soft_reach, 0.0, 0.5, open_high=True)
        for name, low in (("max_iterations", 1), ("settle_iterations", 0), ("restarts", 0), ("reach_window", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise SolverError(f"{name} must be an integer >= {low}, got {v!r}")

    @property
    def settle_limit(self) -> int:
        """Settling iterations allowed after the task is met (``settle_iterations``; 0 means no limit)."""
        return self.settle_iterations if self.settle_iterations > 0 else self.max_iterations


def _check(name: str, value: object, low: float, high: float, *, open_low: bool = False,
           open_high: bool = False) -> None:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) \
        and np.isfinite(value) and (value > low if open_low else value >= low) \
        and (value < high if open_high else value <= high)
    if not ok:
        lo = f"> {low:g}" if open_low else f">= {low:g}"
        hi = "" if high == np.inf else (f" and < {high:g}" if open_high else f" and <= {high:g}")
        raise SolverError(f"{name} must be a finite number {lo}{hi}, got {value!r}")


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


# ----------------------------------------------------------------------------- the kernel


def spd_solve(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``m x = b`` for symmetric positive definite ``(B, k, k)`` systems, ``b`` ``(B, k)``, by Cholesky.

    Written out on frames-last rows (each line below runs over all B systems at once): numpy's batched
    ``linalg.solve`` pays LAPACK's per-matrix overhead and, with a threaded BLAS on two cores, ran 7x
    slower than this (52 ms against 7 ms for 5,000 6x6 systems) while the rest of the process computes.
    A system that is not positive definite (rounding with a tiny damping) gives NaN, which the kernel
    rejects like any step that does not lower the error. A handful of systems (one frame: a live drag) go
    to LAPACK in one call instead: there the written-out rows' ~60 numpy calls are the cost.
    """
    k = m.shape[-1]
    if len(m) <= SMALL_BATCH:
        try:
            return np.linalg.solve(m, b[..., None])[..., 0]
        except np.linalg.LinAlgError:  # singular: NaN, rejected like a non positive definite system
            return np.full(b.shape, np.nan)
    a = np.moveaxis(m, 0, -1)
    low = [[np.empty(0)] * k for _ in range(k)]
    inv = [np.empty(0)] * k
    for j in range(k):
        d = a[j, j].copy()
        for p in range(j):
            d -= low[j][p] * low[j][p]
        inv[j] = 1.0 / np.sqrt(d)
        for i in range(j + 1, k):
            v = a[i, j].copy()
            for p in range(j):
                v -= low[i][p] * low[j][p]
            low[i][j] = v * inv[j]
    z: list[np.ndarray] = []
    for i in range(k):
        v = b[:, i].copy()
        for p in range(i):
            v -= low[i][p] * z[p]
        z.append(v * inv[i])
    x: list[np.ndarray] = [np.empty(0)] * k
    for i in reversed(range(k)):
        v = z[i]
        for p in range(i + 1, k):
            v = v - low[p][i] * x[p]
        x[i] = v * inv[i]
    return np.stack(x, axis=1)


class _Task(NamedTuple):
    """B independent problems in metres: chain constants, targets and position tolerances."""

    arrays: ChainArrays
    tp: np.ndarray  # (B, 3)
    tr: np.ndarray | None  # (B, 3, 3)
    tol: np.ndarray  # (B,) metres
    lean: np.ndarray | None = None  # (B, 3, 3) the first ball's reference rotation, when its lean is limited

    def take(self, idx: np.ndarray) -> _Task:
        return _Task(self.arrays.take(idx), self.tp[idx], None if self.tr is None else self.tr[idx], self.tol[idx],
                     None if self.lean is None else self.lean[idx])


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
        return pose, np.concatenate([ep, self.ow * eo], axis=1), perr, ang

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
            if task.lean is not None:
                ball[:, 0] = self.within_lean(ball[:, 0], task.lean)
        return _State(ball, np.clip(st.theta + dq[:, self.hinge_cols], self.lo, self.hi))

    def lean_of(self, first: np.ndarray, lean_ref: np.ndarray) -> np.ndarray:
        """``(B,)`` how far (radians) the first ball is turned from its reference rotation."""
        return rotation_angle(lean_ref, first)

    def within_lean(self, first: np.ndarray, lean_ref: np.ndarray) -> np.ndarray:
        """The first ball's rotations ``(B, 3, 3)`` turned back into ``lean_limit`` of their reference."""
        v = rotation_log(np.swapaxes(lean_ref, -1, -2) @ first)
        n = np.linalg.norm(v, axis=1)
        over = n > self.opts.lean_limit
        if not over.any():
            return first
        out = first.copy()
        out[over] = lean_ref[over] @ exp_so3(v[over] * (self.opts.lean_limit / n[over])[:, None])
        return out

    def step(self, pose: ChainPose, e: np.ndarray, st: _State, pull: _State | None, lam: np.ndarray,
             scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The damped step ``dq`` ``(B, n_dof)`` and its norm (before the ``max_step`` clamp)."""
        jac = jacobian(self.chain, pose, self.ow)
        grad = np.einsum("bri,br->bi", jac, e)[:, self.hinge_cols]
        blocked = ((st.theta <= self.lo) & (grad < 0.0)) | ((st.theta >= self.hi) & (grad > 0.0))
        if blocked.any():
            keep = np.ones(jac.shape[::2])
            keep[:, self.hinge_cols] = ~blocked
            jac = jac * keep[:, None, :]
        lam2 = (lam * lam)[:, None]
        if self.rows < self.chain.n_dof:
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
    pose, e, perr, ang = k.evaluate(tk, st)
    energy = np.einsum("br,br->b", e, e)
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
            dq, norm = k.step(pose, e, st, pl, lam, scale)
            trial = k.advance(st, dq, tk)
            pose_t, e_t, perr_t, ang_t = k.evaluate(tk, trial)
            energy_t = np.einsum("br,br->b", e_t, e_t)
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


# ----------------------------------------------------------------------------- reach


def _reach_length(k: _Kernel, arrays: ChainArrays) -> np.ndarray:
    """``(F,)`` how far the end effector gets from the chain's first joint (metres).

    Balls turn freely, so each ball after the first adds its offset's length; the hinges after the last
    ball (elbow, wrist) are searched inside their limits for the longest reach of the end effector from
    that ball (a straight arm when the limits allow one; less when the elbow cannot straighten or the hand
    is not in line with the forearm): a 24-point grid per hinge, then a 9-point one around each frame's
    best, with a slack of 5e-5 of the length for what the grid misses. Other chains: the sum of the lengths.
    """
    types = k.chain.joint_types
    balls = [j for j, t in enumerate(types) if t == BALL]
    tail = list(range(balls[-1] + 1, len(types))) if balls else []
    total = np.linalg.norm(arrays.pre_p[:, 1:], axis=-1).sum(axis=1) + float(np.linalg.norm(arrays.end))
    if not balls or not 1 <= len(tail) <= 2:
        return total
    f = len(arrays.base_p)
    lo = np.where(np.isfinite(k.lo), k.lo, -np.pi)[-len(tail):]
    hi = np.where(np.isfinite(k.hi), k.hi, np.pi)[-len(tail):]

    def turned(axis: np.ndarray, x: np.ndarray, ang: np.ndarray) -> np.ndarray:
        """``Rot(axis, ang) x`` ``(F, G, 3)`` for vectors ``x`` ``(F, 3)`` and angles ``(F, G)``."""
        return np.einsum("fgab,fb->fga", axis_angle_matrix(axis, ang), x)

    def lengths(angles: list[np.ndarray]) -> np.ndarray:
        """``(F, G1[, G2])`` reach for per-frame angle grids ``(F, G)`` of each tail hinge.

        With ``M_j = pre_r_j fixed_j Rot(a_j, theta_j)``: one hinge reaches ``|p_j + M_j e|``; two reach
        ``|p_1 + M_1 u|`` with ``u = p_2 + M_2 e``, whose square is ``|p_1|^2 + |u|^2 + 2 (M_1^T p_1) . u``.
        """
        last = tail[-1]
        r_last = arrays.pre_r[:, last] @ arrays.fixed[:, last]
        end = np.broadcast_to(arrays.end, (f, 3))
        u = np.einsum("fab,fgb->fga", r_last, turned(k.chain.hinge_axes[last], end, angles[-1]))
        u = u + arrays.pre_p[:, last, None, :]  # (F, G_last, 3), from the last hinge's joint
        if len(tail) == 1:
            return np.linalg.norm(u, axis=-1)
        j = tail[0]
        r1 = arrays.pre_r[:, j] @ arrays.fixed[:, j]
        p1 = arrays.pre_p[:, j]
        # the vector from joint j to the end is p_1 + M_1 u; its length with M_1 = R1 Rot(a, t):
        # |p1|^2 + |u|^2 + 2 (Rot(a, -t) R1^T p1) . u
        w = turned(k.chain.hinge_axes[j], np.einsum("fba,fb->fa", r1, p1), -angles[0])  # (F, G1, 3)
        sq = np.einsum("fa,fa->f", p1, p1)[:, None, None] + np.einsum("fha,fha->fh", u, u)[:, None, :] \
            + 2.0 * (w @ np.swapaxes(u, 1, 2))
        return np.sqrt(np.maximum(sq, 0.0))

    coarse = [np.broadcast_to(np.linspace(lo[h], hi[h], 24), (f, 24)) for h in range(len(tail))]
    d = lengths(coarse)
    best = np.unravel_index(d.reshape(f, -1).argmax(axis=1), d.shape[1:])
    fine = []
    for h in range(len(tail)):
        step = (hi[h] - lo[h]) / 23.0
        centre = coarse[h][np.arange(f), best[h]]
        fine.append(np.clip(centre[:, None] + step * np.linspace(-1.0, 1.0, 9), lo[h], hi[h]))
    far = lengths(fine).reshape(f, -1).max(axis=1) * (1.0 + 5e-5)
    return np.linalg.norm(arrays.pre_p[:, 1:balls[-1] + 1], axis=-1).sum(axis=1) + far


def _reach(k: _Kernel, arrays: ChainArrays, tp: np.ndarray, opts: SolverOptions
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets pulled softly inside the chain's reach, and how far beyond the reach each frame's target is.

    The reach is :func:`_reach_length` from the chain's first joint. Where targets leave it, a ``tanh``
    knee over the last ``soft_reach`` of the reach maps every distance inside, at most :data:`REACH_MARGIN` of
    it short of the reach (a straight arm is singular: its hinges would jitter from frame to frame); the knee
    fades in and out over ``reach_window`` frames around those frames (a max filter, then a triangle), so the
    mapped path stays smooth in time and frames far from them keep their exact targets.

    Returns:
        ``(targets (F, 3), beyond (F,), reach (F,))`` in metres.
    """
    first = arrays.base_p + np.einsum("fij,fj->fi", arrays.base_r, arrays.pre_p[:, 0])
    length = _reach_length(k, arrays)
    v = tp - first
    d = np.linalg.norm(v, axis=1)
    beyond = np.maximum(d - length, 0.0)
    out = beyond > opts.tolerance
    if not out.any() or opts.soft_reach <= 0.0:
        return tp, beyond, length
    w = out.astype(np.float64)
    n = int(opts.reach_window)
    if n > 0:
        pad = np.pad(w, n)
        w = np.lib.stride_tricks.sliding_window_view(pad, 2 * n + 1).max(axis=1)
        tri = np.concatenate([np.arange(1, n + 2), np.arange(n, 0, -1)]).astype(np.float64)
        w = np.convolve(np.pad(w, n, mode="edge"), tri / tri.sum(), mode="valid")
    knee = length * (1.0 - opts.soft_reach * w)
    # the knee's asymptote stays REACH_MARGIN inside the reach: at the reach itself the arm is straight, a
    # singular pose where the hinges wander by degrees from frame to frame within the eased tolerance
    zone = np.maximum(length * (1.0 - REACH_MARGIN * w) - knee, 1e-12)
    soft = np.where(d > knee, knee + zone * np.tanh((d - knee) / zone), d)
    soft = np.where(w > 0.0, soft, d)
    scale = np.where(d > 0.0, soft / np.where(d > 0.0, d, 1.0), 1.0)
    return first + v * scale[:, None], beyond, length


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


def _coherent(k: _Kernel, task: _Task, ref: _State, start: _State, reachable: np.ndarray, smooth: np.ndarray,
              first: _State | None = None, far: np.ndarray | None = None) -> _Solved:
    """Every frame independently from ``start``, then seams healed by waves carried from the left neighbour.

    1. All frames at once from ``start``, the null-space pull aiming at the reference pose (restarts for
       frames that fail within reach).
    2. Each frame's left neighbour carried one frame on (:func:`carry` below); where that lands more than
       :data:`SEAM` from the frame's own solution, the two frames lie on different branches: a seam.
    3. From every seam a wave carries the left solution on, frame by frame (all waves in lockstep,
       batched), until it meets the solution already there (within :data:`MATCH`) or the clip ends.
       Within :data:`MERGE` of it the wave is carried along that solution instead of the reference, its
       offset shrinking by :data:`MERGE_STEP` per frame (by half once smaller), so it merges smoothly.
    4. Steps 2 and 3 again (up to :data:`ROUNDS` in all) until no seam is left.
    """
    f = len(ref.theta)
    keep = 1.0 - float(k.opts.leak)
    res = _solve_with_restarts(k, task, start, ref, reachable)
    sol, conv, iters, energy = res.state, res.converged, res.iterations, res.energy
    if first is not None:  # frame 0 was solved before (the end of the previous chunk): keep it
        sol.ball[0], sol.theta[0] = first.ball[0], first.theta[0]

    warm = k.capped(WARM_ITERATIONS)
    # frames whose target the first pass did not meet: beyond the reach, or position and rotation together out of
    # what the chain allows
    hard = ~reachable | ~conv

    def warm_dls(idx: np.ndarray, st: _State, pull: _State) -> _Solved:
        """Frames ``idx`` solved warm: capped at WARM_ITERATIONS where the first pass met the target; elsewhere (a
        target not met exactly) on until the error stagnates, so where a frame stops does not depend on where it
        started."""
        far_ = np.flatnonzero(hard[idx])
        if not len(far_):
            return _dls(warm, task.take(idx), st, pull)
        near_ = np.flatnonzero(~hard[idx])
        out = _Solved(_State(np.empty_like(st.ball), np.empty_like(st.theta)), np.empty(len(idx), bool),
                      np.empty(len(idx), np.int64), np.empty(len(idx)))
        for sel, kern in ((near_, warm), (far_, k)):
            if len(sel):
                part = _dls(kern, task.take(idx[sel]), st.take(sel), pull.take(sel))
                out.state.ball[sel], out.state.theta[sel] = part.state.ball, part.state.theta
                out.converged[sel], out.iterations[sel], out.energy[sel] = part.converged, part.iterations, part.energy
        return out

    def carry(idx: np.ndarray, base: _State, disp: np.ndarray, factor: float | np.ndarray) -> _Solved:
        """Frames ``idx`` from ``base + disp``, the null-space pull aiming at ``base + factor * disp``; a frame
        that this leaves short of the target (the pull holding it against a limit) goes again without the pull."""
        start_ = _compose(k, base, disp, 1.0)
        res_ = warm_dls(idx, start_, _compose(k, base, disp, factor))
        bad = np.flatnonzero(~res_.converged & reachable[idx])
        if len(bad):
            again = _dls(warm, task.take(idx[bad]), start_.take(bad), None)
            ok = again.converged
            g = bad[ok]
            res_.state.ball[g], res_.state.theta[g] = again.state.ball[ok], again.state.theta[ok]
            res_.converged[g], res_.iterations[g], res_.energy[g] = True, again.iterations[ok], again.energy[ok]
        return res_

    def along_reference(idx: np.ndarray) -> _Solved:
        """Frames ``idx`` warm from frame ``idx - 1``'s solution, carried along the reference motion."""
        return carry(idx, ref.take(idx), k.difference(ref.take(idx - 1), sol.take(idx - 1)), keep)

    def wave_step(front: np.ndarray, old: _State, merge: np.ndarray, gap: np.ndarray) -> _Solved:
        """The wave fronts one frame on: near the old solution (within MERGE) carried along it, its offset
        shrinking by MERGE_STEP per frame (by half once smaller); else carried along the reference motion."""
        near = gap < MERGE
        out = _Solved(_State(np.empty_like(old.ball), np.empty_like(old.theta)), np.empty(len(front), bool),
                      np.empty(len(front), np.int64), np.empty(len(front)))
        for sel in (np.flatnonzero(~near), np.flatnonzero(near)):
            if not len(sel):
                continue
            part = carry(front[sel], old.take(sel), merge[sel], np.clip(1.0 - MERGE_STEP / gap[sel], 0.0, 0.5)) \
                if near[sel[0]] else along_reference(front[sel])
            out.state.ball[sel], out.state.theta[sel] = part.state.ball, part.state.theta
            out.converged[sel], out.iterations[sel], out.energy[sel] = part.converged, part.iterations, part.energy
        return out

    idx = np.arange(1, f)
    seams = f
    # (no seam between two frames whose targets stand still beyond the reach: the arm points at them there)
    pairs = idx[~(far[idx] & far[idx - 1])] if far is not None else idx
    # a seam between frames i - 1 and i depends on their two solutions only: after the first round only the
    # pairs next to a frame a wave rewrote are checked again
    seam = np.zeros(f, dtype=bool)
    changed = np.ones(f, dtype=bool)
    for _ in range(ROUNDS):
        recheck = pairs[changed[pairs] | changed[pairs - 1]]
        if len(recheck):
            check = along_reference(recheck)
            seam[recheck] = _distance(k, check.state, sol.take(recheck)) >= SEAM
        front = pairs[seam[pairs]]
        if not len(front) or len(front) >= seams:  # none left, or the last round healed none
            break
        seams = len(front)
        changed[:] = False
        merge = np.zeros((len(front), k.chain.n_dof))
        gap = np.full(len(front), np.inf)
        while len(front):
            old = sol.take(front)
            new = wave_step(front, old, merge, gap)
            gap = _distance(k, new.state, old)
            # A wave that stops reaching a target within reach where the old solution, near it, reached it ends
            # there (the hand stays on the target); when the old solution is another branch (farther than MERGE:
            # the exact pose needs a jump), the wave goes on if it misses by less than NEAR_MISS: a smooth
            # near miss rather than a pop.
            miss = (gap >= MERGE) & (new.energy <= NEAR_MISS ** 2) & smooth[front]
            on = new.converged | ~reachable[front] | ~conv[front] | miss
            put = on
            g = front[put]
            sol.ball[g], sol.theta[g] = new.state.ball[put], new.state.theta[put]
            conv[g], iters[g], energy[g] = new.converged[put], new.iterations[put], new.energy[put]
            changed[g] = True
            merge = k.difference(old, new.state)
            alive = on & (gap >= MATCH) & (front + 1 < f)
            front, merge, gap = front[alive] + 1, merge[alive], gap[alive]
    return _Solved(sol, conv, iters, energy)


def _joint_size(k: _Kernel, dq: np.ndarray) -> np.ndarray:
    """``(B,)`` the largest joint rotation (radians) in steps ``dq`` ``(B, n_dof)``."""
    size = np.abs(dq[:, k.hinge_cols]).max(axis=1) if k.hinges else np.zeros(len(dq))
    if k.balls:
        size = np.maximum(size, np.linalg.norm(dq[:, k.ball_cols].reshape(len(dq), len(k.balls), 3), axis=2).max(1))
    return size


def _smooth_steps(tp: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """``(F,)`` frames whose target moved less than a tenth of the chain's reach since the frame before (frame 0:
    True): a smooth path. A target that jumps may take the pose with it (no wave, no easing across it)."""
    return np.r_[True, np.linalg.norm(np.diff(tp, axis=0), axis=1) <= 0.1 * reach[1:]]


def _speed_limit(k: _Kernel, task: _Task, ref: _State, reach: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Per step (frame ``i`` to ``i + 1``; ``steps`` ``(F - 1,)`` the solved path's, radians) how fast the pose
    path may move (radians per frame) for :func:`_ease`.

    The limit is the largest of: the fastest joint rotation of the reference motion over the clip;
    :data:`EASE_CONTEXT` times the median step of the solved path around the step (``reach_window`` frames
    each side, at least :data:`EASE_AROUND`: a step is a pop only where it stands out of the path's own pace);
    the step the target's own motion asks for (its step, position over the reach plus rotation, times the
    clip's median ratio of pose step to target step: a target that speeds up may take the pose with it); and
    :data:`EASE_FLOOR`, or :data:`EASE_UNGUIDED` where the reference motion stands (nearly) still (its keys
    deleted: only a larger step counts as a pop there).
    """
    idx = np.arange(1, len(ref.theta))
    v = float(_distance(k, ref.take(idx - 1), ref.take(idx)).max())
    v = EASE_UNGUIDED if v < EASE_FLOOR else max(v, EASE_FLOOR)  # a still reference says nothing of the pace
    ask = np.linalg.norm(np.diff(task.tp, axis=0), axis=1) / reach[1:]
    if task.tr is not None:
        ask = ask + rotation_angle(task.tr[:-1], task.tr[1:])
    half = max(EASE_AROUND, int(k.opts.reach_window))
    around = np.median(np.lib.stride_tricks.sliding_window_view(np.pad(steps, half, mode="edge"), 2 * half + 1),
                       axis=1)
    ratio = float(np.median(steps / np.maximum(ask, 1e-9)))
    return np.maximum.reduce([np.full(len(idx), v), EASE_CONTEXT * around, EASE_CONTEXT * ratio * ask])


def _ease_windows(jump: np.ndarray, travel, f: int) -> list[tuple[int, int]]:
    """Frame windows ``(lo, hi)`` around the steps ``jump`` (step i: frame i to i + 1), each grown (and
    merged with its neighbours) until a smoothstep over it crosses its travel at most ``EASE_SHARE`` of
    its speed limit per frame (a smoothstep's steepest step is 1.5x its mean); ``travel(lo, hi)`` gives
    both."""
    wins = [[int(i), int(i) + 1] for i in jump]
    for _ in range(8):
        grown = False
        for w in wins:
            dist, limit = travel(w[0], w[1])
            need = int(np.ceil(1.5 * dist / (EASE_SHARE * limit)))
            if w[1] - w[0] < need and (w[0] > 0 or w[1] < f - 1):
                add = need - (w[1] - w[0])
                w[0], w[1] = max(0, w[0] - (add + 1) // 2), min(f - 1, w[1] + (add + 1) // 2)
                grown = True
        wins.sort()
        merged = [wins[0]]
        for w in wins[1:]:
            if w[0] <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], w[1])
            else:
                merged.append(w)
        wins = merged
        if not grown:
            break
    return [(a, b) for a, b in wins]


def _ease(k: _Kernel, task: _Task, ref: _State, res: _Solved, reach: np.ndarray, smooth: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray] | None:
    """No pop: where the pose path still steps faster than :data:`EASE_TRIGGER` times its speed limit
    (:func:`_speed_limit`) from one frame to the next (a branch that ends, a seam no wave could heal), the
    displacement from the reference is blended over a window around the step with a smoothstep, the window
    long enough to cross the change at the limit's pace; each blended frame is then solved again from its
    blend, the null-space pull aiming at it, and keeps that solution where it converges near the blend.

    Updates ``res`` in place; returns None where no step stands out, else ``(F,)`` masks of the frames left
    on their blend (near misses) and of the frames it solved again.
    """
    f = len(ref.theta)
    eased = np.zeros(f, dtype=bool)
    if f < 3:
        return None
    sol = res.state
    idx = np.arange(1, f)
    was = _distance(k, sol.take(idx - 1), sol.take(idx))  # the path's steps
    limit = _speed_limit(k, task, ref, reach, was)
    jump = np.flatnonzero((was > EASE_TRIGGER * limit) & smooth[1:])
    if not len(jump):
        return None
    disp = k.difference(ref, sol)

    def travel(a: int, b: int) -> tuple[float, float]:
        """How far the window's blend goes, and how fast it may go (the largest limit inside it)."""
        return float(_joint_size(k, disp[b:b + 1] - disp[a:a + 1])[0]), float(limit[a:b].max())

    inside, weight, lo_of, hi_of = [], [], [], []
    windows = _ease_windows(jump, travel, f)
    for a, b in windows:
        fr = np.arange(a + 1, b)
        t = (fr - a) / float(b - a)
        inside.append(fr)
        weight.append(t * t * (3.0 - 2.0 * t))
        lo_of.append(np.full(len(fr), a))
        hi_of.append(np.full(len(fr), b))
    fr = np.concatenate(inside)
    if not len(fr):
        return None
    w = np.concatenate(weight)[:, None]
    a, b = np.concatenate(lo_of), np.concatenate(hi_of)
    blend = _compose(k, ref.take(fr), (1.0 - w) * disp[a] + w * disp[b], 1.0)
    again = _dls(k.capped(WARM_ITERATIONS), task.take(fr), blend, blend)
    near = again.converged & (_distance(k, again.state, blend) <= EASE_SLACK * limit[np.minimum(fr, f - 2)])
    chosen = _State(np.where(near[:, None, None, None], again.state.ball, blend.ball),
                    np.where(near[:, None], again.state.theta, blend.theta))
    # a window whose eased path steps no slower than before is left as it was
    before = sol.take(fr)
    sol.ball[fr], sol.theta[fr] = chosen.ball, chosen.theta
    after = _distance(k, sol.take(idx - 1), sol.take(idx))
    keep = np.ones(len(fr), dtype=bool)
    for lo_, hi_ in windows:
        if after[lo_:hi_].max() > EASE_GAIN * was[lo_:hi_].max():
            keep &= ~((fr > lo_) & (fr < hi_))
    back = np.flatnonzero(~keep)
    sol.ball[fr[back]], sol.theta[fr[back]] = before.ball[back], before.theta[back]
    kept = np.flatnonzero(keep)
    fr, near, chosen, spent = fr[kept], near[kept], chosen.take(kept), again.iterations[kept]
    if not len(fr):
        return None
    _, e, perr, ang = k.evaluate(task.take(fr), chosen)
    res.converged[fr] = k.within(task.take(fr), perr, ang)
    res.energy[fr] = np.einsum("br,br->b", e, e)
    res.iterations[fr] = np.where(near, spent, 0)
    eased[fr] = ~near
    touched = np.zeros(f, dtype=bool)
    touched[fr] = True
    return eased, touched


def solve_sequence(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
                   options: SolverOptions | None = None, *, first: np.ndarray | None = None) -> IKResult:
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
    tp, tr = _validate(chain, frames, target_pos, target_rot)
    if opts.mode == "seed":
        return _seed_loop(chain, frames, tp, tr, opts)
    scale = float(opts.units_to_metres)
    arrays = chain_arrays(chain, frames, scale)
    use_orientation = tr is not None  # (a zero weight still asks for the angle: it is just not steered)
    k = _Kernel(chain, opts, use_orientation)
    soft_tp, beyond, reach = _reach(k, arrays, tp * scale, opts)
    # Where the soft reach moved the target the hand is not meant to be on the target: the eased target is
    # met to EASED_TOLERANCE, not to the tolerance (a nearly straight arm converges slowly there).
    eased = np.linalg.norm(soft_tp - tp * scale, axis=1) > opts.tolerance
    ref = _state_from_q(k, np.asarray(frames.q_animated, dtype=np.float64))
    ref = _State(ref.ball, np.clip(ref.theta, k.lo, k.hi))
    limited = len(k.balls) > 1 and opts.lean_limit < np.pi
    task = _Task(arrays, soft_tp, tr if use_orientation else None,
                 np.where(eased, max(opts.tolerance, EASED_TOLERANCE), opts.tolerance),
                 ref.ball[:, 0].copy() if limited else None)
    start = ref
    if opts.start == "rest":
        start = _State(np.broadcast_to(np.eye(3), ref.ball.shape).copy(),
                       np.broadcast_to(np.clip(0.0, k.lo, k.hi), ref.theta.shape).copy())
    reachable = ~eased  # out of reach, or eased at its edge by the soft reach
    f = frames.frame_count
    if opts.coherence and f > 1:
        given = None if first is None else _state_from_q(k, np.asarray(first, dtype=np.float64).reshape(1, -1))
        # frames beyond the reach whose target stands still need no seam healing between them (the arm points at
        # it; a wave there costs every frame); a target that moves out there is followed smoothly like any other
        moved = np.r_[np.inf, np.linalg.norm(np.diff(tp, axis=0), axis=1) * scale]
        still_far = (beyond > opts.tolerance) & (moved <= opts.tolerance)
        smooth = _smooth_steps(task.tp, reach)
        res = _coherent(k, task, ref, start, reachable, smooth, given, still_far)
        blended = np.zeros(f, dtype=bool)
        for _ in range(EASE_ROUNDS):  # an eased window changes its neighbours' pace: look again
            more = _ease(k, task, ref, res, reach, smooth)
            if more is None:
                break
            blended = (blended & ~more[1]) | more[0]
    else:
        res = _solve_with_restarts(k, task, start, ref, reachable)
        blended = np.zeros(frames.frame_count, dtype=bool)
    if limited:  # (a blend or a carried start that no step followed may lie a little past the limit)
        res.state.ball[:, 0] = k.within_lean(res.state.ball[:, 0], task.lean)
    local = local_rotations(chain, arrays, res.state.ball, res.state.theta)
    pose = forward_kinematics(arrays, local)
    perr = np.linalg.norm(tp * scale - pose.end, axis=1)
    ang = np.zeros(f) if tr is None else np.linalg.norm(rotation_log(tr @ np.swapaxes(pose.rot[:, -1], -1, -2)),
                                                        axis=1)
    conv = (perr <= opts.tolerance) & (ang <= opts.angle_tolerance if use_orientation else True)
    warnings = []
    if limited:  # held at the lean limit short of the target: out of reach without leaning farther
        leaning = ~conv & (k.lean_of(res.state.ball[:, 0], task.lean) >= opts.lean_limit - 1e-3)
        if leaning.any():
            reachable = reachable & ~leaning
            beyond = np.where(leaning, np.maximum(beyond, perr), beyond)
            lf = np.flatnonzero(leaning)
            warnings.append(f"{len(lf)} of {f} frames reach the target only with the {chain.names[0]} turned more than "
                            f"{np.degrees(opts.lean_limit):.0f} deg from its motion (first: frame index {int(lf[0])}): "
                            "held at that limit, the hand up to {:.3g} mm short".format(float(perr[lf].max()) * 1000.0))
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
                    pose.end / scale, pose.rot[:, -1], reachable, beyond, tuple(warnings))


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
