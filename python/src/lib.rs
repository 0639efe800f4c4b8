//! `amrcast._native`: the Rust side of the Python package, a thin layer over
//! the amrcast library. Hierarchies (read natively or built box by box from
//! numpy arrays), `.vdb` writing, scenes, one frame into numpy arrays and
//! sequences into the CLI's files. The yt side (`from_yt`) is Python, in
//! `amrcast/__init__.py`; docs/python.md is the user's reference.

use std::ffi::CString;
use std::path::PathBuf;
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt, PyUserWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use amrcast::amr::{Field, FieldInfo, Hierarchy, IndexBox, Level, Selection};
use amrcast::app::frame::{render_frame, Frame};
use amrcast::app::interrupt::{self, Interrupted};
use amrcast::app::sequence::{parse_bytes, run_with, shard_from_env, RunOptions, Serial};
use amrcast::output::Image;
use amrcast::scene::{parse_frames, Scene};
use amrcast::vdbio::{self, WriteOptions};

create_exception!(amrcast, AmrcastError, PyException, "An error of the amrcast library; the message is the CLI's.");
create_exception!(
    amrcast,
    AmrcastWarning,
    PyUserWarning,
    "A warning of the amrcast library (the CLI's `amrcast: warning: …` lines), through Python's warnings."
);

/// The library's warnings since the last [`emit_warnings`]: the render runs
/// without the GIL (often on rayon threads), so they wait here for the
/// thread that holds it.
static WARNINGS: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// The package's monitor: no bars, Ctrl-C as cancellation (the library's
/// long loops ask it whether to stop; without it Ctrl-C would wait for the
/// whole view), warnings kept for [`emit_warnings`].
struct PyMonitor;

impl amrcast::monitor::Monitor for PyMonitor {
    fn bar(&self, _: u64, _: &str) -> Option<Box<dyn amrcast::monitor::Bar>> {
        None
    }

    fn cancelled(&self) -> bool {
        interrupt::requested()
    }

    fn warn(&self, message: &str) {
        WARNINGS.lock().unwrap_or_else(|e| e.into_inner()).push(message.to_string());
    }
}

/// Issues the waiting library warnings as `AmrcastWarning`s (so
/// `warnings.catch_warnings`, `pytest -W error` and notebooks see them),
/// attributed to the user's line ([`user_stacklevel`]); an error when a
/// warnings filter turns one into an exception.
fn emit_warnings(py: Python<'_>) -> PyResult<()> {
    let waiting = std::mem::take(&mut *WARNINGS.lock().unwrap_or_else(|e| e.into_inner()));
    if waiting.is_empty() {
        return Ok(());
    }
    let level = user_stacklevel(py);
    for w in waiting {
        let text = CString::new(w.replace('\0', " ")).unwrap_or_default();
        PyErr::warn(py, &py.get_type::<AmrcastWarning>(), &text, level)?;
    }
    Ok(())
}

/// The `stacklevel` that attributes a warning to the first Python frame
/// outside the amrcast package (the line that called `Scene.render`,
/// `amrcast.load`, …), not to the package's own line: Python's default
/// filter shows a warning once per location, so with the package's line
/// every later call, and every rerun of a notebook cell, went unwarned.
fn user_stacklevel(py: Python<'_>) -> i32 {
    let package = py
        .import("amrcast")
        .and_then(|m| m.getattr("__file__"))
        .and_then(|f| f.extract::<String>())
        .ok()
        .and_then(|f| std::path::Path::new(&f).parent().map(|d| format!("{}/", d.display())));
    let Some(package) = package else { return 1 };
    // sys._getframe(0) from native code: the innermost Python frame, the
    // caller of the extension's function.
    let mut frame = py.import("sys").and_then(|s| s.call_method1("_getframe", (0,))).ok();
    let mut level = 1;
    while let Some(f) = frame.filter(|f| !f.is_none()) {
        let file = f.getattr("f_code").and_then(|c| c.getattr("co_filename")).and_then(|n| n.extract::<String>());
        if !file.is_ok_and(|n| n.starts_with(&package)) {
            break;
        }
        level += 1;
        frame = f.getattr("f_back").ok();
    }
    level
}

/// `r`, after the waiting warnings are issued (an error from a filter that
/// raises replaces an `Ok`, not the library's own error).
fn with_warnings<T>(py: Python<'_>, r: PyResult<T>) -> PyResult<T> {
    let w = emit_warnings(py);
    let v = r?;
    w.map(|_| v)
}

