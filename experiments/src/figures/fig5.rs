//! Figure 5: the best α vs magnitude.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, best_param, denoised_at, finish, header, load_grid, noisy_at, num,
    paired, same, series, table, trend,
};
use crate::plot::Axes;

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig5.toml");

/// Write `fig5.md`, `fig5.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig5", input.scale)?;
    let m = input.merged;
    let mags = axis(&grid, "run.magnitude");
    let alphas = axis(&grid, "denoise.alpha");
    let den = |g: f64, a: f64| denoised_at(m, &[("run.magnitude", g)], a);
    let noisy = |g: f64| noisy_at(m, &[("run.magnitude", g)]);
    let mut md = header(
        "Figure 5: the best α vs magnitude (`tetrad experiment fig5`)",
        &grid,
        m,
    )?;
    md.push_str(
        "\nPaper (§4.2, §4.3): the optimal α varies with magnitude along a smooth, regular, monotonic trend \
         (the direction is given only by its Fig. 5, not in the text); small deviations from the optimum cost \
         little SR, so a look-up table of α by magnitude suffices; α = 1.75 is the overall optimum at \
         magnitude 14.5, 1 kHz.\n\n## SR (%) by magnitude and α\n\n",
    );
    let mut head = vec!["magnitude".to_string(), "modes".into(), "noisy".into()];
    head.extend(alphas.iter().map(|a| format!("α {}", num(*a))));
    let mut sr_rows = Vec::new();
    let mut gain_rows = Vec::new();
    let mut cells_json = Vec::new();
    for &g in &mags {
        let n = Cell::of(&noisy(g));
        let mut r = vec![num(g), n.modes.to_string(), n.sr_pct()];
        let mut q = vec![num(g), n.modes.to_string(), n.gain()];
        cells_json.push(json!({ "magnitude": g, "processor": "noisy", "cell": n }));
        for &a in &alphas {
            let c = Cell::of(&den(g, a));
            r.push(c.sr_pct());
            q.push(c.gain());
            cells_json
                .push(json!({ "magnitude": g, "processor": "denoised", "alpha": a, "cell": c }));
        }
        sr_rows.push(r);
        gain_rows.push(q);
    }
    md.push_str(&table(&head, &sr_rows));
    md.push_str("\n## Modal gain of the loop's measurement by magnitude and α\n\n");
    md.push_str(&table(&head, &gain_rows));
    md.push_str(
        "\n## The best α per magnitude\n\nBest α: the α of the best seed-mean SR on the axis; per-seed best: each seed's own \
         argmax, [min, max] over seeds (the spread). The best is chosen on the same seeds it is scored on, \
         so its SR is slightly optimistic.\n\n",
    );
    let a175 = alphas.iter().copied().find(|a| same(*a, 1.75));
    let mut best_rows = Vec::new();
    let mut best_json = Vec::new();
    let mut best_alphas = Vec::new();
    let mut best_series = Vec::new();
    for &g in &mags {
        let cands: Vec<(f64, Vec<_>)> = alphas.iter().map(|&a| (a, den(g, a))).collect();
        let Some(b) = best_param(&cands) else {
            best_rows.push(vec![
                num(g),
                "–".into(),
                "–".into(),
                "–".into(),
                "–".into(),
                "–".into(),
                "–".into(),
            ]);
            continue;
        };
        let d_best = Stats::of(&paired(&den(g, b.param), &noisy(g), |r| r.sr));
        let d_175 = a175.map(|a| Stats::of(&paired(&den(g, a), &noisy(g), |r| r.sr)));
        let loss_175 = a175.map(|a| Stats::of(&paired(&den(g, b.param), &den(g, a), |r| r.sr)));
        let gain_best = Cell::of(&den(g, b.param)).gain();
        best_rows.push(vec![
            num(g),
            num(b.param),
            if b.per_seed.n > 0 {
                format!("[{}, {}]", num(b.per_seed.min), num(b.per_seed.max))
            } else {
                "–".into()
            },
            format!("{} (gain {gain_best})", b.sr.fmt(100.0, 1)),
            d_best.fmt_signed(100.0, 1),
            d_175.map_or("–".into(), |d| d.fmt_signed(100.0, 1)),
            loss_175.map_or("–".into(), |d| d.fmt_signed(100.0, 1)),
        ]);
        best_alphas.push(b.param);
        best_series.push((g, b.param, b.per_seed.min, b.per_seed.max));
        best_json.push(json!({
            "magnitude": g, "best": b, "delta_sr_best_vs_noisy": d_best,
            "delta_sr_alpha_1_75_vs_noisy": d_175, "sr_best_minus_alpha_1_75": loss_175,
        }));
    }
    md.push_str(&table(
        &[
            "magnitude".into(),
            "best α".into(),
            "per-seed best α".into(),
            "SR at best (%)".into(),
            "ΔSR best − noisy".into(),
            "ΔSR α 1.75 − noisy".into(),
            "SR best − SR α 1.75".into(),
        ],
        &best_rows,
    ));
    md.push_str(&format!(
        "\nTrend of the best α with magnitude: **{}** ({}).\n",
        trend(&best_alphas),
        best_alphas
            .iter()
            .map(|a| num(*a))
            .collect::<Vec<_>>()
            .join(" → ")
    ));
    if let (Some(lo), Some(hi)) = (alphas.first(), alphas.last()) {
        let edge: Vec<String> = best_series
            .iter()
            .filter(|b| same(b.1, *lo) || same(b.1, *hi))
            .map(|b| num(b.0))
            .collect();
        if !edge.is_empty() {
            md.push_str(&format!(
                "At magnitude {} the best α is at an end of the axis: the optimum may lie outside it.\n",
                edge.join(", ")
            ));
        }
    }
    let mut plots = Plots::new(input.out);
    let bs = vec![("best α (seed-mean SR)".to_string(), best_series.clone())];
    plots.lines(
        "fig5_best_alpha.png",
        "the best α vs magnitude (bars: the per-seed best α, min/max)",
        (
            "Fig. 5: best σ scaling factor α vs magnitude, 1 kHz, RON 1 e-",
            "guide-star magnitude",
            "α",
        ),
        &bs,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let by_alpha = series(
        &mags,
        |g| format!("mag {}", num(g)),
        &alphas,
        |g, a| Cell::of(&den(g, a)).sr.point(a, 100.0),
    );
    plots.lines(
        "fig5_sr_vs_alpha.png",
        "denoised SR vs α at each magnitude (seed mean, bars: seed min/max)",
        ("Fig. 5: denoised SR (Maréchal, 2.2 µm) vs α", "α", "SR (%)"),
        &by_alpha,
        Axes::default(),
    );
    let d_alpha = series(
        &mags,
        |g| format!("mag {}", num(g)),
        &alphas,
        |g, a| Stats::of(&paired(&den(g, a), &noisy(g), |r| r.sr)).point(a, 100.0),
    );
    plots.lines(
        "fig5_delta_vs_alpha.png",
        "paired ΔSR (denoised − noisy) vs α at each magnitude (seed mean, bars: seed min/max)",
        (
            "Fig. 5: ΔSR = SR denoised − SR noisy vs α (paired)",
            "α",
            "ΔSR (points)",
        ),
        &d_alpha,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let g_alpha = series(
        &mags,
        |g| format!("mag {}", num(g)),
        &alphas,
        |g, a| Cell::of(&den(g, a)).modal_gain.point(a, 1.0),
    );
    plots.lines(
        "fig5_modal_gain_vs_alpha.png",
        "modal gain of the denoised measurement vs α at each magnitude (seed mean, bars: seed min/max)",
        (
            "Fig. 5: modal gain of the denoised measurement vs α",
            "α",
            "modal gain",
        ),
        &g_alpha,
        Axes::default(),
    );
    let json = json!({
        "magnitudes": mags,
        "alphas": alphas,
        "cells": cells_json,
        "best_alpha": best_json,
        "best_alpha_trend": trend(&best_alphas),
        "paper": { "alpha_optimum_mag_14_5": 1.75, "trend": "smooth, monotonic with magnitude (Fig. 5)" },
    });
    finish(input, &grid, "fig5", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn best_alpha_follows_the_synthetic_optimum() {
        let (_keep, dir) = out_dir("fig5");
        let mut rows = Vec::new();
        for g in [13.0, 14.0, 15.0, 16.0f64] {
            let opt = 1.0 + (g - 13.0) * 0.5; // synthetic optimum rises with magnitude
            for a in [1.0, 1.75, 2.5, 3.25f64] {
                for s in [1u64, 11] {
                    let c = [("run.magnitude", g), ("denoise.alpha", a)];
                    let base = 0.9 - 0.1 * (g - 13.0);
                    rows.push(row("noisy", &c, s, base - 0.05));
                    let sr = base - 0.05 * (a - opt).powi(2) + 0.003 * s as f64;
                    rows.push(row("denoised", &c, s, sr));
                }
            }
        }
        // noisy points on an α axis share their run
        for r in rows.iter_mut().filter(|r| r.processor == "noisy") {
            r.hash = format!("n{}{}", r.coord("magnitude").unwrap(), r.seed);
        }
        rows.retain(|r| !(r.seed == 11 && r.coord("magnitude") == Some(16.0)));
        let m = merged("fig5", &["run.magnitude", "denoise.alpha"], rows, true);
        let md = run(report, &m, &dir);
        assert!(md.contains("**rising"), "{md}");
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("fig5.json")).unwrap()).unwrap();
        let best: Vec<f64> = j["best_alpha"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| b["best"]["param"].as_f64().unwrap())
            .collect();
        assert_eq!(best, vec![1.0, 1.75, 1.75, 2.5]);
        run_empty(report, "fig5", &dir);
    }
}
