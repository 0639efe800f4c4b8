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
use crate::render::kdtree::{Brick, KdTree, MAX_BRICK};
use crate::render::reconstruct::{bend, Reconstruction, Reconstructor, VertexBox};
use crate::transfer::TransferFunction;
use crate::vdbio::VdbCells;

/// Edge, in cells of a brick's level, of the tiles of a box whose bricks
/// are built together (a group's patch spans at most twice this per axis,
/// as a brick is at most MAX_BRICK long).
const GROUP_TILE: i64 = MAX_BRICK;

/// Where cell values come from.
enum Cells {
    Memory { h: Hierarchy, field: String },
    Vdb(VdbCells),
}

/// A built brick's data, or `None` if the transfer function is zero over
/// all its values (all NaN maps to nothing too) and `keep_empty` is off.
/// Its sharp blocks and its dark cells are marked.
pub fn keep(mut vb: VertexBox, tf: &TransferFunction, keep_empty: bool) -> BuiltBrick {
    let [lo, hi] = vb.range;
    if !keep_empty && (lo > hi || tf.is_zero_on(lo, hi)) {
        return None;
    }
    if vb.reconstruction == Reconstruction::Cells {
        return Some(Arc::new(vb)); // crossed cell by cell: no blocks to mark
    }
    // Refinement is part of the integrator's model, and the dark cells
    // only pass over what adds exactly nothing: both marked whatever
    // `keep_empty` says, so every way of building bricks renders alike.
    vb.mark_sharp_blocks(|a, b| tf.sharp_between(a, b));
    vb.step_scale = step_scale(&vb, tf);
    if tf.zero_somewhere_on(lo, hi) {
        // Rays step over the cells whose values all map to nothing
        // (`BrickRun::skip_dark_cells`); near a narrow feature the packet
        // kernel also passes over packets that stay clear of it
        // (`BrickRun::dark_margin`), which needs the field's slopes.
        let margin = vb.rounding_margin();
        vb.dark_cells = vb.dark_cells(|a, b| tf.zero_window(a, margin).is_some_and(|w| tf.values_within([a, b], w)));
        if vb.sharp_blocks.is_some() {
            vb.slopes = vb.slopes();
        }
    }
    Some(Arc::new(vb))
}

/// The coarsest lattice steps a brick may take, as multiples of its
/// level's (see [`step_scale`]).
pub const STEP_SCALES: [f64; 2] = [2.0, 4.0];

/// The step of bricks with sharp blocks, as a multiple of their level's:
/// half. Refinement cuts a segment by how far its field leaves the chord
/// (which goes as the square of its length) against its span; at half
/// the step far fewer segments are cut, and each piece is shorter, so
/// refinement can hold a looser tolerance ([`REFINE_TOLERANCE`]) with a
/// smaller error than the full step at a tight one (docs/rendering.md,
/// "Refinement"; the study in docs/performance.md). Always on, as
/// refinement is: `adaptive_step` governs the coarser steps only.
///
/// [`REFINE_TOLERANCE`]: crate::transfer::segment::REFINE_TOLERANCE
pub const SHARP_STEP_SCALE: f64 = 0.5;

/// The error the linear model may be predicted to make, at most, where a
/// brick takes a coarser step: the most the field can leave the straight
/// line between two samples anywhere in the brick (`reconstruct::bend`)
/// times the transfer function's steepest slope over the brick's values,
/// as a fraction of a channel's largest value. The prediction is a worst
/// case (the worst vertex, the steepest slope, the worst place of a face
/// crossing, all at once): on the error study's datasets the images came
/// out 50–65× closer to the converged reference than it, the worst pixel
/// about 1e-3 of the peak. From the study (docs/rendering.md, "Coarser
/// steps where the field is smooth"): 1/32 gave the same worst pixel for
/// 1.5× the samples on smooth data; 1/8 took wide layers to 5e-3.
pub const STEP_ERROR: f64 = 1.0 / 16.0;

