//! Stereo pairs: two eye cameras made from one camera.
//!
//! - **Toe-in** (yt's stereo method): each eye moves by half the interocular
//!   distance along the camera's right vector and is re-aimed at the original
//!   focus (a tilted fisheye's frame is turned from the camera's aim to the
//!   eye's, keeping the tilt). Works for every lens; it shows keystone
//!   (vertical) parallax towards the corners.
//! - **Off-axis** (the correct method): the eyes move the
//!   same way but keep the camera's view direction; their frusta are sheared
//!   (aperture offsets `∓ e·fl/Z0`) so that the plane at the zero-parallax
//!   distance `Z0` lands on the same pixels in both eyes. No vertical
//!   parallax anywhere. Perspective lens only (parallel rays have no parallax).
//! - **ODS** (omni-directional stereo, fisheye domes and equirect VR): each
//!   ray starts half the interocular distance to the side of its own
//!   horizontal direction, attenuated towards the poles (`Ods`).
//!
//! The interocular distance is either absolute or relative to the width of
//! the image plane at the focus (planar: `width[0]`; perspective: the frustum
//! width at the focus distance; fisheye/equirect: the focus distance).

use anyhow::{bail, ensure};

use super::spec::{CameraSpec, LensKind};
use super::{Camera, Frame, Lens, Ods};
use crate::geom::{add, cross, dot, norm, normalize, scale, sub, V3};

/// A StereoPair's `mode` key: how the two eyes are made (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StereoMode {
    /// `"toe-in"`: shifted eyes re-aimed at the focus (any lens).
    ToeIn,
    /// `"off-axis"`: shifted eyes, parallel views, sheared frusta
    /// (perspective only).
    OffAxis,
    /// `"ods"`: omni-directional stereo, per-ray eye offsets (fisheye and
    /// equirect).
    Ods,
}

impl StereoMode {
    /// The mode a StereoPair without `mode` makes on a camera of `lens`:
    /// toe-in for planar, off-axis for perspective, ods for fisheye and
    /// equirect.
    pub fn default_for(lens: LensKind) -> StereoMode {
        match lens {
            LensKind::Planar => StereoMode::ToeIn,
            LensKind::Perspective => StereoMode::OffAxis,
            LensKind::Fisheye | LensKind::Equirect => StereoMode::Ods,
        }
    }

    /// The `mode` key's value.
    pub fn name(self) -> &'static str {
        match self {
            StereoMode::ToeIn => "toe-in",
            StereoMode::OffAxis => "off-axis",
            StereoMode::Ods => "ods",
        }
    }

    /// Whether [`eyes`] makes this mode on a camera of `lens`.
    pub fn fits(self, lens: LensKind) -> bool {
        match self {
            StereoMode::ToeIn => true,
            StereoMode::OffAxis => lens == LensKind::Perspective,
            StereoMode::Ods => matches!(lens, LensKind::Fisheye | LensKind::Equirect),
        }
    }

    /// Whether the eyes of this mode on a camera of `lens` depend on
    /// `zero_parallax`: off-axis (the sheared frusta's plane) and toe-in on
    /// a planar lens (how far behind the focus the eyes stand). Toe-in
    /// eyes of the other lenses converge at the focus; ODS eyes at infinity.
    pub fn uses_zero_parallax(self, lens: LensKind) -> bool {
        match self {
            StereoMode::OffAxis => true,
            StereoMode::ToeIn => lens == LensKind::Planar,
            StereoMode::Ods => false,
        }
    }

    /// What the parallax-budget warning advises for this mode on `lens`:
    /// only what changes the parallax of its eyes.
    pub fn parallax_remedy(self, lens: LensKind) -> &'static str {
        if self.uses_zero_parallax(lens) {
            "reduce interocular or move zero_parallax"
        } else if self == StereoMode::ToeIn {
            "reduce interocular or move focus (toe-in eyes converge there)"
        } else {
            "reduce interocular"
        }
    }
}

