//! amrcast: adaptive-mesh-refinement data to OpenVDB, and (as the render
//! issues land) stereo volume renders to multi-view EXR.
//!
//! The modules follow the data flow: [`amr`] (hierarchy model and readers)
//! → [`vdbio`] (the `.vdb` writer and the renderer-side loader).

pub mod amr;
