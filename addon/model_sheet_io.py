"""The model-sheet pipeline's data, apart from its operator (paper 003).

In: a sheet's drawings and decal masks, from a folder (``sheet.json`` and
its images) or from Image datablocks, checked before any work, and the base
mesh, as ``limber_core.model_sheet``'s arguments (`load_sheet`,
`read_base_mesh`, `core_inputs`).

Out: the core's result as one ``scene_write.write_character`` payload on the
bare copy (``<name>_limber``, see ``result_copy``) whose basis is the
evaluated base mesh (`sheet_payload`, `write_sheet_result`), with

- shape key "Limber Sheet": the deformed positions, value 1.0 so the copy
  shows the reconstruction and the user can blend back to the base mesh;
- CORNER colour attribute "limber_palette_colour" (linear) and INT FACE
  attribute "limber_palette_label": the core labels triangles, a polygon takes
  the label most of its triangles carry (ties: the smaller label) and the
  colour of its first triangle with that label;
- Freestyle edge marks on the core's ``boundary_edges`` (palette boundaries,
  drawn as lines by the layered render);
- a decal point cloud parented to the copy (colour attribute "Color", a
  radius attribute) with an unlit material;
- the fitted cameras as camera objects in a "Limber Sheet Views" collection,
  each knowing its drawing, for ``limber.model_sheet_preview``;
- the unlit palette material (``layered_render.flat_colour_material``) in
  every material slot of the copy.

All of it is one ``scene_write.write_character`` call (all or nothing) inside
the operator's single undo step.
"""

import json
import math
import os

import bpy
import numpy as np

from . import layered_render, scene_read, scene_write
from .result_copy import unique_name

SHAPE_KEY = "Limber Sheet"
LABEL_ATTRIBUTE = "limber_palette_label"
DECAL_VIEW_ATTRIBUTE = "limber_decal_view"  # the view each decal point was lifted from
CAMERA_COLLECTION = "Limber Sheet Views"
SHEET_FILE = "sheet.json"
DEFAULT_DECAL_RADIUS_PX = 0.75  # points 1.5 px across: neighbouring decal pixels' points touch
YAW_TOLERANCE_DEG = 1e-3


class SheetInputError(ValueError):
    """Model-sheet inputs that cannot be used; the message says how to fix it."""


# ------------------------------------------------------------------ inputs


def _mask_from_pixels(pixels):
    """u8[H,W] in {0, 1} from a decal mask image: set where the mean of RGB
    times alpha exceeds 0.5 (white on black and white on transparent both work)."""
    value = pixels[..., :3].mean(axis=2) * pixels[..., 3]
    return np.ascontiguousarray(value > 0.5, dtype=np.uint8)


def read_sheet_folder(folder):
    """Views and decals of a sheet folder: ``sheet.json`` = {"views": [{"file",
    "yaw"}], "decals": [{"file", "view"}]} with files relative to the folder
    (the layout the testkit's ``sheet_synth`` example writes; other keys are
    ignored). Returns (views [{"image", "mask": None, "yaw", "file"}],
    decals [{"view", "mask", "file"}])."""
    folder = bpy.path.abspath(folder) if folder.startswith("//") else folder
    if not folder or not os.path.isdir(folder):
        raise SheetInputError(f"model sheet folder '{folder}' does not exist; choose a folder")
    index_path = os.path.join(folder, SHEET_FILE)
    if not os.path.isfile(index_path):
        raise SheetInputError(
            f"'{folder}' has no {SHEET_FILE}; write one listing the views "
            '({"views": [{"file": "view_0.png", "yaw": 0}], "decals": [...]})'
        )
    try:
        with open(index_path, encoding="utf-8") as handle:
            index = json.load(handle)
    except (OSError, ValueError) as error:
        raise SheetInputError(f"cannot read '{index_path}': {error}") from error
    if not isinstance(index, dict) or not isinstance(index.get("views"), list):
        raise SheetInputError(f"'{index_path}': needs a 'views' list of {{file, yaw}}")
    entries = []
    for position, view in enumerate(index["views"]):
        if not isinstance(view, dict) or not isinstance(view.get("file"), str) or "yaw" not in view:
            raise SheetInputError(f"'{index_path}': views[{position}] needs 'file' and 'yaw'")
        entries.append((os.path.join(folder, view["file"]), view["yaw"]))
    decal_entries = []
    for position, decal in enumerate(index.get("decals") or []):
        if not isinstance(decal, dict) or not isinstance(decal.get("file"), str) or "view" not in decal:
            raise SheetInputError(f"'{index_path}': decals[{position}] needs 'file' and 'view'")
        decal_entries.append((os.path.join(folder, decal["file"]), decal["view"]))
    missing = [path for path, _ in entries + decal_entries if not os.path.isfile(path)]
    if missing:
        raise SheetInputError(f"'{index_path}' lists files that do not exist: {missing}")
    views = [
        {"image": layered_render.load_image_file_srgb(path), "mask": None, "yaw": yaw, "file": path}
        for path, yaw in entries
    ]
    decals = [
        {"view": view, "mask": _mask_from_pixels(layered_render.load_image_file_srgb(path)), "file": path}
        for path, view in decal_entries
    ]
    return views, decals


