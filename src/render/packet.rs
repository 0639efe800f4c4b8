//! The packet kernel: a ray's segments through a brick, eight at a time in
//! AVX2 lanes.
//!
//! The lanes run *along* the ray, not across rays: eight consecutive
//! samples of the trilinear field are placed, gathered and interpolated
//! together, and the eight segments between them are pre-integrated
//! together (`transfer/packet.rs`). Lanes along one ray are always coherent
//! (same brick, same step, same direction), whatever the lens, so fisheye,
//! equirectangular and ODS rays use the kernel as well as planar ones, and
//! no lane idles at a brick edge where neighbouring rays would diverge.
//!
//! A packet whose eight segments are all plain, that neither crosses the
//! depth threshold nor stops the ray, is composited in the lanes
//! (`composite8`: a running product of the attenuations, then sums). Any
//! other packet is composited front to back in f64, in order, one lane at
//! a time — a lane the packet could not integrate (a knot between its
//! ends, a thick piece, an end outside the range), the one where the
//! depth threshold is crossed, or a segment near a sharp transfer-function
//! feature that refinement cuts (`curved8`: a quick bound in the lanes,
//! then `TransferFunction::subdivisions`' own decision for the lanes that
//! pass it, from the thirds the lanes measured), goes through the scalar
//! segment integrator right there — so
//! early termination, the depth AOV and empty-block skipping behave
//! exactly as in the scalar reference (`integrate.rs`).
//! Positions and table coordinates are computed in f64 like the reference;
//! what differs is the f32 rounding of the common segments' light.
//!
//! Both kernels step over dark cells (`BrickRun::skip_dark_cells`). Bricks
//! near a narrow feature (sharp blocks and values that map to nothing:
//! those with `slopes`) get a loop of their own (`NARROW`): there a packet
//! whose eight values lie in the front sample's dark window
//! (`BrickRun::dark_margin`) is passed over as adding exactly nothing, and
//! lanes with too many knots to walk go to the scalar walk at once. The
//! other bricks run the loop without that code.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use super::integrate::{march_scalar, BrickRun, March};
use super::reconstruct::{BlockFlags, BLOCK_SHIFT};
use crate::transfer::packet::{transpose8, Lanes, Segments8};
use crate::transfer::{Light, TransferFunction};

