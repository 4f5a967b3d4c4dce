"""Peer for the rig-from-motion quality table (issue 4): Blender's automatic
weights (bone heat, `parent_set(type='ARMATURE_AUTO')`) on the TRUE
skeleton of each procedural character, replaying the true clip.

For each character of `limber_testkit::synth` the example
`cargo run --release -p limber-testkit --example synth_export -- DIR` writes
`<name>.glb` (mesh, true skeleton, true skin, clip), `<name>_frames.bin`
(true posed positions) and `<name>_rest.bin`. This script imports the .glb
with Blender's glTF importer, samples the evaluated mesh with the imported
TRUE weights (sanity check: must be ~0), then clears the vertex groups and
modifiers, unparents keeping the transform, parents again with bone heat,
replays the imported action and scores the evaluated positions against the
true frames: RMSE and MAE of vertex distances in % of the rest
bounding-box diagonal (the metric of `rig_from_motion::metrics`). Then it
writes the "Rig from motion peer" section of bench/RESULTS.md.

    .venv/bin/python bench/bench_blender_autoweights.py [--no-write] [--bone-heuristic=H] [NAME...]
"""
import json
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import bpy

ROOT = Path(__file__).resolve().parent.parent
CHARACTERS = ["biped", "snake", "quadruped", "flyer", "hinged_box"]
# Bones point to their children (as on a hand-made Blender rig); the rest
# orientation change is compensated in the animation (see the sanity check).
# `--bone-heuristic=BLENDER|TEMPERANCE|FORTUNE` overrides.
BONE_HEURISTIC = next(
    (a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--bone-heuristic=")), "TEMPERANCE"
)
HEADING = "## Rig from motion peer: Blender automatic weights (issue 4)"


def export(out_dir):
    r = subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", "limber-testkit", "--example", "synth_export", "--", str(out_dir)],
        cwd=ROOT, capture_output=True, text=True, timeout=1800,
    )
    if r.returncode != 0:
        sys.exit(f"synth_export failed:\n{r.stderr}")
    print(r.stdout.strip(), file=sys.stderr)


def import_character(glb):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(glb), bone_heuristic=BONE_HEURISTIC)
    arms = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    # The skinned mesh (the BLENDER heuristic adds a bone-shape mesh too).
    meshes = [
        o for o in bpy.context.scene.objects
        if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)
    ]
    if len(arms) != 1 or len(meshes) != 1:
        raise RuntimeError(f"expected one armature and one mesh, got {len(arms)} and {len(meshes)}")
    return arms[0], meshes[0]


def action_frames(arm, n):
    ad = arm.animation_data
    if ad is None or ad.action is None:
        raise RuntimeError("the imported armature has no action")
    lo, hi = ad.action.frame_range
    frames = np.linspace(lo, hi, n)
    if abs((hi - lo) - (n - 1)) > 1e-3:
        print(f"  note: action spans {lo}..{hi} for {n} keys", file=sys.stderr)
    return frames


def sample(obj, frames):
    scene = bpy.context.scene
    out = []
    for f in frames:
        fi = int(np.floor(f))
        scene.frame_set(fi, subframe=float(f - fi))
        dg = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(dg)
        me = ev.data
        buf = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", buf)
        p = buf.reshape(-1, 3).astype(np.float64)
        m = np.array(ev.matrix_world, dtype=np.float64)
        out.append(p @ m[:3, :3].T + m[:3, 3])
    return np.stack(out)


def rest_positions(obj):
    me = obj.data
    buf = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", buf)
    m = np.array(obj.matrix_world, dtype=np.float64)
    return buf.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def match_vertices(blender_rest, true_rest):
    """Index into Blender's vertices for each true vertex (nearest rest)."""
    if len(blender_rest) == len(true_rest) and np.abs(blender_rest - true_rest).max() < 1e-4:
        return np.arange(len(true_rest)), 0.0
    idx = np.empty(len(true_rest), dtype=np.int64)
    dist = np.empty(len(true_rest))
    for s in range(0, len(true_rest), 512):
        d = ((true_rest[s:s + 512, None, :] - blender_rest[None, :, :]) ** 2).sum(-1)
        idx[s:s + 512] = d.argmin(1)
        dist[s:s + 512] = np.sqrt(d.min(1))
    return idx, float(dist.max())


def scores(posed, truth, diag):
    d = np.linalg.norm(posed - truth, axis=-1)
    return 100.0 * np.sqrt((d ** 2).mean()) / diag, 100.0 * d.mean() / diag


def select_only(*objs, active):
    bpy.ops.object.select_all(action="DESELECT")
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = active


def unweighted_count(mesh_obj):
    n = 0
    for v in mesh_obj.data.vertices:
        if sum(g.weight for g in v.groups) <= 1e-6:
            n += 1
    return n


