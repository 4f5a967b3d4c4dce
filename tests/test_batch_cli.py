"""`limber batch rig IN_DIR -o OUT_DIR`: batch rigging of a glTF library.

A small library (two copies of CesiumMan in nested folders, a truncated GLB, a
glTF without animation, a text file) is rigged with the fast config
(`rig_quick.json`, about 2 s a rig). Checks: outputs for the good assets,
failures recorded with their messages, exit 1, inputs untouched, resume
(done assets skipped, failed ones retried, a touched input redone), `--jobs 2`
giving the same bytes as `--jobs 1`, and OUT_DIR inside IN_DIR refused.
"""
import json
import os
import subprocess
import time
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


QUICK = FIXTURES / "rig_quick.json"
MAN = (FIXTURES / "CesiumMan.glb").read_bytes()


def make_library(root: Path) -> Path:
    lib = root / "lib"
    (lib / "people").mkdir(parents=True)
    (lib / "more" / "deep").mkdir(parents=True)
    (lib / "people" / "man.glb").write_bytes(MAN)
    (lib / "more" / "deep" / "man_copy.glb").write_bytes(MAN)
    (lib / "broken.glb").write_bytes(MAN[:5000])
    doc = json.loads((FIXTURES / "every_kind.gltf").read_text())
    doc.pop("animations", None)
    (lib / "still.gltf").write_text(json.dumps(doc))
    (lib / "notes.txt").write_text("not an asset")
    return lib


def snapshot(lib: Path) -> dict:
    return {str(p.relative_to(lib)): p.read_bytes() for p in sorted(lib.rglob("*")) if p.is_file()}


def batch(lib, out, *extra):
    return limber("batch", "rig", lib, "-o", out, "--config", QUICK, "--seed", "1", *extra)


def manifest(out: Path) -> dict:
    m = json.loads((out / "manifest.json").read_text())
    assert m["format"] == "limber-batch-rig-manifest"
    return m["assets"]


GOOD = ["more/deep/man_copy.glb", "people/man.glb"]
BAD = ["broken.glb", "still.gltf"]


def test_batch_rig_records_resumes_and_is_independent_of_jobs(tmp_path):
    lib = make_library(tmp_path)
    before = snapshot(lib)
    out = tmp_path / "out"

    # First run: two rigs, two failures, exit 1, the batch goes on.
    r = batch(lib, out)
    assert r.returncode == 1, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "2 done, 2 failed, 0 skipped"
    assert "2 of 4 assets failed" in r.stderr
    assert snapshot(lib) == before, "inputs must never be modified"

    assets = manifest(out)
    assert sorted(assets) == sorted(GOOD + BAD)  # notes.txt is not an asset
    for key in GOOD:
        e = assets[key]
        assert e["status"] == "done" and e["error"] is None
        assert e["input"]["size"] == len(MAN)
        assert e["seconds"] > 0
        assert e["output"] == key
        assert e["report"] == key[: -len(".glb")] + ".report.json"
        rep = json.loads((out / e["report"]).read_text())
        assert rep["joints"]["bones"] >= 2
        assert rep["config"]["seed"] == 1
        info = json.loads(limber("info", out / e["output"]).stdout)
        assert info["meshes"][0]["vertices"] == 3273
        assert info["skins"][0]["joints"] == rep["joints"]["bones"]
    assert assets["broken.glb"]["status"] == "failed"
    assert "broken.glb" in assets["broken.glb"]["error"]
    assert assets["still.gltf"]["status"] == "failed"
    assert "no mesh in this file is animated" in assets["still.gltf"]["error"]
    for key in BAD:
        assert assets[key]["output"] is None
    assert not (out / "broken.glb").exists() and not (out / "still.glb").exists()
    # Atomic writes leave no temporary files behind.
    assert not [p for p in out.rglob(".*")]

    # Re-run: done assets are skipped (fast), failed ones retried.
    stamps = {k: (out / k).stat().st_mtime_ns for k in GOOD}
    t0 = time.monotonic()
    r = batch(lib, out)
    elapsed = time.monotonic() - t0
    assert r.returncode == 1, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "0 done, 2 failed, 2 skipped"
    assert elapsed < 1.5, elapsed
    assert {k: (out / k).stat().st_mtime_ns for k in GOOD} == stamps
    assert "broken.glb: failed" in r.stderr and "still.gltf: failed" in r.stderr

    # A repaired asset is retried and succeeds; touching an input redoes it.
    (lib / "broken.glb").write_bytes(MAN)
    t = (lib / "people" / "man.glb").stat().st_mtime + 10
    os.utime(lib / "people" / "man.glb", (t, t))
    r = batch(lib, out)
    assert r.returncode == 1, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "2 done, 1 failed, 1 skipped"
    assets = manifest(out)
    assert assets["broken.glb"]["status"] == "done" and (out / "broken.glb").is_file()
    assert assets["people/man.glb"]["input"]["mtime_ns"] == (lib / "people" / "man.glb").stat().st_mtime_ns
    assert "people/man.glb: done" in r.stderr and "man_copy.glb" not in r.stderr

    # Another seed is other settings: everything is redone.
    # (--jobs 2 in a fresh OUT_DIR gives the same bytes as --jobs 1.)
    out2 = tmp_path / "out2"
    r = batch(lib, out2, "--jobs", "2")
    assert r.returncode == 1, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "3 done, 1 failed, 0 skipped"
    for key in GOOD + ["broken.glb"]:
        assert (out2 / key).read_bytes() == (out / key).read_bytes(), key
    # The two copies of one character give the same rig too.
    assert (out / GOOD[0]).read_bytes() == (out / GOOD[1]).read_bytes()


