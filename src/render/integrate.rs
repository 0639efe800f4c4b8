//! Emission–absorption integration along one ray (Max 1995), front to back
//! through the kD-tree's bricks.
//!
//! Each brick's part of the ray is cut at the points of a lattice of step
//! `σ h / density` along the ray (`h` = the brick's smallest cell edge,
//! `density` = segments per local cell, `σ` = the brick's step scale: 1,
//! or 2 or 4 where the field is smooth enough, `bricks::step_scale`),
//! anchored in the scene: lattice
//! point `k` lies at `t_ref + k·step`, where `t_ref` is the foot of the
//! domain's centre on the ray. The brick's segments are the lattice
//! intervals, the first and last cut short by the brick's faces. Because
//! the lattice is fixed in the scene, not in the brick's entry point or
//! length, every sample moves continuously with the camera: an animation
//! does not flicker as rays cross from one segment count to the next (with
//! `n = ceil(length / step)` equal segments, a 1e-9 camera move could
//! change a pixel by 1e-3), and at one density the levels' lattices nest.
//! The field is sampled at the segment ends; along a segment the scaled value is taken to vary linearly between
//! its two samples, and the segment is integrated exactly for that model
//! and the piecewise-linear transfer function (pre-integration, see
//! `transfer/segment.rs` and docs/rendering.md): a narrow transfer-function
//! layer that the field sweeps through inside a segment is integrated, not
//! point-sampled. What remains is the error of the linear model of the
//! trilinear field between samples, second order in the segment length.
//!
//! Transmittance is kept as the accumulated optical depth τ (T = e^(−τ)),
//! which cannot underflow to a wrong value, and re-derived from it at every
//! brick. Because the lattice follows the scene and the brick boundaries,
//! not the image plane, the image does not depend on the image-plane depth,
//! and it converges as `density` grows.
//!
//! Early termination: the ray stops once T < `min_transmittance` (default
//! 1e-4); what it leaves out is at most that fraction of what lies behind.

use super::bricks::BuiltBrick;
use super::column::BrickColumn;
use super::kdtree::Occupancy;
use super::reconstruct::{CellBits, Reconstruction, VertexBox, BLOCK};
use super::volume::Volume;
use crate::camera::Ray;
use crate::transfer::segment::{constant_segment, Sample};
use crate::transfer::{Light, TransferFunction};

/// Integration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrator {
    /// Segments per cell of the level being crossed (per `σ` cells in a
    /// brick of step scale `σ`, with `adaptive_step`).
    pub step_density: f64,
    /// Stop a ray once its transmittance falls below this.
    pub min_transmittance: f64,
    /// Which implementation of the inner loop marches the rays.
    pub kernel: Kernel,
    /// Whether bricks where the field is smooth take the coarser steps
    /// their `step_scale` allows (`bricks::step_scale`); off, every brick
    /// without sharp blocks steps `h / step_density` (bricks with them
    /// take `bricks::SHARP_STEP_SCALE` of it either way).
    pub adaptive_step: bool,
    /// Adaptive pixels: a block of pixels whose traced corners agree to
    /// this fraction of the frame's peak is interpolated (`pixels.rs`); 0
    /// traces every pixel.
    pub pixel_tolerance: f64,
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

/// The default step density: two segments per cell, with refinement of
/// curved segments near sharp transfer-function features. From the error
/// study in docs/performance.md: the lowest density tried with ≤ 1 %
/// relative L1 and ≤ 2 % of the peak in every transfer-function class on
/// every dataset, turbulent data included (at 1 they miss there: 4.5 % of
/// the peak on narrow layers, 1.1 % L1 on wide ones).
pub const DEFAULT_STEP_DENSITY: f64 = 2.0;
/// The default `min_transmittance`: a ray stops once less than 1e-4 of
/// the light behind it would get through (its optical depth passes
/// ln 10⁴ ≈ 9.2), far below what an image shows.
pub const DEFAULT_MIN_TRANSMITTANCE: f64 = 1e-4;

impl Default for Integrator {
    fn default() -> Self {
        Integrator {
            step_density: DEFAULT_STEP_DENSITY,
            min_transmittance: DEFAULT_MIN_TRANSMITTANCE,
            kernel: Kernel::default(),
            adaptive_step: true,
            pixel_tolerance: super::pixels::DEFAULT_PIXEL_TOLERANCE,
        }
    }
}

/// The optical depths at which a ray stops (`min_transmittance`) and at
/// which the depth AOV is recorded, worked out once for a film of rays
/// (a logarithm per ray was 1.4 % of a render's instructions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Taus {
    /// `−ln(min_transmittance)`.
    pub stop: f64,
    /// `−ln(1 − depth opacity)`, ∞ without the depth AOV.
    pub depth: f64,
}

