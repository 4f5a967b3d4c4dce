"""Type stubs of `limber_core`, the native core of the Limber extension.

Conventions of every pipeline entry: keyword-only arguments; bulk data as
numpy arrays, C-contiguous, of the dtype named (never cast silently: a wrong
dtype or a strided view raises `InputError` naming the argument); matrices
4x4 rows first (`numpy.array(blender_matrix)`); quaternions (w, x, y, z);
Blender space (Z up). Shapes are given in the docstrings with the letters
they define (V vertices, T triangles, B bones, F frames, ...). Results are
numpy arrays that own memory allocated in Rust, plus plain dicts (the
`TypedDict`s below describe them; reports are JSON-safe).

Adding a binding function (`#[pyfunction]` in `rustlib/python/src`): add
its stub here, keyword-only and with its shapes in the docstring, and a
`TypedDict` for any dict it returns. `make stubtest` (part of `make test`)
fails while a function, argument or default differs from the module, and
tests/test_stub.py checks real results against the `TypedDict`s.
"""

from os import PathLike
from typing import Any, Callable, Literal, Mapping, NotRequired, Protocol, Self, Sequence, TypedDict, final

import numpy as np
import numpy.typing as npt

# What the module exports (the runtime's `__all__`; stubtest compares them).
__all__ = [
    "__version__",
    "LimberError",
    "InputError",
    "FormatError",
    "IoError",
    "Cancelled",
    "NumericalError",
    "ProviderError",
    "Job",
    "animate_from_video",
    "animate_from_video_defaults",
    "transfer_motion",
    "transfer_motion_defaults",
    "rig_from_motion",
    "rig_from_motion_defaults",
    "model_sheet",
    "model_sheet_defaults",
    "read_gltf",
    "write_gltf",
    "_roundtrip_fixture",
    "_roundtrip_fixture_defaults",
    "_panic_for_test",
]

__version__: str

# Type-checking names below (aliases and TypedDicts) do not exist at run
# time; each is listed in stubtest-allowlist.txt beside this file.

F32Array = npt.NDArray[np.float32]
U32Array = npt.NDArray[np.uint32]
I32Array = npt.NDArray[np.int32]
BoolArray = npt.NDArray[np.bool_]
IndexArray = npt.NDArray[np.uint32] | npt.NDArray[np.int32]
MaskArray = npt.NDArray[np.uint8] | npt.NDArray[np.bool_]
Config = str | Mapping[str, Any]
"""A pipeline's settings: a JSON object's text or a dict, checked against
the pipeline's `Config` (unknown keys raise `InputError`); the
`*_defaults()` functions return every key with its default."""

# ------------------------------------------------------------------ errors

class LimberError(Exception):
    """Base class of every error raised by limber_core."""

class InputError(LimberError, ValueError):
    """The data passed in is unusable (NaN, bad index, wrong dtype or shape, ...)."""

class FormatError(LimberError, ValueError):
    """A file was read but its content is malformed."""

class IoError(LimberError, OSError):
    """A file could not be read or written."""

class Cancelled(LimberError):
    """The job was cancelled; no partial result."""

class NumericalError(LimberError, ArithmeticError):
    """An optimisation or solve failed numerically."""

class ProviderError(LimberError):
    """A pretrained-network provider failed."""

# --------------------------------------------------------------------- job

@final
class Job:
    """Progress, warnings and cancellation of one long call; thread-safe.

    Pass it as `job=` and poll it from another thread (Blender's modal
    timer) while the call runs with the GIL released."""

    def __new__(cls) -> Self: ...
    def cancel(self) -> None:
        """Asks the running call to stop at its next checkpoint; it then raises `Cancelled`."""

    @property
    def cancelled(self) -> bool:
        """True once `cancel()` was called."""

    def progress(self) -> tuple[str, float]:
        """`(stage, fraction)`: the current stage's name and the fraction of it done, in [0, 1]."""

    def warnings(self) -> list[str]:
        """Warnings recorded so far, oldest first."""

# ------------------------------------------------- shared payload pieces
#
# The write-back payload is what the add-on's `scene_write.write_character`
# takes: every array made in Rust and handed to numpy without a copy.

