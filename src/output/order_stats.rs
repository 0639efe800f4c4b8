//! Exact percentiles of a frame's pixels without a copy of the frame.
//!
//! The normalisation statistics take percentiles of every pixel's
//! luminance and alpha. Selecting them in a copy held 12 bytes per pixel,
//! 1.6 GB for an 8K stereo pair, which was the frame's peak memory. Here
//! the values are recomputed from the pixels in a few passes instead
//! (radix selection): each value maps to a 64-bit key whose unsigned order
//! is `total_cmp`'s, a pass counts the keys in buckets of their next bits
//! (20, then 16) below the part already known, and each wanted rank keeps
//! the bucket it falls in. Four passes at most fix every key; a bucket
//! small enough is gathered and selected in memory instead, so two passes
//! usually do. The results are the order statistics themselves, equal to
//! those of sorting the values.

use rayon::prelude::*;

use super::Image;

/// A value with a total order by its key: the key's unsigned order is
/// `total_cmp`'s, and the value is recovered from it.
pub trait Keyed: Copy + Send + Sync {
    /// The ordering key.
    fn key(self) -> u64;
    /// The value of a key.
    fn from_key(k: u64) -> Self;
}

impl Keyed for f64 {
    fn key(self) -> u64 {
        let b = self.to_bits();
        if b >> 63 == 1 {
            !b
        } else {
            b | 1 << 63
        }
    }
    fn from_key(k: u64) -> f64 {
        f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
    }
}

impl Keyed for f32 {
    fn key(self) -> u64 {
        let b = self.to_bits();
        (if b >> 31 == 1 { !b } else { b | 1 << 31 } as u64) << 32
    }
    fn from_key(k: u64) -> f32 {
        let k = (k >> 32) as u32;
        f32::from_bits(if k >> 31 == 1 { k & !(1 << 31) } else { !k })
    }
}

/// Pixels per parallel piece of a pass.
const CHUNK: usize = 1 << 16;

/// Parallel shares of a pass, at most (each holds its own histogram).
const MAX_SHARES: usize = 4;

/// A bucket of at most this many values is gathered and selected in
/// memory (at most 16 MB per wanted rank); the tests' few keep the deeper
/// passes in use.
const GATHER: usize = if cfg!(test) { 64 } else { 1 << 21 };

/// A wanted rank on its way down: the top `bits` bits of its key are
/// `prefix`, and it is the `rank`-th (from 0) of the keys sharing them.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Search {
    prefix: u64,
    bits: u32,
    rank: usize,
}

impl Search {
    fn holds(&self, key: u64) -> bool {
        self.bits == 0 || key >> (64 - self.bits) == self.prefix
    }
    /// Bits the next pass takes: 20 first (a sign, 11 exponent bits and 8
    /// of the mantissa of an f64: values within an octave spread over 256
    /// buckets, few enough each to gather), then 16 at a time.
    fn width(&self) -> u32 {
        if self.bits == 0 {
            20
        } else {
            16.min(64 - self.bits)
        }
    }
    fn bucket(&self, key: u64) -> usize {
        (key >> (64 - self.bits - self.width()) & ((1 << self.width()) - 1)) as usize
    }
    fn same_prefix(&self, o: &Search) -> bool {
        (self.prefix, self.bits) == (o.prefix, o.bits)
    }
}

