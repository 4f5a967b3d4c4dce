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

Blender versions: 4.5 LTS and 5.x; the differences live in `bpy_compat`.
"""

import os

import bpy
import numpy as np
from mathutils import Matrix

try:
    from . import bpy_compat
except ImportError:  # loaded by path, outside the add-on package
    import importlib.util as _importlib_util
    import sys as _sys

    _compat_name = "limber_addon_bpy_compat"
    bpy_compat = _sys.modules.get(_compat_name)
    if bpy_compat is None:
        _spec = _importlib_util.spec_from_file_location(
            _compat_name, os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpy_compat.py")
        )
        bpy_compat = _importlib_util.module_from_spec(_spec)
        _spec.loader.exec_module(bpy_compat)
        _sys.modules[_compat_name] = bpy_compat


class PayloadError(ValueError):
    """A write-back payload that cannot be written; the message says how to fix it."""


_MAX_NAME_BYTES = 63  # Blender truncates longer ID / bone / attribute names
_MIN_BONE_LENGTH = 1e-4  # Blender deletes shorter edit bones when leaving edit mode
_FAST_WEIGHTS_MIN_CALLS = 60_000  # fewer (bone, weight) pairs: add() calls beat the node tree


# ------------------------------------------------------------- validation


def _name(value, what):
    if not isinstance(value, str) or not value:
        raise PayloadError(f"{what}: expected a non-empty string, got {value!r}")
    if len(value.encode("utf-8")) > _MAX_NAME_BYTES:
        raise PayloadError(
            f"{what}: '{value}' is longer than {_MAX_NAME_BYTES} bytes; Blender would truncate it"
        )
    return value


def _array(value, dtype, shape, what):
    """`value` as a C-contiguous array of `dtype`; `shape` entries None match any size."""
    try:
        array = np.ascontiguousarray(np.asarray(value), dtype=dtype)
    except (TypeError, ValueError) as error:
        raise PayloadError(f"{what}: cannot convert to {np.dtype(dtype).name}: {error}") from error
    if array.ndim != len(shape) or any(
        want is not None and have != want for have, want in zip(array.shape, shape)
    ):
        wanted = "x".join("N" if s is None else str(s) for s in shape)
        raise PayloadError(f"{what}: expected shape [{wanted}], got {list(array.shape)}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        bad = int(np.argmax(~np.isfinite(array.reshape(-1))))
        raise PayloadError(f"{what}: contains NaN or infinity (first at flat index {bad})")
    return array


def _unique_names(names, what):
    seen = set()
    for name in names:
        if name in seen:
            raise PayloadError(f"{what}: name '{name}' appears twice; names must be unique")
        seen.add(name)


def _domain_size(mesh, domain, what):
    sizes = {
        "POINT": len(mesh.vertices),
        "CORNER": len(mesh.loops),
        "FACE": len(mesh.polygons),
        "EDGE": len(mesh.edges),
    }
    if domain not in sizes:
        raise PayloadError(f"{what}: unknown domain {domain!r}; use one of {sorted(sizes)}")
    return sizes[domain]


def _check_armature(spec, target_obj):
    names = [_name(n, "armature.bone_names[]") for n in spec.get("bone_names", [])]
    count = len(names)
    if count == 0:
        raise PayloadError("armature.bone_names: an armature needs at least one bone")
    _unique_names(names, "armature.bone_names")
    parents = _array(spec["parents"], np.int32, (count,), "armature.parents")
    heads = _array(spec["heads"], np.float32, (count, 3), "armature.heads")
    tails = _array(spec["tails"], np.float32, (count, 3), "armature.tails")
    rolls = _array(spec.get("rolls", np.zeros(count)), np.float32, (count,), "armature.rolls")
    deform = _array(spec.get("deform", np.ones(count, bool)), bool, (count,), "armature.deform")
    for index, parent in enumerate(parents.tolist()):
        if parent >= index or parent < -1:
            raise PayloadError(
                f"armature.parents[{index}] = {parent}: bones must be sorted parents first "
                "(parent index below the bone's own, -1 for a root)"
            )
    lengths = np.linalg.norm(tails.astype(np.float64) - heads, axis=1)
    short = np.flatnonzero(lengths < _MIN_BONE_LENGTH)
    if short.size:
        raise PayloadError(
            f"armature: bone '{names[short[0]]}' is {lengths[short[0]]:.2e} m long; bones "
            f"shorter than {_MIN_BONE_LENGTH} m are deleted by Blender, move its tail"
        )
    name = _name(spec.get("name", target_obj.name + "_rig"), "armature.name")
    return {
        "name": name,
        "bone_names": names,
        "parents": parents,
        "heads": heads,
        "tails": tails,
        "rolls": rolls,
        "deform": deform,
    }


def _check_skin(spec, mesh, target_obj, bone_names):
    if bone_names is None:
        raise PayloadError("skin: needs an 'armature' in the same payload to name its groups")
    vertex_count = len(mesh.vertices)
    indices = _array(spec["indices"], np.int64, (vertex_count, None), "skin.indices")
    weights = _array(spec["weights"], np.float32, indices.shape, "skin.weights")
    if indices.size and (indices.min() < 0 or indices.max() >= len(bone_names)):
        raise PayloadError(
            f"skin.indices: values must lie in [0, {len(bone_names)}); got "
            f"[{indices.min()}, {indices.max()}]"
        )
    if weights.size and (weights.min() < 0.0 or weights.max() > 1.0):
        raise PayloadError("skin.weights: weights must lie in [0, 1]")
    for name in bone_names:
        if name in target_obj.vertex_groups:
            raise PayloadError(
                f"skin: '{target_obj.name}' already has a vertex group '{name}'; remove it "
                "or rename the bone"
            )
    # One entry per (vertex, bone); a bone listed twice for a vertex would be
    # ambiguous, so reject it.
    if indices.shape[1] > 1:
        sorted_rows = np.sort(np.where(weights > 0, indices, -1 - np.arange(indices.shape[1])), 1)
        if np.any(sorted_rows[:, 1:] == sorted_rows[:, :-1]):
            raise PayloadError("skin.indices: a vertex lists the same bone twice with weight > 0")
    keep = weights.reshape(-1) > 0.0
    return {
        "vertex": np.repeat(np.arange(vertex_count, dtype=np.int64), indices.shape[1])[keep],
        "bone": indices.reshape(-1)[keep],
        "weight": weights.reshape(-1)[keep],
    }


def _check_action(spec, bone_names, what):
    if bone_names is None:
        raise PayloadError(f"{what}: needs an 'armature' in the same payload")
    count = len(bone_names)
    name = _name(spec.get("name"), f"{what}.name")
    fps = float(spec.get("fps", 0.0))
    if not np.isfinite(fps) or fps <= 0.0:
        raise PayloadError(f"{what}.fps: must be a positive number of frames per second")
    channels = {}
    frames = None
    for channel, width in (("rotation_quaternion", 4), ("location", 3), ("scale", 3)):
        if channel not in spec or spec[channel] is None:
            continue
        array = _array(spec[channel], np.float32, (None, count, width), f"{what}.{channel}")
        if frames is not None and array.shape[0] != frames:
            raise PayloadError(f"{what}.{channel}: {array.shape[0]} frames, others have {frames}")
        frames = array.shape[0]
        channels[channel] = array
    if not channels or frames == 0:
        raise PayloadError(f"{what}: give at least one frame of rotation_quaternion, location or scale")
    return {
        "name": name,
        "fps": fps,
        "frame_start": float(spec.get("frame_start", 1.0)),
        "channels": channels,
        "frames": frames,
    }


def _check_shape_keys(spec, mesh):
    names = [_name(n, "shape_keys.names[]") for n in spec.get("names", [])]
    _unique_names(names, "shape_keys.names")
    vertex_count = len(mesh.vertices)
    deltas = _array(spec["deltas"], np.float32, (len(names), vertex_count, 3), "shape_keys.deltas")
    existing = mesh.shape_keys.key_blocks if mesh.shape_keys is not None else {}
    for name in names:
        if name in existing or (mesh.shape_keys is None and name == "Basis"):
            raise PayloadError(f"shape_keys: the mesh already has a shape key '{name}'")
    animation = None
    if spec.get("animation") is not None:
        anim = spec["animation"]
        fps = float(anim.get("fps", 0.0))
        if not np.isfinite(fps) or fps <= 0.0:
            raise PayloadError("shape_keys.animation.fps: must be positive")
        values = _array(anim["values"], np.float32, (None, len(names)), "shape_keys.animation.values")
        if values.shape[0] == 0:
            raise PayloadError("shape_keys.animation.values: needs at least one frame")
        animation = {
            "name": _name(anim.get("name", mesh.name + "_shapes"), "shape_keys.animation.name"),
            "fps": fps,
            "frame_start": float(anim.get("frame_start", 1.0)),
            "values": values,
        }
    return {"names": names, "deltas": deltas, "animation": animation}


def _check_attributes(items, mesh, kind):
    checked = []
    taken = set(a.name for a in mesh.attributes)
    for position, item in enumerate(items):
        what = f"{kind}[{position}]"
        name = _name(item.get("name"), f"{what}.name")
        if name in taken:
            raise PayloadError(f"{what}: the mesh already has an attribute '{name}'")
        taken.add(name)
        domain = item.get("domain", "POINT")
        allowed = {"POINT", "CORNER"} if kind == "colors" else {"POINT", "FACE", "CORNER"}
        if domain not in allowed:
            raise PayloadError(f"{what}.domain: {domain!r}; use one of {sorted(allowed)}")
        size = _domain_size(mesh, domain, what)
        if kind == "colors":
            data = _array(item["data"], np.float32, (size, 4), f"{what}.data")
        else:
            raw = np.asarray(item["data"])
            if raw.dtype.kind not in "iu" or (
                raw.size and (raw.min() < np.iinfo(np.int32).min or raw.max() > np.iinfo(np.int32).max)
            ):
                raise PayloadError(f"{what}.data: needs integers that fit int32, got {raw.dtype}")
            data = _array(raw, np.int32, (size,), f"{what}.data")
        checked.append({"name": name, "domain": domain, "data": data})
    return checked


def _check_point_clouds(items):
    checked = []
    for position, item in enumerate(items):
        what = f"point_clouds[{position}]"
        name = _name(item.get("name"), f"{what}.name")
        points = _array(item["positions"], np.float32, (None, 3), f"{what}.positions")
        colors = None
        if item.get("colors") is not None:
            colors = _array(item["colors"], np.float32, (len(points), 4), f"{what}.colors")
        checked.append({"name": name, "positions": points, "colors": colors})
    return checked


def _check_freestyle_edges(value, mesh):
    """Vertex pairs -> indices of existing mesh edges (any vertex order)."""
    pairs = _array(value, np.int64, (None, 2), "freestyle_edges")
    vertex_count = len(mesh.vertices)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= vertex_count):
        raise PayloadError(
            f"freestyle_edges: vertex indices must lie in [0, {vertex_count}); got "
            f"[{pairs.min()}, {pairs.max()}]"
        )
    existing = mesh.attributes.get(_FREESTYLE_EDGE_ATTRIBUTE)
    if existing is not None and (existing.domain, existing.data_type) != ("EDGE", "BOOLEAN"):
        raise PayloadError(
            f"freestyle_edges: the mesh has an attribute '{_FREESTYLE_EDGE_ATTRIBUTE}' on "
            f"{existing.domain} of type {existing.data_type}; Blender's edge marks need a "
            "BOOLEAN EDGE attribute, remove or rename it"
        )
    edge_count = len(mesh.edges)
    edge_vertices = np.empty(edge_count * 2, dtype=np.int32)
    if edge_count:
        mesh.edges.foreach_get("vertices", edge_vertices)
    edge_vertices = edge_vertices.reshape(-1, 2).astype(np.int64)
    edge_keys = np.minimum(edge_vertices[:, 0], edge_vertices[:, 1]) * vertex_count + np.maximum(
        edge_vertices[:, 0], edge_vertices[:, 1]
    )
    order = np.argsort(edge_keys, kind="stable")
    sorted_keys = edge_keys[order]
    keys = np.minimum(pairs[:, 0], pairs[:, 1]) * vertex_count + np.maximum(pairs[:, 0], pairs[:, 1])
    slots = np.searchsorted(sorted_keys, keys)
    found = slots < len(sorted_keys)
    found[found] = sorted_keys[slots[found]] == keys[found]
    if not np.all(found):
        first = int(np.argmin(found))
        raise PayloadError(
            f"freestyle_edges[{first}] = {pairs[first].tolist()}: the mesh has no edge between "
            "these vertices; give pairs of vertices joined by an edge"
        )
    return np.unique(order[slots]) if keys.size else np.zeros(0, dtype=np.int64)


def _check_matrix(value, what):
    matrix = _array(value, np.float64, (4, 4), what)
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


def _check_cameras(spec):
    if not isinstance(spec, dict):
        raise PayloadError("cameras: expected {'collection': name, 'items': [...]}")
    collection = _name(spec.get("collection"), "cameras.collection")
    if collection in bpy.data.collections:
        raise PayloadError(f"cameras.collection: a collection named '{collection}' already exists")
    items = []
    for position, item in enumerate(spec.get("items") or []):
        what = f"cameras.items[{position}]"
        name = _name(item.get("name"), f"{what}.name")
        properties = item.get("properties") or {}
        if not isinstance(properties, dict) or not all(isinstance(k, str) for k in properties):
            raise PayloadError(f"{what}.properties: expected a dict of custom properties by name")
        items.append(
            {"name": name, "camera": _check_camera(item.get("camera"), f"{what}.camera"),
             "properties": dict(properties)}
        )
    if not items:
        raise PayloadError("cameras.items: give at least one camera")
    _unique_names([i["name"] for i in items], "cameras.items")
    for item in items:
        if item["name"] in bpy.data.objects:
            raise PayloadError(f"cameras.items: an object named '{item['name']}' already exists")
    return {"collection": collection, "items": items}


_KNOWN_KEYS = {"armature", "skin", "actions", "shape_keys", "colors", "int_attributes", "point_clouds",
               "freestyle_edges", "cameras"}
_FREESTYLE_EDGE_ATTRIBUTE = "freestyle_edge"  # where Blender 4.x / 5.x keep Mark Freestyle Edge


def validate_payload(target_obj, payload):
    """Check a payload against the target and return it in final dtypes.

    Raises PayloadError naming the first problem. Creates nothing.
    """
    if target_obj is None or target_obj.type != "MESH":
        kind = None if target_obj is None else target_obj.type
        raise PayloadError(f"write_character: the target must be a mesh object, got {kind}")
    if not isinstance(payload, dict):
        raise PayloadError("write_character: payload must be a dict")
    unknown = set(payload) - _KNOWN_KEYS
    if unknown:
        raise PayloadError(
            f"write_character: unknown payload keys {sorted(unknown)}; known: {sorted(_KNOWN_KEYS)}"
        )
    mesh = target_obj.data
    plan = {}
    bone_names = None
    if payload.get("armature") is not None:
        plan["armature"] = _check_armature(payload["armature"], target_obj)
        bone_names = plan["armature"]["bone_names"]
    if payload.get("skin") is not None:
        plan["skin"] = _check_skin(payload["skin"], mesh, target_obj, bone_names)
    actions = [
        _check_action(spec, bone_names, f"actions[{i}]")
        for i, spec in enumerate(payload.get("actions") or [])
    ]
    action_names = [a["name"] for a in actions]
    if payload.get("shape_keys") is not None and payload["shape_keys"].get("animation") is not None:
        action_names.append(payload["shape_keys"]["animation"].get("name", mesh.name + "_shapes"))
    _unique_names(action_names, "actions + shape_keys.animation")
    for name in action_names:
        if name in bpy.data.actions:
            raise PayloadError(
                f"write_character: an action named '{name}' already exists; choose another name"
            )
    if actions:
        plan["actions"] = actions
    if payload.get("shape_keys") is not None:
        plan["shape_keys"] = _check_shape_keys(payload["shape_keys"], mesh)
    colors = _check_attributes(payload.get("colors") or [], mesh, "colors")
    ints = _check_attributes(payload.get("int_attributes") or [], mesh, "int_attributes")
    _unique_names([c["name"] for c in colors + ints], "colors + int_attributes")
    plan["colors"], plan["int_attributes"] = colors, ints
    plan["point_clouds"] = _check_point_clouds(payload.get("point_clouds") or [])
    if plan["point_clouds"] and "POINTCLOUD" not in bpy_compat.convert_targets():
        raise PayloadError("point_clouds: this Blender cannot convert meshes to point clouds")
    if payload.get("freestyle_edges") is not None:
        plan["freestyle_edges"] = _check_freestyle_edges(payload["freestyle_edges"], mesh)
    if payload.get("cameras") is not None:
        plan["cameras"] = _check_cameras(payload["cameras"])
        taken = {c["name"] for c in plan["point_clouds"]}
        clash = [i["name"] for i in plan["cameras"]["items"] if i["name"] in taken]
        if clash:
            raise PayloadError(f"cameras.items: '{clash[0]}' is also a point cloud's name")
    return plan


# ---------------------------------------------------------------- rollback


class _Rollback:
    """Undo actions registered as data is created, run newest first on failure."""

    def __init__(self):
        self._steps = []

    def add(self, description, undo):
        self._steps.append((description, undo))

    def remove_id(self, collection, datablock):
        pointer = datablock.as_pointer()

        def undo():
            # Look the datablock up again: removing an owner may have freed it.
            for candidate in collection:
                if candidate.as_pointer() == pointer:
                    collection.remove(candidate)
                    return

        self.add(f"remove {datablock.name}", undo)

    def run(self):
        failures = []
        for description, undo in reversed(self._steps):
            try:
                undo()
            except Exception as error:  # keep undoing the rest
                failures.append(f"{description}: {error}")
        self._steps.clear()
        return failures


# --------------------------------------------------------- mode / selection


class _UiState:
    """Mode, active object and selection, saved so they can be put back."""

    def __init__(self, context):
        view_layer = context.view_layer
        self.view_layer = view_layer
        self.active = view_layer.objects.active
        self.mode = self.active.mode if self.active is not None else "OBJECT"
        self.selected = [o for o in view_layer.objects if o.select_get(view_layer=view_layer)]

    def restore(self):
        view_layer = self.view_layer
        if bpy.context.mode != "OBJECT" and view_layer.objects.active is not None:
            bpy.ops.object.mode_set(mode="OBJECT")
        alive = {o.as_pointer() for o in bpy.data.objects}
        for obj in view_layer.objects:
            obj.select_set(False, view_layer=view_layer)
        for obj in self.selected:
            if obj.as_pointer() in alive and view_layer.objects.get(obj.name) is not None:
                obj.select_set(True, view_layer=view_layer)
        active = self.active
        if active is not None and active.as_pointer() in alive and view_layer.objects.get(active.name) is not None:
            view_layer.objects.active = active
            if self.mode != "OBJECT":
                bpy.ops.object.mode_set(mode=self.mode)
        else:
            view_layer.objects.active = None


def _make_active(context, obj):
    view_layer = context.view_layer
    for other in view_layer.objects:
        if other.select_get(view_layer=view_layer):
            other.select_set(False, view_layer=view_layer)
    obj.select_set(True, view_layer=view_layer)
    view_layer.objects.active = obj


# ----------------------------------------------------------------- writers


def _collection_for(context, target_obj):
    """The target's first collection in this scene (new objects go beside it)."""
    scene_collection = context.scene.collection
    in_scene = set(c.as_pointer() for c in scene_collection.children_recursive)
    for collection in target_obj.users_collection:
        if collection == scene_collection or collection.as_pointer() in in_scene:
            return collection
    return scene_collection


