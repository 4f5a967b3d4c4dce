"""Limber's operators, one module per job."""

import bpy

from . import rig_from_motion, roundtrip

_modules = (roundtrip, rig_from_motion)


def classes():
    return [cls for module in _modules for cls in module.classes]


def register():
    for cls in classes():
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes()):
        bpy.utils.unregister_class(cls)
