//! Shared pieces of the figure reports: the grid description, row selection, seed statistics,
//! paired differences, Markdown tables, the missing/failed list, atomic PNG and report files.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::npy::write_bytes_atomic;
use crate::plot::{Axes, RangePoint, lines_with_range};
use crate::sweep::{Grid, Merged, Row, short_key};

use super::ReportInput;

/// Two axis values are the same point.
pub(crate) fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * (1.0 + a.abs().max(b.abs()))
}

/// Mean, minimum and maximum over seeds (n = 0: no value).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub(crate) struct Stats {
    /// Number of values.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
}

impl Stats {
    /// The statistics of `v` (non-finite values are left out).
    pub fn of(v: &[f64]) -> Stats {
        let v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Stats::default();
        }
        Stats {
            n: v.len(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }

    /// The mean, when there is a value.
    pub fn get(&self) -> Option<f64> {
        (self.n > 0).then_some(self.mean)
    }

    /// `mean [min, max]` of `scale · x` with `prec` decimals, `–` when empty.
    pub fn fmt(&self, scale: f64, prec: usize) -> String {
        match self.n {
            0 => "–".into(),
            1 => format!("{:.p$} (1 seed)", scale * self.mean, p = prec),
            _ => format!(
                "{:.p$} [{:.p$}, {:.p$}]",
                scale * self.mean,
                scale * self.min,
                scale * self.max,
                p = prec
            ),
        }
    }

    /// Signed `+m [+lo, +hi]` of `scale · x`.
    pub fn fmt_signed(&self, scale: f64, prec: usize) -> String {
        match self.n {
            0 => "–".into(),
            1 => format!("{:+.p$} (1 seed)", scale * self.mean, p = prec),
            _ => format!(
                "{:+.p$} [{:+.p$}, {:+.p$}]",
                scale * self.mean,
                scale * self.min,
                scale * self.max,
                p = prec
            ),
        }
    }

    /// A plot point `(x, mean, min, max)` of `scale · x`.
    pub fn point(&self, x: f64, scale: f64) -> Option<(f64, f64, f64, f64)> {
        (self.n > 0).then_some((x, scale * self.mean, scale * self.min, scale * self.max))
    }
}

/// The seed statistics of a set of rows (one point of a figure).
#[derive(Clone, Debug, Default, Serialize)]
pub(crate) struct Cell {
    /// Seeds of the rows.
    pub seeds: Vec<u64>,
    /// Maréchal SR at 2.2 µm (fraction).
    pub sr: Stats,
    /// Long-exposure K-band SR (fraction).
    pub sr_k: Stats,
    /// Residual RMS (nm).
    pub residual_nm: Stats,
    /// Modal gain of the loop's measurement.
    pub modal_gain: Stats,
    /// Controlled modes (of the first row; 0 when none).
    pub modes: usize,
    /// Rows whose loop diverged.
    pub diverged: usize,
}

impl Cell {
    /// Summarise rows.
    pub fn of(rows: &[&Row]) -> Cell {
        let f = |g: fn(&Row) -> f64| Stats::of(&rows.iter().map(|r| g(r)).collect::<Vec<_>>());
        Cell {
            seeds: rows.iter().map(|r| r.seed).collect(),
            sr: f(|r| r.sr),
            sr_k: f(|r| r.sr_k),
            residual_nm: f(|r| r.residual_nm),
            modal_gain: Stats::of(&rows.iter().filter_map(|r| r.modal_gain).collect::<Vec<_>>()),
            modes: rows.first().map_or(0, |r| r.modes),
            diverged: rows.iter().filter(|r| r.diverged).count(),
        }
    }

    /// `SR % mean [min, max]` and the diverged count.
    pub fn sr_pct(&self) -> String {
        let mut s = self.sr.fmt(100.0, 1);
        if self.diverged > 0 {
            s.push_str(&format!(" ({} div.)", self.diverged));
        }
        s
    }

    /// The long-exposure K SR in %.
    pub fn sr_k_pct(&self) -> String {
        self.sr_k.fmt(100.0, 1)
    }

