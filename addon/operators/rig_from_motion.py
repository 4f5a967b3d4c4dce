"""``limber.rig_from_motion``: discover a rig from the active mesh's animation.

It samples the evaluated mesh over a frame range (any deformer: armature,
shape keys, mesh cache, geometry nodes), runs ``limber_core.rig_from_motion``
(a skeleton, skin weights and an action learned from that motion, RfM paper
001) and writes the result onto a bare copy of the mesh at its frame_start
shape: an armature, one vertex group per bone, an Armature modifier and the
fitted action. The source object is left as it was.
"""

import json

import bpy

from .. import jobs, scene_read, scene_write
from .roundtrip import _rebuilt_copy, name_payload


class LIMBER_OT_rig_from_motion(jobs.LimberJobOperator, bpy.types.Operator):
    """Learn a skeleton, skin weights and an action from the active mesh's
    animation and write them onto a copy of the mesh"""

    bl_idname = "limber.rig_from_motion"
    bl_label = "Rig From Motion"
    bl_options = {"REGISTER", "UNDO"}

    frame_start: bpy.props.IntProperty(
        name="Start Frame",
        description="First frame of the motion to learn from (default: the scene's)",
        default=1,
    )
    frame_end: bpy.props.IntProperty(
        name="End Frame",
        description="Last frame of the motion to learn from (default: the scene's)",
        default=250,
    )
    seed: bpy.props.IntProperty(name="Seed", description="Random seed of the fit", default=0, min=0)
    warmup_steps: bpy.props.IntProperty(
        name="Warm-up Steps",
        description="Optimisation steps of the gated dense skeleton",
        default=2000,
        min=1,
    )
    refine_steps: bpy.props.IntProperty(
        name="Refine Steps",
        description="Optimisation steps of the pruned rig",
        default=3000,
        min=0,
    )
    grounded: bpy.props.BoolProperty(
        name="Grounded",
        description="The motion touches the ground (off for swimming or flying)",
        default=True,
    )
    config_json: bpy.props.StringProperty(
        name="Advanced Config",
        description="Extra rig-from-motion settings as a JSON object (overrides the above)",
        default="",
        options={"HIDDEN"},
    )

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "MESH" and context.mode == "OBJECT"

    def _default_range(self, context):
        scene = context.scene
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = scene.frame_start
        if not self.properties.is_property_set("frame_end"):
            self.frame_end = scene.frame_end

    def invoke(self, context, event):
        self._default_range(context)
        return super().invoke(context, event)

    def prepare(self, context):
        self._default_range(context)
        obj = context.active_object
        scene = context.scene
        start, end = int(self.frame_start), int(self.frame_end)
        if end <= start:
            raise ValueError(
                f"frame range {start}..{end} has fewer than 2 frames; motion needs at least 2"
            )
        config = {
            "seed": int(self.seed),
            "warmup_steps_per_motion": int(self.warmup_steps),
            "refine_steps": int(self.refine_steps),
        }
        if self.config_json.strip():
            extra = json.loads(self.config_json)
            if not isinstance(extra, dict):
                raise ValueError("config_json must be a JSON object")
            config.update(extra)
        saved_frame, saved_subframe = scene.frame_current, scene.frame_subframe
        try:
            scene.frame_set(start)
            rest = scene_read.read_mesh(obj, context.evaluated_depsgraph_get())
        finally:
            scene.frame_set(saved_frame, subframe=saved_subframe)
        vertex_count = len(obj.data.vertices)
        if rest["positions"].shape[0] != vertex_count:
            raise ValueError(
                f"'{obj.name}': its modifiers change the vertex count ({vertex_count} -> "
                f"{rest['positions'].shape[0]}); apply or disable them first"
            )
        frames = scene_read.sample_mesh_animation(
            obj, context.evaluated_depsgraph_get(), start, end, context
        )
        self._source_name = obj.name
        self._rest = rest["positions"]
        return {
            "positions": rest["positions"],
            "triangles": rest["triangles"],
            "frames": frames,
            "fps": scene.render.fps / scene.render.fps_base,
            "name": obj.name,
            "grounded": bool(self.grounded),
            "config": config,
        }

    def compute(self, inputs, job):
        import limber_core

        return limber_core.rig_from_motion(job=job, **inputs)

    def finish(self, context, result):
        payload, report = result
        source = bpy.data.objects.get(self._source_name)
        if source is None:
            raise ValueError(f"the source object '{self._source_name}' was removed meanwhile")
        target = _rebuilt_copy(context, source, self._rest)
        for action in payload.get("actions", []):
            action["frame_start"] = int(self.frame_start)
        writable = name_payload(payload, target)
        try:
            created = scene_write.write_character(context, target, writable)
        except Exception:
            mesh = target.data
            bpy.data.objects.remove(target, do_unlink=True)
            bpy.data.meshes.remove(mesh)
            raise
        for obj in context.view_layer.objects:
            obj.select_set(False)
        target.select_set(True)
        context.view_layer.objects.active = target
        context.window_manager["limber_last_report"] = json.dumps(
            {"object": target.name, "source": source.name, "created": created, "report": report},
            default=str,
        )
        rmse = report.get("fit_rmse_percent_diagonal") or [float("nan")]
        return (
            f"Limber rigged '{source.name}' as '{target.name}': {report['bones']} bones from "
            f"{report['frames']} frames, fit RMSE {rmse[0]:.2f}% of the diagonal"
        )


classes = (LIMBER_OT_rig_from_motion,)
