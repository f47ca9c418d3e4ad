# SPDX-License-Identifier: GPL-3.0-or-later
"""Kinematics the solver uses, batched over B problems (numpy only): a chain's per-frame constants in solver
units (:class:`ChainArrays`), local rotations from ball matrices and hinge angles, forward kinematics
(:class:`ChainPose`), the DOF's world axes and the task Jacobian. The chain model itself is
:mod:`addon.core.chain`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from .chain import BALL, ArmChain, ChainFrames
from .transforms import skew

__all__ = ["ChainArrays", "chain_arrays", "ChainPose", "local_rotations", "forward_kinematics", "world_axes",
           "jacobian"]


class ChainArrays(NamedTuple):
    """A chain's per-frame constants for B problems, lengths in solver units (metres), frames first.

    Attributes:
        base_r: ``(B, 3, 3)`` and base_p ``(B, 3)``: the chain base frame.
        pre_r: ``(B, n, 3, 3)`` and pre_p ``(B, n, 3)``: each joint's ``pre`` transform.
        fixed: ``(B, n, 3, 3)``: the kept part of each hinge's rotation (identity for balls).
        end: ``(3,)`` end effector in the last joint's frame.
    """

    base_r: np.ndarray
    base_p: np.ndarray
    pre_r: np.ndarray
    pre_p: np.ndarray
    fixed: np.ndarray
    end: np.ndarray

    def take(self, idx: np.ndarray) -> ChainArrays:
        """The problems ``idx`` (an index array)."""
        return ChainArrays(self.base_r[idx], self.base_p[idx], self.pre_r[idx], self.pre_p[idx], self.fixed[idx],
                           self.end)


def chain_arrays(chain: ArmChain, frames: ChainFrames, scale: float = 1.0) -> ChainArrays:
    """:class:`ChainArrays` of every frame, lengths multiplied by ``scale`` (metres per chain unit)."""
    base = np.asarray(frames.base_to_world, dtype=np.float64)
    pre = np.asarray(frames.pre, dtype=np.float64)
    return ChainArrays(base[:, :3, :3], base[:, :3, 3] * scale, pre[..., :3, :3], pre[..., :3, 3] * scale,
                       np.asarray(frames.fixed_rot, dtype=np.float64),
                       np.asarray(chain.end_offset, dtype=np.float64) * scale)


class ChainPose(NamedTuple):
    """World frames of a posed chain (B problems): ``rot`` ``(B, n, 3, 3)`` joint rotations after their own
    rotation, ``pos`` ``(B, n, 3)`` joint positions, ``end`` ``(B, 3)`` end effector."""

    rot: np.ndarray
    pos: np.ndarray
    end: np.ndarray


#: what a solve derives once from its constant arrays (the same objects on every iteration; never mutated in
#: place): name -> (the arrays it came from, what was derived). A solve empties it at its end (:func:`release_caches`)
_derived: dict[str, tuple[tuple, object]] = {}


def _once(name: str, sources: tuple, make: Callable[[], object]) -> object:
    """``make()``, computed again only when ``sources`` are not the very arrays of the last call with ``name``."""
    last = _derived.get(name)
    if last is None or len(last[0]) != len(sources) or any(a is not b for a, b in zip(last[0], sources)):
        last = _derived[name] = (sources, make())
    return last[1]


def release_caches() -> None:
    """Drop what the kinematics derived for the last solve: a solve calls it at its end, so no clip's constants
    stay in memory after it."""
    _derived.clear()


def local_rotations(chain: ArmChain, arrays: ChainArrays, ball: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Local rotations ``(B, n, 3, 3)``: a ball's own matrix ``ball[:, i]``, a hinge's ``fixed @ Rot(a, theta)``.

    Args:
        ball: ``(B, n_ball, 3, 3)`` ball rotations, chain order.
        theta: ``(B, n_hinge)`` hinge angles, radians.
    """
    out = np.empty(arrays.fixed.shape)

    def hinge_terms() -> dict[int, tuple[np.ndarray, np.ndarray]]:
        # fixed @ Rot(a, t) = fixed + sin t (fixed [a]x) + (1 - cos t) (fixed [a]x^2): the products once a solve
        out = {}
        for k, t in enumerate(chain.joint_types):
            if t != BALL:
                k_a = skew(np.asarray(chain.hinge_axes[k], dtype=np.float64))
                out[k] = (arrays.fixed[:, k] @ k_a, arrays.fixed[:, k] @ (k_a @ k_a))
        return out

    terms = _once("hinge terms", (arrays.fixed, chain.hinge_axes), hinge_terms)
    b = h = 0
    for k, t in enumerate(chain.joint_types):
        if t == BALL:
            out[:, k] = ball[:, b]
            b += 1
        else:
            one, two = terms[k]
            angle = theta[:, h, None, None]
            out[:, k] = arrays.fixed[:, k] + np.sin(angle) * one + (1.0 - np.cos(angle)) * two
            h += 1
    return out


#: from this many problems on, forward kinematics multiplies its 3x3 matrices entry by entry over the problems
#: (frames last): numpy's stacked 3x3 ``matmul`` costs ~90 ns a matrix; measured for a 4-joint chain, the entries
#: are as fast at 300 frames, 1.8x faster at 900, 3.6x at 3,228 and 4.7x at 10,000, slower for fewer (a drag)
ROW_PRODUCTS = 320


