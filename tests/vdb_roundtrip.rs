//! Hierarchy → .vdb → hierarchy, exactly, for every synthetic dataset and
//! for selections, non-finite values and the CLI's failure paths.

mod common;

use amrcast::amr::{synthetic, Field, FieldInfo, Hierarchy, IndexBox, Level, Selection};
use amrcast::vdbio::{load_vdb, read_layout, write_vdb, WriteOptions};
use common::*;

fn roundtrip(h: &Hierarchy, sel: &Selection) -> Hierarchy {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("h.vdb");
    write_vdb(h, &p, &WriteOptions::default()).unwrap();
    assert!(no_leftovers(d.path()).is_empty());
    load_vdb(&p, sel).unwrap()
}

#[test]
fn every_synthetic_dataset_round_trips_exactly() {
    for (name, _) in synthetic::DATASETS {
        let h = synthetic::generate(name, &Selection::all()).unwrap();
        let back = roundtrip(&h, &Selection::all());
        assert_eq!(back.source, format!("synthetic:{name}"));
        assert_same_hierarchy(&h, &back);
        println!("{name}: {} levels, {} cells, bit-identical", h.levels.len(), h.total_cells());
    }
}

#[test]
fn loader_reads_only_the_selection() {
    let h = synthetic::generate("gauss", &Selection::all()).unwrap();
    let sel = Selection { fields: Some(vec!["temperature".into()]), max_level: Some(1) };
    let back = roundtrip(&h, &sel);
    let mut want = synthetic::generate("gauss", &sel).unwrap();
    want.source = back.source.clone();
    assert_same_hierarchy(&want, &back);
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("h.vdb");
    write_vdb(&h, &p, &WriteOptions::default()).unwrap();
    let e = load_vdb(&p, &Selection { fields: Some(vec!["pressure".into()]), max_level: None }).unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("h.vdb") && msg.contains("no field \"pressure\"") && msg.contains("density"), "{msg}");
}

#[test]
fn deep_hierarchy_gets_a_world_scale_and_exact_transforms() {
    let h = synthetic::generate("deep", &Selection::all()).unwrap();
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("deep.vdb");
    write_vdb(&h, &p, &WriteOptions::default()).unwrap();
    let (mut file, rec) = read_layout(&p).unwrap();
    // Finest cell 1/(8*2^19): its volume needs a scale of 2^9 to pass 1e-12.
    assert_eq!(rec.world.scale, 512.0);
    let g = file.read_grid("density_level19").unwrap();
    let hl = h.cell_size(19)[0];
    assert_eq!(g.voxel_size().unwrap(), [hl * 512.0; 3]);
    let (m, linear) = g.transform_matrix().unwrap();
    assert!(linear);
    let lo = h.levels[19].boxes[0].lo;
    // World position of the first cell centre, mapped back to code units.
    let w = g.index_to_world(&[lo.map(|v| v as f64)]).unwrap()[0];
    let pos = rec.world.to_position(w);
    for a in 0..3 {
        let exact = (lo[a] as f64 + 0.5) * hl;
        assert!((pos[a] - exact).abs() <= 1e-15, "axis {a}: {} vs {exact}", pos[a]);
        assert_eq!(m[3][a], 0.5 * hl * 512.0);
    }
    assert_same_hierarchy(&h, &load_vdb(&p, &Selection::all()).unwrap());
}

fn with_nonfinite() -> Hierarchy {
    let mut h = synthetic::generate("constant:4", &Selection::all()).unwrap();
    let v = &mut h.fields[0].levels[0][0];
    v[3] = f32::NAN;
    v[7] = f32::INFINITY;
    v[9] = f32::NEG_INFINITY;
    v[11] = 0.0;
    h
}

#[test]
fn nonfinite_values_are_kept_and_reported() {
    let h = with_nonfinite();
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("nf.vdb");
    let rep = write_vdb(&h, &p, &WriteOptions::default()).unwrap();
    let nf = rep.nonfinite();
    assert_eq!(nf.len(), 1);
    assert_eq!((nf[0].0, nf[0].1, nf[0].2.nan, nf[0].2.inf), ("density", 0, 1, 2));
    assert_same_hierarchy(&h, &load_vdb(&p, &Selection::all()).unwrap());
}

#[test]
fn zero_valued_cells_stay_active() {
    // Background is 0: an all-zero box must still be data (active), or the
    // box structure would be lost for tools reading the topology.
    let mut h = synthetic::generate("constant:16", &Selection::all()).unwrap();
    h.fields[0].levels[0][0].iter_mut().for_each(|v| *v = 0.0);
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("z.vdb");
    write_vdb(&h, &p, &WriteOptions::default()).unwrap();
    let (mut f, _) = read_layout(&p).unwrap();
    let g = f.read_grid("density").unwrap();
    assert_eq!(g.active_voxel_count(), 16 * 16 * 16);
    assert_eq!(g.active_bbox().unwrap(), Some(([0; 3], [15; 3])));
}

#[test]
fn invalid_hierarchies_are_refused_before_writing() {
    let mut h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    h.levels[2].boxes[1] = h.levels[2].boxes[0];
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("bad.vdb");
    let e = format!("{:#}", write_vdb(&h, &p, &WriteOptions::default()).unwrap_err());
    assert!(e.contains("overlap"), "{e}");
    assert!(!p.exists() && no_leftovers(d.path()).is_empty());
}

