//! Figures 6–8: residual variance per KL mode at magnitude 14.5 (turbulence, noisy, denoised),
//! the ratio noisy/denoised per mode vs α, and the per-mode best α.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, argmax, axis, finish, header, load_grid, num, same, select, select_unique,
    set_value, table,
};
use crate::plot::{Axes, RangePoint};
use crate::sweep::Row;

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig6_8.toml");

/// m² → nm².
const NM2: f64 = 1e18;

/// Per-mode statistics over rows (seeds) of `f(row, mode)`; `n` modes.
fn per_mode(rows: &[&Row], n: usize, f: &dyn Fn(&Row, usize) -> Option<f64>) -> Vec<Stats> {
    (0..n)
        .map(|k| Stats::of(&rows.iter().filter_map(|r| f(r, k)).collect::<Vec<_>>()))
        .collect()
}

fn var(r: &Row, k: usize) -> Option<f64> {
    r.kl_variance
        .as_ref()
        .and_then(|v| v.get(k))
        .map(|x| x * NM2)
}

/// Per-mode ratio `a/b` of the variances, paired per seed.
fn ratio_modes(a: &[&Row], b: &[&Row], n: usize) -> Vec<Stats> {
    (0..n)
        .map(|k| {
            let v: Vec<f64> = a
                .iter()
                .filter_map(|x| {
                    let y = b.iter().find(|y| y.seed == x.seed)?;
                    let (p, q) = (var(x, k)?, var(y, k)?);
                    (q > 0.0).then_some(p / q)
                })
                .collect();
            Stats::of(&v)
        })
        .collect()
}

/// Per-seed sums of the variance over modes `lo..hi` (0-based, clipped).
fn band_sum(rows: &[&Row], lo: usize, hi: usize) -> Stats {
    Stats::of(
        &rows
            .iter()
            .filter_map(|r| {
                let v = r.kl_variance.as_ref()?;
                let hi = hi.min(v.len());
                (lo < hi).then(|| v[lo..hi].iter().sum::<f64>() * NM2)
            })
            .collect::<Vec<_>>(),
    )
}

