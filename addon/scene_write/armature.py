"""Armature: the armature object and its bones, the target parented to it,
and the Armature modifier that deforms the target."""

import bpy
import numpy as np

from .checks import PayloadError, as_array, check_name, check_unique
from .compat import bpy_compat
from .scene_state import collection_for, make_active, new_modifier

MIN_BONE_LENGTH = 1e-4  # Blender deletes shorter edit bones when leaving edit mode


def check_armature(spec, target_obj):
    names = [check_name(n, "armature.bone_names[]") for n in spec.get("bone_names", [])]
    count = len(names)
    if count == 0:
        raise PayloadError("armature.bone_names: an armature needs at least one bone")
    check_unique(names, "armature.bone_names")
    parents = as_array(spec["parents"], np.int32, (count,), "armature.parents")
    heads = as_array(spec["heads"], np.float32, (count, 3), "armature.heads")
    tails = as_array(spec["tails"], np.float32, (count, 3), "armature.tails")
    rolls = as_array(spec.get("rolls", np.zeros(count)), np.float32, (count,), "armature.rolls")
    deform = as_array(spec.get("deform", np.ones(count, bool)), bool, (count,), "armature.deform")
    for index, parent in enumerate(parents.tolist()):
        if parent >= index or parent < -1:
            raise PayloadError(
                f"armature.parents[{index}] = {parent}: bones must be sorted parents first "
                "(parent index below the bone's own, -1 for a root)"
            )
    lengths = np.linalg.norm(tails.astype(np.float64) - heads, axis=1)
    short = np.flatnonzero(lengths < MIN_BONE_LENGTH)
    if short.size:
        raise PayloadError(
            f"armature: bone '{names[short[0]]}' is {lengths[short[0]]:.2e} m long; bones "
            f"shorter than {MIN_BONE_LENGTH} m are deleted by Blender, move its tail"
        )
    name = check_name(spec.get("name", target_obj.name + "_rig"), "armature.name")
    return {
        "name": name,
        "bone_names": names,
        "parents": parents,
        "heads": heads,
        "tails": tails,
        "rolls": rolls,
        "deform": deform,
    }


def write_armature(context, target_obj, spec, rollback):
    data = bpy.data.armatures.new(spec["name"])
    rollback.remove_id(bpy.data.armatures, data)
    arm_obj = bpy.data.objects.new(spec["name"], data)
    rollback.remove_id(bpy.data.objects, arm_obj)
    collection_for(context, target_obj).objects.link(arm_obj)
    arm_obj.matrix_world = target_obj.matrix_world.copy()
    context.view_layer.update()  # resync so the new object can become active

    make_active(context, arm_obj)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        edit_bones = data.edit_bones
        created = []
        heads, tails = spec["heads"].tolist(), spec["tails"].tolist()
        rolls, deform = spec["rolls"].tolist(), spec["deform"].tolist()
        for index, name in enumerate(spec["bone_names"]):
            bone = edit_bones.new(name)
            bone.head = heads[index]
            bone.tail = tails[index]
            bone.roll = rolls[index]
            bone.use_deform = bool(deform[index])
            parent = int(spec["parents"][index])
            if parent >= 0:
                bone.parent = created[parent]
                bone.use_connect = False
            created.append(bone)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    names = [bone.name for bone in data.bones]
    if sorted(names) != sorted(spec["bone_names"]):
        raise PayloadError(f"armature: Blender renamed or dropped bones: {names}")

    # Parent the target to the armature without moving it: its world matrix
    # stays parent_world @ parent_inverse @ basis with the new parent.
    old_parent, old_type = target_obj.parent, target_obj.parent_type
    old_inverse = target_obj.matrix_parent_inverse.copy()
    old_parent_bone = target_obj.parent_bone
    old_world_from_parent_space = (
        old_parent.matrix_world @ old_inverse if old_parent is not None else old_inverse
    )

    def unparent():
        target_obj.parent = old_parent
        target_obj.parent_type = old_type
        if old_parent_bone:
            target_obj.parent_bone = old_parent_bone
        target_obj.matrix_parent_inverse = old_inverse

    rollback.add("restore target parent", unparent)
    target_obj.parent = arm_obj
    target_obj.parent_type = "OBJECT"
    target_obj.matrix_parent_inverse = arm_obj.matrix_world.inverted() @ old_world_from_parent_space

    return arm_obj


def add_armature_modifier(target_obj, arm_obj, rollback):
    """Armature modifier at the top of the stack, deforming by vertex groups."""
    modifier = new_modifier(target_obj, "Armature", "ARMATURE", rollback, "remove Armature modifier")
    modifier.object = arm_obj
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False
    # Read before the move: a modifier's Python reference may not survive a
    # reorder of the stack.
    name = modifier.name
    bpy_compat.move_modifier_first(target_obj, modifier)
    return name
