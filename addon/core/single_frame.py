# SPDX-License-Identifier: GPL-3.0-or-later
"""One-frame robust DLS solve on Python floats (the solver's single-frame path).

A drag step solves one frame a few iterations deep; on ``(3, 3)`` arrays numpy's per-call
cost is most of the time, so the single-frame loop runs on plain floats. Rotations are
row-major 9-tuples, vectors 3-tuples, affine transforms ``(R, t)`` pairs and 4x4 inputs
row-major sequences of 16 floats.

:func:`robust_loop` is the Levenberg-Marquardt loop of :func:`addon.core.solver.solve_sequence`
(``mode="robust"``; see :mod:`addon.core.solver`) for one frame, any chain:
``solve_sequence`` runs it whenever it solves a single frame. :class:`OneFrameChain` and
:func:`one_frame_chain` hold one frame's chain inputs (balls, then the elbow and wrist hinges
with stored axes and limits) as floats, and :func:`solve_one_frame` solves it as
``solve_sequence`` would on a converged frame, without any array machinery.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul
from typing import NamedTuple

import numpy as np

from .chain import BALL, HINGE, ArmChain, ChainFrames
from .transforms import rotation_log

#: a rejected step whose null-space pull is above this scale only shrinks the pull (lambda is kept): the
#: pull, not the damping, is what made it fail
PULL_BLAME = 0.05
#: a frame whose E has fallen by less than PROGRESS_MIN (relative) over PROGRESS_WINDOW iterations has stagnated
#: (an unreachable target's plateau, where steps are rejected while lambda climbs its 12 decades 4x at a time)
PROGRESS_WINDOW = 12
PROGRESS_MIN = 1e-4
#: lambda never drops below this (J in metres): lambda^2 = 1e-14 keeps a rank-deficient system (orientation
#: weight 0, a straight arm) solvable in double precision
LAMBDA_FLOOR = 1e-7

__all__ = ["OneFrameChain", "OneFrameResult", "one_frame_chain", "one_frame_arrays", "solve_one_frame",
           "robust_loop"]


def settle_limit(settle_iterations: int) -> int:
    """The iteration count after which settling stops: ``settle_iterations``, or no limit for 0."""
    return int(settle_iterations) if settle_iterations else 2 ** 62


Rot9 = tuple[float, ...]
Vec3 = tuple[float, float, float]
Affine = tuple[Rot9, Vec3]

_EYE9: Rot9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


# ----------------------------------------------------------------------------- small float helpers


def _mm9(a: Sequence[float], b: Sequence[float]) -> Rot9:
    """``a @ b`` of two row-major 3x3."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def _mtm9(a: Sequence[float], b: Sequence[float]) -> Rot9:
    """``a^T @ b``."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
            a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
            a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8)


def _mmt9(a: Sequence[float], b: Sequence[float]) -> Rot9:
    """``a @ b^T``."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b1 + a2 * b2, a0 * b3 + a1 * b4 + a2 * b5, a0 * b6 + a1 * b7 + a2 * b8,
            a3 * b0 + a4 * b1 + a5 * b2, a3 * b3 + a4 * b4 + a5 * b5, a3 * b6 + a4 * b7 + a5 * b8,
            a6 * b0 + a7 * b1 + a8 * b2, a6 * b3 + a7 * b4 + a8 * b5, a6 * b6 + a7 * b7 + a8 * b8)


def _mv9(a: Sequence[float], v: Sequence[float]) -> Vec3:
    """``a @ v``."""
    x, y, z = v
    return (a[0] * x + a[1] * y + a[2] * z, a[3] * x + a[4] * y + a[5] * z, a[6] * x + a[7] * y + a[8] * z)


