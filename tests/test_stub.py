"""The type stub ``limber_core.pyi`` against what the module really returns.

``make stubtest`` (mypy's stubtest) checks names, arguments and defaults;
it cannot see inside the dicts a call returns. Here each entry runs on a
small input and its result is checked against the return type the stub
declares for it: every ``TypedDict`` key required by the stub is there, no
key the stub does not know, and each value of the declared type (numpy
arrays of the declared dtype). A report or payload that gains, loses or
retypes a key fails here until the stub follows.

The stub checked is the one the installed wheel ships
(``limber_core/__init__.pyi``), executed as a Python module.
"""

import collections.abc
import pathlib
import types
import typing

import numpy as np
import pytest

import limber_core

from conftest import REPO, enable_addon


@pytest.fixture(autouse=True)
def _extension(extension_zip):
    """limber_core comes from the installed extension's wheel."""


@pytest.fixture(scope="module")
def stub(extension_zip):
    # Blender removes a disabled extension's wheels from site-packages (an
    # earlier test's factory settings disable it; the imported module stays
    # in memory), so the stub is on disk only while the extension is enabled.
    enable_addon()
    path = pathlib.Path(limber_core.__file__).with_name("__init__.pyi")
    assert path.is_file(), f"the wheel ships no stub next to {limber_core.__file__}"
    module = types.ModuleType("limber_core_stub")
    exec(compile(path.read_text(encoding="utf-8"), str(path), "exec"), module.__dict__)
    return module


def mismatches(value, tp, where="result"):
    """Where `value` does not have type `tp` (an empty list when it does)."""
    if tp is typing.Any:
        return []
    if tp is None or tp is type(None):
        return [] if value is None else [f"{where}: expected None, got {type(value).__name__}"]
    if typing.is_typeddict(tp):
        if not isinstance(value, dict):
            return [f"{where}: expected a dict ({tp.__name__}), got {type(value).__name__}"]
        hints = typing.get_type_hints(tp)
        out = [f"{where}: missing key {k!r} of {tp.__name__}"
               for k in sorted(tp.__required_keys__ - value.keys())]
        out += [f"{where}: key {k!r} is not in {tp.__name__} (add it to the stub)"
                for k in sorted(value.keys() - hints.keys())]
        for key in sorted(value.keys() & hints.keys()):
            out += mismatches(value[key], hints[key], f"{where}[{key!r}]")
        return out
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        branches = [mismatches(value, arm, where) for arm in args]
        if any(not b for b in branches):
            return []
        return [f"{where}: matches none of {tp}: " + "; ".join(b[0] for b in branches)]
    if origin is typing.Literal:
        return [] if value in args else [f"{where}: {value!r} is not one of {args}"]
    if origin is np.ndarray:
        if not isinstance(value, np.ndarray):
            return [f"{where}: expected a numpy array, got {type(value).__name__}"]
        (scalar,) = typing.get_args(args[1])
        return [] if value.dtype == np.dtype(scalar) else [
            f"{where}: dtype {value.dtype}, the stub says {np.dtype(scalar)}"]
    if origin in (list, collections.abc.Sequence):
        if not isinstance(value, list):
            return [f"{where}: expected a list, got {type(value).__name__}"]
        return [m for i, item in enumerate(value) for m in mismatches(item, args[0], f"{where}[{i}]")]
    if origin is tuple:
        if not isinstance(value, tuple) or len(value) != len(args):
            return [f"{where}: expected a {len(args)}-tuple, got {value!r:.60}"]
        return [m for i, (v, a) in enumerate(zip(value, args)) for m in mismatches(v, a, f"{where}[{i}]")]
    if origin in (dict, collections.abc.Mapping):
        if not isinstance(value, dict):
            return [f"{where}: expected a dict, got {type(value).__name__}"]
        return [m for k, v in value.items()
                for m in mismatches(k, args[0], f"{where} key") + mismatches(v, args[1], f"{where}[{k!r}]")]
    if tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return [] if ok else [f"{where}: expected float, got {type(value).__name__}"]
    if tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return [] if ok else [f"{where}: expected int, got {type(value).__name__}"]
    if isinstance(tp, type):
        return [] if isinstance(value, tp) else [
            f"{where}: expected {tp.__name__}, got {type(value).__name__}"]
    raise TypeError(f"{where}: the checker does not know {tp!r}; teach tests/test_stub.py")


def assert_returns(stub, name, value):
    declared = typing.get_type_hints(getattr(stub, name))["return"]
    problems = mismatches(value, declared, f"{name}()")
    assert not problems, "\n".join(problems)


