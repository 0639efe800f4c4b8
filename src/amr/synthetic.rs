//! Built-in datasets that need no files: they serve the demo, the tests and
//! the benchmarks. Name them as `synthetic:NAME` or `synthetic:NAME:BASE`
//! (BASE = level-0 cells per axis).
//!
//! | name       | levels (ratio)   | fields                | what for |
//! |------------|------------------|-----------------------|----------|
//! | `gauss`    | 3 (2, 2)         | density, temperature  | the demo: a log-Gaussian blob spanning 1e-3..1e3, boxes at odd offsets |
//! | `gauss4`   | 3 (4, 4)         | density, temperature  | the same with refinement ratio 4 |
//! | `linear`   | 2 (2)            | density               | f = 1 + 2x + 3y + 4z: trilinear reconstruction is exact |
//! | `constant` | 1                | density               | 1.0 everywhere: analytic integrals |
//! | `deep`     | 20 (2 each)      | density               | cells of ~1e-7 of the domain: precision and transforms |
//! | `turbulence` | 4 (2 each)     | density               | the demo: a log-normal random field in hundreds of clustered patches ([`super::turbulence`]) |
//!
//! Values are the analytic function at each cell centre (point sampled), on
//! every level, including coarse cells under finer boxes.

use anyhow::{bail, Context};
use rayon::prelude::*;

use super::{Field, FieldInfo, Hierarchy, IndexBox, Level, Selection};

/// The names `synthetic:` accepts, with a one-line description each.
pub const DATASETS: &[(&str, &str)] = &[
    ("gauss", "3 levels (ratio 2), log-Gaussian density 1e-3..1e3 and a temperature field"),
    ("gauss4", "3 levels (ratio 4), the same fields"),
    ("linear", "2 levels (ratio 2), density = 1 + 2x + 3y + 4z"),
    ("constant", "1 level, density = 1"),
    ("deep", "20 levels (ratio 2) of 8^3-cell boxes zooming on one point"),
    (
        "turbulence",
        "4 levels (ratio 2), log-normal power-law density clustered into many patches (N = 32: 0.89 M cells, 2,612 boxes; N = 144: 5.3e7, 89 k)",
    ),
];

/// Centre of the Gaussian blob: off the cell grid on purpose.
const BLOB_CENTRE: [f64; 3] = [0.53, 0.47, 0.51];
const BLOB_SIGMA: f64 = 0.12;
/// The point the `deep` dataset zooms into.
const DEEP_POINT: [f64; 3] = [0.612_345, 0.387_654, 0.501_234];

/// The `gauss` datasets' density at point `p` of the unit domain:
/// log-Gaussian, 1e3 at the blob's centre falling to 1e-3.
pub(crate) fn gauss_density(p: [f64; 3]) -> f64 {
    let r2: f64 = (0..3).map(|a| (p[a] - BLOB_CENTRE[a]).powi(2)).sum();
    10f64.powf(-3.0 + 6.0 * (-r2 / (2.0 * BLOB_SIGMA * BLOB_SIGMA)).exp())
}

/// The `gauss` datasets' temperature at `p`: a smooth periodic field
/// around 1.5e4.
pub(crate) fn gauss_temperature(p: [f64; 3]) -> f64 {
    use std::f64::consts::TAU;
    1e4 * (1.5 + (TAU * p[0]).sin() * (TAU * p[1]).cos() * 0.5 + 0.25 * (TAU * p[2]).cos())
}

/// The `linear` dataset's density at `p`: 1 + 2x + 3y + 4z.
pub(crate) fn linear_density(p: [f64; 3]) -> f64 {
    1.0 + 2.0 * p[0] + 3.0 * p[1] + 4.0 * p[2]
}

/// The `deep` dataset's density at `p`: 1/r around the point it zooms into.
pub(crate) fn deep_density(p: [f64; 3]) -> f64 {
    let r2: f64 = (0..3).map(|a| (p[a] - DEEP_POINT[a]).powi(2)).sum();
    1.0 / (r2.sqrt() + 1e-9)
}

