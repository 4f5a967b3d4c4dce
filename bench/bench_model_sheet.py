"""Model-sheet quality and runtime tables (issue 5) on synthetic sheets with
known answers, with the ablations of the paper's Fig. 10-11.

Runs `cargo run --release -p limber-core --example sheet_quality` (the whole
pipeline on `synth::model_sheet` sheets: a flat-coloured figure drawn from
3 to 8 yaws with outlines and boundary lines, each view distorted by its own
smooth warp, eyes and a star as decals, and a base mesh of other
proportions), then rewrites the "Model sheets quality" section of
bench/RESULTS.md.

    .venv/bin/python bench/bench_model_sheet.py
"""
import json
import platform
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(*args):
    r = subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", "limber-core", "--example", "sheet_quality", "--", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=3600,
    )
    if r.returncode != 0:
        sys.exit(f"sheet_quality failed: {r.stderr.strip()}")
    return [json.loads(line) for line in r.stdout.splitlines() if line.strip()]


def pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def quality_row(d):
    iou = d["iou_mean"]
    decal = d["decal_error"]
    decal_text = "-" if decal is None else f"{100 * decal['mean_fraction']:.2f} / {100 * decal['max_fraction']:.2f}"
    return (
        f"| {d['variant']} | {d['views']} | {iou['base']:.3f} | {iou['cameras']:.3f} | "
        f"{iou['deformation']:.3f} | {iou['ray_warps']:.3f} | {pct(d['label_accuracy_seen'])} | "
        f"{pct(d['label_accuracy_unseen'])} | {d['palette']['found']}/{d['palette']['true']} | "
        f"{d['palette']['mean_delta_e']:.2f} | "
        f"{decal_text} |"
    )


def main():
    ablation = run("--views", "4", "--resolution", "256", "--ablations")
    quality = run("--views", "3,8", "--resolution", "256")
    runtime = run("--views", "3,8", "--resolution", "1024")
    for d in ablation + quality + runtime:
        print(json.dumps({k: d[k] for k in ("variant", "views", "resolution", "iou_mean", "seconds_total")}),
              file=sys.stderr)
    goal = {3: (30, 60), 8: (60, 180)}
    runtime_rows = []
    for d in runtime:
        ours, paper = goal[d["views"]][0], goal[d["views"]][1]
        stages = ", ".join(f"{n} {t:.1f}" for n, t in d["timings_s"] if t >= 0.05)
        runtime_rows.append(
            f"| {d['views']} | {d['resolution']} | {d['triangles']} | {d['seconds_total']:.1f} | "
            f"{ours} | {d['seconds_total'] / ours:.2f} | {paper} (RTX 4090) | {stages} |"
        )
    head = ("| variant | views | IoU base | IoU cameras | IoU deformation | IoU ray warps | "
            "labels seen % | labels unseen % | palette | palette dE | decal error % diag (mean / max) |")
    rule = "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    section = "\n".join([
        "## Model sheets quality (issue 5)",
        "",
        f"Command: `.venv/bin/python bench/bench_model_sheet.py` ({platform.processor() or platform.machine()}, "
        "2 cores, shared; one run). Default `model_sheet::Config`, the classical dark-stroke line "
        "extractor. Sheets from `synth::model_sheet` (seed 0): a 5-colour figure of 11 closed parts "
        "drawn with 2 px outlines and part-boundary lines (at 256 px), every view jittered in scale "
        "and offset and distorted by its own smooth B-spline warp of 4 px peak, two eyes and a back "
        "star as decals; the base mesh has a 12 % larger head, shorter and thicker limbs, a wider "
        "torso, a tenth of the truth's triangles and colours off by 7 dE. IoU: mean per-view "
        "silhouette IoU after each stage (Fig. 12; the last against the inversely warped drawing "
        "mask). Labels: triangle palette labels against the truth's (nearest truth face), on "
        "triangles some view sees and on the rest. Palette: colours found / true and mean CIELAB "
        "dE76 of the matched pairs. Decals: symmetric nearest-point distance to the true decal "
        "points in % of the truth's bounding-box diagonal.",
        "",
        "Ablations (Fig. 10-11) on the 4-view sheet at 256 px:",
        "",
        head, rule,
        *[quality_row(d) for d in ablation],
        "",
        "3 and 8 views at 256 px:",
        "",
        head, rule,
        *[quality_row(d) for d in quality],
        "",
        "Runtime at 1024 x 1024, whole pipeline (decomposition to decals), against the issue's goals "
        "on 2 CPU cores and the paper's times on an RTX 4090 (1 and 3 minutes):",
        "",
        "| views | px | base triangles | seconds | goal s | ratio to goal | paper s | stages (s) |",
        "|---:|---:|---:|---:|---:|---:|---|---|",
        *runtime_rows,
        "",
    ])
    path = ROOT / "bench" / "RESULTS.md"
    text = path.read_text()
    if "## Model sheets quality (issue 5)" in text:
        text = re.sub(r"## Model sheets quality \(issue 5\)\n.*?(?=\n## |\Z)", section, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text)


if __name__ == "__main__":
    main()
