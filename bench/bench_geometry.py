"""Geometry benchmark (not a test): Limber's BVH closest-point queries, kd-tree
kNN and voxelisation against open3d and scipy on the same data, same run.

    .venv/bin/python bench/bench_geometry.py

Runs `cargo run --release -p limber-core --example bench_geometry -- DIR`,
which writes the 20k-triangle multi-shell mesh and 100k query points to DIR
and prints Limber's timings; then times the peers on those files. Every
figure is the best of 5 runs; ratios are peer time / Limber time (> 1 means
Limber is faster). Peers: see bench/requirements-peers.txt.
"""

import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = "/tmp/limber_bench_geometry"


def best_of(n, f):
    best, out = float("inf"), None
    for _ in range(n):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    run = subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", "limber-core", "--example", "bench_geometry", "--", DATA],
        cwd=ROOT, check=True, capture_output=True, text=True,
    )
    ours = json.loads(run.stdout.strip().splitlines()[-1])
    verts = np.fromfile(f"{DATA}/vertices.f32", dtype=np.float32).reshape(-1, 3)
    tris = np.fromfile(f"{DATA}/triangles.u32", dtype=np.uint32).reshape(-1, 3)
    queries = np.fromfile(f"{DATA}/queries.f32", dtype=np.float32).reshape(-1, 3)
    rows = []
    limber_closest = ours["bvh_build_s"] + ours["closest_s"]
    limber_knn = ours["kd_build_s"] + ours["knn8_s"]

    from scipy.spatial import cKDTree
    t_scipy, (d, _) = best_of(5, lambda: cKDTree(queries).query(queries, k=8, workers=-1))
    rows.append(("kNN k=8, 100k points (build + query)", "scipy cKDTree workers=-1", t_scipy, limber_knn))
    assert abs(float(np.mean(d.astype(np.float64) ** 2)) - ours["knn8_mean_d2"]) < 1e-6 * max(1.0, ours["knn8_mean_d2"]) + 1e-9

    try:
        import open3d as o3d
        o3d_version = o3d.__version__
    except Exception as e:  # noqa: BLE001 - report any import failure
        o3d = None
        o3d_version = f"unavailable ({e})"
    if o3d is not None:
        def o3d_closest():
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
            return scene.compute_closest_points(o3d.core.Tensor(queries))
        t_o3d, res = best_of(5, o3d_closest)
        dist = np.linalg.norm(res["points"].numpy() - queries, axis=1)
        assert abs(float(dist.mean()) - ours["closest_mean_distance"]) < 1e-4, (dist.mean(), ours["closest_mean_distance"])
        rows.append(("closest point, 100k points vs 20k triangles (build + query)", "open3d RaycastingScene.compute_closest_points", t_o3d, limber_closest))

        def o3d_knn_tensor():
            nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(queries))
            nns.knn_index()
            return nns.knn_search(o3d.core.Tensor(queries), 8)
        t_nns, _ = best_of(5, o3d_knn_tensor)
        rows.append(("kNN k=8, 100k points (build + query)", "open3d core.nns knn_search", t_nns, limber_knn))

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(queries.astype(np.float64)))

        def o3d_flann():
            tree = o3d.geometry.KDTreeFlann(pcd)
            for p in queries[:10000].astype(np.float64):
                tree.search_knn_vector_3d(p, 8)
        t_flann, _ = best_of(1, o3d_flann)
        rows.append(("kNN k=8, 100k points (build + query)", "open3d KDTreeFlann (per-point Python loop, 10k scaled x10)", t_flann * 10, limber_knn))

    rows.append(("closest point, 100k points vs 20k triangles", "brute force (Limber, 1k subset scaled, /threads)", ours["closest_brute_force_estimate_s"], limber_closest))
    rows.append(("voxelise 256^3 (dims %s), 20k-triangle 7-shell mesh" % ours["voxel_dims"], "goal 2 s", 2.0, ours["voxel_256_s"]))

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, rayon threads {ours['threads']}; open3d {o3d_version}")
    print("| task | peer | peer s | Limber s | peer / Limber |")
    print("|---|---|---|---|---|")
    for task, peer, tp, tl in rows:
        print(f"| {task} | {peer} | {tp:.4f} | {tl:.4f} | {tp / tl:.2f} |")
    print(json.dumps(ours), file=sys.stderr)


if __name__ == "__main__":
    main()