impl Taus {
    /// The thresholds of `it`, with the depth AOV's at `depth`.
    pub fn new(it: &Integrator, depth: f64) -> Taus {
        Taus { stop: -it.min_transmittance.ln(), depth }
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
    /// The ray's opacity, `1 − e^(−τ)` (the pixel's alpha), computed
    /// without cancellation for small τ.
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
    /// resident. For a ray or a few (it finds the occupied subtrees each
    /// call); a film of rays takes [`Volume::occupancy`] once and
    /// [`Volume::integrate_pass`] per ray.
    pub fn integrate_with_depth(&self, ray: &Ray, it: &Integrator, depth_tau: f64) -> RayResult {
        let mut out = RayResult::default();
        let taus = Taus::new(it, depth_tau);
        self.integrate_pass(ray, it, taus, &self.bricks, &self.occupancy(&self.bricks), &mut out);
        out
    }

    /// Which of the tree's subtrees hold a brick with data in `data`, for
    /// [`Volume::integrate_pass`] (computed once per pass, not per ray).
    pub fn occupancy(&self, data: &[BuiltBrick]) -> Occupancy {
        self.tree.occupancy(|b| data[b as usize].is_some())
    }

    /// Continues `out` through the bricks that have data in `data` (indexed
    /// by brick; `occupied` is [`Volume::occupancy`] of it), front to back.
    /// Bricks without data are passed over, and subtrees without any in one
    /// step: a ray integrated pass by pass over batches taken in the view's
    /// front-to-back order performs exactly the operations of one pass over
    /// all bricks, so the result is bit-identical.
    pub fn integrate_pass(
        &self,
        ray: &Ray,
        it: &Integrator,
        taus: Taus,
        data: &[BuiltBrick],
        occupied: &Occupancy,
        out: &mut RayResult,
    ) {
        #[cfg(target_arch = "x86_64")]
        if super::packet::available() {
            // SAFETY: the CPU has AVX2 and FMA.
            return unsafe { self.integrate_pass_avx2(ray, it, taus, data, occupied, out) };
        }
        self.integrate_pass_baseline(ray, it, taus, data, occupied, out)
    }

    /// [`Volume::integrate_pass`] as baseline code, for any CPU. Its twin
    /// `integrate_pass_avx2` repeats these lines on purpose: the callback
    /// must be written in each to be compiled with that function's
    /// features (building the `RayPass` once before the dispatch instead
    /// cost 1.3 % more instructions, docs/performance.md).
    fn integrate_pass_baseline(
        &self,
        ray: &Ray,
        it: &Integrator,
        taus: Taus,
        data: &[BuiltBrick],
        occupied: &Occupancy,
        out: &mut RayResult,
    ) {
        let Some(pass) = RayPass::new(self, ray, it, taus, data, out) else { return };
        let (t0, t1) = pass.span;
        self.tree.traverse(Some(occupied), ray.origin, ray.dir, t0, t1, &mut |b, ta, tb| pass.brick(b, ta, tb, out));
    }

    /// [`Volume::integrate_pass`] compiled for AVX2 and FMA. The traversal
    /// and the callback defined here (a closure takes the features of the
    /// function it is written in) get the VEX encodings and `roundsd` for
    /// each brick run's `floor` and `ceil`, which baseline x86-64 calls out
    /// for. No operation changes (Rust never fuses a multiply and an add on
    /// its own), so the light is the same bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn integrate_pass_avx2(
        &self,
        ray: &Ray,
        it: &Integrator,
        taus: Taus,
        data: &[BuiltBrick],
        occupied: &Occupancy,
        out: &mut RayResult,
    ) {
        let Some(pass) = RayPass::new(self, ray, it, taus, data, out) else { return };
        let (t0, t1) = pass.span;
        self.tree.traverse(Some(occupied), ray.origin, ray.dir, t0, t1, &mut |b, ta, tb| pass.brick(b, ta, tb, out));
    }
}

/// One ray's pass through the bricks of a batch ([`Volume::integrate_pass`]):
/// what each of its brick runs needs.
struct RayPass<'a> {
    vol: &'a Volume,
    ray: &'a Ray,
    it: &'a Integrator,
    data: &'a [BuiltBrick],
    lattice: Lattice,
    /// The axis of an axis-aligned emission-only ray, whose bricks may be
    /// taken in closed form.
    axis: Option<usize>,
    packets: bool,
    taus: Taus,
    /// The ray's parameters where it enters and leaves the domain.
    span: (f64, f64),
}

impl<'a> RayPass<'a> {
    /// None when the ray has already stopped or misses the domain.
    #[inline(always)]
    fn new(
        vol: &'a Volume,
        ray: &'a Ray,
        it: &'a Integrator,
        taus: Taus,
        data: &'a [BuiltBrick],
        out: &RayResult,
    ) -> Option<Self> {
        if out.tau > taus.stop {
            return None;
        }
        let span = vol.clip(ray)?;
        let lattice = Lattice::new(ray, &vol.domain_left, &vol.domain_right);
        // Axis-aligned emission-only rays take whole bricks in closed form
        // where the emission is linear over them (`column.rs`); the scalar
        // kernel stays the march the packets are tested against.
        let closed_form = it.kernel == Kernel::Packets && vol.transfer.emission_only();
        let axis = if closed_form { super::column::axis_of(ray) } else { None };
        Some(RayPass { vol, ray, it, data, lattice, axis, packets: it.kernel.packets(), taus, span })
    }

    /// Continues `out` through brick `b`, entered at `ta` and left at `tb`;
    /// false once the ray stops.
    #[inline(always)]
    fn brick(&self, b: u32, ta: f64, tb: f64, out: &mut RayResult) -> bool {
        let RayPass { vol, ray, it, .. } = *self;
        let Taus { stop: stop_tau, depth: depth_tau } = self.taus;
        let tf = &vol.transfer;
        // No data: empty space (the transfer function is exactly zero
        // over the brick's values), or not this pass's brick.
        let Some(vb) = self.data[b as usize].as_deref() else { return true };
        if tb <= ta {
            return true;
        }
        let brick = &vol.tree.bricks()[b as usize];
        if let Some(rgb) = self
            .axis
            .and_then(|a| super::column::brick_light(vb, [brick.left_edge[a], brick.right_edge[a]], tf, ray, a, ta, tb))
        {
            (0..3).for_each(|c| out.rgb[c] += rgb[c]);
            out.samples += 1;
            return true;
        }
        if vb.reconstruction == Reconstruction::Cells {
            let mut m = March::starting(out, stop_tau, depth_tau);
            let more = super::cells::march_cells(vb, ray, ta, tb, tf, &mut m);
            m.finish(out);
            return more;
        }
        // Sharp bricks' finer step belongs to refinement, always on;
        // `adaptive_step` governs the coarser steps of smooth bricks.
        let scale = if it.adaptive_step || vb.sharp_blocks.is_some() { vb.step_scale } else { 1.0 };
        let step = self.lattice.step(vol.cell_size[brick.level] * scale / it.step_density);
        let run = BrickRun::new(vb, ray, ta, tb, self.lattice.base(ta, step), step);
        let mut m = March::starting(out, stop_tau, depth_tau);
        let more = if self.packets { super::packet::march(&run, tf, &mut m) } else { march_scalar(&run, tf, &mut m) };
        m.finish(out);
        more
    }
}

/// The bricks a ray crosses, front to back, with the ray's parameters in
/// each: see [`Volume::crossings`].
pub(crate) type Crossings = Vec<(u32, f64, f64)>;

impl Volume {
    /// Whether every ray of `cam` is an axis-aligned emission-only ray that
    /// [`Volume::integrate_columns`] can take (a planar camera looking
    /// along an axis, the packet kernel, a resident volume): such rays are
    /// parallel and enter every brick face at the same parameter, so the
    /// bricks and parameters of a tile of them can be found once.
    pub(crate) fn coherent_axis(&self, cam: &crate::camera::Camera, it: &Integrator) -> bool {
        let planar = matches!(cam.lens, crate::camera::Lens::Planar(_)) && cam.ods.is_none();
        let ray = cam.ray(0, 0);
        planar
            && self.resident
            && it.kernel == Kernel::Packets
            && self.transfer.emission_only()
            && ray.is_some_and(|r| super::column::axis_of(&r).is_some())
    }

