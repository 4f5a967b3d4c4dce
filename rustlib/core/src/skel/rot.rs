//! Small generic linear algebra for differentiable kernels (3-vectors, 3x3
//! matrices, affine 3x4 transforms) and rotation parameterisations with their
//! Jacobians: axis-angle (Rodrigues) and quaternions.
//!
//! Everything is generic over [`Real`] so gradient checks run in `f64`.
//! Matrices are row-major, `m[row][col]`, and act on column vectors.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use crate::real::Real;

/// A 3-vector.
pub type V3<T> = [T; 3];
/// A 3x3 matrix, row-major.
pub type M3<T> = [[T; 3]; 3];

/// The zero vector.
pub fn v3_zero<T: Real>() -> V3<T> {
    [T::zero(); 3]
}

/// The zero matrix.
pub fn m3_zero<T: Real>() -> M3<T> {
    [[T::zero(); 3]; 3]
}

/// The identity matrix.
pub fn m3_identity<T: Real>() -> M3<T> {
    let mut m = m3_zero();
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = T::one();
    }
    m
}

/// `a + b`.
#[inline]
pub fn add<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b`.
#[inline]
pub fn sub<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s * a`.
#[inline]
pub fn scale<T: Real>(a: V3<T>, s: T) -> V3<T> {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Dot product.
#[inline]
pub fn dot<T: Real>(a: V3<T>, b: V3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Cross product.
#[inline]
pub fn cross<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Euclidean norm.
#[inline]
pub fn norm<T: Real>(a: V3<T>) -> T {
    dot(a, a).sqrt()
}

/// `m * v`.
#[inline]
pub fn mv<T: Real>(m: &M3<T>, v: V3<T>) -> V3<T> {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// `m^T * v`.
#[inline]
pub fn mtv<T: Real>(m: &M3<T>, v: V3<T>) -> V3<T> {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

/// `a * b`.
pub fn mm<T: Real>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    let mut c = m3_zero();
    for (i, row) in c.iter_mut().enumerate() {
        for (j, cij) in row.iter_mut().enumerate() {
            *cij = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

/// `a^T`.
pub fn transpose<T: Real>(a: &M3<T>) -> M3<T> {
    let mut c = m3_zero();
    for (i, row) in c.iter_mut().enumerate() {
        for (j, cij) in row.iter_mut().enumerate() {
            *cij = a[j][i];
        }
    }
    c
}

/// `a * b^T`.
pub fn mmt<T: Real>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    mm(a, &transpose(b))
}

/// `a^T * b`.
pub fn mtm<T: Real>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    mm(&transpose(a), b)
}

/// Outer product `a b^T`.
pub fn outer<T: Real>(a: V3<T>, b: V3<T>) -> M3<T> {
    let mut c = m3_zero();
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i] * b[j];
        }
    }
    c
}

/// `a + b`, elementwise.
pub fn m3_add<T: Real>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    let mut c = *a;
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] += b[i][j];
        }
    }
    c
}

/// `sum_ij a_ij b_ij` (Frobenius inner product).
pub fn m3_inner<T: Real>(a: &M3<T>, b: &M3<T>) -> T {
    let mut s = T::zero();
    for i in 0..3 {
        for j in 0..3 {
            s += a[i][j] * b[i][j];
        }
    }
    s
}

/// The cross-product matrix `[w]_x` with `[w]_x v = w x v`.
pub fn hat<T: Real>(w: V3<T>) -> M3<T> {
    let z = T::zero();
    [[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]]
}

/// An affine transform `x -> m x + t` (3x4), used for rigid bone transforms
/// and skinning matrices. Not assumed orthonormal anywhere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine<T> {
    pub m: M3<T>,
    pub t: V3<T>,
}

