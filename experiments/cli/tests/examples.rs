//! The example files of `examples/` (listed in `examples/README.md`), each run through the
//! `tetrad` binary with the command the README gives, at a small scale, asserting that the file
//! took effect: the fast loop-mode filter config equals its command-line options bit for bit,
//! the α tables and the per-mode α file are the scheme the run records, the gains file gives the
//! run's final gains, and the grid sweeps at its `tiny` scale. A last test checks that every file
//! of `examples/` is listed in its README and used by a test.

mod common;

use std::path::{Path, PathBuf};

use common::{json, nums, repo, run_ok, s};

/// A TOML file of `examples/` (repository-relative path), parsed.
fn example_toml(rel: &str) -> toml::Table {
    let path = repo().join(rel);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{rel}: {e}"));
    toml::from_str(&text).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// A TOML array of numbers (integers or floats) as f64.
fn toml_nums(v: &toml::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| {
            x.as_float()
                .or_else(|| x.as_integer().map(|i| i as f64))
                .unwrap_or_else(|| panic!("not a number: {x}"))
        })
        .collect()
}

/// A short `tetrad simulate` (40 steps, 10 discarded) with `extra` options; returns its JSON.
fn simulate(dir: &Path, name: &str, extra: &[&str]) -> serde_json::Value {
    let out = dir.join(format!("{name}.json"));
    let mut args = vec!["simulate", "--iterations", "40", "--discard", "10"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", s(&out)]);
    run_ok(&args);
    json(&out)
}

/// `examples/filters/loop-fast.toml` with `tetrad denoise --config` on the shipped 200-frame
/// loop stack equals the same command with the equivalent loop options, bit for bit, and is not
/// the per-frame filter's output (the loop keys took effect).
#[test]
fn loop_fast_filter_config_equals_its_options() {
    let file = "examples/filters/loop-fast.toml";
    let t = example_toml(file);
    assert_eq!(t["temporal"].as_integer(), Some(7));
    assert_eq!(t["loop_rotate"].as_bool(), Some(true));
    assert_eq!(t["loop_refresh"].as_integer(), Some(6));
    assert_eq!(t["loop_sigma_refresh"].as_integer(), Some(20));
    assert_eq!(t["alpha"].as_float(), Some(1.75));

    let dir = tempfile::tempdir().unwrap();
    let input = "data/loop-vlt/frames_mag15_loop200.npy";
    let (by_file, by_flags, per_frame) = (
        dir.path().join("config.npy"),
        dir.path().join("flags.npy"),
        dir.path().join("per-frame.npy"),
    );
    run_ok(&["denoise", input, s(&by_file), "--config", file]);
    run_ok(&[
        "denoise",
        input,
        s(&by_flags),
        "--temporal",
        "7",
        "--loop-rotate",
        "--loop-mode",
        "6",
        "--loop-sigma-refresh",
        "20",
    ]);
    run_ok(&["denoise", input, s(&per_frame)]);
    let (a, b, c) = (
        std::fs::read(&by_file).unwrap(),
        std::fs::read(&by_flags).unwrap(),
        std::fs::read(&per_frame).unwrap(),
    );
    let f = tetrad_experiments::npy::read_frames(&by_file).unwrap();
    assert_eq!(f.data.dim(), (200, 48, 48), "{file}: output shape");
    assert!(f.data.iter().all(|v| v.is_finite()));
    assert!(a == b, "{file}: not the options' output bit for bit");
    assert_eq!(a.len(), c.len());
    assert!(
        a != c,
        "{file}: the per-frame filter's output (loop keys ignored)"
    );
}

/// The α tables by flux and by magnitude with `tetrad simulate --denoise paper
/// --alpha-scheme table:FILE`: the run's processor is the table, and the recorded filter config
/// holds the file's axis and points.
#[test]
fn alpha_table_files_are_the_runs_scheme() {
    let dir = tempfile::tempdir().unwrap();
    for (file, by, mag) in [
        ("examples/alpha/table-flux.toml", "flux", "16"),
        ("examples/alpha/table-magnitude.toml", "magnitude", "15.5"),
    ] {
        let t = example_toml(file);
        assert_eq!(t["by"].as_str(), Some(by), "{file}");
        let points: Vec<Vec<f64>> = t["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(toml_nums)
            .collect();
        assert!(points.len() >= 2, "{file}");
        let spec = format!("table:{file}");
        let r = simulate(
            dir.path(),
            by,
            &["--mag", mag, "--denoise", "paper", "--alpha-scheme", &spec],
        );
        assert_eq!(
            r["processor"].as_str(),
            Some(format!("paper(table({by}))").as_str()),
            "{file}"
        );
        let scheme = &r["denoise"]["alpha_scheme"];
        assert_eq!(scheme["kind"], "table", "{file}");
        assert_eq!(scheme["by"], by, "{file}");
        let recorded: Vec<Vec<f64>> = scheme["points"]
            .as_array()
            .unwrap_or_else(|| panic!("{file}: no points in {scheme}"))
            .iter()
            .map(nums)
            .collect();
        assert_eq!(recorded, points, "{file}");
        assert!(!r["diverged"].as_bool().unwrap(), "{file}: diverged");
    }
}

/// The per-mode α file (20 modes) with `tetrad simulate --mag 16 --modes 20 --denoise paper
/// --alpha-scheme per-mode:FILE`: the run's processor is the per-mode scheme with the file's
/// α_k, on 20 modes.
#[test]
fn per_mode_alpha_file_is_the_runs_scheme() {
    let file = "examples/alpha/per-mode-20.toml";
    let alphas = toml_nums(&example_toml(file)["alphas"]);
    assert_eq!(alphas.len(), 20, "{file}");
    let dir = tempfile::tempdir().unwrap();
    let spec = format!("per-mode:{file}");
    let r = simulate(
        dir.path(),
        "per-mode",
        &[
            "--mag",
            "16",
            "--modes",
            "20",
            "--denoise",
            "paper",
            "--alpha-scheme",
            &spec,
        ],
    );
    assert_eq!(r["processor"], "paper(per-mode)");
    assert_eq!(r["modes"], 20);
    let scheme = &r["denoise"]["alpha_scheme"];
    assert_eq!(scheme["kind"], "per_mode");
    assert_eq!(nums(&scheme["alphas"]), alphas);
    assert!(!r["diverged"].as_bool().unwrap());
}

/// The gains file (20 modes) with `tetrad simulate --mag 16 --modes 20 --controller
/// gains:FILE`: the run's final per-mode gains are the file's.
#[test]
fn gains_file_gives_the_final_gains() {
    let file = "examples/gains/gains-20.toml";
    let gains = toml_nums(&example_toml(file)["gains"]);
    assert_eq!(gains.len(), 20, "{file}");
    // not the preset's scalar gain, so the check below cannot pass by the default
    assert!(gains.iter().any(|g| *g != 0.4), "{file}");
    let dir = tempfile::tempdir().unwrap();
    let spec = format!("gains:{file}");
    let r = simulate(
        dir.path(),
        "gains",
        &["--mag", "16", "--modes", "20", "--controller", &spec],
    );
    assert_eq!(r["modes"], 20);
    assert_eq!(nums(&r["final_gains"]), gains);
    assert!(!r["diverged"].as_bool().unwrap());
}

/// `tetrad sweep examples/grids/fast-loop.toml --scale tiny`: every point ran (one magnitude ×
/// three processors × one seed), at the tiny scale's steps, the fast-loop processor with the
/// loop keys of `examples/filters/loop-fast.toml`.
#[test]
fn fast_loop_grid_sweeps_at_tiny_scale() {
    let grid = "examples/grids/fast-loop.toml";
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    run_ok(&[
        "sweep",
        grid,
        "--scale",
        "tiny",
        "--out",
        s(&out),
        "--jobs",
        "2",
    ]);
    let m = json(&out.join("merged.json"));
    assert_eq!(m["grid"], "fast-loop");
    assert_eq!(m["scale"], "tiny");
    assert_eq!(m["missing"].as_array().unwrap().len(), 0, "{m}");
    assert_eq!(m["failed"].as_array().unwrap().len(), 0, "{m}");
    let rows = m["rows"].as_array().unwrap();
    let names: Vec<&str> = rows
        .iter()
        .map(|r| r["processor"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["noisy", "per-frame", "fast-loop"], "{m}");
    let filter = example_toml("examples/filters/loop-fast.toml");
    for row in rows {
        assert_eq!(row["coords"]["run.magnitude"], 16.0, "{row}");
        let run = json(
            &out.join("runs")
                .join(format!("{}.json", row["hash"].as_str().unwrap())),
        );
        assert_eq!(run["config"]["run"]["iterations"], 40, "{row}");
        let d = &run["denoise"];
        match row["processor"].as_str().unwrap() {
            "noisy" => assert!(d.is_null(), "{row}"),
            "per-frame" => assert!(d["temporal"].is_null() && d["loop_refresh"].is_null()),
            _ => {
                for key in [
                    "temporal",
                    "loop_rotate",
                    "loop_refresh",
                    "loop_sigma_refresh",
                ] {
                    let want = serde_json::to_value(&filter[key]).unwrap();
                    assert_eq!(d[key], want, "fast-loop {key}");
                }
            }
        }
    }
    assert!(out.join("summary.md").is_file());
}

/// Every file of `examples/` is listed in `examples/README.md` and used by a test: this file,
/// or the C test script (`capi/tests/c/run.sh`).
#[test]
fn every_example_file_is_listed_and_tested() {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    let root = repo();
    let mut files = Vec::new();
    walk(&root.join("examples"), &mut files);
    let readme = std::fs::read_to_string(root.join("examples/README.md")).unwrap();
    let tests = [
        include_str!("examples.rs").to_string(),
        std::fs::read_to_string(root.join("capi/tests/c/run.sh")).unwrap(),
    ];
    let mut listed = 0;
    for f in files {
        let rel = f.strip_prefix(&root).unwrap().to_str().unwrap().to_string();
        if rel == "examples/README.md" {
            continue;
        }
        let in_readme = rel.strip_prefix("examples/").unwrap();
        assert!(
            readme.contains(in_readme),
            "{rel} is not in examples/README.md"
        );
        assert!(
            tests.iter().any(|t| t.contains(&rel)),
            "{rel} is used by no test"
        );
        listed += 1;
    }
    assert!(listed >= 7, "only {listed} example files");
}
