//! Transfer functions: field value → RGB emission and absorption per unit length.
//!
//! A transfer function is defined on the *scaled* value `s` of a field value `v`:
//! `s = log10(v)` (`scale = "log"`) or `s = v` (`scale = "linear"`), see
//! [`TransferFunction::to_scaled`]. It returns `(ε_r, ε_g, ε_b, κ)`: emission per unit length
//! in three channels and absorption (extinction) per unit length, both in scene units, as the
//! emission–absorption integrator needs them (see `docs/transfer.md`).
//!
//! # Scene file
//!
//! ```toml
//! [transfer]
//! scale = "log"                    # "log" (log10 of the field) or "linear"
//! range = [-3.0, 3.0]              # [lo, hi] in scaled units
//! mode = "emission-absorption"     # default; or "emission-only" (κ forced to 0)
//! layers = [{ center = 0.5, width = 0.05, color = [1.0, 0.6, 0.2], emission = 5.0, absorption = 1.0 },
//!           { center = 1.5, width = 0.05, colormap = "inferno", emission = 5.0, absorption = 1.0 }]
//! colormap = { name = "viridis", emission = 1.0, absorption = 0.5 }
//! points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 },
//!           { value = 10.0, emission = [10, 10, 10], absorption = 0.0 }]
//! # table_size = 4096
//! ```
//!
//! Any combination of `layers`, `colormap` and `points` may be given (at least one); their
//! emission and absorption **add**. With `t = (s - lo) / (hi - lo)`:
//!
//! * **Gaussian layer**: `g(s) = exp(-(s - center)² / (2 width²))` within 6 widths of the
//!   centre, zero beyond (where `g < 1.5e-8`; [`GAUSSIAN_CUTOFF`]),
//!   `ε_rgb(s) = emission · color · g(s)`, `κ(s) = absorption · g(s)`. `center` and `width` are
//!   in scaled units; `width` is the standard deviation (yt's `add_gaussian(x0, w, h)` uses
//!   `exp(-(x - x0)² / w)`, i.e. `w = 2 width²`; yt also combines layers by maximum, not sum).
//!   `color` is an explicit RGB triple, or `colormap = "name"` takes the colormap's colour at
//!   `t(center)` (clamped to `[0, 1]`), as yt's `sample_colormap` does.
//! * **Colormap**: `ε_rgb(s) = emission · cmap(t)`, `κ(s) = absorption · t`. `cmap(t)`
//!   interpolates linearly between the 256 entries (entry `i` at `t = i/255`).
//! * **Points**: piecewise-linear interpolation of `(emission, absorption)` between control
//!   points given in strictly increasing `value` (scaled units); zero outside
//!   `[first value, last value]`.
//!
//! Outside `[lo, hi]`, and for NaN, the transfer function is **zero** (transparent), like yt.
//! In `"emission-only"` mode κ is zero everywhere, which makes the rendered image the plain
//! line integral of ε: independent of sample order and directly comparable to a yt projection.
//!
//! # Runtime
//!
//! [`TransferFunction::lookup`] interpolates linearly in a table of `table_size` nodes spread
//! evenly over `[lo, hi]` (node `i` at `lo + i (hi - lo) / (table_size - 1)`), filled from
//! [`TransferFunction::eval_exact`]. The default [`DEFAULT_TABLE_SIZE`] keeps the error for a
//! Gaussian of width 0.005 of the range below 1e-3 of its peak (measured study in
//! `docs/transfer.md`). [`TransferFunction::max_on`] and [`TransferFunction::is_zero_on`] bound
//! the *table* lookup (not the exact function) over an interval of scaled values, for exact
//! empty-space skipping.

pub mod colormaps;
#[cfg(target_arch = "x86_64")]
pub(crate) mod packet;
mod proportional;
pub mod segment;
mod sharpness;
pub mod spec;
mod zero;

use anyhow::{bail, ensure};

pub use segment::{EmissionPiece, Light, LinearEmission};
pub use spec::{ColormapSpec, LayerSpec, Mode, PointSpec, Scale, TransferSpec};

/// A Gaussian layer is zero beyond `sqrt(2 · 18) = 6` widths from its centre, where it
/// has fallen to `e^-18 ≈ 1.5e-8` of its peak: far below what an image shows, and what
/// lets empty-space skipping pass over data outside every layer exactly.
pub const GAUSSIAN_CUTOFF: f64 = 18.0;

/// Default number of table nodes without Gaussian layers, with points (they are linear
/// between their own values, so the table's knots collapse to those; see `docs/transfer.md`).
/// A colormap alone takes 256, one per entry ([`default_table_size`]).
pub const DEFAULT_TABLE_SIZE: usize = 4096;
/// Table nodes per width (standard deviation) of the narrowest Gaussian layer, by default:
/// linear interpolation then stays within `(1/12)² / 8 ≈ 8.7e-4` of the layer's peak.
pub const NODES_PER_WIDTH: f64 = 12.0;
/// Bounds of the default table size with Gaussian layers: at least this many nodes (1024
/// when a colormap or points are present too, which then keep a resolution of ~4 nodes per
/// colormap entry), at most [`MAX_DEFAULT_TABLE_SIZE`] (narrower layers need an explicit
/// `table_size`).
pub const MIN_DEFAULT_TABLE_SIZE: usize = 257;
/// See [`MIN_DEFAULT_TABLE_SIZE`].
pub const MAX_DEFAULT_TABLE_SIZE: usize = 1 << 16;
/// Largest accepted `table_size`.
pub const MAX_TABLE_SIZE: usize = 1 << 24;
/// Block length of the block maxima used by [`TransferFunction::max_on`].
const BLOCK: usize = 64;