def _write_armature(context, target_obj, spec, rollback):
    data = bpy.data.armatures.new(spec["name"])
    rollback.remove_id(bpy.data.armatures, data)
    arm_obj = bpy.data.objects.new(spec["name"], data)
    rollback.remove_id(bpy.data.objects, arm_obj)
    _collection_for(context, target_obj).objects.link(arm_obj)
    arm_obj.matrix_world = target_obj.matrix_world.copy()
    context.view_layer.update()  # resync so the new object can become active

    _make_active(context, arm_obj)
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


def _add_armature_modifier(target_obj, arm_obj, rollback):
    """Armature modifier at the top of the stack, deforming by vertex groups."""
    modifier = target_obj.modifiers.new("Armature", "ARMATURE")
    modifier_name = modifier.name

    def remove_modifier():
        found = target_obj.modifiers.get(modifier_name)
        if found is not None:
            target_obj.modifiers.remove(found)

    rollback.add("remove Armature modifier", remove_modifier)
    modifier.object = arm_obj
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False
    bpy_compat.move_modifier_first(target_obj, modifier)
    return modifier_name


def _pair_keys(skin):
    """One int64 per (bone, weight): bone in the high bits, the weight's float32
    bits below. Weights are positive, so the key orders by bone, then weight."""
    weight_bits = skin["weight"].astype(np.float32).view(np.uint32).astype(np.int64)
    return (skin["bone"].astype(np.int64) << 32) | weight_bits


