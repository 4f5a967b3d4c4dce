"""``limber.animate_from_video``: animate a rigged mesh from a video of it.

The active mesh, deformed by an armature (an Armature modifier, or an
armature parent) through its vertex groups, is animated from a fixed-view
image sequence by ``limber_core.animate_from_video`` (Shape Flow Guidance,
paper 000): per-frame root motion and joint rotations fitted to the frames'
colour and silhouette, guided by shape flow when a folder of per-frame
guidance meshes is given.

- The video: a folder of images (``frame_0000.png``, ...) or an image
  sequence datablock; the mask of each frame from its alpha, a folder of
  mask images, background subtraction against the fixed camera's median
  frame, or a chroma key.
- The camera: a camera object of the scene (its camera.json; the render
  resolution must be the video's), or estimated from the first frame's
  mask (the estimate is added to the scene as a camera object).
- Shape guidance (optional, SFG Eq. 9): a folder of per-frame meshes, or
  the shape flow of a local TRELLIS checkpoint
  (``providers/trellis_shape_flow.py``).
- The rig: the mesh's own armature and vertex groups (bones of the
  armature read in the mesh's object space; each vertex's weights over the
  deform bones, normalised as the Armature modifier does). A mesh with no
  armature is rigged from the video's masks first by rig from motion (with
  the Rig From Motion tab's steps, bone limit and Advanced Config), as the
  paper rigs
  unrigged meshes with a learned rigger.

The result goes onto a bare copy of the mesh at its rest shape (the source
is left as it was, ``result_copy``): a copy of the armature with the fitted
action (root and joints; frame k of the video at the scene's start frame +
k) and, when the correction network moved anything, one shape key per
frame keyed 1 at its frame (the correction before the armature, as glTF's
morph-then-skin order). One undo step; progress in the status bar, Esc
cancels (``jobs``). Options live in the Limber tab
(``scene.limber_animate``); the operator's properties override them for
scripts (an option given to the call wins, as for Rig From Motion).
"""

import os

import bpy
import numpy as np

from .. import jobs, native, operator_options, result_copy, scene_read, scene_write, surface_colors
from ..preferences import rig_settings
from .rig_from_motion import camera_json, read_rest_mesh

_VIDEO_SOURCES = (
    ("FOLDER", "Folder", "A folder of frame images (frame_0000.png, ...)"),
    ("IMAGE", "Image Sequence", "An image datablock whose source is an image sequence"),
)
_MASKS = (
    ("ALPHA", "Frame Alpha", "Each frame's alpha is its mask"),
    ("FOLDER", "Mask Folder", "A folder of grey mask images, one per frame"),
    ("MEDIAN", "Background Subtraction",
     "Plain footage: the subject is what differs from the fixed camera's median frame"),
    ("KEY", "Chroma Key", "Plain footage shot against a coloured screen"),
)
_GUIDANCE = (
    ("NONE", "None", "No 3D shape guidance: the video's colour and silhouettes alone"),
    ("FOLDER", "Guidance Meshes", "A folder of per-frame meshes (mesh_0000.glb, ...)"),
    ("TRELLIS", "TRELLIS", "Shape flow from a local TRELLIS image-to-3D checkpoint (needs PyTorch "
     "and TRELLIS; see addon/providers/README.md)"),
)
_CAMERAS = (
    ("OBJECT", "Camera Object", "The camera object that filmed the video"),
    ("ESTIMATE", "Estimate", "Search the camera from the first frame's mask (a level 50 mm camera)"),
)


def _is_camera(self, obj):
    return obj.type == "CAMERA"


def _over(label):
    return f"Overrides the Limber tab's {label} for this call (not given: the tab's)"


def option_style(for_operator):
    """(extra keywords, text) of a pipeline's options: SKIP_SAVE on the
    operator (so "not given" means not set), and `text(label,
    description)` the option's description on the tab's settings, "Overrides
    the Limber tab's <label> ..." on the operator."""
    extra = {"options": {"SKIP_SAVE"}} if for_operator else {}

    def text(label, description):
        return _over(label) if for_operator else description

    return extra, text


