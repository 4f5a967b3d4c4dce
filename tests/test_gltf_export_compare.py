"""Blender's own glTF exporter against the Rust reader.

A character is written with scene_write (armature, skin, one action, shape
keys with animation), exported with `bpy.ops.export_scene.gltf`, and read
back with `limber_core.read_gltf` (the core's reader, which converts glTF's Y
up to Blender's Z up). Compared within float tolerance:
  - skins: per-vertex joint weights, by joint name;
  - skeleton: joint names, parents and rest heads;
  - animation: the skinned vertex positions the file implies at each frame
    (forward kinematics of the clip's TRS channels, bind matrices, weights)
    against Blender's own evaluated mesh at that frame;
  - morph targets: names, deltas, and the animated weights.
The exporter splits vertices along UV seams, so glTF vertices are matched to
Blender vertices by rest position (the tube's vertices are all distinct).
"""

import os
import sys

import bpy
import numpy as np
import pytest
from scipy.spatial import cKDTree

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "blend_fixtures"))
import make_fixtures as mf  # noqa: E402

scene_read = mf.load_addon_module("scene_read")
scene_write = mf.load_addon_module("scene_write")
# The binding must be importable (tests/conftest.py installs the built
# extension first); a missing binding is a failure, not a skip.
import limber_core  # noqa: E402

FRAMES = 8
BONES = 4


def trs_matrices(translation, rotation_wxyz, scale):
    """Rows-first 4x4 T*R*S for arrays of TRS, float64."""
    w, x, y, z = (rotation_wxyz[..., i].astype(np.float64) for i in range(4))
    rot = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    out = np.zeros(translation.shape[:-1] + (4, 4))
    out[..., :3, :3] = rot * scale[..., None, :]
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = mf.tube_mesh("Hero", rings=9, segments=8)
    payload = mf.character_payload(obj, bones=BONES, frames=FRAMES, shape_keys=2, clips=1,
                                   seed=21, with_attributes=False, with_points=False)
    scene_write.write_character(bpy.context, obj, payload)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    # Blender's truth: rest positions, weights, and the evaluated mesh per frame.
    rest = np.array([v.co for v in obj.data.vertices], np.float32)
    weights = scene_read.read_vertex_groups(obj)
    sampled = scene_read.sample_mesh_animation(obj, None, 1, FRAMES)
    arm = scene_read.read_armature(obj.parent)
    path = str(tmp_path_factory.mktemp("gltf") / "hero.glb")
    bpy.ops.export_scene.gltf(filepath=path, export_format="GLB", export_animations=True,
                              export_skins=True, export_morph=True, export_yup=True)
    gltf = limber_core.read_gltf(path)
    return {"payload": payload, "rest": rest, "weights": weights, "sampled": sampled,
            "arm": arm, "gltf": gltf}


def _match(exported):
    """Index of the Blender vertex under each glTF vertex (rest positions)."""
    mesh = exported["gltf"]["meshes"][0]
    distance, index = cKDTree(exported["rest"]).query(mesh["positions"])
    assert distance.max() < 1e-5, "glTF rest positions must be Blender's, in Z-up space"
    return index


def test_one_skinned_mesh_and_skeleton(exported):
    gltf = exported["gltf"]
    assert len(gltf["meshes"]) == 1 and len(gltf["skeletons"]) == 1
    skeleton = gltf["skeletons"][0]
    arm = exported["arm"]
    assert list(skeleton["joint_names"]) == arm["bone_names"]
    np.testing.assert_array_equal(skeleton["parents"], arm["parents"])
    world_from_bind = np.linalg.inv(skeleton["bind_from_world"].astype(np.float64))
    np.testing.assert_allclose(world_from_bind[:, :3, 3], arm["heads"], atol=1e-5)
    index = _match(exported)
    assert len(np.unique(index)) == len(exported["rest"])


