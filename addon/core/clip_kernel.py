# SPDX-License-Identifier: GPL-3.0-or-later
"""The linear algebra and the chain bookkeeping of the whole-clip solver (numpy only).

- :func:`spd_solve`: batched Cholesky solves of small symmetric positive definite systems, written out on
  frames-last rows (numpy's batched ``linalg.solve`` pays LAPACK's per-matrix overhead, and with a threaded
  BLAS on two cores ran 7x slower on stacks of 6x6 systems).
- :func:`block_tridiagonal_solve`: the Gauss-Newton system of the whole clip, one ``n x n`` block per frame
  coupled to its neighbours, by block cyclic reduction: ``log2(F)`` batched levels, no Python loop over frames.
- :class:`_Kernel`: which DOF are balls and hinges, the hinge limits, the task's rows; the pose of a
  displacement from the reference motion (:meth:`_Kernel.state`), the task error (:meth:`_Kernel.evaluate`) and
  its Jacobian with respect to the displacement (:meth:`_Kernel.jacobian`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .chain import BALL, ArmChain
from .kinematics import ChainArrays, ChainPose, forward_kinematics, jacobian, local_rotations
from .transforms import exp_so3, rotation_log

#: spd_solve: up to this many systems go to LAPACK in one call (a handful: the written-out rows' ~100 numpy
#: calls would be the cost)
SMALL_BATCH = 16


def spd_solve(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``m x = b`` for symmetric positive definite ``m`` ``(B, k, k)``, ``b`` ``(B, k)`` or ``(B, k, r)``.

    Cholesky ``m = L L^T``, then ``L z = b``, ``L^T x = z``, each line running over all B systems at once. A
    system that is not positive definite gives NaN (the caller rejects such a step).
    """
    vec = b.ndim == 2
    rhs = b[..., None] if vec else b
    k = m.shape[-1]
    if len(m) <= SMALL_BATCH:
        try:
            x = np.linalg.solve(m, rhs)
        except np.linalg.LinAlgError:
            x = np.full(rhs.shape, np.nan)
        return x[..., 0] if vec else x
    a = np.moveaxis(m, 0, -1)  # (k, k, B)
    low: list[list[np.ndarray]] = [[np.empty(0)] * k for _ in range(k)]
    inv = [np.empty(0)] * k
    with np.errstate(invalid="ignore", divide="ignore"):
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
        v = rhs[:, i].copy()
        for p in range(i):
            v -= low[i][p][:, None] * z[p]
        z.append(v * inv[i][:, None])
    x: list[np.ndarray] = [np.empty(0)] * k
    for i in reversed(range(k)):
        v = z[i]
        for p in range(i + 1, k):
            v = v - low[p][i][:, None] * x[p]
        x[i] = v * inv[i][:, None]
    out = np.stack(x, axis=1)
    return out[..., 0] if vec else out


