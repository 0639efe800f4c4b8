//! AMReX plotfile writer and reader, checked against each other, against
//! the byte layout AMReX's `WriteMultiLevelPlotfile` produces, and against
//! yt 4 (`tools/oracles/read_plotfile.py`) as an independent reader.
//!
//! The yt checks need `python3` with yt and numpy; without them these tests
//! fail (they never skip).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use amrcast::amr::plotfile::{
    is_plotfile, plotfile_fields, read_plotfile, write_plotfile, write_plotfile_with, ByteOrder, RealKind, WriteOptions,
};
use amrcast::amr::{Field, FieldInfo, Hierarchy, IndexBox, Level, Selection};

fn density(c: [f64; 3]) -> f64 {
    1.0 + c[0] * c[0] + 2.0 * c[1] + 0.25 * c[0] * c[2] + (5.0 * c[2]).sin()
}

fn temperature(c: [f64; 3]) -> f64 {
    1.0e4 * (3.0 * c[0]).sin() * (2.0 * c[1]).cos() + 300.0 * c[2] - 17.0
}

fn centre(h: &Hierarchy, l: usize, c: [i64; 3]) -> [f64; 3] {
    let dx = h.cell_size(l);
    [0, 1, 2].map(|a| h.domain_left[a] + (c[a] as f64 + 0.5) * dx[a])
}

/// Fills `fields` (by name: density, temperature) at every cell centre.
fn fill(mut h: Hierarchy, names: &[&str]) -> Hierarchy {
    h.fields = names
        .iter()
        .map(|&name| {
            let f = match name {
                "density" => density,
                "temperature" => temperature,
                _ => panic!("unknown test field {name}"),
            };
            let levels = (0..h.levels.len())
                .map(|l| {
                    h.levels[l]
                        .boxes
                        .iter()
                        .map(|b| {
                            let mut v = vec![0f32; b.cells() as usize];
                            let hi = b.hi();
                            for i in b.lo[0]..hi[0] {
                                for j in b.lo[1]..hi[1] {
                                    for k in b.lo[2]..hi[2] {
                                        v[b.offset([i, j, k])] = f(centre(&h, l, [i, j, k])) as f32;
                                    }
                                }
                            }
                            v
                        })
                        .collect()
                })
                .collect();
            Field { info: FieldInfo { name: name.into(), units: String::new() }, levels }
        })
        .collect();
    h
}

/// Three levels, ratios 2 then 4, odd offsets, several boxes per level,
/// boxes touching the domain's upper faces, a non-unit, off-origin domain.
fn sample() -> Hierarchy {
    let h = Hierarchy {
        domain_left: [-1.0, 0.0, 0.5],
        domain_right: [1.0, 1.0, 1.5],
        domain_dims: [12, 6, 5],
        length_unit: "code_length".into(),
        levels: vec![
            Level {
                ratio: 1,
                boxes: vec![
                    IndexBox::new([0, 0, 0], [5, 6, 5]),
                    IndexBox::new([5, 0, 0], [7, 3, 5]),
                    IndexBox::new([5, 3, 0], [7, 3, 5]),
                ],
            },
            Level {
                ratio: 2,
                boxes: vec![
                    IndexBox::new([3, 1, 1], [7, 5, 3]),
                    IndexBox::new([11, 5, 3], [5, 4, 5]),
                    IndexBox::new([17, 7, 6], [7, 5, 4]), // touches x, y and z upper faces
                ],
            },
            Level {
                ratio: 4,
                boxes: vec![
                    IndexBox::new([13, 5, 5], [9, 7, 6]),
                    IndexBox::new([45, 21, 13], [7, 3, 5]),
                    IndexBox::new([75, 31, 29], [21, 17, 11]), // touches the upper faces
                ],
            },
        ],
        fields: vec![],
        source: "amrex".into(),
    };
    let h = fill(h, &["density", "temperature"]);
    h.validate().expect("the test hierarchy is valid");
    h
}

