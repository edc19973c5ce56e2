//! Figure 3: the noisy loop's SR vs magnitude at 250, 500 and 1000 Hz, and the residual RMS vs
//! iteration at 1 kHz.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, finish, header, limiting, load_grid, num, opt, same, select, series,
    table,
};
use crate::plot::{Axes, RangePoint};
use tetrad_lab::runs::run_path;

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig3.toml");

/// The paper's SR at magnitude 10 by frame rate (§3.2).
const PAPER_SR_MAG10: [(f64, f64); 3] = [(1000.0, 91.6), (500.0, 86.9), (250.0, 62.2)];

/// Magnitudes whose residual is traced vs iteration (those on the grid).
const TRACED: [f64; 7] = [10.0, 12.0, 13.0, 14.0, 15.0, 16.0, 17.0];

/// SR levels of the limiting magnitude.
const LEVELS: [f64; 3] = [0.5, 0.3, 0.1];

/// The per-step residual of a run (nm), from its JSON.
fn trace(input: &ReportInput, hash: &str) -> Option<Vec<f64>> {
    let bytes = std::fs::read(run_path(input.runs, hash)).ok()?;
    let doc: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    doc.get("residual_rms_nm_per_step")?
        .as_array()?
        .iter()
        .map(|v| v.as_f64())
        .collect()
}