def test_the_checker_catches_drift(stub):
    # A key the stub lacks, a key it requires, a wrong dtype, a wrong scalar.
    skin = {"indices": np.zeros((2, 4), np.uint32), "weights": np.zeros((2, 4), np.float32)}
    assert not mismatches(skin, stub.SkinPayload)
    assert mismatches({**skin, "extra": 1}, stub.SkinPayload)
    assert mismatches({"indices": skin["indices"]}, stub.SkinPayload)
    assert mismatches({**skin, "weights": skin["weights"].astype(np.float64)}, stub.SkinPayload)
    timing = {"stage": "x", "ms": 1.0}
    assert not mismatches(timing, stub.StageMilliseconds)
    assert mismatches({"stage": "x", "ms": "1"}, stub.StageMilliseconds)


def bar(rings=5):
    """A square tube along +Z with two bones and a still action."""
    ring = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], np.float32)
    positions = np.concatenate(
        [np.c_[ring, np.full(4, 0.5 * r, np.float32)] for r in range(rings)]).astype(np.float32)
    tris = [[r * 4 + s, r * 4 + (s + 1) % 4, r * 4 + (s + 1) % 4 + 4] for r in range(rings - 1)
            for s in range(4)]
    tris += [[r * 4 + s, r * 4 + (s + 1) % 4 + 4, r * 4 + s + 4] for r in range(rings - 1)
             for s in range(4)]
    frame = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float32)
    rest = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    rest[:, :3, :3] = frame
    rest[1, 2, 3] = 1.0
    t = np.clip(positions[:, 2] / 2.0, 0, 1)
    v = len(positions)
    keys = np.stack([positions, positions + np.float32(0.01)]).astype(np.float32)
    return {
        "positions": positions, "triangles": np.array(tris, np.uint32),
        "armature": {"bone_names": ["root", "tip"], "parents": np.array([-1, 0], np.int32),
                     "armature_from_bone_rest": np.ascontiguousarray(rest),
                     "bone_lengths": np.ones(2, np.float32)},
        "skin": {"group_names": ["root", "tip"],
                 "weights": np.ascontiguousarray(np.c_[1 - t, t].astype(np.float32))},
        "actions": [{"name": "still", "fps": 24.0, "frame_start": 1,
                     "armature_from_bone_posed": np.ascontiguousarray(np.stack([rest, rest]))}],
        "shape_keys": {"names": ["Basis", "up"], "positions": keys,
                       "relative_to": np.zeros(2, np.int32),
                       "animation": {"values": np.array([[0, 0], [0, 1]], np.float32)}},
        "config": {"surface_points": 50},
    }, v


def test_roundtrip_fixture_result_matches_the_stub(stub):
    kwargs, _ = bar()
    result = limber_core._roundtrip_fixture(**kwargs)
    assert_returns(stub, "_roundtrip_fixture", result)
    payload, _ = result
    # Every optional part of the payload was exercised.
    assert {"armature", "skin", "actions", "shape_keys", "point_clouds"} <= payload.keys()


def tube(rings=12, segments=10):
    z = np.linspace(0.0, 2.0, rings)
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    side = np.concatenate([np.c_[0.2 * np.cos(a), 0.2 * np.sin(a), np.full(segments, zi)]
                           for zi in z])
    positions = np.vstack([side, [[0, 0, 0], [0, 0, 2.0]]]).astype(np.float32)
    bottom, top, last = len(side), len(side) + 1, (rings - 1) * segments
    tris = []
    for r in range(rings - 1):
        for s in range(segments):
            i0, i1 = r * segments + s, r * segments + (s + 1) % segments
            tris += [(i0, i1, i1 + segments), (i0, i1 + segments, i0 + segments)]
    for s in range(segments):
        tris += [(bottom, (s + 1) % segments, s), (top, last + s, last + (s + 1) % segments)]
    frames = []
    for f in range(6):
        angle, out = np.radians(60) * f / 5, positions.copy()
        upper = positions[:, 2] > 1.0
        c, s = np.cos(angle), np.sin(angle)
        y, zz = positions[upper, 1], positions[upper, 2] - 1.0
        out[upper, 1], out[upper, 2] = c * y - s * zz, s * y + c * zz + 1.0
        frames.append(out)
    return positions, np.array(tris, np.uint32), np.stack(frames).astype(np.float32)


def test_rig_from_motion_result_matches_the_stub(stub):
    positions, triangles, frames = tube()
    quick = {"voxel_resolution": 48, "smoothing_sigma": 1.5, "warmup_steps_per_motion": 30,
             "refine_steps": 30, "skin_solve_rounds": 1, "skin_round_steps": 30,
             "batch_vertices": 128}
    result = limber_core.rig_from_motion(positions=positions, triangles=triangles, frames=frames,
                                         name="tube", config=quick)
    assert_returns(stub, "rig_from_motion", result)


