"""``limber.reconstruct_from_model_sheet`` and ``limber.model_sheet_preview``.

Reconstruction (paper 003): the active mesh is the base mesh; the drawings
of a model sheet (one per yaw, DESIGN.md section 3's yaw convention) and
optional decal masks go to ``limber_core.model_sheet``, which fits a camera
per view, deforms the mesh to the drawings (Sec. 5), labels its faces with
the sheet's palette (Sec. 6.1) and lifts decals to coloured points (Sec. 6.2).

Write-back follows the rig operator's convention: the source object is left
as it was and the result goes onto a bare copy (``<name>_limber``, see
``result_copy``) whose basis is the evaluated base mesh, with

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

from .. import jobs, layered_render, native, result_copy, scene_read, scene_write
from ..result_copy import unique_name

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


# --------------------------------------------------------------- operators


class LIMBER_PG_sheet_view_name(bpy.types.PropertyGroup):
    """One drawing for the operator (scripts): {"name": Image datablock name, "yaw": degrees}."""

    yaw: bpy.props.FloatProperty(name="Yaw", description="Turn of the view about +Z in degrees (0: front, 90: the character's left)")


class LIMBER_PG_sheet_decal_name(bpy.types.PropertyGroup):
    """One decal mask for the operator: {"name": Image datablock name, "view": index}."""

    view: bpy.props.IntProperty(name="View", description="Index of the view the decal is drawn in", min=0)


class LIMBER_PG_sheet_view(bpy.types.PropertyGroup):
    """One drawing in the panel's list."""

    image: bpy.props.PointerProperty(name="Image", type=bpy.types.Image)
    yaw: bpy.props.FloatProperty(name="Yaw", description="Turn of the view about +Z in degrees (0: front, 90: the character's left)")


class LIMBER_PG_sheet_decal(bpy.types.PropertyGroup):
    image: bpy.props.PointerProperty(name="Mask", type=bpy.types.Image)
    view: bpy.props.IntProperty(name="View", description="Index of the view the decal is drawn in", min=0)


_SOURCES = [
    ("FOLDER", "Folder", "A folder with sheet.json and its view_*.png drawings"),
    ("IMAGES", "Images", "Image datablocks, one yaw each"),
]


class LIMBER_PG_sheet_settings(bpy.types.PropertyGroup):
    """The panel's model-sheet inputs (scene.limber_sheet)."""

    source: bpy.props.EnumProperty(name="Drawings", items=_SOURCES, default="FOLDER")
    folder: bpy.props.StringProperty(name="Sheet Folder", subtype="DIR_PATH")
    views: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_view)
    active_view: bpy.props.IntProperty()
    decals: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_decal)
    active_decal: bpy.props.IntProperty()
    seed: bpy.props.IntProperty(name="Seed", default=0, min=0)
    config_json: bpy.props.StringProperty(name="Advanced Config", description="Extra model-sheet settings as a JSON object")
    line_thickness: bpy.props.FloatProperty(name="Line Thickness", default=1.5, min=0.1, max=20.0, description="Preview line width in pixels")
    preview_path: bpy.props.StringProperty(name="Preview File", subtype="FILE_PATH", default="//limber_sheet_preview.png")


