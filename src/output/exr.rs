//! OpenEXR output: mono RGBA files and single-part multi-view stereo files.
//!
//! # Layout
//!
//! Every file is a single-part scan-line image with data window = display
//! window = `(0,0)–(width-1,height-1)`, pixel aspect 1, screen window centre
//! (0,0) and width 1, line order increasing Y (row 0 = top of the image, as
//! in [`Image`]), and a `software` attribute `amrcast <version>`.
//! Channels are stored sorted by name (byte order), as EXR requires.
//!
//! * **Mono** ([`write_exr`]): `R`, `G`, `B`, `A`, plus one channel
//!   `<layer>.<channel>` per AOV (e.g. `depth.Z`).
//! * **Stereo** ([`write_exr_stereo`]): the layout OpenEXR's `exrmultiview`
//!   makes and Nuke/Blender read as stereo. Header `multiView` (stringvector)
//!   = `["left", "right"]`; the default view (left) keeps the unprefixed
//!   `R`, `G`, `B`, `A`, the right view is `right.R` …; AOVs carry the view
//!   second to last: `depth.left.Z`, `depth.right.Z`. Sorted, a stereo file
//!   with a depth AOV holds `A B G R depth.left.Z depth.right.Z right.A
//!   right.B right.G right.R`.
//!
//! # Values
//!
//! RGB is premultiplied by alpha and scene-linear; no colour transform is
//! applied. RGBA is stored as [`PixelType`] (`HALF` by default); AOV planes
//! are always stored as 32-bit `FLOAT` (depth in half precision is too coarse
//! for compositing). Non-finite input is refused with an error naming the
//! first bad pixel. Half cannot hold magnitudes above 65504
//! ([`HALF_MAX`]); such values would round to ±Inf, so they are clamped to
//! ±65504 first (round-to-nearest-even otherwise), and a half file never
//! contains Inf or NaN.
//!
//! [`Compression::Zip`] (zlib, 16-line blocks; lossless) is the default;
//! `Piz` is lossless too; `Dwaa` is lossy (DCT on R, G, B and every channel
//! named Y, the optical-depth and transmittance AOVs too; level 45, the
//! OpenEXR default).
//!
//! The encoder reads the pixels from the [`Image`] buffers a scan line at a
//! time as it compresses each block; no channel is copied out whole (an 8K
//! stereo pair's planes would be 1.07 GB in half).
//!
//! Files are written to a temporary sibling and renamed into place, so a
//! failed write leaves nothing under the target name. The header's
//! attributes are in name order, as OpenEXR writes them (`exr_order.rs`),
//! so a scene gives the same bytes on every run.

use std::collections::HashSet;
use std::path::Path;

use ::exr::block::lines::LineRefMut;
use ::exr::image::write::samples::{SamplesWriter, WritableSamples};
use ::exr::image::{AnyChannel, AnyChannels, Encoding, FlatSamples, Layer};
use ::exr::math::{RoundingMode, Vec2};
use ::exr::meta::attribute::{AttributeValue, LevelMode, LineOrder, SampleType, Text};
use ::exr::meta::header::{Header, LayerAttributes};
use ::exr::prelude::{f16, Blocks, ReadChannels, ReadLayers, WritableImage};
use anyhow::{bail, ensure, Context};

use super::image::{Aov, Image};
use crate::atomic::TempTarget;

/// The largest finite half-float value; larger magnitudes are clamped to it.
pub const HALF_MAX: f32 = 65504.0;

/// The names of the two views of a stereo file, default (left) view first.
pub const STEREO_VIEWS: [&str; 2] = ["left", "right"];

/// Storage type of the RGBA channels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PixelType {
    /// 16-bit half float (EXR `HALF`).
    #[default]
    Half,
    /// 32-bit float (EXR `FLOAT`).
    Float,
}

/// Pixel compression.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compression {
    /// zlib on 16-scan-line blocks (EXR `ZIP_COMPRESSION`); lossless.
    #[default]
    Zip,
    /// Wavelet + Huffman (EXR `PIZ_COMPRESSION`); lossless.
    Piz,
    /// DreamWorks DCT, 32 lines (EXR `DWAA_COMPRESSION`); lossy on R, G, B.
    Dwaa,
    /// Uncompressed.
    None,
}

/// A header attribute value. Names must not be ones the writer sets itself
/// (`channels`, `dataWindow`, `multiView`, …). Standard OpenEXR attributes
/// of type string (`owner`, `comments`, `capDate`, `software` — replacing the
/// default `amrcast <version>` — …), rational (`framesPerSecond`), float (`near`, `far`,
/// `fieldOfViewHorizontal`, `expTime`, …) and m44f (`worldToCamera`,
/// `worldToNDC`) must have that type; any other name is written as given.
#[derive(Clone, Debug, PartialEq)]
pub enum AttrValue {
    /// `string` (stored as UTF-8 bytes).
    String(String),
    /// `int`.
    Int(i32),
    /// `float`.
    Float(f32),
    /// `double`.
    Double(f64),
    /// `v3f`.
    V3f([f32; 3]),
    /// `m44f`, row-major as OpenEXR's `Imath::M44f` (`m[row][col]`).
    M44f([[f32; 4]; 4]),
    /// `stringvector`.
    StringVector(Vec<String>),
    /// `rational`: numerator over denominator.
    Rational(i32, u32),
}

