#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Build, test and demo Mocap IK.  Needs only python3 (3.11, which the bpy wheels require).

    python3 build.py                      build dist/mocap_ik-<ver>.zip (extension, 4.2+) and
                                          dist/mocap_ik-<ver>-legacy.zip (add-on, 3.4), validated
    python3 build.py test [PYTEST ARGS]   run blender_tests/ under pip bpy 5.0.1 (venv made on demand)
    python3 build.py test --bpy 4.5       ... under bpy 4.5.x (or 4.2)
    python3 build.py test --blender PATH  ... inside a Blender binary (--background --factory-startup)
    python3 build.py demo                 import the bundled sample, bake both chains, write out/
    python3 build.py fuzz --minutes N     long fuzzing run of the parser and solver
    python3 build.py bench NAME           run benchmarks/bench_NAME.py under bpy 5.0.1

Virtual environments live outside the repository, in ``$MOCAP_IK_VENVS`` (default
``~/.cache/mocap_ik/venvs``), one per Blender version, and are reused while their pins match.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
ADDON = ROOT / "addon"
DIST = ROOT / "dist"
ADDON_ID = "mocap_ik"

#: Exact pins per Blender version. bpy 4.2-5.0 wheels are built against numpy 1.x.
PINS = {
    "5.0": ["bpy==5.0.1", "numpy==1.26.4"],
    "4.5": ["bpy==4.5.15", "numpy==1.26.4"],
    "4.2": ["bpy==4.2.23", "numpy==1.26.4"],
}
#: Test-only packages (never shipped in the add-on).
TEST_PINS = ["pytest==9.2.0", "hypothesis==6.170.29", "ruff==0.17.7"]
#: Demo/benchmark-only packages: matplotlib draws out/demo.png; ikpy is the benchmark's comparison.
EXTRA_PINS = ["matplotlib==3.11.2", "ikpy==4.2.1"]
EXCLUDE_PARTS = {"__pycache__", ".pytest_cache", ".ruff_cache"}


def _log(msg: str) -> None:
    print(f"[build.py] {msg}", flush=True)


def _find_python311() -> str:
    """A Python 3.11 interpreter for the bpy wheels (they are built for 3.11 only)."""
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    for name in ("python3.11",):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("build.py: the bpy wheels need Python 3.11; install python3.11 and run again")


def venv_dir(version: str) -> Path:
    base = Path(os.environ.get("MOCAP_IK_VENVS", Path.home() / ".cache" / "mocap_ik" / "venvs"))
    return base / f"bpy-{version}"


def ensure_venv(version: str, extras: bool = False) -> Path:
    """Create (or reuse) the venv for ``version`` with its pins; return its python."""
    if version not in PINS:
        sys.exit(f"build.py: unknown --bpy {version!r}; choose one of {', '.join(PINS)}")
    reqs = PINS[version] + TEST_PINS + (EXTRA_PINS if extras else [])
    tag = hashlib.sha256("\n".join(reqs).encode()).hexdigest()[:16]
    vdir = venv_dir(version)
    python = vdir / "bin" / "python"
    stamp = vdir / f".pins-{tag}"
    if stamp.exists() and python.exists():
        return python
    if not python.exists():
        _log(f"creating venv {vdir}")
        vdir.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([_find_python311(), "-m", "venv", str(vdir)], check=True)
    _log(f"installing {' '.join(reqs)} into {vdir}")
    subprocess.run([str(python), "-m", "pip", "install", "--disable-pip-version-check", "-q", *reqs], check=True)
    for old in vdir.glob(".pins-*"):
        old.unlink()
    stamp.write_text("\n".join(reqs) + "\n")
    return python


def blender_ext_cli(python: Path) -> Path:
    """Path of the extension CLI shipped inside the bpy wheel (found without importing bpy)."""
    code = "import importlib.util as u; print(u.find_spec('bpy').submodule_search_locations[0])"
    bpy_dir = Path(subprocess.run([str(python), "-c", code], check=True, capture_output=True,
                                  text=True).stdout.strip())
    hits = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        sys.exit(f"build.py: blender_ext.py not found under {bpy_dir}")
    return hits[0]


def _addon_files() -> list[Path]:
    return sorted(p for p in ADDON.rglob("*") if p.is_file() and not EXCLUDE_PARTS & set(p.parts)
                  and p.suffix != ".pyc")


def addon_version() -> str:
    for line in (ADDON / "blender_manifest.toml").read_text().splitlines():
        if line.startswith("version"):
            return line.split("=", 1)[1].strip().strip('"')
    raise SystemExit("build.py: no version in blender_manifest.toml")


