# SPDX-License-Identifier: GPL-3.0-or-later
"""DLS IK solver core through its public API: the kinematic Jacobian, convergence, limits, reach, smooth paths,
seed-mode fidelity, singular cases and option validation (pure numpy, no bpy). test_core_whole_clip tests the
energy and its minimiser; the whole product on real clips is tested through the operators in
test_motion_quality.py."""

from __future__ import annotations

import numpy as np
import pytest
from chain_cases import human_chain as _human_chain
from chain_cases import max_jump_deg, sweep_case, targets_of
from chain_cases import random_q_inside as _random_q_inside
from fuzz_solver_strategies import chain_fk, locals_from_q

from addon.core.chain import BALL, ChainFrames
from addon.core.kinematics import ChainPose, chain_arrays, forward_kinematics, jacobian, local_rotations
from addon.core.solver import SolverOptions, solve_dls, solve_sequence
from addon.core.transforms import exp_so3, matrix_to_euler, rotation_angle, rotation_log

_targets = targets_of


def _opts(**kw) -> SolverOptions:
    """The solver's options (the default mode, Whole Clip; test_core_whole_clip tests its energy and minimiser)."""
    return SolverOptions(**kw)


# ----------------------------------------------------------------------------- the kernel's Jacobian


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX"])
def test_the_kinematic_jacobian_matches_central_differences(kind: str) -> None:
    """The Jacobian the solver builds on: a ball turns as R exp([dq]x), a hinge as theta + dtheta."""
    rng = np.random.default_rng(7)
    f = 25
    chain, frames = _human_chain(kind, f, rng)
    arrays = chain_arrays(chain, frames)
    balls = [k for k, t in enumerate(chain.joint_types) if t == BALL]
    ball = exp_so3(rng.uniform(-1.5, 1.5, (f, len(balls), 3)))
    theta = rng.uniform(-1.5, 1.5, (f, chain.n_joints - len(balls)))

    def pose(b, t) -> ChainPose:
        return forward_kinematics(arrays, local_rotations(chain, arrays, b, t))

    ow = 0.7
    jac = jacobian(chain, pose(ball, theta), ow)
    h = 1e-6
    fd = np.empty_like(jac)
    for i in range(chain.n_dof):
        k = np.searchsorted(np.cumsum(chain.dof_counts), i, side="right")
        if chain.joint_types[k] == BALL:
            b = balls.index(k)
            e = np.zeros((f, 3))
            e[:, i - chain.dof_offsets[k]] = h
            bp, bm = ball.copy(), ball.copy()
            bp[:, b] = ball[:, b] @ exp_so3(e)
            bm[:, b] = ball[:, b] @ exp_so3(-e)
            plus, minus = pose(bp, theta), pose(bm, theta)
        else:
            j = [x for x, t in enumerate(chain.joint_types) if t != BALL].index(k)
            tp_, tm_ = theta.copy(), theta.copy()
            tp_[:, j] += h
            tm_[:, j] -= h
            plus, minus = pose(ball, tp_), pose(ball, tm_)
        fd[:, :3, i] = (plus.end - minus.end) / (2 * h)
        fd[:, 3:, i] = ow * rotation_log(plus.rot[:, -1] @ np.swapaxes(minus.rot[:, -1], 1, 2)) / (2 * h)
    rel = np.linalg.norm(jac - fd, axis=(1, 2)) / np.linalg.norm(jac, axis=(1, 2))
    assert rel.max() < 1e-6, rel.max()
    # and the kernel's FK agrees with an independent one (4x4 products)
    _, p_end, r_end = chain_fk(chain, frames, local_rotations(chain, arrays, ball, theta))
    np.testing.assert_allclose(pose(ball, theta).end, p_end, atol=1e-12)
    np.testing.assert_allclose(pose(ball, theta).rot[:, -1], r_end, atol=1e-12)


# ----------------------------------------------------------------------------- convergence


@pytest.mark.parametrize("start", ["rest", "animated"])
@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", True), ("LEFT_ARM", False), ("THORAX", True),
                                         ("THORAX", False)])