/// Samples a 256-entry colormap at `t` (clamped to `[0, 1]`; NaN reads as 0), interpolating
/// linearly between entries; entry `i` sits at `t = i / 255`.
pub fn sample_colormap(table: &[[f32; 3]; 256], t: f64) -> [f64; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * 255.0;
    let i = (x as usize).min(254);
    let f = x - i as f64;
    let (a, b) = (table[i], table[i + 1]);
    std::array::from_fn(|c| a[c] as f64 + f * (b[c] as f64 - a[c] as f64))
}

/// One additive component, in the form [`TransferFunction::eval_exact`] evaluates.
#[derive(Clone)]
enum Component {
    Gaussian { center: f64, inv_two_w2: f64, rgb: [f64; 3], kappa: f64 },
    Colormap { name: String, table: &'static [[f32; 3]; 256], emission: f64, absorption: f64 },
    Points { values: Vec<f64>, eka: Vec<[f64; 4]> },
}

impl std::fmt::Debug for Component {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Component::Gaussian { center, inv_two_w2, rgb, kappa } => f
                .debug_struct("Gaussian")
                .field("center", center)
                .field("width", &(0.5 / inv_two_w2).sqrt())
                .field("rgb", rgb)
                .field("kappa", kappa)
                .finish(),
            Component::Colormap { name, emission, absorption, .. } => f
                .debug_struct("Colormap")
                .field("name", name)
                .field("emission", emission)
                .field("absorption", absorption)
                .finish(),
            Component::Points { values, eka } => {
                f.debug_struct("Points").field("values", values).field("emission_absorption", eka).finish()
            }
        }
    }
}

impl Component {
    /// Adds this component at `s` (known to lie inside `[lo, hi]`) into `out`.
    fn add_to(&self, s: f64, lo: f64, span: f64, out: &mut [f64; 4]) {
        match self {
            Component::Gaussian { center, inv_two_w2, rgb, kappa } => {
                let d = s - center;
                let x = d * d * inv_two_w2;
                if x > GAUSSIAN_CUTOFF {
                    return;
                }
                let g = (-x).exp();
                for c in 0..3 {
                    out[c] += rgb[c] * g;
                }
                out[3] += kappa * g;
            }
            Component::Colormap { table, emission, absorption, .. } => {
                let t = ((s - lo) / span).clamp(0.0, 1.0);
                let rgb = sample_colormap(table, t);
                for c in 0..3 {
                    out[c] += emission * rgb[c];
                }
                out[3] += absorption * t;
            }
            Component::Points { values, eka } => {
                let n = values.len();
                if !(s >= values[0] && s <= values[n - 1]) {
                    return;
                }
                let j = values.partition_point(|&v| v <= s).clamp(1, n - 1);
                let (x0, x1) = (values[j - 1], values[j]);
                let f = ((s - x0) / (x1 - x0)).clamp(0.0, 1.0);
                let (a, b) = (eka[j - 1], eka[j]);
                for c in 0..4 {
                    out[c] += a[c] + f * (b[c] - a[c]);
                }
            }
        }
    }
}

/// A validated transfer function with its precomputed lookup table.
#[derive(Clone)]
pub struct TransferFunction {
    scale: Scale,
    lo: f64,
    hi: f64,
    emission_only: bool,
    components: Vec<Component>,
    /// `n` nodes plus one copy of the last, so `lookup` may always read `i + 1`.
    table: Box<[[f32; 4]]>,
    /// Maximum of `table[k * BLOCK .. (k + 1) * BLOCK]` per block `k` (last block partial).
    block_max: Box<[[f32; 4]]>,
    /// Per table cell, the largest change of a channel across it relative
    /// to the channel's largest value (for [`TransferFunction::max_slope_on`]).
    slopes: Box<[f32]>,
    /// Maximum of `slopes` per block of `BLOCK` cells (last block partial).
    slope_block_max: Box<[f32]>,
    lo32: f32,
    hi32: f32,
    /// `(n - 1) / (hi - lo)` in f32.
    inv_step: f32,
    /// `n - 1` as f32: the largest table coordinate.
    last: f32,
    /// `(n - 1) / (hi - lo)` in f64, for the segment integrator.
    inv_step64: f64,
    /// Per node `j`, the last knot at or below `j` (entry `j`), then the
    /// first knot at or above `j` (entry `n + j`), see
    /// [`TransferFunction::simplify`]: one array, so the packet kernel's
    /// walk looks a lane's next knot up with one load whichever way it goes.
    knot_walk: Box<[u32]>,
    /// Where `knot_walk`'s second half (the knots above) starts: `n`.
    knots_above_at: usize,
    /// Per node `j`, how many knots lie at or below it: the packet kernel
    /// hands a lane that must cross too many to the scalar walk without
    /// walking it.
    knots_upto: Box<[u32]>,
    /// Cumulative integrals of the table's function at every node, for the
    /// segment integrator's series (see `segment.rs`).
    cumulative: Box<[segment::Cumulative]>,
    /// Feature widths per cell, for the refinement of curved segments.
    sharpness: sharpness::Sharpness,
    /// Runs where emission is proportional to absorption, integrated in
    /// O(1) (`proportional.rs`).
    proportional: proportional::Proportional,
    /// Emission-only: the runs of collinear knot pieces per knot
    /// ([`TransferFunction::linear_piece_on`]).
    linear_runs: Box<[segment::EmissionRun]>,
    /// Where the table is zero ([`TransferFunction::zero_window`]).
    zero_runs: zero::ZeroRuns,
}

