# SPDX-License-Identifier: GPL-3.0-or-later
"""Hypothesis strategies and property checks for fuzzing the DLS IK solver (numpy only, no bpy).

Shared by ``test_fuzz_solver.py`` (fixed case count and seed, CI) and ``tools/fuzz.py`` (long run).
A case is a random chain (1 to 4 BALL/HINGE joints, random offsets including zero-length ones,
random pre-rotations, random or explicit hinge axes, random limits including locked and
one-sided ones), a few frames of random animation, a target family (near, reachable, far, on
the root, at or beyond the straight-arm singularity, at the base origin), with or without an
orientation target, and random options (damping, orientation weight, tolerances, units, start,
iterations) in either mode. The checks recompute forward kinematics independently of the solver
(their own Rodrigues, Euler and 4x4 products) from the returned ``q`` and rotations.

Only hypothesis APIs that Debian's old hypothesis (Blender 3.4) also has are used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from fuzz_strategies import Property
from hypothesis import strategies as st

from addon.core.chain import BALL, HINGE, ArmChain, ChainFrames, make_chain_frames
from addon.core.errors import MocapIKError, SolverError
from addon.core.solver import IKResult, SolverOptions, solve_dls, solve_sequence

TARGETS = ("near", "reachable", "far", "root", "straight_end", "beyond_straight", "base_origin", "random")


# ---------------------------------------------------------------------------------------------
# Independent kinematics (not the solver's code)


def rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation about unit ``axis`` ``(3,)`` or ``(..., 3)`` by ``angle`` ``(...)`` radians."""
    a = np.broadcast_to(np.asarray(axis, dtype=np.float64), np.shape(angle) + (3,))
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    t = np.asarray(angle, dtype=np.float64)[..., None, None]
    return np.eye(3) + np.sin(t) * k + (1.0 - np.cos(t)) * (k @ k)


def exp_rotvec(v: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)``."""
    angle = np.linalg.norm(v, axis=-1)
    axis = np.where(angle[..., None] > 0, v / np.where(angle > 0, angle, 1.0)[..., None], [1.0, 0.0, 0.0])
    return rodrigues(axis, angle)


def euler_xyz(q: np.ndarray) -> np.ndarray:
    """``Rx(q0) @ Ry(q1) @ Rz(q2)`` for ``(..., 3)`` angles."""
    ex, ey, ez = np.eye(3)
    return rodrigues(ex, q[..., 0]) @ rodrigues(ey, q[..., 1]) @ rodrigues(ez, q[..., 2])


def locals_from_q(chain: ArmChain, frames: ChainFrames, q: np.ndarray, mode: str) -> np.ndarray:
    """``(F, n, 3, 3)`` local rotations ``R_fixed @ Rot(q)`` from joint values, per the chain model (``mode``: balls
    as ``"rotvec"`` rotation vectors, the solver's, or as the seed loop's Euler XYZ)."""
    out = np.array(frames.fixed_rot, dtype=np.float64, copy=True)
    col = 0
    for k, t in enumerate(chain.joint_types):
        if t == BALL:
            out[:, k] = exp_rotvec(q[:, col:col + 3]) if mode == "rotvec" else euler_xyz(q[:, col:col + 3])
            col += 3
        else:
            out[:, k] = out[:, k] @ rodrigues(chain.hinge_axes[k], q[:, col])
            col += 1
    return out


def chain_fk(chain: ArmChain, frames: ChainFrames, local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint positions ``(F, n, 3)``, end position ``(F, 3)`` and end rotation ``(F, 3, 3)``, by 4x4 products."""
    f, n = local.shape[:2]
    t = np.array(frames.base_to_world, dtype=np.float64)
    pos = np.empty((f, n, 3))
    for k in range(n):
        rot = np.zeros((f, 4, 4))
        rot[:, :3, :3] = local[:, k]
        rot[:, 3, 3] = 1.0
        t = t @ frames.pre[:, k] @ rot
        pos[:, k] = t[:, :3, 3]
    end = t[:, :3, :3] @ np.asarray(chain.end_offset, dtype=np.float64) + t[:, :3, 3]
    return pos, end, t[:, :3, :3]


