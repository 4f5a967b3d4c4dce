//! Tests of glTF read/write: round trips of every data kind, the axis
//! conversion on real files, the public fixtures, and fuzzed corruption.

use std::path::PathBuf;

use glam::{Mat4, Quat, Vec3};

use super::gltf::{read_path, read_slice, to_glb_bytes, vec_from_gltf, write_path};
use super::scene::*;
use crate::error::Error;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

/// A small scene holding every data kind the writer supports.
pub(crate) fn every_kind_scene() -> Scene {
    let skeleton = SkeletonData {
        name: "Armature".into(),
        joint_names: vec!["root".into(), "spine".into(), "arm.L".into()],
        parents: vec![None, Some(0), Some(1)],
        rest_local: vec![
            Trs {
                translation: Vec3::new(0.0, 0.1, 0.9),
                rotation: Quat::from_rotation_z(0.3),
                scale: Vec3::ONE,
            },
            Trs {
                translation: Vec3::new(0.0, 0.0, 0.4),
                rotation: Quat::from_rotation_x(-0.2),
                scale: Vec3::ONE,
            },
            Trs {
                translation: Vec3::new(0.2, 0.0, 0.3),
                rotation: Quat::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 0.8),
                scale: Vec3::new(1.0, 1.5, 0.5),
            },
        ],
        bind_from_world: Vec::new(),
    };
    let mut skeleton = skeleton;
    let mut world = Vec::new();
    for j in 0..3 {
        let local = skeleton.rest_local[j].matrix();
        let w = match skeleton.parents[j] {
            Some(p) => world[p] * local,
            None => local,
        };
        world.push(w);
    }
    skeleton.bind_from_world = world.iter().map(|m: &Mat4| m.inverse()).collect();
    let positions = vec![
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(1.0, 1.0, 1.0),
    ];
    let skinned = MeshData {
        name: "Body".into(),
        positions: positions.clone(),
        triangles: vec![[0, 1, 2], [0, 2, 3], [1, 4, 2], [3, 4, 0]],
        normals: Some(
            positions
                .iter()
                .map(|p| (*p + Vec3::new(0.1, 0.2, 0.3)).normalize())
                .collect(),
        ),
        uvs: Some(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [1.0, 1.0],
        ]),
        colors: Some(vec![
            [1.0, 0.0, 0.0, 1.0],
            [0.0, 1.0, 0.0, 1.0],
            [0.0, 0.0, 1.0, 0.5],
            [0.2, 0.3, 0.4, 1.0],
            [1.0; 4],
        ]),
        morph_targets: vec![
            MorphTarget {
                name: "Smile".into(),
                position_deltas: positions.iter().map(|p| *p * 0.1).collect(),
            },
            MorphTarget {
                name: "Blink".into(),
                position_deltas: vec![Vec3::new(0.0, 0.0, -0.05); 5],
            },
        ],
        morph_weights: vec![0.25, 0.0],
        skin: Some(SkinBinding {
            skeleton: 0,
            joints: vec![
                [0, 1, 0, 0],
                [1, 2, 0, 0],
                [2, 0, 0, 0],
                [0, 0, 0, 0],
                [1, 2, 0, 0],
            ],
            weights: vec![
                [0.5, 0.5, 0.0, 0.0],
                [0.25, 0.75, 0.0, 0.0],
                [1.0, 0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0, 0.0],
                [0.6, 0.4, 0.0, 0.0],
            ],
        }),
        world_from_mesh: Mat4::IDENTITY,
    };
    let prop = MeshData {
        name: "Prop".into(),
        positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
        triangles: vec![[0, 1, 2]],
        world_from_mesh: Mat4::from_scale_rotation_translation(
            Vec3::splat(2.0),
            Quat::from_rotation_y(0.7),
            Vec3::new(1.0, -2.0, 3.0),
        ),
        ..Default::default()
    };
    let times = vec![0.0, 0.5, 1.25];
    let clip = Clip {
        name: "Wave".into(),
        times: times.clone(),
        channels: vec![
            Channel::Translation {
                skeleton: 0,
                joint: 0,
                values: vec![
                    Vec3::new(0.0, 0.1, 0.9),
                    Vec3::new(0.0, 0.3, 0.9),
                    Vec3::new(0.1, 0.5, 1.0),
                ],
            },
            Channel::Rotation {
                skeleton: 0,
                joint: 2,
                values: vec![
                    Quat::IDENTITY,
                    Quat::from_rotation_x(0.5),
                    Quat::from_rotation_y(-0.4),
                ],
            },
            Channel::Scale {
                skeleton: 0,
                joint: 1,
                values: vec![Vec3::ONE, Vec3::new(1.0, 1.2, 0.8), Vec3::ONE],
            },
            Channel::MorphWeights {
                mesh: 0,
                values: vec![vec![0.0, 0.0], vec![1.0, 0.5], vec![0.0, 1.0]],
            },
        ],
    };
    let points = PointSet {
        name: "Decals".into(),
        positions: vec![Vec3::new(1.0, -2.0, 3.0), Vec3::new(1.5, -2.0, 3.5)],
        colors: Some(vec![[0.1, 0.2, 0.3, 1.0], [0.9, 0.8, 0.7, 1.0]]),
        parent_mesh: Some(1),
    };
    let free_points = PointSet {
        name: "Loose".into(),
        positions: vec![Vec3::new(0.0, 0.0, 5.0)],
        colors: None,
        parent_mesh: None,
    };
    Scene {
        meshes: vec![skinned, prop],
        skeletons: vec![skeleton],
        clips: vec![clip],
        point_sets: vec![points, free_points],
    }
}

