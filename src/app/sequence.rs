//! Rendering a scene's outputs over their frames: frame ranges, shards for
//! job arrays, resume, stereo files, progress.
//!
//! Every frame file is written to a temporary name and renamed when
//! complete, so a killed run never leaves a half frame under a frame's name;
//! a rerun skips the frames already complete (resume) and removes temporary
//! files a killed run left for the frames it renders again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};

use crate::amr::Selection;
use crate::atomic::TempTarget;
use crate::camera::Camera;
use crate::monitor::Progress;
use crate::output::normalize::{
    frame_stats, sequence_scales, FrameStats, Metering, NormMode, Sidecar, SidecarFrame, DEFAULT_PERCENTILE,
    DEFAULT_SMOOTHING,
};
use crate::output::{write_exr, write_exr_stereo, AttrValue, Compression, ExrOptions, Image, PixelType, STEREO_VIEWS};
use crate::render::integrate::Integrator;
use crate::render::volume::VolumeOptions;
use crate::render::Volume;
use crate::render::{render_with, AovRequest, RenderStats};
use crate::scene::{Bounds, CompressionKind, OutputSpec, PixelKind, Scene, Shot};
use crate::source;
use crate::transfer::TransferFunction;

/// Which part of the work this run does.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Only frames in this inclusive range.
    pub frames: Option<(i64, i64)>,
    /// `(index, count)`: this run takes every `count`-th frame from `index`
    /// (0-based), as a job array would split the work.
    pub shard: Option<(usize, usize)>,
    /// Re-render frames that already exist.
    pub force: bool,
    pub quiet: bool,
    /// Cap on resident brick data in bytes (`--memory`).
    pub memory: Option<usize>,
}

