//! `limber convert IN.glb -o OUT.glb`: a glTF file read and written again
//! through Limber's core.

use std::path::PathBuf;

use limber_core::io::gltf;
use limber_core::io::gltf_edit::Source;

use crate::common::{check_input_file, check_outputs, Failure, ReadArgs};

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
    #[command(flatten)]
    pub read: ReadArgs,
}

/// The output is the input file itself, re-encoded: every material,
/// texture, image, attribute, node and extension Limber understands comes
/// back (images and buffers embedded), with what glTF requires normalised
/// (see `limber_core::io::gltf_edit`).
pub fn run(args: Args) -> Result<(), Failure> {
    check_input_file(&args.input)?;
    check_outputs(&[&args.input], &[&args.output], "convert")?;
    let source = Source::read(&args.input, &args.read.options())?;
    let (bytes, warnings) = gltf::encode_edit(&args.output, source.edit())?;
    limber_core::io::write_atomic(&args.output, &bytes)?;
    for w in warnings {
        eprintln!("limber: warning: {w}");
    }
    Ok(())
}
