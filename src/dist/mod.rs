//! Distributed rendering (docs/mpi.md): how the bricks of the kD-tree are
//! shared among ranks, and in which order their images are composited.
//!
//! Everything here is plain Rust, so decompositions and compositing
//! schedules are tested in one process ([`render_local`]) against the
//! serial render; the MPI glue that runs them across processes is
//! `app::mpi` (behind the `mpi` cargo feature).

pub mod composite;

use crate::camera::Camera;
use crate::geom::View;
use crate::render::kdtree::KdTree;
use crate::render::{Integrator, RayResult, Volume};
use composite::{Method, Schedule};

/// How the work of a render is shared among ranks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decomposition {
    /// View-dependent: the view's front-to-back brick order cut into
    /// contiguous chunks of equal estimated cost; rank k gets chunk k
    /// (rank 0 nearest). Bricks are built for each view.
    Chunks,
    /// View-independent: breadth-first subtrees of the kD-tree, one per
    /// rank, built once and kept resident; composited in the view's order
    /// of the subtrees.
    Subtrees,
    /// Whole frames: rank k of N renders every N-th frame on its own (the
    /// `--shard` machinery), with no compositing.
    Frames,
}

/// The breadth-first subtree decomposition over `n` ranks.
#[derive(Debug, Clone)]
pub struct Subtrees {
    /// Subtree root node of each rank (fewer than the ranks if the tree has
    /// fewer leaves; the other ranks render nothing).
    pub roots: Vec<u32>,
    /// The number of ranks shared among.
    pub ranks: usize,
}

impl Subtrees {
    /// Expands `tree` breadth first into at most `ranks` subtrees, one per
    /// rank ([`KdTree::breadth_first_subtrees`]).
    pub fn new(tree: &KdTree, ranks: usize) -> Subtrees {
        Subtrees { roots: tree.breadth_first_subtrees(ranks), ranks }
    }

    /// The bricks rank `rank` owns.
    pub fn part(&self, tree: &KdTree, rank: usize) -> Vec<u32> {
        self.roots.get(rank).map(|&r| tree.bricks_under(r)).unwrap_or_default()
    }

    /// Ranks front to back for `view` (ranks without a subtree, whose
    /// images are clear, last).
    pub fn order(&self, tree: &KdTree, view: View) -> Vec<usize> {
        let mut order: Vec<usize> = tree
            .order_subtrees(&self.roots, view)
            .into_iter()
            .map(|node| self.roots.iter().position(|&r| r == node).expect("a root of the decomposition"))
            .collect();
        order.extend(self.roots.len()..self.ranks);
        order
    }
}

/// Each rank's bricks for `view` and the ranks front to back, for the
/// compositing decompositions.
pub fn split(tree: &KdTree, d: Decomposition, view: View, ranks: usize) -> (Vec<Vec<u32>>, Vec<usize>) {
    match d {
        Decomposition::Chunks => (tree.cost_chunks(view, ranks), (0..ranks).collect()),
        Decomposition::Subtrees => {
            let s = Subtrees::new(tree, ranks);
            ((0..ranks).map(|k| s.part(tree, k)).collect(), s.order(tree, view))
        }
        Decomposition::Frames => panic!("the frames decomposition does not split a view"),
    }
}

