//! The animate-from-video quality table of `bench/RESULTS.md`: each case
//! a video of known motion rendered by the core renderer (see
//! `limber_testkit::video`), animated back at the pipeline's defaults,
//! with SFG's ablations (Table 3: w/o guidance, w/o ADT, w/o PSC).
//!
//! `cargo run --release -p limber-testkit --example afv_quality [-- --full]`

use std::time::Instant;

use limber_core::error::Result;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::shape_flow::GuidanceMeshes;
use limber_core::pipeline::animate_from_video::{Config, CorrectionUse};
use limber_testkit::synth::{self, Spec};
use limber_testkit::video::{asset_case, case, score_case, Case};

/// The rigid-only floor of a case: its root motion alone fitted
/// (`local_motion: false`), vertex error % and PMD x 10^3.
fn rigid_floor(case: &Case) -> Result<(f64, f64)> {
    let rigid = Config {
        local_motion: false,
        ..Config::default()
    };
    let s = score_case(case, &rigid, None)?;
    Ok((s.error, s.pmd))
}

fn row(
    name: &str,
    variant: &str,
    case: &Case,
    config: &Config,
    guidance: Option<&GuidanceMeshes>,
    rigid: (f64, f64),
) -> Result<()> {
    let t = Instant::now();
    let s = score_case(case, config, guidance)?;
    println!(
        "| {name} | {variant} | {} | {:.2} | {:.1} | {:.2} / {:.2} ({:.1}) | {:.3} | {:.2} ({:.2}) | {:.1} |",
        case.truth.len(),
        s.error,
        s.pmd,
        s.floor,
        rigid.0,
        rigid.1,
        s.iou,
        s.jitter,
        s.true_jitter,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `--full`: the video size, 24 frames at 512x512, each character
/// at the defaults beside its floors (no ablations: minutes per row).
fn full() -> Result<()> {
    let defaults = Config::default();
    let quadruped = synth::quadruped_with(&Spec {
        seed: 3,
        detail: 1.0,
        frames: 24,
    })?;
    let cabinet = synth::hinged_box_with(&Spec {
        seed: 2,
        detail: 1.0,
        frames: 24,
    })?;
    let cases = [
        ("quadruped walk (512 px)", case(&quadruped, 512)?),
        ("cabinet of rigid parts (512 px)", case(&cabinet, 512)?),
        (
            "CesiumMan walk (512 px)",
            asset_case("CesiumMan.glb", "", 24, 512)?,
        ),
        (
            "RobotExpressive walk (512 px)",
            asset_case("RobotExpressive.glb", "Walking", 24, 512)?,
        ),
    ];
    for (name, c) in &cases {
        let rigid = rigid_floor(c)?;
        row(name, "defaults", c, &defaults, None, rigid)?;
    }
    Ok(())
}

fn main() -> Result<()> {
    let defaults = Config::default();
    if std::env::args().any(|a| a == "--full") {
        println!("| character | variant | frames | vertex error % | PMD x10^3 | floors: rest / rigid-only % (rigid PMD) | IoU | jitter % (truth) | seconds |");
        println!("|---|---|---|---|---|---|---|---|---|");
        return full();
    }
    println!("| character | variant | frames | vertex error % | PMD x10^3 | floors: rest / rigid-only % (rigid PMD) | IoU | jitter % (truth) | seconds |");
    println!("|---|---|---|---|---|---|---|---|---|");

    let quadruped = synth::quadruped_with(&Spec {
        seed: 3,
        detail: 1.0,
        frames: 16,
    })?;
    let walk = case(&quadruped, 96)?;
    let walk_rigid = rigid_floor(&walk)?;
    row(
        "quadruped walk (96 px)",
        "defaults",
        &walk,
        &defaults,
        None,
        walk_rigid,
    )?;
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
        walk_rigid,
    )?;
    let no_reg = Config {
        w_arap: 0.0,
        w_normal: 0.0,
        ..defaults.clone()
    };
    row(
        "quadruped walk (96 px)",
        "w/o ARAP/NC",
        &walk,
        &no_reg,
        None,
        walk_rigid,
    )?;

    let cabinet = synth::hinged_box_with(&Spec {
        seed: 2,
        detail: 1.0,
        frames: 12,
    })?;
    let video = case(&cabinet, 96)?;
    let cabinet_rigid = rigid_floor(&video)?;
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
        cabinet_rigid,
    )?;
    row(
        "cabinet of rigid parts (96 px)",
        "exact guidance",
        &video,
        &defaults,
        Some(&guidance),
        cabinet_rigid,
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
        cabinet_rigid,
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
        cabinet_rigid,
    )?;
    let no_reg = Config {
        w_arap: 0.0,
        w_normal: 0.0,
        ..defaults.clone()
    };
    row(
        "cabinet of rigid parts (96 px)",
        "exact guidance, w/o ARAP/NC",
        &video,
        &no_reg,
        Some(&guidance),
        cabinet_rigid,
    )?;

    let cesium = asset_case("CesiumMan.glb", "", 12, 128)?;
    let cesium_rigid = rigid_floor(&cesium)?;
    row(
        "CesiumMan walk (128 px)",
        "defaults",
        &cesium,
        &defaults,
        None,
        cesium_rigid,
    )?;
    let robot = asset_case("RobotExpressive.glb", "Walking", 12, 128)?;
    let robot_rigid = rigid_floor(&robot)?;
    row(
        "RobotExpressive walk (128 px)",
        "defaults",
        &robot,
        &defaults,
        None,
        robot_rigid,
    )?;
    Ok(())
}
