"""The native module (``limber_core``, from the extension's bundled wheel):
loaded once, and when it cannot be, a message a user can act on.

Blender installs an extension's wheels into the extensions' shared
site-packages when the add-on is enabled, and only the wheel of the
platforms the manifest lists. So ``import limber_core`` fails when the
extension zip was built for another platform (or Python), when the wheel
was not unpacked, or when its library needs a newer system than this one
(a glibc too old on Linux, a macOS too old): an ``ImportError`` that would
otherwise reach the user as a traceback from whatever operator touched it
first. A module that imports but lacks what this add-on calls (a wheel of
another Limber version left in site-packages) is as unusable.

Contract:

- `problem()` is None when the module loads and has every name in
  `REQUIRED`; otherwise one sentence: what is wrong and how to fix it
  (reinstall the extension built for this platform). Cached: poll functions
  and panels call it on every redraw; `reset()` forgets the cached answer
  (tests, or after the user fixed the install in the same session).
- `core()` is the module, or raises `NativeModuleError` with that sentence.

The add-on registers without the module (it is imported lazily), so the
Limber tab, the operators' poll messages and the Preferences can say what
is wrong instead of the extension failing to enable.
"""

import platform
import sys

# What the add-on calls on the module; one missing means a mismatched wheel.
REQUIRED = ("Job", "Cancelled", "InputError", "rig_from_motion", "rig_from_motion_defaults")

_UNSET = object()
_state = {"module": _UNSET, "problem": None}


class NativeModuleError(RuntimeError):
    """``limber_core`` cannot be used here; the message says how to fix it."""


def platform_name():
    """This machine as Blender's extension platforms name it (linux-x64,
    windows-x64, macos-arm64, ...), for the message."""
    machine = platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "arm64": "arm64", "aarch64": "arm64"}.get(machine, machine)
    system = {"linux": "linux", "win32": "windows", "darwin": "macos"}.get(sys.platform, sys.platform)
    return f"{system}-{arch}"


def _fix():
    return (
        f"Reinstall the Limber extension built for this platform ({platform_name()}, "
        f"Python {sys.version_info.major}.{sys.version_info.minor}) from Preferences > "
        "Get Extensions or Install from Disk, then restart Blender"
    )


def _load():
    try:
        import limber_core
    except Exception as error:  # ImportError, OSError from the loader: never a traceback
        return None, f"Limber's native module (limber_core) could not be loaded: {error}. {_fix()}."
    missing = [name for name in REQUIRED if not hasattr(limber_core, name)]
    if missing:
        where = getattr(limber_core, "__file__", None) or "an unknown location"
        return None, (
            f"Limber's native module at {where} is from another Limber version "
            f"(it lacks {', '.join(missing)}). {_fix()}."
        )
    return limber_core, None


def _ensure():
    if _state["module"] is _UNSET:
        _state["module"], _state["problem"] = _load()
    return _state["module"], _state["problem"]


def problem():
    """None when ``limber_core`` is usable, else what is wrong and how to fix it."""
    return _ensure()[1]


def core():
    """The ``limber_core`` module; raises `NativeModuleError` (the `problem()`
    sentence) where it cannot be used."""
    module, message = _ensure()
    if module is None:
        raise NativeModuleError(message)
    return module


def reset():
    """Forgets the cached load result; the next call imports again."""
    _state["module"], _state["problem"] = _UNSET, None


def draw_problem(layout, message=None):
    """Draws `message` (default: `problem()`) as an error box in `layout`,
    wrapped into short labels (a panel does not wrap text). Returns True if
    it drew anything."""
    message = problem() if message is None else message
    if not message:
        return False
    box = layout.box()
    box.label(text="Limber cannot run here", icon="ERROR")
    for line in wrap(message):
        box.label(text=line)
    return True


def wrap(text, width=60):
    """`text` split at spaces into lines of at most `width` characters (a
    longer word stands on its own line)."""
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    if line:
        lines.append(line)
    return lines
