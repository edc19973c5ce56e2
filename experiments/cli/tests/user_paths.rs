//! Every user path of the command line, end to end at a small scale, asserting on what the
//! commands write (not only their exit status): `quickstart`, `evaluate`, `train-dict`, the
//! three studies (`experiment control | compare-noise | compare-bases`), `tune` and
//! `simulate --tuned` on its file, OMGI and CLOSE in the real loop, and the `--psf` /
//! `--kl-coefficients` recordings.

mod common;

use common::{is_png, json, marechal_2200, npy_2d, num, nums, run_ok, s};
use tetrad_experiments::control::TunedFile;

/// The Maréchal SR of a result equals its residual RMS through the documented formula.
fn assert_marechal(sr: f64, rms_nm: f64, what: &str) {
    assert!(
        rms_nm.is_finite() && rms_nm > 0.0,
        "{what}: residual {rms_nm} nm"
    );
    assert!(
        (sr - marechal_2200(rms_nm)).abs() <= 1e-12,
        "{what}: SR {sr} is not exp(−(2π·{rms_nm} nm/2.2 µm)²)"
    );
}

/// A long-exposure SR: a fraction in (0, 1].
fn assert_fraction(sr: f64, what: &str) {
    assert!(sr > 0.0 && sr <= 1.0, "{what}: SR {sr}");
}

/// `tetrad quickstart`, the README's main job, at two magnitudes and 40 steps (its own
/// `--mags` and `--iterations` options; the defaults are 4 magnitudes × 500 steps, about a
/// minute on 2 cores).
#[test]
fn quickstart_writes_the_sr_table_json_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("qs");
    let r = run_ok(&[
        "quickstart",
        "--mags",
        "15,16",
        "--iterations",
        "40",
        "--out",
        s(&out),
    ]);
    let doc = json(&out.join("quickstart.json"));
    assert_eq!(doc["iterations"], 40);
    assert_eq!(num(&doc["denoise"]["alpha"]), 1.75);
    let runs = doc["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    let stdout = String::from_utf8_lossy(&r.stdout);
    for (run, (mag, modes)) in runs.iter().zip([(15.0, 70usize), (16.0, 20)]) {
        assert_eq!(num(&run["mag"]), mag);
        // the paper's Table 2 at 1 kHz
        assert_eq!(run["modes"], modes);
        assert_eq!(
            modes,
            tetrad_sim::paper_modes(mag, 1000.0),
            "Table 2 at mag {mag}"
        );
        for side in ["noisy", "denoised"] {
            let v = &run[side];
            let what = format!("mag {mag} {side}");
            assert_marechal(
                num(&v["sr_marechal_2200nm"]),
                num(&v["residual_rms_nm"]),
                &what,
            );
            assert_fraction(num(&v["sr_long_exposure_k"]), &what);
        }
        // the denoiser ran: same seeds, a different loop
        assert_ne!(run["noisy"], run["denoised"], "mag {mag}");
        // the tuned loops ran on their profiles (the shipped vlt-paper ones)
        for side in ["tuned_noisy", "tuned_denoised"] {
            let v = &run[side];
            assert_eq!(num(&v["profile_magnitude"]), mag, "{side}");
            let c = v["controller"].as_str().unwrap();
            assert!(
                c.starts_with("modal-gains"),
                "{side}: per-mode OMGI gains, got {c}"
            );
            assert_marechal(
                num(&v["sr_marechal_2200nm"]),
                num(&v["residual_rms_nm"]),
                side,
            );
        }
        // the printed table has the row, with the JSON's numbers
        let row = format!(
            "| {mag} | {:.3} | {:.3} | {:.3} | {:.3} | {} |",
            num(&run["noisy"]["sr_marechal_2200nm"]),
            num(&run["denoised"]["sr_marechal_2200nm"]),
            num(&run["tuned_noisy"]["sr_marechal_2200nm"]),
            num(&run["tuned_denoised"]["sr_marechal_2200nm"]),
            run["best"].as_str().unwrap()
        );
        assert!(stdout.contains(&row), "no row '{row}' in:\n{stdout}");
    }
    // the tuned noisy loop is `simulate --tuned` on the same seeds, bit for bit
    let sim = dir.path().join("sim.json");
    run_ok(&[
        "simulate",
        "--mag",
        "15",
        "--iterations",
        "40",
        "--discard",
        "10",
        "--tuned",
        "sim/presets/vlt-paper-tuned.toml",
        "--out",
        s(&sim),
    ]);
    let sim = json(&sim);
    assert_eq!(
        sim["sr_marechal_2200nm"], runs[0]["tuned_noisy"]["sr_marechal_2200nm"],
        "tuned noisy at mag 15"
    );
    assert!(is_png(&out.join("sr_vs_mag.png")));
    // the atomic writes leave no temporary file behind
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.starts_with('.')),
        "leftovers: {names:?}"
    );
}

