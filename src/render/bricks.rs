//! Brick data: where the renderer gets the vertex values of a kD-tree brick,
//! and how much of it is resident.
//!
//! A [`BrickSource`] builds any brick on demand from the input (an
//! in-memory hierarchy, or a `.vdb` read region by region; see
//! `reconstruct.rs` for why a brick can be built alone). By default every
//! brick a render needs is built once and stays resident. Under a memory
//! budget (`--memory`) the renderer instead makes passes over batches of
//! bricks in the view's front-to-back order; a batch is built, every ray
//! integrates its part of it, and the batch is released before the next
//! (see `render.rs`). Each brick is then built once per view and the
//! resident brick data never exceeds the budget.

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use rayon::prelude::*;

use super::error::{Error, Result};
use crate::amr::{CellSource, HierarchyCells};
use crate::amr::{Hierarchy, IndexBox, Selection};
use crate::render::kdtree::{Brick, KdTree};
use crate::render::reconstruct::{Reconstructor, VertexBox};
use crate::transfer::TransferFunction;
use crate::vdbio::VdbCells;

/// Where cell values come from.
enum Cells {
    Memory { h: Hierarchy, field: String },
    Vdb(VdbCells),
}

/// A built brick's data, or `None` if the transfer function is zero over
/// all its values (all NaN maps to nothing too) and `keep_empty` is off.
/// Otherwise its empty blocks are marked, unless `keep_empty`.
pub fn keep(mut vb: VertexBox, tf: &TransferFunction, keep_empty: bool) -> BuiltBrick {
    // Refinement is part of the integrator's model: marked whatever
    // `keep_empty` says, so every way of building bricks renders alike.
    vb.mark_sharp_blocks(|a, b| tf.sharp_between(a, b));
    if keep_empty {
        return Some(Arc::new(vb));
    }
    let [lo, hi] = vb.range;
    if lo > hi || tf.is_zero_on(lo, hi) {
        return None;
    }
    vb.mark_empty_blocks(|a, b| tf.is_zero_on(a, b));
    Some(Arc::new(vb))
}

/// Builds brick data of one field.
pub struct BrickSource {
    /// Levels and boxes (no field data).
    pub geometry: Hierarchy,
    cells: Cells,
}

/// One built brick: its vertex values, or `None` when the transfer
/// function is zero over all of them (the brick can be skipped exactly).
pub type BuiltBrick = Option<Arc<VertexBox>>;

impl BrickSource {
    /// A source over an in-memory hierarchy (synthetic, GDF, plotfile).
    pub fn in_memory(h: Hierarchy, field: &str) -> Result<BrickSource> {
        HierarchyCells::new(&h, field)?;
        let geometry = Hierarchy { fields: Vec::new(), ..h.clone() };
        Ok(BrickSource { geometry, cells: Cells::Memory { h, field: field.to_string() } })
    }

    /// A source reading `field` of a `.vdb` region by region.
    pub fn vdb(path: &Path, field: &str, sel: &Selection) -> Result<BrickSource> {
        let (geometry, cells) = VdbCells::open(path, field, sel).map_err(Error::read)?;
        Ok(BrickSource { geometry, cells: Cells::Vdb(cells) })
    }

    /// Whether the field data sits in memory anyway (so `--memory` bounds
    /// only the brick data).
    pub fn is_in_memory(&self) -> bool {
        matches!(self.cells, Cells::Memory { .. })
    }

    /// Builds the bricks `ids` of `tree`, in parallel; the result is in the
    /// order of `ids`.
    pub fn build(
        &self,
        tree: &KdTree,
        ids: &[u32],
        tf: &TransferFunction,
        keep_empty: bool,
    ) -> Result<Vec<BuiltBrick>> {
        let to_scaled = |v: f64| tf.to_scaled(v);
        let bricks = tree.bricks();
        let run = |cells: &dyn CellSource| -> Result<Vec<BuiltBrick>> {
            let r = Reconstructor::new(&self.geometry, cells, &to_scaled);
            ids.par_iter()
                .map(|&id| {
                    let b = &bricks[id as usize];
                    Ok(keep(r.brick(b.level, b.box_index, b.cells)?, tf, keep_empty))
                })
                .collect()
        };
        match &self.cells {
            Cells::Memory { h, field } => run(&HierarchyCells::new(h, field)?),
            Cells::Vdb(v) => {
                // Hanging vertices read coarser levels, so open up to the
                // finest level asked for.
                let levels = ids.iter().map(|&i| bricks[i as usize].level + 1).max().unwrap_or(0);
                let grids = v.open_grids(levels).context("building bricks").map_err(Error::read)?;
                run(&grids)
            }
        }
    }

    /// Bytes a brick costs while it is built and resident: its vertex
    /// array, plus (for a `.vdb`) the voxel leaves (8³ floats) its cells and
    /// their margin touch, which OpenVDB keeps until the batch ends.
    pub fn estimate_bytes(&self, b: &Brick) -> usize {
        let vertices: i64 = b.cells.dims.iter().map(|d| d + 1).product();
        let mut bytes = vertices as usize * 4 + std::mem::size_of::<VertexBox>();
        if !self.is_in_memory() {
            let grown = IndexBox::new(b.cells.lo.map(|v| v - 3), b.cells.dims.map(|d| d + 6));
            let leaves: i64 = (0..3).map(|a| grown.hi()[a].div_euclid(8) - grown.lo[a].div_euclid(8) + 1).product();
            bytes += leaves as usize * 512 * 4;
        }
        bytes
    }
}