/// The CLI's message (`{:#}`: the whole context chain) as an AmrcastError.
fn err(e: anyhow::Error) -> PyErr {
    AmrcastError::new_err(format!("{e:#}"))
}

/// Runs `f` on another thread with the GIL released, checking Python's
/// signal handlers every 50 ms: on Ctrl-C the library's stop flag is set,
/// the render stops at its next row band (or between frames; a `.vdb`
/// write between grids), the partial work is dropped and KeyboardInterrupt
/// is raised. Work that ended complete before it could stop is returned.
fn interruptible<T: Send>(py: Python<'_>, f: impl FnOnce() -> anyhow::Result<T> + Send) -> PyResult<T> {
    interruptible_with(py, f, |lib| format!("{lib:#}"))
}

/// [`interruptible`], with `message` making the KeyboardInterrupt's text
/// from the library's error (a sequence's resume hint in Python's terms).
fn interruptible_with<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> anyhow::Result<T> + Send,
    message: impl Fn(&anyhow::Error) -> String,
) -> PyResult<T> {
    interrupt::clear();
    std::thread::scope(|s| {
        let (tx, mut rx) = mpsc::channel();
        // The CLI's main-thread stack size, for the render's serial parts.
        let worker = std::thread::Builder::new()
            .name("amrcast-render".into())
            .stack_size(8 << 20)
            .spawn_scoped(s, move || {
                let _ = tx.send(f());
            })
            .map_err(|e| AmrcastError::new_err(format!("cannot start the render thread: {e}")))?;
        loop {
            // (The receiver moves in and out: it is Send, not Sync.)
            let got;
            (rx, got) = py.detach(move || {
                let got = rx.recv_timeout(Duration::from_millis(50));
                (rx, got)
            });
            // Warnings as they come, between polls (the GIL is held here).
            // A filter that turns one into an error stops the render first.
            if let Err(e) = emit_warnings(py) {
                interrupt::request();
                let _ = py.detach(move || rx.recv());
                let _ = worker.join();
                interrupt::clear();
                return Err(e);
            }
            match got {
                Ok(r) => {
                    let _ = worker.join();
                    return with_warnings(py, r.map_err(err));
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let _ = worker.join();
                    return Err(AmrcastError::new_err("the render thread panicked"));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
            if let Err(e) = py.check_signals() {
                interrupt::request();
                let r = py.detach(move || rx.recv());
                let _ = worker.join();
                interrupt::clear();
                if !e.is_instance_of::<PyKeyboardInterrupt>(py) {
                    return Err(e);
                }
                // The library's message (frames completed, how to resume).
                let msg = match r {
                    Ok(Err(lib)) => message(&lib),
                    // Done before it could stop (the last row band, a file
                    // already in place): the work is complete, so it is
                    // returned, not reported as interrupted.
                    Ok(Ok(v)) => return with_warnings(py, Ok(v)),
                    Err(_) => "interrupted".to_string(),
                };
                return Err(PyKeyboardInterrupt::new_err(msg));
            }
        }
    })
}

/// An AMR hierarchy: a domain, levels of boxes and float32 fields per box.
#[pyclass(name = "Hierarchy", module = "amrcast", frozen)]
struct PyHierarchy {
    h: Arc<Hierarchy>,
}

fn selection(fields: Option<Vec<String>>, max_level: Option<usize>) -> Selection {
    Selection { fields, max_level }
}

#[pymethods]
impl PyHierarchy {
    /// Reads `input` with amrcast's own readers (what `amrcast convert`
    /// reads): a GDF file, an AMReX plotfile directory, a `.vdb` written
    /// by amrcast, or `synthetic:NAME[:BASE]`.
    #[staticmethod]
    #[pyo3(signature = (input, fields=None, max_level=None))]
    fn load(py: Python<'_>, input: PathBuf, fields: Option<Vec<String>>, max_level: Option<usize>) -> PyResult<Self> {
        let input = input.to_string_lossy().into_owned();
        let sel = selection(fields, max_level);
        // The readers stop between grids (or levels, or a synthetic
        // dataset's boxes) when Ctrl-C sets the stop flag; one that comes
        // after the last of them is taken when the read ends. Either way
        // KeyboardInterrupt, and the hierarchy read is dropped.
        let h = interruptible(py, || {
            let h = amrcast::source::load(&input, &sel)?;
            if interrupt::requested() {
                anyhow::bail!("interrupted: {input} was read to its end and the hierarchy dropped");
            }
            Ok(h)
        })?;
        Ok(PyHierarchy { h: Arc::new(h) })
    }

    #[getter]
    fn domain_left(&self) -> [f64; 3] {
        self.h.domain_left
    }
    #[getter]
    fn domain_right(&self) -> [f64; 3] {
        self.h.domain_right
    }
    /// Level-0 cells along x, y, z.
    #[getter]
    fn domain_dims(&self) -> [i64; 3] {
        self.h.domain_dims
    }
    #[getter]
    fn length_unit(&self) -> &str {
        &self.h.length_unit
    }
    /// Where the data came from ("gdf", "amrex", "yt:Enzo", …).
    #[getter]
    fn source(&self) -> &str {
        &self.h.source
    }
    /// Field names, in order.
    #[getter]
    fn fields(&self) -> Vec<&str> {
        self.h.field_names()
    }
    /// Units of each field (as the source gave them; "" when unknown).
    #[getter]
    fn units<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for f in &self.h.fields {
            d.set_item(&f.info.name, &f.info.units)?;
        }
        Ok(d)
    }
    /// Refinement ratio of each level to the next coarser (1 for level 0).
    #[getter]
    fn ratios(&self) -> Vec<i64> {
        self.h.levels.iter().map(|l| l.ratio).collect()
    }
    /// Per level, the boxes as `(lo, dims)` in that level's index space.
    #[getter]
    fn boxes(&self) -> Vec<Vec<([i64; 3], [i64; 3])>> {
        self.h.levels.iter().map(|l| l.boxes.iter().map(|b| (b.lo, b.dims)).collect()).collect()
    }
    #[getter]
    fn total_cells(&self) -> u64 {
        self.h.total_cells()
    }

    /// The values of `field` in box `index` of `level`: float32, shape
    /// `dims`, indexed `[x, y, z]` (C order, z fastest).
    fn values<'py>(
        &self,
        py: Python<'py>,
        field: &str,
        level: usize,
        index: usize,
    ) -> PyResult<Bound<'py, numpy::PyArray3<f32>>> {
        let f = self.h.field(field).ok_or_else(|| {
            PyValueError::new_err(format!("no field \"{field}\" (available: {})", self.h.field_names().join(", ")))
        })?;
        let b = self
            .h
            .levels
            .get(level)
            .and_then(|l| l.boxes.get(index))
            .ok_or_else(|| PyValueError::new_err(format!("no box {index} on level {level}")))?;
        let d = b.dims.map(|v| v as usize);
        PyArray1::from_slice(py, &f.levels[level][index]).reshape(d)
    }

    /// Writes the hierarchy as `amrcast convert` does: one FloatGrid per
    /// (field, level) plus the hierarchy metadata, atomically, into an
    /// existing directory. Ctrl-C stops it between grids, or once the file
    /// write under way ends (nothing is left under the name either way).
    #[pyo3(signature = (path, compression="blosc"))]
    fn write_vdb(&self, py: Python<'_>, path: PathBuf, compression: &str) -> PyResult<()> {
        let compression = match compression {
            "blosc" => openvdb_sys::Compression::Blosc,
            "zip" => openvdb_sys::Compression::Zip,
            "none" => openvdb_sys::Compression::None,
            other => {
                return Err(PyValueError::new_err(format!(
                    "compression = \"{other}\"; expected \"blosc\", \"zip\" or \"none\""
                )))
            }
        };
        let opts = WriteOptions { compression, progress: false };
        let h = &self.h;
        interruptible(py, || vdbio::write_vdb(h, &path, &opts).map(|_| ()))
    }

    fn __repr__(&self) -> String {
        format!(
            "<amrcast.Hierarchy from {}: {} levels, {} cells, fields {}>",
            self.h.source,
            self.h.levels.len(),
            self.h.total_cells(),
            self.h.field_names().join(", ")
        )
    }
}