/// `tetrad evaluate` on the shipped OOPAO frames (200 per magnitude), every default α.
#[test]
fn evaluate_scores_the_shipped_oopao_frames() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("evaluate.json");
    let r = run_ok(&["evaluate", "--out", s(&out)]);
    let doc = json(&out);
    assert_eq!(num(&doc["config"]["alpha"]), 1.75);
    let scores = doc["scores"].as_array().unwrap();
    let alphas = [1.0, 1.75, 2.5, 3.0];
    assert_eq!(scores.len(), 2 * alphas.len());
    let stdout = String::from_utf8_lossy(&r.stdout);
    // OOPAO's read noise: round(N(0, 1 e-)), whose variance is 1.083 e-²
    let ron = tetrad_noise::rounded_normal_variance(1.0).sqrt();
    for (i, sc) in scores.iter().enumerate() {
        let (mag, alpha) = ([14, 16][i / alphas.len()], alphas[i % alphas.len()]);
        let what = format!("mag {mag} α {alpha}");
        assert_eq!(sc["mag"], mag, "{what}");
        assert_eq!(num(&sc["alpha"]), alpha, "{what}");
        assert_eq!(sc["frames"], 200, "{what}");
        assert_eq!(sc["n_modes"], if mag == 14 { 125 } else { 20 }, "{what}");
        let ratio = num(&sc["modal_error_ratio"]);
        // the denoiser lowers the modal error of the noisy frames at every α
        assert!(ratio > 0.0 && ratio < 1.0, "{what}: ratio {ratio}");
        let gain = num(&sc["modal_gain"]);
        assert!(gain > 0.0 && gain < 1.5, "{what}: modal gain {gain}");
        // the noisy slopes are unbiased estimates of OOPAO's noiseless ones
        let g0 = num(&sc["modal_gain_noisy"]);
        assert!((g0 - 1.0).abs() < 0.1, "{what}: noisy modal gain {g0}");
        for key in [
            "flux_change_mean",
            "zero_signal_ratio",
            "oracle_wiener_ratio",
        ] {
            assert!(num(&sc[key]).is_finite(), "{what}: {key}");
        }
        // at mag 16 the photon noise is ≈ 0.1 e- per pixel: σ̂ is the read noise (frames of
        // 48×48 px: the paper estimator's scatter is ~1 %, 5 % allows for the photon noise)
        let sigma = num(&sc["sigma_mean"]);
        if mag == 16 {
            assert!(
                (sigma / ron - 1.0).abs() < 0.05,
                "{what}: σ̂ {sigma} vs {ron}"
            );
        } else {
            assert!(sigma > ron && sigma < 3.0, "{what}: σ̂ {sigma}");
        }
        let row = format!(
            "| {mag} | {} | {alpha:.2} | {ratio:.3} | {gain:.3} |",
            sc["n_modes"]
        );
        assert!(stdout.contains(&row), "no row '{row}' in:\n{stdout}");
    }
    assert!(stdout.contains("floors of the modal error ratio"));
}

