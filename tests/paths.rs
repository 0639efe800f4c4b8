//! Animated camera paths: keys are hit exactly, zooms are geometric, smooth
//! paths have continuous velocity, orbits are circles at uniform speed, and
//! bad specs are refused with the key and field named.

use amrcast::camera::path::{CameraPath, Interpolation, KeySpec, OrbitSpec, PathSpec};
use amrcast::geom::{cross, dot, norm, sub, V3};

const EXAMPLE: &str = r#"
camera = "main"
keys = [{ frame = 1, position = [0.5, 0.5, 2.0], width = [1, 1, 1] },
        { frame = 120, position = [0.5, 0.5, 0.7], width = [0.05, 0.05, 0.05] }]
interpolation = "smooth"         # linear | smooth (default smooth)
"#;

fn parse(text: &str) -> PathSpec {
    toml::from_str::<PathSpec>(text).unwrap_or_else(|e| panic!("{e}"))
}

fn key(frame: f64) -> KeySpec {
    KeySpec { frame, position: None, focus: None, up: None, width: None, fov: None }
}

fn path(keys: Vec<KeySpec>, interpolation: Interpolation) -> CameraPath {
    CameraPath::from_spec(&PathSpec { camera: "main".into(), keys, interpolation, orbit: None }).unwrap()
}

fn err(text: &str) -> String {
    match toml::from_str::<PathSpec>(text) {
        Ok(spec) => format!("{:#}", CameraPath::from_spec(&spec).expect_err("spec should be refused")),
        Err(e) => e.to_string(),
    }
}

/// Five keys at uneven frames, setting different channels.
fn five_keys() -> Vec<KeySpec> {
    vec![
        KeySpec { position: Some([0.5, 0.5, 2.0]), up: Some([0.0, 1.0, 0.0]), width: Some([1.0; 3]), ..key(1.0) },
        KeySpec { position: Some([1.3, 0.7, 1.5]), focus: Some([0.5; 3]), fov: Some(40.0), ..key(4.0) },
        KeySpec { position: Some([1.1, -0.2, 0.3]), up: Some([0.3, 1.0, 0.1]), width: Some([0.3; 3]), ..key(17.5) },
        KeySpec { position: Some([0.2, 0.1, -0.9]), focus: Some([0.4, 0.6, 0.5]), fov: Some(25.0), ..key(23.0) },
        KeySpec {
            position: Some([-0.7, 0.6, 0.4]),
            focus: Some([0.5, 0.5, 0.6]),
            up: Some([0.0, 1.0, -0.2]),
            width: Some([0.02, 0.03, 0.5]),
            fov: Some(10.0),
            ..key(61.0)
        },
    ]
}

fn dist(a: V3, b: V3) -> f64 {
    norm(sub(a, b))
}

#[test]
fn the_documented_example_parses() {
    let spec = parse(EXAMPLE);
    assert_eq!(spec.camera, "main");
    assert_eq!(spec.interpolation, Interpolation::Smooth);
    assert_eq!(spec.keys.len(), 2);
    assert_eq!(spec.keys[1].frame, 120.0);
    assert_eq!(spec.keys[1].width, Some([0.05; 3]));
    let p = CameraPath::from_spec(&spec).unwrap();
    assert_eq!(p.frame_range(), (1.0, 120.0));
    let pose = p.at(60.0);
    assert!(pose.focus.is_none() && pose.up.is_none() && pose.fov.is_none());
    assert!(pose.position.is_some() && pose.width.is_some());

    // Smooth is the default; an orbit parses with its default degrees.
    let spec = parse(
        "camera = \"main\"\n\
         orbit = { center = [0.5,0.5,0.5], axis = [0,1,0], start = [0.5,0.5,2.0], frames = [1, 240] }",
    );
    assert_eq!(spec.interpolation, Interpolation::Smooth);
    assert_eq!(spec.orbit.as_ref().unwrap().degrees, 360.0);
    assert!(spec.keys.is_empty());
    assert_eq!(CameraPath::from_spec(&spec).unwrap().frame_range(), (1.0, 240.0));
}

#[test]
fn unknown_keys_and_bad_values_are_parse_errors() {
    let e = err(&EXAMPLE.replace("interpolation", "interpolaton"));
    assert!(e.contains("interpolaton"), "{e}");
    let e = err(&EXAMPLE.replace("frame = 120, position", "frame = 120, positon"));
    assert!(e.contains("positon"), "{e}");
    let e = err(&EXAMPLE.replace("\"smooth\"", "\"cubic\""));
    assert!(e.contains("cubic") && e.contains("linear"), "{e}");
    let e = err("camera = \"main\"\norbit = { center = [0,0,0], axis = [0,1,0], start = [1,0,0], frames = [1, 2], \
         degree = 90 }");
    assert!(e.contains("degree"), "{e}");
}

