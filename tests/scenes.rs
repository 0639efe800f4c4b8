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
                    // Emission-only scenes (column maps) have no opacity.
                    let lit = if vol.transfer.emission_only() {
                        img.rgba.iter().filter(|p| p[0] > 0.0).count()
                    } else {
                        img.rgba.iter().filter(|p| p[3] > 0.01).count()
                    };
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

/// scenes/dome.toml shows what a dome master is (issue 11: everything
/// outside the blob was black, so the dome's circle could not be seen, and
/// frames 1 and 13 of its orbit differed by at most 3/255): every pixel
/// inside the circle is lit, the corners outside it are transparent (all
/// four channels 0, docs/scenes.md), and twelve frames of the orbit change
/// the picture clearly. Rendered in-process at 128 × 128 (the scene's is
/// 512 × 512); compared as 8-bit sRGB through the display transform of
/// docs/compositing.md, both frames at frame 1's normalisation scale.
#[test]
fn the_dome_scene_fills_its_circle_and_its_orbit_moves() {
    use amrcast::output::display::{encode, quantize_u8};
    use amrcast::output::normalize::{frame_stats, scale_for, Metering, DEFAULT_PERCENTILE};

    let mut scene = amrcast::Scene::load(&common::repo().join("scenes/dome.toml")).unwrap();
    const N: usize = 128;
    scene.file.camera.get_mut("dome").expect("scenes/dome.toml has [camera.dome]").resolution = Some([N, N]);
    let f = &scene.file;
    let input = scene.resolve(&f.volume.file).to_string_lossy().into_owned();
    let sel = amrcast::Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
    let h = amrcast::source::load(&input, &sel).unwrap();
    let tf = amrcast::TransferFunction::from_spec(&f.transfer).unwrap();
    let vol = amrcast::prepare(&h, &f.volume.field, tf).unwrap();
    let left_eye = |frame: i64| {
        let cam = match scene.shot("stereo", frame, (h.domain_left, h.domain_right)).unwrap() {
            Shot::Stereo { eyes, .. } => eyes[0].clone(),
            Shot::Mono(_) => panic!("scenes/dome.toml: camera \"stereo\" is not a StereoPair"),
        };
        assert_eq!(cam.resolution, [N, N]);
        amrcast::render(&vol, &cam, &scene.integrator(), false).unwrap().0
    };
    let (a, b) = (left_eye(1), left_eye(13));
    let s = scale_for(frame_stats(&[&a], DEFAULT_PERCENTILE, Metering::Highlight).reference) as f32;
    let display = |p: &[f32; 4]| [0, 1, 2].map(|c| quantize_u8(encode(p[c] * s)));
    // Distance of a pixel centre from the frame's centre, in circle radii.
    let radius = |i: usize| {
        let (x, y) = ((i % N) as f64 + 0.5 - N as f64 / 2.0, (i / N) as f64 + 0.5 - N as f64 / 2.0);
        x.hypot(y) / (N as f64 / 2.0)
    };
    for (frame, img) in [(1, &a), (13, &b)] {
        let inside: Vec<u8> =
            (0..N * N).filter(|&i| radius(i) < 0.97).map(|i| *display(&img.rgba[i]).iter().max().unwrap()).collect();
        let darkest = *inside.iter().min().unwrap();
        assert!(darkest >= 20, "frame {frame}: a pixel inside the dome's circle is {darkest}/255; expected it lit");
        let outside: Vec<[f32; 4]> = (0..N * N).filter(|&i| radius(i) > 1.02).map(|i| img.rgba[i]).collect();
        assert!(outside.len() > N * N / 6, "the four corners outside the circle: {} pixels", outside.len());
        assert!(
            outside.iter().all(|p| *p == [0.0; 4]),
            "frame {frame}: a pixel outside the circle is not transparent black"
        );
    }
    let diffs: Vec<u8> = (0..N * N)
        .map(|i| {
            let (p, q) = (display(&a.rgba[i]), display(&b.rgba[i]));
            (0..3).map(|c| p[c].abs_diff(q[c])).max().unwrap()
        })
        .collect();
    let largest = *diffs.iter().max().unwrap();
    let moved = diffs.iter().filter(|&&d| d > 8).count() as f64 / diffs.len() as f64;
    eprintln!(
        "frames 1 and 13: largest difference {largest}/255, {:.1} % of pixels differ by more than 8/255",
        100.0 * moved
    );
    assert!(largest >= 40, "frames 1 and 13 differ by at most {largest}/255; expected the orbit to show");
    assert!(moved >= 0.05, "only {:.1} % of the pixels of frames 1 and 13 differ by more than 8/255", 100.0 * moved);
}

/// The dome orbits are loops: the last frame stops one frame's turn short of
/// the first (a 360° orbit over frames 1-240 made frame 240 repeat frame 1,
/// a held frame at the show's wrap).
#[test]
fn the_dome_orbits_loop_without_a_repeated_frame() {
    for name in ["dome", "turbulence_dome"] {
        let scene = amrcast::Scene::load(&common::repo().join(format!("scenes/{name}.toml"))).unwrap();
        let pos = |frame: i64| match scene.shot("dome", frame, ([0.0; 3], [1.0; 3])).unwrap() {
            Shot::Mono(c) => c.pose().0,
            Shot::Stereo { .. } => panic!("{name}: camera \"dome\" is mono"),
        };
        let dist = |a: [f64; 3], b: [f64; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
        let step = dist(pos(1), pos(2));
        let wrap = dist(pos(240), pos(1));
        assert!(step > 0.0 && (wrap / step - 1.0).abs() < 1e-6, "{name}: step {step}, wrap {wrap}");
    }
}
