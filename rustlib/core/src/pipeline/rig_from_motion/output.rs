//! From the optimised model to Blender's terms: bone rolls, and per-frame
//! pose bone rotations and locations (the pose-bone "basis", relative to
//! rest). Rest matrices from head, tail and roll are Blender's own
//! convention, [`crate::skel::blender::bone_rotation`].

use glam::{Mat4, Quat, Vec3};

use crate::skel::blender::bone_rotation;
use crate::skel::Affine;

/// A roll that makes mirrored bones mirror each other and keeps the bone's
/// Z axis as close as possible to a natural reference: world +Z for bones
/// that lie mostly horizontal (arms, tails, wings), the character's front
/// (-Y) for mostly vertical bones (spine, legs). Roll 0 is Blender's default
/// orientation; this is Blender's "Recalculate Roll" to +Z / -Y.
pub fn sensible_roll(dir: Vec3) -> f32 {
    let n = dir.normalize_or(Vec3::Y);
    let reference = if n.z.abs() > 0.7 {
        Vec3::NEG_Y
    } else {
        Vec3::Z
    };
    let target = (reference - n * reference.dot(n)).normalize_or_zero();
    if target == Vec3::ZERO {
        return 0.0;
    }
    let z0 = bone_rotation(n, 0.0).col(2);
    let angle = z0.cross(target).dot(n).atan2(z0.dot(target));
    // Rolling by `angle` about Y turns Z0 towards the target: Z(roll) =
    // R0 * RotY(roll) * Z = cos(roll) Z0 + sin(roll) X0.
    let x0 = bone_rotation(n, 0.0).col(0);
    // Pick the sign that actually aligns Z with the target.
    let plus = (z0 * angle.cos() + x0 * angle.sin()).dot(target);
    let minus = (z0 * angle.cos() - x0 * angle.sin()).dot(target);
    if plus >= minus {
        angle
    } else {
        -angle
    }
}

/// A 4x4 matrix from an [`Affine`] (rows `m`, translation `t`).
pub fn mat4_of(a: &Affine<f32>) -> Mat4 {
    Mat4::from_cols(
        glam::Vec4::new(a.m[0][0], a.m[1][0], a.m[2][0], 0.0),
        glam::Vec4::new(a.m[0][1], a.m[1][1], a.m[2][1], 0.0),
        glam::Vec4::new(a.m[0][2], a.m[1][2], a.m[2][2], 0.0),
        glam::Vec4::new(a.t[0], a.t[1], a.t[2], 1.0),
    )
}

/// Pose-bone basis transforms (rotation, location) of one frame, given
/// each bone's rest matrix `armature_from_bone_rest[b]` and its world
/// skinning matrix `skinning[b]` (posed point = skinning * rest point), in
/// the same (armature) space: pose matrix `P_b = S_b A_b`, basis
/// `(A_p^-1 A_b)^-1 (P_p^-1 P_b)` (roots: `A_b^-1 P_b`).
pub fn pose_basis(
    armature_from_bone_rest: &[Mat4],
    parents: &[Option<usize>],
    skinning: &[Mat4],
) -> Vec<(Quat, Vec3)> {
    let pose: Vec<Mat4> = skinning
        .iter()
        .zip(armature_from_bone_rest)
        .map(|(s, a)| *s * *a)
        .collect();
    (0..parents.len())
        .map(|b| {
            let basis = match parents[b] {
                None => armature_from_bone_rest[b].inverse() * pose[b],
                Some(p) => {
                    let rest_rel =
                        armature_from_bone_rest[p].inverse() * armature_from_bone_rest[b];
                    rest_rel.inverse() * (pose[p].inverse() * pose[b])
                }
            };
            let (_, rot, loc) = basis.to_scale_rotation_translation();
            (rot.normalize(), loc)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensible_rolls_align_z_and_mirror() {
        let arm_l = Vec3::new(1.0, 0.0, -0.1);
        let arm_r = Vec3::new(-1.0, 0.0, -0.1);
        let zl = bone_rotation(arm_l, sensible_roll(arm_l)).col(2);
        let zr = bone_rotation(arm_r, sensible_roll(arm_r)).col(2);
        assert!(zl.z > 0.99 && zr.z > 0.99, "{zl:?} {zr:?}");
        let leg = Vec3::new(0.05, 0.0, -1.0);
        let zleg = bone_rotation(leg, sensible_roll(leg)).col(2);
        assert!(zleg.y < -0.99, "{zleg:?}");
    }

    #[test]
    fn pose_basis_of_rest_is_identity_and_recovers_a_rotation() {
        let rest = vec![
            Mat4::from_translation(Vec3::ZERO),
            Mat4::from_rotation_translation(Quat::from_mat3(&bone_rotation(Vec3::X, 0.3)), Vec3::Z),
        ];
        let parents = vec![None, Some(0)];
        let basis = pose_basis(&rest, &parents, &[Mat4::IDENTITY, Mat4::IDENTITY]);
        for (q, t) in &basis {
            assert!(q.angle_between(Quat::IDENTITY) < 1e-5 && t.length() < 1e-5);
        }
        // Rotate the child's subtree by 0.5 rad about world Z around its head.
        let r = Mat4::from_translation(Vec3::Z)
            * Mat4::from_rotation_z(0.5)
            * Mat4::from_translation(-Vec3::Z);
        let basis = pose_basis(&rest, &parents, &[Mat4::IDENTITY, r]);
        assert!((basis[1].0.to_axis_angle().1 - 0.5).abs() < 1e-5);
        assert!(
            basis[1].1.length() < 1e-5,
            "a rotation about the head has no location"
        );
    }
}
