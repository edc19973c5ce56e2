//! The denoiser as a loop component. Paired closed loops of the per-frame filter
//! against its loop modes (reused block matches, one translation per frame in turn, a running
//! σ̂) and its spatio-temporal groups, with SR, modal gain and the paired ΔSR per magnitude,
//! and each processor's ms per frame on the shipped stack of consecutive loop frames at 1 and 2
//! threads.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, finish, header, load_grid, num, paired, select, table,
};
use crate::plot::{Axes, RangePoint};

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/loop-mode.toml");

/// The processor every other one is paired against.
pub(crate) const BASE: &str = "per-frame";

/// Frames recorded per magnitude for the frame metrics (after as many discarded steps).
pub(crate) const SCORED_FRAMES: usize = 200;

/// Write `loop-mode.md`, `loop-mode.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "loop-mode", input.scale)?;
    let m = input.merged;
    let mags = axis(&grid, "run.magnitude");
    let procs: Vec<String> = grid.processors.iter().map(|p| p.name.clone()).collect();
    let rows_of = |p: &str, g: f64| select(m, Some(p), &[("run.magnitude", g)]);
    let delta = |p: &str, g: f64| Stats::of(&paired(&rows_of(p, g), &rows_of(BASE, g), |r| r.sr));
    let mut md = header(
        "The denoiser as a loop component: loop modes and spatio-temporal groups (`tetrad experiment loop-mode`)",
        &grid,
        m,
    )?;
    md.push_str(
        "\nProcessors (filter config keys; every other key the paper's, α 1.75):\n\n\
         - `per-frame`: the paper's filter on every frame (3 translations × 2 cycle spins, σ̂ per frame);\n\
         - `reuse-R`: `loop_refresh = R`: block matches and σ̂ found every R frames and reused in between;\n\
         - `rotate-R`: `loop_rotate`: one translation per frame in turn, its matches reused while younger than R \
         frames, σ̂ every 20 frames (`loop_sigma_refresh = 20`);\n\
         - `temporal-L`: spatio-temporal groups (`temporal = L`): each of a group's 16 / (L + 1) matched positions \
         brings its blocks of the previous L noisy frames too; all translations, everything else per frame;\n\
         - `temporal-L-rotate`: both.\n\n\
         ΔSR: paired against `per-frame` on the same seed (same atmosphere and noise draws), mean [min, max] \
         over seeds, in points. Timing: the median ms per frame of the filter alone on the shipped stack of 200 \
         consecutive loop frames (mag 15), measured by the experiment after its loops, in the same process \
         (every processor and thread count taking one pass in turn, 5 rounds): indicative only, \
         as timings inside one long process vary by ±30 % on a shared 2-core machine; the \
         reference figures are `tetrad bench denoise` in a process of its own \
         (`results/loop-mode/bench.sh`). The loop mode runs on one thread: its 2-thread column is \
         the same code.\n",
    );
    let times = &input.measured.filter_ms;
    let time_of = |p: &str| times.iter().find(|t| t.0 == p).and_then(|t| t.1);
    let mut cells_json = Vec::new();
    for &g in &mags {
        md.push_str(&format!("\n## Magnitude {}\n\n", num(g)));
        let mut rows = Vec::new();
        for p in &procs {
            let c = Cell::of(&rows_of(p, g));
            let d = delta(p, g);
            let t = time_of(p);
            rows.push(vec![
                format!("`{p}`"),
                c.sr_pct(),
                c.gain(),
                if p == BASE {
                    "–".into()
                } else {
                    d.fmt_signed(100.0, 1)
                },
                t.map_or("–".into(), |t| format!("{:.3}", t.0)),
                t.map_or("–".into(), |t| format!("{:.3}", t.1)),
            ]);
            cells_json.push(json!({ "magnitude": g, "processor": p, "cell": c, "delta_sr": d }));
        }
        md.push_str(&table(
            &[
                "processor".into(),
                "SR (%)".into(),
                "modal gain".into(),
                "ΔSR vs per-frame (points)".into(),
                "ms/frame, 1 thread".into(),
                "ms/frame, 2 threads".into(),
            ],
            &rows,
        ));
    }
    let fm = &input.measured.frame_metrics;
    if !fm.is_empty() {
        md.push_str(&format!(
            "\n## Frame metrics (diagnostic)\n\n{SCORED_FRAMES} consecutive frames of the loop closed through the per-frame filter at each \
             magnitude (seed {}, after {SCORED_FRAMES} discarded steps), filtered as a time series by each \
             processor and scored on the loop's controlled modes: the modal gain of the denoised slopes \
             against the noiseless ones (1 = unbiased; the noisy slopes' own gain in the last column) and \
             the modal error ratio (a mean-square ratio, lower is better). They reward shrinking the slope \
             signal; the closed loop above decides.\n\n",
            grid.seeds.first().copied().unwrap_or(1)
        ));
        let mut head = vec!["processor".to_string()];
        for &g in &mags {
            head.push(format!("mag {}: gain / error ratio", num(g)));
        }
        let mut rows = Vec::new();
        for p in &procs {
            let mut r = vec![format!("`{p}`")];
            for &g in &mags {
                r.push(
                    fm.iter()
                        .find(|x| x.0 == g && &x.1 == p)
                        .and_then(|x| x.2)
                        .map_or("–".into(), |(gain, ratio, _)| {
                            format!("{gain:.2} / {ratio:.2}")
                        }),
                );
            }
            rows.push(r);
        }
        let mut noisy = vec!["noisy slopes (gain)".to_string()];
        for &g in &mags {
            noisy.push(
                fm.iter()
                    .find(|x| x.0 == g)
                    .and_then(|x| x.2)
                    .map_or("–".into(), |(_, _, gn)| format!("{gn:.2}")),
            );
        }
        rows.push(noisy);
        md.push_str(&table(&head, &rows));
    }
    let mut plots = Plots::new(input.out);
    let series = |f: &dyn Fn(&str, f64) -> Option<RangePoint>, skip_base: bool| {
        procs
            .iter()
            .filter(|p| !(skip_base && *p == BASE))
            .map(|p| (p.clone(), mags.iter().filter_map(|&g| f(p, g)).collect()))
            .collect::<Vec<_>>()
    };
    plots.lines(
        "loop_mode_sr.png",
        "SR vs magnitude per processor (seed mean, bars: seed min/max)",
        (
            "SR (Maréchal, 2.2 µm) vs magnitude",
            "guide-star magnitude",
            "SR (%)",
        ),
        &series(&|p, g| Cell::of(&rows_of(p, g)).sr.point(g, 100.0), false),
        Axes::default(),
    );
    plots.lines(
        "loop_mode_delta_sr.png",
        "paired ΔSR against the per-frame filter (seed mean, bars: seed min/max)",
        (
            "ΔSR against the per-frame filter, paired seeds",
            "guide-star magnitude",
            "ΔSR (points)",
        ),
        &series(&|p, g| delta(p, g).point(g, 100.0), true),
        Axes::default(),
    );
    plots.lines(
        "loop_mode_modal_gain.png",
        "modal gain of the loop's measurement per processor (seed mean, bars: seed min/max)",
        (
            "Modal gain of the measurement vs magnitude",
            "guide-star magnitude",
            "modal gain",
        ),
        &series(
            &|p, g| Cell::of(&rows_of(p, g)).modal_gain.point(g, 1.0),
            false,
        ),
        Axes::default(),
    );
    let json = json!({
        "magnitudes": mags,
        "processors": procs,
        "cells": cells_json,
        "frame_metrics": fm.iter().map(|(g, p, r)| json!({
            "magnitude": g,
            "processor": p,
            "modal_gain": r.map(|r| r.0),
            "modal_error_ratio": r.map(|r| r.1),
            "modal_gain_noisy": r.map(|r| r.2),
        })).collect::<Vec<_>>(),
        "ms_per_frame": times.iter().map(|(p, t)| json!({
            "processor": p,
            "threads_1": t.map(|t| t.0),
            "threads_2": t.map(|t| t.1),
        })).collect::<Vec<_>>(),
    });
    finish(input, &grid, "loop-mode", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn paired_deltas_and_partial_grids() {
        let (_keep, dir) = out_dir("loop-mode");
        let mut rows = Vec::new();
        for g in [15.0, 16.0f64] {
            for s in [1u64, 11] {
                let c = [("run.magnitude", g)];
                rows.push(row(
                    "per-frame",
                    &c,
                    s,
                    0.5 - 0.2 * (g - 15.0) + 0.01 * s as f64,
                ));
                rows.push(row(
                    "temporal-3",
                    &c,
                    s,
                    0.52 - 0.2 * (g - 15.0) + 0.01 * s as f64,
                ));
                rows.push(row(
                    "rotate-6",
                    &c,
                    s,
                    0.49 - 0.2 * (g - 15.0) + 0.01 * s as f64,
                ));
            }
        }
        let m = merged("loop-mode", &["run.magnitude"], rows, true);
        let md = run(report, &m, &dir);
        // temporal-3 is 2 points above the per-frame filter on both seeds, rotate-6 1 below
        assert!(
            md.contains("| `temporal-3` |") && md.contains("+2.0 [+2.0, +2.0]"),
            "{md}"
        );
        assert!(md.contains("-1.0 [-1.0, -1.0]"), "{md}");
        run_empty(report, "loop-mode", &dir);
    }
}