def read_sheet_images(view_items, decal_items):
    """Views and decals from Image datablocks: `view_items` [(image, yaw)],
    `decal_items` [(image, view index)]. Same return shape as read_sheet_folder
    (with "image_name" instead of "file")."""
    views = []
    for position, (image, yaw) in enumerate(view_items):
        if image is None:
            raise SheetInputError(f"view {position} has no image; pick one or remove the view")
        views.append(
            {"image": layered_render.image_pixels_srgb(image), "mask": None, "yaw": yaw,
             "image_name": image.name}
        )
    decals = []
    for position, (image, view) in enumerate(decal_items):
        if image is None:
            raise SheetInputError(f"decal {position} has no mask image; pick one or remove it")
        decals.append(
            {"view": view, "mask": _mask_from_pixels(layered_render.image_pixels_srgb(image)),
             "image_name": image.name}
        )
    return views, decals


def validate_sheet(views, decals):
    """Checks views and decals before any work: at least one view, finite and
    distinct yaws (modulo 360), one image size, decals naming an existing view
    with a mask of that size. Returns the yaws as floats."""
    if not views:
        raise SheetInputError("no drawings: give a sheet folder or at least one view image")
    yaws = []
    for position, view in enumerate(views):
        yaw = view["yaw"]
        if isinstance(yaw, bool) or not isinstance(yaw, (int, float)) or not math.isfinite(yaw):
            raise SheetInputError(f"view {position}: yaw {yaw!r} is not a finite number of degrees")
        yaws.append(float(yaw))
    for i in range(len(yaws)):
        for j in range(i):
            gap = abs((yaws[i] - yaws[j] + 180.0) % 360.0 - 180.0)
            if gap < YAW_TOLERANCE_DEG:
                raise SheetInputError(
                    f"views {j} and {i} have the same yaw ({yaws[j]} and {yaws[i]} degrees); "
                    "each drawing must show another side"
                )
    height, width = views[0]["image"].shape[:2]
    for position, view in enumerate(views):
        shape = view["image"].shape
        if shape[:2] != (height, width):
            raise SheetInputError(
                f"view {position} is {shape[1]}x{shape[0]} but view 0 is {width}x{height}; "
                "all drawings of a sheet must share one size"
            )
        if not np.any(view["image"][..., 3] > 0.5):
            raise SheetInputError(
                f"view {position} has no opaque pixels; drawings need alpha as the character's mask"
            )
    for position, decal in enumerate(decals):
        view = decal["view"]
        if isinstance(view, bool) or not isinstance(view, int) or not 0 <= view < len(views):
            raise SheetInputError(
                f"decal {position}: view {view!r} is not a view index in [0, {len(views)})"
            )
        if decal["mask"].shape != (height, width):
            raise SheetInputError(
                f"decal {position}: mask is {decal['mask'].shape[1]}x{decal['mask'].shape[0]}, "
                f"drawings are {width}x{height}"
            )
    return yaws


