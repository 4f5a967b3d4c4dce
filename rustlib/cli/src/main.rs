//! `limber`: glTF in, glTF out.
//!
//! Arguments are parsed with `clap` (derive). Each subcommand is a module
//! with an `Args` struct (deriving [`clap::Args`]) and a `run(Args)`
//! function; options every pipeline command shares live in
//! [`common::JobArgs`] (`--config`, `--seed`, `--report`, `--progress`,
//! `--quiet`), and progress comes from the core's `Job` through
//! [`progress::run_job`]. Adding a subcommand is one module plus one
//! variant of [`Command`] and one arm in [`run`].
//!
//! Exit status: 0 ok, 2 bad input or usage, 3 I/O error, 4 malformed file,
//! 130 cancelled, 1 any other failure.

mod animate;
mod batch;
mod common;
mod completions;
mod convert;
mod info;
mod progress;
mod rig;
mod sheet;
mod transfer;
mod video_input;

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

use common::Failure;

/// `limber --version`: the CLI's and the core's versions and the target it
/// was built for.
fn version() -> &'static str {
    static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    TEXT.get_or_init(|| {
        format!(
            "{} (limber-core {}, {})",
            env!("CARGO_PKG_VERSION"),
            limber_core::VERSION,
            env!("LIMBER_BUILD_TARGET")
        )
    })
}

const AFTER_HELP: &str = "\
Commands at a glance:
  limber info FILE.glb
  limber convert IN.glb -o OUT.glb
  limber rig IN.glb -o OUT.glb [--mesh NAME] [--report REPORT.json] [--config CONFIG.json]
  limber animate MESH.glb --video DIR -o OUT.glb [--camera CAMERA.json] [--masks DIR | --segment SPEC] [--fps N]
  limber transfer TARGET.glb --video DIR -o OUT.glb [--camera CAMERA.json] [--masks DIR | --segment SPEC] [--seed N]
  limber sheet BASE.glb --view IMAGE:YAW ... -o OUT.glb [--decal MASK:VIEW ...] [--layers DIR]
  limber batch rig IN_DIR -o OUT_DIR [--config CONFIG.json] [--jobs N]
  limber completions bash|zsh|fish|elvish|powershell

`limber help COMMAND` (or `limber COMMAND --help`) explains each one.

Exit status: 0 ok, 2 bad input or usage, 3 I/O error, 4 malformed file, 130 cancelled, 1 any other failure.";

/// Limber's command line: rigs, model sheets and glTF files through
/// Limber's core.
#[derive(Debug, Parser)]
#[command(name = "limber", version = version(), after_help = AFTER_HELP, max_term_width = 100)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Info(info::Args),
    Convert(convert::Args),
    Rig(rig::Args),
    Animate(animate::Args),
    Transfer(transfer::Args),
    Sheet(sheet::Args),
    #[command(subcommand)]
    Batch(batch::Command),
    Completions(completions::Args),
}

fn run(command: Command) -> Result<(), Failure> {
    match command {
        Command::Info(args) => info::run(args),
        Command::Convert(args) => convert::run(args),
        Command::Rig(args) => rig::run(args),
        Command::Animate(args) => animate::run(args),
        Command::Transfer(args) => transfer::run(args),
        Command::Sheet(args) => sheet::run(args),
        Command::Batch(batch::Command::Rig(args)) => batch::run(args),
        Command::Completions(args) => completions::run(args, Cli::command()),
    }
}

/// A clap error as one line: its message and the usage of the command at
/// fault (`limber: error: MESSAGE (usage: ...; see 'limber ... --help')`).
fn usage_line(err: &clap::Error, args: &[String]) -> String {
    let text = err.render().to_string();
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    let first = lines
        .next()
        .unwrap_or("bad usage")
        .trim_start_matches("error:")
        .trim();
    let mut message = first.to_owned();
    // clap lists missing arguments on the lines after its first.
    let usage = text
        .lines()
        .map(str::trim)
        .find_map(|l| l.strip_prefix("Usage:").map(|u| u.trim().to_owned()))
        .or_else(|| usage_of(args));
    for line in lines {
        if line.starts_with("Usage:") || line.starts_with("For more information") {
            break;
        }
        if !line.starts_with("tip:") {
            message.push(' ');
            message.push_str(line);
        }
    }
    match usage {
        Some(u) => {
            let cmd: Vec<&str> = u
                .split_whitespace()
                .take_while(|w| !w.starts_with(['-', '<', '[']))
                .collect();
            format!("{message} (usage: {u}; see '{} --help')", cmd.join(" "))
        }
        None => message,
    }
}