class MeshPayload(TypedDict):
    """`positions` f32[V,3] object space, `triangles` u32[T,3], `normals` f32[V,3]."""

    positions: F32Array
    triangles: U32Array
    normals: F32Array

class ArmaturePayload(TypedDict):
    """Edit bones, parents first (B bones), in the mesh's object space:
    `parents` i32[B] (-1 for a root), `heads` / `tails` f32[B,3], `rolls`
    f32[B] radians (Blender's edit-bone roll), `deform` bool[B]."""

    name: str
    bone_names: list[str]
    parents: I32Array
    heads: F32Array
    tails: F32Array
    rolls: F32Array
    deform: BoolArray

class SkinPayload(TypedDict):
    """K influences per vertex: `indices` u32[V,K] bone indices, `weights`
    f32[V,K] summing to one per row (zero-padded)."""

    indices: U32Array
    weights: F32Array

class ActionPayload(TypedDict):
    """One action of F frames: pose-bone `rotation_quaternion` f32[F,B,4]
    (w, x, y, z), `location` f32[F,B,3], `scale` f32[F,B,3] (round trip only)."""

    name: str
    fps: float
    frame_start: int
    rotation_quaternion: F32Array
    location: F32Array
    scale: NotRequired[F32Array]

class ShapeKeyAnimationPayload(TypedDict):
    """`values` f32[F,S]: each shape key's value per frame."""

    name: str
    fps: float
    frame_start: int
    values: F32Array

class ShapeKeysPayload(TypedDict):
    """S shape keys: `deltas` f32[S,V,3] from the basis."""

    names: list[str]
    deltas: F32Array
    animation: NotRequired[ShapeKeyAnimationPayload]

class ColorAttributePayload(TypedDict):
    """A colour attribute: `data` f32[V,4] (domain "POINT")."""

    name: str
    domain: Literal["POINT", "CORNER"]
    data: F32Array

class PointCloudPayload(TypedDict):
    """`positions` f32[P,3] object space, `colors` f32[P,4]."""

    name: str
    positions: F32Array
    colors: F32Array

# ---------------------------------- round trip (test fixture's dict types)

class RoundtripArmatureInput(TypedDict):
    """`bone_names` parents first (B bones); `parents` i32[B] (-1 root);
    `armature_from_bone_rest` f32[B,4,4] (`bone.matrix_local`);
    `bone_lengths` f32[B]; `deform` bool[B]; `object_from_armature` f32[4,4]."""

    bone_names: Sequence[str]
    parents: I32Array
    armature_from_bone_rest: F32Array
    bone_lengths: F32Array
    deform: NotRequired[BoolArray]
    object_from_armature: NotRequired[F32Array]

class RoundtripSkinInput(TypedDict):
    """G vertex groups: `weights` f32[V,G] dense."""

    group_names: Sequence[str]
    weights: F32Array

class RoundtripActionInput(TypedDict):
    """`armature_from_bone_posed` f32[F,B,4,4] (`pose_bone.matrix`), F >= 1."""

    armature_from_bone_posed: F32Array
    name: NotRequired[str]
    fps: NotRequired[float]
    frame_start: NotRequired[int]

class RoundtripShapeKeyAnimationInput(TypedDict):
    """`values` f32[F,S]."""

    values: F32Array
    name: NotRequired[str]
    fps: NotRequired[float]
    frame_start: NotRequired[int]

class RoundtripShapeKeysInput(TypedDict):
    """S keys: `positions` f32[S,V,3] absolute; `relative_to` u32/i32[S]."""

    names: Sequence[str]
    positions: F32Array
    relative_to: IndexArray
    animation: NotRequired[RoundtripShapeKeyAnimationInput]

class RoundtripVertexAnimationInput(TypedDict):
    """`positions` f32[F,V,3], baked to one shape key per frame."""

    positions: F32Array
    name: NotRequired[str]
    fps: NotRequired[float]
    frame_start: NotRequired[int]

class RoundtripPayload(TypedDict):
    mesh: MeshPayload
    armature: NotRequired[ArmaturePayload]
    skin: NotRequired[SkinPayload]
    actions: NotRequired[list[ActionPayload]]
    shape_keys: NotRequired[ShapeKeysPayload]
    colors: list[ColorAttributePayload]
    point_clouds: NotRequired[list[PointCloudPayload]]

