# SPDX-License-Identifier: GPL-3.0-or-later
"""Forearm twist distribution: the forearm's twist segments take a share of the wrist's twist (numpy only).

Rigs with roll or twist bones between the elbow and the hand (MakeHuman ``lowerarm02.L``, Rigify
``DEF-forearm.L.001``) expect the forearm's twist to be spread along it rather than all at the wrist.
After a solve, the wrist's local rotation ``D`` expressed in its parent segment's frame is split
(swing-twist, :func:`addon.core.hinges.swing_twist`) about the forearm axis ``a`` (the direction from
that segment's head to the wrist's head): ``D = S @ Rot(a, phi)``. A share ``s`` of ``phi`` moves onto
the twist segments ``T_1 .. T_m`` (``s phi / m`` each, nearest the wrist first) and the wrist's rotation
is compensated exactly, so the hand's world rotation and position do not change:

    B_Ti' = B_Ti @ Rot(a_i, d),    B_W' = X_i^T @ Rot(a_i, -d) @ X_i @ B_W

with ``X_i`` the rotation from ``T_i``'s posed frame to the wrist's parent frame (the segments below
``T_i``, rest and pose) and ``a_i`` the direction from ``T_i``'s head to the wrist's head in ``T_i``'s
frame: the wrist's head lies on that axis, so it stays where it is.

Game rigs (Unreal-mannequin style) hang their twist bones *beside* the chain instead: ``lowerarm_twist_01_l``
a child of the forearm (a sibling of the hand), ``upperarm_twist_01_l`` a child of the upper arm. Nothing
hangs from them, so :func:`follow_twist` sets their twist outright, keeping their swing: a side bone's rotation
``D_T`` (in its parent's frame) becomes ``swing(D_T) @ Rot(a_T, factor * phi_J)``, with ``phi_J`` the twist of
a chain joint ``J`` about its axis: ``factor = share`` of the wrist's twist for the forearm's side bone, and
``factor = -share`` of the shoulder's twist about the upper arm for the upper arm's (the counter-twist game rigs
drive there, so the skin near the shoulder turns by only ``1 - share`` of the arm's twist).
"""

from __future__ import annotations

import numpy as np

from .errors import ChainError
from .hinges import swing_twist
from .transforms import axis_angle_matrix

__all__ = ["distribute_forearm_twist", "wrist_twist", "joint_twist", "follow_twist"]


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def _check(rel_rot: np.ndarray, rel_pos: np.ndarray, basis: np.ndarray) -> None:
    m1 = rel_rot.shape[0] if rel_rot.ndim == 3 else -1
    if m1 < 2 or rel_rot.shape != (m1, 3, 3) or rel_pos.shape != (m1, 3) or basis.ndim != 4 \
            or basis.shape[1:] != (m1, 3, 3):
        raise ChainError(f"twist distribution: expected rel_rot (m+1, 3, 3), rel_pos (m+1, 3) and basis (F, m+1, 3, 3) "
                         f"with m >= 1 twist segments; got {rel_rot.shape}, {rel_pos.shape}, {basis.shape}")
    for name, arr in (("rel_rot", rel_rot), ("rel_pos", rel_pos), ("basis", basis)):
        if not np.isfinite(arr).all():
            raise ChainError(f"twist distribution: {name} contains NaN or inf")
    if np.linalg.norm(rel_pos[-1]) <= 0.0:
        raise ChainError("twist distribution: the wrist's head coincides with its parent's: no forearm axis")


