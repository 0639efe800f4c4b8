//! `amrcast preview`: pictures a person can look at, made from the EXR
//! frames a render writes.
//!
//! Each input frame (mono, or a stereo multi-view file) goes through the
//! display transform of [`super::display`] and becomes one of: a single eye,
//! the two eyes side by side or over-under, a red–cyan Dubois anaglyph, or
//! per-eye dome masters; the sequence can also be laid out as a contact
//! sheet. Files are 8- or 16-bit PNG or TIFF, written atomically.
//! docs/compositing.md ("Previews and the display transform") is the user's
//! description; this module is the code.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ::exr::meta::attribute::{AttributeValue, Text};
use ::image::{ImageBuffer, ImageFormat, Rgb};
use anyhow::{bail, ensure, Context};
use rayon::prelude::*;

use super::display::{encode, exposure_scale, quantize_u16, quantize_u8};
use super::exr::read_exr_views;
use super::image::Image;
use crate::atomic::TempTarget;
use crate::scene::expand_frame;

/// The EXR header attribute (`float`, or `double`) holding a frame's
/// normalisation scale; used when neither `--scale` nor `--normalization`
/// is given.
pub const NORMALIZATION_ATTRIBUTE: &str = "amrcast.normalization.scale";

/// The EXR header attribute (`int`) that, when non-zero, says the pixels
/// already carry the normalisation scale; the preview then applies none.
pub const NORMALIZATION_APPLIED_ATTRIBUTE: &str = "amrcast.normalization.applied";

/// Dubois' least-squares red–cyan anaglyph matrix for the left eye
/// (E. Dubois, "Conversion of a stereo pair to anaglyph with the
/// least-squares projection method", University of Ottawa, March 2009).
/// Row = output R, G, B; column = the eye's linear R, G, B.
pub const DUBOIS_LEFT: [[f32; 3]; 3] = [[0.437, 0.449, 0.164], [-0.062, -0.062, -0.024], [-0.048, -0.050, -0.017]];

/// Dubois' least-squares red–cyan matrix for the right eye (same source).
pub const DUBOIS_RIGHT: [[f32; 3]; 3] = [[-0.011, -0.032, -0.007], [0.377, 0.761, 0.009], [-0.026, -0.093, 1.234]];

/// Black border between and around the tiles of a contact sheet, pixels.
pub const SHEET_GAP: usize = 4;

/// Linear value of the contact sheet's background (dark grey: sRGB 39/255).
pub const SHEET_BACKGROUND: f32 = 0.02;

/// What a preview shows of each frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Red–cyan anaglyph (Dubois least-squares matrices); needs stereo.
    Anaglyph,
    /// Left eye | right eye, each at full size (2W x H); needs stereo.
    SideBySide,
    /// Left eye above the right eye (W x 2H); needs stereo.
    OverUnder,
    /// The left eye (a mono file's only view).
    Left,
    /// The right eye; needs stereo.
    Right,
    /// One square dome master per eye, black outside the inscribed circle.
    Dome,
}

/// Output file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Png,
    Tiff,
}

/// Bits per channel of the written pictures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Bits {
    #[value(name = "8")]
    Eight,
    #[value(name = "16")]
    Sixteen,
}

