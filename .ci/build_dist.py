#!/usr/bin/env python3
"""Build Limber for every platform Blender runs on, from this Linux machine:
one abi3 wheel of the binding per platform, then one extension zip per
platform from Blender's own packager (``--split-platforms``), each zip
checked with ``blender_ext.py validate``.

    .ci/build_dist.py --out build/dist [--platforms linux-x64,windows-x64,...]

Writes ``<out>/wheels/limber_core-*.whl`` and
``<out>/extension/limber-<version>-<platform>.zip``; ``make dist`` runs it
and then tests/test_dist.py on the result. How each platform is built:

- ``linux-x64``: ``maturin --zig --compatibility manylinux_2_28`` (zig from
  the ``ziglang`` wheel links against glibc 2.28's symbols, the glibc of
  Blender's own builds and of the VFX Reference Platform's Rocky/RHEL 8);
- ``windows-x64``: target ``x86_64-pc-windows-gnu`` linked by Debian's
  mingw-w64 gcc; pyo3's ``generate-import-lib`` makes the python3.dll import
  library, so no Windows Python is needed;
- ``macos-arm64`` / ``macos-x64``: ``maturin --zig`` for the Apple targets
  (zig ships the macOS libSystem stubs; the module links no framework).

Every requested platform must build: a missing tool is reported with the
command that installs it (``make dist-setup`` installs them all), never
skipped. Exit status 1 with a message on failure.
"""

import argparse
import os
import pathlib
import shutil
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
MANIFEST = ROOT / "rustlib" / "python" / "Cargo.toml"

# Blender platform -> (Rust target, extra maturin arguments, tools it needs).
PLATFORMS = {
    "linux-x64": ("x86_64-unknown-linux-gnu", ["--zig", "--compatibility", "manylinux_2_28"], ["zig"]),
    "windows-x64": ("x86_64-pc-windows-gnu", [], ["mingw"]),
    "macos-arm64": ("aarch64-apple-darwin", ["--zig"], ["zig"]),
    "macos-x64": ("x86_64-apple-darwin", ["--zig"], ["zig"]),
}
MINGW = ("x86_64-w64-mingw32-gcc", "x86_64-w64-mingw32-dlltool")


def fail(message):
    sys.exit(f"build_dist: {message}")


def tool_env():
    """The environment for maturin: the venv's bin first on PATH, where
    maturin finds ``python -m ziglang`` (its zig) and the venv's Python."""
    env = dict(os.environ)
    bindir = str(pathlib.Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    return env


def installed_targets():
    if shutil.which("rustup") is None:
        return None  # a toolchain without rustup: let cargo report a missing target
    out = subprocess.run(["rustup", "target", "list", "--installed"], capture_output=True,
                         text=True, check=False)
    return set(out.stdout.split()) if out.returncode == 0 else None


def preflight(platforms, env):
    """Every tool the requested platforms need, or one message naming each fix."""
    problems = []
    targets = installed_targets()
    needs = {tool for p in platforms for tool in PLATFORMS[p][2]}
    if targets is not None:
        missing = [PLATFORMS[p][0] for p in platforms if PLATFORMS[p][0] not in targets]
        if missing:
            problems.append(f"Rust targets not installed: `rustup target add {' '.join(missing)}`")
    if "zig" in needs:
        zig = subprocess.run([sys.executable, "-m", "ziglang", "version"], capture_output=True,
                             text=True, env=env, check=False)
        if zig.returncode != 0:
            problems.append("zig not found: `pip install -r requirements-dist.txt` (the ziglang wheel)")
    if "mingw" in needs:
        absent = [t for t in MINGW if shutil.which(t, path=env["PATH"]) is None]
        if absent:
            problems.append(f"{', '.join(absent)} not found: `apt-get install gcc-mingw-w64-x86-64`")
    if problems:
        fail("cannot build " + ", ".join(platforms) + ":\n  " + "\n  ".join(problems)
             + "\n(`make dist-setup` installs all of them)")


def build_wheel(platform, wheels, env):
    target, extra, _ = PLATFORMS[platform]
    cmd = [sys.executable, "-m", "maturin", "build", "--release", "--target", target, *extra,
           "-m", str(MANIFEST), "-o", str(wheels)]
    print(f"build_dist: {platform}: {' '.join(cmd[2:])}", flush=True)
    start = time.monotonic()
    before = set(wheels.glob("*.whl"))
    result = subprocess.run(cmd, env=env, cwd=ROOT, check=False)
    if result.returncode != 0:
        fail(f"{platform}: maturin failed (exit {result.returncode}); its output is above")
    new = sorted(set(wheels.glob("*.whl")) - before)
    if len(new) != 1:
        fail(f"{platform}: expected one new wheel in {wheels}, found {[w.name for w in new]}")
    print(f"build_dist: {platform}: {new[0].name} in {time.monotonic() - start:.0f} s", flush=True)
    return new[0]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "build" / "dist"))
    parser.add_argument("--platforms", default=",".join(PLATFORMS),
                        help=f"comma-separated subset of {', '.join(PLATFORMS)}")
    args = parser.parse_args(argv)
    platforms = [p for p in args.platforms.split(",") if p]
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown or not platforms:
        fail(f"unknown platform(s) {unknown}; choose from {', '.join(PLATFORMS)}")

    env = tool_env()
    preflight(platforms, env)
    out = pathlib.Path(args.out).resolve()
    wheels = out / "wheels"
    if wheels.exists():
        shutil.rmtree(wheels)
    wheels.mkdir(parents=True)
    for platform in platforms:
        build_wheel(platform, wheels, env)
    result = subprocess.run(
        [sys.executable, str(ROOT / ".ci" / "build_extension.py"), "--all-wheels",
         "--wheels", str(wheels), "--out", str(out / "extension")],
        env=env, check=False,
    )
    if result.returncode != 0:
        fail("packaging the extension zips failed; see above")
    return 0


if __name__ == "__main__":
    sys.exit(main())
