//! Alpha-expansion (Boykov, Veksler & Zabih, "Fast approximate energy
//! minimization via graph cuts", TPAMI 2001) for multi-label energies with
//! unary costs and Potts pairwise terms on any graph: the model sheet's
//! per-pixel palette labels (paper 003 Eq. 2-3) and per-triangle labels over
//! face adjacency (Eq. 15, `E = sum_t U(t, q_t) + lambda sum w_tt' [q_t != q_t']`).
//!
//! Each move asks every node "keep your label or switch to alpha", a binary
//! problem solved exactly by one minimum cut (Kolmogorov & Zabih 2004's
//! construction of the move energy; Potts is a metric, so every pairwise term
//! is submodular). A move is accepted only if it lowers the energy, so the
//! energy never increases. For two labels, starting from all-0, the first
//! expansion of label 1 ranges over every labelling and is therefore the
//! global optimum.

use super::maxflow::MaxFlow;
use crate::error::{Error, Result};
use crate::job::Job;

/// A Potts term `weight * [label_a != label_b]` between nodes `a` and `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PottsEdge {
    pub a: u32,
    pub b: u32,
    pub weight: f64,
}

/// Result of [`alpha_expansion`].
#[derive(Debug, Clone, PartialEq)]
pub struct AlphaExpansion {
    pub labels: Vec<u32>,
    pub energy: f64,
    /// Energy before the first move and after every accepted move.
    pub history: Vec<f64>,
    /// Number of full passes over the labels.
    pub cycles: usize,
}

fn validate(
    unary: &[f64],
    label_count: usize,
    edges: &[PottsEdge],
    init: Option<&[u32]>,
) -> Result<usize> {
    if label_count == 0 {
        return Err(Error::input("labelling: label_count must be at least 1"));
    }
    if unary.len() % label_count != 0 {
        return Err(Error::input(format!(
            "labelling: {} unary costs do not form rows of {label_count} labels",
            unary.len()
        )));
    }
    let n = unary.len() / label_count;
    if let Some(i) = unary.iter().position(|c| !c.is_finite()) {
        return Err(Error::input(format!(
            "labelling: unary cost of node {} label {} is not finite; use a large finite cost to forbid a label",
            i / label_count,
            i % label_count
        )));
    }
    for (k, e) in edges.iter().enumerate() {
        if e.a as usize >= n || e.b as usize >= n {
            return Err(Error::input(format!(
                "labelling: edge {k} ({}, {}) refers to a node >= {n}",
                e.a, e.b
            )));
        }
        if !(e.weight.is_finite() && e.weight >= 0.0) {
            return Err(Error::input(format!(
                "labelling: edge {k} weight {} must be finite and >= 0",
                e.weight
            )));
        }
    }
    if let Some(l) = init {
        if l.len() != n {
            return Err(Error::input(format!(
                "labelling: {} initial labels for {n} nodes",
                l.len()
            )));
        }
        if let Some(i) = l.iter().position(|&x| x as usize >= label_count) {
            return Err(Error::input(format!(
                "labelling: initial label {} of node {i} is >= {label_count}",
                l[i]
            )));
        }
    }
    Ok(n)
}

/// `sum_p unary[p][labels[p]] + sum_edges w [labels[a] != labels[b]]`,
/// accumulated in `f64` in node then edge order.
pub fn potts_energy(unary: &[f64], label_count: usize, edges: &[PottsEdge], labels: &[u32]) -> f64 {
    let u: f64 = labels
        .iter()
        .enumerate()
        .map(|(p, &l)| unary[p * label_count + l as usize])
        .sum();
    let e: f64 = edges
        .iter()
        .filter(|e| labels[e.a as usize] != labels[e.b as usize])
        .map(|e| e.weight)
        .sum();
    u + e
}

/// 4-neighbour grid edges of a `width x height` image (pixel `y * width + x`)
/// with one weight, in row-major order.
pub fn grid_edges(width: usize, height: usize, weight: f64) -> Vec<PottsEdge> {
    let mut out = Vec::with_capacity(2 * width * height);
    for y in 0..height {
        for x in 0..width {
            let i = (y * width + x) as u32;
            if x + 1 < width {
                out.push(PottsEdge {
                    a: i,
                    b: i + 1,
                    weight,
                });
            }
            if y + 1 < height {
                out.push(PottsEdge {
                    a: i,
                    b: i + width as u32,
                    weight,
                });
            }
        }
    }
    out
}

