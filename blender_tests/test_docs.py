# SPDX-License-Identifier: GPL-3.0-or-later
"""What the README and docs/ show exists: operators, settings, commands and their flags, files, links."""

from __future__ import annotations

import re

import pytest
from conftest import ROOT, requires_bpy

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: a file of the repository a doc names (``tools/demo.py``)
PATH = r"(?<![\w./-])((?:tools|benchmarks|blender_tests|sample_bvh|addon)/[\w/.-]+\.\w+)"
#: the README is a newcomer's page, the rest lives in docs/
README_BYTES = 12 * 1024


def _text() -> str:
    return "\n".join(p.read_text(encoding="utf-8") for p in DOCS)


def test_the_readme_is_short_and_links_the_rest():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= README_BYTES, f"README.md is {size} bytes"
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for page in ("usage.md", "export_and_batch.md", "farm.md", "solver.md", "benchmarks.md", "demo.md"):
        assert f"docs/{page}" in readme, page


def test_links_and_paths_point_at_files():
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if target.startswith(("http://", "https://")):
                continue
            assert (doc.parent / target).exists(), f"{doc.name}: link to {target}"
        for path in re.findall(PATH, text):
            if "<" in path or "*" in path or re.search(r"[A-Z]{2,}", path):  # (a placeholder: bench_NAME.py)
                continue
            assert (ROOT / path).exists() or (ROOT / "addon" / path).exists(), f"{doc.name}: {path}"


def test_build_commands_and_benchmarks_exist():
    build = (ROOT / "build.py").read_text()
    commands = set(re.findall(r'add_parser\("(\w+)"', build))
    text = _text()
    for command in re.findall(r"build\.py (\w+)", text):
        assert command in commands, f"python3 build.py {command}"
    for name in {a or b for a, b in re.findall(r"build\.py bench (\w+)|`bench (\w+)", text)} - {"NAME"}:
        assert (ROOT / "benchmarks" / f"bench_{name}.py").exists(), f"bench {name}"
    listed = re.search(r"runs `benchmarks/bench_NAME.py`[^:]*\): (.*?)\.\n", text, re.S)
    assert listed, "the README lists the benchmarks"
    for name in re.findall(r"`(\w+)`", listed.group(1)):
        assert (ROOT / "benchmarks" / f"bench_{name}.py").exists(), f"bench {name}"


def test_the_batch_commands_flags_exist():
    from addon import cli

    flags = {opt for action in cli.build_parser()._subparsers._group_actions[0].choices["bake"]._actions
             for opt in action.option_strings}
    shown = set()
    for doc in DOCS:
        for line in doc.read_text(encoding="utf-8").splitlines():
            # a batch command line, or a flag the batch page lists
            if "cli.py" in line or (doc.name == "export_and_batch.md" and line.startswith("- `--")):
                shown |= set(re.findall(r"(?<![\w-])(--[a-z][a-z-]+)", line))
    shown -= {"--background", "--factory-startup", "--python", "--python-exit-code", "--bpy", "--blender",
              "--minutes", "--doc", "--native", "--frames-per-task"}
    missing = sorted(f for f in shown if f not in flags and f not in ("--help",))
    assert not missing, missing


@requires_bpy
def test_operators_and_settings_the_docs_name_exist():
    import bpy

    text = _text()
    for name in set(re.findall(r"bpy\.ops\.mocap_ik\.(\w+)", text)):
        assert hasattr(bpy.ops.mocap_ik, name) and bpy.ops.mocap_ik.__getattr__(name).idname() == \
            f"MOCAP_IK_OT_{name}", f"bpy.ops.mocap_ik.{name}"
    settings = bpy.types.Object.bl_rna.properties["mocap_ik"].fixed_type.bl_rna.properties.keys()
    for name in set(re.findall(r"obj\.mocap_ik\.(\w+)", text)):
        assert name in settings, f"obj.mocap_ik.{name}"


@pytest.mark.parametrize("page", ["usage.md", "export_and_batch.md", "demo.md"])
def test_every_docs_page_leads_back_to_the_readme(page):
    assert "(../README.md)" in (ROOT / "docs" / page).read_text(encoding="utf-8")