/// Builds a hierarchy box by box (what `from_yt` uses): the domain, ratios
/// and fields first, then `add` per box, then `finish` (which validates).
#[pyclass(module = "amrcast")]
struct HierarchyBuilder {
    h: Option<Hierarchy>,
}

#[pymethods]
impl HierarchyBuilder {
    #[new]
    fn new(
        domain_left: [f64; 3],
        domain_right: [f64; 3],
        domain_dims: [i64; 3],
        ratios: Vec<i64>,
        fields: Vec<(String, String)>,
        length_unit: String,
        source: String,
    ) -> Self {
        let levels = ratios.iter().map(|&ratio| Level { ratio, boxes: Vec::new() }).collect();
        let fields = fields
            .into_iter()
            .map(|(name, units)| Field { info: FieldInfo { name, units }, levels: vec![Vec::new(); ratios.len()] })
            .collect();
        let h = Hierarchy { domain_left, domain_right, domain_dims, length_unit, levels, fields, source };
        HierarchyBuilder { h: Some(h) }
    }

    /// Adds box `lo .. lo + dims` to `level` with one array per field (in
    /// the builder's field order), each of shape `dims` indexed `[x, y, z]`,
    /// float64 or float32 in any memory layout: values are rounded to
    /// float32 straight from the array (no float64 copy is made).
    fn add(&mut self, level: usize, lo: [i64; 3], dims: [i64; 3], arrays: Vec<Bound<'_, PyAny>>) -> PyResult<()> {
        let h = self.h.as_mut().ok_or_else(|| PyValueError::new_err("the builder has finished"))?;
        let n = h.levels.len();
        if level >= n {
            return Err(PyValueError::new_err(format!("level {level}: the builder has levels 0..{}", n - 1)));
        }
        if arrays.len() != h.fields.len() {
            return Err(PyValueError::new_err(format!(
                "{} arrays for {} fields ({})",
                arrays.len(),
                h.fields.len(),
                h.field_names().join(", ")
            )));
        }
        let index = h.levels[level].boxes.len();
        let mut values = Vec::with_capacity(arrays.len());
        for (f, a) in h.fields.iter().zip(&arrays) {
            let v = to_f32(a, dims).map_err(|m| {
                PyValueError::new_err(format!("field \"{}\" level {level} box {index} at {lo:?}: {m}", f.info.name))
            })?;
            values.push(v);
        }
        h.levels[level].boxes.push(IndexBox::new(lo, dims));
        for (f, v) in h.fields.iter_mut().zip(values) {
            f.levels[level].push(v);
        }
        Ok(())
    }

