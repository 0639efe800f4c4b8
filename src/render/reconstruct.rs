//! Field reconstruction: from cell-centred AMR data to a function that is
//! trilinear inside every cell of every level and **continuous everywhere**,
//! across box faces and across level boundaries (no seams).
//!
//! Method (vertex-centred, with hanging-vertex constraints):
//! 1. Values are first mapped to the transfer function's scale (log10 or
//!    linear), so interpolation happens in the space colours are chosen in.
//! 2. Each box gets values at its cell *corners* (vertices). A vertex whose
//!    eight neighbouring cells all belong to this level (in this box or in a
//!    neighbouring box of the same level) takes their average; NaN cells are
//!    left out of the average (a vertex with only NaN neighbours is NaN,
//!    which the transfer function maps to nothing).
//! 3. A vertex on the boundary of the level's coverage — some neighbouring
//!    cell inside the domain belongs to no box of this level — takes the
//!    value of the coarser level's reconstruction at that point. The coarser
//!    reconstruction is trilinear within each coarse cell and every fine cell
//!    lies inside one coarse cell, so on the shared face the fine trilinear
//!    interpolant equals the coarse one exactly: no crack, no seam.
//! 4. At the domain faces, vertices are extrapolated linearly from the two
//!    vertices inward (axis by axis), so linear fields are reproduced
//!    exactly up to the domain boundary. Those are the level's vertices
//!    there by the rules above, whichever box holds them: a box one cell
//!    thick at a face extrapolates from its neighbour's vertex. A level
//!    two cells thick along an axis has one vertex inward of each face
//!    there; the face vertex's own value before extrapolation (the average
//!    of the cells inside, the field half a cell in) is the second.
//!
//! Sampling is then plain trilinear interpolation of a vertex array.
//!
//! Every rule above looks only at a vertex's eight cells, the two vertices
//! inward of a domain face, and the coarser level near the vertex. So the
//! vertices of any part of a box can be computed on their own, from the
//! cells around that part: [`Reconstructor::brick`] builds one kD-tree
//! brick's vertices from a [`CellSource`] (an in-memory hierarchy, or a
//! `.vdb` read region by region), which is what lets a renderer hold only
//! the bricks it needs (`--memory`, MPI ranks). The result is a pure
//! function of the brick, so a brick built twice is built bit for bit the
//! same, and vertices shared by neighbouring bricks agree.

use super::error::{Error, Result};
use std::sync::OnceLock;

use crate::amr::{BoxIndex, CellSource, Hierarchy, IndexBox};

/// How the field is reconstructed between cell centres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reconstruction {
    /// Trilinear in every cell between vertex values, continuous across
    /// faces and levels (the module notes): the default.
    #[default]
    Trilinear,
    /// Each cell's value holds through the cell (piecewise constant), as
    /// the code wrote it: integrals of cell data are exact sums over the
    /// cells a ray crosses, which is what yt's `ProjectionPlot` and
    /// `off_axis_projection` compute. Brick data are then the cells
    /// themselves (see `cells.rs`).
    Cells,
}

/// Vertex values of one brick (or box): `(dims + 1)` per axis, x slowest;
/// or, under [`Reconstruction::Cells`], its cell values (`dims` per axis).
#[derive(Debug, Clone)]
pub struct VertexBox {
    /// The cells (of its level's index space) the vertices span.
    pub cells: IndexBox,
    /// Dataset position of the lower corner.
    pub left_edge: [f64; 3],
    /// Cells per unit length, per axis.
    pub inv_cell: [f64; 3],
    /// The vertex values, in the transfer function's scale (log10 or
    /// linear), NaN where the data are.
    pub values: Vec<f32>,
    /// Smallest and largest non-NaN vertex value (for empty-space skipping).
    pub range: [f32; 2],
    /// Blocks whose segments the integrator refines, if any (see
    /// [`VertexBox::mark_sharp_blocks`]).
    pub sharp_blocks: Option<BlockFlags>,
    /// Column integrals for axis-aligned projections, built on first use
    /// (`column.rs`).
    pub columns: super::column::Columns,
    /// What `values` holds: vertices (trilinear) or cells.
    pub reconstruction: Reconstruction,
    /// The brick's lattice step as a multiple of the level's (1, 2 or 4):
    /// coarser where the field is smooth enough (see `bricks::keep`).
    pub step_scale: f64,
    /// The largest change of the vertex values between neighbours along
    /// each axis ([`VertexBox::slopes`]), in bricks with sharp blocks where
    /// the transfer function maps some of the values to nothing (`None`
    /// otherwise, or where a value is not finite): how fast the field can
    /// change along a ray, for passing over packets that add nothing
    /// (`BrickRun::dark_margin`).
    pub slopes: Option<[f32; 3]>,
    /// The cells where the transfer function maps every value to nothing,
    /// in bricks where it maps some of them to nothing
    /// ([`VertexBox::dark_cells`]): a ray steps over them
    /// (`BrickRun::skip_dark_cells`).
    pub dark_cells: Option<CellBits>,
}

/// A bit per cell of a brick, x slowest (as the cells' vertices are laid
/// out).
#[derive(Debug, Clone)]
pub struct CellBits {
    words: Box<[u64]>,
    /// Cells between neighbours along x, y and z in the bit order.
    pub strides: [i64; 3],
}

impl CellBits {
    /// Whether the cell at index `i` (from `strides`) has its bit set.
    #[inline(always)]
    pub fn has(&self, i: i64) -> bool {
        self.words[(i >> 6) as usize] >> (i & 63) & 1 != 0
    }

    /// The index of cell `c`.
    #[inline(always)]
    pub fn index(&self, c: [i64; 3]) -> i64 {
        c[0] * self.strides[0] + c[1] * self.strides[1] + c[2]
    }
}

