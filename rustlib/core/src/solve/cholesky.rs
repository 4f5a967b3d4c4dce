//! Sparse Cholesky `P A P^T = L L^T` for symmetric positive definite systems,
//! with a reverse Cuthill-McKee ordering (George & Liu 1981) to limit fill.
//! The numeric factorisation is the up-looking algorithm (Davis, "Direct
//! Methods for Sparse Linear Systems", 2006, Sec. 4.7): row k of L solves a
//! sparse triangular system whose pattern is the elimination-tree reach of
//! A's column k. Factor once, then [`SparseCholesky::solve`] as often as
//! needed (the model sheet solves three right-hand sides per step).

use std::collections::VecDeque;

use super::sparse::CsrMatrix;
use crate::error::{Error, Result};

const NONE: usize = usize::MAX;

/// Reverse Cuthill-McKee ordering of a structurally symmetric matrix:
/// returns `perm` with `perm[new] = old`. Each connected component starts at
/// a pseudo-peripheral vertex (lowest degree, refined by two BFS sweeps);
/// neighbours are visited by increasing degree, ties by index.
pub fn reverse_cuthill_mckee(a: &CsrMatrix) -> Vec<usize> {
    let n = a.rows;
    let neighbours = |v: usize| {
        a.col_idx[a.row_ptr[v]..a.row_ptr[v + 1]]
            .iter()
            .copied()
            .filter(move |&u| u != v)
    };
    let degree: Vec<usize> = (0..n).map(|v| neighbours(v).count()).collect();
    let mut visited = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let mut level = vec![NONE; n];
    let bfs_last_level = |start: usize, level: &mut [usize]| -> usize {
        // Returns the lowest-degree vertex of the deepest BFS level.
        let mut queue = VecDeque::from([start]);
        let mut touched = vec![start];
        level[start] = 0;
        let mut best = start;
        while let Some(v) = queue.pop_front() {
            let lv = level[v];
            if lv > level[best] || (lv == level[best] && degree[v] < degree[best]) {
                best = v;
            }
            for u in neighbours(v) {
                if level[u] == NONE {
                    level[u] = lv + 1;
                    touched.push(u);
                    queue.push_back(u);
                }
            }
        }
        for v in touched {
            level[v] = NONE;
        }
        best
    };
    let mut by_degree: Vec<usize> = (0..n).collect();
    by_degree.sort_by_key(|&v| (degree[v], v));
    for &seed in &by_degree {
        if visited[seed] {
            continue;
        }
        let mut start = seed;
        for _ in 0..2 {
            start = bfs_last_level(start, &mut level);
        }
        visited[start] = true;
        let mut queue = VecDeque::from([start]);
        let mut nb = Vec::new();
        while let Some(v) = queue.pop_front() {
            order.push(v);
            nb.clear();
            nb.extend(neighbours(v).filter(|&u| !visited[u]));
            nb.sort_by_key(|&u| (degree[u], u));
            nb.dedup();
            for &u in &nb {
                visited[u] = true;
                queue.push_back(u);
            }
        }
    }
    order.reverse();
    order
}

/// A sparse Cholesky factorisation of a symmetric positive definite matrix.
#[derive(Debug, Clone)]
pub struct SparseCholesky {
    n: usize,
    /// `perm[new] = old`.
    perm: Vec<usize>,
    /// L by columns; each column's diagonal entry comes first.
    l_ptr: Vec<usize>,
    l_idx: Vec<usize>,
    l_val: Vec<f64>,
}

impl SparseCholesky {
    /// Factors `a` (square, symmetric, positive definite; both triangles
    /// stored) with the reverse Cuthill-McKee ordering.
    pub fn factor(a: &CsrMatrix) -> Result<Self> {
        let perm = reverse_cuthill_mckee(a);
        Self::factor_with_ordering(a, perm)
    }

