//! `amrcast render STAGE.usda|.usdc`: a USD stage as the scene
//! (docs/usd.md, "A stage as the scene").
//!
//! The stage is read into the same [`Scene`] a TOML file gives: this module
//! writes the TOML the stage means and parses it, so every check and every
//! default of a scene file applies, and cameras are read by the same code
//! as `[camera.*]` tables with `usd = …` ([`super::usd`]).
//!
//! - UsdRenderSettings (the stage's `renderSettingsPrimPath`, or the one
//!   given): resolution, pixelAspectRatio, aspectRatioConformPolicy,
//!   camera, products; `amrcast:step_density`, `amrcast:min_transmittance`,
//!   `amrcast:kernel`, `amrcast:adaptive_step`, `amrcast:pixel_tolerance`.
//! - UsdRenderProduct → an `[[output]]`: productName (frame tokens `$F4`,
//!   `<F4>`, `####`), camera, resolution, orderedVars, `amrcast:*` output
//!   keys. A camera whose stereoRole is left/right renders its stereo pair
//!   (the sibling with the other role) into one multi-view EXR.
//! - UsdRenderVar: sourceName `color` (dataType color4h → half, color4f →
//!   float), `alpha` (part of the RGBA), `depth`, `optical_depth`,
//!   `transmittance`.
//! - The stage's startTimeCode..endTimeCode are the frames (time code =
//!   frame).
//! - The one UsdVolVolume: its OpenVDBAsset fields are the level grids of
//!   one field of an amrcast `.vdb`; `amrcast:transfer:*` is `[transfer]`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, ensure, Context};
use openusd::{sdf, usd};

use crate::camera::ConformPolicy;
use crate::scene::Scene;
use crate::usd::import::{UsdFile, AMRCAST_CAMERA_ATTRIBUTES};

/// USD's fallback resolution of UsdRenderSettingsBase.
pub const DEFAULT_RESOLUTION: [usize; 2] = [2048, 1080];

/// A stage read as a scene, and what the reader assumed.
pub struct StageScene {
    /// The stage as a scene ([`Scene::path`] is the stage's file).
    pub scene: Scene,
    /// Defaults taken (no RenderSettings, no products, …), to tell the user.
    pub notes: Vec<String>,
    /// The scene as TOML (what the stage means; for `--explain`-style
    /// inspection and the tests).
    pub toml: String,
}

/// Whether `path` names a USD layer (`.usda`, `.usdc`, `.usd`).
pub fn is_stage(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| matches!(e, "usda" | "usdc" | "usd"))
}

/// [`read_stage`], printing its notes to stderr.
pub fn load_scene(path: &Path, settings: Option<&str>) -> anyhow::Result<Scene> {
    let s = read_stage(path, settings)?;
    for n in &s.notes {
        crate::monitor::note(n);
    }
    Ok(s.scene)
}

struct Reader<'a> {
    file: &'a UsdFile,
    layer: String,
}

type Toml = toml::Value;