fn written(opts: &WriteOptions) -> (tempfile::TempDir, PathBuf, Hierarchy) {
    let h = sample();
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("plt00000");
    write_plotfile_with(&h, &dir, opts).unwrap();
    (d, dir, h)
}

fn err_of(r: anyhow::Result<Hierarchy>) -> String {
    match r {
        Ok(_) => panic!("expected an error, the plotfile was read"),
        Err(e) => format!("{e:#}"),
    }
}

fn assert_mentions(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "error message lacks {p:?}:\n{msg}");
    }
}

// ---------------------------------------------------------------------------
// yt as the independent reader

fn yt_view(dir: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/oracles/read_plotfile.py");
    let out = Command::new("python3").arg(&script).arg(dir).output().unwrap_or_else(|e| {
        panic!(
            "cannot run python3 ({e}): the plotfile tests need python3 with yt 4 and numpy \
             (pip install yt) as the independent reader"
        )
    });
    assert!(
        out.status.success(),
        "the yt oracle {} failed ({}); the plotfile tests need python3 with yt 4 and numpy:\n{}",
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("the yt oracle printed no JSON ({e}):\n{}", String::from_utf8_lossy(&out.stdout)))
}

fn u64s(v: &serde_json::Value) -> Vec<u64> {
    v.as_array().expect("array").iter().map(|x| x.as_u64().expect("u64")).collect()
}

fn i64s(v: &serde_json::Value) -> Vec<i64> {
    v.as_array().expect("array").iter().map(|x| x.as_i64().expect("i64")).collect()
}

fn f64_bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// yt sees exactly `h`: domain, refinement, every grid's level, index-space
/// corner, size and edges, and every value bit for bit (as f64 of our f32).
fn assert_yt_sees(dir: &Path, h: &Hierarchy) {
    let y = yt_view(dir);
    assert_eq!(
        u64s(&y["domain_left_edge_bits"]),
        f64_bits(&h.domain_left),
        "domain_left_edge {}",
        y["domain_left_edge"]
    );
    assert_eq!(
        u64s(&y["domain_right_edge_bits"]),
        f64_bits(&h.domain_right),
        "domain_right_edge {}",
        y["domain_right_edge"]
    );
    assert_eq!(i64s(&y["domain_dimensions"]), h.domain_dims.to_vec());
    assert_eq!(i64s(&y["domain_offset"]), vec![0, 0, 0]);
    let ratios: Vec<i64> = h.levels[1..].iter().map(|l| l.ratio).collect();
    assert_eq!(i64s(&y["ref_factors"]), ratios, "yt's ref_factors");
    assert_eq!(y["max_level"].as_u64().unwrap() as usize, h.levels.len() - 1);
    let names: Vec<String> =
        y["field_list"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_string()).collect();
    assert_eq!(names, h.field_names());
    let grids = y["grids"].as_array().unwrap();
    assert_eq!(grids.len() as u64, y["num_grids"].as_u64().unwrap());
    assert_eq!(grids.len(), h.levels.iter().map(|l| l.boxes.len()).sum::<usize>());
    let mut n = 0;
    for (l, level) in h.levels.iter().enumerate() {
        for (b, bx) in level.boxes.iter().enumerate() {
            let g = &grids[n];
            n += 1;
            let at = format!("level {l} box {b} {bx} (yt grid {})", g["id"]);
            assert_eq!(g["level"].as_u64().unwrap() as usize, l, "{at}");
            assert_eq!(i64s(&g["start_index"]), bx.lo.to_vec(), "{at}: get_global_startindex");
            assert_eq!(i64s(&g["dims"]), bx.dims.to_vec(), "{at}: ActiveDimensions");
            assert_eq!(
                u64s(&g["left_edge_bits"]),
                f64_bits(&h.left_edge(l, bx.lo)),
                "{at}: LeftEdge {}",
                g["left_edge"]
            );
            assert_eq!(
                u64s(&g["right_edge_bits"]),
                f64_bits(&h.left_edge(l, bx.hi())),
                "{at}: RightEdge {}",
                g["right_edge"]
            );
            for f in &h.fields {
                let ours: Vec<u64> = f.levels[l][b].iter().map(|&v| (v as f64).to_bits()).collect();
                let theirs = u64s(&g["fields"][&f.info.name]);
                assert_eq!(theirs.len(), ours.len(), "{at}: {} value count", f.info.name);
                if let Some(i) = (0..ours.len()).find(|&i| ours[i] != theirs[i]) {
                    panic!(
                        "{at}: field {} differs at C-order index {i}: ours {}, yt {}",
                        f.info.name,
                        f64::from_bits(ours[i]),
                        f64::from_bits(theirs[i])
                    );
                }
            }
        }
    }
}

