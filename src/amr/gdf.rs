//! Reader for yt's Grid Data Format (GDF, HDF5).
//!
//! Layout read (as written by `yt.utilities.grid_data_format.writer.write_to_gdf`
//! in yt 4.4; checked with h5dump on its output):
//!
//! - root datasets `grid_dimensions` (N x 3, int32), `grid_left_index`
//!   (N x 3, int64, in the grid's own level index space), `grid_level` (N,
//!   int32); `grid_parent_id` (float64, all -1 from yt) is ignored, nesting
//!   comes from the boxes;
//! - `/data/grid_%010d/<field>`: float64, shape `grid_dimensions[i]`, C order
//!   x slowest (`field_ordering` = 1 means stored z slowest, and is
//!   transposed here, as yt's GDF frontend does);
//! - `/simulation_parameters` attributes `refine_by`, `domain_dimensions`,
//!   `domain_left_edge`, `domain_right_edge` (int64 / float64), and optional
//!   `dimensionality`, `num_ghost_zones`, `field_ordering`, `geometry`;
//! - `/field_types/<field>` groups with a `field_units` attribute
//!   (fixed-length ASCII from yt, `"None"` when the field has no units);
//! - `/dataset_units/length_unit`: a float64 scalar dataset with a `unit`
//!   attribute (variable-length UTF-8 from yt).
//!
//! String attributes are read whatever their HDF5 string type (fixed or
//! variable length, ASCII or UTF-8), by inspecting the type descriptor.

use std::path::Path;

use anyhow::{anyhow, bail, ensure, Context, Result};
use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};

use crate::amr::limits::check_memory;
use crate::amr::{Field, FieldInfo, Hierarchy, HierarchyError, IndexBox, Level, Selection};

/// Longest fixed-length string attribute accepted (bytes).
const MAX_FIXED_STRING: usize = 4096;

/// One grid as the root datasets describe it.
#[derive(Debug, Clone, Copy)]
struct GridMeta {
    level: usize,
    bx: IndexBox,
}

/// Everything but the field data.
struct Meta {
    domain_left: [f64; 3],
    domain_right: [f64; 3],
    domain_dims: [i64; 3],
    refine_by: i64,
    /// 0: C order x slowest (yt's writer); 1: z slowest.
    field_ordering: i64,
    grids: Vec<GridMeta>,
    length_unit: String,
}

/// Lists the mesh fields of a GDF file and their units, without reading data.
pub fn gdf_fields(path: &Path) -> Result<Vec<FieldInfo>> {
    let p = path.display().to_string();
    let file = open(path)?;
    list_fields(&file, &p)
}

/// Reads a GDF file into a validated [`Hierarchy`], loading only the fields
/// and levels `sel` asks for.
pub fn read_gdf(path: &Path, sel: &Selection) -> Result<Hierarchy> {
    let reader = GdfLevels::open(path, sel)?;
    reader.check_memory()?;
    let mut h = reader.geometry.clone();
    for l in 0..h.levels.len() {
        for (f, values) in reader.level(l)?.into_iter().enumerate() {
            h.fields[f].levels[l] = values;
        }
    }
    h.validate().map_err(|e| invalid(&reader.p, &e, &reader.grid_of))?;
    Ok(h)
}

/// A GDF file opened for reading level by level: its validated geometry
/// (fields named, without values) first, then each level's values on
/// request, so a converter holds one level at a time
/// ([`crate::vdbio::LevelWriter`]).
pub struct GdfLevels {
    p: String,
    file: hdf5::File,
    meta: Meta,
    /// The hierarchy the selection loads, without values (`fields` hold
    /// one empty vector per level).
    pub geometry: Hierarchy,
    /// The file grid of every box, per level (file order within a level).
    grid_of: Vec<Vec<usize>>,
}