def joint_twist(rel_rot: np.ndarray, axis: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """``(F,)`` a joint's twist (radians, continuous over frames) about ``axis``, in its parent's frame.

    Args:
        rel_rot: ``(3, 3)`` the joint's rest rotation relative to its parent (``rest_parent^-1 @ rest``).
        axis: ``(3,)`` the twist axis in the parent's frame (any length > 0).
        basis: ``(F, 3, 3)`` the joint's pose-basis rotations.

    Raises:
        ChainError: bad shapes, NaN/inf, a zero axis.
    """
    rel_rot = np.asarray(rel_rot, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    basis = np.asarray(basis, dtype=np.float64)
    if rel_rot.shape != (3, 3) or axis.shape != (3,) or basis.ndim != 3 or basis.shape[1:] != (3, 3):
        raise ChainError(f"twist: expected rel_rot (3, 3), axis (3,) and basis (F, 3, 3); got {rel_rot.shape}, "
                         f"{axis.shape}, {basis.shape}")
    for name, arr in (("rel_rot", rel_rot), ("axis", axis), ("basis", basis)):
        if not np.isfinite(arr).all():
            raise ChainError(f"twist: {name} contains NaN or inf")
    if np.linalg.norm(axis) <= 0.0:
        raise ChainError("twist: zero twist axis")
    return swing_twist(rel_rot @ basis @ rel_rot.T, _unit(axis))[1]


def follow_twist(rel_rot: np.ndarray, axis: np.ndarray, basis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Set a bone's twist about ``axis`` (its parent's frame) to ``angle``, keeping its swing.

    The bone's rotation in its parent's frame ``D = rel @ B @ rel^T`` is split ``D = S @ Rot(a, theta)``
    (:func:`addon.core.hinges.swing_twist`) and becomes ``S @ Rot(a, angle)``; its twist measured by
    :func:`joint_twist` is then ``angle``. For twist bones hanging beside a chain (nothing below them to
    compensate): ``angle = factor * joint_twist(...)`` of the chain joint they follow.

    Args:
        rel_rot: ``(3, 3)`` the bone's rest rotation relative to its parent.
        axis: ``(3,)`` the twist axis in the parent's frame (any length > 0).
        basis: ``(F, 3, 3)`` the bone's pose-basis rotations (its animated ones: their swing is kept).
        angle: ``(F,)`` the twist to set, radians.

    Returns:
        ``(F, 3, 3)`` the new pose-basis rotations.

    Raises:
        ChainError: bad shapes, NaN/inf, a zero axis.
    """
    basis = np.asarray(basis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    joint_twist(rel_rot, axis, basis)  # validates
    if angle.shape != basis.shape[:1] or not np.isfinite(angle).all():
        raise ChainError(f"twist: expected {basis.shape[0]} finite angles, got shape {angle.shape}")
    rel_rot = np.asarray(rel_rot, dtype=np.float64)
    a = _unit(np.asarray(axis, dtype=np.float64))
    swing, _theta = swing_twist(rel_rot @ basis @ rel_rot.T, a)
    d = swing @ axis_angle_matrix(a, angle)
    return rel_rot.T @ d @ rel_rot


def wrist_twist(rel_rot: np.ndarray, rel_pos: np.ndarray, wrist_basis: np.ndarray) -> np.ndarray:
    """``(F,)`` the wrist's twist (radians, continuous over frames) about the forearm axis of its parent segment.

    Args:
        rel_rot: ``(3, 3)`` the wrist's rest rotation relative to its parent (``rest_parent^-1 @ rest_wrist``).
        rel_pos: ``(3,)`` the wrist's head in its parent's frame (the forearm axis, any length > 0).
        wrist_basis: ``(F, 3, 3)`` the wrist's pose-basis rotations.
    """
    d = rel_rot @ wrist_basis @ rel_rot.T  # the wrist's rotation, in its parent's frame
    return swing_twist(d, _unit(np.asarray(rel_pos, dtype=np.float64)))[1]


def distribute_forearm_twist(rel_rot: np.ndarray, rel_pos: np.ndarray, basis: np.ndarray, share: float
                             ) -> np.ndarray:
    """Move ``share`` of the wrist's twist onto the forearm's twist segments, keeping the hand's world pose.

    Args:
        rel_rot: ``(m+1, 3, 3)`` rest rotation of each of ``T_1 .. T_m, W`` relative to its parent
            (``rest_parent^-1 @ rest``), root first; ``T_1``'s parent is the elbow (not needed).
        rel_pos: ``(m+1, 3)`` each one's head in its parent's frame.
        basis: ``(F, m+1, 3, 3)`` pose-basis rotations of ``T_1 .. T_m`` (animated) and ``W`` (solved).
        share: in [0, 1]: 0 leaves everything as it is, 1 moves the whole twist onto the segments.

    Returns:
        ``(F, m+1, 3, 3)`` the new basis rotations (a copy).

    Raises:
        ChainError: shapes, NaN/inf, a share outside [0, 1], a wrist at its parent's head.
    """
    rel_rot = np.asarray(rel_rot, dtype=np.float64)
    rel_pos = np.asarray(rel_pos, dtype=np.float64)
    out = np.array(basis, dtype=np.float64)
    _check(rel_rot, rel_pos, out)
    share = float(share)
    if not 0.0 <= share <= 1.0:
        raise ChainError(f"twist distribution: share must be in [0, 1], got {share}")
    if share == 0.0:
        return out
    m = len(rel_rot) - 1
    step = share * wrist_twist(rel_rot[-1], rel_pos[-1], out[:, -1]) / m
    f = len(out)
    for i in range(m - 1, -1, -1):  # T_m (the wrist's parent) first
        # X: T_i's posed frame -> the wrist's parent frame; head: the wrist's head in T_i's frame
        x = np.broadcast_to(np.eye(3), (f, 3, 3))
        head = np.broadcast_to(rel_pos[-1], (f, 3))
        for j in range(m - 1, i, -1):  # segments below T_i, nearest the wrist first
            head = rel_pos[j] + np.einsum("fab,fb->fa", rel_rot[j] @ out[:, j], head)
        for j in range(i + 1, m):
            x = x @ rel_rot[j] @ out[:, j]
        axis = _unit(head)
        turn = _axis_angle_rows(axis, step)
        out[:, i] = out[:, i] @ turn
        back = np.swapaxes(turn, -1, -2)
        out[:, -1] = _wrist_compensation(x, back, rel_rot[m], out[:, -1])
    return out


def _axis_angle_rows(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(F, 3, 3)`` rotations about per-frame unit axes ``(F, 3)`` by ``(F,)`` angles (Rodrigues)."""
    if np.allclose(axis, axis[:1]):
        return axis_angle_matrix(axis[0], angle)
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _wrist_compensation(x: np.ndarray, back: np.ndarray, rel_w: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    """The wrist's basis that keeps its world rotation after ``T_i`` turned by ``back^T``:
    ``rel_W^T X^T back X rel_W B_W`` (``X`` ends at the wrist's parent frame, ``rel_W`` then enters the wrist's)."""
    y = x @ rel_w
    return np.swapaxes(y, -1, -2) @ back @ y @ wrist
