# SPDX-License-Identifier: GPL-3.0-or-later
"""Small helpers shared by the benchmark scripts."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """Silence the C-level stdout (operator reports, progress lines) while timing."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def doc_header(command: str) -> str:
    """The provenance lines of a section of docs/benchmarks.md: command, commit, Blender, machine, date."""
    import platform
    import subprocess
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return ""

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    if git("status", "--porcelain", "--", "addon"):
        commit += " with uncommitted changes in addon/"
    try:
        import bpy

        blender = f"bpy {bpy.app.version_string}"
    except ImportError:
        blender = "no bpy"
    return (f"`{command}` on {time.strftime('%Y-%m-%d %H:%M')}, commit {commit}, {blender}, Python "
            f"{platform.python_version()}, {os.cpu_count()} CPUs")


def write_doc_section(path: os.PathLike[str] | str, key: str, body: str) -> None:
    """Put ``body`` between the ``key`` markers of ``path`` (docs/benchmarks.md), replacing what was there.

    The section is appended when the file has no such markers; the file is created when missing.
    """
    from pathlib import Path

    path = Path(path)
    begin, end = f"<!-- {key}: written by the bench script, do not edit -->", f"<!-- {key}: end -->"
    text = path.read_text() if path.exists() else (
        "# Benchmarks\n\nThe figures on this page are written by the benchmark scripts themselves "
        "(`python3 build.py bench NAME ... --doc`), from one run each; each section says how and on what it was "
        "run. Timings are wall clock on a shared 2-core machine: they move from run to run.\n")
    block = f"{begin}\n{body.rstrip()}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def write_bench_doc(name: str, lines: list[str]) -> None:
    """Write the section ``bench NAME`` of docs/benchmarks.md: its heading, the command as run (``sys.argv``), the
    provenance (:func:`doc_header`), the load average at the end, then ``lines``."""
    import sys
    from pathlib import Path

    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    command = f"python3 build.py bench {name} -- " + " ".join(argv)
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    body = [f"## bench {name}", "", doc_header(command) + f"; load average {load} at the end.", "", *lines]
    write_doc_section(Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md", f"bench {name}",
                      "\n".join(body))
    print(f"wrote docs/benchmarks.md (bench {name})")
