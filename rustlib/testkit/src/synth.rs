//! Procedural characters with known skeletons, skin weights and motion, for
//! tests, benchmarks and the demo: a biped (walk), a snake (lateral wave), a
//! quadruped (trot), a winged flyer (flapping) and a hinged box (rigid parts,
//! 0/1 weights).
//!
//! Blender conventions: Z up, metres, characters face −Y with their left
//! side on +X, feet (or base) at z = 0, mirrored bones named `.L` / `.R`.
//! Every bone's rest frame is axis-aligned (translation only), so a clip's
//! local rotations are axis-angles in armature axes about the bone's head.
//! Each character is a pure function of its seed (proportions within ±10%,
//! motion phase and amplitude), and `frames` are produced by this crate's
//! FK and LBS (`limber_core::skel`) from `clip`, so they are exactly what the known rig gives.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

pub mod build;
pub mod model_sheet;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use build::Builder;
use limber_core::error::Result;
use limber_core::mesh::TriMesh;
use limber_core::skel::fk::{clip_forward, FkRig, Pose, Rotations};
use limber_core::skel::lbs::{lbs_forward, stack_frames, LbsInput};
use limber_core::skel::{Skeleton, SparseWeights};

/// A motion clip: per frame, one local axis-angle per bone (relative to
/// rest, in armature axes for these characters) and the root transform of
/// SFG Eq. 8 (axis-angle rotation about the armature origin, translation).
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    pub rotations: Vec<Vec<[f32; 3]>>,
    pub root_rotation: Vec<[f32; 3]>,
    pub root_translation: Vec<[f32; 3]>,
    pub fps: f32,
}

impl Clip {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.rotations.len()
    }

    /// True for a clip without frames.
    pub fn is_empty(&self) -> bool {
        self.rotations.is_empty()
    }

    /// Frame `t` as a [`Pose`].
    pub fn pose(&self, t: usize) -> Pose<f32> {
        Pose {
            rotations: Rotations::AxisAngle(self.rotations[t].clone()),
            root_rotation: self.root_rotation[t],
            root_translation: self.root_translation[t],
        }
    }
}

/// A procedural character with its ground truth.
#[derive(Debug, Clone)]
pub struct Character {
    pub name: String,
    /// Rest (bind) mesh.
    pub mesh: TriMesh,
    pub skeleton: Skeleton,
    /// Top-4 weights, rows sum to one.
    pub weights: SparseWeights<f32>,
    pub clip: Clip,
    /// Posed vertex positions per frame (`frames[t][v]`).
    pub frames: Vec<Vec<Vec3>>,
}

/// Frames per loop of every procedural clip.
pub const FRAMES: usize = 24;

/// Size of a procedural character: its seed, a mesh detail factor (segment
/// and ring counts are multiplied by it, so the vertex count grows about as
/// its square; 1 is the default characters) and the clip's frame count (one
/// motion cycle over the clip).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spec {
    pub seed: u64,
    pub detail: f32,
    pub frames: usize,
}

impl Spec {
    /// The default character for `seed`: detail 1, [`FRAMES`] frames.
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            detail: 1.0,
            frames: FRAMES,
        }
    }
}

/// The procedural character called `name` (biped, snake, quadruped, flyer,
/// hinged_box) at `spec`; `None` for an unknown name.
pub fn character(name: &str, spec: &Spec) -> Option<Result<Character>> {
    Some(match name {
        "biped" => biped_with(spec),
        "snake" => snake_with(spec),
        "quadruped" => quadruped_with(spec),
        "flyer" => flyer_with(spec),
        "hinged_box" => hinged_box_with(spec),
        _ => return None,
    })
}

struct Variation {
    scale: f32,
    phase: f32,
    amplitude: f32,
}

fn variation(seed: u64, salt: u64) -> Variation {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    Variation {
        scale: rng.random_range(0.9..1.1),
        phase: rng.random_range(0.0..std::f32::consts::TAU),
        amplitude: rng.random_range(0.85..1.15),
    }
}

fn finish(name: &str, b: Builder, clip: Clip) -> Result<Character> {
    let (mesh, skeleton, weights) = b.finish()?;
    play(name, mesh, skeleton, weights, clip)
}

