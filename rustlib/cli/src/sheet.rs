//! `limber sheet`: a base mesh refined from a hand-drawn model sheet.
//!
//! `limber sheet BASE.glb --view IMAGE:YAW[:MASK] ... [--decal MASK:VIEW ...]
//! -o OUT.glb [--report REPORT.json] [--config CONFIG.json] [--seed N]
//! [--layers DIR]`
//!
//! Each `--view` is a drawing, its yaw in degrees (DESIGN.md section 3) and
//! optionally a separate mask file; without one the drawing's alpha is the
//! mask. `--decal MASK:VIEW` ties a coarse decal mask to the VIEW-th
//! `--view` (0-based). Paths are split at their last colons, so they may
//! contain colons themselves.

use std::path::{Path, PathBuf};

use limber_core::image::{Image, Mask};
use limber_core::io::gltf_edit::Source;
use limber_core::io::{gltf, images};
use limber_core::pipeline::model_sheet::{self as sheet, gltf_io, DecalMask, SheetView};
use limber_core::provider::dark_strokes::DarkStrokes;
use limber_core::{Error, Job};

use crate::common::{
    check_input_file, check_outputs, load_config, print_warnings, Failure, JobArgs,
};
use crate::progress::{run_job, Phase, Phases};

/// One `--view` argument.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewArg {
    pub image: PathBuf,
    pub yaw_deg: f64,
    pub mask: Option<PathBuf>,
}

/// One `--decal` argument.
#[derive(Debug, Clone, PartialEq)]
pub struct DecalArg {
    pub mask: PathBuf,
    pub view: usize,
}

/// Refine a base mesh from a hand-drawn model sheet. OUT gets the deformed
/// mesh with flat palette colours (COLOR_0) and the decals as coloured
/// points.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The base mesh (.glb or .gltf; facing -Y in Blender, +Z in glTF).
    #[arg(value_name = "BASE.glb")]
    pub base: PathBuf,
    /// A drawing and its yaw in degrees (0 = front, 90 = the character's
    /// left); its alpha is the mask unless MASK is given. Repeat per drawing.
    #[arg(long = "view", value_name = "IMAGE:YAW[:MASK]", required = true, value_parser = parse_view)]
    pub views: Vec<ViewArg>,
    /// A coarse decal mask drawn over the VIEW-th --view (0-based).
    #[arg(long = "decal", value_name = "MASK:VIEW", value_parser = parse_decal)]
    pub decals: Vec<DecalArg>,
    /// Where to write the refined mesh.
    #[arg(short, long, value_name = "OUT.glb")]
    pub output: PathBuf,
    /// Also write the line / colour / decal renders of every view as PNGs.
    #[arg(long, value_name = "DIR")]
    pub layers: Option<PathBuf>,
    #[command(flatten)]
    pub job: JobArgs,
}

/// Rough shares of a sheet's run time by stage, for the overall fraction.
pub const PHASES: Phases = Phases(&[
    Phase {
        weight: 2.0,
        prefixes: &["reading"],
    },
    Phase {
        weight: 10.0,
        prefixes: &["decompos"],
    },
    Phase {
        weight: 1.0,
        prefixes: &["repairing"],
    },
    Phase {
        weight: 15.0,
        prefixes: &["fitting the views", "model sheet: cameras"],
    },
    Phase {
        weight: 30.0,
        prefixes: &["deforming", "model sheet: deform"],
    },
    Phase {
        weight: 30.0,
        prefixes: &[
            "fitting the per-pixel rays",
            "model sheet: deformable camera rays",
        ],
    },
    Phase {
        weight: 5.0,
        prefixes: &["colouring"],
    },
    Phase {
        weight: 5.0,
        prefixes: &["lifting the decals"],
    },
    Phase {
        weight: 2.0,
        prefixes: &["writing"],
    },
]);

