//! A `.vdb` field as a [`CellSource`]: the renderer reads cells region by
//! region instead of loading the hierarchy, so it holds only the bricks it
//! renders (`--memory`, MPI ranks).
//!
//! OpenVDB's delayed loading reads a leaf's voxels from the file the first
//! time they are touched and then keeps them with the grid, and it reads
//! through a memory map of the file whose touched pages count as resident
//! memory. The file and its grids are therefore opened per batch of bricks
//! ([`VdbCells::open_grids`]) and dropped after it, which releases both.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use openvdb_sys::{FloatGrid, VdbFile};

use super::load::{check_voxel_size, read_layout, structure};
use crate::amr::{CellError, CellSource};
use crate::amr::{Hierarchy, IndexBox, Selection};

/// One field of a `.vdb`, its levels up to the selection's maximum.
pub struct VdbCells {
    path: PathBuf,
    /// Grid name and index offset per level.
    grids: Vec<(String, [i64; 3])>,
}

/// The grids of some levels, open for reading.
pub struct OpenGrids<'a> {
    cells: &'a VdbCells,
    grids: Vec<FloatGrid>,
    // Held (never used) so the grids and the file are dropped together.
    _file: std::sync::Mutex<VdbFile>,
}

impl VdbCells {
    /// Opens `field` of `path` and returns the hierarchy's geometry (levels
    /// and boxes, no field data) with the cell source. Voxel sizes are
    /// checked against the hierarchy record, as `load_vdb` does.
    pub fn open(path: &Path, field: &str, sel: &Selection) -> anyhow::Result<(Hierarchy, VdbCells)> {
        let (file, stored) = read_layout(path)?;
        let names: Vec<String> = stored.fields.iter().map(|f| f.name.clone()).collect();
        let picked = Selection { fields: Some(vec![field.to_string()]), max_level: sel.max_level }
            .pick_fields(&names, &path.display().to_string())?;
        let sf = stored.field(&picked[0]).expect("picked from the record");
        let nlevels = sel.max_level.map_or(stored.levels.len(), |m| (m + 1).min(stored.levels.len()));
        if sf.grids.len() < nlevels {
            bail!("{}: field \"{field}\" lists {} grids for {nlevels} levels", path.display(), sf.grids.len());
        }
        let mut grids = Vec::with_capacity(nlevels);
        for (l, sl) in stored.levels[..nlevels].iter().enumerate() {
            let name = &sf.grids[l];
            let meta = file
                .read_grid_metadata(name)
                .with_context(|| format!("{}: field \"{field}\" level {l}", path.display()))?;
            check_voxel_size(path, name, meta.voxel_size()?, sl.cell_size.map(|h| h * stored.world.scale))?;
            grids.push((name.clone(), sl.index_offset));
        }
        let geometry = structure(&stored, nlevels);
        geometry.validate().with_context(|| format!("{}: stored hierarchy is invalid", path.display()))?;
        drop(file);
        Ok((geometry, VdbCells { path: path.to_path_buf(), grids }))
    }

    /// Opens the grids of levels `0..levels` (topology only; voxels load as
    /// they are read).
    pub fn open_grids(&self, levels: usize) -> anyhow::Result<OpenGrids<'_>> {
        let mut file =
            VdbFile::open(&self.path, true).with_context(|| format!("cannot read {}", self.path.display()))?;
        let grids = self.grids[..levels]
            .iter()
            .map(|(name, _)| file.read_grid(name).with_context(|| format!("{}: grid \"{name}\"", self.path.display())))
            .collect::<anyhow::Result<_>>()?;
        Ok(OpenGrids { cells: self, grids, _file: std::sync::Mutex::new(file) })
    }
}

impl CellSource for OpenGrids<'_> {
    fn read(&self, l: usize, b: usize, part: &IndexBox, out: &mut [f32]) -> Result<(), CellError> {
        let (name, offset) = &self.cells.grids[l];
        let lo = [0, 1, 2].map(|a| (part.lo[a] - offset[a]) as i32);
        self.grids[l]
            .copy_to_dense(lo, part.dims.map(|d| d as i32), out)
            .with_context(|| format!("{}: grid \"{name}\" box {b}, cells {part}", self.cells.path.display()))
            .map_err(Into::into)
    }
}