/// `c` with every bone's length (parent head to head) times
/// `factor(bone name)` and its mesh carried along (each vertex moves with
/// the heads of the bones it is bound to, as MorphGS's anchors
/// `p_k({l_b})` do, `limber_core::skel::morph`), playing the same clip:
/// a source of known proportions for motion transfer.
pub fn stretched(c: &Character, factor: &dyn Fn(&str) -> f32) -> Result<Character> {
    let rig = FkRig::<f64>::new(&c.skeleton)?;
    let lengths: Vec<f64> = rig
        .rest_lengths
        .iter()
        .zip(&c.skeleton.names)
        .map(|(l, n)| l * f64::from(factor(n)))
        .collect();
    let rest: Vec<[f64; 3]> = c
        .mesh
        .positions
        .iter()
        .map(|p| p.as_dvec3().to_array())
        .collect();
    let weights = c.weights.cast::<f64>();
    let zero = vec![[0.0; 3]; rest.len()];
    let tape =
        limber_core::skel::morph::morph_forward(&rig, &rest, &weights, &lengths, 1.0, &zero)?;
    let mesh = TriMesh::new(
        tape.anchors
            .iter()
            .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect(),
        c.mesh.triangles.clone(),
    )?;
    let rest_mats = tape
        .fk
        .root_from_bone
        .iter()
        .zip(&c.skeleton.armature_from_bone_rest)
        .map(|(q, a)| {
            let mut m = *a;
            m.w_axis = glam::Vec4::new(q.t[0] as f32, q.t[1] as f32, q.t[2] as f32, 1.0);
            m
        })
        .collect();
    let skeleton = Skeleton::new(
        c.skeleton.names.clone(),
        c.skeleton.parents.clone(),
        rest_mats,
    )?;
    play(
        &format!("{}_stretched", c.name),
        mesh,
        skeleton,
        c.weights.clone(),
        c.clip.clone(),
    )
}

/// The character of `mesh`, `skeleton` and `weights` playing `clip`.
pub fn play(
    name: &str,
    mesh: TriMesh,
    skeleton: Skeleton,
    weights: SparseWeights<f32>,
    clip: Clip,
) -> Result<Character> {
    let rig = FkRig::<f32>::new(&skeleton)?;
    let poses: Vec<Pose<f32>> = (0..clip.len()).map(|t| clip.pose(t)).collect();
    let tapes = clip_forward(&rig, &poses, &rig.rest_lengths)?;
    let (skinning, roots) = stack_frames(&tapes);
    let rest: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
    let posed = lbs_forward(&LbsInput {
        rest: &rest,
        weights: &weights,
        skinning: &skinning,
        world_from_root: &roots,
    })?;
    let n = rest.len();
    let frames = posed
        .chunks(n)
        .map(|f| f.iter().map(|p| Vec3::from_array(*p)).collect())
        .collect();
    Ok(Character {
        name: name.to_string(),
        mesh,
        skeleton,
        weights,
        clip,
        frames,
    })
}

fn phase(t: usize, frames: usize, v: &Variation) -> f32 {
    std::f32::consts::TAU * t as f32 / frames.max(1) as f32 + v.phase
}

fn empty_clip(bones: usize, frames: usize) -> Clip {
    Clip {
        rotations: vec![vec![[0.0; 3]; bones]; frames],
        root_rotation: vec![[0.0; 3]; frames],
        root_translation: vec![[0.0; 3]; frames],
        fps: 24.0,
    }
}

/// A humanoid in T-pose: 19 bones (hips, spine, chest, neck, head,
/// shoulder / upper_arm / forearm / hand and thigh / shin / foot, `.L` and
/// `.R`), capsule limbs (~4k vertices), walking toward −Y.
pub fn biped(seed: u64) -> Result<Character> {
    biped_with(&Spec::new(seed))
}

