//! Helpers shared by the CLI integration tests: run the built `tetrad`, read what it wrote.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `tetrad` binary of this build, run from the repository root (the commands' default
/// paths, e.g. `data/oopao-vlt` and `sim/presets/…`, are repository-relative).
pub fn tetrad() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tetrad"));
    c.current_dir(repo());
    c
}

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Run `tetrad args…`, require success; returns the output (stdout, stderr).
pub fn run_ok(args: &[&str]) -> Output {
    let out = tetrad().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "tetrad {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A path as the `&str` a command line takes.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Parse a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A JSON number (panics on anything else, so a missing or null field fails the test).
pub fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// A JSON array of numbers.
pub fn nums(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(num)
        .collect()
}

/// A `.npy` array of rank 2 (e.g. a PSF or a `[steps, modes]` table): its shape and values.
pub fn npy_2d(path: &Path) -> ((usize, usize), Vec<f32>) {
    let f = tetrad_experiments::npy::read_frames(path).unwrap();
    assert!(f.single, "{}: not a 2-D array", path.display());
    let (_, r, c) = f.data.dim();
    ((r, c), f.data.iter().copied().collect())
}

/// Whether a file starts with the PNG signature and holds more than a header.
pub fn is_png(path: &Path) -> bool {
    std::fs::read(path)
        .map(|b| b.len() > 1000 && b.starts_with(b"\x89PNG\r\n\x1a\n"))
        .unwrap_or(false)
}

/// The Maréchal SR at 2.2 µm of a residual RMS (nm): how every result file defines it.
pub fn marechal_2200(rms_nm: f64) -> f64 {
    (-(2.0 * std::f64::consts::PI * rms_nm / 2200.0).powi(2)).exp()
}