impl GdfLevels {
    /// Opens `path` for the fields and levels of `sel` and checks the
    /// hierarchy's structure before any data is read.
    pub fn open(path: &Path, sel: &Selection) -> Result<GdfLevels> {
        let p = path.display().to_string();
        let file = open(path)?;
        let meta = read_meta(&file, &p)?;
        let infos = list_fields(&file, &p)?;
        let available: Vec<String> = infos.iter().map(|f| f.name.clone()).collect();
        let wanted = sel.pick_fields(&available, &p)?;

        // Boxes per level (file order within a level), and which file grid
        // each level box came from (for error messages and reading).
        let loaded: Vec<(usize, GridMeta)> =
            meta.grids.iter().copied().enumerate().filter(|(_, g)| sel.wants_level(g.level)).collect();
        let nlevels = loaded.iter().map(|(_, g)| g.level + 1).max().unwrap_or(0);
        if nlevels == 0 {
            bail!("{p}: no grids to load (the file lists {} grids)", meta.grids.len());
        }
        let mut levels: Vec<Level> =
            (0..nlevels).map(|l| Level { ratio: if l == 0 { 1 } else { meta.refine_by }, boxes: Vec::new() }).collect();
        let mut grid_of: Vec<Vec<usize>> = vec![Vec::new(); nlevels];
        for &(gi, g) in &loaded {
            levels[g.level].boxes.push(g.bx);
            grid_of[g.level].push(gi);
        }
        let mut geometry = Hierarchy {
            domain_left: meta.domain_left,
            domain_right: meta.domain_right,
            domain_dims: meta.domain_dims,
            length_unit: meta.length_unit.clone(),
            levels,
            fields: Vec::new(),
            source: "gdf".into(),
        };
        // Check the structure before reading any data.
        geometry.validate().map_err(|e| invalid(&p, &e, &grid_of))?;
        geometry.fields = wanted
            .iter()
            .map(|name| {
                let units = infos.iter().find(|f| &f.name == name).map(|f| f.units.clone()).unwrap_or_default();
                Field { info: FieldInfo { name: name.clone(), units }, levels: vec![Vec::new(); nlevels] }
            })
            .collect();
        Ok(GdfLevels { p, file, meta, geometry, grid_of })
    }

    /// Refuses a selection whose values would not fit in memory (the
    /// whole of it: a converter writing level by level still holds every
    /// level's grids until the file is written), before any is read.
    pub fn check_memory(&self) -> Result<()> {
        let h = &self.geometry;
        check_memory(
            h.total_cells() as u128 * h.fields.len() as u128 * 4,
            format_args!(
                "{}: grid_dimensions: the {} grids to load hold {} cells (largest: {}) x {} fields of 4-byte values",
                self.p,
                self.grid_of.iter().map(Vec::len).sum::<usize>(),
                h.total_cells(),
                self.largest(),
                h.fields.len()
            ),
        )
    }

    /// The largest grid to load, for messages.
    fn largest(&self) -> String {
        let all = self.grid_of.iter().flatten();
        all.max_by_key(|&&gi| self.meta.grids[gi].bx.cells())
            .map_or_else(String::new, |&gi| format!("grid_dimensions[{gi}] = {:?}", self.meta.grids[gi].bx.dims))
    }

    /// The values of level `l`: per field, one vector per box (x slowest).
    pub fn level(&self, l: usize) -> Result<Vec<Vec<Vec<f32>>>> {
        let p = &self.p;
        let level = &self.geometry.levels[l];
        let cells: u64 = level.boxes.iter().map(|b| b.cells()).sum();
        check_memory(
            cells as u128 * self.geometry.fields.len() as u128 * 4,
            format_args!(
                "{p}: grid_dimensions: level {l}'s {} grids hold {cells} cells x {} fields of 4-byte values",
                level.boxes.len(),
                self.geometry.fields.len()
            ),
        )?;
        let mut out: Vec<Vec<Vec<f32>>> = vec![Vec::with_capacity(level.boxes.len()); self.geometry.fields.len()];
        for &gi in &self.grid_of[l] {
            crate::monitor::check()?; // grid by grid, as long loops do
            let g = self.meta.grids[gi];
            let gpath = grid_path(gi);
            let group = self.file.group(&gpath).map_err(|e| {
                anyhow!("{p}: grid {gi} (level {}, box {}): cannot open group {gpath}: {e}", g.level, g.bx)
            })?;
            for (f, field) in self.geometry.fields.iter().enumerate() {
                out[f].push(read_field(&group, p, gi, &g, &field.info.name, self.meta.field_ordering)?);
            }
        }
        Ok(out)
    }
}

