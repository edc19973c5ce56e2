//! `tetrad denoise`: denoise one frame or a stack of frames.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndarray::{Array3, Axis};
use rayon::prelude::*;
use tetrad_denoise::Denoiser;
use tetrad_io::{read_frames_with_header, write_frames_with_header_atomic};

use super::common::{FilterOpts, LoopOpts, check_frames, progress_bar};

/// Options of `tetrad denoise`.
#[derive(clap::Args)]
pub struct Args {
    /// Input frames: .npy or FITS (.fits, .fit, .fits.gz; a 2-D image or a 3-D cube of frames).
    input: PathBuf,
    /// Output: .npy or FITS by extension (f32, same shape), written atomically; FITS output
    /// from FITS input keeps the input's header cards that still hold.
    output: PathBuf,
    /// The loop mode (a stack read as a time series, filtered in order on one thread).
    #[command(flatten)]
    loop_opts: LoopOpts,
    #[command(flatten)]
    opts: FilterOpts,
}

/// `tetrad denoise`.
pub fn run(args: &Args) -> Result<()> {
    let (input, output, opts) = (args.input.as_path(), args.output.as_path(), &args.opts);
    let mut cfg = opts.config()?;
    args.loop_opts.apply(&mut cfg)?;
    let (frames, header) = read_frames_with_header(input)?;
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
    let sequential = cfg.pilot != tetrad_denoise::PilotKind::Smooth;
    let cfg_noise = cfg.noise;
    let mut denoiser = Denoiser::new(cfg)?;
    if let Some(path) = &opts.bad_pixels {
        denoiser = denoiser.with_bad_pixels(read_bad_pixels(path, (h, w))?);
    }
    let pool = opts.pool()?;
    let pb = progress_bar(n as u64, "", "frames");
    let t0 = Instant::now();
    let loop_mode = denoiser.config().loop_config();
    let results: Vec<_> = if loop_mode.is_some() {
        let mut lm = tetrad_denoise::LoopDenoiser::from_denoiser(denoiser)
            .context("the loop mode (--loop-mode, --loop-rotate, --temporal)")?;
        // frames in order; from the size where it pays, each frame on the pool of --threads
        // (the same bits at any thread count), smaller ones on the calling thread
        lm.set_parallel(
            h * w >= tetrad_denoise::LoopDenoiser::PARALLEL_PIXELS
                && pool.current_num_threads() > 1,
        );
        pool.install(|| -> Result<Vec<_>> {
            let mut out = Vec::with_capacity(n);
            for (i, f) in frames.data.axis_iter(Axis(0)).enumerate() {
                let d = lm
                    .denoise(f)
                    .with_context(|| format!("{}: frame {i}", input.display()))?;
                out.push(d);
                pb.inc(1);
            }
            Ok(out)
        })?
    } else if sequential {
        // the previous / mean pilots follow the stack in order
        let views: Vec<_> = frames.data.axis_iter(Axis(0)).collect();
        pool.install(|| tetrad_experiments::compare_noise::denoise_sequence(&denoiser, &views))
            .map_err(|(i, e)| anyhow::anyhow!("{}: frame {i}: {e}", input.display()))?
            .into_iter()
            .map(|(frame, sigma)| tetrad_denoise::Denoised { frame, sigma })
            .collect()
    } else {
        pool.install(|| {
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
        })?
    };
    let elapsed = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let mut out = Array3::<f32>::zeros((n, h, w));
    for (i, r) in results.iter().enumerate() {
        out.index_axis_mut(Axis(0), i).assign(&r.frame);
    }
    write_frames_with_header_atomic(output, &out, frames.single, header.as_ref())?;
    let sig: Vec<f32> = results.iter().map(|r| r.sigma).collect();
    let (smin, smax) = sig
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &s| {
            (a.min(s), b.max(s))
        });
    let smean = sig.iter().sum::<f32>() / n as f32;
    let noise = match cfg_noise {
        // the GAT filters the stabilised frame, whose noise is 1 by construction
        tetrad_denoise::NoiseKind::Gat => {
            "noise: gat (variance-stabilised, σ = 1 there)".to_string()
        }
        tetrad_denoise::NoiseKind::Global => {
            format!("sigma mean {smean:.4} (min {smin:.4}, max {smax:.4}) e-")
        }
        _ => format!("RMS sigma mean {smean:.4} (min {smin:.4}, max {smax:.4}) e-"),
    };
    eprintln!(
        "tetrad denoise: {n} frame(s) {h}x{w}, {noise}, {:.3} ms per frame ({}), wrote {}",
        1e3 * elapsed / n as f64,
        match loop_mode {
            Some(c) => format!("loop mode, {c}, 1 thread"),
            None => format!("{} threads", pool.current_num_threads()),
        },
        output.display()
    );
    Ok(())
}

/// A bad-pixel map: 2-D, the frames' shape, finite values; non-zero (or true) = bad.
fn read_bad_pixels(path: &Path, shape: (usize, usize)) -> Result<ndarray::Array2<bool>> {
    let m = tetrad_io::read_2d(path, None)
        .with_context(|| format!("bad-pixel map {}", path.display()))?;
    if m.dim() != shape {
        bail!(
            "bad-pixel map {} is {}x{} but the frames are {}x{}",
            path.display(),
            m.nrows(),
            m.ncols(),
            shape.0,
            shape.1
        );
    }
    if let Some(((r, c), v)) = m.indexed_iter().find(|(_, v)| !v.is_finite()) {
        bail!(
            "bad-pixel map {}: pixel (row {r}, col {c}) is not finite ({v})",
            path.display()
        );
    }
    Ok(m.mapv(|v| v != 0.0))
}