def rotvec9(m: Sequence[float]) -> Vec3:
    """Rotation vector of one rotation (atan2; the quaternion route of ``rotation_log`` near pi)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    vx, vy, vz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = 0.5 * (m00 + m11 + m22 - 1.0)
    if s > 1e-7:
        f = math.atan2(s, c) / s
        return (vx * f, vy * f, vz * f)
    if c < 0.0:
        x, y, z = rotation_log(np.array(m, dtype=np.float64).reshape(1, 3, 3))[0].tolist()
        return (x, y, z)
    return (vx, vy, vz)


def exp9(x: float, y: float, z: float) -> Rot9:
    """``exp([v]x)`` of one rotation vector (series near zero)."""
    t2 = x * x + y * y + z * z
    t = math.sqrt(t2)
    if t < 1e-6:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / (t * t)
    return (1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y,
            b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x,
            b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y))


def spd_solve(s: list[list[float]], b: list[float]) -> list[float]:
    """Cholesky solve of ``S x = b`` for one small SPD system (only the lower triangle of ``S`` is read).

    The operation order of the solver's batched ``_spd_solve``; pivots are floored at 1e-300.
    """
    k = len(b)
    low = [[0.0] * k for _ in range(k)]
    for j in range(k):
        lj = low[j]
        acc = s[j][j]
        for i in range(j):
            acc -= lj[i] * lj[i]
        d = math.sqrt(max(acc, 1e-300))
        lj[j] = d
        for r in range(j + 1, k):
            lr = low[r]
            acc = s[r][j]
            for i in range(j):
                acc -= lr[i] * lj[i]
            lr[j] = acc / d
    y = [0.0] * k
    for j in range(k):
        acc = b[j]
        lj = low[j]
        for i in range(j):
            acc -= lj[i] * y[i]
        y[j] = acc / lj[j]
    x = [0.0] * k
    for j in range(k - 1, -1, -1):
        acc = y[j]
        for i in range(j + 1, k):
            acc -= low[i][j] * x[i]
        x[j] = acc / low[j][j]
    return x


def _spd_solve6(s: list[list[float]], b: list[float]) -> list[float]:
    """:func:`spd_solve` for a 6x6 system, unrolled (same operation order; generated, not hand-written)."""
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    s3 = s[3]
    s4 = s[4]
    s5 = s[5]
    d0 = math.sqrt(max(s0[0], 1e-300))
    l00 = d0
    l10 = (s1[0]) / d0
    l20 = (s2[0]) / d0
    l30 = (s3[0]) / d0
    l40 = (s4[0]) / d0
    l50 = (s5[0]) / d0
    d1 = math.sqrt(max(s1[1] - l10 * l10, 1e-300))
    l11 = d1
    l21 = (s2[1] - l20 * l10) / d1
    l31 = (s3[1] - l30 * l10) / d1
    l41 = (s4[1] - l40 * l10) / d1
    l51 = (s5[1] - l50 * l10) / d1
    d2 = math.sqrt(max(s2[2] - l20 * l20 - l21 * l21, 1e-300))
    l22 = d2
    l32 = (s3[2] - l30 * l20 - l31 * l21) / d2
    l42 = (s4[2] - l40 * l20 - l41 * l21) / d2
    l52 = (s5[2] - l50 * l20 - l51 * l21) / d2
    d3 = math.sqrt(max(s3[3] - l30 * l30 - l31 * l31 - l32 * l32, 1e-300))
    l33 = d3
    l43 = (s4[3] - l40 * l30 - l41 * l31 - l42 * l32) / d3
    l53 = (s5[3] - l50 * l30 - l51 * l31 - l52 * l32) / d3
    d4 = math.sqrt(max(s4[4] - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43, 1e-300))
    l44 = d4
    l54 = (s5[4] - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) / d4
    d5 = math.sqrt(max(s5[5] - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54, 1e-300))
    l55 = d5
    y0 = (b[0]) / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    y3 = (b[3] - l30 * y0 - l31 * y1 - l32 * y2) / l33
    y4 = (b[4] - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) / l44
    y5 = (b[5] - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) / l55
    x5 = (y5) / l55
    x4 = (y4 - l54 * x5) / l44
    x3 = (y3 - l43 * x4 - l53 * x5) / l33
    x2 = (y2 - l32 * x3 - l42 * x4 - l52 * x5) / l22
    x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4 - l50 * x5) / l00
    return [x0, x1, x2, x3, x4, x5]




def _affine(m: Sequence[float]) -> Affine:
    """A row-major 4x4 (16 floats, last row 0 0 0 1) as ``(R, t)``."""
    return (m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]), (m[3], m[7], m[11])


def _compose(a: Affine, b: Affine) -> Affine:
    """``A @ B`` of two affine ``(R, t)``."""
    ra, ta = a
    rb, tb = b
    v = _mv9(ra, tb)
    return _mm9(ra, rb), (v[0] + ta[0], v[1] + ta[1], v[2] + ta[2])


def _quat9(m: Rot9) -> tuple[float, float, float, float]:
    """``core.transforms.matrix_to_quaternion`` of one rotation (Shepperd, w >= 0)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    t0, t1 = 1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22
    t2, t3 = 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, g = m01 + m10, m02 + m20, m12 + m21
    rows = ((t0, a, b, c), (a, t1, d, e), (b, d, t2, g), (c, e, g, t3))
    diag = (t0, t1, t2, t3)
    q = rows[diag.index(max(diag))]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    return (-w, -x, -y, -z) if w < 0.0 else (w, x, y, z)


def _axis_angle9(a: Vec3, t: float) -> Rot9:
    """``core.chain.axis_angle_matrix`` of one unit axis and angle."""
    x, y, z = a
    s, c = math.sin(t), 1.0 - math.cos(t)
    return (1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y,
            c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x,
            c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y))


