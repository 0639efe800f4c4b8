//! yt-made GDF fixtures and yt's reference view of them
//! (`tools/oracles/make_gdf.py`), shared by the GDF tests.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use amrcast::amr::{Hierarchy, IndexBox, Selection};

#[derive(serde::Deserialize)]
pub struct Reference {
    pub yt_version: String,
    pub domain_left_edge: [f64; 3],
    pub domain_right_edge: [f64; 3],
    pub domain_dimensions: [i64; 3],
    pub refine_by: i64,
    pub max_level: usize,
    pub length_unit: String,
    pub field_units: BTreeMap<String, String>,
    pub grids: Vec<RefGrid>,
    pub gdf_frontend_agrees: bool,
}

#[derive(serde::Deserialize)]
pub struct RefGrid {
    pub id: usize,
    pub level: usize,
    pub left_index: [i64; 3],
    pub dims: [i64; 3],
    pub fields: BTreeMap<String, Vec<f64>>,
}

impl RefGrid {
    pub fn bx(&self) -> IndexBox {
        IndexBox::new(self.left_index, self.dims)
    }
}

impl Reference {
    /// (level, index within the level) of each file grid, in file order.
    pub fn placement(&self) -> Vec<(usize, usize)> {
        let mut count = vec![0usize; self.max_level + 1];
        self.grids
            .iter()
            .map(|g| {
                count[g.level] += 1;
                (g.level, count[g.level] - 1)
            })
            .collect()
    }
}

/// Runs `python3 tools/oracles/make_gdf.py DIR [VARIANT ...]`; panics with a
/// clear message when python3, yt or h5py is missing or the script fails.
pub fn make_gdf(dir: &Path, variants: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/oracles/make_gdf.py");
    let out = Command::new("python3").arg(&script).arg(dir).args(variants).output().unwrap_or_else(|e| {
        panic!(
            "cannot run python3 ({e}): the GDF tests need python3 with yt 4.x, h5py and numpy \
             to write their fixtures ({})",
            script.display()
        )
    });
    assert!(
        out.status.success(),
        "{} {} failed ({}); the GDF tests need python3 with yt 4.x, h5py and numpy.\nstdout:\n{}\nstderr:\n{}",
        script.display(),
        variants.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn fixture(variants: &[&str]) -> (tempfile::TempDir, PathBuf, Reference) {
    let dir = tempfile::tempdir().expect("tempdir");
    make_gdf(dir.path(), variants);
    let gdf = dir.path().join("amr.gdf");
    let json = std::fs::read_to_string(dir.path().join("amr.reference.json")).expect("reference JSON");
    let r: Reference = serde_json::from_str(&json).expect("parse reference JSON");
    assert!(r.gdf_frontend_agrees);
    (dir, gdf, r)
}

pub fn sel(fields: Option<&[&str]>, max_level: Option<usize>) -> Selection {
    Selection { fields: fields.map(|f| f.iter().map(|s| s.to_string()).collect()), max_level }
}

/// Compares boxes, levels, ratios and domain with the reference.
pub fn check_structure(h: &Hierarchy, r: &Reference, max_level: usize) {
    assert_eq!(h.source, "gdf");
    assert_eq!(h.domain_left, r.domain_left_edge);
    assert_eq!(h.domain_right, r.domain_right_edge);
    assert_eq!(h.domain_dims, r.domain_dimensions);
    assert_eq!(h.length_unit, r.length_unit);
    assert_eq!(h.levels.len(), max_level + 1, "levels");
    for (l, level) in h.levels.iter().enumerate() {
        assert_eq!(level.ratio, if l == 0 { 1 } else { r.refine_by }, "level {l} ratio");
        let want: Vec<IndexBox> = r.grids.iter().filter(|g| g.level == l).map(RefGrid::bx).collect();
        assert_eq!(level.boxes, want, "level {l} boxes");
    }
}

/// Every cell equals the reference float64 rounded to f32 (NaN matches NaN);
/// returns the max relative difference to the float64 values.
pub fn check_values(h: &Hierarchy, r: &Reference, field: &str) -> f64 {
    let f = h.field(field).unwrap_or_else(|| panic!("no field {field}"));
    assert_eq!(f.info.units, r.field_units[field], "units of {field}");
    let mut max_rel = 0f64;
    for (g, (l, b)) in r.grids.iter().zip(r.placement()) {
        if l >= h.levels.len() {
            continue;
        }
        let want = &g.fields[field];
        let got = &f.levels[l][b];
        assert_eq!(got.len(), want.len(), "{field} grid {} length", g.id);
        for (c, (&a, &w)) in got.iter().zip(want).enumerate() {
            let w32 = w as f32;
            assert!(
                a == w32 || (a.is_nan() && w.is_nan()),
                "{field} grid {} (level {l} box {b}) cell {c}: read {a:e}, yt has {w:e} (as f32 {w32:e})",
                g.id
            );
            if w.is_finite() && w != 0.0 {
                max_rel = max_rel.max(((a as f64 - w) / w).abs());
            }
        }
    }
    max_rel
}
