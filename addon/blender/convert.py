# SPDX-License-Identifier: GPL-3.0-or-later
"""Conversions between BVH-local joint transforms and Blender pose-bone channels, batched in numpy.

Blender poses a bone with ``pose(child) = pose(parent) @ rest(parent)^-1 @ rest(child) @ basis``,
where ``rest = [Rb | h]`` is the bone's armature-space rest matrix (``Bone.matrix_local``) and
``basis`` is built from the pose bone's location/rotation channels. In the BVH rest pose every
joint has identity world rotation, so the posed bone is ``pose = [W @ Rb | p]`` (``W``, ``p``: the
joint's BVH world rotation and position). Substituting ``W_child = W_parent @ R`` and
``p_child = p_parent + W_parent @ t`` (``R``, ``t``: the joint's local rotation and translation,
``o = h_child - h_parent``: its rest OFFSET) gives::

    basis rotation = Rb^-1 @ R @ Rb
    basis location = Rb^-1 @ (t - o)

which is the ``rest_inv @ R @ rest`` of io_anim_bvh. All functions broadcast over leading
axes: ``rest`` is ``(J, 3, 3)`` and per-frame data ``(F, J, ...)``. Rest matrices are rotations,
so their inverse is their transpose.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..core.transforms import make_quaternions_continuous, matrix_to_euler, matrix_to_quaternion

__all__ = ["local_to_basis_rotation", "local_to_basis_location", "basis_to_local_rotation",
           "basis_to_local_location", "rotations_to_euler", "rotations_to_quaternion", "euler_continuous"]


def _t(m: np.ndarray) -> np.ndarray:
    return np.swapaxes(m, -1, -2)


def local_to_basis_rotation(rest: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Pose-basis rotations ``Rb^-1 @ R @ Rb``.

    Args:
        rest: ``(J, 3, 3)`` armature-space rest rotations of the bones.
        local: ``(F, J, 3, 3)`` BVH local joint rotations.

    Returns:
        ``(F, J, 3, 3)`` rotations for ``PoseBone.matrix_basis``.
    """
    rest = np.asarray(rest, dtype=np.float64)
    return _t(rest) @ np.asarray(local, dtype=np.float64) @ rest


def basis_to_local_rotation(rest: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Inverse of :func:`local_to_basis_rotation`: ``Rb @ B @ Rb^-1``, shapes as there."""
    rest = np.asarray(rest, dtype=np.float64)
    return rest @ np.asarray(basis, dtype=np.float64) @ _t(rest)


def local_to_basis_location(rest: np.ndarray, translation: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Pose-bone locations ``Rb^-1 @ (t - o)``.

    Args:
        rest: ``(J, 3, 3)`` armature-space rest rotations.
        translation: ``(F, J, 3)`` local joint translations ``t`` (scene units).
        offset: ``(J, 3)`` rest offsets ``o`` (scene units), the same that placed the bone heads.

    Returns:
        ``(F, J, 3)`` values for ``PoseBone.location``.
    """
    d = np.asarray(translation, dtype=np.float64) - np.asarray(offset, dtype=np.float64)
    return np.einsum("jba,fjb->fja", np.asarray(rest, dtype=np.float64), d)


def basis_to_local_location(rest: np.ndarray, location: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Inverse of :func:`local_to_basis_location`: ``t = Rb @ loc + o``, shapes as there."""
    t = np.einsum("jab,fjb->fja", np.asarray(rest, dtype=np.float64), np.asarray(location, dtype=np.float64))
    return t + np.asarray(offset, dtype=np.float64)


def euler_continuous(angles: np.ndarray) -> np.ndarray:
    """Make Euler triples continuous along axis 0, like Blender's ``to_euler(order, compat)``.

    Vectorised form of :func:`addon.core.transforms.make_euler_continuous` (same result): every
    frame has two solutions, ``A = (a, b, c)`` and ``B = (a + pi, pi - b, c + pi)``. The distance
    (after the best 2 pi shift per angle) between ``A_f`` and ``A_{f-1}`` equals the one between
    ``B_f`` and ``B_{f-1}``, and ``A_f``-``B_{f-1}`` equals ``B_f``-``A_{f-1}``, so whether frame f
    switches solution does not depend on the solution chosen before: the choice is a cumulative
    parity, and the 2 pi shifts are then ``np.unwrap``.

    Args:
        angles: ``(F, ..., 3)`` radians in the order of the letters passed to ``matrix_to_euler``.

    Returns:
        ``(F, ..., 3)`` radians describing the same rotations.
    """
    a = np.asarray(angles, dtype=np.float64)
    if len(a) < 2:
        return a.copy()
    alt = np.stack([a[..., 0] + np.pi, np.pi - a[..., 1], a[..., 2] + np.pi], axis=-1)

    def dist(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        d = np.remainder(x - y + np.pi, 2.0 * np.pi) - np.pi
        return np.sum(d * d, axis=-1)

    switch = dist(alt[1:], a[:-1]) < dist(a[1:], a[:-1])
    parity = np.concatenate([np.zeros((1,) + switch.shape[1:], dtype=bool),
                             np.cumsum(switch, axis=0) % 2 == 1], axis=0)
    chosen = np.where(parity[..., None], alt, a)
    return np.unwrap(chosen, axis=0)


def rotations_to_euler(matrices: np.ndarray, orders: Sequence[str]) -> np.ndarray:
    """Blender ``rotation_euler`` values, continuous over frames, one Euler order per bone.

    Args:
        matrices: ``(F, J, 3, 3)`` basis rotations.
        orders: J Blender rotation modes (``'XYZ'`` .. ``'ZYX'``); Blender's ``'YXZ'`` is
            ``Rz @ Rx @ Ry``, BVH channel order ``"ZXY"``.

    Returns:
        ``(F, J, 3)`` angles in radians, indexed by axis (x, y, z) as in ``rotation_euler``.
    """
    m = np.asarray(matrices, dtype=np.float64)
    out = np.empty(m.shape[:-1])
    by_order: dict[str, list[int]] = {}
    for j, order in enumerate(orders):
        by_order.setdefault(order.upper(), []).append(j)
    for order, idx in by_order.items():
        letters = order[::-1]  # multiplication order
        e = euler_continuous(matrix_to_euler(m[:, idx], letters))
        perm = [letters.index(c) for c in "XYZ"]  # letters -> x, y, z components
        out[:, idx] = e[..., perm]
    return out


def rotations_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """Blender ``rotation_quaternion`` values ``(F, J, 4)`` wxyz, one hemisphere per bone over frames."""
    return make_quaternions_continuous(matrix_to_quaternion(matrices))

