//! glTF scenes in and out of the rig-from-motion pipeline (the CLI's
//! `limber rig`): the first animated mesh's clips become example motions
//! (morph-target clips, or skinned clips sampled to vertex positions whose
//! skin is then ignored), and the discovered rig is written back onto the
//! same mesh with the vertices in the same count and order.

use glam::{Mat4, Quat, Vec3};

use super::{Ground, Input, Motion, Output};
use crate::error::{Error, Result};
use crate::io::gltf_edit::{Binding, Rigging};
use crate::io::scene::{Channel, Clip, MeshData, Scene, SkeletonData, Trs};
use crate::mesh::TriMesh;

/// The motions found in a scene and the mesh they animate.
#[derive(Debug, Clone)]
pub struct SceneMotion {
    pub input: Input,
    pub mesh_index: usize,
    /// Key times (seconds) of each motion's frames.
    pub times: Vec<Vec<f32>>,
}

fn clip_animates(mesh_index: usize, mesh: &MeshData, clip: &Clip) -> bool {
    clip.channels.iter().any(|c| match c {
        Channel::MorphWeights { mesh: m, .. } => *m == mesh_index && !mesh.morph_targets.is_empty(),
        Channel::Translation { skeleton, .. }
        | Channel::Rotation { skeleton, .. }
        | Channel::Scale { skeleton, .. } => {
            mesh.skin.as_ref().is_some_and(|s| s.skeleton == *skeleton)
        }
    })
}

/// Even subsample of `0..n` to at most `max` indices, first and last kept.
fn frame_indices(n: usize, max: usize) -> Vec<usize> {
    if n <= max || max < 2 {
        return (0..n).collect();
    }
    (0..max)
        .map(|i| ((i as f64) * (n - 1) as f64 / (max - 1) as f64).round() as usize)
        .collect()
}

/// World transforms of `skeleton`'s joints (the scene's skeleton number
/// `index`) at key `k` of `clip`: the rest local transforms, each replaced
/// by the clip's translation, rotation or scale key where it has one, then
/// composed parents first. An empty clip gives the rest pose.
pub fn joint_world_transforms(
    skeleton: &SkeletonData,
    index: usize,
    clip: &Clip,
    k: usize,
) -> Vec<Mat4> {
    let sk = skeleton;
    let nj = sk.joint_names.len();
    let mut local: Vec<Trs> = sk.rest_local.clone();
    for c in &clip.channels {
        match c {
            Channel::Translation {
                skeleton,
                joint,
                values,
            } if *skeleton == index && *joint < nj => {
                if let Some(v) = values.get(k) {
                    local[*joint].translation = *v;
                }
            }
            Channel::Rotation {
                skeleton,
                joint,
                values,
            } if *skeleton == index && *joint < nj => {
                if let Some(v) = values.get(k) {
                    local[*joint].rotation = *v;
                }
            }
            Channel::Scale {
                skeleton,
                joint,
                values,
            } if *skeleton == index && *joint < nj => {
                if let Some(v) = values.get(k) {
                    local[*joint].scale = *v;
                }
            }
            _ => {}
        }
    }
    let mut world = vec![Mat4::IDENTITY; nj];
    for j in 0..nj {
        let l = local[j].matrix();
        world[j] = match sk.parents[j] {
            Some(p) if p < j => world[p] * l,
            _ => l,
        };
    }
    world
}

