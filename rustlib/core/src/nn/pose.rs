//! MorphGS's pose network (paper 004, appendix A.2, after Uzolas et al.):
//! a scalar time -> sinusoidal embedding -> small time encoder -> 30-D latent
//! -> 8-layer, 256-unit MLP with a skip -> two linear heads, the global 3D
//! translation and per-joint axis-angle rotations.
//!
//! The paper leaves the embedding's octaves and the encoder's size open; we
//! take 6 octaves of NeRF's encoding (time in [0, 1]) and one 64-unit hidden
//! layer, ReLU throughout as in NeRF-style motion fields, the skip at trunk
//! layer 4 (NeRF's place for it, re-injecting the latent). The two heads are
//! one linear output layer split into `[translation (3) | axis-angle (3 J)]`,
//! which is the same map as two linear heads on the last hidden layer; its
//! initial weights are scaled by 0.01 so training starts near the rest pose.

use serde::{Deserialize, Serialize};

use super::encoding::SinusoidalEncoding;
use super::mlp::{Activation, Init, Mlp, MlpSpec, MlpTape};
use crate::error::{Error, Result};
use crate::real::Real;

/// Sizes of the pose network; [`PoseNetSpec::morphgs`] gives the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseNetSpec {
    /// Octaves of the time embedding.
    pub time_frequencies: usize,
    /// Hidden width of the time encoder.
    pub encoder_hidden: usize,
    /// Width of the latent code (30 in appendix A.2).
    pub latent_dim: usize,
    /// Trunk depth (8) and width (256).
    pub depth: usize,
    pub width: usize,
    /// Trunk layer that sees the latent again (1..=depth).
    pub skip_at: usize,
    /// Number of joints J (the rotation head has 3 J outputs).
    pub joint_count: usize,
}

impl PoseNetSpec {
    /// Appendix A.2's network for `joint_count` joints.
    pub fn morphgs(joint_count: usize) -> Self {
        Self {
            time_frequencies: 6,
            encoder_hidden: 64,
            latent_dim: 30,
            depth: 8,
            width: 256,
            skip_at: 4,
            joint_count,
        }
    }
}

/// The pose network: an embedding, the encoder MLP and the trunk MLP.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseNet<T> {
    pub spec: PoseNetSpec,
    pub embedding: SinusoidalEncoding,
    pub encoder: Mlp<T>,
    pub trunk: Mlp<T>,
}

/// What [`PoseNet::backward`] needs.
#[derive(Debug, Clone)]
pub struct PoseNetTape<T> {
    frames: usize,
    encoder: MlpTape<T>,
    trunk: MlpTape<T>,
}

/// Parameter gradients of both MLPs, laid out like their `params`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseNetGrads<T> {
    pub encoder: Vec<T>,
    pub trunk: Vec<T>,
}

/// Output of [`PoseNet::forward`] for F times.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseNetOutput<T> {
    /// Root translation per frame, `F x 3`, rows first.
    pub translation: Vec<T>,
    /// Axis-angle per frame and joint, `F x J x 3`, rows first.
    pub axis_angle: Vec<T>,
}

impl<T: Real> PoseNet<T> {
    /// Builds the network; `seed` drives both MLPs' initialisation.
    pub fn new(spec: PoseNetSpec, seed: u64) -> Result<Self> {
        if spec.joint_count == 0
            || spec.depth == 0
            || spec.skip_at == 0
            || spec.skip_at > spec.depth
        {
            return Err(Error::input(format!(
                "pose network: need at least one joint and one trunk layer, and skip_at in 1..={} (got joints {}, depth {}, skip_at {})",
                spec.depth, spec.joint_count, spec.depth, spec.skip_at
            )));
        }
        let embedding = SinusoidalEncoding::nerf(spec.time_frequencies);
        let encoder = Mlp::new(
            MlpSpec {
                input_dim: embedding.output_dim(1),
                hidden: vec![spec.encoder_hidden],
                output_dim: spec.latent_dim,
                activation: Activation::Relu,
                output_activation: Activation::Identity,
                skips: vec![],
                init: Init::Kaiming,
                output_init_scale: 1.0,
            },
            seed,
        )?;
        let trunk = Mlp::new(
            MlpSpec {
                input_dim: spec.latent_dim,
                hidden: vec![spec.width; spec.depth],
                output_dim: 3 + 3 * spec.joint_count,
                activation: Activation::Relu,
                output_activation: Activation::Identity,
                skips: vec![spec.skip_at],
                init: Init::Kaiming,
                output_init_scale: 0.01,
            },
            seed.wrapping_add(0x9e37_79b9_7f4a_7c15),
        )?;
        Ok(Self {
            spec,
            embedding,
            encoder,
            trunk,
        })
    }

