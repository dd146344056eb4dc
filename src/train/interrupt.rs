//! Stopping a training cleanly on SIGINT (Ctrl-C) or SIGTERM.
//!
//! The first signal only sets a flag; the training loop looks at it after each iteration,
//! commits a checkpoint and returns [`crate::error::Error::Interrupted`] (exit status 130). A
//! second signal while the flag is set exits at once with status 130, for a user who does not
//! want to wait for the checkpoint: the previous committed one is intact either way.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::flag;

use crate::error::{Error, Result};

/// A flag raised by SIGINT or SIGTERM.
#[derive(Debug, Clone, Default)]
pub struct Interrupt {
    raised: Arc<AtomicBool>,
}

impl Interrupt {
    /// A flag that nothing raises but [`Interrupt::raise`] (for library use and tests).
    pub fn new() -> Self {
        Self::default()
    }

    /// Installs the handlers of SIGINT and SIGTERM for this process and returns their flag.
    pub fn install() -> Result<Self> {
        let this = Self::new();
        for signal in [SIGINT, SIGTERM] {
            // Order matters: the conditional exit sees the flag as the previous signal left it.
            flag::register_conditional_shutdown(signal, 130, Arc::clone(&this.raised))
                .and_then(|_| flag::register(signal, Arc::clone(&this.raised)))
                .map_err(|e| Error::Invalid(format!("cannot install the signal handler: {e}")))?;
        }
        Ok(this)
    }

    /// Whether a signal has arrived.
    pub fn is_raised(&self) -> bool {
        self.raised.load(Ordering::SeqCst)
    }

    /// Raises the flag as a signal would.
    pub fn raise(&self) {
        self.raised.store(true, Ordering::SeqCst);
    }
}
