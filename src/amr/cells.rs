//! Cell values by region: the interface the render core reads cells
//! through ([`CellSource`]), and its in-memory implementation
//! ([`HierarchyCells`]); `.vdb` files implement it in
//! [`crate::vdbio::VdbCells`].

use super::{Hierarchy, IndexBox};

/// What a cell source's read fails with (any error type).
pub type CellError = Box<dyn std::error::Error + Send + Sync>;

/// A field the hierarchy does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no field \"{field}\" loaded (have: {have})")]
pub struct MissingField {
    /// The field asked for.
    pub field: String,
    /// The fields loaded, comma-separated.
    pub have: String,
}

/// Where cell values come from: raw values of a part of one box.
pub trait CellSource: Sync {
    /// Fills `out` (x slowest) with the cells `part` of box `b` of level `l`
    /// (`part` lies inside the box).
    fn read(&self, l: usize, b: usize, part: &IndexBox, out: &mut [f32]) -> Result<(), CellError>;
}

/// A field of an in-memory hierarchy as a cell source.
pub struct HierarchyCells<'a> {
    h: &'a Hierarchy,
    /// Position of the field in `h.fields`.
    field: usize,
}

impl<'a> HierarchyCells<'a> {
    /// The cells of field `field` of `h`; [`MissingField`] when `h` has no
    /// such field.
    pub fn new(h: &'a Hierarchy, field: &str) -> Result<Self, MissingField> {
        let i = h
            .fields
            .iter()
            .position(|f| f.info.name == field)
            .ok_or_else(|| MissingField { field: field.into(), have: h.field_names().join(", ") })?;
        Ok(HierarchyCells { h, field: i })
    }
}

impl CellSource for HierarchyCells<'_> {
    fn read(&self, l: usize, b: usize, part: &IndexBox, out: &mut [f32]) -> Result<(), CellError> {
        let bx = &self.h.levels[l].boxes[b];
        let src = &self.h.fields[self.field].levels[l][b];
        let mut o = 0;
        for x in part.lo[0]..part.hi()[0] {
            for y in part.lo[1]..part.hi()[1] {
                let row = bx.offset([x, y, part.lo[2]]);
                let n = part.dims[2] as usize;
                out[o..o + n].copy_from_slice(&src[row..row + n]);
                o += n;
            }
        }
        Ok(())
    }
}
