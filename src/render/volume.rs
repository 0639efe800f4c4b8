//! The renderable volume: the kD-tree over a hierarchy's bricks, the
//! transfer function, and the brick data (resident, or built batch by batch
//! under a memory budget; see `bricks.rs`).

use rayon::prelude::*;

use super::error::Result;
use crate::amr::Hierarchy;
use crate::geom::View;
use crate::render::bricks::{BrickSource, BuiltBrick};
use crate::render::kdtree::KdTree;
use crate::render::reconstruct::Reconstruction;
use crate::transfer::TransferFunction;

/// A hierarchy ready to render with one transfer function: its kD-tree of
/// bricks, the bricks' vertex data (resident, or built batch by batch from
/// a source within a memory budget) and the transfer function's tables.
/// Built by [`crate::render::prepare`] (or the scene layer); rendered by
/// [`crate::render::render`].
pub struct Volume {
    /// The bricks and their visibility orders.
    pub tree: KdTree,
    /// What the field's values look like (tabulated, pre-integrated).
    pub transfer: TransferFunction,
    /// The domain's lower corner, dataset units.
    pub domain_left: [f64; 3],
    /// The domain's upper corner, dataset units.
    pub domain_right: [f64; 3],
    /// Smallest cell edge per level.
    pub cell_size: Vec<f64>,
    /// Resident data per brick; `None` for a brick the transfer function
    /// maps to nothing (skipped exactly), one this volume does not render,
    /// or one not resident (see `resident`).
    pub bricks: Vec<BuiltBrick>,
    /// Whether `bricks` holds everything to render; if not, the renderer
    /// builds batches from `source` within `budget` bytes.
    pub resident: bool,
    /// Where bricks are built from when not resident (a `.vdb` or a
    /// hierarchy in memory).
    pub source: Option<BrickSource>,
    /// Bytes of brick data a non-resident render keeps at once (`--memory`).
    pub budget: usize,
    /// The bricks this volume renders (all, unless it is one rank's part).
    pub active: Vec<bool>,
    /// How the field is modelled between cell centres.
    pub reconstruction: Reconstruction,
}

/// How a volume is opened.
#[derive(Debug, Clone, Default)]
pub struct VolumeOptions {
    /// Cap on resident brick data, in bytes (`--memory`).
    pub budget: Option<usize>,
    /// Render only these bricks (an MPI rank's part); all if `None`.
    pub part: Option<Vec<u32>>,
    /// Keep data of bricks the transfer function maps to nothing (for tests
    /// that compare against rendering without empty-space skipping).
    pub keep_empty: bool,
    /// Build nothing now: bricks are built when a render asks for them
    /// (view-dependent MPI parts).
    pub lazy: bool,
    /// How the field is modelled between cell centres (the scene's
    /// `[volume] reconstruction`).
    pub reconstruction: Reconstruction,
}

/// Share of the budget a batch may fill; the rest covers the renderer's
/// per-thread scratch and allocator slack.
const BATCH_SHARE: f64 = 0.9;

/// Bricks per resident build batch of a `.vdb`: OpenVDB keeps the leaves a
/// batch reads until the batch's grids are dropped, so building in a few
/// batches keeps that transient near an eighth of the field.
const RESIDENT_BATCHES: usize = 8;

/// Hands the heap's free pages back to the system. The build frees the
/// cells read and the patches (from `.vdb` files, OpenVDB's leaves) in
/// small blocks that glibc keeps for later small allocations, while the
/// film and the EXR writer's buffers, allocated after it, are large ones
/// it maps afresh: without this, a frame's peak holds both (about 120 MB
/// at 10⁸ cells, docs/performance.md).
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn malloc_trim(pad: usize) -> std::os::raw::c_int;
        }
        // SAFETY: glibc's malloc_trim only returns free heap pages to the
        // system; it takes no pointers and is thread-safe.
        unsafe {
            malloc_trim(0);
        }
    }
}

impl Volume {
    fn empty_shell(geometry: &Hierarchy, tf: TransferFunction) -> Volume {
        let tree = KdTree::build(geometry);
        let n = tree.bricks().len();
        let cell_size = (0..geometry.levels.len())
            .map(|l| geometry.cell_size(l).into_iter().fold(f64::INFINITY, f64::min))
            .collect();
        Volume {
            tree,
            transfer: tf,
            domain_left: geometry.domain_left,
            domain_right: geometry.domain_right,
            cell_size,
            bricks: vec![None; n],
            resident: true,
            source: None,
            budget: usize::MAX,
            active: vec![true; n],
            reconstruction: Reconstruction::Trilinear,
        }
    }