    /// The hierarchy, checked (boxes inside the domain, no overlaps, nested
    /// levels, one value per cell).
    fn finish(&mut self) -> PyResult<PyHierarchy> {
        let h = self.h.take().ok_or_else(|| PyValueError::new_err("the builder has finished"))?;
        h.validate().map_err(|e| AmrcastError::new_err(format!("{}: {e}", h.source)))?;
        Ok(PyHierarchy { h: Arc::new(h) })
    }
}

/// Float32 values of a float64 or float32 array of shape `dims`, in C order.
fn to_f32(a: &Bound<'_, PyAny>, dims: [i64; 3]) -> Result<Vec<f32>, String> {
    let want: Vec<usize> = dims.iter().map(|&d| d.max(0) as usize).collect();
    let check = |shape: &[usize]| {
        if shape != want.as_slice() {
            Err(format!("array of shape {shape:?}, expected {want:?} (the box's dimensions, [x, y, z])"))
        } else {
            Ok(())
        }
    };
    if let Ok(arr) = a.extract::<PyReadonlyArrayDyn<'_, f64>>() {
        check(arr.shape())?;
        // as_slice also accepts Fortran order, whose memory order is not [x, y, z].
        let values: Vec<f32> = match arr.as_slice().ok().filter(|_| arr.is_c_contiguous()) {
            Some(s) => s.iter().map(|&v| v as f32).collect(),
            None => arr.as_array().iter().map(|&v| v as f32).collect(),
        };
        // A finite value beyond float32's range would be stored as ±inf and
        // render as nothing (cgs cell masses and energies reach 1e40–1e50);
        // one below its smallest (subnormal) number, as 0 (a field in units
        // far too large for it: 1e-47).
        let lost = values
            .iter()
            .zip(arr.as_array().iter())
            .position(|(v, x)| (v.is_infinite() && x.is_finite()) || (*v == 0.0 && *x != 0.0));
        if let Some(k) = lost {
            let x = arr.as_array().iter().nth(k).copied().unwrap_or(f64::NAN);
            let (what, limit) = if x.abs() > 1.0 {
                ("overflows", format!("largest {:e}", f32::MAX))
            } else {
                ("underflows", format!("smallest {:e}: it would be stored as 0", f32::from_bits(1)))
            };
            return Err(format!(
                "value {x:e} at cell {:?} of the box {what} float32 ({limit}), the type amrcast \
                 stores fields in; read the field in units that fit (yt: yt.load(..., \
                 unit_system=\"galactic\"), or a field scaled to other units)",
                unravel(k, &want),
            ));
        }
        return Ok(values);
    }
    if let Ok(arr) = a.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        check(arr.shape())?;
        return Ok(arr.as_array().iter().copied().collect());
    }
    // Other numeric arrays (integers, float16, big-endian floats as FITS
    // files give them): through float64 in native order, as numpy converts.
    if let Ok(kind) = a.getattr("dtype").and_then(|d| d.getattr("kind")).and_then(|k| k.extract::<String>()) {
        if matches!(kind.as_str(), "f" | "i" | "u") {
            if let Ok(native) = a.call_method1("astype", ("=f8",)) {
                return to_f32(&native, dims);
            }
        }
    }
    let dtype = a.getattr("dtype").map_or_else(|_| "no dtype".to_string(), |d| d.to_string());
    Err(format!(
        "expected a float64 or float32 numpy array in native byte order, got {} of dtype {dtype}",
        a.get_type().name().map_or("?".into(), |n| n.to_string())
    ))
}

