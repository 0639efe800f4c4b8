//! Distributed renders under `mpirun` (feature `mpi`; docs/mpi.md): every
//! decomposition at 1, 2 and 4 ranks equals the serial render, repeats bit
//! for bit, writes only the frames (from rank 0), and a failing rank ends
//! the job quickly. mpirun must be on PATH (tools/test installs OpenMPI);
//! without it these tests fail, they never skip.
#![cfg(feature = "mpi")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use amrcast::output::read_exr_rgba;
use common::*;

const SCENE: &str = r#"[volume]
file = "g.vdb"
field = "density"
[transfer]
scale = "log"
range = [-3.5, 3.5]
layers = [{ center = -2.0, width = 1.0, color = [0.3, 0.4, 1.0], emission = 0.5, absorption = 0.3 },
          { center = 0.0, width = 0.5, color = [1.0, 0.6, 0.3], emission = 3.0, absorption = 2.0 },
          { center = 2.0, width = 0.4, color = [0.6, 0.8, 1.0], emission = 10.0, absorption = 3.0 }]
[camera.flat]
type = "Camera"
lens = "planar"
position = [0.2, 0.9, 2.0]
focus = [0.5, 0.5, 0.5]
width = [1.2, 1.2, 3.0]
resolution = [48, 40]
[camera.eye]
type = "Camera"
lens = "perspective"
position = [0.55, 0.45, 0.62]
focus = [0.5, 0.6, 0.0]
resolution = [40, 32]
# Ranks trace their parts from a clear start; without early termination the
# distributed image is the serial one up to rounding.
[render]
min_transmittance = 0.0
[[output]]
camera = "flat"
path = "out/flat.exr"
pixel = "float"
compression = "none"
normalization = "none"
[[output]]
camera = "eye"
path = "out/eye.exr"
pixel = "float"
compression = "none"
normalization = "none"
"#;

const IMAGES: [&str; 2] = ["flat.exr", "eye.exr"];

/// A temp dir with `g.vdb` (synthetic:gauss:24) and `s.toml`.
fn setup() -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let vdb = d.path().join("g.vdb");
    let o = amrcast(&["convert", "synthetic:gauss:24", "-o", vdb.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let scene = d.path().join("s.toml");
    std::fs::write(&scene, SCENE).unwrap();
    (d, scene)
}

/// `mpirun -np N amrcast ARGS` on loopback, as root if need be.
fn mpirun(np: usize, env: &[(&str, &str)], args: &[&str]) -> Output {
    mpirun_within(np, env, args, Duration::from_secs(600)).expect("mpirun still running after 10 minutes")
}

/// [`mpirun`], killed and `None` if it has not ended within `limit`.
fn mpirun_within(np: usize, env: &[(&str, &str)], args: &[&str], limit: Duration) -> Option<Output> {
    let mut c = Command::new("mpirun");
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    c.args(["--oversubscribe", "--mca", "btl", "self,vader", "--mca", "oob_tcp_if_include", "lo"]);
    c.args(["-np", &np.to_string()]);
    for (k, v) in env {
        c.env(k, v).args(["-x", k]);
    }
    c.arg(env!("CARGO_BIN_EXE_amrcast")).args(args);
    c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let mut child = c.spawn().unwrap_or_else(|e| panic!("cannot run mpirun ({e}): install OpenMPI (tools/test does)"));
    // Drain the pipes while waiting, so a chatty job cannot block on them.
    let drain = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            v
        })
    };
    let out = drain(Box::new(child.stdout.take().unwrap()));
    let err = drain(Box::new(child.stderr.take().unwrap()));
    let t = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break Some(st);
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (stdout, stderr) = (out.join().unwrap(), err.join().unwrap());
    status.map(|status| Output { status, stdout, stderr })
}