/// How to write a file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExrOptions {
    /// Storage of the RGBA channels (AOVs are always 32-bit float).
    pub pixel: PixelType,
    /// Compression of every channel.
    pub compression: Compression,
    /// Extra header attributes, written in addition to the standard ones.
    pub attributes: Vec<(String, AttrValue)>,
    /// `pixelAspectRatio`, a pixel's width over its height (`None`: 1,
    /// square pixels).
    pub pixel_aspect: Option<f64>,
}

/// Attribute names the writer owns; user attributes may not use them.
const RESERVED_ATTRIBUTES: &[&str] = &[
    "channels",
    "chunkCount",
    "compression",
    "dataWindow",
    "displayWindow",
    "dwaCompressionLevel",
    "lineOrder",
    "maxSamplesPerPixel",
    "multiView",
    "name",
    "pixelAspectRatio",
    "screenWindowCenter",
    "screenWindowWidth",
    "tiles",
    "type",
    "version",
    "view",
];

/// Writes one view: channels `R`, `G`, `B`, `A` and an `<layer>.<channel>`
/// channel per AOV, in one part. See the module docs for the exact layout.
pub fn write_exr(path: &Path, image: &Image, opts: &ExrOptions) -> anyhow::Result<()> {
    write_views(path, &[image], opts).with_context(|| format!("cannot write {}", path.display()))
}

/// Writes a stereo pair as one single-part multi-view file: `multiView` =
/// `["left", "right"]`, left = default view (`R`, `G`, `B`, `A`), right =
/// `right.R` …, AOVs `<layer>.left.<ch>` / `<layer>.right.<ch>`. Both views
/// must have the same size and the same AOV planes.
pub fn write_exr_stereo(path: &Path, left: &Image, right: &Image, opts: &ExrOptions) -> anyhow::Result<()> {
    write_views(path, &[left, right], opts).with_context(|| format!("cannot write {}", path.display()))
}

/// Reads the default view's RGBA (and its AOVs) from an EXR file.
///
/// The default view is the whole file without a `multiView` attribute, or
/// the first listed view; channel names follow OpenEXR's multi-view rule
/// (the view, if any, is the second-to-last dot-separated component; an
/// unprefixed name belongs to the default view). Missing `A` reads as 1.
/// The image covers the data window. Other channels of the default view
/// come back as [`Aov`]s (`depth.Z` → layer `depth`, channel `Z`).
pub fn read_exr_rgba(path: &Path) -> anyhow::Result<Image> {
    let mut views = read_exr_views(path)?;
    // The default view is the first: multiView's first name, or the only one.
    Ok(views.swap_remove(0).1)
}

fn write_views(path: &Path, views: &[&Image], opts: &ExrOptions) -> anyhow::Result<()> {
    let (width, height) = checked_size(path, views, opts)?;
    // Each channel reads its samples from the film line by line as the
    // encoder asks for a block: no channel plane is copied out.
    let channels = film_channels(
        views,
        |im, c| match opts.pixel {
            PixelType::Half => FilmSamples::HalfOf(&im.rgba, c),
            PixelType::Float => FilmSamples::FloatOf(&im.rgba, c),
        },
        |aov| FilmSamples::Plane(&aov.values),
    )?;
    encode(path, (width, height), views.len() == 2, opts, channels)
}

/// Encodes `channels` of a `size` image (one view, or `stereo`) with the
/// header of `opts` into `path`, through a temporary file.
fn encode<S: for<'s> WritableSamples<'s>>(
    path: &Path,
    (width, height): (usize, usize),
    stereo: bool,
    opts: &ExrOptions,
    channels: Vec<AnyChannel<S>>,
) -> anyhow::Result<()> {
    let (attributes, encoding) = layer_header(stereo, opts)?;
    let layer = Layer::new(Vec2(width, height), attributes, encoding, AnyChannels::sort(channels.into()));
    // display window = data window = (0,0)..(w-1,h-1)
    let mut exr_image = ::exr::image::Image::from_layer(layer);
    exr_image.attributes.pixel_aspect = pixel_aspect(opts)?;
    // The callers say "cannot write PATH"; the reason alone from here.
    let target = TempTarget::new(path).map_err(|e| anyhow::anyhow!("{}", e.root_cause()))?;
    exr_image.write().to_file(target.path()).map_err(|e| anyhow::anyhow!("EXR encoder: {e}"))?;
    super::exr_order::sort_header_attributes(target.path())?;
    target.commit()
}

