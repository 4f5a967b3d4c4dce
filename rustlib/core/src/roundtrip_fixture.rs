//! The scene round trip: a test fixture of the read/write path, not a
//! pipeline (DESIGN.md section 1). The suite drives it through the installed
//! extension (`limber_core._roundtrip_fixture` and the tests' round-trip
//! operator) to prove that every kind of data the add-on reads reaches the
//! core intact and every kind it writes comes back exact. It is compiled
//! into the wheel because the tests install the wheel users get; nothing in
//! the add-on or the CLI calls it.
//!
//! It takes a character as read from a Blender scene (a mesh, optionally an
//! armature with skin weights and a per-frame pose, shape keys, or a sampled
//! vertex animation), validates it, converts it to the core's types
//! ([`TriMesh`], [`Skeleton`], sparse top-K renormalised weights) and returns
//! every kind of writeback the add-on knows, each made in Rust from the
//! core's types:
//!
//! - the armature (heads, tails and rolls recomputed from the rest matrices,
//!   expressed in the target mesh object's space),
//! - the skin (top-K influences per vertex, renormalised to sum to one),
//! - actions (pose-bone local rotation quaternions, locations and scales per
//!   frame, recovered from the posed matrices the way Blender composes them),
//! - shape keys (deltas of each key from the key it is relative to, plus a
//!   vertex animation baked to one key per frame with one-hot key values),
//! - a POINT colour attribute with RfM's normal-grey shading (paper 001,
//!   Eq. S1) from area-weighted vertex normals,
//! - a surface point cloud from area-weighted barycentric anchors, coloured
//!   with the same shading at the interpolated normal.
//!
//! [`output_to_scene`] turns the output into an [`io::scene::Scene`] so the
//! core's glTF writer can save the same result.
//!
//! [`io::scene::Scene`]: crate::io::scene::Scene

use std::time::Instant;

use glam::{Mat3, Mat4, Quat, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::scene::{
    Channel, Clip, MeshData, MorphTarget, PointSet, Scene, SkeletonData, SkinBinding, Trs,
};
use crate::job::Job;
use crate::mesh::{SurfaceAnchors, TriMesh};
use crate::render::shade::eq_s1_grey;
use crate::skel::blender::roll_from_matrix;
use crate::skel::Skeleton;

/// Fixed chunk size of the parallel loops: results never depend on how rayon
/// splits work, and progress/cancellation is checked once per chunk.
const CHUNK: usize = 4096;

/// A character as read from the scene. All positions are in the target mesh
/// object's space unless a field says otherwise.
#[derive(Debug, Clone, Default)]
pub struct Input {
    /// Rest vertex positions, object space.
    pub positions: Vec<Vec3>,
    /// Triangles (vertex indices).
    pub triangles: Vec<[u32; 3]>,
    /// The mesh object's `matrix_world`.
    pub world_from_object: Mat4,
    pub armature: Option<ArmatureInput>,
    pub shape_keys: Option<ShapeKeyInput>,
    pub vertex_animation: Option<VertexAnimation>,
}

/// An armature deforming the mesh.
#[derive(Debug, Clone, Default)]
pub struct ArmatureInput {
    /// Bone names, sorted parents first.
    pub bone_names: Vec<String>,
    /// Parent of each bone (`None` for roots), `parents[i] < i`.
    pub parents: Vec<Option<usize>>,
    /// Blender's `bone.matrix_local`: bone rest frame in armature space (the
    /// bone points along its local +Y; translation is the head).
    pub armature_from_bone_rest: Vec<Mat4>,
    /// Head-to-tail length of each bone, armature units (> 0).
    pub bone_lengths: Vec<f32>,
    /// Blender's `bone.use_deform`; only deforming bones receive weights.
    pub deform: Vec<bool>,
    /// `object.matrix_world.inverted() @ armature.matrix_world`.
    pub object_from_armature: Mat4,
    pub skin: Option<SkinInput>,
    /// Posed clips; each becomes one action.
    pub poses: Vec<PoseInput>,
}

/// Dense vertex-group weights (what `scene_read.read_vertex_groups` returns).
#[derive(Debug, Clone, Default)]
pub struct SkinInput {
    /// Vertex-group names; groups named after a deforming bone drive it,
    /// the others are ignored (with a warning).
    pub group_names: Vec<String>,
    /// Row-major `[V, G]` weights.
    pub weights: Vec<f32>,
}

/// One sampled clip of the armature.
#[derive(Debug, Clone, Default)]
pub struct PoseInput {
    pub name: String,
    pub fps: f32,
    pub frame_start: i32,
    /// Blender's `pose_bone.matrix` per frame, frame-major `[F, B]`.
    pub armature_from_bone_posed: Vec<Mat4>,
}

/// Shape keys of the mesh (what `scene_read.read_shape_keys` returns).
#[derive(Debug, Clone, Default)]
pub struct ShapeKeyInput {
    /// Names of all keys, the basis included.
    pub names: Vec<String>,
    /// Key positions, key-major `[S, V]`, object space.
    pub positions: Vec<Vec3>,
    /// Index of the key each key is relative to; the basis is relative to
    /// itself and is not written back as a key.
    pub relative_to: Vec<usize>,
    /// Optional per-frame key values, frame-major `[F, S]`.
    pub animation: Option<KeyAnimation>,
}

/// Per-frame shape-key values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KeyAnimation {
    pub name: String,
    pub fps: f32,
    pub frame_start: i32,
    /// Frame-major values, `[F, S]` over the input keys.
    pub values: Vec<f32>,
}

/// A mesh animation sampled per frame (any deformer), baked to shape keys.
#[derive(Debug, Clone, Default)]
pub struct VertexAnimation {
    pub name: String,
    pub fps: f32,
    pub frame_start: i32,
    /// Frame-major positions `[F, V]`, object space.
    pub positions: Vec<Vec3>,
}

/// Settings of the round trip (JSON via serde; every field has a default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Influences kept per vertex. Default 4: glTF's `JOINTS_0`/`WEIGHTS_0`
    /// hold four, and four is what real-time skinning expects.
    pub max_influences: usize,
    /// Points in the surface point cloud (0: none).
    pub surface_points: usize,
    /// Seed of the surface sampler (ChaCha8).
    pub seed: u64,
    /// Refuse to bake more frames than this into shape keys: one key per
    /// frame grows the file by `V * 12` bytes a frame.
    pub max_baked_frames: usize,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            max_influences: 4,
            surface_points: 2048,
            seed: 0,
            max_baked_frames: 500,
        }
    }
}

/// The armature to write, in the target object's space.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ArmatureOutput {
    pub name: String,
    pub bone_names: Vec<String>,
    /// Parent index, -1 for roots.
    pub parents: Vec<i32>,
    pub heads: Vec<[f32; 3]>,
    pub tails: Vec<[f32; 3]>,
    /// Blender bone roll (radians), from [`roll_from_matrix`].
    pub rolls: Vec<f32>,
    pub deform: Vec<bool>,
    /// Rest frames in the object's space (unit axes), kept for glTF export.
    pub object_from_bone_rest: Vec<Mat4>,
}

/// Top-K skin: `indices[v][k]` are bone indices, `weights[v][k]` sum to one
/// for a weighted vertex (all zero for an unweighted one). Unused slots hold
/// bone 0 with weight 0.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SkinOutput {
    pub influences: usize,
    pub indices: Vec<u32>,
    pub weights: Vec<f32>,
}

/// One action: pose-bone local channels per frame, frame-major `[F, B]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActionOutput {
    pub name: String,
    pub fps: f32,
    pub frame_start: i32,
    pub frames: usize,
    /// (w, x, y, z), Blender's `rotation_quaternion` order.
    pub rotation_quaternion: Vec<[f32; 4]>,
    pub location: Vec<[f32; 3]>,
    pub scale: Vec<[f32; 3]>,
    /// The posed frames in object space, `[F, B]`, kept for glTF export.
    pub object_from_bone_posed: Vec<Mat4>,
}

