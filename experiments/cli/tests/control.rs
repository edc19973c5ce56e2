//! Controllers, α schemes and normalisations in the closed loop: the defaults keep the loop's
//! numbers bit for bit, the modal paths are exact where they should be, hostile loops end
//! cleanly, bad files are errors naming the file, key and value.

use std::path::Path;
use std::process::Command;

use tetrad_denoise::{AlphaSchemeConfig, DenoiseConfig, TableAxis};
use tetrad_experiments::control::{LoopCase, run_case};
use tetrad_experiments::loop_run::load_config;
use tetrad_sim::{ControllerConfig, Normalisation, ScaoConfig};

fn vlt(mag: f64, steps: usize, seed: u64) -> ScaoConfig {
    let mut c = load_config("vlt-paper", None).unwrap();
    c.run.magnitude = mag;
    c.run.iterations = steps;
    c.run.discard = steps / 5;
    c.run.atmosphere_seed = seed;
    c.run.noise_seed = seed + 1;
    c
}

fn run(cfg: &ScaoConfig, denoise: Option<DenoiseConfig>) -> tetrad_sim::RunResult {
    run_case(&LoopCase {
        label: "test".into(),
        config: cfg.clone(),
        denoise,
        telemetry: false,
        kl_modes: None,
    })
    .unwrap()
    .result
}

/// The whole result, per-step residuals included.
fn run_full(cfg: &ScaoConfig, denoise: Option<DenoiseConfig>) -> tetrad_sim::RunResult {
    let sys = tetrad_sim::System::new(cfg.clone()).unwrap();
    let mut p: Box<dyn tetrad_sim::FrameProcessor> = match denoise {
        Some(d) => Box::new(tetrad_experiments::loop_run::DenoiseProcessor::new(d).unwrap()),
        None => Box::new(tetrad_sim::NoProcessing),
    };
    sys.run(p.as_mut(), |_| {}).unwrap()
}

fn per_step(cfg: &ScaoConfig, denoise: Option<DenoiseConfig>) -> Vec<f64> {
    let sys = tetrad_sim::System::new(cfg.clone()).unwrap();
    let mut p: Box<dyn tetrad_sim::FrameProcessor> = match denoise {
        Some(d) => Box::new(tetrad_experiments::loop_run::DenoiseProcessor::new(d).unwrap()),
        None => Box::new(tetrad_sim::NoProcessing),
    };
    sys.run(p.as_mut(), |_| {})
        .unwrap()
        .residual_rms_nm_per_step
}

fn hex(v: &[f64]) -> Vec<String> {
    v.iter()
        .map(|x| x.to_le_bytes().iter().map(|b| format!("{b:02x}")).collect())
        .collect()
}

/// The numbers of the loop before controllers, α schemes and normalisations were parts
/// (`tetrad simulate --mag 14 --iterations 25 --discard 5 --seed 3 [--denoise paper]` on the
/// previous main): the default integrator, `frame` normalisation and `global` α reproduce them
/// bit for bit.
#[test]
fn defaults_reproduce_the_previous_loop_bit_for_bit() {
    let cfg = vlt(14.0, 25, 3);
    let noisy = run(&cfg, None);
    assert_eq!(
        noisy.sr_marechal_2200nm.to_bits(),
        0.5941559641934777f64.to_bits()
    );
    let steps = per_step(&cfg, None);
    assert_eq!(
        hex(&steps[22..]),
        ["fe28d5b9b59c6540", "943bf992796d6440", "2d261f298b346540"]
    );
    let den = run(&cfg, Some(DenoiseConfig::default()));
    assert_eq!(
        den.sr_marechal_2200nm.to_bits(),
        0.4962694327729455f64.to_bits()
    );
    let steps = per_step(&cfg, Some(DenoiseConfig::default()));
    assert_eq!(
        hex(&steps[22..]),
        ["fb9e28805eb56640", "4040ac01990d6640", "e03c65dd33806640"]
    );
    assert!(!noisy.diverged && noisy.controller.starts_with("integrator"));
}

