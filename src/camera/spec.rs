//! A `[camera.NAME]` table ([`CameraSpec`]) and the lens rules that turn
//! one into a [`Camera`] ([`Camera::from_spec`]).

use anyhow::bail;
use serde::Deserialize;

use super::stereo::{Interocular, StereoMode};
use super::{Camera, Equirect, Fisheye, Frame, Lens, Perspective, Planar};
use crate::geom;

/// A domain box: (left, right) corners.
pub type Bounds = ([f64; 3], [f64; 3]);

/// A camera table's `lens` key: which [`Lens`] [`Camera::from_spec`]
/// builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LensKind {
    /// `"planar"` (the default): [`Planar`].
    #[default]
    Planar,
    /// `"perspective"`: [`Perspective`].
    Perspective,
    /// `"fisheye"`: [`Fisheye`], a dome master.
    Fisheye,
    /// `"equirect"`: [`Equirect`].
    Equirect,
}

impl LensKind {
    /// The `lens` key's value.
    pub fn name(self) -> &'static str {
        match self {
            LensKind::Planar => "planar",
            LensKind::Perspective => "perspective",
            LensKind::Fisheye => "fisheye",
            LensKind::Equirect => "equirect",
        }
    }

    /// The kind of a lens.
    pub fn of(lens: &Lens) -> LensKind {
        match lens {
            Lens::Planar(_) => LensKind::Planar,
            Lens::Perspective(_) => LensKind::Perspective,
            Lens::Fisheye(_) => LensKind::Fisheye,
            Lens::Equirect(_) => LensKind::Equirect,
        }
    }
}

/// What a `[camera.NAME]` table describes (its `type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum CameraKind {
    /// One view through a lens.
    Camera,
    /// Two eyes made from the `Camera` the table names.
    StereoPair,
}

impl std::fmt::Display for CameraKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CameraKind::Camera => "Camera",
            CameraKind::StereoPair => "StereoPair",
        })
    }
}

/// One `[camera.NAME]` table, as written (keys and defaults:
/// docs/scenes.md, "Cameras"). Positions and lengths are in dataset units.
/// Which keys apply to which `type` and `lens` is checked by the scene
/// ([`crate::scene::Scene::load`]) and by [`Camera::from_spec`].
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// `type = "Camera"` or `"StereoPair"`.
    #[serde(rename = "type")]
    pub kind: CameraKind,
    /// Camera: the projection (default planar).
    pub lens: Option<LensKind>,
    /// Camera: where the camera is; it looks at `focus`. Required by every
    /// lens but planar, which may give `normal` instead.
    pub position: Option<[f64; 3]>,
    /// Camera: the point looked at (planar: the image plane's centre);
    /// default the domain's centre.
    pub focus: Option<[f64; 3]>,
    /// View direction (from the camera into the scene), instead of `position`.
    pub normal: Option<[f64; 3]>,
    /// Camera: the image's up direction (default +Y), made orthogonal to
    /// the view; must not be parallel to it.
    pub up: Option<[f64; 3]>,
    /// Planar: image-plane width, height and depth.
    pub width: Option<[f64; 3]>,
    /// `[width, height]` in pixels (1..=[`MAX_SIDE`] each, at most
    /// [`MAX_PIXELS`]); required for a Camera; a fisheye's is square.
    pub resolution: Option<[usize; 2]>,
    /// Perspective (UsdGeomCamera; focal length and apertures in one unit):
    /// focal length, default 50.
    pub focal_length: Option<f64>,
    /// Perspective: film width, default 20.955 (USD's default).
    pub horizontal_aperture: Option<f64>,
    /// Perspective: film height, default `horizontal_aperture · height /
    /// width` (square pixels).
    pub vertical_aperture: Option<f64>,
    /// Perspective: horizontal film shift, default 0.
    pub horizontal_aperture_offset: Option<f64>,
    /// Perspective: vertical film shift, default 0.
    pub vertical_aperture_offset: Option<f64>,
    /// Perspective: horizontal field of view in degrees (sets the focal
    /// length). Fisheye: the field of view across the circle (default 180).
    pub fov: Option<f64>,
    /// Perspective: `[near, far]` along the view axis (default `[0, ∞)`).
    pub clipping_range: Option<[f64; 2]>,
    /// Fisheye: degrees the dome's zenith is tilted towards its front, in
    /// (−180, 180] (default 0; negative: towards its back).
    pub tilt: Option<f64>,
    /// StereoPair: the camera whose eyes these are.
    pub camera: Option<String>,
    /// StereoPair: toe-in | off-axis | ods (default: off-axis for
    /// perspective, toe-in for planar, ods for fisheye and equirect).
    pub mode: Option<StereoMode>,
    /// StereoPair: relative to the image-plane width, or `{ absolute = d }`.
    pub interocular: Option<Interocular>,
    /// StereoPair (off-axis, and toe-in on a planar lens): distance of the
    /// zero-parallax plane (default: the focus).
    pub zero_parallax: Option<f64>,
    /// StereoPair (ods only): offset ∝ cos(latitude)^pole_attenuation
    /// (default 1).
    pub pole_attenuation: Option<f64>,
    /// StereoPair: warn when on-screen parallax exceeds this fraction of
    /// the image width (default 1/30).
    pub parallax_budget: Option<f64>,
    /// USD (docs/usd.md): a layer, relative to the scene file, that defines
    /// this camera (Camera: `prim`; StereoPair: `left`/`right` or by
    /// stereoRole).
    pub usd: Option<String>,
    /// USD Camera: the camera prim's path in `usd`, e.g. `"/World/Cam"`.
    pub prim: Option<String>,
    /// USD StereoPair: the left eye's prim (default: the Camera whose
    /// stereoRole is "left").
    pub left: Option<String>,
    /// USD StereoPair: the right eye's prim (default: stereoRole "right").
    pub right: Option<String>,
    /// USD: the length of one dataset unit in metres; converts the stage's
    /// metersPerUnit (default: a stage unit is a dataset unit).
    pub meters_per_unit: Option<f64>,
    /// USD: the frame at which the stage's startTimeCode plays (default:
    /// time code = frame · timeCodesPerSecond / fps).
    pub usd_start_frame: Option<f64>,
    /// USD: how the layer's apertures are fitted to the resolution
    /// (UsdRender's aspectRatioConformPolicy tokens; default
    /// "adjustPixelAspectRatio": as authored, the pixels take their shape).
    pub aspect_ratio_conform_policy: Option<super::ConformPolicy>,
}