/// Relative shape keys: `deltas` key-major `[S, V]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ShapeKeyOutput {
    pub names: Vec<String>,
    pub deltas: Vec<[f32; 3]>,
    pub animation: Option<KeyAnimation>,
}

/// Everything the round trip writes back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Output {
    /// The validated rest mesh.
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub world_from_object: Mat4,
    /// Area-weighted unit vertex normals.
    pub vertex_normals: Vec<[f32; 3]>,
    /// POINT-domain linear RGBA, normal-grey shading (Eq. S1).
    pub normal_grey: Vec<[f32; 4]>,
    pub armature: Option<ArmatureOutput>,
    pub skin: Option<SkinOutput>,
    pub actions: Vec<ActionOutput>,
    pub shape_keys: Option<ShapeKeyOutput>,
    /// Surface samples, object space, and their Eq. S1 colours.
    pub surface_points: Vec<[f32; 3]>,
    pub surface_colors: Vec<[f32; 4]>,
}

/// Time spent in one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageTiming {
    pub stage: String,
    pub ms: f64,
}

/// Counts and timings of one run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub vertices: usize,
    pub triangles: usize,
    pub bones: usize,
    pub weighted_vertices: usize,
    pub unweighted_vertices: usize,
    pub actions: usize,
    pub action_frames: usize,
    pub shape_keys: usize,
    pub baked_frames: usize,
    pub surface_points: usize,
    pub timings: Vec<StageTiming>,
}

struct Timer {
    start: Instant,
    timings: Vec<StageTiming>,
}

impl Timer {
    fn new() -> Self {
        Self {
            start: Instant::now(),
            timings: Vec::new(),
        }
    }
    fn lap(&mut self, stage: &str) {
        let now = Instant::now();
        self.timings.push(StageTiming {
            stage: stage.to_string(),
            ms: (now - self.start).as_secs_f64() * 1e3,
        });
        self.start = now;
    }
}

/// Runs the round trip.
///
/// Contract: every input check runs first and fails with [`Error::Input`]
/// naming the array and element at fault; then each stage sets the job's
/// stage and fraction and honours cancellation ([`Error::Cancelled`]). The
/// output is a pure function of `(input, config)`: bit-identical on any
/// number of threads.
pub fn run(input: &Input, config: &Config, job: &Job) -> Result<(Output, Report)> {
    let mut timer = Timer::new();
    job.stage("validate");
    validate_config(config)?;
    let mesh = TriMesh::new(input.positions.clone(), input.triangles.clone())?;
    if !input.world_from_object.is_finite() {
        return Err(Error::input("world_from_object has a non-finite entry"));
    }
    let skeleton = match &input.armature {
        Some(a) => Some(validate_armature(a, mesh.vertex_count())?),
        None => None,
    };
    if let Some(keys) = &input.shape_keys {
        validate_shape_keys(keys, mesh.vertex_count())?;
    }
    if let Some(anim) = &input.vertex_animation {
        validate_vertex_animation(anim, mesh.vertex_count(), config)?;
    }
    timer.lap("validate");
    job.checkpoint()?;

    job.stage("normals");
    let normals = unit_vertex_normals(&mesh);
    job.checkpoint()?;
    let normal_grey: Vec<[f32; 4]> = normals.iter().map(|&n| normal_grey(n)).collect();
    timer.lap("normals");

    let mut report = Report {
        vertices: mesh.vertex_count(),
        triangles: mesh.triangle_count(),
        ..Report::default()
    };

    let (mut armature_out, mut skin_out, mut actions) = (None, None, Vec::new());
    if let (Some(arm), Some(skel)) = (&input.armature, &skeleton) {
        job.stage("armature");
        let out = armature_output(arm, skel)?;
        report.bones = skel.len();
        timer.lap("armature");
        job.checkpoint()?;
        if let Some(skin) = &arm.skin {
            job.stage("skin");
            let s = top_k_skin(skin, arm, mesh.vertex_count(), config.max_influences, job)?;
            let per = s.influences.max(1);
            report.weighted_vertices = s
                .weights
                .chunks(per)
                .filter(|w| w.iter().any(|&x| x > 0.0))
                .count();
            report.unweighted_vertices = mesh.vertex_count() - report.weighted_vertices;
            if report.unweighted_vertices > 0 {
                job.warn(format!(
                    "{} of {} vertices have no weight on any deforming bone; they will not move \
                     with the armature",
                    report.unweighted_vertices,
                    mesh.vertex_count()
                ));
            }
            skin_out = Some(s);
            timer.lap("skin");
        }
        job.stage("actions");
        for (i, pose) in arm.poses.iter().enumerate() {
            let a = action_output(pose, arm, skel, &out.object_from_bone_rest)?;
            report.action_frames += a.frames;
            actions.push(a);
            job.step(i + 1, arm.poses.len())?;
        }
        report.actions = actions.len();
        timer.lap("actions");
        armature_out = Some(out);
    }

    job.stage("shape keys");
    let shape_keys = shape_key_output(input, &mesh, job)?;
    if let Some(k) = &shape_keys {
        report.shape_keys = k.names.len();
    }
    report.baked_frames = input
        .vertex_animation
        .as_ref()
        .map_or(0, |a| a.positions.len() / mesh.vertex_count());
    timer.lap("shape keys");

    job.stage("surface points");
    let (surface_points, surface_colors) =
        surface_samples(&mesh, &normals, config.surface_points, config.seed, job)?;
    report.surface_points = surface_points.len();
    timer.lap("surface points");

    report.timings = timer.timings;
    // A cancel that arrived during the last stage still wins: the caller
    // asked for no result.
    job.checkpoint()?;
    job.set_fraction(1.0);
    let output = Output {
        positions: mesh.positions.iter().map(|p| p.to_array()).collect(),
        triangles: mesh.triangles,
        world_from_object: input.world_from_object,
        vertex_normals: normals.iter().map(|n| n.to_array()).collect(),
        normal_grey,
        armature: armature_out,
        skin: skin_out,
        actions,
        shape_keys,
        surface_points,
        surface_colors,
    };
    Ok((output, report))
}

fn validate_config(config: &Config) -> Result<()> {
    if config.max_influences == 0 || config.max_influences > 16 {
        return Err(Error::input(format!(
            "config max_influences is {}; use 1 to 16 (4 is what glTF and real-time skinning use)",
            config.max_influences
        )));
    }
    Ok(())
}

fn validate_armature(a: &ArmatureInput, vertex_count: usize) -> Result<Skeleton> {
    let b = a.bone_names.len();
    if a.bone_lengths.len() != b || a.deform.len() != b {
        return Err(Error::input(format!(
            "armature arrays disagree: {b} bone names, {} bone lengths, {} deform flags",
            a.bone_lengths.len(),
            a.deform.len()
        )));
    }
    let skel = Skeleton::new(
        a.bone_names.clone(),
        a.parents.clone(),
        a.armature_from_bone_rest.clone(),
    )?;
    if let Some(i) = a
        .bone_lengths
        .iter()
        .position(|l| !(l.is_finite() && *l > 0.0))
    {
        return Err(Error::input(format!(
            "bone {i} ({:?}) has length {}; every bone needs a finite positive length",
            a.bone_names[i], a.bone_lengths[i]
        )));
    }
    if !a.object_from_armature.is_finite() {
        return Err(Error::input("object_from_armature has a non-finite entry"));
    }
    armature_rotation(a.object_from_armature)?;
    for (i, m) in a.armature_from_bone_rest.iter().enumerate() {
        let y = m.y_axis.truncate();
        if y.length_squared() < 1e-12 {
            return Err(Error::input(format!(
                "bone {i} ({:?}) has a degenerate rest matrix (zero Y axis)",
                a.bone_names[i]
            )));
        }
    }
    if let Some(skin) = &a.skin {
        let g = skin.group_names.len();
        if skin.weights.len() != vertex_count * g {
            return Err(Error::input(format!(
                "skin weights hold {} values, expected vertices x groups = {vertex_count} x {g}",
                skin.weights.len()
            )));
        }
        if let Some(i) = skin.weights.iter().position(|w| !w.is_finite() || *w < 0.0) {
            return Err(Error::input(format!(
                "skin weight of vertex {} in group {:?} is {}; weights must be finite and >= 0",
                i / g.max(1),
                skin.group_names[i % g.max(1)],
                skin.weights[i]
            )));
        }
    }
    for pose in &a.poses {
        if pose.armature_from_bone_posed.is_empty() || pose.armature_from_bone_posed.len() % b != 0
        {
            return Err(Error::input(format!(
                "pose {:?} holds {} matrices, which is not a positive multiple of {b} bones",
                pose.name,
                pose.armature_from_bone_posed.len()
            )));
        }
        if !(pose.fps.is_finite() && pose.fps > 0.0) {
            return Err(Error::input(format!(
                "pose {:?} has fps {}; use > 0",
                pose.name, pose.fps
            )));
        }
        if let Some(i) = pose
            .armature_from_bone_posed
            .iter()
            .position(|m| !m.is_finite())
        {
            return Err(Error::input(format!(
                "pose {:?}: frame {} bone {} has a non-finite matrix",
                pose.name,
                i / b,
                i % b
            )));
        }
    }
    Ok(skel)
}