    /// Factors `a` with a given ordering `perm` (`perm[new] = old`).
    pub fn factor_with_ordering(a: &CsrMatrix, perm: Vec<usize>) -> Result<Self> {
        let n = a.rows;
        if a.cols != n {
            return Err(Error::input(format!(
                "Cholesky: matrix is {} x {}, must be square",
                a.rows, a.cols
            )));
        }
        if let Some(k) = a.values.iter().position(|v| !v.is_finite()) {
            return Err(Error::input(format!(
                "Cholesky: matrix entry {k} is not finite"
            )));
        }
        if !a.is_symmetric(1e-10) {
            return Err(Error::input(
                "Cholesky: matrix is not symmetric; store both triangles of a symmetric matrix",
            ));
        }
        let mut pinv = vec![NONE; n];
        if perm.len() != n {
            return Err(Error::input(
                "Cholesky: ordering length differs from the matrix size",
            ));
        }
        for (new, &old) in perm.iter().enumerate() {
            if old >= n || pinv[old] != NONE {
                return Err(Error::input("Cholesky: ordering is not a permutation"));
            }
            pinv[old] = new;
        }
        // Upper triangle of C = P A P^T by columns: column j holds rows i <= j.
        let mut col_ptr = vec![0usize; n + 1];
        for r in 0..n {
            for k in a.row_ptr[r]..a.row_ptr[r + 1] {
                let (i, j) = (pinv[r], pinv[a.col_idx[k]]);
                if i <= j {
                    col_ptr[j + 1] += 1;
                }
            }
        }
        for j in 0..n {
            col_ptr[j + 1] += col_ptr[j];
        }
        let mut fill = col_ptr.clone();
        let mut c_idx = vec![0usize; col_ptr[n]];
        let mut c_val = vec![0.0f64; col_ptr[n]];
        for r in 0..n {
            for k in a.row_ptr[r]..a.row_ptr[r + 1] {
                let (i, j) = (pinv[r], pinv[a.col_idx[k]]);
                if i <= j {
                    c_idx[fill[j]] = i;
                    c_val[fill[j]] = a.values[k];
                    fill[j] += 1;
                }
            }
        }
        // Elimination tree (Davis Sec. 4.1, with path compression).
        let mut parent = vec![NONE; n];
        let mut ancestor = vec![NONE; n];
        for k in 0..n {
            for p in col_ptr[k]..col_ptr[k + 1] {
                let mut i = c_idx[p];
                while i != NONE && i < k {
                    let next = ancestor[i];
                    ancestor[i] = k;
                    if next == NONE {
                        parent[i] = k;
                    }
                    i = next;
                }
            }
        }
        let mut mark = vec![NONE; n];
        let mut stack = vec![0usize; n];
        // Row k's pattern: the etree reach of column k's entries, topological.
        let reach = |k: usize, mark: &mut [usize], stack: &mut [usize]| -> usize {
            let mut top = n;
            mark[k] = k;
            for p in col_ptr[k]..col_ptr[k + 1] {
                let mut i = c_idx[p];
                let mut len = 0;
                while mark[i] != k {
                    stack[len] = i;
                    len += 1;
                    mark[i] = k;
                    i = parent[i];
                }
                while len > 0 {
                    len -= 1;
                    top -= 1;
                    stack[top] = stack[len];
                }
            }
            top
        };
        // Column counts, then the numeric factorisation.
        let mut count = vec![1usize; n];
        for k in 0..n {
            let top = reach(k, &mut mark, &mut stack);
            for &i in &stack[top..n] {
                count[i] += 1;
            }
        }
        let mut l_ptr = vec![0usize; n + 1];
        for j in 0..n {
            l_ptr[j + 1] = l_ptr[j] + count[j];
        }
        let mut next = l_ptr.clone();
        let mut l_idx = vec![0usize; l_ptr[n]];
        let mut l_val = vec![0.0f64; l_ptr[n]];
        let mut x = vec![0.0f64; n];
        mark.iter_mut().for_each(|m| *m = NONE);
        for k in 0..n {
            let top = reach(k, &mut mark, &mut stack);
            for p in col_ptr[k]..col_ptr[k + 1] {
                x[c_idx[p]] += c_val[p];
            }
            let mut d = x[k];
            x[k] = 0.0;
            for t in top..n {
                let i = stack[t];
                let lki = x[i] / l_val[l_ptr[i]];
                x[i] = 0.0;
                for p in l_ptr[i] + 1..next[i] {
                    x[l_idx[p]] -= l_val[p] * lki;
                }
                d -= lki * lki;
                l_idx[next[i]] = k;
                l_val[next[i]] = lki;
                next[i] += 1;
            }
            if !(d > 0.0) || !d.is_finite() {
                return Err(Error::numerical(format!(
                    "Cholesky: pivot {k} (original row {}) is {d}; the matrix is not positive definite (is a vertex left unpinned?)",
                    perm[k]
                )));
            }
            l_idx[next[k]] = k;
            l_val[next[k]] = d.sqrt();
            next[k] += 1;
        }
        Ok(Self {
            n,
            perm,
            l_ptr,
            l_idx,
            l_val,
        })
    }

    /// Size of the system.
    pub fn size(&self) -> usize {
        self.n
    }

    /// Entries of L (fill measure).
    pub fn factor_nnz(&self) -> usize {
        self.l_val.len()
    }

