"""Cameras: camera.json dicts (DESIGN.md section 3) in the target's object
space, written as camera objects in a new collection."""

import bpy
import numpy as np
from mathutils import Matrix

from .checks import PayloadError, as_array, check_name, check_unique


def _check_matrix(value, what):
    matrix = as_array(value, np.float64, (4, 4), what)
    if not np.allclose(matrix[3], (0.0, 0.0, 0.0, 1.0), atol=1e-6):
        raise PayloadError(f"{what}: the last row must be [0, 0, 0, 1], got {matrix[3].tolist()}")
    rotation = matrix[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-4) or np.linalg.det(rotation) <= 0.0:
        raise PayloadError(
            f"{what}: the upper 3x3 must be a rotation (orthonormal, determinant +1); cameras "
            "carry no scale or mirroring"
        )
    return matrix


def _check_camera(spec, what):
    """One camera.json dict (DESIGN.md section 3) in the target's object space."""
    if not isinstance(spec, dict):
        raise PayloadError(f"{what}: expected a camera.json dict, got {type(spec).__name__}")
    kind = spec.get("type")
    if kind not in ("ORTHO", "PERSP"):
        raise PayloadError(f"{what}.type: {kind!r}; use 'ORTHO' or 'PERSP'")
    resolution = spec.get("resolution")
    if isinstance(resolution, np.ndarray):
        resolution = resolution.tolist()
    if (
        not isinstance(resolution, (list, tuple))
        or len(resolution) != 2
        or not all(isinstance(v, (int, np.integer)) and 0 < v <= 65536 for v in resolution)
    ):
        raise PayloadError(f"{what}.resolution: expected [width, height] positive integers, got {resolution!r}")
    checked = {
        "type": kind,
        "resolution": [int(resolution[0]), int(resolution[1])],
        "object_from_camera": _check_matrix(spec.get("world_from_camera"), f"{what}.world_from_camera"),
        "sensor_fit": spec.get("sensor_fit", "AUTO"),
        "sensor_width_mm": float(spec.get("sensor_width_mm", 36.0)),
    }
    if checked["sensor_fit"] not in ("AUTO", "HORIZONTAL", "VERTICAL"):
        raise PayloadError(f"{what}.sensor_fit: {checked['sensor_fit']!r}; use AUTO, HORIZONTAL or VERTICAL")
    numbers = {"ORTHO": ("ortho_scale",), "PERSP": ("lens_mm",)}[kind] + ("sensor_width_mm",)
    for field in numbers:
        value = float(spec.get(field, checked.get(field, float("nan"))))
        if not np.isfinite(value) or value <= 0.0:
            raise PayloadError(f"{what}.{field}: must be a positive number for a {kind} camera")
        checked[field] = value
    return checked


def check_cameras(spec):
    if not isinstance(spec, dict):
        raise PayloadError("cameras: expected {'collection': name, 'items': [...]}")
    collection = check_name(spec.get("collection"), "cameras.collection")
    if collection in bpy.data.collections:
        raise PayloadError(f"cameras.collection: a collection named '{collection}' already exists")
    items = []
    for position, item in enumerate(spec.get("items") or []):
        what = f"cameras.items[{position}]"
        name = check_name(item.get("name"), f"{what}.name")
        properties = item.get("properties") or {}
        if not isinstance(properties, dict) or not all(isinstance(k, str) for k in properties):
            raise PayloadError(f"{what}.properties: expected a dict of custom properties by name")
        items.append(
            {"name": name, "camera": _check_camera(item.get("camera"), f"{what}.camera"),
             "properties": dict(properties)}
        )
    if not items:
        raise PayloadError("cameras.items: give at least one camera")
    check_unique([i["name"] for i in items], "cameras.items")
    for item in items:
        if item["name"] in bpy.data.objects:
            raise PayloadError(f"cameras.items: an object named '{item['name']}' already exists")
    return {"collection": collection, "items": items}


def write_cameras(context, target_obj, spec, rollback):
    """Camera objects (world = target world @ object_from_camera) in a new
    collection under the scene's. Blender renders cameras without their
    object scale, so a scaled target scales ortho_scale instead (by the
    cube root of its scale's determinant: exact for uniform scale)."""
    collection = bpy.data.collections.new(spec["collection"])
    rollback.remove_id(bpy.data.collections, collection)
    context.scene.collection.children.link(collection)
    world_from_object = np.array(target_obj.matrix_world, dtype=np.float64)
    object_scale = float(abs(np.linalg.det(world_from_object[:3, :3]))) ** (1.0 / 3.0)
    if not object_scale > 0.0:
        raise PayloadError(f"cameras: '{target_obj.name}' has a zero scale; cameras cannot be placed")
    linear = world_from_object[:3, :3] / object_scale
    names = []
    for item in spec["items"]:
        camera = item["camera"]
        data = bpy.data.cameras.new(item["name"])
        rollback.remove_id(bpy.data.cameras, data)
        data.type = camera["type"]
        data.sensor_fit = camera["sensor_fit"]
        data.sensor_width = camera["sensor_width_mm"]
        if camera["type"] == "ORTHO":
            data.ortho_scale = camera["ortho_scale"] * object_scale
        else:
            data.lens = camera["lens_mm"]
        data["limber_resolution"] = camera["resolution"]
        obj = bpy.data.objects.new(item["name"], data)
        rollback.remove_id(bpy.data.objects, obj)
        collection.objects.link(obj)
        world_from_camera = np.eye(4)
        world_from_camera[:3, :3] = linear @ camera["object_from_camera"][:3, :3]
        world_from_camera[:3, 3] = (world_from_object @ camera["object_from_camera"][:, 3])[:3]
        obj.matrix_world = Matrix(world_from_camera.tolist())
        for key, value in item["properties"].items():
            obj[key] = value
        names.append(obj.name)
    return {"collection": collection.name, "objects": names}
