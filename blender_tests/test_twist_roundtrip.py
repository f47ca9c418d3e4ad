# SPDX-License-Identifier: GPL-3.0-or-later
"""The three round trips of ../shared/DESIGN.md on the twist samples (issue 15), through the public operators.

Two ways of picking the bones, both with the design notes' pass rule (roundtrip_cases.py):

- ``judge``: as ../shared/tools/roundtrip does: the bone whose tail is nearest the Empty and its 2 (LEFT_ARM) or
  4 (THORAX) parents. On a twist rig those are the twist halves: it perturbs the elbow (``lowerarm01.L``, its
  index 2) as if it were the shoulder and the shoulder as if it were the thorax, deletes the keys of the wrist,
  both forearm halves and the shoulder in (b) and keeps the upper arm's twist half as if it were the clavicle,
  and measures the smoothness of the hand, both forearm halves (and, THORAX, both upper-arm halves).
- ``chain``: the design notes' own words: the anatomical chain the add-on resolves (thorax, shoulder, elbow,
  wrist and the fixed bones between them), its ball joints perturbed in (a), its IK bones' keys deleted in (b).

Cases that fail are strict xfail with the reason measured.
"""

from __future__ import annotations

import math

import pytest
from conftest import ROOT, requires_bpy
from roundtrip_cases import SCENARIOS, assert_passes, run

pytestmark = requires_bpy

FRAMES = 300
SAMPLES = ("makehuman_like_twist_reach", "rigify_like_twist_reach")

#: (pick, chain, scenario) -> why it fails (measured on makehuman_like_twist_reach, 300 frames, bpy 5.0.1)
KNOWN_FAILURES = {
    ("judge", "THORAX", "edit"): "the judge perturbs the elbow hinge by a 20 deg 3-axis rotation: with the elbow's "
                                 "limits (-5..160 deg) 72% of those targets are out of the 8-DOF chain's reach "
                                 "(all of them without limits, at up to 74 deg of hyperextension)",
    ("judge", "LEFT_ARM", "overreach"): "the judge measures the hand and both forearm halves, which turn at most 0.48 "
                                        "deg a frame in this motion; the whole-clip solve's speed limit is 1.25x the "
                                        "chain's fastest joint (the shoulder, 1.2 deg), and its elbow turns 1.40 deg "
                                        "a frame where the target leaves the reach (2.9x)",
    ("chain", "THORAX", "rest"): "the whole-clip solve from rest ends on a path that flips the elbow 18.8 deg in one "
                                 "frame (frame 19): a local minimum with 10x the energy of a smooth path that meets "
                                 "every target (the robust solver's)",
}


def _cases() -> list:
    try:
        import bpy
    except ImportError:
        return []
    full = bpy.app.version >= (5, 0, 0)  # other versions: the passing judge cases on one sample (same numpy solver)
    out = []
    for sample in SAMPLES:
        for pick in ("judge", "chain"):
            for chain in ("LEFT_ARM", "THORAX"):
                for scenario in SCENARIOS:
                    reason = KNOWN_FAILURES.get((pick, chain, scenario))
                    if sample != SAMPLES[0] and (reason or pick == "chain"):
                        continue  # the Rigify twin: its names resolve alike (test_twist_bake); one run of each kind
                    if not full and (reason or pick == "chain" or sample != SAMPLES[0]
                                     or (chain, scenario) == ("THORAX", "overreach")):  # 25 s: bpy 5.0 only
                        continue
                    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
                    out.append(pytest.param(sample, pick, chain, scenario, marks=marks,
                                            id=f"{sample}-{pick}-{chain}-{scenario}"))
    return out


@pytest.mark.parametrize("sample,pick,chain,scenario", _cases())
def test_twist_round_trip(sample: str, pick: str, chain: str, scenario: str) -> None:
    out = run(ROOT / "sample_bvh" / f"{sample}.bvh", chain, scenario, max_frames=FRAMES, pick=pick)
    assert_passes(out, scenario)


@pytest.mark.parametrize("sample", ["makehuman_like_twist_reach", "game_like_twist_reach", "cmu_like_tpose_reach"])
def test_max_lean_holds_the_thorax_out_of_reach_without_a_pop(sample: str) -> None:
    """Max Lean at 20 deg (Solver panel; the default, set here all the same) on the THORAX overreach: the thorax
    comes back from the free solve's lean as the reach fades in, smoothly (it popped 5.5-8.7x the reference's step
    on the twist samples when the limit shrank from 180 deg where the target left the reach; held, the arm of the
    cmu-like sample bent 6 deg in one frame before it was kept near the free solve's arm), and no frame ends
    farther from its target than the original pose."""
    import bpy

    if bpy.app.version < (5, 0, 0):
        pytest.skip("25 s a sample: the numpy solver is the same on every version; bpy 5.0 runs it")
    out = run(ROOT / "sample_bvh" / f"{sample}.bvh", "THORAX", "overreach", max_frames=FRAMES,
              settings={"lean_limit": math.radians(20.0)})
    assert_passes(out, "overreach")