def video_options(for_operator, all_frames):
    """The video, masks, camera and frame-range options of a job that reads
    a video (video_source, video_dir, masks, masks_dir, key_color,
    camera_mode, use_all_frames, frame_first, frame_last; what `read_video`
    and `video_camera` read), for the tab's settings or the operator's
    overrides; `all_frames` begins All Frames' description ("Animate from":
    "Animate from every frame of the video; off: ...")."""
    extra, text = option_style(for_operator)
    props = bpy.props
    return {
        "video_source": props.EnumProperty(
            name="Video", description=text("Video", "Where the frames come from"),
            items=_VIDEO_SOURCES, default="FOLDER", **extra),
        "video_dir": props.StringProperty(
            name="Video Folder", subtype="DIR_PATH",
            description=text("Video Folder", "Folder of the video's frames (frame_0000.png, ...)"),
            **extra),
        "masks": props.EnumProperty(
            name="Masks", description=text("Masks", "Where each frame's mask comes from"),
            items=_MASKS, default="ALPHA", **extra),
        "masks_dir": props.StringProperty(
            name="Mask Folder", subtype="DIR_PATH",
            description=text("Mask Folder", "Folder of grey mask images, one per frame"), **extra),
        "key_color": props.FloatVectorProperty(
            name="Key Colour", subtype="COLOR_GAMMA", size=3, min=0.0, max=1.0,
            default=(0.0, 1.0, 0.0),
            description=text("Key Colour", "The screen colour behind the subject"), **extra),
        "camera_mode": props.EnumProperty(
            name="Camera", description=text("Camera", "Which camera filmed the video"),
            items=_CAMERAS, default="OBJECT", **extra),
        "use_all_frames": props.BoolProperty(
            name="All Frames", default=True,
            description=text("All Frames", f"{all_frames} every frame of the video; off: the "
                             "range below (positions in the sequence, 0 the first)"), **extra),
        "frame_first": props.IntProperty(
            name="First Frame", min=0, default=0,
            description=text("First Frame", "Position of the first frame used (0: the first)"),
            **extra),
        "frame_last": props.IntProperty(
            name="Last Frame", min=0, default=31,
            description=text("Last Frame", "Position of the last frame used"), **extra),
    }


def seed_option(for_operator):
    """The Seed option (the fit's random seed)."""
    extra, text = option_style(for_operator)
    return bpy.props.IntProperty(
        name="Seed", min=0, default=0, description=text("Seed", "Random seed of the fit"), **extra)


def config_option(for_operator, what):
    """The Advanced Config option: extra `what` ("animate-from-video")
    settings as a JSON object (hidden on the operator)."""
    _, text = option_style(for_operator)
    return bpy.props.StringProperty(
        name="Advanced Config",
        description=text("Advanced Config",
                         f"Extra {what} settings as a JSON object (overrides the above)"),
        **({"options": {"HIDDEN", "SKIP_SAVE"}} if for_operator else {}))


def video_datablocks(for_operator):
    """The video's image sequence and camera object ("video_image",
    "camera"): datablock pointers on the tab's settings, datablock names
    overriding them on the operator."""
    if for_operator:
        return {
            "video_image": bpy.props.StringProperty(
                name="Image Sequence", options={"SKIP_SAVE"},
                description="Name of the image sequence datablock (overrides the Limber tab's)",
            ),
            "camera": bpy.props.StringProperty(
                name="Camera Object", options={"SKIP_SAVE"},
                description="Name of the camera object that filmed the video (overrides the Limber "
                "tab's)",
            ),
        }
    return {
        "video_image": bpy.props.PointerProperty(
            name="Image Sequence", type=bpy.types.Image,
            description="An image datablock whose source is an image sequence",
        ),
        "camera": bpy.props.PointerProperty(
            name="Camera Object", type=bpy.types.Object, poll=_is_camera,
            description="The camera object that filmed the video (empty: the scene camera)",
        ),
    }


