# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic arm chains for the solver tests (pure numpy)."""

from __future__ import annotations

import numpy as np

from addon.core.chain import BALL, HINGE, axis_angle_matrix, make_chain_frames
from addon.core.transforms import euler_to_matrix


def _translate(f: int, t: np.ndarray) -> np.ndarray:
    m = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    m[:, :3, 3] = t
    return m


def human_chain(kind: str, f: int, rng: np.random.Generator, *, zero_bones: bool = False):
    """A 1.7 m figure's left arm in metres: thorax at 1.35 m, clavicle 0.17 m, upper arm 0.30 m, forearm 0.27 m.

    The pre transforms carry a small fixed rotation (like Blender's rest(parent)^-1 rest(child)) and the
    animated rotations are random, so nothing is axis-aligned.
    """
    tilt = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 0.2)
    offs = [np.array([0.0, 0.0, 0.0]) if zero_bones else np.array([0.17, 0.05, 0.0]),
            np.array([0.0, -0.30, 0.0]), np.array([0.0, -0.27, 0.0])]
    pres = [_translate(f, o) for o in offs]
    for p in pres[1:]:
        p[:, :3, :3] = tilt
    if kind == "THORAX":
        clav = _translate(f, np.array([0.0, 0.25, 0.0]))
        clav[:, :3, :3] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.2, 0.2, f))
        pres[0] = clav @ pres[0]
        pres.insert(0, _translate(f, np.array([0.0, 0.2, 0.0])))
        types = [BALL, BALL, HINGE, HINGE]
    else:
        types = [BALL, HINGE, HINGE]
    base = _translate(f, np.array([0.0, 1.1, 0.0]))
    base[:, :3, :3] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.5, 0.5, f))
    pre = np.stack(pres, axis=1)
    n = len(types)
    anim = np.empty((f, n, 3, 3))
    for k, t in enumerate(types):
        if t == BALL:
            anim[:, k] = euler_to_matrix(rng.uniform(-0.6, 0.6, (f, 3)), "XYZ")
        else:
            swing = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.2, 0.2, f))
            anim[:, k] = swing @ axis_angle_matrix(np.array([1.0, 0.0, 0.0]), rng.uniform(0.2, 1.5, f))
    end = np.zeros(3) if zero_bones else np.array([0.0, -0.08, 0.0])
    return make_chain_frames(base, pre, anim, end, types)


def random_q_inside(chain, frames, rng, f):
    q = frames.q_animated + rng.normal(0.0, 0.5, (f, chain.n_dof))
    lim = chain.limits
    fin = np.isfinite(lim).all(axis=1)
    q[:, fin] = rng.uniform(lim[fin, 0] + 0.02, lim[fin, 1] - 0.02, (f, int(fin.sum())))
    return q


def targets_of(chain, frames, q):
    """End positions and rotations ``(F, 3)``, ``(F, 3, 3)`` of a robust-parametrised pose, by independent FK."""
    from fuzz_solver_strategies import chain_fk, locals_from_q

    _, tp, tr = chain_fk(chain, frames, locals_from_q(chain, frames, q, "rotvec"))
    return tp, tr


def max_jump_deg(local: np.ndarray) -> float:
    """The largest frame-to-frame turn of any joint in local rotations ``(F, n, 3, 3)``, degrees."""
    from addon.core.transforms import rotation_angle

    return float(np.degrees(rotation_angle(local[:-1], local[1:]).max()))


def sweep_case(kind: str, f: int = 240):
    """A static arm (no animation: the clip does not guide) and a hand path that sweeps a wide smooth loop
    across the front of the body, from an arm pose's FK; the solver starts from the rest pose.

    Returns:
        ``(chain, frames, tp, tr, q)``: the targets ``(F, 3)``, ``(F, 3, 3)`` and the pose ``q`` that makes them.
    """
    from addon.core.chain import ChainFrames

    rng = np.random.default_rng(3)
    chain, frames = human_chain(kind, f, rng)
    still = ChainFrames(*(np.broadcast_to(np.asarray(a)[:1], np.shape(a)).copy() for a in frames))
    t = np.linspace(0.0, 2.0 * np.pi, f)
    q = np.zeros((f, chain.n_dof))
    o = chain.dof_offsets[-3 if kind == "THORAX" else 0]
    q[:, o:o + 3] = np.stack([1.2 * np.sin(t), 0.9 * np.sin(2 * t), 1.5 * np.cos(t)], axis=1)
    q[:, chain.dof_offsets[-2]] = 0.8 + 0.6 * np.sin(3 * t)
    q[:, chain.dof_offsets[-1]] = 0.3 * np.cos(t)
    lim = chain.limits[[chain.dof_offsets[-2], chain.dof_offsets[-1]]]
    q[:, chain.dof_offsets[-2]] = np.clip(q[:, chain.dof_offsets[-2]], lim[0, 0] + 0.05, lim[0, 1] - 0.05)
    q[:, chain.dof_offsets[-1]] = np.clip(q[:, chain.dof_offsets[-1]], lim[1, 0] + 0.05, lim[1, 1] - 0.05)
    tp, tr = targets_of(chain, still, q)
    return chain, still, tp, tr, q
