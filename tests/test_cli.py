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


def test_version_names_the_core_and_the_build_target():
    r = limber("--version")
    assert r.returncode == 0
    assert r.stdout.startswith("limber 0.")
    assert "limber-core 0." in r.stdout
    assert "linux" in r.stdout or "windows" in r.stdout or "darwin" in r.stdout, r.stdout


def test_help_lists_the_commands():
    r = limber("--help")
    assert r.returncode == 0
    assert "info FILE.glb" in r.stdout and "convert IN.glb -o OUT.glb" in r.stdout
    for command in ["info", "convert", "rig", "sheet", "batch", "completions"]:
        assert f"\n  {command} " in r.stdout, command


@pytest.mark.parametrize(
    "args, needle",
    [
        (("rig", "--help"), "--output <OUT.glb>"),
        (("help", "rig"), "--output <OUT.glb>"),
        (("sheet", "--help"), "--view <IMAGE:YAW[:MASK]>"),
        (("help", "batch", "rig"), "--jobs <N>"),
        (("batch", "rig", "--help"), "--jobs <N>"),
        (("info", "--help"), "<FILE.glb>"),
        (("convert", "--help"), "--output <OUT.glb>"),
        (("completions", "--help"), "<SHELL>"),
    ],
)
def test_every_subcommand_has_help(args, needle):
    r = limber(*args)
    assert r.returncode == 0, r.stderr
    assert needle in r.stdout
    # The pipeline commands share one option group.
    if "batch" not in args and ("rig" in args or "sheet" in args):
        for shared in ("--progress <MODE>", "--quiet", "--report <REPORT.json>", "--config <CONFIG.json>", "--seed <N>"):
            assert shared in r.stdout, (args, shared)


@pytest.mark.parametrize("shell, needle", [("bash", "_limber()"), ("zsh", "#compdef limber"), ("fish", "complete -c limber")])
def test_completions(shell, needle):
    r = limber("completions", shell)
    assert r.returncode == 0, r.stderr
    assert needle in r.stdout and "rig" in r.stdout


def test_no_command_shows_the_usage_and_exits_2():
    r = limber()
    assert r.returncode == 2
    assert "Usage: limber <COMMAND>" in r.stderr


@pytest.mark.parametrize(
    "args, needle",
    [
        (("frobnicate",), "unrecognized subcommand 'frobnicate'"),
        (("batch", "frob", "in", "-o", "out"), "unrecognized subcommand 'frob'"),
        (("rig",), "required arguments were not provided: --output <OUT.glb> <IN.glb>"),
        (("rig", "a.glb"), "required arguments were not provided: --output <OUT.glb>"),
        (("rig", "-o", "b.glb"), "required arguments were not provided: <IN.glb>"),
        (("rig", "a.glb", "-o", "b.glb", "--seed", "x"), "invalid value 'x' for '--seed <N>'"),
        (("rig", "a.glb", "-o", "b.glb", "--seed=-1"), "invalid value '-1' for '--seed <N>'"),
        (("rig", "a.glb", "-o", "b.glb", "--progress", "sometimes"), "invalid value 'sometimes' for '--progress <MODE>'"),
        (("rig", "a.glb", "-o", "b.glb", "--camera", "c.json"), "--video <DIR>"),
        (("rig", "a.glb", "-o", "b.glb", "--segment", "median"), "--video <DIR>"),
        (("rig", "a.glb", "-o", "b.glb", "--video", "f", "--masks", "m", "--segment", "median"), "cannot be used with"),
        (("rig", "a.glb", "-o", "b.glb", "--video-shaded"), "--video <DIR>"),
        (("info",), "required arguments were not provided: <FILE.glb>"),
        (("info", "a.glb", "b.glb"), "unexpected argument 'b.glb'"),
        (("info", "--bogus", "a.glb"), "unexpected argument '--bogus'"),
        (("convert", "a.glb"), "required arguments were not provided: --output <OUT.glb>"),
        (("convert", "a.glb", "-o"), "a value is required for '--output <OUT.glb>'"),
    ],
)
def test_usage_errors_exit_2_with_one_line(args, needle):
    r = limber(*args)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert r.stderr.startswith("limber: error:")
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    known = args[0] in ("rig", "info", "convert", "batch")
    assert (f"usage: limber {args[0]}" if known else "usage: limber <COMMAND>") in r.stderr


