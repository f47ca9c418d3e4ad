# SPDX-License-Identifier: GPL-3.0-or-later
"""Generate the sample BVH clips in ``sample_bvh/`` (deterministic, numpy only, no bpy).

Run from anywhere: ``python tools/make_samples.py`` rewrites

* ``sample_bvh/trial001_like_reach.bvh``: the SNU Trial001 joint structure (19 joints, ZXY
  channels, arms hanging along -Y in the rest offsets, centimetres, 120 fps, 4 s);
* ``sample_bvh/cmu_like_tpose_reach.bvh``: a CMU-like 31-joint T-pose skeleton (arms along
  +-X, ZYX channels, CMU units of 1/0.45 inch, 120 fps, 4 s).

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

from addon.core.bvh import format_bvh  # noqa: E402
from addon.core.skeleton import Joint, Motion, Skeleton  # noqa: E402
from addon.core.transforms import axis_rotation, matrix_to_euler  # noqa: E402

__all__ = ["snu_skeleton", "cmu_skeleton", "make_motion", "make_clip", "write_samples", "SAMPLES"]

#: File name -> skeleton kind of the committed samples.
SAMPLES = (("trial001_like_reach.bvh", "snu"), ("cmu_like_tpose_reach.bvh", "cmu"))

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


def _mirror(spec: list, renames: tuple[tuple[str, str], ...]) -> list:
    """Right-side rows from left-side rows: rename with the first matching prefix, negate X."""

    def rename(name: str) -> str:
        for left, right in renames:
            if name.startswith(left):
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
        kind: ``"snu"`` or ``"cmu"`` (which joint names and arm rest direction to use).
        frames: number of frames; the 4 s reach cycle repeats for longer clips.
        fps: frames per second.

    Returns:
        The motion, rotations in degrees, root position in the skeleton's units.
    """
    if kind not in ("snu", "cmu"):
        raise ValueError(f"kind must be 'snu' or 'cmu', got {kind!r}")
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


def _skeleton(kind: str) -> Skeleton:
    if kind == "snu":
        return snu_skeleton()
    if kind == "cmu":
        return cmu_skeleton()
    raise ValueError(f"skeleton must be 'snu' or 'cmu', got {kind!r}")


def make_clip(frames: int = 10000, skeleton: str = "cmu", *, precision: int = 6) -> str:
    """BVH text of a clip of ``frames`` frames at 120 fps (for benchmarks).

    Args:
        frames: number of frames (>= 1).
        skeleton: ``"cmu"`` (31 joints, 96 channels) or ``"snu"`` (19 joints, 60 channels).
        precision: decimals written per value.

    Returns:
        The BVH text.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    skel = _skeleton(skeleton)
    return format_bvh(skel, make_motion(skel, skeleton, frames), precision=precision)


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