    /// Every brick `ray` crosses (with data or not) and its parameters in
    /// them, as [`Volume::integrate_pass`] visits them, if they cover the
    /// ray's part inside the domain without a gap (each brick starts where
    /// the one before ends); `None` for a ray that misses the domain or
    /// crosses space no brick holds.
    pub(crate) fn crossings(&self, ray: &Ray) -> Option<Crossings> {
        let (t0, t1) = self.clip(ray)?;
        let mut out: Crossings = Vec::new();
        let mut end = t0;
        let mut gap = false;
        self.tree.traverse(None, ray.origin, ray.dir, t0, t1, &mut |b, ta, tb| {
            gap |= ta != end;
            end = tb;
            out.push((b, ta, tb));
            true
        });
        (!gap && end == t1).then_some(out)
    }

    /// The closed forms of the bricks with data among `crossings` (what
    /// [`Volume::crossings`] gives for `ray`), skipped as
    /// [`Volume::integrate_pass`] skips them, for every ray that crosses the
    /// same bricks at the same parameters along the same axis; `None` if
    /// one of them has to be marched.
    pub(crate) fn brick_columns(&self, ray: &Ray, crossings: &[(u32, f64, f64)]) -> Option<Vec<BrickColumn<'_>>> {
        let a = super::column::axis_of(ray)?;
        let bricks = self.tree.bricks();
        crossings
            .iter()
            .filter_map(|&(b, ta, tb)| Some((self.bricks[b as usize].as_deref()?, b, ta, tb)))
            .filter(|&(_, _, ta, tb)| tb > ta)
            .map(|(vb, b, ta, tb)| {
                let brick = &bricks[b as usize];
                BrickColumn::new(vb, [brick.left_edge[a], brick.right_edge[a]], &self.transfer, ray, a, ta, tb)
            })
            .collect()
    }

    /// Integrates `ray` through `columns` (from [`Volume::brick_columns`]
    /// for rays like it) into `out`: the operations of
    /// [`Volume::integrate_pass`] in its order, so the same bits. False
    /// (and `out` untouched) near a column that leaves the emission piece:
    /// the caller then integrates the ray the usual way.
    pub(crate) fn integrate_columns(&self, ray: &Ray, columns: &[BrickColumn], out: &mut RayResult) -> bool {
        let mut r = *out;
        for c in columns {
            let Some(rgb) = c.light(ray) else { return false };
            (0..3).for_each(|k| r.rgb[k] += rgb[k]);
            r.samples += 1;
        }
        *out = r;
        true
    }

    /// [`Volume::integrate_columns`] of four rays from their origins, in
    /// AVX2 lanes (`BrickColumn::light4`), each from an empty
    /// [`RayResult`]: the four results and the bits of the rays that must
    /// be integrated the usual way. `None` without AVX2.
    pub(crate) fn integrate_columns4(
        &self,
        origins: &[[f64; 3]; 4],
        columns: &[BrickColumn],
    ) -> Option<([RayResult; 4], u32)> {
        #[cfg(target_arch = "x86_64")]
        if super::packet::available() {
            // SAFETY: the CPU has AVX2.
            return Some(unsafe { columns4_avx2(origins, columns) });
        }
        let _ = (origins, columns);
        None
    }
}

/// [`Volume::integrate_columns4`] on a CPU with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn columns4_avx2(origins: &[[f64; 3]; 4], columns: &[BrickColumn]) -> ([RayResult; 4], u32) {
    use std::arch::x86_64::*;
    let mut rgb = [_mm256_setzero_pd(); 3];
    let mut refused = 0;
    for c in columns {
        // SAFETY: the CPU has AVX2 (this function's feature).
        let l = unsafe { c.light4(origins) };
        refused |= l.refused;
        // Lane by lane the sums `integrate_columns` takes.
        rgb = std::array::from_fn(|k| _mm256_add_pd(rgb[k], l.rgb[k]));
    }
    let mut lanes = [[0f64; 4]; 3];
    for (k, v) in rgb.iter().enumerate() {
        // SAFETY: a 4-double array.
        unsafe { _mm256_storeu_pd(lanes[k].as_mut_ptr(), *v) };
    }
    let samples = columns.len() as u64;
    let results = std::array::from_fn(|j| RayResult {
        rgb: [lanes[0][j], lanes[1][j], lanes[2][j]],
        samples,
        ..RayResult::default()
    });
    (results, refused)
}

/// The scene-anchored sample lattice of one ray (see the module notes).
struct Lattice {
    /// Ray parameter of the domain centre's foot on the ray.
    t_ref: f64,
    /// 1 / |dir|: world lengths to ray parameters.
    inv_speed: f64,
}

impl Lattice {
    #[inline(always)]
    fn new(ray: &Ray, lo: &[f64; 3], hi: &[f64; 3]) -> Self {
        let d = ray.dir;
        let speed2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]) - ray.origin[a]);
        let t_ref = (centre[0] * d[0] + centre[1] * d[1] + centre[2] * d[2]) / speed2;
        Lattice { t_ref, inv_speed: speed2.sqrt().recip() }
    }

    /// The lattice step in ray parameter for a world-length step.
    #[inline(always)]
    fn step(&self, world: f64) -> f64 {
        world * self.inv_speed
    }

    /// The last lattice point at or before `ta`.
    #[inline(always)]
    fn base(&self, ta: f64, step: f64) -> f64 {
        self.t_ref + ((ta - self.t_ref) / step).floor() * step
    }
}

/// One brick's part `[ta, tb]` of a ray, cut by the lattice `base + k·step`
/// into `n` segments: sample `i` lies at `t(i) = clamp(base + i·step, ta,
/// tb)`, so sample 0 is the entry, sample `n` the exit, and only the first
/// and last segments are shorter than `step`. Positions are in cells from
/// the brick's corner, `p(t) = p0 + t·dp`, so a sample costs three
/// multiply-adds to place.
pub(super) struct BrickRun<'a> {
    pub vb: &'a VertexBox,
    pub p0: [f64; 3],
    pub dp: [f64; 3],
    pub ta: f64,
    pub tb: f64,
    pub base: f64,
    pub step: f64,
    pub n: u64,
}

