//! Emission–absorption integration along one ray (Max 1995), front to back
//! through the kD-tree's bricks.
//!
//! Each brick's part of the ray is cut into `n = ceil(length * density / h)`
//! equal segments (`h` = the brick's smallest cell edge, `density` = samples
//! per local cell). On a segment of length Δ the field is sampled at its
//! midpoint and the transfer function gives emission ε (RGB) and absorption κ
//! per unit length; with those constant on the segment, the exact solution is
//!
//! ```text
//! C += T · ε · (1 − e^(−κΔ)) / κ          T *= e^(−κΔ)
//! ```
//!
//! with `(1 − e^(−κΔ))/κ` evaluated stably (series for small κΔ, so κ → 0
//! gives εΔ exactly; no 0·∞ for huge κΔ). Transmittance is kept as the
//! accumulated optical depth τ (T = e^(−τ)), which cannot underflow to a
//! wrong value. Because segments follow brick boundaries and lengths, not the
//! image plane, the image does not depend on the image-plane depth, and it
//! converges (second order, midpoint rule) as `density` grows.
//!
//! Early termination: the ray stops once T < `min_transmittance` (default
//! 1e-4); what it leaves out is at most that fraction of what lies behind.

use crate::bricks::BuiltBrick;
use crate::camera::Ray;

/// Integration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrator {
    /// Samples per cell of the level being crossed.
    pub step_density: f64,
    /// Stop a ray once its transmittance falls below this.
    pub min_transmittance: f64,
}

/// Opacity at which the depth AOV records a ray's distance (default 0.5).
pub const DEFAULT_DEPTH_OPACITY: f64 = 0.5;

/// The default step density, chosen from the error study in
/// docs/performance.md.
pub const DEFAULT_STEP_DENSITY: f64 = 2.0;
pub const DEFAULT_MIN_TRANSMITTANCE: f64 = 1e-4;

impl Default for Integrator {
    fn default() -> Self {
        Integrator { step_density: DEFAULT_STEP_DENSITY, min_transmittance: DEFAULT_MIN_TRANSMITTANCE }
    }
}

/// What a ray brings back.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RayResult {
    /// Premultiplied colour (emitted light that reaches the camera).
    pub rgb: [f64; 3],
    /// Total optical depth along the ray (until termination).
    pub tau: f64,
    /// Ray parameter `t` where the optical depth first reached the depth
    /// threshold (exact for the piecewise-constant absorption), if it did.
    pub depth_t: Option<f64>,
    /// Samples taken.
    pub samples: u64,
}

impl RayResult {
    pub fn alpha(&self) -> f64 {
        -(-self.tau).exp_m1()
    }
}

/// `(1 − e^(−x)) / x · Δ` for `x = κΔ ≥ 0`: the weight of a segment's
/// emission, stable for x → 0 and x → ∞.
#[inline]
pub fn segment_weight(kappa: f64, delta: f64) -> f64 {
    segment(kappa, delta).0
}

/// The segment's emission weight and its attenuation `e^(−κΔ)`, with one
/// exponential: below κΔ = 1e-3 a series (error < x⁴/120 relative), above
/// it `(1 − e^(−x))/κ`, whose cancellation error is below 1e-13 there.
#[inline]
fn segment(kappa: f64, delta: f64) -> (f64, f64) {
    let x = kappa * delta;
    let att = (-x).exp();
    let w = if x < 1e-3 { delta * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0))) } else { (1.0 - att) / kappa };
    (w, att)
}

pub use crate::volume::Volume;

impl Volume {
    /// The part of `[t0, t1]` inside the domain box (faces included, so rays
    /// along an upper face still count), or `None`.
    pub fn clip(&self, r: &Ray) -> Option<(f64, f64)> {
        let (mut a, mut b) = (r.t0, r.t1);
        for ax in 0..3 {
            let (o, d) = (r.origin[ax], r.dir[ax]);
            let (lo, hi) = (self.domain_left[ax], self.domain_right[ax]);
            if d == 0.0 {
                if o < lo || o > hi {
                    return None;
                }
                continue;
            }
            let (ta, tb) = ((lo - o) / d, (hi - o) / d);
            a = a.max(ta.min(tb));
            b = b.min(ta.max(tb));
        }
        (a < b).then_some((a, b))
    }

