//! Cameras: a lens turns a pixel into a ray segment.
//!
//! Conventions: pixel `(x, y)` has `y = 0` at the top; rays go
//! through pixel centres. A camera frame has `forward` (view direction),
//! `up` and `right = forward × up`, so a camera looking down −Z with +Y up
//! has +X to the right of the image (UsdGeomCamera's convention).
//!
//! - [`Planar`]: yt's plane-parallel lens. All rays share the view direction;
//!   the image plane passes through the focus and spans `width[0]` ×
//!   `width[1]`; rays run over `width[2]` (the depth), centred on the focus.
//!   The image does not depend on the depth once it spans the volume.
//! - [`Perspective`]: UsdGeomCamera. Focal length and apertures in the same
//!   unit (USD: tenths of a scene unit); the window at distance 1 is
//!   `x ∈ [(−hAp/2 + hOff)/fl, (hAp/2 + hOff)/fl]`, `y` likewise with the
//!   vertical aperture and offset; rays are clipped to the clipping range,
//!   measured along the view axis.
//! - [`Fisheye`]: the dome-master projection. A square frame whose inscribed
//!   circle is the dome: equidistant (the angle from the view direction grows
//!   linearly with the distance from the centre), `fov` across the circle
//!   (180° default), the view direction (the dome's zenith) at the centre,
//!   the camera's `up` towards the top edge, so the bottom edge is the front
//!   of the dome; `tilt` turns the zenith towards the front. Pixels outside
//!   the circle have no ray (transparent).
//! - [`Equirect`]: longitude across (−180°..180°, the view direction at the
//!   centre, increasing to the right), latitude up (−90°..90°, `up` at the
//!   top edge).
//!
//! Stereo eyes of omni-directional stereo (ODS) keep one lens but move each
//! ray's origin sideways by half the interocular distance, perpendicular to
//! the ray's horizontal direction ([`Ods`]).

pub mod conform;
pub mod path;
pub mod spec;

pub use conform::ConformPolicy;
pub use spec::{CameraKind, CameraSpec, LensKind};
pub mod stereo;

use anyhow::{bail, ensure};

use crate::geom::{add, cross, dot, norm, normalize, scale, sub, View, V3};

/// An orthonormal camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// The view direction (unit length).
    pub forward: V3,
    /// The image's up direction: the given up made orthogonal to `forward`
    /// (unit length).
    pub up: V3,
    /// `forward × up` (unit length): the image's +x.
    pub right: V3,
}

impl Frame {
    /// From a view direction and an approximate up vector (made orthogonal).
    /// Neither needs unit length.
    ///
    /// # Errors
    /// Either vector zero or not finite, or `up` parallel to `forward`.
    pub fn new(forward: V3, up: V3) -> anyhow::Result<Frame> {
        ensure!(
            forward.iter().all(|v| v.is_finite()) && norm(forward) > 0.0,
            "view direction {forward:?} is zero or not finite"
        );
        ensure!(up.iter().all(|v| v.is_finite()) && norm(up) > 0.0, "up vector {up:?} is zero or not finite");
        let f = normalize(forward);
        let r = cross(f, normalize(up));
        if norm(r) < 1e-9 {
            bail!("up vector {up:?} is parallel to the view direction {f:?}; choose another up");
        }
        let r = normalize(r);
        Ok(Frame { forward: f, up: cross(r, f), right: r })
    }
}

/// A ray `origin + t * dir` over `t ∈ [t0, t1]`, `dir` of unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Where `t = 0` is, in dataset units.
    pub origin: V3,
    /// The direction, unit length, so `t` is a distance in dataset units.
    pub dir: V3,
    /// Start of the segment (may be negative: a planar ray starts behind
    /// its image plane).
    pub t0: f64,
    /// End of the segment; `f64::INFINITY` when only the domain bounds it.
    pub t1: f64,
}

