//! Which frame files a run writes: the scene's outputs over their frames,
//! cut to `--frames` and to this run's shard, less those already complete.

use std::path::{Path, PathBuf};

use anyhow::bail;

use crate::app::sequence::{RunOptions, ViewRenderer};
use crate::output::normalize::NormMode;
use crate::output::STEREO_VIEWS;
use crate::scene::Scene;

/// One frame of one output: one file, or two for per-eye stereo.
pub(crate) struct Job {
    /// Index of the output in the scene's `[[output]]` list.
    pub output: usize,
    pub frame: i64,
    pub paths: Vec<PathBuf>,
}

/// A run's work, decided before the volume is opened.
pub(crate) struct Plan {
    /// The frames to render, outputs in scene order, each output's frames in
    /// ascending order.
    pub todo: Vec<Job>,
    /// The files of frames already complete (resume), not rendered again.
    pub skipped: Vec<PathBuf>,
}

impl Plan {
    /// The frames of `scene` that `opts` asks for (`--frames`, then every
    /// `count`-th of them for `--shard`), split into those to render and
    /// those complete (unless `--force`), as `r` agrees across ranks.
    /// Errors when `--frames` selects nothing the scene has (naming what it
    /// has) and when two frames would write the same file.
    pub fn new(scene: &Scene, opts: &RunOptions, r: &mut dyn ViewRenderer) -> anyhow::Result<Plan> {
        let mut jobs = frames(scene, opts.frames)?;
        if let Some((i, n)) = opts.shard {
            jobs = jobs.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, j)| j).collect();
        }
        check_distinct(scene, &jobs)?;
        let wanted = r.agree(jobs.iter().map(|j| opts.force || !j.paths.iter().all(|p| complete(p))).collect())?;
        let mut plan = Plan { todo: Vec::new(), skipped: Vec::new() };
        for (job, w) in jobs.into_iter().zip(wanted) {
            if w {
                plan.todo.push(job);
            } else {
                plan.skipped.extend(job.paths);
            }
        }
        Ok(plan)
    }
}

/// Every output's frames within `range` (inclusive), with their file paths.
fn frames(scene: &Scene, range: Option<(i64, i64)>) -> anyhow::Result<Vec<Job>> {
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
            if range.is_some_and(|(a, b)| frame < a || frame > b) {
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
    if let (Some((a, b)), true) = (range, jobs.is_empty()) {
        let asked = if a == b { format!("frame {a}") } else { format!("frames {a}-{b}") };
        bail!("{}: --frames asks for {asked}, but the scene has {}", scene.path.display(), exist.join("; "));
    }
    Ok(jobs)
}

/// Refuses a plan in which two frames write one file (an output path
/// without a frame number over several frames).
fn check_distinct(scene: &Scene, jobs: &[Job]) -> anyhow::Result<()> {
    // Outputs that normalise keep their scales in a sidecar named after
    // the path without its frame number: two of them on one sidecar would
    // take each other's scales.
    let mut sidecars: std::collections::HashMap<PathBuf, usize> = std::collections::HashMap::new();
    for (i, o) in scene.file.output.iter().enumerate() {
        if o.normalization == NormMode::None {
            continue;
        }
        let side = scene.sidecar_path(i);
        if let Some(j) = sidecars.insert(side.clone(), i) {
            bail!(
                "{}: outputs {} and {} would share the normalisation sidecar {} (a path without its frame \
                 number and extension names it); give them distinct file names",
                scene.path.display(),
                j + 1,
                i + 1,
                side.display()
            );
        }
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
    Ok(())
}

/// Whether `path` is a complete EXR (its header reads).
fn complete(path: &Path) -> bool {
    path.is_file() && exr::meta::MetaData::read_from_file(path, false).is_ok()
}
