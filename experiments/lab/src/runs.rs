//! The run folder of a sweep and its runner.
//!
//! A run is named by its content hash (16 hex digits) and writes `RUNS/<hash>.json` atomically
//! (a temporary file renamed into place), carrying its name as `sweep_hash`, so a run killed
//! mid-way leaves no file that could pass for a finished one ([`finished`]). A failed run writes
//! `RUNS/<hash>.error.json` instead and is tried again on the next start. [`shard`] gives the
//! disjoint slices of a run list that the tasks of a job array take; [`run_parallel`] runs a
//! list on worker threads, each with its own thread pool, so results depend on neither count.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::{LabError, io};

/// The result file of a run.
pub fn run_path(runs: &Path, hash: &str) -> PathBuf {
    runs.join(format!("{hash}.json"))
}

/// The error file of a failed run.
pub fn error_path(runs: &Path, hash: &str) -> PathBuf {
    runs.join(format!("{hash}.error.json"))
}

/// Whether a finished result of `hash` is there (a JSON that carries its hash).
pub fn finished(runs: &Path, hash: &str) -> bool {
    std::fs::read(run_path(runs, hash))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v.get("sweep_hash").and_then(|h| h.as_str()) == Some(hash))
}

/// Record a finished run: `doc` with its `sweep_hash`, pretty-printed to `RUNS/<hash>.json`
/// atomically; an earlier error file of the run is removed.
pub fn finish_run(runs: &Path, hash: &str, mut doc: serde_json::Value) -> Result<(), LabError> {
    doc["sweep_hash"] = serde_json::json!(hash);
    let path = run_path(runs, hash);
    let text = serde_json::to_string_pretty(&doc).map_err(|e| LabError::Invalid {
        path: path.clone(),
        message: e.to_string(),
    })?;
    tetrad_io::write_bytes_atomic(&path, text.as_bytes()).map_err(io(&path))?;
    let _ = std::fs::remove_file(error_path(runs, hash));
    Ok(())
}

/// Record a failed run: `{ "point": name, "error": message }` in `RUNS/<hash>.error.json`. The
/// error returned is the failure itself (naming the error file), or the write's.
pub fn fail_run(runs: &Path, hash: &str, name: &str, message: String) -> LabError {
    let path = error_path(runs, hash);
    let text = serde_json::json!({ "point": name, "error": message }).to_string();
    match tetrad_io::write_bytes_atomic(&path, text.as_bytes()) {
        Ok(()) => LabError::Invalid { path, message },
        Err(source) => LabError::Io { path, source },
    }
}

/// The unique items of a list (the first of each hash), sorted by hash, and the slice of
/// shard `(i, n)`: the items whose index in that order is `i` modulo `n`.
pub fn shard<T>(
    items: &[T],
    hash: impl Fn(&T) -> &str,
    shard: Option<(usize, usize)>,
) -> Result<Vec<&T>, LabError> {
    let mut unique: BTreeMap<&str, &T> = BTreeMap::new();
    for p in items {
        unique.entry(hash(p)).or_insert(p);
    }
    let (i, n) = shard.unwrap_or((0, 1));
    if n == 0 || i >= n {
        return Err(LabError::Shard { index: i, count: n });
    }
    Ok(unique
        .into_values()
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(_, p)| p)
        .collect())
}

/// What [`run_parallel`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Ran {
    /// Items that succeeded.
    pub ok: usize,
    /// Items that failed.
    pub failed: usize,
}

/// Run `todo` on `jobs` worker threads (at most one per item), each with its own rayon pool of
/// `inner_threads`; `work` runs one item inside its worker's pool and `after(item)` is called
/// after each (from the workers). An item's failure is counted; a failure that `fatal` says is
/// fatal (a file that cannot be written) is returned once every worker has stopped.
pub fn run_parallel<T: Sync, E: Send>(
    todo: &[&T],
    jobs: usize,
    inner_threads: usize,
    work: &(dyn Fn(&T) -> Result<(), E> + Sync),
    fatal: &(dyn Fn(&E) -> bool + Sync),
    after: &(dyn Fn(&T) + Sync),
) -> Result<Ran, PoolOrFatal<E>> {
    let next = AtomicUsize::new(0);
    let jobs = jobs.max(1).min(todo.len().max(1));
    let ran = Mutex::new(Ran::default());
    let first_err: Mutex<Option<PoolOrFatal<E>>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new()
                    .num_threads(inner_threads.max(1))
                    .build()
                {
                    Ok(p) => p,
                    Err(e) => {
                        *first_err.lock().unwrap() = Some(PoolOrFatal::Pool(e.to_string()));
                        return;
                    }
                };
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(item) = todo.get(k) else { break };
                    let result = pool.install(|| work(item));
                    let mut r = ran.lock().unwrap();
                    match result {
                        Ok(()) => r.ok += 1,
                        Err(e) => {
                            r.failed += 1;
                            if fatal(&e) {
                                first_err
                                    .lock()
                                    .unwrap()
                                    .get_or_insert(PoolOrFatal::Fatal(e));
                            }
                        }
                    }
                    drop(r);
                    after(item);
                }
            });
        }
    });
    if let Some(e) = first_err.into_inner().unwrap() {
        return Err(e);
    }
    Ok(ran.into_inner().unwrap())
}

/// Why [`run_parallel`] stopped short.
#[derive(Debug)]
pub enum PoolOrFatal<E> {
    /// A worker's thread pool could not be built.
    Pool(String),
    /// An item failed fatally.
    Fatal(E),
}
