"""Model sheets in Blender (paper 003): the write-back of a result, the layered
preview render (Sec. 6.3) and the operator's input errors, with a hand-made
result dict on a small UV sphere; one end-to-end run of the operator once
``limber_core.model_sheet`` exists.

The sphere has three palette labels by height (top, band, bottom), so the
palette boundaries are two rings of edges; decal points sit on its front.
"""

import json
import os

import bpy
import numpy as np
import pytest

import limber_core

from conftest import enable_addon

RES = 64
ORTHO_SCALE = 2.6
PALETTE = np.array([[0.9, 0.1, 0.1], [0.1, 0.7, 0.2], [0.2, 0.3, 0.9]], np.float32)  # sRGB
DECAL_SRGB = (1.0, 0.9, 0.0)
OFFSET = (0.5, -0.25, 1.0)  # the object's location: cameras are in its space


@pytest.fixture
def mods(addon):
    from importlib import import_module

    base = "bl_ext.user_default.limber"
    return {
        "sheet": import_module(base + ".operators.model_sheet"),
        "sheet_io": import_module(base + ".model_sheet_io"),
        "render": import_module(base + ".layered_render"),
        "write": import_module(base + ".scene_write"),
        "read": import_module(base + ".scene_read"),
    }


def uv_sphere(name="Ball"):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=1.0, location=OFFSET)
    obj = bpy.context.active_object
    obj.name = name
    obj.data.name = name
    return obj


def sheet_camera(yaw_deg, resolution=RES, scale=ORTHO_SCALE):
    """camera.json of a model-sheet view (DESIGN.md section 3) in object space."""
    yaw = np.radians(yaw_deg)
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    # yaw 0: on -Y looking +Y (camera -Z), image up +Z (camera +Y).
    front = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # columns: camera x, y, z
    matrix = np.eye(4)
    matrix[:3, :3] = turn @ front
    matrix[:3, 3] = turn @ np.array([0.0, -5.0, 0.0])
    return {"type": "ORTHO", "ortho_scale": scale, "resolution": [resolution, resolution],
            "world_from_camera": matrix.tolist()}


def polygon_labels_by_height(mesh):
    centres = np.empty(len(mesh.polygons) * 3, np.float32)
    mesh.polygons.foreach_get("center", centres)
    z = centres.reshape(-1, 3)[:, 2]
    return np.where(z > 0.35, 0, np.where(z < -0.35, 2, 1)).astype(np.int64)


def boundary_edges(mesh, polygon_labels):
    """Vertex pairs of edges whose two polygons carry different labels."""
    faces_of_edge = {}
    for polygon in mesh.polygons:
        for key in polygon.edge_keys:
            faces_of_edge.setdefault(key, []).append(polygon.index)
    pairs = [key for key, faces in faces_of_edge.items()
             if len(faces) == 2 and polygon_labels[faces[0]] != polygon_labels[faces[1]]]
    return np.array(sorted(pairs), dtype=np.uint32)


def decal_patch(radius):
    """Points on the front (-Y) of a sphere of `radius`, a 9x9 grid ~1 px apart."""
    step = ORTHO_SCALE / RES
    xs = (np.arange(9) - 4) * step
    x, z = np.meshgrid(xs, xs + 0.1)
    y = -np.sqrt(radius ** 2 - x ** 2 - z ** 2)
    return np.stack([x, y, z], -1).reshape(-1, 3).astype(np.float32)


def hand_made_result(obj, mods, yaws=(0.0, 180.0)):
    """A model_sheet result for `obj` in the contract's shapes, plus its
    triangle -> polygon map and the truth used to check it."""
    mesh_data = mods["read"].read_mesh(obj, bpy.context.evaluated_depsgraph_get())
    tri_polygon = mods["sheet_io"].triangle_polygons(obj.data, mesh_data["tri_loops"])
    polygon_labels = polygon_labels_by_height(obj.data)
    tri_labels = polygon_labels[tri_polygon]
    deformed = mesh_data["positions"] * np.float32(1.1) + np.float32([0.0, 0.0, 0.05])
    points = decal_patch(1.1) + np.float32([0.0, 0.0, 0.05])
    result = {
        "positions": deformed.astype(np.float32),
        "face_labels": tri_labels.astype(np.uint32),
        "face_colours": PALETTE[tri_labels],
        "palette": PALETTE,
        "boundary_edges": boundary_edges(obj.data, polygon_labels),
        "decal_points": points,
        "decal_colours": np.tile(np.float32(DECAL_SRGB), (len(points), 1)),
        "decal_views": np.zeros(len(points), np.uint32),
        "cameras": [sheet_camera(yaw) for yaw in yaws],
        "report": {"stages": []},
    }
    return result, tri_polygon, polygon_labels


def drawing_files(tmp_path, yaws, res=RES):
    """Opaque-disc drawings (sRGB PNGs) standing in for the sheet's views."""
    paths = []
    yy, xx = np.mgrid[0:res, 0:res]
    disc = ((xx + 0.5 - res / 2) ** 2 + (yy + 0.5 - res / 2) ** 2) < (res * 0.4) ** 2
    for index, _ in enumerate(yaws):
        pixels = np.zeros((res, res, 4), np.float32)
        pixels[disc] = (0.2, 0.3, 0.9, 1.0)
        path = str(tmp_path / f"view_{index}.png")
        write_png(pixels, path)
        paths.append(path)
    return paths