impl Reader<'_> {
    fn stage(&self) -> &usd::Stage {
        &self.file.stage
    }

    /// `LAYER: prim P` (the layer that authors the prim's first opinion).
    fn at(&self, prim: &sdf::Path) -> String {
        let layer = self
            .stage()
            .prim(prim.clone())
            .prim_stack()
            .ok()
            .and_then(|s| s.into_iter().next().map(|(l, _)| l))
            .unwrap_or_else(|| self.layer.clone());
        format!("{layer}: prim {}", prim.as_str())
    }

    fn at_attr(&self, prim: &sdf::Path, name: &str) -> String {
        let p = prim.append_property(name).ok();
        let layer = p
            .and_then(|p| self.stage().attribute(p).property_stack().ok())
            .and_then(|s| s.into_iter().next().map(|(l, _)| l))
            .unwrap_or_else(|| self.layer.clone());
        format!("{layer}: prim {}, attribute {name}", prim.as_str())
    }

    fn type_name(&self, prim: &sdf::Path) -> anyhow::Result<Option<String>> {
        let p = self.stage().prim(prim.clone());
        if !p.is_valid()? {
            return Ok(None);
        }
        Ok(Some(p.type_name()?.map(|t| t.as_str().to_string()).unwrap_or_default()))
    }

    fn value(&self, prim: &sdf::Path, name: &str) -> anyhow::Result<Option<sdf::Value>> {
        self.stage().attribute(prim.append_property(name)?).get::<sdf::Value>()
    }

    fn token(&self, prim: &sdf::Path, name: &str) -> anyhow::Result<Option<String>> {
        Ok(match self.value(prim, name)? {
            None => None,
            Some(sdf::Value::Token(t)) => Some(t.as_str().to_string()),
            Some(sdf::Value::String(s)) => Some(s),
            Some(v) => bail!("{}: {v:?}; expected a token", self.at_attr(prim, name)),
        })
    }

    fn targets(&self, prim: &sdf::Path, name: &str) -> anyhow::Result<Vec<sdf::Path>> {
        self.stage().relationship(prim.append_property(name)?).targets()
    }

    /// Authored attribute and relationship names of a prim.
    fn properties(&self, prim: &sdf::Path) -> anyhow::Result<Vec<String>> {
        let p = self.stage().prim(prim.clone());
        Ok(p.property_names()?.into_iter().map(|t| t.as_str().to_string()).collect())
    }

    fn resolution(&self, prim: &sdf::Path) -> anyhow::Result<Option<[usize; 2]>> {
        Ok(match self.value(prim, "resolution")? {
            None => None,
            Some(sdf::Value::Vec2i(v)) if v.x > 0 && v.y > 0 => Some([v.x as usize, v.y as usize]),
            Some(v) => {
                bail!("{}: {v:?}; expected int2 (width, height), both positive", self.at_attr(prim, "resolution"))
            }
        })
    }

    /// The conform policy and pixel aspect ratio a settings or product
    /// prim authors (each with where it is authored), and the attributes
    /// amrcast cannot honour checked.
    fn render_base(&self, prim: &sdf::Path) -> anyhow::Result<RenderBase> {
        let mut base = RenderBase::default();
        if let Some(p) = self.token(prim, "aspectRatioConformPolicy")? {
            let at = self.at_attr(prim, "aspectRatioConformPolicy");
            let Some(policy) = ConformPolicy::from_token(&p) else {
                bail!(
                    "{at}: \"{p}\"; expected expandAperture, cropAperture, adjustApertureWidth, \
                     adjustApertureHeight or adjustPixelAspectRatio"
                );
            };
            base.policy = Some((policy, at));
        }
        if let Some(v) = self.value(prim, "dataWindowNDC")? {
            let full = matches!(&v, sdf::Value::Vec4f(w) if (w.x, w.y, w.z, w.w) == (0.0, 0.0, 1.0, 1.0));
            if !full {
                bail!("{}: {v:?}; only the full window (0, 0, 1, 1) is supported", self.at_attr(prim, "dataWindowNDC"));
            }
        }
        if let Some(v) = self.value(prim, "pixelAspectRatio")? {
            let at = self.at_attr(prim, "pixelAspectRatio");
            match crate::usd::xform::scalar(&v) {
                Some(par) if par.is_finite() && par > 0.0 => base.pixel_aspect = Some((par, at)),
                _ => bail!("{at}: {v:?}; expected a positive float"),
            }
        }
        Ok(base)
    }

    /// Refuses authored properties outside `known` (names in other
    /// renderers' namespaces are theirs and ignored).
    fn check_properties(&self, prim: &sdf::Path, known: &[&str], amrcast: &[&str]) -> anyhow::Result<()> {
        for name in self.properties(prim)? {
            if let Some(k) = name.strip_prefix("amrcast:") {
                if !amrcast.contains(&k) {
                    bail!(
                        "{}: unknown amrcast attribute (expected one of: {})",
                        self.at_attr(prim, &name),
                        amrcast.iter().map(|a| format!("amrcast:{a}")).collect::<Vec<_>>().join(", ")
                    );
                }
            } else if !name.contains(':') && !known.contains(&name.as_str()) {
                bail!("{}: not supported by amrcast (docs/usd.md lists what is read)", self.at_attr(prim, &name));
            }
        }
        Ok(())
    }

    /// An `amrcast:*` value as TOML.
    fn to_toml(&self, prim: &sdf::Path, name: &str) -> anyhow::Result<Option<Toml>> {
        use sdf::Value as V;
        let Some(v) = self.value(prim, name)? else { return Ok(None) };
        let arr = |x: Vec<Toml>| Toml::Array(x);
        let f = |x: f64| Toml::Float(x);
        Ok(Some(match v {
            V::Bool(b) => Toml::Boolean(b),
            V::Int(i) => Toml::Integer(i as i64),
            V::Int64(i) => Toml::Integer(i),
            V::Uint(i) => Toml::Integer(i as i64),
            V::Float(x) => f(x as f64),
            V::Double(x) => f(x),
            V::Token(t) => Toml::String(t.as_str().to_string()),
            V::String(s) => Toml::String(s),
            V::Vec2d(v) => arr(vec![f(v.x), f(v.y)]),
            V::Vec2f(v) => arr(vec![f(v.x as f64), f(v.y as f64)]),
            V::DoubleVec(v) => arr(v.into_iter().map(f).collect()),
            V::FloatVec(v) => arr(v.into_iter().map(|x| f(x as f64)).collect()),
            V::StringVec(v) => arr(v.into_iter().map(Toml::String).collect()),
            V::TokenVec(v) => arr(v.into_iter().map(|t| Toml::String(t.as_str().to_string())).collect()),
            V::Vec3dVec(v) => arr(v.into_iter().map(|c| arr(vec![f(c.x), f(c.y), f(c.z)])).collect()),
            V::Vec3fVec(v) => {
                arr(v.into_iter().map(|c| arr(vec![f(c.x as f64), f(c.y as f64), f(c.z as f64)])).collect())
            }
            other => bail!("{}: {other:?} is not a value amrcast reads here", self.at_attr(prim, name)),
        }))
    }
}

/// Turns `$F4`, `$F`, `<F4>`, `<F>` into `####` / `#` (runs of `#` stay).
pub fn frame_pattern(name: &str) -> String {
    let mut out = String::new();
    let mut rest = name;
    while !rest.is_empty() {
        let (tok, close) = if rest.starts_with("$F") {
            ("$F", "")
        } else if rest.starts_with("<F") {
            ("<F", ">")
        } else {
            let c = rest.chars().next().unwrap();
            out.push(c);
            rest = &rest[c.len_utf8()..];
            continue;
        };
        let after = &rest[tok.len()..];
        let digits: String = after.chars().take_while(|c| c.is_ascii_digit()).collect();
        let tail = &after[digits.len()..];
        if !tail.starts_with(close) {
            out.push_str(tok);
            rest = after;
            continue;
        }
        let pad: usize = digits.parse().unwrap_or(1).max(1);
        out.push_str(&"#".repeat(pad));
        rest = &tail[close.len()..];
    }
    out
}