/// Per-mode α with every α_k = 0 is the noisy loop, and with every α_k = 1.75 the global-α
/// loop, bit for bit (the modal selection takes each mode from the right estimate); a flux
/// table with one point is the global α.
#[test]
fn per_mode_and_table_schemes_reduce_to_the_plain_loops() {
    let cfg = vlt(15.0, 14, 5);
    let n = tetrad_sim::paper_modes(15.0, 1000.0);
    let scheme = |alphas: Vec<f64>| DenoiseConfig {
        alpha_scheme: AlphaSchemeConfig::PerMode { alphas },
        ..DenoiseConfig::default()
    };
    let noisy = per_step(&cfg, None);
    assert_eq!(per_step(&cfg, Some(scheme(vec![0.0; n]))), noisy);
    let global = per_step(&cfg, Some(DenoiseConfig::default()));
    assert_eq!(per_step(&cfg, Some(scheme(vec![1.75; n]))), global);
    let table = DenoiseConfig {
        alpha_scheme: AlphaSchemeConfig::Table {
            by: TableAxis::Flux,
            points: vec![[100.0, 1.75]],
        },
        ..DenoiseConfig::default()
    };
    assert_eq!(per_step(&cfg, Some(table)), global);
    // a hybrid: low modes from the noisy frame, the others denoised — between the two
    let mut hybrid = vec![1.75; n];
    hybrid[..10].fill(0.0);
    let h = per_step(&cfg, Some(scheme(hybrid)));
    assert_ne!(h, noisy);
    assert_ne!(h, global);
    // a per-mode list of the wrong length is an error naming the key
    let e = run_case(&LoopCase {
        label: "bad".into(),
        config: cfg.clone(),
        denoise: Some(scheme(vec![1.0; n + 1])),
        telemetry: false,
        kl_modes: None,
    })
    .unwrap_err();
    assert!(format!("{e:#}").contains("alpha_scheme.alphas"), "{e:#}");
}

/// Per-mode gains equal to the scalar gain give the same loop to rounding; the normalisations
/// give finite loops; a gains vector of the wrong length is a config error naming the key.
#[test]
fn per_mode_gains_and_normalisations() {
    let cfg = vlt(14.0, 30, 7);
    let n = tetrad_sim::paper_modes(14.0, 1000.0);
    let a = run(&cfg, None);
    let mut g = cfg.clone();
    g.control.controller = ControllerConfig::Gains {
        gains: vec![0.4; n],
    };
    let b = run(&g, None);
    assert!((a.residual_rms_nm - b.residual_rms_nm).abs() < 1e-6 * a.residual_rms_nm);
    assert_eq!(b.final_gains, vec![0.4; n]);
    for norm in [Normalisation::Mean, Normalisation::Calibrated] {
        let mut c = cfg.clone();
        c.control.normalisation = norm;
        let r = run(&c, None);
        assert!(
            r.sr_marechal_2200nm.is_finite() && r.sr_marechal_2200nm > 0.2,
            "{norm:?}"
        );
    }
    let mut bad = cfg.clone();
    bad.control.controller = ControllerConfig::Gains {
        gains: vec![0.4; n - 1],
    };
    let e = run_case(&LoopCase {
        label: "bad".into(),
        config: bad,
        denoise: None,
        telemetry: false,
        kl_modes: None,
    })
    .unwrap_err();
    let msg = format!("{e:#}");
    assert!(
        msg.contains("control.controller") && msg.contains(&format!("{n}")),
        "{msg}"
    );
}

/// Hostile loops: almost no photons (mag 17–20), strong and fast turbulence, RON 0 and 5 e-:
/// finite numbers, no panic; the denoised loop at mag 20 runs to its end; an unstable gain is
/// reported as a divergence (flag and step), not NaN.
#[test]
fn hostile_loops_end_cleanly() {
    for (mag, ron, r0, wind) in [
        (17.0, 1.0, 0.15, None),
        (20.0, 0.0, 0.05, Some(30.0)),
        (20.0, 5.0, 0.15, None),
        (18.5, 5.0, 0.05, Some(30.0)),
    ] {
        let mut cfg = vlt(mag, 20, 11);
        cfg.detector.ron = ron;
        cfg.atmosphere.r0 = r0;
        if let Some(w) = wind {
            for l in &mut cfg.atmosphere.layers {
                l.wind_speed = w;
            }
        }
        for den in [None, Some(DenoiseConfig::default())] {
            let r = run_full(&cfg, den.clone());
            let label = format!("mag {mag} RON {ron} r0 {r0} denoised {}", den.is_some());
            assert!(r.sr_marechal_2200nm.is_finite(), "{label}");
            assert!(r.residual_rms_nm.is_finite(), "{label}");
            assert!(
                r.residual_rms_nm_per_step.iter().all(|v| v.is_finite()),
                "{label}"
            );
            if mag == 20.0 && den.is_some() {
                assert!(!r.diverged, "{label}");
                assert_eq!(r.residual_rms_nm_per_step.len(), 20, "{label}");
            }
        }
    }
    let mut cfg = vlt(10.0, 200, 13);
    cfg.control.gain = 6.0;
    // the PyWFS saturates, so the unstable loop's residual grows slowly: a 2 µm threshold
    cfg.control.divergence_nm = 2000.0;
    let r = run_full(&cfg, None);
    assert!(r.diverged, "gain 6 with a two-frame delay must diverge");
    let step = r.diverged_step.unwrap();
    assert!(step < 200);
    assert_eq!(r.residual_rms_nm_per_step.len(), step);
    assert_eq!(r.sr_marechal_2200nm, 0.0);
    assert!(r.residual_rms_nm.is_finite());
}

