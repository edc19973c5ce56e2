//! # tetrad-capi
//!
//! The C ABI of the tetrad denoiser: `libtetrad.a` / `libtetrad.so` and the header
//! `capi/include/tetrad.h` (generated from this file by cbindgen; `capi/tests/header.rs` fails
//! when the checked-in header is stale). See `capi/README.md` for building and linking.
//!
//! Every `extern "C"` function runs its body under [`std::panic::catch_unwind`]: a panic
//! becomes [`TetradStatus::Panic`] (or a NULL handle) with its message in
//! [`tetrad_last_error`], never an unwind across the FFI boundary. Pointers and sizes are
//! checked before any slice is formed (NULL, zero sizes, overflowing sizes, misaligned
//! pointers, overlapping input and output).
#![warn(missing_docs)]

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;

use ndarray::{ArrayView2, ArrayViewMut2, ShapeBuilder};
use tetrad_denoise::{DenoiseConfig, DenoiseError, Denoiser};

/// Status of a tetrad call: `TETRAD_STATUS_OK` (0) or a negative error code; the message of a
/// failed call is in `tetrad_last_error()`.
#[repr(i32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TetradStatus {
    /// Success.
    Ok = 0,
    /// A required pointer argument is NULL.
    NullPointer = -1,
    /// A size is invalid: zero rows or columns, a row stride smaller than the row, a frame
    /// whose byte size overflows, a misaligned pointer, or input and output buffers that
    /// overlap.
    InvalidArgument = -2,
    /// The frame has a NaN or infinite pixel (the message names the first one, row-major).
    NonFinite = -3,
    /// The frame is smaller than one block (or than the noise estimator needs).
    FrameTooSmall = -4,
    /// The configuration is invalid: TOML syntax, an unknown key, a value out of range, or the
    /// thread pool could not be built (only from `tetrad_new`).
    Config = -5,
    /// Any other error of the denoiser.
    Denoise = -6,
    /// A panic inside the library (a bug): caught at the boundary, the message says where.
    Panic = -7,
}

/// An opaque denoiser handle, from `tetrad_new`, released by `tetrad_free`.
///
/// A handle holds one configured denoiser and its reusable buffers. Calls on one handle are
/// serialised by an internal lock (a second thread waits); for parallel denoising use one
/// handle per thread.
pub struct TetradDenoiser {
    inner: Mutex<Inner>,
}

/// The state behind a handle.
struct Inner {
    denoiser: Denoiser,
    /// The loop mode, when the config sets a loop key (`loop_refresh`, `loop_rotate`,
    /// `temporal`, …): successive calls are one time series.
    series: Option<tetrad_denoise::LoopDenoiser>,
    threads: Threads,
    /// f32 copies of an f64 frame and of its output (`tetrad_denoise_f64`), reused.
    input: Vec<f32>,
    output: Vec<f32>,
}

/// Where a handle's denoiser runs.
enum Threads {
    /// On the calling thread, with reused buffers ([`Denoiser::denoise_into`]).
    Calling,
    /// On rayon's global pool (all cores).
    Global,
    /// On the handle's own rayon pool.
    Pool(rayon::ThreadPool),
}

thread_local! {
    /// The message of the last failed call on this thread (None after a successful call).
    static LAST_ERROR: RefCell<Option<CString>> = const { RefCell::new(None) };
}

/// Record the message of a failed call (interior NUL bytes, which no message has, are cut).
fn set_error(message: &str) {
    let bytes: Vec<u8> = message.bytes().take_while(|&b| b != 0).collect();
    let c = CString::new(bytes).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = Some(c));
}

/// Forget the last message (a successful call; no allocation).
fn clear_error() {
    LAST_ERROR.with(|e| {
        if let Ok(mut e) = e.try_borrow_mut() {
            e.take();
        }
    });
}

/// A failed call: its status and message.
struct Failure(TetradStatus, String);

impl Failure {
    fn new(status: TetradStatus, message: impl Into<String>) -> Self {
        Failure(status, message.into())
    }
}