    /// The modal gain `mean [min, max]`.
    pub fn gain(&self) -> String {
        self.modal_gain.fmt(1.0, 2)
    }
}

/// Rows of a processor (None: any) whose coordinates match every `(key, value)` (key: full
/// dotted or last segment).
pub(crate) fn select<'a>(
    m: &'a Merged,
    processor: Option<&str>,
    at: &[(&str, f64)],
) -> Vec<&'a Row> {
    m.rows
        .iter()
        .filter(|r| processor.is_none_or(|p| r.processor == p))
        .filter(|r| {
            at.iter()
                .all(|(k, v)| r.coord(k).is_some_and(|x| same(x, *v)))
        })
        .collect()
}

/// [`select`] with one row per run (points that share a run, such as a noisy processor on an
/// α axis, count once).
pub(crate) fn select_unique<'a>(
    m: &'a Merged,
    processor: Option<&str>,
    at: &[(&str, f64)],
) -> Vec<&'a Row> {
    let mut seen = BTreeSet::new();
    select(m, processor, at)
        .into_iter()
        .filter(|r| seen.insert(r.hash.clone()))
        .collect()
}

/// The noisy loop's rows at `at`, one per run (on an α axis the noisy points share a run).
pub(crate) fn noisy_at<'a>(m: &'a Merged, at: &[(&str, f64)]) -> Vec<&'a Row> {
    select_unique(m, Some("noisy"), at)
}

/// The denoised rows at `at` and α `alpha`.
pub(crate) fn denoised_at<'a>(m: &'a Merged, at: &[(&str, f64)], alpha: f64) -> Vec<&'a Row> {
    let mut at = at.to_vec();
    at.push(("denoise.alpha", alpha));
    select(m, Some("denoised"), &at)
}

/// One plot series per value of `groups`, named `label(group)`, of the points
/// `point(group, x)` over `xs` (None: left out).
pub(crate) fn series(
    groups: &[f64],
    label: impl Fn(f64) -> String,
    xs: &[f64],
    point: impl Fn(f64, f64) -> Option<RangePoint>,
) -> Vec<(String, Vec<RangePoint>)> {
    groups
        .iter()
        .map(|&g| (label(g), xs.iter().filter_map(|&x| point(g, x)).collect()))
        .collect()
}

/// The best value of a parameter (by seed-mean SR) and the spread of the per-seed best.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Best {
    /// The parameter value of the best seed-mean SR.
    pub param: f64,
    /// SR there (fraction), over seeds.
    pub sr: Stats,
    /// The per-seed best parameter values (each seed's own argmax).
    pub per_seed: Stats,
    /// The per-seed best values, by seed.
    pub per_seed_values: Vec<(u64, f64)>,
}

/// The best of `(parameter, rows)` candidates: by seed-mean SR (ties: the first), with the
/// per-seed argmax for the spread. Candidates with no rows are skipped.
pub(crate) fn best_param(cands: &[(f64, Vec<&Row>)]) -> Option<Best> {
    let means: Vec<(usize, f64)> = cands
        .iter()
        .enumerate()
        .filter_map(|(i, (_, rows))| {
            Stats::of(&rows.iter().map(|r| r.sr).collect::<Vec<_>>())
                .get()
                .map(|m| (i, m))
        })
        .collect();
    let (bi, _) = argmax(&means)?;
    let seeds: BTreeSet<u64> = cands
        .iter()
        .flat_map(|(_, rows)| rows.iter().map(|r| r.seed))
        .collect();
    let per_seed_values: Vec<(u64, f64)> = seeds
        .iter()
        .filter_map(|&s| {
            let v: Vec<(f64, f64)> = cands
                .iter()
                .filter_map(|(p, rows)| rows.iter().find(|r| r.seed == s).map(|r| (*p, r.sr)))
                .collect();
            argmax(&v).map(|(p, _)| (s, p))
        })
        .collect();
    Some(Best {
        param: cands[bi].0,
        sr: Stats::of(&cands[bi].1.iter().map(|r| r.sr).collect::<Vec<_>>()),
        per_seed: Stats::of(&per_seed_values.iter().map(|x| x.1).collect::<Vec<_>>()),
        per_seed_values,
    })
}

