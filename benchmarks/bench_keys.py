# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: sparse keys against the every-frame bake, through the operators, on the shared clips.

    python3 build.py bench keys [-- --frames 900 --dir ../shared/bvh --tolerance 0.5 --doc]

For every clip and both chains (LEFT_ARM position only, THORAX with orientation): import, Add Target along the hand's
path moved 5 cm forward and 3 cm up, bake with a key on every frame, then again with *Keys: Sparse*. Each bake's hand
and chain bones are read back as Blender plays the keys (``frame_set`` on every frame), and the sparse bake is
compared with the every-frame one: the hand's largest distance (mm per 1.7 m of body), the chain bones' largest
turn (deg), the keys on the chain's rotation curves against every frame's, and the bake times. The sparse bake is
also saved and played back in a fresh Blender process that never loaded the add-on (``--no-fresh`` skips it): the
hand and bones as that Blender plays the saved file, against the every-frame bake's. The figures the
issue asks for: every clip within 0.5 mm and 1 deg, at least 8x fewer keys over all clips, the fit adding at most
50% to the bake's time. Beside them, the floor (:func:`floor_mm`): how far the every-frame hand path itself is from
the nearest cubic curve keyed every 8 frames, the spacing 8x fewer keys leaves on average. Not a test: nothing is
asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import doc_header, quiet, write_doc_section  # noqa: E402

OFFSET = (0.0, -0.05, 0.03)

#: run by a fresh Blender (``python -c``) that never loads the add-on: play each saved file and keep the hand and
#: the chain bones' basis rotations per frame
READBACK = """
import json, sys
import bpy
import numpy as np
assert not hasattr(bpy.types.Object, "mocap_ik"), "the add-on is loaded"
for item in json.loads(sys.argv[1]):
    bpy.ops.wm.open_mainfile(filepath=item["blend"])
    assert not hasattr(bpy.types.Object, "mocap_ik"), "the add-on is loaded"
    obj, scene = bpy.data.objects[item["object"]], bpy.context.scene
    hand, basis = [], []
    for f in range(item["lo"], item["hi"] + 1):
        scene.frame_set(f)
        hand.append(list(obj.matrix_world @ obj.pose.bones[item["hand"]].tail))
        basis.append([[list(r) for r in obj.pose.bones[b].matrix_basis.to_3x3()] for b in item["bones"]])
    np.savez(item["out"], hand=np.array(hand), basis=np.array(basis))
"""


def _fresh() -> None:
    """An empty scene: the factory file headless; in a window (Decimate), the data removed by hand (reading the
    home file from a startup script there crashes Blender 3.4)."""
    import bpy

    if bpy.app.background:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        return
    for coll in (bpy.data.objects, bpy.data.armatures, bpy.data.actions):
        for item in list(coll):
            coll.remove(item)


def bake(path: Path, chain: str, mode: str, frames: int, tolerance: float, save: Path | None = None) -> dict:
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain
    from addon.blender.solve import last_report

    _fresh()
    with quiet():
        assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    scene = bpy.context.scene
    scene.frame_end = min(scene.frame_end, scene.frame_start + frames - 1)
    s = obj.mocap_ik
    s.chain, s.use_orientation, s.key_mode, s.key_tolerance = chain, chain == "THORAX", mode, tolerance
    with quiet():
        assert bpy.ops.mocap_ik.add_target(placement='PATH') == {'FINISHED'}
    s.target.delta_location = OFFSET
    t0 = time.perf_counter()
    with quiet():
        assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    seconds = time.perf_counter() - t0
    rig = resolve_chain(obj)
    hand, basis = [], []
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        hand.append(np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail))
        basis.append([np.array(obj.pose.bones[b].matrix_basis.to_3x3()) for b in rig.ik_bones])
    lo, hi = scene.frame_start, scene.frame_end  # (the keys in the baked range; outside, the clip's own stay)
    keys = sum(int(((co[:, 0] >= lo) & (co[:, 0] <= hi)).sum())
               for co in (animation.read_curve(fc) for fc in animation.iter_fcurves(obj, obj.animation_data.action)
                          if "rotation" in fc.data_path and any(f'"{b}"' in fc.data_path for b in rig.ik_bones)))
    bones = np.array([p for b in obj.data.bones for p in (b.head_local, b.tail_local)])
    height = float(np.ptp(bones, axis=0).max() * obj.matrix_world.median_scale)
    saved = None
    if save is not None:
        with quiet():
            bpy.ops.wm.save_as_mainfile(filepath=str(save), copy=True)
        saved = {"blend": str(save), "object": obj.name, "hand": rig.hand, "bones": list(rig.ik_bones), "lo": lo,
                 "hi": hi, "out": str(save.with_suffix(".npz"))}
    return {"hand": np.array(hand), "basis": np.array(basis), "keys": keys, "seconds": seconds, "height": height,
            "report": last_report(obj), "frames": scene.frame_end - scene.frame_start + 1, "saved": saved}


