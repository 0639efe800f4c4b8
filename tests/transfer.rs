//! Transfer functions: scene-file parsing, validation, table accuracy, scaling, and the
//! conservativeness of the empty-space bounds.

use amrcast::transfer::{
    colormaps, default_table_size, Mode, Scale, TransferFunction, TransferSpec, DEFAULT_TABLE_SIZE, NODES_PER_WIDTH,
};

/// The `[transfer]` example of the module documentation and docs/transfer.md, verbatim.
const EXAMPLE: &str = r#"
[transfer]
scale = "log"                    # "log" (log10 of the field) or "linear"
range = [-3.0, 3.0]              # in scaled units (log10 values when scale = "log")
mode = "emission-absorption"     # or "emission-only"
layers = [{ center = 0.5, width = 0.05, color = [1.0, 0.6, 0.2], emission = 5.0, absorption = 1.0 },
          { center = 1.5, width = 0.05, colormap = "inferno", emission = 5.0, absorption = 1.0 }]
colormap = { name = "viridis", emission = 1.0, absorption = 0.5 }
points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 10.0, emission = [10, 10, 10], absorption = 0.0 }]
# table_size = 4096             # optional
"#;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Scene {
    transfer: TransferSpec,
}

fn parse(text: &str) -> Result<TransferSpec, String> {
    toml::from_str::<Scene>(text).map(|s| s.transfer).map_err(|e| e.to_string())
}

fn build(text: &str) -> anyhow::Result<TransferFunction> {
    let spec = parse(text).map_err(anyhow::Error::msg)?;
    TransferFunction::from_spec(&spec)
}

fn err_of(text: &str) -> String {
    match build(text) {
        Ok(_) => panic!("expected an error for\n{text}"),
        Err(e) => format!("{e:#}"),
    }
}

/// A tiny deterministic generator (PCG-style LCG, high bits).
struct Lcg(u64);
impl Lcg {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next_f64()
    }
}

fn tf_linear(body: &str) -> TransferFunction {
    build(&format!("[transfer]\nscale = \"linear\"\nrange = [0.0, 1.0]\n{body}")).unwrap()
}

#[test]
fn parses_the_documented_example() {
    let spec = parse(EXAMPLE).unwrap();
    assert_eq!(spec.scale, Scale::Log10);
    assert_eq!(spec.range, [-3.0, 3.0]);
    assert_eq!(spec.mode, Mode::EmissionAbsorption);
    assert_eq!(spec.layers.len(), 2);
    assert_eq!(spec.layers[0].color, Some([1.0, 0.6, 0.2]));
    assert_eq!(spec.layers[1].colormap.as_deref(), Some("inferno"));
    assert_eq!(spec.colormap.as_ref().unwrap().name, "viridis");
    assert_eq!(spec.points[1].emission, [10.0, 10.0, 10.0]); // integers accepted as floats
    assert_eq!(spec.table_size, None);
    let tf = TransferFunction::from_spec(&spec).unwrap();
    assert_eq!(tf.scale(), Scale::Log10);
    assert_eq!(tf.range(), [-3.0, 3.0]);
    assert!(!tf.emission_only());
    // Sized to the narrowest layer (width 0.05 of a range of 6), with a colormap beside it:
    // rounded up so that the nodes fall on the colormap's 256 entries.
    let want = (NODES_PER_WIDTH * 6.0 / 0.05).ceil() as usize + 1;
    assert_eq!(tf.table_size(), (want - 1).div_ceil(255) * 255 + 1);
    assert_eq!(tf.table_size(), default_table_size(&spec));
    let mut plain = spec.clone();
    plain.layers.clear();
    assert_eq!(default_table_size(&plain), (DEFAULT_TABLE_SIZE - 1).div_ceil(255) * 255 + 1);
    plain.colormap = None;
    assert_eq!(default_table_size(&plain), DEFAULT_TABLE_SIZE);
    // A colormap alone: one node per entry.
    let mut colormap = spec.clone();
    colormap.layers.clear();
    colormap.points.clear();
    assert_eq!(default_table_size(&colormap), 256);
    // Round trip through TOML serialisation.
    let text = toml::to_string(&spec).unwrap();
    assert_eq!(toml::from_str::<TransferSpec>(&text).unwrap(), spec);
    // The example in docs/transfer.md and in the module docs is this one.
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/transfer.md")).unwrap();
    assert!(doc.contains("layers = [{ center = 0.5, width = 0.05, color = [1.0, 0.6, 0.2], emission = 5.0"));
}

