"""Round trip through a saved .blend: write every data kind from arrays, read
it all back with scene_read, save, reopen the file (a fresh session of that
file: every Python reference is gone) and read again; both reads must be
bit-identical, and match the payload."""

import os
import sys

import bpy
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "blend_fixtures"))
import make_fixtures as mf  # noqa: E402

scene_read = mf.load_addon_module("scene_read")
scene_write = mf.load_addon_module("scene_write")

FRAMES = 6


def snapshot(target_name):
    """Everything scene_read can say about the written character, as arrays."""
    obj = bpy.data.objects[target_name]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    bpy.context.scene.frame_set(1)
    out = {}
    for key, value in scene_read.read_mesh(obj, bpy.context.evaluated_depsgraph_get()).items():
        if key == "colors":
            for name, (domain, data) in value.items():
                out[f"color/{name}/{domain}"] = data
        elif key == "images":
            out["images"] = repr(sorted(value.items()))
        else:
            out[f"mesh/{key}"] = value
    shapes = scene_read.read_shape_keys(obj)
    out["shapes/names"] = shapes.pop("names")
    out.update({f"shapes/{k}": v for k, v in shapes.items()})
    groups = scene_read.read_vertex_groups(obj)
    out["groups/names"], out["groups/weights"] = groups["names"], groups["weights"]
    arm_obj = obj.parent
    arm = scene_read.read_armature(arm_obj)
    out["arm/bone_names"] = arm.pop("bone_names")
    out.update({f"arm/{k}": v for k, v in arm.items()})
    out["arm/modifier"] = [(m.type, m.object.name if m.object else None) for m in obj.modifiers]
    animation = arm_obj.animation_data
    out["anim/assigned"] = (animation.action.name, animation.action_slot.identifier)
    out["anim/stash"] = [(t.name, t.mute, [(s.action.name, s.frame_start) for s in t.strips])
                         for t in animation.nla_tracks]
    for action in bpy.data.actions:
        for (path, index), keys in sorted(scene_read.read_action_fcurves(action).items()):
            out[f"fcurve/{action.name}/{path}/{index}"] = keys
    for attribute in obj.data.attributes:
        if attribute.data_type == "INT" and not attribute.name.startswith("."):
            values = np.empty(len(attribute.data), np.int32)
            attribute.data.foreach_get("value", values)
            out[f"int/{attribute.name}/{attribute.domain}"] = values
    for cloud in (o for o in bpy.data.objects if o.type == "POINTCLOUD"):
        count = len(cloud.data.attributes["position"].data)
        positions = np.empty(count * 3, np.float32)
        cloud.data.attributes["position"].data.foreach_get("vector", positions)
        colors = np.empty(count * 4, np.float32)
        cloud.data.attributes["Color"].data.foreach_get("color", colors)
        out[f"cloud/{cloud.name}"] = (cloud.parent.name, positions, colors)
    out["sampled"] = scene_read.sample_mesh_animation(obj, depsgraph, 1, FRAMES)
    return out


def assert_identical(first, second):
    assert sorted(first) == sorted(second)
    for key in first:
        a, b = first[key], second[key]
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape, key
            assert np.array_equal(a, b), key
        elif isinstance(a, tuple) and any(isinstance(x, np.ndarray) for x in a):
            for x, y in zip(a, b):
                assert np.array_equal(np.asarray(x), np.asarray(y)), key
        else:
            assert a == b, key


def test_save_reload_reads_back_identically(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = mf.tube_mesh("Hero", rings=12, segments=10)
    payload = mf.character_payload(obj, bones=5, frames=FRAMES, shape_keys=3, seed=11)
    created = scene_write.write_character(bpy.context, obj, payload)
    before = snapshot("Hero")

    # The snapshot agrees with what was written.
    assert before["arm/bone_names"] == payload["armature"]["bone_names"]
    np.testing.assert_array_equal(before["arm/heads"], payload["armature"]["heads"])
    expected_weights = np.zeros((len(obj.data.vertices), 5), np.float32)
    np.put_along_axis(expected_weights, payload["skin"]["indices"].astype(np.int64),
                      payload["skin"]["weights"], 1)
    np.testing.assert_array_equal(before["groups/weights"], expected_weights)
    np.testing.assert_array_equal(
        before["shapes/positions"][1:], before["shapes/positions"][0] + payload["shape_keys"]["deltas"]
    )
    np.testing.assert_array_equal(
        before[f"fcurve/{created['shape_key_action']}/key_blocks[\"shape_01\"].value/0"][:, 1],
        payload["shape_keys"]["animation"]["values"][:, 1],
    )
    assert before["anim/assigned"][0] == payload["actions"][0]["name"]
    assert before["anim/stash"][0][2][0][0] == payload["actions"][1]["name"]
    np.testing.assert_array_equal(before["color/rig_corner_color/CORNER"], payload["colors"][1]["data"])
    np.testing.assert_array_equal(before["int/palette_label/FACE"], payload["int_attributes"][0]["data"])
    cloud_parent, cloud_positions, cloud_colors = before[f"cloud/{created['point_clouds'][0]}"]
    assert cloud_parent == "Hero"
    np.testing.assert_array_equal(cloud_positions.reshape(-1, 3), payload["point_clouds"][0]["positions"])
    # The animation really deforms the mesh over the sampled frames.
    assert np.abs(before["sampled"][0] - before["sampled"][-1]).max() > 1e-3

    path = str(tmp_path / "roundtrip.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert "Hero" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=path)
    after = snapshot("Hero")
    assert_identical(before, after)


@pytest.mark.parametrize("name", sorted(mf.FIXTURES))
def test_fixture_script_regenerates_openable_files(tmp_path, name):
    path = str(tmp_path / name)
    mf.FIXTURES[name](path)
    bpy.ops.wm.open_mainfile(filepath=path)
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    assert len(meshes) == 1
    obj = meshes[0]
    frames = scene_read.sample_mesh_animation(
        obj, None, bpy.context.scene.frame_start, bpy.context.scene.frame_end
    )
    assert np.abs(frames[0] - frames[-1]).max() > 1e-3  # it is animated
    if name == "skinned_character.blend":
        arm = scene_read.read_armature(obj.parent)
        assert len(arm["bone_names"]) == 6
        assert scene_read.read_vertex_groups(obj)["names"] == arm["bone_names"]
        assert len(obj.parent.animation_data.nla_tracks) == 1
        assert any(o.type == "POINTCLOUD" for o in bpy.data.objects)
    else:
        assert scene_read.read_shape_keys(obj)["names"] == ["Basis", "shape_00", "shape_01", "shape_02"]
        assert obj.data.shape_keys.animation_data.action is not None
    committed = os.path.join(REPO, "blend_fixtures", name)
    if os.path.exists(committed):
        # The committed file holds the same data as a fresh regeneration.
        fresh = scene_read.read_mesh(obj, bpy.context.evaluated_depsgraph_get())
        bpy.ops.wm.open_mainfile(filepath=committed)
        stored_obj = [o for o in bpy.data.objects if o.type == "MESH"][0]
        stored = scene_read.read_mesh(stored_obj, bpy.context.evaluated_depsgraph_get())
        np.testing.assert_array_equal(stored["positions"], fresh["positions"])
        np.testing.assert_array_equal(stored["triangles"], fresh["triangles"])