/// The first key of the StereoPair table `pair` that its mode (`mode`, or
/// the default for `lens`) does not use, with the message saying which mode
/// uses it (checked when the scene is read, at the key's line, and again
/// when the eyes are made: a USD camera's lens is known only then). `None`
/// when the mode does not fit the lens: [`eyes`] says so.
pub(crate) fn unused_stereo_key(pair: &CameraSpec, lens: LensKind) -> Option<(&'static str, String)> {
    let mode = pair.mode.unwrap_or(StereoMode::default_for(lens));
    if !mode.fits(lens) {
        return None;
    }
    let named = match pair.mode {
        Some(_) => format!("mode = \"{}\"", mode.name()),
        None => format!("mode = \"{}\" (the default for lens = \"{}\")", mode.name(), lens.name()),
    };
    if pair.zero_parallax.is_some() && !mode.uses_zero_parallax(lens) {
        let why = match mode {
            StereoMode::ToeIn => {
                format!("toe-in eyes on a {} lens converge at the camera's focus (move focus instead)", lens.name())
            }
            _ => "ODS eyes converge at infinity".to_string(),
        };
        return Some((
            "zero_parallax",
            format!("zero_parallax applies to mode = \"off-axis\" and to \"toe-in\" on a planar lens, not to {named}: {why}"),
        ));
    }
    if pair.pole_attenuation.is_some() && mode != StereoMode::Ods {
        return Some(("pole_attenuation", format!("pole_attenuation applies to mode = \"ods\", not to {named}")));
    }
    None
}

/// `interocular = 0.03` (relative) or `interocular = { absolute = 0.065 }`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(untagged)]
pub enum Interocular {
    /// A fraction of the image-plane width at the focus (module docs).
    Relative(f64),
    /// A distance in dataset units.
    Absolute {
        /// The eye separation, dataset units.
        absolute: f64,
    },
}

/// A StereoPair's settings, defaults applied: what [`eyes`] needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stereo {
    /// How the eyes are made.
    pub mode: StereoMode,
    /// Eye separation.
    pub interocular: Interocular,
    /// Distance of the zero-parallax plane (default: the focus distance).
    pub zero_parallax: Option<f64>,
    /// ODS: offset ∝ cos(latitude)^pole_attenuation.
    pub pole_attenuation: f64,
}

