//! UsdGeomCamera prims → our lenses.
//!
//! openusd has no schema fallbacks, so an unauthored attribute takes
//! UsdGeomCamera's documented default here (focalLength 50,
//! horizontalAperture 20.955, verticalAperture 15.2908, offsets 0,
//! clippingRange (1, 1e6), projection perspective). The transform is the
//! prim's local-to-world matrix (`usd::xform`); the camera looks down its
//! −Z with +Y up, which is also our perspective convention, so a
//! perspective camera maps one to one. An orthographic camera becomes our
//! planar lens: its window is `aperture / 10` scene units wide (USD's
//! aperture unit), shifted by the offsets, and its rays run over the
//! clipping range.
//!
//! Units: positions, clipping distances and orthographic widths are
//! multiplied by `k`, the dataset units per stage unit (docs/usd.md).
//!
//! amrcast's lenses that UsdGeomCamera has no projection for are namespaced
//! attributes of the Camera (docs/usd.md, "Fisheye and equirect"):
//! `amrcast:lens` = `"fisheye"` | `"equirect"` (then the UsdGeomCamera lens
//! attributes are a stand-in for DCCs and are not read), `amrcast:fov`
//! (fisheye, degrees across the circle, default 180), and for the eyes of
//! an omni-directional stereo pair `amrcast:interocular` (stage units; the
//! eye's side is its `stereoRole`) and `amrcast:pole_attenuation`
//! (default 1). Any other `amrcast:` attribute on a Camera is an error.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context};
use openusd::{sdf, usd};

use super::xform;
use crate::camera::{Camera, ConformPolicy, Equirect, Fisheye, Frame, Lens, Ods, Perspective, Planar};
use crate::geom;
use crate::geom::M4;

/// UsdGeomCamera's fallback values (`float` attributes, so the apertures
/// are the `float` nearest the documented decimals, as pxr reads them).
pub(crate) const FOCAL_LENGTH: f64 = 50.0;
pub(crate) const HORIZONTAL_APERTURE: f64 = 20.955f32 as f64;
pub(crate) const VERTICAL_APERTURE: f64 = 15.2908f32 as f64;
pub(crate) const CLIPPING_RANGE: [f64; 2] = [1.0, 1e6];
/// Stage fallbacks: UsdGeom's metersPerUnit (centimetres) and USD's time
/// codes per second.
pub(crate) const STAGE_METERS_PER_UNIT: f64 = 0.01;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Projection {
    Perspective,
    Orthographic,
}

/// `amrcast:*` attributes a Camera may carry.
pub(crate) const AMRCAST_CAMERA_ATTRIBUTES: [&str; 4] =
    ["amrcast:lens", "amrcast:fov", "amrcast:interocular", "amrcast:pole_attenuation"];

/// A lens UsdGeomCamera has no projection for (`amrcast:lens`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum AmrcastLens {
    /// Field of view across the dome's circle, degrees (`amrcast:fov`).
    Fisheye {
        fov: f64,
    },
    Equirect,
}

/// An omni-directional stereo eye (`amrcast:interocular` on a Camera whose
/// stereoRole is left or right).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct OdsEye {
    /// The eyes' distance, stage units.
    pub interocular: f64,
    /// −1 for the left eye, +1 for the right.
    pub side: f64,
    pub pole_attenuation: f64,
}

/// A UsdGeomCamera evaluated at one time code, in stage units.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CameraSample {
    /// Local-to-world (row vectors, translation in the last row).
    pub to_world: M4,
    pub projection: Projection,
    pub focal_length: f64,
    pub aperture: [f64; 2],
    pub aperture_offset: [f64; 2],
    pub clipping_range: [f64; 2],
    /// `amrcast:lens` (then the values above are a DCC's stand-in).
    pub amrcast: Option<AmrcastLens>,
    pub ods: Option<OdsEye>,
}

/// Stage metadata the mapping needs.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StageInfo {
    pub meters_per_unit: f64,
    pub up_axis: String,
    pub time_codes_per_second: f64,
    pub start_time_code: f64,
    pub end_time_code: f64,
    pub has_time_range: bool,
}

/// The files of the layer stack `file` opens: the layer and the layers it
/// sublayers (session layers and anonymous ones left out).
pub(crate) fn layer_stack(file: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let f = UsdFile::open(file)?;
    Ok(f.stage.layer_stack().into_iter().map(PathBuf::from).filter(|p| p.is_file()).collect())
}

