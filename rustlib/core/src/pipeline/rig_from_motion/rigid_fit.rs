//! Weighted least-squares rigid transforms between point sets (Horn 1987,
//! closed form by unit quaternions). Used to initialise per-joint motion
//! from example animations before gradient refinement.

use glam::{DMat3, DQuat, DVec3, Quat, Vec3};

/// The rigid motion `q = rotation * p + translation` minimising
/// `sum_i w_i |rotation * a_i + translation - b_i|^2`. Returns `None` when
/// the weights sum to zero. With fewer than three non-collinear points the
/// rotation is one of the minimisers (Jacobi picks a deterministic one).
pub fn fit_rigid(a: &[Vec3], b: &[Vec3], w: &[f32]) -> Option<(Quat, Vec3)> {
    let total: f64 = w.iter().map(|&x| x.max(0.0) as f64).sum();
    if !(total > 0.0) || a.len() != b.len() || a.len() != w.len() {
        return None;
    }
    let (mut ca, mut cb) = (DVec3::ZERO, DVec3::ZERO);
    for i in 0..a.len() {
        let wi = w[i].max(0.0) as f64;
        ca += a[i].as_dvec3() * wi;
        cb += b[i].as_dvec3() * wi;
    }
    ca /= total;
    cb /= total;
    // Cross-covariance S[r][c] = sum w (a - ca)_r (b - cb)_c.
    let mut s = [[0.0f64; 3]; 3];
    for i in 0..a.len() {
        let wi = w[i].max(0.0) as f64;
        let pa = a[i].as_dvec3() - ca;
        let pb = b[i].as_dvec3() - cb;
        let (pa, pb) = (pa.to_array(), pb.to_array());
        for r in 0..3 {
            for c in 0..3 {
                s[r][c] += wi * pa[r] * pb[c];
            }
        }
    }
    let [sxx, sxy, sxz] = s[0];
    let [syx, syy, syz] = s[1];
    let [szx, szy, szz] = s[2];
    let n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let v = largest_eigenvector_4(n);
    let q = DQuat::from_xyzw(v[1], v[2], v[3], v[0]).normalize();
    let t = cb - DMat3::from_quat(q) * ca;
    Some((q.as_quat(), t.as_vec3()))
}

/// Whether `points` (weights `w`) fix a rigid motion: their weighted
/// covariance has rank two or more, i.e. they are not all on one line (nor
/// one point), which would leave the turn about that line free (seam
/// duplicates make four vertices two points). With covariance eigenvalues
/// `l1 >= l2 >= l3`, `l1 l2 + l1 l3 + l2 l3 = ((tr C)^2 - |C|_F^2) / 2`
/// must reach `min_ratio * l1^2` (scale-free; about `l2 / l1`).
pub fn is_well_posed(points: &[Vec3], w: &[f32], min_ratio: f64) -> bool {
    let total: f64 = w.iter().map(|&x| x.max(0.0) as f64).sum();
    if !(total > 0.0) || points.len() != w.len() {
        return false;
    }
    let mean = points.iter().zip(w).fold(DVec3::ZERO, |a, (p, &wi)| {
        a + p.as_dvec3() * wi.max(0.0) as f64
    }) / total;
    let mut c = [[0.0f64; 3]; 3];
    for (p, &wi) in points.iter().zip(w) {
        let d = (p.as_dvec3() - mean).to_array();
        for r in 0..3 {
            for k in 0..3 {
                c[r][k] += wi.max(0.0) as f64 * d[r] * d[k];
            }
        }
    }
    let trace = c[0][0] + c[1][1] + c[2][2];
    let frobenius: f64 = c.iter().flatten().map(|x| x * x).sum();
    let pairs = 0.5 * (trace * trace - frobenius);
    // l1 <= trace, so this asks at least as much as the ratio says.
    trace > 0.0 && pairs >= min_ratio * trace * trace
}

/// Eigenvector of the largest eigenvalue of a symmetric 4x4 matrix, by
/// cyclic Jacobi rotations (deterministic, converges quadratically).
fn largest_eigenvector_4(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|p| ((p + 1)..4).map(move |q| (p, q)))
            .map(|(p, q)| a[p][q] * a[p][q])
            .sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..4 {
            for q in (p + 1)..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let akp = a[k][p];
                    let akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let apk = a[p][k];
                    let aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let vkp = row[p];
                    let vkq = row[q];
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let best = (0..4)
        .max_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))
        .unwrap_or(0);
    [v[0][best], v[1][best], v[2][best], v[3][best]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn recovers_a_known_rigid_motion() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for trial in 0..20 {
            let axis = Vec3::new(rng.random(), rng.random(), rng.random()) - 0.5;
            let q = Quat::from_axis_angle(axis.normalize(), rng.random_range(-3.0..3.0));
            let t = Vec3::new(rng.random(), rng.random(), rng.random()) * 4.0 - 2.0;
            let a: Vec<Vec3> = (0..10)
                .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) - 0.5)
                .collect();
            let b: Vec<Vec3> = a.iter().map(|&p| q * p + t).collect();
            let w: Vec<f32> = (0..10).map(|_| rng.random_range(0.1..1.0)).collect();
            let (qf, tf) = fit_rigid(&a, &b, &w).unwrap();
            for (pa, pb) in a.iter().zip(&b) {
                assert!((qf * *pa + tf - *pb).length() < 1e-4, "trial {trial}");
            }
        }
    }

    #[test]
    fn points_on_a_line_do_not_fix_a_rigid_motion() {
        let line: Vec<Vec3> = (0..6)
            .map(|i| Vec3::new(i as f32, 2.0 * i as f32, 0.5))
            .collect();
        let w = vec![1.0; 6];
        assert!(!is_well_posed(&line, &w, 1e-4));
        // Seam duplicates: four vertices at two places.
        let pair = [Vec3::ZERO, Vec3::ZERO, Vec3::X, Vec3::X];
        assert!(!is_well_posed(&pair, &[1.0; 4], 1e-4));
        // A flat triangle fixes it; so does a thin but real spread.
        assert!(is_well_posed(
            &[Vec3::ZERO, Vec3::X, Vec3::Y],
            &[1.0; 3],
            1e-4
        ));
        let mut thin = line.clone();
        thin.push(Vec3::new(2.0, 4.0, 1.0));
        assert!(is_well_posed(&thin, &[1.0; 7], 1e-4));
        assert!(!is_well_posed(&[], &[], 1e-4));
    }

    #[test]
    fn zero_weights_give_none() {
        assert!(fit_rigid(&[Vec3::ZERO], &[Vec3::X], &[0.0]).is_none());
    }
}
