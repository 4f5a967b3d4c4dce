//! `limber info FILE.glb`: a JSON summary of a glTF file on stdout.

use std::path::{Path, PathBuf};

use limber_core::io::gltf;
use limber_core::io::scene::{Channel, Scene};

use crate::common::Failure;

/// Print a JSON summary of a glTF file: meshes, skins, clips, point sets.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The glTF file (.glb or .gltf).
    #[arg(value_name = "FILE.glb")]
    pub input: PathBuf,
    #[command(flatten)]
    pub read: crate::common::ReadArgs,
}

pub fn run(args: Args) -> Result<(), Failure> {
    let scene = gltf::read_path_with(&args.input, &args.read.options())?;
    let text =
        serde_json::to_string_pretty(&summary(&args.input, &scene)).map_err(|e| Failure {
            code: 1,
            message: format!("cannot format the summary: {e}"),
        })?;
    println!("{text}");
    Ok(())
}

/// The JSON summary `limber info` prints.
fn summary(path: &Path, scene: &Scene) -> serde_json::Value {
    use serde_json::json;
    let meshes: Vec<_> = scene
        .meshes
        .iter()
        .map(|m| {
            json!({
                "name": m.name,
                "vertices": m.positions.len(),
                "triangles": m.triangles.len(),
                "morph_targets": m.morph_targets.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
                "skeleton": m.skin.as_ref().map(|s| s.skeleton),
                "normals": m.normals.is_some(),
                "uvs": m.uvs.is_some(),
                "colors": m.colors.is_some(),
            })
        })
        .collect();
    let skins: Vec<_> = scene
        .skeletons
        .iter()
        .map(|s| json!({"name": s.name, "joints": s.joint_names.len()}))
        .collect();
    let clips: Vec<_> = scene
        .clips
        .iter()
        .map(|c| {
            let duration = match (c.times.first(), c.times.last()) {
                (Some(a), Some(b)) => (b - a) as f64,
                _ => 0.0,
            };
            let morph = c
                .channels
                .iter()
                .filter(|ch| matches!(ch, Channel::MorphWeights { .. }))
                .count();
            json!({
                "name": c.name,
                "duration_s": duration,
                "keys": c.times.len(),
                "channels": c.channels.len(),
                "morph_channels": morph,
            })
        })
        .collect();
    let points: Vec<_> = scene
        .point_sets
        .iter()
        .map(|p| json!({"name": p.name, "points": p.positions.len(), "colors": p.colors.is_some()}))
        .collect();
    json!({
        "file": path.display().to_string(),
        "meshes": meshes,
        "skins": skins,
        "clips": clips,
        "point_sets": points,
    })
}
