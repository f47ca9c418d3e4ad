# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless batch command: bake many BVH clips with one command line.

    blender -b --factory-startup --python <add-on>/cli.py -- bake CLIPS... --output DIR [OPTIONS]
    blender --command mocap_ik bake CLIPS... --output DIR [OPTIONS]      (Blender 4.2+, add-on installed)
    python -c "import addon.cli, sys; sys.exit(addon.cli.main(['bake', ...]))"   (pip bpy)

Each clip is imported, gets a target (the original hand path moved by ``--target-offset``, or the
path in ``--target-path``), is baked, and is written to ``<output>/<clip>.bvh|.blend|.json``. With
``--jobs N`` (default: one per core, at most 8) the clips run in N Blender worker processes, one clip at
a time each, so a crash loses only the clip it happened on (that worker is replaced); ``--jobs 0`` runs
them in this process. At the end ``<output>/summary.json`` is written and a table printed on stdout; progress goes
to stderr, one line per finished clip. Exit status: 0 every clip worked (or was skipped by
``--resume``), 1 some failed (each named with its reason), 2 a usage error or an output folder that
cannot be written. With ``--allow-failed-clips`` (render farms) a clip that fails is a result, not a
failure of the run: the status is 0 unless the run itself could not work (no worker process could start).

This file is both a module of the add-on and a script: run with ``--python`` it loads the add-on
package it sits in (without touching ``sys.path``) and registers it unless it is already enabled.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["main", "register", "unregister", "build_parser"]

#: Prefix of the result lines a worker prints on stdout (Blender prints other things there too).
RESULT_MARK = "@@mocap_ik-result@@ "
#: Test hook: a worker exits abruptly (as in a crash) when it is given the clip of this name.
CRASH_ENV = "MOCAP_IK_TEST_CRASH_CLIP"
#: Blender's handle of the registered ``--command`` (the API gives no other way to unregister it).
_cli_handles: list = []
#: A worker's own log file (the batch tells it, so a worker whose batch was killed removes it and its folder).
WORKER_LOG_ENV = "MOCAP_IK_WORKER_LOG"
#: --jobs by default: one worker per core (the fastest on every machine measured), at most this many
MAX_DEFAULT_JOBS = 8
DEFAULT_JOBS = max(1, min(os.cpu_count() or 1, MAX_DEFAULT_JOBS))
#: the variables that set how many threads numpy's BLAS (OpenBLAS, MKL, OpenMP) runs in a worker
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: Seconds a worker gets to finish cleanly after SIGTERM before it is killed.
STOP_GRACE_S = 20.0


class _Stopped(BaseException):
    """A signal asked this process to stop (a BaseException, so no handler of a clip's problems catches it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _StopSignals:
    """SIGTERM and SIGINT raise :class:`_Stopped` while this is entered (main thread only; restored after).

    The signal is also remembered (``signum``): one that lands inside an operator becomes that operator's error
    (a failed clip), so the loops call :meth:`check` after each clip.
    """

    def __enter__(self) -> _StopSignals:
        self.saved = {}
        self.signum = 0
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self.saved[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, _frame) -> None:
        self.signum = signum
        raise _Stopped(signum)

    def check(self) -> None:
        """Raise :class:`_Stopped` when a signal came (also one an operator swallowed)."""
        if self.signum:
            raise _Stopped(self.signum)

    def __exit__(self, *_exc) -> None:
        for sig, handler in self.saved.items():
            # (None: the handler was not installed from Python, as the Blender binary's own; the default stands in)
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def _option_types() -> dict[str, tuple[str, object]]:
    """``{name: (rna type, enum items)}`` of the settings a batch may set."""
    import bpy

    props = bpy.types.Object.bl_rna.properties["mocap_ik"].fixed_type.properties
    out = {}
    for p in props:
        if p.identifier in ("rna_type", "name") or p.type in ('POINTER', 'COLLECTION') or p.is_hidden:
            continue
        if getattr(p, "is_array", False):
            continue
        out[p.identifier] = (p.type, tuple(i.identifier for i in p.enum_items) if p.type == 'ENUM' else ())
    return out


def _add_setting_flags(bake: argparse.ArgumentParser) -> None:
    """The solver's settings as flags, from their one table (:mod:`addon.settings`)."""
    from .settings import SOLVER_SETTINGS

    for setting in SOLVER_SETTINGS:
        if not setting.cli_flag:
            continue
        text = setting.help[0].lower() + setting.help[1:] + {"LENGTH": " (metres)", "ROTATION": " (radians)"}.get(
            setting.unit, "")
        if setting.kind is bool:
            bake.add_argument(setting.cli_flag, dest=setting.name, default=None,
                              action="store_false" if setting.default else "store_true",
                              help=("turn off: " if setting.default else "") + text)
        elif setting.kind is str:
            bake.add_argument(setting.cli_flag, dest=setting.name, choices=[i[0] for i in setting.items], help=text)
        else:
            bake.add_argument(setting.cli_flag, dest=setting.name, type=setting.kind, help=text)


