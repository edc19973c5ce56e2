//! Figure 14: SR vs modulation under JQ1 seeing with 30 modes, noisy vs denoised at the best α.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, best_param, denoised_at, finish, header, load_grid, noisy_at, num,
    paired, set_value, table,
};
use crate::plot::{Axes, RangePoint};
use crate::sweep::Row;

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig14.toml");

/// Write `fig14.md`, `fig14.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig14", input.scale)?;
    let m = input.merged;
    let mods = axis(&grid, "pyramid.modulation");
    let mags = axis(&grid, "run.magnitude");
    let alphas = axis(&grid, "denoise.alpha");
    let at = |q: f64, g: f64| [("pyramid.modulation", q), ("run.magnitude", g)];
    let noisy = |q: f64, g: f64| noisy_at(m, &at(q, g));
    let den = |q: f64, g: f64, a: f64| denoised_at(m, &at(q, g), a);
    let mut md = header(
        "Figure 14: modulation under JQ1 seeing (`tetrad experiment fig14`)",
        &grid,
        m,
    )?;
    md.push_str(&format!(
        "\nr0 = {} m (JQ1), {} controlled modes.\n\n\
         Paper (§4.6): smaller modulation is better; the optimum is 1 λ/D for the noisy loop and moves to 2 λ/D \
         with the denoiser (optimal α), the denoiser helping most at large modulation; 30 KL modes at magnitude 16 \
         (Table 2: 20).\n",
        set_value(&grid, "atmosphere.r0").map_or("?".into(), num),
        set_value(&grid, "control.modes").map_or("?".into(), num),
    ));
    let mut cells_json = Vec::new();
    let mut opt_rows = Vec::new();
    let mut plots = Plots::new(input.out);
    let mut sr_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    let mut d_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    let mut g_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    for &g in &mags {
        md.push_str(&format!("\n## Magnitude {}\n\n", num(g)));
        let mut head = vec![
            "modulation (λ/D)".to_string(),
            "noisy SR (%)".into(),
            "noisy modal gain".into(),
        ];
        head.extend(
            alphas
                .iter()
                .map(|a| format!("denoised α {} SR (%)", num(*a))),
        );
        head.extend([
            "best α".into(),
            "denoised SR at best (%)".into(),
            "its modal gain".into(),
            "ΔSR best − noisy".into(),
        ]);
        let mut rows = Vec::new();
        let mut best_den: Vec<(f64, Vec<&Row>)> = Vec::new();
        let (mut s_n, mut s_d, mut s_delta, mut s_gn, mut s_gd) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &q in &mods {
            let n = Cell::of(&noisy(q, g));
            let mut r = vec![num(q), n.sr_pct(), n.gain()];
            for &a in &alphas {
                r.push(Cell::of(&den(q, g, a)).sr_pct());
            }
            let cands: Vec<(f64, Vec<&Row>)> = alphas.iter().map(|&a| (a, den(q, g, a))).collect();
            let b = best_param(&cands);
            match &b {
                Some(b) => {
                    let rows_b = den(q, g, b.param);
                    let c = Cell::of(&rows_b);
                    let d = Stats::of(&paired(&rows_b, &noisy(q, g), |r| r.sr));
                    r.extend([
                        format!(
                            "{} [{}, {}]",
                            num(b.param),
                            num(b.per_seed.min),
                            num(b.per_seed.max)
                        ),
                        c.sr_pct(),
                        c.gain(),
                        d.fmt_signed(100.0, 1),
                    ]);
                    s_d.extend(c.sr.point(q, 100.0));
                    s_gd.extend(c.modal_gain.point(q, 1.0));
                    s_delta.extend(d.point(q, 100.0));
                    best_den.push((q, rows_b));
                    cells_json.push(json!({ "magnitude": g, "modulation": q, "noisy": n, "best": b, "denoised_at_best": c, "delta_sr": d,
                        "denoised": alphas.iter().map(|&a| json!({ "alpha": a, "cell": Cell::of(&den(q, g, a)) })).collect::<Vec<_>>() }));
                }
                None => {
                    r.extend(["–".into(), "–".into(), "–".into(), "–".into()]);
                    cells_json.push(json!({ "magnitude": g, "modulation": q, "noisy": n }));
                }
            }
            s_n.extend(n.sr.point(q, 100.0));
            s_gn.extend(n.modal_gain.point(q, 1.0));
            rows.push(r);
        }
        md.push_str(&table(&head, &rows));
        let noisy_c: Vec<(f64, Vec<&Row>)> = mods.iter().map(|&q| (q, noisy(q, g))).collect();
        let on = best_param(&noisy_c);
        let od = best_param(&best_den);
        let show = |b: &Option<super::common::Best>| {
            b.as_ref().map_or("–".to_string(), |b| {
                format!(
                    "{} λ/D (per seed [{}, {}]; SR {})",
                    num(b.param),
                    num(b.per_seed.min),
                    num(b.per_seed.max),
                    b.sr.fmt(100.0, 1)
                )
            })
        };
        opt_rows.push(vec![
            num(g),
            show(&on),
            show(&od),
            "1 → 2 (magnitude 16)".into(),
        ]);
        sr_series.push((format!("mag {} noisy", num(g)), s_n));
        sr_series.push((format!("mag {} denoised (best α)", num(g)), s_d));
        d_series.push((format!("mag {}", num(g)), s_delta));
        g_series.push((format!("mag {} noisy", num(g)), s_gn));
        g_series.push((format!("mag {} denoised (best α)", num(g)), s_gd));
    }
    md.push_str(
        "\n## The optimum modulation\n\nThe modulation of the best seed-mean SR (denoised: at the best α of each modulation), \
         with [min, max] of each seed's own optimum. The best α is chosen on the same seeds it is scored on.\n\n",
    );
    md.push_str(&table(
        &[
            "magnitude".into(),
            "noisy optimum".into(),
            "denoised optimum".into(),
            "paper".into(),
        ],
        &opt_rows,
    ));
    plots.lines(
        "fig14_sr_vs_modulation.png",
        "SR vs modulation, noisy and denoised at the best α (seed mean, bars: seed min/max)",
        (
            "Fig. 14 (left): SR (Maréchal, 2.2 µm) vs modulation, JQ1, 30 modes",
            "modulation radius (λ/D)",
            "SR (%)",
        ),
        &sr_series,
        Axes::default(),
    );
    plots.lines(
        "fig14_delta_sr.png",
        "paired ΔSR (denoised at the best α − noisy) vs modulation (seed mean, bars: seed min/max)",
        (
            "Fig. 14 (right): ΔSR = SR denoised (best α) − SR noisy (paired)",
            "modulation radius (λ/D)",
            "ΔSR (points)",
        ),
        &d_series,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    plots.lines(
        "fig14_modal_gain.png",
        "modal gain of the measurement vs modulation (seed mean, bars: seed min/max)",
        (
            "Fig. 14: modal gain of the measurement (Σ m·e / Σ e²) vs modulation",
            "modulation radius (λ/D)",
            "modal gain",
        ),
        &g_series,
        Axes::default(),
    );
    let json = json!({
        "modulations": mods,
        "magnitudes": mags,
        "alphas": alphas,
        "cells": cells_json,
        "paper": { "optimum_modulation_noisy": 1.0, "optimum_modulation_denoised": 2.0, "modes": 30, "magnitude": 16.0 },
    });
    finish(input, &grid, "fig14", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn optimum_modulation_and_partial_grids() {
        let (_keep, dir) = out_dir("fig14");
        let mut rows = Vec::new();
        for q in [1.0, 2.0, 3.0, 4.0f64] {
            for a in [1.0, 1.75, 2.5f64] {
                for s in [1u64, 11] {
                    let c = [
                        ("pyramid.modulation", q),
                        ("run.magnitude", 16.0),
                        ("denoise.alpha", a),
                    ];
                    let mut n = row(
                        "noisy",
                        &c,
                        s,
                        0.5 - 0.05 * (q - 1.0) + 0.01 * s as f64 / 11.0,
                    );
                    n.hash = format!("n{q}{s}");
                    rows.push(n);
                    let d = 0.6 - 0.03 * (q - 2.0).powi(2) - 0.02 * (a - 1.75).abs();
                    rows.push(row("denoised", &c, s, d));
                }
            }
        }
        rows.pop();
        let m = merged(
            "fig14",
            &["pyramid.modulation", "run.magnitude", "denoise.alpha"],
            rows,
            true,
        );
        let md = run(report, &m, &dir);
        assert!(md.contains("| 16 | 1 λ/D"), "{md}");
        assert!(md.contains("| 2 λ/D"), "{md}");
        run_empty(report, "fig14", &dir);
    }
}
