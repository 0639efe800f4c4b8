//! Compositing of partial images in plain Rust (no MPI types): the
//! premultiplied *over* operator on traced rays, and the schedules that
//! combine one image per rank into the final one, deterministically.
//!
//! A rank's image comes from `render::trace_part`: every ray integrated
//! through that rank's bricks only, from a clear start (T = 1). Parts are
//! composited in visibility order (front to back). Over is associative in
//! exact arithmetic but not bit for bit in floating point, so a schedule
//! fixes which pairs are combined in which round: at a given rank count
//! the result is the same bits on every run and with any MPI library.
//!
//! A schedule is a list of rounds of [`Op`]s; in a round every op reads
//! the state before the round (so a rank may send and receive in the same
//! round, as binary swap does), and no rank takes part in more than one op
//! as a receiver. [`Schedule::run_local`] executes a schedule on images held
//! in one process (the unit tests); `app::mpi` executes the same schedule
//! with messages.

use std::ops::Range;

use crate::render::integrate::RayResult;

/// `front` over `back`, premultiplied: colour `c_f + e^(−τ_f)·c_b`, optical
/// depth `τ_f + τ_b`, samples added.
///
/// Depth: the front's crossing if it has one. Otherwise the back's own
/// crossing, which the back part measured from a clear start: it is exact
/// when nothing in front absorbs (τ_f = 0) and otherwise lies at or behind
/// the true crossing (the true one needs only `depth_tau − τ_f` of the
/// back's optical depth, and a part records a single crossing). A ray whose
/// total optical depth reaches the threshold only through the sum of parts
/// gets no depth. See docs/mpi.md.
#[inline]
pub fn over(front: &RayResult, back: &RayResult) -> RayResult {
    let t = (-front.tau).exp();
    RayResult {
        rgb: [0, 1, 2].map(|c| front.rgb[c] + t * back.rgb[c]),
        tau: front.tau + back.tau,
        depth_t: front.depth_t.or(back.depth_t),
        samples: front.samples + back.samples,
    }
}

/// `dst = dst over src` when `dst_in_front`, else `dst = src over dst`,
/// pixel by pixel.
pub fn composite_into(dst: &mut [RayResult], src: &[RayResult], dst_in_front: bool) {
    assert_eq!(dst.len(), src.len(), "composited regions differ in size");
    for (d, s) in dst.iter_mut().zip(src) {
        *d = if dst_in_front { over(d, s) } else { over(s, d) };
    }
}

/// One step of a schedule: rank `src` sends its pixels `range` to rank
/// `dst`, which composites them with its own (`dst` in front if
/// `dst_in_front`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Op {
    /// The sending rank.
    pub src: usize,
    /// The receiving rank, which holds the result.
    pub dst: usize,
    /// The pixels sent, as indices into the row-major image.
    pub range: Range<usize>,
    /// Whether `dst`'s part lies in front of `src`'s for this view.
    pub dst_in_front: bool,
}

/// How partial images are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    /// Binary-tree reduction over neighbouring parts in visibility order;
    /// the whole image travels, the final image ends on the nearest part's
    /// rank. `ceil(log2 N)` rounds.
    #[default]
    Tree,
    /// Binary swap: each rank composites a halving region of the image per
    /// round, then the root gathers the regions. For N not a power of two
    /// the parts beyond the largest power of two P are first folded into
    /// their front neighbours.
    Swap,
}

/// The rounds of a compositing schedule and where the result ends up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    /// The ops, round by round; every op of a round reads the images as they
    /// were before the round (module doc).
    pub rounds: Vec<Vec<Op>>,
    /// Which rank holds which pixels of the final image afterwards
    /// (disjoint ranges covering the image).
    pub result: Vec<(usize, Range<usize>)>,
}

impl Schedule {
    /// The schedule for `pixels` pixels over ranks listed front to back in
    /// `order` (every rank exactly once).
    pub fn new(method: Method, order: &[usize], pixels: usize) -> Schedule {
        assert!(!order.is_empty(), "compositing needs at least one rank");
        match method {
            Method::Tree => tree(order, pixels),
            Method::Swap => swap(order, pixels),
        }
    }