fn quote(s: &str) -> String {
    Toml::String(s.to_string()).to_string()
}

/// Reads the stage at `path` (with RenderSettings prim `settings`, default
/// the stage's renderSettingsPrimPath).
pub fn read_stage(path: &Path, settings: Option<&str>) -> anyhow::Result<StageScene> {
    let file = UsdFile::open(path)?;
    let r = Reader { file: &file, layer: path.display().to_string() };
    let info = file.info()?;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let stage_name = path.file_name().and_then(|n| n.to_str()).context("the stage's file name is not UTF-8")?;
    let mut notes = Vec::new();

    // Every prim on the stage: what it is.
    let mut prims: Vec<(sdf::Path, String)> = Vec::new();
    {
        let mut all = Vec::new();
        file.stage.traverse(usd::PrimPredicate::DEFAULT, |p| all.push(p.clone()))?;
        for p in all {
            let t = r.type_name(&p)?.unwrap_or_default();
            prims.push((p, t));
        }
    }
    const IGNORED: [&str; 8] = ["", "Xform", "Scope", "Material", "Shader", "NodeGraph", "GeomSubset", "RenderPass"];
    for (p, t) in &prims {
        let known = matches!(
            t.as_str(),
            "Camera" | "Volume" | "OpenVDBAsset" | "RenderSettings" | "RenderProduct" | "RenderVar"
        );
        if !known && !IGNORED.contains(&t.as_str()) {
            bail!(
                "{}: a {t} is not something amrcast renders (it renders one Volume of OpenVDBAsset fields \
                 through Cameras; docs/usd.md)",
                r.at(p)
            );
        }
    }
    let of_type = |t: &str| prims.iter().filter(|(_, k)| k == t).map(|(p, _)| p.clone()).collect::<Vec<_>>();

    // Frames: the stage's time range, time code = frame.
    let (first, last) = if info.has_time_range {
        let (a, b) = (info.start_time_code.ceil(), info.end_time_code.floor());
        if !(a.is_finite() && b.is_finite() && a <= b) {
            bail!(
                "{}: startTimeCode {} .. endTimeCode {} holds no whole time code to render",
                r.layer,
                info.start_time_code,
                info.end_time_code
            );
        }
        (a as i64, b as i64)
    } else {
        let t = info.start_time_code.round() as i64;
        notes.push(format!("{}: no startTimeCode/endTimeCode; rendering time code {t} only", r.layer));
        (t, t)
    };

    // The volume.
    let volumes = of_type("Volume");
    let vol = match volumes.as_slice() {
        [v] => v.clone(),
        [] => bail!("{}: no Volume prim; amrcast renders a UsdVolVolume of OpenVDBAsset fields", r.layer),
        many => bail!(
            "{}: {} Volume prims ({}); amrcast renders one",
            r.layer,
            many.len(),
            many.iter().map(|p| p.as_str()).collect::<Vec<_>>().join(", ")
        ),
    };
    let (volume_toml, vdb) = read_volume(&r, &vol, dir, first as f64)?;
    let transfer = read_transfer(&r, &vol)?;

    // Render settings.
    let all_settings = of_type("RenderSettings");
    let chosen = match settings {
        Some(s) => Some(s.to_string()),
        None => match file.stage.stage_metadata("renderSettingsPrimPath")? {
            Some(sdf::Value::String(s)) if !s.is_empty() => Some(s),
            Some(sdf::Value::Token(t)) if !t.as_str().is_empty() => Some(t.as_str().to_string()),
            _ => match all_settings.as_slice() {
                [one] => {
                    notes.push(format!(
                        "{}: no renderSettingsPrimPath; using the stage's only RenderSettings {}",
                        r.layer,
                        one.as_str()
                    ));
                    Some(one.as_str().to_string())
                }
                [] => None,
                many => bail!(
                    "{}: {} RenderSettings ({}) and no renderSettingsPrimPath; pick one with --render-settings",
                    r.layer,
                    many.len(),
                    many.iter().map(|p| p.as_str()).collect::<Vec<_>>().join(", ")
                ),
            },
        },
    };
    let settings_path = match &chosen {
        Some(s) => {
            let p = sdf::Path::new(s).map_err(|e| anyhow!("render settings path \"{s}\": {e}"))?;
            match r.type_name(&p)? {
                Some(t) if t == "RenderSettings" => {}
                other => bail!(
                    "{}: RenderSettings {s} {} (RenderSettings on the stage: {})",
                    r.layer,
                    if other.is_some() { "is not a RenderSettings prim" } else { "does not exist" },
                    if all_settings.is_empty() {
                        "none".to_string()
                    } else {
                        all_settings.iter().map(|p| p.as_str()).collect::<Vec<_>>().join(", ")
                    }
                ),
            }
            Some(p)
        }
        None => None,
    };

    let cameras = of_type("Camera");
    // The amrcast namespace is amrcast's on every Camera, rendered or not.
    for c in &cameras {
        for name in r.properties(c)? {
            if name.starts_with("amrcast:") && !AMRCAST_CAMERA_ATTRIBUTES.contains(&name.as_str()) {
                bail!(
                    "{}: unknown amrcast attribute on a Camera (expected one of: {})",
                    r.at_attr(c, &name),
                    AMRCAST_CAMERA_ATTRIBUTES.join(", ")
                );
            }
        }
    }
    let mut render = format!("[render]\nfps = {}\n", Toml::Float(info.time_codes_per_second));
    let mut settings_res = None;
    let mut settings_cam = None;
    let mut settings_base = RenderBase::default();
    let mut product_paths = Vec::new();
    if let Some(sp) = &settings_path {
        let known: Vec<&str> = RENDER_BASE
            .iter()
            .chain(&["includedPurposes", "materialBindingPurposes", "renderingColorSpace", "products"])
            .copied()
            .collect();
        r.check_properties(
            sp,
            &known,
            &["step_density", "min_transmittance", "kernel", "adaptive_step", "pixel_tolerance"],
        )?;
        settings_base = r.render_base(sp)?;
        settings_res = r.resolution(sp)?;
        settings_cam = r.targets(sp, "camera")?.into_iter().next();
        for k in ["step_density", "min_transmittance", "pixel_tolerance"] {
            if let Some(v) = r.to_toml(sp, &format!("amrcast:{k}"))? {
                let _ = writeln!(render, "{k} = {v}");
            }
        }
        match r.value(sp, "amrcast:adaptive_step")? {
            None => {}
            Some(sdf::Value::Bool(b)) => {
                let _ = writeln!(render, "adaptive_step = {b}");
            }
            Some(v) => bail!("{}: {v:?}; expected a bool", r.at_attr(sp, "amrcast:adaptive_step")),
        }
        if let Some(k) = r.token(sp, "amrcast:kernel")? {
            ensure!(
                matches!(k.as_str(), "packets" | "scalar"),
                "{}: \"{k}\"; expected \"packets\" or \"scalar\"",
                r.at_attr(sp, "amrcast:kernel")
            );
            let _ = writeln!(render, "kernel = \"{k}\"");
        }
        product_paths = r.targets(sp, "products")?;
    } else {
        notes.push(format!(
            "{}: no RenderSettings; rendering with the defaults: resolution {}x{}, the stage's camera, colour only, \
             to {}",
            r.layer,
            DEFAULT_RESOLUTION[0],
            DEFAULT_RESOLUTION[1],
            default_product_name(path, first, last)
        ));
    }

    // Products → outputs and their cameras.
    let mut camera_tables: BTreeMap<String, String> = BTreeMap::new(); // key → table
    let mut outputs = String::new();
    let mut products: Vec<Option<sdf::Path>> = product_paths.into_iter().map(Some).collect();
    if products.is_empty() {
        if let Some(sp) = &settings_path {
            notes.push(format!(
                "{}: RenderSettings {} names no products; writing colour to {}",
                r.layer,
                sp.as_str(),
                default_product_name(path, first, last)
            ));
        }
        products.push(None);
    }
    for product in &products {
        let mut out = String::from("[[output]]\n");
        let (name, cam, res, base) = match product {
            Some(pp) => {
                match r.type_name(pp)? {
                    Some(t) if t == "RenderProduct" => {}
                    _ => bail!(
                        "{}: products target {} is not a RenderProduct",
                        r.at_attr(settings_path.as_ref().unwrap(), "products"),
                        pp.as_str()
                    ),
                }
                let known: Vec<&str> =
                    RENDER_BASE.iter().chain(&["productType", "productName", "orderedVars"]).copied().collect();
                r.check_properties(pp, &known, &OUTPUT_KEYS)?;
                let own = r.render_base(pp)?;
                let base = RenderBase {
                    policy: own.policy.or(settings_base.policy.clone()),
                    pixel_aspect: own.pixel_aspect.or(settings_base.pixel_aspect.clone()),
                };
                if let Some(t) = r.token(pp, "productType")? {
                    if t != "raster" {
                        bail!("{}: \"{t}\"; amrcast writes raster products", r.at_attr(pp, "productType"));
                    }
                }
                let name = match r.token(pp, "productName")? {
                    Some(n) if !n.is_empty() => frame_pattern(&n),
                    _ => bail!(
                        "{}: missing (the output file name, e.g. \"out/shot.$F4.exr\")",
                        r.at_attr(pp, "productName")
                    ),
                };
                let cam = r.targets(pp, "camera")?.into_iter().next().or(settings_cam.clone());
                let res = r.resolution(pp)?.or(settings_res);
                read_vars(&r, pp, &mut out)?;
                for k in OUTPUT_KEYS {
                    if let Some(v) = r.to_toml(pp, &format!("amrcast:{k}"))? {
                        let _ = writeln!(out, "{k} = {v}");
                    }
                }
                (name, cam, res, base)
            }
            None => {
                (default_product_name(path, first, last), settings_cam.clone(), settings_res, settings_base.clone())
            }
        };
        let policy = base.policy.as_ref().map_or(ConformPolicy::ExpandAperture, |p| p.0);
        if let Some((par, at)) = &base.pixel_aspect {
            if *par != 1.0 && policy != ConformPolicy::AdjustPixelAspectRatio {
                bail!(
                    "{at}: {par}; amrcast writes square pixels: pixelAspectRatio must be 1 unless \
                     aspectRatioConformPolicy = \"adjustPixelAspectRatio\" (then the apertures set the pixel shape)"
                );
            }
        }
        let where_ = match product {
            Some(pp) => r.at_attr(pp, "camera"),
            None => match &settings_path {
                Some(sp) => r.at_attr(sp, "camera"),
                None => r.layer.clone(),
            },
        };
        let cam = match cam {
            Some(c) => c,
            None => match cameras.as_slice() {
                [one] => {
                    notes.push(format!("{where_}: no camera named; using the stage's only Camera {}", one.as_str()));
                    one.clone()
                }
                [] => bail!("{where_}: no camera, and the stage has no Camera prims"),
                many => bail!(
                    "{where_}: no camera named, and the stage has {} (name one: {})",
                    many.len(),
                    many.iter().map(|p| p.as_str()).collect::<Vec<_>>().join(", ")
                ),
            },
        };
        match r.type_name(&cam)? {
            Some(t) if t == "Camera" => {}
            other => bail!(
                "{where_}: {} {} (cameras on the stage: {})",
                cam.as_str(),
                if other.is_some() { "is not a Camera" } else { "is not a prim on the stage" },
                if cameras.is_empty() {
                    "none".into()
                } else {
                    cameras.iter().map(|p| p.as_str()).collect::<Vec<_>>().join(", ")
                }
            ),
        }
        let res = res.unwrap_or_else(|| {
            notes.push(format!(
                "{where_}: no resolution; using USD's default {}x{}",
                DEFAULT_RESOLUTION[0], DEFAULT_RESOLUTION[1]
            ));
            DEFAULT_RESOLUTION
        });
        let (key, table) = camera_table(&r, &cam, res, policy, first as f64, stage_name, &cameras, &where_)?;
        camera_tables.entry(key.clone()).or_insert(table);
        let _ = writeln!(out, "camera = {}\npath = {}", quote(&key), quote(&name));
        if !out.contains("\nframes = ") {
            let _ = writeln!(out, "frames = \"{first}-{last}\"");
        }
        outputs.push_str(&out);
        outputs.push('\n');
    }

    let mut toml = String::new();
    let _ = writeln!(toml, "# The scene amrcast reads from {} (docs/usd.md)\n", path.display());
    toml.push_str(&volume_toml);
    toml.push('\n');
    toml.push_str(&transfer);
    toml.push('\n');
    toml.push_str(&render);
    toml.push('\n');
    for t in camera_tables.values() {
        toml.push_str(t);
        toml.push('\n');
    }
    toml.push_str(&outputs);
    let _ = vdb;
    let scene = Scene::parse_quiet(&toml, path).with_context(|| {
        format!("{}: the scene the stage describes is not valid (as TOML:\n{toml})", path.display())
    })?;
    Ok(StageScene { scene, notes, toml })
}