/// Parses `I/N` (0 <= I < N).
pub fn parse_shard(s: &str) -> anyhow::Result<(usize, usize)> {
    let bad =
        || anyhow::anyhow!("shard \"{s}\" must be I/N with 0 <= I < N (I counts from 0, like SLURM_ARRAY_TASK_ID)");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Parses a byte count: a number with an optional K, M, G or T suffix
/// (powers of 1024; `KiB`, `MB` and the like accepted), e.g. `512M`, `1.5G`.
pub fn parse_bytes(s: &str) -> anyhow::Result<usize> {
    let t = s.trim();
    let split = t.find(|c: char| c.is_ascii_alphabetic()).unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let shift = match unit.to_ascii_uppercase().trim_end_matches('B').trim_end_matches('I') {
        "" => 0,
        "K" => 10,
        "M" => 20,
        "G" => 30,
        "T" => 40,
        _ => bail!("\"{s}\": unknown unit \"{unit}\" (use K, M, G or T, powers of 1024)"),
    };
    let v: f64 = num.trim().parse().map_err(|_| anyhow::anyhow!("\"{s}\" is not a size such as 512M or 2G"))?;
    if !(v.is_finite() && v > 0.0) {
        bail!("\"{s}\": the size must be positive");
    }
    Ok((v * (1u64 << shift) as f64) as usize)
}

/// The shard from `SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT` (offset by
/// `SLURM_ARRAY_TASK_MIN` when set), if running in a job array.
pub fn shard_from_env() -> anyhow::Result<Option<(usize, usize)>> {
    let get = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
    let (Some(id), Some(count)) = (get("SLURM_ARRAY_TASK_ID"), get("SLURM_ARRAY_TASK_COUNT")) else {
        return Ok(None);
    };
    let min = get("SLURM_ARRAY_TASK_MIN").unwrap_or_else(|| "0".into());
    let num = |k: &str, v: &str| v.parse::<usize>().with_context(|| format!("{k}={v} is not a number"));
    let (id, count, min) =
        (num("SLURM_ARRAY_TASK_ID", &id)?, num("SLURM_ARRAY_TASK_COUNT", &count)?, num("SLURM_ARRAY_TASK_MIN", &min)?);
    parse_shard(&format!("{}/{count}", id.saturating_sub(min))).map(Some)
}

/// One frame of one output: one file, or two for per-eye stereo.
struct Job {
    output: usize,
    frame: i64,
    paths: Vec<PathBuf>,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    pub rendered: Vec<PathBuf>,
    pub skipped: Vec<PathBuf>,
    pub warnings: Vec<String>,
}

/// Whether `path` is a complete EXR (its header reads).
fn complete(path: &Path) -> bool {
    path.is_file() && exr::meta::MetaData::read_from_file(path, false).is_ok()
}

/// Removes `.NAME.tmp-*` siblings a killed run left behind.
fn remove_stale_temps(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else { return };
    let prefix = format!(".{}.tmp-", name.to_string_lossy());
    let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Opens the volume a scene needs (only its field, up to its max level;
/// from a `.vdb`, only the bricks a render uses are read, within `opts`).
pub fn load_volume(scene: &Scene, opts: &VolumeOptions) -> anyhow::Result<(Volume, Bounds)> {
    let f = &scene.file;
    let p = scene.path.display();
    let tf = TransferFunction::from_spec(&f.transfer).with_context(|| format!("{p}: [transfer]"))?;
    let input = scene.resolve(&f.volume.file);
    let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
    let src =
        source::bricks(&input.to_string_lossy(), &f.volume.field, &sel).with_context(|| format!("{p}: [volume]"))?;
    let domain = (src.geometry.domain_left, src.geometry.domain_right);
    Ok((Volume::open(src, tf, opts).with_context(|| format!("{p}: [volume]"))?, domain))
}

/// How a run renders its views: [`Serial`] here, or one rank's share of a
/// distributed render (`dist`). Every rank of a distributed run calls these
/// in the same sequence.
pub trait ViewRenderer {
    /// Opens the volume (once, when there is work); returns the domain.
    fn open(&mut self, scene: &Scene, memory: Option<usize>) -> anyhow::Result<Bounds>;
    /// Renders one view; `None` on a rank that does not write.
    fn render(
        &mut self,
        cam: &Camera,
        it: &Integrator,
        aovs: &AovRequest,
        progress: bool,
    ) -> anyhow::Result<Option<(Image, RenderStats)>>;
    /// Which jobs to render (`todo[k]`: job k is not complete), as the
    /// writing rank decided, so that all ranks agree.
    fn agree(&mut self, todo: Vec<bool>) -> anyhow::Result<Vec<bool>> {
        Ok(todo)
    }
    /// Whether this process writes the frames.
    fn writes(&self) -> bool {
        true
    }
}

/// The renderer of a single process: the whole volume, opened as `--memory`
/// allows, from the scene's `[volume] file` or from a hierarchy in memory.
#[derive(Default)]
pub struct Serial {
    vol: Option<Volume>,
    hierarchy: Option<std::sync::Arc<crate::amr::Hierarchy>>,
}

impl Serial {
    /// A renderer that opens scenes' volumes from `h` (their `[volume]
    /// field` and `max_level` select; `file` is not read).
    pub fn in_memory(h: std::sync::Arc<crate::amr::Hierarchy>) -> Self {
        Serial { vol: None, hierarchy: Some(h) }
    }
}

impl ViewRenderer for Serial {
    fn open(&mut self, scene: &Scene, memory: Option<usize>) -> anyhow::Result<Bounds> {
        let opts = VolumeOptions { budget: memory, ..Default::default() };
        let (vol, domain) = match &self.hierarchy {
            Some(h) => crate::app::frame::open_in_memory(scene, h, &opts)?,
            None => load_volume(scene, &opts)?,
        };
        self.vol = Some(vol);
        Ok(domain)
    }

    fn render(
        &mut self,
        cam: &Camera,
        it: &Integrator,
        aovs: &AovRequest,
        progress: bool,
    ) -> anyhow::Result<Option<(Image, RenderStats)>> {
        let vol = self.vol.as_ref().expect("the volume is opened before rendering");
        Ok(render_with(vol, cam, it, aovs, progress).map(Some)?)
    }
}

/// The pre-pass camera of `c`: about 64 pixels on the long side.
fn prepass_camera(c: &Camera) -> Camera {
    let mut c = c.clone();
    let k = (c.resolution[0].max(c.resolution[1]) as f64 / 64.0).max(1.0);
    c.resolution = c.resolution.map(|v| ((v as f64 / k).round() as usize).max(1));
    c
}

/// The line that announces output `i`'s pre-pass: what it renders and how
/// to do without it.
fn prepass_note(scene: &Scene, i: usize, domain: Bounds) -> anyhow::Result<String> {
    let o = &scene.file.output[i];
    let frames = scene.output_frames(i)?;
    let (cam, views) = match scene.shot(&o.camera, frames[0], domain)? {
        Shot::Mono(c) => (c, 1),
        Shot::Stereo { eyes, .. } => (eyes[0].clone(), 2),
    };
    let [w, h] = prepass_camera(&cam).resolution;
    let n = frames.len();
    Ok(format!(
        "output {} (camera \"{}\"): normalization = \"sequence\": a pre-pass renders {} at {w}x{h} pixels{} first \
         (normalization = \"frame\" or \"none\" has none)",
        i + 1,
        o.camera,
        if n == 1 { "its one frame".to_string() } else { format!("all {n} frames of the output") },
        if views == 2 { ", both eyes," } else { "" },
    ))
}

/// The normalisation scales of output `i` for all its frames, from a
/// low-resolution pre-pass (about 64 pixels on the long side); `None` on a
/// rank that does not write.
pub(crate) fn prepass_scales(
    scene: &Scene,
    i: usize,
    r: &mut dyn ViewRenderer,
    domain: Bounds,
) -> anyhow::Result<Option<BTreeMap<i64, (f64, f64)>>> {
    let o = &scene.file.output[i];
    let q = o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE);
    let it = scene.integrator();
    let mut levels = Vec::new();
    for frame in scene.output_frames(i)? {
        let cams = match scene.shot(&o.camera, frame, domain)? {
            Shot::Mono(c) => vec![c],
            Shot::Stereo { eyes, .. } => eyes.to_vec(),
        };
        let mut views = Vec::new();
        for c in &cams {
            let rendered = r.render(&prepass_camera(c), &it, &AovRequest::default(), false).with_context(|| {
                format!("{}: output {} (camera \"{}\"), frame {}", scene.path.display(), i + 1, o.camera, frame)
            })?;
            views.extend(rendered.map(|v| v.0));
        }
        let refs: Vec<&Image> = views.iter().collect();
        if refs.len() == cams.len() {
            levels.push((frame, frame_stats(&refs, q, o.normalization_metering).reference));
        }
    }
    if levels.is_empty() {
        return Ok(None);
    }
    let scales = sequence_scales(&levels, o.normalization_smoothing.unwrap_or(DEFAULT_SMOOTHING));
    Ok(Some(levels.iter().zip(scales).map(|(&(f, l), s)| (f, (s, l))).collect()))
}

/// A short stable hash of the scene file's text (FNV-1a, 64 bits).
fn scene_hash(scene: &Scene) -> String {
    let bytes = std::fs::read(&scene.path).unwrap_or_default();
    let h = bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3));
    format!("{h:016x}")
}

