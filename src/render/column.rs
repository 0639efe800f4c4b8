//! Whole bricks in closed form for axis-aligned emission-only projections.
//!
//! Along a ray parallel to axis `a`, the trilinear field is linear in `t`
//! between the vertex planes, so its integral through a whole brick is the
//! trapezoid sum of the vertex column under the ray. The trilinear
//! interpolant is bilinear across the other two axes with the vertex values
//! as coefficients, and summing is linear, so the integral at any point of
//! the brick's face is the bilinear interpolation of the trapezoid sums of
//! the vertex columns: one table of `(n_u + 1)(n_v + 1)` sums per brick and
//! axis, built on first use. When the emission is linear in the scaled
//! value over the values the ray meets (emission-only mode, the four
//! columns' vertices all inside one linear piece of the transfer function,
//! the piece that holds the brick's values within the range), the brick's
//! light is `a·L + b·∫s dt`:
//! exact for the renderer's model with four table reads, however many
//! cells deep the brick is. This is the integral a projection needs, and it
//! is what the segment march converges to (it is exact there too, up to
//! rounding, when its samples fall on the vertex planes).
//!
//! With `reconstruction = "cells"` the table holds per cell column the sum
//! of its cell values times their lengths, and a ray takes its cell's
//! column as it is (the field is constant across a cell).
//!
//! The table holds each column's integral over the brick's own extent,
//! which may end inside its box's first or last cell (the field is linear
//! inside a cell along the ray, so those pieces come in closed form too).
//! Bricks the ray enters or leaves inside (a planar camera's slab
//! ends there) and bricks whose values within the range straddle a knot
//! are marched as usual, and so is a ray near a column with a vertex
//! outside the piece (NaN, or below the range where the emission bends to
//! zero: the extrapolated vertices on a domain face can dip there).

use std::sync::OnceLock;

use super::reconstruct::{Reconstruction, VertexBox};
use crate::camera::Ray;
use crate::transfer::{EmissionPiece, TransferFunction};

/// Per axis, the integrals (in dataset lengths) of a brick's vertex
/// columns along it over the brick, built on first use for one piece of
/// the emission.
#[derive(Debug, Clone, Default)]
pub struct Columns([OnceLock<ColumnTable>; 3]);

#[derive(Debug, Clone)]
struct ColumnTable {
    /// The knots of the emission piece the table was built for.
    knots: [u32; 2],
    /// NaN for a column with a vertex outside the piece (or NaN).
    integrals: Box<[f64]>,
}

/// The axis a ray runs along, if its direction has exactly one nonzero
/// component.
pub fn axis_of(ray: &Ray) -> Option<usize> {
    match ray.dir.map(|d| d != 0.0) {
        [true, false, false] => Some(0),
        [false, true, false] => Some(1),
        [false, false, true] => Some(2),
        _ => None,
    }
}