    /// Solves `A x = b`.
    pub fn solve(&self, b: &[f64]) -> Result<Vec<f64>> {
        if b.len() != self.n {
            return Err(Error::input(format!(
                "Cholesky solve: right-hand side has {} entries, system {}",
                b.len(),
                self.n
            )));
        }
        if let Some(i) = b.iter().position(|v| !v.is_finite()) {
            return Err(Error::input(format!(
                "Cholesky solve: right-hand side entry {i} is not finite"
            )));
        }
        let mut y: Vec<f64> = self.perm.iter().map(|&old| b[old]).collect();
        for j in 0..self.n {
            let (s, e) = (self.l_ptr[j], self.l_ptr[j + 1]);
            y[j] /= self.l_val[s];
            let yj = y[j];
            for p in s + 1..e {
                y[self.l_idx[p]] -= self.l_val[p] * yj;
            }
        }
        for j in (0..self.n).rev() {
            let (s, e) = (self.l_ptr[j], self.l_ptr[j + 1]);
            let mut acc = y[j];
            for p in s + 1..e {
                acc -= self.l_val[p] * y[self.l_idx[p]];
            }
            y[j] = acc / self.l_val[s];
        }
        let mut x = vec![0.0; self.n];
        for (new, &old) in self.perm.iter().enumerate() {
            x[old] = y[new];
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::sparse::CooMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random sparse SPD matrix: a random sparse symmetric pattern made
    /// diagonally dominant.
    fn random_spd(n: usize, seed: u64) -> CsrMatrix {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut a = CooMatrix::new(n, n);
        let mut diag = vec![0.1; n];
        for i in 0..n {
            for j in i + 1..n {
                if rng.random_bool(3.0 / n as f64) {
                    let v: f64 = rng.random_range(-1.0..1.0);
                    a.push(i, j, v);
                    a.push(j, i, v);
                    diag[i] += v.abs();
                    diag[j] += v.abs();
                }
            }
        }
        for (i, d) in diag.into_iter().enumerate() {
            a.push(i, i, d);
        }
        a.to_csr().unwrap()
    }

    fn grid_laplacian(w: usize, h: usize, shuffle_seed: Option<u64>) -> CsrMatrix {
        let n = w * h;
        let mut id: Vec<usize> = (0..n).collect();
        if let Some(s) = shuffle_seed {
            let mut rng = ChaCha8Rng::seed_from_u64(s);
            for i in (1..n).rev() {
                id.swap(i, rng.random_range(0..=i));
            }
        }
        let mut a = CooMatrix::new(n, n);
        for y in 0..h {
            for x in 0..w {
                let v = id[y * w + x];
                a.push(v, v, 1e-3);
                for (dx, dy) in [(1, 0), (0, 1)] {
                    if x + dx < w && y + dy < h {
                        let u = id[(y + dy) * w + x + dx];
                        a.push(v, v, 1.0);
                        a.push(u, u, 1.0);
                        a.push(v, u, -1.0);
                        a.push(u, v, -1.0);
                    }
                }
            }
        }
        a.to_csr().unwrap()
    }

    #[test]
    fn solves_random_spd_systems() {
        for seed in 0..20 {
            let n = 5 + seed as usize * 3;
            let a = random_spd(n, seed);
            let f = SparseCholesky::factor(&a).unwrap();
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
            let x = f.solve(&b).unwrap();
            let r = a.mul_vec(&x).unwrap();
            let res = r
                .iter()
                .zip(&b)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            assert!(res < 1e-10, "seed {seed}: residual {res}");
            // Natural ordering gives the same solution.
            let g = SparseCholesky::factor_with_ordering(&a, (0..n).collect()).unwrap();
            let y = g.solve(&b).unwrap();
            assert!(x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-10));
        }
    }

    #[test]
    fn ordering_reduces_fill_on_a_shuffled_grid() {
        let a = grid_laplacian(30, 30, Some(4));
        let natural = SparseCholesky::factor_with_ordering(&a, (0..900).collect()).unwrap();
        let rcm = SparseCholesky::factor(&a).unwrap();
        let mut p = reverse_cuthill_mckee(&a);
        p.sort();
        assert_eq!(p, (0..900).collect::<Vec<_>>());
        assert!(
            rcm.factor_nnz() * 2 < natural.factor_nnz(),
            "{} vs {}",
            rcm.factor_nnz(),
            natural.factor_nnz()
        );
    }

    #[test]
    fn rejects_indefinite_unsymmetric_and_bad_sizes() {
        let mut a = CooMatrix::new(2, 2);
        a.push(0, 0, 1.0);
        a.push(1, 1, -1.0);
        assert!(matches!(
            SparseCholesky::factor(&a.to_csr().unwrap()),
            Err(Error::Numerical(_))
        ));
        let mut b = CooMatrix::new(2, 2);
        b.push(0, 0, 2.0);
        b.push(1, 1, 2.0);
        b.push(0, 1, 1.0);
        assert!(matches!(
            SparseCholesky::factor(&b.to_csr().unwrap()),
            Err(Error::Input(_))
        ));
        assert!(SparseCholesky::factor(&CooMatrix::new(2, 3).to_csr().unwrap()).is_err());
        b.push(1, 0, 1.0);
        let f = SparseCholesky::factor(&b.to_csr().unwrap()).unwrap();
        assert!(f.solve(&[1.0]).is_err());
        assert!(f.solve(&[1.0, f64::NAN]).is_err());
    }
}