def _unit_columns(m: Sequence[float]) -> Rot9:
    """A 3x3 with the scale divided out of each column (the rotation part of a scaled rotation)."""
    c0 = math.sqrt(m[0] * m[0] + m[3] * m[3] + m[6] * m[6])
    c1 = math.sqrt(m[1] * m[1] + m[4] * m[4] + m[7] * m[7])
    c2 = math.sqrt(m[2] * m[2] + m[5] * m[5] + m[8] * m[8])
    return (m[0] / c0, m[1] / c1, m[2] / c2, m[3] / c0, m[4] / c1, m[5] / c2, m[6] / c0, m[7] / c1, m[8] / c2)


# ----------------------------------------------------------------------------- one frame's chain


class OneFrameChain(NamedTuple):
    """One frame's chain inputs on Python floats: ``n - 2`` balls, then two hinges (elbow, wrist).

    The float counterpart of one frame of :class:`~addon.core.chain.ArmChain` +
    :class:`~addon.core.chain.ChainFrames` (chain units; rotations row-major 9-tuples).

    Attributes:
        base: ``(R, t)`` chain base to world.
        pre: n ``(R, t)``: previous joint's frame (or the base) to joint k's frame before its rotation.
        anim: n animated local rotations.
        fixed: n kept rotations (identity for balls, the swing for hinges).
        q_anim: ``n_dof`` animated pose (ball rotation vectors, hinge angles in radians); the
            solve's start and null-space reference.
        hinge_axes: n unit axes in each joint's local frame (zero for balls).
        limits: ``(lower, upper)`` radians of the two hinges.
        end: end offset in the last joint's frame.
    """

    base: Affine
    pre: tuple[Affine, ...]
    anim: tuple[Rot9, ...]
    fixed: tuple[Rot9, ...]
    q_anim: tuple[float, ...]
    hinge_axes: tuple[Vec3, ...]
    limits: tuple[tuple[float, float], ...]
    end: Vec3


def one_frame_chain(object_to_world: Sequence[float], base_pose: Sequence[float] | None,
                    rests: Sequence[Sequence[float]], parent_rest: Sequence[float] | None,
                    basis: Sequence[Sequence[float]], ik: Sequence[bool], hinge_axes: Sequence[Sequence[float]],
                    hinge_limits: Sequence[Sequence[float]], end_offset: Sequence[float]) -> OneFrameChain | None:
    """Build one frame's chain from rest and pose matrices (row-major 4x4s as 16 floats each).

    The maths of ``make_chain_frames`` on its "axes and limits given" path: per path bone,
    ``rel = rest_parent^-1 @ rest``; an IK bone's ``pre`` is the folded fixed bones before it
    times ``rel`` times its basis location, its animated rotation the basis rotation (scale
    divided out); a fixed bone (the clavicle) folds ``rel @ basis`` into the next ``pre``. Balls
    get rotation vectors, hinges the swing-twist split about their axis
    (``anim = fixed @ Rot(a, theta)``).

    Args:
        object_to_world: the armature object's world matrix.
        base_pose: armature-space pose of the chain's parent bone, or None (the chain starts at a root).
        rests: per bone of the path (parent bone excluded, root first), its armature-space rest matrix.
        parent_rest: rest matrix of the chain's parent bone, or None.
        basis: per path bone, its pose basis matrix.
        ik: per path bone, True for a chain (IK) joint.
        hinge_axes: ``(2, 3)`` elbow and wrist axes in their joints' frames (normalised here).
        hinge_limits: ``(2, 2)`` their lower and upper limits, radians.
        end_offset: ``(3,)`` end effector in the last joint's frame.

    Returns:
        The :class:`OneFrameChain`, or None when there are fewer than two IK joints or an input
        is not finite (``make_chain_frames`` then reports the problem).
    """
    n = sum(1 for v in ik if v)
    if n < 2:
        return None
    rest_aff = [_affine(m) for m in rests]
    prev = _affine(parent_rest) if parent_rest is not None else (_EYE9, (0.0, 0.0, 0.0))
    basis_aff = [_affine(m) for m in basis]
    world = _affine(object_to_world)
    base_world = world if base_pose is None else _compose(world, _affine(base_pose))
    pre: list[Affine] = []
    anim: list[Rot9] = []
    acc = None
    for p in range(len(rest_aff)):
        (pr, pt), (rr, rt) = prev, rest_aff[p]
        rel_r = _mtm9(pr, rr)  # rigid_inverse(prev) @ rest
        d = (rt[0] - pt[0], rt[1] - pt[1], rt[2] - pt[2])
        rel = (rel_r, (pr[0] * d[0] + pr[3] * d[1] + pr[6] * d[2], pr[1] * d[0] + pr[4] * d[1] + pr[7] * d[2],
                       pr[2] * d[0] + pr[5] * d[1] + pr[8] * d[2]))
        br, bt = basis_aff[p]
        if ik[p]:  # an IK bone's pre keeps its basis location; its rotation is the joint's
            v = _mv9(rel_r, bt)
            m = (rel_r, (v[0] + rel[1][0], v[1] + rel[1][1], v[2] + rel[1][2]))
            pre.append(m if acc is None else _compose(acc, m))
            acc = None
            anim.append(_unit_columns(br))
        else:  # a fixed bone between IK joints (the clavicle): fold its animated pose into the next pre
            m = _compose(rel, basis_aff[p])
            acc = m if acc is None else _compose(acc, m)
        prev = rest_aff[p]
    nb = n - 2
    q_anim: list[float] = []
    for k in range(nb):  # balls: rotation vectors (chain._rotation_vectors)
        w, x, y, z = _quat9(anim[k])
        sn = math.sqrt(x * x + y * y + z * z)
        f = 2.0 * math.atan2(sn, w) / max(sn, 1e-300) if sn > 1e-12 else 2.0
        q_anim += [x * f, y * f, z * f]
    fixed = [_EYE9] * nb
    axes: list[Vec3] = [(0.0, 0.0, 0.0)] * nb
    for k, ax in zip((nb, nb + 1), hinge_axes):  # hinges: swing-twist about the given axis
        na = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
        a = (ax[0] / na, ax[1] / na, ax[2] / na)
        w, x, y, z = _quat9(anim[k])
        theta = 2.0 * math.atan2(x * a[0] + y * a[1] + z * a[2], w)
        fixed.append(_mmt9(anim[k], _axis_angle9(a, theta)))
        axes.append(a)
        q_anim.append(theta)
    total = sum(base_world[0]) + sum(base_world[1]) + sum(map(sum, anim)) + \
        sum([sum(m[0]) + sum(m[1]) for m in pre]) + sum(q_anim)
    if not math.isfinite(total):  # a NaN or inf anywhere (or an overflow)
        return None
    limits = tuple((float(lo), float(hi)) for lo, hi in hinge_limits)
    return OneFrameChain(base_world, tuple(pre), tuple(anim), tuple(fixed), tuple(q_anim), tuple(axes), limits,
                         (float(end_offset[0]), float(end_offset[1]), float(end_offset[2])))