def triangle_polygons(mesh, tri_loops):
    """Polygon index of each loop triangle (i32[T]) from its first corner."""
    count = len(mesh.polygons)
    starts = np.empty(count, dtype=np.int32)  # foreach_get copies raw only into int32
    if count:
        mesh.polygons.foreach_get("loop_start", starts)
    if count and np.any(np.diff(starts) < 0):
        raise SheetInputError(f"mesh '{mesh.name}': polygon corners are not in order")
    corners = np.asarray(tri_loops, dtype=np.int64)[:, 0]
    return (np.searchsorted(starts, corners, side="right") - 1).astype(np.int32)


def polygon_majority(tri_polygon, tri_labels, polygon_count):
    """For each polygon the label most of its triangles carry (ties: the
    smaller label) and the index of its first triangle with that label.
    Returns (labels i64[P], triangle i64[P]); every polygon needs a triangle."""
    tri_polygon = np.asarray(tri_polygon, dtype=np.int64)
    tri_labels = np.asarray(tri_labels, dtype=np.int64)
    span = int(tri_labels.max()) + 1 if tri_labels.size else 1
    keys = tri_polygon * span + tri_labels
    unique, first, counts = np.unique(keys, return_index=True, return_counts=True)
    polygon, label = unique // span, unique % span
    order = np.lexsort((label, -counts, polygon))
    polygon, label, first = polygon[order], label[order], first[order]
    head = np.ones(len(polygon), dtype=bool)
    head[1:] = polygon[1:] != polygon[:-1]
    if np.count_nonzero(head) != polygon_count:
        raise SheetInputError("some polygons have no loop triangle; clean up degenerate faces")
    # `first` is the first triangle with that (polygon, label) key: np.unique's first occurrence.
    return label[head], first[head]


# ------------------------------------------------------- one run's inputs


def sheet_config(seed, config_json):
    """The core's config: {"seed"} updated by `config_json`, a JSON object
    of extra model-sheet settings (empty: none)."""
    config = {"seed": int(seed)}
    if config_json.strip():
        try:
            extra = json.loads(config_json)
        except ValueError as error:
            raise SheetInputError(f"config_json is not valid JSON: {error}") from error
        if not isinstance(extra, dict):
            raise SheetInputError("config_json must be a JSON object")
        config.update(extra)
    return config


def load_sheet(folder, view_items, decal_items, seed, config_json):
    """The drawings, decals and config of one run, checked before any work:
    a sheet `folder` (see read_sheet_folder) or `view_items` / `decal_items`
    (Image datablocks, see read_sheet_images), not both. Returns
    (views, decals, config)."""
    if folder and view_items:
        raise SheetInputError("give either a sheet folder or view images, not both")
    config = sheet_config(seed, config_json)
    if folder:
        views, decals = read_sheet_folder(folder)
    else:
        views, decals = read_sheet_images(view_items, decal_items)
    validate_sheet(views, decals)
    return views, decals, config


def read_base_mesh(obj, depsgraph):
    """``scene_read.read_mesh`` of the base mesh, refused when its modifiers
    change the topology (the result could not go back onto the mesh) or it
    has no faces."""
    mesh_data = scene_read.read_mesh(obj, depsgraph)
    mesh = obj.data
    counts = (len(mesh.vertices), len(mesh.loops), len(mesh.polygons))
    evaluated = (len(mesh_data["positions"]), len(mesh_data["corner_verts"]))
    if evaluated != counts[:2]:
        raise SheetInputError(
            f"'{obj.name}': its modifiers change the topology ({counts[0]} -> {evaluated[0]} "
            "vertices); apply or disable them first"
        )
    if len(mesh_data["triangles"]) == 0:
        raise SheetInputError(f"'{obj.name}' has no faces; the base mesh needs a surface")
    return mesh_data


