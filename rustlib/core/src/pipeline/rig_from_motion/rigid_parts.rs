//! Rigid parts by motion (ours, beyond RfM): a second joint source for
//! objects made of rigid parts that turn about hinges on their surface or
//! slide (a cabinet's lid and doors), where the medial skeleton has no joint.
//!
//! 1. Segmentation: the rigid-bone clustering that initialises skinning
//!    decomposition (Le and Deng 2012, "Smooth Skinning Decomposition with
//!    Rigid Bones", Sec. 4.2): start from one part; repeatedly seed a new
//!    part at the vertex the current parts explain worst (with its nearest
//!    neighbours), then alternate Horn rigid fits per part and frame with
//!    reassigning each vertex to the part whose motion predicts its
//!    trajectory best, until the parts explain the motion to a tolerance or
//!    a new part stops helping.
//! 2. Hierarchy: parts that touch at rest are joined where their motions
//!    meet ([`super::pivots::solve_pivot`], O'Brien et al. 2000); a minimum
//!    spanning tree over those joints' residuals, from the largest part,
//!    gives the bone tree. Parts that touch nothing hang from the nearest
//!    part.
//! 3. Skin: one bone per part with weight 1 on its vertices (rigid parts),
//!    each bone moving with its part's fitted motion.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::pivots::{solve_pivot, Rigid, BOUND};
use super::rigid_fit::fit_rigid;
use crate::error::{Error, Result};
use crate::job::Job;
use crate::mesh::KdTree;

/// Vertices seeding a new part (the worst-explained vertex and its nearest
/// neighbours at rest): enough for a well-posed rigid fit.
const SEED_SIZE: usize = 16;

/// Alternations of fitting and reassignment per new part.
const LLOYD_ITERATIONS: usize = 12;

/// A new part must lower the RMSE by at least this fraction to be kept.
const MIN_GAIN: f64 = 0.02;

/// Neighbours per vertex searched for parts touching at rest.
const TOUCH_NEIGHBOURS: usize = 8;

/// Rigid parts explaining an example motion.
#[derive(Debug, Clone)]
pub struct Segmentation {
    /// Part of every vertex, `0..parts`.
    pub part_of: Vec<u32>,
    pub parts: usize,
    /// Per sample and part, the part's rigid motion (rest -> sample).
    pub motions: Vec<Vec<Rigid>>,
    /// RMS vertex error of the parts' motions over all samples (units of
    /// the input).
    pub rmse: f64,
}

/// Segments `rest` into at most `max_parts` rigid parts by the motion to
/// `frames` (every frame: one position per rest vertex), stopping once the
/// RMS error is at most `tolerance` (module docs, step 1). Deterministic:
/// ties go to the lower vertex or part index, sums run in vertex order.
pub fn segment(
    rest: &[Vec3],
    frames: &[Vec<Vec3>],
    max_parts: usize,
    tolerance: f64,
    job: &Job,
) -> Result<Segmentation> {
    let n = rest.len();
    if n < SEED_SIZE || frames.is_empty() || frames.iter().any(|f| f.len() != n) {
        return Err(Error::input(format!(
            "rigid parts need at least {SEED_SIZE} vertices and frames with one position per vertex"
        )));
    }
    let tree = KdTree::build(rest)?;
    let mut best = lloyd(rest, frames, vec![0; n])?;
    while best.rmse > tolerance && best.parts < max_parts.max(1) {
        job.checkpoint()?;
        job.set_fraction(best.parts as f32 / max_parts.max(1) as f32);
        let worst = (0..n)
            .max_by(|&a, &b| best.errors[a].total_cmp(&best.errors[b]).then(b.cmp(&a)))
            .unwrap_or(0);
        let seed = tree.knn(&[rest[worst]], SEED_SIZE)?;
        let mut part_of = best.seg.part_of.clone();
        for &v in seed.of(0) {
            part_of[v as usize] = best.parts as u32;
        }
        let trial = lloyd(rest, frames, part_of)?;
        if trial.rmse > best.rmse * (1.0 - MIN_GAIN) {
            break;
        }
        best = trial;
    }
    Ok(best.seg)
}

struct Fitted {
    seg: Segmentation,
    parts: usize,
    rmse: f64,
    /// Per vertex, its summed squared error over the samples.
    errors: Vec<f64>,
}

