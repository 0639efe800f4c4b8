//! Eight segments at once: the segment integrator's common cases in f32
//! AVX2 lanes.
//!
//! Along a ray through a brick most segments have both ends inside the
//! range and thin pieces (optical depth τ ≤ 1/32), whose light is the
//! third-order series `L (w_a ε_a + w_b ε_b)` of `segment.rs` (to first
//! or second order only when every lane's piece is thin enough that the
//! orders left out stay below 4e-7 of its light, see `thin_piece`). Here eight
//! segments are computed side by side: each is walked knot to knot through
//! the table in its own direction, as the scalar walk does, up to
//! [`MAX_PIECES`] pieces (lanes that reach their back early go on with
//! empty pieces, which add exactly nothing), giving its light, optical
//! depth and attenuation `e^(−τ)`. A lane is marked for the scalar
//! integrator when its segment is anything else (more knots, a thicker
//! piece, an end outside the range) and left empty when the segment is
//! transparent (a NaN end, both ends on the same side outside the range).
//! The table coordinates are computed in f64, as the scalar integrator
//! does, so both classify every segment the same way; the rest is f32,
//! whose rounding (about 1e-7 relative per segment) is far below the
//! image's own.

use std::arch::x86_64::*;

use super::segment::REFINE_TOLERANCE;
use super::TransferFunction;

/// What eight consecutive segments contribute, lane by lane, in registers.
/// Lanes in `scalar` or transparent hold `0, 0, 1`.
#[derive(Clone, Copy)]
pub struct Segments8 {
    pub rgb: [__m256; 3],
    pub tau: __m256,
    pub att: __m256,
    /// Bit `k`: lane `k` needs the scalar integrator.
    pub scalar: u32,
}

/// [`Segments8`] stored, for compositing lane by lane.
pub struct SegmentLanes {
    pub rgb: [[f32; 8]; 3],
    pub tau: [f32; 8],
    pub att: [f32; 8],
}

impl Segments8 {
    /// The lanes as arrays.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn stored(&self) -> SegmentLanes {
        let mut out = SegmentLanes { rgb: [[0.0; 8]; 3], tau: [0.0; 8], att: [1.0; 8] };
        // SAFETY: 8-float arrays.
        unsafe {
            for (o, v) in out.rgb.iter_mut().zip(&self.rgb) {
                _mm256_storeu_ps(o.as_mut_ptr(), *v);
            }
            _mm256_storeu_ps(out.tau.as_mut_ptr(), self.tau);
            _mm256_storeu_ps(out.att.as_mut_ptr(), self.att);
        }
        out
    }
}

/// The transfer function at eight scaled values (one per lane).
#[derive(Clone, Copy)]
pub(crate) struct Lanes {
    s: __m256,
    /// Table cell (left node, clamped onto the table) and fraction in it.
    j: __m256i,
    f: __m256,
    /// Bits: inside `[0, last]`; NaN; below 0; above `last`.
    inside: u32,
    nan: u32,
    below: u32,
    above: u32,
    /// `(ε_r, ε_g, ε_b, κ)` (meaningful where inside).
    v: [__m256; 4],
}

impl Lanes {
    /// The scaled values.
    #[inline(always)]
    pub(crate) fn scaled(&self) -> __m256 {
        self.s
    }

    /// The scaled values.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn values(&self) -> [f32; 8] {
        let mut out = [0f32; 8];
        // SAFETY: an 8-float array.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), self.s) };
        out
    }

    /// The lanes of `[prev[7], self[0], …, self[6]]`: the fronts of the
    /// segments whose backs are `self`, `prev` holding the sample before.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn fronts(&self, prev: &Lanes) -> Lanes {
        let rot = _mm256_setr_epi32(7, 0, 1, 2, 3, 4, 5, 6);
        let ps = |a: __m256, b: __m256| {
            _mm256_blend_ps::<1>(_mm256_permutevar8x32_ps(a, rot), _mm256_permutevar8x32_ps(b, rot))
        };
        let epi = |a: __m256i, b: __m256i| {
            _mm256_blend_epi32::<1>(_mm256_permutevar8x32_epi32(a, rot), _mm256_permutevar8x32_epi32(b, rot))
        };
        let bits = |a: u32, b: u32| ((a << 1) | (b >> 7)) & 0xff;
        Lanes {
            s: ps(self.s, prev.s),
            j: epi(self.j, prev.j),
            f: ps(self.f, prev.f),
            inside: bits(self.inside, prev.inside),
            nan: bits(self.nan, prev.nan),
            below: bits(self.below, prev.below),
            above: bits(self.above, prev.above),
            v: std::array::from_fn(|c| ps(self.v[c], prev.v[c])),
        }
    }
}

