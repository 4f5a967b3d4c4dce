#!/usr/bin/env python3
"""Inspect a native Python module (ELF ``.so``, PE ``.pyd``, Mach-O ``.so``)
without loading it: its architecture, the shared libraries it imports and,
for ELF, the highest glibc symbol version it needs.

A module built for another platform cannot be imported here, so this is how
the tests check what ``make dist`` built for Windows and macOS (and, for
Linux, a second opinion beside ``auditwheel``). Pure Python, reading the
headers as the formats define them:

- ELF: the System V gABI (file header, section headers, ``.dynamic``'s
  ``DT_NEEDED`` entries, ``.gnu.version_r`` for versioned symbol needs);
- PE/COFF: Microsoft's PE format (COFF header ``Machine``, the optional
  header's import directory, one import descriptor per DLL);
- Mach-O: Apple's ``<mach-o/loader.h>`` (``mach_header_64``, load commands
  ``LC_LOAD_DYLIB`` and kin, ``LC_BUILD_VERSION``), and fat (universal)
  files' ``fat_arch`` table.

    .ci/native_module.py FILE...      # prints one JSON object per file

The checks of what a module may import (only the Python runtime and system
libraries) live in ``allowed_import`` so the tests and this CLI agree.
"""

import json
import re
import struct
import sys
import zipfile

# ------------------------------------------------------------------ ELF

_ELF_MACHINES = {3: "x86", 62: "x86_64", 40: "arm", 183: "aarch64"}
_SHT_DYNAMIC, _SHT_GNU_VERNEED, _SHT_DYNSYM = 6, 0x6FFFFFFE, 11
_DT_NEEDED = 1


