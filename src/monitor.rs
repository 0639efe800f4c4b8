//! Progress and cancellation as the library sees them. Long loops (the tile
//! loop, grid building) report steps through a [`Progress`] and ask
//! [`cancelled`] whether to stop; warnings go through [`warn`]. What that
//! looks like is the application's choice: it installs a [`Monitor`] once
//! (`amrcast` draws terminal bars and maps Ctrl-C to cancellation, see
//! `app::progress`). Without one, nothing is drawn, nothing is cancelled and
//! warnings go to stderr.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// One progress bar of a known number of steps.
pub trait Bar: Send + Sync {
    /// One step done.
    fn inc(&self);
    /// The work is over (the bar may be removed from the screen).
    fn finish(&self);
}

/// What the application does with progress, cancellation and warnings.
pub trait Monitor: Send + Sync {
    /// A bar over `total` steps labelled `what`; `None` draws nothing.
    fn bar(&self, total: u64, what: &str) -> Option<Box<dyn Bar>>;
    /// Whether the run should stop as soon as it can (the caller discards
    /// the partial result).
    fn cancelled(&self) -> bool;
    /// Shows a warning without breaking a bar on the screen.
    fn warn(&self, message: &str) {
        eprintln!("amrcast: warning: {message}");
    }
}

static MONITOR: OnceLock<Box<dyn Monitor>> = OnceLock::new();

/// Installs the process's monitor; `false` (and nothing changes) when one is
/// installed already.
pub fn install(monitor: Box<dyn Monitor>) -> bool {
    MONITOR.set(monitor).is_ok()
}

/// Whether the installed monitor asks to stop (false without one).
pub fn cancelled() -> bool {
    MONITOR.get().is_some_and(|m| m.cancelled())
}

/// What a long loop (a reader, grid building) ends with when the monitor
/// asks it to stop part-way: the caller drops what it made and says what
/// was stopped (`source::load`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cancelled;

impl std::fmt::Display for Cancelled {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped part-way, as asked")
    }
}

impl std::error::Error for Cancelled {}

/// `Err(Cancelled)` once the installed monitor asks to stop ([`cancelled`]),
/// for long loops to call between steps.
pub fn check() -> anyhow::Result<()> {
    if cancelled() {
        return Err(anyhow::Error::new(Cancelled));
    }
    Ok(())
}

/// Shows a warning through the installed monitor (stderr without one).
pub fn warn(message: &str) {
    if MUTED.load(Ordering::Relaxed) {
        return;
    }
    match MONITOR.get() {
        Some(m) => m.warn(message),
        None => eprintln!("amrcast: warning: {message}"),
    }
}

/// A note (`amrcast: note: …` on stderr): something a user may want to
/// know that is not wrong, such as a USD stage's parts amrcast passes over.
pub fn note(message: &str) {
    if !MUTED.load(Ordering::Relaxed) {
        eprintln!("amrcast: note: {message}");
    }
}

static MUTED: AtomicBool = AtomicBool::new(false);

/// Drops this process's warnings and notes while `on`. For the ranks of an
/// MPI job other than the first while they read the scene: the first reads
/// the same and says it once (errors still come from every rank).
pub fn mute(on: bool) {
    MUTED.store(on, Ordering::Relaxed);
}

/// A progress bar, drawn by the installed monitor when wanted.
pub struct Progress(Option<Box<dyn Bar>>);

impl Progress {
    /// A bar over `total` steps, shown only if `wanted` and the monitor
    /// draws one.
    pub fn new(wanted: bool, total: u64, what: &str) -> Progress {
        Progress(MONITOR.get().filter(|_| wanted).and_then(|m| m.bar(total, what)))
    }

    /// One step done.
    pub fn inc(&self) {
        if let Some(b) = &self.0 {
            b.inc();
        }
    }

    /// The work is over.
    pub fn finish(&self) {
        if let Some(b) = &self.0 {
            b.finish();
        }
    }
}
