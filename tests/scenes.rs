//! Every scene in scenes/ parses and renders as it is (at a reduced
//! resolution, with its volume made in a temporary directory when the scene
//! points at the demo's output).

mod common;

use amrcast::amr::{synthetic, Selection};
use amrcast::scene::Scene;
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
            c.resolution = [c.resolution[0] / 16, c.resolution[1] / 16];
        }
        let f = &scene.file;
        let tf = TransferFunction::from_spec(&f.transfer).unwrap();
        let input = scene.resolve(&f.volume.file);
        let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
        let h = source::load(&input.to_string_lossy(), &sel).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        let vol = amrcast::render::prepare(&h, &f.volume.field, tf).unwrap();
        for o in &f.output {
            let cam = scene.camera(&o.camera, (h.domain_left, h.domain_right)).unwrap();
            let (img, _) = amrcast::render::render(&vol, &cam, &scene.integrator(), false);
            img.validate().unwrap();
            let lit = img.rgba.iter().filter(|p| p[3] > 0.01).count();
            assert!(lit > img.rgba.len() / 20, "{}: output {} is nearly empty", path.display(), o.path);
        }
        n += 1;
    }
    assert!(n >= 2, "found only {n} scenes");
}