/// An opened stage (openusd stages are not `Send`: open one where it is
/// used).
pub(crate) struct UsdFile {
    pub file: PathBuf,
    pub(crate) stage: usd::Stage,
}

impl UsdFile {
    pub fn open(file: &Path) -> anyhow::Result<UsdFile> {
        if !file.is_file() {
            bail!("USD layer {} does not exist", file.display());
        }
        let name = file.to_str().ok_or_else(|| anyhow!("USD path {} is not UTF-8", file.display()))?;
        let stage = usd::Stage::open(name).with_context(|| format!("cannot open USD layer {}", file.display()))?;
        if let Some(e) = stage.composition_errors().first() {
            bail!("USD layer {}: composition error: {e}", file.display());
        }
        Ok(UsdFile { file: file.to_path_buf(), stage })
    }

    pub fn info(&self) -> anyhow::Result<StageInfo> {
        let s = &self.stage;
        let meters_per_unit = match s.stage_metadata("metersPerUnit")? {
            None => STAGE_METERS_PER_UNIT,
            Some(v) => xform::scalar(&v)
                .filter(|m| m.is_finite() && *m > 0.0)
                .ok_or_else(|| anyhow!("{}: metersPerUnit = {v:?}; expected a positive number", self.file.display()))?,
        };
        let up_axis = match s.stage_metadata("upAxis")? {
            None => "Y".to_string(),
            Some(sdf::Value::Token(t)) => t.as_str().to_string(),
            Some(sdf::Value::String(t)) => t,
            Some(v) => bail!("{}: upAxis = {v:?}; expected \"Y\" or \"Z\"", self.file.display()),
        };
        if up_axis != "Y" && up_axis != "Z" {
            bail!("{}: upAxis = \"{up_axis}\"; USD allows \"Y\" or \"Z\"", self.file.display());
        }
        let tcps = s.time_codes_per_second();
        if !(tcps.is_finite() && tcps > 0.0) {
            bail!("{}: timeCodesPerSecond = {tcps}; expected a positive number", self.file.display());
        }
        Ok(StageInfo {
            meters_per_unit,
            up_axis,
            time_codes_per_second: tcps,
            start_time_code: s.start_time_code(),
            end_time_code: s.end_time_code(),
            has_time_range: s.has_authored_time_code_range(),
        })
    }

    /// The camera prim at `prim`, checked to exist and be a Camera.
    pub fn camera(&self, prim: &str) -> anyhow::Result<UsdCamera<'_>> {
        let path = sdf::Path::new(prim)
            .ok()
            .filter(|p| p.as_str().starts_with('/'))
            .ok_or_else(|| anyhow!("prim = \"{prim}\" is not an absolute prim path such as \"/World/Cam\""))?;
        let handle = self.stage.prim(path.clone());
        if !handle.is_valid()? {
            bail!("{}: no prim {prim}{}", self.file.display(), self.list_cameras_hint());
        }
        match handle.type_name()? {
            Some(t) if t.as_str() == "Camera" => {}
            other => bail!(
                "{}: prim {prim} is a {}, not a Camera{}",
                self.file.display(),
                other.map_or("typeless prim".to_string(), |t| format!("\"{}\"", t.as_str())),
                self.list_cameras_hint()
            ),
        }
        Ok(UsdCamera { file: self, path })
    }

    /// Every Camera prim on the stage, in traversal order.
    pub fn cameras(&self) -> anyhow::Result<Vec<String>> {
        let mut out = Vec::new();
        let mut stack: Vec<usd::Prim> = self
            .stage
            .root_prims()?
            .into_iter()
            .rev()
            .map(|n| self.stage.prim(format!("/{}", n.as_str()).as_str()))
            .collect();
        while let Some(p) = stack.pop() {
            if p.type_name()?.is_some_and(|t| t.as_str() == "Camera") {
                out.push(p.path().as_str().to_string());
            }
            let mut kids = p.children()?;
            kids.reverse();
            stack.extend(kids);
        }
        Ok(out)
    }

    fn list_cameras_hint(&self) -> String {
        match self.cameras() {
            Ok(c) if !c.is_empty() => format!(" (cameras in the layer: {})", c.join(", ")),
            Ok(_) => " (the layer has no Camera prims)".into(),
            Err(_) => String::new(),
        }
    }
}

pub(crate) struct UsdCamera<'a> {
    file: &'a UsdFile,
    path: sdf::Path,
}

