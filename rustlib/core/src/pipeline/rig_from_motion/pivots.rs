//! Joint relocation from the motion of rigid segments (ours, beyond RfM).
//!
//! RfM keeps every joint where the medial skeleton put it. That is right
//! for limbs, whose joints lie inside their volume, but not for parts that
//! turn about a hinge on their surface (a lid, a door): the medial joint of
//! such a part sits in its middle, and a rotation about it cannot reproduce
//! a rotation about the hinge. The joint between two rigid segments is the
//! point both carry to the same place in every frame (O'Brien, Bodenheimer,
//! Brostow and Hodgins 2000, "Automatic joint parameter estimation from
//! magnetic motion capture data", Sec. 3):
//!
//! `R_b(t) c + t_b(t) = R_p(t) c + t_p(t)` for all frames `t`,
//!
//! solved here in the least-squares sense with a small pull towards the
//! medial joint `h`, which fixes `c` along a hinge's axis (where the system
//! is singular) and keeps it at `h` where the two segments barely turn
//! against each other:
//!
//! `c = argmin sum_t |(R_b - R_p) c - (t_p - t_b)|^2 + lambda |c - h|^2`.
//!
//! A joint moves only where this makes the two segments' motions agree much
//! better than the medial joint does ([`MIN_GAP`], [`MAX_RATIO`]).

use glam::{DMat3, DVec3, Quat, Vec3};

/// A bone's rigid motion in one sample: `x -> rotation * x + translation`.
pub type Rigid = (Quat, Vec3);

/// Separation (RMS over frames, normalised units) of the two segments'
/// images of the medial joint below which it stays: the characters with
/// interior joints separate by well under 0.01 (bench/RESULTS.md).
pub const MIN_GAP: f64 = 0.003;

/// A joint moves only when its new place separates the segments by less
/// than this fraction of the medial joint's separation.
pub const MAX_RATIO: f64 = 0.25;

/// Pull towards the medial joint, as a fraction of the mean eigenvalue of
/// the normal matrix (scale-free; fixes `c` along a hinge's axis).
const LAMBDA_FRACTION: f64 = 1e-3;

/// How far outside the normalised cube ([-1, 1] on the longest side) a
/// joint may move: a hinge lies on the surface, never far beyond it.
pub const BOUND: f32 = 1.05;

/// Mean `|R_b - R_p|_F^2` per frame below which two segments count as not
/// turning against each other: about 1e-4 rad, far above the rounding of
/// f32 rigid fits (1e-7 to 1e-6 rad) and far below any real hinge.
const MIN_TURN: f64 = 1e-8;

/// One relocated joint.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PivotMove {
    pub bone: usize,
    pub from: [f32; 3],
    pub to: [f32; 3],
    /// RMS separation of the segments' images of the joint at the medial
    /// place and at the bone's own solution (for a mirrored pair the joint
    /// goes to the mean of that and its partner's mirror image).
    pub gap_before: f64,
    pub gap_after: f64,
}

