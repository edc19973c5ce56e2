//! The per-pixel path of the filter: a constant variance map gives the global filter's output.

use ndarray::Array2;
use tetrad_denoise::{DenoiseConfig, Denoiser, NoiseKind};
use tetrad_noise::DetectorNoise;

#[test]
fn constant_map_matches_global_sigma_and_bad_shapes_are_errors() {
    let frame = Array2::from_shape_fn((48, 48), |(r, c)| {
        let d = ((r as f32 - 20.0).powi(2) + (c as f32 - 26.0).powi(2)).sqrt();
        (if d < 12.0 { 6.0 } else { 0.5 }) + ((r * 31 + c * 17) % 7) as f32 * 0.4
    });
    let sigma = 1.3;
    let global = Denoiser::new(DenoiseConfig {
        sigma: Some(sigma),
        ..DenoiseConfig::default()
    })
    .unwrap();
    let map = Denoiser::new(DenoiseConfig {
        noise: NoiseKind::Map,
        detector: DetectorNoise {
            ron: sigma,
            ..DetectorNoise::default()
        },
        ..DenoiseConfig::default()
    })
    .unwrap();
    let zero = Array2::<f32>::zeros((48, 48));
    let a = global.denoise(frame.view()).unwrap();
    let b = map
        .denoise_with_pilot(frame.view(), Some(zero.view()))
        .unwrap();
    assert!((b.sigma - sigma as f32).abs() < 1e-5);
    let diff = a
        .frame
        .iter()
        .zip(b.frame.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    assert!(diff < 1e-3, "{diff}");
    // a bright pilot raises the thresholds there: the output differs
    let bright = Array2::<f32>::from_elem((48, 48), 20.0);
    let c = map
        .denoise_with_pilot(frame.view(), Some(bright.view()))
        .unwrap();
    assert!(
        c.frame
            .iter()
            .zip(b.frame.iter())
            .any(|(x, y)| (x - y).abs() > 1e-2)
    );
    // errors
    let small = Array2::<f32>::zeros((8, 8));
    let e = map
        .denoise_with_pilot(frame.view(), Some(small.view()))
        .unwrap_err();
    assert!(e.to_string().contains("pilot"), "{e}");
    let masked = Denoiser::new(DenoiseConfig::default())
        .unwrap()
        .with_bad_pixels(Array2::from_elem((40, 40), true));
    let e = masked.denoise(frame.view()).unwrap_err().to_string();
    assert!(e.contains("40x40") && e.contains("48x48"), "{e}");
    let e = DenoiseConfig::from_toml_str("noise = \"map\"\n[detector]\nron = -1.0\n").unwrap_err();
    assert!(e.to_string().contains("detector.ron"), "{e}");
}

/// `denoise_at_alphas` (used to score several α at once) runs the configured noise model: for
/// every model its frame at the configured α is the bits of `denoise`, and the models differ.
#[test]
fn several_alphas_use_the_configured_noise_model() {
    let frame = Array2::from_shape_fn((48, 48), |(r, c)| {
        let d = ((r as f32 - 20.0).powi(2) + (c as f32 - 26.0).powi(2)).sqrt();
        (if d < 12.0 { 9.0 } else { 0.3 }) + ((r * 31 + c * 17) % 7) as f32 * 0.6 - 1.0
    });
    let mut outs = Vec::new();
    for noise in [
        NoiseKind::Global,
        NoiseKind::Map,
        NoiseKind::Gat,
        NoiseKind::Fit,
    ] {
        let d = Denoiser::new(DenoiseConfig {
            noise,
            ..DenoiseConfig::default()
        })
        .unwrap();
        let one = d.denoise(frame.view()).unwrap();
        let (multi, sigma) = d
            .denoise_at_alphas(frame.view(), None, &[1.0, 1.75, 2.5])
            .unwrap();
        assert_eq!(multi.len(), 3);
        assert_eq!(sigma.to_bits(), one.sigma.to_bits(), "{noise:?}");
        assert!(
            multi[1]
                .iter()
                .zip(one.frame.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{noise:?}"
        );
        outs.push(one.frame);
    }
    for i in 1..outs.len() {
        assert!(outs[i] != outs[0], "model {i} gave the global output");
    }
}
