//! Paper §4.7: the number of controlled KL modes, noisy vs denoised (α 1.75).

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, axis, best_param, finish, header, load_grid, num, paired, same, select,
    table,
};
use crate::plot::{Axes, RangePoint};

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/modes.toml");

/// Write `modes.md`, `modes.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "modes", input.scale)?;
    let m = input.merged;
    let mags = axis(&grid, "run.magnitude");
    let modes = axis(&grid, "control.modes");
    let rows_of =
        |p: &str, g: f64, k: f64| select(m, Some(p), &[("run.magnitude", g), ("control.modes", k)]);
    let mut md = header(
        "Controlled KL modes with and without denoising (`tetrad experiment modes`)",
        &grid,
        m,
    )?;
    md.push_str(
        "\nPaper (§4.3, §4.7): with the denoiser the number of controlled modes could be raised by about 25 %; \
         at magnitude 14.5, from 125 (noisy) to around 150 (denoised). (Its Table 2 lists 100 modes at 14.5, 1 kHz.) \
         §4.6: 30 modes are stable at magnitude 16 with the denoiser under JQ1, against 20 in Table 2.\n",
    );
    let table2 = |g: f64| {
        input
            .measured
            .table2_modes
            .iter()
            .find(|(x, _)| same(*x, g))
            .map(|&(_, k)| k)
    };
    let mut cells_json = Vec::new();
    let mut summary = Vec::new();
    let mut best_json = Vec::new();
    let mut plots = Plots::new(input.out);
    for &g in &mags {
        md.push_str(&format!("\n## Magnitude {}\n\n", num(g)));
        let mut rows = Vec::new();
        for &k in &modes {
            let (n, d) = (
                Cell::of(&rows_of("noisy", g, k)),
                Cell::of(&rows_of("denoised", g, k)),
            );
            let dd = Stats::of(&paired(
                &rows_of("denoised", g, k),
                &rows_of("noisy", g, k),
                |r| r.sr,
            ));
            rows.push(vec![
                num(k),
                n.sr_pct(),
                n.gain(),
                d.sr_pct(),
                d.gain(),
                dd.fmt_signed(100.0, 1),
            ]);
            cells_json.push(
                json!({ "magnitude": g, "modes": k, "noisy": n, "denoised": d, "delta_sr": dd }),
            );
        }
        md.push_str(&table(
            &[
                "modes".into(),
                "noisy SR (%)".into(),
                "noisy modal gain".into(),
                "denoised SR (%)".into(),
                "denoised modal gain".into(),
                "ΔSR (points)".into(),
            ],
            &rows,
        ));
        let best = |p: &str| {
            let cands: Vec<(f64, Vec<_>)> = modes.iter().map(|&k| (k, rows_of(p, g, k))).collect();
            best_param(&cands)
        };
        let (bn, bd) = (best("noisy"), best("denoised"));
        let show = |b: &Option<super::common::Best>, p: &str| {
            b.as_ref().map_or(("–".to_string(), "–".to_string()), |b| {
                (
                    format!(
                        "{} [{}, {}]",
                        num(b.param),
                        num(b.per_seed.min),
                        num(b.per_seed.max)
                    ),
                    format!(
                        "{} (gain {})",
                        b.sr.fmt(100.0, 1),
                        Cell::of(&rows_of(p, g, b.param)).gain()
                    ),
                )
            })
        };
        let (n_at, n_sr) = show(&bn, "noisy");
        let (d_at, d_sr) = show(&bd, "denoised");
        let d_best = match (&bn, &bd) {
            (Some(a), Some(b)) => Stats::of(&paired(
                &rows_of("denoised", g, b.param),
                &rows_of("noisy", g, a.param),
                |r| r.sr,
            ))
            .fmt_signed(100.0, 1),
            _ => "–".into(),
        };
        summary.push(vec![
            num(g),
            table2(g).map_or("–".into(), |k| k.to_string()),
            n_at,
            n_sr,
            d_at,
            d_sr,
            d_best,
            if same(g, 14.5) {
                "125 → ~150".into()
            } else if same(g, 16.0) {
                "20 → 30 (JQ1, Fig. 14)".into()
            } else {
                String::new()
            },
        ]);
        best_json.push(
            json!({ "magnitude": g, "table2_modes": table2(g), "noisy": bn, "denoised": bd }),
        );
        let series: Vec<(String, Vec<RangePoint>)> = ["noisy", "denoised"]
            .iter()
            .map(|p| {
                (
                    p.to_string(),
                    modes
                        .iter()
                        .filter_map(|&k| Cell::of(&rows_of(p, g, k)).sr.point(k, 100.0))
                        .collect(),
                )
            })
            .collect();
        let file = format!("modes_sr_mag{}.png", num(g).replace('.', "_"));
        plots.lines(
            &file,
            &format!(
                "SR vs controlled modes at magnitude {} (seed mean, bars: seed min/max)",
                num(g)
            ),
            (
                &format!(
                    "SR (Maréchal, 2.2 µm) vs controlled KL modes, magnitude {}",
                    num(g)
                ),
                "controlled KL modes",
                "SR (%)",
            ),
            &series,
            Axes::default(),
        );
    }
    md.push_str(
        "\n## The best number of modes\n\nBest: the mode count of the best seed-mean SR on the axis, with [min, max] of each \
         seed's own best (chosen on the same seeds it is scored on: slightly optimistic); ΔSR: the denoised loop at its \
         best against the noisy loop at its best, paired per seed.\n\n",
    );
    md.push_str(&table(
        &[
            "magnitude".into(),
            "Table 2".into(),
            "noisy best".into(),
            "noisy SR at best (%)".into(),
            "denoised best".into(),
            "denoised SR at best (%)".into(),
            "ΔSR best vs best".into(),
            "paper".into(),
        ],
        &summary,
    ));
    let gain_series: Vec<(String, Vec<RangePoint>)> = mags
        .iter()
        .flat_map(|&g| ["noisy", "denoised"].into_iter().map(move |p| (g, p)))
        .map(|(g, p)| {
            (
                format!("mag {} {p}", num(g)),
                modes
                    .iter()
                    .filter_map(|&k| Cell::of(&rows_of(p, g, k)).modal_gain.point(k, 1.0))
                    .collect(),
            )
        })
        .collect();
    plots.lines(
        "modes_modal_gain.png",
        "modal gain of the measurement vs controlled modes (seed mean, bars: seed min/max)",
        (
            "Modal gain of the measurement (Σ m·e / Σ e²) vs controlled modes",
            "controlled KL modes",
            "modal gain",
        ),
        &gain_series,
        Axes::default(),
    );
    let json = json!({
        "magnitudes": mags,
        "modes": modes,
        "cells": cells_json,
        "best": best_json,
        "paper": { "mag_14_5_noisy": 125, "mag_14_5_denoised": 150 },
    });
    finish(input, &grid, "modes", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::Measurements;
    use super::super::common::testing::{merged, out_dir, row, run_empty, run_measured};
    use super::*;

    #[test]
    fn best_modes_and_partial_grids() {
        let (_keep, dir) = out_dir("modes");
        let mut rows = Vec::new();
        for g in [14.5, 16.0f64] {
            for k in [20.0, 40.0, 70.0, 100.0, 150.0, 200.0f64] {
                for s in [1u64, 11] {
                    let c = [("run.magnitude", g), ("control.modes", k)];
                    let best_n = if g < 15.0 { 100.0 } else { 40.0 };
                    let sr = |b: f64| {
                        0.7 - 0.1 * (g - 14.5) - 0.2 * ((k / b).ln()).powi(2) + 0.001 * s as f64
                    };
                    rows.push(row("noisy", &c, s, sr(best_n)));
                    rows.push(row("denoised", &c, s, sr(best_n * 1.5)));
                }
            }
        }
        rows.pop();
        let m = merged("modes", &["run.magnitude", "control.modes"], rows, true);
        // the report shows the Table 2 it is given (none: "–")
        let table2 = Measurements {
            table2_modes: vec![(14.5, 100), (16.0, 20)],
            ..Measurements::default()
        };
        let md = run_measured(report, &m, &dir, &table2);
        assert!(md.contains("| 14.5 | 100 | 100 [100, 100]"), "{md}");
        assert!(md.contains("| 16 | 20 |"), "{md}");
        let without = run_measured(report, &m, &dir, &Measurements::default());
        assert!(without.contains("| 14.5 | – | 100 [100, 100]"), "{without}");
        assert!(md.contains("| 150 [150, 150]"), "{md}");
        run_empty(report, "modes", &dir);
    }
}
