"""Dem Bones (Le and Deng 2012, "Smooth Skinning Decomposition with Rigid
Bones"; the `py-dem-bones` wheel of EA's library) as the reconstruction peer
of the rig-from-motion quality table.

Dem Bones fits `bones` free rigid transforms per frame and sparse convex
weights straight to the vertex animation: no hierarchy, no fixed bone
lengths, no joints inside the mesh. It is the bound a skinning decomposition
reaches on a clip; a discovered rig with the same bone count is more
constrained (FK with fixed lengths), so matching it is the goal, not a given.

    fit(motion_dir, bones) -> {"rmse_percent": .., "mae_percent": .., "seconds": ..}

`motion_dir` is what `cargo run --example motion_dump` writes. The errors
use the same definition as the Rust metrics (`reconstruction_scores`): RMSE
and MAE of vertex distances over all frames, in % of the rest bounding-box
diagonal, from our own LBS of Dem Bones' weights and transforms (not its
`rmse()`), so both columns measure the same thing.
"""
import time
from pathlib import Path

import numpy as np

# Library defaults (DemBones.h) except `nnz`: 4 influences, like the rig.
SETTINGS = {"nIters": 30, "nInitIters": 10, "nTransIters": 5, "nWeightsIters": 3, "nnz": 4, "weightsSmooth": 1e-4}


def load(motion_dir):
    d = Path(motion_dir)
    return (np.load(d / "rest.npy").astype(np.float64), np.load(d / "frames.npy").astype(np.float64),
            np.load(d / "triangles.npy"))


def reconstruction(rest, weights, transforms):
    """LBS of the rest shape: weights [B, V], transforms [4F, 4B] (Dem Bones' `m`)."""
    frames = transforms.shape[0] // 4
    bones = weights.shape[0]
    hom = np.concatenate([rest, np.ones((rest.shape[0], 1))], axis=1)
    out = np.zeros((frames, rest.shape[0], 3))
    for f in range(frames):
        for j in range(bones):
            w = weights[j]
            if not w.any():
                continue
            t = transforms[4 * f:4 * f + 3, 4 * j:4 * j + 4]
            out[f] += w[:, None] * (hom @ t.T)
    return out


def scores(rest, fitted, target):
    err = np.linalg.norm(fitted - target, axis=2)
    diag = float(np.linalg.norm(rest.max(0) - rest.min(0)))
    return 100.0 * float(np.sqrt((err ** 2).mean())) / diag, 100.0 * float(err.mean()) / diag


def fit(motion_dir, bones):
    from py_dem_bones import _py_dem_bones as native

    rest, frames, triangles = load(motion_dir)
    n_frames, n_vertices, _ = frames.shape
    db = native.DemBones()
    db.nB = int(bones)
    for key, value in SETTINGS.items():
        setattr(db, key, value)
    db.nV, db.nF, db.nS = n_vertices, n_frames, 1
    db.fStart = np.array([0, n_frames], dtype=np.int32)
    db.subjectID = np.zeros(n_frames, dtype=np.int32)
    db.set_rest_pose(np.ascontiguousarray(rest.T))
    db.set_animated_poses(np.ascontiguousarray(frames.transpose(0, 2, 1).reshape(3 * n_frames, n_vertices)))
    db.fv = [[int(i) for i in t] for t in triangles]
    t0 = time.perf_counter()
    db.init()
    db.compute()
    seconds = time.perf_counter() - t0
    fitted = reconstruction(rest, np.asarray(db.get_weights()), np.asarray(db.m))
    rmse, mae = scores(rest, fitted, frames)
    return {"rmse_percent": rmse, "mae_percent": mae, "seconds": seconds, "bones": int(db.nB)}
