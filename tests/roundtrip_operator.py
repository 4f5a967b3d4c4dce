"""The scene round trip as an operator, ``limber.roundtrip_fixture``: a test
of the read/write path, registered by the tests on the installed add-on
(the product has no such button; DESIGN.md section 1).

It reads the active mesh (and the armature deforming it, its skin weights,
its animation, its shape keys or a mesh-cache animation) with the add-on's
``scene_read``, runs ``limber_core._roundtrip_fixture`` (which validates
everything and remakes each kind of data in Rust), and writes the result
with the add-on's ``result_copy`` and ``scene_write`` onto a copy of the
mesh as native Blender data: an armature, vertex groups, actions, shape
keys, a normal-grey colour attribute (RfM Eq. S1) and a surface point
cloud. The source object is left as it was. Run through the add-on's job
runtime (``jobs.LimberJobOperator``) like every pipeline's operator.
"""

import importlib

import bpy
import numpy as np

from conftest import ADDON_MODULE

_CACHE_MODIFIERS = {"MESH_CACHE", "MESH_SEQUENCE_CACHE"}


def _deforming_armature(obj):
    """The armature object deforming `obj`: its first enabled Armature
    modifier's object, else an armature parent."""
    for modifier in obj.modifiers:
        if modifier.type == "ARMATURE" and modifier.object is not None and modifier.show_viewport:
            return modifier.object
    if obj.parent is not None and obj.parent.type == "ARMATURE":
        return obj.parent
    return None


def _action_range(action):
    start, end = action.frame_range
    return int(round(start)), int(round(end))


def sample_pose(context, arm_obj, bone_names, frame_start, frame_end):
    """``pose_bone.matrix`` (armature space, rows first) for each frame of
    [frame_start, frame_end], in `bone_names` order: f32[F,B,4,4]. One
    ``foreach_get`` per frame; the current frame is restored afterwards."""
    scene = context.scene
    bones = arm_obj.pose.bones
    count = len(bones)
    order = np.array([bones.find(name) for name in bone_names], dtype=np.int64)
    if (order < 0).any():
        raise ValueError(f"armature '{arm_obj.name}' lost bones while sampling")
    frames = frame_end - frame_start + 1
    out = np.empty((frames, len(bone_names), 4, 4), dtype=np.float32)
    buffer = np.empty(count * 16, dtype=np.float32)
    saved_frame, saved_subframe = scene.frame_current, scene.frame_subframe
    try:
        for offset, frame in enumerate(range(frame_start, frame_end + 1)):
            scene.frame_set(frame)
            bones.foreach_get("matrix", buffer)
            # foreach_get hands matrices over column-major; transpose to rows first.
            out[offset] = buffer.reshape(count, 4, 4).transpose(0, 2, 1)[order]
    finally:
        scene.frame_set(saved_frame, subframe=saved_subframe)
    return out


def _sample_key_values(context, key, frame_start, frame_end):
    """Per-frame values of every key block: f32[F,S]."""
    scene = context.scene
    blocks = key.key_blocks
    out = np.empty((frame_end - frame_start + 1, len(blocks)), dtype=np.float32)
    saved_frame, saved_subframe = scene.frame_current, scene.frame_subframe
    try:
        for offset, frame in enumerate(range(frame_start, frame_end + 1)):
            scene.frame_set(frame)
            blocks.foreach_get("value", out[offset])
    finally:
        scene.frame_set(saved_frame, subframe=saved_subframe)
    return out


def _addon():
    return importlib.import_module(ADDON_MODULE)