/// Parses IMAGE:YAW or IMAGE:YAW:MASK, split from the right so paths may
/// hold colons.
fn parse_view(text: &str) -> Result<ViewArg, String> {
    let bad = || format!("expected IMAGE:YAW or IMAGE:YAW:MASK (yaw in degrees), got '{text}'");
    let parts: Vec<&str> = text.rsplitn(3, ':').collect();
    let (image, yaw, mask) = match parts.as_slice() {
        [yaw, image] => (*image, *yaw, None),
        [last, middle, first] => {
            if middle.trim().parse::<f64>().is_ok() {
                (*first, *middle, Some(*last))
            } else {
                // A colon inside the image path: IMAGE:YAW with IMAGE = first:middle.
                let yaw_deg = last.trim().parse::<f64>().map_err(|_| bad())?;
                if !yaw_deg.is_finite() {
                    return Err(bad());
                }
                return Ok(ViewArg {
                    image: PathBuf::from(format!("{first}:{middle}")),
                    yaw_deg,
                    mask: None,
                });
            }
        }
        _ => return Err(bad()),
    };
    let yaw_deg = yaw.trim().parse::<f64>().map_err(|_| bad())?;
    if image.is_empty() || !yaw_deg.is_finite() || mask.is_some_and(str::is_empty) {
        return Err(bad());
    }
    Ok(ViewArg {
        image: image.into(),
        yaw_deg,
        mask: mask.map(PathBuf::from),
    })
}

/// Parses MASK:VIEW.
fn parse_decal(text: &str) -> Result<DecalArg, String> {
    let bad = || format!("expected MASK:VIEW (VIEW = 0-based --view index), got '{text}'");
    let (mask, view) = text.rsplit_once(':').ok_or_else(bad)?;
    let view = view.trim().parse::<usize>().map_err(|_| bad())?;
    if mask.is_empty() {
        return Err(bad());
    }
    Ok(DecalArg {
        mask: mask.into(),
        view,
    })
}

/// A drawing file as an sRGB image (the pipeline's convention) and whether
/// it carried alpha.
fn read_drawing(path: &Path) -> Result<(Image, bool), Error> {
    let decoded = images::read_image(path)?;
    Ok((decoded.to_srgb()?, decoded.has_alpha))
}

/// A mask file: alpha > 0.5 where the file has transparent pixels, else
/// (no alpha, or alpha opaque everywhere, as in a white-on-black mask)
/// luminance > 0.5.
fn read_mask(path: &Path) -> Result<Mask, Error> {
    let (image, has_alpha) = read_drawing(path)?;
    let use_alpha = has_alpha && image.data.iter().any(|p| p[3] < 0.5);
    let data = image
        .data
        .iter()
        .map(|p| {
            let on = if use_alpha {
                p[3] > 0.5
            } else {
                0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2] > 0.5
            };
            on as u8
        })
        .collect();
    Mask::new(image.width, image.height, data)
}

fn load_views(args: &Args) -> Result<(Vec<SheetView>, Vec<DecalMask>), Error> {
    let mut views = Vec::with_capacity(args.views.len());
    for v in &args.views {
        let (image, has_alpha) = read_drawing(&v.image)?;
        let mask = match &v.mask {
            Some(path) => read_mask(path)?,
            None if has_alpha => image.alpha_mask(0.5),
            None => {
                return Err(Error::input(format!(
                "{}: the drawing has no alpha channel to use as its mask; save it as an RGBA PNG \
                     with a transparent background or give the mask as IMAGE:YAW:MASK",
                v.image.display()
            )))
            }
        };
        views.push(SheetView {
            image,
            mask,
            yaw_deg: v.yaw_deg,
        });
    }
    let decals = args
        .decals
        .iter()
        .map(|d| {
            Ok(DecalMask {
                view: d.view,
                mask: read_mask(&d.mask)?,
            })
        })
        .collect::<Result<Vec<_>, Error>>()?;
    Ok((views, decals))
}

/// Runs `limber sheet`.
pub fn run(args: Args) -> Result<(), Failure> {
    // Every setting, input and output is checked before the work starts.
    let inputs: Vec<&Path> = std::iter::once(args.base.as_path())
        .chain(args.views.iter().map(|v| v.image.as_path()))
        .chain(args.views.iter().filter_map(|v| v.mask.as_deref()))
        .chain(args.decals.iter().map(|d| d.mask.as_path()))
        .collect();
    for input in &inputs {
        check_input_file(input)?;
    }
    let mut outputs = vec![args.output.as_path()];
    outputs.extend(args.job.report.as_deref());
    check_outputs(&inputs, &outputs, "sheet")?;
    if let Some(layers) = &args.layers {
        match layers.parent() {
            Some(p) if !p.as_os_str().is_empty() && !p.is_dir() => {
                return Err(Error::io(layers, "its parent folder does not exist").into())
            }
            _ => {}
        }
        if layers.exists() && !layers.is_dir() {
            return Err(Error::io(layers, "is not a folder").into());
        }
    }
    let config: sheet::Config = load_config(&args.job.settings)?;
    config.validate()?;
    let warnings = run_job(&args.job.progress, &PHASES, |job| {
        run_sheet(&args, &config, job).map_err(Failure::from)
    })?;
    print_warnings(&args.job.progress, &warnings);
    Ok(())
}

