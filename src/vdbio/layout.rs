//! What a `.vdb` written by amrcast contains besides voxels: the grid naming
//! and the hierarchy record kept in the file metadata.

use serde::{Deserialize, Serialize};

use crate::amr::{FieldStats, Hierarchy, IndexBox};

/// File metadata key of the JSON hierarchy record.
pub const HIERARCHY_KEY: &str = "amrcast_hierarchy";
pub const FORMAT_NAME: &str = "amrcast-hierarchy";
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
    pub scale: f64,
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

    pub fn to_world(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|a| (p[a] - self.offset[a]) * self.scale)
    }

    pub fn to_position(&self, w: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|a| w[a] / self.scale + self.offset[a])
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredLevel {
    pub ratio: i64,
    /// Subtracted from AMR indices to get OpenVDB (32-bit) indices; zero
    /// unless the level's index space outgrows `i32`.
    pub index_offset: [i64; 3],
    pub cell_size: [f64; 3],
    pub boxes: Vec<IndexBox>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredField {
    pub name: String,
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
    pub format: String,
    pub version: u32,
    pub source: String,
    pub domain_left: [f64; 3],
    pub domain_right: [f64; 3],
    pub domain_dims: [i64; 3],
    pub length_unit: String,
    pub world: WorldMap,
    pub levels: Vec<StoredLevel>,
    pub fields: Vec<StoredField>,
    /// The amrcast version that wrote the file.
    pub writer: String,
}

impl StoredHierarchy {
    pub fn total_cells(&self) -> u64 {
        self.levels.iter().flat_map(|l| &l.boxes).map(|b| b.cells()).sum()
    }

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