fn m44f(m: [[f64; 4]; 4]) -> AttrValue {
    AttrValue::M44f(m.map(|r| r.map(|v| v as f32)))
}

/// Header attributes of one frame file.
fn attributes(
    scene: &Scene,
    o: &OutputSpec,
    frame: i64,
    cams: &[(&str, &Camera)],
    stats: &FrameStats,
    scale: f64,
    hash: &str,
) -> Vec<(String, AttrValue)> {
    let mut a: Vec<(String, AttrValue)> = Vec::new();
    let s = |v: &str| AttrValue::String(v.to_string());
    for (k, (view, cam)) in cams.iter().enumerate() {
        // The default (first) view gets OpenEXR's standard names.
        let suffix = if k == 0 { String::new() } else { format!("_{view}") };
        a.push((format!("worldToCamera{suffix}"), m44f(cam.world_to_camera())));
        if let Some(ndc) = cam.world_to_ndc() {
            a.push((format!("worldToNDC{suffix}"), m44f(ndc)));
        }
    }
    a.push(("amrcast.frame".into(), AttrValue::Int(frame as i32)));
    a.push(("amrcast.camera".into(), s(&o.camera)));
    a.push((
        "amrcast.scene".into(),
        s(&scene.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()),
    ));
    a.push(("amrcast.scene_hash".into(), s(hash)));
    a.push(("amrcast.normalization.mode".into(), s(o.normalization.name())));
    a.push(("amrcast.normalization.scale".into(), AttrValue::Double(scale)));
    a.push(("amrcast.normalization.applied".into(), AttrValue::Int(o.apply_normalization as i32)));
    let metering = match o.normalization_metering {
        Metering::Highlight => "highlight",
        Metering::Average => "average",
    };
    a.push(("amrcast.normalization.metering".into(), s(metering)));
    a.push((
        "amrcast.normalization.percentile".into(),
        AttrValue::Double(o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE)),
    ));
    for (k, v) in [
        ("luminance_max", stats.luminance_max),
        ("luminance_mean", stats.luminance_mean),
        ("luminance_p50", stats.luminance_p50),
        ("luminance_p99", stats.luminance_p99),
        ("luminance_p999", stats.luminance_p999),
        ("alpha_p50", stats.alpha_p50),
        ("alpha_p99", stats.alpha_p99),
        ("reference", stats.reference),
    ] {
        a.push((format!("amrcast.stats.{k}"), AttrValue::Double(v)));
    }
    a
}