fn close3(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).abs().max_element() <= tol
}

fn assert_scene_close(a: &Scene, b: &Scene, tol: f32) {
    assert_eq!(a.meshes.len(), b.meshes.len());
    for (m, n) in a.meshes.iter().zip(&b.meshes) {
        assert_eq!(m.name, n.name);
        assert_eq!(m.triangles, n.triangles);
        assert_eq!(m.positions.len(), n.positions.len());
        for (p, q) in m.positions.iter().zip(&n.positions) {
            assert!(close3(*p, *q, tol), "{p} vs {q}");
        }
        assert_eq!(m.normals.is_some(), n.normals.is_some());
        for (p, q) in m.normals.iter().flatten().zip(n.normals.iter().flatten()) {
            assert!(close3(*p, *q, tol));
        }
        assert_eq!(m.uvs, n.uvs);
        assert_eq!(m.colors, n.colors);
        assert_eq!(m.morph_weights, n.morph_weights);
        assert_eq!(m.morph_targets.len(), n.morph_targets.len());
        for (s, t) in m.morph_targets.iter().zip(&n.morph_targets) {
            assert_eq!(s.name, t.name);
            for (p, q) in s.position_deltas.iter().zip(&t.position_deltas) {
                assert!(close3(*p, *q, tol));
            }
        }
        assert!(
            m.world_from_mesh.abs_diff_eq(n.world_from_mesh, tol),
            "{} vs {}",
            m.world_from_mesh,
            n.world_from_mesh
        );
        assert_eq!(m.skin.is_some(), n.skin.is_some());
        if let (Some(s), Some(t)) = (&m.skin, &n.skin) {
            assert_eq!(s.skeleton, t.skeleton);
            for v in 0..s.joints.len() {
                for k in 0..4 {
                    if s.weights[v][k] > 0.0 {
                        assert_eq!(s.joints[v][k], t.joints[v][k]);
                    }
                    assert!((s.weights[v][k] - t.weights[v][k]).abs() <= tol);
                }
            }
        }
    }
    assert_eq!(a.skeletons.len(), b.skeletons.len());
    for (s, t) in a.skeletons.iter().zip(&b.skeletons) {
        assert_eq!(s.name, t.name);
        assert_eq!(s.joint_names, t.joint_names);
        assert_eq!(s.parents, t.parents);
        for (x, y) in s.rest_local.iter().zip(&t.rest_local) {
            assert!(x.matrix().abs_diff_eq(y.matrix(), tol), "{x:?} vs {y:?}");
        }
        for (x, y) in s.bind_from_world.iter().zip(&t.bind_from_world) {
            assert!(x.abs_diff_eq(*y, tol));
        }
    }
    assert_eq!(a.clips.len(), b.clips.len());
    for (c, d) in a.clips.iter().zip(&b.clips) {
        assert_eq!(c.name, d.name);
        assert_eq!(c.times, d.times);
        assert_eq!(c.channels.len(), d.channels.len());
        for (x, y) in c.channels.iter().zip(&d.channels) {
            match (x, y) {
                (
                    Channel::Translation { values: u, .. },
                    Channel::Translation { values: v, .. },
                )
                | (Channel::Scale { values: u, .. }, Channel::Scale { values: v, .. }) => {
                    assert!(u.iter().zip(v).all(|(p, q)| close3(*p, *q, tol)))
                }
                (Channel::Rotation { values: u, .. }, Channel::Rotation { values: v, .. }) => {
                    assert!(u.iter().zip(v).all(|(p, q)| p.dot(*q).abs() > 1.0 - tol))
                }
                (
                    Channel::MorphWeights {
                        mesh: m1,
                        values: u,
                    },
                    Channel::MorphWeights {
                        mesh: m2,
                        values: v,
                    },
                ) => {
                    assert_eq!(m1, m2);
                    assert_eq!(u, v);
                }
                _ => panic!("channel kinds differ: {x:?} vs {y:?}"),
            }
        }
    }
    assert_eq!(a.point_sets.len(), b.point_sets.len());
    for (p, q) in a.point_sets.iter().zip(&b.point_sets) {
        assert_eq!(p.name, q.name);
        assert_eq!(p.colors, q.colors);
        assert_eq!(p.parent_mesh, q.parent_mesh);
        for (x, y) in p.positions.iter().zip(&q.positions) {
            assert!(close3(*x, *y, tol), "{x} vs {y}");
        }
    }
}