def build_legacy_zip(out_dir: Path) -> Path:
    """Zip for Blender 3.4's legacy add-on install: one top folder ``mocap_ik/`` with bl_info."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{ADDON_ID}-{addon_version()}-legacy.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in _addon_files():
            if f.name == "blender_manifest.toml":
                continue
            zf.write(f, f"{ADDON_ID}/{f.relative_to(ADDON).as_posix()}")
    return path


def build_extension_zip(out_dir: Path, cli: Path | None = None, blender: str | None = None) -> Path:
    """Build and validate the extension zip with Blender's own extension tool."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{ADDON_ID}-{addon_version()}.zip"
    if path.exists():
        path.unlink()
    # The tool zips everything in the source dir: build from a clean copy without caches.
    stage = out_dir / ".stage"
    shutil.rmtree(stage, ignore_errors=True)
    for f in _addon_files():
        dest = stage / f.relative_to(ADDON)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dest)
    try:
        if blender:
            base = [blender, "--background", "--factory-startup", "--command", "extension"]
        else:
            base = [sys.executable, str(cli)]
        subprocess.run([*base, "build", "--source-dir", str(stage), "--output-filepath", str(path)], check=True)
        subprocess.run([*base, "validate", str(path)], check=True)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return path


def cmd_build(_args: argparse.Namespace) -> int:
    python = ensure_venv("5.0")
    ext = build_extension_zip(DIST, cli=blender_ext_cli(python))
    legacy = build_legacy_zip(DIST)
    for z in (ext, legacy):
        with zipfile.ZipFile(z) as zf:
            names = zf.namelist()
        bad = [n for n in names if "test" in n.split("/")[0] or "__pycache__" in n or n.endswith((".pyc", ".bvh"))]
        if bad:
            sys.exit(f"build.py: {z.name} contains files that must stay out: {bad[:5]}")
        _log(f"built {z.relative_to(ROOT)} ({len(names)} files)")
    return 0


def _pytest_summary_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def cmd_test(args: argparse.Namespace) -> int:
    extra = list(args.pytest_args)
    if extra and extra[0] == "--":
        extra = extra[1:]
    if args.blender:
        cmd = [args.blender, "--background", "--factory-startup", "--python-exit-code", "1",
               "--python", str(ROOT / "blender_tests" / "run.py"), "--", *extra]
    else:
        python = ensure_venv(args.bpy)
        cmd = [str(python), "-m", "pytest", "-c", str(ROOT / "pyproject.toml"), "--rootdir", str(ROOT),
               str(ROOT / "blender_tests"), *extra]
    env = _pytest_summary_env()
    if args.blender:
        # A Blender linked to the system Python (Debian's) derives sys.prefix from the first
        # python3.x on PATH; a pyenv/venv interpreter there would hide the system site-packages.
        env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                      if "/.pyenv/versions/" not in p and p != str(Path(sys.prefix) / "bin"))
    _log(" ".join(cmd))
    return subprocess.run(cmd, cwd=ROOT, env=env).returncode


def _run_script(script: Path, argv: list[str], extras: bool = True) -> int:
    python = ensure_venv("5.0", extras=extras)
    return subprocess.run([str(python), str(script), *argv], cwd=ROOT, env=_pytest_summary_env()).returncode


def cmd_demo(args: argparse.Namespace) -> int:
    return _run_script(ROOT / "tools" / "demo.py", list(args.rest))


def cmd_fuzz(args: argparse.Namespace) -> int:
    return _run_script(ROOT / "tools" / "fuzz.py", ["--minutes", str(args.minutes)], extras=False)


def cmd_bench(args: argparse.Namespace) -> int:
    return _run_script(ROOT / "benchmarks" / f"bench_{args.name}.py", list(args.rest))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("build", help="build the zips (the default)")
    t = sub.add_parser("test", help="run the test suite headless")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--bpy", default="5.0", help="pip bpy version: 5.0 (default), 4.5 or 4.2")
    g.add_argument("--blender", help="path of a Blender binary to run the suite in")
    d = sub.add_parser("demo", help="run the main job on the bundled sample")
    d.add_argument("rest", nargs=argparse.REMAINDER)
    f = sub.add_parser("fuzz", help="long fuzzing run")
    f.add_argument("--minutes", type=float, default=5.0)
    b = sub.add_parser("bench", help="run a benchmark script")
    b.add_argument("name")
    b.add_argument("rest", nargs=argparse.REMAINDER)
    args, unknown = parser.parse_known_args(argv)
    if args.command == "test":
        args.pytest_args = unknown  # everything build.py does not know goes to pytest
    elif unknown and args.command not in ("demo", "bench"):
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    elif unknown:
        args.rest = list(getattr(args, "rest", [])) + unknown
    handlers = {None: cmd_build, "build": cmd_build, "test": cmd_test, "demo": cmd_demo, "fuzz": cmd_fuzz,
                "bench": cmd_bench}
    return handlers[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
