# SPDX-License-Identifier: GPL-3.0-or-later
"""DLS IK solver: Jacobian, convergence, seed-mode fidelity, singular cases, BVH round trips (pure numpy, no bpy)."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from addon.core.chain import BALL, HINGE, ChainFrames, axis_angle_matrix, chain_frames_from_motion, make_chain_frames
from addon.core.errors import SolverError
from addon.core.solver import (
    apply_step,
    forward_kinematics,
    jacobian,
    local_rotations_from_q,
    solve_dls,
    solve_sequence,
)
from addon.core.transforms import euler_to_matrix, matrix_to_euler, rotation_angle, rotation_log

SHARED_BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh"


def _translate(f: int, t: np.ndarray) -> np.ndarray:
    m = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    m[:, :3, 3] = t
    return m


def _human_chain(kind: str, f: int, rng: np.random.Generator, *, zero_bones: bool = False):
    """A 1.7 m figure's left arm in metres: thorax at 1.35 m, clavicle 0.17 m, upper arm 0.30 m, forearm 0.27 m.

    The pre transforms carry a small fixed rotation (like Blender's rest(parent)^-1 rest(child)) and the
    animated rotations are random, so nothing is axis-aligned.
    """
    tilt = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 0.2)
    offs = [np.array([0.0, 0.0, 0.0]) if zero_bones else np.array([0.17, 0.05, 0.0]),
            np.array([0.0, -0.30, 0.0]), np.array([0.0, -0.27, 0.0])]
    pres = [_translate(f, o) for o in offs]
    for p in pres[1:]:
        p[:, :3, :3] = tilt
    if kind == "THORAX":
        clav = _translate(f, np.array([0.0, 0.25, 0.0]))
        clav[:, :3, :3] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.2, 0.2, f))
        pres[0] = clav @ pres[0]
        pres.insert(0, _translate(f, np.array([0.0, 0.2, 0.0])))
        types = [BALL, BALL, HINGE, HINGE]
    else:
        types = [BALL, HINGE, HINGE]
    base = _translate(f, np.array([0.0, 1.1, 0.0]))
    base[:, :3, :3] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.5, 0.5, f))
    pre = np.stack(pres, axis=1)
    n = len(types)
    anim = np.empty((f, n, 3, 3))
    for k, t in enumerate(types):
        if t == BALL:
            anim[:, k] = euler_to_matrix(rng.uniform(-0.6, 0.6, (f, 3)), "XYZ")
        else:
            swing = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.2, 0.2, f))
            anim[:, k] = swing @ axis_angle_matrix(np.array([1.0, 0.0, 0.0]), rng.uniform(0.2, 1.5, f))
    end = np.zeros(3) if zero_bones else np.array([0.0, -0.08, 0.0])
    return make_chain_frames(base, pre, anim, end, types)


def _random_q_inside(chain, frames, rng, f):
    q = frames.q_animated + rng.normal(0.0, 0.5, (f, chain.n_dof))
    lim = chain.limits
    fin = np.isfinite(lim).all(axis=1)
    q[:, fin] = rng.uniform(lim[fin, 0] + 0.02, lim[fin, 1] - 0.02, (f, int(fin.sum())))
    return q


# ----------------------------------------------------------------------------- Jacobian


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX"])
@pytest.mark.parametrize("mode", ["robust", "seed"])
def test_jacobian_matches_central_differences(kind: str, mode: str) -> None:
    rng = np.random.default_rng(7)
    f = 25
    chain, frames = _human_chain(kind, f, rng)
    q = rng.uniform(-1.5, 1.5, (f, chain.n_dof))
    jac = jacobian(chain, frames, q, mode=mode)
    h = 1e-6
    fd = np.empty_like(jac)
    for i in range(chain.n_dof):
        dq = np.zeros_like(q)
        dq[:, i] = h
        plus = local_rotations_from_q(chain, frames, apply_step(chain, frames, q, dq, mode=mode), mode=mode)
        minus = local_rotations_from_q(chain, frames, apply_step(chain, frames, q, -dq, mode=mode), mode=mode)
        _, pp, rp = forward_kinematics(chain, frames, plus)
        _, pm, rm = forward_kinematics(chain, frames, minus)
        fd[:, :3, i] = (pp - pm) / (2 * h)
        fd[:, 3:, i] = rotation_log(rp @ np.swapaxes(rm, 1, 2)) / (2 * h)
    rel = np.linalg.norm(jac - fd, axis=(1, 2)) / np.linalg.norm(jac, axis=(1, 2))
    assert rel.max() < 1e-6, rel.max()


# ----------------------------------------------------------------------------- convergence


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", True), ("LEFT_ARM", False), ("THORAX", True),
                                         ("THORAX", False)])
def test_reachable_random_targets_all_converge(kind: str, orient: bool, record_property) -> None:
    rng = np.random.default_rng(11)
    f = 300
    chain, frames = _human_chain(kind, f, rng)
    q = _random_q_inside(chain, frames, rng, f)
    _, tp, tr = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    with np.errstate(all="raise"):
        res = solve_sequence(chain, frames, tp, tr if orient else None, start="rest", record_history=True)
    assert res.converged.all(), res.warnings
    assert res.position_error_m.max() <= 1e-5  # 0.01 mm
    if orient:
        assert np.degrees(res.angle_error.max()) <= 0.01
    hist = res.history
    # E never increases by more than a tiny factor (plus, for redundant chains, a band far below
    # the tolerance, (tol/4)^2, in which null-space motion may trade task error)
    band = (0.25 * 1e-5) ** 2
    a, b = hist[:-1], hist[1:]
    m = np.isfinite(a) & np.isfinite(b)
    assert np.all(b[m] <= np.maximum(a[m], band) * (1 + 1e-9) + 1e-30)
    med = float(np.median(res.iterations))
    record_property("median_iterations", med)
    print(f"{kind} orientation={orient}: median iterations {med}, max {res.iterations.max()}")


def _edited_clip(f: int, rng: np.random.Generator):
    """THORAX chain, targets from the animated pose edited by up to 0.25 rad per DOF (hinges 1e-3 inside their
    limits)."""
    chain, frames = _human_chain("THORAX", f, rng)
    q = frames.q_animated + rng.uniform(-0.25, 0.25, (f, chain.n_dof))
    lim = chain.limits
    fin = np.isfinite(lim).all(axis=1)
    q[:, fin] = np.clip(q[:, fin], lim[fin, 0] + 1e-3, lim[fin, 1] - 1e-3)
    _, tp, tr = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    return chain, frames, tp, tr


def test_benchmark_frames_next_to_the_wrist_limit_converge_without_restarts() -> None:
    """The benchmark clip's frames 5060-5090 (targets 1e-3 rad inside the wrist's upper limit, the pull on):
    an early step puts the wrist on its limit and the next steps, carrying the full pull, are rejected. Such a
    rejection now shrinks the pull and keeps lambda; growing lambda as well stalled frames 5076-5077 there."""
    from benchmarks.bench_solver import make_clip

    chain, frames, tp, tr = make_clip("THORAX", 10000)
    sel = np.arange(5060, 5090)
    sub = ChainFrames(*(np.asarray(a)[sel] for a in frames))
    res = solve_sequence(chain, sub, tp[sel], tr[sel], restarts=0, continuity_sweeps=0)
    assert res.converged.all(), res.warnings
    assert res.position_error_m.max() <= 1e-5


def test_settle_iterations_trade_iterations_for_null_space_settling() -> None:
    """Unlimited settling (0) lands nearer the reference (the animated pose) at the cost of iterations; both
    meet the task tolerances; a limit of 1 stops earlier still."""
    chain, frames, tp, tr = _edited_clip(300, np.random.default_rng(22))
    runs = {k: solve_sequence(chain, frames, tp, tr, settle_iterations=k) for k in (1, 2, 0)}
    ref_q = frames.q_animated
    for k, r in runs.items():
        assert r.converged.all(), (k, r.warnings)
        assert r.position_error_m.max() <= 1e-5 and np.degrees(r.angle_error.max()) <= 0.01
    dist = {k: np.linalg.norm(r.q - ref_q, axis=1).mean() for k, r in runs.items()}
    its = {k: r.iterations.mean() for k, r in runs.items()}
    assert its[1] < its[2] < its[0]
    assert dist[0] < dist[2] < dist[1]


def test_solved_pose_takes_no_step_and_animated_start() -> None:
    rng = np.random.default_rng(5)
    chain, frames = _human_chain("LEFT_ARM", 10, rng)
    _, tp, tr = forward_kinematics(chain, frames, frames.anim_rot)
    res = solve_sequence(chain, frames, tp, tr, start="animated")
    assert res.converged.all() and (res.iterations == 0).all()
    np.testing.assert_allclose(res.local_rotations, frames.anim_rot, atol=1e-12)


def test_previous_start_and_single_frame() -> None:
    rng = np.random.default_rng(9)
    f = 40
    chain, frames = _human_chain("THORAX", f, rng)
    q = _random_q_inside(chain, frames, rng, f)
    _, tp, tr = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    res = solve_sequence(chain, frames, tp, tr, start="previous")
    assert res.converged.all()
    one = ChainFrames(*(np.asarray(a)[:1] for a in frames))
    r1 = solve_dls(chain, one, tp[0], tr[0])
    assert r1.converged[0] and r1.position_error_m[0] <= 1e-5


def test_hinge_limits_are_respected() -> None:
    rng = np.random.default_rng(2)
    f = 50
    chain, frames = _human_chain("LEFT_ARM", f, rng)
    lim = chain.limits.copy()
    lim[3] = [0.3, 0.6]
    q = _random_q_inside(chain, frames, rng, f)
    _, tp, _ = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    res = solve_sequence(chain, frames, tp, None, limits=lim)
    assert (res.q[:, 3] >= 0.3 - 1e-12).all() and (res.q[:, 3] <= 0.6 + 1e-12).all()
    assert np.isfinite(res.q).all()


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
    # (From far starts the undamped-in-centimetres loop is chaotic: rounding differences between any
    # two implementations grow without bound, so no 1e-9 comparison is meaningful there.)
    q0 = frames.q_animated.copy()
    for k in range(chain.n_joints):
        if chain.joint_types[k] == BALL:
            o = chain.dof_offsets[k]
            q0[:, o:o + 3] = matrix_to_euler(frames.anim_rot[:, k], "XYZ")
    q = q0 + rng.normal(0.0, 0.15, q0.shape)
    _, tp, tr = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q, mode="seed"))
    tr = tr if orient else None
    res = solve_sequence(chain, frames, tp, tr, mode="seed", start="animated", max_iterations=40)
    ref_q, ref_conv, ref_it = _reference_seed(chain, frames, tp, tr, q0, 0.1, 40, 1.0)
    assert ref_conv.mean() > 0.8
    np.testing.assert_allclose(res.q, ref_q, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(res.converged, ref_conv)
    np.testing.assert_array_equal(res.iterations, ref_it)


# ----------------------------------------------------------------------------- singular cases


@pytest.mark.parametrize("mode", ["robust", "seed"])
@pytest.mark.parametrize("case", ["straight", "on_shoulder", "far", "zero_bones"])
def test_singular_cases_are_finite_without_warnings(mode: str, case: str) -> None:
    rng = np.random.default_rng(4)
    f = 20
    chain, frames = _human_chain("THORAX" if case == "zero_bones" else "LEFT_ARM", f, rng,
                                 zero_bones=case == "zero_bones")
    q = np.zeros((f, chain.n_dof))
    if case == "straight":  # straight arm (hinges at the straight angle), target just inside the reach
        q[:, chain.dof_offsets[1]] = 0.0
    lr = local_rotations_from_q(chain, frames, q)
    world, tp, tr = forward_kinematics(chain, frames, lr)
    shoulder = world[:, 0, :3, 3]
    if case == "on_shoulder":
        tp = shoulder.copy()
    elif case == "far":
        tp = shoulder + np.array([5.0, 3.0, -2.0])
    elif case == "straight":
        tp = shoulder + 0.999 * (tp - shoulder)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            res = solve_sequence(chain, frames, tp, None if case != "zero_bones" else tr, mode=mode,
                                 start="rest" if case != "straight" else "animated", max_iterations=60)
    assert np.isfinite(res.q).all() and np.isfinite(res.local_rotations).all()
    assert np.isfinite(res.position_error).all()
    if case == "far":
        assert not res.converged.any()
        # stretched toward the target: the hand is on the shoulder-target line, at full reach
        _, p_end, _ = forward_kinematics(chain, frames, res.local_rotations)
        d = tp - shoulder
        v = p_end - shoulder
        cos = np.sum(d * v, axis=1) / (np.linalg.norm(d, axis=1) * np.linalg.norm(v, axis=1))
        if mode == "robust":
            assert cos.min() > 0.999
            assert res.warnings


# ----------------------------------------------------------------------------- validation


def test_bad_options_and_inputs_raise() -> None:
    rng = np.random.default_rng(0)
    chain, frames = _human_chain("LEFT_ARM", 3, rng)
    tp = np.zeros((3, 3))
    for kwargs, match in [({"damping": 0.0}, "damping must be"), ({"tolerance": -1.0}, "tolerance must be"),
                          ({"max_iterations": 0}, "max_iterations must be"), ({"mode": "fast"}, "mode must be"),
                          ({"start": "zero"}, "start must be"), ({"orientation_weight": -1}, "orientation_weight"),
                          ({"settle_iterations": -1}, "settle_iterations"),
                          ({"settle_iterations": 1.5}, "settle_iterations"),
                          ({"settle_iterations": True}, "settle_iterations")]:
        with pytest.raises(SolverError, match=match):
            solve_sequence(chain, frames, tp, **kwargs)
    bad = tp.copy()
    bad[1, 2] = np.nan
    with pytest.raises(SolverError, match="target_pos contains NaN"):
        solve_sequence(chain, frames, bad)
    pre = frames.pre.copy()
    pre[0, 1, 0, 3] = np.inf
    with pytest.raises(SolverError, match="pre contains NaN or inf"):
        solve_sequence(chain, frames._replace(pre=pre), tp)
    with pytest.raises(SolverError, match="end_offset"):
        solve_sequence(chain._replace(end_offset=np.array([0.0, np.nan, 0.0])), frames, tp)
    with pytest.raises(SolverError, match="shape"):
        solve_sequence(chain, frames, np.zeros((2, 3)))


# ----------------------------------------------------------------------------- round trip on real files

ROUND_TRIP_FILES = sorted(p.name for p in SHARED_BVH.glob("*.bvh")) if SHARED_BVH.exists() else []
MAX_FRAMES = 1200  # longer clips are subsampled with a constant stride (stated in the test id's docstring)


def _max_jumps(local: np.ndarray) -> np.ndarray:
    if len(local) < 2:
        return np.zeros(local.shape[1])
    return rotation_angle(local[:-1], local[1:]).max(axis=0)


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX"])
@pytest.mark.parametrize("name", ROUND_TRIP_FILES)
def test_round_trip_on_shared_files(name: str, kind: str) -> None:
    """Targets = the original hand path; IK joints start at the rest pose on every frame.

    Clips longer than 1200 frames are subsampled with the smallest integer stride that brings
    them to <= 1200 frames (the jump criterion compares against the original motion's jumps
    at the same stride).
    """
    from addon.core.bvh import load_bvh
    from addon.core.skeleton import guess_unit

    data = load_bvh(SHARED_BVH / name)
    sk, values = data.skeleton, data.motion.values
    stride = int(np.ceil(len(values) / MAX_FRAMES))
    values = values[::stride]
    _, metres = guess_unit(sk)
    model = chain_frames_from_motion(sk, values, None, kind)
    chain, frames = model.chain, model.frames
    _, tp, tr = forward_kinematics(chain, frames, frames.anim_rot)
    with np.errstate(all="raise"):
        res = solve_sequence(chain, frames, tp, tr if kind == "THORAX" else None, start="rest",
                             units_to_metres=metres)
    ok = res.position_error_m <= 1e-4
    if kind == "THORAX":
        ok &= np.degrees(res.angle_error) <= 0.05
    assert ok.mean() >= 0.99, f"{name} {kind}: {ok.mean():.4f} of frames tracked"
    jumps = _max_jumps(res.local_rotations)
    limit = 2.0 * _max_jumps(frames.anim_rot)
    assert np.all(jumps <= limit + 1e-9), f"{name} {kind}: jumps {np.degrees(jumps)} > {np.degrees(limit)} deg"


def test_heap_slack_is_set_for_batched_solves_and_restored(monkeypatch) -> None:
    """solve_sequence asks glibc for heap slack around each batched solve and puts the default back, also when
    the solve raises; a one-frame solve leaves malloc alone."""
    import addon.core.solver as solver_mod

    if sys.platform.startswith("linux") and solver_mod._MALLOPT is not None:  # glibc's: the default is accepted
        assert solver_mod._MALLOPT(-2, solver_mod._TOP_PAD_DEFAULT) == 1
    calls = []
    monkeypatch.setattr(solver_mod, "_MALLOPT", lambda param, value: calls.append((param, value)) or 1)
    rng = np.random.default_rng(3)
    chain, frames = _human_chain("LEFT_ARM", 6, rng)
    _, tp, tr = forward_kinematics(chain, frames, frames.anim_rot)
    solve_sequence(chain, frames, tp, tr)
    assert calls == [(-2, solver_mod._HEAP_SLACK), (-2, solver_mod._TOP_PAD_DEFAULT)]
    calls.clear()

    def boom(*args, **kwargs):
        raise MemoryError("injected")

    monkeypatch.setattr(solver_mod, "_robust_core", boom)
    with pytest.raises(MemoryError):
        solve_sequence(chain, frames, tp, tr)
    assert calls == [(-2, solver_mod._HEAP_SLACK), (-2, solver_mod._TOP_PAD_DEFAULT)]
    monkeypatch.undo()
    monkeypatch.setattr(solver_mod, "_MALLOPT", lambda param, value: calls.append((param, value)) or 1)
    calls.clear()
    one = ChainFrames(*(np.asarray(a)[:1] for a in frames))
    solve_dls(chain, one, tp[0], tr[0])
    assert calls == []


@pytest.mark.parametrize("kind,orient", [("THORAX", True), ("LEFT_ARM", False)])
def test_a_few_frames_are_solved_one_by_one_as_the_batch_would(kind: str, orient: bool, monkeypatch) -> None:
    """Up to _SINGLE_FRAMES frames (restarts of a few failures, continuity repairs) run the Python-float loop frame
    by frame: each frame's result is solve_dls's, and the batched loop on the same frames agrees with it."""
    import addon.core.solver as solver_mod

    rng = np.random.default_rng(31)
    f = solver_mod._SINGLE_FRAMES
    chain, frames = _human_chain(kind, f, rng)
    q = _random_q_inside(chain, frames, rng, f)
    _, tp, tr = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    tr = tr if orient else None
    few = solve_sequence(chain, frames, tp, tr, restarts=0, continuity_sweeps=0)
    for i in range(f):
        one = solve_dls(chain, ChainFrames(*(np.asarray(a)[i:i + 1] for a in frames)), tp[i],
                        None if tr is None else tr[i], restarts=0)
        # (to rounding: a one-frame solve computes its start rotations on Python floats, a batch in numpy)
        np.testing.assert_allclose(one.local_rotations[0], few.local_rotations[i], rtol=0, atol=1e-10)
        assert one.iterations[0] == few.iterations[i]
    monkeypatch.setattr(solver_mod, "_SINGLE_FRAMES", 0)
    batch = solve_sequence(chain, frames, tp, tr, restarts=0, continuity_sweeps=0)
    np.testing.assert_array_equal(batch.converged, few.converged)
    np.testing.assert_array_equal(batch.iterations, few.iterations)
    np.testing.assert_allclose(batch.local_rotations, few.local_rotations, atol=1e-9)


def test_unreachable_frames_stop_when_progress_stops(monkeypatch) -> None:
    """Targets 0.6 m out (half the frames unreachable): a frame whose E falls by less than PROGRESS_MIN over
    PROGRESS_WINDOW iterations stops, sooner than by lambda climbing to its cap, at the same residual."""
    import addon.core.single_frame as single_frame_mod
    import addon.core.solver as solver_mod

    rng = np.random.default_rng(41)
    chain, frames = _human_chain("THORAX", 200, rng)
    _, tp, tr = forward_kinematics(chain, frames, frames.anim_rot)
    far = tp + np.array([0.0, 0.0, 0.6])
    windowed = solve_sequence(chain, frames, far, tr, restarts=0, continuity_sweeps=0)
    for mod in (solver_mod, single_frame_mod):
        monkeypatch.setattr(mod, "PROGRESS_WINDOW", 10 ** 9)
    plain = solve_sequence(chain, frames, far, tr, restarts=0, continuity_sweeps=0)
    np.testing.assert_array_equal(windowed.converged, plain.converged)
    bad = ~plain.converged
    assert 20 <= bad.sum() <= 180
    assert windowed.iterations[bad].mean() < 0.9 * plain.iterations[bad].mean()
    np.testing.assert_allclose(windowed.position_error_m[bad], plain.position_error_m[bad], rtol=1e-3)
    assert windowed.position_error_m[~bad].max() <= 1e-5


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX"])
def test_targets_beyond_the_chains_length_get_no_restarts(kind: str) -> None:
    """A target farther from the chain's first joint than the chain is long cannot be reached from any start:
    such frames keep their first attempt once it has stopped on its own (stretched toward the target); the
    others still get restarts (test_singular_cases...[far-robust] covers a first attempt at the iteration limit)."""
    rng = np.random.default_rng(51)
    f = 40
    chain, frames = _human_chain(kind, f, rng)
    q = _random_q_inside(chain, frames, rng, f)
    world, tp, tr = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    first = world[:, 0, :3, 3]
    length = np.linalg.norm(np.asarray(frames.pre)[:, 1:, :3, 3], axis=-1).sum(axis=1) + np.linalg.norm(
        chain.end_offset)
    far = np.arange(f) % 2 == 0
    d = tp - first
    tp[far] = first[far] + d[far] / np.linalg.norm(d[far], axis=1)[:, None] * (length[far] + 0.05)[:, None]
    once = solve_sequence(chain, frames, tp, tr, start="rest", restarts=0)
    full = solve_sequence(chain, frames, tp, tr, start="rest")
    assert not full.converged[far].any()
    stopped = far & (once.iterations < 100)  # the first attempt stopped on its own (no progress)
    crept = far & ~stopped  # still creeping at the iteration limit
    assert stopped.sum() >= 5
    np.testing.assert_array_equal(full.iterations[stopped], once.iterations[stopped])
    # (to rounding: numpy's SIMD loops may round the last bit by where an array sits in memory)
    np.testing.assert_allclose(full.local_rotations[stopped], once.local_rotations[stopped], rtol=0, atol=1e-12)
    assert (full.iterations[crept] > once.iterations[crept]).all()
    assert full.converged[~far].all()  # (from the rest pose some of these needed restarts)
    assert (full.iterations[~far] > once.iterations[~far]).any()
    assert (full.position_error_m[far] >= 0.05 - 1e-9).all()  # the bound: no pose gets closer than the 5 cm gap
