//! The readers stop part-way when the installed monitor asks them to (the
//! Python package's Ctrl-C during `amrcast.load`), and say so. One test in
//! its own binary: a monitor is installed once per process.

use std::sync::atomic::{AtomicBool, Ordering};

use amrcast::amr::Selection;
use amrcast::monitor::{Bar, Monitor};

static STOP: AtomicBool = AtomicBool::new(false);

struct Stopper;

impl Monitor for Stopper {
    fn bar(&self, _: u64, _: &str) -> Option<Box<dyn Bar>> {
        None
    }
    fn cancelled(&self) -> bool {
        STOP.load(Ordering::Relaxed)
    }
}

#[test]
fn readers_stop_part_way_when_the_monitor_asks_and_say_what_they_dropped() {
    assert!(amrcast::monitor::install(Box::new(Stopper)));
    let d = tempfile::tempdir().unwrap();
    let vdb = d.path().join("t.vdb");
    let all = Selection::all();
    // Without a stop request everything reads as usual.
    let h = amrcast::source::load("synthetic:turbulence:16", &all).unwrap();
    amrcast::vdbio::write_vdb(&h, &vdb, &Default::default()).unwrap();
    let v = vdb.to_str().unwrap();
    assert!(amrcast::source::load(v, &all).is_ok());
    // With one, each reader stops at its next grid, level or box.
    STOP.store(true, Ordering::Relaxed);
    for input in ["synthetic:turbulence:16", v] {
        let e = format!("{:#}", amrcast::source::load(input, &all).unwrap_err());
        assert_eq!(e, format!("interrupted: {input} was stopped part-way and what was read is dropped"));
    }
    // Other errors stay what they were.
    let e = format!("{:#}", amrcast::source::load("synthetic:nothing", &all).unwrap_err());
    assert!(e.starts_with("unknown synthetic dataset \"nothing\""), "{e}");
    STOP.store(false, Ordering::Relaxed);
    assert!(amrcast::source::load(v, &all).is_ok(), "a cleared request reads again");
}
