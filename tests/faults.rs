//! Bad input and faults: malformed scenes, truncated and corrupt `.vdb`,
//! GDF and plotfiles, hierarchies that lie about their sizes, absurd
//! resolutions, a full disk, a read-only output directory and SIGINT.
//!
//! Every case asserts the failure is an error (exit code 1, never a panic's
//! 101 or a signal), that the message names the cause (file, place, what
//! was expected), and that nothing half-written is left behind
//! (`no_leftovers`). The disk tests mount small tmpfs file systems and so
//! need root (CI runs `tools/test` as root); without it they FAIL with a
//! message saying so, they never skip. SIGKILL mid-sequence and resume is
//! `sigkill_mid_sequence_resumes_and_finishes` in tests/cameras.rs.

mod common;

#[path = "../fuzz/gdf_write.rs"]
mod gdf_write;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use amrcast::amr::plotfile::{read_plotfile, write_plotfile};
use amrcast::amr::{synthetic, Selection};
use amrcast::vdbio::{load_vdb, parse_record};
use common::{amrcast, no_leftovers, stderr};
use gdf_write::{GdfSpec, Table};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Asserts a run failed cleanly (exit code 1, not a panic or a signal) and
/// that stderr holds every one of `want`; returns stderr.
fn fails_with(o: &Output, want: &[&str]) -> String {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(1), "expected exit code 1 (an error, not a panic); stderr:\n{e}");
    assert!(!e.contains("panicked"), "panicked:\n{e}");
    assert!(e.starts_with("amrcast: error: "), "{e}");
    // A message, not a dump of what a corrupt file held.
    assert!(e.len() < 4000, "a {}-byte message: {}...", e.len(), &e[..e.len().min(300)]);
    for w in want {
        assert!(e.contains(w), "expected {w:?} in:\n{e}");
    }
    e
}

/// Files in `dir` (recursively), relative, sorted.
fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    fn walk(root: &Path, d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    if dir.exists() {
        walk(dir, dir, &mut out);
    }
    out.sort();
    out
}

// ---------------------------------------------------------------------------
// Scenes

static SCENE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    common::gauss_scene(
        r#"[camera.main]
type = "Camera"
position = [0.5, 0.5, 2.0]
focus = [0.5, 0.5, 0.5]
resolution = [16, 16]
[[output]]
camera = "main"
path = "out/f.####.exr"
"#,
    )
});

/// Writes `text` as `dir/scene.toml` and renders it.
fn render_text(dir: &Path, text: &str) -> (PathBuf, Output) {
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    let o = amrcast(&["render", s(&p), "--quiet"]);
    (p, o)
}

#[test]
fn malformed_scenes_are_refused_with_file_line_and_key() {
    let d = tempfile::tempdir().unwrap();
    let (p, o) = render_text(d.path(), &SCENE);
    assert!(o.status.success(), "the base scene renders: {}", stderr(&o));
    let p = s(&p).to_string();
    let cases: Vec<(String, Vec<String>)> = vec![
        // TOML syntax: an unclosed array.
        (
            SCENE.replace("focus = [0.5, 0.5, 0.5]", "focus = [0.5, 0.5"),
            vec![format!("{p}: line 12"), "expected `,`".into()],
        ),
        (SCENE.replace("[[output]]", "[[output]"), vec![format!("{p}: line 13")]),
        // Unknown keys, in a table and at the top.
        (
            SCENE.replace("focus =", "fokus ="),
            vec![format!("{p}: line 11, column 1"), "unknown field `fokus`".into(), "expected one of".into()],
        ),
        (
            format!("{}[rendr]\nstep_density = 2.0\n", *SCENE),
            vec![format!("{p}: line 16"), "unknown field `rendr`".into()],
        ),
        // Wrong types.
        (
            SCENE.replace("resolution = [16, 16]", "resolution = [16, \"16\"]"),
            vec![format!("{p}: line 12, column 19"), "expected usize".into()],
        ),
        (SCENE.replace("field = \"density\"", "field = 3"), vec![format!("{p}: line 3"), "expected a string".into()]),
        (SCENE.replace("resolution = [16, 16]", "resolution = [-16, 16]"), vec![format!("{p}: line 12")]),
        // Semantics.
        (SCENE.replace("camera = \"main\"", "camera = \"side\""), vec!["names camera \"side\"".into()]),
        (
            SCENE.replace("type = \"Camera\"", "type = \"Kamera\""),
            vec![format!("{p}: line 9, column 8"), "expected `Camera` or `StereoPair`".into()],
        ),
        // A key of another lens, at its line (it was found only when the
        // frame was rendered, and not at all once the frame existed).
        (
            SCENE.replace("resolution = [16, 16]", "resolution = [16, 16]\nfov = 30.0"),
            vec![format!("{p}: line 13, column 7"), "fov applies to lens = \"perspective\", not \"planar\"".into()],
        ),
        // A loop's smoothing without a sequence to smooth.
        (
            SCENE.replace(
                "path = \"out/f.####.exr\"",
                "path = \"out/f.####.exr\"\nnormalization = \"frame\"\nnormalization_loop = true",
            ),
            vec![format!("{p}: output 1: normalization_loop"), "needs normalization = \"sequence\"".into()],
        ),
        // An empty file.
        (String::new(), vec![p.clone(), "missing field `volume`".into()]),
        // Not text.
        ("\u{0}\u{1}\u{2}\u{fffd}".into(), vec![p.clone()]),
    ];
    for (text, want) in cases {
        let (_, o) = render_text(d.path(), &text);
        let want: Vec<&str> = want.iter().map(|w| w.as_str()).collect();
        fails_with(&o, &want);
    }
    // A scene file that is not there, or a directory.
    fails_with(&amrcast(&["render", s(&d.path().join("nope.toml"))]), &["cannot read scene", "nope.toml"]);
    fails_with(&amrcast(&["render", s(d.path())]), &["cannot read scene"]);
    assert!(no_leftovers(&d.path().join("out")).is_empty());
}

