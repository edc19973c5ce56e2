//! `tetrad._tetrad`: the Python module of tetrad (PyO3 + rust-numpy).
//!
//! The package `tetrad` (python/tetrad/__init__.py) re-exports everything here. Design:
//! - **Inputs** are any real-valued array-likes. A native-endian float32 array (any strides) is
//!   read in place; anything else (float64, integers, big-endian, lists) is converted by numpy
//!   to float32 first, as `numpy.asarray(x, dtype=float32)` rounds (the same rounding as the
//!   CLI's f64 → f32 read). The frames are copied into Rust-owned memory before the GIL is
//!   released, so Python code running meanwhile cannot change them under the filter.
//! - **The GIL is released** while filtering, scoring and training.
//! - **Threads**: every `Denoiser` owns a rayon pool of `threads` workers (default: all cores);
//!   the filter runs inside it, a stack is filtered frame-parallel in it. The bits do not depend
//!   on the number of threads.
//! - **Errors** are Python exceptions with the messages of the Rust library, which the CLI
//!   prints too: `ValueError` for bad values and shapes, `TypeError` for non-numeric arrays,
//!   `OSError` (`FileNotFoundError`, …) for files.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use ndarray::{Array2, Array3, Array4, ArrayView2, Axis};
use numpy::PyUntypedArrayMethods;
use numpy::{PyArray1, PyArray2, PyArray3, PyArray4, PyReadonlyArrayDyn};
use pyo3::exceptions::{
    PyFileNotFoundError, PyIsADirectoryError, PyOSError, PyPermissionError, PyTypeError,
    PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use rayon::prelude::*;
use tetrad_bases::learned::TileClasses;
use tetrad_denoise::{BasisSpec, DenoiseConfig, DenoiseError, Denoiser, PilotKind};
use tetrad_experiments::reference::{FrameSet, ModalProjector, ModalTally};

mod loop_denoiser;
mod simulate;

// ---------------------------------------------------------------------------------------------
// allocations

/// The system allocator, counting the heap allocations (and reallocations) of each thread:
/// the measurement behind `LoopDenoiser`'s "no allocation per frame once warm"
/// (`_rust_allocations`). One thread-local increment per allocation.
struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

fn count_allocation() {
    // `try_with`: the thread's counter may be gone while the thread exits
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every call is forwarded to the system allocator unchanged.
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        count_allocation();
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        count_allocation();
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        count_allocation();
        unsafe { std::alloc::System.realloc(ptr, layout, size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// _rust_allocations(): the heap allocations made by the module's Rust code on the calling
/// thread so far (numpy's and Python's own allocations are not counted). A measurement
/// helper: the difference around a call is what the call allocated in Rust.
#[pyfunction]
fn _rust_allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

// ---------------------------------------------------------------------------------------------
// errors

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// An OS error of the class Python would use for `kind`, with `msg`.
fn os_error(kind: std::io::ErrorKind, msg: String) -> PyErr {
    match kind {
        std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(msg),
        std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(msg),
        std::io::ErrorKind::IsADirectory => PyIsADirectoryError::new_err(msg),
        _ => PyOSError::new_err(msg),
    }
}

fn denoise_error(e: DenoiseError) -> PyErr {
    value_error(e.to_string())
}

fn frame_error(i: usize, e: DenoiseError) -> PyErr {
    value_error(format!("frame {i}: {e}"))
}

// ---------------------------------------------------------------------------------------------
// inputs

/// `obj` as a readonly numpy array of `T` (numpy name `dtype`): itself when it is one (native
/// byte order, any strides), otherwise numpy's conversion of it. Non-real dtypes are a
/// `TypeError`.
fn real_array<'py, T: numpy::Element>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    dtype: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'py, T>>() {
        return Ok(a);
    }
    converted(obj, what, dtype)?
        .extract::<PyReadonlyArrayDyn<'py, T>>()
        .map_err(|e| value_error(format!("{what}: {e}")))
}

/// [`real_array`] in float32.
fn f32_array<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    real_array(obj, what, "float32")
}

/// [`real_array`] in float64.
fn f64_array<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    real_array(obj, what, "float64")
}

/// numpy's conversion of `obj` to a C-contiguous native array of `dtype`, after checking that
/// its dtype is a real number type (bool, integer or float).
fn converted<'py>(obj: &Bound<'py, PyAny>, what: &str, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| value_error(format!("{what}: not an array: {e}")))?;
    let dt = arr.getattr("dtype")?;
    let kind: String = dt.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "b" | "i" | "u" | "f") {
        return Err(PyTypeError::new_err(format!(
            "{what}: dtype {} is not a real number type",
            dt.str()?
        )));
    }
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    np.call_method("ascontiguousarray", (arr,), Some(&kwargs))
}

