# SPDX-License-Identifier: GPL-3.0-or-later
"""Fuzz tests of the DLS IK solver (numpy only: this file never imports bpy).

A fixed number of cases per property with a fixed seed (``derandomize=True``);
``tools/fuzz.py --minutes N`` runs the same properties with a random seed. Strategies and
checks live in ``fuzz_solver_strategies.py``; every check recomputes forward kinematics
independently of the solver from the returned ``q``.
"""

from __future__ import annotations

import pytest

hypothesis = pytest.importorskip("hypothesis")

import fuzz_solver_strategies as fss  # noqa: E402
import fuzz_strategies as fs  # noqa: E402
import numpy as np  # noqa: E402
from hypothesis import given  # noqa: E402

from addon.core.chain import BALL, HINGE  # noqa: E402


def ci_settings(name: str):
    """Hypothesis settings for CI: the property's fixed case count and deadline, fixed seed."""
    prop = fss.SOLVER_PROPERTIES_BY_NAME[name]
    return fs.fuzz_settings(prop, prop.ci_examples, derandomize=True)


@ci_settings("solver_clip")
@given(fss.solver_cases(mode="clip"))
def test_fuzz_solver_clip(case: fss.SolverCase) -> None:
    """Whole Clip on random chains and targets: finite, limits held, convergence flags true to FK."""
    fss.check_solver(case)


@ci_settings("solver_clip_straight_arm")
@given(fss.solver_cases(mode="clip", straight=True))
def test_fuzz_solver_clip_straight_arm(case: fss.SolverCase) -> None:
    """Whole Clip on straight (singular) chains, targets at and beyond full reach included."""
    fss.check_solver(case)


@ci_settings("solver_seed")
@given(fss.solver_cases(mode="seed"))
def test_fuzz_solver_seed(case: fss.SolverCase) -> None:
    """Seed mode (the write-up's loop): finite, convergence flags follow its stopping rule."""
    fss.check_solver(case)


@ci_settings("solver_bad_inputs")
@given(fss.bad_cases())
def test_fuzz_solver_bad_inputs(bad: fss.BadCase) -> None:
    """NaN/inf targets, options out of range and wrong shapes raise SolverError, nothing else."""
    fss.check_bad_input(bad)


def test_fuzz_solver_independent_fk_matches_a_hand_example() -> None:
    """The fuzz's own FK: a 2-joint planar arm at a known pose."""
    from addon.core.chain import make_chain_frames

    pre = np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    pre[0, 1, :3, 3] = [0.0, 1.0, 0.0]
    anim = np.broadcast_to(np.eye(3), (1, 2, 3, 3)).copy()
    chain, frames = make_chain_frames(np.eye(4)[None], pre, anim, np.array([0.0, 1.0, 0.0]), [BALL, HINGE],
                                      hinge_axes={1: np.array([0.0, 0.0, 1.0])})
    q = np.array([[0.0, 0.0, np.pi / 2, np.pi / 2]])  # ball: 90 deg about z; hinge: 90 deg about z
    _, end, _ = fss.chain_fk(chain, frames, fss.locals_from_q(chain, frames, q, "rotvec"))
    np.testing.assert_allclose(end[0], [-1.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(fss.euler_xyz(np.array([0.3, 0.0, 0.0])), fss.rodrigues(np.eye(3)[0], 0.3))
    assert chain.joint_types == (BALL, HINGE) and HINGE


# ---------------------------------------------------------------------------------------------
# Regressions found by the fuzz


def test_fuzz_regression_single_frame_singular_tiny_damping() -> None:
    """A straight two-ball arm, one frame, damping 1e-6, orientation weight 0: finite result, no ValueError.

    Found by the straight-arm fuzz of the earlier robust solver: the one-frame fast path's Cholesky got a numerically
    singular system (damping at its floor, 1e-12), returned inf/NaN, and ``math.sin(inf)``
    raised ``ValueError: math domain error`` (the batched path rejects such a step instead). The whole-clip
    solver met it only to 9e-5 in 10 iterations (rejected steps through the singular pose) until its polish got a
    trust region (max_step); E never rises on the way.
    """
    from addon.core.chain import make_chain_frames
    from addon.core.solver import SolverOptions, solve_sequence

    pre = np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    pre[0, 0, :3, 3] = [0.0, -0.7, 0.0]
    pre[0, 1, :3, 3] = [0.0, -0.4, 0.0]
    chain, frames = make_chain_frames(np.eye(4)[None], pre, np.broadcast_to(np.eye(3), (1, 2, 3, 3)).copy(),
                                      np.array([0.0, -0.25, 0.0]), [BALL, BALL])
    tp = np.array([[0.2691750847564609, -1.1937377198599146, 0.05289112606586071]])
    tr = np.array([[[-0.7496461123706535, -0.6336475058607044, 0.1911061080239834],
                    [0.3652946857856034, -0.15535032798796578, 0.9178377133953632],
                    [-0.5518971813158344, 0.7578635193163346, 0.3479258359839016]]])
    res = solve_sequence(chain, frames, tp, tr, SolverOptions(damping=1e-6, tolerance=1e-7, max_iterations=10,
                                                              orientation_weight=0.0))
    assert np.isfinite(res.q).all() and np.isfinite(res.position_error).all()
    assert res.position_error[0] < 1e-6  # the position is reachable; the unweighted rotation is not asked for
    np.testing.assert_array_less(np.diff(res.energy), 1e-18)
