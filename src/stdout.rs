//! Writing to standard output when its reader may go away (`neural-oc eval | head -1`).
//!
//! Rust ignores SIGPIPE, so a write to a closed pipe fails with `BrokenPipe`, and `println!`
//! panics on it. Commands print through [`line`] instead, which returns that failure as an
//! [`Error::Io`] on [`STANDARD_OUTPUT`]; [`is_closed`] recognises it, so that the CLI ends the
//! command quietly with status 0, as Unix tools do. Training logs through [`line`] too but keeps
//! training without its stdout log (see [`crate::train::ConsoleLog`]).

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// The path an [`Error::Io`] names when writing standard output failed.
pub const STANDARD_OUTPUT: &str = "<standard output>";

/// Writes `text` and a newline to stdout, and flushes it.
pub fn line(text: &str) -> Result<()> {
    write(format_args!("{text}\n"))
}

/// Writes `text` to stdout as it is, and flushes it.
pub fn text(text: &str) -> Result<()> {
    write(format_args!("{text}"))
}

/// Whether `error` is the reader of standard output having gone away (a `BrokenPipe` from
/// [`line`] or [`text`]).
pub fn is_closed(error: &Error) -> bool {
    matches!(
        error,
        Error::Io { path, source }
            if source.kind() == std::io::ErrorKind::BrokenPipe && path == Path::new(STANDARD_OUTPUT)
    )
}

fn write(args: std::fmt::Arguments) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(args)
        .and_then(|()| out.flush())
        .map_err(|e| Error::io(STANDARD_OUTPUT, e))
}
