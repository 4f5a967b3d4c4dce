"""Every .glb the project writes passes the Khronos glTF-Validator (npm
`gltf-validator`, installed at the repo root by `npm install`) with zero
errors and zero warnings. The files checked: the CLI's convert output of both
public characters, and of `every_kind.gltf` (a Rust-made scene with every data
kind: skin, morph targets and their animation, skeletal T/R/S animation,
vertex colours, UVs, normals, a transformed static mesh, point sets with
colours, one parented to a mesh), written as .glb and as .gltf.
"""
import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures"
LIMBER = ROOT / "target" / "release" / "limber"
SCRIPT = ROOT / "tests" / "validate_gltf.mjs"


def validate(paths):
    if shutil.which("node") is None:
        pytest.fail("node is not installed; the glTF-Validator runs on Node 20")
    if not (ROOT / "node_modules" / "gltf-validator").exists():
        pytest.fail("node_modules/gltf-validator is missing: run `npm install` at the repo root")
    r = subprocess.run(["node", str(SCRIPT), *map(str, paths)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return [json.loads(line) for line in r.stdout.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    if not LIMBER.exists():
        pytest.fail(f"{LIMBER} is missing: build it with `make cli`")
    out = tmp_path_factory.mktemp("validator")
    files = []
    for name, suffix in [
        ("CesiumMan.glb", ".glb"),
        ("RobotExpressive.glb", ".glb"),
        ("every_kind.gltf", ".glb"),
        ("every_kind.gltf", ".gltf"),
    ]:
        target = out / (Path(name).stem + "_limber" + suffix)
        r = subprocess.run([str(LIMBER), "convert", str(FIXTURES / name), "-o", str(target)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        files.append(target)
    rigged = out / "CesiumMan_rigged.glb"
    r = subprocess.run([str(LIMBER), "rig", str(FIXTURES / "CesiumMan.glb"), "-o", str(rigged),
                        "--config", str(FIXTURES / "rig_quick.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files.append(rigged)
    return files


def test_validator_catches_a_broken_file(tmp_path):
    # The check must be able to fail: a GLB with weights that do not sum to 1.
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    doc["skins"][0].pop("inverseBindMatrices")
    doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"] = doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"]
    bad = tmp_path / "bad.gltf"
    bad.write_text(json.dumps(doc))
    (report,) = validate([bad])
    assert report["errors"] > 0


def test_every_written_file_has_no_errors_or_warnings(written):
    reports = validate(written)
    assert len(reports) == len(written)
    for rep in reports:
        bad = [m for m in rep["messages"] if m["severity"] <= 1]
        assert rep["errors"] == 0 and rep["warnings"] == 0, (rep["file"], bad[:10])