def _weights_by_add(target_obj, groups, skin):
    """Reference path: one `VertexGroup.add` call per (bone, distinct weight)."""
    keys = _pair_keys(skin)
    if keys.size == 0:
        return
    # Stable sort keeps vertices ascending inside each (bone, weight) run.
    order = np.argsort(keys, kind="stable")
    keys, vertices = keys[order], skin["vertex"][order]
    bones, weights = skin["bone"][order], skin["weight"][order]
    breaks = np.flatnonzero(np.diff(keys) != 0) + 1
    starts = np.concatenate(([0], breaks)).tolist()
    ends = np.concatenate((breaks, [keys.size])).tolist()
    vertex_list = vertices.tolist()
    bone_list, weight_list = bones.tolist(), weights.tolist()
    for start, end in zip(starts, ends):
        groups[bone_list[start]].add(vertex_list[start:end], weight_list[start], "REPLACE")


def _weights_by_nodes(context, target_obj, bone_names, skin, rollback):
    """Fast path: dense float attributes -> geometry nodes -> applied modifier.

    A Store Named Attribute node that writes to an existing vertex group's
    name writes into that group (zero weights add no membership, like add()),
    and applying the modifier keeps the result. Blender refuses to apply such
    a modifier on meshes with shape keys or shared data, so the caller only
    takes this path when neither holds. Gives the same groups as
    `_weights_by_add` (tests check both agree).
    """
    mesh = target_obj.data
    vertex_count = len(mesh.vertices)
    prefix = "__limber_w_"
    tree = bpy.data.node_groups.new(prefix + "writer", "GeometryNodeTree")
    rollback.remove_id(bpy.data.node_groups, tree)
    temporary = []

    def drop_attributes():
        for name in temporary:
            attribute = mesh.attributes.get(name)
            if attribute is not None:
                mesh.attributes.remove(attribute)

    rollback.add("remove temporary weight attributes", drop_attributes)
    order = np.argsort(skin["bone"], kind="stable")
    bones, vertices, weights = skin["bone"][order], skin["vertex"][order], skin["weight"][order]
    breaks = np.flatnonzero(np.diff(bones) != 0) + 1
    starts = np.concatenate(([0], breaks)).tolist()
    ends = np.concatenate((breaks, [bones.size])).tolist()
    used = [int(bones[start]) for start in starts]
    column = np.zeros(vertex_count, dtype=np.float32)
    for bone, start, end in zip(used, starts, ends):
        column.fill(0.0)
        column[vertices[start:end]] = weights[start:end]
        attribute = mesh.attributes.new(f"{prefix}{bone}", "FLOAT", "POINT")
        temporary.append(attribute.name)
        attribute.data.foreach_set("value", column)

    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    group_in = tree.nodes.new("NodeGroupInput")
    group_out = tree.nodes.new("NodeGroupOutput")
    geometry = group_in.outputs[0]
    for bone in used:
        read = tree.nodes.new("GeometryNodeInputNamedAttribute")
        read.data_type = "FLOAT"
        read.inputs["Name"].default_value = f"{prefix}{bone}"
        store = tree.nodes.new("GeometryNodeStoreNamedAttribute")
        store.data_type = "FLOAT"
        store.domain = "POINT"
        store.inputs["Name"].default_value = bone_names[bone]
        tree.links.new(geometry, store.inputs["Geometry"])
        tree.links.new(read.outputs["Attribute"], store.inputs["Value"])
        geometry = store.outputs["Geometry"]
    tree.links.new(geometry, group_out.inputs[0])

    modifier = target_obj.modifiers.new(prefix + "mod", "NODES")
    modifier_name = modifier.name

    def remove_modifier():
        found = target_obj.modifiers.get(modifier_name)
        if found is not None:
            target_obj.modifiers.remove(found)

    rollback.add("remove temporary weight modifier", remove_modifier)
    # Hidden from the viewport so the depsgraph updates around the operator
    # do not evaluate it; modifier_apply still evaluates it once.
    modifier.show_viewport = False
    modifier.node_group = tree
    _make_active(context, target_obj)
    with context.temp_override(object=target_obj, active_object=target_obj):
        result = bpy.ops.object.modifier_apply(modifier=modifier_name)
    if "FINISHED" not in result:
        raise RuntimeError(f"applying the weight node tree on '{target_obj.name}' failed")
    drop_attributes()
    bpy.data.node_groups.remove(tree)