def play_fresh(items: list[dict]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The hand ``(F, 3)`` and bone rotations ``(F, n, 3, 3)`` of each saved file as a fresh Blender without the
    add-on plays it (this Python's bpy, or the Blender binary that runs this script)."""
    import subprocess

    import bpy

    args = json.dumps(items)
    if bpy.app.binary_path:  # (a Blender binary; the bpy module has none)
        cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python-expr",
               "import sys; sys.argv = [''] + sys.argv[sys.argv.index('--') + 1:]; exec(" + repr(READBACK) + ")",
               "--", args]
    else:
        cmd = [sys.executable, "-c", READBACK, args]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    out = []
    for item in items:
        with np.load(item["out"]) as data:
            out.append((data["hand"], data["basis"]))
    return out


def decimate(path: Path, chain: str, frames: int, tolerance: float, keep: float) -> tuple[np.ndarray, int]:
    """Blender's own Decimate (``graph.decimate``, by ratio) on the every-frame bake's chain rotation keys in the
    range, keeping ``keep`` of them (the sparse bake's share): the hand ``(F, 3)`` as Blender then plays it, and the
    keys left. Needs a window (a Graph Editor): run the script in a windowed Blender (``--decimate``)."""
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    bake(path, chain, "EVERY_FRAME", frames, tolerance)
    obj = bpy.context.object
    scene = bpy.context.scene
    rig = resolve_chain(obj)
    win = bpy.context.window_manager.windows[0]
    area = max(win.screen.areas, key=lambda a: a.width * a.height)
    area.type = 'GRAPH_EDITOR'
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    space = area.spaces.active
    space.dopesheet.show_only_selected = False
    space.dopesheet.show_hidden = True
    lo, hi = scene.frame_start, scene.frame_end
    chain_curves = []
    for fc in animation.iter_fcurves(obj, obj.animation_data.action):
        fc.select = "rotation" in fc.data_path and any(f'"{b}"' in fc.data_path for b in rig.ik_bones)
        if fc.select:
            chain_curves.append(fc)
        for kp in fc.keyframe_points:
            kp.select_control_point = fc.select and lo <= kp.co[0] <= hi
    region = next(r for r in area.regions if r.type == 'WINDOW')
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.graph.decimate(mode='RATIO', factor=float(np.clip(1.0 - keep, 0.0, 1.0)))
    left = sum(int(((co[:, 0] >= lo) & (co[:, 0] <= hi)).sum()) for co in map(animation.read_curve, chain_curves))
    hand = []
    for f in range(lo, hi + 1):
        scene.frame_set(f)
        hand.append(np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail))
    return np.array(hand), left


#: the floor's key spacing: 8x fewer keys than every frame leaves a key every 8 frames on average
FLOOR_SPACING = 8