/// Vertex positions of `mesh` (mesh space; world space for a skinned mesh)
/// at key `k` of `clip`: morph targets (the mesh's default weights, as the
/// clip overrides them) then skinning (the skeleton's rest transforms, as
/// the clip overrides them); an empty clip gives the rest pose.
pub fn sample_frame(scene: &Scene, mesh_index: usize, clip: &Clip, k: usize) -> Result<Vec<Vec3>> {
    let mesh = &scene.meshes[mesh_index];
    let mut positions = mesh.positions.clone();
    // Morph targets: default weights overridden by the clip's channel.
    let mut weights = mesh.morph_weights.clone();
    weights.resize(mesh.morph_targets.len(), 0.0);
    for c in &clip.channels {
        if let Channel::MorphWeights { mesh: m, values } = c {
            if *m == mesh_index {
                if let Some(w) = values.get(k) {
                    for (dst, src) in weights.iter_mut().zip(w) {
                        *dst = *src;
                    }
                }
            }
        }
    }
    for (t, w) in mesh.morph_targets.iter().zip(&weights) {
        if *w != 0.0 {
            for (p, d) in positions.iter_mut().zip(&t.position_deltas) {
                *p += *d * *w;
            }
        }
    }
    let Some(skin) = &mesh.skin else {
        return Ok(positions);
    };
    let sk = scene.skeletons.get(skin.skeleton).ok_or_else(|| {
        Error::input(format!(
            "mesh {:?} is skinned to a missing skeleton",
            mesh.name
        ))
    })?;
    let world = joint_world_transforms(sk, skin.skeleton, clip, k);
    let skinning: Vec<Mat4> = world
        .iter()
        .zip(&sk.bind_from_world)
        .map(|(w, b)| *w * *b)
        .collect();
    Ok(positions
        .iter()
        .enumerate()
        .map(|(v, &p)| {
            let mut acc = Vec3::ZERO;
            for i in 0..4 {
                let w = skin.weights[v][i];
                if w > 0.0 {
                    acc += skinning[skin.joints[v][i] as usize].transform_point3(p) * w;
                }
            }
            acc
        })
        .collect())
}

/// Largest coordinate (metres) of a mesh the rig reads from a file.
const MAX_FILE_COORDINATE: f32 = 1e15;

/// Refuses a mesh whose vertices or morph deltas lie out of range, before
/// sampling turns them into infinities.
fn check_range(mesh: &MeshData) -> Result<()> {
    let far = |p: &Vec3| p.abs().max_element() > MAX_FILE_COORDINATE;
    if let Some(v) = mesh.positions.iter().position(far) {
        return Err(Error::input(format!(
            "mesh {:?}: vertex {v} is at {}, a coordinate out of range (the rig needs coordinates within ±{MAX_FILE_COORDINATE:e} m)",
            mesh.name, mesh.positions[v]
        )));
    }
    if let Some(t) = mesh
        .morph_targets
        .iter()
        .find(|t| t.position_deltas.iter().any(far))
    {
        return Err(Error::input(format!(
            "mesh {:?}: morph target {:?} moves a vertex out of range (beyond ±{MAX_FILE_COORDINATE:e} m)",
            mesh.name, t.name
        )));
    }
    Ok(())
}

/// The mesh called `name`, or an error listing the file's mesh names.
fn mesh_named(scene: &Scene, name: &str) -> Result<usize> {
    scene
        .meshes
        .iter()
        .position(|m| m.name == name)
        .ok_or_else(|| {
            let names: Vec<&str> = scene.meshes.iter().map(|m| m.name.as_str()).collect();
            Error::input(format!(
                "the file has no mesh named {name:?}; its meshes: {names:?}"
            ))
        })
}

