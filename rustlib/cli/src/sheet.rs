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

use limber_core::image::{linear_to_srgb, Image, Mask};
use limber_core::io::{gltf, images};
use limber_core::pipeline::model_sheet::{self as sheet, gltf_io, DecalMask, SheetView};
use limber_core::provider::dark_strokes::DarkStrokes;
use limber_core::Error;

use super::{parse_seed, split_options, usage_error, Failure};

/// One `--view` argument.
#[derive(Debug, PartialEq)]
pub struct ViewArg {
    pub image: PathBuf,
    pub yaw_deg: f64,
    pub mask: Option<PathBuf>,
}

/// One `--decal` argument.
#[derive(Debug, PartialEq)]
pub struct DecalArg {
    pub mask: PathBuf,
    pub view: usize,
}

/// Arguments of `limber sheet`.
#[derive(Debug, PartialEq)]
pub struct SheetArgs {
    pub base: PathBuf,
    pub views: Vec<ViewArg>,
    pub decals: Vec<DecalArg>,
    pub output: PathBuf,
    pub report: Option<PathBuf>,
    pub config: Option<PathBuf>,
    pub seed: Option<u64>,
    pub layers: Option<PathBuf>,
}

fn parse_view(text: &str) -> Result<ViewArg, Failure> {
    // IMAGE:YAW or IMAGE:YAW:MASK, split from the right.
    let bad = || {
        usage_error(format!(
            "--view needs IMAGE:YAW or IMAGE:YAW:MASK (yaw in degrees), got '{text}'"
        ))
    };
    let parts: Vec<&str> = text.rsplitn(3, ':').collect();
    let (image, yaw, mask) = match parts.as_slice() {
        [yaw, image] => (*image, *yaw, None),
        [last, middle, first] => {
            if middle.trim().parse::<f64>().is_ok() {
                (*first, *middle, Some(*last))
            } else {
                // A colon inside the image path: IMAGE:YAW with IMAGE = first:middle.
                return Ok(ViewArg {
                    image: PathBuf::from(format!("{first}:{middle}")),
                    yaw_deg: last.trim().parse::<f64>().map_err(|_| bad())?,
                    mask: None,
                });
            }
        }
        _ => return Err(bad()),
    };
    let yaw_deg = yaw.trim().parse::<f64>().map_err(|_| bad())?;
    if image.is_empty() || !yaw_deg.is_finite() {
        return Err(bad());
    }
    Ok(ViewArg {
        image: image.into(),
        yaw_deg,
        mask: mask.map(PathBuf::from),
    })
}

