//! Emission–absorption integration along one ray (Max 1995), front to back
//! through the kD-tree's bricks.
//!
//! Each brick's part of the ray is cut into `n = ceil(length · density / h)`
//! equal segments (`h` = the brick's smallest cell edge, `density` =
//! segments per local cell). The field is sampled at the `n + 1` segment
//! ends; along a segment the scaled value is taken to vary linearly between
//! its two samples, and the segment is integrated exactly for that model
//! and the piecewise-linear transfer function (pre-integration, see
//! `transfer/segment.rs` and docs/rendering.md): a narrow transfer-function
//! layer that the field sweeps through inside a segment is integrated, not
//! point-sampled. What remains is the error of the linear model of the
//! trilinear field between samples, second order in the segment length.
//!
//! Transmittance is kept as the accumulated optical depth τ (T = e^(−τ)),
//! which cannot underflow to a wrong value, and re-derived from it at every
//! brick. Because segments follow brick boundaries and lengths, not the
//! image plane, the image does not depend on the image-plane depth, and it
//! converges as `density` grows.
//!
//! Early termination: the ray stops once T < `min_transmittance` (default
//! 1e-4); what it leaves out is at most that fraction of what lies behind.

use super::bricks::BuiltBrick;
use super::volume::Volume;
use crate::camera::Ray;
use crate::transfer::segment::constant_segment;
use crate::transfer::Light;

/// Integration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrator {
    /// Segments per cell of the level being crossed.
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
    /// threshold (exact for the integrator's model: linear field per segment), if it did.
    pub depth_t: Option<f64>,
    /// Samples taken.
    pub samples: u64,
}

impl RayResult {
    pub fn alpha(&self) -> f64 {
        -(-self.tau).exp_m1()
    }
}

/// `(1 − e^(−x)) / x · Δ` for `x = κΔ ≥ 0`: the weight of a constant
/// segment's emission, stable for x → 0 and x → ∞.
#[inline]
pub fn segment_weight(kappa: f64, delta: f64) -> f64 {
    constant_segment(kappa, delta).0
}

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
            let h = self.cell_size[brick.level];
            let n = (len * it.step_density / h).ceil().max(1.0);
            let dt = len / n;
            // Positions in cells from the brick's corner, p(t) = p0 + t·dp,
            // so a sample costs three multiply-adds to place.
            let p0 = [0, 1, 2].map(|a| (ray.origin[a] - vb.left_edge[a]) * vb.inv_cell[a]);
            let dp = [0, 1, 2].map(|a| ray.dir[a] * vb.inv_cell[a]);
            let at = |i: u64| {
                let t = ta + i as f64 * dt;
                vb.locate([p0[0] + t * dp[0], p0[1] + t * dp[1], p0[2] + t * dp[2]])
            };
            // The ray's state in locals for the brick (registers, not memory).
            // Transmittance as a running product, re-derived from τ at every
            // brick so rounding cannot drift.
            let mut light = Light { rgb: out.rgb, tau: out.tau, trans: (-out.tau).exp() };
            let mut more = true;
            let n = n as u64;
            let (c, f) = at(0);
            let mut s_front = tf.sample(vb.sample_cell(c, f));
            let mut taken = 1u64;
            let mut i = 0u64; // the front sample's index
            if let Some(j) = self.skip_empty(vb, c, p0, dp, ta, dt, 0, n) {
                i = j;
                let (c, f) = at(i);
                s_front = tf.sample(vb.sample_cell(c, f));
                taken += 1;
            }
            while i < n {
                let (c, f) = at(i + 1);
                let s_back = tf.sample(vb.sample_cell(c, f));
                taken += 1;
                if let Some(u) = tf.integrate_between(&s_front, &s_back, dt, &mut light, depth_tau) {
                    if out.depth_t.is_none() {
                        out.depth_t = Some(ta + i as f64 * dt + u);
                    }
                }
                i += 1;
                s_front = s_back;
                if light.tau > stop_tau {
                    more = false;
                    break;
                }
                // Segments wholly inside an empty block add exactly nothing
                // (both ends' values lie in the block's range, where the
                // transfer function is zero): go on from the last sample
                // before the block's exit.
                if let Some(j) = self.skip_empty(vb, c, p0, dp, ta, dt, i, n) {
                    i = j;
                    let (c, f) = at(i);
                    s_front = tf.sample(vb.sample_cell(c, f));
                    taken += 1;
                }
            }
            let (rgb, tau) = (light.rgb, light.tau);
            out.rgb = rgb;
            out.tau = tau;
            out.samples += taken;
            more
        });
    }

    /// If sample `i` (in cell `c`) lies in an empty block of `vb`, the index
    /// of the last sample before the block's exit when that is beyond `i`
    /// (rounded down a little, so no sample outside the block is passed).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn skip_empty(
        &self,
        vb: &super::reconstruct::VertexBox,
        c: [i64; 3],
        p0: [f64; 3],
        dp: [f64; 3],
        ta: f64,
        dt: f64,
        i: u64,
        n: u64,
    ) -> Option<u64> {
        let blocks = vb.empty_blocks.as_ref()?;
        if i >= n || !blocks.is_empty(c) {
            return None;
        }
        let last = ((vb.block_exit(c, p0, dp) - ta) / dt - 1e-6).floor();
        (last > i as f64).then(|| (last as u64).min(n))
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
