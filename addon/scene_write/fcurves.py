"""Slotted actions and their keyframes written in bulk, shared by the
armature's actions and the shape keys' animation."""

import bpy
import numpy as np

from .checks import PayloadError
from .compat import bpy_compat


def new_action(name, rollback):
    action = bpy.data.actions.new(name)
    rollback.remove_id(bpy.data.actions, action)
    if action.name != name:
        raise PayloadError(f"an action named '{name}' already exists; choose another name")
    return action


def fill_fcurves(action, slot, curves, frames_axis, interpolation):
    """Write keyframes in bulk: curves is [(data_path, index, group, values f32[F])]."""
    layer = action.layers.new("Layer")
    strip = layer.strips.new(type="KEYFRAME")
    channelbag = strip.channelbag(slot, ensure=True)
    groups = {}
    count = len(frames_axis)
    co = np.empty((count, 2), dtype=np.float32)
    co[:, 0] = frames_axis
    codes = np.full(count, interpolation, dtype=np.int32)
    for data_path, index, group, values in curves:
        fcurve = bpy_compat.new_fcurve(channelbag, data_path, index, group, groups)
        points = fcurve.keyframe_points
        points.add(count)
        co[:, 1] = values
        points.foreach_set("co", co.reshape(-1))
        points.foreach_set("interpolation", codes)
        fcurve.update()


def frames_axis(scene, fps, frame_start, count):
    scene_fps = scene.render.fps / scene.render.fps_base
    return (frame_start + np.arange(count, dtype=np.float64) * (scene_fps / fps)).astype(np.float32)