def _write_weights(context, target_obj, bone_names, skin, rollback, force_path=None):
    groups = []
    created_names = []

    def remove_groups():
        for name in reversed(created_names):
            group = target_obj.vertex_groups.get(name)
            if group is not None:
                target_obj.vertex_groups.remove(group)

    rollback.add("remove vertex groups", remove_groups)
    for name in bone_names:
        group = target_obj.vertex_groups.new(name=name)
        created_names.append(group.name)
        groups.append(group)
    keys = np.sort(_pair_keys(skin))
    distinct = int(np.count_nonzero(np.diff(keys))) + 1 if keys.size else 0
    mesh = target_obj.data
    nodes_possible = mesh.shape_keys is None and mesh.users == 1
    path = force_path or (
        "nodes" if nodes_possible and distinct >= _FAST_WEIGHTS_MIN_CALLS else "add"
    )
    if path == "nodes" and not nodes_possible:
        raise PayloadError("skin: the node path needs a single-user mesh without shape keys")
    if path == "nodes":
        _weights_by_nodes(context, target_obj, bone_names, skin, rollback)
    else:
        _weights_by_add(target_obj, groups, skin)
    return created_names


def _new_action(name, rollback):
    action = bpy.data.actions.new(name)
    rollback.remove_id(bpy.data.actions, action)
    if action.name != name:
        raise PayloadError(f"an action named '{name}' already exists; choose another name")
    return action


