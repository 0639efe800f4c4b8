//! `amrcast export-usd`: a USD stage (usda text) holding the scene's volume,
//! cameras and render settings, which `amrcast render` renders as the
//! scene renders and Blender, usdview and Houdini open (docs/usd.md).
//!
//! ```text
//! /World                      (defaultPrim, Xform)
//!   /Volume                   Volume; xformOp:transform maps the .vdb's world to dataset positions;
//!                             amrcast:transfer:* = [transfer]; amrcast:preview (DCC preview JSON)
//!     /density                OpenVDBAsset filePath = @rel/path.vdb@, fieldName = "density", purpose guide
//!     /density_level1         … one per level grid the scene uses
//!   /Cameras
//!     /main                   Camera; xformOp:transform + lens attributes, time-sampled per frame
//!     /eyes/eyes_L, eyes_R    a StereoPair's eyes, stereoRole = "left" / "right"
//! /Render/Settings            RenderSettings (renderSettingsPrimPath); /Render/Products/outputN, /Render/Vars/*
//! ```
//!
//! Stage units are dataset units (`metersPerUnit` 1 unless asked; the
//! perspective lens values are scaled to read as millimetres), time codes
//! are frames (`timeCodesPerSecond` = the scene's fps). Cameras come from
//! [`Scene::shot`], so they are exactly what `render` renders; perspective
//! clipping is narrowed to the domain ([`finite_clipping`]). The text is
//! written here (a fixed text layout is simple to review and keeps float
//! formatting exact: every number is Rust's shortest round-trip
//! representation).

use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context};

use crate::atomic::TempTarget;
use crate::camera::{Camera, Lens};
use crate::geom;
use crate::scene::{Scene, Shot};
use crate::usd::timing::meters_per_length_unit;
use crate::vdbio;

/// The stage's `upAxis` metadata. Only a label for DCCs: positions are
/// written as they are, whichever axis is named.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UpAxis {
    /// `upAxis = "Y"` (default, USD's fallback).
    #[default]
    Y,
    /// `upAxis = "Z"`.
    Z,
}

/// What [`export_usd`] writes beyond the scene itself.
#[derive(Debug, Clone, Default)]
pub struct ExportOptions {
    /// Frames to write (default: every output's frames).
    pub frames: Option<(i64, i64)>,
    /// The stage's upAxis label.
    pub up_axis: UpAxis,
    /// The stage's metersPerUnit (default 1: one dataset unit shows as one
    /// metre in a DCC).
    pub meters_per_unit: Option<f64>,
}

/// What [`export_usd`] wrote, for the command's summary.
#[derive(Debug, Clone)]
pub struct ExportReport {
    /// Camera prim paths, e.g. `/World/Cameras/main`, `/World/Cameras/eyes/eyes_L`.
    pub cameras: Vec<String>,
    /// The `.vdb` grids the volume refers to (one OpenVDBAsset each).
    pub fields: Vec<String>,
    /// First and last frame (time code) written.
    pub frames: (i64, i64),
    /// Lenses UsdGeomCamera cannot describe (written as `amrcast:lens`, with
    /// a perspective stand-in for DCCs).
    pub warnings: Vec<String>,
}

/// What one exported Camera prim holds at one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct UsdCameraValues {
    /// Local-to-world, row vectors (USD's layout).
    pub transform: [[f64; 4]; 4],
    /// `projection = "orthographic"` (a planar camera) rather than
    /// perspective.
    pub orthographic: bool,
    /// `focalLength`, in the apertures' unit, times [`camera_values`]'
    /// `lens_scale` (perspective and stand-ins).
    pub focal_length: f64,
    /// `horizontalAperture`, `verticalAperture` (orthographic: the image
    /// plane's size in tenths of a stage unit, USD's convention; otherwise
    /// times `lens_scale`).
    pub aperture: [f64; 2],
    /// `horizontalApertureOffset`, `verticalApertureOffset` (times
    /// `lens_scale` unless orthographic).
    pub aperture_offset: [f64; 2],
    /// `clippingRange` `[near, far]` along the view axis, as the camera has
    /// it (`far` may be infinite; the writer narrows it to the domain with
    /// [`finite_clipping`]).
    pub clipping_range: [f64; 2],
    /// `fisheye` / `equirect` for lenses UsdGeomCamera has no projection for.
    pub amrcast_lens: Option<&'static str>,
    /// Fisheye: field of view across the circle, degrees.
    pub amrcast_fov: Option<f64>,
    /// ODS eyes: the distance between the eyes (the side is the eye's
    /// stereoRole) and the pole attenuation.
    pub interocular: Option<f64>,
    /// ODS eyes: the exponent of the baseline's cos(latitude) falloff.
    pub pole_attenuation: Option<f64>,
}

/// The stand-in frustum of a fisheye or equirect camera for DCCs that do
/// not read `amrcast:lens`: this many degrees across (a fisheye narrower
/// than this: its own field of view) about the view direction.
pub const STAND_IN_FOV: f64 = 90.0;

