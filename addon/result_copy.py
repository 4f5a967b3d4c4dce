"""Writing a job's result onto a copy of its source object.

Every Limber operator leaves the selected object as it was and writes what
the core made onto a bare copy next to it (``<name>_limber``). This module
is that convention, shared by the operators:

- `unique_name`: a free datablock name (``base``, ``base.001``, ...);
- `name_payload`: free names for every datablock a ``scene_write`` payload
  creates (armature, actions, point clouds), derived from the copy's name;
- `bare_copy`: the copy itself, with the core's positions;
- `write_onto_copy`: the whole write-back (copy, write, select, record the
  report), all or nothing: when writing fails the copy is removed again.
"""

import json

import bpy
import numpy as np

# Where the last job's result is recorded (the Last Run panel shows it;
# background scripts read it back as JSON).
LAST_REPORT = "limber_last_report"


def unique_name(collection, base):
    """`base`, or `base.001`, ... : the first name `collection` does not hold."""
    if collection.get(base) is None:
        return base
    for index in range(1, 10_000):
        name = f"{base}.{index:03d}"
        if collection.get(name) is None:
            return name
    raise ValueError(f"no free name for '{base}'")


def name_payload(payload, target):
    """Gives every datablock the payload creates a free name derived from the
    target's, so running twice never collides with the first result."""
    data = bpy.data
    if "armature" in payload:
        base = unique_name(data.objects, f"{target.name}_rig")
        payload["armature"]["name"] = unique_name(data.armatures, base)
    for action in payload.get("actions", []):
        action["name"] = unique_name(data.actions, f"{action['name']}_limber")
    animation = payload.get("shape_keys", {}).get("animation")
    if animation is not None:
        animation["name"] = unique_name(data.actions, f"{animation['name']}_limber")
    for cloud in payload.get("point_clouds", []):
        cloud["name"] = unique_name(data.objects, f"{target.name}_surface")
    return payload


def bare_copy(context, source, positions):
    """A bare copy of `source` (materials and UVs kept; no modifiers, vertex
    groups, shape keys, parent or animation) with the core's `positions`
    (f32[V,3], object space), linked to the source's collections."""
    mesh = source.data.copy()
    mesh.name = unique_name(bpy.data.meshes, f"{source.data.name}_limber")
    obj = bpy.data.objects.new(unique_name(bpy.data.objects, f"{source.name}_limber"), mesh)
    try:
        if mesh.shape_keys is not None:
            obj.shape_key_clear()
        obj.vertex_groups.clear()
        obj.modifiers.clear()
        obj.animation_data_clear()
        mesh.animation_data_clear()
        mesh.vertices.foreach_set("co", np.ascontiguousarray(positions, np.float32).reshape(-1))
        mesh.update()
        obj.matrix_world = source.matrix_world.copy()
        collections = source.users_collection or (context.scene.collection,)
        for collection in collections:
            collection.objects.link(obj)
    except Exception:
        remove_copy(obj)
        raise
    return obj


def remove_copy(obj):
    """Removes a copy made by `bare_copy` and its mesh."""
    mesh = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    bpy.data.meshes.remove(mesh)


def write_onto_copy(context, source_name, positions, write, report, error=ValueError):
    """Writes a result onto a bare copy of the object named `source_name`.

    `write(target)` writes the result onto the copy (one
    ``scene_write.write_character`` call, itself all or nothing) and returns
    its dict of created names. If it raises, the copy is removed and the
    error propagates, so the scene is as it was. Afterwards the copy is the
    only selected object and the active one, and `report` (the core's
    report dict) is recorded under ``window_manager[LAST_REPORT]`` as
    {"object", "source", "created", "report"}. `error` is the exception
    class raised when the source was removed while the job ran.

    Returns (source, target, created).
    """
    source = bpy.data.objects.get(source_name)
    if source is None:
        raise error(f"the source object '{source_name}' was removed meanwhile")
    target = bare_copy(context, source, positions)
    try:
        created = write(target)
    except Exception:
        remove_copy(target)
        raise
    for obj in context.view_layer.objects:
        obj.select_set(False)
    target.select_set(True)
    context.view_layer.objects.active = target
    context.window_manager[LAST_REPORT] = json.dumps(
        {"object": target.name, "source": source.name, "created": created, "report": report},
        default=str,
    )
    return source, target, created