/// The pixels' values as keys: `fold` over pieces of the pixels in
/// parallel from `init()`, the pieces' results combined by `reduce`.
fn fold_keys<T: Keyed, A: Send>(
    views: &[&Image],
    value: &(impl Fn(&[f32; 4]) -> Option<T> + Sync),
    init: impl Fn() -> A + Sync + Send,
    add: impl Fn(&mut A, u64) + Sync + Send,
    reduce: impl Fn(A, A) -> A + Sync + Send,
) -> A {
    // A few shares, one accumulator each: a histogram is megabytes, and a
    // pass is bound by memory, not by cores.
    let pieces: Vec<&[[f32; 4]]> = views.iter().flat_map(|v| v.rgba.chunks(CHUNK)).collect();
    let share = pieces.len().div_ceil(rayon::current_num_threads().min(MAX_SHARES)).max(1);
    let fold = |part: &[&[[f32; 4]]]| {
        let mut acc = init();
        for p in part.iter().flat_map(|px| px.iter()) {
            if let Some(x) = value(p) {
                add(&mut acc, x.key());
            }
        }
        acc
    };
    if pieces.is_empty() {
        return init();
    }
    pieces.par_chunks(share).map(fold).reduce_with(reduce).expect("a share")
}

/// One pass's counts: per search of `probes` (all at the same depth), the
/// count of its keys in each bucket of their next bits (`probes.len()`
/// histograms of `1 << width` buckets, end to end), and its least and
/// greatest key (equal: the search is over, its keys are one value).
struct Pass {
    counts: Vec<usize>,
    spans: Vec<[u64; 2]>,
}

fn histograms<T: Keyed>(views: &[&Image], value: &(impl Fn(&[f32; 4]) -> Option<T> + Sync), probes: &[Search]) -> Pass {
    let w = probes[0].width();
    fold_keys(
        views,
        value,
        || Pass { counts: vec![0usize; probes.len() << w], spans: vec![[u64::MAX, 0]; probes.len()] },
        |p, k| {
            for (g, s) in probes.iter().enumerate() {
                if s.holds(k) {
                    p.counts[g << w | s.bucket(k)] += 1;
                    let span = &mut p.spans[g];
                    *span = [span[0].min(k), span[1].max(k)];
                }
            }
        },
        |mut a, b| {
            a.counts.iter_mut().zip(b.counts).for_each(|(x, y)| *x += y);
            a.spans.iter_mut().zip(b.spans).for_each(|(x, y)| *x = [x[0].min(y[0]), x[1].max(y[1])]);
            a
        },
    )
}

