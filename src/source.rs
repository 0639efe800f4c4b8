//! Opens any input amrcast reads, by name: `synthetic:NAME[:BASE]`, an
//! AMReX plotfile directory, a GDF file (`.gdf`, `.h5`, `.hdf5`, or any
//! HDF5 file) or a `.vdb` written by `amrcast convert`.

use std::path::Path;

use anyhow::{bail, Context};

use crate::amr::{self, FieldInfo, Hierarchy, Selection};
use crate::vdbio;

/// The kinds of input, as recognised from the name and the first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// `synthetic:NAME[:BASE]`, a built-in dataset ([`amr::synthetic`]).
    Synthetic,
    /// An AMReX plotfile directory ([`amr::plotfile`]).
    Plotfile,
    /// A GDF (HDF5) file ([`amr::gdf`]).
    Gdf,
    /// A `.vdb` written by `amrcast convert` ([`vdbio`]).
    Vdb,
}

const HDF5_SIGNATURE: &[u8] = b"\x89HDF\r\n\x1a\n";
const VDB_MAGIC: [u8; 4] = [0x20, 0x42, 0x44, 0x56]; // 0x56444220, "VDB " little-endian

/// Decides what `input` is, or says why it cannot be read.
pub fn kind_of(input: &str) -> anyhow::Result<InputKind> {
    if input.starts_with("synthetic:") {
        return Ok(InputKind::Synthetic);
    }
    let p = Path::new(input);
    if !p.exists() {
        bail!("{input}: no such file or directory");
    }
    if p.is_dir() {
        if amr::plotfile::is_plotfile(p) {
            return Ok(InputKind::Plotfile);
        }
        bail!("{input}: a directory but not an AMReX plotfile (no Header starting with HyperCLaw-V1.1)");
    }
    let mut head = [0u8; 8];
    let n = {
        use std::io::Read;
        let mut f = std::fs::File::open(p).with_context(|| format!("cannot open {input}"))?;
        f.read(&mut head).with_context(|| format!("cannot read {input}"))?
    };
    if n >= 4 && head[..4] == VDB_MAGIC {
        return Ok(InputKind::Vdb);
    }
    if n == 8 && head == HDF5_SIGNATURE {
        return Ok(InputKind::Gdf);
    }
    let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
    match ext {
        "vdb" => bail!("{input}: not an OpenVDB file (bad magic number); truncated or corrupt?"),
        "gdf" | "h5" | "hdf5" => bail!("{input}: not an HDF5 file (no HDF5 signature); truncated or corrupt?"),
        _ => bail!(
            "{input}: unknown input; expected a .gdf/.h5 file, an AMReX plotfile directory, a .vdb, or synthetic:NAME"
        ),
    }
}

/// Loads the selected part of `input`. The readers stop part-way (grid by
/// grid, level by level) when the installed monitor asks them to
/// ([`crate::monitor::check`]); what they read is then dropped and the
/// error says so.
pub fn load(input: &str, sel: &Selection) -> anyhow::Result<Hierarchy> {
    let loaded = match kind_of(input)? {
        InputKind::Synthetic => amr::synthetic::generate(&input["synthetic:".len()..], sel),
        InputKind::Plotfile => amr::plotfile::read_plotfile(Path::new(input), sel),
        InputKind::Gdf => amr::gdf::read_gdf(Path::new(input), sel),
        InputKind::Vdb => vdbio::load_vdb(Path::new(input), sel),
    };
    loaded.map_err(|e| match e.downcast_ref::<crate::monitor::Cancelled>() {
        Some(_) => anyhow::anyhow!("interrupted: {input} was stopped part-way and what was read is dropped"),
        None => e,
    })
}

/// Writes `input` to the `.vdb` `output` level by level, where the source
/// gives its levels one at a time (`synthetic:turbulence` as it makes
/// them, GDF files and AMReX plotfiles as they are read): see
/// [`crate::vdbio::LevelWriter`]; the file is the one [`load`] and
/// [`crate::vdbio::write_vdb`] give. `None` for inputs that are read whole
/// first ([`load`], then [`crate::vdbio::write_vdb_owned`]).
pub fn write_levels(
    input: &str,
    sel: &Selection,
    output: &Path,
    opts: &crate::vdbio::WriteOptions,
) -> Option<anyhow::Result<crate::vdbio::WriteReport>> {
    if let Some(spec) = input.strip_prefix("synthetic:") {
        let maker = amr::synthetic::level_maker(spec, sel)?;
        return Some(maker.and_then(|m| write_made_levels(&m, output, opts)));
    }
    let path = Path::new(input);
    let written = match kind_of(input) {
        Ok(InputKind::Gdf) => amr::gdf::GdfLevels::open(path, sel).and_then(|r| {
            r.check_memory()?;
            let levels = &r.geometry.levels;
            write_each_level(&r.geometry, levels.len(), output, opts, |l| Ok((levels[l].clone(), r.level(l)?)))
        }),
        Ok(InputKind::Plotfile) => amr::plotfile::PlotfileLevels::open(path, sel)
            .and_then(|r| write_each_level(&r.start, r.levels(), output, opts, |l| r.level(l))),
        Ok(_) => return None,
        Err(e) => Err(e),
    };
    Some(written)
}

fn write_made_levels(
    maker: &amr::synthetic::LevelMaker,
    output: &Path,
    opts: &crate::vdbio::WriteOptions,
) -> anyhow::Result<crate::vdbio::WriteReport> {
    let mut w = crate::vdbio::LevelWriter::new(&maker.start, maker.levels, output, opts)?;
    maker.make(|ratio, boxes, values| w.add_level(ratio, boxes, vec![values]))?;
    w.finish()
}

/// Writes the `levels` levels `level(l)` gives (boxes, then values per
/// field and box) of the hierarchy `start` describes.
fn write_each_level(
    start: &Hierarchy,
    levels: usize,
    output: &Path,
    opts: &crate::vdbio::WriteOptions,
    level: impl Fn(usize) -> anyhow::Result<(amr::Level, Vec<Vec<Vec<f32>>>)>,
) -> anyhow::Result<crate::vdbio::WriteReport> {
    let mut w = crate::vdbio::LevelWriter::new(start, levels, output, opts)?;
    for l in 0..levels {
        let (lv, values) = level(l)?;
        w.add_level(lv.ratio, lv.boxes, values)?;
    }
    w.finish()
}

/// The fields `input` offers, without reading their data where possible.
pub fn fields(input: &str) -> anyhow::Result<Vec<FieldInfo>> {
    match kind_of(input)? {
        InputKind::Synthetic => Ok(load(input, &Selection::all())?.fields.into_iter().map(|f| f.info).collect()),
        InputKind::Plotfile => amr::plotfile::plotfile_fields(Path::new(input)),
        InputKind::Gdf => amr::gdf::gdf_fields(Path::new(input)),
        InputKind::Vdb => Ok(vdbio::read_layout(Path::new(input))?
            .1
            .fields
            .into_iter()
            .map(|f| FieldInfo { name: f.name, units: f.units })
            .collect()),
    }
}

/// A brick source for `field` of `input`: a `.vdb` is read region by region
/// as bricks are built; other inputs are loaded into memory first.
pub fn bricks(input: &str, field: &str, sel: &Selection) -> anyhow::Result<crate::render::bricks::BrickSource> {
    match kind_of(input)? {
        InputKind::Vdb => Ok(crate::render::bricks::BrickSource::vdb(Path::new(input), field, sel)?),
        _ => Ok(crate::render::bricks::BrickSource::in_memory(load(input, sel)?, field)?),
    }
}
