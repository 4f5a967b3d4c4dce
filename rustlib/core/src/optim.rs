//! Adam with parameter groups and learning-rate schedules.
//!
//! Every pipeline optimises several kinds of parameters with their own learning
//! rates: RfM supplement G (rotations and radii at 1e-3 decayed linearly to
//! 1e-4 over the warm-up, gate logits at 0.2), MorphGS appendix A.2 (motion
//! network 0.005, global scale 0.01, bone lengths 0.001 with a x0.1 step decay
//! every 1000 iterations from iteration 1000). A group is one flat parameter
//! slice with its own configuration, schedule and moment state.
//!
//! Adam follows Kingma & Ba 2015, Algorithm 1 (bias-corrected first and second
//! moments), in PyTorch's form: `p -= lr * m_hat / (sqrt(v_hat) + eps)`. The
//! moments are kept in `f64` whatever the parameter type, so `f32` storage
//! does not lose small updates of the second moment.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::real::Real;

/// A learning-rate schedule: the rate used at a 0-based step index, as a
/// function of the group's base rate `lr`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Schedule {
    /// `lr` at every step.
    Constant,
    /// Linear interpolation from `lr` at step 0 to `final_lr` at step `steps`,
    /// `final_lr` afterwards (RfM supplement G: 1e-3 -> 1e-4 over warm-up).
    Linear { final_lr: f64, steps: u64 },
    /// `lr * factor^k` where `k = 0` before step `start` and
    /// `k = 1 + (step - start) / every` from it on (MorphGS appendix A.2:
    /// factor 0.1, every 1000, start 1000).
    Step { factor: f64, every: u64, start: u64 },
}

impl Schedule {
    /// The learning rate at 0-based step `step` for base rate `lr`.
    pub fn rate(&self, lr: f64, step: u64) -> f64 {
        match *self {
            Schedule::Constant => lr,
            Schedule::Linear { final_lr, steps } => {
                if steps == 0 || step >= steps {
                    final_lr
                } else {
                    let t = step as f64 / steps as f64;
                    lr + (final_lr - lr) * t
                }
            }
            Schedule::Step {
                factor,
                every,
                start,
            } => {
                if step < start {
                    lr
                } else {
                    let k = 1 + (step - start) / every.max(1);
                    lr * factor.powi(k.min(i32::MAX as u64) as i32)
                }
            }
        }
    }

    fn validate(&self, group: &str) -> Result<()> {
        match *self {
            Schedule::Constant => Ok(()),
            Schedule::Linear { final_lr, .. } => {
                if final_lr.is_finite() && final_lr >= 0.0 {
                    Ok(())
                } else {
                    Err(Error::input(format!(
                        "parameter group '{group}': linear schedule final_lr {final_lr} must be finite and >= 0"
                    )))
                }
            }
            Schedule::Step { factor, every, .. } => {
                if !(factor.is_finite() && factor > 0.0) {
                    Err(Error::input(format!(
                        "parameter group '{group}': step schedule factor {factor} must be finite and > 0"
                    )))
                } else if every == 0 {
                    Err(Error::input(format!(
                        "parameter group '{group}': step schedule 'every' must be at least 1"
                    )))
                } else {
                    Ok(())
                }
            }
        }
    }
}

/// Configuration of one parameter group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamGroupConfig {
    /// Name used in error messages ("bone_lengths", "gate_logits", ...).
    pub name: String,
    /// Base learning rate.
    pub lr: f64,
    /// How the rate changes with the group's step count.
    pub schedule: Schedule,
    /// First-moment decay (Kingma & Ba default 0.9).
    pub beta1: f64,
    /// Second-moment decay (Kingma & Ba default 0.999).
    pub beta2: f64,
    /// Denominator guard (Kingma & Ba default 1e-8).
    pub eps: f64,
}