#[test]
fn example_values_match_the_formulas() {
    let tf = build(EXAMPLE).unwrap();
    let (lo, hi) = (-3.0, 3.0);
    let inferno_at = amrcast::transfer::sample_colormap(&colormaps::INFERNO, (1.5 - lo) / (hi - lo));
    for &s in &[-3.0, -1.0, 0.0, 0.5, 0.52, 1.5, 2.0, 3.0] {
        let t = (s - lo) / (hi - lo);
        let g0 = (-(s - 0.5f64).powi(2) / (2.0 * 0.05 * 0.05)).exp();
        let g1 = (-(s - 1.5f64).powi(2) / (2.0 * 0.05 * 0.05)).exp();
        let cm = amrcast::transfer::sample_colormap(&colormaps::VIRIDIS, t);
        let pts = if s >= 0.0 { s } else { 0.0 }; // points ramp 0 -> 10 over [0, 10]
        let col0 = [1.0, 0.6, 0.2];
        let e = tf.eval_exact(s);
        for c in 0..3 {
            let want = 5.0 * col0[c] * g0 + 5.0 * inferno_at[c] * g1 + cm[c] + pts;
            approx::assert_relative_eq!(e[c], want, max_relative = 1e-12, epsilon = 1e-15);
        }
        approx::assert_relative_eq!(e[3], g0 + g1 + 0.5 * t, max_relative = 1e-12, epsilon = 1e-15);
    }
}

#[test]
fn parse_errors_name_the_problem() {
    let base = "[transfer]\nscale = \"log\"\nrange = [-3.0, 3.0]\n";
    let cases: &[(&str, &[&str])] = &[
        ("colormap = { name = \"viridis\", emission = 1.0, absorption = 0.5, gamma = 2 }", &["unknown field", "gamma"]),
        (
            "layers = [{ center = 0.5, width = 0.05, colour = [1, 0, 0], emission = 1.0, absorption = 1.0 }]",
            &["unknown field", "colour"],
        ),
        (
            "colormap = { name = \"viridis\", emission = 1.0, absorption = 0.5 }\nopacity = 3",
            &["unknown field", "opacity"],
        ),
        ("points = [{ value = 0.0, emission = [0, 0], absorption = 0.0 }]", &["emission"]),
        ("colormap = { name = \"viridis\", emission = \"lots\", absorption = 0.5 }", &["emission"]),
        ("colormap = { name = \"viridis\", absorption = 0.5 }", &["missing field", "emission"]),
    ];
    for (body, needles) in cases {
        let e = parse(&format!("{base}{body}")).expect_err(body);
        for n in *needles {
            assert!(e.contains(n), "error for {body:?} should mention {n:?}:\n{e}");
        }
    }
    // Wrong scale / mode names.
    let e = parse("[transfer]\nscale = \"ln\"\nrange = [0, 1]\n").unwrap_err();
    assert!(e.contains("ln") && e.contains("log") && e.contains("linear"), "{e}");
    let e = parse("[transfer]\nscale = \"linear\"\nrange = [0, 1]\nmode = \"emissive\"\n").unwrap_err();
    assert!(e.contains("emissive") && e.contains("emission-only"), "{e}");
    // Wrong type for range.
    let e = parse("[transfer]\nscale = \"linear\"\nrange = \"0..1\"\n").unwrap_err();
    assert!(e.contains("range"), "{e}");
    // log10 is accepted as an alias.
    assert_eq!(parse("[transfer]\nscale = \"log10\"\nrange = [0, 1]\n").unwrap().scale, Scale::Log10);
}

