//! Jobs: units of work named by their content hash, run into a run folder and read back.
//!
//! A [`Job`] says its hash, its name (for messages) and how to run; the lab does the rest:
//! [`run_jobs`] keeps the first job of each hash, takes the shard asked for, skips every job
//! already finished ([`crate::runs::finished`]), runs the others on parallel workers (each with
//! its own thread pool) and records each result atomically ([`crate::runs::finish_run`]) or its
//! failure ([`crate::runs::fail_run`]). [`gather`] reads the outcome of every job of a list
//! back, in list order, for a merge.
//!
//! ```
//! use std::path::Path;
//! use tetrad_lab::job::{Job, JobError, JobOptions, Outcome, gather, run_jobs};
//!
//! struct Square { hash: String, x: f64 }
//! impl Job for Square {
//!     fn hash(&self) -> &str { &self.hash }
//!     fn name(&self) -> &str { "square" }
//!     fn run(&self, _runs: &Path) -> Result<serde_json::Value, JobError> {
//!         if self.x < 0.0 {
//!             return Err(JobError::Failed("negative".into()));
//!         }
//!         Ok(serde_json::json!({ "y": self.x * self.x }))
//!     }
//! }
//!
//! let dir = tempfile::tempdir().unwrap();
//! let jobs: Vec<Square> = [(2.0, "a"), (-1.0, "b")]
//!     .iter()
//!     .map(|&(x, h)| Square { hash: h.repeat(16), x })
//!     .collect();
//! let done = run_jobs(&jobs, dir.path(), &JobOptions::default(), &|_, _| {}, &|_, _| {}).unwrap();
//! assert_eq!((done.planned, done.ran, done.failed), (2, 1, 1));
//! let outcomes = gather(&jobs, dir.path());
//! assert!(matches!(&outcomes[0], Outcome::Done(doc) if doc["y"] == 4.0));
//! assert!(matches!(&outcomes[1], Outcome::Failed(e) if e == "negative"));
//! // a second start skips the finished job and tries the failed one again
//! let again = run_jobs(&jobs, dir.path(), &JobOptions::default(), &|_, _| {}, &|_, _| {}).unwrap();
//! assert_eq!((again.skipped, again.ran, again.failed), (1, 0, 1));
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::runs::{PoolOrFatal, error_path, fail_run, finish_run, finished, run_path};
use crate::{LabError, io};

/// Why a job did not give a result.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The job itself failed: recorded in `RUNS/<hash>.error.json`, tried again next start.
    #[error("{0}")]
    Failed(String),
    /// A file of the job could not be written (a side file beside its result).
    #[error(transparent)]
    Lab(#[from] LabError),
}

/// A unit of work named by its content hash.
pub trait Job: Sync {
    /// The content hash (16 hex digits) that names the job's result, `RUNS/<hash>.json`.
    fn hash(&self) -> &str;
    /// A name for messages and error files (need not be unique: jobs of one hash share a run).
    fn name(&self) -> &str;
    /// Run: the result document (the lab adds `sweep_hash` and writes it). Side files (an
    /// image) are the job's to write into `runs`, atomically, named after its hash.
    fn run(&self, runs: &Path) -> Result<serde_json::Value, JobError>;
}

/// How [`run_jobs`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JobOptions {
    /// Concurrent jobs (worker threads).
    pub jobs: usize,
    /// Threads inside each job (its worker's rayon pool).
    pub inner_threads: usize,
    /// `(i, n)`: run the i-th of n slices of the unique jobs sorted by hash.
    pub shard: Option<(usize, usize)>,
}

impl Default for JobOptions {
    fn default() -> Self {
        JobOptions {
            jobs: 1,
            inner_threads: 1,
            shard: None,
        }
    }
}

/// What [`run_jobs`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobSummary {
    /// Unique jobs in this shard.
    pub planned: usize,
    /// Already finished at the start (not redone).
    pub skipped: usize,
    /// Run now.
    pub ran: usize,
    /// Failed now (an `.error.json` each).
    pub failed: usize,
}

