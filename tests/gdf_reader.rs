//! The GDF reader against yt's own view of yt-written files.
//!
//! `tools/oracles/make_gdf.py` builds a 3-level hierarchy with
//! `yt.load_amr_grids`, writes it with yt's `write_to_gdf`, and dumps what yt
//! sees (`ds.index.grids`: level, left index, dims, float64 values) to
//! `amr.reference.json`; it also makes damaged copies of the file.  These
//! tests need python3 with yt, h5py and numpy and FAIL (never skip) without.

mod common;

use amrcast::amr::gdf::{gdf_fields, read_gdf};
use amrcast::amr::Selection;
use common::yt_gdf::*;

#[test]
fn reads_what_yt_sees() {
    let (_dir, gdf, r) = fixture(&[]);
    assert_eq!(r.max_level, 2);
    assert!(r.grids.len() >= 8);

    let h = read_gdf(&gdf, &Selection::all()).unwrap_or_else(|e| panic!("{e:#}"));
    check_structure(&h, &r, r.max_level);
    assert_eq!(h.field_names(), vec!["density", "temperature"]);
    let mut worst = 0f64;
    for field in ["density", "temperature"] {
        let rel = check_values(&h, &r, field);
        println!(
            "{field}: max relative difference to yt's float64 values: {rel:e} (f32 half-ulp is {:e})",
            0.5f64 * f32::EPSILON as f64
        );
        assert!(rel <= 0.5 * f32::EPSILON as f64, "{field}: max relative difference {rel:e}");
        worst = worst.max(rel);
    }
    println!(
        "yt {}: {} grids, {} cells, max relative difference {worst:e}",
        r.yt_version,
        r.grids.len(),
        h.total_cells()
    );

    let infos = gdf_fields(&gdf).unwrap_or_else(|e| panic!("{e:#}"));
    let listed: Vec<(String, String)> = infos.into_iter().map(|f| (f.name, f.units)).collect();
    let want: Vec<(String, String)> = r.field_units.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    assert_eq!(listed, want);
}

#[test]
fn selection_loads_only_requested_fields_and_levels() {
    let (dir, gdf, r) = fixture(&["missing-field"]);

    let h = read_gdf(&gdf, &sel(Some(&["density"]), Some(1))).unwrap_or_else(|e| panic!("{e:#}"));
    check_structure(&h, &r, 1);
    assert_eq!(h.field_names(), vec!["density"]);
    assert_eq!(h.fields[0].levels.len(), 2);
    let rel = check_values(&h, &r, "density");
    println!("density, levels 0..=1: max relative difference {rel:e}");

    // Order of the requested fields is kept.
    let h = read_gdf(&gdf, &sel(Some(&["temperature", "density"]), Some(0))).unwrap();
    assert_eq!(h.field_names(), vec!["temperature", "density"]);
    check_structure(&h, &r, 0);

    // Unknown field: names the file and lists what there is.
    let e = format!("{:#}", read_gdf(&gdf, &sel(Some(&["pressure"]), None)).unwrap_err());
    assert!(e.contains(&gdf.display().to_string()) && e.contains("pressure"), "{e}");
    assert!(e.contains("density") && e.contains("temperature"), "{e}");

    // Data that is not asked for is not read: missing-field.gdf lacks
    // /data/grid_0000000003/density (a level-1 grid).
    let bad = dir.path().join("missing-field.gdf");
    read_gdf(&bad, &sel(Some(&["temperature"]), None)).unwrap_or_else(|e| panic!("{e:#}"));
    read_gdf(&bad, &sel(Some(&["density"]), Some(0))).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(read_gdf(&bad, &sel(Some(&["density"]), Some(1))).is_err());
}

