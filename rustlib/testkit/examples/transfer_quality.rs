//! The motion-transfer quality table of `bench/RESULTS.md` (MorphGS Table
//! A7's protocol, Table A6 and the staged-offsets ablation): procedural
//! sources of known skeleton and motion, filmed by a fixed camera, moved
//! onto targets of other proportions; beside each, the floor of the
//! unadapted target replaying the source's true clip by joint name.
//!
//! `cargo run --release -p limber-testkit --example transfer_quality [-- --full]`

use std::time::Instant;

use limber_core::error::Result;
use limber_core::pipeline::transfer_motion::{Config, PoseModel};
use limber_testkit::synth::{self, Character, Spec};
use limber_testkit::transfer::{floor, pair, score_with, ExactCorrespondences, Pair, Scores};

fn line(name: &str, variant: &str, s: &Scores, extra: &str) {
    println!(
        "| {name} | {variant} | {:.3} | {:.3} | {:.2} | {:.2} | {:.1} | {:.3} | {:.4} ({:.4}) | {extra} |",
        s.mpjpe,
        s.mpjpe_scaled,
        s.pck10,
        s.pck20,
        s.bone_length_error,
        s.motion_error,
        s.jitter,
        s.true_jitter
    );
}

fn run(p: &Pair, variant: &str, config: &Config) -> Result<()> {
    run_with(p, variant, config, None)
}

fn run_with(
    p: &Pair,
    variant: &str,
    config: &Config,
    matches: Option<&dyn limber_core::pipeline::transfer_motion::CorrespondenceProvider>,
) -> Result<()> {
    let t = Instant::now();
    let (s, _, report) = score_with(p, config, matches)?;
    let stages: Vec<String> = report
        .timings
        .iter()
        .map(|t| format!("{} {:.1} s", t.stage, t.seconds))
        .collect();
    line(
        &p.name,
        variant,
        &s,
        &format!(
            "IoU {:.3}, s {:.3}, {:.0} s ({})",
            report.mean_iou,
            report.global_scale,
            t.elapsed().as_secs_f64(),
            stages.join(", ")
        ),
    );
    Ok(())
}

fn legs(name: &str) -> bool {
    ["leg", "shin", "thigh", "arm", "foot"]
        .iter()
        .any(|k| name.contains(k))
}

fn main() -> Result<()> {
    let full = std::env::args().any(|a| a == "--full");
    if std::env::args().any(|a| a == "--runtime") {
        // The runtime case: 32 frames at 512 x 512, the defaults.
        let spec = Spec {
            seed: 3,
            detail: 1.0,
            frames: 32,
        };
        let t = synth::quadruped_with(&spec)?;
        let s = synth::stretched(&t, &|n| if legs(n) { 1.3 } else { 1.0 })?;
        let p = pair("quadruped, legs x1.3, 32 frames at 512 px", &t, &s, 512)?;
        println!("| pair | variant | MPJPE / L | MPJPE / L, scale aligned | PCK@0.1 | PCK@0.2 | bone length err % | motion err / L | jitter / L (true) | notes |");
        println!("|---|---|---|---|---|---|---|---|---|---|");
        line(
            &p.name,
            "floor: unadapted target, true clip by name",
            &floor(&p),
            "",
        );
        return run(&p, "MorphGS (pose network), defaults", &Config::default());
    }
    let (frames, resolution, iterations) = if full { (32, 512, 400) } else { (12, 256, 200) };
    let spec = Spec {
        seed: 3,
        detail: 1.0,
        frames,
    };
    // LIMBER_TRANSFER_CONFIG: a JSON config for experiments (default: the
    // pipeline's defaults at this run's iteration budget).
    let config: Config = match std::env::var("LIMBER_TRANSFER_CONFIG") {
        Ok(text) => serde_json::from_str(&text)
            .map_err(|e| limber_core::Error::input(format!("LIMBER_TRANSFER_CONFIG: {e}")))?,
        Err(_) => Config {
            iterations,
            stage1_iterations: iterations / 2,
            ..Config::default()
        },
    };
    let only = std::env::var("LIMBER_TRANSFER_ONLY").unwrap_or_default();
    let cases: Vec<(String, Character, Character)> = vec![
        {
            let t = synth::quadruped_with(&spec)?;
            let s = synth::stretched(&t, &|_| 1.0)?;
            ("quadruped, same proportions".into(), t, s)
        },
        {
            let t = synth::quadruped_with(&spec)?;
            let s = synth::stretched(&t, &|n| if legs(n) { 1.3 } else { 1.0 })?;
            ("quadruped, legs x1.3".into(), t, s)
        },
        {
            let t = synth::biped_with(&spec)?;
            let s = synth::stretched(&t, &|n| {
                if legs(n) {
                    0.75
                } else if n.contains("spine") || n.contains("chest") {
                    1.2
                } else {
                    1.0
                }
            })?;
            ("biped, limbs x0.75, torso x1.2".into(), t, s)
        },
        {
            let t = limber_testkit::transfer::asset_character("CesiumMan.glb", "", frames)?;
            // Its joints are unnamed in the file: the legs are the bones
            // whose heads sit below 45% of its height.
            let (lo, hi) = t.mesh.bounds();
            let knee = lo.z + 0.45 * (hi.z - lo.z);
            let legs: Vec<String> = t
                .skeleton
                .names
                .iter()
                .zip(&t.skeleton.armature_from_bone_rest)
                .filter(|(_, m)| m.w_axis.z < knee)
                .map(|(n, _)| n.clone())
                .collect();
            let s = synth::stretched(&t, &|n| {
                if legs.iter().any(|l| l == n) {
                    1.25
                } else {
                    1.0
                }
            })?;
            ("CesiumMan, legs x1.25".into(), t, s)
        },
    ];
    println!("| pair | variant | MPJPE / L | MPJPE / L, scale aligned | PCK@0.1 | PCK@0.2 | bone length err % | motion err / L | jitter / L (true) | notes |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for (name, target, source) in cases.iter().filter(|c| c.0.contains(only.as_str())) {
        let p = pair(name, target, source, resolution)?;
        line(
            name,
            "floor: unadapted target, true clip by name",
            &floor(&p),
            "",
        );
        run(&p, "MorphGS (pose network)", &config)?;
        if std::env::args().any(|a| a == "--ablations") || full {
            run(
                &p,
                "per-frame poses (Table A6)",
                &Config {
                    pose_model: PoseModel::PerFrame,
                    ..config.clone()
                },
            )?;
            let exact = ExactCorrespondences::of(source, &p.input.camera, 10)?;
            run_with(
                &p,
                "exact correspondences (L_keyp, every 10th vertex)",
                &config,
                Some(&exact),
            )?;
            run(
                &p,
                "offsets free from the start (D.4 ablation)",
                &Config {
                    offsets_from_start: true,
                    ..config.clone()
                },
            )?;
        }
    }
    Ok(())
}
