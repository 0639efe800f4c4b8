//! Animated camera paths: keyframes (or an orbit) that say where a camera is
//! at each frame.
//!
//! ```toml
//! [path.zoom]
//! camera = "main"
//! keys = [{ frame = 1, position = [0.5, 0.5, 2.0], width = [1, 1, 1] },
//!         { frame = 120, position = [0.5, 0.5, 0.7], width = [0.05, 0.05, 0.05] }]
//! interpolation = "smooth"         # linear | smooth (default smooth)
//! # or instead of positions, an orbit:
//! # orbit = { center = [0.5,0.5,0.5], axis = [0,1,0], start = [0.5,0.5,2.0], frames = [1, 240], degrees = 360.0 }
//! ```
//!
//! - **Channels.** `position`, `focus`, `up`, `width` and `fov` are
//!   interpolated independently, each over the keys that set it; a channel no
//!   key sets is `None` in the [`Pose`] (the camera's static value applies).
//!   A key that sets nothing only extends the [`CameraPath::frame_range`].
//! - **Exact keys.** At a key's frame every channel it sets has exactly the
//!   key's value (`up` normalised); before the first and after the last key
//!   of a channel the end value holds.
//! - **Linear** is piecewise linear in frame. **Smooth** is a cubic Hermite
//!   spline in frame (so keys are hit at their frames) whose tangent at an
//!   interior key has the direction of the centripetal (α = ½) Catmull–Rom
//!   tangent — the bisector of the unit chords to the neighbouring keys — and
//!   the speed of the frame-weighted three-point estimate (exact for motion
//!   at constant velocity, however unevenly the keys are spaced), capped at
//!   three times the slower neighbouring chord's speed (Fritsch–Carlson) so
//!   the camera does not overshoot a key. Each key has one tangent, so the
//!   velocity d/dframe is continuous; a key next to a repeated value or at a
//!   reversal gets a zero tangent (a hold stays still, a one-dimensional
//!   channel stays monotone between keys). End keys use the natural
//!   condition (zero second derivative); with two keys the spline is linear.
//! - **Geometric zoom.** `width` and `fov` are interpolated in logarithm, so
//!   between two keys the width shrinks by the same factor every frame.
//! - **up** is interpolated (linearly or by the spline) and normalised; two
//!   consecutive up keys that are (nearly) opposite are refused, since the
//!   roll direction would be undefined.
//! - **Orbit.** The position rotates about `axis` through `center`, from
//!   `start` at `frames[0]` by `degrees` (right-handed about `axis`) at
//!   `frames[1]`, at uniform angular speed; the focus is `center` and `up`
//!   is `axis` unless keys set `up`. Keys beside an orbit may set `up`,
//!   `width` and `fov`, not `position` or `focus`.
//!
//! Key indices in errors are 0-based (`keys[0]` is the first key).

use anyhow::{bail, ensure};
use serde::Deserialize;

use crate::geom::{add, cross, dot, norm, normalize, scale, sub, V3};

/// One `[path.NAME]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathSpec {
    /// The camera (or stereo pair) the path moves.
    pub camera: String,
    /// Keyframes, in any order (sorted by frame when the path is built).
    #[serde(default)]
    pub keys: Vec<KeySpec>,
    /// How channels move between keys (default smooth).
    #[serde(default)]
    pub interpolation: Interpolation,
    /// A circle the position follows instead of position keys.
    pub orbit: Option<OrbitSpec>,
}

/// One keyframe; every field but `frame` is optional.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeySpec {
    /// The frame at which the key's values hold exactly (may be fractional).
    pub frame: f64,
    /// Camera position, dataset units.
    pub position: Option<[f64; 3]>,
    /// The point looked at, dataset units.
    pub focus: Option<[f64; 3]>,
    /// Up direction (any length; normalised).
    pub up: Option<[f64; 3]>,
    /// Planar image-plane width, height and depth.
    pub width: Option<[f64; 3]>,
    /// Horizontal field of view in degrees.
    pub fov: Option<f64>,
}