    /// Runs the schedule on one image per rank (indexed by rank) held in
    /// this process; returns the final image.
    pub fn run_local(&self, mut images: Vec<Vec<RayResult>>) -> Vec<RayResult> {
        for round in &self.rounds {
            let incoming: Vec<Vec<RayResult>> =
                round.iter().map(|op| images[op.src][op.range.clone()].to_vec()).collect();
            for (op, data) in round.iter().zip(incoming) {
                composite_into(&mut images[op.dst][op.range.clone()], &data, op.dst_in_front);
            }
        }
        let pixels = self.result.iter().map(|(_, r)| r.end).max().unwrap_or(0);
        let mut out = vec![RayResult::default(); pixels];
        for (rank, r) in &self.result {
            out[r.clone()].copy_from_slice(&images[*rank][r.clone()]);
        }
        out
    }
}

/// Binary-tree reduction: in round s, the part at position `i` of the
/// visibility order (i a multiple of 2^(s+1)) takes the group that starts at
/// `i + 2^s` behind it. Neighbouring groups only, so the order is kept.
fn tree(order: &[usize], pixels: usize) -> Schedule {
    let n = order.len();
    let mut rounds = Vec::new();
    let mut stride = 1;
    while stride < n {
        let round = (0..n)
            .step_by(2 * stride)
            .filter(|&i| i + stride < n)
            .map(|i| Op { src: order[i + stride], dst: order[i], range: 0..pixels, dst_in_front: true })
            .collect();
        rounds.push(round);
        stride *= 2;
    }
    Schedule { rounds, result: vec![(order[0], 0..pixels)] }
}

/// Binary swap with a fold for the ranks beyond the largest power of two.
fn swap(order: &[usize], pixels: usize) -> Schedule {
    let n = order.len();
    let p = 1usize << (usize::BITS - 1 - n.leading_zeros());
    let extra = n - p;
    let mut rounds = Vec::new();
    // Fold: the first `extra` pairs of neighbours become one part each.
    if extra > 0 {
        rounds.push(
            (0..extra)
                .map(|j| Op { src: order[2 * j + 1], dst: order[2 * j], range: 0..pixels, dst_in_front: true })
                .collect(),
        );
    }
    let active: Vec<usize> = (0..extra).map(|j| order[2 * j]).chain(order[2 * extra..].iter().copied()).collect();
    debug_assert_eq!(active.len(), p);
    let mut region: Vec<Range<usize>> = vec![0..pixels; p];
    let mut bit = 1;
    while bit < p {
        let mut round = Vec::new();
        let mut next = region.clone();
        for i in 0..p {
            let j = i ^ bit;
            // Partners hold the same region; the one without `bit` keeps
            // the lower half. Its group lies in front of the partner's.
            let r = region[i].clone();
            let mid = r.start + (r.end - r.start) / 2;
            let (keep, give) = if i & bit == 0 { (r.start..mid, mid..r.end) } else { (mid..r.end, r.start..mid) };
            round.push(Op { src: active[i], dst: active[j], range: give, dst_in_front: j < i });
            next[i] = keep;
        }
        rounds.push(round);
        region = next;
        bit *= 2;
    }
    let result = (0..p).map(|i| (active[i], region[i].clone())).filter(|(_, r)| !r.is_empty()).collect();
    Schedule { rounds, result }
}

/// f64 values per pixel in a message.
pub const PIXEL_F64S: usize = 6;

/// Packs rays into f64s (bit-exact): rgb, τ, depth (NaN for none),
/// samples (exact below 2^53).
pub fn pack(rays: &[RayResult], out: &mut Vec<f64>) {
    out.clear();
    out.reserve(rays.len() * PIXEL_F64S);
    for r in rays {
        out.extend_from_slice(&[r.rgb[0], r.rgb[1], r.rgb[2], r.tau, r.depth_t.unwrap_or(f64::NAN), r.samples as f64]);
    }
}