/// One expansion move of label `alpha` from `labels`: the minimising binary
/// move (x_p = 1 means "switch to alpha"), as labels.
fn expansion_move(
    unary: &[f64],
    l: usize,
    edges: &[PottsEdge],
    labels: &[u32],
    alpha: u32,
) -> Result<Vec<u32>> {
    let n = labels.len();
    // Move energy per node: cost0 (keep), cost1 (take alpha).
    let mut cost0: Vec<f64> = (0..n).map(|p| unary[p * l + labels[p] as usize]).collect();
    let mut cost1: Vec<f64> = (0..n).map(|p| unary[p * l + alpha as usize]).collect();
    let mut g = MaxFlow::new(n)?;
    for e in edges {
        let (p, q) = (e.a as usize, e.b as usize);
        if p == q || e.weight == 0.0 {
            continue;
        }
        let w = e.weight;
        let (fp, fq) = (labels[p], labels[q]);
        let e00 = if fp != fq { w } else { 0.0 };
        let e01 = if fp != alpha { w } else { 0.0 };
        let e10 = if alpha != fq { w } else { 0.0 };
        // e11 = 0. E(xp, xq) = e00 + (e10 - e00) xp + (e11 - e10) xq
        //   + (e01 + e10 - e00 - e11) (1 - xp) xq   (Kolmogorov & Zabih 2004).
        cost0[p] += e00;
        cost1[p] += e10;
        cost0[q] += 0.0;
        cost1[q] -= e10;
        let pair = e01 + e10 - e00;
        if pair < 0.0 {
            return Err(Error::numerical(
                "alpha-expansion: non-submodular move term; Potts weights must be >= 0",
            ));
        }
        // Source side = keep (x = 0), sink side = alpha (x = 1): the arc
        // p -> q is cut exactly when p keeps and q switches.
        g.add_edge(p, q, pair, 0.0)?;
    }
    for p in 0..n {
        // x_p = 1 cuts s -> p, x_p = 0 cuts p -> t; only differences matter.
        let d = cost1[p] - cost0[p];
        if d > 0.0 {
            g.add_terminal(p, d, 0.0)?;
        } else if d < 0.0 {
            g.add_terminal(p, 0.0, -d)?;
        }
    }
    g.solve();
    Ok((0..n)
        .map(|p| {
            if g.is_source_side(p) {
                labels[p]
            } else {
                alpha
            }
        })
        .collect())
}

