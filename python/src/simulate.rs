//! `tetrad.simulate`: the bundled SCAO closed loop from Python, built by the same library code
//! as `tetrad simulate` ([`tetrad_experiments::simulate`]), so that its result is the CLI's,
//! bit for bit; plus a Python callable as the frame processor and a progress callback.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use ndarray::ArrayViewMut2;
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use tetrad_experiments::simulate::{
    FilterOptions, LoopKeys, ProcessorChoice, SimulateSpec, result_json, train,
};
use tetrad_sim::{FrameProcessor, Processed, ProcessorError, RunOptions};

use crate::{f32_array, os_error, thread_pool, value_error};

/// The first Python exception raised inside the loop (a processor's or the progress
/// callback's), raised again when the loop returns.
type Raised = Arc<Mutex<Option<PyErr>>>;

fn keep_first(raised: &Raised, e: PyErr) {
    let mut r = raised.lock().unwrap_or_else(|p| p.into_inner());
    if r.is_none() {
        *r = Some(e);
    }
}

/// A Python callable `processor(frame) -> frame` as the loop's frame processor.
struct PyProcessor {
    f: Py<PyAny>,
    name: String,
    raised: Raised,
}

impl FrameProcessor for PyProcessor {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn process(&mut self, mut frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError> {
        Python::attach(|py| -> PyResult<()> {
            let arr = PyArray2::from_array(py, &frame);
            let out = self.f.bind(py).call1((arr,))?;
            let a = f32_array(&out, "processor output")?;
            let v = a.as_array();
            if v.shape() != frame.shape() {
                return Err(value_error(format!(
                    "processor output has shape {:?} but the frame {:?}",
                    v.shape(),
                    frame.shape()
                )));
            }
            frame.assign(
                &v.into_dimensionality::<ndarray::Ix2>()
                    .map_err(|e| value_error(format!("processor output: {e}")))?,
            );
            Ok(())
        })
        .map_err(|e| {
            let msg = e.to_string();
            keep_first(&self.raised, e);
            ProcessorError(msg)
        })?;
        Ok(Processed::InPlace)
    }
}

/// Any processor, stopped at the next frame once `stop` is set (a Python exception in the
/// progress callback, or a signal such as Ctrl-C): the observers cannot stop a run.
struct Stoppable<'a> {
    inner: Box<dyn FrameProcessor + 'a>,
    stop: Arc<std::sync::atomic::AtomicBool>,
}

impl FrameProcessor for Stoppable<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn begin(&mut self, run: &tetrad_sim::RunStart) -> Result<(), ProcessorError> {
        self.inner.begin(run)
    }
    fn process(&mut self, frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError> {
        if self.stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(ProcessorError("stopped from Python".into()));
        }
        self.inner.process(frame)
    }
}

/// An error of the library as the Python exception of its cause: `OSError` (…) for a file,
/// `ValueError` otherwise, with the whole chain as the message.
fn anyhow_error(e: anyhow::Error) -> PyErr {
    let msg = format!("{e:#}");
    match e.chain().find_map(|c| c.downcast_ref::<std::io::Error>()) {
        Some(io) => os_error(io.kind(), msg),
        None => value_error(msg),
    }
}

/// The Python keyword argument of a [`FilterOptions`] field (or of the processor hint).
fn option_name(field: &str) -> String {
    match field {
        "loop_keys" => {
            "loop_refresh/loop_sigma_refresh/loop_rotate/temporal/temporal_positions".into()
        }
        "processor=paper" => "processor=\"paper\"".into(),
        f => f.into(),
    }
}

/// The `config` argument: a TOML file (a path, or a string ending in `.toml`), or TOML text.
fn overrides(config: Option<&Bound<'_, PyAny>>) -> PyResult<Option<(String, String)>> {
    let Some(c) = config.filter(|c| !c.is_none()) else {
        return Ok(None);
    };
    let path = if let Ok(s) = c.cast::<PyString>() {
        let s = s.to_str()?;
        let is_path = !s.contains('\n') && !s.contains('=') && s.trim_end().ends_with(".toml");
        if !is_path {
            return Ok(Some(("config (TOML text)".into(), s.to_string())));
        }
        PathBuf::from(s)
    } else {
        c.extract::<PathBuf>().map_err(|_| {
            PyTypeError::new_err("config: expected a TOML file path or TOML text (str)")
        })?
    };
    let text = std::fs::read_to_string(&path)
        .map_err(|e| os_error(e.kind(), format!("reading {}: {e}", path.display())))?;
    Ok(Some((format!("config {}", path.display()), text)))
}

