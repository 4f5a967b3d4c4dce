"""The TRELLIS shape-flow adapter (addon/providers/trellis_shape_flow.py):
its clear failures without the model (missing folders and files, torch or
TRELLIS not installed) and its numpy parts (meshing the decoded occupancy,
placing TRELLIS's unit cube on the mesh). The adapter's network calls are
not run here (no torch, no weights; see its docstring)."""

import importlib.util
import pathlib
import sys

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent


def _adapter():
    path = REPO / "addon" / "providers" / "trellis_shape_flow.py"
    spec = importlib.util.spec_from_file_location("limber_trellis_shape_flow", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def local(tmp_path):
    """A well-formed TRELLIS folder, DINOv2 clone and weights file (empty:
    nothing past the imports is reached)."""
    checkpoint = tmp_path / "TRELLIS-image-large"
    (checkpoint / "ckpts").mkdir(parents=True)
    (checkpoint / "pipeline.json").write_text("{}")
    repo = tmp_path / "dinov2"
    repo.mkdir()
    (repo / "hubconf.py").write_text("")
    weights = tmp_path / "dinov2_vitl14_reg4_pretrain.pth"
    weights.write_bytes(b"")
    return checkpoint, repo, weights


REST = np.array([[0, 0, 0], [1, 2, 4]], dtype=np.float32)


def test_it_fails_clearly_without_torch_or_trellis(local, monkeypatch):
    adapter = _adapter()
    checkpoint, repo, weights = map(str, local)
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    with pytest.raises(RuntimeError, match="needs PyTorch and TRELLIS.*torch is not installed"):
        adapter.TrellisShapeFlow(checkpoint, repo, weights, REST)
    monkeypatch.setitem(sys.modules, "torch", type(sys)("torch"))
    monkeypatch.setitem(sys.modules, "trellis", None)
    with pytest.raises(RuntimeError, match="trellis.pipelines is not installed"):
        adapter.TrellisShapeFlow(checkpoint, repo, weights, REST)


@pytest.mark.parametrize("case", ["none", "missing", "no_pipeline", "no_ckpts", "no_repo",
                                  "no_weights", "matrix"])
def test_bad_paths_are_named_before_any_import(local, case, monkeypatch):
    adapter = _adapter()
    monkeypatch.setitem(sys.modules, "torch", None)
    checkpoint, repo, weights = local
    args = [str(checkpoint), str(repo), str(weights), REST]
    kwargs = {}
    needle = {
        "none": "no TRELLIS checkpoint folder given",
        "missing": "does not exist",
        "no_pipeline": "no pipeline.json",
        "no_ckpts": "no ckpts/",
        "no_repo": "hubconf.py",
        "no_weights": "DINOv2 weights file",
        "matrix": "4x4",
    }[case]
    if case == "none":
        args[0] = ""
    elif case == "missing":
        args[0] = str(checkpoint.parent / "nowhere")
    elif case == "no_pipeline":
        (checkpoint / "pipeline.json").unlink()
    elif case == "no_ckpts":
        (checkpoint / "ckpts").rmdir()
    elif case == "no_repo":
        (repo / "hubconf.py").unlink()
    elif case == "no_weights":
        weights.unlink()
    else:
        kwargs["object_from_trellis"] = np.eye(3)
    with pytest.raises(ValueError, match=needle):
        adapter.TrellisShapeFlow(*args, **kwargs)


def _edges(triangles):
    edges = {}
    for t in triangles:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            edges[(a, b)] = edges.get((a, b), 0) + 1
    return edges


def _manifold(triangles):
    """Watertight and consistently wound: every directed edge once, its
    reverse once."""
    edges = _edges(triangles)
    return all(n == 1 and edges.get((b, a)) == 1 for (a, b), n in edges.items())


def _closed(triangles):
    """Closed and consistently wound, edges where voxels touch only along
    them included: each directed edge as often as its reverse."""
    edges = _edges(triangles)
    return all(edges.get((b, a)) == n for (a, b), n in edges.items())


def _volume(positions, triangles):
    p = positions.astype(np.float64)[triangles]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def test_occupancy_is_meshed_closed_and_outward():
    adapter = _adapter()
    one = np.zeros((4, 4, 4), bool)
    one[1, 2, 3] = True
    positions, triangles = adapter.occupancy_mesh(one, np.eye(4))
    assert positions.shape == (8, 3) and triangles.shape == (12, 3)
    assert _manifold(triangles)
    assert _volume(positions, triangles) == pytest.approx(1 / 64)
    np.testing.assert_allclose(positions.min(axis=0), [-0.25, 0.0, 0.25])
    # An L of two boxes: a manifold, its volume the voxel count.
    ell = np.zeros((5, 5, 5), bool)
    ell[0:4, 0:2, 0:3] = True
    ell[0:2, 0:5, 0:3] = True
    positions, triangles = adapter.occupancy_mesh(ell, np.eye(4))
    assert _manifold(triangles)
    assert _volume(positions, triangles) == pytest.approx(ell.sum() / 125)
    # A random blob touching the grid's walls (and itself along edges):
    # closed, outward, its volume the voxel count.
    rng = np.random.default_rng(0)
    blob = rng.random((6, 6, 6)) > 0.5
    place = np.diag([2.0, 2.0, 2.0, 1.0])
    place[:3, 3] = (1.0, -1.0, 0.5)
    positions, triangles = adapter.occupancy_mesh(blob, place)
    assert _closed(triangles)
    assert _volume(positions, triangles) == pytest.approx(blob.sum() * (2 / 6) ** 3, rel=1e-5)
    with pytest.raises(ValueError, match="empty"):
        adapter.occupancy_mesh(np.zeros((3, 3, 3), bool), np.eye(4))


def test_the_unit_cube_is_placed_on_the_rest_mesh():
    adapter = _adapter()
    m = adapter.default_object_from_trellis(REST)
    corners = np.array([[-0.5, -0.5, -0.5, 1], [0.5, 0.5, 0.5, 1]]) @ m.T
    np.testing.assert_allclose(corners[:, :3], [[-1.5, -1.0, 0.0], [2.5, 3.0, 4.0]])
    with pytest.raises(ValueError, match="no extent"):
        adapter.default_object_from_trellis(np.zeros((3, 3)))
