"""Limber as it ships for every platform: the abi3 wheel and extension zip
per platform that ``make dist`` builds (Linux manylinux_2_28 with zig,
Windows x64 with mingw-w64, macOS arm64 and x86_64 with zig), and the host
wheel that ``make extension`` bundles.

A native module for another platform cannot be loaded here, so each is
inspected by reading its ELF / PE / Mach-O headers (.ci/native_module.py,
cross-checked against LLVM's readobj): the right format and architecture,
and imports of only the Python runtime and system libraries. The Linux
wheel is also checked by ``auditwheel show``, and its zip installed into a
fresh Blender profile and used.

``make test`` builds only the host's wheel, so the ``build/dist`` tests skip
(saying so) when ``make dist`` has not run, or when ``build/dist`` holds
zips of another add-on version than this tree's; ``make dist`` runs this file
with LIMBER_REQUIRE_DIST=1 and LIMBER_DIST_PLATFORMS (its DIST_PLATFORMS),
where a missing requested platform fails.
"""

import hashlib
import json
import os
import pathlib
import platform as host_platform
import re
import shutil
import subprocess
import sys
import textwrap
import tomllib
import zipfile

import pytest

from conftest import REPO

sys.path.insert(0, str(REPO / ".ci"))
import build_extension  # noqa: E402  (.ci/build_extension.py: blender_ext.py lookup)
import native_module  # noqa: E402  (.ci/native_module.py: the header reader)

DIST = pathlib.Path(os.environ.get("LIMBER_DIST_DIR", REPO / "build" / "dist"))
REQUIRE_DIST = os.environ.get("LIMBER_REQUIRE_DIST") == "1"
# The platforms `make dist` was asked for (DIST_PLATFORMS): those must be there.
REQUIRED_PLATFORMS = set(filter(None, os.environ.get("LIMBER_DIST_PLATFORMS", "").split(",")))
HANG_GUARD_S = 1800

