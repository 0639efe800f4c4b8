//! Render-farm runs of one scene: what a resumed run keeps (frames of the
//! same scene, whole files), its sidecars, job-array shards and where
//! frames are written.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

/// A three-frame mono shot of the Gaussian, 16 x 12 pixels, into `out/`.
fn shot(extra: &str) -> String {
    gauss_scene(&format!(
        r#"[camera.main]
type = "Camera"
lens = "perspective"
position = [0.5, 0.5, 2.0]
focus = [0.5, 0.5, 0.5]
resolution = [16, 12]
[[output]]
camera = "main"
path = "out/f.####.exr"
frames = "1-3"
{extra}"#
    ))
}

fn write(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("shot.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn render(scene: &Path, args: &[&str]) -> (bool, String) {
    let mut all = vec!["render", scene.to_str().unwrap()];
    all.extend_from_slice(args);
    let o = amrcast(&all);
    (o.status.success(), stderr(&o))
}

fn header_string(p: &Path, key: &str) -> String {
    let meta = exr::meta::MetaData::read_from_file(p, false).unwrap();
    match meta.headers[0].own_attributes.other.get(&exr::meta::attribute::Text::from(key)) {
        Some(exr::meta::attribute::AttributeValue::Text(t)) => t.to_string(),
        other => panic!("{key}: {other:?}"),
    }
}

/// Frames of another version of the scene are rendered again, each output
/// saying so in one line; frames of this version are kept whatever the
/// job's `--frames` and `--shard`; an edit that makes a camera impossible
/// fails instead of finding every frame complete.
#[test]
fn a_resumed_run_renders_again_the_frames_of_an_edited_scene() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), &shot(""));
    let (ok, e) = render(&scene, &["--quiet", "--shard", "0/2"]);
    assert!(ok, "{e}");
    let (ok, e) = render(&scene, &["--quiet", "--frames", "2-3"]);
    assert!(ok, "{e}");
    let f1 = d.path().join("out/f.0001.exr");
    let first = header_string(&f1, "amrcast.scene_hash");
    // Every job of the farm recorded the same hash: nothing renders again.
    let (ok, e) = render(&scene, &[]);
    assert!(ok && e.contains("all 3 frames are already complete"), "{e}");
    assert_eq!(header_string(&d.path().join("out/f.0002.exr"), "amrcast.scene_hash"), first);

    // The transfer function edited: every frame is another version's.
    write(d.path(), &shot("").replace("emission = 1.0", "emission = 2.0"));
    let (ok, e) = render(&scene, &[]);
    assert!(ok, "{e}");
    let now = header_string(&f1, "amrcast.scene_hash");
    assert_ne!(now, first);
    let line = format!(
        "frames 1-3 of output 1 were rendered from another version of the scene (scene_hash {first}, now {now}): \
         rendering them again"
    );
    assert!(e.lines().filter(|l| l.contains("another version")).count() == 1 && e.contains(&line), "{e}");
    assert!(e.contains("rendered 3 frames"), "{e}");

    // One frame of another version, with --frames: only it, in the singular.
    let (ok, e) = render(&scene, &["--frames", "2", "--force", "--quiet"]);
    assert!(ok, "{e}");
    let text = std::fs::read_to_string(&scene).unwrap();
    write(d.path(), &text.replace("[16, 12]", "[16, 12]\n# a comment is an edit"));
    let (ok, e) = render(&scene, &["--frames", "2"]);
    assert!(ok && e.contains("frame 2 of output 1 was rendered from another version"), "{e}");
    assert!(e.contains("rendering it again"), "{e}");

    // An impossible camera: the run fails, naming it, and keeps the frames.
    write(d.path(), &text.replace("position = [0.5, 0.5, 2.0]", "position = [0.5, 0.5, 0.5]"));
    let (ok, e) = render(&scene, &["--quiet"]);
    assert!(!ok && e.contains("[camera.main] at frame 1") && e.contains("same point"), "{e}");
    assert!(f1.is_file());
}

