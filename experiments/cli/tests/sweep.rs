//! The sweep runner end to end through the `tetrad` binary: a sweep killed (SIGKILL) while runs
//! are writing resumes without redoing a finished run, and its merged results equal those of an
//! uninterrupted sweep bit for bit, and those of a sweep that calibrates every loop afresh
//! (`--calibration-cache off`); bad grids and options are clear errors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

const GRID: &str = r#"
name = "resume-test"
seeds = [1, 11]
record = { telemetry = true }
[set]
"run.iterations" = 40
"run.discard" = 10
[axes]
"run.magnitude" = [12.0, 15.0, 16.0]
[[processors]]
name = "noisy"
[[processors]]
name = "denoised"
denoise = true
set = { "denoise.alpha" = 1.75 }
"#;

fn tetrad() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tetrad"))
}

/// Finished run files (`<16 hex>.json`) with their modification times.
fn finished(runs: &Path) -> BTreeMap<String, SystemTime> {
    let mut m = BTreeMap::new();
    if let Ok(rd) = std::fs::read_dir(runs) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.len() == 21 && name.ends_with(".json") && !name.contains("error") {
                m.insert(name, e.metadata().unwrap().modified().unwrap());
            }
        }
    }
    m
}

fn summary(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no summary line in:\n{text}"));
    serde_json::from_str(line).unwrap()
}

fn sweep(grid: &Path, out: &Path) -> std::process::Output {
    tetrad()
        .args(["sweep", "run"])
        .arg(grid)
        .arg("--out")
        .arg(out)
        .args(["--jobs", "2"])
        .output()
        .unwrap()
}

#[test]
fn killed_sweep_resumes_bit_for_bit_and_redoes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = tmp.path().join("grid.toml");
    std::fs::write(&grid, GRID).unwrap();
    let whole: PathBuf = tmp.path().join("whole");
    let cut: PathBuf = tmp.path().join("cut");

    // Uninterrupted.
    let o = sweep(&grid, &whole);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        e.matches("calibrating once before the runs").count(),
        1,
        "{e}"
    );
    let s = summary(&o.stdout);
    assert_eq!(s["planned"], 12);
    assert_eq!(s["ran"], 12);

    // Interrupted: SIGKILL once 3 runs are finished (and the other worker's run may be under
    // way). The hold hook keeps the sweep from starting more runs after 3, so it cannot finish
    // before the kill however fast the machine (the kill follows progress, not a time).
    let mut child = tetrad()
        .env("TETRAD_TEST_HOLD_AFTER", "3")
        .args(["sweep", "run"])
        .arg(&grid)
        .arg("--out")
        .arg(&cut)
        .args(["--jobs", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let runs = cut.join("runs");
    let t0 = Instant::now();
    while finished(&runs).len() < 3 {
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "no runs finished in 10 minutes"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = finished(&runs);
    // 3 finished, plus at most the run the other worker had started (jobs = 2)
    assert!(
        (3..=4).contains(&before.len()),
        "{} runs finished before the kill",
        before.len()
    );
    // Whatever the kill left is either a finished result or a temporary file, never a
    // `<hash>.json` that does not parse.
    for name in before.keys() {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(runs.join(name)).unwrap()).unwrap();
        assert_eq!(
            v["sweep_hash"].as_str().unwrap(),
            name.trim_end_matches(".json")
        );
    }

    // Resume.
    let o = sweep(&grid, &cut);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&o.stdout);
    assert_eq!(s["skipped"], before.len() as u64, "{s}");
    assert_eq!(s["ran"], 12 - before.len() as u64, "{s}");
    let after = finished(&runs);
    for (name, t) in &before {
        assert_eq!(after.get(name), Some(t), "{name} was redone");
    }
    assert_eq!(after.len(), 12);
    // The grid records telemetry, so every row carries the modal SNR (last column, a positive
    // number) beside the modal gain, and the summary shows it.
    let csv = std::fs::read_to_string(whole.join("merged.csv")).unwrap();
    let mut lines = csv.lines();
    assert!(lines.next().unwrap().ends_with(",modal_snr_median"));
    for line in lines {
        let snr: f64 = line.rsplit(',').next().unwrap().parse().unwrap();
        assert!(snr.is_finite() && snr > 0.0, "{line}");
    }
    let md = std::fs::read_to_string(whole.join("summary.md")).unwrap();
    assert!(md.contains("modal SNR"), "{md}");
    for f in ["merged.csv", "merged.json"] {
        let a = std::fs::read(whole.join(f)).unwrap();
        let b = std::fs::read(cut.join(f)).unwrap();
        assert!(
            a == b,
            "{f} differs between the whole and the resumed sweep"
        );
    }
    // The sweeps kept their calibrations in RUNS/calibration: one file for the grid (the
    // magnitudes' Table-2 modes share the key). Without the cache (`--calibration-cache off`,
    // every loop calibrated afresh) the merged results are the same bytes.
    let bins = |runs: &Path| -> usize {
        std::fs::read_dir(runs.join("calibration")).map_or(0, |d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().ends_with(".bin"))
                .count()
        })
    };
    assert_eq!(bins(&whole.join("runs")), 1);
    assert_eq!(bins(&runs), 1);
    let fresh = tmp.path().join("fresh");
    let o = tetrad()
        .args(["sweep", "run"])
        .arg(&grid)
        .arg("--out")
        .arg(&fresh)
        .args(["--jobs", "2", "--calibration-cache", "off"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!fresh.join("runs/calibration").exists());
    // timings.csv says where each run's calibration came from: without the cache every run
    // calibrated; with it, the sweep calibrated the grid's one key before the runs (with the
    // configuration of the most modes, mag 12's) and every run read it.
    let sources = |dir: &Path| -> Vec<String> {
        let t = std::fs::read_to_string(dir.join("timings.csv")).unwrap();
        let mut lines = t.lines();
        assert_eq!(
            lines.next().unwrap(),
            "name,ms_per_step,calibration_s,calibration"
        );
        lines
            .map(|l| l.rsplit(',').next().unwrap().to_string())
            .collect()
    };
    assert!(sources(&fresh).iter().all(|s| s == "fresh"));
    let s = sources(&whole);
    assert_eq!(s.len(), 12);
    assert!(s.iter().all(|s| s == "cached"), "{s:?}");
    for f in ["merged.csv", "merged.json"] {
        assert!(
            std::fs::read(whole.join(f)).unwrap() == std::fs::read(fresh.join(f)).unwrap(),
            "{f} differs between the cached and the fresh calibrations"
        );
    }
    // A third start runs nothing.
    let o = sweep(&grid, &cut);
    assert_eq!(summary(&o.stdout)["ran"], 0);
    // Merge alone gives the same files.
    let o = tetrad()
        .args(["sweep", "merge"])
        .arg(&cut)
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_eq!(
        std::fs::read(whole.join("merged.csv")).unwrap(),
        std::fs::read(cut.join("merged.csv")).unwrap()
    );

    // Another grid on the same folder is an error naming the folder's grid record.
    let other = tmp.path().join("other.toml");
    std::fs::write(&other, GRID.replace("resume-test", "another")).unwrap();
    let o = sweep(&other, &cut);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("grid.json") && e.contains("resume-test"), "{e}");

    // A merge of a folder with a missing run names the point and fails.
    let victim = after.keys().next().unwrap();
    std::fs::remove_file(runs.join(victim)).unwrap();
    let o = tetrad()
        .args(["sweep", "merge"])
        .arg(&cut)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("missing: magnitude="), "{e}");
}

