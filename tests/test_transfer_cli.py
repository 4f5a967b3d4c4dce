"""`limber transfer TARGET.glb --video DIR -o OUT.glb`: the command line of
motion transfer (paper 004, MorphGS).

CesiumMan (tests/fixtures) is the target; the source video is a few tiny
frames whose alpha is a box where another figure stands (test_animate_cli's
frames). The run is cut to a few steps, so only the plumbing is checked
here (OUT keeps every mesh and vertex, the same joints, the offsets' morph
target and one clip; the report gives the scale, the bone lengths and the
IoU per frame; the file validates), not the transfer's quality (the core's
tests and bench/RESULTS.md measure that). Bad input exits 2 and leaves
nothing behind. The CLI is built by `make cli` before pytest runs.
"""
import json

import pytest

from test_animate_cli import FIXTURES, FRAMES, front_camera, limber, write_frames
from test_gltf_validator import validate

QUICK = {"iterations": 4, "stage1_iterations": 2, "gaussians": 600}


@pytest.fixture
def inputs(tmp_path):
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps(front_camera()))
    cfg = tmp_path / "quick.json"
    cfg.write_text(json.dumps(QUICK))
    return tmp_path, cam, cfg


def test_transfer_writes_the_target_bound_to_its_adapted_skeleton(inputs):
    tmp, cam, cfg = inputs
    out, report = tmp / "moved.glb", tmp / "report.json"
    r = limber("transfer", FIXTURES / "CesiumMan.glb", "--video", write_frames(tmp / "frames"),
               "--camera", cam, "-o", out, "--report", report, "--config", cfg, "--seed", "3")
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert rep["config"]["seed"] == 3 and rep["config"]["iterations"] == 4
    assert rep["report"]["frames"] == FRAMES and len(rep["report"]["iou"]) == FRAMES
    assert rep["report"]["global_scale"] > 0
    src = json.loads(limber("info", FIXTURES / "CesiumMan.glb").stdout)
    bones = src["skins"][0]["joints"]
    assert len(rep["report"]["bone_lengths"]) == bones
    info = json.loads(limber("info", out).stdout)
    assert [m["vertices"] for m in info["meshes"]] == [m["vertices"] for m in src["meshes"]]
    assert info["skins"][0]["joints"] == bones
    ours = [c for c in info["clips"] if c["name"] == "limber_transfer"]
    assert len(ours) == 1 and ours[0]["keys"] == FRAMES
    (val,) = validate([out])
    assert val["errors"] == 0, val["messages"][:5]


def test_a_target_without_a_skin_exits_2_and_writes_nothing(inputs):
    from test_rig_operator import tube
    from test_rig_video import tube_gltf

    tmp, cam, cfg = inputs
    positions, triangles = tube(rings=5, segments=6)
    still = tmp / "tube.gltf"
    tube_gltf(still, positions, triangles)
    out = tmp / "o.glb"
    r = limber("transfer", still, "--video", write_frames(tmp / "frames"), "--camera", cam,
               "-o", out, "--config", cfg)
    assert r.returncode == 2, r.stderr
    assert "no skinned mesh" in r.stderr, r.stderr
    assert not out.exists()


@pytest.mark.parametrize("case, needle", [
    ("empty", "frame 1 is empty"),
    ("one", "at least two"),
])
def test_bad_videos_exit_2_and_write_nothing(inputs, case, needle):
    tmp, cam, cfg = inputs
    folder = tmp / "frames"
    if case == "empty":
        write_frames(folder, empty=(1,))
    else:
        write_frames(folder, frames=1)
    out, report = tmp / "o.glb", tmp / "r.json"
    r = limber("transfer", FIXTURES / "CesiumMan.glb", "--video", folder, "--camera", cam,
               "-o", out, "--report", report, "--config", cfg)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr, r.stderr
    assert not out.exists() and not report.exists()
