//! Resumable parameter sweeps of closed loops (`tetrad sweep`).
//!
//! A **grid** (TOML) names a built-in loop preset, fixed overrides (`[set]`), axes (`[axes]`,
//! lists or ranges of dotted config keys), frame processors (`[[processors]]`), controllers
//! (`[[controllers]]`), the seeds and what to record. It expands to **points** (the cartesian
//! product axes × processors × controllers × seeds, in file order), and every point resolves
//! to a [`RunSpec`]: the whole loop config, the denoiser config (None: the noisy frames) and the
//! recording options. A run is a pure function of its spec; it is named by the 16-hex FNV-1a
//! hash of the spec's JSON and writes `RUNS/<hash>.json` atomically (a temporary file renamed
//! into place), so a run killed mid-way leaves no file that could pass for a finished one.
//! Points that resolve to the same spec (a `denoise.*` key on a noisy processor) share one run.
//!
//! **Resume.** Starting the same sweep again skips every run whose `RUNS/<hash>.json` exists and
//! carries its hash, and redoes none. A failed run writes `RUNS/<hash>.error.json` and is tried
//! again on the next start. `OUT/grid.json` records the grid (its hash, scale, source text and
//! points); starting another grid on the same folder is an error.
//!
//! **Shards.** `--shard i/n` runs the unique runs (sorted by hash) whose index is `i` modulo
//! `n`: disjoint slices for a SLURM job array ([`tetrad_lab::slurm`]). Shards may share `RUNS`.
//!
//! **Merge.** [`merge`] gathers the results of every point into rows ([`Merged`]) and
//! [`write_merged`] writes `merged.csv`, `merged.json`, `summary.md` (deterministic numbers
//! only, bit-identical for the same grid and seeds however and wherever the runs ran) and
//! `timings.csv` (ms per step, calibration time and where each run's calibration came from —
//! `fresh`, `stored`, `cached`, `extended from N` —, which are not).
//!
//! **Hash stability.** The hash covers every key of the resolved configs, file paths included
//! (a `pca:` basis or a modal-basis file is hashed by its path), so a new config key or a moved
//! file makes new runs rather than reusing old ones. A file changed in place keeps its path
//! and so its runs: give a retrained basis a new name (or a new `--runs` folder).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tetrad_denoise::DenoiseConfig;
use tetrad_sim::{ScaoConfig, System};

use crate::control::{LoopCase, loop_filter, run_case_full};
use crate::loop_run::{RunFile, load_config};
use crate::npy::{write_bytes_atomic, write_f32_atomic};
use tetrad_lab::fnv1a;
use tetrad_lab::grid::{self, check_finite, json_of, plain, set_dotted};
use tetrad_lab::job::{Job, JobError, JobOptions, Outcome, csv_field};
use tetrad_lab::runs::run_path;

/// Errors of grids, sweeps and merges; every message names the key, file or point.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The grid file does not parse.
    #[error("grid {file}: {message}")]
    Parse {
        /// Grid file (or source name).
        file: String,
        /// What is wrong.
        message: String,
    },
    /// A key of the grid is wrong.
    #[error("grid {file}: key '{key}': {message}")]
    Key {
        /// Grid file.
        file: String,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The output folder holds another grid's results.
    #[error("{path}: {message}; use another --out")]
    OtherGrid {
        /// The grid record.
        path: PathBuf,
        /// Which grids.
        message: String,
    },
    /// `--shard` out of range.
    #[error("--shard {index}/{count}: the index must be in 0..{count} and the count ≥ 1")]
    Shard {
        /// Index.
        index: usize,
        /// Count.
        count: usize,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A file holds something else than expected.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl From<tetrad_lab::LabError> for SweepError {
    fn from(e: tetrad_lab::LabError) -> Self {
        use tetrad_lab::LabError as L;
        match e {
            L::Io { path, source } => SweepError::Io { path, source },
            L::Invalid { path, message } => SweepError::Invalid { path, message },
            L::Shard { index, count } => SweepError::Shard { index, count },
            L::Parse { file, message } => SweepError::Parse { file, message },
            L::Key { file, key, message } => SweepError::Key { file, key, message },
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SweepError + '_ {
    move |source| SweepError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// What a run records beside its result.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Record {
    /// Modal telemetry, for the loop's modal gain (Σ m·e / Σ e² of the measurement against
    /// the true residual over the controlled modes and the recorded steps).
    pub telemetry: bool,
    /// Residual variance on this many modes of the basis (0: none).
    pub kl_modes: usize,
    /// The long-exposure K-band PSF (λ/(4D) pixels): a summary in the JSON and the image in
    /// `RUNS/<hash>.psf.npy`.
    pub psf: bool,
}

/// One run: everything its result depends on.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSpec {
    /// The loop, seeds included.
    pub config: ScaoConfig,
    /// The denoiser (None: the noisy frames).
    pub denoise: Option<DenoiseConfig>,
    /// What to record.
    pub record: Record,
}

impl RunSpec {
    /// The run's name: FNV-1a 64 of the spec's JSON, 16 hex digits.
    pub fn hash(&self) -> String {
        let text = serde_json::to_string(self).unwrap_or_default();
        format!("{:016x}", fnv1a(text.as_bytes()))
    }
}

/// A named set of overrides (a frame processor or a controller).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    /// Name (unique in its list).
    pub name: String,
    /// The denoiser runs (processors only).
    #[serde(default)]
    pub denoise: bool,
    /// Dotted-key overrides.
    #[serde(default)]
    pub set: toml::Table,
}

/// A parsed grid (at one scale).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Grid {
    /// Name.
    pub name: String,
    /// One line on what it is.
    pub description: String,
    /// The scale it was resolved at (`paper` unless a `[scales.NAME]` was applied).
    pub scale: String,
    /// Built-in loop preset.
    pub preset: String,
    /// Seeds (atmosphere S, noise S + 1).
    pub seeds: Vec<u64>,
    /// Fixed overrides.
    pub set: toml::Table,
    /// Axes, in file order.
    pub axes: Vec<GridAxis>,
    /// Frame processors.
    pub processors: Vec<Variant>,
    /// Controllers.
    pub controllers: Vec<Variant>,
    /// Recording.
    pub record: Record,
    /// Where it came from (file name), for messages.
    #[serde(skip)]
    pub source: String,
    /// The grid text (with its scales).
    #[serde(skip)]
    pub text: String,
}

/// One point of a grid.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Point {
    /// `magnitude=15.5,processor=denoised,controller=integrator,seed=11`.
    pub name: String,
    /// Seed.
    pub seed: u64,
    /// Processor name.
    pub processor: String,
    /// Controller name.
    pub controller: String,
    /// Axis values by full dotted key, in axis order.
    pub coords: Vec<(String, serde_json::Value)>,
    /// The run's hash.
    pub hash: String,
    /// The run.
    #[serde(skip)]
    pub spec: Option<RunSpec>,
}

