//! amrcast: adaptive-mesh-refinement data to OpenVDB, and (as the render
//! issues land) stereo volume renders to multi-view EXR.
//!
//! The modules follow the data flow: [`amr`] (hierarchy model and readers)
//! → [`vdbio`] (the `.vdb` writer and the renderer-side loader);
//! [`source`] opens any supported input by name.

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
pub mod usd;
pub mod vdbio;
