# SPDX-License-Identifier: GPL-3.0-or-later
"""The judge's round-trip scripts (``../shared/tools/roundtrip``) run on a folder of clips, for ``bench roundtrip``.

The scripts are third-party reference, not part of the project: they are loaded at run time from ``../shared``
when it is there, never copied. Each call of :func:`run_corpus` runs one of them (``cd_edit.py`` for edit and
overreach, ``cd_roundtrip.py`` for rest, ``edit_window.py`` for window) in a fresh Python with bpy on a folder of
clips, from the directory whose ``./addon`` it loads, as ``run.sh`` does: every clip of the folder in that one
process, in the folder's order. ``./addon`` is this checkout for our add-on, ``native/`` for the judge's stand-in
that puts Blender's own IK constraint + ``nla.bake`` (visual keying) behind the same operator names (what
``run.sh`` does with ``NATIVE=1``). Both sides therefore get the same scenario code, the same random perturbation
(the scripts seed their generator at start and draw from it in the same order on both sides), the same frames and
the same scoring, in processes started the same way. (A process per clip, as this bench ran before, makes every
clip's first bake pay what a process pays once, which the judge pays once per folder.)

The scripts time ``mocap_ik.bake`` themselves (``bake_s``) but not ``mocap_ik.bake_edits``; so the subprocess runs
this file as a shim (``python judge.py SCRIPT ARGS``) that puts a thin proxy in front of ``bpy.ops`` before running
the script: it times every ``bake`` and ``bake_edits`` call (wall clock around the operator call alone, as the
scripts do), logs it to a file with the armature's name (the clip's: both importers name it after the file), and,
for our side, sets the bench's solver settings (``--mode``) on the active armature's ``mocap_ik`` right before the
bake, as a user sets them in the Solver panel. Nothing else is changed.
The scripts' folder can be given as ``$MOCAP_IK_ROUNDTRIP_DIR`` (for a checkout that is not beside ../shared).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: the judge's scripts: ../shared/tools/roundtrip beside the checkout, or $MOCAP_IK_ROUNDTRIP_DIR
JUDGE_DIR = Path(os.environ.get("MOCAP_IK_ROUNDTRIP_DIR") or ROOT.parent / "shared" / "tools" / "roundtrip")
NATIVE_DIR = JUDGE_DIR / "native"
SCRIPTS = {"edit": "cd_edit.py", "overreach": "cd_edit.py", "rest": "cd_roundtrip.py", "window": "edit_window.py"}
CHAINS = ("LEFT_ARM", "THORAX")
SIDES = ("ours", "blender")
#: environment of the shim: where it logs the timed operator calls, and the settings it sets before a bake
OPS_LOG_ENV = "MOCAP_IK_BENCH_OPS_LOG"
SETTINGS_ENV = "MOCAP_IK_BENCH_SETTINGS"
TIMED_OPS = ("bake", "bake_edits")
#: one row of edit_window.py's output: "<file> <chain>: ok|FAIL <details>" (an exception's text may run on)
_WINDOW_ROW = re.compile(r"^(?P<chain>LEFT_ARM|THORAX): (?P<ok>ok|FAIL)\b ?(?P<rest>.*)$")
_WINDOW_FIELDS = re.compile(r"outside changed (?P<outside>\d+) frames, pin drift (?P<drift>[-\d.e+naif]+) mm, "
                            r"edge jump (?P<jump>[-\d.e+naif]+) deg vs ref (?P<ref>[-\d.e+naif]+)")


@dataclass
class Row:
    """One clip x chain x scenario on one side, as the judge scored it."""

    side: str
    clip: str
    chain: str
    scenario: str
    ok: bool
    frames: int = 0  # frames the timed operator baked (the window's frames for bake_edits)
    seconds: float | None = None  # wall clock of the bake operator; None when it was never called
    within: float | None = None  # the lower of the shares of frames within the position / rotation tolerance
    jump_deg: float | None = None  # largest frame-to-frame chain-bone rotation (window: across the blends)
    ref_deg: float | None = None  # the reference it is held against (2x for a-c, 1.5x for the window)
    max_mm: float | None = None  # largest hand error per 1.7 m (window: the pin's drift where it is reachable)
    note: str = ""

    @property
    def ratio(self) -> float | None:
        if self.jump_deg is None or self.ref_deg is None:
            return None
        return self.jump_deg / max(self.ref_deg, 1e-9)


def missing(side: str = "ours") -> str | None:
    """Why the judge's scripts (and, for ``side='blender'``, its stand-in) cannot run here; None when they can."""
    for name in sorted(set(SCRIPTS.values())) + ["mik.py", "verify_blend.py"]:
        if not (JUDGE_DIR / name).is_file():
            return f"{JUDGE_DIR / name} not found"
    if side == "blender" and not (NATIVE_DIR / "addon" / "__init__.py").is_file():
        return f"{NATIVE_DIR / 'addon'} (Blender's IK constraint + nla.bake behind the mocap_ik names) not found"
    return None


