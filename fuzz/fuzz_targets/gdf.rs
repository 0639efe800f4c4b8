//! The GDF reader on structured input: arbitrary metadata (refinement,
//! domain, grid tables, dataset shapes, units) written as a *well-formed*
//! HDF5 file, then read back with `read_gdf`. Raw bytes are not fed to
//! HDF5's C library, which is not hardened against corrupt files; what is
//! fuzzed is our reading and validation of what a file says.
#![no_main]

use std::path::PathBuf;

use amrcast::amr::gdf::{gdf_fields, read_gdf};
use amrcast::amr::Selection;
use arbitrary::Arbitrary;
use libfuzzer_sys::fuzz_target;

#[path = "../gdf_write.rs"]
mod gdf_write;
use gdf_write::{GdfSpec, Table};

#[derive(Arbitrary, Debug, Clone, Copy)]
enum Int {
    Small(i8),
    Any(i64),
}

impl Int {
    fn get(self) -> i64 {
        match self {
            Int::Small(v) => v as i64,
            Int::Any(v) => v,
        }
    }
}

#[derive(Arbitrary, Debug)]
struct Data {
    field: u8,
    /// 0: the grid's dims; 1: z-slowest; 2: flat; else `shape`.
    kind: u8,
    shape: Vec<u8>,
}

#[derive(Arbitrary, Debug)]
struct Grid {
    dims: [Int; 3],
    left: [Int; 3],
    level: Int,
    data: Vec<Data>,
}

#[derive(Arbitrary, Debug)]
struct Input {
    refine_by: Vec<f64>,
    domain_dims: Vec<Int>,
    left: Vec<f64>,
    right: Vec<f64>,
    attrs: Vec<(u8, Int)>,
    grids: Vec<Grid>,
    /// Drops a row from one of the root tables (0: none).
    break_table: u8,
    fields: Vec<(u8, Option<String>)>,
    field_types: bool,
    length_unit: Option<(f64, Option<String>)>,
    max_level: Option<u8>,
    select: Option<Vec<u8>>,
}

const NAMES: [&str; 4] = ["density", "temperature", "velocity_x", "particle_mass"];
const ATTRS: [&str; 4] = ["dimensionality", "num_ghost_zones", "geometry", "field_ordering"];

fn path() -> PathBuf {
    let dir = if std::path::Path::new("/dev/shm").is_dir() { "/dev/shm" } else { "/tmp" };
    PathBuf::from(format!("{dir}/amrcast-fuzz-gdf-{}.gdf", std::process::id()))
}

fuzz_target!(|inp: Input| {
    let grids: Vec<&Grid> = inp.grids.iter().take(6).collect();
    let mut dims: Vec<[i32; 3]> = grids.iter().map(|g| g.dims.map(|d| d.get() as i32)).collect();
    let mut lefts: Vec<[i64; 3]> = grids.iter().map(|g| g.left.map(|v| v.get())).collect();
    let mut levels: Vec<i32> = grids.iter().map(|g| g.level.get() as i32).collect();
    match inp.break_table % 4 {
        1 => drop(dims.pop()),
        2 => drop(lefts.pop()),
        3 => drop(levels.pop()),
        _ => {}
    }
    let mut data = Vec::new();
    for (gi, g) in grids.iter().enumerate() {
        let d = g.dims.map(|d| (d.get() as i32).max(0) as usize);
        for dd in g.data.iter().take(3) {
            let shape = match dd.kind % 4 {
                0 => d.to_vec(),
                1 => vec![d[2], d[1], d[0]],
                2 => vec![d.iter().try_fold(1usize, |a, &v| a.checked_mul(v)).unwrap_or(usize::MAX)],
                _ => dd.shape.iter().take(4).map(|&v| v as usize).collect(),
            };
            let n = shape.iter().try_fold(1usize, |a, &v| a.checked_mul(v)).unwrap_or(usize::MAX);
            if n > 4096 || shape.is_empty() {
                continue; // the dataset is missing: an error path of its own
            }
            let values = (0..n).map(|i| i as f64).collect();
            data.push((gi, NAMES[dd.field as usize % 4].to_string(), Table { shape, values }));
        }
    }
    let spec = GdfSpec {
        refine_by: inp.refine_by.iter().take(4).copied().collect(),
        domain_dimensions: inp.domain_dims.iter().take(4).map(|v| v.get()).collect(),
        domain_left_edge: inp.left.iter().take(4).copied().collect(),
        domain_right_edge: inp.right.iter().take(4).copied().collect(),
        int_attrs: inp.attrs.iter().take(4).map(|(k, v)| (ATTRS[*k as usize % 4].to_string(), v.get())).collect(),
        grid_dimensions: Table::rows(&dims),
        grid_left_index: Table::rows(&lefts),
        grid_level: Table { shape: vec![levels.len()], values: levels },
        field_types: inp.field_types.then(|| {
            inp.fields.iter().take(4).map(|(k, u)| (NAMES[*k as usize % 4].to_string(), u.clone())).collect()
        }),
        data,
        length_unit: inp.length_unit.clone(),
    };
    let p = path();
    let _ = std::fs::remove_file(&p);
    if spec.write(&p).is_err() {
        return; // HDF5 refused to write it (e.g. a string with a NUL)
    }
    let _ = gdf_fields(&p);
    let sel = Selection {
        fields: inp.select.as_ref().map(|s| s.iter().take(3).map(|&k| NAMES[k as usize % 4].to_string()).collect()),
        max_level: inp.max_level.map(|m| m as usize),
    };
    if let Ok(h) = read_gdf(&p, &sel) {
        h.validate().expect("read_gdf returned an invalid hierarchy");
    }
    let _ = std::fs::remove_file(&p);
});
