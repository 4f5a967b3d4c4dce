"""``limber.rig_from_motion``: discover a rig from motion.

The motion comes from one of three sources (the ``source`` property):

- ``EXAMPLE``: the selected meshes' own animation, sampled from the
  evaluated meshes (any deformer: armature, shape keys, mesh cache,
  geometry nodes; and whatever carries the object, such as the bone a rigid
  part is parented to). By default (``clips`` 'ALL') every clip, as
  ``limber rig`` takes a glTF file's clips: each action that animates the
  meshes (the active one and those in NLA tracks, muted or not) played
  alone over its own frame range, within the CLI's frame budget (60 frames
  of one clip, 120 in all), and one output action per clip named after it,
  the first active and the others stashed (``motion_clips``); 'TIMELINE'
  (or a frame range given to the call) samples what the timeline plays
  over a frame range, as before;
- ``VIDEO``: a folder of ``frame_0000.png``, ... whose alpha is the mask,
  filmed by a fixed camera object of the scene (its camera.json is built
  from the object, Blender's own terms; DESIGN.md section 3);
- ``SCORE``: the video-diffusion score of a text prompt (RfM's SDS), through
  the ModelScope text-to-video adapter in ``addon/providers/`` loaded from a
  local checkpoint folder.

It runs ``limber_core.rig_from_motion`` (a skeleton, skin weights and an
action learned from that motion, RfM paper 001) once, on the selection
(`rig_selection`: the active mesh first, then the other selected meshes by
name):

- one mesh whose world matrix stays put over the frames (or any one mesh
  for a video or a score) is rigged in its own object space, and the result
  goes onto a bare copy of it at its rest shape (armatures in their rest
  position, the shape-key basis; see `read_rest_mesh`): an armature, one
  vertex group per bone, an Armature modifier and the fitted action;
- several meshes, or one its parent carries (a child of an animated bone,
  as Blender's glTF importer makes a character's rigid parts), are read in
  world space, each at rest and at every frame, and merged into one mesh
  for the core (vertices concatenated in selection order, up world +Z), as
  ``limber rig`` merges a file's meshes. Meshes whose vertices never move
  over the frames are left out with a warning naming them (unless none
  moves: then the core says the motion never moves the mesh). The result is
  one new armature (at the world origin, carrying the action) and a bare
  copy of each rigged mesh at its rest world placement, parented to that
  armature (object parent: a bone parent is not kept, the skin alone moves
  the copy) with its own rows of the skin as vertex groups and an Armature
  modifier.

The source objects are left as they were (playing the clips one by one
changes the holders' active actions and NLA mute flags only while sampling;
`motion_clips.playing` puts them and the frame back). Progress shows in the
status bar; Esc cancels (``jobs``). The report names the objects rigged and
those left out (``limber_last_report`` has them as "sources" and
"left_out"), and the clips learnt from (the report's "clips").

The options live in the Limber tab (``scene.limber_rig``,
`LIMBER_PG_rig_settings`), so the job runs once, on the worker thread; the
operator's own properties are overrides for scripts (an option given to the
call wins over the scene setting, see `LIMBER_OT_rig_from_motion.resolved_options`).
A source deleted or changed while the job runs is reported and nothing is
written (``result_copy.SourceGuard``, ``SourceGuards``).
"""

import math
import os

import bpy
import numpy as np
from mathutils import Matrix, Vector

from .. import jobs, motion_clips, native, operator_options, result_copy, scene_read, scene_write
from ..preferences import rig_settings


_SOURCES = (
    ("EXAMPLE", "Animation", "The selected meshes' own animation over the frame range"),
    ("VIDEO", "Video", "A masked image sequence from a fixed camera"),
    ("SCORE", "Text (Video Diffusion)", "A text prompt through a local video-diffusion model"),
)


_CLIPS = (
    ("ALL", "Every Clip",
     "Every action that animates the meshes (the active one and those in NLA tracks, muted "
     "or not), each played alone over its own frame range: one output action per clip, named "
     "after it (as limber rig takes a file's clips)"),
    ("TIMELINE", "Timeline",
     "What the timeline plays (the active action and unmuted NLA tracks) over the frame "
     "range: one output action"),
)


def _is_camera(self, obj):
    return obj.type == "CAMERA"


