# SPDX-License-Identifier: GPL-3.0-or-later
"""The chain as the whole-clip solver sees it, and its linear algebra (numpy only).

Model: see :mod:`addon.core.chain`. Per frame the task error is

    e = [p_target - p_end ; w_o * log(R_target @ R_end^T)]        (6,)  or  (3,) position only

lengths in metres. A pose is a displacement ``d`` ``(B, n_dof)`` from the reference motion ``r``: a ball's rotation
is ``R_r exp([d]x)`` (its local rotation vector; no gimbal lock), a hinge's angle ``theta_r + d`` inside its limits.

- :func:`spd_solve`: small symmetric positive definite systems, batched.
- :func:`block_tridiagonal_solve`: the Gauss-Newton system of the whole clip, one ``n x n`` block per frame coupled
  to its neighbours, by block cyclic reduction: ``log2(F)`` batched levels, no Python loop over frames.
- :class:`_Task` (B problems: chain constants, targets, tolerances), :class:`_State` (their poses) and
  :class:`_Kernel` (the chain's bookkeeping: DOF columns, hinge limits, task rows, the task error and its Jacobian
  in ``d``).
"""

from __future__ import annotations

import contextlib
import functools
from typing import NamedTuple

import numpy as np

from .chain import BALL, ArmChain, ChainFrames
from .kinematics import ChainArrays, ChainPose, forward_kinematics, jacobian, local_rotations, times_constant
from .options import SolverOptions
from .transforms import exp_so3, rotation_log


