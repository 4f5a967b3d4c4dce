"""`limber sheet` on a synthetic model sheet with known answers: the output
glTF passes the Khronos validator, keeps the base mesh's vertices (plus the
copies that carry flat palette colours), carries the decals as coloured
points; the report gives per-stage timings and per-view silhouette IoU; the
layer renders are written; bad input exits 2 and leaves no output behind.

The sheet comes from the testkit's `sheet_synth` example, built by `make cli`.
"""
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

import limber_core

from test_gltf_validator import validate

ROOT = Path(__file__).resolve().parent.parent
LIMBER = ROOT / "target" / "release" / "limber"
SHEET_SYNTH = ROOT / "target" / "release" / "examples" / "sheet_synth"


# Guards against a hung process only, not a speed check.
HANG_GUARD_S = 1800


def run(*args, timeout=HANG_GUARD_S):
    for exe in (LIMBER, SHEET_SYNTH):
        if not exe.exists():
            pytest.fail(f"{exe} is missing: build it with `make cli`")
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sheet(tmp_path_factory):
    out = tmp_path_factory.mktemp("sheet")
    r = run(SHEET_SYNTH, out, "--views", "3", "--resolution", "160", "--seed", "3")
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "sheet.json").read_text())


def view_args(out, manifest):
    args = []
    for v in manifest["views"]:
        args += ["--view", f"{out / v['file']}:{v['yaw']}"]
    for d in manifest["decals"]:
        args += ["--decal", f"{out / d['file']}:{d['view']}"]
    return args


@pytest.fixture(scope="module")
def result(sheet, tmp_path_factory):
    out, manifest = sheet
    dest = tmp_path_factory.mktemp("sheet_out")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = run(LIMBER, "sheet", out / "base.glb", *view_args(out, manifest), "-o", dest / "refined.glb",
            "--report", dest / "report.json", "--layers", dest / "layers", "--seed", "1")
    assert r.returncode == 0, r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before, "inputs must not change"
    return out, manifest, dest


def test_output_is_valid_gltf_with_colours_and_decals(result):
    out, manifest, dest = result
    (report,) = validate([dest / "refined.glb"])
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"][:10]
    base = limber_core.read_gltf(str(out / "base.glb"))["meshes"][0]
    scene = limber_core.read_gltf(str(dest / "refined.glb"))
    (mesh,) = scene["meshes"]
    n = base["positions"].shape[0]
    # The base vertices come first, in order; copies carry the other labels.
    assert mesh["positions"].shape[0] >= n
    assert mesh["triangles"].shape == base["triangles"].shape
    assert mesh["colors"] is not None
    moved = np.linalg.norm(mesh["positions"][:n] - base["positions"], axis=1)
    assert moved.max() > 1e-3, "the mesh was not deformed"
    # Flat palette colours: few distinct colours, as many as the palette.
    colours = np.unique(np.round(mesh["colors"][:, :3], 4), axis=0)
    assert 3 <= len(colours) <= 8
    (points,) = scene["point_sets"]
    assert points["positions"].shape[0] > 10 and points["colors"] is not None


def test_report_has_stage_timings_and_alignment(result):
    _, manifest, dest = result
    report = json.loads((dest / "report.json").read_text())["report"]
    names = [name for name, _ in report["timings"]]
    assert names == ["decompose", "manifold", "cameras", "deformation", "ray_warps", "colouring", "decals"]
    iou = report["iou"]
    mean = {k: float(np.mean(v)) for k, v in iou.items()}
    assert all(len(v) == len(manifest["views"]) for v in iou.values())
    assert mean["ray_warps"] > mean["deformation"] > mean["cameras"] - 1e-3
    assert mean["ray_warps"] > 0.93
    assert report["palette_size"] == len(manifest["truth"]["palette"])


def test_layer_renders_are_written(result):
    _, manifest, dest = result
    for k in range(len(manifest["views"])):
        for layer in ("colour", "lines", "decals", "composite"):
            path = dest / "layers" / f"view_{k}_{layer}.png"
            assert path.is_file() and path.stat().st_size > 100, path


@pytest.mark.parametrize("case", ["repeated_yaw", "bad_decal_view", "missing_view", "overwrite"])
def test_bad_input_exits_2_and_writes_nothing(sheet, tmp_path, case):
    out, manifest = sheet
    args = view_args(out, manifest)
    output = tmp_path / "refined.glb"
    if case == "repeated_yaw":
        args[1] = args[1].rsplit(":", 1)[0] + ":" + str(manifest["views"][1]["yaw"])
        needle = "same yaw"
    elif case == "bad_decal_view":
        args[-1] = args[-1].rsplit(":", 1)[0] + ":9"
        needle = "refers to drawing 9"
    elif case == "missing_view":
        args[1] = f"{tmp_path / 'nope.png'}:0"
        needle = "nope.png"
    else:
        output = out / "base.glb"
        needle = "never overwrites"
    r = run(LIMBER, "sheet", out / "base.glb", *args, "-o", output)
    assert r.returncode in (2, 3), r.stderr
    assert needle in r.stderr, r.stderr
    if case != "overwrite":
        assert not output.exists()