/// [`biped`] at the mesh detail and clip length of `spec`.
pub fn biped_with(spec: &Spec) -> Result<Character> {
    let v = variation(spec.seed, 1);
    let s = v.scale;
    let p = |x: f32, y: f32, z: f32| Vec3::new(x, y, z) * s;
    let mut b = Builder::with_detail(spec.detail);
    let hips = b.bone("hips", None, p(0.0, 0.0, 1.0));
    let spine = b.bone("spine", Some(hips), p(0.0, 0.0, 1.12));
    let chest = b.bone("chest", Some(spine), p(0.0, 0.0, 1.3));
    let neck = b.bone("neck", Some(chest), p(0.0, 0.0, 1.5));
    let head = b.bone("head", Some(neck), p(0.0, 0.0, 1.6));
    let mut arms = Vec::new();
    for (side, sx) in [("L", 1.0f32), ("R", -1.0)] {
        let sh = b.bone(
            &format!("shoulder.{side}"),
            Some(chest),
            p(0.06 * sx, 0.0, 1.44),
        );
        let ua = b.bone(
            &format!("upper_arm.{side}"),
            Some(sh),
            p(0.2 * sx, 0.0, 1.44),
        );
        let fa = b.bone(
            &format!("forearm.{side}"),
            Some(ua),
            p(0.46 * sx, 0.0, 1.44),
        );
        let ha = b.bone(&format!("hand.{side}"), Some(fa), p(0.7 * sx, 0.0, 1.44));
        arms.push((sh, ua, fa, ha, sx));
    }
    let mut legs = Vec::new();
    for (side, sx) in [("L", 1.0f32), ("R", -1.0)] {
        let th = b.bone(&format!("thigh.{side}"), Some(hips), p(0.1 * sx, 0.0, 0.95));
        let sn = b.bone(&format!("shin.{side}"), Some(th), p(0.1 * sx, 0.0, 0.52));
        let ft = b.bone(&format!("foot.{side}"), Some(sn), p(0.1 * sx, 0.0, 0.1));
        legs.push((th, sn, ft, sx));
    }
    let (seg, rings) = (14, 6);
    b.capsule(
        hips,
        p(-0.1, 0.0, 0.98),
        p(0.1, 0.0, 0.98),
        0.11 * s,
        0.09 * s,
        Vec3::Y,
        None,
        seg,
        rings,
    );
    b.capsule(
        spine,
        b.head(spine),
        b.head(chest),
        0.12 * s,
        0.09 * s,
        Vec3::X,
        Some((hips, 0.08 * s)),
        seg,
        rings,
    );
    b.capsule(
        chest,
        b.head(chest),
        b.head(neck),
        0.15 * s,
        0.1 * s,
        Vec3::X,
        Some((spine, 0.08 * s)),
        seg,
        rings,
    );
    b.capsule(
        neck,
        b.head(neck),
        b.head(head),
        0.045 * s,
        0.045 * s,
        Vec3::X,
        Some((chest, 0.05 * s)),
        seg,
        rings,
    );
    b.capsule(
        head,
        b.head(head) + p(0.0, 0.0, 0.05),
        p(0.0, 0.0, 1.78),
        0.09 * s,
        0.1 * s,
        Vec3::X,
        None,
        seg,
        rings,
    );
    for &(sh, ua, fa, ha, sx) in &arms {
        b.capsule(
            sh,
            b.head(sh),
            b.head(ua),
            0.05 * s,
            0.05 * s,
            Vec3::Z,
            Some((chest, 0.06 * s)),
            seg,
            rings,
        );
        b.capsule(
            ua,
            b.head(ua),
            b.head(fa),
            0.045 * s,
            0.045 * s,
            Vec3::Z,
            Some((sh, 0.08 * s)),
            seg,
            rings,
        );
        b.capsule(
            fa,
            b.head(fa),
            b.head(ha),
            0.04 * s,
            0.04 * s,
            Vec3::Z,
            Some((ua, 0.08 * s)),
            seg,
            rings,
        );
        b.capsule(
            ha,
            b.head(ha),
            p(0.8 * sx, 0.0, 1.44),
            0.035 * s,
            0.02 * s,
            Vec3::Y,
            Some((fa, 0.04 * s)),
            seg,
            rings,
        );
    }
    for &(th, sn, ft, sx) in &legs {
        b.capsule(
            th,
            b.head(th),
            b.head(sn),
            0.07 * s,
            0.07 * s,
            Vec3::Y,
            Some((hips, 0.1 * s)),
            seg,
            rings,
        );
        b.capsule(
            sn,
            b.head(sn),
            b.head(ft),
            0.055 * s,
            0.055 * s,
            Vec3::Y,
            Some((th, 0.1 * s)),
            seg,
            rings,
        );
        // Foot: ankle to toe along −Y, sole resting on z = 0.
        b.capsule(
            ft,
            b.head(ft) + p(0.0, 0.0, -0.05),
            p(0.1 * sx, -0.16, 0.05),
            0.045 * s,
            0.05 * s,
            Vec3::X,
            Some((sn, 0.05 * s)),
            seg,
            rings,
        );
    }
    let mut clip = empty_clip(b.bone_count(), spec.frames);
    let a = v.amplitude;
    for t in 0..spec.frames {
        let ph = phase(t, spec.frames, &v);
        let r = &mut clip.rotations[t];
        for (i, &(th, sn, ft, _)) in legs.iter().enumerate() {
            let q = ph + std::f32::consts::PI * i as f32;
            // Rotation about +X swings a downward leg toward +Y (backward).
            r[th] = [-0.45 * a * q.sin(), 0.0, 0.0];
            r[sn] = [0.5 * a * (1.0 - q.cos()) * 0.5 + 0.1, 0.0, 0.0];
            r[ft] = [-0.2 * a * q.sin(), 0.0, 0.0];
        }
        for (i, &(_, ua, fa, _, sx)) in arms.iter().enumerate() {
            let q = ph + std::f32::consts::PI * (1 - i) as f32;
            // Arms down from T-pose (about ∓Y), then swing opposite the legs.
            r[ua] = [-0.35 * a * q.sin(), -1.2 * sx, 0.0];
            r[fa] = [-0.3 - 0.2 * a * (1.0 + q.sin()) * 0.5, 0.0, 0.0];
        }
        r[spine] = [0.05, 0.0, 0.06 * a * ph.sin()];
        r[head] = [0.0, 0.0, -0.05 * a * ph.sin()];
        clip.root_translation[t] = [0.0, -0.05 * s * t as f32, 0.02 * s * (2.0 * ph).cos().abs()];
        clip.root_rotation[t] = [0.0, 0.0, 0.04 * a * ph.sin()];
    }
    finish("biped", b, clip)
}

