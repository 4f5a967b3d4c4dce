//! glTF scenes in and out of the rig-from-motion pipeline (the CLI's
//! `limber rig`): the character a file's clips animate (every mesh the
//! clips of its first animated mesh move: skinned meshes, morph-animated
//! meshes, rigid parts under joints) is merged into one rest mesh, its
//! clips become example motions (morph-target clips, or skinned clips
//! sampled to vertex positions whose skin is then ignored), and the
//! discovered rig is written back onto the same meshes, one skin for all
//! of them, with the vertices in the same count and order.

use glam::{Mat4, Quat, Vec3};

use super::{Ground, Input, Motion, Output};
use crate::error::{Error, Result};
use crate::io::gltf_edit::{Binding, Rigging};
use crate::io::scene::{Channel, Clip, MeshData, MeshPart, Scene, SkeletonData, Trs};
use crate::mesh::TriMesh;

/// The motions found in a scene and the meshes they animate, merged into
/// the pipeline's one rest mesh.
#[derive(Debug, Clone)]
pub struct SceneMotion {
    pub input: Input,
    /// The scene meshes in `input.mesh`, vertices concatenated in this
    /// order (each mesh's own vertex order).
    pub parts: Vec<MeshPart>,
    /// The file's other meshes, each with why the rig leaves it out.
    pub left_out: Vec<LeftOut>,
    /// World from the input's object space: a lone unskinned mesh is rigged
    /// in its node's space (its node transform), anything else in world
    /// space (the identity).
    pub world_from_object: Mat4,
    /// Key times (seconds) of each motion's frames.
    pub times: Vec<Vec<f32>>,
}

/// A mesh of the file that the rig does not include, and why.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct LeftOut {
    pub name: String,
    pub why: String,
}

/// How many frames [`input_from_scene`] samples from the clips.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameBudget {
    /// At most this many frames of any one clip.
    pub per_clip: usize,
    /// At most this many frames over all clips together (each clip keeps
    /// at least 2 where it has them): the fit's cost per step grows with
    /// the frames it holds, so a file of many clips is rigged from fewer
    /// frames of each.
    pub total: usize,
}

impl FrameBudget {
    /// Every key of every clip.
    pub const ALL: Self = Self {
        per_clip: usize::MAX,
        total: usize::MAX,
    };