def block_tridiagonal_solve(diag: np.ndarray, sub: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve the symmetric positive definite block-tridiagonal system ``A x = b`` by block cyclic reduction.

    Row ``i`` reads ``S_{i-1} x_{i-1} + D_i x_i + S_i^T x_{i+1} = b_i``. Each level eliminates the odd rows
    (``x_i = D_i^-1 (b_i - S_{i-1} x_{i-1} - S_i^T x_{i+1})``), which leaves a system of the same form over the
    even rows with ``D'_j = D_j - S_{j-1} D_{j-1}^-1 S_{j-1}^T - S_j^T D_{j+1}^-1 S_j`` and
    ``S'_j = -S_{j+1} D_{j+1}^-1 S_j``; the odd rows are recovered on the way back. Schur complements of an
    SPD matrix stay SPD, so every ``D`` is solved by Cholesky (:func:`spd_solve`).

    Args:
        diag: ``(F, n, n)`` the diagonal blocks ``D``.
        sub: ``(F - 1, n, n)`` the sub-diagonal blocks ``S`` (``S_i`` couples row ``i + 1`` to ``x_i``).
        b: ``(F, n)`` right-hand side.

    Returns:
        ``(F, n)`` the solution.
    """
    f, n = b.shape
    if f == 1:
        return spd_solve(diag, b)
    odd = np.arange(1, f, 2)
    has_next = odd + 1 < f
    right = np.zeros((len(odd), n, n))  # S_i^T: row i (odd) to x_{i+1}
    right[has_next] = np.swapaxes(sub[odd[has_next]], -1, -2)
    rhs = np.concatenate([sub[odd - 1], right, b[odd, :, None]], axis=2)  # (O, n, 2n + 1)
    sol = spd_solve(diag[odd], rhs)
    xa, xb, y = sol[..., :n], sol[..., n:2 * n], sol[..., 2 * n]  # D^-1 S_{i-1}, D^-1 S_i^T, D^-1 b_i
    even = np.arange(0, f, 2)
    d2 = diag[even].copy()
    b2 = b[even].copy()
    # the odd row before an even row j > 0 is j - 1 (index (j - 1) // 2 in ``odd``); the one after it j + 1
    before = even[1:]
    ob = (before - 1) // 2
    s_before = sub[before - 1]  # S_{j-1}: row j to x_{j-1}
    d2[1:] -= s_before @ xb[ob]
    b2[1:] -= np.einsum("bij,bj->bi", s_before, y[ob])
    after = even[even + 1 < f]
    oa = after // 2
    s_after_t = np.swapaxes(sub[after], -1, -2)  # S_j^T: row j to x_{j+1}
    d2[:len(after)] -= s_after_t @ xa[oa]
    b2[:len(after)] -= np.einsum("bij,bj->bi", s_after_t, y[oa])
    # S'_j couples even row j + 2 to x_j: -S_{j+1} D_{j+1}^-1 S_j = -S_{j+1} xa_{j+1}
    pairs = after[after + 2 < f]
    sub2 = -(sub[pairs + 1] @ xa[pairs // 2])
    x_even = block_tridiagonal_solve(d2, sub2, b2)
    x = np.empty((f, n))
    x[even] = x_even
    nxt = np.zeros((len(odd), n))
    nxt[has_next] = x[odd[has_next] + 1]
    x[odd] = y - np.einsum("bij,bj->bi", xa, x[odd - 1]) - np.einsum("bij,bj->bi", xb, nxt)
    return x


class _State(NamedTuple):
    """Poses of B problems: ball rotations ``(B, nb, 3, 3)`` and hinge angles ``(B, nh)``."""

    ball: np.ndarray
    theta: np.ndarray

    def take(self, idx: np.ndarray) -> _State:
        return _State(self.ball[idx], self.theta[idx])


class _Kernel:
    """A chain's bookkeeping for the solver: DOF columns, hinge limits, task rows, pose of a displacement.

    A pose is a displacement ``d`` ``(B, n_dof)`` from the reference motion ``r``: a ball's rotation is
    ``R_r exp([d]x)`` (its local rotation vector), a hinge's angle ``theta_r + d`` inside its limits.
    """

    def __init__(self, chain: ArmChain, orientation_weight: float | None, use_limits: bool) -> None:
        self.chain = chain
        self.ow = orientation_weight if orientation_weight else None
        self.rows = 3 if self.ow is None else 6
        off = chain.dof_offsets
        self.balls = [k for k, t in enumerate(chain.joint_types) if t == BALL]
        self.hinges = [k for k, t in enumerate(chain.joint_types) if t != BALL]
        self.ball_cols = np.array([off[k] + i for k in self.balls for i in range(3)], dtype=np.intp)
        self.hinge_cols = np.array([off[k] for k in self.hinges], dtype=np.intp)
        lim = np.asarray(chain.limits, dtype=np.float64)[self.hinge_cols]
        if not use_limits:
            lim = np.tile([-np.inf, np.inf], (len(self.hinges), 1))
        self.lo, self.hi = lim[:, 0], lim[:, 1]

    def state(self, ref: _State, d: np.ndarray) -> _State:
        """The pose of displacements ``d`` ``(B, n_dof)`` from ``ref``."""
        ball = ref.ball
        if self.balls:
            ball = ref.ball @ exp_so3(d[:, self.ball_cols].reshape(len(d), len(self.balls), 3))
        return _State(ball, ref.theta + d[:, self.hinge_cols])

    def displacement(self, ref: _State, st: _State) -> np.ndarray:
        """``(B, n_dof)`` the displacement that takes ``ref`` to ``st`` (the inverse of :meth:`state`)."""
        d = np.empty((len(st.theta), self.chain.n_dof))
        if self.balls:
            rel = np.swapaxes(ref.ball, -1, -2) @ st.ball
            d[:, self.ball_cols] = rotation_log(rel).reshape(len(d), len(self.ball_cols))
        d[:, self.hinge_cols] = st.theta - ref.theta
        return d

    def pose(self, arrays: ChainArrays, st: _State) -> ChainPose:
        return forward_kinematics(arrays, local_rotations(self.chain, arrays, st.ball, st.theta))

    def evaluate(self, arrays: ChainArrays, tp: np.ndarray, tr: np.ndarray | None, wo: np.ndarray | None,
                 st: _State) -> tuple[ChainPose, np.ndarray, np.ndarray, np.ndarray]:
        """FK and the task error: ``(pose, e (B, rows), |e_p| (B,), angle (B,))``, ``e`` with the orientation
        rows weighted by ``orientation_weight * wo`` (a per-frame factor, or None)."""
        pose = self.pose(arrays, st)
        ep = tp - pose.end
        perr = np.sqrt(np.einsum("bi,bi->b", ep, ep))
        if tr is None:
            return pose, ep, perr, np.zeros(len(ep))
        eo = rotation_log(tr @ np.swapaxes(pose.rot[:, -1], -1, -2))
        ang = np.linalg.norm(eo, axis=1)
        if self.ow is None:  # a rotation target with weight 0: measured, not steered
            return pose, ep, perr, ang
        w = self.ow if wo is None else self.ow * wo[:, None]
        return pose, np.concatenate([ep, w * eo], axis=1), perr, ang

    def jacobian(self, pose: ChainPose, d: np.ndarray, wo: np.ndarray | None) -> np.ndarray:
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
            jr = np.eye(3) - a[..., None, None] * x + c[..., None, None] * (x @ x)
            cols = jac[:, :, self.ball_cols].reshape(len(d), jac.shape[1], len(self.balls), 3)
            jac[:, :, self.ball_cols] = np.einsum("brki,bkij->brkj", cols, jr).reshape(len(d), jac.shape[1], -1)
        return jac

    def clip(self, ref: _State, d: np.ndarray) -> np.ndarray:
        """``d`` with each hinge kept inside its limits (in place)."""
        d[:, self.hinge_cols] = np.clip(ref.theta + d[:, self.hinge_cols], self.lo, self.hi) - ref.theta
        return d

    def q(self, st: _State) -> np.ndarray:
        """``(B, n_dof)`` the robust parametrisation of a pose (ball: rotation vector; hinge: angle)."""
        q = np.empty((len(st.theta), self.chain.n_dof))
        if self.balls:
            q[:, self.ball_cols] = rotation_log(st.ball).reshape(len(q), len(self.ball_cols))
        q[:, self.hinge_cols] = st.theta
        return q

    def from_q(self, q: np.ndarray) -> _State:
        ball = exp_so3(q[:, self.ball_cols].reshape(len(q), len(self.balls), 3)) if self.balls \
            else np.zeros((len(q), 0, 3, 3))
        return _State(ball, q[:, self.hinge_cols].copy())
