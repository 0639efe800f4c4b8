//! What a scene must satisfy beyond its types, with errors located at the
//! file's line and column.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context};

use super::naming::parse_frames;
use super::{usd, Scene};
use crate::camera::spec::{check_resolution, lens_keys, misplaced_lens_key, stereo_keys, CameraKind};
use crate::camera::stereo::unused_stereo_key;
use crate::output::normalize::NormMode;

impl Scene {
    pub(super) fn at(&self, header: &str, nth: usize, key: Option<&str>) -> String {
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

    pub(super) fn check(&self) -> anyhow::Result<()> {
        let p = self.path.display();
        let f = &self.file;
        for (name, c) in &f.camera {
            if c.usd.is_some() {
                let dir = self.path.parent().unwrap_or(Path::new(""));
                if let Err(e) = usd::validate(c, dir, f.render.fps) {
                    bail!("{}: [camera.{name}]: {:#}", self.at(&cam_hdr(name), 0, Some(e.key)), e.error);
                }
                continue;
            }
            if let Some((k, _)) = usd::usd_only_keys(c).iter().find(|(_, set)| *set) {
                bail!(
                    "{}: [camera.{name}]: {k} applies to cameras from USD (usd = \"LAYER\")",
                    self.at(&cam_hdr(name), 0, Some(k))
                );
            }
            match c.kind {
                CameraKind::Camera => {
                    if let Some((k, _)) = stereo_keys(c).iter().find(|(_, set)| *set) {
                        bail!(
                            "{}: [camera.{name}]: {k} belongs to a StereoPair, not a Camera",
                            self.at(&cam_hdr(name), 0, Some(k))
                        );
                    }
                    if let Some((k, message)) = misplaced_lens_key(c) {
                        bail!("{}: [camera.{name}]: {message}", self.at(&cam_hdr(name), 0, Some(k)));
                    }
                    let Some(res) = c.resolution else {
                        bail!(
                            "{}: [camera.{name}]: missing resolution = [width, height]",
                            self.at(&cam_hdr(name), 0, None)
                        );
                    };
                    // Two views when a StereoPair makes eyes of it.
                    let paired = f
                        .camera
                        .values()
                        .any(|s| s.kind == CameraKind::StereoPair && s.camera.as_deref() == Some(name.as_str()));
                    check_resolution(res, if paired { 2 } else { 1 }).map_err(|e| {
                        anyhow::anyhow!("{}: [camera.{name}]: {e}", self.at(&cam_hdr(name), 0, Some("resolution")))
                    })?;
                }
                CameraKind::StereoPair => {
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
                        // A USD camera's lens is known when its eyes are made
                        // (Scene::shot checks there).
                        Some(b) if b.kind == CameraKind::Camera && b.usd.is_none() => {
                            if let Some((k, message)) = unused_stereo_key(c, b.lens.unwrap_or_default()) {
                                bail!("{}: [camera.{name}]: {message}", self.at(&cam_hdr(name), 0, Some(k)));
                            }
                        }
                        None => bail!(
                            "{}: [camera.{name}]: camera = \"{base}\" names no camera (defined: {})",
                            self.at(&cam_hdr(name), 0, Some("camera")),
                            names(&f.camera)
                        ),
                        Some(b) if b.kind != CameraKind::Camera => {
                            bail!(
                                "{}: [camera.{name}]: camera = \"{base}\" is a {}; a StereoPair needs a Camera",
                                self.at(&cam_hdr(name), 0, Some("camera")),
                                b.kind
                            )
                        }
                        _ => {}
                    }
                }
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
                Some(c) if c.kind != CameraKind::Camera => bail!(
                    "{}: [path.{name}]: camera = \"{}\" is a {}; paths move Cameras (a StereoPair follows its camera's path)",
                    self.at(&format!("[path.{name}]"), 0, Some("camera")),
                    ps.camera,
                    c.kind
                ),
                _ => {}
            }
            if let Some((k, key)) =
                ps.keys.iter().enumerate().find(|(_, k)| k.frame.abs() > i32::MAX as f64 && k.frame.is_finite())
            {
                bail!(
                    "{}: [path.{name}]: keys[{k}].frame = {} {BEYOND_I32}",
                    self.at(&format!("[path.{name}]"), 0, Some("keys")),
                    key.frame
                );
            }
            if let Some((other, _)) = f.path.iter().find(|(n, o)| *n != name && o.camera == ps.camera) {
                bail!("{p}: [path.{name}] and [path.{other}] both move camera \"{}\"", ps.camera);
            }
        }
        let r = &f.render;
        if !(r.step_density.is_finite() && r.step_density > 0.0 && r.step_density <= 1e4) {
            bail!("{p}: [render] step_density = {}; expected a number in (0, 1e4]", r.step_density);
        }
        if !(r.pixel_tolerance >= 0.0 && r.pixel_tolerance <= 1.0) {
            bail!(
                "{p}: [render] pixel_tolerance = {}; expected a number in [0, 1] (0 traces every pixel)",
                r.pixel_tolerance
            );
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
                let (a, b) = parse_frames(fr).with_context(|| format!("{p}: output {}: frames", i + 1))?;
                if let Some(f) = [a, b].into_iter().find(|f| i32::try_from(*f).is_err()) {
                    bail!(
                        "{}: output {}: frames = \"{fr}\": frame {f} {BEYOND_I32}",
                        self.at("[[output]]", i, Some("frames")),
                        i + 1
                    );
                }
            }
            if let Some(why) = super::naming::frame_run_problem(&o.path) {
                bail!("{}: output {}: path = \"{}\": {why}", self.at("[[output]]", i, Some("path")), i + 1, o.path);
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
            if o.normalization_loop && o.normalization != NormMode::Sequence {
                bail!(
                    "{p}: output {}: normalization_loop smooths a sequence's scales around a loop; it needs \
                     normalization = \"sequence\"",
                    i + 1
                );
            }
            let stereo = f.camera.get(&o.camera).is_some_and(|c| c.kind == CameraKind::StereoPair);
            if o.per_eye && !stereo {
                bail!("{p}: output {}: per_eye needs a StereoPair camera, and \"{}\" is a Camera", i + 1, o.camera);
            }
        }
        Ok(())
    }
}

/// Why a frame number outside the 32-bit range is refused.
pub(crate) const BEYOND_I32: &str = "is beyond the frame numbers an EXR header records (amrcast.frame is a 32-bit \
     integer: -2147483648 to 2147483647)";

/// 1-based line and column of a byte offset.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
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
