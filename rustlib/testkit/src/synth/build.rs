//! Building blocks for procedural characters: a skeleton-and-mesh builder
//! with capsule limbs (optionally flattened, for wings) whose vertices blend
//! into the parent bone near the joint, tubes with smooth weights along a
//! chain, and subdivided rigid boxes (weights 0/1).

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use glam::{Mat4, Vec3};

use limber_core::error::Result;
use limber_core::mesh::TriMesh;
use limber_core::skel::{Skeleton, SparseWeights};

/// Accumulates bones, mesh shells and per-vertex weights (top-4, sum 1).
#[derive(Debug)]
pub struct Builder {
    /// Multiplier of every shell's segment and ring counts (1: as given).
    detail: f32,
    names: Vec<String>,
    parents: Vec<Option<usize>>,
    heads: Vec<Vec3>,
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    weights: Vec<[(u32, f32); 4]>,
}

/// A unit vector perpendicular to `axis`, preferring `hint`'s direction.
fn perpendicular(axis: Vec3, hint: Vec3) -> Vec3 {
    let h = hint - axis * hint.dot(axis);
    if h.length_squared() > 1e-8 {
        h.normalize()
    } else {
        axis.any_orthonormal_vector()
    }
}

impl Default for Builder {
    fn default() -> Self {
        Self::with_detail(1.0)
    }
}

impl Builder {
    /// An empty builder whose shells get `detail` times the segment and ring
    /// counts they are given (rounded, at least the given count's minimum
    /// of 3 around and 1 along); 1 keeps them as given, and a non-finite or
    /// non-positive `detail` counts as 1.
    pub fn with_detail(detail: f32) -> Self {
        Self {
            detail: if detail.is_finite() && detail > 0.0 {
                detail
            } else {
                1.0
            },
            names: Vec::new(),
            parents: Vec::new(),
            heads: Vec::new(),
            positions: Vec::new(),
            triangles: Vec::new(),
            weights: Vec::new(),
        }
    }

    /// `n` scaled by the detail factor, at least `min`.
    fn scaled(&self, n: usize, min: usize) -> usize {
        ((n as f32 * self.detail).round() as usize).max(min)
    }

    /// Adds a bone whose rest frame is axis-aligned with its head at `head`
    /// (local rotations of procedural clips are therefore in armature axes).
    pub fn bone(&mut self, name: &str, parent: Option<usize>, head: Vec3) -> usize {
        self.names.push(name.to_string());
        self.parents.push(parent);
        self.heads.push(head);
        self.names.len() - 1
    }

    /// Number of bones so far.
    pub fn bone_count(&self) -> usize {
        self.names.len()
    }

    /// Head of bone `b`.
    pub fn head(&self, b: usize) -> Vec3 {
        self.heads[b]
    }

    fn push_vertex(&mut self, p: Vec3, w: [(u32, f32); 4]) -> u32 {
        self.positions.push(p);
        self.weights.push(w);
        (self.positions.len() - 1) as u32
    }