class StageMilliseconds(TypedDict):
    stage: str
    ms: float

class RoundtripReport(TypedDict):
    """Counts and per-stage times of one round trip."""

    vertices: int
    triangles: int
    bones: int
    weighted_vertices: int
    unweighted_vertices: int
    actions: int
    action_frames: int
    shape_keys: int
    baked_frames: int
    surface_points: int
    timings: list[StageMilliseconds]

# --------------------------------------------------------- rig from motion

class RigPayload(TypedDict):
    """The discovered rig: armature named `name + "_rig"`, skin, one action per motion."""

    armature: ArmaturePayload
    skin: SkinPayload
    actions: list[ActionPayload]

class FitLoss(TypedDict):
    """One evaluation of the fit's objective, term by term (Eq. 4-14)."""

    total: float
    data: float
    image: float
    smooth: float
    ground: float
    gravity: float
    crossing: float
    sparse: float
    sym: float
    anchor: float

class FitStageLog(TypedDict):
    steps: int
    first: FitLoss
    last: FitLoss

StageSeconds = list[str | float]
"""`[stage name, seconds]`."""

class RigReport(TypedDict):
    """Timings, counts and fit quality of one rig-from-motion run."""

    vertices: int
    motions: int
    frames: int
    occupied_voxels: int
    skeleton_voxels: int
    dense_joints: int
    active_joints_after_pruning: int
    prune_logit: float
    relocated_joints: int
    joint_source: Literal["medial_skeleton", "rigid_parts"]
    rigid_parts: int
    mirror_axis: Literal["x", "y", "z"]
    up: list[float]
    """The object-space direction taken as up, 3 floats."""
    bones: int
    warmup: FitStageLog
    refine: FitStageLog
    refinement_kept: bool
    sources: list[str]
    """Per motion: "example", "video" or "score:<provider>"."""
    fit_rmse_percent_diagonal: list[float | None]
    fit_mae_percent_diagonal: list[float | None]
    skin_weights: Literal["rbf", "solved", "rigid_parts"]
    rbf_skin_rmse_percent_diagonal: list[float | None]
    skin_rounds: int
    video_iou_initial: list[float | None]
    video_iou_final: list[float | None]
    timings: list[StageSeconds]
    warnings: list[str]

class CameraJson(TypedDict):
    """camera.json: a Blender camera in Blender world space;
    `world_from_camera` 4x4 rows first, `resolution` [width, height] pixels."""

    type: Literal["PERSP", "ORTHO"]
    lens_mm: NotRequired[float]
    sensor_width_mm: NotRequired[float]
    sensor_height_mm: NotRequired[float]
    sensor_fit: NotRequired[Literal["AUTO", "HORIZONTAL", "VERTICAL"]]
    ortho_scale: NotRequired[float]
    resolution: list[int]
    world_from_camera: list[list[float]]
    clip_start: NotRequired[float]
    fps: NotRequired[float]

ScoreFunction = Callable[[F32Array, str, str, float, float], F32Array]
"""`score(frames f32[F,H,W,3] in [0, 1], prompt, negative_prompt, t,
guidance_scale) -> f32[F,H,W,3]`: d loss / d frames of a video-diffusion
model (score distillation)."""

def rig_from_motion(
    *,
    positions: F32Array,
    triangles: IndexArray,
    frames: F32Array | None = None,
    fps: float = 24.0,
    name: str = "motion",
    grounded: bool = True,
    config: Config | None = None,
    job: Job | None = None,
    video: F32Array | None = None,
    camera: str | CameraJson | None = None,
    world_from_mesh: F32Array | None = None,
    video_grey: F32Array | None = None,
    score: ScoreFunction | None = None,
    prompts: Sequence[str] | None = None,
    score_name: str = "python-score",
    up: F32Array | None = None,
) -> tuple[RigPayload, RigReport]:
    """Discovers a rig (armature, skin weights, one action per motion) from
    motion. Several sources give several motions sharing one skeleton.

    - `positions` f32[V,3] rest positions, object space; `triangles`
      u32/i32[T,3];
    - `frames` f32[F,V,3]: an animation of the mesh (F >= 2);
    - `video` f32[F,H,W] masks in [0, 1] (row 0 at the top) seen by
      `camera` (camera.json text or dict); `world_from_mesh` f32[4,4]
      places the mesh in that world (default identity); `video_grey`
      f32[F,H,W] the frames' grey when they are normal-grey renders;
    - `score` (see `ScoreFunction`) with one motion per prompt in
      `prompts`; `score_name` names it in reports;
    - `fps`, `name` (motion and action name), `grounded` (False: no ground
      terms); `up` f32[3] the world's up in object space (None: unknown).

    Returns (payload for `scene_write.write_character`, report). Releases the
    GIL (taken back only inside `score` calls; its exceptions and malformed
    answers raise `ProviderError`)."""

