//! Skeleton and skinning quality metrics with known answers.
//!
//! Skeleton metrics follow MagicArticulate's protocol, which RfM's Table 1
//! reports: both skeletons are placed in the frame where the reference
//! mesh's largest bounding-box side spans [-0.5, 0.5]; J2J is the symmetric
//! mean Chamfer distance between joint sets, J2B between each skeleton's
//! joints and the other's bone segments, B2B between points sampled every
//! 0.005 along the bones of each. Values are reported x100 (RfM's "x10^-2").

use glam::Vec3;

/// Joints and bones of a skeleton to be scored. `bones[i] = (a, b)` are
/// joint indices; bones of zero length are allowed (they degrade to points).
#[derive(Debug, Clone, Default)]
pub struct SkeletonGeometry {
    pub joints: Vec<Vec3>,
    pub bones: Vec<(usize, usize)>,
}

impl SkeletonGeometry {
    /// Builds the geometry from joint positions and a parent array: one bone
    /// per joint with a parent, from parent to joint.
    pub fn from_parents(joints: Vec<Vec3>, parents: &[Option<usize>]) -> Self {
        let bones = parents
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.map(|p| (p, i)))
            .collect();
        Self { joints, bones }
    }

    fn segments(&self) -> Vec<(Vec3, Vec3)> {
        self.bones
            .iter()
            .filter(|(a, b)| *a < self.joints.len() && *b < self.joints.len())
            .map(|&(a, b)| (self.joints[a], self.joints[b]))
            .collect()
    }

    /// Points every `step` along each bone, both ends included. A skeleton
    /// with no bones contributes its joints.
    pub fn sample_bones(&self, step: f32) -> Vec<Vec3> {
        let segs = self.segments();
        if segs.is_empty() {
            return self.joints.clone();
        }
        let mut out = Vec::new();
        for (a, b) in segs {
            let len = (b - a).length();
            let n = ((len / step).ceil() as usize).max(1);
            for k in 0..=n {
                out.push(a.lerp(b, k as f32 / n as f32));
            }
        }
        out
    }
}

/// The metric frame: `p_metric = (p - centre) * scale`, where the reference
/// mesh's largest bounding-box side becomes 1.
#[derive(Debug, Clone, Copy)]
pub struct MetricFrame {
    pub centre: Vec3,
    pub scale: f32,
}

impl MetricFrame {
    /// The frame of a mesh with bounds `(lo, hi)`. Degenerate bounds give
    /// scale 1 so the metrics stay finite.
    pub fn from_bounds(lo: Vec3, hi: Vec3) -> Self {
        let side = (hi - lo).max_element();
        let scale = if side > 0.0 && side.is_finite() {
            1.0 / side
        } else {
            1.0
        };
        Self {
            centre: (lo + hi) * 0.5,
            scale,
        }
    }

    /// Maps a skeleton into the metric frame.
    pub fn apply(&self, s: &SkeletonGeometry) -> SkeletonGeometry {
        SkeletonGeometry {
            joints: s
                .joints
                .iter()
                .map(|&p| (p - self.centre) * self.scale)
                .collect(),
            bones: s.bones.clone(),
        }
    }
}

fn point_segment_distance(p: Vec3, a: Vec3, b: Vec3) -> f32 {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).length()
}

fn mean_nearest_point(from: &[Vec3], to: &[Vec3]) -> f64 {
    if from.is_empty() || to.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = from
        .iter()
        .map(|&p| {
            to.iter()
                .map(|&q| (p - q).length())
                .fold(f32::INFINITY, f32::min) as f64
        })
        .sum();
    sum / from.len() as f64
}

fn mean_nearest_segment(from: &[Vec3], segs: &[(Vec3, Vec3)], fallback: &[Vec3]) -> f64 {
    if segs.is_empty() {
        return mean_nearest_point(from, fallback);
    }
    if from.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = from
        .iter()
        .map(|&p| {
            segs.iter()
                .map(|&(a, b)| point_segment_distance(p, a, b))
                .fold(f32::INFINITY, f32::min) as f64
        })
        .sum();
    sum / from.len() as f64
}

/// Skeleton metrics, already multiplied by 100.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SkeletonScores {
    pub j2j: f64,
    pub j2b: f64,
    pub b2b: f64,
}

