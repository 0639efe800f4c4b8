//! The `.vdb` side of amrcast: [`write_vdb`] stores a hierarchy as one
//! FloatGrid per (field, level); [`load_vdb`] rebuilds the hierarchy from the
//! file alone, reading only the fields and levels asked for.
//!
//! Layout (see `docs/vdb-format.md`):
//! - grid `<field>` holds level 0, grid `<field>_level<L>` level L, so a tool
//!   that knows nothing of AMR (Blender, Houdini) shows the coarse level of
//!   `density` as a fog volume at the right place;
//! - each grid's transform puts voxel (i, j, k) at the world position of the
//!   centre of AMR cell (i, j, k) + the level's index offset;
//! - the file metadata `amrcast_hierarchy` (JSON) holds everything needed to
//!   rebuild the hierarchy exactly; `amr_*` entries repeat the main facts
//!   as typed metadata for readers that do not parse JSON.

mod cells;
mod framing;
mod layout;
mod load;
mod write;

pub use cells::{OpenGrids, VdbCells};
pub use layout::{grid_name, StoredField, StoredHierarchy, StoredLevel, WorldMap, HIERARCHY_KEY};
pub use load::{load_vdb, parse_record, read_layout};
pub use write::{describe, write_vdb, write_vdb_owned, LevelWriter, WriteOptions, WriteReport};