def test_reachable_random_targets_all_converge(kind: str, orient: bool, start: str) -> None:
    """A target somewhere else within reach on every frame (a pose drawn at random per frame): every frame met,
    however far apart (the speed limit allows what the target's own jumps ask for)."""
    rng = np.random.default_rng(11)
    f = 300
    chain, frames = _human_chain(kind, f, rng)
    q = _random_q_inside(chain, frames, rng, f)
    tp, tr = _targets(chain, frames, q)
    with np.errstate(all="raise"):
        res = solve_sequence(chain, frames, tp, tr if orient else None, _opts(start=start))
    # (5 DOF for a 6-row task: every target is some pose's, but the over-determined task has local minima that
    # the restarts do not always leave; measured 98.7%)
    assert res.converged.mean() >= (0.98 if (kind, orient) == ("LEFT_ARM", True) else 0.99), res.warnings
    ok = res.converged
    assert res.position_error_m[ok].max() <= 1e-5  # 0.01 mm
    if orient:
        assert np.degrees(res.angle_error[ok].max()) <= 0.01
    assert res.reachable.all() and (res.beyond_reach_m == 0.0).all()


def test_solved_pose_stays() -> None:
    rng = np.random.default_rng(5)
    chain, frames = _human_chain("LEFT_ARM", 10, rng)
    _, tp, tr = chain_fk(chain, frames, frames.anim_rot)
    res = solve_sequence(chain, frames, tp, tr, _opts(start="animated"))
    assert res.converged.all()
    np.testing.assert_allclose(res.local_rotations, frames.anim_rot, atol=1e-9)


def test_one_frame_meets_its_target_as_independent_forward_kinematics_reads_it() -> None:
    """``solve_dls`` (a drag step) on frames of random reachable targets: the hand on the target in position and
    rotation, as an FK written apart from the solver's reads the returned rotations."""
    rng = np.random.default_rng(9)
    f = 40
    chain, frames = _human_chain("THORAX", f, rng)
    tp, tr = _targets(chain, frames, _random_q_inside(chain, frames, rng, f))
    for i in (0, 17, 39):
        one = ChainFrames(*(np.asarray(a)[i:i + 1] for a in frames))
        r1 = solve_dls(chain, one, tp[i], tr[i], _opts())
        assert r1.converged[0], r1.warnings
        _, p_end, r_end = chain_fk(chain, one, r1.local_rotations)
        assert np.linalg.norm(p_end[0] - tp[i]) <= 1e-5
        assert rotation_angle(r_end[0], tr[i]) <= _opts().angle_tolerance * (1 + 1e-6)


def test_hinge_limits_are_respected() -> None:
    rng = np.random.default_rng(2)
    f = 50
    chain, frames = _human_chain("LEFT_ARM", f, rng)
    lim = chain.limits.copy()
    lim[3] = [0.3, 0.6]
    tp, _ = _targets(chain, frames, _random_q_inside(chain, frames, rng, f))
    res = solve_sequence(chain._replace(limits=lim), frames, tp, None)
    assert (res.q[:, 3] >= 0.3 - 1e-12).all() and (res.q[:, 3] <= 0.6 + 1e-12).all()
    assert np.isfinite(res.q).all()
    free = solve_sequence(chain._replace(limits=lim), frames, tp, None, _opts(use_limits=False))
    assert ((free.q[:, 3] < 0.3 - 1e-3) | (free.q[:, 3] > 0.6 + 1e-3)).any()  # the limits did bind


# ----------------------------------------------------------------------------- temporal coherence and reach


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", False), ("THORAX", True), ("THORAX", False)])
def test_a_smooth_target_path_gives_a_smooth_pose_path_from_rest(kind: str, orient: bool) -> None:
    chain, frames, tp, tr, q = sweep_case(kind)
    tr = tr if orient else None
    ref = max_jump_deg(locals_from_q(chain, frames, q, "rotvec"))
    res = solve_sequence(chain, frames, tp, tr, _opts(start="rest"))
    assert res.converged.all(), res.warnings
    jump = max_jump_deg(res.local_rotations)
    assert jump <= 2.0 * ref, (jump, ref)


