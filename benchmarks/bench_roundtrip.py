# SPDX-License-Identifier: GPL-3.0-or-later
"""The four motion-quality round trips (edit, rest, overreach, window) on every clip in ../shared/bvh (or DIR).

    python3 build.py bench roundtrip [--frames 900] [--dir DIR] [--scenario edit|rest|overreach|window ...]
                                     [--mode CLIP|SEED] [--native] [--judge] [--doc]

One row per clip x chain x scenario: pass, share of frames within tolerance, ratio (the largest frame-to-frame
chain-bone rotation over the reference motion's; in the window, across the blends, over the judge's reference),
max error (mm per 1.7 m of body; in the window, the pin's drift where it is within reach), bake seconds; then a
total per scenario.
The scenarios and the pass rules are those of ../shared/DESIGN.md:

* edit, rest, overreach: by default run in this process through ``blender_tests/roundtrip_cases.py`` (the
  tests' version of the round trips, on the anatomical chain's bones), ``--frames`` frames from each clip's start;
* window (the edit window: the hand pinned for 1 s with 0.1 s blends a third into the clip, ``add_edit`` +
  ``bake_edits``): the judge's own script, ``../shared/tools/roundtrip/edit_window.py``, run on the whole folder
  in one process (benchmarks/judge.py), so it is judged exactly as ``run.sh window`` judges it: whole clips of at
  least 120 frames (``--frames`` does not apply), both chains. Skipped with a message when ../shared/tools is
  absent.

``--judge`` runs our side of every scenario through the judge's scripts instead (cd_edit.py, cd_roundtrip.py,
edit_window.py), each on the whole folder in one process, as ``../shared/tools/roundtrip/run.sh`` does.

``--native`` (implies ``--judge``) bakes each clip's case a second time with Blender's own tools: the judge's
stand-in ``../shared/tools/roundtrip/native/addon`` (loaded at run time, never copied) puts Blender's BVH
importer, its IK constraint (Legacy solver, the clavicle locked on THORAX) and ``nla.bake`` with visual keying
of only the chain's bones behind the same operator names, as ``NATIVE=1 run.sh`` runs it. Both sides run the same
judge script on the same folder and frames, each in one fresh process started the same way, one after the other
per scenario (which side goes first alternates), and are scored by the same code; each row prints both sides'
pass and bake seconds, each scenario its totals and the speed ratio. Settings given here (``--mode``) are set on
our side only.

``--doc`` writes the totals and the rows into docs/benchmarks.md (its section for this kind of run).
"""

from __future__ import annotations

import argparse
import io
import os
import sys
from contextlib import redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "blender_tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import judge  # noqa: E402
from common import doc_header, write_doc_section  # noqa: E402
from judge import Row  # noqa: E402
from roundtrip_cases import CHAINS, SCENARIOS  # noqa: E402

ALL_SCENARIOS = (*SCENARIOS, "window")
DOC = ROOT / "docs" / "benchmarks.md"
NAMES = {"edit": "(a) edit", "rest": "(b) rest start", "overreach": "(c) overreach", "window": "(d) edit window"}


def _in_process(path: Path, chain: str, scenario: str, frames: int, settings: dict | None) -> Row:
    """Our side of (a)-(c) through roundtrip_cases.run, in this process (the add-on registered here)."""
    from roundtrip_cases import run

    with redirect_stdout(io.StringIO()):
        out = run(path, chain, scenario, max_frames=frames, settings=settings)
    return Row("ours", path.name, chain, scenario, out.ok, frames=out.frames, seconds=out.bake_seconds,
               within=out.within, jump_deg=out.max_jump_deg, ref_deg=out.ref_jump_deg, max_mm=out.max_error_mm,
               note=out.note)


def _f(value: float | None, fmt: str, width: int) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:{width}{fmt}}"


def _side(row: Row | None) -> str:
    """pass, within, ratio, max mm, bake s of one side of a row (fixed width)."""
    if row is None:
        return f"{'-':4} {'-':>7} {'-':>6} {'-':>9} {'-':>7}"
    within = _f(None if row.within is None else 100.0 * row.within, ".1f", 6) + ("%" if row.within is not None
                                                                                    else " ")
    return (f"{'yes' if row.ok else 'NO':4} {within} {_f(row.ratio, '.2f', 6)} {_f(row.max_mm, '.4f', 9)} "
            f"{_f(row.seconds, '.2f', 7)}")