#[test]
fn every_data_kind_survives_a_glb_round_trip() {
    let scene = every_kind_scene();
    let bytes = to_glb_bytes(&scene).unwrap();
    let back = read_slice(&bytes).unwrap();
    assert_scene_close(&scene, &back, 1e-5);
    // And a second trip is stable.
    let again = read_slice(&to_glb_bytes(&back).unwrap()).unwrap();
    assert_scene_close(&back, &again, 1e-6);
}

#[test]
fn gltf_json_and_glb_files_round_trip_through_disk() {
    let dir = std::env::temp_dir().join(format!("limber-gltf-rt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = every_kind_scene();
    for name in ["s.glb", "s.gltf"] {
        let path = dir.join(name);
        write_path(&path, &scene).unwrap();
        assert_scene_close(&scene, &read_path(&path).unwrap(), 1e-5);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn written_file_is_y_up() {
    // A vertex at Blender +Z (up) must be stored at glTF +Y.
    let mut scene = every_kind_scene();
    scene.meshes.truncate(1);
    scene.point_sets.clear();
    scene.meshes[0].positions[3] = Vec3::new(0.0, 0.0, 2.0);
    let bytes = to_glb_bytes(&scene).unwrap();
    let gltf = ::gltf::Gltf::from_slice(&bytes).unwrap();
    let buffers = ::gltf::import_buffers(&gltf.document, None, gltf.blob.clone()).unwrap();
    let mesh = gltf.document.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()].0[..]));
    let p: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(p[3], [0.0, 2.0, 0.0]);
}

#[test]
fn bad_scenes_are_rejected_before_writing() {
    let mut s = every_kind_scene();
    s.meshes[0].positions[1].x = f32::NAN;
    assert!(matches!(to_glb_bytes(&s), Err(Error::Input(m)) if m.contains("NaN")));
    let mut s = every_kind_scene();
    s.meshes[0].triangles[0][2] = 99;
    assert!(matches!(to_glb_bytes(&s), Err(Error::Input(m)) if m.contains("indexes past")));
    let mut s = every_kind_scene();
    s.meshes[0].skin.as_mut().unwrap().weights[2] = [0.0; 4];
    assert!(
        matches!(to_glb_bytes(&s), Err(Error::Input(m)) if m.contains("no positive skin weight"))
    );
    let mut s = every_kind_scene();
    s.clips[0].times[1] = 0.0;
    assert!(matches!(to_glb_bytes(&s), Err(Error::Input(m)) if m.contains("strictly increasing")));
    let mut s = every_kind_scene();
    s.skeletons[0].parents[1] = Some(2);
    assert!(matches!(to_glb_bytes(&s), Err(Error::Input(m)) if m.contains("parents first")));
}

/// World positions of a skinned mesh at rest, computed from the Scene alone.
fn skinned_rest_positions(scene: &Scene, mesh: &MeshData) -> Vec<Vec3> {
    let Some(skin) = &mesh.skin else {
        return mesh
            .positions
            .iter()
            .map(|p| mesh.world_from_mesh.transform_point3(*p))
            .collect();
    };
    let s = &scene.skeletons[skin.skeleton];
    let mut world: Vec<Mat4> = Vec::new();
    for j in 0..s.parents.len() {
        let local = s.rest_local[j].matrix();
        world.push(match s.parents[j] {
            Some(p) => world[p] * local,
            None => local,
        });
    }
    mesh.positions
        .iter()
        .zip(skin.joints.iter().zip(&skin.weights))
        .map(|(p, (js, ws))| {
            let mut acc = Vec3::ZERO;
            for k in 0..4 {
                if ws[k] > 0.0 {
                    let j = js[k] as usize;
                    acc += ws[k] * (world[j] * s.bind_from_world[j]).transform_point3(*p);
                }
            }
            acc
        })
        .collect()
}

#[test]
fn cesium_man_reads_with_expected_counts_and_stands_up_in_z() {
    let scene = read_path(&fixture("CesiumMan.glb")).unwrap();
    assert_eq!(scene.meshes.len(), 1);
    assert_eq!(scene.meshes[0].positions.len(), 3273);
    assert!(scene.meshes[0].normals.is_some() && scene.meshes[0].uvs.is_some());
    assert_eq!(scene.skeletons.len(), 1);
    assert_eq!(scene.skeletons[0].joint_names.len(), 19);
    // COLLADA2GLTF writes one unnamed animation per joint; they form one clip.
    assert_eq!(scene.clips.len(), 1);
    assert_eq!(scene.clips[0].channels.len(), 19 * 3);
    let posed = skinned_rest_positions(&scene, &scene.meshes[0]);
    let lo = posed
        .iter()
        .fold(Vec3::splat(f32::INFINITY), |a, p| a.min(*p));
    let hi = posed
        .iter()
        .fold(Vec3::splat(f32::NEG_INFINITY), |a, p| a.max(*p));
    let ext = hi - lo;
    assert!(
        ext.z > 1.2 * ext.x && ext.z > 1.2 * ext.y,
        "man is not upright in Blender Z: extent {ext}"
    );
    assert!(lo.z > -0.05 && lo.z < 0.05, "feet at z = 0, got {}", lo.z);
}

#[test]
fn robot_expressive_reads_joints_clips_morphs_and_rigid_parts() {
    let path = fixture("RobotExpressive.glb");
    let scene = read_path(&path).unwrap();
    // Two skins with the same 43 joints and bind matrices merge into one.
    assert_eq!(scene.skeletons.len(), 1);
    assert_eq!(scene.skeletons[0].joint_names.len(), 43);
    assert_eq!(scene.clips.len(), 14);
    for name in ["Walking", "Running", "Dance", "Idle", "Jump", "Wave"] {
        assert!(
            scene.clips.iter().any(|c| c.name == name),
            "missing clip {name}"
        );
    }
    let head = scene.meshes.iter().find(|m| m.name == "Head").unwrap();
    let names: Vec<&str> = head.morph_targets.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["Angry", "Surprised", "Sad"]);
    assert_eq!(scene.meshes.len(), 14);
    assert!(
        scene.meshes.iter().all(|m| m.skin.is_some()),
        "rigid parts become skinned"
    );

    // Rest pose from the Scene equals the file's node hierarchy applied to
    // the raw glTF vertices, converted to Z up: checks the axis conversion,
    // the joint re-ordering and the rigid-part binding together.
    let gltf = ::gltf::Gltf::open(&path).unwrap();
    let buffers = ::gltf::import_buffers(&gltf.document, None, gltf.blob.clone()).unwrap();
    let mut world = vec![Mat4::IDENTITY; gltf.document.nodes().len()];
    fn walk(n: ::gltf::Node, parent: Mat4, world: &mut [Mat4]) {
        let w = parent * Mat4::from_cols_array_2d(&n.transform().matrix());
        world[n.index()] = w;
        for c in n.children() {
            walk(c, w, world);
        }
    }
    for n in gltf.document.scenes().next().unwrap().nodes() {
        walk(n, Mat4::IDENTITY, &mut world);
    }
    let mut checked = 0;
    for node in gltf.document.nodes() {
        let (Some(mesh), None) = (node.mesh(), node.skin()) else {
            continue;
        };
        let ours = scene
            .meshes
            .iter()
            .find(|m| m.name == mesh.name().unwrap())
            .unwrap();
        let expected: Vec<Vec3> = mesh
            .primitives()
            .flat_map(|p| {
                let r = p.reader(|b| Some(&buffers[b.index()].0[..]));
                r.read_positions().unwrap().collect::<Vec<_>>()
            })
            .map(|p| vec_from_gltf(world[node.index()].transform_point3(Vec3::from(p))))
            .collect();
        let got = skinned_rest_positions(&scene, ours);
        let scale = expected
            .iter()
            .fold(0f32, |a, p| a.max(p.abs().max_element()))
            .max(1.0);
        for (e, g) in expected.iter().zip(&got) {
            assert!(
                (*e - *g).length() < 1e-4 * scale,
                "{}: {e} vs {g}",
                ours.name
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 12);
}

#[test]
fn fixtures_survive_a_write_read_round_trip() {
    for name in ["CesiumMan.glb", "RobotExpressive.glb"] {
        let scene = read_path(&fixture(name)).unwrap();
        let back = read_slice(&to_glb_bytes(&scene).unwrap()).unwrap();
        assert_scene_close(&scene, &back, 2e-4);
    }
}

/// Builds a minimal glTF with one animated node, interpolation `interp`.
fn one_track_gltf(interp: &str, times: &[f32], values: &[f32]) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let positions: [f32; 9] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    for x in positions.iter().chain(times).chain(values) {
        bin.extend(x.to_le_bytes());
    }
    let tb = 36;
    let vb = tb + 4 * times.len();
    let json = serde_json::json!({
        "asset": {"version": "2.0"},
        "nodes": [{"children": [1]}, {"mesh": 0}],
        "skins": [{"joints": [0]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "buffers": [{"byteLength": bin.len(), "uri": format!("data:application/octet-stream;base64,{}", b64(&bin))}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": tb, "byteLength": 4 * times.len()},
            {"buffer": 0, "byteOffset": vb, "byteLength": 4 * values.len()}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]},
            {"bufferView": 1, "componentType": 5126, "count": times.len(), "type": "SCALAR"},
            {"bufferView": 2, "componentType": 5126, "count": values.len() / 3, "type": "VEC3"}
        ],
        "animations": [{"name": "A", "samplers": [{"input": 1, "output": 2, "interpolation": interp}],
                        "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]}]
    });
    serde_json::to_vec(&json).unwrap()
}

fn b64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in data.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            s.push(if k <= c.len() {
                A[(n >> (18 - 6 * k) & 63) as usize] as char
            } else {
                '='
            });
        }
    }
    s
}

