# SPDX-License-Identifier: GPL-3.0-or-later
"""The one-frame solve on Python floats (``core.single_frame``) equals ``solve_sequence`` on the same frame.

Pure numpy: random one-frame chains in the shape the Blender layer builds (an optional fixed
clavicle before the IK joints; balls, then the elbow and wrist hinges with stored axes and limits).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from addon.core import OneFrameChain, one_frame_arrays, one_frame_chain, solve_one_frame, solve_sequence
from addon.core.chain import make_chain_frames
from addon.core.solver import forward_kinematics, local_rotations_from_q
from addon.core.transforms import rotation_log


def _rotation(rng: np.random.Generator, scale: float = math.pi) -> np.ndarray:
    v = rng.normal(size=3)
    v *= rng.uniform(0.0, scale) / np.linalg.norm(v)
    t = np.linalg.norm(v)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]]) / t
    return np.eye(3) + math.sin(t) * k + (1.0 - math.cos(t)) * k @ k


def _affine(rng: np.random.Generator, rot_scale: float, t_scale: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _rotation(rng, rot_scale)
    m[:3, 3] = rng.normal(size=3) * t_scale
    return m


def _flat(m: np.ndarray) -> list[float]:
    return m.reshape(16).tolist()


def _problem(rng: np.random.Generator, kind: str) -> tuple[OneFrameChain, list[str]]:
    """A random chain: THORAX (clavicle fixed, shoulder and ... balls) or LEFT_ARM (one ball, two hinges)."""
    ik = [False, True, True, True, True] if kind == "THORAX" else [True, True, True]
    rests, acc = [], _affine(rng, math.pi, 0.2)
    for _ in ik:
        acc = acc @ _affine(rng, 0.5, 0.25)
        rests.append(_flat(acc))
    basis = [_flat(_affine(rng, 0.6, 0.01)) for _ in ik]
    world = _affine(rng, math.pi, 1.0)
    world[:3, :3] *= 1.3  # an object scale (kept in the base; bone rotations have none)
    base_pose = _flat(_affine(rng, 0.5, 0.3)) if rng.random() < 0.5 else None
    parent = _flat(_affine(rng, 0.5, 0.3)) if base_pose is not None else None
    axes = [rng.normal(size=3).tolist(), rng.normal(size=3).tolist()]
    limits = [(-0.3, 2.6), (-1.2, 1.2)]
    one = one_frame_chain(_flat(world), base_pose, rests, parent, basis, ik, axes, limits, (0.0, 0.28, 0.0))
    assert one is not None
    return one, [f"j{k}" for k in range(sum(ik))]


def _target(rng: np.random.Generator, one: OneFrameChain, names: list[str]) -> np.ndarray:
    """A reachable target: the hand of the animated pose moved a little (``(4, 4)``)."""
    chain, frames = one_frame_arrays(one, names)
    q = frames.q_animated + rng.normal(size=frames.q_animated.shape) * 0.15
    _, p_end, r_end = forward_kinematics(chain, frames, local_rotations_from_q(chain, frames, q))
    m = np.eye(4)
    m[:3, :3] = r_end[0] * 0.5  # a target scale, divided out by both solvers
    m[:3, 3] = p_end[0]
    return m


@pytest.mark.parametrize("kind", ["THORAX", "LEFT_ARM"])
@pytest.mark.parametrize("use_orientation", [False, True])
@pytest.mark.parametrize("use_limits", [False, True])
def test_solve_one_frame_equals_solve_sequence(kind, use_orientation, use_limits):
    rng = np.random.default_rng([7, len(kind), use_orientation, use_limits])
    solved = 0
    for case in range(25):
        one, names = _problem(rng, kind)
        target = _target(rng, one, names)
        units = float(rng.choice([1.0, 0.01]))
        opts = dict(units_to_metres=units, tolerance=1e-5 * units)
        got = solve_one_frame(one, _flat(target), use_orientation=use_orientation, use_limits=use_limits, **opts)
        chain, frames = one_frame_arrays(one, names)
        rot = target[None, :3, :3] / np.linalg.norm(target[None, :3, :3], axis=-2, keepdims=True)
        extra = {} if use_limits else {"limits": np.tile([-np.inf, np.inf], (chain.n_dof, 1))}
        ref = solve_sequence(chain, frames, target[None, :3, 3], rot if use_orientation else None, **opts, **extra)
        if got is None:  # not converged on the first attempt: solve_sequence's restarts take over
            continue
        solved += 1
        assert ref.converged[0], f"case {case}"
        assert got.iterations == ref.iterations[0], f"case {case}"
        np.testing.assert_allclose(np.array(got.local_rotations).reshape(-1, 3, 3), ref.local_rotations[0],
                                   atol=1e-12, err_msg=f"case {case}")
        assert got.position_error == pytest.approx(ref.position_error[0], abs=1e-12)
        assert got.angle_error == pytest.approx(ref.angle_error[0], abs=1e-12)
    assert solved >= 15


@pytest.mark.parametrize("kind", ["THORAX", "LEFT_ARM"])
def test_one_frame_chain_matches_make_chain_frames(kind):
    """The swing-twist split and rotation vectors equal ``make_chain_frames`` with the same axes and limits."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        one, names = _problem(rng, kind)
        chain, frames = one_frame_arrays(one, names)
        n = chain.n_joints
        ref_chain, ref = make_chain_frames(frames.base_to_world, frames.pre, frames.anim_rot, chain.end_offset,
                                           chain.joint_types, names=tuple(names),
                                           hinge_axes={n - 2: chain.hinge_axes[n - 2], n - 1: chain.hinge_axes[n - 1]},
                                           limits=chain.limits)
        np.testing.assert_allclose(frames.fixed_rot, ref.fixed_rot, atol=1e-12)
        np.testing.assert_allclose(frames.q_animated, ref.q_animated, atol=1e-12)
        np.testing.assert_allclose(ref_chain.hinge_axes, chain.hinge_axes, atol=1e-12)
        for k in range(n - 2):  # the balls' rotation vectors are the animated rotations' logs
            np.testing.assert_allclose(frames.q_animated[0, 3 * k:3 * k + 3], rotation_log(frames.anim_rot[0, k]),
                                       atol=1e-12)


