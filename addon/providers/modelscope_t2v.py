"""ModelScope text-to-video as RfM's video-diffusion score provider.

``ModelScopeScore(checkpoint)`` is a callable with the score contract of
``limber_core.rig_from_motion(score=...)`` (and of the core's
``ScoreProvider``)::

    score(frames, prompt, negative_prompt, t, guidance_scale) -> d_frames

``frames`` is float32[F, H, W, 3] in [0, 1] (the core's normal-grey renders,
RfM supplement A); the answer is d loss / d frames of the same shape. Per call
it follows RfM Sec. 3.1 and supplement B.1 / G:

1. frames are mapped to [-1, 1] and encoded frame by frame with the frozen
   VAE (latents times the VAE's scaling factor), keeping the autograd graph;
2. the latent clip ``z`` is noised at the discrete timestep nearest
   ``t * num_train_timesteps``: ``z_t = sqrt(a_t) z + sqrt(1 - a_t) eps``
   with ``eps`` from a seeded generator;
3. the frozen 3D UNet predicts ``eps_hat`` for the negative prompt and the
   prompt in one batch; classifier-free guidance gives
   ``eps_cfg = eps_neg + s (eps_pos - eps_neg)`` (G: ``s = 100``; the negative
   prompt stands where the empty prompt stands in plain CFG);
4. Eq. S2 reconstructs ``z_hat = (z_t - sqrt(1 - a_t) eps_cfg) / sqrt(a_t)``
   and Eq. 1 gives ``dL/dz = w(t) (z - z_hat)``. Since
   ``z - z_hat = sqrt((1 - a_t) / a_t) (eps_cfg - eps)``, the weight
   ``w(t) = sqrt(a_t (1 - a_t))`` is used, which makes the gradient
   DreamFusion's ``(1 - a_t) (eps_cfg - eps)`` (the paper leaves ``w`` to
   its supplement; this is the common choice);
5. that latent gradient is pulled back to the frames by the encoder's
   vector-Jacobian product (``torch.autograd.grad``), times 2 for the
   [0, 1] -> [-1, 1] map.

Weights are loaded only from the local folder the user gives, with
``local_files_only=True``; nothing is ever downloaded. The folder is the
diffusers layout of ModelScope T2V (``TextToVideoSDPipeline``:
``model_index.json``, ``unet/``, ``vae/``, ``text_encoder/``, ``tokenizer/``,
``scheduler/``), e.g. a local copy of ``damo-vilab/text-to-video-ms-1.7b``.
The original ModelScope layout (``configuration.json`` with
``text2video_pytorch_model.pth``, ``VQGAN_autoencoder.pth``,
``open_clip_pytorch_model.bin``) is recognised and refused with a message
saying how to convert it (diffusers ships a conversion script), since its
loaders live in the ``modelscope`` package whose model classes would download
missing parts.

Honest status: this adapter has not been run in Limber's development
environment (it has neither torch nor the weights); it is written against
diffusers' documented API (``TextToVideoSDPipeline``, ``AutoencoderKL``,
``UNet3DConditionModel``, ``DDPMScheduler``-style ``alphas_cumprod``). The
tests check only that it fails with a clear message when torch or diffusers
are missing and when the checkpoint folder is wrong. torch and diffusers are
imported lazily, inside the constructor, so the extension loads without them.
"""

import os

_INSTALL_HINT = (
    "the ModelScope text-to-video adapter needs PyTorch, diffusers and transformers in "
    "Blender's Python (for example: <blender python> -m pip install torch diffusers "
    "transformers); {missing} is not installed. Without them, rig from an example "
    "animation or a video instead."
)