impl UsdCamera<'_> {
    pub fn path(&self) -> &str {
        self.path.as_str()
    }

    fn value(&self, name: &str, time: Option<f64>) -> anyhow::Result<Option<sdf::Value>> {
        let path = self.path.append_property(name)?;
        match time {
            Some(t) => xform::value_at(&self.file.stage, &path, t),
            None => self.file.stage.attribute(path).get::<sdf::Value>(),
        }
    }

    fn token(&self, name: &str) -> anyhow::Result<Option<String>> {
        Ok(match self.value(name, None)? {
            None => None,
            Some(sdf::Value::Token(t)) => Some(t.as_str().to_string()),
            Some(sdf::Value::String(s)) => Some(s),
            Some(v) => bail!("{}: {}.{name} = {v:?}; expected a token", self.file.file.display(), self.path()),
        })
    }

    fn number(&self, name: &str, time: f64, default: f64) -> anyhow::Result<f64> {
        match self.value(name, Some(time))? {
            None => Ok(default),
            Some(v) => xform::scalar(&v).filter(|x| x.is_finite()).ok_or_else(|| {
                anyhow!("{}: {}.{name} = {v:?}; expected a finite number", self.file.file.display(), self.path())
            }),
        }
    }

    /// `stereoRole` ("mono" when unauthored).
    pub fn stereo_role(&self) -> anyhow::Result<String> {
        Ok(self.token("stereoRole")?.unwrap_or_else(|| "mono".into()))
    }

    /// `LAYER: prim P, attribute NAME`, the layer being the one that
    /// authors the attribute's strongest opinion.
    pub fn at_attr(&self, name: &str) -> String {
        let layer = self
            .path
            .append_property(name)
            .ok()
            .and_then(|p| self.file.stage.attribute(p).property_stack().ok())
            .and_then(|s| s.into_iter().next().map(|(l, _)| l))
            .unwrap_or_else(|| self.file.file.display().to_string());
        format!("{layer}: prim {}, attribute {name}", self.path())
    }

    /// An `amrcast:` number at `time`, checked by `ok`.
    fn amrcast_number(
        &self,
        name: &str,
        time: f64,
        ok: fn(f64) -> bool,
        expected: &str,
    ) -> anyhow::Result<Option<f64>> {
        match self.value(name, Some(time))? {
            None => Ok(None),
            Some(v) => match xform::scalar(&v) {
                Some(x) if x.is_finite() && ok(x) => Ok(Some(x)),
                _ => bail!("{}: {v:?}; expected {expected}", self.at_attr(name)),
            },
        }
    }

    /// The `amrcast:` attributes (docs/usd.md): the lens UsdGeomCamera
    /// cannot describe and the ODS eye, checked; an unknown one is an error.
    fn amrcast(&self, time: f64) -> anyhow::Result<(Option<AmrcastLens>, Option<OdsEye>)> {
        let handle = self.file.stage.prim(self.path.clone());
        let names: Vec<String> = handle.property_names()?.into_iter().map(|t| t.as_str().to_string()).collect();
        for n in names.iter().filter(|n| n.starts_with("amrcast:")) {
            if !AMRCAST_CAMERA_ATTRIBUTES.contains(&n.as_str()) {
                bail!(
                    "{}: unknown amrcast attribute on a Camera (expected one of: {})",
                    self.at_attr(n),
                    AMRCAST_CAMERA_ATTRIBUTES.join(", ")
                );
            }
        }
        let has = |n: &str| names.iter().any(|x| x == n);
        let lens = match self.value("amrcast:lens", None)? {
            None => None,
            Some(sdf::Value::Token(t)) if t.as_str() == "fisheye" => Some("fisheye"),
            Some(sdf::Value::Token(t)) if t.as_str() == "equirect" => Some("equirect"),
            Some(v) => bail!(
                "{}: {v:?}; expected the token \"fisheye\" or \"equirect\" (perspective and orthographic lenses \
                 are UsdGeomCamera's projection)",
                self.at_attr("amrcast:lens")
            ),
        };
        let lens = match lens {
            None => {
                if let Some(n) =
                    ["amrcast:fov", "amrcast:interocular", "amrcast:pole_attenuation"].into_iter().find(|n| has(n))
                {
                    bail!(
                        "{}: applies to amrcast:lens = \"fisheye\" or \"equirect\", and this camera has no amrcast:lens",
                        self.at_attr(n)
                    );
                }
                return Ok((None, None));
            }
            Some("fisheye") => {
                let fov = self
                    .amrcast_number("amrcast:fov", time, |x| x > 0.0 && x <= 360.0, "degrees in (0, 360]")?
                    .unwrap_or(180.0);
                AmrcastLens::Fisheye { fov }
            }
            Some(_) => {
                if has("amrcast:fov") {
                    bail!("{}: applies to amrcast:lens = \"fisheye\", not \"equirect\"", self.at_attr("amrcast:fov"));
                }
                AmrcastLens::Equirect
            }
        };
        let interocular =
            self.amrcast_number("amrcast:interocular", time, |x| x >= 0.0, "a distance >= 0 (stage units)")?;
        let Some(interocular) = interocular else {
            if has("amrcast:pole_attenuation") {
                bail!(
                    "{}: applies to the eyes of an ODS pair (amrcast:interocular), and this camera has none",
                    self.at_attr("amrcast:pole_attenuation")
                );
            }
            return Ok((Some(lens), None));
        };
        let side = match self.stereo_role()?.as_str() {
            "left" => -1.0,
            "right" => 1.0,
            other => bail!(
                "{}: an ODS eye needs stereoRole = \"left\" or \"right\" (the side it is offset to), not \"{other}\"",
                self.at_attr("amrcast:interocular")
            ),
        };
        let pole_attenuation =
            self.amrcast_number("amrcast:pole_attenuation", time, |x| x >= 0.0, "a number >= 0")?.unwrap_or(1.0);
        Ok((Some(lens), Some(OdsEye { interocular, side, pole_attenuation })))
    }

    /// The camera at time code `time`.
    pub fn sample(&self, time: f64) -> anyhow::Result<CameraSample> {
        let f = self.file.file.display();
        let p = self.path();
        let projection = match self.token("projection")?.as_deref() {
            None | Some("perspective") => Projection::Perspective,
            Some("orthographic") => Projection::Orthographic,
            Some(other) => bail!("{f}: {p}.projection = \"{other}\"; expected perspective or orthographic"),
        };
        let clipping_range = match self.value("clippingRange", Some(time))? {
            None => CLIPPING_RANGE,
            Some(sdf::Value::Vec2f(v)) => [v.x as f64, v.y as f64],
            Some(sdf::Value::Vec2d(v)) => [v.x, v.y],
            Some(v) => bail!("{f}: {p}.clippingRange = {v:?}; expected float2 (near, far)"),
        };
        let to_world = xform::local_to_world(&self.file.stage, &self.path, time).with_context(|| format!("{f}"))?;
        let (amrcast, ods) = self.amrcast(time)?;
        Ok(CameraSample {
            to_world,
            projection,
            focal_length: self.number("focalLength", time, FOCAL_LENGTH)?,
            aperture: [
                self.number("horizontalAperture", time, HORIZONTAL_APERTURE)?,
                self.number("verticalAperture", time, VERTICAL_APERTURE)?,
            ],
            aperture_offset: [
                self.number("horizontalApertureOffset", time, 0.0)?,
                self.number("verticalApertureOffset", time, 0.0)?,
            ],
            clipping_range,
            amrcast,
            ods,
        })
    }
}