fn open(path: &Path) -> Result<hdf5::File> {
    if !path.exists() {
        bail!("{}: no such file", path.display());
    }
    // Read-only, so without HDF5's file lock: the lock is an flock on the
    // descriptor, which a process forked meanwhile (any subprocess another
    // thread starts) inherits and holds until it exits, so a file just
    // written could not be opened ("unable to lock file, errno = 11"); on
    // network filesystems the lock often fails outright.
    hdf5::File::with_options()
        .with_fapl(|fapl| fapl.file_locking(false))
        .open(path)
        .map_err(|e| anyhow!("{}: cannot open as an HDF5 file (truncated, corrupt or not HDF5?): {e}", path.display()))
}

fn grid_path(gi: usize) -> String {
    format!("/data/grid_{gi:010}")
}

/// Wraps a validation error with the file name and the file grids involved.
fn invalid(p: &str, e: &HierarchyError, grid_of: &[Vec<usize>]) -> anyhow::Error {
    let g = |level: usize, index: usize| {
        grid_of.get(level).and_then(|v| v.get(index)).map_or_else(|| "?".to_string(), |&gi| grid_path(gi))
    };
    let which = match e {
        HierarchyError::Overlap { level, a, b, .. } => format!(" (grids {} and {})", g(*level, *a), g(*level, *b)),
        HierarchyError::NotNested { level, index, .. }
        | HierarchyError::BoxOutsideDomain { level, index, .. }
        | HierarchyError::DataShape { level, index, .. } => format!(" (grid {})", g(*level, *index)),
        _ => String::new(),
    };
    anyhow!("{p}: invalid AMR hierarchy: {e}{which}")
}