/// A path's `interpolation` key (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interpolation {
    /// `"linear"`: piecewise linear in frame.
    Linear,
    /// `"smooth"` (default): a C¹ cubic Hermite spline through the keys.
    #[default]
    Smooth,
}

/// A circle about an axis.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitSpec {
    /// A point on the axis; also the focus throughout.
    pub center: [f64; 3],
    /// The rotation axis (any length; normalised); also the camera's up
    /// unless keys set `up`.
    pub axis: [f64; 3],
    /// The camera position at `frames[0]`.
    pub start: [f64; 3],
    /// First and last frame of the orbit.
    pub frames: [f64; 2],
    /// Rotation from the first to the last frame, right-handed about `axis`.
    #[serde(default = "default_degrees")]
    pub degrees: f64,
}

fn default_degrees() -> f64 {
    360.0
}

/// What a path says about the camera at one frame: each channel is None when
/// no key sets it (then the camera's static value applies).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Camera position, dataset units.
    pub position: Option<V3>,
    /// The point looked at, dataset units.
    pub focus: Option<V3>,
    /// Unit length.
    pub up: Option<V3>,
    /// Planar image-plane width, height and depth, dataset units.
    pub width: Option<V3>,
    /// Field of view, degrees (perspective: horizontal).
    pub fov: Option<f64>,
}

/// A validated path, ready to evaluate at any frame.
#[derive(Debug, Clone)]
pub struct CameraPath {
    position: Option<Channel<3>>,
    focus: Option<Channel<3>>,
    up: Option<Channel<3>>,
    /// Logarithms of the widths.
    width: Option<Channel<3>>,
    /// Logarithm of the field of view.
    fov: Option<Channel<1>>,
    orbit: Option<Orbit>,
    range: (f64, f64),
}

impl CameraPath {
    /// Checks the spec and precomputes the splines.
    pub fn from_spec(spec: &PathSpec) -> anyhow::Result<Self> {
        let keys = &spec.keys;
        ensure!(!keys.is_empty() || spec.orbit.is_some(), "a path needs at least one key or an orbit");
        for (i, k) in keys.iter().enumerate() {
            ensure!(k.frame.is_finite(), "keys[{i}].frame must be finite (got {})", k.frame);
            if i > 0 && k.frame <= keys[i - 1].frame {
                bail!(
                    "keys[{i}].frame must be greater than keys[{}].frame (got {} after {})",
                    i - 1,
                    k.frame,
                    keys[i - 1].frame
                );
            }
            for (name, v) in [("position", k.position), ("focus", k.focus), ("up", k.up), ("width", k.width)] {
                if let Some(v) = v {
                    ensure!(v.iter().all(|x| x.is_finite()), "keys[{i}].{name} must be finite (got {v:?})");
                }
            }
            if let Some(w) = k.width {
                ensure!(w.iter().all(|&x| x > 0.0), "keys[{i}].width must be positive (got {w:?})");
            }
            if let Some(f) = k.fov {
                ensure!(f > 0.0 && f <= 360.0, "keys[{i}].fov must be in (0, 360] degrees (got {f})");
            }
            if let Some(u) = k.up {
                ensure!(norm(u) > 0.0, "keys[{i}].up must be non-zero (got {u:?})");
            }
            if spec.orbit.is_some() {
                for (name, set) in [("position", k.position.is_some()), ("focus", k.focus.is_some())] {
                    ensure!(
                        !set,
                        "keys[{i}].{name} conflicts with the orbit (the orbit sets position and focus; \
                         keys beside an orbit may set up, width and fov)"
                    );
                }
            }
        }
        let smooth = spec.interpolation == Interpolation::Smooth;
        let channel3 = |name: &str, get: &dyn Fn(&KeySpec) -> Option<V3>, map: &dyn Fn(V3) -> V3| {
            let pts: Vec<(usize, f64, V3, V3)> =
                keys.iter().enumerate().filter_map(|(i, k)| get(k).map(|v| (i, k.frame, map(v), v))).collect();
            Channel::build(name, &pts, smooth)
        };
        let position = channel3("position", &|k| k.position, &|v| v)?;
        let focus = channel3("focus", &|k| k.focus, &|v| v)?;
        // Unit up vectors, returned as such at the keys.
        let up = channel3("up", &|k| k.up.map(normalize), &|v| v)?;
        let width = channel3("width", &|k| k.width, &|v| v.map(f64::ln))?;
        let fov_pts: Vec<(usize, f64, [f64; 1], [f64; 1])> =
            keys.iter().enumerate().filter_map(|(i, k)| k.fov.map(|f| (i, k.frame, [f.ln()], [f]))).collect();
        let fov = Channel::build("fov", &fov_pts, smooth)?;
        if let Some(up) = &up {
            // Linear interpolation between unit vectors at an angle θ has norm
            // ≥ cos(θ/2); refusing θ ≥ 170° keeps it ≥ 0.087.
            let min_cos = 170f64.to_radians().cos();
            for j in 1..up.values.len() {
                if dot(up.values[j - 1], up.values[j]) <= min_cos {
                    bail!(
                        "keys[{}].up is (nearly) opposite to keys[{}].up, the previous key that sets up; \
                         the roll direction is ambiguous: add a key in between",
                        up.index[j],
                        up.index[j - 1]
                    );
                }
            }
        }
        let orbit = spec.orbit.as_ref().map(Orbit::new).transpose()?;
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for f in keys.iter().map(|k| k.frame).chain(orbit.iter().flat_map(|o| o.frames)) {
            lo = lo.min(f);
            hi = hi.max(f);
        }
        Ok(CameraPath { position, focus, up, width, fov, orbit, range: (lo, hi) })
    }