/// Arguments of `amrcast preview` (also usable from code; see [`run`]).
#[derive(Clone, Debug, clap::Args)]
pub struct PreviewArgs {
    /// EXR frames, mono or stereo (multi-view); several make a sequence.
    #[arg(required = true, value_name = "FRAME")]
    pub frames: Vec<PathBuf>,
    /// What to make of each frame.
    #[arg(long, value_enum, default_value_t = Mode::Left)]
    pub mode: Mode,
    /// Output picture. A run of # becomes the frame number (the last run
    /// of digits in the input's name, else its 1-based position), required
    /// with several inputs. Dome: {eye} becomes left/right, else _left /
    /// _right goes before the name's first '.' or '#'.
    #[arg(short, long, value_name = "OUT")]
    pub output: Option<String>,
    /// File format (default: from the output's extension: .png, .tif, .tiff).
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Bits per channel of every file written.
    #[arg(long, value_enum, default_value_t = Bits::Eight)]
    pub bits: Bits,
    /// Normalisation scale for every frame (instead of --normalization or
    /// the EXR's amrcast.normalization.scale attribute).
    #[arg(long, value_name = "S", conflicts_with = "normalization")]
    pub scale: Option<f32>,
    /// Normalisation sidecar (JSON): {"frames": {"<frame>": {"scale": S}},
    /// "scale": S} (the top-level scale is the fallback; "applied": true
    /// means the pixels already carry it).
    #[arg(long, value_name = "FILE.json")]
    pub normalization: Option<PathBuf>,
    /// Extra exposure in stops: multiplies by 2^EV.
    #[arg(long, value_name = "EV", default_value_t = 0.0, allow_negative_numbers = true)]
    pub exposure: f32,
    /// Also write a contact sheet of all frames (PNG or TIFF, by extension).
    #[arg(long, value_name = "OUT")]
    pub contact_sheet: Option<PathBuf>,
    /// Columns of the contact sheet (default: ceil(sqrt(frames))).
    #[arg(long, value_name = "N", requires = "contact_sheet")]
    pub columns: Option<usize>,
    /// Largest side of a contact-sheet tile, pixels (frames shrink by a
    /// whole factor, box filtered).
    #[arg(long, value_name = "PIXELS", default_value_t = 256)]
    pub tile_size: usize,
    /// Print nothing.
    #[arg(short, long)]
    pub quiet: bool,
}

impl PreviewArgs {
    /// Defaults for `frames`, as the command line has them.
    pub fn new(frames: Vec<PathBuf>) -> PreviewArgs {
        PreviewArgs {
            frames,
            mode: Mode::Left,
            output: None,
            format: None,
            bits: Bits::Eight,
            scale: None,
            normalization: None,
            exposure: 0.0,
            contact_sheet: None,
            columns: None,
            tile_size: 256,
            quiet: false,
        }
    }
}

/// Display-referred linear RGB (scaled, composited over black, before the
/// OETF), row-major, row 0 = top.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[f32; 3]>,
}

impl Picture {
    /// A picture filled with one colour.
    pub fn filled(width: usize, height: usize, rgb: [f32; 3]) -> Picture {
        Picture { width, height, rgb: vec![rgb; width * height] }
    }
}

/// Makes every picture `args` asks for; returns the files written, in input
/// order (the contact sheet last).
pub fn run(args: &PreviewArgs) -> anyhow::Result<Vec<PathBuf>> {
    ensure!(!args.frames.is_empty(), "no input frames");
    ensure!(
        args.output.is_some() || args.contact_sheet.is_some(),
        "nothing to write: give -o OUT and/or --contact-sheet OUT"
    );
    if let Some(s) = args.scale {
        ensure!(s.is_finite() && s > 0.0, "--scale must be a positive finite number, not {s}");
    }
    ensure!(args.exposure.is_finite(), "--exposure must be finite, not {}", args.exposure);
    ensure!(args.tile_size > 0, "--tile-size must be at least 1");
    ensure!(args.columns != Some(0), "--columns must be at least 1");

    let format = args.output.as_deref().map(|o| output_format(Path::new(o), args.format)).transpose()?;
    let sheet_format = args.contact_sheet.as_deref().map(|p| output_format(p, None)).transpose()?;
    let numbers: Vec<i64> =
        args.frames.iter().enumerate().map(|(i, p)| frame_number(p).unwrap_or(i as i64 + 1)).collect();

    // plan every name first: a naming mistake costs no work
    let mut bases: Vec<Option<String>> = vec![None; args.frames.len()];
    if let Some(out) = &args.output {
        if args.frames.len() > 1 && !out.contains('#') {
            bail!(
                "{} input frames but -o {out} has no run of # for the frame number \
                 (e.g. -o previews/shot.####.png)",
                args.frames.len()
            );
        }
        let mut seen: HashMap<String, usize> = HashMap::new();
        for (i, n) in numbers.iter().enumerate() {
            let name = expand_frame(out, *n);
            if let Some(j) = seen.insert(name.clone(), i) {
                bail!(
                    "{} and {} both have frame number {n}, so both would write {name}",
                    args.frames[j].display(),
                    args.frames[i].display()
                );
            }
            if args.contact_sheet.as_deref() == Some(Path::new(&name)) {
                bail!("the contact sheet {name} would overwrite a preview frame");
            }
            bases[i] = Some(out.clone());
        }
    }
    let sidecar = args.normalization.as_deref().map(Normalization::load).transpose()?;

    let want_tiles = args.contact_sheet.is_some();
    let done: Vec<(Vec<PathBuf>, Option<Picture>)> = (0..args.frames.len())
        .into_par_iter()
        .map(|i| {
            let job = FrameJob { path: &args.frames[i], number: numbers[i], pattern: bases[i].as_deref() };
            job.run(args, format, sidecar.as_ref(), want_tiles)
        })
        .collect::<anyhow::Result<_>>()?;

    let mut written = Vec::new();
    let mut tiles = Vec::new();
    for (files, tile) in done {
        written.extend(files);
        tiles.extend(tile);
    }
    if let (Some(path), Some(fmt)) = (&args.contact_sheet, sheet_format) {
        let columns = args.columns.unwrap_or_else(|| (tiles.len() as f64).sqrt().ceil() as usize);
        write_picture(path, &contact_sheet(&tiles, columns), fmt, args.bits)?;
        written.push(path.clone());
    }
    Ok(written)
}