def test_options_take_their_value_after_an_equals_sign(tmp_path):
    out = tmp_path / "o.glb"
    r = limber("convert", FIXTURES / "every_kind.gltf", f"--output={out}")
    assert r.returncode == 0, r.stderr
    assert out.is_file()


def test_own_usage_errors_are_one_line_too(tmp_path):
    src = tmp_path / "a.glb"
    src.write_bytes((FIXTURES / "CesiumMan.glb").read_bytes())
    r = limber("rig", src, "-o", src)
    assert r.returncode == 2
    assert "never overwrites its input" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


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
    rig must reproduce almost exactly (rigged alone with --mesh)."""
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


def test_rig_takes_the_whole_character_and_names_what_it_leaves_out(tmp_path):
    """Without --mesh, every mesh the clips move is rigged as one body with
    one skin: all 14 of RobotExpressive's mesh nodes (rigid parts under
    joints, and the head with its morph targets), each keeping its
    vertices; a static mesh is left out and named (every_kind's Prop)."""
    from test_gltf_validator import validate

    out = tmp_path / "robot.glb"
    report = tmp_path / "report.json"
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({"voxel_resolution": 64, "smoothing_sigma": 1.5,
                               "warmup_steps_per_motion": 10, "refine_steps": 60,
                               "skin_solve_rounds": 1, "skin_round_steps": 30}))
    r = limber("rig", FIXTURES / "RobotExpressive.glb", "-o", out, "--report", report, "--config", cfg)
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    src = json.loads(limber("info", FIXTURES / "RobotExpressive.glb").stdout)
    assert [m["name"] for m in rep["meshes"]] == [m["name"] for m in src["meshes"]]
    assert rep["meshes_left_out"] == []
    assert rep["report"]["vertices"] == sum(m["vertices"] for m in src["meshes"])
    assert rep["report"]["frames"] <= 120, "the frame budget over all 14 clips"
    assert len(rep["fit_rmse_percent_diagonal"]) == 14
    dst = json.loads(limber("info", out).stdout)
    assert [(m["name"], m["vertices"]) for m in dst["meshes"]] == [(m["name"], m["vertices"]) for m in src["meshes"]]
    rigged = {m["skeleton"] for m in dst["meshes"]}
    assert len(rigged) == 1 and None not in rigged, "one skin for every part"
    assert len(dst["clips"]) == 14
    (val,) = validate([out])
    assert val["errors"] == 0, val["messages"][:5]

    prop = tmp_path / "every_kind.json"
    r = limber("rig", FIXTURES / "every_kind.gltf", "-o", tmp_path / "ek.glb", "--report", prop,
               "--config", FIXTURES / "rig_quick.json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(prop.read_text())
    assert [m["name"] for m in rep["meshes"]] == ["Body"]
    assert [m["name"] for m in rep["meshes_left_out"]] == ["Prop"]
    assert "static" in rep["meshes_left_out"][0]["why"]


def test_progress_json_lines_end_at_one_and_auto_is_silent_off_a_terminal(tmp_path):
    args = ("rig", FIXTURES / "CesiumMan.glb", "-o", tmp_path / "o.glb", "--config", FIXTURES / "rig_quick.json")
    r = limber(*args, "--progress", "json")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(l) for l in r.stderr.splitlines() if l.startswith("{")]
    progress = [l for l in lines if "fraction" in l]
    assert len(progress) >= 5, r.stderr
    fractions = [l["fraction"] for l in progress]
    assert fractions == sorted(fractions), "the overall fraction never goes back"
    assert fractions[-1] == 1.0 and all(f < 1.0 for f in fractions[:-1])
    assert {"stage", "stage_fraction", "elapsed_s"} <= set(progress[0])
    stages = {l["stage"].split(":")[0] for l in progress}
    assert {"warm-up", "refinement"} <= stages, stages
    # Not a terminal (captured), no --progress: nothing but warnings.
    r = limber(*args)
    assert r.returncode == 0, r.stderr
    assert all(l.startswith("limber: warning:") for l in r.stderr.splitlines()), r.stderr


