# SPDX-License-Identifier: GPL-3.0-or-later
"""One clip of the batch command, through the public operators only.

import_bvh -> settings -> add_target -> key the target (hand path + offset, or a CSV path) ->
bake -> read its report (``blender.solve.last_report``) -> export_bvh / save a .blend copy / write the JSON.
Every step runs in a fresh empty scene; any failure becomes a failed clip with its reason.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

__all__ = ["bake_clip", "addon_identity"]


def _hand_path(obj: bpy.types.Object, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World tail positions ``(F, 3)`` and rotations ``(F, 3, 3)`` of the chain's hand, on the original motion
    (``blender.rig.hand_path``: from the keys, which alone pose a fresh import's hand)."""
    from .blender import rig

    return rig.hand_path(bpy.context.scene, obj, rig.resolve_chain(obj), np.asarray(frames, dtype=np.float64))


def _clip_path(template: str, clip: Path) -> Path:
    """``template`` with ``{clip}`` replaced by the clip's name."""
    return Path(str(template).replace("{clip}", clip.name[:-4] if clip.suffix.lower() == ".bvh" else clip.name))


def _key_csv(target, template: str, clip: Path, use_rot: bool) -> None:
    """Key ``target`` along the ``frame,x,y,z[,qw,qx,qy,qz]`` CSV ``template`` names for ``clip``."""
    from .blender import animation
    from .core.batch import parse_target_csv
    from .core.errors import MocapIKError
    from .core.transforms import quaternion_to_matrix

    path = _clip_path(template, clip)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as err:
        raise MocapIKError(f"cannot read the target path {path}: {err.strerror or err}") from err
    track = parse_target_csv(text, source=path.name)
    if use_rot and track.quaternions is None:
        raise MocapIKError(f"{path.name}: orientation is on but the CSV has no qw,qx,qy,qz columns")
    rot = quaternion_to_matrix(track.quaternions) if use_rot else None
    animation.key_transform_path(target, track.frames, track.positions, rot, name=f"{target.name}_path")


def _key_target(scene, obj, target, frames: np.ndarray, opts: dict, clip: Path) -> None:
    from .blender import animation

    use_rot = bool(obj.mocap_ik.use_orientation)
    if opts.get("target_path"):
        _key_csv(target, opts["target_path"], clip, use_rot)
        return
    pos, rot = _hand_path(obj, frames)
    offset = np.asarray(opts.get("target_offset") or (0.0, 0.0, 0.0), dtype=np.float64)
    animation.key_transform_path(target, frames, pos + offset, rot if use_rot else None, name=f"{target.name}_path")


def _add_edits(scene, obj, edits: list[dict], clip: Path) -> None:
    """The ``--edits`` list on ``obj``'s stack through Add Edit: each edit's target made as it asks (the hand
    path moved by an offset over its window, a pin on a frame, a CSV path), its influence set."""
    from .blender import animation
    from .core.errors import MocapIKError

    first, last = scene.frame_start, scene.frame_end
    settings = obj.mocap_ik
    for i, edit in enumerate(edits, start=1):
        start, end = edit["frame_start"], edit["frame_end"]
        if end < first or start > last:
            raise MocapIKError(f"edit {i} ({edit['name']!r}): frames {start}-{end} are outside the clip "
                               f"(frames {first}..{last})")
        use_rot = settings.use_orientation if edit["use_orientation"] is None else edit["use_orientation"]
        for o in bpy.context.view_layer.objects:
            o.select_set(False)
        if edit["kind"] == "pin":
            scene.frame_set(int(edit["pin"]))
        else:
            target = bpy.data.objects.new(f"{obj.name}_{edit['name']}", None)
            scene.collection.objects.link(target)
            if edit["kind"] == "offset":
                frames = np.arange(max(start, first), min(end, last) + 1, dtype=np.float64)
                pos, rot = _hand_path(obj, frames)
                animation.key_transform_path(target, frames, pos + np.asarray(edit["offset"]),
                                             rot if use_rot else None, name=f"{target.name}_path")
            else:
                _key_csv(target, edit["path"], clip, use_rot)
            target.select_set(True)
        bpy.context.view_layer.objects.active = obj
        bpy.ops.mocap_ik.add_edit(frame_start=start, frame_end=end, blend_in=edit["blend_in"],
                                  blend_out=edit["blend_out"], use_orientation=use_rot)
        settings.edits[-1].name = edit["name"]
        settings.edits[-1].influence = edit["influence"]
    scene.frame_set(first)


def _save_blend_atomic(path: Path) -> None:
    """Save a copy of the file as ``path``, atomically: into a fresh hidden folder next to it, then renamed over.

    The temporary name does not exist before the save (a ``mkstemp`` placeholder would make Blender keep it as a
    ``.blend1`` backup), and the folder is removed whatever happens.
    """
    import shutil

    folder = tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        tmp = os.path.join(folder, path.name)
        bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, check_existing=False)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def addon_identity() -> dict:
    """``{"version": "x.y.z", "source": <digest>}`` of the add-on that bakes: its version and a digest of its
    Python sources (``--resume`` re-bakes outputs made by other code, also between version bumps)."""
    import hashlib
    import importlib

    package = importlib.import_module(__package__)
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    version = ".".join(str(v) for v in package.bl_info["version"])
    return {"version": version, "source": digest.hexdigest()[:16]}