def test_skin_weights_match_vertex_groups(exported):
    gltf = exported["gltf"]
    mesh = gltf["meshes"][0]
    names = list(gltf["skeletons"][0]["joint_names"])
    index = _match(exported)
    dense = np.zeros((len(index), len(names)), np.float64)
    joints = mesh["skin"]["joints"].astype(np.int64)
    np.add.at(dense, (np.arange(len(index))[:, None], joints), mesh["skin"]["weights"])
    group_order = [exported["weights"]["names"].index(n) for n in names]
    expected = exported["weights"]["weights"][index][:, group_order]
    np.testing.assert_allclose(dense, expected, atol=1e-6)


def test_animation_reproduces_blenders_deformed_mesh(exported):
    gltf = exported["gltf"]
    skeleton = gltf["skeletons"][0]
    clips = [c for c in gltf["clips"] if any(ch["path"] != "weights" for ch in c["channels"])]
    assert len(clips) == 1
    clip = clips[0]
    times = clip["times"]
    fps = bpy.context.scene.render.fps
    frames = np.rint(times * fps).astype(int)
    frames = frames - frames[0] + 1
    # Blender samples the clip at every frame it spans (here 1..FRAMES).
    np.testing.assert_array_equal(frames, np.arange(1, FRAMES + 1))
    bones = len(skeleton["joint_names"])
    translation = np.repeat(skeleton["rest_translation"][None].astype(np.float64), len(times), 0)
    rotation = np.repeat(skeleton["rest_rotation"][None].astype(np.float64), len(times), 0)
    scale = np.repeat(skeleton["rest_scale"][None].astype(np.float64), len(times), 0)
    for channel in clip["channels"]:
        target = {"translation": translation, "rotation": rotation, "scale": scale}[channel["path"]]
        target[:, channel["joint"]] = channel["values"]
    local = trs_matrices(translation, rotation, scale)
    world = np.empty_like(local)
    for joint in range(bones):
        parent = skeleton["parents"][joint]
        world[:, joint] = local[:, joint] if parent < 0 else world[:, parent] @ local[:, joint]
    skinning = world @ skeleton["bind_from_world"].astype(np.float64)[None]
    mesh = gltf["meshes"][0]
    joints = mesh["skin"]["joints"].astype(np.int64)
    skin_weights = mesh["skin"]["weights"].astype(np.float64)
    # The morph weights the file animates (sampled on the same frames).
    morph_channels = [ch for c in gltf["clips"] for ch in c["channels"] if ch["path"] == "weights"]
    assert len(morph_channels) == 1
    morph_weights = morph_channels[0]["values"].astype(np.float64)
    assert morph_weights.shape == (len(times), len(mesh["morph_targets"]))
    deltas = np.stack([t["position_deltas"] for t in mesh["morph_targets"]]).astype(np.float64)
    # Blender deforms shape keys first, then the armature: linear blend
    # skinning of the morphed rest positions must reproduce its mesh.
    homogeneous = np.ones((len(mesh["positions"]), 4))
    from_file = np.empty((len(times), len(mesh["positions"]), 3))
    for f in range(len(times)):
        homogeneous[:, :3] = mesh["positions"] + np.einsum("m,mva->va", morph_weights[f], deltas)
        per_joint = np.einsum("jab,vb->vja", skinning[f], homogeneous)[..., :3]
        chosen = np.take_along_axis(per_joint, joints[:, :, None], axis=1)
        from_file[f] = np.einsum("vka,vk->va", chosen, skin_weights)
    index = _match(exported)
    np.testing.assert_allclose(from_file, exported["sampled"][:, index], atol=2e-4)
    assert np.abs(from_file[0] - from_file[-1]).max() > 1e-2  # the clip really moves


def test_morph_targets_and_their_animation(exported):
    gltf = exported["gltf"]
    mesh = gltf["meshes"][0]
    payload = exported["payload"]["shape_keys"]
    assert [t["name"] for t in mesh["morph_targets"]] == payload["names"]
    index = _match(exported)
    for target, deltas in zip(mesh["morph_targets"], payload["deltas"]):
        np.testing.assert_allclose(target["position_deltas"], deltas[index], atol=1e-6)
    channels = [ch for c in gltf["clips"] for ch in c["channels"] if ch["path"] == "weights"]
    assert len(channels) == 1
    np.testing.assert_allclose(channels[0]["values"], payload["animation"]["values"], atol=1e-6)
