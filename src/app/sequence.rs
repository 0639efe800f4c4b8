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
use crate::app::plan::{Job, Plan};
use crate::atomic::TempTarget;
use crate::camera::Camera;
use crate::monitor::Progress;
use crate::output::normalize::{
    frame_stats, sequence_scales_looped, FrameStats, Metering, NormMode, Sidecar, SidecarFrame, DEFAULT_PERCENTILE,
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
    /// Print nothing but warnings: no progress bars, no pre-pass notes, no
    /// per-frame or end-of-run lines.
    pub quiet: bool,
    /// Cap on resident brick data in bytes (`--memory`).
    pub memory: Option<usize>,
    /// The USD stage's RenderSettings prim the scene is read with
    /// (`--render-settings`; MPI ranks read it so, and the resume command
    /// an interrupted run prints repeats it).
    pub render_settings: Option<String>,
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

/// The shard from `SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT`, if
/// running in a job array: task `(id - SLURM_ARRAY_TASK_MIN) /
/// SLURM_ARRAY_TASK_STEP` of the count (`--array=0-6:2` has tasks 0, 2, 4,
/// 6: shards 0..4 of 4). Variables that do not make a shard (an id off the
/// step, an index not below the count) are an error pointing to `--shard`.
pub fn shard_from_env() -> anyhow::Result<Option<(usize, usize)>> {
    shard_from(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))
}

/// [`shard_from_env`] with the variables from `get`.
fn shard_from(get: impl Fn(&str) -> Option<String>) -> anyhow::Result<Option<(usize, usize)>> {
    let (Some(id), Some(count)) = (get("SLURM_ARRAY_TASK_ID"), get("SLURM_ARRAY_TASK_COUNT")) else {
        return Ok(None);
    };
    let num = |k: &str, v: &str| v.parse::<usize>().with_context(|| format!("{k}={v} is not a number"));
    let or = |k: &str, default: usize| get(k).map_or(Ok(default), |v| num(k, &v));
    let (id, count) = (num("SLURM_ARRAY_TASK_ID", &id)?, num("SLURM_ARRAY_TASK_COUNT", &count)?);
    let (min, step) = (or("SLURM_ARRAY_TASK_MIN", 0)?, or("SLURM_ARRAY_TASK_STEP", 1)?);
    let vars = format!(
        "SLURM_ARRAY_TASK_ID={id}, SLURM_ARRAY_TASK_MIN={min}, SLURM_ARRAY_TASK_STEP={step}, \
         SLURM_ARRAY_TASK_COUNT={count}"
    );
    let fix = "give the shard with --shard I/N (0 <= I < N) instead";
    if step == 0 || id < min || (id - min) % step != 0 {
        bail!("job array: {vars}: the task id is not the first id plus a whole number of steps; {fix}");
    }
    let i = (id - min) / step;
    if i >= count {
        bail!("job array: {vars}: task {i} (the id's steps from the first) is not below the count; {fix}");
    }
    Ok(Some((i, count)))
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// The files written, in the order they were written.
    pub rendered: Vec<PathBuf>,
    /// The files of frames found complete and not rendered again (resume).
    pub skipped: Vec<PathBuf>,
    /// The warnings printed (stereo parallax over budget), one per output
    /// at most.
    pub warnings: Vec<String>,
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

/// The domain of `scene`'s `[volume] file`: from a `.vdb`'s layout, else
/// from its coarsest level (only the scene's field).
fn volume_domain(scene: &Scene) -> anyhow::Result<Bounds> {
    let f = &scene.file;
    let p = scene.path.display();
    let input = scene.resolve(&f.volume.file).to_string_lossy().into_owned();
    if source::kind_of(&input).with_context(|| format!("{p}: [volume]"))? == source::InputKind::Vdb {
        let (_, stored) = crate::vdbio::read_layout(Path::new(&input)).with_context(|| format!("{p}: [volume]"))?;
        return Ok((stored.domain_left, stored.domain_right));
    }
    let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: Some(0) };
    let h = source::load(&input, &sel).with_context(|| format!("{p}: [volume]"))?;
    Ok((h.domain_left, h.domain_right))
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
    /// The domain of the scene's volume, without opening it for rendering
    /// (the `.vdb`'s layout, or another input's coarsest level): for
    /// checking the cameras of a run that renders nothing.
    fn domain(&mut self, scene: &Scene) -> anyhow::Result<Bounds> {
        volume_domain(scene)
    }
    /// What identifies the data the views are rendered from, for reusing a
    /// sequence pre-pass ([`input_stamp`] of the scene's volume file);
    /// `None` when nothing can (data handed over in memory).
    fn data_stamp(&self, scene: &Scene) -> Option<String> {
        input_stamp(scene)
    }
}