fn read_meta(file: &hdf5::File, p: &str) -> Result<Meta> {
    let sp = file
        .group("simulation_parameters")
        .map_err(|e| anyhow!("{p}: no /simulation_parameters group (not a GDF file?): {e}"))?;
    let sp_name = "/simulation_parameters";

    // Read as numbers so that a non-integer ratio is an error, not truncated.
    let refine = attr_f64s(&sp, "refine_by").with_context(|| format!("{p}: {sp_name}"))?;
    let refine_by = match refine.as_slice() {
        [r] => *r,
        [a, rest @ ..] if rest.iter().all(|r| r == a) => *a,
        other => bail!("{p}: {sp_name} refine_by = {other:?}; only one ratio for all axes is supported"),
    };
    ensure!(
        refine_by.fract() == 0.0 && (1.0..=1024.0).contains(&refine_by),
        "{p}: {sp_name} refine_by = {refine_by}; expected an integer ratio (2, 4, ...)"
    );
    let refine_by = refine_by as i64;
    let domain_dims = three(&attr_i64s(&sp, "domain_dimensions").with_context(|| format!("{p}: {sp_name}"))?)
        .with_context(|| format!("{p}: {sp_name} domain_dimensions"))?;
    let domain_left = three(&attr_f64s(&sp, "domain_left_edge").with_context(|| format!("{p}: {sp_name}"))?)
        .with_context(|| format!("{p}: {sp_name} domain_left_edge"))?;
    let domain_right = three(&attr_f64s(&sp, "domain_right_edge").with_context(|| format!("{p}: {sp_name}"))?)
        .with_context(|| format!("{p}: {sp_name} domain_right_edge"))?;
    let optional = |name: &str| -> Result<Option<i64>> {
        if !has_attr(&sp, name) {
            return Ok(None);
        }
        let v = attr_i64s(&sp, name).with_context(|| format!("{p}: {sp_name}"))?;
        match v.as_slice() {
            [x] => Ok(Some(*x)),
            _ => bail!("{p}: {sp_name} attribute {name} = {v:?}, expected one integer"),
        }
    };
    if let Some(d) = optional("dimensionality")? {
        ensure!(d == 3, "{p}: {sp_name} dimensionality = {d}; only 3-D GDF files are supported");
    }
    if let Some(n) = optional("num_ghost_zones")? {
        ensure!(n == 0, "{p}: {sp_name} num_ghost_zones = {n}; grids with ghost zones are not supported");
    }
    if let Some(g) = optional("geometry")? {
        ensure!(g == 0, "{p}: {sp_name} geometry = {g}; only cartesian (0) is supported");
    }
    let field_ordering = optional("field_ordering")?.unwrap_or(0);
    ensure!(
        field_ordering == 0 || field_ordering == 1,
        "{p}: {sp_name} field_ordering = {field_ordering}; expected 0 (x slowest) or 1 (z slowest)"
    );

    let dims = read_table(file, p, "grid_dimensions", 3)?;
    let lefts = read_table(file, p, "grid_left_index", 3)?;
    let lev = read_table(file, p, "grid_level", 1)?;
    ensure!(
        dims.len() == lefts.len() && dims.len() == lev.len(),
        "{p}: the root datasets disagree on the number of grids: grid_dimensions has {}, grid_left_index {}, grid_level {}",
        dims.len(),
        lefts.len(),
        lev.len()
    );
    let mut grids = Vec::with_capacity(dims.len());
    for (gi, ((d, lo), l)) in dims.iter().zip(&lefts).zip(&lev).enumerate() {
        let level = l[0];
        ensure!((0..64).contains(&level), "{p}: grid_level[{gi}] = {level} ({}); expected 0..63", grid_path(gi));
        let d = [d[0], d[1], d[2]];
        ensure!(
            d.iter().all(|&v| v > 0),
            "{p}: grid_dimensions[{gi}] = {d:?} ({}); every dimension must be positive",
            grid_path(gi)
        );
        ensure!(
            d.iter().try_fold(1i64, |a, &v| a.checked_mul(v)).is_some_and(|c| c < (1i64 << 40)),
            "{p}: grid_dimensions[{gi}] = {d:?} ({}) is implausibly large",
            grid_path(gi)
        );
        ensure!(
            lo.iter().all(|v| v.abs() < (1i64 << 50)),
            "{p}: grid_left_index[{gi}] = {lo:?} ({}) is implausibly large",
            grid_path(gi)
        );
        grids.push(GridMeta { level: level as usize, bx: IndexBox::new([lo[0], lo[1], lo[2]], d) });
    }

    let length_unit = read_length_unit(file, p)?;
    Ok(Meta { domain_left, domain_right, domain_dims, refine_by, field_ordering, grids, length_unit })
}

/// `/dataset_units/length_unit` as a unit string ("kpc", or "3.0857e21*cm"
/// when the scale is not 1); "code_length" when the file has none.
fn read_length_unit(file: &hdf5::File, p: &str) -> Result<String> {
    if !file.link_exists("dataset_units") || !file.link_exists("dataset_units/length_unit") {
        return Ok("code_length".into());
    }
    let name = "/dataset_units/length_unit";
    let ds = file.dataset(name).map_err(|e| anyhow!("{p}: cannot open {name}: {e}"))?;
    let v = ds.read_raw::<f64>().map_err(|e| anyhow!("{p}: reading {name}: {e}"))?;
    let value = match v.as_slice() {
        [x] => *x,
        _ => bail!("{p}: {name} holds {} values, expected one", v.len()),
    };
    let unit = if has_attr(&ds, "unit") {
        attr_string(&ds, "unit").with_context(|| format!("{p}: {name}"))?
    } else {
        String::new()
    };
    let unit = unit.trim().to_string();
    Ok(match (value == 1.0, unit.is_empty()) {
        (true, true) => "code_length".into(),
        (true, false) => unit,
        (false, true) => format!("{value:e}"),
        (false, false) => format!("{value:e}*{unit}"),
    })
}