/// Transposes an 8 × 8 matrix of floats given as rows.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
    let t: [__m256; 8] = std::array::from_fn(|i| {
        let (a, b) = (r[i & !1], r[i | 1]);
        if i % 2 == 0 {
            _mm256_unpacklo_ps(a, b)
        } else {
            _mm256_unpackhi_ps(a, b)
        }
    });
    // t[0] = unpacklo(r0, r1), t[1] = unpackhi(r0, r1), t[2] = unpacklo(r2, r3), …
    let u = [
        _mm256_shuffle_ps::<0x44>(t[0], t[2]),
        _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
        _mm256_shuffle_ps::<0x44>(t[1], t[3]),
        _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
        _mm256_shuffle_ps::<0x44>(t[4], t[6]),
        _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
        _mm256_shuffle_ps::<0x44>(t[5], t[7]),
        _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
    ];
    [
        _mm256_permute2f128_ps::<0x20>(u[0], u[4]),
        _mm256_permute2f128_ps::<0x20>(u[1], u[5]),
        _mm256_permute2f128_ps::<0x20>(u[2], u[6]),
        _mm256_permute2f128_ps::<0x20>(u[3], u[7]),
        _mm256_permute2f128_ps::<0x31>(u[0], u[4]),
        _mm256_permute2f128_ps::<0x31>(u[1], u[5]),
        _mm256_permute2f128_ps::<0x31>(u[2], u[6]),
        _mm256_permute2f128_ps::<0x31>(u[3], u[7]),
    ]
}

