//! Blender's bone conventions, in one place: how a bone's head, tail and
//! roll become its rest frame (`Bone.matrix_local`'s rotation) and back.
//!
//! Ports of `vec_roll_to_mat3_normalized` and `mat3_vec_to_roll` in
//! Blender's `source/blender/blenkernel/intern/armature.cc`, thresholds
//! included: near -Y the shortest-arc frame's `1 / (1 + y)` loses precision,
//! so below `SAFE_THRESHOLD` (6.1e-3, about 6.3 degrees from -Y) Blender
//! recomputes `1 + y` from `x^2 + z^2` by a second-order series, and only
//! when `x^2 + z^2` is under `CRITICAL_THRESHOLD^2` (2.5e-4 squared, within
//! about 0.014 degrees of -Y) does it fall back to a half turn about Z. A
//! bone written with a roll from [`roll_from_matrix`] therefore gets the
//! very frame it was computed from, at any direction.
//!
//! The add-on reads rolls with a numpy copy of the same code
//! (`addon/scene_read.py`, `rolls_from_rest`); `tests/test_scene_read.py`
//! checks both against the rolls Blender itself stores for edit bones,
//! including bones within a degree of -Y.

use glam::{Mat3, Vec3};

/// `1 + y` above this has good enough precision (Blender's value).
const SAFE_THRESHOLD: f32 = 6.1e-3;
/// True singularity when the bone's distance from the Y axis in the XZ
/// plane is below this (Blender's value).
const CRITICAL_THRESHOLD: f32 = 2.5e-4;

/// Blender's zero-roll bone frame for a unit direction `y`
/// (`vec_roll_to_mat3_normalized` with roll 0): the rotation taking +Y to
/// `y` by the shortest arc, with Blender's handling of directions near -Y
/// (see the module docs). Columns are the bone's X, Y (= `y`) and Z axes.
pub fn zero_roll_frame(y: Vec3) -> Mat3 {
    let (x, yy, z) = (y.x, y.y, y.z);
    let mut theta = 1.0 + yy;
    let theta_alt = x * x + z * z;
    if theta > SAFE_THRESHOLD || theta_alt > CRITICAL_THRESHOLD * CRITICAL_THRESHOLD {
        if theta <= SAFE_THRESHOLD {
            // y = -sqrt(1 - (x^2 + z^2)) to second order, without the 1.
            theta = theta_alt * 0.5 + theta_alt * theta_alt * 0.125;
        }
        Mat3::from_cols(
            Vec3::new(1.0 - x * x / theta, -x, -x * z / theta),
            Vec3::new(x, yy, z),
            Vec3::new(-x * z / theta, -z, 1.0 - z * z / theta),
        )
    } else {
        // Along -Y: mirror by the Z axis (a half turn about Z).
        Mat3::from_cols(-Vec3::X, -Vec3::Y, Vec3::Z)
    }
}

/// Blender's bone matrix for a bone direction and roll (`vec_roll_to_mat3`):
/// the [`zero_roll_frame`] of the normalised direction, then `roll` radians
/// about the bone's own Y axis; what `Bone.matrix_local`'s rotation holds
/// for a bone with `tail - head = dir` and that roll. A zero direction is
/// taken as +Y.
pub fn bone_rotation(dir: Vec3, roll: f32) -> Mat3 {
    zero_roll_frame(dir.normalize_or(Vec3::Y)) * Mat3::from_rotation_y(roll)
}

/// Blender's bone roll of a rest frame (`mat3_vec_to_roll`): the twist
/// about the bone's +Y that takes [`zero_roll_frame`] of its Y axis to
/// `frame`, in (-pi, pi]. `frame` must be a rotation (orthonormal columns).
pub fn roll_from_matrix(frame: Mat3) -> f32 {
    let y = frame.y_axis.normalize_or(Vec3::Y);
    let twist = zero_roll_frame(y).transpose() * frame;
    // A rotation by r about +Y has z axis (sin r, 0, cos r).
    twist.z_axis.x.atan2(twist.z_axis.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_rotation(m: Mat3) -> bool {
        (m.determinant() - 1.0).abs() < 1e-5
            && (m.transpose() * m).abs_diff_eq(Mat3::IDENTITY, 1e-5)
    }

    /// Directions all over the sphere and a degree or less from -Y (where
    /// Blender's series branch holds), each with several rolls: the frame is
    /// a rotation with its Y axis on the bone, and the roll read back is the
    /// roll put in.
    #[test]
    fn rolls_round_trip_and_y_follows_the_bone() {
        let mut dirs = vec![
            Vec3::X,
            -Vec3::X,
            Vec3::Y,
            Vec3::Z,
            -Vec3::Z,
            Vec3::new(0.3, -0.5, 0.8),
        ];
        for degrees in [1.0f32, 0.5, 0.1, 0.05, 0.02] {
            let a = degrees.to_radians();
            dirs.push(Vec3::new(a.sin(), -a.cos(), 0.0));
            dirs.push(Vec3::new(-0.6 * a.sin(), -a.cos(), 0.8 * a.sin()));
        }
        for dir in dirs {
            let n = dir.normalize();
            for r in [0.0f32, 0.7, -2.0, 3.0] {
                let m = bone_rotation(dir, r);
                assert!(is_rotation(m), "{dir:?} {r}: {m:?}");
                // The old copy in rig_from_motion cut over to the half turn
                // at 1 + y < 1e-5 (0.26 degrees): Y pointed along -Y, 1.7e-3
                // off a bone 0.1 degrees from it.
                assert!((m.y_axis - n).length() < 2e-6, "{dir:?}: {}", m.y_axis);
                let got = roll_from_matrix(m);
                assert!((got - r).abs() < 1e-4, "{dir:?}: roll {got} vs {r}");
            }
        }
    }

    /// Exactly along -Y (and within Blender's critical distance) the frame
    /// is Blender's half turn about Z; the roll is still recovered.
    #[test]
    fn along_minus_y_the_frame_is_the_half_turn_about_z() {
        for dir in [-Vec3::Y, Vec3::new(1e-4, -1.0, 0.0)] {
            let m = zero_roll_frame(dir.normalize());
            assert_eq!(m, Mat3::from_cols(-Vec3::X, -Vec3::Y, Vec3::Z));
            let r = roll_from_matrix(bone_rotation(dir, 1.2));
            assert!((r - 1.2).abs() < 1e-6, "{r}");
        }
    }

    #[test]
    fn blender_reference_orientations() {
        // A bone pointing up (+Z) with roll 0 in Blender has X = +X and
        // Z = -Y (bpy: Bone.matrix_local of an upright bone).
        let m = bone_rotation(Vec3::Z, 0.0);
        assert!((m.col(0) - Vec3::X).length() < 1e-6, "{m:?}");
        assert!((m.col(2) - Vec3::NEG_Y).length() < 1e-6, "{m:?}");
        // Along +Y the zero-roll frame is the identity.
        assert!(zero_roll_frame(Vec3::Y).abs_diff_eq(Mat3::IDENTITY, 1e-7));
    }
}
