"""Type stubs of `limber_core`, the native core of the Limber extension.

Arrays are numpy, C-contiguous, of the dtype named (never cast silently);
matrices are 4x4 rows first; quaternions (w, x, y, z); Blender space.
"""

from os import PathLike
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

class LimberError(Exception): ...
class InputError(LimberError, ValueError): ...
class FormatError(LimberError, ValueError): ...
class IoError(LimberError, OSError): ...
class Cancelled(LimberError): ...
class NumericalError(LimberError, ArithmeticError): ...
class ProviderError(LimberError): ...

class Job:
    """Progress, warnings and cancellation of one long call; thread-safe."""

    def __init__(self) -> None: ...
    def cancel(self) -> None: ...
    @property
    def cancelled(self) -> bool: ...
    def progress(self) -> tuple[str, float]: ...
    def warnings(self) -> list[str]: ...

def rig_from_motion(
    *,
    positions: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.uint32] | npt.NDArray[np.int32],
    frames: npt.NDArray[np.float32] | None = None,
    fps: float = 24.0,
    name: str = "motion",
    grounded: bool = True,
    config: str | Mapping[str, Any] | None = None,
    job: Job | None = None,
    video: npt.NDArray[np.float32] | None = None,
    camera: str | Mapping[str, Any] | None = None,
    world_from_mesh: npt.NDArray[np.float32] | None = None,
    video_grey: npt.NDArray[np.float32] | None = None,
    score: Callable[
        [npt.NDArray[np.float32], str, str, float, float], npt.NDArray[np.float32]
    ] | None = None,
    prompts: Sequence[str] | None = None,
    score_name: str = "python-score",
    up: npt.NDArray[np.float32] | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Discovers a rig (armature, skin weights, one action per motion) from
    motion: an animation `frames` f32[F,V,3] (F >= 2); a video's masks
    `video` f32[F,H,W] in [0, 1] seen by `camera` (camera.json, Blender
    world; `world_from_mesh` f32[4,4] places the mesh; `video_grey`
    f32[F,H,W] adds the normal-grey shading term); and/or a video-diffusion
    `score(frames f32[F,H,W,3], prompt, negative_prompt, t, guidance_scale)
    -> f32[F,H,W,3]` (d loss / d frames) with one motion per prompt in
    `prompts`. Returns (payload for scene_write.write_character, report);
    the report's `sources` names each motion's source. Releases the GIL
    (taken back only inside `score` calls; its exceptions and malformed
    answers raise ProviderError)."""

def rig_from_motion_defaults() -> dict[str, Any]: ...
def read_gltf(path: str | PathLike[str]) -> dict[str, Any]: ...
def write_gltf(path: str | PathLike[str], scene: Mapping[str, Any]) -> None: ...
def _roundtrip_fixture(
    *,
    positions: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.uint32] | npt.NDArray[np.int32],
    world_from_object: npt.NDArray[np.float32] | None = None,
    armature: Mapping[str, Any] | None = None,
    skin: Mapping[str, Any] | None = None,
    actions: Sequence[Mapping[str, Any]] | None = None,
    shape_keys: Mapping[str, Any] | None = None,
    vertex_animation: Mapping[str, Any] | None = None,
    config: str | Mapping[str, Any] | None = None,
    job: Job | None = None,
    gltf_path: str | PathLike[str] | None = None,
    name: str = "character",
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Test fixture of the read/write path, no part of the API: rebuilds a
    character in the core; returns (payload for scene_write.write_character,
    report). Releases the GIL."""

def _roundtrip_fixture_defaults() -> dict[str, Any]: ...
def _panic_for_test(*, message: str = "self-test") -> None: ...
