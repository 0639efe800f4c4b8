//! Where the transfer function is sharp, for the integrator's refinement of
//! curved segments (docs/rendering.md, "Refinement").
//!
//! The segment integrator is exact for the transfer function when the
//! scaled value varies linearly along a segment. The trilinear field does
//! not: within a cell it is a cubic along the ray. Where the transfer
//! function varies slowly that costs second order in the step, but across a
//! feature narrower than the value's change over a segment (a thin
//! isosurface-like layer in turbulent data) the linear model misjudges the
//! slope at the crossing, and the layer's brightness, which goes as
//! 1 / |ds/dt| there, is wrong at first order. So segments whose values come
//! near a narrow feature are measured for curvature and, where it matters,
//! cut into shorter ones.
//!
//! The *feature width* of a table cell is the inverse of the largest
//! relative slope there over the channels (each channel's slope divided by
//! that channel's maximum over the table): for a Gaussian layer of standard
//! deviation `w` it is at least 1.65 `w`. A cell is *sharp* when its width
//! is below [`SHARP_FRACTION`] of the range.

/// Cells with a feature width below this fraction of the range are sharp.
pub const SHARP_FRACTION: f64 = 1.0 / 50.0;

/// Spans of more cells than this take the table's narrowest width.
const LONG_SPAN: usize = 64;

/// Cells per entry of [`Sharpness::blocks`]: `1 << BLOCK_SHIFT`.
pub(super) const BLOCK_SHIFT: u32 = 4;
const BLOCK_CELLS: usize = 1 << BLOCK_SHIFT;

/// Per table cell feature widths, and where the sharp cells are.
#[derive(Clone, Default)]
pub(super) struct Sharpness {
    /// Feature width per cell, in table units (∞ where every channel is flat).
    width: Box<[f32]>,
    /// `spans[k][i]`: the narrowest width over cells `i .. i + 2^(k+1)`, for
    /// the spans up to [`LONG_SPAN`] cells `width_on` answers in two reads.
    spans: Box<[Box<[f32]>]>,
    /// `blocks[i]`: the narrowest width over cells `i·BLOCK_CELLS .. (i + 1)·BLOCK_CELLS`
    /// (the packet kernel's bound, [`Sharpness::width_on_blocks`]).
    blocks: Box<[f32]>,
    /// `prefix[j]`: the number of sharp cells before cell `j` (`cells + 1` entries).
    prefix: Box<[u32]>,
    /// The narrowest sharp cell's width, in table units (∞ when none is sharp).
    pub(super) narrowest: f64,
}

impl Sharpness {
    /// From the table's `n` nodes (table units: one per cell).
    pub(super) fn new(nodes: &[[f32; 4]]) -> Self {
        let cells = nodes.len().saturating_sub(1);
        let peak: [f32; 4] = nodes.iter().fold([0.0; 4], |m, v| std::array::from_fn(|c| m[c].max(v[c].abs())));
        let width: Box<[f32]> = nodes
            .windows(2)
            .map(|w| {
                let slope = (0..4)
                    .filter(|&c| peak[c] > 0.0)
                    .map(|c| (w[1][c] - w[0][c]).abs() / peak[c])
                    .fold(0.0f32, f32::max);
                1.0 / slope
            })
            .collect();
        let limit = (SHARP_FRACTION * cells as f64) as f32;
        let mut prefix = Vec::with_capacity(cells + 1);
        let mut count = 0u32;
        prefix.push(0);
        let mut narrowest = f64::INFINITY;
        for &w in width.iter() {
            if w < limit {
                count += 1;
                narrowest = narrowest.min(w as f64);
            }
            prefix.push(count);
        }
        let mut spans: Vec<Box<[f32]>> = Vec::new();
        let mut half: &[f32] = &width;
        for k in 0.. {
            let step = 1usize << k;
            if 2 * step > LONG_SPAN + 1 || half.len() <= step {
                break;
            }
            let next: Box<[f32]> = (0..half.len() - step).map(|i| half[i].min(half[i + step])).collect();
            spans.push(next);
            half = spans.last().expect("pushed");
        }
        let blocks = width.chunks(BLOCK_CELLS).map(|c| c.iter().fold(f32::INFINITY, |m, &w| m.min(w))).collect();
        Sharpness { width, spans: spans.into_boxed_slice(), blocks, prefix: prefix.into_boxed_slice(), narrowest }
    }

    /// The number of [`BLOCK_CELLS`]-cell blocks.
    pub(super) fn block_count(&self) -> usize {
        self.blocks.len()
    }