/// A snake of 12 bones lying on the ground along the Y axis, head (root) at
/// −Y, one smooth tube (~2.5k vertices), slithering with a lateral wave.
pub fn snake(seed: u64) -> Result<Character> {
    snake_with(&Spec::new(seed))
}

/// [`snake`] at the mesh detail and clip length of `spec`.
pub fn snake_with(spec: &Spec) -> Result<Character> {
    let v = variation(spec.seed, 2);
    let (n, seg_len) = (12usize, 0.12 * v.scale);
    let r = 0.05 * v.scale;
    let mut b = Builder::with_detail(spec.detail);
    let mut chain = Vec::new();
    for i in 0..n {
        let parent = chain.last().copied();
        let name = if i == 0 {
            "head".to_string()
        } else {
            format!("body.{i:02}")
        };
        chain.push(b.bone(
            &name,
            parent,
            Vec3::new(0.0, -0.6 * v.scale + seg_len * i as f32, r),
        ));
    }
    let tip = Vec3::new(0.0, -0.6 * v.scale + seg_len * n as f32, r);
    b.tube(&chain, tip, r, r * 0.3, 16, 12);
    let mut clip = empty_clip(b.bone_count(), spec.frames);
    for t in 0..spec.frames {
        let ph = phase(t, spec.frames, &v);
        for (i, &bone) in chain.iter().enumerate().skip(1) {
            clip.rotations[t][bone] = [0.0, 0.0, 0.3 * v.amplitude * (ph - 0.7 * i as f32).sin()];
        }
        clip.root_rotation[t] = [0.0, 0.0, 0.15 * v.amplitude * (ph + 0.7).sin()];
        clip.root_translation[t] = [0.0, -0.02 * v.scale * t as f32, 0.0];
    }
    finish("snake", b, clip)
}