#[test]
fn validation_errors_name_the_problem() {
    let base = "[transfer]\nscale = \"linear\"\nrange = [0.0, 1.0]\n";
    let cases: &[(&str, &[&str])] = &[
        (
            "colormap = { name = \"viridus\", emission = 1.0, absorption = 0.5 }",
            &["transfer.colormap.name", "viridus", "viridis, inferno, magma, plasma"],
        ),
        (
            "layers = [{ center = 0.5, width = 0.05, colormap = \"jet\", emission = 1.0, absorption = 1.0 }]",
            &["transfer.layers[0].colormap", "jet", "viridis"],
        ),
        (
            "points = [{ value = 10.0, emission = [0, 0, 0], absorption = 0.0 }, \
             { value = 0.0, emission = [1, 1, 1], absorption = 0.0 }]",
            &["strictly increasing", "points[1].value = 0", "points[0].value = 10"],
        ),
        (
            "points = [{ value = 1.0, emission = [0, 0, 0], absorption = 0.0 }, \
             { value = 1.0, emission = [1, 1, 1], absorption = 0.0 }]",
            &["strictly increasing"],
        ),
        ("points = [{ value = 1.0, emission = [0, 0, 0], absorption = 0.0 }]", &["at least 2"]),
        (
            "layers = [{ center = 0.5, width = 0.0, color = [1, 0, 0], emission = 1.0, absorption = 1.0 }]",
            &["transfer.layers[0].width", "> 0"],
        ),
        ("layers = [{ center = 0.5, width = -1.0, color = [1, 0, 0], emission = 1.0, absorption = 1.0 }]", &["width"]),
        (
            "layers = [{ center = 0.5, width = 0.1, color = [1, 0, 0], emission = -1.0, absorption = 1.0 }]",
            &["transfer.layers[0].emission", ">= 0"],
        ),
        (
            "layers = [{ center = 0.5, width = 0.1, color = [1, 0, 0], emission = 1.0, absorption = nan }]",
            &["transfer.layers[0].absorption"],
        ),
        (
            "layers = [{ center = 0.5, width = 0.1, color = [1, -2, 0], emission = 1.0, absorption = 1.0 }]",
            &["transfer.layers[0].color[1]"],
        ),
        ("layers = [{ center = 0.5, width = 0.1, emission = 1.0, absorption = 1.0 }]", &["color", "colormap"]),
        (
            "layers = [{ center = 0.5, width = 0.1, color = [1, 1, 1], colormap = \"magma\", emission = 1.0, \
             absorption = 1.0 }]",
            &["not both"],
        ),
        ("colormap = { name = \"viridis\", emission = inf, absorption = 0.5 }", &["transfer.colormap.emission"]),
        (
            "points = [{ value = 0.0, emission = [0, 0, 0], absorption = -1.0 }, \
          { value = 1.0, emission = [1, 1, 1], absorption = 0.0 }]",
            &["transfer.points[0].absorption"],
        ),
        ("", &["at least one of", "layers", "colormap", "points"]),
        ("layers = []", &["at least one of"]),
        ("colormap = { name = \"gray\", emission = 1.0, absorption = 0.5 }\ntable_size = 1", &["table_size"]),
        ("colormap = { name = \"gray\", emission = 1e300, absorption = 0.5 }", &["overflows f32"]),
    ];
    for (body, needles) in cases {
        let e = err_of(&format!("{base}{body}"));
        for n in *needles {
            assert!(e.contains(n), "error for {body:?} should mention {n:?}:\n{e}");
        }
    }
    for range in ["[1.0, 1.0]", "[2.0, 1.0]", "[0.0, inf]", "[nan, 1.0]"] {
        let e = err_of(&format!(
            "[transfer]\nscale = \"linear\"\nrange = {range}\ncolormap = {{ name = \"gray\", emission = 1.0, \
             absorption = 0.5 }}\n"
        ));
        assert!(e.contains("transfer.range"), "{range}: {e}");
    }
}

#[test]
fn zero_outside_the_range_and_for_nan() {
    let tf = tf_linear("colormap = { name = \"viridis\", emission = 1.0, absorption = 0.5 }");
    for s in [-1e30f32, -1.0, -1e-6, 1.000001, 2.0, 1e30, f32::INFINITY, f32::NEG_INFINITY, f32::NAN] {
        assert_eq!(tf.lookup(s), [0.0; 4], "lookup({s})");
        assert_eq!(tf.eval_exact(s as f64), [0.0; 4], "eval_exact({s})");
    }
    // The endpoints are inside; the colormap's ends are matplotlib's first and last colours.
    let v0 = tf.lookup(0.0);
    let v1 = tf.lookup(1.0);
    let first = [0.267004f32, 0.004874, 0.329415];
    let last = [0.993248f32, 0.906157, 0.143936];
    for c in 0..3 {
        approx::assert_relative_eq!(v0[c], first[c], max_relative = 1e-6);
        approx::assert_relative_eq!(v1[c], last[c], max_relative = 1e-6);
    }
    assert_eq!(v0[3], 0.0);
    approx::assert_relative_eq!(v1[3], 0.5, max_relative = 1e-6);
    assert_eq!(colormaps::VIRIDIS[0], first);
    assert_eq!(colormaps::VIRIDIS[255], last);
    // Other maps' ends, as matplotlib 3.x lists them.
    assert_eq!(colormaps::INFERNO[0], [0.001462, 0.000466, 0.013866]);
    assert_eq!(colormaps::INFERNO[255], [0.988362, 0.998364, 0.644924]);
    assert_eq!(colormaps::MAGMA[255], [0.987053, 0.991438, 0.749504]);
    assert_eq!(colormaps::PLASMA[0], [0.050383, 0.029803, 0.527975]);
    assert_eq!(colormaps::GRAY[0], [0.0, 0.0, 0.0]);
    assert_eq!(colormaps::GRAY[255], [1.0, 1.0, 1.0]);
}

