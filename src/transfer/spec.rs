//! The `[transfer]` table of a scene file, as serde types.
//!
//! These types only describe what was written; [`TransferFunction::from_spec`](super::TransferFunction::from_spec)
//! validates them (finite ranges, positive widths, known colormaps, increasing points, …) and
//! builds the runtime table. Every struct denies unknown fields, so a typo such as `colour = …`
//! or `abosrption = …` is a parse error naming the key rather than a silently ignored setting.

use serde::{Deserialize, Serialize};

/// How field values are mapped to the scaled value `s` the transfer function is defined on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Scale {
    /// `s = v` (scene files: `"linear"`).
    #[serde(rename = "linear")]
    Linear,
    /// `s = log10(v)` (scene files: `"log"`, also accepted: `"log10"`).
    #[serde(rename = "log", alias = "log10")]
    Log10,
}

/// Whether the transfer function absorbs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Emission and absorption (the default; `"emission-absorption"`).
    #[default]
    EmissionAbsorption,
    /// Absorption forced to zero (`"emission-only"`): the image is the plain line integral of the
    /// emission, independent of sample order, and comparable to a yt projection.
    EmissionOnly,
}

/// The `[transfer]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferSpec {
    /// `"log"` or `"linear"`.
    pub scale: Scale,
    /// `[lo, hi]` in scaled units (log10 values when `scale = "log"`). Outside it the transfer
    /// function is zero (transparent).
    pub range: [f64; 2],
    /// `"emission-absorption"` (default) or `"emission-only"`.
    #[serde(default)]
    pub mode: Mode,
    /// Gaussian layers; they add.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub layers: Vec<LayerSpec>,
    /// A continuous colormap component over the whole range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colormap: Option<ColormapSpec>,
    /// Piecewise-linear control points, strictly increasing in `value`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub points: Vec<PointSpec>,
    /// Number of nodes of the precomputed lookup table (default
    /// [`default_table_size`](super::default_table_size): sized to the narrowest layer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table_size: Option<usize>,
}

/// A layer lies outside the range when its Gaussian stays below `e^(−8)` (3.4e-4) of its
/// peak over the whole range: more than this many widths beyond an end.
pub const LAYER_REACH_WIDTHS: f64 = 4.0;

impl TransferSpec {
    /// What the spec holds that cannot show as written: control points beyond `range`
    /// (where the transfer function is zero, so the line to them is cut at the range's
    /// end), layers that stay below `e^(−8)` of their peak over the whole range, and layers
    /// narrower than the table resolves. Each message names the key; nothing is said of a
    /// spec that is not valid (bad ranges, non-finite values:
    /// [`from_spec`](super::TransferFunction::from_spec) reports those).
    pub fn warnings(&self) -> Vec<String> {
        let [lo, hi] = self.range;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Vec::new();
        }
        let range = format!("transfer.range [{lo}, {hi}]");
        let mut out = Vec::new();
        for (k, l) in self.layers.iter().enumerate() {
            let reach = LAYER_REACH_WIDTHS * l.width;
            // (Non-finite values are refused when the function is built.)
            if l.width > 0.0
                && reach.is_finite()
                && l.center.is_finite()
                && (l.center + reach < lo || l.center - reach > hi)
            {
                out.push(format!(
                    "transfer.layers[{k}] (center {}, width {}) lies more than {LAYER_REACH_WIDTHS} widths outside \
                     {range}: it renders next to nothing (below e^-8 of its peak)",
                    l.center, l.width
                ));
            }
        }
        let beyond: Vec<String> = self
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.value.is_finite() && (p.value < lo || p.value > hi))
            .map(|(k, p)| format!("points[{k}].value = {}", p.value))
            .collect();
        if !beyond.is_empty() {
            out.push(format!(
                "transfer.{} outside {range}: the transfer function is zero outside the range, so the \
                 points' line is cut at its ends",
                if beyond.len() == 1 { format!("{} lies", beyond[0]) } else { format!("{} lie", beyond.join(", ")) }
            ));
        }
        out.extend(self.under_resolved());
        out
    }

    /// Layers narrower than the table resolves: with fewer than
    /// [`MIN_NODES_PER_WIDTH`] nodes per width, linear interpolation misses
    /// or overstates the layer's peak depending on where its centre falls
    /// between nodes (by more than a percent of it). The default table is
    /// sized to the narrowest layer but capped, so very narrow layers need
    /// an explicit `table_size` (or a narrower range).
    fn under_resolved(&self) -> Vec<String> {
        let [lo, hi] = self.range;
        let n = self.table_size.unwrap_or_else(|| super::default_table_size(self));
        if !(lo.is_finite() && hi.is_finite() && lo < hi) || n < 2 {
            return Vec::new();
        }
        let spacing = (hi - lo) / (n - 1) as f64;
        let mut out = Vec::new();
        for (k, l) in self.layers.iter().enumerate() {
            let per_width = l.width / spacing;
            if !(l.width > 0.0 && l.width.is_finite()) || per_width >= MIN_NODES_PER_WIDTH {
                continue;
            }
            let want = (super::NODES_PER_WIDTH * (hi - lo) / l.width).ceil() + 1.0;
            let fix = if want <= super::MAX_TABLE_SIZE as f64 {
                format!("set transfer.table_size = {} ({} nodes per width)", want as u64, super::NODES_PER_WIDTH)
            } else {
                format!("narrow transfer.range (even table_size = {} cannot resolve it)", super::MAX_TABLE_SIZE)
            };
            out.push(format!(
                "transfer.layers[{k}] (width {}) spans {per_width:.2} table nodes per width ({n} nodes over \
                 transfer.range [{lo}, {hi}]): its brightness depends on where its centre falls between nodes; {fix}",
                l.width
            ));
        }
        out
    }
}