#[test]
fn missing_input_file_is_named_with_the_scene_table() {
    let d = tempfile::tempdir().unwrap();
    let text = SCENE.replace("file = \"synthetic:gauss:8\"", "file = \"data/missing.vdb\"");
    let (p, o) = render_text(d.path(), &text);
    fails_with(&o, &[&format!("{}: [volume]", s(&p)), "data/missing.vdb: no such file or directory"]);
    assert!(!d.path().join("out").exists() || files(&d.path().join("out")).is_empty(), "nothing written");
    // A field the input does not have.
    let (_, o) = render_text(d.path(), &SCENE.replace("field = \"density\"", "field = \"pressure\""));
    fails_with(&o, &["no field \"pressure\" (available: density, temperature)"]);
}

#[test]
fn absurd_resolutions_are_refused_before_allocating() {
    let d = tempfile::tempdir().unwrap();
    // The volume does not exist: the refusal comes from the scene check,
    // before anything is loaded or allocated.
    let text = SCENE
        .replace("file = \"synthetic:gauss:8\"", "file = \"never-read.vdb\"")
        .replace("resolution = [16, 16]", "resolution = [1000000, 1000000]");
    let t0 = Instant::now();
    let (p, o) = render_text(d.path(), &text);
    fails_with(
        &o,
        &[
            &format!("{}: line 12, column 14: [camera.main]", s(&p)),
            "resolution = [1000000, 1000000]",
            "expected 1..=65536 pixels per side and at most 2^30 pixels",
        ],
    );
    assert!(t0.elapsed() < Duration::from_secs(10));
    // Within the per-side limits but beyond the memory budget.
    let text = SCENE.replace("resolution = [16, 16]", "resolution = [4096, 4096]");
    let p = d.path().join("big.toml");
    std::fs::write(&p, text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["render", s(&p), "--quiet"])
        .env("AMRCAST_MAX_MEMORY", "256M")
        .output()
        .unwrap();
    fails_with(
        &o,
        &[
            &format!("{}: line 12, column 14: [camera.main]", s(&p)),
            "resolution = [4096, 4096] (16777216 pixels",
            "one view at 64 bytes a pixel) needs 1.1 GB of memory, more than the 268.4 MB available (AMRCAST_MAX_MEMORY=256M)",
        ],
    );
    assert!(!d.path().join("out").exists());
}

// ---------------------------------------------------------------------------
// .vdb

fn gauss_vdb(dir: &Path) -> PathBuf {
    let p = dir.join("g.vdb");
    let o = amrcast(&["convert", "synthetic:gauss:8", "-o", s(&p), "--quiet", "--compression", "none"]);
    assert!(o.status.success(), "{}", stderr(&o));
    p
}