/// The mesh fields: `/field_types` members (minus particle fields), or the
/// datasets of the first grid when the file has no `/field_types`.
fn list_fields(file: &hdf5::File, p: &str) -> Result<Vec<FieldInfo>> {
    let g0_path = grid_path(0);
    let g0 = if file.link_exists("data") && file.link_exists(&g0_path[1..]) { file.group(&g0_path).ok() } else { None };
    if file.link_exists("field_types") {
        let ft = file.group("field_types").map_err(|e| anyhow!("{p}: cannot open /field_types: {e}"))?;
        let names = ft.member_names().map_err(|e| anyhow!("{p}: cannot list /field_types: {e}"))?;
        let particle_names = g0.as_ref().map(particle_fields).unwrap_or_default();
        let mut out = Vec::new();
        for name in names {
            let is_mesh = g0.as_ref().is_some_and(|g| g.link_exists(&name));
            if !is_mesh && particle_names.contains(&name) {
                continue;
            }
            let gname = format!("/field_types/{name}");
            let g = ft.group(&name).map_err(|e| anyhow!("{p}: cannot open {gname}: {e}"))?;
            let units = if has_attr(&g, "field_units") {
                attr_string(&g, "field_units").with_context(|| format!("{p}: {gname}"))?
            } else {
                String::new()
            };
            let units = units.trim();
            let units = if units == "None" { "" } else { units };
            out.push(FieldInfo { name, units: units.to_string() });
        }
        return Ok(out);
    }
    let Some(g0) = g0 else {
        bail!("{p}: neither /field_types nor {g0_path} exists, so the file lists no fields");
    };
    let sets = g0.datasets().map_err(|e| anyhow!("{p}: cannot list {g0_path}: {e}"))?;
    Ok(sets
        .iter()
        .filter_map(|d| d.name().rsplit('/').next().map(str::to_string))
        .map(|name| FieldInfo { name, units: String::new() })
        .collect())
}

/// Names of the particle datasets under `<grid>/particles/<type>/`.
fn particle_fields(g: &hdf5::Group) -> Vec<String> {
    let Ok(parts) = g.group("particles") else { return Vec::new() };
    let Ok(types) = parts.groups() else { return Vec::new() };
    types.iter().filter_map(|t| t.member_names().ok()).flatten().collect()
}

fn read_field(
    group: &hdf5::Group,
    p: &str,
    gi: usize,
    g: &GridMeta,
    name: &str,
    field_ordering: i64,
) -> Result<Vec<f32>> {
    let dpath = format!("{}/{name}", grid_path(gi));
    let what = || format!("grid {gi} (level {}, box {})", g.level, g.bx);
    if !group.link_exists(name) {
        bail!("{p}: {dpath} is missing: {} has no data for field \"{name}\"", what());
    }
    let ds = group.dataset(name).map_err(|e| anyhow!("{p}: cannot open {dpath} ({}): {e}", what()))?;
    let shape = ds.get_shape().map_err(|e| anyhow!("{p}: cannot read the shape of {dpath}: {e}"))?;
    let d = g.bx.dims.map(|v| v as usize);
    let cells = d[0] * d[1] * d[2];
    let expected = if field_ordering == 1 { vec![d[2], d[1], d[0]] } else { d.to_vec() };
    ensure!(
        shape == expected || shape == [cells],
        "{p}: {dpath} has shape {shape:?}, but grid_dimensions[{gi}] says {:?}, so expected {expected:?} ({cells} values; {})",
        g.bx.dims,
        what()
    );
    let v = ds.read_raw::<f64>().map_err(|e| anyhow!("{p}: reading {dpath} ({}): {e}", what()))?;
    ensure!(v.len() == cells, "{p}: {dpath} gave {} values, expected {cells} ({})", v.len(), what());
    Ok(if field_ordering == 1 {
        // Stored [k][j][i]; the hierarchy wants [i][j][k].
        let mut out = vec![0f32; cells];
        for i in 0..d[0] {
            for j in 0..d[1] {
                for k in 0..d[2] {
                    out[(i * d[1] + j) * d[2] + k] = v[(k * d[1] + j) * d[0] + i] as f32;
                }
            }
        }
        out
    } else {
        v.iter().map(|&x| x as f32).collect()
    })
}

