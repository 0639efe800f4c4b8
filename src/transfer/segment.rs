//! Exact integration of one ray segment through a piecewise-linear
//! transfer function (pre-integration).
//!
//! The integrator samples the scaled field `s` at both ends of a segment of
//! length Δ and lets it vary **linearly** in between. The transfer function
//! is the piecewise-linear interpolant of its table, and between two
//! consecutive *knots* (the table nodes where it bends, see
//! `TransferFunction::simplify`) it is linear. So along the segment, cut at
//! the points where `s` crosses a knot, emission ε(u) and absorption κ(u) are
//! linear in the distance `u` on every piece; this is the setting of
//! Moreland & Angel's partial pre-integration (2004), and the segment's
//! result is the composition, front to back, of its pieces:
//!
//! ```text
//! piece of length L, ε, κ linear from (ε_a, κ_a) to (ε_b, κ_b):
//!   τ(v) = L (κ_a v + (κ_b − κ_a) v²/2)            optical depth to v ∈ [0, 1]
//!   C    = L ∫₀¹ (ε_a + (ε_b − ε_a) v) e^(−τ(v)) dv  light leaving the piece
//!   T   ← T · e^(−τ(1)),   colour ← colour + T_before · C
//! ```
//!
//! `C` is the integral of a linear function times the exponential of a
//! quadratic. A piece whose optical depth `τ(1)` is at most
//! [`PIECE_TAU`] = 1/8 is integrated by 3-point Gauss–Legendre quadrature,
//! exact for polynomials of degree 5; its error, `f⁽⁶⁾/2 016 000` of the
//! integrand, is dominated by the 6th derivative of `e^(−βv²)` (about
//! `120 β³`), so below 2e-7 relative for |β| ≤ τ(1) ≤ 1/8. Thicker pieces
//! are halved until they are that thin, front half first, and the halving
//! stops once the ray's optical depth passes [`TAU_CUTOFF`] (what lies
//! behind is then below `e^−50` of what is in front). A piece with
//! constant ε, κ uses the closed form `C = ε (1 − e^(−κL)) / κ`. The result
//! is therefore exact for the model (linear `s` per segment, the tabulated
//! transfer function) to about 1e-7 relative, whatever the segment length,
//! the number of knots crossed, or κΔ — including κ = 0 and κΔ → ∞ — which
//! the unit tests check against a brute-force integration of 10⁵ steps
//! (worst of 300 random segments: 1.1e-7, mostly the brute force's own
//! error). A narrow layer that `s` sweeps through inside one segment is
//! integrated, not point-sampled: no moiré.
//!
//! **Thin segments in O(1).** A segment that crosses knots but has optical
//! depth τ ≤ [`SERIES_TAU`] is not walked piece by piece: with `s` linear in
//! `u` (λ = Δ / (s_b − s_f)) and `K(s) = ∫κ ds`,
//!
//! ```text
//! C = λ ∫ ε(s) e^(−λ (K(s) − K_f)) ds
//!   = λ ΔE − λ² (ΔM₁ − K_f ΔE) + λ³/2 (ΔM₂ − 2 K_f ΔM₁ + K_f² ΔE) + O(τ³/6)
//! ```
//!
//! with the cumulative integrals `E = ∫ε ds`, `M₁ = ∫ε K ds`, `M₂ = ∫ε K² ds`
//! tabulated at the nodes and evaluated exactly inside a table cell (they
//! are polynomials there), and `τ = λ (K_b − K_f)` exact. The truncation is
//! below τ³/6 ≤ 1.7e-7 relative; the cancellation in the brackets costs
//! about `1e-16 (λ K_f)²`, so the series is used only where `|λ K_f| ≤ 1e3`
//! (error below 1e-10). Without absorption it is exact (`C = λ ΔE`).
//!
//! **Proportional runs in O(1).** Where emission is proportional to
//! absorption (a Gaussian layer, `proportional.rs`) the light is `r (1 −
//! e^(−τ))` for any segment length and knot count; tried before the series.
//!
//! Long runs where the transfer function is zero (outside every Gaussian
//! layer, outside `[lo, hi]`) are single knot-to-knot pieces skipped
//! without work, so the cost per segment is one piece plus the pieces of
//! the non-zero structure `s` sweeps through.

// Per-channel loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

use super::TransferFunction;

/// Thickest piece integrated by one Gauss–Legendre rule (optical depth).
pub const PIECE_TAU: f64 = 0.125;
/// Optical depth beyond which nothing more of a ray is integrated.
pub const TAU_CUTOFF: f64 = 50.0;

/// Largest optical depth of a piece integrated by its third-order series
/// instead of Gauss–Legendre.
pub const THIN_PIECE_TAU: f64 = 1.0 / 32.0;
/// Largest optical depth of a segment integrated by the O(1) series.
pub const SERIES_TAU: f64 = 0.01;
/// The relative error of a curved segment's light that refinement aims at
/// ([`TransferFunction::subdivisions`]); with the half step of bricks that
/// refine (`render::bricks::SHARP_STEP_SCALE`), chosen from the study in
/// docs/performance.md: 8e-3 there renders narrow layers on turbulence with
/// half the largest error of 2e-3 at the full step, in 40 % fewer
/// instructions.
pub const REFINE_TOLERANCE: f64 = 8e-3;
/// The most pieces refinement cuts a segment into.
pub const MAX_SUBDIVISIONS: f64 = 16.0;

/// Cumulative integrals over `s` from the range's low end to a table node:
/// `E = ∫ε`, `K = ∫κ`, `M₁ = ∫ε K`, `M₂ = ∫ε K²`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Cumulative {
    e: [f64; 3],
    k: f64,
    m1: [f64; 3],
    m2: [f64; 3],
}

