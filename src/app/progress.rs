//! The terminal side of [`crate::monitor`]: progress bars with ETA on a
//! terminal (nothing at all in CI and logs), Ctrl-C as cancellation
//! ([`super::interrupt`]), and warnings printed above the bars instead of
//! onto their line. [`Lines`] is the same for a program that runs amrcast
//! and reads its stderr (`render --progress-lines`, the Blender engine).

use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use crate::monitor::{Bar, Monitor};

/// The `amrcast` command's monitor.
pub struct Terminal {
    bars: MultiProgress,
}

impl Terminal {
    /// Installs the terminal monitor for this process (once).
    pub fn install() {
        crate::monitor::install(Box::new(Terminal { bars: MultiProgress::new() }));
    }
}

struct IndicatifBar(ProgressBar);

impl Bar for IndicatifBar {
    fn inc(&self) {
        self.0.inc(1);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl Monitor for Terminal {
    fn bar(&self, total: u64, what: &str) -> Option<Box<dyn Bar>> {
        if !std::io::stderr().is_terminal() {
            return None;
        }
        let bar = self.bars.add(ProgressBar::new(total));
        bar.set_style(
            ProgressStyle::with_template("{msg:>16} [{bar:32}] {pos}/{len} {elapsed_precise} ETA {eta}")
                .expect("static template")
                .progress_chars("=> "),
        );
        bar.set_message(what.to_string());
        Some(Box::new(IndicatifBar(bar)))
    }

    fn cancelled(&self) -> bool {
        super::interrupt::requested()
    }

    fn warn(&self, message: &str) {
        self.bars.suspend(|| eprintln!("amrcast: warning: {message}"));
    }
}

/// Progress as lines on stderr, whether or not it is a terminal:
/// `amrcast: progress WHAT POS/TOTAL` each time a bar passes another
/// percent, and `amrcast: progress WHAT done` when it ends. Cancellation and
/// warnings as [`Terminal`].
pub struct Lines;

impl Lines {
    /// Installs the line monitor for this process (once).
    pub fn install() {
        crate::monitor::install(Box::new(Lines));
    }
}

struct LineBar {
    what: String,
    total: u64,
    pos: AtomicU64,
    /// The last percent printed (+1, so that 0 % prints too).
    printed: AtomicU64,
}

impl Bar for LineBar {
    fn inc(&self) {
        let pos = self.pos.fetch_add(1, Ordering::Relaxed) + 1;
        let pct = pos * 100 / self.total.max(1) + 1;
        // Rows finish on many threads: one line per percent, by whichever
        // thread gets there first.
        if self.printed.fetch_max(pct, Ordering::Relaxed) < pct {
            eprintln!("amrcast: progress {} {pos}/{}", self.what, self.total);
        }
    }
    fn finish(&self) {
        eprintln!("amrcast: progress {} done", self.what);
    }
}

impl Monitor for Lines {
    fn bar(&self, total: u64, what: &str) -> Option<Box<dyn Bar>> {
        eprintln!("amrcast: progress {what} 0/{total}");
        Some(Box::new(LineBar { what: what.to_string(), total, pos: AtomicU64::new(0), printed: AtomicU64::new(1) }))
    }

    fn cancelled(&self) -> bool {
        super::interrupt::requested()
    }
}