def test_progress_line_on_a_terminal_and_quiet_hides_it(tmp_path):
    import os
    import pty

    def on_tty(*extra):
        master, slave = pty.openpty()
        proc = subprocess.Popen([str(LIMBER), "rig", str(FIXTURES / "CesiumMan.glb"), "-o", str(tmp_path / "o.glb"),
                                 "--config", str(FIXTURES / "rig_quick.json"), *extra],
                                stdout=subprocess.DEVNULL, stderr=slave)
        os.close(slave)
        seen = b""
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            seen += chunk
        os.close(master)
        assert proc.wait(timeout=HANG_GUARD_S) == 0, seen[-2000:]
        return seen.decode(errors="replace")

    shown = on_tty()
    assert "%" in shown and "refinement" in shown, shown[-500:]
    quiet = on_tty("--quiet")
    assert "%" not in quiet and "warning" not in quiet, quiet[-500:]


# --- Faithful, safe files (issue 17) -----------------------------------------

import base64
import os
import struct

from test_gltf_validator import validate


def gltf_parts(path):
    """The JSON and binary chunk of a .glb (or the JSON and its first
    embedded buffer of a .gltf)."""
    data = Path(path).read_bytes()
    if data[:4] == b"glTF":
        n = struct.unpack("<I", data[12:16])[0]
        doc = json.loads(data[20:20 + n])
        rest = data[20 + n:]
        bin_ = rest[8:8 + struct.unpack("<I", rest[:4])[0]] if len(rest) >= 8 else b""
        return doc, bin_
    doc = json.loads(data)
    uri = doc["buffers"][0]["uri"]
    return doc, base64.b64decode(uri.split(",", 1)[1])


def image_bytes(path):
    doc, bin_ = gltf_parts(path)
    out = []
    for img in doc.get("images", []):
        view = doc["bufferViews"][img["bufferView"]]
        start = view.get("byteOffset", 0)
        out.append((img.get("mimeType"), bin_[start:start + view["byteLength"]]))
    return out


def node_names(doc):
    return sorted(n.get("name", "") for n in doc.get("nodes", []))


@pytest.mark.parametrize("name", ["CesiumMan.glb", "RobotExpressive.glb", "every_kind.gltf"])
def test_convert_brings_back_everything(tmp_path, name):
    out = tmp_path / "out.glb"
    r = limber("convert", FIXTURES / name, "-o", out)
    assert r.returncode == 0, r.stderr
    src, _ = gltf_parts(FIXTURES / name)
    dst, _ = gltf_parts(out)
    for key in ["materials", "textures", "cameras", "extensionsUsed"]:
        assert dst.get(key) == src.get(key), key
    assert image_bytes(out) == image_bytes(FIXTURES / name)
    assert node_names(dst) == node_names(src)
    assert [m.get("name") for m in dst["meshes"]] == [m.get("name") for m in src["meshes"]]
    for ms, md in zip(src["meshes"], dst["meshes"]):
        for ps, pd in zip(ms["primitives"], md["primitives"]):
            assert sorted(pd["attributes"]) == sorted(ps["attributes"])
            assert pd.get("material") == ps.get("material")
    assert [a.get("name") for a in dst.get("animations", [])] == [a.get("name") for a in src.get("animations", [])]
    (rep,) = validate([out])
    assert rep["errors"] == 0 and rep["warnings"] == 0, rep["messages"][:5]
    unused = [m for m in rep["messages"] if m["code"] == "UNUSED_OBJECT"]
    # every_kind has UVs without a textured material: the input's own state.
    assert len(unused) == (1 if name == "every_kind.gltf" else 0), unused


