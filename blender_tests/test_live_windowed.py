# SPDX-License-Identifier: GPL-3.0-or-later
"""Live follow over the timeline and the Empty active, in a windowed Blender under Xvfb (issue 12).

Runs only inside a Blender binary (the Debian 3.4 run) with ``xvfb-run`` on PATH, like
test_undo_windowed.py; tools/live_check.py does the work in the child Blender and writes a JSON report.
"""

from __future__ import annotations

from helpers import requires_blender_and_xvfb, run_windowed_check

TIMEOUT = 240  # seconds for the whole child run (software GL is slow); the script gives up after --timeout
EXPECTED = (
    "import: the scene plays at the file's 120 fps",
    "live on, frame 30: the hand is on the target (frame 30)",
    "screen.frame_offset +30: the hand is on the target (frame 60)",
    "anim.change_frame 200 (timeline): the hand is on the target (frame 200)",
    "a script's timer: screen.frame_offset +1 twice: the hand is on the target (frame 202)",
    "a script's timer: anim.change_frame 150: the hand is on the target (frame 150)",
    "a script's own timer: 20 frame steps, 0.02 s apart: the hand is on the target (frame 170)",
    "still playing before the stop", "playback stopped", "playback moved the frame",
    "the Empty active: Solve Frame runs on its armature", "the Empty active: Bake runs on its armature",
    "the bake reached the lifted target on every frame", "the Bake's redo panel shows the real range",
    "the bake's report shows", "one undo: the bake's report is gone with the bake",
)


@requires_blender_and_xvfb
def test_live_follow_holds_the_hand_on_every_kind_of_frame_change(tmp_path):
    run_windowed_check(tmp_path, "live_check.py", EXPECTED, screen="1024x768x24", timeout=TIMEOUT)
