"""``batch.py rig IN_DIR --out OUT_DIR``: a small .blend library (two shape-key
tubes, a corrupt file, a static mesh, a ``.blend1`` backup) rigged in-process
through the installed extension; outputs hold an armature and vertex groups,
failures are recorded, inputs stay byte-identical, a re-run skips the done
assets and retries the failed ones, and OUT_DIR inside IN_DIR is refused."""

import hashlib
import importlib
import json
import os

import bpy
import numpy as np

from conftest import ADDON_MODULE, enable_addon
from test_rig_operator import FAST, bend, tube

FRAMES = 8


def _save_tube(path, name):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    positions, triangles = tube(rings=13, segments=10)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    key = obj.shape_key_add(name="bend", from_mix=False)
    key.data.foreach_set("co", bend(positions, np.radians(60)).reshape(-1))
    key.value = 0.0
    key.keyframe_insert("value", frame=1)
    key.value = 1.0
    key.keyframe_insert("value", frame=FRAMES)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    # A static mesh beside it: not rigged.
    static = bpy.data.objects.new("static", bpy.data.meshes.new("static"))
    scene.collection.objects.link(static)
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)


def _save_static(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)


def _fingerprints(root):
    out = {}
    for dirpath, _, names in os.walk(root):
        for name in names:
            p = os.path.join(dirpath, name)
            st = os.stat(p)
            out[p] = (hashlib.sha256(open(p, "rb").read()).hexdigest(), st.st_mtime_ns)
    return out


def test_batch_rigs_a_blend_library(addon, tmp_path, capsys):
    lib, out = tmp_path / "lib", tmp_path / "out"
    _save_tube(lib / "a.blend", "tube_a")
    _save_tube(lib / "sub" / "b.blend", "tube_b")
    _save_static(lib / "static.blend")
    (lib / "broken.blend").write_bytes(np.random.default_rng(0).bytes(4096))
    (lib / "a.blend1").write_bytes((lib / "a.blend").read_bytes())
    config = tmp_path / "fast.json"
    config.write_text(json.dumps(FAST))
    before = _fingerprints(lib)
    enable_addon()  # the builders' factory settings disabled it
    batch = importlib.import_module(ADDON_MODULE + ".batch")
    argv = ["rig", str(lib), "--out", str(out), "--config", str(config), "--seed", "3"]

    capsys.readouterr()
    assert batch.main(argv) == 1
    assert capsys.readouterr().out.strip().splitlines()[-1] == "2 done, 2 failed, 0 skipped"
    assert _fingerprints(lib) == before

    manifest = json.loads((out / "manifest.json").read_text())
    assets = manifest["assets"]
    assert sorted(assets) == ["a.blend", "broken.blend", "static.blend", "sub/b.blend"]
    for key in ("a.blend", "sub/b.blend"):
        entry = assets[key]
        assert entry["status"] == "done" and entry["output"] == key and entry["error"] is None
        assert entry["input"]["size"] == (lib / key).stat().st_size
        assert entry["input"]["mtime_ns"] == (lib / key).stat().st_mtime_ns
        assert (out / entry["report"]).is_file()
    assert assets["broken.blend"]["status"] == "failed" and "open" in assets["broken.blend"]["error"]
    assert assets["static.blend"]["status"] == "failed"
    assert "no animated mesh" in assets["static.blend"]["error"]
    assert not (out / "broken.blend").exists() and not (out / "static.blend").exists()
    assert not [p for p in out.rglob(".*") if p.is_file()]  # no temporary files left

    for key, name in (("a.blend", "tube_a"), ("sub/b.blend", "tube_b")):
        bpy.ops.wm.open_mainfile(filepath=str(out / key), load_ui=False)
        armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
        assert len(armatures) == 1
        bones = sorted(b.name for b in armatures[0].data.bones)
        rigged = [o for o in bpy.data.objects if o.type == "MESH" and o.parent == armatures[0]]
        assert len(rigged) == 1 and sorted(g.name for g in rigged[0].vertex_groups) == bones
        assert armatures[0].animation_data.action is not None
        assert bpy.data.objects[name].parent is None  # the source is kept as it was

    # Re-run: done assets skipped, failed ones tried again.
    capsys.readouterr()
    assert batch.main(argv) == 1
    assert capsys.readouterr().out.strip().splitlines()[-1] == "0 done, 2 failed, 2 skipped"
    again = json.loads((out / "manifest.json").read_text())["assets"]
    assert again["a.blend"] == assets["a.blend"]
    assert again["broken.blend"]["status"] == "failed"
    assert _fingerprints(lib) == before

    # OUT_DIR inside IN_DIR is refused before anything is written.
    assert batch.main(["rig", str(lib), "--out", str(lib / "out")]) == 2
    assert not (lib / "out").exists()
    assert batch.main(["rig", str(lib), "--out", str(lib)]) == 2
    assert _fingerprints(lib) == before
