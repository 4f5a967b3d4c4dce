//! `limber convert IN.glb -o OUT.glb`: a glTF file read and written again
//! through Limber's core.

use std::path::PathBuf;

use limber_core::io::gltf;

use crate::common::{usage_error, Failure};

/// Read a glTF file and write it again through Limber's core (.gltf output
/// embeds its buffer).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The glTF file to read (.glb or .gltf).
    #[arg(value_name = "IN.glb")]
    pub input: PathBuf,
    /// Where to write (.glb, or .gltf for JSON with an embedded buffer).
    #[arg(short, long, value_name = "OUT.glb")]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<(), Failure> {
    if args.input == args.output {
        return Err(usage_error(
            "convert never overwrites its input; give a different -o path",
        ));
    }
    let scene = gltf::read_path(&args.input)?;
    gltf::write_path(&args.output, &scene)?;
    Ok(())
}
