//! `tetrad.LoopDenoiser`: the loop mode as a stateful object, one frame of a time series per
//! call (the Rust [`tetrad_denoise::LoopDenoiser`], kept across calls as the C handle keeps it).
//!
//! - Each call filters the next frame of the series (or the next `N` frames of a stack), in
//!   call order, bit for bit `tetrad denoise` with the same loop keys on the stack of those
//!   frames; `reset()` starts a new series.
//! - The filter runs on the calling thread with the GIL released (the loop mode uses one
//!   thread whatever `threads` says, as the CLI and the C handle do).
//! - **No heap allocation per frame once warm** on the Rust side, for the configs of the C
//!   header's guarantee: the frame is copied into a buffer the object keeps (numpy arrays are
//!   read without rust-numpy's borrow tracking, which allocates), the filter writes into a kept
//!   buffer, which is then copied into the output array — a new numpy array, or the caller's
//!   `out=` (then nothing at all is allocated but Python's small objects). Measured by the
//!   module's counting allocator (`tetrad._tetrad._rust_allocations`), tested in
//!   python/tests/test_loop.py.
//! - Calls on one object are serialised by a lock (a second thread waits, without the GIL).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use ndarray::{Array3, ArrayView2, ArrayViewMut2, Axis};
use numpy::npyffi::flags::NPY_ARRAY_WRITEABLE;
use numpy::{PyArray2, PyArray3, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyTuple};
use tetrad_denoise::{DenoiseConfig, DenoiseError};

use crate::{
    bad_pixel_map, build_denoiser, converted, denoise_error, frame_error, frames_of, os_error,
    parsed_config, thread_pool, value_error,
};

/// The series and its buffers.
struct State {
    lm: tetrad_denoise::LoopDenoiser,
    /// The current frame, copied out of the numpy array (row-major).
    input: Vec<f32>,
    /// The filtered frame (row-major).
    output: Vec<f32>,
}

impl State {
    /// Filter `input` (`dims`) into `output`: the next frame of the series.
    fn step(&mut self, dims: (usize, usize)) -> Result<f32, DenoiseError> {
        let n = dims.0 * dims.1;
        self.output.resize(n, 0.0);
        let frame = ArrayView2::from_shape(dims, &self.input[..n]).expect("n pixels");
        let out = ArrayViewMut2::from_shape(dims, &mut self.output[..n]).expect("n pixels");
        self.lm.denoise_into(frame, out)
    }
}

/// The loop mode of the denoiser: a time series of frames, one call per frame.
#[pyclass(name = "LoopDenoiser", module = "tetrad", frozen)]
pub(crate) struct PyLoopDenoiser {
    state: Mutex<State>,
    config: DenoiseConfig,
    threads: usize,
}

impl PyLoopDenoiser {
    fn build(
        cfg: DenoiseConfig,
        threads: Option<usize>,
        bad_pixels: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let bad = bad_pixels
            .filter(|b| !b.is_none())
            .map(bad_pixel_map)
            .transpose()?;
        // the same checks as `tetrad_new` (threads ≥ 1 when given; the pool is not used: the
        // loop mode runs on the calling thread)
        let threads = match threads {
            Some(t) => thread_pool(Some(t))?.1,
            None => rayon::current_num_threads(),
        };
        let d = build_denoiser(cfg.clone(), bad)?;
        // the library refuses what is outside the loop mode (noise models other than global
        // and gat, Hadamard pupils, a bad-pixel map), naming the key, as `tetrad denoise` does
        let lm = tetrad_denoise::LoopDenoiser::from_denoiser(d).map_err(denoise_error)?;
        Ok(PyLoopDenoiser {
            state: Mutex::new(State {
                lm,
                input: Vec::new(),
                output: Vec::new(),
            }),
            config: cfg,
            threads,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Copy a 2-D native float32 array into `buf` (row-major) without rust-numpy's borrow
/// tracking; its (rows, cols).
fn copy_frame(a: &Bound<'_, PyArray2<f32>>, buf: &mut Vec<f32>) -> (usize, usize) {
    // SAFETY: the GIL is held and the array is only read, here, into our own buffer; no Rust
    // code of this module holds a mutable view of a caller's array.
    let v = unsafe { a.as_array() };
    buf.clear();
    match v.as_slice() {
        Some(s) => buf.extend_from_slice(s),
        None => buf.extend(v.iter().copied()),
    }
    v.dim()
}

/// `obj` as a native float32 array: itself, or numpy's conversion (any real dtype).
fn f32_array_any<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    if obj.cast::<PyArray2<f32>>().is_ok() || obj.cast::<PyArray3<f32>>().is_ok() {
        return Ok(obj.clone());
    }
    converted(obj, "frame", "float32")
}

/// The caller's `out` array for a result of `shape`: native float32, writeable, that shape.
fn check_out<'py, D: ndarray::Dimension>(
    out: &Bound<'py, PyAny>,
    shape: &[usize],
) -> PyResult<Bound<'py, numpy::PyArray<f32, D>>> {
    let a = out.cast::<numpy::PyArray<f32, D>>().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err(format!(
            "out: expected a float32 numpy array of shape {shape:?}"
        ))
    })?;
    if a.shape() != shape {
        return Err(value_error(format!(
            "out has shape {:?} but the frame(s) {shape:?}",
            a.shape()
        )));
    }
    // SAFETY: a live array object.
    let flags = unsafe { (*a.as_array_ptr()).fields.flags };
    if flags & NPY_ARRAY_WRITEABLE == 0 {
        return Err(value_error("out is read-only"));
    }
    Ok(a.clone())
}