impl<'a> BrickRun<'a> {
    #[inline(always)]
    fn new(vb: &'a VertexBox, ray: &Ray, ta: f64, tb: f64, base: f64, step: f64) -> Self {
        let p0 = [0, 1, 2].map(|a| (ray.origin[a] - vb.left_edge[a]) * vb.inv_cell[a]);
        let dp = [0, 1, 2].map(|a| ray.dir[a] * vb.inv_cell[a]);
        let n = ((tb - base) / step).ceil().max(1.0) as u64;
        BrickRun { vb, p0, dp, ta, tb, base, step, n }
    }

    /// The ray parameter of sample `i`.
    #[inline(always)]
    pub fn t(&self, i: u64) -> f64 {
        (self.base + i as f64 * self.step).max(self.ta).min(self.tb)
    }

    /// In a brick with dark cells ([`VertexBox::dark_cells`]), from sample
    /// `i` on, walks the cells the ray crosses while they are dark (a
    /// cell-by-cell traversal, Amanatides & Woo 1987, testing a bit per
    /// cell): every segment inside them adds exactly nothing, and so does
    /// every piece refinement would cut one into. The last sample before
    /// the first cell that is not dark (at most `n`, the exit), when that
    /// is beyond `i`.
    #[inline]
    pub fn skip_dark_cells(&self, i: u64) -> Option<u64> {
        let bits = self.vb.dark_cells.as_ref()?;
        let (p0, dp, dims) = (self.p0, self.dp, self.vb.cells.dims);
        let (c, _) = self.locate(i);
        let at = bits.index(c);
        if !bits.has(at) {
            return None;
        }
        let Some(enter) = DarkWalk::new(c, at, p0, dp, bits).enter(bits, dims, self.tb) else {
            // Dark to the brick's exit (samples past its last cell are
            // clamped onto it).
            return Some(self.n);
        };
        // Rounded down a little: no sample past the dark cells' end is
        // passed (the faces' parameters carry a few ulps of rounding).
        let last = ((enter - self.base) / self.step - 1e-6).floor();
        (last > i as f64).then(|| (last as u64).min(self.n))
    }

    /// The dark window's margin, if the brick knows its slopes: how far
    /// (scaled units) inside the zero run that holds a front sample the
    /// next samples' values must lie ([`TransferFunction::zero_window`])
    /// for every segment between them to add exactly nothing. Half a
    /// step's change of the field (`rate · step / 2`, the rate from
    /// `VertexBox::slopes` along the ray's direction, a little generous for
    /// their rounding), and the samples' rounding: a point of a segment no
    /// longer than a step lies within half a step of one of its ends, so
    /// with both ends in the window the field along it stays in the run,
    /// and so do its pre-integrated light and any pieces refinement would
    /// cut it into. The same for every packet of the run.
    #[inline]
    pub fn dark_margin(&self) -> Option<f64> {
        let g = self.vb.slopes?;
        let rate = (0..3).map(|a| self.dp[a].abs() * g[a] as f64).sum::<f64>() * (1.0 + 1e-3);
        Some(0.5 * rate * self.step * (1.0 + 1e-4) + self.vb.rounding_margin())
    }

    /// Moves the front sample `i` (value `s`) over the segments that add
    /// exactly nothing ([`skip_dark_cells`](Self::skip_dark_cells)),
    /// sampling the field where it lands (counted in `m`) unless that is
    /// the exit. Whether it moved.
    #[inline(always)]
    pub(super) fn skip_ahead(&self, i: &mut u64, s: &mut f32, m: &mut March) -> bool {
        if *i >= self.n {
            return false;
        }
        let Some(j) = self.skip_dark_cells(*i) else { return false };
        *i = j;
        if j < self.n {
            *s = self.value(j);
            m.taken += 1;
        }
        true
    }

    /// The run's front sample, index and value: where the run starts in
    /// dark cells, where they end (`skip_ahead` samples it there), else at
    /// the entry. None when the run is dark to its exit: nothing to look up.
    #[inline(always)]
    pub(super) fn front(&self, m: &mut March) -> Option<(u64, f32)> {
        let (mut i, mut v) = (0, 0.0);
        if !self.skip_ahead(&mut i, &mut v, m) {
            v = self.value(0);
            m.taken += 1;
        } else if i >= self.n {
            return None;
        }
        Some((i, v))
    }

    /// The field at a third and two thirds along segment `i`.
    pub fn thirds(&self, i: u64) -> [f32; 2] {
        let (a, b) = (self.t(i), self.t(i + 1));
        [1.0 / 3.0, 2.0 / 3.0].map(|u| self.value_at(a + u * (b - a)))
    }

    /// The length (in ray parameter) of segment `i`, from sample `i` to `i + 1`.
    #[inline(always)]
    pub fn length(&self, i: u64) -> f64 {
        self.t(i + 1) - self.t(i)
    }

    /// The cell holding sample `i` and the fractions inside it.
    #[inline(always)]
    pub fn locate(&self, i: u64) -> ([i64; 3], [f32; 3]) {
        let t = self.t(i);
        let (p0, dp) = (self.p0, self.dp);
        self.vb.locate([p0[0] + t * dp[0], p0[1] + t * dp[1], p0[2] + t * dp[2]])
    }

    /// The field at ray parameter `t` (within the brick's part).
    pub fn value_at(&self, t: f64) -> f32 {
        let (p0, dp) = (self.p0, self.dp);
        let (c, f) = self.vb.locate([p0[0] + t * dp[0], p0[1] + t * dp[1], p0[2] + t * dp[2]]);
        self.vb.sample_cell(c, f)
    }

    /// Whether segment `i` starts in a sharp block (its segments are
    /// refined, `March::refined`). A segment of at most `BLOCK` cells stays
    /// within the block's neighbourhood, whose values the flag covers;
    /// longer ones (step densities below 1/`BLOCK`) are refined wherever
    /// the brick has a sharp block.
    #[inline]
    pub fn refines(&self, i: u64) -> bool {
        let Some(blocks) = &self.vb.sharp_blocks else { return false };
        self.refines_everywhere() || blocks.has(self.locate(i).0)
    }

    /// Whether the segments are longer than a block (along an axis), so
    /// [`refines`](Self::refines) holds wherever the brick has a sharp block.
    #[inline]
    pub fn refines_everywhere(&self) -> bool {
        self.step * self.dp.iter().fold(0.0f64, |m, d| m.max(d.abs())) > BLOCK as f64
    }

    /// The field at sample `i`.
    #[inline(always)]
    pub fn value(&self, i: u64) -> f32 {
        let (c, f) = self.locate(i);
        self.vb.sample_cell(c, f)
    }
}

