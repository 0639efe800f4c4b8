//! The AMR hierarchy model: a domain, levels of boxes in each level's own
//! index space, and cell-centred fields stored per (field, level, box).
//!
//! Conventions (shared by every reader and writer):
//! - Level 0 covers the domain with `domain_dims` cells; level `l` refines
//!   level `l-1` by `levels[l].ratio` along every axis.
//! - A box is `lo .. lo + dims` (half-open) in its level's index space;
//!   cell `(i, j, k)` of level `l` has centre
//!   `domain_left + (i + 0.5) * cell_size(l)`.
//! - Field values of a box are stored C order, x slowest, z fastest
//!   (`((i * ny) + j) * nz + k`), as in GDF and OpenVDB's dense layout.
//! - Coarse cells under finer boxes are kept (as GDF and AMReX keep them).

use std::fmt;

/// An axis-aligned box of cells in one level's index space.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct IndexBox {
    /// The first cell (inclusive).
    pub lo: [i64; 3],
    /// Cells along each axis (all positive).
    pub dims: [i64; 3],
}

impl IndexBox {
    /// The box of `dims` cells starting at cell `lo`.
    pub fn new(lo: [i64; 3], dims: [i64; 3]) -> Self {
        IndexBox { lo, dims }
    }

    /// One past the last cell.
    pub fn hi(&self) -> [i64; 3] {
        [self.lo[0] + self.dims[0], self.lo[1] + self.dims[1], self.lo[2] + self.dims[2]]
    }

    /// The number of cells (0 for an empty box).
    pub fn cells(&self) -> u64 {
        self.dims.iter().map(|&d| d.max(0) as u64).product()
    }

    /// True when some axis has no cells.
    pub fn is_empty(&self) -> bool {
        self.dims.iter().any(|&d| d <= 0)
    }

    /// The common part of two boxes (possibly empty).
    pub fn intersect(&self, o: &IndexBox) -> IndexBox {
        let (a, b) = (self.hi(), o.hi());
        let lo = [0, 1, 2].map(|i| self.lo[i].max(o.lo[i]));
        let dims = [0, 1, 2].map(|i| (a[i].min(b[i]) - lo[i]).max(0));
        IndexBox { lo, dims }
    }

    /// True when every cell of `o` lies in this box (an empty `o` placed
    /// inside counts).
    pub fn contains_box(&self, o: &IndexBox) -> bool {
        let (a, b) = (self.hi(), o.hi());
        (0..3).all(|i| o.lo[i] >= self.lo[i] && b[i] <= a[i])
    }

    /// The smallest box of the coarser level (ratio `r`) covering this one.
    pub fn coarsen(&self, r: i64) -> IndexBox {
        let hi = self.hi();
        let lo = self.lo.map(|v| v.div_euclid(r));
        let dims = [0, 1, 2].map(|i| (hi[i] + r - 1).div_euclid(r) - lo[i]);
        IndexBox { lo, dims }
    }

    /// This box on the finer level (ratio `r`).
    pub fn refine(&self, r: i64) -> IndexBox {
        IndexBox { lo: self.lo.map(|v| v * r), dims: self.dims.map(|v| v * r) }
    }

    /// Offset of cell `(i, j, k)` (absolute level indices) in this box's values.
    pub fn offset(&self, c: [i64; 3]) -> usize {
        let (i, j, k) = (c[0] - self.lo[0], c[1] - self.lo[1], c[2] - self.lo[2]);
        ((i * self.dims[1] + j) * self.dims[2] + k) as usize
    }
}

impl fmt::Display for IndexBox {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let h = self.hi();
        write!(f, "[{}..{}, {}..{}, {}..{}]", self.lo[0], h[0] - 1, self.lo[1], h[1] - 1, self.lo[2], h[2] - 1)
    }
}

/// One refinement level: its ratio to the level below and its boxes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Level {
    /// Refinement relative to the next coarser level (1 for level 0).
    pub ratio: i64,
    /// The level's boxes in its own index space; they do not overlap.
    pub boxes: Vec<IndexBox>,
}

/// A field's name and units as the source gave them.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FieldInfo {
    /// The name selections and scene files use (`density`, `temp`, ...).
    pub name: String,
    /// Units string ("g/cm**3", "code_density", "" when unknown).
    pub units: String,
}

/// Values of one field: `levels[l][b]` holds box `b` of level `l`.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Name and units.
    pub info: FieldInfo,
    /// Per level, per box of [`Level::boxes`], the box's cell values in C
    /// order (x slowest, see the module doc).
    pub levels: Vec<Vec<Vec<f32>>>,
}