/// How many of the values `value` gives the pixels of `views` there are,
/// `n`, and the `ranks_of(n)`-th of them (from 0, in `total_cmp` order;
/// each below `n`).
pub fn order_statistics<T: Keyed>(
    views: &[&Image],
    value: impl Fn(&[f32; 4]) -> Option<T> + Sync,
    ranks_of: impl FnOnce(usize) -> Vec<usize>,
) -> (usize, Vec<T>) {
    // A small frame (a pre-pass's) is gathered whole and selected: a
    // histogram pass would cost more than its pixels.
    if views.iter().map(|v| v.rgba.len()).sum::<usize>() <= GATHER {
        let mut keys = fold_keys(
            views,
            &value,
            Vec::new,
            |k: &mut Vec<u64>, x| k.push(x),
            |mut a, b| {
                a.extend(b);
                a
            },
        );
        let n = keys.len();
        let ranks = ranks_of(n);
        assert!(ranks.iter().all(|&r| r < n), "ranks below the {n} values");
        let found = ranks.iter().map(|&r| T::from_key(*keys.select_nth_unstable(r).1)).collect();
        return (n, found);
    }
    let mut open = vec![Search { prefix: 0, bits: 0, rank: 0 }];
    let mut pass = histograms(views, &value, &open);
    let n = pass.counts.iter().sum();
    let ranks = ranks_of(n);
    assert!(ranks.iter().all(|&r| r < n), "ranks below the {n} values");
    let mut searches: Vec<Search> = ranks.iter().map(|&rank| Search { prefix: 0, bits: 0, rank }).collect();
    let mut found: Vec<Option<u64>> = vec![None; ranks.len()];
    loop {
        // Each open rank steps into the bucket of `pass` it falls in.
        let mut small: Vec<Search> = Vec::new();
        for (s, f) in searches.iter_mut().zip(&mut found).filter(|(_, f)| f.is_none()) {
            let w = s.width();
            let g = open.iter().position(|o| o.same_prefix(s)).expect("an open prefix");
            let [lo, hi] = pass.spans[g];
            if lo == hi {
                *f = Some(lo);
                continue;
            }
            let h = &pass.counts[g << w..][..1 << w];
            let mut below = 0;
            let b = h
                .iter()
                .position(|&c| {
                    below += c;
                    below > s.rank
                })
                .expect("the rank is among the prefix's keys");
            s.rank -= below - h[b];
            s.prefix = s.prefix << w | b as u64;
            s.bits += w;
            if s.bits == 64 {
                *f = Some(s.prefix);
            } else if h[b] <= GATHER {
                small.push(Search { rank: 0, ..*s });
            }
        }
        // Small buckets: their keys gathered and selected.
        small.sort_unstable();
        small.dedup();
        if !small.is_empty() {
            let got = fold_keys(
                views,
                &value,
                || vec![Vec::new(); small.len()],
                |got: &mut Vec<Vec<u64>>, k| {
                    for (g, s) in small.iter().enumerate() {
                        if s.holds(k) {
                            got[g].push(k);
                        }
                    }
                },
                |mut a, b| {
                    a.iter_mut().zip(b).for_each(|(x, y)| x.extend(y));
                    a
                },
            );
            for (s, mut keys) in small.iter().zip(got) {
                for (t, f) in searches.iter().zip(&mut found).filter(|(t, f)| f.is_none() && t.same_prefix(s)) {
                    *f = Some(*keys.select_nth_unstable(t.rank).1);
                }
            }
        }
        if found.iter().all(Option::is_some) {
            break;
        }
        // Another pass for the large buckets, one histogram per prefix.
        open =
            searches.iter().zip(&found).filter(|(_, f)| f.is_none()).map(|(s, _)| Search { rank: 0, ..*s }).collect();
        open.sort_unstable();
        open.dedup();
        pass = histograms(views, &value, &open);
    }
    (n, found.into_iter().map(|k| T::from_key(k.expect("every rank found"))).collect())
}