/// Write `fig6-8.md`, `fig6-8.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig6_8", input.scale)?;
    let m = input.merged;
    let alphas = axis(&grid, "denoise.alpha");
    let mag = set_value(&grid, "run.magnitude").unwrap_or(f64::NAN);
    let turb = select_unique(m, Some("turbulence"), &[]);
    let noisy = select_unique(m, Some("noisy"), &[]);
    let den = |a: f64| select(m, Some("denoised"), &[("denoise.alpha", a)]);
    let n_modes = m
        .rows
        .iter()
        .filter_map(|r| r.kl_variance.as_ref().map(Vec::len))
        .max()
        .unwrap_or(0);
    let controlled = noisy
        .first()
        .or(turb.first())
        .map_or(0, |r| r.modes)
        .min(n_modes);
    let a_ref = alphas
        .iter()
        .copied()
        .find(|a| same(*a, 1.75))
        .or(alphas.first().copied());
    let mut md = header(
        "Figures 6–8: residual variance per KL mode (`tetrad experiment fig6-8`)",
        &grid,
        m,
    )?;
    md.push_str(&format!(
        "\nMagnitude {}; {} modes of the basis recorded (mode 1 = the first KL mode after piston), {} of them \
         controlled (Table 2). Turbulence: the noisy loop at loop gain 0 (the loop accepts gain 0: the DM stays \
         flat, so the residual is the open-loop phase; its variance about the run's own time mean, like the others, \
         which for the slowest low-order modes is below the ensemble variance). Variances in nm² \
         (the seed mean unless said otherwise).\n\n\
         Paper (§4.3): denoising lowers the variance of the high-order modes and of tip-tilt; a few mid-order modes \
         (KL 4–40) get worse. With α = 1.75 (the overall optimum at this magnitude) most modes have a ratio \
         σ²_noisy/σ²_den > 1 (Fig. 7); with α chosen per mode nearly all modes exceed 1, only KL 18 and KL 38 \
         at ≈ 0.95 (Fig. 8).\n",
        num(mag),
        n_modes,
        controlled
    ));
    md.push_str("\n## SR and modal gain\n\n");
    let mut rows = Vec::new();
    let mut sum_rows = vec![
        ("turbulence".to_string(), turb.clone()),
        ("noisy".to_string(), noisy.clone()),
    ];
    for (name, rs) in [("turbulence (gain 0)", &turb), ("noisy", &noisy)] {
        let c = Cell::of(rs);
        rows.push(vec![
            name.to_string(),
            c.sr_pct(),
            c.residual_nm.fmt(1.0, 1),
            c.gain(),
        ]);
    }
    for &a in &alphas {
        let rs = den(a);
        let c = Cell::of(&rs);
        rows.push(vec![
            format!("denoised α {}", num(a)),
            c.sr_pct(),
            c.residual_nm.fmt(1.0, 1),
            c.gain(),
        ]);
        sum_rows.push((format!("denoised α {}", num(a)), rs));
    }
    md.push_str(&table(
        &[
            "processor".into(),
            "SR (%)".into(),
            "residual (nm)".into(),
            "modal gain".into(),
        ],
        &rows,
    ));
    // variance by band
    md.push_str(
        "\n## Residual variance by mode band (nm², per-seed sums: mean [min, max]) (Fig. 6)\n\n",
    );
    let mut bands = vec![(0usize, 2usize), (2, 10), (10, 40)];
    if controlled > 40 {
        bands.push((40, controlled));
    }
    if n_modes > controlled.max(40) {
        bands.push((controlled.max(40), n_modes));
    }
    let mut head = vec!["processor".to_string()];
    head.extend(
        bands
            .iter()
            .map(|(lo, hi)| format!("modes {}–{}", lo + 1, hi)),
    );
    head.push("all".into());
    let rows: Vec<Vec<String>> = sum_rows
        .iter()
        .map(|(name, rs)| {
            let mut r = vec![name.clone()];
            r.extend(
                bands
                    .iter()
                    .map(|&(lo, hi)| band_sum(rs, lo, hi).fmt(1.0, 0)),
            );
            r.push(band_sum(rs, 0, n_modes).fmt(1.0, 0));
            r
        })
        .collect();
    md.push_str(&table(&head, &rows));
    let tc = Cell::of(&turb);
    if let (Some(rms), Some(sum)) = (tc.residual_nm.get(), band_sum(&turb, 0, n_modes).get()) {
        md.push_str(&format!(
            "\nThe turbulence run's residual RMS is {rms:.0} nm ({:.0} nm² about zero, incl. what the basis does not \
             span); its per-mode variances about the time mean sum to {sum:.0} nm²: the slow low-order modes lose \
             part of their variance to the time mean over a run this short.\n",
            rms * rms
        ));
    }
    let mut json_modes = serde_json::Map::new();
    let v_turb = per_mode(&turb, n_modes, &var);
    let v_noisy = per_mode(&noisy, n_modes, &var);
    json_modes.insert("turbulence".into(), json!(v_turb));
    json_modes.insert("noisy".into(), json!(v_noisy));
    let mut ratios: Vec<(f64, Vec<Stats>)> = Vec::new();
    for &a in &alphas {
        json_modes.insert(
            format!("denoised_alpha_{}", num(a)),
            json!(per_mode(&den(a), n_modes, &var)),
        );
        ratios.push((a, ratio_modes(&noisy, &den(a), n_modes)));
    }
    let hi40 = 40.min(n_modes);
    if let Some(a) = a_ref {
        let v_den = per_mode(&den(a), n_modes, &var);
        let worse: Vec<usize> = (3..hi40)
            .filter(|&k| matches!((v_den[k].get(), v_noisy[k].get()), (Some(d), Some(n)) if d > n))
            .map(|k| k + 1)
            .collect();
        md.push_str(&format!(
            "\nWith α {}: modes 4–{hi40} whose denoised variance exceeds the noisy one (seed means): {} of {}{}.\n",
            num(a),
            worse.len(),
            hi40.saturating_sub(3),
            if worse.is_empty() {
                String::new()
            } else {
                format!(" (KL {})", worse.iter().map(|k| k.to_string()).collect::<Vec<_>>().join(", "))
            }
        ));
    }
    // Fig. 7: ratio statistics by α over the controlled modes
    md.push_str(&format!(
        "\n## Ratio σ²_noisy / σ²_den per mode vs α, over the {controlled} controlled modes (Fig. 7)\n\n\
         Per mode the seed mean of the paired per-seed ratios; > 1: the denoiser lowers that mode's variance.\n\n"
    ));
    let mut rows = Vec::new();
    let mut ratio_json = Vec::new();
    for (a, r) in &ratios {
        let v: Vec<f64> = r[..controlled].iter().filter_map(Stats::get).collect();
        let above = v.iter().filter(|x| **x > 1.0).count();
        let mut sorted = v.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied();
        let geo =
            (!v.is_empty()).then(|| (v.iter().map(|x| x.ln()).sum::<f64>() / v.len() as f64).exp());
        let sums = {
            let dn = band_sum(&den(*a), 0, controlled).get();
            let nn = band_sum(&noisy, 0, controlled).get();
            match (nn, dn) {
                (Some(n), Some(d)) if d > 0.0 => Some(n / d),
                _ => None,
            }
        };
        let c = Cell::of(&den(*a));
        rows.push(vec![
            num(*a),
            c.sr_pct(),
            c.gain(),
            if v.is_empty() {
                "–".into()
            } else {
                format!("{above} of {}", v.len())
            },
            median.map_or("–".into(), |x| format!("{x:.3}")),
            geo.map_or("–".into(), |x| format!("{x:.3}")),
            sums.map_or("–".into(), |x| format!("{x:.3}")),
        ]);
        ratio_json.push(
            json!({ "alpha": a, "modes_above_1": above, "modes": v.len(), "median": median,
            "geometric_mean": geo, "ratio_of_sums": sums, "per_mode": r }),
        );
    }
    md.push_str(&table(
        &[
            "α".into(),
            "SR (%)".into(),
            "modal gain".into(),
            "modes with ratio > 1".into(),
            "median ratio".into(),
            "geometric mean".into(),
            "Σσ²_noisy / Σσ²_den".into(),
        ],
        &rows,
    ));
    // Fig. 8: the per-mode best α
    let best: Vec<Option<(f64, Stats)>> = (0..controlled)
        .map(|k| {
            let c: Vec<(usize, f64)> = ratios
                .iter()
                .enumerate()
                .filter_map(|(i, (_, r))| r[k].get().map(|x| (i, x)))
                .collect();
            argmax(&c).map(|(i, _)| (ratios[i].0, ratios[i].1[k]))
        })
        .collect();
    let below: Vec<(usize, f64, f64)> = best
        .iter()
        .enumerate()
        .filter_map(|(k, b)| b.and_then(|(a, s)| (s.mean < 1.0).then_some((k + 1, a, s.mean))))
        .collect();
    let got = best.iter().flatten().count();
    md.push_str(&format!(
        "\n## Per-mode best α and its ratio (Fig. 8)\n\nPer controlled mode, the α of the largest seed-mean ratio. \
         {} of {got} modes stay below 1 at their best α{}.\n",
        below.len(),
        if below.is_empty() {
            String::new()
        } else {
            format!(
                ": {}",
                below
                    .iter()
                    .map(|(k, a, r)| format!("KL {k} ({r:.3} at α {})", num(*a)))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    ));
    if let Some(min) = best
        .iter()
        .enumerate()
        .filter_map(|(k, b)| b.map(|(a, s)| (k + 1, a, s.mean)))
        .min_by(|x, y| x.2.total_cmp(&y.2))
    {
        md.push_str(&format!(
            "Smallest best ratio: KL {} ({:.3} at α {}). Paper: only KL 18 and 38 below 1, at ≈ 0.95.\n",
            min.0,
            min.2,
            num(min.1)
        ));
    }
    let mut hist = Vec::new();
    for &a in &alphas {
        let n = best.iter().flatten().filter(|(b, _)| same(*b, a)).count();
        hist.push(vec![num(a), n.to_string()]);
    }
    md.push_str("\nHow often each α is the per-mode best:\n\n");
    md.push_str(&table(&["α".into(), "modes".into()], &hist));
    // plots
    let mut plots = Plots::new(input.out);
    let bars_every = |k: usize| k % 10 == 4;
    let series_of = |v: &[Stats], upto: usize, bars: bool| -> Vec<RangePoint> {
        v.iter()
            .take(upto)
            .enumerate()
            .filter_map(|(k, s)| {
                s.point((k + 1) as f64, 1.0).map(|p| {
                    if bars && bars_every(k) {
                        p
                    } else {
                        (p.0, p.1, p.1, p.1)
                    }
                })
            })
            .collect()
    };
    let mut var_series = vec![
        (
            "turbulence (gain 0)".to_string(),
            series_of(&v_turb, n_modes, true),
        ),
        ("noisy".to_string(), series_of(&v_noisy, n_modes, true)),
    ];
    if let Some(a) = a_ref {
        let v = per_mode(&den(a), n_modes, &var);
        var_series.push((
            format!("denoised α {}", num(a)),
            series_of(&v, n_modes, true),
        ));
        let diff: Vec<Stats> = (0..n_modes)
            .map(|k| {
                Stats::of(
                    &noisy
                        .iter()
                        .filter_map(|x| {
                            let d = den(a);
                            let y = d.iter().find(|y| y.seed == x.seed)?;
                            Some(var(x, k)? - var(y, k)?)
                        })
                        .collect::<Vec<_>>(),
                )
            })
            .collect();
        let ds = vec![(
            format!("noisy − denoised α {}", num(a)),
            series_of(&diff, controlled, true),
        )];
        plots.lines(
            "fig6_variance_difference.png",
            "paired difference of the variance, noisy − denoised, per controlled mode (seed mean; bars: seed min/max every 10th mode)",
            (
                &format!("Fig. 6 (right): σ²_noisy − σ²_den (α {}) per KL mode, mag {}", num(a), num(mag)),
                "KL mode",
                "variance difference (nm²)",
            ),
            &ds,
            Axes {
                y_from_zero: false,
                markers: false,
                ..Axes::default()
            },
        );
    }
    plots.lines(
        "fig6_variance_per_mode.png",
        "residual variance per KL mode: turbulence, noisy, denoised (seed mean; bars: seed min/max every 10th mode; beyond the controlled modes the three coincide: those modes carry the turbulence in every loop)",
        (
            &format!("Fig. 6 (left): residual variance per KL mode, mag {}", num(mag)),
            "KL mode",
            "variance (nm²)",
        ),
        &var_series,
        Axes {
            log_y: true,
            markers: false,
            ..Axes::default()
        },
    );
    let rs: Vec<(String, Vec<RangePoint>)> = ratios
        .iter()
        .map(|(a, r)| (format!("α {}", num(*a)), series_of(r, controlled, false)))
        .collect();
    plots.lines(
        "fig7_ratio_vs_alpha.png",
        "ratio σ²_noisy / σ²_den per controlled mode for each α (seed mean of paired ratios)",
        (
            &format!("Fig. 7: σ²_noisy / σ²_den per KL mode, mag {}", num(mag)),
            "KL mode",
            "variance ratio",
        ),
        &rs,
        Axes {
            log_y: true,
            markers: false,
            ..Axes::default()
        },
    );
    let b_ratio = vec![
        (
            "best ratio".to_string(),
            best.iter()
                .enumerate()
                .filter_map(|(k, b)| b.and_then(|(_, s)| s.point((k + 1) as f64, 1.0)))
                .collect::<Vec<_>>(),
        ),
        (
            "1".to_string(),
            if controlled > 0 {
                vec![(1.0, 1.0, 1.0, 1.0), (controlled as f64, 1.0, 1.0, 1.0)]
            } else {
                Vec::new()
            },
        ),
    ];
    plots.lines(
        "fig8_best_ratio.png",
        "per-mode best ratio σ²_noisy / σ²_den (α chosen per mode; bars: seed min/max of the per-seed ratios at that α)",
        (
            &format!("Fig. 8: σ²_noisy / σ²_den with α per mode, mag {}", num(mag)),
            "KL mode",
            "variance ratio",
        ),
        &b_ratio,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let b_alpha = vec![(
        "best α".to_string(),
        best.iter()
            .enumerate()
            .filter_map(|(k, b)| b.map(|(a, _)| ((k + 1) as f64, a, a, a)))
            .collect::<Vec<_>>(),
    )];
    plots.lines(
        "fig8_best_alpha.png",
        "the per-mode best α",
        (
            &format!("Fig. 8: the best α of each KL mode, mag {}", num(mag)),
            "KL mode",
            "α",
        ),
        &b_alpha,
        Axes {
            y_from_zero: false,
            ..Axes::default()
        },
    );
    let json = json!({
        "magnitude": mag,
        "alphas": alphas,
        "modes_recorded": n_modes,
        "modes_controlled": controlled,
        "variance_nm2_per_mode": json_modes,
        "ratio_by_alpha": ratio_json,
        "best_per_mode": best.iter().enumerate().map(|(k, b)| json!({ "mode": k + 1, "alpha": b.map(|x| x.0), "ratio": b.map(|x| x.1) })).collect::<Vec<_>>(),
        "modes_below_1_at_best": below.iter().map(|(k, a, r)| json!({ "mode": k, "alpha": a, "ratio": r })).collect::<Vec<_>>(),
        "paper": { "alpha_optimum": 1.75, "modes_below_1_at_best": [18, 38], "their_ratio": 0.95 },
    });
    finish(input, &grid, "fig6-8", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;

    #[test]
    fn modal_ratios_and_partial_grids() {
        let (_keep, dir) = out_dir("fig6-8");
        let n = 356;
        let mut rows = Vec::new();
        for a in [1.0, 1.75, 2.5f64] {
            for s in [1u64, 11] {
                let c = [("denoise.alpha", a)];
                let v = |scale: f64| -> Vec<f64> {
                    (0..n)
                        .map(|k| {
                            scale * 1e-15 / (k as f64 + 1.0).powf(1.5) * (1.0 + 0.01 * s as f64)
                        })
                        .collect()
                };
                let mut t = row("turbulence", &c, s, 0.0);
                t.kl_variance = Some(v(1000.0));
                t.hash = format!("t{s}");
                let mut q = row("noisy", &c, s, 0.6);
                q.kl_variance = Some(v(1.0));
                q.hash = format!("n{s}");
                let mut d = row("denoised", &c, s, 0.65);
                // mode 18 worse at every α; others best at α 1.75
                d.kl_variance = Some(
                    v(1.0)
                        .iter()
                        .enumerate()
                        .map(|(k, x)| {
                            if k == 17 {
                                x * 1.05
                            } else {
                                x * (0.8 + 0.1 * (a - 1.75).abs())
                            }
                        })
                        .collect(),
                );
                rows.extend([t, q, d]);
            }
        }
        rows.pop();
        let m = merged("fig6-8", &["denoise.alpha"], rows, true);
        let md = run(report, &m, &dir);
        assert!(
            md.contains("1 of 100 modes stay below 1 at their best α: KL 18"),
            "{md}"
        );
        assert!(dir.join("fig8_best_ratio.png").exists(), "{md}");
        run_empty(report, "fig6-8", &dir);
    }
}
