//! What every subcommand shares: the failure type and its exit status, the
//! option groups (`--config/--seed`, `--report`, `--progress/--quiet`), and
//! loading a pipeline's settings.
//!
//! A new pipeline subcommand flattens [`JobArgs`] into its own `Args` and
//! runs its work through [`crate::progress::run_job`]; see `rig.rs` for the
//! pattern.

use std::path::{Path, PathBuf};

use limber_core::io::gltf::ReadOptions;
use limber_core::Error;
use serde::de::DeserializeOwned;

/// A failure with the exit status it maps to.
#[derive(Debug)]
pub struct Failure {
    pub code: u8,
    pub message: String,
}

/// Exit status of a usage error or bad input.
pub const EXIT_USAGE: u8 = 2;

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let code = match e {
            Error::Input(_) => EXIT_USAGE,
            Error::Io(_) => 3,
            Error::Format(_) => 4,
            Error::Cancelled => 130,
            Error::Numerical(_) | Error::Provider(_) => 1,
        };
        Failure {
            code,
            message: e.to_string(),
        }
    }
}

/// A usage error (exit 2) with a one-line message.
pub fn usage_error(msg: impl Into<String>) -> Failure {
    Failure {
        code: EXIT_USAGE,
        message: msg.into(),
    }
}

/// How progress is shown on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProgressMode {
    /// A progress line when stderr is a terminal, nothing otherwise.
    Auto,
    /// One JSON object per line for each update (scripts, farm managers),
    /// the last one at fraction 1.0 when the command succeeds.
    Json,
    /// Nothing.
    None,
}

/// `--progress` and `--quiet`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ProgressArgs {
    /// Progress on stderr: a line on a terminal (auto), JSON lines (json) or
    /// nothing (none).
    #[arg(long, value_enum, default_value_t = ProgressMode::Auto, value_name = "MODE")]
    pub progress: ProgressMode,
    /// No progress line and no warnings on stderr (errors are still
    /// printed; warnings stay in the report). An explicit `--progress json`
    /// still writes its lines.
    #[arg(short, long)]
    pub quiet: bool,
}

/// `--config` and `--seed`: a pipeline's settings.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct SettingsArgs {
    /// The pipeline's settings as JSON (any subset of its `Config` fields;
    /// the rest keep their paper defaults).
    #[arg(long, value_name = "CONFIG.json")]
    pub config: Option<PathBuf>,
    /// Seed of every random draw (the same seed gives the same output).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
}

/// How glTF inputs are read.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ReadArgs {
    /// Let buffer and image URIs name files outside the asset's folder
    /// (absolute paths, '..', symlinks out), for trusted libraries that keep
    /// textures in a shared folder. Off by default; URL schemes other than
    /// data: are never read.
    #[arg(long)]
    pub allow_external_uris: bool,
}

impl ReadArgs {
    pub fn options(&self) -> ReadOptions {
        ReadOptions {
            allow_external_uris: self.allow_external_uris,
        }
    }
}

/// The options of a command that runs one pipeline job: settings, a report,
/// progress and how inputs are read. Flatten it into a subcommand's `Args`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct JobArgs {
    #[command(flatten)]
    pub settings: SettingsArgs,
    #[command(flatten)]
    pub read: ReadArgs,
    /// Write the run's report (settings, counts, errors, timings) as JSON.
    #[arg(long, value_name = "REPORT.json")]
    pub report: Option<PathBuf>,
    #[command(flatten)]
    pub progress: ProgressArgs,
}

/// Settings carrying a seed, so `--seed` can override the config file's.
pub trait Seeded {
    fn set_seed(&mut self, seed: u64);
}

impl Seeded for limber_core::pipeline::rig_from_motion::Config {
    fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }
}

impl Seeded for limber_core::pipeline::animate_from_video::Config {
    fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }
}

impl Seeded for limber_core::pipeline::transfer_motion::Config {
    fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }
}

impl Seeded for limber_core::pipeline::model_sheet::Config {
    fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }
}

/// A pipeline's settings: `--config` (or the defaults) with `--seed` on top.
/// A config that does not parse is the user's input at fault (exit 2).
pub fn load_config<C>(settings: &SettingsArgs) -> Result<C, Error>
where
    C: DeserializeOwned + Default + Seeded,
{
    let mut config: C = match &settings.config {
        Some(path) => read_config(path)?,
        None => C::default(),
    };
    if let Some(seed) = settings.seed {
        config.set_seed(seed);
    }
    Ok(config)
}

pub fn read_config<C: DeserializeOwned>(path: &Path) -> Result<C, Error> {
    limber_core::io::read_json(path).map_err(|e| match e {
        Error::Format(m) => Error::Input(format!("bad --config: {m}")),
        other => other,
    })
}

/// Prints the pipeline's warnings on stderr unless `--quiet`.
pub fn print_warnings(progress: &ProgressArgs, warnings: &[String]) {
    if progress.quiet {
        return;
    }
    for w in warnings {
        if progress.progress == ProgressMode::Json {
            eprintln!("{}", serde_json::json!({ "warning": w }));
        } else {
            eprintln!("limber: warning: {w}");
        }
    }
}

/// Checks, before any work, that every output can be written (its folder
/// exists and is writable, nothing but a regular file is there) and that no
/// output is an input or another output.
pub fn check_outputs(inputs: &[&Path], outputs: &[&Path], command: &str) -> Result<(), Failure> {
    let same = |a: &Path, b: &Path| {
        a == b
            || matches!(
                (std::fs::canonicalize(a), std::fs::canonicalize(b)),
                (Ok(x), Ok(y)) if x == y
            )
    };
    for (k, out) in outputs.iter().enumerate() {
        if inputs.iter().any(|i| same(i, out)) {
            return Err(usage_error(format!(
                "{command} never overwrites its input{}; give different output paths",
                if inputs.len() > 1 { "s" } else { "" }
            )));
        }
        if outputs[..k].iter().any(|o| same(o, out)) {
            return Err(usage_error(format!(
                "{} is given as two outputs; give each output its own path",
                out.display()
            )));
        }
        limber_core::io::check_output_path(out)?;
    }
    Ok(())
}

/// Checks that an input file exists and is a regular file.
pub fn check_input_file(path: &Path) -> Result<(), Failure> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::io(path, "is not a regular file").into());
    }
    Ok(())
}

/// Checks that an input folder exists.
pub fn check_input_dir(path: &Path) -> Result<(), Failure> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_dir() {
        return Err(Error::io(path, "is not a folder").into());
    }
    Ok(())
}