    /// Capsule from `a` to `b`, radius `ru` along `hint` and `rv` along
    /// `axis x hint` (equal radii give a round capsule), `segments` around,
    /// `rings` along the cylinder and 4 latitude rings per cap. Weights: bone
    /// `bone`, blended linearly with `blend = Some((parent, length))` from
    /// 50/50 at `a` to all-`bone` at `length` along the axis.
    #[allow(clippy::too_many_arguments)]
    pub fn capsule(
        &mut self,
        bone: usize,
        a: Vec3,
        b: Vec3,
        ru: f32,
        rv: f32,
        hint: Vec3,
        blend: Option<(usize, f32)>,
        segments: usize,
        rings: usize,
    ) {
        let axis_vec = b - a;
        let len = axis_vec.length().max(1e-6);
        let axis = axis_vec / len;
        let u = perpendicular(axis, hint);
        let v = axis.cross(u);
        let r_max = ru.max(rv);
        let (segments, rings) = (self.scaled(segments, 3), self.scaled(rings, 1));
        // Latitude profile: (offset along axis from a, radius factor).
        let cap = self.scaled(4, 1);
        let mut profile: Vec<(f32, f32)> = Vec::new();
        for i in 1..=cap {
            let th = std::f32::consts::FRAC_PI_2 * (1.0 - i as f32 / cap as f32);
            profile.push((-th.sin() * r_max * 0.5, th.cos()));
        }
        for i in 1..rings {
            profile.push((len * i as f32 / rings as f32, 1.0));
        }
        for i in 0..cap {
            let th = std::f32::consts::FRAC_PI_2 * (i as f32 / cap as f32);
            profile.push((len + th.sin() * r_max * 0.5, th.cos()));
        }
        let weight_at = |s: f32| -> [(u32, f32); 4] {
            let mut w = [(bone as u32, 1.0), (0, 0.0), (0, 0.0), (0, 0.0)];
            if let Some((parent, blend_len)) = blend {
                let t = (s / blend_len.max(1e-6)).clamp(0.0, 1.0);
                let wp = 0.5 * (1.0 - t);
                if wp > 0.0 {
                    w[0].1 = 1.0 - wp;
                    w[1] = (parent as u32, wp);
                }
            }
            w
        };
        let south = self.push_vertex(a - axis * r_max * 0.5, weight_at(0.0));
        let first = self.positions.len() as u32;
        for &(s, f) in &profile {
            let c = a + axis * s;
            let w = weight_at(s.max(0.0));
            for k in 0..segments {
                let ang = std::f32::consts::TAU * k as f32 / segments as f32;
                let p = c + (u * (ang.cos() * ru) + v * (ang.sin() * rv)) * f;
                self.push_vertex(p, w);
            }
        }
        let north = self.push_vertex(b + axis * r_max * 0.5, weight_at(len));
        let seg = segments as u32;
        for k in 0..seg {
            let k1 = (k + 1) % seg;
            self.triangles.push([south, first + k1, first + k]);
        }
        for r in 0..profile.len() as u32 - 1 {
            let (r0, r1) = (first + r * seg, first + (r + 1) * seg);
            for k in 0..seg {
                let k1 = (k + 1) % seg;
                self.triangles.push([r0 + k, r0 + k1, r1 + k1]);
                self.triangles.push([r0 + k, r1 + k1, r1 + k]);
            }
        }
        let last = first + (profile.len() as u32 - 1) * seg;
        for k in 0..seg {
            let k1 = (k + 1) % seg;
            self.triangles.push([last + k, last + k1, north]);
        }
    }