#[test]
fn log_scale_floor_and_ceiling() {
    let tf = build(EXAMPLE).unwrap(); // log, range [-3, 3]
    let (floor, ceiling) = (tf.floor(), tf.ceiling());
    assert_eq!(floor, -9.0);
    assert_eq!(ceiling, 9.0);
    assert_eq!(tf.to_scaled(0.0), floor);
    assert_eq!(tf.to_scaled(-0.0), floor);
    assert_eq!(tf.to_scaled(-5.0), floor);
    assert_eq!(tf.to_scaled(f64::NEG_INFINITY), floor);
    assert_eq!(tf.to_scaled(1e-30), floor); // log10 = -30, clamped to the floor
    assert_eq!(tf.to_scaled(f64::from_bits(1)), floor); // smallest subnormal: finite log10, clamped
    assert_eq!(tf.to_scaled(1e30), ceiling);
    assert_eq!(tf.to_scaled(f64::INFINITY), ceiling);
    assert!(tf.to_scaled(f64::NAN).is_nan());
    approx::assert_relative_eq!(tf.to_scaled(1e-5), -5.0, max_relative = 1e-15);
    approx::assert_relative_eq!(tf.to_scaled(100.0), 2.0, max_relative = 1e-15);
    assert_eq!(tf.to_scaled(1.0), 0.0);
    // Floor and ceiling are transparent.
    assert_eq!(tf.lookup(floor as f32), [0.0; 4]);
    assert_eq!(tf.lookup(ceiling as f32), [0.0; 4]);
    // Monotone over a sweep through zero and the extremes.
    let mut prev = f64::NEG_INFINITY;
    for v in
        [f64::NEG_INFINITY, -1e300, -1.0, -0.0, 0.0, 1e-320, 1e-300, 1e-9, 1e-3, 1.0, 1e3, 1e9, 1e300, f64::INFINITY]
    {
        let s = tf.to_scaled(v);
        assert!(s.is_finite() && s >= prev, "to_scaled({v}) = {s} after {prev}");
        prev = s;
    }
}

#[test]
fn linear_scale_is_identity_with_infinities_clamped() {
    let tf = tf_linear("colormap = { name = \"gray\", emission = 1.0, absorption = 1.0 }");
    assert_eq!(tf.scale(), Scale::Linear);
    for v in [-0.5, 0.0, 0.25, 1.0, 1.9] {
        assert_eq!(tf.to_scaled(v), v);
    }
    assert_eq!(tf.to_scaled(f64::INFINITY), 2.0);
    assert_eq!(tf.to_scaled(f64::NEG_INFINITY), -1.0);
    assert_eq!(tf.to_scaled(-1e300), -1.0);
    assert!(tf.to_scaled(f64::NAN).is_nan());
}

#[test]
fn emission_only_forces_zero_absorption() {
    let text = EXAMPLE.replace("mode = \"emission-absorption\"", "mode = \"emission-only\"");
    let tf = build(&text).unwrap();
    let ea = build(EXAMPLE).unwrap();
    assert!(tf.emission_only());
    for i in 0..=600 {
        let s = -3.0 + i as f64 * 0.01;
        let (a, b) = (tf.lookup(s as f32), ea.lookup(s as f32));
        assert_eq!(a[3], 0.0);
        assert_eq!(tf.eval_exact(s)[3], 0.0);
        // Equal up to the knot tolerance (the knots of the two tables differ
        // where κ bends).
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() <= 1e-6 * b[c].abs().max(1.0), "{s}: {a:?} vs {b:?}");
        }
    }
    assert_eq!(tf.max_on(-10.0, 10.0)[3], 0.0);
    assert!(ea.max_on(-10.0, 10.0)[3] > 0.0);
}

#[test]
fn components_add() {
    let layer = "layers = [{ center = 0.3, width = 0.1, color = [1.0, 0.5, 0.0], emission = 2.0, absorption = 1.5 }]";
    let cmap = "colormap = { name = \"plasma\", emission = 0.7, absorption = 0.4 }";
    let pts = "points = [{ value = 0.2, emission = [1, 2, 3], absorption = 0.5 }, \
               { value = 0.9, emission = [3, 2, 1], absorption = 2.5 }]";
    // One table size for all (the default depends on the components).
    let sized = |t: &str| tf_linear(&format!("{t}\ntable_size = 4096"));
    let all = sized(&format!("{layer}\n{cmap}\n{pts}"));
    let parts = [sized(layer), sized(cmap), sized(pts)];
    let mut r = Lcg(7);
    for _ in 0..500 {
        let s = r.range(-0.1, 1.1);
        let sum: [f64; 4] = parts.iter().fold([0.0; 4], |m, tf| std::array::from_fn(|c| m[c] + tf.eval_exact(s)[c]));
        let e = all.eval_exact(s);
        let l = all.lookup(s as f32);
        let lsum: [f32; 4] =
            parts.iter().fold([0.0; 4], |m, tf| std::array::from_fn(|c| m[c] + tf.lookup(s as f32)[c]));
        let colormap = parts[1].eval_exact(s);
        for c in 0..4 {
            approx::assert_relative_eq!(e[c], sum[c], max_relative = 1e-12, epsilon = 1e-14);
            // The layer's own table has only Gaussian layers, whose knots
            // may move a node by 1/(64 · 12²) of the layer's peak (2 here);
            // where the colormap reaches, both its own table and the sum's
            // may move a node by 2⁻⁸ of the colormap's value there
            // (docs/transfer.md, "Knots").
            let allowed = 1e-5 * lsum[c].abs() as f64 + 2.0 / (64.0 * 144.0) + 1e-6 + 2.0 / 256.0 * colormap[c];
            let off = (l[c] - lsum[c]).abs() as f64;
            assert!(off <= allowed, "s = {s}, channel {c}: {} vs the parts' {} (allowed {allowed:.2e})", l[c], lsum[c]);
        }
    }
    // Points are zero outside their span, linear inside.
    let p = tf_linear(pts);
    assert_eq!(p.eval_exact(0.1), [0.0; 4]);
    assert_eq!(p.eval_exact(0.95), [0.0; 4]);
    let mid = p.eval_exact(0.55);
    for (c, want) in [2.0, 2.0, 2.0, 1.5].into_iter().enumerate() {
        approx::assert_relative_eq!(mid[c], want, max_relative = 1e-12);
    }
    // A layer coloured by a colormap takes the colour at its centre.
    let lc =
        tf_linear("layers = [{ center = 0.25, width = 0.05, colormap = \"magma\", emission = 2.0, absorption = 1.0 }]");
    let want = amrcast::transfer::sample_colormap(&colormaps::MAGMA, 0.25);
    let e = lc.eval_exact(0.25);
    for c in 0..3 {
        approx::assert_relative_eq!(e[c], 2.0 * want[c], max_relative = 1e-12);
    }
    assert_eq!(e[3], 1.0);
}

