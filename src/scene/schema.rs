//! The scene file's shape: the serde schema of the TOML (or JSON) tables.
//! Checks beyond types are in [`super::checks`]; camera tables are
//! [`crate::camera::CameraSpec`].

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::camera::path::PathSpec;
use crate::camera::CameraSpec;
use crate::output::normalize::{Metering, NormMode};
use crate::render::integrate::{DEFAULT_MIN_TRANSMITTANCE, DEFAULT_STEP_DENSITY};
use crate::transfer::TransferSpec;

/// The `[volume]` table: what to render.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeSpec {
    /// A `.vdb` from `amrcast convert`, or any input `convert` reads
    /// (GDF, plotfile directory, `synthetic:NAME[:BASE]`); relative to the
    /// scene file.
    pub file: String,
    /// The field the transfer function maps, e.g. `"density"`.
    pub field: String,
    /// Finest level to load (model only what the scene needs).
    pub max_level: Option<usize>,
    /// How the field varies inside a cell: `"trilinear"` (default;
    /// continuous, seam-free) or `"cells"` (each cell's value holds through
    /// it, as yt's projections take it).
    #[serde(default)]
    pub reconstruction: ReconstructionSpec,
}

/// The `[volume]` table's `reconstruction` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ReconstructionSpec {
    /// `"trilinear"`: trilinear between vertex values, continuous across
    /// faces and levels.
    #[default]
    Trilinear,
    /// `"cells"`: constant in each cell (exact sums over the cells a ray
    /// crosses; no step density).
    Cells,
}

/// The `[render]` table: integrator settings and the frame rate.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    /// Ray segments per cell of the level a ray crosses (default 2; per 2
    /// or 4 cells in bricks smooth enough for `adaptive_step`): the
    /// speed-versus-error knob (docs/scenes.md, "Render settings").
    #[serde(default = "default_density")]
    pub step_density: f64,
    /// A ray stops once less than this fraction of light gets through
    /// (default 1e-4).
    #[serde(default = "default_min_t")]
    pub min_transmittance: f64,
    /// Frames per second: maps frames to USD time codes (default 24).
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// The inner loop: `"packets"` (default; AVX2 lanes where the CPU has
    /// them) or `"scalar"` (the f64 reference).
    #[serde(default)]
    pub kernel: KernelSpec,
    /// Bricks where the field is smooth take coarser steps, up to 4× (true,
    /// the default), within the error bound of docs/rendering.md; false
    /// steps `h / step_density` everywhere (convergence studies).
    #[serde(default = "default_adaptive")]
    pub adaptive_step: bool,
    /// Adaptive pixels: blocks of pixels whose traced corners differ by at
    /// most this fraction of the frame's peak are interpolated (default
    /// 2⁻⁸); 0 traces every pixel (docs/scenes.md, "Render settings").
    #[serde(default = "default_pixel_tolerance")]
    pub pixel_tolerance: f64,
}

/// The `[render]` table's `kernel` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum KernelSpec {
    /// `"packets"`: eight samples at a time (AVX2 where available).
    #[default]
    Packets,
    /// `"scalar"`: the f64 reference loop.
    Scalar,
}

fn default_adaptive() -> bool {
    true
}

fn default_pixel_tolerance() -> f64 {
    crate::render::pixels::DEFAULT_PIXEL_TOLERANCE
}

fn default_fps() -> f64 {
    24.0
}

fn default_density() -> f64 {
    DEFAULT_STEP_DENSITY
}
fn default_min_t() -> f64 {
    DEFAULT_MIN_TRANSMITTANCE
}

impl Default for RenderSpec {
    fn default() -> Self {
        RenderSpec {
            step_density: DEFAULT_STEP_DENSITY,
            min_transmittance: DEFAULT_MIN_TRANSMITTANCE,
            fps: default_fps(),
            kernel: KernelSpec::default(),
            adaptive_step: default_adaptive(),
            pixel_tolerance: default_pixel_tolerance(),
        }
    }
}

