"""Actions: armature animation per bone (rotation, location, scale), the
first assigned and the rest stashed on muted NLA tracks."""

import bpy
import numpy as np

from . import fcurves
from .checks import PayloadError, as_array, check_name
from .compat import bpy_compat


def check_action(spec, bone_names, what):
    if bone_names is None:
        raise PayloadError(f"{what}: needs an 'armature' in the same payload")
    count = len(bone_names)
    name = check_name(spec.get("name"), f"{what}.name")
    fps = float(spec.get("fps", 0.0))
    if not np.isfinite(fps) or fps <= 0.0:
        raise PayloadError(f"{what}.fps: must be a positive number of frames per second")
    channels = {}
    frames = None
    for channel, width in (("rotation_quaternion", 4), ("location", 3), ("scale", 3)):
        if channel not in spec or spec[channel] is None:
            continue
        array = as_array(spec[channel], np.float32, (None, count, width), f"{what}.{channel}")
        if frames is not None and array.shape[0] != frames:
            raise PayloadError(f"{what}.{channel}: {array.shape[0]} frames, others have {frames}")
        frames = array.shape[0]
        channels[channel] = array
    if not channels or frames == 0:
        raise PayloadError(f"{what}: give at least one frame of rotation_quaternion, location or scale")
    return {
        "name": name,
        "fps": fps,
        "frame_start": float(spec.get("frame_start", 1.0)),
        "channels": channels,
        "frames": frames,
    }


def write_actions(context, arm_obj, bone_names, actions, rollback):
    names = []
    linear = bpy_compat.interpolation_code("LINEAR")
    animation = arm_obj.animation_data_create()
    for position, spec in enumerate(actions):
        action = fcurves.new_action(spec["name"], rollback)
        slot = action.slots.new(id_type="OBJECT", name=arm_obj.name)
        frames = fcurves.frames_axis(context.scene, spec["fps"], spec["frame_start"], spec["frames"])
        curves = []
        for bone_index, bone in enumerate(bone_names):
            for channel, values in spec["channels"].items():
                path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{channel}'
                for component in range(values.shape[2]):
                    curves.append((path, component, bone, values[:, bone_index, component]))
        fcurves.fill_fcurves(action, slot, curves, frames, linear)
        action.use_frame_range = True
        action.frame_start = float(frames[0])
        action.frame_end = float(frames[-1]) if len(frames) > 1 else float(frames[0]) + 1.0
        action["limber_fps"] = spec["fps"]
        if position == 0:
            animation.action = action
            animation.action_slot = slot
        else:
            track = animation.nla_tracks.new()
            track.name = "[Action Stash]"
            track.mute = True
            nla_strip = track.strips.new(action.name, int(round(frames[0])), action)
            if hasattr(nla_strip, "action_slot"):
                nla_strip.action_slot = slot
        names.append(action.name)
    if arm_obj.data.bones:
        for pose_bone in arm_obj.pose.bones:
            pose_bone.rotation_mode = "QUATERNION"
    return names