/// Write `fig3.md`, `fig3.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig3", input.scale)?;
    let m = input.merged;
    let freqs = axis(&grid, "telescope.frequency");
    let mags = axis(&grid, "run.magnitude");
    let cell = |f: f64, g: f64| {
        Cell::of(&select(
            m,
            None,
            &[("telescope.frequency", f), ("run.magnitude", g)],
        ))
    };
    let mut md = header(
        "Figure 3: the noisy loop vs magnitude and frame rate (`tetrad experiment fig3`)",
        &grid,
        m,
    )?;
    md.push_str(
        "\nPaper (§3.2): at magnitude 10, SR 91.6 % at 1 kHz (residual 103.4 nm RMS), 86.9 % at 500 Hz, \
         62.2 % at 250 Hz; a limiting magnitude of about 18 at 250 Hz (the SR level is not stated).\n\n\
         ## SR, modal gain and controlled modes (Table 2) by magnitude and frame rate\n\n",
    );
    let mut head = vec!["magnitude".to_string()];
    for &f in &freqs {
        head.push(format!("{} Hz SR (%)", num(f)));
        head.push(format!("{} Hz modal gain", num(f)));
        head.push(format!("{} Hz modes", num(f)));
    }
    head.push("paper SR (%)".into());
    let mut rows = Vec::new();
    let mut cells_json = Vec::new();
    for &g in &mags {
        let mut r = vec![num(g)];
        for &f in &freqs {
            let c = cell(f, g);
            r.push(c.sr_pct());
            r.push(c.gain());
            r.push(if c.sr.n > 0 {
                c.modes.to_string()
            } else {
                "–".into()
            });
            cells_json.push(json!({ "frequency": f, "magnitude": g, "cell": c }));
        }
        r.push(if same(g, 10.0) {
            PAPER_SR_MAG10
                .iter()
                .filter(|(f, _)| freqs.iter().any(|x| same(*x, *f)))
                .map(|(f, s)| format!("{s} @ {} Hz", num(*f)))
                .collect::<Vec<_>>()
                .join(", ")
        } else {
            String::new()
        });
        rows.push(r);
    }
    md.push_str(&table(&head, &rows));
    md.push_str("\n## Residual RMS over the recorded steps (nm) and long-exposure K SR (%)\n\n");
    let mut head = vec!["magnitude".to_string()];
    for &f in &freqs {
        head.push(format!("{} Hz residual (nm)", num(f)));
        head.push(format!("{} Hz SR K (%)", num(f)));
    }
    let rows: Vec<Vec<String>> = mags
        .iter()
        .map(|&g| {
            let mut r = vec![num(g)];
            for &f in &freqs {
                let c = cell(f, g);
                r.push(c.residual_nm.fmt(1.0, 1));
                r.push(c.sr_k_pct());
            }
            r
        })
        .collect();
    md.push_str(&table(&head, &rows));
    md.push_str("\nPaper: 103.4 nm RMS at magnitude 10, 1 kHz.\n");
    // limiting magnitude
    md.push_str(
        "\n## Limiting magnitude\n\nWhere the seed-mean SR falls below 50 / 30 / 10 % (linear interpolation; `–`: not on the grid).\n\n",
    );
    let mut lim_json = Vec::new();
    let rows: Vec<Vec<String>> = freqs
        .iter()
        .map(|&f| {
            let pts: Vec<(f64, f64)> = mags
                .iter()
                .filter_map(|&g| cell(f, g).sr.get().map(|s| (g, s)))
                .collect();
            let mut r = vec![format!("{} Hz", num(f))];
            for &l in &LEVELS {
                let v = limiting(&pts, l);
                lim_json.push(json!({ "frequency": f, "level": l, "magnitude": v }));
                r.push(opt(v, 2));
            }
            r.push(if same(f, 250.0) {
                "≈ 18".into()
            } else {
                String::new()
            });
            r
        })
        .collect();
    md.push_str(&table(
        &[
            "frame rate".into(),
            "50 %".into(),
            "30 %".into(),
            "10 %".into(),
            "paper".into(),
        ],
        &rows,
    ));
    // residual vs iteration at 1 kHz
    let mut plots = Plots::new(input.out);
    let mut traces: Vec<(String, Vec<RangePoint>)> = Vec::new();
    let mut traces_json = Vec::new();
    let mut no_trace = Vec::new();
    let f1k = freqs.iter().copied().find(|f| same(*f, 1000.0));
    for &g in TRACED.iter().filter(|g| mags.iter().any(|x| same(*x, **g))) {
        let Some(f) = f1k else { break };
        let rows = select(m, None, &[("telescope.frequency", f), ("run.magnitude", g)]);
        let runs: Vec<Vec<f64>> = rows
            .iter()
            .filter_map(|r| {
                let t = trace(input, &r.hash);
                if t.is_none() {
                    no_trace.push(r.name.clone());
                }
                t
            })
            .collect();
        let len = runs.iter().map(Vec::len).max().unwrap_or(0);
        if len == 0 {
            continue;
        }
        let bar_every = (len / 12).max(1);
        let pts: Vec<RangePoint> = (0..len)
            .filter_map(|t| {
                let v: Vec<f64> = runs.iter().filter_map(|r| r.get(t).copied()).collect();
                let s = Stats::of(&v);
                s.get().map(|mean| {
                    if t % bar_every == bar_every / 2 {
                        ((t + 1) as f64, mean, s.min, s.max)
                    } else {
                        ((t + 1) as f64, mean, mean, mean)
                    }
                })
            })
            .collect();
        traces_json.push(json!({
            "magnitude": g,
            "seeds": rows.iter().map(|r| r.seed).collect::<Vec<_>>(),
            "every_10th_step_seed_mean_nm": pts.iter().step_by(10).map(|p| p.1).collect::<Vec<_>>(),
        }));
        traces.push((format!("mag {}", num(g)), pts));
    }
    if !no_trace.is_empty() {
        md.push_str(&format!(
            "\nNo per-step residual in the run files of: {}.\n",
            no_trace
                .iter()
                .map(|n| format!("`{n}`"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let sr_series = series(
        &freqs,
        |f| format!("{} Hz", num(f)),
        &mags,
        |f, g| cell(f, g).sr.point(g, 100.0),
    );
    plots.lines(
        "fig3_sr_vs_mag.png",
        "SR vs magnitude at each frame rate (seed mean, bars: seed min/max)",
        (
            "Fig. 3 (right): noisy SR (Maréchal, 2.2 µm) vs magnitude and frame rate",
            "guide-star magnitude",
            "SR (%)",
        ),
        &sr_series,
        Axes::default(),
    );
    plots.lines(
        "fig3_residual_vs_iteration.png",
        "residual RMS vs loop step at 1 kHz (seed mean over the seeds still running; bars: seed min/max at a few steps; the first steps are the discarded convergence; a trace ends where its loops diverged)",
        (
            "Fig. 3 (left): residual RMS vs iteration, 1 kHz, noisy (seed mean)",
            "loop step",
            "residual RMS (nm)",
        ),
        &traces,
        Axes {
            log_y: true,
            markers: false,
            ..Axes::default()
        },
    );
    let g_series = series(
        &freqs,
        |f| format!("{} Hz", num(f)),
        &mags,
        |f, g| cell(f, g).modal_gain.point(g, 1.0),
    );
    plots.lines(
        "fig3_modal_gain.png",
        "modal gain of the measurement vs magnitude at each frame rate (seed mean, bars: seed min/max)",
        (
            "Fig. 3: modal gain of the noisy measurement (Σ m·e / Σ e²)",
            "guide-star magnitude",
            "modal gain",
        ),
        &g_series,
        Axes::default(),
    );
    let json = json!({
        "frequencies": freqs,
        "magnitudes": mags,
        "cells": cells_json,
        "limiting_magnitude": lim_json,
        "residual_traces_1khz": traces_json,
        "paper": { "sr_mag10": PAPER_SR_MAG10.iter().map(|(f, s)| json!({ "frequency": f, "sr_percent": s })).collect::<Vec<_>>(),
                   "residual_mag10_1khz_nm": 103.4, "limiting_magnitude_250hz": 18.0 },
    });
    finish(input, &grid, "fig3", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn report_reads_traces_and_handles_partial_and_empty() {
        let (_keep, dir) = out_dir("fig3");
        let mut rows = Vec::new();
        for f in [250.0, 500.0, 1000.0f64] {
            for g in [10.0, 13.0, 15.0, 16.0f64] {
                for s in [1u64, 11] {
                    let sr =
                        (0.95 - 0.02 * (1000.0 / f) - (g - 10.0) * 0.1 - 0.01 * s as f64).max(0.0);
                    rows.push(row(
                        "noisy",
                        &[("telescope.frequency", f), ("run.magnitude", g)],
                        s,
                        sr,
                    ));
                }
            }
        }
        // traces for the 1 kHz runs but one
        for r in rows
            .iter()
            .filter(|r| r.coord("frequency") == Some(1000.0))
            .skip(1)
        {
            let g = r.coord("magnitude").unwrap();
            let t: Vec<f64> = (0..400)
                .map(|i| 100.0 * (g - 9.0) + 2000.0 * (-(i as f64) / 20.0).exp() + r.seed as f64)
                .collect();
            let doc = json!({ "residual_rms_nm_per_step": t, "sweep_hash": r.hash });
            std::fs::write(run_path(&dir, &r.hash), doc.to_string()).unwrap();
        }
        let m = merged(
            "fig3",
            &["telescope.frequency", "run.magnitude"],
            rows,
            true,
        );
        let md = run(report, &m, &dir);
        assert!(md.contains("No per-step residual"), "{md}");
        assert!(dir.join("fig3_residual_vs_iteration.png").exists());
        let md = run_empty(report, "fig3", &dir);
        assert!(md.contains("not drawn"), "{md}");
    }
}
