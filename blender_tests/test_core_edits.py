# SPDX-License-Identifier: GPL-3.0-or-later
"""Edit windows: ramps, weights and the blended hand targets (pure numpy, no bpy)."""

from __future__ import annotations

import numpy as np
import pytest
from chain_cases import human_chain

from addon.core.edits import (
    EditWindow,
    active_runs,
    animated_hand,
    blend_targets,
    edit_weights,
    smoothstep,
    window_ramp,
)
from addon.core.errors import EditError, MocapIKError
from addon.core.solver import SolverOptions, solve_sequence
from addon.core.transforms import axis_angle_matrix, exp_so3, rotation_angle


def test_ramp_is_zero_on_the_edges_and_one_after_the_blends() -> None:
    w = EditWindow(120, 180, 10, 15)
    f = np.arange(100, 201, dtype=np.float64)
    r = window_ramp(w, f)
    assert (r[(f < 120) | (f > 180)] == 0.0).all()
    assert r[f == 120] == 0.0 and r[f == 180] == 0.0
    assert (r[(f >= 130) & (f <= 165)] == 1.0).all()
    assert ((r > 0) & (r < 1))[(f > 120) & (f < 130)].all() and ((r > 0) & (r < 1))[(f > 165) & (f < 180)].all()
    assert np.all(np.diff(r[(f >= 120) & (f <= 130)]) > 0) and np.all(np.diff(r[(f >= 165) & (f <= 180)]) < 0)


def test_ramp_is_c1() -> None:
    """The slope is 0 where the ramp meets 0 and 1 and continuous in between (finite differences on a fine grid)."""
    w = EditWindow(0.0, 40.0, 10.0, 15.0)
    h = 1e-3
    f = np.arange(-5.0, 45.0, h)
    slope = np.gradient(window_ramp(w, f), h)
    assert np.abs(np.diff(slope)).max() < 1e-3  # no jump in the slope anywhere
    for edge in (0.0, 10.0, 25.0, 40.0):
        assert abs(slope[np.argmin(np.abs(f - edge))]) < 1e-3, edge
    assert abs(slope.max() - 1.5 / 10.0) < 1e-3  # smoothstep's steepest slope: 1.5 per blend length


def test_hard_edges_and_a_single_frame_window() -> None:
    assert window_ramp(EditWindow(5, 8), np.arange(3, 11)).tolist() == [0, 0, 1, 1, 1, 1, 0, 0]
    assert window_ramp(EditWindow(5, 5), np.arange(4, 7)).tolist() == [0, 1, 0]
    assert smoothstep(np.array([-1.0, 0.0, 0.5, 1.0, 2.0])).tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]


def test_influence_scales_the_ramp_and_is_clipped() -> None:
    windows = [EditWindow(0, 20, 5, 5), EditWindow(10, 30)]
    f = np.arange(0, 31, dtype=np.float64)
    influence = np.stack([np.full(31, 0.5), np.linspace(-1.0, 2.0, 31)])
    w = edit_weights(windows, influence, f)
    np.testing.assert_allclose(w[0], 0.5 * window_ramp(windows[0], f))
    np.testing.assert_allclose(w[1], np.clip(influence[1], 0, 1) * window_ramp(windows[1], f))
    np.testing.assert_array_equal(edit_weights(windows, [1.0, 1.0], f)[0], window_ramp(windows[0], f))


@pytest.mark.parametrize("window,match", [
    (EditWindow(10, 5), "before it starts"), (EditWindow(0, 10, -1, 0), ">= 0"),
    (EditWindow(0, 10, 6, 5), "longer than the window"), (EditWindow(0, float("nan")), "finite")])
def test_bad_windows_raise_typed_errors(window, match) -> None:
    with pytest.raises(EditError, match=match):
        window.check("pin")
    assert issubclass(EditError, MocapIKError)
    assert EditWindow(0, 10, 5, 5).check() == EditWindow(0, 10, 5, 5)