/// `tetrad train-dict` on a short loop, then the dictionary in the filter on the shipped OOPAO
/// frames (`evaluate --basis dict:FILE`).
#[test]
fn train_dict_then_evaluate_with_the_dictionary() {
    let dir = tempfile::tempdir().unwrap();
    let dict = dir.path().join("dict.npz");
    run_ok(&[
        "train-dict",
        "--mags",
        "15",
        "--frames",
        "8",
        "--stride",
        "5",
        "--discard",
        "20",
        "--atoms",
        "64",
        "--sparsity",
        "4",
        "--iterations",
        "3",
        "--out",
        s(&dict),
    ]);
    let lb = tetrad_bases::learned::LearnedBasis::load(&dict).unwrap();
    assert_eq!(
        lb.metadata.kind,
        tetrad_bases::learned::LearnedKind::Dict,
        "{:?}",
        lb.metadata
    );
    assert_eq!(lb.metadata.block, 8);
    assert_eq!((lb.metadata.frame_rows, lb.metadata.frame_cols), (48, 48));
    assert_eq!(lb.atoms.len(), 1, "one class");
    assert_eq!(lb.atoms[0].len(), 64 * 64, "64 atoms of 8×8");
    // K-SVD atoms are unit vectors
    for (k, atom) in lb.atoms[0].chunks_exact(64).enumerate() {
        let norm = atom
            .iter()
            .map(|&v| f64::from(v).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "atom {k}: norm {norm}");
    }
    let training = lb.metadata.training.to_string();
    assert!(training.contains("15"), "training metadata: {training}");

    let out = dir.path().join("evaluate.json");
    let basis = format!("dict:{}", s(&dict));
    run_ok(&[
        "evaluate",
        "--basis",
        &basis,
        "--alphas",
        "1.75",
        "--out",
        s(&out),
    ]);
    let doc = json(&out);
    assert!(
        doc["config"]["basis"].to_string().contains("dict"),
        "{}",
        doc["config"]["basis"]
    );
    for sc in doc["scores"].as_array().unwrap() {
        let ratio = num(&sc["modal_error_ratio"]);
        assert!(
            ratio > 0.0 && ratio < 1.0,
            "mag {}: ratio {ratio}",
            sc["mag"]
        );
        assert!(num(&sc["modal_gain"]) > 0.0);
    }
}

/// `tetrad experiment control` at one magnitude, one seed, 40 steps, with the shipped tuned
/// profiles: every configuration A–J and the open loop run, and the report has their rows.
#[test]
fn experiment_control_on_a_tiny_grid() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("control");
    let r = run_ok(&[
        "experiment",
        "control",
        "--mags",
        "16",
        "--seeds",
        "1",
        "--iterations",
        "40",
        "--discard",
        "10",
        "--variance-mag",
        "16",
        "--out",
        s(&out),
    ]);
    let doc = json(&out.join("control.json"));
    assert_eq!(nums(&doc["mags"]), [16.0]);
    assert_eq!(doc["seeds"], serde_json::json!([1]));
    let labels = tetrad_experiments::control_experiment::CONFIGS;
    let cells = doc["cells"].as_array().unwrap();
    assert_eq!(cells.len(), labels.len());
    let tuned = TunedFile::load(&common::repo().join("sim/presets/vlt-paper-tuned.toml")).unwrap();
    let md = std::fs::read_to_string(out.join("control.md")).unwrap();
    for (cell, label) in cells.iter().zip(labels) {
        assert_eq!(cell["config"], label);
        assert_eq!(num(&cell["magnitude"]), 16.0);
        let (sr, rms) = (nums(&cell["sr"]), nums(&cell["rms_nm"]));
        assert_eq!((sr.len(), rms.len()), (1, 1), "{label}: one seed");
        assert_marechal(sr[0], rms[0], label);
        assert_fraction(nums(&cell["sr_le"])[0], label);
        assert_eq!(cell["diverged"], 0, "{label}");
        let row = format!("| {label} | {:.3} [", sr[0]);
        assert!(md.contains(&row), "control.md lacks '{row}'");
    }
    let modes = |label: &str| {
        cells.iter().find(|c| c["config"] == label).unwrap()["modes"]
            .as_u64()
            .unwrap() as usize
    };
    // the fixed-gain loops control Table 2's modes, the tuned ones their profile's
    assert_eq!(modes(labels[0]), tetrad_sim::paper_modes(16.0, 1000.0));
    assert_eq!(modes(labels[1]), tuned.profile(false, 16.0).unwrap().modes);
    assert_eq!(modes(labels[5]), tuned.profile(true, 16.0).unwrap().modes);
    // the loops: A–J and the open loop of the variance table, each on seed 1
    let runs = doc["runs"].as_array().unwrap();
    assert_eq!(runs.len(), labels.len() + 1);
    let open = runs.iter().find(|r| r["label"] == "open loop").unwrap();
    let var = nums(&open["kl_variance"]);
    assert_eq!(var.len(), 200, "variance of 200 KL modes");
    assert!(var.iter().all(|v| v.is_finite() && *v >= 0.0));
    assert!(md.contains("Residual variance per KL mode band at mag 16"));
    for png in [
        "sr_vs_mag.png",
        "delta_vs_a.png",
        "delta_vs_b.png",
        "modal_variance.png",
        "alpha_k.png",
    ] {
        assert!(is_png(&out.join(png)), "{png}");
    }
    assert!(String::from_utf8_lossy(&r.stdout).contains("A noisy g0.4"));
}

