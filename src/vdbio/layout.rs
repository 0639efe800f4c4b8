//! What a `.vdb` written by amrcast contains besides voxels: the grid naming
//! and the hierarchy record kept in the file metadata.

use serde::{Deserialize, Serialize};

use crate::amr::{FieldStats, Hierarchy, IndexBox};

/// File metadata key of the JSON hierarchy record.
pub const HIERARCHY_KEY: &str = "amrcast_hierarchy";
/// [`StoredHierarchy::format`] of every record.
pub const FORMAT_NAME: &str = "amrcast-hierarchy";
/// [`StoredHierarchy::version`] of the records this build writes.
pub const FORMAT_VERSION: u32 = 1;

/// Name of the grid holding `field` on `level`: the bare field name for
/// level 0 (what Blender and Houdini pick up as "density"), then
/// `<field>_level<L>`.
pub fn grid_name(field: &str, level: usize) -> String {
    if level == 0 {
        field.to_string()
    } else {
        format!("{field}_level{level}")
    }
}

/// World coordinates as stored in the grids' transforms:
/// `world = (position - offset) * scale`, `position` in the dataset's length
/// unit. `scale` is a power of two (exact), 1 unless the finest cells are
/// too small for OpenVDB (it refuses voxel volumes below ~3e-15).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldMap {
    /// `s`: world units per unit of position.
    pub scale: f64,
    /// Subtracted from positions before scaling (the domain's lower corner
    /// when `scale` is not 1, else 0).
    pub offset: [f64; 3],
}

impl WorldMap {
    /// The identity unless the finest cell volume is below `1e-12`
    /// (a thousandfold margin over OpenVDB's limit).
    pub fn for_hierarchy(h: &Hierarchy) -> WorldMap {
        let finest = h.cell_size(h.levels.len() - 1);
        let volume: f64 = finest.iter().product();
        if volume >= 1e-12 {
            return WorldMap { scale: 1.0, offset: [0.0; 3] };
        }
        let k = ((1e-12 / volume).log2() / 3.0).ceil() as i32;
        WorldMap { scale: 2f64.powi(k), offset: h.domain_left }
    }

    /// The world (grid transform) coordinates of position `p`.
    pub fn to_world(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|a| (p[a] - self.offset[a]) * self.scale)
    }

    /// The position, in the dataset's length unit, of world point `w`
    /// (inverse of [`WorldMap::to_world`]).
    pub fn to_position(&self, w: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|a| w[a] / self.scale + self.offset[a])
    }
}

/// One level as the record stores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredLevel {
    /// Refinement relative to the next coarser level (1 for level 0).
    pub ratio: i64,
    /// Subtracted from AMR indices to get OpenVDB (32-bit) indices; zero
    /// unless the level's index space outgrows `i32`.
    pub index_offset: [i64; 3],
    /// Cell edge lengths, in the dataset's length unit (checked against
    /// each grid's voxel size on load).
    pub cell_size: [f64; 3],
    /// The level's boxes, half-open, in its AMR index space (before
    /// `index_offset`).
    pub boxes: Vec<IndexBox>,
}

/// One field as the record stores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredField {
    /// The field's name (level 0's grid name, see [`grid_name`]).
    pub name: String,
    /// Its units as the source gave them ("" when unknown).
    pub units: String,
    /// Grid name per level.
    pub grids: Vec<String>,
    /// Value statistics per level.
    pub stats: Vec<FieldStats>,
}

/// The JSON record under [`HIERARCHY_KEY`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredHierarchy {
    /// Always `amrcast-hierarchy`.
    pub format: String,
    /// The record's version; the loader reads version 1.
    pub version: u32,
    /// [`Hierarchy::source`] (`gdf`, `amrex`, `synthetic:NAME`).
    pub source: String,
    /// The domain's lower corner, in `length_unit`.
    pub domain_left: [f64; 3],
    /// The domain's upper corner, in `length_unit`.
    pub domain_right: [f64; 3],
    /// Level-0 cells per axis.
    pub domain_dims: [i64; 3],
    /// What a unit of position means (`code_length`, `cm`, ...).
    pub length_unit: String,
    /// How positions map to the grids' world coordinates.
    pub world: WorldMap,
    /// Level 0 first.
    pub levels: Vec<StoredLevel>,
    /// Every field in the file.
    pub fields: Vec<StoredField>,
    /// The amrcast version that wrote the file.
    pub writer: String,
}

impl StoredHierarchy {
    /// Cells of all boxes of all levels, per field.
    pub fn total_cells(&self) -> u64 {
        self.levels.iter().flat_map(|l| &l.boxes).map(|b| b.cells()).sum()
    }

    /// The field called `name`, if the file has it.
    pub fn field(&self, name: &str) -> Option<&StoredField> {
        self.fields.iter().find(|f| f.name == name)
    }
}

/// Index offset for a level: zero when its boxes fit in `i32` as they are,
/// else the smallest box corner.
pub fn index_offset(boxes: &[IndexBox]) -> [i64; 3] {
    let fits = boxes.iter().all(|b| {
        let hi = b.hi();
        (0..3).all(|a| b.lo[a] >= i32::MIN as i64 && hi[a] <= i32::MAX as i64)
    });
    if fits || boxes.is_empty() {
        return [0; 3];
    }
    [0, 1, 2].map(|a| boxes.iter().map(|b| b.lo[a]).min().unwrap())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_offsets() {
        assert_eq!(grid_name("density", 0), "density");
        assert_eq!(grid_name("density", 3), "density_level3");
        let b = IndexBox::new([5_000_000_000, 7, 9], [4, 4, 4]);
        assert_eq!(index_offset(&[b]), [5_000_000_000, 7, 9]);
        assert_eq!(index_offset(&[IndexBox::new([1, 2, 3], [4, 4, 4])]), [0; 3]);
    }
}
