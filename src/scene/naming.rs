//! File names: frame ranges, the frame-number run (`####`) and the eye
//! suffix, one rule each for every file amrcast writes or previews.

use std::path::{Path, PathBuf};

use super::Scene;

impl Scene {
    /// The file output `i` writes at `frame` (`eye` for per-eye outputs).
    pub fn output_path(&self, i: usize, frame: i64, eye: Option<&str>) -> PathBuf {
        let pattern = &self.file.output[i].path;
        let pattern = match eye {
            Some(eye) => with_eye(pattern, eye),
            None => pattern.clone(),
        };
        self.resolve(&expand_frame(&pattern, frame))
    }

    /// The sidecar of output `i` ([`sidecar_name`] of its path).
    pub fn sidecar_path(&self, i: usize) -> PathBuf {
        self.resolve(&sidecar_name(&self.file.output[i].path))
    }
}

/// The sidecar of an output path pattern: the pattern without its frame
/// number (and the `.`, `_` or `-` before it) or extension, plus
/// `.normalization.json`; `normalization.json` in its directory when
/// nothing of the file name is left (`out/####.exr`), not a hidden
/// `.normalization.json`.
fn sidecar_name(pattern: &str) -> String {
    // An `{eye}` that is a whole directory name goes with its separator:
    // `out/{eye}/d.####.exr` shares `out/`, and `{eye}/d.####.exr` the
    // scene's directory (not `/`, the root, which removing it alone gave).
    let pattern = pattern.split('/').filter(|c| *c != "{eye}").collect::<Vec<_>>().join("/");
    let pattern = pattern.replace("{eye}", "");
    let stem = match frame_run(&pattern).map(|r| r.0) {
        Some(h) => pattern[..h].trim_end_matches(['.', '_', '-']).to_string(),
        None => pattern.rsplit_once('.').map_or(pattern.clone(), |(a, _)| a.to_string()),
    };
    if stem.is_empty() || stem.ends_with(['/', std::path::MAIN_SEPARATOR]) {
        format!("{stem}normalization.json")
    } else {
        format!("{stem}.normalization.json")
    }
}

/// Most frames one output may span (a range one longer than this is refused).
pub const MAX_FRAMES: i64 = 10_000_000;

/// `"A-B"` or `"N"` → inclusive range.
pub fn parse_frames(s: &str) -> anyhow::Result<(i64, i64)> {
    let bad = || anyhow::anyhow!("\"{s}\" is not a frame range; expected \"A-B\" or \"N\" with A <= B");
    let (a, b) = match s.trim().split_once('-') {
        Some((a, b)) if !a.trim().is_empty() => {
            (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?)
        }
        _ => {
            let n: i64 = s.trim().parse().map_err(|_| bad())?;
            (n, n)
        }
    };
    if a > b || b.checked_sub(a).is_none_or(|n| n > MAX_FRAMES) {
        return Err(bad());
    }
    Ok((a, b))
}

/// Where a path's file name starts (after its last `/`, or the platform's
/// separator).
fn name_start(path: &str) -> usize {
    path.rfind(['/', std::path::MAIN_SEPARATOR]).map_or(0, |i| i + 1)
}

/// The byte range of the frame-number run of `path`: the last run of `#`
/// in its file name. A `#` in a directory name is a character like any
/// other (`out/v#2/shot.####.exr` numbers the file, not the directory).
pub fn frame_run(path: &str) -> Option<(usize, usize)> {
    let at = name_start(path);
    let name = &path[at..];
    let end = name.rfind('#')? + 1;
    Some((at + name[..end].trim_end_matches('#').len(), at + end))
}

/// Why an output path template cannot name its frames: `#` only in
/// directory names (no frame number in the file name), or several runs
/// of `#` in the file name (which one is the frame?). `None` when the
/// file name has one run, or no `#` at all.
pub fn frame_run_problem(path: &str) -> Option<String> {
    let name = &path[name_start(path)..];
    let runs = name.split(|c| c != '#').filter(|r| !r.is_empty()).count();
    if runs == 0 && path.contains('#') {
        Some(
            "its # are in a directory name only; the frame number's #### goes in the file name \
             (a # in a directory stays as it is)"
                .into(),
        )
    } else if runs > 1 {
        Some(format!("{runs} runs of # in the file name \"{name}\"; give one, for the frame number"))
    } else {
        None
    }
}

/// Replaces the frame-number run ([`frame_run`]: the last run of `#` in
/// the file name) with the zero-padded frame number.
pub fn expand_frame(path: &str, frame: i64) -> String {
    let Some((start, end)) = frame_run(path) else { return path.to_string() };
    format!("{}{:0width$}{}", &path[..start], frame, &path[end..], width = end - start)
}