#[test]
fn bad_inputs_are_errors_naming_the_file_and_the_problem() {
    let (dir, _gdf, r) = fixture(&["all"]);
    let placement = r.placement();
    let bx = |gi: usize| r.grids[gi].bx();
    // (variant, fragments the message must contain besides the path)
    let cases: Vec<(&str, Vec<String>)> = vec![
        ("truncated", vec!["truncated".into()]),
        ("not-hdf5", vec!["HDF5".into()]),
        (
            "missing-field",
            vec![
                "/data/grid_0000000003/density".into(),
                "missing".into(),
                format!("level {}", placement[3].0),
                bx(3).to_string(),
            ],
        ),
        (
            "overlap",
            vec!["overlap".into(), "/data/grid_0000000002".into(), "/data/grid_0000000004".into(), bx(2).to_string()],
        ),
        ("not-nested", vec!["not nested".into(), "/data/grid_0000000006".into(), "level 2".into()]),
        ("wrong-dims", vec!["/data/grid_0000000005".into(), "grid_dimensions".into(), "shape".into()]),
    ];
    let mut failures = Vec::new();
    for (variant, fragments) in &cases {
        let path = dir.path().join(format!("{variant}.gdf"));
        let p = path.display().to_string();
        match read_gdf(&path, &Selection::all()) {
            Ok(_) => failures.push(format!("{variant}: read without error")),
            Err(e) => {
                let msg = format!("{e:#}");
                println!("{variant}: {msg}");
                for f in std::iter::once(&p).chain(fragments) {
                    if !msg.contains(f.as_str()) {
                        failures.push(format!("{variant}: message lacks {f:?}: {msg}"));
                    }
                }
            }
        }
    }
    // A file that does not exist at all.
    let nowhere = dir.path().join("nowhere.gdf");
    let msg = format!("{:#}", read_gdf(&nowhere, &Selection::all()).unwrap_err());
    assert!(msg.contains(&nowhere.display().to_string()), "{msg}");
    for variant in ["truncated", "not-hdf5"] {
        let path = dir.path().join(format!("{variant}.gdf"));
        if gdf_fields(&path).is_ok() {
            failures.push(format!("{variant}: gdf_fields read it without error"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn nonfinite_values_are_preserved() {
    let (dir, _gdf, r) = fixture(&["nonfinite"]);
    let h = read_gdf(&dir.path().join("nonfinite.gdf"), &Selection::all()).unwrap_or_else(|e| panic!("{e:#}"));
    check_structure(&h, &r, r.max_level);
    let placement = r.placement();
    // What make_gdf.py writes: grid 2 density [0,0,0] = NaN, [1,2,3] = +Inf;
    // grid 7 temperature [-1,-1,-1] = -Inf, [2,0,1] = NaN.
    let cell = |gi: usize, c: [i64; 3]| {
        let b = r.grids[gi].bx();
        let c = [0, 1, 2].map(|a| if c[a] < 0 { b.lo[a] + b.dims[a] + c[a] } else { b.lo[a] + c[a] });
        b.offset(c)
    };
    let (l2, b2) = placement[2];
    let (l7, b7) = placement[7];
    let d = &h.field("density").unwrap().levels[l2][b2];
    let t = &h.field("temperature").unwrap().levels[l7][b7];
    let special = [
        ("density", 2, cell(2, [0, 0, 0])),
        ("density", 2, cell(2, [1, 2, 3])),
        ("temperature", 7, cell(7, [-1, -1, -1])),
        ("temperature", 7, cell(7, [2, 0, 1])),
    ];
    assert!(d[special[0].2].is_nan(), "density NaN lost: {}", d[special[0].2]);
    assert_eq!(d[special[1].2], f32::INFINITY);
    assert_eq!(t[special[2].2], f32::NEG_INFINITY);
    assert!(t[special[3].2].is_nan(), "temperature NaN lost: {}", t[special[3].2]);
    // Every other cell is untouched.
    for field in ["density", "temperature"] {
        let f = h.field(field).unwrap();
        for (gi, (g, &(l, b))) in r.grids.iter().zip(&placement).enumerate() {
            for (c, (&a, &w)) in f.levels[l][b].iter().zip(&g.fields[field]).enumerate() {
                if special.iter().any(|&(sf, sg, sc)| sf == field && sg == gi && sc == c) {
                    continue;
                }
                assert_eq!(a, w as f32, "{field} grid {gi} cell {c}");
            }
        }
    }
}

#[test]
fn other_string_types_and_field_ordering_read_the_same() {
    // string-types: field_units as fixed-length UTF-8 and variable-length
    // ASCII, the length unit as fixed-length ASCII (yt writes the opposite
    // kinds).  field-ordering: every dataset stored z slowest with
    // field_ordering = 1, which yt's own GDF frontend reads back unchanged.
    let (dir, gdf, r) = fixture(&["string-types", "field-ordering"]);
    let base = read_gdf(&gdf, &Selection::all()).unwrap_or_else(|e| panic!("{e:#}"));
    for variant in ["string-types", "field-ordering"] {
        let path = dir.path().join(format!("{variant}.gdf"));
        let h = read_gdf(&path, &Selection::all()).unwrap_or_else(|e| panic!("{variant}: {e:#}"));
        check_structure(&h, &r, r.max_level);
        for field in ["density", "temperature"] {
            check_values(&h, &r, field);
        }
        assert_eq!(h, base, "{variant}");
        let infos = gdf_fields(&path).unwrap_or_else(|e| panic!("{variant}: {e:#}"));
        assert_eq!(infos, gdf_fields(&gdf).unwrap(), "{variant}");
    }
}
