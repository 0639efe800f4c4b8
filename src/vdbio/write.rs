//! Hierarchy → `.vdb`.

use std::path::Path;

use anyhow::{bail, Context};
use openvdb_sys::{write_grids, Compression, FloatGrid, GridClass, MetaMap, VdbFile};

use super::layout::{self, grid_name, StoredField, StoredHierarchy, StoredLevel, WorldMap, HIERARCHY_KEY};
use crate::amr::{FieldInfo, FieldStats, Hierarchy, IndexBox};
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
    let stats = h.fields.iter().map(|f| f.levels.iter().map(|boxes| FieldStats::of_boxes(boxes)).collect()).collect();
    describe_with(h, stats)
}

/// The hierarchy record of `h`'s geometry and field names, with the
/// statistics `stats[field][level]` (`h`'s values are not read).
fn describe_with(h: &Hierarchy, stats: Vec<Vec<FieldStats>>) -> StoredHierarchy {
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
        .zip(stats)
        .map(|(f, stats)| StoredField {
            name: f.info.name.clone(),
            units: f.info.units.clone(),
            grids: (0..h.levels.len()).map(|l| grid_name(&f.info.name, l)).collect(),
            stats,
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
            // Grid by grid, as the monitor asks long loops to (the Python
            // package's Ctrl-C); the temporary file goes with `target`.
            if crate::monitor::cancelled() {
                bail!("interrupted: {} was not written", path.display());
            }
            let data: std::borrow::Cow<[Vec<f32>]> = match &mut owned {
                Some(v) => std::borrow::Cow::Owned(std::mem::take(&mut v[f][l])),
                None => std::borrow::Cow::Borrowed(&h.fields[f].levels[l]),
            };
            let info = FieldInfo { name: sf.name.clone(), units: sf.units.clone() };
            let grid = level_grid(&info, l, &sl.boxes, sl.index_offset, &sf.stats[l], &data)
                .and_then(|mut g| place_grid(&mut g, h.domain_left, &stored.world, sl).map(|()| g))
                .with_context(|| format!("{}: building grid \"{}\"", path.display(), sf.grids[l]))?;
            grids.push(grid);
            bar.inc();
        }
    }
    bar.finish();
    finish_file(target, &grids, stored, path, opts)
}

/// Writes `grids` (field by field, level by level) and the hierarchy
/// record into `target`, reads the file back, and moves it into place.
fn finish_file(
    target: TempTarget,
    grids: &[FloatGrid],
    stored: StoredHierarchy,
    path: &Path,
    opts: &WriteOptions,
) -> anyhow::Result<WriteReport> {
    let meta = file_metadata(&stored)?;
    let refs: Vec<&FloatGrid> = grids.iter().collect();
    write_grids(target.path(), &refs, &meta, opts.compression)
        .with_context(|| format!("writing {}", path.display()))?;
    // The write itself cannot stop part-way; a stop asked for during it
    // still leaves nothing under the name (the temporary goes with `target`).
    if crate::monitor::cancelled() {
        bail!(
            "interrupted: {} was not written (the stop came during the file write, whose result was discarded)",
            path.display()
        );
    }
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
    let cells = stored.total_cells() * stored.fields.len() as u64;
    Ok(WriteReport { grids: grids.len(), cells, bytes, layout: stored })
}

/// The grid of field `field` on `level` (its `boxes`, their index offset
/// `off`, the values' statistics `st` and the values `data`, one vector per
/// box): its name, class, voxels and metadata; not yet placed in the world
/// (see [`place_grid`]).
fn level_grid(
    field: &FieldInfo,
    level: usize,
    boxes: &[IndexBox],
    off: [i64; 3],
    st: &FieldStats,
    data: &[Vec<f32>],
) -> anyhow::Result<FloatGrid> {
    let mut g = FloatGrid::new(0.0)?;
    g.set_name(&grid_name(&field.name, level))?;
    g.set_grid_class(GridClass::FogVolume)?;
    for (b, values) in boxes.iter().zip(data) {
        let lo = [0, 1, 2].map(|a| (b.lo[a] - off[a]) as i32);
        let dims = b.dims.map(|d| d as i32);
        g.copy_from_dense(lo, dims, values)?;
    }
    let mut m = g.metadata_mut();
    m.insert("amr_field", field.name.as_str())?;
    m.insert("amr_units", field.units.as_str())?;
    m.insert("amr_level", level as i32)?;
    m.insert("amr_boxes", boxes.len() as i64)?;
    m.insert("amr_cells", st.cells as i64)?;
    m.insert("amr_nonfinite", st.nonfinite() as i64)?;
    if let (Some(lo), Some(hi)) = (st.min, st.max) {
        m.insert("amr_min", lo)?;
        m.insert("amr_max", hi)?;
    }
    Ok(g)
}

