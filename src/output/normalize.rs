//! Brightness normalisation (what yt's stereo movies lacked): per-frame statistics
//! and a scale per frame that keeps a movie from jumping in brightness.
//!
//! Pixels stay scene-linear; the scale is metadata (EXR header and a JSON
//! sidecar) that a compositor applies with a Multiply/Grade node, unless the
//! output asks for it to be applied to the pixels.
//!
//! - The **reference level** of an image depends on the metering:
//!   `highlight` (default) takes a high percentile (default 99.5 %) of the
//!   luminance `L = 0.2126 R + 0.7152 G + 0.0722 B` of its lit pixels
//!   (`L > 0`) — robust to a few hot pixels, and a given density keeps its
//!   look as the camera moves; `average` takes the mean luminance of the
//!   whole frame, like a camera's auto-exposure — the frame's overall
//!   brightness stays put, even as a blob grows to fill the frame.
//! - `frame`: each frame's scale is `1 / reference` of that frame.
//! - `sequence`: a cheap low-resolution pre-pass renders every frame of the
//!   output, the logarithms of their reference levels are smoothed over time
//!   with a Gaussian of `smoothing` frames (σ), and `scale = 1 / exp(smoothed)`.
//!   Every shard of a job array computes the same pre-pass, so scales agree
//!   across shards.
//! - `none`: scale 1.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{ensure, Context};
use serde::{Deserialize, Serialize};

use super::order_stats::percentiles;
use super::Image;

/// An output's `normalization` key: where the scale of a frame comes from
/// (module docs). Scenes default to `Sequence`; the type's `Default` is
/// `None`, the no-op.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum NormMode {
    /// `"none"`: scale 1.
    #[default]
    None,
    /// `"frame"`: `1 / reference` of each frame on its own.
    Frame,
    /// `"sequence"`: a low-resolution pre-pass over the output's frames,
    /// log levels smoothed over time.
    Sequence,
}

impl NormMode {
    /// The scene-file spelling (`"none"`, `"frame"`, `"sequence"`), as
    /// written to the EXR header's `amrcast.normalization.mode`.
    pub fn name(self) -> &'static str {
        match self {
            NormMode::None => "none",
            NormMode::Frame => "frame",
            NormMode::Sequence => "sequence",
        }
    }
}

/// Default percentile (of lit pixels' luminance) of highlight metering.
pub const DEFAULT_PERCENTILE: f64 = 99.5;

/// What the reference level measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Metering {
    /// `"highlight"` (default): a high percentile of the lit pixels'
    /// luminance.
    #[default]
    Highlight,
    /// `"average"`: the mean luminance of the whole frame, unlit pixels
    /// included.
    Average,
}

/// Default σ, in frames, of the sequence mode's temporal Gaussian.
pub const DEFAULT_SMOOTHING: f64 = 8.0;

/// Rec. 709 luminance of scene-linear RGB.
#[inline]
pub fn luminance(p: &[f32; 4]) -> f64 {
    0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64
}

/// Statistics of one frame (over all its views, every pixel unless said),
/// in the image's scene-linear units; written to the EXR header as
/// `amrcast.stats.*`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct FrameStats {
    /// Largest luminance.
    pub luminance_max: f64,
    /// Mean luminance.
    pub luminance_mean: f64,
    /// Median luminance.
    pub luminance_p50: f64,
    /// 99th percentile of the luminance.
    pub luminance_p99: f64,
    /// 99.9th percentile of the luminance.
    pub luminance_p999: f64,
    /// Median alpha (coverage).
    pub alpha_p50: f64,
    /// 99th percentile of alpha.
    pub alpha_p99: f64,
    /// The reference level: the chosen percentile of the lit pixels'
    /// luminance (highlight metering) or the mean luminance (average).
    pub reference: f64,
}