#[pymethods]
impl PyLoopDenoiser {
    /// LoopDenoiser(**config, threads=None, bad_pixels=None)
    ///
    /// Every key of the filter's TOML config, loop keys included (`loop_refresh`,
    /// `loop_sigma_refresh`, `loop_rotate`, `temporal`, `temporal_positions`). Without a loop
    /// key every frame is the per-frame filter (refresh 1). The loop mode runs on the calling
    /// thread: `threads` (≥ 1) is accepted for symmetry and changes nothing.
    #[new]
    #[pyo3(signature = (threads=None, bad_pixels=None, **config))]
    fn new(
        threads: Option<usize>,
        bad_pixels: Option<&Bound<'_, PyAny>>,
        config: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let cfg = parsed_config(config)?;
        cfg.validate().map_err(denoise_error)?;
        Self::build(cfg, threads, bad_pixels)
    }

    /// LoopDenoiser.from_toml(path, threads=None, bad_pixels=None): the config from a TOML file.
    #[staticmethod]
    #[pyo3(signature = (path, threads=None, bad_pixels=None))]
    fn from_toml(
        path: PathBuf,
        threads: Option<usize>,
        bad_pixels: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| os_error(e.kind(), format!("reading config {}: {e}", path.display())))?;
        let cfg = DenoiseConfig::from_toml_str(&text)
            .map_err(|e| value_error(format!("config file {}: {e}", path.display())))?;
        Self::build(cfg, threads, bad_pixels)
    }

    /// denoise(frame, out=None, return_sigma=False)
    ///
    /// Denoise the next frame of the series ([H, W], any real dtype and layout), or the next
    /// N frames of a stack [N, H, W]; returns float32 of the same shape (written into `out`, a
    /// float32 array of that shape, when given, and `out` returned), and σ̂ (a float, or one per
    /// frame) with `return_sigma`. A frame with a non-finite pixel is refused before any
    /// filtering and leaves the series as it was (for a stack: every frame is checked first).
    #[pyo3(signature = (frame, out=None, return_sigma=false))]
    fn denoise<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
        return_sigma: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let out = out.filter(|o| !o.is_none());
        let arr = f32_array_any(frame)?;
        let (result, sigma) = if let Ok(a) = arr.cast::<PyArray2<f32>>() {
            let (arr_out, s) = self.denoise_one(py, a, out)?;
            (arr_out, PyFloat::new(py, f64::from(s)).into_any())
        } else if let Ok(a) = arr.cast::<PyArray3<f32>>() {
            let (frames, _) = frames_of(a.as_any(), "frame")?;
            self.denoise_stack(py, frames, out)?
        } else {
            let shape = arr.cast::<numpy::PyUntypedArray>()?.shape().to_vec();
            return Err(value_error(format!(
                "frame: expected a 2-D frame [H, W] or a 3-D stack [N, H, W], got shape {shape:?}"
            )));
        };
        if return_sigma {
            Ok(PyTuple::new(py, [result, sigma])?.into_any())
        } else {
            Ok(result)
        }
    }

    /// reset(): start a new series (the kept block matches, σ̂ and frame history are dropped;
    /// the next frame is filtered as the first of a series, e.g. after a loop reset).
    fn reset(&self, py: Python<'_>) {
        py.detach(|| self.lock().lm.reset());
    }

    /// Frames filtered since construction or the last `reset()`.
    #[getter]
    fn frames(&self, py: Python<'_>) -> u64 {
        py.detach(|| self.lock().lm.frames())
    }

    /// The loop-mode parameters as a dict (refresh, sigma_refresh, rotate, temporal,
    /// temporal_positions).
    #[getter]
    fn loop_config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = py.detach(|| self.lock().lm.config());
        let d = PyDict::new(py);
        d.set_item("refresh", c.refresh)?;
        d.set_item("sigma_refresh", c.sigma_refresh)?;
        d.set_item("rotate", c.rotate)?;
        d.set_item("temporal", c.temporal)?;
        d.set_item("temporal_positions", c.temporal_positions)?;
        Ok(d)
    }

    /// The filter config as TOML text (`from_toml` reads it back).
    fn config_toml(&self) -> String {
        self.config.to_toml_string()
    }

    /// The `threads` given (the loop mode itself runs on the calling thread).
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Benchmark helper: filter each frame of the stack `frames` [N, H, W] as the next frames
    /// of this series (the series advances), and return the seconds of each Rust
    /// `LoopDenoiser::denoise_into` call, timed in Rust around the same call `denoise` makes
    /// (no Python, no copies): the reference of the object's call overhead
    /// (python/bench/loop_overhead.py).
    fn _rust_call_seconds(&self, py: Python<'_>, frames: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        let (frames, _) = frames_of(frames, "frames")?;
        py.detach(|| {
            let mut st = self.lock();
            let (n, h, w) = frames.dim();
            let mut t = Vec::with_capacity(n);
            for (i, f) in frames.axis_iter(Axis(0)).enumerate() {
                st.input.clear();
                st.input.extend(f.iter().copied());
                let t0 = Instant::now();
                let r = st.step((h, w));
                t.push(t0.elapsed().as_secs_f64());
                r.map_err(|e| frame_error(i, e))?;
            }
            Ok(t)
        })
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let c = &self.config;
        let lc = c.loop_config().unwrap_or_default();
        format!(
            "LoopDenoiser(basis={:?}, alpha={}, noise={:?}, loop=\"{lc}\", frames={})",
            c.basis.to_string(),
            c.alpha,
            c.noise.name(),
            self.lock_detached(py).lm.frames()
        )
    }
}

