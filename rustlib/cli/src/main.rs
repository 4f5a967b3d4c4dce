//! `limber`: glTF in, glTF out.
//!
//! Arguments are parsed with the standard library (no `clap`): the grammar is
//! small, and every subcommand is one variant of [`Command`], so the pipeline
//! subcommands (`rig`, `batch rig`, `sheet`) slot in as new variants with
//! their own `parse_*` function when their pipelines land. `batch rig` lives
//! in [`batch`] and reuses [`rig_one`], the body of `limber rig`.
//!
//! Exit status: 0 ok, 2 bad input or usage, 3 I/O error, 4 malformed file,
//! 130 cancelled, 1 any other failure.

mod batch;
mod sheet;

use std::path::{Path, PathBuf};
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
  rig IN.glb -o OUT.glb [--report REPORT.json] [--config CONFIG.json] [--seed N]
      [--mesh NAME] [--video DIR --camera CAMERA.json [--masks DIR] [--video-shaded]]
                              discover a skeleton and skin weights from the first
                              animated mesh's clips (rig from motion; --mesh picks
                              another mesh by name); OUT keeps
                              the mesh's vertices and gets the skin and one
                              skeletal clip per input clip. With --video, the
                              motion comes from DIR/frame_0000.png, ... seen by
                              the fixed camera in CAMERA.json (Blender world;
                              its fps, else 24, times the frames): masks are
                              the frames' alpha (or --masks DIR's mask_NNNN
                              files); --video-shaded says the frames are
                              normal-grey renders and fits their shading too.
                              The file's own clips are then ignored and IN.glb
                              may be a static mesh
  sheet BASE.glb --view IMAGE:YAW[:MASK] ... [--decal MASK:VIEW ...] -o OUT.glb
        [--report REPORT.json] [--config CONFIG.json] [--seed N] [--layers DIR]
                              refine a base mesh from a hand-drawn model sheet:
                              one --view per drawing (yaw in degrees, 0 = front,
                              90 = the character's left; alpha is the mask unless
                              MASK is given), --decal ties a coarse decal mask to
                              the VIEW-th --view (0-based); OUT gets the deformed
                              mesh with flat palette colours (COLOR_0) and the
                              decals as coloured points; --layers writes the
                              line / colour / decal renders of every view as PNGs
  batch rig IN_DIR -o OUT_DIR [--config CONFIG.json] [--seed N] [--jobs N]
                              rig every .glb/.gltf under IN_DIR (recursive,
                              sorted) to OUT_DIR/<relative path>.glb plus
                              OUT_DIR/<relative path>.report.json; inputs are
                              never modified, outputs are written atomically;
                              OUT_DIR/manifest.json records each asset (done or
                              failed, with its error) so a re-run skips assets
                              done with an unchanged input and config and
                              retries failed ones; --jobs N rigs N assets at
                              once (default 1; they share one rayon pool, so
                              more jobs mainly overlap the serial stages and
                              cost N times the memory); OUT_DIR must not be
                              IN_DIR or inside it; exit 1 if any asset failed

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
    Rig(RigArgs),
    BatchRig(batch::BatchArgs),
    Sheet(sheet::SheetArgs),
}

/// Arguments of `limber rig`.
#[derive(Debug, PartialEq)]
struct RigArgs {
    input: PathBuf,
    output: PathBuf,
    report: Option<PathBuf>,
    config: Option<PathBuf>,
    seed: Option<u64>,
    /// The mesh to rig (`--mesh`); the first animated one when `None`.
    mesh: Option<String>,
    video: Option<VideoArgs>,
}