def test_rig_keeps_materials_textures_normals_and_uvs(tmp_path):
    out = tmp_path / "rigged.glb"
    r = limber("rig", FIXTURES / "CesiumMan.glb", "-o", out, "--config", FIXTURES / "rig_quick.json")
    assert r.returncode == 0, r.stderr
    src, _ = gltf_parts(FIXTURES / "CesiumMan.glb")
    dst, _ = gltf_parts(out)
    assert dst["materials"] == src["materials"] and dst["textures"] == src["textures"]
    assert image_bytes(out) == image_bytes(FIXTURES / "CesiumMan.glb")
    (prim,) = dst["meshes"][0]["primitives"]
    assert {"POSITION", "NORMAL", "TEXCOORD_0", "JOINTS_0", "WEIGHTS_0"} <= set(prim["attributes"])
    assert prim["material"] == 0
    mesh_node = next(n for n in dst["nodes"] if "mesh" in n)
    assert mesh_node["skin"] == 0 and len(dst["skins"]) == 1, "the old skin is replaced"
    assert not any(k in mesh_node for k in ("translation", "rotation", "scale", "matrix"))
    (rep,) = validate([out])
    assert rep["errors"] == 0 and rep["warnings"] == 0, rep["messages"][:5]
    assert not [m for m in rep["messages"] if m["code"] == "UNUSED_OBJECT"]


def hostile_gltf(folder: Path, buffer_uri: str, image_uri=None) -> Path:
    """every_kind.gltf with its buffer (and optionally an image) moved to a
    URI the test chooses; the buffer's bytes are written where the URI
    points, so only the reading rules can refuse it."""
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    data = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    doc["buffers"][0]["uri"] = buffer_uri
    if image_uri:
        doc["images"] = [{"uri": image_uri}]
        doc["textures"] = [{"source": 0}]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "asset.gltf"
    path.write_text(json.dumps(doc))
    return path, data


@pytest.mark.parametrize("case", ["parent", "absolute", "symlink", "file_scheme", "http", "image_parent"])
def test_uris_outside_the_asset_are_refused(tmp_path, case):
    lib = tmp_path / "lib"
    outside = tmp_path / "secret.bin"
    if case == "parent":
        path, data = hostile_gltf(lib, "../secret.bin")
    elif case == "absolute":
        path, data = hostile_gltf(lib, str(outside))
    elif case == "symlink":
        path, data = hostile_gltf(lib, "data.bin")
        os.symlink(outside, lib / "data.bin")
    elif case == "file_scheme":
        path, data = hostile_gltf(lib, "file://" + str(outside))
    elif case == "http":
        path, data = hostile_gltf(lib, "http://127.0.0.1:9/secret.bin")
    else:
        path, data = hostile_gltf(lib, "buffer.bin", image_uri="../secret.png")
        (lib / "buffer.bin").write_bytes(data)
        outside = tmp_path / "secret.png"
    outside.write_bytes(data)
    out = tmp_path / "out.glb"
    r = limber("convert", path, "-o", out)
    assert r.returncode == 2, r.stderr
    assert not out.exists()
    needle = {"parent": "leaves the folder", "absolute": "absolute path", "symlink": "symlink",
              "file_scheme": "'file:' scheme", "http": "'http:' scheme", "image_parent": "leaves the folder"}[case]
    assert needle in r.stderr, r.stderr
    if "scheme" not in needle:
        assert "--allow-external-uris" in r.stderr, r.stderr
    if case != "image_parent":  # info reads buffers, not images
        r = limber("info", path)
        assert r.returncode == 2, r.stderr
    if case in ("parent", "absolute", "symlink"):
        # A trusted library may opt in.
        r = limber("convert", path, "-o", out, "--allow-external-uris")
        assert r.returncode == 0, r.stderr
    elif case in ("file_scheme", "http"):
        r = limber("convert", path, "-o", out, "--allow-external-uris")
        assert r.returncode == 2, "schemes other than data: are never read"