/// `tetrad experiment compare-noise` with 8 OOPAO frames per magnitude and 6 loop frames per
/// loop case: every noise model on every case.
#[test]
fn experiment_compare_noise_on_a_tiny_grid() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cn");
    run_ok(&[
        "experiment",
        "compare-noise",
        "--iterations",
        "56",
        "--frames",
        "8",
        "--out",
        s(&out),
    ]);
    let doc = json(&out.join("compare_noise.json"));
    let rows = doc["rows"].as_array().unwrap();
    let cases = [
        "OOPAO mag 14",
        "OOPAO mag 16",
        "loop RON 0.1",
        "loop RON 1",
        "loop RON 3",
        "loop EMCCD G=100 RON 10",
    ];
    let models = ["global", "map", "map-prev", "map-mean", "gat", "fit"];
    assert_eq!(rows.len(), cases.len() * models.len());
    let md = std::fs::read_to_string(out.join("compare_noise.md")).unwrap();
    for (i, row) in rows.iter().enumerate() {
        let (case, model) = (cases[i / models.len()], models[i % models.len()]);
        assert_eq!(
            (row["case"].as_str(), row["model"].as_str()),
            (Some(case), Some(model))
        );
        let frames = if case.starts_with("OOPAO") { 8 } else { 6 };
        assert_eq!(row["frames"], frames, "{case} {model}");
        let ratio = num(&row["modal_error_ratio"]);
        assert!(ratio.is_finite() && ratio > 0.0, "{case} {model}: {ratio}");
        let sigma = num(&row["sigma_mean"]);
        if model == "gat" {
            // the stabilised domain: unit noise by construction
            assert_eq!(sigma, 1.0, "{case}");
        } else {
            assert!(
                sigma.is_finite() && sigma > 0.0,
                "{case} {model}: σ̂ {sigma}"
            );
        }
        assert!(
            md.contains(&format!("| {case} | {model} | {ratio:.3} |")),
            "compare_noise.md lacks {case} {model}"
        );
    }
    // the loop cases' σ̂ of the global model follows the read noise (photon noise on top)
    let global_sigma = |case: &str| {
        num(&rows
            .iter()
            .find(|r| r["case"] == case && r["model"] == "global")
            .unwrap()["sigma_mean"])
    };
    assert!(global_sigma("loop RON 0.1") < global_sigma("loop RON 1"));
    assert!(global_sigma("loop RON 1") < global_sigma("loop RON 3"));
    assert!(global_sigma("loop RON 3") > 3.0);
    // hot pixels: the bad-pixel map keeps the output near the clean score, without it the
    // +300 e- pixels wreck it
    let hot = &doc["hot_pixels"];
    assert_eq!(hot["finite"], true);
    let (clean, with_map, without) = (
        num(&hot["clean"]),
        num(&hot["with_map"]),
        num(&hot["without_map"]),
    );
    assert!(
        (with_map / clean - 1.0).abs() < 0.25 && without > 2.0 * clean,
        "hot pixels: clean {clean}, with map {with_map}, without {without}"
    );
    assert!(
        md.contains("Hot pixels (OOPAO mag 14, 8 frames,"),
        "the hot-pixel line names the frames it used:\n{md}"
    );
    assert!(is_png(&out.join("compare_noise.png")));
}