/// The usage of the deepest subcommand named in `args` (clap leaves it out
/// of some errors, such as a bad value).
fn usage_of(args: &[String]) -> Option<String> {
    let mut cmd = Cli::command();
    for word in args {
        match cmd.find_subcommand(word) {
            Some(sub) => {
                let name = format!(
                    "{} {}",
                    cmd.get_bin_name().unwrap_or("limber"),
                    sub.get_name()
                );
                cmd = sub.clone().bin_name(name);
            }
            None if word.starts_with('-') => continue,
            None => continue,
        }
    }
    let usage = cmd.render_usage().to_string();
    Some(usage.trim().trim_start_matches("Usage:").trim().to_owned())
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            return match e.kind() {
                ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
                    let _ = e.print();
                    ExitCode::SUCCESS
                }
                ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                    let _ = e.print();
                    ExitCode::from(common::EXIT_USAGE)
                }
                _ => {
                    eprintln!("limber: error: {}", usage_line(&e, &argv));
                    ExitCode::from(common::EXIT_USAGE)
                }
            };
        }
    };
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("limber: error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("limber").chain(s.split_whitespace()))
    }

    #[test]
    fn the_command_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn parses_commands_and_rejects_bad_usage() {
        assert!(matches!(
            parse("info a.glb").map(|c| c.command),
            Ok(Command::Info(_))
        ));
        match parse("convert --output=b.glb a.glb").map(|c| c.command) {
            Ok(Command::Convert(a)) => {
                assert_eq!(a.output, std::path::PathBuf::from("b.glb"));
                assert_eq!(a.input, std::path::PathBuf::from("a.glb"));
            }
            other => panic!("{other:?}"),
        }
        // A video without camera.json has its camera estimated.
        assert!(matches!(
            parse("rig a.glb -o b.glb --video frames --segment median").map(|c| c.command),
            Ok(Command::Rig(_))
        ));
        match parse(
            "animate a.glb --video frames -o b.glb --camera c.json --masks m --fps 30 --seed 3 --report r.json --config c2.json",
        )
        .map(|c| c.command)
        {
            Ok(Command::Animate(a)) => {
                assert_eq!(a.input, std::path::PathBuf::from("a.glb"));
                assert_eq!(a.frames, std::path::PathBuf::from("frames"));
                assert_eq!(a.output, std::path::PathBuf::from("b.glb"));
                assert_eq!(a.camera, Some(std::path::PathBuf::from("c.json")));
                assert_eq!(a.masks, Some(std::path::PathBuf::from("m")));
                assert_eq!(a.fps, 30.0);
                assert_eq!(a.job.settings.seed, Some(3));
            }
            other => panic!("{other:?}"),
        }
        // Without camera.json the camera is estimated.
        assert!(matches!(
            parse("animate a.glb --video frames -o b.glb --segment median").map(|c| c.command),
            Ok(Command::Animate(_))
        ));
        for bad in [
            "",
            "rig",
            "animate a.glb -o b.glb",
            "animate a.glb --video frames",
            "animate --video frames -o b.glb",
            "animate a.glb --video frames -o b.glb --masks m --segment median",
            "animate a.glb --video frames -o b.glb --fps x",
            "rig a.glb",
            "info",
            "info a b",
            "convert a.glb",
            "convert a.glb -o",
            "info --frobnicate a",
            "batch",
            "batch frob in -o out",
            "batch rig in",
            "batch rig -o out",
            "batch rig in -o out --jobs 0",
            "batch rig in -o out --jobs x",
            "batch rig in -o out --seed -1",
            "rig a.glb -o b.glb --camera c.json",
            "rig a.glb -o b.glb --fps 30",
            "rig a.glb -o b.glb --segment median",
            "rig a.glb -o b.glb --video f --masks m --segment median",
            "rig a.glb -o b.glb --video-shaded",
            "rig a.glb -o b.glb --progress sometimes",
        ] {
            assert!(parse(bad).is_err(), "'{bad}' parsed");
        }
    }

    #[test]
    fn usage_errors_render_as_one_line_naming_the_usage() {
        let e = parse("info --frobnicate a").unwrap_err();
        let line = usage_line(&e, &[]);
        assert!(!line.contains('\n'), "{line}");
        assert!(line.contains("'--frobnicate'"), "{line}");
        assert!(line.contains("usage: limber info"), "{line}");
        let e = parse("rig a.glb -o b.glb --seed x").unwrap_err();
        let words: Vec<String> = ["rig", "a.glb"].map(String::from).to_vec();
        let line = usage_line(&e, &words);
        assert!(
            line.contains("invalid value 'x'") && line.contains("usage: limber rig"),
            "{line}"
        );
        let e = parse("rig").unwrap_err();
        let line = usage_line(&e, &[]);
        assert!(
            line.contains("<IN.glb>") && line.contains("--output"),
            "{line}"
        );
        assert!(line.ends_with("see 'limber rig --help')"), "{line}");
    }

    #[test]
    fn error_kinds_map_to_exit_codes() {
        use limber_core::Error;
        assert_eq!(Failure::from(Error::input("x")).code, 2);
        assert_eq!(Failure::from(Error::Io("x".into())).code, 3);
        assert_eq!(Failure::from(Error::format("x")).code, 4);
        assert_eq!(Failure::from(Error::Cancelled).code, 130);
        assert_eq!(Failure::from(Error::numerical("x")).code, 1);
    }
}