def one_frame_arrays(chain: OneFrameChain, names: Sequence[str]) -> tuple[ArmChain, ChainFrames]:
    """The :class:`~addon.core.chain.ArmChain` and one-frame :class:`~addon.core.chain.ChainFrames` of ``chain``.

    Args:
        chain: the one-frame chain.
        names: ``(n,)`` joint names.
    """
    n = len(chain.anim)
    nb = n - 2
    pre = np.zeros((1, n, 4, 4))
    pre[0, :, :3, :3] = np.array([m[0] for m in chain.pre]).reshape(n, 3, 3)
    pre[0, :, :3, 3] = [m[1] for m in chain.pre]
    pre[0, :, 3, 3] = 1.0
    base = np.zeros((1, 4, 4))
    base[0, :3, :3] = np.array(chain.base[0]).reshape(3, 3)
    base[0, :3, 3] = chain.base[1]
    base[0, 3, 3] = 1.0
    lim = np.full((3 * nb + 2, 2), [-np.inf, np.inf])
    lim[-2:] = chain.limits
    arm = ArmChain(tuple(names), (BALL,) * nb + (HINGE, HINGE), np.array(chain.hinge_axes), lim,
                   np.array(chain.end), ("",) * nb + ("explicit", "explicit"))
    frames = ChainFrames(base, pre, np.array(chain.anim).reshape(1, n, 3, 3),
                         np.array(chain.fixed).reshape(1, n, 3, 3), np.array([chain.q_anim]))
    return arm, frames


# ----------------------------------------------------------------------------- the robust loop


class LoopResult(NamedTuple):
    """Result of :func:`robust_loop` (lengths in metres).

    Attributes:
        ball: per ball joint, its local rotation.
        theta: per hinge joint, its angle (radians).
        local: per joint, its full local rotation (``R_fixed @ Rot(a, theta)`` for hinges).
        converged: the task met the tolerances.
        iterations: steps taken.
        position_error: ``|p_target - p_end|`` at the returned pose, metres.
        angle_error: radians between the target and end rotations (0 without a target rotation).
        history: ``(max_iterations + 1,)`` accepted ``|e|^2`` per iteration (NaN after the stop), or None.
    """

    ball: list[Rot9]
    theta: list[float]
    local: list[Rot9]
    converged: bool
    iterations: int
    position_error: float
    angle_error: float
    history: list[float] | None


