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

from ..core.transforms import (
    AXES,
    anchored_euler,
    euler_rows_continuous,
    make_quaternions_continuous,
    matrix_to_euler,
    matrix_to_quaternion,
)

__all__ = ["local_to_basis_rotation", "local_to_basis_location", "rotations_to_euler", "rotations_to_quaternion",
           "bvh_euler_to_basis_quaternions", "quaternion_rows_to_euler", "quaternion_rows_continuous",
           "basis_location_rows"]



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


def rotations_to_euler(matrices: np.ndarray, orders: Sequence[str], previous: np.ndarray | None = None,
                       reference: np.ndarray | None = None, after: np.ndarray | None = None) -> np.ndarray:
    """Blender ``rotation_euler`` values, continuous over frames, one Euler order per bone.

    Args:
        matrices: ``(F, J, 3, 3)`` basis rotations.
        orders: J Blender rotation modes (``'XYZ'`` .. ``'ZYX'``); Blender's ``'YXZ'`` is
            ``Rz @ Rx @ Ry``, BVH channel order ``"ZXY"``.
        previous: optional ``(J, 3)`` values (x, y, z) of the frame before: the result continues from them.
        reference: optional ``(F, J, 3)`` values the frames replace, and ``after`` ``(J, 3)`` those of the frame
            after them: where the continuous values would end on another Euler solution than ``after``, each
            frame takes the solution nearest its reference instead if that jumps less
            (:func:`~addon.core.transforms.anchored_euler`).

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
        perm = [letters.index(c) for c in "XYZ"]  # letters -> x, y, z components
        cols = ["XYZ".index(c) for c in letters]

        def pick(v: np.ndarray | None, idx: list[int] = idx, cols: list[int] = cols) -> np.ndarray | None:
            return None if v is None else np.asarray(v, dtype=np.float64)[..., idx, :][..., cols]

        e = anchored_euler(matrix_to_euler(m[:, idx], letters), pick(previous), pick(reference), pick(after))
        out[:, idx] = e[..., perm]
    return out


def rotations_to_quaternion(matrices: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Blender ``rotation_quaternion`` values ``(F, J, 4)`` wxyz, one hemisphere per bone over frames.

    ``previous`` (``(J, 4)``, the frame before) puts the first frame in its hemisphere.
    """
    q = make_quaternions_continuous(matrix_to_quaternion(matrices))
    if previous is not None:
        q = q * np.where(np.einsum("jc,jc->j", q[0], np.asarray(previous, dtype=np.float64)) < 0.0, -1.0, 1.0)[:, None]
    return q


# --- Fast path for whole clips: frames-last ("rows") layout, quaternion algebra ------------------------------------
#
# A BVH rotation R = R_a @ R_b @ R_c is the quaternion q = q_a q_b q_c, and the basis rotation
# Rb^-1 @ R @ Rb is the quaternion (w, Rb^-1 v) for q = (w, v): a few multiply-adds per frame
# instead of 3x3 matrix products. Arrays are (J, n, F), one row per component, so every numpy
# operation runs over J * F contiguous values.

# Hamilton product terms: (output component, a component, b component, sign).
_HAMILTON = ((0, 0, 0, 1), (0, 1, 1, -1), (0, 2, 2, -1), (0, 3, 3, -1),
             (1, 0, 1, 1), (1, 1, 0, 1), (1, 2, 3, 1), (1, 3, 2, -1),
             (2, 0, 2, 1), (2, 1, 3, -1), (2, 2, 0, 1), (2, 3, 1, 1),
             (3, 0, 3, 1), (3, 1, 2, 1), (3, 2, 1, -1), (3, 3, 0, 1))


def _sparse_hamilton(a: list, b: list) -> list:
    """Hamilton product of quaternions given as 4 components, each an array or None (zero)."""
    out: list = [None] * 4
    for o, i, k, sign in _HAMILTON:
        if a[i] is None or b[k] is None:
            continue
        term = a[i] * b[k]
        if out[o] is None:
            out[o] = term if sign > 0 else -term
        elif sign > 0:
            out[o] += term
        else:
            out[o] -= term
    return out


