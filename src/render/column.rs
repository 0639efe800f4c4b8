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

/// Four rays' [`BrickColumn::light`] at once, in f64 AVX2 lanes.
#[cfg(target_arch = "x86_64")]
pub(crate) mod lanes {
    use std::arch::x86_64::*;

    use super::{BrickColumn, Reconstruction};

    /// Four rays' light, per channel, and the bits of the rays that lie
    /// near a column leaving the piece (which [`BrickColumn::light`] turns
    /// away: they are integrated the usual way).
    pub(crate) struct Light4 {
        pub rgb: [__m256d; 3],
        pub refused: u32,
    }

    impl BrickColumn<'_> {
        /// [`light`](BrickColumn::light) of four rays of those this was
        /// made for, given their origins: the same operations in the same
        /// order in each lane (no fused multiply-adds), so the same bits.
        ///
        /// # Safety
        /// The CPU must have AVX2.
        #[inline]
        #[target_feature(enable = "avx2")]
        pub(crate) unsafe fn light4(&self, origins: &[[f64; 3]; 4]) -> Light4 {
            let vb = self.vb;
            let (u, v) = self.across;
            let zero = _mm256_setzero_pd();
            let one = _mm256_set1_pd(1.0);
            // As `cell`: the local coordinate clamped onto 0 ..= dims (max
            // first maps NaN to 0), truncated, capped at dims − 1.
            let cell = |ax: usize| {
                let o = _mm256_setr_pd(origins[0][ax], origins[1][ax], origins[2][ax], origins[3][ax]);
                let local =
                    _mm256_mul_pd(_mm256_sub_pd(o, _mm256_set1_pd(vb.left_edge[ax])), _mm256_set1_pd(vb.inv_cell[ax]));
                let dims = vb.cells.dims[ax];
                let x = _mm256_min_pd(_mm256_max_pd(local, zero), _mm256_set1_pd(dims as f64));
                let i = _mm_min_epi32(_mm256_cvttpd_epi32(x), _mm_set1_epi32(dims as i32 - 1));
                (i, _mm256_sub_pd(x, _mm256_cvtepi32_pd(i)))
            };
            let ((cu, fu), (cv, fv)) = (cell(u), cell(v));
            let vertices = vb.reconstruction != Reconstruction::Cells;
            let nv = vb.cells.dims[v] as i32 + i32::from(vertices);
            let at = _mm_add_epi32(_mm_mullo_epi32(cu, _mm_set1_epi32(nv)), cv);
            let mut index = [0i32; 4];
            // SAFETY: a 4-int array.
            unsafe { _mm_storeu_si128(index.as_mut_ptr() as *mut __m128i, at) };
            let columns = self.columns.as_ptr();
            if !vertices {
                // The column of the cell each ray runs through.
                // SAFETY: cu < dims[u] and cv < dims[v]: in the table of
                // dims[u]·dims[v] cell columns `new` checked.
                let c = |k: usize| unsafe { *columns.add(index[k] as usize) };
                return self.light_of(_mm256_setr_pd(c(0), c(1), c(2), c(3)));
            }
            // SAFETY: as in `light`: cu < dims[u] and cv < dims[v] per lane,
            // so columns (cu, cv), (cu, cv + 1), (cu + 1, cv) and (cu + 1,
            // cv + 1) are in the table whose length `new` checked; each
            // pair is two adjacent f64.
            let pair = |k: usize, row: i32| unsafe { _mm_loadu_pd(columns.add((index[k] + row) as usize)) };
            // Lanes' pairs (c(cu, cv), c(cu, cv + 1)) to one vector per corner.
            let corners = |row: i32| {
                let (a, b) =
                    (_mm256_set_m128d(pair(2, row), pair(0, row)), _mm256_set_m128d(pair(3, row), pair(1, row)));
                (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b))
            };
            let ((c00, c01), (c10, c11)) = (corners(0), corners(nv));
            let (gv, gu) = (_mm256_sub_pd(one, fv), _mm256_sub_pd(one, fu));
            let mix = |a: __m256d, b: __m256d| _mm256_add_pd(_mm256_mul_pd(a, gv), _mm256_mul_pd(b, fv));
            self.light_of(_mm256_add_pd(_mm256_mul_pd(mix(c00, c01), gu), _mm256_mul_pd(mix(c10, c11), fu)))
        }

        /// The light of four rays from their columns' integrals (in cell
        /// lengths), as [`light`](BrickColumn::light) takes it.
        #[inline]
        #[target_feature(enable = "avx2")]
        fn light_of(&self, cells: __m256d) -> Light4 {
            let refused = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_UNORD_Q>(cells, cells)) as u32;
            let integral = _mm256_mul_pd(cells, _mm256_set1_pd(self.per_length));
            let (ea, eb) = self.emission;
            let rgb = std::array::from_fn(|k| {
                _mm256_add_pd(_mm256_set1_pd(ea[k] * self.length), _mm256_mul_pd(_mm256_set1_pd(eb[k]), integral))
            });
            Light4 { rgb, refused }
        }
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

    /// Four rays in the lanes (`light4`) get the bits each gets alone
    /// (`light`), and the lanes refuse exactly the rays `light` turns
    /// away: random bricks of both reconstructions with NaN vertices or
    /// cells, along every axis both ways, rays across the whole face and
    /// beyond it (clamped onto the edge columns).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn four_rays_in_the_lanes_get_the_light_of_each_alone() {
        use crate::amr::IndexBox;
        use crate::transfer::spec::{Mode, TransferSpec};
        if !crate::render::packet::available() {
            return;
        }
        let state = std::cell::Cell::new(0x00c0_ffeeu64);
        let uniform = || {
            state.set(state.get().wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407));
            (state.get() >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut spec = TransferSpec::two_points(([0.0, 0.0, 0.0], 0.0), ([3.0, 2.0, 0.5], 0.0));
        spec.mode = Mode::EmissionOnly;
        let tf = TransferFunction::from_spec(&spec).unwrap();
        let (mut checked, mut refused) = (0, 0);
        for trial in 0..40 {
            let dims = [0; 3].map(|_| 1 + (uniform() * 9.0) as i64);
            let cells = trial % 2 == 1;
            let count = dims.iter().map(|&d| (d + i64::from(!cells)) as usize).product();
            let values: Vec<f32> =
                (0..count).map(|_| if uniform() < 0.02 { f32::NAN } else { (0.05 + 0.9 * uniform()) as f32 }).collect();
            let mut vb = VertexBox::trilinear(IndexBox::new([0, 0, 0], dims), values, [0.05, 0.95]);
            if cells {
                vb.reconstruction = Reconstruction::Cells;
            }
            vb.left_edge = [0.1, -0.2, 0.3];
            vb.inv_cell = [3.0, 4.0, 2.5];
            let extent = |a: usize| [vb.left_edge[a], vb.left_edge[a] + dims[a] as f64 / vb.inv_cell[a]];
            for a in 0..3 {
                for sign in [1.0, -1.0] {
                    let [lo, hi] = extent(a);
                    let mut dir = [0.0; 3];
                    dir[a] = sign * (0.5 + uniform());
                    // Start outside the brick, before it along the ray.
                    let start = if sign > 0.0 { lo - 0.3 } else { hi + 0.3 };
                    let (fa, fb) = ((lo - start) / dir[a], (hi - start) / dir[a]);
                    let (ta, tb) = (fa.min(fb), fa.max(fb));
                    let origin = |_: usize| {
                        let mut o = [0; 3].map(|_| 0.0);
                        for ax in (0..3).filter(|&ax| ax != a) {
                            let [l, h] = extent(ax);
                            o[ax] = l - 0.1 + (h - l + 0.2) * uniform();
                        }
                        o[a] = start;
                        o
                    };
                    let ray = |o: [f64; 3]| Ray { origin: o, dir, t0: -10.0, t1: 10.0 };
                    let first = ray(origin(0));
                    let Some(column) = BrickColumn::new(&vb, [lo, hi], &tf, &first, a, ta, tb) else {
                        panic!("trial {trial}: axis {a}: no closed form")
                    };
                    for _ in 0..25 {
                        let origins: [[f64; 3]; 4] = std::array::from_fn(origin);
                        // SAFETY: the CPU has AVX2 (checked above).
                        let got = unsafe { column.light4(&origins) };
                        for (k, &o) in origins.iter().enumerate() {
                            let lanes: [f64; 3] = std::array::from_fn(|c| {
                                let mut out = [0f64; 4];
                                // SAFETY: as above; a 4-double array.
                                unsafe { std::arch::x86_64::_mm256_storeu_pd(out.as_mut_ptr(), got.rgb[c]) };
                                out[k]
                            });
                            match column.light(&ray(o)) {
                                Some(alone) => {
                                    assert_eq!(got.refused >> k & 1, 0, "trial {trial}, axis {a}, lane {k} refused");
                                    let bits = |v: [f64; 3]| v.map(f64::to_bits);
                                    assert_eq!(bits(lanes), bits(alone), "trial {trial}, axis {a}, lane {k}, {o:?}");
                                    checked += 1;
                                }
                                None => {
                                    assert_eq!(
                                        got.refused >> k & 1,
                                        1,
                                        "trial {trial}, axis {a}, lane {k} not refused"
                                    );
                                    refused += 1;
                                }
                            }
                        }
                    }
                }
            }
        }
        assert!(checked > 10_000 && refused > 200, "{checked} rays checked, {refused} refused");
    }

    #[test]
    fn only_rays_along_one_axis_have_one() {
        let ray = |dir| Ray { origin: [0.0; 3], dir, t0: 0.0, t1: 1.0 };
        assert_eq!(axis_of(&ray([0.0, 0.0, -1.0])), Some(2));
        assert_eq!(axis_of(&ray([0.0, 2.0, 0.0])), Some(1));
        assert_eq!(axis_of(&ray([1e-300, 0.0, 1.0])), None);
        assert_eq!(axis_of(&ray([0.0, 0.0, 0.0])), None);
    }
}