fn validate_shape_keys(k: &ShapeKeyInput, vertex_count: usize) -> Result<()> {
    let s = k.names.len();
    if s == 0 {
        return Err(Error::input(
            "shape keys given with no keys; pass none instead",
        ));
    }
    if k.positions.len() != s * vertex_count || k.relative_to.len() != s {
        return Err(Error::input(format!(
            "shape-key arrays disagree: {s} names, {} positions (expected {s} x {vertex_count}), \
             {} relative_to",
            k.positions.len(),
            k.relative_to.len()
        )));
    }
    if let Some(i) = k.relative_to.iter().position(|&r| r >= s) {
        return Err(Error::input(format!(
            "shape key {i} ({:?}) is relative to key {}, but there are only {s} keys",
            k.names[i], k.relative_to[i]
        )));
    }
    if let Some(i) = k.positions.iter().position(|p| !p.is_finite()) {
        return Err(Error::input(format!(
            "shape key {:?} vertex {} has a non-finite coordinate",
            k.names[i / vertex_count],
            i % vertex_count
        )));
    }
    if let Some(anim) = &k.animation {
        if anim.values.is_empty() || anim.values.len() % s != 0 {
            return Err(Error::input(format!(
                "shape-key animation holds {} values, not a positive multiple of {s} keys",
                anim.values.len()
            )));
        }
        if !(anim.fps.is_finite() && anim.fps > 0.0) {
            return Err(Error::input("shape-key animation fps must be > 0"));
        }
        if anim.values.iter().any(|v| !v.is_finite()) {
            return Err(Error::input("shape-key animation has a non-finite value"));
        }
    }
    Ok(())
}

fn validate_vertex_animation(a: &VertexAnimation, vertex_count: usize, c: &Config) -> Result<()> {
    if a.positions.is_empty() || a.positions.len() % vertex_count != 0 {
        return Err(Error::input(format!(
            "vertex animation holds {} positions, not a positive multiple of {vertex_count} \
             vertices; the deformer must keep the vertex count constant",
            a.positions.len()
        )));
    }
    let frames = a.positions.len() / vertex_count;
    if frames > c.max_baked_frames {
        return Err(Error::input(format!(
            "vertex animation has {frames} frames, more than config max_baked_frames = {}; \
             sample a shorter range or raise the limit",
            c.max_baked_frames
        )));
    }
    if !(a.fps.is_finite() && a.fps > 0.0) {
        return Err(Error::input("vertex animation fps must be > 0"));
    }
    if let Some(i) = a.positions.iter().position(|p| !p.is_finite()) {
        return Err(Error::input(format!(
            "vertex animation frame {} vertex {} has a non-finite coordinate",
            i / vertex_count,
            i % vertex_count
        )));
    }
    Ok(())
}

/// Area-weighted unit vertex normals ([`mesh::vertex_normals`]: each vertex
/// sums its triangles' doubled vector areas in f64, serially in triangle
/// order, so the result is thread-independent). A vertex with no
/// non-degenerate triangle gets +Z, so its Eq. S1 colour stays defined.
///
/// [`mesh::vertex_normals`]: crate::mesh::vertex_normals
pub fn unit_vertex_normals(mesh: &TriMesh) -> Vec<Vec3> {
    crate::mesh::vertex_normals(mesh)
        .into_iter()
        .map(|n| if n.length_squared() > 0.0 { n } else { Vec3::Z })
        .collect()
}

/// RfM's normal-derived grey (paper 001, Eq. S1, [`eq_s1_grey`]) as an
/// opaque colour.
pub fn normal_grey(n: Vec3) -> [f32; 4] {
    let c = eq_s1_grey(n.to_array());
    [c, c, c, 1.0]
}

/// Orthonormalises a frame keeping its Y axis (the bone direction) exact.
fn orthonormal_frame(m: Mat3) -> Mat3 {
    let y = m.y_axis.normalize_or(Vec3::Y);
    let z0 = m.z_axis - y * m.z_axis.dot(y);
    let z = if z0.length_squared() > 1e-12 {
        z0.normalize()
    } else {
        y.any_orthonormal_vector()
    };
    let x = y.cross(z);
    Mat3::from_cols(x, y, z)
}

/// The rotation `Q` of `object_from_armature = T * s Q` (uniform scale `s`),
/// or an input error when the transform shears or scales unevenly: bones
/// cannot be re-expressed rigidly in the mesh object's space then.
fn armature_rotation(object_from_armature: Mat4) -> Result<Mat3> {
    let lin = Mat3::from_mat4(object_from_armature);
    let det = lin.determinant();
    let s = det.abs().cbrt();
    if !(det > 0.0 && s.is_finite() && s > 1e-8) {
        return Err(Error::input(format!(
            "object_from_armature has determinant {det}; the armature's transform relative to \
             the mesh must be a rotation with positive uniform scale (apply scale to both)"
        )));
    }
    let q = lin * (1.0 / s);
    let err = (q.transpose() * q - Mat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0f32, |m, x| m.max(x.abs()));
    if err > 1e-3 {
        return Err(Error::input(
            "object_from_armature shears or scales unevenly; apply rotation and scale (Ctrl+A) \
             to the armature and the mesh so bones can be rebuilt rigidly",
        ));
    }
    Ok(orthonormal_frame(q))
}

/// Object-space frame of a bone: rotation `Q * R` (Q from
/// [`armature_rotation`]), head at `object_from_armature * head`.
fn object_frame(m: Mat4, q: Mat3, armature_from_bone: Mat4) -> Mat4 {
    let lin = q * Mat3::from_mat4(armature_from_bone);
    Mat4::from_cols(
        lin.x_axis.extend(0.0),
        lin.y_axis.extend(0.0),
        lin.z_axis.extend(0.0),
        m.transform_point3(armature_from_bone.w_axis.truncate())
            .extend(1.0),
    )
}

