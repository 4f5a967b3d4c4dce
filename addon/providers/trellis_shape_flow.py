"""TRELLIS's sparse-structure flow as SFG's shape-flow provider.

``TrellisShapeFlow(checkpoint, dinov2_repo, dinov2_weights, rest_positions)``
is an object with the shape-flow contract of
``limber_core.animate_from_video(shape_flow=...)`` (DESIGN.md section 5; the
core's ``ShapeFlowProvider``)::

    dim                      # the latent's length: C * R^3 (8 * 16^3)
    encode_cond(image)       # image float32[H, W, 4] linear RGB, straight alpha
    velocity(x, t, cond)     # dx/dt, t = 1 noise, t = 0 shape; float32[dim]
    decode(x)                # (positions float32[N, 3], triangles uint32[T, 3])

The shape representation is TRELLIS's first stage (Xiang et al. 2024,
"Structured 3D Latents"): the sparse-structure latent, a dense C x R^3 grid
(8 x 16^3 for TRELLIS-image-large) that the sparse-structure decoder turns
into a 64^3 occupancy grid. SFG (paper 000, Sec. 4.1) runs its shape flow
on such a rectified-flow generator conditioned on each video frame; the core
does Eq. 2-7 (shared noise, synchronised paths, velocity differences, the
advection-diffusion field), this adapter answers the network's part:

- ``encode_cond``: the frame as an sRGB RGBA image, TRELLIS's own
  ``preprocess_image`` (crop to the alpha's box, 518 x 518, premultiplied)
  and ``get_cond`` (DINOv2 patch features; the negative condition is zeros);
- ``velocity``: the sparse-structure flow transformer at ``1000 t`` with
  classifier-free guidance as TRELLIS's sampler applies it (its
  ``cfg_strength`` inside ``cfg_interval``, the plain prediction outside),
  ``(1 + s) v(cond) - s v(neg)``. TRELLIS's sampler steps ``x_prev = x_t -
  (t - t_prev) v``, so its ``v`` is ``dx/dt`` in the same convention as
  the core (t = 1 noise): no conversion;
- ``decode``: the decoder's occupancy (logit > 0) meshed as the boundary
  faces of the occupied voxels (`occupancy_mesh`), placed in the mesh's
  object space by ``object_from_trellis``.

Placement: TRELLIS generates in a unit cube centred at the origin, Z up (its
GLB export turns Z up into glTF's Y up). The default ``object_from_trellis``
scales that cube to the rest mesh's largest bounding-box side and centres it
on the box; it keeps TRELLIS's axes. TRELLIS faces its generation toward
the input view, which is not always the mesh's -Y: pass your own
``object_from_trellis`` (float64[4, 4]) when the guidance comes out turned.
SFG compares the guidance in root space (the mesh's object space without
the frame's root motion), as generated shapes carry no global pose.

Local weights only; nothing is ever downloaded:

- ``checkpoint``: a local TRELLIS image-to-3D folder (``pipeline.json``,
  ``ckpts/``, e.g. a copy of ``microsoft/TRELLIS-image-large``); loaded with
  the Hugging Face hub offline;
- TRELLIS loads its DINOv2 image encoder with ``torch.hub.load(...,
  pretrained=True)``, which fetches code and weights from the internet. The
  adapter replaces that step: ``dinov2_repo`` is a local clone of
  ``facebookresearch/dinov2`` (its ``hubconf.py``), loaded with
  ``source="local"`` and ``pretrained=False``, and ``dinov2_weights`` the
  matching ``.pth`` file (``dinov2_vitl14_reg4_pretrain.pth`` for
  TRELLIS-image-large), loaded with ``torch.load``.

Honest status: this adapter has not been run in Limber's development
environment (it has neither torch, TRELLIS nor the weights); it is written
against TRELLIS's public code (``TrellisImageTo3DPipeline``,
``FlowEulerGuidanceIntervalSampler``). The tests check its clear failures
(missing folders or files, torch or TRELLIS not installed) and the pure
numpy parts (`occupancy_mesh`, `default_object_from_trellis`). torch and
TRELLIS are imported lazily, inside the constructor, so the extension
loads without them.
"""

import os

import numpy as np

_INSTALL_HINT = (
    "the TRELLIS shape-flow adapter needs PyTorch and TRELLIS (github.com/microsoft/TRELLIS, "
    "its `trellis` package and dependencies) in Blender's Python; {missing} is not installed. "
    "Without them, give per-frame guidance meshes (Guidance Folder) or none."
)


