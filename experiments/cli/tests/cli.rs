//! The `tetrad` command line: good input works, bad input fails cleanly and leaves no output.

use std::path::{Path, PathBuf};
use std::process::Command;

use tetrad_experiments::npy::{read_frames, write_f32_atomic};

fn tetrad() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tetrad"))
}

fn write_f32(path: &Path, shape: &[u64], v: Vec<f32>) {
    write_f32_atomic(path, shape, v.into_iter()).unwrap();
}

/// Write a `.npy` of any element type (f64, i32 cases) filled with `value`.
fn write_npy<T: npyz::AutoSerialize + Copy>(path: &Path, shape: &[u64], value: T) {
    use npyz::WriterBuilder;
    let file = std::fs::File::create(path).unwrap();
    let mut w = std::io::BufWriter::new(file);
    let mut wr = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut w)
        .begin_nd()
        .unwrap();
    let n: u64 = shape.iter().product();
    wr.extend(std::iter::repeat_n(value, n as usize)).unwrap();
    wr.finish().unwrap();
}

fn frame_values(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7919) % 13) as f32 * 0.5 - 1.0)
        .collect()
}

/// Run, expecting failure; returns stderr. The output path must not exist afterwards (or keep
/// its previous content).
/// Run tetrad with `args` and require success.
fn succeeds(args: &[&str]) {
    let out = tetrad().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn fails(args: &[&str], output: &Path, expect: &[&str]) {
    std::fs::write(output, b"previous").unwrap();
    let out = tetrad().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} succeeded: {err}");
    for e in expect {
        assert!(err.contains(e), "{args:?}: stderr lacks '{e}': {err}");
    }
    assert_eq!(
        std::fs::read(output).unwrap(),
        b"previous",
        "output clobbered"
    );
    let leftovers: Vec<PathBuf> = std::fs::read_dir(output.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[test]
fn denoises_frames_and_stacks_of_f32_and_f64() {
    let dir = tempfile::tempdir().unwrap();
    let inp = dir.path().join("in.npy");
    let out = dir.path().join("out.npy");
    write_f32(&inp, &[3, 40, 44], frame_values(3 * 40 * 44));
    let r = tetrad()
        .args([
            "denoise",
            inp.to_str().unwrap(),
            out.to_str().unwrap(),
            "--alpha",
            "2",
            "--threads",
            "1",
        ])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains("3 frame(s)")
            && stderr.contains("ms per frame")
            && stderr.contains("sigma"),
        "{stderr}"
    );
    let f = read_frames(&out).unwrap();
    assert_eq!(f.data.dim(), (3, 40, 44));
    assert!(!f.single);
    assert!(f.data.iter().all(|v| v.is_finite()));

    // single f64 frame, all zero → [H, W] f32, finite
    let zero = dir.path().join("zero.npy");
    write_npy(&zero, &[48, 48], 0f64);
    let r = tetrad()
        .args([
            "denoise",
            zero.to_str().unwrap(),
            out.to_str().unwrap(),
            "--basis",
            "dct",
            "--estimator",
            "mad",
        ])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let f = read_frames(&out).unwrap();
    assert!(f.single);
    assert_eq!(f.data.dim(), (1, 48, 48));
    assert!(f.data.iter().all(|v| *v == 0.0));
}

#[test]
fn bad_input_gives_clear_errors_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.npy");
    let o = out.to_str().unwrap();

    let nan = dir.path().join("nan.npy");
    let mut v = frame_values(2 * 48 * 48);
    v[48 * 48 + 5 * 48 + 7] = f32::NAN;
    write_f32(&nan, &[2, 48, 48], v);
    fails(
        &["denoise", nan.to_str().unwrap(), o],
        &out,
        &["frame 1", "row 5", "col 7", "not finite"],
    );

    let inf = dir.path().join("inf.npy");
    let mut v = frame_values(48 * 48);
    v[3] = f32::INFINITY;
    write_f32(&inf, &[48, 48], v);
    fails(
        &["denoise", inf.to_str().unwrap(), o],
        &out,
        &["frame 0", "row 0", "col 3"],
    );

    let rank = dir.path().join("rank.npy");
    write_f32(&rank, &[2304], frame_values(2304));
    fails(
        &["denoise", rank.to_str().unwrap(), o],
        &out,
        &["[2304]", "[H, W]"],
    );

    let small = dir.path().join("small.npy");
    write_f32(&small, &[6, 48], frame_values(6 * 48));
    fails(
        &["denoise", small.to_str().unwrap(), o],
        &out,
        &["6x48", "smaller than one 8x8 block"],
    );

    let empty = dir.path().join("empty.npy");
    write_f32(&empty, &[0, 48, 48], vec![]);
    fails(
        &["denoise", empty.to_str().unwrap(), o],
        &out,
        &["empty stack"],
    );

    let trunc = dir.path().join("trunc.npy");
    write_f32(&trunc, &[2, 48, 48], frame_values(2 * 48 * 48));
    let bytes = std::fs::read(&trunc).unwrap();
    std::fs::write(&trunc, &bytes[..bytes.len() - 100]).unwrap();
    fails(
        &["denoise", trunc.to_str().unwrap(), o],
        &out,
        &["trunc.npy", "not a readable .npy"],
    );

    let garbage = dir.path().join("garbage.npy");
    std::fs::write(&garbage, b"this is not numpy").unwrap();
    fails(
        &["denoise", garbage.to_str().unwrap(), o],
        &out,
        &["garbage.npy"],
    );

    // integers are detector counts (read as float32); bool is not a frame
    let bools = dir.path().join("bools.npy");
    write_npy(&bools, &[48, 48], true);
    fails(
        &["denoise", bools.to_str().unwrap(), o],
        &out,
        &["dtype |b1", "float32, float64 or integers"],
    );

    let good = dir.path().join("good.npy");
    write_f32(&good, &[48, 48], frame_values(48 * 48));
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "alpha = 2.0\nblok = 8\n").unwrap();
    fails(
        &[
            "denoise",
            good.to_str().unwrap(),
            o,
            "--config",
            cfg.to_str().unwrap(),
        ],
        &out,
        &["bad.toml", "blok"],
    );
    fails(
        &["denoise", good.to_str().unwrap(), o, "--basis", "bior9.9"],
        &out,
        &["bior9.9"],
    );
    fails(
        &["denoise", good.to_str().unwrap(), o, "--alpha=-1"],
        &out,
        &["alpha"],
    );
    fails(
        &[
            "denoise",
            dir.path().join("missing.npy").to_str().unwrap(),
            o,
        ],
        &out,
        &["missing.npy"],
    );
}