    /// Frames for clips of `keys[c]` keys each: shares filled from the
    /// shortest clip up, so what a short clip cannot use goes to the longer
    /// ones.
    pub fn allot(&self, keys: &[usize]) -> Vec<usize> {
        let mut order: Vec<usize> = (0..keys.len()).collect();
        order.sort_by_key(|&c| (keys[c], c));
        let mut out = vec![0; keys.len()];
        let mut left = self.total;
        for (i, &c) in order.iter().enumerate() {
            let share = (left / (keys.len() - i)).max(2);
            out[c] = keys[c].min(self.per_clip).min(share);
            left = left.saturating_sub(out[c]);
        }
        out
    }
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

/// The character a file's clips animate, sampled into example motions:
/// by default every mesh with faces that the clips moving the first
/// animated mesh also move (skinned meshes, morph-animated meshes and rigid
/// parts hanging under animated joints, which io reads as skinned to their
/// joint), merged in world space into one rest mesh; with `mesh_name`, that
/// mesh alone. Each of those clips becomes one motion, sampled at its key
/// times within `budget`. Every other mesh is listed in
/// [`SceneMotion::left_out`] with the reason.
///
/// Errors ([`Error::Input`]): no animated mesh, a named mesh that is
/// missing or not animated, coordinates out of range.
pub fn input_from_scene(
    scene: &Scene,
    budget: FrameBudget,
    mesh_name: Option<&str>,
) -> Result<SceneMotion> {
    let animated = |i: usize| {
        let m = &scene.meshes[i];
        scene.clips.iter().any(|c| clip_animates(i, m, c))
    };
    let first = match mesh_name {
        Some(name) => {
            let i = mesh_named(scene, name)?;
            if !animated(i) {
                return Err(Error::input(format!(
                    "mesh {name:?} is not animated (no morph-target or skinned clip moves it): rig from motion needs an example motion"
                )));
            }
            i
        }
        None => (0..scene.meshes.len())
            .find(|&i| animated(i) && !scene.meshes[i].triangles.is_empty())
            .ok_or_else(|| {
                Error::input(
                    "no mesh in this file is animated (no morph-target or skinned clip): rig from motion needs an example motion",
                )
            })?,
    };
    let clips: Vec<&Clip> = scene
        .clips
        .iter()
        .filter(|c| clip_animates(first, &scene.meshes[first], c))
        .collect();
    let (members, left_out) = match mesh_name {
        Some(_) => (vec![first], Vec::new()),
        None => body_of(scene, first, &clips),
    };
    let keys: Vec<usize> = clips.iter().map(|c| c.times.len()).collect();
    let allotted = budget.allot(&keys);
    let mut motions = Vec::new();
    let mut times = Vec::new();
    let body = Body::new(scene, &members)?;
    for (clip, &count) in clips.iter().zip(&allotted) {
        let idx = frame_indices(clip.times.len(), count);
        let frames = idx
            .iter()
            .map(|&k| body.sample(scene, clip, k))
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
    body.into_scene_motion(scene, motions, times, left_out)
}

/// The rest mesh of a file for motions from elsewhere (a video, a score):
/// the mesh called `mesh_name`, or by default every mesh with faces merged
/// in world space (a static file holds no clip to tell the character from
/// anything else), with no motions (the caller adds them). Clip times come
/// from each motion's fps.
pub fn rest_from_scene(scene: &Scene, mesh_name: Option<&str>) -> Result<SceneMotion> {
    let (members, left_out) = match mesh_name {
        Some(name) => (vec![mesh_named(scene, name)?], Vec::new()),
        None => {
            let mut members = Vec::new();
            let mut left_out = Vec::new();
            for (i, m) in scene.meshes.iter().enumerate() {
                if m.triangles.is_empty() {
                    left_out.push(LeftOut {
                        name: m.name.clone(),
                        why: "it has no faces (triangles)".into(),
                    });
                } else {
                    members.push(i);
                }
            }
            (members, left_out)
        }
    };
    if members.is_empty() {
        return Err(Error::input("the file has no mesh with faces to rig"));
    }
    let body = Body::new(scene, &members)?;
    body.into_scene_motion(scene, Vec::new(), Vec::new(), left_out)
}

/// The meshes moved with mesh `first` by `clips` (in scene order, `first`
/// among them), and the others with why they are left out.
fn body_of(scene: &Scene, first: usize, clips: &[&Clip]) -> (Vec<usize>, Vec<LeftOut>) {
    let first_name = &scene.meshes[first].name;
    let mut members = Vec::new();
    let mut left_out = Vec::new();
    for (i, m) in scene.meshes.iter().enumerate() {
        let moved = clips.iter().any(|c| clip_animates(i, m, c));
        let why = if m.triangles.is_empty() {
            Some("it has no faces (triangles)".to_string())
        } else if moved {
            None
        } else if scene.clips.iter().any(|c| clip_animates(i, m, c)) {
            Some(format!(
                "none of the clips that move {first_name:?} moves it (rig it alone with --mesh)"
            ))
        } else {
            Some("no clip moves it (a static mesh)".to_string())
        };
        match why {
            None => members.push(i),
            Some(why) => left_out.push(LeftOut {
                name: m.name.clone(),
                why,
            }),
        }
    }
    (members, left_out)
}

/// Scene meshes merged into the pipeline's object space: one mesh in the
/// space [`sample_frame`] gives it, several in world space.
struct Body {
    parts: Vec<MeshPart>,
    /// Object from each part's sampled space.
    object_from_sampled: Vec<Mat4>,
    world_from_object: Mat4,
}

impl Body {
    fn new(scene: &Scene, members: &[usize]) -> Result<Self> {
        let sampled_space = |m: usize| {
            let mesh = &scene.meshes[m];
            if mesh.skin.is_some() {
                Mat4::IDENTITY
            } else {
                mesh.world_from_mesh
            }
        };
        let world_from_object = match members {
            [only] => sampled_space(*only),
            _ => Mat4::IDENTITY,
        };
        let object_from_world = world_from_object.inverse();
        let mut parts = Vec::with_capacity(members.len());
        let mut first_vertex = 0;
        for &m in members {
            let mesh = &scene.meshes[m];
            check_range(mesh)?;
            parts.push(MeshPart {
                mesh: m,
                name: mesh.name.clone(),
                first_vertex,
                vertex_count: mesh.positions.len(),
            });
            first_vertex += mesh.positions.len();
        }
        let object_from_sampled = members
            .iter()
            .map(|&m| object_from_world * sampled_space(m))
            .collect();
        Ok(Self {
            parts,
            object_from_sampled,
            world_from_object,
        })
    }

    /// Every part's vertices at key `k` of `clip`, in object space.
    fn sample(&self, scene: &Scene, clip: &Clip, k: usize) -> Result<Vec<Vec3>> {
        let mut out = Vec::with_capacity(
            self.parts
                .last()
                .map_or(0, |p| p.first_vertex + p.vertex_count),
        );
        for (part, m) in self.parts.iter().zip(&self.object_from_sampled) {
            let frame = sample_frame(scene, part.mesh, clip, k)?;
            if *m == Mat4::IDENTITY {
                out.extend(frame);
            } else {
                out.extend(frame.into_iter().map(|p| m.transform_point3(p)));
            }
        }
        Ok(out)
    }

    fn into_scene_motion(
        self,
        scene: &Scene,
        motions: Vec<Motion>,
        times: Vec<Vec<f32>>,
        left_out: Vec<LeftOut>,
    ) -> Result<SceneMotion> {
        // The rest shape is each mesh as its file poses it without
        // animation: for a skinned mesh that is the skinned rest pose (glTF
        // positions are in bind space, which inverse bind matrices may
        // rotate or scale).
        let rest_positions = self.sample(scene, &Clip::default(), 0)?;
        let mut triangles = Vec::new();
        for part in &self.parts {
            let base = part.first_vertex as u32;
            triangles.extend(
                scene.meshes[part.mesh]
                    .triangles
                    .iter()
                    .map(|t| t.map(|i| i + base)),
            );
        }
        let up = match self.parts.as_slice() {
            [only] => object_up(&scene.meshes[only.mesh]),
            _ => Some(Vec3::Z),
        };
        Ok(SceneMotion {
            input: Input {
                mesh: TriMesh::new(rest_positions, triangles)?,
                motions,
                up,
            },
            parts: self.parts,
            left_out,
            world_from_object: self.world_from_object,
            times,
        })
    }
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
/// rigged meshes bound to it (same vertices, in count and order; the file
/// keeps everything else, see `io::gltf_edit`), and one skeletal clip per
/// motion, named after it.
///
/// Errors: more influences per vertex than glTF's `JOINTS_0` holds (4),
/// which `limber rig` checks before the rig runs ([`check_output_config`]).
pub fn rigging(scene: &Scene, found: &SceneMotion, out: &Output) -> Result<Rigging> {
    check_output_config(out.influences)?;
    let w_from_mesh = found.world_from_object;
    let nb = out.bone_names.len();
    let skeleton_index = Rigging::skeleton_index(scene);
    let k = out.influences;
    let nv_total = found.parts.iter().map(|p| p.vertex_count).sum::<usize>();
    if out.weight_indices.len() != nv_total * k || out.weight_values.len() != nv_total * k {
        return Err(Error::numerical(format!(
            "the rig's weights cover {} vertices, the meshes have {nv_total}",
            out.weight_values.len() / k.max(1)
        )));
    }
    let bindings = found
        .parts
        .iter()
        .map(|part| Binding::of_part(part, k, &out.weight_indices, &out.weight_values))
        .collect();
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
        bindings,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::gltf;
    use crate::pipeline::rig_from_motion::MotionSource;

    fn fixture(name: &str) -> Scene {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures")
            .join(name);
        gltf::read_path(&path).unwrap()
    }

    fn example_frames(m: &Motion) -> &[Vec<Vec3>] {
        match &m.source {
            MotionSource::Example { frames } => frames,
            _ => panic!("not an example motion"),
        }
    }

    #[test]
    fn budget_fills_short_clips_first_and_keeps_two_of_each() {
        let b = FrameBudget {
            per_clip: 60,
            total: 120,
        };
        assert_eq!(b.allot(&[81, 24, 11]), vec![60, 24, 11]);
        let many = b.allot(&[81, 24, 81, 18, 41, 21, 24, 11, 11, 39, 24, 21, 45, 41]);
        assert!(many.iter().sum::<usize>() <= 120, "{many:?}");
        assert!(many.iter().all(|&n| n >= 8), "{many:?}");
        let tight = FrameBudget {
            per_clip: 60,
            total: 3,
        };
        assert_eq!(tight.allot(&[5, 5, 1]), vec![2, 2, 1]);
        assert_eq!(FrameBudget::ALL.allot(&[7, 3]), vec![7, 3]);
    }

    /// RobotExpressive is 14 mesh nodes: most are rigid parts under joints,
    /// the head also has morph targets. Every one is part of the body the
    /// clips move, merged in world space, each clip sampled within the
    /// budget; the merged frames are each mesh's own samples.
    #[test]
    fn the_whole_robot_is_one_body() {
        let scene = fixture("RobotExpressive.glb");
        let budget = FrameBudget {
            per_clip: 60,
            total: 120,
        };
        let found = input_from_scene(&scene, budget, None).unwrap();
        assert_eq!(found.parts.len(), scene.meshes.len());
        assert!(found.left_out.is_empty(), "{:?}", found.left_out);
        assert_eq!(found.world_from_object, Mat4::IDENTITY);
        let total: usize = scene.meshes.iter().map(|m| m.positions.len()).sum();
        assert_eq!(found.input.mesh.positions.len(), total);
        assert_eq!(found.input.motions.len(), scene.clips.len());
        let frames: usize = found
            .input
            .motions
            .iter()
            .map(|m| example_frames(m).len())
            .sum();
        assert!(frames <= 120, "{frames}");
        // Part "Head" at the first sampled key of the first clip.
        let head = found.parts.iter().find(|p| p.name == "Head").unwrap();
        let clip = &scene.clips[0];
        let own = sample_frame(&scene, head.mesh, clip, 0).unwrap();
        let merged = &example_frames(&found.input.motions[0])[0];
        for (a, b) in own
            .iter()
            .zip(&merged[head.first_vertex..head.first_vertex + head.vertex_count])
        {
            assert!((*a - *b).length() < 1e-6);
        }
        for part in &found.parts {
            let mesh = &scene.meshes[part.mesh];
            let first = found.input.mesh.triangles[..]
                .iter()
                .find(|t| t[0] as usize >= part.first_vertex)
                .unwrap();
            assert!(
                (first[0] as usize) < part.first_vertex + part.vertex_count,
                "{}",
                mesh.name
            );
        }
        // A named mesh is rigged alone, in the same world space.
        let torso = input_from_scene(&scene, budget, Some("Torso")).unwrap();
        assert_eq!(torso.parts.len(), 1);
        assert_eq!(torso.input.mesh.positions.len(), 1912);
    }

    /// A static mesh is left out, saying why, and the rest is rigged in its
    /// node's space when it is a lone mesh.
    #[test]
    fn a_static_prop_is_left_out_with_the_reason() {
        let scene = fixture("every_kind.gltf");
        let found = input_from_scene(&scene, FrameBudget::ALL, None).unwrap();
        let names: Vec<&str> = found.parts.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["Body"]);
        assert_eq!(found.left_out.len(), 1);
        assert_eq!(found.left_out[0].name, "Prop");
        assert!(
            found.left_out[0].why.contains("static"),
            "{:?}",
            found.left_out
        );
        let rest = rest_from_scene(&scene, None).unwrap();
        assert_eq!(
            rest.parts.len(),
            2,
            "a video rig takes every mesh with faces"
        );
    }

    /// The output binds every part, each with its own rows of the weights.
    #[test]
    fn rigging_binds_each_part_with_its_rows() {
        let scene = fixture("RobotExpressive.glb");
        let found = input_from_scene(
            &scene,
            FrameBudget {
                per_clip: 2,
                total: 28,
            },
            None,
        )
        .unwrap();
        let nv = found.input.mesh.positions.len();
        let k = 2;
        let out = Output {
            bone_names: vec!["root".into(), "tip".into()],
            parents: vec![None, Some(0)],
            armature_from_bone_rest: vec![Mat4::IDENTITY, Mat4::from_translation(Vec3::Z)],
            influences: k,
            weight_indices: (0..nv).flat_map(|v| [0, (v % 2) as u32]).collect(),
            weight_values: vec![0.5; nv * k],
            heads: vec![Vec3::ZERO, Vec3::Z],
            tails: vec![Vec3::Z, Vec3::Z * 2.0],
            rolls: vec![0.0; 2],
            clips: Vec::new(),
            fitted_frames: Vec::new(),
        };
        let rig = rigging(&scene, &found, &out).unwrap();
        assert_eq!(rig.bindings.len(), found.parts.len());
        for (b, part) in rig.bindings.iter().zip(&found.parts) {
            assert_eq!(b.mesh, part.mesh);
            assert_eq!(b.joints.len(), part.vertex_count);
            let v = part.first_vertex + 1;
            assert_eq!(b.joints[1][1] as usize, v % 2);
        }
    }
}