/// The UsdGeomCamera that shows what `cam` renders: exactly for perspective
/// and planar lenses; for fisheye and equirect the `amrcast:` attributes
/// say the lens and the UsdGeomCamera lens is a stand-in for DCCs (a
/// perspective frustum of [`STAND_IN_FOV`] about the view direction, with
/// the image's aspect ratio).
///
/// `lens_scale` multiplies the perspective focal length and apertures (a
/// ratio, so the frustum does not change): USD lens attributes are in
/// tenths of a stage unit, and `1 / (100 · metersPerUnit)` makes our
/// millimetre-like values read as millimetres in a DCC.
pub fn camera_values(cam: &Camera, lens_scale: f64) -> UsdCameraValues {
    let (mut pos, fr) = cam.pose();
    let back = geom::scale(fr.forward, -1.0);
    let mut v = UsdCameraValues {
        transform: [[0.0; 4]; 4],
        orthographic: false,
        focal_length: 50.0,
        aperture: [20.955, 20.955],
        aperture_offset: [0.0, 0.0],
        clipping_range: [0.0, f64::INFINITY],
        amrcast_lens: None,
        amrcast_fov: None,
        // The left eye's offset is −interocular/2, the right's +interocular/2
        // (doubling is exact, so the offset reads back bit for bit).
        interocular: cam.ods.map(|o| 2.0 * o.eye_offset.abs()),
        pole_attenuation: cam.ods.map(|o| o.pole_power),
    };
    let [w, h] = cam.resolution;
    let stand_in = |v: &mut UsdCameraValues, degrees: f64| {
        v.aperture = [20.955, 20.955 * h as f64 / w as f64];
        v.focal_length = 0.5 * v.aperture[0] / (0.5 * degrees.to_radians()).tan();
    };
    match &cam.lens {
        Lens::Perspective(p) => {
            v.focal_length = p.focal_length;
            v.aperture = p.aperture;
            v.aperture_offset = p.aperture_offset;
            v.clipping_range = p.clipping_range;
        }
        Lens::Planar(p) => {
            // The camera sits on the near face of the ray slab, as in the
            // EXR worldToCamera; the window is width/height (aperture unit
            // = 1/10 scene unit).
            pos = geom::sub(p.focus, geom::scale(fr.forward, 0.5 * p.width[2]));
            v.orthographic = true;
            v.aperture = [10.0 * p.width[0], 10.0 * p.width[1]];
            v.clipping_range = [0.0, p.width[2]];
        }
        Lens::Fisheye(f) => {
            v.amrcast_lens = Some("fisheye");
            v.amrcast_fov = Some(f.fov.to_degrees());
            stand_in(&mut v, f.fov.to_degrees().min(STAND_IN_FOV));
        }
        Lens::Equirect(_) => {
            v.amrcast_lens = Some("equirect");
            stand_in(&mut v, STAND_IN_FOV);
        }
    }
    if !v.orthographic {
        v.focal_length *= lens_scale;
        v.aperture = v.aperture.map(|a| a * lens_scale);
        v.aperture_offset = v.aperture_offset.map(|a| a * lens_scale);
    }
    for (r, row) in [fr.right, fr.up, back, pos].into_iter().enumerate() {
        v.transform[r][..3].copy_from_slice(&row);
    }
    v.transform[3][3] = 1.0;
    v
}

