# SPDX-License-Identifier: GPL-3.0-or-later
"""Temporal coherence (:func:`_coherent`): a smooth target path must give a smooth pose path, also where
the clip does not guide the solver (its keys deleted, a target out of reach). Every frame is solved on its
own from the reference (animated) pose; where a frame's solution lies more than :data:`SEAM` from its left
neighbour's carried one frame on along the reference motion (``start = ref(f) + D``, ``D = q(f-1) -
ref(f-1)``, the null-space pull aiming at ``ref(f) + (1 - leak) D``: displacement mapping in time), a wave
carries the left solution on, all waves batched, until it merges into the solution already there. What the
waves cannot heal (a branch that ends, a seam whose wave would lead the pose far away) :func:`_ease` blends
over a window long enough to cross it at the path's own pace, the hand missing the target
briefly (:func:`_ease_rounds`). Targets beyond the chain's reach are pulled in softly before all this
(:mod:`addon.core.reach`).
"""

from __future__ import annotations

import numpy as np

from .kernel import _compose, _distance, _dls, _joint_size, _Kernel, _solve_with_restarts, _Solved, _State, _Task
from .transforms import rotation_angle

#: two poses closer than this (radians, any joint) are the same pose: a seam wave stops there
MATCH = np.radians(0.05)
#: a frame whose solution lies farther than this from its left neighbour's carried one on (radians) is a seam
SEAM = np.radians(1.0)
#: a wave goes on through a frame it misses by less than this (metres, or metres-equivalent with the rotation
#: rows) where staying on the target would take a jump to another branch
NEAR_MISS = 0.1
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
#: Jacobi passes of :func:`_smooth_path` over the finished pose path
SMOOTH_PASSES = 4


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
        shrinking by MERGE_STEP per frame (by half once smaller; by half at once on frames the first pass did not
        meet); else carried along the reference motion."""
        near = gap < MERGE
        out = _Solved(_State(np.empty_like(old.ball), np.empty_like(old.theta)), np.empty(len(front), bool),
                      np.empty(len(front), np.int64), np.empty(len(front)))
        for sel in (np.flatnonzero(~near), np.flatnonzero(near)):
            if not len(sel):
                continue
            # the share of the offset the pull keeps: 1 - MERGE_STEP / gap (the offset shrinks by MERGE_STEP),
            # at least half (by half once smaller); where the first pass did not meet the target (beyond the
            # reach) at most half: the wave there merges at once rather than dragging a long tail of hard frames
            hd = hard[front[sel]]
            share = np.clip(1.0 - MERGE_STEP / gap[sel], np.where(hd, 0.0, 0.5), np.where(hd, 0.5, 1.0))
            part = carry(front[sel], old.take(sel), merge[sel], share) if near[sel[0]] else along_reference(front[sel])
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
    if first is None and f > 1 and not hard[0]:
        # the clip's first frame has no left neighbour for a wave to carry: it is carried back from frame 1, and
        # takes that solution where it meets the target and sits nearer frame 1 (one null-space branch from the start)
        back = carry(np.array([0]), ref.take(np.array([0])),
                     k.difference(ref.take(np.array([1])), sol.take(np.array([1]))), keep)
        one = sol.take(np.array([1]))
        if back.converged[0] and _distance(k, back.state, one)[0] < _distance(k, sol.take(np.array([0])), one)[0]:
            sol.ball[0], sol.theta[0] = back.state.ball[0], back.state.theta[0]
            conv[0], iters[0], energy[0] = True, back.iterations[0], back.energy[0]
    return _Solved(sol, conv, iters, energy)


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
    ask = np.linalg.norm(np.diff(task.tp, axis=0), axis=1) / np.maximum(reach[1:], 1e-9)  # (a zero-length chain)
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



def _ease_rounds(k: _Kernel, task: _Task, ref: _State, res: _Solved, reach: np.ndarray, smooth: np.ndarray
                 ) -> np.ndarray:
    """:func:`_ease` up to :data:`EASE_ROUNDS` times (updates ``res`` in place); returns the ``(F,)`` mask of
    the frames left on their blend."""
    blended = np.zeros(len(ref.theta), dtype=bool)
    for _ in range(EASE_ROUNDS):  # an eased window changes its neighbours' pace: look again
        more = _ease(k, task, ref, res, reach, smooth)
        if more is None:
            break
        blended = (blended & ~more[1]) | more[0]
    return blended


def _smooth_path(k: _Kernel, task: _Task, res: _Solved, smooth: np.ndarray, blended: np.ndarray) -> None:
    """The null-space part of the pose path smoothed (in place in ``res``): :data:`SMOOTH_PASSES` Jacobi passes in
    which every interior frame that meets its target, between two neighbours that meet theirs, is solved again
    from the midpoint of its neighbours, its null-space pull aiming there, and kept where it still meets the
    target nearer that midpoint (frames already within :data:`MATCH` of it are left as they are).

    Each frame settles its redundant joints only a few iterations toward the reference (``settle_iterations``),
    from wherever its solve or a seam wave started it, so consecutive frames can zigzag by a degree about the
    path the motion implies; a wave's quick merge leaves a step of the same size. The passes take those out: on
    a non-redundant chain, or where the task pins the pose, the solve lands back where the frame was. Frames
    eased between branches (``blended``) and steps where the target jumps (``smooth`` False) are left as they are.
    """
    f = len(res.state.theta)
    if f < 3 or not k.redundant:
        return
    warm = k.capped(WARM_ITERATIONS)
    free = res.converged & ~blended  # (a frame it re-solves is kept only where it still converges)
    every = np.flatnonzero(free[1:-1] & free[:-2] & free[2:] & smooth[1:-1] & smooth[2:]) + 1
    for _ in range(SMOOTH_PASSES):
        idx = every
        if not len(idx):
            return
        prev, cur = res.state.take(idx - 1), res.state.take(idx)
        mid = _compose(k, prev, k.difference(prev, res.state.take(idx + 1)), 0.5)
        off = _distance(k, cur, mid)
        # (a frame within MATCH of the midpoint is on the path already: solving it again would only move it
        # about within the tolerance)
        bent = off > MATCH
        if not bent.any():
            return
        idx, mid, off = idx[bent], mid.take(np.flatnonzero(bent)), off[bent]
        again = _dls(warm, task.take(idx), mid, mid)
        better = again.converged & (_distance(k, again.state, mid) < off)
        g = idx[better]
        res.state.ball[g], res.state.theta[g] = again.state.ball[better], again.state.theta[better]
        res.iterations[g], res.energy[g] = again.iterations[better], again.energy[better]