/// Max abs error of lookup vs eval_exact for one Gaussian of width `w_rel` of the range, over
/// several centres (node-aligned and not) and a dense sampling around the peak, relative to
/// the peak.
fn gaussian_table_error(n: usize, w_rel: f64) -> f64 {
    let mut worst = 0.0f64;
    for k in 0..17 {
        let center = 0.3 + 0.4 * k as f64 / 17.0 + 0.37 / (n - 1) as f64 * (k % 3) as f64;
        let tf = build(&format!(
            "[transfer]\nscale = \"linear\"\nrange = [-3.0, 3.0]\ntable_size = {n}\n\
             layers = [{{ center = {c}, width = {w}, color = [1, 1, 1], emission = 1.0, absorption = 1.0 }}]",
            c = -3.0 + 6.0 * center,
            w = 6.0 * w_rel
        ))
        .unwrap();
        let c = -3.0 + 6.0 * center;
        let m = 20000;
        for i in 0..=m {
            let s = (c - 8.0 * 6.0 * w_rel + 16.0 * 6.0 * w_rel * i as f64 / m as f64) as f32;
            let l = tf.lookup(s);
            let e = tf.eval_exact(s as f64);
            for ch in 0..4 {
                worst = worst.max((l[ch] as f64 - e[ch]).abs());
            }
        }
    }
    worst // peak is 1
}

#[test]
fn default_table_meets_the_narrow_gaussian_error_budget() {
    // The default sizes the table to the narrowest layer: the same budget for any width.
    for w_rel in [0.05, 0.005, 0.001] {
        let spec: TransferSpec = toml::from_str(&format!(
            "scale = \"linear\"\nrange = [-3.0, 3.0]\n\
             layers = [{{ center = 0.0, width = {w}, color = [1, 1, 1], emission = 1.0, absorption = 1.0 }}]",
            w = 6.0 * w_rel
        ))
        .unwrap();
        let n = default_table_size(&spec);
        let err = gaussian_table_error(n, w_rel);
        assert!(err < 1e-3, "width {w_rel}: relative error {err} at the default table size {n}");
        // And the estimate (h/w)^2/8 explains it (within f32 noise).
        let h_over_w = 1.0 / ((n - 1) as f64 * w_rel);
        assert!(err < 1.1 * h_over_w * h_over_w / 8.0 + 1e-5, "{err}");
    }
}

#[test]
fn a_dim_layer_keeps_its_shape_beside_a_bright_one() {
    // A layer 100× dimmer than its neighbour: the knots may merge nodes by a
    // fraction of the dimmest layer's peak where it reaches, not of the
    // brightest's, so the dim layer's table stays within the 1e-3 budget of
    // its own peak (1 here) wherever the bright one does not reach.
    let tf = build(
        "[transfer]\nscale = \"linear\"\nrange = [-3.0, 3.0]\n\
         layers = [{ center = 0.0, width = 0.1, color = [1, 1, 1], emission = 1.0, absorption = 1.0 },\
                   { center = 1.0, width = 0.1, color = [1, 1, 1], emission = 100.0, absorption = 100.0 }]",
    )
    .unwrap();
    let mut worst = 0f64;
    for i in 0..=20000 {
        // The dim layer's support up to where the bright one's begins (0.4).
        let s = -0.6 + 0.95 * i as f64 / 20000.0;
        let (l, e) = (tf.lookup(s as f32), tf.eval_exact(s as f32 as f64));
        for c in 0..4 {
            worst = worst.max((l[c] as f64 - e[c]).abs());
        }
    }
    assert!(worst < 1e-3, "the dim layer's table is off by {worst:.2e} of its peak");
}

