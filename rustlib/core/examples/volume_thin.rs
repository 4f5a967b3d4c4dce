//! Thins a raw `u8` occupancy grid with `limber_core::volume::thin_lee`, for
//! the comparison against scikit-image in `tests/test_thinning_vs_skimage.py`.
//!
//! Usage:
//!   volume_thin IN.raw NX NY NZ OUT.raw            thin (Lee 1994)
//!   volume_thin --smooth SIGMA IN.raw NX NY NZ OUT.raw
//!                                                  Gaussian smooth + binarise at 0.5 only
//!   volume_thin --thin2d IN.raw W H OUT.raw       2D skeletonize (skimage's default 2D method)
//!
//! Grids are x fastest (a C-ordered numpy array of shape (NZ, NY, NX));
//! images are row-major (shape (H, W)). Values are 0 or 1.

use std::process::ExitCode;

use limber_core::image::{thin_zhang, Mask};
use limber_core::volume::{smooth_and_binarize, thin_lee, GaussianConfig, VoxelGrid};
use limber_core::Job;

fn parse(arg: &str, what: &str) -> Result<usize, String> {
    arg.parse()
        .map_err(|_| format!("{what} must be a positive integer, got {arg:?}"))
}

fn run(args: &[String]) -> Result<(), String> {
    let usage =
        "usage: volume_thin [--smooth SIGMA] IN.raw NX NY NZ OUT.raw | --thin2d IN.raw W H OUT.raw";
    if args.first().map(String::as_str) == Some("--thin2d") {
        let [_, input, w, h, output] = args else {
            return Err(usage.into());
        };
        let (w, h) = (parse(w, "W")?, parse(h, "H")?);
        let data = std::fs::read(input).map_err(|e| format!("{input}: {e}"))?;
        let mask = Mask::new(w, h, data).map_err(|e| e.to_string())?;
        let skel = thin_zhang(&mask).map_err(|e| e.to_string())?;
        return std::fs::write(output, &skel.data).map_err(|e| format!("{output}: {e}"));
    }
    let (sigma, rest) = match args.first().map(String::as_str) {
        Some("--smooth") => {
            let s: f32 = args
                .get(1)
                .ok_or(usage)?
                .parse()
                .map_err(|_| "SIGMA must be a number".to_string())?;
            (Some(s), &args[2..])
        }
        _ => (None, args),
    };
    let [input, nx, ny, nz, output] = rest else {
        return Err(usage.into());
    };
    let dims = [parse(nx, "NX")?, parse(ny, "NY")?, parse(nz, "NZ")?];
    let data = std::fs::read(input).map_err(|e| format!("{input}: {e}"))?;
    let grid = VoxelGrid::new(dims, glam::Vec3::ZERO, 1.0, data).map_err(|e| e.to_string())?;
    let job = Job::new();
    let out = match sigma {
        Some(sigma) => {
            let cfg = GaussianConfig {
                sigma_voxels: sigma,
                ..Default::default()
            };
            smooth_and_binarize(&grid, &cfg, &job)
        }
        None => thin_lee(&grid, &job),
    }
    .map_err(|e| e.to_string())?;
    std::fs::write(output, &out.data).map_err(|e| format!("{output}: {e}"))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("volume_thin: {e}");
            ExitCode::FAILURE
        }
    }
}