/// What a RenderSettings or RenderProduct prim says of the image's shape,
/// with where it says it.
#[derive(Debug, Clone, Default)]
struct RenderBase {
    policy: Option<(ConformPolicy, String)>,
    pixel_aspect: Option<(f64, String)>,
}

/// UsdRenderSettingsBase's attributes (RenderSettings and RenderProduct).
const RENDER_BASE: [&str; 8] = [
    "camera",
    "resolution",
    "pixelAspectRatio",
    "aspectRatioConformPolicy",
    "dataWindowNDC",
    "disableMotionBlur",
    "disableDepthOfField",
    "instantaneousShutter",
];

/// `[[output]]` keys a RenderProduct may carry as `amrcast:KEY`.
const OUTPUT_KEYS: [&str; 10] = [
    "frames",
    "compression",
    "depth_opacity",
    "normalization",
    "normalization_metering",
    "normalization_percentile",
    "normalization_smoothing",
    "normalization_loop",
    "apply_normalization",
    "per_eye",
];

fn default_product_name(path: &Path, first: i64, last: i64) -> String {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("stage");
    if first == last {
        format!("{stem}.exr")
    } else {
        format!("{stem}.####.exr")
    }
}

/// orderedVars → `pixel` and `aovs`.
fn read_vars(r: &Reader, product: &sdf::Path, out: &mut String) -> anyhow::Result<()> {
    let vars = r.targets(product, "orderedVars")?;
    let mut pixel = None;
    let mut aovs = Vec::new();
    for v in &vars {
        match r.type_name(v)? {
            Some(t) if t == "RenderVar" => {}
            _ => bail!("{}: target {} is not a RenderVar", r.at_attr(product, "orderedVars"), v.as_str()),
        }
        r.check_properties(v, &["sourceName", "sourceType", "dataType"], &[])?;
        if let Some(t) = r.token(v, "sourceType")? {
            if t != "raw" {
                bail!("{}: \"{t}\"; amrcast's vars are \"raw\"", r.at_attr(v, "sourceType"));
            }
        }
        let source = r.token(v, "sourceName")?.unwrap_or_default();
        let ty = r.token(v, "dataType")?.unwrap_or_else(|| "color3f".into());
        match source.as_str() {
            "color" | "Ci" | "C" | "rgba" => {
                pixel = Some(match ty.as_str() {
                    "color4h" | "half4" => "half",
                    "color4f" | "float4" => "float",
                    other => bail!(
                        "{}: \"{other}\"; the colour var is RGBA: color4h (half) or color4f (float)",
                        r.at_attr(v, "dataType")
                    ),
                });
            }
            "alpha" | "a" => {} // alpha is the colour's A channel
            "depth" | "optical_depth" | "transmittance" => {
                if !matches!(ty.as_str(), "float" | "half") {
                    bail!("{}: \"{ty}\"; {source} is one float channel", r.at_attr(v, "dataType"));
                }
                aovs.push(source.clone());
            }
            other => bail!(
                "{}: \"{other}\" is not a var amrcast renders (expected color, alpha, depth, optical_depth, \
                 transmittance)",
                r.at_attr(v, "sourceName")
            ),
        }
    }
    if !vars.is_empty() && pixel.is_none() {
        bail!(
            "{}: no colour var (sourceName \"color\"); amrcast always writes RGBA",
            r.at_attr(product, "orderedVars")
        );
    }
    let _ = writeln!(out, "pixel = \"{}\"", pixel.unwrap_or("half"));
    if !aovs.is_empty() {
        let _ = writeln!(out, "aovs = [{}]", aovs.iter().map(|a| quote(a)).collect::<Vec<_>>().join(", "));
    }
    Ok(())
}