/// Scores `predicted` against `reference`, both in the same (metric) frame.
/// Each metric is the mean of the two directed mean-nearest distances.
pub fn skeleton_scores(
    predicted: &SkeletonGeometry,
    reference: &SkeletonGeometry,
) -> SkeletonScores {
    let j2j = 0.5
        * (mean_nearest_point(&predicted.joints, &reference.joints)
            + mean_nearest_point(&reference.joints, &predicted.joints));
    let j2b = 0.5
        * (mean_nearest_segment(&predicted.joints, &reference.segments(), &reference.joints)
            + mean_nearest_segment(&reference.joints, &predicted.segments(), &predicted.joints));
    let sp = predicted.sample_bones(0.005);
    let sr = reference.sample_bones(0.005);
    let b2b = 0.5 * (mean_nearest_point(&sp, &sr) + mean_nearest_point(&sr, &sp));
    SkeletonScores {
        j2j: 100.0 * j2j,
        j2b: 100.0 * j2b,
        b2b: 100.0 * b2b,
    }
}

/// Reconstruction errors of an animation, in percent of the rest mesh's
/// bounding-box diagonal: RMSE over all vertex-frame distances and MAE
/// (mean absolute distance).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReconstructionScores {
    pub rmse_percent_diagonal: f64,
    pub mae_percent_diagonal: f64,
}

/// Compares fitted frames with target frames (same shape). Returns `None`
/// when shapes differ or there is nothing to compare.
pub fn reconstruction_scores(
    fitted: &[Vec<Vec3>],
    target: &[Vec<Vec3>],
    diagonal: f32,
) -> Option<ReconstructionScores> {
    if fitted.len() != target.len() || fitted.is_empty() || !(diagonal > 0.0) {
        return None;
    }
    let mut sq = 0.0f64;
    let mut abs = 0.0f64;
    let mut n = 0usize;
    for (f, t) in fitted.iter().zip(target) {
        if f.len() != t.len() {
            return None;
        }
        for (a, b) in f.iter().zip(t) {
            let d = (*a - *b).length() as f64;
            sq += d * d;
            abs += d;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let d = diagonal as f64;
    Some(ReconstructionScores {
        rmse_percent_diagonal: 100.0 * (sq / n as f64).sqrt() / d,
        mae_percent_diagonal: 100.0 * (abs / n as f64) / d,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(offset: Vec3) -> SkeletonGeometry {
        SkeletonGeometry::from_parents(
            vec![offset, offset + Vec3::Z * 0.2, offset + Vec3::Z * 0.4],
            &[None, Some(0), Some(1)],
        )
    }

    #[test]
    fn identical_skeletons_score_zero() {
        let s = chain(Vec3::ZERO);
        let r = skeleton_scores(&s, &s);
        assert!(
            r.j2j.abs() < 1e-9 && r.j2b.abs() < 1e-9 && r.b2b.abs() < 1e-9,
            "{r:?}"
        );
    }

    #[test]
    fn shifted_skeleton_scores_its_shift() {
        let a = chain(Vec3::ZERO);
        let b = chain(Vec3::X * 0.01);
        let r = skeleton_scores(&a, &b);
        // Every joint and bone sample is exactly 0.01 from the other set.
        assert!((r.j2j - 1.0).abs() < 1e-5, "{r:?}");
        assert!((r.j2b - 1.0).abs() < 1e-5, "{r:?}");
        assert!((r.b2b - 1.0).abs() < 1e-4, "{r:?}");
    }

    #[test]
    fn j2b_ignores_extra_joints_on_bones() {
        // A denser chain along the same bones: joints lie on the reference's
        // bones, so J2B is zero while J2J is not.
        let r = chain(Vec3::ZERO);
        let dense = SkeletonGeometry::from_parents(
            (0..5).map(|k| Vec3::Z * 0.1 * k as f32).collect(),
            &[None, Some(0), Some(1), Some(2), Some(3)],
        );
        let s = skeleton_scores(&dense, &r);
        assert!(s.j2b < 1e-5, "{s:?}");
        assert!(s.j2j > 1.0, "{s:?}");
    }

    #[test]
    fn metric_frame_normalises_largest_side() {
        let f = MetricFrame::from_bounds(Vec3::new(-1.0, 0.0, 0.0), Vec3::new(1.0, 0.5, 4.0));
        assert!((f.scale - 0.25).abs() < 1e-7);
        let s = f.apply(&SkeletonGeometry {
            joints: vec![Vec3::new(0.0, 0.25, 4.0)],
            bones: vec![],
        });
        assert!((s.joints[0] - Vec3::new(0.0, 0.0, 0.5)).length() < 1e-6);
    }

    #[test]
    fn reconstruction_scores_in_percent_of_diagonal() {
        let t = vec![vec![Vec3::ZERO, Vec3::X]];
        let f = vec![vec![Vec3::Z * 0.02, Vec3::X + Vec3::Z * 0.02]];
        let s = reconstruction_scores(&f, &t, 2.0).unwrap();
        assert!((s.rmse_percent_diagonal - 1.0).abs() < 1e-5);
        assert!((s.mae_percent_diagonal - 1.0).abs() < 1e-5);
        assert!(reconstruction_scores(&f, &[], 2.0).is_none());
    }
}