/// yt's plane-parallel lens: every ray has the view direction
/// `frame.forward` and starts on the image plane through `focus`.
#[derive(Debug, Clone, PartialEq)]
pub struct Planar {
    /// The image plane's centre (dataset units); rays run `width[2] / 2`
    /// either side of it.
    pub focus: V3,
    /// View direction, image up and image right.
    pub frame: Frame,
    /// Image-plane width and height and the rays' length (depth), dataset
    /// units.
    pub width: V3,
}

/// A pinhole camera after UsdGeomCamera (see the module docs for the
/// window it spans).
#[derive(Debug, Clone, PartialEq)]
pub struct Perspective {
    /// The pinhole, dataset units.
    pub position: V3,
    /// View direction (the camera's −Z), up (+Y) and right (+X).
    pub frame: Frame,
    /// Focal length, in the apertures' unit (only the ratios matter).
    pub focal_length: f64,
    /// Horizontal and vertical aperture (the film's size), in the focal
    /// length's unit.
    pub aperture: [f64; 2],
    /// Horizontal and vertical shift of the film, in the focal length's
    /// unit (off-axis stereo shears the frusta with it).
    pub aperture_offset: [f64; 2],
    /// `[near, far]` distances along the view axis (not along the ray),
    /// dataset units; `far` may be infinite.
    pub clipping_range: [f64; 2],
}

/// The equidistant dome-master lens (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Fisheye {
    /// The eye point, dataset units.
    pub position: V3,
    /// `forward` is the dome's zenith (the image centre), `up` the top edge.
    pub frame: Frame,
    /// Field of view across the inscribed circle, radians.
    pub fov: f64,
}

/// The equirectangular (latitude–longitude) lens: 360° across, 180° up.
#[derive(Debug, Clone, PartialEq)]
pub struct Equirect {
    /// The eye point, dataset units.
    pub position: V3,
    /// `forward` at the image centre, `up` towards the top edge (the
    /// north pole).
    pub frame: Frame,
}

/// Omni-directional stereo: a ray in direction `d` starts at
/// `position + eye_offset * a(d) * (h × pole)/|h × pole|`, where `h` is `d`
/// without its component along `pole`, and `a(d) = |h|^pole_power`
/// attenuates the offset towards the poles (no disparity straight up or
/// down, where ODS cannot be consistent).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ods {
    /// Signed half interocular distance: negative for the left eye.
    pub eye_offset: f64,
    /// The axis about which the eyes turn (equirect: up; dome: the zenith).
    pub pole: V3,
    /// The exponent of the attenuation `|h|^pole_power` (`|h|` is the cosine
    /// of the latitude): 0 keeps the full baseline everywhere, 1 falls off
    /// as cos(latitude).
    pub pole_power: f64,
}

impl Ods {
    /// The ray origin for direction `d` seen from `position`.
    #[inline]
    pub fn origin(&self, position: V3, d: V3) -> V3 {
        let h = sub(d, scale(self.pole, dot(d, self.pole)));
        let hn = norm(h);
        if hn < 1e-12 {
            return position;
        }
        // Right of the horizontal view direction: h × pole.
        let right = scale(cross(h, self.pole), 1.0 / hn);
        add(position, scale(right, self.eye_offset * hn.powf(self.pole_power)))
    }
}

/// How a camera turns a pixel into a ray: one of the four projections.
#[derive(Debug, Clone, PartialEq)]
pub enum Lens {
    /// Parallel rays (yt's plane-parallel lens).
    Planar(Planar),
    /// A pinhole (UsdGeomCamera).
    Perspective(Perspective),
    /// A dome master.
    Fisheye(Fisheye),
    /// A latitude–longitude panorama.
    Equirect(Equirect),
}

/// A lens and a resolution: what renders one view.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// The projection and where it sits.
    pub lens: Lens,
    /// `[width, height]` in pixels.
    pub resolution: [usize; 2],
    /// Set on the eyes of an omni-directional stereo pair.
    pub ods: Option<Ods>,
}

