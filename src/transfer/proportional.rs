//! Runs of the table where emission is proportional to absorption: a
//! segment inside one is integrated in O(1), however many knots it crosses.
//!
//! Where `ε(s) = r κ(s)` for a constant colour ratio `r` — a Gaussian layer
//! (its emission and absorption are one profile times two constants), or
//! several of one colour, with zero between — the light of a segment
//! follows from its optical depth alone, whatever the value does along it:
//!
//! ```text
//! C = ∫ ε e^(−τ(t)) dt = r ∫ κ e^(−τ(t)) dt = r ∫₀^τ e^(−σ) dσ = r (1 − e^(−τ))
//! τ = Δ / (x_b − x_f) · ∫_{x_f}^{x_b} κ dx        (x linear along the segment)
//! ```
//!
//! and `∫κ dx` comes from running sums at the nodes plus the two part cells
//! at the ends (trapezoids: κ is linear in a cell). A narrow layer's table
//! has a knot at every node inside it, so the knot-to-knot walk costs one
//! piece per node the segment sweeps; this costs two lookups.
//!
//! A *run* is a maximal sequence of non-zero table cells whose nodes all
//! have `ε_c = r_c κ` within [`RATIO_TOLERANCE`] of one ratio `r` (zero
//! cells between them belong to the run too). Cells where κ = 0 but ε ≠ 0,
//! or whose ratio changes (overlapping layers of different colours, a
//! colormap), are in no run, and their segments take the walk. The light
//! of a segment in a run differs from the exact integral of the table by at
//! most that tolerance, relatively: the table's nodes are f32 roundings of
//! `r κ` and `κ`, so `ε / κ` wanders by a few units in the last place.

/// How far a node's `ε_c` may lie from `r_c κ`, relative to `ε_c`: eight
/// units in the last place of f32, above the rounding of a layer's nodes
/// (two roundings, and a third where `simplify` interpolates between knots).
pub const RATIO_TOLERANCE: f64 = 8.0 / 16_777_216.0;

/// No run (a cell id for "none at or beyond this cell").
const NONE: u32 = u32::MAX;

/// One run: its colour ratio (`None`: cells that are in no run) and the
/// nodes that bound its non-zero cells.
#[derive(Debug, Clone, Copy)]
struct Run {
    ratio: Option<[f64; 3]>,
    span: [u32; 2],
}

/// The table's proportional runs.
#[derive(Debug, Clone, Default)]
pub(super) struct Proportional {
    /// Per cell `j`: the run of the first non-zero cell at or above `j`
    /// (`up`), of the last one at or below `j` (`down`); [`NONE`] if none.
    up: Box<[u32]>,
    down: Box<[u32]>,
    runs: Box<[Run]>,
    /// Per node `p`: `∫κ dx` from the start of the run whose span `(start,
    /// end]` holds `p` (table units; zero outside every run).
    k: Box<[f64]>,
    /// Whether some run holds a knot strictly inside it (else no segment
    /// can gain, and callers need not ask).
    useful: bool,
}

/// A segment's light per unit of `1 − e^(−τ)` and its optical depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProportionalSegment {
    pub ratio: [f64; 3],
    pub tau: f64,
}

impl Proportional {
    /// The runs of a table of `nodes`; `is_knot(p)`: whether node `p` is a knot.
    pub(super) fn new(nodes: &[[f32; 4]], is_knot: impl Fn(usize) -> bool) -> Self {
        let n = nodes.len();
        let cells = n.saturating_sub(1);
        let zero = |p: usize| nodes[p] == [0.0; 4];
        // A node's ratio: Some(r) where κ > 0, None where ε = κ = 0 (any
        // ratio fits), Err where κ = 0 < ε (none does).
        let ratio_at = |p: usize| -> Result<Option<[f64; 3]>, ()> {
            let v = nodes[p].map(f64::from);
            if v[3] > 0.0 {
                Ok(Some([v[0] / v[3], v[1] / v[3], v[2] / v[3]]))
            } else if v[..3].iter().all(|&e| e == 0.0) {
                Ok(None)
            } else {
                Err(())
            }
        };
        let fits = |r: &[f64; 3], p: usize| {
            let v = nodes[p].map(f64::from);
            (0..3).all(|c| (v[c] - r[c] * v[3]).abs() <= RATIO_TOLERANCE * v[c].abs())
        };
        let mut runs: Vec<Run> = Vec::new();
        let mut cell_run = vec![NONE; cells];
        for (j, cell) in cell_run.iter_mut().enumerate() {
            if zero(j) && zero(j + 1) {
                continue;
            }
            // This cell's ratio, if its two nodes agree on one.
            let own = match (ratio_at(j), ratio_at(j + 1)) {
                (Ok(a), Ok(b)) => a.or(b).filter(|r| fits(r, j) && fits(r, j + 1)),
                _ => None,
            };
            // Runs only grow at the end: the last run is the last non-zero
            // cell's. Cells in no run share one (ratio-less) run too.
            let extends = match (runs.last().map(|r| r.ratio), own) {
                (Some(Some(r)), Some(_)) => fits(&r, j) && fits(&r, j + 1),
                (Some(None), None) => true,
                _ => false,
            };
            if !extends {
                runs.push(Run { ratio: own, span: [j as u32, j as u32 + 1] });
            }
            let id = runs.len() - 1;
            runs[id].span[1] = j as u32 + 1;
            *cell = id as u32;
        }
        let mut up = vec![NONE; cells];
        let mut next = NONE;
        for j in (0..cells).rev() {
            if cell_run[j] != NONE {
                next = cell_run[j];
            }
            up[j] = next;
        }
        let mut down = vec![NONE; cells];
        let mut prev = NONE;
        for j in 0..cells {
            if cell_run[j] != NONE {
                prev = cell_run[j];
            }
            down[j] = prev;
        }
        let mut k = vec![0.0f64; n];
        let mut useful = false;
        for r in runs.iter().filter(|r| r.ratio.is_some()) {
            let [a, b] = r.span.map(|p| p as usize);
            let mut sum = 0.0;
            for p in a + 1..=b {
                sum += 0.5 * (nodes[p - 1][3] as f64 + nodes[p][3] as f64);
                k[p] = sum;
            }
            useful |= (a + 1..b).any(&is_knot);
        }
        Proportional {
            up: up.into_boxed_slice(),
            down: down.into_boxed_slice(),
            runs: runs.into_boxed_slice(),
            k: k.into_boxed_slice(),
            useful,
        }
    }

