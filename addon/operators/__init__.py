"""Limber's operators, one module per job."""

import bpy

from . import animate_from_video, model_sheet, rig_from_motion, transfer_motion

_modules = (rig_from_motion, animate_from_video, transfer_motion, model_sheet)


def classes():
    return [cls for module in _modules for cls in module.classes]


def register():
    for cls in classes():
        bpy.utils.register_class(cls)
    rig_from_motion.register_scene_settings()
    animate_from_video.register_scene_settings()
    transfer_motion.register_scene_settings()
    model_sheet.register_scene_settings()


def unregister():
    model_sheet.unregister_scene_settings()
    transfer_motion.unregister_scene_settings()
    animate_from_video.unregister_scene_settings()
    rig_from_motion.unregister_scene_settings()
    for cls in reversed(classes()):
        bpy.utils.unregister_class(cls)
