//! `tetrad experiment compare-bases`: every basis of the filter on the same frames.
//!
//! 1. **Training** (seeds ≥ [`EVAL_SEED_LIMIT`]): tile PCA with shared, per-quadrant and
//!    per-position classes, a learned unitary transform, a K-SVD dictionary, and PCA of the
//!    cross-pupil Hadamard channels, on noiseless frames of `vlt-paper` loops at magnitudes
//!    12–16. Each basis is written to `OUT/bases/<name>.npz`.
//! 2. **Evaluation sets**: the OOPAO frames (mag 14 and 16: an independent simulator) and
//!    frames of our loop at the evaluation magnitudes (seeds below [`EVAL_SEED_LIMIT`]).
//! 3. **Scores** ([`crate::reference::score_frames`]): modal error ratio, modal gain and flux
//!    change of every basis (the fixed ones — bior1.5, bior4.4, DCT, and the Hadamard
//!    variants — beside the trained ones) at one α, and the median ms per frame on one thread
//!    (20 OOPAO mag-14 frames, 3 passes).
//!
//! Every training and score is kept in the run folder ([`tetrad_lab::cached`]), so a killed
//! study resumes and a rerun reuses the finished pieces; the frames are simulated again (they
//! are deterministic). [`BasesReport::markdown`] and [`BasesReport::write`] are pure functions
//! of the rows.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndarray::Array3;
use serde::{Deserialize, Serialize};
use tetrad_bases::learned::TileClasses;
use tetrad_denoise::{BasisKind, BasisSpec, DenoiseConfig, Denoiser, PupilTransform};

use crate::cache::cached;
use crate::learned::{
    EVAL_SEED_LIMIT, Trainer, TrainingInput, fit_basis, frames_to_pupils, record_loop_frames,
    save_basis,
};
use crate::npy::write_bytes_atomic;
use crate::progress::Progress;
use crate::reference::{FrameSet, OopaoReference, Score, default_data_dir, score_frames};

/// The study's parameters (the CLI's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CompareBases {
    /// Frames per magnitude of the loop evaluation sets.
    pub eval_frames: usize,
    /// Magnitudes of the loop evaluation sets.
    pub eval_mags: Vec<f64>,
    /// First seed of the loop evaluation sets (magnitude `i` uses `eval_seed + 10·i`; all below
    /// [`EVAL_SEED_LIMIT`]).
    pub eval_seed: u64,
    /// Training frames per magnitude (training magnitudes 12–16, seeds ≥ 1000).
    pub train_frames: usize,
    /// Threshold factor α of every basis.
    pub alpha: f64,
}

impl Default for CompareBases {
    fn default() -> Self {
        CompareBases {
            eval_frames: 100,
            eval_mags: vec![12.0, 13.0, 14.0, 15.0, 16.0],
            eval_seed: 1,
            train_frames: 60,
            alpha: 1.75,
        }
    }
}

/// One evaluation data set.
struct Dataset {
    name: String,
    mag: u32,
    n_modes: usize,
    noisy: Array3<f32>,
    noiseless_slopes: ndarray::Array2<f64>,
    flux: Vec<f64>,
    geometry: tetrad_sim::SlopeGeometry,
    im: ndarray::Array2<f64>,
}

/// Training frames, their dims and metadata, and the same frames in Hadamard channels.
type TrainingSet = (Vec<f32>, (usize, usize), serde_json::Value, Vec<f32>);

/// One score of the comparison: a basis on a data set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasisRow {
    /// Basis name (`bior1.5`, `pca-shared`, `hadamard dct`, …).
    pub basis: String,
    /// Data set (`OOPAO mag 14`, `loop mag 15`, …).
    pub dataset: String,
    /// The modal scores.
    pub score: Score,
    /// Median ms per frame (1 thread, 20 OOPAO mag-14 frames).
    pub ms_per_frame: f64,
}

/// The study's result: the rows in basis order, then data-set order.
#[derive(Clone, Debug, PartialEq)]
pub struct BasesReport {
    /// α of every basis.
    pub alpha: f64,
    /// The bases, in order.
    pub bases: Vec<String>,
    /// The data sets, in order.
    pub datasets: Vec<String>,
    /// One row per basis and data set.
    pub rows: Vec<BasisRow>,
}

