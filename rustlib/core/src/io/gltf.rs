//! glTF 2.0 in and out of [`Scene`], and the one place where glTF's Y-up
//! frame meets Blender's Z-up frame.
//!
//! # Axis conversion
//! glTF is +Y up with characters facing +Z; Blender is +Z up with characters
//! facing -Y. The change of basis is the proper rotation
//! `C = R_x(+90°)`: `(x, y, z)_gltf -> (x, -z, y)_blender`. Points, normals
//! and morph deltas map by `C`, matrices by conjugation `C M C^-1`,
//! quaternions by conjugation with `C`'s quaternion (which rotates the axis:
//! `(x, y, z, w) -> (x, -z, y, w)`), and scales by the axis permutation
//! `(sx, sy, sz) -> (sx, sz, sy)` (`C diag(s) C^-1` is diagonal). Because
//! every quantity is conjugated by the same `C`, skinning
//! `world_from_joint * bind_from_world * p` commutes with the conversion.
//!
//! # What reading does (see `gltf_read.rs` for details)
//! - Each node holding a mesh becomes one [`MeshData`]: all its TRIANGLES
//!   (and strip / fan) primitives merged in file order; POINTS primitives
//!   become [`PointSet`]s in world space.
//! - Each distinct skin becomes one [`SkeletonData`] with joints re-ordered
//!   parents first (a stable order: the file's order where it already
//!   satisfies that); `JOINTS_0` are remapped accordingly and `WEIGHTS_0`
//!   renormalised to sum to one. Skins listing the same joints with the same
//!   inverse bind matrices are merged.
//! - A mesh node that is not skinned but hangs under a joint (a rigid part,
//!   as in RobotExpressive) becomes a mesh skinned to that joint with weight
//!   one, its vertices expressed so that the rest pose is unchanged.
//! - Animations are resampled onto the union of their channels' key times
//!   (LINEAR with slerp for rotations, STEP, CUBICSPLINE Hermite). Unnamed
//!   consecutive animations that target disjoint channels are merged into
//!   one clip: exporters such as COLLADA2GLTF split one clip per joint.
//!
//! # What writing does
//! Joints become a node hierarchy, meshes root nodes (skinned meshes carry
//! no transform, as glTF requires, so `world_from_mesh` is baked into their
//! vertices), point sets POINTS primitives with `COLOR_0`, clips LINEAR
//! animations sharing one time accessor. The output passes the Khronos
//! glTF-Validator with no errors.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};

use super::scene::Scene;
#[allow(unused_imports)]
use super::scene::{MeshData, PointSet, SkeletonData};
pub use super::uri::ReadOptions;
use super::uri::Resolver;
use crate::error::{Error, Result};

/// Reads a `.glb` or `.gltf` file (external buffers resolved next to it).
///
/// Errors: [`Error::Io`] if the file or a buffer it references cannot be
/// read; [`Error::Format`] if the content is not valid glTF 2.0 or its data
/// is truncated, out of range or non-finite.
///
/// Buffer URIs resolve only inside the file's folder (see [`super::uri`]);
/// [`read_path_with`] takes [`ReadOptions`] to allow more.
pub fn read_path(path: &Path) -> Result<Scene> {
    read_path_with(path, &ReadOptions::default())
}

/// [`read_path`] with explicit [`ReadOptions`].
pub fn read_path_with(path: &Path, options: &ReadOptions) -> Result<Scene> {
    Ok(parse_path(path, options)?.scene)
}

/// Reads and parses a file, keeping its JSON, buffers and the scene's
/// origins (for `io::gltf_edit`).
pub(crate) fn parse_path(path: &Path, options: &ReadOptions) -> Result<super::gltf_read::Parsed> {
    let bytes = read_file_checked(path)?;
    let base = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let resolver = Resolver::new(Some(base), *options);
    super::gltf_read::read(&bytes, &resolver).map_err(|e| prefix(e, path))
}

