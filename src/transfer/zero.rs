//! Where the transfer function is zero: the runs of zero table nodes, and
//! which one holds a value. The renderer marks the cells of a brick whose
//! vertex values all lie in one run (`VertexBox::dark_cells`), which rays
//! step over (`BrickRun::skip_dark_cells` in `render/integrate.rs`), and
//! passes over packets whose values stay inside one
//! (`BrickRun::dark_margin`; docs/rendering.md, "Empty space").
//!
//! A narrow layer maps all but a sliver of the values near it to nothing,
//! yet the blocks its shell passes through are not empty: their values
//! span the layer. Most segments there carry exactly no light (95 % on the
//! Gaussian GDF's narrow layers).

/// Per table cell, the zero run that holds it.
#[derive(Clone, Default)]
pub(super) struct ZeroRuns {
    /// `runs[j]`: for a cell whose two nodes are zero, the table
    /// coordinates `[a, b]` of the longest stretch of zero nodes around it
    /// (`a = −∞` when it reaches the range's low end, below which values
    /// map to nothing too; `b = +∞` at the high end); NaN for other cells.
    runs: Box<[[f64; 2]]>,
    /// Values below the range map to nothing up to this table coordinate
    /// (0, or the end of a zero run from the first node).
    below: f64,
    /// Values above the range map to nothing from this table coordinate.
    above: f64,
    /// `zero_before[j]`: how many of cells `0 .. j` are in a zero run.
    zero_before: Box<[u32]>,
}

impl ZeroRuns {
    /// From the table's `n` nodes.
    pub(super) fn new(nodes: &[[f32; 4]]) -> Self {
        let last = nodes.len().saturating_sub(1);
        let zero = |j: usize| nodes[j] == [0.0; 4];
        let mut runs = vec![[f64::NAN; 2]; last];
        let mut j = 0;
        while j < last {
            if !(zero(j) && zero(j + 1)) {
                j += 1;
                continue;
            }
            // Cells j .. end (exclusive) have zero nodes at both ends.
            let mut end = j + 1;
            while end < last && zero(end + 1) {
                end += 1;
            }
            let a = if j == 0 { f64::NEG_INFINITY } else { j as f64 };
            let b = if end == last { f64::INFINITY } else { end as f64 };
            runs[j..end].fill([a, b]);
            j = end;
        }
        let below = match runs.first() {
            Some(r) if r[0] == f64::NEG_INFINITY => r[1],
            _ => 0.0,
        };
        let above = match runs.last() {
            Some(r) if r[1] == f64::INFINITY => r[0],
            _ => last as f64,
        };
        let mut zero_before = Vec::with_capacity(last + 1);
        zero_before.push(0);
        for r in &runs {
            zero_before.push(zero_before[zero_before.len() - 1] + !r[0].is_nan() as u32);
        }
        ZeroRuns { runs: runs.into_boxed_slice(), below, above, zero_before: zero_before.into_boxed_slice() }
    }

    /// Whether a zero run (or the outside of the range) meets table
    /// coordinates `[lo, hi]`.
    pub(super) fn any_in(&self, lo: f64, hi: f64) -> bool {
        let cells = self.runs.len();
        if lo < 0.0 || hi > cells as f64 {
            return true;
        }
        let cell = |x: f64| (x as usize).min(cells.saturating_sub(1));
        cells > 0 && self.zero_before[cell(hi) + 1] > self.zero_before[cell(lo)]
    }

    /// The zero run (or the outside of the range) that holds table
    /// coordinate `x`, as `[a, b]`: every coordinate in it maps to nothing
    /// (`a = −∞` below the range, `b = ∞` above it). `None` where `x` is
    /// in none, or is NaN.
    #[inline]
    pub(super) fn span(&self, x: f64) -> Option<[f64; 2]> {
        if x < 0.0 {
            return Some([f64::NEG_INFINITY, self.below]);
        }
        let last = self.runs.len() as f64;
        if x > last {
            return Some([self.above, f64::INFINITY]);
        }
        if x.is_nan() || self.runs.is_empty() {
            return None;
        }
        let r = self.runs[(x as usize).min(self.runs.len() - 1)];
        (!r[0].is_nan()).then_some(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_coordinate_gets_the_run_of_zero_nodes_that_holds_it() {
        // Nodes: zero, zero, one, zero, zero, zero, one, zero (8 nodes, 7 cells).
        let v = |x: f32| [x, 0.0, 0.0, 0.0];
        let nodes: Vec<[f32; 4]> = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0].map(v).to_vec();
        let z = ZeroRuns::new(&nodes);
        // By brute force: the interpolated table is zero on [-∞, 1],
        // [3, 5] and [7, ∞] (the open cells around nodes 2 and 6 are not).
        let runs = [[f64::NEG_INFINITY, 1.0], [3.0, 5.0], [7.0, f64::INFINITY]];
        for k in -40..=120 {
            let x = k as f64 / 10.0 + 0.013;
            let want = runs.iter().copied().find(|r| r[0] <= x && x <= r[1]);
            assert_eq!(z.span(x), want, "x {x}");
        }
        assert_eq!(z.span(f64::NAN), None);
        assert_eq!(z.span(0.5), Some([f64::NEG_INFINITY, 1.0]));
        assert_eq!(z.span(-2.0), Some([f64::NEG_INFINITY, 1.0]));
        assert_eq!(z.span(3.5), Some([3.0, 5.0]));
        assert_eq!(z.span(7.5), Some([7.0, f64::INFINITY]));
        assert_eq!(z.span(2.5), None);
        assert!(z.any_in(0.2, 0.4) && z.any_in(1.5, 3.5) && !z.any_in(1.5, 2.9) && !z.any_in(5.1, 6.9));
        assert!(z.any_in(-1.0, -0.5) && z.any_in(6.5, 7.5));
        // A table zero everywhere is one run; one nowhere zero has only
        // the outside of its range.
        let all = ZeroRuns::new(&[[0.0; 4]; 5]);
        assert_eq!(all.span(2.5), Some([f64::NEG_INFINITY, f64::INFINITY]));
        assert_eq!(all.span(-3.0), Some([f64::NEG_INFINITY, f64::INFINITY]));
        let none = ZeroRuns::new(&[[1.0, 0.0, 0.0, 0.0]; 5]);
        assert_eq!(none.span(2.5), None);
        assert_eq!(none.span(-3.0), Some([f64::NEG_INFINITY, 0.0]));
        assert_eq!(none.span(4.5), Some([4.0, f64::INFINITY]));
    }
}
