//! Every scene in scenes/ parses and renders as it is (at a reduced
//! resolution, with its volume made in a temporary directory when the scene
//! points at the demo's output).

mod common;

use amrcast::scene::Shot;

#[test]
fn every_example_scene_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let examples = common::example_scenes::load_all(tmp.path(), 16);
    for ex in &examples {
        let (path, scene, h, vol) = (&ex.path, &ex.scene, &ex.hierarchy, &ex.volume);
        let f = &scene.file;
        for (i, o) in f.output.iter().enumerate() {
            let frames = scene.output_frames(i).unwrap();
            for frame in [frames[0], frames[frames.len() - 1]] {
                let cams = match scene.shot(&o.camera, frame, (h.domain_left, h.domain_right)).unwrap() {
                    Shot::Mono(c) => vec![c],
                    Shot::Stereo { eyes, .. } => eyes.to_vec(),
                };
                for cam in cams {
                    let (img, _) = amrcast::render::render(vol, &cam, &scene.integrator(), false).unwrap();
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
    }
    assert!(examples.len() >= 2, "found only {} scenes", examples.len());
}
