//! kD-tree build and per-view ordering time against the number of grids, on
//! `synthetic:turbulence:N` (tools/bench-kdtree; docs/performance.md).
//!
//! Usage: cargo run --release --example kdtree_scale -- N [N ...]
//! Prints one Markdown table row per N: boxes, cells, generation time, build
//! time (median of 3), bricks, and the median and max ordering time over 16
//! views (8 viewpoints, 8 directions).

use std::time::Instant;

use amrcast::amr::{synthetic, Selection};
use amrcast::render::kdtree::{KdTree, View};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let ns: Vec<i64> = std::env::args().skip(1).map(|a| a.parse().expect("N must be an integer")).collect();
    println!("| N | boxes | cells | generate (s) | kD build (s, median of 3) | bricks | order per view (ms, median / max of 16) | build µs per box |");
    println!("|---|---|---|---|---|---|---|---|");
    for n in ns {
        let t0 = Instant::now();
        let h = synthetic::generate(&format!("turbulence:{n}"), &Selection::all()).unwrap();
        let gen = t0.elapsed().as_secs_f64();
        let boxes: usize = h.levels.iter().map(|l| l.boxes.len()).sum();
        let mut builds = Vec::new();
        let mut tree = None;
        for _ in 0..3 {
            let t = Instant::now();
            let k = KdTree::build(&h);
            builds.push(t.elapsed().as_secs_f64());
            tree = Some(k);
        }
        let tree = tree.unwrap();
        let mut orders = Vec::new();
        for i in 0..8 {
            let a = i as f64 * 0.785;
            for view in [
                View::Point([0.5 + 1.7 * a.cos(), 0.5 + 0.4 * (i as f64 - 3.5) / 3.5, 0.5 + 1.7 * a.sin()]),
                View::Direction([a.cos(), 0.3, a.sin()]),
            ] {
                let t = Instant::now();
                let o = tree.order(view, true);
                orders.push(t.elapsed().as_secs_f64() * 1e3);
                assert_eq!(o.len(), tree.bricks().len());
            }
        }
        let b = median(builds);
        let max = orders.iter().cloned().fold(0.0, f64::max);
        println!(
            "| {n} | {boxes} | {:.2e} | {gen:.2} | {b:.3} | {} | {:.2} / {max:.2} | {:.1} |",
            h.total_cells() as f64,
            tree.bricks().len(),
            median(orders),
            b * 1e6 / boxes as f64
        );
    }
}