/// Whether this CPU runs the packet kernel (x86-64 with AVX2 and FMA).
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Marches `run` with the packet kernel if the CPU has it, else the scalar
/// reference. False once the ray stops.
#[inline]
pub(super) fn march(run: &BrickRun, tf: &TransferFunction, m: &mut March) -> bool {
    #[cfg(target_arch = "x86_64")]
    if available() {
        // SAFETY: the CPU has AVX2 and FMA.
        return unsafe {
            // Two loops: one for the bricks near a narrow feature (dark
            // windows, knots counted), one without that code.
            if run.vb.slopes.is_some() {
                march_avx2::<true>(run, tf, m)
            } else {
                march_avx2::<false>(run, tf, m)
            }
        };
    }
    march_scalar(run, tf, m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn march_avx2<const NARROW: bool>(run: &BrickRun, tf: &TransferFunction, m: &mut March) -> bool {
    let n = run.n;
    let margin = run.dark_margin().filter(|_| NARROW);
    let dark_cells = run.vb.dark_cells.is_some();
    // `i`: the front sample's index (`BrickRun::front`).
    let Some((mut i, mut s_front)) = run.front(m) else { return true };
    let mut prev = tf.lanes(_mm256_set1_ps(s_front));
    // Refinement is decided only for segments that start in a sharp block
    // (`BrickRun::refines`), everywhere in the brick when its segments are
    // longer than a block. `front_sharp`: whether sample `i`'s block is.
    let sharp = run.vb.sharp_blocks.as_ref();
    let everywhere = sharp.is_some() && run.refines_everywhere();
    let in_sharp_block = |i: u64| sharp.is_some_and(|b| b.has(run.locate(i).0));
    let mut front_sharp = in_sharp_block(i);
    // `prev` holds the front sample's lanes unless a packet that added
    // nothing was passed over without them (then `s_front` alone).
    let mut prev_stale = false;
    while i < n {
        let lanes = (n - i).min(8) as usize;
        // The ray parameters of samples i .. i + 8, as four overlapping
        // quarters: the segments' ends, their lengths and (when refining)
        // their thirds all come from these.
        let times = Times8::at(run, i);
        let (values, cells) = values_cells_at8(run, [times.back[0], times.back[1]]);
        // Inside a zero run, far enough from its ends that no segment can
        // leave it (`BrickRun::dark_margin`): the packet adds exactly
        // nothing, and neither the table nor refinement is consulted.
        let window = margin.and_then(|m| tf.zero_window(s_front, m));
        if NARROW && window.is_some_and(|w| tf.all_within(values, w)) {
            m.taken += lanes as u64;
            i += lanes as u64;
            if lanes < 8 {
                break;
            }
            s_front = lane7(values);
            front_sharp = sharp.is_some_and(|b| flagged8(b, &cells) & 0x80 != 0);
            if run.skip_ahead(&mut i, &mut s_front, m) {
                front_sharp = in_sharp_block(i);
            }
            prev_stale = true;
            continue;
        }
        if NARROW && prev_stale {
            prev = tf.lanes(_mm256_set1_ps(s_front));
            prev_stale = false;
        }
        let back = tf.lanes(values);
        m.taken += lanes as u64;
        let front = back.fronts(&prev);
        let seg = tf.segments8::<NARROW>(&front, &back, times.lengths());
        // How many pieces refinement cuts each segment into: decided here
        // from the thirds the lanes measured, as the scalar kernel decides
        // it (`March::segment`), for packets with a segment that starts in
        // a sharp block (lane k starts at back sample k − 1); the ones it
        // cuts go to the scalar integrator's pieces.
        let back_sharp = sharp.map_or(0, |b| flagged8(b, &cells));
        let starts_sharp = front_sharp || back_sharp & ((1 << (lanes - 1)) - 1) != 0;
        front_sharp = back_sharp & 0x80 != 0;
        let cut = if sharp.is_some() && (everywhere || starts_sharp) {
            m.taken += 2 * lanes as u64;
            curved8(run, tf, &times, &front, &back)
        } else {
            [1.0; 8]
        };
        let curved = (0..8).filter(|&k| cut[k] > 1.0).fold(0u32, |b, k| b | 1 << k);
        // The ray's state in registers while the lanes are composited.
        let (mut rgb, mut tau, mut trans) = (m.light.rgb, m.light.tau, m.light.trans);
        let live = (1u32 << lanes) - 1;
        let mut composited = false;
        if (seg.scalar | curved) & live == 0 {
            // Every lane plain: composited together, unless the packet
            // crosses the depth threshold or stops the ray (then lane by
            // lane, to find the lane where it happens).
            let (light, dtau, att) = composite8(&seg);
            let after = tau + dtau;
            if !(tau < m.depth_tau && after >= m.depth_tau) && after <= m.stop_tau {
                for (c, l) in rgb.iter_mut().zip(light) {
                    *c += trans * l;
                }
                (tau, trans) = (after, trans * att);
                composited = true;
            }
        }
        if !composited {
            let (sf, sb) = (front.values(), back.values());
            let (scalar, seg) = (seg.scalar, seg.stored());
            for k in 0..lanes {
                let dtau = seg.tau[k] as f64;
                let crosses_depth = tau < m.depth_tau && tau + dtau >= m.depth_tau;
                let pieces = if cut[k] > 1.0 && run.refines(i + k as u64) { cut[k] } else { 1.0 };
                if scalar & (1 << k) != 0 || crosses_depth || pieces > 1.0 {
                    m.light = Light { rgb, tau, trans };
                    let (a, b) = (tf.sample(sf[k]), tf.sample(sb[k]));
                    let more = m.integrate(run, tf, i + k as u64, &a, &b, pieces, cut_values8);
                    (rgb, tau, trans) = (m.light.rgb, m.light.tau, m.light.trans);
                    if !more {
                        return false;
                    }
                    continue;
                }
                for (c, lane) in rgb.iter_mut().zip(&seg.rgb) {
                    *c += trans * lane[k] as f64;
                }
                tau += dtau;
                trans *= seg.att[k] as f64;
                if tau > m.stop_tau {
                    m.light = Light { rgb, tau, trans };
                    return false;
                }
            }
        }
        m.light = Light { rgb, tau, trans };
        i += lanes as u64;
        prev = back;
        if lanes < 8 {
            break;
        }
        // Dark cells, as in the reference, from the packet's last sample,
        // after a packet that added nothing (elsewhere the look costs every
        // packet and seldom finds a dark cell).
        s_front = lane7(values);
        if dark_cells && dark8(&seg) && run.skip_ahead(&mut i, &mut s_front, m) {
            prev = tf.lanes(_mm256_set1_ps(s_front));
            front_sharp = in_sharp_block(i);
        }
    }
    true
}

/// The last of eight lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn lane7(v: __m256) -> f32 {
    _mm256_cvtss_f32(_mm256_permutevar8x32_ps(v, _mm256_set1_epi32(7)))
}

/// A refined segment's cut points, eight at a time (`values_at8`: the same
/// positions as `BrickRun::value_at`, f32 interpolation in the lanes) when
/// there are enough of them to fill half a packet, else one by one.
fn cut_values8(run: &BrickRun, at: &[f64], out: &mut [f32]) {
    if at.len() < 4 {
        return super::integrate::cut_values(run, at, out);
    }
    // SAFETY: the packet kernel, the only caller, runs where AVX2 and FMA are.
    unsafe { cut_values_avx2(run, at, out) }
}

#[target_feature(enable = "avx2,fma")]
fn cut_values_avx2(run: &BrickRun, at: &[f64], out: &mut [f32]) {
    for (t, o) in at.chunks(8).zip(out.chunks_mut(8)) {
        // Lanes past the cuts repeat the last one (and are dropped).
        let time = |k: usize| t[k.min(t.len() - 1)];
        let half = |h: usize| _mm256_setr_pd(time(4 * h), time(4 * h + 1), time(4 * h + 2), time(4 * h + 3));
        let v = values_at8(run, [half(0), half(1)]);
        let mut lanes = [0f32; 8];
        // SAFETY: an 8-float array.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), v) };
        o.copy_from_slice(&lanes[..o.len()]);
    }
}

/// Whether all eight lanes of `seg` hold no light and no optical depth
/// (lanes left to the scalar integrator hold what the lanes made of them).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn dark8(seg: &Segments8) -> bool {
    // The lanes are ≥ 0 or NaN: their bits are all zero only where zero.
    let any = _mm256_or_ps(_mm256_or_ps(seg.rgb[0], seg.rgb[1]), _mm256_or_ps(seg.rgb[2], seg.tau));
    _mm256_testz_si256(_mm256_castps_si256(any), _mm256_castps_si256(any)) == 1
}