/// A four-legged animal facing −Y: 15 bones (hips, spine, chest, neck,
/// head, two tail bones, and `upper_leg` / `lower_leg` front and back,
/// `.L` / `.R`), trotting with diagonal leg pairs.
pub fn quadruped(seed: u64) -> Result<Character> {
    quadruped_with(&Spec::new(seed))
}

/// [`quadruped`] at the mesh detail and clip length of `spec`.
pub fn quadruped_with(spec: &Spec) -> Result<Character> {
    let v = variation(spec.seed, 3);
    let s = v.scale;
    let p = |x: f32, y: f32, z: f32| Vec3::new(x, y, z) * s;
    let mut b = Builder::with_detail(spec.detail);
    let hips = b.bone("hips", None, p(0.0, 0.3, 0.7));
    let spine = b.bone("spine", Some(hips), p(0.0, 0.0, 0.72));
    let chest = b.bone("chest", Some(spine), p(0.0, -0.3, 0.72));
    let neck = b.bone("neck", Some(chest), p(0.0, -0.4, 0.8));
    let head = b.bone("head", Some(neck), p(0.0, -0.5, 0.95));
    let tail1 = b.bone("tail.01", Some(hips), p(0.0, 0.38, 0.72));
    let tail2 = b.bone("tail.02", Some(tail1), p(0.0, 0.58, 0.78));
    let mut legs = Vec::new();
    for (end, y, parent) in [("front", -0.3f32, chest), ("back", 0.3, hips)] {
        for (side, sx) in [("L", 1.0f32), ("R", -1.0)] {
            let up = b.bone(
                &format!("upper_leg_{end}.{side}"),
                Some(parent),
                p(0.14 * sx, y, 0.65),
            );
            let lo = b.bone(
                &format!("lower_leg_{end}.{side}"),
                Some(up),
                p(0.14 * sx, y, 0.35),
            );
            legs.push((up, lo, sx, y, end == "front"));
        }
    }
    let (seg, rings) = (14, 6);
    b.capsule(
        hips,
        b.head(hips),
        b.head(spine),
        0.14 * s,
        0.13 * s,
        Vec3::X,
        None,
        seg,
        rings,
    );
    b.capsule(
        spine,
        b.head(spine),
        b.head(chest),
        0.14 * s,
        0.13 * s,
        Vec3::X,
        Some((hips, 0.1 * s)),
        seg,
        rings,
    );
    b.capsule(
        chest,
        b.head(chest),
        p(0.0, -0.38, 0.74),
        0.15 * s,
        0.14 * s,
        Vec3::X,
        Some((spine, 0.08 * s)),
        seg,
        rings,
    );
    b.capsule(
        neck,
        b.head(neck),
        b.head(head),
        0.06 * s,
        0.06 * s,
        Vec3::X,
        Some((chest, 0.06 * s)),
        seg,
        rings,
    );
    b.capsule(
        head,
        b.head(head),
        p(0.0, -0.72, 0.92),
        0.08 * s,
        0.07 * s,
        Vec3::X,
        Some((neck, 0.04 * s)),
        seg,
        rings,
    );
    b.capsule(
        tail1,
        b.head(tail1),
        b.head(tail2),
        0.04 * s,
        0.04 * s,
        Vec3::X,
        Some((hips, 0.05 * s)),
        seg,
        rings,
    );
    b.capsule(
        tail2,
        b.head(tail2),
        p(0.0, 0.8, 0.86),
        0.03 * s,
        0.03 * s,
        Vec3::X,
        Some((tail1, 0.06 * s)),
        seg,
        rings,
    );
    for &(up, lo, sx, y, _) in &legs {
        let parent_bone = if y < 0.0 { chest } else { hips };
        b.capsule(
            up,
            b.head(up),
            b.head(lo),
            0.055 * s,
            0.055 * s,
            Vec3::Y,
            Some((parent_bone, 0.08 * s)),
            seg,
            rings,
        );
        // The lower leg's end cap (half its radius deep) reaches z = 0.
        b.capsule(
            lo,
            b.head(lo),
            p(0.14 * sx, y, 0.02),
            0.04 * s,
            0.04 * s,
            Vec3::Y,
            Some((up, 0.08 * s)),
            seg,
            rings,
        );
    }
    let mut clip = empty_clip(b.bone_count(), spec.frames);
    for t in 0..spec.frames {
        let ph = phase(t, spec.frames, &v);
        for &(up, lo, sx, _, front) in &legs {
            // Trot: front-left with back-right, front-right with back-left.
            let diagonal = (front as usize + (sx < 0.0) as usize) % 2;
            let q = ph + std::f32::consts::PI * diagonal as f32;
            clip.rotations[t][up] = [-0.4 * v.amplitude * q.sin(), 0.0, 0.0];
            let bend = 0.35 * v.amplitude * (1.0 - q.cos()) * 0.5;
            clip.rotations[t][lo] = [if front { bend } else { -bend }, 0.0, 0.0];
        }
        clip.rotations[t][tail1] = [0.2 * ph.sin(), 0.0, 0.3 * v.amplitude * ph.cos()];
        clip.rotations[t][tail2] = [0.0, 0.0, 0.3 * v.amplitude * (ph - 0.8).cos()];
        clip.rotations[t][neck] = [0.1 * (2.0 * ph).sin(), 0.0, 0.0];
        clip.root_translation[t] = [0.0, -0.04 * s * t as f32, 0.015 * s * (2.0 * ph).cos()];
    }
    finish("quadruped", b, clip)
}

