//! The model-sheet quality table: the whole pipeline on synthetic sheets
//! with known answers, and the ablations of Fig. 10-11.
//!
//! `cargo run --release -p limber-core --example sheet_quality -- [--views K,K]
//! [--resolution R] [--seeds N] [--ablations] [--config CONFIG.json]` prints one JSON object per
//! run (one line each): per-view silhouette IoU after each stage (Fig. 12),
//! triangle label accuracy on seen and unseen triangles, palette delta E,
//! decal position error and per-stage seconds. `bench/bench_model_sheet.py`
//! turns the lines into the tables of `bench/RESULTS.md`.

use std::time::Instant;

use glam::Vec3;
use limber_core::job::Job;
use limber_core::pipeline::model_sheet::{self as sheet, metrics, Config, Input};
use limber_core::provider::dark_strokes::DarkStrokes;
use limber_testkit::synth::model_sheet::{synthetic_sheet, SheetSpec, SyntheticSheet};
use serde_json::json;

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().sum::<f64>() / v.len() as f64
}

/// Scores one run against the sheet's truth.
fn score(
    s: &SyntheticSheet,
    out: &sheet::Output,
    report: &sheet::Report,
) -> limber_core::Result<serde_json::Value> {
    let positions: Vec<Vec3> = out.positions.iter().map(|&p| Vec3::from(p)).collect();
    let triangles = &s.base.triangles;
    let truth_labels =
        metrics::transfer_labels(&positions, triangles, &s.truth, &s.truth_face_labels)?;
    let palette = metrics::match_palette(&out.palette, &s.truth_palette)?;
    let seen = metrics::seen_faces(&positions, triangles, &out.cameras)?;
    let unseen: Vec<bool> = seen.iter().map(|&b| !b).collect();
    let acc_seen = metrics::label_accuracy(
        &out.face_labels,
        &truth_labels,
        &palette.pred_to_truth,
        &seen,
    )?;
    let acc_unseen = metrics::label_accuracy(
        &out.face_labels,
        &truth_labels,
        &palette.pred_to_truth,
        &unseen,
    )?;
    let diagonal = metrics::bounding_diagonal(&s.truth);
    let truth_points: Vec<Vec3> = s
        .true_decals
        .iter()
        .flat_map(|d| d.points.iter().map(|&p| Vec3::from(p)))
        .collect();
    let points: Vec<Vec3> = out.decals.points.iter().map(|&p| Vec3::from(p)).collect();
    let decal = if points.is_empty() || truth_points.is_empty() {
        serde_json::Value::Null
    } else {
        serde_json::to_value(metrics::decal_position_error(
            &points,
            &truth_points,
            diagonal,
        )?)
        .unwrap_or(serde_json::Value::Null)
    };
    Ok(json!({
        "iou_mean": {
            "base": mean(&report.iou.base),
            "cameras": mean(&report.iou.cameras),
            "deformation": mean(&report.iou.deformation),
            "ray_warps": mean(&report.iou.ray_warps),
        },
        "iou": report.iou,
        "label_accuracy_seen": acc_seen.accuracy,
        "label_accuracy_unseen": acc_unseen.accuracy,
        "faces_seen": acc_seen.faces,
        "faces_unseen": acc_unseen.faces,
        "palette": {"found": out.palette.len(), "true": s.truth_palette.len(),
                    "mean_delta_e": palette.mean_delta_e, "max_delta_e": palette.max_delta_e},
        "decal_error": decal,
        "timings_s": report.timings,
        "seconds_total": report.seconds_total,
    }))
}

fn ablations(base: &Config) -> Vec<(&'static str, Config)> {
    let full = base.clone();
    let mut no_deform = full.clone();
    no_deform.stages.deformation = false;
    let mut no_warps = full.clone();
    no_warps.stages.ray_warps = false;
    let mut img_only = full.clone();
    img_only.warps.lambda_cons = 0.0;
    let mut cons_only = full.clone();
    cons_only.warps.lambda_img = 0.0;
    vec![
        ("full", full),
        ("no deformation", no_deform),
        ("no ray warps", no_warps),
        ("image loss only", img_only),
        ("consistency loss only", cons_only),
    ]
}

fn main() -> limber_core::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let views: Vec<usize> = value("--views")
        .unwrap_or_else(|| "3,8".into())
        .split(',')
        .filter_map(|v| v.trim().parse().ok())
        .collect();
    let resolution: u32 = value("--resolution")
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    let seeds: u64 = value("--seeds").and_then(|v| v.parse().ok()).unwrap_or(1);
    let base: Config = match value("--config") {
        Some(path) => limber_core::io::read_json(std::path::Path::new(&path))?,
        None => Config::default(),
    };
    let configs = if args.iter().any(|a| a == "--ablations") {
        ablations(&base)
    } else {
        vec![("full", base)]
    };
    for &k in &views {
        for seed in 0..seeds {
            let built = Instant::now();
            let s = synthetic_sheet(&SheetSpec::at_resolution(k, resolution, seed))?;
            let synth_seconds = built.elapsed().as_secs_f64();
            let input = Input {
                mesh: s.base.clone(),
                vertex_colours: Some(s.base_colours.clone()),
                views: s.views.clone(),
                decals: s.decal_masks.clone(),
            };
            for (name, config) in &configs {
                let (out, report) =
                    sheet::run(&input, config, &DarkStrokes::default(), &Job::new())?;
                let mut line = score(&s, &out, &report)?;
                line["variant"] = json!(name);
                line["views"] = json!(k);
                line["resolution"] = json!(resolution);
                line["seed"] = json!(seed);
                line["triangles"] = json!(s.base.triangle_count());
                line["synth_seconds"] = json!(synth_seconds);
                line["threads"] = json!(rayon::current_num_threads());
                println!("{line}");
            }
        }
    }
    Ok(())
}
