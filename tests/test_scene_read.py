"""scene_read in real bpy: each reader against a slow per-element reference or
a known construction, the scene left untouched, and clear errors."""

import os
import sys

import bpy
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "blend_fixtures"))
import make_fixtures as mf  # noqa: E402

scene_read = mf.load_addon_module("scene_read")
scene_write = mf.load_addon_module("scene_write")


@pytest.fixture
def empty_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def datablock_names():
    return {kind: sorted(i.name for i in getattr(bpy.data, kind))
            for kind in ("objects", "meshes", "node_groups", "images", "actions")}


# ---------------------------------------------------------------------- mesh


def _save_png(path, pixels_top_first):
    height, width = pixels_top_first.shape[:2]
    image = bpy.data.images.new("tmp_save", width, height, alpha=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels_top_first[::-1]).reshape(-1))
    image.filepath_raw = path
    image.file_format = "PNG"
    image.save()
    bpy.data.images.remove(image)


def test_read_mesh_matches_per_element_reference(empty_scene, tmp_path):
    obj = mf.tube_mesh("Body", rings=5, segments=6)
    obj.location = (0.5, -1.0, 2.0)
    obj.rotation_euler = (0.1, 0.2, 0.3)
    subdivision = obj.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels = 1
    mesh = obj.data
    rng = np.random.default_rng(0)
    point_colors = mesh.color_attributes.new("pc", "FLOAT_COLOR", "POINT")
    point_colors.data.foreach_set("color", rng.uniform(0, 1, len(mesh.vertices) * 4).astype(np.float32))
    mesh.color_attributes.new("cc", "BYTE_COLOR", "CORNER")
    plain = bpy.data.materials.new("Plain")
    plain.diffuse_color = (0.2, 0.4, 0.6, 1.0)
    if plain.node_tree is not None:  # 5.0 materials always have nodes
        plain.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.2, 0.4, 0.6, 1.0)
    textured = bpy.data.materials.new("Textured")
    if textured.node_tree is None:  # 4.5: materials start without nodes
        textured.use_nodes = True
    principled = textured.node_tree.nodes["Principled BSDF"]
    principled.inputs["Base Color"].default_value = (0.9, 0.1, 0.1, 1.0)
    png = str(tmp_path / "albedo.png")
    _save_png(png, np.ones((4, 4, 4), np.float32))
    texture = textured.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = bpy.data.images.load(png)
    textured.node_tree.links.new(texture.outputs["Color"], principled.inputs["Base Color"])
    mesh.materials.append(plain)
    mesh.materials.append(textured)
    face_material = (np.arange(len(mesh.polygons)) % 2).astype(np.int32)
    mesh.polygons.foreach_set("material_index", face_material)
    mesh.update()

    depsgraph = bpy.context.evaluated_depsgraph_get()
    got = scene_read.read_mesh(obj, depsgraph)

    evaluated = obj.evaluated_get(depsgraph)
    reference = evaluated.to_mesh()
    try:
        assert len(reference.vertices) > len(mesh.vertices)  # the modifier was applied
        np.testing.assert_array_equal(got["positions"], np.array([v.co for v in reference.vertices], np.float32))
        np.testing.assert_array_equal(got["triangles"], np.array([t.vertices[:] for t in reference.loop_triangles], np.uint32))
        np.testing.assert_array_equal(got["tri_loops"], np.array([t.loops[:] for t in reference.loop_triangles], np.uint32))
        np.testing.assert_array_equal(got["corner_verts"], np.array([c.vertex_index for c in reference.loops], np.uint32))
        np.testing.assert_array_equal(got["normals"], np.array([n.vector for n in reference.vertex_normals], np.float32))
        np.testing.assert_array_equal(got["uvs"], np.array([u.vector for u in reference.uv_layers.active.uv], np.float32))
        np.testing.assert_array_equal(got["tri_material"], np.array([t.material_index for t in reference.loop_triangles], np.int32))
        for name in ("pc", "cc"):
            attribute = reference.color_attributes[name]
            domain, data = got["colors"][name]
            assert domain == attribute.domain
            np.testing.assert_array_equal(data, np.array([c.color for c in attribute.data], np.float32))
    finally:
        evaluated.to_mesh_clear()
    assert got["triangles"].dtype == np.uint32 and got["triangles"].flags.c_contiguous
    assert got["positions"].dtype == np.float32 and got["positions"].flags.c_contiguous
    assert set(np.unique(got["tri_material"])) == {0, 1}
    np.testing.assert_allclose(got["material_colors"], [[0.2, 0.4, 0.6, 1.0], [0.9, 0.1, 0.1, 1.0]], atol=1e-6)
    assert got["images"] == {0: None, 1: os.path.normpath(png)}
    np.testing.assert_array_equal(got["world_from_object"], np.array(obj.matrix_world, np.float32))


