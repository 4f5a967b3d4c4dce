//! Round trips of `gltf_io`: a procedural character written as a skinned
//! glTF, read as the pipeline's rig, animated by its true clip through
//! [`write_output`] and read back with `crate::io`.

// Index loops mirror the frames x vertices layout.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};
use limber_testkit::synth;
use serde_json::{json, Value};

use super::*;
use crate::io::gltf_edit::Source;
use crate::io::scene::{MeshData, SkinBinding};
use crate::io::uri::ReadOptions;
use crate::skel::fk::{clip_forward, FkRig, Pose, Rotations};
use crate::skel::lbs::{lbs_forward, stack_frames, LbsInput};

/// A testkit character in this crate's types (the testkit links its own
/// copy of limber-core).
struct Character {
    mesh: TriMesh,
    skeleton: Skeleton,
    weights: SparseWeights<f32>,
    clip: synth::Clip,
    frames: Vec<Vec<Vec3>>,
}

fn quadruped() -> Character {
    let ch = synth::quadruped(3).unwrap();
    Character {
        mesh: TriMesh::new(ch.mesh.positions.clone(), ch.mesh.triangles.clone()).unwrap(),
        skeleton: Skeleton::new(
            ch.skeleton.names.clone(),
            ch.skeleton.parents.clone(),
            ch.skeleton.armature_from_bone_rest.clone(),
        )
        .unwrap(),
        weights: SparseWeights::new(
            ch.weights.k,
            ch.weights.bone_count,
            ch.weights.indices.clone(),
            ch.weights.values.clone(),
        )
        .unwrap(),
        clip: ch.clip,
        frames: ch.frames,
    }
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("limber-afv-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A rest-frame rotation per bone (so that the bones' rest frames are not
/// the armature's axes and the local-rotation convention is exercised).
fn rest_turns(n: usize) -> Vec<Quat> {
    (0..n)
        .map(|i| {
            let axis = Vec3::new(1.0 + i as f32, 0.3 * i as f32 - 1.0, 0.7).normalize();
            Quat::from_axis_angle(axis, 0.4 + 0.37 * i as f32)
        })
        .collect()
}

/// The character's skeleton with bone `i`'s rest frame turned by `s[i]`
/// about its head.
fn turned_rest(ch: &Character, s: &[Quat]) -> Vec<Mat4> {
    ch.skeleton
        .armature_from_bone_rest
        .iter()
        .zip(s)
        .map(|(a, q)| *a * Mat4::from_quat(*q))
        .collect()
}

/// Mesh B of the two-mesh character: the character's vertices reversed.
fn reversed(ch: &Character) -> (Vec<Vec3>, Vec<[u32; 3]>, Vec<usize>) {
    let n = ch.mesh.positions.len();
    let order: Vec<usize> = (0..n).rev().collect();
    let positions = order.iter().map(|&v| ch.mesh.positions[v]).collect();
    let triangles = ch
        .mesh
        .triangles
        .iter()
        .map(|t| t.map(|v| (n - 1 - v as usize) as u32))
        .collect();
    (positions, triangles, order)
}

fn skin_rows(ch: &Character, order: &[usize]) -> SkinBinding {
    let w = &ch.weights;
    SkinBinding {
        skeleton: 0,
        joints: order
            .iter()
            .map(|&v| std::array::from_fn(|i| w.indices[v * 4 + i] as u16))
            .collect(),
        weights: order
            .iter()
            .map(|&v| std::array::from_fn(|i| w.values[v * 4 + i]))
            .collect(),
    }
}

/// The character as a two-mesh skinned scene (mesh "body" in order, mesh
/// "body_reversed" reversed) with turned rest frames, plus a source clip
/// that the output must replace.
fn character_scene(ch: &Character, s: &[Quat]) -> Scene {
    let a = turned_rest(ch, s);
    let sk = &ch.skeleton;
    let rest_local = (0..sk.len())
        .map(|b| {
            let m = match sk.parents[b] {
                None => a[b],
                Some(p) => a[p].inverse() * a[b],
            };
            trs_of(m)
        })
        .collect();
    let n = ch.mesh.positions.len();
    let (rpos, rtri, rorder) = reversed(ch);
    let body = MeshData {
        name: "body".into(),
        positions: ch.mesh.positions.clone(),
        triangles: ch.mesh.triangles.clone(),
        skin: Some(skin_rows(ch, &(0..n).collect::<Vec<_>>())),
        world_from_mesh: Mat4::IDENTITY,
        ..Default::default()
    };
    let body_reversed = MeshData {
        name: "body_reversed".into(),
        positions: rpos,
        triangles: rtri,
        skin: Some(skin_rows(ch, &rorder)),
        world_from_mesh: Mat4::IDENTITY,
        ..Default::default()
    };
    let skeleton = SkeletonData {
        name: "armature".into(),
        joint_names: sk.names.clone(),
        parents: sk.parents.clone(),
        rest_local,
        bind_from_world: a.iter().map(|m| m.inverse()).collect(),
    };
    let old_clip = Clip {
        name: "old".into(),
        times: vec![0.0, 1.0],
        channels: vec![Channel::Rotation {
            skeleton: 0,
            joint: 1,
            values: vec![skeleton.rest_local[1].rotation, Quat::from_rotation_z(1.0)],
        }],
    };
    Scene {
        meshes: vec![body, body_reversed],
        skeletons: vec![skeleton],
        clips: vec![old_clip],
        point_sets: Vec::new(),
    }
}

fn write_read(dir: &Path, name: &str, scene: &Scene) -> Source {
    let path = dir.join(name);
    crate::io::gltf::write_path(&path, scene).unwrap();
    Source::read(&path, &ReadOptions::default()).unwrap()
}

/// The true clip in the turned rest frames: `R'_i = S_i⁻¹ R_i S_i`, whose
/// axis-angle is the armature-axes one turned by `S_i⁻¹`.
fn turned_output(ch: &Character, s: &[Quat], deltas: Vec<Vec<Vec3>>) -> Output {
    let rotations = ch
        .clip
        .rotations
        .iter()
        .map(|frame| {
            frame
                .iter()
                .zip(s)
                .map(|(r, q)| (q.inverse() * Vec3::from(*r)).to_array())
                .collect()
        })
        .collect();
    Output {
        root_rotation: ch.clip.root_rotation.clone(),
        root_translation: ch.clip.root_translation.clone(),
        rotations,
        morph_deltas: deltas,
        vertices: Vec::new(),
    }
}

/// The true posed vertices of a rest mesh `rest` (per frame) under the
/// character's own rig and clip (armature-axes rest frames).
fn posed(ch: &Character, rest: &[Vec<Vec3>], weights: &SparseWeights<f32>) -> Vec<Vec<Vec3>> {
    let rig = FkRig::<f32>::new(&ch.skeleton).unwrap();
    (0..ch.clip.len())
        .map(|k| {
            let pose = Pose {
                rotations: Rotations::AxisAngle(ch.clip.rotations[k].clone()),
                root_rotation: ch.clip.root_rotation[k],
                root_translation: ch.clip.root_translation[k],
            };
            let tapes = clip_forward(&rig, &[pose], &rig.rest_lengths).unwrap();
            let (skinning, roots) = stack_frames(&tapes);
            let r: Vec<[f32; 3]> = rest[k].iter().map(|p| p.to_array()).collect();
            lbs_forward(&LbsInput {
                rest: &r,
                weights,
                skinning: &skinning,
                world_from_root: &roots,
            })
            .unwrap()
            .into_iter()
            .map(Vec3::from_array)
            .collect()
        })
        .collect()
}

fn diagonal(p: &[Vec3]) -> f32 {
    let lo = p.iter().fold(Vec3::splat(f32::INFINITY), |a, b| a.min(*b));
    let hi = p
        .iter()
        .fold(Vec3::splat(f32::NEG_INFINITY), |a, b| a.max(*b));
    (hi - lo).length()
}

/// Reads OUT and checks every frame of both meshes against `truth` (frames
/// of the merged mesh: "body" then "body_reversed").
fn check_out(bytes: &[u8], ch: &Character, truth: &[Vec<Vec3>], morphs: bool) {
    let out = crate::io::gltf::read_slice(bytes).unwrap();
    assert_eq!(
        out.clips.len(),
        1,
        "one clip: {:?}",
        out.clips.iter().map(|c| &c.name).collect::<Vec<_>>()
    );
    let clip = &out.clips[0];
    assert_eq!(clip.name, CLIP_NAME);
    let frames = ch.clip.len();
    assert_eq!(clip.times.len(), frames);
    for (k, t) in clip.times.iter().enumerate() {
        assert!((t - k as f32 / ch.clip.fps).abs() < 1e-5);
    }
    let n = ch.mesh.positions.len();
    let tol = 1e-4 * diagonal(&ch.mesh.positions);
    let names: Vec<&str> = out.meshes.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["body", "body_reversed"]);
    for (mi, mesh) in out.meshes.iter().enumerate() {
        assert_eq!(mesh.positions.len(), n);
        assert_eq!(mesh.morph_targets.len(), if morphs { frames } else { 0 });
        for k in 0..frames {
            let got = sample_frame(&out, mi, clip, k).unwrap();
            let mut worst = 0.0f32;
            for (v, g) in got.iter().enumerate() {
                worst = worst.max((*g - truth[k][mi * n + v]).length());
            }
            assert!(
                worst <= tol,
                "mesh {mi} frame {k}: off by {worst} (tolerance {tol})"
            );
        }
    }
}

#[test]
fn a_two_mesh_character_reads_as_one_rig_and_splits_back() {
    let ch = quadruped();
    let s = rest_turns(ch.skeleton.len());
    let dir = temp_dir("split");
    let src = write_read(&dir, "in.glb", &character_scene(&ch, &s));
    let rig = rig_from_source(&src).unwrap();
    let n = ch.mesh.positions.len();
    assert_eq!(
        rig.parts,
        vec![
            MeshPart {
                mesh: 0,
                name: "body".into(),
                first_vertex: 0,
                vertex_count: n
            },
            MeshPart {
                mesh: 1,
                name: "body_reversed".into(),
                first_vertex: n,
                vertex_count: n
            },
        ]
    );
    assert_eq!(rig.mesh.vertex_count(), 2 * n);
    let tol = 1e-5 * diagonal(&ch.mesh.positions);
    for v in 0..n {
        assert!((rig.mesh.positions[v] - ch.mesh.positions[v]).length() < tol);
        assert!((rig.mesh.positions[n + v] - ch.mesh.positions[n - 1 - v]).length() < tol);
    }
    assert_eq!(rig.mesh.triangles.len(), 2 * ch.mesh.triangles.len());
    assert_eq!(rig.mesh.triangles[0], ch.mesh.triangles[0]);
    assert_eq!(rig.skeleton.names, ch.skeleton.names);
    assert_eq!(rig.skeleton.parents, ch.skeleton.parents);
    for (got, want) in rig
        .skeleton
        .armature_from_bone_rest
        .iter()
        .zip(turned_rest(&ch, &s))
    {
        assert!(got.abs_diff_eq(want, 1e-5), "{got} vs {want}");
    }
    let dense = rig.weights.to_dense();
    let truth = ch.weights.to_dense();
    let nb = ch.skeleton.len();
    for v in 0..n {
        for j in 0..nb {
            assert!((dense[v * nb + j] - truth[v * nb + j]).abs() < 1e-3);
            assert!((dense[(2 * n - 1 - v) * nb + j] - truth[v * nb + j]).abs() < 1e-3);
        }
    }
    assert!(rig.colours.iter().all(|c| *c == [DEFAULT_GREY; 3]));
    assert_eq!(rig.colours.len(), 2 * n);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_true_clip_written_and_read_back_poses_the_true_frames() {
    let ch = quadruped();
    let s = rest_turns(ch.skeleton.len());
    let dir = temp_dir("clip");
    let src = write_read(&dir, "in.glb", &character_scene(&ch, &s));
    let rig = rig_from_source(&src).unwrap();
    let n = ch.mesh.positions.len();
    let frames = ch.clip.len();
    // Zero deltas: no morph targets.
    let out = turned_output(&ch, &s, vec![vec![Vec3::ZERO; 2 * n]; frames]);
    let (bytes, _) = write_output(&src, &rig, &out, ch.clip.fps, false).unwrap();
    let truth: Vec<Vec<Vec3>> = ch
        .frames
        .iter()
        .map(|f| f.iter().copied().chain(f.iter().rev().copied()).collect())
        .collect();
    check_out(&bytes, &ch, &truth, false);
    // The same through .gltf JSON.
    let (json_bytes, _) = write_output(&src, &rig, &out, ch.clip.fps, true).unwrap();
    assert!(json_bytes.starts_with(b"{"));
    check_out(&json_bytes, &ch, &truth, false);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn per_frame_morph_deltas_are_applied_before_skinning() {
    let ch = quadruped();
    let s = rest_turns(ch.skeleton.len());
    let dir = temp_dir("morph");
    let src = write_read(&dir, "in.glb", &character_scene(&ch, &s));
    let rig = rig_from_source(&src).unwrap();
    let n = ch.mesh.positions.len();
    let frames = ch.clip.len();
    let scale = 0.02 * diagonal(&ch.mesh.positions);
    let delta = |k: usize, v: usize| {
        let (a, b) = (k as f32 * 0.7, v as f32 * 0.13);
        Vec3::new((a + b).sin(), (a - 2.0 * b).cos(), (0.5 * a * b).sin()) * scale
    };
    // Merged mesh: body (v) then body_reversed (vertex n + v is body n-1-v).
    let deltas: Vec<Vec<Vec3>> = (0..frames)
        .map(|k| (0..2 * n).map(|v| delta(k, v)).collect())
        .collect();
    let out = turned_output(&ch, &s, deltas.clone());
    let (bytes, _) = write_output(&src, &rig, &out, ch.clip.fps, false).unwrap();
    // Truth: the character's own rig posing rest + delta.
    let body: Vec<Vec<Vec3>> = (0..frames)
        .map(|k| (0..n).map(|v| ch.mesh.positions[v] + delta(k, v)).collect())
        .collect();
    let rev: Vec<Vec<Vec3>> = (0..frames)
        .map(|k| {
            (0..n)
                .map(|v| ch.mesh.positions[v] + delta(k, 2 * n - 1 - v))
                .collect()
        })
        .collect();
    let pb = posed(&ch, &body, &ch.weights);
    let pr = posed(&ch, &rev, &ch.weights);
    let truth: Vec<Vec<Vec3>> = (0..frames)
        .map(|k| {
            pb[k]
                .iter()
                .copied()
                .chain(pr[k].iter().rev().copied())
                .collect()
        })
        .collect();
    check_out(&bytes, &ch, &truth, true);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_bad_output_is_refused() {
    let ch = quadruped();
    let s = rest_turns(ch.skeleton.len());
    let dir = temp_dir("bad");
    let src = write_read(&dir, "in.glb", &character_scene(&ch, &s));
    let rig = rig_from_source(&src).unwrap();
    let mut out = turned_output(&ch, &s, Vec::new());
    assert!(write_output(&src, &rig, &out, 0.0, false).is_err());
    out.rotations[2].pop();
    match write_output(&src, &rig, &out, 24.0, false) {
        Err(Error::Input(m)) => assert!(m.contains("frame 2"), "{m}"),
        other => panic!("{other:?}"),
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---- Colours and input errors on a small hand-made scene ----

/// Two joints (root, child), three one-quad meshes: "textured" (uvs at the
/// 2x2 texture's texel centres), "painted" (COLOR_0), "plain".
fn small_scene() -> Scene {
    let quad = |x: f32| -> Vec<Vec3> {
        vec![
            Vec3::new(x, 0.0, 0.0),
            Vec3::new(x + 1.0, 0.0, 0.0),
            Vec3::new(x + 1.0, 0.0, 1.0),
            Vec3::new(x, 0.0, 1.0),
        ]
    };
    let skin = SkinBinding {
        skeleton: 0,
        joints: vec![[0, 1, 0, 0]; 4],
        weights: vec![[0.75, 0.25, 0.0, 0.0]; 4],
    };
    let mesh = |name: &str, x: f32| MeshData {
        name: name.into(),
        positions: quad(x),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        skin: Some(skin.clone()),
        world_from_mesh: Mat4::IDENTITY,
        ..Default::default()
    };
    let mut textured = mesh("textured", 0.0);
    textured.uvs = Some(vec![[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.5, 0.25]]);
    let mut painted = mesh("painted", 2.0);
    painted.colors = Some(vec![[0.1, 0.2, 0.3, 1.0]; 4]);
    let plain = mesh("plain", 4.0);
    let a = [Mat4::IDENTITY, Mat4::from_translation(Vec3::Z)];
    Scene {
        meshes: vec![textured, painted, plain],
        skeletons: vec![SkeletonData {
            name: "two".into(),
            joint_names: vec!["root".into(), "child".into()],
            parents: vec![None, Some(0)],
            rest_local: vec![Trs::default(), trs_of(a[1])],
            bind_from_world: a.iter().map(|m| m.inverse()).collect(),
        }],
        ..Default::default()
    }
}

/// sRGB bytes of the 2x2 texture: red, green / blue, white.
const TEXELS: [[u8; 3]; 4] = [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]];

fn png_2x2() -> Vec<u8> {
    let mut img = ::image::RgbImage::new(2, 2);
    for (i, t) in TEXELS.iter().enumerate() {
        img.put_pixel((i % 2) as u32, (i / 2) as u32, ::image::Rgb(*t));
    }
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        ::image::ImageFormat::Png,
    )
    .unwrap();
    bytes
}

fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= c.len() {
                s.push(A[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// Writes `scene` as `.gltf`, lets `patch` edit its JSON, reads it back.
fn patched(dir: &Path, scene: &Scene, patch: impl FnOnce(&mut Value)) -> Result<Source> {
    let path = dir.join("in.gltf");
    crate::io::gltf::write_path(&path, scene).unwrap();
    let mut json: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    patch(&mut json);
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    Source::read(&path, &ReadOptions::default())
}

fn mesh_index(json: &Value, name: &str) -> usize {
    json["meshes"]
        .as_array()
        .unwrap()
        .iter()
        .position(|m| m["name"] == name)
        .unwrap()
}

#[test]
fn colours_come_from_the_texture_the_factor_and_color_0() {
    let dir = temp_dir("colours");
    let src = patched(&dir, &small_scene(), |j| {
        j["images"] = json!([{"uri": format!("data:image/png;base64,{}", base64(&png_2x2()))}]);
        j["samplers"] = json!([{"wrapS": 33071, "wrapT": 33071}]);
        j["textures"] = json!([{"source": 0, "sampler": 0}]);
        j["materials"] = json!([
            {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "baseColorFactor": [0.5, 1.0, 1.0, 1.0]}},
            {"pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.4, 0.6, 1.0]}}
        ]);
        let t = mesh_index(j, "textured");
        j["meshes"][t]["primitives"][0]["material"] = json!(0);
        let p = mesh_index(j, "painted");
        j["meshes"][p]["primitives"][0]["material"] = json!(1);
    })
    .unwrap();
    let rig = rig_from_source(&src).unwrap();
    let lin = |b: u8| crate::io::images::srgb_to_linear(b as f32 / 255.0);
    let texel = |i: usize| TEXELS[i].map(lin);
    let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-4);
    let names: Vec<&str> = rig.parts.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["textured", "painted", "plain"]);
    let c = &rig.colours;
    // Texel centres, times the factor (0.5, 1, 1).
    for (v, i) in [(0, 0), (1, 1), (2, 3)] {
        let t = texel(i);
        assert!(
            close(c[v], [0.5 * t[0], t[1], t[2]]),
            "vertex {v}: {:?}",
            c[v]
        );
    }
    // Halfway between red and green texels.
    let (r, g) = (texel(0), texel(1));
    let mid = [
        0.5 * 0.5 * (r[0] + g[0]),
        0.5 * (r[1] + g[1]),
        0.5 * (r[2] + g[2]),
    ];
    assert!(close(c[3], mid), "{:?} vs {mid:?}", c[3]);
    // COLOR_0 times the factor.
    for v in 4..8 {
        assert!(close(c[v], [0.1 * 0.2, 0.2 * 0.4, 0.3 * 0.6]), "{:?}", c[v]);
    }
    for v in 8..12 {
        assert_eq!(c[v], [DEFAULT_GREY; 3]);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn color_0_alone_and_a_texture_in_a_buffer_view() {
    let dir = temp_dir("colours2");
    let png = png_2x2();
    let src = patched(&dir, &small_scene(), |j| {
        // The PNG appended to the buffer (a data URI) and named by a view.
        let uri = j["buffers"][0]["uri"].as_str().unwrap().to_owned();
        let b64 = uri.split(',').nth(1).unwrap();
        let mut bytes = decode_b64(b64);
        while bytes.len() % 4 != 0 {
            bytes.push(0);
        }
        let offset = bytes.len();
        bytes.extend_from_slice(&png);
        j["buffers"][0]["uri"] = json!(format!(
            "data:application/octet-stream;base64,{}",
            base64(&bytes)
        ));
        j["buffers"][0]["byteLength"] = json!(bytes.len());
        let views = j["bufferViews"].as_array_mut().unwrap();
        views.push(json!({"buffer": 0, "byteOffset": offset, "byteLength": png.len()}));
        let view = views.len() - 1;
        j["images"] = json!([{"bufferView": view, "mimeType": "image/png"}]);
        j["textures"] = json!([{"source": 0}]);
        j["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
        let t = mesh_index(j, "textured");
        j["meshes"][t]["primitives"][0]["material"] = json!(0);
    })
    .unwrap();
    let rig = rig_from_source(&src).unwrap();
    let lin = |b: u8| crate::io::images::srgb_to_linear(b as f32 / 255.0);
    let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-4);
    assert!(
        close(rig.colours[0], TEXELS[0].map(lin)),
        "{:?}",
        rig.colours[0]
    );
    assert!(
        close(rig.colours[2], TEXELS[3].map(lin)),
        "{:?}",
        rig.colours[2]
    );
    for v in 4..8 {
        assert!(
            close(rig.colours[v], [0.1, 0.2, 0.3]),
            "{:?}",
            rig.colours[v]
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

fn decode_b64(s: &str) -> Vec<u8> {
    let val = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a') as u32 + 26,
            b'0'..=b'9' => (c - b'0') as u32 + 52,
            b'+' => 62,
            _ => 63,
        }
    };
    let mut out = Vec::new();
    for chunk in s.as_bytes().chunks(4) {
        let pad = chunk.iter().filter(|&&c| c == b'=').count();
        let n = chunk.iter().fold(0u32, |acc, &c| {
            (acc << 6) | if c == b'=' { 0 } else { val(c) }
        });
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..3 - pad]);
    }
    out
}

fn input_error(r: Result<FileRig>) -> String {
    match r {
        Err(Error::Input(m)) => m,
        Err(e) => panic!("expected an input error, got {e:?}"),
        Ok(_) => panic!("expected an input error, got a rig"),
    }
}

#[test]
fn files_without_a_usable_skin_are_refused_with_what_to_do() {
    let dir = temp_dir("errors");
    // No skin at all.
    let mut unskinned = small_scene();
    for m in &mut unskinned.meshes {
        m.skin = None;
    }
    unskinned.skeletons.clear();
    let src = write_read(&dir, "unskinned.glb", &unskinned);
    let m = input_error(rig_from_source(&src));
    assert!(m.contains("limber rig") && m.contains("skin"), "{m}");
    // Joints without a hierarchy.
    let mut flat = small_scene();
    flat.skeletons[0].parents = vec![None, None];
    let src = write_read(&dir, "flat.glb", &flat);
    let m = input_error(rig_from_source(&src));
    assert!(m.contains("none is the child"), "{m}");
    // Skinned meshes whose primitives are points: no faces.
    let src = patched(&dir, &small_scene(), |j| {
        for mesh in j["meshes"].as_array_mut().unwrap() {
            for p in mesh["primitives"].as_array_mut().unwrap() {
                p["mode"] = json!(0);
                p.as_object_mut().unwrap().remove("indices");
            }
        }
    })
    .unwrap();
    let m = input_error(rig_from_source(&src));
    assert!(m.contains("no faces"), "{m}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---- Real assets: the rig read, an animation written, read back ----

/// Posed vertices of `rig`'s rest mesh plus `deltas[k]` under `out`'s pose
/// `k`, by this crate's FK and LBS (the pipeline's model, SFG Eq. 8).
fn expected_frames(rig: &FileRig, out: &Output) -> Vec<Vec<Vec3>> {
    let fk = FkRig::<f32>::new(&rig.skeleton).unwrap();
    (0..out.rotations.len())
        .map(|k| {
            let pose = Pose {
                rotations: Rotations::AxisAngle(out.rotations[k].clone()),
                root_rotation: out.root_rotation[k],
                root_translation: out.root_translation[k],
            };
            let tapes = clip_forward(&fk, &[pose], &fk.rest_lengths).unwrap();
            let (skinning, roots) = stack_frames(&tapes);
            let r: Vec<[f32; 3]> = rig
                .mesh
                .positions
                .iter()
                .enumerate()
                .map(|(v, p)| {
                    (*p + out.morph_deltas.get(k).map_or(Vec3::ZERO, |d| d[v])).to_array()
                })
                .collect();
            lbs_forward(&LbsInput {
                rest: &r,
                weights: &rig.weights,
                skinning: &skinning,
                world_from_root: &roots,
            })
            .unwrap()
            .into_iter()
            .map(Vec3::from_array)
            .collect()
        })
        .collect()
}

/// A three-frame animation of every bone of `rig` (roots at rest, their
/// motion in `T0`), with a correction on the middle frame.
fn wiggle(rig: &FileRig) -> Output {
    let nb = rig.skeleton.len();
    let nv = rig.mesh.vertex_count();
    let d = diagonal(&rig.mesh.positions);
    let frames = 3;
    Output {
        root_rotation: (0..frames).map(|k| [0.0, 0.0, 0.3 * k as f32]).collect(),
        root_translation: (0..frames)
            .map(|k| [0.1 * d * k as f32, 0.0, 0.02 * d])
            .collect(),
        rotations: (0..frames)
            .map(|k| {
                (0..nb)
                    .map(|b| {
                        if rig.skeleton.parents[b].is_none() {
                            [0.0; 3]
                        } else {
                            let a = 0.2 * (k as f32 + 1.0) * ((b % 5) as f32 - 2.0) / 2.0;
                            [a, 0.5 * a, -0.3 * a]
                        }
                    })
                    .collect()
            })
            .collect(),
        morph_deltas: (0..frames)
            .map(|k| {
                (0..nv)
                    .map(|v| {
                        if k == 1 {
                            Vec3::new((v as f32).sin(), 0.5, (v as f32 * 0.3).cos()) * 0.01 * d
                        } else {
                            Vec3::ZERO
                        }
                    })
                    .collect()
            })
            .collect(),
        vertices: Vec::new(),
    }
}

/// Reads OUT, checks one clip, the parts' names, counts and that every
/// frame of every part matches `expected` within 1e-4 of the diagonal.
fn check_parts(bytes: &[u8], rig: &FileRig, source: &Scene, expected: &[Vec<Vec3>]) {
    let out = crate::io::gltf::read_slice(bytes).unwrap();
    let ours: Vec<&Clip> = out.clips.iter().filter(|c| c.name == CLIP_NAME).collect();
    assert_eq!(ours.len(), 1);
    let skeletal = out
        .clips
        .iter()
        .filter(|c| {
            c.channels
                .iter()
                .any(|ch| !matches!(ch, Channel::MorphWeights { .. }))
        })
        .count();
    assert_eq!(skeletal, 1, "one skeletal clip");
    assert_eq!(out.meshes.len(), source.meshes.len());
    let tol = 1e-4 * diagonal(&rig.mesh.positions);
    for part in &rig.parts {
        let m = &out.meshes[part.mesh];
        assert_eq!(m.name, part.name);
        assert_eq!(m.positions.len(), part.vertex_count);
        assert_eq!(m.triangles, source.meshes[part.mesh].triangles);
        for (k, want) in expected.iter().enumerate() {
            let got = sample_frame(&out, part.mesh, ours[0], k).unwrap();
            let worst = got
                .iter()
                .zip(&want[part.first_vertex..part.first_vertex + part.vertex_count])
                .map(|(g, w)| (*g - *w).length())
                .fold(0.0f32, f32::max);
            assert!(
                worst <= tol,
                "{} frame {k}: off by {worst} (tolerance {tol})",
                part.name
            );
        }
    }
}

fn fixture(name: &str) -> Source {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name);
    Source::read(&path, &ReadOptions::default()).unwrap()
}

#[test]
fn cesium_man_reads_textured_and_writes_back_its_animation() {
    let src = fixture("CesiumMan.glb");
    let rig = rig_from_source(&src).unwrap();
    assert_eq!(rig.parts.len(), 1);
    assert_eq!(rig.skeleton.len(), 19);
    assert_eq!(rig.mesh.vertex_count(), 3273);
    // The texture is read: colours vary and are not the fallback grey.
    let first = rig.colours[0];
    assert!(rig.colours.iter().any(|c| (c[0] - first[0]).abs() > 0.05));
    assert!(rig.colours.iter().all(|c| *c != [DEFAULT_GREY; 3]));
    assert!(rig.warnings.is_empty(), "{:?}", rig.warnings);
    let out = wiggle(&rig);
    let (bytes, _) = write_output(&src, &rig, &out, 30.0, false).unwrap();
    check_parts(&bytes, &rig, src.scene(), &expected_frames(&rig, &out));
}

#[test]
fn robot_expressive_reads_every_part_and_writes_back_its_animation() {
    let src = fixture("RobotExpressive.glb");
    let rig = rig_from_source(&src).unwrap();
    let scene = src.scene();
    // Every mesh of the first skin, skinned and rigid parts alike.
    assert!(rig.parts.len() > 1, "{:?}", rig.parts);
    let skinned = scene
        .meshes
        .iter()
        .filter(|m| {
            m.skin
                .as_ref()
                .is_some_and(|s| s.skeleton == rig.skeleton_index)
        })
        .count();
    assert_eq!(rig.parts.len(), skinned);
    let total: usize = rig.parts.iter().map(|p| p.vertex_count).sum();
    assert_eq!(rig.mesh.vertex_count(), total);
    // Rest: the mesh as the file shows it (skinned at rest).
    for p in &rig.parts {
        let rest = sample_frame(scene, p.mesh, &Clip::default(), 0).unwrap();
        assert_eq!(
            &rig.mesh.positions[p.first_vertex..p.first_vertex + p.vertex_count],
            &rest[..]
        );
    }
    let out = wiggle(&rig);
    let (bytes, _) = write_output(&src, &rig, &out, 30.0, false).unwrap();
    check_parts(&bytes, &rig, scene, &expected_frames(&rig, &out));
}

#[test]
fn a_rigid_part_under_a_joint_takes_its_morph_deltas_in_object_space() {
    // "plain" unskinned and hung under joint "child" with a transform of
    // its own: io reads it as a part skinned to that joint.
    let dir = temp_dir("rigid");
    let mut scene = small_scene();
    scene.meshes[2].skin = None;
    let src = patched(&dir, &scene, |j| {
        let plain = j["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .position(|n| n["mesh"] == json!(mesh_index(j, "plain")))
            .unwrap();
        let child = j["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .position(|n| n["name"] == "child")
            .unwrap();
        j["nodes"][plain]["rotation"] = json!([0.0, 0.3826834, 0.0, 0.9238795]);
        j["nodes"][plain]["translation"] = json!([0.5, 0.0, 0.0]);
        j["nodes"][plain]["scale"] = json!([2.0, 2.0, 2.0]);
        let roots = j["scenes"][0]["nodes"].as_array_mut().unwrap();
        roots.retain(|n| *n != json!(plain));
        let children = j["nodes"][child]
            .as_object_mut()
            .unwrap()
            .entry("children")
            .or_insert(json!([]));
        children.as_array_mut().unwrap().push(json!(plain));
    })
    .unwrap();
    let rig = rig_from_source(&src).unwrap();
    assert_eq!(rig.parts.len(), 3);
    let out = wiggle(&rig);
    let (bytes, _) = write_output(&src, &rig, &out, 24.0, false).unwrap();
    check_parts(&bytes, &rig, src.scene(), &expected_frames(&rig, &out));
    std::fs::remove_dir_all(&dir).unwrap();
}