/// A bird-like flyer facing −Y: body (root), neck, head, tail and two-part
/// wings (`wing_inner` / `wing_outer`, `.L` / `.R`) as flattened capsules,
/// flapping while flying forward. 8 bones; its rest pose floats at z ≈ 1 (a
/// flying motion, for which RfM skips the ground and gravity terms).
pub fn flyer(seed: u64) -> Result<Character> {
    flyer_with(&Spec::new(seed))
}

/// [`flyer`] at the mesh detail and clip length of `spec`.
pub fn flyer_with(spec: &Spec) -> Result<Character> {
    let v = variation(spec.seed, 4);
    let s = v.scale;
    let p = |x: f32, y: f32, z: f32| Vec3::new(x, y, z) * s;
    let mut b = Builder::with_detail(spec.detail);
    let body = b.bone("body", None, p(0.0, 0.15, 1.0));
    let neck = b.bone("neck", Some(body), p(0.0, -0.2, 1.02));
    let head = b.bone("head", Some(neck), p(0.0, -0.3, 1.08));
    let tail = b.bone("tail", Some(body), p(0.0, 0.25, 1.0));
    let mut wings = Vec::new();
    for (side, sx) in [("L", 1.0f32), ("R", -1.0)] {
        let inner = b.bone(
            &format!("wing_inner.{side}"),
            Some(body),
            p(0.08 * sx, -0.05, 1.04),
        );
        let outer = b.bone(
            &format!("wing_outer.{side}"),
            Some(inner),
            p(0.45 * sx, -0.05, 1.04),
        );
        wings.push((inner, outer, sx));
    }
    let (seg, rings) = (16, 8);
    b.capsule(
        body,
        b.head(body),
        b.head(neck),
        0.1 * s,
        0.09 * s,
        Vec3::X,
        None,
        seg,
        rings,
    );
    b.capsule(
        neck,
        b.head(neck),
        b.head(head),
        0.05 * s,
        0.05 * s,
        Vec3::X,
        Some((body, 0.05 * s)),
        seg,
        rings,
    );
    b.capsule(
        head,
        b.head(head),
        p(0.0, -0.45, 1.07),
        0.06 * s,
        0.055 * s,
        Vec3::X,
        Some((neck, 0.03 * s)),
        seg,
        rings,
    );
    b.capsule(
        tail,
        b.head(tail),
        p(0.0, 0.5, 1.0),
        0.09 * s,
        0.015 * s,
        Vec3::X,
        Some((body, 0.06 * s)),
        seg,
        rings,
    );
    for &(inner, outer, sx) in &wings {
        b.capsule(
            inner,
            b.head(inner),
            b.head(outer),
            0.14 * s,
            0.015 * s,
            Vec3::Y,
            Some((body, 0.08 * s)),
            seg,
            rings,
        );
        b.capsule(
            outer,
            b.head(outer),
            p(0.85 * sx, 0.0, 1.04),
            0.11 * s,
            0.01 * s,
            Vec3::Y,
            Some((inner, 0.1 * s)),
            seg,
            rings,
        );
    }
    let mut clip = empty_clip(b.bone_count(), spec.frames);
    for t in 0..spec.frames {
        let ph = phase(t, spec.frames, &v);
        for &(inner, outer, sx) in &wings {
            // Rotation about +Y lowers a +X wing: mirror the sign for .R.
            clip.rotations[t][inner] = [0.0, 0.7 * v.amplitude * ph.sin() * sx, 0.0];
            clip.rotations[t][outer] = [0.0, 0.4 * v.amplitude * (ph - 0.6).sin() * sx, 0.0];
        }
        clip.rotations[t][tail] = [0.15 * ph.cos(), 0.0, 0.0];
        clip.rotations[t][head] = [0.1 * (ph + 1.0).sin(), 0.0, 0.0];
        clip.root_translation[t] = [0.0, -0.06 * s * t as f32, -0.04 * s * ph.sin()];
        clip.root_rotation[t] = [0.05 * ph.cos(), 0.0, 0.0];
    }
    finish("flyer", b, clip)
}

