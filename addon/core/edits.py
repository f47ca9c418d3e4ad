# SPDX-License-Identifier: GPL-3.0-or-later
"""Edits that blend in and out: per-frame weights of edit windows and the hand targets they give.

An *edit* pulls the hand toward its own target over a window of frames ``[frame_start, frame_end]``.
Its weight on frame ``f`` is its influence times a ramp that is 0 on the window's edges, rises to 1
over the first ``blend_in`` frames and falls back to 0 over the last ``blend_out`` frames, with the
smoothstep ``s(x) = 3x^2 - 2x^3`` (C1: its slope is 0 where it meets 0 and 1):

    ramp(f) = s((f - frame_start) / blend_in) * s((frame_end - f) / blend_out)   inside the window, else 0

(a blend of 0 frames is a hard edge: the factor is 1 on the whole window). The hand's target on a frame is
the original hand pose moved toward each edit's target by that edit's weight, in list order (a later
edit is applied on top of the earlier ones, so where two windows overlap the later one wins at weight 1):

    p <- p + w_e (t_e - p)                     position: linear interpolation
    R <- R exp(w_e log(R^T R_e))               rotation: slerp (geodesic), only for edits that use orientation

With no edit active (every weight 0) the target is the original hand pose itself. Everything here is
vectorised over frames; the Blender layer samples the targets and influences and moves the arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .chain import ArmChain, ChainFrames
from .errors import EditError
from .kinematics import chain_arrays, forward_kinematics
from .transforms import exp_so3, rotation_log

__all__ = ["EditWindow", "smoothstep", "window_ramp", "edit_weights", "blend_targets", "joint_blend", "active_runs",
           "animated_hand"]


class EditWindow(NamedTuple):
    """The frames an edit acts on (scene frames; blends in frames).

    Attributes:
        frame_start: first frame of the window (the weight is 0 there unless ``blend_in`` is 0).
        frame_end: last frame of the window (the weight is 0 there unless ``blend_out`` is 0).
        blend_in: frames over which the weight rises from 0 to 1, >= 0.
        blend_out: frames over which it falls back to 0, >= 0.
    """

    frame_start: float
    frame_end: float
    blend_in: float = 0.0
    blend_out: float = 0.0

    def check(self, label: str = "edit") -> EditWindow:
        """This window, or :class:`EditError` saying what is wrong with it (and the valid range).

        Raises:
            EditError: ``frame_end < frame_start``, a negative or non-finite blend, or
                ``blend_in + blend_out`` longer than the window (``frame_end - frame_start``).
        """
        values = np.array(self, dtype=np.float64)
        if not np.isfinite(values).all():
            raise EditError(f"{label}: window and blends must be finite numbers, got {tuple(self)}")
        if self.frame_end < self.frame_start:
            raise EditError(f"{label}: the window ends (frame {self.frame_end:g}) before it starts "
                            f"(frame {self.frame_start:g}): frame_end must be >= frame_start")
        if self.blend_in < 0 or self.blend_out < 0:
            raise EditError(f"{label}: blends must be >= 0 frames, got in {self.blend_in:g}, "
                            f"out {self.blend_out:g}")
        length = self.frame_end - self.frame_start
        if self.blend_in + self.blend_out > length:
            raise EditError(f"{label}: blend in ({self.blend_in:g}) + blend out ({self.blend_out:g}) frames are "
                            f"longer than the window ({self.frame_start:g}-{self.frame_end:g}, {length:g} frames): "
                            f"shorten the blends or widen the window")
        return self


def smoothstep(x: np.ndarray) -> np.ndarray:
    """``3x^2 - 2x^3`` of ``x`` clipped to [0, 1]: 0 -> 0 and 1 -> 1 with zero slope at both ends."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def window_ramp(window: EditWindow, frames: np.ndarray) -> np.ndarray:
    """The ramp ``(F,)`` of ``window`` on ``frames`` (see the module docstring); 0 outside the window.

    Args:
        window: the (checked) window.
        frames: ``(F,)`` scene frames.
    """
    f = np.asarray(frames, dtype=np.float64)
    start, end, bin_, bout = (float(v) for v in window)
    up = smoothstep((f - start) / bin_) if bin_ > 0 else np.ones_like(f)
    down = smoothstep((end - f) / bout) if bout > 0 else np.ones_like(f)
    inside = (f >= start) & (f <= end)
    return np.where(inside, up * down, 0.0)