def robust_loop(is_ball: Sequence[bool], hinge_axes: Sequence[Sequence[float]], fixed: Sequence[Rot9],
                end: Vec3, base: Affine, pre: Sequence[Affine], target_pos: Vec3, target_rot: Rot9 | None,
                ball0: Sequence[Rot9], theta0: Sequence[float], ref_ball: Sequence[Rot9],
                ref_theta: Sequence[float], lower: Sequence[float], upper: Sequence[float], *, damping: float,
                max_iterations: int, tolerance: float, angle_tolerance: float, orientation_weight: float,
                null_space_gain: float, null_space_tolerance: float, max_step: float,
                settle_iterations: int = 2,
                record_history: bool = False) -> LoopResult:
    """Levenberg-Marquardt DLS of one frame: ``solve_sequence``'s robust loop on Python floats.

    Each iteration takes ``dq = J^+ e`` (redundant cases: ``dq = z + J^+ (e - J z)``,
    ``z = k (q_ref - q)``) with ``J^+ = J^T (J J^T + lambda^2 I)^-1`` or
    ``(J^T J + lambda^2 I)^-1 J^T``, whichever system is smaller; balls update
    ``R <- R exp([dq]x)``, hinges ``theta <- clip(theta + dtheta)``. A step that raises
    ``E = |e|^2`` is rejected and ``lambda`` grows 4x (kept while the pull's scale is above
    :data:`PULL_BLAME`: the pull shrinks instead), an accepted one shrinks it 10x. Inputs are
    checked by the caller (finite, options in range); lengths are in metres.

    Args:
        is_ball: per joint, True for a ball (3 DOF), False for a hinge (1 DOF).
        hinge_axes: per joint, its unit hinge axis (ignored for balls).
        fixed: per joint, its kept rotation (used for hinges).
        end: end offset in the last joint's frame.
        base: ``(R, t)`` chain base to world.
        pre: per joint ``(R, t)`` from the previous joint's frame.
        target_pos: end effector target.
        target_rot: last joint's world rotation target, or None (position only).
        ball0, theta0: start pose (ball rotations, hinge angles; clamped into the limits here).
        ref_ball, ref_theta: reference pose of the null-space pull.
        lower, upper: per hinge, its limits (radians; ``-inf``/``inf`` for none).
        damping: initial lambda.
        max_iterations: steps at most.
        tolerance: position tolerance, metres.
        angle_tolerance: orientation tolerance, radians.
        orientation_weight: metres per radian of the orientation rows.
        null_space_gain: gain k of the pull.
        null_space_tolerance: redundant cases: step norm (radians) below which the pose has settled.
        settle_iterations: redundant cases: at most this many settling iterations once the task is met.
        max_step: largest step norm, radians.
        record_history: fill :attr:`LoopResult.history`.

    Returns:
        The :class:`LoopResult`.
    """
    nj = len(is_ball)
    offs: list[int] = []
    n = 0
    for b in is_ball:
        offs.append(n)
        n += 3 if b else 1
    balls = [k for k in range(nj) if is_ball[k]]
    hinges = [k for k in range(nj) if not is_ball[k]]
    slot = [0] * nj  # a joint's index among the balls or among the hinges
    for i, k in enumerate(balls):
        slot[k] = i
    for j, k in enumerate(hinges):
        slot[k] = j
    hcols = [offs[k] for k in hinges]
    nh = len(hcols)
    lo, hi = [float(v) for v in lower], [float(v) for v in upper]
    damping, max_iter, tol, ang_tol = float(damping), int(max_iterations), float(tolerance), float(angle_tolerance)
    ow, null_gain, null_tol = float(orientation_weight), float(null_space_gain), float(null_space_tolerance)
    settle_iters = settle_limit(settle_iterations)
    max_step = float(max_step)
    hist = [math.nan] * (max_iter + 1) if record_history else None
    base_r, base_p = base
    pre_r = [m[0] for m in pre]
    pre_t = [m[1] for m in pre]
    hax = [tuple(hinge_axes[k]) for k in range(nj)]
    hparts = {}
    for k in hinges:
        x, y, z = hax[k]
        kx = (0.0, -z, y, z, 0.0, -x, -y, x, 0.0)
        h0 = tuple(fixed[k])
        hparts[k] = (h0, _mm9(h0, kx), _mm9(h0, _mm9(kx, kx)))
    tp = target_pos
    tr = target_rot
    rows = 6 if tr is not None else 3
    redundant = rows < n and null_gain > 0.0
    rb = list(ref_ball)
    rt = list(ref_theta)

    def hinge_local(k: int, t: float) -> list[float]:
        h0, h1, h2 = hparts[k]
        s_, c_ = math.sin(t), 1.0 - math.cos(t)
        return [a + s_ * b + c_ * c for a, b, c in zip(h0, h1, h2)]

    # the first joint's position and pre-rotation frame do not depend on the pose
    rp0 = _mv9(base_r, pre_t[0])
    p_first = (base_p[0] + rp0[0], base_p[1] + rp0[1], base_p[2] + rp0[2])
    cr_first = _mm9(base_r, pre_r[0])
    sin, cos, sqrt = math.sin, math.cos, math.sqrt

    def evaluate(ball: list, theta: list):
        joints = []  # per joint: its position and the world axes of its DOF
        r = base_r
        p = p_first
        for k in range(nj):
            if k:
                rp = _mv9(r, pre_t[k])
                p = (p[0] + rp[0], p[1] + rp[1], p[2] + rp[2])
                cr = _mm9(r, pre_r[k])
            else:
                cr = cr_first
            if is_ball[k]:
                r = _mm9(cr, ball[slot[k]])
                joints.append((p, ((r[0], r[3], r[6]), (r[1], r[4], r[7]), (r[2], r[5], r[8]))))
            else:
                h0, h1, h2 = hparts[k]
                t = theta[slot[k]]
                s_, c_ = sin(t), 1.0 - cos(t)
                r = _mm9(cr, [a + s_ * b + c_ * c for a, b, c in zip(h0, h1, h2)])
                joints.append((p, (_mv9(r, hax[k]),)))
        re = _mv9(r, end)
        px, py, pz = p[0] + re[0], p[1] + re[1], p[2] + re[2]
        e = [tp[0] - px, tp[1] - py, tp[2] - pz]
        pe2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
        ang = 0.0
        jt = []
        if rows == 6:
            ex, ey, ez = rotvec9(_mmt9(tr, r))
            e += [ow * ex, ow * ey, ow * ez]
            ang = sqrt(ex * ex + ey * ey + ez * ez)
            for q, ws in joints:
                dx, dy, dz = px - q[0], py - q[1], pz - q[2]
                for wx, wy, wz in ws:
                    jt.append([wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx, ow * wx, ow * wy, ow * wz])
        else:
            for q, ws in joints:
                dx, dy, dz = px - q[0], py - q[1], pz - q[2]
                for wx, wy, wz in ws:
                    jt.append([wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx])
        big_e = sum(map(mul, e, e))
        return e, big_e, math.sqrt(pe2), ang, jt

    def pull(ball: list, theta: list) -> list[float]:
        z = [0.0] * n
        for i, k in enumerate(balls):
            o = offs[k]
            z[o], z[o + 1], z[o + 2] = rotvec9(_mtm9(ball[i], rb[i]))
        for j, c in enumerate(hcols):
            z[c] = rt[j] - theta[j]
        return z

    rr = range(rows)

    def dls(jt: list, e: list[float], lam2: float, cols: list | None = None) -> list[float]:
        # (only the lower triangle of S is read by the Cholesky solve)
        if n <= rows:
            s = [[sum(map(mul, jt[i], jt[j])) for j in range(i + 1)] for i in range(n)]
            for i in range(n):
                s[i][i] += lam2
            return spd_solve(s, [sum(map(mul, jt[i], e)) for i in range(n)])
        if rows > 3:  # 6x6: the products in numpy (cheaper than Python loops here), the unrolled Cholesky
            j = np.array(jt)
            s = (j.T @ j).tolist()
            for a in rr:
                s[a][a] += lam2
            return (j @ _spd_solve6(s, e)).tolist()
        cols = list(zip(*jt)) if cols is None else cols
        s = [[sum(map(mul, ca, cb)) for cb in cols[:a + 1]] for a, ca in enumerate(cols)]
        for a in rr:
            s[a][a] += lam2
        y = spd_solve(s, e)
        return [sum(map(mul, row, y)) for row in jt]

    ball = [tuple(m) for m in ball0]
    theta = [min(max(float(t), lo[j]), hi[j]) for j, t in enumerate(theta0)]
    e, big_e, perr, ang, jt = evaluate(ball, theta)
    lam = damping
    lam_min, lam_max = max(damping * 1e-6, LAMBDA_FLOOR), damping * 1e6
    nscale = 1.0
    slow = 0
    ok_for = 0  # iterations since the task came within tolerance
    e_mark = big_e  # E at the start of the current progress window
    band = (0.25 * tol) ** 2 if redundant else 0.0
    if hist is not None:
        hist[0] = big_e
    task_ok = perr <= tol and ang <= ang_tol
    done = task_ok
    if redundant and done:
        z0 = pull(ball, theta)
        done = math.sqrt(sum(v * v for v in z0)) * null_gain < null_tol
    it_done = 0
    lo_b, hi_b = [v + 1e-12 for v in lo], [v - 1e-12 for v in hi]
    for it in range(1, max_iter + 1):
        if done:
            break
        jt_s = jt
        blocked = [False] * nh
        for j, c in enumerate(hcols):  # a hinge held at a limit while the error pushes it outward
            g = sum(map(mul, jt[c], e))
            blocked[j] = (theta[j] <= lo_b[j] and g < 0.0) or (theta[j] >= hi_b[j] and g > 0.0)
        if any(blocked):
            jt_s = list(jt)
            for j, c in enumerate(hcols):
                if blocked[j]:
                    jt_s[c] = [0.0] * rows
        if redundant:
            z = pull(ball, theta)
            gain_z = null_gain * nscale
            z = [v * gain_z for v in z]
            for j, c in enumerate(hcols):
                if blocked[j]:
                    z[c] = 0.0
            if rows > 3:  # dq = z + J^T (J J^T + lam^2 I)^-1 (e - J z), the 6x6 system in numpy
                jm, zm = np.array(jt_s), np.array(z)
                s6 = (jm.T @ jm).tolist()
                lam2 = lam * lam
                for a in rr:
                    s6[a][a] += lam2
                dq = (zm + jm @ _spd_solve6(s6, (np.array(e) - zm @ jm).tolist())).tolist()
            else:
                cols = list(zip(*jt_s))
                ez = [e[r] - sum(map(mul, z, cols[r])) for r in rr]
                step = dls(jt_s, ez, lam * lam, cols)
                dq = [z[i] + step[i] for i in range(n)]
        else:
            dq = dls(jt_s, e, lam * lam)
        norm = math.sqrt(sum(map(mul, dq, dq)))
        finite = math.isfinite(norm)
        if not finite:  # numerically singular system (damping at its floor): reject the step
            dq = [0.0] * n
        elif norm > 0.0:
            f_ = min(1.0, max_step / max(norm, 1e-300))
            dq = [v * f_ for v in dq]
        new_ball = [_mm9(ball[i], exp9(*dq[offs[k]:offs[k] + 3])) for i, k in enumerate(balls)]
        new_theta = [min(max(theta[j] + dq[c], lo[j]), hi[j]) for j, c in enumerate(hcols)]
        e2, big_e2, perr2, ang2, jt2 = evaluate(new_ball, new_theta)
        ok = finite and big_e2 <= max(big_e, band) * (1.0 + 1e-12) + 1e-30
        gain = big_e - big_e2
        if ok:
            slow = slow + 1 if (gain <= 1e-9 * big_e and not task_ok) else 0
            ball, theta, e, big_e, jt, perr, ang = new_ball, new_theta, e2, big_e2, jt2, perr2, ang2
        lam = min(max(lam * 0.1 if ok else (lam if redundant and nscale > PULL_BLAME else lam * 4.0), lam_min),
                  lam_max)
        nscale = min(1.0, nscale * 2.0) if ok else nscale * 0.25
        it_done = it
        if hist is not None:
            hist[it] = big_e
        if ok:
            task_ok = perr2 <= tol and ang2 <= ang_tol
        ok_for = ok_for + 1 if task_ok else 0
        settled = (task_ok and ((ok and norm < null_tol) or ok_for >= settle_iters)) if redundant else task_ok
        stagnated = slow >= 3 or ((not ok) and lam >= lam_max)
        if it % PROGRESS_WINDOW == 0:  # E fell by less than PROGRESS_MIN over the window (e.g. an unreachable target)
            stagnated = stagnated or (not task_ok and big_e > e_mark * (1.0 - PROGRESS_MIN))
            e_mark = big_e
        done = settled or stagnated
    local = [tuple(ball[slot[k]]) if is_ball[k] else tuple(hinge_local(k, theta[slot[k]])) for k in range(nj)]
    return LoopResult(ball, theta, local, bool(task_ok), it_done, perr, ang, hist)