/// Adds `side`'s frames to the sidecar at `path` (entries already there for
/// the same mode, metering, percentile and `applied` are kept, so that
/// shards and MPI ranks add to each other's), under the sidecar's lock
/// ([`crate::atomic::with_lock`]: simultaneous writers take turns instead of
/// overwriting each other's entries) and by temporary file and rename (a
/// reader never sees half a file). Called only after a frame is in place,
/// so a run that writes no frame leaves no sidecar.
pub(crate) fn write_sidecar(path: &Path, mut side: Sidecar) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::atomic::create_dirs(dir)?;
    }
    crate::atomic::with_lock(path, || {
        // Sidecar temporaries are only written under the lock: any there now
        // are a killed writer's.
        remove_stale_temps(path);
        if let Ok(text) = std::fs::read_to_string(path) {
            if let Ok(old) = serde_json::from_str::<Sidecar>(&text) {
                if old.mode == side.mode
                    && old.metering == side.metering
                    && old.percentile == side.percentile
                    && old.applied == side.applied
                {
                    for (k, v) in old.frames {
                        side.frames.entry(k).or_insert(v);
                    }
                }
            }
        }
        let t = TempTarget::new(path)?;
        std::fs::write(t.path(), serde_json::to_string_pretty(&side)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        t.commit()
    })
}

/// The sidecar of an output's sequence normalisation: every frame's scale
/// from the pre-pass.
fn sequence_sidecar(o: &OutputSpec, sc: &BTreeMap<i64, (f64, f64)>) -> Sidecar {
    let mut side = Sidecar::new(
        NormMode::Sequence,
        o.normalization_metering,
        o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE),
        o.normalization_smoothing.unwrap_or(DEFAULT_SMOOTHING),
        o.apply_normalization,
    );
    for (f, (scale, reference)) in sc {
        side.frames.insert(f.to_string(), SidecarFrame { scale: *scale, reference: *reference });
    }
    side
}

/// Renders the scene's outputs as `opts` asks.
pub fn run(scene: &Scene, opts: &RunOptions) -> anyhow::Result<Summary> {
    run_with(scene, opts, &mut Serial::default())
}

