//! `amrcast export-usd`: a USD stage (usda text) holding the scene's volume
//! and cameras, for layout and compositing in Blender, usdview, Houdini.
//!
//! ```text
//! /World                      (defaultPrim, Xform)
//!   /Volume                   Volume; xformOp:transform maps the .vdb's world to dataset positions
//!     /density                OpenVDBAsset filePath = @rel/path.vdb@, fieldName = "density"
//!     /density_level1         … one per level grid of the scene's field
//!   /Cameras
//!     /main                   Camera; xformOp:transform + lens attributes, time-sampled per frame
//!     /eyes_left, /eyes_right a StereoPair's eyes, stereoRole = "left" / "right"
//! ```
//!
//! Stage units are dataset units: `metersPerUnit` is the dataset's length
//! unit in metres when it is a physical unit (docs/usd.md), time codes are
//! frames (`timeCodesPerSecond` = the scene's fps). Cameras come from
//! [`Scene::shot`], so they are exactly what `render` renders. The text is
//! written here (openusd 0.6 can write, but a fixed text layout is simpler
//! to review and keeps float formatting exact: every number is Rust's
//! shortest round-trip representation).

use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context};

use crate::atomic::TempTarget;
use crate::camera::{Camera, Lens};
use crate::geom;
use crate::scene::{Scene, Shot};
use crate::usd::timing::meters_per_length_unit;
use crate::vdbio;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UpAxis {
    #[default]
    Y,
    Z,
}

#[derive(Debug, Clone, Default)]
pub struct ExportOptions {
    /// Frames to write (default: every output's frames).
    pub frames: Option<(i64, i64)>,
    pub up_axis: UpAxis,
}

#[derive(Debug, Clone)]
pub struct ExportReport {
    pub cameras: Vec<String>,
    pub fields: Vec<String>,
    pub frames: (i64, i64),
    /// Lenses USD cannot describe, exported approximately.
    pub warnings: Vec<String>,
}

/// What one exported Camera prim holds at one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct UsdCameraValues {
    /// Local-to-world, row vectors (USD's layout).
    pub transform: [[f64; 4]; 4],
    pub orthographic: bool,
    pub focal_length: f64,
    pub aperture: [f64; 2],
    pub aperture_offset: [f64; 2],
    pub clipping_range: [f64; 2],
    /// `fisheye` / `equirect` for lenses UsdGeomCamera has no projection for.
    pub amrcast_lens: Option<&'static str>,
    /// Fisheye: field of view across the circle, degrees.
    pub amrcast_fov: Option<f64>,
    /// ODS eyes: the signed half interocular offset.
    pub ods_eye_offset: Option<f64>,
}

/// The UsdGeomCamera that shows what `cam` renders (approximately for
/// fisheye/equirect: a 90° frustum about the view direction).
pub fn camera_values(cam: &Camera) -> UsdCameraValues {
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
        ods_eye_offset: cam.ods.map(|o| o.eye_offset),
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
            v.focal_length = 0.5 * v.aperture[0];
        }
        Lens::Equirect(_) => {
            v.amrcast_lens = Some("equirect");
            v.focal_length = 0.5 * v.aperture[0];
        }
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