/// Median ms per frame of `denoiser` over `frames` on the current thread pool (3 passes).
fn time_per_frame(denoiser: &Denoiser, frames: &Array3<f32>) -> Result<f64> {
    let mut t = Vec::new();
    for _ in 0..3 {
        for f in frames.outer_iter() {
            let t0 = Instant::now();
            denoiser.denoise(f)?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

fn single_thread_pool() -> Result<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(1).build()?)
}

impl CompareBases {
    /// Train, simulate, score: bases go to `out/bases/`, pieces are kept in `runs`, the scores
    /// run on `pool` and the timings on one thread.
    pub fn run(
        &self,
        out: &Path,
        runs: &Path,
        pool: &rayon::ThreadPool,
        progress: &dyn Progress,
    ) -> Result<BasesReport> {
        if self.eval_seed + 10 * self.eval_mags.len() as u64 >= EVAL_SEED_LIMIT {
            bail!("--eval-seed must leave the evaluation seeds below {EVAL_SEED_LIMIT}");
        }
        std::fs::create_dir_all(out.join("bases"))
            .with_context(|| format!("creating {}", out.display()))?;
        let base = crate::loop_run::load_config("vlt-paper", None)?;
        // 1. training (seeds ≥ 1000)
        let train = TrainingInput {
            preset: "vlt-paper".into(),
            mags: vec![12.0, 13.0, 14.0, 15.0, 16.0],
            frames: self.train_frames,
            stride: 10,
            discard: 100,
            block: 8,
            seed: EVAL_SEED_LIMIT,
            frames_from: None,
            pupils: PupilTransform::Frame,
        };
        let training = std::cell::OnceCell::new();
        let training_set = || -> Result<&TrainingSet> {
            if training.get().is_none() {
                let (frames, dims, meta) = pool.install(|| train.frames(progress))?;
                let mut had_frames = frames.clone();
                frames_to_pupils(&mut had_frames, dims, PupilTransform::Hadamard)?;
                let _ = training.set((frames, dims, meta, had_frames));
            }
            Ok(training.get().expect("set above"))
        };
        // the train-pca / train-dict defaults: 12 linfa components, unitary sparsity 8
        let tile = |classes, unitary_iterations| Trainer::Tile {
            classes,
            components: 12,
            unitary_iterations,
            sparsity: 8,
        };
        let dict = Trainer::Dict {
            atoms: 256,
            sparsity: 4,
            iterations: 10,
            max_tiles: 10_000,
        };
        let (fr, had) = (PupilTransform::Frame, PupilTransform::Hadamard);
        let trainers: Vec<(&str, Trainer, PupilTransform)> = vec![
            ("pca-shared", tile(TileClasses::Shared, 0), fr),
            ("pca-quadrant", tile(TileClasses::Quadrant, 0), fr),
            ("pca-position", tile(TileClasses::Position, 0), fr),
            ("otl-shared", tile(TileClasses::Shared, 10), fr),
            ("dict-ksvd", dict, fr),
            ("hadamard pca-shared", tile(TileClasses::Shared, 0), had),
            ("hadamard pca-quarter", tile(TileClasses::Quarter, 0), had),
        ];
        let mut specs: Vec<(String, BasisSpec, PupilTransform)> = vec![
            ("bior1.5".into(), BasisKind::Bior15.into(), fr),
            ("bior4.4".into(), BasisKind::Bior44.into(), fr),
            ("dct".into(), BasisKind::Dct.into(), fr),
            ("hadamard bior1.5".into(), BasisKind::Bior15.into(), had),
            ("hadamard dct".into(), BasisKind::Dct.into(), had),
        ];
        for (name, trainer, pupils) in &trainers {
            let path: PathBuf = out
                .join("bases")
                .join(format!("{}.npz", name.replace(' ', "-")));
            let key = serde_json::json!({
                "basis": name, "trainer": format!("{trainer:?}"), "pupils": format!("{pupils:?}"),
                "train_frames": self.train_frames, "mags": &train.mags, "seed": train.seed,
                "file": &path,
            });
            let cache = path.exists().then_some(runs);
            let secs: f64 = cached(cache, "compare-bases-training", &key, || {
                let (frames, dims, meta, had_frames) = training_set()?;
                let f = if *pupils == had { had_frames } else { frames };
                progress.stage(&format!("training {name}"), 0);
                let (lb, secs) =
                    pool.install(|| fit_basis(f, *dims, 8, meta, trainer, *pupils, progress))?;
                save_basis(&lb, &path)?;
                Ok(secs)
            })?;
            progress.note(&format!("trained {name} in {secs:.1} s"));
            let spec = match trainer {
                Trainer::Dict { .. } => BasisSpec::Dict(path),
                _ => BasisSpec::Tile(path),
            };
            specs.push((name.to_string(), spec, *pupils));
        }
        // 2. evaluation sets: OOPAO (independent simulator) and our loop (seeds < 1000)
        let mut sets = Vec::new();
        let reference = OopaoReference::load(&default_data_dir())?;
        for mag in [14u32, 16] {
            let s = reference.magnitude(mag)?;
            sets.push(Dataset {
                name: format!("OOPAO mag {mag}"),
                mag,
                n_modes: s.n_modes,
                noisy: s.noisy,
                noiseless_slopes: s.noiseless_slopes,
                flux: s.noiseless_valid_flux,
                geometry: reference.geometry.clone(),
                im: reference.im.clone(),
            });
        }
        for (i, &m) in self.eval_mags.iter().enumerate() {
            let steps = 100 + self.eval_frames * 5;
            progress.stage(&format!("loop frames, mag {m}"), steps as u64);
            let lf = pool.install(|| {
                record_loop_frames(
                    &base,
                    m,
                    self.eval_seed + 10 * i as u64,
                    self.eval_frames,
                    5,
                    100,
                    |_| progress.inc(),
                )
            })?;
            progress.finish();
            let (slopes, flux) = lf.noiseless_slopes_and_flux()?;
            sets.push(Dataset {
                name: format!("loop mag {m}"),
                mag: m.round() as u32,
                n_modes: lf.n_modes,
                noisy: lf.noisy,
                noiseless_slopes: slopes,
                flux,
                geometry: lf.geometry,
                im: lf.im,
            });
        }
        // 3. scores and timings
        let one = single_thread_pool()?;
        let mut rows = Vec::new();
        progress.stage("scoring", (specs.len() * sets.len()) as u64);
        for (name, spec, pupils) in &specs {
            let cfg = DenoiseConfig {
                basis: spec.clone(),
                alpha: self.alpha,
                pupils: *pupils,
                ..DenoiseConfig::default()
            };
            let file_hash = match spec {
                BasisSpec::Tile(p) | BasisSpec::Dict(p) => std::fs::read(p)
                    .map(|b| tetrad_lab::hex_hash(&b))
                    .unwrap_or_default(),
                _ => String::new(),
            };
            let key = |what: &str| {
                serde_json::json!({
                    "basis": name, "config": &cfg, "file_hash": &file_hash, "what": what,
                    "eval_frames": self.eval_frames, "eval_seed": self.eval_seed,
                    "eval_mags": &self.eval_mags,
                })
            };
            let denoiser = Denoiser::new(cfg.clone()).with_context(|| format!("basis {name}"))?;
            let timing_frames = sets[0].noisy.slice(ndarray::s![..20, .., ..]).to_owned();
            let ms: f64 = cached(Some(runs), "compare-bases-timing", &key("timing"), || {
                one.install(|| time_per_frame(&denoiser, &timing_frames))
            })?;
            for d in &sets {
                let row: BasisRow =
                    cached(Some(runs), "compare-bases-score", &key(&d.name), || {
                        let set = FrameSet {
                            mag: d.mag,
                            n_modes: d.n_modes,
                            noisy: &d.noisy,
                            noiseless_slopes: &d.noiseless_slopes,
                            noiseless_valid_flux: &d.flux,
                        };
                        let score = pool
                            .install(|| {
                                score_frames(
                                    &set,
                                    &d.geometry,
                                    d.im.view(),
                                    &denoiser,
                                    &[self.alpha],
                                )
                            })
                            .with_context(|| format!("basis {name} on {}", d.name))?
                            .remove(0);
                        Ok(BasisRow {
                            basis: name.clone(),
                            dataset: d.name.clone(),
                            score,
                            ms_per_frame: ms,
                        })
                    })?;
                rows.push(row);
                progress.inc();
            }
        }
        progress.finish();
        Ok(BasesReport {
            alpha: self.alpha,
            bases: specs.into_iter().map(|(name, _, _)| name).collect(),
            datasets: sets.into_iter().map(|d| d.name).collect(),
            rows,
        })
    }
}

impl BasesReport {
    fn row(&self, basis: &str, dataset: &str) -> Option<&BasisRow> {
        self.rows
            .iter()
            .find(|r| r.basis == basis && r.dataset == dataset)
    }

    /// The tables: scores and ms per frame per basis, the ratio to bior1.5, and the floors of
    /// the modal error ratio on each data set.
    pub fn markdown(&self) -> String {
        let sets = &self.datasets;
        let mut md = format!(
            "# compare-bases (α = {}, defaults otherwise)\n\nModal error ratio (lower is better) / \
             modal gain / mean flux change (denoised − noiseless, e- over the valid pixels). \
             ms per frame: median, 1 thread, 20 OOPAO mag-14 frames.\n\n| basis | ms/frame |",
            self.alpha
        );
        for d in sets {
            md.push_str(&format!(" {d} |"));
        }
        md.push_str("\n|---|---|");
        md.push_str(&"---|".repeat(sets.len()));
        md.push('\n');
        for name in &self.bases {
            let r: Vec<&BasisRow> = self.rows.iter().filter(|r| &r.basis == name).collect();
            let ms = r.first().map_or(f64::NAN, |x| x.ms_per_frame);
            md.push_str(&format!("| {name} | {ms:.2} |"));
            for x in &r {
                md.push_str(&format!(
                    " {:.3} / {:.2} / {:+.0} |",
                    x.score.modal_error_ratio, x.score.modal_gain, x.score.flux_change_mean
                ));
            }
            md.push('\n');
        }
        md.push_str("\nRatio relative to bior1.5 (negative = better):\n\n| basis |");
        for d in sets {
            md.push_str(&format!(" {d} |"));
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(sets.len()));
        md.push('\n');
        for name in &self.bases {
            md.push_str(&format!("| {name} |"));
            for d in sets {
                let get = |b: &str| {
                    self.row(b, d)
                        .map_or(f64::NAN, |r| r.score.modal_error_ratio)
                };
                md.push_str(&format!(
                    " {:+.1} % |",
                    100.0 * (get(name) / get("bior1.5") - 1.0)
                ));
            }
            md.push('\n');
        }
        md.push_str(
            "\nFloors of the modal error ratio on each frame set, whatever the basis: an output \
             with no modal signal (flat pupils) / the oracle per-mode Wiener shrinkage of the \
             noisy slopes (true per-mode signal and noise energies of these frames):\n\n|",
        );
        for d in sets {
            md.push_str(&format!(" {d} |"));
        }
        md.push_str("\n|");
        md.push_str(&"---|".repeat(sets.len()));
        md.push_str("\n|");
        for d in sets {
            match self.rows.iter().find(|r| &r.dataset == d) {
                Some(r) => md.push_str(&format!(
                    " {:.3} / {:.3} |",
                    r.score.zero_signal_ratio, r.score.oracle_wiener_ratio
                )),
                None => md.push_str(" – |"),
            }
        }
        md.push('\n');
        md
    }

    /// Write `compare-bases.md`, `.json` (`{"rows": [...], "tetrad": {...}}`) and `.png` (modal
    /// error ratio by basis and data set) into `out`, atomically.
    pub fn write(&self, out: &Path) -> Result<()> {
        write_bytes_atomic(&out.join("compare-bases.md"), self.markdown().as_bytes())?;
        write_bytes_atomic(
            &out.join("compare-bases.json"),
            serde_json::to_string_pretty(&crate::provenance::stamp(
                serde_json::json!({ "rows": self.rows }),
            ))?
            .as_bytes(),
        )?;
        let series: Vec<(String, Vec<f64>)> = self
            .bases
            .iter()
            .map(|name| {
                (
                    name.clone(),
                    self.datasets
                        .iter()
                        .map(|d| {
                            self.row(name, d)
                                .map_or(f64::NAN, |r| r.score.modal_error_ratio)
                        })
                        .collect(),
                )
            })
            .collect();
        crate::plot::bars(
            &out.join("compare-bases.png"),
            "Modal error ratio by basis (lower is better)",
            "modal error ratio",
            &self.datasets,
            &series,
        )
        .map_err(|e| anyhow::anyhow!("plot: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::Score;

    fn score(ratio: f64) -> Score {
        Score {
            mag: 14,
            n_modes: 10,
            alpha: 1.75,
            modal_error_ratio: ratio,
            modal_gain: 0.5,
            modal_gain_noisy: 1.0,
            flux_change_mean: -3.0,
            noiseless_flux_mean: 1e4,
            sigma_mean: 1.0,
            frames: 1,
            zero_signal_ratio: 1.0,
            oracle_wiener_ratio: 0.1,
            modal_snr_median: 0.5,
            modal_snr_median_noisy: 0.5,
        }
    }

    #[test]
    fn markdown_ratios_are_relative_to_bior15() {
        let row = |b: &str, d: &str, r: f64| BasisRow {
            basis: b.into(),
            dataset: d.into(),
            score: score(r),
            ms_per_frame: 1.0,
        };
        let report = BasesReport {
            alpha: 1.75,
            bases: vec!["bior1.5".into(), "pca".into()],
            datasets: vec!["a".into()],
            rows: vec![row("bior1.5", "a", 0.5), row("pca", "a", 0.4)],
        };
        let md = report.markdown();
        assert!(md.contains("| pca | -20.0 % |"), "{md}");
        assert!(md.contains("| bior1.5 | +0.0 % |"), "{md}");
    }
}
