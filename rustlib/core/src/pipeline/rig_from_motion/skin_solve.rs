//! Skin weights solved from the fitted motion (ours, beyond RfM): with the
//! bones' fitted transforms fixed, each vertex's weights are the convex
//! combination of its candidate bones that best reproduces its example
//! motion, the weight update of skinning decomposition (Le & Deng 2012,
//! Sec. 3.2, as Dem Bones does it), regularised towards RfM's summed RBF
//! weights (Sec. 4.3's post-process), which stay the answer wherever the
//! motion cannot tell bones apart.
//!
//! Per vertex `v` with rest position `r`, candidates `c_1..c_C`, prior
//! weights `w⁰` and samples `s` with targets `t_s`:
//! `min_w (1/S) Σ_s |Σ_j w_j M_{c_j}(s) r − t_s|² + λ |w − w⁰|²`,
//! `w ≥ 0`, `Σ_j w_j = 1`, then at most `max_influences` bones kept
//! (the largest, re-solved on that support).

use glam::Vec3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::skel::Affine;
use crate::solve::simplex_qp;

/// Weights at or below this are dropped before renormalising: rounding in
/// the fitted motion leaves such crumbs (a rigid part's vertices took
/// 5e-6 of a neighbour), which move a vertex by a negligible fraction of
/// the bones' difference but clutter an artist's vertex groups.
const MIN_WEIGHT: f64 = 1e-4;

/// What [`solve`] needs besides the per-vertex data.
#[derive(Debug, Clone, Copy)]
pub struct SkinSolveSettings {
    /// `λ`, in normalised units squared: moving one unit of weight off the
    /// prior must buy at least this much mean squared vertex error.
    pub regularisation: f64,
    /// Largest number of bones per vertex in the answer.
    pub max_influences: usize,
}

/// Skin weights per vertex, `(bone, weight)` sorted by decreasing weight,
/// summing to 1, at most `max_influences` long.
///
/// `world[s * bone_count + b]` is bone `b`'s skinning transform (rest to
/// posed) in sample `s`; `targets[s]` is empty for samples without vertex
/// targets (they do not enter). `candidates[v]` must contain every bone of
/// `prior[v]`. Errors when no sample has targets or shapes disagree.
pub fn solve(
    rest: &[Vec3],
    targets: &[Vec<Vec3>],
    world: &[Affine<f32>],
    bone_count: usize,
    prior: &[Vec<(u32, f32)>],
    candidates: &[Vec<u32>],
    settings: SkinSolveSettings,
) -> Result<Vec<Vec<(u32, f32)>>> {
    let nv = rest.len();
    let samples: Vec<usize> = (0..targets.len())
        .filter(|&s| !targets[s].is_empty())
        .collect();
    if samples.is_empty() {
        return Err(Error::input("skin solve: no sample has vertex targets"));
    }
    if world.len() != targets.len() * bone_count
        || prior.len() != nv
        || candidates.len() != nv
        || samples.iter().any(|&s| targets[s].len() != nv)
    {
        return Err(Error::input(
            "skin solve: transforms, targets, priors and candidates disagree in size",
        ));
    }
    if let Some(v) = (0..nv).find(|&v| candidates[v].iter().any(|&c| c as usize >= bone_count)) {
        return Err(Error::input(format!(
            "skin solve: vertex {v} names a candidate bone outside the rig's {bone_count}"
        )));
    }
    if !(settings.regularisation > 0.0) || settings.max_influences == 0 {
        return Err(Error::input(
            "skin solve: the regularisation must be positive and at least one influence allowed",
        ));
    }
    (0..nv)
        .into_par_iter()
        .map(|v| {
            let data = VertexData {
                vertex: v,
                rest: rest[v],
                world,
                bone_count,
                targets,
                samples: &samples,
            };
            solve_vertex(&data, &prior[v], &candidates[v], settings)
        })
        .collect()
}

struct VertexData<'a> {
    vertex: usize,
    rest: Vec3,
    world: &'a [Affine<f32>],
    bone_count: usize,
    targets: &'a [Vec<Vec3>],
    samples: &'a [usize],
}

