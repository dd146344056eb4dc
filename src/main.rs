//! The `neural-oc` binary: parses the command line and hands it to the library.

use clap::Parser;

fn main() {
    let cli = neural_oc::cli::Cli::parse();
    if let Err(e) = neural_oc::cli::run(cli).map_err(anyhow::Error::from) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
