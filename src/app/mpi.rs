//! The MPI side of a distributed render (feature `mpi`): initialisation,
//! the panic hook and error exit that end the whole job, each rank's part
//! of a view, and the compositing schedule of `composite` executed with
//! messages. Only rank 0 writes frames (except with `frames`, where every
//! rank writes its own).

use std::ops::Range;
use std::path::Path;

use ::mpi::topology::SimpleCommunicator;
use ::mpi::traits::*;
use ::mpi::Threading;
use anyhow::{bail, Context};

use crate::amr::Selection;
use crate::app::sequence::{run, run_with, RunOptions, Summary, ViewRenderer};
use crate::camera::Camera;
use crate::dist::composite::{composite_into, pack, unpack, Method, Schedule, PIXEL_F64S};
use crate::dist::{Decomposition, Subtrees};
use crate::output::Image;
use crate::render::kdtree::KdTree;
use crate::render::volume::VolumeOptions;
use crate::render::{depth_tau, part_batches, render_rounds, round_bar, trace_batches, AovRequest, RenderStats};
use crate::render::{Integrator, RayResult, Volume};
use crate::scene::{Bounds, Scene};
use crate::transfer::TransferFunction;

/// Test hook: `AMRCAST_TEST_FAIL_RANK=K` makes rank K fail to open its
/// volume with an I/O-like error, `K:panic` makes it panic there
/// (tests/mpi.rs checks that the whole job then ends). Not for production.
pub const TEST_FAIL_RANK: &str = "AMRCAST_TEST_FAIL_RANK";

/// Fails as [`TEST_FAIL_RANK`] asks, if it names `rank`.
fn test_hook(scene: &Scene, rank: usize) -> anyhow::Result<()> {
    let Ok(v) = std::env::var(TEST_FAIL_RANK) else { return Ok(()) };
    let (k, how) = v.split_once(':').unwrap_or((&v, "error"));
    if k.trim().parse::<usize>().ok() != Some(rank) {
        return Ok(());
    }
    if how == "panic" {
        panic!("{TEST_FAIL_RANK}: injected panic");
    }
    let input = scene.resolve(&scene.file.volume.file);
    Err(std::io::Error::other(format!("injected by {TEST_FAIL_RANK}")))
        .with_context(|| format!("cannot read {}", input.display()))
}

/// Runs `amrcast render` as one rank of an MPI job, of the scene at
/// `scene` (a USD stage with its RenderSettings prim
/// `opts.render_settings` when one is named). Any error on any rank ends
/// the whole job: the rank prints `amrcast: rank R of N: …` and calls
/// MPI_Abort (so does a panic, through the hook). Returns the summary on
/// rank 0 (`None` elsewhere).
pub fn render(scene: &Path, opts: &RunOptions, d: Decomposition, method: Method) -> anyhow::Result<Option<Summary>> {
    let (universe, _) = ::mpi::initialize_with_threading(Threading::Funneled)
        .context("MPI could not be initialised (or was already)")?;
    let world = universe.world();
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    install_panic_hook(rank, size);
    let result = render_rank(&world, scene, opts, d, method);
    match result {
        Ok(summary) => {
            drop(universe); // MPI_Finalize
            Ok((rank == 0).then_some(summary))
        }
        Err(e) => {
            eprintln!("amrcast: rank {rank} of {size}: {e:#}");
            abort_soon(&world, 1)
        }
    }
}

fn render_rank(
    world: &SimpleCommunicator,
    path: &Path,
    opts: &RunOptions,
    d: Decomposition,
    method: Method,
) -> anyhow::Result<Summary> {
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    // Every rank reads the scene: its warnings once, from rank 0. (Later
    // warnings are about what a rank renders, which may be its own frames.)
    if rank != 0 {
        crate::monitor::mute(true);
    }
    let scene = Scene::load_with_settings(path, opts.render_settings.as_deref());
    crate::monitor::mute(false);
    let scene = scene?;
    let mut opts = opts.clone();
    opts.quiet |= rank != 0;
    match d {
        Decomposition::Frames => {
            // Shard I of N of the job array, then rank k of the job's S:
            // job k takes frames j with j % (N·S) == I + N·k.
            let (i, n) = opts.shard.unwrap_or((0, 1));
            opts.shard = Some((i + n * rank, n * size));
            test_hook(&scene, rank)?;
            run(&scene, &opts)
        }
        _ => run_with(&scene, &opts, &mut Distributed { world, rank, size, d, method, vol: None, subtrees: None }),
    }
}