/// Frames of an input: `[N, H, W]` in standard layout and whether it was a single 2-D frame.
fn frames_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Array3<f32>, bool)> {
    let a = f32_array(obj, what)?;
    let v = a.as_array();
    let (shape, single) = match *v.shape() {
        [h, w] => ((1, h, w), true),
        [n, h, w] => ((n, h, w), false),
        _ => {
            return Err(value_error(format!(
                "{what}: expected a 2-D frame [H, W] or a 3-D stack [N, H, W], got shape {:?}",
                v.shape()
            )));
        }
    };
    if shape.0 == 0 || shape.1 == 0 || shape.2 == 0 {
        return Err(value_error(format!(
            "{what}: shape {:?} has an empty axis",
            v.shape()
        )));
    }
    let data: Vec<f32> = v.iter().copied().collect();
    let out = Array3::from_shape_vec(shape, data).map_err(|e| value_error(e.to_string()))?;
    Ok((out, single))
}

/// A 2-D float64 matrix in standard layout.
fn matrix_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Array2<f64>> {
    let a = f64_array(obj, what)?;
    let v = a.as_array();
    let [r, c] = *v.shape() else {
        return Err(value_error(format!(
            "{what}: expected a 2-D array, got shape {:?}",
            v.shape()
        )));
    };
    let data: Vec<f64> = v.iter().copied().collect();
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        return Err(value_error(format!(
            "{what}: element (row {}, col {}) is not finite ({})",
            i / c.max(1),
            i % c.max(1),
            data[i]
        )));
    }
    Array2::from_shape_vec((r, c), data).map_err(|e| value_error(e.to_string()))
}

/// A bad-pixel map: 2-D, finite, non-zero (or True) = bad.
fn bad_pixel_map(obj: &Bound<'_, PyAny>) -> PyResult<Array2<bool>> {
    let a = f32_array(obj, "bad-pixel map")?;
    let v = a.as_array();
    let [h, w] = *v.shape() else {
        return Err(value_error(format!(
            "bad-pixel map: expected a 2-D array [H, W], got shape {:?}",
            v.shape()
        )));
    };
    let mut out = Array2::from_elem((h, w), false);
    for ((r, c), o) in out.indexed_iter_mut() {
        let x = v[[r, c]];
        if !x.is_finite() {
            return Err(value_error(format!(
                "bad-pixel map: pixel (row {r}, col {c}) is not finite ({x})"
            )));
        }
        *o = x != 0.0;
    }
    Ok(out)
}

/// One config value as TOML (None: leave the key at its default).
fn toml_value(key: &str, v: &Bound<'_, PyAny>) -> PyResult<Option<toml::Value>> {
    if v.is_none() {
        return Ok(None);
    }
    let bad = |what: &str| value_error(format!("config key '{key}': {what}"));
    let val = if v.is_instance_of::<PyBool>() {
        toml::Value::Boolean(v.extract()?)
    } else if v.is_instance_of::<PyInt>() {
        toml::Value::Integer(v.extract().map_err(|_| bad("integer out of range"))?)
    } else if v.is_instance_of::<PyFloat>() {
        toml::Value::Float(v.extract()?)
    } else if v.is_instance_of::<PyString>() {
        toml::Value::String(v.extract()?)
    } else if let Ok(d) = v.cast::<PyDict>() {
        toml::Value::Table(toml_table(d, Some(key))?)
    } else if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, item) in v.try_iter()?.enumerate() {
            let item = item?;
            match toml_value(&format!("{key}[{i}]"), &item)? {
                Some(x) => items.push(x),
                None => return Err(bad(&format!("item {i} is None"))),
            }
        }
        toml::Value::Array(items)
    } else if v.hasattr("__index__")? {
        // numpy integer scalars
        toml::Value::Integer(v.extract().map_err(|_| bad("integer out of range"))?)
    } else if let Ok(x) = v.extract::<f64>() {
        // numpy float scalars and other numbers
        toml::Value::Float(x)
    } else if let Ok(p) = v.extract::<PathBuf>() {
        toml::Value::String(p.display().to_string())
    } else {
        return Err(PyTypeError::new_err(format!(
            "config key '{key}': unsupported value of type {}",
            v.get_type().name()?
        )));
    };
    Ok(Some(val))
}

fn toml_table(d: &Bound<'_, PyDict>, parent: Option<&str>) -> PyResult<toml::Table> {
    let mut t = toml::Table::new();
    for (k, v) in d.iter() {
        let k: String = k
            .extract()
            .map_err(|_| PyTypeError::new_err("config keys must be strings"))?;
        let full = match parent {
            Some(p) => format!("{p}.{k}"),
            None => k.clone(),
        };
        if let Some(x) = toml_value(&full, &v)? {
            t.insert(k, x);
        }
    }
    Ok(t)
}