fn translations(scene: &Scene, track: usize) -> (&[f32], &[Vec3]) {
    match &scene.clips[0].channels[track] {
        Channel::Translation { values, .. } => (&scene.clips[0].times, values),
        other => panic!("{other:?}"),
    }
}

#[test]
fn cubic_spline_and_step_tracks_are_evaluated() {
    // Two keys (t = 0, 2); tangents chosen so the Hermite midpoint is
    // v0/2 + v1/2 + td/8 * (b0 - a1): here x(1) = 0.5 + 2/8 * (1 - (-1)) = 1.0.
    let values = [
        0.0, 0.0, 0.0, /* a0 */ 0.0, 0.0, 0.0, /* v0 */ 1.0, 0.0, 0.0, /* b0 */
        -1.0, 0.0, 0.0, /* a1 */ 1.0, 0.0, 0.0, /* v1 */ 0.0, 0.0, 0.0, /* b1 */
    ];
    let scene = read_slice(&one_track_gltf("CUBICSPLINE", &[0.0, 2.0], &values)).unwrap();
    let (times, v) = translations(&scene, 0);
    assert_eq!(times, [0.0, 2.0]);
    assert!(close3(v[1], Vec3::X, 1e-6));
    // Evaluate at the midpoint by adding a second key-time source: use the
    // sampler directly through a STEP track on the union of times.
    let scene = read_slice(&one_track_gltf(
        "STEP",
        &[0.0, 1.0, 2.0],
        &[0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 7.0, 0.0, 0.0],
    ))
    .unwrap();
    let (_, v) = translations(&scene, 0);
    assert_eq!(v[1], Vec3::new(5.0, 0.0, 0.0));
    // glTF +Z translation becomes Blender -Y.
    let scene = read_slice(&one_track_gltf("LINEAR", &[0.0], &[0.0, 0.0, 3.0])).unwrap();
    assert_eq!(translations(&scene, 0).1[0], Vec3::new(0.0, -3.0, 0.0));
}