impl TransferFunction {
    /// The transfer function at the eight scaled values of `s`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn lanes(&self, s: __m256) -> Lanes {
        let last = self.last as f64;
        let (mut j4, mut f4) = ([_mm_setzero_si128(); 2], [_mm_setzero_ps(); 2]);
        let (mut inside, mut nan, mut below, mut above) = (0u32, 0u32, 0u32, 0u32);
        let last_v = _mm256_set1_pd(last);
        for (h, &x) in self.table_x8(s).iter().enumerate() {
            let zero = _mm256_setzero_pd();
            let bits = |m: __m256d| (_mm256_movemask_pd(m) as u32) << (4 * h);
            inside |= bits(_mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(x, zero), _mm256_cmp_pd::<_CMP_LE_OQ>(x, last_v)));
            nan |= bits(_mm256_cmp_pd::<_CMP_UNORD_Q>(x, x));
            below |= bits(_mm256_cmp_pd::<_CMP_LT_OQ>(x, zero));
            above |= bits(_mm256_cmp_pd::<_CMP_GT_OQ>(x, last_v));
            // As `cell_of` (max first maps NaN to 0).
            let xc = _mm256_min_pd(_mm256_max_pd(x, zero), last_v);
            let j = _mm_min_epi32(_mm256_cvttpd_epi32(xc), _mm_set1_epi32(self.last as i32 - 1));
            j4[h] = j;
            f4[h] = _mm256_cvtpd_ps(_mm256_sub_pd(xc, _mm256_cvtepi32_pd(j)));
        }
        let j = _mm256_set_m128i(j4[1], j4[0]);
        let f = _mm256_set_m128(f4[1], f4[0]);
        let cols = self.node_pairs(j);
        let v = std::array::from_fn(|c| _mm256_fmadd_ps(f, _mm256_sub_ps(cols[c + 4], cols[c]), cols[c]));
        Lanes { s, j, f, inside, nan, below, above, v }
    }

    /// The table coordinates of the eight scaled values of `s`, as
    /// `table_x` computes them ((s − lo) · inv_step in f64), in halves of
    /// four.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn table_x8(&self, s: __m256) -> [__m256d; 2] {
        let (lo, inv) = (_mm256_set1_pd(self.lo), _mm256_set1_pd(self.inv_step64));
        let halves = [_mm256_cvtps_pd(_mm256_castps256_ps128(s)), _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(s))];
        halves.map(|h| _mm256_mul_pd(_mm256_sub_pd(h, lo), inv))
    }

    /// Whether the table coordinates of all eight scaled values of `s` lie
    /// in `window` ([`zero_window`](Self::zero_window)); false for NaN.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn all_within(&self, s: __m256, window: [f64; 2]) -> bool {
        let (a, b) = (_mm256_set1_pd(window[0]), _mm256_set1_pd(window[1]));
        self.table_x8(s).iter().all(|&x| {
            let inside = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(x, a), _mm256_cmp_pd::<_CMP_LE_OQ>(x, b));
            _mm256_movemask_pd(inside) == 0xf
        })
    }

    /// Per lane, how many pieces refinement cuts the segment from `front`
    /// to `back` into (`subdivisions`, 1 for the lanes it leaves whole),
    /// with the values `thirds` at a third and two thirds of it. First a
    /// quick test in the lanes: `4 d ≥ w.max(Δ) · REFINE_TOLERANCE` in table
    /// units, `d` the largest deviation from the chord there, `Δ` the span,
    /// `w` a lower bound of the feature width near the segment's values
    /// (`width_bound`), `d` made 5 % generous for the f32 rounding (NaN
    /// lanes pass); lanes that fail it need no refinement. Those that pass are then decided one by one as
    /// `subdivisions` decides them, from the same f64 table coordinates.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn curved8(&self, front: __m256, thirds: [__m256; 2], back: __m256) -> [f64; 8] {
        // Table coordinates relative to the front, from differences of the
        // values: their rounding goes with the segment's span, not with
        // the distance from the range's low end.
        let rel = |s: __m256| _mm256_mul_ps(_mm256_sub_ps(s, front), _mm256_set1_ps(self.inv_step));
        let abs = |v: __m256| _mm256_andnot_ps(_mm256_set1_ps(-0.0), v);
        let (span, inner) = (rel(back), thirds.map(rel));
        let dev = _mm256_max_ps(
            abs(_mm256_fnmadd_ps(span, _mm256_set1_ps(1.0 / 3.0), inner[0])),
            abs(_mm256_fnmadd_ps(span, _mm256_set1_ps(2.0 / 3.0), inner[1])),
        );
        let dev = _mm256_mul_ps(_mm256_set1_ps(1.05), dev);
        let limit = _mm256_max_ps(
            _mm256_mul_ps(self.width_bound(front, span, inner, dev), _mm256_set1_ps(REFINE_TOLERANCE as f32)),
            _mm256_mul_ps(abs(span), _mm256_set1_ps(REFINE_TOLERANCE as f32)),
        );
        let quiet = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_mul_ps(_mm256_set1_ps(4.0), dev), limit);
        let mut pieces = [1.0; 8];
        let curved = !(_mm256_movemask_ps(quiet) as u32) & 0xff;
        if curved == 0 {
            return pieces;
        }
        // The lanes left are decided as `subdivisions` decides them, from
        // the same f64 table coordinates.
        let store = |v: __m256| {
            let mut out = [0f32; 8];
            // SAFETY: an 8-float array.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v) };
            out
        };
        let (sf, sb, t) = (store(front), store(back), thirds.map(store));
        let mut rest = curved;
        let x = |s: f32| self.table_x(s);
        while rest != 0 {
            let k = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            pieces[k] = self.subdivisions_at(x(sf[k]), [x(t[0][k]), x(t[1][k])], x(sb[k]));
        }
        pieces
    }

    /// Per lane, a lower bound of the feature width `subdivisions` finds
    /// for a segment from `front` whose other values lie `span` and `rel`
    /// table units from it and whose deviation from its chord is at most
    /// `dev`: `Sharpness::width_on_blocks` of the table blocks that cover
    /// those values widened by `dev` and a cell for the f32 rounding.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn width_bound(&self, front: __m256, span: __m256, rel: [__m256; 2], dev: __m256) -> __m256 {
        let sharp = &self.sharpness;
        let x = _mm256_mul_ps(_mm256_sub_ps(front, _mm256_set1_ps(self.lo as f32)), _mm256_set1_ps(self.inv_step));
        let (lo, hi) = (
            _mm256_min_ps(_mm256_min_ps(_mm256_setzero_ps(), span), _mm256_min_ps(rel[0], rel[1])),
            _mm256_max_ps(_mm256_max_ps(_mm256_setzero_ps(), span), _mm256_max_ps(rel[0], rel[1])),
        );
        let margin = _mm256_add_ps(dev, _mm256_set1_ps(1.0));
        let last = ((sharp.block_count() << super::sharpness::BLOCK_SHIFT) - 1) as f32;
        // As `Sharpness::cells` (max first maps NaN to 0: NaN lanes pass
        // the test anyway), then the block of each end.
        let block = |v: __m256| {
            let c = _mm256_min_ps(_mm256_max_ps(v, _mm256_setzero_ps()), _mm256_set1_ps(last));
            _mm256_srl_epi32(_mm256_cvttps_epi32(c), _mm_cvtsi32_si128(super::sharpness::BLOCK_SHIFT as i32))
        };
        let (a, b) =
            (block(_mm256_sub_ps(_mm256_add_ps(x, lo), margin)), block(_mm256_add_ps(_mm256_add_ps(x, hi), margin)));
        let mut ia = [0i32; 8];
        let mut ib = [0i32; 8];
        // SAFETY: 8-int arrays.
        unsafe {
            _mm256_storeu_si256(ia.as_mut_ptr() as *mut __m256i, a);
            _mm256_storeu_si256(ib.as_mut_ptr() as *mut __m256i, b);
        }
        let w = |l: usize| sharp.width_on_blocks(ia[l] as usize, ib[l] as usize);
        _mm256_setr_ps(w(0), w(1), w(2), w(3), w(4), w(5), w(6), w(7))
    }

    /// The segments of lengths `len[k]` from `a[k]` to `b[k]`, `k < 8`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn segments8<const COUNT_KNOTS: bool>(&self, a: &Lanes, b: &Lanes, len: __m256) -> Segments8 {
        let (front, back) = (a.s, b.s);
        let transparent = a.nan | b.nan | (a.below & b.below) | (a.above & b.above);
        let walk = a.inside & b.inside & !transparent & 0xff;
        let up = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(back, front));
        let up_bits = _mm256_movemask_ps(_mm256_castsi256_ps(up)) as u32;
        let (last, zero, one) = (self.last as i32, _mm256_setzero_ps(), _mm256_set1_ps(1.0));
        // Lanes whose ends share a table cell have no node, hence no knot,
        // strictly between them: one piece (most packets of a smooth
        // colormap at the default density). When every lane is one, the
        // knot look-ups are skipped; the piece is the walk's first.
        let same_cell = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(a.j, b.j))) as u32;
        if walk & !same_cell == 0 {
            let p = thin_piece(len, &a.v, &b.v);
            return finish(transparent, walk & p.thin, p);
        }
        let clamp = |j: __m256i| _mm256_max_epi32(_mm256_min_epi32(j, _mm256_set1_epi32(last)), _mm256_setzero_si256());
        // The first knot strictly beyond the front in the ray's direction
        // through the table (as `integrate_between`'s walk): upwards
        // knot_above[j_f + 1]; downwards knot_below[j_f − 1] when the front
        // sits on node j_f, else knot_below[j_f].
        let on_node = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_EQ_OQ>(a.f, zero));
        let below_at = _mm256_add_epi32(a.j, _mm256_and_si256(on_node, _mm256_set1_epi32(-1)));
        // Entries of `knot_walk`: knot_below[j] at j, knot_above[j] at n + j.
        let above = |j: __m256i| _mm256_add_epi32(j, _mm256_set1_epi32(last + 1));
        let mut knot =
            self.knots(_mm256_blendv_epi8(clamp(below_at), above(_mm256_add_epi32(a.j, _mm256_set1_epi32(1))), up));
        // Where a table coordinate lies along the segment, (x − x_f) / (x_b −
        // x_f), from integer cell differences (exact) and fractions.
        let rel =
            |j: __m256i, f: __m256| _mm256_add_ps(_mm256_cvtepi32_ps(_mm256_sub_epi32(j, a.j)), _mm256_sub_ps(f, a.f));
        let span = rel(b.j, b.f);
        // Piece by piece, knot to knot, at most MAX_PIECES: lanes that reach
        // the back early go on with empty pieces (which add exactly nothing).
        let (mut from_u, mut from_v) = (zero, a.v);
        let mut out = Piece { light: [zero; 3], tau: zero, att: one, thin: 0xff };
        let mut open = walk;
        let mut walk = walk;
        for piece in 0..MAX_PIECES {
            // Is the knot strictly between here and the back?
            let ahead_up = !beyond(knot, b.j, b.f);
            let ahead_down = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(knot, b.j))) as u32
                & !(_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(b.f, one)) as u32);
            let between = open & ((up_bits & ahead_up) | (!up_bits & ahead_down)) & 0xff;
            let sel = lane_mask(between);
            let (to_u, to_v) = if between == 0 {
                (one, b.v)
            } else {
                let at_knot = self.nodes(clamp(knot));
                let u = _mm256_div_ps(rel(knot, zero), span);
                (_mm256_blendv_ps(one, u, sel), std::array::from_fn(|c| _mm256_blendv_ps(b.v[c], at_knot[c], sel)))
            };
            let p = thin_piece(_mm256_mul_ps(len, _mm256_sub_ps(to_u, from_u)), &from_v, &to_v);
            out = Piece {
                light: std::array::from_fn(|c| _mm256_fmadd_ps(out.att, p.light[c], out.light[c])),
                tau: _mm256_add_ps(out.tau, p.tau),
                att: _mm256_mul_ps(out.att, p.att),
                thin: out.thin & (p.thin | !open),
            };
            open = between;
            if open == 0 {
                break;
            }
            let mut next_from = to_u;
            if COUNT_KNOTS && piece == 0 {
                // Lanes with at least MAX_PIECES knots between their ends
                // need more pieces than the walk takes: to the scalar walk
                // now (their pieces from here on are empty).
                let many = self.many_knots(a.j, b.j) & open;
                if many != 0 {
                    (open, walk) = (open & !many, walk & !many);
                    next_from = _mm256_blendv_ps(to_u, one, lane_mask(many));
                    if open == 0 {
                        break;
                    }
                }
            }
            (from_u, from_v) = (next_from, to_v);
            // The next knot: knot_above[K + 1] upwards, knot_below[K − 1]
            // downwards (clamped for the lanes that are done).
            knot = self.knots(_mm256_blendv_epi8(
                clamp(_mm256_sub_epi32(knot, _mm256_set1_epi32(1))),
                above(_mm256_add_epi32(_mm256_min_epi32(knot, _mm256_set1_epi32(last - 1)), _mm256_set1_epi32(1))),
                up,
            ));
        }
        // Lanes still between knots after MAX_PIECES go to the scalar walk.
        finish(transparent, walk & !open & out.thin, out)
    }

    /// Bits of the lanes with at least [`MAX_PIECES`] knots strictly
    /// between table cells `ja` and `jb` (either order): the nodes of the
    /// cells between them, whose knots `knots_upto` counts.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn many_knots(&self, ja: __m256i, jb: __m256i) -> u32 {
        let (lo, hi) = (_mm256_min_epi32(ja, jb), _mm256_max_epi32(ja, jb));
        // Nodes lo + 1 ..= hi − 1 lie strictly inside any segment from
        // cell lo to cell hi.
        let inner = _mm256_max_epi32(_mm256_sub_epi32(hi, _mm256_set1_epi32(1)), lo);
        // SAFETY: cells are clamped onto the table (`lanes`), so
        // 0 ≤ j ≤ last − 1 < n, the length of `knots_upto`.
        let count = |j: __m256i| unsafe { gather8(&self.knots_upto, j) };
        let between = _mm256_sub_epi32(count(inner), count(lo));
        let many = _mm256_cmpgt_epi32(between, _mm256_set1_epi32(MAX_PIECES as i32 - 1));
        _mm256_movemask_ps(_mm256_castsi256_ps(many)) as u32
    }

    /// `knot_walk[e]` per lane, for entries `e` of `knot_walk` (a knot
    /// below or above a node, see the field).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn knots(&self, e: __m256i) -> __m256i {
        // SAFETY: callers pass entries 0 ≤ j ≤ last below, n + j with
        // 1 ≤ j ≤ last above (clamped in `segments8`), and `knot_walk`
        // has 2n entries.
        unsafe { gather8(&self.knot_walk, e) }
    }

    /// The table's nodes `j` (`j ≤ last`), as four channel vectors.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn nodes(&self, j: __m256i) -> [__m256; 4] {
        let cols = self.node_pairs(j);
        [cols[0], cols[1], cols[2], cols[3]]
    }

    /// Nodes `j` and `j + 1` (`j ≤ last`) as eight channel vectors: node
    /// `j`'s four channels, then node `j + 1`'s. Two nodes are 8
    /// consecutive floats: one load per lane, then a transpose (gathers
    /// are slower on many CPUs).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn node_pairs(&self, j: __m256i) -> [__m256; 8] {
        let mut jj = [0i32; 8];
        // SAFETY: an 8-int array.
        unsafe { _mm256_storeu_si256(jj.as_mut_ptr() as *mut __m256i, j) };
        debug_assert!(jj.iter().all(|&j| j >= 0 && (j as usize) + 2 <= self.table.len()));
        let table = self.table.as_ptr() as *const f32;
        // SAFETY: callers pass j ≤ last and the table holds last + 2 nodes,
        // so the 8 floats of nodes j and j + 1 are in it.
        let rows = std::array::from_fn(|k| unsafe { _mm256_loadu_ps(table.add(4 * jj[k] as usize)) });
        transpose8(rows)
    }
}

