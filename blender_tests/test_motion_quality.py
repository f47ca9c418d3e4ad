# SPDX-License-Identifier: GPL-3.0-or-later
"""Motion quality where the clip does not guide the solver, through the public operators on real clips.

The three round trips of ../shared/DESIGN.md (see roundtrip_cases.py) on every file in ../shared/bvh,
both chains, the keys read back with the add-on unregistered. CI runs the first FRAMES frames of each
clip; ``python3 build.py bench roundtrip`` runs the judged 900.
"""

from __future__ import annotations

import pytest
from conftest import requires_bpy, shared_bvh_files
from roundtrip_cases import CHAINS, RIGHT_CHAINS, SCENARIOS, assert_passes, run

pytestmark = requires_bpy

FRAMES = 300


def _clips() -> list:
    """Every shared clip under the README's test command (bpy 5.0); one clip on the other Blender versions (the
    solver is the same numpy code there; what differs, the key and action APIs, one clip exercises)."""
    files = shared_bvh_files()
    try:
        import bpy
    except ImportError:
        return []
    return files if bpy.app.version >= (5, 0, 0) else [p for p in files if p.stem == "snu_trial001"]


#: Cases that still fail: strict xfail, so one that starts to pass fails the run until it is taken off this list.
#: (Boxing THORAX rest start over its first 300 frames, ratio 2.04 before the path's null-space smoothing, passes.)
KNOWN_FAILURES: set[tuple[str, str, str]] = set()


def _case(p, chain: str, scenario: str):
    marks = [pytest.mark.xfail(strict=True, reason="a known failure: see KNOWN_FAILURES")] \
        if (p.stem, chain, scenario) in KNOWN_FAILURES else []
    return pytest.param(p, chain, scenario, id=f"{p.stem}-{chain}-{scenario}", marks=marks)


#: The right arm (the mirrored chains): the rest start on every clip (the hinge axes of both arms come from the
#: import), the other two round trips on one clip, to keep CI short: the chain code is the left's, mirrored.
RIGHT_CLIPS = ("snu_trial001",)

CASES = [_case(p, chain, scenario) for p in _clips() for chain, _rot in CHAINS for scenario in SCENARIOS]
CASES += [_case(p, chain, scenario) for p in _clips() for chain, _rot in RIGHT_CHAINS for scenario in SCENARIOS
          if scenario == "rest" or p.stem in RIGHT_CLIPS]


@pytest.mark.parametrize("path,chain,scenario", CASES)
def test_round_trip(path, chain, scenario):
    out = run(path, chain, scenario, max_frames=FRAMES)
    assert_passes(out, scenario)



#: Round trips judged over more frames than FRAMES, where a measured failure lay past them (issue 13): on frame 432
#: of this clip position and rotation cannot both be met, and a wave carried through it as a near miss left the hand
#: 0.9 mm farther from the target than the original pose until the solver re-solved such frames with the rotation
#: counting less (solver._no_farther).
LONG_CASES = [("cmu_max_131_01_bvh11", "THORAX_RIGHT", "overreach", 900)]


@pytest.mark.parametrize("stem,chain,scenario,frames", [
    pytest.param(*c, id="-".join(map(str, c))) for c in LONG_CASES if any(p.stem == c[0] for p in _clips())])
def test_long_round_trip(stem, chain, scenario, frames):
    path = next(p for p in _clips() if p.stem == stem)
    out = run(path, chain, scenario, max_frames=frames)
    assert out.frames == frames
    assert_passes(out, scenario)


#: the whole-clip solver (Mode = Whole Clip) on real clips through the operators: snu_trial001's rest start starts
#: the elbow at its stop (it stalled there at 4 mm before hinges started mid-range), its THORAX edit is the everyday
#: use, and its overreach leaves the reach
CLIP_CASES = [("snu_trial001", "LEFT_ARM", "rest", 300), ("snu_trial001", "THORAX", "edit", 300),
              ("snu_trial001", "THORAX", "overreach", 300)]


@pytest.mark.parametrize("stem,chain,scenario,frames", [
    pytest.param(*c, id="clip-" + "-".join(map(str, c))) for c in CLIP_CASES if any(p.stem == c[0] for p in _clips())])
def test_whole_clip_round_trip(stem, chain, scenario, frames):
    path = next(p for p in _clips() if p.stem == stem)
    out = run(path, chain, scenario, max_frames=frames, settings={"mode": "CLIP"})
    assert out.frames == frames
    assert_passes(out, scenario)
