"""`limber animate MESH.glb --video DIR -o OUT.glb`: the command line of the
animate-from-video pipeline (paper 000).

CesiumMan (tests/fixtures, its own skin the rig) is animated from a few tiny
frames whose alpha is a box where the man stands in front of an orthographic
camera; the run is cut to a handful of epochs, so only the plumbing is
checked here (the output keeps the mesh and gets one clip of the video's
frames, the report says what ran), not the motion's quality (the core's
tests measure that). Bad input exits 2 and leaves nothing behind.
The CLI is built by `make cli` before pytest runs.
"""
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from test_gltf_validator import validate

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures"
LIMBER = ROOT / "target" / "release" / "limber"
# Guards against a hung process only.
HANG_GUARD_S = 600
RES = 32
FRAMES = 3
QUICK = {"epochs": 3, "soft_epochs": 1, "anchors": 256, "guidance_samples": 256, "correction_hidden": [8]}


def limber(*args):
    if not LIMBER.exists():
        pytest.fail(f"{LIMBER} is missing: build it with `make cli` (cargo build --release -p limber-cli)")
    return subprocess.run([str(LIMBER), *map(str, args)], capture_output=True, text=True, timeout=HANG_GUARD_S)


def front_camera():
    """An orthographic camera on -Y looking along +Y (image right = +X,
    up = +Z), RES x RES pixels, 2.5 m across."""
    return {
        "type": "ORTHO",
        "ortho_scale": 2.5,
        "resolution": [RES, RES],
        "world_from_camera": [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, -5.0],
            [0.0, 1.0, 0.0, 0.75],
            [0.0, 0.0, 0.0, 1.0],
        ],
        "clip_start": 0.1,
        "fps": 12.0,
    }


def write_frames(folder, frames=FRAMES, sizes=None, empty=()):
    """RGBA frames: a grey box (the man, 0.6 m wide and 1.5 m tall, moving
    right a pixel a frame) on a transparent background."""
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(frames):
        w, h = (sizes or {}).get(k, (RES, RES))
        img = np.zeros((h, w, 4), dtype=np.uint8)
        if k not in empty:
            x0 = w // 2 - 4 + k
            img[2:h - 2, x0:x0 + 8] = [150, 120, 100, 255]
        Image.fromarray(img, "RGBA").save(folder / f"frame_{k:04d}.png")
    return folder


@pytest.fixture
def inputs(tmp_path):
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps(front_camera()))
    cfg = tmp_path / "quick.json"
    cfg.write_text(json.dumps(QUICK))
    return tmp_path, cam, cfg


def test_animate_writes_the_mesh_with_one_clip_of_the_video(inputs):
    tmp, cam, cfg = inputs
    frames = write_frames(tmp / "frames")
    out = tmp / "animated.glb"
    report = tmp / "report.json"
    r = limber("animate", FIXTURES / "CesiumMan.glb", "--video", frames, "--camera", cam,
               "-o", out, "--report", report, "--config", cfg, "--seed", "2")
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert rep["config"]["seed"] == 2 and rep["config"]["epochs"] == QUICK["epochs"]
    assert rep["report"]["frames"] == FRAMES
    assert rep["video_masks"] == "frame alpha"
    assert rep["clip"] == "animate_from_video" and rep["fps"] == 12.0
    info = json.loads(limber("info", out).stdout)
    src = json.loads(limber("info", FIXTURES / "CesiumMan.glb").stdout)
    assert [m["vertices"] for m in info["meshes"]] == [m["vertices"] for m in src["meshes"]]
    assert info["skins"][0]["joints"] == src["skins"][0]["joints"]
    ours = [c for c in info["clips"] if c["name"] == "animate_from_video"]
    assert len(ours) == 1 and ours[0]["keys"] == FRAMES
    assert abs(ours[0]["duration_s"] - (FRAMES - 1) / 12.0) < 1e-4
    (val,) = validate([out])
    assert val["errors"] == 0, val["messages"][:5]


