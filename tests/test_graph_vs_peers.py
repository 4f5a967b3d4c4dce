"""limber_core.graph / solve against their peers: scikit-learn's DBSCAN and
HDBSCAN, scipy's minimum spanning tree, maximum flow and sparse solve.

Runs the Rust driver `rustlib/core/examples/graph_peers.rs` (built once with
cargo, release) with one JSON request per call.
"""

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest

import sklearn.cluster as sklearn_cluster  # noqa: E402  (requirements-dev.txt)
import scipy.sparse as sp  # noqa: E402
from scipy.sparse.csgraph import maximum_flow, minimum_spanning_tree  # noqa: E402
from scipy.sparse.linalg import spsolve  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def driver():
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "limber-core", "--example", "graph_peers"],
        cwd=ROOT,
        check=True,
    )
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    exe = target / "release" / "examples" / "graph_peers"

    def call(request):
        out = subprocess.run([str(exe)], input=json.dumps(request), capture_output=True, text=True, cwd=ROOT)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)["result"]

    return call


def same_partition(a, b):
    """Equal labellings up to a permutation of cluster ids (noise -1 fixed)."""
    a, b = np.asarray(a), np.asarray(b)
    if not np.array_equal(a == -1, b == -1):
        return False
    fwd, inv = {}, {}
    for x, y in zip(a.tolist(), b.tolist()):
        if fwd.setdefault(x, y) != y or inv.setdefault(y, x) != x:
            return False
    return True


def blobs(seed, n_per, centres, spread):
    rng = np.random.default_rng(seed)
    pts = np.concatenate([c + spread * rng.standard_normal((n_per, len(c))) for c in centres])
    return pts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dbscan_matches_sklearn(driver, seed):
    pts = blobs(seed, 60, [(0, 0), (3, 0), (0, 3), (3, 3)], 0.6)
    pts = np.concatenate([pts, np.random.default_rng(seed + 9).uniform(-2, 5, (30, 2))])
    for eps, ms in [(0.3, 5), (0.5, 4), (0.25, 3)]:
        want = sklearn_cluster.DBSCAN(eps=eps, min_samples=ms).fit_predict(pts)
        got = driver({"algo": "dbscan", "dim": 2, "points": pts.ravel().tolist(), "eps": eps, "min_samples": ms})
        # Same cluster growth order as scikit-learn: identical labels.
        assert got == want.tolist()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hdbscan_matches_sklearn_on_blobs(driver, seed):
    pts = blobs(seed, 50, [(0, 0, 0), (6, 0, 0), (0, 6, 0), (0, 0, 6)], 0.7)
    for mcs, ms in [(5, None), (10, 4)]:
        want = sklearn_cluster.HDBSCAN(min_cluster_size=mcs, min_samples=ms, copy=True).fit_predict(pts)
        req = {"algo": "hdbscan", "dim": 3, "points": pts.ravel().tolist(), "min_cluster_size": mcs}
        if ms is not None:
            req["min_samples"] = ms
        got = driver(req)
        assert same_partition(got, want), (got, want.tolist())


def test_hdbscan_weights_equal_the_expanded_dataset(driver):
    rng = np.random.default_rng(5)
    # Quantised "colours": unique points with pixel counts.
    pts = blobs(5, 25, [(20, 10, 10), (60, -20, 30), (40, 40, -30)], 3.0)
    weights = rng.integers(1, 6, len(pts))
    expanded = np.repeat(pts, weights, axis=0)
    mcs = 12
    want = sklearn_cluster.HDBSCAN(min_cluster_size=mcs, copy=True).fit_predict(expanded)
    got = driver(
        {"algo": "hdbscan", "dim": 3, "points": pts.ravel().tolist(), "weights": weights.tolist(), "min_cluster_size": mcs}
    )
    assert same_partition(np.repeat(got, weights), want)
    assert len(set(got) - {-1}) == 3


def test_mst_weight_matches_scipy(driver):
    pts = np.random.default_rng(3).uniform(0, 1, (300, 3)).astype(np.float32).astype(np.float64)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    want = minimum_spanning_tree(d).sum()
    got = driver({"algo": "mst", "points": pts.ravel().tolist()})
    assert abs(got - want) < 1e-6 * want


@pytest.mark.parametrize("seed", range(5))
def test_maxflow_matches_scipy(driver, seed):
    rng = np.random.default_rng(seed)
    n = 60
    dense = rng.integers(0, 10, (n, n)) * (rng.uniform(size=(n, n)) < 0.1)
    np.fill_diagonal(dense, 0)
    dense[:, 0] = 0  # nothing flows into the source or out of the sink
    dense[n - 1, :] = 0
    want = maximum_flow(sp.csr_matrix(dense.astype(np.int32)), 0, n - 1).flow_value
    edges = [[int(i), int(j), float(dense[i, j])] for i, j in zip(*np.nonzero(dense))]
    got = driver({"algo": "maxflow", "n": n, "edges": edges, "source": 0, "sink": n - 1})
    assert got == want


def test_cholesky_matches_scipy_spsolve(driver):
    rng = np.random.default_rng(1)
    n = 400
    a = sp.random(n, n, density=0.01, random_state=2)
    a = a + a.T
    a = a + sp.diags(np.abs(a).sum(axis=1).A1 + 1.0)
    a = a.tocoo()
    b = rng.standard_normal(n)
    want = spsolve(a.tocsc(), b)
    entries = [[int(i), int(j), float(v)] for i, j, v in zip(a.row, a.col, a.data)]
    got = np.array(driver({"algo": "cholesky", "n": n, "entries": entries, "rhs": b.tolist()}))
    assert np.max(np.abs(got - want)) < 1e-10 * max(1.0, np.max(np.abs(want)))