/// Eight plain segments composited front to back: their light as seen from
/// the front of the first (each lane's light attenuated by the lanes before
/// it), their optical depth and their attenuation. The attenuations' running
/// product is a scan in f32 (three steps), the sums a horizontal add; the
/// light then differs from compositing lane by lane in f64 by f32 rounding
/// (about 1e-7 relative), as the lanes' own light does.
#[target_feature(enable = "avx2,fma")]
fn composite8(seg: &Segments8) -> ([f64; 3], f64, f64) {
    let one = _mm256_set1_ps(1.0);
    // Lanes shifted up by `k`, ones shifted in: `idx` picks, `fill` blends.
    let shift = |v: __m256, idx: __m256i, fill: i32| {
        let moved = _mm256_permutevar8x32_ps(v, idx);
        _mm256_blendv_ps(
            moved,
            one,
            _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(fill), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7))),
        )
    };
    let by1 = _mm256_setr_epi32(0, 0, 1, 2, 3, 4, 5, 6);
    let by2 = _mm256_setr_epi32(0, 0, 0, 1, 2, 3, 4, 5);
    let by4 = _mm256_setr_epi32(0, 0, 0, 0, 0, 1, 2, 3);
    // Inclusive running product of the attenuations, then shifted by one:
    // lane k holds the product of lanes 0 .. k − 1.
    let mut p = seg.att;
    p = _mm256_mul_ps(p, shift(p, by1, 1));
    p = _mm256_mul_ps(p, shift(p, by2, 2));
    p = _mm256_mul_ps(p, shift(p, by4, 4));
    let before = shift(p, by1, 1);
    let [r, g, b] = seg.rgb.map(|l| _mm256_mul_ps(before, l));
    // [Σr, Σg, Σb, Στ] by pairwise horizontal adds.
    let rg = _mm256_hadd_ps(r, g);
    let bt = _mm256_hadd_ps(b, seg.tau);
    let q = _mm256_hadd_ps(rg, bt);
    let sums = _mm_add_ps(_mm256_castps256_ps128(q), _mm256_extractf128_ps::<1>(q));
    let mut out = [0f32; 4];
    // SAFETY: a 4-float array.
    unsafe { _mm_storeu_ps(out.as_mut_ptr(), sums) };
    let total = _mm256_permutevar8x32_ps(p, _mm256_set1_epi32(7));
    ([out[0] as f64, out[1] as f64, out[2] as f64], out[3] as f64, _mm256_cvtss_f32(total) as f64)
}