    /// A lower bound of [`width_on`](Self::width_on) over any cells of
    /// blocks `a ..= b` (`a ≤ b < block_count()`): their narrowest width
    /// when they are at most two, else the narrowest anywhere.
    #[inline(always)]
    pub(super) fn width_on_blocks(&self, a: usize, b: usize) -> f32 {
        if b - a > 1 {
            self.narrowest as f32
        } else {
            self.blocks[a].min(self.blocks[b])
        }
    }

    /// Whether any cell is sharp.
    #[inline(always)]
    pub(super) fn any(&self) -> bool {
        self.narrowest.is_finite()
    }

    /// The cells holding table coordinates `lo ..= hi` (clamped to the table).
    fn cells(&self, lo: f64, hi: f64) -> (usize, usize) {
        let last = self.width.len() - 1;
        let cell = |x: f64| (x.max(0.0) as usize).min(last);
        (cell(lo), cell(hi))
    }

    /// Whether a sharp cell lies in table coordinates `[lo, hi]`.
    #[inline]
    pub(super) fn touches(&self, lo: f64, hi: f64) -> bool {
        if hi < 0.0 || lo > self.width.len() as f64 {
            return false;
        }
        let (a, b) = self.cells(lo, hi);
        self.prefix[b + 1] > self.prefix[a]
    }

    /// The narrowest feature width over table coordinates `[lo, hi]`, in
    /// table units (the whole table's narrowest when the span is long).
    pub(super) fn width_on(&self, lo: f64, hi: f64) -> f64 {
        let (a, b) = self.cells(lo, hi);
        if b - a > LONG_SPAN {
            return self.narrowest;
        }
        let n = b - a + 1;
        if n == 1 {
            return self.width[a] as f64;
        }
        // Two overlapping power-of-two spans cover a ..= b: the minimum
        // over them is the minimum over the cells.
        let k = (usize::BITS - 1 - n.leading_zeros()) as usize; // 2^k <= n
        let t = &self.spans[k - 1];
        t[a].min(t[b + 1 - (1 << k)]) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn span_minima_are_the_minima_over_the_cells() {
        // Widths of every size, infinities among them, on tables shorter and
        // longer than the longest span.
        for n in [2usize, 3, 9, 64, 65, 66, 300] {
            let mut x = 0x9E37_79B9u64;
            let nodes: Vec<[f32; 4]> = (0..n)
                .map(|i| {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    let v = if i % 7 == 3 { 0.0 } else { (x >> 40) as f32 / (1u64 << 24) as f32 };
                    [v, 0.5 * v, 0.0, v]
                })
                .collect();
            let s = Sharpness::new(&nodes);
            let cells = s.width.len();
            for a in 0..cells {
                for b in a..cells.min(a + LONG_SPAN + 1) {
                    let want = s.width[a..=b].iter().fold(f64::INFINITY, |m, &w| m.min(w as f64));
                    let got = s.width_on(a as f64 + 0.5, b as f64 + 0.25);
                    assert!(got == want || (got.is_infinite() && want.is_infinite()), "n {n}, cells {a}..={b}");
                }
            }
        }
    }

    #[test]
    fn a_narrow_gaussian_is_sharp_and_a_ramp_is_not() {
        let n = 1001;
        // A Gaussian of σ = 5 cells (1/200 of the range) on a zero background.
        let gauss: Vec<[f32; 4]> = (0..n)
            .map(|i| {
                let g = (-((i as f64 - 500.0) / 5.0).powi(2) / 2.0).exp() as f32;
                [g, g, g, g]
            })
            .collect();
        let s = Sharpness::new(&gauss);
        assert!(s.any());
        // Width ≥ 1.65 σ: the steepest relative slope of a Gaussian is e^(−1/2) / σ
        // (a cell's chord, 1/5 σ long, is a little less steep).
        let w = 5.0 / (-0.5f64).exp();
        assert!(s.narrowest >= w && s.narrowest < 1.02 * w, "{}", s.narrowest);
        assert!(s.touches(490.0, 492.0) && !s.touches(0.0, 400.0) && !s.touches(600.0, 1000.0));
        assert!(s.width_on(480.0, 520.0) < 9.0 && s.width_on(0.0, 50.0) > 1e3);
        // Long spans are not scanned: the narrowest anywhere.
        assert_eq!(s.width_on(0.0, 100.0), s.narrowest);
        // A ramp over the whole range: width = the range.
        let ramp: Vec<[f32; 4]> = (0..n).map(|i| [i as f32, 0.0, 0.0, 0.0]).collect();
        let r = Sharpness::new(&ramp);
        assert!(!r.any() && !r.touches(0.0, 1000.0));
    }
}