def build_parser() -> argparse.ArgumentParser:
    """The ``bake`` command line (a hidden ``worker`` command serves the worker processes)."""
    parser = argparse.ArgumentParser(prog="mocap_ik", description="Mocap IK batch baking")
    sub = parser.add_subparsers(dest="command", required=True)
    bake = sub.add_parser("bake", help="import, retarget the hand, bake and write many clips",
                          description="Bake BVH clips headless. Lengths are metres, frames are scene frames "
                                      "(the first BVH frame is frame 1).")
    bake.add_argument("inputs", nargs="+", help="BVH files, folders (their *.bvh) or glob patterns")
    bake.add_argument("--chain", default="LEFT_ARM", help="chain to solve: LEFT_ARM (default), THORAX, ... (the "
                                                          "choices of the Chain setting)")
    target = bake.add_mutually_exclusive_group()
    target.add_argument("--target-offset", metavar="X,Y,Z",
                        help="target = the original hand path moved by this world offset (metres)")
    target.add_argument("--target-path", metavar="CSV",
                        help="target = world positions per frame from a CSV of frame,x,y,z[,qw,qx,qy,qz] "
                             "(metres); {clip} in the name is replaced by each clip's name")
    target.add_argument("--edits", metavar="JSON",
                        help="an edit list instead of one target: windows with blends, each pulling the hand to "
                             "its own target (the original hand moved by an offset, pinned on a frame, or a CSV "
                             "path); see the README")
    bake.add_argument("--frames", metavar="START:END", help="frames to bake (default: the whole clip)")
    _add_setting_flags(bake)
    bake.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                      help="any other setting of obj.mocap_ik by its property name (repeatable)")
    bake.add_argument("--output", required=True, metavar="DIR", help="folder for the outputs and summary.json")
    bake.add_argument("--format", default="bvh,json", help="outputs per clip: bvh, blend, json (comma separated)")
    bake.add_argument("--jobs", type=int, default=DEFAULT_JOBS,
                      help=f"Blender worker processes, each clip in one of them (0: in this process; default: "
                           f"this machine's cores, at most {MAX_DEFAULT_JOBS}: {DEFAULT_JOBS})")
    bake.add_argument("--clips-per-process", type=int, default=0, metavar="K",
                      help="start a fresh worker after K clips (default 0: never; 1: one Blender per clip)")
    bake.add_argument("--resume", action="store_true",
                      help="skip clips whose outputs all exist, are newer than the clip and were made with the same "
                           "options, target files and add-on (recorded in each clip's JSON: needs json in --format)")
    bake.add_argument("--shard", metavar="K/N",
                      help="bake only the K-th of N equal parts of the (sorted) input list (render farms)")
    bake.add_argument("--summary", metavar="FILE", help="where to write the summary (default <output>/summary.json)")
    bake.add_argument("--strict", action="store_true",
                      help="fail a clip whose file disagrees with its header (a 'Frames:' count other than the rows "
                           "that follow: a truncated file) instead of baking the rows there are, with a warning")
    bake.add_argument("--keys", choices=("every-frame", "sparse"), default=None,
                      help="which frames the bake keys (default every-frame; sparse: as few as keep the hand within "
                           "--key-tolerance of the every-frame bake's, every chain bone within 1 deg)")
    bake.add_argument("--key-tolerance", type=float, default=None, metavar="MM",
                      help="sparse keys: the hand within this of the every-frame bake's hand, mm per 1.7 m of body "
                           "(default 0.5)")
    bake.add_argument("--joint-positions", default="AUTO", choices=("AUTO", "REPLACE", "ADD", "IGNORE"),
                      help="how the import reads the joints' position channels (default AUTO: as the file's values "
                           "show; REPLACE: the joint's translation, ADD: a displacement from its OFFSET, IGNORE: the "
                           "joints below the root stay at their OFFSET)")
    bake.add_argument("--allow-failed-clips", action="store_true",
                      help="exit 0 although some clips failed (each is still named with its reason in the table "
                           "and the summary); only a run that cannot work exits non-zero (render farms)")
    merge = sub.add_parser("merge", help="merge the summaries of several batch runs into <output>/summary.json",
                           description="Merge summary files (e.g. one per render-farm task) into one summary.json "
                                       "and print the table; exit 1 when any clip failed.")
    merge.add_argument("output", help="the batch output folder")
    merge.add_argument("summaries", nargs="*", help="summary files (default: <output>/summaries/*.json)")
    merge.add_argument("--allow-failed-clips", action="store_true",
                       help="exit 0 although some clips failed (they are still counted and named)")
    sub.add_parser("worker", help=argparse.SUPPRESS)
    return parser