struct FrameJob<'a> {
    path: &'a Path,
    number: i64,
    /// The `-o` pattern, before `#` and eye expansion.
    pattern: Option<&'a str>,
}

impl FrameJob<'_> {
    fn run(
        &self,
        args: &PreviewArgs,
        format: Option<Format>,
        sidecar: Option<&Normalization>,
        want_tile: bool,
    ) -> anyhow::Result<(Vec<PathBuf>, Option<Picture>)> {
        let views = read_exr_views(self.path)?;
        for (view, im) in &views {
            check_finite(im).with_context(|| match view.is_empty() {
                true => self.path.display().to_string(),
                false => format!("{} (view {view})", self.path.display()),
            })?;
        }
        let norm = match (args.scale, sidecar) {
            (Some(s), _) => s,
            (None, Some(n)) => n.scale_for(self.number).with_context(|| format!("{}", self.path.display()))?,
            (None, None) => header_scale(self.path)?,
        };
        let s = exposure_scale(norm, args.exposure);
        let pictures = compose(args.mode, &views, s).with_context(|| format!("{}", self.path.display()))?;
        let mut written = Vec::new();
        if let (Some(pattern), Some(format)) = (self.pattern, format) {
            for (eye, pic) in &pictures {
                let pattern = if args.mode == Mode::Dome { eye_pattern(pattern, eye) } else { pattern.to_string() };
                let out = PathBuf::from(expand_frame(&pattern, self.number));
                write_picture(&out, pic, format, args.bits)?;
                written.push(out);
            }
        }
        let tile = want_tile.then(|| {
            let first = &pictures[0].1;
            downscale(first, tile_factor(first.width, first.height, args.tile_size))
        });
        Ok((written, tile))
    }
}

/// The frame number of an input: the last run of ASCII digits in its file
/// name without the extension (`zoom_stereo.0042.exr` → 42).
pub fn frame_number(path: &Path) -> Option<i64> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// A dome master's file-name pattern for one eye: `{eye}` replaced by the
/// eye (`mono` for a mono frame), else `_<eye>` inserted before the first
/// `.` or `#` of the file name (`dome.####.png` → `dome_left.####.png`);
/// a mono frame (eye `""`) keeps the pattern as it is.
pub fn eye_pattern(pattern: &str, eye: &str) -> String {
    if pattern.contains("{eye}") {
        return pattern.replace("{eye}", if eye.is_empty() { "mono" } else { eye });
    }
    if eye.is_empty() {
        return pattern.to_string();
    }
    let name_start = pattern.rfind('/').map_or(0, |i| i + 1);
    let name = &pattern[name_start..];
    let cut = name_start + name.find(['.', '#']).unwrap_or(name.len());
    format!("{}_{eye}{}", &pattern[..cut], &pattern[cut..])
}