fn tetrad() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tetrad"))
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let out = tetrad().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: '{n}' not in: {err}");
    }
}

/// Malformed gains, α tables and per-mode α files: errors naming the file, key and value.
#[test]
fn bad_control_files_are_errors_naming_file_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let put = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let out = dir.path().join("r.json");
    let out = out.to_str().unwrap();
    let sim = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "simulate",
            "--mag",
            "15",
            "--iterations",
            "5",
            "--discard",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v.extend(["--out".to_string(), out.to_string()]);
        v
    };
    let check = |extra: &[&str], needles: &[&str]| {
        let a = sim(extra);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        fails_with(&a, needles);
        assert!(!Path::new(out).exists());
    };
    let short = put("short.toml", "gains = [0.3, 0.3]\n");
    check(
        &["--controller", &format!("gains:{short}")],
        &[&short, "gains", "70"],
    );
    let neg = put("neg.toml", "gains = [0.3, -0.2]\n");
    check(
        &["--controller", &format!("gains:{neg}")],
        &[&neg, "gains[1]", "-0.2"],
    );
    let nan = put("nan.toml", "gains = [0.3, nan]\n");
    check(
        &["--controller", &format!("gains:{nan}")],
        &[&nan, "gains[1]", "NaN"],
    );
    let unk = put("unk.toml", "gain = [0.3]\n");
    check(&["--controller", &format!("gains:{unk}")], &[&unk, "gain"]);
    let close = put("close.toml", "forgetting = 1.5\n");
    check(
        &["--controller", &format!("close:{close}")],
        &[&close, "forgetting", "1.5"],
    );
    let table = put(
        "table.toml",
        "by = \"flux\"\npoints = [[300.0, 1.0], [200.0, 2.0]]\n",
    );
    check(
        &[
            "--denoise",
            "paper",
            "--alpha-scheme",
            &format!("table:{table}"),
        ],
        &[&table, "alpha_scheme.points[1]", "200"],
    );
    let table2 = put("table2.toml", "by = \"flux\"\npoints = [[300.0, -1.0]]\n");
    check(
        &[
            "--denoise",
            "paper",
            "--alpha-scheme",
            &format!("table:{table2}"),
        ],
        &[&table2, "alpha_scheme.points[0]", "-1"],
    );
    let modes = put("modes.toml", "alphas = [1.0, 2.0]\n");
    check(
        &[
            "--denoise",
            "paper",
            "--alpha-scheme",
            &format!("per-mode:{modes}"),
        ],
        &["alpha_scheme.alphas", "70"],
    );
    let modes2 = put("modes2.toml", "alphas = [1.0, inf]\n");
    check(
        &[
            "--denoise",
            "paper",
            "--alpha-scheme",
            &format!("per-mode:{modes2}"),
        ],
        &[&modes2, "alpha_scheme.alphas[1]", "inf"],
    );
    let modes3 = put("modes3.toml", "alpha = [1.0]\n");
    check(
        &[
            "--denoise",
            "paper",
            "--alpha-scheme",
            &format!("per-mode:{modes3}"),
        ],
        &[&modes3, "alpha"],
    );
    check(&["--controller", "pid"], &["--controller", "pid"]);
    // predictive controller files: shape, values, stability and the mode count, naming the
    // file, the key and the value
    let unstable = put(
        "unstable.toml",
        "delay = 2\ngamma = [1.0, 1.0]\nnoise_var = [0.1, 0.1]\nar = [[0.5, 0.0], [1.5, 0.0]]\ndrive_var = [1.0, 1.0]\n",
    );
    check(
        &["--controller", &format!("kalman:{unstable}")],
        &[&unstable, "ar[1]", "1.5", "outside the unit circle"],
    );
    let shape = put(
        "shape.toml",
        "delay = 2\ngamma = [1.0, 1.0]\nnoise_var = [0.1]\nar = [[0.5, 0.0], [0.5, 0.0]]\ndrive_var = [1.0, 1.0]\n",
    );
    check(
        &["--controller", &format!("kalman:{shape}")],
        &[&shape, "noise_var", "expected length 2, got 1"],
    );
    let nan_fir = put(
        "nanfir.toml",
        "delay = 2\ngamma = [1.0]\ncoefficients = [[0.5, nan]]\n",
    );
    check(
        &["--controller", &format!("predictor:{nan_fir}")],
        &[&nan_fir, "coefficients[0][1]", "NaN"],
    );
    let online = put(
        "online.toml",
        "delay = 2\ngamma = [1.0]\ncoefficients = [[0.5, 0.5]]\n[online]\nforgetting = 1.2\nprior_var = [1.0]\n",
    );
    check(
        &["--controller", &format!("predictor:{online}")],
        &[&online, "online.forgetting", "1.2"],
    );
    let online_shape = put(
        "online-shape.toml",
        "delay = 2\ngamma = [1.0]\ncoefficients = [[0.5, 0.5]]\nonline = { forgetting = 0.999, prior_var = [1.0, 2.0] }\n",
    );
    check(
        &["--controller", &format!("predictor:{online_shape}")],
        &[
            &online_shape,
            "online.prior_var",
            "expected length 1, got 2",
        ],
    );
    let wrong_kind = put(
        "kind.toml",
        "kind = \"polc\"\ndelay = 2\ngamma = [1.0]\nweights = [1.0]\ngains = [0.5]\n",
    );
    check(
        &["--controller", &format!("kalman:{wrong_kind}")],
        &[&wrong_kind, "'kind'", "kalman"],
    );
    let two = put(
        "two.toml",
        "delay = 2\ngamma = [1.0, 1.0]\nweights = [1.0, 1.0]\ngains = [0.5, 0.5]\n",
    );
    check(
        &["--controller", &format!("polc:{two}")],
        &["--controller", "2 modes", "70 modes"],
    );
    check(
        &["--alpha-scheme", "global"],
        &["--alpha-scheme", "--denoise paper"],
    );
    let tuned = put(
        "tuned.toml",
        "command = \"x\"\nalpha_table = []\nalpha_modes = []\npaper = []\n[[noisy]]\nmagnitude = 15.0\nmodes = 3\nnormalisation = \"frame\"\ngains = [0.1, 0.2]\nvalidation_sr = 0.5\n",
    );
    check(
        &["--tuned", &tuned],
        &[&tuned, "noisy[0]", "2 gains for 3 modes"],
    );
}