def rig_from_motion_defaults() -> dict[str, Any]:
    """The rig-from-motion default config."""

# ------------------------------------------------------- animate from video

class AnimatePayload(TypedDict):
    """A copy of the given rig (armature named `name + "_rig"`, the same
    bones), its skin, one action of the video's frames and, when the
    correction network moved anything, one shape key per frame keyed 1 at
    its frame (the correction applied before the armature)."""

    armature: ArmaturePayload
    skin: SkinPayload
    actions: list[ActionPayload]
    shape_keys: NotRequired[ShapeKeysPayload]

class AnimateArmatureInput(TypedDict):
    """The mesh's rig, parents first, in the mesh's object space:
    `parents` i32[B] (-1 roots), `armature_from_bone_rest` f32[B,4,4] rows
    first (rotation and translation only), `bone_lengths` f32[B]."""

    bone_names: list[str]
    parents: I32Array
    armature_from_bone_rest: F32Array
    bone_lengths: F32Array

class AnimateReport(TypedDict):
    """`report` is the core's (`pipeline::animate_from_video::Report`:
    frames, vertices, bones, rig_source, guidance, correction_fitted,
    timings, per-frame `iou`, `mean_iou`, final_losses, loss_history,
    epochs, warnings); `camera` the camera used, `camera_estimate` the
    search's result when the camera was estimated (else None); `masks`
    "masks" or the segmenter's name; `rig_report` rig from motion's report
    when the rig was discovered (else None)."""

    report: dict[str, Any]
    camera: CameraJson
    camera_estimate: dict[str, Any] | None
    masks: str
    rig_report: RigReport | None
    fps: float
    warnings: list[str]
    config: dict[str, Any]

class ShapeFlowProvider(Protocol):
    """A rectified-flow shape generator (SFG Sec. 4.1; DESIGN.md section 5),
    e.g. the TRELLIS adapter in addon/providers/. `dim` is the latent's
    length; `encode_cond(image f32[H,W,4])` conditions on one video frame
    (linear RGB, the mask as straight alpha); `velocity(x f32[dim], t,
    cond) -> f32[dim]` is dx/dt (t = 1 noise, t = 0 shape); `decode(x) ->
    (positions f32[N,3], triangles [T,3])` in the mesh's object space."""

    dim: int

    def encode_cond(self, image: F32Array) -> Any: ...
    def velocity(self, x: F32Array, t: float, cond: Any) -> F32Array: ...
    def decode(self, x: F32Array) -> tuple[F32Array, IndexArray]: ...

