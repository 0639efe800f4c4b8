//! Acceptance: an AMReX plotfile we write (the format yt.load reads the same,
//! see tests/plotfile.rs) goes through `amrcast convert` and the loader
//! bit-identically.

mod common;

use amrcast::amr::plotfile::write_plotfile;
use amrcast::amr::{synthetic, Selection};
use amrcast::vdbio::load_vdb;
use common::*;

#[test]
fn plotfile_survives_convert_and_load() {
    for name in ["gauss:12", "gauss4:6", "linear:8"] {
        let mut h = synthetic::generate(name, &Selection::all()).unwrap();
        let d = tempfile::tempdir().unwrap();
        let plt = d.path().join("plt00000");
        write_plotfile(&h, &plt).unwrap();
        let out = d.path().join("plt.vdb");
        let o = amrcast(&["convert", plt.to_str().unwrap(), "-o", out.to_str().unwrap()]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let back = load_vdb(&out, &Selection::all()).unwrap();
        assert_eq!(back.source, "amrex");
        // convert reads a plotfile level by level (one level's values in
        // memory at a time): the file is the whole hierarchy's, byte for
        // byte but for the header's UUID.
        let whole = d.path().join("whole.vdb");
        let read = amrcast::amr::plotfile::read_plotfile(&plt, &Selection::all()).unwrap();
        amrcast::vdbio::write_vdb(&read, &whole, &Default::default()).unwrap();
        assert!(vdb_bytes_without_uuid(&out) == vdb_bytes_without_uuid(&whole), "{name}: the streamed file differs");
        // Plotfiles carry no units.
        h.fields.iter_mut().for_each(|f| f.info.units.clear());
        assert_same_hierarchy(&h, &back);
    }
}
