"""The `limber` command line: exit codes, messages and JSON output.

Exit status contract: 0 ok, 2 bad input or usage, 3 I/O error, 4 malformed
file, 130 cancelled. The CLI is built by `make cli` (cargo build --release
-p limber-cli) before pytest runs.
"""
import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures"
LIMBER = ROOT / "target" / "release" / "limber"
# Guards against a hung process only; no test depends on how fast a loaded
# machine runs a command.
HANG_GUARD_S = 1800


def limber(*args):
    if not LIMBER.exists():
        pytest.fail(f"{LIMBER} is missing: build it with `make cli` (cargo build --release -p limber-cli)")
    return subprocess.run([str(LIMBER), *map(str, args)], capture_output=True, text=True, timeout=HANG_GUARD_S)


def test_version():
    r = limber("--version")
    assert r.returncode == 0
    assert r.stdout.startswith("limber 0.")


def test_help_lists_the_commands():
    r = limber("--help")
    assert r.returncode == 0
    assert "info FILE.glb" in r.stdout and "convert IN.glb -o OUT.glb" in r.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        ((), "no command given"),
        (("frobnicate",), "unknown command 'frobnicate'"),
        (("batch", "frob", "in", "-o", "out"), "unknown batch command 'frob'"),
        (("rig", "a.glb"), "rig needs -o"),
        (("rig", "-o", "b.glb"), "rig needs an input"),
        (("rig", "a.glb", "-o", "b.glb", "--seed", "x"), "--seed needs a non-negative integer"),
        (("rig", "a.glb", "-o", "a.glb"), "never overwrites its input"),
        (("info",), "info needs a FILE.glb"),
        (("info", "a.glb", "b.glb"), "exactly one file"),
        (("info", "--bogus", "a.glb"), "unknown option '--bogus'"),
        (("convert", "a.glb"), "convert needs -o"),
        (("convert", "a.glb", "-o"), "-o needs a value"),
    ],
)
def test_usage_errors_exit_2(args, needle):
    r = limber(*args)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert r.stderr.startswith("limber: error:")
    assert "usage: limber" in r.stderr


def test_missing_file_is_io_error(tmp_path):
    missing = tmp_path / "nope.glb"
    r = limber("info", missing)
    assert r.returncode == 3
    assert str(missing) in r.stderr and "No such file" in r.stderr


def test_directory_as_input_is_io_error(tmp_path):
    r = limber("info", tmp_path)
    assert r.returncode == 3


@pytest.mark.parametrize("cut", [0, 11, 100, 5000, 250000])
def test_truncated_glb_is_format_error(tmp_path, cut):
    data = (FIXTURES / "CesiumMan.glb").read_bytes()[:cut]
    bad = tmp_path / "cut.glb"
    bad.write_bytes(data)
    r = limber("info", bad)
    assert r.returncode == 4, (r.returncode, r.stderr)
    assert str(bad) in r.stderr or "empty file" in r.stderr


def test_garbage_is_format_error(tmp_path):
    bad = tmp_path / "garbage.gltf"
    bad.write_text("{ this is not json")
    r = limber("info", bad)
    assert r.returncode == 4
    assert "not a valid glTF 2.0 file" in r.stderr