def rotation_angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle ``(F,)`` in radians of ``a @ b^T`` (robust near 0 and pi)."""
    m = a @ np.swapaxes(b, -1, -2)
    c = np.clip((np.trace(m, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    v = np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    return np.arctan2(np.linalg.norm(v, axis=-1) / 2.0, c)


# ---------------------------------------------------------------------------------------------
# Random cases


class SolverCase(NamedTuple):
    """Everything one solve needs; built from a seed plus hypothesis choices (see :func:`solver_cases`)."""

    chain: ArmChain
    frames: ChainFrames
    target_pos: np.ndarray
    target_rot: np.ndarray | None
    options: dict
    target_kind: str
    single: bool
    description: str

    def __repr__(self) -> str:
        c = self.chain
        return (f"SolverCase({self.description}, types={c.joint_types}, axes={c.hinge_axes.round(4).tolist()}, "
                f"limits={c.limits.round(4).tolist()}, end_offset={c.end_offset.tolist()}, "
                f"pre_t={self.frames.pre[0, :, :3, 3].round(4).tolist()}, target={self.target_kind}, "
                f"tp={self.target_pos.round(4).tolist()}, options={self.options}, single={self.single})")


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _random_rotations(rng: np.random.Generator, shape: tuple[int, ...], scale: float) -> np.ndarray:
    v = rng.standard_normal(shape + (3,)) * scale
    return exp_rotvec(v)


@st.composite
def solver_cases(draw: Callable[..., Any], mode: str | None = None, straight: bool | None = None) -> SolverCase:
    """A random chain, frames, target and options (see the module docstring)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    mode = mode or draw(st.sampled_from(["clip", "seed"]))
    n = draw(st.integers(1, 4))
    types = [draw(st.sampled_from([BALL, HINGE])) for _ in range(n)]
    f = draw(st.sampled_from([1, 1, 2, 3, 6]))
    straight = draw(st.booleans()) if straight is None else straight
    length = draw(st.sampled_from([1.0, 0.3, 30.0, 1e-3]))  # metres, cm-like, mm-like chains
    # Offsets: random, zero-length, or all along -y (a straight arm: the singular configuration).
    offsets = []
    for _ in range(n + 1):
        kind = draw(st.sampled_from(["random", "random", "zero", "axis"]))
        if straight:
            kind = "zero" if kind == "zero" else "axis"
        if kind == "zero":
            offsets.append(np.zeros(3))
        elif kind == "axis":
            offsets.append(np.array([0.0, -length * rng.uniform(0.2, 1.0), 0.0]))
        else:
            offsets.append(rng.standard_normal(3) * length)
    pre = np.broadcast_to(np.eye(4), (f, n, 4, 4)).copy()
    for k in range(n):
        pre[:, k, :3, 3] = offsets[k]
        if not straight and draw(st.booleans()):
            pre[:, k, :3, :3] = _random_rotations(rng, (), 0.7)
    base = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    if draw(st.booleans()):
        base[:, :3, :3] = _random_rotations(rng, (f,), 1.0)
        base[:, :3, 3] = rng.standard_normal((f, 3)) * length
    anim_scale = 0.0 if straight else draw(st.sampled_from([0.0, 0.3, 1.5, 3.0]))
    anim = _random_rotations(rng, (f, n), anim_scale) if anim_scale else np.broadcast_to(np.eye(3), (f, n, 3, 3))
    anim = np.array(anim)
    hinge_axes = {}
    for k, t in enumerate(types):
        if t == HINGE and draw(st.booleans()):
            hinge_axes[k] = draw(st.sampled_from(["x", "z", "random"]))
    axes = {k: (np.array([1.0, 0, 0]) if a == "x" else np.array([0, 0, 1.0]) if a == "z" else _unit(rng))
            for k, a in hinge_axes.items()}
    n_dof = sum(3 if t == BALL else 1 for t in types)
    limits = np.full((n_dof, 2), np.nan)
    col = 0
    for t in types:
        if t == HINGE:
            lk = draw(st.sampled_from(["derived", "random", "locked", "one_sided", "none", "narrow"]))
            a, b = np.sort(rng.uniform(-3.0, 3.0, 2))
            limits[col] = {"derived": [np.nan, np.nan], "random": [a, b], "locked": [a, a],
                           "one_sided": [a, np.inf], "none": [-np.inf, np.inf], "narrow": [a, a + 1e-6]}[lk]
        col += 3 if t == BALL else 1
    chain, frames = make_chain_frames(base, pre, anim, offsets[n], types, hinge_axes=axes or None, limits=limits)

    # Targets (chain units, world frame).
    lim = chain.limits
    q_in = frames.q_animated + rng.normal(0.0, 0.8, (f, chain.n_dof))
    hinge_cols = [chain.dof_offsets[k] for k, t in enumerate(chain.joint_types) if t == HINGE]
    for col in hinge_cols:
        lo, hi = lim[col]
        lo_, hi_ = (lo if np.isfinite(lo) else -np.pi), (hi if np.isfinite(hi) else np.pi)
        q_in[:, col] = rng.uniform(lo_, hi_, f) if hi_ > lo_ else lo_
    local_in = locals_from_q(chain, frames, q_in, "rotvec")
    joint_pos, reach_end, reach_rot = chain_fk(chain, frames, local_in)
    reach = sum(np.linalg.norm(o) for o in offsets[1:]) + 1e-12
    root = joint_pos[:, 0]
    kind = draw(st.sampled_from(TARGETS))
    if kind in ("straight_end", "beyond_straight"):
        # The chain at q = 0 with identity fixed rotations is straight when 'straight' is set.
        rest_local = locals_from_q(chain, frames, np.zeros((f, chain.n_dof)), "rotvec")
        _, rest_end, _ = chain_fk(chain, frames, rest_local)
        d = rest_end - root
        tp = rest_end + (d * draw(st.sampled_from([0.01, 0.5, 3.0])) if kind == "beyond_straight" else 0.0)
    elif kind == "near":
        tp = reach_end + rng.normal(0.0, 1e-3 * reach, (f, 3))
    elif kind == "reachable":
        tp = reach_end
    elif kind == "far":
        dirs = rng.standard_normal((f, 3))
        tp = root + dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * reach * draw(st.sampled_from([2.0, 100.0]))
    elif kind == "root":
        tp = root.copy()
    elif kind == "base_origin":
        tp = frames.base_to_world[:, :3, 3].copy()
    else:
        tp = root + rng.standard_normal((f, 3)) * reach
    orient = draw(st.sampled_from(["none", "none", "reachable", "random"]))
    tr = None if orient == "none" else reach_rot if orient == "reachable" else _random_rotations(rng, (f,), 2.0)

    units = draw(st.sampled_from([1.0, 0.01, 0.0254, 1000.0]))
    options = {
        "mode": mode,
        "damping": draw(st.sampled_from([1e-6, 1e-3, 0.05, 0.1, 1.0, 50.0])),
        "max_iterations": draw(st.sampled_from([1, 2, 10, 40, 100])),
        "tolerance": draw(st.sampled_from([1e-7, 1e-5, 1e-3])),
        "angle_tolerance": draw(st.sampled_from([1e-5, 1e-4, 1e-2])),
        "orientation_weight": draw(st.sampled_from([0.0, 0.1, 1.0, 5.0])),
        "units_to_metres": units,
        "start": draw(st.sampled_from(["animated", "rest"])),
        "seed_threshold": draw(st.sampled_from([1e-6, 0.1, 10.0])),
    }
    single = f == 1 and draw(st.booleans())
    desc = f"n={n}, F={f}, straight={straight}, length={length}, anim_scale={anim_scale}, orient={orient}"
    return SolverCase(chain, frames, tp, tr, options, kind, single, desc)