/// The filter config of keyword arguments (every key of the TOML config), not yet validated.
fn parsed_config(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<DenoiseConfig> {
    let table = match kwargs {
        Some(d) => toml_table(d, None)?,
        None => toml::Table::new(),
    };
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| denoise_error(DenoiseError::Config(e.to_string())))
}

/// The per-frame `Denoiser` filters every frame alone: a loop key (the loop mode, a time
/// series) is refused, naming the key and pointing at `LoopDenoiser`.
fn refuse_loop_keys(cfg: &DenoiseConfig) -> Result<(), String> {
    let set = [
        ("loop_refresh", cfg.loop_refresh.is_some()),
        ("loop_sigma_refresh", cfg.loop_sigma_refresh.is_some()),
        ("loop_rotate", cfg.loop_rotate),
        ("temporal", cfg.temporal.is_some()),
        ("temporal_positions", cfg.temporal_positions.is_some()),
    ];
    match set.iter().find(|(_, on)| *on) {
        Some((key, _)) => Err(format!(
            "config key '{key}' is a loop-mode key: the per-frame Denoiser filters each frame \
             alone; use tetrad.LoopDenoiser(**config) for the loop mode (a time series, one \
             frame per call)"
        )),
        None => Ok(()),
    }
}

/// The per-frame filter config: parsed, loop keys refused, validated.
fn per_frame_config(cfg: DenoiseConfig) -> PyResult<DenoiseConfig> {
    refuse_loop_keys(&cfg).map_err(value_error)?;
    cfg.validate().map_err(denoise_error)?;
    Ok(cfg)
}

/// A rayon pool of `threads` workers (None: all cores).
fn thread_pool(threads: Option<usize>) -> PyResult<(Arc<rayon::ThreadPool>, usize)> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        if t == 0 {
            return Err(value_error("threads must be ≥ 1"));
        }
        b = b.num_threads(t);
    }
    let pool = b
        .build()
        .map_err(|e| PyOSError::new_err(format!("thread pool: {e}")))?;
    let n = pool.current_num_threads();
    Ok((Arc::new(pool), n))
}

/// Build the denoiser; a basis file that cannot be read is an `OSError`.
fn build_denoiser(cfg: DenoiseConfig, bad: Option<Array2<bool>>) -> PyResult<Denoiser> {
    if let BasisSpec::Tile(p) | BasisSpec::Dict(p) | BasisSpec::Frame(p) = &cfg.basis
        && let Err(e) = std::fs::File::open(p)
    {
        let msg = tetrad_bases::BasisError::File(format!("{}: {e}", p.display())).to_string();
        return Err(os_error(e.kind(), msg));
    }
    let mut d = Denoiser::new(cfg).map_err(denoise_error)?;
    if let Some(b) = bad {
        d = d.with_bad_pixels(b);
    }
    Ok(d)
}

// ---------------------------------------------------------------------------------------------
// the denoiser

/// The full-frame PyWFS denoiser (see the package docs).
#[pyclass(name = "Denoiser", module = "tetrad", frozen)]
struct PyDenoiser {
    inner: Arc<Denoiser>,
    pool: Arc<rayon::ThreadPool>,
    threads: usize,
    /// Shape of the bad-pixel map, checked against every frame (the library drops a map
    /// without bad pixels, whatever its shape).
    bad_shape: Option<(usize, usize)>,
}

/// The per-frame results of a stack.
type StackOut = Vec<(Vec<Array2<f32>>, f32)>;

impl PyDenoiser {
    /// Filter every frame of `frames` at `alphas` (None: the configured α scheme's single α),
    /// in the pool, without the GIL. Frames are independent unless the config's pilot is
    /// `previous` or `mean` and no pilots are given: then they are a time series, in order.
    fn run(
        &self,
        py: Python<'_>,
        frames: &Array3<f32>,
        pilots: Option<&Array3<f32>>,
        alphas: Option<&[f64]>,
    ) -> PyResult<StackOut> {
        let d = self.inner.as_ref();
        self.check_bad_shape(frames)?;
        let one = |f: ArrayView2<'_, f32>, p: Option<ArrayView2<'_, f32>>| match alphas {
            Some(a) => d.denoise_at_alphas(f, p, a),
            None => d.denoise_with_pilot(f, p).map(|o| (vec![o.frame], o.sigma)),
        };
        let n = frames.dim().0;
        let sequential = pilots.is_none() && n > 1 && d.config().pilot != PilotKind::Smooth;
        let pool = self.pool.as_ref();
        py.detach(|| {
            pool.install(|| -> PyResult<StackOut> {
                if n == 1 {
                    let p = pilots.map(|p| p.index_axis(Axis(0), 0));
                    return one(frames.index_axis(Axis(0), 0), p)
                        .map(|r| vec![r])
                        .map_err(denoise_error);
                }
                if sequential {
                    return sequence(d, frames, alphas);
                }
                let results: Vec<Result<_, DenoiseError>> = (0..n)
                    .into_par_iter()
                    .map(|i| {
                        one(
                            frames.index_axis(Axis(0), i),
                            pilots.map(|p| p.index_axis(Axis(0), i)),
                        )
                    })
                    .collect();
                let mut out = Vec::with_capacity(n);
                for (i, r) in results.into_iter().enumerate() {
                    out.push(r.map_err(|e| frame_error(i, e))?);
                }
                Ok(out)
            })
        })
    }

