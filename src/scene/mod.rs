//! Scene files (TOML, or JSON with the same shape): what to render, how and
//! where to. See docs/scenes.md for the reference; every file in `scenes/`
//! exercises it.
//!
//! ```toml
//! [volume]                 # paths are relative to the scene file
//! file = "data/gauss.vdb"
//! field = "density"
//! [transfer]               # see docs/transfer.md
//! scale = "log"
//! range = [-3.0, 3.0]
//! layers = [{ center = 1.0, width = 0.1, color = [1, 0.6, 0.2], emission = 5, absorption = 1 }]
//! [camera.main]
//! type = "Camera"
//! lens = "planar"          # or "perspective"
//! position = [0.5, 0.5, 2.0]
//! focus = [0.5, 0.5, 0.5]
//! up = [0.0, 1.0, 0.0]
//! width = [1.0, 1.0, 1.0]
//! resolution = [512, 512]
//! [render]
//! step_density = 2.0
//! [[output]]
//! camera = "main"
//! path = "out/main.exr"
//! ```
//!
//! Unknown keys and wrong types are errors with the file, line and column;
//! semantic errors (a missing camera, an impossible camera) name the file,
//! the table and what was expected.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::Deserialize;

use crate::camera::path::{CameraPath, PathSpec, Pose};
use crate::camera::stereo::{self, Interocular, Stereo, StereoMode};
use crate::camera::{self, Camera, Equirect, Fisheye, Frame, Lens, Perspective, Planar};
use crate::output::normalize::{Metering, NormMode};
use crate::render::integrate::{Integrator, DEFAULT_MIN_TRANSMITTANCE, DEFAULT_STEP_DENSITY};
use crate::transfer::TransferSpec;
use crate::usd;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeSpec {
    /// A `.vdb` from `amrcast convert`, or any input `convert` reads.
    pub file: String,
    pub field: String,
    /// Finest level to load (model only what the scene needs).
    pub max_level: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LensKind {
    #[default]
    Planar,
    Perspective,
    Fisheye,
    Equirect,
}

/// One `[camera.NAME]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    #[serde(rename = "type")]
    pub kind: String,
    pub lens: Option<LensKind>,
    pub position: Option<[f64; 3]>,
    pub focus: Option<[f64; 3]>,
    /// View direction (from the camera into the scene), instead of `position`.
    pub normal: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
    /// Planar: image-plane width, height and depth.
    pub width: Option<[f64; 3]>,
    pub resolution: Option<[usize; 2]>,
    /// Perspective (UsdGeomCamera; focal length and apertures in one unit).
    pub focal_length: Option<f64>,
    pub horizontal_aperture: Option<f64>,
    pub vertical_aperture: Option<f64>,
    pub horizontal_aperture_offset: Option<f64>,
    pub vertical_aperture_offset: Option<f64>,
    /// Perspective: horizontal field of view in degrees (sets the focal
    /// length). Fisheye: the field of view across the circle (default 180).
    pub fov: Option<f64>,
    pub clipping_range: Option<[f64; 2]>,
    /// Fisheye: degrees the dome's zenith is tilted towards its front.
    pub tilt: Option<f64>,
    /// StereoPair: the camera whose eyes these are.
    pub camera: Option<String>,
    /// StereoPair: toe-in | off-axis | ods (default: off-axis for
    /// perspective, toe-in for planar, ods for fisheye and equirect).
    pub mode: Option<StereoMode>,
    /// StereoPair: relative to the image-plane width, or `{ absolute = d }`.
    pub interocular: Option<Interocular>,
    /// StereoPair: distance of the zero-parallax plane (default: the focus).
    pub zero_parallax: Option<f64>,
    /// StereoPair (ods): offset ∝ cos(latitude)^pole_attenuation (default 1).
    pub pole_attenuation: Option<f64>,
    /// StereoPair: warn when on-screen parallax exceeds this fraction of
    /// the image width (default 1/30).
    pub parallax_budget: Option<f64>,
    /// USD (docs/usd.md): a layer, relative to the scene file, that defines
    /// this camera (Camera: `prim`; StereoPair: `left`/`right` or by
    /// stereoRole).
    pub usd: Option<String>,
    pub prim: Option<String>,
    pub left: Option<String>,
    pub right: Option<String>,
    /// USD: the length of one dataset unit in metres; converts the stage's
    /// metersPerUnit (default: a stage unit is a dataset unit).
    pub meters_per_unit: Option<f64>,
    /// USD: the frame at which the stage's startTimeCode plays (default:
    /// time code = frame · timeCodesPerSecond / fps).
    pub usd_start_frame: Option<f64>,
}

