//! The lab's content-addressed cache ([`tetrad_lab::cached`]) for the studies' fallible units
//! of work (errors as `anyhow`).

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

/// [`tetrad_lab::cached`] with `anyhow` errors: with a run folder, the value of `compute` is
/// kept in `RUNS/<kind>-<hash>.json` and read back instead of computed when present.
pub fn cached<K: Serialize, T: Serialize + DeserializeOwned>(
    runs: Option<&Path>,
    kind: &str,
    key: &K,
    compute: impl FnOnce() -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    tetrad_lab::cached(runs, kind, key, compute)
}
