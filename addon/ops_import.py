# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH import operator (File > Import and the sidebar button)."""

from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper, axis_conversion, orientation_helper

from .dependencies import missing
from .op_common import reports_errors

MENU_LABEL = "Motion Capture for Mocap IK (.bvh)"

POSITION_ITEMS = (
    ('AUTO', "Auto", "Read the position channels the way the file's values show: as each joint's translation "
                     "(replacing its OFFSET) or as a displacement from the OFFSET"),
    ('REPLACE', "Replace the Offset", "Each position channel is the joint's translation from its parent (most files, "
                                      "and Blender's importer)"),
    ('ADD', "Add to the Offset", "Each position channel is a displacement from the joint's OFFSET (MakeHuman's "
                                 "export)"),
    ('IGNORE', "Ignore Joint Positions", "The joints below the root stay at their OFFSET; only the root moves"),
)

ROTATION_ITEMS = (
    ('NATIVE', "Euler (Native)", "Each joint keeps the Euler rotation order of its BVH channels"),
    ('QUATERNION', "Quaternion", "Convert every rotation to a quaternion"),
)


def _section(layout: bpy.types.UILayout, idname: str, title: str) -> bpy.types.UILayout:
    """A collapsible sub-panel of the file browser's sidebar (4.1+), or a titled box on older Blender."""
    if hasattr(layout, "panel"):
        header, body = layout.panel(idname, default_closed=False)
        header.label(text=title)
        return body
    box = layout.box()
    box.label(text=title)
    return box