def forward_kinematics(arrays: ChainArrays, local: np.ndarray) -> ChainPose:
    """``joint_to_world_k = base @ pre_0 @ L_0 @ ... @ pre_k @ L_k`` for local rotations ``(B, n, 3, 3)``."""
    b, n = local.shape[:2]
    if b >= ROW_PRODUCTS:
        return _forward_rows(arrays, local)
    rot = np.empty(local.shape)
    pos = np.empty(local.shape[:2] + (3,))
    r, p = arrays.base_r, arrays.base_p
    for k in range(n):
        p = p + np.einsum("bij,bj->bi", r, arrays.pre_p[:, k])
        r = r @ arrays.pre_r[:, k] @ local[:, k]
        rot[:, k], pos[:, k] = r, p
    return ChainPose(rot, pos, p + r @ arrays.end)


def _forward_rows(arrays: ChainArrays, local: np.ndarray) -> ChainPose:
    """:func:`forward_kinematics` with every matrix as 9 rows over the problems (``(3, 3, B)``, frames last)."""
    b, n = local.shape[:2]

    def last(m: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.moveaxis(m, 0, -1))

    key = (arrays.base_r, arrays.base_p, arrays.pre_r, arrays.pre_p)
    base_r, base_p, pre_r, pre_p = _once("chain rows", key, lambda: [last(m) for m in key])

    mul = _rows_product
    loc = last(local)  # (n, 3, 3, B); pre_r likewise, pre_p (n, 3, B)
    rot = np.empty((n, 3, 3, b))
    pos = np.empty((n, 3, b))
    r, p = base_r, base_p
    for k in range(n):
        p = p + (r * pre_p[k][None]).sum(axis=1)
        r = mul(mul(r, pre_r[k]), loc[k])
        rot[k], pos[k] = r, p
    end = p + (r * np.asarray(arrays.end, dtype=np.float64)[None, :, None]).sum(axis=1)
    return ChainPose(np.moveaxis(rot, -1, 0), np.moveaxis(pos, -1, 0), np.moveaxis(end, -1, 0))


def _rows_product(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``x @ y`` for 3x3 matrices stored as rows over the problems, ``(3, 3, ...)``: nine entries, each three
    products over all problems at once."""
    out = np.empty(np.broadcast_shapes(x.shape, y.shape))
    for i in range(3):
        for j in range(3):
            out[i, j] = x[i, 0] * y[0, j] + x[i, 1] * y[1, j] + x[i, 2] * y[2, j]
    return out


def times_constant(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``a @ m`` for stacks of 3x3 matrices ``(B, k, 3, 3)`` where ``a`` is the same array on every iteration of a
    solve (the reference motion's rotations): from ROW_PRODUCTS matrices on, as rows over the problems, ``a``
    converted once (compared by identity, never mutated in place)."""
    if a.shape[0] * max(a.shape[1], 1) < ROW_PRODUCTS or a.ndim != 4:
        return a @ m
    rows_a = _once("constant rows", (a,), lambda: np.ascontiguousarray(np.moveaxis(a, (-2, -1), (0, 1))))
    rows = _rows_product(rows_a, np.ascontiguousarray(np.moveaxis(m, (-2, -1), (0, 1))))
    return np.moveaxis(rows, (0, 1), (-2, -1))


def world_axes(chain: ArmChain, pose: ChainPose) -> np.ndarray:
    """``(B, n_dof, 3)`` world axis of every DOF: a ball's three local axes, a hinge's axis."""
    out = np.empty((len(pose.end), chain.n_dof, 3))
    col = 0
    for k, t in enumerate(chain.joint_types):
        if t == BALL:
            out[:, col:col + 3] = np.swapaxes(pose.rot[:, k], -1, -2)
            col += 3
        else:
            out[:, col] = pose.rot[:, k] @ chain.hinge_axes[k]
            col += 1
    return out


def jacobian(chain: ArmChain, pose: ChainPose, orientation_weight: float | None) -> np.ndarray:
    """The task Jacobian ``(B, rows, n_dof)`` the solver uses: columns ``[w_i x (p_end - p_i) ; w_o w_i]``.

    ``w_i`` is DOF i's world axis (a ball's local axes: the ball turns as ``R <- R exp([dq]x)``),
    ``p_i`` its joint's position. Without an orientation weight (None) only the 3 position rows.
    """
    w = world_axes(chain, pose)
    joint = np.repeat(np.arange(chain.n_joints), chain.dof_counts)
    lever = pose.end[:, None, :] - pose.pos[:, joint]
    rows = 3 if orientation_weight is None else 6
    out = np.empty((len(w), rows, chain.n_dof))
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    lx, ly, lz = lever[..., 0], lever[..., 1], lever[..., 2]
    out[:, 0] = wy * lz - wz * ly
    out[:, 1] = wz * lx - wx * lz
    out[:, 2] = wx * ly - wy * lx
    if orientation_weight is not None:
        out[:, 3:] = orientation_weight * np.swapaxes(w, 1, 2)
    return out
