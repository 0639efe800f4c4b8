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
use super::reconstruct::VertexBox;
use super::volume::Volume;
use crate::camera::Ray;
use crate::transfer::segment::{constant_segment, Sample};
use crate::transfer::{Light, TransferFunction};

/// Integration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrator {
    /// Segments per cell of the level being crossed.
    pub step_density: f64,
    /// Stop a ray once its transmittance falls below this.
    pub min_transmittance: f64,
    /// Which implementation of the inner loop marches the rays.
    pub kernel: Kernel,
}

/// The inner loop's implementation. Both integrate the same model; they
/// agree to the tolerance stated in docs/rendering.md (the packet kernel
/// computes the common segments in f32 lanes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernel {
    /// Eight segments at a time in AVX2 lanes where the CPU has AVX2 and
    /// FMA (see `packet.rs`), else the scalar reference.
    #[default]
    Packets,
    /// The scalar reference, segment by segment in f64.
    Scalar,
}

impl Kernel {
    /// Whether this run uses the packet kernel.
    pub fn packets(self) -> bool {
        self == Kernel::Packets && super::packet::available()
    }
}

/// Opacity at which the depth AOV records a ray's distance (default 0.5).
pub const DEFAULT_DEPTH_OPACITY: f64 = 0.5;

/// The default step density, chosen from the error study in
/// docs/performance.md.
pub const DEFAULT_STEP_DENSITY: f64 = 2.0;
pub const DEFAULT_MIN_TRANSMITTANCE: f64 = 1e-4;

impl Default for Integrator {
    fn default() -> Self {
        Integrator {
            step_density: DEFAULT_STEP_DENSITY,
            min_transmittance: DEFAULT_MIN_TRANSMITTANCE,
            kernel: Kernel::default(),
        }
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
        let packets = it.kernel.packets();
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
            let run = BrickRun::new(vb, ray, ta, len / n, n as u64);
            // The ray's state in locals for the brick (registers, not memory).
            // Transmittance as a running product, re-derived from τ at every
            // brick so rounding cannot drift.
            let mut m = March {
                light: Light { rgb: out.rgb, tau: out.tau, trans: (-out.tau).exp() },
                depth_t: out.depth_t,
                taken: 0,
                stop_tau,
                depth_tau,
            };
            let more = if packets { super::packet::march(&run, tf, &mut m) } else { march_scalar(&run, tf, &mut m) };
            out.rgb = m.light.rgb;
            out.tau = m.light.tau;
            out.depth_t = m.depth_t;
            out.samples += m.taken;
            more
        });
    }
}

/// One brick's part of a ray: `n` segments of length `dt` from `ta`, with
/// positions in cells from the brick's corner, `p(t) = p0 + t·dp`, so a
/// sample costs three multiply-adds to place.
pub(super) struct BrickRun<'a> {
    pub vb: &'a VertexBox,
    pub p0: [f64; 3],
    pub dp: [f64; 3],
    pub ta: f64,
    pub dt: f64,
    pub n: u64,
}

impl<'a> BrickRun<'a> {
    fn new(vb: &'a VertexBox, ray: &Ray, ta: f64, dt: f64, n: u64) -> Self {
        let p0 = [0, 1, 2].map(|a| (ray.origin[a] - vb.left_edge[a]) * vb.inv_cell[a]);
        let dp = [0, 1, 2].map(|a| ray.dir[a] * vb.inv_cell[a]);
        BrickRun { vb, p0, dp, ta, dt, n }
    }

    /// The cell holding sample `i` and the fractions inside it.
    #[inline(always)]
    pub fn locate(&self, i: u64) -> ([i64; 3], [f32; 3]) {
        let t = self.ta + i as f64 * self.dt;
        let (p0, dp) = (self.p0, self.dp);
        self.vb.locate([p0[0] + t * dp[0], p0[1] + t * dp[1], p0[2] + t * dp[2]])
    }

    /// The field at sample `i`.
    #[inline(always)]
    pub fn value(&self, i: u64) -> f32 {
        let (c, f) = self.locate(i);
        self.vb.sample_cell(c, f)
    }

    /// If sample `i` (in cell `c`) lies in an empty block, the index of the
    /// last sample before the block's exit when that is beyond `i` (rounded
    /// down a little, so no sample outside the block is passed).
    #[inline]
    pub fn skip_empty(&self, c: [i64; 3], i: u64) -> Option<u64> {
        let blocks = self.vb.empty_blocks.as_ref()?;
        if i >= self.n || !blocks.is_empty(c) {
            return None;
        }
        let last = ((self.vb.block_exit(c, self.p0, self.dp) - self.ta) / self.dt - 1e-6).floor();
        (last > i as f64).then(|| (last as u64).min(self.n))
    }
}

/// A ray's state while it crosses one brick.
pub(super) struct March {
    pub light: Light,
    /// Where the optical depth reached `depth_tau`, once it has.
    pub depth_t: Option<f64>,
    /// Samples taken in this brick.
    pub taken: u64,
    pub stop_tau: f64,
    pub depth_tau: f64,
}

impl March {
    /// Integrates segment `i` of `run` (values `sf` → `sb`) by the scalar
    /// segment integrator; false once the ray is opaque enough to stop.
    #[inline(always)]
    pub fn segment(&mut self, run: &BrickRun, tf: &TransferFunction, i: u64, sf: &Sample, sb: &Sample) -> bool {
        if let Some(u) = tf.integrate_between(sf, sb, run.dt, &mut self.light, self.depth_tau) {
            if self.depth_t.is_none() {
                self.depth_t = Some(run.ta + i as f64 * run.dt + u);
            }
        }
        self.light.tau <= self.stop_tau
    }
}

/// The reference march: segment by segment through the brick, each by the
/// scalar segment integrator. False once the ray stops.
pub(super) fn march_scalar(run: &BrickRun, tf: &TransferFunction, m: &mut March) -> bool {
    let n = run.n;
    let (c, f) = run.locate(0);
    let mut s_front = tf.sample(run.vb.sample_cell(c, f));
    m.taken += 1;
    let mut i = 0u64; // the front sample's index
    if let Some(j) = run.skip_empty(c, 0) {
        i = j;
        s_front = tf.sample(run.value(i));
        m.taken += 1;
    }
    while i < n {
        let (c, f) = run.locate(i + 1);
        let s_back = tf.sample(run.vb.sample_cell(c, f));
        m.taken += 1;
        if !m.segment(run, tf, i, &s_front, &s_back) {
            return false;
        }
        i += 1;
        s_front = s_back;
        // Segments wholly inside an empty block add exactly nothing
        // (both ends' values lie in the block's range, where the
        // transfer function is zero): go on from the last sample
        // before the block's exit.
        if let Some(j) = run.skip_empty(c, i) {
            i = j;
            s_front = tf.sample(run.value(i));
            m.taken += 1;
        }
    }
    true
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
