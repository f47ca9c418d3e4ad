# SPDX-License-Identifier: GPL-3.0-or-later
"""The whole-clip solver's linear algebra and its view of the chain (numpy only).

- :func:`block_tridiagonal_solve`: the Gauss-Newton system of the whole clip, one ``n x n`` block per frame
  coupled to its neighbours, by block cyclic reduction: ``log2(F)`` batched levels, no Python loop over frames; each
  level's blocks are solved by :func:`addon.core.kernel.spd_solve`, the last DENSE_BLOCKS blocks as one dense system.
- :class:`_ClipKernel`: :class:`addon.core.kernel._Kernel`'s bookkeeping (DOF columns, hinge limits, task rows,
  the task error) with the pose of a displacement from the reference motion and the task's Jacobian in it.
"""

from __future__ import annotations

import functools

import numpy as np

from .kernel import _compose, _Kernel, _State, spd_solve
from .kinematics import ChainArrays, ChainPose, forward_kinematics, jacobian, local_rotations

#: block cyclic reduction's deepest levels, at most this many blocks, are solved as one dense system
DENSE_BLOCKS = 12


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
    if f <= DENSE_BLOCKS:  # the deepest levels: one dense system, one LAPACK call (a level costs ~250 numpy calls)
        return _dense_solve(diag, sub, b)
    odd = np.arange(1, f, 2)
    has_next = odd + 1 < f
    right = np.zeros((len(odd), n, n))  # S_i^T: row i (odd) to x_{i+1}
    right[has_next] = np.swapaxes(sub[odd[has_next]], -1, -2)
    rhs = np.concatenate([sub[odd - 1], right, b[odd, :, None]], axis=2)  # (O, n, 2n + 1)
    sol = spd_solve(diag[odd], rhs, small_batch=0)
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


def _dense_solve(diag: np.ndarray, sub: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The block-tridiagonal system of :func:`block_tridiagonal_solve` as one dense ``(F n, F n)`` system."""
    f, n = b.shape
    a = np.zeros((f, n, f, n))
    i = np.arange(f)
    a[i, :, i, :] = diag
    j = np.arange(f - 1)
    a[j + 1, :, j, :] = sub
    a[j, :, j + 1, :] = np.swapaxes(sub, -1, -2)
    try:
        return np.linalg.solve(a.reshape(f * n, f * n), b.reshape(-1)).reshape(f, n)
    except np.linalg.LinAlgError:  # singular: NaN, rejected like any step that does not lower the energy
        return np.full((f, n), np.nan)


class _ClipKernel(_Kernel):
    """A chain's bookkeeping for the whole-clip solver.

    A pose is a displacement ``d`` ``(B, n_dof)`` from the reference motion ``r``: a ball's rotation is
    ``R_r exp([d]x)`` (its local rotation vector), a hinge's angle ``theta_r + d`` inside its limits.
    """

    @functools.cached_property
    def joint_cols(self) -> list[np.ndarray]:
        """Each joint's columns of ``d``, balls first then hinges (the order of ``whole_clip._speeds``)."""
        return [self.ball_cols[3 * j:3 * j + 3] for j in range(len(self.balls))] + \
            [self.hinge_cols[j:j + 1] for j in range(len(self.hinges))]

    def state(self, ref: _State, d: np.ndarray) -> _State:
        """The pose of displacements ``d`` ``(B, n_dof)`` from ``ref``."""
        return _compose(self, ref, d, 1.0)

    def displacement(self, ref: _State, st: _State) -> np.ndarray:
        """``(B, n_dof)`` the displacement that takes ``ref`` to ``st`` (the inverse of :meth:`state`)."""
        return self.difference(ref, st)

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
            jr = np.eye(3) - a[..., None, None] * x + c[..., None, None] * (x @ x)
            cols = jac[:, :, self.ball_cols].reshape(len(d), jac.shape[1], len(self.balls), 3)
            jac[:, :, self.ball_cols] = np.einsum("brki,bkij->brkj", cols, jr).reshape(len(d), jac.shape[1], -1)
        return jac

    def clip(self, ref: _State, d: np.ndarray) -> np.ndarray:
        """``d`` with each hinge kept inside its limits (in place)."""
        d[:, self.hinge_cols] = np.clip(ref.theta + d[:, self.hinge_cols], self.lo, self.hi) - ref.theta
        return d
