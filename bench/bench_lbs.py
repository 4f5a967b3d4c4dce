"""LBS forward + backward: limber-core (Rust) against a vectorised numpy peer,
timed in the same run (issue 3, bench/RESULTS.md "Skinning").

The numpy peer is the standard vectorised formulation (as in SMPL/smplx's
`lbs`): dense weights W (N x J), blended per-vertex matrices A = W @ M via
BLAS, the root transform factored out (SFG Eq. 8), and the matching
backward (dM = W^T dA, dW = dA M^T, gathered at the sparse indices).

    .venv/bin/python bench/bench_lbs.py [--vertices 20000 --bones 60 --frames 32 --reps 10]
"""

import argparse
import json
import platform
import statistics
import subprocess
import time

import numpy as np


def numpy_forward_backward(rest, W, idx, M, T0, g):
    F, J = M.shape[:2]
    N = rest.shape[0]
    m_flat = M.reshape(F, J, 12).transpose(1, 0, 2).reshape(J, F * 12)
    A = (W @ m_flat).reshape(N, F, 3, 4)
    u = np.einsum("nfab,nb->nfa", A[..., :3], rest) + A[..., 3]
    R0, t0 = T0[..., :3], T0[..., 3]
    out = np.einsum("fab,nfb->fna", R0, u) + t0[:, None, :]
    # Backward from g = dL/d out (F, N, 3).
    d_R0 = np.einsum("fna,nfb->fab", g, u)
    d_t0 = g.sum(axis=1)
    du = np.einsum("fab,fna->nfb", R0, g)
    dA = np.empty((N, F, 3, 4), dtype=rest.dtype)
    dA[..., :3] = du[..., :, None] * rest[:, None, None, :]
    dA[..., 3] = du
    dA_flat = dA.reshape(N, F * 12)
    dM = (W.T @ dA_flat).reshape(J, F, 3, 4).transpose(1, 0, 2, 3)
    dW = np.take_along_axis(dA_flat @ m_flat.T, idx, axis=1)
    d_rest = np.einsum("nfab,nfa->nb", A[..., :3], du)
    return out, (dM, np.concatenate([d_R0, d_t0[..., None]], axis=-1), dW, d_rest)


def self_check(rng):
    """The peer's backward against central differences on a tiny case."""
    N, J, F, K = 5, 3, 2, 2
    rest = rng.uniform(-1, 1, (N, 3))
    idx = np.stack([rng.choice(J, K, replace=False) for _ in range(N)])
    w = rng.uniform(0.1, 1, (N, K))
    w /= w.sum(1, keepdims=True)
    W = np.zeros((N, J))
    np.put_along_axis(W, idx, w, axis=1)
    M = rng.uniform(-1, 1, (F, J, 3, 4))
    T0 = rng.uniform(-1, 1, (F, 3, 4))
    g = rng.uniform(-1, 1, (F, N, 3))
    _, (dM, _, _, d_rest) = numpy_forward_backward(rest, W, idx, M, T0, g)
    h = 1e-6
    for (arr, grad) in ((M, dM), (rest, d_rest)):
        flat = arr.reshape(-1)
        for i in range(0, flat.size, max(1, flat.size // 7)):
            old = flat[i]
            flat[i] = old + h
            fp = (numpy_forward_backward(rest, W, idx, M, T0, g)[0] * g).sum()
            flat[i] = old - h
            fm = (numpy_forward_backward(rest, W, idx, M, T0, g)[0] * g).sum()
            flat[i] = old
            assert abs((fp - fm) / (2 * h) - grad.reshape(-1)[i]) < 1e-6


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vertices", type=int, default=20000)
    ap.add_argument("--bones", type=int, default=60)
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--reps", type=int, default=10)
    a = ap.parse_args()
    N, J, F, K = a.vertices, a.bones, a.frames, 4
    rng = np.random.default_rng(0)
    self_check(rng)

    cmd = ["cargo", "run", "--release", "-q", "-p", "limber-core", "--example", "bench_lbs", "--",
           str(N), str(J), str(F), str(a.reps)]
    rust = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])

    f32 = np.float32
    rest = rng.uniform(-1, 1, (N, 3)).astype(f32)
    idx = rng.integers(0, J, (N, K))
    w = rng.uniform(0.05, 1, (N, K)).astype(f32)
    w /= w.sum(1, keepdims=True)
    W = np.zeros((N, J), dtype=f32)
    np.add.at(W, (np.arange(N)[:, None], idx), w)
    M = rng.uniform(-1, 1, (F, J, 3, 4)).astype(f32)
    T0 = rng.uniform(-1, 1, (F, 3, 4)).astype(f32)
    g = rng.uniform(-1, 1, (F, N, 3)).astype(f32)
    times = []
    for _ in range(a.reps + 1):
        t = time.perf_counter()
        numpy_forward_backward(rest, W, idx, M, T0, g)
        times.append(time.perf_counter() - t)
    numpy_s = statistics.median(times[1:])

    rust_s = rust["total_s"]
    print(json.dumps({
        "machine": f"{platform.processor() or platform.machine()}, {rust['threads']} rayon threads",
        "size": f"{N} vertices x {J} bones x {F} frames, {K} influences, f32",
        "rust_forward_ms": round(rust["forward_s"] * 1e3, 2),
        "rust_backward_ms": round(rust["backward_s"] * 1e3, 2),
        "rust_total_ms": round(rust_s * 1e3, 2),
        "numpy_total_ms": round(numpy_s * 1e3, 2),
        "speedup": round(numpy_s / rust_s, 2),
        "numpy": np.__version__,
    }, indent=1))


if __name__ == "__main__":
    main()