/// Names of the keys only a StereoPair may set, and whether `c` sets them.
pub(crate) fn stereo_keys(c: &CameraSpec) -> [(&'static str, bool); 6] {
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
pub(crate) fn lens_keys(c: &CameraSpec) -> [(&'static str, bool); 15] {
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

/// The first key of `c` its lens does not take, with the message saying
/// which lens it belongs to (checked when the scene is read, at the key's
/// line, and again when the camera is made).
pub(crate) fn misplaced_lens_key(c: &CameraSpec) -> Option<(&'static str, String)> {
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
    let set = |k: &str| lens_keys(c).iter().any(|(key, on)| *key == k && *on);
    let lens_kind = c.lens.unwrap_or_default();
    if c.tilt.is_some() && lens_kind != LensKind::Fisheye {
        return Some(("tilt", "tilt applies to lens = \"fisheye\"".into()));
    }
    let kind = match lens_kind {
        LensKind::Planar => {
            let k = PERSPECTIVE_ONLY.into_iter().find(|k| set(k))?;
            return Some((k, format!("{k} applies to lens = \"perspective\", not \"planar\"")));
        }
        LensKind::Perspective => {
            return c.width.is_some().then(|| {
                (
                    "width",
                    "width applies to lens = \"planar\"; a perspective camera uses focal_length and apertures (or fov)"
                        .into(),
                )
            });
        }
        LensKind::Fisheye => "fisheye",
        LensKind::Equirect => "equirect",
    };
    if let Some(k) = PERSPECTIVE_ONLY.into_iter().find(|k| set(k) && !(*k == "fov" && kind == "fisheye")) {
        return Some((k, format!("{k} does not apply to lens = \"{kind}\"")));
    }
    c.width.is_some().then(|| ("width", format!("width applies to lens = \"planar\", not \"{kind}\"")))
}

/// Largest image side in pixels.
pub const MAX_SIDE: usize = 65536;

/// Most pixels one image may have.
pub const MAX_PIXELS: u64 = 1 << 30;

/// Memory one pixel of one view costs while a frame is made (film, AOVs,
/// the per-pixel scratch and the EXR encoder's copy), used to refuse images
/// that cannot fit before any buffer is allocated.
pub const BYTES_PER_PIXEL: u64 = 64;

/// Checks a resolution against [`MAX_SIDE`], [`MAX_PIXELS`] and the memory
/// budget of `views` views (2 for a camera a StereoPair makes eyes of).
pub(crate) fn check_resolution([w, h]: [usize; 2], views: u8) -> anyhow::Result<()> {
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE || (w as u64 * h as u64) > MAX_PIXELS {
        bail!("resolution = [{w}, {h}]; expected 1..={MAX_SIDE} pixels per side and at most 2^30 pixels");
    }
    let what = if views == 1 { "one view".to_string() } else { format!("{views} views") };
    crate::amr::limits::check_memory(
        w as u128 * h as u128 * BYTES_PER_PIXEL as u128 * views as u128,
        format_args!("resolution = [{w}, {h}] ({} pixels, {what} at {BYTES_PER_PIXEL} bytes a pixel)", w * h),
    )
}

fn finite3(v: [f64; 3], what: &str) -> anyhow::Result<[f64; 3]> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        bail!("{what} = {v:?}; expected finite numbers")
    }
}

impl Camera {
    /// The camera a `[camera.NAME]` table of `type = "Camera"` describes
    /// (not one from USD); the domain bounds supply the defaults (focus at
    /// its centre, a planar width that spans it).
    ///
    /// # Errors
    /// A missing or out-of-range `resolution`, a missing `position` (or
    /// `normal` for planar), non-finite vectors, `up` parallel to the view,
    /// keys of another lens, a non-square fisheye, `fov`, `tilt`, apertures
    /// or clipping range out of range. Messages name the key, not the table:
    /// callers add the table name.
    pub fn from_spec(c: &CameraSpec, (lo, hi): Bounds) -> anyhow::Result<Camera> {
        let Some([w, h]) = c.resolution else { bail!("missing resolution = [width, height]") };
        // (The scene's checks budget the views a StereoPair adds.)
        check_resolution([w, h], 1)?;
        let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
        let focus = finite3(c.focus.unwrap_or(centre), "focus")?;
        let up = finite3(c.up.unwrap_or([0.0, 1.0, 0.0]), "up")?;
        let forward = match (c.position, c.normal) {
            (Some(_), Some(_)) => bail!("give either position or normal, not both"),
            (Some(p), None) => {
                let p = finite3(p, "position")?;
                let d = geom::sub(focus, p);
                if geom::norm(d) == 0.0 {
                    bail!("position and focus are the same point {p:?}; the view direction is undefined");
                }
                d
            }
            (None, Some(n)) => finite3(n, "normal")?,
            (None, None) => bail!("needs position (with focus) or normal to know where to look"),
        };
        let frame = Frame::new(forward, up)?;
        let extent = [0, 1, 2].map(|a| hi[a] - lo[a]);
        let diag = geom::norm(extent);
        if let Some((_, message)) = misplaced_lens_key(c) {
            bail!("{message}");
        }
        let lens_kind = c.lens.unwrap_or_default();
        let lens = match lens_kind {
            LensKind::Planar => {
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
                let Some(position) = c.position else { bail!("a {kind} camera needs a position") };
                if lens_kind == LensKind::Equirect {
                    Lens::Equirect(Equirect { position, frame })
                } else {
                    if w != h {
                        bail!(
                            "resolution = [{w}, {h}]; a fisheye dome master is square (the dome's circle is inscribed \
                             in the frame): give equal width and height"
                        );
                    }
                    let fov = c.fov.unwrap_or(180.0);
                    if !(fov > 0.0 && fov <= 360.0) {
                        bail!("fov = {fov}; expected degrees in (0, 360] for a fisheye lens");
                    }
                    let tilt = c.tilt.unwrap_or(0.0);
                    if !(tilt > -180.0 && tilt <= 180.0) {
                        bail!(
                            "tilt = {tilt:?}; expected degrees in (-180, 180] (towards the dome's front, negative \
                             towards its back)"
                        );
                    }
                    let tilt = tilt.to_radians();
                    // Tilt the zenith towards the front of the dome (-up).
                    let (st, ct) = tilt.sin_cos();
                    let fwd = geom::add(geom::scale(frame.forward, ct), geom::scale(frame.up, -st));
                    let up = geom::add(geom::scale(frame.up, ct), geom::scale(frame.forward, st));
                    Lens::Fisheye(Fisheye { position, frame: Frame::new(fwd, up)?, fov: fov.to_radians() })
                }
            }
            LensKind::Perspective => {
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
}