#[test]
fn truncated_and_corrupt_vdb_files_fail_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let good = gauss_vdb(d.path());
    let bytes = std::fs::read(&good).unwrap();
    let out = d.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let convert = |input: &Path| amrcast(&["convert", s(input), "-o", s(&out.join("x.vdb")), "--quiet"]);

    // Truncated at several points: the header, the metadata, the grids.
    for cut in [0, 3, 16, 200, bytes.len() / 3, bytes.len() / 2, bytes.len() - 8] {
        let p = d.path().join(format!("cut{cut}.vdb"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = fails_with(&convert(&p), &[s(&p)]);
        println!("truncated to {cut} of {} bytes: {}", bytes.len(), e.trim());
        if cut <= 200 {
            // `info` reads only the metadata, which a later cut leaves whole.
            fails_with(&amrcast(&["info", s(&p)]), &[s(&p)]);
        }
    }
    // A bad magic number.
    let mut b = bytes.clone();
    b[0] ^= 0xff;
    let p = d.path().join("magic.vdb");
    std::fs::write(&p, &b).unwrap();
    fails_with(&convert(&p), &[s(&p), "not an OpenVDB file (bad magic number)"]);

    // The hierarchy record edited in place (same length, so the file stays
    // a valid OpenVDB file): a ratio of 0, a box beyond the domain.
    let edit = |from: &str, to: &str, name: &str| -> PathBuf {
        assert_eq!(from.len(), to.len());
        let at = bytes.windows(from.len()).position(|w| w == from.as_bytes()).unwrap_or_else(|| panic!("{from}"));
        let mut b = bytes.clone();
        b[at..at + to.len()].copy_from_slice(to.as_bytes());
        let p = d.path().join(name);
        std::fs::write(&p, &b).unwrap();
        p
    };
    let p = edit("\"ratio\":2", "\"ratio\":0", "ratio.vdb");
    fails_with(&convert(&p), &[s(&p), "hierarchy record", "level 1 has refinement ratio 0"]);
    let p = edit("\"domain_dims\":[8,8,8]", "\"domain_dims\":[8,8,1]", "dims.vdb");
    fails_with(&convert(&p), &[s(&p), "hierarchy record", "lies outside the level's domain"]);
    let p = edit("\"format\":\"amrcast-hierarchy\"", "\"format\":\"amrcast-hierarchz\"", "format.vdb");
    fails_with(&convert(&p), &[s(&p), "amrcast-hierarchz version 1"]);
    let p = edit("\"writer\"", "\"wruter\"", "key.vdb");
    fails_with(&convert(&p), &[s(&p), "is not a valid hierarchy record", "unknown field `wruter`"]);
    assert!(files(&out).is_empty(), "nothing written: {:?}", files(&out));
}

/// A change to a hierarchy record.
type Edit = dyn Fn(&mut serde_json::Value);

/// Rewrites `src` with the same grids and a hierarchy record changed by `f`.
fn vdb_with_record(src: &Path, dst: &Path, f: impl Fn(&mut serde_json::Value)) {
    let mut file = openvdb_sys::VdbFile::open(src, false).unwrap();
    let meta = file.metadata().unwrap();
    let json = meta.get(amrcast::vdbio::HIERARCHY_KEY).unwrap().unwrap().as_str().unwrap().to_string();
    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    f(&mut v);
    let mut m = openvdb_sys::MetaMap::new().unwrap();
    m.insert(amrcast::vdbio::HIERARCHY_KEY, v.to_string().as_str()).unwrap();
    let grids: Vec<openvdb_sys::FloatGrid> = file.grid_names().iter().map(|n| file.read_grid(n).unwrap()).collect();
    let refs: Vec<&openvdb_sys::FloatGrid> = grids.iter().collect();
    openvdb_sys::write_grids(dst, &refs, &m, openvdb_sys::Compression::None).unwrap();
}

#[test]
fn vdb_records_that_lie_about_sizes_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let good = gauss_vdb(d.path());
    // 1e12 cells: a 10000^3 domain with one 10000^3 box on level 0 and no
    // finer levels. Refused before a buffer is allocated.
    let p = d.path().join("huge.vdb");
    vdb_with_record(&good, &p, |v| {
        v["domain_dims"] = serde_json::json!([10000, 10000, 10000]);
        let lv0 = &mut v["levels"][0];
        lv0["cell_size"] = serde_json::json!([1e-4, 1e-4, 1e-4]);
        lv0["boxes"] = serde_json::json!([{ "lo": [0, 0, 0], "dims": [10000, 10000, 10000] }]);
        v["levels"].as_array_mut().unwrap().truncate(1);
        for f in v["fields"].as_array_mut().unwrap() {
            f["grids"].as_array_mut().unwrap().truncate(1);
        }
    });
    let t0 = Instant::now();
    let e = format!("{:#}", load_vdb(&p, &Selection::all()).unwrap_err());
    assert!(
        e.contains(&format!("{}: the hierarchy record's levels 0..=0 (1000000000000 cells) x 2 fields", s(&p)))
            && e.contains("needs 8.0 TB of memory, more than the"),
        "{e}"
    );
    assert!(t0.elapsed() < Duration::from_secs(10));
    // The CLI, with a budget set: the same refusal, as an error.
    let o = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["convert", s(&p), "-o", s(&d.path().join("x.vdb")), "--quiet"])
        .env("AMRCAST_MAX_MEMORY", "1G")
        .output()
        .unwrap();
    fails_with(&o, &["1000000000000 cells", "(AMRCAST_MAX_MEMORY=1G)"]);

    // Dims that disagree with the grids' voxel sizes.
    let p = d.path().join("cells.vdb");
    vdb_with_record(&good, &p, |v| v["levels"][1]["cell_size"] = serde_json::json!([0.1, 0.1, 0.1]));
    let e = format!("{:#}", load_vdb(&p, &Selection::all()).unwrap_err());
    assert!(e.contains("levels[1].cell_size = [0.1, 0.1, 0.1], but the domain and ratios give [0.0625"), "{e}");
    // A box of the record the grid does not hold: the grid reads as
    // background there, but the record must still pass its checks; a box
    // beyond i32 after the index offset is refused.
    let p = d.path().join("offset.vdb");
    vdb_with_record(&good, &p, |v| {
        v["levels"][2]["index_offset"] = serde_json::json!([-3000000000i64, 0, 0]);
    });
    let e = format!("{:#}", load_vdb(&p, &Selection::all()).unwrap_err());
    assert!(e.contains("levels[2] box 0") && e.contains("does not fit OpenVDB's 32-bit indices"), "{e}");
    // A field with fewer grids than levels.
    let p = d.path().join("grids.vdb");
    vdb_with_record(&good, &p, |v| drop(v["fields"][0]["grids"].as_array_mut().unwrap().pop()));
    let e = format!("{:#}", load_vdb(&p, &Selection::all()).unwrap_err());
    assert!(e.contains("field \"density\" lists 2 grids for 3 levels"), "{e}");
    // A grid name the file does not have.
    let p = d.path().join("name.vdb");
    vdb_with_record(&good, &p, |v| v["fields"][0]["grids"][1] = serde_json::json!("density_levelX"));
    let e = format!("{:#}", load_vdb(&p, &Selection::all()).unwrap_err());
    assert!(e.contains(s(&p)) && e.contains("field \"density\" level 1") && e.contains("density_levelX"), "{e}");

    // parse_record on its own, for the cases above and more.
    let rec = |f: &Edit| {
        let (_, stored) = amrcast::vdbio::read_layout(&good).unwrap();
        let mut v = serde_json::to_value(&stored).unwrap();
        f(&mut v);
        parse_record(&v.to_string(), Path::new("r.vdb")).map(|_| ()).map_err(|e| format!("{e:#}"))
    };
    rec(&|_| {}).unwrap();
    let bad: [(&Edit, &str); 5] = [
        (&|v| v["world"]["scale"] = serde_json::json!(0.0), "expected a positive finite scale"),
        (&|v| v["levels"] = serde_json::json!([]), "no levels"),
        (&|v| v["domain_dims"] = serde_json::json!([8, 0, 8]), "dimensions [8, 0, 8] must be positive"),
        (
            &|v| v["levels"][1]["boxes"][0]["dims"] = serde_json::json!([-4, 4, 4]),
            "level 1 box 0 [5..0, 5..8, 5..8] lies outside",
        ),
        (&|v| v["levels"][0]["ratio"] = serde_json::json!("two"), "is not a valid hierarchy record"),
    ];
    for (f, want) in bad {
        let e = rec(f).unwrap_err();
        assert!(e.starts_with("r.vdb: ") && e.contains(want), "expected {want:?} in {e}");
    }
}

