//! Max-flow / min-cut by Boykov & Kolmogorov's algorithm (IEEE TPAMI 2004,
//! "An experimental comparison of min-cut/max-flow algorithms for energy
//! minimization in vision"): two search trees S (from the source) and T (to
//! the sink) grow until they touch, the path found is augmented, saturated
//! tree arcs turn nodes into orphans, and orphans are adopted by a valid
//! parent in their tree or freed. The timestamp/distance heuristic of the
//! paper's Sec. 3.4 keeps adoption short. Written from the paper; the
//! simple Edmonds-Karp twin [`edmonds_karp`] checks it in tests.
//!
//! Capacities are `f64`. A bottleneck arc is saturated by subtracting its own
//! value, which gives exactly 0 in floating point, so termination and the
//! orphan tests are exact.

use std::collections::VecDeque;

use crate::error::{Error, Result};

const NONE: u32 = u32::MAX;
const TERMINAL: u32 = u32::MAX - 1;
const ORPHAN: u32 = u32::MAX - 2;

#[derive(Debug, Clone, Copy)]
struct Arc {
    head: u32,
    next: u32,
    sister: u32,
    residual: f64,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    first: u32,
    /// Arc to the parent (`NONE` free, `TERMINAL`, `ORPHAN`, or an arc id).
    parent: u32,
    in_sink_tree: bool,
    active: bool,
    /// Residual capacity to the terminals: > 0 from the source, < 0 to the sink.
    terminal: f64,
    stamp: u64,
    dist: u32,
}

/// A directed graph with source and sink terminals, and its max flow.
#[derive(Debug, Clone)]
pub struct MaxFlow {
    nodes: Vec<Node>,
    arcs: Vec<Arc>,
    flow: f64,
    active: VecDeque<u32>,
    orphans: VecDeque<u32>,
    time: u64,
    solved: bool,
}

fn check_cap(c: f64, what: &str) -> Result<()> {
    if c.is_finite() && c >= 0.0 {
        Ok(())
    } else {
        Err(Error::input(format!(
            "max-flow: {what} capacity {c} must be finite and >= 0"
        )))
    }
}