def write_png(pixels, path):
    height, width = pixels.shape[:2]
    image = bpy.data.images.new("__test_png", width, height, alpha=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels[::-1]).reshape(-1))
    image.filepath_raw = path
    image.file_format = "PNG"
    image.save()
    bpy.data.images.remove(image)


def view_sources(paths, yaws):
    return [{"file": path, "yaw": yaw} for path, yaw in zip(paths, yaws)]


def fingerprint():
    data = {kind: sorted(i.name for i in getattr(bpy.data, kind))
            for kind in ("objects", "meshes", "materials", "cameras", "collections", "pointclouds",
                         "shape_keys", "images", "linestyles")}
    for obj in bpy.data.objects:
        entry = {"parent": obj.parent.name if obj.parent else None,
                 "matrix": tuple(tuple(r) for r in obj.matrix_world),
                 "slots": [s.material.name if s.material else None for s in obj.material_slots],
                 "props": sorted(obj.keys())}
        if obj.type == "MESH":
            entry["attributes"] = sorted((a.name, a.domain, a.data_type) for a in obj.data.attributes)
            key = obj.data.shape_keys
            entry["keys"] = [b.name for b in key.key_blocks] if key else None
            co = np.empty(len(obj.data.vertices) * 3, np.float32)
            obj.data.vertices.foreach_get("co", co)
            entry["co"] = co.tobytes()
        data[obj.name] = entry
    data["active"] = bpy.context.view_layer.objects.active.name if bpy.context.view_layer.objects.active else None
    return data


def attribute_values(attribute, field, width, dtype):
    out = np.empty(len(attribute.data) * width, dtype)
    attribute.data.foreach_get(field, out)
    return out.reshape(-1, width) if width > 1 else out


# ------------------------------------------------------------------ write-back


def test_write_back_holds_every_layer(mods, tmp_path):
    obj = uv_sphere()
    yaws = (0.0, 180.0)
    result, tri_polygon, polygon_labels = hand_made_result(obj, mods, yaws)
    base = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", base)
    created = mods["sheet_io"].write_sheet_result(
        bpy.context, obj, tri_polygon, result, view_sources(drawing_files(tmp_path, yaws), yaws)
    )
    mesh = obj.data

    # Shape key: basis untouched, "Limber Sheet" = deformed positions at value 1.
    keys = mods["read"].read_shape_keys(obj)
    assert keys["names"] == ["Basis", "Limber Sheet"]
    np.testing.assert_array_equal(keys["positions"][0].reshape(-1), base)
    np.testing.assert_allclose(keys["positions"][1], result["positions"], atol=1e-6)
    assert mesh.shape_keys.key_blocks["Limber Sheet"].value == 1.0
    assert mesh.shape_keys.key_blocks["Limber Sheet"].relative_key.name == "Basis"

    # Labels per polygon (FACE, INT) and linear palette colours per corner.
    labels = mesh.attributes["limber_palette_label"]
    assert (labels.domain, labels.data_type) == ("FACE", "INT")
    np.testing.assert_array_equal(attribute_values(labels, "value", 1, np.int32), polygon_labels)
    colours = mesh.color_attributes["limber_palette_colour"]
    assert (colours.domain, colours.data_type) == ("CORNER", "FLOAT_COLOR")
    corner_polygon = np.empty(len(mesh.loops), np.int64)
    for polygon in mesh.polygons:
        corner_polygon[polygon.loop_start:polygon.loop_start + polygon.loop_total] = polygon.index
    want = mods["render"].srgb_to_linear(PALETTE[polygon_labels[corner_polygon]])
    got = attribute_values(colours, "color", 4, np.float32)
    np.testing.assert_allclose(got[:, :3], want, atol=1e-6)
    np.testing.assert_array_equal(got[:, 3], 1.0)
    assert got[:, 0].max() > 0.7 and got[:, 0].min() < 0.02  # linear red 0.9 -> 0.79, 0.1 -> 0.010

    # Freestyle marks on exactly the palette boundaries.
    marks = attribute_values(mesh.attributes["freestyle_edge"], "value", 1, bool)
    edge_pairs = attribute_values(mesh.attributes[".edge_verts"], "value", 2, np.int32)
    marked = {tuple(sorted(p)) for p in edge_pairs[marks].tolist()}
    assert marked == {tuple(p) for p in result["boundary_edges"].tolist()}
    assert len(marked) == 32  # two rings of 16 edges
    assert created["freestyle_edges"] == 32

    # The decal point cloud: parented, positions, linear colours, radius, material.
    cloud = bpy.data.objects[created["point_clouds"][0]]
    assert cloud.type == "POINTCLOUD" and cloud.parent == obj and cloud.name == "Ball_decals"
    np.testing.assert_array_equal(
        attribute_values(cloud.data.attributes["position"], "vector", 3, np.float32),
        result["decal_points"])
    cloud_colours = attribute_values(cloud.data.attributes["Color"], "color", 4, np.float32)
    np.testing.assert_allclose(cloud_colours[:, :3], mods["render"].srgb_to_linear(
        np.tile(DECAL_SRGB, (len(cloud_colours), 1))), atol=1e-6)
    radius = attribute_values(cloud.data.attributes["radius"], "value", 1, np.float32)
    np.testing.assert_allclose(radius, 0.75 * ORTHO_SCALE / RES, rtol=1e-6)
    assert cloud.data.materials[0].name == "Ball decals"
    np.testing.assert_array_equal(
        attribute_values(cloud.data.attributes["limber_decal_view"], "value", 1, np.int32), 0)
    np.testing.assert_allclose(np.array(cloud.matrix_world), np.array(obj.matrix_world), atol=1e-6)

    # Cameras: ORTHO objects in "Limber Sheet Views", world = object world @ camera.
    collection = bpy.data.collections[created["cameras"]["collection"]]
    assert collection.name == "Limber Sheet Views"
    assert [o.name for o in collection.objects] == ["Ball_view_0", "Ball_view_1"]
    for index, yaw in enumerate(yaws):
        camera = bpy.data.objects[f"Ball_view_{index}"]
        assert camera.type == "CAMERA" and camera.data.type == "ORTHO"
        assert camera.data.ortho_scale == pytest.approx(ORTHO_SCALE)
        assert list(camera.data["limber_resolution"]) == [RES, RES]
        assert camera["limber_view"] == index and camera["limber_yaw"] == yaw
        assert camera["limber_drawing"] == str(tmp_path / f"view_{index}.png")
        want = np.array(obj.matrix_world) @ np.array(sheet_camera(yaw)["world_from_camera"])
        np.testing.assert_allclose(np.array(camera.matrix_world), want, atol=1e-5)
    # The front camera looks along +Y.
    forward = -np.array(bpy.data.objects["Ball_view_0"].matrix_world)[:3, 2]
    np.testing.assert_allclose(forward, [0, 1, 0], atol=1e-6)

    # The unlit palette material, and the links the preview follows.
    assert [s.material.name for s in obj.material_slots] == ["Ball flat"]
    nodes = {n.type for n in bpy.data.materials["Ball flat"].node_tree.nodes}
    assert nodes == {"ATTRIBUTE", "EMISSION", "OUTPUT_MATERIAL"}
    assert obj["limber_sheet_cameras"] == "Limber Sheet Views"
    assert obj["limber_sheet_decals"] == "Ball_decals"