/// The most a field of curvature `[J, M]` ([`VertexBox::curvature`]) can
/// leave the chord over a segment of `l` cells.
pub fn bend([j, m]: [f64; 2], l: f64) -> f64 {
    j * (l * l / 8.0 + l / 4.0) + m * l * l / 8.0
}

/// Edge of a block of cells flagged sharp, in cells (a power of two: the
/// packet kernel finds a cell's block by a shift).
pub const BLOCK: i64 = 1 << BLOCK_SHIFT;
/// log2 of [`BLOCK`].
pub const BLOCK_SHIFT: u32 = 3;

/// A flag per `BLOCK³`-cell block of a brick: the sharp ones (values near
/// a narrow transfer-function feature: segments there are refined).
#[derive(Debug, Clone)]
pub struct BlockFlags {
    /// Blocks per axis.
    pub n: [usize; 3],
    /// One flag per block, x slowest.
    pub flags: Vec<bool>,
}

impl BlockFlags {
    /// Whether the block holding cell `c` (brick-local) is flagged.
    #[inline(always)]
    pub fn has(&self, c: [i64; 3]) -> bool {
        let b = c.map(|v| (v / BLOCK) as usize);
        self.flags[(b[0] * self.n[1] + b[1]) * self.n[2] + b[2]]
    }
}

/// Trilinear interpolation of the cell with lower vertex `base` in a vertex
/// array with strides `(sx, sy, 1)`, at fractions `f`.
#[inline(always)]
fn trilinear(v: &[f32], base: usize, sx: usize, sy: usize, f: [f32; 3]) -> f32 {
    // One bounds check for the cell's far corner instead of eight.
    let v = &v[base..=base + sx + sy + 1];
    let c = |o: usize| v[o];
    let (x0, x1) = (1.0 - f[0], f[0]);
    let (y0, y1) = (1.0 - f[1], f[1]);
    let (z0, z1) = (1.0 - f[2], f[2]);
    let a = (c(0) * z0 + c(1) * z1) * y0 + (c(sy) * z0 + c(sy + 1) * z1) * y1;
    let b = (c(sx) * z0 + c(sx + 1) * z1) * y0 + (c(sx + sy) * z0 + c(sx + sy + 1) * z1) * y1;
    a * x0 + b * x1
}

/// The cell holding `p` (in cells from the lower corner of a block of
/// `dims` cells; clamped onto the block) and the fractions inside it.
#[inline(always)]
fn cell_of(p: [f64; 3], dims: [i64; 3]) -> ([i64; 3], [f32; 3]) {
    let mut i = [0i64; 3];
    let mut f = [0f32; 3];
    for a in 0..3 {
        // `max` maps NaN to 0, so x is finite and in [0, dims].
        let x = p[a].max(0.0).min(dims[a] as f64);
        // SAFETY: x is finite, non-negative and below 2^31 (box dimensions
        // are far smaller), so truncation is the floor and cannot overflow;
        // the unchecked conversion is one instruction, the checked one a
        // saturating sequence (and floor() a libm call on baseline x86-64).
        let c = unsafe { x.to_int_unchecked::<i32>() } as i64;
        i[a] = c.min(dims[a] - 1);
        f[a] = (x - i[a] as f64) as f32;
    }
    (i, f)
}

impl VertexBox {
    /// A trilinear brick of unit cells at the origin over `cells`, with
    /// vertex values `values` of range `range`, nothing marked (for tests).
    #[cfg(test)]
    pub(crate) fn trilinear(cells: IndexBox, values: Vec<f32>, range: [f32; 2]) -> VertexBox {
        VertexBox {
            cells,
            left_edge: [0.0; 3],
            inv_cell: [1.0; 3],
            values,
            range,
            sharp_blocks: None,
            columns: Default::default(),
            reconstruction: Reconstruction::Trilinear,
            step_scale: 1.0,
            slopes: None,
            dark_cells: None,
        }
    }

    fn stride(&self) -> (usize, usize) {
        let ny = self.cells.dims[1] as usize + 1;
        let nz = self.cells.dims[2] as usize + 1;
        (ny * nz, nz)
    }

    /// Trilinear sample at `p`, given in cells from the lower corner
    /// (vertex `(i, j, k)` sits at `p = (i, j, k)`). Points slightly outside
    /// are clamped onto the box.
    #[inline]
    pub fn sample_local(&self, p: [f64; 3]) -> f32 {
        let (i, f) = self.locate(p);
        self.sample_cell(i, f)
    }

    /// The cell holding local position `p` (clamped onto the box) and the
    /// fractions inside it.
    #[inline(always)]
    pub fn locate(&self, p: [f64; 3]) -> ([i64; 3], [f32; 3]) {
        cell_of(p, self.cells.dims)
    }

    /// Trilinear interpolation in cell `i` at fractions `f` (from `locate`).
    #[inline(always)]
    pub fn sample_cell(&self, i: [i64; 3], f: [f32; 3]) -> f32 {
        let (sx, sy) = self.stride();
        trilinear(&self.values, i[0] as usize * sx + i[1] as usize * sy + i[2] as usize, sx, sy, f)
    }

    /// How far (scaled units) a trilinear sample may lie outside the
    /// range of the vertices it interpolates, by its f32 rounding: a few
    /// ulps of the largest of them, bounded by the brick's range,
    /// generously.
    #[inline(always)]
    pub fn rounding_margin(&self) -> f64 {
        let [lo, hi] = self.range;
        1e-5 * (lo.abs().max(hi.abs()) as f64 + 1.0)
    }