/// The `[x, y, z]` index of element `k` of a C-order array of shape `dims`.
fn unravel(k: usize, dims: &[usize]) -> [usize; 3] {
    let (ny, nz) = (dims[1].max(1), dims[2].max(1));
    [k / (ny * nz), (k / nz) % ny, k % nz]
}

/// A scene (the TOML/JSON schema of `amrcast render`).
#[pyclass(name = "Scene", module = "amrcast", frozen)]
struct PyScene {
    scene: Scene,
    /// The stage's RenderSettings prim it was read with, if named.
    render_settings: Option<String>,
    /// Parsed from text (a dict): its path names no file.
    from_dict: bool,
}

/// One view of a frame as a dict: "rgba" (height, width, 4) and one
/// (height, width) array per AOV layer, all float32, row 0 at the top.
fn view_dict<'py>(py: Python<'py>, img: &Image) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let flat: Vec<f32> = img.rgba.iter().flatten().copied().collect();
    d.set_item("rgba", PyArray1::from_vec(py, flat).reshape([img.height, img.width, 4])?)?;
    for a in &img.aovs {
        d.set_item(&a.layer, PyArray1::from_slice(py, &a.values).reshape([img.height, img.width])?)?;
    }
    Ok(d)
}

fn frame_dict<'py>(py: Python<'py>, f: &Frame, frame: i64) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let views = PyDict::new(py);
    for (label, img) in &f.views {
        views.set_item(if label.is_empty() { "mono" } else { label.as_str() }, view_dict(py, img)?)?;
    }
    d.set_item("views", views)?;
    d.set_item("scale", f.scale)?;
    d.set_item("scale_applied", f.scale_applied)?;
    d.set_item("frame", frame)?;
    // FrameStats' fields by name, as JSON (amrcast/__init__.py parses it).
    let stats = serde_json::to_string(&f.stats).map_err(|e| AmrcastError::new_err(e.to_string()))?;
    d.set_item("stats", stats)?;
    Ok(d)
}

#[pymethods]
impl PyScene {
    /// Reads a scene file (TOML, JSON when the name ends in .json, or a USD
    /// stage with its RenderSettings prim `render_settings`), with the
    /// CLI's checks and messages.
    #[staticmethod]
    #[pyo3(signature = (path, render_settings=None))]
    fn load(py: Python<'_>, path: PathBuf, render_settings: Option<String>) -> PyResult<Self> {
        let scene = with_warnings(py, Scene::load_with_settings(&path, render_settings.as_deref()).map_err(err))?;
        Ok(PyScene { scene, render_settings, from_dict: false })
    }

