//! Noise models on the OOPAO frames: the hot-pixel check and CLI errors of the new flags.

use std::process::Command;

use tetrad_denoise::{DenoiseConfig, NoiseKind};
use tetrad_experiments::compare_noise::{Truth, hot_pixel_check, oopao_detector};
use tetrad_experiments::reference::{ModalProjector, OopaoReference, default_data_dir};

#[test]
fn five_hot_pixels_with_the_bad_pixel_map_stay_within_10_percent() {
    let reference = OopaoReference::load(&default_data_dir()).unwrap();
    let set = reference.magnitude(14).unwrap();
    let proj = ModalProjector::new(reference.im.view(), set.n_modes).unwrap();
    let nf = 20;
    let truth = Truth::of_oopao(&proj, &reference, &set, nf);
    let views: Vec<_> = set.noisy.axis_iter(ndarray::Axis(0)).take(nf).collect();
    let cfg = DenoiseConfig {
        noise: NoiseKind::Map,
        detector: oopao_detector(),
        ..DenoiseConfig::default()
    };
    let positions = [(8, 8), (12, 35), (30, 30), (36, 10), (15, 14)];
    for &(r, c) in &positions {
        assert!(
            reference.geometry.valid_flux(
                ndarray::Array2::from_shape_fn((48, 48), |p| (p == (r, c)) as u8 as f32).view()
            ) > 0.0,
            "({r}, {c}) is not a valid pixel"
        );
    }
    let (clean, with_map, without, finite) =
        hot_pixel_check(&truth, &views, &cfg, &positions, 300.0).unwrap();
    eprintln!("clean {clean:.3}, hot with map {with_map:.3}, hot without map {without:.3}");
    assert!(finite);
    assert!(
        (with_map / clean - 1.0).abs() < 0.10,
        "{with_map} vs {clean}"
    );
    // without the map the hot pixels wreck the slopes (so the check can fail)
    assert!(without > 2.0 * clean);
}

fn tetrad() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tetrad"))
}

#[test]
fn noise_flags_and_bad_pixel_map_errors() {
    let dir = tempfile::tempdir().unwrap();
    let input = default_data_dir().join("sample_mag14_noisy.npy");
    let out = dir.path().join("out.npy");
    // a map of the wrong shape: error naming the file, no output
    let map = dir.path().join("bad.npy");
    tetrad_experiments::npy::write_f32_atomic(&map, &[4, 4], vec![0f32; 16].into_iter()).unwrap();
    let o = tetrad()
        .args(["denoise"])
        .arg(&input)
        .arg(&out)
        .args(["--noise", "map", "--bad-pixels"])
        .arg(&map)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.npy") && err.contains("4x4"), "{err}");
    assert!(!out.exists());
    let o = tetrad()
        .arg("denoise")
        .arg(&input)
        .arg(&out)
        .args(["--noise", "wavelet"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("wavelet"));
    // a valid run of each model writes a finite output
    for noise in ["map", "gat", "fit"] {
        let o = tetrad()
            .arg("denoise")
            .arg(&input)
            .arg(&out)
            .args(["--noise", noise, "--ron", "1.04", "--pilot", "previous"])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{noise}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let f = tetrad_experiments::npy::read_frames(&out).unwrap();
        assert!(f.data.iter().all(|v| v.is_finite()));
    }
}
