//! The render core: from a hierarchy's cells to an image of one view.
//!
//! The data flow, one file each: [`kdtree`] cuts the hierarchy into
//! single-resolution bricks and orders them front to back for a view;
//! [`reconstruct`] computes a brick's seam-free vertex values; [`bricks`]
//! decides which bricks are built and kept; [`volume`] ties tree, transfer
//! function and brick data together; [`integrate`] marches one ray through
//! the bricks (emission–absorption), `cells` crosses a brick cell by cell
//! when the field is taken as constant per cell, `column` integrates whole bricks in
//! closed form for axis-aligned emission-only projections; [`tiles`] is the loop over the pixels of
//! a camera into a film, in the rounds [`pixels`] plans (adaptive pixels: smooth blocks are
//! interpolated from traced corners).

pub mod bricks;
mod cells;
mod column;
pub mod error;
pub mod integrate;
pub mod kdtree;
mod packet;
pub mod pixels;
pub mod reconstruct;
pub mod tiles;
pub mod volume;

pub use error::{Error, Result};
pub use integrate::{Integrator, Kernel, RayResult};
pub use tiles::{
    depth_tau, finish, part_batches, render, render_rounds, render_with, round_bar, trace, trace_batches, trace_part,
    AovRequest, RenderStats, NO_DEPTH,
};
pub use volume::{prepare, prepare_with, Volume, VolumeOptions};