/// Alternates rigid fits and reassignment from `part_of` (labels
/// `0..max+1`), dropping parts left with too few vertices for a fit.
fn lloyd(rest: &[Vec3], frames: &[Vec<Vec3>], mut part_of: Vec<u32>) -> Result<Fitted> {
    let n = rest.len();
    let samples = frames.len();
    // A few passes beyond the limit let parts left too small for a fit
    // empty out before the result is taken.
    for iteration in 0..LLOYD_ITERATIONS + 4 {
        let parts = compact(&mut part_of);
        let motions = fit_parts(rest, frames, &part_of, parts)?;
        let usable: Vec<bool> = (0..parts)
            .map(|j| motions.iter().all(|m| m[j].is_some()))
            .collect();
        let transforms: Vec<Vec<(Mat3, Vec3)>> = motions
            .iter()
            .map(|m| {
                m.iter()
                    .map(|r| {
                        r.map_or((Mat3::IDENTITY, Vec3::ZERO), |(q, t)| {
                            (Mat3::from_quat(q), t)
                        })
                    })
                    .collect()
            })
            .collect();
        let cost = |v: usize, j: usize| -> f64 {
            (0..samples)
                .map(|s| {
                    let (m, t) = transforms[s][j];
                    (m * rest[v] + t - frames[s][v]).length_squared() as f64
                })
                .sum()
        };
        let assigned: Vec<(u32, f64)> = (0..n)
            .into_par_iter()
            .map(|v| {
                let mut best = (part_of[v], f64::INFINITY);
                for j in (0..parts).filter(|&j| usable[j]) {
                    let c = cost(v, j);
                    if c < best.1 {
                        best = (j as u32, c);
                    }
                }
                best
            })
            .collect();
        let next: Vec<u32> = assigned.iter().map(|a| a.0).collect();
        let settled = next == part_of || iteration >= LLOYD_ITERATIONS;
        if settled && usable.iter().all(|&u| u) {
            // The motions were fitted to `part_of`; score them on it.
            let errors: Vec<f64> = (0..n)
                .into_par_iter()
                .map(|v| cost(v, part_of[v] as usize))
                .collect();
            let rmse = (errors.iter().sum::<f64>() / (n * samples) as f64).sqrt();
            let motions: Vec<Vec<Rigid>> = motions
                .into_iter()
                .map(|m| m.into_iter().flatten().collect())
                .collect();
            return Ok(Fitted {
                seg: Segmentation {
                    part_of,
                    parts,
                    motions,
                    rmse,
                },
                parts,
                rmse,
                errors,
            });
        }
        part_of = next;
    }
    Err(Error::numerical("rigid segmentation did not finish"))
}

/// Relabels parts to `0..count` in order of first appearance of their
/// lowest label, dropping empty ones; returns the count.
fn compact(part_of: &mut [u32]) -> usize {
    let max = part_of.iter().copied().max().unwrap_or(0) as usize;
    let mut used = vec![false; max + 1];
    for &p in part_of.iter() {
        used[p as usize] = true;
    }
    let mut map = vec![u32::MAX; max + 1];
    let mut next = 0u32;
    for (label, u) in used.iter().enumerate() {
        if *u {
            map[label] = next;
            next += 1;
        }
    }
    for p in part_of.iter_mut() {
        *p = map[*p as usize];
    }
    next as usize
}

/// Horn rigid fit of every part in every sample; `None` for parts with
/// fewer than three vertices.
fn fit_parts(
    rest: &[Vec3],
    frames: &[Vec<Vec3>],
    part_of: &[u32],
    parts: usize,
) -> Result<Vec<Vec<Option<Rigid>>>> {
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); parts];
    for (v, &p) in part_of.iter().enumerate() {
        members[p as usize].push(v);
    }
    Ok(frames
        .par_iter()
        .map(|frame| {
            members
                .iter()
                .map(|m| {
                    if m.len() < 3 {
                        return None;
                    }
                    let a: Vec<Vec3> = m.iter().map(|&v| rest[v]).collect();
                    let b: Vec<Vec3> = m.iter().map(|&v| frame[v]).collect();
                    fit_rigid(&a, &b, &vec![1.0; m.len()])
                })
                .collect()
        })
        .collect())
}

/// A bone tree over the parts (module docs, step 2), parents first: bone
/// `i` is part `part[i]`.
#[derive(Debug, Clone)]
pub struct PartTree {
    pub part: Vec<usize>,
    pub parents: Vec<Option<usize>>,
    pub heads: Vec<Vec3>,
    pub tails: Vec<Vec3>,
}

