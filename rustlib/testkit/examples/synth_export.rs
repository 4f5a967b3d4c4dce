//! Writes every procedural character (`limber_testkit::synth`) with its ground
//! truth, for peers that run outside Rust (bench/bench_blender_autoweights.py):
//! `cargo run --release -p limber-testkit --example synth_export -- DIR [seed]`.
//!
//! Per character `<name>`:
//! - `DIR/<name>.glb`: the rest mesh, its TRUE skeleton and weights (skin)
//!   and its clip as a skeletal animation (joint local TRS per frame; the
//!   root joint's local transform carries the root transform T0 of SFG Eq. 8,
//!   world = T0 * FK);
//! - `DIR/<name>_frames.bin`: the true posed positions, raw little-endian
//!   f32, frames x vertices x 3, Blender space (Z up, metres);
//! - `DIR/<name>_rest.bin`: the rest positions, f32, vertices x 3;
//! - `DIR/<name>.json`: counts (vertices, triangles, bones, frames, fps).
//!
//! Before writing the frames the example reads the .glb back and LBS-samples
//! it (`rig_from_motion::gltf_io::input_from_scene`); it fails if that
//! differs from `frames` by more than 1e-4 (so the file is the truth).

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};
use limber_core::io::gltf;
use limber_core::io::scene::{Channel, Clip, MeshData, Scene, SkeletonData, SkinBinding, Trs};
use limber_core::pipeline::rig_from_motion::gltf_io::{input_from_scene, FrameBudget};
use limber_testkit::synth::{self, Character};

fn quat_of(w: [f32; 3]) -> Quat {
    let v = Vec3::from_array(w);
    let a = v.length();
    if a < 1e-12 {
        Quat::IDENTITY
    } else {
        Quat::from_axis_angle(v / a, a)
    }
}

fn trs_of(m: Mat4) -> Trs {
    let (scale, rotation, translation) = m.to_scale_rotation_translation();
    Trs {
        translation,
        rotation: rotation.normalize(),
        scale,
    }
}

/// The character as a glTF scene: mesh + true skin + skeletal clip.
fn scene_of(ch: &Character) -> Scene {
    let sk = &ch.skeleton;
    let nb = sk.names.len();
    let a = &sk.armature_from_bone_rest;
    // Rest local transforms (parent_from_bone), roots in armature space.
    let rest_local: Vec<Mat4> = (0..nb)
        .map(|b| match sk.parents[b] {
            None => a[b],
            Some(p) => a[p].inverse() * a[b],
        })
        .collect();
    let skeleton = SkeletonData {
        name: format!("{}_skeleton", ch.name),
        joint_names: sk.names.clone(),
        parents: sk.parents.clone(),
        rest_local: rest_local.iter().map(|&m| trs_of(m)).collect(),
        bind_from_world: a.iter().map(|m| m.inverse()).collect(),
    };
    let nv = ch.mesh.positions.len();
    let k = ch.weights.k;
    assert!(k <= 4, "glTF skin holds at most 4 influences");
    let mut joints = vec![[0u16; 4]; nv];
    let mut weights = vec![[0f32; 4]; nv];
    for v in 0..nv {
        for i in 0..k {
            joints[v][i] = ch.weights.indices[v * k + i] as u16;
            weights[v][i] = ch.weights.values[v * k + i];
        }
    }
    let mesh = MeshData {
        name: ch.name.clone(),
        positions: ch.mesh.positions.clone(),
        triangles: ch.mesh.triangles.clone(),
        skin: Some(SkinBinding {
            skeleton: 0,
            joints,
            weights,
        }),
        world_from_mesh: Mat4::IDENTITY,
        ..Default::default()
    };
    let clip = &ch.clip;
    let nf = clip.len();
    let mut translations = vec![Vec::with_capacity(nf); nb];
    let mut rotations = vec![Vec::with_capacity(nf); nb];
    for t in 0..nf {
        let t0 = Mat4::from_rotation_translation(
            quat_of(clip.root_rotation[t]),
            Vec3::from_array(clip.root_translation[t]),
        );
        for b in 0..nb {
            let r = Mat4::from_quat(quat_of(clip.rotations[t][b]));
            let m = match sk.parents[b] {
                None => t0 * rest_local[b] * r,
                Some(_) => rest_local[b] * r,
            };
            let l = trs_of(m);
            translations[b].push(l.translation);
            rotations[b].push(l.rotation);
        }
    }
    let mut channels = Vec::with_capacity(2 * nb);
    for (b, (tr, ro)) in translations.into_iter().zip(rotations).enumerate() {
        channels.push(Channel::Translation {
            skeleton: 0,
            joint: b,
            values: tr,
        });
        channels.push(Channel::Rotation {
            skeleton: 0,
            joint: b,
            values: ro,
        });
    }
    Scene {
        meshes: vec![mesh],
        skeletons: vec![skeleton],
        clips: vec![Clip {
            name: format!("{}_clip", ch.name),
            times: (0..nf).map(|t| t as f32 / clip.fps).collect(),
            channels,
        }],
        point_sets: Vec::new(),
    }
}