/// `table[idx[k]]` per lane, by eight loads (gathers are slower on many
/// CPUs).
///
/// # Safety
/// Every lane of `idx` must index `table`; the CPU must have AVX2.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn gather8(table: &[u32], idx: __m256i) -> __m256i {
    let mut at = [0i32; 8];
    // SAFETY: an 8-int array.
    unsafe { _mm256_storeu_si256(at.as_mut_ptr() as *mut __m256i, idx) };
    debug_assert!(at.iter().all(|&j| j >= 0 && (j as usize) < table.len()));
    // SAFETY: the caller's promise.
    let k = |l: usize| unsafe { *table.get_unchecked(at[l] as usize) } as i32;
    _mm256_setr_epi32(k(0), k(1), k(2), k(3), k(4), k(5), k(6), k(7))
}

/// The walked pieces as [`Segments8`]: lanes in `fast` keep their light;
/// the others are left empty and, unless `transparent`, marked for the
/// scalar integrator.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn finish(transparent: u32, fast: u32, walked: Piece) -> Segments8 {
    let keep = lane_mask(fast);
    Segments8 {
        rgb: walked.light.map(|l| _mm256_and_ps(l, keep)),
        tau: _mm256_and_ps(walked.tau, keep),
        att: _mm256_blendv_ps(_mm256_set1_ps(1.0), walked.att, keep),
        scalar: !fast & !transparent & 0xff,
    }
}