/// The multiple of its level's lattice step a brick's segments may take
/// (1, [`SHARP_STEP_SCALE`] or one of [`STEP_SCALES`]): for a brick without
/// sharp blocks, the largest with which the linear model
/// of the field between two samples is predicted to misjudge the transfer
/// function by at most [`STEP_ERROR`] at the default step density. A
/// segment of `l` cells leaves the straight line by at most `bend(K, l)`,
/// `K` the brick's [`VertexBox::curvature`]; the transfer function turns
/// that into at most `S bend(K, l)` of a channel's peak, `S` its
/// [`TransferFunction::max_slope_on`] the brick's values. Bricks with
/// sharp blocks (whose segments are refined) take [`SHARP_STEP_SCALE`];
/// bricks with non-finite values keep their step, and so does every brick
/// of an emission-only transfer function: a projection along a grid axis is
/// exact at whole step densities (the field is linear between cell faces),
/// which a scale would give up wherever `density / scale` is not whole
/// (and the projection is cheap anyway). The scale depends on the data and
/// the transfer function only, not on the step density or the camera, so
/// the error still falls as the square of the step and frames stay
/// continuous; the lattices of the scales nest (powers of two).
pub fn step_scale(vb: &VertexBox, tf: &TransferFunction) -> f64 {
    let [lo, hi] = vb.range;
    if vb.sharp_blocks.is_some() {
        return SHARP_STEP_SCALE;
    }
    if lo > hi || tf.emission_only() {
        return 1.0;
    }
    let slope = tf.max_slope_on(lo, hi);
    // Whether scale `c` (segments of c / d cells at the default density d)
    // keeps the predicted error within bounds for curvature `k`.
    let fits = |k: [f64; 2], c: f64| slope * bend(k, c / crate::render::integrate::DEFAULT_STEP_DENSITY) <= STEP_ERROR;
    let widen = |[j, m]: [f32; 2]| [j as f64, m as f64];
    let Some(k) = vb.curvature(|j, m| fits(widen([j, m]), STEP_SCALES[0])) else { return 1.0 };
    STEP_SCALES.iter().copied().filter(|&c| fits(widen(k), c)).fold(1.0, f64::max)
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

    /// Builds the bricks `ids` of `tree` as `reconstruction` models the
    /// field, in parallel; the result is in the order of `ids`.
    pub fn build(
        &self,
        tree: &KdTree,
        ids: &[u32],
        tf: &TransferFunction,
        reconstruction: Reconstruction,
        keep_empty: bool,
    ) -> Result<Vec<BuiltBrick>> {
        let to_scaled = |v: f64| tf.to_scaled(v);
        let bricks = tree.bricks();
        // Bricks of one box are built together from one patch (see
        // `Reconstructor::bricks`): the kD-tree cuts a coarse box around its
        // finer boxes into several bricks, which built alone would each read
        // their cells and a margin of three cells and look up their hanging
        // vertices again. A group holds the bricks of a box that start in
        // one GROUP_TILE³ tile of it, so its patch stays bounded on a large
        // box. Groups are ordered by box, which keeps a box's bricks in one
        // group however `ids` is ordered.
        let key = |k: usize| {
            let b = &bricks[ids[k] as usize];
            (b.level, b.covering.lo, b.cells.lo.map(|v| v.div_euclid(GROUP_TILE)))
        };
        let mut order: Vec<usize> = (0..ids.len()).collect();
        order.sort_by_key(|&k| key(k));
        let groups: Vec<&[usize]> = order.chunk_by(|&a, &b| key(a) == key(b)).collect();
        let run = |cells: &dyn CellSource| -> Result<Vec<BuiltBrick>> {
            let r = Reconstructor::new(&self.geometry, cells, &to_scaled);
            let built = groups
                .par_iter()
                .map(|g| {
                    // Group by group, as long loops do: a stop the monitor
                    // asks for ends the build part-way.
                    if crate::monitor::cancelled() {
                        return Err(Error::read(crate::monitor::Cancelled));
                    }
                    let b = &bricks[ids[g[0]] as usize];
                    let parts: Vec<IndexBox> = g.iter().map(|&k| bricks[ids[k] as usize].cells).collect();
                    let vbs = match reconstruction {
                        Reconstruction::Trilinear => r.bricks(b.level, &parts)?,
                        Reconstruction::Cells => r.cell_bricks(b.level, &parts)?,
                    };
                    Ok(g.iter().zip(vbs).map(|(&k, vb)| (k, keep(vb, tf, keep_empty))).collect::<Vec<_>>())
                })
                .collect::<Result<Vec<_>>>()?;
            let mut out = vec![None; ids.len()];
            for (k, d) in built.into_iter().flatten() {
                out[k] = d;
            }
            Ok(out)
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
    /// array and a bit per cell (the dark cells, `VertexBox::bytes`), plus
    /// (for a `.vdb`) the voxel leaves (8³ floats) its cells and their
    /// margin touch, which OpenVDB keeps until the batch ends.
    pub fn estimate_bytes(&self, b: &Brick) -> usize {
        let vertices: i64 = b.cells.dims.iter().map(|d| d + 1).product();
        let cells: i64 = b.cells.dims.iter().product();
        let mut bytes = vertices as usize * 4 + (cells as usize).div_ceil(64) * 8 + std::mem::size_of::<VertexBox>();
        if !self.is_in_memory() {
            let grown = IndexBox::new(b.cells.lo.map(|v| v - 3), b.cells.dims.map(|d| d + 6));
            let leaves: i64 = (0..3).map(|a| grown.hi()[a].div_euclid(8) - grown.lo[a].div_euclid(8) + 1).product();
            bytes += leaves as usize * 512 * 4;
        }
        bytes
    }
}
