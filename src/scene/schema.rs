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

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeSpec {
    /// A `.vdb` from `amrcast convert`, or any input `convert` reads.
    pub file: String,
    pub field: String,
    /// Finest level to load (model only what the scene needs).
    pub max_level: Option<usize>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    #[serde(default = "default_density")]
    pub step_density: f64,
    #[serde(default = "default_min_t")]
    pub min_transmittance: f64,
    /// Frames per second: maps frames to USD time codes (default 24).
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// The inner loop: `"packets"` (default; AVX2 lanes where the CPU has
    /// them) or `"scalar"` (the f64 reference).
    #[serde(default)]
    pub kernel: KernelSpec,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum KernelSpec {
    #[default]
    Packets,
    Scalar,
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
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PixelKind {
    #[default]
    Half,
    Float,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    pub camera: String,
    /// File name; `#` runs are replaced by the zero-padded frame number,
    /// `{eye}` by `left`/`right` when `per_eye` is set.
    pub path: String,
    /// `"A-B"` or `"N"`; default: the camera path's key range, else `"1"`.
    pub frames: Option<String>,
    #[serde(default)]
    pub pixel: PixelKind,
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CompressionKind {
    #[default]
    Zip,
    Piz,
    Dwaa,
    None,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AovKind {
    Depth,
    OpticalDepth,
    Transmittance,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub volume: VolumeSpec,
    pub transfer: TransferSpec,
    #[serde(default)]
    pub camera: BTreeMap<String, CameraSpec>,
    #[serde(default)]
    pub render: RenderSpec,
    #[serde(default)]
    pub path: BTreeMap<String, PathSpec>,
    #[serde(default)]
    pub output: Vec<OutputSpec>,
}