impl std::fmt::Debug for TransferFunction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TransferFunction")
            .field("scale", &self.scale)
            .field("range", &[self.lo, self.hi])
            .field("emission_only", &self.emission_only)
            .field("components", &self.components)
            .field("table_size", &self.table_size())
            .finish()
    }
}

fn check_nonneg(what: &str, v: f64) -> anyhow::Result<()> {
    ensure!(v.is_finite() && v >= 0.0, "{what} must be finite and >= 0 (got {v})");
    Ok(())
}

fn colormap_by_name(what: &str, name: &str) -> anyhow::Result<&'static [[f32; 3]; 256]> {
    match colormaps::by_name(name) {
        Some(t) => Ok(t),
        None => bail!("{what}: unknown colormap {name:?} (available: {})", colormaps::NAMES.join(", ")),
    }
}

impl TransferFunction {
    /// The first knot at or above node `j`.
    #[inline(always)]
    fn knot_above(&self, j: usize) -> u32 {
        self.knot_walk[self.knots_above_at + j]
    }

    /// The last knot at or below node `j`.
    #[inline(always)]
    fn knot_below(&self, j: usize) -> u32 {
        self.knot_walk[j]
    }

    /// Validates `spec` and builds the lookup table.
    ///
    /// Errors (each naming the offending key): `range` not finite, not `lo < hi`, or too large
    /// for f32; a layer `width` not finite and > 0; any emission, absorption or colour not
    /// finite and >= 0; a layer with both or neither of `color` / `colormap`; an unknown
    /// colormap name (the message lists the available ones); fewer than two `points` or
    /// values not strictly increasing; no component at all; `table_size` outside
    /// `2..=MAX_TABLE_SIZE`; values that overflow f32 in the table.
    pub fn from_spec(spec: &TransferSpec) -> anyhow::Result<Self> {
        let [lo, hi] = spec.range;
        ensure!(lo.is_finite() && hi.is_finite(), "transfer.range must be finite (got [{lo}, {hi}])");
        ensure!(lo < hi, "transfer.range must have lo < hi (got [{lo}, {hi}])");
        let span = hi - lo;
        let (lo32, hi32) = (lo as f32, hi as f32);
        ensure!(
            span.is_finite() && lo32 < hi32 && ((lo - span) as f32).is_finite() && ((hi + span) as f32).is_finite(),
            "transfer.range [{lo}, {hi}] is not representable in f32 with room for the floor and ceiling"
        );
        let n = spec.table_size.unwrap_or_else(|| default_table_size(spec));
        ensure!((2..=MAX_TABLE_SIZE).contains(&n), "transfer.table_size must be in 2..={MAX_TABLE_SIZE} (got {n})");
        let inv_step = ((n - 1) as f64 / span) as f32;
        ensure!(
            inv_step.is_finite() && inv_step > 0.0,
            "transfer.range [{lo}, {hi}] is too narrow for a table of {n} nodes in f32"
        );

        let mut components = Vec::new();
        for (k, l) in spec.layers.iter().enumerate() {
            let what = format!("transfer.layers[{k}]");
            ensure!(l.center.is_finite(), "{what}.center must be finite (got {})", l.center);
            ensure!(l.width.is_finite() && l.width > 0.0, "{what}.width must be finite and > 0 (got {})", l.width);
            check_nonneg(&format!("{what}.emission"), l.emission)?;
            check_nonneg(&format!("{what}.absorption"), l.absorption)?;
            let color = match (&l.color, &l.colormap) {
                (Some(c), None) => {
                    for (i, &v) in c.iter().enumerate() {
                        check_nonneg(&format!("{what}.color[{i}]"), v)?;
                    }
                    *c
                }
                (None, Some(name)) => {
                    let table = colormap_by_name(&format!("{what}.colormap"), name)?;
                    sample_colormap(table, (l.center - lo) / span)
                }
                (Some(_), Some(_)) => bail!("{what}: give either `color` or `colormap`, not both"),
                (None, None) => bail!("{what}: needs a `color = [r, g, b]` or a `colormap = \"name\"`"),
            };
            let w = l.width;
            components.push(Component::Gaussian {
                center: l.center,
                inv_two_w2: 1.0 / (2.0 * w * w),
                rgb: color.map(|c| c * l.emission),
                kappa: l.absorption,
            });
        }
        if let Some(cm) = &spec.colormap {
            let table = colormap_by_name("transfer.colormap.name", &cm.name)?;
            check_nonneg("transfer.colormap.emission", cm.emission)?;
            check_nonneg("transfer.colormap.absorption", cm.absorption)?;
            components.push(Component::Colormap {
                name: cm.name.clone(),
                table,
                emission: cm.emission,
                absorption: cm.absorption,
            });
        }
        if !spec.points.is_empty() {
            ensure!(
                spec.points.len() >= 2,
                "transfer.points needs at least 2 points to interpolate between (got {})",
                spec.points.len()
            );
            let mut values = Vec::with_capacity(spec.points.len());
            let mut eka = Vec::with_capacity(spec.points.len());
            for (k, p) in spec.points.iter().enumerate() {
                let what = format!("transfer.points[{k}]");
                ensure!(p.value.is_finite(), "{what}.value must be finite (got {})", p.value);
                if k > 0 {
                    let prev = spec.points[k - 1].value;
                    ensure!(
                        p.value > prev,
                        "transfer.points must be strictly increasing in value: points[{k}].value = {} is not \
                         greater than points[{}].value = {prev}",
                        p.value,
                        k - 1
                    );
                }
                for (i, &v) in p.emission.iter().enumerate() {
                    check_nonneg(&format!("{what}.emission[{i}]"), v)?;
                }
                check_nonneg(&format!("{what}.absorption"), p.absorption)?;
                values.push(p.value);
                eka.push([p.emission[0], p.emission[1], p.emission[2], p.absorption]);
            }
            components.push(Component::Points { values, eka });
        }
        ensure!(
            !components.is_empty(),
            "transfer: nothing to render; give at least one of `layers`, `colormap`, `points`"
        );

        let mut tf = TransferFunction {
            scale: spec.scale,
            lo,
            hi,
            emission_only: spec.mode == Mode::EmissionOnly,
            components,
            table: Box::new([]),
            block_max: Box::new([]),
            slopes: Box::new([]),
            slope_block_max: Box::new([]),
            lo32,
            hi32,
            inv_step,
            last: (n - 1) as f32,
            inv_step64: (n - 1) as f64 / span,
            knot_walk: Box::new([]),
            knots_upto: Box::new([]),
            knots_above_at: 0,
            cumulative: Box::new([]),
            sharpness: Default::default(),
            proportional: Default::default(),
            linear_runs: Box::new([]),
            zero_runs: Default::default(),
        };
        let mut table = Vec::with_capacity(n + 1);
        for i in 0..n {
            let s = tf.node_value(i, n);
            let v = tf.eval_exact(s).map(|x| x as f32);
            ensure!(
                v.iter().all(|x| x.is_finite()),
                "transfer function overflows f32 at s = {s} ({v:?}); reduce emission/absorption"
            );
            table.push(v);
        }
        let peak: [f32; 4] = std::array::from_fn(|c| table.iter().fold(0f32, |m, v| m.max(v[c])));
        let tolerances = tf.knot_tolerances(&table, peak);
        let knots = simplify(&mut table, &tolerances);
        table.push(table[n - 1]);
        tf.knot_walk = [knot_index(&knots, n, false), knot_index(&knots, n, true)].concat().into_boxed_slice();
        tf.knots_above_at = n;
        tf.knots_upto = (0..n).map(|j| knots.partition_point(|&k| k <= j) as u32).collect();
        tf.cumulative = segment::cumulative_table(&table[..n], span / (n - 1) as f64);
        tf.sharpness = sharpness::Sharpness::new(&table[..n]);
        tf.zero_runs = zero::ZeroRuns::new(&table[..n]);
        tf.proportional = proportional::Proportional::new(&table[..n], |p| knots.binary_search(&p).is_ok());
        tf.block_max = table
            .chunks(BLOCK)
            .map(|c| c.iter().fold([0.0f32; 4], |m, v| std::array::from_fn(|k| m[k].max(v[k]))))
            .collect();
        // (The knots lie on nodes, so the table between them keeps `peak`.)
        tf.slopes = table[..n]
            .windows(2)
            .map(|w| (0..4).filter(|&c| peak[c] > 0.0).fold(0f32, |m, c| m.max((w[1][c] - w[0][c]).abs() / peak[c])))
            .collect();
        tf.slope_block_max = tf.slopes.chunks(BLOCK).map(|c| c.iter().fold(0f32, |m, &v| m.max(v))).collect();
        tf.table = table.into_boxed_slice();
        tf.linear_runs = tf.linear_runs();
        Ok(tf)
    }

