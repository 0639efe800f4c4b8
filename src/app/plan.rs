//! Which frame files a run writes: the scene's outputs over their frames,
//! cut to `--frames` and to this run's shard, less those already complete.

use std::path::{Path, PathBuf};

use anyhow::bail;
use exr::meta::attribute::{AttributeValue, Text};
use exr::meta::{BlockDescription, MetaData};

use crate::app::sequence::{scene_hash, RunOptions, ViewRenderer};
use crate::output::normalize::{NormMode, SidecarFrame, NORMALIZATION_ATTRIBUTE};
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
    /// The frames already complete (resume), not rendered again.
    pub kept: Vec<Job>,
    /// Per output, the normalisation entry (scale and reference level)
    /// the header of each kept frame records: what its sidecar entry is.
    pub kept_entries: std::collections::BTreeMap<usize, std::collections::BTreeMap<i64, SidecarFrame>>,
}

impl Plan {
    /// The files of the frames kept.
    pub fn skipped(&self) -> Vec<PathBuf> {
        self.kept.iter().flat_map(|j| j.paths.iter().cloned()).collect()
    }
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
        let hash = scene_hash(scene);
        // Per output, the frames found but not kept, and why.
        let mut other_scene: Vec<(usize, i64, String)> = Vec::new();
        let mut cut_short: Vec<(usize, i64, String)> = Vec::new();
        let mut todo = Vec::with_capacity(jobs.len());
        let mut entries = Vec::with_capacity(jobs.len());
        for j in &jobs {
            entries.push(None);
            if opts.force {
                todo.push(true);
                continue;
            }
            let mut whole = true;
            for p in &j.paths {
                match found(p, &hash) {
                    // Both eyes of a per-eye frame record the same entry.
                    Found::Complete(e) => *entries.last_mut().unwrap() = e,
                    Found::Missing => whole = false,
                    Found::OtherScene(old) => {
                        whole = false;
                        other_scene.push((j.output, j.frame, old));
                    }
                    Found::CutShort(why) => {
                        whole = false;
                        cut_short.push((j.output, j.frame, format!("{}: {why}", p.display())));
                    }
                }
            }
            todo.push(!whole);
        }
        if !opts.quiet && r.writes() {
            for line in not_kept(&other_scene, |old| {
                format!("rendered from another version of the scene (scene_hash {old}, now {hash})")
            }) {
                crate::monitor::note(&line);
            }
            for line in not_kept(&cut_short, |why| format!("cut short ({why})")) {
                crate::monitor::note(&line);
            }
        }
        let wanted = r.agree(todo)?;
        let mut plan = Plan { todo: Vec::new(), kept: Vec::new(), kept_entries: Default::default() };
        for ((job, w), e) in jobs.into_iter().zip(wanted).zip(entries) {
            if w {
                plan.todo.push(job);
            } else {
                if let Some(e) = e {
                    plan.kept_entries.entry(job.output).or_default().insert(job.frame, e);
                }
                plan.kept.push(job);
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

/// One line per output of the frames in `found` (output, frame, detail)
/// not kept: `frame N of output K was WHY: rendering it again`, or `frames
/// A-B, C of output K were WHY: rendering them again` (`why` of the first
/// frame's detail).
fn not_kept(found: &[(usize, i64, String)], why: impl Fn(&str) -> String) -> Vec<String> {
    let mut outputs: Vec<usize> = found.iter().map(|f| f.0).collect();
    outputs.dedup();
    outputs
        .into_iter()
        .map(|o| {
            let mut frames: Vec<i64> = found.iter().filter(|f| f.0 == o).map(|f| f.1).collect();
            frames.dedup(); // both eyes of a per-eye frame
            let first = &found.iter().find(|f| f.0 == o).unwrap().2;
            if frames.len() == 1 {
                format!("frame {} of output {} was {}: rendering it again", frames[0], o + 1, why(first))
            } else {
                format!("frames {} of output {} were {}: rendering them again", ranges(&frames), o + 1, why(first))
            }
        })
        .collect()
}

/// Ascending frame numbers as runs: `1-3, 5, 7-9`.
fn ranges(frames: &[i64]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let mut j = i;
        while j + 1 < frames.len() && frames[j + 1] == frames[j] + 1 {
            j += 1;
        }
        out.push(if i == j { frames[i].to_string() } else { format!("{}-{}", frames[i], frames[j]) });
        i = j + 1;
    }
    out.join(", ")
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

/// What a frame file already there is.
#[derive(Debug, PartialEq)]
pub(crate) enum Found {
    /// No file, or not an EXR whose header reads.
    Missing,
    /// An EXR whose chunks do not all lie within the file (a copy or write
    /// cut short); why.
    CutShort(String),
    /// A whole frame of another version of the scene: the hash it records.
    OtherScene(String),
    /// A whole frame of this scene (or one recording no scene hash), with
    /// the normalisation scale and reference level its header records.
    Complete(Option<SidecarFrame>),
}

/// What `path` is, for a scene whose [`scene_hash`] is `hash`: a frame is
/// kept when its header reads, every chunk its offset tables list lies
/// within the file ([`cut_short`]; no pixel is decoded) and its
/// `amrcast.scene_hash` is `hash`.
pub(crate) fn found(path: &Path, hash: &str) -> Found {
    if !path.is_file() {
        return Found::Missing;
    }
    let Ok(meta) = MetaData::read_from_file(path, false) else { return Found::Missing };
    if let Some(why) = cut_short(path, &meta) {
        return Found::CutShort(why);
    }
    let attr = |name: &str| meta.headers.iter().find_map(|h| h.own_attributes.other.get(&Text::from(name)));
    let number = |name: &str| match attr(name) {
        Some(AttributeValue::F64(v)) => Some(*v),
        Some(AttributeValue::F32(v)) => Some(f64::from(*v)),
        _ => None,
    };
    let recorded = match attr("amrcast.scene_hash") {
        Some(AttributeValue::Text(t)) => Some(t.to_string()),
        _ => None,
    };
    if let Some(old) = recorded.filter(|old| old != hash) {
        return Found::OtherScene(old);
    }
    Found::Complete(
        number(NORMALIZATION_ATTRIBUTE)
            .zip(number("amrcast.stats.reference"))
            .map(|(scale, reference)| SidecarFrame { scale, reference }),
    )
}

/// Why the EXR at `path` (whose headers `meta` are) is not whole: a chunk
/// of its offset tables that starts before the tables end or ends past the
/// end of the file; `None` when every chunk lies within it. Reads the
/// headers' bytes, the tables and each chunk's few leading bytes (its part
/// number, coordinates and data size), never the pixels.
fn cut_short(path: &Path, meta: &MetaData) -> Option<String> {
    use std::os::unix::fs::FileExt;
    let (pos, multipart) = crate::output::exr_order::offset_tables(path).ok()?;
    let file = std::fs::File::open(path).ok()?;
    let len = file.metadata().ok()?.len();
    let tables_end = pos + 8 * meta.headers.iter().map(|h| h.chunk_count as u64).sum::<u64>();
    if tables_end > len {
        return Some(format!("its offset tables end at byte {tables_end}, past the file's {len} bytes"));
    }
    let mut table_at = pos;
    for (part, h) in meta.headers.iter().enumerate() {
        let mut table = vec![0u8; 8 * h.chunk_count];
        file.read_exact_at(&mut table, table_at).ok()?;
        table_at += table.len() as u64;
        // Before the data size: the part number (several parts), then the
        // block's y (scan lines) or its tile and level coordinates.
        let lead = 4 * multipart as u64
            + match h.blocks {
                BlockDescription::ScanLines => 4,
                BlockDescription::Tiles(_) => 16,
            };
        for (k, at) in table.chunks_exact(8).map(|b| u64::from_le_bytes(b.try_into().unwrap())).enumerate() {
            let chunk = || format!("chunk {k} of part {part} at byte {at}");
            // Deep data: its offset table's and samples' sizes, 8 bytes each,
            // and an unpacked size; otherwise one 4-byte size.
            let sizes = if h.deep { 24 } else { 4 };
            let mut b = [0u8; 24];
            if at < tables_end
                || at + lead + sizes > len
                || file.read_exact_at(&mut b[..sizes as usize], at + lead).is_err()
            {
                return Some(format!("{} lies outside the file's {len} bytes", chunk()));
            }
            let data = if h.deep {
                let u = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
                u(0).checked_add(u(8))
            } else {
                u64::try_from(i32::from_le_bytes(b[..4].try_into().unwrap())).ok()
            };
            let end = data.and_then(|d| (at + lead + sizes).checked_add(d));
            if end.is_none_or(|e| e > len) {
                return Some(format!("{} ends past the file's {len} bytes", chunk()));
            }
        }
    }
    None
}