/// Parses `NAME` or `NAME:BASE` (the part after `synthetic:`) and builds it.
pub fn generate(spec: &str, sel: &Selection) -> anyhow::Result<Hierarchy> {
    let (name, base) = parse(spec)?;
    let mut h = match name {
        "gauss" => nested_blob(base.unwrap_or(32), 2),
        "gauss4" => nested_blob(base.unwrap_or(16), 4),
        "linear" => linear(base.unwrap_or(16)),
        "constant" => constant(base.unwrap_or(16)),
        "deep" => deep(base.unwrap_or(8)),
        "turbulence" => super::turbulence::generate(base.unwrap_or(super::turbulence::DEFAULT_N), sel.max_level)?,
        _ => bail!(
            "unknown synthetic dataset \"{name}\"; available: {}",
            DATASETS.iter().map(|d| d.0).collect::<Vec<_>>().join(", ")
        ),
    };
    h.source = format!("synthetic:{name}");
    if let Some(m) = sel.max_level {
        h.truncate_levels(m);
    }
    let names: Vec<String> = h.fields.iter().map(|f| f.info.name.clone()).collect();
    let keep = sel.pick_fields(&names, &format!("synthetic:{spec}"))?;
    h.fields = keep.iter().map(|k| h.fields.iter().find(|f| &f.info.name == k).unwrap().clone()).collect();
    h.validate().with_context(|| format!("synthetic:{spec}"))?;
    Ok(h)
}

/// `NAME[:BASE]` split, the base size checked.
fn parse(spec: &str) -> anyhow::Result<(&str, Option<i64>)> {
    Ok(match spec.split_once(':') {
        Some((n, b)) => {
            let b: i64 = b.parse().with_context(|| format!("synthetic:{spec}: base size \"{b}\" is not an integer"))?;
            if !(4..=2048).contains(&b) {
                bail!("synthetic:{spec}: base size {b} must be in 4..=2048");
            }
            (n, Some(b))
        }
        None => (spec, None),
    })
}

/// A synthetic dataset that is made level by level (`turbulence`, the one
/// that reaches 10⁹ cells), so a converter can write each level as it is
/// made instead of holding the whole field.
pub struct LevelMaker {
    /// The hierarchy without levels: domain, source, the fields picked.
    pub start: Hierarchy,
    /// How many levels it will have at most.
    pub levels: usize,
    n: i64,
    max_level: Option<usize>,
}

impl LevelMaker {
    /// Makes the levels in order and hands each to `sink` (ratio, boxes,
    /// values per box of the one field): the levels [`generate`] gives.
    pub fn make(
        &self,
        sink: impl FnMut(i64, Vec<IndexBox>, Vec<Vec<f32>>) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        super::turbulence::generate_levels(self.n, self.max_level, sink)
    }
}

/// `synthetic:SPEC`'s [`LevelMaker`] for the selection `sel`, if the
/// dataset is made level by level; `None` for the others (small, made
/// whole by [`generate`]).
pub fn level_maker(spec: &str, sel: &Selection) -> Option<anyhow::Result<LevelMaker>> {
    let (name, base) = match parse(spec) {
        Ok(p) => p,
        Err(e) => return Some(Err(e)),
    };
    if name != "turbulence" {
        return None;
    }
    let maker = || {
        let n = base.unwrap_or(super::turbulence::DEFAULT_N);
        let mut start = super::turbulence::start(n)?;
        let names: Vec<String> = start.fields.iter().map(|f| f.info.name.clone()).collect();
        let keep = sel.pick_fields(&names, &format!("synthetic:{spec}"))?;
        start.fields.retain(|f| keep.contains(&f.info.name));
        let levels = super::turbulence::level_count(sel.max_level);
        Ok(LevelMaker { start, levels, n, max_level: sel.max_level })
    };
    Some(maker())
}

/// A box on level `l` spanning the domain fractions `from..to`, with the
/// start forced odd so boxes sit at non-power-of-two offsets.
fn frac_box(n: [i64; 3], from: [f64; 3], to: [f64; 3]) -> IndexBox {
    let lo = [0, 1, 2].map(|a| ((from[a] * n[a] as f64).round() as i64) | 1);
    let hi = [0, 1, 2].map(|a| ((to[a] * n[a] as f64).round() as i64).min(n[a]));
    IndexBox::new(lo, [0, 1, 2].map(|a| hi[a] - lo[a]))
}

fn nested_blob(base: i64, ratio: i64) -> Hierarchy {
    let n0 = [base; 3];
    let n1 = n0.map(|v| v * ratio);
    let n2 = n1.map(|v| v * ratio);
    let levels = vec![
        Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], n0)] },
        Level { ratio, boxes: vec![frac_box(n1, [0.27, 0.24, 0.26], [0.79, 0.71, 0.77])] },
        Level {
            ratio,
            boxes: vec![
                frac_box(n2, [0.36, 0.33, 0.35], [0.53, 0.61, 0.66]),
                frac_box(n2, [0.53, 0.31, 0.37], [0.69, 0.59, 0.64]),
            ],
        },
    ];
    let mut h = skeleton(n0, levels);
    h.fields =
        vec![sample(&h, "density", "code_density", &gauss_density), sample(&h, "temperature", "K", &gauss_temperature)];
    h
}