#[test]
fn bench_prints_json_with_the_required_fields() {
    let r = tetrad()
        .args(["bench", "denoise", "--threads", "1", "--repeats", "1"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    for key in [
        "median_ms_per_frame",
        "p90_ms_per_frame",
        "frame_shape",
        "threads",
        "config",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["frame_shape"], serde_json::json!([48, 48]));
    assert_eq!(v["threads"], 1);
    assert_eq!(v["config"]["group_size"], 16);
}

#[test]
fn same_output_bits_at_one_and_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let inp = tetrad_experiments::reference::default_data_dir().join("sample_mag14_noisy.npy");
    let mut outs = Vec::new();
    for t in ["1", "2"] {
        let out = dir.path().join(format!("out{t}.npy"));
        let r = tetrad()
            .args([
                "denoise",
                inp.to_str().unwrap(),
                out.to_str().unwrap(),
                "--threads",
                t,
            ])
            .output()
            .unwrap();
        assert!(r.status.success());
        outs.push(std::fs::read(&out).unwrap());
    }
    assert_eq!(outs[0], outs[1]);
}

#[test]
fn simulate_writes_a_result_file_and_rejects_bad_options() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.json");
    let r = tetrad()
        .args([
            "simulate",
            "--mag",
            "14",
            "--iterations",
            "12",
            "--discard",
            "4",
            "--modes",
            "30",
            "--denoise",
            "paper",
        ])
        .args(["--seed", "3", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    for key in [
        "sr_marechal_2200nm",
        "sr_long_exposure_k",
        "residual_rms_nm",
        "ms_per_iteration_median",
        "calibration_s",
        "photons_per_frame_mean",
        "config",
        "denoise",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["config"]["run"]["atmosphere_seed"], 3);
    assert_eq!(v["modes"], 30);
    assert!(v["processor"].as_str().unwrap().starts_with("paper"));
    let p = v["photons_per_frame_mean"].as_f64().unwrap();
    assert!((p / (35308.0 * 10f64.powf(-1.6)) - 1.0).abs() < 0.01, "{p}");

    let bad_cfg = dir.path().join("bad.toml");
    std::fs::write(&bad_cfg, "[run]\nmagnitud = 3\n").unwrap();
    for (args, expect) in [
        (vec!["--preset", "nope"], "unknown preset"),
        (vec!["--iterations", "10", "--discard", "10"], "--discard"),
        (vec!["--denoise", "magic"], "unknown processor"),
        (vec!["--config", bad_cfg.to_str().unwrap()], "magnitud"),
        (vec!["--pupils", "hadamard"], "--denoise paper"),
        (
            vec!["--denoise", "paper", "--pupils", "quads"],
            "unknown pupil transform",
        ),
        (
            vec!["--denoise", "paper", "--basis", "pca:/nonexistent.npz"],
            "nonexistent",
        ),
    ] {
        let r = tetrad()
            .arg("simulate")
            .args(&args)
            .args(["--out", out.to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success(), "{args:?}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
}

#[test]
fn trains_a_pca_basis_from_frames_and_denoises_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("train.npy");
    // 30 smooth 48x48 frames with varying structure
    let mut v = Vec::with_capacity(30 * 48 * 48);
    for f in 0..30 {
        for i in 0..48 * 48 {
            let (y, x) = ((i / 48) as f32, (i % 48) as f32);
            v.push(5.0 + 3.0 * (0.2 * y + 0.05 * f as f32).sin() * (0.15 * x).cos());
        }
    }
    write_f32(&frames, &[30, 48, 48], v);
    let basis = dir.path().join("pca.npz");
    let (frames_s, basis_s) = (frames.to_str().unwrap(), basis.to_str().unwrap());
    succeeds(&[
        "train-pca",
        "--frames-from",
        frames_s,
        "--components",
        "6",
        "--out",
        basis_s,
    ]);
    let input = dir.path().join("in.npy");
    write_f32(&input, &[48, 48], frame_values(48 * 48));
    let denoised = dir.path().join("out.npy");
    let spec = format!("pca:{}", basis.display());
    let (input_s, denoised_s) = (input.to_str().unwrap(), denoised.to_str().unwrap());
    succeeds(&["denoise", input_s, denoised_s, "--basis", &spec]);
    let f = read_frames(&denoised).unwrap();
    assert!(f.data.iter().all(|v| v.is_finite()));
    // the same basis file on a frame of another geometry, a wrong block size, a corrupt file
    let small = dir.path().join("small.npy");
    write_f32(&small, &[32, 32], frame_values(32 * 32));
    let target = dir.path().join("never.npy");
    let denoise_fails = |input: &Path, extra: &[&str], expect: &[&str]| {
        let mut args = vec!["denoise", input.to_str().unwrap(), target.to_str().unwrap()];
        args.extend_from_slice(extra);
        fails(&args, &target, expect);
    };
    denoise_fails(&small, &["--basis", &spec], &["48x48"]);
    denoise_fails(&input, &["--basis", &spec, "--block", "16"], &["block"]);
    // a basis of the detector frame refuses the Hadamard channels; one trained on them works
    denoise_fails(
        &input,
        &["--basis", &spec, "--pupils", "hadamard"],
        &["'frame'", "'hadamard'"],
    );
    let had_basis = dir.path().join("pca-had.npz");
    succeeds(&[
        "train-pca",
        "--pupils",
        "hadamard",
        "--classes",
        "quarter",
        "--components",
        "6",
        "--frames-from",
        frames_s,
        "--out",
        had_basis.to_str().unwrap(),
    ]);
    let had_spec = format!("pca:{}", had_basis.display());
    succeeds(&[
        "denoise", input_s, denoised_s, "--basis", &had_spec, "--pupils", "hadamard",
    ]);
    assert!(
        read_frames(&denoised)
            .unwrap()
            .data
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
    );
    let mut bytes = std::fs::read(&basis).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5A;
    let corrupt = dir.path().join("corrupt.npz");
    std::fs::write(&corrupt, &bytes).unwrap();
    let cspec = format!("pca:{}", corrupt.display());
    denoise_fails(&input, &["--basis", &cspec], &["corrupt.npz"]);
}

#[test]
fn trains_a_frame_kl_basis_and_denoises_with_it_and_with_the_wiener_stage() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("train.npy");
    // 40 smooth, positive 40x36 frames (not a multiple of the block: the frame scope keeps the
    // detector's shape)
    let (h, w) = (40usize, 36usize);
    let mut v = Vec::with_capacity(40 * h * w);
    for f in 0..40 {
        for i in 0..h * w {
            let (y, x) = ((i / w) as f32, (i % w) as f32);
            v.push(
                5.0 + 3.0 * (0.2 * y + 0.07 * f as f32).sin() * (0.15 * x + 0.03 * f as f32).cos(),
            );
        }
    }
    write_f32(&frames, &[40, h as u64, w as u64], v);
    let basis = dir.path().join("kl.npz");
    let (frames_s, basis_s) = (frames.to_str().unwrap(), basis.to_str().unwrap());
    succeeds(&[
        "train-pca",
        "--scope",
        "frame",
        "--frames-from",
        frames_s,
        "--components",
        "12",
        "--out",
        basis_s,
    ]);
    let kl = tetrad_bases::learned::FrameKl::load(&basis).unwrap();
    assert_eq!(kl.dims(), (h, w));
    assert!(kl.len() <= 12 && !kl.is_empty());
    let input = dir.path().join("in.npy");
    write_f32(&input, &[h as u64, w as u64], frame_values(h * w));
    let denoised = dir.path().join("out.npy");
    let (input_s, denoised_s) = (input.to_str().unwrap(), denoised.to_str().unwrap());
    let spec = format!("kl:{}", basis.display());
    succeeds(&[
        "denoise", input_s, denoised_s, "--basis", &spec, "--alpha", "1",
    ]);
    // the basis's own estimate, through the CLI
    let got = read_frames(&denoised).unwrap().data;
    let sigma = tetrad_denoise::Denoiser::new(tetrad_denoise::DenoiseConfig::default())
        .unwrap()
        .estimate_sigma(
            ndarray::Array2::from_shape_vec((h, w), frame_values(h * w))
                .unwrap()
                .view(),
        )
        .unwrap();
    let mut want = vec![0f32; h * w];
    kl.estimate(
        &frame_values(h * w),
        tetrad_bases::learned::PixelNoise::Sigma(sigma),
        1.0,
        None,
        &mut want,
    )
    .unwrap();
    assert_eq!(got.as_slice().unwrap(), &want[..]);
    // bad uses name what is wrong
    let target = dir.path().join("never.npz");
    fails(
        &[
            "train-pca",
            "--scope",
            "frame",
            "--frames-from",
            frames_s,
            "--keep",
            "3",
            "--out",
            target.to_str().unwrap(),
        ],
        &target,
        &["--keep"],
    );
    let never = dir.path().join("never.npy");
    let small = dir.path().join("small.npy");
    write_f32(&small, &[32, 32], frame_values(32 * 32));
    fails(
        &[
            "denoise",
            small.to_str().unwrap(),
            never.to_str().unwrap(),
            "--basis",
            &spec,
        ],
        &never,
        &["'basis'", "40x36", "32x32"],
    );
    fails(
        &[
            "denoise",
            input_s,
            never.to_str().unwrap(),
            "--basis",
            &spec,
            "--pupils",
            "hadamard",
        ],
        &never,
        &["'pupils'"],
    );
    // the Wiener stage from a filter config, on a frame of the paper's size
    let cfg = dir.path().join("wiener.toml");
    std::fs::write(&cfg, "wiener = true\n").unwrap();
    let input48 = dir.path().join("in48.npy");
    write_f32(&input48, &[48, 48], frame_values(48 * 48));
    let (a, b) = (dir.path().join("w.npy"), dir.path().join("h.npy"));
    let i48 = input48.to_str().unwrap();
    succeeds(&[
        "denoise",
        i48,
        a.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    succeeds(&["denoise", i48, b.to_str().unwrap()]);
    assert_ne!(read_frames(&a).unwrap().data, read_frames(&b).unwrap().data);
    // the headroom study checks its further filters before any loop
    let out = dir.path().join("headroom-out");
    let o = out.to_str().unwrap();
    fails(
        &[
            "experiment",
            "headroom",
            "--out",
            o,
            "--filter",
            "no-equals-sign",
        ],
        &out,
        &["--filter no-equals-sign", "NAME=FILE"],
    );
    fails(
        &[
            "experiment",
            "headroom",
            "--out",
            o,
            "--filter",
            "x=/nonexistent/f.toml",
        ],
        &out,
        &["--filter x", "/nonexistent/f.toml"],
    );
    std::fs::write(&cfg, "wiener = true\ntemporal = 1\nloop_refresh = 4\n").unwrap();
    let c = format!("w={}", cfg.display());
    fails(
        &["experiment", "headroom", "--out", o, "--filter", &c],
        &out,
        &["--filter w", "'wiener'"],
    );
}

#[test]
fn loop_mode_refreshing_every_frame_is_the_per_frame_filter() {
    let dir = tempfile::tempdir().unwrap();
    let src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/oopao-vlt/sample_mag14_noisy.npy");
    let src = src.to_str().unwrap();
    let out = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    succeeds(&["denoise", src, &out("frame.npy"), "--threads", "1"]);
    succeeds(&["denoise", src, &out("loop1.npy"), "--loop-mode", "1"]);
    succeeds(&["denoise", src, &out("loop5.npy"), "--loop-mode", "5"]);
    let frame = read_frames(Path::new(&out("frame.npy"))).unwrap().data;
    let loop1 = read_frames(Path::new(&out("loop1.npy"))).unwrap().data;
    let loop5 = read_frames(Path::new(&out("loop5.npy"))).unwrap().data;
    let bits = |a: ndarray::ArrayView2<'_, f32>| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    use ndarray::Axis;
    for i in 0..frame.dim().0 {
        let (f, l1, l5) = (
            frame.index_axis(Axis(0), i),
            loop1.index_axis(Axis(0), i),
            loop5.index_axis(Axis(0), i),
        );
        assert_eq!(bits(l1), bits(f), "refresh 1, frame {i}");
        // frames 0, 5, 10, 15 refresh: the per-frame filter's bits; the others reuse
        assert_eq!(bits(l5) == bits(f), i % 5 == 0, "refresh 5, frame {i}");
    }
    let bad = out("bad.npy");
    fails(
        &["denoise", src, &bad, "--loop-mode", "0"],
        Path::new(&bad),
        &["loop_refresh"],
    );
    fails(
        &["denoise", src, &bad, "--loop-mode", "2", "--noise", "map"],
        Path::new(&bad),
        &["--loop-mode", "'noise'"],
    );
}

/// A 40-step denoised loop at mag 15 (30 modes, seed 5) with `extra` options: its result JSON.
fn short_denoised_loop(dir: &Path, name: &str, extra: &[&str]) -> serde_json::Value {
    let out = dir.join(name);
    let r = tetrad()
        .args([
            "simulate",
            "--mag",
            "15",
            "--iterations",
            "40",
            "--discard",
            "10",
        ])
        .args(["--modes", "30", "--denoise", "paper", "--seed", "5"])
        .args(extra)
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap()
}

#[test]
fn simulate_loop_mode_refreshing_every_frame_is_the_per_frame_loop() {
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| short_denoised_loop(dir.path(), name, extra);
    let per_frame = run(&[], "a.json");
    let loop1 = run(&["--loop-mode", "1"], "b.json");
    let loop5 = run(&["--loop-mode", "5"], "c.json");
    let key = "residual_rms_nm";
    assert_eq!(per_frame[key], loop1[key]);
    assert_ne!(per_frame[key], loop5[key]);
    assert_eq!(loop5["denoise"]["loop_refresh"], 5);
    assert!(
        loop5["processor"]
            .as_str()
            .unwrap()
            .contains("loop refresh 5")
    );
}

#[test]
fn denoise_temporal_groups_and_rotation_are_the_library_series_at_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/loop-vlt/frames_mag15_loop200.npy");
    let frames = read_frames(&src).unwrap().data;
    // the first 12 frames of the shipped loop stack
    let stack = dir.path().join("stack.npy");
    tetrad_io::write_frames_atomic(
        &stack,
        &frames.slice(ndarray::s![..12, .., ..]).to_owned(),
        false,
    )
    .unwrap();
    let stack = stack.to_str().unwrap();
    let out = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let args = [
        "--temporal",
        "3",
        "--loop-rotate",
        "--loop-mode",
        "6",
        "--loop-sigma-refresh",
        "20",
    ];
    for threads in ["1", "2"] {
        let mut a = vec!["denoise", stack, "", "--threads", threads];
        let o = out(&format!("t{threads}.npy"));
        a[2] = &o;
        a.extend(args);
        succeeds(&a);
    }
    let t1 = read_frames(Path::new(&out("t1.npy"))).unwrap().data;
    let t2 = read_frames(Path::new(&out("t2.npy"))).unwrap().data;
    let bits = |a: &ndarray::Array3<f32>| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&t1), bits(&t2));
    let cfg = tetrad_denoise::DenoiseConfig::from_toml_str(
        "temporal = 3\nloop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20\n",
    )
    .unwrap();
    let mut lm =
        tetrad_denoise::LoopDenoiser::from_denoiser(tetrad_denoise::Denoiser::new(cfg).unwrap())
            .unwrap();
    for i in 0..12 {
        let want = lm
            .denoise(frames.index_axis(ndarray::Axis(0), i))
            .unwrap()
            .frame;
        let got = t1.index_axis(ndarray::Axis(0), i);
        assert!(
            want.iter()
                .zip(got.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "frame {i}"
        );
    }
    let bad = out("bad.npy");
    fails(
        &[
            "denoise",
            stack,
            &bad,
            "--temporal",
            "1",
            "--temporal-positions",
            "9",
        ],
        Path::new(&bad),
        &["'temporal_positions'"],
    );
    fails(
        &["denoise", stack, &bad, "--temporal-positions", "2"],
        Path::new(&bad),
        &["needs `temporal`"],
    );
}

#[test]
fn simulate_with_temporal_groups_is_deterministic_across_thread_counts() {
    let dir = tempfile::tempdir().unwrap();
    let run = |threads: &str, name: &str| {
        let extra = ["--temporal", "3", "--loop-rotate", "--threads", threads];
        short_denoised_loop(dir.path(), name, &extra)
    };
    let (a, b) = (run("1", "a.json"), run("2", "b.json"));
    assert_eq!(a["residual_rms_nm"], b["residual_rms_nm"]);
    assert_eq!(a["denoise"]["temporal"], 3);
    let name = a["processor"].as_str().unwrap();
    assert!(
        name.contains("temporal 3 x 4") && name.contains("rotate"),
        "{name}"
    );
    // the bench times the loop mode with its options
    let r = tetrad()
        .args([
            "bench",
            "denoise",
            "--repeats",
            "1",
            "--threads",
            "1",
            "--temporal",
            "1",
        ])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["temporal"], 1);
    assert!(v["median_ms_per_frame"].as_f64().unwrap() > 0.0);
}

#[test]
fn tune_checks_its_filter_config_before_running_any_loop() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tuned.toml");
    let o = out.to_str().unwrap();
    let tune_fails = |extra: &[&str], expect: &[&str]| {
        let mut args = vec!["tune", "--mags", "15"];
        args.extend(extra);
        args.extend(["--out", o]);
        fails(&args, &out, expect);
    };
    let missing = dir.path().join("missing.toml");
    let missing = missing.to_str().unwrap();
    tune_fails(&["--filter-config", missing], &["missing.toml"]);
    let bad = dir.path().join("bad.toml");
    let b = bad.to_str().unwrap();
    std::fs::write(&bad, "temporal = 1\nnoise = \"map\"\nbogus = 3\n").unwrap();
    tune_fails(&["--filter-config", b], &["bad.toml", "bogus"]);
    // the validation seeds of the predictive tuner: with --predictive-from, and at least one
    tune_fails(
        &["--validation-seeds", "3"],
        &["--validation-seeds", "--predictive-from"],
    );
    let tuned =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sim/presets/vlt-paper-tuned.toml");
    let tuned = tuned.to_str().unwrap();
    tune_fails(
        &["--predictive-from", tuned, "--validation-seeds", "0"],
        &["--validation-seeds", "≥ 1"],
    );
    tune_fails(&["--temporal", "16"], &["'temporal'"]);
    std::fs::write(&bad, "temporal = 1\nnoise = \"map\"\n").unwrap();
    tune_fails(&["--filter-config", b], &["loop mode", "'noise'"]);
}

#[test]
fn bench_frames_writes_scaled_frames_that_bench_denoise_times_in_parallel_loop_mode() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames96");
    let r = tetrad()
        .args(["bench", "frames", "--size", "96", "--frames", "3"])
        .args(["--magnitude", "15", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["subapertures"], 40);
    assert_eq!(v["diameter_m"], 16.0);
    for name in ["noiseless.npy", "noisy_mag15.npy"] {
        let f = tetrad_io::read_frames(&out.join(name)).unwrap();
        assert_eq!(f.data.dim(), (3, 96, 96), "{name}");
    }
    let noisy = out.join("noisy_mag15.npy");
    let r = tetrad()
        .args(["bench", "denoise", "--input", noisy.to_str().unwrap()])
        .args(["--repeats", "1", "--threads", "2", "--loop-mode", "2"])
        .arg("--loop-parallel")
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["loop_parallel"], true);
    assert_eq!(v["threads"], 2);
    assert_eq!(v["frame_shape"], serde_json::json!([96, 96]));
    // `denoise` runs the loop mode of 96² frames on the pool of --threads: the bits of one
    // thread (rotation, and all translations)
    for (name, rotate) in [("rotate", true), ("all", false)] {
        let bytes = |threads: &str| {
            let o = dir.path().join(format!("{name}{threads}.npy"));
            let r = tetrad()
                .arg("denoise")
                .args([noisy.to_str().unwrap(), o.to_str().unwrap()])
                .args(["--loop-mode", "2", "--threads", threads])
                .args(rotate.then_some("--loop-rotate"))
                .output()
                .unwrap();
            assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
            std::fs::read(o).unwrap()
        };
        assert_eq!(bytes("2"), bytes("1"), "{name}");
    }
    // bad sizes and a parallel loop without the loop mode are refused, naming the cause
    let r = tetrad()
        .args(["bench", "frames", "--size", "50", "--out"])
        .arg(dir.path().join("bad"))
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("multiple of 12"));
    assert!(!dir.path().join("bad").exists());
    let r = tetrad()
        .args(["bench", "denoise", "--repeats", "1", "--loop-parallel"])
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--loop-mode"));
}
