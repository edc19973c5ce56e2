//! The closed loop against OOPAO.

use std::path::Path;

use tetrad_sim::{ModalBasisConfig, NoProcessing, ScaoConfig, System, preset};

fn vlt(mag: f64) -> ScaoConfig {
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    cfg.control.modal_basis = ModalBasisConfig::File {
        path: root.join("data/oopao-vlt/M2C_KL.npy"),
    };
    cfg.run.magnitude = mag;
    cfg
}

fn read_f32(path: &Path) -> (Vec<usize>, Vec<f64>) {
    let bytes = std::fs::read(path).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = npy.shape().iter().map(|&s| s as usize).collect();
    (
        shape,
        npy.into_vec::<f32>()
            .unwrap()
            .into_iter()
            .map(f64::from)
            .collect(),
    )
}

#[test]
fn interaction_matrix_matches_oopao_on_the_first_20_modes() {
    let mut cfg = vlt(10.0);
    cfg.control.modes = Some(20);
    let sys = System::new(cfg).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/oopao-vlt");
    let (shape, im) = read_f32(&root.join("interaction_matrix_KL125.npy"));
    let (rows, cols) = (shape[0], shape[1]);
    let bytes = std::fs::read(root.join("valid_pixel_mask_48x48.npy")).unwrap();
    let mask = npyz::NpyFile::new(&bytes[..])
        .unwrap()
        .into_vec::<u8>()
        .unwrap();
    let ours = &sys.geometry.valid;
    let differ = (0..20 * 20)
        .filter(|&k| ours[[k / 20, k % 20]] != (mask[(2 + k / 20) * 48 + 2 + k % 20] != 0))
        .count();
    eprintln!("valid pixels differing from OOPAO's (one pupil): {differ}");
    assert_eq!(differ, 0, "valid pixels differing from OOPAO's");
    assert_eq!(
        sys.geometry.reference.len(),
        rows,
        "valid pixels: {} slopes vs OOPAO {rows}",
        sys.geometry.reference.len()
    );
    let n = sys.n_modes;
    for k in 0..20 {
        let a: Vec<f64> = (0..rows).map(|i| sys.interaction[i * n + k]).collect();
        let b: Vec<f64> = (0..rows).map(|i| im[i * cols + k]).collect();
        let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
        let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
        let corr = dot / (na * nb);
        eprintln!("mode {k}: correlation {corr:.4}, norm ratio {:.3}", na / nb);
        assert!(corr > 0.998, "mode {k}: correlation {corr}");
        let ratio = na / nb;
        assert!(
            (ratio - 1.0).abs() < 0.02,
            "mode {k}: norm ratio {ratio} (OOPAO's push-pull ±1 nm)"
        );
    }
    eprintln!("calibration {:.2} s", sys.calibration_s);
}

#[test]
fn preset_photometry_gives_the_paper_photon_count() {
    let sys = System::new({
        let mut c = vlt(10.0);
        c.control.modes = Some(5);
        c
    })
    .unwrap();
    let p = sys.photons_per_frame();
    assert!((p / 35308.0 - 1.0).abs() < 0.01, "{p}");
    let frame = sys.pyramid.frame(&vec![0.0; 80 * 80], p);
    let sum: f64 = frame.iter().sum();
    assert!((sum / 35308.0 - 1.0).abs() < 0.01, "{sum}");
}

#[test]
fn a_zero_flux_run_produces_no_nan() {
    let mut cfg = vlt(40.0); // ~4e-8 photons per frame
    cfg.control.modes = Some(10);
    cfg.detector.ron = 0.0;
    cfg.run.iterations = 12;
    cfg.run.discard = 2;
    let sys = System::new(cfg).unwrap();
    let r = sys.run(&mut NoProcessing, |_| {}).unwrap();
    assert!(
        r.residual_rms_nm.is_finite()
            && r.sr_marechal_2200nm.is_finite()
            && r.sr_long_exposure_k.is_finite()
    );
    assert!(r.residual_rms_nm_per_step.iter().all(|v| v.is_finite()));
}