/// A frame file cut short (a copy or transfer that stopped) is not
/// complete: its header reads, but a chunk of its offset table ends past
/// the end of the file. It is rendered again.
#[test]
fn a_truncated_frame_is_rendered_again() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), &shot(""));
    let (ok, e) = render(&scene, &["--quiet"]);
    assert!(ok, "{e}");
    let f2 = d.path().join("out/f.0002.exr");
    let whole = std::fs::read(&f2).unwrap();
    let f3 = d.path().join("out/f.0003.exr");
    let len3 = std::fs::metadata(&f3).unwrap().len();
    // Frame 2 loses its last byte, frame 3 half its pixels.
    std::fs::File::options().write(true).open(&f2).unwrap().set_len(whole.len() as u64 - 1).unwrap();
    std::fs::File::options().write(true).open(&f3).unwrap().set_len(len3 / 2 + 400).unwrap();
    assert!(exr::meta::MetaData::read_from_file(&f2, false).is_ok(), "the header still reads");
    let (ok, e) = render(&scene, &[]);
    assert!(ok, "{e}");
    assert!(
        e.contains("frames 2-3 of output 1 were cut short (")
            && e.contains("f.0002.exr: chunk ")
            && e.contains("ends past the file's"),
        "{e}"
    );
    assert!(e.contains("rendered 2 frames") && e.contains("(1 already complete, skipped)"), "{e}");
    assert_eq!(std::fs::read(&f2).unwrap(), whole, "frame 2 whole again");
    assert!(amrcast::output::read_exr_rgba(&f3).is_ok());
    // Stereo (multi-view) frames too.
    let stereo = shot("").replace(
        "[[output]]\ncamera = \"main\"",
        "[camera.eyes]\ntype = \"StereoPair\"\ncamera = \"main\"\n[[output]]\ncamera = \"eyes\"",
    );
    write(d.path(), &stereo);
    let (ok, e) = render(&scene, &["--quiet"]);
    assert!(ok, "{e}");
    let len = std::fs::metadata(&f2).unwrap().len();
    std::fs::File::options().write(true).open(&f2).unwrap().set_len(len - 3).unwrap();
    let (ok, e) = render(&scene, &[]);
    assert!(ok && e.contains("frame 2 of output 1 was cut short") && e.contains("wrote "), "{e}");
    let o = Command::new(env!("CARGO_BIN_EXE_amrcast")).args(["render", scene.to_str().unwrap()]).output().unwrap();
    assert!(stderr(&o).contains("all 3 frames are already complete"), "{}", stderr(&o));
}

