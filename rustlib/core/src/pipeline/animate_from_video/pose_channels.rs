//! The pipeline's [`Output`] as pose-bone channels, the form Blender's
//! actions key (`rotation_quaternion`, `location` of each pose bone).
//!
//! Blender poses bone `b` with parent `p` as `armature_from_posed_b =
//! armature_from_posed_p rest_p^-1 rest_b basis_b` (a root as `rest_b
//! basis_b`), with `basis = [R | loc]` in the bone's own rest frame. Eq. 8
//! poses a root as `T0 rest_b R_b` (the root motion `T0` about the armature
//! origin, then the root's local rotation) and every other bone by its
//! local rotation alone, so:
//!
//! - a root's basis is `rest_b^-1 T0 rest_b R_b` (the root motion seen
//!   from the bone's rest frame; a skeleton of several roots gives each the
//!   same `T0`);
//! - any other bone's basis is its rotation `R_b`, location zero.
//!
//! Neighbouring frames' quaternions are kept on one hemisphere so that
//! interpolating between keys takes the short way.

use glam::{Mat4, Quat, Vec3};

use super::Output;
use crate::error::{Error, Result};
use crate::skel::Skeleton;

/// Frame-major pose-bone channels: entry `k * bones + b` is frame `k`,
/// bone `b`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseChannels {
    pub frames: usize,
    pub bones: usize,
    /// `(w, x, y, z)`, Blender's `rotation_quaternion` order.
    pub rotation_wxyz: Vec<[f32; 4]>,
    /// Blender's pose-bone `location` (bone rest frame).
    pub location: Vec<[f32; 3]>,
}