/// Places a level's grid in the world: voxel (0,0,0) at the centre of AMR
/// cell `sl.index_offset` of its level, voxels one cell wide, in the
/// file's world coordinates (`world`, which depends on the finest level,
/// so a streamed file places its grids once every level is known).
fn place_grid(g: &mut FloatGrid, domain_left: [f64; 3], world: &WorldMap, sl: &StoredLevel) -> anyhow::Result<()> {
    let (hl, off) = (sl.cell_size, sl.index_offset);
    let centre = [0, 1, 2].map(|a| domain_left[a] + (off[a] as f64 + 0.5) * hl[a]);
    g.set_transform(hl.map(|v| v * world.scale), world.to_world(centre))?;
    Ok(())
}

/// A `.vdb` written level by level as its source gives them: a source
/// whose finer levels depend on the coarser ones (`synthetic:turbulence`
/// flags a level's cells to place the next level's patches), or a file
/// read one level at a time (GDF). Each level's values become that level's
/// grids as soon as they exist, and are dropped, so the field is never
/// whole in memory. The peak is the grids
/// built so far plus one level being made. The file is the one
/// [`write_vdb`] writes for the same hierarchy.
pub struct LevelWriter<'a> {
    path: &'a Path,
    opts: WriteOptions,
    target: TempTarget,
    /// The levels so far; fields named, without values.
    geometry: Hierarchy,
    /// Per field, per level.
    stats: Vec<Vec<FieldStats>>,
    /// Per field, per level, not yet placed.
    grids: Vec<Vec<FloatGrid>>,
    bar: Progress,
}

impl<'a> LevelWriter<'a> {
    /// Starts `path` for the hierarchy `start` describes: its domain,
    /// length unit, source and fields (names and units; any levels and
    /// values it holds are dropped). `levels` is how many levels to expect
    /// (for the progress bar).
    pub fn new(start: &Hierarchy, levels: usize, path: &'a Path, opts: &WriteOptions) -> anyhow::Result<Self> {
        if start.fields.is_empty() {
            bail!("{}: nothing to write (no fields selected)", path.display());
        }
        let geometry = Hierarchy {
            domain_left: start.domain_left,
            domain_right: start.domain_right,
            domain_dims: start.domain_dims,
            length_unit: start.length_unit.clone(),
            levels: Vec::new(),
            fields: start
                .fields
                .iter()
                .map(|f| crate::amr::Field { info: f.info.clone(), levels: Vec::new() })
                .collect(),
            source: start.source.clone(),
        };
        let n = geometry.fields.len();
        Ok(LevelWriter {
            path,
            opts: opts.clone(),
            target: TempTarget::new(path)?,
            bar: Progress::new(opts.progress, (levels * n) as u64, "building grids"),
            stats: vec![Vec::new(); n],
            grids: (0..n).map(|_| Vec::new()).collect(),
            geometry,
        })
    }

    /// Adds the next level: its refinement ratio, boxes and, per field,
    /// one vector of values per box (x slowest, as [`Hierarchy`] holds
    /// them), which become grids and are dropped.
    pub fn add_level(&mut self, ratio: i64, boxes: Vec<IndexBox>, values: Vec<Vec<Vec<f32>>>) -> anyhow::Result<()> {
        let l = self.geometry.levels.len();
        let p = self.path.display();
        if values.len() != self.geometry.fields.len() {
            bail!("{p}: level {l}: values of {} fields for {} fields", values.len(), self.geometry.fields.len());
        }
        for (f, field) in values.iter().enumerate() {
            let name = &self.geometry.fields[f].info.name;
            if field.len() != boxes.len() {
                bail!("{p}: field \"{name}\" level {l}: values of {} boxes for {} boxes", field.len(), boxes.len());
            }
            if let Some((i, b)) = boxes.iter().enumerate().find(|(i, b)| field[*i].len() as u64 != b.cells()) {
                bail!("{p}: field \"{name}\" level {l} box {i}: {} values for {} cells", field[i].len(), b.cells());
            }
        }
        let off = layout::index_offset(&boxes);
        for (f, data) in values.into_iter().enumerate() {
            let info = &self.geometry.fields[f].info;
            let stats = FieldStats::of_boxes(&data);
            let grid = level_grid(info, l, &boxes, off, &stats, &data)
                .with_context(|| format!("{p}: building grid \"{}\"", grid_name(&info.name, l)))?;
            self.stats[f].push(stats);
            self.grids[f].push(grid);
            self.bar.inc();
        }
        self.geometry.levels.push(crate::amr::Level { ratio, boxes });
        Ok(())
    }

    /// Validates the hierarchy the levels make, places the grids and
    /// writes the file (atomically, as [`write_vdb`]).
    pub fn finish(mut self) -> anyhow::Result<WriteReport> {
        self.bar.finish();
        // The geometry (the values were checked box by box as they came).
        let fields = std::mem::take(&mut self.geometry.fields);
        self.geometry.validate().context("refusing to write an invalid hierarchy")?;
        self.geometry.fields = fields;
        let stored = describe_with(&self.geometry, self.stats);
        let mut grids = Vec::new();
        for field in self.grids {
            for (l, mut g) in field.into_iter().enumerate() {
                place_grid(&mut g, self.geometry.domain_left, &stored.world, &stored.levels[l])?;
                grids.push(g);
            }
        }
        finish_file(self.target, &grids, stored, self.path, &self.opts)
    }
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