/// `tetrad experiment compare-bases` with the fewest frames it accepts: the position-class PCA
/// needs ≥ 2·64 tiles per class, i.e. 26 training frames at each of its 5 training magnitudes;
/// one loop evaluation set of 4 frames at mag 16. The OOPAO sets are always whole (200 frames
/// per magnitude), so this is the slowest test here (~45 s on 2 busy cores).
#[test]
fn experiment_compare_bases_on_a_tiny_grid() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cb");
    run_ok(&[
        "experiment",
        "compare-bases",
        "--eval-frames",
        "4",
        "--eval-mags",
        "16",
        "--train-frames",
        "26",
        "--out",
        s(&out),
    ]);
    let doc = json(&out.join("compare-bases.json"));
    assert!(doc["tetrad"]["commit"].is_string());
    let rows: Vec<serde_json::Value> = serde_json::from_value(doc["rows"].clone()).unwrap();
    let bases = [
        "bior1.5",
        "bior4.4",
        "dct",
        "hadamard bior1.5",
        "hadamard dct",
        "pca-shared",
        "pca-quadrant",
        "pca-position",
        "otl-shared",
        "dict-ksvd",
        "hadamard pca-shared",
        "hadamard pca-quarter",
    ];
    let datasets = ["OOPAO mag 14", "OOPAO mag 16", "loop mag 16"];
    assert_eq!(rows.len(), bases.len() * datasets.len());
    let md = std::fs::read_to_string(out.join("compare-bases.md")).unwrap();
    for b in bases {
        assert!(
            md.contains(&format!("| {b} |")),
            "compare-bases.md lacks {b}"
        );
        for d in datasets {
            let row = rows
                .iter()
                .find(|r| r["basis"] == b && r["dataset"] == d)
                .unwrap_or_else(|| panic!("no row {b} on {d}"));
            let ratio = num(&row["score"]["modal_error_ratio"]);
            assert!(ratio.is_finite() && ratio > 0.0, "{b} on {d}: {ratio}");
            let frames = if d.starts_with("OOPAO") { 200 } else { 4 };
            assert_eq!(row["score"]["frames"], frames, "{b} on {d}");
            assert!(num(&row["ms_per_frame"]) > 0.0);
        }
    }
    // bior1.5 at α 1.75 on the OOPAO frames is the default filter: the same scores as
    // `tetrad evaluate`
    let ev = dir.path().join("evaluate.json");
    run_ok(&["evaluate", "--alphas", "1.75", "--out", s(&ev)]);
    let ev = json(&ev);
    for (i, d) in datasets[..2].iter().enumerate() {
        let row = rows
            .iter()
            .find(|r| r["basis"] == "bior1.5" && r["dataset"] == *d)
            .unwrap();
        assert_eq!(
            row["score"]["modal_error_ratio"], ev["scores"][i]["modal_error_ratio"],
            "{d}"
        );
    }
    // the trained bases are in bases/, of the right kind
    use tetrad_bases::learned::{LearnedBasis, LearnedKind};
    for (file, kind) in [
        ("pca-shared", LearnedKind::Pca),
        ("pca-quadrant", LearnedKind::Pca),
        ("pca-position", LearnedKind::Pca),
        ("otl-shared", LearnedKind::Otl),
        ("dict-ksvd", LearnedKind::Dict),
        ("hadamard-pca-shared", LearnedKind::Pca),
        ("hadamard-pca-quarter", LearnedKind::Pca),
    ] {
        let lb = LearnedBasis::load(&out.join("bases").join(format!("{file}.npz"))).unwrap();
        assert_eq!(lb.metadata.kind, kind, "{file}");
        assert_eq!(
            lb.metadata.pupils(),
            if file.starts_with("hadamard") {
                "hadamard"
            } else {
                "frame"
            },
            "{file}"
        );
    }
    assert!(is_png(&out.join("compare-bases.png")));
}

