# SPDX-License-Identifier: GPL-3.0-or-later
"""DLS IK solver core through its public API: the kinematic Jacobian, convergence, limits, reach, smooth paths,
seed-mode fidelity, singular cases and option validation (pure numpy, no bpy). test_core_whole_clip tests the
energy and its minimiser; the whole product on real clips is tested through the operators in
test_motion_quality.py."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from chain_cases import human_chain as _human_chain
from chain_cases import max_jump_deg, sweep_case, targets_of
from chain_cases import random_q_inside as _random_q_inside
from fuzz_solver_strategies import chain_fk, locals_from_q

from addon.core.chain import BALL, ChainFrames, axis_angle_matrix
from addon.core.errors import SolverError
from addon.core.kinematics import ChainPose, chain_arrays, forward_kinematics, jacobian, local_rotations
from addon.core.solver import SolverOptions, solve_dls, solve_sequence
from addon.core.transforms import euler_to_matrix, exp_so3, matrix_to_euler, rotation_angle, rotation_log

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


def _reference_seed(chain, frames, tp, tr, q0, damping, max_iter, ow, threshold=0.1):
    """The write-up's solveIKArm loop, one frame at a time, written out plainly (Euler XYZ balls)."""
    n = chain.n_joints
    out_q, out_conv, out_it = [], [], []

    def fk(fi, q):
        t = frames.base_to_world[fi].copy()
        mats, axes, pos = [], [], []
        col = 0
        for k in range(n):
            t = t @ frames.pre[fi, k]
            if chain.joint_types[k] == BALL:
                r = np.eye(3)
                for a, letter in zip(q[col:col + 3], "XYZ"):
                    axes.append(t[:3, :3] @ r @ np.eye(3)["XYZ".index(letter)])
                    pos.append(t[:3, 3].copy())
                    r = r @ euler_to_matrix(np.array([a]), letter)
                col += 3
            else:
                r = frames.fixed_rot[fi, k] @ axis_angle_matrix(chain.hinge_axes[k], q[col])
                axes.append(t[:3, :3] @ r @ chain.hinge_axes[k])
                pos.append(t[:3, 3].copy())
                col += 1
            local = np.eye(4)
            local[:3, :3] = r
            t = t @ local
            mats.append(t)
        p_end = t[:3, :3] @ chain.end_offset + t[:3, 3]
        return p_end, t[:3, :3], np.array(axes), np.array(pos)

    for fi in range(len(tp)):
        q = q0[fi].copy()
        it = 0
        while True:
            p_end, r_end, axes, pos = fk(fi, q)
            e_p = tp[fi] - p_end
            cols = [np.concatenate([np.cross(w, p_end - p), ow * w]) if tr is not None else np.cross(w, p_end - p)
                    for w, p in zip(axes, pos)]
            jac = np.array(cols).T
            if tr is not None:
                e_q = rotation_log((tr[fi] @ r_end.T)[None])[0]
                x_dot = np.concatenate([e_p, ow * e_q])
            else:
                e_q = np.zeros(3)
                x_dot = e_p
            m, k = jac.shape
            if k <= m:
                dq = np.linalg.solve(jac.T @ jac + damping ** 2 * np.eye(k), jac.T @ x_dot)
            else:
                dq = jac.T @ np.linalg.solve(jac @ jac.T + damping ** 2 * np.eye(m), x_dot)
            q = q + dq
            error = e_p @ e_p + e_q @ e_q
            it += 1
            if it >= max_iter:
                conv = False
                break
            if error < threshold:
                conv = True
                break
        out_q.append(q)
        out_conv.append(conv)
        out_it.append(it)
    return np.array(out_q), np.array(out_conv), np.array(out_it)


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", True), ("THORAX", True), ("LEFT_ARM", False)])
def test_seed_mode_matches_plain_reference(kind: str, orient: bool) -> None:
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
    ref_q, ref_conv, ref_it = _reference_seed(chain, frames, tp, tr, q0, 0.1, 40, 1.0)
    assert ref_conv.mean() > 0.8
    np.testing.assert_allclose(res.q, ref_q, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(res.converged, ref_conv)
    np.testing.assert_array_equal(res.iterations, ref_it)


# ----------------------------------------------------------------------------- singular cases


@pytest.mark.parametrize("mode", ["clip", "seed"])
@pytest.mark.parametrize("case", ["straight", "on_shoulder", "far", "zero_bones"])
def test_singular_cases_are_finite_without_warnings(mode: str, case: str) -> None:
    rng = np.random.default_rng(4)
    f = 20
    chain, frames = _human_chain("THORAX" if case == "zero_bones" else "LEFT_ARM", f, rng,
                                 zero_bones=case == "zero_bones")
    q = np.zeros((f, chain.n_dof))
    if case == "straight":  # straight arm (hinges at the straight angle), target just inside the reach
        q[:, chain.dof_offsets[1]] = 0.0
    joints, tp, tr = chain_fk(chain, frames, locals_from_q(chain, frames, q, "rotvec"))
    shoulder = joints[:, 0]
    if case == "on_shoulder":
        tp = shoulder.copy()
    elif case == "far":
        tp = shoulder + np.array([5.0, 3.0, -2.0])
    elif case == "straight":
        tp = shoulder + 0.999 * (tp - shoulder)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            res = solve_sequence(chain, frames, tp, None if case != "zero_bones" else tr,
                                 _opts(mode=mode, start="rest" if case != "straight" else "animated",
                                       max_iterations=60))
    assert np.isfinite(res.q).all() and np.isfinite(res.local_rotations).all()
    assert np.isfinite(res.position_error).all()
    if case == "far":
        assert not res.converged.any()
        if mode == "clip":
            assert not res.reachable.any()
        # stretched toward the target: the hand is on the shoulder-target line, at full reach
        _, p_end, _ = chain_fk(chain, frames, res.local_rotations)
        d = tp - shoulder
        v = p_end - shoulder
        cos = np.sum(d * v, axis=1) / (np.linalg.norm(d, axis=1) * np.linalg.norm(v, axis=1))
        if mode == "clip":  # (a straight arm is singular: the last degrees toward the line converge slowly)
            assert cos.min() > 0.99
            assert res.warnings


# ----------------------------------------------------------------------------- validation


def test_bad_options_and_inputs_raise() -> None:
    rng = np.random.default_rng(0)
    chain, frames = _human_chain("LEFT_ARM", 3, rng)
    tp = np.zeros((3, 3))
    for kwargs, match in [({"damping": 0.0}, "damping must be"), ({"tolerance": -1.0}, "tolerance must be"),
                          ({"max_iterations": 0}, "max_iterations must be"), ({"mode": "fast"}, "mode must be"),
                          ({"start": "zero"}, "start must be"), ({"orientation_weight": -1}, "orientation_weight"),
                          ({"mode": "robust"}, "mode must be"), ({"reach_window": -1}, "reach_window"),
                          ({"reach_window": 1.5}, "reach_window"), ({"max_iterations": True}, "max_iterations"),
                          ({"soft_reach": 0.5}, "soft_reach"), ({"damping": float("nan")}, "damping")]:
        with pytest.raises(SolverError, match=match):
            SolverOptions(**kwargs)
    bad = tp.copy()
    bad[1, 2] = np.nan
    with pytest.raises(SolverError, match="target is NaN or infinite on 1 of 3 frames"):
        solve_sequence(chain, frames, bad)
    pre = frames.pre.copy()
    pre[0, 1, 0, 3] = np.inf
    with pytest.raises(SolverError, match="pre contains NaN or inf"):
        solve_sequence(chain, frames._replace(pre=pre), tp)
    with pytest.raises(SolverError, match="end_offset"):
        solve_sequence(chain._replace(end_offset=np.array([0.0, np.nan, 0.0])), frames, tp)
    with pytest.raises(SolverError, match="shape"):
        solve_sequence(chain, frames, np.zeros((2, 3)))
    lim = chain.limits.copy()
    lim[3] = [1.0, -1.0]
    with pytest.raises(SolverError, match="limits"):
        solve_sequence(chain._replace(limits=lim), frames, tp)
    assert dataclasses.replace(SolverOptions(), damping=0.5).damping == 0.5


def test_the_thorax_leans_no_farther_than_the_lean_limit_out_of_reach_and_says_so() -> None:
    """Max Lean (20 deg, the default) holds where the target is out of reach: targets the THORAX chain
    reaches only by turning the thorax 65-85 deg from its motion are still met (within reach, however far it
    turns); the same
    path moved 80 cm farther out is chased with the thorax at most 20 deg from its motion, those frames reported
    as held there (not 'did not converge'), never farther from the target than the motion, and smooth; without
    the limit the thorax leans much farther (so this can fail)."""
    rng = np.random.default_rng(5)
    f = 60
    chain, frames = _human_chain("THORAX", f, rng)
    still = ChainFrames(*(np.broadcast_to(np.asarray(a)[:1], np.shape(a)).copy() for a in frames))
    q = np.repeat(np.asarray(still.q_animated)[:1], f, axis=0)
    t = np.linspace(0.0, 1.0, f)
    q[:, 0:3] = np.outer(np.radians(75.0 + 10.0 * np.sin(2 * np.pi * t)), [0.0, 1.0, 0.0])
    q[:, 6] = chain.limits[6, 0] + 0.02  # a straight arm: only the lean brings the shoulder near enough
    tp, tr = _targets(chain, still, q)
    reach = solve_sequence(chain, still, tp, tr, _opts(lean_limit=np.radians(20.0)))  # within reach: no hold
    assert reach.converged.mean() > 0.95 and reach.reachable.all(), reach.warnings

    def lean_deg(res):
        return np.degrees(rotation_angle(exp_so3(res.q[:, :3]), exp_so3(np.asarray(still.q_animated)[:, :3])))

    root = (np.asarray(still.base_to_world) @ np.asarray(still.pre)[:, 0])[:, :3, 3]  # the thorax joint
    away = (tp - root) / np.linalg.norm(tp - root, axis=1, keepdims=True)
    far = tp + 0.8 * away  # beyond the reach (about 1 m from the thorax joint) on every frame
    free = solve_sequence(chain, still, far, tr, _opts(lean_limit=np.pi))
    assert lean_deg(free).max() > 40.0 and not free.reachable.any()
    held = solve_sequence(chain, still, far, tr, _opts(lean_limit=np.radians(20.0)))
    assert SolverOptions().lean_limit == pytest.approx(np.radians(20.0))  # the default
    assert lean_deg(held).max() <= 20.0 + 1e-6, lean_deg(held).max()
    assert not held.reachable.any() and (held.beyond_reach_m > 0.0).all()
    assert any("turned more than 20 deg" in w and "Max Lean" in w for w in held.warnings), held.warnings
    assert not any("did not converge" in w for w in held.warnings), held.warnings
    _, hand, _ = chain_fk(chain, still, locals_from_q(chain, still, np.asarray(still.q_animated), "rotvec"))
    assert (held.position_error <= np.linalg.norm(far - hand, axis=1) + 1e-9).all()  # never worse than the motion
    # held at the limit the arm slides along it (no flip: a flip is tens of degrees in one frame)
    assert max_jump_deg(held.local_rotations) <= 3.0 * max(max_jump_deg(free.local_rotations), 1.0)
    with pytest.raises(SolverError, match="lean_limit"):
        _opts(lean_limit=0.0)