def _convert_setting(name: str, text: str, types: dict) -> object:
    from .core.batch import UsageError

    if name not in types:
        raise UsageError(f"--set: unknown setting {name!r}; settings: {', '.join(sorted(types))}")
    kind, items = types[name]
    try:
        if kind == 'BOOLEAN':
            low = text.strip().lower()
            if low not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                raise ValueError(text)
            return low in ("1", "true", "yes", "on")
        if kind == 'INT':
            return int(text)
        if kind == 'FLOAT':
            return float(text)
        if kind == 'ENUM':
            if text.upper() not in items:
                raise ValueError(text)
            return text.upper()
    except ValueError:
        hint = f" (one of {', '.join(items)})" if items else ""
        what = "--chain" if name == "chain" else f"--set {name}"
        raise UsageError(f"{what}: {text!r} is not a valid {kind.lower()}{hint}") from None
    return text


def _options(args: argparse.Namespace) -> dict:
    """The per-clip options (JSON-serialisable, sent to the workers) from parsed arguments."""
    from .core.batch import UsageError, parse_edits, parse_formats, parse_frames, parse_vector
    from .settings import SETTINGS, SOLVER_SETTINGS, check

    if args.target_offset is None and args.target_path is None and args.edits is None:
        raise UsageError("give the target: --target-offset X,Y,Z, --target-path CSV or --edits JSON")
    edits = None
    if args.edits is not None:
        if args.frames:
            raise UsageError("--frames is not used with --edits: the edits' windows say which frames are baked")
        path = Path(args.edits)
        try:
            text = path.read_text(encoding="utf-8-sig")
        except OSError as err:
            raise UsageError(f"--edits: cannot read {args.edits}: {err.strerror or err}") from None
        edits = parse_edits(text, source=path.name, base=path.absolute().parent)
    if args.resume and "json" not in {p.strip().lower() for p in args.format.split(",")}:
        raise UsageError("--resume needs json in --format: each clip's JSON records what made its outputs")
    if args.jobs < 0:
        raise UsageError("--jobs must be 0 (this process) or more")
    if args.clips_per_process < 0:
        raise UsageError("--clips-per-process must be 0 or more")
    types = _option_types()
    chain = _convert_setting("chain", args.chain, types) if "chain" in types else args.chain
    settings: dict = {}
    for text in args.set:
        if "=" not in text:
            raise UsageError(f"--set: expected NAME=VALUE, got {text!r}")
        name, value = (s.strip() for s in text.split("=", 1))
        settings[name] = _convert_setting(name, value, types)
        why = check(SETTINGS[name], settings[name]) if name in SETTINGS else None
        if why is not None:
            raise UsageError(f"--set {name}: {why}")
    for setting in SOLVER_SETTINGS:
        value = getattr(args, setting.name, None)
        if value is not None:
            why = check(setting, value)
            if why is not None:
                raise UsageError(f"{setting.cli_flag} {why}")
            settings[setting.name] = value
    if args.keys is not None:
        settings["key_mode"] = "SPARSE" if args.keys == "sparse" else "EVERY_FRAME"
    if args.key_tolerance is not None:
        if not args.key_tolerance > 0:
            raise UsageError(f"--key-tolerance must be > 0, got {args.key_tolerance}")
        settings["key_tolerance"] = args.key_tolerance
    target_path = None
    if args.target_path is not None:
        target_path = str(Path(args.target_path).absolute())
        if "{clip}" not in args.target_path and not Path(target_path).is_file():
            raise UsageError(f"--target-path: {args.target_path} is not a file")
    return {
        "chain": chain,
        "settings": settings,
        "target_offset": parse_vector(args.target_offset) if args.target_offset is not None else None,
        "target_path": target_path,
        "edits": edits,
        "frames": list(parse_frames(args.frames)) if args.frames else None,
        "output": str(Path(args.output).absolute()),
        "formats": list(parse_formats(args.format)),
        "strict": bool(args.strict),
        "joint_positions": args.joint_positions,
    }