    /// The field scaling.
    pub fn scale(&self) -> Scale {
        self.scale
    }

    /// `[lo, hi]` in scaled units.
    pub fn range(&self) -> [f64; 2] {
        [self.lo, self.hi]
    }

    /// True in `"emission-only"` mode (κ ≡ 0).
    pub fn emission_only(&self) -> bool {
        self.emission_only
    }

    /// Number of table nodes.
    pub fn table_size(&self) -> usize {
        self.table.len() - 1
    }

    /// The scaled value given to non-positive values in log scale and to -∞: `lo - (hi - lo)`,
    /// one range width below the range (so it is transparent, finite, and interpolating from it
    /// toward a value inside the range behaves like interpolating from a small positive value).
    pub fn floor(&self) -> f64 {
        self.lo - (self.hi - self.lo)
    }

    /// The scaled value given to +∞: `hi + (hi - lo)`.
    pub fn ceiling(&self) -> f64 {
        self.hi + (self.hi - self.lo)
    }

    /// Field value → scaled value `s`, always finite unless `v` is NaN (NaN stays NaN).
    ///
    /// * Log10: `v > 0` → `log10(v)`; `v <= 0` (including `-0.0`) → [`floor`](Self::floor);
    ///   `+∞` → [`ceiling`](Self::ceiling). Subnormal `v` are fine (`log10` is finite).
    /// * Linear: identity; `±∞` → floor / ceiling.
    ///
    /// In both scales the result is then clamped to `[floor, ceiling]`, so the map is monotone
    /// and `v → 0⁺` in log scale tends to the same floor as `v = 0`. Clamping only moves values
    /// that lie more than one range width outside the range, where the transfer function is zero.
    #[inline]
    pub fn to_scaled(&self, v: f64) -> f64 {
        let (floor, ceiling) = (self.floor(), self.ceiling());
        let s = match self.scale {
            Scale::Linear => v,
            Scale::Log10 => {
                if v > 0.0 {
                    v.log10()
                } else if v <= 0.0 {
                    floor
                } else {
                    return f64::NAN;
                }
            }
        };
        // f64::clamp keeps NaN and maps ±∞ to the bounds.
        s.clamp(floor, ceiling)
    }