/// Finds the mesh called `mesh_name` (default: the first mesh that a clip
/// animates) and samples every clip that animates it (at its key times,
/// evenly subsampled to `max_frames`).
pub fn input_from_scene(
    scene: &Scene,
    max_frames: usize,
    mesh_name: Option<&str>,
) -> Result<SceneMotion> {
    let found = match mesh_name {
        Some(name) => {
            let i = mesh_named(scene, name)?;
            let m = &scene.meshes[i];
            if !scene.clips.iter().any(|c| clip_animates(i, m, c)) {
                return Err(Error::input(format!(
                    "mesh {name:?} is not animated (no morph-target or skinned clip moves it): rig from motion needs an example motion"
                )));
            }
            Some((i, m))
        }
        None => scene
            .meshes
            .iter()
            .enumerate()
            .find(|(i, m)| scene.clips.iter().any(|c| clip_animates(*i, m, c))),
    };
    let Some((mesh_index, mesh)) = found else {
        return Err(Error::input(
            "no mesh in this file is animated (no morph-target or skinned clip): rig from motion needs an example motion",
        ));
    };
    check_range(mesh)?;
    let mut motions = Vec::new();
    let mut times = Vec::new();
    for clip in scene
        .clips
        .iter()
        .filter(|c| clip_animates(mesh_index, mesh, c))
    {
        let idx = frame_indices(clip.times.len(), max_frames);
        let frames = idx
            .iter()
            .map(|&k| sample_frame(scene, mesh_index, clip, k))
            .collect::<Result<Vec<_>>>()?;
        let t: Vec<f32> = idx.iter().map(|&k| clip.times[k]).collect();
        let duration = t.last().copied().unwrap_or(0.0) - t.first().copied().unwrap_or(0.0);
        let fps = if t.len() > 1 && duration > 0.0 {
            (t.len() - 1) as f32 / duration
        } else {
            30.0
        };
        motions.push(Motion::example(
            clip.name.clone(),
            fps,
            Ground::Grounded,
            frames,
        ));
        times.push(t);
    }
    // The rest shape is the mesh as its file poses it without animation: for
    // a skinned mesh that is the skinned rest pose (glTF positions are in
    // bind space, which inverse bind matrices may rotate or scale).
    let empty = Clip::default();
    let rest_positions = sample_frame(scene, mesh_index, &empty, 0)?;
    let rest = TriMesh::new(rest_positions, mesh.triangles.clone())?;
    Ok(SceneMotion {
        input: Input {
            mesh: rest,
            motions,
            up: object_up(mesh),
        },
        mesh_index,
        times,
    })
}

/// The rest mesh of a file for motions from elsewhere (a video, a score):
/// the mesh called `mesh_name`, by default its first animated mesh if any,
/// else its first mesh, with no motions (the caller adds them). Clip times
/// come from each motion's fps.
pub fn rest_from_scene(scene: &Scene, mesh_name: Option<&str>) -> Result<SceneMotion> {
    let mesh_index = match mesh_name {
        Some(name) => mesh_named(scene, name)?,
        None => scene
            .meshes
            .iter()
            .enumerate()
            .find(|(i, m)| scene.clips.iter().any(|c| clip_animates(*i, m, c)))
            .map_or(0, |(i, _)| i),
    };
    let Some(mesh) = scene.meshes.get(mesh_index) else {
        return Err(Error::input("the file has no mesh to rig"));
    };
    check_range(mesh)?;
    let rest_positions = sample_frame(scene, mesh_index, &Clip::default(), 0)?;
    Ok(SceneMotion {
        input: Input {
            mesh: TriMesh::new(rest_positions, mesh.triangles.clone())?,
            motions: Vec::new(),
            up: object_up(mesh),
        },
        mesh_index,
        times: Vec::new(),
    })
}

/// World up (+Z after io's Y-up to Z-up turn) in the space the mesh's
/// sampled positions are in: a skinned mesh is sampled in world space
/// (joint world matrices), an unskinned one in its node's space.
fn object_up(mesh: &MeshData) -> Option<Vec3> {
    if mesh.skin.is_some() {
        return Some(Vec3::Z);
    }
    let m = glam::Mat3::from_mat4(mesh.world_from_mesh);
    if !(m.is_finite() && m.determinant().abs() > 1e-12) {
        return None;
    }
    (m.inverse() * Vec3::Z).try_normalize()
}

fn trs_of(m: Mat4) -> Trs {
    let (scale, rotation, translation) = m.to_scale_rotation_translation();
    Trs {
        translation,
        rotation: rotation.normalize(),
        scale,
    }
}

