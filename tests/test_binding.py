"""The `limber_core` binding, as the installed extension's wheel provides it:
exception classes, argument validation (each bad input raises the right
class with a message naming the problem), zero-copy results, the Job handle
(cancellation from another thread, progress), GIL release, panic guard and
the glTF bridge. The conventions are exercised through the round-trip
fixture (`_roundtrip_fixture`, the read/write path's test entry), which
takes every kind of argument the pipelines take."""

import struct
import threading
import time

import numpy as np
import pytest

import limber_core as lc


@pytest.fixture(autouse=True)
def _extension(extension_zip):
    """limber_core comes from the installed extension's wheel."""


def bar(rings=5, with_armature=True):
    """A square tube along +Z, 4 vertices a ring, two bones up its axis."""
    ring = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], np.float32)
    positions = np.concatenate(
        [np.c_[ring, np.full(4, 0.5 * r, np.float32)] for r in range(rings)]
    ).astype(np.float32)
    tris = []
    for r in range(rings - 1):
        for s in range(4):
            a, b = r * 4 + s, r * 4 + (s + 1) % 4
            tris += [[a, b, b + 4], [a, b + 4, a + 4]]
    kw = {"positions": positions, "triangles": np.array(tris, np.uint32)}
    if with_armature:
        # Bones along +Z: Blender's zero-roll frame for +Z has columns
        # x = (1, 0, 0), y = (0, 0, 1), z = (0, -1, 0).
        frame = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float32)
        rest = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
        rest[:, :3, :3] = frame
        rest[1, 2, 3] = 1.0
        t = np.clip(positions[:, 2] / 2.0, 0, 1)
        kw["armature"] = {
            "bone_names": ["root", "tip"],
            "parents": np.array([-1, 0], np.int32),
            "armature_from_bone_rest": np.ascontiguousarray(rest),
            "bone_lengths": np.ones(2, np.float32),
        }
        kw["skin"] = {
            "group_names": ["root", "tip"],
            "weights": np.ascontiguousarray(np.c_[1 - t, t].astype(np.float32)),
        }
        kw["actions"] = [
            {"name": "still", "fps": 24.0, "frame_start": 1,
             "armature_from_bone_posed": np.ascontiguousarray(np.stack([rest, rest]))}
        ]
    return kw


def test_exception_hierarchy():
    assert issubclass(lc.LimberError, Exception)
    for name, extra in [
        ("InputError", ValueError),
        ("FormatError", ValueError),
        ("IoError", OSError),
        ("Cancelled", None),
        ("NumericalError", ArithmeticError),
        ("ProviderError", None),
    ]:
        cls = getattr(lc, name)
        assert issubclass(cls, lc.LimberError), name
        if extra is not None:
            assert issubclass(cls, extra), name
        assert cls.__module__ == "limber_core"