def _fill_fcurves(action, slot, curves, frames_axis, interpolation):
    """Write keyframes in bulk: curves is [(data_path, index, group, values f32[F])]."""
    layer = action.layers.new("Layer")
    strip = layer.strips.new(type="KEYFRAME")
    channelbag = strip.channelbag(slot, ensure=True)
    groups = {}
    count = len(frames_axis)
    co = np.empty((count, 2), dtype=np.float32)
    co[:, 0] = frames_axis
    codes = np.full(count, interpolation, dtype=np.int32)
    for data_path, index, group, values in curves:
        fcurve = bpy_compat.new_fcurve(channelbag, data_path, index, group, groups)
        points = fcurve.keyframe_points
        points.add(count)
        co[:, 1] = values
        points.foreach_set("co", co.reshape(-1))
        points.foreach_set("interpolation", codes)
        fcurve.update()


def _frames_axis(scene, fps, frame_start, count):
    scene_fps = scene.render.fps / scene.render.fps_base
    return (frame_start + np.arange(count, dtype=np.float64) * (scene_fps / fps)).astype(np.float32)


def _write_actions(context, arm_obj, bone_names, actions, rollback):
    names = []
    linear = bpy_compat.interpolation_code("LINEAR")
    animation = arm_obj.animation_data_create()
    for position, spec in enumerate(actions):
        action = _new_action(spec["name"], rollback)
        slot = action.slots.new(id_type="OBJECT", name=arm_obj.name)
        frames = _frames_axis(context.scene, spec["fps"], spec["frame_start"], spec["frames"])
        curves = []
        for bone_index, bone in enumerate(bone_names):
            for channel, values in spec["channels"].items():
                path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{channel}'
                for component in range(values.shape[2]):
                    curves.append((path, component, bone, values[:, bone_index, component]))
        _fill_fcurves(action, slot, curves, frames, linear)
        action.use_frame_range = True
        action.frame_start = float(frames[0])
        action.frame_end = float(frames[-1]) if len(frames) > 1 else float(frames[0]) + 1.0
        action["limber_fps"] = spec["fps"]
        if position == 0:
            animation.action = action
            animation.action_slot = slot
        else:
            track = animation.nla_tracks.new()
            track.name = "[Action Stash]"
            track.mute = True
            nla_strip = track.strips.new(action.name, int(round(frames[0])), action)
            if hasattr(nla_strip, "action_slot"):
                nla_strip.action_slot = slot
        names.append(action.name)
    if arm_obj.data.bones:
        for pose_bone in arm_obj.pose.bones:
            pose_bone.rotation_mode = "QUATERNION"
    return names


