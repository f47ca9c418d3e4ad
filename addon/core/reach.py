# SPDX-License-Identifier: GPL-3.0-or-later
"""The chain's reach per frame and targets beyond it pulled in softly (:func:`_reach`), so the arm stretches
toward them without a flip or a snap."""

from __future__ import annotations

import numpy as np

from .chain import BALL
from .kernel import _Kernel
from .kinematics import ChainArrays
from .options import SolverOptions
from .transforms import skew

#: targets beyond the reach are eased to at most this share of it inside (the knee's asymptote, see :func:`_reach`)
REACH_MARGIN = 0.003
#: a one-frame solve (a live drag) reuses the previous one-frame reach while every input of its search (rotation
#: entries, lengths in metres) is within this of the one it was computed from: writing the solved pose rounds the
#: hinges' kept swing by ~1e-7 per drag step, and 1e-6 moves the reach by about 1e-6 of the arm's length, far below
#: the 5e-5 slack the grid already allows; measured: 275 us of a 3.5 ms drag step without it (a clip never reuses)
REUSE_TOLERANCE = 1e-6
#: ``[(inputs, reach)]``: the last one-frame search (see :data:`REUSE_TOLERANCE`)
_last_single: list[tuple[np.ndarray, np.ndarray]] = []


def _reach_length(k: _Kernel, arrays: ChainArrays) -> np.ndarray:
    """``(F,)`` how far the end effector gets from the chain's first joint (metres).

    Balls turn freely, so each ball after the first adds its offset's length; the hinges after the last
    ball (elbow, wrist) are searched inside their limits for the longest reach of the end effector from
    that ball (a straight arm when the limits allow one; less when the elbow cannot straighten or the hand
    is not in line with the forearm): the last hinge on a 24-point grid, then a 9-point one around each frame's
    best, with a slack of 5e-5 of the length for what the grid misses; the hinge before it, if any, at its best angle
    for each point (found in closed form). Other chains: the sum of the lengths.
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
    key = None
    if f == 1:
        key = np.concatenate([arrays.pre_p.ravel(), arrays.pre_r[:, tail].ravel(), arrays.fixed[:, tail].ravel(),
                              arrays.end, k.chain.hinge_axes[tail].ravel(), lo, hi])
        if _last_single and _last_single[0][0].shape == key.shape \
                and np.abs(_last_single[0][0] - key).max() <= REUSE_TOLERANCE:
            return _last_single[0][1].copy()
    # the last hinge reaches u(t) = p_2 + R_2 Rot(a_2, t) e = c_0 + cos t c_1 + sin t c_2 from its joint (Rodrigues):
    # the columns of C = R_2 [(a_2.e) a_2, e - (a_2.e) a_2, a_2 x e], p_2 added to c_0
    last = tail[-1]
    a2, e = k.chain.hinge_axes[last], np.asarray(arrays.end, dtype=np.float64)
    along = (e @ a2) * a2
    c = arrays.pre_r[:, last] @ arrays.fixed[:, last] @ np.stack([along, e - along, skew(a2) @ e], axis=1)
    c[:, :, 0] += arrays.pre_p[:, last]
    gram = np.swapaxes(c, 1, 2) @ c  # (F, 3, 3): c_i . c_j
    if len(tail) == 2:  # the hinge before it: its axis a_1 and q = R_1^T p_1 (R_1 = pre_r fixed of its joint)
        j = tail[0]
        p1, a1 = arrays.pre_p[:, j], k.chain.hinge_axes[j]
        q = (np.swapaxes(arrays.pre_r[:, j] @ arrays.fixed[:, j], 1, 2) @ p1[:, :, None])[..., 0]
        qa = q @ a1
        w = np.stack([q - qa[:, None] * a1, q @ skew(a1), np.broadcast_to(a1, q.shape)], axis=1)
        dots = w @ c  # (F, 3, 3): q_perp . c_i, -(a_1 x q) . c_i, a_1 . c_i

    def lengths(t: np.ndarray) -> np.ndarray:
        """``(F, G)`` the reach with the last hinge at the angles ``t`` ``(F, G)`` and the one before it, if any, at
        its best angle for each.

        Two hinges reach ``|p_1 + M_1 u|`` (``M_1 = R_1 Rot(a_1, s)``), whose square is
        ``|p_1|^2 + |u|^2 + 2 (Rot(a_1, -s) q) . u`` with
        ``(Rot(a_1, -s) q) . u = (a_1.q)(a_1.u) + cos s (q_perp . u) - sin s ((a_1 x q) . u)``: its largest value
        within the first hinge's limits is at ``atan2(-(a_1 x q).u, q_perp.u)`` when that is inside them, else at a
        limit. Every dot product is linear in ``(1, cos t, sin t)``.
        """
        basis = np.stack([np.ones_like(t), np.cos(t), np.sin(t)], axis=2)  # (F, G, 3)
        uu = np.sum((basis @ gram) * basis, axis=2)
        if len(tail) == 1:
            return np.sqrt(np.maximum(uu, 0.0))
        proj = basis @ np.swapaxes(dots, 1, 2)
        cb, cs, ua = proj[..., 0], proj[..., 1], proj[..., 2]
        best = np.arctan2(cs, cb)
        best = np.where(best < lo[0], best + 2.0 * np.pi, np.where(best > hi[0], best - 2.0 * np.pi, best))
        s1 = np.where((best >= lo[0]) & (best <= hi[0]), best,
                      np.where(cb * np.cos(lo[0]) + cs * np.sin(lo[0]) >= cb * np.cos(hi[0]) + cs * np.sin(hi[0]),
                               lo[0], hi[0]))
        sq = np.sum(p1 * p1, axis=1)[:, None] + uu + 2.0 * (qa[:, None] * ua + cb * np.cos(s1) + cs * np.sin(s1))
        return np.sqrt(np.maximum(sq, 0.0))

    h = len(tail) - 1  # the grid runs over the last hinge alone
    coarse = np.broadcast_to(np.linspace(lo[h], hi[h], 24), (f, 24))
    best = lengths(coarse).argmax(axis=1)
    step = (hi[h] - lo[h]) / 23.0
    fine = np.clip(coarse[np.arange(f), best][:, None] + step * np.linspace(-1.0, 1.0, 9), lo[h], hi[h])
    far = lengths(fine).max(axis=1) * (1.0 + 5e-5)
    out = np.linalg.norm(arrays.pre_p[:, 1:balls[-1] + 1], axis=-1).sum(axis=1) + far
    if key is not None:
        _last_single[:] = [(key, out.copy())]
    return out


def _reach(k: _Kernel, arrays: ChainArrays, tp: np.ndarray, opts: SolverOptions
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Targets pulled softly inside the chain's reach, and how far beyond the reach each frame's target is.

    The reach is :func:`_reach_length` from the chain's first joint. Where targets leave it, a ``tanh``
    knee over the last ``soft_reach`` of the reach maps every distance inside, at most :data:`REACH_MARGIN` of
    it short of the reach (a straight arm is singular: its hinges would jitter from frame to frame); the knee
    fades in and out over ``reach_window`` frames around those frames (a max filter, then a triangle), so the
    mapped path stays smooth in time and frames far from them keep their exact targets.

    Returns:
        ``(targets (F, 3), beyond (F,), reach (F,), fade (F,))``: metres, and the knee's weight per frame (1 on
        and next to frames out of reach, fading to 0 over ``reach_window`` frames; 0 where all is within reach).
    """
    first = arrays.base_p + np.einsum("fij,fj->fi", arrays.base_r, arrays.pre_p[:, 0])
    length = _reach_length(k, arrays)
    v = tp - first
    d = np.linalg.norm(v, axis=1)
    beyond = np.maximum(d - length, 0.0)
    out = beyond > opts.tolerance
    if not out.any():
        return tp, beyond, length, np.zeros(len(d))
    w = _fade(out, int(opts.reach_window))
    if opts.soft_reach <= 0.0:
        return tp, beyond, length, w
    scale, _knee = _knee_scale(d, length, w, opts)
    return first + v * scale[:, None], beyond, length, w