def test_cameras_of_a_scaled_object_keep_unit_scale(mods):
    """Blender renders a camera without its object scale: a target scaled by 2
    gets cameras at the scaled place with ortho_scale doubled instead."""
    obj = uv_sphere()
    obj.scale = (2.0, 2.0, 2.0)
    obj.rotation_euler = (0.0, 0.0, 0.3)
    bpy.context.view_layer.update()
    payload = {"cameras": {"collection": "Views", "items": [
        {"name": "Front", "camera": sheet_camera(0.0), "properties": {"limber_view": 0}}]}}
    created = mods["write"].write_character(bpy.context, obj, payload)
    assert created["cameras"] == {"collection": "Views", "objects": ["Front"]}
    camera = bpy.data.objects["Front"]
    world = np.array(camera.matrix_world)
    np.testing.assert_allclose(world[:3, :3].T @ world[:3, :3], np.eye(3), atol=1e-6)
    object_from_camera = np.array(sheet_camera(0.0)["world_from_camera"])
    np.testing.assert_allclose(world[:3, 3], (np.array(obj.matrix_world) @ object_from_camera)[:3, 3], atol=1e-5)
    assert camera.data.ortho_scale == pytest.approx(2.0 * ORTHO_SCALE)
    with pytest.raises(mods["write"].PayloadError, match="collection named 'Views' already exists"):
        mods["write"].write_character(bpy.context, obj, payload)


def test_polygon_majority_label_and_ties(mods):
    sheet = mods["sheet_io"]
    # polygon 0: labels 2, 1, 2 -> 2 (first such triangle 0); polygon 1: tie 3 / 1 -> 1 (triangle 4).
    labels, first = sheet.polygon_majority([0, 0, 0, 1, 1], [2, 1, 2, 3, 1], 2)
    assert labels.tolist() == [2, 1] and first.tolist() == [0, 4]
    with pytest.raises(sheet.SheetInputError, match="no loop triangle"):
        sheet.polygon_majority([0, 0], [1, 1], 2)