fn parse_decal(text: &str) -> Result<DecalArg, Failure> {
    let bad = || {
        usage_error(format!(
            "--decal needs MASK:VIEW (VIEW = 0-based --view index), got '{text}'"
        ))
    };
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

/// Parses the arguments after `sheet`.
pub fn parse(rest: &[String]) -> Result<SheetArgs, Failure> {
    let (positional, options) = split_options(
        rest,
        &[
            "-o", "--output", "--report", "--config", "--seed", "--view", "--decal", "--layers",
        ],
    )?;
    let last = |names: &[&str]| {
        options
            .iter()
            .rev()
            .find(|(k, _)| names.contains(&k.as_str()))
            .map(|(_, v)| v.clone())
    };
    let output = last(&["-o", "--output"])
        .map(PathBuf::from)
        .ok_or_else(|| usage_error("sheet needs -o OUT.glb"))?;
    let views = options
        .iter()
        .filter(|(k, _)| k == "--view")
        .map(|(_, v)| parse_view(v))
        .collect::<Result<Vec<_>, _>>()?;
    if views.is_empty() {
        return Err(usage_error("sheet needs at least one --view IMAGE:YAW"));
    }
    let decals = options
        .iter()
        .filter(|(k, _)| k == "--decal")
        .map(|(_, v)| parse_decal(v))
        .collect::<Result<Vec<_>, _>>()?;
    let base = match positional.as_slice() {
        [base] => PathBuf::from(base),
        [] => return Err(usage_error("sheet needs a base mesh BASE.glb")),
        _ => return Err(usage_error("sheet takes exactly one base mesh")),
    };
    Ok(SheetArgs {
        base,
        views,
        decals,
        output,
        report: last(&["--report"]).map(PathBuf::from),
        config: last(&["--config"]).map(PathBuf::from),
        seed: parse_seed(last(&["--seed"]))?,
        layers: last(&["--layers"]).map(PathBuf::from),
    })
}

/// A drawing file as an sRGB image (the pipeline's convention) and whether
/// it carried alpha.
fn read_drawing(path: &Path) -> Result<(Image, bool), Error> {
    let decoded = images::read_image(path)?;
    let data = decoded
        .rgba
        .chunks_exact(4)
        .map(|p| {
            [
                linear_to_srgb(p[0]),
                linear_to_srgb(p[1]),
                linear_to_srgb(p[2]),
                p[3],
            ]
        })
        .collect();
    Ok((
        Image::new(decoded.width as usize, decoded.height as usize, data)?,
        decoded.has_alpha,
    ))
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

fn load_views(args: &SheetArgs) -> Result<(Vec<SheetView>, Vec<DecalMask>), Error> {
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

fn load_config(path: Option<&Path>, seed: Option<u64>) -> Result<sheet::Config, Error> {
    let mut config: sheet::Config = match path {
        Some(path) => limber_core::io::read_json(path).map_err(|e| match e {
            Error::Format(m) => Error::Input(format!("bad --config: {m}")),
            other => other,
        })?,
        None => sheet::Config::default(),
    };
    if let Some(seed) = seed {
        config.seed = seed;
    }
    Ok(config)
}

/// Runs `limber sheet`.
pub fn run(args: SheetArgs) -> Result<(), Failure> {
    let inputs: Vec<&Path> = std::iter::once(args.base.as_path())
        .chain(args.views.iter().map(|v| v.image.as_path()))
        .chain(args.views.iter().filter_map(|v| v.mask.as_deref()))
        .chain(args.decals.iter().map(|d| d.mask.as_path()))
        .collect();
    for out in [Some(&args.output), args.report.as_ref()]
        .into_iter()
        .flatten()
    {
        if inputs.contains(&out.as_path()) {
            return Err(usage_error(
                "sheet never overwrites its inputs; give different output paths",
            ));
        }
    }
    let config = load_config(args.config.as_deref(), args.seed)?;
    let scene = gltf::read_path(&args.base)?;
    let base = gltf_io::base_from_scene(&scene)?;
    let (views, decals) = load_views(&args)?;
    let input = sheet::Input {
        mesh: base.mesh.clone(),
        vertex_colours: base.vertex_colours.clone(),
        views,
        decals,
    };
    let job = limber_core::Job::new();
    let lines = DarkStrokes::default();
    let (out, report) = sheet::run(&input, &config, &lines, &job)?;
    let result = gltf_io::output_scene(&base, &out)?;
    gltf::write_path(&args.output, &result)?;
    if let Some(dir) = &args.layers {
        sheet::write_layer_images(dir, &input, &out, &config)?;
    }
    for w in &report.warnings {
        eprintln!("limber: warning: {w}");
    }
    if let Some(path) = &args.report {
        let value = serde_json::json!({
            "base": args.base.display().to_string(),
            "output": output_name(&args.output),
            "views": args.views.iter().map(|v| serde_json::json!({
                "image": v.image.display().to_string(), "yaw_deg": v.yaw_deg,
            })).collect::<Vec<_>>(),
            "config": config,
            "report": report,
        });
        limber_core::io::write_json(path, &value)?;
    }
    Ok(())
}

fn output_name(path: &Path) -> String {
    path.display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn parses_views_decals_and_rejects_bad_usage() {
        let a = parse(&args(
            "base.glb --view front.png:0 --view side.png:90:side_mask.png --decal eyes.png:0 -o out.glb --seed 3",
        ))
        .ok()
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
        assert_eq!(a.seed, Some(3));
        // A colon inside a path.
        let v = parse_view("C:front.png:45").ok().unwrap();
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
        ] {
            assert!(parse(&args(bad)).is_err(), "{bad}");
        }
    }
}