    /// The pilots argument checked against the frames.
    fn pilots(
        pilot: Option<&Bound<'_, PyAny>>,
        frames: &Array3<f32>,
        single: bool,
    ) -> PyResult<Option<Array3<f32>>> {
        let Some(p) = pilot.filter(|p| !p.is_none()) else {
            return Ok(None);
        };
        let (p, p_single) = frames_of(p, "pilot")?;
        if p.dim() != frames.dim() || p_single != single {
            return Err(value_error(format!(
                "pilot has shape {:?} but the frame(s) {:?}",
                if p_single { &p.shape()[1..] } else { p.shape() },
                if single {
                    &frames.shape()[1..]
                } else {
                    frames.shape()
                }
            )));
        }
        Ok(Some(p))
    }
}

/// A time series with the `previous` / `mean` pilot, frame by frame (the CLI's order).
fn sequence(d: &Denoiser, frames: &Array3<f32>, alphas: Option<&[f64]>) -> PyResult<StackOut> {
    let views: Vec<_> = frames.axis_iter(Axis(0)).collect();
    match alphas {
        None => tetrad_experiments::compare_noise::denoise_sequence(d, &views)
            .map(|v| v.into_iter().map(|(f, s)| (vec![f], s)).collect())
            .map_err(|(i, e)| frame_error(i, e)),
        Some(_) => Err(value_error(
            "denoise_at_alphas on a time series needs explicit pilots with the 'previous' and \
             'mean' pilots (pass pilot=…)",
        )),
    }
}

/// Stack the per-frame outputs: `[N, H, W]` per α.
fn stack_alpha(out: &StackOut, a: usize, dims: (usize, usize, usize)) -> Array3<f32> {
    let mut s = Array3::<f32>::zeros(dims);
    for (i, (frames, _)) in out.iter().enumerate() {
        s.index_axis_mut(Axis(0), i).assign(&frames[a]);
    }
    s
}

fn sigmas<'py>(py: Python<'py>, out: &StackOut, single: bool) -> Bound<'py, PyAny> {
    if single {
        PyFloat::new(py, f64::from(out[0].1)).into_any()
    } else {
        let s: Vec<f32> = out.iter().map(|o| o.1).collect();
        PyArray1::from_vec(py, s).into_any()
    }
}

#[pymethods]
impl PyDenoiser {
    /// Denoiser(**config, threads=None, bad_pixels=None)
    ///
    /// Every key of the filter's TOML config is a keyword argument (`alpha`, `block`, `basis`
    /// incl. "pca:FILE.npz" / "dict:FILE.npz" / "kl:FILE.npz", `wiener`, `noise`, `detector={...}`, `alpha_scheme={...}`,
    /// `pupils`, `pilot`, `sigma`, ...) but the loop keys (`loop_refresh`, `loop_sigma_refresh`,
    /// `loop_rotate`, `temporal`, `temporal_positions`: refused, they are `LoopDenoiser`'s);
    /// `threads` is the size of the denoiser's thread pool (default: all cores) and
    /// `bad_pixels` a 2-D map (non-zero = bad).
    #[new]
    #[pyo3(signature = (threads=None, bad_pixels=None, **config))]
    fn new(
        threads: Option<usize>,
        bad_pixels: Option<&Bound<'_, PyAny>>,
        config: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let cfg = per_frame_config(parsed_config(config)?)?;
        Self::build(cfg, threads, bad_pixels)
    }

