//! The progress line on stderr, driven by the core's [`Job`].
//!
//! A reporter thread polls [`Job::progress`] (stage name, fraction of that
//! stage) and turns it into an overall fraction with the command's
//! [`Phases`]: each phase has a weight (its rough share of the run time)
//! and the stage-name prefixes the core uses for it. The overall fraction
//! never goes back (a stage that matches an earlier phase keeps the
//! fraction reached), and reaches 1.0 only when the work succeeded.
//!
//! Shown as an `indicatif` line when stderr is a terminal (hidden when it
//! is not, or with `--quiet`), or as one JSON object per line with
//! `--progress json`:
//! `{"stage": "...", "stage_fraction": 0.5, "fraction": 0.31, "elapsed_s": 12.3}`.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use limber_core::Job;

use crate::common::{Failure, ProgressArgs, ProgressMode};

/// One phase of a command: a name, a weight and the stage-name prefixes
/// the core reports during it.
pub struct Phase {
    pub weight: f32,
    pub prefixes: &'static [&'static str],
}

/// The phases of a command, in order.
pub struct Phases(pub &'static [Phase]);

impl Phases {
    /// The phase of a stage name: the one with the longest matching prefix.
    fn phase_of(&self, stage: &str) -> Option<usize> {
        let mut best: Option<(usize, usize)> = None;
        for (i, p) in self.0.iter().enumerate() {
            for prefix in p.prefixes {
                if stage.starts_with(prefix) && best.is_none_or(|(_, len)| prefix.len() > len) {
                    best = Some((i, prefix.len()));
                }
            }
        }
        best.map(|(i, _)| i)
    }

    /// Overall fraction at `fraction` of `stage`, or `None` for a stage no
    /// phase knows.
    pub fn overall(&self, stage: &str, fraction: f32) -> Option<f32> {
        let i = self.phase_of(stage)?;
        let total: f32 = self.0.iter().map(|p| p.weight).sum();
        if total <= 0.0 {
            return None;
        }
        let before: f32 = self.0[..i].iter().map(|p| p.weight).sum();
        Some(((before + self.0[i].weight * fraction.clamp(0.0, 1.0)) / total).clamp(0.0, 1.0))
    }
}

/// The bar being drawn, so that other lines can be printed above it.
static ACTIVE_BAR: std::sync::Mutex<Option<indicatif::ProgressBar>> = std::sync::Mutex::new(None);

/// Prints a line on stderr, above the progress line when one is drawn.
pub fn note(line: &str) {
    let bar = ACTIVE_BAR.lock().ok().and_then(|b| b.clone());
    match bar {
        Some(bar) => bar.println(line),
        None => eprintln!("{line}"),
    }
}

/// Where progress goes.
enum Sink {
    Hidden,
    Bar(indicatif::ProgressBar),
    Json,
}

impl Sink {
    fn new(args: &ProgressArgs) -> Sink {
        match args.progress {
            ProgressMode::Json => Sink::Json,
            ProgressMode::None => Sink::Hidden,
            ProgressMode::Auto if args.quiet || !std::io::stderr().is_terminal() => Sink::Hidden,
            ProgressMode::Auto => {
                let bar = indicatif::ProgressBar::with_draw_target(
                    Some(1000),
                    indicatif::ProgressDrawTarget::stderr_with_hz(8),
                );
                let style = indicatif::ProgressStyle::with_template(
                    "{elapsed_precise:.dim} [{bar:30}] {percent:>3}% {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> ");
                bar.set_style(style);
                if let Ok(mut active) = ACTIVE_BAR.lock() {
                    *active = Some(bar.clone());
                }
                Sink::Bar(bar)
            }
        }
    }

    fn show(&self, stage: &str, stage_fraction: f32, overall: f32, elapsed: Duration) {
        match self {
            Sink::Hidden => {}
            Sink::Bar(bar) => {
                bar.set_position((overall * 1000.0).round() as u64);
                bar.set_message(stage.to_owned());
            }
            Sink::Json => {
                let line = serde_json::json!({
                    "stage": stage,
                    "stage_fraction": round3(stage_fraction),
                    "fraction": round3(overall),
                    "elapsed_s": round3(elapsed.as_secs_f32()),
                });
                eprintln!("{line}");
            }
        }
    }

    fn finish(&self) {
        if let Sink::Bar(bar) = self {
            bar.finish_and_clear();
            if let Ok(mut active) = ACTIVE_BAR.lock() {
                *active = None;
            }
        }
    }
}

fn round3(x: f32) -> f64 {
    (x as f64 * 1000.0).round() / 1000.0
}

/// What the reporter shows at one poll: the stage, its fraction, and the
/// overall fraction (`None` when not known from the stage).
pub struct Snapshot {
    pub stage: String,
    pub stage_fraction: f32,
    pub overall: Option<f32>,
}

/// Turns polls into shown updates.
struct Reporter {
    sink: Sink,
    started: Instant,
    last: Option<(String, f32)>,
    overall: f32,
}

impl Reporter {
    fn poll(&mut self, snap: Snapshot) {
        if let Some(o) = snap.overall {
            self.overall = self.overall.max(o.min(0.999));
        }
        // JSON lines only when something visible changed (a new stage, or
        // the overall fraction moved by a tenth of a percent).
        let changed = match &self.last {
            None => true,
            Some((s, o)) => *s != snap.stage || (self.overall - o).abs() >= 1e-3,
        };
        if changed && !snap.stage.is_empty() {
            self.sink.show(
                &snap.stage,
                snap.stage_fraction,
                self.overall,
                self.started.elapsed(),
            );
            self.last = Some((snap.stage, self.overall));
        }
    }
}

/// Runs `work` while a reporter thread polls `source` and shows its
/// progress on stderr; ends at fraction 1.0 when `work` succeeds.
pub fn run_with_progress<T>(
    args: &ProgressArgs,
    source: &(dyn Fn() -> Snapshot + Sync),
    work: impl FnOnce() -> Result<T, Failure>,
) -> Result<T, Failure> {
    let done = AtomicBool::new(false);
    let mut reporter = Reporter {
        sink: Sink::new(args),
        started: Instant::now(),
        last: None,
        overall: 0.0,
    };
    let hidden = matches!(reporter.sink, Sink::Hidden);
    let result = std::thread::scope(|scope| {
        let handle = (!hidden).then(|| {
            let done = &done;
            let reporter = &mut reporter;
            scope.spawn(move || {
                while !done.load(Ordering::SeqCst) {
                    reporter.poll(source());
                    std::thread::sleep(Duration::from_millis(50));
                }
            })
        });
        let result = work();
        done.store(true, Ordering::SeqCst);
        if let Some(h) = handle {
            let _ = h.join();
        }
        result
    });
    if result.is_ok() {
        let snap = source();
        reporter.overall = 1.0;
        reporter.sink.show(
            if snap.stage.is_empty() {
                "done"
            } else {
                &snap.stage
            },
            1.0,
            1.0,
            reporter.started.elapsed(),
        );
    }
    reporter.sink.finish();
    result
}

/// A job's progress as the reporter sees it, with `phases` giving the
/// overall fraction.
pub fn snapshot(job: &Job, phases: &Phases) -> Snapshot {
    let (stage, stage_fraction) = job.progress();
    let overall = phases.overall(&stage, stage_fraction);
    Snapshot {
        stage,
        stage_fraction,
        overall,
    }
}

/// Runs `work` against a fresh [`Job`] with its progress shown on stderr
/// (see [`run_with_progress`]).
pub fn run_job<T>(
    args: &ProgressArgs,
    phases: &Phases,
    work: impl FnOnce(&Job) -> Result<T, Failure>,
) -> Result<T, Failure> {
    let job = Arc::new(Job::new());
    let source = {
        let job = Arc::clone(&job);
        move || snapshot(&job, phases)
    };
    run_with_progress(args, &source, || work(&job))
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Phases = Phases(&[
        Phase {
            weight: 1.0,
            prefixes: &["reading"],
        },
        Phase {
            weight: 2.0,
            prefixes: &["model sheet: deform"],
        },
        Phase {
            weight: 1.0,
            prefixes: &["model sheet: deformable"],
        },
    ]);

    #[test]
    fn longest_prefix_picks_the_phase_and_weights_add_up() {
        assert_eq!(P.overall("reading IN.glb", 0.5), Some(0.125));
        assert_eq!(P.overall("model sheet: deform", 0.5), Some(0.5));
        assert_eq!(
            P.overall("model sheet: deformable camera rays", 1.0),
            Some(1.0)
        );
        assert_eq!(P.overall("something else", 0.5), None);
    }

    #[test]
    fn overall_never_goes_back_and_stops_short_of_one_until_done() {
        let mut r = Reporter {
            sink: Sink::Hidden,
            started: Instant::now(),
            last: None,
            overall: 0.0,
        };
        let snap = |stage: &str, f: f32| Snapshot {
            stage: stage.into(),
            stage_fraction: f,
            overall: P.overall(stage, f),
        };
        r.poll(snap("model sheet: deform", 0.5));
        assert_eq!(r.overall, 0.5);
        r.poll(snap("reading", 0.0));
        assert_eq!(r.overall, 0.5);
        r.poll(snap("model sheet: deformable camera rays", 1.0));
        assert!(r.overall < 1.0);
    }
}
