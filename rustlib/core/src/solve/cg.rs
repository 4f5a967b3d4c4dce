//! Jacobi-preconditioned conjugate gradients (Hestenes & Stiefel 1952): the
//! iterative twin of [`super::SparseCholesky`] for symmetric positive
//! definite systems.

use super::sparse::CsrMatrix;
use crate::error::{Error, Result};

/// Result of [`conjugate_gradient`].
#[derive(Debug, Clone, PartialEq)]
pub struct CgSolution {
    pub x: Vec<f64>,
    pub iterations: usize,
    /// Final `||b - A x|| / ||b||`.
    pub relative_residual: f64,
}

/// Solves `A x = b` from `x = 0` until `||b - A x|| <= tol ||b||` or
/// `max_iterations`; errors if it does not converge or `A` has a
/// non-positive diagonal (not positive definite).
pub fn conjugate_gradient(
    a: &CsrMatrix,
    b: &[f64],
    tol: f64,
    max_iterations: usize,
) -> Result<CgSolution> {
    let n = a.rows;
    if a.cols != n || b.len() != n {
        return Err(Error::input(format!(
            "CG: need a square matrix and a matching vector ({} x {}, {})",
            a.rows,
            a.cols,
            b.len()
        )));
    }
    let diag: Vec<f64> = (0..n).map(|i| a.get(i, i)).collect();
    if let Some(i) = diag.iter().position(|&d| !(d > 0.0)) {
        return Err(Error::input(format!(
            "CG: diagonal entry {i} is {}; the matrix is not positive definite",
            diag[i]
        )));
    }
    let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(p, q)| p * q).sum::<f64>();
    let b_norm = dot(b, b).sqrt();
    let mut x = vec![0.0; n];
    if b_norm == 0.0 {
        return Ok(CgSolution {
            x,
            iterations: 0,
            relative_residual: 0.0,
        });
    }
    let mut r = b.to_vec();
    let mut z: Vec<f64> = r.iter().zip(&diag).map(|(r, d)| r / d).collect();
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    for it in 1..=max_iterations {
        let ap = a.mul_vec(&p)?;
        let pap = dot(&p, &ap);
        if !(pap > 0.0) {
            return Err(Error::numerical(format!(
                "CG: p^T A p = {pap} at iteration {it}; the matrix is not positive definite"
            )));
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        let res = dot(&r, &r).sqrt() / b_norm;
        if res <= tol {
            return Ok(CgSolution {
                x,
                iterations: it,
                relative_residual: res,
            });
        }
        for i in 0..n {
            z[i] = r[i] / diag[i];
        }
        let rz_next = dot(&r, &z);
        let beta = rz_next / rz;
        rz = rz_next;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    Err(Error::numerical(format!(
        "CG: no convergence to {tol} in {max_iterations} iterations"
    )))
}
