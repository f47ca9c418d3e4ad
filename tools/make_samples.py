# SPDX-License-Identifier: GPL-3.0-or-later
"""Generate the sample BVH clips in ``sample_bvh/`` (deterministic, numpy only, no bpy).

Run from anywhere: ``python tools/make_samples.py`` rewrites

* ``sample_bvh/trial001_like_reach.bvh``: the SNU Trial001 joint structure (19 joints, ZXY
  channels, arms hanging along -Y in the rest offsets, centimetres, 120 fps, 4 s);
* ``sample_bvh/cmu_like_tpose_reach.bvh``: a CMU-like 31-joint T-pose skeleton (arms along
  +-X, ZYX channels, CMU units of 1/0.45 inch, 120 fps, 4 s);
* ``sample_bvh/makehuman_like_twist_reach.bvh``: a MakeHuman-style 30-joint T-pose rig with
  twist and helper segments (issue 15): ``clavicle.L > shoulder01.L`` (an 8 cm shoulder-blade
  helper) ``> upperarm01.L > upperarm02.L > lowerarm01.L > lowerarm02.L > wrist.L``, the upper
  arm and the forearm each split in two collinear halves, the second half a twist segment
  (ZXY channels, centimetres, 120 fps, 4 s). Every helper is animated: the twist halves turn
  about their bone axis, the clavicle and the shoulder blade lift;
* ``sample_bvh/rigify_like_twist_reach.bvh``: the same clip with Rigify deform-bone names
  (``DEF-shoulder.L > DEF-shoulder_blade.L > DEF-upper_arm.L > DEF-upper_arm.L.001 >
  DEF-forearm.L > DEF-forearm.L.001 > DEF-hand.L``) and XYZ channels;
* ``sample_bvh/game_like_twist_reach.bvh``: a game-rig (Unreal-mannequin style) 26-joint T-pose skeleton
  whose twist bones hang *beside* the arm: ``clavicle_l > upperarm_l > lowerarm_l > hand_l``, with
  ``upperarm_twist_01_l`` a child of ``upperarm_l`` (5 cm below the shoulder, along the upper arm) and
  ``lowerarm_twist_01_l`` a child of ``lowerarm_l`` (halfway down the forearm, a sibling of ``hand_l``);
  both arms (ZXY channels, centimetres, 120 fps, 4 s). The hand carries the forearm's pronation (its
  twist about the forearm axis); the capture's twist bones carry a share of twist as game rigs drive
  them: the forearm's takes half of the hand's twist, the upper arm's the counter-twist, minus half of
  the upper arm's swing-twist twist about its own axis.

Both clips show a person standing, breathing, shifting weight from foot to foot (feet stay
planted: the legs tilt to follow the pelvis), with a smooth left-arm reach forward (+Z) and
back between 0.8 s and 3.4 s: shoulder flexion, elbow extension about the elbow's anatomical
hinge axis, a little trunk lean and head nod. Every curve is a sum of sines or a smootherstep,
so the motion is C2-smooth. The offsets follow Trial001 and the CMU cgspeed files; no motion
values are copied from any file.

:func:`make_clip` returns a longer clip of the same motion as text, for benchmarks.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # allow "python tools/make_samples.py" from any directory
    sys.path.insert(0, str(ROOT))

from addon.core.bvh_writer import format_bvh  # noqa: E402
from addon.core.hinges import swing_twist  # noqa: E402
from addon.core.skeleton import Joint, Motion, Skeleton  # noqa: E402
from addon.core.transforms import axis_rotation, matrix_to_euler  # noqa: E402

__all__ = ["snu_skeleton", "cmu_skeleton", "twist_skeleton", "game_skeleton", "make_motion", "make_clip",
           "write_samples", "SAMPLES", "RIGIFY_NAMES", "GAME_TWIST_SHARE", "POSITION_KINDS", "positions_clip",
           "TURNS", "turned_clip"]

#: File name -> skeleton kind of the committed samples.
SAMPLES = (("trial001_like_reach.bvh", "snu"), ("cmu_like_tpose_reach.bvh", "cmu"),
           ("makehuman_like_twist_reach.bvh", "makehuman"), ("rigify_like_twist_reach.bvh", "rigify"),
           ("game_like_twist_reach.bvh", "game"))
#: The game rig's share of twist in the capture: the forearm twist bone's of the hand's twist, and the upper
#: arm twist bone's counter-twist share of the upper arm's twist.
GAME_TWIST_SHARE = 0.5

FPS = 120
SECONDS = 4.0
CM_PER_CMU = 2.54 / 0.45  # one CMU unit in centimetres
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition")


def _rot_channels(order: str) -> tuple[str, ...]:
    return tuple(f"{axis}rotation" for axis in order)


def _build(spec: list[tuple[str, str | None, tuple[float, float, float], tuple[float, float, float] | None]],
           order: str) -> Skeleton:
    """Skeleton from ``(name, parent name, offset, end site)`` rows in file order; root gets 6 channels."""
    index: dict[str, int] = {}
    joints = []
    for name, parent, offset, end in spec:
        p = -1 if parent is None else index[parent]
        channels = (ROOT_CHANNELS if p < 0 else ()) + _rot_channels(order)
        end_arr = None if end is None else np.array(end, dtype=np.float64)
        joints.append(Joint(name, p, np.array(offset, dtype=np.float64), channels, end_arr))
        index[name] = len(joints) - 1
    return Skeleton(tuple(joints))


def _mirror(spec: list, renames: tuple[tuple[str, str], ...], *, suffix: bool = False) -> list:
    """Right-side rows from left-side rows: rename with the first matching prefix (``suffix``: ending), negate X."""

    def rename(name: str) -> str:
        for left, right in renames:
            if suffix and name.endswith(left):
                return name[:-len(left)] + right
            if not suffix and name.startswith(left):
                return right + name[len(left):]
        return name

    out = []
    for name, parent, offset, end in spec:
        mirror_end = None if end is None else (-end[0], end[1], end[2])
        out.append((rename(name), rename(parent), (-offset[0], offset[1], offset[2]), mirror_end))
    return out


def snu_skeleton() -> Skeleton:
    """The SNU Trial001 hierarchy (19 joints, ZXY, cm, arms hanging along -Y)."""
    leg = [("lfemur", "pelvis", (11.446, 0.0, 0.0), None), ("ltibia", "lfemur", (0.0, -42.0304, 0.0), None),
           ("lfoot", "ltibia", (0.0, -39.9302, 0.0), None), ("ltoes", "lfoot", (0.0, 0.0, 11.7758), (0.0, 0.0, 5.0))]
    arm = [("lclavicle", "thorax", (0.0, 39.863, 0.0), None), ("lhumerus", "lclavicle", (17.3806, 4.9583, 0.0), None),
           ("lradius", "lhumerus", (0.0, -27.5613, 0.0), None),
           ("lhand", "lradius", (0.0, -26.933, 0.0), (0.0, -5.0, 0.0))]
    trunk = [("thorax", "pelvis", (0.0, 11.2556, -5.0), None),
             ("head", "thorax", (0.0, 43.7993, 0.0), (0.0, 5.0, 0.0))]
    spec = ([("pelvis", None, (0.0, 0.0, 0.0), None)] + leg + _mirror(leg, (("l", "r"),))
            + trunk + arm + _mirror(arm, (("l", "r"),)))
    return _build(spec, "ZXY")


def cmu_skeleton() -> Skeleton:
    """A CMU-like 31-joint T-pose hierarchy (ZYX, CMU units, arms along +-X, legs straight down)."""
    leg = [("LHipJoint", "Hips", (0.0, 0.0, 0.0), None), ("LeftUpLeg", "LHipJoint", (1.45, -1.80, 0.60), None),
           ("LeftLeg", "LeftUpLeg", (0.0, -7.16, 0.0), None), ("LeftFoot", "LeftLeg", (0.0, -7.49, 0.0), None),
           ("LeftToeBase", "LeftFoot", (0.0, -0.45, 2.35), (0.0, 0.0, 1.20))]
    spine = [("LowerBack", "Hips", (0.0, 0.0, 0.0), None), ("Spine", "LowerBack", (0.0, 2.04, -0.15), None),
             ("Spine1", "Spine", (0.0, 2.05, -0.04), None), ("Neck", "Spine1", (0.0, 0.0, 0.0), None),
             ("Neck1", "Neck", (0.0, 1.75, 0.17), None), ("Head", "Neck1", (0.0, 1.76, -0.12), (0.0, 1.77, -0.06))]
    arm = [("LeftShoulder", "Spine1", (0.0, 0.0, 0.0), None), ("LeftArm", "LeftShoulder", (3.25, 1.28, -0.35), None),
           ("LeftForeArm", "LeftArm", (5.10, 0.0, 0.0), None), ("LeftHand", "LeftForeArm", (3.46, 0.0, 0.0), None),
           ("LeftFingerBase", "LeftHand", (0.0, 0.0, 0.0), None),
           ("LeftHandIndex1", "LeftFingerBase", (0.67, 0.0, 0.0), (0.54, 0.0, 0.0)),
           ("LThumb", "LeftHand", (0.0, 0.0, 0.0), (0.55, 0.0, 0.55))]
    renames = (("Left", "Right"), ("LHip", "RHip"), ("LThumb", "RThumb"))
    spec = ([("Hips", None, (0.0, 0.0, 0.0), None)] + leg + _mirror(leg, renames) + spine
            + arm + _mirror(arm, renames))
    return _build(spec, "ZYX")


def _rigify_names() -> dict[str, str]:
    names = {"root": "DEF-spine", "spine05": "DEF-spine.001", "spine04": "DEF-spine.002", "spine03": "DEF-spine.003",
             "spine02": "DEF-spine.004", "spine01": "DEF-spine.005", "neck01": "DEF-neck", "head": "DEF-head"}
    sided = (("clavicle", "DEF-shoulder{}"), ("shoulder01", "DEF-shoulder_blade{}"), ("upperarm01", "DEF-upper_arm{}"),
             ("upperarm02", "DEF-upper_arm{}.001"), ("lowerarm01", "DEF-forearm{}"),
             ("lowerarm02", "DEF-forearm{}.001"), ("wrist", "DEF-hand{}"), ("upperleg01", "DEF-thigh{}"),
             ("lowerleg01", "DEF-shin{}"), ("foot", "DEF-foot{}"), ("toe1-1", "DEF-toe{}"))
    for side in ("L", "R"):
        for mh, rigify in sided:
            names[f"{mh}.{side}"] = rigify.format(f".{side}")
    return names


#: The twist rig's MakeHuman-style names and their Rigify deform-bone names.
RIGIFY_NAMES = _rigify_names()


def twist_skeleton(names: str = "makehuman") -> Skeleton:
    """A MakeHuman-style T-pose rig with split upper arm and forearm and a shoulder-blade helper.

    Args:
        names: ``"makehuman"`` (``upperarm01.L``..., ZXY channels) or ``"rigify"`` (the same joints
            with Rigify deform-bone names, :data:`RIGIFY_NAMES`, XYZ channels).

    Returns:
        The 30-joint skeleton (centimetres, Y up, facing +Z, left arm along +X).
    """
    if names not in ("makehuman", "rigify"):
        raise ValueError(f"names must be 'makehuman' or 'rigify', got {names!r}")
    leg = [("upperleg01.L", "root", (10.0, -5.0, 0.0), None), ("lowerleg01.L", "upperleg01.L", (0.0, -42.0, 0.0), None),
           ("foot.L", "lowerleg01.L", (0.0, -40.0, 0.0), None),
           ("toe1-1.L", "foot.L", (0.0, -6.0, 12.0), (0.0, 0.0, 5.0))]
    arm = [("clavicle.L", "spine01", (2.0, 7.0, 3.0), None), ("shoulder01.L", "clavicle.L", (9.0, 1.0, -3.0), None),
           ("upperarm01.L", "shoulder01.L", (7.8, -1.0, -1.2), None),
           ("upperarm02.L", "upperarm01.L", (14.0, 0.0, 0.0), None),
           ("lowerarm01.L", "upperarm02.L", (14.0, 0.0, 0.0), None),
           ("lowerarm02.L", "lowerarm01.L", (12.5, 0.0, 0.0), None),
           ("wrist.L", "lowerarm02.L", (12.5, 0.0, 0.0), (9.0, 0.0, 0.0))]
    trunk = [("spine05", "root", (0.0, 6.0, 0.0), None), ("spine04", "spine05", (0.0, 10.0, -1.0), None),
             ("spine03", "spine04", (0.0, 10.0, 0.0), None), ("spine02", "spine03", (0.0, 10.0, 0.5), None),
             ("spine01", "spine02", (0.0, 10.0, 0.5), None), ("neck01", "spine01", (0.0, 12.0, 0.0), None),
             ("head", "neck01", (0.0, 10.0, 2.0), (0.0, 15.0, 0.0))]

    def mirror(rows: list) -> list:
        return _mirror(rows, ((".L", ".R"),), suffix=True)

    spec = [("root", None, (0.0, 0.0, 0.0), None)] + leg + mirror(leg) + trunk + arm + mirror(arm)
    if names == "rigify":
        spec = [(RIGIFY_NAMES[n], None if p is None else RIGIFY_NAMES[p], o, e) for n, p, o, e in spec]
    return _build(spec, "ZXY" if names == "makehuman" else "XYZ")


def game_skeleton() -> Skeleton:
    """A game-rig (Unreal-mannequin style) T-pose skeleton whose twist bones hang beside the arm chain.

    ``pelvis > spine_01 > spine_02 > spine_03 > clavicle_l > upperarm_l > lowerarm_l > hand_l``, with
    ``upperarm_twist_01_l`` under ``upperarm_l`` and ``lowerarm_twist_01_l`` under ``lowerarm_l`` (listed after
    the chain's child, so the importer's bone tails follow the chain), both along their parent's axis; the right
    side mirrored (``_r``). 26 joints, ZXY channels, centimetres, Y up, facing +Z, left arm along +X.
    """
    leg = [("thigh_l", "pelvis", (10.0, -5.0, 0.0), None), ("calf_l", "thigh_l", (0.0, -42.0, 0.0), None),
           ("foot_l", "calf_l", (0.0, -40.0, 0.0), None), ("ball_l", "foot_l", (0.0, -6.0, 12.0), (0.0, 0.0, 5.0))]
    trunk = [("spine_01", "pelvis", (0.0, 8.0, 0.0), None), ("spine_02", "spine_01", (0.0, 18.0, -1.0), None),
             ("spine_03", "spine_02", (0.0, 20.0, 1.0), None), ("neck_01", "spine_03", (0.0, 12.0, 0.0), None),
             ("head", "neck_01", (0.0, 10.0, 2.0), (0.0, 15.0, 0.0))]
    arm = [("clavicle_l", "spine_03", (2.0, 7.0, 3.0), None),
           ("upperarm_l", "clavicle_l", (16.8, 0.0, -4.2), None),
           ("lowerarm_l", "upperarm_l", (28.0, 0.0, 0.0), None),
           ("hand_l", "lowerarm_l", (25.0, 0.0, 0.0), (9.0, 0.0, 0.0)),
           ("lowerarm_twist_01_l", "lowerarm_l", (12.5, 0.0, 0.0), (10.0, 0.0, 0.0)),
           ("upperarm_twist_01_l", "upperarm_l", (5.0, 0.0, 0.0), (9.0, 0.0, 0.0))]

    def mirror(rows: list) -> list:
        return _mirror(rows, (("_l", "_r"),), suffix=True)

    spec = [("pelvis", None, (0.0, 0.0, 0.0), None)] + leg + mirror(leg) + trunk + arm + mirror(arm)
    return _build(spec, "ZXY")


def _smootherstep(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """0 before t0, 1 after t1, C2-smooth in between (6x^5 - 15x^4 + 10x^3)."""
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _rx(deg: np.ndarray) -> np.ndarray:
    return axis_rotation("X", np.radians(deg))


def _ry(deg: np.ndarray) -> np.ndarray:
    return axis_rotation("Y", np.radians(deg))


def _rz(deg: np.ndarray) -> np.ndarray:
    return axis_rotation("Z", np.radians(deg))


def make_motion(skeleton: Skeleton, kind: str, frames: int, fps: float = FPS) -> Motion:
    """The standing / weight-shift / left-reach motion for a sample skeleton.

    Args:
        skeleton: :func:`snu_skeleton` or :func:`cmu_skeleton` output.
        kind: ``"snu"``, ``"cmu"``, ``"makehuman"``, ``"rigify"`` or ``"game"`` (which joint names and arm rest
            direction to use).
        frames: number of frames; the 4 s reach cycle repeats for longer clips.
        fps: frames per second.

    Returns:
        The motion, rotations in degrees, root position in the skeleton's units.
    """
    if kind in ("makehuman", "rigify"):
        return _columns(skeleton, *_twist_rotations(frames, fps), RIGIFY_NAMES if kind == "rigify" else None, fps)
    if kind == "game":
        return _columns(skeleton, *_game_rotations(frames, fps), None, fps)
    if kind not in ("snu", "cmu"):
        raise ValueError(f"kind must be 'snu', 'cmu', 'makehuman', 'rigify' or 'game', got {kind!r}")
    t = np.arange(frames) / fps
    cycle = np.mod(t, SECONDS)
    unit = 1.0 if kind == "snu" else 1.0 / CM_PER_CMU  # file units per centimetre
    one = np.ones(frames)

    # Weight shift (cm) and breathing, sums of sines with incommensurate periods.
    shift = 2.5 * np.sin(2 * np.pi * 0.25 * t) + 0.4 * np.sin(2 * np.pi * 0.61 * t + 0.7)
    breath = np.sin(2 * np.pi * 0.3 * t)
    reach = _smootherstep(cycle, 0.8, 1.8) - _smootherstep(cycle, 2.4, 3.4)

    names = skeleton.names
    rot = {name: np.broadcast_to(np.eye(3), (frames, 3, 3)).copy() for name in names}
    if kind == "snu":
        leg_len = 42.0304 + 39.9302
        hip_y = 88.0
        femurs, feet = ("lfemur", "rfemur"), ("lfoot", "rfoot")
        trunk, head = ("thorax",), "head"
        clav, arms = ("lclavicle", "rclavicle"), (("lhumerus", "lradius", "lhand"), ("rhumerus", "rradius", "rhand"))
        # Arms hang along -Y at rest: no base rotation; the elbow hinge is the local X axis.
        base = (np.eye(3), np.eye(3))
    else:
        leg_len = (7.16 + 7.49) * CM_PER_CMU
        hip_y = (1.80 + 7.16 + 7.49 + 0.45) * CM_PER_CMU
        femurs, feet = ("LeftUpLeg", "RightUpLeg"), ("LeftFoot", "RightFoot")
        trunk, head = ("LowerBack", "Spine", "Spine1"), "Neck1"
        clav = ("LeftShoulder", "RightShoulder")
        arms = (("LeftArm", "LeftForeArm", "LeftHand"), ("RightArm", "RightForeArm", "RightHand"))
        # T-pose: B maps the rest arm direction (+-X) onto hanging (-Y). In that hanging frame
        # the elbow hinge is the lateral X axis, i.e. the local Y axis of the T-pose (palms down).
        base = (_rz(-90.0), _rz(90.0))

    # Feet stay planted: both legs tilt by phi about Z (a parallelogram), and the pelvis drops
    # by L (1 - cos phi) so the ankles keep their height.
    phi = -np.degrees(np.arcsin(shift / leg_len))
    for femur, foot in zip(femurs, feet, strict=True):
        rot[femur] = _rz(phi)
        rot[foot] = _rz(-phi)
    root_pos = np.stack([shift, hip_y - leg_len * (1.0 - np.cos(np.radians(phi))), 1.5 * one], axis=-1) * unit

    # Trunk: breathing, a lean into the reach and a slight turn of the left shoulder forward.
    lean = (1.0 * breath + 7.0 * reach) / len(trunk)
    turn = -6.0 * reach / len(trunk)
    for name in trunk:
        rot[name] = _ry(turn) @ _rx(lean) @ _rz(-0.3 * shift / len(trunk))
    rot[head] = _ry(10.0 * reach) @ _rx(9.0 * reach - 0.8 * breath)  # look at the reaching hand
    for name, sign in zip(clav, (1.0, -1.0), strict=True):
        lift = 0.8 * breath + (3.0 * reach if sign > 0 else 0.0)  # positive lifts the shoulder
        rot[name] = _rz(sign * lift)

    # Arms, defined in the hanging frame: flex the shoulder about the lateral axis (negative X
    # brings -Y towards +Z, forward), abduct a little, then bend the elbow and wrist about the same
    # anatomical axis conjugated into each joint's local frame (B^-1 Rx B).
    sway = 4.0 * np.sin(2 * np.pi * 0.25 * t + 1.3)
    for side, (sh, el, wr) in enumerate(arms):
        b = base[side]
        sign = 1.0 if side == 0 else -1.0
        if side == 0:
            flexion = 78.0 * reach + 2.0 * breath
            abduction = 7.0 + 5.0 * reach
            elbow = 22.0 - 14.0 * reach  # relaxed 22 deg, almost straight at full reach
            wrist = -6.0 + 16.0 * reach
        else:
            flexion = sway
            abduction = 7.0 + 0.5 * breath
            elbow = 18.0 + 3.0 * np.sin(2 * np.pi * 0.25 * t + 2.0)
            wrist = -6.0 * one
        rot[sh] = _rx(-flexion) @ _rz(sign * abduction) @ b
        rot[el] = b.T @ _rx(-elbow) @ b
        rot[wr] = b.T @ _rx(-wrist) @ b

    return _columns(skeleton, rot, root_pos, None, fps)


def _columns(skeleton: Skeleton, rot: dict[str, np.ndarray], root_pos: np.ndarray, renames: dict[str, str] | None,
             fps: float) -> Motion:
    """MOTION columns from ``(F, 3, 3)`` local rotations per joint name (``renames`` maps them to the
    skeleton's names) and the ``(F, 3)`` root position."""
    if renames is not None:
        rot = {renames[name]: m for name, m in rot.items()}
    columns = []
    for j in skeleton.joints:
        order = j.rotation_order
        euler = np.degrees(matrix_to_euler(rot[j.name], order))
        for ch in j.channels:
            if ch.endswith("position"):
                columns.append(root_pos[:, "XYZ".index(ch[0])])
            else:
                columns.append(euler[:, order.index(ch[0])])
    return Motion(frame_time=1.0 / fps, values=np.stack(columns, axis=-1))


def _twist_rotations(frames: int, fps: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Local rotations (MakeHuman-style names) and root position (cm) of the twist rig's reach clip.

    The same standing, weight-shifting, left-reaching person as :func:`make_motion`, on the T-pose
    twist rig: the shoulder ball joint is the first upper-arm segment, the elbow hinge the first
    forearm segment (its local Y axis, palms down), the wrist hinge the hand (local Y). The helpers
    move too: the upper arm's second half twists about its bone axis (local X) by up to 12 degrees,
    the forearm's second half pronates by up to 35 degrees, the clavicle and the shoulder blade lift.
    """
    t = np.arange(frames) / fps
    cycle = np.mod(t, SECONDS)
    one = np.ones(frames)
    shift = 2.5 * np.sin(2 * np.pi * 0.25 * t) + 0.4 * np.sin(2 * np.pi * 0.61 * t + 0.7)
    breath = np.sin(2 * np.pi * 0.3 * t)
    reach = _smootherstep(cycle, 0.8, 1.8) - _smootherstep(cycle, 2.4, 3.4)
    names = twist_skeleton("makehuman").names
    rot = {name: np.broadcast_to(np.eye(3), (frames, 3, 3)).copy() for name in names}

    leg_len = 42.0 + 40.0
    phi = -np.degrees(np.arcsin(shift / leg_len))  # feet planted, as in make_motion
    for side in ("L", "R"):
        rot[f"upperleg01.{side}"] = _rz(phi)
        rot[f"foot.{side}"] = _rz(-phi)
    root_pos = np.stack([shift, 93.0 - leg_len * (1.0 - np.cos(np.radians(phi))), 1.5 * one], axis=-1)

    trunk = ("spine05", "spine04", "spine03", "spine02", "spine01")
    lean = (1.0 * breath + 7.0 * reach) / len(trunk)
    turn = -6.0 * reach / len(trunk)
    for name in trunk:
        rot[name] = _ry(turn) @ _rx(lean) @ _rz(-0.3 * shift / len(trunk))
    rot["neck01"] = _ry(10.0 * reach) @ _rx(9.0 * reach - 0.8 * breath)
    sway = 4.0 * np.sin(2 * np.pi * 0.25 * t + 1.3)
    for side, sign, b in (("L", 1.0, _rz(-90.0)), ("R", -1.0, _rz(90.0))):
        left = side == "L"
        lift = 0.8 * breath + (3.0 * reach if left else 0.0)
        rot[f"clavicle.{side}"] = _rz(sign * lift)
        rot[f"shoulder01.{side}"] = _rz(sign * (0.5 * lift + (2.0 * reach if left else 0.0))) @ _ry(-sign * 2.0 * reach)
        if left:
            flexion = 78.0 * reach + 2.0 * breath
            abduction = 7.0 + 5.0 * reach
            elbow = 22.0 - 14.0 * reach
            wrist = -6.0 + 16.0 * reach
            arm_twist = 12.0 * reach + 2.0 * breath
            pronation = 35.0 * reach + 3.0 * np.sin(2 * np.pi * 0.4 * t)
        else:
            flexion, abduction = sway, 7.0 + 0.5 * breath
            elbow = 18.0 + 3.0 * np.sin(2 * np.pi * 0.25 * t + 2.0)
            wrist, arm_twist, pronation = -6.0 * one, 2.0 * breath, 5.0 * one
        # b maps the rest arm (+-X) onto hanging (-Y); see make_motion.
        rot[f"upperarm01.{side}"] = _rx(-flexion) @ _rz(sign * abduction) @ b
        rot[f"upperarm02.{side}"] = _rx(sign * arm_twist)  # about the bone axis (local +-X)
        rot[f"lowerarm01.{side}"] = b.T @ _rx(-elbow) @ b
        rot[f"lowerarm02.{side}"] = _rx(sign * pronation)
        rot[f"wrist.{side}"] = b.T @ _rx(-wrist) @ b
    return rot, root_pos


def _game_rotations(frames: int, fps: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Local rotations and root position (cm) of the game rig's reach clip (:func:`game_skeleton`).

    The same standing, weight-shifting, left-reaching person as :func:`_twist_rotations`: the shoulder ball joint
    ``upperarm_l`` (with a humeral twist about its axis), the elbow hinge ``lowerarm_l`` (local Y, palms down), the
    wrist ``hand_l``: the forearm's pronation about the forearm axis (local X), then its hinge (local Y). The twist
    bones beside the arm turn about their axis only, as a game rig drives them: ``lowerarm_twist_01`` by
    :data:`GAME_TWIST_SHARE` of the hand's twist, ``upperarm_twist_01`` by minus that share of the upper arm's
    twist (swing-twist about the upper arm's rest axis, in the clavicle's frame).
    """
    t = np.arange(frames) / fps
    cycle = np.mod(t, SECONDS)
    one = np.ones(frames)
    shift = 2.5 * np.sin(2 * np.pi * 0.25 * t) + 0.4 * np.sin(2 * np.pi * 0.61 * t + 0.7)
    breath = np.sin(2 * np.pi * 0.3 * t)
    reach = _smootherstep(cycle, 0.8, 1.8) - _smootherstep(cycle, 2.4, 3.4)
    rot = {name: np.broadcast_to(np.eye(3), (frames, 3, 3)).copy() for name in game_skeleton().names}

    leg_len = 42.0 + 40.0
    phi = -np.degrees(np.arcsin(shift / leg_len))  # feet planted, as in make_motion
    for side in ("l", "r"):
        rot[f"thigh_{side}"] = _rz(phi)
        rot[f"foot_{side}"] = _rz(-phi)
    root_pos = np.stack([shift, 93.0 - leg_len * (1.0 - np.cos(np.radians(phi))), 1.5 * one], axis=-1)

    trunk = ("spine_01", "spine_02", "spine_03")
    lean = (1.0 * breath + 7.0 * reach) / len(trunk)
    turn = -6.0 * reach / len(trunk)
    for name in trunk:
        rot[name] = _ry(turn) @ _rx(lean) @ _rz(-0.3 * shift / len(trunk))
    rot["neck_01"] = _ry(10.0 * reach) @ _rx(9.0 * reach - 0.8 * breath)
    sway = 4.0 * np.sin(2 * np.pi * 0.25 * t + 1.3)
    for side, sign, b in (("l", 1.0, _rz(-90.0)), ("r", -1.0, _rz(90.0))):
        left = side == "l"
        lift = 0.8 * breath + (3.0 * reach if left else 0.0)
        rot[f"clavicle_{side}"] = _rz(sign * 1.5 * lift) @ _ry(-sign * 2.0 * reach)
        if left:
            flexion = 78.0 * reach + 2.0 * breath
            abduction = 7.0 + 5.0 * reach
            elbow = 22.0 - 14.0 * reach
            wrist = -6.0 + 16.0 * reach
            arm_twist = 12.0 * reach + 2.0 * breath
            pronation = 35.0 * reach + 3.0 * np.sin(2 * np.pi * 0.4 * t)
        else:
            flexion, abduction = sway, 7.0 + 0.5 * breath
            elbow = 18.0 + 3.0 * np.sin(2 * np.pi * 0.25 * t + 2.0)
            wrist, arm_twist, pronation = -6.0 * one, 2.0 * breath, 5.0 + 2.0 * breath
        upper = _rx(-flexion) @ _rz(sign * abduction) @ b @ _rx(sign * arm_twist)  # b: see make_motion
        rot[f"upperarm_{side}"] = upper
        rot[f"lowerarm_{side}"] = b.T @ _rx(-elbow) @ b
        rot[f"hand_{side}"] = _rx(sign * pronation) @ b.T @ _rx(-wrist) @ b  # twist about X: sign * pronation
        rot[f"lowerarm_twist_01_{side}"] = _rx(sign * GAME_TWIST_SHARE * pronation)
        # the upper arm's twist about its rest axis (+-X, the joints' frames are world-aligned in a BVH)
        twist = swing_twist(upper, np.array([sign, 0.0, 0.0]))[1]
        rot[f"upperarm_twist_01_{side}"] = _rx(-sign * np.degrees(GAME_TWIST_SHARE * twist))
    return rot, root_pos


def _skeleton(kind: str) -> Skeleton:
    if kind == "snu":
        return snu_skeleton()
    if kind == "cmu":
        return cmu_skeleton()
    if kind in ("makehuman", "rigify"):
        return twist_skeleton(kind)
    if kind == "game":
        return game_skeleton()
    raise ValueError(f"skeleton must be 'snu', 'cmu', 'makehuman', 'rigify' or 'game', got {kind!r}")


def make_clip(frames: int = 10000, skeleton: str = "cmu", *, precision: int = 6) -> str:
    """BVH text of a clip of ``frames`` frames at 120 fps (for benchmarks).

    Args:
        frames: number of frames (>= 1).
        skeleton: ``"cmu"`` (31 joints, 96 channels), ``"snu"`` (19 joints, 60 channels), or the twist rig
            ``"makehuman"`` / ``"rigify"`` (30 joints, 93 channels), the game rig ``"game"`` (26 joints, 81 channels).
        precision: decimals written per value.

    Returns:
        The BVH text.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    skel = _skeleton(skeleton)
    return format_bvh(skel, make_motion(skel, skeleton, frames), precision=precision)


#: The ways :func:`positions_clip` writes joint positions
POSITION_KINDS = ("displacement", "offset", "stretch")


def positions_clip(kind: str, frames: int = 120) -> str:
    """The twist rig's clip (:func:`twist_skeleton`) with position channels on every joint, written as exporters
    write them (for the import's joint-position conventions):

    * ``"displacement"``: MakeHuman's own export: the root's OFFSET is the hips' rest position and every position
      channel the displacement from the joint's OFFSET (the root's: its path minus that; 0 below it);
    * ``"offset"``: Mixamo-style: the position channels hold each joint's translation, the OFFSET itself (the root's
      OFFSET 0, its channels the hips' path);
    * ``"stretch"``: as ``"offset"``, with the left arm's bones stretching: their translations are the OFFSET
      scaled by 1 + 8% sin(2 pi t / 2 s).
    """
    if kind not in POSITION_KINDS:
        raise ValueError(f"kind must be one of {POSITION_KINDS}, got {kind!r}")
    base = twist_skeleton("makehuman")
    motion = make_motion(base, "makehuman", frames)
    pos = ("Xposition", "Yposition", "Zposition")
    t = np.arange(frames) / FPS
    rest_hips = motion.values[0, :3].copy()
    joints, columns = [], []
    for i, j in enumerate(base.joints):
        rot = [c for c in j.channels if c.endswith("rotation")]
        start = base.channel_start(i)
        offset = rest_hips if (j.parent < 0 and kind == "displacement") else j.offset
        if j.parent < 0:
            path = motion.values[:, start:start + 3]
            trans = path - rest_hips if kind == "displacement" else path
        elif kind == "displacement":
            trans = np.zeros((frames, 3))
        else:
            stretch = 1.0 + 0.08 * np.sin(2 * np.pi * t / 2.0) if (kind == "stretch" and j.name.endswith(".L") and
                                                                    "arm" in j.name) else np.ones(frames)
            trans = stretch[:, None] * j.offset
        joints.append(Joint(j.name, j.parent, np.asarray(offset, dtype=np.float64), pos + tuple(rot), j.end_site))
        columns.append(trans)
        columns.append(motion.values[:, [base.channel_column(i, c) for c in rot]])
    skel = Skeleton(tuple(joints))
    return format_bvh(skel, Motion(frame_time=motion.frame_time, values=np.concatenate(columns, axis=1)))


#: The file axes :func:`turned_clip` writes the CMU-like clip in (``A @ p`` for a Y-up point ``p`` facing +Z):
#: ``"z_up"``, right-handed, facing -Y (Blender's own axes); ``"z_up_left"``, left-handed, facing +X with Y to the
#: figure's right (Unreal's axes); ``"y_down"``, a camera's axes (Y down, facing -Z, X to the figure's left)
TURNS = {"z_up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
         "z_up_left": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
         "y_down": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])}


def turned_clip(turn: str, frames: int = 120) -> str:
    """The CMU-like clip (:func:`cmu_skeleton`, Y up, facing +Z) written in other file axes (:data:`TURNS`): every
    OFFSET, End Site and root position turned by ``A``, every joint's local rotation by ``A R A^T`` (a proper
    rotation also where ``A`` mirrors), so the figure and its motion are the same in those axes."""
    a = TURNS[turn]
    skel = cmu_skeleton()
    motion = make_motion(skel, "cmu", frames)
    joints, columns = [], []
    for i, j in enumerate(skel.joints):
        start = skel.channel_start(i)
        order = j.rotation_order
        cols = [skel.channel_column(i, f"{x}rotation") for x in order]
        rot = np.eye(3)
        for x, c in zip(order, cols):
            rot = rot @ axis_rotation(x, np.radians(motion.values[:, c]))
        turned = np.degrees(matrix_to_euler(a @ rot @ a.T, order))
        pos = motion.values[:, start:start + 3] @ a.T if j.has_position else None
        end = None if j.end_site is None else a @ j.end_site
        joints.append(Joint(j.name, j.parent, a @ j.offset, j.channels, end))
        for ch in j.channels:
            columns.append(pos[:, "XYZ".index(ch[0])] if ch.endswith("position") else turned[:, order.index(ch[0])])
    return format_bvh(Skeleton(tuple(joints)), Motion(frame_time=motion.frame_time, values=np.stack(columns, axis=1)))


def write_samples(out_dir: Path | None = None) -> list[Path]:
    """Write the committed sample clips (4 s at 120 fps, 6 decimals) and return their paths."""
    out_dir = ROOT / "sample_bvh" if out_dir is None else Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, kind in SAMPLES:
        path = out_dir / name
        path.write_text(make_clip(int(SECONDS * FPS), kind), encoding="utf-8", newline="\n")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in write_samples(Path(sys.argv[1]) if len(sys.argv) > 1 else None):
        print(f"wrote {p} ({p.stat().st_size} bytes)")