    /// Whether any segment can be integrated here that the knot walk would
    /// cut in more than one piece.
    #[inline(always)]
    pub(super) fn useful(&self) -> bool {
        self.useful
    }

    /// The segment of length `dt` from table coordinate `xf` to `xb` (`xf ≠
    /// xb`, finite), if all the non-zero cells between them are in one run.
    #[inline]
    pub(super) fn segment(&self, nodes: &[[f32; 4]], xf: f64, xb: f64, dt: f64) -> Option<ProportionalSegment> {
        let cells = self.up.len();
        let last = cells as f64;
        let cell = |x: f64| (x as usize).min(cells - 1);
        let (lo, hi) = (xf.min(xb).max(0.0), xf.max(xb).min(last));
        if lo > hi {
            return None; // wholly outside the table
        }
        let id = self.up[cell(lo)];
        if id == NONE || id != self.down[cell(hi)] {
            return None;
        }
        let run = self.runs[id as usize];
        let ratio = run.ratio?;
        // Beyond the run's span the function is zero: clip to it.
        let (lo, hi) = (lo.max(run.span[0] as f64), hi.min(run.span[1] as f64));
        let kappa = |j: usize| nodes[j][3] as f64;
        let at = |x: f64, j: usize| kappa(j) + (x - j as f64) * (kappa(j + 1) - kappa(j));
        let integral = if lo >= hi {
            0.0
        } else {
            let (jl, jh) = (cell(lo), cell(hi));
            let (kl, kh) = (at(lo, jl), at(hi, jh));
            if jl == jh {
                (hi - lo) * 0.5 * (kl + kh)
            } else {
                (self.k[jh] - self.k[jl + 1])
                    + (jl as f64 + 1.0 - lo) * 0.5 * (kl + kappa(jl + 1))
                    + (hi - jh as f64) * 0.5 * (kappa(jh) + kh)
            }
        };
        Some(ProportionalSegment { ratio, tau: dt * integral / (xb - xf).abs() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian(n: usize, centre: f64, width: f64, rgb: [f64; 3], kappa: f64) -> impl Fn(usize) -> [f64; 4] {
        move |p| {
            let x = p as f64 / (n - 1) as f64;
            let g = (-(x - centre).powi(2) / (2.0 * width * width)).exp();
            let g = if g < 1.5e-8 { 0.0 } else { g };
            [rgb[0] * g, rgb[1] * g, rgb[2] * g, kappa * g]
        }
    }

    #[test]
    fn layers_of_one_colour_ratio_are_runs_and_overlaps_are_not() {
        let n = 400;
        let a = gaussian(n, 0.2, 0.01, [1.0, 0.5, 0.25], 2.0);
        let b = gaussian(n, 0.6, 0.01, [0.1, 0.2, 0.3], 4.0);
        let c = gaussian(n, 0.63, 0.01, [0.3, 0.2, 0.1], 1.0);
        let nodes: Vec<[f32; 4]> = (0..n)
            .map(|p| {
                let (a, b, c) = (a(p), b(p), c(p));
                std::array::from_fn(|k| (a[k] + b[k] + c[k]) as f32)
            })
            .collect();
        let p = Proportional::new(&nodes, |_| true);
        assert!(p.useful());
        let x = |s: f64| s * (n - 1) as f64;
        // Across layer a, from the zero gap below it into the gap above.
        let seg = p.segment(&nodes, x(0.1), x(0.35), 1.0).expect("layer a is one run");
        assert_eq!(seg.ratio.map(|r| (r * 1e6).round() / 1e6), [0.5, 0.25, 0.125]);
        // ∫κ over the layer: 2 · 0.01 · √(2π) in s, over a span of 0.25.
        let want = 2.0 * 0.01 * (2.0 * std::f64::consts::PI).sqrt() / 0.25;
        assert!((seg.tau - want).abs() < 1e-4 * want, "{} vs {want}", seg.tau);
        // From a's run into the overlap of b and c: no single run.
        assert!(p.segment(&nodes, x(0.2), x(0.62), 1.0).is_none());
        assert!(p.segment(&nodes, x(0.61), x(0.64), 1.0).is_none());
    }
}
