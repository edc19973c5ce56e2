//! `tetrad bench denoise`: time the denoiser per frame.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use ndarray::Axis;
use tetrad_denoise::Denoiser;
use tetrad_experiments::reference::default_data_dir;
use tetrad_io::read_frames;

use super::common::{FilterOpts, LoopOpts, check_frames};

/// Options of `tetrad bench denoise`.
#[derive(clap::Args)]
pub struct Args {
    /// Frames to denoise, .npy or FITS (default: 20 OOPAO mag-14 frames shipped in the repo).
    #[arg(long)]
    input: Option<PathBuf>,
    /// Timed passes over the frames.
    #[arg(long, default_value_t = 10)]
    repeats: usize,
    /// Time the loop mode instead (any loop option): the frames as a time series, in order,
    /// on the calling thread (unless --loop-parallel). Each pass starts a new series.
    #[command(flatten)]
    loop_opts: LoopOpts,
    /// Loop mode: each frame on the --threads pool (translations, cycle spins, rows of
    /// matching and aggregation in parallel; the same bits as one thread). Pays from about
    /// 96² pixels; at 48² the calling thread is faster.
    #[arg(long)]
    loop_parallel: bool,
    #[command(flatten)]
    opts: FilterOpts,
}

/// The `p` quantile (0–1) of `sorted`, nearest rank; NaN if empty.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let idx = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[idx]
}

/// `tetrad bench denoise`: prints the timings as JSON on stdout.
pub fn run(args: &Args) -> Result<()> {
    let (input, repeats, opts) = (args.input.as_deref(), args.repeats, &args.opts);
    let mut cfg = opts.config()?;
    args.loop_opts.apply(&mut cfg)?;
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
    if args.loop_parallel && cfg.loop_config().is_none() {
        bail!("--loop-parallel times the loop mode: give --loop-mode R (or another loop option)");
    }
    if cfg.loop_config().is_some() {
        return bench_loop_mode(&path, &frames.data, cfg, repeats, &pool, args.loop_parallel);
    }
    // a per-mode scheme is timed as the loop calls it: all its distinct α at once
    let per_scheme = denoiser.alpha_scheme().mode_alphas().is_some();
    let (times, sigma_times) = pool.install(|| -> Result<(Vec<f64>, Vec<f64>)> {
        // warm-up: plans, caches
        for f in frames.data.axis_iter(Axis(0)).take(2) {
            denoiser.denoise(f)?;
        }
        let mut times = Vec::with_capacity(n * repeats);
        let mut sigma_times = Vec::with_capacity(n * repeats);
        for _ in 0..repeats {
            for f in frames.data.axis_iter(Axis(0)) {
                // the σ̂ (or noise-map) estimate alone, timed apart for the report ...
                let t0 = Instant::now();
                std::hint::black_box(denoiser.estimate_sigma(f)?);
                sigma_times.push(t0.elapsed().as_secs_f64() * 1e3);
                // ... and the whole denoiser as a user calls it (its own estimate included)
                let t1 = Instant::now();
                if per_scheme {
                    std::hint::black_box(denoiser.denoise_scheme(f, None, None)?);
                } else {
                    std::hint::black_box(denoiser.denoise(f)?);
                }
                times.push(t1.elapsed().as_secs_f64() * 1e3);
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
        "alpha_values_per_frame": denoiser.alpha_scheme().frame_alphas(&tetrad_denoise::FrameContext::default()).len(),
        "includes": "noise estimation (sigma or variance map) + full filter (all translations and cycle spins), as Denoiser::denoise; median_ms_sigma_estimate times the estimate alone",
        "config": cfg,
    });
    let report = tetrad_experiments::provenance::stamp(report);
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// `bench denoise --loop-mode R`: the loop mode over the frames in order, each pass a new
/// series (the first frame of a pass refreshes).
fn bench_loop_mode(
    path: &Path,
    data: &ndarray::Array3<f32>,
    cfg: tetrad_denoise::DenoiseConfig,
    repeats: usize,
    pool: &rayon::ThreadPool,
    parallel: bool,
) -> Result<()> {
    let lc = cfg.loop_config().unwrap_or_default();
    let (n, h, w) = data.dim();
    let threads = pool.current_num_threads();
    let times = tetrad_experiments::loop_run::time_filter(&cfg, data, threads, parallel, repeats)?;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "benchmark": "denoise --loop-mode",
        "input": path.display().to_string(),
        "frames": n,
        "repeats": repeats,
        "frame_shape": [h, w],
        "refresh": lc.refresh,
        "sigma_refresh": lc.sigma_refresh,
        "rotate": lc.rotate,
        "temporal": lc.temporal,
        "temporal_positions": lc.temporal_positions,
        "threads": if parallel { threads } else { 1 },
        "threads_requested": threads,
        "loop_parallel": parallel,
        "median_ms_per_frame": percentile(&sorted, 0.5),
        "p90_ms_per_frame": percentile(&sorted, 0.9),
        "min_ms_per_frame": sorted.first(),
        "includes": "LoopDenoiser::denoise_into over the frames in order (on the calling thread, or with loop_parallel on the pool of --threads): block matches reused while younger than `refresh` frames, sigma re-estimated every `sigma_refresh` frames, the rest of the filter on every frame (one translation per frame with `rotate`)",
        "config": cfg,
    });
    let report = tetrad_experiments::provenance::stamp(report);
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// Options of `tetrad bench frames`.
#[derive(clap::Args)]
pub struct FramesArgs {
    /// Detector side in pixels (a multiple of 12: 48 is the paper's VLT system, 240 a 40 m
    /// telescope of 100 subapertures).
    #[arg(long, default_value_t = 240)]
    size: usize,
    /// Frames (consecutive, 1 kHz).
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// A magnitude of the noisy frames (repeat for several; default 14 and 16).
    #[arg(long = "magnitude")]
    magnitudes: Vec<f64>,
    /// Seed of the atmosphere (the noise uses seed + 1).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder for `noiseless.npy` and `noisy_magM.npy` (f32, `[frames, size, size]`).
    #[arg(long)]
    out: PathBuf,
}

/// `tetrad bench frames`: writes the frames and prints what they are as JSON.
pub fn frames(args: &FramesArgs) -> Result<()> {
    if args.frames == 0 {
        bail!("--frames must be ≥ 1");
    }
    let mags = if args.magnitudes.is_empty() {
        vec![14.0, 16.0]
    } else {
        args.magnitudes.clone()
    };
    let t0 = Instant::now();
    let set = tetrad_sim::frames::scaled_frames(args.size, args.frames, &mags, args.seed)?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", args.out.display()))?;
    let d = set.size;
    let mut files = vec![args.out.join("noiseless.npy")];
    tetrad_io::write_frames_atomic(&files[0], &set.stack(&set.noiseless), false)?;
    for (mag, frames) in &set.noisy {
        let path = args.out.join(format!("noisy_mag{mag}.npy"));
        tetrad_io::write_frames_atomic(&path, &set.stack(frames), false)?;
        files.push(path);
    }
    let report = serde_json::json!({
        "benchmark": "frames",
        "size": d,
        "frames": args.frames,
        "diameter_m": set.diameter,
        "subapertures": set.subapertures,
        "magnitudes": mags,
        "noiseless_photons_magnitude": mags[0],
        "fitting_error_rms_nm": set.opd_rms_nm,
        "files": files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "seconds": t0.elapsed().as_secs_f64(),
    });
    let report = tetrad_experiments::provenance::stamp(report);
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