impl From<DenoiseError> for Failure {
    fn from(e: DenoiseError) -> Self {
        use tetrad_denoise::DenoiseError as E;
        use tetrad_noise::NoiseError as N;
        let status = match &e {
            E::NonFinite { .. } | E::Noise(N::NonFinite { .. }) => TetradStatus::NonFinite,
            E::FrameTooSmall { .. } | E::Noise(N::FrameTooSmall { .. }) => {
                TetradStatus::FrameTooSmall
            }
            _ => TetradStatus::Denoise,
        };
        Failure(status, e.to_string())
    }
}

/// The message of a caught panic.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown payload".into());
    format!("internal panic (a bug in tetrad): {what}")
}

/// Run a call's body: its status, the message recorded on failure, panics caught.
fn guarded(body: impl FnOnce() -> Result<(), Failure>) -> TetradStatus {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => {
            clear_error();
            TetradStatus::Ok
        }
        Ok(Err(Failure(status, message))) => {
            set_error(&message);
            status
        }
        Err(payload) => {
            set_error(&panic_message(payload.as_ref()));
            TetradStatus::Panic
        }
    }
}

/// The version of the library, e.g. `"0.1.0"` (a static string; never free it).
#[unsafe(no_mangle)]
pub extern "C" fn tetrad_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

/// The message of the last failed tetrad call on the calling thread, as the Rust error's
/// `Display` prints it (what the `tetrad` CLI prints), or `""` when the last call on this
/// thread succeeded (or none was made). Never NULL. The string belongs to the library: it
/// stays valid until the next tetrad call on the same thread; copy it to keep it.
#[unsafe(no_mangle)]
pub extern "C" fn tetrad_last_error() -> *const c_char {
    catch_unwind(|| {
        LAST_ERROR.with(|e| match e.try_borrow().ok().as_deref() {
            Some(Some(c)) => c.as_ptr(),
            _ => c"".as_ptr(),
        })
    })
    .unwrap_or(c"".as_ptr())
}

/// Create a denoiser from a configuration.
///
/// `config_toml`: a NUL-terminated UTF-8 TOML document with the keys of the denoiser config
/// (the file of the CLI's `--config`, e.g. `"alpha = 2.0\nsigma = 3.5\n"`); `""` gives the
/// defaults (the paper's filter). Unknown keys are errors.
///
/// `threads`: where the filter runs. `1`: on the calling thread only (no thread pool; the
/// zero-allocation path, see `tetrad_denoise`). `0`: on the process-wide rayon pool, one
/// thread per core. `n > 1`: on a pool of `n` threads owned by this handle. The output bits
/// are the same for every choice.
///
/// Returns the handle, or NULL on error with the message in `tetrad_last_error()` (a
/// `TETRAD_STATUS_NULL_POINTER` or `TETRAD_STATUS_CONFIG` condition: NULL `config_toml`,
/// invalid UTF-8, bad TOML, a value out of range, a pool that could not be built).
///
/// # Safety
/// `config_toml` must be NULL or point to a NUL-terminated string.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn tetrad_new(
    config_toml: *const c_char,
    threads: u32,
) -> *mut TetradDenoiser {
    let mut handle = std::ptr::null_mut();
    guarded(|| {
        if config_toml.is_null() {
            return Err(Failure::new(
                TetradStatus::NullPointer,
                "config_toml is NULL (pass \"\" for the defaults)",
            ));
        }
        // SAFETY: non-NULL and NUL-terminated (the caller's contract).
        let text = unsafe { CStr::from_ptr(config_toml) }
            .to_str()
            .map_err(|e| Failure::new(TetradStatus::Config, format!("config: not UTF-8 ({e})")))?;
        let config = DenoiseConfig::from_toml_str(text)
            .map_err(|e| Failure::new(TetradStatus::Config, e.to_string()))?;
        let build = |c: DenoiseConfig| {
            Denoiser::new(c).map_err(|e| Failure::new(TetradStatus::Config, e.to_string()))
        };
        let series = match config.loop_config() {
            Some(_) => Some(
                tetrad_denoise::LoopDenoiser::from_denoiser(build(config.clone())?)
                    .map_err(|e| Failure::new(TetradStatus::Config, e.to_string()))?,
            ),
            None => None,
        };
        let denoiser = build(config)?;
        let threads = match threads {
            0 => Threads::Global,
            1 => Threads::Calling,
            n => Threads::Pool(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n as usize)
                    .thread_name(|i| format!("tetrad-{i}"))
                    .build()
                    .map_err(|e| {
                        Failure::new(TetradStatus::Config, format!("thread pool of {n}: {e}"))
                    })?,
            ),
        };
        handle = Box::into_raw(Box::new(TetradDenoiser {
            inner: Mutex::new(Inner {
                denoiser,
                series,
                threads,
                input: Vec::new(),
                output: Vec::new(),
            }),
        }));
        Ok(())
    });
    handle
}