// ---------------------------------------------------------------------------
// GDF

fn write_gdf(spec: &GdfSpec, p: &Path) {
    spec.write(p).unwrap_or_else(|e| panic!("writing {}: {e}", p.display()));
}

fn read_gdf_err(p: &Path) -> String {
    format!("{:#}", amrcast::amr::gdf::read_gdf(p, &Selection::all()).unwrap_err())
}

#[test]
fn gdf_files_that_lie_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("ok.gdf");
    write_gdf(&GdfSpec::one_grid([4, 4, 4]), &p);
    let h = amrcast::amr::gdf::read_gdf(&p, &Selection::all()).unwrap();
    assert_eq!(h.total_cells(), 64);

    // The data's shape disagrees with grid_dimensions.
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.data[0].2 = Table { shape: vec![4, 4, 3], values: vec![1.0; 48] };
    let p = d.path().join("shape.gdf");
    write_gdf(&spec, &p);
    let e = read_gdf_err(&p);
    assert!(
        e.contains(&format!("{}: /data/grid_0000000000/density has shape [4, 4, 3]", s(&p)))
            && e.contains("grid_dimensions[0] says [4, 4, 4], so expected [4, 4, 4]"),
        "{e}"
    );
    // A box outside the domain.
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.grid_left_index = Table::rows(&[[2i64, 0, 0]]);
    let p = d.path().join("outside.gdf");
    write_gdf(&spec, &p);
    let e = read_gdf_err(&p);
    assert!(
        e.contains("invalid AMR hierarchy: level 0 box 0 [2..5, 0..3, 0..3] lies outside the level's domain")
            && e.contains("(grid /data/grid_0000000000)"),
        "{e}"
    );
    // The root tables disagree on the number of grids.
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.grid_level = Table { shape: vec![2], values: vec![0, 0] };
    let p = d.path().join("count.gdf");
    write_gdf(&spec, &p);
    let e = read_gdf_err(&p);
    assert!(e.contains("grid_dimensions has 1, grid_left_index 1, grid_level 2"), "{e}");
    // Missing data for a listed field.
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.data.clear();
    let p = d.path().join("nodata.gdf");
    write_gdf(&spec, &p);
    let e = read_gdf_err(&p);
    assert!(e.contains("grid 0 (level 0, box [0..3, 0..3, 0..3]): cannot open group /data/grid_0000000000"), "{e}");
    // A non-integer refinement ratio, a 2-D file.
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.refine_by = vec![1.5];
    let p = d.path().join("ratio.gdf");
    write_gdf(&spec, &p);
    assert!(read_gdf_err(&p).contains("refine_by = 1.5; expected an integer ratio"));
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.int_attrs[0].1 = 2;
    let p = d.path().join("2d.gdf");
    write_gdf(&spec, &p);
    assert!(read_gdf_err(&p).contains("dimensionality = 2; only 3-D GDF files are supported"));
}

#[test]
fn gdf_claiming_1e12_cells_is_refused_before_allocating() {
    let d = tempfile::tempdir().unwrap();
    let mut spec = GdfSpec::one_grid([4, 4, 4]);
    spec.domain_dimensions = vec![10000; 3];
    spec.grid_dimensions = Table::rows(&[[10000i32; 3]]);
    spec.data.clear(); // nothing behind the claim
    let p = d.path().join("huge.gdf");
    write_gdf(&spec, &p);
    let t0 = Instant::now();
    let e = read_gdf_err(&p);
    assert!(
        e.contains(&format!("{}: grid_dimensions: the 1 grids to load hold 1000000000000 cells", s(&p)))
            && e.contains("(largest: grid_dimensions[0] = [10000, 10000, 10000])")
            && e.contains("needs 4.0 TB of memory, more than the"),
        "{e}"
    );
    assert!(t0.elapsed() < Duration::from_secs(10));
    // Dimensions beyond the reader's plausibility limit. A new path, not a
    // rewrite of the one just read: HDF5 opens without close-on-exec, so a
    // child another test spawns meanwhile can inherit the read's descriptor
    // and its file lock, and creating over a locked file fails with EAGAIN.
    spec.grid_dimensions = Table::rows(&[[i32::MAX; 3]]);
    let p = d.path().join("implausible.gdf");
    write_gdf(&spec, &p);
    assert!(read_gdf_err(&p).contains("is implausibly large"));
}

