//! The maths of `amrcast preview` (the command is [`crate::app::preview`]):
//! pictures a person can look at, made from the EXR frames a render writes.
//!
//! Each input frame (mono, or a stereo multi-view file) goes through the
//! display transform of [`super::display`] and becomes one of: a single eye,
//! the two eyes side by side or over-under, a red–cyan Dubois anaglyph, or
//! per-eye dome masters; the sequence can also be laid out as a contact
//! sheet. Files are 8- or 16-bit PNG or TIFF, written atomically.
//! docs/compositing.md ("Previews and the display transform") is the user's
//! description; this module is the code.

use std::path::Path;

use ::exr::meta::attribute::{AttributeValue, Text};
use ::image::{ImageBuffer, ImageFormat, Rgb};
use anyhow::{bail, ensure, Context};

use super::display::{encode, quantize_u16, quantize_u8};
use super::image::Image;
use crate::atomic::TempTarget;

pub use super::normalize::{NORMALIZATION_APPLIED_ATTRIBUTE, NORMALIZATION_ATTRIBUTE};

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
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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

impl Mode {
    /// Every mode, in the order the command line lists them.
    pub const ALL: [Mode; 6] = [Mode::Anaglyph, Mode::SideBySide, Mode::OverUnder, Mode::Left, Mode::Right, Mode::Dome];

    /// The name `--mode` takes.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Anaglyph => "anaglyph",
            Mode::SideBySide => "side-by-side",
            Mode::OverUnder => "over-under",
            Mode::Left => "left",
            Mode::Right => "right",
            Mode::Dome => "dome",
        }
    }
}

/// Output file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// PNG.
    Png,
    /// TIFF.
    Tiff,
}

impl Format {
    /// The name `--format` takes.
    pub fn name(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Tiff => "tiff",
        }
    }
}

/// Bits per channel of the written pictures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bits {
    /// 8 bits per channel.
    Eight,
    /// 16 bits per channel.
    Sixteen,
}

/// Display-referred linear RGB (scaled, composited over black, before the
/// OETF), row-major, row 0 = top.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
    /// `width * height` colours, `rgb[y * width + x]`, 0..1 for displayable
    /// values (larger ones clip when encoded).
    pub rgb: Vec<[f32; 3]>,
}

impl Picture {
    /// A picture filled with one colour.
    pub fn filled(width: usize, height: usize, rgb: [f32; 3]) -> Picture {
        Picture { width, height, rgb: vec![rgb; width * height] }
    }
}

/// Refuses a frame with a non-finite pixel (naming the pixel and channel).
pub fn check_finite(im: &Image) -> anyhow::Result<()> {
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
        .map_err(|e| super::exr::decoder_error(path, e).context(format!("cannot read {}", path.display())))?;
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

/// The picture(s) `mode` makes of one frame's views, RGB scaled by `s`:
/// one `("", picture)`, or for [`Mode::Dome`] one `(eye, picture)` per eye
/// (`"left"`, `"right"`; `""` for a mono frame).
pub fn compose(mode: Mode, views: &[(String, Image)], s: f32) -> anyhow::Result<Vec<(String, Picture)>> {
    let named = |name: &str| views.iter().find(|(v, _)| v == name).map(|(_, im)| im);
    let left = named("left").or(views.first().map(|(_, im)| im)).context("the file has no view")?;
    let right = named("right").or(views.get(1).map(|(_, im)| im));
    let stereo = || -> anyhow::Result<(&Image, &Image)> {
        let r = right
            .with_context(|| format!("--mode {} needs a stereo (multi-view) file; this one is mono", mode.name()))?;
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
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::atomic::create_dirs(dir)?;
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
    saved.map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    target.commit()
}

/// An 8-bit RGB PNG of `rgb` (`width * height` pixels of 3 bytes, rows top
/// down), in memory (a notebook's inline picture).
pub fn png_bytes(rgb: &[u8], width: usize, height: usize) -> anyhow::Result<Vec<u8>> {
    let (w, h) = (u32::try_from(width)?, u32::try_from(height)?);
    let img = ImageBuffer::<Rgb<u8>, _>::from_raw(w, h, rgb).context("picture buffer size")?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, ImageFormat::Png).context("encoding a PNG")?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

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