def test_defaults_are_solve_sequence_defaults():
    """solve_one_frame stands for solve_sequence's first attempt: the same option defaults."""
    ours = solve_one_frame.__kwdefaults__
    theirs = solve_sequence.__kwdefaults__
    for name, value in ours.items():
        if name not in ("use_orientation", "use_limits"):
            assert theirs[name] == value, name
    assert theirs["start"] == "animated" and theirs["reference"] is None


def test_declines_what_solve_sequence_must_handle():
    rng = np.random.default_rng(5)
    one, names = _problem(rng, "LEFT_ARM")
    target = _flat(_target(rng, one, names))
    assert solve_one_frame(one, target, mode="seed") is None
    assert solve_one_frame(one, target, damping=0.0) is None  # solve_sequence raises the SolverError
    assert solve_one_frame(one, target, max_iterations=0) is None
    assert solve_one_frame(one, [math.nan] + target[1:]) is None
    bad = one._replace(limits=((1.0, 0.0), one.limits[1]))
    assert solve_one_frame(bad, target) is None
    eye = _flat(np.eye(4))
    assert one_frame_chain([math.nan] + eye[1:], None, [eye] * 3, None, [eye] * 3, [True] * 3,
                           [(1.0, 0.0, 0.0)] * 2, [(-1.0, 1.0)] * 2, (0.0, 1.0, 0.0)) is None
    assert one_frame_chain(eye, None, [eye], None, [eye], [True], [(1.0, 0.0, 0.0)] * 2, [(-1.0, 1.0)] * 2,
                           (0.0, 1.0, 0.0)) is None