/// The `[camera.*]` table for a product camera: a Camera, or the stereo
/// pair its stereoRole makes it part of; its apertures fitted by `policy`.
#[allow(clippy::too_many_arguments)]
fn camera_table(
    r: &Reader,
    cam: &sdf::Path,
    res: [usize; 2],
    policy: ConformPolicy,
    time: f64,
    stage_name: &str,
    cameras: &[sdf::Path],
    where_: &str,
) -> anyhow::Result<(String, String)> {
    // Each camera is read here first, so that its errors name the product
    // (the scene below would read it again, behind the TOML it makes).
    let check =
        |c: &sdf::Path| -> anyhow::Result<()> {
            r.file.camera(c.as_str())?.sample(time)?.camera(1.0, res, policy).with_context(|| {
                format!("{where_}: camera {} at {}x{} (time code {time})", c.as_str(), res[0], res[1])
            })?;
            Ok(())
        };
    let role = r.token(cam, "stereoRole")?.unwrap_or_else(|| "mono".into());
    let fit = match policy {
        ConformPolicy::AdjustPixelAspectRatio => String::new(),
        p => format!("aspect_ratio_conform_policy = \"{}\"\n", p.token()),
    };
    let key = |s: &str| {
        let k = format!("{}_{}x{}", s.trim_start_matches('/').replace('/', "_"), res[0], res[1]);
        match policy {
            ConformPolicy::AdjustPixelAspectRatio => k,
            p => format!("{k}_{}", p.token()),
        }
    };
    match role.as_str() {
        "mono" => {
            check(cam)?;
            Ok((
                key(cam.as_str()),
                format!(
                    "[camera.{}]\ntype = \"Camera\"\nusd = {}\nprim = {}\nresolution = [{}, {}]\n{fit}",
                    quote(&key(cam.as_str())),
                    quote(stage_name),
                    quote(cam.as_str()),
                    res[0],
                    res[1]
                ),
            ))
        }
        "left" | "right" => {
            let other = if role == "left" { "right" } else { "left" };
            let parent = cam.parent();
            let mut partners = Vec::new();
            for c in cameras {
                if c != cam && c.parent() == parent && r.token(c, "stereoRole")?.as_deref() == Some(other) {
                    partners.push(c.clone());
                }
            }
            let partner = match partners.as_slice() {
                [p] => p.clone(),
                [] => bail!(
                    "{}: stereoRole = \"{role}\" but no sibling Camera has stereoRole = \"{other}\"; a stereo \
                     product needs both eyes under one parent",
                    r.at_attr(cam, "stereoRole")
                ),
                many => bail!(
                    "{}: several sibling Cameras have stereoRole = \"{other}\" ({})",
                    r.at_attr(cam, "stereoRole"),
                    many.iter().map(|p| p.as_str()).collect::<Vec<_>>().join(", ")
                ),
            };
            let (l, rr) = if role == "left" { (cam.clone(), partner) } else { (partner, cam.clone()) };
            check(&l)?;
            check(&rr)?;
            let k = key(&format!("{}_stereo", l.as_str()));
            Ok((
                k.clone(),
                format!(
                    "[camera.{}]\ntype = \"StereoPair\"\nusd = {}\nleft = {}\nright = {}\nresolution = [{}, {}]\n{fit}",
                    quote(&k),
                    quote(stage_name),
                    quote(l.as_str()),
                    quote(rr.as_str()),
                    res[0],
                    res[1]
                ),
            ))
        }
        other => bail!("{}: \"{other}\"; expected mono, left or right", r.at_attr(cam, "stereoRole")),
    }
}