    /// The cells whose eight vertex values `dark(lo, hi)` says lie, with
    /// every value within [`rounding_margin`](Self::rounding_margin) of
    /// them, in one stretch the transfer function maps to nothing: the
    /// trilinear field anywhere in such a cell is a convex combination of
    /// its vertices, so every sample there, and every segment between two
    /// samples in a string of them, adds exactly nothing. (Neighbouring
    /// cells share four vertices, so a string of dark cells lies in one
    /// stretch.) `None` for a box of cells.
    pub fn dark_cells(&self, dark: impl Fn(f32, f32) -> bool) -> Option<CellBits> {
        if self.reconstruction != Reconstruction::Trilinear {
            return None;
        }
        let (sx, sy) = self.stride();
        let d = self.cells.dims.map(|d| d as usize);
        let count = d[0] * d[1] * d[2];
        let mut words = vec![0u64; count.div_ceil(64)].into_boxed_slice();
        let v = &self.values;
        let mut bit = 0usize;
        for i in 0..d[0] {
            for j in 0..d[1] {
                for k in 0..d[2] {
                    let o = i * sx + j * sy + k;
                    let corners = [0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1].map(|q| v[o + q]);
                    let (lo, hi) =
                        corners.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| (lo.min(x), hi.max(x)));
                    if dark(lo, hi) {
                        words[bit >> 6] |= 1 << (bit & 63);
                    }
                    bit += 1;
                }
            }
        }
        Some(CellBits { words, strides: [(d[1] * d[2]) as i64, d[2] as i64, 1] })
    }

    /// The largest |difference| between neighbouring vertex values along
    /// x, y and z: inside a cell the trilinear field's partial derivative
    /// along an axis interpolates the four differences on the cell's edges
    /// along it, so it never exceeds this (per cell). `None` for a box of
    /// cells or a non-finite value.
    pub fn slopes(&self) -> Option<[f32; 3]> {
        let (sx, sy) = self.stride();
        let v = &self.values;
        let mut m = [0f32; 3];
        let finite = self.scan_vertices(|o, after| {
            for (a, step) in [sx, sy, 1].into_iter().enumerate() {
                if after[a] >= 1 {
                    m[a] = m[a].max((v[o + step] - v[o]).abs());
                }
            }
            true
        });
        finite.then_some(m)
    }

    /// How much the brick's field can bend along a line, as `[J, M]`: `J`
    /// the sum over the axes of the largest second difference of the
    /// vertex values along each, `M` the sum over the pairs of axes of the
    /// largest mixed one. Inside a cell the trilinear field along a line of
    /// unit speed (in cells) bends by at most `M` per cell² (its mixed
    /// terms); at a cell face its slope along the line jumps by at most `J`
    /// (the axis second differences are those jumps: the field is only
    /// continuous across faces). A segment of `l` cells crosses faces at
    /// most `l + 1` times per axis, so it leaves the chord between its ends
    /// by at most `bend(l) = J (l²/8 + l/4) + M l²/8`
    /// ([`bend`]; one jump `J` mid-segment alone gives `J l / 4`).
    /// `None` for a box of cells, a non-finite value, or once `fits(J, M)`
    /// fails (the sums only grow as the scan goes on).
    pub fn curvature(&self, fits: impl Fn(f32, f32) -> bool) -> Option<[f32; 2]> {
        let (sx, sy) = self.stride();
        let v = &self.values;
        // Largest |second difference| along x, y, z, then mixed xy, xz, yz.
        let mut m = [0f32; 6];
        let strides = [sx, sy, 1];
        let done = self.scan_vertices(|o, after| {
            let x = v[o];
            for a in 0..3 {
                if after[a] >= 2 {
                    let s = strides[a];
                    m[a] = m[a].max((v[o + 2 * s] - 2.0 * v[o + s] + x).abs());
                }
            }
            for (slot, (p, q)) in [(0, 1), (0, 2), (1, 2)].into_iter().enumerate() {
                if after[p] >= 1 && after[q] >= 1 {
                    let (a, b) = (strides[p], strides[q]);
                    m[3 + slot] = m[3 + slot].max((v[o + a + b] - v[o + a] - v[o + b] + x).abs());
                }
            }
            // Checked at each row's end: the sums only grow.
            after[2] > 0 || fits(m[0] + m[1] + m[2], m[3] + m[4] + m[5])
        });
        done.then_some([m[0] + m[1] + m[2], m[3] + m[4] + m[5]])
    }

    /// Visits every vertex, x slowest, with its offset in `values` and how
    /// many vertices follow it along each axis, while `visit` says go on.
    /// False when `visit` stopped, a value is not finite, or the brick is a
    /// box of cells (no vertices).
    fn scan_vertices(&self, mut visit: impl FnMut(usize, [usize; 3]) -> bool) -> bool {
        if self.reconstruction != Reconstruction::Trilinear {
            return false;
        }
        let (sx, sy) = self.stride();
        let d = self.cells.dims.map(|d| d as usize + 1);
        for i in 0..d[0] {
            for j in 0..d[1] {
                let row = i * sx + j * sy;
                for k in 0..d[2] {
                    let o = row + k;
                    if !self.values[o].is_finite() || !visit(o, [d[0] - 1 - i, d[1] - 1 - j, d[2] - 1 - k]) {
                        return false;
                    }
                }
            }
        }
        true
    }

    /// Marks the sharp blocks, from one pass over the vertices (each
    /// block's vertex range): `sharp(lo, hi)` says the transfer function
    /// has a sharp feature within the vertex values of the block *and its
    /// neighbours* (a segment no longer than `BLOCK` cells that starts in a
    /// block stays inside them, so the flag of its front sample's block
    /// bounds every value along it). `sharp` must hold on an interval
    /// whenever it holds on a part of it: a brick whose whole range has no
    /// sharp feature is passed over without a scan.
    pub fn mark_sharp_blocks(&mut self, sharp: impl Fn(f32, f32) -> bool) {
        let [lo, hi] = self.range;
        self.sharp_blocks = None;
        if lo <= hi && sharp(lo, hi) {
            let (n, ranges) = self.block_ranges();
            self.sharp_blocks = grown_flags(n, &ranges, |[a, b]| a <= b && sharp(a, b));
        }
    }

    /// Blocks per axis, and each block's vertex range (`range_of` its
    /// cells), x slowest.
    fn block_ranges(&self) -> ([usize; 3], Vec<[f32; 2]>) {
        let n = self.cells.dims.map(|d| ((d + BLOCK - 1) / BLOCK) as usize);
        let mut ranges = Vec::with_capacity(n[0] * n[1] * n[2]);
        for bx in 0..n[0] as i64 {
            for by in 0..n[1] as i64 {
                for bz in 0..n[2] as i64 {
                    let lo = [bx, by, bz].map(|v| v * BLOCK);
                    let dims = [0, 1, 2].map(|a| (lo[a] + BLOCK).min(self.cells.dims[a]) - lo[a]);
                    ranges.push(self.range_of(&IndexBox::new([0, 1, 2].map(|a| self.cells.lo[a] + lo[a]), dims)));
                }
            }
        }
        (n, ranges)
    }

    /// Smallest and largest non-NaN vertex value over the vertices of
    /// `cells` (a sub-box of this box): bounds every sample inside it.
    pub fn range_of(&self, cells: &IndexBox) -> [f32; 2] {
        let (sx, sy) = self.stride();
        let mut r = [f32::INFINITY, f32::NEG_INFINITY];
        let lo = [0, 1, 2].map(|a| (cells.lo[a] - self.cells.lo[a]).max(0) as usize);
        let hi = [0, 1, 2].map(|a| ((cells.hi()[a] - self.cells.lo[a]) as usize).min(self.cells.dims[a] as usize));
        for i in lo[0]..=hi[0] {
            for j in lo[1]..=hi[1] {
                // `min` and `max` pass over NaN (they return the other value).
                for &v in &self.values[i * sx + j * sy + lo[2]..=i * sx + j * sy + hi[2]] {
                    r = [r[0].min(v), r[1].max(v)];
                }
            }
        }
        r
    }

    /// Trilinear sample at a dataset position.
    #[inline]
    pub fn sample(&self, x: [f64; 3]) -> f32 {
        self.sample_local([0, 1, 2].map(|a| (x[a] - self.left_edge[a]) * self.inv_cell[a]))
    }

    /// Bytes held (what `--memory` counts): the vertex values and the dark
    /// cells' bits.
    pub fn bytes(&self) -> usize {
        let bits = self.dark_cells.as_ref().map_or(0, |b| b.words.len() * 8);
        self.values.len() * std::mem::size_of::<f32>() + bits + std::mem::size_of::<Self>()
    }
}

