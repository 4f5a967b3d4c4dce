//! Writes an example motion as NumPy arrays, for peers that read vertex
//! animation (Dem Bones in `bench/bench_rig_quality.py`):
//!
//! `motion_dump (NAME [--detail D] [--frames F] | FILE.glb) OUT_DIR`
//!
//! NAME is a procedural character (`synth::character`); FILE.glb is read the
//! way `limber rig` reads it (first animated mesh, first clip, at most 60
//! frames). OUT_DIR gets `rest.npy` (f32 [V, 3]), `triangles.npy`
//! (u32 [T, 3]), `frames.npy` (f32 [F, V, 3]) and `meta.json` (the true
//! bone count where known).

use std::io::Write;
use std::path::{Path, PathBuf};

use glam::Vec3;
use limber_core::io::gltf as gltf_io;
use limber_core::pipeline::rig_from_motion::{gltf_io as rig_gltf, MotionSource};
use limber_testkit::synth;

/// Same cap as the CLI's `limber rig` (`RIG_MAX_FRAMES`).
const MAX_FRAMES: usize = 60;

fn main() {
    if let Err(e) = run() {
        eprintln!("motion_dump: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let mut positional = Vec::new();
    let mut spec = synth::Spec::new(0);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--detail" | "--frames" => {
                let v = args.next().ok_or(format!("{a} needs a value"))?;
                if a == "--detail" {
                    spec.detail = v.parse().map_err(|_| format!("--detail: '{v}'"))?;
                } else {
                    spec.frames = v.parse().map_err(|_| format!("--frames: '{v}'"))?;
                }
            }
            _ => positional.push(a),
        }
    }
    let [source, out] = positional.as_slice() else {
        return Err("usage: motion_dump (NAME | FILE.glb) OUT_DIR".into());
    };
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let (rest, triangles, frames, true_bones) =
        if source.ends_with(".glb") || source.ends_with(".gltf") {
            let scene = gltf_io::read_path(Path::new(source)).map_err(|e| e.to_string())?;
            let found = rig_gltf::input_from_scene(
                &scene,
                rig_gltf::FrameBudget {
                    per_clip: MAX_FRAMES,
                    total: usize::MAX,
                },
                None,
            )
            .map_err(|e| e.to_string())?;
            let motion = found.input.motions.first().ok_or("no clip")?;
            let MotionSource::Example { frames } = &motion.source else {
                return Err("the first motion is not an example motion".into());
            };
            let bones = scene.skeletons.first().map(|s| s.joint_names.len());
            (
                found.input.mesh.positions.clone(),
                found.input.mesh.triangles.clone(),
                frames.clone(),
                bones,
            )
        } else {
            let ch = synth::character(source, &spec)
                .ok_or(format!("unknown character '{source}'"))?
                .map_err(|e| e.to_string())?;
            let bones = ch.skeleton.len();
            (ch.mesh.positions, ch.mesh.triangles, ch.frames, Some(bones))
        };
    let flat = |ps: &[Vec3]| ps.iter().flat_map(|p| p.to_array()).collect::<Vec<f32>>();
    write_npy(
        &out.join("rest.npy"),
        "<f4",
        &[rest.len(), 3],
        &to_bytes_f32(&flat(&rest)),
    )?;
    let tri: Vec<u32> = triangles.iter().flatten().copied().collect();
    write_npy(
        &out.join("triangles.npy"),
        "<u4",
        &[triangles.len(), 3],
        &to_bytes_u32(&tri),
    )?;
    let all: Vec<f32> = frames.iter().flat_map(|f| flat(f)).collect();
    write_npy(
        &out.join("frames.npy"),
        "<f4",
        &[frames.len(), rest.len(), 3],
        &to_bytes_f32(&all),
    )?;
    let meta = serde_json::json!({ "source": source, "true_bones": true_bones });
    std::fs::write(out.join("meta.json"), meta.to_string()).map_err(|e| e.to_string())?;
    Ok(())
}

fn to_bytes_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn to_bytes_u32(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// NumPy's .npy format, version 1.0: magic, header length, a Python dict
/// literal padded with spaces to a multiple of 64 bytes ending in '\n', data.
fn write_npy(path: &Path, dtype: &str, shape: &[usize], data: &[u8]) -> Result<(), String> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header =
        format!("{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape_text}, }}");
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut f = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    f.write_all(&bytes)
        .map_err(|e| format!("{}: {e}", path.display()))
}