def test_out_of_reach_stretches_smoothly_and_is_reported() -> None:
    """The hand path pushed out of reach for a while: those frames are flagged with their distance, the arm
    points at the target, nothing flips, and no frame ends farther from its target than the unpushed path."""
    chain, frames, tp, _tr, q = sweep_case("LEFT_ARM")
    arrays = chain_arrays(chain, frames)
    shoulder = arrays.base_p + np.einsum("fij,fj->fi", arrays.base_r, arrays.pre_p[:, 0])
    f = len(tp)
    push = np.zeros(f)
    push[80:160] = 0.35 * np.sin(np.linspace(0.0, np.pi, 80)) ** 2
    far = tp + (tp - shoulder) / np.linalg.norm(tp - shoulder, axis=1, keepdims=True) * push[:, None]
    res = solve_sequence(chain, frames, far, None, _opts(start="rest"))
    assert np.isfinite(res.q).all()
    length = np.linalg.norm(arrays.pre_p[0, 1:], axis=-1).sum() + np.linalg.norm(arrays.end)
    beyond = np.linalg.norm(far - shoulder, axis=1) - length
    # the reach is the hinges' longest within their limits: at most the sum of the lengths, so a target beyond
    # the sum is at least that far beyond it; one well inside (5 cm) is not beyond at all
    assert (res.beyond_reach_m >= np.maximum(beyond, 0.0) - 1e-9).all()
    assert (res.beyond_reach_m[beyond < -0.05] == 0.0).all() and res.beyond_reach_m.max() > 0.3
    assert (~res.reachable[beyond > 1e-5]).all() and res.reachable[:45].all() and res.reachable[-45:].all()
    assert any("out of reach" in w for w in res.warnings)
    assert not any("did not converge" in w for w in res.warnings), res.warnings
    # never farther from its target than the push (what the unpushed pose misses by), plus at most the soft
    # knee's easing (the last 5% of the reach) on frames next to those out of reach
    assert (res.position_error_m <= push + 0.05 * length + 1e-5).all()
    assert (res.position_error_m[res.reachable] <= 1e-5).all()
    # no flip where the arm straightens and the target leaves its reach (a flip is 60-180 degrees; this synthetic
    # push runs 35 cm out and back within 80 frames, faster than any hand: 3x the path's own largest step)
    ref = max_jump_deg(locals_from_q(chain, frames, q, "rotvec"))
    assert max_jump_deg(res.local_rotations) <= 3.0 * ref
    out = beyond > 0.01
    v = res.end_position[out] - shoulder[out]
    d = far[out] - shoulder[out]
    cos = np.sum(v * d, axis=1) / np.linalg.norm(v, axis=1) / np.linalg.norm(d, axis=1)
    assert cos.min() > 0.999  # pointing at the target


def test_chunks_continue_from_the_frame_before() -> None:
    chain, frames, tp, tr, _q = sweep_case("THORAX")
    whole = solve_sequence(chain, frames, tp, tr, _opts(start="rest"))
    sub = ChainFrames(*(np.asarray(a)[119:] for a in frames))
    rest = solve_sequence(chain, sub, tp[119:], tr[119:], _opts(start="rest"), first=whole.q[119])
    np.testing.assert_allclose(rest.local_rotations[0], whole.local_rotations[119], atol=1e-12)
    joined = np.concatenate([whole.local_rotations[:120], rest.local_rotations[1:]])
    assert max_jump_deg(joined) <= 1.5 * max_jump_deg(whole.local_rotations)


# ----------------------------------------------------------------------------- seed mode


#: the write-up's numbers (../shared/DESIGN.md): lambda, and the stop threshold on |e_p|^2 + |e_q|^2
WRITE_UP_DAMPING, WRITE_UP_THRESHOLD = 0.1, 0.1