/// Most points a grid may expand to ([`Grid::point_count`]). Every point is a closed-loop run
/// (seconds to minutes each; the paper's grids have ≤ 120 points), so more is a mistake in the
/// file — three 100-value ranges make 10⁶ points — and expanding it would hold every point's
/// resolved configs (a few KiB each) in memory at once. A grid beyond this is an error naming
/// the grid; split it into several grids.
pub const MAX_POINTS: usize = 10_000;

const TOP_KEYS: [&str; 10] = [
    "name",
    "description",
    "preset",
    "seeds",
    "record",
    "set",
    "axes",
    "processors",
    "controllers",
    "scales",
];

impl Grid {
    /// Parse a grid at its top-level (paper) scale, or at `scale` (a `[scales.NAME]` table
    /// whose keys override the top level; `set` and `axes` merged key by key). `paper` with
    /// no `[scales.paper]` is the top level.
    pub fn from_toml_str(text: &str, source: &str, scale: &str) -> Result<Grid, SweepError> {
        let kerr = |key: &str, message: String| SweepError::Key {
            file: source.to_string(),
            key: key.to_string(),
            message,
        };
        let top = grid::parse_scaled(text, source, scale, &TOP_KEYS)?;
        let name = match top.get("name") {
            Some(toml::Value::String(s)) if !s.is_empty() => s.clone(),
            _ => return Err(kerr("name", "a non-empty string is required".into())),
        };
        let description = match top.get("description") {
            Some(toml::Value::String(s)) => s.clone(),
            None => String::new(),
            Some(_) => return Err(kerr("description", "must be a string".into())),
        };
        let preset = match top.get("preset") {
            Some(toml::Value::String(s)) => s.clone(),
            None => "vlt-paper".into(),
            Some(_) => return Err(kerr("preset", "must be a string".into())),
        };
        let seeds = grid::seeds_of(&top, source)?;
        let record: Record = match top.get("record") {
            None => Record::default(),
            Some(v) => v
                .clone()
                .try_into()
                .map_err(|e: toml::de::Error| kerr("record", e.message().to_string()))?,
        };
        let set = grid::set_of(&top, source)?;
        let axes = grid::axes_of(&top, source)?;
        let variants = |key: &str, default: &str| -> Result<Vec<Variant>, SweepError> {
            let list = match top.get(key) {
                None => vec![Variant {
                    name: default.into(),
                    denoise: false,
                    set: toml::Table::new(),
                }],
                Some(toml::Value::Array(a)) => a
                    .iter()
                    .enumerate()
                    .map(|(i, v)| {
                        v.clone()
                            .try_into::<Variant>()
                            .map_err(|e| kerr(&format!("{key}[{i}]"), e.message().to_string()))
                    })
                    .collect::<Result<Vec<_>, _>>()?,
                Some(_) => return Err(kerr(key, "must be an array of tables ([[...]])".into())),
            };
            if list.is_empty() {
                return Err(kerr(key, "empty list".into()));
            }
            let mut names = BTreeSet::new();
            for (i, v) in list.iter().enumerate() {
                if v.name.is_empty() || !names.insert(v.name.clone()) {
                    return Err(kerr(
                        &format!("{key}[{i}].name"),
                        format!("'{}' is empty or not unique", v.name),
                    ));
                }
                for (k, x) in &v.set {
                    check_finite(x).map_err(|m| kerr(&format!("{key}[{i}].set.\"{k}\""), m))?;
                }
            }
            Ok(list)
        };
        let processors = variants("processors", "noisy")?;
        let controllers = variants("controllers", "integrator")?;
        if let Some((i, _)) = controllers.iter().enumerate().find(|(_, c)| c.denoise) {
            return Err(kerr(
                &format!("controllers[{i}].denoise"),
                "the denoiser is a processor key".into(),
            ));
        }
        let grid = Grid {
            name,
            description,
            scale: scale.to_string(),
            preset,
            seeds,
            set,
            axes,
            processors,
            controllers,
            record,
            source: source.to_string(),
            text: text.to_string(),
        };
        grid.point_count()?;
        Ok(grid)
    }

    /// The number of points (axis values × processors × controllers × seeds); an error naming
    /// the grid when it exceeds [`MAX_POINTS`] (checked before anything is expanded).
    pub fn point_count(&self) -> Result<usize, SweepError> {
        let factors: Vec<usize> = self
            .axes
            .iter()
            .map(|a| a.values.len())
            .chain([
                self.processors.len(),
                self.controllers.len(),
                self.seeds.len(),
            ])
            .collect();
        let n = grid::product(&factors);
        match n {
            Some(n) if n <= MAX_POINTS => Ok(n),
            _ => Err(SweepError::Key {
                file: self.source.clone(),
                key: "axes".into(),
                message: format!(
                    "grid '{}' expands to {} points (axes × processors × controllers × seeds = {}), \
                     more than the limit of {MAX_POINTS}: split it into several grids",
                    self.name,
                    n.map_or_else(|| "too many".to_string(), |n| n.to_string()),
                    factors
                        .iter()
                        .map(|k| k.to_string())
                        .collect::<Vec<_>>()
                        .join(" × ")
                ),
            }),
        }
    }