def _elf(data):
    if data[4] != 2:
        raise ValueError("only 64-bit ELF modules are expected")
    endian = {1: "<", 2: ">"}[data[5]]
    (e_type, e_machine) = struct.unpack_from(endian + "HH", data, 16)
    (e_shoff,) = struct.unpack_from(endian + "Q", data, 40)
    e_shentsize, e_shnum, e_shstrndx = struct.unpack_from(endian + "HHH", data, 58)
    sections = []
    for i in range(e_shnum):
        off = e_shoff + i * e_shentsize
        name, sh_type, _flags, _addr, sh_offset, sh_size, sh_link, _info, _align, sh_entsize = (
            struct.unpack_from(endian + "IIQQQQIIQQ", data, off)
        )
        sections.append((name, sh_type, sh_offset, sh_size, sh_link, sh_entsize))

    def cstr(section_index, offset):
        base = sections[section_index][2] + offset
        end = data.index(b"\0", base)
        return data[base:end].decode("utf-8", "replace")

    needed, versions, exports = [], {}, []
    for _name, sh_type, sh_offset, sh_size, sh_link, sh_entsize in sections:
        if sh_type == _SHT_DYNSYM:
            # Elf64_Sym: name, info, other, shndx, value, size; defined
            # (shndx != SHN_UNDEF) global or weak symbols are the exports.
            for k in range(sh_size // (sh_entsize or 24)):
                st_name, st_info, _other, st_shndx = struct.unpack_from(
                    endian + "IBBH", data, sh_offset + 24 * k)
                if st_shndx != 0 and (st_info >> 4) in (1, 2) and st_name:
                    exports.append(cstr(sh_link, st_name))
        elif sh_type == _SHT_DYNAMIC:
            for k in range(sh_size // (sh_entsize or 16)):
                tag, val = struct.unpack_from(endian + "qQ", data, sh_offset + 16 * k)
                if tag == _DT_NEEDED:
                    needed.append(cstr(sh_link, val))
                if tag == 0:
                    break
        elif sh_type == _SHT_GNU_VERNEED:
            # Elf64_Verneed chain, each with its Elf64_Vernaux chain.
            off = sh_offset
            while True:
                _ver, cnt, file_off, aux, nxt = struct.unpack_from(endian + "HHIII", data, off)
                library = cstr(sh_link, file_off)
                aoff = off + aux
                for _ in range(cnt):
                    _hash, _flags, _other, name_off, anext = struct.unpack_from(
                        endian + "IHHII", data, aoff
                    )
                    versions.setdefault(library, set()).add(cstr(sh_link, name_off))
                    if not anext:
                        break
                    aoff += anext
                if not nxt:
                    break
                off += nxt
    glibc = [
        tuple(int(x) for x in m.group(1).split("."))
        for vs in versions.values()
        for v in vs
        if (m := re.fullmatch(r"GLIBC_([0-9.]+)", v))
    ]
    return {
        "format": "ELF",
        "kind": {2: "executable", 3: "shared object"}.get(e_type, f"type {e_type}"),
        "arch": _ELF_MACHINES.get(e_machine, f"machine {e_machine}"),
        "imports": needed,
        "exports": sorted(exports),
        "symbol_versions": {lib: sorted(vs) for lib, vs in sorted(versions.items())},
        "max_glibc": ".".join(map(str, max(glibc))) if glibc else None,
    }


# ------------------------------------------------------------------- PE

_PE_MACHINES = {0x8664: "x86_64", 0xAA64: "arm64", 0x14C: "x86"}


def _pe(data):
    (lfanew,) = struct.unpack_from("<I", data, 0x3C)
    if data[lfanew : lfanew + 4] != b"PE\0\0":
        raise ValueError("no PE signature")
    coff = lfanew + 4
    machine, nsections, _t, _s, _n, opt_size, characteristics = struct.unpack_from(
        "<HHIIIHH", data, coff
    )
    opt = coff + 20
    (magic,) = struct.unpack_from("<H", data, opt)
    if magic != 0x20B:
        raise ValueError("only PE32+ (64-bit) modules are expected")
    # PE32+: the data directories start 112 bytes into the optional header;
    # entry 0 is the export table, entry 1 the import table.
    export_rva, _export_size = struct.unpack_from("<II", data, opt + 112)
    import_rva, _import_size = struct.unpack_from("<II", data, opt + 112 + 8)
    sections = []
    for i in range(nsections):
        s = opt + opt_size + 40 * i
        vsize, vaddr, raw_size, raw_ptr = struct.unpack_from("<IIII", data, s + 8)
        sections.append((vaddr, max(vsize, raw_size), raw_ptr))

    def offset(rva):
        for vaddr, size, raw in sections:
            if vaddr <= rva < vaddr + size:
                return rva - vaddr + raw
        raise ValueError(f"RVA {rva:#x} is in no section")

    dlls = []
    if import_rva:
        d = offset(import_rva)
        while True:
            lookup, _time, _chain, name_rva, thunk = struct.unpack_from("<IIIII", data, d)
            if not (lookup or name_rva or thunk):
                break
            n = offset(name_rva)
            dlls.append(data[n : data.index(b"\0", n)].decode("ascii", "replace"))
            d += 20
    exports = []
    if export_rva:
        # IMAGE_EXPORT_DIRECTORY: NumberOfNames at +24, AddressOfNames at +32.
        e = offset(export_rva)
        (count,) = struct.unpack_from("<I", data, e + 24)
        (names_rva,) = struct.unpack_from("<I", data, e + 32)
        names = offset(names_rva) if count else 0
        for k in range(count):
            (name_rva,) = struct.unpack_from("<I", data, names + 4 * k)
            n = offset(name_rva)
            exports.append(data[n : data.index(b"\0", n)].decode("ascii", "replace"))
    return {
        "format": "PE",
        "kind": "dll" if characteristics & 0x2000 else "executable",
        "arch": _PE_MACHINES.get(machine, f"machine {machine:#x}"),
        "imports": dlls,
        "exports": sorted(exports),
    }


# ---------------------------------------------------------------- Mach-O

_MACHO_CPUS = {0x01000007: "x86_64", 0x0100000C: "arm64"}
_LC_LOAD_DYLIB, _LC_LOAD_WEAK_DYLIB, _LC_REEXPORT_DYLIB = 0xC, 0x80000018, 0x8000001F
_LC_BUILD_VERSION, _LC_VERSION_MIN_MACOSX = 0x32, 0x24
_LC_CODE_SIGNATURE, _LC_SYMTAB = 0x1D, 0x2


def _version(v):
    return f"{v >> 16}.{(v >> 8) & 0xFF}"


def _macho_thin(data, base=0):
    magic, cputype, _sub, filetype, ncmds, _size, _flags = struct.unpack_from(
        "<IiiIIII", data, base
    )
    if magic != 0xFEEDFACF:
        raise ValueError("only little-endian 64-bit Mach-O modules are expected")
    off = base + 32
    dylibs, minos, sdk, signed, exports = [], None, None, False, []
    for _ in range(ncmds):
        cmd, size = struct.unpack_from("<II", data, off)
        if cmd in (_LC_LOAD_DYLIB, _LC_LOAD_WEAK_DYLIB, _LC_REEXPORT_DYLIB):
            (name_off,) = struct.unpack_from("<I", data, off + 8)
            raw = data[off + name_off : off + size]
            dylibs.append(raw.split(b"\0", 1)[0].decode("utf-8", "replace"))
        elif cmd == _LC_BUILD_VERSION:
            _platform, mos, sdk_version = struct.unpack_from("<III", data, off + 8)
            minos, sdk = _version(mos), _version(sdk_version)
        elif cmd == _LC_VERSION_MIN_MACOSX:
            mos, sdk_version = struct.unpack_from("<II", data, off + 8)
            minos, sdk = _version(mos), _version(sdk_version)
        elif cmd == _LC_SYMTAB:
            # nlist_64 entries; external symbols defined in a section
            # (N_EXT set, N_TYPE == N_SECT) are the exports.
            symoff, nsyms, stroff, _strsize = struct.unpack_from("<IIII", data, off + 8)
            for k in range(nsyms):
                n_strx, n_type = struct.unpack_from("<IB", data, base + symoff + 16 * k)
                if n_type & 0x01 and n_type & 0x0E == 0x0E:
                    s = base + stroff + n_strx
                    exports.append(data[s : data.index(b"\0", s)].decode("utf-8", "replace"))
        elif cmd == _LC_CODE_SIGNATURE:
            # arm64 macOS refuses to map unsigned code; an ad-hoc signature
            # (what Apple's and zig's linkers write) is enough.
            signed = True
        off += size
    return {
        "format": "Mach-O",
        "kind": {6: "dylib", 8: "bundle"}.get(filetype, f"type {filetype}"),
        "arch": _MACHO_CPUS.get(cputype, f"cpu {cputype:#x}"),
        "imports": dylibs,
        "exports": sorted(exports),
        "min_macos": minos,
        "sdk": sdk,
        "signed": signed,
    }


def _macho(data):
    (magic,) = struct.unpack_from(">I", data, 0)
    if magic == 0xCAFEBABE:  # fat: big-endian fat_arch table
        (n,) = struct.unpack_from(">I", data, 4)
        slices = []
        for i in range(n):
            _cpu, _sub, offset, _size, _align = struct.unpack_from(">iiIII", data, 8 + 20 * i)
            slices.append(_macho_thin(data, offset))
        return {"format": "Mach-O fat", "kind": slices[0]["kind"],
                "arch": "+".join(s["arch"] for s in slices),
                "imports": sorted({d for s in slices for d in s["imports"]}),
                "exports": sorted(set.intersection(*(set(s["exports"]) for s in slices))),
                "min_macos": max(s["min_macos"] or "0" for s in slices),
                "sdk": min(s["sdk"] or "0" for s in slices),
                "signed": all(s["signed"] for s in slices), "slices": slices}
    return _macho_thin(data)


def inspect_bytes(data):
    """Format, architecture and imports of one native module's bytes."""
    if data[:4] == b"\x7fELF":
        return _elf(data)
    if data[:2] == b"MZ":
        return _pe(data)
    if data[:4] in (b"\xcf\xfa\xed\xfe", b"\xca\xfe\xba\xbe"):
        return _macho(data)
    raise ValueError(f"not an ELF, PE or Mach-O file (starts {data[:4]!r})")


def native_modules(wheel_path):
    """`{name: bytes}` of every native module inside a wheel."""
    with zipfile.ZipFile(wheel_path) as z:
        return {
            n: z.read(n)
            for n in z.namelist()
            if n.endswith((".so", ".pyd", ".dylib")) or re.search(r"\.so\.", n)
        }


# Libraries a Blender user's machine has: the manylinux policy's libraries
# (PEP 600 / auditwheel's whitelist), the Windows system DLLs and API sets,
# the macOS system libraries. The Python runtime is resolved by the
# interpreter that imports the module: on Windows through python3.dll (the
# stable ABI; a versioned python3XY.dll would tie the abi3 wheel to one
# Python), on Linux and macOS by symbols left undefined (no libpython).
_ALLOWED_LINUX = {
    "libc.so.6", "libm.so.6", "libdl.so.2", "librt.so.1", "libpthread.so.0",
    "libgcc_s.so.1", "ld-linux-x86-64.so.2", "ld-linux-aarch64.so.1",
}
_ALLOWED_WINDOWS = {
    "python3.dll", "kernel32.dll", "ntdll.dll", "msvcrt.dll", "bcrypt.dll",
    "bcryptprimitives.dll", "advapi32.dll", "userenv.dll", "ws2_32.dll", "ole32.dll",
    "oleaut32.dll", "shell32.dll", "user32.dll", "secur32.dll", "crypt32.dll",
}


def allowed_import(fmt, name):
    """True when a module of format `fmt` may import library `name`."""
    if fmt == "ELF":
        return name in _ALLOWED_LINUX
    if fmt == "PE":
        low = name.lower()
        return low in _ALLOWED_WINDOWS or low.startswith(("api-ms-win-", "ext-ms-win-"))
    if fmt.startswith("Mach-O"):
        return name.startswith(("/usr/lib/", "/System/Library/Frameworks/")) and (
            "python" not in name.lower()
        )
    return False


def main(argv=None):
    for path in argv if argv is not None else sys.argv[1:]:
        if path.endswith(".whl"):
            for name, data in native_modules(path).items():
                print(json.dumps({"file": f"{path}!{name}", **inspect_bytes(data)}))
        else:
            with open(path, "rb") as f:
                print(json.dumps({"file": path, **inspect_bytes(f.read())}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