def test_an_external_image_inside_the_folder_is_embedded(tmp_path):
    png = (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01\x00\x00\x00\x01\x08\x06\x00\x00\x00\x1f\x15\xc4\x89"
           b"\x00\x00\x00\rIDATx\x9cc\xf8\x0f\x00\x00\x01\x01\x00\x05\x18\xd8N\x00\x00\x00\x00IEND\xaeB`\x82")
    path, data = hostile_gltf(tmp_path / "lib", "buffer.bin", image_uri="tex/skin%20a.png")
    (tmp_path / "lib" / "buffer.bin").write_bytes(data)
    (tmp_path / "lib" / "tex").mkdir()
    (tmp_path / "lib" / "tex" / "skin a.png").write_bytes(png)
    out = tmp_path / "out.glb"
    r = limber("convert", path, "-o", out)
    assert r.returncode == 0, r.stderr
    assert image_bytes(out) == [("image/png", png)]


@pytest.mark.parametrize("kind", ["fifo", "symlink", "directory"])
def test_outputs_only_replace_regular_files(tmp_path, kind):
    target = tmp_path / "target.glb"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "symlink":
        victim = tmp_path / "victim.txt"
        victim.write_text("keep me")
        os.symlink(victim, target)
    else:
        target.mkdir()
    r = limber("convert", FIXTURES / "every_kind.gltf", "-o", target)
    assert r.returncode == 3, r.stderr
    assert {"fifo": "FIFO", "symlink": "symlink", "directory": "folder"}[kind] in r.stderr
    if kind == "fifo":
        import stat
        assert stat.S_ISFIFO(os.lstat(target).st_mode), "the FIFO is still a FIFO"
    elif kind == "symlink":
        assert os.path.islink(target) and victim.read_text() == "keep me"
    else:
        assert target.is_dir() and not list(target.iterdir())
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_settings_and_paths_are_checked_before_any_work(tmp_path):
    out = tmp_path / "o.glb"
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"max_influences": 128}))
    r = limber("rig", FIXTURES / "CesiumMan.glb", "-o", out, "--config", cfg, "--progress", "json")
    assert r.returncode == 2, r.stderr
    assert "max_influences" in r.stderr
    assert "fraction" not in r.stderr, "refused before the rig started"
    assert not out.exists()
    r = limber("rig", FIXTURES / "CesiumMan.glb", "-o", out, "--report", tmp_path / "missing" / "r.json",
               "--config", FIXTURES / "rig_quick.json", "--progress", "json")
    assert r.returncode == 3, r.stderr
    assert "does not exist" in r.stderr and "fraction" not in r.stderr
    assert not out.exists()
    r = limber("rig", FIXTURES / "CesiumMan.glb", "-o", out, "--report", out, "--progress", "json")
    assert r.returncode == 2 and "two outputs" in r.stderr
    r = limber("rig", tmp_path / "nope.glb", "-o", out, "--progress", "json")
    assert r.returncode == 3 and "nope.glb" in r.stderr and "fraction" not in r.stderr


def test_out_of_range_coordinates_are_named(tmp_path):
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    data = bytearray(base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1]))
    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"][prim["attributes"]["POSITION"]]
    view = doc["bufferViews"][acc["bufferView"]]
    at = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    data[at:at + 4] = struct.pack("<f", 1e38)
    acc["max"][0] = 1e38
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(data)).decode()
    bad = tmp_path / "far.gltf"
    bad.write_text(json.dumps(doc))
    r = limber("rig", bad, "-o", tmp_path / "o.glb", "--config", FIXTURES / "rig_quick.json")
    assert r.returncode == 2, r.stderr
    assert "out of range" in r.stderr and "never moves" not in r.stderr