/// The cell-by-cell walk of [`BrickRun::skip_dark_cells`] (Amanatides &
/// Woo 1987) from a dark cell: per axis, where the ray leaves the current
/// cell through the next face (ray parameter), how far apart those faces
/// are, and the step of the cell and of its bit.
struct DarkWalk {
    c: [i64; 3],
    at: i64,
    next: [f64; 3],
    apart: [f64; 3],
    dir: [i64; 3],
    stride: [i64; 3],
}

impl DarkWalk {
    /// From cell `c` (bit `at`) of a brick whose positions (in cells) are
    /// `p0 + t·dp`.
    #[inline(always)]
    fn new(c: [i64; 3], at: i64, p0: [f64; 3], dp: [f64; 3], bits: &CellBits) -> Self {
        let mut w =
            DarkWalk { c, at, next: [f64::INFINITY; 3], apart: [f64::INFINITY; 3], dir: [0; 3], stride: [0; 3] };
        for a in 0..3 {
            if dp[a] != 0.0 {
                w.dir[a] = if dp[a] > 0.0 { 1 } else { -1 };
                w.next[a] = ((c[a] + (w.dir[a] > 0) as i64) as f64 - p0[a]) / dp[a];
                w.apart[a] = (1.0 / dp[a]).abs();
                w.stride[a] = w.dir[a] * bits.strides[a];
            }
        }
        w
    }

    /// The ray parameter where the ray enters the first cell that is not
    /// dark; None when it leaves the brick (of `dims` cells) or passes `tb`
    /// first.
    #[inline(always)]
    fn enter(self, bits: &CellBits, dims: [i64; 3], tb: f64) -> Option<f64> {
        #[cfg(target_arch = "x86_64")]
        return self.enter_masked(bits, dims, tb);
        #[cfg(not(target_arch = "x86_64"))]
        self.enter_branching(bits, dims, tb)
    }

    /// [`enter`](Self::enter) one axis at a time, branching on which face
    /// comes first (ties to the lowest axis): the reference.
    #[cfg_attr(target_arch = "x86_64", allow(dead_code))]
    fn enter_branching(mut self, bits: &CellBits, dims: [i64; 3], tb: f64) -> Option<f64> {
        loop {
            let a = if self.next[0] <= self.next[1] && self.next[0] <= self.next[2] {
                0
            } else if self.next[1] <= self.next[2] {
                1
            } else {
                2
            };
            let exit = self.next[a];
            self.c[a] += self.dir[a];
            if exit >= tb || self.c[a] < 0 || self.c[a] >= dims[a] {
                return None;
            }
            self.at += self.stride[a];
            self.next[a] += self.apart[a];
            if !bits.has(self.at) {
                return Some(exit);
            }
        }
    }

    /// [`enter`](Self::enter) with the axis chosen by masks, not branches:
    /// along an oblique ray it changes from cell to cell in no pattern a
    /// branch predictor learns (half the steps were mispredicted), and the
    /// faces' parameters stay in registers. Every axis takes the step
    /// masked to its share (an axis not stepped adds +0), so the result is
    /// [`enter_branching`](Self::enter_branching)'s bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn enter_masked(self, bits: &CellBits, dims: [i64; 3], tb: f64) -> Option<f64> {
        use std::arch::x86_64::*;
        let DarkWalk { mut c, mut at, next, apart, dir, stride } = self;
        // SAFETY: SSE2 is part of x86-64. (The scalar compares are
        // intrinsics so LLVM keeps them as masks; written as selects it
        // turns them back into branches.)
        unsafe {
            let mut n = next.map(|x| _mm_set_sd(x));
            let step = apart.map(|x| _mm_set_sd(x));
            let bits_of = |m: __m128d| _mm_cvtsi128_si64(_mm_castpd_si128(m));
            loop {
                // The axis whose face comes first, ties to the lowest.
                let (le01, le02, le12) = (_mm_cmple_sd(n[0], n[1]), _mm_cmple_sd(n[0], n[2]), _mm_cmple_sd(n[1], n[2]));
                let first = [
                    _mm_and_pd(le01, le02),
                    _mm_andnot_pd(le01, le12),
                    _mm_and_pd(_mm_cmplt_sd(n[2], n[0]), _mm_cmplt_sd(n[2], n[1])),
                ];
                let exit = _mm_cvtsd_f64(_mm_min_sd(n[0], _mm_min_sd(n[1], n[2])));
                let mut outside = false;
                for a in 0..3 {
                    let m = bits_of(first[a]);
                    c[a] += dir[a] & m;
                    at += stride[a] & m;
                    n[a] = _mm_add_sd(n[a], _mm_and_pd(step[a], first[a]));
                    // (A cell index below 0 wraps to one past any size.)
                    outside |= c[a] as u64 >= dims[a] as u64;
                }
                if exit >= tb || outside {
                    return None;
                }
                if !bits.has(at) {
                    return Some(exit);
                }
            }
        }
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
    /// The ray's state `out` in locals for one brick (registers, not
    /// memory). Transmittance as a running product, re-derived from τ at
    /// every brick so rounding cannot drift.
    #[inline(always)]
    pub fn starting(out: &RayResult, stop_tau: f64, depth_tau: f64) -> March {
        March {
            // e^(−0) is 1 exactly: most rays enter their first brick clear.
            light: Light { rgb: out.rgb, tau: out.tau, trans: if out.tau == 0.0 { 1.0 } else { (-out.tau).exp() } },
            depth_t: out.depth_t,
            taken: 0,
            stop_tau,
            depth_tau,
        }
    }

    /// Hands the state back to the ray at the brick's exit.
    #[inline(always)]
    pub fn finish(self, out: &mut RayResult) {
        out.rgb = self.light.rgb;
        out.tau = self.light.tau;
        out.depth_t = self.depth_t;
        out.samples += self.taken;
    }

    /// Integrates segment `i` of `run` (values `sf` → `sb`) by the scalar
    /// segment integrator, refined where it starts in a sharp block and is
    /// curved enough to need it (see [`TransferFunction::subdivisions`]);
    /// false once the ray is opaque enough to stop.
    #[inline(always)]
    pub fn segment(&mut self, run: &BrickRun, tf: &TransferFunction, i: u64, sf: &Sample, sb: &Sample) -> bool {
        let pieces = if run.refines(i) {
            self.taken += 2;
            tf.subdivisions(sf, run.thirds(i), sb)
        } else {
            1.0
        };
        self.integrate(run, tf, i, sf, sb, pieces, cut_values)
    }

