# SPDX-License-Identifier: GPL-3.0-or-later
"""Rest starts (the chain's keys deleted, the hand's path kept as the target) through the operators, on this
project's own samples, 480 frames: the path the solve settles on stays as smooth as the clip's own motion.

- Past the homotopy in rho, the near term holds the redundant joints near the path the homotopy carried to the
  targets, not near the rest pose (whose nearest solution jumps between frames where the hand moves fast).
- A restart of a frame the solve left short may not turn a joint to or from its neighbours faster than the path it
  repairs turns (where a still motion sets no speed limit): it leaves the frame short, reported, instead of flipping
  it onto another branch.
"""

from __future__ import annotations

import pytest
from conftest import ROOT, requires_bpy
from helpers import last_report
from roundtrip_cases import assert_passes, run

pytestmark = requires_bpy

FRAMES = 480


def test_a_thorax_rest_start_settles_near_the_carried_path():
    # measured: the largest frame-to-frame turn 2.08x the clip's own with the rest pose as the near term's anchor
    # to the end (the pass line is 2x), 0.76x anchored on the carried path
    out = run(ROOT / "sample_bvh" / "trial001_like_reach.bvh", "THORAX", "rest", max_frames=FRAMES, pick="judge")
    assert_passes(out, "rest")
    assert out.ratio <= 1.5, out


@pytest.mark.parametrize("pick", ["judge", "chain"])
def test_restarts_do_not_flip_a_rest_start_onto_another_branch(pick):
    import bpy

    # the homotopy leaves part of this clip short of its targets; restarts from other starts met them on another
    # branch and turned a chain bone 72 deg in one frame (29.8x the clip's own largest turn)
    out = run(ROOT / "sample_bvh" / "cmu_like_tpose_reach.bvh", "THORAX", "rest", max_frames=FRAMES, pick=pick)
    assert not out.nan and out.ratio <= 2.0, out
    report = last_report(bpy.context.object)
    assert report["not_converged_frames"] and report["warnings"], report  # the frames left short are reported
