//! Berger–Rigoutsos clustering (Berger & Rigoutsos 1991, IEEE Trans. Systems,
//! Man and Cybernetics 21, 1278): covers the flagged cells of a region with
//! boxes, as AMR codes do when they place the patches of the next level.
//!
//! A candidate box is first shrunk to the bounding box of its flags. It is
//! accepted when at least `efficiency` of its cells are flagged, it contains
//! no forbidden cell (one outside the proper-nesting region) and no side is
//! longer than `max_width`. Otherwise it is cut in two along one plane, chosen
//! from the *signatures* (flagged cells per plane, along each axis):
//! 1. a **hole** (a plane with no flag), the one nearest the box's middle;
//! 2. else the strongest **inflection point** of a signature (where its
//!    discrete second derivative changes sign, the largest jump of it): the
//!    edge of a cluster;
//! 3. else the middle of the longest side.
//!
//! Cuts leave at least `min_width` cells on each side when the box allows it.
//! The result depends only on the flags (no hashing, no thread scheduling):
//! boxes come out in depth-first order, lower half first.

use super::IndexBox;

/// Knobs of the clustering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterParams {
    /// Smallest accepted fraction of flagged cells in a box (0..=1).
    pub efficiency: f64,
    /// Preferred smallest side of a box, in cells.
    pub min_width: i64,
    /// Largest side of a box, in cells.
    pub max_width: i64,
}

/// Flags on a region of one level: `flag` marks cells to cover, `allowed`
/// the cells a box may contain (both C order over `region`, x slowest).
/// A flagged cell must be allowed.
#[derive(Debug, Clone)]
pub struct Flags {
    /// The region flagged, in the level's index space.
    pub region: IndexBox,
    /// Per cell of `region`: cover it.
    pub flag: Vec<bool>,
    /// Per cell of `region`: a box may contain it (proper nesting).
    pub allowed: Vec<bool>,
}

impl Flags {
    /// The number of flagged cells.
    pub fn count(&self) -> usize {
        self.flag.iter().filter(|&&f| f).count()
    }
}

/// Per-plane flag counts of `b` along each axis, and its forbidden cells.
struct Signatures {
    sig: [Vec<u32>; 3],
    flagged: u64,
    forbidden: u64,
}

fn signatures(f: &Flags, b: &IndexBox) -> Signatures {
    let mut sig = [0, 1, 2].map(|a| vec![0u32; b.dims[a] as usize]);
    let (mut flagged, mut forbidden) = (0u64, 0u64);
    let hi = b.hi();
    for i in b.lo[0]..hi[0] {
        for j in b.lo[1]..hi[1] {
            let row = f.region.offset([i, j, b.lo[2]]);
            for (k, o) in (b.lo[2]..hi[2]).zip(row..) {
                if f.flag[o] {
                    sig[0][(i - b.lo[0]) as usize] += 1;
                    sig[1][(j - b.lo[1]) as usize] += 1;
                    sig[2][(k - b.lo[2]) as usize] += 1;
                    flagged += 1;
                }
                if !f.allowed[o] {
                    forbidden += 1;
                }
            }
        }
    }
    Signatures { sig, flagged, forbidden }
}

/// The bounding box of the flags of `b`, from its signatures.
fn shrink(b: &IndexBox, s: &Signatures) -> IndexBox {
    let mut lo = b.lo;
    let mut dims = b.dims;
    for a in 0..3 {
        let first = s.sig[a].iter().position(|&v| v > 0).unwrap_or(0) as i64;
        let last = s.sig[a].iter().rposition(|&v| v > 0).unwrap_or(0) as i64;
        lo[a] += first;
        dims[a] = last - first + 1;
    }
    IndexBox::new(lo, dims)
}