impl Camera {
    /// A camera without stereo offsets.
    pub fn new(lens: Lens, resolution: [usize; 2]) -> Camera {
        Camera { lens, resolution, ods: None }
    }

    /// The ray through the centre of pixel `(x, y)`, `y = 0` at the top;
    /// `None` where the lens has no ray (outside a fisheye's circle).
    #[inline]
    pub fn ray(&self, x: usize, y: usize) -> Option<Ray> {
        let [w, h] = self.resolution;
        // Image-plane coordinates in [-1/2, 1/2], +v up.
        let u = (x as f64 + 0.5) / w as f64 - 0.5;
        let v = 0.5 - (y as f64 + 0.5) / h as f64;
        self.ray_at(u, v)
    }

    /// Whether the lens has a ray at pixel `(x, y)`: exactly where
    /// [`Camera::ray`] gives one, without computing it.
    #[inline]
    pub fn has_ray(&self, x: usize, y: usize) -> bool {
        let [w, h] = self.resolution;
        let u = (x as f64 + 0.5) / w as f64 - 0.5;
        let v = 0.5 - (y as f64 + 0.5) / h as f64;
        !matches!(self.lens, Lens::Fisheye(_)) || fisheye_radius(u, v) <= 1.0
    }

    /// The ray through image-plane point `(u, v)`, both in [−1/2, 1/2]
    /// with `v` up.
    pub fn ray_at(&self, u: f64, v: f64) -> Option<Ray> {
        let central = |position: V3, dir: V3| {
            let origin = match &self.ods {
                Some(o) => o.origin(position, dir),
                None => position,
            };
            Some(Ray { origin, dir, t0: 0.0, t1: f64::INFINITY })
        };
        match &self.lens {
            Lens::Planar(p) => {
                let origin = add(p.focus, add(scale(p.frame.right, u * p.width[0]), scale(p.frame.up, v * p.width[1])));
                Some(Ray { origin, dir: p.frame.forward, t0: -0.5 * p.width[2], t1: 0.5 * p.width[2] })
            }
            Lens::Fisheye(f) => {
                let r = fisheye_radius(u, v);
                if r > 1.0 {
                    return None;
                }
                let theta = r * 0.5 * f.fov;
                let (st, ct) = theta.sin_cos();
                let phi = v.atan2(u);
                let (sp, cp) = phi.sin_cos();
                let fr = &f.frame;
                let d = add(scale(fr.forward, ct), add(scale(fr.right, st * cp), scale(fr.up, st * sp)));
                central(f.position, normalize(d))
            }
            Lens::Equirect(e) => {
                let lon = u * std::f64::consts::TAU;
                let lat = v * std::f64::consts::PI;
                let fr = &e.frame;
                let (sl, cl) = lon.sin_cos();
                let (sa, ca) = lat.sin_cos();
                let d = add(scale(add(scale(fr.right, sl), scale(fr.forward, cl)), ca), scale(fr.up, sa));
                central(e.position, normalize(d))
            }
            Lens::Perspective(p) => {
                let fl = p.focal_length;
                let sx = (u * p.aperture[0] + p.aperture_offset[0]) / fl;
                let sy = (v * p.aperture[1] + p.aperture_offset[1]) / fl;
                let d = add(p.frame.forward, add(scale(p.frame.right, sx), scale(p.frame.up, sy)));
                let len = norm(d);
                // Clipping planes are at view-axis distances: t = z * |d|.
                Some(Ray {
                    origin: p.position,
                    dir: scale(d, 1.0 / len),
                    t0: p.clipping_range[0] * len,
                    t1: p.clipping_range[1] * len,
                })
            }
        }
    }

    /// What the kD-tree orders bricks by.
    pub fn view(&self) -> View {
        match &self.lens {
            Lens::Planar(p) => View::Direction(p.frame.forward),
            Lens::Perspective(p) => View::Point(p.position),
            Lens::Fisheye(f) => View::Point(f.position),
            Lens::Equirect(e) => View::Point(e.position),
        }
    }