#[test]
fn cubic_spline_midpoint_matches_hermite_formula() {
    let values = [
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, //
        -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ];
    let times = [0.0f32, 2.0];
    let got = super::gltf_read::sample_for_test(
        &times,
        &values,
        3,
        ::gltf::animation::Interpolation::CubicSpline,
        1.0,
    );
    // h00 = h01 = 1/2, h10 = 1/8, h11 = -1/8 at s = 1/2; td = 2.
    let expected = 0.5 * 0.0 + 0.125 * 2.0 * 1.0 + 0.5 * 1.0 + 0.125 * 2.0;
    assert!((got[0] - expected).abs() < 1e-6, "{got:?}");
}

#[test]
fn corrupt_files_give_clear_errors() {
    assert!(matches!(read_slice(b""), Err(Error::Format(m)) if m.contains("empty")));
    assert!(matches!(read_slice(b"hello world"), Err(Error::Format(m)) if m.contains("glTF")));
    assert!(matches!(
        read_path(&fixture("does_not_exist.glb")),
        Err(Error::Io(_))
    ));
    let bytes = std::fs::read(fixture("CesiumMan.glb")).unwrap();
    match read_slice(&bytes[..bytes.len() / 2]) {
        Err(Error::Format(m)) => assert!(!m.is_empty()),
        other => panic!("truncated file read as {other:?}"),
    }
    // NaN in a position accessor.
    let mut s = every_kind_scene();
    s.meshes.truncate(1);
    s.point_sets.clear();
    let mut glb = to_glb_bytes(&s).unwrap();
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let bin_start = 20 + json_len + 8;
    // POSITION is the first accessor written after the bind matrices (3 * 64 bytes).
    glb[bin_start + 192..bin_start + 196].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(matches!(read_slice(&glb), Err(Error::Format(m)) if m.contains("NaN")));
}