fn run_sheet(args: &Args, config: &sheet::Config, job: &Job) -> Result<Vec<String>, Error> {
    job.stage("reading the inputs");
    let source = Source::read(&args.base, &args.job.read.options())?;
    let base = gltf_io::base_from_scene(source.scene())?;
    let (views, decals) = load_views(args)?;
    let input = sheet::Input {
        mesh: base.mesh.clone(),
        vertex_colours: base.vertex_colours.clone(),
        views,
        decals,
    };
    let lines = DarkStrokes::default();
    let (out, report) = sheet::run(&input, config, &lines, job)?;
    job.stage("writing the output");
    let edits = gltf_io::sheet_edits(&base, &out)?;
    let mut edit = source.edit();
    gltf_io::apply_sheet_edits(&mut edit, &edits)?;
    let (bytes, carried) = gltf::encode_edit(&args.output, edit)?;
    let mut warnings = report.warnings.clone();
    warnings.extend(carried);
    let mut files: Vec<(&Path, Vec<u8>)> = vec![(args.output.as_path(), bytes)];
    if let Some(path) = &args.job.report {
        let value = serde_json::json!({
            "base": args.base.display().to_string(),
            "output": output_name(&args.output),
            "views": args.views.iter().map(|v| serde_json::json!({
                "image": v.image.display().to_string(), "yaw_deg": v.yaw_deg,
            })).collect::<Vec<_>>(),
            "warnings": warnings,
            "config": config,
            "report": report,
        });
        files.push((path.as_path(), limber_core::io::json_bytes(path, &value)?));
    }
    let refs: Vec<(&Path, &[u8])> = files.iter().map(|(p, b)| (*p, b.as_slice())).collect();
    limber_core::io::write_all_atomic(&refs)?;
    if let Some(dir) = &args.layers {
        sheet::write_layer_images(dir, &input, &out, config)?;
    }
    Ok(warnings)
}

fn output_name(path: &Path) -> String {
    path.display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Wrap {
        #[command(flatten)]
        args: Args,
    }

    fn parse(s: &str) -> Result<Args, clap::Error> {
        Wrap::try_parse_from(std::iter::once("sheet").chain(s.split_whitespace())).map(|w| w.args)
    }

    #[test]
    fn parses_views_decals_and_rejects_bad_usage() {
        let a = parse(
            "base.glb --view front.png:0 --view side.png:90:side_mask.png --decal eyes.png:0 -o out.glb --seed 3",
        )
        .unwrap();
        assert_eq!(a.base, PathBuf::from("base.glb"));
        assert_eq!(a.views.len(), 2);
        assert_eq!(
            a.views[0],
            ViewArg {
                image: "front.png".into(),
                yaw_deg: 0.0,
                mask: None
            }
        );
        assert_eq!(a.views[1].mask, Some(PathBuf::from("side_mask.png")));
        assert_eq!(
            a.decals,
            vec![DecalArg {
                mask: "eyes.png".into(),
                view: 0
            }]
        );
        assert_eq!(a.job.settings.seed, Some(3));
        // A colon inside a path.
        let v = parse_view("C:front.png:45").unwrap();
        assert_eq!(v.image, PathBuf::from("C:front.png"));
        assert_eq!(v.yaw_deg, 45.0);
        for bad in [
            "base.glb -o out.glb",
            "base.glb --view front.png -o out.glb",
            "base.glb --view front.png:abc -o out.glb",
            "base.glb --view front.png:0",
            "--view front.png:0 -o out.glb",
            "base.glb --view a.png:0 --decal eyes.png -o out.glb",
            "base.glb --view a.png:0 --decal eyes.png:x -o out.glb",
            "base.glb --view a.png:inf -o out.glb",
        ] {
            assert!(parse(bad).is_err(), "{bad}");
        }
    }
}
