//! Rendering a scene's outputs over their frames: frame ranges, shards for
//! job arrays, resume, stereo files, progress.
//!
//! Every frame file is written to a temporary name and renamed when
//! complete, so a killed run never leaves a half frame under a frame's name;
//! a rerun skips the frames already complete (resume) and removes temporary
//! files a killed run left for the frames it renders again.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};

use crate::amr::Selection;
use crate::integrate::Volume;
use crate::output::{write_exr, write_exr_stereo, ExrOptions, PixelType};
use crate::progress::Progress;
use crate::render::{prepare, render};
use crate::scene::{Bounds, PixelKind, Scene, Shot};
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

/// One frame file to make.
struct Job {
    output: usize,
    frame: i64,
    path: PathBuf,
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

/// Loads the volume a scene needs (only its field, up to its max level).
pub fn load_volume(scene: &Scene) -> anyhow::Result<(Volume, Bounds)> {
    let f = &scene.file;
    let p = scene.path.display();
    let tf = TransferFunction::from_spec(&f.transfer).with_context(|| format!("{p}: [transfer]"))?;
    let input = scene.resolve(&f.volume.file);
    let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
    let h = source::load(&input.to_string_lossy(), &sel).with_context(|| format!("{p}: [volume]"))?;
    let domain = (h.domain_left, h.domain_right);
    Ok((prepare(&h, &f.volume.field, tf)?, domain))
}

/// Renders the scene's outputs as `opts` asks.
pub fn run(scene: &Scene, opts: &RunOptions) -> anyhow::Result<Summary> {
    let mut summary = Summary::default();
    let mut jobs = Vec::new();
    for i in 0..scene.file.output.len() {
        for frame in scene.output_frames(i)? {
            if opts.frames.is_some_and(|(a, b)| frame < a || frame > b) {
                continue;
            }
            jobs.push(Job { output: i, frame, path: scene.output_path(i, frame) });
        }
    }
    if let Some((i, n)) = opts.shard {
        jobs = jobs.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, j)| j).collect();
    }
    for w in jobs.windows(2) {
        if w[0].path == w[1].path {
            bail!(
                "{}: two frames would write {}; give the output path a #### frame number",
                scene.path.display(),
                w[0].path.display()
            );
        }
    }
    let (todo, done): (Vec<Job>, Vec<Job>) = jobs.into_iter().partition(|j| opts.force || !complete(&j.path));
    summary.skipped = done.into_iter().map(|j| j.path).collect();
    if todo.is_empty() {
        return Ok(summary);
    }

    let t0 = Instant::now();
    let (vol, domain) = load_volume(scene)?;
    let load_secs = t0.elapsed().as_secs_f64();
    let it = scene.integrator();
    let many = todo.len() > 1;
    let bar = Progress::new(!opts.quiet && many, todo.len() as u64, "frames");
    let mut warned = vec![false; scene.file.output.len()];
    for job in &todo {
        let o = &scene.file.output[job.output];
        let shot = scene.shot(&o.camera, job.frame, domain)?;
        let exr = ExrOptions {
            pixel: match o.pixel {
                PixelKind::Half => PixelType::Half,
                PixelKind::Float => PixelType::Float,
            },
            ..Default::default()
        };
        if let Some(dir) = job.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        remove_stale_temps(&job.path);
        let t1 = Instant::now();
        let row_bar = !opts.quiet && !many;
        let (samples, pixels) = match &shot {
            Shot::Mono(cam) => {
                let (img, st) = render(&vol, cam, &it, row_bar);
                write_exr(&job.path, &img, &exr)?;
                (st.samples, st.rays)
            }
            Shot::Stereo { eyes, parallax, budget, interocular } => {
                if *parallax > *budget && !warned[job.output] {
                    warned[job.output] = true;
                    let w = format!(
                        "{}: camera \"{}\": largest on-screen parallax ≈ {:.3} of the image width exceeds the budget {:.3} \
                         (interocular {interocular:.4}); reduce interocular or move zero_parallax",
                        scene.path.display(),
                        o.camera,
                        parallax,
                        budget
                    );
                    eprintln!("amrcast: warning: {w}");
                    summary.warnings.push(w);
                }
                let (l, sl) = render(&vol, &eyes[0], &it, row_bar);
                let (r, sr) = render(&vol, &eyes[1], &it, row_bar);
                write_exr_stereo(&job.path, &l, &r, &exr)?;
                (sl.samples + sr.samples, sl.rays + sr.rays)
            }
        };
        let secs = t1.elapsed().as_secs_f64();
        bar.inc();
        if !opts.quiet && !many {
            eprintln!(
                "wrote {} (camera \"{}\", frame {}): {:.2} s, {:.1} M samples/s, {:.2} s/Mpixel; load {:.2} s",
                job.path.display(),
                o.camera,
                job.frame,
                secs,
                samples as f64 / secs / 1e6,
                secs / (pixels as f64 / 1e6),
                load_secs
            );
        }
        summary.rendered.push(job.path.clone());
    }
    bar.finish();
    if !opts.quiet && many {
        eprintln!(
            "rendered {} frames in {:.1} s ({} already complete, skipped)",
            summary.rendered.len(),
            t0.elapsed().as_secs_f64(),
            summary.skipped.len()
        );
    }
    Ok(summary)
}