/// The ray parameters of samples `first + offset .. first + offset + 4`,
/// as `BrickRun::t` (indices past `run.n` give the exit); `first` is the
/// sample index as a float (exact: indices stay far below 2⁵³).
#[target_feature(enable = "avx2,fma")]
fn times4(run: &BrickRun, first: f64, offset: f64) -> __m256d {
    let k = _mm256_add_pd(_mm256_set1_pd(first), _mm256_setr_pd(offset, offset + 1.0, offset + 2.0, offset + 3.0));
    // Multiply, then add (no FMA): the same rounding as the scalar `t`.
    let t = _mm256_add_pd(_mm256_set1_pd(run.base), _mm256_mul_pd(k, _mm256_set1_pd(run.step)));
    _mm256_min_pd(_mm256_max_pd(t, _mm256_set1_pd(run.ta)), _mm256_set1_pd(run.tb))
}

/// The ray parameters of the ends of segments `first .. first + 8`
/// (samples `first .. first + 8`), in halves of four: `front[h]` holds
/// samples `first + 4h ..`, `back[h]` samples `first + 4h + 1 ..`.
struct Times8 {
    front: [__m256d; 2],
    back: [__m256d; 2],
}

impl Times8 {
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn at(run: &BrickRun, first: u64) -> Times8 {
        // Through i64: an unsigned conversion takes a dozen instructions
        // without AVX-512, a signed one one.
        let k = first as i64 as f64;
        Times8 { front: [times4(run, k, 0.0), times4(run, k, 4.0)], back: [times4(run, k, 1.0), times4(run, k, 5.0)] }
    }

    /// The segments' lengths, as `BrickRun::length` (zero past the exit),
    /// in f32 lanes.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn lengths(&self) -> __m256 {
        let half = |h: usize| _mm256_cvtpd_ps(_mm256_sub_pd(self.back[h], self.front[h]));
        _mm256_set_m128(half(1), half(0))
    }
}