# ----------------------------------------------------------------------------- one-frame solve


class OneFrameResult(NamedTuple):
    """Result of :func:`solve_one_frame` (a converged frame).

    Attributes:
        local_rotations: per joint, its full local rotation (row-major 9-tuple): the bone's basis rotation.
        position_error: ``|p_target - p_end|`` at the returned pose, chain units.
        angle_error: radians between the target and hand rotations (0 without orientation).
        iterations: steps taken.
    """

    local_rotations: tuple[Rot9, ...]
    position_error: float
    angle_error: float
    iterations: int


def _options_valid(damping: float, max_iterations: int, tolerance: float, angle_tolerance: float,
                   orientation_weight: float, units_to_metres: float, null_space_gain: float,
                   null_space_tolerance: float, max_step: float, settle_iterations: int = 2) -> bool:
    """The options ``solve_sequence`` would accept (else it raises its own error)."""
    try:
        positive = [float(v) for v in (damping, tolerance, angle_tolerance, units_to_metres, max_step)]
        non_negative = [float(v) for v in (orientation_weight, null_space_gain, null_space_tolerance)]
    except (TypeError, ValueError):
        return False
    return (all(math.isfinite(v) and v > 0.0 for v in positive)
            and all(math.isfinite(v) and v >= 0.0 for v in non_negative)
            and not isinstance(max_iterations, bool) and isinstance(max_iterations, (int, float, np.integer))
            and int(max_iterations) == max_iterations and max_iterations >= 1
            and not isinstance(settle_iterations, bool) and isinstance(settle_iterations, (int, np.integer))
            and settle_iterations >= 0)


