# SPDX-License-Identifier: GPL-3.0-or-later
"""Undo and redo around import and bake, in a windowed Blender under Xvfb (undo needs a window).

Runs only inside a Blender binary (the Debian 3.4 run) with ``xvfb-run`` on PATH, like
test_ui_screenshot.py; tools/undo_check.py does the work in the child Blender and writes a JSON report.
"""

from __future__ import annotations

from helpers import requires_blender_and_xvfb, run_windowed_check

TIMEOUT = 120  # seconds for the whole child run; the script itself gives up after --timeout
EXPECTED = (
    "import finished", "undo import: the armature is gone", "undo import: its action is gone",
    "undo import: the scene's frame range as before", "import: the scene takes the file's fps (the default)",
    "undo import: the scene's fps as before", "redo import: the scene plays at the file's fps again",
    "redo import: the armature is back",
    "redo import: identical keys", "bake finished", "one undo: the original action is assigned",
    "one undo: the original keys are identical", "one undo: the baked action is not used",
    "one undo: actions as before the bake", "one undo: no baked/original action recorded",
    "one undo: no error property", "one undo: the target is still there, moved (only the bake was undone)",
    "redo bake: the baked action is assigned", "redo bake: the baked keys are identical",
    "redo bake: baked/original actions recorded", "redo bake: the original keys are still intact",
    "add_edit finished", "bake_edits finished", "one undo of bake_edits: the previous bake is back",
    "one undo of bake_edits: its report is back", "one undo of bake_edits: the edit and its pin stay",
    "redo bake_edits: the edits' keys are back", "redo bake_edits: its report is back",
)


@requires_blender_and_xvfb
def test_undo_and_redo_around_import_and_bake(tmp_path):
    run_windowed_check(tmp_path, "undo_check.py", EXPECTED, screen="1280x1024x24", timeout=TIMEOUT)