    /// `(ε_r, ε_g, ε_b, κ)` per unit length at scaled value `s`, by linear interpolation in the
    /// table. Zero outside `[lo, hi]` (as f32) and for NaN; κ = 0 in emission-only mode.
    /// Branch-free apart from a bounds check that never fails; no allocation.
    #[inline]
    pub fn lookup(&self, s: f32) -> [f32; 4] {
        // Non-short-circuit `&` and a 0/1 multiplier instead of an early return: no data-
        // dependent branch. False for NaN.
        let inside = f32::from(u8::from((s >= self.lo32) & (s <= self.hi32)));
        let x = self.coord(s);
        // SAFETY: `coord` returns a finite value in [0, last] and last < 2^24, so the
        // conversion is exact truncation with no overflow.
        let i = unsafe { x.to_int_unchecked::<u32>() } as usize;
        let f = x - i as f32;
        match self.table.get(i..i + 2) {
            Some(&[a, b]) => std::array::from_fn(|c| (a[c] + f * (b[c] - a[c])) * inside),
            _ => [0.0; 4],
        }
    }

    /// Exact `(ε_r, ε_g, ε_b, κ)` at `s`, without the table: zero outside `[lo, hi]` and for
    /// NaN, κ = 0 in emission-only mode.
    pub fn eval_exact(&self, s: f64) -> [f64; 4] {
        let mut out = [0.0; 4];
        if !(s >= self.lo && s <= self.hi) {
            return out;
        }
        let span = self.hi - self.lo;
        for c in &self.components {
            c.add_to(s, self.lo, span, &mut out);
        }
        if self.emission_only {
            out[3] = 0.0;
        }
        out
    }

    /// The table coordinate of `s`: finite and in `[0, last]` for every `s` (`max` maps NaN to
    /// 0, ±∞ land on the ends). Monotone non-decreasing in `s`, which `max_on` relies on.
    #[inline]
    fn coord(&self, s: f32) -> f32 {
        ((s - self.lo32) * self.inv_step).max(0.0).min(self.last)
    }

    /// The cell (left node index) [`lookup`](Self::lookup) uses for `s`.
    #[inline]
    fn cell(&self, s: f32) -> usize {
        // SAFETY: as in `lookup`.
        (unsafe { self.coord(s).to_int_unchecked::<u32>() }) as usize
    }

    /// Upper bounds, per channel, of `(ε_r, ε_g, ε_b, κ)` as returned by [`lookup`](Self::lookup)
    /// for every `s` in `[a, b]` (the order of `a` and `b` does not matter; a NaN bound means the
    /// whole range). The bound is the maximum over the table nodes of every cell the interval
    /// touches (lookup is a convex combination of its cell's two nodes), raised by a few ulps
    /// for the rounding of the interpolation. Exactly zero where every such node is zero, and
    /// `[0; 4]` when the interval misses `[lo, hi]`. Costs O(cells / 64 + 128).
    pub fn max_on(&self, a: f32, b: f32) -> [f32; 4] {
        let (a, b) = if a.is_nan() || b.is_nan() { (self.lo32, self.hi32) } else { (a.min(b), a.max(b)) };
        let (a, b) = (a.max(self.lo32), b.min(self.hi32));
        if a > b {
            return [0.0; 4];
        }
        let m = self.node_max(self.cell(a), self.cell(b) + 1);
        m.map(|v| if v > 0.0 { (v * (1.0 + 1e-6)).next_up() } else { 0.0 })
    }

    /// The table coordinates of the values that lie at least `margin`
    /// (scaled units) inside the stretch of values mapping to nothing that
    /// holds `s`, if `s` lies among them (`None` otherwise): any value
    /// within `margin` of one in the window maps to nothing.
    #[inline]
    pub fn zero_window(&self, s: f32, margin: f64) -> Option<[f64; 2]> {
        let x = self.table_x(s);
        let [a, b] = self.zero_runs.span(x)?;
        let m = margin * self.inv_step64;
        (a + m <= x && x <= b - m).then_some([a + m, b - m])
    }

    /// Whether every value in `[lo, hi]` lies in `window` (table
    /// coordinates, from [`zero_window`](Self::zero_window)); false when
    /// either is NaN.
    #[inline]
    pub fn values_within(&self, [lo, hi]: [f32; 2], window: [f64; 2]) -> bool {
        self.table_x(lo) >= window[0] && self.table_x(hi) <= window[1]
    }

    /// Whether some values in `[a, b]` map to nothing (a brick whose
    /// values can sit in a zero run has cells to step over,
    /// `VertexBox::dark_cells`).
    pub fn zero_somewhere_on(&self, a: f32, b: f32) -> bool {
        !(a.is_nan() || b.is_nan()) && self.zero_runs.any_in(self.table_x(a.min(b)), self.table_x(a.max(b)))
    }

    /// True when [`lookup`](Self::lookup) returns exactly `[0; 4]` for every `s` in `[a, b]`
    /// (never true where lookup could be non-zero; see [`max_on`](Self::max_on)).
    pub fn is_zero_on(&self, a: f32, b: f32) -> bool {
        self.max_on(a, b) == [0.0; 4]
    }