#[test]
fn same_seed_same_numbers_at_one_and_two_threads() {
    let mut cfg = vlt(14.0);
    cfg.run.iterations = 15;
    cfg.run.discard = 5;
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let sys = System::new(cfg.clone()).unwrap();
            sys.run(&mut NoProcessing, |_| {}).unwrap()
        })
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.residual_rms_nm_per_step, b.residual_rms_nm_per_step);
    assert_eq!(
        a.sr_long_exposure_k.to_bits(),
        b.sr_long_exposure_k.to_bits()
    );
}

#[test]
fn our_kl_basis_is_orthonormal_and_close_to_oopao() {
    let mut cfg = vlt(10.0);
    cfg.control.modal_basis = ModalBasisConfig::Kl;
    cfg.control.modes = Some(20);
    let t0 = std::time::Instant::now();
    let sys = System::new(cfg).unwrap();
    eprintln!(
        "KL + calibration of 20 modes: {:.2} s",
        t0.elapsed().as_secs_f64()
    );
    let na = sys.dm.n_actuators();
    let nm = sys.n_modes_available;
    assert_eq!(nm, na - 1);
    // mode OPDs over the pupil: 1 m RMS, zero mean, orthogonal
    let f = sys.dm.influence();
    let np = sys.dm.pupil_pixels().len();
    let opd = |k: usize| -> Vec<f64> {
        f.chunks_exact(na)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .map(|(i, v)| v * sys.m2c[i * nm + k])
                    .sum()
            })
            .collect()
    };
    let modes: Vec<Vec<f64>> = (0..10).map(opd).collect();
    for (a, ma) in modes.iter().enumerate() {
        let mean = ma.iter().sum::<f64>() / np as f64;
        assert!(mean.abs() < 1e-6, "mode {a} mean {mean}");
        for (b, mb) in modes.iter().enumerate() {
            let dot = ma.iter().zip(mb).map(|(x, y)| x * y).sum::<f64>() / np as f64;
            let expect = if a == b { 1.0 } else { 0.0 };
            assert!((dot - expect).abs() < 1e-6, "modes {a},{b}: {dot}");
        }
    }
    // the first 10 span the same space as OOPAO's (tip/tilt, focus, astigmatism… up to order)
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/oopao-vlt");
    let (shape, m2c_oopao) = read_f32(&root.join("M2C_KL.npy"));
    let no = shape[1];
    for k in [0usize, 1, 2] {
        let ours = &modes[k];
        // best projection of our mode onto OOPAO's first 6 modes
        let mut captured = 0.0;
        for j in 0..6 {
            let theirs: Vec<f64> = f
                .chunks_exact(na)
                .map(|row| {
                    row.iter()
                        .enumerate()
                        .map(|(i, v)| v * m2c_oopao[i * no + j])
                        .sum()
                })
                .collect();
            let tn = theirs.iter().map(|x| x * x).sum::<f64>();
            let c = ours.iter().zip(&theirs).map(|(x, y)| x * y).sum::<f64>();
            captured += c * c / tn;
        }
        let frac = captured / ours.iter().map(|x| x * x).sum::<f64>();
        eprintln!(
            "our mode {k}: {:.4} of its energy in OOPAO's first 6 modes",
            frac
        );
        assert!(frac > 0.95, "mode {k}: {frac}");
    }
}

