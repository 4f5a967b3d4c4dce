"""``limber.transfer_motion_from_video``: a video's motion onto a rigged
character of other proportions, its skeleton adapted (MorphGS, paper 004).

The target is a rigged character: its armature, or one of the meshes it
deforms (an Armature modifier, or an armature parent), active. Every mesh
the armature deforms takes part (merged for the core in the active mesh's
object space, or the first mesh's by name when the armature is active);
their vertex groups of the armature's deform bones are the skin.
``limber_core.transfer_motion`` fits the filmed character's motion from a
fixed-view image sequence and adapts the target to it: a global scale,
per-bone lengths and per-vertex offsets (Eq. 1-5).

- The video: a folder of images (``frame_0000.png``, ...) or an image
  sequence datablock; the mask of each frame from its alpha, a folder of
  mask images, background subtraction or a chroma key (as Animate From
  Video reads them).
- The camera: a camera object of the scene (its render resolution must be
  the video's), or estimated from the first frame's mask on the target at
  rest (the estimate is added to the scene as a camera object).

The result goes onto a copy of the character (the source armature and
meshes are left as they were): a new armature with the same bone names,
hierarchy, rolls and deform flags at the adapted rest pose, carrying the
motion as an action (frame k of the video at the scene's start frame + k);
a copy of each mesh at the adapted rest, parented to it with an Armature
modifier and the source's vertex groups, and the offsets as a shape key
``Limber Offsets`` at value 1 over a Basis (the offsets before the
armature, as glTF's morph-then-skin order). One undo step; progress in the
status bar, Esc cancels (``jobs``). Options live in the Limber tab
(``scene.limber_transfer``); an option given to the call wins.
"""

import bpy
import numpy as np

from .. import jobs, native, operator_options, result_copy, scene_read, scene_write, surface_colors
from .animate_from_video import (
    config_option,
    dense_weights,
    estimated_camera,
    find_armature,
    read_video,
    resolve_video_options,
    rig_in_mesh_space,
    seed_option,
    video_camera,
    video_datablocks,
    video_options,
)
from .rig_from_motion import read_rest_mesh

# The shape key of the offsets (the CLI's morph target `limber_offsets`).
OFFSETS_KEY = "Limber Offsets"


def _options(for_operator):
    """The options shared by the tab's settings and the operator's
    overrides (SKIP_SAVE on the operator, so "not given" means not set)."""
    return {
        **video_options(for_operator, "Transfer the motion of"),
        "seed": seed_option(for_operator),
        "config_json": config_option(for_operator, "motion-transfer"),
    }


_OPTION_NAMES = tuple(_options(False))


class LIMBER_PG_transfer_settings(bpy.types.PropertyGroup):
    """The Limber tab's Motion Transfer options (``scene.limber_transfer``),
    saved with the .blend."""

    __annotations__ = {**_options(False), **video_datablocks(False)}


def scene_settings(context):
    """``scene.limber_transfer``, or None where the settings are not registered."""
    return getattr(context.scene, "limber_transfer", None)


def _deformed_by(obj, arm_obj):
    """Whether the mesh `obj` is skinned to `arm_obj` (its Armature modifier
    or an armature parent that is not a bone parent)."""
    if obj.type != "MESH" or find_armature(obj) is not arm_obj:
        return False
    by_modifier = any(
        m.type == "ARMATURE" and m.object is arm_obj and m.show_viewport for m in obj.modifiers
    )
    return by_modifier or obj.parent_type != "BONE"


def character_of(context):
    """(armature object, meshes, the mesh whose object space the job works
    in first) of the active object: an armature and every mesh in the view
    layer it deforms, or a skinned mesh, its armature and the armature's
    other meshes. ValueError when the active object is no rigged character."""
    obj = context.active_object
    if obj is None or obj.type not in {"MESH", "ARMATURE"}:
        raise ValueError(
            "select the rigged character to move (its armature or a mesh it deforms)"
        )
    if obj.type == "MESH":
        arm_obj = find_armature(obj)
        if arm_obj is None:
            raise ValueError(
                f"'{obj.name}' has no armature: motion transfer moves a rigged character; rig it "
                "first (Rig From Motion) or parent it to an armature with weights"
            )
    else:
        arm_obj = obj
    meshes = sorted(
        (o for o in context.view_layer.objects if _deformed_by(o, arm_obj)), key=lambda o: o.name
    )
    if obj.type == "MESH":
        meshes = [obj] + [m for m in meshes if m != obj]
    if not meshes:
        raise ValueError(
            f"the armature '{arm_obj.name}' deforms no mesh; give a mesh an Armature modifier "
            "using it first"
        )
    return arm_obj, meshes