def test_read_mesh_without_uvs_or_materials(empty_scene):
    obj = mf.tube_mesh("Bare", rings=3, segments=3)
    obj.data.uv_layers.remove(obj.data.uv_layers[0])
    got = scene_read.read_mesh(obj, bpy.context.evaluated_depsgraph_get())
    assert "uvs" not in got
    assert got["material_colors"].shape == (0, 4) and got["images"] == {}
    assert got["triangles"].shape == (2 * 2 * 3, 3)


def test_read_mesh_rejects_non_geometry(empty_scene):
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    with pytest.raises(scene_read.SceneDataError, match="no mesh geometry"):
        scene_read.read_mesh(empty, bpy.context.evaluated_depsgraph_get())


# ---------------------------------------------------------- keys and groups


def test_read_shape_keys(empty_scene):
    obj = mf.tube_mesh("Body", rings=4, segments=5)
    basis = obj.shape_key_add(name="Basis", from_mix=False)
    smile = obj.shape_key_add(name="Smile", from_mix=False)
    frown = obj.shape_key_add(name="Frown", from_mix=False)
    frown.relative_key = smile
    smile.value, frown.value = 0.25, 0.75
    rng = np.random.default_rng(1)
    offsets = rng.normal(size=(len(obj.data.vertices), 3)).astype(np.float32)
    base = np.array([p.co for p in basis.data], np.float32)
    smile.data.foreach_set("co", (base + offsets).reshape(-1))
    got = scene_read.read_shape_keys(obj)
    assert got["names"] == ["Basis", "Smile", "Frown"]
    np.testing.assert_array_equal(got["relative_to"], [0, 0, 1])
    np.testing.assert_array_equal(got["values"], np.array([basis.value, 0.25, 0.75], np.float32))
    np.testing.assert_array_equal(got["positions"][1], base + offsets)
    np.testing.assert_array_equal(got["positions"][2], base)
    bare = mf.tube_mesh("Bare", rings=2, segments=3)
    assert scene_read.read_shape_keys(bare)["positions"].shape == (0, 6, 3)


def test_read_vertex_groups_matches_per_vertex_reference_and_leaves_scene(empty_scene):
    obj = mf.tube_mesh("Body", rings=6, segments=7)
    rng = np.random.default_rng(2)
    for g in range(4):
        group = obj.vertex_groups.new(name=f"g{g}")
        for v in rng.choice(len(obj.data.vertices), 20, replace=False).tolist():
            group.add([v], float(rng.uniform(0.01, 1.0)), "REPLACE")
    obj.modifiers.new("Subdivision", "SUBSURF")  # must not affect the original-mesh read
    before = datablock_names()
    got = scene_read.read_vertex_groups(obj)
    assert datablock_names() == before
    reference = np.zeros((len(obj.data.vertices), 4), np.float32)
    for vertex in obj.data.vertices:
        for element in vertex.groups:
            reference[vertex.index, element.group] = element.weight
    assert got["names"] == ["g0", "g1", "g2", "g3"]
    np.testing.assert_array_equal(got["weights"], reference)
    assert [g.name for g in obj.vertex_groups] == got["names"]
    empty = mf.tube_mesh("None", rings=2, segments=3)
    assert scene_read.read_vertex_groups(empty)["weights"].shape == (6, 0)


# ------------------------------------------------------------------ armature