impl<T: Real> Affine<T> {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            m: m3_identity(),
            t: v3_zero(),
        }
    }

    /// The all-zero transform (the zero gradient).
    pub fn zero() -> Self {
        Self {
            m: m3_zero(),
            t: v3_zero(),
        }
    }

    /// `self(x) = m x + t`.
    #[inline]
    pub fn apply(&self, x: V3<T>) -> V3<T> {
        add(mv(&self.m, x), self.t)
    }

    /// `self ∘ other`.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            m: mm(&self.m, &other.m),
            t: self.apply(other.t),
        }
    }

    /// Elementwise sum (accumulating gradients).
    pub fn add_assign(&mut self, other: &Self) {
        for i in 0..3 {
            for j in 0..3 {
                self.m[i][j] += other.m[i][j];
            }
            self.t[i] += other.t[i];
        }
    }

    /// Converts the scalar type.
    pub fn cast<U: Real>(&self) -> Affine<U> {
        let mut m = m3_zero::<U>();
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = U::of(self.m[i][j].to64());
            }
        }
        Affine {
            m,
            t: [
                U::of(self.t[0].to64()),
                U::of(self.t[1].to64()),
                U::of(self.t[2].to64()),
            ],
        }
    }

    /// From a glam matrix (its last row is ignored: affine part only).
    pub fn from_mat4(a: &glam::Mat4) -> Self {
        let c = a.to_cols_array_2d();
        let mut m = m3_zero();
        for (i, row) in m.iter_mut().enumerate() {
            for (j, mij) in row.iter_mut().enumerate() {
                *mij = T::of(c[j][i] as f64);
            }
        }
        Self {
            m,
            t: [
                T::of(c[3][0] as f64),
                T::of(c[3][1] as f64),
                T::of(c[3][2] as f64),
            ],
        }
    }

    /// The inverse computed in f64, or `None` when the linear part is
    /// singular (|det| below 1e-12).
    pub fn inverse(&self) -> Option<Self> {
        let a: Affine<f64> = self.cast();
        let m = &a.m;
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        if !det.is_finite() || det.abs() < 1e-12 {
            return None;
        }
        let inv_det = 1.0 / det;
        let mut inv = [[0.0f64; 3]; 3];
        for (i, row) in inv.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                // Cofactor of (j, i) gives the adjugate's (i, j) entry.
                let (r0, r1) = ((j + 1) % 3, (j + 2) % 3);
                let (c0, c1) = ((i + 1) % 3, (i + 2) % 3);
                *v = (m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]) * inv_det;
            }
        }
        let t = mv(&inv, a.t);
        Some(
            Affine {
                m: inv,
                t: [-t[0], -t[1], -t[2]],
            }
            .cast(),
        )
    }
}

/// Rotation matrix of an axis-angle vector `w` (angle `|w|`, axis `w/|w|`)
/// by Rodrigues' formula `R = I + A [w]_x + B [w]_x^2`, `A = sin θ / θ`,
/// `B = (1 - cos θ) / θ²`, with the Jacobian `dR/dw_i` for i = 0, 1, 2:
/// `A [e_i]_x + B ([e_i]_x [w]_x + [w]_x [e_i]_x) + C w_i [w]_x + D w_i [w]_x²`
/// where `C = A'(θ)/θ`, `D = B'(θ)/θ`. Taylor series below θ = 1e-3 keep it
/// exact to rounding at and near the identity.
pub fn axis_angle_to_matrix<T: Real>(w: V3<T>) -> (M3<T>, [M3<T>; 3]) {
    let t2 = dot(w, w);
    let t2_64 = t2.to64();
    let (a, b, c, d) = if t2_64 < 1e-6 {
        let t4 = t2 * t2;
        (
            T::one() - t2 / T::of(6.0) + t4 / T::of(120.0),
            T::of(0.5) - t2 / T::of(24.0) + t4 / T::of(720.0),
            T::of(-1.0 / 3.0) + t2 / T::of(30.0) - t4 / T::of(840.0),
            T::of(-1.0 / 12.0) + t2 / T::of(180.0) - t4 / T::of(6720.0),
        )
    } else {
        let th = t2.sqrt();
        let (s, co) = (th.sin(), th.cos());
        let a = s / th;
        let b = (T::one() - co) / t2;
        let c = (th * co - s) / (t2 * th);
        let d = (th * s - T::of(2.0) * (T::one() - co)) / (t2 * t2);
        (a, b, c, d)
    };
    let k = hat(w);
    let k2 = mm(&k, &k);
    let mut r = m3_identity();
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] += a * k[i][j] + b * k2[i][j];
        }
    }
    let mut jac = [m3_zero(); 3];
    for (i, ji) in jac.iter_mut().enumerate() {
        let mut e = v3_zero();
        e[i] = T::one();
        let ei = hat(e);
        let sym = m3_add(&mm(&ei, &k), &mm(&k, &ei));
        for r_ in 0..3 {
            for c_ in 0..3 {
                ji[r_][c_] =
                    a * ei[r_][c_] + b * sym[r_][c_] + c * w[i] * k[r_][c_] + d * w[i] * k2[r_][c_];
            }
        }
    }
    (r, jac)
}

/// Pulls a matrix gradient `dL/dR` back to the 3 parameters whose
/// Jacobian is `jac` (from [`axis_angle_to_matrix`]).
pub fn pull_back3<T: Real>(jac: &[M3<T>; 3], d_r: &M3<T>) -> V3<T> {
    [
        m3_inner(&jac[0], d_r),
        m3_inner(&jac[1], d_r),
        m3_inner(&jac[2], d_r),
    ]
}