#[test]
fn truncated_and_corrupt_gdf_files_fail_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let good = d.path().join("ok.gdf");
    write_gdf(&GdfSpec::one_grid([8, 8, 8]), &good);
    let bytes = std::fs::read(&good).unwrap();
    let out = d.path().join("out");
    std::fs::create_dir(&out).unwrap();
    for cut in [0, 8, 100, bytes.len() / 2, bytes.len() - 100] {
        let p = d.path().join(format!("cut{cut}.gdf"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let o = amrcast(&["convert", s(&p), "-o", s(&out.join("x.vdb")), "--quiet"]);
        let e = fails_with(&o, &[s(&p)]);
        println!("GDF truncated to {cut} of {} bytes: {}", bytes.len(), e.trim());
    }
    // The superblock overwritten after the signature.
    let mut b = bytes.clone();
    for x in &mut b[8..64] {
        *x = 0xa5;
    }
    let p = d.path().join("super.gdf");
    std::fs::write(&p, &b).unwrap();
    fails_with(&amrcast(&["info", s(&p)]), &[s(&p), "cannot open as an HDF5 file"]);
    assert!(files(&out).is_empty(), "{:?}", files(&out));
}

// ---------------------------------------------------------------------------
// Plotfiles

fn plotfile(dir: &Path) -> PathBuf {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    let p = dir.join("plt00000");
    write_plotfile(&h, &p).unwrap();
    p
}

fn replace_in(p: &Path, from: &str, to: &str) {
    let t = std::fs::read_to_string(p).unwrap();
    assert!(t.contains(from), "{from:?} not in {}", p.display());
    std::fs::write(p, t.replacen(from, to, 1)).unwrap();
}

fn plt_err(p: &Path) -> String {
    format!("{:#}", read_plotfile(p, &Selection::all()).unwrap_err())
}

#[test]
fn truncated_corrupt_and_lying_plotfiles_fail_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let fresh = |name: &str| {
        let sub = d.path().join(name);
        std::fs::create_dir(&sub).unwrap();
        plotfile(&sub)
    };
    read_plotfile(&fresh("ok"), &Selection::all()).unwrap();

    // A truncated FAB file.
    let p = fresh("trunc");
    let fab = p.join("Level_1/Cell_D_00000");
    let n = std::fs::metadata(&fab).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&fab).unwrap().set_len(n - 100).unwrap();
    let e = plt_err(&p);
    assert!(e.contains(&format!("{}: truncated: FAB", fab.display())) && e.contains("needs bytes"), "{e}");
    // A FAB file cut inside its header line.
    std::fs::OpenOptions::new().write(true).open(&fab).unwrap().set_len(20).unwrap();
    let e = plt_err(&p);
    assert!(e.contains("no complete FAB header line") || e.contains("should start at byte"), "{e}");
    // A Header cut short, and one with binary junk.
    let p = fresh("header");
    let hdr = p.join("Header");
    let text = std::fs::read_to_string(&hdr).unwrap();
    let head: String = text.lines().take(10).map(|l| format!("{l}\n")).collect();
    std::fs::write(&hdr, head).unwrap();
    let e = plt_err(&p);
    assert!(e.contains(&format!("{}: line", hdr.display())) && e.contains("the file ends here; expected"), "{e}");
    std::fs::write(&hdr, b"HyperCLaw-V1.1\n\xff\xfe\x00junk\n").unwrap();
    assert!(plt_err(&p).contains("line 2: expected the number of variables"));
    // Cell_H lists a different number of boxes than the Header.
    let p = fresh("count");
    let cell_h = p.join("Level_2/Cell_H");
    replace_in(&cell_h, "(2 0\n", "(3 0\n");
    let e = plt_err(&p);
    assert!(e.contains("lists 3 boxes, but") && e.contains("says level 2 has 2 grids"), "{e}");
    // A box that disagrees with the Header's physical extents.
    let p = fresh("extent");
    let cell_h = p.join("Level_0/Cell_H");
    replace_in(&cell_h, "((0,0,0) (7,7,7) (0,0,0))", "((0,0,0) (7,7,9) (0,0,0))");
    let e = plt_err(&p);
    assert!(e.contains("the Header and Cell_H disagree about this box"), "{e}");
    // A FAB whose own header disagrees with Cell_H.
    let p = fresh("fabbox");
    let fab = p.join("Level_0/Cell_D_00000");
    let mut b = std::fs::read(&fab).unwrap();
    let at = b.windows(7).position(|w| w == b"(7,7,7)").unwrap();
    b[at..at + 7].copy_from_slice(b"(7,7,6)");
    std::fs::write(&fab, &b).unwrap();
    let e = plt_err(&p);
    assert!(e.contains("FAB 0 holds box ((0,0,0) (7,7,6) (0,0,0)), but"), "{e}");
    // Not a plotfile at all.
    let o = amrcast(&["info", s(d.path())]);
    fails_with(&o, &["a directory but not an AMReX plotfile"]);
}

