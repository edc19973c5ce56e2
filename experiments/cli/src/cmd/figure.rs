//! `tetrad experiment NAME`: a figure experiment of [`tetrad_experiments::figures`] — its grid
//! run on the sweep runner (resumable), merged, and its report written.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Parser;
use tetrad_experiments::figures::{EXPERIMENTS, ReportInput, find};
use tetrad_experiments::sweep::Grid;

use super::sweep::{merge_dir, run_grid};

/// Options of a figure experiment.
#[derive(Parser)]
#[command(no_binary_name = true)]
struct FigureArgs {
    /// quick (minutes) or paper (the paper's scale: ≥ 3 seeds, 1200 steps).
    #[arg(long, default_value = "quick")]
    scale: String,
    /// Output folder (report NAME.md, NAME.json, PNGs; merged results; grid.json).
    #[arg(long)]
    out: PathBuf,
    /// Run folder (default OUT/runs); experiments may share one (runs are named by the hash
    /// of their resolved config, so identical loops run once).
    #[arg(long)]
    runs: Option<PathBuf>,
    /// Loops at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
}

/// The list of figure experiments, for help texts.
pub fn list() -> String {
    EXPERIMENTS
        .iter()
        .map(|e| format!("  {:<10} {}", e.name, e.about))
        .collect::<Vec<_>>()
        .join("\n")
}

/// `tetrad experiment NAME [options]` (`args[0]` is NAME).
pub fn run(args: &[String]) -> Result<()> {
    let Some(name) = args.first() else {
        bail!("tetrad experiment: give an experiment name:\n{}", list());
    };
    if name == "list" {
        println!("{}", list());
        return Ok(());
    }
    let Some(exp) = find(name) else {
        bail!(
            "unknown experiment '{name}'; the experiments are:\n{}\n  compare-noise, compare-bases, control (see their --help)",
            list()
        );
    };
    let command = {
        use clap::CommandFactory;
        FigureArgs::command()
            .name("tetrad experiment")
            .bin_name(format!("tetrad experiment {name}"))
    };
    let parsed = command.try_get_matches_from(&args[1..]).and_then(|m| {
        use clap::FromArgMatches;
        FigureArgs::from_arg_matches(&m)
    });
    let a = match parsed {
        Ok(a) => a,
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelp => {
            println!("tetrad experiment {name}: {}\n\n{e}", exp.about);
            return Ok(());
        }
        Err(e) => bail!("tetrad experiment {name}: {e}"),
    };
    let grid = Grid::from_toml_str(
        exp.grid,
        &format!("experiments/grids/{}.toml", name.replace('-', "_")),
        &a.scale,
    )?;
    let t0 = Instant::now();
    let summary = run_grid(&grid, &a.out, a.runs.as_deref(), a.jobs, None)?;
    let merged = merge_dir(&a.out, a.runs.as_deref())?;
    let runs = a.runs.clone().unwrap_or_else(|| a.out.join("runs"));
    let measured = tetrad_experiments::measure::for_experiment(name, &grid)?;
    let md = (exp.report)(&ReportInput {
        merged: &merged,
        out: &a.out,
        runs: &runs,
        scale: &a.scale,
        measured: &measured,
    })?;
    println!("{md}");
    eprintln!(
        "experiment {name} ({} scale): {} runs ({} run now, {} already finished), {:.0} s; report in {}",
        a.scale,
        summary.planned,
        summary.ran,
        summary.skipped,
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    if !merged.missing.is_empty() || !merged.failed.is_empty() {
        bail!(
            "{} points missing and {} failed (listed in the report)",
            merged.missing.len(),
            merged.failed.len()
        );
    }
    Ok(())
}