/// MPI_Abort, after a moment for mpirun to forward what this rank wrote to
/// stderr (an abort right away can lose the message that says why).
fn abort_soon(world: &SimpleCommunicator, code: i32) -> ! {
    std::thread::sleep(std::time::Duration::from_millis(300));
    world.abort(code)
}

/// Calls MPI_Abort after the usual panic message, so one panicking rank
/// ends the job instead of leaving the others waiting for it.
fn install_panic_hook(rank: usize, size: usize) {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        eprintln!("amrcast: rank {rank} of {size} panicked; aborting the MPI job");
        default(info);
        abort_soon(&SimpleCommunicator::world(), 101);
    }));
}

/// Why `chunks` cannot render an omni-directional stereo eye.
const CHUNKS_ODS: &str = "--mpi-decomposition chunks cuts each view's bricks into chunks in one visibility order, \
    and an omni-directional stereo (ODS) eye has none (its rays start at different points); use \
    --mpi-decomposition subtrees or frames";

/// One rank's renderer of the compositing decompositions.
struct Distributed<'a> {
    world: &'a SimpleCommunicator,
    rank: usize,
    size: usize,
    d: Decomposition,
    method: Method,
    vol: Option<Volume>,
    subtrees: Option<(Subtrees, Vec<u32>)>,
}

impl ViewRenderer for Distributed<'_> {
    fn open(&mut self, scene: &Scene, memory: Option<usize>) -> anyhow::Result<Bounds> {
        test_hook(scene, self.rank)?;
        // As sequence::load_volume, but the bricks to build depend on the
        // decomposition, which needs the tree first.
        let f = &scene.file;
        let p = scene.path.display();
        let tf = TransferFunction::from_spec(&f.transfer).with_context(|| format!("{p}: [transfer]"))?;
        let input = scene.resolve(&f.volume.file);
        let sel = Selection { fields: Some(vec![f.volume.field.clone()]), max_level: f.volume.max_level };
        let src = crate::source::bricks(&input.to_string_lossy(), &f.volume.field, &sel)
            .with_context(|| format!("{p}: [volume]"))?;
        let domain = (src.geometry.domain_left, src.geometry.domain_right);
        let opts = match self.d {
            // Chunks change with the view: build each view's bricks then.
            Decomposition::Chunks => VolumeOptions {
                budget: memory,
                lazy: true,
                reconstruction: scene.reconstruction(),
                ..Default::default()
            },
            // Subtrees do not: build this rank's once, keep them resident.
            _ => {
                let tree = KdTree::build(&src.geometry);
                let s = Subtrees::new(&tree, self.size);
                let part = s.part(&tree, self.rank);
                self.subtrees = Some((s, part.clone()));
                VolumeOptions {
                    budget: memory,
                    part: Some(part),
                    reconstruction: scene.reconstruction(),
                    ..Default::default()
                }
            }
        };
        self.vol = Some(Volume::open(src, tf, &opts).with_context(|| format!("{p}: [volume]"))?);
        Ok(domain)
    }

    fn render(
        &mut self,
        cam: &Camera,
        it: &Integrator,
        aovs: &AovRequest,
        progress: bool,
    ) -> anyhow::Result<Option<(Image, RenderStats)>> {
        if self.subtrees.is_none() && cam.ods.is_some() {
            bail!("{CHUNKS_ODS}");
        }
        let vol = self.vol.as_ref().expect("the volume is opened before rendering");
        let view = cam.view();
        let (part, order) = match &self.subtrees {
            Some((s, part)) => (part.clone(), s.order(&vol.tree, view)),
            None => {
                let mut chunks = vol.tree.cost_chunks(view, self.size);
                (std::mem::take(&mut chunks[self.rank]), (0..self.size).collect())
            }
        };
        let [w, h] = cam.resolution;
        let schedule = Schedule::new(self.method, &order, w * h);
        let dtau = depth_tau(aovs);
        let world = self.world;
        let root = world.process_at_rank(0);
        // Adaptive pixels round by round: every rank traces its part of the
        // round's pixels, the parts are composited on rank 0, which decides
        // the next round and broadcasts it, so the frame is the serial one.
        // The part's batches are listed once; rank 0's bar runs over every
        // round's passes.
        let batches = part_batches(vol, cam, &part)?;
        let bar = round_bar(progress && self.rank == 0, cam, it, batches.len(), "rendering part");
        let out = render_rounds(
            cam,
            it,
            aovs,
            |todo| -> anyhow::Result<_> {
                let rays = trace_batches(vol, cam, it, dtau, &batches, Some(todo), &bar)?;
                Ok(execute(world, &schedule, rays))
            },
            |todo| {
                root.broadcast_into(todo.words_mut());
                Ok(())
            },
        );
        bar.finish();
        out
    }

    fn agree(&mut self, todo: Vec<bool>) -> anyhow::Result<Vec<bool>> {
        let root = self.world.process_at_rank(0);
        let mut n = todo.len() as u64;
        root.broadcast_into(&mut n);
        if n != todo.len() as u64 {
            bail!("rank 0 lists {n} frame jobs and this rank {}; do all ranks read the same scene?", todo.len());
        }
        let mut flags: Vec<u8> = todo.iter().map(|&t| t as u8).collect();
        root.broadcast_into(&mut flags[..]);
        Ok(flags.into_iter().map(|f| f != 0).collect())
    }

    fn writes(&self) -> bool {
        self.rank == 0
    }
}

