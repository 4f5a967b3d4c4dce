//! `limber completions SHELL`: a completion script for the shell on stdout.

use crate::common::Failure;

/// Print a shell completion script (e.g. `limber completions bash >
/// ~/.local/share/bash-completion/completions/limber`).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The shell to complete for.
    #[arg(value_enum, value_name = "SHELL")]
    pub shell: clap_complete::Shell,
}

pub fn run(args: Args, mut command: clap::Command) -> Result<(), Failure> {
    clap_complete::generate(args.shell, &mut command, "limber", &mut std::io::stdout());
    Ok(())
}