/// Problems a hierarchy can have; every reader validates before returning.
#[derive(Debug, Clone, PartialEq)]
pub enum HierarchyError {
    /// The domain edges or dimensions are invalid, there are no levels, or a
    /// level's index space overflows 64 bits; says which.
    Domain(String),
    /// A box is empty or reaches outside its level's domain.
    BoxOutsideDomain {
        /// The level (0 = coarsest).
        level: usize,
        /// The box's position in the level's [`Level::boxes`].
        index: usize,
        /// The box, in the level's index space.
        bx: IndexBox,
        /// The level's whole domain, in the same index space.
        domain: IndexBox,
    },
    /// Two boxes of one level share cells.
    Overlap {
        /// The level (0 = coarsest).
        level: usize,
        /// Position of the first box in [`Level::boxes`] (`a < b`).
        a: usize,
        /// Position of the second box.
        b: usize,
        /// Box `a`.
        a_box: IndexBox,
        /// Box `b`.
        b_box: IndexBox,
    },
    /// A box covers coarse cells that no box of the next coarser level holds.
    NotNested {
        /// The level of the box (at least 1).
        level: usize,
        /// The box's position in the level's [`Level::boxes`].
        index: usize,
        /// The box, in the level's index space.
        bx: IndexBox,
        /// How many of the coarse cells under the box no coarse box holds.
        uncovered_coarse_cells: u64,
    },
    /// A level above 0 refines by less than 2.
    BadRatio {
        /// The level (at least 1).
        level: usize,
        /// Its ratio as given.
        ratio: i64,
    },
    /// A field's box holds a different number of values than the box has cells.
    DataShape {
        /// The field's name.
        field: String,
        /// The level (0 = coarsest).
        level: usize,
        /// The box's position in the level's [`Level::boxes`].
        index: usize,
        /// The box's cell count.
        expected: usize,
        /// The number of values the field holds for the box.
        found: usize,
    },
    /// Two fields have the same name (a render or a `.vdb` could take
    /// either).
    DuplicateField {
        /// The name.
        name: String,
    },
}

impl fmt::Display for HierarchyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use HierarchyError::*;
        match self {
            Domain(m) => write!(f, "invalid domain: {m}"),
            BoxOutsideDomain { level, index, bx, domain } => {
                write!(f, "level {level} box {index} {bx} lies outside the level's domain {domain}")
            }
            Overlap { level, a, b, a_box, b_box } => write!(
                f,
                "level {level}: boxes {a} {a_box} and {b} {b_box} overlap ({} shared cells)",
                a_box.intersect(b_box).cells()
            ),
            NotNested { level, index, bx, uncovered_coarse_cells } => write!(
                f,
                "level {level} box {index} {bx} is not nested in level {}: {uncovered_coarse_cells} of the coarse cells under it belong to no level-{} box",
                level - 1,
                level - 1
            ),
            BadRatio { level, ratio } => write!(f, "level {level} has refinement ratio {ratio}; expected an integer >= 2"),
            DuplicateField { name } => {
                write!(f, "two fields are named \"{name}\"; field names must be unique (a render or a .vdb would take either)")
            }
            DataShape { field, level, index, expected, found } => write!(
                f,
                "field \"{field}\" level {level} box {index}: {found} values, expected {expected} (the box's cell count)"
            ),
        }
    }
}

impl std::error::Error for HierarchyError {}

/// A whole AMR dataset (or the part of it a render asked for).
#[derive(Debug, Clone, PartialEq)]
pub struct Hierarchy {
    /// The domain's lower corner, in `length_unit`.
    pub domain_left: [f64; 3],
    /// The domain's upper corner, in `length_unit`; above `domain_left` on
    /// every axis.
    pub domain_right: [f64; 3],
    /// Level-0 cells along each axis.
    pub domain_dims: [i64; 3],
    /// What a unit of position means ("code_length", "cm", ...).
    pub length_unit: String,
    /// Level 0 first; level 0 has ratio 1.
    pub levels: Vec<Level>,
    /// The fields loaded, each with values on every box of every level.
    pub fields: Vec<Field>,
    /// Where the data came from ("gdf", "amrex", "synthetic:gauss", ...).
    pub source: String,
}

impl Hierarchy {
    /// Product of the ratios from level 0 up to `level`.
    pub fn refinement(&self, level: usize) -> i64 {
        self.levels[1..=level].iter().map(|l| l.ratio).product()
    }

    /// The whole domain in `level`'s index space.
    pub fn level_domain(&self, level: usize) -> IndexBox {
        let r = self.refinement(level);
        IndexBox::new([0; 3], self.domain_dims.map(|d| d * r))
    }