def _speed(ours: float, theirs: float, ours_frames: int = 0, theirs_frames: int = 0) -> str:
    """Blender's bake time over ours, "ours Nx faster"; per frame where the two sides baked different frames (the
    window: the stand-in leaves the scene at 24 fps, so its 1 s window is 24 frames on a 120 fps clip)."""
    if ours <= 0.0 or theirs <= 0.0:
        return "-"
    per_frame = ours_frames != theirs_frames and ours_frames > 0 and theirs_frames > 0
    r = theirs / ours * (ours_frames / theirs_frames if per_frame else 1.0)
    text = f"ours {r:.2f}x faster" if r >= 1.0 else f"ours {r:.2f}x (Blender {1.0 / r:.1f}x faster)"
    return text + (f" per frame ({theirs / ours:.2f}x in seconds, {ours_frames} against {theirs_frames} frames)"
                   if per_frame else "")


class Totals:
    """Pass counts and bake time per scenario and side; the speed ratio on the rows both sides baked."""

    def __init__(self) -> None:
        self.rows: dict[str, list[tuple[Row | None, Row | None]]] = {}

    def add(self, scenario: str, ours: Row | None, theirs: Row | None) -> None:
        self.rows.setdefault(scenario, []).append((ours, theirs))

    def summary(self, scenario: str) -> dict:
        pairs = self.rows.get(scenario, [])
        both = [(o, t) for o, t in pairs if o and t and o.seconds is not None and t.seconds is not None]
        out = {"n": len(pairs), "both": len(both)}
        for k, side in ((0, "ours"), (1, "blender")):
            rows = [p[k] for p in pairs if p[k] is not None]
            out[side] = dict(ok=sum(r.ok for r in rows), n=len(rows),
                             seconds=sum(r.seconds or 0.0 for r in rows), frames=sum(r.frames for r in rows),
                             both_seconds=sum(p[k].seconds for p in both), both_frames=sum(p[k].frames for p in both))
        return out


def _scenario_line(name: str, s: dict, native: bool) -> str:
    o = s["ours"]
    line = (f"{name}: ours {o['ok']}/{o['n']} pass, {o['seconds']:.1f} s baking {o['frames']} frames "
            f"({1e3 * o['seconds'] / max(o['frames'], 1):.2f} ms a frame)")
    if native:
        b = s["blender"]
        line += (f"; Blender {b['ok']}/{b['n']} pass, {b['seconds']:.1f} s baking {b['frames']} frames "
                 f"({1e3 * b['seconds'] / max(b['frames'], 1):.2f} ms a frame); "
                 f"{_speed(o['both_seconds'], b['both_seconds'], o['both_frames'], b['both_frames'])}")
        if s["both"] != s["n"]:
            line += f" (on the {s['both']} of {s['n']} rows both sides baked)"
    return line


