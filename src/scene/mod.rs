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
//! lens = "planar"          # or "perspective", "fisheye", "equirect"
//! position = [0.5, 0.5, 2.0]
//! focus = [0.5, 0.5, 0.5]
//! up = [0.0, 1.0, 0.0]
//! width = [1.0, 1.0, 1.0]
//! resolution = [512, 512]
//! [render]
//! step_density = 1.0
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

use crate::camera::path::{CameraPath, Pose};
use crate::camera::stereo::{self, Interocular, Stereo, StereoMode};
use crate::camera::{Camera, Lens};
use crate::geom;
use crate::render::integrate::{Integrator, Kernel};

pub mod checks;
pub mod export_usd;
pub mod naming;
pub mod schema;
pub mod stage;
pub mod usd;

pub use crate::camera::spec::{Bounds, CameraKind, CameraSpec, LensKind, BYTES_PER_PIXEL, MAX_PIXELS, MAX_SIDE};
pub use naming::{expand_frame, parse_frames, MAX_FRAMES};
pub use schema::{AovKind, CompressionKind, OutputSpec, PixelKind, RenderSpec, SceneFile, VolumeSpec};

/// What an output renders at one frame.
#[derive(Debug, Clone)]
pub enum Shot {
    /// One view.
    Mono(Camera),
    /// Left and right eyes, with the interocular distance used and the
    /// estimated largest parallax (fraction of the image width) and budget.
    Stereo {
        /// `[left, right]`.
        eyes: Box<[Camera; 2]>,
        /// The eye separation used, dataset units.
        interocular: f64,
        /// Estimated largest on-screen parallax, a fraction of the image
        /// width ([`crate::camera::stereo::max_parallax`]).
        parallax: f64,
        /// The pair's `parallax_budget` (default 1/30): `render` warns when
        /// `parallax` exceeds it.
        budget: f64,
        /// What the warning advises: only keys that change the parallax of
        /// the pair's mode ([`StereoMode::parallax_remedy`]).
        remedy: &'static str,
    },
}

/// A parsed scene and where it came from.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The scene file (or USD stage) it was read from; relative paths in it
    /// resolve against its directory ([`Scene::resolve`]).
    pub path: PathBuf,
    /// The tables as written, checked.
    pub file: SceneFile,
    /// Compiled `[path.*]`, keyed by the camera they move.
    paths: BTreeMap<String, CameraPath>,
    /// The file's text, to point semantic errors at a line.
    text: String,
}

impl Scene {
    /// Reads a scene: TOML, JSON (`.json`) or a USD stage
    /// (`.usda`/`.usdc`/`.usd`, as [`Scene::from_usd_stage`] with the
    /// stage's default render settings).
    ///
    /// # Errors
    /// An unreadable file, and everything [`Scene::parse`] refuses.
    pub fn load(path: &Path) -> anyhow::Result<Scene> {
        if stage::is_stage(path) {
            return Scene::from_usd_stage(path, None);
        }
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read scene {}", path.display()))?;
        Scene::parse(&text, path)
    }

    /// The text the scene was read as (for a USD stage, the scene text its
    /// RenderSettings prim makes).
    pub(crate) fn text(&self) -> &str {
        &self.text
    }

    /// [`Scene::load`], or a USD stage with its RenderSettings prim
    /// `settings` when one is named (`amrcast render --render-settings`).
    pub fn load_with_settings(path: &Path, settings: Option<&str>) -> anyhow::Result<Scene> {
        match settings {
            Some(p) if !stage::is_stage(path) => anyhow::bail!(
                "--render-settings {p}: {} is not a USD stage (.usda, .usdc, .usd); RenderSettings prims \
                 belong to stages",
                path.display()
            ),
            Some(_) => Scene::from_usd_stage(path, settings),
            None => Scene::load(path),
        }
    }

    /// A USD stage as the scene (docs/usd.md): its RenderSettings `settings`
    /// (default: the stage's renderSettingsPrimPath).
    pub fn from_usd_stage(path: &Path, settings: Option<&str>) -> anyhow::Result<Scene> {
        stage::load_scene(path, settings)
    }