def animate_from_video(
    *,
    positions: F32Array,
    triangles: IndexArray,
    colors: F32Array,
    frames: F32Array,
    armature: AnimateArmatureInput | None = None,
    weights: F32Array | None = None,
    masks: F32Array | None = None,
    segment: str | None = None,
    camera: str | CameraJson | None = None,
    world_from_mesh: F32Array | None = None,
    fps: float = 24.0,
    guidance_dir: str | None = None,
    shape_flow: ShapeFlowProvider | None = None,
    config: Config | None = None,
    rig_config: Config | None = None,
    job: Job | None = None,
    name: str = "video",
) -> tuple[AnimatePayload, AnimateReport, F32Array]:
    """Animates a rigged static mesh from a fixed-view video (Shape Flow
    Guidance, paper 000): per-frame root motion and joint rotations fitted
    to the frames' colour and silhouette, guided by shape flow when
    `guidance_dir` holds one mesh per frame.

    - `positions` f32[V,3] at rest (bind pose), object space; `triangles`
      u32/i32[T,3]; `colors` f32[V,3] linear RGB per vertex;
    - `armature` (see `AnimateArmatureInput`) and `weights` f32[V,B], every
      vertex weighted (the strongest 8 per vertex are kept); without both,
      a rig is discovered from the masks by rig from motion (`rig_config`
      its config) and then animated;
    - `frames` f32[F,H,W,3] linear RGB (straight alpha, row 0 at the top),
      F >= 2; `masks` f32[F,H,W] in [0, 1], or `segment` ("median",
      "key=RRGGBB") to find the subject in plain footage;
    - `camera` camera.json (text or dict) or None to estimate it from the
      first mask; `world_from_mesh` f32[4,4] rows first; `fps` when the
      camera gives none;
    - `guidance_dir`: mesh_0000.glb, ... in the world (one topology to be
      smoothed across frames by Eq. 7; several are used as they are); or
      `shape_flow` (see `ShapeFlowProvider`); the shape guidance of Eq. 9.

    Returns (payload for `scene_write.write_character`, report, the
    animated mesh f32[F,V,3] in object space). Releases the GIL."""

def animate_from_video_defaults() -> dict[str, Any]:
    """The animate-from-video default config."""

# ---------------------------------------------------------- motion transfer

class TransferArmatureInput(TypedDict):
    """The target's rig, parents first, in the mesh's object space:
    `parents` i32[B] (-1 roots), `armature_from_bone_rest` f32[B,4,4] rows
    first (rotation and translation only), `bone_lengths` f32[B], and
    optionally `deform` bool[B] (kept on the adapted armature)."""

    bone_names: list[str]
    parents: I32Array
    armature_from_bone_rest: F32Array
    bone_lengths: F32Array
    deform: NotRequired[BoolArray]

class TransferBoneLength(TypedDict):
    """One bone's adaptation: parent-head to head distance at rest and
    adapted (metres; 0 for roots) and their ratio (the global scale for
    bones without length)."""

    bone: str
    rest: float
    adapted: float
    ratio: float

class TransferPayload(TypedDict):
    """The adapted target, in the mesh's object space: the armature (the
    given bone names, parents, rolls and deform flags; heads at the adapted
    rest, tails moved along their bones), one action posing it per video
    frame, the adapted rest vertices f32[V,3] (without offsets), the
    offsets f32[V,3] (the shape key's deltas), the global scale, each
    bone's length ratio f32[B] and its length report."""

    armature: ArmaturePayload
    actions: list[ActionPayload]
    rest_vertices: F32Array
    offsets: F32Array
    global_scale: float
    length_ratio: F32Array
    bone_lengths: list[TransferBoneLength]

class TransferReport(TypedDict):
    """`report` is the core's (`pipeline::transfer_motion::Report`: frames,
    gaussians, vertices, bones, pose_model, global_scale, initial_scale,
    bone_lengths, timings, per-frame `iou`, `mean_iou`, final_losses,
    loss_history, iterations, stage1_iterations, warnings); `camera` the
    camera used, `camera_estimate` the search's result when the camera was
    estimated (else None); `masks` "masks" or the segmenter's name."""

    report: dict[str, Any]
    camera: CameraJson
    camera_estimate: dict[str, Any] | None
    masks: str
    fps: float
    warnings: list[str]
    config: dict[str, Any]

def transfer_motion(
    *,
    positions: F32Array,
    triangles: IndexArray,
    colors: F32Array,
    frames: F32Array,
    armature: TransferArmatureInput | None = None,
    weights: F32Array | None = None,
    masks: F32Array | None = None,
    segment: str | None = None,
    camera: str | CameraJson | None = None,
    world_from_mesh: F32Array | None = None,
    fps: float = 24.0,
    config: Config | None = None,
    seed: int | None = None,
    job: Job | None = None,
    name: str = "transfer",
) -> tuple[TransferPayload, TransferReport, F32Array]:
    """Transfers a video's motion (another character, fixed camera) onto a
    rigged target, adapting its global scale, bone lengths and shape
    (MorphGS, paper 004, Eq. 1-5).

    - `positions` f32[V,3] at rest (bind pose), object space; `triangles`
      u32/i32[T,3]; `colors` f32[V,3] linear RGB per vertex;
    - `armature` (see `TransferArmatureInput`) and `weights` f32[V,B],
      every vertex weighted: required (`InputError` before any work
      without them);
    - `frames` f32[F,H,W,3] linear RGB, F >= 2; `masks` f32[F,H,W] in
      [0, 1], or `segment` ("median", "key=RRGGBB");
    - `camera` camera.json (text or dict) or None to estimate it from the
      first mask; `world_from_mesh` f32[4,4] rows first; `fps` when the
      camera gives none; `seed` replaces the config's when given.

    Returns (payload, report, the animated mesh f32[F,V,3] in object
    space). Releases the GIL."""