/// The Volume's fields → `[volume]` (file, field, max_level), checked
/// against the `.vdb`.
fn read_volume(r: &Reader, vol: &sdf::Path, dir: &Path, time: f64) -> anyhow::Result<(String, PathBuf)> {
    let mut fields: Vec<(String, sdf::Path)> = Vec::new();
    for name in r.properties(vol)? {
        if let Some(f) = name.strip_prefix("field:") {
            let t = r.targets(vol, &name)?;
            if t.is_empty() {
                // Blocked (`= None`, as an override layer drops a field a
                // DCC exported): no field, as UsdVol reads it.
                continue;
            }
            let [target] = t.as_slice() else {
                bail!("{}: expected one target, found {}", r.at_attr(vol, &name), t.len());
            };
            fields.push((f.to_string(), target.clone()));
        }
    }
    if fields.is_empty() {
        bail!("{}: no field:* relationships; expected OpenVDBAsset fields of an amrcast .vdb", r.at(vol));
    }
    let mut file: Option<(PathBuf, String)> = None;
    let mut grids: Vec<(String, String)> = Vec::new(); // (grid name, rel name)
    for (rel, target) in &fields {
        let relname = format!("field:{rel}");
        match r.type_name(target)? {
            Some(t) if t == "OpenVDBAsset" => {}
            Some(t) => bail!(
                "{}: {} is a {}; amrcast reads OpenVDBAsset fields",
                r.at_attr(vol, &relname),
                target.as_str(),
                if t.is_empty() { "typeless prim" } else { &t }
            ),
            None => bail!("{}: {} is not a prim on the stage", r.at_attr(vol, &relname), target.as_str()),
        }
        r.check_properties(
            target,
            &[
                "filePath",
                "fieldName",
                "fieldIndex",
                "fieldDataType",
                "purpose",
                "visibility",
                "vectorDataRoleHint",
                "xformOpOrder",
                "proxyPrim",
                "extent",
            ],
            &[],
        )?;
        if let Some(v) = r.value(target, "fieldIndex")? {
            if crate::usd::xform::scalar(&v) != Some(0.0) {
                bail!("{}: {v:?}; amrcast picks grids by fieldName", r.at_attr(target, "fieldIndex"));
            }
        }
        if let Some(t) = r.token(target, "fieldDataType")? {
            if t != "float" {
                bail!("{}: \"{t}\"; amrcast's level grids are float", r.at_attr(target, "fieldDataType"));
            }
        }
        let asset = match r.value(target, "filePath")? {
            Some(sdf::Value::AssetPath(a)) => a,
            Some(v) => bail!("{}: {v:?}; expected an asset path", r.at_attr(target, "filePath")),
            None => bail!("{}: missing (the .vdb)", r.at_attr(target, "filePath")),
        };
        let asset_str = format!("{asset:?}");
        let rel_path = asset_path_string(&asset).unwrap_or(asset_str);
        // Relative asset paths are relative to the layer that authors them.
        let layer_dir = r
            .stage()
            .attribute(target.append_property("filePath")?)
            .property_stack()
            .ok()
            .and_then(|s| s.into_iter().next())
            .map(|(l, _)| PathBuf::from(l))
            .and_then(|l| l.parent().map(Path::to_path_buf))
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or_else(|| dir.to_path_buf());
        let resolved = layer_dir.join(&rel_path);
        if !resolved.is_file() {
            bail!(
                "{}: @{rel_path}@ resolves to {}, which does not exist",
                r.at_attr(target, "filePath"),
                resolved.display()
            );
        }
        match &file {
            None => file = Some((resolved.clone(), rel_path.clone())),
            Some((f, _)) if same_file(f, &resolved) => {}
            Some((f, _)) => bail!(
                "{}: {} is not {}; amrcast renders the grids of one .vdb",
                r.at_attr(target, "filePath"),
                resolved.display(),
                f.display()
            ),
        }
        let grid = r.token(target, "fieldName")?.unwrap_or_else(|| rel.clone());
        grids.push((grid, format!("{} ({})", r.at_attr(target, "fieldName"), relname)));
    }
    let (vdb, _) = file.unwrap();
    let (_f, stored) = crate::vdbio::read_layout(&vdb)?;
    // Which field: the one whose level-0 grid is referenced.
    let field =
        stored.fields.iter().find(|f| grids.iter().any(|(g, _)| f.grids.first() == Some(g))).ok_or_else(|| {
            anyhow!(
                "{}: the fields ({}) include no level-0 grid of {} (its fields: {})",
                r.at(vol),
                grids.iter().map(|g| g.0.as_str()).collect::<Vec<_>>().join(", "),
                vdb.display(),
                stored.fields.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(", ")
            )
        })?;
    let mut levels = Vec::new();
    for (g, at) in &grids {
        match field.grids.iter().position(|x| x == g) {
            Some(l) => levels.push(l),
            None => {
                let all: Vec<&str> = stored.fields.iter().flat_map(|f| f.grids.iter().map(String::as_str)).collect();
                bail!(
                    "{at}: \"{g}\" is not a level grid of field \"{}\" in {} (its grids: {})",
                    field.name,
                    vdb.display(),
                    all.join(", ")
                );
            }
        }
    }
    levels.sort_unstable();
    levels.dedup();
    let max = levels.len() - 1;
    if levels != (0..=max).collect::<Vec<_>>() {
        bail!(
            "{}: the fields reference levels {levels:?} of \"{}\"; expected levels 0..L without gaps",
            r.at(vol),
            field.name
        );
    }
    // The Volume's transform must be the .vdb's world → dataset map.
    let m = crate::usd::xform::local_to_world(r.stage(), vol, time).with_context(|| r.at(vol))?;
    let want = super::export_usd::vdb_to_dataset(&stored.world);
    let scale = want.iter().flatten().fold(1.0f64, |a, &b| a.max(b.abs()));
    let off =
        (0..4).flat_map(|i| (0..4).map(move |j| (i, j))).map(|(i, j)| (m[i][j] - want[i][j]).abs()).fold(0.0, f64::max);
    if off > 1e-12 * scale {
        bail!(
            "{}: the Volume's world transform {m:?} is not the .vdb's world-to-dataset map {want:?}; amrcast \
             renders the data where the .vdb puts it (move the cameras instead)",
            r.at(vol)
        );
    }
    let file_toml = vdb.to_str().with_context(|| format!("{} is not UTF-8", vdb.display()))?;
    // The file's real path: the same scene text (and scene hash) however
    // the stage was named and from whichever directory.
    let abs = match std::fs::canonicalize(&vdb) {
        Ok(real) => real,
        Err(_) if vdb.is_absolute() => vdb.clone(),
        Err(_) => std::env::current_dir()?.join(&vdb),
    };
    let abs = abs.to_str().context("path not UTF-8")?.to_string();
    let _ = file_toml;
    let mut toml = format!("[volume]\nfile = {}\nfield = {}\nmax_level = {max}\n", quote(&abs), quote(&field.name));
    if let Some(rec) = r.token(vol, "amrcast:reconstruction")? {
        // Checked here, where the attribute can be named (the scene's own
        // parse would point into the generated TOML).
        toml::Value::String(rec.clone())
            .try_into::<super::schema::ReconstructionSpec>()
            .map_err(|e| anyhow!("{}: {e}", r.at_attr(vol, "amrcast:reconstruction")))?;
        toml.push_str(&format!("reconstruction = {}\n", quote(&rec)));
    }
    Ok((toml, vdb))
}