    /// An upper bound on how steeply any channel of the table's function
    /// changes for scaled values in `[a, b]` (either order), each channel
    /// relative to its own largest value, per unit of the scaled value:
    /// the largest such slope over every cell the interval touches.
    /// Infinite where the interval reaches across an end of the range at
    /// which the function is not zero (it drops to zero there) and for a
    /// NaN bound; 0 when the interval misses the range. Costs O(cells / 64
    /// + 128), as [`max_on`](Self::max_on).
    pub fn max_slope_on(&self, a: f32, b: f32) -> f64 {
        if a.is_nan() || b.is_nan() {
            return f64::INFINITY;
        }
        let (a, b) = (a.min(b), a.max(b));
        let n = self.table.len() - 1; // the nodes, without the copy of the last
        let steps = |v: &[f32; 4]| v.iter().any(|&c| c != 0.0);
        let (below, above) = (a < self.lo32 && b >= self.lo32, a <= self.hi32 && b > self.hi32);
        if (below && steps(&self.table[0])) || (above && steps(&self.table[n - 1])) {
            return f64::INFINITY;
        }
        let (a, b) = (a.max(self.lo32), b.min(self.hi32));
        if a > b {
            return 0.0;
        }
        let (j0, j1) = (self.cell(a), self.cell(b).min(n - 2));
        let m = fold_range(&self.slopes, &self.slope_block_max, j0, j1, 0f32, |m, &v| m.max(v));
        m as f64 * self.inv_step64
    }

    /// Channel-wise maximum of `table[j0..=j1]`.
    fn node_max(&self, j0: usize, j1: usize) -> [f32; 4] {
        let fold = |m: [f32; 4], v: &[f32; 4]| -> [f32; 4] { std::array::from_fn(|k| m[k].max(v[k])) };
        fold_range(&self.table, &self.block_max, j0, j1.min(self.table.len() - 1), [0.0; 4], fold)
    }
}

/// `f` folded over `items[j0..=j1]` from `init` (empty when `j0 = j1 + 1`),
/// whole blocks of [`BLOCK`] items taken from `blocks` (each block's fold,
/// the last one partial): O((j1 − j0) / BLOCK + 2 BLOCK).
fn fold_range<T: Copy>(items: &[T], blocks: &[T], j0: usize, j1: usize, init: T, f: impl Fn(T, &T) -> T) -> T {
    let (b0, b1) = (j0.div_ceil(BLOCK), (j1 + 1) / BLOCK); // whole blocks b0..b1
    if b0 >= b1 {
        return items[j0..=j1].iter().fold(init, &f);
    }
    let m = items[j0..b0 * BLOCK].iter().fold(init, &f);
    let m = blocks[b0..b1].iter().fold(m, &f);
    items[b1 * BLOCK..=j1].iter().fold(m, &f)
}

/// The table size `from_spec` uses when `table_size` is not given: a colormap alone gets
/// one node per entry (256); otherwise [`DEFAULT_TABLE_SIZE`] without Gaussian layers, and
/// with them [`NODES_PER_WIDTH`] nodes per width of the narrowest layer over the range,
/// within [`MIN_DEFAULT_TABLE_SIZE`] (1024 with a colormap or points) and
/// [`MAX_DEFAULT_TABLE_SIZE`]. The integrator's cost grows with the knots a segment sweeps
/// through, so a table no finer than the layers need keeps wide layers cheap and narrow
/// ones exact.
pub fn default_table_size(spec: &TransferSpec) -> usize {
    if spec.colormap.is_some() && spec.layers.is_empty() && spec.points.is_empty() {
        // A colormap alone is linear between its entries (and its absorption
        // linear in t), so a node per entry is the same function: every node
        // a knot, and a segment between two entries shares one table cell,
        // which the packet kernel integrates without walking the table.
        // (4336 nodes, 16 per entry, gave the same image to 1e-7 with 3 %
        // more instructions, in a table 16× larger.)
        return COLORMAP_STEPS + 1;
    }
    let n = default_table_size_unaligned(spec);
    if spec.colormap.is_some() {
        // Nodes on the colormap's entries (n − 1 a multiple of 255): the
        // table then is the colormap (to the knots' tolerance), with a knot
        // only at entries where it bends, not
        // a pair of knots around every entry that falls between two nodes
        // (a segment across such a pair is two knots for the integrator).
        (n - 1).div_ceil(COLORMAP_STEPS) * COLORMAP_STEPS + 1
    } else {
        n
    }
}

/// Intervals between a colormap's 256 entries.
const COLORMAP_STEPS: usize = 255;

fn default_table_size_unaligned(spec: &TransferSpec) -> usize {
    let [lo, hi] = spec.range;
    let narrowest = spec.layers.iter().map(|l| l.width).fold(f64::INFINITY, f64::min);
    if !(narrowest.is_finite() && narrowest > 0.0 && hi > lo) {
        return DEFAULT_TABLE_SIZE;
    }
    let min = if spec.colormap.is_some() || !spec.points.is_empty() { 1024 } else { MIN_DEFAULT_TABLE_SIZE };
    let want = (NODES_PER_WIDTH * (hi - lo) / narrowest).ceil() + 1.0;
    if want.is_finite() {
        (want as usize).clamp(min, MAX_DEFAULT_TABLE_SIZE)
    } else {
        MAX_DEFAULT_TABLE_SIZE
    }
}

/// Knot tolerance: a table node is dropped where the straight line between
/// its neighbouring knots passes it within this fraction of the channel's
/// largest value (f32's half-ulp, 2⁻²⁴): below the table's own rounding.
const KNOT_TOLERANCE: f64 = 1.0 / 16_777_216.0;

