//! Figure 4: noisy vs denoised (α 1.75) SR vs magnitude, and the paired ΔSR.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, finish, header, limiting, load_grid, num, opt, paired, select, table,
};
use crate::plot::Axes;

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig4.toml");

/// The paper's numbers (§4.1, §4.4).
const PAPER: &str = "Paper (§4.1, §4.4): at magnitude 14.5 the SR rises from 64 % (noisy) to 68 % (denoised; \
     63.7 → 68.2 % in Fig. 10); no gain for bright stars; gains up to +12 points where the noisy \
     loop degrades; limiting magnitude up to +0.5.";

/// SR levels of the limiting magnitude.
const LEVELS: [f64; 3] = [0.5, 0.3, 0.1];

/// Write `fig4.md`, `fig4.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig4", input.scale)?;
    let m = input.merged;
    let mags = axis(&grid, "run.magnitude");
    let procs = ["noisy", "denoised"];
    let cells: Vec<(String, f64, Cell)> = procs
        .iter()
        .flat_map(|p| mags.iter().map(move |&g| (p, g)))
        .map(|(p, g)| {
            (
                p.to_string(),
                g,
                Cell::of(&select(m, Some(p), &[("run.magnitude", g)])),
            )
        })
        .collect();
    let cell = |p: &str, g: f64| {
        cells
            .iter()
            .find(|c| c.0 == p && c.1 == g)
            .map(|c| c.2.clone())
            .unwrap_or_default()
    };
    let delta = |g: f64, f: fn(&crate::sweep::Row) -> f64| {
        Stats::of(&paired(
            &select(m, Some("denoised"), &[("run.magnitude", g)]),
            &select(m, Some("noisy"), &[("run.magnitude", g)]),
            f,
        ))
    };
    let mut md = header(
        "Figure 4: noisy vs denoised SR vs magnitude (`tetrad experiment fig4`)",
        &grid,
        m,
    )?;
    md.push_str(&format!(
        "\n{PAPER}\n\n## SR and modal gain by magnitude\n\n"
    ));
    let head: Vec<String> = [
        "magnitude",
        "modes",
        "noisy SR (%)",
        "noisy modal gain",
        "denoised SR (%)",
        "denoised modal gain",
        "ΔSR (points)",
        "noisy SR K (%)",
        "denoised SR K (%)",
        "ΔSR K (points)",
        "paper",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut rows = Vec::new();
    let mut deltas = Vec::new();
    for &g in &mags {
        let (n, d) = (cell("noisy", g), cell("denoised", g));
        let (ds, dk) = (delta(g, |r| r.sr), delta(g, |r| r.sr_k));
        rows.push(vec![
            num(g),
            n.modes.max(d.modes).to_string(),
            n.sr_pct(),
            n.gain(),
            d.sr_pct(),
            d.gain(),
            ds.fmt_signed(100.0, 1),
            n.sr_k_pct(),
            d.sr_k_pct(),
            dk.fmt_signed(100.0, 1),
            if (g - 14.5).abs() < 1e-9 {
                "64 → 68".into()
            } else {
                String::new()
            },
        ]);
        deltas.push(json!({ "magnitude": g, "delta_sr": ds, "delta_sr_k": dk }));
    }
    md.push_str(&table(&head, &rows));
    // the largest seed-mean gain
    let best = mags
        .iter()
        .filter_map(|&g| delta(g, |r| r.sr).get().map(|d| (g, d)))
        .fold(None, |b: Option<(f64, f64)>, x| match b {
            Some(y) if y.1 >= x.1 => b,
            _ => Some(x),
        });
    md.push_str(&format!(
        "\nLargest seed-mean ΔSR: {} (paper: up to +12 points).\n",
        best.map_or("–".into(), |(g, d)| format!(
            "{:+.1} points at magnitude {}",
            100.0 * d,
            num(g)
        ))
    ));
    // limiting magnitudes: of the seed-mean curve, and the spread of the per-seed curves
    let curve = |p: &str, seed: Option<u64>| -> Vec<(f64, f64)> {
        mags.iter()
            .filter_map(|&g| {
                let rows = select(m, Some(p), &[("run.magnitude", g)]);
                let v: Vec<f64> = rows
                    .iter()
                    .filter(|r| seed.is_none_or(|s| r.seed == s))
                    .map(|r| r.sr)
                    .collect();
                Stats::of(&v).get().map(|s| (g, s))
            })
            .collect()
    };
    md.push_str(
        "\n## Limiting magnitude\n\nThe magnitude where SR falls below 50 / 30 / 10 % (linear interpolation \
         on the grid; `–`: not crossed on the grid). Seed mean, and [min, max] of the per-seed crossings.\n\n",
    );
    let mut lim_json = Vec::new();
    let mut lrows = Vec::new();
    for p in procs {
        let mut r = vec![p.to_string()];
        for &l in &LEVELS {
            let mean = limiting(&curve(p, None), l);
            let per: Vec<f64> = grid
                .seeds
                .iter()
                .filter_map(|&s| limiting(&curve(p, Some(s)), l))
                .collect();
            let st = Stats::of(&per);
            r.push(format!(
                "{}{}",
                opt(mean, 2),
                if st.n > 1 {
                    format!(" [{:.2}, {:.2}]", st.min, st.max)
                } else {
                    String::new()
                }
            ));
            lim_json.push(
                json!({ "processor": p, "level": l, "seed_mean_curve": mean, "per_seed": st }),
            );
        }
        lrows.push(r);
    }
    let mut r = vec!["denoised − noisy".to_string()];
    for &l in &LEVELS {
        let d = match (
            limiting(&curve("denoised", None), l),
            limiting(&curve("noisy", None), l),
        ) {
            (Some(a), Some(b)) => format!("{:+.2}", a - b),
            _ => "–".into(),
        };
        r.push(d);
    }
    lrows.push(r);
    md.push_str(&table(
        &[
            "processor".into(),
            "50 %".into(),
            "30 %".into(),
            "10 %".into(),
        ],
        &lrows,
    ));
    md.push_str("\nPaper: limiting magnitude up to +0.5 with the denoiser.\n");
    // plots
    let mut plots = Plots::new(input.out);
    let series = |p: &str, f: fn(&Cell) -> Stats| -> Vec<(f64, f64, f64, f64)> {
        mags.iter()
            .filter_map(|&g| f(&cell(p, g)).point(g, 100.0))
            .collect()
    };
    let sr_series: Vec<(String, Vec<_>)> = procs
        .iter()
        .map(|p| (p.to_string(), series(p, |c| c.sr)))
        .collect();
    plots.lines(
        "fig4_sr_vs_mag.png",
        "SR vs magnitude, noisy and denoised (seed mean, bars: seed min/max)",
        (
            "Fig. 4: SR (Maréchal, 2.2 µm) vs magnitude, 1 kHz, RON 1 e-",
            "guide-star magnitude",
            "SR (%)",
        ),
        &sr_series,
        Axes::default(),
    );
    let d_series = vec![(
        "denoised − noisy".to_string(),
        mags.iter()
            .filter_map(|&g| delta(g, |r| r.sr).point(g, 100.0))
            .collect::<Vec<_>>(),
    )];
    plots.lines(
        "fig4_delta_sr.png",
        "paired ΔSR (denoised − noisy) vs magnitude (seed mean, bars: seed min/max)",
        (
            "Fig. 4: ΔSR = SR denoised − SR noisy (paired per seed)",
            "guide-star magnitude",
            "ΔSR (points)",
        ),
        &d_series,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let g_series: Vec<(String, Vec<_>)> = procs
        .iter()
        .map(|p| {
            (
                p.to_string(),
                mags.iter()
                    .filter_map(|&g| cell(p, g).modal_gain.point(g, 1.0))
                    .collect(),
            )
        })
        .collect();
    plots.lines(
        "fig4_modal_gain.png",
        "modal gain of the loop's measurement vs magnitude (seed mean, bars: seed min/max)",
        (
            "Fig. 4: modal gain of the measurement (Σ m·e / Σ e²)",
            "guide-star magnitude",
            "modal gain",
        ),
        &g_series,
        Axes::default(),
    );
    let json = json!({
        "magnitudes": mags,
        "cells": cells.iter().map(|(p, g, c)| json!({ "processor": p, "magnitude": g, "cell": c })).collect::<Vec<_>>(),
        "delta": deltas,
        "limiting_magnitude": lim_json,
        "paper": { "sr_14_5_noisy": 0.64, "sr_14_5_denoised": 0.68, "max_delta_points": 12.0, "limiting_magnitude_gain": 0.5 },
    });
    finish(input, &grid, "fig4", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn report_handles_full_partial_and_empty() {
        let (_keep, dir) = out_dir("fig4");
        let mut rows = Vec::new();
        for g in [10.0f64, 12.0, 14.5, 16.0, 17.0] {
            for s in [1, 11] {
                let base = (1.0 - (g - 10.0) / 7.5).max(0.0);
                rows.push(row("noisy", &[("run.magnitude", g)], s, base * 0.9));
                rows.push(row("denoised", &[("run.magnitude", g)], s, base * 0.95));
            }
        }
        // a denoised point without its noisy partner (partial)
        rows.retain(|r| {
            !(r.processor == "noisy" && r.seed == 11 && r.coord("magnitude") == Some(16.0))
        });
        let m = merged("fig4", &["run.magnitude"], rows, true);
        let md = run(report, &m, &dir);
        assert!(md.contains("## Agreement with the paper"), "{md}");
        assert!(md.contains("missing: `magnitude=99"), "{md}");
        assert!(md.contains("synthetic failure"), "{md}");
        assert!(dir.join("fig4_sr_vs_mag.png").exists());
        assert!(dir.join("fig4.json").exists());
        let md = run_empty(report, "fig4", &dir);
        assert!(md.contains("not drawn"), "{md}");
    }
}