def read_character(context, obj, max_frames):
    """Everything ``limber_core._roundtrip_fixture`` takes, read from `obj` (a mesh)."""
    scene_read = _addon().scene_read
    depsgraph = context.evaluated_depsgraph_get()
    mesh_arrays = scene_read.read_mesh(obj, depsgraph)
    mesh = obj.data
    vertex_count = len(mesh.vertices)
    if mesh_arrays["positions"].shape[0] != vertex_count:
        raise ValueError(
            f"'{obj.name}': its modifiers change the vertex count ({vertex_count} -> "
            f"{mesh_arrays['positions'].shape[0]}); apply or disable them first"
        )
    # Rest positions: the original mesh's (the basis key where there are
    # shape keys), so armature and shape-key deformations are not baked in.
    positions = np.empty((vertex_count, 3), dtype=np.float32)
    mesh.vertices.foreach_get("co", positions.reshape(-1))
    scene = context.scene
    fps = scene.render.fps / scene.render.fps_base
    inputs = {
        "positions": positions,
        "triangles": mesh_arrays["triangles"],
        "world_from_object": mesh_arrays["world_from_object"],
        "name": obj.name,
    }
    arm_obj = _deforming_armature(obj)
    if arm_obj is not None:
        arm = scene_read.read_armature(arm_obj)
        world_from_object = mesh_arrays["world_from_object"].astype(np.float64)
        object_from_armature = np.linalg.inv(world_from_object) @ arm["world_from_armature"]
        inputs["armature"] = {
            "bone_names": arm["bone_names"],
            "parents": arm["parents"],
            "armature_from_bone_rest": arm["armature_from_bone_rest"],
            "bone_lengths": np.linalg.norm(arm["tails"] - arm["heads"], axis=1).astype(
                np.float32
            ),
            "deform": arm["deform"],
            "object_from_armature": np.ascontiguousarray(object_from_armature, dtype=np.float32),
        }
        groups = scene_read.read_vertex_groups(obj, context)
        if groups["names"]:
            inputs["skin"] = {"group_names": groups["names"], "weights": groups["weights"]}
        action = arm_obj.animation_data.action if arm_obj.animation_data else None
        if action is not None:
            start, end = _action_range(action)
            end = min(end, start + max_frames - 1)
            inputs["actions"] = [
                {
                    "name": action.name,
                    "fps": fps,
                    "frame_start": start,
                    "armature_from_bone_posed": sample_pose(
                        context, arm_obj, arm["bone_names"], start, end
                    ),
                }
            ]
    key = mesh.shape_keys
    if key is not None and len(key.key_blocks) > 0:
        keys = scene_read.read_shape_keys(obj)
        shape_keys = {
            "names": keys["names"],
            "positions": keys["positions"],
            "relative_to": keys["relative_to"],
        }
        action = key.animation_data.action if key.animation_data else None
        if action is not None:
            start, end = _action_range(action)
            end = min(end, start + max_frames - 1)
            shape_keys["animation"] = {
                "name": action.name,
                "fps": fps,
                "frame_start": start,
                "values": _sample_key_values(context, key, start, end),
            }
        inputs["shape_keys"] = shape_keys
    if arm_obj is None and any(m.type in _CACHE_MODIFIERS for m in obj.modifiers):
        start = scene.frame_start
        end = min(scene.frame_end, start + max_frames - 1)
        inputs["vertex_animation"] = {
            "name": "cache",
            "fps": fps,
            "frame_start": start,
            "positions": scene_read.sample_mesh_animation(obj, depsgraph, start, end, context),
        }
    return inputs


def operator_class():
    """The operator class, built on the installed add-on's job runtime."""
    addon = _addon()
    jobs, result_copy, scene_write = addon.jobs, addon.result_copy, addon.scene_write

    class LIMBER_OT_roundtrip_fixture(jobs.LimberJobOperator, bpy.types.Operator):
        """Read the active character, rebuild every kind of its data in Limber's
        Rust core and write it back as a new character next to it (a test of
        the read/write path)"""

        bl_idname = "limber.roundtrip_fixture"
        bl_label = "Round Trip (test fixture)"
        bl_options = {"REGISTER", "UNDO"}

        @classmethod
        def poll(cls, context):
            obj = context.active_object
            return obj is not None and obj.type == "MESH" and context.mode == "OBJECT"

        def prepare(self, context):
            import limber_core

            obj = context.active_object
            max_frames = int(limber_core._roundtrip_fixture_defaults()["max_baked_frames"])
            inputs = read_character(context, obj, max_frames)
            self._source_name = obj.name
            return inputs

        def compute(self, inputs, job):
            import limber_core

            return limber_core._roundtrip_fixture(job=job, **inputs)

        def finish(self, context, result):
            payload, report = result

            def write(target):
                writable = result_copy.name_payload(
                    {k: v for k, v in payload.items() if k != "mesh"}, target
                )
                for color in writable.get("colors", []):
                    # The copy may carry the attribute from an earlier rebuild.
                    old = target.data.color_attributes.get(color["name"])
                    if old is not None:
                        target.data.color_attributes.remove(old)
                return scene_write.write_character(context, target, writable)

            source, target, _ = result_copy.write_onto_copy(
                context, self._source_name, payload["mesh"]["positions"], write, report
            )
            return (
                f"Limber rebuilt '{source.name}' as '{target.name}': {report['vertices']} vertices, "
                f"{report['bones']} bones, {report['actions']} action(s), "
                f"{report['shape_keys']} shape key(s), {report['surface_points']} surface points"
            )

    return LIMBER_OT_roundtrip_fixture


def register():
    """Registers ``limber.roundtrip_fixture`` (the add-on must be enabled);
    returns the class for `unregister`."""
    cls = operator_class()
    bpy.utils.register_class(cls)
    return cls


def unregister(cls):
    bpy.utils.unregister_class(cls)
