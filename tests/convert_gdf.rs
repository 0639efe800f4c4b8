//! Acceptance: a GDF file written by yt's `write_to_gdf` from a
//! `yt.load_amr_grids` hierarchy, through `amrcast convert` and the loader,
//! reproduces every cell of every level (float64 → float32 rounding only)
//! and the exact boxes; bad GDF inputs fail cleanly through the CLI.

mod common;

use amrcast::amr::Selection;
use amrcast::vdbio::load_vdb;
use common::yt_gdf::*;
use common::*;

#[test]
fn yt_gdf_survives_convert_and_load() {
    let (dir, gdf, r) = fixture(&[]);
    let out = dir.path().join("amr.vdb");
    let o = amrcast(&["convert", gdf.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let h = load_vdb(&out, &Selection::all()).unwrap();
    assert_eq!(h.source, "gdf");
    // The converter writes a GDF level by level (one level's values in
    // memory at a time): the file is the whole hierarchy's, byte for byte
    // but for the header's UUID.
    let whole = dir.path().join("whole.vdb");
    let read = amrcast::amr::gdf::read_gdf(&gdf, &Selection::all()).unwrap();
    amrcast::vdbio::write_vdb(&read, &whole, &Default::default()).unwrap();
    assert!(vdb_bytes_without_uuid(&out) == vdb_bytes_without_uuid(&whole), "the streamed file differs");
    check_structure(&h, &r, r.max_level);
    for field in ["density", "temperature"] {
        let rel = check_values(&h, &r, field);
        println!("{field}: max relative difference to yt's float64 after convert+load: {rel:.3e}");
        assert!(rel <= f32::EPSILON as f64 / 2.0, "{field}: {rel:e} exceeds half an f32 ulp");
    }
    // --fields / --max-level on the way in.
    let o = amrcast(&[
        "convert",
        gdf.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--fields",
        "temperature",
        "--max-level",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let h = load_vdb(&out, &Selection::all()).unwrap();
    assert_eq!(h.field_names(), ["temperature"]);
    check_structure(&h, &r, 1);
    check_values(&h, &r, "temperature");
    // A field named twice would be two grids of one name in the file.
    let dup = out.with_file_name("dup.vdb");
    let o = amrcast(&["convert", gdf.to_str().unwrap(), "-o", dup.to_str().unwrap(), "--fields", "density,density"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("--fields names \"density\" twice (entries 1 and 2)"), "{}", stderr(&o));
    assert!(!dup.exists());
}

#[test]
fn bad_gdf_inputs_fail_through_the_cli_and_leave_nothing() {
    let (dir, _gdf, _r) =
        fixture(&["truncated", "missing-field", "overlap", "not-nested", "nonfinite", "wrong-dims", "not-hdf5"]);
    let cases = [
        ("truncated", "truncated"),
        ("missing-field", "/data/grid_0000000003/density is missing"),
        ("overlap", "overlap"),
        ("not-nested", "is not nested in level 1"),
        ("wrong-dims", "grid_dimensions"),
        ("not-hdf5", "not an HDF5 file"),
    ];
    for (variant, want) in cases {
        let input = dir.path().join(format!("{variant}.gdf"));
        let out = dir.path().join(format!("{variant}.vdb"));
        let o = amrcast(&["convert", input.to_str().unwrap(), "-o", out.to_str().unwrap()]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{variant}: {e}");
        assert!(e.contains(input.to_str().unwrap()), "{variant}: error does not name the file: {e}");
        assert!(e.contains(want), "{variant}: expected {want:?} in: {e}");
        assert!(!out.exists(), "{variant}: partial output left");
        println!("{variant}: {}", e.trim());
    }
    assert!(no_leftovers(dir.path()).is_empty());
    // NaN/Inf: converted, but reported.
    let input = dir.path().join("nonfinite.gdf");
    let out = dir.path().join("nonfinite.vdb");
    let o = amrcast(&["convert", input.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("warning") && e.contains("NaN") && e.contains("nonfinite.gdf"), "{e}");
    let h = load_vdb(&out, &Selection::all()).unwrap();
    let all: Vec<f32> = h.fields.iter().flat_map(|f| f.levels.iter().flatten().flatten().copied()).collect();
    assert!(all.iter().any(|v| v.is_nan()) && all.contains(&f32::INFINITY) && all.contains(&f32::NEG_INFINITY));
}