/// The format `--format` names, else the one `path`'s extension implies;
/// an error when they disagree or neither says.
fn output_format(path: &Path, asked: Option<Format>) -> anyhow::Result<Format> {
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    let implied = match ext.as_deref() {
        Some("png") => Some(Format::Png),
        Some("tif" | "tiff") => Some(Format::Tiff),
        _ => None,
    };
    match (asked, implied) {
        (Some(a), Some(i)) if a != i => {
            bail!("{}: the extension says {i:?} but --format says {a:?}", path.display())
        }
        (Some(a), _) => Ok(a),
        (None, Some(i)) => Ok(i),
        (None, None) => {
            bail!("{}: cannot tell the format from the extension; use .png or .tif, or --format", path.display())
        }
    }
}

fn check_finite(im: &Image) -> anyhow::Result<()> {
    for (i, px) in im.rgba.iter().enumerate() {
        if let Some(c) = px.iter().position(|v| !v.is_finite()) {
            bail!(
                "pixel (x={}, y={}) channel {} is {}; refusing to preview non-finite values",
                i % im.width,
                i / im.width,
                ["R", "G", "B", "A"][c],
                px[c]
            );
        }
    }
    Ok(())
}

/// The normalisation factor an EXR file's header asks for: its
/// [`NORMALIZATION_ATTRIBUTE`], or 1 when that is absent or when
/// [`NORMALIZATION_APPLIED_ATTRIBUTE`] is non-zero (already applied).
pub fn header_scale(path: &Path) -> anyhow::Result<f32> {
    let meta = ::exr::meta::MetaData::read_from_file(path, false)
        .map_err(|e| anyhow::anyhow!("cannot read {}: EXR decoder: {e}", path.display()))?;
    let find = |name: &str| {
        let key = Text::from(name);
        meta.headers
            .iter()
            .flat_map(|h| [&h.own_attributes.other, &h.shared_attributes.other])
            .find_map(|attrs| attrs.get(&key))
    };
    let number = |name: &str| -> anyhow::Result<Option<f64>> {
        Ok(match find(name) {
            None => None,
            Some(AttributeValue::F32(f)) => Some(f64::from(*f)),
            Some(AttributeValue::F64(d)) => Some(*d),
            Some(AttributeValue::I32(i)) => Some(f64::from(*i)),
            Some(other) => bail!(
                "{}: attribute {name} is a {}, expected a number",
                path.display(),
                String::from_utf8_lossy(other.kind_name())
            ),
        })
    };
    if number(NORMALIZATION_APPLIED_ATTRIBUTE)?.is_some_and(|a| a != 0.0) {
        return Ok(1.0);
    }
    match number(NORMALIZATION_ATTRIBUTE)? {
        None => Ok(1.0),
        Some(s) => {
            let s = s as f32;
            ensure!(
                s.is_finite() && s > 0.0,
                "{}: attribute {NORMALIZATION_ATTRIBUTE} is {s}; a scale must be positive and finite",
                path.display()
            );
            Ok(s)
        }
    }
}

/// A normalisation sidecar: `{"frames": {"<frame number>": {"scale": S}, …},
/// "scale": S, "applied": false}`; all keys optional, other keys ignored.
/// A frame's scale is its entry's, else the top-level one; `"applied":
/// true` (the pixels already carry the scales) makes every scale 1.
#[derive(Clone, Debug, PartialEq)]
pub struct Normalization {
    pub path: PathBuf,
    pub frames: HashMap<i64, f32>,
    pub scale: Option<f32>,
    pub applied: bool,
}