/// The least-squares joint between a bone and its parent over the samples
/// where both have a rigid motion (`None` entries are skipped), pulled
/// towards `medial`. Returns the joint and the RMS separation of the two
/// segments' images of it and of `medial`; `None` with fewer than two
/// usable samples.
pub fn solve_pivot(
    child: &[Option<Rigid>],
    parent: &[Option<Rigid>],
    medial: Vec3,
) -> Option<(Vec3, f64, f64)> {
    let pairs: Vec<(DMat3, DVec3)> = child
        .iter()
        .zip(parent)
        .filter_map(|(c, p)| {
            let ((qc, tc), (qp, tp)) = ((*c)?, (*p)?);
            let a = DMat3::from_quat(qc.as_dquat()) - DMat3::from_quat(qp.as_dquat());
            Some((a, tp.as_dvec3() - tc.as_dvec3()))
        })
        .collect();
    if pairs.len() < 2 {
        return None;
    }
    let mut normal = DMat3::ZERO;
    let mut rhs = DVec3::ZERO;
    for (a, r) in &pairs {
        normal += a.transpose() * *a;
        rhs += a.transpose() * *r;
    }
    let h = medial.as_dvec3();
    let trace = normal.x_axis.x + normal.y_axis.y + normal.z_axis.z;
    let gap = |x: DVec3| {
        let sum: f64 = pairs
            .iter()
            .map(|(a, r)| (*a * x - *r).length_squared())
            .sum();
        (sum / pairs.len() as f64).sqrt()
    };
    if trace < MIN_TURN * pairs.len() as f64 {
        // The segments never turn against each other (beyond the rounding
        // of their fits): no point is singled out, and the medial joint is
        // as good as any; solving would put the joint at r / rounding.
        return Some((medial, gap(h), gap(h)));
    }
    let lambda = LAMBDA_FRACTION * trace / 3.0;
    let system = normal + DMat3::from_diagonal(DVec3::splat(lambda));
    let c = system.inverse() * (rhs + h * lambda);
    Some((c.as_vec3(), gap(h), gap(c)))
}