/// The video source of `limber rig --video`.
#[derive(Debug, PartialEq)]
struct VideoArgs {
    frames: PathBuf,
    camera: PathBuf,
    masks: Option<PathBuf>,
    shaded: bool,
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
        "rig" => {
            let shaded = rest.iter().any(|a| a == "--video-shaded");
            let rest: Vec<String> = rest
                .iter()
                .filter(|a| *a != "--video-shaded")
                .cloned()
                .collect();
            let (positional, options) = split_options(
                &rest,
                &[
                    "-o", "--output", "--report", "--config", "--seed", "--video", "--camera",
                    "--masks", "--mesh",
                ],
            )?;
            let get = |names: &[&str]| {
                options
                    .iter()
                    .rev()
                    .find(|(k, _)| names.contains(&k.as_str()))
                    .map(|(_, v)| v.clone())
            };
            let output = get(&["-o", "--output"])
                .map(PathBuf::from)
                .ok_or_else(|| usage_error("rig needs -o OUT.glb"))?;
            let seed = parse_seed(get(&["--seed"]))?;
            let video = match (get(&["--video"]), get(&["--camera"])) {
                (Some(frames), Some(camera)) => Some(VideoArgs {
                    frames: frames.into(),
                    camera: camera.into(),
                    masks: get(&["--masks"]).map(PathBuf::from),
                    shaded,
                }),
                (None, None) if !shaded && get(&["--masks"]).is_none() => None,
                (Some(_), None) => {
                    return Err(usage_error(
                        "--video needs --camera CAMERA.json (the fixed camera that filmed it)",
                    ))
                }
                _ => {
                    return Err(usage_error(
                        "--camera, --masks and --video-shaded go with --video DIR",
                    ))
                }
            };
            match positional.as_slice() {
                [input] => Ok(Command::Rig(RigArgs {
                    input: input.into(),
                    output,
                    report: get(&["--report"]).map(PathBuf::from),
                    config: get(&["--config"]).map(PathBuf::from),
                    seed,
                    mesh: get(&["--mesh"]),
                    video,
                })),
                [] => Err(usage_error("rig needs an input IN.glb")),
                _ => Err(usage_error("rig takes exactly one input file")),
            }
        }
        "sheet" => sheet::parse(rest).map(Command::Sheet),
        "batch" => match rest.first().map(String::as_str) {
            Some("rig") => batch::parse(&rest[1..]).map(Command::BatchRig),
            Some(other) => Err(usage_error(format!("unknown batch command '{other}'"))),
            None => Err(usage_error(
                "batch needs a command: batch rig IN_DIR -o OUT_DIR",
            )),
        },
        other => Err(usage_error(format!("unknown command '{other}'"))),
    }
}

/// Parses `--seed N`.
fn parse_seed(value: Option<String>) -> Result<Option<u64>, Failure> {
    match value {
        Some(s) => Ok(Some(s.parse::<u64>().map_err(|_| {
            usage_error(format!("--seed needs a non-negative integer, got '{s}'"))
        })?)),
        None => Ok(None),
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
        Command::Rig(args) => rig(args)?,
        Command::BatchRig(args) => batch::run(args)?,
        Command::Sheet(args) => sheet::run(args)?,
    }
    Ok(())
}

/// Frames sampled per clip at most (evenly spaced over the clip's keys).
const RIG_MAX_FRAMES: usize = 60;

fn rig(args: RigArgs) -> Result<(), Failure> {
    for other in [Some(&args.output), args.report.as_ref()]
        .into_iter()
        .flatten()
    {
        if *other == args.input {
            return Err(usage_error(
                "rig never overwrites its input; give different output paths",
            ));
        }
    }
    let config = load_rig_config(args.config.as_deref(), args.seed)?;
    let warnings = rig_with(
        &args.input,
        &args.output,
        args.report.as_deref(),
        &config,
        args.mesh.as_deref(),
        args.video.as_ref(),
    )?;
    for w in &warnings {
        eprintln!("limber: warning: {w}");
    }
    Ok(())
}

/// The rig-from-motion settings: `--config` (or the defaults) with `--seed`
/// on top. A config that does not parse is the user's input at fault (exit 2).
fn load_rig_config(
    path: Option<&Path>,
    seed: Option<u64>,
) -> Result<limber_core::pipeline::rig_from_motion::Config, Error> {
    use limber_core::pipeline::rig_from_motion as rfm;
    let mut config: rfm::Config = match path {
        Some(path) => limber_core::io::read_json(path).map_err(|e| match e {
            Error::Format(m) => Error::Input(format!("bad --config: {m}")),
            other => other,
        })?,
        None => rfm::Config::default(),
    };
    if let Some(seed) = seed {
        config.seed = seed;
    }
    Ok(config)
}

/// Rigs one asset: reads `input`, discovers the skin from its first animated
/// mesh, writes `output` (and `report`, if given) atomically, and returns the
/// pipeline's warnings. Used by `limber rig` and by each asset of
/// `limber batch rig`.
fn rig_one(
    input: &Path,
    output: &Path,
    report_path: Option<&Path>,
    config: &limber_core::pipeline::rig_from_motion::Config,
) -> Result<Vec<String>, Error> {
    rig_with(input, output, report_path, config, None, None)
}