def _ensure_registered() -> None:
    """Register this add-on package unless a Mocap IK is already registered (enabled add-on, tests)."""
    import importlib

    import bpy

    if hasattr(bpy.types, "MOCAP_IK_OT_bake") and hasattr(bpy.types.Object, "mocap_ik"):
        return
    importlib.import_module(__package__).register()


def _worker_command() -> list[str]:
    """How to start one worker: the same Blender (binary or pip bpy) running this file."""
    import bpy

    script = str(Path(__file__).resolve())
    if bpy.app.binary_path:  # a Blender binary (sys.executable is its Python, not Blender)
        return [bpy.app.binary_path, "--background", "--factory-startup", "--python", script, "--", "worker"]
    return [sys.executable, script, "worker"]  # the pip bpy module


class _Worker:
    """One Blender worker process, fed one clip at a time over stdin; results come back on stdout."""

    def __init__(self, config: dict, log_dir: str, jobs: int = 1) -> None:
        self.log = tempfile.NamedTemporaryFile("w+", prefix="worker-", suffix=".log", dir=log_dir, delete=False)
        env = {**os.environ, WORKER_LOG_ENV: self.log.name}
        # the cores shared out between the workers: each numpy's BLAS runs that many threads (unless the user set
        # it), so that N workers do not run N x cores threads (on two cores two workers, each with OpenBLAS's two
        # threads, made --jobs 2 1.4x --jobs 1; one thread each, 1.8x)
        threads = str(max(1, (os.cpu_count() or 1) // max(1, jobs)))
        for name in BLAS_THREADS:
            env.setdefault(name, threads)
        try:
            self.proc = subprocess.Popen(_worker_command(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=self.log, text=True, bufsize=1, env=env)
        except BaseException:
            self.log.close()
            os.unlink(self.log.name)
            raise
        self.clips = 0
        self._send(config)

    def _send(self, message: dict) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(message) + "\n")
        self.proc.stdin.flush()

    def _log_tail(self) -> str:
        self.log.flush()
        try:
            text = Path(self.log.name).read_text(errors="replace")
        except OSError:
            return ""
        lines = [ln for ln in text.splitlines() if ln.strip()]
        return " | ".join(lines[-3:])

    def run(self, clip: Path) -> dict:
        self.clips += 1
        try:
            self._send({"clip": str(clip)})
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                if line.startswith(RESULT_MARK):
                    return json.loads(line[len(RESULT_MARK):])
        except (BrokenPipeError, OSError, ValueError):
            pass
        code = self.proc.wait()
        tail = self._log_tail()
        return _failed(clip, f"the Blender worker process died on this clip (exit status {code})"
                       + (f": {tail}" if tail else ""))

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        """Ask the worker to stop now (SIGTERM: it ends its clip's writes cleanly, its outputs stay atomic)."""
        if self.alive:
            try:
                self.proc.terminate()
            except OSError:
                pass

    def close(self) -> None:
        try:
            if self.proc.stdin:
                self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        try:
            os.unlink(self.log.name)
        except OSError:
            pass


def _failed(clip: Path, reason: str) -> dict:
    from .core.batch import clip_name

    return {"clip": clip_name(clip), "input": str(Path(clip).absolute()), "status": "failed", "reason": reason,
            "report": None, "timing": {}, "outputs": {}}


def _size(clip: Path) -> int:
    try:
        return os.stat(clip).st_size
    except OSError:
        return 0


def _run_workers(clips: list[Path], options: dict, jobs: int, per_process: int, done) -> None:
    """Bake ``clips`` in ``jobs`` worker processes; ``done(result)`` is called as each clip finishes."""
    todo: queue.Queue = queue.Queue()
    # the largest files first (the longest clips, most of the work): the workers then finish about together, where a
    # long clip taken last leaves the other workers idle (the results are put back in the input's order)
    for clip in sorted(clips, key=_size, reverse=True) if jobs > 1 else clips:
        todo.put(clip)
    stopping = threading.Event()
    live: set[_Worker] = set()
    lock = threading.Lock()
    with tempfile.TemporaryDirectory(prefix="mocap_ik_batch_") as log_dir:

        def slot() -> None:
            worker: _Worker | None = None
            try:
                while not stopping.is_set():
                    try:
                        clip = todo.get_nowait()
                    except queue.Empty:
                        return
                    if worker is None or not worker.alive or (per_process and worker.clips >= per_process):
                        if worker is not None:
                            worker.close()
                            with lock:
                                live.discard(worker)
                            worker = None
                        try:
                            with lock:
                                if stopping.is_set():
                                    return
                                worker = _Worker(options, log_dir, jobs)
                                live.add(worker)
                        except OSError as err:
                            # Not the clip's fault: the run itself cannot work (it fails even with
                            # --allow-failed-clips).
                            done({**_failed(clip, f"cannot start a Blender worker process: {err}"), "fatal": True})
                            continue
                    result = worker.run(clip)
                    if not stopping.is_set():  # a worker stopped with the batch is no result
                        done(result)
            finally:
                if worker is not None:
                    worker.close()

        threads = [threading.Thread(target=slot, daemon=True) for _ in range(min(jobs, len(clips)))]
        try:
            for th in threads:
                th.start()
            for th in threads:
                th.join()
        except BaseException:  # stopped (a signal) or a bug here: stop the workers before the logs go
            stopping.set()
            with lock:
                workers = list(live)
            for w in workers:
                w.stop()
            deadline = time.monotonic() + STOP_GRACE_S
            for w in workers:
                try:
                    w.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    w.proc.kill()
                    w.proc.wait()
            for th in threads:
                th.join(timeout=5.0)
            raise


def _watch_parent(parent: int) -> None:
    """In a worker: when the batch that started it is gone (killed), stop as if it had sent SIGTERM."""
    while os.getppid() == parent:
        time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGTERM)


def _worker_main() -> int:
    """Worker loop: the first stdin line is the options, then one clip per line, one result line each.

    SIGTERM or SIGINT (the batch stopping it, or the batch found gone) ends the worker at once: a clip's writes
    finish or are undone (every output is written to a temporary name and renamed), no result is sent; a worker
    whose batch was killed also removes its log file and, when it is the last, the batch's log folder.
    """
    from .batch import bake_clip

    parent = os.getppid()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    if hasattr(signal, "SIGPIPE"):
        # a result written to a batch killed meanwhile raises BrokenPipeError here (below: the batch is gone, clean
        # up) instead of SIGPIPE ending the worker on the spot with its log and Blender session folder left behind
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    ended = False  # the input ended (the run is over, or the batch was killed) or the worker was stopped
    with _StopSignals() as signals:
        try:
            line = sys.stdin.readline()
            if not line:
                ended = True
                return 0
            options = json.loads(line)
            crash_on = os.environ.get(CRASH_ENV, "")
            for line in sys.stdin:
                if not line.strip():
                    continue
                clip = Path(json.loads(line)["clip"])
                if crash_on and clip.name.startswith(crash_on):
                    sys.stdout.flush()
                    os._exit(134)  # as abrupt as a segfault: no result line, no cleanup
                result = bake_clip(clip, options)
                signals.check()  # stopped inside an operator: no result for this clip
                try:
                    sys.stdout.write(RESULT_MARK + json.dumps(result) + "\n")
                    sys.stdout.flush()
                except BrokenPipeError:  # the batch is gone (killed): nobody reads the result
                    ended = True
                    return 0
            ended = True
            return 0
        except _Stopped as stop:
            ended = True
            return 128 + stop.signum
        finally:
            # (a SIGTERM now, as the parent watcher sends once the killed batch's exit shows, would cut the removal
            # short: the worker is ending anyway)
            if threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGTERM, signal.SIGINT):
                    signal.signal(sig, signal.SIG_IGN)
            log = os.environ.get(WORKER_LOG_ENV)
            # the run over, the worker stopped, or the batch gone (killed: the worker may see its input end before
            # the batch's exit shows in getppid): the worker removes its log itself (a batch still there then finds
            # nothing to remove); a worker that fails otherwise leaves it for the batch to read
            if log and (ended or os.getppid() != parent):
                for remove in (os.unlink, lambda p: os.rmdir(os.path.dirname(p))):
                    try:
                        remove(log)
                    except OSError:
                        pass