class LIMBER_PG_rig_settings(bpy.types.PropertyGroup):
    """The Limber tab's Rig From Motion options (``scene.limber_rig``): what
    the operator runs with when a property is not given explicitly (see
    `LIMBER_OT_rig_from_motion`). Saved with the .blend."""

    source: bpy.props.EnumProperty(name="Source", description="Where the motion comes from",
                                   items=_SOURCES, default="EXAMPLE")
    video_dir: bpy.props.StringProperty(
        name="Video Folder",
        description="Folder of frame_0000.png, frame_0001.png, ... with alpha as the mask",
        subtype="DIR_PATH",
    )
    camera: bpy.props.PointerProperty(
        name="Camera", type=bpy.types.Object, poll=_is_camera,
        description="The camera object that filmed the video (empty: the scene camera)",
    )
    video_shaded: bpy.props.BoolProperty(
        name="Normal-Grey Frames",
        description="The frames are normal-grey renders: also fit their shading (RfM Eq. S1)",
        default=False,
    )
    prompt: bpy.props.StringProperty(
        name="Prompt", description="The motion to distil from the video-diffusion model",
    )
    checkpoint: bpy.props.StringProperty(
        name="Checkpoint",
        description="Local folder of a ModelScope text-to-video checkpoint (never downloaded)",
        subtype="DIR_PATH",
    )
    clips: bpy.props.EnumProperty(
        name="Clips", description="Which motion of the meshes' animation to learn from",
        items=_CLIPS, default="ALL",
    )
    use_animation_range: bpy.props.BoolProperty(
        name="Animation's Range",
        description="Learn from the frames the meshes' animation covers (their actions, else "
        "the scene's range); off: the Start and End frames below",
        default=True,
    )
    frame_start: bpy.props.IntProperty(
        name="Start Frame", description="First frame of the motion to learn from", default=1,
    )
    frame_end: bpy.props.IntProperty(
        name="End Frame", description="Last frame of the motion to learn from", default=250,
    )
    seed: bpy.props.IntProperty(name="Seed", description="Random seed of the fit", default=0, min=0)
    warmup_steps: bpy.props.IntProperty(
        name="Warm-up Steps", description="Optimisation steps of the gated dense skeleton",
        default=2000, min=1,
    )
    refine_steps: bpy.props.IntProperty(
        name="Refine Steps", description="Optimisation steps of the pruned rig", default=3000, min=0,
    )
    max_bones: bpy.props.IntProperty(
        name="Max Bones",
        description="Most bones the rig may have (0: as many as the motion asks for); "
        "the joints the fit is least sure of go first",
        default=0, min=0,
    )
    solve_skin: bpy.props.BoolProperty(
        name="Skin from Motion",
        description="Solve each vertex's weights against the example motion "
        "(off: the smooth distance-based weights of the paper)",
        default=True,
    )
    grounded: bpy.props.BoolProperty(
        name="Grounded", description="The motion touches the ground (off for swimming or flying)",
        default=True,
    )
    config_json: bpy.props.StringProperty(
        name="Advanced Config",
        description="Extra rig-from-motion settings as a JSON object (overrides the above)",
    )


# Options the operator reads from the scene settings unless given explicitly
# (the camera is resolved apart: a name on the operator, an object in the settings).
_OPTIONS = ("source", "clips", "video_dir", "video_shaded", "prompt", "checkpoint", "seed", "warmup_steps",
            "refine_steps", "max_bones", "solve_skin", "grounded", "config_json")


def scene_settings(context):
    """``scene.limber_rig``, or None where the settings are not registered."""
    return getattr(context.scene, "limber_rig", None)


def _over(label):
    return f"Overrides the Limber tab's {label} for this call (not given: the tab's)"