/// How many pieces refinement cuts each segment of `times` into
/// (`TransferFunction::curved8`, 1 for the lanes it leaves whole), from the
/// field at a third and two thirds along each (as `BrickRun::thirds`, so
/// the refinement decided from them is the scalar kernel's).
#[target_feature(enable = "avx2,fma")]
fn curved8(run: &BrickRun, tf: &TransferFunction, times: &Times8, front: &Lanes, back: &Lanes) -> [f64; 8] {
    let at = |h: usize, u: f64| {
        let (a, b) = (times.front[h], times.back[h]);
        _mm256_add_pd(a, _mm256_mul_pd(_mm256_set1_pd(u), _mm256_sub_pd(b, a)))
    };
    let third = |u: f64| values_at8(run, [at(0, u), at(1, u)]);
    tf.curved8(front.scaled(), [third(1.0 / 3.0), third(2.0 / 3.0)], back.scaled())
}

/// The field at the ray parameters of `t` (two halves of four), as
/// `BrickRun::value_at` computes it.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn values_at8(run: &BrickRun, times: [__m256d; 2]) -> __m256 {
    values_cells_at8(run, times).0
}

/// [`values_at8`], and the cells (brick-local, per axis) that hold the
/// eight positions, as `BrickRun::locate` finds them.
#[target_feature(enable = "avx2,fma")]
fn values_cells_at8(run: &BrickRun, times: [__m256d; 2]) -> (__m256, [__m256i; 3]) {
    let vb = run.vb;
    let dims = vb.cells.dims;
    let (sx, sy) = ((dims[1] as i32 + 1) * (dims[2] as i32 + 1), dims[2] as i32 + 1);
    let (mut cell, mut frac) = ([[_mm_setzero_si128(); 2]; 3], [[_mm_setzero_ps(); 2]; 3]);
    for (h, &t) in times.iter().enumerate() {
        for a in 0..3 {
            let p = _mm256_add_pd(_mm256_set1_pd(run.p0[a]), _mm256_mul_pd(t, _mm256_set1_pd(run.dp[a])));
            // As `cell_of`: clamp onto the brick (max first maps NaN to 0).
            let x = _mm256_min_pd(_mm256_max_pd(p, _mm256_setzero_pd()), _mm256_set1_pd(dims[a] as f64));
            let c = _mm_min_epi32(_mm256_cvttpd_epi32(x), _mm_set1_epi32(dims[a] as i32 - 1));
            cell[a][h] = c;
            frac[a][h] = _mm256_cvtpd_ps(_mm256_sub_pd(x, _mm256_cvtepi32_pd(c)));
        }
    }
    let c: [__m256i; 3] = std::array::from_fn(|a| _mm256_set_m128i(cell[a][1], cell[a][0]));
    let f: [__m256; 3] = std::array::from_fn(|a| _mm256_set_m128(frac[a][1], frac[a][0]));
    let base = _mm256_add_epi32(
        _mm256_add_epi32(
            _mm256_mullo_epi32(c[0], _mm256_set1_epi32(sx)),
            _mm256_mullo_epi32(c[1], _mm256_set1_epi32(sy)),
        ),
        c[2],
    );
    let mut bases = [0i32; 8];
    // SAFETY: an 8-int array.
    unsafe { _mm256_storeu_si256(bases.as_mut_ptr() as *mut __m256i, base) };
    let values = &vb.values;
    // Each lane's cell corners as four pairs along z, one row per lane,
    // then transposed to one vector per corner (gathers are slower).
    debug_assert!(bases.iter().all(|&b| b >= 0 && (b + sx + sy + 2) as usize <= values.len()));
    let pair = |o: usize| -> i64 {
        // SAFETY: every cell index is clamped to [0, dims − 1] per axis, so
        // the pairs at base, base + sy, base + sx and base + sx + sy end at
        // most at the last vertex (the bounds check costs a tenth of the
        // kernel's time); two f32 are read as one unaligned u64.
        unsafe { std::ptr::read_unaligned(values.as_ptr().add(o) as *const i64) }
    };
    let (sxu, syu) = (sx as usize, sy as usize);
    let rows = std::array::from_fn(|k| {
        let b = bases[k] as usize;
        let lo = _mm_set_epi64x(pair(b + syu), pair(b));
        let hi = _mm_set_epi64x(pair(b + sxu + syu), pair(b + sxu));
        _mm256_castsi256_ps(_mm256_set_m128i(hi, lo))
    });
    let corner = transpose8(rows);
    let one = _mm256_set1_ps(1.0);
    // Unfused, as `trilinear` computes `a (1 − t) + b t`: the samples are the
    // scalar kernel's bit for bit. An FMA rounds once less, and where a
    // cell's corners ramp steeply (next to Inf cells, towards the range's
    // ceiling) a narrow layer's slope amplifies the value's ulps: 1.8e-4 of
    // the peak at width 0.05.
    let lerp =
        |a: __m256, b: __m256, t: __m256| _mm256_add_ps(_mm256_mul_ps(a, _mm256_sub_ps(one, t)), _mm256_mul_ps(b, t));
    let a = lerp(lerp(corner[0], corner[1], f[2]), lerp(corner[2], corner[3], f[2]), f[1]);
    let b = lerp(lerp(corner[4], corner[5], f[2]), lerp(corner[6], corner[7], f[2]), f[1]);
    (lerp(a, b, f[0]), c)
}