/// The views' common size, once each is valid and (stereo) the two agree
/// in size and AOVs; warns where half pixels would lose the picture.
fn checked_size(path: &Path, views: &[&Image], opts: &ExrOptions) -> anyhow::Result<(usize, usize)> {
    let stereo = views.len() == 2;
    let view_names: &[&str] = if stereo { &STEREO_VIEWS } else { &[] };
    for (k, im) in views.iter().enumerate() {
        let which = if stereo { format!("{} view: ", view_names[k]) } else { String::new() };
        im.validate().map_err(|e| anyhow::anyhow!("{which}{e}"))?;
    }
    let (width, height) = (views[0].width, views[0].height);
    if stereo {
        let (l, r) = (views[0], views[1]);
        ensure!(
            (l.width, l.height) == (r.width, r.height),
            "left view is {}x{} but right view is {}x{}",
            l.width,
            l.height,
            r.width,
            r.height
        );
        let names = |im: &Image| im.aovs.iter().map(|a| format!("{}.{}", a.layer, a.channel)).collect::<Vec<_>>();
        let (mut ln, mut rn) = (names(l), names(r));
        ln.sort();
        rn.sort();
        ensure!(ln == rn, "left view has AOVs {ln:?} but right view has {rn:?}");
    }
    ensure!(
        i32::try_from(width).is_ok() && i32::try_from(height).is_ok(),
        "image {width}x{height} is too large for EXR"
    );
    if opts.pixel == PixelType::Half {
        if let Some(w) = half_range_warning(views) {
            crate::monitor::warn(&format!("{}: {w}", path.display()));
        }
    }
    Ok((width, height))
}

