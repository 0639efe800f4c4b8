//! AMR data: the hierarchy model and the readers that build it.

mod box_index;
pub mod cells;
pub mod cluster;
pub mod coalesce;
pub mod gdf;
pub mod hierarchy;
pub mod limits;
pub mod plotfile;
pub mod stats;
pub mod synthetic;
pub mod turbulence;

pub use box_index::BoxIndex;
pub use cells::{CellError, CellSource, HierarchyCells, MissingField};
pub use hierarchy::{Field, FieldInfo, Hierarchy, HierarchyError, IndexBox, Level, Selection};
pub use stats::FieldStats;
