//! `.vdb` → hierarchy: the renderer-side loader. Only the requested fields
//! and levels are read; voxel data comes in through delayed loading, box by
//! box, so unrequested grids cost nothing.

use std::path::Path;

use anyhow::{bail, Context};
use openvdb_sys::{MetaValue, VdbFile};

use super::layout::{StoredHierarchy, FORMAT_NAME, FORMAT_VERSION, HIERARCHY_KEY};
use crate::amr::limits::check_memory;
use crate::amr::{Field, FieldInfo, Hierarchy, Level, Selection};

/// Opens `path` and parses its hierarchy record.
pub fn read_layout(path: &Path) -> anyhow::Result<(VdbFile, StoredHierarchy)> {
    super::framing::check(path)?;
    let file = VdbFile::open(path, true).with_context(|| format!("cannot read {}", path.display()))?;
    let meta = file.metadata()?;
    let json = match meta.get(HIERARCHY_KEY)? {
        Some(MetaValue::String(s)) => s,
        Some(other) => bail!("{}: metadata \"{HIERARCHY_KEY}\" is {other:?}, expected a JSON string", path.display()),
        None => bail!(
            "{}: no \"{HIERARCHY_KEY}\" metadata, so not written by `amrcast convert` (grids: {})",
            path.display(),
            file.grid_names().join(", ")
        ),
    };
    let stored = parse_record(&json, path)?;
    Ok((file, stored))
}

/// Parses and checks a hierarchy record (the JSON under
/// [`HIERARCHY_KEY`]) before any grid is read: the format and version, the
/// structure (domain, ratios, boxes inside the domain, no overlap, nesting),
/// each level's cell size against the domain, its index offset against
/// OpenVDB's 32-bit indices, a grid name per (field, level), and finite
/// world mapping. `path` names the file in errors.
pub fn parse_record(json: &str, path: &Path) -> anyhow::Result<StoredHierarchy> {
    let p = path.display();
    let stored: StoredHierarchy = serde_json::from_str(json)
        .with_context(|| format!("{p}: metadata \"{HIERARCHY_KEY}\" is not a valid hierarchy record"))?;
    if stored.format != FORMAT_NAME || stored.version > FORMAT_VERSION {
        bail!(
            "{p}: hierarchy record is {} version {}; this amrcast reads {FORMAT_NAME} up to version {FORMAT_VERSION}",
            stored.format,
            stored.version
        );
    }
    let w = &stored.world;
    if !(w.scale.is_finite() && w.scale > 0.0 && w.offset.iter().all(|v| v.is_finite())) {
        bail!("{p}: hierarchy record: world = {w:?}; expected a positive finite scale and a finite offset");
    }
    let h = structure(&stored, stored.levels.len());
    h.validate().with_context(|| format!("{p}: hierarchy record: invalid AMR hierarchy"))?;
    for (l, sl) in stored.levels.iter().enumerate() {
        let want = h.cell_size(l);
        // False for NaN, so a NaN cell size is refused too.
        let close = |a: usize| ((sl.cell_size[a] - want[a]) / want[a]).abs() <= 1e-9;
        if (0..3).any(|a| !close(a)) {
            bail!(
                "{p}: hierarchy record: levels[{l}].cell_size = {:?}, but the domain and ratios give {want:?}",
                sl.cell_size
            );
        }
        let fits = |v: i64, o: i64| v.checked_sub(o).is_some_and(|d| i32::try_from(d).is_ok());
        for (i, b) in sl.boxes.iter().enumerate() {
            let hi = b.hi();
            if (0..3).any(|a| !fits(b.lo[a], sl.index_offset[a]) || !fits(hi[a], sl.index_offset[a])) {
                bail!(
                    "{p}: hierarchy record: levels[{l}] box {i} {b} minus index_offset {:?} does not fit \
                     OpenVDB's 32-bit indices",
                    sl.index_offset
                );
            }
        }
    }
    for f in &stored.fields {
        if f.grids.len() != stored.levels.len() {
            bail!(
                "{p}: hierarchy record: field \"{}\" lists {} grids for {} levels",
                f.name,
                f.grids.len(),
                stored.levels.len()
            );
        }
    }
    Ok(stored)
}