    /// Where the camera is (planar: the focus) and its frame.
    pub fn pose(&self) -> (V3, Frame) {
        match &self.lens {
            Lens::Planar(p) => (p.focus, p.frame),
            Lens::Perspective(p) => (p.position, p.frame),
            Lens::Fisheye(f) => (f.position, f.frame),
            Lens::Equirect(e) => (e.position, e.frame),
        }
    }

    /// The world-to-camera matrix as USD and OpenGL take it: row vectors
    /// (`p_cam = [p 1]·M`), the camera at the origin looking down −Z with +Y
    /// up and +X right (right-handed). The origin is the camera position
    /// (planar: the near face of the ray slab). The EXR header's
    /// `worldToCamera` is [`Camera::exr_world_to_camera`].
    pub fn world_to_camera(&self) -> [[f64; 4]; 4] {
        let (mut o, fr) = self.pose();
        if let Lens::Planar(p) = &self.lens {
            o = sub(p.focus, scale(fr.forward, 0.5 * p.width[2]));
        }
        let z = scale(fr.forward, -1.0);
        let (x, y) = (fr.right, fr.up);
        [
            [x[0], y[0], z[0], 0.0],
            [x[1], y[1], z[1], 0.0],
            [x[2], y[2], z[2], 0.0],
            [-dot(o, x), -dot(o, y), -dot(o, z), 1.0],
        ]
    }

