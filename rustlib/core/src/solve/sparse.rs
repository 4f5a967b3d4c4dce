//! Sparse matrices: triplet (COO) assembly and compressed rows (CSR).

use crate::error::{Error, Result};

/// A matrix under assembly: `(row, col, value)` triplets; duplicates add up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CooMatrix {
    pub rows: usize,
    pub cols: usize,
    pub entries: Vec<(usize, usize, f64)>,
}

impl CooMatrix {
    /// An empty `rows x cols` matrix.
    pub fn new(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            entries: Vec::new(),
        }
    }

    /// Adds `value` at `(row, col)` (summed with earlier entries there).
    pub fn push(&mut self, row: usize, col: usize, value: f64) {
        self.entries.push((row, col, value));
    }

    /// Compressed rows, columns sorted within each row, duplicates summed in
    /// insertion order (deterministic). Errors on out-of-range or
    /// non-finite entries.
    pub fn to_csr(&self) -> Result<CsrMatrix> {
        for (k, &(r, c, v)) in self.entries.iter().enumerate() {
            if r >= self.rows || c >= self.cols {
                return Err(Error::input(format!(
                    "sparse matrix entry {k} at ({r}, {c}) lies outside {} x {}",
                    self.rows, self.cols
                )));
            }
            if !v.is_finite() {
                return Err(Error::input(format!(
                    "sparse matrix entry {k} at ({r}, {c}) is {v}"
                )));
            }
        }
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        // Stable: equal (row, col) keep insertion order, so sums are reproducible.
        order.sort_by_key(|&k| (self.entries[k].0, self.entries[k].1));
        let mut row_ptr = vec![0usize; self.rows + 1];
        let mut col_idx = Vec::with_capacity(order.len());
        let mut values: Vec<f64> = Vec::with_capacity(order.len());
        let mut last: Option<(usize, usize)> = None;
        for k in order {
            let (r, c, v) = self.entries[k];
            if last == Some((r, c)) {
                if let Some(x) = values.last_mut() {
                    *x += v;
                }
            } else {
                col_idx.push(c);
                values.push(v);
                row_ptr[r + 1] += 1;
                last = Some((r, c));
            }
        }
        for r in 0..self.rows {
            row_ptr[r + 1] += row_ptr[r];
        }
        Ok(CsrMatrix {
            rows: self.rows,
            cols: self.cols,
            row_ptr,
            col_idx,
            values,
        })
    }
}

/// Compressed sparse rows: row `r`'s entries are
/// `col_idx[row_ptr[r]..row_ptr[r + 1]]` (sorted) with `values` alongside.
#[derive(Debug, Clone, PartialEq)]
pub struct CsrMatrix {
    pub rows: usize,
    pub cols: usize,
    pub row_ptr: Vec<usize>,
    pub col_idx: Vec<usize>,
    pub values: Vec<f64>,
}

impl CsrMatrix {
    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// `y = A x`. Errors if `x` has the wrong length.
    pub fn mul_vec(&self, x: &[f64]) -> Result<Vec<f64>> {
        if x.len() != self.cols {
            return Err(Error::input(format!(
                "matrix-vector product: vector has {} entries, matrix {} columns",
                x.len(),
                self.cols
            )));
        }
        Ok((0..self.rows)
            .map(|r| {
                (self.row_ptr[r]..self.row_ptr[r + 1])
                    .map(|k| self.values[k] * x[self.col_idx[k]])
                    .sum()
            })
            .collect())
    }

    /// The entry at `(r, c)` (0 if not stored).
    pub fn get(&self, r: usize, c: usize) -> f64 {
        let cols = &self.col_idx[self.row_ptr[r]..self.row_ptr[r + 1]];
        match cols.binary_search(&c) {
            Ok(k) => self.values[self.row_ptr[r] + k],
            Err(_) => 0.0,
        }
    }

    /// Whether the matrix is square and equals its transpose within `tol`
    /// (relative to the largest entry).
    pub fn is_symmetric(&self, tol: f64) -> bool {
        if self.rows != self.cols {
            return false;
        }
        let scale = self
            .values
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()))
            .max(f64::MIN_POSITIVE);
        (0..self.rows).all(|r| {
            (self.row_ptr[r]..self.row_ptr[r + 1])
                .all(|k| (self.values[k] - self.get(self.col_idx[k], r)).abs() <= tol * scale)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assembly_sums_duplicates_and_multiplies() {
        let mut a = CooMatrix::new(2, 3);
        a.push(1, 2, 1.0);
        a.push(0, 0, 2.0);
        a.push(1, 2, 0.5);
        a.push(0, 1, -1.0);
        let m = a.to_csr().unwrap();
        assert_eq!(m.nnz(), 3);
        assert_eq!(m.get(1, 2), 1.5);
        assert_eq!(m.get(1, 0), 0.0);
        assert_eq!(m.mul_vec(&[1.0, 2.0, 3.0]).unwrap(), vec![0.0, 4.5]);
        assert!(m.mul_vec(&[1.0]).is_err());
        a.push(2, 0, 1.0);
        assert!(a.to_csr().is_err());
    }
}
