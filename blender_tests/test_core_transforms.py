# SPDX-License-Identifier: GPL-3.0-or-later
"""Rotation helper tests (numpy only: this file never imports bpy)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from addon.core.transforms import (
    axis_rotation,
    blender_euler_order,
    euler_to_matrix,
    make_euler_continuous,
    make_quaternions_continuous,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_conjugate,
    quaternion_log,
    quaternion_multiply,
    quaternion_to_matrix,
    rotation_angle,
)

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


def _random_angles(seed: int, n: int = 500) -> np.ndarray:
    """Angles with the middle one inside (-pi/2, pi/2), the others in (-pi, pi)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi, np.pi, (n, 3))
    a[:, 1] = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, n)
    return a


def _random_quaternions(seed: int, n: int = 500) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_axis_rotation_right_handed() -> None:
    np.testing.assert_allclose(axis_rotation("Z", np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(axis_rotation("X", np.pi / 2) @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(axis_rotation("y", np.pi / 2) @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_to_matrix_is_product_in_order(order: str) -> None:
    a = _random_angles(1, 10)
    expected = axis_rotation(order[0], a[:, 0]) @ axis_rotation(order[1], a[:, 1]) @ axis_rotation(order[2], a[:, 2])
    np.testing.assert_allclose(euler_to_matrix(a, order), expected, atol=1e-15)


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_to_euler_inverts_euler_to_matrix(order: str) -> None:
    a = _random_angles(2)
    m = euler_to_matrix(a, order)
    back = matrix_to_euler(m, order)
    np.testing.assert_allclose(back, a, atol=1e-10)
    np.testing.assert_allclose(euler_to_matrix(back, order), m, atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_to_euler_of_any_rotation(order: str) -> None:
    """Every rotation (angles outside the principal range, gimbal lock) gives angles that rebuild it."""
    m = quaternion_to_matrix(_random_quaternions(3))
    lock = euler_to_matrix(np.array([[0.3, np.pi / 2, -0.2], [1.0, -np.pi / 2, 0.5]]), order)
    m = np.concatenate([m, lock])
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(m, order), order), m, atol=1e-9)


def test_blender_euler_order_is_reversed() -> None:
    assert blender_euler_order("ZXY") == "YXZ"
    assert blender_euler_order("zyx") == "XYZ"


def test_quaternion_round_trip() -> None:
    q = _random_quaternions(4)
    m = quaternion_to_matrix(q)
    back = matrix_to_quaternion(m)
    assert np.all(back[:, 0] >= 0.0)
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=-1)), 1.0, atol=1e-12)  # equal up to sign
    np.testing.assert_allclose(quaternion_to_matrix(back), m, atol=1e-12)
    # Matrices near 180 degrees pick a different largest component; they must still round-trip.
    flips = euler_to_matrix(np.array([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [np.pi - 1e-9, 0.1, 0]]), "XYZ")
    np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(flips)), flips, atol=1e-9)


def test_quaternion_multiply_matches_matrices() -> None:
    a, b = _random_quaternions(5, 50), _random_quaternions(6, 50)
    np.testing.assert_allclose(quaternion_to_matrix(quaternion_multiply(a, b)),
                               quaternion_to_matrix(a) @ quaternion_to_matrix(b), atol=1e-12)
    ident = quaternion_multiply(a, quaternion_conjugate(a))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (50, 1)), atol=1e-12)


def test_quaternion_log_and_rotation_angle() -> None:
    angles = np.array([0.0, 1e-9, 0.3, 2.0, np.pi - 1e-6])
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    q = np.concatenate([np.cos(angles / 2)[:, None], np.sin(angles / 2)[:, None] * axis], axis=-1)
    np.testing.assert_allclose(quaternion_log(q), angles[:, None] * axis, atol=1e-12)
    np.testing.assert_allclose(quaternion_log(-q), angles[:, None] * axis, atol=1e-12)  # shortest arc
    m = quaternion_to_matrix(q)
    np.testing.assert_allclose(rotation_angle(np.eye(3), m), angles, atol=1e-9)
    assert rotation_angle(m[2], m[2]) < 1e-12


def test_make_quaternions_continuous() -> None:
    q = _random_quaternions(7, 1)[0]
    seq = np.array([q, -q, q, -q, -q])
    out = make_quaternions_continuous(seq)
    np.testing.assert_allclose(out, np.tile(q, (5, 1)))


