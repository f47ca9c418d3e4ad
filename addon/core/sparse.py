# SPDX-License-Identifier: GPL-3.0-or-later
"""Sparse keys with an error bound on the hand (numpy only).

A bake solves every frame; an animator who edits the result wants few keys. :func:`fit_keys` picks, per bone, the
frames to key (one frame set for all of a bone's channels) so that the curves Blender plays between them keep
the hand within a tolerance of the every-frame solve's hand and every bone within an angle of its every-frame
rotation, on every frame.

Between two keys ``a < b`` a channel is the cubic Hermite curve through the every-frame values at ``a`` and ``b``
with the every-frame slopes there (central differences). Written as Bezier keys whose handles sit a third of the
way to the neighbouring keys (``handle = key +- (b - a) / 3 * (1, slope)``), Blender's own F-curve evaluation is
exactly that curve: the handles' frames make the Bezier's frame linear in its parameter, so its value is the
Hermite polynomial (:func:`hermite` is the same evaluation). The fit starts from the range's first and last frame
and adds, on each bone, a key where its segment holds the frame most over either bound, until no frame is; each
round measures the hand through the chain's own forward kinematics (the caller's ``hand`` function).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .transforms import rotation_angle

__all__ = ["slopes", "hermite", "fit_keys", "handles"]

#: rounds of adding keys before the fit gives up and keys every frame of what is still over a bound
MAX_ROUNDS = 64
#: the fit keeps the errors this share inside the bounds (the keys are stored as float32)
MARGIN = 0.98
#: the weight (per frame of fit) holding a key's slope to the every-frame curve's
SLOPE_PRIOR = 1e-3


def slopes(values: np.ndarray) -> np.ndarray:
    """``(F, c)`` per-frame slopes of ``values`` ``(F, c)``: central differences, one-sided at the ends."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) < 2:
        return np.zeros_like(v)
    return np.gradient(v, axis=0)


