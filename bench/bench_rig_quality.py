"""Rig-from-motion quality table (issue 4) on procedural characters with
known skeletons, weights and motion, with the pipeline's default settings.

Runs `cargo run --release -p limber-core --example rig_synth -- NAME` for each
character (the example rigs the character from its own animation and scores
the discovered skeleton against the true one with MagicArticulate's J2J / J2B
/ B2B protocol, x100), runs Dem Bones on the same vertex motion as the peer
(`dem_bones_peer.py`), times the 20k-vertex speed case, then rewrites the
"Rig from motion quality" section of bench/RESULTS.md.

    .venv/bin/python bench/bench_rig_quality.py
"""
import json
import platform
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHARACTERS = ["biped", "snake", "quadruped", "flyer", "hinged_box"]
# The speed goal's example motion: the biped with segment and ring counts
# x2.4 (21k vertices), a 30-frame clip.
SPEED_CASE = ("biped", ["--detail", "2.4", "--frames", "30"])

sys.path.insert(0, str(Path(__file__).resolve().parent))
import dem_bones_peer  # noqa: E402


def cargo_example(name, args, timeout=1800):
    return subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", "limber-core", "--example", name, "--", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout,
    )


def run(name, extra=()):
    r = cargo_example("rig_synth", [name, *extra])
    if r.returncode != 0:
        return {"character": name, "error": r.stderr.strip()}
    return json.loads(r.stdout)


def peer(source, extra, bone_counts, tmp):
    """Dem Bones on the same motion at each bone count: {count: result}."""
    motion = Path(tmp) / f"motion_{Path(source).stem}"
    r = cargo_example("motion_dump", [source, *extra, str(motion)])
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip())
    return {b: dem_bones_peer.fit(motion, b) for b in dict.fromkeys(bone_counts)}


def peer_cells(results, true_bones, ours):
    t, o = results[true_bones], results[ours]
    return f"{t['rmse_percent']:.3f} ({true_bones}) | {o['rmse_percent']:.3f} ({ours}) | {o['seconds']:.1f}"


def rbf_cell(rep):
    """RMSE of the paper's skin (summed RBF weights) on the same bone motion,
    where the weights were then solved from the motion; else the skin source."""
    rbf = rep.get("rbf_skin_rmse_percent_diagonal") or []
    if rbf and rbf[0] is not None:
        return f"{rbf[0]:.3f}"
    if rep.get("joint_source") == "rigid_parts":
        return "- (rigid parts)"
    return "-"



