//! The readers and the renderer's brick build stop part-way when the
//! installed monitor asks them to (Ctrl-C during `amrcast.load` or a
//! volume's load), and say so. One test in its own binary: a monitor is
//! installed once per process.

use std::sync::atomic::{AtomicBool, Ordering};

use amrcast::amr::Selection;
use amrcast::monitor::{Bar, Monitor};
use amrcast::render::bricks::BrickSource;
use amrcast::render::{Volume, VolumeOptions};
use amrcast::transfer::{TransferFunction, TransferSpec};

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

fn tf_of() -> TransferFunction {
    let text =
        "scale = \"log\"\nrange = [-3.0, 3.0]\ncolormap = { name = \"magma\", emission = 1.0, absorption = 1.0 }";
    TransferFunction::from_spec(&toml::from_str::<TransferSpec>(text).unwrap()).unwrap()
}

#[test]
fn readers_and_brick_builds_stop_part_way_when_the_monitor_asks() {
    assert!(amrcast::monitor::install(Box::new(Stopper)));
    let d = tempfile::tempdir().unwrap();
    let vdb = d.path().join("t.vdb");
    let all = Selection::all();
    // Without a stop request everything reads as usual.
    let h = amrcast::source::load("synthetic:turbulence:16", &all).unwrap();
    amrcast::vdbio::write_vdb(&h, &vdb, &Default::default()).unwrap();
    assert!(Volume::open(BrickSource::in_memory(h.clone(), "density").unwrap(), tf_of(), &Default::default()).is_ok());
    let v = vdb.to_str().unwrap();
    assert!(amrcast::source::load(v, &all).is_ok());
    // With one, each reader stops at its next grid, level or box.
    STOP.store(true, Ordering::Relaxed);
    for input in ["synthetic:turbulence:16", v] {
        let e = format!("{:#}", amrcast::source::load(input, &all).unwrap_err());
        assert_eq!(e, format!("interrupted: {input} was stopped part-way and what was read is dropped"));
    }
    // So does the renderer's brick build (the volume's load, or a batch
    // under a memory budget), from a .vdb or from memory.
    for source in [BrickSource::vdb(&vdb, "density", &all).unwrap(), BrickSource::in_memory(h, "density").unwrap()] {
        let e = Volume::open(source, tf_of(), &VolumeOptions::default()).err().expect("the build stops");
        assert_eq!(e.to_string(), "stopped part-way, as asked");
    }
    // Other errors stay what they were.
    let e = format!("{:#}", amrcast::source::load("synthetic:nothing", &all).unwrap_err());
    assert!(e.starts_with("unknown synthetic dataset \"nothing\""), "{e}");
    STOP.store(false, Ordering::Relaxed);
    assert!(amrcast::source::load(v, &all).is_ok(), "a cleared request reads again");
}
