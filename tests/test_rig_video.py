"""Rig from motion from a video and from a video-diffusion score.

A tube bending at its middle is seen from its side by an orthographic
camera; its masks are rasterised here in numpy (pixel centres at i + 0.5,
row 0 on top, DESIGN.md section 3). The video goes through the binding and
through ``bpy.ops.limber.rig_from_motion(source='VIDEO')`` on PNG frames
written by Blender; a Python score callable goes through the binding's
score path; the ModelScope adapter fails clearly without torch."""

import importlib.util
import json
import math
import pathlib
import sys

import bpy
import numpy as np
import pytest

import limber_core

from test_rig_operator import bend, tube

FRAMES = 6
RES = 48
ORTHO_SCALE = 3.0
FAST = {
    "voxel_resolution": 64,
    "smoothing_sigma": 1.5,
    "warmup_steps_per_motion": 60,
    "refine_steps": 60,
    "lr_kinematics_start": 1e-2,
    "lr_kinematics_end": 3e-3,
    "lr_refine": 5e-3,
    "video_frames_per_step": 3,
}
REPO = pathlib.Path(__file__).resolve().parent.parent


def side_camera():
    """camera.json of an orthographic camera on +X at height 1 looking along
    -X (image right = +Y, up = +Z), RES x RES pixels."""
    return {
        "type": "ORTHO",
        "ortho_scale": ORTHO_SCALE,
        "resolution": [RES, RES],
        "world_from_camera": [
            [0.0, 0.0, 1.0, 5.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 1.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        "clip_start": 0.1,
        "fps": 12.0,
    }


def masks_of(frames, triangles):
    """Point-sampled coverage f32[F,RES,RES] of each frame through side_camera."""
    k = RES / ORTHO_SCALE
    ys, xs = np.mgrid[0:RES, 0:RES] + 0.5
    out = np.zeros((len(frames), RES, RES), dtype=np.float32)
    for f, p in enumerate(frames):
        sx = RES / 2 + k * p[:, 1]
        sy = RES / 2 - k * (p[:, 2] - 1.0)
        cover = np.zeros((RES, RES), dtype=bool)
        for a, b, c in triangles:
            ax, ay, bx, by, cx, cy = sx[a], sy[a], sx[b], sy[b], sx[c], sy[c]
            area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            if abs(area) < 1e-12:
                continue
            e0 = (cx - bx) * (ys - by) - (cy - by) * (xs - bx)
            e1 = (ax - cx) * (ys - cy) - (ay - cy) * (xs - cx)
            e2 = (bx - ax) * (ys - ay) - (by - ay) * (xs - ax)
            s = np.sign(area)
            cover |= (s * e0 >= 0) & (s * e1 >= 0) & (s * e2 >= 0)
        out[f] = cover
    return out


@pytest.fixture(scope="module")
def bending():
    positions, triangles = tube()
    frames = np.stack(
        [bend(positions, math.radians(70) * f / (FRAMES - 1)) for f in range(FRAMES)]
    ).astype(np.float32)
    return positions, triangles, frames, masks_of(frames, triangles)


def test_binding_rigs_a_tube_from_its_silhouettes(bending):
    positions, triangles, _, masks = bending
    # The bend shows from the side: the last frame's mask differs clearly.
    overlap = (masks[0] * masks[-1]).sum() / np.maximum(masks[0], masks[-1]).sum()
    assert overlap < 0.8, overlap
    payload, report = limber_core.rig_from_motion(
        positions=positions, triangles=triangles, video=masks, camera=json.dumps(side_camera()),
        name="tube", config=FAST,
    )
    assert report["sources"] == ["video"]
    before, after = report["video_iou_initial"][0], report["video_iou_final"][0]
    assert after > before and after > 0.8, (before, after)
    assert report["fit_rmse_percent_diagonal"] == [None]
    (action,) = payload["actions"]
    b = len(payload["armature"]["bone_names"])
    assert b >= 2 and action["rotation_quaternion"].shape == (FRAMES, b, 4)
    json.dumps(report)


@pytest.mark.parametrize("case", ["no_camera", "size", "empty", "prompts_without_score", "nothing"])
def test_binding_refuses_bad_sources(bending, case):
    positions, triangles, _, masks = bending
    kwargs = dict(positions=positions, triangles=triangles, config=FAST)
    if case == "no_camera":
        kwargs["video"] = masks
    elif case == "size":
        kwargs.update(video=np.ascontiguousarray(masks[:, :-1]), camera=side_camera())
    elif case == "empty":
        bad = masks.copy()
        bad[2] = 0.0
        kwargs.update(video=bad, camera=side_camera())
    elif case == "prompts_without_score":
        kwargs["prompts"] = ["a tube bending"]
    with pytest.raises(limber_core.InputError):
        limber_core.rig_from_motion(**kwargs)


def test_python_score_provider_drives_the_rig(bending):
    """The score of 0.5 ||frames||^2 (a quadratic with black target frames)
    through a Python callable: called once per view and step with the
    documented arguments, and its gradient darkens the rendered clip."""
    positions, triangles, _, _ = bending
    calls = []

    def score(frames, prompt, negative_prompt, t, guidance_scale):
        calls.append((frames.shape, frames.dtype, prompt, negative_prompt, t, guidance_scale,
                      float(frames.mean())))
        return frames.copy()

    config = {**FAST, "sds_frames": 4, "sds_resolution": 32, "sds_views_per_step": 2,
              "sds_resample_cameras": False, "warmup_steps_per_motion": 40, "refine_steps": 40}
    payload, report = limber_core.rig_from_motion(
        positions=positions, triangles=triangles, score=score, prompts=["a tube bending"],
        score_name="quadratic-python", grounded=False, config=config,
    )
    assert report["sources"] == ["score:quadratic-python"]
    assert len(calls) == 2 * 80
    shape, dtype, prompt, negative, t, guidance, _ = calls[0]
    assert shape == (4, 32, 32, 3) and dtype == np.float32 and prompt == "a tube bending"
    assert negative.startswith("rubber, worst quality") and guidance == 100.0
    assert all(0.02 <= c[4] <= 0.98 for c in calls)
    # Fixed cameras: calls alternate between the two views; each darkens.
    for view in (0, 1):
        first, last = calls[view][6], calls[-2 + view][6]
        assert last < first, (view, first, last)
    assert payload["actions"][0]["rotation_quaternion"].shape[0] == 4


def test_score_provider_failures_are_provider_errors(bending):
    positions, triangles, _, _ = bending
    config = {**FAST, "sds_frames": 2, "sds_resolution": 16, "sds_views_per_step": 1,
              "warmup_steps_per_motion": 2, "refine_steps": 2}

    def raises(frames, *args):
        raise RuntimeError("model exploded")

    def wrong_shape(frames, *args):
        return frames[:, :8]

    for fn, needle in [(raises, "model exploded"), (wrong_shape, "result")]:
        with pytest.raises(limber_core.ProviderError, match=needle):
            limber_core.rig_from_motion(
                positions=positions, triangles=triangles, score=fn, prompts=["x"], config=config,
            )


def _write_frames(folder, masks):
    """PNG frames (grey RGB, alpha = mask) written by Blender."""
    folder.mkdir(parents=True, exist_ok=True)
    for f, m in enumerate(masks):
        h, w = m.shape
        image = bpy.data.images.new(f"frame_{f}", w, h, alpha=True)
        rgba = np.empty((h, w, 4), dtype=np.float32)
        rgba[..., :3] = 0.5
        rgba[..., 3] = m
        image.pixels.foreach_set(rgba[::-1].reshape(-1))  # Blender rows bottom first
        image.filepath_raw = str(folder / f"frame_{f:04d}.png")
        image.file_format = "PNG"
        image.save()
        bpy.data.images.remove(image)


def test_operator_rigs_from_a_video_folder(addon, bending, tmp_path):
    positions, triangles, _, masks = bending
    context = bpy.context
    _write_frames(tmp_path / "video", masks)
    scene = context.scene
    scene.render.resolution_x = scene.render.resolution_y = RES
    scene.render.resolution_percentage = 100
    scene.render.fps, scene.render.fps_base = 12, 1.0
    cam_data = bpy.data.cameras.new("side")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = ORTHO_SCALE
    cam = bpy.data.objects.new("side", cam_data)
    cam.location = (5.0, 0.0, 1.0)
    cam.rotation_euler = (math.pi / 2, 0.0, math.pi / 2)
    scene.collection.objects.link(cam)
    mesh = bpy.data.meshes.new("tube")
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    mesh.update()
    obj = bpy.data.objects.new("tube", mesh)
    scene.collection.objects.link(obj)
    context.view_layer.objects.active = obj
    obj.select_set(True)
    context.view_layer.update()
    result = bpy.ops.limber.rig_from_motion(
        source="VIDEO", video_dir=str(tmp_path / "video"), camera=cam.name,
        warmup_steps=FAST["warmup_steps_per_motion"], refine_steps=FAST["refine_steps"],
        config_json=json.dumps(FAST),
    )
    assert result == {"FINISHED"}
    target = context.view_layer.objects.active
    assert target is not None and target != obj and target.parent.type == "ARMATURE"
    last = json.loads(context.window_manager["limber_last_report"])
    report = last["report"]
    assert report["sources"] == ["video"] and report["frames"] == FRAMES
    assert report["video_iou_final"][0] > report["video_iou_initial"][0]
    action = target.parent.animation_data.action
    start, end = action.frame_range
    assert round(end - start) == FRAMES - 1


def test_operator_refuses_a_missing_video_folder(addon, tmp_path):
    positions, triangles = tube(rings=5, segments=6)
    mesh = bpy.data.meshes.new("tube")
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    obj = bpy.data.objects.new("tube", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.limber.rig_from_motion(source="VIDEO", video_dir=str(tmp_path / "nope"))


def _adapter():
    path = REPO / "addon" / "providers" / "modelscope_t2v.py"
    spec = importlib.util.spec_from_file_location("limber_modelscope_t2v", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_modelscope_adapter_fails_clearly_without_torch(tmp_path, monkeypatch):
    adapter = _adapter()
    # A well-formed diffusers folder (no weights needed to reach the import).
    (tmp_path / "model_index.json").write_text("{}")
    for d in ("unet", "vae", "text_encoder", "tokenizer", "scheduler"):
        (tmp_path / d).mkdir()
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    with pytest.raises(RuntimeError, match="needs PyTorch.*torch is not installed"):
        adapter.ModelScopeScore(str(tmp_path))
    with pytest.raises(ValueError, match="does not exist"):
        adapter.ModelScopeScore(str(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no model_index.json"):
        adapter.ModelScopeScore(str(tmp_path / "empty"))


def tube_gltf(path, positions, triangles):
    """A minimal glTF of one static mesh (positions and indices in a data
    URI), placed so that Blender's world (Z up) sees it as built: glTF is
    Y up, Blender's importer maps glTF (x, y, z) to (x, -z, y), so the file
    stores (x, z, -y)."""
    import base64

    pos = np.ascontiguousarray(positions[:, [0, 2, 1]] * np.array([1, 1, -1]), dtype="<f4")
    idx = np.ascontiguousarray(triangles, dtype="<u4").reshape(-1)
    blob = pos.tobytes() + idx.tobytes()
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "tube", "mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
            {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": idx.nbytes},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
             "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()},
            {"bufferView": 1, "componentType": 5125, "count": len(idx), "type": "SCALAR"},
        ],
    }
    path.write_text(json.dumps(doc))


def footage(masks, subject, seed=0):
    """Plain RGB frames (no alpha): the subject's colour where the mask is set,
    over a textured background (gradient and checker) with a little noise,
    and the clean plate of that background."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:RES, 0:RES]
    checker = ((xs // 6 + ys // 6) % 2) * 0.08
    plate = np.stack([0.2 + 0.5 * xs / RES + checker, 0.6 - 0.3 * ys / RES, 0.5 - checker], axis=-1)
    frames = []
    for m in masks:
        f = np.where(m[..., None] > 0.5, np.asarray(subject), plate)
        frames.append(np.clip(f + rng.normal(0.0, 0.004, f.shape), 0.0, 1.0))
    return frames, plate


def write_rgb(path, rgb):
    from PIL import Image

    Image.fromarray((np.asarray(rgb) * 255.0 + 0.5).astype(np.uint8), "RGB").save(path)


def test_cli_rigs_plain_footage_through_a_segmenter(bending, tmp_path):
    """`limber rig --video DIR --segment plate=IMAGE` on RGB frames with no
    alpha (as real footage comes): the clean-plate segmenter finds the tube,
    the rig fits its silhouettes, and the report names the segmenter. Without
    --segment the same frames are refused with a message that names it."""
    import subprocess

    positions, triangles, _, masks = bending
    mesh = tmp_path / "tube.gltf"
    tube_gltf(mesh, positions, triangles)
    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    frames, plate = footage(masks, [0.85, 0.25, 0.1])
    for f, rgb in enumerate(frames):
        write_rgb(frames_dir / f"frame_{f:04d}.png", rgb)
    write_rgb(tmp_path / "plate.png", plate)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(side_camera()))
    config = tmp_path / "fast.json"
    config.write_text(json.dumps(FAST))
    limber = REPO / "target" / "release" / "limber"
    base = [limber, "rig", mesh, "--video", frames_dir, "--camera", camera, "--config", config, "--quiet"]
    out, report = tmp_path / "out.glb", tmp_path / "r.json"

    refused = subprocess.run(base + ["-o", out], capture_output=True, text=True, timeout=1800)
    assert refused.returncode == 2 and "--segment" in refused.stderr, refused.stderr
    assert not out.exists()
    unknown = subprocess.run(base + ["-o", out, "--segment", "mean"], capture_output=True, text=True, timeout=1800)
    assert unknown.returncode == 2 and "unknown segmenter" in unknown.stderr, unknown.stderr

    r = subprocess.run(
        base + ["-o", out, "--report", report, "--segment", f"plate={tmp_path / 'plate.png'}"],
        capture_output=True, text=True, timeout=1800,
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert rep["video_masks"] == f"segmenter plate={tmp_path / 'plate.png'}"
    assert rep["sources"] == ["video"]
    assert rep["video_iou_final"][0] > 0.8, rep["video_iou_final"]
    assert rep["video_camera_estimate"] is None

    # Without camera.json the camera is estimated from the first mask.
    r = subprocess.run(
        [limber, "rig", mesh, "--video", frames_dir, "--config", config, "--quiet", "--fps", "12",
         "-o", out, "--report", report, "--segment", f"plate={tmp_path / 'plate.png'}"],
        capture_output=True, text=True, timeout=1800,
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    est = rep["video_camera_estimate"]
    assert est["iou"] > 0.9 and est["camera"]["type"] == "PERSP", est
    assert est["camera"]["fps"] == 12.0
    assert rep["video_iou_final"][0] > 0.8, rep["video_iou_final"]