    /// Parses TOML (or JSON when the name ends in `.json`) and checks it.
    ///
    /// # Errors
    /// Syntax, unknown keys and wrong types (with the file, line and
    /// column), then the semantic checks of docs/scenes.md (a missing
    /// camera, keys of the wrong kind of camera, a bad frame range or path
    /// template), pointing at the offending key, and invalid `[path]`
    /// tables.
    ///
    /// Warns (through [`crate::monitor::warn`], located at the `[transfer]`
    /// table) about transfer-function parts outside its range.
    pub fn parse(text: &str, path: &Path) -> anyhow::Result<Scene> {
        let scene = Scene::parse_quiet(text, path)?;
        for w in scene.file.transfer.warnings() {
            crate::monitor::warn(&format!("{}: {w}", scene.at("[transfer]", 0, None)));
        }
        for (k, o) in scene.file.output.iter().enumerate() {
            let lossy: Vec<&str> = o
                .aovs
                .iter()
                .filter_map(|a| match a {
                    schema::AovKind::OpticalDepth => Some("optical_depth"),
                    schema::AovKind::Transmittance => Some("transmittance"),
                    _ => None,
                })
                .collect();
            if o.compression == schema::CompressionKind::Dwaa && !lossy.is_empty() {
                crate::monitor::warn(&format!(
                    "{}: output {}: compression = \"dwaa\" stores the {} AOV lossily (DWA compresses every channel named Y, \
                     float too: errors near 1e-2); use \"zip\" or \"piz\" where the AOVs are used as numbers \
                     (holdouts, merges)",
                    scene.at("[[output]]", k, Some("compression")),
                    k + 1,
                    lossy.join(" and ")
                ));
            }
        }
        Ok(scene)
    }