    /// Cell edge lengths of `level`.
    pub fn cell_size(&self, level: usize) -> [f64; 3] {
        let d = self.level_domain(level).dims;
        [0, 1, 2].map(|a| (self.domain_right[a] - self.domain_left[a]) / d[a] as f64)
    }

    /// Lower corner of cell `lo` of `level` (the box's left edge).
    pub fn left_edge(&self, level: usize, lo: [i64; 3]) -> [f64; 3] {
        let h = self.cell_size(level);
        [0, 1, 2].map(|a| self.domain_left[a] + lo[a] as f64 * h[a])
    }

    /// The field called `name`, if loaded.
    pub fn field(&self, name: &str) -> Option<&Field> {
        self.fields.iter().find(|f| f.info.name == name)
    }

    /// The loaded fields' names, in order.
    pub fn field_names(&self) -> Vec<&str> {
        self.fields.iter().map(|f| f.info.name.as_str()).collect()
    }

    /// Cells of all boxes of all levels (covered coarse cells included).
    pub fn total_cells(&self) -> u64 {
        self.levels.iter().flat_map(|l| &l.boxes).map(|b| b.cells()).sum()
    }

    /// Keeps only levels `0..=max_level` (fields included).
    pub fn truncate_levels(&mut self, max_level: usize) {
        self.levels.truncate(max_level + 1);
        for f in &mut self.fields {
            f.levels.truncate(max_level + 1);
        }
    }

    /// Checks the domain, ratios, boxes (inside the domain, no overlap within
    /// a level, each box nested in the coarser level's coverage) and that
    /// every field has one value per cell.
    pub fn validate(&self) -> Result<(), HierarchyError> {
        for a in 0..3 {
            if !(self.domain_left[a].is_finite() && self.domain_right[a].is_finite())
                || self.domain_right[a] <= self.domain_left[a]
            {
                return Err(HierarchyError::Domain(format!(
                    "edges {:?}..{:?} must be finite with left < right on every axis",
                    self.domain_left, self.domain_right
                )));
            }
            if self.domain_dims[a] <= 0 {
                return Err(HierarchyError::Domain(format!("dimensions {:?} must be positive", self.domain_dims)));
            }
        }
        if self.levels.is_empty() {
            return Err(HierarchyError::Domain("no levels".into()));
        }
        let mut r: i64 = 1;
        for (l, level) in self.levels.iter().enumerate() {
            if l > 0 {
                if level.ratio < 2 {
                    return Err(HierarchyError::BadRatio { level: l, ratio: level.ratio });
                }
                r = r
                    .checked_mul(level.ratio)
                    .ok_or_else(|| HierarchyError::Domain(format!("level {l}: index space overflows 64 bits")))?;
                self.domain_dims.iter().try_for_each(|d| {
                    d.checked_mul(r)
                        .map(|_| ())
                        .ok_or_else(|| HierarchyError::Domain(format!("level {l}: index space overflows 64 bits")))
                })?;
            }
            let domain = self.level_domain(l);
            for (i, b) in level.boxes.iter().enumerate() {
                if b.is_empty() || !domain.contains_box(b) {
                    return Err(HierarchyError::BoxOutsideDomain { level: l, index: i, bx: *b, domain });
                }
            }
            check_overlaps(l, &level.boxes)?;
            if l > 0 {
                // Indexed: 10⁵ boxes a level against all of the level below
                // would be 10¹⁰ intersections.
                let coarse = super::BoxIndex::new(self.levels[l - 1].boxes.clone());
                for (i, b) in level.boxes.iter().enumerate() {
                    let c = b.coarsen(level.ratio);
                    // Coarse boxes do not overlap, so the covered volume is
                    // the sum of the intersections.
                    let covered: u64 =
                        coarse.query(&c).into_iter().map(|k| coarse.boxes[k].intersect(&c).cells()).sum();
                    if covered < c.cells() {
                        return Err(HierarchyError::NotNested {
                            level: l,
                            index: i,
                            bx: *b,
                            uncovered_coarse_cells: c.cells() - covered,
                        });
                    }
                }
            }
        }
        for (k, f) in self.fields.iter().enumerate() {
            if self.fields[..k].iter().any(|g| g.info.name == f.info.name) {
                return Err(HierarchyError::DuplicateField { name: f.info.name.clone() });
            }
        }
        for f in &self.fields {
            for (l, level) in self.levels.iter().enumerate() {
                let data = f.levels.get(l).map(|v| v.as_slice()).unwrap_or(&[]);
                for (i, b) in level.boxes.iter().enumerate() {
                    let found = data.get(i).map_or(0, |v| v.len());
                    if found as u64 != b.cells() {
                        return Err(HierarchyError::DataShape {
                            field: f.info.name.clone(),
                            level: l,
                            index: i,
                            expected: b.cells() as usize,
                            found,
                        });
                    }
                }
            }
        }
        Ok(())
    }
}

