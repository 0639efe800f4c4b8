//! Value ranges of fields, with NaN and Inf counted apart so that they are
//! reported rather than silently poisoning a range.

use rayon::prelude::*;

/// Statistics of one field on one level (over all its boxes).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FieldStats {
    /// Smallest and largest finite value (`None` if there is none).
    pub min: Option<f64>,
    /// See `min`.
    pub max: Option<f64>,
    /// Smallest finite value > 0 (what a log scale can show).
    pub min_positive: Option<f64>,
    /// Values counted, NaN and Inf included.
    pub cells: u64,
    /// NaN values among them.
    pub nan: u64,
    /// Infinite values (either sign) among them.
    pub inf: u64,
}

impl FieldStats {
    /// NaN and infinite values together.
    pub fn nonfinite(&self) -> u64 {
        self.nan + self.inf
    }

    fn merge(a: FieldStats, b: FieldStats) -> FieldStats {
        fn pick(x: Option<f64>, y: Option<f64>, f: fn(f64, f64) -> f64) -> Option<f64> {
            match (x, y) {
                (Some(x), Some(y)) => Some(f(x, y)),
                (x, None) => x,
                (None, y) => y,
            }
        }
        FieldStats {
            min: pick(a.min, b.min, f64::min),
            max: pick(a.max, b.max, f64::max),
            min_positive: pick(a.min_positive, b.min_positive, f64::min),
            cells: a.cells + b.cells,
            nan: a.nan + b.nan,
            inf: a.inf + b.inf,
        }
    }

    const EMPTY: FieldStats = FieldStats { min: None, max: None, min_positive: None, cells: 0, nan: 0, inf: 0 };

    /// Statistics of a run of values (parallel for long runs).
    pub fn of(values: &[f32]) -> FieldStats {
        values
            .par_chunks(1 << 16)
            .map(|c| {
                let mut s = FieldStats::EMPTY;
                let (mut lo, mut hi, mut pos) = (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY);
                for &v in c {
                    if v.is_nan() {
                        s.nan += 1;
                    } else if v.is_infinite() {
                        s.inf += 1;
                    } else {
                        lo = lo.min(v);
                        hi = hi.max(v);
                        if v > 0.0 {
                            pos = pos.min(v);
                        }
                    }
                }
                s.cells = c.len() as u64;
                if lo <= hi {
                    s.min = Some(lo as f64);
                    s.max = Some(hi as f64);
                }
                if pos.is_finite() {
                    s.min_positive = Some(pos as f64);
                }
                s
            })
            .reduce(|| FieldStats::EMPTY, FieldStats::merge)
    }

    /// Statistics over several boxes.
    pub fn of_boxes(boxes: &[Vec<f32>]) -> FieldStats {
        boxes.iter().map(|b| FieldStats::of(b)).fold(FieldStats::EMPTY, FieldStats::merge)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nonfinite_values_are_counted_not_ranged() {
        let s = FieldStats::of(&[f32::NAN, -2.0, 0.0, 3.0, f32::INFINITY, f32::NEG_INFINITY]);
        assert_eq!((s.min, s.max, s.min_positive), (Some(-2.0), Some(3.0), Some(3.0)));
        assert_eq!((s.nan, s.inf, s.cells), (1, 2, 6));
        let e = FieldStats::of(&[f32::NAN]);
        assert_eq!((e.min, e.max), (None, None));
    }
}