/// The blocks (`n` per axis, their vertex `ranges` x slowest) whose range
/// over the block and its neighbours satisfies `flag`; `None` when none
/// does. A block grown by BLOCK cells each way holds exactly the vertices of
/// its neighbours (clipped at the brick's faces, as the blocks are), so its
/// range is the union of theirs: 27 reads per block instead of a scan of
/// 27 blocks' vertices.
fn grown_flags(n: [usize; 3], ranges: &[[f32; 2]], flag: impl Fn([f32; 2]) -> bool) -> Option<BlockFlags> {
    let around = |b: usize, n: usize| b.saturating_sub(1)..(b + 2).min(n);
    let mut flags = Vec::with_capacity(ranges.len());
    for bx in 0..n[0] {
        for by in 0..n[1] {
            for bz in 0..n[2] {
                let mut r = [f32::INFINITY, f32::NEG_INFINITY];
                for x in around(bx, n[0]) {
                    for y in around(by, n[1]) {
                        for q in &ranges[(x * n[1] + y) * n[2]..][around(bz, n[2])] {
                            r = [r[0].min(q[0]), r[1].max(q[1])];
                        }
                    }
                }
                flags.push(flag(r));
            }
        }
    }
    flags.iter().any(|&e| e).then_some(BlockFlags { n, flags })
}

/// Builds vertex values of bricks: the hierarchy's geometry (its field data
/// is not used; it may have none), a cell source, and the map from values
/// to the transfer function's scale (log10 or linear).
pub struct Reconstructor<'a> {
    /// The boxes (fields unused).
    pub geometry: &'a Hierarchy,
    /// Where cell values come from (memory or a `.vdb`).
    pub cells: &'a dyn CellSource,
    /// Cell value to the transfer function's scale.
    pub to_scaled: &'a (dyn Fn(f64) -> f64 + Sync),
    /// Per level, a bucket index of its boxes (built on first use): a
    /// brick's cells and hanging vertices look up the boxes around them
    /// instead of scanning every box of the level, which made building all
    /// bricks quadratic in the number of boxes.
    pub index: OnceLock<Vec<BoxIndex>>,
}

/// Vertex values over an inclusive vertex range `lo ..= lo + dims - 1` of
/// one box (absolute level indices), x slowest.
struct Patch {
    lo: [i64; 3],
    dims: [i64; 3],
    values: Vec<f32>,
}

impl Patch {
    fn at(&self, v: [i64; 3]) -> usize {
        (((v[0] - self.lo[0]) * self.dims[1] + (v[1] - self.lo[1])) * self.dims[2] + (v[2] - self.lo[2])) as usize
    }
}

/// `f(cell)` for every cell of `b`, x slowest (the order cell sources
/// fill).
fn for_each_cell(b: &IndexBox, mut f: impl FnMut([i64; 3])) {
    for x in b.lo[0]..b.hi()[0] {
        for y in b.lo[1]..b.hi()[1] {
            for z in b.lo[2]..b.hi()[2] {
                f([x, y, z]);
            }
        }
    }
}