/// The study quoted in docs/transfer.md (`cargo test --test transfer table_size_study -- --nocapture`):
/// the table error falls as (h/w)^2/8, four times per doubling.
#[test]
fn table_size_study() {
    println!("| table_size | h/width | max abs error / peak | (h/w)^2/8 |");
    println!("|---:|---:|---:|---:|");
    let mut last = f64::INFINITY;
    for n in [256usize, 512, 1024, 2048, 4096, 8192, 16384] {
        let h_over_w = 1.0 / ((n - 1) as f64 * 0.005);
        let err = gaussian_table_error(n, 0.005);
        println!("| {n} | {h_over_w:.4} | {err:.3e} | {:.3e} |", h_over_w * h_over_w / 8.0);
        if n <= 4096 {
            assert!(err < last / 3.0 && err > last / 5.0 || last.is_infinite(), "table {n}: {err} after {last}");
        }
        last = err;
    }
}

/// Random intervals: max_slope_on bounds every channel's slope (relative to its peak) between
/// dense samples inside the interval, and is infinite exactly where the interval leaves the
/// range past an end at which the function is not zero.
#[test]
fn max_slope_on_bounds_the_slopes_and_sees_the_cut_at_the_range_ends() {
    let tfs = [
        build(EXAMPLE).unwrap(),
        build(
            "[transfer]\nscale = \"log\"\nrange = [-3.5, 3.5]\n\
             colormap = { name = \"inferno\", emission = 1.0, absorption = 0.5 }",
        )
        .unwrap(),
        build(
            "[transfer]\nscale = \"log\"\nrange = [-2.0, 2.0]\ntable_size = 300\n\
             layers = [{ center = -1.0, width = 0.01, color = [1, 0, 0], emission = 3.0, absorption = 2.0 }]",
        )
        .unwrap(),
    ];
    let mut r = Lcg(0x51de);
    for tf in &tfs {
        let [lo, hi] = tf.range();
        let span = hi - lo;
        // Each channel's largest value (at a node: lookup interpolates between two).
        let peak = tf.max_on(lo as f32, hi as f32);
        for it in 0..1000 {
            let a = r.range(lo, hi);
            let len = if it % 2 == 0 { r.range(0.0, 0.02) } else { r.range(0.0, 0.5) } * span;
            let (a, b) = (a as f32, ((a + len).min(hi)) as f32);
            let bound = tf.max_slope_on(a, b);
            assert!(bound.is_finite(), "inside the range the bound is finite");
            let k = 200;
            let at = |i: usize| a + (b - a) * (i as f32 / k as f32);
            for i in 0..k {
                let (s0, s1) = (at(i), at(i + 1));
                if s1 <= s0 {
                    continue;
                }
                let (v0, v1) = (tf.lookup(s0), tf.lookup(s1));
                // The f32 rounding of lookup's table coordinate (a few ulps of it, in s) and
                // of its values (a few ulps of them) is allowed for.
                let ds = (s1 - s0) as f64 + 8.0 * f32::EPSILON as f64 * (span + s1.abs() as f64);
                for c in (0..4).filter(|&c| peak[c] > 0.0) {
                    let change = (v1[c] - v0[c]).abs() as f64 - 4.0 * f32::EPSILON as f64 * v0[c].max(v1[c]) as f64;
                    assert!(
                        change / peak[c] as f64 <= bound * ds * 1.001,
                        "channel {c} changes by {change} over [{s0}, {s1}]: more than {bound} per unit"
                    );
                }
            }
        }
        // The table's ends: the colormap and the example are not zero at both.
        let ends = [tf.lookup(lo as f32), tf.lookup(hi as f32)];
        let past = [
            tf.max_slope_on((lo - 0.1 * span) as f32, lo as f32),
            tf.max_slope_on(hi as f32, (hi + 0.1 * span) as f32),
        ];
        for (end, b) in ends.iter().zip(past) {
            assert_eq!(b.is_infinite(), end.iter().any(|&v| v != 0.0), "{end:?}: {b}");
        }
        assert_eq!(tf.max_slope_on((hi + 0.1 * span) as f32, (hi + 0.2 * span) as f32), 0.0, "beyond the range: flat");
        assert!(tf.max_slope_on(f32::NAN, 0.0).is_infinite());
    }
}