#[test]
fn plotfile_claiming_1e12_cells_is_refused_before_allocating() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("plt");
    std::fs::create_dir_all(p.join("Level_0")).unwrap();
    let header = "HyperCLaw-V1.1\n1\ndensity\n3\n0\n0\n0 0 0\n1 1 1\n\n((0,0,0) (9999,9999,9999) (0,0,0))\n0\n\
                  0.0001 0.0001 0.0001\n0\n0\n0 1 0\n0\n0 1\n0 1\n0 1\nLevel_0/Cell\n";
    std::fs::write(p.join("Header"), header).unwrap();
    let cell_h = "1\n1\n1\n0\n(1 0\n((0,0,0) (9999,9999,9999) (0,0,0))\n)\n1\nFabOnDisk: Cell_D_00000 0\n";
    std::fs::write(p.join("Level_0/Cell_H"), cell_h).unwrap();
    std::fs::write(p.join("Level_0/Cell_D_00000"), "FAB tiny\n").unwrap();
    let t0 = Instant::now();
    let e = plt_err(&p);
    assert!(
        e.contains(&format!(
            "{}: level 0's 1 boxes (1000000000000 cells) x 1 fields",
            p.join("Level_0/Cell_H").display()
        )) && e.contains("needs 4.0 TB of memory"),
        "{e}"
    );
    assert!(t0.elapsed() < Duration::from_secs(10));
    // With a budget that allows it, the FAB file is found too short.
    let o = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["info", s(&p)])
        .env("AMRCAST_MAX_MEMORY", "8T")
        .output()
        .unwrap();
    fails_with(&o, &["Cell_D_00000", "FAB 0"]);
}

// ---------------------------------------------------------------------------
// Disks: full, read-only

/// A tmpfs mounted at `dir` for the life of the value (unmounted on drop).
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// Mounts a tmpfs of `size` (mount's syntax, e.g. "64k") at `dir`,
    /// read-only when `ro` (mounted writable, then remounted read-only).
    /// Panics, failing the test, when mounting is not permitted: these
    /// tests need root, as CI has.
    fn mount(dir: &Path, size: &str, ro: bool) -> Tmpfs {
        std::fs::create_dir_all(dir).unwrap();
        let run = |args: &[&str]| {
            let o = Command::new("mount").args(args).output().unwrap_or_else(|e| panic!("cannot run mount: {e}"));
            assert!(
                o.status.success(),
                "mount {args:?} failed: {}; the full-disk and read-only tests need root (CI runs tools/test as root)",
                String::from_utf8_lossy(&o.stderr).trim()
            );
        };
        run(&["-t", "tmpfs", "-o", &format!("size={size},mode=0755"), "tmpfs", s(dir)]);
        let m = Tmpfs { dir: dir.to_path_buf() };
        if ro {
            run(&["-o", "remount,ro", s(dir)]);
            // Root ignores permission bits, not a read-only mount.
            assert!(std::fs::write(dir.join("probe"), b"x").is_err(), "{} is still writable", dir.display());
        }
        m
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.dir).status();
    }
}

// Sequence normalisation (the default): a pre-pass and a sidecar, which
// must not outlive the frame that failed.
const BIG_FRAME: &str = r#"
[[output]]
camera = "main"
path = "out/big.exr"
pixel = "float"
compression = "none"
"#;

#[test]
fn full_disk_fails_cleanly_without_leftovers() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    let _m = Tmpfs::mount(&out, "64k", false);
    // A 128 x 128 float RGBA frame, uncompressed: 256 kB on a 64 kB disk.
    let text = SCENE
        .replace("resolution = [16, 16]", "resolution = [128, 128]")
        .replace("[[output]]\ncamera = \"main\"\npath = \"out/f.####.exr\"\n", BIG_FRAME);
    let (_, o) = render_text(d.path(), &text);
    let e = fails_with(&o, &["out/big.exr", "No space left on device"]);
    println!("render on a full tmpfs: {}", e.trim());
    assert_eq!(no_leftovers(&out), Vec::<String>::new());
    assert_eq!(files(&out), Vec::<String>::new(), "no partial frame, no sidecar of a frame that is not there");
    // Frame normalisation: the same.
    let (_, o) = render_text(
        d.path(),
        &text.replace("compression = \"none\"", "compression = \"none\"\nnormalization = \"frame\""),
    );
    fails_with(&o, &["out/big.exr", "No space left on device"]);
    assert_eq!(files(&out), Vec::<String>::new(), "frame mode: no frame, no sidecar");
    // convert onto the full disk.
    let target = out.join("g.vdb");
    let o = amrcast(&["convert", "synthetic:gauss:16", "-o", s(&target), "--quiet", "--compression", "none"]);
    let e = fails_with(&o, &["verifying", "g.vdb (it reads back wrong: a full disk?)"]);
    println!("convert on a full tmpfs: {}", e.trim());
    assert_eq!(files(&out), Vec::<String>::new(), "no partial .vdb");
    // A plotfile onto the full disk (the library writer, atomic too).
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    let e = format!("{:#}", write_plotfile(&h, &out.join("plt")).unwrap_err());
    assert!(e.contains("No space left on device") && e.contains("out/.plt.tmp-"), "{e}");
    assert_eq!(files(&out), Vec::<String>::new(), "no partial plotfile");
}

#[test]
fn full_stdout_is_an_error_not_a_panic() {
    // /dev/full: every write fails with ENOSPC.
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full");
    let o = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["info", "synthetic:gauss:8", "--json"])
        .stdout(Stdio::from(full))
        .output()
        .unwrap();
    fails_with(&o, &["cannot write to standard output", "No space left on device"]);
}