/// `pattern` with an eye's name in it: `{eye}` replaced by `eye`, else
/// `_<eye>` inserted before the file name's frame-number run (and the `.`
/// or `_` just before it), else before its extension:
/// `shot.####.exr` → `shot_left.####.exr`, `my.shot.####.exr` →
/// `my.shot_left.####.exr`, `still.exr` → `still_left.exr`. Renders
/// (per-eye outputs) and previews (dome masters) name eyes by this rule.
pub fn with_eye(pattern: &str, eye: &str) -> String {
    if pattern.contains("{eye}") {
        return pattern.replace("{eye}", eye);
    }
    let name_start = name_start(pattern);
    let name = &pattern[name_start..];
    let at = name_start
        + match frame_run(pattern) {
            Some((h, _)) => name[..h - name_start].trim_end_matches(['.', '_']).len(),
            None => name.rfind('.').unwrap_or(name.len()),
        };
    format!("{}_{eye}{}", &pattern[..at], &pattern[at..])
}

/// The frame number in a file's name: the last run of ASCII digits of the
/// name without its extension (`zoom_stereo.0042.exr` → 42).
pub fn frame_number(path: &Path) -> Option<i64> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_numbers_come_from_the_last_digits() {
        assert_eq!(frame_number(Path::new("out/zoom_stereo.0042.exr")), Some(42));
        assert_eq!(frame_number(Path::new("v2/shot3_0007.exr")), Some(7));
        assert_eq!(frame_number(Path::new("still.exr")), None);
    }

    #[test]
    fn sidecars_are_named_after_the_shot() {
        assert_eq!(sidecar_name("out/zoom.####.exr"), "out/zoom.normalization.json");
        assert_eq!(sidecar_name("out/zoom_{eye}_####.exr"), "out/zoom.normalization.json");
        assert_eq!(sidecar_name("out/{eye}/d.####.exr"), "out/d.normalization.json");
        assert_eq!(sidecar_name("{eye}/d.####.exr"), "d.normalization.json");
        assert_eq!(sidecar_name("still.exr"), "still.normalization.json");
        // Nothing before the frame number: a visible file in the directory.
        assert_eq!(sidecar_name("out/####.exr"), "out/normalization.json");
        assert_eq!(sidecar_name("####.exr"), "normalization.json");
        assert_eq!(sidecar_name("out/.####.exr"), "out/normalization.json");
    }

    #[test]
    fn the_frame_number_is_the_file_names_run_of_hashes() {
        assert_eq!(expand_frame("out/v####/shot.####.exr", 7), "out/v####/shot.0007.exr");
        assert_eq!(expand_frame("out/#1/s_##.exr", 7), "out/#1/s_07.exr");
        assert_eq!(expand_frame("out/still.exr", 7), "out/still.exr");
        assert_eq!(sidecar_name("out/v####/shot.####.exr"), "out/v####/shot.normalization.json");
        assert_eq!(sidecar_name("out/v##/####.exr"), "out/v##/normalization.json");
        assert_eq!(with_eye("out/v##/shot.####.exr", "left"), "out/v##/shot_left.####.exr");
        assert_eq!(frame_run_problem("out/v####/shot.####.exr"), None);
        assert_eq!(frame_run_problem("out/still.exr"), None);
        let e = frame_run_problem("out/v####/shot.exr").unwrap();
        assert!(e.contains("directory name only"), "{e}");
        let e = frame_run_problem("out/shot_##_####.exr").unwrap();
        assert!(e.contains("2 runs of # in the file name \"shot_##_####.exr\""), "{e}");
    }

    #[test]
    fn one_eye_rule() {
        assert_eq!(with_eye("dome/shot.####.png", "left"), "dome/shot_left.####.png");
        assert_eq!(with_eye("a.b/shot####.tif", "right"), "a.b/shot_right####.tif");
        assert_eq!(with_eye("d/{eye}/s.####.png", "right"), "d/right/s.####.png");
        // Both the renderer and the preview used to disagree on this one.
        assert_eq!(with_eye("my.shot.####.exr", "left"), "my.shot_left.####.exr");
        assert_eq!(with_eye("out/still.exr", "right"), "out/still_right.exr");
        assert_eq!(with_eye("a.dir/noext", "left"), "a.dir/noext_left");
        assert_eq!(expand_frame(&with_eye("s_####.exr", "left"), 7), "s_left_0007.exr");
    }
}
