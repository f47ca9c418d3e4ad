# SPDX-License-Identifier: GPL-3.0-or-later
"""Hinge axes and limits of a chain's elbow and wrist (numpy only).

A hinge's animated rotation is split (:func:`swing_twist`) as ``R_anim = R_swing @ Rot(a, theta)``. Its axis
``a`` comes from the motion (:func:`hinge_axis_from_rotations`: the principal axis of the rotation vectors),
else from the geometry (:func:`_geometric_axis`: the limb plane's normal), or, for a hinge the motion does not
move and whose limb is straight, from the body's front (:func:`body_front`, :func:`_anatomical_axis`);
:func:`hinge_limits` picks the sign (positive = flexion) and the limits from the clip. The chain model that
uses them: :mod:`addon.core.chain`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .transforms import axis_angle_matrix, matrix_to_quaternion, rotation_log, wrap_angle

__all__ = ["swing_twist", "hinge_axis_from_rotations", "body_front", "hinge_limits", "DEFAULT_HINGE_RANGES",
           "STRAIGHT_BEND"]

#: Anatomical hinge ranges in degrees from the straight/neutral angle, positive = flexion.
DEFAULT_HINGE_RANGES = {"elbow": (-5.0, 160.0), "wrist": (-80.0, 80.0)}


def swing_twist(rot: np.ndarray, axis: np.ndarray, *, quaternion: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Split rotations as ``R = R_swing @ Rot(a, theta)`` (twist about the local axis ``a``).

    With ``q = (w, v)`` the quaternion of ``R``, ``theta = 2 atan2(v . a, w)`` and
    ``R_swing = R @ Rot(a, theta)^T``. Angles are unwrapped along axis 0 (frames), so they
    are continuous over a clip.

    Args:
        rot: ``(F, 3, 3)`` rotations.
        axis: ``(3,)`` unit axis.
        quaternion: ``matrix_to_quaternion(rot)`` when the caller has it (a chain converts all its hinges at once).

    Returns:
        ``(R_swing (F, 3, 3), theta (F,))``.
    """
    a = np.asarray(axis, dtype=np.float64)
    q = matrix_to_quaternion(rot) if quaternion is None else quaternion
    theta = 2.0 * np.arctan2(q[..., 1:] @ a, q[..., 0])
    if theta.ndim == 1 and theta.size > 1:
        theta = np.unwrap(theta)
    swing = rot @ np.swapaxes(axis_angle_matrix(a, theta), -1, -2)
    return swing, theta


