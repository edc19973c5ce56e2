//! Golden outputs: the `tetrad` binary's results on fixed inputs and seeds, compared byte for
//! byte (through a 64-bit FNV-1a digest) with the digests recorded in `tests/golden/golden.txt`.
//!
//! The digests were taken from `main` at commit a5ed3f8, before the refactor of the loop into
//! stages with observers, and guard that refactor and every later one that must keep behaviour:
//! the denoiser (default, α 2.5, the `map` noise model, the fast loop mode), `evaluate`,
//! `simulate` (noisy, paper, tuned, loop mode, CLOSE, OMGI, with PSF and KL-coefficient files),
//! `train-pca` from the loop's recorded frames, a sweep's merged results, and a figure report.
//!
//! Fields that measure time (`ms_per_iteration_median`, `calibration_s`, …) and the keys added
//! since the digests were taken (`ADDED_KEYS`) are removed before digesting; every other byte
//! counts. When an output is meant to change, rerun with
//! `TETRAD_GOLDEN_WRITE=1` and say in the commit why the digests moved.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use tetrad_lab::fnv1a;

/// Keys and CSV columns that hold wall times, removed before digesting.
const TIMING_KEYS: &[&str] = &[
    "ms_per_iteration_median",
    "calibration_s",
    "interaction_matrix_s",
    "wall_s",
    "seconds",
    "elapsed_s",
];

/// Keys added to JSON outputs (and columns added to CSV outputs) after the digests were taken,
/// removed before digesting so that every key the digests cover still guards its bytes: the
/// modal SNR medians of `evaluate`'s scores (issue 21; tested in
/// `tetrad_experiments::reference`) and of a sweep's rows (`merged.json`, and the last column
/// of `merged.csv`; asserted in `tests/sweep.rs`), and the `tetrad` key (version and commit)
/// of every result file.
const ADDED_KEYS: &[&str] = &[
    "modal_snr_median",
    "modal_snr_median_noisy",
    // the tool's version and commit (issue 24; tetrad_experiments::provenance)
    "tetrad",
];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn golden_file() -> PathBuf {
    repo().join("experiments/cli/tests/golden/golden.txt")
}

fn tetrad(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_tetrad"))
        .current_dir(repo())
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tetrad {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn strip_timing(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            for k in TIMING_KEYS.iter().chain(ADDED_KEYS) {
                m.remove(*k);
            }
            for x in m.values_mut() {
                strip_timing(x);
            }
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_timing),
        _ => {}
    }
}

/// The checkout's path as outputs spell it, replaced by `<repo>` in text outputs so that the
/// digests do not depend on where the repository is cloned.
fn repo_spellings() -> Vec<String> {
    let mut v = vec![repo().to_string_lossy().to_string()];
    if let Ok(c) = repo().canonicalize() {
        // the library crates name the data folder from their own manifest directory
        for sub in ["experiments", "sim", "denoise", "bases"] {
            v.push(c.join(sub).join("..").to_string_lossy().to_string());
        }
        v.push(c.to_string_lossy().to_string());
    }
    v.sort_by_key(|s| std::cmp::Reverse(s.len()));
    v
}

/// The bytes of an output as digested: JSON without its timing keys (keys sorted), CSV without
/// its timing columns, anything else as written; the checkout's path replaced in text outputs.
fn normalised(path: &Path) -> Vec<u8> {
    let mut bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let ext = path.extension().and_then(|e| e.to_str());
    if matches!(ext, Some("json" | "csv" | "md"))
        && let Ok(text) = String::from_utf8(bytes.clone())
    {
        let mut text = text;
        for r in repo_spellings() {
            text = text.replace(&r, "<repo>");
        }
        bytes = text.into_bytes();
    }
    match ext {
        Some("json") => {
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            strip_timing(&mut v);
            serde_json::to_vec(&v).unwrap()
        }
        Some("csv") => {
            let text = String::from_utf8(bytes).unwrap();
            let mut lines = text.lines();
            let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
            let keep: Vec<bool> = header
                .iter()
                .map(|h| !TIMING_KEYS.contains(h) && !ADDED_KEYS.contains(h))
                .collect();
            let mut out = String::new();
            for line in std::iter::once(header.join(",").as_str()).chain(lines) {
                let cells: Vec<&str> = line
                    .split(',')
                    .zip(&keep)
                    .filter(|(_, k)| **k)
                    .map(|(c, _)| c)
                    .collect();
                out.push_str(&cells.join(","));
                out.push('\n');
            }
            out.into_bytes()
        }
        _ => bytes,
    }
}

struct Digests {
    dir: tempfile::TempDir,
    map: BTreeMap<String, String>,
}

impl Digests {
    fn path(&self, name: &str) -> String {
        self.dir.path().join(name).to_str().unwrap().to_string()
    }
    fn add(&mut self, name: &str) {
        let p = self.dir.path().join(name);
        let h = fnv1a(&normalised(&p));
        self.map.insert(name.to_string(), format!("{h:016x}"));
    }
}

/// The file names of a folder, sorted.
fn sorted_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    names
}

const LOOP_STACK: &str = "data/loop-vlt/frames_mag15_loop200.npy";
const FAST: &[&str] = &[
    "--temporal",
    "7",
    "--loop-rotate",
    "--loop-mode",
    "6",
    "--loop-sigma-refresh",
    "20",
];

fn denoise_cases(d: &mut Digests) {
    let cases: [(&str, &[&str]); 4] = [
        ("denoise_default.npy", &[]),
        ("denoise_alpha2.5.npy", &["--alpha", "2.5"]),
        ("denoise_map.npy", &["--noise", "map"]),
        ("denoise_fast_loop.npy", FAST),
    ];
    for (name, extra) in cases {
        let out = d.path(name);
        let mut args = vec!["denoise", LOOP_STACK, out.as_str(), "--threads", "2"];
        args.extend_from_slice(extra);
        tetrad(&args);
        d.add(name);
    }
    let out = d.path("evaluate.json");
    tetrad(&["evaluate", "--alphas", "1.75,2.5", "--out", out.as_str()]);
    d.add("evaluate.json");
}