def bake_clip(clip: Path, opts: dict) -> dict:
    """Import, target, bake and write one clip; never raises for the clip's own problems.

    Args:
        clip: the BVH file.
        opts: ``chain``, ``settings`` ({name: value} for ``obj.mocap_ik``), ``target_offset`` (3 floats,
            metres) or ``target_path`` (CSV; ``{clip}`` is replaced by the clip name) or ``edits`` (an edit list,
            ``core.batch.parse_edits``: baked with Bake Edits), ``frames``
            (``[start, end]``, either may be None), ``output`` (folder), ``formats``.

    Returns:
        ``{"clip", "input", "status": "ok" | "failed", "reason", "report", "warnings", "timing", "outputs", "pid",
        "blender", "recipe"}``. ``warnings``: every warning of the import (``"import: ..."``), the solve (the bake
        report's, as they are) and the export (``"export: ..."``); ``recipe`` (``core.batch.bake_recipe``) is
        what made the outputs, for ``--resume``. With ``opts["strict"]`` a ``Frames:`` count that disagrees with
        the rows fails the clip.
    """
    from .blender.export import write_text_atomic
    from .blender.solve import last_report
    from .core.batch import bake_recipe, clip_name, output_paths
    from .core.errors import MocapIKError

    clip = Path(clip)
    result: dict = {"clip": clip_name(clip), "input": str(clip.absolute()), "status": "failed", "reason": "",
                    "report": None, "warnings": [], "timing": {}, "outputs": {}, "pid": os.getpid(),
                    "blender": bpy.app.version_string, "recipe": bake_recipe(clip, opts, addon_identity())}
    timing = result["timing"]
    t0 = t = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        timing[name] = round(now - t, 4)
        t = now

    try:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        if not clip.is_file():
            raise MocapIKError(f"{clip} is not a file" if clip.exists() else f"{clip} does not exist")
        try:  # (--strict: a truncated file is refused by the import itself)
            bpy.ops.mocap_ik.import_bvh(filepath=str(clip), refuse_truncated=bool(opts.get("strict")),
                                        joint_positions=opts.get("joint_positions", "AUTO"))
        except RuntimeError as err:
            text = str(err).strip()
            if opts.get("strict") and "Refuse Truncated Files" in text:
                raise MocapIKError("--strict: " + text[text.index("the header says"):]) from None
            raise
        obj = bpy.context.view_layer.objects.active
        lap("import_s")
        settings = obj.mocap_ik
        imported = settings.last_import
        result["warnings"] = [f"import: {w}" for w in imported.warnings.splitlines()]
        result["joint_positions"] = imported.joint_positions or None  # (how the import read them)
        settings.chain = opts.get("chain") or "LEFT_ARM"
        for name, value in (opts.get("settings") or {}).items():
            setattr(settings, name, value)
        scene = bpy.context.scene
        first, last = scene.frame_start, scene.frame_end
        start, end = (opts.get("frames") or (None, None))
        start = first if start is None else max(int(start), first)
        end = last if end is None else min(int(end), last)
        if end < start:
            raise MocapIKError(f"--frames {opts['frames'][0]}:{opts['frames'][1]} is outside the clip "
                               f"(frames {first}..{last})")
        if opts.get("edits"):
            _add_edits(scene, obj, opts["edits"], clip)
            lap("target_s")
            bpy.ops.mocap_ik.bake_edits()
        else:
            bpy.ops.mocap_ik.add_target()
            target = settings.target
            _key_target(scene, obj, target, np.arange(start, end + 1, dtype=np.float64), opts, clip)
            lap("target_s")
            bpy.ops.mocap_ik.bake(frame_start=start, frame_end=end)
        result["report"] = last_report(obj)
        result["warnings"] += list(result["report"].get("warnings") or ())
        lap("bake_s")
        outputs = output_paths(Path(opts["output"]), clip, tuple(opts.get("formats") or ("bvh", "json")))
        if "bvh" in outputs:
            bpy.ops.mocap_ik.export_bvh(filepath=str(outputs["bvh"]))
            result["outputs"]["bvh"] = str(outputs["bvh"])
            result["warnings"] += [f"export: {w}" for w in settings.last_export.warnings.splitlines()]
        if "blend" in outputs:
            _save_blend_atomic(outputs["blend"])
            result["outputs"]["blend"] = str(outputs["blend"])
        lap("write_s")
        result["status"] = "ok"
        timing["total_s"] = round(time.perf_counter() - t0, 4)
        if "json" in outputs:
            result["outputs"]["json"] = str(outputs["json"])
            write_text_atomic(outputs["json"], json.dumps(result, indent=2) + "\n")
    except (RuntimeError, MocapIKError) as err:  # an operator's ERROR report (or a bug inside one), or ours
        lines = [ln for ln in str(err).removeprefix("Error: ").strip().splitlines() if ln.strip()] or ["?"]
        if "Traceback" in lines[0]:  # a bug inside an operator: name the exception, keep the traceback
            last = [ln.strip() for ln in lines if re.match(r"\s*[A-Za-z_][\w.]*: ", ln)
                    and not ln.strip().startswith("Location:")]
            result["reason"] = f"internal error: {last[-1] if last else lines[-1].strip()}"
            result["traceback"] = str(err)
        else:
            result["reason"] = lines[0]
    # Anything else is a bug here: it propagates (a worker process then dies, failing only this clip).
    if result["status"] != "ok":
        result["outputs"] = {}
    timing["total_s"] = round(time.perf_counter() - t0, 4)
    return result
