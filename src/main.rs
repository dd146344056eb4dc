//! The `neural-oc` binary: parses the command line and hands it to the library.

use clap::Parser;

fn main() {
    let cli = neural_oc::cli::Cli::parse();
    if let Err(e) = neural_oc::cli::run(cli) {
        // A reader of stdout that went away (`… | head`) ends the command quietly. The library's
        // errors carry their context in their own message; printing the source chain as well
        // would repeat it ("No such file…: No such file…").
        if !neural_oc::stdout::is_closed(&e) {
            eprintln!("error: {e}");
        }
        std::process::exit(neural_oc::cli::exit_code(&e));
    }
}
