//! AMR data: the hierarchy model and the readers that build it.

pub mod hierarchy;

pub use hierarchy::{Field, FieldInfo, Hierarchy, HierarchyError, IndexBox, Level, Selection};