fn linear(base: i64) -> Hierarchy {
    let n0 = [base; 3];
    let n1 = n0.map(|v| v * 2);
    // The fine box touches the domain's upper x face.
    let levels = vec![
        Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], n0)] },
        Level { ratio: 2, boxes: vec![frac_box(n1, [0.45, 0.2, 0.3], [1.0, 0.7, 0.8])] },
    ];
    let mut h = skeleton(n0, levels);
    h.fields = vec![sample(&h, "density", "code_density", &linear_density)];
    h
}

fn constant(base: i64) -> Hierarchy {
    let n0 = [base; 3];
    let mut h = skeleton(n0, vec![Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], n0)] }]);
    h.fields = vec![sample(&h, "density", "code_density", &|_| 1.0)];
    h
}

fn deep(edge: i64) -> Hierarchy {
    const LEVELS: usize = 20;
    let n0 = [edge; 3];
    let mut levels = vec![Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], n0)] }];
    for l in 1..LEVELS {
        let n = edge << l;
        let lo = DEEP_POINT.map(|p| (p * n as f64).floor() as i64 - edge / 2);
        levels.push(Level { ratio: 2, boxes: vec![IndexBox::new(lo, [edge; 3])] });
    }
    let mut h = skeleton(n0, levels);
    h.fields = vec![sample(&h, "density", "code_density", &deep_density)];
    h
}

fn skeleton(domain_dims: [i64; 3], levels: Vec<Level>) -> Hierarchy {
    Hierarchy {
        domain_left: [0.0; 3],
        domain_right: [1.0; 3],
        domain_dims,
        length_unit: "code_length".into(),
        levels,
        fields: vec![],
        source: String::new(),
    }
}

/// Evaluates `f` at every cell centre of every box of `h` (in parallel over
/// x slabs): the field every synthetic dataset is made of, and a way for
/// tests to put any analytic function on any hierarchy.
pub fn sample(h: &Hierarchy, name: &str, units: &str, f: &(dyn Fn([f64; 3]) -> f64 + Sync)) -> Field {
    let levels = (0..h.levels.len())
        .map(|l| {
            let dx = h.cell_size(l);
            h.levels[l]
                .boxes
                .iter()
                .map(|b| {
                    let slab = (b.dims[1] * b.dims[2]) as usize;
                    let mut v = vec![0f32; b.cells() as usize];
                    v.par_chunks_mut(slab).enumerate().for_each(|(i, s)| {
                        let x = h.domain_left[0] + ((b.lo[0] + i as i64) as f64 + 0.5) * dx[0];
                        for j in 0..b.dims[1] {
                            let y = h.domain_left[1] + ((b.lo[1] + j) as f64 + 0.5) * dx[1];
                            for k in 0..b.dims[2] {
                                let z = h.domain_left[2] + ((b.lo[2] + k) as f64 + 0.5) * dx[2];
                                s[(j * b.dims[2] + k) as usize] = f([x, y, z]) as f32;
                            }
                        }
                    });
                    v
                })
                .collect()
        })
        .collect();
    Field { info: FieldInfo { name: name.into(), units: units.into() }, levels }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_dataset_is_valid_and_spans_its_range() {
        for (name, _) in DATASETS {
            let h = generate(name, &Selection::all()).unwrap();
            assert!(h.total_cells() > 0, "{name}");
        }
        let g = generate("gauss", &Selection::all()).unwrap();
        let d = &g.field("density").unwrap().levels;
        let (lo, hi) = d.iter().flatten().flatten().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(lo < 2e-3 && hi > 5e2, "density spans {lo}..{hi}");
        assert!(g.levels[1].boxes[0].lo.iter().all(|v| v % 2 == 1), "odd offsets");
    }

    #[test]
    fn deep_reaches_twenty_levels_with_tiny_cells() {
        let h = generate("deep", &Selection::all()).unwrap();
        assert_eq!(h.levels.len(), 20);
        assert!(h.cell_size(19)[0] < 1e-6);
    }

    #[test]
    fn selection_and_bad_names() {
        let sel = Selection { fields: Some(vec!["temperature".into()]), max_level: Some(1) };
        let h = generate("gauss:16", &sel).unwrap();
        assert_eq!(h.field_names(), ["temperature"]);
        assert_eq!(h.levels.len(), 2);
        let e = generate("gaus", &Selection::all()).unwrap_err().to_string();
        assert!(e.contains("unknown synthetic dataset \"gaus\"") && e.contains("gauss"), "{e}");
        let sel = Selection { fields: Some(vec!["pressure".into()]), max_level: None };
        let e = generate("linear", &sel).unwrap_err().to_string();
        assert!(e.contains("no field \"pressure\""), "{e}");
    }
}
