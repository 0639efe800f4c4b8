//! AMR data: the hierarchy model and the readers that build it.

pub mod cluster;
pub mod gdf;
pub mod hierarchy;
pub mod limits;
pub mod plotfile;
pub mod stats;
pub mod synthetic;
pub mod turbulence;

pub use hierarchy::{Field, FieldInfo, Hierarchy, HierarchyError, IndexBox, Level, Selection};
pub use stats::FieldStats;