def _markdown(command: str, totals: Totals, scenarios: list[str], native: bool, load: tuple, notes: list[str]) -> str:
    lines = [f"## {command.split(' --doc')[0].replace('python3 build.py ', '')}", "", doc_header(command) + ";",
             f"load average {load[0][0]:.2f} at the start, {load[1][0]:.2f} at the end.", ""]
    lines += [f"- {n}" for n in notes]
    if notes:
        lines.append("")
    if native:
        lines += ["| scenario | clip-chains | Mocap IK pass | Blender pass | Mocap IK bake s (ms a frame) | "
                  "Blender bake s (ms a frame) | speed, ours against Blender |", "|---|---|---|---|---|---|---|"]
    else:
        lines += ["| scenario | clip-chains | pass | bake s | frames | ms a frame |", "|---|---|---|---|---|---|"]
    for sc in scenarios:
        s = totals.summary(sc)
        o, b = s["ours"], s["blender"]
        if native:
            speed = _speed(o["both_seconds"], b["both_seconds"], o["both_frames"], b["both_frames"])
            lines.append(f"| {NAMES[sc]} | {s['n']} | {o['ok']}/{o['n']} | {b['ok']}/{b['n']} | {o['seconds']:.1f} "
                         f"({1e3 * o['seconds'] / max(o['frames'], 1):.2f}) | {b['seconds']:.1f} "
                         f"({1e3 * b['seconds'] / max(b['frames'], 1):.2f}) | {speed} |")
        else:
            lines.append(f"| {NAMES[sc]} | {s['n']} | {o['ok']}/{o['n']} | {o['seconds']:.1f} | {o['frames']} | "
                         f"{1e3 * o['seconds'] / max(o['frames'], 1):.2f} |")
    lines += ["", "<details><summary>one row per clip x chain x scenario</summary>", ""]
    head = "| clip | chain | scenario | pass | within | jump ratio | max mm | frames | bake s |"
    if native:
        head += " Blender pass | within | jump ratio | max mm | frames | bake s |"
    lines += [head, "|" + "---|" * (head.count("|") - 1)]

    def cells(r: Row | None) -> str:
        if r is None:
            return " - | - | - | - | - | - |"
        within = "-" if r.within is None else f"{100 * r.within:.1f}%"
        ratio = "-" if r.ratio is None else f"{r.ratio:.2f}"
        mm = "-" if r.max_mm is None else f"{r.max_mm:.4f}"
        sec = "-" if r.seconds is None else f"{r.seconds:.2f}"
        ok = ("yes" if r.ok else "**no**") + (f" ({r.note})" if r.note and not r.ok else "")
        return f" {ok} | {within} | {ratio} | {mm} | {r.frames} | {sec} |"

    for sc in scenarios:
        for o, t in totals.rows.get(sc, []):
            ref = o or t
            lines.append(f"| {Path(ref.clip).stem} | {ref.chain} | {sc} |" + cells(o) + (cells(t) if native else ""))
    lines += ["", "</details>"]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--dir", type=Path, default=ROOT.parent / "shared" / "bvh")
    ap.add_argument("--scenario", action="append", choices=ALL_SCENARIOS)
    ap.add_argument("--mode", choices=["CLIP", "SEED"], help="the solver mode set in the Solver panel "
                    "(default: the add-on's default)")
    ap.add_argument("--native", action="store_true", help="bake each case with Blender's IK constraint + nla.bake "
                    "beside ours (the judge's stand-in; implies --judge)")
    ap.add_argument("--judge", action="store_true", help="run our side through the judge's scripts too")
    ap.add_argument("--doc", action="store_true", help=f"write the results into {DOC.relative_to(ROOT)}")
    args = ap.parse_args()
    command = "python3 build.py bench roundtrip " + " ".join(sys.argv[1:])
    files = sorted(args.dir.glob("*.bvh"))
    if not files:
        print(f"no BVH files in {args.dir}")
        return 2
    scenarios = [s for s in ALL_SCENARIOS if s in (args.scenario or ALL_SCENARIOS)]
    settings = None if args.mode is None else {"mode": args.mode}
    use_judge, native, notes = args.judge or args.native, args.native, []
    if native and (why := judge.missing("blender")):
        print(f"--native skipped: {why}")
        native = False
    if (why := judge.missing("ours")) is not None:
        if use_judge:
            print(f"--judge skipped: {why}; our side runs in this process")
            use_judge = False
        if "window" in scenarios:
            print(f"window skipped: {why} (the window round trip runs the judge's edit_window.py)")
            scenarios.remove("window")
    if not scenarios:
        return 2
    if use_judge:
        notes.append("our side run through the judge's scripts (../shared/tools/roundtrip) as run.sh runs them: a "
                     "scenario's whole folder in one process")
    else:
        notes.append("edit, rest, overreach: our side through blender_tests/roundtrip_cases.py, in one process")
    if "window" in scenarios:
        notes.append("window: the judge's edit_window.py, whole clips of at least 120 frames (--frames does not "
                     "apply); its frames are the window's, its seconds those of mocap_ik.bake_edits")
    if native:
        notes.append("Blender: the judge's stand-in (../shared/tools/roundtrip/native: Blender's BVH importer, IK "
                     "constraint, nla.bake of the chain's bones), the same judge script and folder in one process, run "
                     "after or before ours per scenario; speed = Blender's bake seconds / ours on the rows both baked")
        notes.append("the stand-in leaves the scene at 24 fps where ours sets the clip's frame rate, so on clips not "
                     "at 24 fps the judge's edit waves (2 s) and its 1 s window span other frames on Blender's side "
                     "(as with NATIVE=1 run.sh); where the two sides bake different frames the speed is per frame")
    if settings:
        notes.append(f"our settings: {settings}")
    for note in notes:
        print(note)
    load = [os.getloadavg()]
    print(f"load average at start: {', '.join(f'{x:.2f}' for x in load[0])} on {os.cpu_count()} CPUs", flush=True)
    registered = False
    if not use_judge and any(s != "window" for s in scenarios):
        import addon

        addon.register()
        registered = True
    header = f"{'clip':34} {'chain':8} {'scenario':9} {'pass':4} {'within':>7} {'ratio':>6} {'max mm':>9} {'bake s':>7}"
    if native:
        header += f" | {'Blender':4} {'within':>7} {'ratio':>6} {'max mm':>9} {'bake s':>7} | speed"
    print(header, flush=True)
    totals = Totals()
    # the judge's scripts run each scenario on the whole folder in one process per side, as run.sh does (which side
    # goes first alternates from scenario to scenario, so neither always gets the fresher machine)
    judged: dict[tuple[str, str], dict[str, dict[str, Row]]] = {}
    for turn, scenario in enumerate(s for s in scenarios if use_judge or s == "window"):
        sides = ["ours", "blender"] if native else ["ours"]
        for side in (reversed(sides) if turn % 2 else sides):
            for r in judge.run_corpus(scenario, files, side, args.frames, settings if side == "ours" else None):
                judged.setdefault((r.clip, scenario), {}).setdefault(side, {})[r.chain] = r
    for path in files:
        for scenario in scenarios:
            if use_judge or scenario == "window":
                by_side = judged.get((path.name, scenario), {})
            else:
                by_side = {"ours": {c: _in_process(path, c, scenario, args.frames, settings) for c, _r in CHAINS}}
            chains = [c for c, _r in CHAINS if any(c in rows for rows in by_side.values())]
            if not chains and scenario == "window":
                print(f"{path.stem[:34]:34} {'':8} {scenario:9} (not judged: fewer than 120 frames)", flush=True)
            for chain in chains:
                ours, theirs = by_side.get("ours", {}).get(chain), by_side.get("blender", {}).get(chain)
                totals.add(scenario, ours, theirs)
                line = f"{path.stem[:34]:34} {chain:8} {scenario:9} {_side(ours)}"
                if native:
                    speed = (_speed(ours.seconds, theirs.seconds, ours.frames, theirs.frames)
                             if ours and theirs and ours.seconds and theirs.seconds else "-")
                    line += f" | {_side(theirs)} | {speed}"
                bad = [f"{who}: {r.note}" for who, r in (("ours", ours), ("Blender", theirs))
                       if r is not None and r.note and not r.ok]
                if bad:
                    line += "  (" + "; ".join(bad) + ")"
                print(line, flush=True)
    if registered:
        import addon

        addon.unregister()
    load.append(os.getloadavg())
    print()
    for scenario in scenarios:
        print(_scenario_line(scenario, totals.summary(scenario), native))
    all_rows = [p for sc in scenarios for p in totals.rows.get(sc, [])]
    ours = [o for o, _t in all_rows if o is not None]
    print(f"total: ours {sum(r.ok for r in ours)}/{len(ours)} pass, {sum(r.frames for r in ours)} frames, "
          f"{sum(r.seconds or 0.0 for r in ours):.1f} s baking", end="")
    if native:
        theirs = [t for _o, t in all_rows if t is not None]
        print(f"; Blender {sum(r.ok for r in theirs)}/{len(theirs)} pass, {sum(r.frames for r in theirs)} frames, "
              f"{sum(r.seconds or 0.0 for r in theirs):.1f} s baking", end="")
    print(f"\nload average at end: {', '.join(f'{x:.2f}' for x in load[1])}")
    if args.doc:
        # one section per kind of run (a run of the same kind replaces it; the section names its command)
        key = " ".join(["bench roundtrip", *(["--native"] if native else ["--judge"] if use_judge else []),
                        *([f"--mode {args.mode}"] if args.mode else []),
                        *([f"--frames {args.frames}"] if args.frames != 900 else []),
                        *([f"--scenario {sc}" for sc in scenarios] if len(scenarios) < len(ALL_SCENARIOS) else [])])
        write_doc_section(DOC, key, _markdown(command, totals, scenarios, native, tuple(load), notes))
        print(f"wrote {DOC.relative_to(ROOT)} ({key})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
