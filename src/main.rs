//! The `neural-oc` binary: parses the command line and hands it to the library.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let cli = neural_oc::cli::Cli::parse();
    neural_oc::cli::run(cli)?;
    Ok(())
}
