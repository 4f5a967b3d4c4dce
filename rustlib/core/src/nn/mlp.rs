//! Dense multi-layer perceptrons with skip connections and a hand-written
//! backward pass, batched over rows with rayon.
//!
//! Determinism: rows are split into fixed chunks of [`ROWS_PER_CHUNK`]; each
//! chunk accumulates its parameter gradient in `f64`, and chunk gradients are
//! added in chunk order, in waves of [`CHUNKS_PER_WAVE`] chunks (which bounds
//! memory to that many gradient buffers). Nothing depends on the thread count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::real::Real;

/// Rows per chunk of batched work.
pub const ROWS_PER_CHUNK: usize = 32;
/// Chunks whose gradients are held at once before being reduced in order.
pub const CHUNKS_PER_WAVE: usize = 16;

/// Element-wise non-linearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `a = z` (linear heads).
    Identity,
    /// `a = max(z, 0)`; the derivative at 0 is taken as 0.
    Relu,
    /// `a = z * sigmoid(z)` (SiLU / swish), smooth.
    Silu,
}

impl Activation {
    /// `a(z)`.
    pub fn apply<T: Real>(self, z: T) -> T {
        match self {
            Activation::Identity => z,
            Activation::Relu => z.max(T::zero()),
            Activation::Silu => z / (T::one() + (-z).exp()),
        }
    }

    /// `da/dz` at `z`.
    pub fn derivative<T: Real>(self, z: T) -> T {
        match self {
            Activation::Identity => T::one(),
            Activation::Relu => {
                if z > T::zero() {
                    T::one()
                } else {
                    T::zero()
                }
            }
            Activation::Silu => {
                let s = T::one() / (T::one() + (-z).exp());
                s * (T::one() + z * (T::one() - s))
            }
        }
    }
}

/// Weight initialisation; biases start at zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Init {
    /// Glorot & Bengio 2010: `U(-a, a)`, `a = sqrt(6 / (fan_in + fan_out))`.
    Xavier,
    /// He et al. 2015 (uniform form): `U(-a, a)`, `a = sqrt(6 / fan_in)`,
    /// which keeps the activations' variance through ReLU layers.
    Kaiming,
}

/// Shape of an MLP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpSpec {
    /// Width of an input row.
    pub input_dim: usize,
    /// Widths of the hidden layers, in order.
    pub hidden: Vec<usize>,
    /// Width of an output row.
    pub output_dim: usize,
    /// Non-linearity after every hidden layer.
    pub activation: Activation,
    /// Non-linearity after the output layer (usually `Identity`).
    pub output_activation: Activation,
    /// Layers (1 ..= hidden.len(), the output layer being `hidden.len()`)
    /// whose input is the previous layer's output concatenated with the
    /// network input, as NeRF's skip (layer 4 of 8 sees the input again).
    pub skips: Vec<usize>,
    /// Initialisation of hidden layers; the output layer uses Xavier.
    pub init: Init,
    /// Factor on the output layer's initial weights: small values make a
    /// correction network start near zero output (SFG, MorphGS offsets).
    pub output_init_scale: f64,
}

/// Where one linear layer's weights (`fan_out x fan_in`, rows first) and
/// bias live in the flat parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerShape {
    pub fan_in: usize,
    pub fan_out: usize,
    /// Offset of `W[0][0]`.
    pub weight_offset: usize,
    /// Offset of `b[0]`.
    pub bias_offset: usize,
    /// Whether the network input is appended to this layer's input.
    pub skip: bool,
}

/// An MLP: its shape and one flat parameter vector (layer by layer, weights
/// then bias), so that an optimiser steps it as one slice.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp<T> {
    pub spec: MlpSpec,
    pub layers: Vec<LayerShape>,
    pub params: Vec<T>,
}

/// What [`Mlp::backward`] needs from a forward pass: the inputs and every
/// layer's pre-activations, per chunk of rows.
#[derive(Debug, Clone)]
pub struct MlpTape<T> {
    rows: usize,
    inputs: Vec<T>,
    /// `pre[c][l]`: pre-activations of layer `l` for the rows of chunk `c`.
    pre: Vec<Vec<Vec<T>>>,
}