/// What identifies the data the scene renders beyond its own text: the
/// volume ([`path_stamp`] of its file or directory, such as a plotfile; the
/// spec itself for a synthetic dataset, which the scene's hash covers) and
/// every USD layer its cameras come from (`usd = …`, with the layers it
/// sublayers; for a stage, the stage and its sublayers).
fn input_stamp(scene: &Scene) -> Option<String> {
    let spec = &scene.file.volume.file;
    let volume = if spec.starts_with("synthetic:") { spec.clone() } else { path_stamp(&scene.resolve(spec))? };
    // Each layer opened once: a stage's cameras all name the stage.
    let roots: std::collections::BTreeSet<PathBuf> =
        scene.file.camera.values().filter_map(|c| c.usd.as_deref()).map(|rel| scene.resolve(rel)).collect();
    let mut layers = roots.clone();
    for file in &roots {
        layers.extend(crate::usd::import::layer_stack(file).ok()?);
    }
    if layers.is_empty() {
        return Some(volume);
    }
    let stamps: Option<Vec<String>> =
        layers.iter().map(|f| Some(format!("{}={}", f.display(), path_stamp(f)?))).collect();
    Some(format!("{volume}; layers {}", stamps?.join(",")))
}

/// The size and modification time of a file; for a directory, those of
/// every file under it, by path relative to it (sorted). Every file, not
/// only the top-level entries: a level's data rewritten in place inside a
/// plotfile's `Level_0/` changes no entry of the plotfile directory
/// itself, nor the subdirectory's own time. `None` where something cannot
/// be read (the pre-pass is then rendered again).
fn path_stamp(path: &Path) -> Option<String> {
    let stamp = |m: &std::fs::Metadata| -> Option<String> {
        let t = m.modified().ok()?.duration_since(std::time::UNIX_EPOCH).ok()?;
        Some(format!("{}@{}.{:09}", m.len(), t.as_secs(), t.subsec_nanos()))
    };
    let meta = std::fs::metadata(path).ok()?;
    if !meta.is_dir() {
        return stamp(&meta);
    }
    let mut entries = Vec::new();
    let mut dirs = vec![path.to_path_buf()];
    // Directories entered, by their real path: links are followed (a level
    // may live elsewhere), each directory once (a link to an ancestor ends).
    let mut seen: std::collections::HashSet<PathBuf> = path.canonicalize().into_iter().collect();
    while let Some(dir) = dirs.pop() {
        for e in std::fs::read_dir(&dir).ok()? {
            let e = e.ok()?;
            let rel = e.path().strip_prefix(path).ok()?.to_string_lossy().into_owned();
            // Through a link, as the reader goes; a dangling link by itself.
            let Ok(m) = std::fs::metadata(e.path()) else {
                entries.push(format!("{rel}=dangling {}", stamp(&std::fs::symlink_metadata(e.path()).ok()?)?));
                continue;
            };
            if m.is_dir() {
                if seen.insert(e.path().canonicalize().ok()?) {
                    dirs.push(e.path());
                }
            } else {
                entries.push(format!("{rel}={}", stamp(&m)?));
            }
        }
    }
    entries.sort();
    Some(entries.join(","))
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
    fn domain(&mut self, scene: &Scene) -> anyhow::Result<Bounds> {
        match &self.hierarchy {
            Some(h) => Ok((h.domain_left, h.domain_right)),
            None => volume_domain(scene),
        }
    }

    fn data_stamp(&self, scene: &Scene) -> Option<String> {
        // A hierarchy handed over in memory (Python) has no file to stamp.
        self.hierarchy.is_none().then(|| input_stamp(scene)).flatten()
    }

    fn open(&mut self, scene: &Scene, memory: Option<usize>) -> anyhow::Result<Bounds> {
        let opts = VolumeOptions { budget: memory, reconstruction: scene.reconstruction(), ..Default::default() };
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
    let frames = scene.output_frames(i)?;
    // A loop's period: the output's frames, the first following the last.
    let period = o.normalization_loop.then_some(frames.len() as i64);
    for frame in frames {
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
    let scales = sequence_scales_looped(&levels, o.normalization_smoothing.unwrap_or(DEFAULT_SMOOTHING), period);
    Ok(Some(levels.iter().zip(scales).map(|(&(f, l), s)| (f, (s, l))).collect()))
}

/// Output `i`'s sequence-normalisation scales as a run of `amrcast render`
/// gets them: from the sidecar a run over the same scene and data left
/// ([`reusable_scales`]), else from the pre-pass ([`prepass_scales`]).
pub(crate) fn sequence_scales_of(
    scene: &Scene,
    i: usize,
    r: &mut dyn ViewRenderer,
    domain: Bounds,
) -> anyhow::Result<Option<BTreeMap<i64, (f64, f64)>>> {
    if let Some(data) = r.data_stamp(scene) {
        if let Some(scales) = reusable_scales(scene, i, &format!("scene {}; data {data}", scene_hash(scene))) {
            return Ok(Some(scales));
        }
    }
    prepass_scales(scene, i, r, domain)
}

/// A short stable hash (FNV-1a, 64 bits) of the scene file's bytes and of
/// the scene they were read as: for a USD stage that is the scene of the
/// RenderSettings prim rendered (`--render-settings`), so two prims of one
/// stage are two scenes. Nothing of the run is in it (`--frames`,
/// `--shard`, the working directory, the scene's path as typed): every job
/// of a farm rendering one scene records the same hash, and a resumed run
/// keeps only frames of its scene ([`crate::app::plan`]).
pub(crate) fn scene_hash(scene: &Scene) -> String {
    let bytes = std::fs::read(&scene.path).unwrap_or_default();
    let fnv = |h: u64, bytes: &[u8]| bytes.iter().fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3));
    let mut h = fnv(0xcbf29ce484222325u64, &bytes);
    // A TOML or JSON file is its own scene text (its hash as before); a
    // stage's scene, or a dict's (no file), is more than the file's bytes.
    // Its comments are not (a stage's scene opens with one naming the
    // stage by the path it was given).
    if scene.text().as_bytes() != bytes.as_slice() {
        for line in scene.text().lines().filter(|l| !l.trim_start().starts_with('#')) {
            h = fnv(h, line.as_bytes());
            h = fnv(h, b"\n");
        }
    }
    format!("{h:016x}")
}

