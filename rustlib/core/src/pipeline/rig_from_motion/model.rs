//! The articulated animation model of RfM Sec. 4.2-4.3, shared by the
//! warm-up (dense skeleton, Hard Concrete gates) and the refinement (pruned
//! bones, no gates).
//!
//! Skeleton: RfM stores one axis-angle rotation per edge on the edge's
//! parent node (Sec. 4.2). Here every edge `p -> c` is an FK bone whose head
//! is node `p`'s position, so its rotation turns node `c`'s subtree about
//! `p`; a root bone sits at the root node. Bone rest frames are aligned with
//! the normalised frame's axes (their orientation only matters for the
//! output, which is converted to Blender bone frames afterwards). Root
//! motion is SFG Eq. 8's factored transform `T0`; the root bone's own
//! rotation stays at identity so the two are not redundant.
//!
//! Skin: RfM Eq. 6 RBF weights over the K nearest dense nodes with learnable
//! radii; node `n` moves with the bone `node_bone[n]`.
//!
//! Gates (warm-up only): edge rotations are Eq. 10's mean pose plus the gated
//! residual, the gate of edge `p -> c` being node `p`'s (it articulates its
//! children).

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::loss::gates::{
    gate_residuals_backward, gate_residuals_forward, mirror_pairs, symmetry_loss, HardConcrete,
};
use crate::loss::motion::{gravity, ground_penetration, smooth_second_difference, CrossingBarrier};
use crate::skel::fk::{
    pose_backward_with_offsets, pose_forward, rest_head_grads, skinning_grad_to_bone_grad,
};
use crate::skel::lbs::{lbs_backward, lbs_forward, LbsInput};
use crate::skel::rbf::{rbf_weights_backward, rbf_weights_with_neighbours};
use crate::skel::{Affine, FkRig, Pose, Rotations, Skeleton, SparseWeights, V3};

/// One motion's frames inside the model.
#[derive(Debug, Clone)]
pub struct MotionSlot {
    /// First sample (frame) index of this motion.
    pub first: usize,
    pub frames: usize,
    /// Ground, gravity and smoothness apply (Eq. 7-8); off for swimming,
    /// flying and, by default, example motions.
    pub physics: bool,
}

/// Posed positions of one evaluation, as the rendered terms see them:
/// `flat[s * rows + v]` is vertex `v` of sample `s` (normalised units) for
/// `v < vertices`; the remaining rows of each sample are the dense nodes.
#[derive(Debug, Clone, Copy)]
pub struct PosedSamples<'a> {
    pub flat: &'a [V3<f32>],
    pub rows: usize,
    pub vertices: usize,
}

impl PosedSamples<'_> {
    /// The posed mesh vertices of sample `s` (all of them, in mesh order).
    pub fn sample(&self, s: usize) -> Result<&[V3<f32>]> {
        self.flat
            .get(s * self.rows..s * self.rows + self.vertices)
            .ok_or_else(|| Error::input(format!("posed sample {s} is out of range")))
    }
}

/// A data term computed from renders of the posed mesh (a video's
/// silhouettes and shading, or a video-diffusion score): it maps every
/// vertex of the samples it covers to a loss and returns d loss / d posed
/// vertex, which the model carries back through LBS, FK, gates and RBF.
pub trait ImageTerm: Send + Sync {
    /// `(value, [(sample, d value / d posed vertices of that sample)])`.
    /// `step_seed` fixes this step's random draws (frames, cameras, t);
    /// `soft` asks for the soft silhouette instead of the antialiased one.
    fn value_and_grad(
        &self,
        posed: &PosedSamples<'_>,
        step_seed: u64,
        soft: bool,
    ) -> Result<(f64, Vec<(usize, Vec<V3<f32>>)>)>;
}

/// What the data terms compare against.
#[derive(Clone, Copy)]
pub struct DataTarget<'a> {
    /// Example motion: target vertex positions per sample (normalised
    /// units), `vertices[sample][vertex]`; an empty entry means the sample
    /// has no vertex target (its motion comes from a video or a score).
    pub vertices: &'a [Vec<Vec3>],
    /// Rendered terms; when there is any, every evaluation poses all
    /// vertices (a render needs whole triangles).
    pub images: &'a [Box<dyn ImageTerm + 'a>],
    /// Seed of this step's draws inside the image terms.
    pub step_seed: u64,
    /// Whether silhouettes are soft this step (see [`ImageTerm`]).
    pub soft: bool,
}

impl<'a> DataTarget<'a> {
    /// Example motion only.
    pub fn vertices(vertices: &'a [Vec<Vec3>]) -> Self {
        Self {
            vertices,
            images: &[],
            step_seed: 0,
            soft: false,
        }
    }
}

/// Weights of the objective's terms (Eq. 15, Table S3) for one stage.
#[derive(Debug, Clone, Copy)]
pub struct Weights {
    pub data: f32,
    /// Weight of the rendered terms (each term carries its own relative
    /// weights from the config; this switches the group on or off).
    pub image: f32,
    pub smooth: f32,
    pub ground: f32,
    pub gravity: f32,
    pub crossing: f32,
    pub sparse: f32,
    pub sym: f32,
}

impl Weights {
    /// The data term alone at weight 1 (the mean squared vertex error).
    pub fn data_only() -> Self {
        Self {
            data: 1.0,
            image: 0.0,
            smooth: 0.0,
            ground: 0.0,
            gravity: 0.0,
            crossing: 0.0,
            sparse: 0.0,
            sym: 0.0,
        }
    }
}