/// Gradients from [`Mlp::backward`].
#[derive(Debug, Clone, PartialEq)]
pub struct MlpGrads<T> {
    /// d loss / d params, laid out like [`Mlp::params`], summed over rows.
    pub params: Vec<T>,
    /// d loss / d inputs, one row per input row.
    pub inputs: Vec<T>,
}

/// `y = W x + b` for one row: `w` is `fan_out x fan_in`, rows first.
pub fn linear_forward<T: Real>(w: &[T], b: &[T], x: &[T], y: &mut [T]) {
    let fan_in = x.len();
    for (j, yj) in y.iter_mut().enumerate() {
        let row = &w[j * fan_in..(j + 1) * fan_in];
        let mut acc = b[j];
        for (wi, xi) in row.iter().zip(x) {
            acc += *wi * *xi;
        }
        *yj = acc;
    }
}

/// Backward of [`linear_forward`] for one row: adds `dy x^T` to `dw`, `dy`
/// to `db`, and writes `W^T dy` into `dx`.
pub fn linear_backward<T: Real>(
    w: &[T],
    x: &[T],
    dy: &[T],
    dw: &mut [f64],
    db: &mut [f64],
    dx: &mut [T],
) {
    let fan_in = x.len();
    dx.iter_mut().for_each(|v| *v = T::zero());
    for (j, &g) in dy.iter().enumerate() {
        if g == T::zero() {
            continue;
        }
        db[j] += g.to64();
        let row = &w[j * fan_in..(j + 1) * fan_in];
        let drow = &mut dw[j * fan_in..(j + 1) * fan_in];
        for i in 0..fan_in {
            drow[i] += (g * x[i]).to64();
            dx[i] += row[i] * g;
        }
    }
}

