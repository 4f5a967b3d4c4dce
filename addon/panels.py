"""The "Limber" tab in the 3D view's sidebar (N panel)."""

import json

import bpy


class LIMBER_PT_main(bpy.types.Panel):
    bl_idname = "LIMBER_PT_main"
    bl_label = "Limber"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        col = layout.column(align=True)
        if obj is None or obj.type != "MESH":
            col.label(text="Select a mesh character", icon="INFO")
        col.operator("limber.roundtrip", icon="ARMATURE_DATA")
        col.operator("limber.rig_from_motion", icon="BONE_DATA")


class LIMBER_PT_last_run(bpy.types.Panel):
    bl_idname = "LIMBER_PT_last_run"
    bl_label = "Last Run"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Limber"
    bl_parent_id = "LIMBER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        text = context.window_manager.get("limber_last_report")
        layout = self.layout
        if not text:
            layout.label(text="No job run yet")
            return
        last = json.loads(text)
        report = last.get("report", {})
        layout.label(text=f"Result: {last.get('object', '?')}")
        for key in ("vertices", "bones", "actions", "shape_keys", "surface_points"):
            layout.label(text=f"{key.replace('_', ' ').title()}: {report.get(key, 0)}")
        total = sum(
            t.get("ms", 0.0) if isinstance(t, dict) else 1000.0 * float(t[1])
            for t in report.get("timings", [])
        )
        layout.label(text=f"Core time: {total:.1f} ms")


classes = (LIMBER_PT_main, LIMBER_PT_last_run)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