    /// The camera's pose at `frame` (any value; ends hold outside the keys).
    pub fn at(&self, frame: f64) -> Pose {
        let up = self.up.as_ref().map(|c| c.eval_unit(frame));
        let (position, focus, up) = match &self.orbit {
            Some(o) => (Some(o.at(frame)), Some(o.center), up.or(Some(o.axis))),
            None => (self.position.as_ref().map(|c| c.eval(frame)), self.focus.as_ref().map(|c| c.eval(frame)), up),
        };
        Pose {
            position,
            focus,
            up,
            width: self.width.as_ref().map(|c| c.eval_exp(frame)),
            fov: self.fov.as_ref().map(|c| c.eval_exp(frame)[0]),
        }
    }

    /// First and last frame of the keys and the orbit.
    pub fn frame_range(&self) -> (f64, f64) {
        self.range
    }
}

/// One channel's keys in interpolation space (logarithms for width and fov)
/// with their Hermite tangents (d/dframe).
#[derive(Debug, Clone)]
struct Channel<const N: usize> {
    frames: Vec<f64>,
    values: Vec<[f64; N]>,
    /// What `eval` returns at exactly a key's frame (the key's own value).
    exact: Vec<[f64; N]>,
    /// Spec key indices, for error messages.
    index: Vec<usize>,
    /// Empty for linear interpolation.
    tangents: Vec<[f64; N]>,
}

impl<const N: usize> Channel<N> {
    /// `pts`: (key index, frame, value in interpolation space, exact value),
    /// frames strictly increasing.
    fn build(name: &str, pts: &[(usize, f64, [f64; N], [f64; N])], smooth: bool) -> anyhow::Result<Option<Self>> {
        if pts.is_empty() {
            return Ok(None);
        }
        let frames: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let values: Vec<[f64; N]> = pts.iter().map(|p| p.2).collect();
        let n = pts.len();
        // Chord velocities; too-large values could overflow here.
        let chords: Vec<[f64; N]> =
            (0..n - 1).map(|i| scale(sub(values[i + 1], values[i]), 1.0 / (frames[i + 1] - frames[i]))).collect();
        for (i, c) in chords.iter().enumerate() {
            ensure!(
                c.iter().all(|x| x.is_finite()),
                "keys[{}].{name} is too far from keys[{}].{name} to interpolate",
                pts[i + 1].0,
                pts[i].0
            );
        }
        let tangents = if smooth && n >= 2 { hermite_tangents(&frames, &values, &chords) } else { Vec::new() };
        Ok(Some(Channel {
            frames,
            values,
            exact: pts.iter().map(|p| p.3).collect(),
            index: pts.iter().map(|p| p.0).collect(),
            tangents,
        }))
    }