impl<T: Real> Mlp<T> {
    /// Validates `spec` and initialises the weights from a ChaCha8 generator
    /// seeded with `seed` (same seed, same network, on any machine).
    pub fn new(spec: MlpSpec, seed: u64) -> Result<Self> {
        if spec.input_dim == 0 || spec.output_dim == 0 || spec.hidden.contains(&0) {
            return Err(Error::input(format!(
                "MLP: every width must be at least 1 (input {}, hidden {:?}, output {})",
                spec.input_dim, spec.hidden, spec.output_dim
            )));
        }
        if let Some(&s) = spec
            .skips
            .iter()
            .find(|&&s| s == 0 || s > spec.hidden.len())
        {
            return Err(Error::input(format!(
                "MLP: skip at layer {s} is invalid; skips go to layers 1..={} (layer 0 already sees the input)",
                spec.hidden.len()
            )));
        }
        if !(spec.output_init_scale.is_finite()) {
            return Err(Error::input("MLP: output_init_scale must be finite"));
        }
        let mut layers = Vec::with_capacity(spec.hidden.len() + 1);
        let mut offset = 0;
        let mut prev = spec.input_dim;
        for l in 0..=spec.hidden.len() {
            let skip = spec.skips.contains(&l);
            let fan_in = prev + if skip { spec.input_dim } else { 0 };
            let fan_out = if l < spec.hidden.len() {
                spec.hidden[l]
            } else {
                spec.output_dim
            };
            layers.push(LayerShape {
                fan_in,
                fan_out,
                weight_offset: offset,
                bias_offset: offset + fan_in * fan_out,
                skip,
            });
            offset += fan_in * fan_out + fan_out;
            prev = fan_out;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = vec![T::zero(); offset];
        let last = layers.len() - 1;
        for (l, s) in layers.iter().enumerate() {
            let (bound, scale) = if l == last {
                (
                    (6.0 / (s.fan_in + s.fan_out) as f64).sqrt(),
                    spec.output_init_scale,
                )
            } else {
                match spec.init {
                    Init::Xavier => ((6.0 / (s.fan_in + s.fan_out) as f64).sqrt(), 1.0),
                    Init::Kaiming => ((6.0 / s.fan_in as f64).sqrt(), 1.0),
                }
            };
            for w in &mut params[s.weight_offset..s.bias_offset] {
                *w = T::of(scale * rng.random_range(-bound..bound));
            }
        }
        Ok(Self {
            spec,
            layers,
            params,
        })
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.params.len()
    }

    fn activation_of(&self, layer: usize) -> Activation {
        if layer + 1 == self.layers.len() {
            self.spec.output_activation
        } else {
            self.spec.activation
        }
    }

    fn check_inputs(&self, inputs: &[T]) -> Result<usize> {
        let d = self.spec.input_dim;
        if inputs.is_empty() || inputs.len() % d != 0 {
            return Err(Error::input(format!(
                "MLP: {} input values do not form a non-empty batch of rows of {d}",
                inputs.len()
            )));
        }
        if let Some(i) = inputs.iter().position(|v| !v.is_finite()) {
            return Err(Error::input(format!(
                "MLP: input value {i} (row {}) is not finite",
                i / d
            )));
        }
        Ok(inputs.len() / d)
    }

    /// Forward pass of one chunk: returns the outputs and the pre-activations.
    fn forward_chunk(&self, x_rows: &[T]) -> (Vec<T>, Vec<Vec<T>>) {
        let d = self.spec.input_dim;
        let n = x_rows.len() / d;
        let mut pre: Vec<Vec<T>> = self
            .layers
            .iter()
            .map(|s| vec![T::zero(); n * s.fan_out])
            .collect();
        let max_w = self
            .layers
            .iter()
            .map(|s| s.fan_in.max(s.fan_out))
            .max()
            .unwrap_or(0);
        let mut input = vec![T::zero(); max_w];
        let mut out = vec![T::zero(); n * self.spec.output_dim];
        for r in 0..n {
            let x = &x_rows[r * d..(r + 1) * d];
            let mut width = d;
            input[..d].copy_from_slice(x);
            for (l, s) in self.layers.iter().enumerate() {
                if s.skip {
                    input[width..width + d].copy_from_slice(x);
                    width += d;
                }
                let w = &self.params[s.weight_offset..s.bias_offset];
                let b = &self.params[s.bias_offset..s.bias_offset + s.fan_out];
                let z = &mut pre[l][r * s.fan_out..(r + 1) * s.fan_out];
                linear_forward(w, b, &input[..width], z);
                let act = self.activation_of(l);
                for (i, &zi) in z.iter().enumerate() {
                    input[i] = act.apply(zi);
                }
                width = s.fan_out;
            }
            out[r * self.spec.output_dim..(r + 1) * self.spec.output_dim]
                .copy_from_slice(&input[..width]);
        }
        (out, pre)
    }

    /// Forward pass over a batch (`inputs` row-major, rows of `input_dim`).
    /// Returns the outputs (rows of `output_dim`) and the tape for
    /// [`Mlp::backward`].
    pub fn forward(&self, inputs: &[T]) -> Result<(Vec<T>, MlpTape<T>)> {
        let rows = self.check_inputs(inputs)?;
        let d = self.spec.input_dim;
        let results: Vec<(Vec<T>, Vec<Vec<T>>)> = inputs
            .par_chunks(ROWS_PER_CHUNK * d)
            .map(|c| self.forward_chunk(c))
            .collect();
        let mut out = Vec::with_capacity(rows * self.spec.output_dim);
        let mut pre = Vec::with_capacity(results.len());
        for (o, p) in results {
            out.extend_from_slice(&o);
            pre.push(p);
        }
        Ok((
            out,
            MlpTape {
                rows,
                inputs: inputs.to_vec(),
                pre,
            },
        ))
    }

    /// Backward of one chunk: parameter gradient (f64) and input gradient.
    fn backward_chunk(&self, x_rows: &[T], pre: &[Vec<T>], d_out: &[T]) -> (Vec<f64>, Vec<T>) {
        let d = self.spec.input_dim;
        let n = x_rows.len() / d;
        let mut grad = vec![0.0f64; self.params.len()];
        let mut d_x = vec![T::zero(); x_rows.len()];
        let max_w = self
            .layers
            .iter()
            .map(|s| s.fan_in.max(s.fan_out))
            .max()
            .unwrap_or(0);
        let mut input = vec![T::zero(); max_w];
        let mut dz = vec![T::zero(); max_w];
        let mut d_in = vec![T::zero(); max_w];
        let last = self.layers.len() - 1;
        for r in 0..n {
            let x = &x_rows[r * d..(r + 1) * d];
            let dx = &mut d_x[r * d..(r + 1) * d];
            let od = self.spec.output_dim;
            d_in[..od].copy_from_slice(&d_out[r * od..(r + 1) * od]);
            for l in (0..=last).rev() {
                let s = self.layers[l];
                let z = &pre[l][r * s.fan_out..(r + 1) * s.fan_out];
                let act = self.activation_of(l);
                for i in 0..s.fan_out {
                    dz[i] = d_in[i] * act.derivative(z[i]);
                }
                // Rebuild this layer's input from the stored pre-activations.
                let prev_width = if l == 0 {
                    input[..d].copy_from_slice(x);
                    d
                } else {
                    let ps = self.layers[l - 1];
                    let pz = &pre[l - 1][r * ps.fan_out..(r + 1) * ps.fan_out];
                    let pact = self.activation_of(l - 1);
                    for (i, &zi) in pz.iter().enumerate() {
                        input[i] = pact.apply(zi);
                    }
                    ps.fan_out
                };
                if s.skip {
                    input[prev_width..prev_width + d].copy_from_slice(x);
                }
                let w = &self.params[s.weight_offset..s.bias_offset];
                let (gw, gb) = grad[s.weight_offset..s.bias_offset + s.fan_out]
                    .split_at_mut(s.bias_offset - s.weight_offset);
                linear_backward(
                    w,
                    &input[..s.fan_in],
                    &dz[..s.fan_out],
                    gw,
                    gb,
                    &mut d_in[..s.fan_in],
                );
                if s.skip {
                    for i in 0..d {
                        dx[i] += d_in[prev_width + i];
                    }
                }
                if l == 0 {
                    for i in 0..d {
                        dx[i] += d_in[i];
                    }
                }
            }
        }
        (grad, d_x)
    }

    /// Backward pass: given d loss / d outputs (rows of `output_dim`) for the
    /// batch of `tape`, returns d loss / d params summed over rows and
    /// d loss / d inputs. Deterministic on any thread count (module doc).
    pub fn backward(&self, tape: &MlpTape<T>, d_outputs: &[T]) -> Result<MlpGrads<T>> {
        let od = self.spec.output_dim;
        let d = self.spec.input_dim;
        if d_outputs.len() != tape.rows * od {
            return Err(Error::input(format!(
                "MLP backward: {} output gradients for {} rows of {od}",
                d_outputs.len(),
                tape.rows
            )));
        }
        if tape.inputs.len() != tape.rows * d
            || tape.pre.first().map(|p| p.len()) != Some(self.layers.len())
        {
            return Err(Error::input(
                "MLP backward: the tape was recorded by a network of another shape",
            ));
        }
        let chunk_in = ROWS_PER_CHUNK * d;
        let chunk_out = ROWS_PER_CHUNK * od;
        let chunk_count = tape.pre.len();
        let mut total = vec![0.0f64; self.params.len()];
        let mut d_inputs = Vec::with_capacity(tape.inputs.len());
        for wave in (0..chunk_count).step_by(CHUNKS_PER_WAVE) {
            let end = (wave + CHUNKS_PER_WAVE).min(chunk_count);
            let parts: Vec<(Vec<f64>, Vec<T>)> = (wave..end)
                .into_par_iter()
                .map(|c| {
                    let x = &tape.inputs[c * chunk_in..((c + 1) * chunk_in).min(tape.inputs.len())];
                    let g = &d_outputs[c * chunk_out..((c + 1) * chunk_out).min(d_outputs.len())];
                    self.backward_chunk(x, &tape.pre[c], g)
                })
                .collect();
            for (g, dx) in parts {
                for (t, v) in total.iter_mut().zip(&g) {
                    *t += v;
                }
                d_inputs.extend_from_slice(&dx);
            }
        }
        Ok(MlpGrads {
            params: total.into_iter().map(T::of).collect(),
            inputs: d_inputs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::{Adam, ParamGroupConfig, Schedule};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    fn spec(act: Activation, skips: Vec<usize>) -> MlpSpec {
        MlpSpec {
            input_dim: 3,
            hidden: vec![5, 4, 6],
            output_dim: 2,
            activation: act,
            output_activation: Activation::Identity,
            skips,
            init: Init::Kaiming,
            output_init_scale: 1.0,
        }
    }

    fn inputs(rows: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..rows * 3).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    #[test]
    fn activations_derivatives_match_central_differences() {
        for act in [Activation::Identity, Activation::Relu, Activation::Silu] {
            for z in [-2.3f64, -0.4, 0.3, 1.7] {
                let h = 1e-6;
                let num = (act.apply(z + h) - act.apply(z - h)) / (2.0 * h);
                assert!((act.derivative(z) - num).abs() < 1e-8, "{act:?} at {z}");
            }
        }
    }

    #[test]
    fn linear_layer_gradients_match_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (fi, fo) = (4, 3);
        let w: Vec<f64> = (0..fi * fo).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f64> = (0..fo).map(|_| rng.random_range(-1.0..1.0)).collect();
        let x: Vec<f64> = (0..fi).map(|_| rng.random_range(-1.0..1.0)).collect();
        let c: Vec<f64> = (0..fo).map(|_| rng.random_range(-1.0..1.0)).collect();
        let loss = |w: &[f64], b: &[f64], x: &[f64]| {
            let mut y = vec![0.0; fo];
            linear_forward(w, b, x, &mut y);
            y.iter().zip(&c).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut dw = vec![0.0; fi * fo];
        let mut db = vec![0.0; fo];
        let mut dx = vec![0.0; fi];
        linear_backward(&w, &x, &c, &mut dw, &mut db, &mut dx);
        let nw = numeric_gradient(&mut |w| loss(w, &b, &x), &w, 1e-6);
        let nb = numeric_gradient(&mut |b| loss(&w, b, &x), &b, 1e-6);
        let nx = numeric_gradient(&mut |x| loss(&w, &b, x), &x, 1e-6);
        assert!(max_relative_error(&dw, &nw) < 1e-8);
        assert!(max_relative_error(&db, &nb) < 1e-8);
        assert!(max_relative_error(&dx, &nx) < 1e-8);
    }

    fn check_full_mlp(act: Activation, skips: Vec<usize>) {
        let mut mlp = Mlp::<f64>::new(spec(act, skips), 11).unwrap();
        // Non-zero biases so every term of the backward is exercised (never
        // exactly 0: a dead ReLU layer would then put the next one on its kink).
        for s in mlp.layers.clone() {
            for (k, b) in mlp.params[s.bias_offset..s.bias_offset + s.fan_out]
                .iter_mut()
                .enumerate()
            {
                *b = 0.1 * k as f64 - 0.15;
            }
        }
        let x = inputs(7, 5);
        let c: Vec<f64> = (0..14)
            .map(|i| ((i * 31 % 17) as f64) / 17.0 - 0.5)
            .collect();
        let loss = |m: &Mlp<f64>, x: &[f64]| {
            m.forward(x)
                .unwrap()
                .0
                .iter()
                .zip(&c)
                .map(|(a, b)| a * b)
                .sum::<f64>()
        };
        let (_, tape) = mlp.forward(&x).unwrap();
        let g = mlp.backward(&tape, &c).unwrap();
        let p0 = mlp.params.clone();
        let np = numeric_gradient(
            &mut |p| {
                let mut m = mlp.clone();
                m.params.copy_from_slice(p);
                loss(&m, &x)
            },
            &p0,
            1e-6,
        );
        let nx = numeric_gradient(&mut |x| loss(&mlp, x), &x, 1e-6);
        let bad: Vec<_> = g
            .params
            .iter()
            .zip(&np)
            .enumerate()
            .filter(|(_, (a, b))| (*a - *b).abs() > 1e-6)
            .collect();
        assert!(
            max_relative_error(&g.params, &np) < 1e-6,
            "{act:?} params {bad:?}"
        );
        assert!(max_relative_error(&g.inputs, &nx) < 1e-6, "{act:?} inputs");
    }

    #[test]
    fn full_mlp_gradients_match_central_differences() {
        check_full_mlp(Activation::Silu, vec![2]);
        check_full_mlp(Activation::Silu, vec![1, 3]);
        // ReLU is piecewise linear; random inputs sit away from its kink.
        check_full_mlp(Activation::Relu, vec![2]);
    }

    #[test]
    fn batched_results_do_not_depend_on_threads_and_match_single_rows() {
        let mut s = spec(Activation::Silu, vec![2]);
        s.hidden = vec![16, 16, 16];
        let mlp = Mlp::<f32>::new(s, 2).unwrap();
        let rows = ROWS_PER_CHUNK * CHUNKS_PER_WAVE * 2 + 13;
        let x: Vec<f32> = inputs(rows, 9).into_iter().map(|v| v as f32).collect();
        let d: Vec<f32> = (0..rows * 2)
            .map(|i| ((i % 7) as f32 - 3.0) * 0.1)
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let (y, tape) = mlp.forward(&x).unwrap();
                (y, mlp.backward(&tape, &d).unwrap())
            })
        };
        let (y1, g1) = run(1);
        let (y2, g2) = run(2);
        assert_eq!(y1, y2);
        assert!(g1
            .params
            .iter()
            .zip(&g2.params)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(g1.inputs, g2.inputs);
        // Row 100 alone gives the same output and input gradient.
        let (y, tape) = mlp.forward(&x[300..303]).unwrap();
        assert_eq!(&y[..], &y1[200..202]);
        let g = mlp.backward(&tape, &d[200..202]).unwrap();
        assert_eq!(&g.inputs[..], &g1.inputs[300..303]);
    }

    #[test]
    fn fits_a_one_dimensional_function() {
        let spec = MlpSpec {
            input_dim: 1,
            hidden: vec![32, 32],
            output_dim: 1,
            activation: Activation::Silu,
            output_activation: Activation::Identity,
            skips: vec![],
            init: Init::Xavier,
            output_init_scale: 1.0,
        };
        let mut mlp = Mlp::<f32>::new(spec, 1).unwrap();
        let xs: Vec<f32> = (0..64).map(|i| -1.0 + 2.0 * i as f32 / 63.0).collect();
        let ys: Vec<f32> = xs.iter().map(|x| (3.0 * x).sin()).collect();
        let mut adam = Adam::new(vec![ParamGroupConfig::new("mlp", 1e-2).with_schedule(
            Schedule::Linear {
                final_lr: 1e-3,
                steps: 2000,
            },
        )])
        .unwrap();
        let mut mse = f32::INFINITY;
        for _ in 0..2000 {
            let (pred, tape) = mlp.forward(&xs).unwrap();
            mse = pred
                .iter()
                .zip(&ys)
                .map(|(p, y)| (p - y) * (p - y))
                .sum::<f32>()
                / 64.0;
            let d: Vec<f32> = pred
                .iter()
                .zip(&ys)
                .map(|(p, y)| 2.0 * (p - y) / 64.0)
                .collect();
            let g = mlp.backward(&tape, &d).unwrap();
            adam.step(0, &mut mlp.params, &g.params).unwrap();
        }
        assert!(mse < 1e-3, "mse {mse}");
    }

    #[test]
    fn rejects_bad_shapes_and_inputs() {
        assert!(Mlp::<f32>::new(spec(Activation::Relu, vec![0]), 0).is_err());
        assert!(Mlp::<f32>::new(spec(Activation::Relu, vec![4]), 0).is_err());
        let mut s = spec(Activation::Relu, vec![]);
        s.hidden = vec![3, 0];
        assert!(Mlp::<f32>::new(s, 0).is_err());
        let mlp = Mlp::<f32>::new(spec(Activation::Relu, vec![3]), 0).unwrap();
        assert!(mlp.forward(&[0.0; 4]).is_err());
        assert!(mlp.forward(&[0.0, f32::NAN, 0.0]).is_err());
        let (_, tape) = mlp.forward(&[0.0; 6]).unwrap();
        assert!(mlp.backward(&tape, &[0.0; 3]).is_err());
        // Same seed, same network; another seed, another one.
        let a = Mlp::<f32>::new(spec(Activation::Relu, vec![3]), 7).unwrap();
        let b = Mlp::<f32>::new(spec(Activation::Relu, vec![3]), 7).unwrap();
        let c = Mlp::<f32>::new(spec(Activation::Relu, vec![3]), 8).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.params, c.params);
        assert_eq!(
            a.param_count(),
            (3 * 5 + 5) + (5 * 4 + 4) + (4 * 6 + 6) + ((6 + 3) * 2 + 2)
        );
    }
}
