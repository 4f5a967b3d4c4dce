"""Write arrays made by the Rust core back as native Blender data (numpy -> bpy).

`write_character` follows three rules:

1. Validate and build first. Every array is converted to its final dtype and
   shape and checked (finite, in range, sizes matching the target mesh, names
   free) before a single datablock is created, so bad input leaves the scene
   untouched.
2. All or nothing. Each creation registers how to undo itself; if anything
   raises midway, the registered removals run newest first and the error is
   re-raised, leaving the scene as it was (objects, meshes, armatures,
   actions, node trees, vertex groups, modifiers, shape keys, attributes,
   parenting, animation data, mode, selection and active object).
3. One undo step. The function pushes no undo step of its own (unless asked
   with `undo_push=True`) and every operator it calls runs nested, so the
   calling operator (`bl_options = {'REGISTER', 'UNDO'}`) records the whole
   writeback as the single memfile step Blender pushes after `execute()`.
   `bpy.ops.ed.undo` cannot run in background mode (its poll needs a window),
   so this is argued by design here and in tests/test_scene_write.py.

One module per kind of Blender data, each with its part of the payload's
check (`check_*`, creating nothing) and its writer (`write_*`):
`armature` (armature object, bones, parenting, Armature modifier), `skin`
(vertex groups), `actions`, `shape_keys`, `attributes` (colour and integer
attributes), `point_clouds`, `freestyle` (edge marks) and `cameras`; beside
them `checks` (PayloadError and the shared name / array checks, numpy
only), `validate` (the whole payload, rule 1), `rollback` (rule 2),
`scene_state` (mode and selection kept, where new objects go), `fcurves`
(slotted actions and bulk keyframes) and `compat` (`bpy_compat` as a
package sibling or by path). This module holds the entry point; it calls
each writer through its module (`armature.write_armature`, ...), so a
replaced module attribute is the one that runs.

Blender versions: 4.5 LTS and 5.x; the differences live in `bpy_compat`.
"""

import bpy

from . import actions, armature, attributes, cameras, freestyle, point_clouds, shape_keys, skin
from .checks import PayloadError
from .rollback import Rollback
from .scene_state import UiState
from .validate import validate_payload

__all__ = ["PayloadError", "validate_payload", "write_character"]