/// The eye cameras `[left, right]` of `cam` looking at `focus`, and the
/// interocular distance used (dataset units).
///
/// # Errors
/// A mode the lens cannot take (off-axis needs perspective, ODS fisheye or
/// equirect), a relative interocular with the focus behind a perspective
/// camera, a negative or non-finite interocular, zero-parallax distance or
/// pole attenuation, toe-in eyes with no point in front to aim at.
pub fn eyes(cam: &Camera, focus: V3, s: &Stereo) -> anyhow::Result<([Camera; 2], f64)> {
    let (pos, fr) = cam.pose();
    let to_focus = sub(focus, pos);
    let focus_dist = dot(to_focus, fr.forward);
    let iod = match s.interocular {
        Interocular::Absolute { absolute } => absolute,
        Interocular::Relative(r) => {
            let plane = match &cam.lens {
                Lens::Planar(p) => p.width[0],
                Lens::Perspective(p) => {
                    ensure!(focus_dist > 0.0, "the focus must be in front of the camera for a relative interocular");
                    focus_dist * p.aperture[0] / p.focal_length
                }
                Lens::Fisheye(_) | Lens::Equirect(_) => norm(to_focus),
            };
            r * plane
        }
    };
    ensure!(iod.is_finite() && iod >= 0.0, "interocular distance {iod} must be finite and >= 0");
    let half = 0.5 * iod;
    let mut out = [cam.clone(), cam.clone()];
    match s.mode {
        StereoMode::ToeIn => {
            let planar_dist = s.zero_parallax.unwrap_or(focus_dist);
            for (eye, sign) in out.iter_mut().zip([-1.0, 1.0]) {
                let shift = scale(fr.right, sign * half);
                match &mut eye.lens {
                    Lens::Planar(p) => {
                        // The eye sits `planar_dist` behind the focus; re-aim
                        // the parallel rays at the focus from there.
                        ensure!(
                            planar_dist > 0.0,
                            "toe-in on a planar lens needs a camera position (or zero_parallax) behind the focus"
                        );
                        let eye_pos = add(sub(focus, scale(fr.forward, planar_dist)), shift);
                        p.frame = Frame::new(sub(focus, eye_pos), fr.up)?;
                    }
                    Lens::Perspective(p) => {
                        p.position = add(pos, shift);
                        p.frame = Frame::new(sub(focus, p.position), fr.up)?;
                    }
                    Lens::Fisheye(f) => {
                        // A tilted dome's zenith is not its aim: turn the
                        // whole frame from the camera's aim at the focus to
                        // the eye's, so the tilt is kept.
                        f.position = add(pos, shift);
                        let to_eye_focus = sub(focus, f.position);
                        ensure!(
                            norm(to_focus) > 0.0 && norm(to_eye_focus) > 0.0,
                            "toe-in needs the focus away from the camera and its eyes"
                        );
                        f.frame = turned(&fr, normalize(to_focus), normalize(to_eye_focus))?;
                    }
                    Lens::Equirect(e) => {
                        e.position = add(pos, shift);
                        e.frame = Frame::new(sub(focus, e.position), fr.up)?;
                    }
                }
            }
        }
        StereoMode::OffAxis => {
            // The lens first: on another lens the zero-parallax distance is
            // not what is wrong.
            ensure!(
                matches!(cam.lens, Lens::Perspective(_)),
                "off-axis stereo needs lens = \"perspective\" (use toe-in for planar, ods for fisheye/equirect)"
            );
            let z0 = s.zero_parallax.unwrap_or(focus_dist);
            ensure!(z0 > 0.0 && z0.is_finite(), "zero-parallax distance {z0} must be positive");
            for (eye, sign) in out.iter_mut().zip([-1.0, 1.0]) {
                match &mut eye.lens {
                    Lens::Perspective(p) => {
                        p.position = add(pos, scale(fr.right, sign * half));
                        // A point straight ahead at z0 is at x = -sign*half in
                        // this eye: shift the window so it maps to the centre.
                        p.aperture_offset[0] -= sign * half * p.focal_length / z0;
                    }
                    _ => bail!("off-axis stereo needs lens = \"perspective\" (use toe-in for planar, ods for fisheye/equirect)"),
                }
            }
        }
        StereoMode::Ods => {
            let pole = match &cam.lens {
                Lens::Equirect(e) => e.frame.up,
                Lens::Fisheye(f) => f.frame.forward,
                _ => bail!("ods stereo needs lens = \"fisheye\" or \"equirect\""),
            };
            ensure!(s.pole_attenuation >= 0.0, "pole_attenuation must be >= 0");
            for (eye, sign) in out.iter_mut().zip([-1.0, 1.0]) {
                eye.ods = Some(Ods { eye_offset: sign * half, pole, pole_power: s.pole_attenuation });
            }
        }
    }
    Ok((out, iod))
}

/// `fr` turned by the rotation about `a × b` that takes the unit vector `a`
/// to the unit vector `b` (Rodrigues); `fr` itself when they are equal.
fn turned(fr: &Frame, a: V3, b: V3) -> anyhow::Result<Frame> {
    if a == b {
        return Ok(*fr);
    }
    let (v, c) = (cross(a, b), dot(a, b));
    ensure!(
        c > -1.0 + 1e-12,
        "toe-in eyes would turn half round to face the focus; the focus lies on the line through the eyes"
    );
    let k = 1.0 / (1.0 + c);
    let rot = |x: V3| add(add(scale(x, c), cross(v, x)), scale(v, dot(v, x) * k));
    Frame::new(rot(fr.forward), rot(fr.up))
}