def test_animate_from_video_result_matches_the_stub(stub):
    import test_animate_operator as afv

    positions, triangles = afv.tube(rings=8, segments=8)
    frames = np.stack([afv.bend(positions, np.radians(20) * f) for f in range(3)]).astype(np.float32)
    masks = afv.masks_of(frames, triangles)
    result = limber_core.animate_from_video(
        positions=positions, triangles=triangles,
        colors=np.full((len(positions), 3), 0.5, np.float32), armature=afv.armature_dict(),
        weights=afv.weights_of(positions), frames=np.repeat(masks[..., None], 3, axis=3) * 0.5,
        masks=masks, camera=afv.side_camera(), config={**afv.QUICK, "epochs": 3})
    assert_returns(stub, "animate_from_video", result)
    # Every optional part of the payload was exercised.
    assert "shape_keys" in result[0]


def test_transfer_motion_result_matches_the_stub(stub):
    import test_animate_operator as afv

    positions, triangles = afv.tube(rings=8, segments=8)
    frames = np.stack([afv.bend(positions * np.float32(1.1), np.radians(20) * f, pivot_z=1.1)
                       for f in range(3)]).astype(np.float32)
    masks = afv.masks_of(frames, triangles)
    armature = {**afv.armature_dict(), "deform": np.array([True, True])}
    result = limber_core.transfer_motion(
        positions=positions, triangles=triangles,
        colors=np.full((len(positions), 3), 0.5, np.float32), armature=armature,
        weights=afv.weights_of(positions), frames=np.repeat(masks[..., None], 3, axis=3) * 0.5,
        masks=masks, camera=afv.side_camera(),
        config={"iterations": 2, "stage1_iterations": 1, "gaussians": 200})
    assert_returns(stub, "transfer_motion", result)


def disc_view(yaw, res=48):
    """A drawn disc: flat orange fill, dark outline, transparent outside."""
    y, x = (np.mgrid[0:res, 0:res] + 0.5) / res * 2 - 1
    r = np.hypot(x, y)
    image = np.zeros((res, res, 4), np.float32)
    image[r < 0.8] = [1.0, 0.5, 0.1, 1.0]
    image[(r >= 0.72) & (r < 0.8)] = [0.05, 0.05, 0.05, 1.0]
    return {"image": image, "yaw": yaw}


def test_model_sheet_result_matches_the_stub(stub):
    a, b = np.mgrid[0:8, 0:12]
    theta, phi = (a.ravel() + 0.5) / 8 * np.pi, b.ravel() / 12 * 2 * np.pi
    positions = np.c_[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                      np.cos(theta)].astype(np.float32) * 0.5
    idx = np.arange(96).reshape(8, 12)
    quads = [(idx[i, j], idx[i, (j + 1) % 12], idx[i + 1, (j + 1) % 12], idx[i + 1, j])
             for i in range(7) for j in range(12)]
    triangles = np.array([(q[0], q[1], q[2]) for q in quads] + [(q[0], q[2], q[3]) for q in quads],
                         np.uint32)
    # Every stage on, with few steps, so every log of the report is checked.
    quick = {"cameras": {"working_max_side": 48, "antialias_iterations": 10},
             "deform": {"working_max_side": 48, "iterations": 5},
             "warps": {"steps": 5, "surface_points": 300}}
    decal = np.zeros((48, 48), np.uint8)
    decal[20:26, 20:26] = 1
    result = limber_core.model_sheet(
        positions=positions, triangles=triangles, views=[disc_view(0.0), disc_view(90.0)],
        decals=[{"view": 0, "mask": decal}], config=quick)
    assert_returns(stub, "model_sheet", result)
    report = result["report"]
    assert report["deformation"] is not None and report["ray_warps"] is not None


def test_gltf_scene_and_defaults_match_the_stub(stub, tmp_path):
    scene = limber_core.read_gltf(REPO / "tests" / "fixtures" / "CesiumMan.glb")
    assert_returns(stub, "read_gltf", scene)
    assert scene["meshes"] and scene["skeletons"] and scene["clips"]
    limber_core.write_gltf(tmp_path / "again.glb", scene)
    for name in ("_roundtrip_fixture_defaults", "rig_from_motion_defaults", "model_sheet_defaults",
                 "animate_from_video_defaults", "transfer_motion_defaults"):
        assert_returns(stub, name, getattr(limber_core, name)())
    job = limber_core.Job()
    hints = typing.get_type_hints(stub.Job.progress)["return"]
    assert not mismatches(job.progress(), hints)
    assert not mismatches(job.warnings(), typing.get_type_hints(stub.Job.warnings)["return"])