#[test]
fn fuzzed_truncations_and_bit_flips_never_panic() {
    use rand::{Rng, SeedableRng};
    let mut s = every_kind_scene();
    s.point_sets.truncate(1);
    let good = to_glb_bytes(&s).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut ok = 0;
    for cut in (0..good.len()).step_by(7) {
        if read_slice(&good[..cut]).is_ok() {
            ok += 1;
        }
    }
    assert_eq!(ok, 0, "every truncation of a GLB must fail");
    for _ in 0..3000 {
        let mut bad = good.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(0..bad.len());
            bad[i] ^= 1 << rng.random_range(0..8);
        }
        let _ = read_slice(&bad);
    }
    let cesium = std::fs::read(fixture("CesiumMan.glb")).unwrap();
    for cut in (0..cesium.len()).step_by(cesium.len() / 97) {
        assert!(read_slice(&cesium[..cut]).is_err());
    }
    let mut json_bad = 0;
    // Flips inside the JSON chunk exercise the parser and validator paths.
    let json_len = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
    for _ in 0..3000 {
        let mut bad = good.clone();
        let i = rng.random_range(20..20 + json_len);
        bad[i] = rng.random_range(32..127);
        if read_slice(&bad).is_err() {
            json_bad += 1;
        }
    }
    assert!(json_bad > 0);
    assert_eq!(
        super::gltf_read::PANICS_CAUGHT.load(std::sync::atomic::Ordering::Relaxed),
        0,
        "a corrupt file reached a panic inside the gltf crate; handle that case explicitly"
    );
}

/// `tests/fixtures/every_kind.gltf` is the every-kind scene as written by
/// Limber, for the pytest suite (validator and CLI). This keeps it current:
/// run with `LIMBER_REGENERATE_FIXTURES=1` after changing the writer.
#[test]
fn every_kind_fixture_is_current() {
    let path = fixture("every_kind.gltf");
    let fresh = super::gltf_write::to_gltf_json(&every_kind_scene()).unwrap();
    if std::env::var_os("LIMBER_REGENERATE_FIXTURES").is_some() {
        std::fs::write(&path, &fresh).unwrap();
    }
    let on_disk =
        std::fs::read(&path).expect("run with LIMBER_REGENERATE_FIXTURES=1 to create the fixture");
    let a = read_slice(&on_disk).unwrap();
    assert_scene_close(&every_kind_scene(), &a, 1e-6);
    assert_eq!(
        on_disk, fresh,
        "fixture is stale: run with LIMBER_REGENERATE_FIXTURES=1"
    );
}

// --- Writing a result as the source file plus edits (io::gltf_edit).

use super::gltf_edit::{Binding, Source};
use super::uri::ReadOptions;