    /// The segment containing `frame`, or the key value when `frame` is at
    /// or outside a key (NaN counts as before the first key).
    fn locate(&self, frame: f64) -> Result<(usize, f64), [f64; N]> {
        let n = self.frames.len();
        if frame.is_nan() || frame <= self.frames[0] {
            return Err(self.exact[0]);
        }
        if frame >= self.frames[n - 1] {
            return Err(self.exact[n - 1]);
        }
        // frames[0] < frame < frames[n-1], so 1 <= j <= n-1.
        let i = self.frames.partition_point(|&f| f <= frame) - 1;
        if self.frames[i] == frame {
            return Err(self.exact[i]);
        }
        Ok((i, (frame - self.frames[i]) / (self.frames[i + 1] - self.frames[i])))
    }

    fn linear(&self, i: usize, s: f64) -> [f64; N] {
        add(self.values[i], scale(sub(self.values[i + 1], self.values[i]), s))
    }

    /// Interpolated value in interpolation space at segment `i`, parameter `s`.
    fn interp(&self, i: usize, s: f64) -> [f64; N] {
        if self.tangents.is_empty() {
            return self.linear(i, s);
        }
        // Cubic Hermite as p0 + sΔ + s(1−s)((1−s)a − s b), with a = h·m0 − Δ
        // and b = h·m1 − Δ: exactly linear when the tangents match the chord.
        let h = self.frames[i + 1] - self.frames[i];
        let d = sub(self.values[i + 1], self.values[i]);
        let a = sub(scale(self.tangents[i], h), d);
        let b = sub(scale(self.tangents[i + 1], h), d);
        let bend = scale(sub(scale(a, 1.0 - s), scale(b, s)), s * (1.0 - s));
        add(add(self.values[i], scale(d, s)), bend)
    }

    fn eval(&self, frame: f64) -> [f64; N] {
        match self.locate(frame) {
            Ok((i, s)) => self.interp(i, s),
            Err(v) => v,
        }
    }

    fn eval_exp(&self, frame: f64) -> [f64; N] {
        match self.locate(frame) {
            Ok((i, s)) => self.interp(i, s).map(f64::exp),
            Err(v) => v,
        }
    }
}

impl Channel<3> {
    /// A unit vector; falls back to the normalised linear interpolation
    /// (never shorter than cos 85°, see `from_spec`) if the spline passes
    /// near zero.
    fn eval_unit(&self, frame: f64) -> V3 {
        match self.locate(frame) {
            Ok((i, s)) => {
                let v = self.interp(i, s);
                let len = norm(v);
                if len > 1e-3 && len.is_finite() {
                    scale(v, 1.0 / len)
                } else {
                    normalize(self.linear(i, s))
                }
            }
            Err(v) => v,
        }
    }
}

