//! The job runtime: progress (stage, fraction), a cancel flag and a log of
//! warnings, shared between a long-running Rust call and whoever polls it
//! (a Blender modal operator, the CLI's progress line).

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};

use crate::error::{Error, Result};

/// Shared state of one running job. All methods take `&self` and are safe to
/// call from any thread; polling never blocks the worker for long.
#[derive(Debug, Default)]
pub struct Job {
    cancel: AtomicBool,
    /// Fraction of the current stage done, as `f32` bits (lock-free polling).
    fraction_bits: AtomicU32,
    stage: Mutex<String>,
    warnings: Mutex<Vec<String>>,
}

impl Job {
    /// A fresh job: not cancelled, stage empty, fraction 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Raises the cancel flag; the worker stops at its next [`Job::checkpoint`].
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
    }

    /// True once [`Job::cancel`] was called.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }

    /// Returns `Err(Error::Cancelled)` if cancellation was requested. Workers
    /// call this between steps so that a cancel takes effect promptly.
    pub fn checkpoint(&self) -> Result<()> {
        if self.is_cancelled() {
            Err(Error::Cancelled)
        } else {
            Ok(())
        }
    }

    /// Enters a named stage and resets its fraction to 0.
    pub fn stage(&self, name: &str) {
        {
            let mut s = lock(&self.stage);
            s.clear();
            s.push_str(name);
        }
        self.set_fraction(0.0);
    }

    /// Sets the fraction of the current stage done, clamped to [0, 1].
    pub fn set_fraction(&self, fraction: f32) {
        let f = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.fraction_bits.store(f.to_bits(), Ordering::Relaxed);
    }

    /// Sets progress as `done` of `total` steps and checks for cancellation.
    pub fn step(&self, done: usize, total: usize) -> Result<()> {
        self.set_fraction(if total == 0 {
            1.0
        } else {
            done as f32 / total as f32
        });
        self.checkpoint()
    }

    /// The current (stage, fraction).
    pub fn progress(&self) -> (String, f32) {
        let stage = lock(&self.stage).clone();
        (
            stage,
            f32::from_bits(self.fraction_bits.load(Ordering::Relaxed)),
        )
    }

    /// Records a warning for the user (replayed by Blender's `self.report`).
    pub fn warn(&self, msg: impl Into<String>) {
        lock(&self.warnings).push(msg.into());
    }

    /// All warnings recorded so far, oldest first.
    pub fn warnings(&self) -> Vec<String> {
        lock(&self.warnings).clone()
    }
}

/// Locks `m`, recovering from poison: a thread that panicked while holding
/// one of the job's locks left a whole `String` or `Vec` behind (each
/// update is a single call), so its contents are still worth reading, and
/// dropping a warning or a stage name because of someone else's panic would
/// hide what the user needs to see.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cancel_is_seen_by_checkpoint() {
        let job = Job::new();
        assert!(job.checkpoint().is_ok());
        job.cancel();
        assert_eq!(job.checkpoint(), Err(Error::Cancelled));
        assert_eq!(job.step(1, 2), Err(Error::Cancelled));
    }

    #[test]
    fn progress_and_warnings_round_trip() {
        let job = Job::new();
        job.stage("voxelise");
        job.set_fraction(0.25);
        assert_eq!(job.progress(), ("voxelise".to_string(), 0.25));
        job.set_fraction(f32::NAN);
        assert_eq!(job.progress().1, 0.0);
        job.warn("a");
        job.warn("b");
        assert_eq!(job.warnings(), vec!["a".to_string(), "b".to_string()]);
    }
}