def transfer_motion_defaults() -> dict[str, Any]:
    """The motion-transfer default config."""

# ------------------------------------------------------------ model sheets

class SheetView(TypedDict):
    """One drawing: `image` f32[H,W,4] sRGB with straight alpha; `mask`
    u8 (0/1) or bool [H,W] (absent: alpha > 0.5); `yaw` degrees (0 front,
    90 the character's left side seen from +X, 180 back)."""

    image: F32Array
    mask: NotRequired[MaskArray | None]
    yaw: float

class SheetDecal(TypedDict):
    """A decal's mask u8/bool[H,W] on view `view`."""

    view: int
    mask: MaskArray

class SilhouetteIou(TypedDict):
    """Per view: silhouette IoU after each stage (Fig. 12)."""

    base: list[float]
    cameras: list[float]
    deformation: list[float]
    ray_warps: list[float]

class WeldReport(TypedDict):
    """The base's copies of one point (split at UV seams or hard edges)
    welded before every stage; `tolerance` in metres."""

    input_vertices: int
    welded_vertices: int
    vertices_merged: int
    triangles_collapsed: int
    tolerance: float

class ManifoldReport(TypedDict):
    degenerate_triangles_removed: int
    duplicate_triangles_removed: int
    non_manifold_edges: int
    vertices_split: int
    vertices_added: int
    unreferenced_vertices: int

class DecomposeLog(TypedDict):
    """Sec. 4's decomposition of the drawings into lines, flat palette regions and decals."""

    lines_provider: str
    line_pixels: list[int]
    """Per view."""
    flat_pixels: int
    flat_fraction: float
    unique_colours: int
    clustered_colours: int
    min_cluster_size: int
    hdbscan_clusters: int
    merges: int
    palette_coverage: float
    band_pixels: list[int]
    """Per view: pixels the graph cut solved."""
    label_energy: list[float]
    """Per view: the final Potts energy."""
    decal_pixels: list[int]
    """Per decal."""
    seconds_lines: float
    seconds_palette: float
    seconds_labels: float
    seconds_decals: float

class CameraViewLog(TypedDict):
    """One view's camera fit (Eq. 5): scale in pixels per metre, the pixel
    `translation_px` [x, y] where the bounding-box centre projects."""

    yaw_deg: float
    initial_scale_px_per_m: float
    scale_px_per_m: float
    translation_px: list[float]
    loss_initial: float
    loss_after_soft: float
    loss_final: float
    soft_phase_kept: bool

class CameraLog(TypedDict):
    working_factor: list[int]
    soft_factor: list[int]
    colour_term: bool
    views: list[CameraViewLog]
    seconds: float

class DeformLog(TypedDict):
    """Sec. 5.2's Jacobian-field deformation."""

    iterations: int
    loss_initial: float
    loss_final: float
    loss_history: list[float]
    iou_initial: list[float]
    iou_final: list[float]
    max_displacement: float
    """Metres."""
    flipped_faces: int
    colour_term: bool
    seconds: float

class WarpLoss(TypedDict):
    """Eq. 13's terms (unweighted) and weighted total."""

    image: float
    consistency: float
    regulariser: float
    total: float

class WarpLogStep(TypedDict):
    step: int
    blur_sigma: float
    loss: WarpLoss