/// Largest distance between the file's LBS-sampled frames and the truth.
fn roundtrip_error(path: &Path, ch: &Character) -> Result<f32, String> {
    let scene = gltf::read_path(path).map_err(|e| e.to_string())?;
    let found = input_from_scene(&scene, FrameBudget::ALL, None).map_err(|e| e.to_string())?;
    let m = match found.input.motions.first().map(|m| &m.source) {
        Some(limber_core::pipeline::rig_from_motion::MotionSource::Example { frames }) => frames,
        _ => return Err("no example motion read back".into()),
    };
    if m.len() != ch.frames.len() {
        return Err(format!(
            "{} frames read back, {} expected",
            m.len(),
            ch.frames.len()
        ));
    }
    let mut err = 0.0f32;
    for (a, b) in found.input.mesh.positions.iter().zip(&ch.mesh.positions) {
        err = err.max((*a - *b).length());
    }
    for (fa, fb) in m.iter().zip(&ch.frames) {
        if fa.len() != fb.len() {
            return Err(format!(
                "{} vertices read back, {} expected",
                fa.len(),
                fb.len()
            ));
        }
        for (a, b) in fa.iter().zip(fb) {
            err = err.max((*a - *b).length());
        }
    }
    Ok(err)
}

fn export(dir: &Path, ch: &Character) -> Result<f32, String> {
    let glb = dir.join(format!("{}.glb", ch.name));
    gltf::write_path(&glb, &scene_of(ch)).map_err(|e| e.to_string())?;
    let err = roundtrip_error(&glb, ch)?;
    if err.is_nan() || err > 1e-4 {
        return Err(format!(
            "{}: skinning the exported skeleton/clip is {err} m off the true frames",
            ch.name
        ));
    }
    let nv = ch.mesh.positions.len();
    let mut bytes = Vec::with_capacity(ch.frames.len() * nv * 12);
    for f in &ch.frames {
        for p in f {
            for c in p.to_array() {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    std::fs::write(dir.join(format!("{}_frames.bin", ch.name)), bytes)
        .map_err(|e| e.to_string())?;
    let rest: Vec<u8> = ch
        .mesh
        .positions
        .iter()
        .flat_map(|p| p.to_array())
        .flat_map(f32::to_le_bytes)
        .collect();
    std::fs::write(dir.join(format!("{}_rest.bin", ch.name)), rest).map_err(|e| e.to_string())?;
    let meta = serde_json::json!({
        "name": ch.name,
        "vertices": nv,
        "triangles": ch.mesh.triangles.len(),
        "bones": ch.skeleton.names.len(),
        "frames": ch.frames.len(),
        "fps": ch.clip.fps,
        "influences": ch.weights.k,
        "glb": format!("{}.glb", ch.name),
        "frames_bin": format!("{}_frames.bin", ch.name),
        "rest_bin": format!("{}_rest.bin", ch.name),
        "frames_layout": "f32 little-endian, frames x vertices x 3, Blender space",
        "roundtrip_max_error_m": err,
    });
    std::fs::write(
        dir.join(format!("{}.json", ch.name)),
        serde_json::to_string_pretty(&meta).unwrap(),
    )
    .map_err(|e| e.to_string())?;
    Ok(err)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).map(String::as_str).unwrap_or("synth_export"));
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    if let Err(e) = std::fs::create_dir_all(&dir) {
        eprintln!("cannot create {}: {e}", dir.display());
        std::process::exit(1);
    }
    let chars = match synth::all(seed) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    for ch in &chars {
        match export(&dir, ch) {
            Ok(err) => println!(
                "{}: {} vertices, {} bones, {} frames, round-trip max error {err:.2e} m",
                ch.name,
                ch.mesh.positions.len(),
                ch.skeleton.names.len(),
                ch.frames.len()
            ),
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exported_rig_reproduces_the_true_frames() {
        let dir = std::env::temp_dir().join(format!("limber_synth_export_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for ch in synth::all(3).unwrap() {
            let err = export(&dir, &ch).unwrap();
            assert!(err < 1e-4, "{}: {err}", ch.name);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