def _require(module):
    """Imports ``module`` or raises a clear error naming what to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise RuntimeError(_INSTALL_HINT.format(missing=module)) from error


def check_paths(checkpoint, dinov2_repo, dinov2_weights):
    """Validates the local folders and files before anything heavy is
    imported. Returns their absolute paths or raises ValueError naming the
    problem."""
    if not checkpoint:
        raise ValueError(
            "no TRELLIS checkpoint folder given; choose the local folder of TRELLIS-image-large "
            "(pipeline.json, ckpts/); it is never downloaded"
        )
    path = os.path.abspath(os.path.expanduser(checkpoint))
    if not os.path.isdir(path):
        raise ValueError(f"TRELLIS checkpoint folder '{path}' does not exist")
    if not os.path.isfile(os.path.join(path, "pipeline.json")):
        raise ValueError(f"'{path}' is not a TRELLIS checkpoint: it has no pipeline.json")
    if not os.path.isdir(os.path.join(path, "ckpts")):
        raise ValueError(f"TRELLIS checkpoint '{path}' has no ckpts/ folder")
    repo = os.path.abspath(os.path.expanduser(dinov2_repo or ""))
    if not dinov2_repo or not os.path.isfile(os.path.join(repo, "hubconf.py")):
        raise ValueError(
            f"'{repo}' is not a local clone of facebookresearch/dinov2 (no hubconf.py); TRELLIS's "
            "image encoder is loaded from it instead of from the internet"
        )
    weights = os.path.abspath(os.path.expanduser(dinov2_weights or ""))
    if not dinov2_weights or not os.path.isfile(weights):
        raise ValueError(
            f"DINOv2 weights file '{weights}' does not exist (for TRELLIS-image-large: "
            "dinov2_vitl14_reg4_pretrain.pth)"
        )
    return path, repo, weights


def default_object_from_trellis(rest_positions):
    """float64[4, 4]: TRELLIS's unit cube (centred, Z up) scaled to the
    largest side of `rest_positions`' bounding box and centred on it."""
    p = np.asarray(rest_positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"rest_positions must be float[V, 3] with V >= 1, got shape {p.shape}")
    lo, hi = p.min(axis=0), p.max(axis=0)
    side = float((hi - lo).max())
    if not side > 0.0:
        raise ValueError("the rest mesh has no extent; it cannot place TRELLIS's shapes")
    m = np.eye(4)
    m[:3, :3] *= side
    m[:3, 3] = (lo + hi) / 2.0
    return m