/// The largest on-screen horizontal parallax, as a fraction of the image
/// width, estimated for content at the focus and at the corners of the box
/// `lo..hi` (the nearest and farthest of those in front of the camera).
/// Content nearer than all of them (a camera inside the data) can exceed it.
pub fn max_parallax(cam: &Camera, focus: V3, s: &Stereo, iod: f64, (lo, hi): (V3, V3)) -> f64 {
    let (pos, fr) = cam.pose();
    let corners: Vec<V3> = (0..8).map(|i| [0, 1, 2].map(|a| if i >> a & 1 == 0 { lo[a] } else { hi[a] })).collect();
    let depths: Vec<f64> = corners.iter().map(|c| dot(sub(*c, pos), fr.forward)).collect();
    let far = depths.iter().cloned().fold(f64::MIN, f64::max);
    let focus_dist = dot(sub(focus, pos), fr.forward);
    // Distances (not depths) for the all-round lenses.
    let nearest = corners.iter().map(|c| norm(sub(*c, pos))).fold(norm(sub(focus, pos)), f64::min);
    match (&cam.lens, s.mode) {
        (Lens::Planar(p), _) => {
            let d = s.zero_parallax.unwrap_or(focus_dist);
            let offs = corners.iter().map(|c| dot(sub(*c, focus), fr.forward).abs()).fold(0.0, f64::max);
            if d <= 0.0 {
                return f64::INFINITY;
            }
            2.0 * offs * (0.5 * iod / d) / p.width[0]
        }
        (Lens::Perspective(p), _) => {
            let z0 = s.zero_parallax.unwrap_or(focus_dist);
            let near = depths.iter().cloned().filter(|&d| d > 0.0).fold(focus_dist.max(1e-12), f64::min);
            let px = |z: f64| (iod * (1.0 / z0 - 1.0 / z) * p.focal_length / p.aperture[0]).abs();
            px(near).max(px(far.max(near)))
        }
        (Lens::Fisheye(f), _) => iod / nearest.max(1e-12) / f.fov,
        (Lens::Equirect(_), _) => iod / nearest.max(1e-12) / std::f64::consts::TAU,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{CameraSpec, Equirect, Fisheye, Perspective, Planar};

    fn persp() -> Camera {
        Camera::new(
            Lens::Perspective(Perspective {
                position: [0.0, 0.0, 5.0],
                frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                focal_length: 35.0,
                aperture: [36.0, 24.0],
                aperture_offset: [0.0, 0.0],
                clipping_range: [0.0, f64::INFINITY],
            }),
            [300, 200],
        )
    }

    fn stereo(mode: StereoMode, iod: f64) -> Stereo {
        Stereo {
            mode,
            interocular: Interocular::Absolute { absolute: iod },
            zero_parallax: None,
            pole_attenuation: 1.0,
        }
    }

    /// Deterministic points in a box in front of the camera.
    fn points() -> Vec<V3> {
        let mut s = 7u64;
        (0..200)
            .map(|_| {
                [0, 1, 2].map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
                })
            })
            .collect()
    }

    #[test]
    fn off_axis_has_no_vertical_parallax_and_zero_parallax_at_z0() {
        let ([l, r], _) = eyes(&persp(), [0.0; 3], &stereo(StereoMode::OffAxis, 0.3)).unwrap();
        for p in points() {
            let (a, b) = (l.project(p).unwrap(), r.project(p).unwrap());
            assert!((a[1] - b[1]).abs() < 1e-9, "vertical parallax {} at {p:?}", a[1] - b[1]);
        }
        // Points on the zero-parallax plane (z = 0, 5 units ahead) coincide.
        for p in [[0.0, 0.0, 0.0], [1.3, -0.7, 0.0], [-2.0, 1.0, 0.0]] {
            let (a, b) = (l.project(p).unwrap(), r.project(p).unwrap());
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9, "{p:?}: {a:?} vs {b:?}");
        }
        // Behind the plane: uncrossed (right eye sees it further right).
        let far = [0.0, 0.0, -5.0];
        assert!(r.project(far).unwrap()[0] > l.project(far).unwrap()[0]);
    }

    #[test]
    fn toe_in_shows_keystone_vertical_parallax_at_the_corners() {
        let ([l, r], _) = eyes(&persp(), [0.0; 3], &stereo(StereoMode::ToeIn, 0.3)).unwrap();
        // The focus lands on the centre of both eyes.
        for e in [&l, &r] {
            let c = e.project([0.0; 3]).unwrap();
            assert!((c[0] - 150.0).abs() < 1e-9 && (c[1] - 100.0).abs() < 1e-9);
        }
        // A point off to the upper left, behind the focus plane: vertical parallax.
        let corner = [-1.5, 1.0, -1.0];
        let (a, b) = (l.project(corner).unwrap(), r.project(corner).unwrap());
        assert!((a[1] - b[1]).abs() > 0.05, "toe-in keystone expected: {a:?} vs {b:?}");
        // On the vertical through the centre the keystone vanishes.
        let (a, b) = (l.project([0.0, 1.0, 0.0]).unwrap(), r.project([0.0, 1.0, 0.0]).unwrap());
        assert!((a[1] - b[1]).abs() < 1e-9);
    }

    #[test]
    fn relative_interocular_follows_the_image_plane_width() {
        let s = Stereo { interocular: Interocular::Relative(0.03), ..stereo(StereoMode::OffAxis, 0.0) };
        let (_, iod) = eyes(&persp(), [0.0; 3], &s).unwrap();
        // Frustum width at distance 5: 5 * 36/35.
        assert!((iod - 0.03 * 5.0 * 36.0 / 35.0).abs() < 1e-12);
        let planar = Camera::new(
            Lens::Planar(Planar {
                focus: [0.0; 3],
                frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                width: [2.0, 2.0, 4.0],
            }),
            [8, 8],
        );
        let s = Stereo {
            interocular: Interocular::Relative(0.05),
            zero_parallax: Some(3.0),
            ..stereo(StereoMode::ToeIn, 0.0)
        };
        let ([l, r], iod) = eyes(&planar, [0.0; 3], &s).unwrap();
        assert!((iod - 0.1).abs() < 1e-15);
        let (Lens::Planar(a), Lens::Planar(b)) = (&l.lens, &r.lens) else { panic!() };
        // Each eye turned by atan(0.05 / 3) towards the focus.
        assert!((a.frame.forward[0] - (0.05f64 / 3.0).atan().sin()).abs() < 1e-12);
        assert!((b.frame.forward[0] + (0.05f64 / 3.0).atan().sin()).abs() < 1e-12);
        assert!(eyes(&planar, [0.0; 3], &stereo(StereoMode::OffAxis, 0.1)).is_err());
    }

    #[test]
    fn ods_disparity_is_constant_on_the_horizon_and_vanishes_at_the_poles() {
        let eq = Camera::new(
            Lens::Equirect(Equirect {
                position: [0.0; 3],
                frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            }),
            [64, 32],
        );
        let ([l, r], iod) = eyes(&eq, [0.0, 0.0, -2.0], &stereo(StereoMode::Ods, 0.064)).unwrap();
        assert_eq!(iod, 0.064);
        for i in 0..16 {
            let u = -0.5 + (i as f64 + 0.5) / 16.0;
            let (a, b) = (l.ray_at(u, 0.0).unwrap(), r.ray_at(u, 0.0).unwrap());
            assert!((norm(sub(a.origin, b.origin)) - 0.064).abs() < 1e-12, "baseline on the horizon");
            assert!(dot(sub(b.origin, a.origin), a.dir).abs() < 1e-12, "baseline perpendicular to the ray");
        }
        let (a, b) = (l.ray_at(0.1, 0.5).unwrap(), r.ray_at(0.1, 0.5).unwrap());
        assert!(norm(sub(a.origin, b.origin)) < 1e-12, "no disparity at the pole");
        let (a, b) = (l.ray_at(0.1, 0.25).unwrap(), r.ray_at(0.1, 0.25).unwrap());
        assert!((norm(sub(a.origin, b.origin)) - 0.064 * (0.25 * std::f64::consts::PI).cos()).abs() < 1e-12);
        // Dome: zenith at the centre, full baseline at the rim.
        let dome = Camera::new(
            Lens::Fisheye(Fisheye {
                position: [0.0; 3],
                frame: Frame::new([0.0, 1.0, 0.0], [0.0, 0.0, -1.0]).unwrap(),
                fov: std::f64::consts::PI,
            }),
            [32, 32],
        );
        let ([l, r], _) = eyes(&dome, [0.0, 5.0, 0.0], &stereo(StereoMode::Ods, 0.064)).unwrap();
        let (a, b) = (l.ray_at(0.0, 0.0).unwrap(), r.ray_at(0.0, 0.0).unwrap());
        assert!(norm(sub(a.origin, b.origin)) < 1e-12);
        let (a, b) = (l.ray_at(0.0, -0.5).unwrap(), r.ray_at(0.0, -0.5).unwrap());
        assert!((norm(sub(a.origin, b.origin)) - 0.064).abs() < 1e-9);
        assert!(eyes(&persp(), [0.0; 3], &stereo(StereoMode::Ods, 0.1)).is_err());
    }

    #[test]
    fn fisheye_maps_the_view_to_the_centre_and_ninety_degrees_to_the_circle() {
        let fr = Frame::new([0.0, 1.0, 0.0], [0.0, 0.0, -1.0]).unwrap();
        let dome = Camera::new(
            Lens::Fisheye(Fisheye { position: [0.0; 3], frame: fr, fov: std::f64::consts::PI }),
            [100, 100],
        );
        let c = dome.project([0.0, 3.0, 0.0]).unwrap();
        assert!((c[0] - 50.0).abs() < 1e-9 && (c[1] - 50.0).abs() < 1e-9);
        // 90° off the zenith, towards -up (the front of the dome): bottom edge.
        let front = dome.project(scale(fr.up, -1.0)).unwrap();
        assert!((front[0] - 50.0).abs() < 1e-9 && (front[1] - 100.0).abs() < 1e-9, "{front:?}");
        let side = dome.project(fr.right).unwrap();
        assert!((side[0] - 100.0).abs() < 1e-9 && (side[1] - 50.0).abs() < 1e-9, "{side:?}");
        // ray_at and project are inverse.
        let r = dome.ray_at(0.2, -0.1).unwrap();
        let p = dome.project(r.dir).unwrap();
        assert!((p[0] - 70.0).abs() < 1e-9 && (p[1] - 60.0).abs() < 1e-9, "{p:?}");
        assert!(dome.ray_at(0.45, 0.45).is_none(), "outside the circle");
    }

    /// A toe-in eye of a tilted dome is the dome a scene gives at the eye's
    /// position, aimed at the same focus with the same tilt; with no
    /// interocular both eyes are the camera itself.
    #[test]
    fn toe_in_eyes_of_a_tilted_fisheye_keep_the_tilt() {
        let spec = |at: V3| -> CameraSpec {
            toml::from_str(&format!(
                "type = \"Camera\"\nlens = \"fisheye\"\ntilt = 30.0\nposition = {at:?}\nfocus = [0.5, 0.5, 0.5]\n\
                 resolution = [16, 16]\n"
            ))
            .unwrap()
        };
        let domain = ([0.0; 3], [1.0; 3]);
        let dome = Camera::from_spec(&spec([0.8, 0.5, 0.5]), domain).unwrap();
        let ([l, r], _) = eyes(&dome, [0.5; 3], &stereo(StereoMode::ToeIn, 0.0)).unwrap();
        assert_eq!((&l, &r), (&dome, &dome), "no interocular: the eyes are the camera");
        let ([l, r], _) = eyes(&dome, [0.5; 3], &stereo(StereoMode::ToeIn, 0.1)).unwrap();
        assert!(norm(sub(l.pose().0, r.pose().0)) > 0.099);
        for eye in [l, r] {
            let want = Camera::from_spec(&spec(eye.pose().0), domain).unwrap();
            for (x, y) in [(8, 8), (2, 8), (8, 1), (13, 11), (4, 3)] {
                let (a, b) = (eye.ray(x, y).unwrap(), want.ray(x, y).unwrap());
                assert!(norm(sub(a.dir, b.dir)) < 1e-12, "pixel ({x}, {y}): {:?} vs {:?}", a.dir, b.dir);
                assert_eq!(a.origin, b.origin);
            }
        }
    }
}