def _progress(result: dict, n: int, total: int) -> None:
    from .core.reports import finding_clauses

    rep = result.get("report") or {}
    # The import's and the export's warnings in full (the solve's findings are in short in the clauses).
    others = [w for w in result.get("warnings") or () if w.startswith(("import: ", "export: "))]
    if result["status"] == "ok":
        what = "; ".join([f"ok, {rep.get('frames')} frames, {rep.get('converged')} converged, max "
                          f"{rep.get('max_position_error_mm', float('nan')):.4f} mm, "
                          f"{(result.get('timing') or {}).get('total_s', 0.0):.2f} s", *finding_clauses(rep),
                          *others])
    elif result["status"] == "skipped":
        what = "skipped (outputs are up to date)"
    else:
        what = f"FAILED: {result.get('reason')}"
    print(f"[{n}/{total}] {result['clip']}: {what}", file=sys.stderr, flush=True)


def _bake_command(args: argparse.Namespace, argv: list[str]) -> int:
    """``bake``: SIGTERM or SIGINT stop it, and its worker processes, cleanly (status 128 + the signal)."""
    done_clips: list[dict] = []
    with _StopSignals() as signals:
        try:
            return _bake(args, argv, done_clips, signals)
        except _Stopped as stop:
            finished = sum(1 for r in done_clips if r["status"] != "skipped")
            print(f"mocap_ik bake: stopped by signal {stop.signum} after {finished} clips (their outputs are "
                  f"complete; the clip being baked left none); run again with --resume to go on",
                  file=sys.stderr, flush=True)
            return 128 + stop.signum