/// `name` as a USD prim name (identifier characters only).
pub fn prim_name(name: &str) -> String {
    let mut s: String = name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if s.is_empty() || s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

/// The frames `export-usd` writes: every output's, or `opts.frames`.
pub fn frame_range(scene: &Scene, opts: &ExportOptions) -> anyhow::Result<(i64, i64)> {
    if let Some(r) = opts.frames {
        return Ok(r);
    }
    let mut range: Option<(i64, i64)> = None;
    for i in 0..scene.file.output.len() {
        let f = scene.output_frames(i)?;
        if let (Some(&a), Some(&b)) = (f.first(), f.last()) {
            range = Some(range.map_or((a, b), |(x, y)| (x.min(a), y.max(b))));
        }
    }
    Ok(range.unwrap_or((1, 1)))
}

/// `target` relative to directory `from` (both made absolute first).
fn relative(target: &Path, from: &Path) -> anyhow::Result<PathBuf> {
    let t = target.canonicalize().with_context(|| format!("cannot resolve {}", target.display()))?;
    let f = from.canonicalize().with_context(|| format!("cannot resolve {}", from.display()))?;
    let (tc, fc): (Vec<Component>, Vec<Component>) = (t.components().collect(), f.components().collect());
    let common = tc.iter().zip(&fc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..fc.len() {
        out.push("..");
    }
    for c in &tc[common..] {
        out.push(c);
    }
    Ok(out)
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else if v > 0.0 {
        "inf".into()
    } else if v < 0.0 {
        "-inf".into()
    } else {
        "nan".into()
    }
}

fn matrix(m: &[[f64; 4]; 4]) -> String {
    let rows: Vec<String> = m.iter().map(|r| format!("({})", r.map(num).join(", "))).collect();
    format!("( {} )", rows.join(", "))
}

/// An attribute: a default when constant over the frames, else timeSamples.
fn attribute(out: &mut String, indent: &str, decl: &str, frames: &[i64], values: &[String]) {
    if values.windows(2).all(|w| w[0] == w[1]) {
        let _ = writeln!(out, "{indent}{decl} = {}", values[0]);
    } else {
        let _ = writeln!(out, "{indent}{decl}.timeSamples = {{");
        for (f, v) in frames.iter().zip(values) {
            let _ = writeln!(out, "{indent}    {f}: {v},");
        }
        let _ = writeln!(out, "{indent}}}");
    }
}

fn usda_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// The clipping range written for a perspective camera: the lens' own
/// range narrowed to the domain's extent along the view axis over all the
/// exported frames (DCCs render nothing with an infinite far plane). The
/// near plane is half the nearest corner's depth (the lens' near when the
/// camera is inside or beside the domain), the far plane 1 % beyond the
/// farthest corner, so every ray segment through the domain is unchanged.
pub fn finite_clipping(values: &[UsdCameraValues], (lo, hi): ([f64; 3], [f64; 3])) -> [f64; 2] {
    let lens = values[0].clipping_range;
    let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        let t = &v.transform;
        for i in 0..8 {
            let c = [0, 1, 2].map(|a| if i >> a & 1 == 1 { hi[a] } else { lo[a] });
            // Depth along the view axis (−Z of the camera frame).
            let z: f64 = (0..3).map(|a| (c[a] - t[3][a]) * -t[2][a]).sum();
            zmin = zmin.min(z);
            zmax = zmax.max(z);
        }
    }
    let diag = geom::norm(geom::sub(hi, lo));
    let near = if zmin > 0.0 { lens[0].max(0.5 * zmin) } else { lens[0] };
    // A domain diagonal beyond the farthest corner: Cycles pads a volume's
    // bounds, and a far plane at the corner itself cut the rays short there
    // (a head-on view of a full domain rendered black in Blender).
    let far = lens[1].min(if zmax > 0.0 { zmax + diag } else { diag });
    if far > near && far.is_finite() {
        [near, far]
    } else if lens[1].is_finite() {
        lens
    } else {
        [lens[0], lens[0] + diag.max(1.0)]
    }
}

fn camera_prim(
    out: &mut String,
    indent: &str,
    name: &str,
    role: Option<&str>,
    frames: &[i64],
    values: &[UsdCameraValues],
) {
    let i = indent;
    let _ = writeln!(out, "{i}def Camera {}\n{i}{{", usda_string(name));
    let col = |f: &dyn Fn(&UsdCameraValues) -> String| values.iter().map(f).collect::<Vec<_>>();
    let v0 = &values[0];
    let _ = writeln!(
        out,
        "{i}    uniform token projection = \"{}\"",
        if v0.orthographic { "orthographic" } else { "perspective" }
    );
    if let Some(role) = role {
        let _ = writeln!(out, "{i}    uniform token stereoRole = \"{role}\"");
    }
    let ii = format!("{i}    ");
    attribute(out, &ii, "float focalLength", frames, &col(&|v| num(v.focal_length)));
    attribute(out, &ii, "float horizontalAperture", frames, &col(&|v| num(v.aperture[0])));
    attribute(out, &ii, "float verticalAperture", frames, &col(&|v| num(v.aperture[1])));
    attribute(out, &ii, "float horizontalApertureOffset", frames, &col(&|v| num(v.aperture_offset[0])));
    attribute(out, &ii, "float verticalApertureOffset", frames, &col(&|v| num(v.aperture_offset[1])));
    attribute(
        out,
        &ii,
        "float2 clippingRange",
        frames,
        &col(&|v| format!("({}, {})", num(v.clipping_range[0]), num(v.clipping_range[1]))),
    );
    if let Some(lens) = v0.amrcast_lens {
        let _ = writeln!(out, "{ii}custom uniform token amrcast:lens = \"{lens}\"");
    }
    if v0.amrcast_fov.is_some() {
        attribute(out, &ii, "custom double amrcast:fov", frames, &col(&|v| num(v.amrcast_fov.unwrap_or(0.0))));
    }
    if v0.interocular.is_some() {
        attribute(out, &ii, "custom double amrcast:interocular", frames, &col(&|v| num(v.interocular.unwrap_or(0.0))));
        attribute(
            out,
            &ii,
            "custom double amrcast:pole_attenuation",
            frames,
            &col(&|v| num(v.pole_attenuation.unwrap_or(1.0))),
        );
    }
    attribute(out, &ii, "matrix4d xformOp:transform", frames, &col(&|v| matrix(&v.transform)));
    let _ = writeln!(out, "{ii}uniform token[] xformOpOrder = [\"xformOp:transform\"]\n{i}}}\n");
}

fn array(v: impl IntoIterator<Item = String>) -> String {
    format!("[{}]", v.into_iter().collect::<Vec<_>>().join(", "))
}

fn tuple3(v: &[f64; 3]) -> String {
    format!("({}, {}, {})", num(v[0]), num(v[1]), num(v[2]))
}

/// serde's name of an enum value (`"log"`, `"emission-only"`, …).
fn serde_token<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        other => format!("{other:?}"),
    }
}