#[test]
fn yt_reads_what_we_write() {
    let (_d, dir, h) = written(&WriteOptions::default());
    assert_yt_sees(&dir, &h);
}

#[test]
fn yt_reads_single_precision_big_endian_split_files() {
    let opts = WriteOptions { real: RealKind::F32, byte_order: ByteOrder::Big, fabs_per_file: 1, time: 2.5 };
    let (_d, dir, h) = written(&opts);
    assert!(dir.join("Level_2/Cell_D_00002").is_file());
    assert_yt_sees(&dir, &h);
}

// ---------------------------------------------------------------------------
// Round trips

#[test]
fn read_gives_back_the_same_hierarchy() {
    let (_d, dir, h) = written(&WriteOptions::default());
    assert!(is_plotfile(&dir));
    let back = read_plotfile(&dir, &Selection::all()).unwrap();
    assert_eq!(back.source, "amrex");
    assert_eq!(back.length_unit, "code_length");
    assert!(back.fields.iter().all(|f| f.info.units.is_empty()));
    assert_eq!(back, h);
    let names: Vec<String> = plotfile_fields(&dir).unwrap().into_iter().map(|f| f.name).collect();
    assert_eq!(names, ["density", "temperature"]);
}

#[test]
fn every_real_kind_byte_order_and_file_split_round_trips() {
    for real in [RealKind::F64, RealKind::F32] {
        for byte_order in [ByteOrder::Little, ByteOrder::Big] {
            for fabs_per_file in [0, 1, 2] {
                let opts = WriteOptions { real, byte_order, fabs_per_file, time: 0.125 };
                let (_d, dir, h) = written(&opts);
                let back = read_plotfile(&dir, &Selection::all()).unwrap_or_else(|e| panic!("{opts:?}: {e:#}"));
                assert_eq!(back, h, "{opts:?}");
            }
        }
    }
}

#[test]
fn writing_replaces_an_existing_plotfile_but_nothing_else() {
    let (d, dir, h) = written(&WriteOptions::default());
    let mut h2 = h.clone();
    h2.truncate_levels(0);
    write_plotfile(&h2, &dir).unwrap();
    assert_eq!(read_plotfile(&dir, &Selection::all()).unwrap(), h2);
    assert!(!dir.join("Level_1").exists());
    // Nothing temporary is left next to it.
    let names: Vec<String> =
        fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, ["plt00000"]);

    let other = d.path().join("notes");
    fs::create_dir(&other).unwrap();
    fs::write(other.join("keep.txt"), "mine").unwrap();
    let e = write_plotfile(&h, &other).unwrap_err();
    assert_mentions(&format!("{e:#}"), &["notes", "not a plotfile"]);
    assert_eq!(fs::read_to_string(other.join("keep.txt")).unwrap(), "mine");
}