/// The two axes across axis `a`, in increasing order.
fn across(a: usize) -> (usize, usize) {
    match a {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

impl VertexBox {
    /// Per vertex column along axis `a`, the integral (in dataset lengths)
    /// of the field over the brick's extent `[lo, hi]` along it, indexed
    /// `iu · (n_v + 1) + iv`, NaN where a vertex of the column lies outside
    /// `piece`; `None` if the table was built for another piece.
    fn column_integrals(&self, a: usize, lo: f64, hi: f64, piece: &EmissionPiece) -> Option<&[f64]> {
        let t = self.columns.0[a].get_or_init(|| column_integrals(self, a, lo, hi, piece));
        (t.knots == piece.knots).then_some(&t.integrals[..])
    }
}

/// The integrals of the vertex columns along axis `a` over the brick's
/// extent `[lo, hi]` (dataset positions): the trapezoid sums of the whole
/// columns, less the parts of the first and last cells outside the
/// extent. A kD brick may end inside its box's first or last cell (a finer
/// patch's face off this level's lattice); the field is linear along the
/// axis inside a cell, `∫₀ʰ v₀ + z(v₁ − v₀) dz = h·v₀ + h²/2·(v₁ − v₀)`.
/// A column with a vertex outside `piece` gets NaN: rays near it march.
fn column_integrals(vb: &VertexBox, a: usize, lo: f64, hi: f64, piece: &EmissionPiece) -> ColumnTable {
    // Values per axis: vertices (one more than cells), or cells under
    // `reconstruction = "cells"`, where a column's integral is the sum of
    // its values times their lengths inside the extent.
    let cells = vb.reconstruction == Reconstruction::Cells;
    let vd = vb.cells.dims.map(|d| d as usize + usize::from(!cells));
    let stride = [vd[1] * vd[2], vd[2], 1];
    let n = vb.cells.dims[a] as usize;
    let head = ((lo - vb.left_edge[a]) * vb.inv_cell[a]).clamp(0.0, 1.0);
    let tail = (n as f64 - (hi - vb.left_edge[a]) * vb.inv_cell[a]).clamp(0.0, 1.0);
    let cut = |h: f64, end: f64, next: f64| h * end + 0.5 * h * h * (next - end);
    let (u, v) = across(a);
    let mut out = Vec::with_capacity(vd[u] * vd[v]);
    for iu in 0..vd[u] {
        for iv in 0..vd[v] {
            let base = iu * stride[u] + iv * stride[v];
            let at = |k: usize| vb.values[base + k * stride[a]];
            if !(0..vd[a]).all(|k| piece.holds(at(k))) {
                out.push(f64::NAN);
                continue;
            }
            let at = |k: usize| at(k) as f64;
            let integral = if cells {
                (0..n).map(at).sum::<f64>() - head * at(0) - tail * at(n - 1)
            } else {
                let whole = 0.5 * (at(0) + at(n)) + (1..n).map(at).sum::<f64>();
                whole - cut(head, at(0), at(1)) - cut(tail, at(n), at(n - 1))
            };
            // In dataset lengths: a ray along the axis divides by |dir|.
            out.push(integral / vb.inv_cell[a]);
        }
    }
    ColumnTable { knots: piece.knots, integrals: out.into_boxed_slice() }
}

/// The light `[r, g, b]` a ray along axis `a` gathers crossing the brick
/// whose data is `vb` and whose extent along the axis is `[lo, hi]` over
/// `[ta, tb]`, in closed form, or `None` where the brick must be marched
/// instead (see the module notes). Emission-only: the transmittance stays
/// 1, so the light simply adds.
#[allow(clippy::too_many_arguments)]
pub fn brick_light(
    vb: &VertexBox,
    extent: [f64; 2],
    tf: &TransferFunction,
    ray: &Ray,
    a: usize,
    ta: f64,
    tb: f64,
) -> Option<[f64; 3]> {
    BrickColumn::new(vb, extent, tf, ray, a, ta, tb)?.light(ray)
}

/// What [`brick_light`] computes from the ray's direction and its
/// position along the axis only: the same for every ray of an
/// axis-aligned planar view (they share both), so a tile of rays computes
/// it once per brick and [`BrickColumn::light`] per ray.
#[derive(Debug, Clone, Copy)]
pub struct BrickColumn<'a> {
    vb: &'a VertexBox,
    columns: &'a [f64],
    /// The axes across the ray.
    across: (usize, usize),
    /// The ray's length inside the brick, in ray parameter.
    length: f64,
    /// Ray parameter per dataset length along the axis.
    per_length: f64,
    /// The emission piece's `ε = a + b s`, per channel.
    emission: ([f64; 3], [f64; 3]),
}

impl<'a> BrickColumn<'a> {
    /// The brick's part of [`brick_light`] for rays along axis `a` with
    /// `ray`'s direction and position along it, or `None` where the brick
    /// must be marched.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        vb: &'a VertexBox,
        [lo, hi]: [f64; 2],
        tf: &TransferFunction,
        ray: &Ray,
        a: usize,
        ta: f64,
        tb: f64,
    ) -> Option<BrickColumn<'a>> {
        // The brick's faces across the ray, in ray parameter: the
        // traversal's interval matches them up to rounding unless the ray
        // starts or ends inside the brick.
        let per_length = 1.0 / ray.dir[a];
        let (fa, fb) = ((lo - ray.origin[a]) * per_length, (hi - ray.origin[a]) * per_length);
        let (enter, exit) = (fa.min(fb), fa.max(fb));
        let slack = 1e-9 * (exit - enter);
        if ta > enter + slack || tb < exit - slack {
            return None;
        }
        let piece = tf.linear_piece_on(vb.range[0], vb.range[1])?;
        let columns = vb.column_integrals(a, lo, hi, &piece)?;
        // What `light`'s unchecked reads rely on, checked once per brick.
        let (u, v) = across(a);
        let vertices = vb.reconstruction != Reconstruction::Cells;
        let side = |ax: usize| vb.cells.dims[ax] as usize + usize::from(vertices);
        if vb.cells.dims.iter().any(|&d| d < 1) || columns.len() != side(u) * side(v) {
            return None;
        }
        Some(BrickColumn {
            vb,
            columns,
            across: across(a),
            length: exit - enter,
            per_length: per_length.abs(),
            emission: (piece.emission.a, piece.emission.b),
        })
    }

    /// The light of `ray` (one of the rays this was made for) through the
    /// brick, or `None` near a column that leaves the piece.
    #[inline]
    pub fn light(&self, ray: &Ray) -> Option<[f64; 3]> {
        let vb = self.vb;
        let (u, v) = self.across;
        let columns = self.columns;
        let local = |ax: usize| (ray.origin[ax] - vb.left_edge[ax]) * vb.inv_cell[ax];
        let (cu, fu) = cell(local(u), vb.cells.dims[u]);
        let (cv, fv) = cell(local(v), vb.cells.dims[v]);
        let cells = if vb.reconstruction == Reconstruction::Cells {
            // The column of the cell the ray runs through.
            columns[cu * vb.cells.dims[v] as usize + cv]
        } else {
            let nv = vb.cells.dims[v] as usize + 1;
            // SAFETY: `cell` keeps cu < dims[u] and cv < dims[v], so the
            // four columns around (cu, cv) are in the table of
            // (dims[u] + 1)·(dims[v] + 1) vertex columns, its length as
            // `BrickColumn::new` checked.
            // Unchecked: half the cost of a projection's inner loop is here.
            let c = |i: usize, j: usize| unsafe { *columns.get_unchecked(i * nv + j) };
            (c(cu, cv) * (1.0 - fv) + c(cu, cv + 1) * fv) * (1.0 - fu)
                + (c(cu + 1, cv) * (1.0 - fv) + c(cu + 1, cv + 1) * fv) * fu
        };
        if cells.is_nan() {
            return None; // a column of the four leaves the piece
        }
        let (integral, (ea, eb)) = (cells * self.per_length, self.emission);
        Some(std::array::from_fn(|k| ea[k] * self.length + eb[k] * integral))
    }
}

/// The cell of a local coordinate (clamped onto `0 ..= dims`) and the
/// fraction inside it.
fn cell(x: f64, dims: i64) -> (usize, f64) {
    // `max` maps NaN to 0; the cast truncates a non-negative x (floor).
    let x = x.max(0.0).min(dims as f64);
    // SAFETY: x is finite and in [0, dims] here; the cast without its
    // saturation checks truncates it as `as` would.
    let i = unsafe { x.to_int_unchecked::<i64>() }.min(dims - 1);
    (i as usize, x - i as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_rays_along_one_axis_have_one() {
        let ray = |dir| Ray { origin: [0.0; 3], dir, t0: 0.0, t1: 1.0 };
        assert_eq!(axis_of(&ray([0.0, 0.0, -1.0])), Some(2));
        assert_eq!(axis_of(&ray([0.0, 2.0, 0.0])), Some(1));
        assert_eq!(axis_of(&ray([1e-300, 0.0, 1.0])), None);
        assert_eq!(axis_of(&ray([0.0, 0.0, 0.0])), None);
    }
}