impl Normalization {
    pub fn load(path: &Path) -> anyhow::Result<Normalization> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Normalization::parse(&text, path).with_context(|| format!("normalisation file {}", path.display()))
    }

    pub fn parse(text: &str, path: &Path) -> anyhow::Result<Normalization> {
        let v: serde_json::Value = serde_json::from_str(text).context("not valid JSON")?;
        let root = v.as_object().context("expected a JSON object")?;
        let scale_of = |v: &serde_json::Value, what: &str| -> anyhow::Result<f32> {
            let s = v.as_f64().with_context(|| format!("{what}: expected a number, found {v}"))? as f32;
            ensure!(s.is_finite() && s > 0.0, "{what} is {s}; a scale must be positive and finite");
            Ok(s)
        };
        let scale = root.get("scale").map(|s| scale_of(s, "\"scale\"")).transpose()?;
        let applied = match root.get("applied") {
            None => false,
            Some(a) => a.as_bool().with_context(|| format!("\"applied\": expected true or false, found {a}"))?,
        };
        let mut frames = HashMap::new();
        if let Some(f) = root.get("frames") {
            let f = f.as_object().context("\"frames\": expected an object keyed by frame number")?;
            for (k, entry) in f {
                let n: i64 =
                    k.trim().parse().with_context(|| format!("\"frames\": key {k:?} is not a frame number"))?;
                let s = entry.get("scale").with_context(|| format!("frame {k}: no \"scale\""))?;
                ensure!(
                    frames.insert(n, scale_of(s, &format!("frame {k} scale"))?).is_none(),
                    "frame {n} is listed twice"
                );
            }
        }
        Ok(Normalization { path: path.to_path_buf(), frames, scale, applied })
    }

    /// The scale to apply to frame `n` (1 when already applied).
    pub fn scale_for(&self, n: i64) -> anyhow::Result<f32> {
        if self.applied {
            return Ok(1.0);
        }
        self.frames.get(&n).copied().or(self.scale).with_context(|| {
            format!("normalisation file {} has no entry for frame {n} and no top-level \"scale\"", self.path.display())
        })
    }
}

/// The picture(s) `mode` makes of one frame's views, RGB scaled by `s`:
/// one `("", picture)`, or for [`Mode::Dome`] one `(eye, picture)` per eye
/// (`"left"`, `"right"`; `""` for a mono frame).
pub fn compose(mode: Mode, views: &[(String, Image)], s: f32) -> anyhow::Result<Vec<(String, Picture)>> {
    let named = |name: &str| views.iter().find(|(v, _)| v == name).map(|(_, im)| im);
    let left = named("left").or(views.first().map(|(_, im)| im)).context("the file has no view")?;
    let right = named("right").or(views.get(1).map(|(_, im)| im));
    let stereo = || -> anyhow::Result<(&Image, &Image)> {
        let r = right.with_context(|| {
            format!("--mode {} needs a stereo (multi-view) file; this one is mono", mode_name(mode))
        })?;
        ensure!(
            (left.width, left.height) == (r.width, r.height),
            "left view is {}x{} but right view is {}x{}",
            left.width,
            left.height,
            r.width,
            r.height
        );
        Ok((left, r))
    };
    let one = |p: Picture| Ok(vec![(String::new(), p)]);
    match mode {
        Mode::Left => one(linear(left, s)),
        Mode::Right => one(linear(stereo()?.1, s)),
        Mode::SideBySide => {
            let (l, r) = stereo()?;
            let (w, h) = (l.width, l.height);
            let mut p = Picture::filled(2 * w, h, [0.0; 3]);
            for y in 0..h {
                for (x, out) in p.rgb[y * 2 * w..(y + 1) * 2 * w].iter_mut().enumerate() {
                    let px = if x < w { l.rgba[y * w + x] } else { r.rgba[y * w + x - w] };
                    *out = scaled(px, s);
                }
            }
            one(p)
        }
        Mode::OverUnder => {
            let (l, r) = stereo()?;
            let rgb = l.rgba.iter().chain(&r.rgba).map(|px| scaled(*px, s)).collect();
            one(Picture { width: l.width, height: 2 * l.height, rgb })
        }
        Mode::Anaglyph => {
            let (l, r) = stereo()?;
            let rgb = l.rgba.iter().zip(&r.rgba).map(|(a, b)| anaglyph(scaled(*a, s), scaled(*b, s))).collect();
            one(Picture { width: l.width, height: l.height, rgb })
        }
        Mode::Dome => {
            let eyes: Vec<(&str, &Image)> = match right {
                Some(r) => vec![("left", left), ("right", r)],
                None => vec![("", left)],
            };
            eyes.into_iter()
                .map(|(eye, im)| {
                    ensure!(
                        im.width == im.height,
                        "dome masters are square, but this frame is {}x{} (render a fisheye camera \
                         with a square resolution)",
                        im.width,
                        im.height
                    );
                    let mut p = linear(im, s);
                    circle_mask(&mut p);
                    Ok((eye.to_string(), p))
                })
                .collect()
        }
    }
}

