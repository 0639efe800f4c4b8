//! Scene frames ↔ stage time codes, and stage units ↔ dataset units.
//!
//! Time: frame `f` plays at `f / fps` seconds and time code `t` at
//! `t / timeCodesPerSecond`, so by default `t = f · tcps / fps` — the
//! inverse of `export-usd`, which writes `timeCodesPerSecond = fps` and one
//! time code per frame. A camera table's `usd_start_frame = F` instead pins
//! the stage's `startTimeCode` to frame `F`:
//! `t = startTimeCode + (f − F) · tcps / fps`.
//!
//! Units: `k` dataset units per stage unit. Without `meters_per_unit` on the
//! camera table, `k = 1` (a stage unit is a dataset unit, which is what a
//! stage written by `export-usd` declares); with it (the length of one
//! dataset unit in metres), `k = stage metersPerUnit / meters_per_unit`.

use super::import::StageInfo;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub fps: f64,
    /// The frame at which the stage's startTimeCode plays.
    pub start_frame: Option<f64>,
}

impl Timing {
    pub fn time_code(&self, info: &StageInfo, frame: f64) -> f64 {
        let rate = info.time_codes_per_second / self.fps;
        match self.start_frame {
            Some(f0) => info.start_time_code + (frame - f0) * rate,
            None => frame * rate,
        }
    }

    /// The (fractional) frame at which time code `t` plays.
    pub fn frame(&self, info: &StageInfo, t: f64) -> f64 {
        let rate = info.time_codes_per_second / self.fps;
        match self.start_frame {
            Some(f0) => f0 + (t - info.start_time_code) / rate,
            None => t / rate,
        }
    }
}

/// Dataset units per stage unit.
pub fn units_per_stage_unit(info: &StageInfo, dataset_meters_per_unit: Option<f64>) -> f64 {
    match dataset_meters_per_unit {
        Some(m) => info.meters_per_unit / m,
        None => 1.0,
    }
}

/// Metres per unit of a dataset length unit string (`cm`, `kpc`, …), when
/// it is a physical unit amrcast knows.
pub fn meters_per_length_unit(unit: &str) -> Option<f64> {
    const PC: f64 = 3.085_677_581_491_367e16;
    let (factor, name) = match unit.split_once('*') {
        Some((f, n)) => (f.trim().parse::<f64>().ok()?, n.trim()),
        None => (1.0, unit.trim()),
    };
    let m = match name {
        "m" => 1.0,
        "cm" => 0.01,
        "mm" => 1e-3,
        "km" => 1e3,
        "au" | "AU" => 1.495_978_707e11,
        "ly" => 9.460_730_472_580_8e15,
        "pc" => PC,
        "kpc" => 1e3 * PC,
        "Mpc" => 1e6 * PC,
        "Gpc" => 1e9 * PC,
        _ => return None,
    };
    Some(factor * m)
}
