//! Skeleton post-process (RfM Sec. 4.3, "Skeleton Postprocess"): prune
//! joints whose Hard Concrete logit is below zero, merge nearby active
//! joints with DBSCAN, merge neighbouring junctions within `d_junction` to
//! their mean, and turn each rigid run of dense nodes into one bone whose
//! weight is the sum of its nodes' dense RBF weights.

use glam::Vec3;

use super::bones::children_of;
use super::resample::JointTree;
use super::Config;
use crate::error::Result;
use crate::graph::dbscan;

/// The pruned skeleton, parents first, bone 0 the root bone.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalSkeleton {
    /// Bone heads and tails in normalised units.
    pub heads: Vec<Vec3>,
    pub tails: Vec<Vec3>,
    pub parents: Vec<Option<usize>>,
    /// Bone each dense node's skin weight is summed into.
    pub node_bone: Vec<u32>,
    /// A dense node that moves rigidly with each bone (its motion seeds the
    /// refinement).
    pub representative: Vec<usize>,
    /// Active joints left after pruning, before merging.
    pub active_after_pruning: usize,
}

/// Length of the root bone (normalised units): it only carries the root
/// motion, so any short length pointing up will do.
pub const ROOT_BONE_LENGTH: f32 = 0.1;

struct Region {
    head: usize,
    members: Vec<usize>,
    kept_boundary: Vec<usize>,
}

/// The nodes moving with the edge `head -> first`: `first`'s subtree down
/// to (and including) the next kept nodes.
fn region(children: &[Vec<usize>], kept: &[bool], head: usize, first: usize) -> Region {
    let mut members = Vec::new();
    let mut boundary = Vec::new();
    let mut stack = vec![first];
    while let Some(n) = stack.pop() {
        members.push(n);
        if kept[n] {
            boundary.push(n);
            continue;
        }
        stack.extend(children[n].iter().rev());
    }
    members.sort_unstable();
    boundary.sort_unstable();
    Region {
        head,
        members,
        kept_boundary: boundary,
    }
}

fn depth_of(parents: &[Option<usize>]) -> Vec<usize> {
    let mut d = vec![0usize; parents.len()];
    for i in 0..parents.len() {
        d[i] = parents[i].map_or(0, |p| d[p] + 1);
    }
    d
}

/// Lowest common ancestor of `nodes` (all in one subtree).
fn lowest_common_ancestor(parents: &[Option<usize>], depth: &[usize], nodes: &[usize]) -> usize {
    let mut a = nodes[0];
    for &b0 in &nodes[1..] {
        let mut b = b0;
        while depth[a] > depth[b] {
            a = parents[a].unwrap_or(a);
        }
        while depth[b] > depth[a] {
            b = parents[b].unwrap_or(b);
        }
        while a != b {
            match (parents[a], parents[b]) {
                (Some(pa), Some(pb)) => {
                    a = pa;
                    b = pb;
                }
                _ => break,
            }
        }
    }
    a
}