def _write_shape_keys(context, target_obj, spec, rollback):
    mesh = target_obj.data
    created_key = mesh.shape_keys is None
    created_blocks = []

    def remove_keys():
        key = mesh.shape_keys
        if key is None:
            return
        if created_key:
            # Removes every block and the Key datablock itself.
            target_obj.shape_key_clear()
            return
        for name in reversed(created_blocks):
            block = key.key_blocks.get(name)
            if block is not None:
                target_obj.shape_key_remove(block)

    rollback.add("remove shape keys", remove_keys)
    if created_key:
        basis = target_obj.shape_key_add(name="Basis", from_mix=False)
        basis.value = 0.0
    key = mesh.shape_keys
    reference = key.reference_key
    vertex_count = len(mesh.vertices)
    base = np.empty(vertex_count * 3, dtype=np.float32)
    bpy_compat.shape_key_points(reference).foreach_get("co", base)
    for index, name in enumerate(spec["names"]):
        block = target_obj.shape_key_add(name=name, from_mix=False)
        created_blocks.append(block.name)
        block.value = 0.0  # 5.0 starts new keys at 1.0
        block.relative_key = reference
        bpy_compat.shape_key_points(block).foreach_set(
            "co", (base + spec["deltas"][index].reshape(-1)).astype(np.float32)
        )
    mesh.update()
    action_name = None
    animation = spec["animation"]
    if animation is not None:
        had_animation = key.animation_data is not None
        previous = key.animation_data.action if had_animation else None
        previous_slot = key.animation_data.action_slot if had_animation else None

        def restore_key_animation():
            current_key = mesh.shape_keys
            if current_key is None or current_key.animation_data is None:
                return
            if had_animation:
                current_key.animation_data.action = previous
                if previous is not None:
                    current_key.animation_data.action_slot = previous_slot
            else:
                current_key.animation_data_clear()

        rollback.add("restore shape-key animation", restore_key_animation)
        action = _new_action(animation["name"], rollback)
        slot = action.slots.new(id_type="KEY", name=key.name)
        frames = _frames_axis(
            context.scene, animation["fps"], animation["frame_start"], animation["values"].shape[0]
        )
        curves = [
            (f'key_blocks["{bpy.utils.escape_identifier(name)}"].value', 0, "Shape Keys",
             animation["values"][:, index])
            for index, name in enumerate(created_blocks)
        ]
        _fill_fcurves(action, slot, curves, frames, bpy_compat.interpolation_code("LINEAR"))
        action["limber_fps"] = animation["fps"]
        key_animation = key.animation_data_create()
        key_animation.action = action
        key_animation.action_slot = slot
        action_name = action.name
    return created_blocks, action_name