class WarpLog(TypedDict):
    """Sec. 5.3's per-pixel ray warps: `working_size` [width, height] and
    `view_pairs` [k, l] per entry; displacements in full-resolution pixels."""

    working_size: list[list[int]]
    view_pairs: list[list[int]]
    consistency_points: int
    consistency_terms: int
    initial: WarpLoss
    final: WarpLoss
    history: list[WarpLogStep]
    label_agreement_before: float
    label_agreement_after: float
    mean_displacement_px: list[float]
    max_displacement_px: list[float]
    max_jacobian_norm: list[float]
    setup_seconds: float
    optimise_seconds: float

class ColouringLog(TypedDict):
    """Sec. 6.1's palette labels on the mesh (Eq. 14-15); lengths in metres."""

    faces: int
    views: int
    seen_faces: int
    centroid_only_faces: int
    energy_initial: float
    energy_final: float
    cut_cycles: int
    majority_changed: int
    islands_removed: int
    island_faces_relabelled: int
    boundary_vertices_smoothed: int
    boundary_length_before: float
    boundary_length_after: float
    view_label_agreement: list[float]
    sampling_s: float
    cut_s: float
    refine_s: float

class DecalLog(TypedDict):
    """Sec. 6.2's decal points lifted onto the surface."""

    decals: int
    points: int
    extended_points: int
    max_inversion_residual_px: float
    unconverged_points: int
    seconds: float

class SheetReport(TypedDict):
    """What a model-sheet run did, stage by stage; `deformation` and
    `ray_warps` are None when the stage is switched off (`config["stages"]`)."""

    views: int
    vertices: int
    triangles: int
    palette_size: int
    decal_points: int
    weld: WeldReport
    manifold: ManifoldReport
    decompose: DecomposeLog
    cameras: CameraLog
    deformation: DeformLog | None
    ray_warps: WarpLog | None
    colouring: ColouringLog
    decals: DecalLog
    iou: SilhouetteIou
    timings: list[StageSeconds]
    seconds_total: float
    warnings: list[str]

class SheetResult(TypedDict):
    """`positions` f32[V,3] the deformed mesh (input vertex order);
    `face_labels` u32[T]; `face_colours` f32[T,3] sRGB; `palette` f32[L,3]
    sRGB; `boundary_edges` u32[E,2]; `decal_points` f32[P,3];
    `decal_colours` f32[P,3] sRGB; `decal_views` u32[P]; `cameras` one
    fitted camera per view."""

    positions: F32Array
    face_labels: U32Array
    face_colours: F32Array
    palette: F32Array
    boundary_edges: U32Array
    decal_points: F32Array
    decal_colours: F32Array
    decal_views: U32Array
    cameras: list[CameraJson]
    report: SheetReport

def model_sheet(
    *,
    positions: F32Array,
    triangles: IndexArray,
    views: list[SheetView],
    vertex_colours: F32Array | None = None,
    decals: list[SheetDecal] | None = None,
    config: Config | None = None,
    job: Job | None = None,
) -> SheetResult:
    """Refines a base mesh from a hand-drawn model sheet.

    `positions` f32[V,3] and `triangles` u32/i32[T,3]: the base mesh in the
    space the yaw angles refer to (object space, Z up, facing -Y);
    `vertex_colours` f32[V,3] sRGB or None; `views` and `decals` as their
    TypedDicts say. The line layer uses the classical dark-stroke extractor.
    Releases the GIL."""

def model_sheet_defaults() -> dict[str, Any]:
    """The model-sheet default config."""

# ------------------------------------------------------------------- glTF
#
# A scene dict mirrors the core's `io::scene::Scene`, in Blender space. The
# reader fills every key; for the writer the keys marked NotRequired may be
# left out (defaults: no normals/uvs/colors/skin, identity transforms, zero
# morph weights, generated names).

class GltfMorphTarget(TypedDict):
    """`position_deltas` f32[V,3]."""

    name: str
    position_deltas: F32Array

class GltfSkin(TypedDict):
    """`joints` u32/i32[V,4] joint slots of skeleton `skeleton` (below 65536), `weights` f32[V,4]."""

    skeleton: int
    joints: IndexArray
    weights: F32Array

