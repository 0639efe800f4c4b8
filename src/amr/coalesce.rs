//! Boxes of one level merged where they tile a larger box.
//!
//! AMR codes and chopping tools often write a refined region as many small
//! grids side by side (a yt `load_amr_grids` hierarchy cut into 8³ grids,
//! an Enzo level split for load balance). The renderer's cost grows with
//! the bricks a ray crosses, not with the cells, so it renders the union of
//! such grids as the few boxes they tile. The vertex reconstruction is a
//! function of position only (`render/reconstruct.rs`), so a merged box
//! holds exactly the vertex values its parts would.

use super::{BoxIndex, Hierarchy, IndexBox};

/// Per level of `h` (a valid hierarchy), its boxes with those that tile a
/// larger box inside one box of the level below merged into it
/// ([`coalesce_within`] each parent), sorted by lower corner. Merging only
/// within a parent keeps each merged box nested in one box of the merged
/// coarser level, so the kD-tree still separates every level's boxes
/// without cutting them.
pub fn coalesce_levels(h: &Hierarchy) -> Vec<Vec<IndexBox>> {
    let mut out: Vec<Vec<IndexBox>> = Vec::with_capacity(h.levels.len());
    for level in &h.levels {
        let boxes = &level.boxes;
        let parent = match out.last() {
            None => vec![0; boxes.len()],
            Some(parents) => {
                let index = BoxIndex::new(parents.clone());
                let lone = parents.len(); // a box in no one parent merges with nothing
                boxes
                    .iter()
                    .enumerate()
                    .map(|(i, b)| {
                        let c = b.coarsen(level.ratio);
                        index.query(&c).into_iter().find(|&p| parents[p].contains_box(&c)).unwrap_or(lone + i)
                    })
                    .collect()
            }
        };
        out.push(coalesce_within(boxes, &parent));
    }
    out
}

/// `boxes` (of one level: no two overlap) with every pair of the same
/// `group` that shares a whole face merged into one box, repeatedly, until
/// no two do; sorted by lower corner. The result covers exactly the cells
/// of `boxes`.
fn coalesce_within(boxes: &[IndexBox], group: &[usize]) -> Vec<IndexBox> {
    let mut out: Vec<(usize, IndexBox)> = group.iter().copied().zip(boxes.iter().copied()).collect();
    loop {
        let before = out.len();
        for axis in 0..3 {
            out = merge_along(out, axis);
        }
        if out.len() == before {
            break;
        }
    }
    let mut out: Vec<IndexBox> = out.into_iter().map(|(_, b)| b).collect();
    out.sort_unstable_by_key(|b| (b.lo, b.dims));
    out
}

/// One sweep along `axis`: boxes of one group with the same cross-section
/// across it that abut along it, merged into runs.
fn merge_along(mut boxes: Vec<(usize, IndexBox)>, axis: usize) -> Vec<(usize, IndexBox)> {
    let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
    boxes.sort_unstable_by_key(|(g, b)| (*g, b.lo[u], b.lo[w], b.dims[u], b.dims[w], b.lo[axis]));
    let mut out: Vec<(usize, IndexBox)> = Vec::with_capacity(boxes.len());
    for (g, b) in boxes {
        if let Some((lg, last)) = out.last_mut() {
            let same_section = [u, w].iter().all(|&c| last.lo[c] == b.lo[c] && last.dims[c] == b.dims[c]);
            if *lg == g && same_section && last.hi()[axis] == b.lo[axis] {
                last.dims[axis] += b.dims[axis];
                continue;
            }
        }
        out.push((g, b));
    }
    out
}

/// `h` with every box cut into boxes of at most `edge` cells per axis,
/// field data copied: what tools that cut a level into grids for load
/// balance write (the inverse of [`coalesce_levels`], for tests and benchmarks).
pub fn chop(h: &Hierarchy, edge: i64) -> Hierarchy {
    assert!(edge > 0, "chop: edge must be positive");
    let mut out = h.clone();
    for (l, level) in h.levels.iter().enumerate() {
        let mut boxes = Vec::new();
        let mut data: Vec<Vec<Vec<f32>>> = vec![Vec::new(); h.fields.len()];
        for (b, bx) in level.boxes.iter().enumerate() {
            let starts = |a: usize| (bx.lo[a]..bx.hi()[a]).step_by(edge as usize);
            for x in starts(0) {
                for y in starts(1) {
                    for z in starts(2) {
                        let lo = [x, y, z];
                        let part = IndexBox::new(lo, [0, 1, 2].map(|a| edge.min(bx.hi()[a] - lo[a])));
                        for (f, field) in h.fields.iter().enumerate() {
                            let values = &field.levels[l][b];
                            let mut v = Vec::with_capacity(part.cells() as usize);
                            for i in part.lo[0]..part.hi()[0] {
                                for j in part.lo[1]..part.hi()[1] {
                                    let row = bx.offset([i, j, part.lo[2]]);
                                    v.extend_from_slice(&values[row..row + part.dims[2] as usize]);
                                }
                            }
                            data[f].push(v);
                        }
                        boxes.push(part);
                    }
                }
            }
        }
        out.levels[l].boxes = boxes;
        for (f, d) in data.into_iter().enumerate() {
            out.fields[f].levels[l] = d;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// All of `boxes` as one group.
    fn coalesce(boxes: &[IndexBox]) -> Vec<IndexBox> {
        coalesce_within(boxes, &vec![0; boxes.len()])
    }

    fn cells(boxes: &[IndexBox]) -> Vec<[i64; 3]> {
        let mut out = Vec::new();
        for b in boxes {
            for x in b.lo[0]..b.hi()[0] {
                for y in b.lo[1]..b.hi()[1] {
                    for z in b.lo[2]..b.hi()[2] {
                        out.push([x, y, z]);
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }

    #[test]
    fn a_chopped_box_becomes_the_box_again() {
        let mut parts = Vec::new();
        for x in (0..24).step_by(8) {
            for y in (4..20).step_by(8) {
                for z in (0..12).step_by(4) {
                    parts.push(IndexBox::new([x, y, z], [8, 8, 4]));
                }
            }
        }
        parts.reverse();
        assert_eq!(coalesce(&parts), vec![IndexBox::new([0, 4, 0], [24, 16, 12])]);
    }

    #[test]
    fn boxes_that_do_not_tile_a_box_keep_their_cells_and_never_overlap() {
        // An L of three boxes, a box touching along part of a face, a
        // box apart, a column of different widths.
        let boxes = [
            IndexBox::new([0, 0, 0], [4, 4, 4]),
            IndexBox::new([4, 0, 0], [4, 4, 4]),
            IndexBox::new([0, 4, 0], [4, 4, 4]),
            IndexBox::new([8, 0, 0], [2, 3, 4]),
            IndexBox::new([20, 20, 20], [1, 1, 1]),
            IndexBox::new([0, 0, 4], [8, 4, 2]),
            IndexBox::new([0, 0, 6], [8, 2, 2]),
        ];
        let merged = coalesce(&boxes);
        assert_eq!(cells(&merged), cells(&boxes));
        let all = cells(&merged);
        assert!(all.windows(2).all(|w| w[0] != w[1]), "no cell twice");
        // The 2×1 row of cubes and the slab above it merge (8×4×6); the L's
        // third box, the partial neighbour, the lone cell and the narrower
        // slab stay.
        assert!(merged.contains(&IndexBox::new([0, 0, 0], [8, 4, 6])), "{merged:?}");
        assert_eq!(merged.len(), 5, "{merged:?}");
    }
}
