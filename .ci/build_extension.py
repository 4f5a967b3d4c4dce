#!/usr/bin/env python3
"""Build Limber's Blender extension zip(s) the way Blender builds extensions.

1. copy ``addon/`` (the extension root) to ``<out>/source``,
2. put the newest ``limber_core`` wheel of ``--wheels`` into its ``wheels/``
   (with ``--all-wheels``: every wheel there, one per platform),
3. write those wheels' names and platforms into ``blender_manifest.toml``,
4. ``blender_ext.py validate`` then ``build --split-platforms`` (one zip per
   platform, each with only its wheel) into ``<out>``, then ``validate``
   each zip built.

Prints the path of each zip built. Exit status 1 with a message on failure.
Usage: .ci/build_extension.py --wheels build/wheels --out build/extension
       .ci/build_extension.py --all-wheels --wheels build/dist/wheels --out build/dist/extension
"""

import argparse
import importlib.util
import pathlib
import re
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def blender_ext_script():
    """Blender's own extension packager, shipped inside the bpy module (found
    without importing bpy, which takes seconds)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        sys.exit(
            "build_extension: the bpy module is not installed for this Python; "
            "run `make setup` (it installs bpy==5.0.1) and use .venv/bin/python"
        )
    package = pathlib.Path(list(spec.submodule_search_locations)[0])
    candidates = sorted(package.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not candidates:
        sys.exit(f"build_extension: no blender_ext.py under {package}")
    return candidates[-1]


def newest_wheel(wheels_dir):
    wheels = sorted(
        pathlib.Path(wheels_dir).glob("limber_core-*.whl"), key=lambda p: p.stat().st_mtime
    )
    if not wheels:
        sys.exit(f"build_extension: no limber_core-*.whl in {wheels_dir}; run `make wheel`")
    return wheels[-1]


def platform_wheels(wheels_dir):
    """Every ``limber_core`` wheel of `wheels_dir`, exactly one per platform."""
    wheels = sorted(pathlib.Path(wheels_dir).glob("limber_core-*.whl"))
    if not wheels:
        sys.exit(f"build_extension: no limber_core-*.whl in {wheels_dir}; run `make dist`")
    by_platform = {}
    for w in wheels:
        by_platform.setdefault(wheel_platform(w.name), []).append(w.name)
    twice = {p: names for p, names in by_platform.items() if len(names) > 1}
    if twice:
        sys.exit(f"build_extension: more than one wheel for a platform in {wheels_dir}: {twice}")
    return wheels


def wheel_platform(name):
    """Blender's platform name for a wheel's platform tag."""
    tag = name[:-4].split("-")[-1]
    if "x86_64" in tag and ("linux" in tag):
        return "linux-x64"
    if "aarch64" in tag and "linux" in tag:
        return "linux-arm64"
    if tag.startswith("macosx") and ("arm64" in tag or "universal2" in tag):
        return "macos-arm64"
    if tag.startswith("macosx") and "x86_64" in tag:
        return "macos-x64"
    if tag == "win_amd64":
        return "windows-x64"
    if tag == "win_arm64":
        return "windows-arm64"
    sys.exit(f"build_extension: unknown platform tag {tag!r} in wheel {name}")


def _replace_line(text, key, value, manifest):
    new, count = re.subn(rf"(?m)^{key}\s*=\s*\[.*\]\s*$", f"{key} = {value}", text)
    if count != 1:
        sys.exit(f"build_extension: {manifest} must have exactly one `{key} = [...]` line")
    return new


def set_manifest_wheels(manifest, wheel_names):
    """Lists the bundled wheels and their platforms in the manifest."""
    text = manifest.read_text(encoding="utf-8")
    wheels = ", ".join(f'"./wheels/{name}"' for name in wheel_names)
    platforms = sorted({wheel_platform(name) for name in wheel_names})
    text = _replace_line(text, "wheels", f"[{wheels}]", manifest)
    text = _replace_line(text, "platforms", "[" + ", ".join(f'"{p}"' for p in platforms) + "]",
                         manifest)
    manifest.write_text(text, encoding="utf-8")


def run(cmd):
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        sys.stderr.write(result.stdout + result.stderr)
        sys.exit(f"build_extension: {' '.join(map(str, cmd))} failed")
    return result.stdout


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheels", default=str(ROOT / "build" / "wheels"))
    parser.add_argument("--out", default=str(ROOT / "build" / "extension"))
    parser.add_argument("--addon", default=str(ROOT / "addon"))
    parser.add_argument("--all-wheels", action="store_true",
                        help="bundle every platform's wheel of --wheels (one zip per platform)")
    args = parser.parse_args(argv)

    out = pathlib.Path(args.out).resolve()
    source = out / "source"
    if source.exists():
        shutil.rmtree(source)
    for old in out.glob("limber-*.zip"):
        old.unlink()
    out.mkdir(parents=True, exist_ok=True)
    shutil.copytree(
        args.addon, source, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "wheels")
    )
    wheels = platform_wheels(args.wheels) if args.all_wheels else [newest_wheel(args.wheels)]
    (source / "wheels").mkdir()
    for wheel in wheels:
        shutil.copy2(wheel, source / "wheels" / wheel.name)
    set_manifest_wheels(source / "blender_manifest.toml", [w.name for w in wheels])

    script = blender_ext_script()
    python = sys.executable
    run([python, script, "validate", str(source)])
    run([python, script, "build", "--source-dir", str(source), "--output-dir", str(out),
         "--split-platforms"])
    zips = sorted(out.glob("limber-*.zip"))
    if len(zips) != len(wheels):
        sys.exit(f"build_extension: blender_ext.py built {len(zips)} zip(s) in {out} "
                 f"for {len(wheels)} platform wheel(s)")
    for z in zips:
        run([python, script, "validate", str(z)])
    for z in zips:
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
