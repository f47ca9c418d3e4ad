# SPDX-License-Identifier: GPL-3.0-or-later
"""Damped-least-squares (damped pseudoinverse) Jacobian IK, batched over frames (numpy only).

Model: see :mod:`addon.core.chain`. Per frame, the task error is

    e = [p_target - p_end ; w_o * log(R_target @ R_end^T)]        (6,)  or  (3,) position only

(``log`` is the world-frame rotation vector, whose norm equals ``|log(q_target^-1 q_hand)|``),
and the Jacobian's DOF columns are ``[w_i x (p_end - p_i) ; w_o * w_i]`` with ``w_i`` the
world axis of DOF ``i`` and ``p_i`` its joint's position. A step is

    dq = (J^T J + lambda^2 I)^-1 J^T e     (n_dof <= rows)   or   dq = J^T (J J^T + lambda^2 I)^-1 e   (else),

which are the same matrix (push-through identity); the smaller system is solved.

Two modes:

``seed``
    The write-up's loop, batched: ball joints are Euler XYZ (``Rx Ry Rz``), constant
    ``lambda = damping``, lengths in the skeleton's own units. Each iteration measures
    ``error = |e_p|^2 + |e_q|^2`` at the current pose, takes the step anyway, counts the
    iteration, returns "not converged" when ``iterations >= max_iterations`` and "converged"
    when ``error < seed_threshold`` (0.1), in that order, exactly as ``solveIKArm``.

``robust`` (default)
    Lengths in metres (``units_to_metres``). Ball joints use an incremental rotation
    ``R <- R @ exp([dq]x)`` about their local axes (no gimbal lock; ``q`` reports the rotation
    vector ``log(R)``); hinges ``theta <- theta + dtheta``. Levenberg-Marquardt damping per
    frame: a step that does not lower ``E = |e|^2`` is rejected and ``lambda`` grows 4x, an
    accepted one shrinks it 10x (down to ``1e-7``), so damping rises exactly where the
    linearisation fails (near singular or stretched configurations), the steps are Gauss-Newton
    elsewhere, and the error never increases. Steps are clamped to ``max_step`` radians; hinges
    are clamped to their limits (and a hinge held at a limit leaves the Jacobian while the error
    pushes it outward). In redundant cases (fewer task rows than DOF) a null-space term pulls
    toward a reference pose (the animated one): ``dq = z + J^+ (e - J z)``, ``z = s k (q_ref - q)``;
    the pull's scale ``s`` grows 2x on an accepted step and shrinks 4x on a rejected one, and
    while ``s > 0.05`` a rejection is blamed on the pull alone (lambda is kept). A frame stops when
    ``|e_p| <= tolerance`` (metres) and the angle error ``<= angle_tolerance`` (radians) (redundant
    cases: and the pose has settled, or ``settle_iterations`` more iterations have passed), when
    ``E`` stagnates, or at ``max_iterations``.

Frames that have stopped are frozen and dropped from the working arrays once they are a
quarter of them (active-set compression). The batched robust loop (:func:`_robust_batch`) holds
every per-frame quantity frames-last (``(..., A)``: each numpy call runs over contiguous frames),
keeps the Jacobian factored (ball rotation and lever, hinge columns) with a ball's share of
``J J^T`` in closed form, and solves the damped systems with a column-vectorised Cholesky, in
blocks of ``_BLOCK`` frames; single frames use :func:`addon.core.single_frame.robust_loop` (Python floats).
"""

from __future__ import annotations

import contextlib
import ctypes
import sys
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from .chain import BALL, ArmChain, ChainFrames, axis_angle_matrix
from .errors import SolverError
from .single_frame import (
    LAMBDA_FLOOR,
    PROGRESS_MIN,
    PROGRESS_WINDOW,
    PULL_BLAME,
    LoopResult,
    exp9,
    robust_loop,
    rotvec9,
    settle_limit,
    spd_solve,
)
from .transforms import euler_to_matrix, matrix_to_euler, rotation_log, wrap_angle

__all__ = ["IKResult", "solve_sequence", "solve_dls", "jacobian", "forward_kinematics", "local_rotations_from_q",
           "apply_step", "MODES", "STARTS"]

