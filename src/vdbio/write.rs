//! Hierarchy → `.vdb`.

use std::path::Path;

use anyhow::{bail, Context};
use openvdb_sys::{write_grids, Compression, FloatGrid, GridClass, MetaMap, VdbFile};

use super::layout::{self, grid_name, StoredField, StoredHierarchy, StoredLevel, WorldMap, HIERARCHY_KEY};
use crate::amr::{FieldStats, Hierarchy};
use crate::atomic::TempTarget;
use crate::monitor::Progress;

/// How [`write_vdb`] writes.
#[derive(Debug, Clone, Default)]
pub struct WriteOptions {
    /// The grids' compression (OpenVDB's codec).
    pub compression: Compression,
    /// Show a progress bar (only drawn on a terminal).
    pub progress: bool,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct WriteReport {
    /// Grids written: one per (field, level).
    pub grids: usize,
    /// Values written: cells of all levels times fields.
    pub cells: u64,
    /// The file's size.
    pub bytes: u64,
    /// The hierarchy record stored in the file.
    pub layout: StoredHierarchy,
}

impl WriteReport {
    /// (field, level, stats) of every grid holding NaN or Inf.
    pub fn nonfinite(&self) -> Vec<(&str, usize, FieldStats)> {
        let mut out = Vec::new();
        for f in &self.layout.fields {
            for (l, s) in f.stats.iter().enumerate() {
                if s.nonfinite() > 0 {
                    out.push((f.name.as_str(), l, *s));
                }
            }
        }
        out
    }
}

/// Builds the hierarchy record (with statistics) for `h`.
pub fn describe(h: &Hierarchy) -> StoredHierarchy {
    let levels = h
        .levels
        .iter()
        .enumerate()
        .map(|(l, lv)| StoredLevel {
            ratio: lv.ratio,
            index_offset: layout::index_offset(&lv.boxes),
            cell_size: h.cell_size(l),
            boxes: lv.boxes.clone(),
        })
        .collect();
    let fields = h
        .fields
        .iter()
        .map(|f| StoredField {
            name: f.info.name.clone(),
            units: f.info.units.clone(),
            grids: (0..h.levels.len()).map(|l| grid_name(&f.info.name, l)).collect(),
            stats: f.levels.iter().map(|boxes| FieldStats::of_boxes(boxes)).collect(),
        })
        .collect();
    StoredHierarchy {
        format: layout::FORMAT_NAME.into(),
        version: layout::FORMAT_VERSION,
        source: h.source.clone(),
        domain_left: h.domain_left,
        domain_right: h.domain_right,
        domain_dims: h.domain_dims,
        length_unit: h.length_unit.clone(),
        world: WorldMap::for_hierarchy(h),
        levels,
        fields,
        writer: format!("amrcast {}", env!("CARGO_PKG_VERSION")),
    }
}

/// Writes `h` to `path` (atomically: a temporary file renamed into place).
pub fn write_vdb(h: &Hierarchy, path: &Path, opts: &WriteOptions) -> anyhow::Result<WriteReport> {
    check(h, path)?;
    write_levels(h, describe(h), None, path, opts)
}

/// [`write_vdb`], releasing each level's values as soon as its grid is
/// built: the peak holds the grids and what is left of the field, about
/// one copy of the data instead of two (the converter's route).
pub fn write_vdb_owned(mut h: Hierarchy, path: &Path, opts: &WriteOptions) -> anyhow::Result<WriteReport> {
    check(&h, path)?;
    let stored = describe(&h);
    let values: Vec<Vec<Vec<Vec<f32>>>> = h.fields.iter_mut().map(|f| std::mem::take(&mut f.levels)).collect();
    write_levels(&h, stored, Some(values), path, opts)
}

fn check(h: &Hierarchy, path: &Path) -> anyhow::Result<()> {
    h.validate().context("refusing to write an invalid hierarchy")?;
    if h.fields.is_empty() {
        bail!("{}: nothing to write (no fields selected)", path.display());
    }
    Ok(())
}

/// Builds and writes the grids of `stored`, each level's values taken from
/// `owned` (released once its grid is built) or else borrowed from `h`.
fn write_levels(
    h: &Hierarchy,
    stored: StoredHierarchy,
    mut owned: Option<Vec<Vec<Vec<Vec<f32>>>>>,
    path: &Path,
    opts: &WriteOptions,
) -> anyhow::Result<WriteReport> {
    let target = TempTarget::new(path)?;

    let total = (h.fields.len() * h.levels.len()) as u64;
    let bar = Progress::new(opts.progress, total, "building grids");
    let mut grids = Vec::with_capacity(total as usize);
    for (f, sf) in stored.fields.iter().enumerate() {
        for (l, sl) in stored.levels.iter().enumerate() {
            let data: std::borrow::Cow<[Vec<f32>]> = match &mut owned {
                Some(v) => std::borrow::Cow::Owned(std::mem::take(&mut v[f][l])),
                None => std::borrow::Cow::Borrowed(&h.fields[f].levels[l]),
            };
            grids.push(
                build_grid(h, &stored, l, sl, sf, &data)
                    .with_context(|| format!("{}: building grid \"{}\"", path.display(), sf.grids[l]))?,
            );
            bar.inc();
        }
    }
    bar.finish();

    let meta = file_metadata(&stored)?;
    let refs: Vec<&FloatGrid> = grids.iter().collect();
    write_grids(target.path(), &refs, &meta, opts.compression)
        .with_context(|| format!("writing {}", path.display()))?;
    // Read the header back: a short write (full disk) shows up here rather
    // than in the next program that opens the file.
    let check = VdbFile::open(target.path(), true)
        .with_context(|| format!("verifying {} (it reads back wrong: a full disk?)", path.display()))?;
    if check.grid_names().len() != grids.len() {
        bail!("{}: wrote {} grids but {} read back", path.display(), grids.len(), check.grid_names().len());
    }
    drop(check);
    let bytes = std::fs::metadata(target.path())?.len();
    target.commit()?;
    Ok(WriteReport { grids: grids.len(), cells: h.total_cells() * h.fields.len() as u64, bytes, layout: stored })
}

fn build_grid(
    h: &Hierarchy,
    stored: &StoredHierarchy,
    level: usize,
    sl: &StoredLevel,
    sf: &StoredField,
    data: &[Vec<f32>],
) -> anyhow::Result<FloatGrid> {
    let w = &stored.world;
    let hl = sl.cell_size;
    let off = sl.index_offset;
    // Voxel (0,0,0) sits at the centre of AMR cell `off` of this level.
    let centre = [0, 1, 2].map(|a| h.domain_left[a] + (off[a] as f64 + 0.5) * hl[a]);
    let mut g = FloatGrid::new(0.0)?;
    g.set_name(&sf.grids[level])?;
    g.set_grid_class(GridClass::FogVolume)?;
    g.set_transform(hl.map(|v| v * w.scale), w.to_world(centre))?;
    for (b, values) in sl.boxes.iter().zip(data) {
        let lo = [0, 1, 2].map(|a| (b.lo[a] - off[a]) as i32);
        let dims = b.dims.map(|d| d as i32);
        g.copy_from_dense(lo, dims, values)?;
    }
    let st = &sf.stats[level];
    let mut m = g.metadata_mut();
    m.insert("amr_field", sf.name.as_str())?;
    m.insert("amr_units", sf.units.as_str())?;
    m.insert("amr_level", level as i32)?;
    m.insert("amr_boxes", sl.boxes.len() as i64)?;
    m.insert("amr_cells", st.cells as i64)?;
    m.insert("amr_nonfinite", st.nonfinite() as i64)?;
    if let (Some(lo), Some(hi)) = (st.min, st.max) {
        m.insert("amr_min", lo)?;
        m.insert("amr_max", hi)?;
    }
    Ok(g)
}

fn file_metadata(s: &StoredHierarchy) -> anyhow::Result<MetaMap> {
    let mut m = MetaMap::new()?;
    m.insert(HIERARCHY_KEY, serde_json::to_string(s)?)?;
    m.insert("amr_source", s.source.as_str())?;
    m.insert("amr_writer", s.writer.as_str())?;
    m.insert("amr_levels", s.levels.len() as i32)?;
    m.insert("amr_domain_left", s.domain_left)?;
    m.insert("amr_domain_right", s.domain_right)?;
    m.insert("amr_domain_dims", s.domain_dims.map(|d| d as i32))?;
    m.insert("amr_length_unit", s.length_unit.as_str())?;
    m.insert("amr_world_scale", s.world.scale)?;
    m.insert("amr_world_offset", s.world.offset)?;
    let ratios: Vec<String> = s.levels.iter().skip(1).map(|l| l.ratio.to_string()).collect();
    m.insert("amr_refine_ratios", ratios.join(","))?;
    let names: Vec<&str> = s.fields.iter().map(|f| f.name.as_str()).collect();
    m.insert("amr_fields", names.join(","))?;
    Ok(m)
}
