//! Tree utilities over a parent array sorted parents first (the invariant
//! [`super::Skeleton::new`] checks): children lists, depths, tree distances
//! (the graph distance d_T of RfM Eq. 9) and chains of single-child joints.
//!
//! Functions take a bare parent slice so the dense candidate skeletons of
//! rig-from-motion (hundreds of joints, no names) can use them too. Each one
//! requires `parents[i] < i` where present; [`validate_parents`] checks it.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use crate::error::{Error, Result};

/// Checks that `parents` is sorted parents first (`parents[i] < i`).
pub fn validate_parents(parents: &[Option<usize>]) -> Result<()> {
    for (i, p) in parents.iter().enumerate() {
        if let Some(p) = *p {
            if p >= i {
                return Err(Error::input(format!(
                    "joint {i} has parent {p}; joints must be sorted parents first (parent index < child index)"
                )));
            }
        }
    }
    Ok(())
}

/// Children of every joint, each list in increasing index order.
pub fn children(parents: &[Option<usize>]) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); parents.len()];
    for (i, p) in parents.iter().enumerate() {
        if let Some(p) = *p {
            out[p].push(i);
        }
    }
    out
}

/// Depth of every joint: 0 for roots, parent's depth + 1 otherwise.
pub fn depths(parents: &[Option<usize>]) -> Vec<usize> {
    let mut d = vec![0usize; parents.len()];
    for i in 0..parents.len() {
        if let Some(p) = parents[i] {
            d[i] = d[p] + 1;
        }
    }
    d
}

/// Number of edges on the tree path between joints `a` and `b`, or `None`
/// when they lie in different trees (a forest with several roots). Walks up
/// from the deeper joint to the lowest common ancestor: O(depth).
pub fn tree_distance(
    parents: &[Option<usize>],
    depth: &[usize],
    a: usize,
    b: usize,
) -> Option<usize> {
    let (mut a, mut b) = (a, b);
    let mut dist = 0;
    while a != b {
        // The deeper joint cannot be an ancestor of the other: step it up.
        if depth[a] >= depth[b] {
            a = parents[a]?;
        } else {
            b = parents[b]?;
        }
        dist += 1;
    }
    Some(dist)
}

/// All pairwise tree distances (`usize::MAX` between different trees), by
/// one breadth-first pass per joint: O(n²) time and memory, for the dense
/// candidate skeletons of RfM Eq. 9.
pub fn tree_distance_matrix(parents: &[Option<usize>]) -> Vec<Vec<usize>> {
    let n = parents.len();
    let kids = children(parents);
    let mut out = vec![vec![usize::MAX; n]; n];
    let mut queue = std::collections::VecDeque::new();
    for (s, row) in out.iter_mut().enumerate() {
        row[s] = 0;
        queue.clear();
        queue.push_back(s);
        while let Some(u) = queue.pop_front() {
            let du = row[u];
            let nbrs = parents[u].into_iter().chain(kids[u].iter().copied());
            for v in nbrs {
                if row[v] == usize::MAX {
                    row[v] = du + 1;
                    queue.push_back(v);
                }
            }
        }
    }
    out
}

/// Maximal chains: paths that start at a root or at a child of a branching
/// joint (0 or >= 2 children above it) and continue through joints with
/// exactly one child. Every joint lies in exactly one chain; chains are
/// listed in order of their first joint, joints top-down.
pub fn chains(parents: &[Option<usize>]) -> Vec<Vec<usize>> {
    let kids = children(parents);
    let mut out = Vec::new();
    for start in 0..parents.len() {
        let starts_chain = match parents[start] {
            None => true,
            Some(p) => kids[p].len() != 1,
        };
        if !starts_chain {
            continue;
        }
        let mut chain = vec![start];
        let mut cur = start;
        while kids[cur].len() == 1 {
            cur = kids[cur][0];
            chain.push(cur);
        }
        out.push(chain);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    // 0 -> 1 -> 2 -> 3, 1 -> 4 -> 5, and a second root 6 -> 7.
    fn forest() -> Vec<Option<usize>> {
        vec![
            None,
            Some(0),
            Some(1),
            Some(2),
            Some(1),
            Some(4),
            None,
            Some(6),
        ]
    }

    #[test]
    fn children_depths_and_chains() {
        let p = forest();
        assert!(validate_parents(&p).is_ok());
        assert!(validate_parents(&[None, Some(2), Some(0)]).is_err());
        assert_eq!(children(&p)[1], vec![2, 4]);
        assert_eq!(depths(&p), vec![0, 1, 2, 3, 2, 3, 0, 1]);
        assert_eq!(
            chains(&p),
            vec![vec![0, 1], vec![2, 3], vec![4, 5], vec![6, 7]]
        );
    }

    #[test]
    fn tree_distance_agrees_with_bfs_matrix() {
        let p = forest();
        let d = depths(&p);
        let m = tree_distance_matrix(&p);
        for a in 0..p.len() {
            for b in 0..p.len() {
                let want = if m[a][b] == usize::MAX {
                    None
                } else {
                    Some(m[a][b])
                };
                assert_eq!(tree_distance(&p, &d, a, b), want, "{a} {b}");
            }
        }
        assert_eq!(m[3][5], 4);
        assert_eq!(m[0][7], usize::MAX);
    }
}