def _project_so3(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0.0:
        u[:, -1] *= -1.0
        r = u @ vt
    return r


def hinge_axis_from_rotations(rot: np.ndarray, *, min_range_deg: float = 2.0) -> tuple[np.ndarray, float] | None:
    """Dominant rotation axis of a joint over a clip (principal axis of its rotation vectors).

    With ``R_ref`` the rotation nearest to the mean of ``rot`` and ``r_f = log(R_ref^T R_f)``
    (in the joint's local frame), the axis is the principal eigenvector of
    ``S = sum_f r_f r_f^T``. For a true hinge ``R_f = R_fixed Rot(a, theta_f)`` every ``r_f``
    is a multiple of ``a``.

    Args:
        rot: ``(F, 3, 3)`` local rotations of the joint over the clip.
        min_range_deg: below this RMS rotation about the axis (degrees) the clip is treated
            as static and None is returned.

    Returns:
        ``(axis (3,), fraction)`` with ``fraction`` the share of ``S``'s trace along the axis,
        or None when the clip does not move the joint enough.
    """
    rot = np.asarray(rot, dtype=np.float64)
    if rot.shape[0] < 2:
        return None
    ref = _project_so3(rot.mean(axis=0))
    r = rotation_log(np.swapaxes(ref, -1, -2) @ rot)
    s = r.T @ r / len(r)
    w, v = np.linalg.eigh(s)
    if not np.isfinite(w).all() or w[-1] <= np.radians(min_range_deg) ** 2:
        return None
    axis = v[:, -1]
    axis = axis * (1.0 if axis[np.argmax(np.abs(axis))] > 0 else -1.0)  # deterministic sign
    return axis / np.linalg.norm(axis), float(w[-1] / max(w.sum(), 1e-300))


def _unit(v: np.ndarray, eps: float = 1e-9) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if not np.isfinite(n) or n <= eps else v / n


def _geometric_axis(u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Hinge axis ``u x d`` (normal of the limb plane), or the local axis most perpendicular to ``d``."""
    uu, dd = _unit(u), _unit(d)
    if uu is not None and dd is not None:
        c = _unit(np.cross(uu, dd), 1e-3)
        if c is not None:
            return c
    if dd is None:
        return np.array([1.0, 0.0, 0.0])
    e = np.eye(3)[int(np.argmin(np.abs(dd)))]
    return _unit(e - (e @ dd) * dd)  # type: ignore[return-value]


def body_front(root: np.ndarray, upper: np.ndarray, shoulder: np.ndarray, *, left: bool = True,
               parent_rest: np.ndarray | None = None, base_world: np.ndarray | None = None) -> np.ndarray | None:
    """The body's front (unit ``(3,)``) from three joint positions: ``up`` from the root (hips) to ``upper``
    (the joint the clavicle hangs from), the side from ``upper`` to the chain's ``shoulder`` (the left one
    when ``left``), front = left x up. None where the points are degenerate. Given the points in armature space,
    the front is taken into the frame of the rest ``parent_rest`` (a chain's parent bone), then by ``base_world``
    (that frame's world matrix) into world space, where given."""
    up = _unit(np.asarray(upper, dtype=np.float64) - np.asarray(root, dtype=np.float64), 1e-6)
    side = np.asarray(shoulder, dtype=np.float64) - np.asarray(upper, dtype=np.float64)
    if up is None:
        return None
    side = _unit(side - (side @ up) * up, 1e-6)
    if side is None:
        return None
    front = _unit(np.cross(side, up) if left else np.cross(up, side))
    if front is not None and parent_rest is not None:
        front = np.linalg.solve(np.asarray(parent_rest, dtype=np.float64)[:3, :3], front)
    if front is not None and base_world is not None:
        front = np.asarray(base_world, dtype=np.float64)[:3, :3] @ front
    return front


def _anatomical_axis(d: np.ndarray, front_loc: np.ndarray) -> np.ndarray | None:
    """The hinge axis that bends the outgoing limb ``d`` toward the body's front (``d x front``, both in the
    joint's local frame), or None when the limb points along the front."""
    dd = _unit(d)
    return None if dd is None else _unit(np.cross(dd, front_loc), 0.1)


#: a static hinge bent less than this (radians) counts as straight: its axis comes from the body's front
STRAIGHT_BEND = np.radians(10.0)


def _straight_angle(u_loc: np.ndarray, d: np.ndarray, axis: np.ndarray) -> np.ndarray | None:
    """Per frame, the hinge angle that makes ``Rot(a, theta) d`` point along ``u_loc`` (straight limb).

    Maximises ``u . Rot(a, theta) d = cos(theta) u.d_perp + sin(theta) u.(a x d)``.

    Args:
        u_loc: ``(F, 3)`` incoming limb direction in the hinge's pre-twist frame (``R_fixed^T`` applied).
        d: ``(3,)`` outgoing limb vector in the hinge's local frame.
        axis: ``(3,)`` hinge axis.
    """
    d_perp = d - (d @ axis) * axis
    if _unit(d_perp) is None:
        return None
    c = u_loc @ d_perp
    s = u_loc @ np.cross(axis, d_perp)
    ok = np.hypot(c, s) > 1e-9
    if not ok.any():
        return None
    return np.where(ok, np.arctan2(s, c), np.nan)


def hinge_limits(theta_anim: np.ndarray, straight: np.ndarray | None, role: str,
                 ranges: Mapping[str, tuple[float, float]] = DEFAULT_HINGE_RANGES) -> tuple[float, np.ndarray, float]:
    """Flexion sign and limits of a hinge from the clip.

    The neutral angle ``theta_0`` is the circular median of the per-frame straight angle (or
    of the animated angles when the geometry gives none). For the elbow, flexion is the side
    where the clip spends its time (``median(theta_anim - theta_0)`` > 0 after the sign flip);
    the wrist keeps the sign of its axis. Limits are ``theta_0 + range`` (degrees in
    ``ranges``), widened to include the clip's own range plus 1 degree, so the recorded motion
    is always feasible.

    Args:
        theta_anim: ``(F,)`` animated hinge angles (radians) for the axis as given.
        straight: ``(F,)`` straight/neutral angles or None.
        role: ``"elbow"`` or ``"wrist"`` (a key of ``ranges``).
        ranges: degrees ``(lower, upper)`` from neutral, positive = flexion.

    Returns:
        ``(sign, limits (2,), theta_0)``: multiply the axis and the angles by ``sign``
        (+1 or -1); ``limits`` and ``theta_0`` are already for the signed axis.
    """
    theta = np.asarray(theta_anim, dtype=np.float64)
    if straight is not None and np.isfinite(straight).any():
        st = straight[np.isfinite(straight)]
        theta0 = float(np.angle(np.median(np.cos(st)) + 1j * np.median(np.sin(st))))
    else:
        theta0 = float(np.angle(np.median(np.cos(theta)) + 1j * np.median(np.sin(theta))))
    rel = wrap_angle(theta - theta0)
    sign = 1.0
    if role == "elbow" and straight is not None and len(rel):
        med = float(np.median(rel))
        if abs(med) > np.radians(3.0):
            sign = 1.0 if med > 0 else -1.0
        else:
            big = rel[np.argmax(np.abs(rel))]
            sign = 1.0 if big >= 0 else -1.0
    lo, hi = ranges.get(role, (-180.0, 180.0))
    theta0 *= sign
    t = sign * theta
    # theta_anim is unwrapped; express limits on the same branch as the clip's angles
    centre = theta0 + 2.0 * np.pi * np.round((np.median(t) - theta0) / (2.0 * np.pi)) if len(t) else theta0
    lim = np.array([centre + np.radians(lo), centre + np.radians(hi)])
    if len(t):
        lim = np.array([min(lim[0], t.min() - np.radians(1.0)), max(lim[1], t.max() + np.radians(1.0))])
    return sign, lim, float(centre)
