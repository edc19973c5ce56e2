//! The papercuts a new user met in the first hour (issue 24), one test each: what the command
//! said before is in each test's comment, what it must say now is asserted.

mod common;

use common::{json, s, tetrad};

fn fails(args: &[&str]) -> String {
    let out = tetrad().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} succeeded: {err}");
    err
}

/// Before: clap's "to pass '-1' as a value, use '-- -1'" (which did not work either). Now the
/// value reaches the option's own check.
#[test]
fn a_negative_alpha_gets_the_options_own_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.npy");
    let err = fails(&[
        "denoise",
        "--alpha",
        "-1",
        "data/oopao-vlt/frames_mag16_noisy_i8.npy",
        s(&out),
    ]);
    assert!(err.contains("'alpha'") && err.contains("-1"), "{err}");
    assert!(!err.contains("-- -1"), "{err}");
}

/// Before: "nope.npy: No such file or directory (os error 2): No such file or directory (os
/// error 2)"; a missing output folder: "… at path \"/x/.tmp4O0y8r\"" (the temporary name).
#[test]
fn io_errors_say_it_once_and_name_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let err = fails(&["denoise", "nope.npy", s(&dir.path().join("o.npy"))]);
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    let missing = dir.path().join("no-such-folder/o.npy");
    let err = fails(&[
        "denoise",
        "data/oopao-vlt/frames_mag16_noisy_i8.npy",
        s(&missing),
    ]);
    assert!(
        err.contains("no-such-folder") && err.contains("does not exist"),
        "{err}"
    );
    assert!(
        !err.contains("no-such-folder/.tmp") && !err.contains(".tmp-o.npy"),
        "{err}"
    );
}

/// Before: every atomically written output was mode 0600 whatever the umask. Now outputs are
/// created as any file of the process (here compared with one `std::fs::write` makes).
#[cfg(unix)]
#[test]
fn outputs_follow_the_umask() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("plain");
    std::fs::write(&plain, b"x").unwrap();
    let npy = dir.path().join("o.npy");
    let fits = dir.path().join("o.fits");
    let res = dir.path().join("r.json");
    common::run_ok(&[
        "denoise",
        "data/oopao-vlt/frames_mag16_noisy_i8.npy",
        s(&npy),
    ]);
    common::run_ok(&[
        "denoise",
        "data/oopao-vlt/frames_mag16_noisy_i8.npy",
        s(&fits),
    ]);
    common::run_ok(&[
        "evaluate",
        "--mags",
        "16",
        "--alphas",
        "1.75",
        "--out",
        s(&res),
    ]);
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    for p in [&npy, &fits, &res] {
        assert_eq!(mode(p), mode(&plain), "{}", p.display());
    }
}