/// The cumulative integrals of node `j`'s cell, from node `j` (values
/// `cj`) to the fraction `f` of the cell, for a function linear on the cell
/// from `a` to `b` (cell width `h` in `s`).
#[inline(always)]
fn cumulative_in_cell(cj: &Cumulative, a: [f64; 4], b: [f64; 4], h: f64, f: f64) -> Cumulative {
    let (k0, dk) = (a[3], b[3] - a[3]);
    // K(g) = A + B g + C g² on the cell.
    let (ka, kb, kc) = (cj.k, h * k0, 0.5 * h * dk);
    let (f2, f3) = (f * f, f * f * f);
    let (f4, f5, f6) = (f3 * f, f3 * f2, f3 * f3);
    let mut out = Cumulative { k: ka + kb * f + kc * f2, ..Default::default() };
    for c in 0..3 {
        let (e0, de) = (a[c], b[c] - a[c]);
        out.e[c] = cj.e[c] + h * (e0 * f + 0.5 * de * f2);
        // ε K = e0 A + g (e0 B + de A) + g² (e0 C + de B) + g³ de C
        out.m1[c] = cj.m1[c]
            + h * (e0 * ka * f
                + (e0 * kb + de * ka) * f2 * 0.5
                + (e0 * kc + de * kb) * f3 * (1.0 / 3.0)
                + de * kc * f4 * 0.25);
        // K² = A² + 2AB g + (B² + 2AC) g² + 2BC g³ + C² g⁴
        let (q0, q1, q2, q3, q4) = (ka * ka, 2.0 * ka * kb, kb * kb + 2.0 * ka * kc, 2.0 * kb * kc, kc * kc);
        out.m2[c] = cj.m2[c]
            + h * (e0 * q0 * f
                + (e0 * q1 + de * q0) * f2 * 0.5
                + (e0 * q2 + de * q1) * f3 * (1.0 / 3.0)
                + (e0 * q3 + de * q2) * f4 * 0.25
                + (e0 * q4 + de * q3) * f5 * 0.2
                + de * q4 * f6 * (1.0 / 6.0));
    }
    out
}

/// The cumulative integrals at every node of a table of node spacing `h`.
pub(super) fn cumulative_table(table: &[[f32; 4]], h: f64) -> Box<[Cumulative]> {
    let mut out = Vec::with_capacity(table.len());
    let mut c = Cumulative::default();
    out.push(c);
    for w in table.windows(2) {
        c = cumulative_in_cell(&c, w[0].map(f64::from), w[1].map(f64::from), h, 1.0);
        out.push(c);
    }
    out.into_boxed_slice()
}

/// An emission linear in the scaled value, `ε_c(s) = a_c + b_c·s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearEmission {
    /// The emission at scaled value 0, per channel.
    pub a: [f64; 3],
    /// The emission's slope per unit of scaled value, per channel.
    pub b: [f64; 3],
}

/// A run of collinear knot pieces of an emission-only table.
#[derive(Debug, Clone, Copy)]
pub(super) struct EmissionRun {
    knots: [u32; 2],
    emission: LinearEmission,
}

/// One linear piece of an emission-only transfer function, between two
/// knots ([`TransferFunction::linear_piece_on`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmissionPiece {
    /// The emission on the piece.
    pub emission: LinearEmission,
    /// The knots (table nodes) that bound it.
    pub knots: [u32; 2],
    lo: f64,
    inv_step: f64,
}

impl EmissionPiece {
    /// Whether scaled value `s` lies in the piece (false for NaN), by the
    /// table coordinate the segment integrator uses.
    #[inline]
    pub fn holds(&self, s: f32) -> bool {
        let x = (s as f64 - self.lo) * self.inv_step;
        x >= self.knots[0] as f64 && x <= self.knots[1] as f64
    }
}

/// What a ray has gathered so far, front to back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Premultiplied colour that reaches the camera.
    pub rgb: [f64; 3],
    /// Optical depth from the camera.
    pub tau: f64,
    /// `e^(−tau)`, kept as a running product.
    pub trans: f64,
}

impl Default for Light {
    fn default() -> Self {
        Light { rgb: [0.0; 3], tau: 0.0, trans: 1.0 }
    }
}

/// A scaled value as the segment integrator uses it (see
/// [`TransferFunction::sample`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Table coordinate (NaN for a NaN value; outside `[0, last]` outside
    /// the range).
    x: f64,
    /// `(ε_r, ε_g, ε_b, κ)` there.
    v: [f64; 4],
}

/// 3-point Gauss–Legendre nodes and weights on [0, 1].
const GL_X: [f64; 3] = [0.5 - 0.387_298_334_620_741_7, 0.5, 0.5 + 0.387_298_334_620_741_7];
const GL_W: [f64; 3] = [5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0];

/// `e^(−x)` for `x ≥ 0`: a degree-7 Taylor polynomial below 1/8
/// (truncation below 2e-12 relative; no libm call), else `exp`.
#[inline(always)]
pub fn exp_neg(x: f64) -> f64 {
    if x < 0.125 {
        1.0 - x
            * (1.0
                - x * (0.5
                    - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0 - x * (1.0 / 720.0 - x * (1.0 / 5040.0)))))))
    } else {
        (-x).exp()
    }
}

/// The emission weight `(1 − e^(−κΔ)) / κ` of a constant segment and its
/// attenuation `e^(−κΔ)`, stable for κΔ → 0 and κΔ → ∞. Below κΔ = 1/16 the
/// weight comes from its Taylor series `Δ·(1 − x/2 + x²/6 − …)` and the
/// attenuation from `1 − κ·w` (exact algebra); above, one exponential.
#[inline(always)]
pub fn constant_segment(kappa: f64, delta: f64) -> (f64, f64) {
    let x = kappa * delta;
    if x < 0.0625 {
        let p = 1.0
            - x * (0.5
                - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0 - x * (1.0 / 720.0 - x * (1.0 / 5040.0))))));
        (delta * p, 1.0 - x * p)
    } else {
        let att = (-x).exp();
        ((1.0 - att) / kappa, att)
    }
}