/// Reads a file that must be a regular file of at most 4 GiB (a device or
/// FIFO is refused before it is opened for reading).
fn read_file_checked(path: &Path) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::io(path, "is a folder, not a glTF file"));
    }
    if !meta.is_file() {
        return Err(Error::io(
            path,
            "is not a regular file (a device, FIFO or socket)",
        ));
    }
    if meta.len() > super::uri::MAX_RESOURCE_BYTES {
        return Err(Error::input(format!(
            "{}: {} bytes is over the 4 GiB a glTF file may hold",
            path.display(),
            meta.len()
        )));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Reads glTF from memory (GLB, or JSON with embedded `data:` buffers; a file
/// referencing external buffers needs [`read_path`]). Errors as [`read_path`].
pub fn read_slice(bytes: &[u8]) -> Result<Scene> {
    Ok(super::gltf_read::read(bytes, &Resolver::new(None, ReadOptions::default()))?.scene)
}

/// Encodes a scene as GLB bytes. The scene is validated first
/// ([`Scene::validate`]); a bad scene is an [`Error::Input`].
pub fn to_glb_bytes(scene: &Scene) -> Result<Vec<u8>> {
    super::gltf_write::to_glb(scene)
}

/// Writes a scene atomically: `.gltf` paths get JSON with an embedded base64
/// buffer, anything else a GLB. On error nothing is left at `path`.
pub fn write_path(path: &Path, scene: &Scene) -> Result<()> {
    let is_json = path
        .extension()
        .map(|e| e.eq_ignore_ascii_case("gltf"))
        .unwrap_or(false);
    let bytes = if is_json {
        super::gltf_write::to_gltf_json(scene)?
    } else {
        super::gltf_write::to_glb(scene)?
    };
    super::write_atomic(path, &bytes)
}

/// Whether `path` names a `.gltf` (JSON) output rather than a GLB.
pub fn is_gltf_json(path: &Path) -> bool {
    path.extension()
        .map(|e| e.eq_ignore_ascii_case("gltf"))
        .unwrap_or(false)
}

/// Encodes an edited source file for `path` (GLB, or `.gltf` JSON with an
/// embedded buffer) and returns the bytes and what the output could not
/// carry. Write them with `io::write_all_atomic` (together with a report).
pub fn encode_edit(
    path: &Path,
    edit: super::gltf_edit::Edit<'_>,
) -> Result<(Vec<u8>, Vec<String>)> {
    edit.finish(is_gltf_json(path))
}

/// Puts the file name in front of a Format message so the user knows which
/// file is broken.
fn prefix(err: Error, path: &Path) -> Error {
    match err {
        Error::Format(m) => Error::Format(format!("{}: {m}", path.display())),
        other => other,
    }
}

/// `(x, y, z)_gltf -> (x, -z, y)_blender` for points, normals and deltas.
pub fn vec_from_gltf(v: Vec3) -> Vec3 {
    Vec3::new(v.x, -v.z, v.y)
}

/// Inverse of [`vec_from_gltf`]: `(x, y, z)_blender -> (x, z, -y)_gltf`.
pub fn vec_to_gltf(v: Vec3) -> Vec3 {
    Vec3::new(v.x, v.z, -v.y)
}

/// Conjugates a rotation by the axis change: the rotation axis maps like a
/// vector, the angle is kept.
pub fn quat_from_gltf(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, -q.z, q.y, q.w)
}

/// Inverse of [`quat_from_gltf`].
pub fn quat_to_gltf(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, q.z, -q.y, q.w)
}

/// Axis-aligned scale under the axis change: `(sx, sy, sz) -> (sx, sz, sy)`
/// (its own inverse).
pub fn scale_axes_swap(s: Vec3) -> Vec3 {
    Vec3::new(s.x, s.z, s.y)
}

/// `blender_from_gltf`: the change-of-basis matrix `C`.
pub fn blender_from_gltf() -> Mat4 {
    Mat4::from_cols(
        glam::Vec4::new(1.0, 0.0, 0.0, 0.0),
        glam::Vec4::new(0.0, 0.0, 1.0, 0.0),
        glam::Vec4::new(0.0, -1.0, 0.0, 0.0),
        glam::Vec4::new(0.0, 0.0, 0.0, 1.0),
    )
}

/// `C M C^-1`: a transform between glTF spaces re-expressed between the
/// corresponding Blender spaces. Exact (only sign flips and swaps).
pub fn mat_from_gltf(m: Mat4) -> Mat4 {
    let c = blender_from_gltf();
    c * m * c.transpose()
}

/// Inverse of [`mat_from_gltf`]: `C^-1 M C`.
pub fn mat_to_gltf(m: Mat4) -> Mat4 {
    let c = blender_from_gltf();
    c.transpose() * m * c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gltf_up_and_forward_map_to_blender_up_and_forward() {
        // glTF +Y (up) is Blender +Z; glTF +Z (a character's forward) is
        // Blender -Y (where Blender characters face); +X stays.
        assert_eq!(vec_from_gltf(Vec3::Y), Vec3::Z);
        assert_eq!(vec_from_gltf(Vec3::Z), -Vec3::Y);
        assert_eq!(vec_from_gltf(Vec3::X), Vec3::X);
        let p = Vec3::new(0.3, -1.2, 2.5);
        assert_eq!(vec_to_gltf(vec_from_gltf(p)), p);
        assert_eq!(blender_from_gltf().transform_point3(p), vec_from_gltf(p));
        assert!(
            (blender_from_gltf().determinant() - 1.0).abs() < 1e-7,
            "a proper rotation"
        );
    }

    #[test]
    fn conversion_commutes_with_transforms_and_rotations() {
        let q = Quat::from_axis_angle(Vec3::new(0.2, 0.9, -0.4).normalize(), 0.77);
        let t = Vec3::new(0.1, 0.2, -0.3);
        let s = Vec3::new(1.0, 2.0, 3.0);
        let m = Mat4::from_scale_rotation_translation(s, q, t);
        let p = Vec3::new(-0.5, 0.25, 1.5);
        // Transform-then-convert equals convert-then-transform, for matrices,
        // quaternions and the TRS parts separately.
        let lhs = vec_from_gltf(m.transform_point3(p));
        let rhs = mat_from_gltf(m).transform_point3(vec_from_gltf(p));
        assert!((lhs - rhs).length() < 1e-5);
        let qb = quat_from_gltf(q);
        assert!((vec_from_gltf(q * p) - qb * vec_from_gltf(p)).length() < 1e-5);
        let mb = Mat4::from_scale_rotation_translation(scale_axes_swap(s), qb, vec_from_gltf(t));
        assert!(mb.abs_diff_eq(mat_from_gltf(m), 1e-5));
        assert!(mat_to_gltf(mat_from_gltf(m)).abs_diff_eq(m, 1e-6));
        assert_eq!(quat_to_gltf(qb), q);
    }
}