    /// Denoiser.from_toml(path, threads=None, bad_pixels=None): the config from a TOML file.
    #[staticmethod]
    #[pyo3(signature = (path, threads=None, bad_pixels=None))]
    fn from_toml(
        path: PathBuf,
        threads: Option<usize>,
        bad_pixels: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| os_error(e.kind(), format!("reading config {}: {e}", path.display())))?;
        let cfg = toml::from_str::<DenoiseConfig>(&text)
            .map_err(|e| DenoiseError::Config(e.to_string()).to_string())
            .and_then(|c| {
                refuse_loop_keys(&c)?;
                c.validate().map(|_| c).map_err(|e| e.to_string())
            })
            .map_err(|e| value_error(format!("config file {}: {e}", path.display())))?;
        Self::build(cfg, threads, bad_pixels)
    }

    /// denoise(frame, pilot=None, return_sigma=False)
    ///
    /// Denoise a 2-D frame [H, W] or a 3-D stack [N, H, W] (any real dtype, any layout); returns
    /// float32 of the same shape, and σ̂ (a float, or one per frame) with `return_sigma`.
    #[pyo3(signature = (frame, pilot=None, return_sigma=false))]
    fn denoise<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        pilot: Option<&Bound<'py, PyAny>>,
        return_sigma: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (frames, single) = frames_of(frame, "frame")?;
        let pilots = Self::pilots(pilot, &frames, single)?;
        let mut out = self.run(py, &frames, pilots.as_ref(), None)?;
        let arr = if single {
            let f = std::mem::take(&mut out[0].0[0]);
            PyArray2::from_owned_array(py, f).into_any()
        } else {
            PyArray3::from_owned_array(py, stack_alpha(&out, 0, frames.dim())).into_any()
        };
        if return_sigma {
            Ok(PyTuple::new(py, [arr, sigmas(py, &out, single)])?.into_any())
        } else {
            Ok(arr)
        }
    }

    /// denoise_at_alphas(frame, alphas, pilot=None, return_sigma=False)
    ///
    /// Denoise at several α at once (noise estimate, block matching and forward transforms
    /// shared); returns float32 `[len(alphas), *frame.shape]`.
    #[pyo3(signature = (frame, alphas, pilot=None, return_sigma=false))]
    fn denoise_at_alphas<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        alphas: Vec<f64>,
        pilot: Option<&Bound<'py, PyAny>>,
        return_sigma: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        if alphas.is_empty() {
            return Err(value_error("alphas: give at least one α"));
        }
        let (frames, single) = frames_of(frame, "frame")?;
        let pilots = Self::pilots(pilot, &frames, single)?;
        let out = self.run(py, &frames, pilots.as_ref(), Some(&alphas))?;
        let (n, h, w) = frames.dim();
        let arr = if single {
            let mut a = Array3::<f32>::zeros((alphas.len(), h, w));
            for (k, f) in out[0].0.iter().enumerate() {
                a.index_axis_mut(Axis(0), k).assign(f);
            }
            PyArray3::from_owned_array(py, a).into_any()
        } else {
            let mut a = Array4::<f32>::zeros((alphas.len(), n, h, w));
            for k in 0..alphas.len() {
                a.index_axis_mut(Axis(0), k)
                    .assign(&stack_alpha(&out, k, (n, h, w)));
            }
            PyArray4::from_owned_array(py, a).into_any()
        };
        if return_sigma {
            Ok(PyTuple::new(py, [arr, sigmas(py, &out, single)])?.into_any())
        } else {
            Ok(arr)
        }
    }

    /// estimate_sigma(frame): σ̂ of the configured noise model (a float, or one per frame).
    fn estimate_sigma<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (frames, single) = frames_of(frame, "frame")?;
        self.check_bad_shape(&frames)?;
        let d = self.inner.as_ref();
        let pool = self.pool.as_ref();
        let s: Vec<Result<f32, DenoiseError>> = py.detach(|| {
            pool.install(|| {
                frames
                    .axis_iter(Axis(0))
                    .into_par_iter()
                    .map(|f| d.estimate_sigma(f))
                    .collect()
            })
        });
        let mut v = Vec::with_capacity(s.len());
        for (i, r) in s.into_iter().enumerate() {
            v.push(r.map_err(|e| {
                if single {
                    denoise_error(e)
                } else {
                    frame_error(i, e)
                }
            })?);
        }
        Ok(if single {
            PyFloat::new(py, f64::from(v[0])).into_any()
        } else {
            PyArray1::from_vec(py, v).into_any()
        })
    }

    /// The filter config as TOML text (`from_toml` reads it back).
    fn config_toml(&self) -> String {
        self.inner.config().to_toml_string()
    }

    /// Worker threads of the denoiser's pool.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Benchmark helper: the seconds of each of `repeats` calls of the Rust filter on `frame`
    /// in the denoiser's pool, timed in Rust (no Python in the loop); the reference of the
    /// module's call overhead (python/bench/overhead.py).
    fn _rust_call_seconds(
        &self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        repeats: usize,
    ) -> PyResult<Vec<f64>> {
        let (frames, _) = frames_of(frame, "frame")?;
        let f = frames.index_axis(Axis(0), 0);
        let d = self.inner.as_ref();
        let pool = self.pool.as_ref();
        py.detach(|| {
            let mut t = Vec::with_capacity(repeats);
            for _ in 0..repeats {
                let t0 = Instant::now();
                let r = pool.install(|| d.denoise(f.view()));
                t.push(t0.elapsed().as_secs_f64());
                r.map_err(denoise_error)?;
            }
            Ok(t)
        })
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "Denoiser(basis={:?}, alpha={}, block={}, group_size={}, noise={:?}, threads={})",
            c.basis.to_string(),
            c.alpha,
            c.block,
            c.group_size,
            c.noise.name(),
            self.threads
        )
    }
}