/// Release a handle from `tetrad_new` (its buffers and thread pool). NULL is ignored.
///
/// # Safety
/// `handle` must be NULL or a handle from `tetrad_new` not yet freed, and no other thread may
/// be using it.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn tetrad_free(handle: *mut TetradDenoiser) {
    if handle.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: from `Box::into_raw` in `tetrad_new`, freed once (the caller's contract).
        drop(unsafe { Box::from_raw(handle) });
    }));
}

/// Start a new time series on a loop-mode handle (a config with a loop key: `loop_refresh`,
/// `loop_rotate`, `temporal`, …): the kept block matches, σ̂ and frame history are dropped, so
/// the next frame is filtered as the first of a series (after a loop reset or an offload).
/// Does nothing on a per-frame handle. Returns `TETRAD_STATUS_OK`, or an error code for a NULL
/// handle.
///
/// # Safety
/// `handle` must be NULL or a live handle from `tetrad_new`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn tetrad_reset(handle: *mut TetradDenoiser) -> TetradStatus {
    guarded(|| {
        let inner = handle_ref(handle)?;
        let mut inner = inner.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(lm) = &mut inner.series {
            lm.reset();
        }
        Ok(())
    })
}

/// Denoise one frame: `rows × cols` float pixels (row-major, contiguous) from `in` into the
/// caller's buffer `out` (same size; must not overlap `in`). `sigma_out` (may be NULL)
/// receives the noise σ̂ the frame was filtered with (e-; the RMS σ̂ of a per-pixel noise
/// model, 1 for `gat`). Returns `TETRAD_STATUS_OK` or an error code, with the message in
/// `tetrad_last_error()`; on error `out` may have been partly written.
///
/// The output is bit for bit that of the Rust `Denoiser::denoise` (and of the CLI) with the
/// same config, on any CPU and for any `threads`. With a loop key in the config (the loop
/// mode, `LoopDenoiser`), successive calls on the handle are one time series, in call order:
/// bit for bit `tetrad denoise` on the stack of those frames (see `tetrad_reset`).
///
/// **Allocations.** With `threads = 1`, after the first call on a frame size, further calls
/// on frames of that size make no heap allocation at all when `noise` is `global` (with a
/// fixed `sigma` or any σ̂ estimator: `paper`, the default, `chen` or `mad`) or `gat`,
/// `pupils = "frame"`, the basis is a built-in one (`bior1.5`, `bior4.4`, `haar`, `dct`; not a
/// learned basis) and the α scheme is not a table by flux (a failing call allocates its error
/// message). Otherwise (the `map` and `fit` noise models, bad pixels, Hadamard pupils), and
/// with `threads != 1` (rayon jobs, per-frame buffers), calls allocate per frame; the results
/// are the same.
///
/// # Safety
/// `handle` must be a live handle; `in` must point to `rows * cols` readable floats and `out`
/// to `rows * cols` writable floats; `sigma_out` must be NULL or point to a writable float.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn tetrad_denoise(
    handle: *mut TetradDenoiser,
    r#in: *const f32,
    rows: usize,
    cols: usize,
    out: *mut f32,
    sigma_out: *mut f32,
) -> TetradStatus {
    // SAFETY: the caller's contract, as for `tetrad_denoise_strided` with strides = cols.
    unsafe { tetrad_denoise_strided(handle, r#in, rows, cols, cols, out, cols, sigma_out) }
}

/// `tetrad_denoise` with row strides: row `r` of the frame starts at `in + r * in_stride`,
/// row `r` of the output at `out + r * out_stride` (strides in elements, each ≥ `cols`; the
/// gaps between rows of `out` are not written). Input and output must not overlap (gaps
/// included). Same results, errors and allocation behaviour as `tetrad_denoise`.
///
/// # Safety
/// `handle` must be a live handle; `in` must point to `(rows − 1) * in_stride + cols`
/// readable floats, `out` to `(rows − 1) * out_stride + cols` writable floats; `sigma_out`
/// must be NULL or point to a writable float.
#[unsafe(no_mangle)]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn tetrad_denoise_strided(
    handle: *mut TetradDenoiser,
    r#in: *const f32,
    rows: usize,
    cols: usize,
    in_stride: usize,
    out: *mut f32,
    out_stride: usize,
    sigma_out: *mut f32,
) -> TetradStatus {
    guarded(|| {
        let inner = handle_ref(handle)?;
        let n_in = span::<f32>(r#in, rows, cols, in_stride, "in")?;
        let n_out = span::<f32>(out, rows, cols, out_stride, "out")?;
        check_disjoint::<f32, f32>(r#in, n_in, out, n_out)?;
        check_sigma_out(sigma_out)?;
        let mut inner = inner.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: `in` holds `n_in` floats and `out` `n_out` floats (the caller's contract),
        // both non-NULL and aligned (checked), not overlapping (checked).
        let (src, dst) = unsafe {
            (
                std::slice::from_raw_parts(r#in, n_in),
                std::slice::from_raw_parts_mut(out, n_out),
            )
        };
        let frame = ArrayView2::from_shape((rows, cols).strides((in_stride, 1)), src)
            .map_err(|e| Failure::new(TetradStatus::InvalidArgument, format!("in: {e}")))?;
        let dest = ArrayViewMut2::from_shape((rows, cols).strides((out_stride, 1)), dst)
            .map_err(|e| Failure::new(TetradStatus::InvalidArgument, format!("out: {e}")))?;
        let sigma = inner.denoise(frame, dest)?;
        write_sigma(sigma_out, sigma);
        Ok(())
    })
}

/// `tetrad_denoise` for double-precision frames: the pixels are converted to float (values
/// beyond float's range become ±infinity and are reported as non-finite), denoised, and the
/// result converted back to double (exactly). The handle keeps the float copies, so the
/// allocation behaviour is that of `tetrad_denoise`. `sigma_out` may be NULL.
///
/// # Safety
/// `handle` must be a live handle; `in` must point to `rows * cols` readable doubles and
/// `out` to `rows * cols` writable doubles, not overlapping; `sigma_out` must be NULL or point
/// to a writable double.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn tetrad_denoise_f64(
    handle: *mut TetradDenoiser,
    r#in: *const f64,
    rows: usize,
    cols: usize,
    out: *mut f64,
    sigma_out: *mut f64,
) -> TetradStatus {
    guarded(|| {
        let inner = handle_ref(handle)?;
        let n = span::<f64>(r#in, rows, cols, cols, "in")?;
        span::<f64>(out, rows, cols, cols, "out")?;
        check_disjoint::<f64, f64>(r#in, n, out, n)?;
        check_sigma_out(sigma_out)?;
        let mut guard = inner.lock().unwrap_or_else(|e| e.into_inner());
        let inner = &mut *guard;
        // SAFETY: as in `tetrad_denoise_strided`, for `n` doubles each.
        let (src, dst) = unsafe {
            (
                std::slice::from_raw_parts(r#in, n),
                std::slice::from_raw_parts_mut(out, n),
            )
        };
        let mut input = std::mem::take(&mut inner.input);
        let mut output = std::mem::take(&mut inner.output);
        input.clear();
        input.extend(src.iter().map(|&v| v as f32));
        output.resize(n, 0.0);
        let result = {
            let frame = ArrayView2::from_shape((rows, cols), &input[..]).expect("n pixels");
            let dest = ArrayViewMut2::from_shape((rows, cols), &mut output[..]).expect("n pixels");
            inner.denoise(frame, dest)
        };
        if result.is_ok() {
            for (d, &v) in dst.iter_mut().zip(&output) {
                *d = f64::from(v);
            }
        }
        inner.input = input;
        inner.output = output;
        let sigma = result?;
        if !sigma_out.is_null() {
            // SAFETY: non-NULL, aligned (checked), writable (the caller's contract).
            unsafe { sigma_out.write(f64::from(sigma)) };
        }
        Ok(())
    })
}

impl Inner {
    /// Denoise `frame` into `out` where the handle's `threads` says.
    fn denoise(
        &mut self,
        frame: ArrayView2<'_, f32>,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<f32, Failure> {
        if let Some(lm) = &mut self.series {
            // the loop mode: on the calling thread whatever `threads` says (one thread per
            // frame; see `LoopDenoiser`)
            return Ok(lm.denoise_into(frame, out)?);
        }
        let d = &self.denoiser;
        let run = || d.denoise(frame);
        let result = match &self.threads {
            Threads::Calling => return Ok(d.denoise_into(frame, out)?),
            Threads::Global => run(),
            Threads::Pool(pool) => pool.install(run),
        }?;
        out.assign(&result.frame);
        Ok(result.sigma)
    }
}

/// The handle behind a pointer.
fn handle_ref<'a>(handle: *mut TetradDenoiser) -> Result<&'a Mutex<Inner>, Failure> {
    if handle.is_null() {
        return Err(Failure::new(TetradStatus::NullPointer, "handle is NULL"));
    }
    // SAFETY: non-NULL and live (the caller's contract); only shared access (the lock).
    Ok(unsafe { &(*handle).inner })
}

/// The number of elements from the first to the last pixel of a `rows × cols` buffer with row
/// stride `stride`, after checking the pointer (non-NULL, aligned) and the sizes.
fn span<T>(
    ptr: *const T,
    rows: usize,
    cols: usize,
    stride: usize,
    name: &str,
) -> Result<usize, Failure> {
    if ptr.is_null() {
        return Err(Failure::new(
            TetradStatus::NullPointer,
            format!("{name} is NULL"),
        ));
    }
    if !ptr.is_aligned() {
        return Err(Failure::new(
            TetradStatus::InvalidArgument,
            format!("{name} is not aligned for its element type"),
        ));
    }
    if rows == 0 || cols == 0 {
        return Err(Failure::new(
            TetradStatus::InvalidArgument,
            format!("frame of {rows}x{cols} pixels: rows and cols must be at least 1"),
        ));
    }
    if stride < cols {
        return Err(Failure::new(
            TetradStatus::InvalidArgument,
            format!("{name}: row stride {stride} is smaller than the {cols} columns"),
        ));
    }
    (rows - 1)
        .checked_mul(stride)
        .and_then(|v| v.checked_add(cols))
        .filter(|&n| {
            n.checked_mul(size_of::<T>())
                .is_some_and(|b| b <= isize::MAX as usize)
        })
        .ok_or_else(|| {
            Failure::new(
                TetradStatus::InvalidArgument,
                format!("{name}: a {rows}x{cols} frame with row stride {stride} overflows"),
            )
        })
}

/// Input and output buffers must not overlap (a Rust slice and a mutable one of the same
/// memory would be undefined behaviour).
fn check_disjoint<A, B>(a: *const A, na: usize, b: *const B, nb: usize) -> Result<(), Failure> {
    let (a0, b0) = (a as usize, b as usize);
    let (a1, b1) = (a0 + na * size_of::<A>(), b0 + nb * size_of::<B>());
    if a0 < b1 && b0 < a1 {
        return Err(Failure::new(
            TetradStatus::InvalidArgument,
            "in and out overlap (denoising in place is not supported)",
        ));
    }
    Ok(())
}

/// `sigma_out` may be NULL, else aligned.
fn check_sigma_out<T>(sigma_out: *mut T) -> Result<(), Failure> {
    if !sigma_out.is_null() && !sigma_out.is_aligned() {
        return Err(Failure::new(
            TetradStatus::InvalidArgument,
            "sigma_out is not aligned",
        ));
    }
    Ok(())
}

fn write_sigma(sigma_out: *mut f32, sigma: f32) {
    if !sigma_out.is_null() {
        // SAFETY: non-NULL, aligned (checked), writable (the caller's contract).
        unsafe { sigma_out.write(sigma) };
    }
}