def _bake(args: argparse.Namespace, argv: list[str], results: list[dict], signals: _StopSignals) -> int:
    import bpy

    from .batch import addon_identity
    from .core import batch as core_batch

    t0 = time.perf_counter()
    options = _options(args)
    clips = core_batch.expand_inputs(args.inputs)
    if args.shard:
        from .core.batch import parse_shard, shard

        clips = shard(clips, *parse_shard(args.shard))
    out = Path(options["output"])
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        from .core.batch import UsageError

        raise UsageError(f"--output: cannot make the folder {out}: {err.strerror or err}") from err
    _check_writable(out, "--output")
    lock = threading.Lock()
    total = len(clips)

    def done(result: dict) -> None:
        with lock:
            results.append(result)
            _progress(result, len(results), total)

    todo = []
    addon = addon_identity() if args.resume else None
    for clip in clips:
        paths = core_batch.output_paths(out, clip, tuple(options["formats"]))
        if args.resume and core_batch.is_up_to_date(clip, paths):
            previous = _previous_result(paths.get("json"))
            stored, current = previous.get("recipe"), core_batch.bake_recipe(clip, options, addon)
            if stored == current:
                done({**previous, "clip": previous.get("clip") or clip.stem, "input": str(clip.absolute()),
                      "status": "skipped", "reason": "", "outputs": {f: str(p) for f, p in paths.items()}})
                continue
            why = (f"its outputs were made with a different {', '.join(core_batch.recipe_changes(stored, current))}"
                   if isinstance(stored, dict) else "its JSON does not record what made its outputs")
            print(f"{core_batch.clip_name(clip)}: re-baking, {why}", file=sys.stderr, flush=True)
        todo.append(clip)
    if args.jobs == 0:
        from .batch import bake_clip

        for clip in todo:
            result = bake_clip(clip, options)
            signals.check()  # stopped inside an operator: that clip is no result
            done(result)
    else:
        _run_workers(todo, options, args.jobs, args.clips_per_process, done)
    order = {str(c.absolute()): k for k, c in enumerate(clips)}
    results.sort(key=lambda r: order.get(r["input"], len(order)))
    wall = time.perf_counter() - t0
    summary_path = Path(args.summary).absolute() if args.summary else out / "summary.json"
    # --resume goes on with the folder's work: the summary keeps the clips of earlier runs this one did not list.
    earlier = _previous_result(summary_path).get("results") if args.resume else None
    ran = {r["input"] for r in results}
    kept = [r for r in earlier or () if isinstance(r, dict) and r.get("input") not in ran and "status" in r]
    listed = kept + results
    summary = {
        "command": list(argv),
        "blender": bpy.app.version_string,
        "jobs": args.jobs,
        "clips": len(listed),
        **core_batch.count_statuses(listed),
        "failed_clips": core_batch.failed_clips(listed),
        "warnings": core_batch.count_warnings(listed),
        "this_run": {"clips": len(results), **core_batch.count_statuses(results)},
        "wall_seconds": round(wall, 3),
        "clips_per_minute": round(60.0 * len(results) / wall, 2) if wall > 0 else None,
        "options": options,
        "results": listed,
    }
    _write_summary(summary_path, summary)
    _print_end(results, f"in {wall:.1f} s; summary: {summary_path}")
    return _exit_status(results, args.allow_failed_clips)