/// The `qs`-th percentiles (0..100) of the values `value` gives the pixels
/// of `views`, each by linear interpolation between the two order
/// statistics around it, as of the sorted values; 0 where there are none.
pub fn percentiles<T: Keyed + Into<f64>, const N: usize>(
    views: &[&Image],
    value: impl Fn(&[f32; 4]) -> Option<T> + Sync,
    qs: [f64; N],
) -> [f64; N] {
    let mut at = [(0.0, 0usize); N];
    let (n, v) = order_statistics::<T>(views, value, |n| {
        if n == 0 {
            return Vec::new();
        }
        let last = (n - 1) as f64;
        for (a, q) in at.iter_mut().zip(qs) {
            let x = q / 100.0 * last;
            *a = (x, x.floor() as usize);
        }
        at.iter().flat_map(|&(_, i)| [i, (i + 1).min(n - 1)]).collect()
    });
    let mut out = [0.0; N];
    if n > 0 {
        for (k, (o, &(x, i))) in out.iter_mut().zip(&at).enumerate() {
            let (lo, hi): (f64, f64) = (v[2 * k].into(), v[2 * k + 1].into());
            *o = lo + (hi - lo) * (x - i as f64);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_order_as_total_cmp_and_invert() {
        let xs = [f64::NEG_INFINITY, -1e300, -1.0, -5e-324, -0.0, 0.0, 5e-324, 1.0, 1e300, f64::INFINITY, f64::NAN];
        for w in xs.windows(2) {
            assert!(w[0].key() < w[1].key(), "{} < {}", w[0], w[1]);
            assert_eq!(f32::from_key((w[0] as f32).key()).to_bits(), (w[0] as f32).to_bits());
        }
        for x in xs.into_iter().chain([-f64::NAN]) {
            assert_eq!(f64::from_key(x.key()).to_bits(), x.to_bits());
        }
        assert!((-f64::NAN).key() < f64::NEG_INFINITY.key());
    }

    /// The `q`-th percentile of `v`, from a sort (0 for none).
    fn sorted_percentile(v: &[f64], q: f64) -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let x = q / 100.0 * (s.len() - 1) as f64;
        let i = x.floor() as usize;
        let j = (i + 1).min(s.len() - 1);
        s[i] + (s[j] - s[i]) * (x - i as f64)
    }

    #[test]
    fn percentiles_are_those_of_the_sorted_values() {
        // Pseudo-random values with many repeats (a render's dark pixels),
        // some negative, in up to three views of odd sizes; buckets above
        // the (test-sized) gathering limit take every pass to the last.
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64
        };
        for n in [1usize, 2, 3, 10, 999, 4096, 70_001] {
            let mut img = Image::new(n, 1);
            for p in img.rgba.iter_mut() {
                let v = if next() < 0.3 { 0.0 } else { (next() * 8.0).floor() / 4.0 + next() - 0.5 };
                let a = (next() * 4.0).floor() / 3.0;
                *p = [v as f32, 0.0, 0.0, a as f32];
            }
            let mut part = Image::new(n / 3, 1);
            part.rgba.copy_from_slice(&img.rgba[..n / 3]);
            let views: Vec<&Image> = if n > 3 { vec![&img, &part, &img] } else { vec![&img] };
            let all: Vec<[f32; 4]> = views.iter().flat_map(|v| v.rgba.iter().copied()).collect();
            let red: Vec<f64> = all.iter().map(|p| p[0] as f64).collect();
            let alpha: Vec<f64> = all.iter().map(|p| p[3] as f64).collect();
            let lit: Vec<f64> = red.iter().copied().filter(|&v| v > 0.0).collect();
            let qs = [0.0, 1.0, 50.0, 50.0, 99.0, 99.5, 99.9, 100.0];
            let got = percentiles(&views, |p| Some(p[0] as f64), qs);
            let got_alpha = percentiles(&views, |p| Some(p[3]), qs);
            let got_lit = percentiles(&views, |p| Some(p[0] as f64).filter(|&v| v > 0.0), qs);
            for (k, q) in qs.into_iter().enumerate() {
                assert_eq!(got[k], sorted_percentile(&red, q), "n = {n}, q = {q}");
                assert_eq!(got_alpha[k], sorted_percentile(&alpha, q), "alpha, n = {n}, q = {q}");
                assert_eq!(got_lit[k], sorted_percentile(&lit, q), "lit, n = {n}, q = {q}");
                assert_eq!(percentiles(&views, |p| Some(p[0] as f64), [q])[0], got[k], "n = {n}, q = {q} alone");
            }
        }
        // Keys that share their top 52 bits (f64 one ulp apart), more of
        // them than the gathering limit: the passes go down to the last bit.
        let mut img = Image::new(5000, 1);
        for (i, p) in img.rgba.iter_mut().enumerate() {
            p[0] = ((i * 7919) % 3000) as f32;
        }
        let ulps = |p: &[f32; 4]| Some(f64::from_bits(1f64.to_bits() + p[0] as u64));
        let all: Vec<f64> = img.rgba.iter().map(|p| ulps(p).unwrap()).collect();
        let qs = [0.0, 10.0, 50.0, 99.9, 100.0];
        let got = percentiles(&[&img], ulps, qs);
        for (k, q) in qs.into_iter().enumerate() {
            assert_eq!(got[k], sorted_percentile(&all, q), "ulps, q = {q}");
        }
        // None at all: zeros.
        let dark = Image::new(4, 4);
        assert_eq!(percentiles(&[&dark], |p| Some(p[0]).filter(|&v| v > 0.0), [50.0, 99.0]), [0.0, 0.0]);
    }
}
