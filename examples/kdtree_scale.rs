//! kD-tree build and per-view ordering time against the number of grids, on
//! `synthetic:turbulence:N` (tools/bench-kdtree; docs/performance.md).
//!
//! Usage: cargo run --release --example kdtree_scale -- N|FILE.vdb [...]
//! Each argument is `synthetic:turbulence:N` or the geometry of a `.vdb`
//! (its boxes only; no field data is read). Prints one Markdown table row per
//! argument: boxes, cells, generation time, build time (median of 5), bricks,
//! the tree's heap size, and the median and max of the ordering time (each
//! view's median of 3 passes) over 8 viewpoints around the box and over 8 view
//! directions. A second table gives, per argument, boxes and bricks per level
//! and how thin the bricks are: a histogram of each brick's shortest edge in
//! cells of its own level (below 1: part of a cell, where a finer box's face
//! cuts a coarse cell).

use std::time::Instant;

use std::path::Path;

use amrcast::amr::{synthetic, Hierarchy, Selection};
use amrcast::geom::View;
use amrcast::render::kdtree::KdTree;
use amrcast::vdbio::VdbCells;

/// Upper ends of the shortest-edge histogram's bins (cells of the brick's level).
const EDGE_BINS: [f64; 7] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, f64::INFINITY];

/// The second table's row: boxes and bricks per level, the shortest-edge
/// histogram and its median.
fn brick_row(name: &str, h: &Hierarchy, tree: &KdTree) -> String {
    let finest = h.levels.len() - 1;
    let mut per_level = vec![0usize; h.levels.len()];
    let mut bins = [0usize; EDGE_BINS.len()];
    let mut edges = Vec::with_capacity(tree.bricks().len());
    for b in tree.bricks() {
        per_level[b.level] += 1;
        let r = (h.refinement(finest) / h.refinement(b.level)) as f64;
        let e = b.region.dims.iter().map(|&d| d as f64 / r).fold(f64::INFINITY, f64::min);
        bins[EDGE_BINS.iter().position(|&top| e < top).expect("the last bin is open")] += 1;
        edges.push(e);
    }
    let levels = |v: Vec<usize>| v.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(" / ");
    let boxes = levels(h.levels.iter().map(|l| l.boxes.len()).collect());
    let n = tree.bricks().len().max(1) as f64;
    let hist: Vec<String> = bins.iter().map(|&c| format!("{:.1}", 100.0 * c as f64 / n)).collect();
    format!("| {name} | {boxes} | {} | {} | {:.1} |", levels(per_level), hist.join(" | "), median(edges))
}

/// `synthetic:turbulence:N` for an integer argument, else a `.vdb`'s geometry.
fn load(arg: &str) -> (String, Hierarchy) {
    match arg.parse::<i64>() {
        Ok(n) => (n.to_string(), synthetic::generate(&format!("turbulence:{n}"), &Selection::all()).unwrap()),
        Err(_) => {
            let (h, _) = VdbCells::open(Path::new(arg), "density", &Selection::all()).unwrap_or_else(|e| {
                panic!("{arg}: not an integer N, and not a readable .vdb with a density field: {e:#}")
            });
            (arg.to_string(), h)
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut brick_rows = Vec::new();
    println!("| N | boxes | cells | generate (s) | kD build (s, median of 5) | bricks | tree (MB) | order, 8 viewpoints (ms, median / max) | order, 8 directions (ms, median / max) | build µs per box |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for arg in &args {
        let t0 = Instant::now();
        let (n, h) = load(arg);
        let gen = t0.elapsed().as_secs_f64();
        let boxes: usize = h.levels.iter().map(|l| l.boxes.len()).sum();
        let mut builds = Vec::new();
        let mut tree = None;
        for _ in 0..5 {
            // The previous tree is dropped first, as a program building one would.
            drop(tree.take());
            let t = Instant::now();
            let k = KdTree::build(&h);
            builds.push(t.elapsed().as_secs_f64());
            tree = Some(k);
        }
        let tree = tree.unwrap();
        let mut views = Vec::new();
        for i in 0..8 {
            let a = i as f64 * 0.785;
            views.push(View::Point([0.5 + 1.7 * a.cos(), 0.5 + 0.4 * (i as f64 - 3.5) / 3.5, 0.5 + 1.7 * a.sin()]));
            views.push(View::Direction([a.cos(), 0.3, a.sin()]));
        }
        let orders: Vec<f64> = views
            .iter()
            .map(|&view| {
                median(
                    (0..3)
                        .map(|_| {
                            let t = Instant::now();
                            let o = tree.order(view, true);
                            let ms = t.elapsed().as_secs_f64() * 1e3;
                            assert_eq!(o.len(), tree.bricks().len());
                            ms
                        })
                        .collect(),
                )
            })
            .collect();
        let b = median(builds);
        // Viewpoints and directions alternate in `views`.
        let kind = |k: usize| -> (f64, f64) {
            let v: Vec<f64> = orders.iter().skip(k).step_by(2).copied().collect();
            (median(v.clone()), v.iter().cloned().fold(0.0, f64::max))
        };
        let ((pm, px), (dm, dx)) = (kind(0), kind(1));
        println!(
            "| {n} | {boxes} | {:.2e} | {gen:.2} | {b:.3} | {} | {:.0} | {pm:.2} / {px:.2} | {dm:.2} / {dx:.2} | {:.1} |",
            h.total_cells() as f64,
            tree.bricks().len(),
            tree.bytes() as f64 / 1e6,
            b * 1e6 / boxes as f64
        );
        brick_rows.push(brick_row(&n, &h, &tree));
    }
    println!();
    println!("| N | boxes per level | bricks per level | shortest edge < 1 cell (%) | 1–2 | 2–4 | 4–8 | 8–16 | 16–32 | ≥ 32 | median shortest edge (cells) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for r in brick_rows {
        println!("{r}");
    }
}