impl ParamGroupConfig {
    /// A group with Kingma & Ba's default betas and eps and a constant rate.
    pub fn new(name: impl Into<String>, lr: f64) -> Self {
        Self {
            name: name.into(),
            lr,
            schedule: Schedule::Constant,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// The same group with schedule `schedule`.
    pub fn with_schedule(mut self, schedule: Schedule) -> Self {
        self.schedule = schedule;
        self
    }

    fn validate(&self) -> Result<()> {
        let n = &self.name;
        if !(self.lr.is_finite() && self.lr >= 0.0) {
            return Err(Error::input(format!(
                "parameter group '{n}': lr {} must be finite and >= 0",
                self.lr
            )));
        }
        for (what, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(Error::input(format!(
                    "parameter group '{n}': {what} {b} must lie in [0, 1)"
                )));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(Error::input(format!(
                "parameter group '{n}': eps {} must be finite and > 0",
                self.eps
            )));
        }
        self.schedule.validate(n)
    }
}

#[derive(Debug, Clone, Default)]
struct GroupState {
    /// Steps taken since creation (the age used by bias correction).
    step: u64,
    /// `step` when the current phase began (the schedule's clock origin).
    phase_start: u64,
    m: Vec<f64>,
    v: Vec<f64>,
}

/// Adam over several parameter groups, each with its own state.
#[derive(Debug, Clone)]
pub struct Adam {
    configs: Vec<ParamGroupConfig>,
    states: Vec<GroupState>,
}

/// Below this many parameters an update runs on one thread (rayon overhead).
const PARALLEL_MIN: usize = 1 << 15;
/// Fixed chunk size of parallel updates; updates are element-wise, so the
/// result does not depend on it or on the thread count.
const CHUNK: usize = 1 << 12;

impl Adam {
    /// Validates every group's configuration and builds the optimiser. A
    /// group's size is fixed by its first [`Adam::step`].
    pub fn new(groups: Vec<ParamGroupConfig>) -> Result<Self> {
        for g in &groups {
            g.validate()?;
        }
        let states = vec![GroupState::default(); groups.len()];
        Ok(Self {
            configs: groups,
            states,
        })
    }

    /// Number of groups.
    pub fn group_count(&self) -> usize {
        self.configs.len()
    }

    /// The configuration of group `group`.
    pub fn config(&self, group: usize) -> Option<&ParamGroupConfig> {
        self.configs.get(group)
    }

    /// Steps taken so far by group `group` (all phases).
    pub fn steps_taken(&self, group: usize) -> Option<u64> {
        self.states.get(group).map(|s| s.step)
    }

    /// The learning rate the next step of `group` will use.
    pub fn current_lr(&self, group: usize) -> Option<f64> {
        let c = self.configs.get(group)?;
        let st = &self.states[group];
        Some(c.schedule.rate(c.lr, st.step - st.phase_start))
    }

    /// Replaces group `group`'s base rate and schedule (a new phase, e.g.
    /// RfM's refinement at constant 1e-3) and restarts its schedule clock.
    /// The moments (and their age) are kept unless `reset_moments`.
    pub fn set_phase(
        &mut self,
        group: usize,
        lr: f64,
        schedule: Schedule,
        reset_moments: bool,
    ) -> Result<()> {
        let n = self.configs.len();
        let cfg = self.configs.get_mut(group).ok_or_else(|| {
            Error::input(format!(
                "parameter group {group} does not exist (optimiser has {n})"
            ))
        })?;
        let mut next = cfg.clone();
        next.lr = lr;
        next.schedule = schedule;
        next.validate()?;
        *cfg = next;
        let st = &mut self.states[group];
        if reset_moments {
            *st = GroupState::default();
        } else {
            // The moments keep their age (bias correction stays exact); only
            // the schedule's clock restarts.
            st.phase_start = st.step;
        }
        Ok(())
    }

    /// One Adam step of group `group` (Kingma & Ba Algorithm 1): updates
    /// `params` in place from `grads`. Errors if the group does not exist,
    /// the slices differ in length or from the group's first step, or a
    /// gradient is not finite (nothing is changed then).
    pub fn step<T: Real>(&mut self, group: usize, params: &mut [T], grads: &[T]) -> Result<()> {
        let cfg = self.configs.get(group).ok_or_else(|| {
            Error::input(format!(
                "parameter group {group} does not exist (optimiser has {})",
                self.configs.len()
            ))
        })?;
        if params.len() != grads.len() {
            return Err(Error::input(format!(
                "parameter group '{}': {} parameters but {} gradients",
                cfg.name,
                params.len(),
                grads.len()
            )));
        }
        let st = &mut self.states[group];
        if st.step == 0 && st.m.len() != params.len() {
            st.m = vec![0.0; params.len()];
            st.v = vec![0.0; params.len()];
        } else if st.m.len() != params.len() {
            return Err(Error::input(format!(
                "parameter group '{}' was created with {} parameters, now given {}",
                cfg.name,
                st.m.len(),
                params.len()
            )));
        }
        if let Some(i) = grads.iter().position(|g| !g.is_finite()) {
            return Err(Error::numerical(format!(
                "parameter group '{}': gradient {i} is {:?}; lower the learning rate or check the loss",
                cfg.name, grads[i]
            )));
        }
        let lr = cfg.schedule.rate(cfg.lr, st.step - st.phase_start);
        st.step += 1;
        let t = st.step.min(i32::MAX as u64) as i32;
        let (b1, b2, eps) = (cfg.beta1, cfg.beta2, cfg.eps);
        let bc1 = 1.0 - b1.powi(t);
        let bc2 = 1.0 - b2.powi(t);
        let update = |p: &mut [T], g: &[T], m: &mut [f64], v: &mut [f64]| {
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = g.to64();
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                let m_hat = *m / bc1;
                let v_hat = *v / bc2;
                *p = T::of(p.to64() - lr * m_hat / (v_hat.sqrt() + eps));
            }
        };
        if params.len() < PARALLEL_MIN {
            update(params, grads, &mut st.m, &mut st.v);
        } else {
            params
                .par_chunks_mut(CHUNK)
                .zip(grads.par_chunks(CHUNK))
                .zip(st.m.par_chunks_mut(CHUNK))
                .zip(st.v.par_chunks_mut(CHUNK))
                .for_each(|(((p, g), m), v)| update(p, g, m, v));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_give_the_papers_rates() {
        let lin = Schedule::Linear {
            final_lr: 1e-4,
            steps: 2000,
        };
        assert_eq!(lin.rate(1e-3, 0), 1e-3);
        assert!((lin.rate(1e-3, 1000) - 5.5e-4).abs() < 1e-15);
        assert_eq!(lin.rate(1e-3, 2000), 1e-4);
        assert_eq!(lin.rate(1e-3, 9999), 1e-4);
        let st = Schedule::Step {
            factor: 0.1,
            every: 1000,
            start: 1000,
        };
        assert_eq!(st.rate(1e-3, 0), 1e-3);
        assert_eq!(st.rate(1e-3, 999), 1e-3);
        assert!((st.rate(1e-3, 1000) - 1e-4).abs() < 1e-18);
        assert!((st.rate(1e-3, 1999) - 1e-4).abs() < 1e-18);
        assert!((st.rate(1e-3, 2000) - 1e-5).abs() < 1e-19);
        assert_eq!(Schedule::Constant.rate(0.2, 12345), 0.2);
    }

    #[test]
    fn first_step_moves_each_parameter_by_lr() {
        // With bias correction the first update is lr * g / (|g| + eps).
        let mut adam = Adam::new(vec![
            ParamGroupConfig::new("a", 0.1),
            ParamGroupConfig::new("b", 0.01),
        ])
        .unwrap();
        let mut p = vec![1.0f64, -2.0];
        adam.step(0, &mut p, &[3.0, -0.5]).unwrap();
        assert!(
            (p[0] - 0.9).abs() < 1e-7 && (p[1] + 1.9).abs() < 1e-7,
            "{p:?}"
        );
        let mut q = vec![0.0f32];
        adam.step(1, &mut q, &[1.0]).unwrap();
        assert!((q[0] + 0.01).abs() < 1e-7);
        assert_eq!(adam.steps_taken(0), Some(1));
        assert_eq!(adam.steps_taken(1), Some(1));
    }

    #[test]
    fn minimises_a_quadratic() {
        let target = [3.0f64, -1.0, 0.5, 10.0];
        let scale = [1.0f64, 10.0, 0.1, 2.0];
        let mut adam = Adam::new(vec![ParamGroupConfig::new("x", 0.05).with_schedule(
            Schedule::Linear {
                final_lr: 1e-3,
                steps: 3000,
            },
        )])
        .unwrap();
        let mut x = vec![0.0f64; 4];
        for _ in 0..4000 {
            let g: Vec<f64> = (0..4)
                .map(|i| 2.0 * scale[i] * (x[i] - target[i]))
                .collect();
            adam.step(0, &mut x, &g).unwrap();
        }
        for i in 0..4 {
            assert!((x[i] - target[i]).abs() < 1e-2, "{x:?}");
        }
    }

    #[test]
    fn minimises_rosenbrock() {
        let mut adam = Adam::new(vec![ParamGroupConfig::new("xy", 0.02).with_schedule(
            Schedule::Step {
                factor: 0.3,
                every: 4000,
                start: 6000,
            },
        )])
        .unwrap();
        let mut p = vec![-1.2f64, 1.0];
        for _ in 0..20000 {
            let (x, y) = (p[0], p[1]);
            let g = [
                -2.0 * (1.0 - x) - 400.0 * x * (y - x * x),
                200.0 * (y - x * x),
            ];
            adam.step(0, &mut p, &g).unwrap();
        }
        assert!(
            (p[0] - 1.0).abs() < 1e-2 && (p[1] - 1.0).abs() < 2e-2,
            "{p:?}"
        );
    }

    #[test]
    fn groups_are_independent_and_large_groups_match_sequential() {
        let n = PARALLEL_MIN + 77;
        let grads: Vec<f32> = (0..n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut adam = Adam::new(vec![ParamGroupConfig::new("big", 0.01)]).unwrap();
                let mut p = vec![0.5f32; n];
                for _ in 0..3 {
                    adam.step(0, &mut p, &grads).unwrap();
                }
                p
            })
        };
        let a = run(1);
        let b = run(2);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        // Sequential reference of the same rule, element by element.
        let mut m = 0.0f64;
        let mut v = 0.0f64;
        let mut p = 0.5f32;
        let g = grads[5] as f64;
        for t in 1..=3 {
            m = 0.9 * m + 0.1 * g;
            v = 0.999 * v + 0.001 * g * g;
            let upd = 0.01 * (m / (1.0 - 0.9f64.powi(t)))
                / ((v / (1.0 - 0.999f64.powi(t))).sqrt() + 1e-8);
            p = (p as f64 - upd) as f32;
        }
        assert_eq!(a[5].to_bits(), p.to_bits());
    }

    #[test]
    fn rejects_bad_input() {
        assert!(Adam::new(vec![ParamGroupConfig::new("a", f64::NAN)]).is_err());
        let mut bad = ParamGroupConfig::new("a", 0.1);
        bad.beta2 = 1.0;
        assert!(Adam::new(vec![bad]).is_err());
        let mut adam = Adam::new(vec![ParamGroupConfig::new("a", 0.1)]).unwrap();
        let mut p = vec![0.0f64; 3];
        assert!(adam.step(1, &mut p, &[0.0; 3]).is_err());
        assert!(adam.step(0, &mut p, &[0.0; 2]).is_err());
        let e = adam.step(0, &mut p, &[0.0, f64::NAN, 0.0]).unwrap_err();
        assert!(matches!(e, Error::Numerical(_)), "{e}");
        adam.step(0, &mut p, &[1.0; 3]).unwrap();
        let mut q = vec![0.0f64; 4];
        assert!(adam.step(0, &mut q, &[0.0; 4]).is_err());
        assert!(adam
            .set_phase(
                0,
                1e-3,
                Schedule::Step {
                    factor: 0.1,
                    every: 0,
                    start: 0
                },
                false
            )
            .is_err());
    }

    #[test]
    fn set_phase_restarts_the_schedule() {
        let mut adam = Adam::new(vec![ParamGroupConfig::new("r", 1e-3).with_schedule(
            Schedule::Linear {
                final_lr: 1e-4,
                steps: 10,
            },
        )])
        .unwrap();
        let mut p = vec![0.0f64];
        for _ in 0..10 {
            adam.step(0, &mut p, &[1.0]).unwrap();
        }
        assert_eq!(adam.current_lr(0), Some(1e-4));
        adam.set_phase(0, 1e-3, Schedule::Constant, false).unwrap();
        assert_eq!(adam.current_lr(0), Some(1e-3));
        assert_eq!(adam.steps_taken(0), Some(10));
        adam.step(0, &mut p, &[1.0]).unwrap();
        adam.set_phase(0, 1e-2, Schedule::Constant, true).unwrap();
        assert_eq!(adam.steps_taken(0), Some(0));
        // Fresh moments: the first step moves by exactly lr again.
        let before = p[0];
        adam.step(0, &mut p, &[-4.0]).unwrap();
        assert!((p[0] - before - 1e-2).abs() < 1e-9);
    }
}