/// The views' channels, named (`R`, `right.R`, `depth.right.Z`, …), with
/// samples `rgba(view, channel)` and `aov(plane)`; two of one name are
/// refused.
fn film_channels<'a, S>(
    views: &[&'a Image],
    rgba: impl Fn(&'a Image, usize) -> S,
    aov: impl Fn(&'a Aov) -> S,
) -> anyhow::Result<Vec<AnyChannel<S>>> {
    let view_names: &[&str] = if views.len() == 2 { &STEREO_VIEWS } else { &[] };
    let mut channels = Vec::new();
    for (k, &im) in views.iter().enumerate() {
        let view = view_names.get(k).copied();
        for (c, base) in ["R", "G", "B", "A"].into_iter().enumerate() {
            // the default (first) view keeps unprefixed R, G, B, A
            let name = match view {
                Some(v) if k > 0 => format!("{v}.{base}"),
                _ => base.to_string(),
            };
            channels.push(channel(&name, rgba(im, c)));
        }
        for a in &im.aovs {
            channels.push(channel(&aov_channel_name(a, view), aov(a)));
        }
    }
    let mut seen = HashSet::new();
    for ch in &channels {
        ensure!(seen.insert(ch.name.clone()), "two channels are named {}", ch.name);
    }
    Ok(channels)
}

/// The layer's attributes (software, multiView, the caller's own, checked)
/// and its encoding.
fn layer_header(stereo: bool, opts: &ExrOptions) -> anyhow::Result<(LayerAttributes, Encoding)> {
    let mut attributes = LayerAttributes {
        software_name: Some(Text::from(concat!("amrcast ", env!("CARGO_PKG_VERSION")))),
        ..LayerAttributes::default()
    };
    if stereo {
        attributes.multi_view_names = Some(STEREO_VIEWS.iter().map(|v| Text::from(*v)).collect());
    }
    let mut user_names = HashSet::new();
    for (name, value) in &opts.attributes {
        ensure!(
            !name.is_empty() && name.is_ascii() && !name.chars().any(|c| c.is_ascii_control()),
            "attribute name {name:?} must be non-empty printable ASCII"
        );
        ensure!(
            !RESERVED_ATTRIBUTES.contains(&name.as_str()),
            "attribute {name:?} is set by the EXR writer itself and cannot be given"
        );
        ensure!(user_names.insert(name.as_str()), "attribute {name:?} is given twice");
        set_attribute(&mut attributes, name, value)?;
    }
    let encoding = Encoding {
        compression: match opts.compression {
            Compression::Zip => ::exr::compression::Compression::ZIP16,
            Compression::Piz => ::exr::compression::Compression::PIZ,
            Compression::Dwaa => ::exr::compression::Compression::DWAA(None),
            Compression::None => ::exr::compression::Compression::Uncompressed,
        },
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    Ok((attributes, encoding))
}

/// The file's pixelAspectRatio: the option's, checked, else 1.
fn pixel_aspect(opts: &ExrOptions) -> anyhow::Result<f32> {
    match opts.pixel_aspect {
        Some(a) => {
            ensure!(a.is_finite() && a > 0.0, "pixel aspect ratio {a}; expected a positive number");
            Ok(a as f32)
        }
        None => Ok(1.0),
    }
}

/// `depth.Z` (mono or the first stereo view without a name) or
/// `depth.right.Z`.
fn aov_channel_name(aov: &Aov, view: Option<&str>) -> String {
    match view {
        Some(v) => format!("{}.{v}.{}", aov.layer, aov.channel),
        None => format!("{}.{}", aov.layer, aov.channel),
    }
}

fn channel<S>(name: &str, samples: S) -> AnyChannel<S> {
    // OpenEXR's default pLinear = false for every channel (the exr crate
    // would guess from the name and mark `right.R` linear but `R` not).
    AnyChannel { name: text(name), sample_data: samples, quantize_linearly: false, sampling: Vec2(1, 1) }
}

/// One channel's samples as the film holds them, for the encoder to read a
/// line at a time (the exr crate's [`FlatSamples`] would need the whole
/// plane copied out first: 1.07 GB of half for an 8K stereo pair).
#[derive(Clone, Copy, Debug)]
enum FilmSamples<'a> {
    /// Component `c` of the RGBA pixels, stored as half ([`to_half`]).
    HalfOf(&'a [[f32; 4]], usize),
    /// Component `c` of the RGBA pixels, stored as float.
    FloatOf(&'a [[f32; 4]], usize),
    /// A single-channel plane, stored as float.
    Plane(&'a [f32]),
}

/// [`FilmSamples`] of an image `width` pixels wide.
#[derive(Clone, Copy, Debug)]
struct FilmSamplesWriter<'a> {
    samples: FilmSamples<'a>,
    width: usize,
}

impl<'s, 'a> WritableSamples<'s> for FilmSamples<'a> {
    type Writer = FilmSamplesWriter<'a>;

    fn sample_type(&self) -> SampleType {
        match self {
            FilmSamples::HalfOf(..) => SampleType::F16,
            FilmSamples::FloatOf(..) | FilmSamples::Plane(_) => SampleType::F32,
        }
    }

    fn infer_level_modes(&self) -> (LevelMode, RoundingMode) {
        // as FlatSamples: one resolution level
        (LevelMode::Singular, RoundingMode::Down)
    }

    fn create_samples_writer(&'s self, header: &Header) -> Self::Writer {
        FilmSamplesWriter { samples: *self, width: header.layer_size.width() }
    }
}

impl SamplesWriter for FilmSamplesWriter<'_> {
    /// One line of one channel, in native byte order as the crate's own
    /// `FlatSamples` writer stores it (the compressors make it little-endian).
    fn extract_line(&self, line: LineRefMut<'_>) {
        let start = line.location.position.y() * self.width + line.location.position.x();
        let range = start..start + line.location.sample_count;
        let bytes = if let FilmSamples::HalfOf(..) = self.samples { 2 } else { 4 };
        debug_assert_eq!(line.value.len(), range.len() * bytes, "line of {:?}", line.location);
        match self.samples {
            FilmSamples::HalfOf(px, c) => {
                for (out, p) in line.value.chunks_exact_mut(2).zip(&px[range]) {
                    out.copy_from_slice(&to_half(p[c]).to_ne_bytes());
                }
            }
            FilmSamples::FloatOf(px, c) => {
                for (out, p) in line.value.chunks_exact_mut(4).zip(&px[range]) {
                    out.copy_from_slice(&p[c].to_ne_bytes());
                }
            }
            FilmSamples::Plane(values) => {
                for (out, v) in line.value.chunks_exact_mut(4).zip(&values[range]) {
                    out.copy_from_slice(&v.to_ne_bytes());
                }
            }
        }
    }
}

/// Smallest positive normal half (2⁻¹⁴): below it a half keeps fewer bits,
/// and below 2⁻²⁵ none.
const HALF_MIN_NORMAL: f32 = 6.103_515_6e-5;

/// What storing `views`' colours as half loses, when it loses the picture:
/// values clamped to ±[`HALF_MAX`], or a brightest value below half's
/// normal range. (The statistics and normalisation scale in the header come
/// from the float image, so a compositor applying the scale to a clamped
/// file sees the wrong picture.) `None` when half holds it.
fn half_range_warning(views: &[&Image]) -> Option<String> {
    let (mut clamped, mut total, mut peak) = (0u64, 0u64, 0f32);
    for im in views {
        for p in &im.rgba {
            for &v in &p[..3] {
                let a = v.abs();
                clamped += (a > HALF_MAX) as u64;
                total += 1;
                peak = peak.max(a);
            }
        }
    }
    let fix = "set pixel = \"float\" in the output, or apply_normalization = true to store the normalised picture";
    if clamped > 0 {
        Some(format!(
            "{clamped} of {total} colour values exceed half's largest, {HALF_MAX}, and are clamped to it (the brightest is \
             {peak:e}); {fix}"
        ))
    } else if peak > 0.0 && peak < HALF_MIN_NORMAL {
        Some(format!(
            "the brightest colour value, {peak:e}, is below half's normal range ({HALF_MIN_NORMAL:e}): the image keeps few \
             or no bits; {fix}"
        ))
    } else {
        None
    }
}

/// Finite f32 → half, clamped to ±[`HALF_MAX`] instead of overflowing to Inf.
pub fn to_half(v: f32) -> f16 {
    f16::from_f32(v.clamp(-HALF_MAX, HALF_MAX))
}

/// EXR strings are byte strings; store UTF-8 bytes as they are.
fn text(s: &str) -> Text {
    Text::from_bytes_unchecked(s.as_bytes().into())
}

/// Standard attributes the exr crate keeps in typed fields (it refuses them
/// as custom attributes); the others go in as custom attributes.
fn set_attribute(a: &mut LayerAttributes, name: &str, value: &AttrValue) -> anyhow::Result<()> {
    let string = |v: &AttrValue| match v {
        AttrValue::String(s) => Ok(Some(text(s))),
        _ => Err(anyhow::anyhow!("standard attribute {name:?} must be a string")),
    };
    let float = |v: &AttrValue| match v {
        AttrValue::Float(f) => Ok(Some(*f)),
        _ => Err(anyhow::anyhow!("standard attribute {name:?} must be a float")),
    };
    let matrix = |v: &AttrValue| match attribute_value(v) {
        AttributeValue::Matrix4x4(m) => Ok(Some(m)),
        _ => Err(anyhow::anyhow!("standard attribute {name:?} must be an m44f")),
    };
    let rational = |v: &AttrValue| match v {
        AttrValue::Rational(n, d) if *d > 0 => Ok(Some((*n, *d))),
        _ => Err(anyhow::anyhow!("standard attribute {name:?} must be a rational with a positive denominator")),
    };
    match name {
        "software" => a.software_name = string(value)?,
        "framesPerSecond" => a.frames_per_second = rational(value)?,
        "owner" => a.owner = string(value)?,
        "comments" => a.comments = string(value)?,
        "capDate" => a.capture_date = string(value)?,
        "renderingTransform" => a.rendering_transform_name = string(value)?,
        "lookModTransform" => a.look_modification_transform_name = string(value)?,
        "wrapmodes" => a.wrap_mode_name = string(value)?,
        "whiteLuminance" => a.white_luminance = float(value)?,
        "xDensity" => a.horizontal_density = float(value)?,
        "utcOffset" => a.utc_offset = float(value)?,
        "longitude" => a.longitude = float(value)?,
        "latitude" => a.latitude = float(value)?,
        "altitude" => a.altitude = float(value)?,
        "focus" => a.focus = float(value)?,
        "expTime" => a.exposure = float(value)?,
        "aperture" => a.aperture = float(value)?,
        "isoSpeed" => a.iso_speed = float(value)?,
        "near" => a.near_clip_plane = float(value)?,
        "far" => a.far_clip_plane = float(value)?,
        "fieldOfViewHorizontal" => a.horizontal_field_of_view = float(value)?,
        "fieldOfViewVertical" => a.vertical_field_of_view = float(value)?,
        "worldToCamera" => a.world_to_camera = matrix(value)?,
        "worldToNDC" => a.world_to_normalized_device = matrix(value)?,
        _ if ::exr::meta::header::standard_names::ALL.contains(&name.as_bytes()) => {
            bail!("standard attribute {name:?} is not supported as an extra attribute")
        }
        _ => {
            a.other.insert(text(name), attribute_value(value));
        }
    }
    Ok(())
}

fn attribute_value(v: &AttrValue) -> AttributeValue {
    match v {
        AttrValue::String(s) => AttributeValue::Text(text(s)),
        AttrValue::Int(i) => AttributeValue::I32(*i),
        AttrValue::Float(f) => AttributeValue::F32(*f),
        AttrValue::Double(d) => AttributeValue::F64(*d),
        AttrValue::V3f([x, y, z]) => AttributeValue::FloatVec3((*x, *y, *z)),
        AttrValue::M44f(m) => {
            let mut flat = [0.0f32; 16];
            for (r, row) in m.iter().enumerate() {
                flat[r * 4..r * 4 + 4].copy_from_slice(row);
            }
            AttributeValue::Matrix4x4(flat)
        }
        AttrValue::StringVector(v) => AttributeValue::TextVector(v.iter().map(|s| text(s)).collect()),
        AttrValue::Rational(n, d) => AttributeValue::Rational((*n, *d)),
    }
}

/// Reads every view of an EXR file, in the file's order: `[("", image)]`
/// for a file without a `multiView` attribute, else one `(view, image)` per
/// listed view — `[("left", ..), ("right", ..)]` for amrcast's stereo files.
///
/// Channels are assigned to views by OpenEXR's multi-view rule, as in
/// [`read_exr_rgba`]: a name whose second-to-last component is a listed view
/// belongs to that view (`right.R`, `depth.right.Z`), an unprefixed name to
/// the part's `view` (multi-part files) or else to the default (first) view.
/// Missing `A` reads as 1; every view must have `R`, `G`, `B`; the other
/// channels of a view come back as its [`Aov`]s, without the view component.
pub fn read_exr_views(path: &Path) -> anyhow::Result<Vec<(String, Image)>> {
    read_every_view(path).with_context(|| format!("cannot read {}", path.display()))
}

/// The EXR decoder's error for `path` as a message: a file that cannot be
/// opened says so plainly (and a `*` in the name hints at a shell pattern
/// that matched nothing), anything else is a broken or foreign file.
pub(crate) fn decoder_error(path: &Path, e: ::exr::error::Error) -> anyhow::Error {
    match e {
        ::exr::error::Error::Io(io) if !path.exists() && path.to_string_lossy().contains('*') => {
            anyhow::anyhow!("{io} (a shell pattern that matched no file?)")
        }
        ::exr::error::Error::Io(io) => io.into(),
        e => anyhow::anyhow!("not a readable OpenEXR file: {e}"),
    }
}

fn read_every_view(path: &Path) -> anyhow::Result<Vec<(String, Image)>> {
    let file = ::exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        .from_file(path)
        .map_err(|e| decoder_error(path, e))?;
    let layers = &file.layer_data;
    ensure!(!layers.is_empty(), "file has no image part");
    let lossy = |t: &Text| String::from_utf8_lossy(t.as_slice()).into_owned();
    let views: Vec<String> = layers
        .iter()
        .find_map(|l| l.attributes.multi_view_names.as_ref())
        .map(|v| v.iter().map(lossy).collect())
        .unwrap_or_default();
    if views.is_empty() {
        return Ok(vec![(String::new(), view_of_layer(&layers[0], &views, None, None)?)]);
    }
    views
        .iter()
        .map(|v| {
            // multi-part multi-view files name each part's view
            let part = layers.iter().find(|l| l.attributes.view_name.as_ref().map(lossy).as_deref() == Some(v));
            let layer = part.unwrap_or(&layers[0]);
            let owner = layer.attributes.view_name.as_ref().map(lossy).unwrap_or_else(|| views[0].clone());
            let image = view_of_layer(layer, &views, Some(v), Some(&owner)).with_context(|| format!("view {v}"))?;
            Ok((v.clone(), image))
        })
        .collect()
}

/// The channels of `layer` that belong to view `want` (all of them when
/// `want` is `None`); unprefixed channels belong to `owner`.
fn view_of_layer(
    layer: &Layer<AnyChannels<FlatSamples>>,
    views: &[String],
    want: Option<&str>,
    owner: Option<&str>,
) -> anyhow::Result<Image> {
    let (width, height) = (layer.size.x(), layer.size.y());
    let n = width * height;
    let mut rgba = vec![[0.0, 0.0, 0.0, 1.0]; n];
    let mut found = [false; 4];
    let mut aovs = Vec::new();
    for ch in &layer.channel_data.list {
        let name = String::from_utf8_lossy(ch.name.as_slice()).into_owned();
        let mut parts: Vec<&str> = name.split('.').collect();
        let mut view = owner;
        if parts.len() >= 2 && views.iter().any(|v| v == parts[parts.len() - 2]) {
            view = Some(parts.remove(parts.len() - 2));
        }
        if want.is_some() && view != want {
            continue;
        }
        ensure!(ch.sampling == Vec2(1, 1), "channel {name} is subsampled; not supported");
        let values: Vec<f32> = ch.sample_data.values_as_f32().collect();
        ensure!(values.len() == n, "channel {name} has {} values for {width}x{height} pixels", values.len());
        let base = parts.join(".");
        match ["R", "G", "B", "A"].iter().position(|c| *c == base) {
            Some(c) => {
                found[c] = true;
                for (px, v) in rgba.iter_mut().zip(values) {
                    px[c] = v;
                }
            }
            None => {
                let channel = parts.pop().unwrap_or_default().to_string();
                aovs.push(Aov { layer: parts.join("."), channel, values });
            }
        }
    }
    ensure!(
        found[..3].iter().all(|f| *f),
        "no R, G, B channels (the file has: {})",
        layer.channel_data.list.iter().map(|c| c.name.to_string()).collect::<Vec<_>>().join(", ")
    );
    Ok(Image { width, height, rgba, aovs })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unreadable_inputs_say_why_without_decoder_jargon() {
        let d = tempfile::tempdir().unwrap();
        // A glob the shell left as it was (no file matched): `preview frames/*.exr`.
        let e = format!("{:#}", read_exr_views(&d.path().join("frames/*.exr")).unwrap_err());
        assert!(e.contains("frames/*.exr: No such file") && e.contains("shell pattern"), "{e}");
        assert!(!e.contains("decoder"), "{e}");
        let e = format!("{:#}", read_exr_views(&d.path().join("gone.exr")).unwrap_err());
        assert!(e.contains("gone.exr: No such file") && !e.contains("shell pattern"), "{e}");
        let text = d.path().join("notes.exr");
        std::fs::write(&text, "not an image").unwrap();
        let e = format!("{:#}", read_exr_views(&text).unwrap_err());
        assert!(e.contains("notes.exr: not a readable OpenEXR file"), "{e}");
        let e = format!("{:#}", super::super::preview::header_scale(&text).unwrap_err());
        assert!(e.contains("cannot read") && e.contains("notes.exr: not a readable OpenEXR file"), "{e}");
    }

    #[test]
    fn half_clamps_instead_of_overflowing() {
        assert_eq!(to_half(1.0e6).to_f32(), HALF_MAX);
        assert_eq!(to_half(-1.0e6).to_f32(), -HALF_MAX);
        assert_eq!(to_half(65519.0).to_f32(), HALF_MAX);
        assert_eq!(to_half(0.1).to_bits(), f16::from_f32(0.1).to_bits());
    }

    #[test]
    fn mono_roundtrip_keeps_rows_and_aovs() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.exr");
        let mut im = Image::new(3, 2);
        *im.pixel_mut(0, 0) = [4.0, 2.0, 1.0, 1.0];
        *im.pixel_mut(2, 1) = [0.25, 0.5, 0.125, 0.5];
        im.aovs.push(Aov { layer: "depth".into(), channel: "Z".into(), values: vec![1.5, 2.0, 3.0, 4.0, 5.0, 6.25] });
        let opts = ExrOptions { pixel: PixelType::Float, ..ExrOptions::default() };
        write_exr(&p, &im, &opts).unwrap();
        assert_eq!(read_exr_rgba(&p).unwrap(), im);
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn stereo_reads_back_left_view() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.exr");
        let mut l = Image::new(2, 2);
        l.rgba[0] = [1.0, 0.0, 0.0, 1.0];
        l.aovs.push(Aov { layer: "depth".into(), channel: "Z".into(), values: vec![1.0; 4] });
        let mut r = l.clone();
        r.rgba[0] = [0.0, 0.0, 1.0, 1.0];
        r.aovs[0].values = vec![2.0; 4];
        write_exr_stereo(&p, &l, &r, &ExrOptions::default()).unwrap();
        assert_eq!(read_exr_rgba(&p).unwrap(), l);
        r.aovs.clear();
        let e = format!("{:#}", write_exr_stereo(&p, &l, &r, &ExrOptions::default()).unwrap_err());
        assert!(e.contains("AOVs"), "{e}");
    }

    /// The exr crate writes custom attributes in hash-map order, which
    /// changes from map to map: the file is put in name order, so writing
    /// the same image again gives the same bytes (and the attributes read
    /// back as written).
    #[test]
    fn the_same_image_gives_the_same_bytes_every_time() {
        let d = tempfile::tempdir().unwrap();
        let mut im = Image::new(4, 3);
        im.rgba[5] = [0.5, 0.25, 1.0, 1.0];
        let attrs: Vec<(String, AttrValue)> = (0..12)
            .map(|k| (format!("amrcast.test.{}", (b'a' + (k * 7 % 12) as u8) as char), AttrValue::Int(k)))
            .collect();
        let opts = ExrOptions { attributes: attrs.clone(), ..ExrOptions::default() };
        let files: Vec<Vec<u8>> = (0..6)
            .map(|k| {
                let p = d.path().join(format!("{k}.exr"));
                write_exr_stereo(&p, &im, &im, &opts).unwrap();
                std::fs::read(p).unwrap()
            })
            .collect();
        assert!(files.iter().all(|f| f == &files[0]), "the same image wrote different bytes");
        let text = String::from_utf8_lossy(&files[0]);
        let at = |name: &str| text.find(&format!("{name}\0")).unwrap_or_else(|| panic!("{name} missing"));
        let mut names: Vec<&str> = attrs.iter().map(|(n, _)| n.as_str()).collect();
        names.sort_unstable();
        assert!(names.windows(2).all(|w| at(w[0]) < at(w[1])), "attributes out of name order");
        assert_eq!(read_exr_rgba(&d.path().join("0.exr")).unwrap(), im);
    }

    /// The writer before it streamed from the film, as the reference: every
    /// channel copied out as a whole `FlatSamples` plane, the rest (checks,
    /// names, header, encoding) shared with `write_views`.
    fn write_views_planar(path: &Path, views: &[&Image], opts: &ExrOptions) -> anyhow::Result<()> {
        let (width, height) = checked_size(path, views, opts)?;
        let channels = film_channels(
            views,
            |im, c| {
                let values = im.rgba.iter().map(|p| p[c]);
                match opts.pixel {
                    PixelType::Half => FlatSamples::F16(values.map(to_half).collect()),
                    PixelType::Float => FlatSamples::F32(values.collect()),
                }
            },
            |aov| FlatSamples::F32(aov.values.clone()),
        )?;
        encode(path, (width, height), views.len() == 2, opts, channels)
    }

    /// A film with every kind of value the writer meets: ordinary colours,
    /// ones beyond half's range (clamped), below its normal range, negative,
    /// zero and -0; AOV planes with their own patterns.
    fn film(width: usize, height: usize, seed: u64, aovs: &[(&str, &str)]) -> Image {
        let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut im = Image::new(width, height);
        for (i, p) in im.rgba.iter_mut().enumerate() {
            for v in p.iter_mut() {
                let u = next();
                *v = match i % 11 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => (u * 2.0e5) as f32,
                    3 => -(u * 1.0e5) as f32,
                    4 => (u * 1.0e-6) as f32,
                    5 => (u * 65519.0) as f32,
                    _ => (u * 4.0 - 0.5) as f32,
                };
            }
        }
        for (k, (layer, channel)) in aovs.iter().enumerate() {
            let values =
                (0..width * height).map(|i| if i % 7 == k { 0.0 } else { (next() * 1.0e3) as f32 - 1.0 }).collect();
            im.aovs.push(Aov { layer: layer.to_string(), channel: channel.to_string(), values });
        }
        im
    }

    /// Streaming from the film writes the bytes the planar writer wrote, for
    /// every option: half / float, each compression, mono and stereo, AOVs,
    /// attributes, pixel aspect; sizes that end in a partial block, a single
    /// line or column, and enough lines for many blocks (compressed in
    /// parallel).
    #[test]
    fn streaming_from_the_film_writes_the_planar_writers_bytes() {
        let d = tempfile::tempdir().unwrap();
        let attributes = vec![
            ("owner".to_string(), AttrValue::String("amrcast tests".into())),
            ("near".to_string(), AttrValue::Float(0.25)),
            (
                "worldToCamera".to_string(),
                AttrValue::M44f([[1.0, 0.0, 0.0, 2.0], [0.0, 1.0, 0.0, 3.0], [0.0; 4], [0.0; 4]]),
            ),
            ("amrcast.scale".to_string(), AttrValue::Double(1.5e-3)),
            ("amrcast.frame".to_string(), AttrValue::Int(17)),
            ("amrcast.names".to_string(), AttrValue::StringVector(vec!["a".into(), "b".into()])),
        ];
        let sizes: [(usize, usize); 5] = [(1, 1), (37, 23), (1, 70), (64, 1), (211, 133)];
        let aov_sets: [&[(&str, &str)]; 3] =
            [&[], &[("depth", "Z")], &[("depth", "Z"), ("opticalDepth", "Y"), ("a.b", "T")]];
        let mut compared = 0;
        for (n, &(w, h)) in sizes.iter().enumerate() {
            for (m, aovs) in aov_sets.iter().enumerate() {
                let left = film(w, h, (n * 10 + m) as u64, aovs);
                let right = film(w, h, (n * 10 + m) as u64 + 1000, aovs);
                for pixel in [PixelType::Half, PixelType::Float] {
                    for compression in [Compression::Zip, Compression::Piz, Compression::Dwaa, Compression::None] {
                        let extra = (n + m) % 2 == 1;
                        let opts = ExrOptions {
                            pixel,
                            compression,
                            attributes: if extra { attributes.clone() } else { Vec::new() },
                            pixel_aspect: extra.then_some(1.25),
                        };
                        for views in [vec![&left], vec![&left, &right]] {
                            let (old, new) = (d.path().join("old.exr"), d.path().join("new.exr"));
                            write_views_planar(&old, &views, &opts).unwrap();
                            write_views(&new, &views, &opts).unwrap();
                            let (old, new) = (std::fs::read(old).unwrap(), std::fs::read(new).unwrap());
                            assert!(
                                old == new,
                                "{w}x{h}, AOVs {aovs:?}, {} views, {opts:?}: {} bytes against the planar writer's {}, first \
                                 difference at byte {:?}",
                                views.len(),
                                new.len(),
                                old.len(),
                                old.iter().zip(&new).position(|(a, b)| a != b)
                            );
                            compared += 1;
                        }
                    }
                }
            }
        }
        assert_eq!(compared, 5 * 3 * 2 * 4 * 2);
    }

    #[test]
    fn reserved_and_duplicate_attributes_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.exr");
        let im = Image::new(1, 1);
        for attrs in [
            vec![("multiView".to_string(), AttrValue::StringVector(vec!["x".into()]))],
            vec![("a".to_string(), AttrValue::Int(1)), ("a".to_string(), AttrValue::Int(2))],
            vec![("software".to_string(), AttrValue::Int(1))],
        ] {
            let opts = ExrOptions { attributes: attrs, ..ExrOptions::default() };
            let e = format!("{:#}", write_exr(&p, &im, &opts).unwrap_err());
            assert!(e.contains("cannot write") && e.contains("attribute"), "{e}");
        }
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
    }
}
