//! The grids of the experiments: they parse at both scales, record what the reports need,
//! share the runs they are meant to share, and fit their time budget.

use std::collections::BTreeSet;

use tetrad_sim::paper_modes;

use super::{EXPERIMENTS, find};
use crate::sweep::{Grid, Point};

fn points(name: &str, scale: &str) -> (Grid, Vec<Point>) {
    let e = find(name).unwrap_or_else(|| panic!("no experiment {name}"));
    let g = Grid::from_toml_str(e.grid, name, scale).unwrap();
    let p = g.expand().unwrap();
    (g, p)
}

fn hashes(p: &[Point], keep: impl Fn(&Point) -> bool) -> BTreeSet<String> {
    p.iter()
        .filter(|x| keep(x))
        .map(|x| x.hash.clone())
        .collect()
}

fn coord(p: &Point, key: &str) -> Option<f64> {
    p.coords
        .iter()
        .find(|(k, _)| k == key)
        .and_then(|(_, v)| v.as_f64())
}

/// Single-core seconds of one run: the measured per-step cost (1200 vlt-paper steps ≈ 8.4 s
/// noisy, 10.6 s denoised at magnitude 14.5) and a calibration that grows with the modes
/// (≈ 2 s at 100 modes, ≈ 5 s at 340 measured here), plus the recordings (the projection on
/// 356 modes costs ≈ 35 % per step).
fn run_cost(p: &Point) -> f64 {
    let s = p.spec.as_ref().unwrap();
    let c = &s.config;
    let modes = c
        .control
        .modes
        .unwrap_or_else(|| paper_modes(c.run.magnitude, c.telescope.frequency));
    let step_ms = if s.denoise.is_some() { 8.8 } else { 7.0 };
    let extra = 1.0
        + if s.record.psf { 0.15 } else { 0.0 }
        + if s.record.kl_modes > 0 { 0.35 } else { 0.0 };
    c.run.iterations as f64 * step_ms * 1e-3 * extra + 0.9 + 0.0135 * modes as f64
}

/// (unique runs, estimated wall seconds with 2 concurrent loops) of the runs not in `have`.
fn cost(p: &[Point], have: &BTreeSet<String>) -> (usize, f64) {
    let mut seen = BTreeSet::new();
    let mut s = 0.0;
    for x in p {
        if !have.contains(&x.hash) && seen.insert(x.hash.clone()) {
            s += run_cost(x);
        }
    }
    (seen.len(), s / 2.0)
}

#[test]
fn every_grid_parses_at_both_scales_and_records_telemetry() {
    assert_eq!(EXPERIMENTS.len(), 10);
    for e in EXPERIMENTS {
        for scale in ["paper", "quick"] {
            let (g, p) = points(e.name, scale);
            assert_eq!(g.name, e.name, "grid name of {}", e.name);
            assert!(g.record.telemetry, "{}: telemetry", e.name);
            assert!(!p.is_empty());
            if scale == "paper" {
                assert!(g.seeds.len() >= 3, "{}: ≥ 3 seeds at paper scale", e.name);
            } else {
                assert!(g.seeds.len() >= 2, "{}: ≥ 2 seeds at quick scale", e.name);
            }
            assert!(
                g.seeds.iter().all(|s| *s < 1000),
                "{}: evaluation seeds",
                e.name
            );
            // paired: every processor has every seed at every axis point
            let procs: BTreeSet<&str> = p.iter().map(|x| x.processor.as_str()).collect();
            assert_eq!(p.len() % (procs.len() * g.seeds.len()), 0);
        }
        assert!(e.grid.contains("[scales.quick]"), "{}", e.name);
    }
}

#[test]
fn fig4_is_at_the_scale_of_the_issue() {
    let (g, p) = points("fig4", "paper");
    assert_eq!(g.seeds, vec![1, 11, 21]);
    let s = p[0].spec.as_ref().unwrap();
    assert_eq!((s.config.run.iterations, s.config.run.discard), (1200, 200));
    let mags: BTreeSet<String> = p
        .iter()
        .map(|x| format!("{:?}", coord(x, "run.magnitude")))
        .collect();
    assert_eq!(mags.len(), 15);
    let den = p.iter().find(|x| x.processor == "denoised").unwrap();
    assert_eq!(
        den.spec.as_ref().unwrap().denoise.as_ref().unwrap().alpha,
        1.75
    );
}