#[test]
fn ratio_four_and_anisotropic_cells() {
    let mut h = synthetic::generate("gauss4", &Selection::all()).unwrap();
    assert_eq!(h.levels[1].ratio, 4);
    assert_same_hierarchy(&h, &roundtrip(&h, &Selection::all()));
    // A non-cubic domain with non-cubic cells.
    h = Hierarchy {
        domain_left: [-2.0, 0.0, 10.0],
        domain_right: [2.0, 1.0, 10.5],
        domain_dims: [8, 4, 6],
        length_unit: "cm".into(),
        levels: vec![
            Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], [8, 4, 6])] },
            Level { ratio: 4, boxes: vec![IndexBox::new([3, 5, 7], [9, 3, 13])] },
        ],
        fields: vec![],
        source: "test".into(),
    };
    let vals = |b: &IndexBox| (0..b.cells()).map(|i| i as f32 * 0.25 - 3.0).collect::<Vec<_>>();
    let levels = h.levels.iter().map(|l| l.boxes.iter().map(vals).collect()).collect();
    h.fields.push(Field { info: FieldInfo { name: "rho".into(), units: "g/cm**3".into() }, levels });
    assert_same_hierarchy(&h, &roundtrip(&h, &Selection::all()));
}

/// The converter writes `synthetic:turbulence` level by level as it is
/// made (vdbio::LevelWriter: the field is never whole in memory); the file
/// is byte for byte the one the hierarchy made whole gives, but for the
/// 36-character UUID OpenVDB puts in every file's header, whatever the
/// level or field selection; and a selection of no field writes nothing.
#[test]
fn turbulence_written_level_by_level_is_the_file_of_the_whole_hierarchy() {
    let d = tempfile::tempdir().unwrap();
    let opts = WriteOptions::default();
    let without_uuid = vdb_bytes_without_uuid;
    for (spec, sel) in [
        ("turbulence:16", Selection::all()),
        ("turbulence:24", Selection { fields: Some(vec!["density".into()]), max_level: Some(2) }),
    ] {
        let (streamed, whole) = (d.path().join("streamed.vdb"), d.path().join("whole.vdb"));
        let report = amrcast::source::write_levels(&format!("synthetic:{spec}"), &sel, &streamed, &opts)
            .expect("turbulence streams")
            .unwrap();
        let h = synthetic::generate(spec, &sel).unwrap();
        write_vdb(&h, &whole, &opts).unwrap();
        assert_eq!(report.layout.levels.len(), h.levels.len(), "{spec}");
        assert_eq!(report.cells, h.total_cells(), "{spec}");
        assert!(without_uuid(&streamed) == without_uuid(&whole), "{spec}: the files differ beyond the UUID");
        assert_eq!(load_vdb(&streamed, &Selection::all()).unwrap(), h, "{spec}");
        assert!(no_leftovers(d.path()).is_empty());
    }
    // Other datasets are made whole.
    assert!(
        amrcast::source::write_levels("synthetic:gauss:8", &Selection::all(), &d.path().join("g.vdb"), &opts).is_none()
    );
    let none = Selection { fields: Some(vec![]), max_level: None };
    let p = d.path().join("none.vdb");
    let e = amrcast::source::write_levels("synthetic:turbulence:16", &none, &p, &opts).unwrap().unwrap_err();
    assert!(format!("{e:#}").contains("nothing to write"), "{e:#}");
    assert!(!p.exists() && no_leftovers(d.path()).is_empty());
}

#[test]
fn cli_convert_and_info() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("g.vdb");
    let ps = p.to_str().unwrap();
    let o = amrcast(&["convert", "synthetic:gauss:16", "-o", ps, "--fields", "density", "--max-level", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = amrcast(&["info", ps]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(text.contains("levels: 2") && text.contains("density") && !text.contains("temperature"), "{text}");
    let o = amrcast(&["info", "synthetic:linear"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("1.0"), "info reads inputs directly");
}

#[test]
fn cli_failures_exit_nonzero_and_leave_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("x.vdb");
    let os = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["convert", "synthetic:gauss:8", "-o", os, "--fields", "pressure"], "no field \"pressure\""),
        (vec!["convert", "synthetic:nope", "-o", os], "unknown synthetic dataset"),
        (vec!["convert", "/nonexistent/in.gdf", "-o", os], "/nonexistent/in.gdf: no such file"),
        (vec!["convert", "synthetic:gauss:8", "-o", "/proc/amrcast/x.vdb"], "cannot write /proc/amrcast/x.vdb"),
    ];
    for (args, want) in cases {
        let o = amrcast(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
    }
    // Output path is a directory.
    let o = amrcast(&["convert", "synthetic:gauss:8", "-o", d.path().to_str().unwrap()]);
    assert!(stderr(&o).contains("is a directory"), "{}", stderr(&o));
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0, "nothing left behind");
    // A corrupt .vdb is refused with the file named.
    std::fs::write(&out, b"not a vdb at all").unwrap();
    let o = amrcast(&["info", os]);
    assert!(stderr(&o).contains("x.vdb") && stderr(&o).contains("not an OpenVDB file"), "{}", stderr(&o));
    // A truncated one too.
    let good = d.path().join("good.vdb");
    write_vdb(&synthetic::generate("gauss:8", &Selection::all()).unwrap(), &good, &WriteOptions::default()).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&out, &bytes[..bytes.len() / 2]).unwrap();
    let o = amrcast(&["convert", os, "-o", d.path().join("y.vdb").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("x.vdb"), "{}", stderr(&o));
    assert!(!d.path().join("y.vdb").exists());
}

#[test]
fn cli_reports_nonfinite_values() {
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("nf.vdb");
    write_vdb(&with_nonfinite(), &src, &WriteOptions::default()).unwrap();
    let o = amrcast(&["convert", src.to_str().unwrap(), "-o", d.path().join("o.vdb").to_str().unwrap()]);
    assert!(o.status.success());
    let e = stderr(&o);
    assert!(e.contains("warning") && e.contains("1 NaN and 2 infinite"), "{e}");
}
