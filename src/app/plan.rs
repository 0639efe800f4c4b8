//! Which frame files a run writes: the scene's outputs over their frames,
//! cut to `--frames` and to this run's shard, less those already complete.

use std::path::{Path, PathBuf};

use anyhow::bail;

use crate::app::sequence::{RunOptions, ViewRenderer};
use crate::output::normalize::NormMode;
use crate::output::STEREO_VIEWS;
use crate::scene::schema::OutputSpec;
use crate::scene::{Bounds, Scene};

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

/// Makes the camera (both eyes of a StereoPair) of every frame of every
/// output, so that a camera impossible partway along a path is refused
/// before the first frame renders and nothing is written; the error names
/// the frame, the camera table and the problem ([`Scene::shot`]). All of
/// each output's frames, whatever `--frames`, `--shard` or a resume leave
/// to this run: a sequence is rendered over runs, and its normalisation
/// pre-pass renders every frame. Needs the domain, so it runs once the
/// volume is open.
pub(crate) fn check_cameras(scene: &Scene, domain: Bounds) -> anyhow::Result<()> {
    // Outputs of one camera over the same frames are checked once.
    let mut done = std::collections::HashSet::new();
    for (i, o) in scene.file.output.iter().enumerate() {
        let frames = scene.output_frames(i)?;
        if let (Some(&a), Some(&b)) = (frames.first(), frames.last()) {
            if !done.insert((o.camera.as_str(), a, b)) {
                continue;
            }
        }
        for frame in frames {
            scene.shot(&o.camera, frame, domain)?;
        }
    }
    Ok(())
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
/// without a frame number over several frames), or two outputs would take
/// each other's normalisation scales.
fn check_distinct(scene: &Scene, jobs: &[Job]) -> anyhow::Result<()> {
    check_sidecars(scene)?;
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

/// An output's first and last frame.
type FrameRange = (i64, i64);

/// Outputs that normalise keep their scales in a sidecar named after the
/// path without its frame number. Outputs normalised per frame alike over
/// frames that do not overlap (a camera cut into one sequence) may share
/// one: its entries are per frame and added to. Any other pair would take
/// each other's scales (a sequence sidecar is its pre-pass's, written
/// whole; other settings replace the entries).
fn check_sidecars(scene: &Scene) -> anyhow::Result<()> {
    let outputs = &scene.file.output;
    // Per sidecar, the outputs on it so far (index, first and last frame).
    let mut sidecars: std::collections::HashMap<PathBuf, Vec<(usize, FrameRange)>> = Default::default();
    for (i, o) in outputs.iter().enumerate().filter(|(_, o)| o.normalization != NormMode::None) {
        let frames = scene.output_frames(i)?;
        let range = (frames[0], frames[frames.len() - 1]);
        let side = lexical(&scene.sidecar_path(i));
        let settings = |p: &OutputSpec| {
            (
                p.normalization,
                p.normalization_metering,
                p.normalization_percentile,
                p.normalization_smoothing,
                p.apply_normalization,
            )
        };
        let shares = |j: usize, r: FrameRange| {
            o.normalization == NormMode::Frame
                && settings(&outputs[j]) == settings(o)
                && (r.1 < range.0 || range.1 < r.0)
        };
        let others = sidecars.entry(side.clone()).or_default();
        if let Some(&(j, _)) = others.iter().find(|&&(j, r)| !shares(j, r)) {
            bail!(
                "{}: outputs {} and {} would share the normalisation sidecar {} (a path without its frame \
                 number and extension names it; only outputs normalised per frame alike over different \
                 frames can); give them distinct file names",
                scene.path.display(),
                j + 1,
                i + 1,
                side.display()
            );
        }
        others.push((i, range));
    }
    Ok(())
}

/// `path` without its `.` components, so that `./out/x` and `out/x` compare
/// equal.
fn lexical(path: &Path) -> PathBuf {
    path.components().filter(|c| *c != std::path::Component::CurDir).collect()
}

/// Whether `path` is a complete EXR (its header reads).
fn complete(path: &Path) -> bool {
    path.is_file() && exr::meta::MetaData::read_from_file(path, false).is_ok()
}
