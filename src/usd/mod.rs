//! USD file interop (docs/usd.md), below the scene layer: it knows USD
//! layers and our camera types, not scene files.
//!
//! - `xform`: the xformOp stack and the local-to-world walk openusd lacks.
//! - [`import`]: UsdGeomCamera (with its schema defaults) → our lenses.
//! - `timing`: scene frames ↔ stage time codes, stage units ↔ dataset units.
//!
//! It serves [`crate::scene`]; the aspect-ratio conform policies it reads
//! are a camera concept ([`crate::camera::ConformPolicy`]).
//!
//! The scene side lives in [`crate::scene`]: camera tables that name USD
//! prims ([`crate::scene::usd`]), `export-usd` with the volume, cameras and
//! render settings ([`crate::scene::export_usd`]), and a stage read as the
//! scene ([`crate::scene::stage`]).

pub(crate) mod import;
pub(crate) mod timing;
pub(crate) mod xform;