    /// Read and parse a grid file.
    pub fn load(path: &Path, scale: &str) -> Result<Grid, SweepError> {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        Grid::from_toml_str(&text, &path.display().to_string(), scale)
    }

    /// The numeric values of the axis `key` (its full dotted key or its last segment), in
    /// order; empty when the grid has no such axis.
    pub fn axis_values(&self, key: &str) -> Vec<f64> {
        self.axes
            .iter()
            .find(|a| a.key == key || short_key(&a.key) == key)
            .map(|a| {
                a.values
                    .iter()
                    .filter_map(|v| match v {
                        toml::Value::Float(f) => Some(*f),
                        toml::Value::Integer(i) => Some(*i as f64),
                        _ => None,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The grid's hash (of its resolved, scaled form).
    pub fn hash(&self) -> String {
        let text = serde_json::to_string(self).unwrap_or_default();
        format!("{:016x}", fnv1a(text.as_bytes()))
    }

    /// All points, in order (axes in file order, then processors, controllers and seeds).
    /// Every key is checked against the loop and denoiser configs: an unknown key is an error
    /// naming it.
    pub fn expand(&self) -> Result<Vec<Point>, SweepError> {
        let kerr = |key: &str, message: String| SweepError::Key {
            file: self.source.clone(),
            key: key.to_string(),
            message,
        };
        self.point_count()?;
        let base = load_config(&self.preset, None).map_err(|e| kerr("preset", e.to_string()))?;
        let base_loop = toml::Table::try_from(&base).map_err(|e| kerr("preset", e.to_string()))?;
        // Check every key once against the base configs, so that errors name the key.
        let den_base = toml::Table::try_from(DenoiseConfig::default())
            .map_err(|e| kerr("denoise", e.to_string()))?;
        let mut keys: Vec<(String, String, toml::Value)> = Vec::new();
        for (k, v) in &self.set {
            keys.push((format!("set.\"{k}\""), k.clone(), v.clone()));
        }
        for a in &self.axes {
            for v in &a.values {
                keys.push((format!("axes.\"{}\"", a.key), a.key.clone(), v.clone()));
            }
        }
        for (list, what) in [
            (&self.processors, "processors"),
            (&self.controllers, "controllers"),
        ] {
            for (i, p) in list.iter().enumerate() {
                for (k, v) in &p.set {
                    keys.push((format!("{what}[{i}].set.\"{k}\""), k.clone(), v.clone()));
                }
            }
        }
        for (label, k, v) in &keys {
            if let Some(dk) = k.strip_prefix("denoise.") {
                let mut t = den_base.clone();
                set_dotted(&mut t, dk, v.clone()).map_err(|m| kerr(label, m))?;
                let d: DenoiseConfig = toml::Value::Table(t)
                    .try_into()
                    .map_err(|e: toml::de::Error| kerr(label, e.message().to_string()))?;
                d.validate().map_err(|e| kerr(label, e.to_string()))?;
            } else {
                let mut t = base_loop.clone();
                set_dotted(&mut t, k, v.clone()).map_err(|m| kerr(label, m))?;
                let _: ScaoConfig = toml::Value::Table(t)
                    .try_into()
                    .map_err(|e: toml::de::Error| kerr(label, e.message().to_string()))?;
            }
        }
        let combos = grid::combinations(&self.axes);
        let mut points = Vec::new();
        for combo in &combos {
            for p in &self.processors {
                for c in &self.controllers {
                    for &seed in &self.seeds {
                        let mut overrides: Vec<(&str, &toml::Value)> = Vec::new();
                        overrides.extend(self.set.iter().map(|(k, v)| (k.as_str(), v)));
                        overrides.extend(combo.iter().map(|&(ai, vi)| {
                            (self.axes[ai].key.as_str(), &self.axes[ai].values[vi])
                        }));
                        overrides.extend(p.set.iter().map(|(k, v)| (k.as_str(), v)));
                        overrides.extend(c.set.iter().map(|(k, v)| (k.as_str(), v)));
                        let spec = self.resolve(&base_loop, &overrides, p.denoise, seed)?;
                        let coords: Vec<(String, serde_json::Value)> = combo
                            .iter()
                            .map(|&(ai, vi)| {
                                (
                                    self.axes[ai].key.clone(),
                                    json_of(&self.axes[ai].values[vi]),
                                )
                            })
                            .collect();
                        let mut name: Vec<String> = coords
                            .iter()
                            .map(|(k, v)| format!("{}={}", short_key(k), plain(v)))
                            .collect();
                        name.push(format!("processor={}", p.name));
                        name.push(format!("controller={}", c.name));
                        name.push(format!("seed={seed}"));
                        points.push(Point {
                            name: name.join(","),
                            seed,
                            processor: p.name.clone(),
                            controller: c.name.clone(),
                            coords,
                            hash: spec.hash(),
                            spec: Some(spec),
                        });
                    }
                }
            }
        }
        Ok(points)
    }

    fn resolve(
        &self,
        base_loop: &toml::Table,
        overrides: &[(&str, &toml::Value)],
        denoise: bool,
        seed: u64,
    ) -> Result<RunSpec, SweepError> {
        let kerr = |key: &str, message: String| SweepError::Key {
            file: self.source.clone(),
            key: key.to_string(),
            message,
        };
        let mut lt = base_loop.clone();
        for (k, v) in overrides {
            if !k.starts_with("denoise.") {
                set_dotted(&mut lt, k, (*v).clone()).map_err(|m| kerr(k, m))?;
            }
        }
        let mut config: ScaoConfig = toml::Value::Table(lt)
            .try_into()
            .map_err(|e: toml::de::Error| kerr("(loop config)", e.message().to_string()))?;
        config.run.atmosphere_seed = seed;
        config.run.noise_seed = seed + 1;
        if config.run.discard >= config.run.iterations {
            return Err(kerr(
                "run.discard",
                format!(
                    "{} must be smaller than run.iterations ({})",
                    config.run.discard, config.run.iterations
                ),
            ));
        }
        let denoise = if denoise {
            let mut dt = toml::Table::try_from(loop_filter(&config, DenoiseConfig::default()))
                .map_err(|e| kerr("denoise", e.to_string()))?;
            for (k, v) in overrides {
                if let Some(dk) = k.strip_prefix("denoise.") {
                    set_dotted(&mut dt, dk, (*v).clone()).map_err(|m| kerr(k, m))?;
                }
            }
            let d: DenoiseConfig = toml::Value::Table(dt)
                .try_into()
                .map_err(|e: toml::de::Error| kerr("denoise", e.message().to_string()))?;
            d.validate().map_err(|e| kerr("denoise", e.to_string()))?;
            Some(d)
        } else {
            None
        };
        Ok(RunSpec {
            config,
            denoise,
            record: self.record.clone(),
        })
    }
}

pub use tetrad_lab::grid::{GridAxis, short_key};

/// The long-exposure PSF of a run, summarised.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PsfSummary {
    /// Image side (pixels).
    pub side: usize,
    /// Pixel scale (λ/D).
    pub pixel_lambda_d: f64,
    /// Peak (units of the diffraction-limited peak).
    pub peak: f64,
    /// Full width at half maximum (λ/D): the mean of the row and column cuts through the
    /// centre, half-maximum crossings interpolated linearly between pixels.
    pub fwhm_lambda_d: f64,
    /// Azimuthal mean by integer radius (pixels) about the centre (side/2, side/2).
    pub radial: Vec<f64>,
}

/// Summarise a centred PSF (`side × side`, row-major), sampled at `pixel_lambda_d`.
pub fn psf_summary(side: usize, psf: &[f64], pixel_lambda_d: f64) -> PsfSummary {
    let c = (side / 2) as f64;
    let nr = side / 2;
    let (mut sum, mut cnt) = (vec![0.0; nr + 1], vec![0usize; nr + 1]);
    for r in 0..side {
        for col in 0..side {
            let d = ((r as f64 - c).powi(2) + (col as f64 - c).powi(2)).sqrt();
            let i = d.round() as usize;
            if i <= nr {
                sum[i] += psf[r * side + col];
                cnt[i] += 1;
            }
        }
    }
    let radial: Vec<f64> = sum
        .iter()
        .zip(&cnt)
        .map(|(s, &n)| if n > 0 { s / n as f64 } else { 0.0 })
        .collect();
    let peak = psf.iter().copied().fold(0.0, f64::max);
    // FWHM: the mean of the widths of the row and the column cuts through the centre, each
    // from the half-maximum crossings on both sides (linear interpolation between pixels).
    let at = |r: usize, c: usize| psf[r * side + c];
    let mid = side / 2;
    let width = |cut: &dyn Fn(usize) -> f64| -> f64 {
        if side < 3 {
            return 0.0;
        }
        let top = cut(mid);
        let half = top / 2.0;
        let mut w = 0.0;
        for dir in [-1i64, 1] {
            let mut d = side as f64 / 2.0;
            let mut k: i64 = 0;
            loop {
                let (i0, i1) = (mid as i64 + dir * k, mid as i64 + dir * (k + 1));
                if i1 < 0 || i1 >= side as i64 {
                    break;
                }
                let (a, b) = (cut(i0 as usize), cut(i1 as usize));
                if b < half {
                    d = k as f64 + if a > b { (a - half) / (a - b) } else { 0.0 };
                    break;
                }
                k += 1;
            }
            w += d;
        }
        w
    };
    let fwhm_px = 0.5 * (width(&|c| at(mid, c)) + width(&|r| at(r, mid)));
    PsfSummary {
        side,
        pixel_lambda_d,
        peak,
        fwhm_lambda_d: fwhm_px * pixel_lambda_d,
        radial,
    }
}

/// A PSF image: side and `side × side` values, row-major.
pub type PsfImage = (usize, Vec<f64>);

/// Run one spec: the JSON of `tetrad simulate --out` (config included) with `modal_gain`,
/// `kl_variance` and `psf` when recorded, and the PSF image (side, pixels).
pub fn execute(spec: &RunSpec) -> anyhow::Result<(serde_json::Value, Option<PsfImage>)> {
    let case = LoopCase {
        label: format!("run {}", spec.hash()),
        config: spec.config.clone(),
        denoise: spec.denoise.clone(),
        telemetry: spec.record.telemetry,
        kl_modes: (spec.record.kl_modes > 0).then_some(spec.record.kl_modes),
    };
    let full = run_case_full(&case, spec.record.psf.then_some(4))?;
    let r = &full.outcome.result;
    let file = RunFile::new(r, full.calibration_s, &spec.config, spec.denoise.as_ref());
    let mut doc = serde_json::to_value(&file)?;
    doc["modal_gain"] = serde_json::json!(full.outcome.modal_gain);
    doc["calibration"] = serde_json::json!(full.calibration_source.to_string());
    if let Some(snr) = full.outcome.modal_snr_median {
        doc["modal_snr_median"] = serde_json::json!(snr);
    }
    if let Some(v) = &full.outcome.kl_variance {
        doc["kl_variance"] = serde_json::json!(v);
    }
    if let Some((side, psf)) = &full.psf {
        doc["psf"] = serde_json::to_value(psf_summary(*side, psf, 0.25))?;
        doc["sr_long_exposure_k_peak"] = serde_json::json!(psf.iter().copied().fold(0.0, f64::max));
    }
    doc["record"] = serde_json::to_value(&spec.record)?;
    Ok((crate::provenance::stamp(doc), full.psf))
}

/// Options of [`run_sweep`].
#[derive(Clone, Debug)]
pub struct SweepOptions {
    /// Output folder (grid.json; runs/ by default).
    pub out: PathBuf,
    /// Run folder (default `out/runs`).
    pub runs: Option<PathBuf>,
    /// Concurrent runs.
    pub jobs: usize,
    /// Threads inside each run (the denoiser's translations).
    pub inner_threads: usize,
    /// `(i, n)`: run the i-th of n slices.
    pub shard: Option<(usize, usize)>,
}

impl SweepOptions {
    /// The run folder.
    pub fn runs_dir(&self) -> PathBuf {
        self.runs.clone().unwrap_or_else(|| self.out.join("runs"))
    }
}

/// What [`run_sweep`] did (the lab's summary of a job list).
pub type SweepSummary = tetrad_lab::job::JobSummary;

/// The grid record `OUT/grid.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GridRecord {
    /// Grid name.
    pub name: String,
    /// Scale.
    pub scale: String,
    /// Grid hash.
    pub grid_hash: String,
    /// The grid file's text.
    pub source: String,
    /// The run folder (as given at the first start).
    pub runs: PathBuf,
    /// Axis keys.
    pub axes: Vec<String>,
    /// Points.
    pub points: Vec<Point>,
}

/// The PSF image of a run (record.psf).
pub fn psf_path(runs: &Path, hash: &str) -> PathBuf {
    runs.join(format!("{hash}.psf.npy"))
}

/// Check or write `OUT/grid.json` for `grid` and its points.
pub fn claim_folder(grid: &Grid, points: &[Point], opts: &SweepOptions) -> Result<(), SweepError> {
    std::fs::create_dir_all(&opts.out).map_err(io(&opts.out))?;
    let path = opts.out.join("grid.json");
    let hash = grid.hash();
    if path.exists() {
        let rec: GridRecord = read_json(&path)?;
        if rec.grid_hash != hash {
            return Err(SweepError::OtherGrid {
                path,
                message: format!(
                    "this folder holds results of grid '{}' ({} scale, hash {}), not of '{}' ({} scale, hash {})",
                    rec.name, rec.scale, rec.grid_hash, grid.name, grid.scale, hash
                ),
            });
        }
        return Ok(());
    }
    let runs = opts.runs_dir();
    let runs = std::path::absolute(&runs).unwrap_or(runs);
    let rec = GridRecord {
        name: grid.name.clone(),
        scale: grid.scale.clone(),
        grid_hash: hash,
        source: grid.text.clone(),
        runs,
        axes: grid.axes.iter().map(|a| a.key.clone()).collect(),
        points: points.to_vec(),
    };
    let text = serde_json::to_string_pretty(&rec).map_err(|e| SweepError::Invalid {
        path: path.clone(),
        message: e.to_string(),
    })?;
    write_bytes_atomic(&path, text.as_bytes()).map_err(io(&path))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SweepError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    serde_json::from_slice(&bytes).map_err(|e| SweepError::Invalid {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The unique runs of a point list (first point of each hash), sorted by hash, and the slice
/// of shard `(i, n)`.
pub fn shard_runs(
    points: &[Point],
    shard: Option<(usize, usize)>,
) -> Result<Vec<&Point>, SweepError> {
    Ok(tetrad_lab::runs::shard(points, |p| p.hash.as_str(), shard)?)
}

/// Run a grid's points (or a shard of them) into the run folder, skipping finished runs.
/// `tick(point name, ok)` is called after each run (from the worker threads). Runs go to
/// `jobs` workers, each with its own pool of `inner_threads`; results do not depend on either.
///
/// With more than one job and a calibration cache in use ([`crate::run::calibration_cache`]),
/// the calibrations that the unfinished runs of the shard need and the cache does not hold yet
/// are made first, one key after the other on the calling thread's pool
/// (`on_calibrate(name of the point whose configuration calibrates the key)` before each), so
/// that the workers read them instead of all computing the same key at once — at ELT scale a
/// key's KL basis takes minutes. The same bits either way; a configuration that fails to
/// calibrate is left to its run, which records the error.
pub fn run_sweep(
    grid: &Grid,
    opts: &SweepOptions,
    on_calibrate: &dyn Fn(&str),
    on_plan: &dyn Fn(usize, usize),
    tick: &(dyn Fn(&str, bool) + Sync),
) -> Result<SweepSummary, SweepError> {
    if let Some((i, n)) = opts.shard
        && (n == 0 || i >= n)
    {
        return Err(SweepError::Shard { index: i, count: n });
    }
    let points = grid.expand()?;
    claim_folder(grid, &points, opts)?;
    if opts.jobs > 1
        && let Some(cache) = crate::run::calibration_cache()
    {
        calibrate_first(&points, opts, &cache, on_calibrate)?;
    }
    Ok(tetrad_lab::job::run_jobs(
        &points,
        &opts.runs_dir(),
        &JobOptions {
            jobs: opts.jobs,
            inner_threads: opts.inner_threads,
            shard: opts.shard,
        },
        on_plan,
        &|p: &Point, ok| tick(&p.name, ok),
    )?)
}

/// The pre-calibration of [`run_sweep`]: each calibration key of the shard's unfinished runs
/// that `cache` has no file for, calibrated once (through [`System::new_cached`], which stores
/// it) with the configuration of the key's run that controls the most modes (the first such
/// in shard order), so that the others slice its interaction matrix. A key whose file exists
/// but holds fewer modes than a run needs is extended by that run (seconds per mode).
fn calibrate_first(
    points: &[Point],
    opts: &SweepOptions,
    cache: &tetrad_sim::CalibrationCache,
    on_calibrate: &dyn Fn(&str),
) -> Result<(), SweepError> {
    let runs = opts.runs_dir();
    // key → (modes, point, file) of its run with the most modes
    let mut keys: BTreeMap<String, (usize, &Point, PathBuf)> = BTreeMap::new();
    for p in shard_runs(points, opts.shard)? {
        if tetrad_lab::runs::finished(&runs, &p.hash) {
            continue;
        }
        let Some(spec) = &p.spec else { continue };
        // a configuration that does not check fails in its run, which names it
        let Ok(checked) = spec.config.clone().check() else {
            continue;
        };
        let (Ok((key, path)), Ok(modes)) = (
            cache.key_of(&checked),
            tetrad_sim::calibration::controlled_modes(&checked, usize::MAX),
        ) else {
            continue;
        };
        let e = keys.entry(key).or_insert((modes, p, path));
        if modes > e.0 {
            (e.0, e.1) = (modes, p);
        }
    }
    for (_, p, path) in keys.into_values() {
        if path.exists() {
            continue;
        }
        on_calibrate(&p.name);
        if let Some(spec) = &p.spec {
            // an error here is the run's to record
            let _ = System::new_cached(spec.config.clone(), Some(cache));
        }
    }
    Ok(())
}

/// A point is a job of the lab: its run writes the JSON of [`execute`] and, when recorded,
/// the PSF image ([`psf_path`]).
impl Job for Point {
    fn hash(&self) -> &str {
        &self.hash
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn run(&self, runs: &Path) -> Result<serde_json::Value, JobError> {
        let spec = self.spec.as_ref().ok_or_else(|| {
            JobError::Lab(tetrad_lab::LabError::Invalid {
                path: runs.to_path_buf(),
                message: format!("point {} has no run spec", self.name),
            })
        })?;
        let (doc, psf) = execute(spec).map_err(|e| JobError::Failed(format!("{e:#}")))?;
        if let Some((side, img)) = psf {
            let path = psf_path(runs, &self.hash);
            write_f32_atomic(
                &path,
                &[side as u64, side as u64],
                img.iter().map(|&v| v as f32),
            )
            .map_err(|e| {
                JobError::Lab(tetrad_lab::LabError::Invalid {
                    path: path.clone(),
                    message: e.to_string(),
                })
            })?;
        }
        Ok(doc)
    }
}

/// One merged point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Point name.
    pub name: String,
    /// Run hash.
    pub hash: String,
    /// Seed.
    pub seed: u64,
    /// Processor.
    pub processor: String,
    /// Controller.
    pub controller: String,
    /// Axis values by full dotted key.
    pub coords: BTreeMap<String, serde_json::Value>,
    /// Maréchal SR at 2.2 µm (0 when diverged).
    pub sr: f64,
    /// Long-exposure on-axis K-band SR.
    pub sr_k: f64,
    /// Residual RMS (nm).
    pub residual_nm: f64,
    /// Controlled modes.
    pub modes: usize,
    /// The loop diverged (and was stopped).
    pub diverged: bool,
    /// Photons per frame.
    pub photons: f64,
    /// Modal gain of the loop's measurement (record.telemetry).
    pub modal_gain: Option<f64>,
    /// Median over the controlled modes of the measurement's modal SNR, γ² Var(e) / Var(m − γ e)
    /// (record.telemetry; absent in folders merged before it was recorded).
    #[serde(default, rename = "modal_snr_median")]
    pub modal_snr: Option<f64>,
    /// Residual variance per mode, m² (record.kl_modes).
    pub kl_variance: Option<Vec<f64>>,
    /// PSF summary (record.psf).
    pub psf: Option<PsfSummary>,
}

impl Row {
    /// An axis value as a number, by full dotted key or by its last segment.
    pub fn coord(&self, key: &str) -> Option<f64> {
        self.coords
            .iter()
            .find(|(k, _)| k.as_str() == key || short_key(k) == key)
            .and_then(|(_, v)| v.as_f64())
    }
}

/// Timing of a merged point (not deterministic: kept apart from the rows).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Point name.
    pub name: String,
    /// Median ms per loop step.
    pub ms_per_step: f64,
    /// Calibration (s).
    pub calibration_s: f64,
    /// Where the calibration came from: `fresh`, `stored`, `cached`, `extended from N` (empty
    /// for runs made before it was recorded).
    #[serde(default)]
    pub calibration: String,
}

/// The merged results of a sweep folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Merged {
    /// Grid name.
    pub grid: String,
    /// Scale.
    pub scale: String,
    /// Axis keys.
    pub axes: Vec<String>,
    /// Finished points, in grid order.
    pub rows: Vec<Row>,
    /// Points with no result.
    pub missing: Vec<String>,
    /// Points whose run failed, with the error.
    pub failed: Vec<(String, String)>,
    /// Timings (not written to merged.json).
    #[serde(skip)]
    pub timings: Vec<Timing>,
}

/// Gather a sweep folder's results (run folder: `runs`, or the one recorded in grid.json).
pub fn merge(dir: &Path, runs: Option<&Path>) -> Result<Merged, SweepError> {
    let rec: GridRecord = read_json(&dir.join("grid.json"))?;
    let runs = runs.map(Path::to_path_buf).unwrap_or(rec.runs.clone());
    let mut m = Merged {
        grid: rec.name.clone(),
        scale: rec.scale.clone(),
        axes: rec.axes.clone(),
        rows: Vec::new(),
        missing: Vec::new(),
        failed: Vec::new(),
        timings: Vec::new(),
    };
    let outcomes = tetrad_lab::job::gather(&rec.points, &runs);
    for (p, outcome) in rec.points.iter().zip(outcomes) {
        let doc = match outcome {
            Outcome::Done(doc) => doc,
            Outcome::Failed(e) => {
                m.failed.push((p.name.clone(), e));
                continue;
            }
            Outcome::Missing => {
                m.missing.push(p.name.clone());
                continue;
            }
        };
        let path = run_path(&runs, &p.hash);
        let f = |k: &str| -> Result<f64, SweepError> {
            doc.get(k)
                .and_then(|v| v.as_f64())
                .ok_or_else(|| SweepError::Invalid {
                    path: path.clone(),
                    message: format!("no number '{k}'"),
                })
        };
        m.rows.push(Row {
            name: p.name.clone(),
            hash: p.hash.clone(),
            seed: p.seed,
            processor: p.processor.clone(),
            controller: p.controller.clone(),
            coords: p.coords.iter().cloned().collect(),
            sr: f("sr_marechal_2200nm")?,
            sr_k: f("sr_long_exposure_k")?,
            residual_nm: f("residual_rms_nm")?,
            modes: f("modes")? as usize,
            diverged: doc
                .get("diverged")
                .and_then(|v| v.as_bool())
                .unwrap_or(false),
            photons: f("photons_per_frame_mean")?,
            modal_gain: doc.get("modal_gain").and_then(|v| v.as_f64()),
            modal_snr: doc.get("modal_snr_median").and_then(|v| v.as_f64()),
            kl_variance: doc
                .get("kl_variance")
                .and_then(|v| serde_json::from_value(v.clone()).ok()),
            psf: doc
                .get("psf")
                .and_then(|v| serde_json::from_value(v.clone()).ok()),
        });
        m.timings.push(Timing {
            name: p.name.clone(),
            ms_per_step: f("ms_per_iteration_median")?,
            calibration_s: f("calibration_s")?,
            calibration: doc
                .get("calibration")
                .and_then(|v| v.as_str())
                .unwrap_or_default()
                .to_string(),
        });
    }
    Ok(m)
}

/// The rows as CSV (deterministic numbers only).
pub fn merged_csv(m: &Merged) -> String {
    let mut out = String::from("name,hash,seed,processor,controller");
    for a in &m.axes {
        out.push(',');
        out.push_str(&csv_field(a));
    }
    out.push_str(",sr_marechal_2200nm,sr_long_exposure_k,residual_rms_nm,modes,diverged,modal_gain,photons_per_frame_mean,modal_snr_median\n");
    for r in &m.rows {
        let mut f = vec![
            csv_field(&r.name),
            r.hash.clone(),
            r.seed.to_string(),
            csv_field(&r.processor),
            csv_field(&r.controller),
        ];
        for a in &m.axes {
            f.push(csv_field(&r.coords.get(a).map(plain).unwrap_or_default()));
        }
        f.extend([
            r.sr.to_string(),
            r.sr_k.to_string(),
            r.residual_nm.to_string(),
            r.modes.to_string(),
            r.diverged.to_string(),
            r.modal_gain.map(|g| g.to_string()).unwrap_or_default(),
            r.photons.to_string(),
            r.modal_snr.map(|g| g.to_string()).unwrap_or_default(),
        ]);
        out.push_str(&f.join(","));
        out.push('\n');
    }
    out
}

/// A Markdown summary: counts, missing and failed points, and one line per point.
pub fn summary_md(m: &Merged) -> String {
    let mut s = format!(
        "# Sweep `{}` ({} scale)\n\n{} points finished, {} missing, {} failed.\n\n",
        m.grid,
        m.scale,
        m.rows.len(),
        m.missing.len(),
        m.failed.len()
    );
    if !m.missing.is_empty() {
        s.push_str("## Missing\n\n");
        for n in &m.missing {
            s.push_str(&format!("- `{n}`\n"));
        }
        s.push('\n');
    }
    if !m.failed.is_empty() {
        s.push_str("## Failed\n\n");
        for (n, e) in &m.failed {
            s.push_str(&format!("- `{n}`: {e}\n"));
        }
        s.push('\n');
    }
    s.push_str("| point | SR (2.2 µm) | SR K (long exp.) | residual (nm) | modes | modal gain | modal SNR |\n|---|---|---|---|---|---|---|\n");
    let opt = |v: Option<f64>, digits: usize| {
        v.map(|g| format!("{g:.digits$}"))
            .unwrap_or_else(|| "–".into())
    };
    for r in &m.rows {
        s.push_str(&format!(
            "| {} | {:.4}{} | {:.4} | {:.1} | {} | {} | {} |\n",
            r.name,
            r.sr,
            if r.diverged { " (diverged)" } else { "" },
            r.sr_k,
            r.residual_nm,
            r.modes,
            opt(r.modal_gain, 3),
            opt(r.modal_snr, 3)
        ));
    }
    s
}

/// Write `merged.csv`, `merged.json`, `summary.md` and `timings.csv` into `dir`, atomically.
pub fn write_merged(dir: &Path, m: &Merged) -> Result<(), SweepError> {
    let doc = serde_json::to_value(m)
        .map(crate::provenance::stamp)
        .map_err(|e| SweepError::Invalid {
            path: dir.join("merged.json"),
            message: e.to_string(),
        })?;
    let json = serde_json::to_string_pretty(&doc).map_err(|e| SweepError::Invalid {
        path: dir.join("merged.json"),
        message: e.to_string(),
    })?;
    let mut timings = String::from("name,ms_per_step,calibration_s,calibration\n");
    for t in &m.timings {
        timings.push_str(&format!(
            "{},{},{},{}\n",
            csv_field(&t.name),
            t.ms_per_step,
            t.calibration_s,
            csv_field(&t.calibration)
        ));
    }
    Ok(tetrad_lab::job::write_files(
        dir,
        &[
            ("merged.csv", merged_csv(m)),
            ("merged.json", json),
            ("summary.md", summary_md(m)),
            ("timings.csv", timings),
        ],
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: &str = r#"
name = "t"
preset = "vlt-paper"
seeds = [1, 11]
[set]
"run.iterations" = 30
"run.discard" = 10
[axes]
"run.magnitude" = { from = 12, to = 13, step = 0.5 }
"denoise.alpha" = [1.0, 2.0]
[[processors]]
name = "noisy"
[[processors]]
name = "denoised"
denoise = true
[scales.quick]
seeds = [1]
axes = { "run.magnitude" = [12.0] }
"#;

    #[test]
    fn expands_in_order_and_shares_noisy_runs() {
        let g = Grid::from_toml_str(GRID, "t.toml", "paper").unwrap();
        let p = g.expand().unwrap();
        assert_eq!(p.len(), 3 * 2 * 2 * 2);
        assert_eq!(
            p[0].name,
            "magnitude=12.0,alpha=1.0,processor=noisy,controller=integrator,seed=1"
        );
        // The noisy runs do not depend on α: 3 mags × 2 seeds noisy + 3 × 2 × 2 denoised.
        let unique: BTreeSet<_> = p.iter().map(|x| x.hash.clone()).collect();
        assert_eq!(unique.len(), 6 + 12);
        let q = Grid::from_toml_str(GRID, "t.toml", "quick").unwrap();
        assert_eq!(q.expand().unwrap().len(), 4);
        assert_ne!(q.hash(), g.hash());
    }

    #[test]
    fn shards_are_disjoint_and_cover() {
        let g = Grid::from_toml_str(GRID, "t.toml", "paper").unwrap();
        let p = g.expand().unwrap();
        let all: BTreeSet<_> = shard_runs(&p, None)
            .unwrap()
            .iter()
            .map(|x| x.hash.clone())
            .collect();
        let mut seen = BTreeSet::new();
        for i in 0..4 {
            for x in shard_runs(&p, Some((i, 4))).unwrap() {
                assert!(seen.insert(x.hash.clone()));
            }
        }
        assert_eq!(seen, all);
        assert!(matches!(
            shard_runs(&p, Some((4, 4))),
            Err(SweepError::Shard { .. })
        ));
        assert!(matches!(
            shard_runs(&p, Some((0, 0))),
            Err(SweepError::Shard { .. })
        ));
    }

    fn err(text: &str) -> String {
        match Grid::from_toml_str(text, "g.toml", "paper").and_then(|g| g.expand()) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn bad_grids_name_the_key() {
        let e = err("name = \"x\"\nseeds = [1]\n[axes]\n\"run.magnitdue\" = [1.0]\n");
        assert!(
            e.contains("run.magnitdue") && e.contains("magnitdue"),
            "{e}"
        );
        let e = err("name = \"x\"\nseeds = [1]\n[axes]\n\"run.magnitude\" = []\n");
        assert!(e.contains("empty axis"), "{e}");
        let e = err("name = \"x\"\nseeds = [1]\n[axes]\n\"run.magnitude\" = [nan]\n");
        assert!(e.contains("non-finite"), "{e}");
        let e = err("name = \"x\"\nseeds = []\n");
        assert!(e.contains("seeds"), "{e}");
        let e = err("name = \"x\"\nseeds = [1]\nbogus = 2\n");
        assert!(e.contains("'bogus'"), "{e}");
        let e = err("name = \"x\"\nseeds = [1]\n[set]\n\"denoise.alpah\" = 2.0\n");
        assert!(e.contains("denoise.alpah"), "{e}");
        let e = err(
            "name = \"x\"\nseeds = [1]\n[axes]\n\"run.magnitude\" = { from = 3, to = 1, step = 1 }\n",
        );
        assert!(e.contains("empty range"), "{e}");
        let e = err("name = \"x\"\nseeds = [1]\n[set]\n\"run.discard\" = 2000\n");
        assert!(e.contains("run.discard"), "{e}");
        assert!(Grid::from_toml_str(GRID, "t.toml", "huge").is_err());
    }

    /// J1 by its power series (enough terms for x < 25).
    fn bessel_j1(x: f64) -> f64 {
        let (mut term, mut sum) = (x / 2.0, 0.0);
        for m in 0..60 {
            sum += term;
            let m = m as f64;
            term *= -(x / 2.0).powi(2) / ((m + 1.0) * (m + 2.0));
        }
        sum
    }

    #[test]
    fn psf_summary_of_an_airy_pattern_has_the_theoretical_fwhm() {
        // Unobstructed circular aperture: FWHM = 1.029 λ/D; 0.25 λ/D pixels as the loop's PSF.
        let side = 64;
        let psf: Vec<f64> = (0..side * side)
            .map(|i| {
                let (r, c) = ((i / side) as f64 - 32.0, (i % side) as f64 - 32.0);
                let x = std::f64::consts::PI * (r * r + c * c).sqrt() * 0.25;
                if x == 0.0 {
                    1.0
                } else {
                    (2.0 * bessel_j1(x) / x).powi(2)
                }
            })
            .collect();
        let p = psf_summary(side, &psf, 0.25);
        assert!(
            (p.fwhm_lambda_d - 1.029).abs() < 0.02,
            "{}",
            p.fwhm_lambda_d
        );
        // first dark ring at 1.22 λ/D ≈ 4.9 px: the azimuthal mean dips there
        assert!(
            p.radial[5] < 0.02 && p.radial[0] == 1.0,
            "{:?}",
            &p.radial[..8]
        );
    }

    #[test]
    fn psf_summary_of_a_gaussian() {
        let side = 64;
        let s = 3.0f64; // px
        let psf: Vec<f64> = (0..side * side)
            .map(|i| {
                let (r, c) = ((i / side) as f64 - 32.0, (i % side) as f64 - 32.0);
                (-(r * r + c * c) / (2.0 * s * s)).exp()
            })
            .collect();
        let p = psf_summary(side, &psf, 0.25);
        let fwhm = 2.0 * (2.0 * 2f64.ln()).sqrt() * s * 0.25;
        assert!(
            (p.fwhm_lambda_d - fwhm).abs() < 0.1 * fwhm,
            "{} vs {fwhm}",
            p.fwhm_lambda_d
        );
        assert_eq!(p.peak, 1.0);
    }
}