/// `[transfer]` as `amrcast:transfer:*` attributes of the Volume (the keys
/// of the table; tables in arrays become parallel arrays; docs/usd.md).
fn transfer_attributes(out: &mut String, i: &str, t: &crate::transfer::TransferSpec) {
    let a = "custom uniform";
    let _ = writeln!(out, "{i}{a} token amrcast:transfer:scale = \"{}\"", serde_token(&t.scale));
    let _ = writeln!(out, "{i}{a} double2 amrcast:transfer:range = ({}, {})", num(t.range[0]), num(t.range[1]));
    let _ = writeln!(out, "{i}{a} token amrcast:transfer:mode = \"{}\"", serde_token(&t.mode));
    if let Some(n) = t.table_size {
        let _ = writeln!(out, "{i}{a} int amrcast:transfer:table_size = {n}");
    }
    if let Some(c) = &t.colormap {
        let _ = writeln!(out, "{i}{a} token amrcast:transfer:colormap:name = {}", usda_string(&c.name));
        let _ = writeln!(out, "{i}{a} double amrcast:transfer:colormap:emission = {}", num(c.emission));
        let _ = writeln!(out, "{i}{a} double amrcast:transfer:colormap:absorption = {}", num(c.absorption));
    }
    let l = &t.layers;
    if !l.is_empty() {
        let d = |f: &dyn Fn(&crate::transfer::spec::LayerSpec) -> f64| array(l.iter().map(|x| num(f(x))));
        let _ = writeln!(out, "{i}{a} double[] amrcast:transfer:layers:center = {}", d(&|x| x.center));
        let _ = writeln!(out, "{i}{a} double[] amrcast:transfer:layers:width = {}", d(&|x| x.width));
        let _ = writeln!(out, "{i}{a} double[] amrcast:transfer:layers:emission = {}", d(&|x| x.emission));
        let _ = writeln!(out, "{i}{a} double[] amrcast:transfer:layers:absorption = {}", d(&|x| x.absorption));
        if l.iter().any(|x| x.color.is_some()) {
            let c = array(l.iter().map(|x| tuple3(&x.color.unwrap_or([0.0; 3]))));
            let _ = writeln!(out, "{i}{a} double3[] amrcast:transfer:layers:color = {c}");
        }
        if l.iter().any(|x| x.colormap.is_some()) {
            let c = array(l.iter().map(|x| usda_string(x.colormap.as_deref().unwrap_or(""))));
            let _ = writeln!(out, "{i}{a} string[] amrcast:transfer:layers:colormap = {c}");
        }
    }
    let p = &t.points;
    if !p.is_empty() {
        let _ =
            writeln!(out, "{i}{a} double[] amrcast:transfer:points:value = {}", array(p.iter().map(|x| num(x.value))));
        let _ = writeln!(
            out,
            "{i}{a} double3[] amrcast:transfer:points:emission = {}",
            array(p.iter().map(|x| tuple3(&x.emission)))
        );
        let _ = writeln!(
            out,
            "{i}{a} double[] amrcast:transfer:points:absorption = {}",
            array(p.iter().map(|x| num(x.absorption)))
        );
    }
}

/// Samples of the transfer function for a DCC preview material (JSON in
/// `amrcast:preview`, read by tools/blender/amrcast_usd.py): at most 32
/// `[s, ε_r, ε_g, ε_b, κ]` (a Blender ColorRamp holds 32 stops) at the
/// range's ends, each layer's centre ± 0, 1, 2 widths, each point, and
/// evenly spaced fill; the level grids; and, for DCCs that do not read
/// UsdRenderSettings, the first product's camera (its prim name) and
/// resolution.
pub const PREVIEW_SAMPLES: usize = 32;

