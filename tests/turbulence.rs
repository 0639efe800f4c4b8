//! `synthetic:turbulence`: the clustering covers every flagged cell, patches
//! are properly nested and never overlap, the hierarchy validates; the
//! dataset is bit-identical across runs and thread counts; renders converge
//! with step density and agree with yt on an emission-only projection of the
//! same cells written as GDF: exactly (to f32 rounding) with `reconstruction
//! = "cells"` against yt's off_axis_projection, to the two vertex rules'
//! difference with trilinear against yt's interpolated projection (python3
//! with yt; fails, never skips, without).

mod common;

use amrcast::amr::turbulence::{self, Turbulence};
use amrcast::amr::{synthetic, BoxIndex, Hierarchy, IndexBox, Selection};
use amrcast::camera::{Camera, Frame, Lens, Planar};
use amrcast::render::{prepare, render, Integrator};
use amrcast::transfer::{TransferFunction, TransferSpec};

const N: i64 = 16;

fn generate(n: i64) -> Hierarchy {
    synthetic::generate(&format!("turbulence:{n}"), &Selection::all()).unwrap()
}

fn covered_cells(index: &BoxIndex, q: &IndexBox) -> u64 {
    index.query(q).iter().map(|&i| index.boxes[i].intersect(q).cells()).sum()
}

#[test]
fn clustering_covers_the_flags_with_properly_nested_patches() {
    let h = generate(N);
    h.validate().unwrap();
    assert_eq!(h.levels.len(), turbulence::LEVELS);
    let t = Turbulence::new(N);
    for l in 0..h.levels.len() - 1 {
        let parents = BoxIndex::new(h.levels[l].boxes.clone());
        let kids: Vec<IndexBox> = h.levels[l + 1].boxes.iter().map(|b| b.coarsen(2)).collect();
        assert!(h.levels[l + 1].boxes.iter().all(|b| b.lo.iter().chain(&b.hi()).all(|v| v % 2 == 0)));
        let kid_index = BoxIndex::new(kids.clone());
        let (mut flagged, mut unallowed) = (0u64, 0u64);
        for b in &h.levels[l].boxes {
            let (f, _) = t.flags(l, b, &parents);
            let hi = b.hi();
            let mut o = 0;
            for i in b.lo[0]..hi[0] {
                for j in b.lo[1]..hi[1] {
                    for k in b.lo[2]..hi[2] {
                        if f.flag[o] {
                            flagged += 1;
                            let cell = IndexBox::new([i, j, k], [1; 3]);
                            assert_eq!(covered_cells(&kid_index, &cell), 1, "level {l} flagged cell {:?}", [i, j, k]);
                        }
                        unallowed += !f.allowed[o] as u64;
                        o += 1;
                    }
                }
            }
        }
        // Proper nesting: every child, grown by NESTING parent cells (within
        // the domain), lies on parent-level boxes.
        let domain = IndexBox::new([0; 3], [N << l; 3]);
        for (n, c) in kids.iter().enumerate() {
            let g = IndexBox::new(c.lo.map(|v| v - turbulence::NESTING), c.dims.map(|d| d + 2 * turbulence::NESTING))
                .intersect(&domain);
            assert_eq!(covered_cells(&parents, &g), g.cells(), "level {} box {n} not properly nested", l + 1);
            // No overlap between children (validate checks it too).
            assert_eq!(covered_cells(&kid_index, c), c.cells(), "level {} box {n} overlaps another", l + 1);
        }
        let kid_cells: u64 = kids.iter().map(|b| b.cells()).sum();
        println!(
            "level {l}: {} boxes; {flagged} flagged cells, {unallowed} outside the nesting region; \
             level {}: {} patches covering {kid_cells} parent cells (efficiency {:.2})",
            h.levels[l].boxes.len(),
            l + 1,
            kids.len(),
            flagged as f64 / kid_cells as f64
        );
        assert!(flagged > 0 && kids.len() >= 8, "level {l}: too few flags or patches");
    }
}

#[test]
fn bit_identical_across_runs_and_thread_counts() {
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    let a = pool(1).install(|| generate(24));
    let b = pool(2).install(|| generate(24));
    let c = pool(2).install(|| generate(24));
    common::assert_same_hierarchy(&a, &b);
    common::assert_same_hierarchy(&b, &c);
    let boxes: usize = a.levels.iter().map(|l| l.boxes.len()).sum();
    println!("turbulence:24: {} cells in {boxes} boxes, identical with 1 and 2 threads", a.total_cells());
    // A smaller N keeps the same large scales (shared octaves), finer N adds detail.
    assert!(a.levels[3].boxes.len() > 100);
}