    /// Integrates one ray.
    pub fn integrate(&self, ray: &Ray, it: &Integrator) -> RayResult {
        self.integrate_with_depth(ray, it, f64::INFINITY)
    }

    /// Integrates one ray, also recording where its optical depth reaches
    /// `depth_tau` (= −ln(1 − opacity threshold)). The volume must be
    /// resident.
    pub fn integrate_with_depth(&self, ray: &Ray, it: &Integrator, depth_tau: f64) -> RayResult {
        let mut out = RayResult::default();
        self.integrate_pass(ray, it, depth_tau, &self.bricks, &mut out);
        out
    }

    /// Continues `out` through the bricks that have data in `data` (indexed
    /// by brick), front to back. Bricks without data are passed over: a ray
    /// integrated pass by pass over batches taken in the view's
    /// front-to-back order performs exactly the operations of one pass over
    /// all bricks, so the result is bit-identical.
    pub fn integrate_pass(&self, ray: &Ray, it: &Integrator, depth_tau: f64, data: &[BuiltBrick], out: &mut RayResult) {
        let stop_tau = -it.min_transmittance.ln();
        if out.tau > stop_tau {
            return;
        }
        let Some((t0, t1)) = self.clip(ray) else { return };
        let bricks = self.tree.bricks();
        let tf = &self.transfer;
        self.tree.traverse(ray.origin, ray.dir, t0, t1, &mut |b, ta, tb| {
            let len = tb - ta;
            // No data: empty space (the transfer function is exactly zero
            // over the brick's values), or not this pass's brick.
            let Some(vb) = data[b as usize].as_deref() else { return true };
            if len <= 0.0 {
                return true;
            }
            let brick = &bricks[b as usize];
            // Transmittance as a running product (one exp per sample),
            // re-derived from τ at every brick so rounding cannot drift.
            let mut trans = (-out.tau).exp();
            let h = self.cell_size[brick.level];
            let n = (len * it.step_density / h).ceil().max(1.0);
            let dt = len / n;
            for i in 0..n as u64 {
                let t = ta + (i as f64 + 0.5) * dt;
                let x = [0, 1, 2].map(|a| ray.origin[a] + t * ray.dir[a]);
                let e = tf.lookup(vb.sample(x));
                let kappa = e[3] as f64;
                let (sw, att) = segment(kappa, dt);
                let w = trans * sw;
                trans *= att;
                for (acc, &em) in out.rgb.iter_mut().zip(&e[..3]) {
                    *acc += w * em as f64;
                }
                let next = out.tau + kappa * dt;
                if out.depth_t.is_none() && next >= depth_tau {
                    out.depth_t = Some(t - 0.5 * dt + (depth_tau - out.tau) / kappa);
                }
                out.tau = next;
                out.samples += 1;
                if out.tau > stop_tau {
                    return false;
                }
            }
            true
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_weight_is_stable_at_both_ends() {
        assert_eq!(segment_weight(0.0, 0.25), 0.25);
        let w = segment_weight(1e-12, 1.0);
        assert!((w - 1.0).abs() < 1e-12);
        assert!((segment_weight(1e4, 1.0) - 1e-4).abs() < 1e-16);
        for x in [1e-6f64, 1e-4, 9.99e-4, 1e-3, 1.01e-3, 0.1, 3.0, 40.0] {
            let exact = -(-x).exp_m1() / x;
            assert!((segment_weight(x, 1.0) - exact).abs() < 1e-13 * exact, "{x}");
        }
        assert!(segment_weight(f64::MAX, 1.0).is_finite());
    }
}
