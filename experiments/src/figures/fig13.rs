//! Figure 13: seeing (median, JQ1, JQ4) × magnitude, noisy vs denoised (α 1.75).

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, argmax, axis, finish, header, load_grid, num, paired, same, select, table,
};
use crate::plot::{Axes, RangePoint};

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig13.toml");

/// The paper's name of a Fried parameter (§4.6).
fn label(r0: f64) -> String {
    let name = if same(r0, 0.15) {
        "median"
    } else if same(r0, 0.234) {
        "JQ1"
    } else if same(r0, 0.097) {
        "JQ4"
    } else {
        "r0"
    };
    format!("{name} (r0 {} m)", num(r0))
}

/// Seeing FWHM (arcsec) of a Fried parameter at 500 nm: 0.98 λ / r0.
fn seeing(r0: f64) -> f64 {
    0.98 * 500e-9 / r0 * 206_264.806
}

/// Write `fig13.md`, `fig13.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig13", input.scale)?;
    let m = input.merged;
    let r0s = axis(&grid, "atmosphere.r0");
    let mags = axis(&grid, "run.magnitude");
    let rows_of = |p: &str, r0: f64, g: f64| {
        select(m, Some(p), &[("atmosphere.r0", r0), ("run.magnitude", g)])
    };
    let cell = |p: &str, r0: f64, g: f64| Cell::of(&rows_of(p, r0, g));
    let delta = |r0: f64, g: f64| {
        Stats::of(&paired(
            &rows_of("denoised", r0, g),
            &rows_of("noisy", r0, g),
            |r| r.sr,
        ))
    };
    let mut md = header(
        "Figure 13: turbulence strength, noisy vs denoised (`tetrad experiment fig13`)",
        &grid,
        m,
    )?;
    md.push_str(
        "\nSeeing conditions (Fried parameter at 500 nm; seeing FWHM 0.98 λ/r0 at 500 nm):\n\n",
    );
    for &r0 in &r0s {
        md.push_str(&format!("- {}: seeing {:.2}″\n", label(r0), seeing(r0)));
    }
    md.push_str(
        "\nThe wind, modulation (3 λ/D), frame rate (1 kHz), RON (1 e-) and the controlled modes (Table 2, \
         by magnitude) are the same for every seeing, as in the paper.\n\n\
         Paper (§4.6): r0 0.15 / 0.234 / 0.097 m (seeing 0.67″ / 0.43″ / 1.04″); under JQ1 the denoiser gives \
         SR gains up to 25 %, under JQ4 only marginal ones, about 5 %.\n",
    );
    let mut cells_json = Vec::new();
    let mut summary = Vec::new();
    for &r0 in &r0s {
        md.push_str(&format!("\n## {}\n\n", label(r0)));
        let mut rows = Vec::new();
        let mut ds = Vec::new();
        for &g in &mags {
            let (n, d) = (cell("noisy", r0, g), cell("denoised", r0, g));
            let dd = delta(r0, g);
            if let Some(v) = dd.get() {
                ds.push((g, v));
            }
            rows.push(vec![
                num(g),
                n.modes.max(d.modes).to_string(),
                n.sr_pct(),
                n.gain(),
                d.sr_pct(),
                d.gain(),
                dd.fmt_signed(100.0, 1),
                n.sr_k_pct(),
                d.sr_k_pct(),
            ]);
            cells_json.push(
                json!({ "r0": r0, "magnitude": g, "noisy": n, "denoised": d, "delta_sr": dd }),
            );
        }
        md.push_str(&table(
            &[
                "magnitude".into(),
                "modes".into(),
                "noisy SR (%)".into(),
                "noisy modal gain".into(),
                "denoised SR (%)".into(),
                "denoised modal gain".into(),
                "ΔSR (points)".into(),
                "noisy SR K (%)".into(),
                "denoised SR K (%)".into(),
            ],
            &rows,
        ));
        let best = argmax(&ds);
        summary.push(vec![
            label(r0),
            format!("{:.2}″", seeing(r0)),
            best.map_or("–".into(), |(g, d)| {
                format!("{:+.1} at magnitude {}", 100.0 * d, num(g))
            }),
            if same(r0, 0.234) {
                "up to 25".into()
            } else if same(r0, 0.097) {
                "≈ 5".into()
            } else {
                "up to 12 (Fig. 4)".into()
            },
        ]);
    }
    md.push_str("\n## Largest seed-mean ΔSR by seeing\n\n");
    md.push_str(&table(
        &[
            "seeing".into(),
            "FWHM".into(),
            "largest ΔSR (points)".into(),
            "paper".into(),
        ],
        &summary,
    ));
    let mut plots = Plots::new(input.out);
    let mut sr_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    for &r0 in &r0s {
        for p in ["noisy", "denoised"] {
            sr_series.push((
                format!("{} {p}", label(r0)),
                mags.iter()
                    .filter_map(|&g| cell(p, r0, g).sr.point(g, 100.0))
                    .collect(),
            ));
        }
    }
    plots.lines(
        "fig13_sr_vs_mag.png",
        "SR vs magnitude for each seeing, noisy and denoised (seed mean, bars: seed min/max)",
        (
            "Fig. 13 (left): SR (Maréchal, 2.2 µm) vs magnitude and seeing",
            "guide-star magnitude",
            "SR (%)",
        ),
        &sr_series,
        Axes::default(),
    );
    let d_series: Vec<(String, Vec<RangePoint>)> = r0s
        .iter()
        .map(|&r0| {
            (
                label(r0),
                mags.iter()
                    .filter_map(|&g| delta(r0, g).point(g, 100.0))
                    .collect(),
            )
        })
        .collect();
    plots.lines(
        "fig13_delta_sr.png",
        "paired ΔSR (denoised − noisy) vs magnitude for each seeing (seed mean, bars: seed min/max)",
        (
            "Fig. 13 (right): ΔSR = SR denoised − SR noisy (paired)",
            "guide-star magnitude",
            "ΔSR (points)",
        ),
        &d_series,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let mut g_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    for &r0 in &r0s {
        for p in ["noisy", "denoised"] {
            g_series.push((
                format!("{} {p}", label(r0)),
                mags.iter()
                    .filter_map(|&g| cell(p, r0, g).modal_gain.point(g, 1.0))
                    .collect(),
            ));
        }
    }
    plots.lines(
        "fig13_modal_gain.png",
        "modal gain of the measurement vs magnitude for each seeing (seed mean, bars: seed min/max)",
        (
            "Fig. 13: modal gain of the measurement (Σ m·e / Σ e²)",
            "guide-star magnitude",
            "modal gain",
        ),
        &g_series,
        Axes::default(),
    );
    let json = json!({
        "r0": r0s.iter().map(|&r| json!({ "r0_m": r, "label": label(r), "seeing_arcsec": seeing(r) })).collect::<Vec<_>>(),
        "magnitudes": mags,
        "cells": cells_json,
        "paper": { "r0_m": [0.15, 0.234, 0.097], "seeing_arcsec": [0.67, 0.43, 1.04], "jq1_max_gain": 25.0, "jq4_max_gain": 5.0 },
    });
    finish(input, &grid, "fig13", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn report_handles_partial_and_empty() {
        let (_keep, dir) = out_dir("fig13");
        let mut rows = Vec::new();
        for r0 in [0.15, 0.234, 0.097f64] {
            for g in [13.0, 14.5, 15.5, 16.5f64] {
                for s in [1u64, 11] {
                    let c = [("atmosphere.r0", r0), ("run.magnitude", g)];
                    let base = (0.95 - (g - 12.0) * 0.15 * (0.15 / r0)).max(0.0);
                    rows.push(row("noisy", &c, s, base));
                    rows.push(row(
                        "denoised",
                        &c,
                        s,
                        (base + 0.05 + 0.002 * s as f64).min(1.0),
                    ));
                }
            }
        }
        rows.truncate(rows.len() - 3);
        let m = merged("fig13", &["atmosphere.r0", "run.magnitude"], rows, true);
        let md = run(report, &m, &dir);
        assert!(md.contains("JQ1 (r0 0.234 m): seeing 0.43″"), "{md}");
        run_empty(report, "fig13", &dir);
    }
}