fn armature_output(a: &ArmatureInput, skel: &Skeleton) -> Result<ArmatureOutput> {
    let m = a.object_from_armature;
    let q = armature_rotation(m)?;
    let mut out = ArmatureOutput {
        name: "Armature".to_string(),
        ..Default::default()
    };
    for (i, rest) in skel.armature_from_bone_rest.iter().enumerate() {
        let head_a = rest.w_axis.truncate();
        let tail_a = head_a + rest.y_axis.truncate().normalize() * a.bone_lengths[i];
        let head = m.transform_point3(head_a);
        let tail = m.transform_point3(tail_a);
        if (tail - head).length_squared() < 1e-16 {
            return Err(Error::input(format!(
                "bone {i} ({:?}) collapses to a point in the mesh object's space (the armature's \
                 transform has a zero scale)",
                skel.names[i]
            )));
        }
        let frame = orthonormal_frame(q * Mat3::from_mat4(*rest));
        out.heads.push(head.to_array());
        out.tails.push(tail.to_array());
        out.rolls.push(roll_from_matrix(frame));
        out.object_from_bone_rest.push(Mat4::from_cols(
            frame.x_axis.extend(0.0),
            frame.y_axis.extend(0.0),
            frame.z_axis.extend(0.0),
            head.extend(1.0),
        ));
    }
    out.bone_names = skel.names.clone();
    out.parents = skel
        .parents
        .iter()
        .map(|p| p.map_or(-1, |p| p as i32))
        .collect();
    out.deform = a.deform.clone();
    Ok(out)
}

/// Sparse top-K weights: for each vertex keep the `k` largest weights on
/// deforming bones (ties broken by lower bone index) and renormalise them to
/// sum to one. Groups that name no deforming bone are ignored with a warning.
fn top_k_skin(
    skin: &SkinInput,
    a: &ArmatureInput,
    vertex_count: usize,
    max_influences: usize,
    job: &Job,
) -> Result<SkinOutput> {
    let g = skin.group_names.len();
    // group -> bone, only for deforming bones.
    let group_bone: Vec<Option<u32>> = skin
        .group_names
        .iter()
        .map(|name| {
            a.bone_names
                .iter()
                .position(|b| b == name)
                .filter(|&b| a.deform[b])
                .map(|b| b as u32)
        })
        .collect();
    let ignored: Vec<&str> = skin
        .group_names
        .iter()
        .zip(&group_bone)
        .filter(|(_, b)| b.is_none())
        .map(|(n, _)| n.as_str())
        .collect();
    if !ignored.is_empty() {
        job.warn(format!(
            "{} vertex group(s) name no deforming bone and were ignored: {}",
            ignored.len(),
            ignored.join(", ")
        ));
    }
    let k = max_influences.min(a.bone_names.len()).max(1);
    let mut indices = vec![0u32; vertex_count * k];
    let mut weights = vec![0f32; vertex_count * k];
    let total_chunks = vertex_count.div_ceil(CHUNK);
    for (c, (idx_chunk, w_chunk)) in indices
        .chunks_mut(CHUNK * k)
        .zip(weights.chunks_mut(CHUNK * k))
        .enumerate()
    {
        idx_chunk
            .par_chunks_mut(k)
            .zip(w_chunk.par_chunks_mut(k))
            .enumerate()
            .for_each(|(j, (idx, w))| {
                let v = c * CHUNK + j;
                let row = &skin.weights[v * g..(v + 1) * g];
                // Sum duplicates (two groups for one bone cannot happen by
                // name, but keep the merge explicit and cheap).
                let mut best: Vec<(u32, f32)> = Vec::with_capacity(k + 1);
                for (gi, &wv) in row.iter().enumerate() {
                    let Some(bone) = group_bone[gi] else { continue };
                    if wv <= 0.0 {
                        continue;
                    }
                    best.push((bone, wv));
                    best.sort_by(|x, y| y.1.total_cmp(&x.1).then(x.0.cmp(&y.0)));
                    best.truncate(k);
                }
                let total: f64 = best.iter().map(|x| x.1 as f64).sum();
                if total > 0.0 {
                    for (s, (bone, wv)) in best.iter().enumerate() {
                        idx[s] = *bone;
                        w[s] = (*wv as f64 / total) as f32;
                    }
                }
            });
        job.step(c + 1, total_chunks)?;
    }
    Ok(SkinOutput {
        influences: k,
        indices,
        weights,
    })
}

/// Pose-bone local channels from posed frames, for the rebuilt armature
/// whose bones live in the mesh object's space with unit axes. Blender
/// composes `pose.matrix = parent.pose.matrix @ (parent.rest^-1 @ rest) @
/// basis` (root: `rest @ basis`), so `basis = (parent.rest^-1 @ rest)^-1 @
/// parent.pose^-1 @ pose`, decomposed into location, rotation and scale;
/// rest and pose frames are first taken to object space by
/// [`object_frame`], so a uniformly scaled armature still deforms the mesh
/// exactly as before.
fn action_output(
    pose: &PoseInput,
    a: &ArmatureInput,
    skel: &Skeleton,
    object_from_bone_rest: &[Mat4],
) -> Result<ActionOutput> {
    let b = skel.len();
    let frames = pose.armature_from_bone_posed.len() / b;
    let mut out = ActionOutput {
        name: pose.name.clone(),
        fps: pose.fps,
        frame_start: pose.frame_start,
        frames,
        ..Default::default()
    };
    let q = armature_rotation(a.object_from_armature)?;
    let rest = object_from_bone_rest;
    let rest_rel: Vec<Mat4> = (0..b)
        .map(|i| match skel.parents[i] {
            Some(p) => rest[p].inverse() * rest[i],
            None => rest[i],
        })
        .collect();
    let rest_rel_inv: Vec<Mat4> = rest_rel.iter().map(|m| m.inverse()).collect();
    let posed_all: Vec<Mat4> = pose
        .armature_from_bone_posed
        .iter()
        .map(|x| object_frame(a.object_from_armature, q, *x))
        .collect();
    for f in 0..frames {
        let posed = &posed_all[f * b..(f + 1) * b];
        for i in 0..b {
            let parent_inv = skel.parents[i].map_or(Mat4::IDENTITY, |p| posed[p].inverse());
            let basis = rest_rel_inv[i] * parent_inv * posed[i];
            let (scale, rotation, location) = basis.to_scale_rotation_translation();
            if !(scale.is_finite() && rotation.is_finite() && location.is_finite()) {
                return Err(Error::numerical(format!(
                    "pose {:?}: frame {f} bone {:?} does not decompose into location, rotation \
                     and scale (singular matrix)",
                    pose.name, skel.names[i]
                )));
            }
            // Keep quaternions on one hemisphere frame to frame so Blender's
            // per-component interpolation does not swing the long way.
            let mut q = rotation.normalize();
            if f > 0 {
                let prev = out.rotation_quaternion[(f - 1) * b + i];
                let prev = Quat::from_xyzw(prev[1], prev[2], prev[3], prev[0]);
                if prev.dot(q) < 0.0 {
                    q = -q;
                }
            }
            out.rotation_quaternion.push([q.w, q.x, q.y, q.z]);
            out.location.push(location.to_array());
            out.scale.push(scale.to_array());
            out.object_from_bone_posed.push(posed[i]);
        }
    }
    Ok(out)
}