MODES = ("robust", "seed")
#: frames per block of the batched robust loop (numpy temporaries stay small and cache-resident)
_BLOCK = 4096
#: this many frames or fewer are solved one by one on Python floats (an iteration of the batched loop has a fixed
#: cost of ~0.4 ms in numpy calls, one frame's ~0.05 ms: restarts of a few frames would pay it 50-100 times)
_SINGLE_FRAMES = 6
#: up to this many (failed frame, restart) pairs are solved in one batch (lower latency than one restart at a time)
_SPECULATIVE_RESTARTS = 1024
STARTS = ("animated", "rest", "previous")
_EYE9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _find_mallopt():
    """glibc's ``mallopt`` (Linux), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return fn


_MALLOPT = _find_mallopt()
_M_TOP_PAD = -2  # mallopt's parameter number (malloc.h)
_TOP_PAD_DEFAULT = 128 * 1024  # glibc's default (mallopt(3))
#: heap slack kept during a batched solve: more than one block's temporaries (a block is <= _BLOCK frames)
_HEAP_SLACK = 64 << 20


@contextlib.contextmanager
def _heap_slack() -> Iterator[None]:
    """Keep ``_HEAP_SLACK`` bytes at the top of glibc's heap for the duration (restored after).

    The batched loop's numpy temporaries (0.2-1.3 MB each, tens of MB per iteration) are freed
    and allocated again every iteration; by default glibc gives the top of the heap back to the
    system whenever more than ~2x the largest chunk is free, so the same pages are faulted in
    again and again (measured: ~6,000 page faults and ~9% of the time of a 10,000-frame solve).
    With the slack the pages stay mapped. A no-op where ``mallopt`` is not glibc's.
    """
    set_ = _MALLOPT is not None and _MALLOPT(_M_TOP_PAD, _HEAP_SLACK) == 1
    try:
        yield
    finally:
        if set_:
            _MALLOPT(_M_TOP_PAD, _TOP_PAD_DEFAULT)


class IKResult(NamedTuple):
    """Per-frame IK results (F frames, n chain joints, n_dof DOF).

    Attributes:
        q: ``(F, n_dof)`` joint values, per joint in chain order: a ball gives 3 values
            (robust: rotation vector of its local rotation; seed: Euler XYZ angles), a hinge 1
            (angle about its axis). Radians.
        local_rotations: ``(F, n, 3, 3)`` full local rotation of each chain joint,
            ``R_fixed @ Rot(q)`` (the Blender layer's basis rotation).
        converged: ``(F,)`` True when the frame met the tolerances (seed: the write-up's test).
        iterations: ``(F,)`` steps taken.
        position_error: ``(F,)`` ``|p_target - p_end|`` at the returned pose, chain units.
        position_error_m: ``(F,)`` the same in metres.
        angle_error: ``(F,)`` radians between target and hand rotations (0 without a target).
        end_position: ``(F, 3)`` end effector at the returned pose (chain units).
        end_rotation: ``(F, 3, 3)`` last joint's world rotation at the returned pose.
        warnings: non-fatal notes (unconverged frames, ...).
        history: ``(max_iterations + 1, F)`` error ``E`` per iteration (robust: accepted
            ``|e|^2`` in metres; seed: the write-up's error), NaN after a frame stopped; None
            unless asked for.
    """

    q: np.ndarray
    local_rotations: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    position_error: np.ndarray
    position_error_m: np.ndarray
    angle_error: np.ndarray
    end_position: np.ndarray
    end_rotation: np.ndarray
    warnings: tuple[str, ...] = ()
    history: np.ndarray | None = None


# ----------------------------------------------------------------------------- small batched helpers


def _exp_so3(v: np.ndarray) -> np.ndarray:
    """``exp([v]x)`` for ``(..., 3)`` rotation vectors (series near zero, no division by 0)."""
    if v.size == 3:  # one vector (single-frame solves): Python floats, same formula
        return _exp_so3_one(v.reshape(3)).reshape(v.shape[:-1] + (3, 3))
    t2 = np.einsum("...i,...i->...", v, v)
    t = np.sqrt(t2)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out = np.empty(v.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1.0 - b * (y * y + z * z)
    out[..., 1, 1] = 1.0 - b * (x * x + z * z)
    out[..., 2, 2] = 1.0 - b * (x * x + y * y)
    out[..., 0, 1] = b * x * y - a * z
    out[..., 1, 0] = b * x * y + a * z
    out[..., 0, 2] = b * x * z + a * y
    out[..., 2, 0] = b * x * z - a * y
    out[..., 1, 2] = b * y * z - a * x
    out[..., 2, 1] = b * y * z + a * x
    return out


def _vee_skew(m: np.ndarray) -> np.ndarray:
    """``vee((M - M^T) / 2)``: ``sin(angle) * axis`` of a rotation ``M``."""
    return 0.5 * np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
                          axis=-1)


def _rotvec(m: np.ndarray) -> np.ndarray:
    """Rotation vector of rotations ``(A, 3, 3)`` with atan2; rows near pi use the quaternion route."""
    if m.shape[0] == 1:  # one rotation (single-frame solves): Python floats, same formula
        return _rotvec_one(m[0])[None]
    v = _vee_skew(m)
    s = np.sqrt(np.einsum("ai,ai->a", v, v))
    c = 0.5 * (m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2] - 1.0)
    ang = np.arctan2(s, c)
    safe = s > 1e-7
    out = v * np.where(safe, ang / np.where(safe, s, 1.0), 1.0)[:, None]
    bad = (~safe) & (c < 0.0)
    if bad.any():
        out[bad] = rotation_log(m[bad])
    return out


def _spd_solve(s: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``S x = b`` for symmetric positive definite ``S`` ``(A, k, k)``, ``b`` ``(A, k)``.

    Closed-form Cholesky ``S = L L^T`` vectorised over ``A``, then forward and back
    substitution, on frames-last copies (each operation is on a contiguous ``(A,)`` vector).
    Avoids LAPACK's per-matrix overhead on tiny systems; few systems go to LAPACK.
    """
    a, k = s.shape[0], s.shape[-1]
    if a <= 4:  # a few systems (single-frame solves, tails): plain Python floats, same results
        return np.array([spd_solve(si, bi) for si, bi in zip(s.tolist(), b.tolist())]).reshape(a, k)
    st = np.moveaxis(s, 0, -1).copy()  # (k, k, A)
    bt = b.T.copy()  # (k, A)
    low: list[list[np.ndarray]] = [[None] * k for _ in range(k)]  # type: ignore[list-item]
    for j in range(k):
        lj = low[j]
        acc = st[j, j].copy()
        for i in range(j):
            acc -= lj[i] * lj[i]
        d = np.sqrt(np.maximum(acc, 1e-300))
        lj[j] = d
        for r in range(j + 1, k):
            lr = low[r]
            acc = st[r, j].copy()
            for i in range(j):
                acc -= lr[i] * lj[i]
            acc /= d
            lr[j] = acc
    y: list[np.ndarray] = []
    for j in range(k):
        acc = bt[j].copy()
        for i in range(j):
            acc -= low[j][i] * y[i]
        acc /= low[j][j]
        y.append(acc)
    x = np.empty((k, a))
    for j in range(k - 1, -1, -1):
        acc = x[j]
        acc[:] = y[j]
        for i in range(j + 1, k):
            acc -= low[i][j] * x[i]
        acc /= low[j][j]
    return x.T


class _Consts(NamedTuple):
    """Chain constants in solver units."""

    types: tuple[str, ...]
    axes: np.ndarray  # (n, 3)
    end: np.ndarray  # (3,)
    dof_offsets: tuple[int, ...]
    n_dof: int
    hinge_cols: np.ndarray  # (nh,)
    hinge_joints: tuple[int, ...]
    ball_joints: tuple[int, ...]
    pre_identity: bool


def _consts(chain: ArmChain, frames: ChainFrames, scale: float, check_pre: bool = True) -> _Consts:
    types = tuple(chain.joint_types)
    hinge_joints = tuple(k for k, t in enumerate(types) if t != BALL)
    offs = chain.dof_offsets
    ident = False
    if check_pre:  # (only the solvers use pre_identity)
        pre_rot = np.asarray(frames.pre)[..., :3, :3]
        ident = bool(np.array_equal(pre_rot, np.broadcast_to(np.eye(3), pre_rot.shape)))
    return _Consts(types, np.asarray(chain.hinge_axes, dtype=np.float64), np.asarray(chain.end_offset) * scale,
                   offs, chain.n_dof, np.array([offs[k] for k in hinge_joints], dtype=np.int64), hinge_joints,
                   tuple(k for k, t in enumerate(types) if t == BALL), ident)


def _fk(c: _Consts, base_r: np.ndarray, base_p: np.ndarray, pre_r: np.ndarray | None, pre_t: np.ndarray,
        local: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], np.ndarray]:
    """World rotations, positions and pre-rotation frames of each chain joint, and the end point.

    Args:
        base_r, base_p: ``(A, 3, 3)``, ``(A, 3)`` base frame.
        pre_r: ``(A, n, 3, 3)`` or None (identity); pre_t: ``(A, n, 3)``.
        local: n arrays ``(A, 3, 3)`` of full local rotations.

    Returns:
        ``(R_k list, p_k list, C_k list (world rotation before L_k), p_end (A, 3))``.
    """
    r, p = base_r, base_p
    rs, ps, cs = [], [], []
    for k in range(len(c.types)):
        p = p + np.einsum("aij,aj->ai", r, pre_t[:, k])
        cr = r if pre_r is None else r @ pre_r[:, k]
        r = cr @ local[k]
        rs.append(r)
        ps.append(p)
        cs.append(cr)
    return rs, ps, cs, p + r @ c.end


def _axes_positions(c: _Consts, rs: list[np.ndarray], ps: list[np.ndarray], cs: list[np.ndarray],
                    euler: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """World axes ``(A, n_dof, 3)`` and joint positions ``(A, n_dof, 3)`` of every DOF.

    Robust parametrisation: a ball's axes are the columns of its world rotation (derivative of
    ``R exp([dq]x)``), a hinge's is ``R_world a``. Seed (``euler`` given, ``(A, n_dof)``):
    ``C e_x``, ``C Rx(q0) e_y``, ``R_world e_z`` for ``C Rx Ry Rz``.
    """
    a = rs[0].shape[0]
    w = np.empty((a, c.n_dof, 3))
    pos = np.empty((a, c.n_dof, 3))
    for k, t in enumerate(c.types):
        o = c.dof_offsets[k]
        if t == BALL:
            if euler is None:
                w[:, o:o + 3] = np.swapaxes(rs[k], 1, 2)
            else:
                q0 = euler[:, o]
                w[:, o] = cs[k][:, :, 0]
                w[:, o + 1] = cs[k][:, :, 1] * np.cos(q0)[:, None] + cs[k][:, :, 2] * np.sin(q0)[:, None]
                w[:, o + 2] = rs[k][:, :, 2]
            pos[:, o:o + 3] = ps[k][:, None, :]
        else:
            w[:, o] = rs[k] @ c.axes[k]
            pos[:, o] = ps[k]
    return w, pos


def _jacobian_t(w: np.ndarray, pos: np.ndarray, p_end: np.ndarray, rows: int, ow: float) -> np.ndarray:
    """``J^T`` ``(A, n_dof, rows)``: ``[w x (p_end - p), ow * w]``."""
    # component-first scratch (contiguous per component: much faster than strided last-axis writes)
    d = np.moveaxis(p_end[:, None, :] - pos, -1, 0)
    wt = np.moveaxis(w, -1, 0)
    jt = np.empty((rows,) + w.shape[:2])
    np.multiply(wt[1], d[2], out=jt[0])
    jt[0] -= wt[2] * d[1]
    np.multiply(wt[2], d[0], out=jt[1])
    jt[1] -= wt[0] * d[2]
    np.multiply(wt[0], d[1], out=jt[2])
    jt[2] -= wt[1] * d[0]
    if rows == 6:
        np.multiply(ow, wt, out=jt[3:])
    return np.moveaxis(jt, 0, -1)


def _dls_step(jt: np.ndarray, e: np.ndarray, lam2: np.ndarray, use_lapack: bool) -> np.ndarray:
    """Damped pseudoinverse step ``J^+ e`` (smaller of the two normal systems)."""
    n, m = jt.shape[1], jt.shape[2]
    solve = (lambda s, b: np.linalg.solve(s, b[..., None])[..., 0]) if use_lapack else _spd_solve
    if n <= m:
        s = jt @ np.swapaxes(jt, 1, 2)
        s[:, np.arange(n), np.arange(n)] += lam2[:, None]
        return solve(s, np.einsum("anm,am->an", jt, e))
    s = np.swapaxes(jt, 1, 2) @ jt
    s[:, np.arange(m), np.arange(m)] += lam2[:, None]
    return np.einsum("anm,am->an", jt, solve(s, e))


# ----------------------------------------------------------------------------- validation


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise SolverError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def _validate(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None,
              mode: str, start: str, damping: float, max_iterations: int, tolerance: float, angle_tolerance: float,
              orientation_weight: float, units_to_metres: float, limits: np.ndarray | None
              ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    if mode not in MODES:
        raise SolverError(f"mode must be one of {MODES}, got {mode!r}")
    if start not in STARTS:
        raise SolverError(f"start must be one of {STARTS}, got {start!r}")
    _check_positive("damping", damping)
    _check_positive("tolerance", tolerance)
    _check_positive("angle_tolerance", angle_tolerance)
    _check_positive("units_to_metres", units_to_metres)
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations or max_iterations < 1:
        raise SolverError(f"max_iterations must be an integer >= 1, got {max_iterations!r}")
    ow = float(orientation_weight)
    if not np.isfinite(ow) or ow < 0.0:
        raise SolverError(f"orientation_weight must be a finite number >= 0, got {orientation_weight!r}")
    f = frames.frame_count
    n = chain.n_joints
    tp = np.asarray(target_pos, dtype=np.float64)
    if tp.shape != (f, 3):
        raise SolverError(f"target_pos must have shape ({f}, 3), got {tp.shape}")
    tr = None if target_rot is None else np.asarray(target_rot, dtype=np.float64)
    if tr is not None and tr.shape != (f, 3, 3):
        raise SolverError(f"target_rot must have shape ({f}, 3, 3), got {tr.shape}")
    shapes = {"base_to_world": (frames.base_to_world, (f, 4, 4)), "pre": (frames.pre, (f, n, 4, 4)),
              "fixed_rot": (frames.fixed_rot, (f, n, 3, 3)), "q_animated": (frames.q_animated, (f, chain.n_dof))}
    for name, (arr, shape) in shapes.items():
        if np.shape(arr) != shape:
            raise SolverError(f"{name} must have shape {shape}, got {np.shape(arr)}")
    checks = [("target_pos", tp), ("base_to_world", frames.base_to_world), ("pre", frames.pre),
              ("fixed_rot", frames.fixed_rot), ("q_animated", frames.q_animated), ("end_offset", chain.end_offset),
              ("hinge_axes", chain.hinge_axes)]
    if tr is not None:
        checks.append(("target_rot", tr))
    for name, arr in checks:
        bad = ~np.isfinite(np.asarray(arr, dtype=np.float64))
        if bad.any():
            where = np.argwhere(bad)[0]
            raise SolverError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in where)})")
    lim = np.asarray(chain.limits if limits is None else limits, dtype=np.float64)
    if lim.shape != (chain.n_dof, 2) or np.isnan(lim).any() or (lim[:, 0] > lim[:, 1]).any():
        raise SolverError(f"limits must be ({chain.n_dof}, 2) with lower <= upper and no NaN, got {lim.tolist()}")
    return tp, tr, lim


# ----------------------------------------------------------------------------- public kinematics


def local_rotations_from_q(chain: ArmChain, frames: ChainFrames, q: np.ndarray, *, mode: str = "robust") -> np.ndarray:
    """Full local rotations ``(F, n, 3, 3)`` = ``R_fixed @ Rot(q)`` for joint values ``q`` ``(F, n_dof)``.

    ``mode="robust"``: ball values are rotation vectors; ``"seed"``: Euler XYZ (``Rx Ry Rz``).
    """
    q = np.asarray(q, dtype=np.float64)
    out = np.array(frames.fixed_rot, dtype=np.float64, copy=True)
    for k, t in enumerate(chain.joint_types):
        o = chain.dof_offsets[k]
        if t == BALL:
            out[:, k] = _exp_so3(q[:, o:o + 3]) if mode == "robust" else euler_to_matrix(q[:, o:o + 3], "XYZ")
        else:
            out[:, k] = out[:, k] @ axis_angle_matrix(chain.hinge_axes[k], q[:, o])
    return out


def forward_kinematics(chain: ArmChain, frames: ChainFrames, local_rotations: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chain FK: ``joint_to_world`` ``(F, n, 4, 4)``, end position ``(F, 3)`` and rotation ``(F, 3, 3)``.

    ``joint_to_world_k = base_to_world @ prod_{i<=k} (pre_i @ [L_i | 0])``, chain units.
    """
    c = _consts(chain, frames, 1.0, check_pre=False)
    base = np.asarray(frames.base_to_world, dtype=np.float64)
    lr = np.asarray(local_rotations, dtype=np.float64)
    rs, ps, _, p_end = _fk(c, base[:, :3, :3], base[:, :3, 3], frames.pre[..., :3, :3], frames.pre[..., :3, 3],
                           [lr[:, k] for k in range(chain.n_joints)])
    f = base.shape[0]
    out = np.zeros((f, chain.n_joints, 4, 4))
    out[..., 3, 3] = 1.0
    for k in range(chain.n_joints):
        out[:, k, :3, :3] = rs[k]
        out[:, k, :3, 3] = ps[k]
    return out, p_end, rs[-1]


def jacobian(chain: ArmChain, frames: ChainFrames, q: np.ndarray, *, mode: str = "robust",
             orientation: bool = True, orientation_weight: float = 1.0) -> np.ndarray:
    """Jacobian ``(F, 6, n_dof)`` (or ``(F, 3, n_dof)`` position only) at ``q``, chain units.

    Column ``i`` is ``[w_i x (p_end - p_i) ; orientation_weight * w_i]``: the derivative of the
    end position and of the end rotation's world rotation vector with respect to DOF ``i``
    of :func:`apply_step` at ``dq = 0``.
    """
    c = _consts(chain, frames, 1.0, check_pre=False)
    q = np.asarray(q, dtype=np.float64)
    base = np.asarray(frames.base_to_world, dtype=np.float64)
    lr = local_rotations_from_q(chain, frames, q, mode=mode)
    rs, ps, cs, p_end = _fk(c, base[:, :3, :3], base[:, :3, 3], frames.pre[..., :3, :3], frames.pre[..., :3, 3],
                            [lr[:, k] for k in range(chain.n_joints)])
    w, pos = _axes_positions(c, rs, ps, cs, q if mode == "seed" else None)
    return np.swapaxes(_jacobian_t(w, pos, p_end, 6 if orientation else 3, orientation_weight), 1, 2)


def apply_step(chain: ArmChain, frames: ChainFrames, q: np.ndarray, dq: np.ndarray, *, mode: str = "robust"
               ) -> np.ndarray:
    """The update the Jacobian differentiates: robust balls ``R <- R exp([dq]x)`` (q stays a
    rotation vector), seed balls and hinges ``q <- q + dq``. ``q``, ``dq``: ``(F, n_dof)``."""
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    out = q + dq
    if mode == "robust":
        for k, t in enumerate(chain.joint_types):
            if t == BALL:
                o = chain.dof_offsets[k]
                out[:, o:o + 3] = _rotvec(_exp_so3(q[:, o:o + 3]) @ _exp_so3(dq[:, o:o + 3]))
    return out


# ----------------------------------------------------------------------------- solvers


class _Problem(NamedTuple):
    base_r: np.ndarray
    base_p: np.ndarray
    pre_r: np.ndarray | None
    pre_t: np.ndarray
    fixed: np.ndarray  # (F, n, 3, 3)
    tp: np.ndarray
    tr: np.ndarray | None


def _take(pb: _Problem, idx: np.ndarray) -> _Problem:
    return _Problem(*(None if a is None else a[idx] for a in pb))


def _orientation_error(tr: np.ndarray, r_end: np.ndarray) -> np.ndarray:
    return _rotvec(tr @ np.swapaxes(r_end, 1, 2))


class _Out(NamedTuple):
    q: np.ndarray
    local: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    history: np.ndarray | None


def _skew_const(axis: np.ndarray) -> np.ndarray:
    """``[a]x`` of one constant axis ``(3,)``."""
    x, y, z = (float(v) for v in axis)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _seed_core(c: _Consts, pb: _Problem, q0: np.ndarray, damping: float, max_iter: int, ow: float,
               threshold: float, record: bool) -> _Out:
    f = q0.shape[0]
    q_all = q0.copy()
    conv = np.zeros(f, dtype=bool)
    iters = np.zeros(f, dtype=np.int64)
    hist = np.full((max_iter + 1, f), np.nan) if record else None
    rows = 6 if pb.tr is not None else 3
    idx = np.arange(f)
    p = pb
    q = q_all
    lam2 = None
    for it in range(max_iter):
        local = []
        for k, t in enumerate(c.types):
            o = c.dof_offsets[k]
            if t == BALL:
                local.append(euler_to_matrix(q[:, o:o + 3], "XYZ"))
            else:
                local.append(p.fixed[:, k] @ axis_angle_matrix(c.axes[k], q[:, o]))
        rs, ps, cs, p_end = _fk(c, p.base_r, p.base_p, p.pre_r, p.pre_t, local)
        e = np.empty((len(idx), rows))
        e[:, :3] = p.tp - p_end
        err = np.einsum("ai,ai->a", e[:, :3], e[:, :3])
        if rows == 6:
            eq = _orientation_error(p.tr, rs[-1])
            e[:, 3:] = ow * eq
            err = err + np.einsum("ai,ai->a", eq, eq)
        if hist is not None:
            hist[it, idx] = err
        w, pos = _axes_positions(c, rs, ps, cs, q)
        jt = _jacobian_t(w, pos, p_end, rows, ow)
        if lam2 is None or len(lam2) != len(idx):
            lam2 = np.full(len(idx), damping * damping)
        q = q + _dls_step(jt, e, lam2, use_lapack=True)
        n_it = it + 1
        stop_max = np.full(len(idx), n_it >= max_iter)
        stop_ok = (~stop_max) & (err < threshold)
        done = stop_max | stop_ok
        q_all[idx] = q
        iters[idx] = n_it
        conv[idx[stop_ok]] = True
        if done.all():
            break
        keep = ~done
        idx = idx[keep]
        q = q[keep]
        p = _take(p, keep)
    lr = np.empty((f, len(c.types), 3, 3))
    for k, t in enumerate(c.types):
        o = c.dof_offsets[k]
        lr[:, k] = (euler_to_matrix(q_all[:, o:o + 3], "XYZ") if t == BALL
                    else pb.fixed[:, k] @ axis_angle_matrix(c.axes[k], q_all[:, o]))
    return _Out(q_all, lr, conv, iters, hist)


def _rotvec_one(m: np.ndarray) -> np.ndarray:
    """:func:`_rotvec` of one rotation ``(3, 3)`` (Python floats)."""
    return np.array(rotvec9(m.reshape(9).tolist()))


def _exp_so3_one(v: np.ndarray) -> np.ndarray:
    """:func:`_exp_so3` of one rotation vector ``(3,)`` (Python floats)."""
    return np.array(exp9(*v.tolist())).reshape(3, 3)


# ----------------------------------------------------------------------------- frames-last batch kernels
# Arrays below hold frames on the LAST axis: a rotation is ``(..., 3, 3, A)``, a vector ``(..., 3, A)``, so
# every numpy call works on contiguous runs of A values (no per-matrix dispatch, no einsum); leading axes
# batch several joints into one call.


def _t(x: np.ndarray) -> np.ndarray:
    """Frames-first ``(A, ...)`` to a contiguous frames-last ``(..., A)`` copy."""
    return np.ascontiguousarray(np.moveaxis(x, 0, -1))


def _mm_t(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a @ b`` per frame for ``(..., 3, 3, A)`` rotations."""
    out = np.multiply(a[..., :, 0:1, :], b[..., 0:1, :, :], out=out)
    tmp = np.multiply(a[..., :, 1:2, :], b[..., 1:2, :, :])
    out += tmp
    np.multiply(a[..., :, 2:3, :], b[..., 2:3, :, :], out=tmp)
    out += tmp
    return out


def _mtm_t(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a^T @ b`` per frame for ``(..., 3, 3, A)`` rotations."""
    out = np.multiply(a[..., 0, :, None, :], b[..., 0, None, :, :], out=out)
    tmp = np.multiply(a[..., 1, :, None, :], b[..., 1, None, :, :])
    out += tmp
    np.multiply(a[..., 2, :, None, :], b[..., 2, None, :, :], out=tmp)
    out += tmp
    return out


def _mmt_t(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a @ b^T`` per frame for ``(..., 3, 3, A)`` rotations."""
    out = np.multiply(a[..., :, 0, None, :], b[..., None, :, 0, :], out=out)
    tmp = np.multiply(a[..., :, 1, None, :], b[..., None, :, 1, :])
    out += tmp
    np.multiply(a[..., :, 2, None, :], b[..., None, :, 2, :], out=tmp)
    out += tmp
    return out


def _mv_t(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` per frame: ``(..., 3, 3, A)`` by ``(..., 3, A)``."""
    out = a[..., :, 0, :] * v[..., 0, None, :]
    out += a[..., :, 1, :] * v[..., 1, None, :]
    out += a[..., :, 2, :] * v[..., 2, None, :]
    return out


def _mtv_t(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a^T @ v`` per frame: ``(..., 3, 3, A)`` by ``(..., 3, A)``."""
    out = a[..., 0, :, :] * v[..., 0, None, :]
    out += a[..., 1, :, :] * v[..., 1, None, :]
    out += a[..., 2, :, :] * v[..., 2, None, :]
    return out


def _mc_t(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` per frame for a constant ``(3,)`` vector."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    out = a[..., :, 0, :] * x
    out += a[..., :, 1, :] * y
    out += a[..., :, 2, :] * z
    return out


def _cross_t(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``u x v`` per frame for ``(..., 3, A)`` vectors."""
    out = np.empty(u.shape if u.shape == v.shape else np.broadcast_shapes(u.shape, v.shape))
    tmp = np.empty(out.shape[:-2] + out.shape[-1:])
    np.multiply(u[..., 1, :], v[..., 2, :], out=out[..., 0, :])
    np.multiply(u[..., 2, :], v[..., 1, :], out=tmp)
    out[..., 0, :] -= tmp
    np.multiply(u[..., 2, :], v[..., 0, :], out=out[..., 1, :])
    np.multiply(u[..., 0, :], v[..., 2, :], out=tmp)
    out[..., 1, :] -= tmp
    np.multiply(u[..., 0, :], v[..., 1, :], out=out[..., 2, :])
    np.multiply(u[..., 1, :], v[..., 0, :], out=tmp)
    out[..., 2, :] -= tmp
    return out


def _exp_so3_t(v: np.ndarray) -> np.ndarray:
    """:func:`_exp_so3` frames-last: ``(..., 3, A)`` rotation vectors to ``(..., 3, 3, A)``."""
    x, y, z = v[..., 0, :], v[..., 1, :], v[..., 2, :]
    sq = v * v
    xx, yy, zz = sq[..., 0, :], sq[..., 1, :], sq[..., 2, :]
    t2 = xx + yy
    t2 += zz
    t = np.sqrt(t2)
    small = t < 1e-6
    any_small = bool(small.any())
    ts = np.where(small, 1.0, t) if any_small else t
    a = np.sin(ts)
    a /= ts
    b = np.cos(ts)
    np.subtract(1.0, b, out=b)
    ts *= ts
    b /= ts
    if any_small:
        np.copyto(a, 1.0 - t2 / 6.0, where=small)
        np.copyto(b, 0.5 - t2 / 24.0, where=small)
    out = np.empty(v.shape[:-2] + (3, 3) + v.shape[-1:])
    for i, (p, q) in enumerate(((yy, zz), (xx, zz), (xx, yy))):
        o = out[..., i, i, :]
        np.add(p, q, out=o)
        o *= b
        np.subtract(1.0, o, out=o)
    bx, ax = b * x, a * x
    bxy, bxz, byz = bx * y, bx * z, b * y
    byz *= z
    ay, az = a * y, a * z
    np.subtract(bxy, az, out=out[..., 0, 1, :])
    np.add(bxy, az, out=out[..., 1, 0, :])
    np.add(bxz, ay, out=out[..., 0, 2, :])
    np.subtract(bxz, ay, out=out[..., 2, 0, :])
    np.subtract(byz, ax, out=out[..., 1, 2, :])
    np.add(byz, ax, out=out[..., 2, 1, :])
    return out


def _rotvec_t(m: np.ndarray) -> np.ndarray:
    """:func:`_rotvec` frames-last: ``(..., 3, 3, A)`` rotations to ``(..., 3, A)`` rotation vectors."""
    v = np.empty(m.shape[:-3] + (3,) + m.shape[-1:])
    np.subtract(m[..., 2, 1, :], m[..., 1, 2, :], out=v[..., 0, :])
    np.subtract(m[..., 0, 2, :], m[..., 2, 0, :], out=v[..., 1, :])
    np.subtract(m[..., 1, 0, :], m[..., 0, 1, :], out=v[..., 2, :])
    v *= 0.5
    sq = v * v
    s = sq[..., 0, :] + sq[..., 1, :]
    s += sq[..., 2, :]
    np.sqrt(s, out=s)
    c = m[..., 0, 0, :] + m[..., 1, 1, :]
    c += m[..., 2, 2, :]
    c -= 1.0
    c *= 0.5
    safe = s > 1e-7
    fac = np.arctan2(s, c)
    if safe.all():
        fac /= s
    else:
        fac /= np.where(safe, s, 1.0)
        np.copyto(fac, 1.0, where=~safe)
        bad = (~safe) & (c < 0.0)
        if bad.any():
            ix = np.nonzero(bad)
            lead, fr = ix[:-1], ix[-1]
            np.copyto(fac, 1.0, where=bad)
            v[lead + (slice(None), fr)] = rotation_log(m[lead + (slice(None), slice(None), fr)])
    v *= fac[..., None, :]
    return v


def _spd_solve_t(s: np.ndarray) -> np.ndarray:
    """Solve ``S x = b`` frames-last: ``s`` ``(k + 1, k + 1, A)`` holds SPD ``S`` (lower triangle) and ``b`` (row k).

    Cholesky ``S = L L^T`` entry by entry on ``(A,)`` vectors (one scratch vector, no temporaries);
    factoring the bordered matrix also runs the forward substitution (row k of the factor is
    ``y = L^-1 b``), then back substitution. Returns ``x`` ``(k, A)``.
    """
    k = s.shape[0] - 1
    a = s.shape[-1]
    low = np.empty((k + 1, k, a))
    inv = np.empty((k, a))  # 1 / L_jj
    tmp = np.empty(a)
    mul = np.multiply
    for j in range(k):
        lj, d = low[j], inv[j]
        d[...] = s[j, j]
        for i in range(j):
            d -= mul(lj[i], lj[i], out=tmp)
        np.maximum(d, 1e-300, out=d)
        np.sqrt(d, out=d)
        np.divide(1.0, d, out=d)
        for r in range(j + 1, k + 1):
            lr = low[r]
            acc = lr[j]
            acc[...] = s[r, j]
            for i in range(j):
                acc -= mul(lr[i], lj[i], out=tmp)
            acc *= d
    y = low[k]
    x = np.empty((k, a))
    for j in range(k - 1, -1, -1):
        acc = x[j]
        acc[...] = y[j]
        for i in range(j + 1, k):
            acc -= mul(low[i, j], x[i], out=tmp)
        acc *= inv[j]
    return x


def _robust_batch(c: _Consts, pb: _Problem, ball0: np.ndarray, theta0: np.ndarray, ref_ball: np.ndarray,
                  ref_theta: np.ndarray, lo: np.ndarray, hi: np.ndarray, damping: float, max_iter: int, tol: float,
                  ang_tol: float, ow: float, null_gain: float, null_tol: float, settle_iters: int, max_step: float,
                  hist: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """The batched :func:`_robust_core` loop on frames-last arrays (the steps of :func:`.single_frame.robust_loop`).

    The Jacobian is kept in factored form: per ball its world rotation ``R`` and lever
    ``d = p_end - p`` (columns ``[-[d]x R ; ow R]``), per hinge its explicit column. When the
    damped system is ``J J^T`` (more DOF than rows), a ball's share of it is closed-form
    (``R R^T = I``): ``[[|d|^2 I - d d^T, -ow [d]x], [ow [d]x, ow^2 I]]``.
    Frames that stop stay in the working arrays, frozen (no step is accepted), until the live
    ones are at most 3/4 of them; then the arrays are compressed.

    Returns ``(ball (F, nb, 3, 3), ball rotation vectors (F, nb, 3), theta (F, nh), hinge local rotations
    (F, nh, 3, 3), converged (F,), iterations (F,))``.
    """
    f = ball0.shape[0]
    nb, nh, nj, n = len(c.ball_joints), len(c.hinge_joints), len(c.types), c.n_dof
    rows = 6 if pb.tr is not None else 3
    redundant = rows < n and null_gain > 0.0
    structured = n > rows
    ball_pos = {k: i for i, k in enumerate(c.ball_joints)}
    hinge_pos = {k: i for i, k in enumerate(c.hinge_joints)}
    lo_c, hi_c = lo[:, None], hi[:, None]
    lo_b, hi_b = lo_c + 1e-12, hi_c - 1e-12
    end = c.end
    ow2 = ow * ow
    out_ball = np.empty((f, nb, 3, 3))
    out_qb = np.empty((f, nb, 3))
    out_theta = np.empty((f, nh))
    out_hl = np.empty((f, nh, 3, 3))
    conv = np.zeros(f, dtype=bool)
    iters = np.zeros(f, dtype=np.int64)

    base_r, base_p = _t(pb.base_r), _t(pb.base_p)
    pre_r = None if pb.pre_r is None else _t(pb.pre_r)  # (nj, 3, 3, A)
    pre_t = _t(pb.pre_t)  # (nj, 3, A)
    d = {"p0": base_p + _mv_t(base_r, pre_t[0]), "cr0": base_r if pre_r is None else _mm_t(base_r, pre_r[0]),
         "pre_t": pre_t, "tp": _t(pb.tp), "ball": _t(ball0), "theta": _t(theta0),
         "rt": _t(ref_theta)}
    d["rb"] = d["ball"].copy() if ref_ball is ball0 else _t(ref_ball)  # (the bake: start at the reference)
    if pre_r is not None:
        d["pre_r"] = pre_r
    if pb.tr is not None:
        d["tr"] = _t(pb.tr)
    if nh:  # Rodrigues terms: a hinge's local rotation R_fixed Rot(a, t) = h0 + sin(t) h1 + (1 - cos(t)) h2
        kx = np.stack([_skew_const(c.axes[k]) for k in c.hinge_joints])[..., None]  # (nh, 3, 3, 1)
        h0 = d["h0"] = _t(pb.fixed[:, list(c.hinge_joints)])
        d["h1"] = _mm_t(h0, kx)
        d["h2"] = _mm_t(h0, _mm_t(kx, kx))

    def hinge_locals(h0: np.ndarray, h1: np.ndarray, h2: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Hinge local rotations ``(nh, 3, 3, A)``: ``h0 + sin(theta) h1 + (1 - cos(theta)) h2``."""
        s_, c_ = np.sin(theta), np.cos(theta)
        np.subtract(1.0, c_, out=c_)
        hl = h1 * s_[:, None, None]
        hl += h0
        hl += h2 * c_[:, None, None]
        return hl

    def evaluate(d: dict[str, np.ndarray], ball: np.ndarray, theta: np.ndarray):
        """Task error, factored Jacobian and pull: ``(e, E, |e_p|, angle, R_balls, d_balls, hinge columns, z)``."""
        a = ball.shape[-1]
        if nh:
            hl = hinge_locals(d["h0"], d["h1"], d["h2"], theta)
        rw = np.empty((nb, 3, 3, a))
        wh = np.empty((nh, 3, a))
        ps = []
        r, p = None, d["p0"]
        for k in range(nj):
            if k == 0:
                cr = d["cr0"]
            else:
                p = p + _mv_t(r, d["pre_t"][k])
                cr = r if pre_r is None else _mm_t(r, d["pre_r"][k])
            if k in ball_pos:
                r = rw[ball_pos[k]] = _mm_t(cr, ball[ball_pos[k]])
            else:
                r = _mm_t(cr, hl[hinge_pos[k]])
                wh[hinge_pos[k]] = _mc_t(r, c.axes[k])
            ps.append(p)
        p_end = p + _mc_t(r, end)
        e = np.empty((rows, a))
        np.subtract(d["tp"], p_end, out=e[:3])
        pe2 = e[0] * e[0]
        pe2 += e[1] * e[1]
        pe2 += e[2] * e[2]
        zr = None
        if rows == 6 or redundant:
            m = np.empty((int(rows == 6) + (nb if redundant else 0), 3, 3, a))
            if rows == 6:
                _mmt_t(d["tr"], r, out=m[0])
            if redundant:
                _mtm_t(ball, d["rb"], out=m[int(rows == 6):])
            rv = _rotvec_t(m)
            if redundant:
                zr = rv[int(rows == 6):]  # q_ref - q of the balls in step coordinates (log(R^T R_ref))
        if rows == 6:
            eq = rv[0]
            ang = eq[0] * eq[0]
            ang += eq[1] * eq[1]
            ang += eq[2] * eq[2]
            big_e = ang * ow2
            big_e += pe2
            np.sqrt(ang, out=ang)
            np.multiply(eq, ow, out=e[3:])
        else:
            ang = np.zeros(a)
            big_e = pe2.copy()
        db = np.empty((nb, 3, a))
        for k in c.ball_joints:
            np.subtract(p_end, ps[k], out=db[ball_pos[k]])
        jh = np.empty((nh, rows, a))
        if nh:
            dh = np.empty((nh, 3, a))
            for k in c.hinge_joints:
                np.subtract(p_end, ps[k], out=dh[hinge_pos[k]])
            jh[:, :3] = _cross_t(wh, dh)
            if rows == 6:
                np.multiply(wh, ow, out=jh[:, 3:])
        return e, big_e, np.sqrt(pe2, out=pe2), ang, rw, db, jh, zr

    def explicit(rw: np.ndarray, db: np.ndarray, jh: np.ndarray) -> np.ndarray:
        """``J^T`` ``(n, rows, A)`` in internal order (ball DOF, then hinges)."""
        jt = np.empty((n, rows, rw.shape[-1]))
        wcols = np.swapaxes(rw, 1, 2)  # (nb, 3 columns, 3, A)
        for i in range(nb):
            jt[3 * i:3 * i + 3, :3] = _cross_t(wcols[i], db[i][None])
            if rows == 6:
                np.multiply(wcols[i], ow, out=jt[3 * i:3 * i + 3, 3:])
        jt[3 * nb:] = jh
        return jt

    ball, theta = d["ball"], d["theta"]
    e, big_e, perr, ang, rw, db, jh, zr = evaluate(d, ball, theta)
    lam = np.full(f, damping)
    lam_min, lam_max = max(damping * 1e-6, LAMBDA_FLOOR), damping * 1e6
    band = (0.25 * tol) ** 2 if redundant else 0.0
    if hist is not None:
        hist[0] = big_e
    task_ok = (perr <= tol) & (ang <= ang_tol)
    live = ~task_ok
    if redundant:
        z0 = np.add.reduce(zr * zr, axis=(0, 1)) + np.add.reduce((d["rt"] - theta) ** 2, axis=0)
        live |= np.sqrt(z0) * null_gain >= null_tol
    st = {"e": e, "big_e": big_e, "rw": rw, "db": db, "jh": jh, "zr": zr, "lam": lam, "nscale": np.ones(f),
          "slow": np.zeros(f, dtype=np.int64), "task_ok": task_ok, "live": live,
          "stop_it": np.zeros(f, dtype=np.int64), "idx": np.arange(f),
          "ok_for": np.zeros(f, dtype=np.int64), "e_mark": big_e.copy()}
    if zr is None:
        del st["zr"]

    def flush(sel: np.ndarray) -> None:
        """Write the results of the working frames ``sel`` (boolean)."""
        ix = np.flatnonzero(sel)
        g_ = st["idx"][ix]
        iters[g_], conv[g_] = st["stop_it"][ix], st["task_ok"][ix]
        ball_ = np.take(d["ball"], ix, axis=-1)
        out_ball[g_] = np.moveaxis(ball_, -1, 0)
        out_qb[g_] = np.moveaxis(_rotvec_t(ball_), -1, 0)
        th_ = np.take(d["theta"], ix, axis=-1)
        out_theta[g_] = th_.T
        if nh:
            hl_ = hinge_locals(*(np.take(d[h], ix, axis=-1) for h in ("h0", "h1", "h2")), th_)
            out_hl[g_] = np.moveaxis(hl_, -1, 0)


    def step(it: int, d: dict[str, np.ndarray], st: dict[str, np.ndarray]) -> None:
        """One LM iteration on a block of working frames (views; state updated in place)."""
        live = st["live"]
        ball, theta, e, big_e = d["ball"], d["theta"], st["e"], st["big_e"]
        rw, db, jh = st["rw"], st["db"], st["jh"]
        lam, nscale, task_ok = st["lam"], st["nscale"], st["task_ok"]
        a = len(live)
        # hinges held at a limit while the error pushes them outward leave the Jacobian
        blocked = None
        if nh:
            at_lo, at_hi = theta <= lo_b, theta >= hi_b
            if at_lo.any() or at_hi.any():
                g = np.add.reduce(jh * e, axis=1)  # (nh, A)
                blocked = (at_lo & (g < 0.0)) | (at_hi & (g > 0.0))
                if blocked.any():
                    jh = jh * (~blocked)[:, None, :]
                else:
                    blocked = None
        if redundant:
            gain_z = null_gain * nscale
            zb = st["zr"] * gain_z  # (nb, 3, A)
            zh = d["rt"] - theta
            zh *= gain_z
            if blocked is not None:
                zh *= ~blocked
            # rhs = e - J z
            rhs = e - np.add.reduce(jh * zh[:, None, :], axis=0)
            v = _mv_t(rw, zb)  # (nb, 3, A): R z_b
            rhs[:3] -= np.add.reduce(_cross_t(v, db), axis=0)
            if rows == 6:
                rhs[3:] -= np.add.reduce(v, axis=0) * ow
        else:
            rhs = e
        lam2 = lam * lam
        if structured:
            s = np.empty((rows + 1, rows + 1, a))
            s[rows, :rows] = rhs
            for r_ in range(rows):
                np.add.reduce(jh[:, r_, None, :] * jh[:, :r_ + 1], axis=0, out=s[r_, :r_ + 1])
            sq = np.add.reduce(db * db, axis=0)  # (3, A)
            tot = sq[0] + sq[1]
            tot += sq[2]
            for i in range(3):
                s[i, i] += tot
                s[i, i] -= sq[i]
            s[1, 0] -= np.add.reduce(db[:, 0] * db[:, 1], axis=0)
            s[2, 0] -= np.add.reduce(db[:, 0] * db[:, 2], axis=0)
            s[2, 1] -= np.add.reduce(db[:, 1] * db[:, 2], axis=0)
            if rows == 6:
                dsum = np.add.reduce(db, axis=0) * ow  # (3, A)
                s[3, 1] -= dsum[2]
                s[3, 2] += dsum[1]
                s[4, 0] += dsum[2]
                s[4, 2] -= dsum[0]
                s[5, 0] -= dsum[1]
                s[5, 1] += dsum[0]
                for i in range(3, 6):
                    s[i, i] += nb * ow2
            for i in range(rows):
                s[i, i] += lam2
            y = _spd_solve_t(s)
            u = _cross_t(db, y[None, :3])  # (nb, 3, A)
            if rows == 6:
                u += y[None, 3:] * ow
            dqb = _mtv_t(rw, u)
            dqh = np.add.reduce(jh * y, axis=1)
        else:
            jt = explicit(rw, db, jh)
            s = np.empty((n + 1, n + 1, a))
            for i in range(n):
                np.add.reduce(jt[i:] * jt[i], axis=1, out=s[i:n, i])
            np.add.reduce(jt * rhs, axis=1, out=s[n, :n])
            for i in range(n):
                s[i, i] += lam2
            dq_ = _spd_solve_t(s)
            dqb, dqh = dq_[:3 * nb].reshape(nb, 3, a), dq_[3 * nb:]
        if redundant:
            dqb += zb
            dqh += zh
        norm = np.add.reduce(dqb * dqb, axis=(0, 1)) + np.add.reduce(dqh * dqh, axis=0)
        np.sqrt(norm, out=norm)
        fac = np.minimum(1.0, max_step / np.maximum(norm, 1e-300))
        dqb *= fac
        dqh *= fac
        new_ball = _mm_t(ball, _exp_so3_t(dqb))
        new_theta = np.minimum(np.maximum(theta + dqh, lo_c), hi_c)
        e2, big_e2, perr2, ang2, rw2, db2, jh2, zr2 = evaluate(d, new_ball, new_theta)
        ok = big_e2 <= np.maximum(big_e, band) * (1.0 + 1e-12) + 1e-30
        ok &= live
        gain = big_e - big_e2
        slow = st["slow"].copy()
        st["slow"][...] = np.where(ok & (gain <= 1e-9 * big_e) & ~task_ok, slow + 1, np.where(ok, 0, slow))
        where = None if ok.all() else ok  # (a plain copy is cheaper than a masked one)
        for cur, new in ((ball, new_ball), (theta, new_theta), (e, e2), (big_e, big_e2), (st["rw"], rw2),
                         (db, db2), (st["jh"], jh2), (st.get("zr"), zr2)):
            if cur is not None:
                if where is None:
                    np.copyto(cur, new)
                else:
                    np.copyto(cur, new, where=where)
        grow = np.where(nscale > PULL_BLAME, 1.0, 4.0) if redundant else 4.0
        st["lam"][...] = np.minimum(np.maximum(np.where(ok, lam * 0.1, lam * grow), lam_min), lam_max)
        st["nscale"][...] = np.where(ok, np.minimum(1.0, nscale * 2.0), nscale * 0.25)
        if hist is not None:
            hist[it, st["idx"][live]] = big_e[live]
        task_ok = np.where(ok, (perr2 <= tol) & (ang2 <= ang_tol), task_ok)
        st["task_ok"][...] = task_ok
        if redundant:
            st["ok_for"][...] = np.where(task_ok, st["ok_for"] + 1, 0)
            ok_for = st["ok_for"]
            settled = task_ok & ((ok & (norm < null_tol)) | (ok_for >= settle_iters))
        else:
            settled = task_ok
        stagnated = (st["slow"] >= 3) | ((~ok) & (st["lam"] >= lam_max))
        if it % PROGRESS_WINDOW == 0:  # E fell by less than PROGRESS_MIN over the window (e.g. an unreachable target)
            stagnated |= ~task_ok & (big_e > st["e_mark"] * (1.0 - PROGRESS_MIN))
            st["e_mark"][...] = big_e
        newly = live & (settled | stagnated)
        st["stop_it"][newly] = it
        st["live"][...] = live & ~newly

    last_it = 0
    for it in range(1, max_iter + 1):
        live = st["live"]
        n_live = int(np.count_nonzero(live))
        if not n_live:
            break
        if n_live <= 0.75 * len(live):
            flush(~live)
            keep = np.flatnonzero(live)
            for key in d:
                d[key] = np.take(d[key], keep, axis=-1)
            for key in st:
                st[key] = np.take(st[key], keep, axis=-1)
            live = st["live"]
        a_all = len(live)
        nblk = -(-a_all // _BLOCK)
        for blk in range(nblk):
            sl = slice(blk * a_all // nblk, (blk + 1) * a_all // nblk)
            step(it, {k: v[..., sl] for k, v in d.items()}, {k: v[..., sl] for k, v in st.items()})
        last_it = it
    st["stop_it"][st["live"]] = last_it
    flush(np.ones(len(st["live"]), dtype=bool))
    far = (out_ball[..., 0, 0] + out_ball[..., 1, 1] + out_ball[..., 2, 2]) < 1.0  # past 90 deg: the robust log
    if far.any():
        out_qb[far] = rotation_log(out_ball[far])
    return out_ball, out_qb, out_theta, out_hl, conv, iters


def _robust_one(c: _Consts, pb: _Problem, ball0: np.ndarray, theta0: np.ndarray, ref_ball: np.ndarray,
                ref_theta: np.ndarray, lo: np.ndarray, hi: np.ndarray, damping: float, max_iter: int, tol: float,
                ang_tol: float, ow: float, null_gain: float, null_tol: float, settle_iters: int, max_step: float,
                record: bool, i: int = 0) -> LoopResult:
    """Frame ``i`` of :func:`_robust_core`: :func:`~addon.core.single_frame.robust_loop` on Python floats,
    without the batch machinery."""
    nj = len(c.types)
    pre_r = [_EYE9] * nj if pb.pre_r is None else pb.pre_r[i].reshape(nj, 9).tolist()
    tr = None if pb.tr is None else pb.tr[i].reshape(9).tolist()
    return robust_loop([t == BALL for t in c.types], c.axes.tolist(), pb.fixed[i].reshape(nj, 9).tolist(),
                       tuple(c.end.tolist()), (pb.base_r[i].reshape(9).tolist(), pb.base_p[i].tolist()),
                       list(zip(pre_r, pb.pre_t[i].tolist())), pb.tp[i].tolist(), tr,
                       ball0.reshape(-1, 9).tolist(), theta0.tolist(), ref_ball.reshape(-1, 9).tolist(),
                       ref_theta.tolist(), lo.tolist(), hi.tolist(), damping=damping, max_iterations=max_iter,
                       tolerance=tol, angle_tolerance=ang_tol, orientation_weight=ow, null_space_gain=null_gain,
                       null_space_tolerance=null_tol, settle_iterations=settle_iters, max_step=max_step,
                       record_history=record)


def _robust_core(c: _Consts, pb: _Problem, ball0: np.ndarray, theta0: np.ndarray, ref_ball: np.ndarray,
                 ref_theta: np.ndarray, lim: np.ndarray, damping: float, max_iter: int, tol: float, ang_tol: float,
                 ow: float, null_gain: float, null_tol: float, settle_iters: int, max_step: float,
                 record: bool) -> _Out:
    """Levenberg-Marquardt DLS over the active frames; lengths in metres. See the module docstring."""
    f = ball0.shape[0]
    hcols = c.hinge_cols
    lo, hi = lim[hcols, 0], lim[hcols, 1]
    out_theta = np.clip(theta0, lo, hi)
    conv = np.zeros(f, dtype=bool)
    iters = np.zeros(f, dtype=np.int64)
    hist = np.full((max_iter + 1, f), np.nan) if record else None
    lr = np.empty((f, len(c.types), 3, 3))
    q = np.empty((f, c.n_dof))
    if f <= _SINGLE_FRAMES:  # drags (solve_dls) and small restart batches: no batch machinery
        for i in range(f):
            res = _robust_one(c, pb, ball0[i], out_theta[i], ref_ball[i], ref_theta[i], lo, hi, damping, max_iter,
                              tol, ang_tol, ow, null_gain, null_tol, settle_iters, max_step, record, i)
            lr[i] = np.array(res.local).reshape(-1, 3, 3)
            out_theta[i], conv[i], iters[i] = res.theta, res.converged, res.iterations
            for k in c.ball_joints:
                o = c.dof_offsets[k]
                q[i, o:o + 3] = _rotvec_one(lr[i, k])
            if hist is not None:
                hist[:, i] = res.history
    else:
        out_ball, qb, out_theta, hl, conv, iters = _robust_batch(c, pb, ball0, out_theta, ref_ball, ref_theta, lo,
                                                                 hi, damping, max_iter, tol, ang_tol, ow, null_gain,
                                                                 null_tol, settle_iters, max_step, hist)
        for i, k in enumerate(c.ball_joints):
            lr[:, k] = out_ball[:, i]
            o = c.dof_offsets[k]
            q[:, o:o + 3] = qb[:, i]
        lr[:, list(c.hinge_joints)] = hl
    q[:, hcols] = out_theta
    return _Out(q, lr, conv, iters, hist)


def _pose_deviation(ball: np.ndarray, ref_ball: np.ndarray, theta: np.ndarray, ref_theta: np.ndarray) -> np.ndarray:
    """Per frame, the largest joint angle (radians) between a pose and the reference pose.

    Balls: rotations ``(A, nb, 3, 3)``, by ``|R - R_ref|_F = sqrt(8) sin(angle / 2)`` (stable at small
    angles, no logarithm); hinges ``(A, nh)``: the angle difference (same axis, same kept rotation).
    """
    out = np.zeros(len(ball))
    if ball.shape[1]:
        diff = (ball - ref_ball).reshape(len(ball), -1, 9)
        fro2 = np.einsum("anj,anj->an", diff, diff).max(axis=1)
        out = 2.0 * np.arcsin(np.minimum(np.sqrt(fro2 / 8.0), 1.0))
    if theta.shape[1]:
        out = np.maximum(out, np.abs(wrap_angle(theta - ref_theta)).max(axis=1))
    return out


def _end_pose(c: _Consts, base: np.ndarray, pre: np.ndarray, lr: np.ndarray, tr: np.ndarray | None,
              end: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`forward_kinematics`' end position and rotation (chain units) and the angle error, frames-last inside."""
    r, p = _t(base[:, :3, :3]), _t(base[:, :3, 3])
    pre_r = None if c.pre_identity else _t(pre[..., :3, :3])
    pre_t, loc = _t(pre[..., :3, 3]), _t(lr)
    for k in range(len(c.types)):
        p = p + _mv_t(r, pre_t[k])
        r = _mm_t(r if pre_r is None else _mm_t(r, pre_r[k]), loc[k])
    p = p + _mc_t(r, end)
    if tr is None:
        ang = np.zeros(p.shape[-1])
    else:
        rv = _rotvec_t(_mmt_t(_t(tr), r))
        ang = np.sqrt(np.sum(rv * rv, axis=0))
    return p.T, np.moveaxis(r, -1, 0), ang


def _residual(chain: ArmChain, frames: ChainFrames, sel: np.ndarray, local: np.ndarray, tp: np.ndarray,
              tr: np.ndarray | None, ow: float, scale: float) -> np.ndarray:
    """``|e|^2`` (solver units) of frames ``sel`` posed with ``local`` rotations."""
    sub = ChainFrames(*(np.asarray(a)[sel] for a in frames))
    _, p_end, r_end = forward_kinematics(chain, sub, local)
    out = np.sum(((tp[sel] - p_end) * scale) ** 2, axis=-1)
    if tr is not None:
        out = out + ow * ow * np.sum(_orientation_error(tr[sel], r_end) ** 2, axis=-1)
    return out


def solve_sequence(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
                   *, mode: str = "robust", damping: float = 0.1, max_iterations: int = 100,
                   tolerance: float = 1e-5, angle_tolerance: float = 1.0e-4, orientation_weight: float = 1.0,
                   units_to_metres: float = 1.0, start: str = "animated", limits: np.ndarray | None = None,
                   null_space_gain: float = 0.8, null_space_tolerance: float = 1e-4, settle_iterations: int = 2,
                   reference: np.ndarray | None = None, max_step: float = 0.6,
                   seed_threshold: float = 0.1, previous_stride: int = 4, restarts: int = 5,
                   continuity_sweeps: int = 64,
                   record_history: bool = False) -> IKResult:
    """Solve the chain's IK on every frame of a clip, vectorised over frames.

    Args:
        chain: the :class:`~addon.core.chain.ArmChain`.
        frames: its per-frame inputs (F frames, chain units).
        target_pos: ``(F, 3)`` end effector targets, chain units (world frame).
        target_rot: ``(F, 3, 3)`` world rotation targets of the last joint, or None for position only.
        mode: ``"robust"`` (default) or ``"seed"`` (the write-up's loop; see the module docstring).
        damping: lambda > 0 (seed: constant; robust: initial value of the adaptive damping,
            with J in metres and ``orientation_weight`` metres per radian).
        max_iterations: steps per frame, >= 1.
        tolerance: robust: position tolerance in metres (> 0). Default 0.01 mm.
        angle_tolerance: robust: orientation tolerance in radians (> 0). Default ~0.0057 deg.
        orientation_weight: weight of the orientation rows (robust: metres per radian; seed:
            skeleton units per radian), >= 0.
        units_to_metres: metres per chain unit (robust only).
        start: ``"animated"`` (the frame's animated pose), ``"rest"`` (balls identity, hinges
            0 clamped into the limits) or ``"previous"`` (the solution of frame f-1; frames are
            solved in ``previous_stride`` interleaved passes, the first from the animated pose).
        limits: ``(n_dof, 2)`` radians overriding ``chain.limits`` (hinge rows are enforced in robust mode).
        null_space_gain: robust: gain k of the null-space pull (redundant cases only), >= 0.
        null_space_tolerance: robust, redundant cases: once the task is within tolerance, keep
            stepping (null-space motion) until the step norm is below this many radians, so the
            pose settles on the solution nearest the reference (smooth over frames).
        settle_iterations: robust, redundant cases: at most this many iterations of that settling
            after the task came within tolerance (0: no limit, settle to ``null_space_tolerance``).
            The pull converges linearly where the nearest solution is far from the reference, so
            an unlimited settle costs many iterations on a few frames.
        reference: ``(F, n_dof)`` robust-parametrisation pose for the pull; defaults to the animated pose.
        max_step: robust: largest step norm in radians per iteration.
        seed_threshold: seed: stop when ``|e_p|^2 + |e_q|^2`` is below this (0.1 in the write-up).
        previous_stride: number of interleaved passes for ``start="previous"``.
        restarts: robust: frames that stop unconverged are solved again from up to this many
            other starts (hinges at 1/2, 1/100 and 1/4 of their limited range: a straight arm
            at its hyperextension stop, or bent the wrong way through the straight singularity,
            is a local minimum; then the shoulder ball turned 86 deg about its local z and x),
            and the best result is kept.
        continuity_sweeps: robust, redundant chains: sweeps of the continuity repair (a frame
            whose pose is > 1 deg from the reference and > 3x (+0.5 deg) farther than its nearer neighbour is
            solved again from the nearer neighbour's solution); 0 disables it.
        record_history: fill :attr:`IKResult.history`.

    Returns:
        The :class:`IKResult`.

    Raises:
        SolverError: an option out of range, a shape mismatch, or NaN/inf in the inputs.
    """
    tp, tr, lim = _validate(chain, frames, target_pos, target_rot, mode, start, damping, max_iterations, tolerance,
                            angle_tolerance, orientation_weight, units_to_metres, limits)
    if float(null_space_gain) < 0.0 or not np.isfinite(null_space_gain):
        raise SolverError(f"null_space_gain must be a finite number >= 0, got {null_space_gain!r}")
    _check_positive("max_step", max_step)
    if isinstance(settle_iterations, bool) or int(settle_iterations) != settle_iterations or settle_iterations < 0:
        raise SolverError(f"settle_iterations must be an integer >= 0, got {settle_iterations!r}")
    settle = settle_limit(settle_iterations)
    _check_positive("seed_threshold", seed_threshold)
    if int(previous_stride) < 1:
        raise SolverError(f"previous_stride must be an integer >= 1, got {previous_stride!r}")
    f = frames.frame_count
    scale = float(units_to_metres) if mode == "robust" else 1.0
    c = _consts(chain, frames, scale)
    base = np.asarray(frames.base_to_world, dtype=np.float64)
    pre = np.asarray(frames.pre, dtype=np.float64)
    pb = _Problem(base[:, :3, :3], base[:, :3, 3] * scale, None if c.pre_identity else pre[..., :3, :3],
                  pre[..., :3, 3] * scale, np.asarray(frames.fixed_rot, dtype=np.float64), tp * scale, tr)
    qa = np.asarray(frames.q_animated, dtype=np.float64)
    hcols = c.hinge_cols
    anim_rot = np.asarray(frames.anim_rot, dtype=np.float64)
    if mode == "seed":
        q_anim = qa.copy()
        for k in c.ball_joints:
            o = c.dof_offsets[k]
            q_anim[:, o:o + 3] = matrix_to_euler(anim_rot[:, k], "XYZ")
    else:
        q_anim = qa
    q_rest = np.zeros_like(qa)
    q_rest[:, hcols] = np.clip(0.0, lim[hcols, 0], lim[hcols, 1])
    ref = qa if reference is None else np.asarray(reference, dtype=np.float64)
    if ref.shape != qa.shape or not np.isfinite(ref).all():
        raise SolverError(f"reference must be a finite ({f}, {chain.n_dof}) array")
    ref_ball = np.stack([_exp_so3(ref[:, c.dof_offsets[k]:c.dof_offsets[k] + 3]) for k in c.ball_joints], axis=1) \
        if c.ball_joints else np.zeros((f, 0, 3, 3))
    ow = float(orientation_weight)

    def run(sel: np.ndarray, q0: np.ndarray, from_ref: bool = False) -> _Out:
        """Solve frames ``sel`` from ``q0`` (``from_ref``: ``q0`` is the reference pose there)."""
        whole = len(sel) == f and bool(np.array_equal(sel, np.arange(f)))  # no copies (the cores only read)
        sub = pb if whole else _take(pb, sel)
        if mode == "seed":
            return _seed_core(c, sub, q0, float(damping), int(max_iterations), ow, float(seed_threshold),
                              record_history)
        rb = ref_ball if whole else ref_ball[sel]
        if from_ref:
            ball0 = rb
        else:
            ball0 = np.stack([_exp_so3(q0[:, c.dof_offsets[k]:c.dof_offsets[k] + 3]) for k in c.ball_joints],
                             axis=1) if c.ball_joints else np.zeros((len(sel), 0, 3, 3))
        # A near-singular system with a tiny damping can overflow in the solve; such a step is
        # non-finite, fails the acceptance test and only raises the damping, so the overflow itself
        # is expected here and must not surface as a numpy warning.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"), \
                (_heap_slack() if len(sel) > 1 else contextlib.nullcontext()):
            return _robust_core(c, sub, ball0, q0[:, hcols], rb,
                                ref[sel][:, hcols], lim, float(damping), int(max_iterations), float(tolerance),
                                float(angle_tolerance), ow, float(null_space_gain), float(null_space_tolerance),
                                settle, float(max_step), record_history)

    # A target farther from the chain's first joint (fixed per frame) than the chain is long cannot be reached from
    # any start: such frames get no restarts once their first attempt has stopped on its own (it has stretched the
    # chain toward the target; one still creeping at the iteration limit gets them).
    first_joint = base[:, :3, 3] + np.einsum("fij,fj->fi", base[:, :3, :3], pre[:, 0, :3, 3])
    length = np.linalg.norm(pre[:, 1:, :3, 3], axis=-1).sum(axis=1) + float(np.linalg.norm(chain.end_offset))
    out_of_reach = np.linalg.norm(tp - first_joint, axis=1) - length > float(tolerance) / scale
    lo_h, hi_h = lim[hcols, 0], lim[hcols, 1]
    span = np.where(np.isfinite(hi_h - lo_h), hi_h - lo_h, 2.0 * np.pi)
    low_end = np.where(np.isfinite(lo_h), lo_h, -np.pi)

    def restart_start(q0: np.ndarray, frac: float, turn: tuple[float, float, float] | None) -> np.ndarray:
        q1 = q0.copy()
        q1[:, hcols] = low_end + frac * span
        if turn is not None:
            for k in c.ball_joints[-1:]:  # turn the shoulder ball about one local axis
                o_ = c.dof_offsets[k]
                q1[:, o_:o_ + 3] = _rotvec(_exp_so3(q1[:, o_:o_ + 3]) @ _exp_so3(np.array(turn)))
        return q1

    def run_restarts(sel: np.ndarray, q0: np.ndarray, from_ref: bool = False) -> _Out:
        o = run(sel, q0, from_ref)
        if mode == "seed":
            return o
        # out of reach and stopped before the iteration limit: the first attempt has stretched as far as it goes
        settled_out = out_of_reach[sel] & (o.iterations < int(max_iterations))
        plan = ((0.5, None), (0.01, None), (0.25, None), (0.5, (0.0, 0.0, 1.5)), (0.5, (1.5, 0.0, 0.0)))
        plan = plan[:max(0, int(restarts))]
        tries: dict[int, tuple[np.ndarray, _Out]] = {}
        for r, (frac, turn) in enumerate(plan):
            bad = np.flatnonzero(~o.converged & ~settled_out)
            if not len(bad):
                break
            if r not in tries and 0 < len(bad) * min(3, len(plan) - r) <= _SPECULATIVE_RESTARTS:
                # Few failures: solve this and the next restarts of every failed frame in one batch
                # (a frame's solve does not depend on the others in its batch); they are then kept
                # in plan order exactly as one restart at a time.
                wave = range(r, min(r + 3, len(plan)))
                m = len(bad)
                both = run(np.tile(sel[bad], len(wave)), np.concatenate([restart_start(q0[bad], *plan[w])
                                                                         for w in wave]))
                for j, w in enumerate(wave):
                    tries[w] = (bad, _Out(*(a_[j * m:(j + 1) * m] for a_ in both[:4]), None))
            if r in tries:
                ids, tr_ = tries[r]
                pos = np.searchsorted(ids, bad)
                o2 = _Out(*(a_[pos] for a_ in tr_[:4]), None)
            else:
                o2 = run(sel[bad], restart_start(q0[bad], frac, turn))
            e_old = _residual(chain, frames, sel[bad], o.local[bad], tp, tr, ow, scale)
            e_new = _residual(chain, frames, sel[bad], o2.local, tp, tr, ow, scale)
            better = o2.converged | ((~o.converged[bad]) & (e_new < e_old))
            take = bad[better]
            o.q[take], o.local[take], o.converged[take] = o2.q[better], o2.local[better], o2.converged[better]
            o.iterations[take] += o2.iterations[better]
        return o

    if start in ("animated", "rest"):
        outs = [(np.arange(f), run_restarts(np.arange(f), (q_anim if start == "animated" else q_rest).copy(),
                                            start == "animated" and reference is None and mode == "robust"))]
    else:
        outs = []
        q_prev = np.empty((f, chain.n_dof))
        stride = min(int(previous_stride), f)
        for pss in range(stride):
            sel = np.arange(pss, f, stride)
            q0 = q_anim[sel].copy() if pss == 0 else q_prev[sel - 1]
            o = run_restarts(sel, q0)
            q_prev[sel] = o.q
            outs.append((sel, o))
    q = np.empty((f, chain.n_dof))
    lr = np.empty((f, chain.n_joints, 3, 3))
    conv = np.empty(f, dtype=bool)
    iters = np.empty(f, dtype=np.int64)
    for sel, o in outs:
        q[sel], lr[sel], conv[sel], iters[sel] = o.q, o.local, o.converged, o.iterations
    rows = 6 if tr is not None else 3
    if mode == "robust" and rows < chain.n_dof and f > 1 and null_space_gain > 0.0:
        # Redundant chains have several solution branches; a frame that lands on another branch
        # than its neighbours (far from the reference while they are close) is solved again from
        # a neighbour's solution (temporal continuity), a few sweeps so runs of such frames heal.
        balls = list(c.ball_joints)
        ref_h = ref[:, hcols]
        dev = _pose_deviation(lr[:, balls], ref_ball, q[:, hcols], ref_h) if continuity_sweeps > 0 else None
        reach = 4
        for _ in range(int(continuity_sweeps)):
            nb_dev = np.minimum(np.r_[np.inf, dev[:-1]], np.r_[dev[1:], np.inf])
            out = np.flatnonzero((dev > np.radians(1.0)) & (dev > 3.0 * nb_dev + np.radians(0.5)))
            if not len(out):
                break
            left = np.r_[np.inf, dev[:-1]][out] <= np.r_[dev[1:], np.inf][out]
            src = np.where(left, out - 1, out + 1)
            # a flagged frame is usually the end of a run of frames on the other branch: the run's
            # next frames (away from the source) start from the same solution, so a run of length L
            # heals in about L / (2 * reach) sweeps instead of L / 2
            step = np.where(left, 1, -1)
            deeper = out[:, None] + step[:, None] * np.arange(reach)
            inside = (deeper >= 0) & (deeper < f)
            far_ = dev[np.clip(deeper, 0, f - 1)]
            inside[:, 1:] &= (far_[:, 1:] > np.radians(1.0)) & (far_[:, 1:] > 3.0 * dev[src][:, None] + np.radians(0.5))
            inside = np.logical_and.accumulate(inside, axis=1)  # the run stops at its first frame near the source
            out, where_first = np.unique(deeper[inside], return_index=True)
            src = np.broadcast_to(src[:, None], deeper.shape)[inside][where_first]
            reach = min(2 * reach, 64)
            o2 = run(out, q[src].copy())
            lr2 = o2.local
            dev2 = _pose_deviation(lr2[:, balls], ref_ball[out], o2.q[:, hcols], ref_h[out])
            better = o2.converged & (dev2 < dev[out])
            take = out[better]
            if not len(take):
                break
            q[take], lr[take], conv[take] = o2.q[better], lr2[better], o2.converged[better]
            dev[take] = dev2[better]
            iters[take] += o2.iterations[better]
    hist = np.full((int(max_iterations) + 1, f), np.nan) if record_history else None
    for sel, o in outs:
        if hist is not None and o.history is not None:
            hist[:, sel] = o.history
    if f > 4:
        p_end, r_end, ang = _end_pose(c, base, pre, lr, tr, np.asarray(chain.end_offset, dtype=np.float64))
    else:
        _, p_end, r_end = forward_kinematics(chain, frames, lr)
        ang = np.zeros(f) if tr is None else np.linalg.norm(_orientation_error(tr, r_end), axis=-1)
    perr = np.linalg.norm(tp - p_end, axis=-1)
    warnings = []
    if not conv.all():
        bad = np.flatnonzero(~conv)
        warnings.append(f"{len(bad)} of {f} frames did not converge (first: frame {int(bad[0])}, "
                        f"max position error {float(perr[bad].max()) * units_to_metres * 1000.0:.3g} mm)")
    return IKResult(q, lr, conv, iters, perr, perr * float(units_to_metres), ang, p_end, r_end, tuple(warnings),
                    hist)


def solve_dls(chain: ArmChain, frames: ChainFrames, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
              **options: object) -> IKResult:
    """Single-frame convenience: ``target_pos`` ``(3,)``, ``target_rot`` ``(3, 3)`` or None, one-frame ``frames``.

    Same options as :func:`solve_sequence`; returns a one-frame :class:`IKResult`.
    """
    if frames.frame_count != 1:
        raise SolverError(f"solve_dls needs one frame, got {frames.frame_count}")
    tp = np.asarray(target_pos, dtype=np.float64).reshape(1, 3)
    tr = None if target_rot is None else np.asarray(target_rot, dtype=np.float64).reshape(1, 3, 3)
    return solve_sequence(chain, frames, tp, tr, **options)  # type: ignore[arg-type]