/// What the rig adds to the source file: the discovered skeleton, the
/// animated mesh bound to it (same vertices, in count and order; the file
/// keeps everything else, see `io::gltf_edit`), and one skeletal clip per
/// motion, named after it.
///
/// Errors: more influences per vertex than glTF's `JOINTS_0` holds (4),
/// which `limber rig` checks before the rig runs ([`check_output_config`]).
pub fn rigging(scene: &Scene, found: &SceneMotion, out: &Output) -> Result<Rigging> {
    check_output_config(out.influences)?;
    let mesh = &scene.meshes[found.mesh_index];
    let w_from_mesh = mesh.world_from_mesh;
    let nb = out.bone_names.len();
    let nv = mesh.positions.len();
    let skeleton_index = Rigging::skeleton_index(scene);
    let k = out.influences;
    let joints: Vec<[u16; 4]> = (0..nv)
        .map(|v| {
            std::array::from_fn(|i| {
                if i < k {
                    out.weight_indices[v * k + i] as u16
                } else {
                    0
                }
            })
        })
        .collect();
    let weights: Vec<[f32; 4]> = (0..nv)
        .map(|v| {
            std::array::from_fn(|i| {
                if i < k {
                    out.weight_values[v * k + i]
                } else {
                    0.0
                }
            })
        })
        .collect();
    let binding = Binding {
        mesh: found.mesh_index,
        joints,
        weights,
    };
    let a = &out.armature_from_bone_rest;
    let rest_rel: Vec<Mat4> = (0..nb)
        .map(|b| match out.parents[b] {
            None => w_from_mesh * a[b],
            Some(p) => a[p].inverse() * a[b],
        })
        .collect();
    let skeleton = SkeletonData {
        name: "limber_rig".into(),
        joint_names: out.bone_names.clone(),
        parents: out.parents.clone(),
        rest_local: rest_rel.iter().map(|&m| trs_of(m)).collect(),
        bind_from_world: (0..nb).map(|b| (w_from_mesh * a[b]).inverse()).collect(),
    };
    let mut clips = Vec::new();
    for (m, clip) in out.clips.iter().enumerate() {
        let times = found
            .times
            .get(m)
            .cloned()
            .unwrap_or_else(|| (0..clip.frames).map(|f| f as f32 / clip.fps).collect());
        let mut translations = vec![Vec::with_capacity(clip.frames); nb];
        let mut rotations = vec![Vec::with_capacity(clip.frames); nb];
        for f in 0..clip.frames {
            for b in 0..nb {
                let q = clip.rotations_wxyz[f * nb + b];
                let t = clip.locations[f * nb + b];
                let basis = Mat4::from_rotation_translation(
                    Quat::from_xyzw(q[1], q[2], q[3], q[0]).normalize(),
                    Vec3::from(t),
                );
                let local = trs_of(rest_rel[b] * basis);
                translations[b].push(local.translation);
                rotations[b].push(local.rotation);
            }
        }
        let mut channels = Vec::with_capacity(2 * nb);
        for (b, (t, r)) in translations.into_iter().zip(rotations).enumerate() {
            channels.push(Channel::Translation {
                skeleton: skeleton_index,
                joint: b,
                values: t,
            });
            channels.push(Channel::Rotation {
                skeleton: skeleton_index,
                joint: b,
                values: r,
            });
        }
        clips.push(Clip {
            name: clip.name.clone(),
            times,
            channels,
        });
    }
    Ok(Rigging {
        skeleton,
        bindings: vec![binding],
        clips,
    })
}

/// The most bone influences per vertex a glTF output holds (`JOINTS_0`).
pub const GLTF_MAX_INFLUENCES: usize = 4;

/// Checks, before a rig runs, that its settings fit a glTF output.
pub fn check_output_config(max_influences: usize) -> Result<()> {
    if max_influences > GLTF_MAX_INFLUENCES {
        return Err(Error::input(format!(
            "glTF stores at most {GLTF_MAX_INFLUENCES} influences per vertex here; set max_influences to {GLTF_MAX_INFLUENCES} or fewer (got {max_influences})"
        )));
    }
    Ok(())
}
