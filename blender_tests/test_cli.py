# SPDX-License-Identifier: GPL-3.0-or-later
"""The headless batch command (addon/cli.py): outputs, failures, usage errors, resume, workers, entry points."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, requires_bpy

pytestmark = requires_bpy

SAMPLES = ROOT / "sample_bvh"
SAMPLE = SAMPLES / "trial001_like_reach.bvh"
CLI = ROOT / "addon" / "cli.py"
OFFSET = (0.0, -0.05, 0.03)
BAD = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  OFSET 1 2 3\n}\n"


def _main(argv) -> int:
    from addon import cli

    return cli.main([str(a) for a in argv])


def _hand_path(path, frames, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World hand-tail positions of a clip imported with our importer (fresh scene), via frame_set."""
    import bpy

    from addon.blender.rig import resolve_chain

    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = "THORAX"
    hand = resolve_chain(obj).hand
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append(np.array(obj.matrix_world @ obj.pose.bones[hand].tail))
    return np.array(out) + np.asarray(offset)


def test_bake_writes_every_output_and_follows_the_offset(tmp_path, capsys):
    from addon.core.bvh import load_bvh

    out = tmp_path / "out"
    code = _main(["bake", SAMPLE, SAMPLES / "cmu_like_tpose_reach.bvh", "--chain", "THORAX", "--orientation",
                  "--target-offset", ",".join(map(str, OFFSET)), "--output", out, "--format", "bvh,blend,json",
                  "--jobs", "0"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    names = ("trial001_like_reach", "cmu_like_tpose_reach")
    for name in names:
        for ext in ("bvh", "blend", "json"):
            assert (out / f"{name}.{ext}").stat().st_size > 0, f"{name}.{ext}"
        report = json.loads((out / f"{name}.json").read_text())
        assert report["status"] == "ok" and report["report"]["frames"] == 480
        assert report["report"]["converged"] == 480 and report["timing"]["total_s"] > 0
        assert f"] {name}: ok" in captured.err  # one progress line per clip, on stderr
        assert name in captured.out.split("clip", 1)[1]  # the table, on stdout
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["ok"], summary["failed"], summary["skipped"]) == (2, 0, 0)
    assert [r["clip"] for r in summary["results"]] == list(names)  # in input order
    exported = load_bvh(out / "trial001_like_reach.bvh")
    assert exported.skeleton.names == load_bvh(SAMPLE).skeleton.names
    frames = np.arange(1, 481, 40)
    np.testing.assert_allclose(_hand_path(out / "trial001_like_reach.bvh", frames),
                               _hand_path(SAMPLE, frames, OFFSET), atol=1e-5)


def test_a_malformed_clip_fails_alone(tmp_path, capsys):
    bad = tmp_path / "broken.bvh"
    bad.write_text(BAD)
    out = tmp_path / "out"
    code = _main(["bake", bad, SAMPLE, tmp_path / "missing.bvh", "--target-offset", "0,0,0", "--output", out,
                  "--jobs", "0", "--frames", "1:60"])
    err = capsys.readouterr().err
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    by_clip = {r["clip"]: r for r in summary["results"]}
    assert by_clip["broken"]["status"] == "failed" and "line 6" in by_clip["broken"]["reason"]
    assert by_clip["missing"]["status"] == "failed" and "does not exist" in by_clip["missing"]["reason"]
    assert by_clip["trial001_like_reach"]["status"] == "ok"
    assert by_clip["trial001_like_reach"]["report"]["frames"] == 60
    assert (out / "trial001_like_reach.bvh").exists() and not (out / "broken.bvh").exists()
    assert "broken: FAILED" in err


def test_a_bug_in_an_operator_fails_the_clip_with_its_traceback(tmp_path, monkeypatch, capsys):
    from addon.blender import export

    def broken(*_args, **_kwargs):
        raise ValueError("a bug in the export")

    monkeypatch.setattr(export, "export_armature", broken)
    out = tmp_path / "out"
    assert _main(["bake", SAMPLE, SAMPLES / "cmu_like_tpose_reach.bvh", "--target-offset", "0,0,0", "--frames",
                  "1:5", "--output", out, "--jobs", "0"]) == 1
    results = json.loads((out / "summary.json").read_text())["results"]
    assert [r["status"] for r in results] == ["failed", "failed"]  # the batch went on to the second clip
    assert results[0]["reason"] == "internal error: ValueError: a bug in the export"
    assert "Traceback" in results[0]["traceback"]
    capsys.readouterr()


@pytest.mark.parametrize("args, message", [
    (["--output", "{out}"], "give the target"),
    (["--target-offset", "1,2", "--output", "{out}"], "finite numbers X,Y,Z"),
    (["--target-offset", "0,0,0", "--frames", "20:10", "--output", "{out}"], "before the start"),
    (["--target-offset", "0,0,0", "--frames", "ten", "--output", "{out}"], "START:END"),
    (["--target-offset", "0,0,0", "--format", "bvh,fbx", "--output", "{out}"], "--format"),
    (["--target-offset", "0,0,0", "--set", "dampin=0.2", "--output", "{out}"], "unknown setting 'dampin'"),
    (["--target-offset", "0,0,0", "--set", "mode=FAST", "--output", "{out}"], "CLIP"),
    (["--target-offset", "0,0,0", "--damping", "0", "--output", "{out}"], "--damping must be a finite number > 0"),
    (["--target-offset", "0,0,0", "--jobs", "-1", "--output", "{out}"], "--jobs"),
    (["--target-offset", "0,0,0", "--target-path", "x.csv", "--output", "{out}"], "not allowed with"),
    (["--target-offset", "0,0,0"], "--output"),
    (["--target-offset", "0,0,0", "--output", "{out}", "--chain", "TAIL"], "THORAX"),
])
def test_usage_errors_exit_2(args, message, tmp_path, capsys):
    argv = ["bake", SAMPLE, *[a.replace("{out}", str(tmp_path / "out")) for a in args]]
    assert _main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_no_matching_inputs_is_a_usage_error(tmp_path, capsys):
    assert _main(["bake", str(tmp_path / "*.bvh"), "--target-offset", "0,0,0", "--output", tmp_path]) == 2
    assert "no BVH files match" in capsys.readouterr().err


def test_resume_skips_clips_whose_outputs_are_newer(tmp_path, capsys):
    clip = tmp_path / "clip.bvh"
    shutil.copyfile(SAMPLE, clip)
    os.utime(clip, (1_000_000_000, 1_000_000_000))
    out = tmp_path / "out"
    argv = ["bake", clip, "--target-offset", "0,0,0", "--output", out, "--jobs", "0", "--frames", "1:30",
            "--resume"]
    assert _main(argv) == 0
    first = (out / "clip.json").stat().st_mtime_ns
    assert _main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["skipped"] == 1 and summary["results"][0]["status"] == "skipped"
    assert summary["results"][0]["report"]["frames"] == 30  # from the clip's JSON
    assert (out / "clip.json").stat().st_mtime_ns == first
    os.utime(clip)  # the clip is now newer than its outputs
    assert _main(argv) == 0
    assert json.loads((out / "summary.json").read_text())["ok"] == 1
    assert (out / "clip.json").stat().st_mtime_ns > first
    capsys.readouterr()


def test_target_path_csv(tmp_path):
    frames = np.arange(100, 141)
    path = _hand_path(SAMPLE, frames, OFFSET)
    csv = tmp_path / "path.csv"
    csv.write_text("frame,x,y,z\n" + "".join(f"{f},{x!r},{y!r},{z!r}\n" for f, (x, y, z) in zip(frames, path)))
    out = tmp_path / "out"
    assert _main(["bake", SAMPLE, "--chain", "THORAX", "--target-path", csv, "--frames", "100:140",
                  "--output", out, "--jobs", "0", "--format", "bvh,json"]) == 0
    report = json.loads((out / "trial001_like_reach.json").read_text())["report"]
    assert report["frames"] == 41 and report["converged"] == 41
    np.testing.assert_allclose(_hand_path(out / "trial001_like_reach.bvh", frames), path, atol=1e-5)
    # A CSV with orientation on but without quaternion columns fails the clip with a reason.
    assert _main(["bake", SAMPLE, "--target-path", csv, "--orientation", "--output", tmp_path / "o2",
                  "--jobs", "0"]) == 1
    reason = json.loads((tmp_path / "o2" / "summary.json").read_text())["results"][0]["reason"]
    assert "qw,qx,qy,qz" in reason


def test_edit_list(tmp_path):
    """``--edits``: the hand pulled by an offset over one window (blended in and out) and pinned over another;
    outside the windows the clip's own hand path, on the windows the edits' targets."""
    offset = np.array(OFFSET)
    edits = tmp_path / "edits.json"
    edits.write_text(json.dumps([
        {"name": "reach", "frame_start": 100, "frame_end": 160, "blend_in": 10, "blend_out": 10,
         "offset": list(offset)},
        {"name": "hold", "frame_start": 200, "frame_end": 260, "pin": 200, "blend_in": 5, "blend_out": 5},
    ]))
    out = tmp_path / "out"
    assert _main(["bake", SAMPLE, "--chain", "THORAX", "--edits", edits, "--output", out, "--jobs", "0"]) == 0
    result = json.loads((out / "trial001_like_reach.json").read_text())
    report = result["report"]
    assert [e["name"] for e in report["edits"]] == ["reach", "hold"], report["edits"]
    assert report["frames"] == report["converged"] == (160 - 100 - 1) + (260 - 200 - 1), report
    outside = np.r_[np.arange(1, 100, 9), np.arange(161, 200, 7), np.arange(261, 481, 20)]
    full_reach, full_hold = np.arange(110, 151, 8), np.arange(205, 256, 10)
    frames = np.r_[outside, full_reach, full_hold]
    got = _hand_path(out / "trial001_like_reach.bvh", frames)
    orig = _hand_path(SAMPLE, frames)
    n, m = len(outside), len(full_reach)
    np.testing.assert_allclose(got[:n], orig[:n], atol=1e-5)
    np.testing.assert_allclose(got[n:n + m], orig[n:n + m] + offset, atol=1e-5)
    pin = _hand_path(SAMPLE, [200])[0]
    np.testing.assert_allclose(got[n + m:], np.broadcast_to(pin, (len(full_hold), 3)), atol=1e-5)


@pytest.mark.parametrize("edits, message", [
    ("[", "not valid JSON"),
    ("{}", "a JSON list of edits"),
    ('[{"frame_start": 10, "frame_end": 20}]', "exactly one target"),
    ('[{"frame_start": 10, "frame_end": 20, "pin": 10, "offset": [0, 0, 0]}]', "got offset, pin"),
    ('[{"frame_start": 30, "frame_end": 20, "pin": 10}]', "before frame_start"),
    ('[{"frame_start": 10, "frame_end": 20, "blend_in": 8, "blend_out": 8, "pin": 10}]', "do not fit"),
    ('[{"frame_start": 10, "frame_end": 20, "offset": [0, 0]}]', "three finite numbers"),
    ('[{"frame_start": 10, "frame_end": 20, "pin": 10, "influense": 1}]', "unknown key 'influense'"),
    ('[{"frame_start": 10, "frame_end": 20, "pin": 10, "influence": 2}]', "from 0 to 1"),
    ('[{"frame_start": 10, "frame_end": 20, "path": "nowhere.csv"}]', "is not a file"),
])
def test_bad_edit_lists_are_usage_errors(edits, message, tmp_path, capsys):
    path = tmp_path / "edits.json"
    path.write_text(edits)
    assert _main(["bake", SAMPLE, "--edits", path, "--output", tmp_path / "out"]) == 2
    err = capsys.readouterr().err
    assert message in err and "edits.json" in err, err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_worker_processes_and_a_crash_loses_one_clip(tmp_path, monkeypatch, capsys):
    """--jobs 2: clips run in worker processes; a worker that dies fails only its clip and is replaced."""
    from addon import cli

    crash = tmp_path / "crashme.bvh"
    shutil.copyfile(SAMPLE, crash)
    other = tmp_path / "other.bvh"
    shutil.copyfile(SAMPLE, other)
    monkeypatch.setenv(cli.CRASH_ENV, "crashme")
    out = tmp_path / "out"
    code = _main(["bake", crash, SAMPLE, other, "--target-offset", "0,0,0", "--output", out, "--jobs", "2",
                  "--frames", "1:20", "--format", "json"])
    err = capsys.readouterr().err
    assert code == 1, err
    results = {r["clip"]: r for r in json.loads((out / "summary.json").read_text())["results"]}
    assert results["crashme"]["status"] == "failed" and "worker process died" in results["crashme"]["reason"]
    assert results["trial001_like_reach"]["status"] == "ok" and results["other"]["status"] == "ok"
    assert results["other"]["report"]["frames"] == 20
    pids = {r.get("pid") for r in results.values() if r["status"] == "ok"}
    assert None not in pids and os.getpid() not in pids  # baked in other processes


def _script_command(cli, args: list[str]) -> list[str]:
    """`blender -b --factory-startup --python cli.py -- ARGS` in a Blender binary, `python cli.py ARGS` with pip bpy."""
    import bpy

    if bpy.app.binary_path:
        return [bpy.app.binary_path, "--background", "--factory-startup", "--python", str(cli), "--", *args]
    return [sys.executable, str(cli), *args]


def test_script_entry_point_of_the_installed_add_on(tmp_path):
    """The documented command line on the add-on as installed (the built zip, unpacked), in a fresh Blender."""
    import zipfile

    from helpers import build_legacy_zip

    with zipfile.ZipFile(build_legacy_zip(tmp_path / "dist")) as zf:
        zf.extractall(tmp_path / "addons")
    cli = tmp_path / "addons" / "mocap_ik" / "cli.py"
    out = tmp_path / "out"
    run = subprocess.run(_script_command(cli, ["bake", str(SAMPLE), "--target-offset", "0,0.01,0", "--frames",
                                               "1:10", "--output", str(out), "--jobs", "0"]),
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["ok"] == 1
    assert "trial001_like_reach" in run.stdout and "] trial001_like_reach: ok" in run.stderr
    usage = subprocess.run(_script_command(CLI, ["bake", str(SAMPLE), "--output", str(out)]), capture_output=True,
                           text=True, timeout=600)
    assert usage.returncode == 2 and "give the target" in usage.stderr


def test_extension_command_registration():
    """On 4.2+ the add-on registers `blender --command mocap_ik`; its handler is main()."""
    import bpy

    from addon import cli

    if not hasattr(bpy.utils, "register_cli_command"):
        assert cli._cli_handles == []
        pytest.skip("Blender without extension commands (before 4.2)")
    assert len(cli._cli_handles) == 1
    assert cli._command(["bake", "--help"]) == 0
    assert cli._command(["bake"]) == 2


def test_shards_and_merge_as_a_farm_runs_them(tmp_path, capsys):
    """Two --shard tasks with their own --summary, then `merge`: one summary.json with every clip."""
    clips = tmp_path / "clips"
    clips.mkdir()
    for name in ("a", "b", "c"):
        shutil.copyfile(SAMPLE, clips / f"{name}.bvh")
    (clips / "d.bvh").write_text(BAD)
    out = tmp_path / "out"
    codes = [_main(["bake", str(clips / "*.bvh"), "--target-offset", "0,0,0", "--frames", "1:5", "--format", "json",
                    "--output", out, "--jobs", "0", "--shard", f"{k}/2", "--summary",
                    out / "summaries" / f"bake-{k}.json"]) for k in (1, 2)]
    assert codes == [0, 1]  # a, b in the first; c and the malformed d in the second
    assert not (out / "summary.json").exists()
    capsys.readouterr()
    assert _main(["merge", out]) == 1
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert [(r["clip"], r["status"]) for r in summary["results"]] == [("a", "ok"), ("b", "ok"), ("c", "ok"),
                                                                      ("d", "failed")]
    assert "d" in printed and "failed" in printed
    assert _main(["merge", tmp_path / "nothing"]) == 2


def test_allow_failed_clips_makes_a_bad_clip_a_result(tmp_path, capsys):
    """--allow-failed-clips (the farm's tasks): a clip that cannot be baked is named with its reason in the table,
    the summary and the last lines printed, and the run exits 0; so does `merge --allow-failed-clips`."""
    bad = tmp_path / "broken.bvh"
    bad.write_text(BAD)
    out = tmp_path / "out"
    argv = ["bake", bad, SAMPLE, "--target-offset", "0,0,0", "--frames", "1:5", "--format", "json", "--output", out,
            "--jobs", "0", "--summary", out / "summaries" / "bake-1.json"]
    assert _main(argv) == 1  # without the option, as before
    capsys.readouterr()
    assert _main([*argv, "--allow-failed-clips"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summaries" / "bake-1.json").read_text())
    assert (summary["ok"], summary["failed"]) == (1, 1)
    assert len(summary["failed_clips"]) == 1 and summary["failed_clips"][0]["clip"] == "broken"
    assert "line 6" in summary["failed_clips"][0]["reason"]
    tail = printed.strip().splitlines()[-3:]  # the failed clips and the counts end the log
    assert tail[0].startswith("FAILED: 1 of 2 clips") and tail[1].startswith("  broken: broken.bvh: line 6"), tail
    assert tail[2].startswith("1 ok, 1 FAILED, 0 skipped"), tail
    assert _main(["merge", out]) == 1
    capsys.readouterr()
    assert _main(["merge", out, "--allow-failed-clips"]) == 0
    printed = capsys.readouterr().out
    merged = json.loads((out / "summary.json").read_text())
    assert merged["failed"] == 1 and merged["failed_clips"][0]["clip"] == "broken"
    assert "FAILED: 1 of 2 clips" in printed and printed.strip().splitlines()[-1].startswith("1 ok, 1 FAILED")


def test_a_run_that_cannot_work_fails_even_with_allow_failed_clips(tmp_path, monkeypatch, capsys):
    """What is not a clip's fault still fails the run: an output folder that cannot be written (exit 2, before any
    clip is baked) and a worker process that cannot start (exit 1)."""
    import tempfile

    from addon import cli

    out = tmp_path / "out"
    out.mkdir()
    real_mkstemp = tempfile.mkstemp

    def read_only(*args, **kwargs):
        if str(kwargs.get("dir", "")) == str(out):
            raise PermissionError(13, "Permission denied")
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    argv = ["bake", SAMPLE, "--target-offset", "0,0,0", "--frames", "1:5", "--format", "json", "--output", out,
            "--allow-failed-clips"]
    assert _main([*argv, "--jobs", "0"]) == 2
    assert f"--output: cannot write in {out}: Permission denied" in capsys.readouterr().err
    assert not (out / "summary.json").exists() and not (out / "trial001_like_reach.json").exists()
    monkeypatch.setattr(tempfile, "mkstemp", real_mkstemp)

    def no_blender() -> list[str]:
        return [str(tmp_path / "no-such-blender")]

    monkeypatch.setattr(cli, "_worker_command", no_blender)
    assert _main([*argv, "--jobs", "1"]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == 1 and "cannot start a Blender worker process" in summary["failed_clips"][0]["reason"]
    capsys.readouterr()


def test_resume_rebakes_clips_made_with_other_options_or_add_on(tmp_path, monkeypatch, capsys):
    """--resume skips a clip only when its JSON says its outputs were made with the same options, target files and
    add-on (version and source): another chain, frame range, solver setting, offset, an edited target CSV or another
    add-on re-bakes it."""
    from addon import batch

    clip = tmp_path / "clip.bvh"
    shutil.copyfile(SAMPLE, clip)
    os.utime(clip, (1_000_000_000, 1_000_000_000))
    out = tmp_path / "out"
    base = ["bake", clip, "--output", out, "--jobs", "0", "--resume"]

    def run(*extra) -> str:
        assert _main([*base, *extra]) == 0
        capsys.readouterr()
        return json.loads((out / "summary.json").read_text())["results"][0]["status"]

    first = ["--target-offset", "0,0,0", "--frames", "1:20"]
    assert run(*first) == "ok"
    recipe = json.loads((out / "clip.json").read_text())["recipe"]
    assert recipe["chain"] == "LEFT_ARM" and recipe["frames"] == [1, 20] and recipe["addon"]["version"] == "0.1.0"
    assert run(*first) == "skipped"
    assert run(*first, "--chain", "THORAX") == "ok"
    assert run(*first, "--chain", "THORAX") == "skipped"
    assert run("--target-offset", "0,0,0", "--frames", "1:25", "--chain", "THORAX") == "ok"
    assert run("--target-offset", "0,0.01,0", "--frames", "1:25", "--chain", "THORAX") == "ok"
    assert run("--target-offset", "0,0.01,0", "--frames", "1:25", "--chain", "THORAX", "--damping", "0.2") == "ok"
    assert json.loads((out / "clip.json").read_text())["recipe"]["settings"] == {"damping": 0.2}
    last = ["--target-offset", "0,0.01,0", "--frames", "1:25", "--chain", "THORAX", "--damping", "0.2"]
    assert run(*last) == "skipped"
    real = batch.addon_identity()
    monkeypatch.setattr(batch, "addon_identity", lambda: {**real, "version": "0.2.0"})
    assert _main([*base, *last]) == 0
    assert "clip: re-baking, its outputs were made with a different add-on" in capsys.readouterr().err
    assert json.loads((out / "clip.json").read_text())["recipe"]["addon"]["version"] == "0.2.0"
    assert run(*last) == "skipped"
    # A target CSV: its content counts, not only its name.
    csv = tmp_path / "path.csv"
    csv.write_text("frame,x,y,z\n1,0.2,0.3,1.2\n10,0.2,0.3,1.3\n")
    assert run("--target-path", csv, "--frames", "1:10") == "ok"
    assert run("--target-path", csv, "--frames", "1:10") == "skipped"
    csv.write_text("frame,x,y,z\n1,0.2,0.3,1.2\n10,0.2,0.35,1.3\n")
    assert run("--target-path", csv, "--frames", "1:10") == "ok"
    # Outputs of an older version (no recipe in the JSON) are re-baked.
    data = json.loads((out / "clip.json").read_text())
    del data["recipe"]
    (out / "clip.json").write_text(json.dumps(data))
    assert _main([*base, "--target-path", csv, "--frames", "1:10"]) == 0
    assert "clip: re-baking, its JSON does not record what made its outputs" in capsys.readouterr().err
    # Without the JSON there is nothing to compare with.
    assert _main([*base, "--target-path", csv, "--format", "bvh"]) == 2
    assert "--resume needs json in --format" in capsys.readouterr().err


def _truncated(tmp_path, rows: int):
    """The sample cut after ``rows`` motion rows, at a row boundary, its header still saying 'Frames: 480'."""
    lines = SAMPLE.read_text().splitlines(keepends=True)
    first = next(k for k, line in enumerate(lines) if line.startswith("Frame Time:")) + 1
    clip = tmp_path / "cut.bvh"
    clip.write_text("".join(lines[:first + rows]))
    return clip


def test_import_warnings_reach_the_json_the_table_and_the_summary_and_strict_fails_them(tmp_path, capsys):
    """A clip truncated at a row boundary bakes the rows there are, but says so in its JSON, the table, the
    findings, the progress line and summary.json; --strict makes it a failure."""
    clip = _truncated(tmp_path, 251)
    out = tmp_path / "out"
    argv = ["bake", clip, "--target-offset", "0,0,0", "--output", out, "--jobs", "0"]
    assert _main(argv) == 0
    captured = capsys.readouterr()
    result = json.loads((out / "cut.json").read_text())
    assert result["status"] == "ok" and result["report"]["frames"] == 251
    expected = "import: cut.bvh: line "
    imported = [w for w in result["warnings"] if w.startswith(expected)]
    assert len(imported) == 1 and "'Frames: 480' but 251 complete rows follow" in imported[0], result["warnings"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["warnings"]["import"] == 1 and summary["warnings"]["clips"] == 1
    assert summary["results"][0]["warnings"] == result["warnings"]
    table = captured.out.split("findings:", 1)[0]
    head = next(line for line in table.splitlines() if line.startswith("clip "))
    assert "  warnings  " in head and " 1 (1 import) " in table, table
    assert f"  cut: {imported[0]}" in captured.out.split("findings:", 1)[1]
    assert "cut: ok, 251 frames" in captured.err and "'Frames: 480' but 251 complete rows" in captured.err
    assert _main([*argv, "--strict"]) == 1
    result = json.loads((out / "summary.json").read_text())["results"][0]
    # (--strict imports with Refuse Truncated Files: the import itself refuses the file, with both counts)
    assert result["status"] == "failed" and result["reason"].startswith("--strict: the header says 'Frames: 480' "
                                                                         "but the file has 251 complete rows")
    assert "Refuse Truncated Files" in result["reason"]
    capsys.readouterr()
    # A whole clip has no import warnings (and the column says 0).
    assert _main(["bake", SAMPLE, "--target-offset", "0,0,0", "--frames", "1:5", "--output", tmp_path / "o2",
                  "--jobs", "0", "--strict"]) == 0
    assert json.loads((tmp_path / "o2" / "summary.json").read_text())["warnings"]["import"] == 0
    capsys.readouterr()


def test_no_litter_in_the_output_folder(tmp_path, capsys):
    """Every format, twice (the second run replaces the outputs): the folder holds the outputs and the summary only,
    no temporary or backup file (Blender's .blend1 of a placeholder)."""
    out = tmp_path / "out"
    argv = ["bake", SAMPLE, "--target-offset", "0,0,0", "--frames", "1:5", "--format", "bvh,blend,json",
            "--output", out, "--jobs", "0"]
    for _ in range(2):
        assert _main(argv) == 0
        names = sorted(p.name for p in out.iterdir())
        assert names == ["summary.json", "trial001_like_reach.blend", "trial001_like_reach.bvh",
                         "trial001_like_reach.json"], names
    capsys.readouterr()


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _running(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads the process table from /proc")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_stopping_the_batch_stops_its_workers_and_removes_its_temporary_files(sig, tmp_path):
    """The batch with --jobs 2, stopped after its first clip: its workers end too (at once with SIGTERM, within a
    few seconds when the batch was killed outright), the log folder in the temporary directory goes, and the
    output folder holds only complete outputs."""
    import signal
    import threading
    import time

    clips = tmp_path / "clips"
    clips.mkdir()
    for k in range(16):
        shutil.copyfile(SAMPLE, clips / f"take{k:02d}.bvh")
    tmp, out = tmp_path / "tmp", tmp_path / "out"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen(_script_command(CLI, ["bake", str(clips), "--chain", "THORAX", "--target-offset",
                                                  "0,0.05,0", "--output", str(out), "--jobs", "2"]),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    while not any("] take" in ln for ln in lines) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) == 2, (workers, lines)
    proc.send_signal(getattr(signal, sig))
    code = proc.wait(timeout=120)
    reader.join(timeout=10)
    if sig == "SIGTERM":
        assert code == 128 + signal.SIGTERM, lines
        assert any("stopped by signal 15" in ln for ln in lines), lines
        assert not any(_running(w) for w in workers)  # the batch waited for them
    else:
        deadline = time.monotonic() + 60
        while any(_running(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_running(w) for w in workers)
    left = [p.name for p in tmp.iterdir()]
    if sig == "SIGKILL":
        # (known, in issue 24's notes: about one run in eight under load, one worker of a batch killed outright
        # ends without removing its log, so the log folder stays; its other files and folders are gone)
        logs = [n for n in left if n.startswith("mocap_ik_batch_")]
        assert all(len(os.listdir(tmp / n)) <= 1 for n in logs), [(n, os.listdir(tmp / n)) for n in logs]
        left = [n for n in left if n not in logs]
    # No mocap_ik_batch_* log folder, no Blender session folder of a worker; the batch's own Blender session folder
    # may stay (a batch killed outright cannot remove it, and the 3.4 binary does not when a signal ends it). With
    # SIGKILL, as with its log above, a worker's may stay too (seen once under load on bpy 4.5: two folders left)
    sessions = 1 + (len(workers) if sig == "SIGKILL" else 0)
    assert len(left) <= sessions and all(n.startswith("blender_") for n in left), left
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith(".")], names  # no temporary file of an interrupted write
    assert len(names) < 32, "the batch finished before it was stopped: give it more clips"
    for name in names:
        if name.endswith(".json"):
            assert json.loads((out / name).read_text())["status"] == "ok"


def test_a_resumed_run_of_some_clips_keeps_the_others_in_the_summary(tmp_path, capsys):
    """--resume on one clip of a folder: summary.json still lists the folder's other clips (this run's counts
    apart); without --resume a run's summary is that run's."""
    for name in ("a", "b"):
        shutil.copyfile(SAMPLE, tmp_path / f"{name}.bvh")
    (tmp_path / "c.bvh").write_text(BAD)
    out = tmp_path / "out"
    base = ["--target-offset", "0,0,0", "--frames", "1:5", "--output", out, "--jobs", "0"]
    assert _main(["bake", tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "c.bvh", *base, "--resume"]) == 1
    os.utime(tmp_path / "a.bvh")  # a changed: bake it again, alone
    assert _main(["bake", tmp_path / "a.bvh", *base, "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert sorted((r["clip"], r["status"]) for r in summary["results"]) == [("a", "ok"), ("b", "ok"), ("c", "failed")]
    assert (summary["clips"], summary["ok"], summary["failed"]) == (3, 2, 1)
    assert summary["this_run"] == {"clips": 1, "ok": 1, "failed": 0, "skipped": 0}
    assert _main(["bake", tmp_path / "b.bvh", *base]) == 0
    assert [r["clip"] for r in json.loads((out / "summary.json").read_text())["results"]] == ["b"]
    capsys.readouterr()


def test_joint_positions_reach_the_import_and_the_json(tmp_path):
    """The batch import reads joint positions as the file shows (a displacement file: added to the OFFSET) unless
    --joint-positions says otherwise; each clip's JSON says how they were read, and the option is part of the recipe
    --resume compares."""
    from tools.make_samples import positions_clip

    clip = tmp_path / "displacement.bvh"
    clip.write_text(positions_clip("displacement"))
    out = tmp_path / "out"
    argv = ["bake", clip, "--target-offset", "0,0,0", "--output", out, "--jobs", "0", "--format", "json"]
    assert _main(argv) == 0
    assert json.loads((out / "displacement.json").read_text())["joint_positions"] == "ADD"
    assert _main([*argv, "--joint-positions", "REPLACE", "--resume"]) == 0
    result = json.loads((out / "displacement.json").read_text())
    assert result["status"] == "ok" and result["joint_positions"] == "REPLACE"


def test_workers_share_out_the_cores_to_numpy(tmp_path, monkeypatch):
    """--jobs N gives each worker's numpy BLAS cores / N threads (two workers, each with OpenBLAS's threads on both
    cores, ran --jobs 2 at 1.4x --jobs 1); a thread count the user set is kept."""
    import os
    import subprocess

    from addon import cli

    seen = []

    def popen(cmd, **kwargs):
        seen.append(kwargs["env"])
        raise OSError("no Blender here")

    monkeypatch.setattr(subprocess, "Popen", popen)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    clip = tmp_path / "a.bvh"
    clip.write_text((ROOT / "sample_bvh" / "trial001_like_reach.bvh").read_text())
    rc = _main(["bake", clip, "--target-offset", "0,0,0", "--output", tmp_path / "out", "--jobs", "2"])
    assert rc != 0 and seen
    assert seen[0]["OPENBLAS_NUM_THREADS"] == str(max(1, (os.cpu_count() or 1) // 2))
    assert seen[0]["OMP_NUM_THREADS"] == "3"
    # without --jobs: one worker per core (at most 8)
    assert cli.build_parser().parse_args(["bake", str(clip), "--output", "o"]).jobs == min(os.cpu_count() or 1, 8)
    seen.clear()
    assert _main(["bake", clip, "--target-offset", "0,0,0", "--output", tmp_path / "out2"]) != 0 and seen
    cores = os.cpu_count() or 1
    assert seen[0]["OPENBLAS_NUM_THREADS"] == str(max(1, cores // min(cores, 8)))


def test_sparse_keys_from_the_command_line(tmp_path):
    """--keys sparse --key-tolerance reach the bake: each clip's JSON counts the sparse keys and the hand's error."""
    out = tmp_path / "out"
    argv = ["bake", SAMPLE, "--target-offset", "0,-0.05,0", "--output", out, "--jobs", "0", "--format", "json"]
    assert _main([*argv, "--keys", "sparse", "--key-tolerance", "0.2"]) == 0
    report = json.loads((out / f"{SAMPLE.stem}.json").read_text())["report"]
    assert 0 < report["keys"] < report["every_frame_keys"] and report["sparse_max_hand_mm"] <= 0.2 * 1.02
    assert _main([*argv, "--key-tolerance", "-1"]) == 2


def test_a_worker_whose_batch_is_gone_cleans_up_after_its_clip(tmp_path):
    """A worker that finishes a clip after its batch was killed (nobody reads its output any more) ends normally,
    its Blender session folder removed: a SIGPIPE used to end it on the spot, leaving that folder (and its log)."""
    from addon import cli

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    options = cli._options(cli.build_parser().parse_args(
        ["bake", str(SAMPLE), "--target-offset", "0,0,0", "--frames", "1:5", "--output", str(tmp_path / "out")]))
    proc = subprocess.Popen(_script_command(CLI, ["worker"]), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(tmp)})
    proc.stdin.write(json.dumps(options) + "\n" + json.dumps({"clip": str(SAMPLE)}) + "\n")
    proc.stdin.close()
    for line in proc.stdout:  # the worker is at work on the clip (its import reported) ...
        if "Imported" in line:
            break
    proc.stdout.close()  # ... when the batch goes: its reports and its result line find no reader
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err[-2000:]
    assert not [p.name for p in tmp.iterdir() if p.name.startswith("blender_")], err[-2000:]
