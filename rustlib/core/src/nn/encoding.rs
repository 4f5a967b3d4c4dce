//! Sinusoidal positional encodings of time and position.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::real::Real;

/// NeRF's positional encoding (Mildenhall et al. 2020, Eq. 4), applied per
/// coordinate: `gamma(p) = (p, sin(2^0 w p), cos(2^0 w p), ...,
/// sin(2^(L-1) w p), cos(2^(L-1) w p))` with `w = base_frequency` (pi in
/// NeRF). One encoded row is laid out as `[p_0..p_d]` (if `include_input`),
/// then for each octave k: `[sin(2^k w p_0) .. sin(2^k w p_d)]`,
/// `[cos(2^k w p_0) .. cos(2^k w p_d)]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SinusoidalEncoding {
    /// Number of octaves L.
    pub num_frequencies: usize,
    /// Whether the raw coordinates lead the encoding.
    pub include_input: bool,
    /// Angular frequency of octave 0.
    pub base_frequency: f64,
}

impl SinusoidalEncoding {
    /// NeRF's form with `num_frequencies` octaves, the input included and
    /// base frequency pi.
    pub fn nerf(num_frequencies: usize) -> Self {
        Self {
            num_frequencies,
            include_input: true,
            base_frequency: std::f64::consts::PI,
        }
    }

    /// Width of an encoded row for `input_dim` coordinates.
    pub fn output_dim(&self, input_dim: usize) -> usize {
        input_dim * (usize::from(self.include_input) + 2 * self.num_frequencies)
    }

    fn check(&self, len: usize, input_dim: usize) -> Result<usize> {
        if input_dim == 0 {
            return Err(Error::input(
                "positional encoding: input_dim must be at least 1",
            ));
        }
        if len % input_dim != 0 {
            return Err(Error::input(format!(
                "positional encoding: {len} values do not split into rows of {input_dim} coordinates"
            )));
        }
        if !self.base_frequency.is_finite() || self.num_frequencies > 60 {
            return Err(Error::input(
                "positional encoding: base_frequency must be finite and num_frequencies at most 60",
            ));
        }
        Ok(len / input_dim)
    }

    /// Encodes `inputs` (rows of `input_dim` coordinates, row-major) into rows
    /// of [`SinusoidalEncoding::output_dim`] values.
    pub fn encode<T: Real>(&self, inputs: &[T], input_dim: usize) -> Result<Vec<T>> {
        let rows = self.check(inputs.len(), input_dim)?;
        if let Some(i) = inputs.iter().position(|v| !v.is_finite()) {
            return Err(Error::input(format!(
                "positional encoding: input value {i} is not finite"
            )));
        }
        let width = self.output_dim(input_dim);
        let mut out = vec![T::zero(); rows * width];
        for (row, o) in inputs
            .chunks_exact(input_dim)
            .zip(out.chunks_exact_mut(width))
        {
            let mut at = 0;
            if self.include_input {
                o[..input_dim].copy_from_slice(row);
                at = input_dim;
            }
            for k in 0..self.num_frequencies {
                let w = T::of(self.base_frequency * (1u64 << k) as f64);
                for (d, &p) in row.iter().enumerate() {
                    let (s, c) = (w * p).sin_cos();
                    o[at + d] = s;
                    o[at + input_dim + d] = c;
                }
                at += 2 * input_dim;
            }
        }
        Ok(out)
    }

    /// Backward of [`SinusoidalEncoding::encode`]: the gradient with respect
    /// to the inputs given the gradient `d_encoded` of the encoded rows.
    pub fn backward<T: Real>(
        &self,
        inputs: &[T],
        input_dim: usize,
        d_encoded: &[T],
    ) -> Result<Vec<T>> {
        let rows = self.check(inputs.len(), input_dim)?;
        let width = self.output_dim(input_dim);
        if d_encoded.len() != rows * width {
            return Err(Error::input(format!(
                "positional encoding backward: gradient has {} values, expected {rows} rows x {width}",
                d_encoded.len()
            )));
        }
        let mut d_in = vec![T::zero(); inputs.len()];
        for ((row, g), d) in inputs
            .chunks_exact(input_dim)
            .zip(d_encoded.chunks_exact(width))
            .zip(d_in.chunks_exact_mut(input_dim))
        {
            let mut at = 0;
            if self.include_input {
                d.copy_from_slice(&g[..input_dim]);
                at = input_dim;
            }
            for k in 0..self.num_frequencies {
                let w = T::of(self.base_frequency * (1u64 << k) as f64);
                for (dd, &p) in row.iter().enumerate() {
                    let (s, c) = (w * p).sin_cos();
                    d[dd] += w * (c * g[at + dd] - s * g[at + input_dim + dd]);
                }
                at += 2 * input_dim;
            }
        }
        Ok(d_in)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    #[test]
    fn layout_and_values() {
        let e = SinusoidalEncoding::nerf(2);
        assert_eq!(e.output_dim(3), 15);
        let out = e.encode(&[0.25f64], 1).unwrap();
        let pi = std::f64::consts::PI;
        let want = [
            0.25,
            (pi * 0.25).sin(),
            (pi * 0.25).cos(),
            (2.0 * pi * 0.25).sin(),
            (2.0 * pi * 0.25).cos(),
        ];
        for (a, b) in out.iter().zip(want) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(e.encode(&[0.0f64; 5], 2).is_err());
        assert!(e.encode(&[f64::NAN], 1).is_err());
    }

    #[test]
    fn backward_matches_central_differences() {
        let e = SinusoidalEncoding {
            num_frequencies: 4,
            include_input: true,
            base_frequency: 1.3,
        };
        let x = [0.3f64, -0.7, 0.11, 0.9, -0.2, 0.45];
        let weights: Vec<f64> = (0..e.output_dim(3) * 2)
            .map(|i| ((i * 7919) % 13) as f64 / 13.0 - 0.5)
            .collect();
        let loss = |x: &[f64]| {
            e.encode(x, 3)
                .unwrap()
                .iter()
                .zip(&weights)
                .map(|(a, b)| a * b)
                .sum::<f64>()
        };
        let analytic = e.backward(&x, 3, &weights).unwrap();
        let numeric = numeric_gradient(&mut |x| loss(x), &x, 1e-6);
        assert!(max_relative_error(&analytic, &numeric) < 1e-7);
    }
}
