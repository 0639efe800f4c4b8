//! `[camera.NAME]` tables that take their cameras from a USD layer:
//!
//! ```toml
//! [camera.shot]
//! type = "Camera"
//! usd = "layout.usda"          # relative to the scene file; usda or usdc
//! prim = "/World/Cam"
//! resolution = [1920, 1080]
//! # aspect_ratio_conform_policy = "expandAperture"   # UsdRender's; default "adjustPixelAspectRatio"
//! # meters_per_unit = 0.01     # one dataset unit in metres (default: stage unit = dataset unit)
//! # usd_start_frame = 1        # the frame at which startTimeCode plays (default: t = frame·tcps/fps)
//!
//! [camera.eyes]
//! type = "StereoPair"
//! usd = "layout.usda"
//! left = "/World/CamL"         # default: the Camera prims whose stereoRole is "left" / "right"
//! right = "/World/CamR"
//! resolution = [1920, 1080]
//! ```
//!
//! A USD table gets everything but the resolution from the layer, so the
//! lens keys (position, fov, …) and the stereo keys (mode, interocular, …)
//! are refused, as is a `[path]` (the animation is the layer's time samples).

use std::path::Path;

use anyhow::{anyhow, bail};

use crate::camera::Camera;
use crate::camera::{CameraKind, CameraSpec};
use crate::usd::import::UsdFile;
use crate::usd::timing::{units_per_stage_unit, Timing};

/// A USD problem and the key of the camera table it is about.
#[derive(Debug)]
pub(crate) struct KeyError {
    /// The camera-table key the error points at (its line and column).
    pub(crate) key: &'static str,
    /// What is wrong.
    pub(crate) error: anyhow::Error,
}

fn at(key: &'static str) -> impl FnOnce(anyhow::Error) -> KeyError {
    move |error| KeyError { key, error }
}

/// Keys of a camera table only USD tables may set.
pub fn usd_only_keys(c: &CameraSpec) -> [(&'static str, bool); 6] {
    [
        ("prim", c.prim.is_some()),
        ("aspect_ratio_conform_policy", c.aspect_ratio_conform_policy.is_some()),
        ("left", c.left.is_some()),
        ("right", c.right.is_some()),
        ("meters_per_unit", c.meters_per_unit.is_some()),
        ("usd_start_frame", c.usd_start_frame.is_some()),
    ]
}

fn set_keys(c: &CameraSpec) -> Vec<&'static str> {
    let mut v = Vec::new();
    let mut push = |k, set: bool| {
        if set {
            v.push(k)
        }
    };
    push("lens", c.lens.is_some());
    push("position", c.position.is_some());
    push("focus", c.focus.is_some());
    push("normal", c.normal.is_some());
    push("up", c.up.is_some());
    push("width", c.width.is_some());
    push("focal_length", c.focal_length.is_some());
    push("horizontal_aperture", c.horizontal_aperture.is_some());
    push("vertical_aperture", c.vertical_aperture.is_some());
    push("horizontal_aperture_offset", c.horizontal_aperture_offset.is_some());
    push("vertical_aperture_offset", c.vertical_aperture_offset.is_some());
    push("fov", c.fov.is_some());
    push("clipping_range", c.clipping_range.is_some());
    push("tilt", c.tilt.is_some());
    push("camera", c.camera.is_some());
    push("mode", c.mode.is_some());
    push("interocular", c.interocular.is_some());
    push("zero_parallax", c.zero_parallax.is_some());
    push("pole_attenuation", c.pole_attenuation.is_some());
    v
}

fn open(c: &CameraSpec, dir: &Path) -> Result<UsdFile, KeyError> {
    let rel = c.usd.as_deref().unwrap_or_default();
    UsdFile::open(&dir.join(rel)).map_err(at("usd"))
}

fn timing(c: &CameraSpec, fps: f64) -> Timing {
    Timing { fps, start_frame: c.usd_start_frame }
}

/// The eye prims of a USD StereoPair: `left`/`right`, or the one Camera
/// whose stereoRole is "left" (and "right").
fn eye_prims(c: &CameraSpec, file: &UsdFile) -> Result<[String; 2], KeyError> {
    let mut out = [c.left.clone(), c.right.clone()];
    if out.iter().any(Option::is_none) {
        let mut by_role: [Vec<String>; 2] = [Vec::new(), Vec::new()];
        for p in file.cameras().map_err(at("usd"))? {
            let role = file.camera(&p).and_then(|cam| cam.stereo_role()).map_err(at("usd"))?;
            match role.as_str() {
                "left" => by_role[0].push(p),
                "right" => by_role[1].push(p),
                _ => {}
            }
        }
        for (i, (eye, key)) in [("left", "left"), ("right", "right")].into_iter().enumerate() {
            if out[i].is_none() {
                out[i] = Some(match by_role[i].as_slice() {
                    [one] => one.clone(),
                    [] => {
                        return Err(KeyError {
                            key: "usd",
                            error: anyhow!(
                                "{}: no Camera has stereoRole = \"{eye}\"; name the eye with {key} = \"/PRIM\"",
                                file.file.display()
                            ),
                        })
                    }
                    many => {
                        return Err(KeyError {
                            key: "usd",
                            error: anyhow!(
                            "{}: several Cameras have stereoRole = \"{eye}\" ({}); choose one with {key} = \"/PRIM\"",
                            file.file.display(),
                            many.join(", ")
                        ),
                        })
                    }
                });
            }
        }
    }
    Ok(out.map(Option::unwrap))
}