def resolve_video_options(operator, settings, names):
    """`operator_options.resolve` of `names` plus the video's datablocks
    (`video_datablocks`) as names ("" for none): the operator's where the
    call gave them (or `settings` is None), else the tab's."""
    given = operator.properties.is_property_set
    out = operator_options.resolve(operator, settings, names)
    for name in ("video_image", "camera"):
        if given(name) or settings is None:
            out[name] = getattr(operator, name).strip()
        else:
            block = getattr(settings, name)
            out[name] = block.name if block is not None else ""
    return out


def _options(for_operator):
    """The options shared by the tab's settings and the operator's
    overrides (SKIP_SAVE on the operator, so "not given" means not set)."""
    extra, text = option_style(for_operator)
    props = bpy.props
    return {
        **video_options(for_operator, "Animate from"),
        "guidance": props.EnumProperty(
            name="Shape Guidance", items=_GUIDANCE, default="NONE",
            description=text("Shape Guidance", "Optional 3D shape guidance of the fit (SFG Eq. 9)"),
            **extra),
        "guidance_dir": props.StringProperty(
            name="Guidance Folder", subtype="DIR_PATH",
            description=text("Guidance Folder", "mesh_0000.glb, ... one mesh per frame, the "
                             "character's shape without its root motion (one topology: "
                             "smoothed across frames)"),
            **extra),
        "trellis_checkpoint": props.StringProperty(
            name="TRELLIS Checkpoint", subtype="DIR_PATH",
            description=text("TRELLIS Checkpoint", "Local TRELLIS-image-large folder (pipeline.json, "
                             "ckpts/); never downloaded"), **extra),
        "dinov2_repo": props.StringProperty(
            name="DINOv2 Code", subtype="DIR_PATH",
            description=text("DINOv2 Code", "Local clone of facebookresearch/dinov2 (hubconf.py), "
                             "TRELLIS's image encoder"), **extra),
        "dinov2_weights": props.StringProperty(
            name="DINOv2 Weights", subtype="FILE_PATH",
            description=text("DINOv2 Weights", "The encoder's .pth file "
                             "(dinov2_vitl14_reg4_pretrain.pth)"), **extra),
        "seed": seed_option(for_operator),
        "epochs": props.IntProperty(
            name="Epochs", min=1, default=200,
            description=text("Epochs", "Optimisation epochs over all frames (the paper: 200)"),
            **extra),
        "config_json": config_option(for_operator, "animate-from-video"),
    }


_OPTION_NAMES = tuple(_options(False))


class LIMBER_PG_animate_settings(bpy.types.PropertyGroup):
    """The Limber tab's Animate From Video options (``scene.limber_animate``),
    saved with the .blend."""

    __annotations__ = {**_options(False), **video_datablocks(False)}


def scene_settings(context):
    """``scene.limber_animate``, or None where the settings are not registered."""
    return getattr(context.scene, "limber_animate", None)


def find_armature(obj):
    """The armature object deforming `obj`: its first enabled Armature
    modifier's object, else an armature parent; None when there is none."""
    for modifier in obj.modifiers:
        if modifier.type == "ARMATURE" and modifier.object is not None and modifier.show_viewport:
            return modifier.object
    if obj.parent is not None and obj.parent.type == "ARMATURE":
        return obj.parent
    return None