/// The inverse of [`pack`].
pub fn unpack(data: &[f64]) -> Vec<RayResult> {
    data.chunks_exact(PIXEL_F64S)
        .map(|v| RayResult {
            rgb: [v[0], v[1], v[2]],
            tau: v[3],
            depth_t: (!v[4].is_nan()).then_some(v[4]),
            samples: v[5] as u64,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(rgb: f64, tau: f64, depth: Option<f64>) -> RayResult {
        RayResult { rgb: [rgb, 0.5 * rgb, 0.25 * rgb], tau, depth_t: depth, samples: 3 }
    }

    #[test]
    fn over_attenuates_the_back_and_adds_depths() {
        let f = ray(0.2, 0.7, None);
        let b = ray(0.6, 1.1, Some(4.0));
        let o = over(&f, &b);
        assert!((o.rgb[0] - (0.2 + (-0.7f64).exp() * 0.6)).abs() < 1e-15);
        assert_eq!(o.tau, 1.8);
        assert_eq!(o.samples, 6);
        assert_eq!(o.depth_t, Some(4.0));
        assert_eq!(over(&ray(0.1, 0.1, Some(1.0)), &b).depth_t, Some(1.0));
        // A clear part is the identity on either side, exactly.
        let clear = RayResult::default();
        assert_eq!(over(&clear, &b), b);
        assert_eq!(over(&f, &clear), f);
    }

    /// Synthetic layered "parts": part k emits and absorbs a little in
    /// every pixel; the exact answer is the serial fold front to back.
    fn parts(n: usize, pixels: usize) -> Vec<Vec<RayResult>> {
        (0..n)
            .map(|k| {
                (0..pixels)
                    .map(|p| ray(0.1 + 0.01 * ((k * 7 + p) % 5) as f64, 0.05 * ((k + 2 * p) % 4) as f64, None))
                    .collect()
            })
            .collect()
    }

    fn fold(parts: &[Vec<RayResult>]) -> Vec<RayResult> {
        let mut acc = vec![RayResult::default(); parts[0].len()];
        for p in parts {
            composite_into(&mut acc, p, true);
        }
        acc
    }

    #[test]
    fn schedules_composite_in_visibility_order_for_any_rank_count() {
        for method in [Method::Tree, Method::Swap] {
            for n in 1..=9 {
                for pixels in [1, 2, 7, 64] {
                    // Ranks in a shuffled visibility order.
                    let order: Vec<usize> = (0..n).map(|i| (i * 5 + 3) % n).collect();
                    let mut sorted = order.clone();
                    sorted.sort_unstable();
                    if sorted != (0..n).collect::<Vec<_>>() {
                        continue; // 5 not coprime with n
                    }
                    let by_position = parts(n, pixels);
                    let mut by_rank = vec![Vec::new(); n];
                    for (pos, &rank) in order.iter().enumerate() {
                        by_rank[rank] = by_position[pos].clone();
                    }
                    let s = Schedule::new(method, &order, pixels);
                    let mut covered = vec![0; pixels];
                    for (_, r) in &s.result {
                        r.clone().for_each(|p| covered[p] += 1);
                    }
                    assert!(covered.iter().all(|&c| c == 1), "{method:?} n={n}: result ranges {:?}", s.result);
                    for round in &s.rounds {
                        let mut dsts: Vec<usize> = round.iter().map(|o| o.dst).collect();
                        dsts.sort_unstable();
                        dsts.dedup();
                        assert_eq!(dsts.len(), round.len(), "{method:?} n={n}: a rank receives twice in a round");
                    }
                    let got = s.run_local(by_rank);
                    let want = fold(&by_position);
                    for (g, w) in got.iter().zip(&want) {
                        assert_eq!(g.samples, w.samples);
                        assert!((g.tau - w.tau).abs() <= 1e-12 * w.tau.max(1.0), "{method:?} n={n}");
                        for c in 0..3 {
                            assert!((g.rgb[c] - w.rgb[c]).abs() <= 1e-12 * w.rgb[c], "{method:?} n={n}: {g:?} {w:?}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn tree_rounds_are_logarithmic_and_swap_splits_the_image() {
        let s = Schedule::new(Method::Tree, &[0, 1, 2, 3, 4], 10);
        assert_eq!(s.rounds.len(), 3);
        assert_eq!(s.result, vec![(0, 0..10)]);
        let s = Schedule::new(Method::Swap, &[0, 1, 2, 3, 4], 8);
        // One fold round (ranks 0 and 1), then two swap rounds over 4.
        assert_eq!(s.rounds.len(), 3);
        assert_eq!(s.rounds[0], vec![Op { src: 1, dst: 0, range: 0..8, dst_in_front: true }]);
        let mut ranges: Vec<_> = s.result.iter().map(|(_, r)| r.len()).collect();
        ranges.sort_unstable();
        assert_eq!(ranges, vec![2, 2, 2, 2]);
    }

    #[test]
    fn packing_round_trips_bit_for_bit() {
        let rays = vec![ray(0.3, 1e-300, Some(-2.5)), ray(f64::MIN_POSITIVE, 7.0, None), RayResult::default()];
        let mut buf = Vec::new();
        pack(&rays, &mut buf);
        assert_eq!(buf.len(), rays.len() * PIXEL_F64S);
        assert_eq!(unpack(&buf), rays);
    }
}
