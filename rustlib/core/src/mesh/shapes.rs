//! Small closed and open meshes with known geometry, for tests, benchmarks
//! and examples (analytic volumes and occupancies are known for each).

use glam::Vec3;

use super::TriMesh;

/// Axis-aligned cube of half-size `half` around `center`, 8 vertices and
/// 12 triangles, outward-facing (counter-clockwise seen from outside) unless
/// `inside_out`.
pub fn cube(center: Vec3, half: f32, inside_out: bool) -> TriMesh {
    let positions: Vec<Vec3> = (0..8)
        .map(|i| {
            let s = |bit: u32| if i & bit != 0 { half } else { -half };
            center + Vec3::new(s(1), s(2), s(4))
        })
        .collect();
    // Each face as a quad (a, b, c, d), counter-clockwise seen from outside.
    let quads = [
        [0, 2, 3, 1], // -z
        [4, 5, 7, 6], // +z
        [0, 1, 5, 4], // -y
        [2, 6, 7, 3], // +y
        [0, 4, 6, 2], // -x
        [1, 3, 7, 5], // +x
    ];
    let mut triangles = Vec::with_capacity(12);
    for q in quads {
        triangles.push([q[0], q[1], q[2]]);
        triangles.push([q[0], q[2], q[3]]);
    }
    if inside_out {
        for t in triangles.iter_mut() {
            t.swap(1, 2);
        }
    }
    TriMesh {
        positions,
        triangles,
    }
}

/// Axis-aligned cube of half-size `half` at the origin with its bottom
/// (-z) face removed: an open box with a square hole of 4 boundary edges.
pub fn open_box(half: f32) -> TriMesh {
    let mut m = cube(Vec3::ZERO, half, false);
    m.triangles.drain(0..2);
    m
}

/// UV sphere of `radius` around `center` with `segments` around the axis and
/// `rings` from pole to pole (both clamped to at least 3 and 2); outward
/// facing. It has `2 * segments * (rings - 1)` triangles.
pub fn uv_sphere(center: Vec3, radius: f32, segments: usize, rings: usize) -> TriMesh {
    let (seg, rings) = (segments.max(3), rings.max(2));
    let mut positions = vec![center + Vec3::new(0.0, 0.0, radius)];
    for r in 1..rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..seg {
            let phi = 2.0 * std::f32::consts::PI * s as f32 / seg as f32;
            positions.push(
                center
                    + radius
                        * Vec3::new(
                            theta.sin() * phi.cos(),
                            theta.sin() * phi.sin(),
                            theta.cos(),
                        ),
            );
        }
    }
    positions.push(center - Vec3::new(0.0, 0.0, radius));
    let south = (positions.len() - 1) as u32;
    let ring = |r: usize, s: usize| (1 + (r - 1) * seg + s % seg) as u32;
    let mut triangles = Vec::new();
    for s in 0..seg {
        triangles.push([0, ring(1, s), ring(1, s + 1)]);
    }
    for r in 1..rings - 1 {
        for s in 0..seg {
            let (a, b, c, d) = (
                ring(r, s),
                ring(r + 1, s),
                ring(r + 1, s + 1),
                ring(r, s + 1),
            );
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    for s in 0..seg {
        triangles.push([south, ring(rings - 1, s + 1), ring(rings - 1, s)]);
    }
    TriMesh {
        positions,
        triangles,
    }
}

/// Concatenates meshes into one (vertices appended, indices offset): a
/// multi-shell mesh.
pub fn concat(meshes: &[TriMesh]) -> TriMesh {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for m in meshes {
        let off = positions.len() as u32;
        positions.extend_from_slice(&m.positions);
        triangles.extend(m.triangles.iter().map(|t| t.map(|v| v + off)));
    }
    TriMesh {
        positions,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::triangle_areas;

    /// Signed volume by the divergence theorem: positive iff outward facing.
    fn signed_volume(m: &TriMesh) -> f64 {
        m.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| m.positions[v as usize].as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn shapes_are_outward_and_have_their_analytic_size() {
        let c = cube(Vec3::ONE, 0.5, false);
        assert!((signed_volume(&c) - 1.0).abs() < 1e-6);
        assert!((signed_volume(&cube(Vec3::ZERO, 0.5, true)) + 1.0).abs() < 1e-6);
        let area: f32 = triangle_areas(&c).iter().sum();
        assert!((area - 6.0).abs() < 1e-5);
        let s = uv_sphere(Vec3::ZERO, 1.0, 64, 32);
        assert_eq!(s.triangles.len(), 2 * 64 * 31);
        let v = signed_volume(&s);
        assert!(
            v > 0.0 && (v - 4.0 / 3.0 * std::f64::consts::PI).abs() < 0.02,
            "{v}"
        );
        assert!(TriMesh::new(s.positions.clone(), s.triangles.clone()).is_ok());
    }
}