def edit_weights(windows: Sequence[EditWindow], influence: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Weights ``(E, F)``: each edit's influence (clipped to [0, 1]) times its window's ramp.

    Args:
        windows: E windows.
        influence: ``(E, F)`` influence per edit and frame (an animated influence, sampled), or ``(E,)``.
        frames: ``(F,)`` scene frames.
    """
    f = np.asarray(frames, dtype=np.float64)
    inf = np.broadcast_to(np.asarray(influence, dtype=np.float64).reshape(len(windows), -1), (len(windows), len(f)))
    ramps = np.array([window_ramp(w, f) for w in windows]).reshape(len(windows), len(f))
    return np.clip(np.nan_to_num(inf, nan=0.0), 0.0, 1.0) * ramps


def blend_targets(hand_pos: np.ndarray, hand_rot: np.ndarray, edit_pos: np.ndarray, edit_rot: np.ndarray,
                  weights: np.ndarray, use_orientation: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """The hand's target per frame: the original hand pose moved toward each edit's target, in list order.

    ``p <- p + w_e (t_e - p)`` and, for edits with ``use_orientation``, ``R <- R exp(w_e log(R^T R_e))``
    (slerp along the shortest arc), for ``e = 0 .. E-1``: a later edit is applied on top of the earlier ones.

    Args:
        hand_pos: ``(F, 3)`` original hand (end effector) positions.
        hand_rot: ``(F, 3, 3)`` original hand rotations.
        edit_pos: ``(E, F, 3)`` each edit's target position per frame.
        edit_rot: ``(E, F, 3, 3)`` each edit's target rotation per frame (orthonormal).
        weights: ``(E, F)`` from :func:`edit_weights`.
        use_orientation: ``(E,)`` whether each edit moves the rotation too.

    Returns:
        ``(F, 3)`` target positions and ``(F, 3, 3)`` target rotations (the original rotation where no
        orientation edit is active).
    """
    pos = np.array(hand_pos, dtype=np.float64, copy=True)
    rot = np.array(hand_rot, dtype=np.float64, copy=True)
    w = np.asarray(weights, dtype=np.float64)
    for e in range(w.shape[0]):
        we = w[e]
        on = we > 0.0
        if not on.any():
            continue
        pos[on] += we[on, None] * (np.asarray(edit_pos[e], dtype=np.float64)[on] - pos[on])
        if use_orientation[e]:
            rel = rotation_log(np.swapaxes(rot[on], -1, -2) @ np.asarray(edit_rot[e], dtype=np.float64)[on])
            rot[on] = rot[on] @ exp_so3(we[on, None] * rel)
    return pos, rot


def joint_blend(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The weights of a joint-space blend (the whole-clip solver's ``influence``, as Blender's constraint influence
    blends): the hand is solved toward the edits' targets at full strength, and the solved pose is blended with the
    motion by the strongest edit's weight.

    Args:
        weights: ``(E, F)`` from :func:`edit_weights`.

    Returns:
        ``(E, F)`` the weights scaled so that the strongest edit on each frame is 1 (for :func:`blend_targets`), and
        ``(F,)`` that strongest weight (the blend's influence; 0 where no edit is active).
    """
    w = np.asarray(weights, dtype=np.float64)
    top = w.max(axis=0) if len(w) else np.zeros(w.shape[1])
    return w / np.where(top > 0.0, top, 1.0), top


def active_runs(active: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` index ranges (stop exclusive) of the runs of True in ``active`` ``(F,)``."""
    a = np.concatenate([[False], np.asarray(active, dtype=bool), [False]])
    edges = np.flatnonzero(a[1:] != a[:-1])
    return [(int(s), int(t)) for s, t in zip(edges[0::2], edges[1::2])]


def animated_hand(chain: ArmChain, frames: ChainFrames) -> tuple[np.ndarray, np.ndarray]:
    """The hand of the animated (original) pose: end effector ``(F, 3)`` and last joint's rotation ``(F, 3, 3)``,
    in world space and chain units (what the solver's targets are compared with)."""
    pose = forward_kinematics(chain_arrays(chain, frames, 1.0), np.asarray(frames.anim_rot, dtype=np.float64))
    return pose.end, pose.rot[:, -1]