/// A cabinet of separate rigid parts: a base box (root), a lid hinged on its
/// back top edge and two doors (`door.L` / `.R`) hinged on the front
/// vertical edges. Weights are 0/1; bone heads sit on the hinge lines.
pub fn hinged_box(seed: u64) -> Result<Character> {
    hinged_box_with(&Spec::new(seed))
}

/// [`hinged_box`] at the mesh detail and clip length of `spec`.
pub fn hinged_box_with(spec: &Spec) -> Result<Character> {
    let v = variation(spec.seed, 5);
    let s = v.scale;
    let p = |x: f32, y: f32, z: f32| Vec3::new(x, y, z) * s;
    let mut b = Builder::with_detail(spec.detail);
    let base = b.bone("base", None, p(0.0, 0.0, 0.0));
    let lid = b.bone("lid", Some(base), p(0.0, 0.25, 0.6));
    let door_l = b.bone("door.L", Some(base), p(0.3, -0.26, 0.3));
    let door_r = b.bone("door.R", Some(base), p(-0.3, -0.26, 0.3));
    let n = 6;
    b.rigid_box(base, p(0.0, 0.0, 0.3), p(0.3, 0.25, 0.3), n);
    b.rigid_box(lid, p(0.0, 0.0, 0.62), p(0.31, 0.26, 0.02), n);
    b.rigid_box(door_l, p(0.15, -0.265, 0.3), p(0.145, 0.01, 0.28), n);
    b.rigid_box(door_r, p(-0.15, -0.265, 0.3), p(0.145, 0.01, 0.28), n);
    let mut clip = empty_clip(b.bone_count(), spec.frames);
    for t in 0..spec.frames {
        let ph = phase(t, spec.frames, &v);
        let open = 0.5 * (1.0 - ph.cos()) * v.amplitude;
        // Lid opens upward about its back hinge (−X lifts the front edge).
        clip.rotations[t][lid] = [-1.1 * open, 0.0, 0.0];
        // Doors swing outward about their vertical hinges, mirrored.
        clip.rotations[t][door_l] = [0.0, 0.0, 1.2 * open];
        clip.rotations[t][door_r] = [
            0.0,
            0.0,
            -1.2 * (0.5 * (1.0 - (ph + 0.8).cos()) * v.amplitude),
        ];
    }
    finish("hinged_box", b, clip)
}