    /// Parses scene text as if read from `path` (which names it in
    /// messages, decides TOML or JSON by its extension, and anchors the
    /// scene's relative paths).
    #[staticmethod]
    fn parse(py: Python<'_>, text: &str, path: PathBuf) -> PyResult<Self> {
        let scene = with_warnings(py, Scene::parse(text, &path).map_err(err))?;
        Ok(PyScene { scene, render_settings: None, from_dict: true })
    }

    #[getter]
    fn path(&self) -> PathBuf {
        self.scene.path.clone()
    }

    /// The camera each output renders, in order.
    #[getter]
    fn outputs(&self) -> Vec<String> {
        self.scene.file.output.iter().map(|o| o.camera.clone()).collect()
    }

    /// The frames of output `output`.
    #[pyo3(signature = (output=0))]
    fn frames(&self, output: usize) -> PyResult<Vec<i64>> {
        if output >= self.scene.file.output.len() {
            return Err(PyValueError::new_err(format!("no output {output}")));
        }
        self.scene.output_frames(output).map_err(err)
    }

    /// Renders one frame of one output into numpy arrays (see
    /// `amrcast.Frame`); `volume` (a Hierarchy) replaces the scene's
    /// `[volume] file`.
    #[pyo3(signature = (output=0, frame=None, volume=None))]
    fn render_frame<'py>(
        &self,
        py: Python<'py>,
        output: usize,
        frame: Option<i64>,
        volume: Option<Bound<'py, PyHierarchy>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let h = volume.as_ref().map(|v| v.get());
        let scene = &self.scene;
        let frames = self.frames(output)?;
        let frame = match frame {
            // As `amrcast render --frames`: a frame the output has.
            Some(f) if frames.binary_search(&f).is_err() => {
                let (a, b) = (frames[0], frames[frames.len() - 1]);
                let has = if a == b { format!("frame {a}") } else { format!("frames {a}-{b}") };
                return Err(PyValueError::new_err(format!(
                    "{}: output {} has {has}; frame {f} is not one of them",
                    scene.path.display(),
                    output + 1
                )));
            }
            Some(f) => f,
            None => *frames.first().unwrap_or(&1),
        };
        let f = interruptible(py, || {
            let mut r = renderer(h.map(|p| &p.h));
            render_frame(scene, output, Some(frame), &mut r)
        })?;
        frame_dict(py, &f, frame)
    }

    /// Renders the scene's outputs to their files as `amrcast render` does
    /// (resume, shards, sidecars); returns the paths (rendered, skipped).
    #[pyo3(signature = (frames=None, shard=None, force=false, memory=None, quiet=true, volume=None))]
    #[allow(clippy::too_many_arguments)]
    fn render_sequence<'py>(
        &self,
        py: Python<'py>,
        frames: Option<String>,
        shard: Option<(usize, usize)>,
        force: bool,
        memory: Option<String>,
        quiet: bool,
        volume: Option<Bound<'py, PyHierarchy>>,
    ) -> PyResult<(Vec<PathBuf>, Vec<PathBuf>)> {
        let frames = frames.map(|f| parse_frames(&f)).transpose().map_err(err)?;
        if let Some((i, n)) = shard {
            if n == 0 || i >= n {
                return Err(PyValueError::new_err(format!("shard = ({i}, {n}); expected (I, N) with 0 <= I < N")));
            }
        }
        // As `amrcast render`: a job-array task takes its shard from SLURM.
        let shard = match shard {
            Some(s) => Some(s),
            None => shard_from_env().map_err(err)?,
        };
        let memory = memory.map(|m| parse_bytes(&m)).transpose().map_err(err)?;
        let opts = RunOptions { frames, shard, force, quiet, memory, render_settings: self.render_settings.clone() };
        let h = volume.as_ref().map(|v| v.get());
        let scene = &self.scene;
        // The CLI's resume command renders the same only from the scene's
        // own file and volume: not a dict's (no such file) nor a Hierarchy.
        let cli = !self.from_dict && h.is_none();
        let s = interruptible_with(
            py,
            || {
                let mut r = renderer(h.map(|p| &p.h));
                run_with(scene, &opts, &mut r)
            },
            |lib| resume_message(lib, cli),
        )?;
        Ok((s.rendered, s.skipped))
    }

    fn __repr__(&self) -> String {
        format!("<amrcast.Scene {}>", self.scene.path.display())
    }
}