def run_corpus(scenario: str, clips: list[Path], side: str, max_frames: int, settings: dict | None = None,
               timeout: float = 7200.0) -> list[Row]:
    """Run the judge's script of ``scenario`` on the folder of ``clips`` in one process, for ``side``, as ``run.sh``
    does; one :class:`Row` per clip and chain judged, in the script's order.

    The window round trip judges whole clips of at least 120 frames (``max_frames`` is not used there, as in
    ``run.sh``) and returns no row for a shorter clip.
    """
    if side not in SIDES:
        raise ValueError(side)
    tmp = Path(tempfile.mkdtemp(prefix="bench_judge_"))
    try:
        corpus = tmp / "corpus"
        corpus.mkdir()
        for clip in clips:
            (corpus / clip.name).symlink_to(clip.resolve())
        log = tmp / "ops.jsonl"
        env = dict(os.environ, CORPORA=str(corpus), TMPDIR=str(tmp), **{OPS_LOG_ENV: str(log)})
        env.pop("MODE", None)
        env.pop(SETTINGS_ENV, None)
        if scenario in ("edit", "overreach"):
            env["MODE"] = scenario  # cd_edit.py's scenario switch (not the solver mode)
        if side == "ours" and settings:
            env[SETTINGS_ENV] = json.dumps(settings)
        cmd = [sys.executable, str(Path(__file__).resolve()), str(JUDGE_DIR / SCRIPTS[scenario]), str(max_frames)]
        cwd = ROOT if side == "ours" else NATIVE_DIR  # the scripts load ./addon from the cwd
        try:
            proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
            out, err, code = proc.stdout, proc.stderr, proc.returncode
        except subprocess.TimeoutExpired as ex:
            out, err, code = _text(ex.stdout), _text(ex.stderr) + f"\ntimed out after {timeout:g} s", None
        ops = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.exists() else []
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if scenario == "window":
        rows = [r for clip in clips for r in _parse_window(out, side, clip.name)]
    else:
        rows = _parse_json(out, side, scenario)
    timed = {}
    for op in ops:  # the last timed call per clip and chain (each script bakes each chain of a clip once)
        timed[(op.get("clip", ""), op["chain"])] = op
    for row in rows:
        op = timed.get((_armature_name(row.clip), row.chain))
        if op is not None:
            row.seconds, row.frames = float(op["seconds"]), int(op["frames"])
            if op.get("error") and not row.note:
                row.note = op["error"]
    judged = {r.clip for r in rows}
    for clip in clips:
        if clip.name not in judged and (code not in (0, 1) or scenario != "window"):
            tail = " ".join((err or out or "").strip().splitlines()[-3:])[-300:]
            rows += [Row(side, clip.name, chain, scenario, False, note=f"judge script failed (exit {code}): {tail}")
                     for chain in CHAINS]
    return rows


def _armature_name(clip: str) -> str:
    """The name both importers give the armature of ``clip``: ``bpy.path.display_name_from_filepath`` (the file's
    name without its extension), cut to Blender's 63 bytes."""
    import bpy

    return bpy.path.display_name_from_filepath(clip).encode()[:63].decode(errors="ignore")


def _text(data: bytes | str | None) -> str:
    if data is None:
        return ""
    return data if isinstance(data, str) else data.decode(errors="replace")