fn solve_vertex(
    data: &VertexData<'_>,
    prior: &[(u32, f32)],
    candidates: &[u32],
    settings: SkinSolveSettings,
) -> Result<Vec<(u32, f32)>> {
    let prior_sum: f32 = prior.iter().map(|e| e.1.max(0.0)).sum();
    if candidates.is_empty() || candidates.len() > simplex_qp::MAX_VARIABLES || !(prior_sum > 0.0) {
        return Err(Error::input(
            "skin solve: every vertex needs 1 to 64 candidate bones and a positive prior",
        ));
    }
    let w0: Vec<f64> = candidates
        .iter()
        .map(|&c| {
            prior
                .iter()
                .filter(|e| e.0 == c)
                .map(|e| (e.1.max(0.0) / prior_sum) as f64)
                .sum()
        })
        .collect();
    let covered: f64 = w0.iter().sum();
    if (covered - 1.0).abs() > 1e-4 {
        return Err(Error::input(
            "skin solve: a vertex's candidates miss a bone of its prior weights",
        ));
    }
    let mut support: Vec<usize> = (0..candidates.len()).collect();
    let mut w = solve_on(data, candidates, &support, &w0, settings.regularisation)?;
    if w.iter().filter(|&&x| x > MIN_WEIGHT).count() > settings.max_influences {
        // Keep the largest weights and solve again on that support.
        let mut order: Vec<usize> = (0..candidates.len()).collect();
        order.sort_by(|&a, &b| w[b].total_cmp(&w[a]).then(a.cmp(&b)));
        order.truncate(settings.max_influences);
        order.sort_unstable();
        support = order;
        w = solve_on(data, candidates, &support, &w0, settings.regularisation)?;
    }
    let mut out: Vec<(u32, f32)> = support
        .iter()
        .zip(&w)
        .filter(|(_, &x)| x > MIN_WEIGHT)
        .map(|(&j, &x)| (candidates[j], x as f32))
        .collect();
    out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let sum: f32 = out.iter().map(|e| e.1).sum();
    for e in &mut out {
        e.1 /= sum;
    }
    Ok(out)
}

