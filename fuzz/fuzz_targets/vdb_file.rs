//! Raw bytes as a `.vdb` file through OpenVDB's own reader (via the shim)
//! and then our loader. OpenVDB is not hardened against corrupt files;
//! see docs/fuzzing.md for what this target found.
#![no_main]

use amrcast::amr::Selection;
use amrcast::vdbio::load_vdb;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = if std::path::Path::new("/dev/shm").is_dir() { "/dev/shm" } else { "/tmp" };
    let p = std::path::PathBuf::from(format!("{dir}/amrcast-fuzz-vdb-{}.vdb", std::process::id()));
    if std::fs::write(&p, data).is_ok() {
        let _ = load_vdb(&p, &Selection::all());
    }
    let _ = std::fs::remove_file(&p);
});
