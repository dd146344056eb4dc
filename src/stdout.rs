//! Writing to standard output when its reader may go away (`neural-oc eval | head -1`).
//!
//! Rust ignores SIGPIPE, so a write to a closed pipe fails with `BrokenPipe`, and `println!`
//! panics on it. Commands print through [`line`] instead, which turns that failure into
//! [`Error::StdoutClosed`]: the command ends quietly with status 0, as Unix tools do. Training
//! logs through [`line`] too but keeps training without its stdout log (see
//! [`crate::train::ConsoleLog`]).

use std::io::Write;

use crate::error::{Error, Result};

/// Writes `text` and a newline to stdout, and flushes it.
pub fn line(text: &str) -> Result<()> {
    write(format_args!("{text}\n"))
}

/// Writes `text` to stdout as it is, and flushes it.
pub fn text(text: &str) -> Result<()> {
    write(format_args!("{text}"))
}

fn write(args: std::fmt::Arguments) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(args)
        .and_then(|()| out.flush())
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::BrokenPipe => Error::StdoutClosed,
            _ => Error::io("<standard output>", e),
        })
}