def solve_one_frame(chain: OneFrameChain, target: Sequence[float], *, use_orientation: bool = False,
                    use_limits: bool = True, mode: str = "robust", damping: float = 0.1,
                    max_iterations: int = 100, tolerance: float = 1e-5, angle_tolerance: float = 1.0e-4,
                    orientation_weight: float = 1.0, units_to_metres: float = 1.0, null_space_gain: float = 0.8,
                    null_space_tolerance: float = 1e-4, settle_iterations: int = 2,
                    max_step: float = 0.6) -> OneFrameResult | None:
    """Robust solve of one frame, as ``solve_sequence`` does it with its default start and reference.

    Starts from (and pulls toward) the animated pose; the options mean what they mean in
    :func:`~addon.core.solver.solve_sequence` (same defaults). Only the first attempt runs
    here: a frame that does not converge needs ``solve_sequence``'s restarts.

    Args:
        chain: the :class:`OneFrameChain`.
        target: the target's world matrix (row-major 4x4 as 16 floats, chain units; a scale is divided out).
        use_orientation: also match the target's rotation with the last joint's.
        use_limits: enforce the hinge limits (else none).
        mode: only ``"robust"`` is solved here.

    Returns:
        The :class:`OneFrameResult` of a converged frame, or None: ``solve_sequence`` must run
        (seed mode, an option out of range (it raises the error), a non-finite input or limit, or
        a frame that did not converge).
    """
    if mode != "robust" or not _options_valid(damping, max_iterations, tolerance, angle_tolerance,
                                              orientation_weight, units_to_metres, null_space_gain,
                                              null_space_tolerance, max_step, settle_iterations):
        return None
    t = [float(v) for v in target]
    if not math.isfinite(sum(t)):
        return None
    nb = len(chain.anim) - 2
    if use_limits:
        lo = [float(v[0]) for v in chain.limits]
        hi = [float(v[1]) for v in chain.limits]
        if any(math.isnan(a) or math.isnan(b) or a > b for a, b in zip(lo, hi)):
            return None
    else:
        lo, hi = [-math.inf, -math.inf], [math.inf, math.inf]
    scale = float(units_to_metres)
    qa = chain.q_anim
    ball0 = [exp9(*qa[3 * k:3 * k + 3]) for k in range(nb)]  # reference = start = the animated pose
    if not math.isfinite(sum(map(sum, ball0))):
        return None
    theta0 = [qa[3 * nb], qa[3 * nb + 1]]
    base_r, base_t = chain.base
    pre = [(r, (v[0] * scale, v[1] * scale, v[2] * scale)) for r, v in chain.pre]
    end = chain.end
    tr = _unit_columns((t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10])) if use_orientation else None
    res = robust_loop([True] * nb + [False, False], chain.hinge_axes, chain.fixed,
                      (end[0] * scale, end[1] * scale, end[2] * scale),
                      (base_r, (base_t[0] * scale, base_t[1] * scale, base_t[2] * scale)), pre,
                      (t[3] * scale, t[7] * scale, t[11] * scale), tr, ball0, theta0, ball0, theta0, lo, hi,
                      damping=damping, max_iterations=max_iterations, tolerance=tolerance,
                      angle_tolerance=angle_tolerance, orientation_weight=orientation_weight,
                      null_space_gain=null_space_gain, null_space_tolerance=null_space_tolerance, max_step=max_step,
                      settle_iterations=settle_iterations)
    if not res.converged:
        return None
    # the errors of the accepted pose (the same products as forward_kinematics), back in chain units
    return OneFrameResult(tuple(res.local), res.position_error / scale, res.angle_error, res.iterations)