#[test]
fn keyframes_are_hit_exactly() {
    for interp in [Interpolation::Linear, Interpolation::Smooth] {
        let keys = five_keys();
        let p = path(keys.clone(), interp);
        assert_eq!(p.frame_range(), (1.0, 61.0));
        for k in &keys {
            let pose = p.at(k.frame);
            if let Some(x) = k.position {
                assert_eq!(pose.position, Some(x), "{interp:?} position at {}", k.frame);
            }
            if let Some(x) = k.focus {
                assert_eq!(pose.focus, Some(x), "{interp:?} focus at {}", k.frame);
            }
            if let Some(w) = k.width {
                assert_eq!(pose.width, Some(w), "{interp:?} width at {}", k.frame);
            }
            if let Some(f) = k.fov {
                assert_eq!(pose.fov, Some(f), "{interp:?} fov at {}", k.frame);
            }
            if let Some(u) = k.up {
                let got = pose.up.unwrap();
                assert!(dist(got, amrcast::geom::normalize(u)) < 1e-15, "{interp:?} up at {}", k.frame);
            }
        }
        // Ends hold; channels hold before their own first key.
        assert_eq!(p.at(-100.0).position, keys[0].position);
        assert_eq!(p.at(1e9).position, keys[4].position);
        assert_eq!(p.at(2.0).focus, keys[1].focus);
        assert_eq!(p.at(2.0).fov, keys[1].fov);
        assert_eq!(p.at(70.0).width, keys[4].width);
        // Between keys the path really moves.
        assert!(dist(p.at(10.0).position.unwrap(), keys[1].position.unwrap()) > 1e-3);
    }
}

#[test]
fn geometric_zoom_has_constant_log_width_speed() {
    for interp in [Interpolation::Linear, Interpolation::Smooth] {
        let keys = vec![
            KeySpec { width: Some([1.0, 2.0, 4.0]), fov: Some(60.0), ..key(1.0) },
            KeySpec { width: Some([0.05, 0.1, 0.2]), fov: Some(6.0), ..key(120.0) },
        ];
        let p = path(keys, interp);
        let rate = (0.05f64).ln() / 119.0;
        let fov_rate = (0.1f64).ln() / 119.0;
        // Secant slope of the log from the first key, and per-frame ratios.
        let mut prev = p.at(1.0).width.unwrap();
        for i in 1..=476 {
            let f = 1.0 + i as f64 * 0.25;
            let w = p.at(f).width.unwrap();
            for a in 0..3 {
                let base = [1.0, 2.0, 4.0][a];
                let slope = (w[a] / base).ln() / (f - 1.0);
                assert!((slope - rate).abs() < 1e-12, "{interp:?} width slope {slope} vs {rate} at {f}");
                let step = (w[a] / prev[a]).ln() / 0.25;
                assert!((step - rate).abs() < 1e-12, "{interp:?} step {step} vs {rate} at {f}");
            }
            let slope = (p.at(f).fov.unwrap() / 60.0).ln() / (f - 1.0);
            assert!((slope - fov_rate).abs() < 1e-12, "{interp:?} fov slope {slope} at {f}");
            prev = w;
        }
        // Halfway in frames is the geometric mean.
        let mid = p.at(60.5).width.unwrap();
        assert!((mid[0] - 0.05f64.sqrt()).abs() < 1e-14, "{mid:?}");
    }
}

/// Left and right derivatives at `f`, second-order one-sided differences
/// with step `eps` (each uses only its own side of `f`).
fn one_sided(g: &dyn Fn(f64) -> V3, f: f64, eps: f64) -> (V3, V3) {
    let (l2, l1, c, r1, r2) = (g(f - 2.0 * eps), g(f - eps), g(f), g(f + eps), g(f + 2.0 * eps));
    let d = |a: V3, b: V3, c: V3, sign: f64| -> V3 {
        std::array::from_fn(|i| sign * (3.0 * c[i] - 4.0 * b[i] + a[i]) / (2.0 * eps))
    };
    (d(l2, l1, c, 1.0), d(r2, r1, c, -1.0))
}

/// Reads one channel of a path at a frame.
type ChannelAt<'a> = &'a dyn Fn(&CameraPath, f64) -> V3;