fn preview_json(
    t: &crate::transfer::TransferSpec,
    grids: &[String],
    product: &Product,
    fps: f64,
    ortho: &serde_json::Map<String, serde_json::Value>,
) -> anyhow::Result<String> {
    let tf = crate::transfer::TransferFunction::from_spec(t)?;
    let [lo, hi] = tf.range();
    // In order of importance, so that with many layers every centre is a
    // stop before any layer's flanks (truncating the sorted list dropped
    // the upper layers, often the bright core).
    let mut wanted: Vec<f64> = vec![lo, hi];
    wanted.extend(t.layers.iter().map(|l| l.center));
    wanted.extend(t.points.iter().map(|p| p.value));
    for k in [-1.0, 1.0, -2.0, 2.0] {
        wanted.extend(t.layers.iter().map(|l| l.center + k * l.width));
    }
    let mut at: Vec<f64> = Vec::with_capacity(PREVIEW_SAMPLES);
    for s in wanted {
        if (lo..=hi).contains(&s) && !at.contains(&s) && at.len() < PREVIEW_SAMPLES {
            at.push(s);
        }
    }
    at.sort_by(f64::total_cmp);
    let mut k = 1;
    while at.len() < PREVIEW_SAMPLES && k < 64 {
        // Fill the widest gap.
        let (i, _) =
            at.windows(2)
                .enumerate()
                .map(|(i, w)| (i, w[1] - w[0]))
                .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        at.insert(i + 1, 0.5 * (at[i] + at[i + 1]));
        k += 1;
    }
    let samples: Vec<[f64; 5]> = at
        .iter()
        .map(|&s| {
            let [r, g, b, a] = tf.eval_exact(s);
            [s, r, g, b, a]
        })
        .collect();
    let leaf = product.camera.rsplit('/').next().unwrap_or_default();
    Ok(serde_json::json!({
        "scale": serde_token(&t.scale),
        "range": [lo, hi],
        "samples": samples,
        "grids": grids,
        "camera": leaf,
        "stereo": leaf.ends_with("_L"),
        "resolution": product.resolution,
        "fps": fps,
        "ortho_apertures": ortho,
    })
    .to_string())
}

/// The orthographic cameras' horizontal apertures (tenths of a stage unit),
/// by prim name, where constant over the frames: Blender 5.0's USD import
/// takes the aperture for its ortho scale without USD's factor of a tenth
/// (a view 10x too wide), and the add-on sets the scale from these.
fn ortho_apertures(
    cameras: &[(String, Option<&str>, Vec<UsdCameraValues>)],
) -> serde_json::Map<String, serde_json::Value> {
    cameras
        .iter()
        .filter(|(_, _, v)| v[0].orthographic && v.iter().all(|x| x.aperture[0] == v[0].aperture[0]))
        .map(|(name, _, v)| (name.rsplit('/').next().unwrap_or(name).to_string(), v[0].aperture[0].into()))
        .collect()
}

/// The Volume's transform: the `.vdb`'s world, `(position − offset)·scale`,
/// back to dataset positions (row vectors).
pub fn vdb_to_dataset(w: &crate::vdbio::WorldMap) -> [[f64; 4]; 4] {
    let inv = 1.0 / w.scale;
    [[inv, 0.0, 0.0, 0.0], [0.0, inv, 0.0, 0.0], [0.0, 0.0, inv, 0.0], [w.offset[0], w.offset[1], w.offset[2], 1.0]]
}

/// What one `[[output]]` becomes: a RenderProduct.
struct Product {
    name: String,
    camera: String,
    resolution: [usize; 2],
    output: usize,
    frames: (i64, i64),
}