def hermite(keys: np.ndarray, values: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """``(F, c)``: every frame of ``values`` ``(F, c)`` as the curves through its rows ``keys`` (sorted frame
    indices, the first and last included) play it: cubic Hermite with the slopes ``slope`` ``(F, c)`` at the keys."""
    keys = np.asarray(keys, dtype=np.intp)
    f = len(values)
    idx = np.clip(np.searchsorted(keys, np.arange(f), side="right") - 1, 0, max(len(keys) - 2, 0))
    a = keys[idx]
    b = keys[np.minimum(idx + 1, len(keys) - 1)]
    dt = np.maximum(b - a, 1).astype(np.float64)
    t = ((np.arange(f) - a) / dt)[:, None]
    t2, t3 = t * t, t * t * t
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
    dt = dt[:, None]
    out = h00 * values[a] + h10 * dt * slope[a] + h01 * values[b] + h11 * dt * slope[b]
    out[keys] = values[keys]
    return out


def fitted_slopes(keys: np.ndarray, values: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """``(F, c)``: ``prior`` with the rows ``keys`` set to the slopes whose Hermite curves through the keys' own values
    lie nearest ``values`` over every frame (least squares; each slope held weakly, SLOPE_PRIOR, to ``prior``,
    which decides it where no frame lies between its key and the next). A capture's jitter then bends no tangent
    as a central difference on a jittery frame does. Tridiagonal normal equations, the channels solved together."""
    from .kernel import block_tridiagonal_solve

    keys = np.asarray(keys, dtype=np.intp)
    v = np.asarray(values, dtype=np.float64)
    out = np.asarray(prior, dtype=np.float64).copy()
    n = len(keys)
    if n < 2:
        return out
    frames = np.arange(len(v))
    seg = np.clip(np.searchsorted(keys, frames, side="right") - 1, 0, n - 2)
    a, b = keys[seg], keys[seg + 1]
    dt = (b - a).astype(np.float64)
    t = (frames - a) / dt
    t2, t3 = t * t, t * t * t
    u, w = (t3 - 2 * t2 + t) * dt, (t3 - t2) * dt  # the slopes' weights at the segment's keys
    rest = v - (2 * t3 - 3 * t2 + 1)[:, None] * v[a] - (-2 * t3 + 3 * t2)[:, None] * v[b]
    diag = SLOPE_PRIOR + np.bincount(seg, u * u, n) + np.bincount(seg + 1, w * w, n)
    sub = np.bincount(seg, u * w, n - 1)
    c = v.shape[1]
    rhs = SLOPE_PRIOR * out[keys] + np.stack([np.bincount(seg, u * rest[:, ch], n) +
                                             np.bincount(seg + 1, w * rest[:, ch], n) for ch in range(c)], axis=1)
    eye = np.eye(c)  # (the channels side by side: one system whose blocks are diagonal)
    out[keys] = block_tridiagonal_solve(diag[:, None, None] * eye, sub[:, None, None] * eye, rhs)
    return out


def handles(keys: np.ndarray, values: np.ndarray, slope: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Bezier handles ``(left, right)`` ``(K, c, 2)`` (frame offset from the key, value) of the keys that play
    as :func:`hermite`: a third of the way to the neighbouring key, along the slope (at the ends, one frame)."""
    keys = np.asarray(keys, dtype=np.float64)
    gap = np.diff(keys)
    before = np.concatenate([[1.0], gap])[:, None] / 3.0
    after = np.concatenate([gap, [1.0]])[:, None] / 3.0
    s = np.asarray(slope, dtype=np.float64)[keys.astype(np.intp)]
    v = np.asarray(values, dtype=np.float64)[keys.astype(np.intp)]
    left = np.stack([np.broadcast_to(-before, s.shape), v - s * before], axis=-1)
    right = np.stack([np.broadcast_to(after, s.shape), v + s * after], axis=-1)
    return left, right


def fit_keys(channels: Sequence[np.ndarray], rotation: Sequence[Callable[[np.ndarray], np.ndarray]],
             hand: Callable[[list[np.ndarray]], tuple[np.ndarray, np.ndarray, np.ndarray]], tolerance: float,
             angle: float, turn: float | None = None
             ) -> tuple[list[np.ndarray], list[np.ndarray], float, float]:
    """Key frames per bone for ``channels`` (one ``(F, c)`` array of channel values per bone, every frame).

    Args:
        channels: each bone's every-frame channel values.
        rotation: per bone, its channel values ``(F, c)`` to rotations ``(F, 3, 3)`` (its rotation mode).
        hand: the bones' rotations (one ``(F, 3, 3)`` per bone) to the hand's position ``(F, 3)``, its world
            rotation ``(F, 3, 3)`` and the bones' joint positions ``(F, bones, 3)``.
        tolerance: the hand within this of the every-frame hand on every frame (hand's units).
        angle: every bone within this of its every-frame rotation on every frame (radians).
        turn: the hand's rotation within this of the every-frame hand's (radians; None: not bounded).

    Where the hand is over its bound, only the bone that moves it most there gets a key: its error times its lever
    (its joint's distance to the hand in the every-frame pose), plus its error over ``turn``.

    Returns:
        ``(keys per bone (sorted frame indices), slopes per bone ((F, c), set on the key rows: the handles'
        :func:`fitted_slopes`), the largest hand error, the largest bone error)`` of the curves that play between
        those keys (:func:`hermite`).
    """
    f = len(channels[0])
    exact = [rot(c) for rot, c in zip(rotation, channels)]
    target, target_rot, joints = hand(exact)
    levers = np.linalg.norm(target[:, None] - joints, axis=2)  # (F, bones)
    grads = [slopes(c) for c in channels]
    keys = [np.unique([0, f - 1]) for _c in channels]

    def errors(keys: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        played = [rot(hermite(k, c, fitted_slopes(k, c, g))) for rot, k, c, g in zip(rotation, keys, channels, grads)]
        pos, rot, _joints = hand(played)
        hand_err = np.linalg.norm(pos - target, axis=1)
        over = hand_err / tolerance
        if turn is not None:
            over = np.maximum(over, rotation_angle(rot, target_rot) / turn)
        return hand_err, [rotation_angle(p, e) for p, e in zip(played, exact)], over

    tolerance, angle = MARGIN * tolerance, MARGIN * angle
    turn = None if turn is None else MARGIN * turn
    for _round in range(MAX_ROUNDS + 1):
        hand_err, bone_err, over = errors(keys)
        worst = np.maximum(over, np.max([b / angle for b in bone_err], axis=0))
        if not (worst > 1.0).any():
            break
        if _round == MAX_ROUNDS:  # (not expected) every frame keyed: the every-frame curves, both bounds met
            keys = [np.arange(f) for _k in keys]
            break
        # who moves the hand most where it is over: a bone's error times its lever (and, for the hand's rotation,
        # the error itself); a bone over its own bound is refined there too
        pull = np.stack([b * levers[:, n] / tolerance + (b / turn if turn is not None else 0.0)
                         for n, b in enumerate(bone_err)], axis=1)
        lead = np.argmax(pull, axis=1)
        for n, (k, b) in enumerate(zip(keys, bone_err)):
            needs = (b > angle) | ((over > 1.0) & (lead == n))
            score = np.where(needs, np.maximum(over, b / angle), 0.0)
            seg = np.clip(np.searchsorted(k, np.arange(f), side="right") - 1, 0, len(k) - 2)
            bad = np.unique(seg[needs])
            add = []
            for s in bad:
                lo, hi = k[s] + 1, k[s + 1]
                if hi <= lo:
                    continue
                add.append(lo + int(np.argmax(score[lo:hi])))
            if add:
                keys[n] = np.union1d(k, add)
    hand_err, bone_err, _over = errors(keys)
    return (keys, [fitted_slopes(k, c, g) for k, c, g in zip(keys, channels, grads)],
            float(hand_err.max(initial=0.0)), float(np.max([b.max(initial=0.0) for b in bone_err])))