/// `tetrad tune` end to end on one magnitude with one candidate of each kind and 30-step runs
/// (the tuner itself: telemetry runs, OMGI, the scalar and hybrid candidates, validation),
/// then `tetrad simulate --tuned` on the file it wrote, noisy and denoised.
#[test]
fn tune_end_to_end_then_simulate_with_the_tuned_file() {
    let dir = tempfile::tempdir().unwrap();
    let tuned_path = dir.path().join("tuned.toml");
    run_ok(&[
        "tune",
        "--mags",
        "16",
        "--iterations",
        "30",
        "--discard",
        "10",
        "--alphas",
        "1.75",
        "--wiener",
        "false",
        "--normalisations",
        "frame",
        "--noisy-gains",
        "0.2",
        "--paper-gains",
        "0.6",
        "--out",
        s(&tuned_path),
    ]);
    let text = std::fs::read_to_string(&tuned_path).unwrap();
    assert!(text.starts_with("# Tuned profiles of the vlt-paper loop"));
    let tuned = TunedFile::load(&tuned_path).unwrap();
    assert!(
        tuned.command.contains("tune --mags 16"),
        "{}",
        tuned.command
    );
    assert_eq!(tuned.alpha_modes.len(), 1);
    assert_eq!(
        tuned.alpha_modes[0].alphas.len(),
        tetrad_sim::paper_modes(16.0, 1000.0)
    );
    assert_eq!(tuned.alpha_table.len(), 1);
    for (side, list) in [
        ("noisy", &tuned.noisy),
        ("paper", &tuned.paper),
        ("hybrid", &tuned.hybrid),
    ] {
        assert_eq!(list.len(), 1, "{side}: one profile");
        let p = &list[0];
        assert_eq!(p.magnitude, 16.0, "{side}");
        assert_eq!(p.gains.len(), p.modes, "{side}: one gain per mode");
        assert!(p.modes >= 1, "{side}");
        assert!(
            p.gains.iter().all(|g| g.is_finite() && *g >= 0.0),
            "{side}: {:?}",
            p.gains
        );
        assert!(
            p.validation_sr.is_finite() && (0.0..=1.0).contains(&p.validation_sr),
            "{side}: validation SR {}",
            p.validation_sr
        );
        assert!(!p.wiener, "{side}: --wiener false");
    }
    // the winners are among the candidates given
    let noisy = &tuned.noisy[0];
    assert!(
        ["omgi", "scalar 0.2"].contains(&noisy.method.as_str()),
        "{}",
        noisy.method
    );
    let paper = &tuned.paper[0];
    assert!(
        ["omgi", "scalar 0.6", "hybrid"].contains(&paper.method.as_str()),
        "{}",
        paper.method
    );
    assert_eq!(paper.alpha, Some(1.75));

    // simulate --tuned: the profile's modes and gains are the loop's
    for (denoise, p) in [(false, noisy), (true, paper)] {
        let out = dir.path().join(format!("sim-{denoise}.json"));
        let mut args = vec![
            "simulate",
            "--mag",
            "16",
            "--iterations",
            "30",
            "--discard",
            "10",
            "--tuned",
            s(&tuned_path),
            "--out",
            s(&out),
        ];
        if denoise {
            args.extend(["--denoise", "paper"]);
        }
        run_ok(&args);
        let v = json(&out);
        assert_eq!(v["modes"], p.modes, "denoise {denoise}");
        assert_eq!(nums(&v["final_gains"]), p.gains, "denoise {denoise}");
        // not the preset's integrator (gain 0.4 on Table 2's modes)
        assert!(
            nums(&v["final_gains"]).iter().any(|g| *g != 0.4),
            "denoise {denoise}"
        );
        assert_eq!(
            v["config"]["control"]["normalisation"],
            serde_json::to_value(p.normalisation).unwrap()
        );
        assert_eq!(v["config"]["control"]["modes"], p.modes);
        if denoise {
            assert_eq!(num(&v["denoise"]["alpha"]), 1.75);
        } else {
            assert!(v["denoise"].is_null());
        }
        assert_marechal(
            num(&v["sr_marechal_2200nm"]),
            num(&v["residual_rms_nm"]),
            "simulate --tuned",
        );
    }
}

/// One `simulate` run's result JSON (`extra` after the common options).
fn simulate(dir: &std::path::Path, name: &str, base: &[&str], extra: &[&str]) -> serde_json::Value {
    let out = dir.join(name);
    let mut args = vec!["simulate"];
    args.extend(base);
    args.extend(extra);
    args.extend(["--out", s(&out)]);
    run_ok(&args);
    json(&out)
}

