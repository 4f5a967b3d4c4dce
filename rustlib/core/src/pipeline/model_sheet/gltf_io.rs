//! glTF scenes in and out of the model-sheet pipeline (the CLI's
//! `limber sheet`): the scene's first mesh is the base mesh (its COLOR_0, if
//! any, the base colours), and the result is written as the deformed mesh
//! with flat palette colours in COLOR_0 plus the decals as a coloured POINTS
//! primitive.
//!
//! The base is read as the file has it, vertices split at UV seams and hard
//! edges included; `run` welds them for its stages ([`super::weld`]) and
//! returns one position per file vertex (copies of a point get the same
//! one), so the output keeps the file's vertices, in order, each with its
//! own attributes, and no seam tears.

use glam::{Mat4, Vec3};

use crate::io::gltf_edit::Edit;

use super::Output;
use crate::error::{Error, Result};
use crate::image::{linear_to_srgb, srgb_to_linear};
use crate::io::scene::{PointSet, Scene};
use crate::mesh::TriMesh;

/// The base mesh taken from a scene, in world space (the space the drawings'
/// yaw angles refer to: Blender's, Z up, the character facing -Y).
#[derive(Debug, Clone)]
pub struct BaseMesh {
    pub mesh: TriMesh,
    /// sRGB colour per vertex, from the mesh's COLOR_0 (linear in glTF).
    pub vertex_colours: Option<Vec<[f32; 3]>>,
    pub mesh_index: usize,
    pub name: String,
    pub world_from_mesh: Mat4,
}

/// The first mesh of `scene` as the base mesh, placed in world space.
///
/// Errors: a scene without meshes, or a mesh transform that cannot be
/// inverted (the result is written back in the mesh's own space).
pub fn base_from_scene(scene: &Scene) -> Result<BaseMesh> {
    let (mesh_index, data) = scene.meshes.iter().enumerate().next().ok_or_else(|| {
        Error::input("the glTF file has no mesh: `limber sheet` needs a base mesh to refine")
    })?;
    let world_from_mesh = data.world_from_mesh;
    if world_from_mesh.determinant().abs() < 1e-12 || !world_from_mesh.is_finite() {
        return Err(Error::input(format!(
            "mesh '{}' has a degenerate node transform (determinant 0); apply or fix its scale",
            data.name
        )));
    }
    let positions: Vec<Vec3> = data
        .positions
        .iter()
        .map(|&p| world_from_mesh.transform_point3(p))
        .collect();
    let mesh = TriMesh::new(positions, data.triangles.clone())?;
    let vertex_colours = data.colors.as_ref().map(|colours| {
        colours
            .iter()
            .map(|c| {
                [
                    linear_to_srgb(c[0]),
                    linear_to_srgb(c[1]),
                    linear_to_srgb(c[2]),
                ]
            })
            .collect()
    });
    Ok(BaseMesh {
        mesh,
        vertex_colours,
        mesh_index,
        name: data.name.clone(),
        world_from_mesh,
    })
}

/// Splits vertices shared by faces of different labels so that each face's
/// corners can carry its flat colour as a per-vertex COLOR_0. The first
/// label group around a vertex keeps the vertex's index (so the original
/// vertices come first, in their order); every further group gets a copy
/// appended. Returns (vertex sources, new triangles).
pub fn split_by_label(
    vertex_count: usize,
    triangles: &[[u32; 3]],
    face_labels: &[u32],
) -> Result<(Vec<u32>, Vec<[u32; 3]>)> {
    if face_labels.len() != triangles.len() {
        return Err(Error::input(format!(
            "{} face labels for {} triangles",
            face_labels.len(),
            triangles.len()
        )));
    }
    // (vertex, label) -> output vertex; the first label seen at a vertex
    // keeps the vertex itself.
    let mut first_label: Vec<Option<u32>> = vec![None; vertex_count];
    let mut extra: std::collections::BTreeMap<(u32, u32), u32> = Default::default();
    let mut sources: Vec<u32> = (0..vertex_count as u32).collect();
    let mut out = Vec::with_capacity(triangles.len());
    for (tri, &label) in triangles.iter().zip(face_labels) {
        let mut new_tri = [0u32; 3];
        for (slot, &v) in new_tri.iter_mut().zip(tri) {
            let vi = v as usize;
            let first = first_label.get_mut(vi).ok_or_else(|| {
                Error::input(format!(
                    "triangle index {v} out of range ({vertex_count} vertices)"
                ))
            })?;
            *slot = match *first {
                None => {
                    *first = Some(label);
                    v
                }
                Some(l) if l == label => v,
                Some(_) => *extra.entry((v, label)).or_insert_with(|| {
                    sources.push(v);
                    (sources.len() - 1) as u32
                }),
            };
        }
        out.push(new_tri);
    }
    Ok((sources, out))
}