def write_character(context, target_obj, payload, undo_push=False, _weights_path=None,
                    extra_writers=()):
    """Write a payload as native Blender data on and around `target_obj`.

    `payload` keys (all optional), arrays in the target object's space:
      "armature": {"name", "bone_names", "parents" i32[B] (parents first),
        "heads" f32[B,3], "tails" f32[B,3], "rolls" f32[B], "deform" bool[B]}
        -> armature object at the target's world matrix, the target parented
        to it (world position kept) and an Armature modifier first in its stack;
      "skin": {"indices" u32[V,K], "weights" f32[V,K]} -> one vertex group per
        bone, named after it (zero weights are not members);
      "actions": [{"name", "fps", "frame_start", "rotation_quaternion"
        f32[F,B,4] (w,x,y,z), "location" f32[F,B,3], "scale" f32[F,B,3]}]
        -> slotted actions with LINEAR keys at scene frames frame_start + i *
        scene_fps / fps; the first assigned, the rest stashed on muted NLA tracks;
      "shape_keys": {"names", "deltas" f32[S,V,3], "animation": {"name",
        "fps", "frame_start", "values" f32[F,S]}} -> relative keys at value 0,
        animated through an action on the Key's own slot;
      "colors": [{"name", "domain" POINT|CORNER, "data" f32[N,4]}] (linear);
      "int_attributes": [{"name", "domain" POINT|FACE|CORNER, "data" i32[N]}];
      "point_clouds": [{"name", "positions" f32[P,3], "colors" f32[P,4]}]
        -> point-cloud objects parented to the target, colour attribute "Color";
      "freestyle_edges": i64[E,2] vertex pairs, each an existing edge ->
        Freestyle edge marks (BOOLEAN EDGE attribute "freestyle_edge");
      "cameras": {"collection": name, "items": [{"name", "camera": camera.json
        dict (DESIGN.md section 3) whose world_from_camera is in the target's
        object space, "properties": {custom property: value}}]} -> camera
        objects in a new collection under the scene's, the resolution kept as
        the camera data's "limber_resolution".

    `extra_writers`: callables `writer(context, target_obj, created, rollback)
    -> {name: created names}` run after the built-in writers inside the same
    all-or-nothing scope (they register their own undo steps on `rollback`,
    see `rollback.Rollback.add` / `remove_id`); their returned dicts join `created`.

    Returns the names of what was created: {"armature_object", "armature",
    "modifier", "vertex_groups", "actions", "shape_keys", "shape_key_action",
    "colors", "int_attributes", "point_clouds", "freestyle_edges" (marked edge
    count), "cameras" ({"collection", "objects"})} (keys only for kinds written).
    Raises PayloadError before creating anything when the payload is invalid;
    any later error removes everything created and is re-raised.
    `_weights_path` ("add" / "nodes") forces a vertex-weight path for tests.
    """
    if target_obj is None or target_obj.type != "MESH":
        validate_payload(target_obj, payload)  # raises the target error
    # Objects linked moments ago only show in the view layer after a resync.
    context.view_layer.update()
    if context.view_layer.objects.get(target_obj.name) is None:
        raise PayloadError(
            f"write_character: '{target_obj.name}' is not in the active view layer; "
            "link it to a visible collection"
        )
    ui_state = UiState(context)
    if context.mode != "OBJECT":
        # Flush edit-mode changes so validation sees the mesh as it is.
        bpy.ops.object.mode_set(mode="OBJECT")
    try:
        plan = validate_payload(target_obj, payload)
    except BaseException:
        ui_state.restore()
        raise
    rollback = Rollback()
    created = {}
    try:
        arm_obj = None
        if "armature" in plan:
            arm_obj = armature.write_armature(context, target_obj, plan["armature"], rollback)
            created["armature_object"] = arm_obj.name
            created["armature"] = arm_obj.data.name
        if "skin" in plan:
            # Weights before the modifier: the node path then evaluates no deform.
            created["vertex_groups"] = skin.write_weights(
                context, target_obj, plan["armature"]["bone_names"], plan["skin"], rollback,
                _weights_path,
            )
        if arm_obj is not None:
            created["modifier"] = armature.add_armature_modifier(target_obj, arm_obj, rollback)
        if "actions" in plan:
            created["actions"] = actions.write_actions(
                context, arm_obj, plan["armature"]["bone_names"], plan["actions"], rollback
            )
        if "shape_keys" in plan:
            blocks, action_name = shape_keys.write_shape_keys(
                context, target_obj, plan["shape_keys"], rollback
            )
            created["shape_keys"] = blocks
            if action_name is not None:
                created["shape_key_action"] = action_name
        if plan["colors"]:
            created["colors"] = attributes.write_attributes(
                target_obj, plan["colors"], "colors", rollback
            )
        if plan["int_attributes"]:
            created["int_attributes"] = attributes.write_attributes(
                target_obj, plan["int_attributes"], "int_attributes", rollback
            )
        if plan["point_clouds"]:
            created["point_clouds"] = [
                point_clouds.write_point_cloud(context, target_obj, spec, rollback)
                for spec in plan["point_clouds"]
            ]
        if "freestyle_edges" in plan:
            created["freestyle_edges"] = freestyle.write_freestyle_edges(
                target_obj, plan["freestyle_edges"], rollback
            )
        if "cameras" in plan:
            created["cameras"] = cameras.write_cameras(context, target_obj, plan["cameras"], rollback)
        for writer in extra_writers:
            created.update(writer(context, target_obj, created, rollback) or {})
        target_obj.data.update()
    except BaseException as error:
        try:
            if bpy.context.mode != "OBJECT":
                bpy.ops.object.mode_set(mode="OBJECT")
        except RuntimeError:
            pass
        failures = rollback.run()
        try:
            ui_state.restore()
        except Exception as restore_error:  # never mask the original error
            failures.append(f"restore mode and selection: {restore_error}")
        if failures:
            error.add_note("Limber could not fully undo the partial write: " + "; ".join(failures))
        raise
    ui_state.restore()
    if undo_push:
        bpy.ops.ed.undo_push(message="Limber: write character")
    return created
