"""Rig-from-motion quality table (issue 4) on procedural characters with
known skeletons, weights and motion, with the pipeline's default settings.

Runs `cargo run --release -p limber-core --example rig_synth -- NAME` for each
character (the example rigs the character from its own animation and scores
the discovered skeleton against the true one with MagicArticulate's J2J / J2B
/ B2B protocol, x100), then rewrites the "Rig from motion quality" section of
bench/RESULTS.md.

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


def run(name):
    r = subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", "limber-core", "--example", "rig_synth", "--", name],
        cwd=ROOT, capture_output=True, text=True, timeout=1800,
    )
    if r.returncode != 0:
        return {"character": name, "error": r.stderr.strip()}
    return json.loads(r.stdout)


def main():
    rows = []
    for name in CHARACTERS:
        d = run(name)
        print(json.dumps(d)[:400], file=sys.stderr)
        if "error" in d:
            rows.append(f"| {name} | error: {d['error'][:80]} | | | | | | |")
            continue
        rep, s = d["report"], d["scores"]
        rows.append(
            f"| {name} | {s['j2j']:.2f} | {s['j2b']:.2f} | {s['b2b']:.2f} | "
            f"{rep['fit_rmse_percent_diagonal'][0]:.3f} | {rep['fit_mae_percent_diagonal'][0]:.3f} | "
            f"{rep['dense_joints']} -> {rep['bones']} | {d['seconds']:.1f} |"
        )
    # A real asset: CesiumMan's walk through the CLI (no true skeleton
    # score: its artist rig is a reference, not ground truth).
    import tempfile, time
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        t0 = time.time()
        r = subprocess.run([str(ROOT / "target" / "release" / "limber"), "rig", str(ROOT / "tests" / "fixtures" / "CesiumMan.glb"),
                            "-o", str(Path(tmp) / "out.glb"), "--report", str(report)], capture_output=True, text=True, timeout=1800)
        if r.returncode == 0:
            rep = json.loads(report.read_text())
            rows.append(
                f"| CesiumMan walk (`limber rig`) | - | - | - | {rep['fit_rmse_percent_diagonal'][0]:.3f} | "
                f"{rep['fit_mae_percent_diagonal'][0]:.3f} | {rep['joints']['dense']} -> {rep['joints']['bones']} | {time.time() - t0:.1f} |"
            )
        else:
            rows.append(f"| CesiumMan walk | error: {r.stderr.strip()[:80]} | | | | | | |")
    section = "\n".join([
        "## Rig from motion quality (issue 4)",
        "",
        f"Command: `.venv/bin/python bench/bench_rig_quality.py` ({platform.processor() or platform.machine()}, "
        "2 cores, shared). Default `rig_from_motion::Config`; each character rigged from its own "
        "24-frame example clip. J2J / J2B / B2B: MagicArticulate's protocol (largest side to 1, bones "
        "sampled every 0.005, symmetric mean Chamfer, x100) against the true skeleton; RMSE / MAE in % "
        "of the rest bounding-box diagonal; joints: dense -> final bones.",
        "",
        "| character | J2J | J2B | B2B | RMSE % | MAE % | joints | seconds |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        "Peer: Blender's automatic weights on the true skeleton, next section "
        "(`bench/bench_blender_autoweights.py`). Not measured yet: Dem Bones on CesiumMan's walk.",
        "",
    ])
    path = ROOT / "bench" / "RESULTS.md"
    text = path.read_text()
    text = re.sub(r"## Rig from motion quality \(issue 4\)\n.*?(?=\n## )", section, text, flags=re.S)
    path.write_text(text)


if __name__ == "__main__":
    main()
