# SPDX-License-Identifier: GPL-3.0-or-later
"""Rotation helpers, vectorised over leading axes (numpy only).

Conventions: angles in radians; quaternions are ``(w, x, y, z)``; rotation matrices act on
column vectors. An *order* string lists axes in the order in which the matrices are
multiplied, which is the BVH channel order: ``"ZXY"`` means ``R = Rz @ Rx @ Ry``. Blender's
``Euler`` order names the same rotation reversed (``'YXZ'``); see :func:`blender_euler_order`.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "AXES",
    "axis_rotation",
    "skew",
    "euler_to_matrix",
    "matrix_to_euler",
    "blender_euler_order",
    "matrix_to_quaternion",
    "exp_so3",
    "axis_angle_matrix",
    "quaternion_to_matrix",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_log",
    "rotation_angle",
    "make_quaternions_continuous",
    "make_euler_continuous",
    "euler_nearest",
    "anchored_euler",
    "euler_rows_continuous",
    "wrap_angle",
    "rotation_log",
]

AXES = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, angles: np.ndarray) -> np.ndarray:
    """Rotation matrices about a principal axis.

    Args:
        axis: ``"X"``, ``"Y"`` or ``"Z"``.
        angles: ``(...)`` angles in radians.

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    a = np.asarray(angles, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i = AXES[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrices from Euler angles given in multiplication (BVH channel) order.

    Args:
        angles: ``(..., len(order))`` radians, one column per letter of ``order``.
        order: axis letters, e.g. ``"ZXY"`` for ``Rz @ Rx @ Ry``; any length (0 gives identity).

    Returns:
        ``(..., 3, 3)`` matrices.
    """
    a = np.asarray(angles, dtype=np.float64)
    out = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(order):
        out = out @ axis_rotation(axis, a[..., n])
    return out


def _is_even(order: str) -> bool:
    return order.upper() in ("XYZ", "YZX", "ZXY")


def matrix_to_euler(matrix: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` for a three-letter Tait-Bryan order.

    Args:
        matrix: ``(..., 3, 3)`` rotation matrices.
        order: three distinct axis letters in multiplication order.

    Returns:
        ``(..., 3)`` angles in radians, middle angle in ``[-pi/2, pi/2]``.
    """
    m = np.asarray(matrix, dtype=np.float64)
    i, j, k = (AXES[c] for c in order.upper())
    s = 1.0 if _is_even(order) else -1.0
    beta = np.arctan2(s * m[..., i, k], np.hypot(m[..., i, i], m[..., i, j]))
    alpha = np.arctan2(-s * m[..., j, k], m[..., k, k])
    gamma = np.arctan2(-s * m[..., i, j], m[..., i, i])
    return np.stack([alpha, beta, gamma], axis=-1)


def blender_euler_order(channel_order: str) -> str:
    """Blender ``rotation_mode`` for a BVH channel order (``"ZXY"`` -> ``"YXZ"``)."""
    return channel_order.upper()[::-1]


def matrix_to_quaternion(matrix: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` wxyz (w >= 0) from rotation matrices ``(..., 3, 3)``.

    Shepperd's method: each of the four rows below is ``4 q_k q`` for one component ``q_k``;
    the row of the largest ``q_k`` is used, so nothing small is divided by.
    """
    m = np.asarray(matrix, dtype=np.float64)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    t0, t1 = 1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22
    t2, t3 = 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, g = m01 + m10, m02 + m20, m12 + m21
    rows = np.stack([t0, a, b, c, a, t1, d, e, b, d, t2, g, c, e, g, t3], -1).reshape(m.shape[:-2] + (4, 4))
    best = np.argmax(np.diagonal(rows, axis1=-2, axis2=-1), axis=-1)
    q = np.take_along_axis(rows, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` wxyz (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of wxyz quaternions, broadcasting over leading axes."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), wxyz."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quaternion_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector ``(..., 3)`` (axis * angle, radians) of unit quaternions, shortest arc.

    This is twice the quaternion logarithm's vector part; its norm is the rotation angle in
    ``[0, pi]``. Uses ``atan2`` so small angles keep full precision.
    """
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / s -> 2 as s -> 0 (first-order expansion), without dividing by zero.
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return v * scale[..., None]


def rotation_log(matrix: np.ndarray) -> np.ndarray:
    """Rotation vector ``(..., 3)`` of rotation matrices (axis * angle, radians, angle in ``[0, pi]``).

    ``w = vee(R - R^T) = 2 sin(t) a`` and ``trace(R) - 1 = 2 cos(t)`` give ``t = atan2(|w|, trace - 1)``
    (exact near zero, unlike ``arccos``); beyond 154 degrees, where ``w`` loses the axis, the quaternion
    (Shepperd's method) gives it.
    """
    m = np.asarray(matrix, dtype=np.float64)
    w = np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], axis=-1)
    c = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1.0
    s = np.sqrt(np.einsum("...i,...i->...", w, w))
    t = np.arctan2(s, c)
    out = w * np.where(s > 1e-300, t / np.where(s > 1e-300, s, 1.0), 0.5)[..., None]
    far = c < -1.8
    if far.any():
        out[far] = quaternion_log(matrix_to_quaternion(m[far]))
    return out


def exp_so3(v: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([v]x)`` ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (Rodrigues).

    ``R = I + (sin t / t) [v]x + ((1 - cos t) / t^2) [v]x^2`` with ``t = |v|``; the two
    coefficients use their Taylor series below ``t = 1e-4`` so nothing divides by zero.
    """
    v = np.asarray(v, dtype=np.float64)
    t2 = np.einsum("...i,...i->...", v, v)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    # the nine entries as array operations over their index lists (one frame: a live drag pays per operation),
    # each entry computed exactly as written out: 1 - b (y y + z z), b x y - a z, b x y + a z, ...
    sq = v * v
    out = np.empty(v.shape[:-1] + (3, 3))
    out[..., _DIAG, _DIAG] = 1.0 - b[..., None] * (sq[..., _SQ_A] + sq[..., _SQ_B])
    bvv = b[..., None] * v[..., _PAIR_A] * v[..., _PAIR_B]  # b x y, b x z, b y z
    av = a[..., None] * v[..., _OTHER]  # a z, a y, a x
    out[..., _MINUS_R, _MINUS_C] = bvv - av  # (0, 1) b x y - a z, (2, 0) b x z - a y, (1, 2) b y z - a x
    out[..., _PLUS_R, _PLUS_C] = bvv + av  # (1, 0), (0, 2), (2, 1)
    return out


_DIAG = np.arange(3)
_SQ_A, _SQ_B = np.array([1, 0, 0]), np.array([2, 2, 1])
_PAIR_A, _PAIR_B = np.array([0, 0, 1]), np.array([1, 2, 2])
_OTHER = np.array([2, 1, 0])
_MINUS_R, _MINUS_C = np.array([0, 2, 1]), np.array([1, 0, 2])
_PLUS_R, _PLUS_C = np.array([1, 0, 2]), np.array([0, 2, 1])


def skew(a: np.ndarray) -> np.ndarray:
    """``[a]x`` ``(3, 3)`` of one vector ``(3,)``: ``skew(a) @ v = a x v`` (and ``v @ skew(a) = v x a``)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=np.float64)


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``Rot(a, theta)`` ``(..., 3, 3)`` for unit axes ``(..., 3)`` (or one ``(3,)`` axis) and angles ``(...)``.

    One axis for all angles (a hinge): ``I + sin(theta) K + (1 - cos(theta)) K^2`` with the constant
    ``K = [a]x`` (three array operations); otherwise :func:`exp_so3` of ``a theta``.
    """
    a = np.asarray(axis, dtype=np.float64)
    t = np.asarray(angle, dtype=np.float64)
    if a.shape != (3,):
        return exp_so3(a * t[..., None])
    k = skew(a)
    return np.eye(3) + np.sin(t)[..., None, None] * k + (1.0 - np.cos(t))[..., None, None] * (k @ k)


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians ``(...)`` between rotation matrices ``a`` and ``b`` ``(..., 3, 3)``.

    Computed with atan2 from the relative rotation (exact near zero, unlike arccos(trace)).
    """
    rel = np.swapaxes(a, -1, -2) @ b
    return np.linalg.norm(rotation_log(rel), axis=-1)


def make_quaternions_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so that consecutive quaternions ``(F, ..., 4)`` lie in one hemisphere."""
    q = np.array(q, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.where(dots < 0.0, -1.0, 1.0)
    sign = np.concatenate([np.ones((1,) + flips.shape[1:]), np.cumprod(flips, axis=0)], axis=0)
    return q * sign[..., None]


def wrap_angle(d: np.ndarray) -> np.ndarray:
    """Angles (or angle differences) brought into [-pi, pi] by the nearest 2 pi shift."""
    return d - (2.0 * np.pi) * np.rint(d * (1.0 / (2.0 * np.pi)))


def _euler_rows_general(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`euler_rows_continuous` without ``previous``, for ``(..., F)`` arrays with ``F >= 2``."""
    da, dc = a[..., 1:] - a[..., :-1], c[..., 1:] - c[..., :-1]
    same = wrap_angle(da) ** 2 + wrap_angle(b[..., 1:] - b[..., :-1]) ** 2 + wrap_angle(dc) ** 2
    other = (wrap_angle(da + np.pi) ** 2 + wrap_angle(np.pi - b[..., 1:] - b[..., :-1]) ** 2
             + wrap_angle(dc + np.pi) ** 2)
    switch = other < same
    if switch.any():
        parity = np.zeros(a.shape, dtype=bool)
        parity[..., 1:] = np.cumsum(switch, axis=-1) % 2 == 1
        a, b, c = (np.where(parity, x + y, x) for x, y in ((a, np.pi), (b, np.pi - 2.0 * b), (c, np.pi)))
    out = []
    for x in (a, b, c):
        y = np.empty_like(x)
        y[..., :1] = x[..., :1]
        y[..., 1:] = x[..., :1] + np.cumsum(wrap_angle(x[..., 1:] - x[..., :-1]), axis=-1)
        out.append(y)
    return out[0], out[1], out[2]


#: Rows whose frame-to-frame steps all stay below this need no continuity work (see euler_rows_continuous).
_CALM_STEP = 0.25 * np.pi


def euler_rows_continuous(a: np.ndarray, b: np.ndarray, c: np.ndarray,
                          previous: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Euler continuity for three ``(..., F)`` arrays, frames last (see :func:`make_euler_continuous`).

    ``previous`` (``(..., 3)``), when given, is the already continuous triple of the frame before the
    first one: the result then continues from it (used to process a clip in chunks).

    Rows (leading indices) whose steps ``|a_f - a_{f-1}|``, ``|b_f - b_{f-1}|``, ``|c_f - c_{f-1}|``
    all stay below pi/4 are returned as they are: no 2 pi shift applies to a step below pi, and the
    other solution ``(a + pi, pi - b, c + pi)`` is always further away (its a and c steps alone
    exceed 3 pi/4 each, so its squared distance is over 9 pi^2/8, against under 3 pi^2/16). Only the
    other rows go through the general computation.
    """
    if previous is not None:
        p = np.asarray(previous, dtype=np.float64)
        a, b, c = (np.concatenate([p[..., n, None], x], axis=-1) for n, x in enumerate((a, b, c)))
    if a.shape[-1] < 2:
        out3 = (a.copy(), b.copy(), c.copy())
    else:
        shape = a.shape
        a2, b2, c2 = (np.asarray(x, dtype=np.float64).reshape(-1, shape[-1]) for x in (a, b, c))
        step = np.abs(a2[:, 1:] - a2[:, :-1])
        np.maximum(step, np.abs(b2[:, 1:] - b2[:, :-1]), out=step)
        np.maximum(step, np.abs(c2[:, 1:] - c2[:, :-1]), out=step)
        wild = np.flatnonzero(step.max(axis=-1) >= _CALM_STEP)
        o3 = (a2.copy(), b2.copy(), c2.copy())
        if wild.size:
            for o, x in zip(o3, _euler_rows_general(a2[wild], b2[wild], c2[wild]), strict=True):
                o[wild] = x
        out3 = tuple(o.reshape(shape) for o in o3)
    if previous is not None:
        out3 = tuple(x[..., 1:] for x in out3)
    return out3[0], out3[1], out3[2]


def make_euler_continuous(angles: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Make Euler triples continuous along axis 0, like Blender's ``to_euler(order, compat)``.

    Every frame has two solutions, ``A = (a, b, c)`` and ``B = (a + pi, pi - b, c + pi)`` (for
    any Tait-Bryan order), each defined up to 2 pi per angle. The distance between ``A_f`` and
    ``A_{f-1}`` (after the best 2 pi shift per angle) equals the one between ``B_f`` and
    ``B_{f-1}``, and ``A_f``-``B_{f-1}`` equals ``B_f``-``A_{f-1}``, so whether frame f switches
    solution does not depend on the choice made before: the choice is a cumulative parity, and
    the 2 pi shifts a cumulative sum of wrapped differences. Vectorised; no loop over frames.

    Args:
        angles: ``(F, ..., 3)`` radians as produced by :func:`matrix_to_euler`.
        previous: optional ``(..., 3)`` already continuous angles of the frame before the first.

    Returns:
        ``(F, ..., 3)`` radians describing the same rotations, with no 360 degree jumps.
    """
    a = np.moveaxis(np.asarray(angles, dtype=np.float64), 0, -1)  # (..., 3, F)
    x, y, z = euler_rows_continuous(a[..., 0, :], a[..., 1, :], a[..., 2, :], previous)
    return np.moveaxis(np.stack([x, y, z], axis=-2), -1, 0)


def euler_nearest(angles: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``(F, ..., 3)``: for each frame the Euler triple of ``angles``'s rotation nearest ``reference`` on that frame
    (either solution ``(a, b, c)`` or ``(a + pi, pi - b, c + pi)``, each angle shifted by 2 pi toward it), radians."""
    a = np.asarray(angles, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    other = a + np.array([np.pi, 0.0, np.pi])
    other[..., 1] = np.pi - a[..., 1]
    best, dist = None, None
    for cand in (a, other):
        cand = ref + wrap_angle(cand - ref)
        d = np.einsum("...i,...i->...", cand - ref, cand - ref)
        if best is None:
            best, dist = cand, d
        else:
            closer = d < dist
            best = np.where(closer[..., None], cand, best)
    return best


def anchored_euler(angles: np.ndarray, previous: np.ndarray | None = None, reference: np.ndarray | None = None,
                   after: np.ndarray | None = None) -> np.ndarray:
    """A run of Euler triples ``(F, ..., 3)`` between untouched frames: continuous from ``previous`` (the frame before
    it, :func:`make_euler_continuous`), or, when that lands on another solution than the frame after it
    (``after``) does, each frame's triple nearest ``reference`` (the untouched values the run replaces, on its
    frames: :func:`euler_nearest`), whichever jumps least from one frame to the next across the run and at both
    ends. So a run that ends next to a neighbour on the other Euler solution does not flip there (by 180 deg and
    more while the rotation turns a few degrees)."""
    cont = make_euler_continuous(angles, previous)
    if reference is None:
        return cont
    near = euler_nearest(angles, reference)

    def worst(x: np.ndarray) -> float:
        path = [x] if previous is None else [np.asarray(previous, dtype=np.float64)[None], x]
        if after is not None:
            path.append(np.asarray(after, dtype=np.float64)[None])
        path = np.concatenate(path, axis=0)
        return float(np.abs(np.diff(path, axis=0)).max(initial=0.0))

    return near if worst(near) < worst(cont) else cont