@pytest.mark.parametrize("failing", ["cameras", "extra_writer"])
def test_failure_midway_leaves_the_scene_as_before(mods, tmp_path, monkeypatch, failing):
    obj = uv_sphere()
    other = uv_sphere("Other")
    bpy.context.view_layer.objects.active = other
    yaws = (0.0, 180.0)
    result, tri_polygon, _ = hand_made_result(obj, mods, yaws)
    sources = view_sources(drawing_files(tmp_path, yaws), yaws)
    before = fingerprint()
    calls = {"n": 0}
    if failing == "cameras":
        original = mods["write"].cameras.write_cameras

        def broken(*args, **kwargs):
            calls["n"] += 1
            original(*args, **kwargs)  # create the cameras, then fail
            raise RuntimeError("injected failure")

        monkeypatch.setattr(mods["write"].cameras, "write_cameras", broken)
    else:
        def broken(*args, **kwargs):
            # By now the flat material, the slot change, the shape key value
            # and the custom properties exist, besides all write_character made.
            calls["n"] += 1
            assert "Ball flat" in bpy.data.materials and obj.get("limber_sheet_cameras")
            raise RuntimeError("injected failure")

        monkeypatch.setattr(mods["render"], "decal_material", broken)
    with pytest.raises(RuntimeError, match="injected failure"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, result, sources)
    assert calls["n"] == 1
    assert fingerprint() == before
    monkeypatch.undo()
    created = mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, result, sources)
    assert created["cameras"]["collection"] == "Limber Sheet Views"


def test_boundary_diagonals_of_quads_are_dropped(mods, tmp_path):
    """The core sees triangles: where a quad's two triangles disagree, its
    boundary list holds the quad's diagonal, which is no Blender edge; the
    polygon takes one label, so the diagonal bounds nothing."""
    obj = uv_sphere()
    yaws = (0.0, 180.0)
    result, tri_polygon, _ = hand_made_result(obj, mods, yaws)
    mesh = obj.data
    quad = next(p for p in mesh.polygons if p.loop_total == 4)
    corners = [mesh.loops[quad.loop_start + i].vertex_index for i in range(4)]
    diagonals = np.array([[corners[0], corners[2]], [corners[1], corners[3]]], np.uint32)
    sources = view_sources(drawing_files(tmp_path, yaws), yaws)
    with_diagonals = dict(result, boundary_edges=np.concatenate([result["boundary_edges"], diagonals]))
    created = mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, with_diagonals, sources)
    assert created["freestyle_edges"] == len(result["boundary_edges"]) == 32
    # A pair that is neither an edge nor inside one polygon does not belong to this mesh.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon()
    obj = uv_sphere()
    north, south = 0, len(obj.data.vertices) - 1
    far = dict(result, boundary_edges=np.array([[north, south]], np.uint32))
    before = fingerprint()
    with pytest.raises(mods["sheet_io"].SheetInputError, match="neither an edge nor in one polygon"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, far, sources)
    assert fingerprint() == before


def test_invalid_results_are_rejected_before_any_change(mods, tmp_path):
    obj = uv_sphere()
    yaws = (0.0, 180.0)
    result, tri_polygon, _ = hand_made_result(obj, mods, yaws)
    sources = view_sources(drawing_files(tmp_path, yaws), yaws)
    before = fingerprint()
    bad = dict(result, boundary_edges=np.array([[0, 40]], np.uint32))  # not an edge
    with pytest.raises(mods["sheet_io"].SheetInputError, match="neither an edge nor in one polygon"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, bad, sources)
    bad = dict(result, face_labels=result["face_labels"] + 3)
    with pytest.raises(mods["sheet_io"].SheetInputError, match="palette has 3 colours"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, bad, sources)
    bad = dict(result, positions=result["positions"][:-1])
    with pytest.raises(mods["write"].PayloadError, match="'positions'"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, bad, sources)
    bad = dict(result, cameras=result["cameras"][:1])
    with pytest.raises(mods["sheet_io"].SheetInputError, match="1 cameras for 2 views"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, bad, sources)
    camera = dict(sheet_camera(0.0), world_from_camera=(np.eye(4) * 2).tolist())
    bad = dict(result, cameras=[camera, result["cameras"][1]])
    with pytest.raises(mods["write"].PayloadError, match="must be a rotation|last row"):
        mods["sheet_io"].write_sheet_result(bpy.context, obj, tri_polygon, bad, sources)
    assert fingerprint() == before


def test_freestyle_marks_join_existing_ones_and_roll_back(mods, monkeypatch):
    obj = uv_sphere()
    mesh = obj.data
    marks = mesh.attributes.new("freestyle_edge", "BOOLEAN", "EDGE")
    user_marks = np.zeros(len(mesh.edges), bool)
    user_marks[[3, 5]] = True
    marks.data.foreach_set("value", user_marks)
    pairs = attribute_values(mesh.attributes[".edge_verts"], "value", 2, np.int32)
    payload = {"freestyle_edges": pairs[[5, 7, 9]][:, ::-1].astype(np.uint32)}  # any vertex order

    def broken(*args, **kwargs):
        raise RuntimeError("injected failure")

    with pytest.raises(RuntimeError, match="injected failure"):
        mods["write"].write_character(bpy.context, obj, payload, extra_writers=[broken])
    got = attribute_values(mesh.attributes["freestyle_edge"], "value", 1, bool)
    np.testing.assert_array_equal(got, user_marks)
    created = mods["write"].write_character(bpy.context, obj, payload)
    got = attribute_values(mesh.attributes["freestyle_edge"], "value", 1, bool)
    assert np.flatnonzero(got).tolist() == [3, 5, 7, 9] and created["freestyle_edges"] == 4
    with pytest.raises(mods["write"].PayloadError, match=r"freestyle_edges\[1\] = \[0, 40\]: the mesh has no edge"):
        mods["write"].write_character(bpy.context, obj, {"freestyle_edges": [pairs[0], [0, 40]]})
    mesh.attributes.remove(mesh.attributes["freestyle_edge"])
    mesh.attributes.new("freestyle_edge", "FLOAT", "EDGE")
    with pytest.raises(mods["write"].PayloadError, match="BOOLEAN EDGE"):
        mods["write"].write_character(bpy.context, obj, payload)