#[test]
fn aligned_grids_share_their_runs() {
    for scale in ["paper", "quick"] {
        let (_, f4) = points("fig4", scale);
        let (_, f5) = points("fig5", scale);
        let (_, f11) = points("fig11-12", scale);
        let (_, f13) = points("fig13", scale);
        let (_, f3) = points("fig3", scale);
        let h4 = hashes(&f4, |_| true);
        let h5 = hashes(&f5, |_| true);
        // fig5's noisy and α-1.75 runs are fig4's
        let s5 = hashes(&f5, |x| {
            x.processor == "noisy" || coord(x, "denoise.alpha") == Some(1.75)
        });
        assert!(!s5.is_empty());
        assert!(
            s5.is_subset(&h4),
            "{scale}: fig5 ⊄ fig4: {:?}",
            s5.difference(&h4).collect::<Vec<_>>()
        );
        // fig11-12's RON-1 slice is fig5's
        let s11 = hashes(&f11, |x| coord(x, "detector.ron") == Some(1.0));
        assert!(!s11.is_empty());
        assert!(s11.is_subset(&h5), "{scale}: fig11-12 RON 1 ⊄ fig5");
        // fig13's median seeing is fig4's
        let s13 = hashes(&f13, |x| coord(x, "atmosphere.r0") == Some(0.15));
        assert!(!s13.is_empty());
        assert!(s13.is_subset(&h4), "{scale}: fig13 r0 0.15 ⊄ fig4");
        // fig3's 1 kHz runs at fig4's magnitudes are fig4's noisy runs
        let mags4: Vec<f64> = f4
            .iter()
            .filter_map(|x| coord(x, "run.magnitude"))
            .collect();
        let s3 = hashes(&f3, |x| {
            coord(x, "telescope.frequency") == Some(1000.0)
                && coord(x, "run.magnitude").is_some_and(|g| mags4.contains(&g))
        });
        assert!(!s3.is_empty());
        assert!(s3.is_subset(&h4), "{scale}: fig3 1 kHz ⊄ fig4");
    }
}

#[test]
fn grids_fit_the_time_budget() {
    let none = BTreeSet::new();
    let mut quick_total = 0.0;
    let mut quick_shared = BTreeSet::new();
    let mut quick_shared_total = 0.0;
    let mut paper_shared = BTreeSet::new();
    println!(
        "experiment | scale | points | unique runs | est. wall (2 loops at once) | new runs after the ones above | est. wall of those"
    );
    for scale in ["quick", "paper"] {
        for e in EXPERIMENTS {
            let (_, p) = points(e.name, scale);
            let (n, t) = cost(&p, &none);
            let have = if scale == "quick" {
                &quick_shared
            } else {
                &paper_shared
            };
            let (n2, t2) = cost(&p, have);
            println!(
                "{} | {scale} | {} | {n} | {:.1} min | {n2} | {:.1} min",
                e.name,
                p.len(),
                t / 60.0,
                t2 / 60.0
            );
            let set = if scale == "quick" {
                &mut quick_shared
            } else {
                &mut paper_shared
            };
            set.extend(p.iter().map(|x| x.hash.clone()));
            if scale == "quick" {
                quick_total += t;
                quick_shared_total += t2;
                assert!(
                    t <= 160.0,
                    "{}: quick scale ≈ {t:.0} s (aim ≤ 150 s)",
                    e.name
                );
            } else {
                match e.name {
                    "fig4" => assert!(t <= 14.0 * 60.0, "fig4 paper ≈ {t:.0} s"),
                    "fig5" | "fig11-12" => assert!(
                        t2 <= 12.0 * 60.0,
                        "{} paper after fig4/fig5 ≈ {t2:.0} s",
                        e.name
                    ),
                    _ => {}
                }
            }
        }
    }
    println!(
        "quick total: {:.1} min on their own, {:.1} min with a shared run folder",
        quick_total / 60.0,
        quick_shared_total / 60.0
    );
    assert!(
        quick_total <= 25.0 * 60.0,
        "quick total ≈ {quick_total:.0} s"
    );
}