    /// World to OpenGL/USD clip space (row vectors, divide by w): the image
    /// maps to x, y in [−1, 1] (+y up); z maps the clipping range (planar:
    /// the ray slab) to [−1, 1] (what pxr's GfFrustum gives). `None` for
    /// fisheye and equirect, which no 4×4 matrix describes. The EXR
    /// header's `worldToNDC` is [`Camera::exr_world_to_ndc`].
    pub fn world_to_ndc(&self) -> Option<[[f64; 4]; 4]> {
        let mut p = [[0.0; 4]; 4];
        match &self.lens {
            Lens::Perspective(c) => {
                let [ha, va] = c.aperture;
                let [ho, vo] = c.aperture_offset;
                let (n, f) = (c.clipping_range[0], c.clipping_range[1]);
                p[0][0] = 2.0 * c.focal_length / ha;
                p[1][1] = 2.0 * c.focal_length / va;
                p[2][0] = 2.0 * ho / ha;
                p[2][1] = 2.0 * vo / va;
                p[2][3] = -1.0;
                if f.is_finite() {
                    p[2][2] = -(f + n) / (f - n);
                    p[3][2] = -2.0 * f * n / (f - n);
                } else {
                    p[2][2] = -1.0;
                    p[3][2] = -2.0 * n;
                }
            }
            Lens::Planar(c) => {
                p[0][0] = 2.0 / c.width[0];
                p[1][1] = 2.0 / c.width[1];
                p[2][2] = -2.0 / c.width[2];
                p[3][2] = -1.0;
                p[3][3] = 1.0;
            }
            Lens::Fisheye(_) | Lens::Equirect(_) => return None,
        }
        let m = self.world_to_camera();
        let mut out = [[0.0; 4]; 4];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (0..4).map(|k| m[r][k] * p[k][c]).sum();
            }
        }
        Some(out)
    }

    /// OpenEXR's standard `worldToCamera` (ImfStandardAttributes.h, as
    /// RenderMan's camera space): row vectors, the camera at the origin with
    /// +X right, +Y up and **+Z the viewing direction** (left-handed; points
    /// in front have z > 0): [`Camera::world_to_camera`] with z negated.
    pub fn exr_world_to_camera(&self) -> [[f64; 4]; 4] {
        let mut m = self.world_to_camera();
        for row in &mut m {
            row[2] = -row[2];
        }
        m
    }

    /// OpenEXR's standard `worldToNDC` (as RenderMan's NDC): row vectors,
    /// divide by w, then (0, 0) is the display window's upper left corner
    /// and (1, 1) its lower right (+y down); z is the clip-space z of
    /// [`Camera::world_to_ndc`], which the standard says to discard.
    pub fn exr_world_to_ndc(&self) -> Option<[[f64; 4]; 4]> {
        let m = self.world_to_ndc()?;
        // x' = (x + w) / 2, y' = (w − y) / 2: clip space's [−1, 1], +y up, to
        // [0, 1], +y down.
        Some(m.map(|r| [0.5 * (r[0] + r[3]), 0.5 * (r[3] - r[1]), r[2], r[3]]))
    }

    /// A pixel's width over its height in the scene (OpenEXR's
    /// `pixelAspectRatio`): 1 unless a perspective camera's apertures or a
    /// planar camera's width and height are not in the resolution's
    /// proportion (USD's `adjustPixelAspectRatio` keeps them so), or an
    /// equirect frame is not 2:1.
    pub fn pixel_aspect(&self) -> f64 {
        let [w, h] = self.resolution.map(|v| v as f64);
        match &self.lens {
            Lens::Perspective(p) => (p.aperture[0] / w) / (p.aperture[1] / h),
            Lens::Planar(p) => (p.width[0] / w) / (p.width[1] / h),
            Lens::Equirect(_) => 2.0 * h / w,
            Lens::Fisheye(_) => 1.0,
        }
    }

    /// The pixel a world point projects to, as continuous coordinates
    /// (`x` right, `y` down, pixel centres at +0.5), or `None` behind the
    /// camera / outside the lens. (For tests and the parallax budget.)
    pub fn project(&self, p: V3) -> Option<[f64; 2]> {
        let [w, h] = self.resolution.map(|v| v as f64);
        let to_px = |u: f64, v: f64| [(u + 0.5) * w, (0.5 - v) * h];
        let (o, fr) = self.pose();
        let d = sub(p, o);
        let (x, y, z) = (dot(d, fr.right), dot(d, fr.up), dot(d, fr.forward));
        match &self.lens {
            Lens::Planar(pl) => Some(to_px(x / pl.width[0], y / pl.width[1])),
            Lens::Perspective(pp) => {
                if z <= 0.0 {
                    return None;
                }
                let u = ((x / z) * pp.focal_length - pp.aperture_offset[0]) / pp.aperture[0];
                let v = ((y / z) * pp.focal_length - pp.aperture_offset[1]) / pp.aperture[1];
                Some(to_px(u, v))
            }
            Lens::Fisheye(f) => {
                let theta = (x * x + y * y).sqrt().atan2(z);
                let r = theta / (0.5 * f.fov);
                if r > 1.0 {
                    return None;
                }
                let phi = y.atan2(x);
                Some(to_px(0.5 * r * phi.cos(), 0.5 * r * phi.sin()))
            }
            Lens::Equirect(_) => {
                let lon = x.atan2(z);
                let lat = y.atan2((x * x + z * z).sqrt());
                Some(to_px(lon / std::f64::consts::TAU, lat / std::f64::consts::PI))
            }
        }
    }
}