/// Minimises the Potts energy (see [`potts_energy`]) by alpha-expansion.
/// `unary` is `nodes x label_count`, rows first; `init` defaults to each
/// node's cheapest label (all 0 for two labels, see the module doc). Passes
/// over the labels in order until one pass changes nothing or `max_cycles`
/// passes ran. Checks `job` for cancellation between moves.
pub fn alpha_expansion(
    unary: &[f64],
    label_count: usize,
    edges: &[PottsEdge],
    init: Option<&[u32]>,
    max_cycles: usize,
    job: &Job,
) -> Result<AlphaExpansion> {
    let n = validate(unary, label_count, edges, init)?;
    let mut labels: Vec<u32> = match init {
        Some(l) => l.to_vec(),
        None if label_count == 2 => vec![0; n],
        None => (0..n)
            .map(|p| {
                let row = &unary[p * label_count..(p + 1) * label_count];
                (0..label_count).fold(0, |best, k| if row[k] < row[best] { k } else { best }) as u32
            })
            .collect(),
    };
    let mut energy = potts_energy(unary, label_count, edges, &labels);
    let mut history = vec![energy];
    let mut cycles = 0;
    while cycles < max_cycles {
        cycles += 1;
        let mut improved = false;
        for alpha in 0..label_count as u32 {
            job.step(
                (cycles - 1) * label_count + alpha as usize,
                max_cycles * label_count,
            )?;
            let next = expansion_move(unary, label_count, edges, &labels, alpha)?;
            let e = potts_energy(unary, label_count, edges, &next);
            if e < energy {
                labels = next;
                energy = e;
                history.push(e);
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    Ok(AlphaExpansion {
        labels,
        energy,
        history,
        cycles,
    })
}

/// Iterated conditional modes (Besag 1986): each node in turn takes the label
/// minimising its local energy, until nothing changes or `max_sweeps`. The
/// greedy baseline alpha-expansion is compared against.
pub fn icm(
    unary: &[f64],
    label_count: usize,
    edges: &[PottsEdge],
    init: Option<&[u32]>,
    max_sweeps: usize,
) -> Result<Vec<u32>> {
    let n = validate(unary, label_count, edges, init)?;
    let mut adj: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for e in edges {
        adj[e.a as usize].push((e.b as usize, e.weight));
        adj[e.b as usize].push((e.a as usize, e.weight));
    }
    let mut labels: Vec<u32> = match init {
        Some(l) => l.to_vec(),
        None => (0..n)
            .map(|p| {
                let row = &unary[p * label_count..(p + 1) * label_count];
                (0..label_count).fold(0, |best, k| if row[k] < row[best] { k } else { best }) as u32
            })
            .collect(),
    };
    for _ in 0..max_sweeps {
        let mut changed = false;
        for p in 0..n {
            let mut best = labels[p];
            let mut best_cost = f64::INFINITY;
            for k in 0..label_count as u32 {
                let c = unary[p * label_count + k as usize]
                    + adj[p]
                        .iter()
                        .filter(|(q, _)| labels[*q] != k)
                        .map(|(_, w)| w)
                        .sum::<f64>();
                if c < best_cost {
                    best_cost = c;
                    best = k;
                }
            }
            if best != labels[p] {
                labels[p] = best;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    Ok(labels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn two_labels_reach_the_global_optimum() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..30 {
            let n = 12;
            let unary: Vec<f64> = (0..n * 2).map(|_| rng.random_range(0.0..2.0)).collect();
            let mut edges = Vec::new();
            for a in 0..n {
                for b in a + 1..n {
                    if rng.random_bool(0.3) {
                        edges.push(PottsEdge {
                            a: a as u32,
                            b: b as u32,
                            weight: rng.random_range(0.0..1.5),
                        });
                    }
                }
            }
            let best = (0..1u32 << n)
                .map(|m| {
                    let l: Vec<u32> = (0..n).map(|i| (m >> i) & 1).collect();
                    potts_energy(&unary, 2, &edges, &l)
                })
                .fold(f64::INFINITY, f64::min);
            let r = alpha_expansion(&unary, 2, &edges, None, 10, &Job::new()).unwrap();
            assert!((r.energy - best).abs() < 1e-9, "{} vs {best}", r.energy);
        }
    }

    /// A noisy 4-label image of vertical stripes: unary = squared distance
    /// of the noisy intensity to each label's intensity.
    fn noisy_stripes(seed: u64, noise: f64) -> (usize, usize, Vec<u32>, Vec<f64>) {
        let (w, h) = (40, 30);
        let levels = [0.0, 1.0, 2.0, 3.0];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth: Vec<u32> = (0..w * h).map(|i| ((i % w) / 10) as u32).collect();
        let mut unary = Vec::with_capacity(w * h * 4);
        for &t in &truth {
            let v = levels[t as usize]
                + noise
                    * (rng.random::<f64>() + rng.random::<f64>() + rng.random::<f64>() - 1.5)
                    * 2.0;
            for l in levels {
                unary.push((v - l) * (v - l));
            }
        }
        (w, h, truth, unary)
    }

    #[test]
    fn energy_never_increases_beats_icm_and_recovers_the_clean_labels() {
        let (w, h, truth, unary) = noisy_stripes(5, 0.6);
        let edges = grid_edges(w, h, 1.5);
        let r = alpha_expansion(&unary, 4, &edges, None, 10, &Job::new()).unwrap();
        assert!(r.history.windows(2).all(|p| p[1] <= p[0]));
        assert!(r.history.len() > 1);
        assert_eq!(r.energy, potts_energy(&unary, 4, &edges, &r.labels));
        let icm_labels = icm(&unary, 4, &edges, None, 50).unwrap();
        let e_icm = potts_energy(&unary, 4, &edges, &icm_labels);
        assert!(r.energy < e_icm, "alpha {} vs icm {e_icm}", r.energy);
        let wrong = |l: &[u32]| l.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let noisy: Vec<u32> = (0..w * h)
            .map(|p| {
                (0..4).fold(0, |b, k| {
                    if unary[p * 4 + k] < unary[p * 4 + b] {
                        k
                    } else {
                        b
                    }
                }) as u32
            })
            .collect();
        assert!(
            wrong(&noisy) > 150,
            "the case should be noisy: {}",
            wrong(&noisy)
        );
        assert!(
            wrong(&r.labels) * 100 <= w * h,
            "alpha-expansion leaves {} wrong",
            wrong(&r.labels)
        );
        assert!(
            wrong(&r.labels) < wrong(&icm_labels),
            "{} {} {}",
            wrong(&noisy),
            wrong(&r.labels),
            wrong(&icm_labels)
        );
    }

    #[test]
    fn rejects_bad_input_and_honours_cancel() {
        let unary = [0.0, 1.0, 1.0, 0.0];
        let e = [PottsEdge {
            a: 0,
            b: 1,
            weight: 1.0,
        }];
        assert!(alpha_expansion(&unary, 3, &e, None, 5, &Job::new()).is_err());
        assert!(alpha_expansion(
            &unary,
            2,
            &[PottsEdge {
                a: 0,
                b: 2,
                weight: 1.0
            }],
            None,
            5,
            &Job::new()
        )
        .is_err());
        assert!(alpha_expansion(
            &unary,
            2,
            &[PottsEdge {
                a: 0,
                b: 1,
                weight: -1.0
            }],
            None,
            5,
            &Job::new()
        )
        .is_err());
        assert!(alpha_expansion(&[f64::NAN, 0.0], 2, &[], None, 5, &Job::new()).is_err());
        assert!(alpha_expansion(&unary, 2, &e, Some(&[0, 2]), 5, &Job::new()).is_err());
        let job = Job::new();
        job.cancel();
        assert_eq!(
            alpha_expansion(&unary, 2, &e, None, 5, &job).unwrap_err(),
            Error::Cancelled
        );
    }
}
