//! The shrinkages beside the paper's hard threshold: each reduces to it where it should (α = 0:
//! all are the identity; the config at its default is the paper's filter bit for bit), keeps
//! more of every surviving coefficient's energy than nothing and less than hard, works on every
//! path (per frame, at several α, the loop mode), and refuses a basis it cannot shrink.

use tetrad_denoise::{DenoiseConfig, LoopDenoiser, Shrinkage};

mod common;
use common::{denoiser, pupil_frame};

fn bits(a: &ndarray::Array2<f32>) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn at_alpha_zero_every_shrinkage_is_the_hard_filter() {
    let f = pupil_frame(48, 48, 30.0, 0.0, 5);
    let hard = denoiser("alpha = 0.0").denoise(f.view()).unwrap();
    for kind in ["soft", "garrote"] {
        let d = denoiser(&format!("alpha = 0.0\nshrinkage = \"{kind}\""));
        let out = d.denoise(f.view()).unwrap();
        assert_eq!(bits(&out.frame), bits(&hard.frame), "{kind}");
    }
}

#[test]
fn the_default_is_hard_and_is_left_out_of_the_config_text() {
    let d = DenoiseConfig::default();
    assert_eq!(d.shrinkage, Shrinkage::Hard);
    assert!(!d.to_toml_string().contains("shrinkage"));
    let explicit = DenoiseConfig::from_toml_str("shrinkage = \"hard\"").unwrap();
    assert_eq!(explicit, d);
    let soft = DenoiseConfig::from_toml_str("shrinkage = \"soft\"").unwrap();
    assert!(soft.to_toml_string().contains("shrinkage = \"soft\""));
    let f = pupil_frame(48, 48, 30.0, 0.0, 6);
    let a = denoiser("").denoise(f.view()).unwrap();
    let b = denoiser("shrinkage = \"hard\"").denoise(f.view()).unwrap();
    assert_eq!(bits(&a.frame), bits(&b.frame));
}

#[test]
fn soft_and_garrote_shrink_more_than_hard_and_run_on_every_path() {
    let frames: Vec<_> = (0..6)
        .map(|i| pupil_frame(48, 48, 20.0, 0.3 * i as f64, 40 + i))
        .collect();
    // the filtered frame's deviation from the noisy one grows from hard to garrote to soft
    // (soft moves every kept coefficient by the threshold, garrote by less)
    let dev = |toml: &str| -> f64 {
        let d = denoiser(toml);
        frames
            .iter()
            .map(|f| {
                let out = d.denoise(f.view()).unwrap().frame;
                out.iter()
                    .zip(f.iter())
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum::<f64>()
            })
            .sum()
    };
    let (h, g, s) = (
        dev(""),
        dev("shrinkage = \"garrote\""),
        dev("shrinkage = \"soft\""),
    );
    assert!(h < g && g < s, "hard {h}, garrote {g}, soft {s}");
    // several α at once equal one α at a time
    let d = denoiser("shrinkage = \"soft\"");
    let (multi, _) = d
        .denoise_at_alphas(frames[0].view(), None, &[1.0, 2.5])
        .unwrap();
    let one = denoiser("shrinkage = \"soft\"\nalpha = 2.5")
        .denoise(frames[0].view())
        .unwrap();
    assert_eq!(bits(&multi[1]), bits(&one.frame));
    // the loop mode with a refresh of 1 is the per-frame filter, soft too
    let cfg = DenoiseConfig::from_toml_str("shrinkage = \"garrote\"\nloop_refresh = 1").unwrap();
    let mut lm = LoopDenoiser::from_denoiser(tetrad_denoise::Denoiser::new(cfg).unwrap()).unwrap();
    let per_frame = denoiser("shrinkage = \"garrote\"");
    for f in &frames[..3] {
        let a = lm.denoise(f.view()).unwrap().frame;
        let b = per_frame.denoise(f.view()).unwrap().frame;
        assert_eq!(bits(&a), bits(&b));
    }
}

#[test]
fn bad_shrinkage_options_are_errors_naming_the_key() {
    let e = DenoiseConfig::from_toml_str("shrinkage = \"wiener\"").unwrap_err();
    assert!(e.to_string().contains("shrinkage"), "{e}");
    let e = DenoiseConfig::from_toml_str("basis = \"dict:x.npz\"\nshrinkage = \"soft\"")
        .unwrap_err()
        .to_string();
    assert!(e.contains("shrinkage") && e.contains("dict"), "{e}");
}