impl PyLoopDenoiser {
    /// One frame: the copy in, the filter without the GIL, the copy out.
    fn denoise_one<'py>(
        &self,
        py: Python<'py>,
        a: &Bound<'py, PyArray2<f32>>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyAny>, f32)> {
        let dims = a.dims();
        let dest = out
            .map(|o| check_out::<ndarray::Ix2>(o, &[dims[0], dims[1]]))
            .transpose()?;
        let mut st = self.lock_detached(py);
        let dims = copy_frame(a, &mut st.input);
        let state = &mut *st;
        let sigma = py.detach(|| state.step(dims)).map_err(denoise_error)?;
        let n = dims.0 * dims.1;
        let src = ArrayView2::from_shape(dims, &st.output[..n]).expect("n pixels");
        let dest = match dest {
            Some(d) => d,
            // SAFETY: a new array, every element written below before Python sees it.
            None => unsafe { PyArray2::<f32>::new(py, dims, false) },
        };
        // SAFETY: the GIL is held; no other view of `dest` is alive in Rust.
        unsafe { dest.as_array_mut() }.assign(&src);
        Ok((dest.into_any(), sigma))
    }

    /// A stack: every frame checked, then the frames in order.
    fn denoise_stack<'py>(
        &self,
        py: Python<'py>,
        frames: Array3<f32>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (n, h, w) = frames.dim();
        let dest = out
            .map(|o| check_out::<ndarray::Ix3>(o, &[n, h, w]))
            .transpose()?;
        for (i, f) in frames.axis_iter(Axis(0)).enumerate() {
            if let Some(((row, col), &value)) = f.indexed_iter().find(|(_, v)| !v.is_finite()) {
                return Err(frame_error(i, DenoiseError::NonFinite { row, col, value }));
            }
        }
        let mut st = self.lock_detached(py);
        let state = &mut *st;
        let (result, sigmas) = py.detach(|| {
            let mut result = Array3::<f32>::zeros((n, h, w));
            let mut sigmas = Vec::with_capacity(n);
            for (i, (f, mut o)) in frames
                .axis_iter(Axis(0))
                .zip(result.axis_iter_mut(Axis(0)))
                .enumerate()
            {
                let s = state.lm.denoise_into(f, o.view_mut());
                sigmas.push(s.map_err(|e| frame_error(i, e))?);
            }
            Ok::<_, PyErr>((result, sigmas))
        })?;
        let arr = match dest {
            Some(d) => {
                // SAFETY: the GIL is held; no other view of `d` is alive in Rust.
                unsafe { d.as_array_mut() }.assign(&result);
                d.into_any()
            }
            None => PyArray3::from_owned_array(py, result).into_any(),
        };
        Ok((arr, numpy::PyArray1::from_vec(py, sigmas).into_any()))
    }

    /// The lock, waited for without the GIL (a thread that holds it may be waiting for the GIL
    /// to copy its output out), then taken with it.
    fn lock_detached(&self, py: Python<'_>) -> std::sync::MutexGuard<'_, State> {
        loop {
            match self.state.try_lock() {
                Ok(g) => return g,
                Err(std::sync::TryLockError::Poisoned(p)) => return p.into_inner(),
                Err(std::sync::TryLockError::WouldBlock) => py.detach(|| drop(self.lock())),
            }
        }
    }
}