#[test]
fn read_only_output_directory_fails_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    let _m = Tmpfs::mount(&out, "1m", true);
    // The frame is named, not the normalisation sidecar (sequence
    // normalisation by default; the sidecar follows the frame).
    let (_, o) = render_text(d.path(), &SCENE);
    let e = fails_with(&o, &["cannot write", "out/f.0001.exr", "Read-only file system"]);
    assert!(!e.contains("normalization.json") && e.matches("cannot write").count() == 1, "{e}");
    println!("render into a read-only tmpfs: {}", e.trim());
    // At once: before the volume is read and the sequence's pre-pass rendered.
    let o = amrcast(&["render", s(&d.path().join("scene.toml"))]);
    let e = fails_with(&o, &["cannot write", "out/f.0001.exr", "Read-only file system"]);
    assert!(!e.contains("pre-pass"), "{e}");
    assert_eq!(files(&out), Vec::<String>::new());
    let o = amrcast(&["convert", "synthetic:gauss:8", "-o", s(&out.join("g.vdb")), "--quiet"]);
    fails_with(&o, &["cannot write", "out/g.vdb", "Read-only file system"]);
    // A subdirectory that cannot be created.
    let text = SCENE.replace("path = \"out/f.####.exr\"", "path = \"out/sub/f.exr\"");
    let (_, o) = render_text(d.path(), &text);
    fails_with(&o, &["cannot create", "out/sub", "Read-only file system"]);
    assert_eq!(files(&out), Vec::<String>::new());
}

// ---------------------------------------------------------------------------
// SIGINT

fn sigint(pid: u32) {
    // The shell's builtin kill: no dependency on procps.
    let st = Command::new("sh").args(["-c", &format!("kill -INT {pid}")]).status().expect("cannot run sh");
    assert!(st.success(), "kill -INT {pid} failed");
}

fn out_frames(out: &Path) -> Vec<String> {
    files(out).into_iter().filter(|n| n.ends_with(".exr")).collect()
}

static SEQUENCE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    common::gauss_volume(16)
        + r#"[camera.main]
type = "Camera"
lens = "perspective"
position = [0.5, 0.5, 2.0]
focus = [0.5, 0.5, 0.5]
resolution = [RES, RES]
[path.zoom]
camera = "main"
keys = [{ frame = 1, position = [0.5, 0.5, 2.0] }, { frame = FRAMES, position = [0.5, 0.5, 1.2] }]
[[output]]
camera = "main"
path = "out/f.####.exr"
"#
});

/// A single frame of `res` x `res` pixels.
fn one_frame(res: usize) -> String {
    SEQUENCE
        .replace("RES", &res.to_string())
        .replace("FRAMES", "2")
        .replace("path = \"out/f.####.exr\"", "path = \"out/f.####.exr\"\nframes = \"1\"")
}

#[test]
fn sigint_between_frames_stops_cleanly_and_resumes() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("seq.toml");
    std::fs::write(&scene, SEQUENCE.replace("RES", "96").replace("FRAMES", "12")).unwrap();
    let out = d.path().join("out");
    // Under a memory budget, which the resume command must keep.
    let child = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["render", s(&scene), "--quiet", "--memory", "64M"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !out.join("f.0002.exr").exists() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no frame appeared");
        std::thread::sleep(Duration::from_millis(5));
    }
    sigint(child.id());
    let t1 = Instant::now();
    let o = child.wait_with_output().unwrap();
    let stop_secs = t1.elapsed().as_secs_f64();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "exit code 130 after SIGINT; stderr:\n{e}");
    let done = out_frames(&out);
    assert!(done.len() >= 2 && done.len() < 12, "{done:?}");
    assert!(
        e.contains(&format!("amrcast: interrupted: {} of 12 frames completed", done.len()))
            && e.contains(&format!("Resume with `amrcast render {} --memory 67108864`", s(&scene))),
        "{e}"
    );
    assert_eq!(no_leftovers(&out), Vec::<String>::new(), "no temporary files");
    let want: Vec<String> = (1..=done.len()).map(|f| format!("f.{f:04}.exr")).collect();
    assert_eq!(done, want, "the completed frames, in order");
    for n in &done {
        amrcast::output::read_exr_rgba(&out.join(n)).unwrap_or_else(|e| panic!("{n}: {e:#}"));
    }
    println!("SIGINT after {} of 12 frames; stopped {stop_secs:.2} s after the signal", done.len());
    // Resume.
    let o = amrcast(&["render", s(&scene)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("({} already complete, skipped)", done.len())), "{}", stderr(&o));
    assert_eq!(out_frames(&out), (1..=12).map(|f| format!("f.{f:04}.exr")).collect::<Vec<_>>());
    assert_eq!(no_leftovers(&out), Vec::<String>::new());
}