const COVERED: u8 = 1;
const UNCOVERED: u8 = 2;
const OUTSIDE: u8 = 3;

impl Reconstructor<'_> {
    /// A reconstructor of `geometry`'s boxes from `cells`, values mapped by
    /// `to_scaled`.
    pub fn new<'a>(
        geometry: &'a Hierarchy,
        cells: &'a dyn CellSource,
        to_scaled: &'a (dyn Fn(f64) -> f64 + Sync),
    ) -> Reconstructor<'a> {
        Reconstructor { geometry, cells, to_scaled, index: OnceLock::new() }
    }

    fn level_index(&self, l: usize) -> &BoxIndex {
        &self.index.get_or_init(|| self.geometry.levels.iter().map(|lv| BoxIndex::new(lv.boxes.clone())).collect())[l]
    }

    /// The vertices of `cells` (cells of level `l`, all covered by its
    /// boxes), ready to sample.
    pub fn brick(&self, l: usize, cells: IndexBox) -> Result<VertexBox> {
        let p = self.patch(l, cells.lo, cells.hi())?;
        Ok(self.cut(l, &p, cells))
    }

    /// The vertices of each of `parts` (cells of level `l`, all covered by
    /// its boxes; neighbours, such as the parts of one box), from one patch
    /// over their bounding box: equal bit for bit to building each alone
    /// (every vertex is a function of its position), while the cells read,
    /// the margins and the hanging-vertex look-ups are done once for the
    /// neighbouring parts instead of once per part.
    pub fn bricks(&self, l: usize, parts: &[IndexBox]) -> Result<Vec<VertexBox>> {
        let Some(first) = parts.first() else { return Ok(Vec::new()) };
        let (mut lo, mut hi) = (first.lo, first.hi());
        for c in parts {
            let h = c.hi();
            for a in 0..3 {
                lo[a] = lo[a].min(c.lo[a]);
                hi[a] = hi[a].max(h[a]);
            }
        }
        let p = self.patch(l, lo, hi)?;
        Ok(parts.iter().map(|&cells| self.cut(l, &p, cells)).collect())
    }

    /// The vertices of `cells` out of a patch holding them.
    fn cut(&self, l: usize, p: &Patch, cells: IndexBox) -> VertexBox {
        let vd = cells.dims.map(|d| d + 1);
        let mut values = Vec::with_capacity((vd[0] * vd[1] * vd[2]) as usize);
        for i in 0..vd[0] {
            for j in 0..vd[1] {
                let row = p.at([cells.lo[0] + i, cells.lo[1] + j, cells.lo[2]]);
                values.extend_from_slice(&p.values[row..row + vd[2] as usize]);
            }
        }
        self.vertex_box(l, cells, values, Reconstruction::Trilinear)
    }

    /// The brick of `cells` (on level `l`) holding `values` as
    /// `reconstruction` lays them out, with their range.
    fn vertex_box(&self, l: usize, cells: IndexBox, values: Vec<f32>, reconstruction: Reconstruction) -> VertexBox {
        let range = values
            .iter()
            .filter(|v| !v.is_nan())
            .fold([f32::INFINITY, f32::NEG_INFINITY], |r, &v| [r[0].min(v), r[1].max(v)]);
        let h = self.geometry;
        VertexBox {
            cells,
            left_edge: h.left_edge(l, cells.lo),
            inv_cell: h.cell_size(l).map(|d| 1.0 / d),
            values,
            range,
            sharp_blocks: None,
            columns: Default::default(),
            reconstruction,
            step_scale: 1.0,
            slopes: None,
            dark_cells: None,
        }
    }

    /// The cells of each of `parts` (parts of one covering box of level
    /// `l`) in the transfer function's scale, for [`Reconstruction::Cells`].
    pub fn cell_bricks(&self, l: usize, parts: &[IndexBox]) -> Result<Vec<VertexBox>> {
        parts
            .iter()
            .map(|&cells| {
                let mut values = vec![f32::NAN; cells.cells() as usize];
                self.each_box_part(l, &cells, |part, raw| {
                    let mut src = raw.iter();
                    for_each_cell(part, |c| {
                        values[cells.offset(c)] =
                            (self.to_scaled)(*src.next().expect("sized to the part") as f64) as f32;
                    });
                })?;
                Ok(self.vertex_box(l, cells, values, Reconstruction::Cells))
            })
            .collect()
    }

    /// Reads the cells of `region` (of level `l`) box by box: `f(part,
    /// values)` for each part of a box of the level inside it (its cells x
    /// slowest), boxes in index order.
    fn each_box_part(&self, l: usize, region: &IndexBox, mut f: impl FnMut(&IndexBox, &[f32])) -> Result<()> {
        let boxes = &self.geometry.levels[l].boxes;
        let mut buf = Vec::new();
        for i in self.level_index(l).query(region) {
            let part = boxes[i].intersect(region);
            if part.is_empty() {
                continue;
            }
            buf.resize(part.cells() as usize, 0f32);
            self.cells.read(l, i, &part, &mut buf).map_err(Error::Read)?;
            f(&part, &buf);
        }
        Ok(())
    }

    /// Vertex values of level `l` over the vertices `vlo ..= vhi` (inside
    /// the level's coverage), and, where that range reaches a domain face,
    /// inward to the two vertices the face's extrapolation reads: each
    /// vertex a function of its position only, whatever box or brick asks.
    fn patch(&self, l: usize, vlo: [i64; 3], vhi: [i64; 3]) -> Result<Patch> {
        let h = self.geometry;
        let dhi = h.level_domain(l).hi();
        // A level one cell thick has no second vertex to extrapolate from.
        let extrapolates = |a: usize| dhi[a] >= 2;
        let mut elo = [0, 1, 2].map(|a| vlo[a].max(0));
        let mut ehi = [0, 1, 2].map(|a| vhi[a].min(dhi[a]));
        for a in (0..3).filter(|&a| extrapolates(a)) {
            if elo[a] == 0 {
                ehi[a] = ehi[a].max(2);
            }
            if ehi[a] == dhi[a] {
                elo[a] = elo[a].min(dhi[a] - 2);
            }
        }
        let vd = [0, 1, 2].map(|a| ehi[a] - elo[a] + 1);

        // The cells around those vertices, with their status.
        let grown = IndexBox::new(elo.map(|v| v - 1), vd.map(|d| d + 1));
        let n = grown.cells() as usize;
        let mut val = vec![f64::NAN; n];
        let mut status = vec![UNCOVERED; n];
        self.each_box_part(l, &grown, |part, raw| {
            let mut src = raw.iter();
            for_each_cell(part, |c| {
                let g = grown.offset(c);
                val[g] = (self.to_scaled)(*src.next().expect("sized to the part") as f64);
                status[g] = COVERED;
            });
        })?;
        for x in grown.lo[0]..grown.hi()[0] {
            for y in grown.lo[1]..grown.hi()[1] {
                for z in grown.lo[2]..grown.hi()[2] {
                    let c = [x, y, z];
                    if (0..3).any(|a| c[a] < 0 || c[a] >= dhi[a]) {
                        status[grown.offset(c)] = OUTSIDE;
                    }
                }
            }
        }

        let mut p = Patch { lo: elo, dims: vd, values: vec![0f32; (vd[0] * vd[1] * vd[2]) as usize] };
        let mut constrained = vec![false; p.values.len()];
        let mut hanging = Vec::new();
        for i in 0..vd[0] {
            for j in 0..vd[1] {
                for k in 0..vd[2] {
                    let v = [elo[0] + i, elo[1] + j, elo[2] + k];
                    let (mut sum, mut cnt, mut is_hanging) = (0.0f64, 0u32, false);
                    for o in 0..8 {
                        let g = grown.offset([v[0] - 1 + (o >> 2 & 1), v[1] - 1 + (o >> 1 & 1), v[2] - 1 + (o & 1)]);
                        match status[g] {
                            COVERED if !val[g].is_nan() => {
                                sum += val[g];
                                cnt += 1;
                            }
                            UNCOVERED => is_hanging = true,
                            _ => {}
                        }
                    }
                    let at = p.at(v);
                    if is_hanging && l > 0 {
                        constrained[at] = true;
                        hanging.push((at, v));
                    }
                    p.values[at] = if cnt > 0 { (sum / cnt as f64) as f32 } else { f32::NAN };
                }
            }
        }
        if !hanging.is_empty() {
            self.constrain(l, &hanging, &mut p.values)?;
        }

        // Linear extrapolation onto the domain faces, axis by axis.
        for a in (0..3).filter(|&a| extrapolates(a)) {
            for (plane, step) in [(0i64, 1i64), (dhi[a], -1)] {
                if plane < elo[a] || plane > ehi[a] {
                    continue;
                }
                let (u, w) = ((a + 1) % 3, (a + 2) % 3);
                for s in elo[u]..=ehi[u] {
                    for t in elo[w]..=ehi[w] {
                        let mut v = [0i64; 3];
                        v[a] = plane;
                        v[u] = s;
                        v[w] = t;
                        let at = p.at(v);
                        if constrained[at] {
                            continue;
                        }
                        let mut v1 = v;
                        v1[a] += step;
                        let inward = p.values[p.at(v1)];
                        p.values[at] = if dhi[a] == 2 {
                            // The only vertex inward is the middle one, and
                            // the second is the opposite face's: take the
                            // face vertex's own average (of the cells on
                            // the inside only, the value half a cell in).
                            2.0 * p.values[at] - inward
                        } else {
                            let mut v2 = v;
                            v2[a] += 2 * step;
                            2.0 * inward - p.values[p.at(v2)]
                        };
                    }
                }
            }
        }
        Ok(p)
    }

    /// Hanging vertices of level `l` take the coarser level's reconstruction
    /// at their position: the first coarse box holding the point (upper
    /// faces included), sampled trilinearly in the coarse cell holding it.
    fn constrain(&self, l: usize, hanging: &[(usize, [i64; 3])], values: &mut [f32]) -> Result<()> {
        let h = self.geometry;
        let r = h.levels[l].ratio;
        let coarse = &h.levels[l - 1].boxes;
        // Per coarse box: the points it answers and the vertices they need.
        struct Group {
            coarse_box: usize,
            /// (vertex offset, point relative to the coarse box)
            points: Vec<(usize, [f64; 3])>,
            lo: [i64; 3],
            hi: [i64; 3],
        }
        let mut groups: Vec<Group> = Vec::new();
        let mut last = None;
        for &(at, v) in hanging {
            let q = v.map(|c| c as f64 / r as f64);
            // The first coarse box whose closed region holds q: only boxes
            // meeting the cells around q can (ascending, as a scan).
            // Neighbouring vertices mostly fall in the previous one's coarse
            // box: strictly inside it, q is in no other box's closed region
            // (boxes of a level do not overlap), so the look-up would find
            // it too.
            let inside = |n: usize| {
                let (cb, hi) = (coarse[n], coarse[n].hi());
                (0..3).all(|a| q[a] > cb.lo[a] as f64 && q[a] < hi[a] as f64)
            };
            let found = match last {
                Some(n) if inside(n) => Some(n),
                _ => {
                    let around = IndexBox::new(q.map(|c| c.floor() as i64 - 1), [3; 3]);
                    self.level_index(l - 1).query(&around).into_iter().find(|&n| {
                        let (cb, hi) = (coarse[n], coarse[n].hi());
                        (0..3).all(|a| q[a] >= cb.lo[a] as f64 && q[a] <= hi[a] as f64)
                    })
                }
            };
            let Some(cb) = found else {
                values[at] = f32::NAN; // not nested: validation prevents this
                continue;
            };
            last = Some(cb);
            let bx = coarse[cb];
            let local = [0, 1, 2].map(|a| q[a] - bx.lo[a] as f64);
            let (i, _) = cell_of(local, bx.dims);
            let (lo, hi) = ([0, 1, 2].map(|a| bx.lo[a] + i[a]), [0, 1, 2].map(|a| bx.lo[a] + i[a] + 1));
            match groups.iter_mut().find(|g| g.coarse_box == cb) {
                Some(g) => {
                    g.points.push((at, local));
                    g.lo = [0, 1, 2].map(|a| g.lo[a].min(lo[a]));
                    g.hi = [0, 1, 2].map(|a| g.hi[a].max(hi[a]));
                }
                None => groups.push(Group { coarse_box: cb, points: vec![(at, local)], lo, hi }),
            }
        }
        for Group { coarse_box: cb, points, lo, hi } in groups {
            let bx = coarse[cb];
            let patch = self.patch(l - 1, lo, hi)?;
            let (sx, sy) = ((patch.dims[1] * patch.dims[2]) as usize, patch.dims[2] as usize);
            for (at, local) in points {
                let (i, f) = cell_of(local, bx.dims);
                let base = patch.at([0, 1, 2].map(|a| bx.lo[a] + i[a]));
                values[at] = trilinear(&patch.values, base, sx, sy, f);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amr::coalesce::chop;
    use crate::amr::{synthetic, HierarchyCells, Selection};
    use crate::render::kdtree::KdTree;

    fn whole_boxes(r: &Reconstructor, h: &Hierarchy) -> Vec<Vec<VertexBox>> {
        (0..h.levels.len()).map(|l| h.levels[l].boxes.iter().map(|&b| r.brick(l, b).unwrap()).collect()).collect()
    }

    /// The sharp blocks (each block's range grown by a block each way,
    /// from the blocks' own ranges) are those of a scan over each grown
    /// box's vertices, on a brick with partial blocks and NaN vertices.
    #[test]
    fn grown_block_ranges_are_those_of_the_grown_boxes() {
        let dims = [19i64, 8, 27];
        let count = ((dims[0] + 1) * (dims[1] + 1) * (dims[2] + 1)) as usize;
        let mut state = 7u64;
        // A ramp along x plus noise, so grown ranges differ block to block.
        let per_x = ((dims[1] + 1) * (dims[2] + 1)) as usize;
        let values: Vec<f32> = (0..count)
            .map(|k| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let u = (state >> 40) as f32 / (1u64 << 24) as f32;
                if u < 0.05 {
                    f32::NAN
                } else {
                    0.02 * (k / per_x) as f32 + 0.1 * u
                }
            })
            .collect();
        let mut vb = VertexBox::trilinear(IndexBox::new([3, -2, 5], dims), values, [0.0, 1.0]);
        for width in [0.35, 0.45] {
            vb.mark_sharp_blocks(|lo, hi| hi - lo > width);
            let got = vb.sharp_blocks.as_ref().map(|f| f.flags.clone());
            let n = dims.map(|d| ((d + BLOCK - 1) / BLOCK) as usize);
            let mut want = Vec::new();
            for bx in 0..n[0] as i64 {
                for by in 0..n[1] as i64 {
                    for bz in 0..n[2] as i64 {
                        let lo = [bx, by, bz].map(|v| (v * BLOCK - BLOCK).max(0));
                        let hi = [bx, by, bz].map(|v| (v + 2) * BLOCK);
                        let d = [0, 1, 2].map(|a| hi[a].min(dims[a]) - lo[a]);
                        let [a, b] = vb.range_of(&IndexBox::new([0, 1, 2].map(|k| vb.cells.lo[k] + lo[k]), d));
                        want.push(a <= b && b - a > width);
                    }
                }
            }
            let want = want.iter().any(|&f| f).then_some(want);
            assert!(want.as_ref().is_some_and(|w| w.iter().any(|&f| !f)), "a test with some blocks of each kind");
            assert_eq!(got, want, "width {width}");
        }
    }

    /// Also when every box is one cell thick (grids of 1³ and 2³): a
    /// domain face's vertices are extrapolated from the vertices inward of
    /// it wherever they lie, not only inside the box asking (a thin box at
    /// a face used to take the plain average there, half a cell's gradient
    /// off, and disagree with its thicker neighbours: a seam).
    #[test]
    fn linear_field_is_reproduced_exactly_everywhere() {
        let whole = synthetic::generate("linear:8", &Selection::all()).unwrap();
        for h in [chop(&whole, 1), chop(&whole, 2), whole] {
            let cells = HierarchyCells::new(&h, "density").unwrap();
            let r = Reconstructor::new(&h, &cells, &|v| v);
            for (l, level) in whole_boxes(&r, &h).iter().enumerate() {
                for vb in level {
                    for &p in &[[0.0; 3], [0.5, 0.25, 0.75], [1.0, 1.0, 1.0], [0.999, 0.001, 0.5]] {
                        let x = [0, 1, 2].map(|a| vb.left_edge[a] + p[a] * vb.cells.dims[a] as f64 / vb.inv_cell[a]);
                        let got = vb.sample(x) as f64;
                        let want = synthetic::linear_density(x);
                        assert!(
                            (got - want).abs() < 2e-5 * want,
                            "level {l} box {:?} at {x:?}: {got} vs {want}",
                            vb.cells
                        );
                    }
                }
            }
        }
    }

    /// Also on a level two cells thick along an axis (a slab one root cell
    /// thick, refined by 2, the whole domain, so no vertex hangs on the
    /// root level, which is constant across the slab): its faces' vertices
    /// have one vertex inward, the middle one, and used to read the
    /// opposite face's for the second.
    #[test]
    fn linear_field_is_reproduced_on_a_level_two_cells_thick() {
        let mut h = Hierarchy {
            domain_left: [0.0; 3],
            domain_right: [1.0; 3],
            domain_dims: [1, 6, 5],
            length_unit: "code_length".into(),
            levels: vec![
                crate::amr::Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], [1, 6, 5])] },
                crate::amr::Level { ratio: 2, boxes: vec![IndexBox::new([0; 3], [2, 12, 10])] },
            ],
            fields: vec![],
            source: String::new(),
        };
        h.fields = vec![synthetic::sample(&h, "density", "code_density", &synthetic::linear_density)];
        let cells = HierarchyCells::new(&h, "density").unwrap();
        let r = Reconstructor::new(&h, &cells, &|v| v);
        let vb = r.brick(1, h.levels[1].boxes[0]).unwrap();
        for &p in &[[0.0, 0.0, 0.0], [1.0, 0.5, 0.5], [0.0, 1.0, 1.0], [0.5, 0.25, 0.75], [1.0, 1.0, 0.0]] {
            let x = [0, 1, 2].map(|a| vb.left_edge[a] + p[a] * vb.cells.dims[a] as f64 / vb.inv_cell[a]);
            let (got, want) = (vb.sample(x) as f64, synthetic::linear_density(x));
            assert!((got - want).abs() < 2e-5 * want, "at {x:?}: {got} vs {want}");
        }
    }

    /// A brick built on its own, or with the other bricks of its box from
    /// one patch, holds exactly the vertex values of the hierarchy's boxes
    /// built whole, and so does every brick of the same data chopped into
    /// small grids (whose tree covers the grids that tile a box as that
    /// box): the local rules make the reconstruction a function of position
    /// only.
    #[test]
    fn bricks_equal_their_boxes_bit_for_bit_however_the_level_is_cut() {
        for spec in ["gauss4:24", "deep:6", "linear:8"] {
            let h = synthetic::generate(spec, &Selection::all()).unwrap();
            let cells = HierarchyCells::new(&h, "density").unwrap();
            let to_scaled = |v: f64| v.max(1e-30).log10();
            let whole = whole_boxes(&Reconstructor::new(&h, &cells, &to_scaled), &h);
            // The vertex at `v` of level `l` from any box of `h` holding it.
            let want = |l: usize, v: [i64; 3]| {
                let (b, wb) = whole[l]
                    .iter()
                    .enumerate()
                    .find(|(_, wb)| (0..3).all(|a| v[a] >= wb.cells.lo[a] && v[a] <= wb.cells.hi()[a]))
                    .expect("a box holds every brick vertex");
                let (sx, sy) = wb.stride();
                let g = [0, 1, 2].map(|a| (v[a] - wb.cells.lo[a]) as usize);
                (b, wb.values[g[0] * sx + g[1] * sy + g[2]])
            };
            let cut = chop(&h, 5);
            for data in [&h, &cut] {
                let cells = HierarchyCells::new(data, "density").unwrap();
                let r = Reconstructor::new(data, &cells, &to_scaled);
                let tree = KdTree::build(data);
                let bricks = tree.bricks();
                let boxes: usize = data.levels.iter().map(|l| l.boxes.len()).sum();
                println!("{spec}: {boxes} boxes, {} bricks", bricks.len());
                if std::ptr::eq(data, &cut) {
                    assert!(bricks.len() < boxes, "{spec}: the chopped grids are covered as the boxes they tile");
                }
                // Each brick alone, and all bricks of a covering box from one patch.
                let alone = bricks.iter().map(|br| r.brick(br.level, br.cells).unwrap());
                let mut grouped: Vec<Option<VertexBox>> = vec![None; bricks.len()];
                let mut coverings: Vec<(usize, IndexBox)> = bricks.iter().map(|b| (b.level, b.covering)).collect();
                coverings.sort_by_key(|&(l, c)| (l, c.lo, c.dims));
                coverings.dedup();
                for (l, covering) in coverings {
                    let ids: Vec<usize> =
                        (0..bricks.len()).filter(|&i| bricks[i].level == l && bricks[i].covering == covering).collect();
                    let parts: Vec<IndexBox> = ids.iter().map(|&i| bricks[i].cells).collect();
                    for (i, vb) in ids.into_iter().zip(r.bricks(l, &parts).unwrap()) {
                        grouped[i] = Some(vb);
                    }
                }
                let grouped = grouped.into_iter().map(|vb| vb.expect("every brick is in its box's group"));
                for (vb, br) in alone.chain(grouped).zip(bricks.iter().cycle()) {
                    let (bsx, bsy) = vb.stride();
                    for i in 0..=br.cells.dims[0] {
                        for j in 0..=br.cells.dims[1] {
                            for k in 0..=br.cells.dims[2] {
                                let v = [0, 1, 2].map(|a| br.cells.lo[a] + [i, j, k][a]);
                                let (b, want) = want(br.level, v);
                                let got = vb.values[i as usize * bsx + j as usize * bsy + k as usize];
                                assert_eq!(
                                    got.to_bits(),
                                    want.to_bits(),
                                    "{spec}: brick {:?} vertex {v:?} (box {b} of level {})",
                                    br.cells,
                                    br.level
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}
