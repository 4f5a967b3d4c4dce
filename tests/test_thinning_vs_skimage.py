"""Limber's raster kernels against their scikit-image / scipy peers, voxel for voxel.

* 3D: `limber_core::volume::thin_lee` must give the same voxels as
  `skimage.morphology.skeletonize(v, method='lee')` (RfM Sec. 4.1 thins with
  Lee-Kashyap-Chu 1994).
* 2D: `limber_core::image::thin_zhang` must equal skimage's default 2D
  `skeletonize`.
* Smoothing: `smooth_and_binarize` (RfM Eq. 5, binarised at 0.5) must equal
  `scipy.ndimage.gaussian_filter(v, sigma, mode='constant') > 0.5` except
  where scipy's value lies within float rounding of the threshold.

The Rust side runs through the `volume_thin` example binary (raw u8 files),
built here with cargo if needed.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage as ndi
from skimage.morphology import skeletonize

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def binary() -> Path:
    override = os.environ.get("LIMBER_VOLUME_THIN")
    if override:
        return Path(override)
    subprocess.run(
        ["cargo", "build", "--release", "-p", "limber-core", "--example", "volume_thin"],
        cwd=ROOT,
        check=True,
    )
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    path = target / "release" / "examples" / "volume_thin"
    assert path.exists(), path
    return path


def _run(binary: Path, tmp_path: Path, array: np.ndarray, *args: str) -> np.ndarray:
    src = tmp_path / "in.raw"
    dst = tmp_path / "out.raw"
    np.ascontiguousarray(array, dtype=np.uint8).tofile(src)
    dims = [str(d) for d in array.shape[::-1]]  # x fastest: (nz, ny, nx) -> nx ny nz
    subprocess.run([str(binary), *args, str(src), *dims, str(dst)], check=True)
    return np.fromfile(dst, dtype=np.uint8).reshape(array.shape)


def thin_rust(binary: Path, tmp_path: Path, vol: np.ndarray) -> np.ndarray:
    return _run(binary, tmp_path, vol).astype(bool)


def grid(shape):
    z, y, x = np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij")
    return z, y, x


def box():
    v = np.zeros((20, 26, 34), bool)
    v[3:17, 4:22, 5:29] = True
    return v


def torus():
    z, y, x = grid((16, 40, 40))
    r = np.hypot(x - 19.5, y - 19.5)
    return (r - 12.0) ** 2 + (z - 7.5) ** 2 < 4.5**2


def l_tube():
    # An L-shaped tube: two hollow square pipes joined at a corner.
    v = np.zeros((20, 44, 44), bool)
    v[4:16, 4:40, 4:16] = True
    v[4:16, 28:40, 4:40] = True
    v[7:13, 7:37, 7:13] = False
    v[7:13, 31:37, 7:37] = False
    v[7:13, 31:37, 7:13] = False
    return v


def blob_with_hole():
    z, y, x = grid((30, 34, 32))
    v = (x - 15.5) ** 2 / 13**2 + (y - 16.5) ** 2 / 15**2 + (z - 14.5) ** 2 / 12**2 < 1.0
    v &= ~((x - 15.5) ** 2 + (y - 16.5) ** 2 < 4.0**2)  # a tunnel through z
    v &= ~((x - 15.5) ** 2 + (y - 8.0) ** 2 + (z - 14.5) ** 2 < 2.5**2)  # a cavity
    return v


def random_blob(seed, shape=(36, 40, 44), sigma=2.5):
    rng = np.random.default_rng(seed)
    s = ndi.gaussian_filter(rng.random(shape), sigma)
    return s > np.median(s)


SHAPES = {
    "box": box,
    "torus": torus,
    "l_tube": l_tube,
    "blob_with_hole": blob_with_hole,
    "random_blob_0": lambda: random_blob(0),
    "random_blob_1": lambda: random_blob(1, (30, 50, 38), 2.0),
    "random_blob_2": lambda: random_blob(2, (48, 48, 48), 3.5),
    "single_slice": lambda: random_blob(3, (1, 60, 70), 3.0),
    "touches_border": lambda: np.ones((9, 12, 15), bool),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_lee_thinning_matches_skimage(binary, tmp_path, name):
    vol = SHAPES[name]()
    assert vol.any()
    expect = skeletonize(vol, method="lee").astype(bool)
    got = thin_rust(binary, tmp_path, vol)
    diff = np.argwhere(got != expect)
    assert diff.size == 0, f"{name}: {len(diff)} voxels differ, first (z, y, x) {diff[:5].tolist()}"
    assert got.sum() < vol.sum()
    if name != "touches_border":
        assert got.sum() > 0
    # skimage 0.26 re-checks candidates for simplicity only, so the last two
    # voxels of a filled grid can both go: its skeleton is empty, and ours too.


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_smooth_and_binarize_matches_scipy(binary, tmp_path, seed):
    rng = np.random.default_rng(10 + seed)
    vol = ndi.gaussian_filter(rng.random((40, 45, 50)), 1.5) > 0.52
    got = _run(binary, tmp_path, vol, "--smooth", "3").astype(bool)
    smooth = ndi.gaussian_filter(vol.astype(np.float64), 3.0, mode="constant", truncate=4.0)
    expect = smooth > 0.5
    differ = got != expect
    # Only values within float32 rounding of the threshold may differ.
    assert np.all(np.abs(smooth[differ] - 0.5) < 1e-5), f"{differ.sum()} voxels differ"
    assert expect.sum() > 0 and (~expect).sum() > 0


def _shapes_2d():
    rng = np.random.default_rng(5)
    yield "rectangle", np.pad(np.ones((11, 25), bool), 3)
    yy, xx = np.mgrid[0:40, 0:50]
    yield "ring", (np.hypot(xx - 24.5, yy - 19.5) - 13) ** 2 < 16
    yield "touches_border", np.ones((17, 23), bool)
    for i in range(4):
        s = ndi.gaussian_filter(rng.random((64, 80)), 2.0 + i)
        yield f"blob_{i}", s > np.median(s)


@pytest.mark.parametrize("name,image", list(_shapes_2d()))
def test_2d_thinning_matches_skimage_default(binary, tmp_path, name, image):
    expect = skeletonize(image)
    src = tmp_path / "in2d.raw"
    dst = tmp_path / "out2d.raw"
    image.astype(np.uint8).tofile(src)
    h, w = image.shape
    subprocess.run([str(binary), "--thin2d", str(src), str(w), str(h), str(dst)], check=True)
    got = np.fromfile(dst, dtype=np.uint8).reshape(image.shape).astype(bool)
    diff = np.argwhere(got != expect)
    assert diff.size == 0, f"{name}: {len(diff)} pixels differ, first (y, x) {diff[:5].tolist()}"
    assert got.sum() > 0