/// The channels of `out` on `skeleton` (see the module docs).
///
/// Errors ([`Error::Input`]): frame or bone counts that do not match, a
/// skeleton rest matrix that is not invertible.
pub fn pose_channels(skeleton: &Skeleton, out: &Output) -> Result<PoseChannels> {
    let frames = out.rotations.len();
    let bones = skeleton.len();
    if out.root_rotation.len() != frames || out.root_translation.len() != frames {
        return Err(Error::input(format!(
            "{frames} frames of rotations but {} root rotations and {} root translations",
            out.root_rotation.len(),
            out.root_translation.len()
        )));
    }
    if let Some(k) = out.rotations.iter().position(|r| r.len() != bones) {
        return Err(Error::input(format!(
            "frame {k} has {} bone rotations for {bones} bones",
            out.rotations[k].len()
        )));
    }
    let rest = &skeleton.armature_from_bone_rest;
    let bone_from_armature: Vec<Mat4> = rest
        .iter()
        .enumerate()
        .map(|(b, m)| {
            if m.determinant().abs() > 1e-12 && m.is_finite() {
                Ok(m.inverse())
            } else {
                Err(Error::input(format!(
                    "bone {:?} has a singular rest matrix",
                    skeleton.names[b]
                )))
            }
        })
        .collect::<Result<_>>()?;
    let mut rotation_wxyz = Vec::with_capacity(frames * bones);
    let mut location = Vec::with_capacity(frames * bones);
    let mut previous: Vec<Option<Quat>> = vec![None; bones];
    for k in 0..frames {
        let t0 = Mat4::from_rotation_translation(
            Quat::from_scaled_axis(Vec3::from(out.root_rotation[k])),
            Vec3::from(out.root_translation[k]),
        );
        for b in 0..bones {
            let r = Quat::from_scaled_axis(Vec3::from(out.rotations[k][b]));
            let (q, loc) = match skeleton.parents[b] {
                Some(_) => (r, Vec3::ZERO),
                None => {
                    let basis = bone_from_armature[b] * t0 * rest[b] * Mat4::from_quat(r);
                    let (_, q, loc) = basis.to_scale_rotation_translation();
                    (q.normalize(), loc)
                }
            };
            let q = match previous[b] {
                Some(p) if p.dot(q) < 0.0 => -q,
                _ => q,
            };
            previous[b] = Some(q);
            rotation_wxyz.push([q.w, q.x, q.y, q.z]);
            location.push(loc.to_array());
        }
    }
    Ok(PoseChannels {
        frames,
        bones,
        rotation_wxyz,
        location,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A root standing off the origin and turned, with a child.
    fn skeleton() -> Skeleton {
        let root = Mat4::from_rotation_translation(
            Quat::from_rotation_z(0.7) * Quat::from_rotation_x(0.3),
            Vec3::new(0.4, -0.2, 1.0),
        );
        let child = root * Mat4::from_translation(Vec3::new(0.0, 0.5, 0.0));
        Skeleton::new(
            vec!["root".into(), "child".into()],
            vec![None, Some(0)],
            vec![root, child],
        )
        .expect("a valid skeleton")
    }

    fn output() -> Output {
        Output {
            root_rotation: vec![[0.0, 0.0, 0.0], [0.2, -0.5, 1.1], [0.0, 0.0, 3.0]],
            root_translation: vec![[0.0, 0.0, 0.0], [1.0, 2.0, -0.5], [0.3, 0.0, 0.0]],
            rotations: vec![
                vec![[0.0; 3], [0.0; 3]],
                vec![[0.1, 0.2, 0.3], [-0.4, 0.0, 0.9]],
                vec![[0.0, 0.0, 0.5], [0.0, 1.0, 0.0]],
            ],
            morph_deltas: Vec::new(),
            vertices: Vec::new(),
        }
    }

    fn basis(c: &PoseChannels, k: usize, b: usize) -> Mat4 {
        let [w, x, y, z] = c.rotation_wxyz[k * c.bones + b];
        Mat4::from_rotation_translation(
            Quat::from_xyzw(x, y, z, w),
            Vec3::from(c.location[k * c.bones + b]),
        )
    }

    /// Blender's FK of the channels gives Eq. 8's posed bones: roots `T0 *
    /// rest * R`, children `posed_parent * rest_p^-1 * rest_b * R`.
    #[test]
    fn blender_fk_of_the_channels_is_eq_8s_pose() {
        let sk = skeleton();
        let out = output();
        let c = pose_channels(&sk, &out).expect("channels");
        let a = &sk.armature_from_bone_rest;
        for k in 0..3 {
            let t0 = Mat4::from_rotation_translation(
                Quat::from_scaled_axis(Vec3::from(out.root_rotation[k])),
                Vec3::from(out.root_translation[k]),
            );
            let r =
                |b: usize| Mat4::from_quat(Quat::from_scaled_axis(Vec3::from(out.rotations[k][b])));
            let want_root = t0 * a[0] * r(0);
            let want_child = want_root * a[0].inverse() * a[1] * r(1);
            let got_root = a[0] * basis(&c, k, 0);
            let got_child = got_root * a[0].inverse() * a[1] * basis(&c, k, 1);
            for (got, want) in [(got_root, want_root), (got_child, want_child)] {
                let err = (got - want)
                    .to_cols_array()
                    .iter()
                    .map(|x| x.abs())
                    .fold(0.0, f32::max);
                assert!(err < 1e-5, "frame {k}: {got:?} vs {want:?}");
            }
            assert_eq!(c.location[k * 2 + 1], [0.0; 3]);
        }
    }

    #[test]
    fn keys_stay_on_one_hemisphere() {
        let sk = skeleton();
        let mut out = output();
        // A root turned past pi about z between frames flips the sign a
        // plain conversion would give.
        out.root_rotation = vec![[0.0, 0.0, 3.0], [0.0, 0.0, 3.3], [0.0, 0.0, 3.6]];
        let c = pose_channels(&sk, &out).expect("channels");
        for k in 1..3 {
            let (p, q) = (c.rotation_wxyz[(k - 1) * 2], c.rotation_wxyz[k * 2]);
            let dot: f32 = p.iter().zip(q).map(|(a, b)| a * b).sum();
            assert!(dot > 0.0, "frame {k}: {p:?} then {q:?}");
        }
    }

    #[test]
    fn mismatched_counts_are_refused() {
        let sk = skeleton();
        let mut out = output();
        out.rotations[1].pop();
        let err = pose_channels(&sk, &out).expect_err("a frame short of a bone");
        assert!(
            err.to_string()
                .contains("frame 1 has 1 bone rotations for 2 bones"),
            "{err}"
        );
    }
}