/// Where on `[0, 1]` the optical depth `α v + β v²` of a piece reaches
/// `r ∈ [0, α + β]` (α ≥ 0, α + 2β ≥ 0: κ ≥ 0 at both ends), in the
/// cancellation-free form of the quadratic's root.
#[inline]
fn depth_root(alpha: f64, beta: f64, r: f64) -> f64 {
    let disc = (alpha * alpha + 4.0 * beta * r).max(0.0);
    let den = alpha + disc.sqrt();
    if den > 0.0 {
        (2.0 * r / den).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

impl TransferFunction {
    /// Integrates a segment of length `dt` along which the scaled value goes
    /// linearly from `sf` (front) to `sb` (back), adding to `light`. Returns
    /// the distance into the segment where the optical depth first reached
    /// `depth_tau`, if it did here. A NaN end makes the segment transparent.
    #[inline]
    pub fn integrate_segment(&self, sf: f32, sb: f32, dt: f64, light: &mut Light, depth_tau: f64) -> Option<f64> {
        self.integrate_between(&self.sample(sf), &self.sample(sb), dt, light, depth_tau)
    }

    /// A scaled value as the segment integrator uses it: its table
    /// coordinate and the transfer function there (zero outside the range).
    #[inline(always)]
    pub fn sample(&self, s: f32) -> Sample {
        let x = self.table_x(s);
        let v = if x >= 0.0 && x <= self.last as f64 { self.node_interp(x) } else { [0.0; 4] };
        Sample { x, v }
    }

    /// The linear piece of the emission that holds scaled values `lo ..=
    /// hi`, clipped to the range (emission-only mode): `ε_c(s) = a_c +
    /// b_c·s` between two knots. `None` when a knot lies strictly inside the
    /// clipped values, none of them is in the range, or in
    /// emission-absorption mode. Values of a ray that all lie in the piece
    /// ([`EmissionPiece::holds`]) give the light `a·L + b·∫s dt` whatever
    /// the field does along it: what the closed-form projection of a brick
    /// needs (`render/column.rs`).
    pub fn linear_piece_on(&self, lo: f32, hi: f32) -> Option<EmissionPiece> {
        let last = self.last as f64;
        if lo.is_nan() || hi.is_nan() {
            return None;
        }
        let (xl, xh) = (self.table_x(lo).max(0.0), self.table_x(hi).min(last));
        if !(self.emission_only && xl <= xh) {
            return None;
        }
        let run = self.linear_runs[self.knot_below(self.cell_of(xl)) as usize];
        (run.knots[1] as f64 >= xh).then_some(EmissionPiece {
            emission: run.emission,
            knots: run.knots,
            lo: self.lo,
            inv_step: self.inv_step64,
        })
    }

    /// Per knot `j`, the longest run of collinear knot pieces it starts or
    /// lies in, with its emission's coefficients (emission-only functions;
    /// empty otherwise). Collinear: every knot of the run within the
    /// table's knot tolerance of the line through the run's ends — a ramp
    /// from zero has a knot one node after its zero end (`simplify` keeps
    /// zero runs exactly zero) but is one line.
    pub(super) fn linear_runs(&self) -> Box<[EmissionRun]> {
        let n = self.last as usize + 1;
        if !self.emission_only {
            return Box::new([]);
        }
        let knots: Vec<usize> = (0..n).filter(|&j| self.knot_above(j) as usize == j).collect();
        let max: [f64; 3] = std::array::from_fn(|c| self.table[..n].iter().fold(0.0f64, |m, v| m.max(v[c] as f64)));
        let tol: [f64; 3] = max.map(|m| m * super::KNOT_TOLERANCE);
        let line = |r: usize, k: usize| {
            // ε = e_r + (e_k − e_r)·(x − r)/(k − r), x = (s − lo)·inv_step.
            let (er, ek) = (self.node(r), self.node(k));
            let per_s = self.inv_step64 / (k - r) as f64;
            let b: [f64; 3] = std::array::from_fn(|c| (ek[c] - er[c]) * per_s);
            let a = std::array::from_fn(|c| er[c] - b[c] * (self.lo + r as f64 / self.inv_step64));
            LinearEmission { a, b }
        };
        let on_line = |e: &LinearEmission, m: usize| {
            let s = self.lo + m as f64 / self.inv_step64;
            let v = self.node(m);
            (0..3).all(|c| (e.a[c] + e.b[c] * s - v[c]).abs() <= tol[c])
        };
        let mut out = vec![EmissionRun { knots: [0, 0], emission: LinearEmission { a: [0.0; 3], b: [0.0; 3] } }; n];
        let mut i = 0; // index into knots of the run's start
        while i + 1 < knots.len() {
            let r = knots[i];
            let mut end = i + 1;
            while end + 1 < knots.len() {
                let e = line(r, knots[end + 1]);
                if !knots[i + 1..=end].iter().all(|&m| on_line(&e, m)) {
                    break;
                }
                end += 1;
            }
            let run = EmissionRun { knots: [r as u32, knots[end] as u32], emission: line(r, knots[end]) };
            for &m in &knots[i..end] {
                out[m] = run;
            }
            i = end;
        }
        out.into_boxed_slice()
    }

    /// Whether a sharp feature (`sharpness.rs`) lies between scaled values
    /// `lo` and `hi`: for a brick's value range, whether its segments are
    /// worth measuring for curvature ([`subdivisions`](Self::subdivisions)).
    /// The trilinear field never leaves its vertices' range, so a brick
    /// whose range holds no sharp cell needs none.
    pub fn sharp_between(&self, lo: f32, hi: f32) -> bool {
        self.sharpness.any() && self.sharpness.touches(self.table_x(lo), self.table_x(hi))
    }

    /// How many equal pieces a segment needs for the linear model of its
    /// value to hold to [`REFINE_TOLERANCE`], from its ends and the scaled
    /// values at a third and two thirds of its length: the curve's largest
    /// deviation `d` from the chord there (a cubic in one cell), against
    /// the narrowest feature width `w` it comes near and its own span `Δ`,
    /// estimates the relative error of the light from it as `4 d / max(w,
    /// Δ)` (the slope error at a thin layer's crossing when `Δ > w`, the
    /// value error over the feature when `Δ < w`); cutting in `m` divides
    /// `d` by `m²`. A real number in `[1, MAX_SUBDIVISIONS]`: the
    /// integrator cuts pieces `1/m` of the segment long and a remainder, so
    /// the light stays continuous in the segment's ends.
    #[inline]
    pub fn subdivisions(&self, front: &Sample, thirds: [f32; 2], back: &Sample) -> f64 {
        self.subdivisions_at(front.x, thirds.map(|s| self.table_x(s)), back.x)
    }

    /// [`subdivisions`](Self::subdivisions) from the table coordinates of
    /// the four values.
    #[inline]
    pub(super) fn subdivisions_at(&self, xf: f64, x: [f64; 2], xb: f64) -> f64 {
        if !(xf.is_finite() && xb.is_finite() && x.iter().all(|v| v.is_finite())) {
            return 1.0;
        }
        let dev = (x[0] - (2.0 * xf + xb) / 3.0).abs().max((x[1] - (xf + 2.0 * xb) / 3.0).abs());
        let lo = xf.min(xb).min(x[0]).min(x[1]);
        let hi = xf.max(xb).max(x[0]).max(x[1]);
        let scale = self.sharpness.width_on(lo - dev, hi + dev).max((xb - xf).abs()) * REFINE_TOLERANCE;
        // Most segments asked need no cut: decided without a division.
        if 4.0 * dev <= scale {
            return 1.0;
        }
        (4.0 * dev / scale).sqrt().min(MAX_SUBDIVISIONS)
    }

    /// [`integrate_segment`](Self::integrate_segment) between two samples
    /// (a ray marching through a brick reuses each sample for two segments).
    #[inline]
    pub fn integrate_between(
        &self,
        front: &Sample,
        back: &Sample,
        dt: f64,
        light: &mut Light,
        depth_tau: f64,
    ) -> Option<f64> {
        let (xf, xb) = (front.x, back.x);
        if xf.is_nan() || xb.is_nan() || dt.is_nan() || dt <= 0.0 {
            return None;
        }
        let last = self.last as f64;
        if xf == xb {
            if !(0.0..=last).contains(&xf) {
                return None;
            }
            return self.constant_piece(front.v, dt, light, depth_tau, 0.0);
        }
        // The part of the segment inside the table, in table coordinates.
        let (lo_x, hi_x) = (xf.min(xb), xf.max(xb));
        if hi_x < 0.0 || lo_x > last {
            return None;
        }
        // The common case: both ends inside the range with no knot between
        // them, one linear piece.
        if lo_x >= 0.0 && hi_x <= last && self.knot_above(self.cell_of(lo_x) + 1) as f64 >= hi_x {
            return self.piece(front.v, back.v, dt, light, depth_tau, 0.0);
        }
        if self.proportional_segment(xf, xb, dt, light, depth_tau) || self.series_segment(xf, xb, dt, light, depth_tau)
        {
            return None;
        }
        let per_x = dt / (xb - xf).abs(); // distance per table unit
        let at = |x: f64, end: &Sample| if x == end.x { end.v } else { self.node_interp(x) };
        let mut depth = None;
        // Walk knot to knot in the ray's direction through the table.
        let up = xb > xf;
        let (mut cur, end) = if up { (xf.max(0.0), xb.min(last)) } else { (xf.min(last), xb.max(0.0)) };
        let mut u = (cur - xf).abs() * per_x;
        let mut a = at(cur, front);
        while if up { cur < end } else { cur > end } {
            let next = if up {
                (self.knot_above((self.cell_of(cur) + 1).min(self.last as usize)) as f64).min(end)
            } else {
                (self.knot_below((cur.ceil() as usize).saturating_sub(1)) as f64).max(end)
            };
            let b = if next == end { at(next, back) } else { self.node(next as usize) };
            let len = (next - cur).abs() * per_x;
            if let Some(d) = self.piece(a, b, len, light, depth_tau, u) {
                depth.get_or_insert(d);
            }
            if light.tau > TAU_CUTOFF {
                break;
            }
            u += len;
            (cur, a) = (next, b);
        }
        depth
    }

    /// The table cell (left node) of coordinate `x ∈ [0, last]`.
    #[inline(always)]
    fn cell_of(&self, x: f64) -> usize {
        // SAFETY: callers pass a finite x in [0, last] with last < 2^24, so
        // the truncation is exact and in range (the checked cast is a
        // saturating sequence in the inner loop).
        let j = unsafe { x.to_int_unchecked::<u32>() } as usize;
        j.min(self.last as usize - 1)
    }

    /// The cumulative integrals at table coordinate `x ∈ [0, last]`.
    #[inline(always)]
    fn cumulative_at(&self, x: f64) -> Cumulative {
        let j = self.cell_of(x);
        let (a, b) = (self.node(j), self.node(j + 1));
        cumulative_in_cell(&self.cumulative[j], a, b, 1.0 / self.inv_step64, x - j as f64)
    }

    /// Integrates a segment crossing knots by the O(1) series, if it is thin
    /// enough and crosses no depth threshold; false (nothing done) if not.
    #[inline]
    fn series_segment(&self, xf: f64, xb: f64, dt: f64, light: &mut Light, depth_tau: f64) -> bool {
        let last = self.last as f64;
        let (cf, cb) = (self.cumulative_at(xf.clamp(0.0, last)), self.cumulative_at(xb.clamp(0.0, last)));
        // λ = Δ / (s_b − s_f), in s units (x = (s − lo) · inv_step).
        let lambda = dt * self.inv_step64 / (xb - xf);
        let tau = lambda * (cb.k - cf.k);
        if tau.is_nan() || tau > SERIES_TAU || (lambda * cf.k).abs() > 1e3 {
            return false;
        }
        if light.tau < depth_tau && light.tau + tau >= depth_tau {
            return false; // the piece walk finds where
        }
        let (l1, l2) = (lambda * lambda, 0.5 * lambda * lambda * lambda);
        let kf = cf.k;
        let trans = light.trans;
        for c in 0..3 {
            let de = cb.e[c] - cf.e[c];
            let dm1 = cb.m1[c] - cf.m1[c];
            let dm2 = cb.m2[c] - cf.m2[c];
            let col = lambda * de - l1 * (dm1 - kf * de) + l2 * (dm2 - 2.0 * kf * dm1 + kf * kf * de);
            light.rgb[c] += trans * col.max(0.0);
        }
        light.tau += tau;
        light.trans *= exp_neg(tau);
        true
    }

    /// A segment crossing knots whose non-zero part lies in one run where
    /// emission is proportional to absorption (`proportional.rs`): its light
    /// `r (1 − e^(−τ))` in O(1). False (nothing done) if it does not, or if
    /// it crosses the depth threshold (the walk finds where).
    #[inline]
    fn proportional_segment(&self, xf: f64, xb: f64, dt: f64, light: &mut Light, depth_tau: f64) -> bool {
        let Some(seg) = self.proportional_at(xf, xb, dt) else { return false };
        if light.tau < depth_tau && light.tau + seg.tau >= depth_tau {
            return false;
        }
        let (w, att) = constant_segment(seg.tau, 1.0);
        let lit = light.trans * seg.tau * w; // T (1 − e^(−τ))
        for c in 0..3 {
            light.rgb[c] += lit * seg.ratio[c];
        }
        light.tau += seg.tau;
        light.trans *= att;
        true
    }

    /// The proportional run's answer for a segment from `xf` to `xb` (`xf ≠
    /// xb`), if it has one and the table has runs worth asking.
    #[inline(always)]
    pub(super) fn proportional_at(
        &self,
        xf: f64,
        xb: f64,
        dt: f64,
    ) -> Option<super::proportional::ProportionalSegment> {
        if !self.proportional.useful() {
            return None;
        }
        self.proportional.segment(&self.table, xf, xb, dt)
    }

    /// The table coordinate of a scaled value, in f64 (NaN stays NaN).
    #[inline(always)]
    pub(super) fn table_x(&self, s: f32) -> f64 {
        (s as f64 - self.lo) * self.inv_step64
    }

    #[inline(always)]
    fn node(&self, j: usize) -> [f64; 4] {
        self.table[j].map(f64::from)
    }

    /// The table's linear interpolation at coordinate `x ∈ [0, last]`.
    #[inline(always)]
    fn node_interp(&self, x: f64) -> [f64; 4] {
        let j = self.cell_of(x);
        let f = x - j as f64;
        let (a, b) = (self.table[j], self.table[j + 1]);
        std::array::from_fn(|c| a[c] as f64 + f * (b[c] as f64 - a[c] as f64))
    }

    /// A piece of length `len` starting `u` into the segment, with linear
    /// ε, κ from `a` to `b`.
    #[inline(always)]
    fn piece(&self, a: [f64; 4], b: [f64; 4], len: f64, light: &mut Light, depth_tau: f64, u: f64) -> Option<f64> {
        if a == b {
            if a == [0.0; 4] {
                return None;
            }
            return self.constant_piece(a, len, light, depth_tau, u);
        }
        if a[3] == 0.0 && b[3] == 0.0 {
            // No absorption: the trapezoid is exact for linear emission.
            let w = 0.5 * len * light.trans;
            for ch in 0..3 {
                light.rgb[ch] += w * (a[ch] + b[ch]);
            }
            return None;
        }
        let tau = 0.5 * len * (a[3] + b[3]);
        if tau > PIECE_TAU && len > 0.0 {
            return self.halved_piece(a, b, len, light, depth_tau, u);
        }
        let alpha = len * a[3];
        let beta = 0.5 * len * (b[3] - a[3]);
        let mut c = [0.0; 3];
        if tau <= THIN_PIECE_TAU {
            // ∫(1−v) e^(−τ(v)) and ∫v e^(−τ(v)) to third order in τ
            // (truncation τ⁴/24 ≤ 1.6e-8 relative).
            let (a2, ab, b2) = (alpha * alpha, alpha * beta, beta * beta);
            // Divisors are written as products with folded reciprocals: a
            // division costs 10–20 cycles in this inner loop.
            let wa = 0.5 - (alpha * (1.0 / 6.0) + beta * (1.0 / 12.0))
                + 0.5 * (a2 * (1.0 / 12.0) + ab * (1.0 / 10.0) + b2 * (1.0 / 30.0))
                - (a2 * alpha * (1.0 / 20.0)
                    + a2 * beta * (1.0 / 10.0)
                    + ab * beta * (1.0 / 14.0)
                    + b2 * beta * (1.0 / 56.0))
                    * (1.0 / 6.0);
            let wb = 0.5 - (alpha * (1.0 / 3.0) + beta * 0.25) + 0.5 * (a2 * 0.25 + 0.4 * ab + b2 * (1.0 / 6.0))
                - (a2 * alpha * (1.0 / 5.0) + 0.5 * a2 * beta + 3.0 * ab * beta * (1.0 / 7.0) + b2 * beta * 0.125)
                    * (1.0 / 6.0);
            for ch in 0..3 {
                c[ch] = wa * a[ch] + wb * b[ch];
            }
        } else {
            for k in 0..3 {
                let v = GL_X[k];
                let t = exp_neg(v * (alpha + beta * v));
                let w = GL_W[k] * t;
                for ch in 0..3 {
                    c[ch] += w * (a[ch] + v * (b[ch] - a[ch]));
                }
            }
        }
        let trans = light.trans;
        for ch in 0..3 {
            light.rgb[ch] += trans * len * c[ch];
        }
        let depth = (light.tau < depth_tau && light.tau + tau >= depth_tau)
            .then(|| u + len * depth_root(alpha, beta, depth_tau - light.tau));
        light.tau += tau;
        light.trans *= exp_neg(tau);
        depth
    }

    /// A piece too thick for one rule, halved: front half first; the back
    /// half only if light gets there. (Out of line, so that [`Self::piece`]
    /// is not recursive and inlines into the ray loop.)
    #[inline(never)]
    fn halved_piece(
        &self,
        a: [f64; 4],
        b: [f64; 4],
        len: f64,
        light: &mut Light,
        depth_tau: f64,
        u: f64,
    ) -> Option<f64> {
        let m: [f64; 4] = std::array::from_fn(|c| 0.5 * (a[c] + b[c]));
        let h = 0.5 * len;
        let front = self.piece(a, m, h, light, depth_tau, u);
        if light.tau > TAU_CUTOFF {
            return front;
        }
        let back = self.piece(m, b, h, light, depth_tau, u + h);
        front.or(back)
    }

    /// A piece of constant ε, κ: the closed form.
    #[inline]
    fn constant_piece(&self, v: [f64; 4], len: f64, light: &mut Light, depth_tau: f64, u: f64) -> Option<f64> {
        let kappa = v[3];
        let (w, att) = constant_segment(kappa, len);
        let wt = light.trans * w;
        for ch in 0..3 {
            light.rgb[ch] += wt * v[ch];
        }
        let next = light.tau + kappa * len;
        let depth = (light.tau < depth_tau && next >= depth_tau).then(|| u + (depth_tau - light.tau) / kappa);
        light.tau = next;
        light.trans *= att;
        depth
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::{LayerSpec, Mode, PointSpec, Scale, TransferSpec};

    // The project's deterministic generator for the random cases.
    use crate::amr::turbulence::SplitMix64 as Rng;

    fn random_tf(r: &mut Rng) -> TransferFunction {
        let lo = -3.0 + 2.0 * r.unit();
        let hi = lo + 0.5 + 4.0 * r.unit();
        let span = hi - lo;
        let mut spec = TransferSpec {
            scale: Scale::Linear,
            range: [lo, hi],
            mode: if r.unit() < 0.15 { Mode::EmissionOnly } else { Mode::EmissionAbsorption },
            layers: vec![],
            colormap: None,
            points: vec![],
            table_size: Some(64 + (r.unit() * 2000.0) as usize),
        };
        for _ in 0..(r.unit() * 4.0) as usize {
            spec.layers.push(LayerSpec {
                center: lo + span * r.unit(),
                width: span * (0.001 + 0.1 * r.unit()),
                color: Some([r.unit(), r.unit(), r.unit()]),
                colormap: None,
                emission: 10.0 * r.unit(),
                absorption: if r.unit() < 0.2 { 0.0 } else { 10f64.powf(4.0 * r.unit() - 2.0) },
            });
        }
        if r.unit() < 0.5 || spec.layers.is_empty() {
            let n = 2 + (r.unit() * 6.0) as usize;
            let mut v = lo - 0.2 * span * r.unit();
            for _ in 0..n {
                spec.points.push(PointSpec {
                    value: v,
                    emission: [r.unit(), r.unit(), 3.0 * r.unit()],
                    absorption: if r.unit() < 0.3 { 0.0 } else { 5.0 * r.unit() },
                });
                v += span * (0.05 + 0.4 * r.unit());
            }
        }
        TransferFunction::from_spec(&spec).unwrap()
    }

    /// The same segment by 10⁵ midpoint steps of the table's interpolant,
    /// over the part of the segment inside the range (the transfer
    /// function jumps to zero at its ends, which the midpoint rule would
    /// resolve only to one step).
    fn brute(tf: &TransferFunction, sf: f32, sb: f32, dt: f64) -> Light {
        let mut l = Light::default();
        let (xf, xb) = (tf.table_x(sf), tf.table_x(sb));
        let last = tf.last as f64;
        let (f0, f1) = if xf == xb {
            if !(0.0..=last).contains(&xf) {
                return l;
            }
            (0.0, 1.0)
        } else {
            let (a, b) = ((0.0 - xf) / (xb - xf), (last - xf) / (xb - xf));
            (a.min(b).max(0.0), a.max(b).min(1.0))
        };
        if f0 >= f1 {
            return l;
        }
        let n = 100_000;
        let h = dt * (f1 - f0) / n as f64;
        for i in 0..n {
            let f = f0 + (f1 - f0) * (i as f64 + 0.5) / n as f64;
            let x = (xf + f * (xb - xf)).clamp(0.0, last);
            let v = tf.node_interp(x);
            let (w, att) = constant_segment(v[3], h);
            for c in 0..3 {
                l.rgb[c] += l.trans * w * v[c];
            }
            l.tau += v[3] * h;
            l.trans *= att;
        }
        l
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()) + 1e-300
    }

    #[test]
    fn segments_equal_a_brute_force_integration() {
        let mut r = Rng(7);
        let mut worst = 0.0f64;
        for case in 0..300 {
            let tf = random_tf(&mut r);
            let [lo, hi] = tf.range();
            let span = hi - lo;
            let pick = |r: &mut Rng| (lo - 0.3 * span + 1.6 * span * r.unit()) as f32;
            let sf = pick(&mut r);
            let sb = match case % 5 {
                0 => sf,                                           // equal ends
                1 => sf + (1e-4 * span * (r.unit() - 0.5)) as f32, // nearly equal
                _ => pick(&mut r),
            };
            let dt = 10f64.powf(5.0 * r.unit() - 3.0);
            let mut got = Light::default();
            tf.integrate_segment(sf, sb, dt, &mut got, f64::INFINITY);
            let want = brute(&tf, sf, sb, dt);
            // The brute force's own error is O(h²) on smooth pieces; near
            // the truncation of the series it is far below 1e-6.
            for c in 0..3 {
                let err = (got.rgb[c] - want.rgb[c]).abs() / want.rgb[c].abs().max(1e-300);
                if want.rgb[c] > 1e-200 {
                    worst = worst.max(err);
                }
                assert!(
                    close(got.rgb[c], want.rgb[c], 1e-6),
                    "case {case}: rgb {got:?} vs {want:?} ({sf} → {sb}, Δ {dt})"
                );
            }
            if want.tau < 40.0 {
                // Optical depth to 1e-7 relative, or 1e-12 absolute (transmittance
                // to 1e-12: the series' cumulative integrals differ in f64).
                assert!(
                    (got.tau - want.tau).abs() <= 1e-7 * want.tau + 1e-12,
                    "case {case}: tau {} vs {}",
                    got.tau,
                    want.tau
                );
                assert!(close(got.trans, want.trans, 1e-6), "case {case}: T {} vs {}", got.trans, want.trans);
            }
        }
        println!("worst relative colour error over 300 random segments: {worst:.2e}");
    }

    /// Thin segments sweeping many knots: the O(1) series path.
    #[test]
    fn thin_segments_by_the_series_equal_a_brute_force_integration() {
        let mut r = Rng(11);
        let mut used = 0;
        for case in 0..300 {
            let tf = random_tf(&mut r);
            let [lo, hi] = tf.range();
            let span = hi - lo;
            let sf = (lo - 0.1 * span + 1.2 * span * r.unit()) as f32;
            let sb = (lo - 0.1 * span + 1.2 * span * r.unit()) as f32;
            let dt = 10f64.powf(-6.0 + 3.0 * r.unit());
            let (xf, xb) = (tf.table_x(sf), tf.table_x(sb));
            let mut probe = Light::default();
            used += usize::from(xf != xb && tf.series_segment(xf, xb, dt, &mut probe, f64::INFINITY));
            let mut got = Light::default();
            tf.integrate_segment(sf, sb, dt, &mut got, f64::INFINITY);
            let want = brute(&tf, sf, sb, dt);
            for c in 0..3 {
                assert!(close(got.rgb[c], want.rgb[c], 1e-6), "case {case}: {got:?} vs {want:?} ({sf} → {sb}, Δ {dt})");
            }
            assert!((got.tau - want.tau).abs() <= 1e-7 * want.tau + 1e-12, "case {case}: {got:?} vs {want:?}");
        }
        assert!(used > 200, "the series took only {used} of 300 segments");
    }

    /// Segments through narrow Gaussian layers (one colour ratio per
    /// layer, some overlapping, some of one colour), thin and thick: the
    /// proportional runs' O(1) path, against the brute force.
    #[test]
    fn segments_through_layers_by_their_proportional_runs_equal_a_brute_force_integration() {
        let mut r = Rng(23);
        let mut used = 0;
        let mut worst = 0.0f64;
        for case in 0..300 {
            let (lo, hi) = (-3.0, 3.0);
            let mut spec = TransferSpec {
                scale: Scale::Linear,
                range: [lo, hi],
                mode: Mode::EmissionAbsorption,
                layers: vec![],
                colormap: None,
                points: vec![],
                table_size: Some(500 + (r.unit() * 8000.0) as usize),
            };
            let shared = [r.unit(), r.unit(), r.unit()];
            for _ in 0..1 + (r.unit() * 4.0) as usize {
                spec.layers.push(LayerSpec {
                    center: lo + 6.0 * r.unit(),
                    width: 6.0 * (0.0005 + 0.01 * r.unit()),
                    color: Some(if r.unit() < 0.3 { shared } else { [r.unit(), r.unit(), r.unit()] }),
                    colormap: None,
                    emission: 1000.0 * r.unit(),
                    absorption: 10f64.powf(4.0 * r.unit() - 1.0),
                });
            }
            let tf = TransferFunction::from_spec(&spec).unwrap();
            // Ends near a layer, so that the segment crosses some of it.
            let l = &spec.layers[case % spec.layers.len()];
            // (Within 40 widths: the brute force's 10⁵ steps resolve the
            // layer to 1e-7 then.)
            let near = |r: &mut Rng, w: f64| (l.center + w * l.width * (r.unit() - 0.5)) as f32;
            let (sf, sb) = (near(&mut r, 8.0), near(&mut r, if case % 7 == 0 { 80.0 } else { 8.0 }));
            let dt = 10f64.powf(4.0 * r.unit() - 4.0);
            let (xf, xb) = (tf.table_x(sf), tf.table_x(sb));
            used += usize::from(xf != xb && tf.proportional_at(xf, xb, dt).is_some());
            let mut got = Light::default();
            tf.integrate_segment(sf, sb, dt, &mut got, f64::INFINITY);
            let want = brute(&tf, sf, sb, dt);
            for c in 0..3 {
                if want.rgb[c] > 1e-200 {
                    worst = worst.max((got.rgb[c] - want.rgb[c]).abs() / want.rgb[c]);
                }
                assert!(close(got.rgb[c], want.rgb[c], 1e-6), "case {case}: {got:?} vs {want:?} ({sf} → {sb}, Δ {dt})");
            }
            if want.tau < 40.0 {
                assert!((got.tau - want.tau).abs() <= 1e-7 * want.tau + 1e-12, "case {case}: {got:?} vs {want:?}");
                assert!(close(got.trans, want.trans, 1e-6), "case {case}: T {} vs {}", got.trans, want.trans);
            }
        }
        println!("proportional runs took {used} of 300 segments; worst relative colour error {worst:.2e}");
        assert!(used > 150, "the proportional runs took only {used} of 300 segments");
    }

    #[test]
    fn linear_emission_is_found_on_one_piece_only() {
        let spec = |mode| TransferSpec {
            scale: Scale::Linear,
            range: [-1.0, 3.0],
            mode,
            layers: vec![],
            colormap: None,
            points: vec![
                PointSpec { value: -1.0, emission: [0.0, 1.0, 2.0], absorption: 0.0 },
                PointSpec { value: 1.0, emission: [4.0, 1.0, 0.0], absorption: 0.0 },
                PointSpec { value: 3.0, emission: [4.0, 3.0, 0.0], absorption: 0.0 },
            ],
            table_size: None,
        };
        let tf = TransferFunction::from_spec(&spec(Mode::EmissionOnly)).unwrap();
        let on = |lo: f32, hi: f32| tf.linear_piece_on(lo, hi);
        // ε = (2 + 2s, 1, 1 − s) below the knot at s = 1, (4, s, 0) above.
        let below = on(-0.9, 0.8).unwrap();
        let above = on(1.2, 3.0).unwrap();
        for s in [-0.9, 0.0, 0.8] {
            let (e, want) = (below.emission, [2.0 + 2.0 * s, 1.0, 1.0 - s]);
            (0..3).for_each(|c| assert!(close(e.a[c] + e.b[c] * s, want[c], 1e-6), "{e:?} at {s}"));
        }
        for s in [1.2, 2.0, 3.0] {
            let (e, want) = (above.emission, [4.0, s, 0.0]);
            (0..3).for_each(|c| assert!(close(e.a[c] + e.b[c] * s, want[c], 1e-6), "{e:?} at {s}"));
        }
        // Values are clipped to the range; the piece holds only its own.
        assert_eq!(on(-1.5, 0.0), Some(below));
        assert_eq!(on(2.0, 3.5), Some(above));
        assert!(below.holds(-1.0) && below.holds(0.99) && !below.holds(-1.01) && !below.holds(1.01));
        assert!(!below.holds(f32::NAN));
        // Across the knot, wholly outside the range, NaN, or with absorption: none.
        assert_eq!(on(0.5, 1.5), None);
        assert_eq!(on(-3.0, -2.0), None);
        assert_eq!(on(f32::NAN, 0.0), None);
        let absorbing = TransferFunction::from_spec(&spec(Mode::EmissionAbsorption)).unwrap();
        assert_eq!(absorbing.linear_piece_on(-0.9, 0.8), None);
    }

    #[test]
    fn huge_optical_depths_and_zero_absorption_are_exact() {
        let spec = |kappa: f64| TransferSpec::two_points(([1.0, 2.0, 3.0], 0.0), ([3.0, 2.0, 1.0], kappa));
        // κ = 0: the plain line integral of a linear emission.
        let tf = TransferFunction::from_spec(&spec(0.0)).unwrap();
        let mut l = Light::default();
        tf.integrate_segment(0.0, 1.0, 2.0, &mut l, f64::INFINITY);
        for (c, want) in [4.0, 4.0, 4.0].iter().enumerate() {
            assert!(close(l.rgb[c], *want, 1e-14), "{l:?}");
        }
        assert_eq!(l.tau, 0.0);
        // κ from 0 to 1e30 over the segment: colour saturates at the front
        // emission integrated against τ(u) = k u²/2; finite, no NaN.
        for k in [1e6, 1e12, 1e30] {
            let tf = TransferFunction::from_spec(&spec(k)).unwrap();
            let mut l = Light::default();
            let d = tf.integrate_segment(0.0, 1.0, 1.0, &mut l, 0.5f64.ln().abs());
            // ε_r(u) = 1 + 2u: ∫ (1 + 2u) e^{−k u²/2} du = √(π/2k) + 2/k.
            let want = (std::f64::consts::PI / (2.0 * k)).sqrt() + 2.0 / k;
            assert!(close(l.rgb[0], want, 1e-3), "k {k}: {l:?} vs {want}");
            assert!(l.rgb.iter().all(|v| v.is_finite()) && l.trans.is_finite() && l.trans < 1e-20);
            // τ(u) = k u²/2 reaches ln 2 at u = √(2 ln 2 / k).
            let du = (2.0 * 2f64.ln() / k).sqrt();
            assert!(close(d.unwrap(), du, 1e-6), "{d:?} vs {du}");
        }
    }

    #[test]
    fn nan_ends_and_outside_values_are_transparent() {
        let mut r = Rng(3);
        let tf = random_tf(&mut r);
        let [lo, hi] = tf.range();
        let mut l = Light::default();
        tf.integrate_segment(f32::NAN, lo as f32, 1.0, &mut l, f64::INFINITY);
        tf.integrate_segment((hi + 1.0) as f32, (hi + 5.0) as f32, 1.0, &mut l, f64::INFINITY);
        tf.integrate_segment((lo - 9.0) as f32, (lo - 1.0) as f32, 1.0, &mut l, f64::INFINITY);
        assert_eq!(l, Light::default());
    }
}
