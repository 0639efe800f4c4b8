//! One frame of one scene output rendered into images in memory, the same
//! pixels `amrcast render` writes to that frame's EXR (the Python package and
//! any library caller start here), and the volume of a scene opened from a
//! hierarchy already in memory instead of its `[volume] file`
//! ([`crate::app::sequence::Serial::in_memory`]).

use anyhow::{bail, Context};

use crate::amr::Hierarchy;
use crate::app::sequence::{sequence_scales_of, ViewRenderer};
use crate::camera::Camera;
use crate::output::normalize::{frame_stats, scale_for, FrameStats, NormMode, DEFAULT_PERCENTILE};
use crate::output::{Image, STEREO_VIEWS};
use crate::render::bricks::BrickSource;
use crate::render::integrate::{Integrator, DEFAULT_DEPTH_OPACITY};
use crate::render::volume::VolumeOptions;
use crate::render::{AovRequest, RenderStats, Volume};
use crate::scene::{AovKind, Bounds, OutputSpec, Scene, Shot};
use crate::transfer::TransferFunction;

/// One rendered frame of one output.
#[derive(Debug, Clone)]
pub struct Frame {
    /// `("", image)` for a Camera; `("left", …)`, `("right", …)` for a
    /// StereoPair. Pixels as in the EXR: premultiplied RGBA, row 0 at the top,
    /// multiplied by `scale` when the output sets `apply_normalization`.
    pub views: Vec<(String, Image)>,
    /// The camera of each view.
    pub cameras: Vec<Camera>,
    /// Luminance and alpha statistics over all views, before the scale
    /// (what the EXR header's `amrcast.stats.*` record).
    pub stats: FrameStats,
    /// The normalisation scale the frame's EXR header records (sequence
    /// normalisation: from the sidecar of a run over the same scene and
    /// data, else from the pre-pass over every frame, as `amrcast render`).
    pub scale: f64,
    /// Whether `views` are already multiplied by `scale` (the output's
    /// `apply_normalization`): a display then must not apply it again.
    pub scale_applied: bool,
}

/// The AOV planes output `o` asks for.
pub fn aov_request(o: &OutputSpec) -> AovRequest {
    AovRequest {
        depth: o.aovs.contains(&AovKind::Depth),
        optical_depth: o.aovs.contains(&AovKind::OpticalDepth),
        transmittance: o.aovs.contains(&AovKind::Transmittance),
        depth_opacity: o.depth_opacity.unwrap_or(DEFAULT_DEPTH_OPACITY),
    }
}

/// The frame statistics of `views` and the scale output `o` gives them
/// (`sequence`: the pre-pass's scale of this frame, in sequence mode);
/// multiplies the colours by it when `o` applies normalisation.
pub fn normalise(o: &OutputSpec, views: &mut [Image], sequence: Option<f64>) -> (FrameStats, f64) {
    let q = o.normalization_percentile.unwrap_or(DEFAULT_PERCENTILE);
    let stats = frame_stats(&views.iter().collect::<Vec<_>>(), q, o.normalization_metering);
    let scale = match o.normalization {
        NormMode::None => 1.0,
        NormMode::Frame => scale_for(stats.reference),
        NormMode::Sequence => sequence.unwrap_or(1.0),
    };
    if o.apply_normalization && scale != 1.0 {
        for v in views.iter_mut() {
            for p in &mut v.rgba {
                for c in &mut p[..3] {
                    *c = (*c as f64 * scale) as f32;
                }
            }
        }
    }
    (stats, scale)
}

/// Renders frame `frame` of output `output` with `r` (opened on `scene`
/// here); `None` for `frame` takes the output's first frame.
pub fn render_frame(
    scene: &Scene,
    output: usize,
    frame: Option<i64>,
    r: &mut dyn ViewRenderer,
) -> anyhow::Result<Frame> {
    let p = scene.path.display();
    let n = scene.file.output.len();
    if output >= n {
        bail!("{p}: output {output} does not exist; the scene has {n} [[output]] tables (0..{})", n - 1);
    }
    let frames = scene.output_frames(output)?;
    let frame = frame.unwrap_or(frames[0]);
    let o = &scene.file.output[output];
    let domain = r.open(scene, None)?;
    let (cameras, labels): (Vec<Camera>, Vec<&str>) = match scene.shot(&o.camera, frame, domain)? {
        Shot::Mono(c) => (vec![c], vec![""]),
        Shot::Stereo { eyes, .. } => (eyes.to_vec(), STEREO_VIEWS.to_vec()),
    };
    let (it, aovs) = (scene.integrator(), aov_request(o));
    let mut views = Vec::new();
    for cam in &cameras {
        let (img, _) = render_view(r, cam, &it, &aovs)?;
        views.push(img);
    }
    // Sequence normalisation, applied or only recorded: the scale the
    // frame's EXR header records (what `amrcast preview` applies).
    let sequence = if o.normalization == NormMode::Sequence {
        let scales = sequence_scales_of(scene, output, r, domain)?.unwrap_or_default();
        if crate::app::interrupt::requested() {
            bail!("interrupted: the frame in progress was discarded");
        }
        Some(scales.get(&frame).map(|s| s.0).with_context(|| {
            format!(
                "{p}: output {output}: frame {frame} is not one of its frames {}..{}",
                frames[0],
                frames[frames.len() - 1]
            )
        })?)
    } else {
        None
    };
    let (stats, scale) = normalise(o, &mut views, sequence);
    let views = labels.into_iter().map(String::from).zip(views).collect();
    Ok(Frame { views, cameras, stats, scale, scale_applied: o.apply_normalization })
}

fn render_view(
    r: &mut dyn ViewRenderer,
    cam: &Camera,
    it: &Integrator,
    aovs: &AovRequest,
) -> anyhow::Result<(Image, RenderStats)> {
    let out = r.render(cam, it, aovs, false)?.context("this renderer does not return images")?;
    if crate::app::interrupt::requested() {
        // The render loop skipped the remaining rows: the image is partial.
        bail!("interrupted: the frame in progress was discarded");
    }
    Ok(out)
}

/// Opens the volume of `scene` from `h` instead of its `[volume] file`: the
/// scene's `field` and `max_level` select (only that field is copied).
pub fn open_in_memory(scene: &Scene, h: &Hierarchy, opts: &VolumeOptions) -> anyhow::Result<(Volume, Bounds)> {
    let (p, v) = (scene.path.display(), &scene.file.volume);
    let tf = TransferFunction::from_spec(&scene.file.transfer).with_context(|| format!("{p}: [transfer]"))?;
    let Some(field) = h.field(&v.field) else {
        bail!(
            "{p}: [volume] field = \"{}\": the hierarchy has no such field (available: {})",
            v.field,
            h.field_names().join(", ")
        );
    };
    let mut one = Hierarchy {
        domain_left: h.domain_left,
        domain_right: h.domain_right,
        domain_dims: h.domain_dims,
        length_unit: h.length_unit.clone(),
        levels: h.levels.clone(),
        fields: vec![field.clone()],
        source: h.source.clone(),
    };
    if let Some(l) = v.max_level {
        one.truncate_levels(l);
    }
    let src = BrickSource::in_memory(one, &v.field).with_context(|| format!("{p}: [volume]"))?;
    let vol = Volume::open(src, tf, opts).with_context(|| format!("{p}: [volume]"))?;
    Ok((vol, (h.domain_left, h.domain_right)))
}
