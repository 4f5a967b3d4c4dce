"""Limber: motion, video and drawings into native Blender character data.

Registration only; every module is imported relatively so the extension
works under any repository name (``bl_ext.<repo>.limber``).
"""

from . import operators, panels, preferences

_modules = (preferences, operators, panels)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