/// Writes the stage for `scene` to `out` (atomically).
pub fn export_usd(scene: &Scene, out: &Path, opts: &ExportOptions) -> anyhow::Result<ExportReport> {
    let vol = &scene.file.volume;
    let vdb = scene.resolve(&vol.file);
    if vdb.extension().is_none_or(|e| e != "vdb") {
        bail!(
            "{}: [volume] file = \"{}\" is not a .vdb; USD references OpenVDB files, so convert it first \
             (amrcast convert {} -o data.vdb) and point the scene at the .vdb",
            scene.path.display(),
            vol.file,
            vol.file
        );
    }
    let (_file, stored) = vdbio::read_layout(&vdb)?;
    let field = stored.field(&vol.field).with_context(|| {
        let have: Vec<&str> = stored.fields.iter().map(|f| f.name.as_str()).collect();
        format!(
            "{}: field \"{}\" is not in {} (fields: {})",
            scene.path.display(),
            vol.field,
            vdb.display(),
            have.join(", ")
        )
    })?;
    let levels = vol.max_level.map_or(field.grids.len(), |m| (m + 1).min(field.grids.len()));
    let grids: Vec<String> = field.grids[..levels].to_vec();
    let (first, last) = frame_range(scene, opts)?;
    if last < first {
        bail!("frame range {first}-{last} is empty");
    }
    let frames: Vec<i64> = (first..=last).collect();
    let domain = (stored.domain_left, stored.domain_right);
    let fps = scene.file.render.fps;
    let mpu = opts.meters_per_unit.unwrap_or(1.0);
    if !(mpu.is_finite() && mpu > 0.0) {
        bail!("--meters-per-unit {mpu}: expected a positive number");
    }
    let lens_scale = 1.0 / (100.0 * mpu);

    let mut warnings = Vec::new();
    // (prim path under /World/Cameras, role, values); a StereoPair's eyes sit
    // in an Xform of the pair's name, as NAME_L / NAME_R (Blender's
    // multiview suffixes).
    let mut cameras: Vec<(String, Option<&str>, Vec<UsdCameraValues>)> = Vec::new();
    let mut camera_prims: std::collections::BTreeMap<&str, String> = Default::default();
    for name in scene.file.camera.keys() {
        let mut mono = Vec::new();
        let mut eyes = [Vec::new(), Vec::new()];
        for &f in &frames {
            match scene.shot(name, f, domain)? {
                Shot::Mono(c) => mono.push(camera_values(&c, lens_scale)),
                Shot::Stereo { eyes: e, .. } => {
                    for (k, c) in e.iter().enumerate() {
                        eyes[k].push(camera_values(c, lens_scale));
                    }
                }
            }
        }
        let approx = |v: &[UsdCameraValues]| {
            v.first().and_then(|v| v.amrcast_lens).map(|l| if l == "equirect" { "an equirect" } else { "a fisheye" })
        };
        let finite = |v: &mut Vec<UsdCameraValues>| {
            if !v[0].orthographic {
                let clip = finite_clipping(v, domain);
                for x in v.iter_mut() {
                    x.clipping_range = clip;
                }
            }
        };
        let n = prim_name(name);
        if !mono.is_empty() {
            if let Some(l) = approx(&mono) {
                warnings.push(format!("camera \"{name}\": {l} lens has no UsdGeomCamera projection; written as amrcast:lens, which amrcast renders; other renderers and DCCs see a perspective stand-in about its view direction"));
            }
            finite(&mut mono);
            camera_prims.insert(name, format!("/World/Cameras/{n}"));
            cameras.push((n, None, mono));
        } else {
            if let Some(l) = approx(&eyes[0]) {
                warnings.push(format!("camera \"{name}\": {l} lens has no UsdGeomCamera projection; its eyes are written with amrcast:lens, which amrcast renders; other renderers and DCCs see perspective stand-ins about the view direction"));
            }
            let [mut l, mut r] = eyes;
            finite(&mut l);
            finite(&mut r);
            camera_prims.insert(name, format!("/World/Cameras/{n}/{n}_L"));
            cameras.push((format!("{n}/{n}_L"), Some("left"), l));
            cameras.push((format!("{n}/{n}_R"), Some("right"), r));
        }
    }
    let mut products = Vec::new();
    let mut outside = Vec::new();
    for (i, o) in scene.file.output.iter().enumerate() {
        let f = scene.output_frames(i)?;
        let (a, b) = (f[0].max(first), f[f.len() - 1].min(last));
        if a > b {
            // No frame of this output in the range asked for: a product of
            // it would have no frames (an empty, unrenderable range).
            outside.push(format!("output {} (frames {}-{})", i + 1, f[0], f[f.len() - 1]));
            continue;
        }
        let cam = match scene.shot(&o.camera, a, domain)? {
            Shot::Mono(c) => c,
            Shot::Stereo { eyes, .. } => eyes[0].clone(),
        };
        products.push(Product {
            name: format!("output{}", i + 1),
            camera: camera_prims[o.camera.as_str()].clone(),
            resolution: cam.resolution,
            output: i,
            frames: (a, b),
        });
    }
    if products.is_empty() {
        bail!("--frames {first}-{last}: no output has a frame in it ({})", outside.join(", "));
    }
    for o in outside {
        warnings.push(format!("{o} has no frame in --frames {first}-{last}: left out of the stage"));
    }

    let out_dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    crate::atomic::create_dirs(&out_dir)?;
    let rel = relative(&vdb, &out_dir)?;
    let rel = rel.to_str().with_context(|| format!("{} is not UTF-8", rel.display()))?.replace('\\', "/");
    if rel.contains('@') {
        bail!("the .vdb path {rel} contains '@', which a USD asset path cannot hold");
    }
    let physical = meters_per_length_unit(&stored.length_unit);

    let mut s = String::new();
    let _ = writeln!(s, "#usda 1.0\n(");
    let _ = writeln!(s, "    defaultPrim = \"World\"");
    let _ = writeln!(s, "    doc = {}", usda_string(&format!("amrcast export-usd {}", scene.path.display())));
    let _ = writeln!(s, "    upAxis = \"{}\"", if opts.up_axis == UpAxis::Z { "Z" } else { "Y" });
    let _ = writeln!(s, "    metersPerUnit = {}", num(mpu));
    let _ = writeln!(s, "    timeCodesPerSecond = {}\n    framesPerSecond = {}", num(fps), num(fps));
    let _ = writeln!(s, "    startTimeCode = {first}\n    endTimeCode = {last}");
    let _ = writeln!(s, "    renderSettingsPrimPath = \"/Render/Settings\"");
    let physical_line = match physical {
        Some(m) => format!("\n        double amrcast_meters_per_length_unit = {}", num(m)),
        None => String::new(),
    };
    let _ = writeln!(
        s,
        "    customLayerData = {{\n        string amrcast_length_unit = {}{physical_line}\n    }}",
        usda_string(&stored.length_unit),
    );
    let _ = writeln!(s, ")\n\ndef Xform \"World\"\n{{");
    // The .vdb's world is (position − offset)·scale; the Volume maps it back.
    let to_dataset = vdb_to_dataset(&stored.world);
    let _ = writeln!(s, "    def Volume \"Volume\"\n    {{");
    for g in &grids {
        let _ = writeln!(s, "        rel field:{} = </World/Volume/{}>", prim_name(g), prim_name(g));
    }
    let _ = writeln!(s, "        matrix4d xformOp:transform = {}", matrix(&to_dataset));
    let _ = writeln!(s, "        uniform token[] xformOpOrder = [\"xformOp:transform\"]");
    transfer_attributes(&mut s, "        ", &scene.file.transfer);
    if scene.file.volume.reconstruction != super::schema::ReconstructionSpec::default() {
        let r = serde_token(&scene.file.volume.reconstruction);
        let _ = writeln!(s, "        custom uniform token amrcast:reconstruction = \"{r}\"");
    }
    let _ = writeln!(
        s,
        "        custom uniform string amrcast:preview = {}\n",
        usda_string(&preview_json(&scene.file.transfer, &grids, &products[0], fps, &ortho_apertures(&cameras))?)
    );
    for g in &grids {
        // purpose "guide": DCCs do not make an object of each field prim.
        let _ = writeln!(
            s,
            "        def OpenVDBAsset {}\n        {{\n            asset filePath = @{rel}@\n            token fieldName = {}\n            token fieldDataType = \"float\"\n            uniform token purpose = \"guide\"\n        }}\n",
            usda_string(&prim_name(g)),
            usda_string(g)
        );
    }
    let _ = writeln!(s, "    }}\n\n    def Scope \"Cameras\"\n    {{");
    let mut open_pair: Option<String> = None;
    for (name, role, values) in &cameras {
        match name.split_once('/') {
            Some((pair, leaf)) => {
                if open_pair.as_deref() != Some(pair) {
                    let _ = writeln!(s, "        def Xform {}\n        {{", usda_string(pair));
                    open_pair = Some(pair.to_string());
                }
                camera_prim(&mut s, "            ", leaf, *role, &frames, values);
                if *role == Some("right") {
                    let _ = writeln!(s, "        }}\n");
                    open_pair = None;
                }
            }
            None => camera_prim(&mut s, "        ", name, *role, &frames, values),
        }
    }
    let _ = writeln!(s, "    }}\n}}\n");
    render_prims(&mut s, scene, &products, (first, last))?;

    let tmp = TempTarget::new(out)?;
    std::fs::write(tmp.path(), s).with_context(|| format!("cannot write {}", out.display()))?;
    tmp.commit()?;
    Ok(ExportReport {
        cameras: cameras.into_iter().map(|c| format!("/World/Cameras/{}", c.0)).collect(),
        fields: grids,
        frames: (first, last),
        warnings,
    })
}