/// How gates are drawn in one evaluation.
#[derive(Debug, Clone, Copy)]
pub enum GateMode {
    /// Eq. 2-3 with seeded uniform noise (training).
    Sampled(u64),
    /// The deterministic test-time gate.
    Deterministic,
}

/// The model's parameters and fixed structure.
#[derive(Debug, Clone)]
pub struct Model {
    pub rig: FkRig<f32>,
    pub bone_count: usize,
    /// Dense node positions at rest (RBF centres), normalised units.
    pub nodes: Vec<V3<f32>>,
    /// Bone that moves each node.
    pub node_bone: Vec<u32>,
    /// Per bone: the node whose gate scales its rotation (`None`: ungated).
    pub gate_of: Option<Vec<usize>>,
    pub hard_concrete: HardConcrete,
    pub motions: Vec<MotionSlot>,
    pub rbf_k: usize,
    /// Axis-angle per sample and bone, `(s * bone_count + b) * 3`.
    pub rotations: Vec<f32>,
    /// Per sample: root axis-angle then root translation.
    pub root: Vec<f32>,
    /// RBF radius per node.
    pub radii: Vec<f32>,
    /// Hard Concrete logit per node (empty when ungated).
    pub logits: Vec<f32>,
    /// Mirror partner of each node for Eq. 14.
    pub mirror: Vec<usize>,
    /// Eq. 9's barrier over the dense nodes (warm-up only).
    pub crossing: Option<CrossingBarrier<f32>>,
    /// Rest ground height (lowest rest vertex, normalised z).
    pub ground_z: f32,
    /// Spatial sparsity radius r of Eq. 12-13 (normalised units).
    pub sparsity_radius: f64,
    /// Eq. 6's K nearest nodes of every rest vertex (`v * rbf_k + m`): nodes
    /// do not move during optimisation, so the sets are computed once.
    pub neighbours: Vec<u32>,
    /// Per-vertex bone weights that replace Eq. 6's RBF skin (after a
    /// skin-weight solve, `skin_solve`); the radii then get no gradient.
    pub fixed_skin: Option<FixedSkin>,
    /// Learn the bones' rest heads (joint positions) too; `None` keeps
    /// them where post-processing put them, as the paper does.
    pub head_learning: Option<HeadLearning>,
}

/// Settings of learnt joint positions (ours, beyond RfM): the loss gains
/// `weight · Σ_b |h_b − anchor_b|²`, which holds joints the motion does not
/// pin (a joint whose two segments only slide along its axis) near where
/// they started; mirrored pairs stay mirror images across x = 0, and every
/// head stays inside `bounds` (a turn about a far pivot would otherwise
/// imitate a slide).
#[derive(Debug, Clone)]
pub struct HeadLearning {
    pub anchor: Vec<V3<f32>>,
    pub weight: f32,
    /// Bone pairs `(a, b)`, `a < b`, kept mirror images after every step.
    pub mirror_pairs: Vec<(usize, usize)>,
    /// Lowest and highest corner of the box the heads stay in.
    pub bounds: (V3<f32>, V3<f32>),
}

/// Bone weights per rest vertex: `slots` (bone, weight) pairs each,
/// `indices[v * slots + i]`, summing to 1 (unused slots weight 0).
#[derive(Debug, Clone)]
pub struct FixedSkin {
    pub slots: usize,
    pub indices: Vec<u32>,
    pub values: Vec<f32>,
}

impl FixedSkin {
    /// Packs per-vertex (bone, weight) lists into `slots` pairs each.
    /// Fails if a list is longer than `slots` or names a bone outside
    /// `bone_count`.
    pub fn from_lists(lists: &[Vec<(u32, f32)>], slots: usize, bone_count: usize) -> Result<Self> {
        let mut indices = vec![0u32; lists.len() * slots];
        let mut values = vec![0.0f32; lists.len() * slots];
        for (v, list) in lists.iter().enumerate() {
            if list.len() > slots || list.iter().any(|e| e.0 as usize >= bone_count) {
                return Err(Error::input(format!(
                    "skin of vertex {v}: {} influences (at most {slots}) on bones below {bone_count}",
                    list.len()
                )));
            }
            for (i, &(b, w)) in list.iter().enumerate() {
                indices[v * slots + i] = b;
                values[v * slots + i] = w;
            }
        }
        Ok(Self {
            slots,
            indices,
            values,
        })
    }

    /// Vertex `v`'s (bone, weight) pairs with non-zero weight.
    pub fn of_vertex(&self, v: usize) -> Vec<(u32, f32)> {
        let range = v * self.slots..(v + 1) * self.slots;
        self.indices[range.clone()]
            .iter()
            .zip(&self.values[range])
            .filter(|(_, &w)| w != 0.0)
            .map(|(&b, &w)| (b, w))
            .collect()
    }
}

/// Loss values of one evaluation (unweighted terms and the weighted total).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Breakdown {
    pub total: f64,
    pub data: f64,
    /// Rendered terms (video silhouette and shading; SDS surrogate).
    pub image: f64,
    pub smooth: f64,
    pub ground: f64,
    pub gravity: f64,
    pub crossing: f64,
    pub sparse: f64,
    pub sym: f64,
    /// The joint anchor of [`HeadLearning`] (unweighted sum).
    pub anchor: f64,
}

