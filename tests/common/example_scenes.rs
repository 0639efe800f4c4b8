//! The example scenes of scenes/, loaded for a test at a reduced
//! resolution, with the demo's volume made in a temporary directory when a
//! scene points at the demo's output. Scenes that read the same data share
//! one hierarchy, and those that also share a transfer function one volume
//! (building the turbulence's is most of a test's time).

use std::path::PathBuf;
use std::sync::Arc;

use amrcast::amr::{synthetic, Hierarchy, Selection};
use amrcast::render::Volume;
use amrcast::scene::Scene;
use amrcast::source;
use amrcast::transfer::TransferFunction;
use amrcast::vdbio::{write_vdb, WriteOptions};

/// One example scene, ready to render.
pub struct Example {
    pub path: PathBuf,
    pub scene: Scene,
    pub hierarchy: Arc<Hierarchy>,
    pub volume: Arc<Volume>,
}

/// Every `.toml` (and `.json`) scene of scenes/, each camera's resolution divided by
/// `shrink` (at least 8 pixels). The demo volume lives in `tmp`.
pub fn load_all(tmp: &std::path::Path, shrink: usize) -> Vec<Example> {
    let demo_vdb = tmp.join("turbulence.vdb");
    write_vdb(&synthetic::generate("turbulence", &Selection::all()).unwrap(), &demo_vdb, &WriteOptions::default())
        .unwrap();
    let mut out = Vec::new();
    let mut data: Vec<((String, Selection), Arc<Hierarchy>)> = Vec::new();
    let mut volumes: Vec<((String, Selection, amrcast::TransferSpec), Arc<Volume>)> = Vec::new();
    let mut paths: Vec<PathBuf> =
        std::fs::read_dir(super::repo().join("scenes")).unwrap().map(|e| e.unwrap().path()).collect();
    paths.sort();
    for path in paths {
        if path.extension().is_none_or(|x| x != "toml" && x != "json") {
            continue;
        }
        let mut scene = Scene::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
        if scene.file.volume.file.contains("demo-out/turbulence.vdb") {
            scene.file.volume.file = demo_vdb.to_string_lossy().into_owned();
        }
        for c in scene.file.camera.values_mut() {
            if let Some(r) = &mut c.resolution {
                *r = [(r[0] / shrink).max(8), (r[1] / shrink).max(8)];
            }
        }
        let f = &scene.file;
        let input = scene.resolve(&f.volume.file).to_string_lossy().into_owned();
        let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
        let key = (input.clone(), sel.clone());
        let h = match data.iter().find(|(k, _)| *k == key) {
            Some((_, h)) => h.clone(),
            None => {
                let h = Arc::new(source::load(&input, &sel).unwrap_or_else(|e| panic!("{}: {e:#}", path.display())));
                data.push((key.clone(), h.clone()));
                h
            }
        };
        let vkey = (key.0, key.1, f.transfer.clone());
        let volume = match volumes.iter().find(|(k, _)| *k == vkey) {
            Some((_, v)) => v.clone(),
            None => {
                let tf = TransferFunction::from_spec(&f.transfer).unwrap();
                let v = Arc::new(amrcast::render::prepare(&h, &f.volume.field, tf).unwrap());
                volumes.push((vkey, v.clone()));
                v
            }
        };
        out.push(Example { path, scene, hierarchy: h, volume });
    }
    out
}