/// simulate(preset="vlt-paper", config=None, *, processor="noisy", …) — see the stubs.
#[pyfunction]
#[pyo3(signature = (
    preset="vlt-paper", config=None, *, processor=None, progress=None, psf=false,
    kl_coefficients=false, telemetry=false, threads=None,
    mag=None, freq=None, ron=None, modes=None, modulation=None, r0=None, iterations=None,
    discard=None, seed=None,
    alpha=None, loop_refresh=None, loop_sigma_refresh=None, loop_rotate=false, temporal=None,
    temporal_positions=None, pupils=None, basis=None, noise=None, estimator=None, sigma=None,
    pilot=None, alpha_scheme=None, filter_config=None,
    controller=None, normalisation=None, measurement=None, tuned=None,
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn simulate<'py>(
    py: Python<'py>,
    preset: &str,
    config: Option<&Bound<'py, PyAny>>,
    processor: Option<&Bound<'py, PyAny>>,
    progress: Option<&Bound<'py, PyAny>>,
    psf: bool,
    kl_coefficients: bool,
    telemetry: bool,
    threads: Option<usize>,
    mag: Option<f64>,
    freq: Option<f64>,
    ron: Option<f64>,
    modes: Option<usize>,
    modulation: Option<f64>,
    r0: Option<f64>,
    iterations: Option<usize>,
    discard: Option<usize>,
    seed: Option<u64>,
    alpha: Option<f64>,
    loop_refresh: Option<usize>,
    loop_sigma_refresh: Option<usize>,
    loop_rotate: bool,
    temporal: Option<usize>,
    temporal_positions: Option<usize>,
    pupils: Option<String>,
    basis: Option<String>,
    noise: Option<String>,
    estimator: Option<String>,
    sigma: Option<f64>,
    pilot: Option<String>,
    alpha_scheme: Option<String>,
    filter_config: Option<PathBuf>,
    controller: Option<String>,
    normalisation: Option<String>,
    measurement: Option<String>,
    tuned: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let raised: Raised = Arc::default();
    let processor = processor.filter(|p| !p.is_none());
    let (choice, custom) = match processor {
        None => (ProcessorChoice::Noisy, None),
        Some(p) if p.is_callable() => {
            let name = p
                .getattr("__qualname__")
                .or_else(|_| p.getattr("__name__"))
                .and_then(|n| n.extract::<String>())
                .unwrap_or_else(|_| {
                    p.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                });
            let proc = PyProcessor {
                f: p.clone().unbind(),
                name: format!("python:{name}"),
                raised: raised.clone(),
            };
            (ProcessorChoice::Custom, Some(proc))
        }
        Some(p) => match p.extract::<String>().as_deref() {
            Ok("noisy" | "none") => (ProcessorChoice::Noisy, None),
            Ok("paper") => (ProcessorChoice::Paper, None),
            Ok(other) => {
                return Err(value_error(format!(
                    "processor: unknown processor '{other}' (\"noisy\", \"paper\", or a \
                     callable frame -> frame)"
                )));
            }
            Err(_) => {
                return Err(PyTypeError::new_err(
                    "processor: expected \"noisy\", \"paper\" or a callable frame -> frame",
                ));
            }
        },
    };
    let progress = progress
        .filter(|p| !p.is_none())
        .map(|p| p.clone().unbind());
    let spec = SimulateSpec {
        preset: preset.to_string(),
        overrides: overrides(config)?,
        mag,
        freq,
        ron,
        modes,
        modulation,
        r0,
        iterations,
        discard,
        seed,
        processor: choice,
        filter: FilterOptions {
            filter_config,
            alpha,
            loop_keys: LoopKeys {
                loop_refresh,
                loop_sigma_refresh,
                loop_rotate,
                temporal,
                temporal_positions,
            },
            pupils,
            basis,
            noise,
            estimator,
            sigma,
            pilot,
            alpha_scheme,
        },
        controller,
        normalisation,
        measurement,
        tuned,
    };
    let (pool, _) = thread_pool(threads)?;
    let options = RunOptions {
        psf_padding: psf.then_some(4),
        kl_coefficients: kl_coefficients.then_some(usize::MAX),
        telemetry,
        ..RunOptions::default()
    };
    let progress_raised = raised.clone();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let run = py.detach(|| {
        pool.install(|| -> anyhow::Result<_> {
            let mut cfg = spec.loop_config()?;
            let mut notes = Vec::new();
            let (denoise, training) =
                spec.setup(&mut cfg, &option_name, &mut |n: String| notes.push(n))?;
            train(&mut cfg, denoise.as_ref(), &training, &mut |n: String| {
                notes.push(n)
            })?;
            let iterations = cfg.run.iterations;
            let stop_tick = stop.clone();
            let mut tick = |step: usize| {
                if stop_tick.load(std::sync::atomic::Ordering::Relaxed) {
                    return;
                }
                Python::attach(|py| {
                    let r = py.check_signals().and_then(|_| match &progress {
                        Some(cb) => cb.bind(py).call1((step + 1, iterations)).map(|_| ()),
                        None => Ok(()),
                    });
                    if let Err(e) = r {
                        keep_first(&progress_raised, e);
                        stop_tick.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                });
            };
            let label = format!("mag {}", cfg.run.magnitude);
            let out = tetrad_experiments::run::run_loop_with_processor(
                &cfg,
                |sys| {
                    let inner = match custom {
                        Some(p) => Box::new(p) as Box<dyn FrameProcessor>,
                        None => tetrad_experiments::run::loop_processor(sys, denoise.as_ref())?,
                    };
                    Ok(Box::new(Stoppable {
                        inner,
                        stop: stop.clone(),
                    }) as Box<dyn FrameProcessor>)
                },
                &options,
                &label,
                &mut [&mut tick],
            )?;
            let psf_peak = out
                .recordings
                .psf
                .as_ref()
                .map(|(_, p)| p.iter().copied().fold(0.0, f64::max));
            let doc = result_json(
                &out.result,
                out.calibration_s,
                &cfg,
                denoise.as_ref(),
                psf_peak,
            )?;
            Ok((serde_json::to_string(&doc)?, out, notes))
        })
    });
    if let Some(e) = raised.lock().unwrap_or_else(|p| p.into_inner()).take() {
        // the Python exception of the processor or of the progress callback, as raised
        return Err(e);
    }
    let (text, out, notes) = run.map_err(anyhow_error)?;
    let d = py
        .import("json")?
        .call_method1("loads", (text,))?
        .cast_into::<PyDict>()?;
    d.set_item(
        "residual_rms_nm_per_step",
        PyArray1::from_slice(py, &out.result.residual_rms_nm_per_step),
    )?;
    let rec = out.recordings;
    if let Some((side, p)) = rec.psf {
        d.set_item("psf", PyArray1::from_vec(py, p).reshape([side, side])?)?;
    }
    if let Some((n, c)) = rec.kl_coefficients {
        let steps = c.len() / n.max(1);
        d.set_item(
            "kl_coefficients",
            PyArray1::from_vec(py, c).reshape([steps, n])?,
        )?;
    }
    if let Some(t) = rec.telemetry {
        let n = t.n_modes;
        let td = PyDict::new(py);
        td.set_item("n_modes", n)?;
        for (k, v) in [
            ("pol", t.pol),
            ("residual", t.residual),
            ("measurement", t.measurement),
        ] {
            let steps = v.len() / n.max(1);
            td.set_item(k, PyArray1::from_vec(py, v).reshape([steps, n])?)?;
        }
        d.set_item("telemetry", td)?;
    }
    d.set_item("notes", notes)?;
    Ok(d)
}