def _rig(f: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    hand_pos = rng.normal(size=(f, 3))
    hand_rot = exp_so3(rng.normal(size=(f, 3)))
    return rng, hand_pos, hand_rot


def test_zero_weight_keeps_the_original_hand_exactly() -> None:
    rng, hp, hr = _rig(12)
    ep, er = rng.normal(size=(2, 12, 3)), exp_so3(rng.normal(size=(2, 12, 3)))
    pos, rot = blend_targets(hp, hr, ep, er, np.zeros((2, 12)), [True, False])
    np.testing.assert_array_equal(pos, hp)
    np.testing.assert_array_equal(rot, hr)


def test_full_weight_reaches_the_target_and_half_weight_is_halfway() -> None:
    rng, hp, hr = _rig(8)
    ep, er = rng.normal(size=(1, 8, 3)), exp_so3(rng.normal(size=(1, 8, 3)))
    pos, rot = blend_targets(hp, hr, ep, er, np.ones((1, 8)), [True])
    np.testing.assert_allclose(pos, ep[0], atol=1e-12)
    assert rotation_angle(rot, er[0]).max() < 1e-9
    pos, rot = blend_targets(hp, hr, ep, er, np.full((1, 8), 0.5), [True])
    np.testing.assert_allclose(pos, 0.5 * (hp + ep[0]), atol=1e-12)
    whole = rotation_angle(hr, er[0])
    np.testing.assert_allclose(rotation_angle(hr, rot), 0.5 * whole, atol=1e-9)  # on the geodesic, halfway
    np.testing.assert_allclose(rotation_angle(rot, er[0]), 0.5 * whole, atol=1e-9)
    _pos, rot_off = blend_targets(hp, hr, ep, er, np.ones((1, 8)), [False])  # position-only edit
    np.testing.assert_array_equal(rot_off, hr)


def test_a_later_edit_is_applied_on_top_of_an_earlier_one() -> None:
    hp = np.zeros((3, 3))
    hr = np.broadcast_to(np.eye(3), (3, 3, 3))
    ep = np.array([np.tile([1.0, 0.0, 0.0], (3, 1)), np.tile([0.0, 1.0, 0.0], (3, 1))])
    er = np.array([np.broadcast_to(axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 1.0), (3, 3, 3)),
                   np.broadcast_to(axis_angle_matrix(np.array([1.0, 0.0, 0.0]), 1.0), (3, 3, 3))])
    w = np.array([[1.0, 1.0, 0.5], [1.0, 0.5, 0.5]])
    pos, rot = blend_targets(hp, hr, ep, er, w, [True, True])
    np.testing.assert_allclose(pos[0], [0.0, 1.0, 0.0])  # the later edit at weight 1 wins
    np.testing.assert_allclose(pos[1], [0.5, 0.5, 0.0])  # halfway from the first edit's target to the second's
    np.testing.assert_allclose(pos[2], [0.25, 0.5, 0.0])
    assert rotation_angle(rot[0], er[1, 0]) < 1e-12
    # the other order gives the other result: order matters, and is the list order
    pos_swapped, _ = blend_targets(hp, hr, ep[::-1], er[::-1], w[::-1], [True, True])
    np.testing.assert_allclose(pos_swapped[0], [1.0, 0.0, 0.0])


def test_active_runs() -> None:
    assert active_runs(np.array([0, 1, 1, 0, 0, 1, 0, 1, 1], dtype=bool)) == [(1, 3), (5, 6), (7, 9)]
    assert active_runs(np.zeros(4, dtype=bool)) == []
    assert active_runs(np.ones(3, dtype=bool)) == [(0, 3)]


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX"])
def test_the_animated_hand_as_target_gives_back_the_animated_pose(kind: str) -> None:
    """What bake_edits relies on where the weight is 0 inside a run: the solver stays on the original pose."""
    rng = np.random.default_rng(5)
    chain, frames = human_chain(kind, 40, rng)
    pos, rot = animated_hand(chain, frames)
    opts = SolverOptions(tolerance=1e-7, angle_tolerance=1e-7)
    res = solve_sequence(chain, frames, pos, rot if kind == "THORAX" else None, opts)
    assert res.converged.all()
    np.testing.assert_allclose(res.local_rotations, frames.anim_rot, atol=1e-5)