/// Before: `Usage: tetrad-experiments …` in a figure experiment's help.
#[test]
fn figure_help_names_the_command() {
    let out = tetrad()
        .args(["experiment", "fig4", "--help"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(text.contains("Usage: tetrad experiment fig4"), "{text}");
    assert!(!text.contains("tetrad-experiments"), "{text}");
}

/// Before: `evaluate --alpha 3` beside the default `--alphas` was silently ignored.
#[test]
fn evaluate_refuses_alpha_beside_alphas() {
    let err = fails(&["evaluate", "--alpha", "3"]);
    assert!(err.contains("--alphas 3"), "{err}");
}

/// Before: the `gat` summary printed "sigma mean 1.0000 e-" (the stabilised domain's 1).
#[test]
fn the_gat_summary_does_not_print_electrons() {
    let dir = tempfile::tempdir().unwrap();
    let out = tetrad()
        .args([
            "denoise",
            "--noise",
            "gat",
            "data/oopao-vlt/frames_mag16_noisy_i8.npy",
            s(&dir.path().join("o.npy")),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("variance-stabilised"), "{err}");
    assert!(!err.contains("sigma mean 1.0000 e-"), "{err}");
}

/// Before: the shipped int8 stacks (and any integer detector frames) were refused by the CLI
/// ("dtype |i1 is not supported here"). Now they are read as numpy's `astype(float32)` reads
/// them: the output equals that of the same frames stored as float32.
#[test]
fn integer_frames_denoise_as_their_float32_copy() {
    let dir = tempfile::tempdir().unwrap();
    let i8_path = common::repo().join("data/oopao-vlt/frames_mag16_noisy_i8.npy");
    // the same frames as int16 (big-endian) and float32, written by hand
    let bytes = std::fs::read(&i8_path).unwrap();
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let data = &bytes[10 + header_len..];
    let npy = |descr: &str, payload: &[u8]| -> Vec<u8> {
        let mut h =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': (200, 48, 48), }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(payload);
        out
    };
    let i16_be: Vec<u8> = data
        .iter()
        .flat_map(|&b| (b as i8 as i16).to_be_bytes())
        .collect();
    let f32_le: Vec<u8> = data
        .iter()
        .flat_map(|&b| f32::from(b as i8).to_le_bytes())
        .collect();
    let (p16, p32) = (dir.path().join("i16.npy"), dir.path().join("f32.npy"));
    std::fs::write(&p16, npy(">i2", &i16_be)).unwrap();
    std::fs::write(&p32, npy("<f4", &f32_le)).unwrap();
    let outs: Vec<Vec<u8>> = [i8_path.as_path(), &p16, &p32]
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let o = dir.path().join(format!("o{k}.npy"));
            common::run_ok(&["denoise", "--threads", "1", s(p), s(&o)]);
            std::fs::read(&o).unwrap()
        })
        .collect();
    assert_eq!(outs[0], outs[2], "int8 vs float32");
    assert_eq!(outs[1], outs[2], "int16 vs float32");
}

/// Before: no commit in any result. Now `--version` and every result JSON name the version
/// and the commit.
#[test]
fn results_name_the_version_and_commit() {
    let out = tetrad().arg("--version").output().unwrap();
    let v = String::from_utf8_lossy(&out.stdout);
    assert!(v.starts_with("tetrad 0.") && v.contains("(commit "), "{v}");
    let dir = tempfile::tempdir().unwrap();
    let res = dir.path().join("r.json");
    common::run_ok(&[
        "evaluate",
        "--mags",
        "16",
        "--alphas",
        "1.75",
        "--out",
        s(&res),
    ]);
    let doc = json(&res);
    assert_eq!(doc["tetrad"]["version"], env!("CARGO_PKG_VERSION"));
    let commit = doc["tetrad"]["commit"].as_str().unwrap();
    assert!(v.contains(commit), "{v} vs {commit}");
}

/// Before: `alpha = 2` in a `simulate --config` file gave "unknown field `alpha`, expected one
/// of `telescope`, …" with no hint that filter keys go to `--filter-config`.
#[test]
fn a_filter_key_in_a_loop_config_points_at_the_filter_config() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("loop.toml");
    std::fs::write(&cfg, "alpha = 2\n").unwrap();
    let err = fails(&[
        "simulate",
        "--config",
        s(&cfg),
        "--out",
        s(&dir.path().join("r.json")),
    ]);
    assert!(
        err.contains("`alpha`") && err.contains("--filter-config"),
        "{err}"
    );
    // a key that is neither keeps the parser's list of the loop's tables
    std::fs::write(&cfg, "alfa = 2\n").unwrap();
    let err = fails(&[
        "simulate",
        "--config",
        s(&cfg),
        "--out",
        s(&dir.path().join("r.json")),
    ]);
    assert!(
        err.contains("unknown field `alfa`") && err.contains("telescope"),
        "{err}"
    );
}

/// Before: `simulate --iterations 100` failed on the preset's discard of 200 ("--discard (200)
/// must be smaller than --iterations (100)"). Now a shorter run keeps the preset's share of
/// discarded steps (200 of 1200) and says so; an explicit --discard is still checked.
#[test]
fn a_short_simulate_scales_the_discard() {
    let dir = tempfile::tempdir().unwrap();
    let res = dir.path().join("r.json");
    let out = common::run_ok(&[
        "simulate",
        "--modes",
        "10",
        "--iterations",
        "60",
        "--out",
        s(&res),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("the first 10 left out"), "{err}");
    let doc = json(&res);
    assert_eq!(
        doc["config"]["run"]["discard"], 10,
        "{}",
        doc["config"]["run"]
    );
    assert_eq!(
        doc["residual_rms_nm_per_step"].as_array().unwrap().len(),
        60
    );
    let err = fails(&[
        "simulate",
        "--iterations",
        "60",
        "--discard",
        "60",
        "--out",
        s(&res),
    ]);
    assert!(err.contains("--discard (60) must be smaller"), "{err}");
}

/// Before: `--tuned sim/presets/vlt-paper-tuned.toml` worked only from the repository root.
#[test]
fn the_shipped_tuned_file_is_found_from_any_folder() {
    let dir = tempfile::tempdir().unwrap();
    let out = tetrad()
        .current_dir(dir.path())
        .args([
            "simulate",
            "--mag",
            "16",
            "--iterations",
            "30",
            "--tuned",
            "sim/presets/vlt-paper-tuned.toml",
            "--out",
            "r.json",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("tuned profile of magnitude 16"), "{err}");
    assert_eq!(json(&dir.path().join("r.json"))["modes"], 20);
}

/// Before: OMGI trained on a short run (it trains on the loop's own --iterations) left
/// low-order modes at gain 0, open, without a word (mag 12, 30 modes, 150 steps: SR 0.03
/// against the integrator's 0.57). Now it warns.
#[test]
fn omgi_on_a_short_training_run_warns_about_open_modes() {
    let dir = tempfile::tempdir().unwrap();
    let out = common::run_ok(&[
        "simulate",
        "--mag",
        "12",
        "--modes",
        "30",
        "--iterations",
        "150",
        "--controller",
        "omgi",
        "--out",
        s(&dir.path().join("r.json")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("warning: OMGI left"), "{err}");
    let gains = common::nums(&json(&dir.path().join("r.json"))["final_gains"]);
    let open = gains.iter().filter(|&&g| g < 1e-6).count();
    assert!(
        open > 0 && err.contains(&format!("left {open} of 30 modes")),
        "{err}"
    );
}