    /// Opens a volume over `source`: resident (every brick built now) unless
    /// a budget smaller than the bricks' estimated size is given.
    pub fn open(source: BrickSource, tf: TransferFunction, opts: &VolumeOptions) -> Result<Volume> {
        let mut vol = Volume::empty_shell(&source.geometry, tf);
        vol.reconstruction = opts.reconstruction;
        if let Some(part) = &opts.part {
            vol.active = vec![false; vol.active.len()];
            for &b in part {
                vol.active[b as usize] = true;
            }
        }
        let ids: Vec<u32> = (0..vol.active.len() as u32).filter(|&b| vol.active[b as usize]).collect();
        let total: usize = ids.iter().map(|&b| source.estimate_bytes(&vol.tree.bricks()[b as usize])).sum();
        vol.budget = opts.budget.unwrap_or(usize::MAX);
        if !opts.lazy && total as f64 <= vol.budget as f64 * BATCH_SHARE {
            let per =
                if source.is_in_memory() { ids.len().max(1) } else { ids.len().div_ceil(RESIDENT_BATCHES).max(1) };
            for chunk in ids.chunks(per) {
                let built = source.build(&vol.tree, chunk, &vol.transfer, vol.reconstruction, opts.keep_empty)?;
                for (&b, d) in chunk.iter().zip(built) {
                    vol.bricks[b as usize] = d;
                }
            }
            release_freed_memory();
            // (A rank's part of an MPI job may be empty space: only a whole
            // volume says so.)
            if opts.part.is_none() && !ids.is_empty() && vol.bricks.iter().all(|b| b.is_none()) {
                // Every brick was dropped as invisible: the frame will be
                // empty, which is nearly always a range in the wrong units
                // or scale rather than what was meant.
                let [lo, hi] = vol.transfer.range();
                crate::monitor::warn(&format!(
                    "the transfer function is zero over every value of the field (transfer.range [{lo}, {hi}], scale \
                     \"{}\"): the images will be empty; `amrcast info` shows the field's range (in the units of the \
                     file, which may not be those the range was written for)",
                    match vol.transfer.scale() {
                        crate::transfer::Scale::Linear => "linear",
                        crate::transfer::Scale::Log10 => "log",
                    }
                ));
            }
        } else {
            vol.resident = false;
        }
        vol.source = Some(source);
        Ok(vol)
    }

    /// The bricks to render from `view`, front to back, in batches whose
    /// estimated size fits the budget (a brick larger than the budget on its
    /// own gets a batch to itself); one batch when resident.
    pub fn batches(&self, view: View) -> Vec<Vec<u32>> {
        if self.resident {
            let all = self.tree.order(view, true).into_iter().filter(|&b| self.active[b as usize]).collect();
            return vec![all];
        }
        let source = self.source.as_ref().expect("a non-resident volume has a source");
        let cap = self.budget as f64 * BATCH_SHARE;
        let mut out: Vec<Vec<u32>> = Vec::new();
        let mut used = 0.0;
        for b in self.tree.order(view, true) {
            if !self.active[b as usize] {
                continue;
            }
            let bytes = source.estimate_bytes(&self.tree.bricks()[b as usize]) as f64;
            if out.is_empty() || used + bytes > cap {
                out.push(Vec::new());
                used = 0.0;
            }
            used += bytes;
            out.last_mut().expect("pushed").push(b);
        }
        out
    }

    /// Builds a batch: brick data indexed by brick (`None` outside it).
    pub fn load(&self, batch: &[u32]) -> Result<Vec<BuiltBrick>> {
        let source = self.source.as_ref().expect("a non-resident volume has a source");
        let built = source.build(&self.tree, batch, &self.transfer, self.reconstruction, false)?;
        let mut data = vec![None; self.tree.bricks().len()];
        for (&b, d) in batch.iter().zip(built) {
            data[b as usize] = d;
        }
        Ok(data)
    }

    /// Bytes of resident brick data.
    pub fn resident_bytes(&self) -> usize {
        self.bricks.iter().flatten().map(|b| b.bytes()).sum()
    }
}

/// Builds the resident volume of `field` of an in-memory hierarchy.
pub fn prepare(h: &Hierarchy, field: &str, tf: TransferFunction) -> Result<Volume> {
    prepare_with(h, field, tf, false)
}

/// As [`prepare`], optionally keeping bricks the transfer function maps to
/// nothing.
pub fn prepare_with(h: &Hierarchy, field: &str, tf: TransferFunction, keep_empty: bool) -> Result<Volume> {
    use crate::amr::HierarchyCells;
    use crate::render::reconstruct::Reconstructor;
    let mut vol = Volume::empty_shell(h, tf);
    let cells = HierarchyCells::new(h, field)?;
    let tf = &vol.transfer;
    let to_scaled = |v: f64| tf.to_scaled(v);
    let r = Reconstructor::new(h, &cells, &to_scaled);
    let built: Vec<BuiltBrick> = vol
        .tree
        .bricks()
        .par_iter()
        .map(|b| {
            let vb = r.brick(b.level, b.cells)?;
            Ok(crate::render::bricks::keep(vb, tf, keep_empty))
        })
        .collect::<Result<_>>()?;
    vol.bricks = built;
    Ok(vol)
}