/// The loop closed and stayed finite: no divergence, every step's residual finite, and the
/// recorded residual well below the uncorrected one of step 0 (flat DM).
fn assert_closed(v: &serde_json::Value, discard: usize, what: &str) {
    assert_eq!(v["diverged"], false, "{what}");
    let per_step = nums(&v["residual_rms_nm_per_step"]);
    assert!(per_step.iter().all(|r| r.is_finite()), "{what}");
    let open = per_step[0];
    let rms = num(&v["residual_rms_nm"]);
    assert!(
        rms < 0.6 * open,
        "{what}: residual {rms} nm vs {open} nm uncorrected"
    );
    let late = &per_step[discard..];
    assert!(
        late.iter().all(|r| *r < open),
        "{what}: a recorded step above the uncorrected residual"
    );
    assert_marechal(num(&v["sr_marechal_2200nm"]), rms, what);
}

/// `--controller omgi` and `--controller close[:FILE]` in the vlt-paper loop (mag 14, 30
/// modes, 400 steps: OMGI's training run has the loop's own length, and shorter training runs
/// give some low-order modes a zero gain), against the integrator on the same seeds.
#[test]
fn omgi_and_close_in_the_real_loop() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = [
        "--mag",
        "14",
        "--modes",
        "30",
        "--iterations",
        "400",
        "--discard",
        "100",
    ];
    let integ = simulate(d, "integrator.json", &base, &[]);
    assert_eq!(nums(&integ["final_gains"]), vec![0.4; 30]);
    assert_closed(&integ, 100, "integrator");

    let omgi = simulate(d, "omgi.json", &base, &["--controller", "omgi"]);
    let g = nums(&omgi["final_gains"]);
    assert_eq!(g.len(), 30);
    // every mode controlled (a gain well above the tuner's floor 0.02, below which a mode is
    // left open), with gains of its own
    assert!(g.iter().all(|x| x.is_finite() && *x > 0.05), "{g:?}");
    assert!(g.iter().any(|x| (x - 0.4).abs() > 0.05), "{g:?}");
    let spread = g.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - g.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(spread > 0.1, "per-mode gains, not one scalar: {g:?}");
    // the gains the loop ran with are the trained ones it records in its config
    assert_eq!(
        nums(&omgi["config"]["control"]["controller"]["gains"]),
        g,
        "{}",
        omgi["config"]["control"]["controller"]
    );
    assert_closed(&omgi, 100, "omgi");
    // OMGI minimises the modelled residual: not worse than the fixed gain beyond noise
    let (sr_i, sr_o) = (
        num(&integ["sr_marechal_2200nm"]),
        num(&omgi["sr_marechal_2200nm"]),
    );
    assert!(sr_o > sr_i - 0.05, "OMGI SR {sr_o} vs integrator {sr_i}");

    // CLOSE with a short warm-up and fast learning adapts each mode's gain within the run
    let cfg = d.join("close.toml");
    std::fs::write(
        &cfg,
        "warmup = 50\nforgetting = 0.98\nq_plus = 0.02\nq_minus = 0.03\n",
    )
    .unwrap();
    let spec = format!("close:{}", s(&cfg));
    let close = simulate(d, "close.json", &base, &["--controller", &spec]);
    assert!(
        close["controller"].as_str().unwrap().starts_with("close"),
        "{}",
        close["controller"]
    );
    let g = nums(&close["final_gains"]);
    assert_eq!(g.len(), 30);
    assert!(
        g.iter().all(|x| (0.01..=0.9).contains(x)),
        "CLOSE gains within [gain_min, gain_max]: {g:?}"
    );
    let moved = g.iter().filter(|x| (*x - 0.3).abs() > 0.01).count();
    assert!(moved >= 20, "CLOSE gains left the initial 0.3: {g:?}");
    assert!(g.iter().any(|x| (x - 0.4).abs() > 0.05));
    assert_closed(&close, 100, "close");
    // the default CLOSE holds its initial gain through the 400-step warm-up
    let short = [
        "--mag",
        "14",
        "--modes",
        "30",
        "--iterations",
        "60",
        "--discard",
        "20",
    ];
    let warm = simulate(d, "close-default.json", &short, &["--controller", "close"]);
    assert_eq!(nums(&warm["final_gains"]), vec![0.3; 30]);
    assert_eq!(warm["diverged"], false);
}