@pytest.mark.parametrize("order", ORDERS)
def test_make_euler_continuous_removes_2pi_jumps(order: str) -> None:
    t = np.linspace(0.0, 1.0, 200)
    smooth = np.stack([6.0 * t, 0.4 * np.sin(6 * t), -5.0 * t + 0.3], axis=-1)  # leaves (-pi, pi]
    wrapped = matrix_to_euler(euler_to_matrix(smooth, order), order)
    assert np.abs(np.diff(wrapped, axis=0)).max() > np.pi  # the principal range jumps
    out = make_euler_continuous(wrapped)
    assert np.abs(np.diff(out, axis=0)).max() < 0.1
    np.testing.assert_allclose(euler_to_matrix(out, order), euler_to_matrix(smooth, order), atol=1e-9)
    np.testing.assert_allclose(out, smooth + 2 * np.pi * np.round((out[0] - smooth[0]) / (2 * np.pi)), atol=1e-9)


def test_make_euler_continuous_picks_the_flipped_solution() -> None:
    """Near the middle-angle limit the equivalent triple (a+pi, pi-b, c+pi) is the continuous one."""
    b = np.linspace(1.2, 1.9, 50)  # crosses pi/2, where matrix_to_euler folds the middle angle back
    smooth = np.stack([0.2 + 0 * b, b, -0.1 + 0 * b], axis=-1)
    wrapped = matrix_to_euler(euler_to_matrix(smooth, "ZXY"), "ZXY")
    out = make_euler_continuous(wrapped, previous=smooth[0])
    np.testing.assert_allclose(out, smooth, atol=1e-8)


def _euler_continuous_reference(angles: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Frame by frame: of the two equivalent triples, each shifted by 2 pi toward the previous frame, the nearer."""
    out, prev = np.empty_like(angles), previous
    for f, cur in enumerate(angles):
        if prev is None:
            out[f] = cur
        else:
            cands = [c - 2 * np.pi * np.round((c - prev) / (2 * np.pi))
                     for c in (cur, np.array([cur[0] + np.pi, np.pi - cur[1], cur[2] + np.pi]))]
            out[f] = min(cands, key=lambda c: float(np.sum((c - prev) ** 2)))
        prev = out[f]
    return out


@pytest.mark.parametrize("order", ORDERS)
def test_make_euler_continuous_equals_the_frame_by_frame_choice(order: str) -> None:
    rng = np.random.default_rng(11)
    walk = np.cumsum(rng.normal(scale=0.35, size=(400, 3)), axis=0)  # wanders through gimbal regions
    raw = matrix_to_euler(euler_to_matrix(walk, order), order)
    np.testing.assert_allclose(make_euler_continuous(raw), _euler_continuous_reference(raw), atol=1e-12)
    prev = raw[0] + np.array([2 * np.pi, 0.0, -2 * np.pi])
    np.testing.assert_allclose(make_euler_continuous(raw[1:], previous=prev),
                               _euler_continuous_reference(raw[1:], previous=prev), atol=1e-12)


def test_anchored_euler_meets_the_frame_after_on_its_solution():
    """A run of rotations whose continuous Euler path from the frame before ends on the other solution than the frame
    after it takes, frame by frame, the solution of the values it replaces; both give the same rotations."""
    from addon.core.transforms import anchored_euler, euler_nearest, euler_to_matrix, make_euler_continuous

    t = np.linspace(0.0, 1.0, 30)
    principal = np.stack([0.3 + 0.2 * t, 0.4 * t, -0.2 + 0.1 * t], axis=1)  # (a, b, c), order XYZ
    other = principal + np.array([np.pi, 0.0, np.pi])
    other[:, 1] = np.pi - principal[:, 1]
    np.testing.assert_allclose(euler_to_matrix(other, "XYZ"), euler_to_matrix(principal, "XYZ"), atol=1e-12)
    near = euler_nearest(principal, other + 2 * np.pi)  # (2 pi shifts follow the reference too)
    np.testing.assert_allclose(near, other + 2 * np.pi, atol=1e-12)
    cont = make_euler_continuous(principal)  # no frame before: the principal solution, 180 deg off the frame after
    run = anchored_euler(principal, None, other, other[-1] + 0.01)
    np.testing.assert_allclose(run, other, atol=1e-12)
    assert np.abs(cont[-1] - other[-1]).max() > 3.0
    np.testing.assert_array_equal(anchored_euler(principal, None, None, None), cont)  # nothing to anchor: as before
