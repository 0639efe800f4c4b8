//! The terminal side of [`crate::monitor`]: progress bars with ETA on a
//! terminal (nothing at all in CI and logs), Ctrl-C as cancellation
//! ([`super::interrupt`]), and warnings printed above the bars instead of
//! onto their line.

use std::io::IsTerminal;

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