# ---------------------------------------------------------------------------------------------
# The check


def solve(case: SolverCase) -> IKResult:
    """Run the solver on a case (solve_dls for single-frame cases that ask for it)."""
    if case.single:
        tr = None if case.target_rot is None else case.target_rot[0]
        return solve_dls(case.chain, case.frames, case.target_pos[0], tr, SolverOptions(**case.options))
    return solve_sequence(case.chain, case.frames, case.target_pos, case.target_rot, SolverOptions(**case.options))


def check_solver(case: SolverCase) -> str:
    """Finite results, limits held, truthful convergence flags, all checked against independent FK.

    Robust mode: converged frames have ``|p_target - p_end| * units <= tolerance`` and an angle
    error ``<= angle_tolerance`` (when there is an orientation target), recomputed from the
    returned q; unconverged frames exceed one of them; hinge q stay inside their limits.
    Seed mode (the write-up's loop, no limits): converged frames had an error below
    ``seed_threshold`` at their last measured iteration and stopped before ``max_iterations``;
    unconverged frames ran all ``max_iterations``.

    Returns:
        ``"converged"``, ``"partial"`` or ``"unconverged"``.
    """
    res = solve(case)
    chain, frames, opts = case.chain, case.frames, case.options
    f = frames.frame_count
    mode = opts["mode"]
    for name in ("q", "local_rotations", "position_error", "position_error_m", "angle_error", "end_position",
                 "end_rotation"):
        arr = np.asarray(getattr(res, name))
        assert np.isfinite(arr).all(), f"{name} not finite: {arr}"
    assert res.q.shape == (f, chain.n_dof) and res.converged.shape == (f,) and res.converged.dtype == bool
    assert (res.iterations >= 0).all()
    # Rotations are rotations, and they are the ones q describes.
    lr = res.local_rotations
    eye = np.broadcast_to(np.eye(3), lr.shape)
    assert np.allclose(lr @ np.swapaxes(lr, -1, -2), eye, atol=1e-9), "local rotations not orthonormal"
    assert np.allclose(np.linalg.det(lr), 1.0, atol=1e-9)
    mine = locals_from_q(chain, frames, res.q, "rotvec" if mode == "clip" else mode)
    assert np.allclose(mine, lr, atol=1e-7), f"q and local_rotations disagree by {np.abs(mine - lr).max():.3g}"
    # Independent FK (4x4 products) of the returned rotations, the ones the Blender layer keys.
    _, p_end, r_end = chain_fk(chain, frames, lr)
    scale = float(np.max(np.abs(frames.base_to_world[:, :3, 3]), initial=0.0)) + float(
        np.max(np.abs(frames.pre[..., :3, 3]), initial=0.0)) * chain.n_joints + float(np.abs(chain.end_offset).sum())
    slack = 1e-12 * (1.0 + scale + float(np.abs(case.target_pos).max()))  # float rounding of FK, chain units
    perr = np.linalg.norm(case.target_pos - p_end, axis=-1)
    assert np.allclose(res.end_position, p_end, rtol=0, atol=slack * 1e3), "end_position disagrees with FK"
    assert np.allclose(res.position_error, perr, rtol=0, atol=slack * 1e3), "position_error disagrees with FK"
    _, p_end_q, _ = chain_fk(chain, frames, mine)
    assert np.allclose(p_end_q, p_end, rtol=0, atol=1e-6 * (1.0 + scale)), "FK of q disagrees with FK of rotations"
    ang = np.zeros(f) if case.target_rot is None else rotation_angle_between(case.target_rot, r_end)
    if case.target_rot is not None:
        assert np.allclose(res.angle_error, ang, atol=1e-6), (res.angle_error, ang)
    units = float(opts["units_to_metres"])
    if mode == "clip":
        cols = [chain.dof_offsets[k] for k, t in enumerate(chain.joint_types) if t == HINGE]
        lo, hi = chain.limits[cols, 0], chain.limits[cols, 1]
        hq = res.q[:, cols]
        assert ((hq >= lo - 1e-12) & (hq <= hi + 1e-12)).all(), f"hinge limits broken: q={hq}, limits={lo}, {hi}"
        tol, atol_ = float(opts["tolerance"]), float(opts["angle_tolerance"])
        pos_ok = perr * units <= tol * (1 + 1e-6) + slack * units
        ang_ok = ang <= atol_ * (1 + 1e-6) + 1e-12
        within = pos_ok & ang_ok
        # within the FK rounding slack of a tolerance either answer is right (with tolerance 1e-7 m in km units
        # the slack is larger than the tolerance): unconverged frames must not be clearly inside
        clearly_inside = (perr * units < tol * (1 - 1e-6) - slack * units) & (ang < atol_ * (1 - 1e-6) - 1e-12)
        bad = res.converged & ~within
        assert not bad.any(), (f"frames {np.flatnonzero(bad)} say converged but miss the tolerance: position "
                               f"{perr[bad] * units} m (tol {tol}), angle {ang[bad]} (tol {atol_})")
        lying = ~res.converged & clearly_inside
        assert not lying.any(), (f"frames {np.flatnonzero(lying)} say not converged but meet the tolerance: "
                                 f"position {perr[lying] * units} m (tol {tol}), angle {ang[lying]} (tol {atol_})")
    else:
        max_it = int(opts["max_iterations"])
        it = res.iterations
        assert (it >= 1).all() and (it <= max_it).all()
        conv = res.converged
        assert (it[conv] < max_it).all(), "seed: converged on the last allowed iteration"
        assert (it[~conv] == max_it).all(), "seed: stopped early without converging"
        # The write-up takes the step after the test, so the returned pose is one step further:
        # counted (not failed) when that step made the error worse than the threshold.
        post = perr ** 2 + ang ** 2
        if (post[conv] >= opts["seed_threshold"]).any():
            return "seed_converged_but_returned_pose_above_threshold"
    if not res.converged.all():
        assert any(s in w for w in res.warnings for s in ("did not converge", "out of reach", "not its rotation",
                                                          "Max Lean")), res.warnings
    return "converged" if res.converged.all() else "unconverged" if not res.converged.any() else "partial"


