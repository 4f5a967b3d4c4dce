#!/usr/bin/env python3
"""Check the type stub ``limber_core.pyi`` against the built module with
mypy's ``stubtest``: every exported function, class, argument (name, kind:
keyword-only or not) and default must agree, so the stub cannot drift.

The newest host wheel of ``--wheels`` is unpacked into ``<work>/site`` and
put on PYTHONPATH (nothing is installed into the venv: the suite imports
``limber_core`` from the extension's own profile). The wheel carries the
stub (maturin copies ``rustlib/python/limber_core.pyi`` into it).

Names that exist only for type checkers (the ``TypedDict``s and aliases of
the payloads and reports) are listed in ``rustlib/python/stubtest-allowlist.txt``;
stubtest also fails on an allowlist entry that no longer matches anything.

    .ci/stubtest.py --wheels build/wheels [--work build/stubtest]

Exit status: stubtest's (0 when the stub matches).
"""

import argparse
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / ".ci"))
from build_extension import newest_wheel  # noqa: E402

ALLOWLIST = ROOT / "rustlib" / "python" / "stubtest-allowlist.txt"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheels", default=str(ROOT / "build" / "wheels"))
    parser.add_argument("--work", default=str(ROOT / "build" / "stubtest"))
    args = parser.parse_args(argv)
    wheel = newest_wheel(args.wheels)
    work = pathlib.Path(args.work).resolve()
    site = work / "site"
    if site.exists():
        shutil.rmtree(site)
    site.mkdir(parents=True)
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    if not (site / "limber_core" / "__init__.pyi").is_file():
        sys.exit(f"stubtest: {wheel.name} carries no limber_core/__init__.pyi")
    env = dict(os.environ, PYTHONPATH=str(site), MYPY_CACHE_DIR=str(work / "mypy_cache"))
    cmd = [sys.executable, "-m", "mypy.stubtest", "limber_core", "--allowlist", str(ALLOWLIST)]
    print(f"stubtest: {wheel.name}: {' '.join(cmd[1:])}", flush=True)
    return subprocess.run(cmd, env=env, cwd=work, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