/// Jobs of one USD stage record one scene hash, whichever directory they
/// start in and however they name the stage (the scene read from a stage
/// opens with a comment naming it by the path given).
#[test]
fn a_stage_records_one_scene_hash_however_it_is_named() {
    let d = tempfile::tempdir().unwrap();
    let vdb = d.path().join("data.vdb");
    let o = amrcast(&["convert", "synthetic:gauss:8", "-o", vdb.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let scene = write(d.path(), &shot("").replace("synthetic:gauss:8", "data.vdb"));
    let stage = d.path().join("stage.usda");
    let o = amrcast(&["export-usd", scene.to_str().unwrap(), "-o", stage.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let job = |dir: &Path, name: &str, shard: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_amrcast"))
            .current_dir(dir)
            .args(["render", name, "--shard", shard, "--quiet"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    };
    job(d.path(), "stage.usda", "0/2");
    job(d.path().parent().unwrap(), stage.to_str().unwrap(), "1/2");
    let out = d.path().join("out");
    let hash = |f: &str| header_string(&out.join(f), "amrcast.scene_hash");
    assert_eq!(hash("f.0001.exr"), hash("f.0002.exr"));
    let (ok, e) = render(&stage, &[]);
    assert!(ok && e.contains("all 3 frames are already complete"), "{e}");
}

fn header_number(p: &Path, key: &str) -> f64 {
    let meta = exr::meta::MetaData::read_from_file(p, false).unwrap();
    match meta.headers[0].own_attributes.other.get(&exr::meta::attribute::Text::from(key)) {
        Some(exr::meta::attribute::AttributeValue::F64(v)) => *v,
        other => panic!("{key}: {other:?}"),
    }
}

/// Each frame's entry in `side` (scale, reference) against its header's.
fn assert_sidecar_is_headers(side: &Path, frames: &[&Path]) {
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(side).unwrap()).unwrap();
    for f in frames {
        let n = amrcast::scene::naming::frame_number(f).unwrap().to_string();
        let e = &json["frames"][&n];
        assert_eq!(e["scale"].as_f64(), Some(header_number(f, "amrcast.normalization.scale")), "frame {n}: {json}");
        assert_eq!(e["reference"].as_f64(), Some(header_number(f, "amrcast.stats.reference")), "frame {n}");
    }
}

/// The sidecar entries of the frames a run keeps are what their headers
/// record, also when the run's new pre-pass (other data) rewrites the
/// sidecar; a sidecar lost is rebuilt by a run that renders nothing.
#[test]
fn the_sidecar_entries_of_kept_frames_are_their_headers() {
    let d = tempfile::tempdir().unwrap();
    let vdb = d.path().join("data.vdb");
    let convert = |spec: &str| {
        let o = amrcast(&["convert", spec, "-o", vdb.to_str().unwrap(), "--quiet"]);
        assert!(o.status.success(), "{}", stderr(&o));
    };
    convert("synthetic:gauss:8");
    let text = shot("normalization = \"sequence\"\n").replace("synthetic:gauss:8", "data.vdb");
    let scene = write(d.path(), &text);
    let (ok, e) = render(&scene, &["--frames", "1-2", "--quiet"]);
    assert!(ok, "{e}");
    let side = d.path().join("out/f.normalization.json");
    let before = std::fs::read_to_string(&side).unwrap();
    // Other data: the next run renders the pre-pass again, with other scales.
    convert("synthetic:gauss:16");
    let (ok, e) = render(&scene, &[]);
    assert!(ok && e.contains("a pre-pass renders all 3 frames"), "{e}");
    assert_ne!(std::fs::read_to_string(&side).unwrap(), before, "frame 3's entry is the new pre-pass's");
    let frames: Vec<PathBuf> = (1..=3).map(|f| d.path().join(format!("out/f.{f:04}.exr"))).collect();
    let frames: Vec<&Path> = frames.iter().map(|p| p.as_path()).collect();
    assert_sidecar_is_headers(&side, &frames);
    // Lost: every frame is complete, and the run puts the sidecar back.
    std::fs::remove_file(&side).unwrap();
    let (ok, e) = render(&scene, &[]);
    assert!(ok && e.contains("all 3 frames are already complete"), "{e}");
    assert_sidecar_is_headers(&side, &frames);
    // As for frame normalisation, whose entries a run adds frame by frame.
    let scene = write(d.path(), &text.replace("\"sequence\"", "\"frame\""));
    let (ok, e) = render(&scene, &["--quiet"]);
    assert!(ok, "{e}");
    std::fs::remove_file(&side).unwrap();
    let (ok, e) = render(&scene, &["--frames", "2-3"]);
    assert!(ok && e.contains("all 2 frames are already complete"), "{e}");
    assert_sidecar_is_headers(&side, &frames[1..]);
}

/// A job array with a step (`--array=0-4:2`: ids 0, 2, 4; SLURM sets
/// SLURM_ARRAY_TASK_STEP=2, COUNT=3) splits the frames over its three
/// tasks; variables that make no shard name themselves and `--shard`.
#[test]
fn job_arrays_with_a_step_take_one_shard_each() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), &shot("").replace("frames = \"1-3\"", "frames = \"1-6\""));
    let task = |id: &str| {
        Command::new(env!("CARGO_BIN_EXE_amrcast"))
            .args(["render", scene.to_str().unwrap(), "--quiet"])
            .env("SLURM_ARRAY_TASK_ID", id)
            .env("SLURM_ARRAY_TASK_COUNT", "3")
            .env("SLURM_ARRAY_TASK_MIN", "0")
            .env("SLURM_ARRAY_TASK_STEP", "2")
            .output()
            .unwrap()
    };
    let o = task("4");
    assert!(o.status.success(), "{}", stderr(&o));
    let mut names: Vec<String> = std::fs::read_dir(d.path().join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.retain(|n| n.ends_with(".exr"));
    names.sort();
    assert_eq!(names, ["f.0003.exr", "f.0006.exr"], "task 2 of 3");
    for (id, want) in [("3", "not the first id plus a whole number of steps"), ("6", "task 3 (the id's steps")] {
        let o = task(id);
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains(want) && e.contains("--shard I/N"), "{e}");
        assert!(
            e.contains(&format!("SLURM_ARRAY_TASK_ID={id}, SLURM_ARRAY_TASK_MIN=0, SLURM_ARRAY_TASK_STEP=2")),
            "{e}"
        );
    }
}

/// The frame number is the last run of `#` in the file name: a `#` in a
/// directory name stays; a path whose `#` are only in directories, or in
/// several runs of the file name, is refused when the scene is read.
#[test]
fn hashes_in_directory_names_stay_as_they_are() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), &shot("normalization = \"frame\"\n").replace("out/f.####.exr", "out/v##/f.####.exr"));
    let (ok, e) = render(&scene, &["--quiet"]);
    assert!(ok, "{e}");
    let mut names: Vec<String> = std::fs::read_dir(d.path().join("out/v##"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["f.0001.exr", "f.0002.exr", "f.0003.exr", "f.normalization.json"]);
    for (path, want) in [
        ("out/v##/f.exr", "its # are in a directory name only"),
        ("out/f_##_####.exr", "2 runs of # in the file name \"f_##_####.exr\""),
    ] {
        let text = shot("").replace("out/f.####.exr", path).replace("frames = \"1-3\"", "frames = \"1\"");
        let e = format!("{:#}", amrcast::scene::Scene::parse(&text, Path::new("shot.toml")).unwrap_err());
        assert!(e.contains("shot.toml: line 16, column 8: output 1: path = ") && e.contains(want), "{e}");
    }
}

