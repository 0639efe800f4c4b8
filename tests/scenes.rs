//! Every scene in scenes/ parses and renders as it is (at a reduced
//! resolution, with its volume made in a temporary directory when the scene
//! points at the demo's output).

mod common;

use amrcast::amr::{synthetic, Selection};
use amrcast::scene::{Scene, Shot};
use amrcast::source;
use amrcast::transfer::TransferFunction;
use amrcast::vdbio::{write_vdb, WriteOptions};

#[test]
fn every_example_scene_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let demo_vdb = tmp.path().join("gauss.vdb");
    write_vdb(&synthetic::generate("gauss:64", &Selection::all()).unwrap(), &demo_vdb, &WriteOptions::default())
        .unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(common::repo().join("scenes")).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_none_or(|x| x != "toml" && x != "json") {
            continue;
        }
        let mut scene = Scene::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
        if scene.file.volume.file.contains("demo-out/gauss.vdb") {
            scene.file.volume.file = demo_vdb.to_string_lossy().into_owned();
        }
        for c in scene.file.camera.values_mut() {
            if let Some(r) = &mut c.resolution {
                *r = [r[0] / 16, r[1] / 16];
            }
        }
        let f = &scene.file;
        let tf = TransferFunction::from_spec(&f.transfer).unwrap();
        let input = scene.resolve(&f.volume.file);
        let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
        let h = source::load(&input.to_string_lossy(), &sel).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        let vol = amrcast::render::prepare(&h, &f.volume.field, tf).unwrap();
        for (i, o) in f.output.iter().enumerate() {
            let frames = scene.output_frames(i).unwrap();
            for frame in [frames[0], frames[frames.len() - 1]] {
                let cams = match scene.shot(&o.camera, frame, (h.domain_left, h.domain_right)).unwrap() {
                    Shot::Mono(c) => vec![c],
                    Shot::Stereo { eyes, .. } => eyes.to_vec(),
                };
                for cam in cams {
                    let (img, _) = amrcast::render::render(&vol, &cam, &scene.integrator(), false).unwrap();
                    img.validate().unwrap();
                    let lit = img.rgba.iter().filter(|p| p[3] > 0.01).count();
                    assert!(
                        lit > img.rgba.len() / 50,
                        "{}: output {} frame {frame} is nearly empty",
                        path.display(),
                        o.path
                    );
                }
            }
        }
        n += 1;
    }
    assert!(n >= 2, "found only {n} scenes");
}