/// Statistics of the views of one frame; `reference` by `metering` (at `q`
/// percent for highlight metering). The percentiles are exact (the order
/// statistics of the pixels' values, interpolated as of the sorted
/// values), found in passes over the pixels without a copy of them
/// (`order_stats.rs`).
pub fn frame_stats(views: &[&Image], q: f64, metering: Metering) -> FrameStats {
    let n = views.iter().map(|v| v.rgba.len()).sum::<usize>().max(1) as f64;
    let mean = views.iter().flat_map(|v| v.rgba.iter()).map(luminance).sum::<f64>() / n;
    // The 100th percentile is the largest value (as `total_cmp` orders).
    let [luminance_p50, luminance_p99, luminance_p999, luminance_max] =
        percentiles(views, |p| Some(luminance(p)), [50.0, 99.0, 99.9, 100.0]);
    // Alpha in f32: its order statistics are the same values.
    let [alpha_p50, alpha_p99] = percentiles(views, |p| Some(p[3]), [50.0, 99.0]);
    FrameStats {
        luminance_max,
        luminance_mean: mean,
        luminance_p50,
        luminance_p99,
        luminance_p999,
        alpha_p50,
        alpha_p99,
        reference: match metering {
            // Of the lit pixels (luminance > 0; not NaN).
            Metering::Highlight => percentiles(views, |p| Some(luminance(p)).filter(|&l| l > 0.0), [q])[0],
            Metering::Average => mean,
        },
    }
}

/// `1 / level`, or 1 for a dark frame.
pub fn scale_for(level: f64) -> f64 {
    if level > 0.0 && level.is_finite() {
        1.0 / level
    } else {
        1.0
    }
}

/// Smooths the log reference levels (frame, level) over `sigma` frames and
/// returns the scale per frame: at each frame, a line fitted to the log
/// levels with Gaussian weights (a local-linear fit), whose value there is
/// the smoothed level. Within a shot that is the Gaussian mean; at its first
/// and last frames, where the window holds frames on one side only, a mean
/// would lag a zoom (frames 1–4 of a 1.4× fly-in sat 5–8 % dark) and the
/// line does not: a steady exponential trend is followed exactly everywhere.
/// Dark frames (level 0) take no part and get the smoothed value of their
/// neighbours.
pub fn sequence_scales(levels: &[(i64, f64)], sigma: f64) -> Vec<f64> {
    sequence_scales_looped(levels, sigma, None)
}

/// As [`sequence_scales`], for a sequence that loops every `period` frames
/// when given (frame `f + period` is frame `f`): distances between frames
/// are taken the short way round, so the frames on either side of the
/// loop's seam are fitted as the neighbours they are on screen.
pub fn sequence_scales_looped(levels: &[(i64, f64)], sigma: f64, period: Option<i64>) -> Vec<f64> {
    let offset = |g: i64, f: i64| -> f64 {
        let d = g - f;
        match period {
            // The signed distance in [−P/2, P/2).
            Some(p) if p > 0 => ((d + p / 2).rem_euclid(p) - p / 2) as f64,
            _ => d as f64,
        }
    };
    // The frame opposite on a loop of even period lies as far one way
    // round as the other: half of it at each side, so its odd moments
    // cancel and the fit has the loop's mirror symmetry.
    let odd = |d: f64| match period {
        Some(p) if p > 0 && p % 2 == 0 && d == -(p / 2) as f64 => 0.0,
        _ => 1.0,
    };
    let lit: Vec<(i64, f64)> =
        levels.iter().filter(|(_, l)| *l > 0.0 && l.is_finite()).map(|&(f, l)| (f, l.ln())).collect();
    levels
        .iter()
        .map(|&(f, _)| {
            if lit.is_empty() {
                return 1.0;
            }
            // Weighted sums of 1, d, d², log level and d · log level, d the
            // distance in frames.
            let (mut sw, mut sd, mut sdd, mut s, mut sds) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for &(g, ll) in &lit {
                let d = offset(g, f);
                let w = if sigma > 0.0 { (-0.5 * (d / sigma).powi(2)).exp() } else { (d == 0.0) as u8 as f64 };
                sw += w;
                sd += w * d * odd(d);
                sdd += w * d * d;
                s += w * ll;
                sds += w * d * ll * odd(d);
            }
            if sw < 1e-300 {
                // Far from every lit frame: the nearest one.
                let near = lit.iter().min_by(|a, b| offset(a.0, f).abs().total_cmp(&offset(b.0, f).abs())).unwrap();
                return scale_for(near.1.exp());
            }
            // The line's value at d = 0; the mean where the fit has no
            // slope to give (one lit frame in reach, or σ = 0).
            let det = sw * sdd - sd * sd;
            let level = if det > 1e-9 * sw * sdd.max(f64::MIN_POSITIVE) { (sdd * s - sd * sds) / det } else { s / sw };
            scale_for(level.exp())
        })
        .collect()
}

