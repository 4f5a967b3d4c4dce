//! The animate-from-video quality table of `bench/RESULTS.md`: each case
//! a video of known motion rendered by the core renderer (see
//! `limber_testkit::video`), animated back at the pipeline's defaults,
//! with SFG's ablations (Table 3: w/o guidance, w/o ADT, w/o PSC).
//!
//! `cargo run --release -p limber-testkit --example afv_quality`

use std::time::Instant;

use limber_core::error::Result;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::shape_flow::GuidanceMeshes;
use limber_core::pipeline::animate_from_video::{Config, CorrectionUse};
use limber_testkit::synth::{self, Spec};
use limber_testkit::video::{asset_case, case, score_case, Case};

fn row(
    name: &str,
    variant: &str,
    case: &Case,
    config: &Config,
    guidance: Option<&GuidanceMeshes>,
) -> Result<()> {
    let t = Instant::now();
    let s = score_case(case, config, guidance)?;
    println!(
        "| {name} | {variant} | {} | {:.2} | {:.2} | {:.3} | {:.2} ({:.2}) | {:.1} |",
        case.truth.len(),
        s.error,
        s.floor,
        s.iou,
        s.jitter,
        s.true_jitter,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> Result<()> {
    let defaults = Config::default();
    println!("| character | variant | frames | vertex error % | rest-pose error % | IoU | jitter % (truth) | seconds |");
    println!("|---|---|---|---|---|---|---|---|");

    let quadruped = synth::quadruped_with(&Spec {
        seed: 3,
        detail: 1.0,
        frames: 16,
    })?;
    let walk = case(&quadruped, 96)?;
    row("quadruped walk (96 px)", "defaults", &walk, &defaults, None)?;
    let always = Config {
        correction: CorrectionUse::Always,
        ..defaults.clone()
    };
    row(
        "quadruped walk (96 px)",
        "+ PSC without guidance",
        &walk,
        &always,
        None,
    )?;

    let cabinet = synth::hinged_box_with(&Spec {
        seed: 2,
        detail: 1.0,
        frames: 12,
    })?;
    let video = case(&cabinet, 96)?;
    // The base never moves, so the true meshes are the root-space shapes
    // Eq. 9 wants: exact guidance, the bound of what a provider can give.
    let guidance = GuidanceMeshes::new(
        cabinet
            .frames
            .iter()
            .map(|f| TriMesh {
                positions: f.clone(),
                triangles: cabinet.mesh.triangles.clone(),
            })
            .collect(),
    )?;
    row(
        "cabinet of rigid parts (96 px)",
        "w/o guidance",
        &video,
        &defaults,
        None,
    )?;
    row(
        "cabinet of rigid parts (96 px)",
        "exact guidance",
        &video,
        &defaults,
        Some(&guidance),
    )?;
    let no_adt = Config {
        advection_diffusion: false,
        ..defaults.clone()
    };
    row(
        "cabinet of rigid parts (96 px)",
        "exact guidance, w/o ADT",
        &video,
        &no_adt,
        Some(&guidance),
    )?;
    let no_psc = Config {
        correction: CorrectionUse::Never,
        ..defaults.clone()
    };
    row(
        "cabinet of rigid parts (96 px)",
        "exact guidance, w/o PSC",
        &video,
        &no_psc,
        Some(&guidance),
    )?;

    let cesium = asset_case("CesiumMan.glb", "", 12, 128)?;
    row(
        "CesiumMan walk (128 px)",
        "defaults",
        &cesium,
        &defaults,
        None,
    )?;
    let robot = asset_case("RobotExpressive.glb", "Walking", 12, 128)?;
    row(
        "RobotExpressive walk (128 px)",
        "defaults",
        &robot,
        &defaults,
        None,
    )?;
    Ok(())
}
