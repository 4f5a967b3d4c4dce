//! From a pruned dense skeleton to Blender bones: chains between active
//! joints become single rigid bones (RfM Sec. 4.3, "Skeleton Postprocess"),
//! named from their place in the tree with `.L`/`.R` on mirrored pairs.

use glam::Vec3;

/// One output bone: the chain of dense nodes from `head_node` (an active
/// articulation joint, or the root) down to `tail_node` (the next active
/// joint or a leaf). `members` are the dense nodes whose skin weights the
/// bone sums: every node strictly below `head_node` up to and including
/// `tail_node`, because those nodes all move rigidly with the chain once the
/// inactive joints between them are locked to their mean pose (Eq. 10 with
/// z = 0).
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    pub head_node: usize,
    pub tail_node: usize,
    pub members: Vec<usize>,
    /// Index of the parent chain (the chain whose `tail_node` is this
    /// chain's `head_node`), `None` for chains leaving the root.
    pub parent: Option<usize>,
}

/// Children lists of a parent array.
pub fn children_of(parents: &[Option<usize>]) -> Vec<Vec<usize>> {
    let mut ch = vec![Vec::new(); parents.len()];
    for (i, p) in parents.iter().enumerate() {
        if let Some(p) = *p {
            if p < parents.len() {
                ch[p].push(i);
            }
        }
    }
    ch
}

/// Splits a rooted tree into rigid chains. `active[n]` marks articulation
/// joints; the root, branch points (several children) are always chain
/// ends as well, so a chain never spans a fork. Chains are listed parents
/// first (a depth-first order from the root).
pub fn split_chains(parents: &[Option<usize>], active: &[bool]) -> Vec<Chain> {
    let children = children_of(parents);
    let is_end = |n: usize| active[n] || parents[n].is_none() || children[n].len() != 1;
    let mut chains: Vec<Chain> = Vec::new();
    // Stack of (chain start node, parent chain index).
    let mut stack: Vec<(usize, Option<usize>)> = parents
        .iter()
        .enumerate()
        .filter(|(_, p)| p.is_none())
        .map(|(i, _)| (i, None))
        .collect();
    stack.reverse();
    while let Some((head, parent_chain)) = stack.pop() {
        // One chain per child of `head`, in child order; their subtrees are
        // visited in the same order (pushed reversed onto the stack).
        let mut next = Vec::new();
        for &first in &children[head] {
            let mut members = vec![first];
            let mut node = first;
            while !is_end(node) {
                node = children[node][0];
                members.push(node);
            }
            chains.push(Chain {
                head_node: head,
                tail_node: node,
                members,
                parent: parent_chain,
            });
            let idx = chains.len() - 1;
            if !children[node].is_empty() {
                next.push((node, Some(idx)));
            }
        }
        stack.extend(next.into_iter().rev());
    }
    chains
}

/// Mirrored pairs among bones given their head and tail positions in a
/// frame whose symmetry plane is x = `mirror_x`: a bone on +X whose mirror
/// image (x reflected) matches a bone on -X within `tolerance` at both ends
/// is paired with the closest such bone. `partner[b]` is `b`'s pair, or
/// `None` for central and unpaired bones; pairing is symmetric.
pub fn mirror_partners(
    heads: &[Vec3],
    tails: &[Vec3],
    mirror_x: f32,
    tolerance: f32,
) -> Vec<Option<usize>> {
    let n = heads.len();
    let mirror = |p: Vec3| Vec3::new(2.0 * mirror_x - p.x, p.y, p.z);
    let mid = |i: usize| (heads[i] + tails[i]) * 0.5;
    let mut partner: Vec<Option<usize>> = vec![None; n];
    for i in 0..n {
        if mid(i).x - mirror_x <= tolerance * 0.5 {
            continue;
        }
        let (mh, mt) = (mirror(heads[i]), mirror(tails[i]));
        let best = (0..n)
            .filter(|&j| j != i && partner[j].is_none() && mid(j).x < mirror_x)
            .map(|j| (j, (heads[j] - mh).length().max((tails[j] - mt).length())))
            .filter(|&(_, d)| d <= tolerance)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((j, _)) = best {
            partner[i] = Some(j);
            partner[j] = Some(i);
        }
    }
    partner
}

