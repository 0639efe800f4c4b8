//! Memory-bounded rendering: bricks read from a `.vdb` batch by batch under
//! a budget give the image of the resident render, bit for bit.

use amrcast::amr::{synthetic, Selection};
use amrcast::camera::{Camera, Frame, Lens, Perspective, Planar};
use amrcast::render::bricks::BrickSource;
use amrcast::render::integrate::Integrator;
use amrcast::render::volume::{Volume, VolumeOptions};
use amrcast::render::{prepare, render_with, AovRequest};
use amrcast::transfer::{TransferFunction, TransferSpec};
use amrcast::vdbio::{write_vdb, WriteOptions};

const LAYER: &str = "scale = \"log\"\nrange = [-1.0, 3.0]\n\
     points = [{ value = -1.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 3.0, emission = [8, 5, 2], absorption = 6.0 }]";

/// An emission-only projection, linear in log10 density: bricks in closed
/// form along an axis (`render/column.rs`).
const PROJECTION: &str = "scale = \"log\"\nrange = [-4.0, 4.0]\nmode = \"emission-only\"\n\
     points = [{ value = -4.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 4.0, emission = [8, 5, 2], absorption = 0.0 }]";

fn tf(text: &str) -> TransferFunction {
    let spec: TransferSpec = toml::from_str(text).unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

fn along_z() -> Camera {
    let frame = Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap();
    Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [1.1, 1.1, 3.0] }), [40, 32])
}

fn cameras() -> Vec<Camera> {
    let planar = Camera::new(
        Lens::Planar(Planar {
            focus: [0.5; 3],
            frame: Frame::new([0.3, -0.2, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            width: [1.1, 1.1, 3.0],
        }),
        [40, 32],
    );
    // From outside, looking at the centre, and from inside the volume.
    let persp = |position: [f64; 3], forward: [f64; 3]| {
        Camera::new(
            Lens::Perspective(Perspective {
                position,
                frame: Frame::new(forward, [0.0, 1.0, 0.0]).unwrap(),
                focal_length: 12.0,
                aperture: [20.0, 16.0],
                aperture_offset: [0.0, 0.0],
                clipping_range: [0.0, f64::INFINITY],
            }),
            [40, 32],
        )
    };
    vec![planar, persp([1.6, 1.2, 2.1], [-1.1, -0.7, -1.6]), persp([0.45, 0.5, 0.55], [0.2, 0.1, -1.0])]
}

#[test]
fn a_quarter_budget_renders_the_same_image() {
    let h = synthetic::generate("gauss:24", &Selection::all()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.vdb");
    write_vdb(&h, &path, &WriteOptions { compression: Default::default(), progress: false }).unwrap();
    let sel = Selection { fields: Some(vec!["density".into()]), max_level: None };
    let data_bytes = h.total_cells() as usize * 4;

    for (t, cams) in [(LAYER, cameras()), (PROJECTION, vec![along_z()])] {
        let full =
            Volume::open(BrickSource::vdb(&path, "density", &sel).unwrap(), tf(t), &VolumeOptions::default()).unwrap();
        assert!(full.resident);
        let opts = VolumeOptions { budget: Some(data_bytes / 4), ..Default::default() };
        let small = Volume::open(BrickSource::vdb(&path, "density", &sel).unwrap(), tf(t), &opts).unwrap();
        assert!(!small.resident, "a quarter of the data must not fit");
        let memory = prepare(&h, "density", tf(t)).unwrap();

        let aovs = AovRequest { depth: true, optical_depth: true, transmittance: false, depth_opacity: 0.5 };
        let it = Integrator::default();
        for cam in cams {
            let batches = small.batches(cam.view());
            assert!(batches.len() >= 4, "{} batches", batches.len());
            let (a, sa) = render_with(&full, &cam, &it, &aovs, false).unwrap();
            let (b, sb) = render_with(&small, &cam, &it, &aovs, false).unwrap();
            let (c, _) = render_with(&memory, &cam, &it, &aovs, false).unwrap();
            assert!(a.rgba.iter().any(|p| p[0].max(p[3]) > 0.05), "something shows");
            let bits = |i: &amrcast::output::Image| {
                let mut v: Vec<u32> = i.rgba.iter().flatten().map(|x| x.to_bits()).collect();
                v.extend(i.aovs.iter().flat_map(|p| p.values.iter().map(|x| x.to_bits())));
                v
            };
            assert!(bits(&a) == bits(&b), "budgeted render differs ({} batches)", batches.len());
            assert!(bits(&a) == bits(&c), ".vdb bricks differ from in-memory bricks");
            assert_eq!(sa.samples, sb.samples);
            println!("{:?}: {} batches under {} bytes, identical", cam.view(), batches.len(), data_bytes / 4);
        }
    }
}
