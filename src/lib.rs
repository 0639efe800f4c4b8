//! amrcast: adaptive-mesh-refinement (AMR) data to OpenVDB, and
//! emission–absorption volume renders of it (mono, stereo, dome and
//! omni-directional) to multi-view EXR.
//!
//! The modules follow the data flow, each using only those before it:
//! [`geom`] (vectors, matrices) → [`amr`] (the hierarchy model and its
//! readers) → [`vdbio`] (the `.vdb` writer and loader) → [`transfer`]
//! (transfer functions) and [`camera`] (lenses, stereo, paths) →
//! [`output`] (the film, EXR, normalisation, preview pictures) →
//! [`render`](mod@render) (kD-tree of bricks, reconstruction, integration, the tile
//! loop) → [`dist`] (distributed decompositions) → `usd` (USD layers, crate-private) →
//! [`scene`] (scene files) → [`app`] (the `amrcast` command: frame
//! sequences, progress, Ctrl-C, MPI). [`source`] opens any input by name;
//! [`monitor`] is how long loops report progress and learn to stop.
//!
//! The names below are the front door: render one frame of your own data
//! without a scene file.
//!
//! ```
//! use amrcast::{Camera, Frame, Integrator, Lens, Planar, Selection, TransferFunction, TransferSpec};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // A hierarchy: here a built-in one (3 levels, 8³ level-0 cells); the
//! // readers in `amr` build one from GDF or plotfiles, `vdbio` from a .vdb.
//! let h = amrcast::amr::synthetic::generate("gauss:8", &Selection::all())?;
//! // A transfer function, written as the scene file's [transfer] table.
//! let spec: TransferSpec = serde_json::from_str(
//!     r#"{"scale": "log", "range": [-3, 3],
//!         "layers": [{"center": 0, "width": 0.5, "color": [1, 0.6, 0.2], "emission": 5, "absorption": 1}]}"#,
//! )?;
//! let volume = amrcast::prepare(&h, "density", TransferFunction::from_spec(&spec)?)?;
//! // A planar camera looking down -z at the centre of the unit domain.
//! let lens = Planar { focus: [0.5; 3], frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0])?, width: [1.0, 1.0, 2.0] };
//! let camera = Camera::new(Lens::Planar(lens), [32, 32]);
//! let (image, stats) = amrcast::render(&volume, &camera, &Integrator::default(), false)?;
//! assert_eq!((image.width, image.height), (32, 32));
//! assert!(image.rgba[16 * 32 + 16][3] > 0.0, "the centre pixel sees the blob");
//! assert!(stats.samples > 0);
//! // Premultiplied RGBA, scene-linear: write it as an EXR.
//! let path = std::env::temp_dir().join(format!("amrcast-doc-{}.exr", std::process::id()));
//! amrcast::write_exr(&path, &image, &amrcast::ExrOptions::default())?;
//! # std::fs::remove_file(&path)?;
//! # Ok(())
//! # }
//! ```
//!
//! A scene file (docs/scenes.md) does the same with [`Scene`]:
//! [`Scene::shot`] gives the camera(s) of an output at a frame.
#![warn(missing_docs)]

pub mod amr;
pub mod app;
pub mod atomic;
pub mod camera;
pub mod dist;
pub mod geom;
pub mod monitor;
pub mod output;
pub mod render;
pub mod scene;
pub mod source;
pub mod transfer;
pub(crate) mod usd;
pub mod vdbio;

pub use amr::{Hierarchy, Selection};
pub use camera::{Camera, CameraSpec, Equirect, Fisheye, Frame, Lens, Perspective, Planar};
pub use output::{write_exr, write_exr_stereo, ExrOptions, Image};
pub use render::{prepare, render, render_with, AovRequest, Error, Integrator, RenderStats, Volume};
pub use scene::{Scene, Shot};
pub use transfer::{TransferFunction, TransferSpec};
