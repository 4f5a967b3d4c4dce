"""Point clouds: point-cloud objects parented to the target, with a colour
attribute "Color" (built as a mesh, then converted)."""

import bpy
import numpy as np
from mathutils import Matrix

from .checks import as_array, check_name
from .scene_state import collection_for, make_active


def check_point_clouds(items):
    checked = []
    for position, item in enumerate(items):
        what = f"point_clouds[{position}]"
        name = check_name(item.get("name"), f"{what}.name")
        points = as_array(item["positions"], np.float32, (None, 3), f"{what}.positions")
        colors = None
        if item.get("colors") is not None:
            colors = as_array(item["colors"], np.float32, (len(points), 4), f"{what}.colors")
        checked.append({"name": name, "positions": points, "colors": colors})
    return checked


def write_point_cloud(context, target_obj, spec, rollback):
    mesh = bpy.data.meshes.new(spec["name"])
    rollback.remove_id(bpy.data.meshes, mesh)
    mesh.vertices.add(len(spec["positions"]))
    mesh.vertices.foreach_set("co", spec["positions"].reshape(-1))
    if spec["colors"] is not None:
        colors = mesh.color_attributes.new("Color", "FLOAT_COLOR", "POINT")
        colors.data.foreach_set("color", spec["colors"].reshape(-1))
    mesh.update()
    obj = bpy.data.objects.new(spec["name"], mesh)
    rollback.remove_id(bpy.data.objects, obj)
    collection_for(context, target_obj).objects.link(obj)
    # Positions are in the target's space: parent with an identity inverse.
    obj.parent = target_obj
    obj.matrix_parent_inverse = Matrix.Identity(4)
    context.view_layer.update()  # resync so the new object can become active
    make_active(context, obj)
    with context.temp_override(
        active_object=obj, object=obj, selected_objects=[obj], selected_editable_objects=[obj]
    ):
        result = bpy.ops.object.convert(target="POINTCLOUD")
    if "FINISHED" not in result or obj.type != "POINTCLOUD":
        raise RuntimeError(f"converting '{obj.name}' to a point cloud failed")
    rollback.remove_id(bpy.data.pointclouds, obj.data)
    if mesh.users == 0:
        bpy.data.meshes.remove(mesh)
    return obj.name
