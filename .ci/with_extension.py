#!/usr/bin/env python3
"""Install the built Limber extension into a scratch Blender profile, enable
it the way a user would, then run one command of the add-on's ``batch.py``.

    .ci/with_extension.py --extension-dir build/extension -- demo --out out --fixture tests/fixtures/CesiumMan.glb

The profile is a temporary ``BLENDER_USER_RESOURCES`` (set before ``import
bpy``, which reads it at start-up), removed afterwards unless ``--keep``.
Exit status: the batch command's (0 on success).
"""

import argparse
import os
import pathlib
import platform
import shutil
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent


def platform_tag():
    machine = platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64", "arm64": "arm64"}.get(machine)
    system = {"linux": "linux", "darwin": "macos", "win32": "windows"}.get(sys.platform)
    return f"{system}-{arch}" if system and arch else None


def find_zip(extension_dir):
    """The zip for this platform (``--split-platforms`` names them
    ``limber-<version>-<platform>.zip``), else the only zip there."""
    zips = sorted(pathlib.Path(extension_dir).glob("limber-*.zip"))
    if not zips:
        sys.exit(f"with_extension: no limber-*.zip in {extension_dir}; run `make extension`")
    tag = platform_tag()
    mine = [z for z in zips if tag and z.stem.replace("_", "-").endswith(tag)]
    if mine:
        return mine[-1]
    if len(zips) == 1:
        return zips[0]
    sys.exit(f"with_extension: none of {[z.name for z in zips]} is for {tag}")


def install(zip_path):
    """Installs and enables the extension in the running bpy; returns its module."""
    import bpy  # first: addon_utils lives in Blender's bundled modules on bpy's path
    import addon_utils

    bpy.ops.extensions.package_install_files(
        filepath=str(zip_path), repo="user_default", enable_on_install=True
    )
    module_name = "bl_ext.user_default.limber"
    addon_utils.enable(module_name, default_set=True)
    if module_name not in bpy.context.preferences.addons:
        sys.exit(f"with_extension: {module_name} did not enable after installing {zip_path}")
    import importlib

    return importlib.import_module(module_name)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    rest = []
    if "--" in argv:
        cut = argv.index("--")
        argv, rest = argv[:cut], argv[cut + 1 :]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extension-dir", default=str(ROOT / "build" / "extension"))
    parser.add_argument("--keep", action="store_true", help="keep the scratch profile")
    args = parser.parse_args(argv)
    zip_path = find_zip(args.extension_dir).resolve()

    profile = pathlib.Path(tempfile.mkdtemp(prefix="limber-profile-"))
    os.environ["BLENDER_USER_RESOURCES"] = str(profile)
    try:
        install(zip_path)
        from bl_ext.user_default.limber import batch

        return batch.main(rest)
    finally:
        if not args.keep:
            shutil.rmtree(profile, ignore_errors=True)
        else:
            print(f"with_extension: profile kept at {profile}")


if __name__ == "__main__":
    sys.exit(main())