fn source(name: &str) -> Source {
    Source::read(&fixture(name), &ReadOptions::default()).unwrap()
}

/// The output's JSON chunk.
fn json_of(glb: &[u8]) -> serde_json::Value {
    let n = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    serde_json::from_slice(&glb[20..20 + n]).unwrap()
}

#[test]
fn an_unedited_source_comes_back_with_its_scene_and_materials() {
    for name in ["CesiumMan.glb", "RobotExpressive.glb", "every_kind.gltf"] {
        let src = source(name);
        let (bytes, warnings) = src.edit().finish(false).unwrap();
        assert!(warnings.is_empty(), "{name}: {warnings:?}");
        let back = read_slice(&bytes).unwrap();
        assert_scene_close(&canonical_skins(src.scene()), &canonical_skins(&back), 1e-5);
        let after = json_of(&bytes);
        if name.ends_with(".glb") {
            let before = json_of(&std::fs::read(fixture(name)).unwrap());
            assert_eq!(before.get("materials"), after.get("materials"), "{name}");
            assert_eq!(before.get("textures"), after.get("textures"), "{name}");
        }
        // One buffer, no URIs left.
        assert_eq!(after["buffers"].as_array().map(Vec::len), Some(1));
        assert!(after["buffers"][0].get("uri").is_none());
    }
}

/// Skins with each vertex's influences merged per joint and sorted (the
/// writer cleans duplicate joints and renormalises in f32).
fn canonical_skins(scene: &Scene) -> Scene {
    let mut s = scene.clone();
    for m in &mut s.meshes {
        if let Some(skin) = &mut m.skin {
            for (js, ws) in skin.joints.iter_mut().zip(skin.weights.iter_mut()) {
                let mut pairs: Vec<(u16, f32)> = Vec::new();
                for k in 0..4 {
                    if ws[k] > 0.0 {
                        match pairs.iter_mut().find(|p| p.0 == js[k]) {
                            Some(p) => p.1 += ws[k],
                            None => pairs.push((js[k], ws[k])),
                        }
                    }
                }
                pairs.sort_by_key(|p| p.0);
                *js = [0; 4];
                *ws = [0.0; 4];
                for (k, (j, w)) in pairs.into_iter().enumerate() {
                    js[k] = j;
                    ws[k] = w;
                }
            }
        }
    }
    s
}

/// World positions at rest of every mesh of a scene.
fn world_rest(scene: &Scene) -> Vec<Vec<Vec3>> {
    scene
        .meshes
        .iter()
        .map(|m| skinned_rest_positions(scene, m))
        .collect()
}