/// An output's `pixel` key: how RGBA is stored in the EXR.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PixelKind {
    /// `"half"` (default): 16-bit floats, values clamped to ±65504.
    #[default]
    Half,
    /// `"float"`: 32-bit floats.
    Float,
}

/// One `[[output]]` table: a camera, the files it writes and how.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// The `[camera.NAME]` (a Camera or a StereoPair) to render.
    pub camera: String,
    /// File name; `#` runs are replaced by the zero-padded frame number,
    /// `{eye}` by `left`/`right` when `per_eye` is set.
    pub path: String,
    /// `"A-B"` or `"N"`; default: the camera path's key range, else `"1"`.
    pub frames: Option<String>,
    /// RGBA storage (default half).
    #[serde(default)]
    pub pixel: PixelKind,
    /// EXR compression (default zip).
    #[serde(default)]
    pub compression: CompressionKind,
    /// Extra planes: "depth", "optical_depth", "transmittance".
    #[serde(default)]
    pub aovs: Vec<AovKind>,
    /// Opacity at which `depth` records the distance (default 0.5).
    pub depth_opacity: Option<f64>,
    /// none | frame | sequence (default sequence).
    #[serde(default = "default_norm")]
    pub normalization: NormMode,
    /// highlight (a percentile of lit pixels, default) | average.
    #[serde(default)]
    pub normalization_metering: Metering,
    /// Percentile of lit pixels' luminance used as the reference level.
    pub normalization_percentile: Option<f64>,
    /// Temporal smoothing (Gaussian σ, frames) of the sequence mode.
    pub normalization_smoothing: Option<f64>,
    /// The output's frames are a loop (the frame after the last is the
    /// first): the sequence smoothing wraps around instead of fitting the
    /// two ends apart.
    #[serde(default)]
    pub normalization_loop: bool,
    /// Multiply the pixels by the scale (default: only record it).
    #[serde(default)]
    pub apply_normalization: bool,
    /// A StereoPair writes one file per eye instead of one multi-view file.
    #[serde(default)]
    pub per_eye: bool,
}

fn default_norm() -> NormMode {
    NormMode::Sequence
}

/// An output's `compression` key (the EXR compression,
/// [`crate::output::Compression`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CompressionKind {
    /// `"zip"` (default): lossless zlib.
    #[default]
    Zip,
    /// `"piz"`: lossless wavelet.
    Piz,
    /// `"dwaa"`: lossy DCT on RGB and on the `optical_depth` and
    /// `transmittance` AOVs (DWA compresses every channel named Y, a
    /// warning says so); alpha and depth stay lossless.
    Dwaa,
    /// `"none"`: uncompressed.
    None,
}

/// One entry of an output's `aovs` list: an extra plane beside RGBA
/// (docs/exr-output.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AovKind {
    /// `"depth"` (`depth.Z`): the distance, dataset units, at which the
    /// ray's opacity reaches `depth_opacity` (perspective: camera-space Z;
    /// planar: from the slab's near face; fisheye, equirect: along the
    /// ray); 1e10 where it never does.
    Depth,
    /// `"optical_depth"` (`optical_depth.Y`): τ, the integrated absorption
    /// along the ray, up to early termination.
    OpticalDepth,
    /// `"transmittance"` (`transmittance.Y`): e^(−τ), how much of what
    /// lies behind shows through (1 − alpha).
    Transmittance,
}

/// A whole scene file, as written (docs/scenes.md).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// `[volume]`: the data.
    pub volume: VolumeSpec,
    /// `[transfer]`: field value → colour, emission and absorption
    /// (docs/transfer.md).
    pub transfer: TransferSpec,
    /// `[camera.NAME]` tables by name.
    #[serde(default)]
    pub camera: BTreeMap<String, CameraSpec>,
    /// `[render]` (all defaults when absent).
    #[serde(default)]
    pub render: RenderSpec,
    /// `[path.NAME]` tables by name (the camera each moves is inside).
    #[serde(default)]
    pub path: BTreeMap<String, PathSpec>,
    /// `[[output]]` tables, rendered in order.
    #[serde(default)]
    pub output: Vec<OutputSpec>,
}