/// Knot tolerance where only Gaussian layers are non-zero, relative to the
/// peak of the dimmest layer there: an eighth of what linear interpolation
/// between the nodes costs a layer anyway at the default resolution,
/// `(1/NODES_PER_WIDTH)² / 8` of its peak, so a layer's table stays within
/// 1e-3 of its peak (docs/transfer.md). Merges the nodes of a layer's tails
/// where they bend by less.
const LAYER_KNOT_TOLERANCE: f64 = 1.0 / (64.0 * NODES_PER_WIDTH * NODES_PER_WIDTH);

/// Knot tolerance where a colormap reaches a node, relative to the node's
/// own value in each channel: 2⁻⁸, so a colour moves by less than one 8-bit
/// display step (1/255 of full scale) at any exposure a compositor gives
/// it, a relative bound that grading does not enlarge. Merges the nodes
/// where the colormap is nearly straight (inferno's 256 entries become 72
/// knots): the walk's cost follows the knots a segment sweeps.
const COLORMAP_KNOT_TOLERANCE: f64 = 1.0 / 256.0;

/// Finds the knots of a tabulated piecewise-linear function and makes the
/// table exactly linear between them: node 0 and the last node are knots,
/// and so is every node where the function bends by more than its
/// `tolerance` per channel (`TransferFunction::knot_tolerances`), or where
/// it starts or stops being zero (so zero runs stay exactly zero). The
/// segment integrator then integrates knot to knot: a colormap's 4096
/// table nodes become the entries where it bends, a zero run one piece. Greedy, O(n)
/// per channel: a run grows while one line from its first knot stays
/// within the tolerance of every node (the corridor of admissible slopes
/// is still open).
fn simplify(table: &mut [[f32; 4]], tolerance: &[[f64; 4]]) -> Vec<usize> {
    let n = table.len();
    let zero = |v: &[f32; 4]| *v == [0.0; 4];
    let mut knots = vec![0usize];
    let mut start = 0usize;
    while start < n - 1 {
        let a = table[start].map(f64::from);
        let mut slope_lo = [f64::NEG_INFINITY; 4];
        let mut slope_hi = [f64::INFINITY; 4];
        let mut end = start + 1;
        let mut k = start + 1;
        while k < n {
            if zero(&table[k]) != zero(&table[k - 1]) && k - 1 > start {
                break; // a zero run starts or ends at k - 1: a knot
            }
            let d = (k - start) as f64;
            let v = table[k].map(f64::from);
            let tol = tolerance[k];
            let mut open = true;
            for c in 0..4 {
                slope_lo[c] = slope_lo[c].max((v[c] - tol[c] - a[c]) / d);
                slope_hi[c] = slope_hi[c].min((v[c] + tol[c] - a[c]) / d);
                open &= slope_lo[c] <= slope_hi[c];
            }
            // The chord to k must itself lie in every corridor so far.
            let chord_ok = (0..4).all(|c| {
                let s = (v[c] - a[c]) / d;
                s >= slope_lo[c] && s <= slope_hi[c]
            });
            if !open || !chord_ok {
                break;
            }
            end = k;
            if zero(&table[k]) != zero(&table[start]) {
                break; // the first node after a zero/non-zero change: a knot
            }
            k += 1;
        }
        let b = table[end].map(f64::from);
        for (k, node) in table[start + 1..end].iter_mut().enumerate() {
            let f = (k + 1) as f64 / (end - start) as f64;
            *node = std::array::from_fn(|c| (a[c] + f * (b[c] - a[c])) as f32);
        }
        knots.push(end);
        start = end;
    }
    knots
}

impl TransferFunction {
    /// The scaled value of node `i` of a table of `n` nodes over the range
    /// (the last exactly `hi`).
    fn node_value(&self, i: usize, n: usize) -> f64 {
        if i == n - 1 {
            self.hi
        } else {
            self.lo + (self.hi - self.lo) * (i as f64 / (n - 1) as f64)
        }
    }

    /// How far `simplify` may move each node of this function's `table`
    /// (whose channels' largest values are `peak`), per channel:
    /// [`KNOT_TOLERANCE`] of the channel's largest value; where only
    /// Gaussian layers reach the node (within their cutoff),
    /// [`LAYER_KNOT_TOLERANCE`] of the dimmest of them, so that every layer
    /// keeps its shape to that fraction of its own peak however bright the
    /// others are; where a colormap reaches it, at most
    /// [`COLORMAP_KNOT_TOLERANCE`] of the node's own value. Points, exact in
    /// the table, keep the fine tolerance wherever they reach.
    fn knot_tolerances(&self, table: &[[f32; 4]], peak: [f32; 4]) -> Vec<[f64; 4]> {
        let n = table.len();
        let fine: [f64; 4] = peak.map(|m| m as f64 * KNOT_TOLERANCE);
        (0..n)
            .map(|i| {
                let s = self.node_value(i, n);
                let mut tol = [f64::INFINITY; 4];
                for comp in &self.components {
                    match comp {
                        Component::Gaussian { center, inv_two_w2, rgb, kappa } => {
                            if (s - center) * (s - center) * inv_two_w2 > GAUSSIAN_CUTOFF {
                                continue;
                            }
                            let peak = [rgb[0], rgb[1], rgb[2], if self.emission_only { 0.0 } else { *kappa }];
                            for c in 0..4 {
                                if peak[c] > 0.0 {
                                    tol[c] = tol[c].min(LAYER_KNOT_TOLERANCE * peak[c]);
                                }
                            }
                        }
                        Component::Colormap { .. } => {
                            for c in 0..4 {
                                tol[c] = tol[c].min(COLORMAP_KNOT_TOLERANCE * table[i][c].abs() as f64);
                            }
                        }
                        Component::Points { values, .. } => {
                            if s >= values[0] && s <= values[values.len() - 1] {
                                return fine;
                            }
                        }
                    }
                }
                std::array::from_fn(|c| if tol[c].is_finite() { tol[c].max(fine[c]) } else { fine[c] })
            })
            .collect()
    }
}