def rig_in_mesh_space(obj, arm_obj):
    """The armature's rest bones in `obj`'s object space, as the binding's
    ``armature=`` dict: parents first, ``armature_from_bone_rest`` rigid
    (a uniformly scaled placement is divided out and the lengths scaled).
    Raises ValueError for a non-uniform or singular scale between them."""
    rig = scene_read.read_armature(arm_obj)
    mesh_from_armature = np.linalg.inv(np.array(obj.matrix_world, dtype=np.float64)) @ np.array(
        arm_obj.matrix_world, dtype=np.float64
    )
    linear = mesh_from_armature[:3, :3]
    scales = np.linalg.norm(linear, axis=0)
    if not np.all(scales > 1e-9) or np.ptp(scales) > 1e-4 * scales.max() or np.linalg.det(linear) <= 0:
        raise ValueError(
            f"'{arm_obj.name}' is scaled unevenly (or mirrored) relative to '{obj.name}'; apply "
            "the scale of both (Object > Apply > Scale) first"
        )
    scale = float(scales.mean())
    matrices = np.einsum("ij,bjk->bik", mesh_from_armature, rig["armature_from_bone_rest"])
    matrices[:, :3, :3] /= scale
    lengths = np.linalg.norm(rig["tails"] - rig["heads"], axis=1) * scale
    return {
        "bone_names": rig["bone_names"],
        "parents": rig["parents"],
        "armature_from_bone_rest": np.ascontiguousarray(matrices, dtype=np.float32),
        "bone_lengths": lengths.astype(np.float32),
    }, rig["deform"]


def dense_weights(obj, bone_names, deform, context):
    """f32[V,B]: each vertex's vertex-group weight per bone (the group of
    the bone's name; none for bones that do not deform)."""
    groups = scene_read.read_vertex_groups(obj, context)
    column_of = {name: i for i, name in enumerate(groups["names"])}
    weights = np.zeros((groups["weights"].shape[0], len(bone_names)), dtype=np.float32)
    for b, name in enumerate(bone_names):
        if deform[b] and name in column_of:
            weights[:, b] = groups["weights"][:, column_of[name]]
    return weights


def discovery_config(context, seed):
    """Rig from motion's config for rigging a mesh from the video: the
    preferences' rig settings and the Rig From Motion tab's steps, bone
    limit and Advanced Config (its defaults where the tab is not
    registered)."""
    preferred, _ = rig_settings(context)
    rig = getattr(context.scene, "limber_rig", None)
    config = {**preferred, "seed": seed}
    if rig is not None:
        config.update(warmup_steps_per_motion=int(rig.warmup_steps),
                      refine_steps=int(rig.refine_steps), max_bones=int(rig.max_bones))
        config.update(
            operator_options.advanced_config(rig.config_json, "Rig From Motion's Advanced Config")
        )
    return config


def read_video(opts, purpose="animating"):
    """The video of the tab's options `opts` (video_source, video_dir,
    video_image, masks, masks_dir, key_color, use_all_frames, frame_first,
    frame_last): (frames f32[F,H,W,3], masks f32[F,H,W] or None, segment
    spec or None). ValueError naming what is wrong; `purpose` names the
    job ("animating")."""
    if opts["video_source"] == "IMAGE":
        image = bpy.data.images.get(opts["video_image"]) if opts["video_image"] else None
        if image is None:
            raise ValueError("choose the image sequence datablock of the video")
        source = image
    else:
        folder = bpy.path.abspath(opts["video_dir"])
        if not folder or not os.path.isdir(folder):
            raise ValueError(
                f"video folder '{folder}' does not exist; choose the folder of the frames"
            )
        source = folder
    mask_mode = opts["masks"]
    masks_dir = None
    if mask_mode == "FOLDER":
        masks_dir = bpy.path.abspath(opts["masks_dir"])
        if not masks_dir or not os.path.isdir(masks_dir):
            raise ValueError(f"mask folder '{masks_dir}' does not exist")
    read = scene_read.read_image_sequence(source, masks=masks_dir)
    frames = read["frames"]
    if mask_mode == "ALPHA" and frames.shape[-1] == 3:
        raise ValueError(
            "the frames have no alpha (every pixel opaque); choose Masks: Mask Folder, "
            "Background Subtraction or Chroma Key"
        )
    count = len(frames)
    if not opts["use_all_frames"]:
        first, last = int(opts["frame_first"]), int(opts["frame_last"])
        if last >= count or first > last:
            raise ValueError(
                f"frames {first}..{last} are not in the video, which has {count} (0..{count - 1})"
            )
        keep = slice(first, last + 1)
    else:
        keep = slice(0, count)
    rgb = np.ascontiguousarray(frames[keep, ..., :3], dtype=np.float32)
    if len(rgb) < 2:
        raise ValueError(f"the video gives {len(rgb)} frame; {purpose} needs at least two")
    if mask_mode in ("ALPHA", "FOLDER"):
        return rgb, np.ascontiguousarray(read["masks"][keep], dtype=np.float32), None
    if mask_mode == "MEDIAN":
        return rgb, None, "median"
    key = "".join(f"{round(255 * c):02x}" for c in opts["key_color"])
    return rgb, None, f"key={key}"


