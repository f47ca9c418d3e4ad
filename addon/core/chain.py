# SPDX-License-Identifier: GPL-3.0-or-later
"""Generic IK chain model (ball joints and hinges) and its per-frame inputs, numpy only.

A chain has ``n`` joints (2 to 4: [thorax], shoulder, elbow, wrist). Per frame ``f``, joint
``k``'s local transform is

    local_k = pre_k @ [R_fixed_k @ Rot_k(q_k) | 0]

where ``pre_k`` (4x4) goes from the previous chain joint's frame (from the chain base frame
for ``k = 0``) to joint ``k``'s frame before its own rotation. It folds in the bone offset
and every intermediate non-IK joint at its animated pose (for THORAX, the clavicle between
thorax and upper arm). ``Rot_k`` is a free rotation for a ball joint (``R_fixed = I``) or
``Rot(a_k, theta_k)`` about a unit axis ``a_k`` of the joint's local frame for a hinge. The
end effector is the point ``end_offset`` of the last joint's frame, and

    joint_to_world_k = base_to_world @ local_0 @ ... @ local_k,   p_end = joint_to_world_{n-1} @ end_offset.

Hinges keep the animated rotation's other components: the animated local rotation is split
(swing-twist about ``a``) as ``R_anim = R_fixed @ Rot(a, theta_anim)``, ``R_fixed`` is kept and
``theta`` is the IK variable.

Hinge axes are found from the motion, else from the geometry, or given explicitly; their sign
is chosen so that positive is flexion where the data tells (:mod:`addon.core.hinges`).

Forward kinematics and the Jacobian the solver uses, on these chains: :mod:`addon.core.kinematics`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from .errors import ChainError
from .hinges import (
    DEFAULT_HINGE_RANGES,
    STRAIGHT_BEND,
    _anatomical_axis,
    _geometric_axis,
    _straight_angle,
    _unit,
    hinge_axis_from_rotations,
    hinge_limits,
    swing_twist,
)
from .naming import ChainJoints, find_chain
from .skeleton import Skeleton, local_transforms, world_transforms
from .transforms import axis_angle_matrix, matrix_to_quaternion, rotation_log

__all__ = [
    "BALL", "HINGE", "ArmChain", "ChainFrames", "ChainModel", "ChainJoints", "find_chain",
    "axis_angle_matrix", "make_chain_frames", "chain_frames_from_motion", "end_offset_for",
]

BALL = "BALL"
HINGE = "HINGE"


class ArmChain(NamedTuple):
    """The constant part of a chain.

    Attributes:
        names: ``(n,)`` joint names, base first.
        joint_types: ``(n,)`` ``"BALL"`` (3 DOF) or ``"HINGE"`` (1 DOF) per joint.
        hinge_axes: ``(n, 3)`` unit hinge axes in each joint's local frame (zero rows for balls).
        limits: ``(n_dof, 2)`` lower/upper bound per DOF in radians; ``-inf``/``inf`` = none.
            Only hinge bounds are enforced (ball rows are ignored).
        end_offset: ``(3,)`` end effector in the last joint's frame (chain units).
        axis_sources: ``(n,)`` how each hinge axis was obtained (``"motion"``, ``"geometry"``,
            ``"explicit"``; ``""`` for balls).
    """

    names: tuple[str, ...]
    joint_types: tuple[str, ...]
    hinge_axes: np.ndarray
    limits: np.ndarray
    end_offset: np.ndarray
    axis_sources: tuple[str, ...] = ()

    @property
    def n_joints(self) -> int:
        """Number of chain joints n."""
        return len(self.joint_types)

    @property
    def dof_counts(self) -> tuple[int, ...]:
        """DOF per joint (3 for a ball, 1 for a hinge)."""
        return tuple(3 if t == BALL else 1 for t in self.joint_types)

    @property
    def n_dof(self) -> int:
        """Total number of DOF."""
        return sum(self.dof_counts)

    @property
    def dof_offsets(self) -> tuple[int, ...]:
        """Index of each joint's first DOF in ``q``."""
        out, n = [], 0
        for d in self.dof_counts:
            out.append(n)
            n += d
        return tuple(out)