/// Where to cut `b` (axis, first index of the upper part, absolute).
fn choose_cut(b: &IndexBox, s: &Signatures, min_width: i64) -> (usize, i64) {
    let fits = |a: usize, c: i64| c - b.lo[a] >= min_width && b.hi()[a] - c >= min_width;
    // 1. Holes, nearest the middle (relative to the side's length).
    let mut best: Option<(f64, usize, i64)> = None;
    for a in 0..3 {
        let n = b.dims[a];
        for (i, &v) in s.sig[a].iter().enumerate() {
            let c = b.lo[a] + i as i64;
            if v == 0 && (fits(a, c) || fits(a, c + 1)) {
                let d = ((i as f64 + 0.5) / n as f64 - 0.5).abs();
                if best.is_none_or(|(bd, _, _)| d < bd) {
                    // Cut before the hole when that side fits, else after it.
                    best = Some((d, a, if fits(a, c) { c } else { c + 1 }));
                }
            }
        }
    }
    if let Some((_, a, c)) = best {
        return (a, c);
    }
    // 2. Inflection points: sign changes of the Laplacian, the strongest.
    let mut best: Option<(i64, f64, usize, i64)> = None;
    for a in 0..3 {
        let sig = &s.sig[a];
        let n = sig.len();
        if n < 4 {
            continue;
        }
        let lap: Vec<i64> = (1..n - 1).map(|i| sig[i - 1] as i64 - 2 * sig[i] as i64 + sig[i + 1] as i64).collect();
        for w in 0..lap.len() - 1 {
            let (l0, l1) = (lap[w], lap[w + 1]);
            if l0.signum() * l1.signum() < 0 {
                // lap[w] is at plane w + 1; the cut goes between planes w + 1 and w + 2.
                let c = b.lo[a] + w as i64 + 2;
                if !fits(a, c) {
                    continue;
                }
                let strength = (l1 - l0).abs();
                let d = ((c - b.lo[a]) as f64 / n as f64 - 0.5).abs();
                let better = match best {
                    None => true,
                    Some((bs, bd, _, _)) => strength > bs || (strength == bs && d < bd),
                };
                if better {
                    best = Some((strength, d, a, c));
                }
            }
        }
    }
    if let Some((_, _, a, c)) = best {
        return (a, c);
    }
    // 3. Bisect the longest side.
    let a = (0..3).max_by_key(|&a| (b.dims[a], std::cmp::Reverse(a))).unwrap();
    (a, b.lo[a] + b.dims[a] / 2)
}

