//! Shape flow guidance (Sec. 4.1, Eq. 2-7).

use crate::error::Result;
use crate::mesh::TriMesh;

/// A rectified-flow shape generator conditioned on the video's frames
/// (the paper: TRELLIS). Contract (DESIGN.md section 5's one time
/// convention): a latent `x` of [`ShapeFlowProvider::dim`] values is noise
/// at `tau = 1` and a shape at `tau = 0`; [`ShapeFlowProvider::velocity`]
/// returns `dx / dtau` under frame `frame`'s conditioning (frame 0 is the
/// static mesh's frame); [`ShapeFlowProvider::decode`] turns a latent into a
/// triangle mesh in root space: the static mesh's object coordinates with
/// the frame's root motion removed (local deformation only, as the paper's
/// guidance is), where Eq. 9 compares it with the skinned anchors.
pub trait ShapeFlowProvider: Send + Sync {
    /// A short name for reports ("guidance-meshes", "trellis").
    fn name(&self) -> &str;
    /// Number of frames the provider conditions on (the video's).
    fn frames(&self) -> usize;
    /// Latent dimension.
    fn dim(&self) -> usize;
    /// `dx / dtau` at `(x, tau)` for frame `frame`.
    fn velocity(&self, x: &[f32], tau: f32, frame: usize) -> Result<Vec<f32>>;
    /// The mesh a latent stands for.
    fn decode(&self, x: &[f32]) -> Result<TriMesh>;
    /// Meshes to take as the guidance as they are, one per frame, without
    /// the flow: a provider whose frames share no latent (guidance meshes
    /// of several topologies). Default: none, the flow is sampled.
    fn as_given(&self) -> Option<&[TriMesh]> {
        None
    }
}

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::objective::GuidanceFrame;
use super::Config;
use crate::error::Error;
use crate::job::Job;
use crate::mesh::SurfaceAnchors;

/// Paper-time velocity `dx/dt` (t = 0 noise, t = 1 shape) from the
/// provider's `dx/dtau` (tau = 1 - t).
fn paper_velocity(p: &dyn ShapeFlowProvider, x: &[f32], t: f32, frame: usize) -> Result<Vec<f32>> {
    let v = p.velocity(x, 1.0 - t, frame)?;
    if v.len() != x.len() || v.iter().any(|a| !a.is_finite()) {
        return Err(Error::Provider(format!(
            "shape-flow provider {:?} returned {} velocity values (finite: {}) for a latent of {}",
            p.name(),
            v.len(),
            v.iter().all(|a| a.is_finite()),
            x.len()
        )));
    }
    Ok(v.into_iter().map(|a| -a).collect())
}