    /// Poses at `times` (one per frame, any finite values; [0, 1] intended).
    pub fn forward(&self, times: &[T]) -> Result<(PoseNetOutput<T>, PoseNetTape<T>)> {
        let emb = self.embedding.encode(times, 1)?;
        if times.is_empty() {
            return Err(Error::input("pose network: no times given"));
        }
        let (latent, encoder) = self.encoder.forward(&emb)?;
        let (out, trunk) = self.trunk.forward(&latent)?;
        let width = 3 + 3 * self.spec.joint_count;
        let mut translation = Vec::with_capacity(times.len() * 3);
        let mut axis_angle = Vec::with_capacity(times.len() * (width - 3));
        for row in out.chunks_exact(width) {
            translation.extend_from_slice(&row[..3]);
            axis_angle.extend_from_slice(&row[3..]);
        }
        Ok((
            PoseNetOutput {
                translation,
                axis_angle,
            },
            PoseNetTape {
                frames: times.len(),
                encoder,
                trunk,
            },
        ))
    }

    /// Backward from d loss / d translation (`F x 3`) and d loss / d
    /// axis-angle (`F x J x 3`) to both MLPs' parameters.
    pub fn backward(
        &self,
        tape: &PoseNetTape<T>,
        d_translation: &[T],
        d_axis_angle: &[T],
    ) -> Result<PoseNetGrads<T>> {
        let j3 = 3 * self.spec.joint_count;
        if d_translation.len() != tape.frames * 3 || d_axis_angle.len() != tape.frames * j3 {
            return Err(Error::input(format!(
                "pose network backward: expected {} translation and {} rotation gradients for {} frames, got {} and {}",
                tape.frames * 3,
                tape.frames * j3,
                tape.frames,
                d_translation.len(),
                d_axis_angle.len()
            )));
        }
        let mut d_out = Vec::with_capacity(tape.frames * (3 + j3));
        for f in 0..tape.frames {
            d_out.extend_from_slice(&d_translation[f * 3..f * 3 + 3]);
            d_out.extend_from_slice(&d_axis_angle[f * j3..(f + 1) * j3]);
        }
        let trunk = self.trunk.backward(&tape.trunk, &d_out)?;
        let encoder = self.encoder.backward(&tape.encoder, &trunk.inputs)?;
        Ok(PoseNetGrads {
            encoder: encoder.params,
            trunk: trunk.params,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    #[test]
    fn morphgs_sizes() {
        let net = PoseNet::<f32>::new(PoseNetSpec::morphgs(24), 0).unwrap();
        assert_eq!(net.trunk.layers.len(), 9);
        assert_eq!(net.trunk.layers[4].fan_in, 256 + 30);
        assert_eq!(net.trunk.spec.output_dim, 3 + 72);
        let (out, _) = net.forward(&[0.0, 0.5, 1.0]).unwrap();
        assert_eq!(out.translation.len(), 9);
        assert_eq!(out.axis_angle.len(), 3 * 72);
        // Small output init: the network starts near the rest pose.
        assert!(out.axis_angle.iter().all(|v| v.abs() < 0.5));
    }

    #[test]
    fn gradients_match_central_differences() {
        let spec = PoseNetSpec {
            time_frequencies: 2,
            encoder_hidden: 4,
            latent_dim: 3,
            depth: 3,
            width: 5,
            skip_at: 2,
            joint_count: 2,
        };
        let mut net = PoseNet::<f64>::new(spec, 4).unwrap();
        // Larger output weights than the default init, so the check is not
        // dominated by the 0.01 scale.
        let s = *net.trunk.layers.last().unwrap();
        for w in &mut net.trunk.params[s.weight_offset..s.bias_offset] {
            *w *= 100.0;
        }
        let times = [0.1f64, 0.45, 0.8];
        let ct: Vec<f64> = (0..9).map(|i| (i as f64 * 0.37).sin()).collect();
        let cr: Vec<f64> = (0..18).map(|i| (i as f64 * 0.71).cos()).collect();
        let loss = |n: &PoseNet<f64>| {
            let (o, _) = n.forward(&times).unwrap();
            o.translation
                .iter()
                .zip(&ct)
                .map(|(a, b)| a * b)
                .sum::<f64>()
                + o.axis_angle
                    .iter()
                    .zip(&cr)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
        };
        let (_, tape) = net.forward(&times).unwrap();
        let g = net.backward(&tape, &ct, &cr).unwrap();
        let ne = numeric_gradient(
            &mut |p| {
                let mut n = net.clone();
                n.encoder.params.copy_from_slice(p);
                loss(&n)
            },
            &net.encoder.params.clone(),
            1e-6,
        );
        let nt = numeric_gradient(
            &mut |p| {
                let mut n = net.clone();
                n.trunk.params.copy_from_slice(p);
                loss(&n)
            },
            &net.trunk.params.clone(),
            1e-6,
        );
        assert!(max_relative_error(&g.encoder, &ne) < 1e-6);
        assert!(max_relative_error(&g.trunk, &nt) < 1e-6);
        assert!(net.backward(&tape, &ct[..3], &cr).is_err());
    }
}
