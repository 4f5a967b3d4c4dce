"""scipy / skimage peers of `volume_smooth_bench` on the same grid.

Run the Rust example first (it writes /tmp/volume_bench_smooth.raw, the
smoothed-and-binarised grid), then: .venv/bin/python bench/volume_smooth_peer.py [N]
"""

import sys
import time

import numpy as np
from scipy import ndimage as ndi
from skimage.morphology import skeletonize

n = int(sys.argv[1]) if len(sys.argv) > 1 else 256
z, y, x = np.ogrid[0:n, 0:n, 0:n]
c, s = n / 2.0, float(n)
x, y, z = x - c, y - c, z - c
body = (x / (0.18 * s)) ** 2 + (y / (0.12 * s)) ** 2 + (z / (0.3 * s)) ** 2 < 1.0


def limb(ox, oz):
    return (np.sqrt((x - ox) ** 2 + y**2) < 0.04 * s) & (np.abs(z - oz) < 0.18 * s)


vol = body | limb(0.22 * s, -0.05 * s) | limb(-0.22 * s, -0.05 * s) | limb(0.08 * s, -0.38 * s) | limb(-0.08 * s, -0.38 * s)
best = float("inf")
for _ in range(3):
    t = time.perf_counter()
    smooth = ndi.gaussian_filter(vol.astype(np.float32), 3.0, mode="constant", truncate=4.0) > 0.5
    best = min(best, time.perf_counter() - t)
print(f"scipy gaussian_filter + threshold {n}^3: {best:.3f} s (best of 3), {smooth.sum()} inside")
rust = np.fromfile("/tmp/volume_bench_smooth.raw", np.uint8).reshape(vol.shape).astype(bool)
print(f"voxels differing from the Rust result: {(rust != smooth).sum()}")
t = time.perf_counter()
sk = skeletonize(smooth, method="lee")
print(f"skimage skeletonize(method='lee') {n}^3: {time.perf_counter() - t:.3f} s, {sk.sum()} skeleton voxels")