/// Every procedural character for one seed.
pub fn all(seed: u64) -> Result<Vec<Character>> {
    Ok(vec![
        biped(seed)?,
        snake(seed)?,
        quadruped(seed)?,
        flyer(seed)?,
        hinged_box(seed)?,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_character_is_valid_deterministic_and_moves() {
        let chars = all(7).unwrap();
        for c in &chars {
            let n = c.mesh.vertex_count();
            assert_eq!(c.weights.vertex_count(), n, "{}", c.name);
            for row in c.weights.values.chunks(c.weights.k) {
                assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{}", c.name);
            }
            assert_eq!(c.frames.len(), FRAMES);
            let mut max_disp = 0.0f32;
            for f in &c.frames {
                assert_eq!(f.len(), n);
                assert!(f.iter().all(|p| p.is_finite()));
                for (a, b) in f.iter().zip(&c.mesh.positions) {
                    max_disp = max_disp.max((*a - *b).length());
                }
            }
            assert!(max_disp > 0.1, "{} barely moves: {max_disp}", c.name);
            // Frame-to-frame motion is continuous (no teleporting vertices).
            for w in c.frames.windows(2) {
                let step = w[0]
                    .iter()
                    .zip(&w[1])
                    .map(|(a, b)| (*a - *b).length())
                    .fold(0.0, f32::max);
                assert!(step < 0.35, "{} jumps {step}", c.name);
            }
            // Mirrored names pair up with mirrored heads.
            let heads = c.skeleton.rest_heads();
            for (i, name) in c.skeleton.names.iter().enumerate() {
                if let Some(stem) = name.strip_suffix(".L") {
                    let j = c.skeleton.index_of(&format!("{stem}.R")).unwrap();
                    let m = heads[j] * Vec3::new(-1.0, 1.0, 1.0);
                    assert!((heads[i] - m).length() < 1e-5, "{name}");
                    assert!(heads[i].x > 0.0, "{name} should be on +X");
                }
            }
        }
        let again = all(7).unwrap();
        for (a, b) in chars.iter().zip(&again) {
            assert_eq!(a.frames, b.frames);
            assert_eq!(a.mesh, b.mesh);
        }
        assert_ne!(biped(8).unwrap().mesh.positions, chars[0].mesh.positions);
    }

    #[test]
    fn spec_scales_mesh_detail_and_clip_length() {
        for name in ["biped", "snake", "quadruped", "flyer", "hinged_box"] {
            let base = character(name, &Spec::new(3)).unwrap().unwrap();
            let fine = character(
                name,
                &Spec {
                    seed: 3,
                    detail: 2.0,
                    frames: 30,
                },
            )
            .unwrap()
            .unwrap();
            let ratio = fine.mesh.vertex_count() as f32 / base.mesh.vertex_count() as f32;
            assert!(
                (3.0..5.0).contains(&ratio),
                "{name}: x{ratio} vertices at detail 2"
            );
            assert_eq!(fine.frames.len(), 30, "{name}");
            assert_eq!(
                fine.skeleton, base.skeleton,
                "{name}: detail must not change the skeleton"
            );
            // Detail 1 keeps the sizes the characters had before `Spec`
            // (bench/RESULTS.md's peer table lists them).
            let before = match name {
                "biped" => 3496,
                "snake" => 2322,
                "quadruped" => 2760,
                "flyer" => 1936,
                _ => 1176,
            };
            assert_eq!(base.mesh.vertex_count(), before, "{name}");
            assert_eq!(base.frames.len(), FRAMES, "{name}");
        }
        assert!(character("dragon", &Spec::new(0)).is_none());
    }

    #[test]
    fn biped_matches_the_brief() {
        let c = biped(1).unwrap();
        let n = c.mesh.vertex_count();
        assert!((2000..=5000).contains(&n), "{n} vertices");
        assert!((15..=20).contains(&c.skeleton.len()));
        let (lo, hi) = c.mesh.bounds();
        assert!(lo.z.abs() < 0.01, "feet at z = 0, got {}", lo.z);
        assert!(hi.z > 1.5);
        // Walks toward −Y.
        let last = c.clip.root_translation[FRAMES - 1];
        assert!(last[1] < -0.5);
        // Hinged box weights are 0/1.
        let h = hinged_box(1).unwrap();
        assert!(h.weights.values.iter().all(|w| *w == 0.0 || *w == 1.0));
        // Snake and quadruped sizes.
        assert!(snake(1).unwrap().skeleton.len() == 12);
        let q = quadruped(1).unwrap();
        assert!(q.skeleton.len() == 15);
        assert!(q.mesh.bounds().0.z.abs() < 1e-3, "quadruped feet at z = 0");
    }
}