def _write_attributes(target_obj, items, kind, rollback):
    mesh = target_obj.data
    created = []

    def remove_attributes():
        for name in reversed(created):
            attribute = mesh.attributes.get(name)
            if attribute is not None:
                mesh.attributes.remove(attribute)

    rollback.add(f"remove {kind}", remove_attributes)
    for item in items:
        if kind == "colors":
            attribute = mesh.color_attributes.new(item["name"], "FLOAT_COLOR", item["domain"])
            created.append(attribute.name)
            attribute.data.foreach_set("color", item["data"].reshape(-1))
        else:
            attribute = mesh.attributes.new(item["name"], "INT", item["domain"])
            created.append(attribute.name)
            attribute.data.foreach_set("value", item["data"])
    return created


def _write_point_cloud(context, target_obj, spec, rollback):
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
    _collection_for(context, target_obj).objects.link(obj)
    # Positions are in the target's space: parent with an identity inverse.
    obj.parent = target_obj
    obj.matrix_parent_inverse = Matrix.Identity(4)
    context.view_layer.update()  # resync so the new object can become active
    _make_active(context, obj)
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


def _write_freestyle_edges(target_obj, edge_indices, rollback):
    """Marks edges for Freestyle's "edge mark" selection (Blender's own
    BOOLEAN EDGE attribute, the one Mark Freestyle Edge writes); marks
    already there stay."""
    mesh = target_obj.data
    attribute = mesh.attributes.get(_FREESTYLE_EDGE_ATTRIBUTE)
    marks = np.zeros(len(mesh.edges), dtype=bool)
    if attribute is None:
        def remove_marks():
            found = mesh.attributes.get(_FREESTYLE_EDGE_ATTRIBUTE)
            if found is not None:
                mesh.attributes.remove(found)

        rollback.add("remove freestyle edge marks", remove_marks)
        attribute = mesh.attributes.new(_FREESTYLE_EDGE_ATTRIBUTE, "BOOLEAN", "EDGE")
    else:
        attribute.data.foreach_get("value", marks)
        previous = marks.copy()

        def restore_marks():
            found = mesh.attributes.get(_FREESTYLE_EDGE_ATTRIBUTE)
            if found is not None:
                found.data.foreach_set("value", previous)

        rollback.add("restore freestyle edge marks", restore_marks)
    marks[edge_indices] = True
    attribute.data.foreach_set("value", marks)
    return int(np.count_nonzero(marks))


