//! A bucket index of one level's boxes: the boxes meeting a query box
//! without scanning them all (clustering, brick reconstruction).

use std::collections::HashMap;

use super::IndexBox;

/// A bucket index of one level's boxes, for neighbour queries.
pub struct BoxIndex {
    /// The boxes indexed; [`BoxIndex::query`] returns positions in it.
    pub boxes: Vec<IndexBox>,
    size: i64,
    buckets: HashMap<[i64; 3], Vec<usize>>,
}

impl BoxIndex {
    /// Indexes `boxes` in buckets the size of the largest box edge.
    pub fn new(boxes: Vec<IndexBox>) -> BoxIndex {
        let size = boxes.iter().flat_map(|b| b.dims).max().unwrap_or(1).max(1);
        let mut buckets: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
        for (n, b) in boxes.iter().enumerate() {
            let hi = b.hi();
            let (lo, hi) = (b.lo.map(|v| v.div_euclid(size)), [0, 1, 2].map(|a| (hi[a] - 1).div_euclid(size)));
            for i in lo[0]..=hi[0] {
                for j in lo[1]..=hi[1] {
                    for k in lo[2]..=hi[2] {
                        buckets.entry([i, j, k]).or_default().push(n);
                    }
                }
            }
        }
        BoxIndex { boxes, size, buckets }
    }

    /// Indices of the boxes meeting `q`, ascending.
    pub fn query(&self, q: &IndexBox) -> Vec<usize> {
        let s = self.size;
        let hi = q.hi();
        let (lo, hi) = (q.lo.map(|v| v.div_euclid(s)), [0, 1, 2].map(|a| (hi[a] - 1).div_euclid(s)));
        let mut out = Vec::new();
        for i in lo[0]..=hi[0] {
            for j in lo[1]..=hi[1] {
                for k in lo[2]..=hi[2] {
                    if let Some(v) = self.buckets.get(&[i, j, k]) {
                        out.extend(v.iter().copied().filter(|&n| !self.boxes[n].intersect(q).is_empty()));
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}