/// Tangents (d/dframe) at each key; see the module docs. `chords[i]` is the
/// velocity from key i to key i + 1; needs at least two keys.
fn hermite_tangents<const N: usize>(frames: &[f64], values: &[[f64; N]], chords: &[[f64; N]]) -> Vec<[f64; N]> {
    let n = values.len();
    if n == 2 {
        return vec![chords[0]; 2];
    }
    let mut m = vec![[0.0; N]; n];
    for i in 1..n - 1 {
        let (d0, d1) = (sub(values[i], values[i - 1]), sub(values[i + 1], values[i]));
        let (l0, l1) = (norm(d0), norm(d1));
        if l0 == 0.0 || l1 == 0.0 {
            continue; // a hold next to this key: stay still at it
        }
        // Centripetal Catmull–Rom tangent direction: ∝ √(l0·l1)(ê0 + ê1).
        let b = add(scale(d0, 1.0 / l0), scale(d1, 1.0 / l1));
        let lb = norm(b);
        if lb <= 1e-12 {
            continue; // a reversal
        }
        let dir = scale(b, 1.0 / lb);
        let (h0, h1) = (frames[i] - frames[i - 1], frames[i + 1] - frames[i]);
        // Derivative at key i of the parabola through keys i−1, i, i+1.
        let bessel = scale(add(scale(chords[i - 1], h1), scale(chords[i], h0)), 1.0 / (h0 + h1));
        let cap = 3.0 * norm(chords[i - 1]).min(norm(chords[i]));
        let speed = dot(bessel, dir).clamp(0.0, cap);
        m[i] = scale(dir, speed);
    }
    // Natural ends: zero second derivative at the first and last key.
    m[0] = scale(sub(scale(chords[0], 3.0), m[1]), 0.5);
    m[n - 1] = scale(sub(scale(chords[n - 2], 3.0), m[n - 2]), 0.5);
    m
}

/// A validated orbit.
#[derive(Debug, Clone)]
struct Orbit {
    center: V3,
    /// Unit axis.
    axis: V3,
    start: V3,
    /// `start − center`.
    arm: V3,
    frames: [f64; 2],
    radians: f64,
}

impl Orbit {
    fn new(o: &OrbitSpec) -> anyhow::Result<Orbit> {
        for (name, v) in [("center", o.center), ("axis", o.axis), ("start", o.start)] {
            ensure!(v.iter().all(|x| x.is_finite()), "orbit.{name} must be finite (got {v:?})");
        }
        ensure!(norm(o.axis) > 0.0, "orbit.axis must be non-zero");
        let [f0, f1] = o.frames;
        ensure!(f0.is_finite() && f1.is_finite(), "orbit.frames must be finite (got {:?})", o.frames);
        ensure!(f1 > f0, "orbit.frames must be increasing (got {:?})", o.frames);
        ensure!(o.degrees.is_finite(), "orbit.degrees must be finite (got {})", o.degrees);
        let axis = normalize(o.axis);
        let arm = sub(o.start, o.center);
        ensure!(arm.iter().all(|x| x.is_finite()), "orbit.start is too far from orbit.center");
        let radius = norm(cross(axis, arm));
        ensure!(
            radius > 1e-12 * norm(arm).max(f64::MIN_POSITIVE),
            "orbit.start {:?} lies on the axis through orbit.center; the orbit has no radius",
            o.start
        );
        Ok(Orbit { center: o.center, axis, start: o.start, arm, frames: o.frames, radians: o.degrees.to_radians() })
    }

