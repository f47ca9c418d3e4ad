# SPDX-License-Identifier: GPL-3.0-or-later
"""A failed import, then the file browser again and a good file, 20 times, in a windowed Blender under Xvfb.

A first-session report saw one segfault (exit 139) in that sequence; tools/browser_check.py runs it as a user
clicks it. Runs only inside a Blender binary (the Debian 3.4 run) with ``xvfb-run`` on PATH.
"""

from __future__ import annotations

from helpers import requires_blender_and_xvfb, run_windowed_check

TIMEOUT = 240  # seconds for the whole child run; the script gives up after --timeout
EXPECTED = ("the bad file is refused with its line", "Import BVH opens the file browser",
            *(f"round {n}: the failed import left the scene as it was" for n in range(1, 21)),
            *(f"round {n}: the good file imported from the browser" for n in range(1, 21)))


@requires_blender_and_xvfb
def test_a_failed_import_then_the_browser_and_a_good_file_twenty_times(tmp_path):
    run_windowed_check(tmp_path, "browser_check.py", EXPECTED, screen="1280x1024x24", timeout=TIMEOUT)
