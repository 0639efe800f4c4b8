//! Ctrl-C (SIGINT) as a request to stop cleanly: `amrcast render` installs
//! the handler, the frame loop ([`crate::app::sequence::run`]) checks
//! [`requested`] between frames and the render loop once per row band, the
//! frame in progress is dropped (its temporary file removed) and the run
//! ends with [`Interrupted`], which `main` turns into exit code 130 and a
//! message saying how many frames are complete and how to resume.
//!
//! A second Ctrl-C ends the process at once (exit code 130); frames are
//! written to temporary names and renamed, so even then no half frame is
//! left under a frame's name, and a rerun removes the temporary file.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// Exit code of a run stopped by SIGINT (128 + 2, as shells report it).
pub const EXIT_CODE: u8 = 130;

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

static INSTALLED: OnceLock<()> = OnceLock::new();

fn flag() -> &'static Arc<AtomicBool> {
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Installs the SIGINT handler (once; later calls do nothing).
pub fn install() -> anyhow::Result<()> {
    if INSTALLED.get().is_some() {
        return Ok(());
    }
    let flag = flag();
    use signal_hook::consts::SIGINT;
    // The conditional shutdown must be registered first: it sees the flag
    // still false on the first Ctrl-C and true on the second.
    signal_hook::flag::register_conditional_shutdown(SIGINT, EXIT_CODE as i32, flag.clone())
        .map_err(|e| anyhow::anyhow!("cannot install the SIGINT handler: {e}"))?;
    signal_hook::flag::register(SIGINT, flag.clone())
        .map_err(|e| anyhow::anyhow!("cannot install the SIGINT handler: {e}"))?;
    let _ = INSTALLED.set(());
    Ok(())
}

/// Whether SIGINT arrived since [`install`], or [`request`] was called.
pub fn requested() -> bool {
    FLAG.get().is_some_and(|f| f.load(Ordering::Relaxed))
}

/// Asks the render in progress to stop, as Ctrl-C does, for hosts that
/// handle the signal themselves (the Python package checks Python's signal
/// handlers while a render runs on another thread and calls this).
pub fn request() {
    flag().store(true, Ordering::Relaxed);
}

/// Withdraws a stop request, so that a host process that lives on (a
/// Python session) can render again.
pub fn clear() {
    flag().store(false, Ordering::Relaxed);
}

/// The error a run stopped by SIGINT ends with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Interrupted {
    /// Frames completed by this run.
    pub completed: usize,
    /// Frames this run was asked to render (already complete ones excluded).
    pub total: usize,
    /// Frames that were complete before the run (skipped).
    pub skipped: usize,
    /// The command line to rerun.
    pub resume: String,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "interrupted: {} of {} frames completed{}; the frame in progress was discarded. \
             Resume with `{}` (complete frames are skipped)",
            self.completed,
            self.total,
            if self.skipped > 0 { format!(" ({} were complete before)", self.skipped) } else { String::new() },
            self.resume
        )
    }
}

impl std::error::Error for Interrupted {}