class GltfMesh(TypedDict):
    """`positions` f32[V,3]; `triangles` u32/i32[T,3]; `normals` f32[V,3];
    `uvs` f32[V,2]; `colors` f32[V,4]; `morph_weights` f32[M];
    `world_from_mesh` f32[4,4]."""

    name: NotRequired[str]
    positions: F32Array
    triangles: IndexArray
    normals: NotRequired[F32Array | None]
    uvs: NotRequired[F32Array | None]
    colors: NotRequired[F32Array | None]
    morph_targets: NotRequired[list[GltfMorphTarget]]
    morph_weights: NotRequired[F32Array]
    skin: NotRequired[GltfSkin | None]
    world_from_mesh: NotRequired[F32Array]

class GltfSkeleton(TypedDict):
    """B joints: `parents` i32[B] (-1 root); `rest_translation` f32[B,3],
    `rest_rotation` f32[B,4] (w, x, y, z), `rest_scale` f32[B,3] local;
    `bind_from_world` f32[B,4,4]."""

    name: NotRequired[str]
    joint_names: list[str]
    parents: I32Array
    rest_translation: NotRequired[F32Array]
    rest_rotation: NotRequired[F32Array]
    rest_scale: NotRequired[F32Array]
    bind_from_world: NotRequired[F32Array]

class GltfJointChannel(TypedDict):
    """`values` f32[K,3] (translation, scale) or f32[K,4] (rotation, w x y z)."""

    path: Literal["translation", "rotation", "scale"]
    skeleton: int
    joint: int
    values: F32Array

class GltfWeightsChannel(TypedDict):
    """`values` f32[K,M]: mesh `mesh`'s morph weights per key."""

    path: Literal["weights"]
    mesh: int
    values: F32Array

class GltfClip(TypedDict):
    """`times` f32[K] seconds."""

    name: NotRequired[str]
    times: F32Array
    channels: NotRequired[list[GltfJointChannel | GltfWeightsChannel]]

class GltfPointSet(TypedDict):
    """`positions` f32[P,3]; `colors` f32[P,4]; `parent_mesh` index into `meshes`."""

    name: NotRequired[str]
    positions: F32Array
    colors: NotRequired[F32Array | None]
    parent_mesh: NotRequired[int | None]

class GltfScene(TypedDict):
    meshes: NotRequired[list[GltfMesh]]
    skeletons: NotRequired[list[GltfSkeleton]]
    clips: NotRequired[list[GltfClip]]
    point_sets: NotRequired[list[GltfPointSet]]

def read_gltf(path: str | PathLike[str]) -> GltfScene:
    """Reads a .glb/.gltf file with the core's reader. Raises `IoError`
    (unreadable), `FormatError` (malformed or truncated) or `InputError`."""

def write_gltf(path: str | PathLike[str], scene: GltfScene) -> None:
    """Writes a scene dict with the core's glTF writer (.glb or .gltf by
    the file's extension)."""

# ------------------------------------------------------------------ tests

def _roundtrip_fixture(
    *,
    positions: F32Array,
    triangles: IndexArray,
    world_from_object: F32Array | None = None,
    armature: RoundtripArmatureInput | None = None,
    skin: RoundtripSkinInput | None = None,
    actions: list[RoundtripActionInput] | None = None,
    shape_keys: RoundtripShapeKeysInput | None = None,
    vertex_animation: RoundtripVertexAnimationInput | None = None,
    config: Config | None = None,
    job: Job | None = None,
    gltf_path: str | PathLike[str] | None = None,
    name: str = "character",
) -> tuple[RoundtripPayload, RoundtripReport]:
    """Test fixture of the read/write path, no part of the API: rebuilds a
    character in the core.

    `positions` f32[V,3] rest positions, object space; `triangles`
    u32/i32[T,3]; `world_from_object` f32[4,4] (default identity);
    `armature`, `skin`, `actions`, `shape_keys`, `vertex_animation` as their
    TypedDicts say; `gltf_path` also writes the result with the core's glTF
    writer; `name` names the point cloud and glTF mesh. Returns (payload for
    `scene_write.write_character`, report). Releases the GIL."""

def _roundtrip_fixture_defaults() -> dict[str, Any]:
    """The round-trip fixture's default config."""

def _panic_for_test(*, message: str = "self-test") -> None:
    """Panics inside the guarded boundary; raises `LimberError("internal error: ...")`."""