class ChainFrames(NamedTuple):
    """The per-frame inputs of a chain (F frames).

    Attributes:
        base_to_world: ``(F, 4, 4)`` chain base frame (the first joint's parent, animated).
        pre: ``(F, n, 4, 4)`` transform from the previous chain joint's frame (or the base) to
            joint k's frame before its rotation (offset + intermediate joints, animated).
        anim_rot: ``(F, n, 3, 3)`` animated local rotation of each chain joint.
        fixed_rot: ``(F, n, 3, 3)`` the kept part: identity for balls, the swing for hinges.
        q_animated: ``(F, n_dof)`` the animated pose in the solver's robust parametrisation
            (ball: rotation vector of ``anim_rot``; hinge: ``theta_anim`` in radians).
    """

    base_to_world: np.ndarray
    pre: np.ndarray
    anim_rot: np.ndarray
    fixed_rot: np.ndarray
    q_animated: np.ndarray

    @property
    def frame_count(self) -> int:
        """Number of frames F."""
        return int(self.base_to_world.shape[0])


class ChainModel(NamedTuple):
    """A chain and its per-frame inputs, plus where they came from.

    Attributes:
        chain: the :class:`ArmChain`.
        frames: the :class:`ChainFrames`.
        joints: ``(n,)`` skeleton indices of the chain joints.
        chain_joints: the :class:`ChainJoints` the chain was built from.
        warnings: non-fatal notes (e.g. zero-length end effector).
    """

    chain: ArmChain
    frames: ChainFrames
    joints: tuple[int, ...]
    chain_joints: ChainJoints
    warnings: tuple[str, ...] = ()


def _rotation_part(m: np.ndarray) -> np.ndarray:
    return m[..., :3, :3]


def _world_rotation(pre: np.ndarray, anim: np.ndarray, k: int) -> np.ndarray:
    """Joint ``k``'s local frame in the chain base frame, one frame: ``prod_{j <= k} pre_j anim_j``."""
    r = np.eye(3)
    for j in range(k + 1):
        r = r @ _rotation_part(pre[j]) @ anim[j]
    return r


