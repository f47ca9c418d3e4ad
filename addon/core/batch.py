# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch command's pure parts (stdlib + numpy): argument values, inputs, target CSVs, resume, summary table.

Nothing here touches Blender; ``addon/cli.py`` parses the command line with these helpers and
``addon/batch.py`` drives the operators for one clip.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import io
import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import MocapIKError

__all__ = ["FORMATS", "UsageError", "parse_edits", "parse_vector", "parse_frames", "parse_formats", "expand_inputs",
           "clip_name", "output_paths", "is_up_to_date", "TargetPath", "parse_target_csv", "format_table",
           "format_findings", "format_failures", "failed_clips", "clip_warnings", "count_warnings",
           "bake_recipe", "recipe_changes",
           "count_statuses", "parse_shard", "shard", "merge_summaries"]

#: Output formats of the batch command, in the order they are written.
FORMATS = ("bvh", "blend", "json")


class UsageError(MocapIKError):
    """A command-line mistake: the batch command exits with status 2 and this message."""


def parse_vector(text: str, *, what: str = "--target-offset") -> tuple[float, float, float]:
    """``"X,Y,Z"`` (metres) as three finite floats."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"{what}: expected three numbers X,Y,Z (metres), got {text!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)):
        raise UsageError(f"{what}: expected three finite numbers X,Y,Z (metres), got {text!r}")
    return values  # type: ignore[return-value]


def parse_frames(text: str) -> tuple[int | None, int | None]:
    """``"START:END"`` (scene frames, inclusive; either side may be empty) as ``(start, end)``."""
    if ":" not in str(text):
        raise UsageError(f"--frames: expected START:END (for example 1:240, or 100: to the end), got {text!r}")
    a, b = (p.strip() for p in str(text).split(":", 1))
    try:
        start = int(a) if a else None
        end = int(b) if b else None
    except ValueError:
        raise UsageError(f"--frames: START and END must be whole frame numbers, got {text!r}") from None
    if start is not None and end is not None and end < start:
        raise UsageError(f"--frames: the end {end} is before the start {start}")
    return start, end


def parse_formats(text: str) -> tuple[str, ...]:
    """``"bvh,json"`` as a tuple in :data:`FORMATS` order; unknown names are a usage error."""
    names = {p.strip().lower() for p in str(text).split(",") if p.strip()}
    unknown = sorted(names - set(FORMATS))
    if unknown or not names:
        raise UsageError(f"--format: choose from {','.join(FORMATS)} (comma separated), got {text!r}")
    return tuple(f for f in FORMATS if f in names)


def expand_inputs(patterns: list[str]) -> list[Path]:
    """Input clips from files, folders (their ``*.bvh``) and glob patterns, each once, in the given order.

    Raises:
        UsageError: a pattern matches nothing, or two clips would write the same output names.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    for pattern in patterns:
        path = Path(pattern)
        if path.is_dir():
            hits = sorted(p for p in path.iterdir() if p.suffix.lower() == ".bvh" and p.is_file())
        elif glob.has_magic(pattern):
            hits = sorted(Path(p) for p in glob.glob(pattern, recursive=True) if Path(p).is_file())
        else:
            hits = [path]  # a plain name: kept even if missing, so it fails as a clip with its reason
        if not hits:
            raise UsageError(f"no BVH files match {pattern!r}")
        for hit in hits:
            key = hit.absolute()
            if key not in seen:
                seen.add(key)
                out.append(hit)
    names: dict[str, Path] = {}
    for p in out:
        name = clip_name(p)
        if name in names:
            raise UsageError(f"two inputs would write the same outputs {name!r}: {names[name]} and {p}")
        names[name] = p
    return out


def clip_name(path: Path) -> str:
    """Output base name of a clip: its file name without ``.bvh``."""
    name = Path(path).name
    return name[:-4] if name.lower().endswith(".bvh") else name


def output_paths(output: Path, path: Path, formats: tuple[str, ...]) -> dict[str, Path]:
    """``{format: <output>/<clip name>.<format>}``."""
    return {f: Path(output) / f"{clip_name(path)}.{f}" for f in formats}


def is_up_to_date(path: Path, outputs: dict[str, Path]) -> bool:
    """True when every output exists and is newer than the input (``--resume`` skips the clip)."""
    try:
        source = os.stat(path).st_mtime_ns
        return all(os.stat(p).st_mtime_ns > source for p in outputs.values())
    except OSError:
        return False


