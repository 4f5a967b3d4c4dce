"""The public characters in tests/fixtures/ (see its README for attribution),
imported with Blender's own glTF importer and read back through scene_read:
counts checked against the files themselves."""

import json
import os
import struct
import sys

import bpy
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURES = os.path.join(REPO, "tests", "fixtures")
sys.path.insert(0, os.path.join(REPO, "blend_fixtures"))
import make_fixtures as mf  # noqa: E402

scene_read = mf.load_addon_module("scene_read")


def glb_json(path):
    """The JSON chunk of a .glb, with its binary chunk under the key "_bin"."""
    with open(path, "rb") as handle:
        data = handle.read()
    magic, _version, _length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF"
    chunk_length, chunk_type = struct.unpack_from("<II", data, 12)
    assert chunk_type == 0x4E4F534A  # JSON
    gltf = json.loads(data[20:20 + chunk_length])
    bin_start = 20 + chunk_length
    bin_length, _bin_type = struct.unpack_from("<II", data, bin_start)
    gltf["_bin"] = data[bin_start + 8:bin_start + 8 + bin_length]
    return gltf


def read_indices(gltf, accessor_index):
    """An unsigned scalar accessor (triangle indices) as a numpy array."""
    accessor = gltf["accessors"][accessor_index]
    dtype = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32}[accessor["componentType"]]
    view = gltf["bufferViews"][accessor["bufferView"]]
    offset = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    return np.frombuffer(gltf["_bin"], dtype=dtype, count=accessor["count"], offset=offset)


def import_asset(name):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    path = os.path.join(FIXTURES, name)
    bpy.ops.import_scene.gltf(filepath=path)
    return glb_json(path)


def node_name(gltf, index):
    """The Blender name the importer gives a node: its name, else its mesh's, else Node_i."""
    node = gltf["nodes"][index]
    if "name" in node:
        return node["name"]
    if "mesh" in node and "name" in gltf["meshes"][node["mesh"]]:
        return gltf["meshes"][node["mesh"]]["name"]
    return f"Node_{index}"


def mesh_nodes(gltf):
    return [dict(node, name=node_name(gltf, i)) for i, node in enumerate(gltf["nodes"]) if "mesh" in node]


def expected_counts(gltf, mesh_index):
    primitives = gltf["meshes"][mesh_index]["primitives"]
    vertices = sum(gltf["accessors"][p["attributes"]["POSITION"]]["count"] for p in primitives)
    # Blender drops triangles that repeat a vertex, so count only proper ones.
    triangles = 0
    for primitive in primitives:
        tris = read_indices(gltf, primitive["indices"]).reshape(-1, 3)
        proper = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
        triangles += int(np.count_nonzero(proper))
    return vertices, triangles