@pytest.mark.parametrize("case, needle", [
    ("sizes", "same size"),
    ("empty", "frame 1 is empty"),
    ("one", "at least two"),
    ("opaque", "no alpha"),
])
def test_bad_videos_exit_2_and_write_nothing(inputs, case, needle):
    tmp, cam, cfg = inputs
    folder = tmp / "frames"
    if case == "sizes":
        write_frames(folder, sizes={2: (RES + 2, RES)})
    elif case == "empty":
        write_frames(folder, empty=(1,))
    elif case == "one":
        write_frames(folder, frames=1)
    else:
        folder.mkdir()
        for k in range(FRAMES):
            Image.fromarray(np.full((RES, RES, 3), 90, np.uint8), "RGB").save(folder / f"frame_{k:04d}.png")
    out, report = tmp / "o.glb", tmp / "r.json"
    r = limber("animate", FIXTURES / "CesiumMan.glb", "--video", folder, "--camera", cam,
               "-o", out, "--report", report, "--config", cfg)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr, r.stderr
    assert not out.exists() and not report.exists()


def test_a_mesh_without_a_skin_is_rigged_from_the_video_first(inputs):
    """No skin: rig from motion finds a rig in the masks (its settings from
    --rig-config), then the video animates it; OUT binds the mesh to it."""
    from test_rig_operator import tube
    from test_rig_video import FAST, tube_gltf

    tmp, cam, cfg = inputs
    positions, triangles = tube(rings=9, segments=8)
    still = tmp / "tube.gltf"
    tube_gltf(still, positions, triangles)
    rig_cfg = tmp / "rig.json"
    rig_cfg.write_text(json.dumps(FAST))
    out, report = tmp / "o.glb", tmp / "r.json"
    r = limber("animate", still, "--video", write_frames(tmp / "frames"), "--camera", cam,
               "--config", cfg, "--rig-config", rig_cfg, "-o", out, "--report", report)
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert rep["report"]["rig_source"] == "rig_from_motion"
    assert rep["rig_report"]["sources"] == ["video"]
    info = json.loads(limber("info", out).stdout)
    assert info["meshes"][0]["vertices"] == len(positions)
    assert info["skins"] and info["skins"][0]["joints"] == rep["report"]["bones"]
    (val,) = validate([out])
    assert val["errors"] == 0, val["messages"][:5]
    # A bad --rig-config is named before any work.
    rig_cfg.write_text(json.dumps({"warmup_step": 3}))
    r = limber("animate", still, "--video", tmp / "frames", "--camera", cam, "--rig-config",
               rig_cfg, "-o", tmp / "o2.glb")
    assert r.returncode == 2 and "--rig-config" in r.stderr, r.stderr
    assert not (tmp / "o2.glb").exists()


def guidance_dir(folder, numbers):
    """CesiumMan's own file as every frame's guidance mesh (its rest shape,
    which is its root-space shape: the man stands where the file has him)."""
    folder.mkdir(parents=True, exist_ok=True)
    data = (FIXTURES / "CesiumMan.glb").read_bytes()
    for k in numbers:
        (folder / f"mesh_{k:04d}.glb").write_bytes(data)
    return folder


def test_guidance_meshes_turn_on_the_shape_loss_and_the_correction(inputs):
    tmp, cam, cfg = inputs
    out, report = tmp / "guided.glb", tmp / "guided.json"
    r = limber("animate", FIXTURES / "CesiumMan.glb", "--video", write_frames(tmp / "frames"), "--camera", cam,
               "--guidance", guidance_dir(tmp / "guidance", range(FRAMES)),
               "-o", out, "--report", report, "--config", cfg)
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())["report"]
    assert rep["guidance"] == "guidance-meshes"
    assert rep["correction_fitted"] is True
    assert rep["final_losses"]["shape"] > 0.0
    (val,) = validate([out])
    assert val["errors"] == 0, val["messages"][:5]


@pytest.mark.parametrize("numbers, needle", [
    (range(FRAMES - 1), "guidance"),
    ([0, 2], "missing after"),
    ([], "no guidance meshes found"),
])
def test_bad_guidance_exits_2_and_writes_nothing(inputs, numbers, needle):
    tmp, cam, cfg = inputs
    out, report = tmp / "o.glb", tmp / "r.json"
    r = limber("animate", FIXTURES / "CesiumMan.glb", "--video", write_frames(tmp / "frames"), "--camera", cam,
               "--guidance", guidance_dir(tmp / "guidance", numbers),
               "-o", out, "--report", report, "--config", cfg)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr, r.stderr
    assert not out.exists() and not report.exists()