impl CameraSample {
    /// The camera at `resolution`, its apertures fitted by `policy`, `k`
    /// dataset units per stage unit.
    pub fn camera(&self, k: f64, resolution: [usize; 2], policy: ConformPolicy) -> anyhow::Result<Camera> {
        let [w, h] = resolution;
        let mut s = self.clone();
        if s.amrcast.is_none() {
            for (what, v) in [("horizontalAperture", s.aperture[0]), ("verticalAperture", s.aperture[1])] {
                if v.is_nan() || v <= 0.0 {
                    bail!("{what} = {v}; expected a positive number");
                }
            }
            s.aperture = policy.apply(s.aperture, w as f64 / h as f64);
        }
        if matches!(s.amrcast, Some(AmrcastLens::Fisheye { .. })) && w != h {
            bail!(
                "resolution = [{w}, {h}]; a fisheye dome master (amrcast:lens = \"fisheye\") is square (the dome's \
                 circle is inscribed in the frame): give equal width and height"
            );
        }
        let lens = s.lens(k)?;
        let ods = s.ods.map(|e| Ods {
            eye_offset: e.side * 0.5 * e.interocular * k,
            // The axis the eyes turn about, as for a StereoPair in a scene
            // file: an equirect's up, a dome's zenith.
            pole: match &lens {
                Lens::Fisheye(f) => f.frame.forward,
                Lens::Equirect(e) => e.frame.up,
                _ => unreachable!("an ODS eye has an amrcast lens"),
            },
            pole_power: e.pole_attenuation,
        });
        Ok(Camera { lens, resolution, ods })
    }