def _copy_vertex_groups(target, groups):
    """The vertex groups `groups` ({"names", "weights" f32[V,G]}) onto the
    bare copy `target`, in their order: one `add` per distinct weight."""
    for g, name in enumerate(groups["names"]):
        group = target.vertex_groups.new(name=name)
        column = groups["weights"][:, g]
        members = np.flatnonzero(column > 0.0)
        if members.size == 0:
            continue
        values, which = np.unique(column[members], return_inverse=True)
        for k, value in enumerate(values.tolist()):
            group.add(members[which == k].tolist(), float(value), "REPLACE")


def _offsets_key_on(context, target, deltas, rollback):
    """The offsets as the shape key ``Limber Offsets`` at value 1 over a Basis."""
    blocks, _ = scene_write.shape_keys.write_shape_keys(
        context, target, {"names": [OFFSETS_KEY], "deltas": deltas[None], "animation": None},
        rollback,
    )
    target.data.shape_keys.key_blocks[blocks[0]].value = 1.0
    return blocks[0]


class LIMBER_OT_transfer_motion_from_video(jobs.LimberJobOperator, bpy.types.Operator):
    """Transfer the motion of a video onto the active rigged character,
    adapting its skeleton and shape (Limber tab > Motion Transfer options),
    writing an adapted, animated copy"""

    bl_idname = "limber.transfer_motion_from_video"
    bl_label = "Transfer Motion From Video"
    # One undo step; no REGISTER (the options live in the Limber tab).
    bl_options = {"UNDO"}

    __annotations__ = {**_options(True), **video_datablocks(True)}

    @classmethod
    def poll(cls, context):
        problem = native.problem()
        if problem:
            cls.poll_message_set(problem)
            return False
        obj = context.active_object
        if obj is None or obj.type not in {"MESH", "ARMATURE"}:
            cls.poll_message_set(
                "Select the rigged character to move (its armature or a mesh it deforms)"
            )
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Transfer Motion From Video runs in Object Mode")
            return False
        return True

    def resolved_options(self, context):
        """The options of this run: an option given to the call wins, else
        the scene's ``limber_transfer`` setting; "video_image" and "camera"
        are datablock names ("" for none)."""
        return resolve_video_options(self, scene_settings(context), _OPTION_NAMES)

    def prepare(self, context):
        arm_obj, meshes = character_of(context)
        primary = meshes[0]
        scene = context.scene
        opts = self.resolved_options(context)
        frames, masks, segment = read_video(opts, "motion transfer")
        height, width = frames.shape[1:3]
        camera = video_camera(opts, scene, width, height)
        config = {"seed": int(opts["seed"])}
        config.update(operator_options.advanced_config(opts["config_json"]))
        armature, deform = rig_in_mesh_space(primary, arm_obj)
        armature["deform"] = np.ascontiguousarray(deform, dtype=bool)
        world_from_primary = np.array(primary.matrix_world, dtype=np.float64)
        positions, triangles, colours, weights, parts = [], [], [], [], []
        first = 0
        for obj in meshes:
            rest = read_rest_mesh(obj, context, scene.frame_current)
            count = len(obj.data.vertices)
            if rest["positions"].shape[0] != count:
                raise ValueError(
                    f"'{obj.name}': its modifiers change the vertex count ({count} -> "
                    f"{rest['positions'].shape[0]}); apply or disable them first"
                )
            primary_from_mesh = np.linalg.inv(world_from_primary) @ np.array(
                obj.matrix_world, dtype=np.float64
            )
            p = rest["positions"].astype(np.float64) @ primary_from_mesh[:3, :3].T
            positions.append(p + primary_from_mesh[:3, 3])
            triangles.append(rest["triangles"].astype(np.int64) + first)
            colours.append(surface_colors.vertex_colors(obj, rest))
            weights.append(dense_weights(obj, armature["bone_names"], deform, context))
            parts.append({
                "guard": result_copy.SourceGuard(obj),
                "rest": rest["positions"],
                "first": first,
                "count": count,
                "mesh_from_primary": np.linalg.inv(primary_from_mesh),
                "groups": scene_read.read_vertex_groups(obj, context),
            })
            first += count
        inputs = {
            "positions": np.ascontiguousarray(np.concatenate(positions), dtype=np.float32),
            "triangles": np.ascontiguousarray(np.concatenate(triangles), dtype=np.uint32),
            "colors": np.ascontiguousarray(np.concatenate(colours), dtype=np.float32),
            "armature": armature,
            "weights": np.ascontiguousarray(np.concatenate(weights), dtype=np.float32),
            "frames": frames,
            "masks": masks,
            "segment": segment,
            "camera": camera,
            "world_from_mesh": np.ascontiguousarray(world_from_primary, dtype=np.float32),
            "fps": scene.render.fps / scene.render.fps_base,
            "config": config,
            "name": f"{arm_obj.name}_transfer",
        }
        self.source_guard = parts[0]["guard"]
        self._parts = parts
        self._armature_guard = result_copy.SourceGuard(arm_obj)
        self._frame_start = scene.frame_start
        self._world_from_primary = world_from_primary
        return inputs

    def compute(self, inputs, job):
        return native.core().transfer_motion(job=job, **inputs)

    def finish(self, context, result):
        payload, report, _ = result
        for action in payload["actions"]:
            action["frame_start"] = int(self._frame_start)
        estimated = report.get("camera_estimate") is not None
        arm_source = self._armature_guard._find()
        if arm_source is None:
            raise ValueError(f"{self._armature_guard.lost()} while the job ran; nothing was written")
        others = [(part, part["guard"].check()) for part in self._parts[1:]]
        rest, offsets = payload["rest_vertices"], payload["offsets"]

        def rows(part, values, points):
            block = values[part["first"]:part["first"] + part["count"]].astype(np.float64)
            linear = part["mesh_from_primary"][:3, :3]
            moved = block @ linear.T
            if points:
                moved += part["mesh_from_primary"][:3, 3]
            return np.ascontiguousarray(moved, dtype=np.float32)

        primary = self._parts[0]

        def rebind(context, target, created, rollback):
            """The source's vertex groups and the offsets key on the primary
            copy, then a bound copy of every other mesh."""
            arm_obj = bpy.data.objects[created["armature_object"]]
            _copy_vertex_groups(target, primary["groups"])
            keys = {target.name: _offsets_key_on(context, target, rows(primary, offsets, False),
                                                 rollback)}
            copies = [target.name]
            for part, source in others:
                copy = result_copy.bare_copy(context, source, rows(part, rest, True))
                name = copy.name

                def remove(name=name):
                    found = bpy.data.objects.get(name)
                    if found is not None:
                        result_copy.remove_copy(found)

                rollback.add(f"remove {name}", remove)
                copy.parent = arm_obj
                copy.matrix_parent_inverse = arm_obj.matrix_world.inverted()
                _copy_vertex_groups(copy, part["groups"])
                scene_write.armature.add_armature_modifier(copy, arm_obj, rollback)
                keys[name] = _offsets_key_on(context, copy, rows(part, offsets, False), rollback)
                copies.append(name)
            return {"meshes": copies, "offsets_keys": keys}

        def write(target):
            writable = result_copy.name_payload(
                {"armature": dict(payload["armature"]), "actions": payload["actions"]}, target
            )
            if estimated:
                writable["cameras"] = estimated_camera(
                    target, report["camera"], self._world_from_primary
                )
            return scene_write.write_character(context, target, writable, extra_writers=(rebind,))

        source, target, created = result_copy.write_onto_copy(
            context, self.source_guard, rows(primary, rest, True), write, report
        )
        core = report["report"]
        camera = "camera estimated" if estimated else "camera given"
        meshes = len(created.get("meshes", [target.name]))
        return (
            f"Limber moved '{arm_source.name}' ({meshes} mesh{'es' if meshes != 1 else ''}) to "
            f"the video as '{created['armature_object']}': {core['frames']} frames, global scale "
            f"{core['global_scale']:.3f}, mean silhouette IoU {core['mean_iou']:.3f} ({camera})"
        )


property_groups = (LIMBER_PG_transfer_settings,)
classes = property_groups + (LIMBER_OT_transfer_motion_from_video,)


def register_scene_settings():
    bpy.types.Scene.limber_transfer = bpy.props.PointerProperty(type=LIMBER_PG_transfer_settings)


def unregister_scene_settings():
    del bpy.types.Scene.limber_transfer