def spd_solve(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``m x = b`` for symmetric positive definite ``(B, k, k)`` systems; ``b`` is ``(B, k)`` or ``(B, k, r)``
    (r right-hand sides per system). One batched LAPACK call; where a system is singular, it gives NaN and the
    others their answer (the kernel rejects a NaN step like any step that does not lower the error)."""
    rhs = b[..., None] if b.ndim == 2 else b
    try:
        x = np.linalg.solve(m, rhs)
    except np.linalg.LinAlgError:  # (rare: solved one by one to find the singular ones)
        x = np.full(rhs.shape, np.nan)
        for i in range(len(m)):
            with contextlib.suppress(np.linalg.LinAlgError):
                x[i] = np.linalg.solve(m[i], rhs[i])
    return x[..., 0] if b.ndim == 2 else x


def block_tridiagonal_solve(diag: np.ndarray, sub: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve the symmetric positive definite block-tridiagonal system ``A x = b`` by block cyclic reduction.

    Row ``i`` reads ``S_{i-1} x_{i-1} + D_i x_i + S_i^T x_{i+1} = b_i``. Each level eliminates the odd rows
    (``x_i = D_i^-1 (b_i - S_{i-1} x_{i-1} - S_i^T x_{i+1})``), which leaves a system of the same form over the
    even rows with ``D'_j = D_j - S_{j-1} D_{j-1}^-1 S_{j-1}^T - S_j^T D_{j+1}^-1 S_j`` and
    ``S'_j = -S_{j+1} D_{j+1}^-1 S_j``; the odd rows are recovered on the way back. Schur complements of an
    SPD matrix stay SPD. A level inverts its odd blocks once (one batched LAPACK call; the rest are batched
    matrix products, which cost a tenth of it per block) and takes every other row as a strided view, not a copy.

    Args:
        diag: ``(F, n, n)`` the diagonal blocks ``D``.
        sub: ``(F - 1, n, n)`` the sub-diagonal blocks ``S`` (``S_i`` couples row ``i + 1`` to ``x_i``).
        b: ``(F, n)`` right-hand side.

    Returns:
        ``(F, n)`` the solution (NaN where a block is singular).
    """
    f, n = b.shape
    if f == 1:
        return spd_solve(diag, b)
    odd, even = f // 2, f - f // 2  # rows 1, 3, ... and 0, 2, ...
    try:
        inv = np.linalg.inv(diag[1::2])
    except np.linalg.LinAlgError:
        return np.full((f, n), np.nan)
    to_before = sub[0::2][:odd]  # S_{i-1}: odd row i to x_{i-1} (and S_j^T, transposed: even row j to x_{j+1})
    to_after = sub[1::2]  # S_i: odd row i to x_{i+1}, for the odd rows that have one (and S_{j-1}: even j to x_{j-1})
    xa = inv @ to_before  # D_i^-1 S_{i-1}
    xb = inv[:len(to_after)] @ np.swapaxes(to_after, -1, -2)  # D_i^-1 S_i^T
    y = (inv @ b[1::2, :, None])[..., 0]  # D_i^-1 b_i
    d2 = diag[0::2] - np.concatenate([np.zeros((1, n, n)), to_after[:even - 1] @ xb[:even - 1]])
    d2[:odd] -= np.swapaxes(to_before, -1, -2) @ xa
    b2 = b[0::2].copy()
    b2[1:] -= (to_after[:even - 1] @ y[:even - 1, :, None])[..., 0]
    b2[:odd] -= (np.swapaxes(to_before, -1, -2) @ y[..., None])[..., 0]
    x_even = block_tridiagonal_solve(d2, -(to_after[:even - 1] @ xa[:even - 1]), b2)  # S'_j = -S_{j+1} xa_{j+1}
    x = np.empty((f, n))
    x[0::2] = x_even
    x_odd = y - (xa @ x_even[:odd, :, None])[..., 0]
    x_odd[:len(to_after)] -= (xb @ x_even[1:len(to_after) + 1, :, None])[..., 0]
    x[1::2] = x_odd
    return x


class _Task(NamedTuple):
    """B independent problems in metres: chain constants, targets, position tolerances, and a per-problem factor
    on the orientation weight (the outer rounds' re-weighting; None: 1)."""

    arrays: ChainArrays
    tp: np.ndarray  # (B, 3)
    tr: np.ndarray | None  # (B, 3, 3)
    tol: np.ndarray  # (B,) metres
    wo: np.ndarray | None = None  # (B,)

    def take(self, idx: np.ndarray) -> _Task:
        return _Task(self.arrays.take(idx), self.tp[idx], None if self.tr is None else self.tr[idx], self.tol[idx],
                     None if self.wo is None else self.wo[idx])


class _State(NamedTuple):
    """Poses of B problems: ball rotations ``(B, nb, 3, 3)`` and hinge angles ``(B, nh)``."""

    ball: np.ndarray
    theta: np.ndarray

    def take(self, idx: np.ndarray) -> _State:
        return _State(self.ball[idx], self.theta[idx])


class _Kernel:
    """A chain's bookkeeping for the whole-clip solver, shared by every solve of one clip."""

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

    def difference(self, st: _State, ref: _State) -> np.ndarray:
        """``(B, n_dof)`` the step that would take ``st`` to ``ref`` (ball: local rotation vector)."""
        z = np.empty((len(st.theta), self.chain.n_dof))
        if self.balls:
            rel = np.swapaxes(st.ball, -1, -2) @ ref.ball
            z[:, self.ball_cols] = rotation_log(rel).reshape(len(z), len(self.ball_cols))
        z[:, self.hinge_cols] = ref.theta - st.theta
        return z

    @functools.cached_property
    def joint_cols(self) -> list[np.ndarray]:
        """Each joint's columns of ``d``, balls first then hinges (the order of ``whole_clip._speeds``)."""
        return [self.ball_cols[3 * j:3 * j + 3] for j in range(len(self.balls))] + \
            [self.hinge_cols[j:j + 1] for j in range(len(self.hinges))]

    def state(self, ref: _State, d: np.ndarray) -> _State:
        """The pose of displacements ``d`` ``(B, n_dof)`` from ``ref`` (the inverse of :meth:`difference`)."""
        ball = ref.ball
        if self.balls:
            ball = times_constant(ref.ball, exp_so3(d[:, self.ball_cols].reshape(len(d), len(self.balls), 3)))
        return _State(ball, np.clip(ref.theta + d[:, self.hinge_cols], self.lo, self.hi))

    def pose(self, arrays: ChainArrays, st: _State) -> ChainPose:
        return forward_kinematics(arrays, local_rotations(self.chain, arrays, st.ball, st.theta))

    def task_jacobian(self, pose: ChainPose, d: np.ndarray, wo: np.ndarray | None) -> np.ndarray:
        """``(B, rows, n_dof)`` the task's Jacobian with respect to the displacement ``d``.

        The kinematic Jacobian (:func:`addon.core.kinematics.jacobian`, a ball turning as ``R exp([dq]x)``) times
        each ball's right Jacobian of SO(3) at its displacement, ``R_r exp(d + h) = R_r exp(d) exp(J_r(d) h)``:
        ``J_r(d) = I - (1 - cos t) / t^2 [d]x + (t - sin t) / t^3 [d]x^2``, ``t = |d|``.
        """
        jac = jacobian(self.chain, pose, self.ow)
        if wo is not None and self.rows == 6:
            jac[:, 3:] *= wo[:, None, None]
        if self.balls:
            v = d[:, self.ball_cols].reshape(len(d), len(self.balls), 3)
            t2 = np.einsum("bki,bki->bk", v, v)
            t = np.sqrt(t2)
            small = t < 1e-4
            ts = np.where(small, 1.0, t)
            a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
            c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / (ts * ts * ts))
            x = np.zeros(v.shape[:2] + (3, 3))
            x[..., 0, 1], x[..., 0, 2], x[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
            x[..., 1, 0], x[..., 2, 0], x[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
            xx = v[..., :, None] * v[..., None, :] - t2[..., None, None] * np.eye(3)  # [d]x^2 = d d^T - |d|^2 I
            jr = np.eye(3) - a[..., None, None] * x + c[..., None, None] * xx
            cols = jac[:, :, self.ball_cols].reshape(len(d), jac.shape[1], len(self.balls), 3).swapaxes(1, 2)
            jac[:, :, self.ball_cols] = (cols @ jr).swapaxes(1, 2).reshape(len(d), jac.shape[1], -1)
        return jac

    def clip(self, ref: _State, d: np.ndarray) -> np.ndarray:
        """``d`` with each hinge kept inside its limits (in place)."""
        d[:, self.hinge_cols] = np.clip(ref.theta + d[:, self.hinge_cols], self.lo, self.hi) - ref.theta
        return d


# ----------------------------------------------------------------------------- poses and displacements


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