def test_roundtrip_payload_shapes_dtypes_and_values():
    payload, report = lc._roundtrip_fixture(**bar(), config={"surface_points": 100})
    v = 20
    assert payload["mesh"]["positions"].shape == (v, 3)
    arm = payload["armature"]
    assert arm["bone_names"] == ["root", "tip"]
    assert arm["parents"].dtype == np.int32 and list(arm["parents"]) == [-1, 0]
    np.testing.assert_allclose(arm["heads"], [[0, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(arm["tails"], [[0, 0, 1], [0, 0, 2]], atol=1e-6)
    np.testing.assert_allclose(arm["rolls"], 0.0, atol=1e-6)
    assert arm["deform"].dtype == np.bool_
    skin = payload["skin"]
    assert skin["indices"].dtype == np.uint32 and skin["indices"].shape == (v, 2)
    np.testing.assert_allclose(skin["weights"].sum(1), 1.0, atol=1e-6)
    (action,) = payload["actions"]
    assert action["rotation_quaternion"].shape == (2, 2, 4)
    np.testing.assert_allclose(action["rotation_quaternion"][..., 0], 1.0, atol=1e-6)
    (color,) = payload["colors"]
    assert color["domain"] == "POINT" and color["data"].shape == (v, 4)
    # RfM Eq. S1 from the vertex normals the core computed.
    n = payload["mesh"]["normals"]
    np.testing.assert_allclose(color["data"][:, 0], 0.5 * n.sum(1) / 3 + 0.5, atol=1e-6)
    (cloud,) = payload["point_clouds"]
    assert cloud["positions"].shape == (100, 3) and cloud["colors"].shape == (100, 4)
    assert report["vertices"] == v and report["bones"] == 2 and report["surface_points"] == 100
    assert {t["stage"] for t in report["timings"]} >= {"validate", "skin", "surface points"}
    # Same input and seed: bit-identical; config as JSON text works too.
    again, _ = lc._roundtrip_fixture(**bar(), config='{"surface_points": 100}')
    assert np.array_equal(again["point_clouds"][0]["positions"], cloud["positions"])


def test_results_are_owned_by_rust_memory():
    payload, _ = lc._roundtrip_fixture(**bar())
    for arr in (payload["mesh"]["positions"], payload["skin"]["weights"], payload["colors"][0]["data"]):
        base = arr
        while isinstance(base, np.ndarray) and base.base is not None:
            base = base.base
        # A numpy-allocated array would end in an ndarray owning its data; the
        # binding's arrays end in the Rust vector's container.
        assert not isinstance(base, np.ndarray), type(base)
        assert arr.flags.c_contiguous


BAD_CASES = [
    ("nan", lambda kw: kw["positions"].__setitem__((3, 1), np.nan), lc.InputError,
     ["positions", "non-finite", "row 3"]),
    ("inf", lambda kw: kw["positions"].__setitem__((0, 2), np.inf), lc.InputError,
     ["positions", "non-finite"]),
    ("negative index",
     lambda kw: kw.__setitem__("triangles", np.where(np.arange(kw["triangles"].size).reshape(-1, 3) == 4,
                                                    -1, kw["triangles"]).astype(np.int32)),
     lc.InputError, ["triangles", "negative"]),
    ("index out of range", lambda kw: kw["triangles"].__setitem__((2, 1), 99), lc.InputError,
     ["triangles", "99", "20 vertices"]),
    ("empty mesh", lambda kw: kw.update(positions=np.zeros((0, 3), np.float32),
                                        triangles=np.zeros((0, 3), np.uint32)),
     lc.InputError, ["positions", "empty"]),
    ("no faces", lambda kw: kw.update(triangles=np.zeros((0, 3), np.uint32)), lc.InputError,
     ["triangles", "empty"]),
    ("mismatched skin", lambda kw: kw["skin"].update(weights=np.ones((19, 2), np.float32)),
     lc.InputError, ["skin['weights']", "[19, 2]", "expected [20, 2]"]),
    ("mismatched bones", lambda kw: kw["armature"].update(bone_lengths=np.ones(3, np.float32)),
     lc.InputError, ["bone_lengths", "shape"]),
    ("bad parent", lambda kw: kw["armature"].update(parents=np.array([-1, 5], np.int32)),
     lc.InputError, ["armature['parents'][1]", "5"]),
    ("wrong dtype float64", lambda kw: kw.update(positions=kw["positions"].astype(np.float64)),
     lc.InputError, ["positions", "float64", "float32"]),
    ("wrong dtype int64", lambda kw: kw.update(triangles=kw["triangles"].astype(np.int64)),
     lc.InputError, ["triangles", "int64"]),
    ("non-contiguous", lambda kw: kw.update(positions=np.asfortranarray(kw["positions"])),
     lc.InputError, ["positions", "C-contiguous"]),
    ("strided view", lambda kw: kw.update(
        positions=np.repeat(kw["positions"], 2, axis=0)[::2]), lc.InputError,
     ["positions", "C-contiguous"]),
    ("wrong shape", lambda kw: kw.update(positions=kw["positions"][:, :2].copy()), lc.InputError,
     ["positions", "shape", "[N, 3]"]),
    ("a list", lambda kw: kw.update(positions=kw["positions"].tolist()), lc.InputError,
     ["positions", "numpy array", "list"]),
    ("zero-length bone", lambda kw: kw["armature"].update(bone_lengths=np.array([1, 0], np.float32)),
     lc.InputError, ["bone 1", "length"]),
    ("nan weight", lambda kw: kw["skin"]["weights"].__setitem__((4, 0), np.nan), lc.InputError,
     ["skin['weights']", "non-finite"]),
    ("unknown config key", lambda kw: kw.update(config={"surface_pionts": 3}), lc.InputError,
     ["config", "surface_pionts"]),
    ("bad config value", lambda kw: kw.update(config={"max_influences": 0}), lc.InputError,
     ["max_influences"]),
    ("config type", lambda kw: kw.update(config=3), lc.InputError, ["config"]),
    ("pose frames", lambda kw: kw["actions"][0].update(
        armature_from_bone_posed=np.zeros((0, 2, 4, 4), np.float32)), lc.InputError, ["no frames"]),
]


@pytest.mark.parametrize("case", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_inputs_raise_named_errors(case):
    _, mutate, cls, words = case
    kw = bar()
    mutate(kw)
    with pytest.raises(cls) as info:
        lc._roundtrip_fixture(**kw)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"
    assert isinstance(info.value, ValueError)


def test_arguments_are_keyword_only():
    kw = bar(with_armature=False)
    with pytest.raises(TypeError):
        lc._roundtrip_fixture(kw["positions"], kw["triangles"])


def big_character(vertices_side=640, groups=24):
    """A wavy grid with dense weights over `groups` bones in a chain: long
    enough (a fraction of a second) to cancel and to watch the GIL."""
    n = vertices_side
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    positions = np.c_[x.ravel(), y.ravel(), (0.05 * np.sin(9 * x) * np.cos(7 * y)).ravel()]
    idx = np.arange(n * n, dtype=np.uint32).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    triangles = np.ascontiguousarray(np.r_[np.c_[a, b, c], np.c_[a, c, d]], dtype=np.uint32)
    rest = np.tile(np.eye(4, dtype=np.float32), (groups, 1, 1))
    rest[:, 0, 3] = np.linspace(0, 1, groups)
    centres = np.linspace(0, 1, groups, dtype=np.float32)
    weights = np.exp(-((positions[:, :1] - centres[None]) ** 2) / 0.01).astype(np.float32)
    return {
        "positions": np.ascontiguousarray(positions, np.float32),
        "triangles": triangles,
        "armature": {
            "bone_names": [f"b{i}" for i in range(groups)],
            "parents": np.arange(-1, groups - 1, dtype=np.int32),
            "armature_from_bone_rest": rest,
            "bone_lengths": np.full(groups, 0.05, np.float32),
        },
        "skin": {"group_names": [f"b{i}" for i in range(groups)],
                 "weights": np.ascontiguousarray(weights)},
        "config": {"surface_points": 200_000},
    }


def test_cancel_from_another_thread_raises_cancelled():
    kw = big_character()
    job = lc.Job()
    seen = []

    def canceller():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            stage, fraction = job.progress()
            if stage == "skin":
                seen.append((stage, fraction))
                job.cancel()
                return
            time.sleep(0.0005)

    thread = threading.Thread(target=canceller)
    thread.start()
    with pytest.raises(lc.Cancelled):
        lc._roundtrip_fixture(job=job, **kw)
    thread.join()
    assert seen and seen[0][0] == "skin"
    assert job.cancelled
    # The same input runs to completion without a cancel, reporting progress 1.
    done = lc.Job()
    lc._roundtrip_fixture(job=done, **kw)
    assert done.progress()[1] == 1.0 and not done.cancelled


def test_gil_is_released_during_a_long_call():
    kw = big_character()
    counter = [0]
    running = threading.Event()
    stop = threading.Event()

    def spin():
        running.set()
        while not stop.is_set():
            counter[0] += 1

    thread = threading.Thread(target=spin)
    thread.start()
    running.wait()
    before = counter[0]
    started = time.perf_counter()
    lc._roundtrip_fixture(**kw)
    elapsed = time.perf_counter() - started
    during = counter[0] - before
    stop.set()
    thread.join()
    # Had the call held the GIL, the spinning thread could not have run at all
    # between the two reads (only Python code switches threads).
    assert elapsed > 0.05, f"the call was too short ({elapsed:.3f} s) to tell"
    assert during > 10_000, f"the Python thread advanced only {during} times in {elapsed:.2f} s"


def test_job_is_polled_and_collects_warnings():
    kw = bar()
    kw["skin"]["group_names"] = ["root", "unrelated"]
    job = lc.Job()
    assert job.progress() == ("", 0.0) and job.warnings() == [] and not job.cancelled
    lc._roundtrip_fixture(job=job, **kw)
    assert any("unrelated" in w for w in job.warnings()), job.warnings()
    assert "limber_core.Job" in repr(job)


def test_no_panic_crosses_the_boundary():
    with pytest.raises(lc.LimberError) as info:
        lc._panic_for_test(message="boom")
    assert "internal error: boom" in str(info.value)
    assert type(info.value) is lc.LimberError


def test_gltf_round_trip_through_the_core(tmp_path):
    path = tmp_path / "bar.glb"
    payload, report = lc._roundtrip_fixture(**bar(), gltf_path=str(path), name="bar")
    scene = lc.read_gltf(str(path))
    (mesh,) = scene["meshes"]
    assert mesh["positions"].shape == (20, 3)
    # Vertex order may be kept or not; compare as sets of points.
    got = np.sort(mesh["positions"].round(5), axis=0)
    want = np.sort(payload["mesh"]["positions"].round(5), axis=0)
    np.testing.assert_allclose(got, want, atol=1e-5)
    (skeleton,) = scene["skeletons"]
    assert skeleton["joint_names"] == ["root", "tip"]
    assert mesh["skin"]["weights"].shape == (20, 4)
    np.testing.assert_allclose(mesh["skin"]["weights"].sum(1), 1.0, atol=1e-5)
    assert len(scene["clips"]) == 1 and scene["clips"][0]["times"].shape == (2,)
    # write_gltf of the dict read back gives a file that reads back the same.
    again = tmp_path / "again.glb"
    lc.write_gltf(str(again), scene)
    scene2 = lc.read_gltf(str(again))
    np.testing.assert_array_equal(scene2["meshes"][0]["positions"], mesh["positions"])
    assert scene2["skeletons"][0]["joint_names"] == ["root", "tip"]


def test_gltf_errors(tmp_path):
    with pytest.raises(lc.IoError) as info:
        lc.read_gltf(str(tmp_path / "missing.glb"))
    assert isinstance(info.value, OSError) and "missing.glb" in str(info.value)
    good = tmp_path / "good.glb"
    lc._roundtrip_fixture(**bar(), gltf_path=str(good))
    data = good.read_bytes()
    truncated = tmp_path / "truncated.glb"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(lc.FormatError):
        lc.read_gltf(str(truncated))
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"glTF" + struct.pack("<II", 2, 12) + b"\x00" * 3)
    with pytest.raises(lc.FormatError):
        lc.read_gltf(str(garbage))
    with pytest.raises(lc.InputError) as info:
        lc.write_gltf(str(tmp_path / "x.glb"), {"meshes": [{"positions": np.zeros((3, 3))}]})
    assert "float64" in str(info.value)


def test_shape_keys_and_vertex_animation_through_the_binding():
    kw = bar(with_armature=False)
    p = kw["positions"]
    keys = np.ascontiguousarray(np.stack([p, p + [0, 0, 1], p + [1, 0, 0]]), np.float32)
    kw["shape_keys"] = {
        "names": ["Basis", "Up", "Side"],
        "positions": keys,
        "relative_to": np.array([0, 0, 0], np.int32),
        "animation": {"name": "keys", "fps": 24.0, "frame_start": 1,
                      "values": np.array([[0, 0, 0], [0, 1, 0.5]], np.float32)},
    }
    kw["vertex_animation"] = {"name": "cache", "fps": 24.0, "frame_start": 1,
                              "positions": np.ascontiguousarray(np.stack([p, p * 2]), np.float32)}
    payload, report = lc._roundtrip_fixture(**kw)
    sk = payload["shape_keys"]
    assert sk["names"] == ["Up", "Side", "cache_0001", "cache_0002"]
    assert sk["deltas"].shape == (4, 20, 3)
    np.testing.assert_array_equal(sk["deltas"][0], np.tile([0, 0, 1], (20, 1)))
    np.testing.assert_array_equal(sk["deltas"][3], p)
    np.testing.assert_array_equal(sk["animation"]["values"], [[0, 0, 1, 0], [1, 0.5, 0, 1]])
    assert report["shape_keys"] == 4 and report["baked_frames"] == 2
    bad = dict(kw, vertex_animation=dict(kw["vertex_animation"],
                                         positions=np.zeros((2, 19, 3), np.float32)))
    with pytest.raises(lc.InputError, match=r"vertex_animation\['positions'\]"):
        lc._roundtrip_fixture(**bad)
    bad = dict(kw, shape_keys=dict(kw["shape_keys"], relative_to=np.array([0, 0, 7], np.int32)))
    with pytest.raises(lc.InputError, match="relative_to"):
        lc._roundtrip_fixture(**bad)