def test_vertex_colours_go_to_the_core_as_srgb(mods):
    obj = uv_sphere()
    mesh = obj.data
    rng = np.random.default_rng(4)
    point = rng.random((len(mesh.vertices), 4)).astype(np.float32)
    attribute = mesh.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
    attribute.data.foreach_set("color", point.reshape(-1))
    mesh.color_attributes.active_color = attribute
    data = mods["read"].read_mesh(obj, bpy.context.evaluated_depsgraph_get())
    got = mods["sheet_io"].vertex_colours_srgb(mesh, data)
    np.testing.assert_allclose(got, mods["render"].linear_to_srgb(point[:, :3]), atol=1e-6)
    corner = mesh.color_attributes.new("CornerCol", "FLOAT_COLOR", "CORNER")
    corner_verts = data["corner_verts"].astype(np.int64)
    corner.data.foreach_set("color", point[corner_verts].reshape(-1))
    mesh.color_attributes.active_color = corner
    data = mods["read"].read_mesh(obj, bpy.context.evaluated_depsgraph_get())
    got = mods["sheet_io"].vertex_colours_srgb(mesh, data)  # corners of a vertex agree: their mean is it
    np.testing.assert_allclose(got, mods["render"].linear_to_srgb(point[:, :3]), atol=1e-5)


# ---------------------------------------------------------------- the preview