/// Gradients with the layout of the model's parameters.
#[derive(Debug, Clone)]
pub struct Grads {
    pub rotations: Vec<f32>,
    pub root: Vec<f32>,
    pub radii: Vec<f32>,
    pub logits: Vec<f32>,
    /// Per bone, `dL/dh` of its rest head (empty without head learning).
    pub heads: Vec<V3<f32>>,
}

/// A set of vertices evaluated in one step.
#[derive(Debug, Clone)]
pub struct Batch {
    pub vertex_ids: Vec<usize>,
}

impl Batch {
    /// All vertices when there are at most `size`, otherwise `size` distinct
    /// vertices drawn from `seed` (sorted, so evaluation order is fixed).
    pub fn draw(vertex_count: usize, size: usize, seed: u64) -> Self {
        if size == 0 || vertex_count <= size {
            return Self {
                vertex_ids: (0..vertex_count).collect(),
            };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ids: Vec<usize> = (0..vertex_count).collect();
        // Partial Fisher-Yates: the first `size` entries are a uniform sample.
        for i in 0..size {
            let j = rng.random_range(i..vertex_count);
            ids.swap(i, j);
        }
        ids.truncate(size);
        ids.sort_unstable();
        Self { vertex_ids: ids }
    }
}

/// Rows `ids` of a table with `k` entries per row, concatenated.
fn gather_rows<T: Copy>(table: &[T], ids: &[usize], k: usize) -> Vec<T> {
    ids.iter()
        .flat_map(|&i| table[i * k..(i + 1) * k].iter().copied())
        .collect()
}

fn v3(p: Vec3) -> V3<f32> {
    [p.x, p.y, p.z]
}

/// Builds the FK skeleton of a bone tree whose bone `b` has its head at
/// `heads[b]` and parent `parents[b]` (parents first), rest frames aligned
/// with the axes.
pub fn axis_aligned_skeleton(heads: &[Vec3], parents: &[Option<usize>]) -> Result<Skeleton> {
    let names = (0..heads.len()).map(|i| format!("b{i}")).collect();
    let rest = heads
        .iter()
        .map(|&h| glam::Mat4::from_translation(h))
        .collect();
    Skeleton::new(names, parents.to_vec(), rest)
}

impl Model {
    /// Number of samples (frames over all motions).
    pub fn sample_count(&self) -> usize {
        self.root.len() / 6
    }

    /// The bones' rest heads. The model's rest frames are axis-aligned
    /// ([`axis_aligned_skeleton`]), so head `h_b = −(A_b⁻¹).t`.
    pub fn heads(&self) -> Vec<V3<f32>> {
        self.rig
            .bone_from_armature_rest
            .iter()
            .map(|b| [-b.t[0], -b.t[1], -b.t[2]])
            .collect()
    }

    /// Moves the bones' rest heads (same tree, axis-aligned frames).
    pub fn set_heads(&mut self, heads: &[V3<f32>]) -> Result<()> {
        let heads: Vec<Vec3> = heads.iter().map(|h| Vec3::from_array(*h)).collect();
        let skeleton = axis_aligned_skeleton(&heads, &self.rig.parents)?;
        self.rig = FkRig::new(&skeleton)?;
        Ok(())
    }

