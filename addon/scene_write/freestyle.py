"""Freestyle edge marks: existing edges named by vertex pairs, marked in
Blender's own BOOLEAN EDGE attribute."""

import numpy as np

from .checks import PayloadError, as_array

FREESTYLE_EDGE_ATTRIBUTE = "freestyle_edge"  # where Blender 4.x / 5.x keep Mark Freestyle Edge


def check_freestyle_edges(value, mesh):
    """Vertex pairs -> indices of existing mesh edges (any vertex order)."""
    pairs = as_array(value, np.int64, (None, 2), "freestyle_edges")
    vertex_count = len(mesh.vertices)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= vertex_count):
        raise PayloadError(
            f"freestyle_edges: vertex indices must lie in [0, {vertex_count}); got "
            f"[{pairs.min()}, {pairs.max()}]"
        )
    existing = mesh.attributes.get(FREESTYLE_EDGE_ATTRIBUTE)
    if existing is not None and (existing.domain, existing.data_type) != ("EDGE", "BOOLEAN"):
        raise PayloadError(
            f"freestyle_edges: the mesh has an attribute '{FREESTYLE_EDGE_ATTRIBUTE}' on "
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


def write_freestyle_edges(target_obj, edge_indices, rollback):
    """Marks edges for Freestyle's "edge mark" selection (Blender's own
    BOOLEAN EDGE attribute, the one Mark Freestyle Edge writes); marks
    already there stay."""
    mesh = target_obj.data
    attribute = mesh.attributes.get(FREESTYLE_EDGE_ATTRIBUTE)
    marks = np.zeros(len(mesh.edges), dtype=bool)
    if attribute is None:
        def remove_marks():
            found = mesh.attributes.get(FREESTYLE_EDGE_ATTRIBUTE)
            if found is not None:
                mesh.attributes.remove(found)

        rollback.add("remove freestyle edge marks", remove_marks)
        attribute = mesh.attributes.new(FREESTYLE_EDGE_ATTRIBUTE, "BOOLEAN", "EDGE")
    else:
        attribute.data.foreach_get("value", marks)
        previous = marks.copy()

        def restore_marks():
            found = mesh.attributes.get(FREESTYLE_EDGE_ATTRIBUTE)
            if found is not None:
                found.data.foreach_set("value", previous)

        rollback.add("restore freestyle edge marks", restore_marks)
    marks[edge_indices] = True
    attribute.data.foreach_set("value", marks)
    return int(np.count_nonzero(marks))