def run_character(d, name):
    meta = json.loads((d / f"{name}.json").read_text())
    nv, nf = meta["vertices"], meta["frames"]
    truth = np.fromfile(d / f"{name}_frames.bin", dtype="<f4").reshape(nf, nv, 3).astype(np.float64)
    true_rest = np.fromfile(d / f"{name}_rest.bin", dtype="<f4").reshape(nv, 3).astype(np.float64)
    diag = float(np.linalg.norm(true_rest.max(0) - true_rest.min(0)))

    arm, mesh = import_character(d / f"{name}.glb")
    frames = action_frames(arm, nf)
    # Rest positions as Blender shows them without the armature.
    arm.data.pose_position = "REST"
    bpy.context.view_layer.update()
    b_rest = sample(mesh, [frames[0]])[0]
    arm.data.pose_position = "POSE"
    idx, match_err = match_vertices(b_rest, true_rest)

    # Sanity: the imported TRUE weights replay the true frames.
    sane_rmse, sane_mae = scores(sample(mesh, frames)[:, idx], truth, diag)

    # Bone heat on the true skeleton.
    mesh.vertex_groups.clear()
    for m in list(mesh.modifiers):
        mesh.modifiers.remove(m)
    select_only(mesh, active=mesh)
    bpy.ops.object.parent_clear(type="CLEAR_KEEP_TRANSFORM")
    arm.data.pose_position = "REST"
    bpy.context.scene.frame_set(int(frames[0]))
    bpy.context.view_layer.update()
    select_only(mesh, arm, active=arm)
    t0 = time.perf_counter()
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    seconds = time.perf_counter() - t0
    arm.data.pose_position = "POSE"
    unweighted = unweighted_count(mesh)
    rmse, mae = scores(sample(mesh, frames)[:, idx], truth, diag)
    return {
        "character": name,
        "vertices": nv,
        "blender_vertices": len(b_rest),
        "match_max_m": match_err,
        "bones": meta["bones"],
        "frames": nf,
        "true_weights_rmse": sane_rmse,
        "true_weights_mae": sane_mae,
        "rmse": rmse,
        "mae": mae,
        "unweighted": unweighted,
        "seconds": seconds,
    }


def section(rows):
    lines = [
        HEADING,
        "",
        f"Command: `.venv/bin/python bench/bench_blender_autoweights.py` (bpy {bpy.app.version_string}, "
        f"{platform.processor() or platform.machine()}, 2 cores, shared). Peer for the table above: "
        "each procedural character (`synth_export` example, seed 0, 24 frames) is imported with "
        f"Blender's glTF importer (bone heuristic {BONE_HEURISTIC}); its imported weights are cleared "
        "and the mesh is parented to the TRUE skeleton with automatic weights (bone heat, "
        "`parent_set(type='ARMATURE_AUTO')`), then the true clip is replayed and the evaluated "
        "vertices are compared with the true frames. RMSE / MAE in % of the rest bounding-box "
        "diagonal (same metric as the table above); unweighted: vertices bone heat left without any "
        "weight (they stay at rest); seconds: the `parent_set` call alone. True-weights sanity: the "
        "same replay with the imported true weights, before clearing (must be ~0).",
        "",
        "| character | RMSE % | MAE % | unweighted vertices | seconds | true-weights RMSE % |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['character']} | error: {r['error'][:80]} | | | | |")
            continue
        lines.append(
            f"| {r['character']} | {r['rmse']:.3f} | {r['mae']:.3f} | {r['unweighted']} / {r['vertices']} | "
            f"{r['seconds']:.2f} | {r['true_weights_rmse']:.1e} |"
        )
    lines += [
        "",
        "Bone heuristic matters: TEMPERANCE (used here) points each imported bone at its child, as on "
        "a hand-made Blender rig; with BLENDER every bone keeps its joint's axes, so bones do not lie "
        "along the limbs and bone heat is worse (one run, `--bone-heuristic=BLENDER --no-write`: "
        "biped 1.281 %, snake 0.248 %, quadruped 0.987 %, flyer 0.409 %, hinged_box 11.914 % RMSE). "
        "hinged_box has rigid parts with 0/1 true weights: bone heat blends the base into the lid "
        "and doors, hence the large error (no \"failed to find solution\" here: 0 unweighted "
        "vertices; with FORTUNE 49 were left unweighted).",
        "",
    ]
    return "\n".join(lines)


def write_results(text_section):
    path = ROOT / "bench" / "RESULTS.md"
    text = path.read_text()
    pat = re.compile(re.escape(HEADING) + r"\n.*?(?=\n## |\Z)", re.S)
    if pat.search(text):
        text = pat.sub(lambda _: text_section.rstrip("\n") + "\n", text)
    else:
        anchor = re.search(r"## Rig from motion quality \(issue 4\)\n.*?(?=\n## |\Z)", text, re.S)
        if anchor is None:
            text = text.rstrip("\n") + "\n\n" + text_section
        else:
            end = anchor.end()
            text = text[:end] + "\n" + text_section.rstrip("\n") + "\n" + text[end:]
    path.write_text(text)


def main():
    write = "--no-write" not in sys.argv
    only = [a for a in sys.argv[1:] if not a.startswith("--")] or CHARACTERS
    with tempfile.TemporaryDirectory(prefix="limber_autoweights_") as tmp:
        d = Path(tmp)
        export(d)
        rows = []
        for name in only:
            try:
                r = run_character(d, name)
            except Exception as e:  # record and go on
                r = {"character": name, "error": str(e)}
            print(json.dumps(r), file=sys.stderr)
            rows.append(r)
    s = section(rows)
    print(s)
    if write:
        write_results(s)


if __name__ == "__main__":
    main()
