//! Figures 11 and 12: read-out noise × magnitude × α, noisy vs denoised.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, best_param, denoised_at, finish, header, load_grid, noisy_at, num,
    paired, paired_ratio, same, table,
};
use super::draw::{HeatPanel, HeatScale, heatmaps};
use crate::plot::{Axes, RangePoint};
use crate::sweep::Row;

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig11_12.toml");

/// Below this noisy SR the ratio SR_den / SR_noisy is not formed (a diverged or lost loop).
const RATIO_FLOOR: f64 = 0.01;

/// Write `fig11-12.md`, `fig11-12.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig11_12", input.scale)?;
    let m = input.merged;
    let rons = axis(&grid, "detector.ron");
    let mags = axis(&grid, "run.magnitude");
    let alphas = axis(&grid, "denoise.alpha");
    let at = |e: f64, g: f64| [("detector.ron", e), ("run.magnitude", g)];
    let noisy = |e: f64, g: f64| noisy_at(m, &at(e, g));
    let den = |e: f64, g: f64, a: f64| denoised_at(m, &at(e, g), a);
    let delta = |e: f64, g: f64, a: f64| Stats::of(&paired(&den(e, g, a), &noisy(e, g), |r| r.sr));
    let ratio = |e: f64, g: f64, a: f64| {
        Stats::of(&paired_ratio(
            &den(e, g, a),
            &noisy(e, g),
            |r| r.sr,
            RATIO_FLOOR,
        ))
    };
    let a175 = alphas.iter().copied().find(|a| same(*a, 1.75));
    let mut md = header(
        "Figures 11 and 12: read-out noise, noisy vs denoised (`tetrad experiment fig11-12`)",
        &grid,
        m,
    )?;
    md.push_str(
        "\nPaper (§4.5): for RON 1 and 3 e- the denoiser clearly improves SR, for RON 0.1 e- only marginally (CCD \
         model, no EMCCD excess noise). Fig. 12: SR_den / SR_noisy over magnitude × α at 1 kHz shows a ridge of the \
         optimal α that follows a smooth trend with magnitude; for RON 3 e- only magnitudes ≤ 15 are shown.\n",
    );
    let mut cells_json = Vec::new();
    let mut sr_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    let mut d_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    let mut best_json = Vec::new();
    for &e in &rons {
        md.push_str(&format!(
            "\n## RON {} e-: SR by magnitude (Fig. 11)\n\n",
            num(e)
        ));
        let mut rows = Vec::new();
        let (mut s_n, mut s_d, mut s_dd) = (Vec::new(), Vec::new(), Vec::new());
        for &g in &mags {
            let n = Cell::of(&noisy(e, g));
            let c175 = a175.map(|a| Cell::of(&den(e, g, a)));
            let cands: Vec<(f64, Vec<&Row>)> = alphas.iter().map(|&a| (a, den(e, g, a))).collect();
            let b = best_param(&cands);
            let mut r = vec![num(g), n.modes.to_string(), n.sr_pct(), n.gain()];
            match &c175 {
                Some(c) => {
                    r.push(c.sr_pct());
                    r.push(c.gain());
                    r.push(delta(e, g, 1.75).fmt_signed(100.0, 1));
                }
                None => r.extend(["–".into(), "–".into(), "–".into()]),
            }
            match &b {
                Some(b) => {
                    let c = Cell::of(&den(e, g, b.param));
                    let d = delta(e, g, b.param);
                    r.push(format!(
                        "{} [{}, {}]",
                        num(b.param),
                        num(b.per_seed.min),
                        num(b.per_seed.max)
                    ));
                    r.push(c.sr_pct());
                    r.push(c.gain());
                    r.push(d.fmt_signed(100.0, 1));
                    s_d.extend(c.sr.point(g, 100.0));
                    s_dd.extend(d.point(g, 100.0));
                }
                None => r.extend(["–".into(), "–".into(), "–".into(), "–".into()]),
            }
            s_n.extend(n.sr.point(g, 100.0));
            rows.push(r);
            best_json.push(json!({ "ron": e, "magnitude": g, "best": b, "noisy": n }));
            for &a in &alphas {
                cells_json.push(json!({ "ron": e, "magnitude": g, "alpha": a, "denoised": Cell::of(&den(e, g, a)),
                    "delta_sr": delta(e, g, a), "ratio_sr": ratio(e, g, a) }));
            }
        }
        md.push_str(&table(
            &[
                "magnitude".into(),
                "modes".into(),
                "noisy SR (%)".into(),
                "noisy modal gain".into(),
                "α 1.75 SR (%)".into(),
                "α 1.75 modal gain".into(),
                "ΔSR α 1.75".into(),
                "best α".into(),
                "best-α SR (%)".into(),
                "best-α modal gain".into(),
                "ΔSR best α".into(),
            ],
            &rows,
        ));
        md.push_str(&format!(
            "\n### RON {} e-: ΔSR (points) and SR_den / SR_noisy over magnitude × α (Fig. 12)\n\n",
            num(e)
        ));
        let mut head = vec!["α \\ magnitude".to_string()];
        head.extend(mags.iter().map(|g| num(*g)));
        let rows: Vec<Vec<String>> = alphas
            .iter()
            .map(|&a| {
                let mut r = vec![num(a)];
                for &g in &mags {
                    let (d, q) = (delta(e, g, a), ratio(e, g, a));
                    r.push(match (d.get(), q.get()) {
                        (Some(d), Some(q)) => format!("{:+.1} (×{q:.2})", 100.0 * d),
                        (Some(d), None) => {
                            format!("{:+.1} (noisy SR < {} %)", 100.0 * d, 100.0 * RATIO_FLOOR)
                        }
                        _ => "–".into(),
                    });
                }
                r
            })
            .collect();
        md.push_str(&table(&head, &rows));
        sr_series.push((format!("RON {} noisy", num(e)), s_n));
        sr_series.push((format!("RON {} denoised (best α)", num(e)), s_d));
        d_series.push((format!("RON {}", num(e)), s_dd));
    }
    md.push_str(
        "\nThe best α is chosen per magnitude on the same seeds it is scored on (slightly optimistic); the maps show \
         seed means, the tables [min, max] over seeds. Ratios are the seed mean of the paired per-seed ratios.\n",
    );
    let mut plots = Plots::new(input.out);
    plots.lines(
        "fig11_sr_vs_mag.png",
        "SR vs magnitude for each RON, noisy and denoised at the best α (seed mean, bars: seed min/max)",
        (
            "Fig. 11: SR (Maréchal, 2.2 µm) vs magnitude and read-out noise",
            "guide-star magnitude",
            "SR (%)",
        ),
        &sr_series,
        Axes::default(),
    );
    plots.lines(
        "fig11_delta_sr.png",
        "paired ΔSR (denoised at the best α − noisy) vs magnitude for each RON (seed mean, bars: seed min/max)",
        (
            "Fig. 11: ΔSR = SR denoised (best α) − SR noisy (paired)",
            "guide-star magnitude",
            "ΔSR (points)",
        ),
        &d_series,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let panels = |f: &dyn Fn(f64, f64, f64) -> Option<f64>| -> Vec<HeatPanel> {
        rons.iter()
            .map(|&e| HeatPanel {
                title: format!("RON {} e-", num(e)),
                xs: mags.iter().map(|g| num(*g)).collect(),
                ys: alphas.iter().map(|a| num(*a)).collect(),
                z: alphas
                    .iter()
                    .map(|&a| mags.iter().map(|&g| f(e, g, a)).collect())
                    .collect(),
            })
            .collect()
    };
    let dp = panels(&|e, g, a| delta(e, g, a).get().map(|d| 100.0 * d));
    plots.draw(
        "fig12_delta_map.png",
        "map of the paired ΔSR (points, seed mean) over magnitude × α, one panel per RON",
        |p| {
            heatmaps(
                p,
                "Fig. 12: ΔSR (points)",
                ("guide-star magnitude", "α"),
                &dp,
                HeatScale {
                    centre: Some(0.0),
                    prec: 1,
                    log: false,
                },
            )
        },
    );
    let rp = panels(&|e, g, a| ratio(e, g, a).get());
    plots.draw(
        "fig12_ratio_map.png",
        "map of SR_den / SR_noisy (seed mean of paired ratios; log colour scale; grey: no ratio, the noisy SR below 1 % or no data) over magnitude × α, one panel per RON",
        |p| heatmaps(
                p,
                "Fig. 12: SR_den / SR_noisy",
                ("guide-star magnitude", "α"),
                &rp,
                HeatScale {
                    centre: Some(1.0),
                    prec: 2,
                    log: true,
                },
            ),
    );
    let json = json!({
        "rons": rons,
        "magnitudes": mags,
        "alphas": alphas,
        "ratio_floor": RATIO_FLOOR,
        "cells": cells_json,
        "best_alpha": best_json,
    });
    finish(input, &grid, "fig11-12", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn maps_and_partial_grids() {
        let (_keep, dir) = out_dir("fig11-12");
        let mut rows = Vec::new();
        for e in [0.1, 1.0, 3.0f64] {
            for g in [14.0, 16.0f64] {
                for a in [1.0, 1.75, 2.5f64] {
                    for s in [1u64, 11] {
                        let c = [
                            ("detector.ron", e),
                            ("run.magnitude", g),
                            ("denoise.alpha", a),
                        ];
                        let base = (0.8 - 0.15 * (g - 14.0) * (1.0 + e / 3.0)).max(0.0);
                        let mut n = row("noisy", &c, s, base);
                        n.hash = format!("n{e}{g}{s}");
                        rows.push(n);
                        let d = base
                            + 0.02 * e * (1.0 - (a - 1.0 - (g - 14.0) / 2.0).powi(2))
                            + 0.001 * s as f64;
                        rows.push(row("denoised", &c, s, d.max(0.0)));
                    }
                }
            }
        }
        rows.retain(|r| {
            !(r.seed == 1 && r.coord("ron") == Some(3.0) && r.coord("magnitude") == Some(16.0))
        });
        let m = merged(
            "fig11-12",
            &["detector.ron", "run.magnitude", "denoise.alpha"],
            rows,
            true,
        );
        let md = run(report, &m, &dir);
        assert!(md.contains("RON 3 e-"), "{md}");
        assert!(dir.join("fig12_delta_map.png").exists(), "{md}");
        assert!(dir.join("fig12_ratio_map.png").exists(), "{md}");
        run_empty(report, "fig11-12", &dir);
    }
}