/// How a sequence runs: "rising", "falling", "flat" or "not monotonic" (fewer than two: "–").
pub(crate) fn trend(v: &[f64]) -> &'static str {
    if v.len() < 2 {
        return "–";
    }
    let up = v.windows(2).all(|w| w[1] >= w[0] - 1e-12);
    let down = v.windows(2).all(|w| w[1] <= w[0] + 1e-12);
    match (up, down) {
        (true, true) => "flat",
        (true, false) => "rising (non-decreasing)",
        (false, true) => "falling (non-increasing)",
        _ => "not monotonic",
    }
}

/// The paired per-seed difference `f(a) − f(b)` over the seeds both have.
pub(crate) fn paired(a: &[&Row], b: &[&Row], f: fn(&Row) -> f64) -> Vec<f64> {
    a.iter()
        .filter_map(|x| b.iter().find(|y| y.seed == x.seed).map(|y| f(x) - f(y)))
        .collect()
}

/// The paired per-seed ratio `f(a) / f(b)` (only where `f(b) > floor`).
pub(crate) fn paired_ratio(a: &[&Row], b: &[&Row], f: fn(&Row) -> f64, floor: f64) -> Vec<f64> {
    a.iter()
        .filter_map(|x| {
            b.iter()
                .find(|y| y.seed == x.seed)
                .filter(|y| f(y) > floor)
                .map(|y| f(x) / f(y))
        })
        .collect()
}

/// The numeric values of a grid axis (by full or short key), in grid order; empty when the
/// grid has no such axis.
pub(crate) fn axis(grid: &Grid, key: &str) -> Vec<f64> {
    grid.axis_values(key)
}