/// The regularised program on the candidates `support` (indices into
/// `candidates`), in coordinates relative to the prior's prediction
/// `p⁰_s = Σ_j w⁰_j M_j(s) r` so that the Gram matrix carries only what
/// tells bones apart (the common part cancels under `Σ w = 1`).
fn solve_on(
    data: &VertexData<'_>,
    candidates: &[u32],
    support: &[usize],
    w0: &[f64],
    lambda: f64,
) -> Result<Vec<f64>> {
    let n = support.len();
    let r = [data.rest.x, data.rest.y, data.rest.z];
    let mut g = vec![0.0f64; n * n];
    let mut b = vec![0.0f64; n];
    let inv = 1.0 / data.samples.len() as f64;
    let mut cols = vec![[0.0f64; 3]; candidates.len()];
    for &s in data.samples {
        let mut p0 = [0.0f64; 3];
        for (j, &c) in candidates.iter().enumerate() {
            let q = data.world[s * data.bone_count + c as usize].apply(r);
            cols[j] = [q[0] as f64, q[1] as f64, q[2] as f64];
            for k in 0..3 {
                p0[k] += w0[j] * cols[j][k];
            }
        }
        let target = data.targets[s][data.vertex];
        let e = [
            target.x as f64 - p0[0],
            target.y as f64 - p0[1],
            target.z as f64 - p0[2],
        ];
        for (a, &i) in support.iter().enumerate() {
            let di = sub(cols[i], p0);
            b[a] += inv * dot(di, e);
            for (c, &j) in support.iter().enumerate().skip(a) {
                let v = inv * dot(di, sub(cols[j], p0));
                g[a * n + c] += v;
                if c != a {
                    g[c * n + a] += v;
                }
            }
        }
    }
    // λ |w − w⁰|²: adds λ to the diagonal and λ w⁰ to b (over the support;
    // w⁰ off the support is a constant).
    for (a, &i) in support.iter().enumerate() {
        g[a * n + a] += lambda;
        b[a] += lambda * w0[i];
    }
    simplex_qp::solve(&g, &b, None)
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::rig_from_motion::fit::affine_from;
    use glam::Quat;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `bones` random rigid transforms per sample, the first the identity.
    fn motion(samples: usize, bones: usize, rng: &mut ChaCha8Rng) -> Vec<Affine<f32>> {
        (0..samples * bones)
            .map(|i| {
                if i % bones == 0 {
                    return Affine::identity();
                }
                let axis = Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize();
                let q = Quat::from_axis_angle(axis, rng.random_range(-0.8..0.8));
                let t = Vec3::new(
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                );
                affine_from(q, t)
            })
            .collect()
    }

    fn skin(
        rest: &[Vec3],
        world: &[Affine<f32>],
        bones: usize,
        w: &[Vec<(u32, f32)>],
    ) -> Vec<Vec<Vec3>> {
        (0..world.len() / bones)
            .map(|s| {
                rest.iter()
                    .zip(w)
                    .map(|(p, wv)| {
                        wv.iter().fold(Vec3::ZERO, |acc, &(b, x)| {
                            let q = world[s * bones + b as usize].apply([p.x, p.y, p.z]);
                            acc + Vec3::from_array(q) * x
                        })
                    })
                    .collect()
            })
            .collect()
    }

    fn scene(rng: &mut ChaCha8Rng) -> (Vec<Vec3>, Vec<Vec<(u32, f32)>>) {
        let rest: Vec<Vec3> = (0..40)
            .map(|_| {
                Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
            })
            .collect();
        let truth = (0..rest.len())
            .map(|v| {
                let a = rng.random_range(0.1..0.9f32);
                let b = rng.random_range(0.0..(1.0 - a));
                let bones = [(v % 4) as u32, ((v + 1) % 4) as u32, ((v + 2) % 4) as u32];
                vec![(bones[0], a), (bones[1], b), (bones[2], 1.0 - a - b)]
            })
            .collect();
        (rest, truth)
    }

    #[test]
    fn recovers_the_weights_that_made_the_motion() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (rest, truth) = scene(&mut rng);
        let world = motion(12, 4, &mut rng);
        let targets = skin(&rest, &world, 4, &truth);
        // A wrong prior (all weight on the vertex's first bone).
        let prior: Vec<Vec<(u32, f32)>> = truth.iter().map(|t| vec![(t[0].0, 1.0)]).collect();
        let candidates = vec![vec![0, 1, 2, 3]; rest.len()];
        let settings = SkinSolveSettings {
            regularisation: 1e-9,
            max_influences: 4,
        };
        let solved = solve(&rest, &targets, &world, 4, &prior, &candidates, settings).unwrap();
        for (v, (s, t)) in solved.iter().zip(&truth).enumerate() {
            for &(b, x) in t {
                let got = s.iter().find(|e| e.0 == b).map_or(0.0, |e| e.1);
                assert!((got - x).abs() < 2e-3, "vertex {v} bone {b}: {got} vs {x}");
            }
            assert!((s.iter().map(|e| e.1).sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn bones_moving_alike_keep_the_prior() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (rest, _) = scene(&mut rng);
        let one = motion(6, 2, &mut rng);
        // Bones 1 and 2 move identically: the motion cannot split weight between them.
        let world: Vec<Affine<f32>> = (0..6)
            .flat_map(|s| [one[s * 2], one[s * 2 + 1], one[s * 2 + 1]])
            .collect();
        let prior: Vec<Vec<(u32, f32)>> =
            (0..rest.len()).map(|_| vec![(1, 0.3), (2, 0.7)]).collect();
        let targets = skin(&rest, &world, 3, &prior);
        let candidates = vec![vec![0, 1, 2]; rest.len()];
        let settings = SkinSolveSettings {
            regularisation: 1e-6,
            max_influences: 4,
        };
        let solved = solve(&rest, &targets, &world, 3, &prior, &candidates, settings).unwrap();
        for s in &solved {
            assert_eq!(s.len(), 2, "{s:?}");
            assert_eq!(s[0].0, 2);
            assert!(
                (s[0].1 - 0.7).abs() < 1e-4 && (s[1].1 - 0.3).abs() < 1e-4,
                "{s:?}"
            );
        }
    }

    #[test]
    fn influence_cap_holds_and_refits() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (rest, truth) = scene(&mut rng);
        let world = motion(10, 4, &mut rng);
        let targets = skin(&rest, &world, 4, &truth);
        let candidates = vec![vec![0, 1, 2, 3]; rest.len()];
        let settings = SkinSolveSettings {
            regularisation: 1e-9,
            max_influences: 2,
        };
        let solved = solve(&rest, &targets, &world, 4, &truth, &candidates, settings).unwrap();
        for s in &solved {
            assert!(!s.is_empty() && s.len() <= 2, "{s:?}");
            assert!((s.iter().map(|e| e.1).sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_shapes_are_errors() {
        let rest = vec![Vec3::ZERO];
        let world = vec![Affine::<f32>::identity()];
        let prior = vec![vec![(0u32, 1.0f32)]];
        let settings = SkinSolveSettings {
            regularisation: 1e-6,
            max_influences: 4,
        };
        // No targets.
        assert!(solve(&rest, &[vec![]], &world, 1, &prior, &[vec![0]], settings).is_err());
        // Candidates missing the prior's bone.
        let world2 = vec![Affine::<f32>::identity(); 2];
        assert!(solve(
            &rest,
            &[vec![Vec3::ZERO]],
            &world2,
            2,
            &prior,
            &[vec![1]],
            settings
        )
        .is_err());
        // A candidate bone the rig does not have.
        assert!(solve(
            &rest,
            &[vec![Vec3::ZERO]],
            &world,
            1,
            &prior,
            &[vec![0, 1]],
            settings
        )
        .is_err());
        // Zero regularisation.
        let zero = SkinSolveSettings {
            regularisation: 0.0,
            ..settings
        };
        assert!(solve(
            &rest,
            &[vec![Vec3::ZERO]],
            &world,
            1,
            &prior,
            &[vec![0]],
            zero
        )
        .is_err());
    }
}
