//! `limber`: glTF in, glTF out.
//!
//! Arguments are parsed with the standard library (no `clap`): the grammar is
//! small, and every subcommand is one variant of [`Command`], so the pipeline
//! subcommands (`rig`, `batch rig`, `sheet`) slot in as new variants with
//! their own `parse_*` function when their pipelines land.
//!
//! Exit status: 0 ok, 2 bad input or usage, 3 I/O error, 4 malformed file,
//! 130 cancelled, 1 any other failure.

use std::path::PathBuf;
use std::process::ExitCode;

use limber_core::io::gltf;
use limber_core::io::scene::{Channel, Scene};
use limber_core::Error;

const USAGE: &str = "\
usage: limber <command> [options]

commands:
  info FILE.glb               print a JSON summary of a glTF file
  convert IN.glb -o OUT.glb   read and re-write a glTF file through Limber's core
                              (.gltf output embeds its buffer)

options:
  -h, --help                  show this help
  -V, --version               show the version

exit status: 0 ok, 2 bad input or usage, 3 I/O error, 4 malformed file, 130 cancelled";

/// One parsed command line.
#[derive(Debug, PartialEq)]
enum Command {
    Help,
    Version,
    Info { input: PathBuf },
    Convert { input: PathBuf, output: PathBuf },
}