@orientation_helper(axis_forward='-Z', axis_up='Y')
class MOCAP_IK_OT_import_bvh(bpy.types.Operator, ImportHelper):
    """Import a BVH motion capture file as an animated armature for Mocap IK"""

    bl_idname = "mocap_ik.import_bvh"
    bl_label = "Import BVH (Mocap IK)"
    bl_options = {'REGISTER', 'UNDO', 'PRESET'}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={'HIDDEN'})

    use_detect_unit: BoolProperty(
        name="Detect Unit",
        description="Guess the file's unit (cm, inches, CMU units, metres...) from the skeleton's size and "
                    "convert it to metres; off: use Scale",
        default=True,
    )
    scale: FloatProperty(
        name="Scale",
        description="Scene units per BVH file unit (with Detect Unit off; 0 also detects the unit)",
        default=1.0, min=0.0, max=1e6, soft_min=0.0, soft_max=100.0, precision=4,
    )
    use_detect_axes: BoolProperty(
        name="Detect Axes",
        description="Tell the file's up axis and the way the figure faces from the figure itself (its feet below "
                    "its head, its toes), so a Z-up or upside-down file stands up; off: use Forward and Up",
        default=True,
    )
    rotation_mode: EnumProperty(
        name="Rotation", description="How bone rotations are keyed", items=ROTATION_ITEMS, default='NATIVE',
    )
    joint_positions: EnumProperty(
        name="Joint Positions", description="How the position channels of the joints are read",
        items=POSITION_ITEMS, default='AUTO',
    )
    use_fps_scale: BoolProperty(
        name="Scale FPS",
        description="Stretch the keys from the BVH frame rate to the scene's, otherwise each BVH frame "
                    "maps to one scene frame",
        default=False,
    )
    update_scene_fps: BoolProperty(
        name="Scene FPS",
        description="Set the scene frame rate to the BVH file's, so the clip plays at its real speed "
                    "(a rounded frame time such as 0.008333 s becomes 120 fps); this makes Scale FPS unnecessary",
        default=True,
    )
    use_frame_range: BoolProperty(
        name="Frame Range",
        description="Set the scene's start and end frame to the imported animation",
        default=True,
    )
    frame_start: IntProperty(
        name="Start", description="Scene frame of the first BVH frame", default=1, min=0,
    )
    refuse_truncated: BoolProperty(
        name="Refuse Truncated Files",
        description="Refuse a file with fewer (or more) motion rows than its 'Frames:' line says; off: import the "
                    "complete rows and warn with both counts",
        default=False,
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return context.mode == 'OBJECT'

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        body = _section(layout, "MOCAP_IK_import_transform", "Transform")
        # Scale: the Detect toggle beside the number, laid out like a split property row.
        split = body.split(factor=0.4)
        split.alignment = 'RIGHT'
        split.label(text="Scale")
        row = split.row(align=True)
        row.use_property_split = False
        row.prop(self, "use_detect_unit", text="Detect", toggle=True)
        sub = row.row(align=True)
        sub.enabled = not self.use_detect_unit
        sub.prop(self, "scale", text="")
        for prop in ("rotation_mode", "joint_positions"):
            body.prop(self, prop)
        body.prop(self, "use_detect_axes", text="Detect Axes", toggle=True)
        col = body.column()
        col.enabled = not self.use_detect_axes
        col.prop(self, "axis_forward")
        col.prop(self, "axis_up")
        body = _section(layout, "MOCAP_IK_import_animation", "Animation")
        for prop in ("frame_start", "use_frame_range", "update_scene_fps"):
            body.prop(self, prop)
        row = body.row()
        row.enabled = not self.update_scene_fps
        row.prop(self, "use_fps_scale")
        body.prop(self, "refuse_truncated")

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        problem = missing()
        if problem:  # say it before the file browser opens, not after a file was picked
            self.report({'ERROR'}, problem)
            return {'CANCELLED'}
        return ImportHelper.invoke(self, context, event)

    @reports_errors
    def execute(self, context: bpy.types.Context) -> set[str]:
        from .blender.importer import import_bvh_data
        from .core.bvh import load_bvh
        from .core.skeleton import detect_position_convention, guess_unit, scene_frame_rate
        from .properties import refresh_chain

        path = Path(self.filepath)
        data = load_bvh(path)
        rows = int(data.motion.frame_count)
        if self.refuse_truncated and data.declared_frames is not None and data.declared_frames != rows:
            from .core.errors import MocapIKError

            raise MocapIKError(f"{path.name}: the header says 'Frames: {data.declared_frames}' but the file has "
                               f"{rows} complete rows (truncated or damaged?); Refuse Truncated Files is on")
        warnings: list[str] = []

        def report(kind: set[str], message: str) -> None:  # every warning is also kept on the armature
            if 'WARNING' in kind:
                warnings.append(message)
            self.report(kind, message)

        for warning in data.warnings:
            report({'WARNING'}, f"{path.name}: {warning}")

        scale, unit_note = self.scale, ""
        props = self.properties
        # A script that passes only a scale means that scale; the toggle, once set, decides.
        detect = (self.use_detect_unit if props.is_property_set("use_detect_unit")
                  else not props.is_property_set("scale"))
        if detect or scale <= 0.0:
            unit, metres = guess_unit(data.skeleton)
            scale = metres / (context.scene.unit_settings.scale_length or 1.0)
            unit_note = f", detected unit: {unit} (scale {scale:.6g})"
        positions, why = self.joint_positions, "set in the import options"
        if positions == 'AUTO':
            positions, why = detect_position_convention(data.skeleton, data.motion.values)
        positions_note = "" if why.startswith("no joint") else \
            f", joint positions: {dict((k, n) for k, n, _d in POSITION_ITEMS)[positions]} ({why})"
        forward, up, axes_note = self.axis_forward, self.axis_up, ""
        # (as for the scale: a script that passes only axes means those axes; the toggle, once set, decides)
        detect_axes = (self.use_detect_axes if props.is_property_set("use_detect_axes")
                       else not (props.is_property_set("axis_forward") or props.is_property_set("axis_up")))
        if detect_axes:
            from .core.axes import detect_axes as detect

            guess = detect(data.skeleton, data.motion.values, positions)
            forward, up = guess.forward, guess.from_up
            axes_note = f", axes: {guess.why}"
        global_matrix = axis_conversion(from_forward=forward, from_up=up).to_4x4()

        obj = import_bvh_data(
            context.scene, context.collection, data, name=bpy.path.display_name_from_filepath(str(path)),
            scale=scale, global_matrix=global_matrix, rotation_mode=self.rotation_mode,
            use_fps_scale=self.use_fps_scale, scene_fps=scene_frame_rate(data.motion.frame_time) if
            self.update_scene_fps else None,
            use_frame_range=self.use_frame_range, positions=positions, frame_start=self.frame_start,
            view_layer=context.view_layer, report=report,
        )
        from .blender.export import record_source

        try:
            record_source(obj, path, scale=scale, rotation_mode=self.rotation_mode, positions=positions,
                          frame_count=rows)
        except OSError as err:  # the file vanished since it was read: the import stands, the export will be generic
            report({'WARNING'}, f"{path.name}: cannot record the source for an exact export: {err}")
        found = obj.mocap_ik.last_import
        found.done, found.frames = True, rows
        found.declared_frames = rows if data.declared_frames is None else data.declared_frames  # (None: not given)
        found.joint_positions, found.joint_positions_why = positions, why
        found.warnings = "\n".join(warnings)
        for other in context.view_layer.objects:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        refresh_chain(obj)

        motion = data.motion
        render = context.scene.render
        fps_note = (f"; scene set to {render.fps / render.fps_base:.6g} fps" if self.update_scene_fps else
                    f"; the scene stays at {render.fps / render.fps_base:.6g} fps")
        self.report({'INFO'}, f"Imported {path.name}: {len(data.skeleton)} bones, {motion.frame_count} frames "
                              f"at {motion.fps:.6g} fps{unit_note}{positions_note}{axes_note}{fps_note}")
        return {'FINISHED'}


def menu_func_import(self: bpy.types.Menu, _context: bpy.types.Context) -> None:
    self.layout.operator(MOCAP_IK_OT_import_bvh.bl_idname, text=MENU_LABEL)


def _describe_axes(cls: type) -> type:
    """Give orientation_helper's axis properties tooltips (it creates them without a description)."""
    texts = {"axis_forward": "Axis of the BVH file that points forward (BVH files usually face -Z)",
             "axis_up": "Axis of the BVH file that points up (BVH files are usually Y-up)"}
    for name, text in texts.items():
        deferred = cls.__annotations__[name]
        cls.__annotations__[name] = deferred.function(**{**deferred.keywords, "description": text})
    return cls


_describe_axes(MOCAP_IK_OT_import_bvh)

classes = (MOCAP_IK_OT_import_bvh,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    """Register the operator and add it to File > Import."""
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_func_import)


def unregister() -> None:
    """Remove the menu entry, then the operator."""
    bpy.types.TOPBAR_MT_file_import.remove(menu_func_import)
    _unregister_classes()