fn shape_key_output(input: &Input, mesh: &TriMesh, job: &Job) -> Result<Option<ShapeKeyOutput>> {
    let v = mesh.vertex_count();
    let mut out = ShapeKeyOutput::default();
    let mut anim_values: Option<(KeyAnimation, usize)> = None;
    let mut kept: Vec<usize> = Vec::new();
    if let Some(k) = &input.shape_keys {
        for (s, name) in k.names.iter().enumerate() {
            let r = k.relative_to[s];
            if r == s {
                continue; // the basis (or a key relative to itself): no delta
            }
            kept.push(s);
            out.names.push(name.clone());
            let (key, base) = (
                &k.positions[s * v..(s + 1) * v],
                &k.positions[r * v..(r + 1) * v],
            );
            out.deltas
                .extend(key.iter().zip(base).map(|(p, q)| (*p - *q).to_array()));
            job.step(s + 1, k.names.len())?;
        }
        if let Some(anim) = &k.animation {
            let frames = anim.values.len() / k.names.len();
            let mut values = Vec::with_capacity(frames * kept.len());
            for f in 0..frames {
                values.extend(kept.iter().map(|&s| anim.values[f * k.names.len() + s]));
            }
            anim_values = Some((
                KeyAnimation {
                    values,
                    ..anim.clone()
                },
                frames,
            ));
        }
    }
    if let Some(va) = &input.vertex_animation {
        let frames = va.positions.len() / v;
        let before = out.names.len();
        for f in 0..frames {
            out.names.push(format!(
                "{}_{:04}",
                va.name,
                va.frame_start as i64 + f as i64
            ));
            let frame = &va.positions[f * v..(f + 1) * v];
            out.deltas.extend(
                frame
                    .iter()
                    .zip(&mesh.positions)
                    .map(|(p, q)| (*p - *q).to_array()),
            );
            job.step(f + 1, frames)?;
        }
        // One-hot values: key f is fully on at frame f, every other baked key off.
        let s_total = out.names.len();
        let old = anim_values.take();
        let (old_frames, old_vals) = match &old {
            Some((a, n)) => (*n, a.values.as_slice()),
            None => (0, &[][..]),
        };
        let all_frames = frames.max(old_frames);
        let mut values = vec![0f32; all_frames * s_total];
        for f in 0..all_frames {
            if f < old_frames {
                values[f * s_total..f * s_total + before]
                    .copy_from_slice(&old_vals[f * before..(f + 1) * before]);
            }
            if f < frames {
                values[f * s_total + before + f] = 1.0;
            }
        }
        let name = old
            .as_ref()
            .map_or_else(|| va.name.clone(), |(a, _)| a.name.clone());
        anim_values = Some((
            KeyAnimation {
                name,
                fps: va.fps,
                frame_start: va.frame_start,
                values,
            },
            all_frames,
        ));
    }
    if out.names.is_empty() {
        return Ok(None);
    }
    out.animation = anim_values.map(|(a, _)| a);
    Ok(Some(out))
}

/// Area-weighted barycentric surface samples ([`SurfaceAnchors::sample`]:
/// triangle `t` with probability `area_t / total`, uniform inside it, SFG
/// Eq. 10; positions by SFG Eq. 11), each coloured by Eq. S1 at its
/// interpolated, renormalised vertex normal. Depends on the seed only.
pub fn surface_samples(
    mesh: &TriMesh,
    normals: &[Vec3],
    count: usize,
    seed: u64,
    job: &Job,
) -> Result<(Vec<[f32; 3]>, Vec<[f32; 4]>)> {
    if count == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    let anchors = SurfaceAnchors::sample(mesh, count, seed)?;
    job.checkpoint()?;
    let points: Vec<[f32; 3]> = anchors
        .positions(&mesh.positions)
        .into_iter()
        .map(|p| p.to_array())
        .collect();
    let colors = anchors
        .vertices
        .iter()
        .zip(&anchors.barycentric)
        .map(|(tri, b)| {
            let n = (normals[tri[0] as usize] * b[0]
                + normals[tri[1] as usize] * b[1]
                + normals[tri[2] as usize] * b[2])
                .normalize_or(Vec3::Z);
            normal_grey(n)
        })
        .collect();
    Ok((points, colors))
}

/// Builds the [`Input`] of the round trip from a glTF scene's first mesh
/// (and the skeleton, skin, clips and morph targets bound to it), for the
/// CLI. Each clip becomes one posed clip sampled at its key times.
pub fn input_from_scene(scene: &Scene, fps: f32) -> Result<Input> {
    let mesh = scene
        .meshes
        .first()
        .ok_or_else(|| Error::input("the glTF scene has no mesh; the round trip needs one"))?;
    let mut input = Input {
        positions: mesh.positions.clone(),
        triangles: mesh.triangles.clone(),
        world_from_object: mesh.world_from_mesh,
        ..Default::default()
    };
    if !mesh.morph_targets.is_empty() {
        let v = mesh.positions.len();
        let mut names = vec!["Basis".to_string()];
        let mut positions = mesh.positions.clone();
        for t in &mesh.morph_targets {
            if t.position_deltas.len() != v {
                return Err(Error::input(format!(
                    "morph target {:?} has {} deltas for {v} vertices",
                    t.name,
                    t.position_deltas.len()
                )));
            }
            names.push(t.name.clone());
            positions.extend(
                mesh.positions
                    .iter()
                    .zip(&t.position_deltas)
                    .map(|(p, d)| *p + *d),
            );
        }
        let relative_to = vec![0; names.len()];
        input.shape_keys = Some(ShapeKeyInput {
            names,
            positions,
            relative_to,
            animation: None,
        });
    }
    if let Some(skin) = &mesh.skin {
        let sk = scene.skeletons.get(skin.skeleton).ok_or_else(|| {
            Error::input(format!(
                "mesh skin refers to missing skeleton {}",
                skin.skeleton
            ))
        })?;
        let b = sk.joint_names.len();
        if sk.parents.len() != b || sk.rest_local.len() != b {
            return Err(Error::input(format!(
                "skeleton {:?} has mismatched arrays",
                sk.name
            )));
        }
        // Rest frames in the mesh's space, from the rest-local transforms.
        let mesh_from_world = mesh.world_from_mesh.inverse();
        let mut world_from_joint = vec![Mat4::IDENTITY; b];
        for j in 0..b {
            let local = sk.rest_local[j].matrix();
            world_from_joint[j] = match sk.parents[j] {
                Some(p) if p < j => world_from_joint[p] * local,
                Some(p) => {
                    return Err(Error::input(format!(
                        "joint {j} has parent {p}; joints must be sorted parents first"
                    )))
                }
                None => local,
            };
        }
        let rest: Vec<Mat4> = world_from_joint
            .iter()
            .map(|m| mesh_from_world * *m)
            .collect();
        let lengths: Vec<f32> = (0..b)
            .map(|j| {
                let child = (0..b).find(|&c| sk.parents[c] == Some(j));
                let d = child.map_or(0.0, |c| {
                    (rest[c].w_axis.truncate() - rest[j].w_axis.truncate()).length()
                });
                if d > 1e-6 {
                    d
                } else {
                    0.1
                }
            })
            .collect();
        let mut weights = vec![0f32; mesh.positions.len() * b];
        if skin.joints.len() != mesh.positions.len() || skin.weights.len() != mesh.positions.len() {
            return Err(Error::input(
                "skin joints/weights do not match the vertex count",
            ));
        }
        for (v, (js, ws)) in skin.joints.iter().zip(&skin.weights).enumerate() {
            for (j, w) in js.iter().zip(ws) {
                let j = *j as usize;
                if j >= b {
                    return Err(Error::input(format!(
                        "vertex {v} refers to joint {j}, but the skeleton has {b}"
                    )));
                }
                weights[v * b + j] += *w;
            }
        }
        let mut poses = Vec::new();
        for clip in &scene.clips {
            let frames = clip.times.len();
            if frames == 0 {
                continue;
            }
            let mut local: Vec<Trs> = Vec::with_capacity(frames * b);
            for _ in 0..frames {
                local.extend_from_slice(&sk.rest_local);
            }
            for ch in &clip.channels {
                match ch {
                    Channel::Translation {
                        skeleton,
                        joint,
                        values,
                    } if *skeleton == skin.skeleton && *joint < b => {
                        for (f, v) in values.iter().take(frames).enumerate() {
                            local[f * b + joint].translation = *v;
                        }
                    }
                    Channel::Rotation {
                        skeleton,
                        joint,
                        values,
                    } if *skeleton == skin.skeleton && *joint < b => {
                        for (f, v) in values.iter().take(frames).enumerate() {
                            local[f * b + joint].rotation = *v;
                        }
                    }
                    Channel::Scale {
                        skeleton,
                        joint,
                        values,
                    } if *skeleton == skin.skeleton && *joint < b => {
                        for (f, v) in values.iter().take(frames).enumerate() {
                            local[f * b + joint].scale = *v;
                        }
                    }
                    _ => {}
                }
            }
            let mut posed = Vec::with_capacity(frames * b);
            for f in 0..frames {
                let mut world = vec![Mat4::IDENTITY; b];
                for j in 0..b {
                    let m = local[f * b + j].matrix();
                    world[j] = sk.parents[j].map_or(m, |p| world[p] * m);
                    posed.push(mesh_from_world * world[j]);
                }
            }
            poses.push(PoseInput {
                name: clip.name.clone(),
                fps,
                frame_start: (clip.times[0] * fps).round() as i32,
                armature_from_bone_posed: posed,
            });
        }
        input.armature = Some(ArmatureInput {
            bone_names: sk.joint_names.clone(),
            parents: sk.parents.clone(),
            armature_from_bone_rest: rest.iter().map(|m| with_unit_axes(*m)).collect(),
            bone_lengths: lengths,
            deform: vec![true; b],
            object_from_armature: Mat4::IDENTITY,
            skin: Some(SkinInput {
                group_names: sk.joint_names.clone(),
                weights,
            }),
            poses,
        });
    }
    Ok(input)
}