#[test]
fn a_fitted_predictive_controller_is_saved_and_reloaded_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    let (saved, a, b) = (p("kalman.toml"), p("a.json"), p("b.json"));
    let base = [
        "simulate",
        "--mag",
        "14",
        "--modes",
        "20",
        "--iterations",
        "150",
        "--discard",
        "50",
    ];
    let run = |extra: &[&str], out: &str| {
        let o = tetrad()
            .args(base)
            .args(extra)
            .args(["--out", out])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
        v
    };
    let fitted = run(&["--controller", "kalman", "--save-controller", &saved], &a);
    let text = std::fs::read_to_string(&saved).unwrap();
    assert!(
        text.starts_with("kind = \"kalman\"") && text.contains("ar = "),
        "{text}"
    );
    let reloaded = run(&["--controller", &format!("kalman:{saved}")], &b);
    for key in ["sr_marechal_2200nm", "residual_rms_nm", "controller"] {
        assert_eq!(fitted[key], reloaded[key], "{key}");
        assert!(!fitted[key].is_null(), "{key}: {fitted}");
    }
    assert!(
        fitted["sr_marechal_2200nm"].as_f64().unwrap() > 0.3,
        "{fitted}"
    );
    assert!(
        fitted["controller"]
            .as_str()
            .unwrap()
            .starts_with("kalman(20 modes")
    );
}