    /// [`Scene::parse`] without its warnings: for a scene written from a USD
    /// stage, whose warnings name the stage's prims, not this text's lines.
    pub(crate) fn parse_quiet(text: &str, path: &Path) -> anyhow::Result<Scene> {
        let file: SceneFile = if path.extension().is_some_and(|e| e == "json") {
            serde_json::from_str(text).map_err(|e| {
                // serde_json ends its message with the position; say it once, first.
                let msg = e.to_string();
                let msg = msg.strip_suffix(&format!(" at line {} column {}", e.line(), e.column())).unwrap_or(&msg);
                anyhow::anyhow!("{}: line {}, column {}: {msg}", path.display(), e.line(), e.column())
            })?
        } else {
            toml::from_str(text).map_err(|e| {
                let at = e
                    .span()
                    .map(|s| checks::line_col(text, s.start))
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
        // Frames from a camera path's keys or a USD layer's time codes (a
        // `frames` key is checked when the scene is read, at its line).
        if let Some(f) = [a, b].into_iter().find(|f| i32::try_from(*f).is_err()) {
            bail!("{}: output {}: frame {f} {}", self.path.display(), i + 1, checks::BEYOND_I32);
        }
        let frames: Vec<i64> = (a..=b).collect();
        if frames.len() > 1 && naming::frame_run(&o.path).is_none() {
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

    /// The path moving a camera (a StereoPair's: its camera's).
    fn path_for(&self, camera: &str) -> Option<&CameraPath> {
        let c = self.file.camera.get(camera)?;
        let base = if c.kind == CameraKind::StereoPair { c.camera.as_deref()? } else { camera };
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
        usd::frame_range(c, dir, self.file.render.fps)
            .with_context(|| format!("{}: [camera.{camera}]", self.path.display()))
    }

    /// What camera `name` sees at `frame`: one view, or two eyes.
    pub fn shot(&self, name: &str, frame: i64, domain: Bounds) -> anyhow::Result<Shot> {
        let p = self.path.display();
        let c = self.file.camera.get(name).with_context(|| format!("{p}: no camera \"{name}\""))?;
        let dir = self.path.parent().unwrap_or(Path::new(""));
        let fps = self.file.render.fps;
        if c.kind == CameraKind::StereoPair && c.usd.is_some() {
            let eyes =
                usd::pair(c, dir, fps, frame).with_context(|| format!("{p}: [camera.{name}] at frame {frame}"))?;
            let (parallax, interocular) = usd_parallax(&eyes, domain);
            return Ok(Shot::Stereo {
                eyes: Box::new(eyes),
                interocular,
                parallax,
                budget: c.parallax_budget.unwrap_or(1.0 / 30.0),
                remedy: "bring the layer's eyes closer together",
            });
        }
        let (base_name, pair) = if c.kind == CameraKind::StereoPair {
            (c.camera.clone().unwrap(), Some(c))
        } else {
            (name.to_string(), None)
        };
        let mut base = self.file.camera[&base_name].clone();
        if let Some(path) = self.paths.get(&base_name) {
            apply_pose(&mut base, &path.at(frame as f64));
        }
        let cam = if base.usd.is_some() { usd::mono(&base, dir, fps, frame) } else { Camera::from_spec(&base, domain) }
            .with_context(|| format!("{p}: [camera.{base_name}] at frame {frame}"))?;
        let Some(pair) = pair else { return Ok(Shot::Mono(cam)) };
        let centre = [0, 1, 2].map(|a| 0.5 * (domain.0[a] + domain.1[a]));
        let focus = base.focus.unwrap_or(centre);
        let lens = LensKind::of(&cam.lens);
        // Again here for a USD camera, whose lens the scene's checks do not know.
        if let Some((k, message)) = stereo::unused_stereo_key(pair, lens) {
            bail!("{}: [camera.{name}]: {message}", self.at(&format!("[camera.{name}]"), 0, Some(k)));
        }
        let mode = pair.mode.unwrap_or(StereoMode::default_for(lens));
        // A planar camera has no position of its own: its eyes stand where
        // the scene puts the camera (`position`), else at the near face of
        // its ray slab, as docs/scenes.md says.
        let zero_parallax = pair.zero_parallax.or(match (&cam.lens, base.position) {
            (Lens::Planar(_), Some(at)) => Some(geom::norm(geom::sub(focus, at))),
            (Lens::Planar(pl), None) => Some(0.5 * pl.width[2]),
            _ => None,
        });
        let s = Stereo {
            mode,
            interocular: pair.interocular.unwrap_or(Interocular::Relative(0.03)),
            zero_parallax,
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
            remedy: mode.parallax_remedy(lens),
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

    /// The `[volume]` table's `reconstruction` as the renderer's.
    pub fn reconstruction(&self) -> crate::render::reconstruct::Reconstruction {
        use crate::render::reconstruct::Reconstruction;
        match self.file.volume.reconstruction {
            schema::ReconstructionSpec::Trilinear => Reconstruction::Trilinear,
            schema::ReconstructionSpec::Cells => Reconstruction::Cells,
        }
    }

    /// The `[render]` table's step density, early termination, kernel and
    /// adaptive step as the renderer's settings.
    pub fn integrator(&self) -> Integrator {
        Integrator {
            step_density: self.file.render.step_density,
            min_transmittance: self.file.render.min_transmittance,
            kernel: match self.file.render.kernel {
                schema::KernelSpec::Packets => Kernel::Packets,
                schema::KernelSpec::Scalar => Kernel::Scalar,
            },
            adaptive_step: self.file.render.adaptive_step,
            pixel_tolerance: self.file.render.pixel_tolerance,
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
    if let (Some(l), Some(r)) = (eyes[0].ods, eyes[1].ods) {
        // ODS eyes share a position; their rays start apart. The estimate a
        // StereoPair in a scene file makes, with the domain's centre as the
        // focus.
        let iod = (r.eye_offset - l.eye_offset).abs();
        let s = Stereo {
            mode: StereoMode::Ods,
            interocular: Interocular::Absolute { absolute: iod },
            zero_parallax: None,
            pole_attenuation: l.pole_power,
        };
        let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
        return (stereo::max_parallax(&eyes[0], centre, &s, iod, (lo, hi)), iod);
    }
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
    let iod = geom::norm(geom::sub(eyes[0].pose().0, eyes[1].pose().0));
    (worst, iod)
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small valid scene for unit tests (also used by app::sequence).
    pub(crate) const GOOD: &str = r#"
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
    fn json_errors_say_the_position_once() {
        let e = Scene::parse("{\"volume\": 3}", Path::new("s.json")).unwrap_err().to_string();
        assert!(e.starts_with("s.json: line 1, column"), "{e}");
        assert_eq!(e.matches("line 1").count(), 1, "{e}");
    }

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
