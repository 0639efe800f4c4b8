//! The `amrcast` command line: a thin layer over the library.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

use amrcast::amr::Selection;
use amrcast::source::{self, InputKind};
use amrcast::vdbio::{self, StoredHierarchy, WriteOptions};

#[derive(Parser)]
#[command(name = "amrcast", version, about = "AMR data to OpenVDB and stereo volume renders")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert AMR data (GDF/HDF5 file, AMReX plotfile directory, or
    /// synthetic:NAME[:BASE]) into an OpenVDB file: one FloatGrid per
    /// (field, level) plus the hierarchy metadata.
    Convert {
        /// Input: a .gdf/.h5 file, a plotfile directory, or synthetic:NAME[:BASE]
        /// (names: gauss, gauss4, linear, constant, deep, turbulence).
        input: String,
        /// Output .vdb path (written atomically).
        #[arg(short, long)]
        output: PathBuf,
        /// Comma-separated fields to convert (default: all).
        #[arg(long, value_delimiter = ',')]
        fields: Option<Vec<String>>,
        /// Finest level to convert (default: all).
        #[arg(long)]
        max_level: Option<usize>,
        /// On-disk compression.
        #[arg(long, value_enum, default_value_t = Codec::Blosc)]
        compression: Codec,
        /// No progress bar and no summary.
        #[arg(short, long)]
        quiet: bool,
    },
    /// Render a scene file (TOML or JSON): every [[output]] it lists, over
    /// its frames. Frames already complete are skipped (resume).
    Render(RenderArgs),
    /// Print the hierarchy (levels, boxes, cells, fields, value ranges) of a
    /// .vdb or of any readable input.
    Info {
        input: String,
        /// Print the hierarchy record as JSON instead.
        #[arg(long)]
        json: bool,
        /// List every box (default: the first 8 per level).
        #[arg(long)]
        boxes: bool,
    },
    /// Write a USD stage (usda) with the scene's volume (a Volume of
    /// OpenVDBAsset fields referring to its .vdb) and its cameras, animated
    /// per frame (time code = frame, timeCodesPerSecond = [render] fps). See
    /// docs/usd.md.
    ExportUsd {
        scene: PathBuf,
        /// Output .usda (written atomically).
        #[arg(short, long)]
        output: PathBuf,
        /// Only frames A-B (or N); default: every output's frames.
        #[arg(long)]
        frames: Option<String>,
        /// The stage's upAxis metadata (positions are not rotated).
        #[arg(long, value_enum, ignore_case = true, default_value_t = UpAxisArg::Y)]
        up_axis: UpAxisArg,
        /// The stage's metersPerUnit (default 1: a dataset unit is a metre
        /// in a DCC; lens attributes are scaled to read as millimetres).
        #[arg(long)]
        meters_per_unit: Option<f64>,
        /// When SCENE is a USD stage: the RenderSettings prim to export
        /// (default: the stage's renderSettingsPrimPath), as `render
        /// --render-settings` takes it.
        #[arg(long, value_name = "PRIM")]
        render_settings: Option<String>,
        /// No summary.
        #[arg(short, long)]
        quiet: bool,
    },
    /// Pictures to look at from EXR frames (PNG/TIFF, 8 or 16 bit): one eye,
    /// side-by-side, over-under, red-cyan anaglyph or per-eye dome masters,
    /// through the display transform of docs/compositing.md; optionally a
    /// contact sheet of the sequence.
    Preview(amrcast::app::preview::PreviewArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum UpAxisArg {
    Y,
    Z,
}

#[derive(Clone, Copy, ValueEnum)]
enum Codec {
    Blosc,
    Zip,
    None,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match &cli.command {
        Command::Render(RenderArgs { progress_lines: true, .. }) => amrcast::app::progress::Lines::install(),
        _ => amrcast::app::progress::Terminal::install(),
    }
    let result = match cli.command {
        Command::Convert { input, output, fields, max_level, compression, quiet } => {
            convert(&input, &output, Selection { fields, max_level }, compression, quiet)
        }
        Command::Info { input, json, boxes } => info(&input, json, boxes),
        Command::Render(args) => render(args),
        Command::Preview(args) => preview(&args),
        Command::ExportUsd { scene, output, frames, up_axis, meters_per_unit, render_settings, quiet } => {
            export_usd(&scene, &output, frames, up_axis, meters_per_unit, render_settings.as_deref(), quiet)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.downcast_ref::<amrcast::app::interrupt::Interrupted>().is_some() => {
            eprintln!("amrcast: {e:#}");
            ExitCode::from(amrcast::app::interrupt::EXIT_CODE)
        }
        Err(e) => {
            eprintln!("amrcast: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn convert(input: &str, output: &std::path::Path, sel: Selection, codec: Codec, quiet: bool) -> anyhow::Result<()> {
    let compression = match codec {
        Codec::Blosc => openvdb_sys::Compression::Blosc,
        Codec::Zip => openvdb_sys::Compression::Zip,
        Codec::None => openvdb_sys::Compression::None,
    };
    if let Some(f) = &sel.fields {
        if let Some((k, name)) = f.iter().enumerate().find(|(k, n)| f[..*k].contains(n)) {
            anyhow::bail!(
                "--fields names \"{name}\" twice (entries {} and {}); each field once",
                f.iter().position(|n| n == name).unwrap_or(0) + 1,
                k + 1
            );
        }
    }
    let opts = WriteOptions { compression, progress: !quiet };
    let t0 = Instant::now();
    // A source made level by level is written so (the field is never whole
    // in memory); the others are read, then written level by level with
    // each level's values released once its grid holds them.
    let (report, t_read) = match source::write_levels(input, &sel, output, &opts) {
        Some(report) => (report?, None),
        None => {
            let h = source::load(input, &sel)?;
            let t_read = t0.elapsed();
            (vdbio::write_vdb_owned(h, output, &opts)?, Some(t_read))
        }
    };
    let t_total = t0.elapsed();
    let (fields, levels) = (report.layout.fields.len(), report.layout.levels.len());
    for (field, level, s) in report.nonfinite() {
        eprintln!(
            "amrcast: warning: {input}: field \"{field}\" level {level} holds {} NaN and {} infinite values \
             (stored as they are; the renderer treats them explicitly)",
            s.nan, s.inf
        );
    }
    if !quiet {
        let timing = match t_read {
            Some(r) => format!("read {:.2} s, write {:.2} s", r.as_secs_f64(), (t_total - r).as_secs_f64()),
            None => format!("streamed level by level in {:.2} s", t_total.as_secs_f64()),
        };
        eprintln!(
            "wrote {}: {} grids ({} fields x {} levels), {} cells, {:.1} MB; {timing} ({:.2} M cells/s)",
            output.display(),
            report.grids,
            fields,
            levels,
            report.cells,
            report.bytes as f64 / 1e6,
            report.cells as f64 / t_total.as_secs_f64() / 1e6
        );
    }
    Ok(())
}

#[derive(clap::Args)]
struct RenderArgs {
    scene: PathBuf,
    /// Only frames A-B (or N).
    #[arg(long)]
    frames: Option<String>,
    /// Take shard I of N (0 <= I < N) of the frames, round robin; default
    /// from SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT.
    #[arg(long)]
    shard: Option<String>,
    /// Render frames even when their files are complete.
    #[arg(long)]
    force: bool,
    /// Cap on resident brick data (e.g. 512M, 2G; K/M/G are powers of
    /// 1024). Bricks are then built batch by batch from the .vdb, front to
    /// back, and released after their pass; the image is the same.
    #[arg(long, value_name = "BUDGET")]
    memory: Option<String>,
    /// No progress bar and no summary.
    #[arg(short, long)]
    quiet: bool,
    /// Progress as lines on stderr, terminal or not: `amrcast: progress
    /// WHAT POS/TOTAL` per percent and `amrcast: progress WHAT done` (for
    /// programs that run amrcast, such as the Blender engine). Not with
    /// --quiet.
    #[arg(long, conflicts_with = "quiet")]
    progress_lines: bool,
    /// A USD stage: the RenderSettings prim to render (default: the
    /// stage's renderSettingsPrimPath; docs/usd.md).
    #[arg(long, value_name = "PRIM")]
    render_settings: Option<String>,
    /// Run as one rank of an MPI job (under mpirun; needs a build with
    /// `--features mpi`), sharing the work this way (docs/mpi.md).
    #[arg(long, value_enum, value_name = "HOW")]
    mpi_decomposition: Option<amrcast::dist::Decomposition>,
    /// How the ranks' partial images are composited (chunks and subtrees;
    /// default tree). Only with --mpi-decomposition.
    #[arg(long, value_enum, value_name = "SCHEDULE", requires = "mpi_decomposition")]
    mpi_composite: Option<Composite>,
}

#[derive(Clone, Copy, ValueEnum)]
enum Composite {
    /// Binary-tree reduction in visibility order.
    Tree,
    /// Binary swap (each rank composites a shrinking region).
    Swap,
}

fn render(args: RenderArgs) -> anyhow::Result<()> {
    use amrcast::app::sequence::{parse_bytes, parse_shard, run, shard_from_env, RunOptions};
    use amrcast::scene::{parse_frames, Scene};

    let RenderArgs {
        scene: path,
        frames,
        shard,
        force,
        memory,
        quiet,
        progress_lines: _, // installed as the monitor in main
        render_settings,
        mpi_decomposition,
        mpi_composite,
    } = args;
    amrcast::app::interrupt::install()?;
    let frames = frames.map(|f| parse_frames(&f).context("--frames")).transpose()?;
    let shard = match shard {
        Some(s) => Some(parse_shard(&s).context("--shard")?),
        None => shard_from_env()?,
    };
    let memory = memory.map(|m| parse_bytes(&m).context("--memory")).transpose()?;
    let opts = RunOptions { frames, shard, force, quiet, memory, render_settings };
    let summary = match mpi_decomposition {
        None => run(&Scene::load_with_settings(&path, opts.render_settings.as_deref())?, &opts)?,
        Some(d) => {
            let method = match mpi_composite.unwrap_or(Composite::Tree) {
                Composite::Tree => amrcast::dist::composite::Method::Tree,
                Composite::Swap => amrcast::dist::composite::Method::Swap,
            };
            match render_mpi(&path, &opts, d, method)? {
                Some(s) => s,
                None => return Ok(()), // not rank 0
            }
        }
    };
    if !quiet && !summary.skipped.is_empty() && summary.rendered.is_empty() {
        let n = summary.skipped.len();
        let what = if n == 1 { "the one frame is".to_string() } else { format!("all {n} frames are") };
        eprintln!("{what} already complete (use --force to render again)");
    }
    Ok(())
}

fn export_usd(
    path: &std::path::Path,
    output: &std::path::Path,
    frames: Option<String>,
    up_axis: UpAxisArg,
    meters_per_unit: Option<f64>,
    render_settings: Option<&str>,
    quiet: bool,
) -> anyhow::Result<()> {
    use amrcast::scene::export_usd::{export_usd, ExportOptions, UpAxis};
    let scene = amrcast::scene::Scene::load_with_settings(path, render_settings)?;
    let frames = frames.map(|f| amrcast::scene::parse_frames(&f).context("--frames")).transpose()?;
    let up_axis = match up_axis {
        UpAxisArg::Y => UpAxis::Y,
        UpAxisArg::Z => UpAxis::Z,
    };
    let report = export_usd(&scene, output, &ExportOptions { frames, up_axis, meters_per_unit })?;
    for w in &report.warnings {
        amrcast::monitor::warn(w);
    }
    if !quiet {
        eprintln!(
            "wrote {}: {} fields, cameras {}, frames {}-{}",
            output.display(),
            report.fields.len(),
            report.cameras.join(", "),
            report.frames.0,
            report.frames.1
        );
    }
    Ok(())
}

#[cfg(feature = "mpi")]
fn render_mpi(
    path: &std::path::Path,
    opts: &amrcast::app::sequence::RunOptions,
    d: amrcast::dist::Decomposition,
    method: amrcast::dist::composite::Method,
) -> anyhow::Result<Option<amrcast::app::sequence::Summary>> {
    amrcast::app::mpi::render(path, opts, d, method)
}

#[cfg(not(feature = "mpi"))]
fn render_mpi(
    _: &std::path::Path,
    _: &amrcast::app::sequence::RunOptions,
    _: amrcast::dist::Decomposition,
    _: amrcast::dist::composite::Method,
) -> anyhow::Result<Option<amrcast::app::sequence::Summary>> {
    anyhow::bail!("--mpi-decomposition: this amrcast was built without MPI (build with `--features mpi`, docs/mpi.md)")
}

fn preview(args: &amrcast::app::preview::PreviewArgs) -> anyhow::Result<()> {
    let written = amrcast::app::preview::run(args)?;
    if !args.quiet {
        match written.as_slice() {
            [one] => eprintln!("wrote {}", one.display()),
            [first, .., last] => eprintln!("wrote {} files: {} .. {}", written.len(), first.display(), last.display()),
            [] => {}
        }
    }
    Ok(())
}

fn info(input: &str, json: bool, all_boxes: bool) -> anyhow::Result<()> {
    let (stored, header) = if source::kind_of(input)? == InputKind::Vdb {
        let (file, stored) = vdbio::read_layout(std::path::Path::new(input))?;
        let header = format!("OpenVDB file (format {}), {} grids", file.version(), file.grid_names().len());
        (stored, header)
    } else {
        let h = source::load(input, &Selection::all())?;
        (vdbio::describe(&h), "read directly".to_string())
    };
    let text = if json {
        serde_json::to_string_pretty(&stored).context("serialising the hierarchy")? + "\n"
    } else {
        render_info(input, &header, &stored, all_boxes)
    };
    // Not print!: a full or closed stdout is an error, not a panic.
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).context("cannot write to standard output")
}

fn render_info(input: &str, header: &str, s: &StoredHierarchy, all_boxes: bool) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(o, "{input}: {header}; source {}", s.source);
    let _ = writeln!(
        o,
        "domain: {:?} .. {:?} ({}), level 0 = {} x {} x {} cells",
        s.domain_left, s.domain_right, s.length_unit, s.domain_dims[0], s.domain_dims[1], s.domain_dims[2]
    );
    if s.world.scale != 1.0 {
        let _ = writeln!(o, "world: (position - {:?}) * {}", s.world.offset, s.world.scale);
    }
    let _ = writeln!(o, "levels: {}, cells: {}", s.levels.len(), s.total_cells());
    for (l, lv) in s.levels.iter().enumerate() {
        let cells: u64 = lv.boxes.iter().map(|b| b.cells()).sum();
        let _ = writeln!(
            o,
            "  level {l}: ratio {}, cell size {:?}, {} boxes, {} cells",
            lv.ratio,
            lv.cell_size,
            lv.boxes.len(),
            cells
        );
        let shown = if all_boxes { lv.boxes.len() } else { lv.boxes.len().min(8) };
        for (i, b) in lv.boxes.iter().take(shown).enumerate() {
            let _ = writeln!(o, "    box {i}: {b} ({} cells)", b.cells());
        }
        if shown < lv.boxes.len() {
            let _ = writeln!(o, "    ... {} more (--boxes lists all)", lv.boxes.len() - shown);
        }
    }
    let _ = writeln!(o, "fields: {}", s.fields.len());
    for f in &s.fields {
        let units = if f.units.is_empty() { "no units".to_string() } else { f.units.clone() };
        let _ = writeln!(o, "  {} ({units}), grids {}", f.name, f.grids.join(", "));
        for (l, st) in f.stats.iter().enumerate() {
            let range = match (st.min, st.max) {
                (Some(a), Some(b)) => format!("{a:.6e} .. {b:.6e}"),
                _ => "no finite values".into(),
            };
            let mut line = format!("    level {l}: {range}");
            if let Some(p) = st.min_positive {
                let _ = write!(line, ", smallest positive {p:.6e}");
            }
            if st.nonfinite() > 0 {
                let _ = write!(line, ", {} NaN, {} Inf", st.nan, st.inf);
            }
            let _ = writeln!(o, "{line}");
        }
    }
    o
}