def video_camera(opts, scene, width, height):
    """camera.json of the options' camera object (the scene camera when none
    is named) for frames of `width` x `height`, or None for Camera:
    Estimate. ValueError when there is no camera or its resolution is not
    the video's."""
    if opts["camera_mode"] != "OBJECT":
        return None
    cam_obj = bpy.data.objects.get(opts["camera"]) if opts["camera"] else scene.camera
    if cam_obj is None:
        raise ValueError(
            "no camera for the video: choose the camera object, set a scene camera, or "
            "choose Camera: Estimate"
        )
    if cam_obj.type != "CAMERA":
        raise ValueError(f"'{cam_obj.name}' is a {cam_obj.type.lower()}, not a camera")
    camera = camera_json(cam_obj, scene)
    if tuple(camera["resolution"]) != (width, height):
        raise ValueError(
            f"the camera renders {camera['resolution'][0]}x{camera['resolution'][1]} but the "
            f"frames are {width}x{height}; set the render resolution to the video's"
        )
    return camera


class LIMBER_OT_animate_from_video(jobs.LimberJobOperator, bpy.types.Operator):
    """Animate the active rigged mesh from a fixed-view video of it (Limber
    tab > Animate From Video options), writing an action and per-frame
    correction shape keys onto a copy"""

    bl_idname = "limber.animate_from_video"
    bl_label = "Animate From Video"
    # One undo step; no REGISTER (the options live in the Limber tab, and an
    # Adjust Last Operation tweak would re-run the fit synchronously).
    bl_options = {"UNDO"}

    __annotations__ = {**_options(True), **video_datablocks(True)}

    @classmethod
    def poll(cls, context):
        return operator_options.poll_active_mesh(
            cls, context, "Select the rigged mesh to animate (make it the active object)",
            "Animate From Video",
        )

    def resolved_options(self, context):
        """The options of this run: an option given to the call wins, else
        the scene's ``limber_animate`` setting; "video_image" and "camera"
        are datablock names ("" for none)."""
        return resolve_video_options(self, scene_settings(context), _OPTION_NAMES)

    def prepare(self, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            raise ValueError("select the rigged mesh to animate (make it the active object)")
        arm_obj = find_armature(obj)
        scene = context.scene
        opts = self.resolved_options(context)
        frames, masks, segment = read_video(opts)
        height, width = frames.shape[1:3]
        fps = scene.render.fps / scene.render.fps_base
        camera = video_camera(opts, scene, width, height)
        guidance = ""
        if opts["guidance"] == "FOLDER":
            guidance = bpy.path.abspath(opts["guidance_dir"]).strip()
            if not guidance or not os.path.isdir(guidance):
                raise ValueError(f"guidance folder '{guidance}' does not exist")
        config = {"seed": int(opts["seed"]), "epochs": int(opts["epochs"])}
        config.update(operator_options.advanced_config(opts["config_json"]))
        rest = read_rest_mesh(obj, context, scene.frame_current)
        vertex_count = len(obj.data.vertices)
        if rest["positions"].shape[0] != vertex_count:
            raise ValueError(
                f"'{obj.name}': its modifiers change the vertex count ({vertex_count} -> "
                f"{rest['positions'].shape[0]}); apply or disable them first"
            )
        inputs = {
            "positions": rest["positions"],
            "triangles": rest["triangles"],
            "colors": surface_colors.vertex_colors(obj, rest),
            "frames": frames,
            "masks": masks,
            "segment": segment,
            "camera": camera,
            "world_from_mesh": np.array([list(row) for row in obj.matrix_world], dtype=np.float32),
            "fps": fps,
            "guidance_dir": guidance or None,
            "config": config,
            "name": f"{obj.name}_video",
        }
        if opts["guidance"] == "TRELLIS":
            from ..providers import trellis_shape_flow

            inputs["shape_flow"] = trellis_shape_flow.TrellisShapeFlow(
                bpy.path.abspath(opts["trellis_checkpoint"]), bpy.path.abspath(opts["dinov2_repo"]),
                bpy.path.abspath(opts["dinov2_weights"]), rest["positions"],
            )
        if arm_obj is not None:
            armature, deform = rig_in_mesh_space(obj, arm_obj)
            inputs["armature"] = armature
            inputs["weights"] = dense_weights(obj, armature["bone_names"], deform, context)
        else:
            inputs["rig_config"] = discovery_config(context, int(opts["seed"]))
            self.report(
                {"INFO"},
                f"'{obj.name}' has no armature: discovering a rig from the video first (Rig From "
                "Motion's steps in the Limber tab)",
            )
        self.source_guard = result_copy.SourceGuard(obj)
        self._rest = rest["positions"]
        self._frame_start = scene.frame_start
        self._world_from_mesh = np.array(obj.matrix_world, dtype=np.float64)
        return inputs

    def compute(self, inputs, job):
        return native.core().animate_from_video(job=job, **inputs)

    def finish(self, context, result):
        payload, report, _ = result
        for action in payload["actions"]:
            action["frame_start"] = int(self._frame_start)
        animation = payload.get("shape_keys", {}).get("animation")
        if animation is not None:
            animation["frame_start"] = int(self._frame_start)
        estimated = report.get("camera_estimate") is not None

        def write(target):
            writable = result_copy.name_payload(payload, target)
            if estimated:
                writable["cameras"] = estimated_camera(target, report["camera"], self._world_from_mesh)
            return scene_write.write_character(context, target, writable)

        source, target, _ = result_copy.write_onto_copy(
            context, self.source_guard, self._rest, write, report
        )
        core = report["report"]
        camera = "camera estimated" if estimated else "camera given"
        rig = "its own rig" if core["rig_source"] == "mesh skin" else (
            f"a rig of {core['bones']} bone{'s' if core['bones'] != 1 else ''} discovered from "
            "the video")
        return (
            f"Limber animated '{source.name}' as '{target.name}' with {rig}: {core['frames']} "
            f"frames, mean silhouette IoU {core['mean_iou']:.3f} ({camera})"
        )


def estimated_camera(target, camera, world_from_mesh):
    """The ``cameras`` payload of an estimated camera (camera.json in the
    world) placed in `target`'s object space."""
    world_from_camera = np.array(camera["world_from_camera"], dtype=np.float64)
    object_from_camera = np.linalg.inv(world_from_mesh) @ world_from_camera
    spec = {**camera, "world_from_camera": object_from_camera.tolist()}
    return {
        "collection": result_copy.unique_name(bpy.data.collections, f"{target.name} Video Camera"),
        "items": [{
            "name": result_copy.unique_name(bpy.data.objects, f"{target.name}_video_camera"),
            "camera": spec,
            "properties": {"limber_estimated": True},
        }],
    }


property_groups = (LIMBER_PG_animate_settings,)
classes = property_groups + (LIMBER_OT_animate_from_video,)


def register_scene_settings():
    bpy.types.Scene.limber_animate = bpy.props.PointerProperty(type=LIMBER_PG_animate_settings)


def unregister_scene_settings():
    del bpy.types.Scene.limber_animate
