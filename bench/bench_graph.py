"""Benchmark limber_core graph/solve routines against their peers in one run.

Usage: .venv/bin/python bench/bench_graph.py
Rust times are the routine alone (measured inside the driver
rustlib/core/examples/graph_peers.rs, release build), best of 3; peers best of 3.
"""

import json
import pathlib
import subprocess
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import maximum_flow
from scipy.sparse.linalg import splu
from sklearn.cluster import DBSCAN, HDBSCAN

ROOT = pathlib.Path(__file__).resolve().parents[1]
subprocess.run(["cargo", "build", "--release", "-q", "-p", "limber-core", "--example", "graph_peers"], cwd=ROOT, check=True)
EXE = ROOT / "target" / "release" / "examples" / "graph_peers"


def rust(req):
    best = None
    for _ in range(3):
        out = subprocess.run([str(EXE)], input=json.dumps(req), capture_output=True, text=True, check=True)
        s = json.loads(out.stdout)["seconds"]
        best = s if best is None else min(best, s)
    return best


def peer(fn):
    best = None
    for _ in range(3):
        t = time.perf_counter()
        fn()
        s = time.perf_counter() - t
        best = s if best is None else min(best, s)
    return best


rows = []
rng = np.random.default_rng(0)
for n in [2000, 5000]:
    pts = np.concatenate([c + 2.0 * rng.standard_normal((n // 4, 3)) for c in [(20, 0, 0), (60, 20, 0), (40, 50, 10), (0, 0, 60)]])
    r = rust({"algo": "hdbscan", "dim": 3, "points": pts.ravel().tolist(), "min_cluster_size": 20})
    p = peer(lambda: HDBSCAN(min_cluster_size=20).fit(pts))
    rows.append((f"HDBSCAN, {len(pts)} points in 3-D, min_cluster_size 20", r, "sklearn.cluster.HDBSCAN", p))
    r = rust({"algo": "dbscan", "dim": 3, "points": pts.ravel().tolist(), "eps": 1.0, "min_samples": 5})
    p = peer(lambda: DBSCAN(eps=1.0, min_samples=5).fit(pts))
    rows.append((f"DBSCAN, {len(pts)} points in 3-D", r, "sklearn.cluster.DBSCAN", p))

# Grid Laplacian (+ small mass) 200 x 200: factor + one solve.
w = 200
n = w * w
idx = np.arange(n).reshape(w, w)
i = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
j = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
a = sp.coo_matrix((-np.ones(len(i)), (i, j)), shape=(n, n))
a = a + a.T
a = a - sp.diags(a.sum(axis=1).A1) + sp.diags(np.full(n, 1e-3))
a = a.tocoo()
b = rng.standard_normal(n)
r = rust({"algo": "cholesky", "n": n, "entries": [[int(x), int(y), float(v)] for x, y, v in zip(a.row, a.col, a.data)], "rhs": b.tolist()})
ac = a.tocsc()
p = peer(lambda: splu(ac).solve(b))
rows.append((f"sparse SPD factor + solve, {w}x{w} grid Laplacian", r, "scipy splu (SuperLU, COLAMD)", p))

# Max-flow on a 4-connected 300 x 300 grid with random terminal capacities.
w = 300
n = w * w + 2
s, t = n - 2, n - 1
idx = np.arange(w * w).reshape(w, w)
i = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel(), idx[:, 1:].ravel(), idx[1:, :].ravel()])
j = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel(), idx[:, :-1].ravel(), idx[:-1, :].ravel()])
cap = rng.integers(1, 10, len(i))
src = rng.integers(0, 20, w * w)
snk = rng.integers(0, 20, w * w)
ii = np.concatenate([i, np.full(w * w, s), np.arange(w * w)])
jj = np.concatenate([j, np.arange(w * w), np.full(w * w, t)])
cc = np.concatenate([cap, src, snk])
keep = cc > 0
edges = [[int(x), int(y), float(c)] for x, y, c in zip(ii[keep], jj[keep], cc[keep])]
r = rust({"algo": "maxflow", "n": n, "edges": edges, "source": s, "sink": t})
g = sp.csr_matrix((cc[keep].astype(np.int32), (ii[keep], jj[keep])), shape=(n, n))
p = peer(lambda: maximum_flow(g, s, t))
rows.append(("max-flow, 300x300 4-connected grid + terminals", r, "scipy maximum_flow (dinic)", p))

print("| routine | Limber (s) | peer | peer (s) | peer / Limber |")
print("|---|---:|---|---:|---:|")
for name, r, pn, p in rows:
    print(f"| {name} | {r:.4f} | {pn} | {p:.4f} | {p / r:.2f}x |")
