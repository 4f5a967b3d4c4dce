"""`bpy_compat` for the modules of this package: the add-on's own as a
package sibling, or loaded by path when the package itself was loaded by
path outside the add-on (tests, benches, fixture scripts)."""

import os

try:
    from .. import bpy_compat
except ImportError:  # loaded by path, outside the add-on package
    import importlib.util as _importlib_util
    import sys as _sys

    _compat_name = "limber_addon_bpy_compat"
    bpy_compat = _sys.modules.get(_compat_name)
    if bpy_compat is None:
        _spec = _importlib_util.spec_from_file_location(
            _compat_name,
            os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bpy_compat.py"),
        )
        bpy_compat = _importlib_util.module_from_spec(_spec)
        _spec.loader.exec_module(bpy_compat)
        _sys.modules[_compat_name] = bpy_compat

__all__ = ["bpy_compat"]
