//! `tetrad sweep`: run a grid of closed loops (resumable, sharded), merge the results, or write
//! (and submit) a SLURM job array.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use tetrad_experiments::sweep::{Grid, SweepOptions, SweepSummary, merge, run_sweep, write_merged};
use tetrad_lab::slurm::{SlurmOptions, submit, write_scripts};

use super::common::progress_bar;

/// Options of `tetrad sweep`.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    what: Option<SweepCommand>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(clap::Subcommand)]
enum SweepCommand {
    /// Run a grid (the default: `tetrad sweep GRID.toml --out DIR` is `tetrad sweep run ...`).
    Run(RunArgs),
    /// Gather a sweep folder's results into merged.csv, merged.json, summary.md and
    /// timings.csv; missing or failed points are listed by name (exit status 1 if any).
    Merge(MergeArgs),
    /// Write a SLURM job array (one shard per task) and a dependent merge job into DIR/slurm;
    /// with --submit, submit both with sbatch.
    Slurm(SlurmArgs),
}

/// Where and how a grid runs.
#[derive(clap::Args, Clone)]
pub struct RunArgs {
    /// The grid file (TOML: preset, set, axes, processors, controllers, seeds, scales).
    #[arg(required = true)]
    grid: Option<PathBuf>,
    /// Output folder (grid.json, runs/, merged results).
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// Scale: the grid's top level (paper) or one of its [scales.NAME] tables.
    #[arg(long, default_value = "paper")]
    scale: String,
    /// Run folder (default OUT/runs); several sweeps may share one: runs are named by the hash
    /// of their resolved config.
    #[arg(long)]
    runs: Option<PathBuf>,
    /// Loops run at once (default: the number of cores); the threads inside each loop are
    /// cores / jobs (at least 1).
    #[arg(long)]
    jobs: Option<usize>,
    /// Run only the i-th of n disjoint slices (0 ≤ i < n), e.g. 3/8.
    #[arg(long)]
    shard: Option<String>,
    /// Do not merge at the end (shards of a job array leave it to the merge job).
    #[arg(long)]
    no_merge: bool,
}

/// Options of `tetrad sweep merge`.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// The sweep folder.
    dir: PathBuf,
    /// Run folder (default: the one recorded in DIR/grid.json).
    #[arg(long)]
    runs: Option<PathBuf>,
}

/// Options of `tetrad sweep slurm`.
#[derive(clap::Args)]
pub struct SlurmArgs {
    /// The grid file.
    grid: PathBuf,
    /// Output folder (on a filesystem the compute nodes share).
    #[arg(long)]
    out: PathBuf,
    /// Scale.
    #[arg(long, default_value = "paper")]
    scale: String,
    /// Run folder (default OUT/runs).
    #[arg(long)]
    runs: Option<PathBuf>,
    /// Array tasks (shards).
    #[arg(long, default_value_t = 8)]
    shards: usize,
    /// Loops at once in each task (its --cpus-per-task).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// SLURM partition.
    #[arg(long)]
    partition: Option<String>,
    /// Time limit of each task (e.g. 01:00:00).
    #[arg(long)]
    time: Option<String>,
    /// At most this many tasks at once (the %M of --array).
    #[arg(long)]
    array_max: Option<usize>,
    /// Submit with sbatch (otherwise only write the scripts).
    #[arg(long)]
    submit: bool,
}

/// Parse `i/n`.
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let (i, n) = s
        .split_once('/')
        .with_context(|| format!("--shard {s}: expected i/n, e.g. 0/4"))?;
    let i: usize = i
        .trim()
        .parse()
        .with_context(|| format!("--shard {s}: the index '{i}' is not a number"))?;
    let n: usize = n
        .trim()
        .parse()
        .with_context(|| format!("--shard {s}: the count '{n}' is not a number"))?;
    if n == 0 || i >= n {
        bail!("--shard {s}: the index must be in 0..{n} and the count ≥ 1");
    }
    Ok((i, n))
}

/// Jobs and threads per job: `jobs` (default all cores) and cores / jobs.
pub fn jobs_and_threads(jobs: Option<usize>) -> Result<(usize, usize)> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = jobs.unwrap_or(cores);
    if jobs == 0 {
        bail!("--jobs must be ≥ 1");
    }
    Ok((jobs, (cores / jobs).max(1)))
}