/// A sequence's interruption in Python's terms: resume by calling
/// `render_sequence` again (and, where the CLI renders the same, with its
/// command).
fn resume_message(lib: &anyhow::Error, cli: bool) -> String {
    let Some(i) = lib.downcast_ref::<Interrupted>() else {
        return format!("{lib:#}");
    };
    let before = if i.skipped > 0 { format!(" ({} were complete before)", i.skipped) } else { String::new() };
    let shell = if cli { format!(", or run `{}`", i.resume) } else { String::new() };
    format!(
        "interrupted: {} of {} frames completed{before}; the frame in progress was discarded. Resume: call \
         render_sequence(...) again with the same arguments (complete frames are skipped){shell}",
        i.completed, i.total
    )
}

fn renderer(h: Option<&Arc<Hierarchy>>) -> Serial {
    h.map_or_else(Serial::default, |h| Serial::in_memory(h.clone()))
}

/// The names of every field `input` offers (without reading the data where
/// the format allows), as `(name, units)`.
#[pyfunction]
fn input_fields(input: PathBuf) -> PyResult<Vec<(String, String)>> {
    let fields = amrcast::source::fields(&input.to_string_lossy()).map_err(err)?;
    Ok(fields.into_iter().map(|f| (f.name, f.units)).collect())
}

/// The display transform of `amrcast preview` (docs/compositing.md): RGB
/// over black times `scale * 2**exposure`, sRGB-encoded, clamped and
/// quantised to 8 bits; `rgba` is (height, width, 4) float32, premultiplied.
#[pyfunction]
#[pyo3(signature = (rgba, scale=1.0, exposure=0.0))]
fn display<'py>(
    py: Python<'py>,
    rgba: PyReadonlyArrayDyn<'py, f32>,
    scale: f32,
    exposure: f32,
) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
    use amrcast::output::display::{encode, exposure_scale, quantize_u8};
    let shape = rgba.shape().to_vec();
    if shape.len() != 3 || shape[2] != 4 {
        return Err(PyValueError::new_err(format!("rgba of shape {shape:?}; expected (height, width, 4)")));
    }
    let s = exposure_scale(scale, exposure);
    let a = rgba.as_array();
    let out: Vec<u8> = a
        .outer_iter()
        .flat_map(|row| {
            row.outer_iter().flat_map(|p| (0..3).map(move |c| quantize_u8(encode(p[c] * s)))).collect::<Vec<_>>()
        })
        .collect();
    PyArray1::from_vec(py, out).reshape([shape[0], shape[1], 3])
}

/// An 8-bit RGB PNG of `rgb`, a (height, width, 3) uint8 array (what
/// `display` returns), as bytes.
#[pyfunction]
fn png<'py>(py: Python<'py>, rgb: numpy::PyReadonlyArray3<'py, u8>) -> PyResult<Bound<'py, pyo3::types::PyBytes>> {
    let shape = rgb.shape().to_vec();
    if shape[2] != 3 {
        return Err(PyValueError::new_err(format!("rgb of shape {shape:?}; expected (height, width, 3)")));
    }
    let data: Vec<u8> = rgb.as_array().iter().copied().collect();
    let bytes = amrcast::output::preview::png_bytes(&data, shape[1], shape[0]).map_err(err)?;
    Ok(pyo3::types::PyBytes::new(py, &bytes))
}

/// Test helper: writes `h` as an AMReX plotfile with the library's writer
/// (the Python tests read it back through yt and natively).
#[pyfunction]
fn _write_plotfile(h: &Bound<'_, PyHierarchy>, dir: PathBuf) -> PyResult<()> {
    amrcast::amr::plotfile::write_plotfile(&h.get().h, &dir).map_err(err)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    amrcast::monitor::install(Box::new(PyMonitor));
    m.add_class::<PyHierarchy>()?;
    m.add_class::<HierarchyBuilder>()?;
    m.add_class::<PyScene>()?;
    m.add_function(wrap_pyfunction!(input_fields, m)?)?;
    m.add_function(wrap_pyfunction!(display, m)?)?;
    m.add_function(wrap_pyfunction!(png, m)?)?;
    m.add_function(wrap_pyfunction!(_write_plotfile, m)?)?;
    m.add("AmrcastError", m.py().get_type::<AmrcastError>())?;
    m.add("AmrcastWarning", m.py().get_type::<AmrcastWarning>())?;
    Ok(())
}