/// The video motion of `--video`: masks from the frames' alpha (or the mask
/// files), grey in display values when the frames are normal-grey renders.
fn video_motion(
    args: &VideoArgs,
    mesh: &limber_core::io::scene::MeshData,
) -> Result<limber_core::pipeline::rig_from_motion::Motion, Error> {
    use limber_core::io::images::{linear_to_srgb, read_frames_dir, MaskSource};
    use limber_core::pipeline::rig_from_motion::{Ground, Motion, MotionSource, VideoSource};
    let camera = limber_core::io::camera::read_camera(&args.camera)?;
    let frames = read_frames_dir(&args.frames, args.masks.as_deref())?;
    if frames.mask == MaskSource::Opaque {
        return Err(Error::input(format!(
            "the frames in {} have no alpha channel and no --masks were given; the video path needs a mask per frame",
            args.frames.display()
        )));
    }
    let masks = frames
        .frames
        .iter()
        .map(|f| f.chunks_exact(4).map(|p| p[3]).collect())
        .collect();
    let grey = args.shaded.then(|| {
        frames
            .frames
            .iter()
            .map(|f| {
                f.chunks_exact(4)
                    .map(|p| linear_to_srgb((p[0] + p[1] + p[2]) / 3.0))
                    .collect()
            })
            .collect()
    });
    Ok(Motion {
        name: args
            .frames
            .file_name()
            .map_or_else(|| "video".into(), |n| n.to_string_lossy().into_owned()),
        fps: camera.fps.unwrap_or(24.0) as f32,
        ground: Ground::Grounded,
        source: MotionSource::Video(VideoSource {
            camera,
            world_from_mesh: mesh.world_from_mesh,
            masks,
            grey,
        }),
    })
}

/// [`rig_one`], optionally with the motion from a video instead of the
/// file's clips.
fn rig_with(
    input: &Path,
    output: &Path,
    report_path: Option<&Path>,
    config: &limber_core::pipeline::rig_from_motion::Config,
    mesh: Option<&str>,
    video: Option<&VideoArgs>,
) -> Result<Vec<String>, Error> {
    use limber_core::pipeline::rig_from_motion::{self as rfm, gltf_io};
    let scene = gltf::read_path(input)?;
    let found = match video {
        None => gltf_io::input_from_scene(&scene, RIG_MAX_FRAMES, mesh)?,
        Some(v) => {
            let mut found = gltf_io::rest_from_scene(&scene, mesh)?;
            let mesh = scene
                .meshes
                .get(found.mesh_index)
                .ok_or_else(|| Error::input("the file has no mesh to rig"))?;
            found.input.motions.push(video_motion(v, mesh)?);
            found
        }
    };
    let job = limber_core::Job::new();
    let (out, report) = rfm::run(&found.input, config, &job)?;
    let result = gltf_io::output_scene(&scene, &found, &out)?;
    gltf::write_path(output, &result)?;
    let warnings = report.warnings.clone();
    if let Some(path) = report_path {
        let value = serde_json::json!({
            "input": input.display().to_string(),
            "output": output.display().to_string(),
            "joints": {
                "dense": report.dense_joints,
                "active_after_pruning": report.active_joints_after_pruning,
                "bones": report.bones,
            },
            "bone_names": out.bone_names,
            "clips": out.clips.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
            "sources": report.sources,
            "video_iou_final": report.video_iou_final,
            "fit_rmse_percent_diagonal": report.fit_rmse_percent_diagonal,
            "fit_mae_percent_diagonal": report.fit_mae_percent_diagonal,
            "timings_s": report.timings,
            "config": config,
            "report": report,
        });
        limber_core::io::write_json(path, &value)?;
    }
    Ok(warnings)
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
            "batch",
            "batch frob in -o out",
            "batch rig in",
            "batch rig -o out",
            "batch rig in -o out --jobs 0",
            "batch rig in -o out --jobs x",
            "batch rig in -o out --seed -1",
            "rig a.glb -o b.glb --video frames",
            "rig a.glb -o b.glb --camera c.json",
            "rig a.glb -o b.glb --video-shaded",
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