/// As [`run`], rendering views with `r`; files are written only where `r`
/// returns images.
pub fn run_with(scene: &Scene, opts: &RunOptions, r: &mut dyn ViewRenderer) -> anyhow::Result<Summary> {
    let mut summary = Summary::default();
    let mut jobs = Vec::new();
    let mut exist = Vec::new();
    for i in 0..scene.file.output.len() {
        let frames = scene.output_frames(i)?;
        if let (Some(&first), Some(&last)) = (frames.first(), frames.last()) {
            exist.push(if first == last {
                format!("output {}: frame {first}", i + 1)
            } else {
                format!("output {}: frames {first}-{last}", i + 1)
            });
        }
        for frame in frames {
            if opts.frames.is_some_and(|(a, b)| frame < a || frame > b) {
                continue;
            }
            let o = &scene.file.output[i];
            let paths = if o.per_eye {
                STEREO_VIEWS.iter().map(|eye| scene.output_path(i, frame, Some(eye))).collect()
            } else {
                vec![scene.output_path(i, frame, None)]
            };
            jobs.push(Job { output: i, frame, paths });
        }
    }
    if let (Some((a, b)), true) = (opts.frames, jobs.is_empty()) {
        let asked = if a == b { format!("frame {a}") } else { format!("frames {a}-{b}") };
        bail!("{}: --frames asks for {asked}, but the scene has {}", scene.path.display(), exist.join("; "));
    }
    if let Some((i, n)) = opts.shard {
        jobs = jobs.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, j)| j).collect();
    }
    let mut seen = std::collections::HashSet::new();
    for p in jobs.iter().flat_map(|j| &j.paths) {
        if !seen.insert(p.clone()) {
            bail!(
                "{}: two frames would write {}; give the output path a #### frame number",
                scene.path.display(),
                p.display()
            );
        }
    }
    let wanted = r.agree(jobs.iter().map(|j| opts.force || !j.paths.iter().all(|p| complete(p))).collect())?;
    let mut todo = Vec::new();
    for (job, w) in jobs.into_iter().zip(wanted) {
        if w {
            todo.push(job);
        } else {
            summary.skipped.extend(job.paths);
        }
    }
    if todo.is_empty() {
        return Ok(summary);
    }

    let t0 = Instant::now();
    let total = todo.len();
    let skipped = summary.skipped.len();
    let stop = |completed: usize| -> anyhow::Error {
        let mut resume = format!("amrcast render {}", scene.path.display());
        if let Some((a, b)) = opts.frames {
            resume += &format!(" --frames {a}-{b}");
        }
        if let Some((i, n)) = opts.shard {
            resume += &format!(" --shard {i}/{n}");
        }
        crate::app::interrupt::Interrupted { completed, total, skipped, resume }.into()
    };
    let domain = r.open(scene, opts.memory)?;
    if crate::app::interrupt::requested() {
        return Err(stop(0));
    }
    let load_secs = t0.elapsed().as_secs_f64();
    let it = scene.integrator();
    let hash = scene_hash(scene);
    // Sequence normalisation: one pre-pass per output that has work.
    let mut scales: BTreeMap<usize, BTreeMap<i64, (f64, f64)>> = BTreeMap::new();
    let mut prepass_secs = 0.0;
    for job in &todo {
        let o = &scene.file.output[job.output];
        if o.normalization == NormMode::Sequence && !scales.contains_key(&job.output) {
            if !opts.quiet && r.writes() {
                // Seconds of low-resolution renders before the first frame
                // starts: say what they are.
                eprintln!("{}", prepass_note(scene, job.output, domain)?);
            }
            let t = Instant::now();
            let Some(sc) = prepass_scales(scene, job.output, r, domain)? else {
                scales.insert(job.output, BTreeMap::new());
                continue;
            };
            if crate::app::interrupt::requested() {
                return Err(stop(0)); // the pre-pass was cut short: record nothing
            }
            // The sidecar is written with the output's first frame (below):
            // a run that fails before it leaves none.
            scales.insert(job.output, sc);
            prepass_secs += t.elapsed().as_secs_f64();
        }
    }
    let writes = r.writes();
    let many = todo.len() > 1;
    let bar = Progress::new(!opts.quiet && many, todo.len() as u64, "frames");
    let mut warned = vec![false; scene.file.output.len()];
    let mut sidecar_written = vec![false; scene.file.output.len()];
    for (done, job) in todo.iter().enumerate() {
        if crate::app::interrupt::requested() {
            bar.finish();
            return Err(stop(done));
        }
        let o = &scene.file.output[job.output];
        let shot = scene.shot(&o.camera, job.frame, domain)?;
        let mut exr = ExrOptions {
            pixel: match o.pixel {
                PixelKind::Half => PixelType::Half,
                PixelKind::Float => PixelType::Float,
            },
            compression: match o.compression {
                CompressionKind::Zip => Compression::Zip,
                CompressionKind::Piz => Compression::Piz,
                CompressionKind::Dwaa => Compression::Dwaa,
                CompressionKind::None => Compression::None,
            },
            ..Default::default()
        };
        let aovs = crate::app::frame::aov_request(o);
        for p in job.paths.iter().filter(|_| writes) {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                crate::atomic::create_dirs(dir)?;
            }
            remove_stale_temps(p);
        }
        let t1 = Instant::now();
        let row_bar = !opts.quiet && !many;
        let (cams, labels): (Vec<Camera>, Vec<&str>) = match &shot {
            Shot::Mono(cam) => (vec![cam.clone()], vec![""]),
            Shot::Stereo { eyes, parallax, budget, interocular } => {
                if *parallax > *budget && !warned[job.output] && writes {
                    warned[job.output] = true;
                    let w = format!(
                        "{}: camera \"{}\": largest on-screen parallax ≈ {:.3} of the image width exceeds the budget {:.3} \
                         (interocular {interocular:.4}); reduce interocular or move zero_parallax",
                        scene.path.display(),
                        o.camera,
                        parallax,
                        budget
                    );
                    crate::monitor::warn(&w);
                    summary.warnings.push(w);
                }
                (eyes.to_vec(), STEREO_VIEWS.to_vec())
            }
        };
        let mut views = Vec::with_capacity(cams.len());
        let (mut samples, mut pixels) = (0, 0);
        for cam in &cams {
            let rendered = r.render(cam, &it, &aovs, row_bar).with_context(|| {
                format!(
                    "{}: output {} (camera \"{}\"), frame {}",
                    scene.path.display(),
                    job.output + 1,
                    o.camera,
                    job.frame
                )
            })?;
            if let Some((img, st)) = rendered {
                samples += st.samples;
                pixels += st.rays;
                views.push(img);
            }
        }
        if crate::app::interrupt::requested() {
            // Stopped inside the frame (the render loop skips the remaining
            // rows): nothing of it is written.
            bar.finish();
            return Err(stop(done));
        }
        if views.len() < cams.len() {
            continue; // a rank that does not write
        }
        let render_secs = t1.elapsed().as_secs_f64();
        let q = o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE);
        let sequence = scales.get(&job.output).and_then(|s| s.get(&job.frame)).map(|s| s.0);
        let (stats, scale) = crate::app::frame::normalise(o, &mut views, sequence);
        let named: Vec<(&str, &Camera)> = labels.iter().copied().zip(cams.iter()).collect();
        exr.attributes = attributes(scene, o, job.frame, &named, &stats, scale, &hash);
        match (views.len(), o.per_eye) {
            (1, _) => write_exr(&job.paths[0], &views[0], &exr)?,
            (_, false) => write_exr_stereo(&job.paths[0], &views[0], &views[1], &exr)?,
            (_, true) => {
                for (k, (p, v)) in job.paths.iter().zip(&views).enumerate() {
                    let mut one = exr.clone();
                    one.attributes = attributes(scene, o, job.frame, &named[k..=k], &stats, scale, &hash);
                    one.attributes.push(("amrcast.eye".into(), AttrValue::String(labels[k].into())));
                    write_exr(p, v, &one)?;
                }
            }
        }
        // The frame is in place: now its sidecar entry (frame mode), or the
        // pre-pass's entries once per output (sequence mode).
        match o.normalization {
            NormMode::Frame => {
                let mut side = Sidecar::new(NormMode::Frame, o.normalization_metering, q, 0.0, o.apply_normalization);
                side.frames.insert(job.frame.to_string(), SidecarFrame { scale, reference: stats.reference });
                write_sidecar(&scene.sidecar_path(job.output), side)?;
            }
            NormMode::Sequence if !sidecar_written[job.output] => {
                if let Some(sc) = scales.get(&job.output).filter(|sc| !sc.is_empty()) {
                    write_sidecar(&scene.sidecar_path(job.output), sequence_sidecar(o, sc))?;
                }
                sidecar_written[job.output] = true;
            }
            _ => {}
        }
        let secs = t1.elapsed().as_secs_f64();
        bar.inc();
        if !opts.quiet && !many {
            eprintln!(
                "wrote {} (camera \"{}\", frame {}): {:.3} s, {:.1} M samples/s, {:.4} s/Mpixel; load {:.2} s; \
                 {}write {:.3} s",
                job.paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "),
                o.camera,
                job.frame,
                render_secs,
                samples as f64 / render_secs / 1e6,
                render_secs / (pixels as f64 / 1e6),
                load_secs,
                if prepass_secs > 0.0 {
                    format!("normalisation pre-pass {prepass_secs:.2} s; ")
                } else {
                    String::new()
                },
                secs - render_secs
            );
        }
        summary.rendered.extend(job.paths.iter().cloned());
    }
    bar.finish();
    if !opts.quiet && many {
        eprintln!(
            "rendered {} frames in {:.1} s{} ({} already complete, skipped)",
            summary.rendered.len(),
            t0.elapsed().as_secs_f64(),
            if prepass_secs > 0.0 {
                format!(", normalisation pre-pass {prepass_secs:.1} s of it")
            } else {
                String::new()
            },
            summary.skipped.len()
        );
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::tests::GOOD;

    #[test]
    fn frames_outside_the_scene_are_an_error_saying_what_exists() {
        let text = GOOD.replace("path = \"x.exr\"", "path = \"never/x.####.exr\"\nframes = \"1-3\"");
        let scene = Scene::parse(&text, Path::new("s.toml")).unwrap();
        let opts = RunOptions { frames: Some((500, 600)), quiet: true, ..Default::default() };
        let e = run(&scene, &opts).unwrap_err().to_string();
        assert!(e.contains("--frames asks for frames 500-600") && e.contains("output 1: frames 1-3"), "{e}");
        let opts = RunOptions { frames: Some((7, 7)), quiet: true, ..Default::default() };
        assert!(run(&scene, &opts).unwrap_err().to_string().contains("asks for frame 7"));
    }

    #[test]
    fn ods_under_a_memory_budget_names_the_scene_and_camera() {
        let text = GOOD.replace("type = \"Camera\"", "type = \"Camera\"\nlens = \"equirect\"").replace(
            "[[output]]\ncamera = \"main\"",
            "[camera.eyes]\ntype = \"StereoPair\"\ncamera = \"main\"\n[[output]]\ncamera = \"eyes\"",
        );
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("s.toml");
        std::fs::write(&path, text).unwrap();
        let scene = Scene::load(&path).unwrap();
        let opts = RunOptions { quiet: true, memory: Some(1), ..Default::default() };
        let e = format!("{:#}", run(&scene, &opts).unwrap_err());
        assert!(e.contains("s.toml: output 1 (camera \"eyes\"), frame 1") && e.contains("(ODS)"), "{e}");
        assert!(!d.path().join("x.exr").exists());
    }
}
