# SPDX-License-Identifier: GPL-3.0-or-later
"""The whole-clip solver (``mode="clip"``, :mod:`addon.core.whole_clip`): its block-tridiagonal solve, its energy's
gradient, an energy that never rises, and the paths it gives on smooth, rest-start and out-of-reach clips."""

from __future__ import annotations

import numpy as np
import pytest
from chain_cases import human_chain, max_jump_deg, sweep_case, targets_of
from fuzz_solver_strategies import locals_from_q

from addon.core import whole_clip as wc
from addon.core.chain import BALL, ChainFrames
from addon.core.errors import SolverError
from addon.core.kernel import _Kernel, _reference, _state_from_q, _Task, block_tridiagonal_solve, spd_solve
from addon.core.kinematics import chain_arrays
from addon.core.solver import SolverOptions, solve_sequence
from addon.core.transforms import rotation_angle


@pytest.mark.parametrize("batch", [3, 300])
@pytest.mark.parametrize("rhs", [1, 17])
def test_spd_solve_matches_lapack_and_gives_nan_only_where_a_system_is_singular(batch: int, rhs: int) -> None:
    """``spd_solve`` agrees with ``np.linalg.solve``; a singular system gives NaN, the others their answer."""
    rng = np.random.default_rng(batch + rhs)
    a = rng.normal(size=(batch, 8, 8))
    m = a @ np.swapaxes(a, 1, 2) + 0.5 * np.eye(8)
    b = rng.normal(size=(batch, 8, rhs))
    np.testing.assert_allclose(spd_solve(m, b), np.linalg.solve(m, b), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(spd_solve(m, b[..., 0]), np.linalg.solve(m, b)[..., 0], rtol=1e-9, atol=1e-9)
    m[1] = 0.0
    x = spd_solve(m, b)
    assert not np.isfinite(x[1]).any()
    keep = np.arange(batch) != 1
    np.testing.assert_allclose(x[keep], np.linalg.solve(m[keep], b[keep]), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("f", [1, 2, 3, 7, 16, 33, 100, 101])
def test_block_cyclic_reduction_matches_the_dense_solve(f: int) -> None:
    rng = np.random.default_rng(f)
    n = 8
    diag = np.empty((f, n, n))
    sub = rng.normal(0.0, 0.4, (max(f - 1, 0), n, n))
    dense = np.zeros((f * n, f * n))
    for i in range(f):
        m = rng.normal(size=(n, n))
        diag[i] = m @ m.T + 4.0 * np.eye(n)
        dense[i * n:(i + 1) * n, i * n:(i + 1) * n] = diag[i]
    for i in range(f - 1):
        dense[(i + 1) * n:(i + 2) * n, i * n:(i + 1) * n] = sub[i]
        dense[i * n:(i + 1) * n, (i + 1) * n:(i + 2) * n] = sub[i].T
    b = rng.normal(size=(f, n))
    x = block_tridiagonal_solve(diag, sub, b)
    np.testing.assert_allclose(x.ravel(), np.linalg.solve(dense, b.ravel()), atol=1e-10)


def _problem(kind: str, f: int = 40, orient: bool = True):
    rng = np.random.default_rng(5)
    chain, frames = human_chain(kind, f, rng)
    t = np.linspace(0.0, 1.0, f)[:, None]
    q = frames.q_animated + 0.4 * np.sin(2 * np.pi * t + rng.uniform(0, 6, chain.n_dof))
    tp, tr = targets_of(chain, frames, q)
    k = _Kernel(chain, SolverOptions(), orient)
    task = _Task(chain_arrays(chain, frames, 1.0), tp, tr if orient else None, np.full(f, 1e-5), wo=np.ones(f))
    p = wc._Problem(task, _reference(k, frames), wc.NEAR_WEIGHT ** 2, np.full(f - 1, 0.05 ** 2), np.full(f, np.inf),
                    np.zeros(f, dtype=bool), 1e-4)
    return k, p, rng


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", False), ("THORAX", True)])
def test_the_gauss_newton_right_hand_side_is_half_the_energys_descent(kind: str, orient: bool) -> None:
    """``rhs = -1/2 dE/dd``, checked by central differences of E (the energy the steps are accepted on)."""
    k, p, rng = _problem(kind, orient=orient)
    d = rng.normal(0.0, 0.2, (len(p.task.tp), k.chain.n_dof))
    d = k.clip(p.ref, d)
    inside = np.ones(d.shape, dtype=bool)
    inside[:, k.hinge_cols] = (p.ref.theta + d[:, k.hinge_cols] > k.lo + 1e-3) & \
        (p.ref.theta + d[:, k.hinge_cols] < k.hi - 1e-3)

    def energy(x):
        own, sm, _ev = wc._energy(k, p, x)
        return own.sum() + sm.sum()

    # the speed limit on too, below the turns of d so that it holds on many frames
    turn = k.difference(p.ref.take(np.arange(len(d) - 1)), p.ref.take(np.arange(1, len(d))))
    p = p._replace(speed=0.15, turn=turn)
    assert (wc._speeds(k, turn + d[1:] - d[:-1]) > 0.15).mean() > 0.3
    _own, _sm, ev = wc._energy(k, p, d)
    _h, rhs, _sub, _metric = wc._normal_equations(k, p, d, ev)
    h = 1e-6
    checked = 0
    for fr, i in [(0, 0), (3, 1), (10, 2), (20, k.chain.n_dof - 1), (39, k.chain.n_dof - 2), (25, 4)]:
        if not inside[fr, i]:  # (at a hinge limit E has no two-sided derivative)
            continue
        checked += 1
        up, dn = d.copy(), d.copy()
        up[fr, i] += h
        dn[fr, i] -= h
        fd = (energy(up) - energy(dn)) / (2 * h)
        assert fd == pytest.approx(-2.0 * rhs[fr, i], rel=1e-4, abs=1e-9), (fr, i)
    assert checked >= 3


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", False), ("LEFT_ARM", True), ("THORAX", True)])
def test_the_energy_never_rises_over_the_iterations(kind: str, orient: bool) -> None:
    k, p, rng = _problem(kind, orient=orient)
    d0 = k.clip(p.ref, rng.normal(0.0, 0.5, (len(p.task.tp), k.chain.n_dof)))
    _d, it, _conv, history = wc._minimise(k, p, d0, 0.1, 60, 1e-6)
    e = np.array(history)
    assert it > 1 and e[-1] < e[0]
    assert (np.diff(e) <= 1e-15 * e[:-1]).all(), e


@pytest.mark.parametrize("meet", [False, True])
def test_a_solve_goes_on_with_its_moving_frames_alone_on_the_whole_clips_energy(monkeypatch, meet: bool) -> None:
    """In a limit solve (``meet``), once half the frames are done the rest are solved alone (their neighbours held):
    the energies it records are still the whole clip's, they never rise, and the frames that were done are left
    exactly as they were. A regularised solve goes on with every frame (its redundant joints settle together)."""
    k, p, rng = _problem("THORAX", f=120, orient=True)
    # (a weak coupling, within which frames meet their targets to a millimetre)
    p = p._replace(near=0.0, smooth=np.full(119, 1e-4), task=p.task._replace(tol=np.full(120, 1e-3)), atol=1e-2)
    solved, _it, conv, _h = wc._minimise(k, p, np.zeros((120, k.chain.n_dof)), 0.1, 60, 1e-9)
    assert conv[:70].sum() >= 60
    d0 = solved.copy()
    d0[70:] += rng.normal(0.0, 0.2, (50, k.chain.n_dof))  # (the first 70 frames are done)
    d0 = k.clip(p.ref, d0)
    moving, before = [], []
    original = wc._minimise_active

    def spy(k_, p_, d_, *args):
        moving.append(args[2].copy())
        before.append(d_.copy())
        return original(k_, p_, d_, *args)

    monkeypatch.setattr(wc, "_minimise_active", spy)
    d, _it, conv, history = wc._minimise(k, p, d0, 0.1, 60, 1e-6, meet=meet)
    if not meet:
        assert not moving
        return
    assert moving and moving[0].sum() * 2 <= len(d0)
    own, sm, ev = wc._energy(k, p, d)
    assert history[-1] == pytest.approx(float(own.sum() + sm.sum()), rel=1e-9)
    e = np.array(history)
    assert (np.diff(e) <= 1e-15 * e[:-1]).all(), e
    held = ~moving[0]
    held[1:] &= ~moving[0][:-1]
    held[:-1] &= ~moving[0][1:]
    assert held.any() and np.array_equal(d[held], before[0][held])
    np.testing.assert_array_equal(conv, wc._converged(p, ev))


@pytest.mark.parametrize("kind,orient", [("LEFT_ARM", False), ("THORAX", True), ("THORAX", False)])
def test_a_rest_start_follows_a_smooth_path_smoothly_and_meets_it(kind: str, orient: bool) -> None:
    chain, frames, tp, tr, q = sweep_case(kind)
    ref = max_jump_deg(locals_from_q(chain, frames, q, "rotvec"))
    res = solve_sequence(chain, frames, tp, tr if orient else None, SolverOptions(mode="clip", start="rest"))
    assert res.converged.mean() >= 0.99, res.warnings
    assert max_jump_deg(res.local_rotations) <= 2.0 * ref
    assert res.energy is not None and (np.diff(res.energy) <= 1e-15 * res.energy[:-1]).all()


def test_out_of_reach_is_reported_and_max_lean_bounds_the_thorax() -> None:
    rng = np.random.default_rng(2)
    f = 120
    chain, frames = human_chain("THORAX", f, rng)
    frames = ChainFrames(*(np.broadcast_to(np.asarray(a)[:1], np.shape(a)).copy() for a in frames))
    tp, tr = targets_of(chain, frames, np.asarray(frames.q_animated))
    far = tp + np.array([0.0, -1.5, 0.0]) * np.sin(np.linspace(0, np.pi, f))[:, None]
    # (the soft reach fading over 24 frames, 0.25 s at 96 fps: Max Lean's bound rises only as that fade falls)
    res = solve_sequence(chain, frames, far, None, SolverOptions(mode="clip", lean_limit=np.radians(20.0),
                                                                 reach_window=24))
    assert (~res.reachable).any()
    assert any("out of reach" in w for w in res.warnings), res.warnings
    k = _Kernel(chain, SolverOptions(), False)
    lean = rotation_angle(_reference(k, frames).ball[:, 0], _state_from_q(k, res.q).ball[:, 0])
    assert np.degrees(lean).max() <= 20.0 + 1e-6
    assert not np.isnan(res.q).any()
    # never farther from the target than the motion's own pose is at its farthest (the overreach round trip's rule)
    assert res.position_error.max() <= np.linalg.norm(far - tp, axis=1).max()


def test_chunks_continue_from_the_given_first_frame_and_influence_blends_in_joint_space() -> None:
    chain, frames, tp, tr, q = sweep_case("LEFT_ARM", 60)
    opts = SolverOptions(mode="clip", start="rest")
    whole = solve_sequence(chain, frames, tp, None, opts)
    tail = ChainFrames(*(np.asarray(a)[29:] for a in frames))
    part = solve_sequence(chain, tail, tp[29:], None, opts, first=whole.q[29])
    np.testing.assert_allclose(part.q[0], whole.q[29], atol=1e-12)
    assert part.converged[1:].all()
    w = np.linspace(0.0, 1.0, 60)
    blended = solve_sequence(chain, frames, tp, None, SolverOptions(mode="clip"), influence=w)
    np.testing.assert_allclose(blended.q[0], np.asarray(frames.q_animated)[0], atol=1e-9)  # weight 0: the motion
    assert blended.converged[-1]  # weight 1: the solve
    with pytest.raises(SolverError, match="influence"):  # the seed loop has no joint-space blend
        solve_sequence(chain, frames, tp, None, SolverOptions(mode="seed"), influence=w)


def test_a_solve_runs_numpy_blas_on_one_thread_and_gives_its_threads_back(monkeypatch: pytest.MonkeyPatch) -> None:
    """``core.blas.one_thread`` around the solve: OpenBLAS on one thread inside it, its own count after, also when the
    solve raises (skipped only where this numpy has no OpenBLAS to set)."""
    from addon.core import blas
    from addon.core import solver as solver_module

    controls = blas._thread_controls()
    if not controls:
        pytest.skip("this numpy's BLAS is not an OpenBLAS")
    get, put = controls[0]
    before = get()
    put(2)
    seen = []
    try:
        def fake(*_a, **_kw):
            seen.append(get())
            raise SolverError("stop")

        monkeypatch.setattr(solver_module, "solve_clip", fake)
        chain, frames = human_chain("THORAX", 4, np.random.default_rng(1))
        tp, tr = targets_of(chain, frames, frames.q_animated)
        with pytest.raises(SolverError):
            solve_sequence(chain, frames, tp, tr)
        assert seen == [1]
        assert get() == 2
    finally:
        put(before)


@pytest.mark.parametrize("kind", ["THORAX", "LEFT_ARM"])
@pytest.mark.parametrize("limits", [(-0.1, 2.6), (0.6, 1.2), (-np.pi, np.pi)])
def test_the_reach_is_the_longest_the_hinges_allow(kind: str, limits: tuple[float, float]) -> None:
    """``reach._reach_length`` (the last hinge on a grid, the one before it in closed form) against a dense grid over
    both hinges of the chain's own forward kinematics: never shorter, at most its stated slack longer."""
    from addon.core.kinematics import forward_kinematics, local_rotations
    from addon.core.reach import _reach_length

    chain, frames = human_chain(kind, 6, np.random.default_rng(3))
    lim = np.array(chain.limits, dtype=np.float64)
    lim[[i for i, t in enumerate(np.repeat(chain.joint_types, [3 if t == BALL else 1 for t in chain.joint_types]))
         if t != BALL]] = limits
    chain = chain._replace(limits=lim)
    k = _Kernel(chain, SolverOptions(), False)
    arrays = chain_arrays(chain, frames, 1.0)
    reach = _reach_length(k, arrays)
    grid = np.linspace(*limits, 181)
    t1, t2 = (g.ravel() for g in np.meshgrid(grid, grid))
    best = np.zeros(len(reach))
    for f in range(len(reach)):
        arr = arrays.take(np.full(len(t1), f))
        ball = np.broadcast_to(np.eye(3), (len(t1), len(k.balls), 3, 3))
        pose = forward_kinematics(arr, local_rotations(chain, arr, ball, np.stack([t1, t2], axis=1)))
        last_ball = pose.pos[:, k.balls[-1]]
        balls_before = np.linalg.norm(arrays.pre_p[f, 1:k.balls[-1] + 1], axis=-1).sum()
        best[f] = balls_before + np.linalg.norm(pose.end - last_ball, axis=1).max()
    assert (reach >= best * (1.0 - 1e-9)).all()
    assert (reach <= best * (1.0 + 2e-4)).all()


@pytest.mark.parametrize("kind", ["THORAX", "LEFT_ARM"])
def test_forward_kinematics_is_the_same_on_rows_of_frames(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Forward kinematics (and ``times_constant``) multiply 3x3 matrices with ``matmul`` for few problems and entry
    by entry over the problems for many (``ROW_PRODUCTS``): both give the same poses."""
    from addon.core import kinematics
    from addon.core.transforms import exp_so3

    chain, frames = human_chain(kind, 30, np.random.default_rng(4))
    arrays = chain_arrays(chain, frames, 1.0)
    local = exp_so3(np.random.default_rng(5).normal(size=(30, chain.n_joints, 3)))
    poses = []
    for threshold in (10 ** 9, 1):
        monkeypatch.setattr(kinematics, "ROW_PRODUCTS", threshold)
        poses.append(kinematics.forward_kinematics(arrays, local))
    for a, b in zip(*poses):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    monkeypatch.setattr(kinematics, "ROW_PRODUCTS", 1)
    other = exp_so3(np.random.default_rng(6).normal(size=(30, chain.n_joints, 3)))
    for _ in range(2):  # (the second time from the cached rows of ``local``)
        np.testing.assert_allclose(kinematics.times_constant(local, other), local @ other, rtol=0, atol=1e-12)


def test_hinge_rotations_from_their_precomputed_terms_and_no_cache_after_a_solve() -> None:
    """``local_rotations`` builds a hinge's ``fixed @ Rot(a, t)`` from ``fixed [a]x`` and ``fixed [a]x^2`` computed
    once a solve; it equals the product, and a solve releases what it cached."""
    from addon.core import kinematics
    from addon.core.transforms import axis_angle_matrix, exp_so3

    chain, frames = human_chain("THORAX", 12, np.random.default_rng(6))
    arrays = chain_arrays(chain, frames, 1.0)
    rng = np.random.default_rng(7)
    ball = exp_so3(rng.normal(size=(12, 2, 3)))
    theta = rng.uniform(-1.0, 2.0, (12, 2))
    local = kinematics.local_rotations(chain, arrays, ball, theta)
    for h, k in enumerate((2, 3)):
        product = arrays.fixed[:, k] @ axis_angle_matrix(chain.hinge_axes[k], theta[:, h])
        np.testing.assert_allclose(local[:, k], product, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(local[:, :2], ball)
    assert "hinge terms" in kinematics._derived
    tp, tr = targets_of(chain, frames, frames.q_animated)
    solve_sequence(chain, frames, tp, tr)
    assert not kinematics._derived