/// Prunes, merges and splits the dense tree into bones.
pub fn finalise(tree: &JointTree, logits: &[f32], config: &Config) -> Result<FinalSkeleton> {
    let n = tree.positions.len();
    let children = children_of(&tree.parents);
    let depth = depth_of(&tree.parents);
    let mut pos = tree.positions.clone();
    // 1. Prune: a joint articulates its children, so leaves carry no gate.
    let mut kept: Vec<bool> = (0..n)
        .map(|i| {
            tree.parents[i].is_none()
                || (logits[i] >= config.prune_logit && !children[i].is_empty())
        })
        .collect();
    let active_after_pruning = kept.iter().filter(|&&k| k).count();

    // 2. DBSCAN over the kept joints: each cluster keeps its shallowest
    // member, moved to the cluster's mean.
    let kept_ids: Vec<usize> = (0..n).filter(|&i| kept[i]).collect();
    if kept_ids.len() > 1 && config.dbscan_eps > 0.0 {
        let flat: Vec<f64> = kept_ids
            .iter()
            .flat_map(|&i| [pos[i].x as f64, pos[i].y as f64, pos[i].z as f64])
            .collect();
        let labels = dbscan(&flat, 3, config.dbscan_eps as f64, 1)?;
        let mut clusters: std::collections::BTreeMap<i32, Vec<usize>> = Default::default();
        for (k, &l) in labels.iter().enumerate() {
            if l >= 0 {
                clusters.entry(l).or_default().push(kept_ids[k]);
            }
        }
        for members in clusters.values().filter(|m| m.len() > 1) {
            let rep = *members
                .iter()
                .min_by_key(|&&m| (depth[m], m))
                .unwrap_or(&members[0]);
            let mean = members
                .iter()
                .fold(Vec3::ZERO, |a, &m| a + tree.positions[m])
                / members.len() as f32;
            for &m in members {
                if m != rep && tree.parents[m].is_some() {
                    kept[m] = false;
                }
            }
            pos[rep] = if tree.parents[rep].is_none() {
                tree.positions[rep]
            } else {
                mean
            };
        }
    }

    // 3. Junction merging: a kept branch joint within d_junction of its
    // nearest kept ancestor junction merges into it: both move to their mean
    // and the short run between them becomes rigid with the ancestor's
    // bone, while the merged joint keeps articulating its own branches (the
    // hip or shoulder articulation of a limb sits at its branch joint).
    let mut alias: Vec<Option<usize>> = vec![None; n];
    let resolve = |alias: &[Option<usize>], mut x: usize| {
        while let Some(a) = alias[x] {
            x = a;
        }
        x
    };
    loop {
        let outgoing = |k: usize| children[k].len();
        let mut merged = false;
        for b in 0..n {
            if !kept[b] || alias[b].is_some() || tree.parents[b].is_none() || outgoing(b) < 2 {
                continue;
            }
            let mut up = tree.parents[b];
            while let Some(x) = up {
                if kept[x] {
                    break;
                }
                up = tree.parents[x];
            }
            let Some(a) = up.map(|x| resolve(&alias, x)) else {
                continue;
            };
            let a_is_junction = outgoing(a) >= 2 || tree.parents[a].is_none();
            if a_is_junction && (pos[a] - pos[b]).length() < config.d_junction {
                alias[b] = Some(a);
                let mean = if tree.parents[a].is_some() {
                    (pos[a] + pos[b]) * 0.5
                } else {
                    pos[a]
                };
                pos[a] = mean;
                for x in 0..n {
                    if resolve(&alias, x) == a {
                        pos[x] = mean;
                    }
                }
                merged = true;
                break;
            }
        }
        if !merged {
            break;
        }
    }

    // 4. Bones: the root bone, then one bone per outgoing edge of each kept
    // joint, breadth-first so parents come first.
    let root = (0..n).find(|&i| tree.parents[i].is_none()).unwrap_or(0);
    let mut heads = vec![pos[root]];
    let mut tails = vec![pos[root] + Vec3::Z * ROOT_BONE_LENGTH];
    let mut parents: Vec<Option<usize>> = vec![None];
    let mut representative = vec![root];
    let mut node_bone = vec![0u32; n];
    // Bone owning each kept joint's own position (the joint moves with it).
    let mut bone_of_kept = vec![usize::MAX; n];
    bone_of_kept[root] = 0;
    let mut queue = std::collections::VecDeque::from([root]);
    let tiny = 2.0 * config.d_min;
    while let Some(k) = queue.pop_front() {
        let owner = bone_of_kept[k];
        for &first in &children[k] {
            let r = region(&children, &kept, k, first);
            if !r.kept_boundary.is_empty()
                && r.kept_boundary
                    .iter()
                    .all(|&b| resolve(&alias, b) == resolve(&alias, k))
            {
                // The run to joints merged into `k`: rigid with `k`'s own bone;
                // the merged joints' branches leave from `k`'s position.
                for &m in &r.members {
                    node_bone[m] = owner as u32;
                }
                for &b in &r.kept_boundary {
                    bone_of_kept[b] = owner;
                    queue.push_back(b);
                }
                continue;
            }
            let extent = r
                .members
                .iter()
                .map(|&m| (pos[m] - pos[r.head]).length())
                .fold(0.0f32, f32::max);
            if r.kept_boundary.is_empty() && extent < tiny {
                // A short rigid spur: it moves with the joint it hangs from.
                for &m in &r.members {
                    node_bone[m] = owner as u32;
                }
                continue;
            }
            let tail_node = match r.kept_boundary.len() {
                0 => *r
                    .members
                    .iter()
                    .max_by(|&&a, &&b| {
                        (pos[a] - pos[k])
                            .length()
                            .total_cmp(&(pos[b] - pos[k]).length())
                            .then(b.cmp(&a))
                    })
                    .unwrap_or(&first),
                1 => r.kept_boundary[0],
                _ => lowest_common_ancestor(&tree.parents, &depth, &r.kept_boundary),
            };
            let bone = heads.len();
            heads.push(pos[k]);
            let mut tail = pos[tail_node];
            if (tail - pos[k]).length() < 1e-4 {
                tail = pos[k] + Vec3::Z * config.d_min;
            }
            tails.push(tail);
            parents.push(Some(owner));
            representative.push(first);
            for &m in &r.members {
                node_bone[m] = bone as u32;
            }
            for &b in &r.kept_boundary {
                bone_of_kept[b] = bone;
                queue.push_back(b);
            }
        }
    }
    node_bone[root] = 0;
    Ok(FinalSkeleton {
        heads,
        tails,
        parents,
        node_bone,
        representative,
        active_after_pruning,
    })
}