#[test]
fn recordings_psf_and_modal_coefficients() {
    use tetrad_sim::RunOptions;
    let mut cfg = vlt(12.0);
    cfg.control.modes = Some(30);
    cfg.run.iterations = 10;
    cfg.run.discard = 2;
    let sys = System::new(cfg).unwrap();
    let opts = RunOptions {
        psf_padding: Some(2),
        kl_coefficients: Some(5),
        frame_stride: Some(3),
        ..RunOptions::default()
    };
    let (r, rec) = sys.run_with(&mut NoProcessing, &opts, |_| {}).unwrap();
    // frames at steps 2, 5, 8: the noisy frame scatters around its noiseless expectation
    let frames = rec.frames.as_ref().unwrap();
    assert_eq!(frames.steps, vec![2, 5, 8]);
    assert_eq!(frames.noisy.len(), 3 * 48 * 48);
    assert_eq!(frames.noiseless.len(), 3 * 48 * 48);
    let total = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>();
    let (sn, s0) = (total(&frames.noisy), total(&frames.noiseless));
    assert!(frames.noisy != frames.noiseless);
    assert!(
        (sn - s0).abs() < 5.0 * (s0 + 3.0 * 48.0 * 48.0).sqrt(),
        "{sn} vs {s0}"
    );
    let (side, psf) = rec.psf.unwrap();
    assert_eq!(side, 160);
    let peak = psf.iter().copied().fold(0.0, f64::max);
    let centre = psf[(side / 2) * side + side / 2];
    assert!(
        (centre - r.sr_long_exposure_k).abs() < 1e-9,
        "{centre} vs {}",
        r.sr_long_exposure_k
    );
    assert!(peak >= centre && peak <= 1.0 + 1e-9);
    let (n, c) = rec.kl_coefficients.unwrap();
    assert_eq!((n, c.len()), (5, 50));
    assert!(c.iter().all(|v| v.is_finite()));
}

#[test]
fn bad_configurations_are_errors_naming_the_key() {
    for (edit, key) in [
        (
            Box::new(|c: &mut ScaoConfig| c.run.discard = c.run.iterations)
                as Box<dyn Fn(&mut ScaoConfig)>,
            "run.discard",
        ),
        (
            Box::new(|c: &mut ScaoConfig| c.atmosphere.r0 = -1.0),
            "atmosphere.r0",
        ),
        (
            Box::new(|c: &mut ScaoConfig| c.detector.ron = f64::NAN),
            "detector.ron",
        ),
        (
            Box::new(|c: &mut ScaoConfig| c.dm.coupling = 1.5),
            "dm.coupling",
        ),
        (
            Box::new(|c: &mut ScaoConfig| c.control.delay = 0),
            "control.delay",
        ),
    ] {
        let mut cfg = vlt(10.0);
        edit(&mut cfg);
        let err = System::new(cfg).err().expect("an error");
        assert!(err.to_string().contains(key), "{err}");
    }
    let bad = tetrad_sim::ScaoConfig::from_toml_str("[telescope]\ndiamter = 8.0\n");
    assert!(bad.is_err());
}

