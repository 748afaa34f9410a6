//! `denkf runtime`: where ONNX Runtime is found, and whether it loads.

use anyhow::Context;
use tensegrity_denkf::onnx;

#[derive(Debug, clap::Args)]
pub struct RuntimeArgs {
    /// Only locate the library; do not load it.
    #[arg(long)]
    pub locate_only: bool,
}

pub fn run(args: RuntimeArgs) -> anyhow::Result<()> {
    if args.locate_only {
        let location = onnx::locate_runtime().context("locating ONNX Runtime")?;
        println!("{} (from {:?})", location.path.display(), location.source);
        return Ok(());
    }
    let (location, _environment) = onnx::init_runtime().context("loading ONNX Runtime")?;
    println!(
        "ONNX Runtime loaded from {} (found via {:?})",
        location.path.display(),
        location.source
    );
    Ok(())
}