def occupancy_mesh(occupied, object_from_grid):
    """The boundary of a voxel occupancy grid as a closed triangle mesh.

    `occupied` bool[R, R, R] (index order x, y, z); voxel (i, j, k) spans
    [i, i + 1] x [j, j + 1] x [k, k + 1] / R - 0.5 in grid coordinates (the
    unit cube centred at the origin), carried into place by
    `object_from_grid` float[4, 4]. Every face between an occupied voxel
    and an empty one (or the grid's outside) becomes two triangles wound
    outward; corners are shared, so the mesh is watertight. Returns
    (positions float32[N, 3], triangles uint32[T, 3]); raises ValueError
    for an empty grid.
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 3 or len(set(occ.shape)) != 1:
        raise ValueError(f"occupied must be a cubic bool grid, got shape {occ.shape}")
    if not occ.any():
        raise ValueError("the shape's occupancy grid is empty: nothing to mesh")
    r = occ.shape[0]
    padded = np.pad(occ, 1)
    quads = []
    # For each axis and side: the occupied voxels whose neighbour is empty,
    # and the face's four corners (counter-clockwise seen from outside).
    for axis in range(3):
        for side in (-1, 1):
            shift = [0, 0, 0]
            shift[axis] = side
            neighbour = padded[
                1 + shift[0]:r + 1 + shift[0], 1 + shift[1]:r + 1 + shift[1], 1 + shift[2]:r + 1 + shift[2]
            ]
            cells = np.argwhere(occ & ~neighbour)
            if len(cells) == 0:
                continue
            u, v = [a for a in range(3) if a != axis]
            base = cells.copy()
            if side > 0:
                base[:, axis] += 1
            corners = []
            for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                c = base.copy()
                c[:, u] += du
                c[:, v] += dv
                corners.append(c)
            # (u, v, axis) is right-handed for axis 0 (y, z) and 2 (x, y),
            # left-handed for axis 1 (x, z): flip so normals point outward.
            outward = side if axis != 1 else -side
            if outward < 0:
                corners = corners[::-1]
            quads.append(np.stack(corners, axis=1))
    quads = np.concatenate(quads)  # [Q, 4, 3] integer corners
    flat = quads.reshape(-1, 3)
    keys = (flat[:, 0] * (r + 1) + flat[:, 1]) * (r + 1) + flat[:, 2]
    unique, inverse = np.unique(keys, return_inverse=True)
    corners = np.stack([unique // ((r + 1) ** 2), (unique // (r + 1)) % (r + 1), unique % (r + 1)], axis=1)
    grid = corners / r - 0.5
    m = np.asarray(object_from_grid, dtype=np.float64)
    positions = grid @ m[:3, :3].T + m[:3, 3]
    index = inverse.reshape(-1, 4)
    triangles = np.concatenate([index[:, [0, 1, 2]], index[:, [0, 2, 3]]])
    return positions.astype(np.float32), triangles.astype(np.uint32)


def _srgb_bytes(linear):
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)
    return np.clip(np.round(encoded * 255.0), 0, 255).astype(np.uint8)


class TrellisShapeFlow:
    """TRELLIS's sparse-structure flow from local weights (see the module
    docstring). ``device`` defaults to CUDA when available, else CPU;
    ``object_from_trellis`` defaults to `default_object_from_trellis`."""

    name = "trellis"

    def __init__(self, checkpoint, dinov2_repo, dinov2_weights, rest_positions, device=None,
                 object_from_trellis=None):
        path, repo, weights = check_paths(checkpoint, dinov2_repo, dinov2_weights)
        self.object_from_trellis = (
            default_object_from_trellis(rest_positions)
            if object_from_trellis is None else np.asarray(object_from_trellis, dtype=np.float64)
        )
        if self.object_from_trellis.shape != (4, 4) or not np.isfinite(self.object_from_trellis).all():
            raise ValueError("object_from_trellis must be a finite 4x4 matrix")
        torch = _require("torch")
        pipelines = _require("trellis.pipelines")
        # Never reach a model hub: TRELLIS reads a local folder as such.
        os.environ["HF_HUB_OFFLINE"] = "1"
        os.environ["TRANSFORMERS_OFFLINE"] = "1"
        pipeline_class = pipelines.TrellisImageTo3DPipeline

        def local_dinov2(pipeline, model_name):
            model = torch.hub.load(repo, model_name, source="local", pretrained=False)
            model.load_state_dict(torch.load(weights, map_location="cpu"))
            model.eval()
            pipeline.models["image_cond_model"] = model
            transforms = _require("torchvision.transforms")
            pipeline.image_cond_model_transform = transforms.Compose([
                transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225]),
            ])

        original = pipeline_class._init_image_cond_model
        pipeline_class._init_image_cond_model = local_dinov2
        try:
            pipeline = pipeline_class.from_pretrained(path)
        finally:
            pipeline_class._init_image_cond_model = original
        self._torch = torch
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        pipeline.to(torch.device(self.device))
        self.pipeline = pipeline
        self.flow = pipeline.models["sparse_structure_flow_model"]
        self.decoder = pipeline.models["sparse_structure_decoder"]
        self.resolution = int(self.flow.resolution)
        self.channels = int(self.flow.in_channels)
        self.dim = self.channels * self.resolution ** 3
        params = pipeline.sparse_structure_sampler_params
        self.cfg_strength = float(params.get("cfg_strength", 0.0))
        self.cfg_interval = tuple(params.get("cfg_interval", (0.0, 1.0)))

    def encode_cond(self, image):
        """TRELLIS's conditioning of one frame (float32[H, W, 4] linear RGB,
        straight alpha): its preprocess_image and get_cond."""
        from PIL import Image

        rgba = np.asarray(image, dtype=np.float32)
        if rgba.ndim != 3 or rgba.shape[2] != 4:
            raise ValueError(f"image must be float32[H, W, 4], got shape {rgba.shape}")
        pixels = np.concatenate(
            [_srgb_bytes(rgba[..., :3]), np.clip(np.round(rgba[..., 3:] * 255), 0, 255).astype(np.uint8)],
            axis=2,
        )
        prepared = self.pipeline.preprocess_image(Image.fromarray(pixels, "RGBA"))
        return self.pipeline.get_cond([prepared])

    def _latent(self, x):
        torch = self._torch
        x = np.asarray(x, dtype=np.float32)
        if x.shape != (self.dim,):
            raise ValueError(f"latent must be float32[{self.dim}], got shape {x.shape}")
        r = self.resolution
        return torch.from_numpy(x).to(self.device).reshape(1, self.channels, r, r, r)

    def velocity(self, x, t, cond):
        """dx/dt of the flow transformer at time t (1 noise), with TRELLIS's
        classifier-free guidance inside its interval."""
        torch = self._torch
        x_t = self._latent(x)
        steps = torch.tensor([1000.0 * float(t)], device=self.device, dtype=torch.float32)
        with torch.no_grad():
            v = self.flow(x_t, steps, cond["cond"])
            lo, hi = self.cfg_interval
            if self.cfg_strength > 0.0 and lo <= float(t) <= hi:
                v_neg = self.flow(x_t, steps, cond["neg_cond"])
                v = (1.0 + self.cfg_strength) * v - self.cfg_strength * v_neg
        out = v.float().reshape(-1).cpu().numpy()
        if not np.isfinite(out).all():
            raise FloatingPointError("the TRELLIS flow produced a non-finite velocity")
        return out.astype(np.float32)

    def decode(self, x):
        """The occupied voxels of the decoded structure as a mesh in the
        mesh's object space (`occupancy_mesh`, `object_from_trellis`)."""
        torch = self._torch
        with torch.no_grad():
            logits = self.decoder(self._latent(x))
        occupied = (logits[0, 0] > 0).cpu().numpy()
        return occupancy_mesh(occupied, self.object_from_trellis)