def floor_mm(hand: np.ndarray, spacing: int = FLOOR_SPACING) -> np.ndarray:
    """``(F,)`` how far (the hand's units) the every-frame hand path ``hand`` ``(F, 3)`` lies from the nearest cubic
    Hermite curve keyed every ``spacing`` frames (values and slopes at the keys fitted by least squares): what a hand
    path keyed that sparsely misses at best, with every key placed evenly (the floor below which no fit with that
    many keys along the path gets, where the motion is as busy everywhere). The curves are ``core.sparse.hermite``'s
    (as Blender plays the sparse bake's keys), which is linear in the keys' values and slopes: its columns for one
    unit value or slope at each key are the least-squares basis."""
    from addon.core.sparse import hermite

    f = len(hand)
    keys = np.unique(np.append(np.arange(0, f, spacing), f - 1))
    unit = np.zeros((f, len(keys)))
    unit[keys, np.arange(len(keys))] = 1.0
    basis = np.concatenate([hermite(keys, unit, np.zeros_like(unit)), hermite(keys, np.zeros_like(unit), unit)],
                           axis=1)
    fit, *_ = np.linalg.lstsq(basis, hand, rcond=None)
    return np.linalg.norm(basis @ fit - hand, axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--dir", type=Path, default=ROOT.parent / "shared" / "bvh")
    ap.add_argument("--tolerance", type=float, default=0.5, help="Key Tolerance, mm per 1.7 m of body")
    ap.add_argument("--doc", action="store_true", help="write the table into docs/benchmarks.md")
    ap.add_argument("--no-fresh", action="store_true", help="skip playing the saved sparse bakes in a fresh Blender")
    ap.add_argument("--decimate", action="store_true", help="also Blender's graph.decimate at the same key count "
                    "(needs a window: xvfb-run blender --factory-startup --python benchmarks/bench_keys.py -- "
                    "--decimate)")
    args = ap.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

    import tempfile

    import addon
    from addon.core.transforms import rotation_angle

    addon.register()
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_keys_"))
    saved, everys = [], []
    for path in sorted(args.dir.glob("*.bvh")):
        for chain in ("LEFT_ARM", "THORAX"):
            every = bake(path, chain, "EVERY_FRAME", args.frames, args.tolerance)
            sparse = bake(path, chain, "SPARSE", args.frames, args.tolerance,
                          save=None if args.no_fresh else tmp / f"{path.stem}_{chain}.blend")
            saved.append(sparse["saved"])
            everys.append(every)
            mm = float(np.linalg.norm(sparse["hand"] - every["hand"], axis=1).max()) * 1000.0 * 1.7 / every["height"]
            deg = float(np.degrees(rotation_angle(sparse["basis"], every["basis"])).max())
            dec = (np.nan, 0)
            if args.decimate:
                hand, left = decimate(path, chain, args.frames, args.tolerance,
                                      sparse["keys"] / max(1, every["keys"]))
                dec = (float(np.linalg.norm(hand - every["hand"], axis=1).max()) * 1000.0 * 1.7 / every["height"],
                       left)
            floor = floor_mm(every["hand"]) * 1000.0 * 1.7 / every["height"]
            rows.append((path.stem, chain, every["frames"], every["keys"], sparse["keys"], mm, deg,
                         every["seconds"], sparse["seconds"], sparse["report"]["sparse_max_hand_mm"], *dec,
                         float(floor.max(initial=0.0)), float(np.mean(floor > args.tolerance)) if len(floor) else 0.0))
            print(f"{path.stem:36} {chain:8} {rows[-1][2]:5d} frames: keys {sparse['keys']:6d} of {every['keys']:6d} "
                  f"({every['keys'] / max(1, sparse['keys']):.1f}x), hand {mm:.3f} mm/1.7 m, bones {deg:.3f} deg, "
                  f"bake {sparse['seconds']:.2f} s against {every['seconds']:.2f} s"
                  + (f"; Decimate to {dec[1]} keys: hand {dec[0]:.3f} mm/1.7 m" if args.decimate else "")
                  + f"; the hand path keyed every {FLOOR_SPACING} frames at best: {rows[-1][12]:.3f} mm/1.7 m off, "
                  f"{100.0 * rows[-1][13]:.0f}% of frames over {args.tolerance}", flush=True)
    fresh = []
    if not args.no_fresh:
        for (hand, basis), every in zip(play_fresh(saved), everys):
            fresh.append((float(np.linalg.norm(hand - every["hand"], axis=1).max()) * 1000.0 * 1.7 / every["height"],
                          float(np.degrees(rotation_angle(basis, every["basis"])).max())))
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    every_keys, sparse_keys = sum(r[3] for r in rows), sum(r[4] for r in rows)
    t_every, t_sparse = sum(r[7] for r in rows), sum(r[8] for r in rows)
    within = sum(r[5] <= args.tolerance * 1.0001 and r[6] <= 1.0 + 1e-6 for r in rows)
    summary = (f"{len(rows)} clip-chains, {within} within {args.tolerance} mm per 1.7 m and 1 deg on every frame; keys "
               f"{sparse_keys} against {every_keys} every frame ({every_keys / max(1, sparse_keys):.1f}x fewer); bake "
               f"time {t_sparse:.1f} s against {t_every:.1f} s (+{100.0 * (t_sparse / t_every - 1.0):.0f}%)")
    if args.decimate:
        summary += (f"; Blender's Decimate (by ratio) to {sum(r[11] for r in rows)} keys: the hand up to "
                    f"{max(r[10] for r in rows):.1f} mm per 1.7 m from the every-frame bake, over 0.5 mm on "
                    f"{sum(r[10] > args.tolerance for r in rows)} of {len(rows)} clip-chains")
    over = [r for r in rows if r[12] > args.tolerance]
    worst = max((r[12] for r in rows), default=0.0)
    busiest = 100.0 * max((r[13] for r in rows), default=0.0)
    summary += (f"; the floor: the every-frame hand path itself, as the nearest cubic curve keyed every "
                f"{FLOOR_SPACING} frames (least squares, 8x fewer keys than every frame), is more than "
                f"{args.tolerance} mm per 1.7 m off it on {len(over)} of {len(rows)} clip-chains (up to {worst:.2f} "
                f"mm, on up to {busiest:.0f}% of a clip's frames)")
    if fresh:
        within_fresh = sum(mm <= args.tolerance * 1.0001 and deg <= 1.0 + 1e-6 for mm, deg in fresh)
        summary += (f"; played in a fresh Blender without the add-on from the saved files: {within_fresh} of "
                    f"{len(fresh)} within (the hand up to {max(mm for mm, _d in fresh):.3f} mm per 1.7 m, the bones "
                    f"{max(d for _m, d in fresh):.3f} deg)")
    print(summary)
    if args.doc:
        load = os.getloadavg()
        command = ("xvfb-run blender --factory-startup --python benchmarks/bench_keys.py -- --decimate --doc"
                   if args.decimate else "python3 build.py bench keys -- --doc")
        lines = ["## bench keys", "", doc_header(command) + f"; load {load[0]:.2f}.",
                 "", "- every clip and chain of the folder, target along the hand's path + 5 cm forward, 3 cm up; "
                 "the sparse bake read back as Blender plays it (frame_set), against the every-frame bake",
                 f"- {summary}", "",
                 "| clip | chain | frames | keys every frame | sparse keys | fewer | hand mm (per 1.7 m) | bones deg "
                 "| bake s every frame | bake s sparse | report's hand mm | fresh Blender hand mm "
                 "| fresh Blender bones deg | Decimate keys | Decimate hand mm | floor: hand path keyed every "
                 f"{FLOOR_SPACING} frames, mm | floor: frames over {args.tolerance} mm |",
                 "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for k, r in enumerate(rows):
            lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[3] / max(1, r[4]):.1f}x | {r[5]:.3f} | "
                         f"{r[6]:.3f} | {r[7]:.2f} | {r[8]:.2f} | {r[9]:.3f} | "
                         + (f"{fresh[k][0]:.3f} | {fresh[k][1]:.3f} | " if fresh else "- | - | ")
                         + (f"{r[11]} | {r[10]:.3f} |" if args.decimate else "- | - |")
                         + f" {r[12]:.3f} | {100.0 * r[13]:.0f}% |")
        write_doc_section(ROOT / "docs" / "benchmarks.md", "bench keys", "\n".join(lines) + "\n")
    _fresh()
    if args.decimate:
        sys.stdout.flush()
        os._exit(0)  # (a windowed Blender: leave once the run is done)


if __name__ == "__main__":
    main()
