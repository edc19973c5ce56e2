//! `tetrad`: denoise PyWFS frames, benchmark the denoiser, score it on the OOPAO reference frames.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use ndarray::{Array3, Axis};
use rayon::prelude::*;
use tetrad_denoise::{BasisKind, DenoiseConfig, Denoiser, EstimatorKind};
use tetrad_experiments::npy::{read_frames, write_bytes_atomic, write_frames_atomic};
use tetrad_experiments::reference::{OopaoReference, default_data_dir, score_denoiser};

#[derive(Parser)]
#[command(
    name = "tetrad",
    version,
    about = "Full-frame denoising of pyramid WFS frames"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Denoise one frame [H, W] or a stack [N, H, W] (.npy, f32 or f64, electrons).
    Denoise {
        /// Input .npy.
        input: PathBuf,
        /// Output .npy (f32, same shape), written atomically.
        output: PathBuf,
        #[command(flatten)]
        opts: FilterOpts,
    },
    /// Benchmarks (print JSON on stdout).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Score the denoiser on the bundled OOPAO frames (mag 14 and 16): modal error ratio, modal
    /// gain and flux change for several α.
    Evaluate {
        /// α values to score (comma separated).
        #[arg(long, value_delimiter = ',', default_value = "1,1.75,2.5,3")]
        alphas: Vec<f64>,
        /// Magnitudes (14, 16).
        #[arg(long, value_delimiter = ',', default_value = "14,16")]
        mags: Vec<u32>,
        /// Folder with the reference data (default: the repository's data/oopao-vlt).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Write the scores and the config as JSON here (atomically).
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        opts: FilterOpts,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Time the denoiser per frame.
    Denoise {
        /// Frames to denoise (default: 20 OOPAO mag-14 frames shipped in the repo).
        #[arg(long)]
        input: Option<PathBuf>,
        /// Timed passes over the frames.
        #[arg(long, default_value_t = 10)]
        repeats: usize,
        #[command(flatten)]
        opts: FilterOpts,
    },
}

#[derive(Args, Clone, Debug)]
struct FilterOpts {
    /// Threshold factor α (threshold = α·σ̂·subband gain).
    #[arg(long)]
    alpha: Option<f64>,
    /// Reference block size N.
    #[arg(long)]
    block: Option<usize>,
    /// Sparse basis: bior1.5, bior4.4, haar, dct.
    #[arg(long)]
    basis: Option<String>,
    /// Noise estimator: paper, chen, mad.
    #[arg(long)]
    estimator: Option<String>,
    /// Fixed noise σ in e- (skips the estimator).
    #[arg(long)]
    sigma: Option<f64>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Filter config (TOML); command-line options override it.
    #[arg(long)]
    config: Option<PathBuf>,
}

impl FilterOpts {
    fn config(&self) -> Result<DenoiseConfig> {
        let mut cfg = match &self.config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading config {}", p.display()))?;
                DenoiseConfig::from_toml_str(&text)
                    .with_context(|| format!("config file {}", p.display()))?
            }
            None => DenoiseConfig::default(),
        };
        if let Some(a) = self.alpha {
            cfg.alpha = a;
        }
        if let Some(b) = self.block {
            cfg.block = b;
        }
        if let Some(b) = &self.basis {
            cfg.basis = b.parse::<BasisKind>()?;
        }
        if let Some(e) = &self.estimator {
            cfg.estimator = e
                .parse::<EstimatorKind>()
                .map_err(|e| anyhow::anyhow!("--estimator: {e}"))?;
        }
        if let Some(s) = self.sigma {
            cfg.sigma = Some(s);
        }
        cfg.validate()?;
        Ok(cfg)
    }

    fn pool(&self) -> Result<rayon::ThreadPool> {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = self.threads {
            if t == 0 {
                bail!("--threads must be ≥ 1");
            }
            b = b.num_threads(t);
        }
        Ok(b.build()?)
    }
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Denoise {
            input,
            output,
            opts,
        } => cmd_denoise(&input, &output, &opts),
        Command::Bench {
            what:
                BenchCommand::Denoise {
                    input,
                    repeats,
                    opts,
                },
        } => cmd_bench(input.as_deref(), repeats, &opts),
        Command::Evaluate {
            alphas,
            mags,
            data,
            out,
            opts,
        } => cmd_evaluate(&alphas, &mags, data, out.as_deref(), &opts),
    }
}

/// Check every pixel of every frame before any work, so errors name the frame.
fn check_frames(frames: &Array3<f32>, path: &Path) -> Result<()> {
    for (i, f) in frames.axis_iter(Axis(0)).enumerate() {
        if let Some(((r, c), v)) = f.indexed_iter().find(|(_, v)| !v.is_finite()) {
            bail!(
                "{}: frame {i}, pixel (row {r}, col {c}) is not finite ({v})",
                path.display()
            );
        }
    }
    Ok(())
}