/// Pulls a matrix gradient back to the 4 quaternion components.
pub fn pull_back4<T: Real>(jac: &[M3<T>; 4], d_r: &M3<T>) -> [T; 4] {
    [
        m3_inner(&jac[0], d_r),
        m3_inner(&jac[1], d_r),
        m3_inner(&jac[2], d_r),
        m3_inner(&jac[3], d_r),
    ]
}

/// Rotation matrix of a quaternion `q = [x, y, z, w]` (glam's order), which
/// need not be unit: `R = R_h(q) / |q|²` where `R_h` is the homogeneous
/// quadratic form, so `R` equals the rotation of `q / |q|`. Returns `R` and
/// `dR/dq_a = (dR_h/dq_a - 2 q_a R) / |q|²`. `None` when `|q|² < 1e-20`.
pub fn quat_to_matrix<T: Real>(q: [T; 4]) -> Option<(M3<T>, [M3<T>; 4])> {
    let [x, y, z, w] = q;
    let n = x * x + y * y + z * z + w * w;
    if n.to64().is_nan() || n.to64() < 1e-20 {
        return None;
    }
    let two = T::of(2.0);
    let rh: M3<T> = [
        [
            w * w + x * x - y * y - z * z,
            two * (x * y - w * z),
            two * (x * z + w * y),
        ],
        [
            two * (x * y + w * z),
            w * w - x * x + y * y - z * z,
            two * (y * z - w * x),
        ],
        [
            two * (x * z - w * y),
            two * (y * z + w * x),
            w * w - x * x - y * y + z * z,
        ],
    ];
    // Partial derivatives of R_h with respect to x, y, z, w.
    let dx: M3<T> = [
        [two * x, two * y, two * z],
        [two * y, -two * x, -two * w],
        [two * z, two * w, -two * x],
    ];
    let dy: M3<T> = [
        [-two * y, two * x, two * w],
        [two * x, two * y, two * z],
        [-two * w, two * z, -two * y],
    ];
    let dz: M3<T> = [
        [-two * z, -two * w, two * x],
        [two * w, -two * z, two * y],
        [two * x, two * y, two * z],
    ];
    let dw: M3<T> = [
        [two * w, -two * z, two * y],
        [two * z, two * w, -two * x],
        [-two * y, two * x, two * w],
    ];
    let inv_n = T::one() / n;
    let mut r = m3_zero();
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = rh[i][j] * inv_n;
        }
    }
    let mut jac = [dx, dy, dz, dw];
    for (a, ja) in jac.iter_mut().enumerate() {
        for i in 0..3 {
            for j in 0..3 {
                ja[i][j] = (ja[i][j] - two * q[a] * r[i][j]) * inv_n;
            }
        }
    }
    Some((r, jac))
}

