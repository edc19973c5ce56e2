//! The denoiser's cost against the frame size (issue 25, `results/elt/README.md`): frames of
//! the `vlt-paper` system scaled to 48², 96², 240² and 480² ([`tetrad_sim::frames`], 20
//! consecutive frames at magnitude 14, seed 1), the per-frame filter and the fast loop mode
//! (refresh 6, σ̂ every 20 frames, rotate) at 1 and 2 threads (the loop mode on the calling
//! thread at 1, on the pool with `set_parallel` at 2). The four timers of a size take turns
//! pass by pass (`ROUNDS` rounds after a warm-up pass), so that a slow spell of the machine
//! falls on all of them alike; each round's median ms per frame is kept, and the table gives
//! the median round and the spread of the rounds. Writes `results/elt/scaling.csv` when run
//! with the default sizes (with sizes given, it only prints the table). Run from the
//! repository root:
//!
//! ```sh
//! cargo run --release -p tetrad-experiments --example elt_scaling [SIZES...]
//! ```

use anyhow::Result;
use tetrad_denoise::DenoiseConfig;
use tetrad_experiments::loop_run::{FilterTimer, repo_root};

/// Timed rounds per size (each timer one pass over the 20 frames per round).
const ROUNDS: usize = 7;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<()> {
    let given: Vec<usize> = match std::env::args().skip(1).map(|a| a.parse()).collect() {
        Ok(v) => v,
        Err(e) => anyhow::bail!("sizes must be whole numbers: {e}"),
    };
    // the committed table is that of the default sizes only
    let write = given.is_empty();
    let sizes = if write { vec![48, 96, 240, 480] } else { given };
    let frame_cfg = DenoiseConfig::default();
    let loop_cfg = DenoiseConfig::from_toml_str(
        "loop_refresh = 6\nloop_sigma_refresh = 20\nloop_rotate = true\n",
    )?;
    let mut csv = String::from(
        "size,mode,threads,median_ms_per_frame,min_round_ms,max_round_ms,ns_per_pixel\n",
    );
    for &size in &sizes {
        let set = tetrad_sim::frames::scaled_frames(size, 20, &[14.0], 1)?;
        let frames = set.stack(&set.noisy[0].1);
        let mut timers = [
            ("frame", 1, FilterTimer::new(&frame_cfg, 1)?),
            ("frame", 2, FilterTimer::new(&frame_cfg, 2)?),
            ("loop", 1, FilterTimer::new(&loop_cfg, 1)?),
            (
                "loop",
                2,
                FilterTimer::new(&loop_cfg, 2)?.with_loop_parallel(true),
            ),
        ];
        let mut rounds = vec![Vec::new(); timers.len()];
        for round in 0..=ROUNDS {
            for ((_, _, t), r) in timers.iter_mut().zip(rounds.iter_mut()) {
                t.times.clear();
                t.pass(&frames, round > 0)?;
                if round > 0 {
                    r.push(median(&mut t.times));
                }
            }
        }
        for ((mode, threads, _), r) in timers.iter().zip(rounds.iter_mut()) {
            let m = median(r);
            let line = format!(
                "{size},{mode},{threads},{m:.4},{:.4},{:.4},{:.1}\n",
                r[0],
                r[r.len() - 1],
                m * 1e6 / (size * size) as f64
            );
            eprint!("{line}");
            csv.push_str(&line);
        }
    }
    if write {
        let path = repo_root().join("results/elt/scaling.csv");
        let tmp = path.with_extension("csv.tmp");
        std::fs::write(&tmp, &csv)?;
        std::fs::rename(&tmp, &path)?;
    }
    print!("{csv}");
    Ok(())
}