fn planar(res: usize, forward: [f64; 3], up: [f64; 3], width: f64) -> Camera {
    Camera::new(
        Lens::Planar(Planar { focus: [0.5; 3], frame: Frame::new(forward, up).unwrap(), width: [width, width, 2.0] }),
        [res, res],
    )
}

#[test]
fn renders_converge_with_step_density() {
    let h = generate(N);
    let spec: TransferSpec = toml::from_str(
        "scale = \"log\"\nrange = [-4.0, 4.0]\nlayers = [{ center = 0.5, width = 1.2, color = [1.0, 0.7, 0.4], emission = 4.0, absorption = 2.0 }]",
    )
    .unwrap();
    let vol = prepare(&h, "density", TransferFunction::from_spec(&spec).unwrap()).unwrap();
    let cam = planar(32, [0.6, -0.35, -0.72], [0.0, 1.0, 0.0], 1.6);
    let it = |d: f64| Integrator { step_density: d, min_transmittance: 0.0, ..Default::default() };
    let (reference, _) = render(&vol, &cam, &it(64.0), false).unwrap();
    let err = |d: f64| {
        let (img, _) = render(&vol, &cam, &it(d), false).unwrap();
        img.rgba.iter().zip(&reference.rgba).map(|(p, q)| (p[0] - q[0]).abs() as f64).sum::<f64>()
            / reference.rgba.iter().map(|q| q[0] as f64).sum::<f64>()
    };
    let errs: Vec<f64> = [1.0, 2.0, 4.0, 8.0].iter().map(|&d| err(d)).collect();
    let orders: Vec<f64> = errs.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    println!("relative L1 error at step densities 1, 2, 4, 8: {errs:?}; observed orders {orders:.2?}");
    assert!(errs.windows(2).all(|w| w[1] < w[0]), "error must fall: {errs:?}");
    let mean = orders.iter().sum::<f64>() / orders.len() as f64;
    assert!(mean > 1.5, "expected about second order, got {orders:?}");
    assert!(errs[3] < 1e-3, "step density 8 is off by {:e}", errs[3]);
}

/// The hierarchy as the JSON `tools/yt_render.py make-from` reads.
fn to_json(h: &Hierarchy) -> String {
    let d = h.field("density").unwrap();
    let grids: Vec<serde_json::Value> = h
        .levels
        .iter()
        .enumerate()
        .flat_map(|(l, lv)| {
            lv.boxes.iter().enumerate().map(move |(b, bx)| {
                serde_json::json!({"level": l, "lo": bx.lo, "dims": bx.dims,
                    "density": d.levels[l][b].iter().map(|&v| v as f64).collect::<Vec<_>>()})
            })
        })
        .collect();
    serde_json::json!({"domain_dims": h.domain_dims, "refine_by": 2, "grids": grids}).to_string()
}