/// A fisheye's image-plane radius of `(u, v)`: 1 at the circle's edge.
#[inline]
fn fisheye_radius(u: f64, v: f64) -> f64 {
    2.0 * (u * u + v * v).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perspective_follows_usd_window_and_clipping() {
        let frame = Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap();
        assert_eq!(frame.right, [1.0, 0.0, 0.0]);
        let cam = Camera::new(
            Lens::Perspective(Perspective {
                position: [0.0; 3],
                frame,
                focal_length: 50.0,
                aperture: [20.0, 10.0],
                aperture_offset: [5.0, 0.0],
                clipping_range: [1.0, 10.0],
            }),
            [2, 1],
        );
        // Right pixel centre: u = 0.25 -> x = (0.25*20 + 5)/50 = 0.2 at z = -1.
        let r = cam.ray(1, 0).unwrap();
        assert!((r.dir[0] / -r.dir[2] - 0.2).abs() < 1e-15);
        // The near plane sits at view distance 1.
        assert!((r.t0 * -r.dir[2] - 1.0).abs() < 1e-15);
        assert!(Frame::new([0.0, 1.0, 0.0], [0.0, 2.0, 0.0]).is_err());
    }

    #[test]
    fn exr_matrices_agree_with_the_projection() {
        let persp = Camera::new(
            Lens::Perspective(Perspective {
                position: [0.3, 0.2, 2.0],
                frame: Frame::new([0.1, -0.2, -1.0], [0.0, 1.0, 0.1]).unwrap(),
                focal_length: 35.0,
                aperture: [36.0, 20.0],
                aperture_offset: [2.0, -1.5],
                clipping_range: [0.1, 100.0],
            }),
            [320, 180],
        );
        let planar = Camera::new(
            Lens::Planar(Planar {
                focus: [0.5; 3],
                frame: Frame::new([0.0, -1.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                width: [1.0, 0.8, 3.0],
            }),
            [100, 80],
        );
        for cam in [persp, planar] {
            let m = cam.world_to_ndc().unwrap();
            for p in [[0.5, 0.4, 0.3], [0.1, 0.9, 0.6], [0.7, 0.2, 0.9]] {
                let h: Vec<f64> = (0..4).map(|c| p[0] * m[0][c] + p[1] * m[1][c] + p[2] * m[2][c] + m[3][c]).collect();
                let (x, y) = (h[0] / h[3], h[1] / h[3]);
                let px = cam.project(p).unwrap();
                let [w, hh] = cam.resolution.map(|v| v as f64);
                assert!((px[0] - (x + 1.0) * 0.5 * w).abs() < 1e-9, "{p:?}");
                assert!((px[1] - (1.0 - y) * 0.5 * hh).abs() < 1e-9, "{p:?}");
            }
            // OpenEXR's NDC: the pixel over the image size, +y down.
            let e = cam.exr_world_to_ndc().unwrap();
            for p in [[0.5, 0.4, 0.3], [0.1, 0.9, 0.6]] {
                let h: Vec<f64> = (0..4).map(|c| p[0] * e[0][c] + p[1] * e[1][c] + p[2] * e[2][c] + e[3][c]).collect();
                let px = cam.project(p).unwrap();
                let [w, hh] = cam.resolution.map(|v| v as f64);
                assert!((h[0] / h[3] * w - px[0]).abs() < 1e-9 && (h[1] / h[3] * hh - px[1]).abs() < 1e-9, "{p:?}");
            }
            // OpenEXR's camera space: the point looked at has z > 0.
            let (o, fr) = cam.pose();
            let ahead = add(o, scale(fr.forward, 2.0));
            let c = cam.exr_world_to_camera();
            let z = (0..3).map(|r| ahead[r] * c[r][2]).sum::<f64>() + c[3][2];
            assert!(z > 0.0, "{z}");
            // worldToCamera sends the camera position to the origin.
            let w2c = cam.world_to_camera();
            let (o, _) = cam.pose();
            if let Lens::Perspective(_) = cam.lens {
                let cam_space: Vec<f64> =
                    (0..3).map(|c| (0..3).map(|r| o[r] * w2c[r][c]).sum::<f64>() + w2c[3][c]).collect();
                assert!(cam_space.iter().all(|v| v.abs() < 1e-12), "{cam_space:?}");
            }
        }
    }

    #[test]
    fn planar_rays_pass_through_pixel_centres() {
        let cam = Camera::new(
            Lens::Planar(Planar {
                focus: [0.5; 3],
                frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                width: [1.0, 0.5, 2.0],
            }),
            [4, 2],
        );
        let r = cam.ray(0, 0).unwrap();
        assert_eq!(r.origin, [0.5 - 0.375, 0.5 + 0.125, 0.5]);
        assert_eq!((r.t0, r.t1), (-1.0, 1.0));
    }
}