#: Options of a run that change what a clip's outputs hold (not where they go or in which formats).
RECIPE_OPTIONS = ("chain", "settings", "target_offset", "target_path", "edits", "frames", "strict", "joint_positions")


def _file_digest(path: Path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def bake_recipe(clip: Path, options: dict, addon: dict) -> dict:
    """What a clip's outputs are made from, as stored in its JSON (``--resume`` re-bakes when it differs).

    Args:
        clip: the BVH file.
        options: the run's per-clip options (``cli._options``); the keys in :data:`RECIPE_OPTIONS` count.
        addon: the add-on that bakes (``{"version": ..., "source": ...}``).

    Returns:
        ``{option: value, ..., "files": {path: sha256 or None}, "addon": addon}`` in its JSON form: the target
        CSVs this clip reads (``{clip}`` replaced) are named with a digest of their content, so an edited CSV
        counts as a change.
    """
    recipe = {k: options.get(k) for k in RECIPE_OPTIONS}
    templates = [options.get("target_path")] + [e.get("path") for e in options.get("edits") or ()]
    files = {}
    for template in templates:
        if template:
            path = str(template).replace("{clip}", clip_name(clip))
            files[path] = _file_digest(Path(path))
    recipe["files"] = files
    recipe["addon"] = addon
    return json.loads(json.dumps(recipe))


def recipe_changes(stored: dict, current: dict) -> list[str]:
    """The names of what differs between a clip's stored recipe and the current one."""
    keys = list(current) + [k for k in stored if k not in current]
    return [("add-on" if k == "addon" else "target file" if k == "files" else k)
            for k in keys if stored.get(k) != current.get(k)]


class TargetPath(NamedTuple):
    """A target path read from CSV.

    Attributes:
        frames: ``(N,)`` scene frames, increasing.
        positions: ``(N, 3)`` world positions (metres, scene units).
        quaternions: ``(N, 4)`` world rotations wxyz (normalised), or None without those columns.
    """

    frames: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray | None


def parse_target_csv(text: str, *, source: str = "target CSV") -> TargetPath:
    """Read ``frame,x,y,z[,qw,qx,qy,qz]`` rows (a header row and ``#`` comments are allowed).

    Raises:
        MocapIKError: wrong column count, non-numeric or non-finite values, repeated or unsorted frames.
    """
    rows: list[list[float]] = []
    width = 0
    for n, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if not rows and not width:
                continue  # a header row
            raise MocapIKError(f"{source}: line {n}: expected numbers, got {row!r}") from None
        if len(values) not in (4, 8):
            raise MocapIKError(f"{source}: line {n}: expected 4 columns (frame,x,y,z) or 8 (..., qw,qx,qy,qz), "
                               f"got {len(values)}")
        if width and len(values) != width:
            raise MocapIKError(f"{source}: line {n}: {len(values)} columns, the rows before have {width}")
        if not all(np.isfinite(values)):
            raise MocapIKError(f"{source}: line {n}: expected finite numbers, got {row!r}")
        width = len(values)
        rows.append(values)
    if not rows:
        raise MocapIKError(f"{source}: no rows of frame,x,y,z")
    data = np.array(rows, dtype=np.float64)
    frames = data[:, 0]
    if (np.diff(frames) <= 0).any():
        raise MocapIKError(f"{source}: frames must increase from row to row")
    quats = None
    if width == 8:
        quats = data[:, 4:8]
        norm = np.linalg.norm(quats, axis=1)
        if (norm < 1e-9).any():
            raise MocapIKError(f"{source}: a quaternion of zero length (row {int(np.argmin(norm)) + 1})")
        quats = quats / norm[:, None]
    return TargetPath(frames, data[:, 1:4], quats)


#: Keys of one edit in an ``--edits`` file; exactly one of TARGET_KINDS says where its target is.
EDIT_KEYS = {"name", "frame_start", "frame_end", "blend_in", "blend_out", "use_orientation", "influence",
             "offset", "pin", "path"}
TARGET_KINDS = ("offset", "pin", "path")
#: Blend frames of an edit that does not give them (as Add Edit: less in a short window).
DEFAULT_BLEND = 10


def parse_edits(text: str, *, source: str = "edits JSON", base: Path | None = None) -> list[dict]:
    """Read an edit list: a JSON array of objects, each a window and where its target is.

    Each edit: ``frame_start``, ``frame_end`` (scene frames, integers), optional ``blend_in``, ``blend_out``
    (frames; default 10, less in a short window), ``use_orientation`` (default: the ``--orientation``
    setting), ``influence`` (0-1, default 1), ``name``; and exactly one target: ``"offset": [x, y, z]`` (the
    clip's hand path over the window moved by this world offset, metres), ``"pin": frame`` (the hand held
    where it is on that frame; ``true``: on ``frame_start``) or ``"path": "file.csv"`` (a ``--target-path``
    CSV, ``{clip}`` replaced by each clip's name; relative to ``base``, the JSON file's folder).

    Returns:
        The edits as plain dicts with every key set (JSON-serialisable, paths absolute).

    Raises:
        UsageError: not JSON, not a non-empty list of objects, an unknown key, a missing or bad value, a
            window whose blends do not fit, none or several targets (each message names the edit).
    """
    try:
        data = json.loads(text)
    except ValueError as err:
        raise UsageError(f"{source}: not valid JSON: {err}") from None
    if not isinstance(data, list) or not data:
        raise UsageError(f"{source}: expected a JSON list of edits, got {type(data).__name__}")
    out = []
    for i, edit in enumerate(data, start=1):
        label = f"{source}: edit {i}"
        if not isinstance(edit, dict):
            raise UsageError(f"{label}: expected an object, got {type(edit).__name__}")
        unknown = sorted(set(edit) - EDIT_KEYS)
        if unknown:
            raise UsageError(f"{label}: unknown key {unknown[0]!r} (known: {', '.join(sorted(EDIT_KEYS))})")

        def integer(key: str, default: int | None = None, edit: dict = edit, label: str = label) -> int:
            value = edit.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
                raise UsageError(f"{label}: {key!r} must be a whole number of frames, got {value!r}")
            return int(value)

        start, end = integer("frame_start"), integer("frame_end")
        if end < start:
            raise UsageError(f"{label}: frame_end {end} is before frame_start {start}")
        room = (end - start) // 2
        blend_in = integer("blend_in", min(DEFAULT_BLEND, room))
        blend_out = integer("blend_out", min(DEFAULT_BLEND, room))
        if blend_in < 0 or blend_out < 0 or blend_in + blend_out > end - start:
            raise UsageError(f"{label}: blends {blend_in} + {blend_out} frames do not fit the window {start}-{end}")
        influence = edit.get("influence", 1.0)
        if isinstance(influence, bool) or not isinstance(influence, (int, float)) or not 0.0 <= influence <= 1.0:
            raise UsageError(f"{label}: 'influence' must be a number from 0 to 1, got {influence!r}")
        orient = edit.get("use_orientation")
        if orient is not None and not isinstance(orient, bool):
            raise UsageError(f"{label}: 'use_orientation' must be true or false, got {orient!r}")
        kinds = [k for k in TARGET_KINDS if k in edit]
        if len(kinds) != 1:
            raise UsageError(f"{label}: give exactly one target: 'offset': [x, y, z], 'pin': frame or "
                             f"'path': 'file.csv'" + (f" (got {', '.join(kinds)})" if kinds else ""))
        kind, value = kinds[0], edit[kinds[0]]
        if kind == "offset":
            if (not isinstance(value, list) or len(value) != 3
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
                    or not np.isfinite(value).all()):
                raise UsageError(f"{label}: 'offset' must be three finite numbers [x, y, z], got {value!r}")
            value = [float(v) for v in value]
        elif kind == "pin":
            value = start if value is True else integer("pin")
        else:
            if not isinstance(value, str) or not value.strip():
                raise UsageError(f"{label}: 'path' must be a file name, got {value!r}")
            path = Path(value)
            value = str(path if path.is_absolute() else (base or Path.cwd()) / path)
            if "{clip}" not in value and not Path(value).is_file():
                raise UsageError(f"{label}: 'path' {value} is not a file")
        name = edit.get("name", f"Edit {i}")
        if not isinstance(name, str) or not name:
            raise UsageError(f"{label}: 'name' must be a text, got {name!r}")
        out.append({"name": name, "frame_start": start, "frame_end": end, "blend_in": blend_in,
                    "blend_out": blend_out, "use_orientation": orient, "influence": float(influence),
                    "kind": kind, kind: value})
    return out


def _cell(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def clip_warnings(result: dict) -> list[str]:
    """Every warning of a clip: the import's (``"import: ..."``), the solve's and the export's (``"export: ..."``);
    a result written before they were kept has only the bake report's."""
    if result.get("warnings") is not None:
        return list(result["warnings"])
    return list((result.get("report") or {}).get("warnings") or ())


def count_warnings(results: list[dict]) -> dict[str, int]:
    """``{"clips": clips with a warning, "import": import warnings, "total": all warnings}`` for the summary."""
    lists = [clip_warnings(r) for r in results]
    return {"clips": sum(1 for w in lists if w), "import": sum(x.startswith("import: ") for w in lists for x in w),
            "total": sum(len(w) for w in lists)}


def format_table(results: list[dict]) -> str:
    """The end-of-batch table: one line per clip (name, status, frames, converged, errors, warnings, seconds,
    reason); the warnings column counts them (``2 (1 import)``), the findings below the table list them."""
    head = ("clip", "status", "frames", "converged", "max mm", "max deg", "warnings", "seconds", "reason")
    lines = []
    for r in results:
        rep = r.get("report") or {}
        warnings = clip_warnings(r)
        imported = sum(w.startswith("import: ") for w in warnings)
        count = f"{len(warnings)} ({imported} import)" if imported else str(len(warnings))
        lines.append((r["clip"], r["status"], _cell(rep.get("frames"), "d"), _cell(rep.get("converged"), "d"),
                      _cell(rep.get("max_position_error_mm"), ".4f"),
                      _cell(rep.get("max_orientation_error_deg"), ".4f"), count,
                      _cell((r.get("timing") or {}).get("total_s"), ".2f"), r.get("reason", "")))
    widths = [max(len(h), *(len(line[k]) for line in lines)) if lines else len(h) for k, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths[:-1]) + "  {}"
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*line).rstrip() for line in lines]
    return "\n".join(out)


