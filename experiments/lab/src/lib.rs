//! # tetrad-lab
//!
//! The lab of tetrad: the machinery of experiments that does not depend on what is run. It knows
//! no tetrad type — no loop, no denoiser — only names (content hashes), JSON values and files:
//!
//! - [`fnv1a`] / [`hex_hash`]: the 64-bit FNV-1a content hash every run is named by;
//! - [`cached`]: the content-addressed cache of one unit of work (`RUNS/<kind>-<hash>.json`),
//!   written atomically and read back instead of recomputed;
//! - [`grid`]: the generic part of a grid file (scales, axes of lists or ranges, dotted-key
//!   overrides, seeds, the cartesian product);
//! - [`job`]: the [`job::Job`] trait and [`job::run_jobs`], which runs a list of jobs into a run
//!   folder (unique by hash, a shard of them, finished ones skipped, on parallel workers), and
//!   [`job::gather`], which reads their outcomes back for a merge;
//! - [`runs`]: the run folder of a sweep (`RUNS/<hash>.json`, `.error.json`), what counts as
//!   finished, the shards of a run list, and the parallel runner (workers, each with its own
//!   thread pool);
//! - [`slurm`]: SLURM job-array scripts that run the shards of a sweep on a cluster;
//! - [`claims`]: the claim checker — numbers in a report's prose recomputed from the committed
//!   raw data (`results/claims.toml`, checked by this crate's `tests/claims.rs`).
//!
//! The studies (`tetrad-experiments`) say what a run is (a closed loop of a resolved grid
//! point) and how its result is read; the lab runs, names, resumes and spreads them.
#![warn(missing_docs)]

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

pub mod claims;
pub mod grid;
pub mod job;
pub mod runs;
pub mod slurm;

/// Errors of the lab; each names the file or the option.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A file or value holds something else than expected.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A grid file does not parse.
    #[error("grid {file}: {message}")]
    Parse {
        /// Grid file (or source name).
        file: String,
        /// What is wrong.
        message: String,
    },
    /// A key of a grid file is wrong.
    #[error("grid {file}: key '{key}': {message}")]
    Key {
        /// Grid file.
        file: String,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// `--shard` out of range.
    #[error("--shard {index}/{count}: the index must be in 0..{count} and the count ≥ 1")]
    Shard {
        /// Index.
        index: usize,
        /// Count.
        count: usize,
    },
}

pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LabError + '_ {
    move |source| LabError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub use tetrad_io::fnv1a;

/// [`fnv1a`] as 16 hex digits: the name of a run.
pub fn hex_hash(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a(bytes))
}

/// A cached unit of work: with a run folder, the value of `compute` is kept in
/// `RUNS/<kind>-<hash>.json` (FNV-1a of `kind` and the key's JSON), written atomically, and read
/// back instead of computed when present; without one, `compute` runs. Experiments that are not
/// grids (the control experiment's loop cases, compare-noise's and compare-bases' model runs)
/// resume through this.
pub fn cached<K, T, E>(
    runs: Option<&Path>,
    kind: &str,
    key: &K,
    compute: impl FnOnce() -> Result<T, E>,
) -> Result<T, E>
where
    K: Serialize,
    T: Serialize + DeserializeOwned,
    E: From<LabError>,
{
    let Some(runs) = runs else { return compute() };
    let invalid = |message: String| LabError::Invalid {
        path: runs.to_path_buf(),
        message,
    };
    let key_text = serde_json::to_string(key).map_err(|e| invalid(e.to_string()))?;
    let text = format!("{kind}:{key_text}");
    let hash = hex_hash(text.as_bytes());
    let path = runs.join(format!("{kind}-{hash}.json"));
    if let Ok(bytes) = std::fs::read(&path)
        && let Ok(doc) = serde_json::from_slice::<serde_json::Value>(&bytes)
        && doc.get("sweep_hash").and_then(|h| h.as_str()) == Some(hash.as_str())
        && let Some(v) = doc.get("value")
        && let Ok(v) = serde_json::from_value::<T>(v.clone())
    {
        return Ok(v);
    }
    let v = compute()?;
    std::fs::create_dir_all(runs).map_err(io(runs))?;
    let doc = serde_json::json!({ "sweep_hash": hash, "kind": kind, "value": &v });
    let text = serde_json::to_string(&doc).map_err(|e| invalid(e.to_string()))?;
    tetrad_io::write_bytes_atomic(&path, text.as_bytes()).map_err(io(&path))?;
    Ok(v)
}