def test_a_changed_config_redoes_done_assets(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "man.glb").write_bytes(MAN)
    out = tmp_path / "out"
    r = batch(lib, out)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "1 done, 0 failed, 0 skipped"
    r = batch(lib, out)
    assert r.returncode == 0 and r.stdout.strip() == "0 done, 0 failed, 1 skipped"
    r = limber("batch", "rig", lib, "-o", out, "--config", QUICK, "--seed", "2")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "1 done, 0 failed, 0 skipped"
    rep = json.loads((out / "man.report.json").read_text())
    assert rep["config"]["seed"] == 2


@pytest.mark.parametrize("where", ["same", "inside", "deeper"])
def test_out_dir_inside_in_dir_is_refused(tmp_path, where):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "man.glb").write_bytes(MAN)
    out = {"same": lib, "inside": lib / "out", "deeper": lib / "x" / ".." / "y" / "z"}[where]
    r = limber("batch", "rig", lib, "-o", out)
    assert r.returncode == 2, r.stderr
    assert "inside it" in r.stderr
    assert sorted(p.name for p in lib.iterdir()) == ["man.glb"]


def test_empty_library_writes_a_manifest(tmp_path):
    (tmp_path / "lib").mkdir()
    r = limber("batch", "rig", tmp_path / "lib", "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "0 done, 0 failed, 0 skipped"
    assert manifest(tmp_path / "out") == {}


@pytest.mark.parametrize(
    "args, code, needle",
    [
        (("batch",), 2, "Usage: limber batch <COMMAND>"),
        (("batch", "frob", "in", "-o", "out"), 2, "unrecognized subcommand 'frob'"),
        (("batch", "rig", "in"), 2, "required arguments were not provided: --output <OUT_DIR>"),
        (("batch", "rig", "-o", "out"), 2, "required arguments were not provided: <IN_DIR>"),
        (("batch", "rig", "in", "-o", "out", "--jobs", "0"), 2, "--jobs needs a positive integer"),
        (("batch", "rig", "in", "-o", "out", "--jobs=x"), 2, "--jobs needs a positive integer, got 'x'"),
    ],
)
def test_batch_usage_errors(args, code, needle):
    r = limber(*args)
    assert r.returncode == code, r.stderr
    assert needle in r.stderr


def test_missing_in_dir_is_io_error(tmp_path):
    r = limber("batch", "rig", tmp_path / "nope", "-o", tmp_path / "out")
    assert r.returncode == 3, r.stderr
    assert not (tmp_path / "out").exists()


def test_help_lists_batch_rig():
    r = limber("--help")
    assert "batch rig IN_DIR -o OUT_DIR" in r.stdout


def test_damaged_outputs_are_redone_and_a_lost_manifest_is_rebuilt(tmp_path):
    lib = tmp_path / "lib"
    (lib / "sub").mkdir(parents=True)
    (lib / "man.glb").write_bytes(MAN)
    (lib / "sub" / "broken.glb").write_bytes(MAN[:5000])
    out = tmp_path / "out"
    r = batch(lib, out)
    assert r.returncode == 1, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "1 done, 1 failed, 0 skipped"
    assert not (out / "sub").exists(), "a failed asset leaves no empty folder"
    entry = manifest(out)["man.glb"]
    good = (out / "man.glb").read_bytes()
    assert entry["output_file"]["size"] == len(good) and len(entry["output_file"]["fnv1a64"]) == 16
    assert entry["report_file"]["size"] == (out / "man.report.json").stat().st_size

    # A flipped byte (same size) is found and the asset redone.
    damaged = bytearray(good)
    damaged[len(damaged) // 2] ^= 0xFF
    (out / "man.glb").write_bytes(bytes(damaged))
    r = batch(lib, out)
    assert r.stdout.strip().splitlines()[-1] == "1 done, 1 failed, 0 skipped", r.stderr
    assert "man.glb: its output or report was changed or damaged" in r.stderr
    assert (out / "man.glb").read_bytes() == good
    # A truncated report too.
    rep = (out / "man.report.json").read_bytes()
    (out / "man.report.json").write_bytes(rep[: len(rep) // 2])
    r = batch(lib, out)
    assert r.stdout.strip().splitlines()[-1] == "1 done, 1 failed, 0 skipped", r.stderr

    # A truncated manifest is rebuilt from the outputs and reports.
    text = (out / "manifest.json").read_text()
    (out / "manifest.json").write_text(text[: len(text) // 2])
    r = batch(lib, out)
    assert r.returncode == 1, r.stderr
    assert "the manifest cannot be read" in r.stderr and "rebuilding it" in r.stderr
    assert r.stdout.strip().splitlines()[-1] == "0 done, 1 failed, 1 skipped"
    assert manifest(out)["man.glb"]["status"] == "done"
    assert (out / "man.glb").read_bytes() == good
    # An input changed while the manifest was lost is not taken as done.
    (out / "manifest.json").write_text("{")
    (lib / "man.glb").write_bytes(MAN + b"\0" * 4)
    r = batch(lib, out)
    assert r.stdout.strip().splitlines()[-1] == "1 done, 1 failed, 0 skipped", r.stderr


def test_a_second_batch_on_the_same_output_folder_refuses(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "man.glb").write_bytes(MAN)
    out = tmp_path / "out"
    # Two batches at once: the second refuses while the first runs.
    first = subprocess.Popen([str(LIMBER), "batch", "rig", str(lib), "-o", str(out), "--config", str(QUICK), "--seed", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock = out / ".limber-batch.lock"
    while not lock.exists() and first.poll() is None:
        time.sleep(0.01)
    if first.poll() is None:
        r = batch(lib, out)
        assert r.returncode == 1, r.stderr
        assert f"another batch (process {first.pid}) is writing to" in r.stderr
    stdout, stderr = first.communicate(timeout=HANG_GUARD_S)
    assert first.returncode == 0, stderr
    assert stdout.strip() == "1 done, 0 failed, 0 skipped"
    assert not lock.exists(), "the lock goes when the batch ends"
    # A lock held by a live process (this one) refuses too.
    lock.write_text(f"{os.getpid()}\n")
    r = batch(lib, out)
    assert r.returncode == 1 and f"process {os.getpid()}" in r.stderr
    assert lock.exists()
    # A stale lock (its process has ended) is taken over with a warning.
    gone = subprocess.Popen(["true"])
    gone.wait()
    lock.write_text(f"{gone.pid}\n")
    r = batch(lib, out)
    assert r.returncode == 0, r.stderr
    assert "stale lock" in r.stderr and r.stdout.strip() == "0 done, 0 failed, 1 skipped"
    assert not lock.exists()
