"""The "Limber" tab in the 3D view's sidebar (N panel)."""

import json

import bpy

from . import native
from .result_copy import LAST_REPORT


class LIMBER_PT_main(bpy.types.Panel):
    """The Limber tab: what is wrong, if anything (a missing or broken
    native module, with how to fix it), then one sub-panel per pipeline
    holding its options and its button."""

    bl_idname = "LIMBER_PT_main"
    bl_label = "Limber"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"

    def draw(self, context):
        layout = self.layout
        native.draw_problem(layout)
        obj = context.active_object
        # Motion Transfer also takes the rig itself (an armature).
        if obj is None or obj.type not in {"MESH", "ARMATURE"}:
            layout.column(align=True).label(text="Select a mesh character or its armature", icon="INFO")


class LIMBER_PT_rig(bpy.types.Panel):
    """Rig From Motion's options (``scene.limber_rig``) and its button: the
    job runs once with them, on the worker thread (progress, Esc)."""

    bl_idname = "LIMBER_PT_rig"
    bl_label = "Rig From Motion"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"
    bl_parent_id = "LIMBER_PT_main"

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "limber_rig", None)
        if settings is None:
            layout.label(text="Rig settings are not registered", icon="ERROR")
            return
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(settings, "source")
        if settings.source == "EXAMPLE":
            layout.prop(settings, "clips")
            # Every clip is sampled over its own range; the frame range is the timeline's.
            if settings.clips == "TIMELINE":
                layout.prop(settings, "use_animation_range")
                if not settings.use_animation_range:
                    col = layout.column(align=True)
                    col.prop(settings, "frame_start", text="Frame Start")
                    col.prop(settings, "frame_end", text="End")
        elif settings.source == "VIDEO":
            layout.prop(settings, "video_dir")
            layout.prop(settings, "camera")
            layout.prop(settings, "video_shaded")
        else:
            layout.prop(settings, "prompt")
            layout.prop(settings, "checkpoint")
        layout.prop(settings, "seed")
        col = layout.column(align=True)
        col.prop(settings, "warmup_steps")
        col.prop(settings, "refine_steps")
        layout.prop(settings, "max_bones")
        if settings.source == "EXAMPLE":
            layout.prop(settings, "solve_skin")
        layout.prop(settings, "grounded")
        layout.prop(settings, "config_json")
        layout.operator("limber.rig_from_motion", icon="BONE_DATA")


def _draw_video_options(layout, settings):
    """The rows of a video job's video, masks, camera and frame range
    (``operators.animate_from_video.video_options`` and its datablocks),
    each shown where its choice needs it."""
    layout.prop(settings, "video_source")
    if settings.video_source == "FOLDER":
        layout.prop(settings, "video_dir")
    else:
        layout.prop(settings, "video_image")
    layout.prop(settings, "masks")
    if settings.masks == "FOLDER":
        layout.prop(settings, "masks_dir")
    elif settings.masks == "KEY":
        layout.prop(settings, "key_color")
    layout.prop(settings, "camera_mode")
    if settings.camera_mode == "OBJECT":
        layout.prop(settings, "camera")
    layout.prop(settings, "use_all_frames")
    if not settings.use_all_frames:
        col = layout.column(align=True)
        col.prop(settings, "frame_first", text="Frames First")
        col.prop(settings, "frame_last", text="Last")


class LIMBER_PT_animate(bpy.types.Panel):
    """Animate From Video's options (``scene.limber_animate``) and its
    button: the job runs once with them, on the worker thread (progress,
    Esc)."""

    bl_idname = "LIMBER_PT_animate"
    bl_label = "Animate From Video"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"
    bl_parent_id = "LIMBER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "limber_animate", None)
        if settings is None:
            layout.label(text="Animate settings are not registered", icon="ERROR")
            return
        obj = context.active_object
        if obj is not None and obj.type == "MESH":
            from .operators.animate_from_video import find_armature

            arm = find_armature(obj)
            layout.label(
                text=f"Rig: {arm.name}" if arm is not None
                else "Rig: discovered from the video (Rig From Motion's steps)",
                icon="ARMATURE_DATA",
            )
        layout.use_property_split = True
        layout.use_property_decorate = False
        _draw_video_options(layout, settings)
        layout.prop(settings, "guidance")
        if settings.guidance == "FOLDER":
            layout.prop(settings, "guidance_dir")
        elif settings.guidance == "TRELLIS":
            layout.prop(settings, "trellis_checkpoint")
            layout.prop(settings, "dinov2_repo")
            layout.prop(settings, "dinov2_weights")
        layout.prop(settings, "seed")
        layout.prop(settings, "epochs")
        layout.prop(settings, "config_json")
        layout.operator("limber.animate_from_video", icon="RENDER_ANIMATION")


