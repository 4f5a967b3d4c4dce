"""Shared set-up of the pytest suite (bpy 5.0.1, Python 3.11).

The suite tests the product the way a user gets it: the extension zip that
``make extension`` built (this file builds nothing) is installed into a
scratch Blender profile and enabled like any extension; its bundled wheel
provides ``limber_core``.

``BLENDER_USER_RESOURCES`` must be set before the first ``import bpy`` (bpy
reads it once at start-up), so it is set when this file is imported, before
pytest collects any test module; the zip is installed in
``pytest_sessionstart``, also before collection, so test modules may
``import limber_core`` at their top.
"""

import os
import pathlib
import shutil
import sys
import tempfile

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
EXTENSION_DIR = pathlib.Path(os.environ.get("LIMBER_EXTENSION_DIR", REPO / "build" / "extension"))
ADDON_MODULE = "bl_ext.user_default.limber"

_PROFILE = pathlib.Path(tempfile.mkdtemp(prefix="limber-test-profile-"))
os.environ["BLENDER_USER_RESOURCES"] = str(_PROFILE)
if "bpy" in sys.modules:  # pragma: no cover - only if a plugin imported bpy first
    raise RuntimeError("bpy was imported before tests/conftest.py could set BLENDER_USER_RESOURCES")

sys.path.insert(0, str(REPO / ".ci"))
import with_extension  # noqa: E402  (.ci/with_extension.py: zip lookup and install)

_INSTALL = {"zip": None, "error": None}


def pytest_sessionstart(session):
    try:
        zip_path = with_extension.find_zip(EXTENSION_DIR)
    except SystemExit as error:  # find_zip exits with a message
        _INSTALL["error"] = str(error)
        return
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    with_extension.install(zip_path)
    _INSTALL["zip"] = zip_path


def pytest_unconfigure(config):
    shutil.rmtree(_PROFILE, ignore_errors=True)


@pytest.fixture(scope="session")
def extension_zip():
    """The installed extension zip (the session installed it before collection)."""
    if _INSTALL["zip"] is None:
        pytest.fail(f"the Limber extension is not built: {_INSTALL['error']} (run `make extension`)")
    return _INSTALL["zip"]


@pytest.fixture(scope="session")
def profile_dir():
    return _PROFILE


def enable_addon():
    """Enables the installed extension (again: factory settings disable add-ons)
    and returns its module."""
    import importlib

    import addon_utils
    import bpy

    if ADDON_MODULE not in bpy.context.preferences.addons:
        addon_utils.enable(ADDON_MODULE, default_set=True)
    if ADDON_MODULE not in bpy.context.preferences.addons:
        pytest.fail(f"{ADDON_MODULE} would not enable")
    return importlib.import_module(ADDON_MODULE)


@pytest.fixture
def addon(extension_zip):
    """Factory settings (empty scene), then the extension enabled."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return enable_addon()