/// Boxes covering every flagged cell of `f`, each inside `f.region`, made of
/// allowed cells only, none overlapping another.
pub fn cluster(f: &Flags, p: &ClusterParams) -> Vec<IndexBox> {
    assert_eq!(f.flag.len() as u64, f.region.cells());
    assert_eq!(f.allowed.len() as u64, f.region.cells());
    let mut out = Vec::new();
    let mut stack = vec![f.region];
    while let Some(b) = stack.pop() {
        let s = signatures(f, &b);
        if s.flagged == 0 {
            continue;
        }
        let t = shrink(&b, &s);
        let s = if t != b { signatures(f, &t) } else { s };
        let b = t;
        let efficient = s.flagged as f64 >= p.efficiency * b.cells() as f64;
        let small = b.dims.iter().all(|&d| d <= p.max_width);
        if s.forbidden == 0 && (efficient || b.dims.iter().all(|&d| d < 2 * p.min_width)) && small {
            out.push(b);
            continue;
        }
        // A box holding forbidden cells must be cut even below min_width
        // (every flagged cell is allowed, so single cells always pass).
        let min_width = if s.forbidden > 0 && b.dims.iter().all(|&d| d < 2 * p.min_width) { 1 } else { p.min_width };
        let (a, c) = choose_cut(&b, &s, min_width.max(1));
        let (mut lo_box, mut hi_box) = (b, b);
        lo_box.dims[a] = c - b.lo[a];
        hi_box.lo[a] = c;
        hi_box.dims[a] = b.hi()[a] - c;
        debug_assert!(lo_box.dims[a] > 0 && hi_box.dims[a] > 0);
        // Lower half popped first.
        stack.push(hi_box);
        stack.push(lo_box);
    }
    debug_assert!(out.iter().all(|b| f.region.contains_box(b)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random mask: a few blobs and scattered cells.
    fn mask(region: IndexBox, seed: u64) -> Flags {
        let mut st = seed;
        let mut next = || {
            st = st.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = st;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as f64 / u64::MAX as f64
        };
        let centres: Vec<([f64; 3], f64)> = (0..5)
            .map(|_| {
                let c = [0, 1, 2].map(|a| region.lo[a] as f64 + next() * region.dims[a] as f64);
                (c, 1.5 + 4.0 * next())
            })
            .collect();
        let n = region.cells() as usize;
        let mut flag = vec![false; n];
        let mut allowed = vec![true; n];
        let hi = region.hi();
        for i in region.lo[0]..hi[0] {
            for j in region.lo[1]..hi[1] {
                for k in region.lo[2]..hi[2] {
                    let o = region.offset([i, j, k]);
                    // Forbid a slab corner of the region.
                    allowed[o] = !(i < region.lo[0] + 2 && j < region.lo[1] + 5);
                    let p = [i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5];
                    let blob = centres.iter().any(|(c, r)| (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>() < r * r);
                    flag[o] = allowed[o] && (blob || next() < 0.01);
                }
            }
        }
        Flags { region, flag, allowed }
    }

    fn check(f: &Flags, boxes: &[IndexBox], p: &ClusterParams) {
        let mut owner = vec![usize::MAX; f.flag.len()];
        for (n, b) in boxes.iter().enumerate() {
            assert!(f.region.contains_box(b), "box {b} outside {}", f.region);
            assert!(b.dims.iter().all(|&d| d >= 1 && d <= p.max_width), "box {b} too large");
            let hi = b.hi();
            for i in b.lo[0]..hi[0] {
                for j in b.lo[1]..hi[1] {
                    for k in b.lo[2]..hi[2] {
                        let o = f.region.offset([i, j, k]);
                        assert!(f.allowed[o], "box {b} holds forbidden cell {:?}", [i, j, k]);
                        assert_eq!(owner[o], usize::MAX, "boxes {} and {n} overlap", owner[o]);
                        owner[o] = n;
                    }
                }
            }
        }
        for (o, &fl) in f.flag.iter().enumerate() {
            assert!(!fl || owner[o] != usize::MAX, "flagged cell {o} not covered");
        }
    }

    #[test]
    fn covers_every_flag_without_overlap_or_forbidden_cells() {
        let p = ClusterParams { efficiency: 0.7, min_width: 2, max_width: 16 };
        for seed in 0..6 {
            let f = mask(IndexBox::new([3, -5, 7], [30, 21, 26]), seed);
            let boxes = cluster(&f, &p);
            check(&f, &boxes, &p);
            let covered: u64 = boxes.iter().map(|b| b.cells()).sum();
            let eff = f.count() as f64 / covered as f64;
            println!("seed {seed}: {} flags, {} boxes, efficiency {eff:.2}", f.count(), boxes.len());
            assert!(boxes.len() > 1);
            // Scattered single cells pull the overall efficiency down, but
            // the boxes must stay far tighter than the region.
            assert!(covered < f.region.cells() / 2, "{covered} of {}", f.region.cells());
            assert_eq!(boxes, cluster(&f, &p), "deterministic");
        }
    }

    #[test]
    fn splits_at_holes_and_inflections() {
        // Two separated slabs along x: one hole cut gives two exact boxes.
        let region = IndexBox::new([0; 3], [20, 6, 6]);
        let n = region.cells() as usize;
        let mut flag = vec![false; n];
        for i in (2..7).chain(11..18) {
            for j in 1..5 {
                for k in 0..6 {
                    flag[region.offset([i, j, k])] = true;
                }
            }
        }
        let f = Flags { region, flag, allowed: vec![true; n] };
        let p = ClusterParams { efficiency: 0.9, min_width: 2, max_width: 64 };
        let b = cluster(&f, &p);
        assert_eq!(b, vec![IndexBox::new([2, 1, 0], [5, 4, 6]), IndexBox::new([11, 1, 0], [7, 4, 6])]);
        // An L shape (no hole): the inflection cut separates the arms exactly.
        let region = IndexBox::new([0; 3], [16, 16, 4]);
        let n = region.cells() as usize;
        let mut flag = vec![false; n];
        for i in 0..16 {
            for j in 0..16 {
                if i < 4 || j < 4 {
                    for k in 0..4 {
                        flag[region.offset([i, j, k])] = true;
                    }
                }
            }
        }
        let f = Flags { region, flag, allowed: vec![true; n] };
        let b = cluster(&f, &p);
        check(&f, &b, &p);
        let covered: u64 = b.iter().map(|b| b.cells()).sum();
        assert_eq!(covered as usize, f.count(), "the L is covered exactly: {b:?}");
        assert_eq!(b.len(), 2, "{b:?}");
    }
}
