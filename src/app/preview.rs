//! `amrcast preview`: the command (arguments, planning, files); the
//! pictures themselves are made by [`crate::output::preview`].
//! docs/compositing.md ("Previews and the display transform") is the user's
//! description.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context};
use clap::builder::PossibleValue;
use clap::ValueEnum;
use rayon::prelude::*;

use crate::output::display::exposure_scale;
use crate::output::exr::read_exr_views;
use crate::output::normalize::Normalization;
use crate::output::preview::{
    check_finite, compose, contact_sheet, downscale, header_scale, tile_factor, write_picture, Bits, Format, Mode,
    Picture,
};
use crate::scene::naming::{expand_frame, frame_number, with_eye};

impl ValueEnum for Mode {
    fn value_variants<'a>() -> &'a [Self] {
        &Mode::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()).help(match self {
            Mode::Anaglyph => "Red–cyan anaglyph (Dubois least-squares matrices); needs stereo",
            Mode::SideBySide => "Left eye | right eye, each at full size (2W x H); needs stereo",
            Mode::OverUnder => "Left eye above the right eye (W x 2H); needs stereo",
            Mode::Left => "The left eye (a mono file's only view)",
            Mode::Right => "The right eye; needs stereo",
            Mode::Dome => "One square dome master per eye, black outside the inscribed circle",
        }))
    }
}

impl ValueEnum for Format {
    fn value_variants<'a>() -> &'a [Self] {
        &[Format::Png, Format::Tiff]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
    }
}

impl ValueEnum for Bits {
    fn value_variants<'a>() -> &'a [Self] {
        &[Bits::Eight, Bits::Sixteen]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(match self {
            Bits::Eight => "8",
            Bits::Sixteen => "16",
        }))
    }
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
    /// _right goes before the frame number (else the extension), as
    /// per-eye renders are named.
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
    /// Normalisation sidecar (JSON): `{"frames": {"<frame>": {"scale": S}},
    /// "scale": S}` (the top-level scale is the fallback; "applied": true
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
        if args.frames.len() > 1 && crate::scene::naming::frame_run(out).is_none() {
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
                let pattern = match (args.mode, eye.as_str()) {
                    (Mode::Dome, "") => pattern.replace("{eye}", "mono"),
                    (Mode::Dome, eye) => with_eye(pattern, eye),
                    _ => pattern.to_string(),
                };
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
            bail!("{}: the extension means --format {} but --format {} was given", path.display(), i.name(), a.name())
        }
        (Some(a), _) => Ok(a),
        (None, Some(i)) => Ok(i),
        (None, None) => {
            bail!("{}: cannot tell the format from the extension; use .png or .tif, or --format", path.display())
        }
    }
}