fn mode_name(mode: Mode) -> String {
    use clap::ValueEnum;
    mode.to_possible_value().map(|v| v.get_name().to_string()).unwrap_or_default()
}

fn scaled(px: [f32; 4], s: f32) -> [f32; 3] {
    [px[0] * s, px[1] * s, px[2] * s]
}

/// Premultiplied RGBA over black (= its RGB), times `s`.
fn linear(im: &Image, s: f32) -> Picture {
    Picture { width: im.width, height: im.height, rgb: im.rgba.iter().map(|px| scaled(*px, s)).collect() }
}

/// `DUBOIS_LEFT · left + DUBOIS_RIGHT · right`, in linear light.
pub fn anaglyph(left: [f32; 3], right: [f32; 3]) -> [f32; 3] {
    let mut out = [0.0; 3];
    for (o, (ml, mr)) in out.iter_mut().zip(DUBOIS_LEFT.iter().zip(&DUBOIS_RIGHT)) {
        *o = (0..3).map(|c| ml[c] * left[c] + mr[c] * right[c]).sum();
    }
    out
}

/// Blackens every pixel whose centre lies outside the circle inscribed in
/// the (square) picture.
pub fn circle_mask(p: &mut Picture) {
    let (cx, cy) = (p.width as f64 / 2.0, p.height as f64 / 2.0);
    let r2 = cx.min(cy).powi(2);
    for (i, px) in p.rgb.iter_mut().enumerate() {
        let dx = (i % p.width) as f64 + 0.5 - cx;
        let dy = (i / p.width) as f64 + 0.5 - cy;
        if dx * dx + dy * dy > r2 {
            *px = [0.0; 3];
        }
    }
}

/// The whole shrink factor that brings a `w`×`h` picture's larger side to
/// at most `tile_size` pixels.
pub fn tile_factor(w: usize, h: usize, tile_size: usize) -> usize {
    w.max(h).div_ceil(tile_size.max(1)).max(1)
}

/// Box filter by a whole factor `k`: output pixel (x, y) is the mean of the
/// input pixels `[k·x, k·x+k) × [k·y, k·y+k)` that exist (the last row and
/// column may average fewer). Output size `ceil(w/k)` × `ceil(h/k)`.
pub fn downscale(p: &Picture, k: usize) -> Picture {
    let k = k.max(1);
    let (w, h) = (p.width.div_ceil(k), p.height.div_ceil(k));
    let mut out = Picture::filled(w, h, [0.0; 3]);
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0.0f64; 3];
            let mut n = 0u32;
            for sy in y * k..((y + 1) * k).min(p.height) {
                for px in &p.rgb[sy * p.width + x * k..sy * p.width + ((x + 1) * k).min(p.width)] {
                    for c in 0..3 {
                        sum[c] += f64::from(px[c]);
                    }
                    n += 1;
                }
            }
            out.rgb[y * w + x] = sum.map(|v| (v / f64::from(n)) as f32);
        }
    }
    out
}

/// Lays tiles out row by row, `columns` across (fewer when there are fewer
/// tiles), each centred in a cell of the largest tile's size, with
/// [`SHEET_GAP`] pixels of [`SHEET_BACKGROUND`] between and around them.
pub fn contact_sheet(tiles: &[Picture], columns: usize) -> Picture {
    let cols = columns.clamp(1, tiles.len().max(1));
    let rows = tiles.len().div_ceil(cols).max(1);
    let cw = tiles.iter().map(|t| t.width).max().unwrap_or(1);
    let ch = tiles.iter().map(|t| t.height).max().unwrap_or(1);
    let (w, h) = (cols * cw + (cols + 1) * SHEET_GAP, rows * ch + (rows + 1) * SHEET_GAP);
    let mut sheet = Picture::filled(w, h, [SHEET_BACKGROUND; 3]);
    for (i, t) in tiles.iter().enumerate() {
        let x0 = SHEET_GAP + (i % cols) * (cw + SHEET_GAP) + (cw - t.width) / 2;
        let y0 = SHEET_GAP + (i / cols) * (ch + SHEET_GAP) + (ch - t.height) / 2;
        for y in 0..t.height {
            let dst = (y0 + y) * w + x0;
            sheet.rgb[dst..dst + t.width].copy_from_slice(&t.rgb[y * t.width..(y + 1) * t.width]);
        }
    }
    sheet
}