/// A fixed numeric override of the grid (`[set]`), by full key.
pub(crate) fn set_value(grid: &Grid, key: &str) -> Option<f64> {
    match grid.set.get(key)? {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// A number for tables (`12`, `14.5`, `0.234`).
pub(crate) fn num(x: f64) -> String {
    let s = format!("{x:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// The grid of an experiment at a scale.
pub(crate) fn load_grid(text: &str, name: &str, scale: &str) -> Result<Grid> {
    Grid::from_toml_str(text, &format!("experiments/grids/{name}.toml"), scale)
        .with_context(|| format!("grid of experiment {name}"))
}

/// What was run: the grid, its scale, steps, seeds, axes, processors, recording and the state of
/// the points.
pub(crate) fn header(title: &str, grid: &Grid, m: &Merged) -> Result<String> {
    let points = grid.expand().context("expanding the grid")?;
    let unique: BTreeSet<&str> = points.iter().map(|p| p.hash.as_str()).collect();
    let (iters, discard, freq) = points
        .first()
        .and_then(|p| p.spec.as_ref())
        .map(|s| {
            (
                s.config.run.iterations,
                s.config.run.discard,
                s.config.telescope.frequency,
            )
        })
        .unwrap_or((0, 0, 0.0));
    let mut s = format!("# {title}\n\n");
    if !grid.description.is_empty() {
        s.push_str(&format!("{}\n\n", grid.description));
    }
    s.push_str(&format!(
        "- Grid `{}` (`{}`), **{} scale**, preset `{}`.\n",
        grid.source, grid.name, grid.scale, grid.preset
    ));
    s.push_str(&format!(
        "- {iters} loop steps ({discard} discarded; {} recorded{}), seeds {:?} (atmosphere S, noise S + 1; every processor on the same draws: paired).\n",
        iters.saturating_sub(discard),
        if freq > 0.0 && grid.axes.iter().all(|a| short_key(&a.key) != "frequency") {
            format!(", {:.2} s at {} Hz", iters.saturating_sub(discard) as f64 / freq, num(freq))
        } else {
            String::new()
        },
        grid.seeds
    ));
    let fixed: Vec<String> = grid
        .set
        .iter()
        .filter(|(k, _)| !["run.iterations", "run.discard"].contains(&k.as_str()))
        .map(|(k, v)| format!("`{k}` = {v}"))
        .collect();
    if !fixed.is_empty() {
        s.push_str(&format!("- Fixed: {}.\n", fixed.join(", ")));
    }
    for a in &grid.axes {
        let v: Vec<String> = a.values.iter().map(|x| x.to_string()).collect();
        s.push_str(&format!("- Axis `{}`: {}.\n", a.key, v.join(", ")));
    }
    let procs: Vec<String> = grid
        .processors
        .iter()
        .map(|p| {
            let mut d = format!(
                "`{}` ({}",
                p.name,
                if p.denoise {
                    "denoiser"
                } else {
                    "noisy frames"
                }
            );
            for (k, v) in &p.set {
                d.push_str(&format!(", `{k}` = {v}"));
            }
            d.push(')');
            d
        })
        .collect();
    s.push_str(&format!("- Processors: {}.\n", procs.join(", ")));
    if grid.controllers.len() > 1 || !grid.controllers[0].set.is_empty() {
        let c: Vec<String> = grid
            .controllers
            .iter()
            .map(|c| format!("`{}`", c.name))
            .collect();
        s.push_str(&format!("- Controllers: {}.\n", c.join(", ")));
    }
    s.push_str(&format!(
        "- Recorded: telemetry {}, residual variance on {} modes, PSF {}.\n",
        grid.record.telemetry, grid.record.kl_modes, grid.record.psf
    ));
    s.push_str(&format!(
        "- {} points ({} unique runs): {} finished, {} missing, {} failed.\n",
        points.len(),
        unique.len(),
        m.rows.len(),
        m.missing.len(),
        m.failed.len()
    ));
    s.push_str(
        "\nSR: Maréchal at 2.2 µm (the paper's convention), in %, seed mean [min, max]; \
         modal gain: Σ m·e / Σ e² of the loop's measurement m against the true residual e over \
         the controlled modes and recorded steps, seed mean [min, max]; ΔSR: paired per seed, in points.\n",
    );
    if m.scale != grid.scale {
        s.push_str(&format!(
            "\n**Note:** the merged results are of the {} scale, the grid read here of the {} scale.\n",
            m.scale, grid.scale
        ));
    }
    Ok(s)
}

/// The missing and failed points, by name (never dropped silently).
pub(crate) fn missing_md(m: &Merged) -> String {
    let mut s = String::from("\n## Missing and failed points\n\n");
    if m.missing.is_empty() && m.failed.is_empty() {
        s.push_str("None: every point of the grid finished.\n");
        return s;
    }
    s.push_str(&format!(
        "{} missing, {} failed (left out of the tables and plots; a `–` marks an empty cell).\n\n",
        m.missing.len(),
        m.failed.len()
    ));
    for n in &m.missing {
        s.push_str(&format!("- missing: `{n}`\n"));
    }
    for (n, e) in &m.failed {
        s.push_str(&format!("- failed: `{n}`: {e}\n"));
    }
    s
}

/// The closing section, written by the lead from the paper-scale numbers.
pub(crate) fn agreement_md() -> String {
    "\n## Agreement with the paper\n\n_(Written by a person from the numbers above: the \
     committed reports in `results/figures/` have it; a fresh run leaves this line.)_\n"
        .into()
}

/// A Markdown table.
pub(crate) fn table(head: &[String], rows: &[Vec<String>]) -> String {
    let mut s = format!("| {} |\n|", head.join(" | "));
    for _ in head {
        s.push_str("---|");
    }
    s.push('\n');
    for r in rows {
        s.push_str(&format!("| {} |\n", r.join(" | ")));
    }
    s
}

/// PNG plots of a report: each drawn to a temporary `.png` in the output folder and renamed
/// into place; a plot that cannot be drawn (no data) is listed with its reason.
pub(crate) struct Plots<'a> {
    out: &'a Path,
    done: Vec<(String, String)>,
    skipped: Vec<(String, String)>,
}

impl<'a> Plots<'a> {
    /// Plots into `out`.
    pub fn new(out: &'a Path) -> Self {
        Plots {
            out,
            done: Vec::new(),
            skipped: Vec::new(),
        }
    }

    /// Draw `file` (a `.png` name) with `draw(path)`, atomically.
    pub fn draw(
        &mut self,
        file: &str,
        caption: &str,
        draw: impl FnOnce(&Path) -> Result<(), Box<dyn std::error::Error>>,
    ) {
        let stem = file.trim_end_matches(".png");
        let tmp = self.out.join(format!(".{stem}.tmp.png"));
        let res = draw(&tmp)
            .map_err(|e| e.to_string())
            .and_then(|()| std::fs::rename(&tmp, self.out.join(file)).map_err(|e| e.to_string()));
        match res {
            Ok(()) => self.done.push((file.into(), caption.into())),
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                self.skipped.push((file.into(), e));
            }
        }
    }

    /// Draw `file` as [`lines_with_range`] of `series`; `labels`: the title, the x label and
    /// the y label.
    pub fn lines(
        &mut self,
        file: &str,
        caption: &str,
        labels: (&str, &str, &str),
        series: &[(String, Vec<RangePoint>)],
        axes: Axes,
    ) {
        let (title, x_label, y_label) = labels;
        self.draw(file, caption, |p| {
            lines_with_range(p, title, x_label, y_label, series, axes)
        });
    }

    /// The Markdown list of the plots.
    pub fn md(&self) -> String {
        let mut s = String::from("\n## Plots\n\n");
        for (f, c) in &self.done {
            s.push_str(&format!("- [{f}]({f}): {c}\n"));
        }
        for (f, e) in &self.skipped {
            s.push_str(&format!("- `{f}` not drawn: {e}\n"));
        }
        if self.done.is_empty() && self.skipped.is_empty() {
            s.push_str("None.\n");
        }
        s
    }

    /// The files drawn.
    pub fn files(&self) -> Vec<String> {
        self.done.iter().map(|(f, _)| f.clone()).collect()
    }
}

/// Write `NAME.md` and `NAME.json` into the output folder, atomically.
pub(crate) fn write_report(
    input: &ReportInput,
    name: &str,
    md: &str,
    mut json: serde_json::Value,
    plots: &Plots,
) -> Result<()> {
    std::fs::create_dir_all(input.out)
        .with_context(|| format!("creating {}", input.out.display()))?;
    json["experiment"] = serde_json::json!(name);
    json["scale"] = serde_json::json!(input.scale);
    json["missing"] = serde_json::json!(input.merged.missing);
    json["failed"] = serde_json::json!(input.merged.failed);
    json["plots"] = serde_json::json!(plots.files());
    let json = crate::provenance::stamp(json);
    let p = input.out.join(format!("{name}.json"));
    write_bytes_atomic(&p, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("writing {}", p.display()))?;
    let p = input.out.join(format!("{name}.md"));
    write_bytes_atomic(&p, md.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    Ok(())
}

/// Close a report: append the plot list, the missing and failed points and the agreement
/// section to `md`, add the grid's name and seeds to `json`, write both ([`write_report`]) and
/// return the Markdown.
pub(crate) fn finish(
    input: &ReportInput,
    grid: &Grid,
    name: &str,
    mut md: String,
    mut json: serde_json::Value,
    plots: &Plots,
) -> Result<String> {
    md.push_str(&plots.md());
    md.push_str(&missing_md(input.merged));
    md.push_str(&agreement_md());
    json["grid"] = serde_json::json!(grid.name);
    json["seeds"] = serde_json::json!(grid.seeds);
    write_report(input, name, &md, json, plots)?;
    Ok(md)
}

/// The magnitude where a seed-mean SR curve (sorted by magnitude) first falls below `level`
/// (linear interpolation), or None on this grid.
pub(crate) fn limiting(points: &[(f64, f64)], level: f64) -> Option<f64> {
    crate::control::limiting_magnitude(points, level)
}

/// `x.xx` or `–`.
pub(crate) fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.p$}", p = prec))
}

/// The value of `values` at the index of the largest `key` (ties: the first).
pub(crate) fn argmax<T: Copy>(items: &[(T, f64)]) -> Option<(T, f64)> {
    items.iter().copied().filter(|(_, v)| v.is_finite()).fold(
        None,
        |best: Option<(T, f64)>, (t, v)| match best {
            Some((_, bv)) if bv >= v => best,
            _ => Some((t, v)),
        },
    )
}

#[cfg(test)]
pub(crate) mod testing {
    //! Synthetic merged results for the report tests.
    use std::collections::BTreeMap;
    use std::path::Path;

    use super::super::ReportInput;
    use crate::sweep::{Merged, Row};

    /// A row at `coords` (full dotted keys) for `processor` and `seed` with SR `sr`.
    pub fn row(processor: &str, coords: &[(&str, f64)], seed: u64, sr: f64) -> Row {
        let c: BTreeMap<String, serde_json::Value> = coords
            .iter()
            .map(|(k, v)| (k.to_string(), serde_json::json!(v)))
            .collect();
        let mut name: Vec<String> = coords
            .iter()
            .map(|(k, v)| format!("{}={v}", crate::sweep::short_key(k)))
            .collect();
        name.push(format!(
            "processor={processor},controller=integrator,seed={seed}"
        ));
        Row {
            name: name.join(","),
            hash: format!("{:016x}", tetrad_lab::fnv1a(name.join(",").as_bytes())),
            seed,
            processor: processor.into(),
            controller: "integrator".into(),
            coords: c,
            sr,
            sr_k: sr * 0.98,
            residual_nm: 2200.0 / (2.0 * std::f64::consts::PI) * (-sr.max(1e-9).ln()).sqrt(),
            modes: 100,
            diverged: sr == 0.0,
            photons: 353.0,
            modal_gain: Some(if processor == "noisy" { 0.9 } else { 0.5 }),
            modal_snr: None,
            kl_variance: None,
            psf: None,
        }
    }

    /// A merged set of rows, with a few missing and failed points.
    pub fn merged(grid: &str, axes: &[&str], rows: Vec<Row>, partial: bool) -> Merged {
        Merged {
            grid: grid.into(),
            scale: "quick".into(),
            axes: axes.iter().map(|s| s.to_string()).collect(),
            rows,
            missing: if partial {
                vec!["magnitude=99,processor=noisy,controller=integrator,seed=1".into()]
            } else {
                Vec::new()
            },
            failed: if partial {
                vec![(
                    "magnitude=98,processor=denoised,controller=integrator,seed=1".into(),
                    "synthetic failure".into(),
                )]
            } else {
                Vec::new()
            },
            timings: Vec::new(),
        }
    }

    /// The output folder of a report test: `$TETRAD_FIGURE_TEST_OUT/NAME` when that is set (to
    /// look at the files), else a temporary folder.
    pub fn out_dir(name: &str) -> (Option<tempfile::TempDir>, std::path::PathBuf) {
        match std::env::var_os("TETRAD_FIGURE_TEST_OUT") {
            Some(d) => {
                let p = std::path::PathBuf::from(d).join(name);
                std::fs::create_dir_all(&p).unwrap();
                (None, p)
            }
            None => {
                let t = tempfile::tempdir().unwrap();
                let p = t.path().to_path_buf();
                (Some(t), p)
            }
        }
    }

    /// An empty merged set.
    pub fn empty(grid: &str) -> Merged {
        merged(grid, &[], Vec::new(), true)
    }

    /// A report function.
    pub type Report = fn(&ReportInput) -> anyhow::Result<String>;

    /// Run `report` on `m` at the quick scale, into `dir` (also its run folder).
    pub fn run(report: Report, m: &Merged, dir: &Path) -> String {
        run_measured(report, m, dir, &Default::default())
    }

    /// [`run`] with the experiment's measurements.
    pub fn run_measured(
        report: Report,
        m: &Merged,
        dir: &Path,
        measured: &super::super::Measurements,
    ) -> String {
        report(&ReportInput {
            merged: m,
            out: dir,
            runs: dir,
            scale: "quick",
            measured,
        })
        .unwrap()
    }

    /// Run `report` on an empty merged set of `grid` at the paper scale, into `dir/empty`.
    pub fn run_empty(report: Report, grid: &str, dir: &Path) -> String {
        let e = empty(grid);
        let eo = dir.join("empty");
        std::fs::create_dir_all(&eo).unwrap();
        report(&ReportInput {
            merged: &e,
            out: &eo,
            runs: &eo,
            scale: "paper",
            measured: &Default::default(),
        })
        .unwrap()
    }
}