/// Fewer table nodes per layer width than this draws a layer's peak wrong by
/// more than about a percent of it (linear interpolation's `(1/k)² / 8`).
pub const MIN_NODES_PER_WIDTH: f64 = 4.0;

/// A Gaussian layer: `ε_rgb(s) = emission · color · g(s)`, `κ(s) = absorption · g(s)` with
/// `g(s) = exp(-(s - center)² / (2 width²))`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerSpec {
    /// Centre in scaled units.
    pub center: f64,
    /// Standard deviation in scaled units (> 0). Note yt's `add_gaussian(location, w, …)` uses
    /// `exp(-(x - x0)² / w)`, i.e. `w = 2 width²`.
    pub width: f64,
    /// Explicit RGB colour (components finite and ≥ 0). Give this or `colormap`, not both.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color: Option<[f64; 3]>,
    /// Take the colour from this colormap at the centre's position in the range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colormap: Option<String>,
    /// Peak emission per unit length (multiplies `color`).
    pub emission: f64,
    /// Peak absorption per unit length.
    pub absorption: f64,
}

/// The continuous colormap component: with `t = (s - lo) / (hi - lo)`,
/// `ε_rgb(s) = emission · cmap(t)`, `κ(s) = absorption · t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColormapSpec {
    /// One of [`colormaps::NAMES`](super::colormaps::NAMES).
    pub name: String,
    /// Emission per unit length multiplying the colormap's RGB.
    pub emission: f64,
    /// Absorption per unit length at the top of the range (it ramps linearly from 0 at `lo`).
    pub absorption: f64,
}

/// A control point of the piecewise-linear component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSpec {
    /// Position in scaled units.
    pub value: f64,
    /// RGB emission per unit length at `value`.
    pub emission: [f64; 3],
    /// Absorption per unit length at `value`.
    pub absorption: f64,
}

#[cfg(test)]
impl TransferSpec {
    /// Nothing yet over `range` (linear scale, emission–absorption, the
    /// default table size): the components are the test's to add.
    pub(crate) fn bare(range: [f64; 2]) -> TransferSpec {
        TransferSpec {
            scale: Scale::Linear,
            range,
            mode: Mode::EmissionAbsorption,
            layers: vec![],
            colormap: None,
            points: vec![],
            table_size: None,
        }
    }

    /// Emission and absorption linear over `[0, 1]` (linear scale) from
    /// `(emission, absorption)` `at0` to `at1`, in a table of two nodes:
    /// one piece, for the integrators' tests.
    pub(crate) fn two_points(at0: ([f64; 3], f64), at1: ([f64; 3], f64)) -> TransferSpec {
        let point = |value: f64, (emission, absorption): ([f64; 3], f64)| PointSpec { value, emission, absorption };
        TransferSpec {
            scale: Scale::Linear,
            range: [0.0, 1.0],
            mode: Mode::EmissionAbsorption,
            layers: vec![],
            colormap: None,
            points: vec![point(0.0, at0), point(1.0, at1)],
            table_size: Some(2),
        }
    }
}

#[cfg(test)]
impl LayerSpec {
    /// A layer at `center` of `width`, colour [1, 0.5, 0.25], emission 2,
    /// absorption 3, for the tests.
    pub(crate) fn plain(center: f64, width: f64) -> LayerSpec {
        LayerSpec { center, width, color: Some([1.0, 0.5, 0.25]), colormap: None, emission: 2.0, absorption: 3.0 }
    }
}
