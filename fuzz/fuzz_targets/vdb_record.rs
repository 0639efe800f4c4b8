//! The `.vdb` hierarchy record (the JSON `amrcast_hierarchy` metadata) and
//! its layout checks, as `load_vdb` and `amrcast info` run them before any
//! grid is read.
#![no_main]

use std::path::Path;

use amrcast::vdbio::parse_record;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(rec) = parse_record(text, Path::new("fuzz.vdb")) {
        let _ = rec.total_cells();
    }
});