/// Renders the scene (serially, or under mpirun with `mpi_args`) and moves
/// its output to `dir/NAME`; returns that directory.
fn render_to(scene: &Path, name: &str, np: Option<usize>, mpi_args: &[&str]) -> PathBuf {
    let s = scene.to_str().unwrap();
    let o = match np {
        None => amrcast(&["render", s, "--quiet", "--force"]),
        Some(n) => {
            let mut args = vec!["render", s, "--quiet", "--force"];
            args.extend_from_slice(mpi_args);
            mpirun(n, &[], &args)
        }
    };
    assert!(o.status.success(), "{name}: {}\n{}", stderr(&o), String::from_utf8_lossy(&o.stdout));
    let root = scene.parent().unwrap();
    let dest = root.join(name);
    std::fs::rename(root.join("out"), &dest).unwrap();
    dest
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// Largest relative difference of two images' RGBA values.
fn worst_relative(a: &Path, b: &Path) -> f64 {
    let (ia, ib) = (read_exr_rgba(a).unwrap(), read_exr_rgba(b).unwrap());
    assert_eq!((ia.width, ia.height), (ib.width, ib.height));
    let mut worst = 0.0f64;
    for (pa, pb) in ia.rgba.iter().zip(&ib.rgba) {
        for c in 0..4 {
            let (x, y) = (pa[c] as f64, pb[c] as f64);
            let scale = x.abs().max(y.abs());
            if scale > 0.0 {
                worst = worst.max((x - y).abs() / scale);
            }
        }
    }
    worst
}

#[test]
fn every_decomposition_equals_the_serial_render_and_repeats_bit_for_bit() {
    let (_d, scene) = setup();
    let serial = render_to(&scene, "serial", None, &[]);
    // The serial image is not trivial: most pixels see the volume, and
    // some through real absorption (so the compositing order matters).
    let img = read_exr_rgba(&serial.join("flat.exr")).unwrap();
    let lit = img.rgba.iter().filter(|p| p[0] > 1e-3).count();
    assert!(lit > img.rgba.len() / 2, "{lit} of {} pixels lit", img.rgba.len());
    assert!(img.rgba.iter().any(|p| p[3] > 0.3), "some pixels are well absorbed");

    let cases: [(&str, &[&str]); 4] = [
        ("chunks-tree", &["--mpi-decomposition", "chunks"]),
        ("chunks-swap", &["--mpi-decomposition", "chunks", "--mpi-composite", "swap"]),
        ("subtrees-tree", &["--mpi-decomposition", "subtrees"]),
        ("subtrees-swap", &["--mpi-decomposition", "subtrees", "--mpi-composite", "swap"]),
    ];
    for (name, args) in cases {
        for np in [1, 2, 4] {
            let a = render_to(&scene, &format!("{name}-{np}-a"), Some(np), args);
            let b = render_to(&scene, &format!("{name}-{np}-b"), Some(np), args);
            // Rank 0 writes exactly the serial run's files, nothing else
            // (no temporaries, no per-rank files).
            assert_eq!(files(&a), files(&serial), "{name} np={np}");
            for f in IMAGES {
                let w = worst_relative(&a.join(f), &serial.join(f));
                eprintln!("{name} np={np} {f}: largest relative difference from serial {w:.2e}");
                assert!(w <= 1e-6, "{name} np={np} {f}: {w:e} from the serial render");
                assert_eq!(
                    read_exr_rgba(&a.join(f)).unwrap().rgba,
                    read_exr_rgba(&b.join(f)).unwrap().rgba,
                    "{name} np={np} {f}: two runs differ"
                );
            }
        }
    }
}

#[test]
fn adaptive_pixels_go_round_by_round_and_give_the_serial_frame() {
    // Frames 2048 pixels wide use adaptive pixels (docs/rendering.md): the
    // ranks composite each round and rank 0 decides the next.
    let (_d, scene) = setup();
    let wide = SCENE
        .replace("resolution = [48, 40]", "resolution = [2048, 24]")
        .replace("width = [1.2, 1.2, 3.0]", "width = [1.2, 0.0140625, 3.0]");
    std::fs::write(&scene, &wide).unwrap();
    let serial = render_to(&scene, "serial", None, &[]);
    std::fs::write(&scene, wide.replace("min_transmittance = 0.0", "min_transmittance = 0.0\npixel_tolerance = 0.0"))
        .unwrap();
    let full = render_to(&scene, "full", None, &[]);
    let f = "flat.exr";
    assert!(
        read_exr_rgba(&serial.join(f)).unwrap().rgba != read_exr_rgba(&full.join(f)).unwrap().rgba,
        "the wide frame is interpolated somewhere"
    );
    std::fs::write(&scene, &wide).unwrap();
    for (name, args) in
        [("subtrees", ["--mpi-decomposition", "subtrees"]), ("chunks", ["--mpi-decomposition", "chunks"])]
    {
        let a = render_to(&scene, &format!("{name}-2"), Some(2), &args);
        let w = worst_relative(&a.join(f), &serial.join(f));
        eprintln!("{name} np=2 {f}: largest relative difference from serial {w:.2e}");
        assert!(w <= 1e-6, "{name} np=2: {w:e} from the serial render");
    }
}

#[test]
fn frames_decomposition_renders_each_frame_once_like_the_serial_run() {
    let (d, scene) = setup();
    let serial = render_to(&scene, "serial", None, &[]);
    // Rank 0 of 2 renders (and reports) the first job only.
    let o = mpirun(2, &[], &["render", scene.to_str().unwrap(), "--mpi-decomposition", "frames"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("wrote ") && err.contains("flat.exr") && !err.contains("eye.exr"), "{err}");
    assert!(d.path().join("out/eye.exr").is_file(), "rank 1 wrote its frame");
    std::fs::remove_dir_all(d.path().join("out")).unwrap();
    for np in [1, 2, 4] {
        // Two frame jobs over up to four ranks: some ranks have none.
        let a = render_to(&scene, &format!("frames-{np}"), Some(np), &["--mpi-decomposition", "frames"]);
        assert_eq!(files(&a), files(&serial), "np={np}");
        for f in IMAGES {
            // The serial renderer on each rank: the very same bits.
            assert_eq!(
                read_exr_rgba(&a.join(f)).unwrap().rgba,
                read_exr_rgba(&serial.join(f)).unwrap().rgba,
                "np={np} {f}"
            );
        }
    }
}

#[test]
fn sequence_normalisation_prepass_runs_distributed() {
    let (_d, scene) = setup();
    std::fs::write(&scene, SCENE.replace(r#"normalization = "none""#, r#"normalization = "sequence""#)).unwrap();
    let serial = render_to(&scene, "serial", None, &[]);
    let mpi = render_to(&scene, "mpi", Some(3), &["--mpi-decomposition", "chunks", "--mpi-composite", "swap"]);
    assert_eq!(files(&mpi), files(&serial));
    for name in ["flat", "eye"] {
        let side = |dir: &Path| -> f64 {
            let text = std::fs::read_to_string(dir.join(format!("{name}.normalization.json"))).unwrap();
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            v["frames"]["1"]["scale"].as_f64().unwrap()
        };
        let (a, b) = (side(&serial), side(&mpi));
        assert!(a != 1.0 && (a - b).abs() <= 1e-6 * a, "{name}: scale {b} vs serial {a}");
        let w = worst_relative(&mpi.join(format!("{name}.exr")), &serial.join(format!("{name}.exr")));
        assert!(w <= 1e-6, "{name}: {w:e}");
    }
}

#[test]
fn ranks_keep_to_a_memory_budget_with_the_same_image() {
    let (_d, scene) = setup();
    let serial = render_to(&scene, "serial", None, &[]);
    for d in ["chunks", "subtrees"] {
        // 200 KiB per rank: each rank builds its part in several batches.
        let mpi = render_to(&scene, d, Some(3), &["--mpi-decomposition", d, "--memory", "200K"]);
        for f in IMAGES {
            let w = worst_relative(&mpi.join(f), &serial.join(f));
            assert!(w <= 1e-6, "{d} {f}: {w:e}");
        }
    }
}

#[test]
fn resume_is_decided_once_for_all_ranks() {
    let (d, scene) = setup();
    let s = scene.to_str().unwrap();
    let args = ["render", s, "--mpi-decomposition", "chunks"];
    let o = mpirun(3, &[], &args);
    assert!(o.status.success(), "{}", stderr(&o));
    let first = std::fs::metadata(d.path().join("out/flat.exr")).unwrap().modified().unwrap();
    // A second run finds every frame complete and renders nothing.
    let o = mpirun(3, &[], &args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("already complete"), "{}", stderr(&o));
    assert_eq!(std::fs::metadata(d.path().join("out/flat.exr")).unwrap().modified().unwrap(), first);
}

/// Runs a job in which rank `rank` of `np` fails as `how` asks; returns its
/// output and how long it took.
fn failing_job(np: usize, rank: usize, how: &str, decomposition: &str) -> (Output, Duration) {
    let (_d, scene) = setup();
    let hook = format!("{rank}:{how}");
    let args = ["render", scene.to_str().unwrap(), "--quiet", "--mpi-decomposition", decomposition];
    // OpenMPI's launcher has been seen to hang now and then with every rank
    // of such a job already gone (zombies; mpirun busy with the other
    // tests' jobs): that is the launcher's, not the job's, so a launch that
    // has not ended in a minute is retried once, and the retry is judged.
    let attempt = || {
        let t = Instant::now();
        mpirun_within(np, &[("AMRCAST_TEST_FAIL_RANK", &hook)], &args, Duration::from_secs(60))
            .map(|o| (o, t.elapsed()))
    };
    let (o, took) = attempt()
        .or_else(|| {
            eprintln!("{decomposition}: mpirun did not end within a minute; retrying once");
            attempt()
        })
        .expect("mpirun hung twice");
    assert!(!scene.parent().unwrap().join("out/flat.exr").exists() || decomposition == "frames");
    (o, took)
}

#[test]
fn a_failing_rank_ends_the_job_quickly_naming_the_rank() {
    for (decomposition, rank) in [("chunks", 2), ("subtrees", 1), ("frames", 1)] {
        let (o, took) = failing_job(4, rank, "error", decomposition);
        let err = stderr(&o);
        eprintln!("{decomposition}: rank {rank} failing: job ended in {:.2} s", took.as_secs_f64());
        assert!(!o.status.success(), "{decomposition}: the job succeeded:\n{err}");
        assert!(err.contains(&format!("amrcast: rank {rank} of 4: cannot read")), "{decomposition}:\n{err}");
        assert!(took < Duration::from_secs(20), "{decomposition}: the job took {took:?}");
    }
}

#[test]
fn a_panicking_rank_aborts_the_job() {
    let (o, took) = failing_job(3, 1, "panic", "chunks");
    let err = stderr(&o);
    eprintln!("rank 1 panicking: job ended in {:.2} s", took.as_secs_f64());
    assert!(!o.status.success(), "the job succeeded:\n{err}");
    assert!(err.contains("amrcast: rank 1 of 3 panicked"), "{err}");
    assert!(took < Duration::from_secs(20), "the job took {took:?}");
}

/// Every rank reads the scene, but a warning about it is printed once (by
/// rank 0), not once per rank; errors still come from the rank that has
/// them (the tests above).
#[test]
fn scene_warnings_come_once_from_the_job() {
    let (d, scene) = setup();
    // A layer 11 widths above the range: valid, but it renders next to nothing.
    let text = SCENE.replace(
        "emission = 10.0, absorption = 3.0 }]",
        "emission = 10.0, absorption = 3.0 },\n          { center = 9.0, width = 0.5, color = [1.0, 1.0, 1.0], emission = 1.0, absorption = 0.0 }]",
    );
    std::fs::write(&scene, text).unwrap();
    for decomposition in ["chunks", "frames"] {
        let o = mpirun(
            3,
            &[],
            &["render", scene.to_str().unwrap(), "--quiet", "--force", "--mpi-decomposition", decomposition],
        );
        let err = stderr(&o);
        assert!(o.status.success(), "{decomposition}: {err}");
        let warned = err.matches("amrcast: warning: ").count();
        assert_eq!(warned, 1, "{decomposition}: one warning, not one per rank:\n{err}");
        assert!(err.contains("layers[3]") && err.contains("renders next to nothing"), "{decomposition}:\n{err}");
    }
    drop(d);
}

/// `--render-settings` picks a USD stage's RenderSettings prim under
/// mpirun as it does serially: a second prim that renders only the
/// perspective product writes only that file, with the serial render's
/// pixels.
#[test]
fn a_distributed_stage_render_takes_the_render_settings_asked_for() {
    let (d, scene) = setup();
    let stage = d.path().join("shot.usda");
    export_with_alt_settings(&scene, &stage, "/World/Cameras/eye", [40, 32], "output2");
    let s = stage.to_str().unwrap();
    let serial = amrcast(&["render", s, "--render-settings", "/Render/Alt", "--quiet", "--force"]);
    assert!(serial.status.success(), "{}", stderr(&serial));
    std::fs::rename(d.path().join("out"), d.path().join("serial")).unwrap();
    let args = ["render", s, "--render-settings", "/Render/Alt", "--quiet", "--mpi-decomposition", "chunks"];
    let o = mpirun(2, &[], &args);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = d.path().join("out");
    let written: Vec<String> = files(&out).into_iter().filter(|f| f.ends_with(".exr")).collect();
    assert_eq!(written, ["eye.exr"], "only /Render/Alt's product");
    let worst = worst_relative(&out.join("eye.exr"), &d.path().join("serial/eye.exr"));
    assert!(worst < 1e-5, "distributed vs serial: {worst:.2e}");
}

/// `chunks` needs one visibility order per view, which an ODS eye lacks:
/// the job says so and names the decompositions that render it (the
/// message was about --memory, from the batched passes); `subtrees` does.
#[test]
fn ods_eyes_under_chunks_say_to_use_subtrees_or_frames() {
    let (d, scene) = setup();
    let text = SCENE.replace("lens = \"perspective\"", "lens = \"equirect\"").replace(
        "[[output]]\ncamera = \"eye\"",
        "[camera.pair]\ntype = \"StereoPair\"\ncamera = \"eye\"\n[[output]]\ncamera = \"pair\"",
    );
    std::fs::write(&scene, text).unwrap();
    let s = scene.to_str().unwrap();
    let o = mpirun(2, &[], &["render", s, "--quiet", "--mpi-decomposition", "chunks"]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("output 2 (camera \"pair\")"), "{e}");
    assert!(
        e.contains("--mpi-decomposition chunks cuts each view's bricks")
            && e.contains("(ODS) eye has none")
            && e.contains("use --mpi-decomposition subtrees or frames")
            && !e.contains("--memory"),
        "{e}"
    );
    let o = mpirun(2, &[], &["render", s, "--quiet", "--mpi-decomposition", "subtrees"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(d.path().join("out/eye.exr").is_file());
}