#[test]
fn smooth_paths_have_continuous_velocity() {
    let keys = five_keys();
    let smooth = path(keys.clone(), Interpolation::Smooth);
    let linear = path(keys.clone(), Interpolation::Linear);
    let channels: [(&str, ChannelAt); 5] = [
        ("position", &|p, f| p.at(f).position.unwrap()),
        ("focus", &|p, f| p.at(f).focus.unwrap()),
        ("up", &|p, f| p.at(f).up.unwrap()),
        ("log width", &|p, f| p.at(f).width.unwrap().map(f64::ln)),
        ("log fov", &|p, f| [p.at(f).fov.unwrap().ln(), 0.0, 0.0]),
    ];
    let mut linear_kinks = 0;
    for (name, get) in channels {
        // Interior keys of this channel.
        let frames: Vec<f64> = keys
            .iter()
            .filter(|k| match name {
                "position" => k.position.is_some(),
                "focus" => k.focus.is_some(),
                "up" => k.up.is_some(),
                "log width" => k.width.is_some(),
                _ => k.fov.is_some(),
            })
            .map(|k| k.frame)
            .collect();
        assert!(frames.len() >= 3, "{name}");
        for &f in &frames[1..frames.len() - 1] {
            let (l, r) = one_sided(&|x| get(&smooth, x), f, 1e-4);
            let scale = norm(l).max(norm(r));
            assert!(scale > 1e-3, "{name} at {f} does not move");
            let jump = dist(l, r) / scale;
            assert!(jump < 1e-6, "{name}: velocity jumps by {jump} (relative) at key frame {f}: {l:?} vs {r:?}");
            let (l, r) = one_sided(&|x| get(&linear, x), f, 1e-4);
            if dist(l, r) > 1e-2 * norm(l).max(norm(r)) {
                linear_kinks += 1;
            }
        }
        // Also continuous between keys (spot checks away from keys).
        for f in [2.0, 9.9, 20.0, 40.0] {
            let (l, r) = one_sided(&|x| get(&smooth, x), f, 1e-4);
            assert!(dist(l, r) <= 1e-6 * norm(l).max(norm(r)) + 1e-10, "{name} at {f}: {l:?} {r:?}");
        }
    }
    // The test can tell: linear paths kink at their keys.
    assert!(linear_kinks >= 4, "{linear_kinks}");
}

#[test]
fn orbit_is_a_uniform_circle() {
    let center = [0.5, 0.5, 0.5];
    let spec = PathSpec {
        camera: "main".into(),
        keys: vec![],
        interpolation: Interpolation::Smooth,
        orbit: Some(OrbitSpec {
            center,
            axis: [0.0, 2.0, 0.0],
            start: [0.5, 0.7, 2.0],
            frames: [1.0, 241.0],
            degrees: 270.0,
        }),
    };
    let p = CameraPath::from_spec(&spec).unwrap();
    assert_eq!(p.frame_range(), (1.0, 241.0));
    assert_eq!(p.at(1.0).position, Some([0.5, 0.7, 2.0]));
    assert_eq!(p.at(-5.0).position, Some([0.5, 0.7, 2.0]));
    let axis = [0.0, 1.0, 0.0];
    let arm0 = [0.0, 0.0, 1.5];
    for i in 0..=240 {
        let f = 1.0 + i as f64;
        let pose = p.at(f);
        assert_eq!(pose.focus, Some(center));
        assert_eq!(pose.up, Some(axis));
        assert!(pose.width.is_none() && pose.fov.is_none());
        let x = pose.position.unwrap();
        let arm = sub(x, center);
        // The height along the axis and the radius stay; the angle is linear.
        assert!((dot(arm, axis) - 0.2).abs() < 1e-14, "height at {f}");
        let radial = sub(arm, [0.0, dot(arm, axis), 0.0]);
        assert!((norm(radial) - 1.5).abs() < 1e-14, "radius at {f}");
        let angle = dot(cross(arm0, radial), axis).atan2(dot(arm0, radial));
        let want = (270.0 * i as f64 / 240.0).to_radians();
        let d = (angle - want).rem_euclid(std::f64::consts::TAU);
        assert!(d.min(std::f64::consts::TAU - d) < 1e-12, "angle {angle} vs {want} at {f}");
    }
    // 270° right-handed about +Y takes +Z to +X... then to −X: (z, x) → (−x).
    let end = p.at(241.0).position.unwrap();
    assert!(dist(end, [0.5 - 1.5, 0.7, 0.5]) < 1e-12, "{end:?}");
    assert_eq!(p.at(1000.0).position, p.at(241.0).position);

    // Keys beside an orbit may set up, width and fov.
    let mut spec = spec;
    spec.keys = vec![
        KeySpec { width: Some([1.0; 3]), up: Some([0.0, 0.0, 1.0]), ..key(1.0) },
        KeySpec { width: Some([0.1; 3]), ..key(300.0) },
    ];
    let p = CameraPath::from_spec(&spec).unwrap();
    assert_eq!(p.frame_range(), (1.0, 300.0));
    assert_eq!(p.at(100.0).up, Some([0.0, 0.0, 1.0]));
    assert!(p.at(100.0).width.unwrap()[0] < 1.0);
}

