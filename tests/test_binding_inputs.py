"""Bulk inputs read through numpy's read-only views (rustlib/python/src/
arrays.rs): the checks run on numpy's buffer and the values are copied once,
straight into the core's types. These cases reach past the first block of
the blocked finiteness test and through both index dtypes, and check that
what the core received is exactly what was passed."""

import numpy as np
import pytest

import limber_core as lc


@pytest.fixture(autouse=True)
def _extension(extension_zip):
    """limber_core comes from the installed extension's wheel."""


def grid(n=80):
    """An n x n grid: f32[n*n, 3] positions and u32[T, 3] triangles."""
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    positions = np.ascontiguousarray(np.c_[x.ravel(), y.ravel(), (x * y).ravel()], np.float32)
    idx = np.arange(n * n, dtype=np.uint32).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return positions, np.ascontiguousarray(np.r_[np.c_[a, b, c], np.c_[a, c, d]], np.uint32)


@pytest.mark.parametrize("row", [0, 1365, 5000, 6399])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_value_anywhere_is_found_and_named(row, bad):
    positions, triangles = grid()
    positions[row, 2] = bad
    with pytest.raises(lc.InputError, match=rf"positions .*non-finite.* at row {row} "
                                            rf"\(flat index {3 * row + 2}\)"):
        lc.rig_from_motion(positions=positions, triangles=triangles,
                           frames=np.stack([positions, positions]))


def test_a_late_frame_with_a_nan_is_refused():
    positions, triangles = grid()
    frames = np.repeat(positions[None], 6, axis=0)
    frames[5, 6000, 0] = np.nan
    with pytest.raises(lc.InputError, match=r"frames .*non-finite.* at row 5 "):
        lc.rig_from_motion(positions=positions, triangles=triangles, frames=frames)


def test_int32_and_uint32_triangles_are_read_alike(tmp_path):
    positions, triangles = grid(20)
    scenes = []
    for tris in (triangles, triangles.astype(np.int32)):
        path = tmp_path / f"{tris.dtype}.glb"
        lc.write_gltf(path, {"meshes": [{"name": "grid", "positions": positions, "triangles": tris}]})
        scenes.append(lc.read_gltf(path)["meshes"][0])
    for mesh in scenes:
        np.testing.assert_array_equal(mesh["positions"], positions)
        np.testing.assert_array_equal(mesh["triangles"], triangles)


@pytest.mark.parametrize("dtype", [np.uint32, np.int32])
def test_a_late_bad_index_is_named(dtype):
    positions, triangles = grid()
    triangles = triangles.astype(dtype)
    t = len(triangles) - 3
    triangles[t, 1] = len(positions)
    with pytest.raises(lc.InputError, match=rf"triangles holds index {len(positions)} at flat "
                                            rf"index {3 * t + 1}, but there are only "
                                            rf"{len(positions)} vertices"):
        lc.rig_from_motion(positions=positions, triangles=triangles,
                           frames=np.stack([positions, positions]))
    if dtype is np.int32:
        triangles[t, 1] = -7
        with pytest.raises(lc.InputError, match=rf"negative index \(-7\) at flat index {3 * t + 1}"):
            lc.rig_from_motion(positions=positions, triangles=triangles,
                               frames=np.stack([positions, positions]))


def test_the_core_receives_every_value_of_every_frame():
    # Frames written out by the core equal the frames passed in: each frame
    # is cut from numpy's buffer at the right offset. The round trip bakes a
    # vertex animation into one shape key per frame, returned as deltas.
    positions, triangles = grid(12)
    rng = np.random.default_rng(3)
    frames = (positions[None] + rng.normal(0, 0.01, (5, *positions.shape))).astype(np.float32)
    payload, _ = lc._roundtrip_fixture(positions=positions, triangles=triangles,
                                       vertex_animation={"positions": np.ascontiguousarray(frames)},
                                       config={"surface_points": 10})
    deltas = payload["shape_keys"]["deltas"]
    rebuilt = payload["mesh"]["positions"][None] + deltas[-len(frames):]
    np.testing.assert_allclose(rebuilt, frames, atol=1e-6)
