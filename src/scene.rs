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

use crate::camera::{self, Camera, Frame, Lens, Perspective, Planar};
use crate::integrate::{Integrator, DEFAULT_MIN_TRANSMITTANCE, DEFAULT_STEP_DENSITY};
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LensKind {
    #[default]
    Planar,
    Perspective,
}

/// One `[camera.NAME]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default)]
    pub lens: LensKind,
    pub position: Option<[f64; 3]>,
    pub focus: Option<[f64; 3]>,
    /// View direction (from the camera into the scene), instead of `position`.
    pub normal: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
    /// Planar: image-plane width, height and depth.
    pub width: Option<[f64; 3]>,
    pub resolution: [usize; 2],
    /// Perspective (UsdGeomCamera; focal length and apertures in one unit).
    pub focal_length: Option<f64>,
    pub horizontal_aperture: Option<f64>,
    pub vertical_aperture: Option<f64>,
    pub horizontal_aperture_offset: Option<f64>,
    pub vertical_aperture_offset: Option<f64>,
    /// Horizontal field of view in degrees (sets the focal length).
    pub fov: Option<f64>,
    pub clipping_range: Option<[f64; 2]>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    #[serde(default = "default_density")]
    pub step_density: f64,
    #[serde(default = "default_min_t")]
    pub min_transmittance: f64,
}

fn default_density() -> f64 {
    DEFAULT_STEP_DENSITY
}
fn default_min_t() -> f64 {
    DEFAULT_MIN_TRANSMITTANCE
}

impl Default for RenderSpec {
    fn default() -> Self {
        RenderSpec { step_density: DEFAULT_STEP_DENSITY, min_transmittance: DEFAULT_MIN_TRANSMITTANCE }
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
    pub path: String,
    #[serde(default)]
    pub pixel: PixelKind,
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
    pub output: Vec<OutputSpec>,
}

/// A parsed scene and where it came from.
#[derive(Debug, Clone)]
pub struct Scene {
    pub path: PathBuf,
    pub file: SceneFile,
}

impl Scene {
    pub fn load(path: &Path) -> anyhow::Result<Scene> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read scene {}", path.display()))?;
        Scene::parse(&text, path)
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
        let scene = Scene { path: path.to_path_buf(), file };
        scene.check()?;
        Ok(scene)
    }

    fn check(&self) -> anyhow::Result<()> {
        let p = self.path.display();
        let f = &self.file;
        for (name, c) in &f.camera {
            if c.kind != "Camera" {
                bail!("{p}: [camera.{name}]: type = \"{}\"; expected \"Camera\"", c.kind);
            }
        }
        let r = &f.render;
        if !(r.step_density.is_finite() && r.step_density > 0.0 && r.step_density <= 1e4) {
            bail!("{p}: [render] step_density = {}; expected a number in (0, 1e4]", r.step_density);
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
                    "{p}: output {} names camera \"{}\", but the scene defines {}",
                    i + 1,
                    o.camera,
                    if have.is_empty() { "no cameras".to_string() } else { format!("only: {}", have.join(", ")) }
                );
            }
        }
        Ok(())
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

    /// Builds the named camera; `domain` (left, right) supplies defaults.
    pub fn camera(&self, name: &str, domain: ([f64; 3], [f64; 3])) -> anyhow::Result<Camera> {
        let c = self.file.camera.get(name).with_context(|| format!("{}: no camera \"{name}\"", self.path.display()))?;
        build_camera(c, domain).with_context(|| format!("{}: [camera.{name}]", self.path.display()))
    }
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn finite3(v: [f64; 3], what: &str) -> anyhow::Result<[f64; 3]> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        bail!("{what} = {v:?}; expected finite numbers")
    }
}

fn build_camera(c: &CameraSpec, (lo, hi): ([f64; 3], [f64; 3])) -> anyhow::Result<Camera> {
    let [w, h] = c.resolution;
    if w == 0 || h == 0 || w > 65536 || h > 65536 || (w as u64 * h as u64) > 1 << 30 {
        bail!("resolution = [{w}, {h}]; expected 1..=65536 pixels per side and at most 2^30 pixels");
    }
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
    let perspective_only = [
        ("focal_length", c.focal_length.is_some()),
        ("horizontal_aperture", c.horizontal_aperture.is_some()),
        ("vertical_aperture", c.vertical_aperture.is_some()),
        ("horizontal_aperture_offset", c.horizontal_aperture_offset.is_some()),
        ("vertical_aperture_offset", c.vertical_aperture_offset.is_some()),
        ("fov", c.fov.is_some()),
        ("clipping_range", c.clipping_range.is_some()),
    ];
    let lens = match c.lens {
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
    Ok(Camera::new(lens, c.resolution))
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
        let s = Scene::parse(&GOOD.replace("resolution = [4, 4]", "resolution = [0, 4]"), Path::new("s.toml")).unwrap();
        assert!(format!("{:#}", s.camera("main", ([0.0; 3], [1.0; 3])).unwrap_err()).contains("resolution"));
        let s =
            Scene::parse(&GOOD.replace("[camera.main]", "[camera.main]\nup = [0.0, 0.0, 5.0]"), Path::new("s.toml"))
                .unwrap();
        assert!(format!("{:#}", s.camera("main", ([0.0; 3], [1.0; 3])).unwrap_err()).contains("parallel"));
    }
}