/// The bytes AMReX's WriteMultiLevelPlotfile writes (from a serial, double
/// precision, little-endian run) for a tiny two-level hierarchy. Expected
/// text built from AMReX_PlotFileUtil.cpp / AMReX_VisMF.cpp / FArrayBox.cpp
/// with Python's `%.17g` and `%.16e` standing in for the iostreams.
#[test]
fn layout_matches_amrex_byte_for_byte() {
    let base = Hierarchy {
        domain_left: [-1.0, 0.0, 0.5],
        domain_right: [1.0, 1.0, 1.5],
        domain_dims: [3, 2, 2],
        length_unit: "code_length".into(),
        levels: vec![
            Level { ratio: 1, boxes: vec![IndexBox::new([0, 0, 0], [3, 2, 2])] },
            Level { ratio: 2, boxes: vec![IndexBox::new([2, 0, 1], [3, 2, 2]), IndexBox::new([0, 2, 0], [2, 2, 1])] },
        ],
        fields: vec![],
        source: "test".into(),
    };
    let mut h = base.clone();
    h.fields = vec![Field {
        info: FieldInfo { name: "a".into(), units: String::new() },
        levels: (0..2)
            .map(|l| {
                base.levels[l]
                    .boxes
                    .iter()
                    .map(|b| {
                        let mut v = vec![0f32; b.cells() as usize];
                        for i in b.lo[0]..b.hi()[0] {
                            for j in b.lo[1]..b.hi()[1] {
                                for k in b.lo[2]..b.hi()[2] {
                                    v[b.offset([i, j, k])] = (i + 10 * j + 100 * k + 1000 * l as i64) as f32;
                                }
                            }
                        }
                        v
                    })
                    .collect()
            })
            .collect(),
    }];
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("plt");
    write_plotfile(&h, &dir).unwrap();

    let header = "HyperCLaw-V1.1\n1\na\n3\n0\n1\n-1 0 0.5 \n1 1 1.5 \n2 \n\
        ((0,0,0) (2,1,1) (0,0,0)) ((0,0,0) (5,3,3) (0,0,0)) \n0 0 \n\
        0.66666666666666663 0.5 0.5 \n0.33333333333333331 0.25 0.25 \n0\n0\n\
        0 1 0\n0\n-1 1\n0 1\n0.5 1.5\nLevel_0/Cell\n\
        1 2 0\n0\n-0.33333333333333337 0.66666666666666652\n0 0.5\n0.75 1.25\n\
        -1 -0.33333333333333337\n0.5 1\n0.5 0.75\nLevel_1/Cell\n";
    assert_eq!(fs::read_to_string(dir.join("Header")).unwrap(), header);
    let cell0 = "1\n1\n1\n0\n(1 0\n((0,0,0) (2,1,1) (0,0,0))\n)\n1\nFabOnDisk: Cell_D_00000 0\n\n\
        1,1\n0.0000000000000000e+00,\n\n1,1\n1.1200000000000000e+02,\n\n";
    assert_eq!(fs::read_to_string(dir.join("Level_0/Cell_H")).unwrap(), cell0);
    let cell1 = "1\n1\n1\n0\n(2 0\n((2,0,1) (4,1,2) (0,0,0))\n((0,2,0) (1,3,0) (0,0,0))\n)\n2\n\
        FabOnDisk: Cell_D_00000 0\nFabOnDisk: Cell_D_00000 182\n\n\
        2,1\n1.1020000000000000e+03,\n1.0200000000000000e+03,\n\n\
        2,1\n1.2140000000000000e+03,\n1.0310000000000000e+03,\n\n";
    assert_eq!(fs::read_to_string(dir.join("Level_1/Cell_H")).unwrap(), cell1);

    let fab = fs::read(dir.join("Level_0/Cell_D_00000")).unwrap();
    let line = b"FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((0,0,0) (2,1,1) (0,0,0)) 1\n";
    assert_eq!(&fab[..line.len()], line);
    assert_eq!(fab.len(), line.len() + 12 * 8);
    // Fortran order: x fastest, then y, then z.
    let vals: Vec<f64> = fab[line.len()..].chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    let want: Vec<f64> =
        (0..2).flat_map(|k| (0..2).flat_map(move |j| (0..3).map(move |i| (i + 10 * j + 100 * k) as f64))).collect();
    assert_eq!(vals, want);
    assert_eq!(fs::metadata(dir.join("Level_1/Cell_D_00000")).unwrap().len(), 182 + 86 + 4 * 8);
    assert_eq!(read_plotfile(&dir, &Selection::all()).unwrap(), Hierarchy { source: "amrex".into(), ..h });
}