def test_read_armature_orders_parents_first_and_recovers_rolls(empty_scene):
    data = bpy.data.armatures.new("Rig")
    arm_obj = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(arm_obj)
    arm_obj.location = (1.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    rng = np.random.default_rng(3)
    # Children created before parents, and one bone pointing straight down -Y
    # (the degenerate branch of Blender's roll convention).
    tip = data.edit_bones.new("tip")
    root = data.edit_bones.new("root")
    mid = data.edit_bones.new("mid")
    down = data.edit_bones.new("down")
    root.head, root.tail = (0, 0, 0), (0, 0, 1)
    mid.head, mid.tail = (0, 0, 1), (0.3, 0.1, 2)
    tip.head, tip.tail = (0.3, 0.1, 2), (0.2, 0.5, 2.6)
    down.head, down.tail = (0, 0, 1), (0, -1, 1)
    for bone in (root, mid, tip, down):
        bone.roll = float(rng.uniform(-3, 3))
    mid.parent, tip.parent, down.parent = root, mid, root
    down.use_deform = False
    bpy.ops.object.mode_set(mode="EDIT")
    rolls = {b.name: b.roll for b in data.edit_bones}
    bpy.ops.object.mode_set(mode="OBJECT")

    got = scene_read.read_armature(arm_obj)
    names = got["bone_names"]
    assert sorted(names) == ["down", "mid", "root", "tip"]
    for index, parent in enumerate(got["parents"]):
        assert parent < index
        expected = data.bones[names[index]].parent
        assert (expected.name if expected else None) == (names[parent] if parent >= 0 else None)
    for index, name in enumerate(names):
        bone = data.bones[name]
        np.testing.assert_array_equal(got["armature_from_bone_rest"][index], np.array(bone.matrix_local, np.float32))
        np.testing.assert_array_equal(got["heads"][index], np.array(bone.head_local, np.float32))
        np.testing.assert_array_equal(got["tails"][index], np.array(bone.tail_local, np.float32))
        assert got["deform"][index] == bone.use_deform
        assert abs(float(got["rolls"][index]) - rolls[name]) < 1e-5, name
    np.testing.assert_array_equal(got["world_from_armature"], np.array(arm_obj.matrix_world, np.float32))
    with pytest.raises(scene_read.SceneDataError, match="expected one of"):
        scene_read.read_armature(mf.tube_mesh("Mesh", 2, 3))


def _wrapped(a):
    """Angles mapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, np.float64), 2 * np.pi)


def test_rolls_agree_with_blender_and_the_core_near_minus_y(addon):
    """Blender's own rolls are the reference: edit bones with known heads,
    tails and rolls, several pointing within a degree of -Y (where Blender
    recomputes 1 + y by a series, down to 0.02 degrees), one inside its
    critical distance (0.01 degrees) and one exactly along -Y; the rolls
    Blender stores (read back in edit mode, its mat3_vec_to_roll) agree with
    scene_read's numpy copy and with the core's skel::blender (through the
    round-trip fixture, which takes rest matrices and returns rolls). The
    rig-from-motion copy this replaced cut over to a half turn at
    1 + y < 1e-5 (0.26 degrees) and disagreed below that."""
    import limber_core

    data = bpy.data.armatures.new("Rolls")
    arm_obj = bpy.data.objects.new("Rolls", data)
    bpy.context.scene.collection.objects.link(arm_obj)
    bpy.context.view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    rng = np.random.default_rng(11)
    directions = {"up": (0.0, 0.0, 1.0), "side": (-1.0, 0.0, 0.0), "slant": (0.3, -0.5, 0.8),
                  "plus_y": (0.0, 1.0, 0.0), "minus_y": (0.0, -1.0, 0.0)}
    for degrees in (1.0, 0.5, 0.25, 0.1, 0.05, 0.02, 0.01):
        a = np.radians(degrees)
        directions[f"near_{degrees}"] = (np.sin(a) * 0.6, -np.cos(a), np.sin(a) * 0.8)
    set_rolls = {}
    for index, (name, direction) in enumerate(directions.items()):
        bone = data.edit_bones.new(name)
        bone.head = (0.1 * index, 0.0, 0.0)
        bone.tail = tuple(np.array(bone.head) + 0.5 * np.array(direction))
        bone.roll = set_rolls[name] = float(rng.uniform(-3, 3))
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.object.mode_set(mode="EDIT")
    blender = {b.name: b.roll for b in data.edit_bones}
    bpy.ops.object.mode_set(mode="OBJECT")

    got = scene_read.read_armature(arm_obj)
    names = got["bone_names"]
    want = np.array([blender[n] for n in names])
    # Blender keeps the roll it was given wherever the direction is defined.
    np.testing.assert_allclose(
        _wrapped(want - [set_rolls[n] for n in names]), 0.0, atol=2e-5)
    np.testing.assert_allclose(_wrapped(got["rolls"] - want), 0.0, atol=1e-5)

    count = len(names)
    payload, _ = limber_core._roundtrip_fixture(
        positions=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32),
        triangles=np.array([[0, 1, 2]], np.uint32),
        armature={"bone_names": names, "parents": np.full(count, -1, np.int32),
                  "armature_from_bone_rest": got["armature_from_bone_rest"],
                  "bone_lengths": np.linalg.norm(got["tails"] - got["heads"], axis=1).astype(np.float32)},
        config={"surface_points": 0},
    )
    core = payload["armature"]
    assert core["bone_names"] == names
    np.testing.assert_allclose(_wrapped(core["rolls"] - want), 0.0, atol=1e-5)


# ---------------------------------------------------------------- animation


def test_sample_shape_key_and_armature_animation(empty_scene):
    obj = mf.tube_mesh("Body", rings=6, segments=6)
    payload = mf.character_payload(obj, bones=3, frames=5, shape_keys=2, seed=4,
                                   with_attributes=False, with_points=False)
    payload["actions"] = payload["actions"][:1]
    for a in payload["actions"]:
        a["rotation_quaternion"][:] = (1, 0, 0, 0)  # rest pose: only shapes move
        a["location"][:] = 0
        a["scale"][:] = 1
    scene_write.write_character(bpy.context, obj, payload)
    bpy.context.scene.frame_set(3)
    frames = scene_read.sample_mesh_animation(obj, bpy.context.evaluated_depsgraph_get(), 1, 5)
    assert bpy.context.scene.frame_current == 3
    assert frames.shape == (5, len(obj.data.vertices), 3) and frames.dtype == np.float32
    rest = np.array([v.co for v in obj.data.vertices], np.float32)
    values = payload["shape_keys"]["animation"]["values"]
    deltas = payload["shape_keys"]["deltas"]
    expected = rest[None] + np.einsum("fs,svc->fvc", values, deltas)
    np.testing.assert_allclose(frames, expected, atol=1e-5)


def test_sample_meshes_reads_each_object_and_its_world_matrix(empty_scene):
    """Several objects at one frame change per frame: object-space vertices
    as sample_mesh_animation gives them, and the world matrix each frame;
    to_world puts them where Blender shows them."""
    scene = bpy.context.scene
    carrier = bpy.data.objects.new("Carrier", None)
    scene.collection.objects.link(carrier)
    carrier.location = (0.0, 0.0, 0.0)
    carrier.keyframe_insert("location", frame=1)
    carrier.location = (1.0, 2.0, 0.5)
    carrier.rotation_euler = (0.0, 0.0, 0.7)
    carrier.keyframe_insert("location", frame=4)
    carrier.keyframe_insert("rotation_euler", frame=4)
    carried = mf.tube_mesh("Carried", rings=4, segments=5)
    carried.parent = carrier
    carried.scale = (2.0, 2.0, 2.0)
    still = mf.tube_mesh("Still", rings=3, segments=4)
    still.location = (-1.0, 0.0, 0.0)
    scene.frame_set(2)
    got = scene_read.sample_meshes([carried, still], 1, 4)
    assert scene.frame_current == 2
    assert [g["positions"].shape for g in got] == [
        (4, len(carried.data.vertices), 3), (4, len(still.data.vertices), 3)
    ]
    for obj, sample in zip((carried, still), got):
        np.testing.assert_array_equal(
            sample["positions"], scene_read.sample_mesh_animation(obj, None, 1, 4)
        )
        assert sample["world_from_object"].shape == (4, 4, 4)
    world = scene_read.to_world(got[0]["positions"], got[0]["world_from_object"])
    for offset, frame in enumerate(range(1, 5)):
        scene.frame_set(frame)
        matrix = carried.matrix_world
        want = np.array([matrix @ v.co for v in carried.data.vertices], np.float32)
        np.testing.assert_allclose(world[offset], want, atol=1e-5)
        np.testing.assert_allclose(got[0]["world_from_object"][offset], np.array(matrix), atol=1e-6)
        np.testing.assert_allclose(
            scene_read.to_world(got[1]["positions"][offset], got[1]["world_from_object"][offset]),
            got[1]["positions"][offset] + np.array([-1.0, 0.0, 0.0], np.float32), atol=1e-6,
        )
    assert np.abs(world[3] - world[0]).max() > 0.5
    with pytest.raises(scene_read.SceneDataError, match="before frame_start"):
        scene_read.sample_meshes([carried], 4, 1)


def test_sample_alembic_mesh_cache(empty_scene, tmp_path):
    obj = mf.tube_mesh("Wave", rings=5, segments=5)
    payload = mf.character_payload(obj, bones=1, frames=4, shape_keys=1, seed=6,
                                   with_attributes=False, with_points=False)
    scene_write.write_character(bpy.context, obj, {"shape_keys": payload["shape_keys"]})
    expected = scene_read.sample_mesh_animation(obj, None, 1, 4)
    path = str(tmp_path / "wave.abc")
    bpy.ops.wm.alembic_export(filepath=path, start=1, end=4)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.alembic_import(filepath=path)
    imported = [o for o in bpy.data.objects if o.type == "MESH"][0]
    assert any(m.type == "MESH_SEQUENCE_CACHE" for m in imported.modifiers)
    got = scene_read.sample_mesh_animation(imported, None, 1, 4)
    assert got.shape == expected.shape
    # Alembic stores Y-up; the importer converts back. Compare per frame up
    # to the cache's float precision.
    np.testing.assert_allclose(got, expected, atol=1e-5)
    assert np.abs(got[0] - got[3]).max() > 1e-3


def test_sample_rejects_changing_vertex_count(empty_scene):
    obj = mf.tube_mesh("Grow", rings=6, segments=6)
    build = obj.modifiers.new("Build", "BUILD")
    build.frame_start, build.frame_duration = 1, 4
    with pytest.raises(scene_read.SceneDataError, match="constant topology"):
        scene_read.sample_mesh_animation(obj, None, 1, 5)
    assert bpy.context.scene.frame_current == 1
    with pytest.raises(scene_read.SceneDataError, match="before frame_start"):
        scene_read.sample_mesh_animation(obj, None, 5, 1)


# ----------------------------------------------------------- image sequences


def _srgb_to_linear(v):
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _frames(count, height, width, seed):
    rng = np.random.default_rng(seed)
    # Multiples of 1/255 survive 8-bit files exactly.
    return (rng.integers(0, 256, (count, height, width, 4)) / 255.0).astype(np.float32)


def test_png_folder_with_alpha_natural_order(empty_scene, tmp_path):
    frames = _frames(3, 5, 7, seed=0)
    frames[..., 3] = np.where(frames[..., 3] > 0.5, 1.0, 0.0)
    names = ["frame_2.png", "frame_10.png", "frame_1.png"]
    order = [1, 2, 0]  # natural sort: 1, 2, 10
    for name, index in zip(names, order):
        _save_png(str(tmp_path / name), frames[index])
    got = scene_read.read_image_sequence(str(tmp_path))
    assert [os.path.basename(p) for p in got["paths"]] == ["frame_1.png", "frame_2.png", "frame_10.png"]
    assert got["frames"].shape == (3, 5, 7, 4) and got["frames"].dtype == np.float32
    np.testing.assert_allclose(got["frames"][..., :3], _srgb_to_linear(frames[..., :3]), atol=1e-5)
    np.testing.assert_array_equal(got["masks"], frames[..., 3])
    assert datablock_names()["images"] == []


def test_separate_masks_and_opaque_frames(empty_scene, tmp_path):
    frames = _frames(2, 4, 6, seed=1)
    frames[..., 3] = 1.0
    masks = np.zeros((2, 4, 6), np.float32)
    masks[:, 1:3, 2:5] = 1.0
    (tmp_path / "masks").mkdir()
    for index in range(2):
        _save_png(str(tmp_path / f"frame_{index:04d}.png"), frames[index])
        grey = np.repeat(masks[index][..., None], 4, axis=2)
        grey[..., 3] = 1.0
        _save_png(str(tmp_path / "masks" / f"mask_{index:04d}.png"), grey)
    got = scene_read.read_image_sequence(str(tmp_path))
    assert got["frames"].shape == (2, 4, 6, 3)
    np.testing.assert_array_equal(got["masks"], masks)
    (tmp_path / "masks" / "mask_0001.png").unlink()
    with pytest.raises(scene_read.SceneDataError, match="1 mask files"):
        scene_read.read_image_sequence(str(tmp_path))


def test_exr_is_read_linear(empty_scene, tmp_path):
    values = np.random.default_rng(2).uniform(0, 4, (3, 5, 4)).astype(np.float32)
    values[..., 3] = 0.5
    image = bpy.data.images.new("hdr", 5, 3, alpha=True, float_buffer=True)
    image.colorspace_settings.is_data = True  # save the values as given, no encoding
    image.pixels.foreach_set(np.ascontiguousarray(values[::-1]).reshape(-1))
    image.filepath_raw = str(tmp_path / "hdr_0001.exr")
    image.file_format = "OPEN_EXR"
    image.save()
    bpy.data.images.remove(image)
    got = scene_read.read_image_sequence(str(tmp_path))
    np.testing.assert_array_equal(got["frames"][0], values)  # 32-bit float EXR
    np.testing.assert_array_equal(got["masks"][0], np.full((3, 5), 0.5, np.float32))


def test_image_datablock_sequence(empty_scene, tmp_path):
    frames = _frames(3, 2, 3, seed=3)
    for index in range(3):
        _save_png(str(tmp_path / f"shot_{index + 1:03d}.png"), frames[index])
    (tmp_path / "other.png").write_bytes((tmp_path / "shot_001.png").read_bytes())
    image = bpy.data.images.load(str(tmp_path / "shot_001.png"))
    image.source = "SEQUENCE"
    got = scene_read.read_image_sequence(image)
    assert [os.path.basename(p) for p in got["paths"]] == ["shot_001.png", "shot_002.png", "shot_003.png"]
    np.testing.assert_allclose(got["frames"][..., :3], _srgb_to_linear(frames[..., :3]), atol=1e-5)
    still = bpy.data.images.load(str(tmp_path / "other.png"))
    with pytest.raises(scene_read.SceneDataError, match="not an image sequence"):
        scene_read.read_image_sequence(still)


def test_bad_image_inputs_give_clear_errors(empty_scene, tmp_path):
    with pytest.raises(scene_read.SceneDataError, match="no PNG, JPEG or EXR"):
        scene_read.read_image_sequence(str(tmp_path))
    with pytest.raises(scene_read.SceneDataError, match="is not a folder"):
        scene_read.read_image_sequence(str(tmp_path / "missing"))
    _save_png(str(tmp_path / "a_1.png"), _frames(1, 4, 4, 0)[0])
    whole = (tmp_path / "a_1.png").read_bytes()
    (tmp_path / "a_2.png").write_bytes(whole[: len(whole) // 2])
    with pytest.raises(scene_read.SceneDataError, match="a_2.png.*truncated"):
        scene_read.read_image_sequence(str(tmp_path))
    (tmp_path / "a_2.png").unlink()
    _save_png(str(tmp_path / "a_2.png"), _frames(1, 3, 4, 0)[0])
    with pytest.raises(scene_read.SceneDataError, match="share one size"):
        scene_read.read_image_sequence(str(tmp_path))
    (tmp_path / "a_2.png").write_bytes(b"not an image at all")
    with pytest.raises(scene_read.SceneDataError, match="a_2.png"):
        scene_read.read_image_sequence(str(tmp_path))
    assert datablock_names()["images"] == []


def test_jpeg_frames_have_no_alpha_and_truncation_is_caught(empty_scene, tmp_path):
    image = bpy.data.images.new("jpg", 8, 6)
    grey = np.full((6, 8, 4), 0.5, np.float32)
    grey[..., 3] = 1.0
    image.pixels.foreach_set(grey.reshape(-1))
    image.filepath_raw = str(tmp_path / "clip_0001.jpg")
    image.file_format = "JPEG"
    image.save()
    bpy.data.images.remove(image)
    got = scene_read.read_image_sequence(str(tmp_path))
    assert got["frames"].shape == (1, 6, 8, 3)
    np.testing.assert_array_equal(got["masks"], np.ones((1, 6, 8), np.float32))
    # A flat grey survives JPEG to within one 8-bit step.
    np.testing.assert_allclose(got["frames"], _srgb_to_linear(np.float32(0.5)), atol=0.01)
    whole = (tmp_path / "clip_0001.jpg").read_bytes()
    (tmp_path / "clip_0001.jpg").write_bytes(whole[:-40])
    with pytest.raises(scene_read.SceneDataError, match="not a complete JPEG"):
        scene_read.read_image_sequence(str(tmp_path))