fn m44f(m: [[f64; 4]; 4]) -> AttrValue {
    AttrValue::M44f(m.map(|r| r.map(|v| v as f32)))
}

/// `fps` as OpenEXR's `framesPerSecond` rational: exact for whole rates,
/// NTSC's 30000/1001 (given as that ratio) and decimals to four places
/// (29.97 = 2997/100), else to 1e-4 of a frame per second.
fn frame_rate(fps: f64) -> (i32, u32) {
    for d in [1u32, 1001, 10, 100, 1000, 10_000] {
        let n = (fps * d as f64).round();
        if (n / d as f64 - fps).abs() <= 1e-12 * fps.abs().max(1.0) && n.abs() < i32::MAX as f64 {
            return (n as i32, d);
        }
    }
    ((fps * 10_000.0).round().clamp(1.0, i32::MAX as f64) as i32, 10_000)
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
        a.push((format!("worldToCamera{suffix}"), m44f(cam.exr_world_to_camera())));
        if let Some(ndc) = cam.exr_world_to_ndc() {
            a.push((format!("worldToNDC{suffix}"), m44f(ndc)));
        }
    }
    let (n, d) = frame_rate(scene.file.render.fps);
    a.push(("framesPerSecond".into(), AttrValue::Rational(n, d)));
    // In range: Scene::output_frames refuses frames beyond i32.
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
pub(crate) fn write_sidecar(path: &Path, side: Sidecar) -> anyhow::Result<()> {
    update_sidecar(path, side, false)
}