/// Executes `s` with messages: every rank passes its traced part; rank 0
/// gets the final image. Sends are non-blocking and each round has its own
/// tag, so pairwise exchanges (binary swap) cannot deadlock.
fn execute(world: &SimpleCommunicator, s: &Schedule, mut mine: Vec<RayResult>) -> Option<Vec<RayResult>> {
    let me = world.rank() as usize;
    let mut sendbuf = Vec::new();
    for (k, round) in s.rounds.iter().enumerate() {
        let tag = k as i32;
        let send = round.iter().find(|op| op.src == me);
        let recv = round.iter().find(|op| op.dst == me);
        if send.is_none() && recv.is_none() {
            continue;
        }
        if let Some(op) = send {
            pack(&mine[op.range.clone()], &mut sendbuf);
        }
        let mut recvbuf = vec![0.0f64; recv.map_or(0, |op| op.range.len() * PIXEL_F64S)];
        ::mpi::request::scope(|scope| {
            let req =
                send.map(|op| world.process_at_rank(op.dst as i32).immediate_send_with_tag(scope, &sendbuf[..], tag));
            if let Some(op) = recv {
                world.process_at_rank(op.src as i32).receive_into_with_tag(&mut recvbuf[..], tag);
            }
            if let Some(r) = req {
                r.wait();
            }
        });
        if let Some(op) = recv {
            composite_into(&mut mine[op.range.clone()], &unpack(&recvbuf), op.dst_in_front);
        }
    }
    // The root collects the final pixels from where the schedule left them.
    let tag = s.rounds.len() as i32;
    if me == 0 {
        let mut out = vec![RayResult::default(); mine.len()];
        for (rank, r) in &s.result {
            if *rank == 0 {
                out[r.clone()].copy_from_slice(&mine[r.clone()]);
            } else {
                let mut buf = vec![0.0f64; r.len() * PIXEL_F64S];
                world.process_at_rank(*rank as i32).receive_into_with_tag(&mut buf[..], tag);
                out[r.clone()].copy_from_slice(&unpack(&buf));
            }
        }
        Some(out)
    } else {
        let held: Vec<&Range<usize>> = s.result.iter().filter(|(rank, _)| *rank == me).map(|(_, r)| r).collect();
        for r in held {
            pack(&mine[r.clone()], &mut sendbuf);
            world.process_at_rank(0).send_with_tag(&sendbuf[..], tag);
        }
        None
    }
}
