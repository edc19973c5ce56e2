//! What the figure experiments measure beside the loops of their grids, for their reports
//! ([`crate::figures::Measurements`]): the reports are pure functions of the merged results
//! and of these, and run no loop themselves.
//!
//! - `loop-mode`: each processor's ms per frame on the shipped stack of loop frames
//!   (indicative: timed inside the experiment's process), and frame metrics of each
//!   processor on frames of the loop closed through the per-frame filter;
//! - `modes`: the paper's Table 2 at the grid's magnitudes.

use anyhow::Result;

use crate::figures::Measurements;
use crate::sweep::Grid;

/// The processor of `loop-mode` whose loop records the frames of the frame metrics.
const LOOP_MODE_BASE: &str = "per-frame";

/// Frames recorded per magnitude for the frame metrics (after as many discarded steps).
const SCORED_FRAMES: usize = 200;

/// Two axis values are the same point.
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * (1.0 + a.abs().max(b.abs()))
}

/// What experiment `name` measures beside its grid `grid` (nothing for most).
pub fn for_experiment(name: &str, grid: &Grid) -> Result<Measurements> {
    let mags = grid.axis_values("run.magnitude");
    Ok(match name {
        "loop-mode" => Measurements {
            filter_ms: filter_timings(grid),
            frame_metrics: frame_metrics(grid, &mags),
            ..Measurements::default()
        },
        "modes" => Measurements {
            table2_modes: mags
                .iter()
                .map(|&g| (g, tetrad_sim::paper_modes(g, 1000.0)))
                .collect(),
            ..Measurements::default()
        },
        _ => Measurements::default(),
    })
}

/// Timed passes over the timing stack per processor and thread count.
const TIMING_REPEATS: usize = 5;

/// Median ms per frame of each processor's filter at 1 and 2 threads, on the shipped loop
/// stack (None where the stack or a config is missing): a warm-up pass of every timer, then
/// [`TIMING_REPEATS`] rounds in which every processor and thread count takes one pass in turn.
fn filter_timings(grid: &crate::sweep::Grid) -> Vec<(String, Option<(f64, f64)>)> {
    use crate::loop_run::FilterTimer;
    let points = grid.expand().unwrap_or_default();
    let frames = tetrad_io::read_frames(&crate::loop_run::loop_stack_path()).ok();
    let mut timers: Vec<(String, Option<[FilterTimer; 2]>)> =
        grid.processors
            .iter()
            .map(|p| {
                let cfg = points
                    .iter()
                    .find(|pt| pt.processor == p.name)
                    .and_then(|pt| pt.spec.as_ref())
                    .and_then(|s| s.denoise.clone());
                let t = frames.as_ref().and(cfg).and_then(|c| {
                    Some([FilterTimer::new(&c, 1).ok()?, FilterTimer::new(&c, 2).ok()?])
                });
                (p.name.clone(), t)
            })
            .collect();
    if let Some(f) = &frames {
        for round in 0..=TIMING_REPEATS {
            for (_, t) in timers.iter_mut() {
                if let Some(ts) = t {
                    let ok = ts.iter_mut().all(|x| x.pass(&f.data, round > 0).is_ok());
                    if !ok {
                        *t = None;
                    }
                }
            }
        }
    }
    timers
        .into_iter()
        .map(|(p, t)| (p, t.map(|[a, b]| (a.median(), b.median()))))
        .collect()
}

/// Frame metrics per magnitude and processor: modal gain of the denoised slopes, modal error
/// ratio, and the noisy slopes' modal gain, over `SCORED_FRAMES` consecutive frames of the
/// loop closed through the per-frame filter (first seed) filtered as a time series.
type FrameMetrics = Vec<crate::figures::FrameMetric>;

fn frame_metrics(grid: &crate::sweep::Grid, mags: &[f64]) -> FrameMetrics {
    let points = grid.expand().unwrap_or_default();
    let seed = grid.seeds.first().copied().unwrap_or(1);
    let at = |p: &str, g: f64| {
        points.iter().find(|pt| {
            pt.processor == p
                && pt.seed == seed
                && pt
                    .coords
                    .iter()
                    .any(|(k, v)| k == "run.magnitude" && v.as_f64().is_some_and(|x| same(x, g)))
        })
    };
    let mut out = Vec::new();
    for &g in mags {
        // the frames of the loop closed through the per-frame filter
        let frames = at(LOOP_MODE_BASE, g)
            .and_then(|pt| pt.spec.as_ref())
            .and_then(|s| {
                let mut c = s.config.clone();
                c.run.discard = SCORED_FRAMES;
                c.run.iterations = 2 * SCORED_FRAMES;
                let sys = crate::run::system(&c).ok()?;
                let mut proc = crate::run::loop_processor(&sys, s.denoise.as_ref()).ok()?;
                crate::learned::record_frames_with(&c, 1, proc.as_mut(), |_| {}).ok()
            });
        for p in &grid.processors {
            let cfg = at(&p.name, g)
                .and_then(|pt| pt.spec.as_ref())
                .and_then(|s| s.denoise.clone());
            let r = match (&frames, cfg) {
                (Some(lf), Some(c)) => crate::loop_run::score_series(lf, &c)
                    .ok()
                    .map(|t| (t.gain(), t.error_ratio(), t.gain_noisy())),
                _ => None,
            };
            out.push((g, p.name.clone(), r));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_measures_the_papers_table_2_and_others_nothing() {
        let grid = Grid::from_toml_str(
            "name = \"m\"\nseeds = [1]\n[axes]\n\"run.magnitude\" = [14.5, 16.0]\n",
            "m.toml",
            "paper",
        )
        .unwrap();
        let m = for_experiment("modes", &grid).unwrap();
        // the paper's Table 2 at 1 kHz: 100 modes at 14.5 (§4.7), 20 at 16 (§4.6)
        assert_eq!(m.table2_modes, vec![(14.5, 100), (16.0, 20)]);
        assert!(m.filter_ms.is_empty() && m.frame_metrics.is_empty());
        assert_eq!(
            for_experiment("fig3", &grid).unwrap(),
            Measurements::default()
        );
    }
}