impl PyDenoiser {
    /// The bad-pixel map must have the frames' shape.
    fn check_bad_shape(&self, frames: &Array3<f32>) -> PyResult<()> {
        let (_, h, w) = frames.dim();
        match self.bad_shape {
            Some(map) if map != (h, w) => Err(denoise_error(DenoiseError::BadPixelShape {
                map,
                frame: (h, w),
            })),
            _ => Ok(()),
        }
    }

    fn build(
        cfg: DenoiseConfig,
        threads: Option<usize>,
        bad_pixels: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let bad = bad_pixels
            .filter(|b| !b.is_none())
            .map(bad_pixel_map)
            .transpose()?;
        let (pool, threads) = thread_pool(threads)?;
        let bad_shape = bad.as_ref().map(|b| b.dim());
        Ok(PyDenoiser {
            inner: Arc::new(build_denoiser(cfg, bad)?),
            pool,
            threads,
            bad_shape,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// slopes and scores

/// The slope geometry of a 4-pupil frame (OOPAO's convention; see the package docs).
#[pyclass(name = "SlopeGeometry", module = "tetrad", frozen)]
struct PySlopeGeometry {
    inner: tetrad_sim::SlopeGeometry,
}

#[pymethods]
impl PySlopeGeometry {
    /// SlopeGeometry(valid_mask, reference_slopes, pupil=20, starts=(2, 26))
    ///
    /// `valid_mask`: [H, W] (non-zero = valid, the same pattern in the four pupil windows);
    /// `reference_slopes`: the [2·pupil, pupil] slopes map of the flat frame (Sx rows, then Sy);
    /// the windows are `F[a:a+p, a:a+p]`, `F[a:a+p, b:b+p]`, `F[b:b+p, b:b+p]`, `F[b:b+p, a:a+p]`
    /// for `starts = (a, b)`.
    #[new]
    #[pyo3(signature = (valid_mask, reference_slopes, pupil=20, starts=(2, 26)))]
    fn new(
        valid_mask: &Bound<'_, PyAny>,
        reference_slopes: &Bound<'_, PyAny>,
        pupil: usize,
        starts: (usize, usize),
    ) -> PyResult<Self> {
        let mask = bad_pixel_map(valid_mask)
            .map_err(|e| value_error(e.to_string().replace("bad-pixel map", "valid_mask")))?;
        let r = matrix_of(reference_slopes, "reference_slopes")?.mapv(|x| x as f32);
        let inner = tetrad_sim::SlopeGeometry::from_mask(mask.view(), r.view(), pupil, starts)
            .map_err(|e| value_error(e.to_string()))?;
        Ok(PySlopeGeometry { inner })
    }

    /// Number of slopes (2 × valid pixels per pupil).
    #[getter]
    fn n_slopes(&self) -> usize {
        self.inner.reference.len()
    }

    /// slopes(frames): the reference-subtracted slope vector of a frame [S], or of every frame
    /// of a stack [N, S] (float64). A frame without flux is an error.
    fn slopes<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (f, single) = frames_of(frames, "frames")?;
        let s = slopes_of(&self.inner, &f)?;
        Ok(if single {
            PyArray1::from_vec(py, s.row(0).to_vec()).into_any()
        } else {
            PyArray2::from_owned_array(py, s).into_any()
        })
    }

    /// valid_flux(frames): the flux summed over the valid pixels (a float, or one per frame).
    fn valid_flux<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (f, single) = frames_of(frames, "frames")?;
        check_shape(&self.inner, &f)?;
        let v: Vec<f64> = f
            .axis_iter(Axis(0))
            .map(|x| self.inner.valid_flux(x))
            .collect();
        Ok(if single {
            PyFloat::new(py, v[0]).into_any()
        } else {
            PyArray1::from_vec(py, v).into_any()
        })
    }
}

fn check_shape(g: &tetrad_sim::SlopeGeometry, f: &Array3<f32>) -> PyResult<()> {
    let (_, h, w) = f.dim();
    if (h, w) != g.frame_shape {
        return Err(value_error(format!(
            "frames are {h}x{w} but the slope geometry is for {}x{}",
            g.frame_shape.0, g.frame_shape.1
        )));
    }
    Ok(())
}

fn slopes_of(g: &tetrad_sim::SlopeGeometry, f: &Array3<f32>) -> PyResult<Array2<f64>> {
    check_shape(g, f)?;
    let n = g.reference.len();
    let mut out = Array2::<f64>::zeros((f.dim().0, n));
    for (i, fr) in f.axis_iter(Axis(0)).enumerate() {
        let s = g
            .slopes_checked(fr)
            .map_err(|e| frame_error_text(i, f.dim().0, &e.to_string()))?;
        out.row_mut(i).assign(&ndarray::ArrayView1::from(&s));
    }
    Ok(out)
}

fn frame_error_text(i: usize, n: usize, msg: &str) -> PyErr {
    if n == 1 {
        value_error(msg.to_string())
    } else {
        value_error(format!("frame {i}: {msg}"))
    }
}

/// Slopes `[N, S]` of an array-like: 1-D is one vector.
fn slopes_matrix(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Array2<f64>> {
    let a = f64_array(obj, what)?;
    let v = a.as_array();
    let v2 = match v.ndim() {
        1 => v.insert_axis(Axis(0)),
        _ => v,
    };
    let m = v2.into_dimensionality::<ndarray::Ix2>().map_err(|_| {
        value_error(format!(
            "{what}: expected [N, S] or [S], got {:?}",
            a.shape()
        ))
    })?;
    if let Some(((r, c), x)) = m.indexed_iter().find(|(_, x)| !x.is_finite()) {
        return Err(value_error(format!(
            "{what}: frame {r}, slope {c} is not finite ({x})"
        )));
    }
    Ok(m.as_standard_layout().into_owned())
}

/// modal_scores(noiseless_slopes, noisy_slopes, denoised_slopes, interaction_matrix, n_modes)
///
/// The modal error ratio (Σ‖m_den − m_0‖² / Σ‖m_noisy − m_0‖², lower is better), the modal gain
/// (Σ m_den·m_0 / Σ m_0·m_0; 1 = unbiased) and their floors, with `m = pinv(IM[:, :n_modes]) s`.
/// Slopes are [N, S] (or [S]); the interaction matrix is [S, ≥ n_modes].
#[pyfunction]
fn modal_scores<'py>(
    py: Python<'py>,
    noiseless_slopes: &Bound<'py, PyAny>,
    noisy_slopes: &Bound<'py, PyAny>,
    denoised_slopes: &Bound<'py, PyAny>,
    interaction_matrix: &Bound<'py, PyAny>,
    n_modes: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let s0 = slopes_matrix(noiseless_slopes, "noiseless_slopes")?;
    let sn = slopes_matrix(noisy_slopes, "noisy_slopes")?;
    let sd = slopes_matrix(denoised_slopes, "denoised_slopes")?;
    let im = matrix_of(interaction_matrix, "interaction_matrix")?;
    for (name, s) in [("noisy_slopes", &sn), ("denoised_slopes", &sd)] {
        if s.dim() != s0.dim() {
            return Err(value_error(format!(
                "{name} is {:?} but noiseless_slopes is {:?}",
                s.dim(),
                s0.dim()
            )));
        }
    }
    if im.nrows() != s0.ncols() {
        return Err(value_error(format!(
            "interaction_matrix has {} rows but the slope vectors have {} slopes",
            im.nrows(),
            s0.ncols()
        )));
    }
    let tally = py.detach(|| -> PyResult<ModalTally> {
        let proj =
            ModalProjector::new(im.view(), n_modes).map_err(|e| value_error(e.to_string()))?;
        let mut t = ModalTally::default();
        for i in 0..s0.nrows() {
            let m0 = proj.project(&s0.row(i).to_vec());
            let mn = proj.project(&sn.row(i).to_vec());
            let md = proj.project(&sd.row(i).to_vec());
            t.add(&m0, &mn, &md, 0.0);
        }
        Ok(t)
    })?;
    let d = PyDict::new(py);
    d.set_item("modal_error_ratio", tally.error_ratio())?;
    d.set_item("modal_gain", tally.gain())?;
    d.set_item("modal_gain_noisy", tally.gain_noisy())?;
    d.set_item("zero_signal_ratio", tally.zero_signal_ratio())?;
    d.set_item("oracle_wiener_ratio", tally.oracle_wiener_ratio())?;
    d.set_item("modal_snr_median", tally.snr_median())?;
    d.set_item("modal_snr_median_noisy", tally.snr_median_noisy())?;
    d.set_item("frames", s0.nrows())?;
    d.set_item("n_modes", n_modes)?;
    Ok(d)
}

/// score_frames(denoiser, noisy_frames, noiseless_slopes, noiseless_valid_flux, geometry,
/// interaction_matrix, n_modes, alphas=None, mag=0)
///
/// Denoise every frame at each α (default: the denoiser's α) and score it as `tetrad evaluate`
/// does: one dict per α with the modal error ratio, modal gain (denoised and noisy), flux
/// change, σ̂ and the two floors.
#[pyfunction]
#[pyo3(signature = (denoiser, noisy_frames, noiseless_slopes, noiseless_valid_flux, geometry, interaction_matrix, n_modes, alphas=None, mag=0))]
#[allow(clippy::too_many_arguments)]
fn score_frames<'py>(
    py: Python<'py>,
    denoiser: &PyDenoiser,
    noisy_frames: &Bound<'py, PyAny>,
    noiseless_slopes: &Bound<'py, PyAny>,
    noiseless_valid_flux: Vec<f64>,
    geometry: &PySlopeGeometry,
    interaction_matrix: &Bound<'py, PyAny>,
    n_modes: usize,
    alphas: Option<Vec<f64>>,
    mag: u32,
) -> PyResult<Bound<'py, PyAny>> {
    let (noisy, _) = frames_of(noisy_frames, "noisy_frames")?;
    check_shape(&geometry.inner, &noisy)?;
    let s0 = slopes_matrix(noiseless_slopes, "noiseless_slopes")?;
    let im = matrix_of(interaction_matrix, "interaction_matrix")?;
    let alphas = alphas.unwrap_or_else(|| vec![denoiser.inner.config().alpha]);
    if alphas.is_empty() {
        return Err(value_error("alphas: give at least one α"));
    }
    let set = FrameSet {
        mag,
        n_modes,
        noisy: &noisy,
        noiseless_slopes: &s0,
        noiseless_valid_flux: &noiseless_valid_flux,
    };
    let d = denoiser.inner.as_ref();
    let pool = denoiser.pool.as_ref();
    let g = &geometry.inner;
    let scores = py
        .detach(|| {
            pool.install(|| {
                tetrad_experiments::reference::score_frames(&set, g, im.view(), d, &alphas)
            })
        })
        .map_err(|e| value_error(e.to_string()))?;
    let text = serde_json::to_string(&scores).map_err(|e| value_error(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// train_pca(frames, path=None, block=8, components=12, classes="shared",
/// unitary_iterations=0, sparsity=8, keep=None, pupils="frame", threads=None)
///
/// Train a PCA tile basis (as `tetrad train-pca --frames-from`) on a stack of noiseless frames
/// [N, H, W]. Writes the `.npz` atomically to `path` and returns None, or returns its bytes
/// when `path` is None. Use it as `Denoiser(basis="pca:" + path)`.
#[pyfunction]
#[pyo3(signature = (frames, path=None, block=8, components=12, classes="shared", unitary_iterations=0, sparsity=8, keep=None, pupils="frame", threads=None))]
#[allow(clippy::too_many_arguments)]
fn train_pca<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    path: Option<PathBuf>,
    block: usize,
    components: usize,
    classes: &str,
    unitary_iterations: usize,
    sparsity: usize,
    keep: Option<usize>,
    pupils: &str,
    threads: Option<usize>,
) -> PyResult<Option<Bound<'py, PyBytes>>> {
    let (data, _) = frames_of(frames, "frames")?;
    let classes: TileClasses = classes
        .parse()
        .map_err(|e: String| value_error(format!("classes: {e}")))?;
    let pupils = pupils.parse().map_err(denoise_error)?;
    let opts = tetrad_experiments::learned::StackTraining {
        block,
        components,
        classes,
        unitary_iterations,
        sparsity,
        keep,
        pupils,
    };
    let (pool, _) = thread_pool(threads)?;
    let meta = serde_json::json!({"frames_from": "numpy", "frames": data.dim().0});
    let lb = py
        .detach(|| {
            pool.install(|| {
                tetrad_experiments::learned::train_tile_basis_on_stack(data.view(), &opts, meta)
            })
        })
        .map_err(|e| value_error(format!("{e:#}")))?;
    let bytes = lb.to_npz();
    match path {
        None => Ok(Some(PyBytes::new(py, &bytes))),
        Some(p) => {
            tetrad_experiments::npy::write_bytes_atomic(&p, &bytes)
                .map_err(|e| os_error(e.kind(), format!("writing {}: {e}", p.display())))?;
            Ok(None)
        }
    }
}

/// The module.
#[pymodule]
fn _tetrad(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyDenoiser>()?;
    m.add_class::<loop_denoiser::PyLoopDenoiser>()?;
    m.add_function(wrap_pyfunction!(_rust_allocations, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::simulate, m)?)?;
    m.add_class::<PySlopeGeometry>()?;
    m.add_function(wrap_pyfunction!(modal_scores, m)?)?;
    m.add_function(wrap_pyfunction!(score_frames, m)?)?;
    m.add_function(wrap_pyfunction!(train_pca, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // the numpy C API is imported on first use; importing numpy here gives a clear error early
    m.py().import("numpy")?;
    Ok(())
}