/// The JSON sidecar written beside a sequence (`<shot>.normalization.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    /// Always `"amrcast-normalization"`: what the file is.
    pub format: String,
    /// The layout's version (1).
    pub version: u32,
    /// The output's normalisation mode.
    pub mode: NormMode,
    /// What the reference levels measure.
    pub metering: Metering,
    /// The highlight metering's percentile.
    pub percentile: f64,
    /// The sequence mode's σ, frames.
    pub smoothing_frames: f64,
    /// Whether the scales were already applied to the pixels.
    pub applied: bool,
    /// How to use it, for people opening the file.
    pub how_to_apply: String,
    /// Per frame (by frame number): the scale and the reference level it
    /// came from (the pre-pass level for `sequence`).
    pub frames: BTreeMap<String, SidecarFrame>,
    /// Sequence mode: what the pre-pass rendered (the scene file's hash
    /// and the volume file's size and modification time). A later run of
    /// the same scene on the same data takes the scales from here instead
    /// of rendering the pre-pass again; absent when the data had no file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prepass_of: Option<String>,
}

/// One frame's entry in a [`Sidecar`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SidecarFrame {
    /// The factor RGB is multiplied by.
    pub scale: f64,
    /// The reference level the scale came from (scene-linear luminance).
    pub reference: f64,
}

/// The sidecar's `how_to_apply` text.
const HOW_TO_APPLY: &str = "Pixels are scene-linear and unscaled (unless applied = true). Multiply RGB (not alpha) \
    by frames[N].scale: Nuke: a Multiply node (channels rgb) with value = scale, or read the EXR header attribute \
    amrcast.normalization.scale in an expression; Blender compositor: a Mix (Multiply) or RGB Curves node, or \
    set the value per frame with a driver.";

impl Sidecar {
    /// A sidecar with these settings and no frames yet.
    pub fn new(mode: NormMode, metering: Metering, percentile: f64, smoothing: f64, applied: bool) -> Sidecar {
        Sidecar {
            format: "amrcast-normalization".into(),
            version: 1,
            mode,
            metering,
            percentile,
            smoothing_frames: smoothing,
            applied,
            how_to_apply: HOW_TO_APPLY.into(),
            frames: BTreeMap::new(),
            prepass_of: None,
        }
    }

    /// Whether `other`'s scales were made the same way as this one's (mode,
    /// metering, percentile, and whether they are applied), so that their
    /// frames' entries may stand together.
    pub fn same_settings(&self, other: &Sidecar) -> bool {
        self.mode == other.mode
            && self.metering == other.metering
            && self.percentile == other.percentile
            && self.applied == other.applied
    }
}

/// The EXR header attribute (`float`, or `double`) holding a frame's
/// normalisation scale; used when neither `--scale` nor `--normalization`
/// is given.
pub const NORMALIZATION_ATTRIBUTE: &str = "amrcast.normalization.scale";

/// The EXR header attribute (`int`) that, when non-zero, says the pixels
/// already carry the normalisation scale; the preview then applies none.
pub const NORMALIZATION_APPLIED_ATTRIBUTE: &str = "amrcast.normalization.applied";

/// A normalisation sidecar as a preview reads it: `{"frames": {"<frame
/// number>": {"scale": S}, …}, "scale": S, "applied": false}`; all keys
/// optional, other keys (those [`Sidecar`] writes too) ignored. A frame's
/// scale is its entry's, else the top-level one; `"applied": true` (the
/// pixels already carry the scales) makes every scale 1.
#[derive(Clone, Debug, PartialEq)]
pub struct Normalization {
    /// The file it was read from (for messages).
    pub path: PathBuf,
    /// Scale per frame number.
    pub frames: HashMap<i64, f32>,
    /// The fallback scale.
    pub scale: Option<f32>,
    /// Whether the pixels already carry the scales.
    pub applied: bool,
}