/// Run `jobs` (the first of each hash, the slice `opts.shard`, the unfinished ones) into the
/// run folder `runs`, which is created. `on_plan(unique in shard, to run)` is called once
/// before the first job, `tick(job, finished)` after each (from the workers). A job's failure
/// is counted and recorded; a result or error file that cannot be written stops the run once
/// the workers have stopped, and is returned. Results depend on neither thread count.
pub fn run_jobs<J: Job>(
    jobs: &[J],
    runs: &Path,
    opts: &JobOptions,
    on_plan: &dyn Fn(usize, usize),
    tick: &(dyn Fn(&J, bool) + Sync),
) -> Result<JobSummary, LabError> {
    let mine = crate::runs::shard(jobs, |j| j.hash(), opts.shard)?;
    std::fs::create_dir_all(runs).map_err(io(runs))?;
    let todo: Vec<&J> = mine
        .iter()
        .copied()
        .filter(|j| !finished(runs, j.hash()))
        .collect();
    on_plan(mine.len(), todo.len());
    let hold = hold_after();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let ran = crate::runs::run_parallel(
        &todo,
        opts.jobs,
        opts.inner_threads,
        &|j: &J| {
            if let Some(n) = hold {
                while done.load(std::sync::atomic::Ordering::SeqCst) >= n {
                    std::thread::sleep(std::time::Duration::from_millis(100));
                }
            }
            let r = run_one(j, runs);
            done.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            r
        },
        &|e: &LabError| matches!(e, LabError::Io { .. }),
        &|j: &J| tick(j, finished(runs, j.hash())),
    )
    .map_err(|e| match e {
        PoolOrFatal::Fatal(e) => e,
        PoolOrFatal::Pool(message) => LabError::Invalid {
            path: runs.to_path_buf(),
            message: format!("thread pool: {message}"),
        },
    })?;
    Ok(JobSummary {
        planned: mine.len(),
        skipped: mine.len() - todo.len(),
        ran: ran.ok,
        failed: ran.failed,
    })
}

/// The environment variable of the interrupted-run test hook: with `TETRAD_TEST_HOLD_AFTER=N`,
/// once N runs of a [`run_jobs`] call have ended, its workers start no other run and wait until
/// the process is killed (the runs under way finish). The kill-and-resume test kills a sweep
/// there, so that it can never finish first. Unset (or not a number): no effect.
pub const HOLD_AFTER_ENV: &str = "TETRAD_TEST_HOLD_AFTER";

fn hold_after() -> Option<usize> {
    std::env::var(HOLD_AFTER_ENV).ok()?.trim().parse().ok()
}

/// Run one job and record its result or its failure.
fn run_one<J: Job>(job: &J, runs: &Path) -> Result<(), LabError> {
    match job.run(runs) {
        Ok(doc) => finish_run(runs, job.hash(), doc),
        Err(JobError::Failed(message)) => Err(fail_run(runs, job.hash(), job.name(), message)),
        Err(JobError::Lab(e)) => Err(e),
    }
}

/// What a run folder holds for one job.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Its result document.
    Done(serde_json::Value),
    /// Its run failed: the recorded error.
    Failed(String),
    /// Neither (not run yet, or killed mid-way).
    Missing,
}

/// The outcome of every job of `jobs`, in order, from the run folder `runs` (a result read once
/// per hash).
pub fn gather<J: Job>(jobs: &[J], runs: &Path) -> Vec<Outcome> {
    let mut done: BTreeMap<&str, Option<serde_json::Value>> = BTreeMap::new();
    jobs.iter()
        .map(|j| {
            let doc = done
                .entry(j.hash())
                .or_insert_with(|| {
                    finished(runs, j.hash())
                        .then(|| read_value(&run_path(runs, j.hash())))
                        .flatten()
                })
                .clone();
            match doc {
                Some(doc) => Outcome::Done(doc),
                None => match read_value(&error_path(runs, j.hash())) {
                    Some(e) => Outcome::Failed(
                        e.get("error")
                            .and_then(|x| x.as_str())
                            .unwrap_or("?")
                            .to_string(),
                    ),
                    None => Outcome::Missing,
                },
            }
        })
        .collect()
}

fn read_value(path: &Path) -> Option<serde_json::Value> {
    let bytes = std::fs::read(path).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// A CSV cell: quoted (with doubled quotes) when it holds a comma, a quote or a newline.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Write `files` (name, text) into `dir`, each atomically.
pub fn write_files(dir: &Path, files: &[(&str, String)]) -> Result<(), LabError> {
    for (name, text) in files {
        let p = dir.join(name);
        tetrad_io::write_bytes_atomic(&p, text.as_bytes()).map_err(io(&p))?;
    }
    Ok(())
}