// ---------------------------------------------------------------------------
// Selection

fn only(h: &Hierarchy, names: &[&str], max_level: Option<usize>) -> Hierarchy {
    let mut e = h.clone();
    e.fields = names.iter().map(|n| h.field(n).unwrap().clone()).collect();
    if let Some(m) = max_level {
        e.truncate_levels(m);
    }
    e
}

#[test]
fn selection_is_honoured() {
    let (_d, dir, h) = written(&WriteOptions::default());
    let sel = |fields: Option<&[&str]>, max_level| Selection {
        fields: fields.map(|f| f.iter().map(|s| s.to_string()).collect()),
        max_level,
    };
    let r = |s: Selection| read_plotfile(&dir, &s).unwrap();
    assert_eq!(r(sel(Some(&["temperature"]), None)), only(&h, &["temperature"], None));
    assert_eq!(r(sel(Some(&["temperature", "density"]), None)), only(&h, &["temperature", "density"], None));
    assert_eq!(r(sel(None, Some(1))), only(&h, &["density", "temperature"], Some(1)));
    assert_eq!(r(sel(Some(&["density"]), Some(0))), only(&h, &["density"], Some(0)));
    assert_eq!(r(sel(None, Some(7))), h);
    let none = r(sel(Some(&[]), None));
    assert!(none.fields.is_empty());
    assert_eq!(none.levels, h.levels);

    let e = err_of(read_plotfile(&dir, &sel(Some(&["pressure"]), None)));
    assert_mentions(&e, &["pressure", "density", "temperature"]);
}

#[test]
fn levels_above_max_level_are_not_read() {
    let (_d, dir, h) = written(&WriteOptions::default());
    fs::remove_dir_all(dir.join("Level_2")).unwrap();
    let sel = Selection { fields: None, max_level: Some(1) };
    assert_eq!(read_plotfile(&dir, &sel).unwrap(), only(&h, &["density", "temperature"], Some(1)));
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_2/Cell_H"]);
}

#[test]
fn only_the_selected_component_is_read() {
    let (_d, dir, h) = written(&WriteOptions::default());
    // Spoil the density (component 0) of level 1's first FAB; temperature
    // (component 1) must still read fine, density must show the damage.
    let path = dir.join("Level_1/Cell_D_00000");
    let mut bytes = fs::read(&path).unwrap();
    let start = bytes.iter().position(|&b| b == b'\n').unwrap() + 1;
    bytes[start..start + 8].copy_from_slice(&(-1.0f64).to_le_bytes());
    fs::write(&path, bytes).unwrap();
    let t = read_plotfile(&dir, &Selection { fields: Some(vec!["temperature".into()]), max_level: None }).unwrap();
    assert_eq!(t, only(&h, &["temperature"], None));
    let d = read_plotfile(&dir, &Selection { fields: Some(vec!["density".into()]), max_level: None }).unwrap();
    assert_eq!(d.fields[0].levels[1][0][0], -1.0);
}

// ---------------------------------------------------------------------------
// Bad input: an error naming the file and the problem, never a panic

fn edit_lines(path: &Path, f: impl FnOnce(&mut Vec<String>)) {
    let text = fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    f(&mut lines);
    fs::write(path, lines.join("\n") + "\n").unwrap();
}

fn line_index(lines: &[String], want: &str) -> usize {
    lines.iter().position(|l| l == want).unwrap_or_else(|| panic!("no line {want:?}"))
}