fn camera_prim(out: &mut String, name: &str, role: Option<&str>, frames: &[i64], values: &[UsdCameraValues]) {
    let i = "        ";
    let _ = writeln!(out, "        def Camera {}\n        {{", usda_string(name));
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
    if v0.ods_eye_offset.is_some() {
        attribute(
            out,
            &ii,
            "custom double amrcast:odsEyeOffset",
            frames,
            &col(&|v| num(v.ods_eye_offset.unwrap_or(0.0))),
        );
    }
    attribute(out, &ii, "matrix4d xformOp:transform", frames, &col(&|v| matrix(&v.transform)));
    let _ = writeln!(out, "{ii}uniform token[] xformOpOrder = [\"xformOp:transform\"]\n{i}}}\n");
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

    let mut warnings = Vec::new();
    let mut cameras: Vec<(String, Option<&str>, Vec<UsdCameraValues>)> = Vec::new();
    for name in scene.file.camera.keys() {
        let mut mono = Vec::new();
        let mut eyes = [Vec::new(), Vec::new()];
        for &f in &frames {
            match scene.shot(name, f, domain)? {
                Shot::Mono(c) => mono.push(camera_values(&c)),
                Shot::Stereo { eyes: e, .. } => {
                    for (k, c) in e.iter().enumerate() {
                        eyes[k].push(camera_values(c));
                    }
                }
            }
        }
        let approx = |v: &[UsdCameraValues]| v.first().and_then(|v| v.amrcast_lens);
        if !mono.is_empty() {
            if let Some(l) = approx(&mono) {
                warnings.push(format!("camera \"{name}\": a {l} lens has no UsdGeomCamera projection; exported as a 90° perspective frustum about its view direction with amrcast:lens = \"{l}\""));
            }
            cameras.push((prim_name(name), None, mono));
        } else {
            if let Some(l) = approx(&eyes[0]) {
                warnings.push(format!("camera \"{name}\": a {l} lens has no UsdGeomCamera projection; its eyes are exported as 90° perspective frusta with amrcast:lens = \"{l}\""));
            }
            let [l, r] = eyes;
            cameras.push((prim_name(&format!("{name}_left")), Some("left"), l));
            cameras.push((prim_name(&format!("{name}_right")), Some("right"), r));
        }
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
    let mpu = meters_per_length_unit(&stored.length_unit);

    let mut s = String::new();
    let _ = writeln!(s, "#usda 1.0\n(");
    let _ = writeln!(s, "    defaultPrim = \"World\"");
    let _ = writeln!(s, "    doc = {}", usda_string(&format!("amrcast export-usd {}", scene.path.display())));
    let _ = writeln!(s, "    upAxis = \"{}\"", if opts.up_axis == UpAxis::Z { "Z" } else { "Y" });
    let _ = writeln!(s, "    metersPerUnit = {}", num(mpu.unwrap_or(1.0)));
    let _ = writeln!(s, "    timeCodesPerSecond = {}\n    framesPerSecond = {}", num(fps), num(fps));
    let _ = writeln!(s, "    startTimeCode = {first}\n    endTimeCode = {last}");
    let _ = writeln!(
        s,
        "    customLayerData = {{\n        string amrcast_length_unit = {}\n        bool amrcast_meters_per_unit_known = {}\n    }}",
        usda_string(&stored.length_unit),
        if mpu.is_some() { 1 } else { 0 }
    );
    let _ = writeln!(s, ")\n\ndef Xform \"World\"\n{{");
    // The .vdb's world is (position − offset)·scale; the Volume maps it back.
    let w = &stored.world;
    let inv = 1.0 / w.scale;
    let to_dataset = [
        [inv, 0.0, 0.0, 0.0],
        [0.0, inv, 0.0, 0.0],
        [0.0, 0.0, inv, 0.0],
        [w.offset[0], w.offset[1], w.offset[2], 1.0],
    ];
    let _ = writeln!(s, "    def Volume \"Volume\"\n    {{");
    for g in &grids {
        let _ = writeln!(s, "        rel field:{} = </World/Volume/{}>", prim_name(g), prim_name(g));
    }
    let _ = writeln!(s, "        matrix4d xformOp:transform = {}", matrix(&to_dataset));
    let _ = writeln!(s, "        uniform token[] xformOpOrder = [\"xformOp:transform\"]\n");
    for g in &grids {
        let _ = writeln!(
            s,
            "        def OpenVDBAsset {}\n        {{\n            asset filePath = @{rel}@\n            token fieldName = {}\n            token fieldDataType = \"float\"\n        }}\n",
            usda_string(&prim_name(g)),
            usda_string(g)
        );
    }
    let _ = writeln!(s, "    }}\n\n    def Scope \"Cameras\"\n    {{");
    for (name, role, values) in &cameras {
        camera_prim(&mut s, name, *role, &frames, values);
    }
    let _ = writeln!(s, "    }}\n}}");

    let tmp = TempTarget::new(out)?;
    std::fs::write(tmp.path(), s).with_context(|| format!("cannot write {}", out.display()))?;
    tmp.commit()?;
    Ok(ExportReport {
        cameras: cameras.into_iter().map(|c| c.0).collect(),
        fields: grids,
        frames: (first, last),
        warnings,
    })
}
