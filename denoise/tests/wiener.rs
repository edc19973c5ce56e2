//! BM3D's Wiener second stage (`wiener = true`): it lowers the error of the first stage on
//! frames of known truth, its bits do not depend on the thread or the entry point, the loop
//! mode refreshed every frame is the per-frame filter, and out-of-scope configs are errors
//! naming the key.

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use tetrad_denoise::{DenoiseConfig, Denoiser, LoopConfig, LoopDenoiser};

/// Four discs of `level` e- with a pattern (the truth) and a Poisson + read-noise draw of it.
fn frame(n: usize, level: f64, seed: u64) -> (Array2<f32>, Array2<f32>) {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let read = Normal::new(0.0, 0.8).unwrap();
    let centres = [(0.27, 0.27), (0.27, 0.73), (0.73, 0.73), (0.73, 0.27)];
    let truth = Array2::from_shape_fn((n, n), |(r, c)| {
        let (y, x) = (r as f64 / n as f64, c as f64 / n as f64);
        centres
            .iter()
            .map(|(cy, cx)| {
                let d2 = ((y - cy).powi(2) + (x - cx).powi(2)) / 0.2f64.powi(2);
                if d2 < 1.0 {
                    level * (1.0 + 0.4 * (11.0 * x + seed as f64).sin() * (8.0 * y).cos())
                } else {
                    0.0
                }
            })
            .sum::<f64>() as f32
    });
    let noisy = truth.mapv(|m| {
        let p = if m > 0.0 {
            Poisson::new(f64::from(m)).unwrap().sample(&mut rng)
        } else {
            0.0
        };
        (p + read.sample(&mut rng)) as f32
    });
    (truth, noisy)
}

fn denoiser(toml: &str) -> Denoiser {
    Denoiser::new(DenoiseConfig::from_toml_str(toml).unwrap()).unwrap()
}

fn bits(a: &Array2<f32>) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}

fn mse(a: &Array2<f32>, b: &Array2<f32>) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn the_wiener_stage_lowers_the_first_stages_error() {
    for (extra, level) in [
        ("", 20.0),
        ("", 6.0),
        ("noise = \"map\"\n[detector]\nron = 0.8\n", 20.0),
    ] {
        let hard = denoiser(extra);
        let wiener = denoiser(&format!("wiener = true\n{extra}"));
        let (mut eh, mut ew, mut en) = (0.0, 0.0, 0.0);
        for s in 0..4 {
            let (truth, noisy) = frame(48, level, 30 + s);
            eh += mse(&hard.denoise(noisy.view()).unwrap().frame, &truth);
            ew += mse(&wiener.denoise(noisy.view()).unwrap().frame, &truth);
            en += mse(&noisy, &truth);
        }
        eprintln!("{extra:?} level {level}: MSE noisy {en:.3}, hard {eh:.3}, Wiener {ew:.3}");
        assert!(
            ew < 0.97 * eh,
            "{extra:?} level {level}: Wiener {ew:.3} vs hard {eh:.3} (noisy {en:.3})"
        );
    }
}

#[test]
fn the_same_bits_on_every_path_and_thread_count() {
    for extra in [
        "",
        "basis = \"dct\"\ncycle_spin = false\n",
        "block = 4\ngroup_size = 8\nsearch_window = 16\nlevels = 2\n",
    ] {
        let d = denoiser(&format!("wiener = true\n{extra}"));
        let (_, noisy) = frame(40, 10.0, 5);
        let pool = d.denoise(noisy.view()).unwrap().frame;
        let mut calling = Array2::zeros(noisy.dim());
        d.denoise_into(noisy.view(), calling.view_mut()).unwrap();
        assert_eq!(bits(&pool), bits(&calling), "{extra:?}");
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| d.denoise(noisy.view()).unwrap().frame);
        assert_eq!(bits(&pool), bits(&one), "{extra:?}");
        // several α at once: each its own two stages
        let (outs, _) = d
            .denoise_at_alphas(noisy.view(), None, &[1.0, 1.75])
            .unwrap();
        let at = |a: f64| {
            let mut c = d.config().clone();
            c.alpha = a;
            Denoiser::new(c)
                .unwrap()
                .denoise(noisy.view())
                .unwrap()
                .frame
        };
        assert_eq!(bits(&outs[0]), bits(&at(1.0)), "{extra:?}");
        assert_eq!(bits(&outs[1]), bits(&at(1.75)), "{extra:?}");
        // and it is not the first stage
        assert_ne!(
            bits(&pool),
            bits(&denoiser(extra).denoise(noisy.view()).unwrap().frame)
        );
    }
}

#[test]
fn the_loop_mode_refreshed_every_frame_is_the_per_frame_filter() {
    let per_frame = denoiser("wiener = true\n");
    let mut lm =
        LoopDenoiser::new(denoiser("wiener = true\n"), LoopConfig::with_refresh(1)).unwrap();
    let mut kept =
        LoopDenoiser::new(denoiser("wiener = true\n"), LoopConfig::with_refresh(4)).unwrap();
    for t in 0..5 {
        let (truth, noisy) = frame(48, 10.0, 60 + t);
        let want = per_frame.denoise(noisy.view()).unwrap().frame;
        assert_eq!(bits(&lm.denoise(noisy.view()).unwrap().frame), bits(&want));
        // with kept first-stage matches the estimate differs but stays close to the truth
        let k = kept.denoise(noisy.view()).unwrap().frame;
        assert!(mse(&k, &truth) < 0.5 * mse(&noisy, &truth));
    }
}

#[test]
fn out_of_scope_configs_are_errors_naming_the_key() {
    for extra in [
        "basis = \"dict:/tmp/x.npz\"\n",
        "basis = \"kl:/tmp/x.npz\"\n",
        "loop_refresh = 4\ntemporal = 1\n",
    ] {
        let e = DenoiseConfig::from_toml_str(&format!("wiener = true\n{extra}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("'wiener'"), "{extra}: {e}");
    }
    // left out of the config's text when off, written when on
    let on = DenoiseConfig::from_toml_str("wiener = true\n").unwrap();
    assert!(toml::to_string(&on).unwrap().contains("wiener = true"));
    assert!(
        !toml::to_string(&DenoiseConfig::default())
            .unwrap()
            .contains("wiener")
    );
}