#[test]
fn sigint_inside_a_frame_discards_it() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("one.toml");
    // One large frame, several seconds even in a release build.
    std::fs::write(&scene, one_frame(1400)).unwrap();
    let out = d.path().join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["render", s(&scene), "--quiet"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the output directory is made, just before the frame: the
    // volume is loaded, the normalisation pre-pass done and the frame itself
    // is being rendered.
    let t0 = Instant::now();
    while !out.exists() {
        assert!(t0.elapsed() < Duration::from_secs(120), "the pre-pass never finished");
        if let Some(st) = child.try_wait().unwrap() {
            panic!("amrcast ended before the signal: {st}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(300));
    sigint(child.id());
    let t1 = Instant::now();
    let o = child.wait_with_output().unwrap();
    let stop_secs = t1.elapsed().as_secs_f64();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(e.contains("interrupted: 0 of 1 frames completed; the frame in progress was discarded"), "{e}");
    assert_eq!(out_frames(&out), Vec::<String>::new(), "no frame written");
    assert!(!out.join("f.normalization.json").exists(), "no sidecar for a frame not written");
    assert_eq!(no_leftovers(&out), Vec::<String>::new(), "no temporary files");
    println!("SIGINT inside a 1400x1400 frame: stopped {stop_secs:.2} s after the signal");
    assert!(stop_secs < 30.0, "took {stop_secs:.1} s to stop");
}

#[test]
fn second_sigint_ends_at_once() {
    // The handler is armed by the first SIGINT: the second terminates with
    // 130 even if the run were stuck. Stderr has at most the clean message.
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("one.toml");
    std::fs::write(&scene, one_frame(1400)).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["render", s(&scene), "--quiet"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The output directory appears after the handler is installed (after
    // the pre-pass, before the frame), so the first SIGINT is not the
    // default action.
    let t0 = Instant::now();
    while !d.path().join("out").exists() {
        assert!(t0.elapsed() < Duration::from_secs(120), "the run never started");
        std::thread::sleep(Duration::from_millis(5));
    }
    sigint(child.id());
    sigint(child.id());
    let st = child.wait().unwrap();
    assert_eq!(st.code(), Some(130), "{st}");
}

#[test]
fn a_rerun_of_complete_frames_says_so_and_how_to_render_again() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("scene.toml");
    std::fs::write(&p, &*SCENE).unwrap();
    let first = amrcast(&["render", s(&p)]);
    assert!(first.status.success(), "{}", stderr(&first));
    let again = amrcast(&["render", s(&p)]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(
        stderr(&again).contains("the one frame is already complete (use --force to render again)"),
        "{}",
        stderr(&again)
    );
}

#[test]
fn half_exrs_that_lose_the_picture_are_warned_about() {
    let d = tempfile::tempdir().unwrap();
    let scene = |emission: &str, pixel: &str| {
        let transfer = format!(r#"colormap = {{ name = "viridis", emission = {emission}, absorption = 1.0 }}"#);
        let text = format!(
            "{}[camera.main]\ntype = \"Camera\"\nposition = [0.5, 0.5, 2.0]\nfocus = [0.5, 0.5, 0.5]\nresolution = [16, 16]\n\
             [[output]]\ncamera = \"main\"\npath = \"out/f.exr\"\n{pixel}",
            common::gauss_volume_with(8, &transfer)
        );
        let p = d.path().join("scene.toml");
        std::fs::write(&p, text).unwrap();
        let o = amrcast(&["render", s(&p), "--force"]);
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    // Bright (emission per unit length in a small domain's units, as cgs data gives it).
    let e = scene("1e9", "");
    assert!(e.contains("f.exr: ") && e.contains("exceed half's largest, 65504, and are clamped"), "{e}");
    assert!(e.contains("set pixel = \"float\""), "{e}");
    assert!(!scene("1e9", "pixel = \"float\"").contains("half"));
    assert!(!scene("1e9", "normalization = \"frame\"\napply_normalization = true").contains("half's"));
    // Faint: below half's normal range.
    let e = scene("1e-9", "");
    assert!(e.contains("is below half's normal range"), "{e}");
    // An ordinary picture says nothing.
    assert!(!scene("1.0", "").contains("half"), "{}", scene("1.0", ""));
}

#[test]
fn a_transfer_range_that_misses_the_data_is_warned_about() {
    let d = tempfile::tempdir().unwrap();
    let render = |range: &str| {
        let text = SCENE.replace("range = [-3.0, 3.0]", range);
        let p = d.path().join("scene.toml");
        std::fs::write(&p, text).unwrap();
        let o = amrcast(&["render", s(&p), "--force"]);
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    // The gauss density spans 1e-3 .. 1e3: a range written for cgs values misses it.
    let e = render("range = [-27.0, -24.0]");
    assert!(e.contains("warning: the transfer function is zero over every value of the field (transfer.range [-27, -24], scale \"log\")"), "{e}");
    assert!(!render("range = [-3.0, 3.0]").contains("zero over every value"));
}

#[test]
fn dwaa_on_value_aovs_is_warned_about() {
    let d = tempfile::tempdir().unwrap();
    let text = SCENE.replace(
        "path = \"out/f.####.exr\"",
        "path = \"out/f.####.exr\"\ncompression = \"dwaa\"\naovs = [\"depth\", \"transmittance\"]",
    );
    let (p, o) = render_text(d.path(), &text);
    assert!(o.status.success(), "{}", stderr(&o));
    let want = format!("{}: line 16, column 15: output 1: compression = \"dwaa\"", s(&p));
    assert!(
        stderr(&o).contains(&want) && stderr(&o).contains("stores the transmittance AOV lossily"),
        "{}",
        stderr(&o)
    );
    let (_, o) = render_text(
        d.path(),
        &text.replace("\"transmittance\"", "\"depth\"").replace("[\"depth\", \"depth\"]", "[\"depth\"]"),
    );
    assert!(!stderr(&o).contains("lossily"), "{}", stderr(&o));
}