/// Frame numbers beyond the 32-bit `amrcast.frame` attribute are refused
/// when the scene is read, at the key that gives them (they wrapped to
/// negative frame numbers in the headers).
#[test]
fn frames_beyond_32_bits_are_refused_at_their_key() {
    let big = shot("").replace("frames = \"1-3\"", "frames = \"2147483646-2147483648\"");
    let e = format!("{:#}", amrcast::scene::Scene::parse(&big, Path::new("shot.toml")).unwrap_err());
    assert!(
        e.contains(
            "shot.toml: line 17, column 10: output 1: frames = \"2147483646-2147483648\": frame 2147483648 is beyond"
        ) && e.contains("32-bit"),
        "{e}"
    );
    let low = shot("").replace("frames = \"1-3\"", "frames = \"-2147483649\"");
    let e = format!("{:#}", amrcast::scene::Scene::parse(&low, Path::new("shot.toml")).unwrap_err());
    assert!(e.contains("frame -2147483649 is beyond"), "{e}");
    let keys = shot("").replace("frames = \"1-3\"\n", "")
        + "[path.p]\ncamera = \"main\"\nkeys = [{ frame = 1, position = [0.5, 0.5, 2.0] }, { frame = 3e9, position = [0.5, 0.5, 1.0] }]\n";
    let e = format!("{:#}", amrcast::scene::Scene::parse(&keys, Path::new("shot.toml")).unwrap_err());
    assert!(e.contains("[path.p]: keys[1].frame = 3000000000 is beyond"), "{e}");
    // The largest frame is fine, and so is its header.
    let top = shot("").replace("frames = \"1-3\"", "frames = \"2147483647\"");
    let d = tempfile::tempdir().unwrap();
    let (ok, e) = render(&write(d.path(), &top), &["--quiet"]);
    assert!(ok, "{e}");
    assert!(d.path().join("out/f.2147483647.exr").is_file());
}

/// A run first makes its output directories and writes a file there, so
/// an unwritable target fails at once, naming it, not after the volume
/// is read and the sequence's pre-pass rendered (tests/faults.rs: a
/// read-only file system).
#[test]
fn an_unwritable_target_fails_before_the_prepass() {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir(d.path().join("out")).unwrap();
    std::fs::write(d.path().join("out/v1"), b"a file where the directory goes").unwrap();
    let text = shot("normalization = \"sequence\"\n").replace("out/f.####.exr", "out/v1/f.####.exr");
    let (ok, e) = render(&write(d.path(), &text), &[]);
    assert!(!ok && e.contains("cannot create directory") && e.contains("out/v1 is a file"), "{e}");
    assert!(!e.contains("pre-pass"), "{e}");
    // A writable one: the probe leaves nothing behind.
    let (ok, e) = render(&write(d.path(), &shot("")), &["--quiet"]);
    assert!(ok, "{e}");
    let mut left: Vec<String> = std::fs::read_dir(d.path().join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    left.sort();
    assert_eq!(left, ["f.0001.exr", "f.0002.exr", "f.0003.exr", "f.normalization.json", "v1"]);
}

/// `--mpi-composite` without `--mpi-decomposition` (a serial run, which
/// composites nothing) is refused, naming the flag it needs.
#[test]
fn a_composite_schedule_without_a_decomposition_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), &shot(""));
    let (ok, e) = render(&scene, &["--mpi-composite", "swap", "--quiet"]);
    assert!(!ok && e.contains("--mpi-decomposition"), "{e}");
    assert!(!d.path().join("out").exists(), "nothing is rendered: {e}");
}