/// A distributed render of one view simulated in this process: every
/// rank's part traced with `render::trace_part`, then composited with the
/// schedule `method` exactly as the ranks would.
pub fn render_local(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    depth_tau: f64,
    d: Decomposition,
    method: Method,
    ranks: usize,
) -> anyhow::Result<Vec<RayResult>> {
    let (parts, order) = split(&vol.tree, d, cam.view(), ranks);
    let images = parts
        .iter()
        .map(|p| crate::render::trace_part(vol, cam, it, depth_tau, p, None, false))
        .collect::<crate::render::Result<Vec<_>>>()?;
    let pixels = cam.resolution[0] * cam.resolution[1];
    Ok(Schedule::new(method, &order, pixels).run_local(images))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amr::{synthetic, Selection};
    use crate::camera::{Frame, Lens, Perspective, Planar};
    use crate::transfer::{TransferFunction, TransferSpec};

    fn volume() -> Volume {
        let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
        let spec: TransferSpec = toml::from_str(
            r#"scale = "log"
range = [-3.5, 3.5]
layers = [{ center = -2.0, width = 1.0, color = [0.3, 0.4, 1.0], emission = 0.5, absorption = 0.3 },
          { center = 0.0, width = 0.5, color = [1.0, 0.6, 0.3], emission = 3.0, absorption = 2.0 },
          { center = 2.0, width = 0.4, color = [0.6, 0.8, 1.0], emission = 10.0, absorption = 3.0 }]"#,
        )
        .unwrap();
        crate::render::prepare(&h, "density", TransferFunction::from_spec(&spec).unwrap()).unwrap()
    }

    fn cameras() -> Vec<Camera> {
        let planar = Camera::new(
            Lens::Planar(Planar {
                focus: [0.5, 0.5, 0.5],
                frame: Frame::new([-0.3, 0.4, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                width: [1.3, 1.3, 3.0],
            }),
            [20, 17],
        );
        // Inside the volume, so subtrees lie on all sides of the viewpoint.
        let persp = Camera::new(
            Lens::Perspective(Perspective {
                position: [0.55, 0.45, 0.62],
                frame: Frame::new([0.1, 0.2, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                focal_length: 8.0,
                aperture: [20.0, 16.0],
                aperture_offset: [0.0, 0.0],
                clipping_range: [0.0, f64::INFINITY],
            }),
            [18, 14],
        );
        vec![planar, persp]
    }

    #[test]
    fn distributed_renders_equal_the_serial_render() {
        let vol = volume();
        // No early termination: each part is traced from a clear start, so
        // only then are the parts' sums the serial ray exactly.
        let it = Integrator { min_transmittance: 0.0, ..Integrator::default() };
        for cam in cameras() {
            let serial = crate::render::trace(&vol, &cam, &it, f64::INFINITY, false).unwrap();
            let lit = serial.iter().filter(|r| r.rgb[0] > 1e-3).count();
            assert!(lit > serial.len() / 4, "the view shows the volume ({lit} of {} pixels)", serial.len());
            assert!(serial.iter().any(|r| r.tau > 0.5), "rays are attenuated, so order matters");
            // Control: the wrong order (back to front) is visibly wrong.
            let (parts, mut order) = split(&vol.tree, Decomposition::Chunks, cam.view(), 4);
            order.reverse();
            let images =
                parts.iter().map(|p| crate::render::trace_part(&vol, &cam, &it, f64::INFINITY, p, None, false));
            let pixels = serial.len();
            let wrong =
                Schedule::new(Method::Tree, &order, pixels).run_local(images.collect::<Result<_, _>>().unwrap());
            let worst = wrong.iter().zip(&serial).map(|(w, s)| (w.rgb[0] - s.rgb[0]).abs()).fold(0.0, f64::max);
            assert!(worst > 1e-3, "reversed order differs by only {worst}");
            for d in [Decomposition::Chunks, Decomposition::Subtrees] {
                for method in [Method::Tree, Method::Swap] {
                    for n in 1..=7 {
                        let got = render_local(&vol, &cam, &it, f64::INFINITY, d, method, n).unwrap();
                        for (g, s) in got.iter().zip(&serial) {
                            assert_eq!(g.samples, s.samples, "{d:?} {method:?} n={n}");
                            let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1e-12);
                            assert!(close(g.tau, s.tau), "{d:?} {method:?} n={n}: tau {} vs {}", g.tau, s.tau);
                            for c in 0..3 {
                                assert!(close(g.rgb[c], s.rgb[c]), "{d:?} {method:?} n={n}: {:?} vs {:?}", g, s);
                            }
                        }
                        let again = render_local(&vol, &cam, &it, f64::INFINITY, d, method, n).unwrap();
                        assert_eq!(got, again, "{d:?} {method:?} n={n}: not deterministic");
                    }
                }
            }
        }
    }

    #[test]
    fn with_early_termination_the_difference_stays_within_its_bound() {
        // Strong absorption, so serial rays terminate in the core.
        let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
        let spec: TransferSpec = toml::from_str(
            r#"scale = "log"
range = [-3.5, 3.5]
layers = [{ center = -1.0, width = 1.5, color = [1.0, 0.6, 0.3], emission = 20.0, absorption = 40.0 }]"#,
        )
        .unwrap();
        let vol = crate::render::prepare(&h, "density", TransferFunction::from_spec(&spec).unwrap()).unwrap();
        let it = Integrator::default();
        let full = Integrator { min_transmittance: 0.0, ..it };
        for cam in cameras() {
            let serial = crate::render::trace(&vol, &cam, &it, f64::INFINITY, false).unwrap();
            let unstopped = crate::render::trace(&vol, &cam, &full, f64::INFINITY, false).unwrap();
            let stopped = serial.iter().zip(&unstopped).filter(|(s, u)| s.samples < u.samples).count();
            assert!(stopped > serial.len() / 10, "rays terminate early ({stopped} of {})", serial.len());
            for n in [2, 3, 5] {
                let (parts, _) = split(&vol.tree, Decomposition::Chunks, cam.view(), n);
                // Each part's light from a clear start, unterminated: what
                // either render can leave out is min_transmittance of it.
                let mut light = vec![0.0f64; serial.len()];
                for p in &parts {
                    let rays = crate::render::trace_part(&vol, &cam, &full, f64::INFINITY, p, None, false).unwrap();
                    for (l, r) in light.iter_mut().zip(&rays) {
                        *l += r.rgb.iter().fold(0.0f64, |a, &b| a.max(b));
                    }
                }
                let got = render_local(&vol, &cam, &it, f64::INFINITY, Decomposition::Chunks, Method::Tree, n).unwrap();
                let mut worst = 0.0f64;
                for ((g, s), l) in got.iter().zip(&serial).zip(&light) {
                    let bound = 2.0 * it.min_transmittance * l + 1e-12;
                    for c in 0..3 {
                        let d = (g.rgb[c] - s.rgb[c]).abs();
                        assert!(d <= bound, "n={n}: {d:e} > {bound:e}");
                        worst = worst.max(d / bound);
                    }
                }
                assert!(worst > 1e-3, "n={n}: the renders should differ somewhat ({worst})");
            }
        }
    }

    #[test]
    fn every_brick_goes_to_exactly_one_rank() {
        let vol = volume();
        let n_bricks = vol.tree.bricks().len();
        for cam in cameras() {
            for d in [Decomposition::Chunks, Decomposition::Subtrees] {
                // Up to more ranks than bricks: the extra ranks idle.
                for n in (1..=7).chain([n_bricks + 3]) {
                    let (parts, order) = split(&vol.tree, d, cam.view(), n);
                    assert_eq!(parts.len(), n);
                    let mut all: Vec<u32> = parts.concat();
                    all.sort_unstable();
                    assert_eq!(all, (0..n_bricks as u32).collect::<Vec<_>>(), "{d:?} n={n}");
                    let mut o = order.clone();
                    o.sort_unstable();
                    assert_eq!(o, (0..n).collect::<Vec<_>>(), "{d:?} n={n}: order {order:?}");
                    if n > 1 {
                        assert!(parts.iter().filter(|p| !p.is_empty()).count() > 1, "{d:?} n={n}: work is shared");
                    }
                }
            }
        }
    }
}