/// Names of the keys only a StereoPair may set, and whether `c` sets them.
fn stereo_keys(c: &CameraSpec) -> [(&'static str, bool); 6] {
    [
        ("camera", c.camera.is_some()),
        ("mode", c.mode.is_some()),
        ("interocular", c.interocular.is_some()),
        ("zero_parallax", c.zero_parallax.is_some()),
        ("pole_attenuation", c.pole_attenuation.is_some()),
        ("parallax_budget", c.parallax_budget.is_some()),
    ]
}

/// Keys only a Camera may set.
fn lens_keys(c: &CameraSpec) -> [(&'static str, bool); 15] {
    [
        ("position", c.position.is_some()),
        ("focus", c.focus.is_some()),
        ("normal", c.normal.is_some()),
        ("up", c.up.is_some()),
        ("width", c.width.is_some()),
        ("resolution", c.resolution.is_some()),
        ("focal_length", c.focal_length.is_some()),
        ("horizontal_aperture", c.horizontal_aperture.is_some()),
        ("vertical_aperture", c.vertical_aperture.is_some()),
        ("horizontal_aperture_offset", c.horizontal_aperture_offset.is_some()),
        ("vertical_aperture_offset", c.vertical_aperture_offset.is_some()),
        ("fov", c.fov.is_some()),
        ("clipping_range", c.clipping_range.is_some()),
        ("tilt", c.tilt.is_some()),
        ("lens", c.lens.is_some()),
    ]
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

/// A domain box: (left, right) corners.
pub type Bounds = ([f64; 3], [f64; 3]);

/// What an output renders at one frame.
#[derive(Debug, Clone)]
pub enum Shot {
    Mono(Camera),
    /// Left and right eyes, with the interocular distance used and the
    /// estimated largest parallax (fraction of the image width) and budget.
    Stereo {
        eyes: Box<[Camera; 2]>,
        interocular: f64,
        parallax: f64,
        budget: f64,
    },
}

/// A parsed scene and where it came from.
#[derive(Debug, Clone)]
pub struct Scene {
    pub path: PathBuf,
    pub file: SceneFile,
    /// Compiled `[path.*]`, keyed by the camera they move.
    paths: BTreeMap<String, CameraPath>,
    /// The file's text, to point semantic errors at a line.
    text: String,
}

impl Scene {
    pub fn load(path: &Path) -> anyhow::Result<Scene> {
        if usd::stage::is_stage(path) {
            return Scene::from_usd_stage(path, None);
        }
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read scene {}", path.display()))?;
        Scene::parse(&text, path)
    }

    /// A USD stage as the scene (docs/usd.md): its RenderSettings `settings`
    /// (default: the stage's renderSettingsPrimPath).
    pub fn from_usd_stage(path: &Path, settings: Option<&str>) -> anyhow::Result<Scene> {
        usd::stage::load_scene(path, settings)
    }

    /// Parses TOML (or JSON when the name ends in `.json`) and checks it.
    pub fn parse(text: &str, path: &Path) -> anyhow::Result<Scene> {
        let file: SceneFile = if path.extension().is_some_and(|e| e == "json") {
            serde_json::from_str(text)
                .map_err(|e| anyhow::anyhow!("{}: line {}, column {}: {e}", path.display(), e.line(), e.column()))?
        } else {
            toml::from_str(text).map_err(|e| {
                let at = e
                    .span()
                    .map(|s| line_col(text, s.start))
                    .map(|(l, c)| format!("line {l}, column {c}: "))
                    .unwrap_or_default();
                anyhow::anyhow!("{}: {at}{}", path.display(), e.message())
            })?
        };
        let mut scene = Scene { path: path.to_path_buf(), file, paths: BTreeMap::new(), text: text.to_string() };
        scene.check()?;
        for (name, ps) in &scene.file.path {
            let compiled = CameraPath::from_spec(ps).with_context(|| format!("{}: [path.{name}]", path.display()))?;
            scene.paths.insert(ps.camera.clone(), compiled);
        }
        Ok(scene)
    }

    /// `FILE: line L, column C` of `key` inside the `nth` table whose header
    /// is `header` (or of the header itself), for errors TOML parsing cannot
    /// see; just `FILE` when it cannot be found (JSON, inline tables).
    fn at(&self, header: &str, nth: usize, key: Option<&str>) -> String {
        let file = self.path.display().to_string();
        let lines: Vec<&str> = self.text.lines().collect();
        let Some(start) =
            lines.iter().enumerate().filter(|(_, l)| l.trim_start().starts_with(header)).map(|(i, _)| i).nth(nth)
        else {
            return file;
        };
        let mut found = (start, lines[start].len() - lines[start].trim_start().len());
        if let Some(key) = key {
            for (i, l) in lines.iter().enumerate().skip(start + 1) {
                let t = l.trim_start();
                if t.starts_with('[') {
                    break;
                }
                if t.strip_prefix(key).is_some_and(|r| r.trim_start().starts_with('=')) {
                    let value = l.find('=').map_or(0, |e| e + 1 + l[e + 1..].len() - l[e + 1..].trim_start().len());
                    found = (i, value);
                    break;
                }
            }
        }
        format!("{file}: line {}, column {}", found.0 + 1, found.1 + 1)
    }

    fn check(&self) -> anyhow::Result<()> {
        let p = self.path.display();
        let f = &self.file;
        for (name, c) in &f.camera {
            if c.usd.is_some() && (c.kind == "Camera" || c.kind == "StereoPair") {
                let dir = self.path.parent().unwrap_or(Path::new(""));
                if let Err(e) = usd::rig::validate(c, &c.kind, dir, f.render.fps) {
                    bail!("{}: [camera.{name}]: {:#}", self.at(&cam_hdr(name), 0, Some(e.key)), e.error);
                }
                continue;
            }
            if let Some((k, _)) = usd::rig::usd_only_keys(c).iter().find(|(_, set)| *set) {
                bail!(
                    "{}: [camera.{name}]: {k} applies to cameras from USD (usd = \"LAYER\")",
                    self.at(&cam_hdr(name), 0, Some(k))
                );
            }
            match c.kind.as_str() {
                "Camera" => {
                    if let Some((k, _)) = stereo_keys(c).iter().find(|(_, set)| *set) {
                        bail!(
                            "{}: [camera.{name}]: {k} belongs to a StereoPair, not a Camera",
                            self.at(&cam_hdr(name), 0, Some(k))
                        );
                    }
                    let Some(res) = c.resolution else {
                        bail!(
                            "{}: [camera.{name}]: missing resolution = [width, height]",
                            self.at(&cam_hdr(name), 0, None)
                        );
                    };
                    check_resolution(res).map_err(|e| {
                        anyhow::anyhow!("{}: [camera.{name}]: {e}", self.at(&cam_hdr(name), 0, Some("resolution")))
                    })?;
                }
                "StereoPair" => {
                    if let Some((k, _)) = lens_keys(c).iter().find(|(_, set)| *set) {
                        bail!(
                            "{}: [camera.{name}]: {k} belongs to the Camera a StereoPair names, not to the StereoPair",
                            self.at(&cam_hdr(name), 0, Some(k))
                        );
                    }
                    let Some(base) = &c.camera else {
                        bail!(
                            "{}: [camera.{name}]: a StereoPair needs camera = \"NAME\" (the camera whose eyes it makes)",
                            self.at(&cam_hdr(name), 0, None)
                        );
                    };
                    match f.camera.get(base) {
                        None => bail!(
                            "{}: [camera.{name}]: camera = \"{base}\" names no camera (defined: {})",
                            self.at(&cam_hdr(name), 0, Some("camera")),
                            names(&f.camera)
                        ),
                        Some(b) if b.kind != "Camera" => {
                            bail!(
                                "{}: [camera.{name}]: camera = \"{base}\" is a {}; a StereoPair needs a Camera",
                                self.at(&cam_hdr(name), 0, Some("camera")),
                                b.kind
                            )
                        }
                        _ => {}
                    }
                }
                other => bail!(
                    "{}: [camera.{name}]: type = \"{other}\"; expected \"Camera\" or \"StereoPair\"",
                    self.at(&cam_hdr(name), 0, Some("type"))
                ),
            }
        }
        for (name, ps) in &f.path {
            match f.camera.get(&ps.camera) {
                None => bail!(
                    "{}: [path.{name}]: camera = \"{}\" names no camera (defined: {})",
                    self.at(&format!("[path.{name}]"), 0, Some("camera")),
                    ps.camera,
                    names(&f.camera)
                ),
                Some(c) if c.usd.is_some() => bail!(
                    "{}: [path.{name}]: camera = \"{}\" comes from USD; its animation is the layer's time samples",
                    self.at(&format!("[path.{name}]"), 0, Some("camera")),
                    ps.camera
                ),
                Some(c) if c.kind != "Camera" => bail!(
                    "{}: [path.{name}]: camera = \"{}\" is a {}; paths move Cameras (a StereoPair follows its camera's path)",
                    self.at(&format!("[path.{name}]"), 0, Some("camera")),
                    ps.camera,
                    c.kind
                ),
                _ => {}
            }
            if let Some((other, _)) = f.path.iter().find(|(n, o)| *n != name && o.camera == ps.camera) {
                bail!("{p}: [path.{name}] and [path.{other}] both move camera \"{}\"", ps.camera);
            }
        }
        let r = &f.render;
        if !(r.step_density.is_finite() && r.step_density > 0.0 && r.step_density <= 1e4) {
            bail!("{p}: [render] step_density = {}; expected a number in (0, 1e4]", r.step_density);
        }
        if !(r.fps.is_finite() && r.fps > 0.0) {
            bail!("{p}: [render] fps = {}; expected a positive number", r.fps);
        }
        if !(r.min_transmittance >= 0.0 && r.min_transmittance < 1.0) {
            bail!("{p}: [render] min_transmittance = {}; expected a number in [0, 1)", r.min_transmittance);
        }
        if f.output.is_empty() {
            bail!("{p}: no [[output]] tables; nothing to render");
        }
        for (i, o) in f.output.iter().enumerate() {
            if !f.camera.contains_key(&o.camera) {
                let have: Vec<&str> = f.camera.keys().map(|s| s.as_str()).collect();
                bail!(
                    "{}: output {} names camera \"{}\", but the scene defines {}",
                    self.at("[[output]]", i, Some("camera")),
                    i + 1,
                    o.camera,
                    if have.is_empty() { "no cameras".to_string() } else { format!("only: {}", have.join(", ")) }
                );
            }
            if let Some(fr) = &o.frames {
                parse_frames(fr).with_context(|| format!("{p}: output {}: frames", i + 1))?;
            }
            if let Some(d) = o.depth_opacity {
                if !(d > 0.0 && d < 1.0) {
                    bail!("{p}: output {}: depth_opacity = {d}; expected a number in (0, 1)", i + 1);
                }
            }
            if let Some(q) = o.normalization_percentile {
                if !(q > 0.0 && q <= 100.0) {
                    bail!("{p}: output {}: normalization_percentile = {q}; expected (0, 100]", i + 1);
                }
            }
            if let Some(sm) = o.normalization_smoothing {
                if !(sm >= 0.0 && sm.is_finite()) {
                    bail!("{p}: output {}: normalization_smoothing = {sm}; expected frames >= 0", i + 1);
                }
            }
            let stereo = f.camera.get(&o.camera).is_some_and(|c| c.kind == "StereoPair");
            if o.per_eye && !stereo {
                bail!("{p}: output {}: per_eye needs a StereoPair camera, and \"{}\" is a Camera", i + 1, o.camera);
            }
        }
        Ok(())
    }

    /// The frames output `i` renders, in order.
    pub fn output_frames(&self, i: usize) -> anyhow::Result<Vec<i64>> {
        let o = &self.file.output[i];
        let (a, b) = match &o.frames {
            Some(f) => parse_frames(f)?,
            None => match self.path_for(&o.camera) {
                Some(path) => {
                    let (a, b) = path.frame_range();
                    (a.round() as i64, b.round() as i64)
                }
                None => self.usd_frame_range(&o.camera)?.unwrap_or((1, 1)),
            },
        };
        if b.checked_sub(a).is_none_or(|n| !(0..=MAX_FRAMES).contains(&n)) {
            bail!(
                "{}: output {}: frames {a}..{b} (from the camera path's keys); expected at most {MAX_FRAMES} frames",
                self.path.display(),
                i + 1
            );
        }
        let frames: Vec<i64> = (a..=b).collect();
        if frames.len() > 1 && !o.path.contains('#') {
            bail!(
                "{}: output {}: {} frames but path \"{}\" has no #### for the frame number",
                self.path.display(),
                i + 1,
                frames.len(),
                o.path
            );
        }
        Ok(frames)
    }

    /// The file output `i` writes at `frame` (`eye` for per-eye outputs).
    pub fn output_path(&self, i: usize, frame: i64, eye: Option<&str>) -> PathBuf {
        let mut pattern = self.file.output[i].path.clone();
        if let Some(eye) = eye {
            pattern = if pattern.contains("{eye}") {
                pattern.replace("{eye}", eye)
            } else {
                // Before the frame number, else before the extension.
                let at =
                    pattern.find('#').map(|i| pattern[..i].trim_end_matches(['.', '_']).len()).unwrap_or_else(|| {
                        pattern.rfind('.').filter(|&d| !pattern[d..].contains('/')).unwrap_or(pattern.len())
                    });
                format!("{}_{eye}{}", &pattern[..at], &pattern[at..])
            };
        }
        self.resolve(&expand_frame(&pattern, frame))
    }

    /// The sidecar of output `i`: its path without the frame number and
    /// extension, plus `.normalization.json`.
    pub fn sidecar_path(&self, i: usize) -> PathBuf {
        let pattern = self.file.output[i].path.replace("{eye}", "");
        let stem = match pattern.find('#') {
            Some(h) => pattern[..h].trim_end_matches(['.', '_', '-']).to_string(),
            None => pattern.rsplit_once('.').map_or(pattern.clone(), |(a, _)| a.to_string()),
        };
        self.resolve(&format!("{stem}.normalization.json"))
    }

    /// The path moving a camera (a StereoPair's: its camera's).
    fn path_for(&self, camera: &str) -> Option<&CameraPath> {
        let c = self.file.camera.get(camera)?;
        let base = if c.kind == "StereoPair" { c.camera.as_deref()? } else { camera };
        self.paths.get(base)
    }

    /// The frames of the USD layer a camera (or its StereoPair's camera)
    /// comes from, when the layer authors a time-code range.
    fn usd_frame_range(&self, camera: &str) -> anyhow::Result<Option<(i64, i64)>> {
        let Some(mut c) = self.file.camera.get(camera) else { return Ok(None) };
        if c.usd.is_none() {
            match c.camera.as_ref().and_then(|b| self.file.camera.get(b)) {
                Some(b) => c = b,
                None => return Ok(None),
            }
        }
        if c.usd.is_none() {
            return Ok(None);
        }
        let dir = self.path.parent().unwrap_or(Path::new(""));
        usd::rig::frame_range(c, dir, self.file.render.fps)
            .with_context(|| format!("{}: [camera.{camera}]", self.path.display()))
    }

    /// What camera `name` sees at `frame`: one view, or two eyes.
    pub fn shot(&self, name: &str, frame: i64, domain: Bounds) -> anyhow::Result<Shot> {
        let p = self.path.display();
        let c = self.file.camera.get(name).with_context(|| format!("{p}: no camera \"{name}\""))?;
        let dir = self.path.parent().unwrap_or(Path::new(""));
        let fps = self.file.render.fps;
        if c.kind == "StereoPair" && c.usd.is_some() {
            let eyes =
                usd::rig::pair(c, dir, fps, frame).with_context(|| format!("{p}: [camera.{name}] at frame {frame}"))?;
            let (parallax, interocular) = usd_parallax(&eyes, domain);
            return Ok(Shot::Stereo {
                eyes: Box::new(eyes),
                interocular,
                parallax,
                budget: c.parallax_budget.unwrap_or(1.0 / 30.0),
            });
        }
        let (base_name, pair) =
            if c.kind == "StereoPair" { (c.camera.clone().unwrap(), Some(c)) } else { (name.to_string(), None) };
        let mut base = self.file.camera[&base_name].clone();
        if let Some(path) = self.paths.get(&base_name) {
            apply_pose(&mut base, &path.at(frame as f64));
        }
        let cam = if base.usd.is_some() { usd::rig::mono(&base, dir, fps, frame) } else { build_camera(&base, domain) }
            .with_context(|| format!("{p}: [camera.{base_name}] at frame {frame}"))?;
        let Some(pair) = pair else { return Ok(Shot::Mono(cam)) };
        let centre = [0, 1, 2].map(|a| 0.5 * (domain.0[a] + domain.1[a]));
        let focus = base.focus.unwrap_or(centre);
        let mode = pair.mode.unwrap_or(match cam.lens {
            Lens::Planar(_) => StereoMode::ToeIn,
            Lens::Perspective(_) => StereoMode::OffAxis,
            Lens::Fisheye(_) | Lens::Equirect(_) => StereoMode::Ods,
        });
        let s = Stereo {
            mode,
            interocular: pair.interocular.unwrap_or(Interocular::Relative(0.03)),
            zero_parallax: pair.zero_parallax,
            pole_attenuation: pair.pole_attenuation.unwrap_or(1.0),
        };
        let (eyes, iod) =
            stereo::eyes(&cam, focus, &s).with_context(|| format!("{p}: [camera.{name}] at frame {frame}"))?;
        let parallax = stereo::max_parallax(&cam, focus, &s, iod, domain);
        Ok(Shot::Stereo {
            eyes: Box::new(eyes),
            interocular: iod,
            parallax,
            budget: pair.parallax_budget.unwrap_or(1.0 / 30.0),
        })
    }

    /// A path in the scene, relative to the scene file's directory.
    pub fn resolve(&self, rel: &str) -> PathBuf {
        if rel.starts_with("synthetic:") {
            return PathBuf::from(rel);
        }
        let dir = self.path.parent().unwrap_or(Path::new(""));
        dir.join(rel)
    }

    pub fn integrator(&self) -> Integrator {
        Integrator {
            step_density: self.file.render.step_density,
            min_transmittance: self.file.render.min_transmittance,
        }
    }

    /// The named mono camera at frame 1; `domain` (left, right) supplies
    /// defaults.
    pub fn camera(&self, name: &str, domain: Bounds) -> anyhow::Result<Camera> {
        match self.shot(name, 1, domain)? {
            Shot::Mono(c) => Ok(c),
            Shot::Stereo { .. } => bail!("{}: camera \"{name}\" is a StereoPair", self.path.display()),
        }
    }
}

/// Largest horizontal parallax (fraction of the image width) of the domain's
/// corners and centre between two eyes authored in USD, and the distance
/// between the eyes.
fn usd_parallax(eyes: &[Camera; 2], (lo, hi): Bounds) -> (f64, f64) {
    let mut worst: f64 = 0.0;
    for i in 0..9 {
        let p = if i == 8 {
            [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]))
        } else {
            [0, 1, 2].map(|a| if i >> a & 1 == 1 { hi[a] } else { lo[a] })
        };
        if let (Some(l), Some(r)) = (eyes[0].project(p), eyes[1].project(p)) {
            worst = worst.max((l[0] - r[0]).abs() / eyes[0].resolution[0] as f64);
        }
    }
    let iod = camera::norm(camera::sub(eyes[0].pose().0, eyes[1].pose().0));
    (worst, iod)
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn cam_hdr(name: &str) -> String {
    format!("[camera.{name}]")
}

fn names<T>(m: &BTreeMap<String, T>) -> String {
    if m.is_empty() {
        "none".into()
    } else {
        m.keys().cloned().collect::<Vec<_>>().join(", ")
    }
}

/// Most frames one output may span (a range one longer than this is refused).
pub const MAX_FRAMES: i64 = 10_000_000;

/// Largest image side in pixels.
pub const MAX_SIDE: usize = 65536;

/// Most pixels one image may have.
pub const MAX_PIXELS: u64 = 1 << 30;

/// Memory one pixel of one view costs while a frame is made (film, AOVs,
/// the per-pixel scratch and the EXR encoder's copy), used to refuse images
/// that cannot fit before any buffer is allocated.
pub const BYTES_PER_PIXEL: u64 = 64;

/// Checks a resolution against [`MAX_SIDE`], [`MAX_PIXELS`] and the memory
/// budget (two views for stereo).
fn check_resolution([w, h]: [usize; 2]) -> anyhow::Result<()> {
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE || (w as u64 * h as u64) > MAX_PIXELS {
        bail!("resolution = [{w}, {h}]; expected 1..={MAX_SIDE} pixels per side and at most 2^30 pixels");
    }
    crate::amr::limits::check_memory(
        w as u128 * h as u128 * BYTES_PER_PIXEL as u128 * 2,
        format_args!("resolution = [{w}, {h}] ({} pixels, two views at {BYTES_PER_PIXEL} bytes a pixel)", w * h),
    )
}

/// `"A-B"` or `"N"` → inclusive range.
pub fn parse_frames(s: &str) -> anyhow::Result<(i64, i64)> {
    let bad = || anyhow::anyhow!("\"{s}\" is not a frame range; expected \"A-B\" or \"N\" with A <= B");
    let (a, b) = match s.trim().split_once('-') {
        Some((a, b)) if !a.trim().is_empty() => {
            (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?)
        }
        _ => {
            let n: i64 = s.trim().parse().map_err(|_| bad())?;
            (n, n)
        }
    };
    if a > b || b.checked_sub(a).is_none_or(|n| n > MAX_FRAMES) {
        return Err(bad());
    }
    Ok((a, b))
}

/// Replaces the first run of `#` with the zero-padded frame number.
pub fn expand_frame(path: &str, frame: i64) -> String {
    let Some(start) = path.find('#') else { return path.to_string() };
    let len = path[start..].chars().take_while(|&c| c == '#').count();
    format!("{}{:0width$}{}", &path[..start], frame, &path[start + len..], width = len)
}

/// Overrides a camera's keyframeable values with a path's pose.
fn apply_pose(c: &mut CameraSpec, pose: &Pose) {
    if let Some(p) = pose.position {
        c.position = Some(p);
        c.normal = None;
    }
    if let Some(f) = pose.focus {
        c.focus = Some(f);
    }
    if let Some(u) = pose.up {
        c.up = Some(u);
    }
    if let Some(w) = pose.width {
        c.width = Some(w);
    }
    if let Some(f) = pose.fov {
        c.fov = Some(f);
        c.focal_length = None;
    }
}

fn finite3(v: [f64; 3], what: &str) -> anyhow::Result<[f64; 3]> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        bail!("{what} = {v:?}; expected finite numbers")
    }
}