class LIMBER_OT_rig_from_motion(jobs.LimberJobOperator, bpy.types.Operator):
    """Learn a skeleton, skin weights and an action from the selected meshes'
    motion (Limber tab > Rig From Motion options) and write them onto a copy
    of each mesh"""

    bl_idname = "limber.rig_from_motion"
    bl_label = "Rig From Motion"
    # UNDO: the result is one undo step. No REGISTER: no Adjust Last
    # Operation panel, whose every tweak would re-run the whole fit
    # synchronously; the options live in the Limber tab (scene.limber_rig).
    bl_options = {"UNDO"}

    # Overrides for scripts. The rule: an option given to the call
    # (``bpy.ops.limber.rig_from_motion(max_bones=3)``, i.e.
    # ``self.properties.is_property_set``) wins; every option not given is
    # the scene's ``limber_rig`` setting (the panel's), and the defaults
    # below only where those settings are not registered. SKIP_SAVE: Blender
    # never fills them in from the last run, so "not given" means not set.
    # The frame range not given comes from the settings: the animation's
    # range when "Animation's Range" is on, else their start and end frames.
    # A frame range given to the call (with no clips given) plays the
    # timeline over it: clips='TIMELINE'.
    source: bpy.props.EnumProperty(
        name="Source", description=_over("Source"), items=_SOURCES, default="EXAMPLE",
        options={"SKIP_SAVE"},
    )
    clips: bpy.props.EnumProperty(
        name="Clips", description=_over("Clips") + "; a frame range given to the call with no "
        "clips given means the timeline", items=_CLIPS, default="ALL", options={"SKIP_SAVE"},
    )
    video_dir: bpy.props.StringProperty(
        name="Video Folder", description=_over("Video Folder"), subtype="DIR_PATH",
        options={"SKIP_SAVE"},
    )
    camera: bpy.props.StringProperty(
        name="Camera", description="Name of the camera object that filmed the video "
        "(overrides the Limber tab's Camera for this call)",
        options={"SKIP_SAVE"},
    )
    video_shaded: bpy.props.BoolProperty(
        name="Normal-Grey Frames", description=_over("Normal-Grey Frames"), options={"SKIP_SAVE"},
    )
    prompt: bpy.props.StringProperty(name="Prompt", description=_over("Prompt"), options={"SKIP_SAVE"})
    checkpoint: bpy.props.StringProperty(
        name="Checkpoint", description=_over("Checkpoint"), subtype="DIR_PATH", options={"SKIP_SAVE"},
    )
    frame_start: bpy.props.IntProperty(
        name="Start Frame", description=_over("Start Frame"), default=1, options={"SKIP_SAVE"},
    )
    frame_end: bpy.props.IntProperty(
        name="End Frame", description=_over("End Frame"), default=250, options={"SKIP_SAVE"},
    )
    seed: bpy.props.IntProperty(
        name="Seed", description=_over("Seed"), default=0, min=0, options={"SKIP_SAVE"},
    )
    warmup_steps: bpy.props.IntProperty(
        name="Warm-up Steps", description=_over("Warm-up Steps"), default=2000, min=1,
        options={"SKIP_SAVE"},
    )
    refine_steps: bpy.props.IntProperty(
        name="Refine Steps", description=_over("Refine Steps"), default=3000, min=0,
        options={"SKIP_SAVE"},
    )
    max_bones: bpy.props.IntProperty(
        name="Max Bones", description=_over("Max Bones"), default=0, min=0, options={"SKIP_SAVE"},
    )
    solve_skin: bpy.props.BoolProperty(
        name="Skin from Motion", description=_over("Skin from Motion"), default=True,
        options={"SKIP_SAVE"},
    )
    grounded: bpy.props.BoolProperty(
        name="Grounded", description=_over("Grounded"), default=True, options={"SKIP_SAVE"},
    )
    config_json: bpy.props.StringProperty(
        name="Advanced Config", description=_over("Advanced Config"), options={"HIDDEN", "SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context):
        return operator_options.poll_active_mesh(
            cls, context, "Select the mesh to rig (make it the active object)", "Rig From Motion"
        )

    def resolved_options(self, context, objects=None):
        """The options this run uses, as a dict of `_OPTIONS` plus
        "frame_start", "frame_end" and "camera" (an object name, "" for the
        scene camera), by the rule above. `objects`: the meshes rigged
        (default `rig_selection`), whose animation gives the default range."""
        settings = scene_settings(context)
        given = self.properties.is_property_set
        out = operator_options.resolve(self, settings, _OPTIONS)
        if given("camera") or settings is None:
            out["camera"] = self.camera.strip()
        else:
            out["camera"] = settings.camera.name if settings.camera is not None else ""
        # The action that moves the meshes gives the default range (a glTF
        # import keeps the scene's 1-250 however short its clip); a mesh
        # cache or a driver-only rig has no action, so the scene's range.
        if settings is None or settings.use_animation_range:
            scene = context.scene
            if objects is None:
                active = context.active_object
                objects = rig_selection(context) if active is not None and active.type == "MESH" else []
            found = animation_range_of(objects)
            start, end = found if found is not None else (scene.frame_start, scene.frame_end)
        else:
            start, end = settings.frame_start, settings.frame_end
        out["frame_start"] = int(self.frame_start if given("frame_start") else start)
        out["frame_end"] = int(self.frame_end if given("frame_end") else end)
        if not given("clips") and (given("frame_start") or given("frame_end")):
            out["clips"] = "TIMELINE"
        return out

    def prepare(self, context):
        objects = rig_selection(context)
        scene = context.scene
        opts = self.resolved_options(context, objects)
        source = opts["source"]
        start, end = opts["frame_start"], opts["frame_end"]
        # Every clip (the default): each action moving the meshes, played
        # alone over its own range (motion_clips); none found (a mesh
        # cache, drivers): the timeline over the frame range, as TIMELINE.
        clips = []
        if source == "EXAMPLE" and opts["clips"] == "ALL":
            clips = motion_clips.find_clips(objects)
        timeline = source == "EXAMPLE" and not clips
        if timeline and end <= start:
            raise ValueError(
                f"frame range {start}..{end} has fewer than 2 frames; motion needs at least 2"
            )
        preferred, max_frames = rig_settings(context)
        if timeline and end - start + 1 > max_frames:
            raise ValueError(
                f"frame range {start}..{end} has {end - start + 1} frames, more than Max Frames "
                f"({max_frames}) in Limber's preferences; shorten the range or raise Max Frames"
            )
        config = {
            **preferred,
            "seed": int(opts["seed"]),
            "warmup_steps_per_motion": int(opts["warmup_steps"]),
            "refine_steps": int(opts["refine_steps"]),
            "max_bones": int(opts["max_bones"]),
            "solve_skin_weights": bool(opts["solve_skin"]),
        }
        config.update(operator_options.advanced_config(opts["config_json"]))
        self._warnings = []
        self._left_out = []
        self._clips = None
        self._span = f"frames {start}..{end}"
        samples = None
        if clips:
            # The core takes one example motion through this binding: the
            # clips' frames go in one after another and the fitted action is
            # cut back into one action per clip (finish). The fit treats
            # example frames independently (no temporal term unless
            # example_physics), so that is the fit of one motion per clip
            # but for the warm-up's length, which the core scales by the
            # motions it is given: scaled here as it would be.
            config["warmup_steps_per_motion"] = _warmup_steps(config, len(clips))
            rests, samples = self._sample_clips(objects, clips, max_frames, context)
        else:
            rest_frame = start if source == "EXAMPLE" else scene.frame_current
            rests = read_rest_meshes(objects, context, rest_frame)
            _check_rests(objects, rests)
        if timeline:
            muted = muted_motion_warning_for(objects)
            if muted is not None:
                self.report({"WARNING"}, muted)
                self._warnings.append(muted)
            samples = scene_read.sample_meshes(objects, start, end, context)
        # One mesh whose world matrix stays put is rigged in its own object
        # space, as it always was; several meshes, or one that its parent
        # (a bone, an animated object) carries around, in world space.
        world = len(objects) > 1 or (
            samples is not None and not _fixed_matrix(samples[0]["world_from_object"])
        )
        if world:
            inputs = self._world_inputs(objects, rests, samples, start, end)
        else:
            obj, rest = objects[0], rests[0]
            inputs = {"positions": rest["positions"], "triangles": rest["triangles"], "name": obj.name}
            up = object_up(obj)
            if up is not None:
                inputs["up"] = up
            if samples is not None:
                inputs["frames"] = samples[0]["positions"]
            self._parts = None
            # Taken last, after reading and sampling restored the scene.
            self.source_guard = result_copy.SourceGuard(obj)
            self._rest = rest["positions"]
            self._world_from_mesh = np.array([list(row) for row in obj.matrix_world], dtype=np.float32)
        inputs.update({
            "fps": scene.render.fps / scene.render.fps_base,
            "grounded": bool(opts["grounded"]),
            "config": config,
        })
        if source == "VIDEO":
            masks, grey = read_video(bpy.path.abspath(opts["video_dir"]), bool(opts["video_shaded"]))
            camera = self._camera_object(context, opts["camera"])
            cam = camera_json(camera, scene)
            inputs["video"] = masks
            inputs["camera"] = cam
            inputs["fps"] = cam["fps"]
            inputs["world_from_mesh"] = self._world_from_mesh
            if grey is not None:
                inputs["video_grey"] = grey
        elif source == "SCORE":
            prompt = opts["prompt"].strip()
            if not prompt:
                raise ValueError("give a prompt describing the motion to distil")
            from ..providers import modelscope_t2v

            inputs["score"] = modelscope_t2v.ModelScopeScore(bpy.path.abspath(opts["checkpoint"]))
            inputs["score_name"] = "modelscope-t2v"
            inputs["prompts"] = [prompt]
        self._frame_start = start if source == "EXAMPLE" else scene.frame_start
        self._frame_range = (start, end)
        return inputs

    def _sample_clips(self, objects, clips, max_frames, context):
        """(rests, samples) of `objects` over every clip in `clips`
        (`motion_clips.find_clips`), each played alone: the rest read while
        the first clip plays, at its first frame; the samples one dict per
        object as `scene_read.sample_meshes` gives, the clips' frames one
        after another (`motion_clips.allot` frames of each, evenly spaced
        over its range). Records the clips for the write-back (`_clips`).
        The holders' actions, tracks and the frame are restored after."""
        scene = context.scene
        scene_fps = scene.render.fps / scene.render.fps_base
        counts = motion_clips.allot(
            [motion_clips.clip_keys(clip) for clip in clips],
            total=min(motion_clips.TOTAL_FRAMES, max_frames),
        )
        per_clip = []
        with motion_clips.playing(objects, clips, scene) as play:
            play(clips[0])
            rests = read_rest_meshes(objects, context, math.floor(clips[0]["frame_start"]))
            _check_rests(objects, rests)
            for clip, count in zip(clips, counts):
                play(clip)
                frames = motion_clips.clip_frames(clip, count)
                per_clip.append(scene_read.sample_meshes_at(objects, frames, context))
        self._clips = []
        for clip, count in zip(clips, counts):
            span = clip["frame_end"] - clip["frame_start"]
            self._clips.append({
                "name": clip["name"],
                "actions": clip["actions"],
                "frame_range": [clip["frame_start"], clip["frame_end"]],
                "frames": count,
                # The frames' spacing as a frame rate: the action's keys land
                # on the sampled frames (scene_write's frames_axis).
                "fps": scene_fps * (count - 1) / span if count > 1 and span > 0 else scene_fps,
            })
        samples = [
            {
                key: np.ascontiguousarray(np.concatenate([clip[i][key] for clip in per_clip]))
                for key in ("positions", "world_from_object")
            }
            for i in range(len(objects))
        ]
        self._span = f"any of the {len(clips)} clips" if len(clips) > 1 else f"clip '{clips[0]['name']}'"
        return rests, samples

    def _world_inputs(self, objects, rests, samples, start, end):
        """The core's mesh (and frames) of `objects` merged in world space,
        vertices concatenated in their order, up world +Z; objects that never
        move over the frames are left out (all of them kept when none moves:
        the core then says the motion never moves the mesh). Records the parts
        for the write-back."""
        rest_world = [scene_read.to_world(r["positions"], r["world_from_object"]) for r in rests]
        keep = list(range(len(objects)))
        frames = None
        if samples is not None:
            for obj, rest, sample in zip(objects, rests, samples):
                if sample["positions"].shape[1] != rest["positions"].shape[0]:
                    raise ValueError(
                        f"'{obj.name}' has {sample['positions'].shape[1]} vertices in the frames "
                        f"but {rest['positions'].shape[0]} at rest; apply or disable the "
                        "modifiers that change its vertex count"
                    )
            frames = [scene_read.to_world(s["positions"], s["world_from_object"]) for s in samples]
            tolerance = STILL_FRACTION * max(_diagonal(np.concatenate(rest_world)), 1e-6)
            moving = [i for i in keep if _moves(frames[i], tolerance)]
            if moving and len(moving) < len(keep):
                still = [objects[i] for i in keep if i not in moving]
                keep = moving
                why = f"its vertices never move over {self._span}"
                self._left_out = [{"object": obj.name, "why": why} for obj in still]
                message = (
                    f"left out {_names(still)}: {'its' if len(still) == 1 else 'their'} vertices "
                    f"never move over {self._span}, so the motion says nothing of "
                    f"{'its' if len(still) == 1 else 'their'} joints"
                )
                self.report({"WARNING"}, message)
                self._warnings.append(message)
        parts, triangles, first = [], [], 0
        for i in keep:
            count = rest_world[i].shape[0]
            tris = rests[i]["triangles"].astype(np.int64)
            if np.linalg.det(rests[i]["world_from_object"][:3, :3].astype(np.float64)) < 0.0:
                tris = tris[:, ::-1]  # a mirroring placement turns the faces inside out
            triangles.append(tris + first)
            parts.append({
                "name": objects[i].name,
                "rest": rests[i]["positions"],
                "world_from_object": rests[i]["world_from_object"],
                "first": first,
                "count": count,
            })
            first += count
        inputs = {
            "positions": np.ascontiguousarray(np.concatenate([rest_world[i] for i in keep])),
            "triangles": np.ascontiguousarray(np.concatenate(triangles), dtype=np.uint32),
            "name": objects[keep[0]].name,
            "up": np.array([0.0, 0.0, 1.0], dtype=np.float32),
        }
        if frames is not None:
            inputs["frames"] = np.ascontiguousarray(np.concatenate([frames[i] for i in keep], axis=1))
        self._parts = parts
        # Taken last, after reading and sampling restored the scene.
        self.source_guard = result_copy.SourceGuards([objects[i] for i in keep])
        self._world_from_mesh = np.eye(4, dtype=np.float32)
        return inputs

    def _camera_object(self, context, name):
        camera = bpy.data.objects.get(name) if name else context.scene.camera
        if camera is None:
            raise ValueError(
                "no camera for the video: name the camera object that filmed it, or set a scene camera"
            )
        if camera.type != "CAMERA":
            raise ValueError(f"'{camera.name}' is a {camera.type.lower()}, not a camera")
        return camera

    def compute(self, inputs, job):
        return native.core().rig_from_motion(job=job, **inputs)

    def finish(self, context, result):
        payload, report = result
        warnings = getattr(self, "_warnings", [])
        if warnings:
            report["warnings"] = [*warnings, *report.get("warnings", [])]
        clips = getattr(self, "_clips", None)
        if clips:
            payload["actions"] = _clip_actions(payload.get("actions", []), clips)
            report["clips"] = [{k: v for k, v in clip.items() if k != "fps"} for clip in clips]
        else:
            for action in payload.get("actions", []):
                action["frame_start"] = int(self._frame_start)
        if getattr(self, "_parts", None) is not None:
            return self._finish_world(context, payload, report)

        def write(target):
            writable = result_copy.name_payload(payload, target)
            return scene_write.write_character(context, target, writable)

        source, target, _ = result_copy.write_onto_copy(
            context, self.source_guard, self._rest, write, report
        )
        return (
            f"Limber rigged '{source.name}' as '{target.name}': {report['bones']} bones from "
            f"{report['frames']} frames, {_quality(report)}{_clips_text(clips)}"
        )

    def _finish_world(self, context, payload, report):
        """A world-space result onto a copy of each rigged object: one new
        armature at the world origin (the payload is in world space), each
        copy at its object's rest world matrix with its own rows of the skin
        as vertex groups and an Armature modifier on that armature, parented
        to it (object parent: the skin alone moves it)."""
        parts = self._parts
        skin = payload["skin"]
        bone_names = list(payload["armature"]["bone_names"])

        def rows(part):
            block = slice(part["first"], part["first"] + part["count"])
            return {"indices": skin["indices"][block], "weights": skin["weights"][block]}

        def write(copies):
            primary, others = copies[0], copies[1:]
            # Checked before anything is written (write_character checks the primary's).
            plans = [
                scene_write.skin.check_skin(rows(part), copy.data, copy, bone_names)
                for part, copy in zip(parts[1:], others)
            ]

            def bind_others(context, target, created, rollback):
                arm_obj = bpy.data.objects[created["armature_object"]]
                groups = {}
                for copy, plan in zip(others, plans):
                    old_parent, old_inverse = copy.parent, copy.matrix_parent_inverse.copy()

                    def unparent(copy=copy, parent=old_parent, inverse=old_inverse):
                        copy.parent = parent
                        copy.matrix_parent_inverse = inverse

                    rollback.add(f"unparent {copy.name}", unparent)
                    copy.parent = arm_obj
                    copy.parent_type = "OBJECT"
                    copy.matrix_parent_inverse = arm_obj.matrix_world.inverted()
                    groups[copy.name] = scene_write.skin.write_weights(
                        context, copy, bone_names, plan, rollback
                    )
                    scene_write.armature.add_armature_modifier(copy, arm_obj, rollback)
                return {"meshes": [target.name, *groups]}

            writable = result_copy.name_payload(
                {"armature": payload["armature"], "skin": rows(parts[0]),
                 "actions": payload["actions"]},
                primary,
            )
            created = scene_write.write_character(
                context, primary, writable, extra_writers=(bind_others,)
            )
            # The copies were made at the origin, where the armature goes;
            # each now takes its object's rest placement under it.
            for part, copy in zip(parts, copies):
                copy.matrix_world = Matrix(part["world_from_object"].tolist())
            return created

        left_out = getattr(self, "_left_out", [])
        sources, copies, created = result_copy.write_onto_copies(
            context, self.source_guard, [part["rest"] for part in parts], write, report,
            matrices=[Matrix.Identity(4) for _ in parts], record={"left_out": left_out},
        )
        text = (
            f"Limber rigged {_names(sources)} as {_names(copies)} on the new armature "
            f"'{created['armature_object']}': {report['bones']} bones from {report['frames']} "
            f"frames, {_quality(report)}{_clips_text(getattr(self, '_clips', None))}"
        )
        if left_out:
            text += (
                f"; left out, never moving over {self._span}: "
                + ", ".join(f"'{item['object']}'" for item in left_out)
            )
        return text


def _check_rests(objects, rests):
    for obj, rest in zip(objects, rests):
        vertex_count = len(obj.data.vertices)
        if rest["positions"].shape[0] != vertex_count:
            raise ValueError(
                f"'{obj.name}': its modifiers change the vertex count ({vertex_count} -> "
                f"{rest['positions'].shape[0]}); apply or disable them first"
            )


def _warmup_steps(config, motions):
    """The warm-up steps per motion that give one concatenated motion the
    warm-up the core gives `motions` motions: the per-motion steps times
    their number, capped at ``warmup_steps_max`` where the core has one."""
    steps = int(config["warmup_steps_per_motion"]) * motions
    cap = config.get("warmup_steps_max")
    if cap is None:
        cap = native.core().rig_from_motion_defaults().get("warmup_steps_max")
    return steps if cap is None else min(steps, int(cap))


def _clip_actions(actions, clips):
    """The core's one action over every clip's frames, cut into one action
    per clip (`_clips`): named after the clip, at its own first frame, keyed
    at the frames it was sampled at. Anything else than one action over all
    the clips' frames is left as it is (the writer checks it, after the
    source guard)."""
    if len(actions) != 1:
        return actions
    (whole,) = actions
    channels = [
        key for key in ("rotation_quaternion", "location", "scale") if whole.get(key) is not None
    ]
    total = sum(clip["frames"] for clip in clips)
    if not channels or any(len(whole[key]) != total for key in channels):
        return actions
    out, first = [], 0
    for clip in clips:
        count = clip["frames"]
        spec = {"name": clip["name"], "fps": clip["fps"], "frame_start": clip["frame_range"][0]}
        for key in channels:
            spec[key] = np.ascontiguousarray(whole[key][first:first + count])
        out.append(spec)
        first += count
    return out


def _clips_text(clips):
    """The report's list of the clips learnt from ("" for the timeline)."""
    if not clips:
        return ""
    return "; clips: " + ", ".join(f"'{clip['name']}' ({clip['frames']} frames)" for clip in clips)


def _quality(report):
    """The report's measure of the fit, as words."""
    rmse = (report.get("fit_rmse_percent_diagonal") or [None])[0]
    iou = (report.get("video_iou_final") or [None])[0]
    if rmse is not None:
        return f"fit RMSE {rmse:.2f}% of the diagonal"
    if iou is not None:
        return f"silhouette IoU {iou:.3f}"
    return f"motion from {report['sources'][0]}"


def object_up(obj):
    """The world's up (+Z) as a unit direction in `obj`'s object space, as
    float32[3]: where the core's ground, gravity and SDS cameras look for
    up. None when the object's matrix is singular (up unknown)."""
    linear = obj.matrix_world.to_3x3()
    if abs(linear.determinant()) < 1e-12:
        return None
    up = linear.inverted() @ Vector((0.0, 0.0, 1.0))
    if up.length < 1e-12:
        return None
    up.normalize()
    return np.array(up, dtype=np.float32)


def read_rest_mesh(obj, context, frame):
    """`scene_read.read_mesh` of `obj` at `frame` in its rest shape: every
    armature deforming it in its rest position and only the shape-key basis
    showing, other modifiers as they are (so a static Displace or Lattice is
    in the rest as it is in every sampled frame, and a mesh cache gives its
    frame). As `limber rig` takes a glTF skin's rest pose: a posed first
    frame would put limbs off their mirror images, which Eq. 14 and the
    .L/.R names need. The scene is restored afterwards. Its
    "world_from_object" is the object's evaluated world matrix at rest (see
    `read_rest_meshes`)."""
    return read_rest_meshes([obj], context, frame)[0]


def _rest_armatures(obj):
    """The armature data blocks put in their rest position for `obj`'s rest:
    those of its Armature modifiers and of every armature among its parents
    (a child of a bone, or of an object under one, stands at the bone's rest)."""
    armatures = {m.object.data for m in obj.modifiers if m.type == "ARMATURE" and m.object is not None}
    parent = obj.parent
    while parent is not None:
        if parent.type == "ARMATURE":
            armatures.add(parent.data)
        parent = parent.parent
    return armatures


def read_rest_meshes(objects, context, frame):
    """`read_rest_mesh` of several objects, read at one frame change: every
    armature deforming or carrying any of them in its rest position and only
    each object's shape-key basis showing. One `scene_read.read_mesh` dict
    per object, in order, whose "world_from_object" f32[4,4] is the
    object's evaluated world matrix at rest (a child of a bone at the bone's
    rest). The scene is restored afterwards."""
    scene = context.scene
    armatures = {}
    for obj in objects:
        for data in _rest_armatures(obj):
            armatures.setdefault(data.as_pointer(), data)
    saved_pose = [(data, data.pose_position) for data in armatures.values()]
    saved_keys = [(obj, obj.show_only_shape_key, obj.active_shape_key_index) for obj in objects]
    saved_frame, saved_subframe = scene.frame_current, scene.frame_subframe
    try:
        for data, _ in saved_pose:
            data.pose_position = "REST"
        for obj in objects:
            if obj.data.shape_keys is not None:
                obj.show_only_shape_key = True
                obj.active_shape_key_index = 0
        scene.frame_set(frame)
        depsgraph = context.evaluated_depsgraph_get()
        out = []
        for obj in objects:
            rest = scene_read.read_mesh(obj, depsgraph)
            rest["world_from_object"] = np.ascontiguousarray(
                np.array(obj.evaluated_get(depsgraph).matrix_world, dtype=np.float32)
            )
            out.append(rest)
        return out
    finally:
        for data, position in saved_pose:
            data.pose_position = position
        for obj, only, index in saved_keys:
            obj.show_only_shape_key, obj.active_shape_key_index = only, index
        scene.frame_set(saved_frame, subframe=saved_subframe)


def rig_selection(context):
    """The mesh objects one run rigs: the active mesh first, then every other
    selected mesh by name (non-mesh objects in the selection are ignored).
    ValueError when the active object is no mesh."""
    active = context.active_object
    if active is None or active.type != "MESH":
        raise ValueError("select the mesh to rig (make it the active object)")
    view_layer = context.view_layer
    others = sorted(
        (
            obj for obj in view_layer.objects
            if obj.type == "MESH" and obj != active and obj.select_get(view_layer=view_layer)
        ),
        key=lambda obj: obj.name,
    )
    return [active, *others]


# Below this fraction of the selection's rest diagonal an object's largest
# displacement over the frames counts as none (the core's own still check
# uses the same fraction of the diagonal).
STILL_FRACTION = 1e-5


def _diagonal(points):
    if points.shape[0] == 0:
        return 0.0
    return float(np.linalg.norm(points.max(axis=0).astype(np.float64) - points.min(axis=0)))


def _moves(frames, tolerance):
    """Whether world-space `frames` f32[F,V,3] move any vertex by more than
    `tolerance` away from the first frame."""
    if frames.shape[0] < 2 or frames.shape[1] == 0:
        return False
    return float(np.abs(frames[1:] - frames[:1]).max()) > tolerance


def _fixed_matrix(matrices):
    """Whether the per-frame world matrices f32[F,4,4] are all the first (up
    to float32 rounding of its largest entry)."""
    tolerance = 1e-6 * max(1.0, float(np.abs(matrices[0]).max()))
    return bool(np.abs(matrices - matrices[:1]).max() <= tolerance)


def _names(objects):
    return ", ".join(f"'{obj.name}'" for obj in objects)


def _motion_holders(obj):
    """The data blocks whose animation moves `obj`, in the order
    `_animation_range` looks at them: armatures deforming it (modifier or
    parent), its shape keys, the object itself."""
    return motion_clips.motion_holders(obj)


def muted_motion_tracks(obj):
    """[(holder name, [muted track names])] of the NLA tracks that would move
    `obj` but are muted (a track with at least one strip holding an action):
    the sampled frames do not play them. Blender's glTF importer leaves
    every clip but the active one in such tracks, and with no active action
    all of them."""
    found = []
    if obj is None or obj.type != "MESH":
        return found
    seen = set()
    for holder in _motion_holders(obj):
        key = holder.as_pointer()
        if key in seen:
            continue
        seen.add(key)
        data = getattr(holder, "animation_data", None)
        if data is None:
            continue
        names = [
            track.name
            for track in data.nla_tracks
            if track.mute and any(s.action is not None for s in track.strips)
        ]
        if names:
            label = f"{obj.name} shape keys" if isinstance(holder, bpy.types.Key) else holder.name
            found.append((label, names))
    return found


def _plays_motion(obj):
    """Whether some holder of `obj` has an active action or an unmuted NLA
    strip with an action (what the sampled frames play)."""
    for holder in _motion_holders(obj):
        data = getattr(holder, "animation_data", None)
        if data is None:
            continue
        if data.action is not None:
            return True
        for track in data.nla_tracks:
            if not track.mute and any(not s.mute and s.action is not None for s in track.strips):
                return True
    return False


def muted_motion_warning(obj):
    """The warning for `obj`'s muted motion tracks (`muted_motion_tracks`),
    naming them, or None when it has none. When nothing unmuted plays, the
    motion sampled is only what drivers or modifiers make (often none: a
    still mesh fits a trivial rig), and the message says so."""
    muted = muted_motion_tracks(obj)
    if not muted:
        return None
    named = "; ".join(
        f"'{holder}': " + ", ".join(f"'{name}'" for name in names) for holder, names in muted
    )
    if _plays_motion(obj):
        return (
            f"muted NLA tracks are not sampled ({named}); only the active action and unmuted "
            "tracks give the motion: unmute a track to learn from it"
        )
    return (
        f"'{obj.name}' is moved only by muted NLA tracks ({named}): the sampled frames do not "
        "play them, so the rig would learn from a still mesh; unmute the track (or make its "
        "action the active one) and run again"
    )


def muted_motion_warning_for(objects):
    """`muted_motion_warning` of several objects rigged together: one warning
    naming every muted track that would move any of them (each holder once:
    parts of one character share its armature), or None when none has any.
    Objects that only muted tracks move are named; they stand still in the
    sampled frames (and are left out as such)."""
    objects = list(objects)
    if len(objects) == 1:
        return muted_motion_warning(objects[0])
    found = {}
    for obj in objects:
        for holder, names in muted_motion_tracks(obj):
            found.setdefault(holder, names)
    if not found:
        return None
    named = "; ".join(
        f"'{holder}': " + ", ".join(f"'{name}'" for name in names) for holder, names in found.items()
    )
    still = [obj for obj in objects if muted_motion_tracks(obj) and not _plays_motion(obj)]
    if not still:
        return (
            f"muted NLA tracks are not sampled ({named}); only the active action and unmuted "
            "tracks give the motion: unmute a track to learn from it"
        )
    return (
        f"{_names(still)} {'is' if len(still) == 1 else 'are'} moved only by muted NLA tracks "
        f"({named}): the sampled frames do not play them; unmute the track (or make its action "
        "the active one) and run again"
    )


def animation_range_of(objects):
    """(start, end) frames covering the animation of every object in
    `objects` (each as `_animation_range`), None when no action moves any."""
    spans = [span for span in (_animation_range(obj) for obj in objects) if span is not None]
    if not spans:
        return None
    return min(s[0] for s in spans), max(s[1] for s in spans)


def _animation_range(obj):
    """(start, end) frames of the animation moving `obj`: of its armature's,
    its shape keys' or its own animation data, the first that has any, over
    the active action and the unmuted NLA strips together; None when no
    action moves it."""
    if obj is None or obj.type != "MESH":
        return None
    for holder in _motion_holders(obj):
        data = getattr(holder, "animation_data", None)
        if data is None:
            continue
        spans = []
        if data.action is not None:
            spans.append(tuple(data.action.frame_range))
        for track in data.nla_tracks:
            if track.mute:
                continue
            spans.extend((s.frame_start, s.frame_end) for s in track.strips if not s.mute)
        if spans:
            start, end = min(s[0] for s in spans), max(s[1] for s in spans)
            if end > start:
                return int(math.floor(start)), int(math.ceil(end))
    return None


def camera_json(camera, scene):
    """camera.json (DESIGN.md section 3) of a Blender camera object as a dict:
    its type, lens, sensor, fit, ortho scale, the render resolution (with the
    percentage applied), its matrix_world rows without scale, clip start and
    the scene's fps."""
    data = camera.data
    if data.type not in {"PERSP", "ORTHO"}:
        raise ValueError(f"camera '{camera.name}' is {data.type}; use a perspective or orthographic camera")
    render = scene.render
    pct = render.resolution_percentage / 100.0
    world = camera.matrix_world.normalized()
    out = {
        "type": data.type,
        "lens_mm": float(data.lens),
        "sensor_width_mm": float(data.sensor_width),
        "sensor_height_mm": float(data.sensor_height),
        "sensor_fit": data.sensor_fit,
        "resolution": [int(render.resolution_x * pct), int(render.resolution_y * pct)],
        "world_from_camera": [[float(v) for v in row] for row in world],
        "clip_start": float(data.clip_start),
        "fps": render.fps / render.fps_base,
    }
    if data.type == "ORTHO":
        out["ortho_scale"] = float(data.ortho_scale)
    return out


def read_video(folder, shaded):
    """Masks f32[F,H,W] (the frames' alpha) and, when ``shaded``, grey
    f32[F,H,W] (mean RGB as stored, i.e. display values) of the
    ``frame_NNNN.*`` images in ``folder``, row 0 at the top."""
    if not folder or not os.path.isdir(folder):
        raise ValueError(f"video folder '{folder}' does not exist; choose the folder of frame_0000.png, ...")
    names = sorted(
        n for n in os.listdir(folder)
        if n.startswith("frame_") and n.lower().endswith((".png", ".exr", ".jpg", ".jpeg"))
    )
    if len(names) < 2:
        raise ValueError(f"'{folder}' has {len(names)} frame_NNNN image(s); a video needs at least 2")
    masks, greys, size = [], [], None
    for name in names:
        image = bpy.data.images.load(os.path.join(folder, name), check_existing=False)
        try:
            w, h = image.size
            if size is None:
                size = (w, h)
            elif (w, h) != size:
                raise ValueError(f"{name} is {w}x{h} but the first frame is {size[0]}x{size[1]}")
            buf = np.empty(w * h * 4, dtype=np.float32)
            image.pixels.foreach_get(buf)
            # Blender stores rows bottom first; the core wants row 0 on top.
            rgba = buf.reshape(h, w, 4)[::-1]
            if image.channels < 4 or image.alpha_mode == "NONE":
                raise ValueError(f"{name} has no alpha channel; the video path needs alpha as the mask")
            masks.append(np.ascontiguousarray(rgba[:, :, 3]))
            if shaded:
                greys.append(np.ascontiguousarray(rgba[:, :, :3].mean(axis=2)))
        finally:
            bpy.data.images.remove(image)
    masks = np.stack(masks).astype(np.float32)
    grey = np.stack(greys).astype(np.float32) if shaded else None
    return masks, grey


property_groups = (LIMBER_PG_rig_settings,)
classes = property_groups + (LIMBER_OT_rig_from_motion,)


def register_scene_settings():
    bpy.types.Scene.limber_rig = bpy.props.PointerProperty(type=LIMBER_PG_rig_settings)


def unregister_scene_settings():
    del bpy.types.Scene.limber_rig