/// Overlap test by sweeping boxes sorted on their x start: O(n log n + k).
fn check_overlaps(level: usize, boxes: &[IndexBox]) -> Result<(), HierarchyError> {
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by_key(|&i| boxes[i].lo[0]);
    for (n, &a) in order.iter().enumerate() {
        let a_hi = boxes[a].hi()[0];
        for &b in &order[n + 1..] {
            if boxes[b].lo[0] >= a_hi {
                break;
            }
            if !boxes[a].intersect(&boxes[b]).is_empty() {
                let (a, b) = (a.min(b), a.max(b));
                return Err(HierarchyError::Overlap { level, a, b, a_box: boxes[a], b_box: boxes[b] });
            }
        }
    }
    Ok(())
}

/// Which part of a dataset to load.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// Field names to load; `None` loads every field.
    pub fields: Option<Vec<String>>,
    /// The finest level to load; `None` loads all.
    pub max_level: Option<usize>,
}

impl Selection {
    /// Every field and every level.
    pub fn all() -> Self {
        Selection::default()
    }

    /// True when `level` is at or below `max_level`.
    pub fn wants_level(&self, level: usize) -> bool {
        self.max_level.is_none_or(|m| level <= m)
    }

    /// The requested fields in the requested order, checked against what the
    /// source has; an error names the missing field and the available ones.
    pub fn pick_fields(&self, available: &[String], source: &str) -> anyhow::Result<Vec<String>> {
        match &self.fields {
            None => Ok(available.to_vec()),
            Some(want) => {
                for w in want {
                    if !available.contains(w) {
                        anyhow::bail!(
                            "{source}: no field \"{w}\" (available: {})",
                            if available.is_empty() { "none".to_string() } else { available.join(", ") }
                        );
                    }
                }
                Ok(want.clone())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_level() -> Hierarchy {
        Hierarchy {
            domain_left: [0.0; 3],
            domain_right: [1.0; 3],
            domain_dims: [8, 8, 8],
            length_unit: "code_length".into(),
            levels: vec![
                Level { ratio: 1, boxes: vec![IndexBox::new([0; 3], [8; 3])] },
                Level {
                    ratio: 2,
                    boxes: vec![IndexBox::new([3, 5, 1], [6, 4, 9]), IndexBox::new([9, 5, 1], [2, 2, 2])],
                },
            ],
            fields: vec![],
            source: "test".into(),
        }
    }

    #[test]
    fn valid_hierarchy_passes() {
        two_level().validate().unwrap();
    }

    #[test]
    fn overlap_is_reported() {
        let mut h = two_level();
        h.levels[1].boxes[1] = IndexBox::new([8, 5, 1], [2, 2, 2]);
        let e = h.validate().unwrap_err();
        assert!(matches!(e, HierarchyError::Overlap { level: 1, a: 0, b: 1, .. }), "{e}");
    }

    #[test]
    fn unnested_child_is_reported() {
        let mut h = two_level();
        h.levels[0].boxes = vec![IndexBox::new([0; 3], [4, 8, 8]), IndexBox::new([5, 0, 0], [3, 8, 8])];
        // Level-1 box 0 spans coarse x = 1..4, and coarse x = 4 has no box.
        let e = h.validate().unwrap_err();
        assert!(matches!(e, HierarchyError::NotNested { level: 1, index: 0, .. }), "{e}");
    }

    #[test]
    fn box_outside_domain_is_reported() {
        let mut h = two_level();
        h.levels[1].boxes[1] = IndexBox::new([15, 5, 1], [2, 2, 2]);
        assert!(matches!(h.validate().unwrap_err(), HierarchyError::BoxOutsideDomain { level: 1, .. }));
    }

    #[test]
    fn coarsen_rounds_outwards() {
        let b = IndexBox::new([3, -3, 4], [6, 2, 4]);
        assert_eq!(b.coarsen(2), IndexBox::new([1, -2, 2], [4, 2, 2]));
        assert_eq!(b.coarsen(4), IndexBox::new([0, -1, 1], [3, 1, 1]));
    }

    #[test]
    fn cell_size_uses_the_level_refinement() {
        let mut h = two_level();
        h.levels.push(Level { ratio: 4, boxes: vec![IndexBox::new([24, 24, 8], [4, 4, 4])] });
        assert_eq!(h.refinement(2), 8);
        assert_eq!(h.cell_size(2), [1.0 / 64.0; 3]);
        h.validate().unwrap();
    }
}