fn simulate_cases(d: &mut Digests) {
    let base = [
        "simulate",
        "--mag",
        "15",
        "--iterations",
        "150",
        "--discard",
        "50",
        "--seed",
        "3",
        "--threads",
        "2",
    ];
    // the tuned profiles as shipped at a5ed3f8, frozen here: the shipped preset may be retuned
    // (it was, with the Wiener stage among the tuner's candidates), the digests guard the code
    let tuned = "experiments/cli/tests/golden/vlt-paper-tuned-a5ed3f8.toml";
    let cases: [(&str, &[&str]); 8] = [
        ("sim_noisy.json", &[]),
        ("sim_paper.json", &["--denoise", "paper"]),
        ("sim_tuned_noisy.json", &["--tuned", tuned]),
        (
            "sim_tuned_paper.json",
            &["--denoise", "paper", "--tuned", tuned],
        ),
        ("sim_fast_loop.json", &["--denoise", "paper"]),
        ("sim_close.json", &["--controller", "close"]),
        ("sim_omgi.json", &["--controller", "omgi"]),
        ("sim_recordings.json", &["--modes", "50"]),
    ];
    for (name, extra) in cases {
        let out = d.path(name);
        let psf = d.path("sim_psf.npy");
        let kl = d.path("sim_kl.npy");
        let mut args: Vec<&str> = base.to_vec();
        args.extend_from_slice(extra);
        if name == "sim_fast_loop.json" {
            args.extend_from_slice(FAST);
        }
        if name == "sim_recordings.json" {
            args.extend_from_slice(&["--psf", psf.as_str(), "--kl-coefficients", kl.as_str()]);
        }
        args.extend_from_slice(&["--out", out.as_str()]);
        tetrad(&args);
        d.add(name);
    }
    d.add("sim_psf.npy");
    d.add("sim_kl.npy");
}

fn train_case(d: &mut Digests) {
    let out = d.path("pca.npz");
    tetrad(&[
        "train-pca",
        "--mags",
        "15",
        "--frames",
        "8",
        "--stride",
        "5",
        "--discard",
        "20",
        "--threads",
        "2",
        "--out",
        out.as_str(),
    ]);
    d.add("pca.npz");
}

const GRID: &str = r#"
name = "fig3"
description = "golden: a tiny fig3-shaped grid"
preset = "vlt-paper"
seeds = [5]
record = { telemetry = true, kl_modes = 0, psf = false }
[set]
"run.iterations" = 120
"run.discard" = 40
[axes]
"telescope.frequency" = [500.0, 1000.0]
"run.magnitude" = [13.0, 16.0]
[[processors]]
name = "noisy"
"#;

fn sweep_case(d: &mut Digests) {
    let grid = d.dir.path().join("grid.toml");
    std::fs::write(&grid, GRID).unwrap();
    let out = d.path("sweep");
    tetrad(&[
        "sweep",
        "run",
        grid.to_str().unwrap(),
        "--out",
        out.as_str(),
        "--jobs",
        "2",
    ]);
    let names: Vec<String> = sorted_names(&d.dir.path().join("sweep"))
        .into_iter()
        .filter(|n| n.starts_with("merged"))
        .collect();
    assert!(!names.is_empty(), "the sweep wrote no merged results");
    for n in names {
        d.add(&format!("sweep/{n}"));
    }
    // the fig3 report from the sweep's merged results and runs
    let sweep_dir = d.dir.path().join("sweep");
    let merged = tetrad_experiments::sweep::merge(&sweep_dir, None).unwrap();
    let exp = tetrad_experiments::figures::find("fig3").unwrap();
    let report = d.dir.path().join("report");
    std::fs::create_dir_all(&report).unwrap();
    (exp.report)(&tetrad_experiments::figures::ReportInput {
        merged: &merged,
        out: &report,
        runs: &sweep_dir.join("runs"),
        scale: "quick",
        measured: &Default::default(),
    })
    .unwrap();
    for n in sorted_names(&report) {
        d.add(&format!("report/{n}"));
    }
}

#[test]
fn outputs_equal_the_golden_digests() {
    let mut d = Digests {
        dir: tempfile::tempdir().unwrap(),
        map: BTreeMap::new(),
    };
    denoise_cases(&mut d);
    simulate_cases(&mut d);
    train_case(&mut d);
    sweep_case(&mut d);
    let text: String = d.map.iter().map(|(k, v)| format!("{k} {v}\n")).collect();
    if std::env::var_os("TETRAD_GOLDEN_WRITE").is_some() {
        std::fs::create_dir_all(golden_file().parent().unwrap()).unwrap();
        std::fs::write(golden_file(), &text).unwrap();
        return;
    }
    let want = std::fs::read_to_string(golden_file()).unwrap();
    let want: BTreeMap<&str, &str> = want.lines().filter_map(|l| l.split_once(' ')).collect();
    let mut bad = Vec::new();
    for (k, v) in &d.map {
        match want.get(k.as_str()) {
            Some(w) if w == v => {}
            Some(w) => bad.push(format!("{k}: {v}, golden {w}")),
            None => bad.push(format!("{k}: {v}, not in the golden file")),
        }
    }
    for k in want.keys() {
        if !d.map.contains_key(*k) {
            bad.push(format!("{k}: golden, not produced"));
        }
    }
    assert!(
        bad.is_empty(),
        "outputs differ from main:\n{}",
        bad.join("\n")
    );
}
