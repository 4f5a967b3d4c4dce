"""`make demo`'s outputs exist and load: the main job (rig from motion on
CesiumMan's walk, through the installed extension) wrote a .blend that
reopens with the rigged copy (armature, vertex groups, Armature modifier,
action) whose motion reproduces the source's walk, a .glb from Blender's
exporter that reads back and passes the Khronos glTF-Validator, and a PNG
that is a real render. `make test` runs `make demo` first; run it by hand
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


def report():
    return json.loads(need("demo_report.json").read_text())


def test_demo_report_names_every_output_and_a_real_fit():
    last = report()
    assert last["source"] == "Cesium_Man" and last["object"] == "Cesium_Man_limber"
    # CesiumMan's walk is 19 single-joint animations; the demo plays them together.
    assert last["split_clips_merged"] == 19
    rig = last["report"]
    assert rig["frames"] == 49
    assert rig["dense_joints"] > rig["bones"] >= 10, "pruning kept too few bones for a walking man"
    assert rig["fit_rmse_percent_diagonal"][0] < 1.0
    for name in ("demo.blend", "demo.glb", "demo.png"):
        assert last["outputs"][name].endswith(name)


def _evaluated(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        matrix = np.array(evaluated.matrix_world, dtype=np.float64)
    finally:
        evaluated.to_mesh_clear()
    co = co.reshape(-1, 3).astype(np.float64)
    return co @ matrix[:3, :3].T + matrix[:3, 3]


def test_demo_blend_reloads_with_a_rig_that_walks_like_the_source(extension_zip):
    bones = report()["report"]["bones"]
    bpy.ops.wm.open_mainfile(filepath=str(need("demo.blend")))
    target = bpy.data.objects["Cesium_Man_limber"]
    source = bpy.data.objects["Cesium_Man"]
    rig = target.parent
    assert rig is not None and rig.type == "ARMATURE" and len(rig.data.bones) == bones
    assert target.modifiers[0].type == "ARMATURE" and target.modifiers[0].object == rig
    assert len(target.vertex_groups) == bones
    # CesiumMan's data is mirror-symmetric across its object z (its object
    # turns it upright): the core finds that plane and pairs the limbs'
    # bones, whose heads mirror across it.
    assert report()["report"]["mirror_axis"] == "z"
    rest = np.array([v.co[:] for v in source.data.vertices])
    lo, hi = rest.min(0), rest.max(0)
    centre_z, side = (lo[2] + hi[2]) / 2, float((hi - lo).max())
    pairs = 0
    for bone in rig.data.bones:
        if not bone.name.endswith(".L"):
            continue
        partner = rig.data.bones[bone.name[:-2] + ".R"]
        mirrored = np.array(partner.head_local)
        mirrored[2] = 2 * centre_z - mirrored[2]
        assert np.linalg.norm(np.array(bone.head_local) - mirrored) < 0.05 * side, bone.name
        pairs += 1
    assert pairs >= 4, [b.name for b in rig.data.bones]
    action = rig.animation_data.action
    assert action is not None and action.frame_range[1] - action.frame_range[0] >= 40
    assert source.hide_render and not target.hide_render
    # The rig replays the walk: the copy's evaluated vertices follow the
    # source's (same vertex order) across the clip.
    scene = bpy.context.scene
    diagonal = None
    errors = []
    for frame in (5, 15, 25, 35, 45):
        scene.frame_set(frame)
        a, b = _evaluated(target), _evaluated(source)
        if diagonal is None:
            diagonal = float(np.linalg.norm(b.max(0) - b.min(0)))
        errors.append(np.linalg.norm(a - b, axis=1))
    rmse = 100 * float(np.sqrt(np.mean(np.concatenate(errors) ** 2))) / diagonal
    assert rmse < 1.5, f"the rigged copy departs from the walk by {rmse:.2f}% of the diagonal"


def test_demo_glb_reads_back_and_is_valid():
    bones = report()["report"]["bones"]
    path = need("demo.glb")
    scene = limber_core.read_gltf(str(path))
    (mesh,) = scene["meshes"]
    # Blender's exporter splits vertices along UV seams: at least the source's 3273.
    assert mesh["positions"].shape[0] >= 3273
    assert mesh["skin"] is not None
    np.testing.assert_allclose(mesh["skin"]["weights"].sum(1), 1.0, atol=1e-3)
    (skeleton,) = scene["skeletons"]
    assert len(skeleton["joint_names"]) == bones
    assert len(scene["clips"]) == 1 and len(scene["clips"][0]["times"]) >= 40
    if shutil.which("node") is None or not (REPO / "node_modules" / "gltf-validator").exists():
        pytest.fail("the glTF-Validator is not installed: run `make setup` (npm install)")
    result = subprocess.run(
        ["node", str(REPO / "tests" / "validate_gltf.mjs"), str(path)],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )
    assert result.returncode == 0, result.stderr
    report_json = json.loads(result.stdout.splitlines()[0])
    assert report_json["errors"] == 0, report_json["messages"][:10]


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
