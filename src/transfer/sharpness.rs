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

/// Per table cell feature widths, and where the sharp cells are.
#[derive(Clone, Default)]
pub(super) struct Sharpness {
    /// Feature width per cell, in table units (∞ where every channel is flat).
    width: Box<[f32]>,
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
        Sharpness { width, prefix: prefix.into_boxed_slice(), narrowest }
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
        if b - a > 64 {
            return self.narrowest;
        }
        self.width[a..=b].iter().fold(f64::INFINITY, |m, &w| m.min(w as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
