"""Rule 1, validate and build first: the whole payload checked against the
target, each kind by its own module, plus the checks across kinds (action
names, attribute names, camera and point-cloud names)."""

import bpy

from .actions import check_action
from .armature import check_armature
from .attributes import check_attributes
from .cameras import check_cameras
from .checks import PayloadError, check_unique
from .compat import bpy_compat
from .freestyle import check_freestyle_edges
from .point_clouds import check_point_clouds
from .shape_keys import check_shape_keys
from .skin import check_skin

KNOWN_KEYS = {"armature", "skin", "actions", "shape_keys", "colors", "int_attributes", "point_clouds",
              "freestyle_edges", "cameras"}


def validate_payload(target_obj, payload):
    """Check a payload against the target and return it in final dtypes.

    Raises PayloadError naming the first problem. Creates nothing.
    """
    if target_obj is None or target_obj.type != "MESH":
        kind = None if target_obj is None else target_obj.type
        raise PayloadError(f"write_character: the target must be a mesh object, got {kind}")
    if not isinstance(payload, dict):
        raise PayloadError("write_character: payload must be a dict")
    unknown = set(payload) - KNOWN_KEYS
    if unknown:
        raise PayloadError(
            f"write_character: unknown payload keys {sorted(unknown)}; known: {sorted(KNOWN_KEYS)}"
        )
    mesh = target_obj.data
    plan = {}
    bone_names = None
    if payload.get("armature") is not None:
        plan["armature"] = check_armature(payload["armature"], target_obj)
        bone_names = plan["armature"]["bone_names"]
    if payload.get("skin") is not None:
        plan["skin"] = check_skin(payload["skin"], mesh, target_obj, bone_names)
    actions = [
        check_action(spec, bone_names, f"actions[{i}]")
        for i, spec in enumerate(payload.get("actions") or [])
    ]
    action_names = [a["name"] for a in actions]
    if payload.get("shape_keys") is not None and payload["shape_keys"].get("animation") is not None:
        action_names.append(payload["shape_keys"]["animation"].get("name", mesh.name + "_shapes"))
    check_unique(action_names, "actions + shape_keys.animation")
    for name in action_names:
        if name in bpy.data.actions:
            raise PayloadError(
                f"write_character: an action named '{name}' already exists; choose another name"
            )
    if actions:
        plan["actions"] = actions
    if payload.get("shape_keys") is not None:
        plan["shape_keys"] = check_shape_keys(payload["shape_keys"], mesh)
    colors = check_attributes(payload.get("colors") or [], mesh, "colors")
    ints = check_attributes(payload.get("int_attributes") or [], mesh, "int_attributes")
    check_unique([c["name"] for c in colors + ints], "colors + int_attributes")
    plan["colors"], plan["int_attributes"] = colors, ints
    plan["point_clouds"] = check_point_clouds(payload.get("point_clouds") or [])
    if plan["point_clouds"] and "POINTCLOUD" not in bpy_compat.convert_targets():
        raise PayloadError("point_clouds: this Blender cannot convert meshes to point clouds")
    if payload.get("freestyle_edges") is not None:
        plan["freestyle_edges"] = check_freestyle_edges(payload["freestyle_edges"], mesh)
    if payload.get("cameras") is not None:
        plan["cameras"] = check_cameras(payload["cameras"])
        taken = {c["name"] for c in plan["point_clouds"]}
        clash = [i["name"] for i in plan["cameras"]["items"] if i["name"] in taken]
        if clash:
            raise PayloadError(f"cameras.items: '{clash[0]}' is also a point cloud's name")
    return plan
