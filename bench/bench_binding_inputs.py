#!/usr/bin/env python3
"""What the binding pays to take bulk numpy inputs, before and after reading
them through numpy's read-only views (issue 12 item 4).

Each case calls ``limber_core.rig_from_motion`` on a grid mesh of about 200k
vertices with an animation of F frames and ``fps=-1``: the binding checks
and converts every array (dtype, shape, contiguity, finiteness, index
range) into the core's types, the core builds its mesh, and its first input
check then refuses the frame rate, before any work. So the time is the cost
of getting the arrays into the core. The bound beside it is one plain copy
of the same bytes (``numpy.copy``): the least any conversion that leaves
the core owning its input can cost.

Each module is an unpacked or packed wheel of ``limber_core``; every run is
a fresh process importing one of them, alternating before/after, and each
figure is the CPU time (``time.process_time``, so other jobs on the machine
do not count) of the best of ``--repeats`` calls in its best process.

    .venv/bin/python bench/bench_binding_inputs.py --before OLD.whl --after NEW.whl

Without ``--before`` (as ``make bench`` runs it) only the current wheel
(``--after``, default: the newest of build/wheels) is timed, against the
copy bound.
"""

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import zipfile

ROOT = pathlib.Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import limber_core
side, frames, repeats = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
y, x = np.mgrid[0:side, 0:side].astype(np.float32) / side
positions = np.ascontiguousarray(np.c_[x.ravel(), y.ravel(), np.zeros(side * side)], np.float32)
idx = np.arange(side * side, dtype=np.uint32).reshape(side, side)
a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
triangles = np.ascontiguousarray(np.r_[np.c_[a, b, c], np.c_[a, c, d]], np.uint32)
anim = np.ascontiguousarray(np.repeat(positions[None], frames, axis=0), np.float32)
anim[:, :, 2] += np.linspace(0, 0.1, frames, dtype=np.float32)[:, None]
clock = time.process_time  # CPU time of this process: robust to a loaded machine
best = float("inf")
for _ in range(repeats):
    start = clock()
    try:
        limber_core.rig_from_motion(positions=positions, triangles=triangles, frames=anim, fps=-1.0)
    except limber_core.InputError as e:
        assert "frame rate" in str(e), e
    else:
        raise SystemExit("rig_from_motion accepted fps=-1")
    best = min(best, clock() - start)
copy = float("inf")
for _ in range(repeats):
    start = clock()
    np.copy(positions); np.copy(triangles); np.copy(anim)
    copy = min(copy, clock() - start)
nbytes = positions.nbytes + triangles.nbytes + anim.nbytes
print(json.dumps({"seconds": best, "copy_seconds": copy, "bytes": nbytes,
                  "vertices": len(positions), "triangles": len(triangles), "frames": frames,
                  "module": limber_core.__file__}))
"""


def unpacked(path, scratch, label):
    path = pathlib.Path(path)
    if path.is_dir():
        return path
    out = pathlib.Path(scratch) / label  # both wheels may have the same name
    with zipfile.ZipFile(path) as z:
        z.extractall(out)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", help="wheel (or unpacked wheel) of the old binding")
    parser.add_argument("--after", help="wheel (or unpacked wheel) of the new binding "
                                        "(default: the newest build/wheels/limber_core-*.whl)")
    parser.add_argument("--side", type=int, default=448, help="grid side: side^2 vertices (448: 200704)")
    parser.add_argument("--frames", default="2,30", help="comma-separated frame counts")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--rounds", type=int, default=5, help="alternating processes per module")
    args = parser.parse_args(argv)
    if args.after is None:
        wheels = sorted(ROOT.glob("build/wheels/limber_core-*.whl"), key=lambda p: p.stat().st_mtime)
        if not wheels:
            sys.exit("bench_binding_inputs: no build/wheels/limber_core-*.whl; run `make wheel`")
        args.after = str(wheels[-1])
    labels = ("before", "after") if args.before else ("after",)
    with tempfile.TemporaryDirectory() as scratch:
        modules = {label: unpacked(getattr(args, label), scratch, label) for label in labels}
        rows = []
        for frames in [int(f) for f in args.frames.split(",")]:
            runs = {label: [] for label in labels}
            for _ in range(args.rounds):
                for label, where in modules.items():
                    out = subprocess.run(
                        [sys.executable, "-c", CHILD, str(where), str(args.side), str(frames),
                         str(args.repeats)], capture_output=True, text=True, check=True)
                    runs[label].append(json.loads(out.stdout.strip().splitlines()[-1]))
            every = [r for label in labels for r in runs[label]]
            before = min(r["seconds"] for r in runs["before"]) if args.before else None
            after = min(r["seconds"] for r in runs["after"])
            bound = min(r["copy_seconds"] for r in every)
            assert len({r["module"] for r in every}) == len(labels)
            first = runs["after"][0]
            rows.append((first["vertices"], first["triangles"], frames, first["bytes"] / 1e6,
                         before, after, bound))
    print("| vertices | triangles | frames | input MB | before (CPU ms) | after (CPU ms) | "
          "one numpy.copy (CPU ms) | before / after | after / copy |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for v, t, f, mb, before, after, bound in rows:
        b = f"{before * 1e3:.1f}" if before else "-"
        ratio = f"{before / after:.2f}x" if before else "-"
        print(f"| {v} | {t} | {f} | {mb:.1f} | {b} | {after * 1e3:.1f} | "
              f"{bound * 1e3:.1f} | {ratio} | {after / bound:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