def writeback_sources(views):
    """What the write-back needs of each view: {"file", "image_name", "yaw"}."""
    return [
        {"file": v.get("file"), "image_name": v.get("image_name"), "yaw": float(v["yaw"])} for v in views
    ]


def core_inputs(mesh, mesh_data, views, decals, config):
    """The keyword arguments of ``limber_core.model_sheet``, all but ``job``."""
    return {
        "positions": mesh_data["positions"],
        "triangles": mesh_data["triangles"],
        "vertex_colours": vertex_colours_srgb(mesh, mesh_data),
        "views": [{"image": v["image"], "mask": v["mask"], "yaw": float(v["yaw"])} for v in views],
        "decals": [{"view": d["view"], "mask": d["mask"]} for d in decals],
        "config": config,
    }


def vertex_colours_srgb(mesh, mesh_data):
    """The active colour attribute as f32[V,3] sRGB (corner colours averaged
    per vertex), or None without one."""
    name = mesh.color_attributes.active_color_name
    if not name or name not in mesh_data["colors"]:
        return None
    domain, values = mesh_data["colors"][name]
    if domain == "POINT":
        linear = values[:, :3]
    elif domain == "CORNER":
        vertex_count = len(mesh_data["positions"])
        sums = np.zeros((vertex_count, 3), dtype=np.float64)
        np.add.at(sums, mesh_data["corner_verts"].astype(np.int64), values[:, :3])
        counts = np.bincount(mesh_data["corner_verts"].astype(np.int64), minlength=vertex_count)
        linear = (sums / np.maximum(counts, 1)[:, None]).astype(np.float32)
    else:
        return None
    return np.ascontiguousarray(layered_render.linear_to_srgb(linear), dtype=np.float32)


# ------------------------------------------------------------- the payload


def _result_array(result, key, dtype, shape):
    if key not in result:
        raise SheetInputError(f"the core's result has no '{key}'")
    return scene_write.checks.as_array(result[key], dtype, shape, f"model_sheet result '{key}'")