class LIMBER_PT_transfer(bpy.types.Panel):
    """Motion Transfer's options (``scene.limber_transfer``) and its button:
    the job runs once with them, on the worker thread (progress, Esc)."""

    bl_idname = "LIMBER_PT_transfer"
    bl_label = "Motion Transfer"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"
    bl_parent_id = "LIMBER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "limber_transfer", None)
        if settings is None:
            layout.label(text="Motion transfer settings are not registered", icon="ERROR")
            return
        obj = context.active_object
        if obj is not None and obj.type in {"MESH", "ARMATURE"}:
            from .operators.animate_from_video import find_armature

            arm = obj if obj.type == "ARMATURE" else find_armature(obj)
            layout.label(
                text=f"Target: {arm.name}" if arm is not None
                else "Target: no armature (rig the mesh first)",
                icon="ARMATURE_DATA" if arm is not None else "ERROR",
            )
        layout.use_property_split = True
        layout.use_property_decorate = False
        _draw_video_options(layout, settings)
        layout.prop(settings, "seed")
        layout.prop(settings, "config_json")
        layout.operator("limber.transfer_motion_from_video", icon="CON_ARMATURE")


class LIMBER_PT_last_run(bpy.types.Panel):
    bl_idname = "LIMBER_PT_last_run"
    bl_label = "Last Run"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"
    bl_parent_id = "LIMBER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        text = context.window_manager.get(LAST_REPORT)
        layout = self.layout
        if not text:
            layout.label(text="No job run yet")
            return
        last = json.loads(text)
        report = last.get("report", {})
        layout.label(text=f"Result: {last.get('object', '?')}")
        # The counts the pipelines' reports carry (rig: bones and frames;
        # model sheet: views, palette and decals), those this report has.
        for key in ("vertices", "bones", "frames", "views", "palette_size", "decal_points"):
            if key in report:
                layout.label(text=f"{key.replace('_', ' ').title()}: {report[key]}")
        total = sum(
            t.get("ms", 0.0) if isinstance(t, dict) else 1000.0 * float(t[1])
            for t in report.get("timings", [])
        )
        layout.label(text=f"Core time: {total:.1f} ms")


class LIMBER_UL_sheet_views(bpy.types.UIList):
    """Drawings of a model sheet: image and yaw per row."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.label(text=f"{index}")
        row.prop(item, "image", text="")
        row.prop(item, "yaw", text="Yaw")


class LIMBER_UL_sheet_decals(bpy.types.UIList):
    """Decal masks: mask image and the view it belongs to."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "image", text="")
        row.prop(item, "view", text="View")


def _draw_list(layout, list_type, settings, collection, index, which):
    """A UI list with add / remove buttons beside it."""
    row = layout.row()
    row.template_list(list_type, "", settings, collection, settings, index, rows=3)
    buttons = row.column(align=True)
    add = buttons.operator("limber.sheet_list_edit", icon="ADD", text="")
    add.which, add.action = which, "ADD"
    remove = buttons.operator("limber.sheet_list_edit", icon="REMOVE", text="")
    remove.which, remove.action = which, "REMOVE"


class LIMBER_PT_model_sheet(bpy.types.Panel):
    """Reconstruction from a model sheet (paper 003) and its layered preview."""

    bl_idname = "LIMBER_PT_model_sheet"
    bl_label = "Model Sheet"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"
    bl_parent_id = "LIMBER_PT_main"

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "limber_sheet", None)
        if settings is None:
            layout.label(text="Model-sheet settings are not registered", icon="ERROR")
            return
        layout.prop(settings, "source", expand=True)
        if settings.source == "FOLDER":
            layout.prop(settings, "folder")
        else:
            layout.label(text="Views")
            _draw_list(layout, "LIMBER_UL_sheet_views", settings, "views", "active_view", "VIEWS")
            layout.label(text="Decal masks")
            _draw_list(layout, "LIMBER_UL_sheet_decals", settings, "decals", "active_decal", "DECALS")
        layout.prop(settings, "seed")
        layout.prop(settings, "config_json")
        run = layout.operator("limber.reconstruct_from_model_sheet", icon="IMAGE_REFERENCE")
        run.use_scene_settings = True
        box = layout.box()
        box.prop(settings, "line_thickness")
        box.prop(settings, "preview_path")
        preview = box.operator("limber.model_sheet_preview", icon="RENDER_STILL")
        preview.use_scene_settings = True


classes = (LIMBER_PT_main, LIMBER_PT_rig, LIMBER_PT_animate, LIMBER_PT_transfer,
           LIMBER_UL_sheet_views, LIMBER_UL_sheet_decals, LIMBER_PT_model_sheet, LIMBER_PT_last_run)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