#[test]
fn binding_keeps_every_vertex_where_the_file_shows_it_at_rest() {
    // A one-joint skeleton at the origin with an identity bind: the bound
    // mesh must look at rest exactly as in the file, whatever skinned or
    // transformed it there (CesiumMan: a skin; Robot's torso: a rigid part
    // under a joint; every_kind's prop: a scaled, turned node).
    for (name, mesh_name) in [
        ("CesiumMan.glb", "Cesium_Man"),
        ("RobotExpressive.glb", "Torso"),
        ("every_kind.gltf", "Prop"),
    ] {
        let src = source(name);
        let mi = src
            .scene()
            .meshes
            .iter()
            .position(|m| m.name == mesh_name)
            .unwrap();
        let before = world_rest(src.scene());
        let nv = src.scene().meshes[mi].positions.len();
        let skeleton = SkeletonData {
            name: "test_rig".into(),
            joint_names: vec!["root".into()],
            parents: vec![None],
            rest_local: vec![Trs::default()],
            bind_from_world: vec![Mat4::IDENTITY],
        };
        let mut edit = src.edit();
        let s = edit.add_skeleton(&skeleton).unwrap();
        edit.bind_meshes(
            s,
            &[Binding {
                mesh: mi,
                joints: vec![[0; 4]; nv],
                weights: vec![[1.0, 0.0, 0.0, 0.0]; nv],
            }],
        )
        .unwrap();
        let (bytes, _) = edit.finish(false).unwrap();
        let back = read_slice(&bytes).unwrap();
        assert_eq!(
            back.meshes.len(),
            src.scene().meshes.len(),
            "{name}: other meshes kept"
        );
        let bm = back
            .meshes
            .iter()
            .position(|m| m.name == mesh_name)
            .unwrap();
        let after = skinned_rest_positions(&back, &back.meshes[bm]);
        assert_eq!(after.len(), nv);
        let scale = before[mi]
            .iter()
            .fold(0f32, |a, p| a.max(p.abs().max_element()));
        for (v, (a, b)) in after.iter().zip(&before[mi]).enumerate() {
            assert!(
                (*a - *b).length() <= 1e-5 * scale.max(1.0),
                "{name} vertex {v}: {a} vs {b}"
            );
        }
        // Normals come along, unit length.
        if let (Some(n0), Some(n1)) = (&src.scene().meshes[mi].normals, &back.meshes[bm].normals) {
            assert_eq!(n0.len(), n1.len());
            assert!(n1.iter().all(|n| (n.length() - 1.0).abs() < 1e-4));
        }
        // Unbound meshes are unchanged.
        for (k, m) in src.scene().meshes.iter().enumerate() {
            if k == mi {
                continue;
            }
            let j = back
                .meshes
                .iter()
                .position(|b| b.name == m.name && b.positions.len() == m.positions.len());
            assert!(j.is_some(), "{name}: mesh {} kept", m.name);
        }
        let doc = json_of(&bytes);
        let skinned_roots = doc["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|n| n.get("skin").is_some())
            .all(|n| n.get("translation").is_none() && n.get("matrix").is_none());
        assert!(skinned_roots, "{name}: skinned nodes carry no transform");
    }
}

#[test]
fn geometry_replacement_keeps_other_attributes_and_splits_per_primitive() {
    let src = source("every_kind.gltf");
    let mi = src
        .scene()
        .meshes
        .iter()
        .position(|m| m.name == "Prop")
        .unwrap();
    let m = &src.scene().meshes[mi];
    let world: Vec<Vec3> = m
        .positions
        .iter()
        .map(|p| m.world_from_mesh.transform_point3(*p) + Vec3::new(0.0, 0.0, 0.5))
        .collect();
    // Vertex 0 split: the only triangle uses a copy of it.
    let mut sources: Vec<u32> = (0..m.positions.len() as u32).collect();
    sources.push(0);
    let mut positions = world.clone();
    positions.push(world[0]);
    let tris = vec![[3, 1, 2]];
    let colours = vec![[0.5, 0.25, 1.0, 1.0]; sources.len()];
    let mut edit = src.edit();
    edit.replace_geometry(mi, &sources, &tris, &positions, Some(&colours))
        .unwrap();
    let (bytes, _) = edit.finish(false).unwrap();
    let back = read_slice(&bytes).unwrap();
    let b = back.meshes.iter().find(|x| x.name == "Prop").unwrap();
    assert_eq!(b.positions.len(), 4);
    assert_eq!(b.triangles, vec![[3, 1, 2]]);
    let moved: Vec<Vec3> = b
        .positions
        .iter()
        .map(|p| b.world_from_mesh.transform_point3(*p))
        .collect();
    for (a, w) in moved.iter().zip(&positions) {
        assert!((*a - *w).length() < 1e-5, "{a} vs {w}");
    }
    assert_eq!(b.colors.as_ref().map(|c| c[3]), Some([0.5, 0.25, 1.0, 1.0]));
    // Wrong triangle counts are refused.
    assert!(src
        .edit()
        .replace_geometry(mi, &sources, &[], &positions, None)
        .is_err());
}

#[test]
fn a_required_unknown_extension_is_refused_and_optional_ones_are_named() {
    let mut doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fixture("every_kind.gltf")).unwrap()).unwrap();
    doc["extensionsUsed"] = serde_json::json!(["EXT_unknown_thing"]);
    doc["nodes"][0]["extensions"] = serde_json::json!({"EXT_unknown_thing": {"a": 1}});
    let bytes = serde_json::to_vec(&doc).unwrap();
    let src = super::gltf_edit::source_from_slice(&bytes).unwrap();
    let (out, warnings) = src.edit().finish(false).unwrap();
    assert!(
        warnings.iter().any(|w| w.contains("EXT_unknown_thing")),
        "{warnings:?}"
    );
    let j = json_of(&out);
    assert!(j.get("extensionsUsed").is_none() && j["nodes"][0].get("extensions").is_none());
    doc["extensionsRequired"] = serde_json::json!(["EXT_unknown_thing"]);
    let bytes = serde_json::to_vec(&doc).unwrap();
    assert!(matches!(
        super::gltf_edit::source_from_slice(&bytes),
        Err(Error::Input(m)) if m.contains("requires")
    ));
}