#[test]
fn validation_errors_name_the_key_and_field() {
    let base = "camera = \"main\"\nkeys = [{ frame = 1, position = [0, 0, 1] }, { frame = 5, position = [1, 0, 1] }, ";
    let cases = [
        ("{ frame = 9, width = [1, 0, 1] }]", "keys[2].width must be positive"),
        ("{ frame = 9, width = [1, -1, 1] }]", "keys[2].width must be positive"),
        ("{ frame = 9, fov = 0.0 }]", "keys[2].fov must be in (0, 360]"),
        ("{ frame = 9, fov = 361.0 }]", "keys[2].fov must be in (0, 360]"),
        ("{ frame = 9, fov = nan }]", "keys[2].fov"),
        ("{ frame = 9, up = [0, 0, 0] }]", "keys[2].up must be non-zero"),
        ("{ frame = 9, focus = [0, inf, 0] }]", "keys[2].focus must be finite"),
        ("{ frame = 5, focus = [0, 0, 0] }]", "keys[2].frame must be greater than keys[1].frame"),
        ("{ frame = 2, focus = [0, 0, 0] }]", "keys[2].frame must be greater than keys[1].frame"),
        ("{ frame = inf, focus = [0, 0, 0] }]", "keys[2].frame must be finite"),
        ("{ frame = 9, position = [1e308, 0, 1] }, { frame = 10, position = [-1e308, 0, 1] }]", "keys[3].position"),
    ];
    for (tail, want) in cases {
        let e = err(&format!("{base}{tail}"));
        assert!(e.contains(want), "{tail}: {e}");
    }
    let e = err("camera = \"main\"\nkeys = [{ frame = 1, up = [0, 1, 0] }, { frame = 2, fov = 30 }, \
         { frame = 3, up = [0, -1, 0.01] }]");
    assert!(e.contains("keys[2].up") && e.contains("opposite") && e.contains("keys[0].up"), "{e}");
    let e = err("camera = \"main\"\nkeys = []");
    assert!(e.contains("at least one key or an orbit"), "{e}");
    let e = err("camera = \"main\"");
    assert!(e.contains("at least one key or an orbit"), "{e}");

    let orbit =
        "camera = \"main\"\norbit = { center = [0, 0, 0], axis = [0, 1, 0], start = [1, 0, 0], frames = [1, 9] }";
    let e = err(&format!("{orbit}\nkeys = [{{ frame = 1, fov = 30 }}, {{ frame = 4, position = [0, 0, 1] }}]"));
    assert!(e.contains("keys[1].position conflicts with the orbit"), "{e}");
    let e = err(&orbit.replace("axis = [0, 1, 0]", "axis = [0, 0, 0]"));
    assert!(e.contains("orbit.axis must be non-zero"), "{e}");
    let e = err(&orbit.replace("frames = [1, 9]", "frames = [9, 9]"));
    assert!(e.contains("orbit.frames must be increasing"), "{e}");
    let e = err(&orbit.replace("start = [1, 0, 0]", "start = [0, 3, 0]"));
    assert!(e.contains("orbit.start") && e.contains("no radius"), "{e}");
    let e = err(&orbit.replace("frames = [1, 9]", "frames = [1, 9], degrees = inf"));
    assert!(e.contains("orbit.degrees must be finite"), "{e}");
}

#[test]
fn a_key_may_set_only_some_channels() {
    // focus is keyed only at frames 10 and 30, position at 0, 20 and 40.
    let keys = vec![
        KeySpec { position: Some([0.0, 0.0, 5.0]), ..key(0.0) },
        KeySpec { focus: Some([0.0; 3]), ..key(10.0) },
        KeySpec { position: Some([5.0, 0.0, 0.0]), ..key(20.0) },
        KeySpec { focus: Some([1.0, 0.0, 0.0]), ..key(30.0) },
        KeySpec { position: Some([0.0, 0.0, -5.0]), ..key(40.0) },
        key(50.0),
    ];
    let p = path(keys, Interpolation::Linear);
    assert_eq!(p.frame_range(), (0.0, 50.0));
    assert_eq!(p.at(5.0).focus, Some([0.0; 3]));
    assert_eq!(p.at(20.0).focus, Some([0.5, 0.0, 0.0]));
    assert_eq!(p.at(10.0).position, Some([2.5, 0.0, 2.5]));
    assert!(p.at(10.0).up.is_none() && p.at(10.0).width.is_none());
}