class LIMBER_OT_reconstruct_from_model_sheet(jobs.LimberJobOperator, bpy.types.Operator):
    """Fit the active mesh to a model sheet's drawings (cameras, deformation,
    palette colours, decals) and write the result onto a copy of the mesh"""

    bl_idname = "limber.reconstruct_from_model_sheet"
    bl_label = "Reconstruct From Model Sheet"
    # One undo step for the result; no REGISTER, so no Adjust Last Operation
    # panel re-running the fit synchronously. The inputs are the scene's
    # Model Sheet settings (the panel's) unless the call gives its own:
    # use_scene_settings given decides; else a call giving any of folder,
    # views, decals, seed or config_json runs with the call's (all of them),
    # one giving none with the scene's. SKIP_SAVE: nothing is remembered
    # from the last run.
    bl_options = {"UNDO"}

    use_scene_settings: bpy.props.BoolProperty(
        name="Use Panel Settings",
        description="Take drawings, decals, seed and config from the scene's Model Sheet panel",
        default=False,
        options={"HIDDEN", "SKIP_SAVE"},
    )
    folder: bpy.props.StringProperty(name="Sheet Folder", subtype="DIR_PATH", description="Folder with sheet.json and its drawings (empty: use Views)", options={"SKIP_SAVE"})
    views: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_view_name, options={"SKIP_SAVE"})
    decals: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_decal_name, options={"SKIP_SAVE"})
    seed: bpy.props.IntProperty(name="Seed", description="Random seed of the fit", default=0, min=0, options={"SKIP_SAVE"})
    decal_radius_px: bpy.props.FloatProperty(
        name="Decal Radius", description="Decal point radius in pixels of the first view",
        default=DEFAULT_DECAL_RADIUS_PX, min=0.05, options={"SKIP_SAVE"},
    )
    config_json: bpy.props.StringProperty(
        name="Advanced Config", description="Extra model-sheet settings as a JSON object (overrides seed)",
        default="", options={"SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context):
        problem = native.problem()
        if problem:
            cls.poll_message_set(problem)
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Reconstruct From Model Sheet runs in Object Mode")
            return False
        return True

    def uses_scene_settings(self):
        """Whether this run takes its inputs from ``scene.limber_sheet`` (the
        rule above)."""
        given = self.properties.is_property_set
        if given("use_scene_settings"):
            return bool(self.use_scene_settings)
        return not any(given(name) for name in ("folder", "views", "decals", "seed", "config_json"))

    def _inputs(self, context):
        """(folder, [(image, yaw)], [(image, view)], seed, config_json)."""
        if self.uses_scene_settings():
            settings = context.scene.limber_sheet
            folder = settings.folder if settings.source == "FOLDER" else ""
            views = [(v.image, v.yaw) for v in settings.views] if settings.source == "IMAGES" else []
            decals = [(d.image, d.view) for d in settings.decals] if settings.source == "IMAGES" else []
            return folder, views, decals, settings.seed, settings.config_json
        images = bpy.data.images
        views = []
        for position, view in enumerate(self.views):
            if view.name not in images:
                raise SheetInputError(f"view {position}: no image named '{view.name}'")
            views.append((images[view.name], view.yaw))
        decals = []
        for position, decal in enumerate(self.decals):
            if decal.name not in images:
                raise SheetInputError(f"decal {position}: no image named '{decal.name}'")
            decals.append((images[decal.name], decal.view))
        return self.folder, views, decals, self.seed, self.config_json

    def prepare(self, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            raise SheetInputError("select the base mesh (a mesh object) first")
        folder, view_items, decal_items, seed, config_json = self._inputs(context)
        if folder and view_items:
            raise SheetInputError("give either a sheet folder or view images, not both")
        config = {"seed": int(seed)}
        if config_json.strip():
            try:
                extra = json.loads(config_json)
            except ValueError as error:
                raise SheetInputError(f"config_json is not valid JSON: {error}") from error
            if not isinstance(extra, dict):
                raise SheetInputError("config_json must be a JSON object")
            config.update(extra)
        if folder:
            views, decals = read_sheet_folder(folder)
        else:
            views, decals = read_sheet_images(view_items, decal_items)
        validate_sheet(views, decals)
        mesh_data = scene_read.read_mesh(obj, context.evaluated_depsgraph_get())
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
        self.source_guard = result_copy.SourceGuard(obj)
        self._rest = mesh_data["positions"]
        self._tri_polygon = triangle_polygons(mesh, mesh_data["tri_loops"])
        self._view_sources = [
            {"file": v.get("file"), "image_name": v.get("image_name"), "yaw": float(v["yaw"])} for v in views
        ]
        return {
            "positions": mesh_data["positions"],
            "triangles": mesh_data["triangles"],
            "vertex_colours": _vertex_colours_srgb(mesh, mesh_data),
            "views": [{"image": v["image"], "mask": v["mask"], "yaw": float(v["yaw"])} for v in views],
            "decals": [{"view": d["view"], "mask": d["mask"]} for d in decals],
            "config": config,
        }

    def compute(self, inputs, job):
        return native.core().model_sheet(job=job, **inputs)

    def finish(self, context, result):
        def write(target):
            return write_sheet_result(
                context, target, self._tri_polygon, result, self._view_sources, self.decal_radius_px
            )

        source, target, _ = result_copy.write_onto_copy(
            context, self.source_guard, self._rest, write, result.get("report", {}),
            error=SheetInputError,
        )
        return (
            f"Limber fitted '{source.name}' to {len(self._view_sources)} drawings as '{target.name}': "
            f"{len(result['palette'])} palette colours, {len(result['decal_points'])} decal points"
        )


def _vertex_colours_srgb(mesh, mesh_data):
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


class LIMBER_OT_model_sheet_preview(bpy.types.Operator):
    """Render every drawing's view of the selected reconstruction through its
    fitted camera (flat colours, Freestyle lines, decals) and save a sheet:
    drawings above, renders below"""

    bl_idname = "limber.model_sheet_preview"
    bl_label = "Preview Model Sheet"
    bl_options = {"REGISTER"}

    filepath: bpy.props.StringProperty(name="Output", subtype="FILE_PATH", default="//limber_sheet_preview.png")
    line_thickness: bpy.props.FloatProperty(name="Line Thickness", default=1.5, min=0.1, max=20.0)
    samples: bpy.props.IntProperty(
        name="Samples", description="Cycles samples per pixel (flat colours only need anti-aliasing)",
        default=4, min=1, max=4096,
    )
    use_scene_settings: bpy.props.BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "MESH" and context.mode == "OBJECT"

    def execute(self, context):
        path, thickness = self.filepath, self.line_thickness
        if self.use_scene_settings:
            settings = context.scene.limber_sheet
            path, thickness = settings.preview_path, settings.line_thickness
        path = bpy.path.abspath(path)
        if not path or path.startswith("//") or os.path.isdir(path):
            self.report({"ERROR"}, "Limber: choose a preview file path (save the .blend first for // paths)")
            return {"CANCELLED"}
        try:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            image, _ = layered_render.preview_sheet(
                context, context.active_object, path, thickness, self.samples
            )
        except (layered_render.RenderError, OSError) as error:
            self.report({"ERROR"}, f"Limber: {error}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Limber: sheet preview saved to '{path}' (image '{image.name}')")
        return {"FINISHED"}


class LIMBER_OT_sheet_list_edit(bpy.types.Operator):
    """Add or remove a row of the Model Sheet panel's views or decals"""

    bl_idname = "limber.sheet_list_edit"
    bl_label = "Edit Model Sheet List"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    which: bpy.props.EnumProperty(items=[("VIEWS", "Views", ""), ("DECALS", "Decals", "")])
    action: bpy.props.EnumProperty(items=[("ADD", "Add", ""), ("REMOVE", "Remove", "")])

    def execute(self, context):
        settings = context.scene.limber_sheet
        items = settings.views if self.which == "VIEWS" else settings.decals
        index_name = "active_view" if self.which == "VIEWS" else "active_decal"
        if self.action == "ADD":
            item = items.add()
            if self.which == "VIEWS":
                item.yaw = 90.0 * (len(items) - 1) % 360.0  # front, left, back, right
            setattr(settings, index_name, len(items) - 1)
        elif len(items):
            index = min(max(getattr(settings, index_name), 0), len(items) - 1)
            items.remove(index)
            setattr(settings, index_name, max(index - 1, 0))
        return {"FINISHED"}


property_groups = (
    LIMBER_PG_sheet_view_name,
    LIMBER_PG_sheet_decal_name,
    LIMBER_PG_sheet_view,
    LIMBER_PG_sheet_decal,
    LIMBER_PG_sheet_settings,
)
classes = property_groups + (
    LIMBER_OT_reconstruct_from_model_sheet, LIMBER_OT_model_sheet_preview, LIMBER_OT_sheet_list_edit
)


def register_scene_settings():
    bpy.types.Scene.limber_sheet = bpy.props.PointerProperty(type=LIMBER_PG_sheet_settings)


def unregister_scene_settings():
    del bpy.types.Scene.limber_sheet