fn progress(n: u64) -> ProgressBar {
    let pb = ProgressBar::new(n);
    pb.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

fn cmd_denoise(input: &Path, output: &Path, opts: &FilterOpts) -> Result<()> {
    let cfg = opts.config()?;
    let frames = read_frames(input)?;
    check_frames(&frames.data, input)?;
    let (n, h, w) = frames.data.dim();
    if h < cfg.block || w < cfg.block {
        bail!(
            "{}: frames are {h}x{w}, smaller than one {}x{} block",
            input.display(),
            cfg.block,
            cfg.block
        );
    }
    let denoiser = Denoiser::new(cfg)?;
    let pool = opts.pool()?;
    let pb = progress(n as u64);
    let t0 = Instant::now();
    let results: Vec<_> = pool.install(|| {
        (0..n)
            .into_par_iter()
            .map(|i| {
                let r = denoiser
                    .denoise(frames.data.index_axis(Axis(0), i))
                    .with_context(|| format!("{}: frame {i}", input.display()));
                pb.inc(1);
                r
            })
            .collect::<Result<Vec<_>>>()
    })?;
    let elapsed = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let mut out = Array3::<f32>::zeros((n, h, w));
    for (i, r) in results.iter().enumerate() {
        out.index_axis_mut(Axis(0), i).assign(&r.frame);
    }
    write_frames_atomic(output, &out, frames.single)?;
    let sig: Vec<f32> = results.iter().map(|r| r.sigma).collect();
    let (smin, smax) = sig
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &s| {
            (a.min(s), b.max(s))
        });
    let smean = sig.iter().sum::<f32>() / n as f32;
    eprintln!(
        "tetrad denoise: {n} frame(s) {h}x{w}, sigma mean {smean:.4} (min {smin:.4}, max {smax:.4}) e-, \
         {:.3} ms per frame ({} threads), wrote {}",
        1e3 * elapsed / n as f64,
        pool.current_num_threads(),
        output.display()
    );
    Ok(())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let idx = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[idx]
}

fn cmd_bench(input: Option<&Path>, repeats: usize, opts: &FilterOpts) -> Result<()> {
    let cfg = opts.config()?;
    let path = input
        .map(Path::to_path_buf)
        .unwrap_or_else(|| default_data_dir().join("sample_mag14_noisy.npy"));
    let frames = read_frames(&path)?;
    check_frames(&frames.data, &path)?;
    let denoiser = Denoiser::new(cfg.clone())?;
    let pool = opts.pool()?;
    let n = frames.data.dim().0;
    if repeats == 0 {
        bail!("--repeats must be ≥ 1");
    }
    let (times, sigma_times) = pool.install(|| -> Result<(Vec<f64>, Vec<f64>)> {
        // warm-up: plans, caches
        for f in frames.data.axis_iter(Axis(0)).take(2) {
            denoiser.denoise(f)?;
        }
        let mut times = Vec::with_capacity(n * repeats);
        let mut sigma_times = Vec::with_capacity(n * repeats);
        for _ in 0..repeats {
            for f in frames.data.axis_iter(Axis(0)) {
                let t0 = Instant::now();
                let s = denoiser.estimate_sigma(f)?;
                let t1 = Instant::now();
                let out = denoiser.denoise_with_sigma(f, s)?;
                let t2 = Instant::now();
                std::hint::black_box(out);
                times.push((t2 - t0).as_secs_f64() * 1e3);
                sigma_times.push((t1 - t0).as_secs_f64() * 1e3);
            }
        }
        Ok((times, sigma_times))
    })?;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let mut ssorted = sigma_times.clone();
    ssorted.sort_by(f64::total_cmp);
    let (_, h, w) = frames.data.dim();
    let report = serde_json::json!({
        "benchmark": "denoise",
        "input": path.display().to_string(),
        "frames": n,
        "repeats": repeats,
        "frame_shape": [h, w],
        "threads": pool.current_num_threads(),
        "median_ms_per_frame": percentile(&sorted, 0.5),
        "p90_ms_per_frame": percentile(&sorted, 0.9),
        "min_ms_per_frame": sorted.first(),
        "median_ms_sigma_estimate": percentile(&ssorted, 0.5),
        "includes": "sigma estimation + full filter (all translations and cycle spins)",
        "config": cfg,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn cmd_evaluate(
    alphas: &[f64],
    mags: &[u32],
    data: Option<PathBuf>,
    out: Option<&Path>,
    opts: &FilterOpts,
) -> Result<()> {
    let cfg = opts.config()?;
    let dir = data.unwrap_or_else(default_data_dir);
    let reference =
        OopaoReference::load(&dir).with_context(|| format!("loading {}", dir.display()))?;
    let denoiser = Denoiser::new(cfg.clone())?;
    let pool = opts.pool()?;
    let t0 = Instant::now();
    let mut all = Vec::new();
    for &mag in mags {
        let set = reference.magnitude(mag)?;
        let scores = pool.install(|| score_denoiser(&reference, &set, &denoiser, alphas))?;
        all.extend(scores);
    }
    println!(
        "OOPAO VLT frames, basis {}, estimator {}, block {} ({} frames per magnitude)",
        cfg.basis.name(),
        cfg.sigma
            .map(|s| format!("fixed sigma {s}"))
            .unwrap_or_else(|| cfg.estimator.name().to_string()),
        cfg.block,
        all.first().map(|s| s.frames).unwrap_or(0)
    );
    println!(
        "| mag | modes | alpha | modal error ratio | modal gain | flux change (e-) | noiseless flux (e-) | mean sigma (e-) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for s in &all {
        println!(
            "| {} | {} | {:.2} | {:.3} | {:.3} | {:+.2} | {:.1} | {:.3} |",
            s.mag,
            s.n_modes,
            s.alpha,
            s.modal_error_ratio,
            s.modal_gain,
            s.flux_change_mean,
            s.noiseless_flux_mean,
            s.sigma_mean
        );
    }
    eprintln!("evaluated in {:.1} s", t0.elapsed().as_secs_f64());
    if let Some(path) = out {
        let doc =
            serde_json::json!({ "scores": all, "config": cfg, "data": dir.display().to_string() });
        write_bytes_atomic(path, serde_json::to_string_pretty(&doc)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