fn asset_path_string(a: &sdf::AssetPath) -> Option<String> {
    let s = a.asset_path();
    if s.is_empty() {
        None
    } else {
        Some(s.to_string())
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// `amrcast:transfer:*` → `[transfer]` (layers and points are parallel
/// arrays, `layers:colormap` "" meaning the layer's `color`).
fn read_transfer(r: &Reader, vol: &sdf::Path) -> anyhow::Result<String> {
    const SCALARS: [&str; 7] =
        ["scale", "range", "mode", "table_size", "colormap:name", "colormap:emission", "colormap:absorption"];
    const LAYERS: [&str; 6] = ["center", "width", "emission", "absorption", "color", "colormap"];
    const POINTS: [&str; 3] = ["value", "emission", "absorption"];
    let mut top = toml::Table::new();
    let mut colormap = toml::Table::new();
    let mut layers: BTreeMap<&str, Vec<Toml>> = BTreeMap::new();
    let mut points: BTreeMap<&str, Vec<Toml>> = BTreeMap::new();
    let mut any = false;
    for name in r.properties(vol)? {
        let Some(key) = name.strip_prefix("amrcast:transfer:") else {
            if name.starts_with("amrcast:") && name != "amrcast:preview" && name != "amrcast:reconstruction" {
                bail!(
                    "{}: unknown amrcast attribute on a Volume (expected amrcast:transfer:*, amrcast:reconstruction, \
                     amrcast:preview)",
                    r.at_attr(vol, &name)
                );
            }
            continue;
        };
        any = true;
        let value = r.to_toml(vol, &name)?.unwrap_or(Toml::Array(vec![]));
        let unknown = || {
            anyhow!(
                "{}: unknown transfer-function input (expected amrcast:transfer: {}, layers:{{{}}}, points:{{{}}}; \
                 docs/usd.md)",
                r.at_attr(vol, &name),
                SCALARS.join(", "),
                LAYERS.join(","),
                POINTS.join(",")
            )
        };
        if let Some(k) = key.strip_prefix("layers:") {
            let k = LAYERS.iter().find(|x| **x == k).ok_or_else(unknown)?;
            let Toml::Array(a) = value else {
                bail!("{}: expected an array (one entry per layer)", r.at_attr(vol, &name))
            };
            layers.insert(k, a);
        } else if let Some(k) = key.strip_prefix("points:") {
            let k = POINTS.iter().find(|x| **x == k).ok_or_else(unknown)?;
            let Toml::Array(a) = value else {
                bail!("{}: expected an array (one entry per point)", r.at_attr(vol, &name))
            };
            points.insert(k, a);
        } else if let Some(k) = key.strip_prefix("colormap:") {
            if !SCALARS.contains(&key) {
                return Err(unknown());
            }
            colormap.insert(k.to_string(), value);
        } else {
            if !SCALARS.contains(&key) {
                return Err(unknown());
            }
            top.insert(key.to_string(), value);
        }
    }
    if !any {
        bail!(
            "{}: no transfer function (amrcast:transfer:* attributes, docs/usd.md); amrcast needs one to render",
            r.at(vol)
        );
    }
    if !colormap.is_empty() {
        top.insert("colormap".into(), Toml::Table(colormap));
    }
    for (name, cols, what) in [("layers", &layers, "layer"), ("points", &points, "point")] {
        if cols.is_empty() {
            continue;
        }
        let n = cols.values().map(Vec::len).max().unwrap_or(0);
        if let Some((k, v)) = cols.iter().find(|(_, v)| v.len() != n) {
            bail!(
                "{}: {} entries where other {name} arrays have {n} (one per {what})",
                r.at_attr(vol, &format!("amrcast:transfer:{name}:{k}")),
                v.len()
            );
        }
        let mut rows = Vec::new();
        for i in 0..n {
            let mut t = toml::Table::new();
            for (k, v) in cols.iter() {
                let x = v[i].clone();
                if name == "layers" && *k == "colormap" && x.as_str() == Some("") {
                    continue;
                }
                if name == "layers" && *k == "color" {
                    let cm = cols.get("colormap").and_then(|c| c[i].as_str()).unwrap_or("");
                    if !cm.is_empty() {
                        continue;
                    }
                }
                t.insert(k.to_string(), x);
            }
            rows.push(Toml::Table(t));
        }
        top.insert(name.into(), Toml::Array(rows));
    }
    let mut doc = toml::Table::new();
    doc.insert("transfer".into(), Toml::Table(top));
    let text = toml::to_string(&doc).context("transfer function")?;
    // Check it here, so an error names the Volume rather than the TOML.
    let spec = doc["transfer"].clone().try_into::<crate::transfer::TransferSpec>();
    match spec {
        Ok(spec) => {
            crate::transfer::TransferFunction::from_spec(&spec)
                .with_context(|| format!("{}: amrcast:transfer:*", r.at(vol)))?;
            for w in spec.warnings() {
                crate::monitor::warn(&format!("{}: amrcast:transfer:*: {w}", r.at(vol)));
            }
            Ok(text)
        }
        Err(e) => bail!("{}: amrcast:transfer:*: {e}", r.at(vol)),
    }
}