    /// One closed tube along a polyline of joints `chain` (bone heads, the
    /// last point `tip`), radius tapering from `r0` to `r1`. Each ring's
    /// weights are hat functions centred on the bones' midpoints (at most
    /// two bones per ring), so weights vary smoothly along the body.
    pub fn tube(
        &mut self,
        chain: &[usize],
        tip: Vec3,
        r0: f32,
        r1: f32,
        segments: usize,
        rings_per_bone: usize,
    ) {
        let mut pts: Vec<Vec3> = chain.iter().map(|&b| self.heads[b]).collect();
        pts.push(tip);
        let nb = chain.len();
        let (segments, rings_per_bone) = (self.scaled(segments, 3), self.scaled(rings_per_bone, 1));
        let total = nb * rings_per_bone;
        let first = self.positions.len() as u32;
        let seg = segments as u32;
        for r in 0..=total {
            let s = r as f32 / rings_per_bone as f32; // in bone units
            let bi = (s.floor() as usize).min(nb - 1);
            let local = s - bi as f32;
            let a = pts[bi];
            let b = pts[bi + 1];
            let c = a.lerp(b, local);
            let axis = (b - a).normalize_or(Vec3::Y);
            let u = perpendicular(axis, Vec3::Z);
            let v = axis.cross(u);
            let rad = r0 + (r1 - r0) * (r as f32 / total as f32);
            // Hat weights on bone midpoints.
            let mut w: Vec<(u32, f32)> = (0..nb)
                .map(|k| {
                    (
                        chain[k] as u32,
                        (1.0 - (s - (k as f32 + 0.5)).abs()).max(0.0),
                    )
                })
                .filter(|x| x.1 > 0.0)
                .collect();
            if w.is_empty() {
                w.push((chain[bi] as u32, 1.0));
            }
            let sum: f32 = w.iter().map(|x| x.1).sum();
            let mut row = [(0u32, 0.0f32); 4];
            for (slot, x) in row.iter_mut().zip(&w) {
                *slot = (x.0, x.1 / sum);
            }
            for k in 0..segments {
                let ang = std::f32::consts::TAU * k as f32 / segments as f32;
                self.push_vertex(c + (u * ang.cos() + v * ang.sin()) * rad, row);
            }
        }
        for r in 0..total as u32 {
            let (r0, r1) = (first + r * seg, first + (r + 1) * seg);
            for k in 0..seg {
                let k1 = (k + 1) % seg;
                self.triangles.push([r0 + k, r0 + k1, r1 + k1]);
                self.triangles.push([r0 + k, r1 + k1, r1 + k]);
            }
        }
        // Close both ends with fans around their centres.
        let row_w = |b: &Builder, ring: u32| b.weights[(first + ring * seg) as usize];
        let w_start = row_w(self, 0);
        let w_end = row_w(self, total as u32);
        let c0 = self.push_vertex(pts[0], w_start);
        let c1 = self.push_vertex(tip, w_end);
        let last = first + total as u32 * seg;
        for k in 0..seg {
            let k1 = (k + 1) % seg;
            self.triangles.push([c0, first + k1, first + k]);
            self.triangles.push([last + k, last + k1, c1]);
        }
    }

    /// A rigid box (all weight on `bone`) centred at `center` with half
    /// extents `half`, each face an `n x n` grid (shells are not welded).
    pub fn rigid_box(&mut self, bone: usize, center: Vec3, half: Vec3, n: usize) {
        let n = self.scaled(n, 1);
        let w = [(bone as u32, 1.0), (0, 0.0), (0, 0.0), (0, 0.0)];
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let mut normal = Vec3::ZERO;
                normal[axis] = sign;
                let (ua, va) = ((axis + 1) % 3, (axis + 2) % 3);
                let first = self.positions.len() as u32;
                for i in 0..=n {
                    for j in 0..=n {
                        let mut p = Vec3::ZERO;
                        p[axis] = sign * half[axis];
                        p[ua] = half[ua] * (2.0 * i as f32 / n as f32 - 1.0);
                        p[va] = half[va] * (2.0 * j as f32 / n as f32 - 1.0);
                        self.push_vertex(center + p, w);
                    }
                }
                let row = (n + 1) as u32;
                for i in 0..n as u32 {
                    for j in 0..n as u32 {
                        let a = first + i * row + j;
                        let (b, c, d) = (a + row, a + row + 1, a + 1);
                        // Outward winding: flip on the negative faces.
                        if sign > 0.0 {
                            self.triangles.push([a, b, c]);
                            self.triangles.push([a, c, d]);
                        } else {
                            self.triangles.push([a, c, b]);
                            self.triangles.push([a, d, c]);
                        }
                    }
                }
            }
        }
    }

    /// Validated mesh, skeleton and top-4 weights (renormalised).
    pub fn finish(self) -> Result<(TriMesh, Skeleton, SparseWeights<f32>)> {
        let rest = self
            .heads
            .iter()
            .map(|&h| Mat4::from_translation(h))
            .collect();
        let skeleton = Skeleton::new(self.names, self.parents, rest)?;
        let mut indices = Vec::with_capacity(self.weights.len() * 4);
        let mut values = Vec::with_capacity(self.weights.len() * 4);
        for row in &self.weights {
            for &(j, w) in row {
                indices.push(j);
                values.push(w);
            }
        }
        let weights = SparseWeights::new(4, skeleton.len(), indices, values)?.normalised();
        let mesh = TriMesh::new(self.positions, self.triangles)?;
        Ok((mesh, skeleton, weights))
    }
}