def _parse_json(out: str, side: str, scenario: str) -> list[Row]:
    rows = []
    for line in out.splitlines():
        if not line.startswith("{"):
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "chain" not in rec or "ok" not in rec:
            continue
        shares = [rec[k] for k in ("within", "rot_within") if k in rec]
        ref = rec.get("ref_max_jump_deg", rec.get("orig_max_jump_deg"))
        note = rec.get("error", "")
        if not note and scenario == "overreach" and rec.get("worse_than_original"):
            note = "farther than the original pose"
        rows.append(Row(side, rec.get("file", "?"), rec["chain"], scenario, bool(rec["ok"]),
                        frames=int(rec.get("frames", 0)), seconds=rec.get("bake_s"),
                        within=min(shares) if shares else None, jump_deg=rec.get("max_jump_deg"), ref_deg=ref,
                        max_mm=rec.get("max_pos_mm"), note=note))
    return rows


def _parse_window(out: str, side: str, clip: str) -> list[Row]:
    rows = []
    for line in out.splitlines():
        m = _WINDOW_ROW.match(line[len(clip) + 1:]) if line.startswith(clip + " ") else None
        if m is None:
            continue
        row = Row(side, clip, m["chain"], "window", m["ok"] == "ok")
        f = _WINDOW_FIELDS.search(m["rest"])
        if f is not None:
            row.jump_deg, row.ref_deg, row.max_mm = float(f["jump"]), float(f["ref"]), float(f["drift"])
            if not row.ok:
                why = []
                if int(f["outside"]):
                    why.append(f"{f['outside']} frames changed outside")
                if row.max_mm > 0.1:
                    why.append(f"pin drift {row.max_mm:.3g} mm")
                if row.jump_deg > 1.5 * row.ref_deg + 1e-6:
                    why.append(f"pop {row.jump_deg:.1f} deg vs ref {row.ref_deg:.1f}")
                row.note = ", ".join(why)
        else:
            row.note = m["rest"][:200]
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------- the shim (subprocess)
def _shim(argv: list[str]) -> int:
    """Run the judge script ``argv[0]`` (its arguments after it) with ``bpy.ops.mocap_ik``'s bakes timed."""
    import runpy

    import bpy

    script = argv[0]
    settings = json.loads(os.environ.get(SETTINGS_ENV) or "{}")
    log_path = os.environ.get(OPS_LOG_ENV)
    real_ops = bpy.ops

    def timed(name: str, op):
        def call(*args, **kwargs):
            obj = bpy.context.view_layer.objects.active
            props = getattr(obj, "mocap_ik", None) if obj is not None else None
            for key, value in settings.items():
                setattr(props, key, value)
            chain = getattr(props, "chain", "?")
            clip = re.sub(r"\.\d{3}$", "", obj.name) if obj is not None else ""  # (a name taken gets a .001)
            if name == "bake_edits":
                frames = sum(int(e.frame_end) - int(e.frame_start) + 1 for e in props.edits) if props else 0
            else:
                scene = bpy.context.scene
                fa = kwargs.get("frame_start", scene.frame_start)
                fb = kwargs.get("frame_end", scene.frame_end)
                frames = int(fb) - int(fa) + 1
            error = ""
            t0 = time.perf_counter()
            try:
                return op(*args, **kwargs)
            except Exception as ex:
                error = f"{type(ex).__name__}: {str(ex)[:200]}"
                raise
            finally:
                seconds = time.perf_counter() - t0
                if log_path:
                    with open(log_path, "a") as fh:
                        fh.write(json.dumps(dict(op=name, chain=chain, clip=clip, frames=frames, seconds=seconds,
                                                 error=error, mode=getattr(props, "mode", None))) + "\n")
        return call

    class _Submodule:
        def __init__(self, sub):
            self._sub = sub

        def __getattr__(self, name):
            op = getattr(self._sub, name)
            return timed(name, op) if name in TIMED_OPS else op

        def __dir__(self):
            return dir(self._sub)

    class _Ops:
        def __getattr__(self, name):
            sub = getattr(real_ops, name)
            return _Submodule(sub) if name == "mocap_ik" else sub

        def __dir__(self):
            return dir(real_ops)

    bpy.ops = _Ops()
    sys.argv = [script, *argv[1:]]
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as ex:
        sys.stdout.flush()
        return ex.code if isinstance(ex.code, int) else (0 if ex.code is None else 1)
    finally:
        bpy.ops = real_ops
    return 0


if __name__ == "__main__":
    sys.exit(_shim(sys.argv[1:]))