/// `simulate --psf` and `--kl-coefficients`: the files' shapes, the PSF's normalisation
/// (peak ≤ 1, centre = the reported long-exposure SR, total energy by Parseval) and the
/// coefficients against the residual RMS (Bessel's inequality for orthonormal modes).
#[test]
fn simulate_writes_the_psf_and_the_kl_coefficients() {
    let dir = tempfile::tempdir().unwrap();
    let (psf, kl) = (dir.path().join("psf.npy"), dir.path().join("kl.npy"));
    let (iterations, discard) = (40, 10);
    let v = simulate(
        dir.path(),
        "run.json",
        &[
            "--mag",
            "14",
            "--modes",
            "30",
            "--iterations",
            "40",
            "--discard",
            "10",
        ],
        &["--psf", s(&psf), "--kl-coefficients", s(&kl)],
    );
    let cfg = tetrad_experiments::loop_run::load_config("vlt-paper", None).unwrap();
    let res = cfg.telescope.resolution;
    let pupil = cfg.telescope.pupil();

    let ((rows, cols), p) = npy_2d(&psf);
    let side = 4 * res; // zero padding 4: λ/(4D) pixels
    assert_eq!((rows, cols), (side, side));
    assert!(p.iter().all(|x| x.is_finite() && *x >= 0.0));
    let peak = p.iter().copied().fold(0.0f32, f32::max);
    assert!(
        f64::from(peak) <= 1.0 + 1e-6,
        "PSF peak {peak} above the diffraction limit"
    );
    let reported = num(&v["sr_long_exposure_k_peak"]);
    assert!(
        (f64::from(peak) - reported).abs() <= 1e-6 * reported,
        "peak {peak} vs reported {reported}"
    );
    // on axis (the centre pixel) is the long-exposure SR of the result
    let centre = f64::from(p[(side / 2) * side + side / 2]);
    let sr_le = num(&v["sr_long_exposure_k"]);
    assert!(
        (centre - sr_le).abs() <= 1e-5 * sr_le,
        "centre {centre} vs sr_long_exposure_k {sr_le}"
    );
    assert!(f64::from(peak) >= centre && sr_le > 0.0 && sr_le <= 1.0);
    // Parseval: Σ PSF = side² · Σ pupil² / (Σ pupil)² at every step, whatever the residual
    let (a1, a2): (f64, f64) = (pupil.iter().sum(), pupil.iter().map(|a| a * a).sum());
    let total: f64 = p.iter().map(|&x| f64::from(x)).sum();
    let want = (side * side) as f64 * a2 / (a1 * a1);
    assert!((total / want - 1.0).abs() < 1e-4, "Σ PSF {total} vs {want}");

    let ((steps, modes), c) = npy_2d(&kl);
    // every step, every mode of the basis (the DM's KL modes: actuators − piston)
    assert_eq!(steps, iterations);
    let available = tetrad_experiments::control::modes_available(&cfg).unwrap();
    assert_eq!(modes, available);
    assert!(c.iter().all(|x| x.is_finite()));
    let per_step = nums(&v["residual_rms_nm_per_step"]);
    assert_eq!(per_step.len(), iterations);
    for (t, row) in c.chunks_exact(modes).enumerate() {
        // orthonormal piston-free modes: Σ c_k² ≤ the piston-removed residual variance, and
        // most of the residual is on the DM's modes (the rest is fitting error)
        let energy: f64 = row.iter().map(|&x| f64::from(x).powi(2)).sum();
        let var = (per_step[t] * 1e-9).powi(2);
        assert!(
            energy <= var * (1.0 + 1e-3),
            "step {t}: Σc² {energy:e} > residual variance {var:e}"
        );
        assert!(energy > 0.3 * var, "step {t}: Σc² {energy:e} vs {var:e}");
    }
    // the loop corrects the controlled modes: after the discarded steps their share of the
    // residual is below the uncorrected step 0's
    let share = |t: usize| {
        let row = &c[t * modes..(t + 1) * modes];
        let ctl: f64 = row[..30].iter().map(|&x| f64::from(x).powi(2)).sum();
        let all: f64 = row.iter().map(|&x| f64::from(x).powi(2)).sum();
        ctl / all
    };
    let late = (discard..iterations).map(share).sum::<f64>() / (iterations - discard) as f64;
    assert!(
        late < share(0),
        "controlled share {late} vs {} at step 0",
        share(0)
    );
}
