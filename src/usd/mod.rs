//! USD interop (docs/usd.md): cameras from a USD layer ([`import`]) and a
//! stage with the volume, cameras and render settings ([`export`]), and a
//! stage read as the scene ([`stage`]).
//!
//! - [`xform`]: the xformOp stack and the local-to-world walk openusd lacks.
//! - [`import`]: UsdGeomCamera (with its schema defaults) → our lenses.
//! - [`rig`]: camera tables of a scene that name USD prims.
//! - [`timing`]: scene frames ↔ stage time codes, stage units ↔ dataset units.

pub mod export;
pub mod import;
pub mod rig;
pub mod stage;
pub mod timing;
pub mod xform;
