//! AMReX plotfiles: the input is split on "\n@@\n" into the files
//! `Header`, `Level_0/Cell_H`, `Level_0/Cell_D_00000`, `Level_1/Cell_H`,
//! `Level_1/Cell_D_00000` of a plotfile directory, which is then read.
#![no_main]

use std::path::PathBuf;

use amrcast::amr::plotfile::{is_plotfile, plotfile_fields, read_plotfile};
use amrcast::amr::Selection;
use libfuzzer_sys::fuzz_target;

const FILES: [&str; 5] =
    ["Header", "Level_0/Cell_H", "Level_0/Cell_D_00000", "Level_1/Cell_H", "Level_1/Cell_D_00000"];
const SEP: &[u8] = b"\n@@\n";

fn split(data: &[u8]) -> Vec<&[u8]> {
    let mut parts = Vec::new();
    let mut rest = data;
    while let Some(i) = rest.windows(SEP.len()).position(|w| w == SEP) {
        parts.push(&rest[..i]);
        rest = &rest[i + SEP.len()..];
    }
    parts.push(rest);
    parts
}

fuzz_target!(|data: &[u8]| {
    let root = if std::path::Path::new("/dev/shm").is_dir() { "/dev/shm" } else { "/tmp" };
    let dir = PathBuf::from(format!("{root}/amrcast-fuzz-plt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for sub in ["Level_0", "Level_1"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    for (name, bytes) in FILES.iter().zip(split(data)) {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
    if is_plotfile(&dir) {
        let _ = plotfile_fields(&dir);
    }
    for sel in [Selection::all(), Selection { fields: None, max_level: Some(0) }] {
        if let Ok(h) = read_plotfile(&dir, &sel) {
            h.validate().expect("read_plotfile returned an invalid hierarchy");
        }
    }
});
