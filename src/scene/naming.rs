//! File names: frame ranges, the frame-number run (`####`) and the eye
//! suffix, one rule each for every file amrcast writes or previews.

use std::path::PathBuf;

use super::Scene;

impl Scene {
    /// The file output `i` writes at `frame` (`eye` for per-eye outputs).
    pub fn output_path(&self, i: usize, frame: i64, eye: Option<&str>) -> PathBuf {
        let mut pattern = self.file.output[i].path.clone();
        if let Some(eye) = eye {
            pattern = if pattern.contains("{eye}") {
                pattern.replace("{eye}", eye)
            } else {
                // Before the frame number, else before the extension.
                let at =
                    pattern.find('#').map(|i| pattern[..i].trim_end_matches(['.', '_']).len()).unwrap_or_else(|| {
                        pattern.rfind('.').filter(|&d| !pattern[d..].contains('/')).unwrap_or(pattern.len())
                    });
                format!("{}_{eye}{}", &pattern[..at], &pattern[at..])
            };
        }
        self.resolve(&expand_frame(&pattern, frame))
    }

    /// The sidecar of output `i`: its path without the frame number and
    /// extension, plus `.normalization.json`.
    pub fn sidecar_path(&self, i: usize) -> PathBuf {
        let pattern = self.file.output[i].path.replace("{eye}", "");
        let stem = match pattern.find('#') {
            Some(h) => pattern[..h].trim_end_matches(['.', '_', '-']).to_string(),
            None => pattern.rsplit_once('.').map_or(pattern.clone(), |(a, _)| a.to_string()),
        };
        self.resolve(&format!("{stem}.normalization.json"))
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

/// Replaces the first run of `#` with the zero-padded frame number.
pub fn expand_frame(path: &str, frame: i64) -> String {
    let Some(start) = path.find('#') else { return path.to_string() };
    let len = path[start..].chars().take_while(|&c| c == '#').count();
    format!("{}{:0width$}{}", &path[..start], frame, &path[start + len..], width = len)
}
