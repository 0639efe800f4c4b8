//! Scene files: text → SceneFile (TOML and JSON) → semantic validation →
//! the cameras, transfer function, frame lists and output paths a render
//! would use (everything up to loading the volume).
#![no_main]

use std::path::Path;

use amrcast::scene::{Scene, Shot};
use amrcast::transfer::TransferFunction;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    for name in ["fuzz/scene.toml", "fuzz/scene.json"] {
        let Ok(scene) = Scene::parse(text, Path::new(name)) else { continue };
        let _ = TransferFunction::from_spec(&scene.file.transfer);
        let _ = scene.integrator();
        let domain = ([0.0; 3], [1.0; 3]);
        for i in 0..scene.file.output.len() {
            let _ = scene.sidecar_path(i);
            let Ok(frames) = scene.output_frames(i) else { continue };
            let o = &scene.file.output[i];
            // The first, last and a middle frame: enough to reach every
            // camera and path code path without rendering.
            let picks = [frames.first(), frames.get(frames.len() / 2), frames.last()];
            for f in picks.into_iter().flatten().copied() {
                let _ = scene.output_path(i, f, None);
                let _ = scene.output_path(i, f, Some("left"));
                if let Ok(Shot::Stereo { eyes, .. }) = scene.shot(&o.camera, f, domain) {
                    for e in eyes.iter() {
                        let _ = e.ray(0, 0);
                    }
                }
            }
        }
    }
});