def bvh_euler_to_basis_quaternions(rest: np.ndarray, angles: np.ndarray, order: str) -> np.ndarray:
    """Pose-basis quaternions ``quat(Rb^-1 @ R @ Rb)`` of joints that share one BVH channel order.

    Args:
        rest: ``(J, 3, 3)`` armature-space rest rotations of the bones.
        angles: ``(J, n, F)`` radians, row ``m`` for axis ``order[m]``.
        order: ``n`` (0 to 3) axis letters in multiplication (BVH channel) order.

    Returns:
        ``(J, 4, F)`` unit quaternions wxyz (sign not normalised).
    """
    angles = np.asarray(angles, dtype=np.float64)
    j, _n, f = angles.shape
    q: list | None = None  # identity until the first axis
    for m, letter in enumerate(order.upper()):
        half = 0.5 * angles[:, m]
        axis_q: list = [np.cos(half), None, None, None]
        axis_q[1 + AXES[letter]] = np.sin(half)
        q = axis_q if q is None else _sparse_hamilton(q, axis_q)
    if q is None:
        q = [np.ones((j, f)), None, None, None]
    rest = np.asarray(rest, dtype=np.float64)
    out = np.empty((j, 4, f))
    out[:, 0] = q[0]
    vector = [(b, q[1 + b]) for b in range(3) if q[1 + b] is not None]
    for a in range(3):  # vector part rotated by Rb^-1 = Rb^T: v'_a = sum_b Rb[b, a] v_b
        row = out[:, 1 + a]
        if not vector:
            row[...] = 0.0
            continue
        b, v = vector[0]
        np.multiply(rest[:, b, a, None], v, out=row)
        for b, v in vector[1:]:
            row += rest[:, b, a, None] * v
    return out


def quaternion_rows_continuous(q: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Flip signs so consecutive quaternions of ``(J, 4, F)`` rows lie in one hemisphere.

    The first frame is put near ``previous`` (``(J, 4)``, the frame before, for chunked clips) or,
    without it, given ``w >= 0``.
    """
    q = np.asarray(q, dtype=np.float64)
    dots = np.einsum("jcf,jcf->jf", q[..., 1:], q[..., :-1])
    flips = np.ones(q.shape[:1] + q.shape[2:])
    first = q[:, 0, 0] if previous is None else np.einsum("jc,jc->j", q[:, :, 0], previous)
    flips[:, 0] = np.where(first < 0.0, -1.0, 1.0)
    flips[:, 1:] = np.where(dots < 0.0, -1.0, 1.0)
    return q * np.cumprod(flips, axis=-1)[:, None, :]


def quaternion_rows_to_euler(q: np.ndarray, blender_order: str, previous: np.ndarray | None = None) -> np.ndarray:
    """Continuous Blender ``rotation_euler`` rows ``(J, 3, F)`` (x, y, z) from unit quaternion rows ``(J, 4, F)``.

    Args:
        q: ``(J, 4, F)`` unit quaternions wxyz.
        blender_order: Blender rotation mode, e.g. ``'YXZ'`` (``Rz @ Rx @ Ry``).
        previous: optional ``(J, 3)`` Euler (x, y, z) of the frame before, to continue from (chunks).
    """
    w, x, y, z = (np.asarray(q[:, c], dtype=np.float64) for c in range(4))
    letters = blender_order.upper()[::-1]  # multiplication order
    i, j, k = (AXES[c] for c in letters)

    def entry(r: int, c: int) -> np.ndarray:  # element (r, c) of the rotation matrix of q
        v = (x, y, z)
        if r == c:
            o1, o2 = (t for t in range(3) if t != r)
            return 1.0 - 2.0 * (v[o1] * v[o1] + v[o2] * v[o2])
        third = 3 - r - c
        sign = 1.0 if (c - r) % 3 == 1 else -1.0  # m01 = 2(xy - wz), m10 = 2(xy + wz), ...
        return 2.0 * (v[r] * v[c] - sign * w * v[third])

    s = 1.0 if letters in ("XYZ", "YZX", "ZXY") else -1.0
    m_ii, m_ij = entry(i, i), entry(i, j)
    beta = np.arctan2(s * entry(i, k), np.sqrt(m_ii * m_ii + m_ij * m_ij))  # |m| <= 1: no hypot needed
    alpha = np.arctan2(-s * entry(j, k), entry(k, k))
    gamma = np.arctan2(-s * m_ij, m_ii)
    prev = None if previous is None else np.asarray(previous)[:, [AXES[c] for c in letters]]
    angles = euler_rows_continuous(alpha, beta, gamma, prev)
    out = np.empty((q.shape[0], 3, q.shape[2]))
    for n, letter in enumerate(letters):
        out[:, AXES[letter]] = angles[n]
    return out


def basis_location_rows(rest: np.ndarray, translation: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Pose-bone location rows ``Rb^-1 @ (t - o)``: ``rest (J, 3, 3)``, ``translation (J, 3, F)``, ``offset (J, 3)``."""
    d = np.asarray(translation, dtype=np.float64) - np.asarray(offset, dtype=np.float64)[:, :, None]
    return np.swapaxes(np.asarray(rest, dtype=np.float64), -1, -2) @ d