/// Random intervals: max_on bounds every lookup on a dense sampling, and is_zero_on implies
/// every lookup is exactly zero.
#[test]
fn max_on_and_is_zero_on_are_conservative() {
    let tfs = [
        build(EXAMPLE).unwrap(),
        build(&EXAMPLE.replace("mode = \"emission-absorption\"", "mode = \"emission-only\"")).unwrap(),
        build(
            "[transfer]\nscale = \"log\"\nrange = [-2.0, 2.0]\ntable_size = 300\n\
             layers = [{ center = -1.0, width = 0.01, color = [1, 0, 0], emission = 3.0, absorption = 2.0 },\n\
             { center = 1.3, width = 0.002, color = [0, 1, 0.5], emission = 1e-3, absorption = 0.0 }]",
        )
        .unwrap(),
        build(
            "[transfer]\nscale = \"linear\"\nrange = [0.1, 0.7]\ntable_size = 97\n\
             points = [{ value = 0.2, emission = [0, 0, 0], absorption = 0.0 },\n\
             { value = 0.3, emission = [1, 0, 2], absorption = 4.0 },\n\
             { value = 0.31, emission = [0, 0, 0], absorption = 0.0 },\n\
             { value = 0.6, emission = [0, 0, 0], absorption = 0.0 },\n\
             { value = 0.65, emission = [1e-40, 0, 0], absorption = 0.0 }]",
        )
        .unwrap(),
    ];
    let mut r = Lcg(0x5eed);
    let mut zero_hits = 0;
    let mut nonzero_hits = 0;
    for tf in &tfs {
        let [lo, hi] = tf.range();
        let span = hi - lo;
        for it in 0..3000 {
            let a = r.range(lo - 0.2 * span, hi + 0.2 * span);
            // Mostly short intervals (where skipping matters), some long ones and points.
            let len = match it % 4 {
                0 => 0.0,
                1 => r.range(0.0, 0.002) * span,
                2 => r.range(0.0, 0.05) * span,
                _ => r.range(0.0, 1.2) * span,
            };
            let (a, b) = (a as f32, (a + len) as f32);
            let (a, b) = if it % 7 == 0 { (b, a) } else { (a, b) }; // order does not matter
            let m = tf.max_on(a, b);
            let zero = tf.is_zero_on(a, b);
            assert_eq!(zero, m == [0.0; 4]);
            if zero {
                zero_hits += 1;
            } else {
                nonzero_hits += 1;
            }
            let (lo_s, hi_s) = (a.min(b), a.max(b));
            let check = |s: f32| {
                let v = tf.lookup(s);
                for c in 0..4 {
                    assert!(v[c] <= m[c], "lookup({s})[{c}] = {} > max_on({a}, {b}) = {}", v[c], m[c]);
                }
                if zero {
                    assert_eq!(v, [0.0; 4], "is_zero_on({a}, {b}) but lookup({s}) = {v:?}");
                }
            };
            check(lo_s);
            check(hi_s);
            let k = 400;
            for i in 1..k {
                check(lo_s + (hi_s - lo_s) * (i as f32 / k as f32));
            }
            // Every f32 in short intervals.
            if hi_s - lo_s < 1e-4 * span as f32 {
                let mut s = lo_s;
                while s <= hi_s {
                    check(s);
                    s = s.next_up();
                }
            }
        }
    }
    assert!(zero_hits > 500 && nonzero_hits > 500, "{zero_hits} zero / {nonzero_hits} non-zero intervals");
    // NaN bounds mean the whole range; intervals off the range are zero.
    let tf = &tfs[0];
    assert_eq!(tf.max_on(f32::NAN, 0.0), tf.max_on(-3.0, 3.0));
    assert!(tf.is_zero_on(3.5, 100.0));
    assert!(tf.is_zero_on(f32::NEG_INFINITY, -3.01));
    assert!(!tf.is_zero_on(f32::NEG_INFINITY, f32::INFINITY));
}

/// max_on is tight enough to be useful: on a narrow layer far from everything else, skipping
/// is possible within a few tens of widths, and the bound near the peak is the peak.
#[test]
fn max_on_is_useful() {
    let tf =
        tf_linear("layers = [{ center = 0.5, width = 0.01, color = [1, 1, 1], emission = 1.0, absorption = 2.0 }]");
    assert!(tf.is_zero_on(0.0, 0.2));
    assert!(tf.is_zero_on(0.8, 1.0));
    assert!(!tf.is_zero_on(0.45, 0.46));
    let m = tf.max_on(0.49, 0.51);
    approx::assert_relative_eq!(m[0], 1.0, max_relative = 1e-3); // the peak falls between nodes
    approx::assert_relative_eq!(m[3], 2.0, max_relative = 1e-3);
}

/// Not inlined, so the code of `lookup` can be read with `objdump -d` on the test binary.
#[inline(never)]
pub fn lookup_probe(tf: &TransferFunction, s: f32) -> [f32; 4] {
    tf.lookup(s)
}

#[test]
fn lookup_probe_links() {
    let tf = build(EXAMPLE).unwrap();
    assert_eq!(lookup_probe(&tf, 100.0), [0.0; 4]);
}