def main():
    import tempfile
    import time

    rows = []
    tmp_dir = tempfile.TemporaryDirectory()
    tmp = tmp_dir.name
    for name in CHARACTERS:
        d = run(name)
        print(json.dumps(d)[:400], file=sys.stderr)
        if "error" in d:
            rows.append(f"| {name} | error: {d['error'][:80]} | | | | | | | | | | |")
            continue
        rep, s = d["report"], d["scores"]
        true_bones = len(d["true_joints"])
        dem = peer(name, [], [true_bones, rep["bones"]], tmp)
        rows.append(
            f"| {name} | {s['j2j']:.2f} | {s['j2b']:.2f} | {s['b2b']:.2f} | "
            f"{rep['fit_rmse_percent_diagonal'][0]:.3f} | {rbf_cell(rep)} | {rep['fit_mae_percent_diagonal'][0]:.3f} | "
            f"{rep['dense_joints']} -> {rep['bones']} | {d['seconds']:.1f} | {peer_cells(dem, true_bones, rep['bones'])} |"
        )
    # A real asset: CesiumMan's walk through the CLI (no true skeleton
    # score: its artist rig is a reference, not ground truth), with the
    # default settings and with a bone budget of the artist rig's 19.
    fixture = ROOT / "tests" / "fixtures" / "CesiumMan.glb"
    for label, config in [("", {}), (", `max_bones` 19", {"max_bones": 19})]:
        report = Path(tmp) / "report.json"
        config_path = Path(tmp) / "config.json"
        config_path.write_text(json.dumps(config))
        t0 = time.time()
        r = subprocess.run([str(ROOT / "target" / "release" / "limber"), "rig", str(fixture),
                            "-o", str(Path(tmp) / "out.glb"), "--report", str(report),
                            "--config", str(config_path)], capture_output=True, text=True, timeout=1800)
        seconds = time.time() - t0
        if r.returncode == 0:
            out = json.loads(report.read_text())
            rep = out["report"]
            ours = out["joints"]["bones"]
            dem = peer(str(fixture), [], [19, ours], tmp)
            rows.append(
                f"| CesiumMan walk (`limber rig`{label}) | - | - | - | {rep['fit_rmse_percent_diagonal'][0]:.3f} | "
                f"{rbf_cell(rep)} | {rep['fit_mae_percent_diagonal'][0]:.3f} | {out['joints']['dense']} -> {ours} | "
                f"{seconds:.1f} | {peer_cells(dem, 19, ours)} |"
            )
        else:
            rows.append(f"| CesiumMan walk{label} | error: {r.stderr.strip()[:80]} | | | | | | | | | | |")
    # The speed goal: 20k vertices, 30 frames, under 60 s on 2 cores.
    name, extra = SPEED_CASE
    d = run(name, extra)
    if "error" in d:
        speed = f"error: {d['error'][:200]}"
    else:
        rep = d["report"]
        dem = peer(name, extra, [rep["bones"]], tmp)[rep["bones"]]
        stages = ", ".join(f"{k} {v:.1f} s" for k, v in rep["timings"])
        speed = (
            f"| {name} x{extra[1]} | {d['vertices']} | {d['frames']} | {d['seconds']:.1f} | {stages} | "
            f"{rep['fit_rmse_percent_diagonal'][0]:.3f} | {rep['bones']} | {dem['seconds']:.1f} | "
            f"{dem['rmse_percent']:.3f} | {d['seconds'] / dem['seconds']:.2f}x |"
        )
    tmp_dir.cleanup()
    section = "\n".join([
        "## Rig from motion quality (issue 4)",
        "",
        f"Command: `.venv/bin/python bench/bench_rig_quality.py` ({platform.processor() or platform.machine()}, "
        "2 cores, shared; needs `pip install -r bench/requirements-peers.txt`). Default "
        "`rig_from_motion::Config`; each character rigged from its own 24-frame example clip. "
        "J2J / J2B / B2B: MagicArticulate's protocol (largest side to 1, bones sampled every 0.005, "
        "symmetric mean Chamfer, x100) against the true skeleton; RMSE / MAE in % of the rest "
        "bounding-box diagonal; joints: dense -> final bones.",
        "",
        "Peer in the same run: Dem Bones (py-dem-bones 0.13.1, `bench/dem_bones_peer.py`: library "
        "defaults, 4 influences) on the same vertex motion, at the true skeleton's bone count and at "
        "ours (bone count in brackets); its errors are computed from its weights and transforms by the "
        "same definition as ours. Dem Bones fits free rigid transforms per bone and frame (no "
        "hierarchy, no fixed lengths), so at equal bone count it bounds what a skinning decomposition "
        "reaches on the clip.",
        "",
        "RMSE %: the output rig, with joint positions learnt in the refinement (`Config::learn_joints`) "
        "and the skin solved from the motion (`Config::solve_skin_weights`, three solves with bone-motion "
        "refits between them); RBF-skin RMSE %: the paper's skin (dense RBF weights summed per bone) on "
        "the refined rig, before the solves; a rigid-part rig starts from weight 1 per part instead.",
        "",
        "| character | J2J | J2B | B2B | RMSE % | RBF-skin RMSE % | MAE % | joints | seconds | Dem Bones RMSE % (true bones) | Dem Bones RMSE % (our bones) | Dem Bones seconds |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        "Speed goal (a 20k-vertex, 30-frame example motion in under 60 s on 2 cores): the biped "
        "with its segment and ring counts scaled (`rig_synth --detail 2.4 --frames 30`), whole "
        "pipeline, beside Dem Bones on the same motion at our bone count.",
        "",
        "| character | vertices | frames | seconds | stages | RMSE % | bones | Dem Bones seconds | Dem Bones RMSE % | ours / Dem Bones time |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|",
        speed,
        "",
        "Second peer: Blender's automatic weights on the true skeleton, next section "
        "(`bench/bench_blender_autoweights.py`).",
        "",
    ])
    path = ROOT / "bench" / "RESULTS.md"
    text = path.read_text()
    text = re.sub(r"## Rig from motion quality \(issue 4\)\n.*?(?=\n## )", section, text, flags=re.S)
    path.write_text(text)


if __name__ == "__main__":
    main()