/// The vlt-paper loop on OOPAO's KL basis at OOPAO's operating points (1200 steps, the first 200
/// discarded; `data/oopao-vlt/README.md`): OOPAO measured 98–101 nm at mag 10 (340 modes) and
/// 182–186 nm at mag 14 (125 modes) on two seeds, with a seed-to-seed scatter of 3–4 nm. Our
/// three-seed mean must lie within the scatter of a difference of means (2·s·√(1/3 + 1/2) with
/// s = 4 nm: 7.3 nm) of OOPAO's two-seed mean, every seed within 2·s of OOPAO's range, and the
/// long-exposure K-band peak within 0.3 points of the Maréchal SR (as OOPAO's own runs).
#[test]
fn the_loop_matches_oopao_at_mag_10_and_14() {
    let s = 4.0;
    for (mag, modes, oopao) in [(10.0, 340usize, (98.0, 101.0)), (14.0, 125, (182.0, 186.0))] {
        let mut rms = Vec::new();
        for seed in [1u64, 11, 21] {
            let mut cfg = vlt(mag);
            cfg.control.modes = Some(modes);
            cfg.run.iterations = 1200;
            cfg.run.discard = 200;
            cfg.run.atmosphere_seed = seed;
            cfg.run.noise_seed = seed + 500;
            let r = System::new(cfg)
                .unwrap()
                .run(&mut NoProcessing, |_| {})
                .unwrap();
            eprintln!(
                "mag {mag}, {modes} modes, seed {seed}: RMS {:.1} nm, SR {:.4}, long-exposure {:.4}",
                r.residual_rms_nm, r.sr_marechal_2200nm, r.sr_long_exposure_k
            );
            assert!(
                r.residual_rms_nm > oopao.0 - 2.0 * s && r.residual_rms_nm < oopao.1 + 2.0 * s,
                "mag {mag} seed {seed}: {} nm against OOPAO's {oopao:?}",
                r.residual_rms_nm
            );
            assert!(
                (r.sr_long_exposure_k - r.sr_marechal_2200nm).abs() < 0.003,
                "mag {mag} seed {seed}: long-exposure {} vs Maréchal {}",
                r.sr_long_exposure_k,
                r.sr_marechal_2200nm
            );
            rms.push(r.residual_rms_nm);
        }
        let ours = rms.iter().sum::<f64>() / 3.0;
        let theirs = 0.5 * (oopao.0 + oopao.1);
        let tol = 2.0 * s * (1.0f64 / 3.0 + 0.5).sqrt();
        eprintln!("mag {mag}: mean {ours:.1} nm, OOPAO {theirs:.1} nm (tolerance {tol:.1})");
        assert!(
            (ours - theirs).abs() < tol,
            "mag {mag}: mean {ours} nm vs OOPAO {theirs} nm"
        );
    }
}

/// Science metrics against theory in the real loop: with no turbulence and no noise the residual
/// is zero and both Strehl ratios are 1; with a weak atmosphere (r0 = 1 m) the long-exposure peak
/// and the Maréchal approximation agree to the order of the neglected term, σ⁴/2 (σ the residual
/// phase RMS at 2.2 µm).
#[test]
fn strehl_is_one_at_zero_residual_and_marechal_holds_at_small_residual() {
    let mut cfg = vlt(10.0);
    cfg.control.modes = Some(50);
    cfg.atmosphere.r0 = 1.0e4;
    cfg.detector.ron = 0.0;
    cfg.detector.photon_noise = false;
    cfg.run.iterations = 60;
    cfg.run.discard = 10;
    let r = System::new(cfg)
        .unwrap()
        .run(&mut NoProcessing, |_| {})
        .unwrap();
    eprintln!(
        "r0 = 10 km, no noise: RMS {:.2e} nm, SR {:.9}, long-exposure {:.9}",
        r.residual_rms_nm, r.sr_marechal_2200nm, r.sr_long_exposure_k
    );
    assert!(r.residual_rms_nm < 0.5, "{}", r.residual_rms_nm);
    assert!((r.sr_marechal_2200nm - 1.0).abs() < 1e-6);
    assert!((r.sr_long_exposure_k - 1.0).abs() < 1e-6);

    let mut cfg = vlt(8.0);
    cfg.control.modes = Some(125);
    cfg.atmosphere.r0 = 1.0;
    cfg.run.iterations = 300;
    cfg.run.discard = 100;
    let r = System::new(cfg)
        .unwrap()
        .run(&mut NoProcessing, |_| {})
        .unwrap();
    let sigma = 2.0 * std::f64::consts::PI * r.residual_rms_nm * 1e-9 / 2.2e-6;
    eprintln!(
        "r0 = 1 m: RMS {:.1} nm (σ = {sigma:.3} rad), SR {:.5}, long-exposure {:.5}, bound {:.5}",
        r.residual_rms_nm,
        r.sr_marechal_2200nm,
        r.sr_long_exposure_k,
        sigma.powi(4) / 2.0
    );
    assert!(sigma < 0.3, "not a small residual: σ = {sigma}");
    assert!(
        (r.sr_long_exposure_k - r.sr_marechal_2200nm).abs() < sigma.powi(4) / 2.0,
        "long-exposure {} vs Maréchal {}",
        r.sr_long_exposure_k,
        r.sr_marechal_2200nm
    );
}
