//! Behaviour of the collaborative filter on synthetic frames.

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use tetrad_denoise::matching::Matcher;
use tetrad_denoise::{BasisKind, DenoiseConfig, DenoiseError, Denoiser, MatchingMethod};

/// A smooth four-pupil-like frame (e- per pixel).
fn pupils(h: usize, w: usize, level: f64) -> Array2<f64> {
    let centres = [(0.27, 0.27), (0.27, 0.73), (0.73, 0.73), (0.73, 0.27)];
    Array2::from_shape_fn((h, w), |(r, c)| {
        let (y, x) = (r as f64 / h as f64, c as f64 / w as f64);
        centres
            .iter()
            .map(|(cy, cx)| {
                let d2 = ((y - cy).powi(2) + (x - cx).powi(2)) / 0.2f64.powi(2);
                if d2 < 1.0 {
                    level * (1.0 + 0.3 * (9.0 * x).sin() * (7.0 * y).cos())
                } else {
                    0.0
                }
            })
            .sum()
    })
}

fn noisy(clean: &Array2<f64>, ron: f64, seed: u64) -> Array2<f32> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let g = Normal::new(0.0, ron).unwrap();
    clean.mapv(|m| {
        let p = if m > 0.0 {
            Poisson::new(m).unwrap().sample(&mut rng)
        } else {
            0.0
        };
        (p + g.sample(&mut rng)) as f32
    })
}

fn mse(a: &Array2<f32>, b: &Array2<f64>) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - y).powi(2))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn denoising_lowers_the_error_for_every_basis() {
    let clean = pupils(48, 48, 20.0);
    let frame = noisy(&clean, 1.0, 1);
    let before = mse(&frame, &clean);
    for basis in [
        BasisKind::Bior15,
        BasisKind::Bior44,
        BasisKind::Haar,
        BasisKind::Dct,
    ] {
        let cfg = DenoiseConfig {
            basis: basis.into(),
            alpha: 2.5,
            ..DenoiseConfig::default()
        };
        let out = Denoiser::new(cfg).unwrap().denoise(frame.view()).unwrap();
        let after = mse(&out.frame, &clean);
        assert!(
            after < 0.6 * before,
            "{basis:?}: mse {before:.3} -> {after:.3}"
        );
        assert!(
            out.sigma > 2.0 && out.sigma < 6.0,
            "{basis:?} sigma {}",
            out.sigma
        );
    }
}

#[test]
fn any_frame_size_at_least_one_block() {
    let d = Denoiser::new(DenoiseConfig {
        sigma: Some(1.0),
        ..DenoiseConfig::default()
    })
    .unwrap();
    for (h, w) in [(8, 8), (9, 8), (37, 53), (48, 48), (20, 64)] {
        let f = noisy(&pupils(h, w, 5.0), 1.0, 2);
        let out = d.denoise(f.view()).unwrap();
        assert_eq!(out.frame.dim(), (h, w));
        assert!(out.frame.iter().all(|v| v.is_finite()));
    }
    let tiny = Array2::<f32>::zeros((7, 48));
    assert!(matches!(
        d.denoise(tiny.view()),
        Err(DenoiseError::FrameTooSmall { rows: 7, .. })
    ));
}

#[test]
fn zero_and_negative_frames_are_valid_and_non_finite_pixels_are_named() {
    let d = Denoiser::new(DenoiseConfig::default()).unwrap();
    let zero = Array2::<f32>::zeros((48, 48));
    let out = d.denoise(zero.view()).unwrap();
    assert!(out.frame.iter().all(|v| *v == 0.0));
    let neg = noisy(&Array2::zeros((48, 48)), 1.0, 3);
    assert!(neg.iter().any(|v| *v < 0.0));
    for clip in [true, false] {
        let d = Denoiser::new(DenoiseConfig {
            clip_negative: clip,
            ..DenoiseConfig::default()
        })
        .unwrap();
        let out = d.denoise(neg.view()).unwrap();
        assert!(out.frame.iter().all(|v| v.is_finite()));
        if clip {
            assert!(out.frame.iter().all(|v| *v >= 0.0));
        }
    }
    let mut bad = zero.clone();
    bad[[5, 7]] = f32::NAN;
    let e = d.denoise(bad.view()).unwrap_err();
    assert!(
        matches!(e, DenoiseError::NonFinite { row: 5, col: 7, .. }),
        "{e}"
    );
    bad[[5, 7]] = f32::INFINITY;
    assert!(d.denoise(bad.view()).is_err());
}

#[test]
fn several_alphas_at_once_equal_one_at_a_time() {
    let frame = noisy(&pupils(48, 48, 3.0), 1.0, 4);
    let d = Denoiser::new(DenoiseConfig::default()).unwrap();
    let alphas = [1.0, 1.75, 3.0];
    let multi = d.denoise_alphas(frame.view(), 1.2, &alphas).unwrap();
    for (a, m) in alphas.iter().zip(&multi) {
        let one = d.denoise_alphas(frame.view(), 1.2, &[*a]).unwrap();
        assert_eq!(&one[0], m, "alpha {a}");
    }
    assert_ne!(multi[0], multi[2]);
}