fn with_unit_axes(m: Mat4) -> Mat4 {
    let f = orthonormal_frame(Mat3::from_mat4(m));
    Mat4::from_cols(
        f.x_axis.extend(0.0),
        f.y_axis.extend(0.0),
        f.z_axis.extend(0.0),
        m.w_axis,
    )
}

/// The output as a glTF scene: one mesh (normal-grey `COLOR_0`, morph
/// targets from the shape keys, the skin), its skeleton (rest frames from
/// the armature), one clip per action and per shape-key animation, and the
/// surface point cloud as a point set of that mesh.
pub fn output_to_scene(out: &Output, mesh_name: &str) -> Scene {
    let world = out.world_from_object;
    let mut mesh = MeshData {
        name: mesh_name.to_string(),
        positions: out.positions.iter().map(|p| Vec3::from_array(*p)).collect(),
        triangles: out.triangles.clone(),
        normals: Some(
            out.vertex_normals
                .iter()
                .map(|p| Vec3::from_array(*p))
                .collect(),
        ),
        uvs: None,
        colors: Some(out.normal_grey.clone()),
        world_from_mesh: world,
        ..Default::default()
    };
    let v = out.positions.len();
    if let Some(k) = &out.shape_keys {
        for (s, name) in k.names.iter().enumerate() {
            mesh.morph_targets.push(MorphTarget {
                name: name.clone(),
                position_deltas: k.deltas[s * v..(s + 1) * v]
                    .iter()
                    .map(|d| Vec3::from_array(*d))
                    .collect(),
            });
        }
        mesh.morph_weights = vec![0.0; k.names.len()];
    }
    let mut scene = Scene::default();
    if let Some(arm) = &out.armature {
        let b = arm.bone_names.len();
        let world_from_bone: Vec<Mat4> = arm
            .object_from_bone_rest
            .iter()
            .map(|m| world * *m)
            .collect();
        let parent = |i: usize| usize::try_from(arm.parents[i]).ok();
        let rest_local: Vec<Trs> = (0..b)
            .map(|i| {
                let local = match parent(i) {
                    Some(p) => world_from_bone[p].inverse() * world_from_bone[i],
                    None => world_from_bone[i],
                };
                trs(local)
            })
            .collect();
        scene.skeletons.push(SkeletonData {
            name: arm.name.clone(),
            joint_names: arm.bone_names.clone(),
            parents: (0..b).map(parent).collect(),
            rest_local,
            bind_from_world: world_from_bone.iter().map(|m| m.inverse()).collect(),
        });
        if let Some(skin) = &out.skin {
            let k = skin.influences.min(4);
            let mut joints = vec![[0u16; 4]; v];
            let mut weights = vec![[0f32; 4]; v];
            for vi in 0..v {
                for s in 0..k {
                    joints[vi][s] = skin.indices[vi * skin.influences + s] as u16;
                    weights[vi][s] = skin.weights[vi * skin.influences + s];
                }
            }
            mesh.skin = Some(SkinBinding {
                skeleton: 0,
                joints,
                weights,
            });
        }
        for a in &out.actions {
            let times: Vec<f32> = (0..a.frames).map(|f| f as f32 / a.fps).collect();
            let mut channels = Vec::new();
            for i in 0..b {
                let local: Vec<Trs> = (0..a.frames)
                    .map(|f| {
                        let posed = world * a.object_from_bone_posed[f * b + i];
                        let m = match parent(i) {
                            Some(p) => {
                                (world * a.object_from_bone_posed[f * b + p]).inverse() * posed
                            }
                            None => posed,
                        };
                        trs(m)
                    })
                    .collect();
                channels.push(Channel::Translation {
                    skeleton: 0,
                    joint: i,
                    values: local.iter().map(|t| t.translation).collect(),
                });
                channels.push(Channel::Rotation {
                    skeleton: 0,
                    joint: i,
                    values: local.iter().map(|t| t.rotation).collect(),
                });
                channels.push(Channel::Scale {
                    skeleton: 0,
                    joint: i,
                    values: local.iter().map(|t| t.scale).collect(),
                });
            }
            scene.clips.push(Clip {
                name: a.name.clone(),
                times,
                channels,
            });
        }
    }
    if let Some(anim) = out.shape_keys.as_ref().and_then(|k| k.animation.as_ref()) {
        let s = mesh.morph_targets.len();
        let frames = anim.values.len() / s.max(1);
        scene.clips.push(Clip {
            name: anim.name.clone(),
            times: (0..frames).map(|f| f as f32 / anim.fps).collect(),
            channels: vec![Channel::MorphWeights {
                mesh: 0,
                values: (0..frames)
                    .map(|f| anim.values[f * s..(f + 1) * s].to_vec())
                    .collect(),
            }],
        });
    }
    scene.meshes.push(mesh);
    if !out.surface_points.is_empty() {
        scene.point_sets.push(PointSet {
            name: format!("{mesh_name}_surface"),
            positions: out
                .surface_points
                .iter()
                .map(|p| world.transform_point3(Vec3::from_array(*p)))
                .collect(),
            colors: Some(out.surface_colors.clone()),
            parent_mesh: Some(0),
        });
    }
    scene
}

