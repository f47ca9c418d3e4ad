# SPDX-License-Identifier: GPL-3.0-or-later
"""Twist bones beside the chain: a forearm's roll bones and a game rig's side twist bones, and the share of the
solved twist they take (computed by ``core.twist``); the hand stays where the solver put it.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.chain import relative_rest, rest_direction
from ..core.twist import distribute_forearm_twist, follow_twist, joint_twist
from .rig import RigChain

__all__ = ["forearm_twist_bones", "side_twist_bones", "distributed_twist_bones", "sampled_side_bones",
           "distribute_twist"]


def forearm_twist_bones(rig: RigChain) -> tuple[str, ...]:
    """The twist segments of the chain's path between the elbow and the wrist (``lowerarm02.L``), root first."""
    path = list(rig.path)
    elbow, wrist = path.index(rig.ik_bones[-2]), path.index(rig.ik_bones[-1])
    return tuple(b for b in path[elbow + 1:wrist] if b in rig.helpers)


def side_twist_bones(obj: bpy.types.Object, rig: RigChain) -> tuple[tuple[str, str], ...]:
    """The twist bones hanging beside the arm (game rigs: ``upperarm_twist_01_l``, ``lowerarm_twist_01_l``), each
    with the part it follows: ``"upper"`` (its parent on the path from the shoulder to the elbow) or ``"forearm"``
    (from the elbow to the wrist); in the order of ``rig.helpers``."""
    path = list(rig.path)
    shoulder, elbow, wrist = (path.index(b) for b in rig.ik_bones[-3:])
    out = []
    for name in rig.helpers:
        bone = obj.data.bones.get(name)
        if name in path or bone is None or bone.parent is None or bone.parent.name not in path:
            continue
        p = path.index(bone.parent.name)
        if shoulder <= p < elbow:
            out.append((name, "upper"))
        elif elbow <= p < wrist:
            out.append((name, "forearm"))
    return tuple(out)


def distributed_twist_bones(obj: bpy.types.Object, rig: RigChain) -> tuple[str, ...]:
    """The bones *Distribute Forearm Twist* keys besides the IK bones, in the order of :func:`distribute_twist`'s
    columns: the forearm's twist segments in the path, then the twist bones beside the arm."""
    return forearm_twist_bones(rig) + tuple(name for name, _part in side_twist_bones(obj, rig))


def sampled_side_bones(obj: bpy.types.Object, rig: RigChain) -> list[str]:
    """The side twist bones a sample reads (only with the distribution on: off, nothing changes for them)."""
    if not obj.mocap_ik.use_twist_distribution:
        return []
    return [name for name, _part in side_twist_bones(obj, rig)]


def _rest(obj: bpy.types.Object, name: str) -> np.ndarray:
    return np.array(obj.data.bones[name].matrix_local, dtype=np.float64)


def _rel_rest(obj: bpy.types.Object, name: str) -> np.ndarray:
    """The bone's rest relative to its parent's (``core.chain.relative_rest``)."""
    parent = obj.data.bones[name].parent
    return relative_rest(_rest(obj, name), None if parent is None else _rest(obj, parent.name))


def _axis(obj: bpy.types.Object, frame: str, toward: str) -> np.ndarray:
    """The direction from bone ``frame``'s head to bone ``toward``'s head, in ``frame``'s rest frame."""
    bones = obj.data.bones
    return rest_direction(_rest(obj, frame), bones[frame].head_local, bones[toward].head_local)


def _follow_side_twist(obj: bpy.types.Object, rig: RigChain, side_basis: np.ndarray, rotations: np.ndarray,
                       share: float) -> np.ndarray:
    """``(F, K, 3, 3)`` basis rotations of the twist bones beside the arm: each keeps its animated swing and takes,
    about its parent's axis toward the next joint, ``share`` of the solved wrist's twist about the forearm (a
    forearm side bone) or ``-share`` of the solved shoulder's twist about the upper arm (an upper-arm side bone,
    the counter-twist). ``rotations``: ``(F, n, 3, 3)`` the solved IK bones' basis rotations."""
    shoulder, elbow, wrist = rig.ik_bones[-3:]
    rw, rs = _rel_rest(obj, wrist), _rel_rest(obj, shoulder)
    phi = {"forearm": joint_twist(rw[:3, :3], rw[:3, 3], rotations[:, -1]),
           "upper": -joint_twist(rs[:3, :3], rs[:3, :3] @ _axis(obj, shoulder, elbow), rotations[:, -3])}
    out = np.empty(side_basis.shape[:2] + (3, 3))
    for k, (name, part) in enumerate(side_twist_bones(obj, rig)):
        rel = _rel_rest(obj, name)
        basis = side_basis[:, k, :3, :3] / np.linalg.norm(side_basis[:, k, :3, :3], axis=-2, keepdims=True)
        axis = _axis(obj, obj.data.bones[name].parent.name, wrist if part == "forearm" else elbow)
        out[:, k] = follow_twist(rel[:3, :3], axis, basis, share * phi[part])
    return out


def distribute_twist(obj: bpy.types.Object, rig: RigChain, path_basis: np.ndarray | None,
                     side_basis: np.ndarray | None, rotations: np.ndarray) -> tuple[tuple[str, ...], np.ndarray] | None:
    """With *Distribute Forearm Twist* on, given the sampled basis matrices of the chain's path and of the side
    twist bones (:class:`~.inputs.ChainInputs`): the basis rotations ``(F, m + K, 3, 3)`` of the bones that follow the
    solved twist (:func:`distributed_twist_bones`), and the wrist's compensated rotation written into
    ``rotations`` (``(F, n, 3, 3)``, changed in place). None when the setting is off or there is no such bone.

    The forearm's twist segments in the path take the share of the wrist's twist and the wrist is compensated
    (``core.twist.distribute_forearm_twist``); the twist bones beside the arm follow the solved joints
    (:func:`_follow_side_twist`, from the wrist's twist before that compensation): nothing hangs from them."""
    s = obj.mocap_ik
    if not s.use_twist_distribution or path_basis is None:
        return None
    names = forearm_twist_bones(rig)
    side = side_twist_bones(obj, rig) if side_basis is not None else ()
    if not names and not side:
        return None
    side_rot = _follow_side_twist(obj, rig, side_basis, rotations, s.twist_share) if side else None
    if not names:
        return tuple(n for n, _p in side), side_rot
    chain = list(names) + [rig.hand]
    rel = np.array([_rel_rest(obj, n) for n in chain])
    path = list(rig.path)
    twist = path_basis[:, [path.index(n) for n in names], :3, :3]
    twist = twist / np.linalg.norm(twist, axis=-2, keepdims=True)
    basis = np.concatenate([twist, rotations[:, -1:]], axis=1)
    out = distribute_forearm_twist(rel[:, :3, :3], rel[:, :3, 3], basis, s.twist_share)
    rotations[:, -1] = out[:, -1]
    if side_rot is None:
        return names, out[:, :-1]
    return names + tuple(n for n, _p in side), np.concatenate([out[:, :-1], side_rot], axis=1)