/// For every node, the first knot at or above it (`above`) or the last at or
/// below it.
fn knot_index(knots: &[usize], n: usize, above: bool) -> Box<[u32]> {
    let mut out = vec![0u32; n];
    let mut k = 0;
    for (j, o) in out.iter_mut().enumerate() {
        while knots[k] < j {
            k += 1;
        }
        *o = if above || knots[k] == j { knots[k] } else { knots[k - 1] } as u32;
    }
    out.into_boxed_slice()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_sampling_interpolates_and_clamps() {
        let t = &colormaps::VIRIDIS;
        assert_eq!(sample_colormap(t, 0.0), t[0].map(f64::from));
        assert_eq!(sample_colormap(t, -5.0), t[0].map(f64::from));
        assert_eq!(sample_colormap(t, f64::NAN), t[0].map(f64::from));
        assert_eq!(sample_colormap(t, 1.0), t[255].map(f64::from));
        assert_eq!(sample_colormap(t, 7.0), t[255].map(f64::from));
        let mid = sample_colormap(t, 10.5 / 255.0);
        for c in 0..3 {
            approx::assert_relative_eq!(mid[c], 0.5 * (t[10][c] as f64 + t[11][c] as f64), max_relative = 1e-12);
        }
        for name in colormaps::NAMES {
            assert!(colormaps::by_name(name).is_some(), "{name}");
        }
        assert!(colormaps::by_name("nope").is_none());
    }

    #[test]
    fn a_colormap_merges_its_nearly_straight_entries() {
        // Inferno alone: one node per entry, the knots where it bends by
        // more than 2⁻⁸ of a colour's own value (absorption, linear, bends
        // nowhere). Fewer than half the entries stay knots.
        let counts: Vec<usize> = ["inferno", "viridis", "magma", "gray"]
            .iter()
            .map(|name| {
                let mut s = TransferSpec::bare([-3.5, 3.5]);
                s.colormap = Some(ColormapSpec { name: (*name).into(), emission: 2.0, absorption: 0.5 });
                let tf = TransferFunction::from_spec(&s).unwrap();
                assert_eq!(tf.table_size(), 256);
                // Each knot is the first knot at or above itself, and
                // only knots are: the distinct entries are the knots.
                let above = &tf.knot_walk[tf.knots_above_at..];
                above.iter().collect::<std::collections::BTreeSet<_>>().len()
            })
            .collect();
        println!("knots of inferno, viridis, magma, gray: {counts:?}");
        assert!(counts[..3].iter().all(|&k| k > 20 && k < 128), "{counts:?}");
        // A straight ramp (gray, rounded to f32 entries) keeps hardly more
        // than its ends.
        assert!(counts[3] <= 4, "{counts:?}");
    }

    #[test]
    fn table_nodes_are_exact_at_nodes() {
        let mut s = TransferSpec::bare([0.0, 1.0]);
        s.layers.push(LayerSpec::plain(0.3, 0.1));
        s.table_size = Some(11);
        let tf = TransferFunction::from_spec(&s).unwrap();
        assert_eq!(tf.table_size(), 11);
        assert_eq!(tf.table.len(), 12);
        assert_eq!(tf.table[10], tf.table[11]);
        for i in 0..=10 {
            let x = i as f64 / 10.0;
            let e = tf.eval_exact(x);
            let l = tf.lookup(x as f32);
            for c in 0..4 {
                approx::assert_relative_eq!(l[c] as f64, e[c], max_relative = 1e-5, epsilon = 1e-7);
            }
        }
    }

    #[test]
    fn node_max_blocks_agree_with_scan() {
        let mut s = TransferSpec::bare([0.0, 1.0]);
        s.layers.push(LayerSpec::plain(0.3, 0.02));
        s.layers.push(LayerSpec::plain(0.8, 0.05));
        s.table_size = Some(1000);
        let tf = TransferFunction::from_spec(&s).unwrap();
        let n = tf.table.len();
        let mut x = 12345u64;
        for _ in 0..2000 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let j0 = (x >> 33) as usize % n;
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let j1 = j0 + (x >> 33) as usize % (n - j0);
            let scan = tf.table[j0..=j1].iter().fold([0.0f32; 4], |m, v| std::array::from_fn(|k| m[k].max(v[k])));
            assert_eq!(tf.node_max(j0, j1), scan, "{j0}..={j1}");
        }
    }

    #[test]
    fn f32_unrepresentable_ranges_are_rejected() {
        assert!(TransferFunction::from_spec(&{
            let mut s = TransferSpec::bare([0.0, 1e300]);
            s.layers.push(LayerSpec::plain(0.0, 1.0));
            s
        })
        .is_err());
        assert!(TransferFunction::from_spec(&{
            let mut s = TransferSpec::bare([1.0, 1.0 + 1e-12]);
            s.layers.push(LayerSpec::plain(1.0, 1.0));
            s
        })
        .is_err());
    }
}