#[test]
fn truncated_fab_file_is_an_error() {
    let (_d, dir, _h) = written(&WriteOptions::default());
    let path = dir.join("Level_1/Cell_D_00000");
    let len = fs::metadata(&path).unwrap().len();
    fs::OpenOptions::new().write(true).open(&path).unwrap().set_len(len - 100).unwrap();
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_1/Cell_D_00000", "truncated", "FAB 2", &format!("{} bytes", len - 100)]);
    // Also when only a component before the missing bytes is wanted.
    let e = err_of(read_plotfile(&dir, &Selection { fields: Some(vec!["density".into()]), max_level: None }));
    assert_mentions(&e, &["Level_1/Cell_D_00000", "truncated"]);
    // Cut inside the FAB header line of the last FAB.
    let cell_h = fs::read_to_string(dir.join("Level_1/Cell_H")).unwrap();
    let off: u64 = cell_h
        .lines()
        .filter(|l| l.starts_with("FabOnDisk:"))
        .nth(2)
        .unwrap()
        .split(' ')
        .nth(2)
        .unwrap()
        .parse()
        .unwrap();
    fs::OpenOptions::new().write(true).open(&path).unwrap().set_len(off + 20).unwrap();
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_1/Cell_D_00000", &format!("byte {off}"), "FAB header"]);
}

#[test]
fn header_lying_about_the_grid_count_is_an_error() {
    let (_d, dir, _h) = written(&WriteOptions::default());
    let header = dir.join("Header");
    let orig = fs::read_to_string(&header).unwrap();

    // More grids claimed than listed.
    edit_lines(&header, |l| {
        let i = line_index(l, "1 3 0");
        l[i] = "1 4 0".into();
    });
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Header", "line", "4 grids"]);

    // Fewer grids claimed than listed.
    fs::write(&header, &orig).unwrap();
    edit_lines(&header, |l| {
        let i = line_index(l, "1 3 0");
        l[i] = "1 2 0".into();
    });
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Header", "line", "2 grids", "more are listed"]);

    // A consistent Header (count and grid lines) that disagrees with Cell_H.
    fs::write(&header, &orig).unwrap();
    edit_lines(&header, |l| {
        let i = line_index(l, "1 3 0");
        l[i] = "1 2 0".into();
        l.drain(i + 2 + 6..i + 2 + 9);
    });
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_1/Cell_H", "3 boxes", "Header", "2 grids"]);
}

#[test]
fn header_or_fab_lying_about_a_box_size_is_an_error() {
    let (_d, dir, _h) = written(&WriteOptions::default());
    let header = dir.join("Header");
    let orig = fs::read_to_string(&header).unwrap();
    // Level 1 grid 0 spans x cells 3..10 of 24 over [-1, 1]: claim 3..11.
    edit_lines(&header, |l| {
        let i = line_index(l, "1 3 0") + 2;
        let lo = l[i].split(' ').next().unwrap().to_string();
        l[i] = format!("{lo} {}", -1.0 + 11.0 * (2.0 / 24.0));
    });
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Header", "grid 0 of level 1", "Level_1/Cell_H", "disagree"]);
    fs::write(&header, orig).unwrap();

    // Cell_H and the FAB header disagree (same length, so offsets stay right).
    let fab = dir.join("Level_1/Cell_D_00000");
    let mut bytes = fs::read(&fab).unwrap();
    let needle = b"(9,5,3) (0,0,0)) 2\n";
    let at = bytes.windows(needle.len()).position(|w| w == needle).unwrap();
    bytes[at..at + 7].copy_from_slice(b"(9,5,2)");
    fs::write(&fab, bytes).unwrap();
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_1/Cell_D_00000", "byte 0", "FAB 0", "(9,5,2)", "Cell_H", "(9,5,3)"]);
}

