//! kD-tree build and per-view ordering time against the number of grids, on
//! `synthetic:turbulence:N` (tools/bench-kdtree; docs/performance.md).
//!
//! Usage: cargo run --release --example kdtree_scale -- N [N ...]
//! Prints one Markdown table row per N: boxes, cells, generation time, build
//! time (median of 5), bricks, the tree's heap size, and the median and max
//! of the ordering time (each view's median of 3 passes) over 8 viewpoints
//! around the box and over 8 view directions.

use std::time::Instant;

use amrcast::amr::{synthetic, Selection};
use amrcast::geom::View;
use amrcast::render::kdtree::KdTree;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let ns: Vec<i64> = std::env::args().skip(1).map(|a| a.parse().expect("N must be an integer")).collect();
    println!("| N | boxes | cells | generate (s) | kD build (s, median of 5) | bricks | tree (MB) | order, 8 viewpoints (ms, median / max) | order, 8 directions (ms, median / max) | build µs per box |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for n in ns {
        let t0 = Instant::now();
        let h = synthetic::generate(&format!("turbulence:{n}"), &Selection::all()).unwrap();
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
    }
}