/// What [`finalise_within`] did to meet a bone budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// The pruning threshold used (`Config::prune_logit` when the budget
    /// held without raising it).
    pub prune_logit: f32,
    /// Whether the rig has at most the budget's bones (false: even the
    /// highest threshold left more; the rig with the fewest is returned).
    pub met: bool,
}

/// [`finalise`] with at most `max_bones` bones (0: no limit): when the
/// paper's threshold leaves more, the pruning threshold rises to the
/// lowest gate logit that meets the budget, so the joints the gates were
/// least sure of go first (Sec. 4.3 ranks joints by their logits).
pub fn finalise_within(
    tree: &JointTree,
    logits: &[f32],
    config: &Config,
    max_bones: usize,
) -> Result<(FinalSkeleton, Budget)> {
    let fin = finalise(tree, logits, config)?;
    if max_bones == 0 || fin.heads.len() <= max_bones {
        let budget = Budget {
            prune_logit: config.prune_logit,
            met: true,
        };
        return Ok((fin, budget));
    }
    let children = children_of(&tree.parents);
    let mut thresholds: Vec<f32> = (0..tree.positions.len())
        .filter(|&i| tree.parents[i].is_some() && !children[i].is_empty())
        .map(|i| logits[i])
        .filter(|&l| l > config.prune_logit)
        .collect();
    thresholds.sort_by(f32::total_cmp);
    thresholds.dedup();
    // Above every logit only the root is kept.
    thresholds.push(f32::MAX);
    let at = |threshold: f32| {
        let c = Config {
            prune_logit: threshold,
            ..config.clone()
        };
        finalise(tree, logits, &c)
    };
    // Removing kept joints only merges bones, so the count falls as the
    // threshold rises: the lowest threshold within budget, by bisection.
    let (mut lo, mut hi) = (0usize, thresholds.len() - 1);
    let mut best = at(thresholds[hi])?;
    if best.heads.len() > max_bones {
        let budget = Budget {
            prune_logit: thresholds[hi],
            met: false,
        };
        return Ok((best, budget));
    }
    while lo < hi {
        let mid = (lo + hi) / 2;
        let trial = at(thresholds[mid])?;
        if trial.heads.len() <= max_bones {
            hi = mid;
            best = trial;
        } else {
            lo = mid + 1;
        }
    }
    let budget = Budget {
        prune_logit: thresholds[hi],
        met: best.heads.len() <= max_bones,
    };
    Ok((best, budget))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An "L": root at the origin, a dense chain up to a corner at z = 1,
    /// then along +x to x = 1, joints every 0.1.
    fn elbow() -> JointTree {
        let mut positions = vec![Vec3::ZERO];
        let mut parents = vec![None];
        for k in 1..=10 {
            positions.push(Vec3::Z * 0.1 * k as f32);
            parents.push(Some(k - 1));
        }
        for k in 1..=10 {
            positions.push(Vec3::new(0.1 * k as f32, 0.0, 1.0));
            parents.push(Some(positions.len() - 2));
        }
        JointTree { positions, parents }
    }

    #[test]
    fn only_the_active_corner_survives_and_weights_split_there() {
        let tree = elbow();
        let mut logits = vec![-3.0f32; tree.positions.len()];
        logits[10] = 4.0; // the corner at (0, 0, 1)
        let cfg = Config {
            dbscan_eps: 0.0,
            ..Config::default()
        };
        let fin = finalise(&tree, &logits, &cfg).unwrap();
        // root bone, the vertical chain, the horizontal chain.
        assert_eq!(fin.heads.len(), 3, "{fin:?}");
        assert_eq!(fin.parents, vec![None, Some(0), Some(1)]);
        assert!((fin.tails[1] - Vec3::Z).length() < 1e-6);
        assert!((fin.heads[2] - Vec3::Z).length() < 1e-6);
        assert!((fin.tails[2] - Vec3::new(1.0, 0.0, 1.0)).length() < 1e-6);
        // Nodes 1..=10 move with the vertical bone, 11..=20 with the other.
        assert!(fin.node_bone[1..=10].iter().all(|&b| b == 1));
        assert!(fin.node_bone[11..].iter().all(|&b| b == 2));
        assert_eq!(fin.node_bone[0], 0);
    }

    #[test]
    fn nearby_active_joints_merge_into_one() {
        let tree = elbow();
        let mut logits = vec![-3.0f32; tree.positions.len()];
        logits[9] = 4.0;
        logits[10] = 4.0;
        let cfg = Config {
            dbscan_eps: 0.15,
            ..Config::default()
        };
        let fin = finalise(&tree, &logits, &cfg).unwrap();
        assert_eq!(
            fin.heads.len(),
            3,
            "two neighbours 0.1 apart are one joint: {fin:?}"
        );
        assert!(
            (fin.heads[2] - Vec3::new(0.0, 0.0, 0.95)).length() < 1e-5,
            "{:?}",
            fin.heads
        );
    }

    #[test]
    fn a_bone_budget_drops_the_least_certain_joints_first() {
        let tree = elbow();
        let mut logits = vec![-3.0f32; tree.positions.len()];
        logits[5] = 1.0; // mid-way up the vertical chain
        logits[10] = 4.0; // the corner
        logits[15] = 2.0; // mid-way along the horizontal chain
        let cfg = Config {
            dbscan_eps: 0.0,
            ..Config::default()
        };
        let (all, b) = finalise_within(&tree, &logits, &cfg, 0).unwrap();
        assert_eq!((all.heads.len(), b.met, b.prune_logit), (5, true, 0.0));
        let (four, b) = finalise_within(&tree, &logits, &cfg, 4).unwrap();
        assert_eq!((four.heads.len(), b.met, b.prune_logit), (4, true, 2.0));
        assert!(four
            .heads
            .iter()
            .all(|h| (*h - tree.positions[5]).length() > 1e-6));
        let (three, b) = finalise_within(&tree, &logits, &cfg, 3).unwrap();
        assert_eq!((three.heads.len(), b.met, b.prune_logit), (3, true, 4.0));
        assert!(
            (three.heads[2] - Vec3::Z).length() < 1e-6,
            "the corner stays"
        );
        // The root and its one branch are the least there can be.
        let (least, b) = finalise_within(&tree, &logits, &cfg, 1).unwrap();
        assert_eq!((least.heads.len(), b.met), (2, false));
    }
}