fn fails_with(args: &[&str], grid: Option<&str>, want: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let mut cmd = tetrad();
    cmd.args(args);
    if let Some(g) = grid {
        let p = tmp.path().join("g.toml");
        std::fs::write(&p, g).unwrap();
        cmd.arg(&p).arg("--out").arg(tmp.path().join("out"));
    }
    let o = cmd.output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{:?}", o);
    let e = String::from_utf8_lossy(&o.stderr);
    for w in want {
        assert!(e.contains(w), "'{w}' not in: {e}");
    }
}

#[test]
fn bad_grids_and_options_are_clear_errors() {
    let base = "name = \"x\"\nseeds = [1]\n[set]\n\"run.iterations\" = 20\n\"run.discard\" = 5\n";
    fails_with(
        &["sweep", "run"],
        Some(&format!("{base}[axes]\n\"run.magnitdue\" = [1.0]\n")),
        &["run.magnitdue"],
    );
    fails_with(
        &["sweep", "run"],
        Some(&format!("{base}[axes]\n\"run.magnitude\" = []\n")),
        &["run.magnitude", "empty axis"],
    );
    fails_with(
        &["sweep", "run"],
        Some(&format!("{base}[axes]\n\"detector.ron\" = [inf]\n")),
        &["detector.ron", "non-finite"],
    );
    fails_with(
        &["sweep", "run", "--shard", "2/2"],
        Some(base),
        &["--shard 2/2", "0..2"],
    );
    fails_with(
        &["sweep", "run", "--shard", "0/0"],
        Some(base),
        &["--shard 0/0"],
    );
    fails_with(
        &["sweep", "run", "--scale", "huge"],
        Some(base),
        &["no scale 'huge'"],
    );
    fails_with(
        &["experiment", "no-such-figure", "--out", "x"],
        None,
        &["unknown experiment"],
    );
}

#[test]
fn control_cases_come_back_from_the_run_cache_bit_for_bit() {
    use tetrad_experiments::control::{LoopCase, run_cases_cached};
    let mut cfg = tetrad_experiments::loop_run::load_config("vlt-paper", None).unwrap();
    cfg.run.iterations = 30;
    cfg.run.discard = 10;
    cfg.run.magnitude = 15.0;
    let cases = vec![
        LoopCase {
            label: "noisy".into(),
            config: cfg.clone(),
            denoise: None,
            telemetry: true,
            kl_modes: Some(20),
        },
        LoopCase {
            label: "denoised".into(),
            config: cfg,
            denoise: Some(tetrad_denoise::DenoiseConfig::default()),
            telemetry: true,
            kl_modes: None,
        },
    ];
    let tmp = tempfile::tempdir().unwrap();
    let fresh: Vec<_> = run_cases_cached(&cases, Some(tmp.path()), &|| {})
        .into_iter()
        .map(Result::unwrap)
        .collect();
    let files = std::fs::read_dir(tmp.path()).unwrap().count();
    assert_eq!(files, 2);
    let stamp: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().modified().unwrap())
        .collect();
    let again: Vec<_> = run_cases_cached(&cases, Some(tmp.path()), &|| {})
        .into_iter()
        .map(Result::unwrap)
        .collect();
    let stamp2: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().modified().unwrap())
        .collect();
    assert_eq!(stamp, stamp2, "a cached case was run again");
    for (a, b) in fresh.iter().zip(&again) {
        assert_eq!(a.label, b.label);
        assert_eq!(a.result, b.result);
        assert_eq!(
            a.modal_gain.map(f64::to_bits),
            b.modal_gain.map(f64::to_bits)
        );
        assert_eq!(a.kl_variance, b.kl_variance);
    }
    assert!(fresh[0].kl_variance.as_ref().is_some_and(|v| v.len() == 20));
}