def test_preview_renders_flat_colours_lines_and_visible_decals(mods, tmp_path):
    obj = uv_sphere()
    yaws = (0.0, 180.0)
    result, tri_polygon, _ = hand_made_result(obj, mods, yaws)
    mods["sheet_io"].write_sheet_result(
        bpy.context, obj, tri_polygon, result, view_sources(drawing_files(tmp_path, yaws), yaws))
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 321, 123
    camera_data = bpy.data.cameras.new("UserCam")
    user_camera = bpy.data.objects.new("UserCam", camera_data)
    scene.collection.objects.link(user_camera)
    scene.camera = user_camera
    use_freestyle = scene.render.use_freestyle
    line_sets = len(bpy.context.view_layer.freestyle_settings.linesets)
    styles = len(bpy.data.linestyles)

    out = str(tmp_path / "preview.png")
    image, renders = mods["render"].preview_sheet(bpy.context, obj, out, line_thickness=1.5, samples=4)

    assert os.path.isfile(out) and tuple(image.size) == (2 * RES, 2 * RES)
    assert image.filepath == out
    # Settings put back.
    assert scene.render.engine == "BLENDER_WORKBENCH"
    assert (scene.render.resolution_x, scene.render.resolution_y) == (321, 123)
    assert scene.camera == user_camera and scene.render.use_freestyle == use_freestyle
    assert len(bpy.context.view_layer.freestyle_settings.linesets) == line_sets
    assert len(bpy.data.linestyles) == styles
    assert not obj.hide_render and not bpy.data.objects["Ball_decals"].hide_render

    front, back = renders
    for render in renders:
        assert render.shape == (RES, RES, 4)
        inside = render[..., 3] > 0.5
        # The deformed sphere (radius 1.1 of a 2.6 frame) covers ~56 % of the frame.
        assert 0.45 < inside.mean() < 0.65
        # Silhouette: opaque pixels next to transparent ones are drawn dark.
        padded = np.pad(inside, 1)
        rim = inside & ~(padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:])
        dark = render[..., :3].max(axis=2) < 0.35
        assert dark[rim].mean() > 0.6, dark[rim].mean()
        # Flat colours: the top cap shows palette 0 (red), the bottom palette 2 (blue).
        top, bottom = render[int(RES * 0.25), RES // 2, :3], render[int(RES * 0.78), RES // 2, :3]
        np.testing.assert_allclose(top, PALETTE[0], atol=0.06)
        np.testing.assert_allclose(bottom, PALETTE[2], atol=0.06)
        # Palette boundaries (marked edges) draw lines inside the silhouette:
        # the rings at object z = 1.1 * cos(3 pi / 8) + 0.05 = 0.471 and
        # 1.1 * -cos(3 pi / 8) + 0.05 = -0.371 land on rows 20.4 and 41.1.
        column = render[:, RES // 2, :3].max(axis=1) < 0.35
        for row in (20.4, 41.1):
            assert column[int(row) - 2:int(row) + 3].any(), row
        assert not column[26:37].any()  # no line across the flat band
    # Decals: yellow on the front, hidden behind the body in the back view.
    def yellow(render):
        rgb = render[..., :3]
        return np.count_nonzero((rgb[..., 0] > 0.8) & (rgb[..., 1] > 0.7) & (rgb[..., 2] < 0.3))

    assert yellow(front) >= 30, yellow(front)
    assert yellow(back) == 0
    # The sheet: drawings (a blue disc on white) above, renders below.
    sheet = np.empty(4 * RES * RES * 4, np.float32)
    image.pixels.foreach_get(sheet)
    sheet = sheet.reshape(2 * RES, 2 * RES, 4)[::-1]
    np.testing.assert_allclose(sheet[2, 2, :3], 1.0, atol=0.01)  # page corner
    np.testing.assert_allclose(sheet[RES // 2, RES // 2, :3], (0.2, 0.3, 0.9), atol=0.01)
    np.testing.assert_allclose(sheet[RES + RES // 4, RES // 2, :3], front[RES // 4, RES // 2, :3], atol=0.01)


def test_preview_restores_render_settings_on_error(mods, tmp_path, monkeypatch):
    obj = uv_sphere()
    yaws = (0.0, 180.0)
    result, tri_polygon, _ = hand_made_result(obj, mods, yaws)
    mods["sheet_io"].write_sheet_result(
        bpy.context, obj, tri_polygon, result, view_sources(drawing_files(tmp_path, yaws), yaws))
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    hidden_before = {o.name: o.hide_render for o in scene.objects}

    def state():
        layer = bpy.context.view_layer
        return (scene.render.engine, scene.render.use_freestyle, layer.use_freestyle,
                [(ls.name, ls.show_render) for ls in layer.freestyle_settings.linesets],
                len(bpy.data.linestyles), scene.camera, scene.view_settings.view_transform,
                scene.cycles.samples, scene.render.filepath, scene.render.film_transparent)

    before = state()
    original = mods["render"].render_camera
    calls = {"n": 0}

    def second_view_fails(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            assert scene.render.engine == "CYCLES" and scene.render.use_freestyle
            raise RuntimeError("injected render failure")
        return original(*args, **kwargs)

    monkeypatch.setattr(mods["render"], "render_camera", second_view_fails)
    with pytest.raises(RuntimeError, match="injected render failure"):
        mods["render"].preview_sheet(bpy.context, obj, str(tmp_path / "p.png"), samples=1)
    assert state() == before
    assert {o.name: o.hide_render for o in scene.objects} == hidden_before
    assert not os.path.exists(tmp_path / "p.png")


def test_preview_operator_needs_a_reconstruction(mods, tmp_path):
    uv_sphere()
    with pytest.raises(RuntimeError, match="has no fitted cameras"):
        bpy.ops.limber.model_sheet_preview(filepath=str(tmp_path / "p.png"))


# ------------------------------------------------------------ operator errors


def _images(sizes):
    return [bpy.data.images.new(f"draw{i}", w, h, alpha=True) for i, (w, h) in enumerate(sizes)]


def _opaque(image):
    pixels = np.ones(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_set(pixels)
    return image


def test_operator_rejects_bad_inputs_before_any_work(mods, tmp_path):
    op = bpy.ops.limber.reconstruct_from_model_sheet
    a, b, c = (_opaque(i) for i in _images([(32, 32), (32, 32), (40, 32)]))
    # No mesh selected.
    before = fingerprint()
    with pytest.raises(RuntimeError, match="select the base mesh"):
        op(views=[{"name": a.name, "yaw": 0.0}])
    uv_sphere()
    before = fingerprint()
    with pytest.raises(RuntimeError, match="no drawings"):
        op()
    with pytest.raises(RuntimeError, match="share one size"):
        op(views=[{"name": a.name, "yaw": 0.0}, {"name": c.name, "yaw": 90.0}])
    with pytest.raises(RuntimeError, match="same yaw"):
        op(views=[{"name": a.name, "yaw": 0.0}, {"name": b.name, "yaw": 360.0}])
    with pytest.raises(RuntimeError, match="no image named 'nope'"):
        op(views=[{"name": "nope", "yaw": 0.0}])
    with pytest.raises(RuntimeError, match=r"decal 0: view 3 is not a view index"):
        op(views=[{"name": a.name, "yaw": 0.0}], decals=[{"name": b.name, "view": 3}])
    with pytest.raises(RuntimeError, match="config_json must be a JSON object"):
        op(views=[{"name": a.name, "yaw": 0.0}], config_json="[1]")
    # Folders: missing, without sheet.json, listing missing files.
    with pytest.raises(RuntimeError, match="does not exist"):
        op(folder=str(tmp_path / "absent"))
    with pytest.raises(RuntimeError, match="has no sheet.json"):
        op(folder=str(tmp_path))
    (tmp_path / "sheet.json").write_text(json.dumps(
        {"views": [{"file": "view_0.png", "yaw": 0}], "decals": [{"file": "decal_0.png", "view": 0}]}))
    with pytest.raises(RuntimeError, match="files that do not exist"):
        op(folder=str(tmp_path))
    # The panel's settings go through the same checks.
    settings = bpy.context.scene.limber_sheet
    settings.source = "IMAGES"
    with pytest.raises(RuntimeError, match="no drawings"):
        op(use_scene_settings=True)
    bpy.ops.limber.sheet_list_edit(which="VIEWS", action="ADD")
    bpy.ops.limber.sheet_list_edit(which="VIEWS", action="ADD")
    assert [v.yaw for v in settings.views] == [0.0, 90.0]
    with pytest.raises(RuntimeError, match="view 0 has no image"):
        op(use_scene_settings=True)
    settings.views[0].image, settings.views[1].image = a, c
    with pytest.raises(RuntimeError, match="share one size"):
        op(use_scene_settings=True)
    settings.views.clear()
    settings.source = "FOLDER"
    # A base mesh whose modifiers change its topology cannot take the result back.
    obj = bpy.context.active_object
    obj.modifiers.new("Subdivision", "SUBSURF")
    with pytest.raises(RuntimeError, match="modifiers change the topology"):
        op(views=[{"name": a.name, "yaw": 0.0}])
    obj.modifiers.clear()
    assert fingerprint() == before


def test_panel_and_operators_are_registered(mods):
    assert hasattr(bpy.types, "LIMBER_PT_model_sheet")
    assert bpy.types.LIMBER_PT_model_sheet.bl_parent_id == "LIMBER_PT_main"
    assert hasattr(bpy.ops.limber, "reconstruct_from_model_sheet")
    assert hasattr(bpy.ops.limber, "model_sheet_preview")
    cls = mods["sheet"].LIMBER_OT_reconstruct_from_model_sheet
    assert cls.bl_options == {"UNDO"}  # no Adjust Last Operation redo of the fit
    assert bpy.context.scene.limber_sheet.seed == 0


def test_operator_reads_a_sheet_folder_and_writes_onto_a_copy(mods, tmp_path, monkeypatch):
    """The operator's whole path (folder -> core inputs -> copy -> write-back
    -> preview operator) with a stand-in for the core call that checks the
    contract's inputs and answers with the hand-made result."""
    source = uv_sphere()
    yaws = (0.0, 180.0)
    result, _, polygon_labels = hand_made_result(source, mods, yaws)
    paths = drawing_files(tmp_path, yaws)
    decal = np.zeros((RES, RES, 4), np.float32)
    decal[10:20, 30:40] = 1.0
    write_png(decal, str(tmp_path / "decal_0.png"))
    (tmp_path / "sheet.json").write_text(json.dumps({
        "views": [{"file": os.path.basename(p), "yaw": yaw} for p, yaw in zip(paths, yaws)],
        "decals": [{"file": "decal_0.png", "view": 1}],
        "truth": {"ignored": True},
    }))
    source_before = fingerprint()[source.name]
    seen = {}

    def stand_in(*, positions, triangles, vertex_colours, views, decals, config, job):
        seen.update(config=config, yaws=[v["yaw"] for v in views])
        assert positions.dtype == np.float32 and positions.shape == (len(source.data.vertices), 3)
        assert triangles.dtype == np.uint32 and triangles.shape[1] == 3
        assert vertex_colours is None
        for view in views:
            assert view["image"].dtype == np.float32 and view["image"].shape == (RES, RES, 4)
            assert view["mask"] is None
        # The drawing's disc colour comes through as sRGB, row 0 on top.
        np.testing.assert_allclose(views[0]["image"][RES // 2, RES // 2], (0.2, 0.3, 0.9, 1.0), atol=0.003)
        assert views[0]["image"][0, 0, 3] == 0.0
        if not decals:  # the run from Image datablocks gives none
            return result
        (mask_view,) = decals
        assert mask_view["view"] == 1 and mask_view["mask"].dtype == np.uint8
        assert set(np.unique(mask_view["mask"]).tolist()) == {0, 1}
        assert mask_view["mask"][10:20, 30:40].all() and mask_view["mask"].sum() == 100
        assert isinstance(job, limber_core.Job)
        return result

    monkeypatch.setattr(limber_core, "model_sheet", stand_in, raising=False)
    bpy.context.view_layer.objects.active = source
    done = bpy.ops.limber.reconstruct_from_model_sheet(
        folder=str(tmp_path), seed=7, config_json='{"views_iterations": 3}')
    assert done == {"FINISHED"}
    assert seen == {"config": {"seed": 7, "views_iterations": 3}, "yaws": [0.0, 180.0]}
    assert fingerprint()[source.name] == source_before  # the source is left as it was
    copy = bpy.context.active_object
    assert copy.name == "Ball_limber" and copy.select_get()
    keys = mods["read"].read_shape_keys(copy)
    np.testing.assert_allclose(keys["positions"][1], result["positions"], atol=1e-6)
    labels = attribute_values(copy.data.attributes["limber_palette_label"], "value", 1, np.int32)
    np.testing.assert_array_equal(labels, polygon_labels)
    assert bpy.data.objects["Ball_limber_decals"].parent == copy
    assert bpy.data.objects["Ball_limber_view_1"]["limber_drawing"] == paths[1]
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["object"] == "Ball_limber" and last["source"] == "Ball"

    out = tmp_path / "op_preview.png"
    assert bpy.ops.limber.model_sheet_preview(filepath=str(out), samples=2) == {"FINISHED"}
    assert tuple(bpy.data.images["Ball_limber sheet preview"].size) == (2 * RES, 2 * RES)
    # A second run, from Image datablocks, makes new, non-colliding names and
    # previews from those images.
    images = [bpy.data.images.load(path) for path in paths]
    bpy.context.view_layer.objects.active = source
    done = bpy.ops.limber.reconstruct_from_model_sheet(
        views=[{"name": image.name, "yaw": yaw} for image, yaw in zip(images, yaws)])
    assert done == {"FINISHED"}
    assert seen["config"] == {"seed": 0}
    second = bpy.context.active_object
    assert second.name == "Ball_limber.001" and second["limber_sheet_cameras"] == "Limber Sheet Views.001"
    camera = bpy.data.objects["Ball_limber.001_view_0"]
    assert camera["limber_drawing_image"] == images[0].name and "limber_drawing" not in camera
    assert bpy.ops.limber.model_sheet_preview(filepath=str(tmp_path / "second.png"), samples=1) == {"FINISHED"}


class _Recorder:
    """Stands in for a UILayout: checks every property and operator the
    panel names exists (a panel cannot draw without a window)."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):  # row(), column(), box(), label(), ...
        return lambda *args, **kwargs: self

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))

    def template_list(self, list_type, list_id, data, collection, active_data, active, **kwargs):
        assert hasattr(bpy.types, list_type)
        assert collection in data.bl_rna.properties and active in active_data.bl_rna.properties
        self.log.append(("list", collection))

    def operator(self, idname, **kwargs):
        category, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, category), name), idname
        properties = getattr(getattr(bpy.ops, category), name).get_rna_type().properties
        self.log.append(("operator", idname))
        log = self.log

        class Properties:
            def __setattr__(self, key, value):
                assert key in properties, (idname, key)
                log.append(("set", key, value))

        return Properties()


def test_panel_draws_the_model_sheet_controls(mods):
    panel_class = bpy.types.LIMBER_PT_model_sheet
    assert panel_class.bl_parent_id == "LIMBER_PT_main" and panel_class.bl_category == "Limber"
    settings = bpy.context.scene.limber_sheet
    for source in ("FOLDER", "IMAGES"):
        settings.source = source
        log = []
        panel = type("P", (), {"layout": _Recorder(log)})()
        panel_class.draw(panel, bpy.context)
        names = {entry[1] for entry in log}
        assert {"limber.reconstruct_from_model_sheet", "limber.model_sheet_preview", "seed",
                "line_thickness", "preview_path"} <= names
        assert ("folder" in names) == (source == "FOLDER")
        assert ({"views", "decals"} <= names) == (source == "IMAGES")
        assert ("set", "use_scene_settings", True) in log


# --------------------------------------------------------------- end to end


@pytest.mark.skipif(not hasattr(limber_core, "model_sheet"), reason="limber_core.model_sheet not built yet")
def test_operator_end_to_end_on_a_rendered_sheet(mods, tmp_path):
    """Draw a sheet by rendering a labelled sphere (the layered render), then
    fit a smaller plain sphere to it with the operator."""
    truth = uv_sphere("Truth")
    yaws = (0.0, 90.0, 180.0)
    result, tri_polygon, _ = hand_made_result(truth, mods, yaws)
    result["decal_points"] = result["decal_points"][:0]
    result["decal_colours"] = result["decal_colours"][:0]
    result["decal_views"] = result["decal_views"][:0]
    result["cameras"] = [sheet_camera(yaw, resolution=128) for yaw in yaws]
    mods["sheet_io"].write_sheet_result(
        bpy.context, truth, tri_polygon, result, view_sources(drawing_files(tmp_path, yaws, 128), yaws))
    _, renders = mods["render"].preview_sheet(bpy.context, truth, str(tmp_path / "truth.png"), samples=4)
    sheet_dir = tmp_path / "sheet"
    sheet_dir.mkdir()
    for index, render in enumerate(renders):
        write_png(render, str(sheet_dir / f"view_{index}.png"))
    (sheet_dir / "sheet.json").write_text(json.dumps(
        {"views": [{"file": f"view_{i}.png", "yaw": yaw} for i, yaw in enumerate(yaws)], "decals": []}))
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    base = uv_sphere("Base")
    base.scale = (0.9, 0.9, 0.9)
    bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    assert bpy.ops.limber.reconstruct_from_model_sheet(folder=str(sheet_dir), seed=1) == {"FINISHED"}
    out = bpy.context.active_object
    assert out.name == "Base_limber" and out.data.shape_keys.key_blocks["Limber Sheet"].value == 1.0
    labels = attribute_values(out.data.attributes["limber_palette_label"], "value", 1, np.int32)
    assert len(np.unique(labels)) >= 2
    cameras = bpy.data.collections[out["limber_sheet_cameras"]].objects
    assert len(cameras) == 3
    assert json.loads(bpy.context.window_manager["limber_last_report"])["report"]
    # The fit rendered through its fitted cameras covers the drawings' silhouettes.
    _, fitted = mods["render"].preview_sheet(bpy.context, out, str(tmp_path / "fit.png"), samples=2)
    for drawing, render in zip(renders, fitted):
        a, b = drawing[..., 3] > 0.5, render[..., 3] > 0.5
        assert np.count_nonzero(a & b) / np.count_nonzero(a | b) > 0.85
