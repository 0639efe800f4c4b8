//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod example_scenes;
pub mod yt_gdf;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use amrcast::amr::{synthetic, Hierarchy, IndexBox, Level};

/// The `[volume]` and `[transfer]` tables the CLI tests share: the
/// built-in 3-level Gaussian (`n`³ root cells), viridis over log density
/// −3 .. 3. Seven lines, so a test's own tables start at line 8.
pub fn gauss_volume(n: u32) -> String {
    gauss_volume_with(n, r#"colormap = { name = "viridis", emission = 1.0, absorption = 1.0 }"#)
}

/// [`gauss_volume`] with another transfer-function key over the same log
/// range (`layers = [...]`, `colormap = ...`, `points = [...]`).
pub fn gauss_volume_with(n: u32, transfer: &str) -> String {
    format!("[volume]\nfile = \"synthetic:gauss:{n}\"\nfield = \"density\"\n[transfer]\nscale = \"log\"\nrange = [-3.0, 3.0]\n{transfer}\n")
}

/// A scene file's text: [`gauss_volume`] at 8³ root cells, then `rest`
/// (cameras, paths, outputs, render settings).
pub fn gauss_scene(rest: &str) -> String {
    format!("{}{rest}", gauss_volume(8))
}

/// One level of `n`³ cells over the unit cube, its field `density` the
/// cell-centre values of `f`.
pub fn unit_cube(n: i64, f: &(dyn Fn([f64; 3]) -> f64 + Sync)) -> Hierarchy {
    let mut h = Hierarchy {
        domain_left: [0.0; 3],
        domain_right: [1.0; 3],
        domain_dims: [n; 3],
        length_unit: "code_length".into(),
        levels: vec![Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], [n; 3])] }],
        fields: vec![],
        source: "test".into(),
    };
    h.fields.push(synthetic::sample(&h, "density", "", f));
    h
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs the `amrcast` binary built for this test run.
pub fn amrcast(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_amrcast")).args(args).output().expect("cannot start amrcast")
}

/// A process's standard error, as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs an oracle script and returns its stdout. A missing interpreter or
/// module fails the test (tools/test installs them); it never skips.
pub fn oracle(python: &str, script: &str, args: &[&str]) -> String {
    let path = repo().join("tools/oracles").join(script);
    let out = Command::new(python).arg(&path).args(args).output().unwrap_or_else(|e| {
        panic!("cannot run {python} {} ({e}); run tools/test to install the oracles", path.display())
    });
    assert!(
        out.status.success(),
        "{python} {} {args:?} failed (run tools/test to install the oracles):\n{}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("oracle output is UTF-8")
}

/// Asserts two hierarchies are equal, comparing values bit for bit (so NaN
/// payloads count) and naming the first difference.
pub fn assert_same_hierarchy(a: &Hierarchy, b: &Hierarchy) {
    assert_eq!(a.domain_left, b.domain_left, "domain_left");
    assert_eq!(a.domain_right, b.domain_right, "domain_right");
    assert_eq!(a.domain_dims, b.domain_dims, "domain_dims");
    assert_eq!(a.levels, b.levels, "levels and boxes");
    assert_eq!(a.field_names(), b.field_names(), "fields");
    for (fa, fb) in a.fields.iter().zip(&b.fields) {
        assert_eq!(fa.info, fb.info);
        for (l, (la, lb)) in fa.levels.iter().zip(&fb.levels).enumerate() {
            for (i, (ba, bb)) in la.iter().zip(lb).enumerate() {
                assert_eq!(ba.len(), bb.len());
                if let Some(c) = (0..ba.len()).find(|&c| ba[c].to_bits() != bb[c].to_bits()) {
                    panic!("field {} level {l} box {i} cell {c}: {} != {}", fa.info.name, ba[c], bb[c]);
                }
            }
        }
    }
}

/// A `.vdb` file's bytes without the 36-character UUID OpenVDB writes
/// into every file's header (two writes of the same grids differ there
/// only).
#[allow(dead_code)]
pub fn vdb_bytes_without_uuid(p: &Path) -> Vec<u8> {
    let bytes = std::fs::read(p).unwrap();
    let at = bytes.windows(4).position(|w| w.iter().all(|b| b.is_ascii_hexdigit())).unwrap();
    let uuid = std::str::from_utf8(&bytes[at..at + 36]).unwrap();
    assert!(uuid.split('-').map(str::len).eq([8, 4, 4, 4, 12]), "{}: {uuid}", p.display());
    [&bytes[..at], &bytes[at + 36..]].concat()
}

pub fn no_leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

/// Exports `scene` to the stage `stage` (`amrcast export-usd`) and adds a
/// second RenderSettings prim, `/Render/Alt`, that renders the export's
/// product `product` (`output1`, …) from `camera` at `resolution`.
#[allow(dead_code)] // not every test crate that shares this module uses it
pub fn export_with_alt_settings(scene: &Path, stage: &Path, camera: &str, resolution: [u32; 2], product: &str) {
    let o = amrcast(&["export-usd", scene.to_str().unwrap(), "-o", stage.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(stage).unwrap();
    let at = text.find("    def Scope \"Products\"").expect("the export's products scope");
    let alt = format!(
        "    def RenderSettings \"Alt\"\n    {{\n        rel camera = <{camera}>\n        \
         uniform int2 resolution = ({}, {})\n        rel products = [</Render/Products/{product}>]\n    }}\n\n",
        resolution[0], resolution[1]
    );
    std::fs::write(stage, format!("{}{alt}{}", &text[..at], &text[at..])).unwrap();
}