/// The keys of a sidecar a preview reads.
#[derive(Deserialize)]
struct SidecarScales {
    #[serde(default)]
    frames: BTreeMap<String, FrameScale>,
    scale: Option<f64>,
    #[serde(default)]
    applied: bool,
}

#[derive(Deserialize)]
struct FrameScale {
    scale: f64,
}

impl Normalization {
    /// Reads and checks a sidecar file.
    pub fn load(path: &Path) -> anyhow::Result<Normalization> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Normalization::parse(&text, path).with_context(|| format!("normalisation file {}", path.display()))
    }

    /// Parses a sidecar's text (`path` is kept for messages).
    pub fn parse(text: &str, path: &Path) -> anyhow::Result<Normalization> {
        let file: SidecarScales = serde_json::from_str(text)?;
        let checked = |s: f64, what: &str| -> anyhow::Result<f32> {
            let s = s as f32;
            ensure!(s.is_finite() && s > 0.0, "{what} is {s}; a scale must be positive and finite");
            Ok(s)
        };
        let scale = file.scale.map(|s| checked(s, "\"scale\"")).transpose()?;
        let mut frames = HashMap::new();
        for (k, entry) in &file.frames {
            let n: i64 = k.trim().parse().with_context(|| format!("\"frames\": key {k:?} is not a frame number"))?;
            let s = checked(entry.scale, &format!("frame {k} scale"))?;
            ensure!(frames.insert(n, s).is_none(), "frame {n} is listed twice");
        }
        Ok(Normalization { path: path.to_path_buf(), frames, scale, applied: file.applied })
    }

    /// The scale to apply to frame `n` (1 when already applied).
    pub fn scale_for(&self, n: i64) -> anyhow::Result<f32> {
        if self.applied {
            return Ok(1.0);
        }
        self.frames.get(&n).copied().or(self.scale).with_context(|| {
            format!("normalisation file {} has no entry for frame {n} and no top-level \"scale\"", self.path.display())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sidecar_scales() {
        let n =
            Normalization::parse(r#"{"frames": {"0003": {"scale": 0.5}}, "scale": 2}"#, Path::new("n.json")).unwrap();
        assert_eq!(n.scale_for(3).unwrap(), 0.5);
        assert_eq!(n.scale_for(4).unwrap(), 2.0);
        let n = Normalization::parse(r#"{"frames": {"1": {"scale": 0.5}}}"#, Path::new("n.json")).unwrap();
        assert!(format!("{:#}", n.scale_for(2).unwrap_err()).contains("no entry for frame 2"));
        let n = Normalization::parse(r#"{"frames": {"1": {"scale": 0.5}}, "applied": true}"#, Path::new("n")).unwrap();
        assert_eq!(n.scale_for(1).unwrap(), 1.0);
        assert!(Normalization::parse(r#"{"scale": -1}"#, Path::new("n.json")).is_err());
        assert!(Normalization::parse(r#"{"frames": {"x": {"scale": 1}}}"#, Path::new("n.json")).is_err());
        let e = Normalization::parse(r#"{"frames": {"1": {"scale": "a"}}}"#, Path::new("n.json")).unwrap_err();
        assert!(e.to_string().contains("line 1 column"), "{e}");
        // What the renderer writes, read back.
        let mut side = Sidecar::new(NormMode::Frame, Metering::Highlight, 99.0, 0.0, false);
        side.frames.insert("7".into(), SidecarFrame { scale: 0.25, reference: 4.0 });
        let n = Normalization::parse(&serde_json::to_string(&side).unwrap(), Path::new("n.json")).unwrap();
        assert_eq!(n.scale_for(7).unwrap(), 0.25);
    }

    #[test]
    fn percentiles_and_scales() {
        let mut img = Image::new(10, 10);
        for (i, p) in img.rgba.iter_mut().enumerate() {
            let v = i as f32 / 99.0;
            *p = [v, v, v, 1.0];
        }
        let s = frame_stats(&[&img], 50.0, Metering::Highlight);
        assert!((s.luminance_max - 1.0).abs() < 1e-6);
        assert!((s.luminance_p50 - 0.5).abs() < 1e-6);
        // Lit pixels exclude the single zero.
        assert!(s.reference > 0.5);
        assert_eq!(scale_for(0.0), 1.0);
        assert_eq!(scale_for(4.0), 0.25);
    }

    #[test]
    fn sequence_scales_are_smooth_and_exact_for_geometric_growth() {
        // Reference levels growing geometrically (a zoom): log-linear, which
        // the local-linear fit follows exactly, the first and last frames too
        // (a Gaussian mean there sat 2.3x off for a 51x zoom over 30 frames).
        let levels: Vec<(i64, f64)> = (1..=60).map(|f| (f, 2f64.powf(f as f64 / 10.0))).collect();
        let s = sequence_scales(&levels, 4.0);
        for (i, &(f, _)) in levels.iter().enumerate() {
            assert!((s[i] * 2f64.powf(f as f64 / 10.0) - 1.0).abs() < 1e-9, "frame {f}: {}", s[i]);
        }
        let zoom: Vec<(i64, f64)> = (1..=30).map(|f| (f, 51f64.powf((f - 1) as f64 / 29.0))).collect();
        let s = sequence_scales(&zoom, 8.0);
        assert!(s.iter().zip(&zoom).all(|(s, (_, l))| (s * l - 1.0).abs() < 1e-9), "{s:?}");
        // A constant level with one lit frame, and with σ = 0: the level itself.
        assert_eq!(sequence_scales(&[(1, 0.0), (2, 4.0), (3, 0.0)], 3.0), [0.25; 3]);
        assert_eq!(sequence_scales(&[(1, 2.0), (2, 4.0)], 0.0), [0.5, 0.25]);
        // A single flash is smoothed away.
        let mut flash: Vec<(i64, f64)> = (1..=41).map(|f| (f, 1.0)).collect();
        flash[20].1 = 100.0;
        let s = sequence_scales(&flash, 6.0);
        let jumps = s.windows(2).map(|w| (w[1] / w[0]).ln().abs()).fold(0.0, f64::max);
        assert!(jumps < 0.2, "largest frame-to-frame change {jumps}");
        assert_eq!(sequence_scales(&[(1, 0.0), (2, 0.0)], 3.0), [1.0, 1.0]);
    }

    #[test]
    fn a_looped_sequence_is_smoothed_across_its_seam() {
        // An orbit's levels: periodic, brightest where the loop closes.
        let period = 48;
        let level = |f: i64| (0.8 * (std::f64::consts::TAU * (f - 1) as f64 / period as f64).cos()).exp();
        let levels: Vec<(i64, f64)> = (1..=period).map(|f| (f, level(f))).collect();
        let step = |s: &[f64], a: usize, b: usize| (s[b] / s[a]).ln().abs();
        // Fitted as two free ends, the seam jumps by several times the
        // level's own change there; wrapped, it is a step like its
        // neighbours (the level is mirror-symmetric about frame 1, so the
        // steps P → 1 and 1 → 2 are equal) and no larger than the level's.
        let open = sequence_scales(&levels, 8.0);
        let looped = sequence_scales_looped(&levels, 8.0, Some(period));
        let seam = |s: &[f64]| step(s, s.len() - 1, 0);
        let true_seam = (level(1) / level(period)).ln().abs();
        assert!(seam(&open) > 3.0 * true_seam, "open seam {} level's {true_seam}", seam(&open));
        assert!((seam(&looped) - step(&looped, 0, 1)).abs() < 1e-9, "looped seam {}", seam(&looped));
        assert!(seam(&looped) <= true_seam, "looped seam {} level's {true_seam}", seam(&looped));
        // A loop has no first frame: starting it elsewhere gives the same
        // scale to every frame.
        let shifted: Vec<(i64, f64)> = (1..=period).map(|f| (f, level(f + 17))).collect();
        let s = sequence_scales_looped(&shifted, 8.0, Some(period));
        for f in 0..period as usize {
            let same = looped[(f + 17) % period as usize];
            assert!((s[f] / same - 1.0).abs() < 1e-12, "frame {}: {} against {same}", f + 1, s[f]);
        }
    }
}