impl MaxFlow {
    /// A graph with `node_count` nodes and no arcs.
    pub fn new(node_count: usize) -> Result<Self> {
        if node_count >= ORPHAN as usize {
            return Err(Error::input(format!(
                "max-flow: {node_count} nodes is more than supported"
            )));
        }
        let node = Node {
            first: NONE,
            parent: NONE,
            in_sink_tree: false,
            active: false,
            terminal: 0.0,
            stamp: 0,
            dist: 0,
        };
        Ok(Self {
            nodes: vec![node; node_count],
            arcs: Vec::new(),
            flow: 0.0,
            active: VecDeque::new(),
            orphans: VecDeque::new(),
            time: 0,
            solved: false,
        })
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Adds the arc pair `i -> j` (capacity `cap_ij`) and `j -> i` (`cap_ji`).
    pub fn add_edge(&mut self, i: usize, j: usize, cap_ij: f64, cap_ji: f64) -> Result<()> {
        let n = self.nodes.len();
        if i >= n || j >= n || i == j {
            return Err(Error::input(format!(
                "max-flow: edge ({i}, {j}) needs two distinct nodes below {n}"
            )));
        }
        check_cap(cap_ij, "edge")?;
        check_cap(cap_ji, "edge")?;
        if self.arcs.len() + 2 >= ORPHAN as usize {
            return Err(Error::input("max-flow: too many arcs"));
        }
        let a = self.arcs.len() as u32;
        self.arcs.push(Arc {
            head: j as u32,
            next: self.nodes[i].first,
            sister: a + 1,
            residual: cap_ij,
        });
        self.arcs.push(Arc {
            head: i as u32,
            next: self.nodes[j].first,
            sister: a,
            residual: cap_ji,
        });
        self.nodes[i].first = a;
        self.nodes[j].first = a + 1;
        self.solved = false;
        Ok(())
    }

    /// Adds capacity `from_source` on `s -> i` and `to_sink` on `i -> t`.
    /// The common part of both is flow that must pass anyway, so it is
    /// counted at once and only the difference is kept.
    pub fn add_terminal(&mut self, i: usize, from_source: f64, to_sink: f64) -> Result<()> {
        let n = self.nodes.len();
        if i >= n {
            return Err(Error::input(format!("max-flow: node {i} is not below {n}")));
        }
        check_cap(from_source, "source")?;
        check_cap(to_sink, "sink")?;
        let mut s = from_source;
        let mut t = to_sink;
        let old = self.nodes[i].terminal;
        if old > 0.0 {
            s += old;
        } else {
            t -= old;
        }
        self.flow += s.min(t);
        self.nodes[i].terminal = s - t;
        self.solved = false;
        Ok(())
    }

    fn set_active(&mut self, i: u32) {
        let node = &mut self.nodes[i as usize];
        if !node.active {
            node.active = true;
            self.active.push_back(i);
        }
    }

    fn tail(&self, a: u32) -> u32 {
        self.arcs[self.arcs[a as usize].sister as usize].head
    }

    /// Computes the maximum flow (and so the minimum cut) and returns its
    /// value. Calling it again without changes returns the same value.
    pub fn solve(&mut self) -> f64 {
        if self.solved {
            return self.flow;
        }
        self.active.clear();
        self.orphans.clear();
        for i in 0..self.nodes.len() {
            let node = &mut self.nodes[i];
            node.active = false;
            node.stamp = 0;
            if node.terminal > 0.0 {
                node.in_sink_tree = false;
                node.parent = TERMINAL;
                node.dist = 1;
                self.set_active(i as u32);
            } else if node.terminal < 0.0 {
                node.in_sink_tree = true;
                node.parent = TERMINAL;
                node.dist = 1;
                self.set_active(i as u32);
            } else {
                node.parent = NONE;
            }
        }
        self.time = 0;
        while let Some(i) = self.active.pop_front() {
            self.nodes[i as usize].active = false;
            if self.nodes[i as usize].parent == NONE {
                continue;
            }
            let meeting = self.grow(i);
            self.time += 1;
            if let Some(arc) = meeting {
                // i may still have unexplored arcs: keep it first in line.
                if !self.nodes[i as usize].active {
                    self.nodes[i as usize].active = true;
                    self.active.push_front(i);
                }
                self.augment(arc);
                while let Some(o) = self.orphans.pop_front() {
                    self.adopt(o);
                }
            }
        }
        self.solved = true;
        self.flow
    }

    /// Growth stage from active node `i`: returns an arc from the S tree to
    /// the T tree if the trees touch.
    fn grow(&mut self, i: u32) -> Option<u32> {
        let ni = self.nodes[i as usize];
        let mut a = ni.first;
        while a != NONE {
            let arc = self.arcs[a as usize];
            let j = arc.head;
            let open = if ni.in_sink_tree {
                self.arcs[arc.sister as usize].residual
            } else {
                arc.residual
            };
            if open > 0.0 {
                let nj = self.nodes[j as usize];
                if nj.parent == NONE {
                    let node = &mut self.nodes[j as usize];
                    node.in_sink_tree = ni.in_sink_tree;
                    node.parent = arc.sister;
                    node.stamp = ni.stamp;
                    node.dist = ni.dist + 1;
                    self.set_active(j);
                } else if nj.in_sink_tree != ni.in_sink_tree {
                    return Some(if ni.in_sink_tree { arc.sister } else { a });
                } else if nj.stamp <= ni.stamp && nj.dist > ni.dist {
                    // Sec. 3.4: re-hang j closer to its terminal.
                    let node = &mut self.nodes[j as usize];
                    node.parent = arc.sister;
                    node.stamp = ni.stamp;
                    node.dist = ni.dist + 1;
                }
            }
            a = arc.next;
        }
        None
    }

    /// Augments along the path through `middle` (S-tree node -> T-tree node).
    fn augment(&mut self, middle: u32) {
        let mut bottleneck = self.arcs[middle as usize].residual;
        // Source side: walk parents up to the terminal.
        let mut i = self.tail(middle);
        loop {
            let a = self.nodes[i as usize].parent;
            if a == TERMINAL {
                break;
            }
            bottleneck = bottleneck.min(self.arcs[self.arcs[a as usize].sister as usize].residual);
            i = self.arcs[a as usize].head;
        }
        bottleneck = bottleneck.min(self.nodes[i as usize].terminal);
        let mut i = self.arcs[middle as usize].head;
        loop {
            let a = self.nodes[i as usize].parent;
            if a == TERMINAL {
                break;
            }
            bottleneck = bottleneck.min(self.arcs[a as usize].residual);
            i = self.arcs[a as usize].head;
        }
        bottleneck = bottleneck.min(-self.nodes[i as usize].terminal);

        let sister = self.arcs[middle as usize].sister;
        self.arcs[sister as usize].residual += bottleneck;
        self.arcs[middle as usize].residual -= bottleneck;
        let mut i = self.tail(middle);
        loop {
            let a = self.nodes[i as usize].parent;
            if a == TERMINAL {
                break;
            }
            let s = self.arcs[a as usize].sister;
            self.arcs[a as usize].residual += bottleneck;
            self.arcs[s as usize].residual -= bottleneck;
            if self.arcs[s as usize].residual <= 0.0 {
                self.make_orphan_front(i);
            }
            i = self.arcs[a as usize].head;
        }
        self.nodes[i as usize].terminal -= bottleneck;
        if self.nodes[i as usize].terminal <= 0.0 {
            self.make_orphan_front(i);
        }
        let mut i = self.arcs[middle as usize].head;
        loop {
            let a = self.nodes[i as usize].parent;
            if a == TERMINAL {
                break;
            }
            let s = self.arcs[a as usize].sister;
            self.arcs[s as usize].residual += bottleneck;
            self.arcs[a as usize].residual -= bottleneck;
            if self.arcs[a as usize].residual <= 0.0 {
                self.make_orphan_front(i);
            }
            i = self.arcs[a as usize].head;
        }
        self.nodes[i as usize].terminal += bottleneck;
        if self.nodes[i as usize].terminal >= 0.0 {
            self.make_orphan_front(i);
        }
        self.flow += bottleneck;
    }

    fn make_orphan_front(&mut self, i: u32) {
        self.nodes[i as usize].parent = ORPHAN;
        self.orphans.push_front(i);
    }

    fn make_orphan_back(&mut self, i: u32) {
        self.nodes[i as usize].parent = ORPHAN;
        self.orphans.push_back(i);
    }

    /// Adoption stage for orphan `i`: finds the closest valid parent in its
    /// tree (one whose chain reaches the terminal), or frees `i` and orphans
    /// its children.
    fn adopt(&mut self, i: u32) {
        let sink = self.nodes[i as usize].in_sink_tree;
        let mut best_arc = NONE;
        let mut best_dist = u32::MAX;
        let mut a = self.nodes[i as usize].first;
        while a != NONE {
            let arc = self.arcs[a as usize];
            // Residual in the tree's direction: parent -> i for S, i -> parent for T.
            let open = if sink {
                arc.residual
            } else {
                self.arcs[arc.sister as usize].residual
            };
            let j = arc.head;
            let nj = self.nodes[j as usize];
            if open > 0.0 && nj.in_sink_tree == sink && nj.parent != NONE {
                // Walk to the terminal, or to a node already verified now.
                let mut d: u32 = 0;
                let mut k = j;
                let valid = loop {
                    let nk = self.nodes[k as usize];
                    if nk.stamp == self.time {
                        d = d.saturating_add(nk.dist);
                        break true;
                    }
                    let pa = nk.parent;
                    d = d.saturating_add(1);
                    if pa == TERMINAL {
                        let node = &mut self.nodes[k as usize];
                        node.stamp = self.time;
                        node.dist = 1;
                        break true;
                    }
                    if pa == ORPHAN || pa == NONE {
                        break false;
                    }
                    k = self.arcs[pa as usize].head;
                };
                if valid {
                    if d < best_dist {
                        best_arc = a;
                        best_dist = d;
                    }
                    // Mark the path so later walks stop early.
                    let mut k = j;
                    while self.nodes[k as usize].stamp != self.time {
                        let node = &mut self.nodes[k as usize];
                        node.stamp = self.time;
                        node.dist = d;
                        d = d.saturating_sub(1);
                        k = self.arcs[node.parent as usize].head;
                    }
                }
            }
            a = arc.next;
        }
        if best_arc != NONE {
            let node = &mut self.nodes[i as usize];
            node.parent = best_arc;
            node.stamp = self.time;
            node.dist = best_dist.saturating_add(1);
            return;
        }
        self.nodes[i as usize].parent = NONE;
        let mut a = self.nodes[i as usize].first;
        while a != NONE {
            let arc = self.arcs[a as usize];
            let j = arc.head;
            let nj = self.nodes[j as usize];
            if nj.in_sink_tree == sink && nj.parent != NONE {
                let open = if sink {
                    arc.residual
                } else {
                    self.arcs[arc.sister as usize].residual
                };
                if open > 0.0 {
                    self.set_active(j);
                }
                if nj.parent != TERMINAL
                    && nj.parent != ORPHAN
                    && self.arcs[nj.parent as usize].head == i
                {
                    self.make_orphan_back(j);
                }
            }
            a = arc.next;
        }
    }

    /// After [`MaxFlow::solve`]: whether node `i` is on the source side of
    /// the minimum cut. Nodes in neither tree go to the source side (any
    /// choice gives a minimum cut; this is Boykov-Kolmogorov's default).
    pub fn is_source_side(&self, i: usize) -> bool {
        let node = &self.nodes[i];
        !(node.parent != NONE && node.in_sink_tree)
    }
}

/// Edmonds-Karp max flow on a dense capacity matrix (`n x n`, rows first,
/// `cap[i * n + j]` from i to j) between `source` and `sink`: the slow,
/// obviously correct twin of [`MaxFlow`] for tests. Returns the flow value
/// and the source side of a minimum cut.
pub fn edmonds_karp(n: usize, cap: &[f64], source: usize, sink: usize) -> Result<(f64, Vec<bool>)> {
    if cap.len() != n * n || source >= n || sink >= n || source == sink {
        return Err(Error::input(
            "Edmonds-Karp: need an n x n capacity matrix and distinct source and sink below n",
        ));
    }
    let mut r = cap.to_vec();
    let mut flow = 0.0;
    loop {
        let mut prev = vec![usize::MAX; n];
        prev[source] = source;
        let mut queue = VecDeque::from([source]);
        while let Some(u) = queue.pop_front() {
            for v in 0..n {
                if prev[v] == usize::MAX && r[u * n + v] > 0.0 {
                    prev[v] = u;
                    queue.push_back(v);
                }
            }
        }
        if prev[sink] == usize::MAX {
            let side = prev.iter().map(|&p| p != usize::MAX).collect();
            return Ok((flow, side));
        }
        let mut b = f64::INFINITY;
        let mut v = sink;
        while v != source {
            let u = prev[v];
            b = b.min(r[u * n + v]);
            v = u;
        }
        let mut v = sink;
        while v != source {
            let u = prev[v];
            r[u * n + v] -= b;
            r[v * n + u] += b;
            v = u;
        }
        flow += b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_edmonds_karp_on_random_graphs_and_cuts_are_valid() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for trial in 0..300 {
            let n: usize = rng.random_range(2..14);
            let integer = trial % 2 == 0;
            let draw = |rng: &mut ChaCha8Rng| {
                if integer {
                    rng.random_range(0..6) as f64
                } else {
                    rng.random_range(0.0..3.0)
                }
            };
            // Dense matrix over n nodes + source (n) + sink (n + 1).
            let m = n + 2;
            let mut cap = vec![0.0; m * m];
            let mut g = MaxFlow::new(n).unwrap();
            for i in 0..n {
                for j in i + 1..n {
                    if rng.random_bool(0.4) {
                        let (a, b) = (draw(&mut rng), draw(&mut rng));
                        g.add_edge(i, j, a, b).unwrap();
                        cap[i * m + j] += a;
                        cap[j * m + i] += b;
                    }
                }
                if rng.random_bool(0.6) {
                    let (s, t) = (
                        draw(&mut rng),
                        if rng.random_bool(0.5) {
                            draw(&mut rng)
                        } else {
                            0.0
                        },
                    );
                    g.add_terminal(i, s, t).unwrap();
                    cap[n * m + i] += s;
                    cap[i * m + n + 1] += t;
                }
            }
            let (want, _) = edmonds_karp(m, &cap, n, n + 1).unwrap();
            let got = g.solve();
            assert!(
                (got - want).abs() < 1e-9 * (1.0 + want),
                "trial {trial}: {got} vs {want}"
            );
            // The cut's capacity equals the flow.
            let side: Vec<bool> = (0..m)
                .map(|v| {
                    if v == n {
                        true
                    } else if v == n + 1 {
                        false
                    } else {
                        g.is_source_side(v)
                    }
                })
                .collect();
            let mut cut = 0.0;
            for u in 0..m {
                for v in 0..m {
                    if side[u] && !side[v] {
                        cut += cap[u * m + v];
                    }
                }
            }
            assert!(
                (cut - want).abs() < 1e-9 * (1.0 + want),
                "trial {trial}: cut {cut} vs flow {want}"
            );
            assert_eq!(g.solve(), got);
        }
    }

    #[test]
    fn grid_segmentation_and_errors() {
        // A 20 x 20 grid: left half pulled to the source, right to the sink.
        let (w, h) = (20, 20);
        let mut g = MaxFlow::new(w * h).unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if x + 1 < w {
                    g.add_edge(i, i + 1, 1.0, 1.0).unwrap();
                }
                if y + 1 < h {
                    g.add_edge(i, i + w, 1.0, 1.0).unwrap();
                }
                if x < 10 {
                    g.add_terminal(i, 5.0, 0.0).unwrap();
                } else {
                    g.add_terminal(i, 0.0, 5.0).unwrap();
                }
            }
        }
        assert_eq!(g.solve(), 20.0);
        assert!((0..w * h).all(|i| g.is_source_side(i) == (i % w < 10)));
        assert!(g.add_edge(0, 0, 1.0, 1.0).is_err());
        assert!(g.add_edge(0, 1, -1.0, 1.0).is_err());
        assert!(g.add_terminal(0, f64::NAN, 0.0).is_err());
        assert!(g.add_terminal(w * h, 1.0, 0.0).is_err());
    }
}
