"""Skin weights: one vertex group per bone, written by `VertexGroup.add`
calls or, for many distinct (bone, weight) pairs, by a temporary geometry
node tree applied as a modifier."""

import bpy
import numpy as np

from .checks import PayloadError, as_array
from .scene_state import make_active, new_modifier

FAST_WEIGHTS_MIN_CALLS = 60_000  # fewer (bone, weight) pairs: add() calls beat the node tree


def check_skin(spec, mesh, target_obj, bone_names):
    if bone_names is None:
        raise PayloadError("skin: needs an 'armature' in the same payload to name its groups")
    vertex_count = len(mesh.vertices)
    indices = as_array(spec["indices"], np.int64, (vertex_count, None), "skin.indices")
    weights = as_array(spec["weights"], np.float32, indices.shape, "skin.weights")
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

    modifier = new_modifier(target_obj, prefix + "mod", "NODES", rollback, "remove temporary weight modifier")
    # Hidden from the viewport so the depsgraph updates around the operator
    # do not evaluate it; modifier_apply still evaluates it once.
    modifier.show_viewport = False
    modifier.node_group = tree
    make_active(context, target_obj)
    with context.temp_override(object=target_obj, active_object=target_obj):
        result = bpy.ops.object.modifier_apply(modifier=modifier.name)
    if "FINISHED" not in result:
        raise RuntimeError(f"applying the weight node tree on '{target_obj.name}' failed")
    drop_attributes()
    bpy.data.node_groups.remove(tree)


def write_weights(context, target_obj, bone_names, skin, rollback, force_path=None):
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
        "nodes" if nodes_possible and distinct >= FAST_WEIGHTS_MIN_CALLS else "add"
    )
    if path == "nodes" and not nodes_possible:
        raise PayloadError("skin: the node path needs a single-user mesh without shape keys")
    if path == "nodes":
        _weights_by_nodes(context, target_obj, bone_names, skin, rollback)
    else:
        _weights_by_add(target_obj, groups, skin)
    return created_names