/// Samples the shape flow (Sec. 4.1) and returns one latent per frame:
/// frame 0's latent `x_1^0` from the shared noise, and for frames
/// `l >= 1` the synchronised paths `s_t^l = x_1^0 + x_t^l - x_t^0` (Eq. 2)
/// integrated by forward Euler over `steps` steps of
///
/// ```text
/// ds^l/dt = v(x_t^l, t, I^l) - v(x_t^0, t, I^0)                 (Eq. 3)
///           - lambda_1 (s^l - s^{l-1})                          (Eq. 5, advection)
///           + lambda_2 (s^{l+1} - 2 s^l + s^{l-1})              (Eq. 6, diffusion)
/// ```
///
/// with `x_t^l = s_t^l - x_1^0 + x_t^0` (Eq. 2 read backwards), `s^0`
/// the static trajectory (`x_1^0` throughout) and no diffusion at the last
/// frame (Sec. 4.1's boundaries). `advection_diffusion = false` drops both
/// coupling terms (Eq. 3's 1D flow). Every frame starts from the same
/// seeded noise (`x_0^l = x_0^0`).
#[allow(clippy::too_many_arguments)]
pub fn sample_latents(
    provider: &dyn ShapeFlowProvider,
    steps: usize,
    lambda_advection: f32,
    lambda_diffusion: f32,
    advection_diffusion: bool,
    seed: u64,
    job: &Job,
) -> Result<Vec<Vec<f32>>> {
    let frames = provider.frames();
    let dim = provider.dim();
    if frames == 0 || dim == 0 || steps == 0 {
        return Err(Error::input(
            "the shape flow needs at least one frame, a non-empty latent and one step",
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Standard normal noise by Box-Muller.
    let noise: Vec<f32> = (0..dim)
        .map(|_| {
            let u: f64 = 1.0 - rng.random::<f64>();
            let v: f64 = rng.random();
            ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
        })
        .collect();
    let dt = 1.0 / steps as f32;
    // Frame 0's trajectory x_t^0 and its velocities, kept at every step
    // (the coupled pass below needs both; a network provider is the cost).
    let mut x0 = vec![noise];
    let mut v0s = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f32 * dt;
        let x = &x0[k];
        let v = paper_velocity(provider, x, t, 0)?;
        x0.push(x.iter().zip(&v).map(|(a, b)| a + dt * b).collect());
        v0s.push(v);
    }
    let x10 = x0[steps].clone();
    let mut s: Vec<Vec<f32>> = vec![x10.clone(); frames];
    for k in 0..steps {
        job.checkpoint()?;
        let t = k as f32 * dt;
        let v0 = &v0s[k];
        let evolution: Vec<Vec<f32>> = (1..frames)
            .into_par_iter()
            .map(|l| {
                let x: Vec<f32> = s[l]
                    .iter()
                    .zip(&x10)
                    .zip(&x0[k])
                    .map(|((a, b), c)| a - b + c)
                    .collect();
                let v = paper_velocity(provider, &x, t, l)?;
                Ok(v.iter().zip(v0).map(|(a, b)| a - b).collect())
            })
            .collect::<Result<_>>()?;
        let next: Vec<Vec<f32>> = (1..frames)
            .into_par_iter()
            .map(|l| {
                let e = &evolution[l - 1];
                let prev = &s[l - 1];
                (0..dim)
                    .map(|i| {
                        let mut ds = e[i];
                        if advection_diffusion {
                            ds -= lambda_advection * (s[l][i] - prev[i]);
                            if l + 1 < frames {
                                ds += lambda_diffusion * (s[l + 1][i] - 2.0 * s[l][i] + prev[i]);
                            }
                        }
                        s[l][i] + dt * ds
                    })
                    .collect()
            })
            .collect();
        for (l, n) in next.into_iter().enumerate() {
            s[l + 1] = n;
        }
    }
    Ok(s)
}

/// The guidance meshes (one per frame, in the static mesh's object space)
/// from a provider, sampled with the config's flow settings (or the
/// provider's meshes as given, [`ShapeFlowProvider::as_given`]).
pub fn elicit(
    provider: &dyn ShapeFlowProvider,
    config: &Config,
    job: &Job,
) -> Result<Vec<TriMesh>> {
    if let Some(meshes) = provider.as_given() {
        return Ok(meshes.to_vec());
    }
    let latents = sample_latents(
        provider,
        config.flow_steps,
        config.lambda_advection,
        config.lambda_diffusion,
        config.advection_diffusion,
        config.seed ^ 0x5f10_0000,
        job,
    )?;
    latents
        .iter()
        .enumerate()
        .map(|(l, x)| {
            provider.decode(x).map_err(|e| match e {
                Error::Input(m) | Error::Provider(m) => Error::Provider(format!(
                    "shape-flow provider {:?} could not decode frame {l}: {m}",
                    provider.name()
                )),
                other => other,
            })
        })
        .collect()
}

/// Fixed surface samples on every guidance mesh (Eq. 9's mesh-to-point
/// term).
pub fn guidance_frames(meshes: &[TriMesh], config: &Config) -> Result<Vec<GuidanceFrame>> {
    meshes
        .iter()
        .enumerate()
        .map(|(l, m)| {
            Ok(GuidanceFrame {
                positions: m.positions.iter().map(|p| p.to_array()).collect(),
                triangles: m.triangles.clone(),
                samples: SurfaceAnchors::sample(
                    m,
                    config.guidance_samples,
                    config.seed ^ l as u64,
                )?,
            })
        })
        .collect()
}

/// The classical default (DESIGN.md section 5): guidance meshes the user
/// supplies, one per frame, taken as the endpoints of straight-line flows.
/// The latent is the meshes' stacked vertex positions; the velocity toward
/// frame `l`'s mesh `g_l` is the rectified-flow velocity of a point mass,
/// `dx/dtau = (x - g_l) / tau` (so `dx/dt = (g_l - x) / (1 - t)`), which
/// carries any point on the straight path to `g_l` at `tau = 0`. Eq. 3's
/// 1D flow then returns the meshes themselves; Eq. 7's advection and
/// diffusion smooth them across frames. The flow couples the frames vertex
/// by vertex, so it needs meshes of one topology (vertex count and
/// triangles); meshes of several topologies (a reconstruction per frame,
/// say) are taken as they are ([`ShapeFlowProvider::as_given`]: Eq. 9's
/// point-to-mesh distances need no correspondence), without Eq. 7's
/// smoothing, and [`GuidanceMeshes::uniform`] says which.
pub struct GuidanceMeshes {
    meshes: Vec<TriMesh>,
    uniform: bool,
}

impl GuidanceMeshes {
    /// Takes the meshes, one per frame. Errors ([`Error::Input`]): none.
    pub fn new(meshes: Vec<TriMesh>) -> Result<Self> {
        let Some(first) = meshes.first() else {
            return Err(Error::input("the guidance folder has no meshes"));
        };
        let uniform = meshes
            .iter()
            .all(|m| m.triangles == first.triangles && m.vertex_count() == first.vertex_count());
        Ok(Self { meshes, uniform })
    }

    /// Whether the meshes share one topology (then the flow smooths them).
    pub fn uniform(&self) -> bool {
        self.uniform
    }
}

impl ShapeFlowProvider for GuidanceMeshes {
    fn name(&self) -> &str {
        "guidance-meshes"
    }

    fn frames(&self) -> usize {
        self.meshes.len()
    }

    fn dim(&self) -> usize {
        3 * self.meshes[0].vertex_count()
    }

    fn velocity(&self, x: &[f32], tau: f32, frame: usize) -> Result<Vec<f32>> {
        let g = self
            .meshes
            .get(frame)
            .ok_or_else(|| Error::input(format!("no guidance mesh for frame {frame}")))?;
        let tau = tau.max(1e-6);
        Ok(g.positions
            .iter()
            .flat_map(|p| p.to_array())
            .zip(x)
            .map(|(gi, &xi)| (xi - gi) / tau)
            .collect())
    }

    fn decode(&self, x: &[f32]) -> Result<TriMesh> {
        let positions = x
            .chunks_exact(3)
            .map(|c| glam::Vec3::new(c[0], c[1], c[2]))
            .collect();
        TriMesh::new(positions, self.meshes[0].triangles.clone())
    }

    fn as_given(&self) -> Option<&[TriMesh]> {
        (!self.uniform).then_some(self.meshes.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// Frame `l`'s true shape: a quad strip bent by `0.3 sin(l / 3)`; the
    /// guidance meshes add frame-alternating jitter to it.
    fn strip(l: usize, jitter: f32) -> TriMesh {
        let bend = 0.3 * (l as f32 / 3.0).sin();
        let sign = if l % 2 == 0 { 1.0 } else { -1.0 };
        let positions = (0..10)
            .map(|i| {
                let x = i as f32 / 9.0;
                Vec3::new(x, (i % 2) as f32 * 0.2, bend * x * x + sign * jitter)
            })
            .collect();
        let triangles = (0..8).map(|i| [i, i + 1, i + 2]).collect();
        TriMesh::new(positions, triangles).unwrap()
    }

    fn jitter_of(latents: &[Vec<f32>]) -> f64 {
        // Mean third difference over frames (the issue's jitter measure).
        let mut s = 0f64;
        let mut n = 0usize;
        for l in 3..latents.len() {
            for i in 0..latents[l].len() {
                let d = latents[l][i] - 3.0 * latents[l - 1][i] + 3.0 * latents[l - 2][i]
                    - latents[l - 3][i];
                s += d.abs() as f64;
                n += 1;
            }
        }
        s / n as f64
    }

    fn error_to_truth(latents: &[Vec<f32>]) -> f64 {
        let mut s = 0f64;
        let mut n = 0usize;
        for (l, x) in latents.iter().enumerate() {
            let t = strip(l, 0.0);
            for (a, b) in x.iter().zip(t.positions.iter().flat_map(|p| p.to_array())) {
                s += (a - b).abs() as f64;
                n += 1;
            }
        }
        s / n as f64
    }

    #[test]
    fn the_1d_flow_returns_each_frames_endpoint() {
        let meshes: Vec<TriMesh> = (0..8).map(|l| strip(l, 0.02)).collect();
        let p = GuidanceMeshes::new(meshes.clone()).unwrap();
        let latents = sample_latents(&p, 20, 0.1, 0.1, false, 3, &Job::new()).unwrap();
        for (x, m) in latents.iter().zip(&meshes) {
            for (a, b) in x.iter().zip(m.positions.iter().flat_map(|p| p.to_array())) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn advection_and_diffusion_reduce_jitter_and_error_against_the_smooth_truth() {
        let meshes: Vec<TriMesh> = (0..12).map(|l| strip(l, 0.03)).collect();
        let p = GuidanceMeshes::new(meshes).unwrap();
        let plain = sample_latents(&p, 25, 0.1, 0.1, false, 1, &Job::new()).unwrap();
        let coupled = sample_latents(&p, 25, 0.1, 0.1, true, 1, &Job::new()).unwrap();
        let (j1, j2) = (jitter_of(&plain), jitter_of(&coupled));
        // At the paper's lambda = 0.1 the coupling is gentle: measured
        // 2% less jitter on this strip.
        assert!(j2 < 0.99 * j1, "jitter {j2} with Eq. 7 vs {j1} without");
        let (e1, e2) = (error_to_truth(&plain), error_to_truth(&coupled));
        assert!(e2 < e1, "error {e2} with Eq. 7 vs {e1} without");
        // Stronger coupling smooths more.
        let strong = sample_latents(&p, 25, 1.0, 1.0, true, 1, &Job::new()).unwrap();
        let j3 = jitter_of(&strong);
        assert!(j3 < 0.9 * j2, "jitter {j3} at lambda = 1 vs {j2} at 0.1");
    }

    #[test]
    fn guidance_of_several_topologies_is_taken_as_given_and_a_malformed_velocity_refused() {
        let meshes: Vec<TriMesh> = (0..3).map(|l| strip(l, 0.0)).collect();
        let one = GuidanceMeshes::new(meshes.clone()).unwrap();
        assert!(one.uniform() && one.as_given().is_none());
        let mut mixed = meshes;
        mixed[2].triangles.pop();
        let g = GuidanceMeshes::new(mixed.clone()).unwrap();
        assert!(!g.uniform());
        assert_eq!(g.as_given().map(<[TriMesh]>::len), Some(3));
        let config = Config {
            guidance_samples: 64,
            ..Config::default()
        };
        // `elicit` hands them back untouched.
        let given = elicit(&g, &config, &Job::new()).unwrap();
        assert_eq!(given[2].triangles, mixed[2].triangles);
        assert_eq!(given[1].positions, mixed[1].positions);

        struct Broken;
        impl ShapeFlowProvider for Broken {
            fn name(&self) -> &str {
                "broken"
            }
            fn frames(&self) -> usize {
                2
            }
            fn dim(&self) -> usize {
                3
            }
            fn velocity(&self, _: &[f32], _: f32, _: usize) -> Result<Vec<f32>> {
                Ok(vec![0.0; 2])
            }
            fn decode(&self, _: &[f32]) -> Result<TriMesh> {
                Err(Error::input("no"))
            }
        }
        let e = sample_latents(&Broken, 4, 0.1, 0.1, true, 0, &Job::new()).unwrap_err();
        assert!(matches!(e, Error::Provider(_)), "{e}");
    }
}