/// Checks a USD camera table (a Camera or a StereoPair) and that
/// its layer, prims and transforms can be read.
pub(crate) fn validate(c: &CameraSpec, dir: &Path, fps: f64) -> Result<(), KeyError> {
    if let Some(k) = set_keys(c).first() {
        return Err(KeyError {
            key: k,
            error: anyhow!("{k} does not apply to a camera from USD (usd = ...): the layer defines the camera"),
        });
    }
    if c.resolution.is_none() {
        return Err(KeyError { key: "usd", error: anyhow!("missing resolution = [width, height]") });
    }
    if let Some(m) = c.meters_per_unit {
        if !(m.is_finite() && m > 0.0) {
            return Err(KeyError {
                key: "meters_per_unit",
                error: anyhow!("meters_per_unit = {m}; expected the positive length of a dataset unit in metres"),
            });
        }
    }
    if c.usd_start_frame.is_some_and(|f| !f.is_finite()) {
        return Err(KeyError {
            key: "usd_start_frame",
            error: anyhow!("usd_start_frame must be a finite frame number"),
        });
    }
    let file = open(c, dir)?;
    let info = file.info().map_err(at("usd"))?;
    let t = timing(c, fps).time_code(&info, 1.0);
    let k = units_per_stage_unit(&info, c.meters_per_unit);
    let res = c.resolution.unwrap_or([1, 1]);
    let policy = c.aspect_ratio_conform_policy.unwrap_or_default();
    let check = |prim: &str, key: &'static str| -> Result<(), KeyError> {
        let cam = file.camera(prim).map_err(at(key))?;
        let s = cam.sample(t).map_err(at(key))?;
        s.camera(k, res, policy)
            .map_err(|e| KeyError { key, error: e.context(format!("{}: {prim}", file.file.display())) })?;
        Ok(())
    };
    match c.kind {
        CameraKind::Camera => {
            for k in ["left", "right"] {
                if usd_only_keys(c).iter().any(|(n, set)| *n == k && *set) {
                    return Err(KeyError { key: k, error: anyhow!("{k} belongs to a StereoPair, not a Camera") });
                }
            }
            // The pair's keys other than those `set_keys` refuses already
            // (a mono camera from USD would silently ignore them).
            if c.parallax_budget.is_some() {
                let k = "parallax_budget";
                return Err(KeyError { key: k, error: anyhow!("{k} belongs to a StereoPair, not a Camera") });
            }
            let Some(prim) = &c.prim else {
                return Err(KeyError {
                    key: "usd",
                    error: anyhow!("a Camera from USD needs prim = \"/PATH/TO/CAMERA\""),
                });
            };
            check(prim, "prim")
        }
        CameraKind::StereoPair => {
            if c.prim.is_some() {
                return Err(KeyError {
                    key: "prim",
                    error: anyhow!("a StereoPair from USD names its eyes with left = ... and right = ..., not prim"),
                });
            }
            let [l, r] = eye_prims(c, &file)?;
            check(&l, "left")?;
            check(&r, "right")
        }
    }
}

fn eval(c: &CameraSpec, file: &UsdFile, prim: &str, fps: f64, frame: i64) -> anyhow::Result<Camera> {
    let info = file.info()?;
    let t = timing(c, fps).time_code(&info, frame as f64);
    let k = units_per_stage_unit(&info, c.meters_per_unit);
    let Some(res) = c.resolution else { bail!("missing resolution") };
    file.camera(prim)?.sample(t)?.camera(k, res, c.aspect_ratio_conform_policy.unwrap_or_default())
}

/// A USD Camera table's camera at `frame`.
pub fn mono(c: &CameraSpec, dir: &Path, fps: f64, frame: i64) -> anyhow::Result<Camera> {
    let file = open(c, dir).map_err(|e| e.error)?;
    let prim = c.prim.as_deref().ok_or_else(|| anyhow!("missing prim"))?;
    eval(c, &file, prim, fps, frame)
}

/// A USD StereoPair's `[left, right]` cameras at `frame`.
pub fn pair(c: &CameraSpec, dir: &Path, fps: f64, frame: i64) -> anyhow::Result<[Camera; 2]> {
    let file = open(c, dir).map_err(|e| e.error)?;
    let [l, r] = eye_prims(c, &file).map_err(|e| e.error)?;
    Ok([eval(c, &file, &l, fps, frame)?, eval(c, &file, &r, fps, frame)?])
}

/// The frames the layer's authored time-code range covers, if it authors one.
pub fn frame_range(c: &CameraSpec, dir: &Path, fps: f64) -> anyhow::Result<Option<(i64, i64)>> {
    let file = open(c, dir).map_err(|e| e.error)?;
    let info = file.info()?;
    if !info.has_time_range {
        return Ok(None);
    }
    let tm = timing(c, fps);
    let (a, b) = (tm.frame(&info, info.start_time_code).round(), tm.frame(&info, info.end_time_code).round());
    Ok((a <= b && a.abs() < 1e9 && b.abs() < 1e9).then_some((a as i64, b as i64)))
}