def format_findings(results: list[dict]) -> str:
    """What the import, the solve and the export found in each clip, below the table: one line per warning
    (:func:`clip_warnings`; the solve's in scene frames), ``"<clip>: <line>"``; empty when no clip has any."""
    lines = [f"  {r['clip']}: {w}" for r in results for w in clip_warnings(r)]
    return "\n".join(["findings:", *lines]) if lines else ""


def failed_clips(results: list[dict]) -> list[dict]:
    """``[{"clip", "reason"}]`` of the clips that failed, in the results' order."""
    return [{"clip": r["clip"], "reason": r.get("reason") or "?"} for r in results if r["status"] == "failed"]


def format_failures(results: list[dict]) -> str:
    """The clips that failed, below the table and the findings: a head line with the count, then one line per clip
    with its reason; empty when none failed."""
    failed = failed_clips(results)
    if not failed:
        return ""
    head = f"FAILED: {len(failed)} of {len(results)} clips could not be baked (no outputs written for them):"
    return "\n".join([head, *(f"  {f['clip']}: {f['reason']}" for f in failed)])


def count_statuses(results: list[dict]) -> dict[str, int]:
    """``{"ok": n, "failed": n, "skipped": n}``."""
    return {s: sum(1 for r in results if r["status"] == s) for s in ("ok", "failed", "skipped")}


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` (1 <= K <= N) as ``(k, n)``."""
    try:
        k, n = (int(p) for p in str(text).split("/"))
    except ValueError:
        raise UsageError(f"--shard: expected K/N, e.g. 3/10, got {text!r}") from None
    if not 1 <= k <= n:
        raise UsageError(f"--shard: K must be between 1 and N, got {text!r}")
    return k, n


def shard(items: list, k: int, n: int) -> list:
    """The k-th (1-based) of n contiguous, near-equal parts of ``items`` (together they are ``items``)."""
    count = len(items)
    return items[(k - 1) * count // n:k * count // n]


def merge_summaries(parts: list[dict]) -> dict:
    """One summary from several (render-farm tasks): results concatenated, a clip's last entry wins."""
    results: dict[str, dict] = {}
    for part in parts:
        for r in part.get("results", []):
            key = r.get("input") or r.get("clip")
            previous = results.get(key)
            # A retried task may list a clip again: keep the worked (or newest) entry.
            if previous is None or r.get("status") != "skipped" or previous.get("status") == "failed":
                results[key] = r
    merged = list(results.values())
    counts = count_statuses(merged)
    return {
        "command": "merge",
        "blender": next((p.get("blender") for p in parts if p.get("blender")), None),
        "summaries": len(parts),
        "clips": len(merged),
        **counts,
        "failed_clips": failed_clips(merged),
        "warnings": count_warnings(merged),
        "wall_seconds": round(sum(float(p.get("wall_seconds") or 0.0) for p in parts), 3),
        "results": merged,
    }
