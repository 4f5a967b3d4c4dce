//! Chain resampling of the dense skeleton (RfM Sec. 4.1): joint density is
//! tied to the voxel grid, so each chain is thinned greedily from its leaf
//! end until consecutive joints are at least `d_min` apart.

use glam::Vec3;

use super::bones::children_of;

/// A rooted joint tree, parents first (`parents[i] < i` or `None`).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTree {
    pub positions: Vec<Vec3>,
    pub parents: Vec<Option<usize>>,
}

/// Removes intermediate joints of every chain (maximal path whose inner
/// joints have exactly one child) so that consecutive kept joints are at
/// least `d_min` apart. The root, leaves and branch joints are always kept.
/// Walking from the chain's lower end (the leaf side) upward, a joint is kept
/// when it is at least `d_min` from the last kept joint and from the chain's
/// upper end. Returns the reduced tree (parents first) and, for each kept
/// joint, its index in the input.
pub fn resample_chains(tree: &JointTree, d_min: f32) -> (JointTree, Vec<usize>) {
    let n = tree.positions.len();
    let children = children_of(&tree.parents);
    let is_key = |i: usize| tree.parents[i].is_none() || children[i].len() != 1;
    let mut keep = vec![false; n];
    for i in 0..n {
        if is_key(i) {
            keep[i] = true;
        }
    }
    // Each chain runs from a key joint's child down to the next key joint.
    for top in 0..n {
        if !is_key(top) {
            continue;
        }
        for &first in &children[top] {
            let mut path = vec![first];
            let mut node = first;
            while !is_key(node) {
                node = children[node][0];
                path.push(node);
            }
            // path ends at a key joint (kept); walk upward from it.
            let upper = tree.positions[top];
            let mut last = tree.positions[node];
            for &j in path.iter().rev().skip(1) {
                let p = tree.positions[j];
                if (p - last).length() >= d_min && (p - upper).length() >= d_min {
                    keep[j] = true;
                    last = p;
                }
            }
        }
    }
    let kept: Vec<usize> = (0..n).filter(|&i| keep[i]).collect();
    let mut new_index = vec![usize::MAX; n];
    for (k, &i) in kept.iter().enumerate() {
        new_index[i] = k;
    }
    let parents = kept
        .iter()
        .map(|&i| {
            let mut p = tree.parents[i];
            while let Some(q) = p {
                if keep[q] {
                    break;
                }
                p = tree.parents[q];
            }
            p.map(|q| new_index[q])
        })
        .collect();
    let positions = kept.iter().map(|&i| tree.positions[i]).collect();
    (JointTree { positions, parents }, kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_line_is_thinned_to_d_min_spacing() {
        // Root at z=0, a straight chain of 101 joints spaced 0.005.
        let positions: Vec<Vec3> = (0..101).map(|k| Vec3::Z * 0.005 * k as f32).collect();
        let parents = (0..101)
            .map(|k| if k == 0 { None } else { Some(k - 1) })
            .collect();
        let (out, kept) = resample_chains(&JointTree { positions, parents }, 0.02);
        assert_eq!(kept.first(), Some(&0));
        assert_eq!(kept.last(), Some(&100));
        for (i, p) in out.parents.iter().enumerate() {
            if let Some(p) = *p {
                let d = (out.positions[i] - out.positions[p]).length();
                assert!(d >= 0.02 - 1e-6, "joints {p}-{i} only {d} apart");
                assert!(d <= 0.03, "gap {d} too large for a uniform chain");
            }
        }
        assert!(out
            .parents
            .iter()
            .enumerate()
            .all(|(i, p)| p.is_none_or(|p| p < i)));
    }

    #[test]
    fn branch_and_leaf_joints_survive() {
        // 0 - 1 - 2 (branch) with two close leaves 3 and 4.
        let positions = vec![
            Vec3::ZERO,
            Vec3::Z * 0.001,
            Vec3::Z * 0.002,
            Vec3::new(0.001, 0.0, 0.003),
            Vec3::new(-0.001, 0.0, 0.003),
        ];
        let parents = vec![None, Some(0), Some(1), Some(2), Some(2)];
        let (out, kept) = resample_chains(&JointTree { positions, parents }, 0.02);
        assert_eq!(kept, vec![0, 2, 3, 4]);
        assert_eq!(out.parents, vec![None, Some(0), Some(1), Some(1)]);
    }
}