    fn rotation_slices(&self) -> Vec<V3<f32>> {
        self.rotations
            .chunks(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect()
    }

    /// Evaluates the objective on `batch` and returns its value and gradient.
    ///
    /// Terms (Eq. 15): `w_data` times the mean squared vertex error (the
    /// example-motion data term that stands in for SDS), Eq. 8 smoothness,
    /// Eq. 7 ground and Eq. 8 gravity on motions with physics, Eq. 9's
    /// barrier averaged over `crossing_samples`, and on gated models Eq. 11
    /// sparsity and Eq. 14 symmetry.
    pub fn evaluate(
        &self,
        rest: &[Vec3],
        target: &DataTarget<'_>,
        batch: &Batch,
        weights: &Weights,
        gates: GateMode,
        crossing_samples: &[usize],
    ) -> Result<(Breakdown, Grads)> {
        let s_count = self.sample_count();
        let nb = self.bone_count;
        let nv = batch.vertex_ids.len();
        let nn = self.nodes.len();
        let rows = nv + nn;

        // --- Gates and gated rotations (Eq. 2-3, 10).
        let rot_raw = self.rotation_slices();
        let gate = match (&self.gate_of, gates) {
            (Some(_), GateMode::Sampled(seed)) => {
                Some(self.hard_concrete.sample::<f32>(&self.logits, seed)?)
            }
            (Some(_), GateMode::Deterministic) => {
                Some(self.hard_concrete.test_gate::<f32>(&self.logits)?)
            }
            (None, _) => None,
        };
        let rot_used = match (&self.gate_of, &gate) {
            (Some(gate_of), Some(g)) => gate_residuals_forward(&rot_raw, gate_of, &g.z)?,
            _ => rot_raw.clone(),
        };

        // --- Skin weights of the batch (Eq. 6, or the fixed skin) plus
        // one-hot node rows.
        let batch_rest: Vec<V3<f32>> = batch.vertex_ids.iter().map(|&i| v3(rest[i])).collect();
        let (k, mut indices, mut values, rbf) = match &self.fixed_skin {
            Some(fixed) => {
                let k = fixed.slots;
                if fixed.indices.len() != rest.len() * k {
                    return Err(Error::input(
                        "the model's fixed skin was built for another mesh",
                    ));
                }
                let indices = gather_rows(&fixed.indices, &batch.vertex_ids, k);
                let values = gather_rows(&fixed.values, &batch.vertex_ids, k);
                (k, indices, values, None)
            }
            None => {
                let k = self.rbf_k;
                let batch_neighbours = gather_rows(&self.neighbours, &batch.vertex_ids, k);
                let rbf = rbf_weights_with_neighbours(
                    &batch_rest,
                    &self.nodes,
                    &self.radii,
                    k,
                    &batch_neighbours,
                )?;
                let indices: Vec<u32> = rbf
                    .weights
                    .indices
                    .iter()
                    .map(|&n| self.node_bone[n as usize])
                    .collect();
                let values = rbf.weights.values.clone();
                (k, indices, values, Some(rbf))
            }
        };
        for n in 0..nn {
            for slot in 0..k {
                indices.push(self.node_bone[n]);
                values.push(if slot == 0 { 1.0 } else { 0.0 });
            }
        }
        let skin = SparseWeights::new(k, nb, indices, values)?;
        let mut lbs_rest = batch_rest.clone();
        lbs_rest.extend_from_slice(&self.nodes);

        // --- FK per sample.
        let lengths = self.rig.rest_lengths.clone();
        let tapes: Vec<_> = (0..s_count)
            .into_par_iter()
            .map(|s| {
                let r = &self.root[s * 6..s * 6 + 6];
                let pose = Pose {
                    rotations: Rotations::AxisAngle(rot_used[s * nb..(s + 1) * nb].to_vec()),
                    root_rotation: [r[0], r[1], r[2]],
                    root_translation: [r[3], r[4], r[5]],
                };
                pose_forward(&self.rig, &pose, &lengths)
            })
            .collect::<Result<Vec<_>>>()?;
        let (skinning, world_from_root) = crate::skel::lbs::stack_frames(&tapes);
        let input = LbsInput {
            rest: &lbs_rest,
            weights: &skin,
            skinning: &skinning,
            world_from_root: &world_from_root,
        };
        let posed = lbs_forward(&input)?;

        // --- Loss terms on posed positions.
        let mut d_posed = vec![[0.0f32; 3]; posed.len()];
        let mut out = Breakdown::default();
        let frames = target.vertices;
        if frames.len() != s_count {
            return Err(Error::input(format!(
                "{} target frames for {s_count} model samples",
                frames.len()
            )));
        }
        let with_targets = frames.iter().filter(|f| !f.is_empty()).count();
        if with_targets > 0 {
            let inv = 1.0 / (with_targets * nv).max(1) as f64;
            let g = (2.0 * inv) as f32 * weights.data;
            let mut sum = 0.0f64;
            for (s, frame) in frames.iter().enumerate() {
                if frame.is_empty() {
                    continue;
                }
                if frame.len() != rest.len() {
                    return Err(Error::input(format!(
                        "target sample {s} has {} vertices, the mesh {}",
                        frame.len(),
                        rest.len()
                    )));
                }
                for (j, &vid) in batch.vertex_ids.iter().enumerate() {
                    let p = posed[s * rows + j];
                    let t = frame[vid];
                    let d = [p[0] - t.x, p[1] - t.y, p[2] - t.z];
                    sum += (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64;
                    d_posed[s * rows + j] = [g * d[0], g * d[1], g * d[2]];
                }
            }
            out.data = sum * inv;
        }
        if !target.images.is_empty() && weights.image > 0.0 {
            let all_in_order =
                nv == rest.len() && batch.vertex_ids.iter().enumerate().all(|(j, &v)| j == v);
            if !all_in_order {
                return Err(Error::input(
                    "rendered data terms need every vertex in the batch, in mesh order",
                ));
            }
            let view = PosedSamples {
                flat: &posed,
                rows,
                vertices: nv,
            };
            for term in target.images {
                let (v, grads) = term.value_and_grad(&view, target.step_seed, target.soft)?;
                out.image += v;
                for (s, g) in grads {
                    if s >= s_count || g.len() != nv {
                        return Err(Error::numerical(format!(
                            "a rendered term returned a gradient for sample {s} with {} vertices",
                            g.len()
                        )));
                    }
                    for (j, gj) in g.iter().enumerate() {
                        let d = &mut d_posed[s * rows + j];
                        for c in 0..3 {
                            d[c] += weights.image * gj[c];
                        }
                    }
                }
            }
        }
        for m in &self.motions {
            if !m.physics || nv == 0 {
                continue;
            }
            let gather = |shift_z: f32| -> Vec<V3<f32>> {
                (0..m.frames)
                    .flat_map(|f| {
                        let s = m.first + f;
                        (0..nv).map(move |j| (s, j))
                    })
                    .map(|(s, j)| {
                        let p = posed[s * rows + j];
                        [p[0], p[1], p[2] - shift_z]
                    })
                    .collect()
            };
            let pts = gather(self.ground_z);
            let mut add = |g: &[V3<f32>], w: f32| {
                for (idx, gi) in g.iter().enumerate() {
                    let (f, j) = (idx / nv, idx % nv);
                    let d = &mut d_posed[(m.first + f) * rows + j];
                    for c in 0..3 {
                        d[c] += w * gi[c];
                    }
                }
            };
            if m.frames >= 3 && weights.smooth > 0.0 {
                let (v, g) = smooth_second_difference(&pts, nv)?;
                out.smooth += v as f64;
                add(&g, weights.smooth);
            }
            if weights.ground > 0.0 {
                let (v, g) = ground_penetration(&pts)?;
                out.ground += v as f64;
                add(&g, weights.ground);
            }
            if weights.gravity > 0.0 {
                let (v, g) = gravity(&pts)?;
                out.gravity += v as f64;
                add(&g, weights.gravity);
            }
        }
        if let (Some(barrier), true) = (&self.crossing, weights.crossing > 0.0) {
            let frames: Vec<usize> = crossing_samples
                .iter()
                .copied()
                .filter(|&s| s < s_count)
                .collect();
            if !frames.is_empty() {
                let inv = 1.0 / frames.len() as f32;
                for &s in &frames {
                    let nodes_posed = &posed[s * rows + nv..(s + 1) * rows];
                    let (v, g) = barrier.value_and_grad(nodes_posed)?;
                    out.crossing += (v * inv) as f64;
                    for (n, gn) in g.iter().enumerate() {
                        let d = &mut d_posed[s * rows + nv + n];
                        for c in 0..3 {
                            d[c] += weights.crossing * inv * gn[c];
                        }
                    }
                }
            }
        }

        // --- Backward through LBS, FK, gates and RBF.
        let lg = lbs_backward(&input, &d_posed)?;
        let learn_heads = self.head_learning.is_some();
        type SampleGrad = (Vec<V3<f32>>, [f32; 6], Vec<V3<f32>>);
        let per_sample: Vec<SampleGrad> = (0..s_count)
            .into_par_iter()
            .map(|s| {
                let d_skin = &lg.skinning[s * nb..(s + 1) * nb];
                let mut d_g = vec![Affine::<f32>::zero(); nb];
                skinning_grad_to_bone_grad(&self.rig, d_skin, &mut d_g);
                let (pg, fk) =
                    pose_backward_with_offsets(&self.rig, &tapes[s], &d_g, &lg.world_from_root[s]);
                let d_heads = if learn_heads {
                    rest_head_grads(&self.rig, &tapes[s].fk, &lengths, &fk.offsets, d_skin)
                } else {
                    Vec::new()
                };
                let rot = match pg.rotations {
                    Rotations::AxisAngle(v) => v,
                    Rotations::Quaternion(_) => vec![[0.0; 3]; nb],
                };
                let r = pg.root_rotation;
                let t = pg.root_translation;
                (rot, [r[0], r[1], r[2], t[0], t[1], t[2]], d_heads)
            })
            .collect();
        let mut d_rot_used: Vec<V3<f32>> = Vec::with_capacity(s_count * nb);
        let mut d_root = Vec::with_capacity(s_count * 6);
        let mut d_heads = vec![[0.0f32; 3]; if learn_heads { nb } else { 0 }];
        // Summed in sample order, so the result does not depend on threads.
        for (rot, root, heads) in per_sample {
            d_rot_used.extend(rot);
            d_root.extend(root);
            for (d, h) in d_heads.iter_mut().zip(heads) {
                for c in 0..3 {
                    d[c] += h[c];
                }
            }
        }
        if let Some(hl) = &self.head_learning {
            let heads = self.heads();
            if hl.anchor.len() != nb {
                return Err(Error::input("the joint anchors were set for another rig"));
            }
            for ((d, h), a) in d_heads.iter_mut().zip(&heads).zip(&hl.anchor) {
                for c in 0..3 {
                    let e = h[c] - a[c];
                    out.anchor += (e * e) as f64;
                    d[c] += 2.0 * hl.weight * e;
                }
            }
        }
        let (d_rot_raw, d_logits) = match (&self.gate_of, &gate) {
            (Some(gate_of), Some(g)) => {
                let (dr, dz) = gate_residuals_backward(&rot_raw, gate_of, &g.z, &d_rot_used)?;
                let dl: Vec<f32> = dz.iter().zip(&g.dz_dx).map(|(a, b)| a * b).collect();
                (dr, dl)
            }
            _ => (d_rot_used, Vec::new()),
        };
        let mut d_rotations: Vec<f32> = d_rot_raw.iter().flat_map(|v| v.iter().copied()).collect();
        // The root bone's own rotation is fixed: T0 carries root motion.
        for s in 0..s_count {
            for b in 0..nb {
                if self.rig.parents[b].is_none() {
                    d_rotations[(s * nb + b) * 3..(s * nb + b) * 3 + 3].fill(0.0);
                }
            }
        }
        let d_radii = match &rbf {
            Some(rbf) => {
                let d_w_batch = &lg.weights[..nv * k];
                rbf_weights_backward(&batch_rest, &self.nodes, &self.radii, rbf, d_w_batch)?.radii
            }
            None => vec![0.0; self.radii.len()],
        };

        // --- Gate regularisers (Eq. 11-14).
        let mut d_logits = d_logits;
        if self.gate_of.is_some() {
            if weights.sparse > 0.0 {
                let (v, dx, _) = self.hard_concrete.sparse_loss(
                    &self.logits,
                    &self.nodes,
                    self.sparsity_radius,
                )?;
                out.sparse = v as f64;
                for (d, g) in d_logits.iter_mut().zip(dx) {
                    *d += weights.sparse * g;
                }
            }
            if weights.sym > 0.0 {
                let (v, g) = symmetry_loss(&self.logits, &self.mirror)?;
                out.sym = v as f64;
                for (d, gi) in d_logits.iter_mut().zip(g) {
                    *d += weights.sym * gi;
                }
            }
        }
        out.total = weights.data as f64 * out.data
            + weights.image as f64 * out.image
            + weights.smooth as f64 * out.smooth
            + weights.ground as f64 * out.ground
            + weights.gravity as f64 * out.gravity
            + weights.crossing as f64 * out.crossing
            + weights.sparse as f64 * out.sparse
            + weights.sym as f64 * out.sym
            + self.head_learning.as_ref().map_or(0.0, |h| h.weight as f64) * out.anchor;
        Ok((
            out,
            Grads {
                rotations: d_rotations,
                root: d_root,
                radii: d_radii,
                logits: d_logits,
                heads: d_heads,
            },
        ))
    }

    /// Skinning matrices of every bone for every sample (world from rest,
    /// `T0` folded in), with the gates in `gates`.
    pub fn world_skinning(&self, gates: GateMode) -> Result<Vec<Affine<f32>>> {
        let nb = self.bone_count;
        let rot_raw = self.rotation_slices();
        let rot_used = match &self.gate_of {
            Some(gate_of) => {
                let g = match gates {
                    GateMode::Sampled(seed) => {
                        self.hard_concrete.sample::<f32>(&self.logits, seed)?
                    }
                    GateMode::Deterministic => self.hard_concrete.test_gate::<f32>(&self.logits)?,
                };
                gate_residuals_forward(&rot_raw, gate_of, &g.z)?
            }
            None => rot_raw,
        };
        let lengths = self.rig.rest_lengths.clone();
        let mut out = Vec::with_capacity(self.sample_count() * nb);
        for s in 0..self.sample_count() {
            let r = &self.root[s * 6..s * 6 + 6];
            let pose = Pose {
                rotations: Rotations::AxisAngle(rot_used[s * nb..(s + 1) * nb].to_vec()),
                root_rotation: [r[0], r[1], r[2]],
                root_translation: [r[3], r[4], r[5]],
            };
            let tape = pose_forward(&self.rig, &pose, &lengths)?;
            for m in &tape.fk.skinning {
                out.push(tape.world_from_root.compose(m));
            }
        }
        Ok(out)
    }

    /// Every rest vertex posed for every sample (LBS with the Eq. 6 RBF
    /// weights and [`Model::world_skinning`]), `[sample][vertex]`.
    pub fn posed_vertices(&self, rest: &[Vec3], gates: GateMode) -> Result<Vec<Vec<V3<f32>>>> {
        let nb = self.bone_count;
        let rest3: Vec<V3<f32>> = rest.iter().map(|&p| v3(p)).collect();
        let skin = self.bone_weights(rest)?;
        let world = self.world_skinning(gates)?;
        Ok((0..self.sample_count())
            .into_par_iter()
            .map(|s| {
                let m = &world[s * nb..(s + 1) * nb];
                rest3
                    .iter()
                    .zip(&skin)
                    .map(|(&p, per_bone)| {
                        let mut acc = [0.0f32; 3];
                        for &(b, w) in per_bone {
                            let q = m[b as usize].apply(p);
                            for c in 0..3 {
                                acc[c] += w * q[c];
                            }
                        }
                        acc
                    })
                    .collect()
            })
            .collect())
    }

    /// Per rest vertex, its skin weight on each bone: the Eq. 6 RBF
    /// weights of its nearest dense nodes summed by the bone each node
    /// moves with (Sec. 4.3's post-process), as (bone, weight) pairs in
    /// order of first appearance; or the fixed skin where there is one.
    pub fn bone_weights(&self, rest: &[Vec3]) -> Result<Vec<Vec<(u32, f32)>>> {
        if let Some(fixed) = &self.fixed_skin {
            if fixed.indices.len() != rest.len() * fixed.slots {
                return Err(Error::input(
                    "the model's fixed skin was built for another mesh",
                ));
            }
            return Ok((0..rest.len()).map(|v| fixed.of_vertex(v)).collect());
        }
        let rest3: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
        let k = self.rbf_k;
        if self.neighbours.len() != rest.len() * k {
            return Err(Error::input(
                "the model's neighbour sets were built for another mesh",
            ));
        }
        let rbf =
            rbf_weights_with_neighbours(&rest3, &self.nodes, &self.radii, k, &self.neighbours)?;
        Ok((0..rest.len())
            .map(|v| {
                let mut per_bone: Vec<(u32, f32)> = Vec::with_capacity(k);
                for slot in 0..k {
                    let b = self.node_bone[rbf.weights.indices[v * k + slot] as usize];
                    let w = rbf.weights.values[v * k + slot];
                    match per_bone.iter_mut().find(|e| e.0 == b) {
                        Some(e) => e.1 += w,
                        None => per_bone.push((b, w)),
                    }
                }
                per_bone
            })
            .collect())
    }

    /// Per rest vertex, the bones of its `nearest` dense nodes and those
    /// bones' parents, without repeats (candidates of a skin-weight solve).
    pub fn candidate_bones(&self, rest: &[Vec3], nearest: usize) -> Result<Vec<Vec<u32>>> {
        if self.nodes.is_empty() {
            return Err(Error::input("the model has no dense nodes"));
        }
        let rest3: Vec<V3<f32>> = rest.iter().map(|&p| v3(p)).collect();
        let k = nearest.clamp(1, self.nodes.len());
        let near = crate::skel::rbf::rbf_neighbours(&rest3, &self.nodes, k)?;
        Ok(near
            .chunks(k)
            .map(|nodes| {
                let mut bones: Vec<u32> = Vec::with_capacity(2 * k);
                for &n in nodes {
                    let b = self.node_bone[n as usize];
                    let parent = self.rig.parents[b as usize].map(|p| p as u32);
                    for c in std::iter::once(b).chain(parent) {
                        if !bones.contains(&c) {
                            bones.push(c);
                        }
                    }
                }
                bones
            })
            .collect())
    }

    /// Mirror partners from the node positions (Eq. 14).
    pub fn refresh_mirror(&mut self) {
        self.mirror = mirror_pairs(&self.nodes);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A three-node chain with a gated dense model, 12 vertices, 4 frames.
    fn tiny() -> (Model, Vec<Vec3>, Vec<Vec<Vec3>>) {
        let heads = vec![Vec3::ZERO, Vec3::ZERO, Vec3::Z * 0.3];
        let parents = vec![None, Some(0), Some(1)];
        let skeleton = axis_aligned_skeleton(&heads, &parents).unwrap();
        let nodes: Vec<V3<f32>> = vec![[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.0, 0.0, 0.6]];
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let rest: Vec<Vec3> = (0..12)
            .map(|i| {
                Vec3::new(
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    0.05 * i as f32,
                )
            })
            .collect();
        let frames: Vec<Vec<Vec3>> = (0..4)
            .map(|_| {
                rest.iter()
                    .map(|p| *p + Vec3::new(rng.random_range(-0.05..0.05), 0.02, 0.0))
                    .collect()
            })
            .collect();
        let rest3: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
        let neighbours = crate::skel::rbf::rbf_neighbours(&rest3, &nodes, 2).unwrap();
        let model = Model {
            rig: FkRig::new(&skeleton).unwrap(),
            bone_count: 3,
            nodes: nodes.clone(),
            node_bone: vec![0, 1, 2],
            gate_of: Some(vec![0, 0, 1]),
            hard_concrete: HardConcrete::default(),
            motions: vec![MotionSlot {
                first: 0,
                frames: 4,
                physics: true,
            }],
            rbf_k: 2,
            rotations: (0..4 * 3 * 3)
                .map(|_| rng.random_range(-0.3..0.3))
                .collect(),
            root: (0..4 * 6).map(|_| rng.random_range(-0.1..0.1)).collect(),
            radii: vec![0.2, 0.25, 0.3],
            logits: vec![0.3, -0.2, 0.1],
            mirror: vec![0, 1, 2],
            crossing: None,
            ground_z: -1.0,
            sparsity_radius: 0.1,
            neighbours,
            fixed_skin: None,
            head_learning: None,
        };
        (model, rest, frames)
    }

    /// The composed objective's hand-chained gradient (LBS, FK, gates, RBF,
    /// smoothness, gravity, sparsity) against central differences in f32.
    #[test]
    fn evaluate_gradient_matches_central_differences() {
        let (model, rest, frames) = tiny();
        let batch = Batch {
            vertex_ids: (0..rest.len()).collect(),
        };
        let w = Weights {
            data: 1.0,
            image: 0.0,
            smooth: 0.1,
            ground: 0.0,
            gravity: 0.05,
            crossing: 0.0,
            sparse: 0.5,
            sym: 0.0,
        };
        let target = DataTarget::vertices(&frames);
        let value = |m: &Model| {
            m.evaluate(&rest, &target, &batch, &w, GateMode::Deterministic, &[])
                .unwrap()
                .0
                .total
        };
        let (_, g) = model
            .evaluate(&rest, &target, &batch, &w, GateMode::Deterministic, &[])
            .unwrap();
        // The checks below must not pass vacuously.
        for (what, v) in [
            ("rotations", &g.rotations),
            ("root", &g.root),
            ("radii", &g.radii),
            ("logits", &g.logits),
        ] {
            let peak = v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(
                peak > 1e-3,
                "{what} gradient is ~0 ({peak}); the test would prove nothing"
            );
        }
        let h = 2e-3f32;
        let check = |analytic: f32, plus: f64, minus: f64, what: &str| {
            let numeric = ((plus - minus) / (2.0 * h as f64)) as f32;
            let tol = 0.03 * analytic.abs().max(numeric.abs()) + 2e-4;
            assert!(
                (analytic - numeric).abs() <= tol,
                "{what}: analytic {analytic} numeric {numeric}"
            );
        };
        // Non-root rotations (the root bone's own rotation is fixed, grad 0).
        for i in [3 * 3 + 3 + 1, 2 * 9 + 6 + 2, 3 * 9 + 3] {
            let (mut a, mut b) = (model.clone(), model.clone());
            a.rotations[i] += h;
            b.rotations[i] -= h;
            check(
                g.rotations[i],
                value(&a),
                value(&b),
                &format!("rotation {i}"),
            );
        }
        assert_eq!(&g.rotations[0..3], &[0.0, 0.0, 0.0]);
        for i in [0, 4, 11, 23] {
            let (mut a, mut b) = (model.clone(), model.clone());
            a.root[i] += h;
            b.root[i] -= h;
            check(g.root[i], value(&a), value(&b), &format!("root {i}"));
        }
        for i in 0..3 {
            let (mut a, mut b) = (model.clone(), model.clone());
            a.radii[i] += h;
            b.radii[i] -= h;
            check(g.radii[i], value(&a), value(&b), &format!("radius {i}"));
            let (mut a, mut b) = (model.clone(), model.clone());
            a.logits[i] += h;
            b.logits[i] -= h;
            check(g.logits[i], value(&a), value(&b), &format!("logit {i}"));
        }
    }

    /// With a fixed skin (after a skin solve) the weights come from it, the
    /// radii get no gradient, and the rotation and root gradients still
    /// match central differences.
    #[test]
    fn fixed_skin_gradient_matches_central_differences() {
        let (mut model, rest, frames) = tiny();
        model.gate_of = None;
        model.logits.clear();
        let lists: Vec<Vec<(u32, f32)>> = (0..rest.len())
            .map(|v| match v % 3 {
                0 => vec![(1, 1.0)],
                1 => vec![(1, 0.6), (2, 0.4)],
                _ => vec![(2, 0.5), (0, 0.25), (1, 0.25)],
            })
            .collect();
        model.fixed_skin = Some(FixedSkin::from_lists(&lists, 4, 3).unwrap());
        assert_eq!(model.bone_weights(&rest).unwrap(), lists);
        let batch = Batch {
            vertex_ids: (0..rest.len()).step_by(2).collect(),
        };
        let w = Weights::data_only();
        let target = DataTarget::vertices(&frames);
        let value = |m: &Model| {
            m.evaluate(&rest, &target, &batch, &w, GateMode::Deterministic, &[])
                .unwrap()
                .0
                .total
        };
        let (_, g) = model
            .evaluate(&rest, &target, &batch, &w, GateMode::Deterministic, &[])
            .unwrap();
        assert!(g.radii.iter().all(|&r| r == 0.0));
        let h = 2e-3f32;
        let mut checked = 0;
        for (i, is_rotation) in [
            (3 * 3 + 3 + 1, true),
            (2 * 9 + 6 + 2, true),
            (4, false),
            (17, false),
        ] {
            let (mut a, mut b) = (model.clone(), model.clone());
            let (ga, plus, minus) = if is_rotation {
                a.rotations[i] += h;
                b.rotations[i] -= h;
                (g.rotations[i], value(&a), value(&b))
            } else {
                a.root[i] += h;
                b.root[i] -= h;
                (g.root[i], value(&a), value(&b))
            };
            let numeric = ((plus - minus) / (2.0 * h as f64)) as f32;
            assert!(
                ga.abs() > 1e-4,
                "gradient {i} is ~0; the check would prove nothing"
            );
            assert!(
                (ga - numeric).abs() <= 0.03 * ga.abs().max(numeric.abs()) + 2e-4,
                "{i}: analytic {ga} numeric {numeric}"
            );
            checked += 1;
        }
        assert_eq!(checked, 4);
        // A skin naming a bone the rig does not have is refused.
        assert!(FixedSkin::from_lists(&[vec![(3, 1.0)]], 4, 3).is_err());
        assert!(FixedSkin::from_lists(&[vec![(0, 0.5), (1, 0.5)]], 1, 3).is_err());
    }

    /// With head learning on, the rest heads' gradient (FK's offsets and
    /// binds, plus the anchor) matches central differences of the
    /// objective with the rig rebuilt around the moved heads.
    #[test]
    fn head_gradient_matches_central_differences() {
        let (mut model, rest, frames) = tiny();
        model.gate_of = None;
        model.logits.clear();
        let anchor: Vec<V3<f32>> = model
            .heads()
            .iter()
            .map(|h| [h[0] + 0.01, h[1] - 0.02, h[2] + 0.005])
            .collect();
        model.head_learning = Some(HeadLearning {
            anchor,
            weight: 0.5,
            mirror_pairs: Vec::new(),
            bounds: ([-10.0; 3], [10.0; 3]),
        });
        // Move the heads off the nodes so every path is exercised.
        let moved: Vec<V3<f32>> = model
            .heads()
            .iter()
            .enumerate()
            .map(|(b, h)| [h[0] + 0.03 * b as f32, h[1] - 0.02, h[2] + 0.01 * b as f32])
            .collect();
        model.set_heads(&moved).unwrap();
        let batch = Batch {
            vertex_ids: (0..rest.len()).collect(),
        };
        let w = Weights {
            data: 1.0,
            image: 0.0,
            smooth: 0.1,
            ground: 0.0,
            gravity: 0.05,
            crossing: 0.0,
            sparse: 0.0,
            sym: 0.0,
        };
        let target = DataTarget::vertices(&frames);
        let value = |m: &Model| {
            m.evaluate(&rest, &target, &batch, &w, GateMode::Deterministic, &[])
                .unwrap()
                .0
                .total
        };
        let (b, g) = model
            .evaluate(&rest, &target, &batch, &w, GateMode::Deterministic, &[])
            .unwrap();
        assert!(b.anchor > 0.0);
        assert_eq!(g.heads.len(), model.bone_count);
        let h = 1e-3f32;
        let mut largest = 0.0f32;
        for bone in 0..model.bone_count {
            for c in 0..3 {
                let (mut a, mut m) = (model.clone(), model.clone());
                let mut up = model.heads();
                up[bone][c] += h;
                a.set_heads(&up).unwrap();
                let mut down = model.heads();
                down[bone][c] -= h;
                m.set_heads(&down).unwrap();
                let numeric = ((value(&a) - value(&m)) / (2.0 * h as f64)) as f32;
                let analytic = g.heads[bone][c];
                largest = largest.max(analytic.abs());
                assert!(
                    (analytic - numeric).abs() <= 0.03 * analytic.abs().max(numeric.abs()) + 3e-4,
                    "head {bone} axis {c}: analytic {analytic} numeric {numeric}"
                );
            }
        }
        assert!(
            largest > 1e-2,
            "head gradients ~0 ({largest}); the check proves nothing"
        );
    }
}
