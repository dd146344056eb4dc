//! The `neural-oc` binary: parses the command line and hands it to the library.

use clap::Parser;
use neural_oc::error::Error;

fn main() {
    let cli = neural_oc::cli::Cli::parse();
    if let Err(e) = neural_oc::cli::run(cli) {
        // The library's errors carry their context in their own message; printing the source
        // chain as well would repeat it ("No such file…: No such file…").
        if !matches!(e, Error::StdoutClosed) {
            eprintln!("error: {e}");
        }
        std::process::exit(e.exit_code());
    }
}
