//! Adaptive pixels (`render/pixels.rs`) through the renderer, on frames
//! wide enough to use them: the traced pixels are those of a full render
//! bit for bit, the frame is the same for any thread count and under a
//! memory budget, and it stays within the documented error of the full
//! render.

use amrcast::amr::{synthetic, Selection};
use amrcast::camera::{Camera, Frame, Lens, Perspective, Planar};
use amrcast::output::Image;
use amrcast::render::bricks::BrickSource;
use amrcast::render::integrate::Integrator;
use amrcast::render::pixels::{MIN_ADAPTIVE_SIDE, SPACING};
use amrcast::render::volume::{Volume, VolumeOptions};
use amrcast::render::{render_with, AovRequest};
use amrcast::transfer::{TransferFunction, TransferSpec};
use amrcast::vdbio::{write_vdb, WriteOptions};

const LAYERS: &str = "scale = \"log\"\nrange = [-1.0, 3.0]\n\
     layers = [{ center = 0.4, width = 0.15, colormap = \"magma\", emission = 4.0, absorption = 3.0 }, \
               { center = 1.2, width = 0.3, colormap = \"viridis\", emission = 3.0, absorption = 2.0 }]";

fn tf() -> TransferFunction {
    let spec: TransferSpec = toml::from_str(LAYERS).unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

/// Strips `MIN_ADAPTIVE_SIDE` pixels wide and 40 high: planar through the
/// middle, and perspective from inside the volume.
fn cameras() -> Vec<Camera> {
    let (w, h) = (MIN_ADAPTIVE_SIDE, 40);
    let planar = Camera::new(
        Lens::Planar(Planar {
            focus: [0.5; 3],
            frame: Frame::new([0.3, -0.2, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            width: [1.1, 1.1 * h as f64 / w as f64, 3.0],
        }),
        [w, h],
    );
    let inside = Camera::new(
        Lens::Perspective(Perspective {
            position: [0.45, 0.5, 0.55],
            frame: Frame::new([0.2, 0.1, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            focal_length: 12.0,
            aperture: [36.0, 36.0 * h as f64 / w as f64],
            aperture_offset: [0.0, 0.0],
            clipping_range: [0.0, f64::INFINITY],
        }),
        [w, h],
    );
    vec![planar, inside]
}

fn bits(i: &Image) -> Vec<u32> {
    let mut v: Vec<u32> = i.rgba.iter().flatten().map(|x| x.to_bits()).collect();
    v.extend(i.aovs.iter().flat_map(|p| p.values.iter().map(|x| x.to_bits())));
    v
}

fn threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(f)
}

#[test]
fn adaptive_frames_are_deterministic_exact_where_traced_and_close_elsewhere() {
    let h = synthetic::generate("gauss:24", &Selection::all()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.vdb");
    write_vdb(&h, &path, &WriteOptions { compression: Default::default(), progress: false }).unwrap();
    let sel = Selection { fields: Some(vec!["density".into()]), max_level: None };
    let open = |budget| {
        let opts = VolumeOptions { budget, ..Default::default() };
        Volume::open(BrickSource::vdb(&path, "density", &sel).unwrap(), tf(), &opts).unwrap()
    };
    let resident = open(None);
    let small = open(Some(h.total_cells() as usize));
    assert!(resident.resident && !small.resident);
    let aovs = AovRequest { depth: true, optical_depth: true, transmittance: false, depth_opacity: 0.5 };
    let adaptive = Integrator::default();
    let full = Integrator { pixel_tolerance: 0.0, ..adaptive };
    for cam in cameras() {
        let [w, hh] = cam.resolution;
        let (a, sa) = threads(2, || render_with(&resident, &cam, &adaptive, &aovs, false).unwrap());
        let (one, _) = threads(1, || render_with(&resident, &cam, &adaptive, &aovs, false).unwrap());
        let (b, sb) = threads(2, || render_with(&small, &cam, &adaptive, &aovs, false).unwrap());
        let (f, sf) = threads(2, || render_with(&resident, &cam, &full, &aovs, false).unwrap());
        let view = cam.view();
        assert!(bits(&a) == bits(&one), "{view:?}: 1 and 2 threads differ");
        assert!(bits(&a) == bits(&b), "{view:?}: the budgeted render differs");
        assert_eq!((sa.traced, sa.samples), (sb.traced, sb.samples));
        assert_eq!(sf.traced, (w * hh) as u64);
        assert!(sa.traced * 2 < sf.traced, "{view:?}: {} of {} pixels traced", sa.traced, sf.traced);
        // The lattice is always traced: its pixels are the full render's.
        for y in (0..hh).step_by(SPACING).chain([hh - 1]) {
            for x in (0..w).step_by(SPACING).chain([w - 1]) {
                let i = y * w + x;
                assert_eq!(a.rgba[i], f.rgba[i], "{view:?}: lattice pixel ({x}, {y})");
            }
        }
        // Within the documented error of the full render.
        let peak = f.rgba.iter().flat_map(|p| &p[..3]).fold(0f32, |m, &v| m.max(v)) as f64;
        assert!(peak > 0.05, "{view:?}: something shows");
        let (mut diff, mut sum, mut worst) = (0f64, 0f64, 0f64);
        for (p, q) in a.rgba.iter().zip(&f.rgba) {
            for k in 0..3 {
                let d = (p[k] as f64 - q[k] as f64).abs();
                diff += d;
                sum += q[k] as f64;
                worst = worst.max(d);
            }
        }
        println!(
            "{view:?}: traced {} of {} pixels, rel L1 {:.2e}, max {:.2e} of the peak",
            sa.traced,
            w * hh,
            diff / sum,
            worst / peak
        );
        assert!(
            diff / sum <= 1e-3 && worst / peak <= 1e-2,
            "{view:?}: rel L1 {} max/peak {}",
            diff / sum,
            worst / peak
        );
    }
}

#[test]
fn frames_below_the_minimum_side_are_traced_in_full() {
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    let vol = amrcast::render::prepare(&h, "density", tf()).unwrap();
    let cam = Camera::new(
        Lens::Planar(Planar {
            focus: [0.5; 3],
            frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            width: [1.1, 1.1, 3.0],
        }),
        [MIN_ADAPTIVE_SIDE - 1, 8],
    );
    let (_, st) = render_with(&vol, &cam, &Integrator::default(), &AovRequest::default(), false).unwrap();
    assert_eq!(st.traced, st.rays);
}
