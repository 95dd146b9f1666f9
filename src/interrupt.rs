//! SIGINT/SIGTERM handling. The handler only sets a flag; long loops call [`check`] and unwind with
//! [`Error::Interrupted`], so that every temporary output and scratch file is removed by its `Drop`.

use crate::{Error, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Once;

static INTERRUPTED: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

/// Installs the handler once per process (binaries call this first thing).
pub fn install() {
    INSTALL.call_once(|| {
        // If a handler cannot be installed (e.g. another one exists), Ctrl-C falls back to the
        // default action; scratch files are then left behind, which we report instead of hiding.
        if let Err(e) = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)) {
            eprintln!("warning: cannot install the Ctrl-C handler ({e}); an interrupt may leave scratch files");
        }
    });
}

/// Returns `Err(Interrupted)` once a signal has arrived.
pub fn check() -> Result<()> {
    if INTERRUPTED.load(Ordering::Relaxed) {
        Err(Error::Interrupted)
    } else {
        Ok(())
    }
}