/// The record's first `nlevels` levels as a hierarchy without fields.
pub(super) fn structure(stored: &StoredHierarchy, nlevels: usize) -> Hierarchy {
    Hierarchy {
        domain_left: stored.domain_left,
        domain_right: stored.domain_right,
        domain_dims: stored.domain_dims,
        length_unit: stored.length_unit.clone(),
        levels: stored.levels[..nlevels].iter().map(|l| Level { ratio: l.ratio, boxes: l.boxes.clone() }).collect(),
        fields: Vec::new(),
        source: stored.source.clone(),
    }
}

/// Refuses a grid whose voxel size is not the record's cell size (in world
/// units) for its level.
pub(super) fn check_voxel_size(path: &Path, grid: &str, got: [f64; 3], want: [f64; 3]) -> anyhow::Result<()> {
    if (0..3).any(|a| ((got[a] - want[a]) / want[a]).abs() > 1e-9) {
        bail!("{}: grid \"{grid}\" has voxel size {got:?} but the hierarchy record says {want:?}", path.display());
    }
    Ok(())
}

/// Rebuilds the hierarchy stored in `path`, with only the selected fields
/// and levels. The result is validated.
pub fn load_vdb(path: &Path, sel: &Selection) -> anyhow::Result<Hierarchy> {
    let (mut file, stored) = read_layout(path)?;
    let names: Vec<String> = stored.fields.iter().map(|f| f.name.clone()).collect();
    let wanted = sel.pick_fields(&names, &path.display().to_string())?;
    let nlevels = match sel.max_level {
        Some(m) => (m + 1).min(stored.levels.len()),
        None => stored.levels.len(),
    };
    let levels = structure(&stored, nlevels).levels;
    let cells: u64 = levels.iter().flat_map(|l| &l.boxes).map(|b| b.cells()).sum();
    check_memory(
        cells as u128 * wanted.len() as u128 * 4,
        format_args!(
            "{}: the hierarchy record's levels 0..={} ({cells} cells) x {} fields of 4-byte values",
            path.display(),
            nlevels.saturating_sub(1),
            wanted.len()
        ),
    )?;

    let mut fields = Vec::with_capacity(wanted.len());
    for name in &wanted {
        let sf = stored.field(name).expect("picked from the record");
        if sf.grids.len() < nlevels {
            bail!("{}: field \"{name}\" lists {} grids for {nlevels} levels", path.display(), sf.grids.len());
        }
        let mut per_level = Vec::with_capacity(nlevels);
        for (l, sl) in stored.levels[..nlevels].iter().enumerate() {
            crate::monitor::check()?; // grid by grid, as long loops do
            let gname = &sf.grids[l];
            let grid =
                file.read_grid(gname).with_context(|| format!("{}: field \"{name}\" level {l}", path.display()))?;
            check_voxel_size(path, gname, grid.voxel_size()?, sl.cell_size.map(|h| h * stored.world.scale))?;
            let mut boxes = Vec::with_capacity(sl.boxes.len());
            for b in &sl.boxes {
                crate::monitor::check()?;
                let lo = [0, 1, 2].map(|a| (b.lo[a] - sl.index_offset[a]) as i32);
                let mut values = vec![0f32; b.cells() as usize];
                grid.copy_to_dense(lo, b.dims.map(|d| d as i32), &mut values)
                    .with_context(|| format!("{}: grid \"{gname}\" box {b}", path.display()))?;
                boxes.push(values);
            }
            per_level.push(boxes);
        }
        fields.push(Field { info: FieldInfo { name: sf.name.clone(), units: sf.units.clone() }, levels: per_level });
    }

    let h = Hierarchy {
        domain_left: stored.domain_left,
        domain_right: stored.domain_right,
        domain_dims: stored.domain_dims,
        length_unit: stored.length_unit.clone(),
        levels,
        fields,
        source: stored.source.clone(),
    };
    h.validate().with_context(|| format!("{}: stored hierarchy is invalid", path.display()))?;
    Ok(h)
}