/// [`write_sidecar`]; with `keep_old`, the entries already there (and
/// the pre-pass they record) win over `side`'s, which only fill gaps.
fn update_sidecar(path: &Path, mut side: Sidecar, keep_old: bool) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::atomic::create_dirs(dir)?;
    }
    crate::atomic::with_lock(path, || {
        // Sidecar temporaries are only written under the lock: any there now
        // are a killed writer's.
        remove_stale_temps(path);
        if let Ok(text) = std::fs::read_to_string(path) {
            if let Ok(old) = serde_json::from_str::<Sidecar>(&text) {
                if old.same_settings(&side) {
                    if keep_old {
                        side.frames.extend(old.frames);
                        side.prepass_of = old.prepass_of;
                    } else {
                        for (k, v) in old.frames {
                            side.frames.entry(k).or_insert(v);
                        }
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

/// Puts back the sidecar entries of the frames kept (`kept`: per output,
/// from their headers) that their output's sidecar lacks: a sidecar lost
/// (deleted, or its write failed on a full disk after the frame was in
/// place) is rebuilt even by a run that renders nothing. Entries already
/// there stay.
fn restore_sidecars(scene: &Scene, kept: &BTreeMap<usize, BTreeMap<i64, SidecarFrame>>) -> anyhow::Result<()> {
    for (&i, entries) in kept {
        let o = &scene.file.output[i];
        let mut side = match o.normalization {
            NormMode::None => continue,
            NormMode::Frame => Sidecar::new(
                NormMode::Frame,
                o.normalization_metering,
                o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE),
                0.0,
                o.apply_normalization,
            ),
            NormMode::Sequence => sequence_sidecar(o, &BTreeMap::new(), None),
        };
        let path = scene.sidecar_path(i);
        let old = std::fs::read_to_string(&path).ok().and_then(|t| serde_json::from_str::<Sidecar>(&t).ok());
        let has =
            |f: &i64| old.as_ref().is_some_and(|s| s.same_settings(&side) && s.frames.contains_key(&f.to_string()));
        if entries.keys().all(has) {
            continue;
        }
        side.frames = entries.iter().map(|(f, e)| (f.to_string(), *e)).collect();
        update_sidecar(&path, side, true)?;
    }
    Ok(())
}

/// The sidecar of an output's sequence normalisation: every frame's scale
/// from the pre-pass.
fn sequence_sidecar(o: &OutputSpec, sc: &BTreeMap<i64, (f64, f64)>, prepass_of: Option<String>) -> Sidecar {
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
    side.prepass_of = prepass_of;
    side
}

/// The scales of output `i`'s whole sequence from its sidecar, if a run
/// with the same settings rendered its pre-pass from the same scene and
/// data (`prepass_of`) and the sidecar holds every frame of the output.
fn reusable_scales(scene: &Scene, i: usize, prepass_of: &str) -> Option<BTreeMap<i64, (f64, f64)>> {
    let o = &scene.file.output[i];
    let text = std::fs::read_to_string(scene.sidecar_path(i)).ok()?;
    let side: Sidecar = serde_json::from_str(&text).ok()?;
    let want = sequence_sidecar(o, &BTreeMap::new(), Some(prepass_of.to_string()));
    let same = side.same_settings(&want)
        && side.smoothing_frames == want.smoothing_frames
        && side.prepass_of == want.prepass_of;
    if !same {
        return None;
    }
    scene
        .output_frames(i)
        .ok()?
        .into_iter()
        .map(|f| side.frames.get(&f.to_string()).map(|e| (f, (e.scale, e.reference))))
        .collect()
}

/// Renders the scene's outputs as `opts` asks.
pub fn run(scene: &Scene, opts: &RunOptions) -> anyhow::Result<Summary> {
    run_with(scene, opts, &mut Serial::default())
}

/// As [`run`], rendering views with `r`; files are written only where `r`
/// returns images.
pub fn run_with(scene: &Scene, opts: &RunOptions, r: &mut dyn ViewRenderer) -> anyhow::Result<Summary> {
    let plan = Plan::new(scene, opts, r)?;
    let mut summary = Summary { skipped: plan.skipped(), ..Default::default() };
    let Plan { todo, kept, kept_entries } = plan;
    if r.writes() {
        restore_sidecars(scene, &kept_entries)?;
    }
    if todo.is_empty() {
        // Nothing renders, yet the scene is checked as a render would: a
        // camera it cannot make (a layer or the data changed since) fails
        // here rather than reporting every frame complete.
        if !kept.is_empty() {
            let domain = r.domain(scene)?;
            for job in &kept {
                scene.shot(&scene.file.output[job.output].camera, job.frame, domain)?;
            }
        }
        return Ok(summary);
    }
    if r.writes() {
        check_writable(scene, &todo)?;
    }
    let t0 = Instant::now();
    let stop = Stop { scene, opts, total: todo.len(), skipped: summary.skipped.len() };
    // Ctrl-C during a read or a brick build stops it part-way (the
    // readers and builders ask the monitor): an error while a stop is asked
    // for is that stop, and the run ends interrupted (exit 130, how to
    // resume), not as a failed read.
    let stopped = |e: anyhow::Error, done: usize| if crate::app::interrupt::requested() { stop.after(done) } else { e };
    let domain = r.open(scene, opts.memory).map_err(|e| stopped(e, 0))?;
    crate::app::plan::check_cameras(scene, domain)?;
    if crate::app::interrupt::requested() {
        return Err(stop.after(0));
    }
    let load_secs = t0.elapsed().as_secs_f64();
    let many = todo.len() > 1;
    let mut frames = FrameLoop::new(scene, domain, !opts.quiet && !many);
    frames.kept = kept_entries;
    frames.prepass(r, &todo, opts.quiet, &stop).map_err(|e| stopped(e, 0))?;
    let bar = Progress::new(!opts.quiet && many, todo.len() as u64, "frames");
    for (done, job) in todo.iter().enumerate() {
        if crate::app::interrupt::requested() {
            bar.finish();
            return Err(stop.after(done));
        }
        let rendered = frames.render(r, job, &mut summary.warnings).map_err(|e| stopped(e, done))?;
        if crate::app::interrupt::requested() {
            // Stopped inside the frame (the render loop skips the remaining
            // rows): nothing of it is written.
            bar.finish();
            return Err(stop.after(done));
        }
        let Some(rendered) = rendered else {
            continue; // a rank that does not write
        };
        let written = frames.write(job, rendered)?;
        bar.inc();
        if !opts.quiet && !many {
            eprintln!("{}", frames.frame_line(job, &written, load_secs));
        }
        summary.rendered.extend(job.paths.iter().cloned());
    }
    bar.finish();
    if !opts.quiet && many {
        eprintln!("{}", frames.run_line(&summary, t0.elapsed().as_secs_f64()));
    }
    Ok(summary)
}

/// Makes the directories `todo` writes into and writes (then removes) a
/// temporary file in each, beside its first frame: an unwritable target
/// (read-only, full of files where directories should be) fails before the
/// volume is opened and the pre-pass rendered, naming the frame.
fn check_writable(scene: &Scene, todo: &[Job]) -> anyhow::Result<()> {
    let mut seen = std::collections::HashSet::new();
    let sidecars = todo
        .iter()
        .filter(|j| scene.file.output[j.output].normalization != NormMode::None)
        .map(|j| scene.sidecar_path(j.output));
    for p in todo.iter().flat_map(|j| j.paths.iter().cloned()).chain(sidecars) {
        let dir = p.parent().map(Path::to_path_buf).unwrap_or_default();
        if !seen.insert(dir.clone()) {
            continue;
        }
        crate::atomic::create_dirs(&dir)?;
        drop(TempTarget::new(&p)?); // created, then removed
    }
    Ok(())
}

/// How an interrupted run reports itself: how far it got and the command
/// that resumes it.
struct Stop<'a> {
    scene: &'a Scene,
    opts: &'a RunOptions,
    /// Frames the run set out to render.
    total: usize,
    /// Frames found complete before it started.
    skipped: usize,
}

impl Stop<'_> {
    /// The error of a run stopped after `completed` of its frames.
    fn after(&self, completed: usize) -> anyhow::Error {
        let mut resume = format!("amrcast render {}", self.scene.path.display());
        if let Some((a, b)) = self.opts.frames {
            resume += &format!(" --frames {a}-{b}");
        }
        if let Some((i, n)) = self.opts.shard {
            resume += &format!(" --shard {i}/{n}");
        }
        if let Some(p) = &self.opts.render_settings {
            resume += &format!(" --render-settings {p}");
        }
        if let Some(m) = self.opts.memory {
            resume += &format!(" --memory {m}"); // bytes: `parse_bytes` reads a plain number
        }
        let (total, skipped) = (self.total, self.skipped);
        crate::app::interrupt::Interrupted { completed, total, skipped, resume }.into()
    }
}

/// The frame loop's state: what every frame of the run shares, and what
/// it has done once per output.
struct FrameLoop<'a> {
    scene: &'a Scene,
    domain: Bounds,
    it: Integrator,
    /// [`scene_hash`], recorded in every frame's header.
    hash: String,
    /// Whether a one-frame run shows the render's row progress.
    row_bar: bool,
    /// Sequence normalisation: per output, each frame's `(scale,
    /// reference)` from the pre-pass (empty on a rank that does not write).
    scales: BTreeMap<usize, BTreeMap<i64, (f64, f64)>>,
    /// Seconds the pre-passes took.
    prepass_secs: f64,
    /// What a sequence pre-pass renders from (scene hash and data stamp),
    /// recorded in the sidecar; `None` when the data has no stamp.
    prepass_of: Option<String>,
    /// Per output: its parallax warning was given.
    warned: Vec<bool>,
    /// Per output: its sequence sidecar was written.
    sidecar_written: Vec<bool>,
    /// Per output: the sidecar entries of the frames kept, from their
    /// headers ([`Plan::kept_entries`]).
    kept: BTreeMap<usize, BTreeMap<i64, SidecarFrame>>,
}

/// One frame's views as rendered, before normalisation.
struct Rendered {
    cams: Vec<Camera>,
    /// The EXR view name of each camera ("" for a mono frame).
    labels: Vec<&'static str>,
    views: Vec<Image>,
    samples: u64,
    pixels: u64,
    /// Rays traced (fewer than pixels where adaptive pixels interpolate).
    traced: u64,
    /// When the frame's rendering started.
    started: Instant,
}

/// The timings of a frame written.
struct Written {
    samples: u64,
    pixels: u64,
    traced: u64,
    /// Seconds from the start of rendering to the last view rendered.
    render_secs: f64,
    /// Seconds from the start of rendering to the frame (and its sidecar)
    /// in place.
    secs: f64,
}

impl<'a> FrameLoop<'a> {
    fn new(scene: &'a Scene, domain: Bounds, row_bar: bool) -> Self {
        let n = scene.file.output.len();
        FrameLoop {
            scene,
            domain,
            it: scene.integrator(),
            hash: scene_hash(scene),
            row_bar,
            scales: BTreeMap::new(),
            prepass_secs: 0.0,
            prepass_of: None,
            warned: vec![false; n],
            sidecar_written: vec![false; n],
            kept: BTreeMap::new(),
        }
    }

    /// Sequence normalisation's pre-pass: once for each output in `todo`
    /// that normalises over its sequence. An interrupt during it records
    /// nothing.
    fn prepass(&mut self, r: &mut dyn ViewRenderer, todo: &[Job], quiet: bool, stop: &Stop) -> anyhow::Result<()> {
        let scene = self.scene;
        // The stamp walks the data directory and opens the camera layers:
        // only where a sequence pre-pass may be reused or recorded.
        let sequence = todo.iter().any(|j| scene.file.output[j.output].normalization == NormMode::Sequence);
        if sequence && r.writes() {
            self.prepass_of = r.data_stamp(scene).map(|d| format!("scene {}; data {d}", self.hash));
        }
        for job in todo {
            let o = &scene.file.output[job.output];
            if o.normalization == NormMode::Sequence && !self.scales.contains_key(&job.output) {
                // A run over other frames of the same scene and data (another
                // job's frame range or shard) left the whole sequence's
                // scales: take them. The writing rank decides for all ranks,
                // which render the pre-pass together or not at all.
                let reused = self
                    .prepass_of
                    .as_deref()
                    .filter(|_| r.writes())
                    .and_then(|key| reusable_scales(scene, job.output, key));
                if r.agree(vec![reused.is_some()])?[0] {
                    if !quiet && r.writes() {
                        eprintln!(
                            "output {} (camera \"{}\"): normalization = \"sequence\": the scales of its pre-pass from {}",
                            job.output + 1,
                            o.camera,
                            scene.sidecar_path(job.output).display()
                        );
                    }
                    self.scales.insert(job.output, reused.unwrap_or_default());
                    // Already in the sidecar.
                    self.sidecar_written[job.output] = true;
                    continue;
                }
                if !quiet && r.writes() {
                    // Seconds of low-resolution renders before the first frame
                    // starts: say what they are.
                    eprintln!("{}", prepass_note(scene, job.output, self.domain)?);
                }
                let t = Instant::now();
                let Some(sc) = prepass_scales(scene, job.output, r, self.domain)? else {
                    self.scales.insert(job.output, BTreeMap::new());
                    continue;
                };
                if crate::app::interrupt::requested() {
                    return Err(stop.after(0)); // the pre-pass was cut short: record nothing
                }
                // The sidecar is written with the output's first frame
                // ([`FrameLoop::write`]): a run that fails before it leaves none.
                self.scales.insert(job.output, sc);
                self.prepass_secs += t.elapsed().as_secs_f64();
            }
        }
        Ok(())
    }

    /// Renders `job`'s views (both eyes of a stereo shot) after making its
    /// directories; warns (once per output, into `warnings` too) when a
    /// stereo shot's parallax exceeds its budget. `None` on a rank that
    /// does not write.
    fn render(
        &mut self,
        r: &mut dyn ViewRenderer,
        job: &Job,
        warnings: &mut Vec<String>,
    ) -> anyhow::Result<Option<Rendered>> {
        let scene = self.scene;
        let writes = r.writes();
        let o = &scene.file.output[job.output];
        let shot = scene.shot(&o.camera, job.frame, self.domain)?;
        let aovs = crate::app::frame::aov_request(o);
        for p in job.paths.iter().filter(|_| writes) {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                crate::atomic::create_dirs(dir)?;
            }
            remove_stale_temps(p);
        }
        let started = Instant::now();
        let (cams, labels): (Vec<Camera>, Vec<&str>) = match &shot {
            Shot::Mono(cam) => (vec![cam.clone()], vec![""]),
            Shot::Stereo { eyes, parallax, budget, interocular, remedy } => {
                if *parallax > *budget && !self.warned[job.output] && writes {
                    self.warned[job.output] = true;
                    let w = format!(
                        "{}: camera \"{}\": largest on-screen parallax ≈ {:.3} of the image width exceeds the budget {:.3} \
                         (interocular {interocular:.4}); {remedy}",
                        scene.path.display(),
                        o.camera,
                        parallax,
                        budget
                    );
                    crate::monitor::warn(&w);
                    warnings.push(w);
                }
                (eyes.to_vec(), STEREO_VIEWS.to_vec())
            }
        };
        let mut views = Vec::with_capacity(cams.len());
        let (mut samples, mut pixels, mut traced) = (0, 0, 0);
        for cam in &cams {
            let rendered = r.render(cam, &self.it, &aovs, self.row_bar).with_context(|| {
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
                traced += st.traced;
                views.push(img);
            }
        }
        if views.len() < cams.len() {
            return Ok(None);
        }
        Ok(Some(Rendered { cams, labels, views, samples, pixels, traced, started }))
    }

    /// Normalises `job`'s rendered views and writes its file(s), then its
    /// sidecar entry (frame mode) or, with the output's first frame, the
    /// pre-pass's entries (sequence mode).
    fn write(&mut self, job: &Job, rendered: Rendered) -> anyhow::Result<Written> {
        let Rendered { cams, labels, mut views, samples, pixels, traced, started } = rendered;
        let render_secs = started.elapsed().as_secs_f64();
        let (scene, hash) = (self.scene, self.hash.as_str());
        let o = &scene.file.output[job.output];
        let mut exr = exr_options(o);
        // Non-square pixels (apertures not in the resolution's proportion)
        // are recorded, so a compositor shows the frame unsquashed.
        let aspect = cams[0].pixel_aspect();
        exr.pixel_aspect = ((aspect - 1.0).abs() > 1e-6).then_some(aspect);
        let q = o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE);
        let sequence = self.scales.get(&job.output).and_then(|s| s.get(&job.frame)).map(|s| s.0);
        let (stats, scale) = crate::app::frame::normalise(o, &mut views, sequence);
        let named: Vec<(&str, &Camera)> = labels.iter().copied().zip(cams.iter()).collect();
        exr.attributes = attributes(scene, o, job.frame, &named, &stats, scale, hash);
        match (views.len(), o.per_eye) {
            (1, _) => write_exr(&job.paths[0], &views[0], &exr)?,
            (_, false) => write_exr_stereo(&job.paths[0], &views[0], &views[1], &exr)?,
            (_, true) => {
                for (k, (p, v)) in job.paths.iter().zip(&views).enumerate() {
                    let mut one = exr.clone();
                    one.attributes = attributes(scene, o, job.frame, &named[k..=k], &stats, scale, hash);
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
            NormMode::Sequence if !self.sidecar_written[job.output] => {
                if let Some(sc) = self.scales.get(&job.output).filter(|sc| !sc.is_empty()) {
                    let mut side = sequence_sidecar(o, sc, self.prepass_of.clone());
                    // Frames kept keep the entries their headers record.
                    for (f, e) in self.kept.get(&job.output).into_iter().flatten() {
                        side.frames.insert(f.to_string(), *e);
                    }
                    write_sidecar(&scene.sidecar_path(job.output), side)?;
                }
                self.sidecar_written[job.output] = true;
            }
            _ => {}
        }
        Ok(Written { samples, pixels, traced, render_secs, secs: started.elapsed().as_secs_f64() })
    }

    /// The line a one-frame run prints for the frame it wrote.
    fn frame_line(&self, job: &Job, w: &Written, load_secs: f64) -> String {
        format!(
            "wrote {} (camera \"{}\", frame {}): {:.3} s, {:.1} M samples/s, {:.4} s/Mpixel, rays traced at {:.1} % \
             of the pixels; load {:.2} s; {}write {:.3} s",
            job.paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "),
            self.scene.file.output[job.output].camera,
            job.frame,
            w.render_secs,
            w.samples as f64 / w.render_secs / 1e6,
            w.render_secs / (w.pixels as f64 / 1e6),
            100.0 * w.traced as f64 / w.pixels.max(1) as f64,
            load_secs,
            if self.prepass_secs > 0.0 {
                format!("normalisation pre-pass {:.2} s; ", self.prepass_secs)
            } else {
                String::new()
            },
            w.secs - w.render_secs
        )
    }

    /// The line a run of several frames ends with (`secs`: the whole run's).
    fn run_line(&self, summary: &Summary, secs: f64) -> String {
        format!(
            "rendered {} frames in {:.1} s{} ({} already complete, skipped)",
            summary.rendered.len(),
            secs,
            if self.prepass_secs > 0.0 {
                format!(", normalisation pre-pass {:.1} s of it", self.prepass_secs)
            } else {
                String::new()
            },
            summary.skipped.len()
        )
    }
}

/// The EXR encoding output `o` asks for (header attributes are added per frame).
fn exr_options(o: &OutputSpec) -> ExrOptions {
    ExrOptions {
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
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::tests::GOOD;

    #[test]
    fn job_array_shards_count_in_steps() {
        let env = |vars: &'static [(&'static str, &'static str)]| {
            shard_from(move |k| vars.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string()))
        };
        // --array=0-6:2: ids 0, 2, 4, 6.
        assert_eq!(
            env(&[("SLURM_ARRAY_TASK_ID", "6"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_STEP", "2")])
                .unwrap(),
            Some((3, 4))
        );
        assert_eq!(
            env(&[
                ("SLURM_ARRAY_TASK_ID", "7"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
                ("SLURM_ARRAY_TASK_MIN", "3"),
                ("SLURM_ARRAY_TASK_STEP", "2")
            ])
            .unwrap(),
            Some((2, 3))
        );
        assert_eq!(
            env(&[("SLURM_ARRAY_TASK_ID", "5"), ("SLURM_ARRAY_TASK_COUNT", "3"), ("SLURM_ARRAY_TASK_MIN", "4")])
                .unwrap(),
            Some((1, 3))
        );
        assert_eq!(env(&[("SLURM_ARRAY_TASK_ID", "5")]).unwrap(), None);
        let e = env(&[("SLURM_ARRAY_TASK_ID", "5"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_STEP", "2")])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("SLURM_ARRAY_TASK_ID=5")
                && e.contains("not the first id plus a whole number of steps")
                && e.contains("--shard I/N"),
            "{e}"
        );
        let e = env(&[("SLURM_ARRAY_TASK_ID", "8"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_STEP", "2")])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("task 4 (the id's steps from the first) is not below the count") && e.contains("--shard"),
            "{e}"
        );
        let e = env(&[("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_MIN", "3")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("SLURM_ARRAY_TASK_MIN=3") && e.contains("--shard"), "{e}");
    }

    #[test]
    fn frame_rates_are_exact_rationals() {
        assert_eq!(frame_rate(24.0), (24, 1));
        assert_eq!(frame_rate(30000.0 / 1001.0), (30000, 1001));
        assert_eq!(frame_rate(29.97), (2997, 100));
        assert_eq!(frame_rate(23.976), (23976, 1000));
        assert_eq!(frame_rate(12.5), (125, 10));
        let (n, d) = frame_rate(std::f64::consts::PI);
        assert!((n as f64 / d as f64 - std::f64::consts::PI).abs() < 1e-4);
    }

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

    /// A run with every frame complete renders nothing but still makes its
    /// frames' cameras: data whose domain now puts the default focus on the
    /// camera fails (the scene's text, and so its hash, is the same).
    #[test]
    fn a_run_with_every_frame_complete_still_makes_its_cameras() {
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("s.toml");
        std::fs::write(&path, GOOD.replace("focus = [0.5, 0.5, 0.5]\n", "")).unwrap();
        let scene = Scene::load(&path).unwrap();
        let opts = RunOptions { quiet: true, ..Default::default() };
        let h = crate::amr::synthetic::generate("constant:4", &Selection::all()).unwrap();
        let mut moved = h.clone();
        let done = run_with(&scene, &opts, &mut Serial::in_memory(std::sync::Arc::new(h))).unwrap();
        assert_eq!(done.rendered, [d.path().join("x.exr")]);
        (moved.domain_left, moved.domain_right) = ([0.0, 0.0, 1.5], [1.0, 1.0, 2.5]);
        let e =
            format!("{:#}", run_with(&scene, &opts, &mut Serial::in_memory(std::sync::Arc::new(moved))).unwrap_err());
        assert!(e.contains("[camera.main] at frame 1") && e.contains("same point"), "{e}");
    }

    /// A plotfile's level data rewritten in place changes the stamp, though
    /// no entry of the plotfile directory (nor its `Level_0/`'s list) does.
    #[test]
    fn a_directory_stamp_sees_files_rewritten_deep_inside() {
        let d = tempfile::tempdir().unwrap();
        let level = d.path().join("plt00010/Level_0");
        std::fs::create_dir_all(&level).unwrap();
        std::fs::write(d.path().join("plt00010/Header"), "HyperCLaw-V1.1\n").unwrap();
        let data = level.join("Cell_D_00000");
        std::fs::write(&data, [0u8; 64]).unwrap();
        let plt = d.path().join("plt00010");
        let before = path_stamp(&plt).unwrap();
        assert!(before.contains("Header=") && before.contains("Cell_D_00000="), "{before}");
        assert_eq!(path_stamp(&plt).unwrap(), before, "the same files stamp alike");
        // The same length, rewritten with a later time.
        let f = std::fs::OpenOptions::new().write(true).open(&data).unwrap();
        let later = std::time::SystemTime::now() + std::time::Duration::from_secs(5);
        f.set_modified(later).unwrap();
        drop(f);
        let after = path_stamp(&plt).unwrap();
        assert_ne!(after, before);
        // A different length at the same time.
        std::fs::write(&data, [0u8; 65]).unwrap();
        std::fs::File::options().write(true).open(&data).unwrap().set_modified(later).unwrap();
        assert_ne!(path_stamp(&plt).unwrap(), after);
        // Links are followed into the data they point at, each directory
        // once (a link back up the tree ends), and a dangling one counts.
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&plt, level.join("up")).unwrap();
            assert!(path_stamp(&plt).is_some(), "a link to an ancestor ends");
            let away = d.path().join("elsewhere/Level_1");
            std::fs::create_dir_all(&away).unwrap();
            std::fs::write(away.join("Cell_D_00000"), [0u8; 8]).unwrap();
            std::os::unix::fs::symlink(&away, plt.join("Level_1")).unwrap();
            let linked = path_stamp(&plt).unwrap();
            assert!(linked.contains("Level_1/Cell_D_00000="), "{linked}");
            std::fs::write(away.join("Cell_D_00000"), [0u8; 9]).unwrap();
            assert_ne!(path_stamp(&plt).unwrap(), linked, "data behind a link rewritten");
            std::os::unix::fs::symlink(d.path().join("gone"), plt.join("dangling")).unwrap();
            assert!(path_stamp(&plt).unwrap().contains("dangling=dangling"));
        }
        assert_eq!(path_stamp(&d.path().join("missing")), None);
    }
}