# ---------------------------------------------------------------------------------------------
# Bad inputs


class BadCase(NamedTuple):
    """A valid case with one input or option spoiled."""

    case: SolverCase
    spoil: str


SPOILS = ("nan_target", "inf_target", "zero_damping", "negative_damping", "nan_damping", "zero_tolerance",
          "zero_iterations", "float_iterations", "bad_mode", "bad_start", "limits_swapped", "nan_limits",
          "target_shape", "rot_shape", "negative_weight", "zero_units", "nan_rot")


@st.composite
def bad_cases(draw: Callable[..., Any]) -> BadCase:
    """A random case with one spoiled input (NaN/inf, option out of range, wrong shape)."""
    return BadCase(draw(solver_cases()), draw(st.sampled_from(SPOILS)))


def check_bad_input(bad: BadCase) -> str:
    """A spoiled input raises SolverError (a MocapIKError), never another exception or a NaN result."""
    c = bad.case
    tp, tr, opts, lim = c.target_pos.copy(), c.target_rot, dict(c.options), None
    s = bad.spoil
    if s == "nan_target":
        tp[0, 1] = np.nan
    elif s == "inf_target":
        tp[-1, 0] = np.inf
    elif s == "nan_rot":
        tr = np.broadcast_to(np.eye(3), (len(tp), 3, 3)).copy()
        tr[0, 0, 0] = np.nan
    elif s in ("zero_damping", "negative_damping", "nan_damping"):
        opts["damping"] = {"zero_damping": 0.0, "negative_damping": -1.0, "nan_damping": float("nan")}[s]
    elif s == "zero_tolerance":
        opts["tolerance"] = 0.0
    elif s == "zero_iterations":
        opts["max_iterations"] = 0
    elif s == "float_iterations":
        opts["max_iterations"] = 2.5
    elif s == "bad_mode":
        opts["mode"] = "fast"
    elif s == "bad_start":
        opts["start"] = "middle"
    elif s == "limits_swapped":
        lim = c.chain.limits.copy()
        lim[0] = [1.0, -1.0]
    elif s == "nan_limits":
        lim = c.chain.limits.copy()
        lim[-1, 0] = np.nan
    elif s == "target_shape":
        tp = tp[:, :2]
    elif s == "rot_shape":
        tr = np.zeros((len(tp), 3))
    elif s == "negative_weight":
        opts["orientation_weight"] = -1.0
    elif s == "zero_units":
        opts["units_to_metres"] = 0.0
    try:
        chain = c.chain if lim is None else c.chain._replace(limits=lim)
        solve_sequence(chain, c.frames, tp, tr, SolverOptions(**opts))
    except SolverError as err:
        assert isinstance(err, MocapIKError) and str(err)
        return "error"
    raise AssertionError(f"{s}: no SolverError")


# ---------------------------------------------------------------------------------------------
# The registry (tests and tools/fuzz.py read it)


SOLVER_PROPERTIES: tuple[Property, ...] = (
    # (typical cases take 5-50 ms; the deadline is a hang detector: a case out of reach in a thorax chain is
    # solved twice (Max Lean), and CI runs two suites at once on two cores, where a 5 s deadline was overrun)
    # (CI counts; tools/fuzz.py runs for as long as it is asked)
    Property("solver_clip", lambda: solver_cases(mode="clip"), check_solver, 300, 20000),
    Property("solver_clip_straight_arm", lambda: solver_cases(mode="clip", straight=True), check_solver, 100,
             20000),
    Property("solver_seed", lambda: solver_cases(mode="seed"), check_solver, 150, 20000),
    Property("solver_bad_inputs", bad_cases, check_bad_input, 60, 20000),
)
SOLVER_PROPERTIES_BY_NAME = {p.name: p for p in SOLVER_PROPERTIES}