def _checked_inputs(base_to_world: np.ndarray, pre: np.ndarray, anim_rot: np.ndarray, end_offset: np.ndarray,
                    joint_types: Sequence[str]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
    """:func:`make_chain_frames`'s inputs as float64 arrays ``(base, pre, anim, end, types)``, shapes and values
    checked (``ChainError``)."""
    base = np.asarray(base_to_world, dtype=np.float64)
    pre = np.asarray(pre, dtype=np.float64)
    anim = np.asarray(anim_rot, dtype=np.float64)
    end = np.asarray(end_offset, dtype=np.float64).reshape(3)
    types = tuple(str(t).upper() for t in joint_types)
    n = len(types)
    f = base.shape[0] if base.ndim == 3 else -1
    if base.shape != (f, 4, 4) or pre.shape != (f, n, 4, 4) or anim.shape != (f, n, 3, 3) or f < 1:
        raise ChainError(f"chain frames: expected base (F,4,4), pre (F,{n},4,4), anim_rot (F,{n},3,3); got "
                         f"{base.shape}, {pre.shape}, {anim.shape}")
    if any(t not in (BALL, HINGE) for t in types):
        raise ChainError(f"joint types must be BALL or HINGE, got {types}")
    for label, arr in (("base_to_world", base), ("pre", pre), ("anim_rot", anim), ("end_offset", end)):
        if not np.isfinite(arr).all():
            raise ChainError(f"chain frames: {label} contains NaN or inf")
    return base, pre, anim, end, types


def _hinge_axis(k: int, names: Sequence[str], roles: Sequence[str], explicit: np.ndarray | None, base: np.ndarray,
                pre: np.ndarray, anim: np.ndarray, u_pre: np.ndarray, d: np.ndarray, front: np.ndarray | None
                ) -> tuple[np.ndarray, str]:
    """Hinge ``k``'s unit axis in its local frame and its source, before :func:`hinge_limits` picks the sign:
    ``explicit`` (given), else from the motion, else from the geometry (``u_pre`` ``(F, 3)`` the incoming limb in
    the joint's pre-rotation frame, ``d`` the outgoing one), turned toward ``front`` where the limb is straight
    (see :func:`make_chain_frames`)."""
    if explicit is not None:
        a = _unit(np.asarray(explicit, dtype=np.float64).reshape(3))
        if a is None:
            raise ChainError(f"hinge axis of {names[k]!r} is zero or not finite")
        return a, "explicit"
    found = hinge_axis_from_rotations(anim[:, k])
    if found is not None:
        return found[0], "motion"
    u_loc = anim[0, k].T @ u_pre[0]
    a, source = _geometric_axis(u_loc, d), "geometry"
    uu, dd = _unit(u_loc), _unit(d)
    bent = uu is not None and dd is not None and np.arccos(np.clip(uu @ dd, -1.0, 1.0)) >= STRAIGHT_BEND
    if front is not None:
        world_k = _rotation_part(base[0]) @ _world_rotation(pre[0], anim[0], k)
        anat = _anatomical_axis(d, np.linalg.solve(world_k, np.asarray(front, dtype=np.float64)))
        if anat is not None and not bent:
            a, source = anat, "anatomy"
        elif anat is not None and roles[k] != "elbow":
            # a bent wrist: the limb plane's normal, signed to flex toward the front
            a, source = (a if a @ anat >= 0.0 else -a), "anatomy"
    return a, source


def make_chain_frames(base_to_world: np.ndarray, pre: np.ndarray, anim_rot: np.ndarray,
                      end_offset: np.ndarray, joint_types: Sequence[str], *, names: Sequence[str] | None = None,
                      hinge_roles: Sequence[str] | None = None,
                      hinge_axes: Mapping[int, np.ndarray] | None = None,
                      limits: np.ndarray | None = None,
                      hinge_ranges: Mapping[str, tuple[float, float]] = DEFAULT_HINGE_RANGES,
                      hinge_swing: Mapping[int, np.ndarray] | None = None,
                      front: np.ndarray | None = None,
                      ) -> tuple[ArmChain, ChainFrames]:
    """Build a chain from per-frame arrays (any armature, BVH or Blender).

    For each hinge the axis comes from ``hinge_axes`` (explicit), else from the motion
    (:func:`hinge_axis_from_rotations` on ``anim_rot``), else from the geometry: the normal
    ``u x d`` of the plane of the incoming limb ``u`` (the joint's own offset, seen from its
    local frame) and the outgoing one ``d`` (the next joint's offset or ``end_offset``); for
    a straight limb, the local axis most perpendicular to ``d``. The animated rotation is then
    split with :func:`swing_twist` and :func:`hinge_limits` picks the sign and the limits.

    Args:
        base_to_world: ``(F, 4, 4)`` chain base frame.
        pre: ``(F, n, 4, 4)`` see :class:`ChainFrames`.
        anim_rot: ``(F, n, 3, 3)`` animated local rotations.
        end_offset: ``(3,)`` end effector in the last joint's frame.
        joint_types: ``(n,)`` ``"BALL"``/``"HINGE"``.
        names: ``(n,)`` joint names (for messages); defaults to ``joint0...``.
        hinge_roles: ``(n,)`` role per joint for the limits (``"elbow"``, ``"wrist"``, ``""``);
            defaults to elbow then wrist for the last two hinges.
        hinge_axes: ``{k: (3,) axis}`` explicit axes in joint k's local frame (used as given:
            no sign flip).
        limits: ``(n_dof, 2)`` radians, overrides the derived limits (NaN entries keep them).
        hinge_ranges: degrees from neutral per role, positive = flexion.
        hinge_swing: ``{k: (F, 3, 3)}`` the kept part of hinge k's rotation, replacing the animated one's
            (a hinge whose keys were deleted keeps the swing its motion had at import); its animated angle is
            then the one of ``anim_rot`` measured from that swing.
        front: ``(3,)`` the body's front in world space (:func:`body_front`). A hinge the motion does not
            move and whose limb is (nearly, :data:`STRAIGHT_BEND`) straight then flexes toward it (the elbow
            toward the front, the wrist likewise: the palm-forward anatomical pose), source ``"anatomy"``;
            without it such a hinge takes the local axis most perpendicular to its limb.

    Returns:
        ``(ArmChain, ChainFrames)``.

    Raises:
        ChainError: inconsistent shapes, non-finite values, unknown joint types, zero axes.
    """
    base, pre, anim, end, types = _checked_inputs(base_to_world, pre, anim_rot, end_offset, joint_types)
    n, f = len(types), len(base)
    names = tuple(names) if names is not None else tuple(f"joint{k}" for k in range(n))
    if hinge_roles is None:
        hinge_idx = [k for k, t in enumerate(types) if t == HINGE]
        default_roles = ["elbow", "wrist"][-len(hinge_idx):] if hinge_idx else []
        roles = [""] * n
        for k, r in zip(hinge_idx[-2:], default_roles):
            roles[k] = r
    else:
        roles = list(hinge_roles)
    axes = np.zeros((n, 3))
    fixed = np.broadcast_to(np.eye(3), anim.shape).copy()
    counts = [3 if t == BALL else 1 for t in types]
    n_dof = sum(counts)
    q_anim = np.zeros((f, n_dof))
    lim = np.full((n_dof, 2), [-np.inf, np.inf])
    sources = [""] * n
    user = None
    if limits is not None:
        user = np.asarray(limits, dtype=np.float64)
        if user.shape != (n_dof, 2):
            raise ChainError(f"limits must have shape ({n_dof}, 2), got {user.shape}")
    balls = [k for k, t in enumerate(types) if t == BALL]
    ball_q = rotation_log(anim[:, balls]) if balls else None  # (F, n_ball, 3): every ball in one call
    hinges = [k for k, t in enumerate(types) if t == HINGE]
    hinge_quat = matrix_to_quaternion(anim[:, hinges]) if hinges else None  # (F, n_hinge, 4), for swing_twist
    col = 0
    for k, t in enumerate(types):
        if t == BALL:
            q_anim[:, col:col + 3] = ball_q[:, balls.index(k)]
            col += 3
            continue
        # incoming limb direction u (from the previous joint to this one) in this joint's pre-rotation frame
        u_pre = np.einsum("fji,fj->fi", _rotation_part(pre[:, k]), pre[:, k, :3, 3])
        d = pre[0, k + 1, :3, 3] if k + 1 < n else end
        explicit = hinge_axes.get(k) if hinge_axes else None
        a, sources[k] = _hinge_axis(k, names, roles, explicit, base, pre, anim, u_pre, d, front)
        quat = hinge_quat[:, hinges.index(k)]
        sw, theta = swing_twist(anim[:, k], a, quaternion=quat)
        if hinge_swing is not None and k in hinge_swing:
            sw = np.asarray(hinge_swing[k], dtype=np.float64)
            theta = swing_twist(np.swapaxes(sw, -1, -2) @ anim[:, k], a)[1]
        if explicit is not None and user is not None and not np.isnan(user[col]).any():
            # Axis and limits both given (e.g. stored from an earlier solve): nothing to derive.
            axes[k], fixed[:, k], q_anim[:, col], lim[col] = a, sw, theta, user[col]
            col += 1
            continue
        u_twist = np.einsum("fji,fj->fi", sw, u_pre)
        straight = _straight_angle(u_twist, d, a)
        sign, hl, _ = hinge_limits(theta, straight, roles[k] or "", hinge_ranges)
        if explicit is not None or sources[k] == "anatomy":  # the axis's sign is given: positive = flexion
            sign = 1.0
            sign_, hl, _ = hinge_limits(theta, straight, "", {"": hinge_ranges.get(roles[k], (-180.0, 180.0))})
            del sign_
        if sign < 0:
            a = -a
            sw, theta = swing_twist(anim[:, k], a, quaternion=quat)
        axes[k] = a
        fixed[:, k] = sw
        q_anim[:, col] = theta
        lim[col] = hl
        col += 1
    if user is not None:
        lim = np.where(np.isnan(user), lim, user)
    chain = ArmChain(names, types, axes, lim, end, tuple(sources))
    return chain, ChainFrames(base, pre, anim, fixed, q_anim)


def end_offset_for(skeleton: Skeleton, joint: int) -> tuple[np.ndarray, str]:
    """End effector of a hand joint in its own frame, and how it was chosen.

    The End Site offset if it is non-zero; else the offset of a child whose name contains
    "end"; else the longest child offset; else zero (the end effector is the joint itself).

    Returns:
        ``((3,) offset, source)``.
    """
    j = skeleton.joints[joint]
    if j.end_site is not None and np.linalg.norm(j.end_site) > 0.0:
        return np.asarray(j.end_site, dtype=np.float64), "end site"
    kids = skeleton.children(joint)
    named = [c for c in kids if "end" in skeleton.joints[c].name.lower()]
    for c in named:
        off = np.asarray(skeleton.joints[c].offset, dtype=np.float64)
        if np.linalg.norm(off) > 0.0:
            return off, f"child {skeleton.joints[c].name!r}"
    if kids:
        c = max(kids, key=lambda i: float(np.linalg.norm(skeleton.joints[i].offset)))
        off = np.asarray(skeleton.joints[c].offset, dtype=np.float64)
        if np.linalg.norm(off) > 0.0:
            return off, f"child {skeleton.joints[c].name!r}"
    return np.zeros(3), "zero"


def chain_frames_from_motion(skeleton: Skeleton, values: np.ndarray, chain_joints: ChainJoints | None = None,
                             kind: str = "LEFT_ARM", *, end_offset: np.ndarray | None = None,
                             hinge_axes: Mapping[int, np.ndarray] | None = None,
                             limits: np.ndarray | None = None,
                             hinge_ranges: Mapping[str, tuple[float, float]] = DEFAULT_HINGE_RANGES) -> ChainModel:
    """Per-frame chain inputs from a BVH skeleton and its MOTION rows.

    ``pre_k = T(t_k)`` for the first joint (``t`` = OFFSET or animated position channels),
    and ``pre_k = L_{m_1} ... L_{m_j} @ T(t_k)`` when non-IK joints ``m`` (animated local
    transforms ``L``) sit between chain joints (the clavicle for THORAX). The base is the
    animated world transform of the first joint's parent.

    Args:
        skeleton: the hierarchy.
        values: ``(F, C)`` MOTION rows (degrees, file units).
        chain_joints: from :func:`find_chain`; found by name when None.
        kind: ``"LEFT_ARM"`` (ball, hinge, hinge) or ``"THORAX"`` (ball, ball, hinge, hinge).
        end_offset: ``(3,)`` override of the end effector (file units, hand frame).
        hinge_axes: explicit hinge axes keyed by chain position (1 = elbow for LEFT_ARM).
        limits: ``(n_dof, 2)`` radian override (NaN keeps the derived value).
        hinge_ranges: anatomical ranges from neutral in degrees.

    Returns:
        The :class:`ChainModel` (lengths in file units).
    """
    kind = str(kind).upper()
    if chain_joints is None:
        rest = world_transforms(skeleton, np.zeros((1, skeleton.channel_count)))[0, :, :3, 3]
        chain_joints = find_chain(skeleton.names, skeleton.parents, kind, rest_positions=rest)
    ids = chain_joints.ik_joints(kind)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != skeleton.channel_count or len(values) < 1:
        raise ChainError(f"motion values must have shape (F >= 1, {skeleton.channel_count}), got {values.shape}")
    local = local_transforms(skeleton, values)
    world = world_transforms(skeleton, values)
    f = len(values)
    parent0 = skeleton.joints[ids[0]].parent
    base = world[:, parent0] if parent0 >= 0 else np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    pre = np.empty((f, len(ids), 4, 4))
    for k, j in enumerate(ids):
        t = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
        t[:, :3, 3] = local[:, j, :3, 3]
        stop = ids[k - 1] if k > 0 else parent0
        between = []
        p = skeleton.joints[j].parent
        while p != stop:
            if p < 0:
                raise ChainError(f"{skeleton.joints[ids[k - 1]].name!r} is not an ancestor of "
                                 f"{skeleton.joints[j].name!r}")
            between.append(p)
            p = skeleton.joints[p].parent
        for m in between:  # nearest first: pre = L_far ... L_near @ T
            t = local[:, m] @ t
        pre[:, k] = t
    anim = local[:, list(ids), :3, :3]
    warnings = []
    if end_offset is None:
        end, source = end_offset_for(skeleton, ids[-1])
        if source == "zero":
            warnings.append(f"{skeleton.joints[ids[-1]].name!r} has no End Site or child with a length: the end "
                            "effector is the joint itself")
    else:
        end = np.asarray(end_offset, dtype=np.float64).reshape(3)
    types = (BALL,) * (len(ids) - 2) + (HINGE, HINGE)
    roles = ("",) * (len(ids) - 2) + ("elbow", "wrist")
    names = tuple(skeleton.joints[j].name for j in ids)
    chain, frames = make_chain_frames(base, pre, anim, end, types, names=names, hinge_roles=roles,
                                      hinge_axes=hinge_axes, limits=limits, hinge_ranges=hinge_ranges)
    return ChainModel(chain, frames, tuple(ids), chain_joints, tuple(warnings))


# ----------------------------------------------------------------------------- chains from a posed rig


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of rigid ``(..., 4, 4)`` transforms (rotation + translation)."""
    out = np.zeros(m.shape)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative_rest(rest: np.ndarray, parent_rest: np.ndarray | None = None) -> np.ndarray:
    """A bone's rest relative to its parent's, ``parent_rest^-1 @ rest`` (``(..., 4, 4)``; the rest itself for a
    root bone): what a pose basis turns, in Blender's pose relation."""
    rest = np.asarray(rest, dtype=np.float64)
    return rest if parent_rest is None else _rigid_inverse(np.asarray(parent_rest, dtype=np.float64)) @ rest


def rest_direction(rest: np.ndarray, head: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """The direction ``(3,)`` from ``head`` to ``toward`` (armature space) in the frame of the rest ``rest``."""
    return np.asarray(rest, dtype=np.float64)[:3, :3].T @ (np.asarray(toward, dtype=np.float64)
                                                           - np.asarray(head, dtype=np.float64))


def pose_matrices(rests: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Armature-space pose matrices ``(F, B, 4, 4)`` of a root-first bone path.

    ``pose_0 = rest_0 @ basis_0`` and ``pose_b = pose_{b-1} @ rest_{b-1}^-1 @ rest_b @ basis_b``
    (Blender's pose FK for bones that inherit rotation, scale and location).

    Args:
        rests: ``(B, 4, 4)`` armature-space rest matrices, root first.
        basis: ``(F, B, 4, 4)`` pose-basis matrices.
    """
    rests = np.asarray(rests, dtype=np.float64)
    out = np.empty(np.shape(basis))
    for b in range(len(rests)):
        rel = relative_rest(rests[b], rests[b - 1] if b else None)
        out[:, b] = (rel @ basis[:, 0]) if b == 0 else out[:, b - 1] @ rel @ basis[:, b]
    return out


def chain_frames_from_pose(base_to_world: np.ndarray, rests: np.ndarray, parent_rest: np.ndarray | None,
                           basis: np.ndarray, is_joint: Sequence[bool], end_offset: np.ndarray, *,
                           names: Sequence[str], hinge_axes: Mapping[int, np.ndarray] | None = None,
                           limits: np.ndarray | None = None, hinge_swing: Mapping[int, np.ndarray] | None = None,
                           front: np.ndarray | None = None) -> tuple[ArmChain, ChainFrames]:
    """A chain from a posed rig (a Blender armature): rest matrices and pose-basis matrices per frame.

    Per bone of the path, ``rel = rest_parent^-1 @ rest``. A chain joint's ``pre`` is the folded
    fixed bones before it times ``rel`` times its basis translation, and its animated rotation is
    the basis rotation (scale divided out); a bone between two chain joints (a clavicle, a twist
    segment) keeps its animated pose, folded into the next joint's ``pre``. The last two joints
    are hinges (elbow, wrist), the others balls.

    Args:
        base_to_world: ``(F, 4, 4)`` world matrix of the chain's parent (armature world @ parent pose).
        rests: ``(P, 4, 4)`` armature-space rest matrices of the path, root first.
        parent_rest: ``(4, 4)`` rest matrix of the chain's parent bone, or None (the path starts at a root).
        basis: ``(F, P, 4, 4)`` pose-basis matrices of the path.
        is_joint: ``(P,)`` True for a chain joint, False for a fixed bone between joints.
        end_offset: ``(3,)`` end effector in the last joint's frame.
        names: chain joint names.
        hinge_axes: explicit axes ``{k: (3,)}`` (see :func:`make_chain_frames`).
        limits: ``(n_dof, 2)`` radians (NaN keeps derived values).
        hinge_swing: see :func:`make_chain_frames`.
        front: the body's front, world space (see :func:`make_chain_frames`).
    """
    basis = np.asarray(basis, dtype=np.float64)
    rests = np.asarray(rests, dtype=np.float64)
    f = basis.shape[0]
    n = int(sum(bool(v) for v in is_joint))
    pre = np.empty((f, n, 4, 4))
    anim = np.empty((f, n, 3, 3))
    acc = np.broadcast_to(np.eye(4), (f, 4, 4))
    prev_rest = np.eye(4) if parent_rest is None else np.asarray(parent_rest, dtype=np.float64)
    k = 0
    for p, joint in enumerate(is_joint):
        rel = _rigid_inverse(prev_rest) @ rests[p]
        if joint:
            loc = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
            loc[:, :3, 3] = basis[:, p, :3, 3]
            pre[:, k] = acc @ rel @ loc
            rot = basis[:, p, :3, :3]
            anim[:, k] = rot / np.linalg.norm(rot, axis=-2, keepdims=True)
            acc = np.broadcast_to(np.eye(4), (f, 4, 4))
            k += 1
        else:
            acc = acc @ rel @ basis[:, p]
        prev_rest = rests[p]
    types = (BALL,) * (n - 2) + (HINGE, HINGE)
    return make_chain_frames(base_to_world, pre, anim, end_offset, types, names=names, hinge_axes=hinge_axes,
                             limits=limits, hinge_swing=hinge_swing, front=front)