/// Writes `p` through the display transform (sRGB OETF, clamp, quantise)
/// as an RGB PNG or TIFF of `bits` per channel, atomically; creates missing
/// directories.
pub fn write_picture(path: &Path, p: &Picture, format: Format, bits: Bits) -> anyhow::Result<()> {
    write_picture_inner(path, p, format, bits).with_context(|| format!("cannot write {}", path.display()))
}

fn write_picture_inner(path: &Path, p: &Picture, format: Format, bits: Bits) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let (w, h) = (u32::try_from(p.width)?, u32::try_from(p.height)?);
    let fmt = match format {
        Format::Png => ImageFormat::Png,
        Format::Tiff => ImageFormat::Tiff,
    };
    let target = TempTarget::new(path)?;
    let saved = match bits {
        Bits::Eight => {
            let data: Vec<u8> = p.rgb.iter().flat_map(|px| px.map(|v| quantize_u8(encode(v)))).collect();
            ImageBuffer::<Rgb<u8>, _>::from_raw(w, h, data)
                .context("picture buffer size")?
                .save_with_format(target.path(), fmt)
        }
        Bits::Sixteen => {
            let data: Vec<u16> = p.rgb.iter().flat_map(|px| px.map(|v| quantize_u16(encode(v)))).collect();
            ImageBuffer::<Rgb<u16>, _>::from_raw(w, h, data)
                .context("picture buffer size")?
                .save_with_format(target.path(), fmt)
        }
    };
    saved.map_err(|e| anyhow::anyhow!("{e}"))?;
    target.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_numbers_come_from_the_last_digits() {
        assert_eq!(frame_number(Path::new("out/zoom_stereo.0042.exr")), Some(42));
        assert_eq!(frame_number(Path::new("v2/shot3_0007.exr")), Some(7));
        assert_eq!(frame_number(Path::new("still.exr")), None);
    }

    #[test]
    fn eye_names() {
        assert_eq!(eye_pattern("dome/shot.####.png", "left"), "dome/shot_left.####.png");
        assert_eq!(eye_pattern("a.b/shot####.tif", "right"), "a.b/shot_right####.tif");
        assert_eq!(eye_pattern("d/{eye}/s.####.png", "right"), "d/right/s.####.png");
        assert_eq!(eye_pattern("d/{eye}/s.png", ""), "d/mono/s.png");
        assert_eq!(eye_pattern("s.png", ""), "s.png");
    }

    #[test]
    fn sidecar_scales() {
        let n =
            Normalization::parse(r#"{"frames": {"0003": {"scale": 0.5}}, "scale": 2}"#, Path::new("n.json")).unwrap();
        assert_eq!(n.scale_for(3).unwrap(), 0.5);
        assert_eq!(n.scale_for(4).unwrap(), 2.0);
        let n = Normalization::parse(r#"{"frames": {"1": {"scale": 0.5}}}"#, Path::new("n.json")).unwrap();
        assert!(format!("{:#}", n.scale_for(2).unwrap_err()).contains("no entry for frame 2"));
        let n = Normalization::parse(r#"{"frames": {"1": {"scale": 0.5}}, "applied": true}"#, Path::new("n")).unwrap();
        assert_eq!(n.scale_for(1).unwrap(), 1.0);
        assert!(Normalization::parse(r#"{"scale": -1}"#, Path::new("n.json")).is_err());
        assert!(Normalization::parse(r#"{"frames": {"x": {"scale": 1}}}"#, Path::new("n.json")).is_err());
    }

    #[test]
    fn downscale_averages_blocks() {
        let mut p = Picture::filled(3, 1, [0.0; 3]);
        p.rgb[0] = [1.0; 3];
        p.rgb[2] = [0.5; 3];
        let d = downscale(&p, 2);
        assert_eq!((d.width, d.height), (2, 1));
        assert_eq!(d.rgb, vec![[0.5; 3], [0.5; 3]]);
    }
}