/// A failure with the exit status it maps to.
struct Failure {
    code: u8,
    message: String,
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let code = match e {
            Error::Input(_) => 2,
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

fn usage_error(msg: impl Into<String>) -> Failure {
    Failure {
        code: 2,
        message: format!("{}\n\n{USAGE}", msg.into()),
    }
}

fn parse(args: &[String]) -> Result<Command, Failure> {
    let Some(first) = args.first() else {
        return Err(usage_error("no command given"));
    };
    let rest = &args[1..];
    match first.as_str() {
        "-h" | "--help" | "help" => Ok(Command::Help),
        "-V" | "--version" => Ok(Command::Version),
        "info" => {
            let (positional, _) = split_options(rest, &[])?;
            match positional.as_slice() {
                [input] => Ok(Command::Info {
                    input: input.into(),
                }),
                [] => Err(usage_error("info needs a FILE.glb")),
                _ => Err(usage_error("info takes exactly one file")),
            }
        }
        "convert" => {
            let (positional, options) = split_options(rest, &["-o", "--output"])?;
            let output = options
                .into_iter()
                .find(|(k, _)| k == "-o" || k == "--output")
                .map(|(_, v)| PathBuf::from(v))
                .ok_or_else(|| usage_error("convert needs -o OUT.glb"))?;
            match positional.as_slice() {
                [input] => Ok(Command::Convert {
                    input: input.into(),
                    output,
                }),
                [] => Err(usage_error("convert needs an input IN.glb")),
                _ => Err(usage_error("convert takes exactly one input file")),
            }
        }
        other => Err(usage_error(format!("unknown command '{other}'"))),
    }
}

/// Positional arguments and `(option, value)` pairs.
type SplitArgs = (Vec<String>, Vec<(String, String)>);

/// Splits arguments into positionals and `(option, value)` pairs for the
/// options in `with_value`; any other `-x` is a usage error.
fn split_options(args: &[String], with_value: &[&str]) -> Result<SplitArgs, Failure> {
    let mut positional = Vec::new();
    let mut options = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if with_value.contains(&a.as_str()) {
            let v = it
                .next()
                .ok_or_else(|| usage_error(format!("{a} needs a value")))?;
            options.push((a.clone(), v.clone()));
        } else if a.starts_with('-') && a.len() > 1 {
            return Err(usage_error(format!("unknown option '{a}'")));
        } else {
            positional.push(a.clone());
        }
    }
    Ok((positional, options))
}

/// The JSON summary `limber info` prints.
fn summary(path: &std::path::Path, scene: &Scene) -> serde_json::Value {
    use serde_json::json;
    let meshes: Vec<_> = scene
        .meshes
        .iter()
        .map(|m| {
            json!({
                "name": m.name,
                "vertices": m.positions.len(),
                "triangles": m.triangles.len(),
                "morph_targets": m.morph_targets.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
                "skeleton": m.skin.as_ref().map(|s| s.skeleton),
                "normals": m.normals.is_some(),
                "uvs": m.uvs.is_some(),
                "colors": m.colors.is_some(),
            })
        })
        .collect();
    let skins: Vec<_> = scene
        .skeletons
        .iter()
        .map(|s| json!({"name": s.name, "joints": s.joint_names.len()}))
        .collect();
    let clips: Vec<_> = scene
        .clips
        .iter()
        .map(|c| {
            let duration = match (c.times.first(), c.times.last()) {
                (Some(a), Some(b)) => (b - a) as f64,
                _ => 0.0,
            };
            let morph = c
                .channels
                .iter()
                .filter(|ch| matches!(ch, Channel::MorphWeights { .. }))
                .count();
            json!({
                "name": c.name,
                "duration_s": duration,
                "keys": c.times.len(),
                "channels": c.channels.len(),
                "morph_channels": morph,
            })
        })
        .collect();
    let points: Vec<_> = scene
        .point_sets
        .iter()
        .map(|p| json!({"name": p.name, "points": p.positions.len(), "colors": p.colors.is_some()}))
        .collect();
    json!({
        "file": path.display().to_string(),
        "meshes": meshes,
        "skins": skins,
        "clips": clips,
        "point_sets": points,
    })
}

fn run(command: Command) -> Result<(), Failure> {
    match command {
        Command::Help => println!("{USAGE}"),
        Command::Version => println!("limber {}", env!("CARGO_PKG_VERSION")),
        Command::Info { input } => {
            let scene = gltf::read_path(&input)?;
            let text =
                serde_json::to_string_pretty(&summary(&input, &scene)).map_err(|e| Failure {
                    code: 1,
                    message: format!("cannot format the summary: {e}"),
                })?;
            println!("{text}");
        }
        Command::Convert { input, output } => {
            if input == output {
                return Err(usage_error(
                    "convert never overwrites its input; give a different -o path",
                ));
            }
            let scene = gltf::read_path(&input)?;
            gltf::write_path(&output, &scene)?;
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match parse(&args).and_then(run) {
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

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(str::to_owned).collect()
    }

    #[test]
    fn parses_commands_and_rejects_bad_usage() {
        assert_eq!(parse(&args("--version")).ok(), Some(Command::Version));
        assert_eq!(
            parse(&args("info a.glb")).ok(),
            Some(Command::Info {
                input: "a.glb".into()
            })
        );
        assert_eq!(
            parse(&args("convert a.glb -o b.glb")).ok(),
            Some(Command::Convert {
                input: "a.glb".into(),
                output: "b.glb".into()
            })
        );
        assert_eq!(
            parse(&args("convert --output b.glb a.glb")).ok(),
            Some(Command::Convert {
                input: "a.glb".into(),
                output: "b.glb".into()
            })
        );
        for bad in [
            "",
            "rig a.glb",
            "info",
            "info a b",
            "convert a.glb",
            "convert a.glb -o",
            "info --frobnicate a",
        ] {
            match parse(&args(bad)) {
                Err(f) => assert_eq!(f.code, 2, "{bad}"),
                Ok(c) => panic!("'{bad}' parsed as {c:?}"),
            }
        }
    }

    #[test]
    fn error_kinds_map_to_exit_codes() {
        assert_eq!(Failure::from(Error::input("x")).code, 2);
        assert_eq!(Failure::from(Error::Io("x".into())).code, 3);
        assert_eq!(Failure::from(Error::format("x")).code, 4);
        assert_eq!(Failure::from(Error::Cancelled).code, 130);
    }
}