/// Which of eight cells (as from [`values_cells_at8`]) lie in flagged
/// blocks: bit `k` for lane `k`.
#[target_feature(enable = "avx2,fma")]
fn flagged8(blocks: &BlockFlags, cells: &[__m256i; 3]) -> u32 {
    let shift = _mm_cvtsi32_si128(BLOCK_SHIFT as i32);
    let [bx, by, bz] = cells.map(|c| _mm256_srl_epi32(c, shift));
    let (ny, nz) = (_mm256_set1_epi32(blocks.n[1] as i32), _mm256_set1_epi32(blocks.n[2] as i32));
    let index = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(bx, ny), by), nz), bz);
    let mut at = [0i32; 8];
    // SAFETY: an 8-int array.
    unsafe { _mm256_storeu_si256(at.as_mut_ptr() as *mut __m256i, index) };
    at.iter().enumerate().fold(0, |m, (k, &b)| m | (blocks.flags[b as usize] as u32) << k)
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::reconstruct::BLOCK;
    use super::*;

    /// `flagged8` reads the flag `BlockFlags::has` reads, lane by lane: the
    /// packet kernel skips refinement's thirds only where no segment starts
    /// in a sharp block, so a wrong bit would leave a sharp segment unrefined.
    #[test]
    fn the_lanes_read_the_flags_of_their_own_blocks() {
        if !available() {
            return;
        }
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = |m: u64| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) % m
        };
        for _ in 0..200 {
            let dims = [0; 3].map(|_| 1 + next(40) as i64);
            let n = dims.map(|d| ((d + BLOCK - 1) / BLOCK) as usize);
            let flags = (0..n.iter().product::<usize>()).map(|_| next(3) == 0).collect();
            let blocks = BlockFlags { n, flags };
            for _ in 0..20 {
                let cells: [[i64; 3]; 8] = std::array::from_fn(|_| dims.map(|d| next(d as u64) as i64));
                let axis = |a: usize| -> [i32; 8] { std::array::from_fn(|k| cells[k][a] as i32) };
                // SAFETY: the CPU has AVX2 (checked above); 8-int arrays.
                let lanes = [0, 1, 2].map(|a| unsafe { _mm256_loadu_si256(axis(a).as_ptr() as *const __m256i) });
                let got = unsafe { flagged8(&blocks, &lanes) };
                for (k, &cell) in cells.iter().enumerate() {
                    assert_eq!(got >> k & 1 == 1, blocks.has(cell), "lane {k}, cell {cell:?}, blocks {n:?}");
                }
            }
        }
    }
}