fn trs(m: Mat4) -> Trs {
    let (scale, rotation, translation) = m.to_scale_rotation_translation();
    Trs {
        translation,
        rotation: rotation.normalize(),
        scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skel::blender::zero_roll_frame;

    /// A 2-bone bar along +Z (a stacked cylinder-ish strip) with the lower
    /// half on bone 0 and the upper half on bone 1.
    fn bar() -> Input {
        let mut positions = Vec::new();
        let rings = 5;
        for r in 0..rings {
            let z = r as f32 * 0.5;
            positions.extend([
                Vec3::new(-0.1, -0.1, z),
                Vec3::new(0.1, -0.1, z),
                Vec3::new(0.1, 0.1, z),
                Vec3::new(-0.1, 0.1, z),
            ]);
        }
        let mut triangles = Vec::new();
        for r in 0..rings - 1 {
            for s in 0..4u32 {
                let a = r * 4 + s;
                let b = r * 4 + (s + 1) % 4;
                triangles.push([a, b, b + 4]);
                triangles.push([a, b + 4, a + 4]);
            }
        }
        // Bones point along +Z: frame with y = +Z.
        let frame = zero_roll_frame(Vec3::Z);
        let rest0 = Mat4::from_mat3(frame);
        let rest1 = Mat4::from_cols(
            frame.x_axis.extend(0.0),
            frame.y_axis.extend(0.0),
            frame.z_axis.extend(0.0),
            Vec3::new(0.0, 0.0, 1.0).extend(1.0),
        );
        let v = positions.len();
        let mut weights = vec![0f32; v * 3];
        for (i, p) in positions.iter().enumerate() {
            let t = (p.z / 2.0).clamp(0.0, 1.0);
            weights[i * 3] = 1.0 - t;
            weights[i * 3 + 1] = t;
            weights[i * 3 + 2] = 0.3; // a group with no bone: ignored
        }
        // Pose: frame 0 rest; frame 1 bends bone 1 by 90 degrees about X and
        // lifts the root by 0.2.
        let bend = Mat4::from_quat(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2));
        let lift = Mat4::from_translation(Vec3::new(0.0, 0.0, 0.2));
        let p0 = lift * rest0;
        let p1 = p0 * (rest0.inverse() * rest1) * bend;
        Input {
            positions,
            triangles,
            world_from_object: Mat4::from_translation(Vec3::new(1.0, 2.0, 3.0)),
            armature: Some(ArmatureInput {
                bone_names: vec!["root".into(), "tip".into()],
                parents: vec![None, Some(0)],
                armature_from_bone_rest: vec![rest0, rest1],
                bone_lengths: vec![1.0, 1.0],
                deform: vec![true, true],
                object_from_armature: Mat4::IDENTITY,
                skin: Some(SkinInput {
                    group_names: vec!["root".into(), "tip".into(), "extra".into()],
                    weights,
                }),
                poses: vec![PoseInput {
                    name: "bend".into(),
                    fps: 24.0,
                    frame_start: 1,
                    armature_from_bone_posed: vec![rest0, rest1, p0, p1],
                }],
            }),
            shape_keys: None,
            vertex_animation: None,
        }
    }

    #[test]
    fn armature_heads_tails_rolls_come_back() {
        let input = bar();
        let (out, report) = run(&input, &Config::default(), &Job::new()).unwrap();
        let arm = out.armature.unwrap();
        assert_eq!(arm.heads, vec![[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(arm.tails, vec![[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]);
        assert!(arm.rolls.iter().all(|r| r.abs() < 1e-6), "{:?}", arm.rolls);
        assert_eq!(arm.parents, vec![-1, 0]);
        assert_eq!(report.bones, 2);
        assert_eq!(report.vertices, 20);
    }

    #[test]
    fn scaled_rotated_armature_deforms_the_mesh_as_before() {
        // The armature sits at scale 2, rotated and moved relative to the
        // mesh object: the rebuilt bones (object space, unit axes) with the
        // recovered channels must give the same skinning matrices
        // object_from_armature * X * R^-1 * armature_from_object.
        let mut input = bar();
        let o = Mat4::from_scale_rotation_translation(
            Vec3::splat(2.0),
            Quat::from_rotation_z(0.7) * Quat::from_rotation_x(-0.3),
            Vec3::new(0.5, -1.0, 0.25),
        );
        input.armature.as_mut().unwrap().object_from_armature = o;
        let (out, _) = run(&input, &Config::default(), &Job::new()).unwrap();
        let arm = out.armature.as_ref().unwrap();
        let a = &out.actions[0];
        let src = input.armature.as_ref().unwrap();
        let rest_obj = &arm.object_from_bone_rest;
        for f in 0..a.frames {
            let mut posed = [Mat4::IDENTITY; 2];
            for i in 0..2 {
                let k = f * 2 + i;
                let [w, x, y, z] = a.rotation_quaternion[k];
                let basis = Mat4::from_scale_rotation_translation(
                    Vec3::from_array(a.scale[k]),
                    Quat::from_xyzw(x, y, z, w),
                    Vec3::from_array(a.location[k]),
                );
                posed[i] = match src.parents[i] {
                    Some(p) => posed[p] * (rest_obj[p].inverse() * rest_obj[i]) * basis,
                    None => rest_obj[i] * basis,
                };
                let rebuilt = posed[i] * rest_obj[i].inverse();
                let original = o
                    * src.poses[0].armature_from_bone_posed[k]
                    * src.armature_from_bone_rest[i].inverse()
                    * o.inverse();
                assert!(
                    rebuilt.abs_diff_eq(original, 1e-4),
                    "frame {f} bone {i}:\n{rebuilt}\nvs\n{original}"
                );
            }
        }
        // Heads and tails moved and scaled with the armature.
        let tip_tail = o.transform_point3(Vec3::new(0.0, 0.0, 2.0));
        assert!((Vec3::from_array(arm.tails[1]) - tip_tail).length() < 1e-5);
        // Shear is refused.
        let mut sheared = bar();
        sheared.armature.as_mut().unwrap().object_from_armature = Mat4::from_cols_array(&[
            1.0, 0.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ]);
        let e = run(&sheared, &Config::default(), &Job::new()).unwrap_err();
        assert!(
            matches!(e, Error::Input(ref m) if m.contains("shears")),
            "{e}"
        );
    }

    #[test]
    fn top4_weights_are_renormalised_and_unknown_groups_warned() {
        let input = bar();
        let job = Job::new();
        let (out, report) = run(&input, &Config::default(), &job).unwrap();
        let skin = out.skin.unwrap();
        assert_eq!(skin.influences, 2);
        for v in 0..20 {
            let w = &skin.weights[v * 2..v * 2 + 2];
            let sum: f32 = w.iter().sum();
            assert!((sum - 1.0).abs() < 1e-6, "vertex {v}: {w:?}");
            assert!(w[0] >= w[1]);
        }
        // Vertex 0 (z = 0) is all on root.
        assert_eq!(&skin.indices[0..2], &[0, 0]);
        assert_eq!(skin.weights[0], 1.0);
        assert_eq!(report.unweighted_vertices, 0);
        assert!(
            job.warnings().iter().any(|w| w.contains("extra")),
            "{:?}",
            job.warnings()
        );
        // With one influence, each vertex keeps its largest weight only.
        let cfg = Config {
            max_influences: 1,
            ..Config::default()
        };
        let (out1, _) = run(&input, &cfg, &Job::new()).unwrap();
        let s1 = out1.skin.unwrap();
        assert!(s1.weights.iter().all(|&w| w == 1.0));
        assert_eq!(s1.indices[19], 1);
    }

    #[test]
    fn action_recovers_the_pose_basis() {
        let (out, _) = run(&bar(), &Config::default(), &Job::new()).unwrap();
        let a = &out.actions[0];
        assert_eq!(a.frames, 2);
        let close = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(a, b)| (a - b).abs() < 1e-5);
        // Frame 0 is the rest pose: identity basis.
        assert!(close(&a.rotation_quaternion[0], &[1.0, 0.0, 0.0, 0.0]));
        assert!(close(&a.location[1], &[0.0, 0.0, 0.0]));
        // Frame 1: root lifted by 0.2 along armature Z (bone-local: frame^T z).
        let lift_local = zero_roll_frame(Vec3::Z).transpose() * Vec3::new(0.0, 0.0, 0.2);
        assert!(
            close(&a.location[2], &lift_local.to_array()),
            "{:?}",
            a.location[2]
        );
        let h = std::f32::consts::FRAC_PI_4;
        assert!(close(
            &a.rotation_quaternion[3],
            &[h.cos(), h.sin(), 0.0, 0.0]
        ));
        assert!(close(&a.scale[3], &[1.0, 1.0, 1.0]));
    }

    #[test]
    fn normal_grey_follows_eq_s1() {
        assert_eq!(
            normal_grey(Vec3::Z),
            [0.5 + 1.0 / 6.0, 0.5 + 1.0 / 6.0, 0.5 + 1.0 / 6.0, 1.0]
        );
        let n = Vec3::splat(-1.0).normalize();
        let c = normal_grey(n)[0];
        assert!((c - (0.5 - 3f32.sqrt() / 6.0)).abs() < 1e-6);
        // A flat quad facing +Z: every vertex normal is +Z.
        let mesh = TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap();
        let normals = unit_vertex_normals(&mesh);
        assert!(normals.iter().all(|n| (*n - Vec3::Z).length() < 1e-6));
    }

    #[test]
    fn surface_samples_are_area_weighted_and_on_the_surface() {
        // Two triangles in z = 0: one with area 0.5 in [0,1]^2, one with
        // area 4.5 in [2,5]^2: about 90% of samples land on the big one.
        let mesh = TriMesh::new(
            vec![
                Vec3::ZERO,
                Vec3::X,
                Vec3::Y,
                Vec3::new(2.0, 2.0, 0.0),
                Vec3::new(5.0, 2.0, 0.0),
                Vec3::new(2.0, 5.0, 0.0),
            ],
            vec![[0, 1, 2], [3, 4, 5]],
        )
        .unwrap();
        let normals = unit_vertex_normals(&mesh);
        let (pts, cols) = surface_samples(&mesh, &normals, 4000, 7, &Job::new()).unwrap();
        assert_eq!(pts.len(), 4000);
        let big = pts.iter().filter(|p| p[0] >= 2.0).count() as f64 / 4000.0;
        assert!((big - 0.9).abs() < 0.02, "fraction on big triangle {big}");
        for p in &pts {
            assert_eq!(p[2], 0.0);
            let inside = if p[0] >= 2.0 {
                p[0] >= 2.0 && p[1] >= 2.0 && p[0] + p[1] <= 7.0 + 1e-5
            } else {
                p[0] >= 0.0 && p[1] >= 0.0 && p[0] + p[1] <= 1.0 + 1e-6
            };
            assert!(inside, "{p:?}");
        }
        assert!(cols.iter().all(|c| *c == normal_grey(Vec3::Z)));
        // Uniform inside a triangle: the mean of the big one's samples is its centroid.
        let bigs: Vec<_> = pts.iter().filter(|p| p[0] >= 2.0).collect();
        let mx = bigs.iter().map(|p| p[0] as f64).sum::<f64>() / bigs.len() as f64;
        assert!((mx - 3.0).abs() < 0.05, "mean x {mx}");
    }

    #[test]
    fn shape_keys_and_baked_animation() {
        let mut input = bar();
        input.armature = None;
        let v = input.positions.len();
        let up: Vec<Vec3> = input.positions.iter().map(|p| *p + Vec3::Z).collect();
        let side: Vec<Vec3> = input.positions.iter().map(|p| *p + Vec3::X * 2.0).collect();
        let mut positions = input.positions.clone();
        positions.extend(&up);
        positions.extend(&side);
        input.shape_keys = Some(ShapeKeyInput {
            names: vec!["Basis".into(), "Up".into(), "Side".into()],
            positions,
            // Side is relative to Up: its delta is side - up.
            relative_to: vec![0, 0, 1],
            animation: Some(KeyAnimation {
                name: "keys".into(),
                fps: 24.0,
                frame_start: 1,
                values: vec![0.0, 0.5, 0.25],
            }),
        });
        input.vertex_animation = Some(VertexAnimation {
            name: "cache".into(),
            fps: 24.0,
            frame_start: 10,
            positions: [input.positions.clone(), up.clone()].concat(),
        });
        let (out, report) = run(&input, &Config::default(), &Job::new()).unwrap();
        let k = out.shape_keys.unwrap();
        assert_eq!(k.names, vec!["Up", "Side", "cache_0010", "cache_0011"]);
        assert_eq!(report.shape_keys, 4);
        assert_eq!(report.baked_frames, 2);
        assert_eq!(k.deltas[0], [0.0, 0.0, 1.0]);
        assert_eq!(k.deltas[v], [2.0, 0.0, -1.0]);
        assert_eq!(k.deltas[2 * v], [0.0, 0.0, 0.0]);
        assert_eq!(k.deltas[3 * v + 5], [0.0, 0.0, 1.0]);
        let anim = k.animation.unwrap();
        assert_eq!(anim.values, vec![0.5, 0.25, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn bad_inputs_are_refused_before_work() {
        let job = Job::new();
        let cfg = Config::default();
        let mut i = bar();
        i.positions[3].y = f32::INFINITY;
        assert!(matches!(run(&i, &cfg, &job), Err(Error::Input(m)) if m.contains("vertex 3")));
        let mut i = bar();
        i.triangles[2][1] = 99;
        assert!(matches!(run(&i, &cfg, &job), Err(Error::Input(m)) if m.contains("triangle 2")));
        let mut i = bar();
        i.armature.as_mut().unwrap().bone_lengths[1] = 0.0;
        assert!(matches!(run(&i, &cfg, &job), Err(Error::Input(m)) if m.contains("length")));
        let mut i = bar();
        i.armature
            .as_mut()
            .unwrap()
            .skin
            .as_mut()
            .unwrap()
            .weights
            .pop();
        assert!(matches!(run(&i, &cfg, &job), Err(Error::Input(m)) if m.contains("skin weights")));
        let mut i = bar();
        i.armature.as_mut().unwrap().poses[0]
            .armature_from_bone_posed
            .pop();
        assert!(matches!(run(&i, &cfg, &job), Err(Error::Input(m)) if m.contains("multiple")));
        let bad = Config {
            max_influences: 0,
            ..Config::default()
        };
        assert!(matches!(run(&bar(), &bad, &job), Err(Error::Input(_))));
        let e = serde_json::from_str::<Config>(r#"{"surface_pionts": 3}"#).unwrap_err();
        assert!(e.to_string().contains("surface_pionts"));
    }

    #[test]
    fn cancellation_stops_the_run() {
        let job = Job::new();
        job.cancel();
        assert_eq!(
            run(&bar(), &Config::default(), &job).unwrap_err(),
            Error::Cancelled
        );
    }

    #[test]
    fn deterministic_across_thread_counts() {
        // Big enough that the parallel loops split into several chunks.
        let n = 120usize;
        let mut positions = Vec::new();
        for y in 0..n {
            for x in 0..n {
                let (fx, fy) = (x as f32 / n as f32, y as f32 / n as f32);
                positions.push(Vec3::new(fx, fy, (fx * 7.0).sin() * (fy * 5.0).cos() * 0.1));
            }
        }
        let mut triangles = Vec::new();
        for y in 0..n as u32 - 1 {
            for x in 0..n as u32 - 1 {
                let a = y * n as u32 + x;
                triangles.push([a, a + 1, a + n as u32 + 1]);
                triangles.push([a, a + n as u32 + 1, a + n as u32]);
            }
        }
        let input = Input {
            positions,
            triangles,
            ..Default::default()
        };
        let runs: Vec<Output> = [1, 2]
            .into_iter()
            .map(|threads| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| run(&input, &Config::default(), &Job::new()).unwrap().0)
            })
            .collect();
        assert_eq!(runs[0], runs[1]);
        // A weighted bar, too (the skin loop runs in parallel).
        let bar = bar();
        let r: Vec<Output> = [1, 2]
            .into_iter()
            .map(|t| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .unwrap();
                pool.install(|| run(&bar, &Config::default(), &Job::new()).unwrap().0)
            })
            .collect();
        assert_eq!(r[0], r[1]);
    }

    #[test]
    fn scene_round_trip_preserves_the_character() {
        let (out, _) = run(&bar(), &Config::default(), &Job::new()).unwrap();
        let scene = output_to_scene(&out, "bar");
        assert_eq!(scene.meshes.len(), 1);
        assert_eq!(scene.skeletons[0].joint_names, vec!["root", "tip"]);
        assert_eq!(scene.clips.len(), 1);
        assert_eq!(scene.point_sets[0].positions.len(), 2048);
        // Scene -> Input -> run reproduces heads, tails and the action.
        let back = input_from_scene(&scene, 24.0).unwrap();
        let (out2, _) = run(&back, &Config::default(), &Job::new()).unwrap();
        let (a1, a2) = (out.armature.unwrap(), out2.armature.unwrap());
        for (h1, h2) in a1.heads.iter().zip(&a2.heads) {
            assert!((Vec3::from_array(*h1) - Vec3::from_array(*h2)).length() < 1e-5);
        }
        for (q1, q2) in out.actions[0]
            .rotation_quaternion
            .iter()
            .zip(&out2.actions[0].rotation_quaternion)
        {
            let d: f32 = q1.iter().zip(q2).map(|(a, b)| (a - b).abs()).sum();
            assert!(d < 1e-4, "{q1:?} vs {q2:?}");
        }
        let (s1, s2) = (out.skin.unwrap(), out2.skin.unwrap());
        assert_eq!(s1.indices, s2.indices);
    }
}