#[test]
fn bit_identical_at_one_and_two_threads() {
    let frame = noisy(&pupils(48, 48, 2.0), 1.0, 5);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            Denoiser::new(DenoiseConfig::default())
                .unwrap()
                .denoise(frame.view())
                .unwrap()
        })
    };
    let a = run(1);
    let b = run(2);
    assert_eq!(a.sigma.to_bits(), b.sigma.to_bits());
    assert!(
        a.frame
            .iter()
            .zip(&b.frame)
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
}

#[test]
fn config_round_trips_and_rejects_unknown_keys() {
    let cfg = DenoiseConfig::default();
    let text = cfg.to_toml_string();
    assert_eq!(DenoiseConfig::from_toml_str(&text).unwrap(), cfg);
    let e = DenoiseConfig::from_toml_str("alpah = 2.0\n").unwrap_err();
    assert!(e.to_string().contains("alpah"), "{e}");
    let e = DenoiseConfig::from_toml_str("group_size = 12\n").unwrap_err();
    assert!(e.to_string().contains("depth_levels"), "{e}");
    let cfg = DenoiseConfig::from_toml_str("alpha = 2.5\nbasis = \"dct\"\nestimator = \"mad\"\n")
        .unwrap();
    assert_eq!(cfg.basis, BasisKind::Dct);
    assert_eq!(cfg.alpha, 2.5);
}

fn matches_of(
    frame: &Array2<f32>,
    block: usize,
    window: usize,
    method: MatchingMethod,
) -> (Vec<(u32, u32)>, MatchingMethod) {
    let (h, w) = frame.dim();
    let m = Matcher::new(h, w, block, 16, window, method);
    let v: Vec<f32> = frame.iter().copied().collect();
    (m.match_frame(&v).positions, m.method())
}

#[test]
fn fft_and_direct_matching_agree_exactly() {
    // float frames, integer photon-count frames (many exact ties), several block / window sizes
    let frames = [
        noisy(&pupils(48, 48, 7.3), 0.7, 6),
        noisy(&pupils(48, 48, 0.5), 0.0, 7),
        noisy(&pupils(64, 32, 3.0), 1.0, 8).mapv(|v| v.round()),
        Array2::zeros((48, 48)),
    ];
    for f in &frames {
        for (block, window) in [(8, 32), (16, 32), (4, 16), (8, 64)] {
            let (d, md) = matches_of(f, block, window, MatchingMethod::Direct);
            let (q, mq) = matches_of(f, block, window, MatchingMethod::Fft);
            assert_eq!((md, mq), (MatchingMethod::Direct, MatchingMethod::Fft));
            assert_eq!(d, q, "block {block}, window {window}");
        }
    }
}

#[test]
fn matching_finds_an_exact_copy_first() {
    let mut f = noisy(&pupils(48, 48, 4.0), 1.0, 9);
    // copy the tile at (8, 16) to (30, 3)
    for a in 0..8 {
        for b in 0..8 {
            f[[30 + a, 3 + b]] = f[[8 + a, 16 + b]];
        }
    }
    let (pos, _) = matches_of(&f, 8, 48, MatchingMethod::Auto);
    let tile = 6 + 2; // row 1, col 2 of the 6x6 tile grid
    assert_eq!(pos[tile * 16], (8, 16));
    assert_eq!(pos[tile * 16 + 1], (30, 3));
}

#[test]
fn hadamard_pupils_denoise_clip_and_refuse_odd_frames() {
    let clean = pupils(48, 48, 20.0);
    let frame = noisy(&clean, 1.0, 3);
    let cfg = DenoiseConfig {
        pupils: tetrad_denoise::PupilTransform::Hadamard,
        alpha: 2.5,
        ..DenoiseConfig::default()
    };
    let d = Denoiser::new(cfg.clone()).unwrap();
    let out = d.denoise(frame.view()).unwrap();
    assert!(out.frame.iter().all(|v| v.is_finite() && *v >= 0.0));
    let (before, after) = (mse(&frame, &clean), mse(&out.frame, &clean));
    assert!(after < 0.6 * before, "mse {before:.3} -> {after:.3}");
    // without the clip the signed channels come back signed where the frame is dark
    let unclipped = Denoiser::new(DenoiseConfig {
        clip_negative: false,
        ..cfg.clone()
    })
    .unwrap()
    .denoise(frame.view())
    .unwrap();
    assert!(unclipped.frame.iter().any(|v| *v < 0.0));
    // identical bits at 1 and 2 threads
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| d.denoise(frame.view()).unwrap().frame)
    };
    assert!(
        run(1)
            .iter()
            .zip(run(2).iter())
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
    // an odd frame cannot be split into four quadrants
    let odd = Array2::<f32>::zeros((47, 48));
    let e = d.denoise(odd.view()).unwrap_err().to_string();
    assert!(e.contains("pupils") && e.contains("47x48"), "{e}");
    // "hadamard" and "frame" parse, anything else is a named error
    assert!("hadamard".parse::<tetrad_denoise::PupilTransform>().is_ok());
    let e = "quads"
        .parse::<tetrad_denoise::PupilTransform>()
        .unwrap_err()
        .to_string();
    assert!(e.contains("pupils") && e.contains("quads"), "{e}");
}