    /// Integrates segment `i` in `pieces` (`segment`'s refinement, decided
    /// by the caller; `cuts` samples the field where it cuts); false once
    /// the ray is opaque enough to stop.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn integrate(
        &mut self,
        run: &BrickRun,
        tf: &TransferFunction,
        i: u64,
        sf: &Sample,
        sb: &Sample,
        pieces: f64,
        cuts: CutValues,
    ) -> bool {
        let (t, len) = (run.t(i), run.length(i));
        if pieces > 1.0 {
            self.refined(run, tf, t, len, sf, sb, pieces, cuts);
        } else if let Some(u) = tf.integrate_between(sf, sb, len, &mut self.light, self.depth_tau) {
            if self.depth_t.is_none() {
                self.depth_t = Some(t + u);
            }
        }
        self.light.tau <= self.stop_tau
    }

    /// A curved segment near a sharp feature, integrated in pieces of the
    /// trilinear field `len / m` long from the front, the last one the
    /// remainder: as `m` passes a whole number the remainder shrinks to
    /// nothing before a piece is added, so the light is continuous in `m`,
    /// hence in the camera, at `ceil(m)` pieces.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn refined(
        &mut self,
        run: &BrickRun,
        tf: &TransferFunction,
        t: f64,
        len: f64,
        sf: &Sample,
        sb: &Sample,
        m: f64,
        cuts: CutValues,
    ) {
        let step = len / m;
        // The interior cut points, each `along` the segment, at ray
        // parameter `at` (`m` is at most MAX_SUBDIVISIONS).
        let n = (m.ceil() as usize - 1).min(MAX_CUTS);
        let (mut along, mut at, mut value) = ([0f64; MAX_CUTS], [0f64; MAX_CUTS], [0f32; MAX_CUTS]);
        for k in 0..n {
            along[k] = ((k + 1) as f64 * step).min(len);
            at[k] = t + along[k];
        }
        cuts(run, &at[..n], &mut value[..n]);
        self.taken += n as u64;
        let mut front = *sf;
        let mut u = 0.0;
        for k in 0..=n {
            let (back, next) = if k < n { (tf.sample(value[k]), along[k]) } else { (*sb, len) };
            if let Some(d) = tf.integrate_between(&front, &back, next - u, &mut self.light, self.depth_tau) {
                self.depth_t.get_or_insert(t + u + d);
            }
            if self.light.tau > self.stop_tau {
                return;
            }
            (front, u) = (back, next);
        }
    }
}

/// Most cut points of a refined segment (`MAX_SUBDIVISIONS` pieces).
const MAX_CUTS: usize = crate::transfer::segment::MAX_SUBDIVISIONS as usize - 1;

/// Samples the field of a run at ray parameters `at` into `out` (the cut
/// points of a refined segment).
pub(super) type CutValues = fn(&BrickRun, &[f64], &mut [f32]);

/// [`CutValues`] one point at a time, as the reference does.
pub(super) fn cut_values(run: &BrickRun, at: &[f64], out: &mut [f32]) {
    for (o, &t) in out.iter_mut().zip(at) {
        *o = run.value_at(t);
    }
}