/// Names for bones given their head and tail positions in a frame whose
/// symmetry plane is x = `mirror_x` (characters' left side on +X).
///
/// Pairs from [`mirror_partners`] are named `<base>.L` (on +X) and
/// `<base>.R`; other bones are central. Base names are `root` for the
/// parentless bones and otherwise `bone.<depth>.<index>` by depth in the bone
/// tree and order of appearance, so names are stable for the same input.
pub fn name_bones(
    heads: &[Vec3],
    tails: &[Vec3],
    parents: &[Option<usize>],
    mirror_x: f32,
    tolerance: f32,
) -> Vec<String> {
    let n = heads.len();
    let mid = |i: usize| (heads[i] + tails[i]) * 0.5;
    let partner = mirror_partners(heads, tails, mirror_x, tolerance);
    let depth: Vec<usize> = {
        let mut d = vec![0usize; n];
        for i in 0..n {
            d[i] = parents[i].filter(|&p| p < i).map_or(0, |p| d[p] + 1);
        }
        d
    };
    let mut counter_at_depth: std::collections::HashMap<usize, usize> = Default::default();
    let mut names: Vec<Option<String>> = vec![None; n];
    for i in 0..n {
        if names[i].is_some() {
            continue;
        }
        let base = if parents[i].is_none() {
            let k = counter_at_depth.entry(usize::MAX).or_insert(0);
            *k += 1;
            if *k == 1 {
                "root".to_string()
            } else {
                format!("root.{:03}", *k - 1)
            }
        } else {
            let k = counter_at_depth.entry(depth[i]).or_insert(0);
            *k += 1;
            format!("bone.{:02}.{:02}", depth[i], *k)
        };
        match partner[i] {
            Some(j) => {
                let (left, right) = if mid(i).x >= mid(j).x { (i, j) } else { (j, i) };
                names[left] = Some(format!("{base}.L"));
                names[right] = Some(format!("{base}.R"));
            }
            None => names[i] = Some(base),
        }
    }
    names
        .into_iter()
        .enumerate()
        .map(|(i, s)| s.unwrap_or_else(|| format!("bone.{i}")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    //      0 (root)
    //      |
    //      1  (inactive)
    //      |
    //      2  (active, fork)
    //     / \
    //    3   5
    //    |   |
    //    4   6
    fn tree() -> Vec<Option<usize>> {
        vec![None, Some(0), Some(1), Some(2), Some(3), Some(2), Some(5)]
    }

    #[test]
    fn chains_span_inactive_joints_and_stop_at_forks() {
        let parents = tree();
        let active = vec![true, false, true, false, false, false, false];
        let chains = split_chains(&parents, &active);
        assert_eq!(chains.len(), 3);
        assert_eq!(
            chains[0],
            Chain {
                head_node: 0,
                tail_node: 2,
                members: vec![1, 2],
                parent: None
            }
        );
        assert_eq!(chains[1].members, vec![3, 4]);
        assert_eq!(chains[1].parent, Some(0));
        assert_eq!(chains[2].members, vec![5, 6]);
        // Every non-root node belongs to exactly one chain.
        let mut all: Vec<usize> = chains.iter().flat_map(|c| c.members.clone()).collect();
        all.sort();
        assert_eq!(all, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn forks_end_chains_even_when_inactive() {
        let parents = tree();
        let active = vec![true, false, false, false, false, false, false];
        let chains = split_chains(&parents, &active);
        assert_eq!(
            chains.len(),
            3,
            "the fork at node 2 must split chains: {chains:?}"
        );
    }

    #[test]
    fn mirrored_bones_get_left_right_suffixes() {
        let heads = vec![
            Vec3::ZERO,
            Vec3::new(0.2, 0.0, 1.0),
            Vec3::new(-0.2, 0.0, 1.0),
        ];
        let tails = vec![Vec3::Z, Vec3::new(0.5, 0.0, 0.8), Vec3::new(-0.5, 0.0, 0.8)];
        let parents = vec![None, Some(0), Some(0)];
        let names = name_bones(&heads, &tails, &parents, 0.0, 0.05);
        assert_eq!(names[0], "root");
        assert_eq!(names[1], "bone.01.01.L");
        assert_eq!(names[2], "bone.01.01.R");
        let unique: std::collections::HashSet<_> = names.iter().collect();
        assert_eq!(unique.len(), 3);
    }

    #[test]
    fn asymmetric_bones_stay_central() {
        let heads = vec![
            Vec3::ZERO,
            Vec3::new(0.2, 0.0, 1.0),
            Vec3::new(-0.2, 0.3, 1.0),
        ];
        let tails = vec![Vec3::Z, Vec3::new(0.5, 0.0, 0.8), Vec3::new(-0.5, 0.4, 0.8)];
        let names = name_bones(&heads, &tails, &[None, Some(0), Some(0)], 0.0, 0.05);
        assert!(
            !names[1].ends_with(".L") && !names[2].ends_with(".R"),
            "{names:?}"
        );
        assert_ne!(names[1], names[2]);
    }
}