fn build_camera(c: &CameraSpec, (lo, hi): Bounds) -> anyhow::Result<Camera> {
    let Some([w, h]) = c.resolution else { bail!("missing resolution = [width, height]") };
    check_resolution([w, h])?;
    let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let focus = finite3(c.focus.unwrap_or(centre), "focus")?;
    let up = finite3(c.up.unwrap_or([0.0, 1.0, 0.0]), "up")?;
    let forward = match (c.position, c.normal) {
        (Some(_), Some(_)) => bail!("give either position or normal, not both"),
        (Some(p), None) => {
            let p = finite3(p, "position")?;
            let d = camera::sub(focus, p);
            if camera::norm(d) == 0.0 {
                bail!("position and focus are the same point {p:?}; the view direction is undefined");
            }
            d
        }
        (None, Some(n)) => finite3(n, "normal")?,
        (None, None) => bail!("needs position (with focus) or normal to know where to look"),
    };
    let frame = Frame::new(forward, up)?;
    let extent = [0, 1, 2].map(|a| hi[a] - lo[a]);
    let diag = camera::norm(extent);
    // The perspective-only keys, in lens_keys' order.
    const PERSPECTIVE_ONLY: [&str; 7] = [
        "focal_length",
        "horizontal_aperture",
        "vertical_aperture",
        "horizontal_aperture_offset",
        "vertical_aperture_offset",
        "fov",
        "clipping_range",
    ];
    let perspective_only: Vec<(&str, bool)> =
        lens_keys(c).into_iter().filter(|(k, _)| PERSPECTIVE_ONLY.contains(k)).collect();
    let lens_kind = c.lens.unwrap_or_default();
    if c.tilt.is_some() && lens_kind != LensKind::Fisheye {
        bail!("tilt applies to lens = \"fisheye\"");
    }
    let lens = match lens_kind {
        LensKind::Planar => {
            if let Some((k, _)) = perspective_only.iter().find(|(_, set)| *set) {
                bail!("{k} applies to lens = \"perspective\", not \"planar\"");
            }
            let width = match c.width {
                Some(wd) => finite3(wd, "width")?,
                None => {
                    let side = extent.iter().cloned().fold(0.0, f64::max);
                    [side, side * h as f64 / w as f64, diag]
                }
            };
            if width.iter().any(|&x| x <= 0.0) {
                bail!("width = {width:?}; expected positive width, height and depth");
            }
            Lens::Planar(Planar { focus, frame, width })
        }
        LensKind::Fisheye | LensKind::Equirect => {
            let kind = if lens_kind == LensKind::Fisheye { "fisheye" } else { "equirect" };
            if let Some((k, _)) = perspective_only.iter().find(|(k, set)| *set && !(*k == "fov" && kind == "fisheye")) {
                bail!("{k} does not apply to lens = \"{kind}\"");
            }
            if c.width.is_some() {
                bail!("width applies to lens = \"planar\", not \"{kind}\"");
            }
            let Some(position) = c.position else { bail!("a {kind} camera needs a position") };
            if lens_kind == LensKind::Equirect {
                Lens::Equirect(Equirect { position, frame })
            } else {
                let fov = c.fov.unwrap_or(180.0);
                if !(fov > 0.0 && fov <= 360.0) {
                    bail!("fov = {fov}; expected degrees in (0, 360] for a fisheye lens");
                }
                let tilt = c.tilt.unwrap_or(0.0).to_radians();
                // Tilt the zenith towards the front of the dome (-up).
                let (st, ct) = tilt.sin_cos();
                let fwd = camera::add(camera::scale(frame.forward, ct), camera::scale(frame.up, -st));
                let up = camera::add(camera::scale(frame.up, ct), camera::scale(frame.forward, st));
                Lens::Fisheye(Fisheye { position, frame: Frame::new(fwd, up)?, fov: fov.to_radians() })
            }
        }
        LensKind::Perspective => {
            if c.width.is_some() {
                bail!(
                    "width applies to lens = \"planar\"; a perspective camera uses focal_length and apertures (or fov)"
                );
            }
            let position = match c.position {
                Some(p) => p,
                None => bail!("a perspective camera needs a position"),
            };
            let h_ap = c.horizontal_aperture.unwrap_or(20.955);
            let v_ap = c.vertical_aperture.unwrap_or(h_ap * h as f64 / w as f64);
            let fl = match (c.fov, c.focal_length) {
                (Some(_), Some(_)) => bail!("give either fov or focal_length, not both"),
                (Some(f), None) => {
                    if !(f > 0.0 && f < 180.0) {
                        bail!("fov = {f}; expected degrees in (0, 180) for a perspective lens");
                    }
                    h_ap / (2.0 * (0.5 * f.to_radians()).tan())
                }
                (None, Some(fl)) => fl,
                (None, None) => 50.0,
            };
            for (k, v) in [("focal_length", fl), ("horizontal_aperture", h_ap), ("vertical_aperture", v_ap)] {
                if !(v.is_finite() && v > 0.0) {
                    bail!("{k} = {v}; expected a positive number");
                }
            }
            let clip = c.clipping_range.unwrap_or([0.0, f64::INFINITY]);
            if !(clip[0] >= 0.0 && clip[1] > clip[0]) {
                bail!("clipping_range = {clip:?}; expected 0 <= near < far");
            }
            Lens::Perspective(Perspective {
                position,
                frame,
                focal_length: fl,
                aperture: [h_ap, v_ap],
                aperture_offset: [
                    c.horizontal_aperture_offset.unwrap_or(0.0),
                    c.vertical_aperture_offset.unwrap_or(0.0),
                ],
                clipping_range: clip,
            })
        }
    };
    Ok(Camera::new(lens, [w, h]))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[volume]
file = "synthetic:constant:4"
field = "density"
[transfer]
scale = "linear"
range = [0.0, 2.0]
points = [{ value = 0.0, emission = [1, 1, 1], absorption = 1.0 }, { value = 2.0, emission = [1, 1, 1], absorption = 1.0 }]
[camera.main]
type = "Camera"
position = [0.5, 0.5, 2.0]
focus = [0.5, 0.5, 0.5]
resolution = [4, 4]
[[output]]
camera = "main"
path = "x.exr"
"#;

    #[test]
    fn good_scene_parses_and_typos_are_located() {
        let s = Scene::parse(GOOD, Path::new("s.toml")).unwrap();
        let cam = s.camera("main", ([0.0; 3], [1.0; 3])).unwrap();
        assert_eq!(cam.resolution, [4, 4]);
        let bad = GOOD.replace("focus =", "focsu =");
        let e = Scene::parse(&bad, Path::new("s.toml")).unwrap_err().to_string();
        assert!(e.contains("s.toml: line 12, column 1") && e.contains("focsu"), "{e}");
        let bad = GOOD.replace("camera = \"main\"", "camera = \"eyes\"");
        let e = Scene::parse(&bad, Path::new("s.toml")).unwrap_err().to_string();
        assert!(e.contains("names camera \"eyes\"") && e.contains("only: main"), "{e}");
        let bad = GOOD.replace("resolution = [4, 4]", "resolution = [4, \"a\"]");
        let e = Scene::parse(&bad, Path::new("s.toml")).unwrap_err().to_string();
        assert!(e.contains("line 13, column 18") && e.contains("expected usize"), "{e}");
    }

    #[test]
    fn impossible_cameras_are_refused() {
        let s = Scene::parse(&GOOD.replace("focus = [0.5, 0.5, 0.5]", "focus = [0.5, 0.5, 2.0]"), Path::new("s.toml"))
            .unwrap();
        let e = format!("{:#}", s.camera("main", ([0.0; 3], [1.0; 3])).unwrap_err());
        assert!(e.contains("[camera.main]") && e.contains("same point"), "{e}");
        // A zero resolution is refused when the scene is read, at its line.
        let e = Scene::parse(&GOOD.replace("resolution = [4, 4]", "resolution = [0, 4]"), Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 13") && e.contains("resolution = [0, 4]"), "{e}");
        let s =
            Scene::parse(&GOOD.replace("[camera.main]", "[camera.main]\nup = [0.0, 0.0, 5.0]"), Path::new("s.toml"))
                .unwrap();
        assert!(format!("{:#}", s.camera("main", ([0.0; 3], [1.0; 3])).unwrap_err()).contains("parallel"));
    }
}