def sheet_payload(target, tri_polygon, result, view_sources, names, decal_radius_px=DEFAULT_DECAL_RADIUS_PX):
    """The write_character payload of a model-sheet result on `target`.

    `tri_polygon` i32[T]: polygon of each triangle the core saw; `view_sources`:
    per view {"file": path} or {"image_name": name} and "yaw"; `names`:
    {"collection", "cameras" [..], "decals"}. Validates every array of
    `result` against the mesh first. Returns (payload, decals) where decals
    is None without decal points, else {"radius": object units, "views": i32[P]}.
    """
    mesh = target.data
    vertex_count, triangle_count = len(mesh.vertices), len(tri_polygon)
    deformed = _result_array(result, "positions", np.float32, (vertex_count, 3))
    labels = _result_array(result, "face_labels", np.int64, (triangle_count,))
    face_colours = _result_array(result, "face_colours", np.float32, (triangle_count, 3))
    palette = _result_array(result, "palette", np.float32, (None, 3))
    boundary = _result_array(result, "boundary_edges", np.int64, (None, 2))
    points = _result_array(result, "decal_points", np.float32, (None, 3))
    point_colours = _result_array(result, "decal_colours", np.float32, (len(points), 3))
    point_views = _result_array(result, "decal_views", np.int64, (len(points),))
    cameras = result.get("cameras")
    if not isinstance(cameras, list) or len(cameras) != len(view_sources):
        raise SheetInputError(
            f"the core returned {0 if not isinstance(cameras, list) else len(cameras)} cameras "
            f"for {len(view_sources)} views"
        )
    if labels.size and (labels.min() < 0 or labels.max() >= len(palette)):
        raise SheetInputError(
            f"face_labels lie in [{labels.min()}, {labels.max()}] but the palette has {len(palette)} colours"
        )
    if point_views.size and (point_views.min() < 0 or point_views.max() >= len(view_sources)):
        raise SheetInputError("decal_views name a view that does not exist")

    polygon_labels, polygon_triangle = polygon_majority(tri_polygon, labels, len(mesh.polygons))
    polygon_colours = layered_render.srgb_to_linear(np.clip(face_colours[polygon_triangle], 0.0, 1.0))
    starts = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("loop_start", starts)
    # Polygons own consecutive corner runs in order (checked by triangle_polygons).
    corner_polygon = np.searchsorted(starts, np.arange(len(mesh.loops)), side="right") - 1
    corner_colours = np.ones((len(mesh.loops), 4), dtype=np.float32)
    corner_colours[:, :3] = polygon_colours[corner_polygon]

    base = np.empty(vertex_count * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", base)
    items = []
    for index, (camera, source) in enumerate(zip(cameras, view_sources)):
        properties = {layered_render.CAMERA_VIEW_INDEX: index, "limber_yaw": float(source["yaw"])}
        if source.get("file"):
            properties[layered_render.CAMERA_DRAWING_FILE] = os.path.abspath(source["file"])
        else:
            properties[layered_render.CAMERA_DRAWING_IMAGE] = source["image_name"]
        items.append({"name": names["cameras"][index], "camera": camera, "properties": properties})
    payload = {
        "shape_keys": {"names": [SHAPE_KEY], "deltas": (deformed - base.reshape(-1, 3))[None]},
        "colors": [{"name": layered_render.PALETTE_ATTRIBUTE, "domain": "CORNER", "data": corner_colours}],
        "int_attributes": [{"name": LABEL_ATTRIBUTE, "domain": "FACE", "data": polygon_labels.astype(np.int32)}],
        "freestyle_edges": _polygon_boundary_edges(mesh, boundary, corner_polygon),
        "cameras": {"collection": names["collection"], "items": items},
    }
    decals = None
    if len(points):
        colours = np.ones((len(points), 4), dtype=np.float32)
        colours[:, :3] = layered_render.srgb_to_linear(np.clip(point_colours, 0.0, 1.0))
        payload["point_clouds"] = [{"name": names["decals"], "positions": points, "colors": colours}]
        decals = {"radius": _decal_radius(cameras, decal_radius_px), "views": point_views.astype(np.int32)}
    return payload, decals


def _polygon_boundary_edges(mesh, pairs, corner_polygon):
    """The core's boundary edges (vertex pairs of its triangle mesh) that are
    edges of the Blender mesh. A pair that is no edge but joins two corners of
    one polygon is a triangulation diagonal: the polygon carries one label, so
    it bounds nothing and is dropped. Any other pair is an error."""
    vertex_count = len(mesh.vertices)
    if len(pairs) == 0:
        return pairs
    if pairs.min() < 0 or pairs.max() >= vertex_count:
        raise SheetInputError(f"boundary_edges name vertices outside [0, {vertex_count})")
    edge_vertices = np.empty(len(mesh.edges) * 2, dtype=np.int32)
    mesh.edges.foreach_get("vertices", edge_vertices)
    edge_vertices = edge_vertices.reshape(-1, 2).astype(np.int64)
    edge_keys = np.sort(np.sort(edge_vertices, axis=1) @ np.array([vertex_count, 1]))
    ordered = np.sort(pairs, axis=1)
    keys = ordered @ np.array([vertex_count, 1])
    is_edge = np.isin(keys, edge_keys)
    others = ordered[~is_edge]
    if len(others):
        corner_verts = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("vertex_index", corner_verts)
        corner_verts = corner_verts.astype(np.int64)
        polygon_count = len(mesh.polygons)
        # (vertex, polygon) memberships as sorted keys; a diagonal's two
        # vertices share a polygon.
        member = np.unique(corner_verts * polygon_count + corner_polygon)
        order = np.argsort(corner_verts, kind="stable")
        first = np.searchsorted(corner_verts[order], others[:, 0], side="left")
        last = np.searchsorted(corner_verts[order], others[:, 0], side="right")
        shared = np.zeros(len(others), dtype=bool)
        for index in range(len(others)):  # only the non-edges: a few per polygon boundary
            polygons = corner_polygon[order[first[index]:last[index]]]
            shared[index] = np.isin(others[index, 1] * polygon_count + polygons, member).any()
        if not shared.all():
            bad = others[int(np.argmin(shared))].tolist()
            raise SheetInputError(
                f"boundary_edges: vertices {bad} are neither an edge nor in one polygon of "
                f"'{mesh.name}'; the result does not belong to this mesh"
            )
    return pairs[is_edge]


def _decal_radius(cameras, radius_px):
    """`radius_px` pixels of the first orthographic view in object units."""
    if not radius_px > 0.0:
        raise SheetInputError(f"decal radius must be positive, got {radius_px} px")
    for camera in cameras:
        if camera.get("type") == "ORTHO" and camera.get("resolution"):
            return float(radius_px) * float(camera["ortho_scale"]) / float(max(camera["resolution"]))
    raise SheetInputError("no orthographic camera to size the decal points by")


def _sheet_writer(decals):
    """The model-sheet parts write_character has no payload key for: the
    shape key's value, materials, the decal radius, the result's links to
    its cameras and decals (custom properties). Registers its undo steps."""

    def write(context, target, created, rollback):
        key = target.data.shape_keys
        key.key_blocks[created["shape_keys"][0]].value = 1.0
        flat = layered_render.flat_colour_material(f"{target.name} flat")
        rollback.remove_id(bpy.data.materials, flat)
        mesh = target.data
        slots = target.material_slots
        previous = [(slot.link, slot.material) for slot in slots]
        appended = len(slots) == 0

        def restore_slots():
            if appended:
                # clear(), not pop(): pop leaves the object's slot count stale.
                mesh.materials.clear()
                return
            for slot, (link, material) in zip(target.material_slots, previous):
                slot.link = link
                slot.material = material

        rollback.add("restore material slots", restore_slots)
        if appended:
            mesh.materials.append(flat)
        else:
            for slot in slots:
                slot.material = flat
        out = {"materials": [flat.name]}
        target[layered_render.SHEET_CAMERAS] = created["cameras"]["collection"]
        rollback.add("drop sheet properties", lambda: _drop_properties(target))
        for cloud_name in created.get("point_clouds", []):
            cloud = bpy.data.objects[cloud_name]
            decal = layered_render.decal_material(f"{target.name} decals")
            rollback.remove_id(bpy.data.materials, decal)
            cloud.data.materials.append(decal)
            radii = cloud.data.attributes.new("radius", "FLOAT", "POINT")
            radii.data.foreach_set("value", np.full(len(radii.data), decals["radius"], dtype=np.float32))
            views = cloud.data.attributes.new(DECAL_VIEW_ATTRIBUTE, "INT", "POINT")
            views.data.foreach_set("value", decals["views"])
            target[layered_render.SHEET_DECALS] = cloud.name
            out["materials"].append(decal.name)
        return out

    return write


def _drop_properties(target):
    for key in (layered_render.SHEET_CAMERAS, layered_render.SHEET_DECALS):
        if key in target:
            del target[key]


def free_names(target, view_count):
    data = bpy.data
    return {
        "collection": unique_name(data.collections, CAMERA_COLLECTION),
        "cameras": [unique_name(data.objects, f"{target.name}_view_{k}") for k in range(view_count)],
        "decals": unique_name(data.objects, f"{target.name}_decals"),
    }


def write_sheet_result(context, target, tri_polygon, result, view_sources,
                       decal_radius_px=DEFAULT_DECAL_RADIUS_PX):
    """Writes a model-sheet result onto `target` (all or nothing, see the
    module docstring). Returns write_character's dict of created names."""
    payload, decals = sheet_payload(
        target, tri_polygon, result, view_sources, free_names(target, len(view_sources)),
        decal_radius_px,
    )
    return scene_write.write_character(context, target, payload, extra_writers=[_sheet_writer(decals)])