@pytest.mark.parametrize("asset", ["CesiumMan.glb", "RobotExpressive.glb"])
def test_imported_character_reads_back_with_the_files_counts(asset):
    gltf = import_asset(asset)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    joints = {j for skin in gltf["skins"] for j in skin["joints"]}
    joint_names = {node_name(gltf, j) for j in joints}

    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1
    arm = scene_read.read_armature(armatures[0])
    assert set(arm["bone_names"]) == joint_names
    assert len(arm["bone_names"]) == len(joint_names)
    # Hierarchy as in the file: a joint's Blender parent is its glTF parent joint.
    # By node index: mesh nodes may share a joint's name (RobotExpressive).
    parent_of = {}
    for index, node in enumerate(gltf["nodes"]):
        for child in node.get("children", []):
            parent_of[child] = index
    joint_by_name = {node_name(gltf, j): j for j in joints}
    for index, name in enumerate(arm["bone_names"]):
        parent = arm["parents"][index]
        assert parent < index
        file_parent = parent_of.get(joint_by_name[name])
        expected = node_name(gltf, file_parent) if file_parent in joints else None
        assert (arm["bone_names"][parent] if parent >= 0 else None) == expected, name
    lengths = np.linalg.norm(arm["tails"] - arm["heads"], axis=1)
    assert np.all(lengths > 0)

    for node in mesh_nodes(gltf):
        obj = bpy.data.objects[node["name"]]
        vertices, triangles = expected_counts(gltf, node["mesh"])
        mesh = scene_read.read_mesh(obj, depsgraph)
        assert mesh["positions"].shape == (vertices, 3), node["name"]
        assert mesh["triangles"].shape == (triangles, 3), node["name"]
        assert mesh["triangles"].max() < vertices
        assert np.all(np.isfinite(mesh["positions"]))
        primitive = gltf["meshes"][node["mesh"]]["primitives"][0]
        if "TEXCOORD_0" in primitive["attributes"]:
            assert mesh["uvs"].shape == (len(mesh["corner_verts"]), 2)
        materials = {p.get("material") for p in gltf["meshes"][node["mesh"]]["primitives"]}
        assert mesh["material_colors"].shape == (len(materials), 4)
        if "skin" in node:
            groups = scene_read.read_vertex_groups(obj)
            skin_joints = [node_name(gltf, j) for j in gltf["skins"][node["skin"]]["joints"]]
            assert set(groups["names"]) == set(skin_joints)
            assert groups["weights"].shape == (vertices, len(groups["names"]))
            # At most four influences per vertex (one JOINTS_0 set in these files)
            # and every vertex weighted.
            assert np.count_nonzero(groups["weights"], axis=1).max() <= 4
            assert np.all(groups["weights"].sum(axis=1) > 0)
        targets = gltf["meshes"][node["mesh"]].get("extras", {}).get("targetNames")
        keys = scene_read.read_shape_keys(obj)
        if targets:
            assert keys["names"] == ["Basis"] + targets
            assert keys["positions"].shape == (len(targets) + 1, vertices, 3)
            moved = np.abs(keys["positions"][1:] - keys["positions"][:1]).max(axis=(1, 2))
            assert np.all(moved > 0)
        else:
            assert keys["names"] == []

    assert len(bpy.data.actions) == len(gltf["animations"])
    named = [a["name"] for a in gltf["animations"] if "name" in a]
    if named:
        assert sorted(named) == sorted(a.name for a in bpy.data.actions)


def test_cesium_man_walk_samples_as_deforming_frames():
    gltf = import_asset("CesiumMan.glb")
    obj = bpy.data.objects[mesh_nodes(gltf)[0]["name"]]
    vertices, _ = expected_counts(gltf, mesh_nodes(gltf)[0]["mesh"])
    arm_obj = obj.parent
    start, end = (int(round(f)) for f in arm_obj.animation_data.action.frame_range)
    frames = scene_read.sample_mesh_animation(obj, bpy.context.evaluated_depsgraph_get(), start, end)
    assert frames.shape == (end - start + 1, vertices, 3)
    assert np.all(np.isfinite(frames))
    # The assigned clip moves the mesh, and consecutive frames differ.
    travel = np.linalg.norm(frames - frames[:1], axis=2).max(axis=0)
    assert travel.max() > 0.01
    assert np.all(np.abs(np.diff(frames, axis=0)).max(axis=(1, 2)) > 0)
    bpy.context.scene.frame_set(start + 5)
    single = scene_read.read_mesh(obj, bpy.context.evaluated_depsgraph_get())["positions"]
    np.testing.assert_array_equal(single, frames[5])


def test_robot_face_morphs_sample_through_shape_keys():
    gltf = import_asset("RobotExpressive.glb")
    head = bpy.data.objects["Head"]
    key = head.data.shape_keys
    block = key.key_blocks["Surprised"]
    block.value = 0.0
    block.keyframe_insert("value", frame=1)
    block.value = 1.0
    block.keyframe_insert("value", frame=3)
    frames = scene_read.sample_mesh_animation(head, bpy.context.evaluated_depsgraph_get(), 1, 3)
    keys = scene_read.read_shape_keys(head)
    surprised = keys["names"].index("Surprised")
    delta = keys["positions"][surprised] - keys["positions"][0]
    # Head is parented to a bone and not skinned, so the mesh's own space
    # sees only the shape keys (the other morphs stay at their values).
    others = frames[0] - keys["positions"][0]
    np.testing.assert_allclose(frames[2] - frames[0], delta, atol=1e-5)
    assert np.abs(delta).max() > 1e-3
    assert np.isfinite(others).all()
    head_node = [n for n in mesh_nodes(gltf) if n["name"] == "Head"][0]
    assert gltf["meshes"][head_node["mesh"]]["extras"]["targetNames"] == keys["names"][1:]