/// Run a parsed grid into `out` with a progress bar (with ETA); returns the summary.
pub fn run_grid(
    grid: &Grid,
    out: &Path,
    runs: Option<&Path>,
    jobs: Option<usize>,
    shard: Option<(usize, usize)>,
) -> Result<SweepSummary> {
    let (jobs, inner_threads) = jobs_and_threads(jobs)?;
    super::common::default_calibration_cache(
        &runs.map_or_else(|| out.join("runs"), Path::to_path_buf),
    );
    let opts = SweepOptions {
        out: out.to_path_buf(),
        runs: runs.map(Path::to_path_buf),
        jobs,
        inner_threads,
        shard,
    };
    let pb = std::sync::OnceLock::new();
    let t0 = Instant::now();
    let summary = run_sweep(
        grid,
        &opts,
        &|name| {
            eprintln!(
                "sweep {}: calibrating once before the runs, with the configuration of {name} \
                 (minutes at ELT scale; every run reads it from the cache)",
                grid.name
            )
        },
        &|planned, todo| {
            eprintln!(
                "sweep {} ({} scale): {planned} runs in this shard, {} finished before, {todo} to run ({jobs} at once)",
                grid.name,
                grid.scale,
                planned - todo
            );
            let _ = pb.set(progress_bar(todo as u64, &grid.name, "runs"));
        },
        &|name, ok| {
            if let Some(pb) = pb.get() {
                if !ok {
                    pb.println(format!("run failed: {name}"));
                }
                pb.inc(1);
            }
        },
    )?;
    if let Some(pb) = pb.get() {
        pb.finish_and_clear();
    }
    eprintln!(
        "sweep {}: ran {}, skipped {} finished, {} failed, in {:.0} s",
        grid.name,
        summary.ran,
        summary.skipped,
        summary.failed,
        t0.elapsed().as_secs_f64()
    );
    Ok(summary)
}

/// Merge `dir` and write the merged files; errors if a point is missing or failed.
pub fn merge_dir(dir: &Path, runs: Option<&Path>) -> Result<tetrad_experiments::sweep::Merged> {
    let m = merge(dir, runs)?;
    write_merged(dir, &m)?;
    for n in &m.missing {
        eprintln!("missing: {n}");
    }
    for (n, e) in &m.failed {
        eprintln!("failed: {n}: {e}");
    }
    eprintln!(
        "merged {} points into {} (merged.csv, merged.json, summary.md, timings.csv)",
        m.rows.len(),
        dir.display()
    );
    Ok(m)
}

/// `tetrad sweep`.
pub fn run(args: &Args) -> Result<()> {
    match &args.what {
        None => run_cmd(&args.run),
        Some(SweepCommand::Run(r)) => run_cmd(r),
        Some(SweepCommand::Merge(m)) => {
            let merged = merge_dir(&m.dir, m.runs.as_deref())?;
            if !merged.missing.is_empty() || !merged.failed.is_empty() {
                bail!(
                    "{} points missing and {} failed (listed above and in {})",
                    merged.missing.len(),
                    merged.failed.len(),
                    m.dir.join("summary.md").display()
                );
            }
            Ok(())
        }
        Some(SweepCommand::Slurm(s)) => slurm_cmd(s),
    }
}

fn run_cmd(r: &RunArgs) -> Result<()> {
    let (Some(grid_path), Some(out)) = (&r.grid, &r.out) else {
        bail!("tetrad sweep: give GRID.toml and --out DIR");
    };
    let shard = r.shard.as_deref().map(parse_shard).transpose()?;
    let grid = Grid::load(grid_path, &r.scale)?;
    let summary = run_grid(&grid, out, r.runs.as_deref(), r.jobs, shard)?;
    println!("{}", serde_json::to_string(&summary)?);
    if !r.no_merge && shard.is_none() {
        merge_dir(out, r.runs.as_deref())?;
    }
    if summary.failed > 0 {
        bail!(
            "{} runs failed (their errors are in the run folder as HASH.error.json)",
            summary.failed
        );
    }
    Ok(())
}

fn slurm_cmd(s: &SlurmArgs) -> Result<()> {
    // Check the grid (keys, scale) and claim the folder before anything is submitted.
    let grid = Grid::load(&s.grid, &s.scale)?;
    let points = grid.expand()?;
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let opts = SlurmOptions {
        binary: std::env::current_exe().context("locating the tetrad executable")?,
        grid: abs(&s.grid),
        out: abs(&s.out),
        runs: s.runs.as_deref().map(abs),
        scale: Some(s.scale.clone()),
        shards: s.shards,
        jobs: s.jobs,
        partition: s.partition.clone(),
        time: s.time.clone(),
        array_max: s.array_max,
        job_name: format!("tetrad-{}", grid.name),
    };
    let sweep_opts = SweepOptions {
        out: opts.out.clone(),
        runs: opts.runs.clone(),
        jobs: 1,
        inner_threads: 1,
        shard: None,
    };
    opts.validate()?;
    tetrad_experiments::sweep::claim_folder(&grid, &points, &sweep_opts)?;
    let (array, merge) = write_scripts(&opts)?;
    eprintln!(
        "wrote {} ({} tasks) and {}",
        array.display(),
        s.shards,
        merge.display()
    );
    if s.submit {
        let (a, m) = submit(&array, &merge)?;
        eprintln!("submitted job array {a} and merge job {m} (runs after the array)");
        println!("{a} {m}");
    }
    Ok(())
}