/// Hamilton product `a * b` of quaternions `[x, y, z, w]`: rotating by the
/// result equals rotating by `b`, then by `a`.
pub fn quat_mul<T: Real>(a: [T; 4], b: [T; 4]) -> [T; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// The unit quaternion `[x, y, z, w]` of an axis-angle vector.
pub fn quat_from_axis_angle<T: Real>(w: V3<T>) -> [T; 4] {
    let th = norm(w);
    if th.to64() < 1e-12 {
        return [T::zero(), T::zero(), T::zero(), T::one()];
    }
    let h = th * T::of(0.5);
    let s = h.sin() / th;
    [w[0] * s, w[1] * s, w[2] * s, h.cos()]
}

/// The axis-angle vector of a rotation matrix (angle in [0, π]); the inverse
/// of [`axis_angle_to_matrix`] away from θ = π, where the axis sign is
/// ambiguous and taken from the matrix diagonal.
pub fn matrix_to_axis_angle<T: Real>(r: &M3<T>) -> V3<T> {
    let r64: M3<f64> = std::array::from_fn(|i| std::array::from_fn(|j| r[i][j].to64()));
    let tr = r64[0][0] + r64[1][1] + r64[2][2];
    let cos_t = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0);
    let th = cos_t.acos();
    let v = [
        r64[2][1] - r64[1][2],
        r64[0][2] - r64[2][0],
        r64[1][0] - r64[0][1],
    ];
    let out = if th < 1e-6 {
        [v[0] * 0.5, v[1] * 0.5, v[2] * 0.5]
    } else if std::f64::consts::PI - th > 1e-4 {
        let s = th / (2.0 * th.sin());
        [v[0] * s, v[1] * s, v[2] * s]
    } else {
        // Near π: R ≈ 2 a aᵀ - I, so a_i² = (R_ii + 1) / 2.
        let mut a = [0.0f64; 3];
        let i = (0..3).fold(0, |b, k| if r64[k][k] > r64[b][b] { k } else { b });
        a[i] = ((r64[i][i] + 1.0) * 0.5).max(0.0).sqrt();
        for k in 0..3 {
            if k != i && a[i] > 0.0 {
                a[k] = (r64[i][k] + r64[k][i]) / (4.0 * a[i]);
            }
        }
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-300);
        [a[0] / n * th, a[1] / n * th, a[2] / n * th]
    };
    [T::of(out[0]), T::of(out[1]), T::of(out[2])]
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rand_m3(rng: &mut ChaCha8Rng) -> M3<f64> {
        std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
    }

    #[test]
    fn rodrigues_is_orthonormal_and_matches_glam() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let w: V3<f64> = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let (r, _) = axis_angle_to_matrix(w);
            let rtr = mtm(&r, &r);
            for i in 0..3 {
                for j in 0..3 {
                    let e = if i == j { 1.0 } else { 0.0 };
                    assert!((rtr[i][j] - e).abs() < 1e-12);
                }
            }
            let axis = glam::DVec3::from(w).normalize();
            let g = glam::DMat3::from_axis_angle(axis, norm(w));
            for i in 0..3 {
                for j in 0..3 {
                    assert!((g.col(j)[i] - r[i][j]).abs() < 1e-12);
                }
            }
            let back = matrix_to_axis_angle(&r);
            assert!(norm(sub(back, w)) < 1e-9, "{back:?} vs {w:?}");
        }
    }

    #[test]
    fn rodrigues_jacobian_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        // Large angles, small angles (series branch) and the exact identity.
        let cases: Vec<V3<f64>> = vec![
            std::array::from_fn(|_| rng.random_range(-2.0..2.0)),
            std::array::from_fn(|_| rng.random_range(-2.0..2.0)),
            [1e-4, -3e-4, 2e-4],
            [0.0, 0.0, 0.0],
        ];
        for w in cases {
            let g = rand_m3(&mut rng);
            let (_, jac) = axis_angle_to_matrix(w);
            let analytic = pull_back3(&jac, &g);
            let numeric = numeric_gradient(
                &mut |x: &[f64]| m3_inner(&axis_angle_to_matrix([x[0], x[1], x[2]]).0, &g),
                &w,
                1e-6,
            );
            assert!(
                max_relative_error(&analytic, &numeric) < 1e-7,
                "{analytic:?} {numeric:?}"
            );
        }
    }

    #[test]
    fn quaternion_matches_axis_angle_and_jacobian_checks() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..5 {
            let w: V3<f64> = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let q = quat_from_axis_angle(w);
            // A non-unit multiple gives the same rotation.
            let q2 = [q[0] * 1.7, q[1] * 1.7, q[2] * 1.7, q[3] * 1.7];
            let (rq, jac) = quat_to_matrix(q2).unwrap();
            let (ra, _) = axis_angle_to_matrix(w);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((rq[i][j] - ra[i][j]).abs() < 1e-12);
                }
            }
            let g = rand_m3(&mut rng);
            let analytic = pull_back4(&jac, &g);
            let numeric = numeric_gradient(
                &mut |x: &[f64]| m3_inner(&quat_to_matrix([x[0], x[1], x[2], x[3]]).unwrap().0, &g),
                &q2,
                1e-6,
            );
            assert!(max_relative_error(&analytic, &numeric) < 1e-7);
        }
        assert!(quat_to_matrix([0.0f64; 4]).is_none());
    }

    #[test]
    fn quaternion_product_composes_rotations() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let wa: V3<f64> = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
        let wb: V3<f64> = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
        let qab = quat_mul(quat_from_axis_angle(wa), quat_from_axis_angle(wb));
        let rab = mm(&axis_angle_to_matrix(wa).0, &axis_angle_to_matrix(wb).0);
        let rq = quat_to_matrix(qab).unwrap().0;
        for i in 0..3 {
            for j in 0..3 {
                assert!((rab[i][j] - rq[i][j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn affine_inverse_round_trips() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let a = Affine {
            m: rand_m3(&mut rng),
            t: [0.3, -0.2, 0.9],
        };
        let inv = a.inverse().unwrap();
        let id = a.compose(&inv);
        for i in 0..3 {
            for j in 0..3 {
                assert!((id.m[i][j] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-10);
            }
            assert!(id.t[i].abs() < 1e-10);
        }
        assert!(Affine::<f64>::zero().inverse().is_none());
    }
}