/// The bone tree of a segmentation of `rest`. Roots at the part with the
/// largest rest extent; a child's head is its joint with its parent, its
/// tail its part's centroid (or `min_length` above the head when those
/// coincide); the root bone runs `min_length` up from its part's centroid.
pub fn part_tree(rest: &[Vec3], seg: &Segmentation, min_length: f32) -> Result<PartTree> {
    let parts = seg.parts;
    let mut lo = vec![Vec3::splat(f32::INFINITY); parts];
    let mut hi = vec![Vec3::splat(f32::NEG_INFINITY); parts];
    let mut sum = vec![Vec3::ZERO; parts];
    let mut count = vec![0usize; parts];
    for (v, &p) in seg.part_of.iter().enumerate() {
        let p = p as usize;
        lo[p] = lo[p].min(rest[v]);
        hi[p] = hi[p].max(rest[v]);
        sum[p] += rest[v];
        count[p] += 1;
    }
    let centroid: Vec<Vec3> = (0..parts)
        .map(|p| sum[p] / count[p].max(1) as f32)
        .collect();
    let root = (0..parts)
        .max_by(|&a, &b| {
            (hi[a] - lo[a])
                .length()
                .total_cmp(&(hi[b] - lo[b]).length())
                .then(b.cmp(&a))
        })
        .ok_or_else(|| Error::input("no parts to build a tree from"))?;
    // Touching parts: the closest rest pair across each boundary.
    let k = TOUCH_NEIGHBOURS.min(rest.len());
    let near = KdTree::build(rest)?.knn(rest, k)?;
    let mut touch: std::collections::BTreeMap<(usize, usize), (f32, Vec3)> = Default::default();
    for v in 0..rest.len() {
        for (slot, &u) in near.of(v).iter().enumerate() {
            let (pv, pu) = (seg.part_of[v] as usize, seg.part_of[u as usize] as usize);
            if pv == pu {
                continue;
            }
            let key = (pv.min(pu), pv.max(pu));
            let d2 = near.distances_sq[v * k + slot];
            let mid = (rest[v] + rest[u as usize]) * 0.5;
            let e = touch.entry(key).or_insert((f32::INFINITY, mid));
            if d2 < e.0 {
                *e = (d2, mid);
            }
        }
    }
    let track =
        |p: usize| -> Vec<Option<Rigid>> { seg.motions.iter().map(|m| Some(m[p])).collect() };
    // A joint outside the normalised cube (parts that slide rather than
    // turn, seen through noise) stays at the parts' meeting point.
    let joint = |a: usize, b: usize, medial: Vec3| -> (Vec3, f64) {
        match solve_pivot(&track(b), &track(a), medial) {
            Some((c, _, after)) if c.abs().max_element() <= BOUND => (c, after),
            Some((_, before, _)) => (medial, before),
            None => (medial, f64::INFINITY),
        }
    };
    let edges: Vec<(usize, usize, Vec3, f64)> = touch
        .iter()
        .map(|(&(a, b), &(_, mid))| {
            let (c, cost) = joint(a, b, mid);
            (a, b, c, cost)
        })
        .collect();
    // Prim's tree from the root, cheapest joint first.
    let mut in_tree = vec![false; parts];
    let mut bone_of = vec![usize::MAX; parts];
    in_tree[root] = true;
    bone_of[root] = 0;
    let mut out = PartTree {
        part: vec![root],
        parents: vec![None],
        heads: vec![centroid[root]],
        tails: vec![centroid[root] + Vec3::Z * min_length],
    };
    while out.part.len() < parts {
        let crossing = edges
            .iter()
            .filter(|e| in_tree[e.0] != in_tree[e.1])
            .min_by(|x, y| x.3.total_cmp(&y.3).then((x.0, x.1).cmp(&(y.0, y.1))));
        let (parent, child, head) = match crossing {
            Some(&(a, b, c, _)) => {
                if in_tree[a] {
                    (a, b, c)
                } else {
                    (b, a, c)
                }
            }
            None => {
                // Nothing touches the tree: hang the nearest part from it.
                let (p, c) = (0..parts)
                    .filter(|&p| in_tree[p])
                    .flat_map(|p| (0..parts).filter(|&c| !in_tree[c]).map(move |c| (p, c)))
                    .min_by(|x, y| {
                        let dx = (centroid[x.0] - centroid[x.1]).length();
                        let dy = (centroid[y.0] - centroid[y.1]).length();
                        dx.total_cmp(&dy).then(x.cmp(y))
                    })
                    .ok_or_else(|| Error::numerical("part tree: no part left to attach"))?;
                let (head, _) = joint(p, c, (centroid[p] + centroid[c]) * 0.5);
                (p, c, head)
            }
        };
        in_tree[child] = true;
        bone_of[child] = out.part.len();
        out.part.push(child);
        out.parents.push(Some(bone_of[parent]));
        out.heads.push(head);
        let tail = if (centroid[child] - head).length() < min_length {
            head + Vec3::Z * min_length
        } else {
            centroid[child]
        };
        out.tails.push(tail);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    /// Two 4x4x4 grids of points: a base at the origin and a lid above it
    /// hinged on the base's back top edge (y = 0.5, z = 1.05), the lid
    /// opening over `frames` frames.
    fn base_and_lid(frames: usize) -> (Vec<Vec3>, Vec<Vec<Vec3>>, Vec<u32>) {
        let mut rest = Vec::new();
        let mut truth = Vec::new();
        for (part, z0) in [(0u32, 0.0f32), (1, 1.1)] {
            for i in 0..4 {
                for j in 0..4 {
                    for k in 0..4 {
                        let h = if part == 0 { 1.0 } else { 0.1 };
                        rest.push(Vec3::new(
                            i as f32 / 3.0 - 0.5,
                            j as f32 / 3.0 - 0.5,
                            z0 + k as f32 / 3.0 * h,
                        ));
                        truth.push(part);
                    }
                }
            }
        }
        let hinge = Vec3::new(0.0, 0.5, 1.05);
        let motion: Vec<Vec<Vec3>> = (0..frames)
            .map(|t| {
                let q = Quat::from_rotation_x(-(t as f32) / frames as f32);
                rest.iter()
                    .zip(&truth)
                    .map(|(&p, &part)| {
                        if part == 1 {
                            q * (p - hinge) + hinge
                        } else {
                            p
                        }
                    })
                    .collect()
            })
            .collect();
        (rest, motion, truth)
    }

    #[test]
    fn finds_a_lid_and_its_hinge() {
        let (rest, frames, truth) = base_and_lid(12);
        let seg = segment(&rest, &frames, 8, 1e-4, &Job::new()).unwrap();
        assert_eq!(seg.parts, 2, "{seg:?}");
        assert!(seg.rmse < 1e-4, "{}", seg.rmse);
        // Same partition as the truth, up to the labels.
        let flip = seg.part_of[0] != truth[0];
        assert!(seg
            .part_of
            .iter()
            .zip(&truth)
            .all(|(&a, &b)| (a != b) == flip));
        let tree = part_tree(&rest, &seg, 0.05).unwrap();
        assert_eq!(tree.parents, vec![None, Some(0)]);
        // The base is the larger part and the root; the lid's joint lies on
        // the hinge line (x free, y = 0.5, z = 1.05).
        assert_eq!(tree.part[0] as u32, seg.part_of[0]);
        let h = tree.heads[1];
        assert!((h.y - 0.5).abs() < 1e-3 && (h.z - 1.05).abs() < 1e-3, "{h}");
    }

    #[test]
    fn a_rigid_motion_is_one_part() {
        let (rest, _, _) = base_and_lid(2);
        let q = Quat::from_rotation_z(0.4);
        let frames = vec![rest.iter().map(|&p| q * p + Vec3::X).collect::<Vec<_>>(); 3];
        let seg = segment(&rest, &frames, 8, 1e-4, &Job::new()).unwrap();
        assert_eq!(seg.parts, 1);
        let tree = part_tree(&rest, &seg, 0.05).unwrap();
        assert_eq!(tree.parents, vec![None]);
    }

    #[test]
    fn segmentation_is_deterministic_across_thread_counts() {
        let (rest, frames, _) = base_and_lid(12);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let a = one.install(|| segment(&rest, &frames, 8, 1e-6, &Job::new()).unwrap());
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let b = four.install(|| segment(&rest, &frames, 8, 1e-6, &Job::new()).unwrap());
        assert_eq!(a.part_of, b.part_of);
        assert_eq!(a.rmse.to_bits(), b.rmse.to_bits());
    }

    #[test]
    fn too_few_vertices_is_an_input_error() {
        let rest = vec![Vec3::ZERO; 3];
        assert!(matches!(
            segment(&rest, std::slice::from_ref(&rest), 4, 1e-3, &Job::new()),
            Err(Error::Input(_))
        ));
    }
}
