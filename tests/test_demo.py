"""`make demo`'s outputs exist and load: the .blend reopens with the rebuilt
character (armature, skin, action, colours, point cloud), the .glb written by
the core's glTF writer reads back and passes the Khronos glTF-Validator, and
the PNG is a real render. `make test` runs `make demo` first; run it by hand
before calling pytest on this file alone."""

import json
import shutil
import subprocess

import bpy
import numpy as np
import pytest

import limber_core

from conftest import REPO

OUT = REPO / "out"


def need(name):
    path = OUT / name
    if not path.is_file():
        pytest.fail(f"{path} is missing: run `make demo` first")
    return path


def test_demo_report_names_every_output():
    report = json.loads(need("demo_report.json").read_text())
    assert report["source"] == "Cesium_Man" and report["report"]["bones"] == 19
    for name in ("demo.blend", "demo.glb", "demo.png"):
        assert report["outputs"][name].endswith(name)


def test_demo_blend_reloads_with_the_rebuilt_character(extension_zip):
    bpy.ops.wm.open_mainfile(filepath=str(need("demo.blend")))
    target = bpy.data.objects["Cesium_Man_limber"]
    rig = target.parent
    assert rig is not None and rig.type == "ARMATURE" and len(rig.data.bones) == 19
    assert target.modifiers[0].type == "ARMATURE" and target.modifiers[0].object == rig
    assert len(target.vertex_groups) == 19
    action = rig.animation_data.action
    assert action is not None and action.frame_range[1] - action.frame_range[0] >= 40
    assert target.data.color_attributes["limber_normal_grey"].domain == "POINT"
    clouds = [o for o in bpy.data.objects if o.type == "POINTCLOUD" and o.parent == target]
    assert len(clouds) == 1 and len(clouds[0].data.points) == 2048
    source = bpy.data.objects["Cesium_Man"]
    assert source.hide_render and not target.hide_render


def test_demo_glb_reads_back_and_is_valid():
    path = need("demo.glb")
    scene = limber_core.read_gltf(str(path))
    (mesh,) = scene["meshes"]
    assert mesh["positions"].shape[0] == 3273
    assert mesh["colors"] is not None and mesh["skin"] is not None
    np.testing.assert_allclose(mesh["skin"]["weights"].sum(1), 1.0, atol=1e-4)
    (skeleton,) = scene["skeletons"]
    assert len(skeleton["joint_names"]) == 19
    assert len(scene["clips"]) == 1 and len(scene["clips"][0]["times"]) == 49
    assert len(scene["point_sets"]) == 1
    if shutil.which("node") is None or not (REPO / "node_modules" / "gltf-validator").exists():
        pytest.fail("the glTF-Validator is not installed: run `make setup` (npm install)")
    result = subprocess.run(
        ["node", str(REPO / "tests" / "validate_gltf.mjs"), str(path)],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.splitlines()[0])
    assert report["errors"] == 0, report["messages"][:10]


def test_demo_png_is_a_real_render(extension_zip):
    image = bpy.data.images.load(str(need("demo.png")))
    try:
        assert tuple(image.size) == (256, 256)
        pixels = np.empty(256 * 256 * image.channels, np.float32)
        image.pixels.foreach_get(pixels)
        rgb = pixels.reshape(256, 256, image.channels)[..., :3]
        # Not blank: the character covers part of the frame against the world colour.
        background = np.median(rgb.reshape(-1, 3), axis=0)
        covered = (np.abs(rgb - background).max(-1) > 0.05).mean()
        assert 0.02 < covered < 0.8, f"{covered:.3f} of the frame differs from the background"
    finally:
        bpy.data.images.remove(image)