/// The reference march: segment by segment through the brick, each by the
/// scalar segment integrator. False once the ray stops.
pub(super) fn march_scalar(run: &BrickRun, tf: &TransferFunction, m: &mut March) -> bool {
    let n = run.n;
    // `i`: the front sample's index.
    let Some((mut i, v)) = run.front(m) else { return true };
    let mut s_front = tf.sample(v);
    while i < n {
        let mut v = run.value(i + 1);
        let s_back = tf.sample(v);
        m.taken += 1;
        if !m.segment(run, tf, i, &s_front, &s_back) {
            return false;
        }
        i += 1;
        s_front = if run.skip_ahead(&mut i, &mut v, m) { tf.sample(v) } else { s_back };
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 copy of the walk (`integrate_pass_avx2`) performs the
    /// baseline walk's operations: on rays in every direction through a
    /// three-level hierarchy, with both kernels, the depth AOV, a colormap,
    /// narrow layers and an emission-only projection (axis-aligned rays
    /// included, for the bricks taken in closed form), every result is the
    /// same bit for bit. It would fail if either copy rounded differently,
    /// e.g. with a fused multiply-add.
    #[test]
    fn the_avx2_walk_gives_the_baseline_walk_s_bits() {
        if !super::super::packet::available() {
            return; // tests/packets.rs asserts that this machine has AVX2 and FMA
        }
        let h = crate::amr::synthetic::generate("gauss:16", &crate::amr::Selection::all()).unwrap();
        let functions = [
            "scale = \"log\"\nrange = [-3.5, 3.5]\ncolormap = { name = \"inferno\", emission = 1.0, absorption = 0.5 }",
            "scale = \"log\"\nrange = [-3.5, 3.5]\nlayers = [{ center = -1.0, width = 0.007, emission = 20.0, \
             absorption = 4.0, color = [1.0, 0.5, 0.2] }, { center = 0.5, width = 0.007, emission = 40.0, \
             absorption = 8.0, color = [0.2, 0.5, 1.0] }]",
            "scale = \"linear\"\nrange = [0.0, 1e4]\nmode = \"emission-only\"\npoints = [{ value = 0.0, \
             emission = [0, 0, 0], absorption = 0.0 }, { value = 1e4, emission = [1e4, 1e4, 1e4], absorption = 0.0 }]",
        ];
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut unit = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut lit = 0;
        for text in functions {
            let spec: crate::transfer::TransferSpec = toml::from_str(text).unwrap();
            let tf = TransferFunction::from_spec(&spec).unwrap();
            let vol = super::super::prepare(&h, "density", tf).unwrap();
            let occupied = vol.occupancy(&vol.bricks);
            for kernel in [Kernel::Packets, Kernel::Scalar] {
                let it = Integrator { kernel, ..Integrator::default() };
                let taus = Taus::new(&it, 0.7);
                for k in 0..400 {
                    // Aimed at a point of the domain from outside it; every
                    // fourth ray along an axis.
                    let target = [unit(), unit(), unit()];
                    let dir = if k % 4 == 0 {
                        let mut d = [0.0; 3];
                        d[k / 4 % 3] = if k % 8 == 0 { 1.0 } else { -1.0 };
                        d
                    } else {
                        let d = [unit() - 0.5, unit() - 0.5, unit() - 0.5];
                        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                        d.map(|c| c / n)
                    };
                    let origin = [0, 1, 2].map(|a| target[a] - 2.0 * dir[a]);
                    let ray = Ray { origin, dir, t0: 0.0, t1: f64::INFINITY };
                    let (mut a, mut b) = (RayResult::default(), RayResult::default());
                    vol.integrate_pass_baseline(&ray, &it, taus, &vol.bricks, &occupied, &mut a);
                    // SAFETY: the CPU has AVX2 and FMA (checked above).
                    unsafe { vol.integrate_pass_avx2(&ray, &it, taus, &vol.bricks, &occupied, &mut b) };
                    let bits = |r: &RayResult| {
                        (r.rgb.map(f64::to_bits), r.tau.to_bits(), r.depth_t.map(f64::to_bits), r.samples)
                    };
                    assert_eq!(bits(&a), bits(&b), "{text}, {kernel:?}, ray {ray:?}");
                    lit += (a.rgb[0] > 0.0) as usize;
                }
            }
        }
        assert!(lit > 1500, "only {lit} of 2400 rays picked up light");
    }

    /// A wavy field over a 16 × 12 × 20 brick (unit cells), its slopes
    /// known, and three narrow layers over its values; `wave` the
    /// frequency of its waves (per cell).
    fn wavy_brick(wave: f64) -> (VertexBox, TransferFunction) {
        use crate::amr::IndexBox;
        use crate::transfer::spec::{LayerSpec, TransferSpec};
        let dims = [16i64, 12, 20];
        let (sx, sy) = (((dims[1] + 1) * (dims[2] + 1)) as usize, (dims[2] + 1) as usize);
        let count = (dims[0] + 1) as usize * sx;
        let values: Vec<f32> = (0..count)
            .map(|o| {
                let (i, j, k) = ((o / sx) as f64, ((o % sx) / sy) as f64, (o % sy) as f64);
                (0.11 * i + 0.07 * j - 0.05 * k + 0.3 * (wave * (i + 0.75 * k)).sin() * (1.25 * wave * j).cos()) as f32
            })
            .collect();
        let range = values.iter().fold([f32::INFINITY, f32::NEG_INFINITY], |[lo, hi], &v| [lo.min(v), hi.max(v)]);
        let vb = VertexBox::trilinear(IndexBox::new([0, 0, 0], dims), values, range);
        let mut spec = TransferSpec::bare([-1.0, 2.0]);
        for c in [-0.4, 0.5, 1.1] {
            spec.layers.push(LayerSpec::plain(c, 0.01));
        }
        let tf = TransferFunction::from_spec(&spec).unwrap();
        // Marked as the renderer marks its bricks (sharp blocks, slopes,
        // dark cells).
        let vb = crate::render::bricks::keep(vb, &tf, true).unwrap();
        assert!(vb.slopes.is_some() && vb.dark_cells.is_some());
        (std::sync::Arc::unwrap_or_clone(vb), tf)
    }

    /// The masked walk over dark cells enters where the branching walk
    /// (the reference) does, at the same ray parameter bit for bit: along
    /// random rays, and along axes and diagonals from cell centres, where
    /// faces tie.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_masked_dark_walk_enters_where_the_branching_walk_does() {
        let (vb, _) = wavy_brick(0.4);
        let bits = vb.dark_cells.as_ref().unwrap();
        let dims = vb.cells.dims;
        let (mut walks, mut entered, mut long) = (0, 0, 0);
        let mut check = |run: &BrickRun| {
            for i in 0..run.n {
                let (c, _) = run.locate(i);
                let at = bits.index(c);
                if !bits.has(at) {
                    continue;
                }
                let walk = || DarkWalk::new(c, at, run.p0, run.dp, bits);
                let want = walk().enter_branching(bits, dims, run.tb);
                let got = walk().enter_masked(bits, dims, run.tb);
                assert_eq!(
                    got.map(f64::to_bits),
                    want.map(f64::to_bits),
                    "sample {i} of {:?} + t {:?}",
                    run.p0,
                    run.dp
                );
                walks += 1;
                entered += want.is_some() as usize;
                long += want.is_some_and(|t| t > run.t(i) + 3.0) as usize;
            }
        };
        random_runs(&vb, 300, 0.45, &mut check);
        let dirs =
            [[1., 0., 0.], [0., -1., 0.], [0., 0., 1.], [1., 1., 0.], [0., -1., 1.], [1., -1., 1.], [-1., -1., -1.]];
        for (k, d) in dirs.iter().enumerate() {
            let norm = d.iter().map(|v: &f64| v * v).sum::<f64>().sqrt();
            for o in 0..40 {
                let origin = [0, 1, 2].map(|a| ((o * (a + 3) + k) as i64 % dims[a]) as f64 + 0.5);
                let ray = Ray { origin, dir: d.map(|v| v / norm), t0: 0.0, t1: f64::INFINITY };
                let exit = (0..3)
                    .filter(|&a| ray.dir[a] != 0.0)
                    .map(|a| if ray.dir[a] > 0.0 { dims[a] as f64 - origin[a] } else { -origin[a] } / ray.dir[a])
                    .fold(f64::INFINITY, f64::min);
                check(&BrickRun::new(&vb, &ray, 0.0, exit, 0.0, 0.3));
            }
        }
        // The test means something: walks that end inside the brick, and
        // walks over more than three cells.
        assert!(walks > 2000 && entered > walks / 4 && long > 200, "{walks} walks, {entered} entered, {long} long");
    }

    /// Random rays through `vb`, each with a random step of up to `longest`
    /// cells, as brick runs.
    fn random_runs(vb: &VertexBox, count: usize, longest: f64, mut visit: impl FnMut(&BrickRun)) {
        let dims = vb.cells.dims;
        let mut state = 0x5EEDu64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..count {
            let d = [uniform() - 0.5, uniform() - 0.5, uniform() - 0.5];
            let norm = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            let ray = Ray {
                origin: [0, 1, 2].map(|a| uniform() * dims[a] as f64),
                dir: d.map(|v| v / norm),
                t0: 0.0,
                t1: f64::INFINITY,
            };
            let step = 0.05 + (longest - 0.05) * uniform();
            // To where the ray leaves the brick (at most 12 cells on), as
            // the traversal hands a brick its part of a ray.
            let exit = (0..3)
                .map(|a| {
                    if ray.dir[a] > 0.0 {
                        (dims[a] as f64 - ray.origin[a]) / ray.dir[a]
                    } else {
                        -ray.origin[a] / ray.dir[a]
                    }
                })
                .fold(12.0f64, f64::min);
            visit(&BrickRun::new(vb, &ray, 0.0, exit, 0.0, step));
        }
    }

    /// Asserts that the stretch of `run` from sample `i` to `j` holds only
    /// values that map to nothing (257 of them along it) and that each of
    /// its segments integrates to exactly nothing.
    fn assert_dark(run: &BrickRun, tf: &TransferFunction, i: u64, j: u64) {
        let (a, b) = (run.t(i), run.t(j));
        for q in 0..=256 {
            let v = run.value_at(a + (b - a) * q as f64 / 256.0);
            assert!(tf.zero_window(v, 0.0).is_some(), "value {v} at {q}/256 of samples {i}..{j}");
        }
        for k in i..j {
            let mut light = Light { rgb: [0.0; 3], tau: 0.0, trans: 1.0 };
            let (sf, sb) = (tf.sample(run.value(k)), tf.sample(run.value(k + 1)));
            tf.integrate_between(&sf, &sb, run.length(k), &mut light, f64::INFINITY);
            assert_eq!((light.rgb, light.tau, light.trans), ([0.0; 3], 0.0, 1.0), "segment {k}");
        }
    }

    /// `skip_dark_cells` steps only over values that map to nothing: on a
    /// wavy field with narrow layers, every value densely sampled along a
    /// stretch it skips lies where the transfer function is zero, and the
    /// segments there integrate to exactly nothing. And the dark cells are
    /// those whose eight vertices lie in one zero run (clear of its ends
    /// by the rounding margin), as a brute-force look at every cell finds.
    #[test]
    fn skipped_stretches_hold_only_values_that_map_to_nothing() {
        let (vb, tf) = wavy_brick(0.4);
        let bits = vb.dark_cells.as_ref().unwrap();
        let d = vb.cells.dims;
        let (sx, sy) = (((d[1] + 1) * (d[2] + 1)) as usize, (d[2] + 1) as usize);
        let margin = vb.rounding_margin();
        let mut dark_cells = 0;
        for c in (0..d[0]).flat_map(|i| (0..d[1]).flat_map(move |j| (0..d[2]).map(move |k| [i, j, k]))) {
            let o = c[0] as usize * sx + c[1] as usize * sy + c[2] as usize;
            let corners = [0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1].map(|q| vb.values[o + q]);
            let runs = corners.map(|v| tf.zero_window(v, margin));
            let dark = runs.iter().all(|r| r.is_some() && *r == runs[0]);
            assert_eq!(bits.has(bits.index(c)), dark, "cell {c:?}, corners {corners:?}");
            dark_cells += dark as usize;
        }
        let (mut skips, mut skipped) = (0, 0);
        random_runs(&vb, 200, 0.45, |run| {
            for i in 0..run.n {
                let Some(j) = run.skip_dark_cells(i) else { continue };
                assert!(j > i && j <= run.n);
                skips += 1;
                skipped += j - i;
                assert_dark(run, &tf, i, j);
            }
        });
        // The test means something: the field crosses the layers, and
        // stretches between them are stepped over.
        let cells = (d[0] * d[1] * d[2]) as usize;
        assert!(dark_cells > cells / 2 && dark_cells < cells, "{dark_cells} of {cells} cells dark");
        assert!(skips > 500 && skipped > 4 * skips, "{skips} skips over {skipped} segments");
    }

    /// Marching a brick with its dark cells gives the scalar kernel's
    /// light bit for bit as marching it without them (the cells passed add
    /// exactly zero, and f64 sums of zeros change nothing), and the packet
    /// kernel's to its f32 rounding; on rays that cross the layers, so
    /// there is light to get wrong.
    #[test]
    fn dark_cells_change_no_ray_s_light() {
        let (vb, tf) = wavy_brick(0.4);
        let plain = VertexBox { dark_cells: None, ..vb.clone() };
        let (mut lit, mut walked) = (0, 0);
        random_runs(&vb, 300, 0.45, |run| {
            let bare = BrickRun { vb: &plain, ..*run };
            let light = |r: &BrickRun, packets: bool| {
                let mut m = March::starting(&RayResult::default(), f64::INFINITY, f64::INFINITY);
                if packets {
                    super::super::packet::march(r, &tf, &mut m);
                } else {
                    march_scalar(r, &tf, &mut m);
                }
                (m.light.rgb, m.light.tau, m.taken)
            };
            let (with, without) = (light(run, false), light(&bare, false));
            assert_eq!((with.0, with.1), (without.0, without.1), "scalar kernel");
            let (with, without) = (light(run, true), light(&bare, true));
            for c in 0..3 {
                assert!((with.0[c] - without.0[c]).abs() <= 1e-6 * without.0[c].abs().max(1e-30), "packets {c}");
            }
            lit += (without.1 > 0.0) as usize;
            walked += (with.2 < without.2) as usize;
        });
        assert!(lit > 100 && walked > 100, "{lit} rays lit, {walked} of them walked over dark cells");
    }

    /// A packet whose eight samples lie in the dark window of its front
    /// sample (`dark_margin`, tested as the packet kernel tests it) holds
    /// only values that map to nothing; and the window is no formality:
    /// it passes packets the dark cells stop short of.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn packets_in_the_dark_window_hold_only_values_that_map_to_nothing() {
        if !crate::render::packet::available() {
            return;
        }
        // Waves short enough that a segment with both ends in the run can
        // bend into a layer: without the half step's margin the window
        // passes such packets (and this test fails).
        let (vb, tf) = wavy_brick(1.3);
        let (mut dark, mut short) = (0, 0);
        random_runs(&vb, 400, 1.5, |run| {
            let margin = run.dark_margin().unwrap();
            for i in 0..run.n.saturating_sub(8) {
                let Some(w) = tf.zero_window(run.value(i), margin) else { continue };
                let values: [f32; 8] = std::array::from_fn(|k| run.value(i + 1 + k as u64));
                // SAFETY: AVX2 and FMA are there (checked above); an 8-float array.
                if !unsafe { tf.all_within(std::arch::x86_64::_mm256_loadu_ps(values.as_ptr()), w) } {
                    continue;
                }
                dark += 1;
                short += run.skip_dark_cells(i).is_none_or(|j| j < i + 8) as usize;
                assert_dark(run, &tf, i, i + 8);
            }
        });
        assert!(dark > 500 && short > dark / 4, "{dark} dark packets, {short} of them past the skips");
    }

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