def _write_cameras(context, target_obj, spec, rollback):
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
    see `_Rollback.add` / `remove_id`); their returned dicts join `created`.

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
    ui_state = _UiState(context)
    if context.mode != "OBJECT":
        # Flush edit-mode changes so validation sees the mesh as it is.
        bpy.ops.object.mode_set(mode="OBJECT")
    try:
        plan = validate_payload(target_obj, payload)
    except BaseException:
        ui_state.restore()
        raise
    rollback = _Rollback()
    created = {}
    try:
        arm_obj = None
        if "armature" in plan:
            arm_obj = _write_armature(context, target_obj, plan["armature"], rollback)
            created["armature_object"] = arm_obj.name
            created["armature"] = arm_obj.data.name
        if "skin" in plan:
            # Weights before the modifier: the node path then evaluates no deform.
            created["vertex_groups"] = _write_weights(
                context, target_obj, plan["armature"]["bone_names"], plan["skin"], rollback,
                _weights_path,
            )
        if arm_obj is not None:
            created["modifier"] = _add_armature_modifier(target_obj, arm_obj, rollback)
        if "actions" in plan:
            created["actions"] = _write_actions(
                context, arm_obj, plan["armature"]["bone_names"], plan["actions"], rollback
            )
        if "shape_keys" in plan:
            blocks, action_name = _write_shape_keys(context, target_obj, plan["shape_keys"], rollback)
            created["shape_keys"] = blocks
            if action_name is not None:
                created["shape_key_action"] = action_name
        if plan["colors"]:
            created["colors"] = _write_attributes(target_obj, plan["colors"], "colors", rollback)
        if plan["int_attributes"]:
            created["int_attributes"] = _write_attributes(
                target_obj, plan["int_attributes"], "int_attributes", rollback
            )
        if plan["point_clouds"]:
            created["point_clouds"] = [
                _write_point_cloud(context, target_obj, spec, rollback)
                for spec in plan["point_clouds"]
            ]
        if "freestyle_edges" in plan:
            created["freestyle_edges"] = _write_freestyle_edges(
                target_obj, plan["freestyle_edges"], rollback
            )
        if "cameras" in plan:
            created["cameras"] = _write_cameras(context, target_obj, plan["cameras"], rollback)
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