/// A root dataset of N x `cols` integers (N when `cols` is 1).
fn read_table(file: &hdf5::File, p: &str, name: &str, cols: usize) -> Result<Vec<Vec<i64>>> {
    if !file.link_exists(name) {
        bail!("{p}: no /{name} dataset (not a GDF file?)");
    }
    let ds = file.dataset(name).map_err(|e| anyhow!("{p}: cannot open /{name}: {e}"))?;
    let shape = ds.get_shape().map_err(|e| anyhow!("{p}: cannot read the shape of /{name}: {e}"))?;
    let ok = match shape.as_slice() {
        [_] => cols == 1,
        [_, c] => *c == cols,
        _ => false,
    };
    ensure!(
        ok,
        "{p}: /{name} has shape {shape:?}, expected [N{}]",
        if cols == 1 { String::new() } else { format!(", {cols}") }
    );
    let v = ds.read_raw::<i64>().map_err(|e| anyhow!("{p}: reading /{name}: {e}"))?;
    ensure!(v.len() == shape[0] * cols, "{p}: /{name} gave {} values for shape {shape:?}", v.len());
    Ok(v.chunks(cols).map(|c| c.to_vec()).collect())
}

fn three<T: Copy + std::fmt::Debug>(v: &[T]) -> Result<[T; 3]> {
    match v {
        [a, b, c] => Ok([*a, *b, *c]),
        _ => bail!("expected 3 values, found {v:?}"),
    }
}

fn has_attr(loc: &hdf5::Location, name: &str) -> bool {
    loc.attr_names().is_ok_and(|n| n.iter().any(|a| a == name))
}

fn open_attr(loc: &hdf5::Location, name: &str) -> Result<hdf5::Attribute> {
    loc.attr(name).map_err(|e| anyhow!("missing attribute {name}: {e}"))
}

fn attr_i64s(loc: &hdf5::Location, name: &str) -> Result<Vec<i64>> {
    let a = open_attr(loc, name)?;
    a.read_raw::<i64>().map_err(|e| anyhow!("attribute {name}: cannot read as integers: {e}"))
}

fn attr_f64s(loc: &hdf5::Location, name: &str) -> Result<Vec<f64>> {
    let a = open_attr(loc, name)?;
    a.read_raw::<f64>().map_err(|e| anyhow!("attribute {name}: cannot read as numbers: {e}"))
}

/// A string attribute of any HDF5 string type (first element if an array).
fn attr_string(loc: &hdf5::Location, name: &str) -> Result<String> {
    let a = open_attr(loc, name)?;
    let td = a
        .dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(|e| anyhow!("attribute {name}: cannot inspect its type: {e}"))?;
    let err = |e: hdf5::Error| anyhow!("attribute {name} ({td}): cannot read: {e}");
    let strings: Vec<String> = match &td {
        TypeDescriptor::FixedAscii(n) | TypeDescriptor::FixedUnicode(n) if *n > MAX_FIXED_STRING => {
            bail!("attribute {name} is a {n}-byte string; at most {MAX_FIXED_STRING} bytes are accepted")
        }
        TypeDescriptor::FixedAscii(_) => a
            .read_raw::<FixedAscii<MAX_FIXED_STRING>>()
            .map_err(err)?
            .iter()
            .map(|s| String::from_utf8_lossy(s.as_bytes()).into_owned())
            .collect(),
        TypeDescriptor::FixedUnicode(_) => a
            .read_raw::<FixedUnicode<MAX_FIXED_STRING>>()
            .map_err(err)?
            .iter()
            .map(|s| String::from_utf8_lossy(s.as_bytes()).into_owned())
            .collect(),
        TypeDescriptor::VarLenAscii => a
            .read_raw::<VarLenAscii>()
            .map_err(err)?
            .iter()
            .map(|s| String::from_utf8_lossy(s.as_bytes()).into_owned())
            .collect(),
        TypeDescriptor::VarLenUnicode => {
            a.read_raw::<VarLenUnicode>().map_err(err)?.iter().map(|s| s.as_str().to_string()).collect()
        }
        other => bail!("attribute {name} has type {other}, expected a string"),
    };
    strings.into_iter().next().ok_or_else(|| anyhow!("attribute {name} is an empty array"))
}