#[test]
fn default_colormap_table_keeps_every_colour_within_its_tolerance() {
    // Nodes on the entries, merged where the colormap is nearly straight:
    // a lookup anywhere (not only at the nodes) stays within 2⁻⁸ of the
    // colormap's own value in each channel, and no closer bound holds
    // everywhere (the merge uses what it is given).
    let tf = build("[transfer]\nscale = \"linear\"\nrange = [-3.5, 3.5]\ncolormap = { name = \"inferno\", emission = 2.0, absorption = 0.5 }")
        .unwrap();
    assert_eq!((tf.table_size() - 1) % 255, 0, "{}", tf.table_size());
    let mut worst = 0f64;
    for i in 0..=10_000 {
        let t = i as f64 / 10_000.0;
        let got = tf.lookup((-3.5 + 7.0 * t) as f32);
        let want = amrcast::transfer::sample_colormap(&colormaps::INFERNO, t);
        for c in 0..3 {
            // Relative to the colour's own value, f32's rounding aside.
            worst = worst.max((got[c] as f64 - 2.0 * want[c]).abs() / (2.0 * want[c]).max(1e-3));
        }
        approx::assert_relative_eq!(got[3] as f64, 0.5 * t, max_relative = 1e-5, epsilon = 1e-6);
    }
    println!("largest deviation of the table from inferno: {worst:.3e} of the colour");
    assert!(worst < 1.0 / 256.0 + 1e-6, "table differs from the colormap by {worst:.3e} of the colour");
    assert!(worst > 1.0 / 1024.0, "the entries are not merged ({worst:.3e})");
}

#[test]
fn what_lies_outside_the_range_is_named() {
    let spec = parse(
        r#"[transfer]
scale = "linear"
range = [0.0, 1.0]
layers = [{ center = 0.5, width = 0.1, color = [1, 1, 1], emission = 1.0, absorption = 0.0 },
          { center = 1.3, width = 0.1, color = [1, 1, 1], emission = 1.0, absorption = 0.0 },
          { center = 1.5, width = 0.1, color = [1, 1, 1], emission = 1.0, absorption = 0.0 },
          { center = -0.5, width = 0.1, color = [1, 1, 1], emission = 1.0, absorption = 0.0 }]
points = [{ value = -0.2, emission = [1, 0, 0], absorption = 0.0 },
          { value = 0.5, emission = [1, 0, 0], absorption = 0.0 },
          { value = 2.0, emission = [1, 0, 0], absorption = 0.0 }]"#,
    )
    .unwrap();
    let w = spec.warnings();
    // Layer 1 reaches into the range (3 widths beyond its end); 2 and 3 do not.
    assert_eq!(w.len(), 3, "{w:?}");
    assert!(
        w[0].starts_with("transfer.layers[2] (center 1.5, width 0.1)") && w[0].contains("renders next to nothing"),
        "{w:?}"
    );
    assert!(w[1].starts_with("transfer.layers[3]"), "{w:?}");
    assert!(w[2].contains("points[0].value = -0.2, points[2].value = 2 lie outside transfer.range [0, 1]"), "{w:?}");
    // Inside the range, nothing is said.
    let inside = parse(
        r#"[transfer]
scale = "linear"
range = [0.0, 1.0]
points = [{ value = 0.0, emission = [1, 0, 0], absorption = 0.0 },
          { value = 1.0, emission = [1, 0, 0], absorption = 0.0 }]"#,
    )
    .unwrap();
    assert!(inside.warnings().is_empty());
    // Non-finite values are refused when the function is built, not warned about first.
    let inf = parse(
        r#"[transfer]
scale = "linear"
range = [0.0, 1.0]
layers = [{ center = inf, width = 0.1, color = [1, 1, 1], emission = 1.0, absorption = 0.0 }]"#,
    )
    .unwrap();
    assert!(inf.warnings().is_empty(), "{:?}", inf.warnings());
}

#[test]
fn layers_narrower_than_the_table_resolves_are_named_with_the_fix() {
    let layer = |w: f64| {
        format!(
            "[transfer]\nscale = \"linear\"\nrange = [0.0, 1.0]\nlayers = [{{ center = 0.5, width = {w}, color = [1, 1, 1], \
             emission = 1.0, absorption = 0.0 }}]"
        )
    };
    // 1e-5 of the range: the default table is capped at 65 536 nodes, 0.66 a width.
    let w = parse(&layer(1e-5)).unwrap().warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].starts_with("transfer.layers[0] (width 0.00001) spans 0.66 table nodes per width (65536 nodes"),
        "{w:?}"
    );
    assert!(w[0].ends_with("set transfer.table_size = 1200001 (12 nodes per width)"), "{w:?}");
    // The table it suggests resolves it; so does the default for wider layers.
    let mut sized = parse(&layer(1e-5)).unwrap();
    sized.table_size = Some(1_200_001);
    assert!(sized.warnings().is_empty());
    assert!(parse(&layer(1e-3)).unwrap().warnings().is_empty());
    // Too narrow for any table: narrow the range.
    let w = parse(&layer(1e-9)).unwrap().warnings();
    assert!(w[0].ends_with("narrow transfer.range (even table_size = 16777216 cannot resolve it)"), "{w:?}");
}