def _knee_scale(d: np.ndarray, length: np.ndarray, fade: np.ndarray, opts: SolverOptions
                ) -> tuple[np.ndarray, np.ndarray]:
    """The soft reach's ``tanh`` knee: ``(scale (F,), knee (F,))``, the factor that maps each distance ``d`` from
    the reach's centre inside ``length`` (1 where ``fade`` is 0 or ``d`` is below the knee), and where the knee
    starts (``soft_reach`` of the reach short of it, with ``fade``)."""
    knee = length * (1.0 - opts.soft_reach * fade)
    # the knee's asymptote stays REACH_MARGIN inside the reach: at the reach itself the arm is straight, a
    # singular pose where the hinges wander by degrees from frame to frame within the eased tolerance
    zone = np.maximum(length * (1.0 - REACH_MARGIN * fade) - knee, 1e-12)
    soft = np.where(d > knee, knee + zone * np.tanh((d - knee) / zone), d)
    soft = np.where(fade > 0.0, soft, d)
    return np.where(d > 0.0, soft / np.where(d > 0.0, d, 1.0), 1.0), knee


def _fade(mask: np.ndarray, n: int) -> np.ndarray:
    """``(F,)`` 1 on and next to the frames ``mask``, fading to 0 over ``n`` frames around them (a max filter over
    ``2n + 1`` frames, then a triangle of the same width), so what it weights is switched on smoothly in time."""
    w = np.asarray(mask, dtype=np.float64)
    if n > 0:
        pad = np.pad(w, n)
        w = np.lib.stride_tricks.sliding_window_view(pad, 2 * n + 1).max(axis=1)
        tri = np.concatenate([np.arange(1, n + 2), np.arange(n, 0, -1)]).astype(np.float64)
        w = np.convolve(np.pad(w, n, mode="edge"), tri / tri.sum(), mode="valid")
    return w