def _write_up_task(chain, frames, tp, tr, q, ow, fi):
    """The write-up's task at the joint values ``q`` of frame ``fi``, from forward kinematics alone: its error
    ``|e_p|^2 + |e_q|^2``, the task vector ``[e_p, ow e_q]`` and the Jacobian by central differences (position
    columns, and the hand's world angular velocity per joint value)."""
    one = frames._replace(**{k: np.asarray(v)[fi:fi + 1] for k, v in frames._asdict().items()})

    def hand(x):
        _pos, end, rot = chain_fk(chain, one, locals_from_q(chain, one, x[None], "seed"))
        return end[0], rot[0]

    p, r = hand(q)
    e_p = tp[fi] - p
    e_q = np.zeros(3) if tr is None else rotation_log((tr[fi] @ r.T)[None])[0]
    cols, h = [], 1e-6
    for i in range(len(q)):
        step = np.zeros(len(q))
        step[i] = h
        (p1, r1), (p0, r0) = hand(q + step), hand(q - step)
        w = rotation_log((r1 @ r0.T)[None])[0] / (2 * h)
        cols.append(np.concatenate([(p1 - p0) / (2 * h), ow * w]) if tr is not None else (p1 - p0) / (2 * h))
    x = np.concatenate([e_p, ow * e_q]) if tr is not None else e_p
    return float(e_p @ e_p + e_q @ e_q), x, np.array(cols).T


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", True), ("THORAX", True), ("LEFT_ARM", False)])
def test_seed_mode_is_the_write_ups_loop(kind: str, orient: bool) -> None:
    """Seed mode checked against the write-up's own rules, not against a copy of its loop: every step is
    ``dq = (J^T J + lambda^2 I)^-1 J^T e`` (n <= 6) or ``J^T (J J^T + lambda^2 I)^-1 e`` (n > 6) with lambda 0.1 at the
    pose it starts from (the Jacobian by finite differences of the forward kinematics), and a frame stops after
    the step taken at the first pose whose ``|e_p|^2 + |e_q|^2`` is below 0.1, or after Max Iterations."""
    rng = np.random.default_rng(21)
    f = 30
    chain, frames = _human_chain(kind, f, rng)
    # the seed loop works in the skeleton's own units: use centimetres as in Trial001
    scale = 100.0
    base = frames.base_to_world.copy()
    base[:, :3, 3] *= scale
    pre = frames.pre.copy()
    pre[..., :3, 3] *= scale
    frames = frames._replace(base_to_world=base, pre=pre)
    chain = chain._replace(end_offset=chain.end_offset * scale)
    # the write-up's use: the target is dragged near the current (animated) pose; the loop starts there.
    q0 = frames.q_animated.copy()
    for k in range(chain.n_joints):
        if chain.joint_types[k] == BALL:
            o = chain.dof_offsets[k]
            q0[:, o:o + 3] = matrix_to_euler(frames.anim_rot[:, k], "XYZ")
    q = q0 + rng.normal(0.0, 0.15, q0.shape)
    _, tp, tr = chain_fk(chain, frames, locals_from_q(chain, frames, q, "seed"))
    tr = tr if orient else None
    res = solve_sequence(chain, frames, tp, tr, _opts(mode="seed", max_iterations=40))
    assert res.converged.mean() > 0.8
    # the pose after k steps: the same loop stopped by Max Iterations = k
    last = int(res.iterations.max())
    after = [q0] + [solve_sequence(chain, frames, tp, tr, _opts(mode="seed", max_iterations=k)).q
                    for k in range(1, last + 1)]
    for fi in range(0, f, 3):
        n_steps = int(res.iterations[fi])
        errors = []
        for j in range(n_steps):
            error, x, jac = _write_up_task(chain, frames, tp, tr, after[j][fi], 1.0, fi)
            m, k = jac.shape
            lam2 = WRITE_UP_DAMPING ** 2
            dq = np.linalg.solve(jac.T @ jac + lam2 * np.eye(k), jac.T @ x) if k <= m else \
                jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(m), x)
            np.testing.assert_allclose(after[j + 1][fi] - after[j][fi], dq, atol=1e-6, rtol=0,
                                       err_msg=f"frame {fi} step {j + 1}")
            errors.append(error)
        np.testing.assert_allclose(res.q[fi], after[n_steps][fi], atol=1e-12)
        if res.converged[fi]:  # the step after the first pose below the threshold is the last one taken
            assert errors[-1] < WRITE_UP_THRESHOLD <= min(errors[:-1], default=np.inf), (fi, errors)
        else:
            assert n_steps == 40 and min(errors) >= WRITE_UP_THRESHOLD, (fi, errors)