# Blender platform -> (wheel platform tag, module format, architecture).
EXPECTED = {
    "linux-x64": ("manylinux_2_28_x86_64", "ELF", "x86_64"),
    "windows-x64": ("win_amd64", "PE", "x86_64"),
    "macos-arm64": ("macosx_11_0_arm64", "Mach-O", "arm64"),
    "macos-x64": ("macosx_10_12_x86_64", "Mach-O", "x86_64"),
}
# LLVM's names of the same architectures.
LLVM_ARCH = {"x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}


def wheel_tags(name):
    """(python tag, abi tag, platform tag) of a wheel file name."""
    parts = name[: -len(".whl")].split("-")
    return parts[-3], parts[-2], parts[-1]


def module_of(wheel):
    """(name, bytes) of the one native module in a wheel."""
    modules = native_module.native_modules(wheel)
    assert len(modules) == 1, f"expected one native module, found {sorted(modules)}"
    return next(iter(modules.items()))


def assert_exports_its_init(info, where):
    """The interpreter finds the module through `PyInit_<name>` (Mach-O
    symbols carry a leading underscore)."""
    init = ("_" if info["format"].startswith("Mach-O") else "") + "PyInit_limber_core"
    assert init in info["exports"], f"{where} does not export {init}"


def assert_imports_only_system_libraries(info, where):
    bad = [lib for lib in info["imports"] if not native_module.allowed_import(info["format"], lib)]
    assert not bad, f"{where} imports {bad}, which a Blender user's machine does not have"
    assert not any(re.search(r"python3\d+", lib.lower()) for lib in info["imports"]), (
        f"{where} links a versioned Python ({info['imports']}); an abi3 module must not")


def readobj(path):
    """LLVM's view of a binary: (format line, arch, imported libraries)."""
    tool = shutil.which("llvm-readobj") or shutil.which("llvm-readobj-14")
    if tool is None:
        pytest.skip("llvm-readobj is not installed (Debian: apt-get install llvm), "
                    "so the header reader is not cross-checked")
    out = subprocess.run([tool, "--file-headers", "--needed-libs", "--coff-imports", str(path)],
                         capture_output=True, text=True, timeout=HANG_GUARD_S, check=True).stdout
    fmt = re.search(r"^Format: (.+)$", out, re.M).group(1)
    arch = re.search(r"^Arch: (.+)$", out, re.M).group(1)
    if fmt.startswith("COFF"):
        libs = re.findall(r"^\s+Name: (\S+\.dll)$", out, re.M | re.I)
    else:
        block = re.search(r"^NeededLibraries \[\n(.*?)^\]", out, re.M | re.S)
        libs = block.group(1).split() if block else []
    return fmt, arch, libs


def cross_check_with_llvm(info, data, tmp_path):
    """The header reader agrees with llvm-readobj on format, arch and imports."""
    path = tmp_path / "module.bin"
    path.write_bytes(data)
    fmt, arch, libs = readobj(path)
    assert LLVM_ARCH[info["arch"]] == arch, (info["arch"], fmt, arch)
    ours = set(info["imports"])
    if info["format"] == "Mach-O":
        libs = [lib for lib in libs if not lib.startswith("@rpath/")]  # its own install name
    assert ours == set(libs), f"native_module read {sorted(ours)}, llvm-readobj {sorted(libs)}"
    if info["format"] == "Mach-O":
        assert_python_symbols_bind_at_load(path)


def assert_python_symbols_bind_at_load(path):
    """A macOS module links no libpython: its Python symbols must be bound
    from the flat namespace, i.e. from the Blender process that loads it
    (`-undefined dynamic_lookup`); one bound to a library fails to load."""
    tool = shutil.which("llvm-objdump") or shutil.which("llvm-objdump-14")
    if tool is None:
        pytest.skip("llvm-objdump is not installed (Debian: apt-get install llvm)")
    out = subprocess.run([tool, "--macho", "--bind", "--lazy-bind", "--weak-bind", str(path)],
                         capture_output=True, text=True, timeout=HANG_GUARD_S, check=True).stdout
    # Rows end in "<dylib> <symbol>".
    python = [line.split()[-2:] for line in out.splitlines()
              if re.search(r"\s_{1,2}Py\w*$", line)]
    assert python, "no Python symbols bound: is this a Python extension module?"
    bound_elsewhere = sorted({f"{sym} -> {lib}" for lib, sym in python if lib != "flat-namespace"})
    assert not bound_elsewhere, bound_elsewhere[:10]


# ---------------------------------------------------------- host wheel


@pytest.fixture(scope="module")
def host_wheel(extension_zip, tmp_path_factory):
    """The wheel inside the extension zip that the suite installed."""
    with zipfile.ZipFile(extension_zip) as z:
        (name,) = [n for n in z.namelist() if n.startswith("wheels/") and n.endswith(".whl")]
        path = tmp_path_factory.mktemp("host") / pathlib.Path(name).name
        path.write_bytes(z.read(name))
    return path


def test_host_module_is_this_machine_and_imports_only_system_libraries(host_wheel, tmp_path):
    name, data = module_of(host_wheel)
    info = native_module.inspect_bytes(data)
    machine = {"amd64": "x86_64", "arm64": "aarch64"}.get(
        host_platform.machine().lower(), host_platform.machine().lower())
    assert info["format"] == "ELF" and info["kind"] == "shared object", info
    assert LLVM_ARCH[info["arch"]] == LLVM_ARCH.get(machine, machine), (info, machine)
    assert_imports_only_system_libraries(info, name)
    assert_exports_its_init(info, name)
    # The glibc the wheel's tag promises covers every versioned symbol it needs.
    tag = wheel_tags(host_wheel.name)[2]
    promised = tuple(int(x) for x in re.match(r"manylinux_(\d+)_(\d+)_", tag).groups())
    needed = tuple(int(x) for x in info["max_glibc"].split("."))[:2]
    assert needed <= promised, f"{name} needs glibc {info['max_glibc']} but is tagged {tag}"
    cross_check_with_llvm(info, data, tmp_path)


def auditwheel_show(wheel):
    result = subprocess.run([sys.executable, "-m", "auditwheel", "show", str(wheel)],
                            capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 0, result.stdout + result.stderr
    text = " ".join(result.stdout.split())  # auditwheel wraps its lines
    match = re.search(r'is consistent with the following platform tag: "([^"]+)"', text)
    assert match, text
    return match.group(1), text


def test_auditwheel_confirms_the_host_wheels_tag(host_wheel):
    tag, text = auditwheel_show(host_wheel)
    assert tag == wheel_tags(host_wheel.name)[2], text


# ------------------------------------------------------------ make dist


def addon_files(zip_path):
    """{name: bytes} of a zip's add-on files (all but the wheels and the
    manifest, which the packager writes per platform)."""
    with zipfile.ZipFile(zip_path) as z:
        return {n: z.read(n) for n in z.namelist()
                if not n.startswith("wheels/") and n != "blender_manifest.toml"}


@pytest.fixture(scope="module")
def dist(extension_zip):
    """`make dist`'s output, or a skip saying how to make it."""
    where = DIST.relative_to(REPO) if DIST.is_relative_to(REPO) else DIST
    if not (DIST / "wheels").is_dir() or not (DIST / "extension").is_dir():
        if REQUIRE_DIST:
            pytest.fail(f"{DIST} has no wheels/ and extension/: `make dist` did not build them")
        pytest.skip(f"no {where}: run `make dist` to build and check every platform")
    if not REQUIRE_DIST:
        # `make test` did not build build/dist: an older `make dist` of
        # another add-on is not what this tree ships, so it is not judged.
        host = addon_files(extension_zip)
        stale = [z.name for z in sorted((DIST / "extension").glob("limber-*.zip"))
                 if addon_files(z) != host]
        if stale:
            pytest.skip(f"{where} holds zips of another add-on version ({', '.join(stale)}): "
                        "rerun `make dist` to check every platform")
    return DIST


def dist_wheel(dist, blender_platform):
    tag = EXPECTED[blender_platform][0]
    wheels = sorted((dist / "wheels").glob(f"limber_core-*-{tag}.whl"))
    required = REQUIRE_DIST and (not REQUIRED_PLATFORMS or blender_platform in REQUIRED_PLATFORMS)
    if not wheels and not required:
        pytest.skip(f"{blender_platform} was not among the platforms `make dist` built")
    assert len(wheels) == 1, f"expected one {tag} wheel in {dist / 'wheels'}, found {wheels}"
    return wheels[0]


def dist_zip(dist, blender_platform):
    zips = sorted((dist / "extension").glob(f"limber-*-{blender_platform.replace('-', '_')}.zip"))
    assert len(zips) == 1, f"expected one {blender_platform} zip in {dist / 'extension'}: {zips}"
    return zips[0]


@pytest.mark.parametrize("blender_platform", EXPECTED)
def test_dist_wheel_is_abi3_for_its_platform(dist, blender_platform, tmp_path):
    wheel = dist_wheel(dist, blender_platform)
    tag, fmt, arch = EXPECTED[blender_platform]
    assert wheel_tags(wheel.name) == ("cp311", "abi3", tag)
    name, data = module_of(wheel)
    info = native_module.inspect_bytes(data)
    assert (info["format"], info["arch"]) == (fmt, arch), info
    assert_imports_only_system_libraries(info, f"{wheel.name}!{name}")
    assert_exports_its_init(info, f"{wheel.name}!{name}")
    if fmt == "ELF":
        assert name.endswith(".abi3.so") and info["kind"] == "shared object"
        assert info["max_glibc"] is not None
        assert tuple(map(int, info["max_glibc"].split("."))) <= (2, 28), info["symbol_versions"]
    elif fmt == "PE":
        assert name.endswith(".pyd") and info["kind"] == "dll"
        assert "python3.dll" in [lib.lower() for lib in info["imports"]], (
            "the abi3 .pyd must link python3.dll (pyo3's generate-import-lib)")
        # The mingw runtime DLLs are not on a Windows user's machine.
        assert not any(lib.lower().startswith(("libgcc", "libwinpthread", "libstdc++"))
                       for lib in info["imports"])
    else:
        assert name.endswith(".abi3.so") and info["kind"] in ("dylib", "bundle")
        assert "/usr/lib/libSystem.B.dylib" in info["imports"]
        promised = re.match(r"macosx_(\d+)_(\d+)_", tag).groups()
        assert tuple(map(int, info["min_macos"].split("."))) <= tuple(map(int, promised)), info
        if arch == "arm64":
            assert info["signed"], "arm64 macOS maps only signed code (an ad-hoc signature will do)"
    cross_check_with_llvm(info, data, tmp_path)


def test_auditwheel_reports_manylinux_2_28(dist):
    wheel = dist_wheel(dist, "linux-x64")
    tag, text = auditwheel_show(wheel)
    assert tag == "manylinux_2_28_x86_64", text


@pytest.mark.parametrize("blender_platform", EXPECTED)
def test_dist_zip_is_valid_and_carries_only_its_wheel(dist, blender_platform, extension_zip):
    wheel = dist_wheel(dist, blender_platform)
    zip_path = dist_zip(dist, blender_platform)
    result = subprocess.run(
        [sys.executable, str(build_extension.blender_ext_script()), "validate", str(zip_path)],
        capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 0, result.stdout + result.stderr
    with zipfile.ZipFile(zip_path) as z:
        names = set(z.namelist())
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
        assert z.read(f"wheels/{wheel.name}") == wheel.read_bytes()
    assert [n for n in names if n.startswith("wheels/")] == [f"wheels/{wheel.name}"]
    # The packager's split build records the zip's own platform and wheel in
    # [build.generated] (the top-level lists name every platform's).
    assert manifest["build"]["generated"] == {"platforms": [blender_platform],
                                              "wheels": [f"./wheels/{wheel.name}"]}
    assert blender_platform in manifest["platforms"]
    # The same add-on as the host zip the suite installed, only the wheel
    # (and the manifest's generated lists) differ.
    assert addon_files(zip_path) == addon_files(extension_zip)


_USE_IN_BLENDER = textwrap.dedent("""
    import hashlib, json, os, pathlib, sys, tempfile
    profile = pathlib.Path(tempfile.mkdtemp(prefix="limber-dist-profile-"))
    os.environ["BLENDER_USER_RESOURCES"] = str(profile)
    sys.path.insert(0, sys.argv[1])
    import with_extension
    addon = with_extension.install(pathlib.Path(sys.argv[2]))
    import bpy
    import limber_core
    scene = limber_core.read_gltf(sys.argv[3])
    out = profile / "again.glb"
    limber_core.write_gltf(str(out), scene)
    again = limber_core.read_gltf(str(out))
    print(json.dumps({
        "module": limber_core.__file__,
        "module_sha256": [hashlib.sha256(p.read_bytes()).hexdigest()
                          for p in pathlib.Path(limber_core.__file__).parent.glob("*.so")],
        "profile": str(profile.resolve()),
        "meshes": [len(m["positions"]) for m in again["meshes"]],
        "joints": [len(s["joint_names"]) for s in again["skeletons"]],
        "operators": sorted(n for n in dir(bpy.ops.limber) if not n.startswith("_")),
        "defaults": sorted(limber_core.rig_from_motion_defaults())[:3],
    }))
""")


def test_linux_zip_installs_into_a_fresh_profile_and_runs(dist):
    wheel = dist_wheel(dist, "linux-x64")
    zip_path = dist_zip(dist, "linux-x64")
    if host_platform.system() != "Linux" or host_platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the linux-x64 zip runs only on a linux-x64 machine")
    fixture = REPO / "tests" / "fixtures" / "CesiumMan.glb"
    result = subprocess.run(
        [sys.executable, "-c", _USE_IN_BLENDER, str(REPO / ".ci"), str(zip_path), str(fixture)],
        capture_output=True, text=True, timeout=HANG_GUARD_S,
        env={k: v for k, v in os.environ.items() if k != "BLENDER_USER_RESOURCES"})
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    shutil.rmtree(report["profile"], ignore_errors=True)
    # The module is the dist wheel's, unpacked into the fresh profile.
    assert pathlib.Path(report["module"]).resolve().is_relative_to(report["profile"]), report
    _, data = module_of(wheel)
    assert report["module_sha256"] == [hashlib.sha256(data).hexdigest()], report
    assert report["meshes"] and report["meshes"][0] > 0 and report["joints"] == [19], report
    assert "rig_from_motion" in report["operators"], report