/// Sweep, merge and report every figure experiment on real loops, on the quick grid cut by
/// `cut` (which edits the grid), into a temporary folder `name`; checks that each report is
/// written with its sections (a failure panics, naming the experiment).
fn sweep_every_experiment(name: &str, cut: impl Fn(&mut Grid)) {
    use crate::sweep::{SweepOptions, merge, run_sweep};
    let (_keep, root) = super::common::testing::out_dir(name);
    let runs = root.join("runs");
    for e in EXPERIMENTS {
        let mut g = Grid::from_toml_str(e.grid, e.name, "quick").unwrap();
        cut(&mut g);
        let out = root.join(e.name);
        let opts = SweepOptions {
            out: out.clone(),
            runs: Some(runs.clone()),
            jobs: 2,
            inner_threads: 1,
            shard: None,
        };
        let t0 = std::time::Instant::now();
        let s = run_sweep(&g, &opts, &|_| {}, &|_, _| {}, &|_, _| {}).unwrap();
        assert_eq!(s.failed, 0, "{}", e.name);
        let m = merge(&out, Some(&runs)).unwrap();
        assert!(m.missing.is_empty() && m.failed.is_empty(), "{}", e.name);
        assert!(!m.rows.is_empty(), "{}", e.name);
        assert!(
            m.rows
                .iter()
                .all(|r| r.sr.is_finite() && r.residual_nm > 0.0),
            "{}",
            e.name
        );
        let md = (e.report)(&super::ReportInput {
            merged: &m,
            out: &out,
            runs: &runs,
            scale: "quick",
            measured: &crate::measure::for_experiment(e.name, &g).unwrap(),
        })
        .unwrap();
        eprintln!(
            "{}: {} runs in {:.1} s",
            e.name,
            s.ran,
            t0.elapsed().as_secs_f64()
        );
        assert!(md.contains("## Agreement with the paper"), "{}", e.name);
        assert!(md.contains('|'), "{}: no table", e.name);
        for l in md.lines().filter(|l| l.contains("not drawn")) {
            eprintln!("  {l}");
        }
    }
}

/// `steps` steps, a quarter of them discarded.
fn steps(g: &mut Grid, steps: i64) {
    g.set
        .insert("run.iterations".into(), toml::Value::Integer(steps));
    g.set
        .insert("run.discard".into(), toml::Value::Integer(steps / 4));
}

/// Every figure experiment end to end on the smallest real loops that still make a report: the
/// quick grid cut to its faintest magnitude and the first and last value of every other axis,
/// one seed, 20 steps; the sweep, the merge and the report, each report with its sections. Runs
/// in CI (the longer variant below is `--ignored`).
#[test]
fn smallest_real_sweeps_make_every_report() {
    sweep_every_experiment("smallest", |g| {
        steps(g, 20);
        g.seeds.truncate(1);
        for a in g.axes.iter_mut() {
            let n = a.values.len();
            a.values = if a.key == "run.magnitude" {
                // one magnitude: the faintest, where every processor differs
                vec![a.values[n - 1].clone()]
            } else {
                vec![a.values[0].clone(), a.values[n - 1].clone()]
            };
            a.values.dedup();
        }
    });
}

/// Every experiment end to end on real (tiny) loops: a cut-down quick grid (two values per
/// axis but α, 40 steps), the sweep, the merge and the report. Slow (a few minutes): run with
/// `--ignored`; `TETRAD_FIGURE_TEST_OUT` keeps the outputs.
#[test]
#[ignore]
fn tiny_real_sweeps_end_to_end() {
    sweep_every_experiment("real", |g| {
        steps(g, 40);
        for a in g.axes.iter_mut().filter(|a| a.key != "denoise.alpha") {
            let n = a.values.len();
            a.values = vec![a.values[0].clone(), a.values[n - 1].clone()];
            a.values.dedup();
        }
    });
}