/// Most pieces (knot to knot) of one segment integrated in the lanes.
const MAX_PIECES: usize = 8;

/// Bits of the lanes whose `knot` is at or beyond the upper end `(j_hi,
/// f_hi)` (as `integrate_between`'s test, in integers).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn beyond(knot: __m256i, j_hi: __m256i, f_hi: __m256) -> u32 {
    let at_node = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_EQ_OQ>(f_hi, _mm256_setzero_ps()));
    let m = _mm256_or_si256(_mm256_cmpgt_epi32(knot, j_hi), _mm256_and_si256(_mm256_cmpeq_epi32(knot, j_hi), at_node));
    _mm256_movemask_ps(_mm256_castsi256_ps(m)) as u32
}

/// One linear piece's light, optical depth and attenuation, per lane, and
/// the bits of the lanes thin enough for the series.
#[derive(Clone, Copy)]
struct Piece {
    light: [__m256; 3],
    tau: __m256,
    att: __m256,
    thin: u32,
}

/// Pieces of lengths `len` with ε, κ linear from `a` to `b`: the third-
/// order series of `TransferFunction::piece` (valid where τ ≤ 1/32).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn thin_piece(len: __m256, a: &[__m256; 4], b: &[__m256; 4]) -> Piece {
    let c = |x: f32| _mm256_set1_ps(x);
    let half = c(0.5);
    let (ka, kb) = (a[3], b[3]);
    let tau = _mm256_mul_ps(_mm256_mul_ps(half, len), _mm256_add_ps(ka, kb));
    let thin = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(tau, c(super::segment::THIN_PIECE_TAU as f32))) as u32;
    let alpha = _mm256_mul_ps(len, ka);
    let beta = _mm256_mul_ps(_mm256_mul_ps(half, len), _mm256_sub_ps(kb, ka));
    // The series to the order the packet's thickest lane needs: each
    // order left out is below `0.4 τ^k` of a piece's light (`k` the first
    // order left out; the worst case is κ falling to zero across the
    // piece), so 4e-7 for first order up to τ = 1e-3 and 1.2e-7 for second
    // order up to τ = 1e-2.
    let all = |limit: f32| _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(tau, c(limit))) == 0xff;
    let order = if all(FIRST_ORDER_TAU) {
        1
    } else if all(SECOND_ORDER_TAU) {
        2
    } else {
        3
    };
    let first = |w: [f32; 2]| _mm256_fmadd_ps(alpha, c(w[0]), _mm256_mul_ps(beta, c(w[1])));
    let (a2, ab, b2) = (_mm256_mul_ps(alpha, alpha), _mm256_mul_ps(alpha, beta), _mm256_mul_ps(beta, beta));
    let second = |w: [f32; 3]| _mm256_fmadd_ps(a2, c(w[0]), _mm256_fmadd_ps(ab, c(w[1]), _mm256_mul_ps(b2, c(w[2]))));
    let third = |w: [f32; 4]| {
        let (a3, a2b, ab2, b3) =
            (_mm256_mul_ps(a2, alpha), _mm256_mul_ps(a2, beta), _mm256_mul_ps(ab, beta), _mm256_mul_ps(b2, beta));
        _mm256_fmadd_ps(
            a3,
            c(w[0]),
            _mm256_fmadd_ps(a2b, c(w[1]), _mm256_fmadd_ps(ab2, c(w[2]), _mm256_mul_ps(b3, c(w[3])))),
        )
    };
    let poly = |w1: [f32; 2], w2: [f32; 3], w3: [f32; 4]| {
        let mut w = _mm256_sub_ps(half, first(w1));
        if order >= 2 {
            w = _mm256_add_ps(w, second(w2));
        }
        if order >= 3 {
            w = _mm256_sub_ps(w, third(w3));
        }
        w
    };
    // The weights of ε_a and ε_b: ∫(1−v) e^(−τ(v)) and ∫v e^(−τ(v)).
    let wa = poly(
        [1.0 / 6.0, 1.0 / 12.0],
        [0.5 / 12.0, 0.5 / 10.0, 0.5 / 30.0],
        [1.0 / 120.0, 1.0 / 60.0, 1.0 / 84.0, 1.0 / 336.0],
    );
    let wb = poly([1.0 / 3.0, 0.25], [0.125, 0.2, 1.0 / 12.0], [1.0 / 30.0, 1.0 / 12.0, 1.0 / 14.0, 1.0 / 48.0]);
    // e^(−τ) to fifth order (truncation τ⁶/720 < 2e-12 for τ ≤ 1/32).
    let mut att = c(1.0 / 120.0);
    for k in [1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        att = _mm256_fnmadd_ps(tau, att, c(k));
    }
    let light = std::array::from_fn(|ch| _mm256_mul_ps(len, _mm256_fmadd_ps(wa, a[ch], _mm256_mul_ps(wb, b[ch]))));
    Piece { light, tau, att, thin }
}

