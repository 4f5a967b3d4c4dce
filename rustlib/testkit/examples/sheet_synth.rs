//! Writes a synthetic model sheet with its ground truth
//! (`limber_testkit::synth::model_sheet`), for the CLI, the Blender tests and
//! the README demo:
//! `cargo run -p limber-testkit --release --example sheet_synth -- OUT_DIR
//! [--views K] [--resolution R] [--seed S]`.
//!
//! Files in OUT_DIR:
//! - `view_<k>.png`: drawing k, RGBA 8-bit sRGB, alpha = the mask;
//! - `decal_<i>.png`: decal mask i (white = set, opaque), same size as its view;
//! - `base.glb`: the generator's base mesh with approximate COLOR_0;
//! - `truth.glb`: the true mesh with its face-label colours as COLOR_0
//!   (corners split, so triangle t uses vertices 3t, 3t + 1, 3t + 2 and
//!   every face shows its label's colour exactly);
//! - `sheet.json`: the views (file, yaw), decals (file, view, name) and the
//!   truth (palette, label names, per-view cameras in camera.json form,
//!   warp control points, decal points and colours, face labels).
//!
//! Pixel sizes (warp amplitude, line width) scale with the resolution
//! (`SheetSpec::at_resolution`).

use std::path::{Path, PathBuf};

use limber_core::image::srgb_to_linear;
use limber_core::io::scene::{MeshData, Scene};
use limber_core::io::{gltf, images::write_png, write_json};
use limber_testkit::synth::model_sheet::{synthetic_sheet, SheetSpec, LABEL_COUNT, PART_NAMES};
use serde_json::json;

const LABEL_NAMES: [&str; LABEL_COUNT] = ["skin", "hair", "shirt", "trousers", "shoes"];

fn parse_args() -> Result<(PathBuf, usize, u32, u64), String> {
    let usage = "usage: sheet_synth OUT_DIR [--views K] [--resolution R] [--seed S]";
    let mut args = std::env::args().skip(1);
    let out = args.next().ok_or(usage)?;
    let (mut views, mut resolution, mut seed) = (4usize, 256u32, 0u64);
    while let Some(flag) = args.next() {
        let value = args
            .next()
            .ok_or(format!("{flag} needs a value; {usage}"))?;
        let bad = |e: std::num::ParseIntError| format!("{flag} {value}: {e}; {usage}");
        match flag.as_str() {
            "--views" => views = value.parse().map_err(bad)?,
            "--resolution" => resolution = value.parse().map_err(bad)?,
            "--seed" => seed = value.parse().map_err(bad)?,
            _ => return Err(format!("unknown option {flag}; {usage}")),
        }
    }
    Ok((PathBuf::from(out), views, resolution, seed))
}

fn linear(c: [f32; 3]) -> [f32; 4] {
    [
        srgb_to_linear(c[0]),
        srgb_to_linear(c[1]),
        srgb_to_linear(c[2]),
        1.0,
    ]
}

fn run() -> Result<(), String> {
    let (out, views, resolution, seed) = parse_args()?;
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let spec = SheetSpec::at_resolution(views, resolution, seed);
    let t0 = std::time::Instant::now();
    let sheet = synthetic_sheet(&spec).map_err(|e| e.to_string())?;
    let generated_s = t0.elapsed().as_secs_f64();
    let e = |e: limber_core::Error| e.to_string();
    let file = |name: String| -> (PathBuf, String) { (out.join(&name), name) };

    let mut view_entries = Vec::new();
    for (k, v) in sheet.views.iter().enumerate() {
        let (path, name) = file(format!("view_{k}.png"));
        // write_png takes linear RGB (it encodes sRGB); the drawing is sRGB.
        let rgba: Vec<f32> = v
            .image
            .data
            .iter()
            .zip(&v.mask.data)
            .flat_map(|(p, &m)| {
                let l = linear([p[0], p[1], p[2]]);
                [l[0], l[1], l[2], m as f32]
            })
            .collect();
        write_png(&path, v.image.width as u32, v.image.height as u32, &rgba).map_err(e)?;
        view_entries.push(json!({"file": name, "yaw": v.yaw_deg}));
    }
    let mut decal_entries = Vec::new();
    for (i, (m, d)) in sheet.decal_masks.iter().zip(&sheet.true_decals).enumerate() {
        let (path, name) = file(format!("decal_{i}.png"));
        let rgba: Vec<f32> = m
            .mask
            .data
            .iter()
            .flat_map(|&v| [v as f32, v as f32, v as f32, 1.0])
            .collect();
        write_png(&path, m.mask.width as u32, m.mask.height as u32, &rgba).map_err(e)?;
        decal_entries.push(json!({"file": name, "view": m.view, "name": d.name}));
    }

    let base = MeshData {
        name: "base".into(),
        positions: sheet.base.positions.clone(),
        triangles: sheet.base.triangles.clone(),
        colors: Some(sheet.base_colours.iter().map(|&c| linear(c)).collect()),
        ..Default::default()
    };
    write_glb(&out.join("base.glb"), base)?;
    let mut positions = Vec::with_capacity(sheet.truth.triangle_count() * 3);
    let mut colors = Vec::with_capacity(positions.capacity());
    let mut triangles = Vec::with_capacity(sheet.truth.triangle_count());
    for (t, &label) in sheet.truth_face_labels.iter().enumerate() {
        let c = linear(sheet.truth_palette[label as usize]);
        positions.extend(sheet.truth.corners(t));
        colors.extend([c; 3]);
        let v = 3 * t as u32;
        triangles.push([v, v + 1, v + 2]);
    }
    let truth = MeshData {
        name: "truth".into(),
        positions,
        triangles,
        colors: Some(colors),
        ..Default::default()
    };
    write_glb(&out.join("truth.glb"), truth)?;

    let manifest = json!({
        "spec": spec,
        "views": view_entries,
        "decals": decal_entries,
        "base": "base.glb",
        "truth": {
            "mesh": "truth.glb",
            "palette": sheet.truth_palette,
            "label_names": LABEL_NAMES,
            "part_names": PART_NAMES,
            "face_labels": sheet.truth_face_labels,
            "face_parts": sheet.truth_face_parts,
            "cameras": sheet.true_cameras,
            "warps": sheet.true_warps.iter().map(|w| json!({
                "n": w.n, "width": w.width, "height": w.height, "control": w.control,
            })).collect::<Vec<_>>(),
            "decals": sheet.true_decals,
        },
    });
    write_json(&out.join("sheet.json"), &manifest).map_err(e)?;
    println!(
        "sheet_synth: {} views at {resolution} px, {} decals, truth {} triangles, base {} triangles, generated in {generated_s:.2} s -> {}",
        sheet.views.len(),
        sheet.true_decals.len(),
        sheet.truth.triangle_count(),
        sheet.base.triangle_count(),
        out.display()
    );
    Ok(())
}

fn write_glb(path: &Path, mesh: MeshData) -> Result<(), String> {
    let scene = Scene {
        meshes: vec![mesh],
        ..Default::default()
    };
    gltf::write_path(path, &scene).map_err(|e| e.to_string())
}

fn main() {
    if let Err(msg) = run() {
        eprintln!("sheet_synth: {msg}");
        std::process::exit(1);
    }
}