/// The result as edits of the base file (`io::gltf_edit`): the base mesh's
/// vertices split so each face carries its flat palette colour, at their
/// deformed world positions, and the decals as a coloured point set
/// parented to the mesh.
#[derive(Debug, Clone)]
pub struct SheetEdits {
    pub mesh_index: usize,
    /// Per output vertex: the base vertex it copies (the base vertices
    /// first, in order).
    pub sources: Vec<u32>,
    /// Same count and order as the base mesh's triangles.
    pub triangles: Vec<[u32; 3]>,
    /// World space (Blender).
    pub positions: Vec<Vec3>,
    /// Linear RGBA per output vertex.
    pub colours: Vec<[f32; 4]>,
    pub decals: Option<PointSet>,
}

/// Builds the [`SheetEdits`] of a result.
pub fn sheet_edits(base: &BaseMesh, out: &Output) -> Result<SheetEdits> {
    let (sources, triangles) =
        split_by_label(out.positions.len(), &base.mesh.triangles, &out.face_labels)?;
    // The colour of a split vertex is the label of the faces that use it.
    let mut colours = vec![[0.0f32, 0.0, 0.0, 1.0]; sources.len()];
    for (tri, colour) in triangles.iter().zip(&out.face_colours) {
        let linear = [
            srgb_to_linear(colour[0]),
            srgb_to_linear(colour[1]),
            srgb_to_linear(colour[2]),
            1.0,
        ];
        for &v in tri {
            colours[v as usize] = linear;
        }
    }
    let positions = sources
        .iter()
        .map(|&s| Vec3::from(out.positions[s as usize]))
        .collect();
    let decals = (!out.decals.points.is_empty()).then(|| PointSet {
        name: format!("{}_decals", base.name),
        positions: out.decals.points.iter().map(|&p| Vec3::from(p)).collect(),
        colors: Some(
            out.decals
                .colours
                .iter()
                .map(|c| {
                    [
                        srgb_to_linear(c[0]),
                        srgb_to_linear(c[1]),
                        srgb_to_linear(c[2]),
                        1.0,
                    ]
                })
                .collect(),
        ),
        parent_mesh: Some(base.mesh_index),
    });
    Ok(SheetEdits {
        mesh_index: base.mesh_index,
        sources,
        triangles,
        positions,
        colours,
        decals,
    })
}

/// Applies [`SheetEdits`] to an edit of the base file.
pub fn apply_sheet_edits(edit: &mut Edit<'_>, edits: &SheetEdits) -> Result<()> {
    edit.replace_geometry(
        edits.mesh_index,
        &edits.sources,
        &edits.triangles,
        &edits.positions,
        Some(&edits.colours),
    )?;
    if let Some(decals) = &edits.decals {
        edit.add_point_set(decals, Some(edits.mesh_index))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_keeps_original_vertices_first_and_separates_labels() {
        // Two triangles sharing the edge (1, 2), labelled differently.
        let tris = [[0, 1, 2], [2, 1, 3]];
        let (sources, out) = split_by_label(4, &tris, &[0, 1]).unwrap();
        assert_eq!(&sources[..4], &[0, 1, 2, 3]);
        assert_eq!(
            sources.len(),
            6,
            "the shared edge's two vertices are duplicated"
        );
        assert_eq!(out[0], [0, 1, 2]);
        let [a, b, c] = out[1];
        assert_eq!(
            [
                sources[a as usize],
                sources[b as usize],
                sources[c as usize]
            ],
            [2, 1, 3]
        );
        assert!(a >= 4 && b >= 4 && c == 3);
        // Same labels: nothing is split.
        let (sources, out) = split_by_label(4, &tris, &[5, 5]).unwrap();
        assert_eq!(sources.len(), 4);
        assert_eq!(out, tris.to_vec());
        assert!(split_by_label(4, &tris, &[0]).is_err());
        assert!(split_by_label(3, &tris, &[0, 0]).is_err());
    }
}
