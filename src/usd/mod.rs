//! USD file interop (docs/usd.md), below the scene layer: it knows USD
//! layers and our camera types, not scene files.
//!
//! - `xform`: the xformOp stack and the local-to-world walk openusd lacks.
//! - [`import`]: UsdGeomCamera (with its schema defaults) → our lenses.
//! - `timing`: scene frames ↔ stage time codes, stage units ↔ dataset units.
//!
//! Only [`import::ConformPolicy`] (a camera table's
//! `aspect_ratio_conform_policy`) is public; the rest serves
//! [`crate::scene`].
//!
//! The scene side lives in [`crate::scene`]: camera tables that name USD
//! prims ([`crate::scene::usd`]), `export-usd` with the volume, cameras and
//! render settings ([`crate::scene::export_usd`]), and a stage read as the
//! scene ([`crate::scene::stage`]).

pub mod import;
pub(crate) mod timing;
pub(crate) mod xform;
