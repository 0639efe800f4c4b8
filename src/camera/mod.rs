//! Cameras: a lens turns a pixel into a ray segment.
//!
//! Conventions (DESIGN.md): pixel `(x, y)` has `y = 0` at the top; rays go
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

use anyhow::{bail, ensure};

use crate::kdtree::View;

pub type V3 = [f64; 3];

pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn scale(a: V3, s: f64) -> V3 {
    a.map(|v| v * s)
}
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
pub fn normalize(a: V3) -> V3 {
    scale(a, 1.0 / norm(a))
}

/// An orthonormal camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub forward: V3,
    pub up: V3,
    pub right: V3,
}

impl Frame {
    /// From a view direction and an approximate up vector (made orthogonal).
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
    pub origin: V3,
    pub dir: V3,
    pub t0: f64,
    pub t1: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Planar {
    pub focus: V3,
    pub frame: Frame,
    /// Image-plane width, height and depth.
    pub width: V3,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Perspective {
    pub position: V3,
    pub frame: Frame,
    pub focal_length: f64,
    pub aperture: [f64; 2],
    pub aperture_offset: [f64; 2],
    pub clipping_range: [f64; 2],
}

#[derive(Debug, Clone, PartialEq)]
pub enum Lens {
    Planar(Planar),
    Perspective(Perspective),
}

/// A lens and a resolution: what renders one view.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub lens: Lens,
    pub resolution: [usize; 2],
}

impl Camera {
    /// The ray through the centre of pixel `(x, y)`, `y = 0` at the top.
    #[inline]
    pub fn ray(&self, x: usize, y: usize) -> Ray {
        let [w, h] = self.resolution;
        // Image-plane coordinates in [-1/2, 1/2], +v up.
        let u = (x as f64 + 0.5) / w as f64 - 0.5;
        let v = 0.5 - (y as f64 + 0.5) / h as f64;
        match &self.lens {
            Lens::Planar(p) => {
                let origin = add(p.focus, add(scale(p.frame.right, u * p.width[0]), scale(p.frame.up, v * p.width[1])));
                Ray { origin, dir: p.frame.forward, t0: -0.5 * p.width[2], t1: 0.5 * p.width[2] }
            }
            Lens::Perspective(p) => {
                let fl = p.focal_length;
                let sx = (u * p.aperture[0] + p.aperture_offset[0]) / fl;
                let sy = (v * p.aperture[1] + p.aperture_offset[1]) / fl;
                let d = add(p.frame.forward, add(scale(p.frame.right, sx), scale(p.frame.up, sy)));
                let len = norm(d);
                // Clipping planes are at view-axis distances: t = z * |d|.
                Ray {
                    origin: p.position,
                    dir: scale(d, 1.0 / len),
                    t0: p.clipping_range[0] * len,
                    t1: p.clipping_range[1] * len,
                }
            }
        }
    }

    /// What the kD-tree orders bricks by.
    pub fn view(&self) -> View {
        match &self.lens {
            Lens::Planar(p) => View::Direction(p.frame.forward),
            Lens::Perspective(p) => View::Point(p.position),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perspective_follows_usd_window_and_clipping() {
        let frame = Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap();
        assert_eq!(frame.right, [1.0, 0.0, 0.0]);
        let cam = Camera {
            lens: Lens::Perspective(Perspective {
                position: [0.0; 3],
                frame,
                focal_length: 50.0,
                aperture: [20.0, 10.0],
                aperture_offset: [5.0, 0.0],
                clipping_range: [1.0, 10.0],
            }),
            resolution: [2, 1],
        };
        // Right pixel centre: u = 0.25 -> x = (0.25*20 + 5)/50 = 0.2 at z = -1.
        let r = cam.ray(1, 0);
        assert!((r.dir[0] / -r.dir[2] - 0.2).abs() < 1e-15);
        // The near plane sits at view distance 1.
        assert!((r.t0 * -r.dir[2] - 1.0).abs() < 1e-15);
        assert!(Frame::new([0.0, 1.0, 0.0], [0.0, 2.0, 0.0]).is_err());
    }

    #[test]
    fn planar_rays_pass_through_pixel_centres() {
        let cam = Camera {
            lens: Lens::Planar(Planar {
                focus: [0.5; 3],
                frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                width: [1.0, 0.5, 2.0],
            }),
            resolution: [4, 2],
        };
        let r = cam.ray(0, 0);
        assert_eq!(r.origin, [0.5 - 0.375, 0.5 + 0.125, 0.5]);
        assert_eq!((r.t0, r.t1), (-1.0, 1.0));
    }
}