    fn at(&self, frame: f64) -> V3 {
        let [f0, f1] = self.frames;
        if frame.is_nan() || frame <= f0 {
            return self.start;
        }
        let s = ((frame - f0) / (f1 - f0)).min(1.0);
        let (sin, cos) = (self.radians * s).sin_cos();
        // Rodrigues: v cosθ + (k × v) sinθ + k (k·v)(1 − cosθ).
        let (k, v) = (self.axis, self.arm);
        let rotated = add(add(scale(v, cos), scale(cross(k, v), sin)), scale(k, dot(k, v) * (1.0 - cos)));
        add(self.center, rotated)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(frame: f64) -> KeySpec {
        KeySpec { frame, position: None, focus: None, up: None, width: None, fov: None }
    }

    fn spec(keys: Vec<KeySpec>, interpolation: Interpolation) -> PathSpec {
        PathSpec { camera: "main".into(), keys, interpolation, orbit: None }
    }

    #[test]
    fn hermite_form_is_exactly_linear_for_chord_tangents() {
        let keys = vec![
            KeySpec { position: Some([0.0, 0.0, 0.0]), ..key(0.0) },
            KeySpec { position: Some([1.0, 2.0, 3.0]), ..key(10.0) },
        ];
        let p = CameraPath::from_spec(&spec(keys, Interpolation::Smooth)).unwrap();
        for f in [0.5, 2.5, 5.0, 7.25] {
            let x = p.at(f).position.unwrap();
            let want = [f / 10.0, 2.0 * f / 10.0, 3.0 * f / 10.0];
            for a in 0..3 {
                assert!((x[a] - want[a]).abs() <= 1e-15, "{x:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn one_dimensional_smooth_channel_is_monotone_and_holds_still() {
        // fov rises, holds, then falls: no overshoot past any key, and the
        // hold between frames 10 and 20 is exactly still.
        let fovs = [(0.0, 30.0), (5.0, 60.0), (10.0, 61.0), (20.0, 61.0), (21.0, 20.0)];
        let keys = fovs.iter().map(|&(f, v)| KeySpec { fov: Some(v), ..key(f) }).collect();
        let p = CameraPath::from_spec(&spec(keys, Interpolation::Smooth)).unwrap();
        let mut prev = 30.0;
        for i in 0..=2100 {
            let f = i as f64 * 0.01;
            let v = p.at(f).fov.unwrap();
            assert!((20.0..=61.0 + 1e-12).contains(&v), "fov {v} at {f}");
            if f <= 10.0 {
                assert!(v >= prev - 1e-12, "not monotone at {f}");
            }
            if (10.0..=20.0).contains(&f) {
                assert!((v - 61.0).abs() < 1e-12, "hold moved: {v} at {f}");
            }
            prev = v;
        }
    }

    #[test]
    fn constant_velocity_is_reproduced_with_uneven_keys() {
        let frames = [0.0, 1.0, 7.0, 8.5, 30.0];
        let keys = frames.iter().map(|&f| KeySpec { position: Some([2.0 * f, -f, 0.5]), ..key(f) }).collect();
        let p = CameraPath::from_spec(&spec(keys, Interpolation::Smooth)).unwrap();
        for i in 0..300 {
            let f = i as f64 * 0.1;
            let x = p.at(f).position.unwrap();
            assert!((x[0] - 2.0 * f).abs() < 1e-12 && (x[1] + f).abs() < 1e-12, "{x:?} at {f}");
        }
    }

    #[test]
    fn odd_frames_do_not_panic() {
        let keys = vec![
            KeySpec { position: Some([0.0; 3]), up: Some([0.0, 1.0, 0.0]), ..key(1.0) },
            KeySpec { position: Some([1.0; 3]), up: Some([1.0, 0.0, 0.0]), width: Some([1.0; 3]), ..key(2.0) },
            KeySpec { position: Some([0.0; 3]), up: Some([0.0, 0.0, 1.0]), ..key(3.0) },
        ];
        for interp in [Interpolation::Linear, Interpolation::Smooth] {
            let p = CameraPath::from_spec(&spec(keys.clone(), interp)).unwrap();
            for f in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1e300, 1e300, 1.5, 2.0, 2.0000001] {
                let pose = p.at(f);
                assert!(pose.position.is_some() && pose.width == Some([1.0; 3]) && pose.fov.is_none());
                assert!((norm(pose.up.unwrap()) - 1.0).abs() < 1e-12);
            }
            assert_eq!(p.at(f64::NAN).position, Some([0.0; 3]));
            assert_eq!(p.frame_range(), (1.0, 3.0));
        }
    }

    #[test]
    fn up_keys_must_not_reverse() {
        let keys = vec![
            KeySpec { up: Some([0.0, 1.0, 0.0]), ..key(1.0) },
            KeySpec { width: Some([1.0; 3]), ..key(2.0) },
            KeySpec { up: Some([0.0, -2.0, 0.0]), ..key(3.0) },
        ];
        let e = CameraPath::from_spec(&spec(keys, Interpolation::Smooth)).unwrap_err().to_string();
        assert!(e.contains("keys[2].up") && e.contains("keys[0].up"), "{e}");
    }
}