/// `/Render`: one RenderSettings (the stage's renderSettingsPrimPath) with
/// a RenderProduct per `[[output]]` and the RenderVars they use.
fn render_prims(s: &mut String, scene: &Scene, products: &[Product], range: (i64, i64)) -> anyhow::Result<()> {
    use crate::scene::{AovKind, CompressionKind, PixelKind};
    let r = &scene.file.render;
    let p0 = &products[0];
    let _ = writeln!(s, "def Scope \"Render\"\n{{\n    def RenderSettings \"Settings\"\n    {{");
    let _ = writeln!(s, "        rel camera = <{}>", p0.camera);
    let _ = writeln!(s, "        uniform int2 resolution = ({}, {})", p0.resolution[0], p0.resolution[1]);
    let _ = writeln!(s, "        uniform float pixelAspectRatio = 1");
    // Our pixels follow the apertures exactly (docs/usd.md).
    let _ = writeln!(s, "        uniform token aspectRatioConformPolicy = \"adjustPixelAspectRatio\"");
    let _ = writeln!(
        s,
        "        rel products = {}",
        array(products.iter().map(|p| format!("</Render/Products/{}>", p.name)))
    );
    let _ = writeln!(s, "        custom uniform double amrcast:step_density = {}", num(r.step_density));
    let _ = writeln!(s, "        custom uniform double amrcast:min_transmittance = {}", num(r.min_transmittance));
    let _ = writeln!(s, "        custom uniform double amrcast:pixel_tolerance = {}", num(r.pixel_tolerance));
    if r.kernel == crate::scene::schema::KernelSpec::Scalar {
        // Only when not the default: the two kernels agree to 1e-5 of the
        // peak, not bit for bit, and the stage renders as the scene does.
        let _ = writeln!(s, "        custom uniform token amrcast:kernel = \"scalar\"");
    }
    if !r.adaptive_step {
        let _ = writeln!(s, "        custom uniform bool amrcast:adaptive_step = false");
    }
    let _ = writeln!(s, "    }}\n\n    def Scope \"Products\"\n    {{");
    let mut vars: Vec<&str> = Vec::new();
    for p in products {
        let o = &scene.file.output[p.output];
        let colour = if o.pixel == PixelKind::Float { "color_float" } else { "color_half" };
        let mut ordered = vec![colour];
        for a in &o.aovs {
            ordered.push(match a {
                AovKind::Depth => "depth",
                AovKind::OpticalDepth => "optical_depth",
                AovKind::Transmittance => "transmittance",
            });
        }
        for v in &ordered {
            if !vars.contains(v) {
                vars.push(v);
            }
        }
        let _ = writeln!(s, "        def RenderProduct \"{}\"\n        {{", p.name);
        let _ = writeln!(s, "            rel camera = <{}>", p.camera);
        let _ = writeln!(s, "            uniform int2 resolution = ({}, {})", p.resolution[0], p.resolution[1]);
        let _ = writeln!(s, "            uniform token productName = {}", usda_string(&o.path));
        let _ = writeln!(
            s,
            "            rel orderedVars = {}",
            array(ordered.iter().map(|v| format!("</Render/Vars/{v}>")))
        );
        let a = "            custom uniform";
        if p.frames != range {
            let _ = writeln!(s, "{a} string amrcast:frames = \"{}-{}\"", p.frames.0, p.frames.1);
        }
        if o.compression != CompressionKind::Zip {
            let _ =
                writeln!(s, "{a} token amrcast:compression = \"{}\"", format!("{:?}", o.compression).to_lowercase());
        }
        if let Some(d) = o.depth_opacity {
            let _ = writeln!(s, "{a} double amrcast:depth_opacity = {}", num(d));
        }
        let _ = writeln!(s, "{a} token amrcast:normalization = \"{}\"", serde_token(&o.normalization));
        let _ =
            writeln!(s, "{a} token amrcast:normalization_metering = \"{}\"", serde_token(&o.normalization_metering));
        if let Some(q) = o.normalization_percentile {
            let _ = writeln!(s, "{a} double amrcast:normalization_percentile = {}", num(q));
        }
        if let Some(q) = o.normalization_smoothing {
            let _ = writeln!(s, "{a} double amrcast:normalization_smoothing = {}", num(q));
        }
        if o.normalization_loop {
            let _ = writeln!(s, "{a} bool amrcast:normalization_loop = 1");
        }
        if o.apply_normalization {
            let _ = writeln!(s, "{a} bool amrcast:apply_normalization = 1");
        }
        if o.per_eye {
            let _ = writeln!(s, "{a} bool amrcast:per_eye = 1");
        }
        let _ = writeln!(s, "        }}\n");
    }
    let _ = writeln!(s, "    }}\n\n    def Scope \"Vars\"\n    {{");
    for v in vars {
        let (source, ty) = match v {
            "color_half" => ("color", "color4h"),
            "color_float" => ("color", "color4f"),
            other => (other, "float"),
        };
        let _ = writeln!(
            s,
            "        def RenderVar \"{v}\"\n        {{\n            uniform string sourceName = \"{source}\"\n            uniform token dataType = \"{ty}\"\n        }}\n"
        );
    }
    let _ = writeln!(s, "    }}\n}}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::{LayerSpec, TransferSpec};

    #[test]
    fn a_preview_of_many_layers_keeps_every_centre() {
        // Ten layers: 2 ends + 10 centres + 40 flanks are more stops than a
        // ColorRamp holds; the upper layers' centres must not be the ones cut.
        let centres: Vec<f64> = (0..10).map(|k| -2.0 + 0.5 * k as f64).collect();
        let mut t: TransferSpec = toml::from_str("scale = \"log\"\nrange = [-3.0, 3.0]").unwrap();
        t.layers = centres
            .iter()
            .map(|&c| {
                toml::from_str::<LayerSpec>(&format!(
                    "center = {c}\nwidth = 0.05\ncolor = [1.0, 1.0, 1.0]\nemission = 1.0\nabsorption = 0.5"
                ))
                .unwrap()
            })
            .collect();
        let product = Product {
            name: "p".into(),
            camera: "/World/Cameras/main".into(),
            resolution: [8, 8],
            output: 0,
            frames: (1, 1),
        };
        let json: serde_json::Value =
            serde_json::from_str(&preview_json(&t, &[], &product, 24.0, &Default::default()).unwrap()).unwrap();
        let at: Vec<f64> = json["samples"].as_array().unwrap().iter().map(|s| s[0].as_f64().unwrap()).collect();
        assert_eq!(at.len(), PREVIEW_SAMPLES);
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{at:?}");
        for c in centres.iter().chain(&[-3.0, 3.0]) {
            assert!(at.contains(c), "{c} not a stop: {at:?}");
        }
    }
}