def _require(module):
    """Imports ``module`` or raises a clear error naming what to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise RuntimeError(_INSTALL_HINT.format(missing=module)) from error


def check_checkpoint(checkpoint):
    """Validates a local checkpoint folder before anything heavy is imported.
    Returns its absolute path or raises ValueError naming the problem."""
    if not checkpoint:
        raise ValueError(
            "no ModelScope checkpoint folder given; choose the local folder of a "
            "text-to-video checkpoint in diffusers layout (it is never downloaded)"
        )
    path = os.path.abspath(os.path.expanduser(checkpoint))
    if not os.path.isdir(path):
        raise ValueError(f"ModelScope checkpoint folder '{path}' does not exist")
    if os.path.isfile(os.path.join(path, "model_index.json")):
        missing = [d for d in ("unet", "vae", "text_encoder", "tokenizer", "scheduler")
                   if not os.path.isdir(os.path.join(path, d))]
        if missing:
            raise ValueError(
                f"ModelScope checkpoint '{path}' lacks {', '.join(missing)}/; a diffusers "
                "TextToVideoSDPipeline folder has unet/, vae/, text_encoder/, tokenizer/ and scheduler/"
            )
        return path
    if os.path.isfile(os.path.join(path, "configuration.json")):
        raise ValueError(
            f"'{path}' is in the original ModelScope layout; convert it to the diffusers layout "
            "first (diffusers' scripts/convert_ms_text_to_video_to_diffusers.py) and give that folder"
        )
    raise ValueError(
        f"'{path}' is not a ModelScope text-to-video checkpoint: it has no model_index.json"
    )


class ModelScopeScore:
    """The SDS score of a local ModelScope T2V checkpoint (see the module
    docstring). ``device`` defaults to CUDA when available, else CPU;
    ``seed`` seeds the noise of every call (call k uses seed + k)."""

    def __init__(self, checkpoint, device=None, seed=0):
        path = check_checkpoint(checkpoint)
        torch = _require("torch")
        diffusers = _require("diffusers")
        _require("transformers")
        self._torch = torch
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.dtype = torch.float16 if self.device.startswith("cuda") else torch.float32
        pipe = diffusers.TextToVideoSDPipeline.from_pretrained(
            path, torch_dtype=self.dtype, local_files_only=True
        )
        self.vae = pipe.vae.to(self.device).eval().requires_grad_(False)
        self.unet = pipe.unet.to(self.device).eval().requires_grad_(False)
        self.text_encoder = pipe.text_encoder.to(self.device).eval().requires_grad_(False)
        self.tokenizer = pipe.tokenizer
        self.alphas_cumprod = pipe.scheduler.alphas_cumprod.to(self.device, torch.float32)
        self.train_steps = int(pipe.scheduler.config.num_train_timesteps)
        self.scaling = float(self.vae.config.scaling_factor)
        self._embeddings = {}
        self._seed = int(seed)
        self._calls = 0

    def _embed(self, text):
        if text not in self._embeddings:
            torch = self._torch
            tokens = self.tokenizer(
                [text], padding="max_length", max_length=self.tokenizer.model_max_length,
                truncation=True, return_tensors="pt",
            )
            with torch.no_grad():
                self._embeddings[text] = self.text_encoder(tokens.input_ids.to(self.device))[0]
        return self._embeddings[text]

    def __call__(self, frames, prompt, negative_prompt, t, guidance_scale):
        import numpy as np

        torch = self._torch
        frames = np.asarray(frames, dtype=np.float32)
        if frames.ndim != 4 or frames.shape[3] != 3:
            raise ValueError(f"frames must be float32[F, H, W, 3], got shape {frames.shape}")
        if not 0.0 < float(t) < 1.0:
            raise ValueError(f"t must lie in (0, 1), got {t}")
        f, h, w, _ = frames.shape
        generator = torch.Generator(device=self.device).manual_seed(self._seed + self._calls)
        self._calls += 1
        x = torch.from_numpy(frames).to(self.device).permute(0, 3, 1, 2)  # [F, 3, H, W]
        x = x.to(self.dtype).requires_grad_(True)
        # Encode with the graph kept: the answer is this encoder's VJP.
        posterior = self.vae.encode(x * 2.0 - 1.0).latent_dist
        z = posterior.mean * self.scaling  # [F, C, h, w]
        z = z.permute(1, 0, 2, 3).unsqueeze(0)  # [1, C, F, h, w] for the 3D UNet
        step = int(round(float(t) * self.train_steps))
        step = min(max(step, 1), self.train_steps - 1)
        a = self.alphas_cumprod[step]
        with torch.no_grad():
            eps = torch.randn(z.shape, generator=generator, device=self.device, dtype=torch.float32)
            z_t = (a.sqrt() * z.float() + (1 - a).sqrt() * eps).to(self.dtype)
            cond = torch.cat([self._embed(negative_prompt), self._embed(prompt)])
            timesteps = torch.full((2,), step, device=self.device, dtype=torch.long)
            eps_neg, eps_pos = self.unet(
                torch.cat([z_t, z_t]), timesteps, encoder_hidden_states=cond
            ).sample.float().chunk(2)
            eps_cfg = eps_neg + float(guidance_scale) * (eps_pos - eps_neg)
            # Eq. S2, then Eq. 1 with w(t) = sqrt(a (1 - a)).
            z_hat = (z_t.float() - (1 - a).sqrt() * eps_cfg) / a.sqrt()
            grad_z = (a * (1 - a)).sqrt() * (z.float() - z_hat)
        (grad_x,) = torch.autograd.grad(z, x, grad_outputs=grad_z.to(z.dtype))
        d_frames = grad_x.float().permute(0, 2, 3, 1).contiguous().cpu().numpy()
        if not np.isfinite(d_frames).all():
            raise FloatingPointError("the ModelScope score produced a non-finite gradient")
        return d_frames.astype(np.float32).reshape(f, h, w, 3)