/// Relocates every non-root joint whose segments' motions call for it
/// (module docs), given per sample and bone the rigid motion of the bone's
/// segment (`motions[s][b]`, `None` where the bone has too little support).
/// `heads` are the bones' joints; `mirror_partner[b]` the bone mirrored
/// across x = 0, whose move is mirrored so pairs stay pairs. Returns the
/// moves, in bone order.
pub fn relocate(
    heads: &mut [Vec3],
    parents: &[Option<usize>],
    motions: &[Vec<Option<Rigid>>],
    mirror_partner: &[Option<usize>],
) -> Vec<PivotMove> {
    let nb = heads.len();
    let track = |b: usize| -> Vec<Option<Rigid>> { motions.iter().map(|s| s[b]).collect() };
    let mut proposed: Vec<Option<(Vec3, f64, f64)>> = vec![None; nb];
    for b in 0..nb {
        let Some(p) = parents[b] else { continue };
        let Some((c, before, after)) = solve_pivot(&track(b), &track(p), heads[b]) else {
            continue;
        };
        let inside = c.abs().max_element() <= BOUND;
        if inside && before > MIN_GAP && after < MAX_RATIO * before {
            proposed[b] = Some((c, before, after));
        }
    }
    let mirror = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
    let mut moves = Vec::new();
    let old = heads.to_vec();
    for b in 0..nb {
        let own = proposed[b];
        let partner = mirror_partner[b].and_then(|m| proposed[m].map(|x| (m, x)));
        let target = match (own, partner) {
            // Both sides move: the mean of one and the other's mirror image.
            (Some((c, _, _)), Some((_, (cm, _, _)))) => (c + mirror(cm)) * 0.5,
            // A pair moves together or not at all, so names stay paired.
            (Some(_), None) if mirror_partner[b].is_some() => continue,
            (Some((c, _, _)), None) => c,
            (None, _) => continue,
        };
        let (_, before, after) = own.unwrap_or((target, 0.0, 0.0));
        heads[b] = target;
        moves.push(PivotMove {
            bone: b,
            from: old[b].to_array(),
            to: target.to_array(),
            gap_before: before,
            gap_after: after,
        });
    }
    moves
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A parent turning about z through the origin and a child hinged to it
    /// at `hinge`, turning about x there, over `n` frames.
    fn hinged(hinge: Vec3, n: usize) -> (Vec<Option<Rigid>>, Vec<Option<Rigid>>) {
        let mut child = Vec::new();
        let mut parent = Vec::new();
        for t in 0..n {
            let a = 0.3 * t as f32 / n as f32;
            let qp = Quat::from_rotation_z(a);
            let tp = Vec3::new(0.1 * a, 0.0, 0.0);
            // Child = parent * (rotation about the hinge).
            let qr = Quat::from_rotation_x(1.2 * (t as f32 / n as f32));
            let tr = hinge - qr * hinge;
            parent.push(Some((qp, tp)));
            child.push(Some((qp * qr, qp * tr + tp)));
        }
        (child, parent)
    }

    #[test]
    fn finds_the_hinge_line_nearest_the_medial_joint() {
        let hinge = Vec3::new(0.2, -0.5, 0.3);
        let (child, parent) = hinged(hinge, 20);
        let medial = Vec3::new(0.6, -0.1, 0.1);
        let (c, before, after) = solve_pivot(&child, &parent, medial).unwrap();
        // The hinge axis is x through `hinge`: c lies on it, at medial's x.
        assert!(
            (c.y - hinge.y).abs() < 1e-3 && (c.z - hinge.z).abs() < 1e-3,
            "{c}"
        );
        assert!((c.x - medial.x).abs() < 1e-3, "{c}");
        assert!(before > 0.1 && after < 1e-3, "{before} {after}");
    }

    #[test]
    fn a_joint_that_is_already_right_stays() {
        let hinge = Vec3::new(0.2, -0.5, 0.3);
        let (child, parent) = hinged(hinge, 20);
        let mut heads = vec![Vec3::ZERO, hinge];
        let moves = relocate(
            &mut heads,
            &[None, Some(0)],
            &(0..20)
                .map(|t| vec![parent[t], child[t]])
                .collect::<Vec<_>>(),
            &[None, None],
        );
        assert!(moves.is_empty(), "{moves:?}");
        assert_eq!(heads[1], hinge);
    }

    #[test]
    fn segments_that_move_together_keep_their_joint() {
        let (_, parent) = hinged(Vec3::ZERO, 10);
        let medial = Vec3::new(0.3, 0.2, 0.1);
        let (c, before, _) = solve_pivot(&parent, &parent, medial).unwrap();
        assert!((c - medial).length() < 1e-6 && before < 1e-9);
    }

    #[test]
    fn mirrored_pairs_move_as_mirror_images() {
        // Two doors hinged at x = +-0.3, medial joints off the hinges.
        let (cl, p) = hinged(Vec3::new(0.3, -0.5, 0.0), 20);
        let (cr, _) = hinged(Vec3::new(-0.3, -0.5, 0.0), 20);
        let mut heads = vec![
            Vec3::ZERO,
            Vec3::new(0.5, -0.3, 0.0),
            Vec3::new(-0.52, -0.3, 0.0),
        ];
        let motions: Vec<Vec<Option<Rigid>>> = (0..20).map(|t| vec![p[t], cl[t], cr[t]]).collect();
        let moves = relocate(
            &mut heads,
            &[None, Some(0), Some(0)],
            &motions,
            &[None, Some(2), Some(1)],
        );
        assert_eq!(moves.len(), 2, "{moves:?}");
        assert!((heads[1] - Vec3::new(-heads[2].x, heads[2].y, heads[2].z)).length() < 1e-5);
        assert!((heads[1].y + 0.5).abs() < 1e-3, "{:?}", heads[1]);
        // One side alone never moves.
        let mut heads = vec![
            Vec3::ZERO,
            Vec3::new(0.5, -0.3, 0.0),
            Vec3::new(-0.3, -0.5, 0.0),
        ];
        let moves = relocate(
            &mut heads,
            &[None, Some(0), Some(0)],
            &motions,
            &[None, Some(2), Some(1)],
        );
        assert!(moves.is_empty(), "{moves:?}");
    }

    #[test]
    fn joints_never_leave_the_normalised_cube() {
        let (child, parent) = hinged(Vec3::new(0.0, 3.0, 0.0), 20);
        let mut heads = vec![Vec3::ZERO, Vec3::new(0.0, 0.5, 0.0)];
        let motions: Vec<Vec<Option<Rigid>>> = (0..20).map(|t| vec![parent[t], child[t]]).collect();
        assert!(relocate(&mut heads, &[None, Some(0)], &motions, &[None, None]).is_empty());
    }
}