    /// Our lens for this camera, `k` dataset units per stage unit.
    pub fn lens(&self, k: f64) -> anyhow::Result<Lens> {
        let m = &self.to_world;
        let row = |r: usize| [m[r][0], m[r][1], m[r][2]];
        if m.iter().flatten().any(|v| !v.is_finite()) {
            bail!("the camera's world matrix is not finite");
        }
        // (A few ulps of slack: pxr's own inverses leave 1.0000000000000002.)
        let tol = 1e-12;
        if m[0][3].abs() > tol || m[1][3].abs() > tol || m[2][3].abs() > tol || (m[3][3] - 1.0).abs() > tol {
            bail!(
                "the camera's world matrix is projective (last column {:?}); expected an affine transform",
                [m[0][3], m[1][3], m[2][3], m[3][3]]
            );
        }
        // A non-uniform scale above a rotation shears the frame: pxr's
        // GfFrustum, Blender and this frame would each orthogonalise it
        // differently (tens of pixels apart), so it is refused. 1e-6 rad is
        // 0.004 px across an 8K frame.
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let (ra, rb) = (row(a), row(b));
            let cos = geom::dot(ra, rb) / (geom::norm(ra) * geom::norm(rb));
            if cos.abs() > 1e-6 {
                bail!(
                    "the camera's world matrix shears its frame (axes {} and {} meet at {:.4}°, not 90°; a non-uniform \
                     scale on a rotated parent does this); a camera's transform must be a rotation, a uniform or \
                     per-axis scale of the camera itself, and a translation",
                    ["X", "Y", "Z"][a],
                    ["X", "Y", "Z"][b],
                    cos.clamp(-1.0, 1.0).acos().to_degrees()
                );
            }
        }
        let position = geom::scale(row(3), k);
        // Scale in the transform does not change what a camera sees (GfFrustum
        // discards it too); the view is −Z and up is +Y of the camera frame.
        let frame = Frame::new(geom::scale(row(2), -1.0), row(1)).context("the camera's world matrix")?;
        if geom::dot(frame.right, row(0)) <= 0.0 {
            bail!("the camera's world matrix mirrors (negative determinant); a camera frame must be right-handed");
        }
        match self.amrcast {
            // The UsdGeomCamera lens attributes are the DCC's stand-in.
            Some(AmrcastLens::Fisheye { fov }) => {
                return Ok(Lens::Fisheye(Fisheye { position, frame, fov: fov.to_radians() }));
            }
            Some(AmrcastLens::Equirect) => return Ok(Lens::Equirect(Equirect { position, frame })),
            None => {}
        }
        let [near, far] = self.clipping_range;
        if !(near >= 0.0 && far > near) {
            bail!("clippingRange = ({near}, {far}); expected 0 <= near < far");
        }
        let [ha, va] = self.aperture;
        for (what, v) in [("horizontalAperture", ha), ("verticalAperture", va)] {
            if v.is_nan() || v <= 0.0 {
                bail!("{what} = {v}; expected a positive number");
            }
        }
        Ok(match self.projection {
            Projection::Perspective => {
                if self.focal_length.is_nan() || self.focal_length <= 0.0 {
                    bail!("focalLength = {}; expected a positive number", self.focal_length);
                }
                Lens::Perspective(Perspective {
                    position,
                    frame,
                    focal_length: self.focal_length,
                    aperture: self.aperture,
                    aperture_offset: self.aperture_offset,
                    clipping_range: [near * k, far * k],
                })
            }
            Projection::Orthographic => {
                // The window is aperture/10 stage units, centred at offset/10.
                let [ho, vo] = self.aperture_offset.map(|o| 0.1 * o * k);
                let mid = 0.5 * (near + far) * k;
                let focus = geom::add(
                    position,
                    geom::add(
                        geom::scale(frame.forward, mid),
                        geom::add(geom::scale(frame.right, ho), geom::scale(frame.up, vo)),
                    ),
                );
                Lens::Planar(Planar { focus, frame, width: [0.1 * ha * k, 0.1 * va * k, (far - near) * k] })
            }
        })
    }
}