/// Largest optical depth of the pieces of a packet whose light the lanes
/// take to first order in it, and to second order (`thin_piece`).
const FIRST_ORDER_TAU: f32 = 1e-3;
/// See [`FIRST_ORDER_TAU`].
const SECOND_ORDER_TAU: f32 = 1e-2;

/// A lane mask (all ones where bit `k` of `bits` is set).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn lane_mask(bits: u32) -> __m256 {
    let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    let m = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lane_bits);
    _mm256_castsi256_ps(_mm256_cmpeq_epi32(m, lane_bits))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::{Light, TransferSpec};

    /// Eight segments inside one table cell (one linear piece each), all
    /// of optical depth about `tau`, through the lanes and through the
    /// scalar integrator (Gauss–Legendre or the third-order series, in f64).
    fn lanes_against_scalar(tau: f64, falls: bool) -> f64 {
        let (k0, k1) = if falls { (2.0, 0.0) } else { (0.5, 1.5) };
        let spec = TransferSpec::two_points(([1.0, 2.0, 3.0], k0), ([3.0, 0.5, 1.0], k1));
        let tf = TransferFunction::from_spec(&spec).unwrap();
        let fronts = [0.0f32, 0.1, 0.9, 0.3, 0.5, 0.95, 0.2, 0.7];
        let backs = [1.0f32, 0.6, 0.05, 0.35, 0.5, 0.0, 0.8, 0.1];
        // Lengths giving optical depth τ·(0.5 .. 1) per lane.
        let lens: [f32; 8] = std::array::from_fn(|k| {
            let mean_kappa = k0 + (k1 - k0) * 0.5 * (fronts[k] + backs[k]) as f64;
            (tau * (0.5 + k as f64 / 14.0) / mean_kappa) as f32
        });
        let mut worst = 0f64;
        // SAFETY: the test asserts AVX2 and FMA first.
        unsafe {
            let a = tf.lanes(_mm256_loadu_ps(fronts.as_ptr()));
            let b = tf.lanes(_mm256_loadu_ps(backs.as_ptr()));
            let seg = tf.segments8::<true>(&a, &b, _mm256_loadu_ps(lens.as_ptr())).stored();
            for k in 0..8 {
                let mut want = Light::default();
                tf.integrate_segment(fronts[k], backs[k], lens[k] as f64, &mut want, f64::INFINITY);
                for c in 0..3 {
                    worst = worst.max((seg.rgb[c][k] as f64 - want.rgb[c]).abs() / want.rgb[c]);
                }
                worst = worst.max((seg.att[k] as f64 - want.trans).abs());
            }
        }
        worst
    }

    /// Narrow layers of several widths and a wide one over [-3.5, 3.5].
    fn four_layers() -> TransferFunction {
        let mut spec = TransferSpec::bare([-3.5, 3.5]);
        spec.layers = [(-2.0, 0.007), (-0.5, 0.02), (1.0, 0.004), (2.5, 0.3)]
            .map(|(centre, width)| crate::transfer::LayerSpec::plain(centre, width))
            .into();
        TransferFunction::from_spec(&spec).unwrap()
    }

    /// Uniform numbers in [0, 1) from a xorshift generator.
    fn xorshift(mut x: u64) -> impl FnMut() -> f64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn curved_lanes_are_cut_as_the_scalar_kernel_cuts_them() {
        assert!(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"));
        // Narrow layers of several widths and a wide one, over a range the
        // segments also leave: the lanes' quick bound must never pass over
        // a segment `subdivisions` cuts, whatever its values (near a layer,
        // far from all, across two, outside the range, NaN).
        let tf = four_layers();
        let mut uniform = xorshift(0x2545_f491_4f6c_dd1du64);
        let (mut cut, mut asked) = (0, 0);
        for _ in 0..40_000 {
            let lane = |u: &mut dyn FnMut() -> f64| -> [f32; 4] {
                // A segment near a layer centre (or anywhere), its span and
                // its bend from the chord drawn over several scales.
                let centre = [-2.0, -0.5, 1.0, 2.5, 7.0 * u() - 3.5, 4.0][(u() * 6.0) as usize];
                let span = (u() - 0.5) * [1e-3, 1e-2, 0.1, 1.0][(u() * 4.0) as usize];
                let bend = (u() - 0.5) * [0.0, 1e-5, 1e-3, 1e-2][(u() * 4.0) as usize];
                let front = centre + (u() - 0.5) * 0.05;
                let mut at = |t: f64| (front + span * t + bend * 4.0 * t * (1.0 - t) * (1.0 + u() - 0.5)) as f32;
                let v = [front as f32, at(1.0 / 3.0), at(2.0 / 3.0), at(1.0)];
                if u() < 0.01 {
                    [v[0], f32::NAN, v[2], v[3]]
                } else {
                    v
                }
            };
            let lanes: [[f32; 4]; 8] = std::array::from_fn(|_| lane(&mut uniform));
            let column = |k: usize| -> [f32; 8] { std::array::from_fn(|l| lanes[l][k]) };
            // SAFETY: the test asserts AVX2 and FMA first.
            let got = unsafe {
                let v = |k: usize| _mm256_loadu_ps(column(k).as_ptr());
                tf.curved8(v(0), [v(1), v(2)], v(3))
            };
            for (l, v) in lanes.iter().enumerate() {
                let want = tf.subdivisions(&tf.sample(v[0]), [v[1], v[2]], &tf.sample(v[3]));
                assert_eq!(got[l], want, "values {v:?}");
                cut += (want > 1.0) as usize;
                asked += 1;
            }
        }
        // Both outcomes are exercised.
        assert!(cut > asked / 50 && cut < asked / 2, "{cut} of {asked} cut");
    }

    /// Counting the knots first hands the lanes with too many to the
    /// scalar walk exactly where walking them would: the same lanes go to
    /// the scalar integrator, and the others' light is the walk's (up to
    /// the series order, which their own pieces now choose).
    #[test]
    fn lanes_with_too_many_knots_go_to_the_scalar_walk_as_before() {
        assert!(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"));
        let tf = four_layers();
        let mut uniform = xorshift(0x9e37_79b9_7f4a_7c15u64);
        let (mut handed, mut walked) = (0, 0);
        for _ in 0..20_000 {
            let ends: [[f32; 2]; 8] = std::array::from_fn(|_| {
                let centre = [-2.0, -0.5, 1.0, 2.5][(uniform() * 4.0) as usize];
                let span = [0.002, 0.01, 0.05, 0.3][(uniform() * 4.0) as usize];
                [(centre + span * (uniform() - 0.5)) as f32, (centre + span * (uniform() - 0.5)) as f32]
            });
            let lens: [f32; 8] = std::array::from_fn(|_| (1e-4 * uniform()) as f32);
            let column = |e: usize| -> [f32; 8] { std::array::from_fn(|k| ends[k][e]) };
            // SAFETY: the test asserts AVX2 and FMA first.
            let (scalar, c, p) = unsafe {
                let a = tf.lanes(_mm256_loadu_ps(column(0).as_ptr()));
                let b = tf.lanes(_mm256_loadu_ps(column(1).as_ptr()));
                let len = _mm256_loadu_ps(lens.as_ptr());
                let (counted, plain) = (tf.segments8::<true>(&a, &b, len), tf.segments8::<false>(&a, &b, len));
                assert_eq!(counted.scalar, plain.scalar, "ends {ends:?}");
                (counted.scalar, counted.stored(), plain.stored())
            };
            for k in 0..8 {
                if scalar >> k & 1 == 1 {
                    handed += 1;
                    continue;
                }
                walked += 1;
                for ch in 0..3 {
                    assert!((c.rgb[ch][k] - p.rgb[ch][k]).abs() <= 1e-6 * p.rgb[ch][k].abs() + 1e-30, "lane {k}");
                }
                assert!((c.tau[k] - p.tau[k]).abs() <= 1e-6 * p.tau[k] + 1e-30 && (c.att[k] - p.att[k]).abs() <= 1e-6);
            }
        }
        assert!(handed > 10_000 && walked > 10_000, "{handed} lanes handed on, {walked} walked");
    }

    #[test]
    fn thin_pieces_at_each_order_equal_the_scalar_integrator() {
        assert!(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"));
        // Each order's limit (first order up to τ = 1e-3, second up to
        // 1e-2, third up to 1/32), with κ rising and κ falling to zero
        // (the worst case of the truncation): within f32 rounding.
        for tau in [1e-4, 9e-4, 5e-3, 9.5e-3, 0.02, 0.03] {
            for falls in [false, true] {
                let worst = lanes_against_scalar(tau, falls);
                assert!(worst < 1e-6, "τ ≈ {tau}, κ falling {falls}: {worst:.2e}");
            }
        }
    }
}