#[test]
fn emission_only_projection_agrees_with_yt() {
    let h = generate(N);
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    std::fs::write(p("t.json"), to_json(&h)).unwrap();
    let py = |script: &str, args: &[String]| {
        let script = common::repo().join("tools").join(script);
        let o = std::process::Command::new("python3").arg(&script).args(args).output().unwrap_or_else(|e| {
            panic!(
                "cannot run python3 {} ({e}): this test needs python3 with yt (tools/test installs it)",
                script.display()
            )
        });
        assert!(
            o.status.success(),
            "{} {args:?} failed (needs python3 with yt, numpy, OpenEXR; tools/test installs them):\n{}",
            script.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    };
    py("yt_render.py", &["make-from".into(), p("t.json"), p("t.gdf")]);
    // amrcast reads the GDF yt wrote: both renderers see the same cells.
    let g = amrcast::amr::gdf::read_gdf(std::path::Path::new(&p("t.gdf")), &Selection::all()).unwrap();
    assert_eq!(g.levels, h.levels);
    let res = 128;
    for (view, normal, width) in [("face", [0.0, 0.0, -1.0], 1.0), ("oblique", [0.6, -0.35, -0.72], 1.7)] {
        let scene = |reconstruction: &str, out: &str| {
            format!(
                r#"[volume]
file = "{gdf}"
field = "density"
reconstruction = "{reconstruction}"
[transfer]
scale = "linear"
range = [0.0, 1e4]
mode = "emission-only"
points = [{{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }}, {{ value = 1e4, emission = [1e4, 1e4, 1e4], absorption = 0.0 }}]
[camera.main]
type = "Camera"
lens = "planar"
focus = [0.5, 0.5, 0.5]
normal = [{n0}, {n1}, {n2}]
up = [0.0, 1.0, 0.0]
width = [{width}, {width}, 2.0]
resolution = [{res}, {res}]
[render]
step_density = 2.0
[[output]]
camera = "main"
path = "{out}"
pixel = "float"
"#,
                gdf = p("t.gdf"),
                n0 = normal[0],
                n1 = normal[1],
                n2 = normal[2],
            )
        };
        for (rec, out) in [("trilinear", format!("{view}.exr")), ("cells", format!("{view}_cells.exr"))] {
            std::fs::write(p(&format!("{view}_{rec}.toml")), scene(rec, &out)).unwrap();
            let o = common::amrcast(&["render", &p(&format!("{view}_{rec}.toml")), "--quiet"]);
            assert!(o.status.success(), "{}", common::stderr(&o));
        }
        // yt's plane-parallel width spans the first to the last ray.
        let yt_width = width * (res - 1) as f64 / res as f64;
        let mut cam: Vec<String> = vec!["--normal".into()];
        cam.extend(normal.iter().map(|v| v.to_string()));
        for (k, v) in [("--width", yt_width.to_string()), ("--depth", "2".into()), ("--res", res.to_string())] {
            cam.push(k.into());
            cam.push(v);
        }
        let mut args: Vec<String> = vec!["iproject".into(), p("t.gdf"), p(&format!("yt_{view}"))];
        args.extend(cam.iter().cloned());
        args.extend(["--samples", "1", "--threads", "1", "--repeat", "1"].map(String::from));
        py("yt_render.py", &args);
        // yt's own projection (off_axis_projection: the cell-constant field
        // integrated exactly, cell by cell) against amrcast's cell-constant
        // reconstruction: the same model, so they agree to rounding.
        let mut exact: Vec<String> = vec!["project".into(), p("t.gdf"), p(&format!("yt_{view}_exact.npy"))];
        exact.extend(cam.iter().cloned());
        exact.extend(["--threads", "1", "--repeat", "1"].map(String::from));
        py("yt_render.py", &exact);
        // An image against yt's, in the layout the comparison finds best
        // (which must be amrcast's own: no flip, no transpose).
        let compare = |ours: String, yts: String, what: &str| -> serde_json::Value {
            let cmp = py("compare_images.py", &[p(&ours), p(&yts), "--orient".into(), "--json".into()]);
            let r: serde_json::Value = serde_json::from_str(&cmp).unwrap();
            println!("{view}: amrcast vs {what}: {r}");
            let orients = r["orient_l1_rel"].as_object().unwrap();
            let best = orients.iter().min_by(|a, b| a.1.as_f64().unwrap().total_cmp(&b.1.as_f64().unwrap())).unwrap();
            assert_eq!(best.0, "identity", "{r}");
            r
        };
        let r = compare(
            format!("{view}_cells.exr"),
            format!("yt_{view}_exact.npy"),
            "yt off_axis_projection (reconstruction = cells)",
        );
        let l1 = r["l1_rel"].as_f64().unwrap();
        assert!(l1 <= 1e-6, "{view}: cell-constant relative L1 {l1:e} > 1e-6 ({r})");
        let r = compare(format!("{view}.exr"), format!("yt_{view}.s1.npy"), "yt interpolated projection");
        // Not 1e-3: the data are rough at the cell scale on purpose (cell
        // averages of a field with waves down to 8 finest cells, so ~1 root
        // cell), and there the two reconstructions differ by O(h² f'') at every
        // grid and domain face: yt extrapolates each grid's vertices from
        // inside the grid (1.5 f0 - 0.5 f1), amrcast averages across faces and
        // takes the coarse reconstruction on coarse-fine boundaries. Measured:
        // 2.6e-2 face-on, 2.7e-2 oblique (N = 16, 128²); see docs/inputs.md.
        let l1 = r["l1_rel"].as_f64().unwrap();
        assert!(l1 <= 4e-2, "{view}: relative L1 {l1:e} > 4e-2 ({r})");
        let mean = r["mean_ratio"].as_f64().unwrap();
        assert!((mean - 1.0).abs() < 0.03, "{view}: mean ratio {mean} ({r})");
    }
}
