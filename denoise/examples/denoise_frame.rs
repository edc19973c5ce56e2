//! Denoise pyramid WFS frames with the library (`tetrad-denoise`): one shipped OOPAO frame with
//! the paper's filter, then the shipped stack of 200 consecutive closed-loop frames as one time
//! series in the fast loop mode, its config read from `examples/filters/loop-fast.toml`.
//!
//! ```sh
//! cargo run --release -p tetrad-denoise --example denoise_frame
//! ```
//!
//! Frames are electrons per pixel (`f32`, `[rows, cols]`). The per-frame filter
//! ([`Denoiser::denoise`]) runs its translations on the rayon pool; the loop mode
//! ([`LoopDenoiser`]) filters on the calling thread, reusing block matches and σ̂ across frames.

use std::path::Path;
use std::time::Instant;

use ndarray::{ArrayView2, Axis};
use tetrad_denoise::{DenoiseConfig, Denoiser, LoopDenoiser};

type Failure = Box<dyn std::error::Error>;

/// Sum of the pixels (e-).
fn flux(frame: ArrayView2<'_, f32>) -> f64 {
    frame.iter().map(|&v| f64::from(v)).sum()
}

fn main() -> Result<(), Failure> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");

    // One frame: the first of the 20 OOPAO frames at magnitude 14 (e-, [20, 48, 48]).
    let oopao = tetrad_io::read_frames(&repo.join("data/oopao-vlt/sample_mag14_noisy.npy"))?.data;
    let frame = oopao.index_axis(Axis(0), 0);
    // The paper's filter: α 1.75, bior1.5 × Haar, 8×8 blocks, K = 16, σ̂ from the frame.
    let denoiser = Denoiser::new(DenoiseConfig::default())?;
    let t0 = Instant::now();
    let out = denoiser.denoise(frame)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    // What the filter took out: its RMS is of the order of the noise σ̂.
    let removed = (&frame - &out.frame).mapv(|v| f64::from(v).powi(2));
    println!(
        "OOPAO frame {:?}: sigma {:.3} e-, flux {:.1} -> {:.1} e-, removed {:.3} e- RMS, {ms:.1} ms",
        frame.dim(),
        out.sigma,
        flux(frame),
        flux(out.frame.view()),
        removed.mean().unwrap_or(0.0).sqrt(),
    );

    // A time series: the fast loop mode of examples/filters/loop-fast.toml (TOML keys as in
    // `tetrad denoise --config`), on 200 consecutive frames of the bundled loop at magnitude 15.
    let text = std::fs::read_to_string(repo.join("examples/filters/loop-fast.toml"))?;
    let config = DenoiseConfig::from_toml_str(&text)?;
    let stack = tetrad_io::read_frames(&repo.join("data/loop-vlt/frames_mag15_loop200.npy"))?.data;
    let mut series = LoopDenoiser::from_denoiser(Denoiser::new(config)?)?;
    let t0 = Instant::now();
    let mut sigma_sum = 0.0;
    for frame in stack.outer_iter() {
        let out = series.denoise(frame)?; // the next frame of the series
        sigma_sum += f64::from(out.sigma);
    }
    let ms = t0.elapsed().as_secs_f64() * 1e3 / stack.len_of(Axis(0)) as f64;
    println!(
        "loop stack {:?} in the fast loop mode: mean sigma {:.3} e-, {ms:.3} ms per frame",
        stack.dim(),
        sigma_sum / series.frames() as f64,
    );
    series.reset(); // the next frame would start a new series (e.g. after the loop reopened)
    Ok(())
}