def test_nan_positions_are_format_error(tmp_path):
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    # Replace the embedded buffer by one of NaNs of the same length.
    import base64
    import struct

    n = doc["buffers"][0]["byteLength"]
    nan = struct.pack("<f", float("nan")) * (n // 4)
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(nan).decode()
    bad = tmp_path / "nan.gltf"
    bad.write_text(json.dumps(doc))
    r = limber("info", bad)
    assert r.returncode == 4
    assert "NaN" in r.stderr


def test_out_of_range_accessor_is_format_error(tmp_path):
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 999
    bad = tmp_path / "range.gltf"
    bad.write_text(json.dumps(doc))
    r = limber("info", bad)
    assert r.returncode == 4
    assert "999" in r.stderr


def test_info_summarises_the_fixtures():
    r = limber("info", FIXTURES / "CesiumMan.glb")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert [m["vertices"] for m in info["meshes"]] == [3273]
    assert [s["joints"] for s in info["skins"]] == [19]
    assert len(info["clips"]) == 1 and info["clips"][0]["duration_s"] > 1.0
    assert info["clips"][0]["channels"] == 57

    r = limber("info", FIXTURES / "RobotExpressive.glb")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert [s["joints"] for s in info["skins"]] == [43]
    assert len(info["clips"]) == 14
    head = next(m for m in info["meshes"] if m["name"] == "Head")
    assert head["morph_targets"] == ["Angry", "Surprised", "Sad"]


def test_convert_round_trip_keeps_counts(tmp_path):
    for name in ["CesiumMan.glb", "RobotExpressive.glb", "every_kind.gltf"]:
        out = tmp_path / (Path(name).stem + ".out.glb")
        r = limber("convert", FIXTURES / name, "-o", out)
        assert r.returncode == 0, r.stderr
        before = json.loads(limber("info", FIXTURES / name).stdout)
        after = json.loads(limber("info", out).stdout)
        for key in ["meshes", "skins", "clips", "point_sets"]:
            assert before[key] == after[key], key


def test_convert_never_overwrites_its_input_or_leaves_partial_files(tmp_path):
    src = tmp_path / "a.glb"
    src.write_bytes((FIXTURES / "CesiumMan.glb").read_bytes())
    r = limber("convert", src, "-o", src)
    assert r.returncode == 2
    assert src.read_bytes() == (FIXTURES / "CesiumMan.glb").read_bytes()
    r = limber("convert", src, "-o", tmp_path / "no_such_dir" / "b.glb")
    assert r.returncode == 3
    assert "does not exist" in r.stderr
    # A failed read writes nothing at the output path.
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00")
    out = tmp_path / "out.glb"
    r = limber("convert", bad, "-o", out)
    assert r.returncode == 4
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.glb", "bad.glb"]


def test_rig_discovers_a_skin_and_keeps_the_mesh(tmp_path):
    out = tmp_path / "rigged.glb"
    report = tmp_path / "report.json"
    r = limber("rig", FIXTURES / "CesiumMan.glb", "-o", out, "--report", report,
               "--config", FIXTURES / "rig_quick.json", "--seed", "3")
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert rep["joints"]["dense"] > rep["joints"]["bones"] >= 2
    assert rep["config"]["seed"] == 3
    assert len(rep["fit_rmse_percent_diagonal"]) == 1 and rep["fit_rmse_percent_diagonal"][0] < 5.0
    assert [t[0] for t in rep["timings_s"]] == [
        "dense skeleton", "warm-up", "refinement", "skin weights", "output"
    ]
    info = json.loads(limber("info", out).stdout)
    src = json.loads(limber("info", FIXTURES / "CesiumMan.glb").stdout)
    assert info["meshes"][0]["vertices"] == src["meshes"][0]["vertices"]
    assert info["skins"][0]["joints"] == rep["joints"]["bones"]
    assert [c["name"] for c in info["clips"]] == [c["name"] for c in src["clips"]]


def test_rig_refuses_a_file_without_motion(tmp_path):
    still = tmp_path / "still.gltf"
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    doc.pop("animations", None)
    still.write_text(json.dumps(doc))
    out = tmp_path / "out.glb"
    r = limber("rig", still, "-o", out)
    assert r.returncode == 2, r.stderr
    assert "no mesh in this file is animated" in r.stderr
    assert not out.exists()


def test_rig_rejects_a_bad_config(tmp_path):
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"voxel_resolutoin": 64}')
    r = limber("rig", FIXTURES / "CesiumMan.glb", "-o", tmp_path / "o.glb", "--config", cfg)
    assert r.returncode == 2, r.stderr
    assert "voxel_resolutoin" in r.stderr


def test_rig_picks_a_mesh_by_name_and_reproduces_a_robot_part(tmp_path):
    """RobotExpressive (from ../shared/assets, CC0, in tests/fixtures) is rigid parts, each skinned
    to one joint: its torso moves rigidly through all 14 clips, which the
    rig must reproduce almost exactly (first animated mesh: a foot)."""
    out = tmp_path / "torso.glb"
    report = tmp_path / "report.json"
    cfg = tmp_path / "quick.json"
    cfg.write_text(json.dumps({"voxel_resolution": 96, "smoothing_sigma": 1.5,
                               "warmup_steps_per_motion": 20, "refine_steps": 100,
                               "skin_solve_rounds": 2, "skin_round_steps": 100}))
    r = limber("rig", FIXTURES / "RobotExpressive.glb", "--mesh", "Torso", "-o", out,
               "--report", report, "--config", cfg)
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    assert len(rep["fit_rmse_percent_diagonal"]) == 14
    assert max(rep["fit_rmse_percent_diagonal"]) < 0.05, rep["fit_rmse_percent_diagonal"]
    info = json.loads(limber("info", out).stdout)
    torso = next(m for m in info["meshes"] if m["name"] == "Torso")
    assert torso["vertices"] == 1912
    assert len(info["clips"]) == 14
    missing = limber("rig", FIXTURES / "RobotExpressive.glb", "--mesh", "Tail", "-o", tmp_path / "x.glb")
    assert missing.returncode == 2 and "no mesh named \"Tail\"" in missing.stderr and "Torso" in missing.stderr
    assert not (tmp_path / "x.glb").exists()