#[test]
fn missing_cell_h_or_fab_file_is_an_error() {
    let (_d, dir, _h) = written(&WriteOptions { fabs_per_file: 2, ..WriteOptions::default() });
    fs::remove_file(dir.join("Level_2/Cell_D_00001")).unwrap();
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_2/Cell_D_00001", "FAB 2"]);
    fs::remove_file(dir.join("Level_1/Cell_H")).unwrap();
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_1/Cell_H", "Header line"]);
}

#[test]
fn garbage_header_is_an_error() {
    let (_d, dir, _h) = written(&WriteOptions::default());
    let header = dir.join("Header");
    let orig = fs::read_to_string(&header).unwrap();

    let noise: Vec<u8> = (0..4000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    fs::write(&header, &noise).unwrap();
    assert!(!is_plotfile(&dir));
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Header", "line 1", "binary data", "version"]);
    assert!(plotfile_fields(&dir).is_err());

    fs::write(&header, "Hello, world\n2\n").unwrap();
    assert!(!is_plotfile(&dir));
    assert_mentions(
        &err_of(read_plotfile(&dir, &Selection::all())),
        &["Header", "line 1", "not a plotfile version line"],
    );

    fs::write(&header, "").unwrap();
    assert_mentions(&err_of(read_plotfile(&dir, &Selection::all())), &["Header", "line 1", "ends"]);

    fs::write(&header, "HyperCLaw-V1.1\nlots\n").unwrap();
    assert_mentions(&err_of(read_plotfile(&dir, &Selection::all())), &["Header", "line 2", "number of variables"]);

    // Cut after the variable names and mid-way through the level sections.
    let lines: Vec<&str> = orig.lines().collect();
    for keep in [4, 9, 20, 30] {
        fs::write(&header, lines[..keep].join("\n") + "\n").unwrap();
        let e = err_of(read_plotfile(&dir, &Selection::all()));
        assert_mentions(&e, &["Header", &format!("line {}", keep + 1), "ends here"]);
    }
    // Domain boxes that do not refine by the listed ratio.
    fs::write(&header, orig.replace("((0,0,0) (23,11,9) (0,0,0))", "((0,0,0) (23,11,8) (0,0,0))")).unwrap();
    assert_mentions(&err_of(read_plotfile(&dir, &Selection::all())), &["Header", "line 11", "level 1's domain"]);
    // A 2-D plotfile.
    fs::write(&header, orig.replacen("\n3\n", "\n2\n", 1)).unwrap();
    assert_mentions(&err_of(read_plotfile(&dir, &Selection::all())), &["Header", "line 5", "2-dimensional"]);
}

#[test]
fn nodal_data_is_refused() {
    let (_d, dir, _h) = written(&WriteOptions::default());
    let cell_h = dir.join("Level_0/Cell_H");
    let text = fs::read_to_string(&cell_h).unwrap();
    fs::write(&cell_h, text.replacen("((0,0,0) (4,5,4) (0,0,0))", "((0,0,0) (4,5,4) (1,0,0))", 1)).unwrap();
    let e = err_of(read_plotfile(&dir, &Selection::all()));
    assert_mentions(&e, &["Level_0/Cell_H", "line 6", "cell-centred"]);
}

#[test]
fn not_a_plotfile() {
    let d = tempfile::tempdir().unwrap();
    assert!(!is_plotfile(d.path()));
    assert_mentions(&err_of(read_plotfile(d.path(), &Selection::all())), &["Header"]);
    let missing = d.path().join("nope");
    assert!(!is_plotfile(&missing));
    assert_mentions(&err_of(read_plotfile(&missing, &Selection::all())), &["nope", "no such"]);
    let file = d.path().join("file");
    fs::write(&file, "HyperCLaw-V1.1\n").unwrap();
    assert!(!is_plotfile(&file));
    assert_mentions(&err_of(read_plotfile(&file, &Selection::all())), &["not a directory"]);
}