def _print_end(results: list[dict], tail: str) -> None:
    """The table, the findings, the failed clips (last, so they are the last thing a log shows) and the counts."""
    from .core.batch import count_statuses, format_failures, format_findings, format_table

    print(format_table(results))
    for block in (format_findings(results), format_failures(results)):
        if block:
            print(block)
    counts = count_statuses(results)
    failed = f"{counts['failed']} FAILED" if counts["failed"] else "0 failed"
    print(f"{counts['ok']} ok, {failed}, {counts['skipped']} skipped {tail}")
    sys.stdout.flush()


def _exit_status(results: list[dict], allow_failed: bool) -> int:
    """1 when a clip failed (with ``allow_failed`` only when the run itself could not work), else 0."""
    if any(r.get("fatal") for r in results):
        return 1
    return 0 if allow_failed or not any(r["status"] == "failed" for r in results) else 1


def _check_writable(folder: Path, what: str) -> None:
    """Refuse the run when ``folder`` cannot take a new file (a read-only share, no permission, a full disk)."""
    from .core.batch import UsageError

    try:
        fd, probe = tempfile.mkstemp(prefix=".mocap_ik-write-check-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise UsageError(f"{what}: cannot write in {folder}: {err.strerror or err}") from err


def _write_summary(path: Path, summary: dict) -> None:
    from .blender.export import write_text_atomic
    from .core.batch import UsageError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--summary: cannot make the folder {path.parent}: {err.strerror or err}") from err
    try:
        write_text_atomic(path, json.dumps(summary, indent=2) + "\n")
    except OSError as err:
        raise UsageError(f"--summary: cannot write {path}: {err.strerror or err}") from err


def _merge_command(args: argparse.Namespace) -> int:
    """``merge OUTPUT [SUMMARIES...]``: one summary.json and table from several runs' summaries."""
    from .core.batch import UsageError, merge_summaries

    out = Path(args.output).absolute()
    files = [Path(p) for p in args.summaries] or sorted((out / "summaries").glob("*.json"))
    if not files:
        raise UsageError(f"no summaries to merge in {out / 'summaries'}")
    parts = []
    for f in files:
        try:
            parts.append(json.loads(f.read_text()))
        except (OSError, ValueError) as err:
            raise UsageError(f"cannot read the summary {f}: {err}") from err
    summary = merge_summaries(parts)
    _write_summary(out / "summary.json", summary)
    _print_end(summary["results"], f"in {len(files)} summaries; summary: {out / 'summary.json'}")
    return _exit_status(summary["results"], args.allow_failed_clips)


def _previous_result(path: Path | None) -> dict:
    if path is None:
        return {}
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def main(argv: list[str] | None = None) -> int:
    """Run the batch command line ``argv`` (default: the arguments after ``--``); returns the exit status."""
    from .core.batch import UsageError

    argv = _script_args(sys.argv) if argv is None else list(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0) if isinstance(exc.code, int) else 2
    try:
        if args.command == "merge":  # needs no Blender data
            return _merge_command(args)
        _ensure_registered()
        if args.command == "worker":
            return _worker_main()
        return _bake_command(args, argv)
    except UsageError as err:
        print(f"mocap_ik bake: error: {err}", file=sys.stderr, flush=True)
        return 2


def _script_args(argv: list[str]) -> list[str]:
    """The arguments meant for us: after ``--`` in a Blender command line, else after the script name."""
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    return argv[1:]


def _command(argv: list[str]) -> int:
    """``blender --command mocap_ik ARGS`` (Blender 4.2+)."""
    return main(list(argv))


def register() -> None:
    """Register ``blender --command mocap_ik`` where Blender has extension commands (4.2+)."""
    import bpy

    if hasattr(bpy.utils, "register_cli_command") and not _cli_handles:
        _cli_handles.append(bpy.utils.register_cli_command("mocap_ik", _command))


def unregister() -> None:
    """Remove the command again."""
    import bpy

    while _cli_handles:
        bpy.utils.unregister_cli_command(_cli_handles.pop())


def _run_as_script() -> None:
    """``--python cli.py``: load the add-on package this file belongs to, run, exit with the status."""
    import importlib
    import importlib.util

    here = Path(__file__).resolve().parent
    name = "mocap_ik_cli_" + "".join(c if c.isalnum() else "_" for c in here.name)
    spec = importlib.util.spec_from_file_location(name, here / "__init__.py", submodule_search_locations=[str(here)])
    package = importlib.util.module_from_spec(spec)
    sys.modules[name] = package
    spec.loader.exec_module(package)
    try:
        code = importlib.import_module(f"{name}.cli").main()
    except BaseException:
        # A bug: show it and exit 1 (Blender would print it and exit 0, as if everything had worked).
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        _remove_session_tempdir()
        os._exit(1)
        raise
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except OSError:  # (a worker whose batch was killed: nobody reads its output)
            pass
    _remove_session_tempdir()
    os._exit(code)  # Blender swallows SystemExit from --python scripts on some versions


def _remove_session_tempdir() -> None:
    """Remove Blender's session temporary folder (``blender_XXXXXX``), which ``os._exit`` would leave behind."""
    import shutil

    try:
        import bpy

        folder = bpy.app.tempdir
    except (ImportError, AttributeError):
        return
    if folder and Path(folder).name.startswith("blender_"):
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    _run_as_script()
