//! The whole-frame KL basis as the denoiser's `kl:` basis: every entry point (per frame, into a
//! buffer, at several α, the loop mode) gives the basis's own Wiener estimate; the noise model
//! sets the weights; out-of-scope keys and wrong frames are errors naming the key.

use ndarray::Array2;
use tetrad_bases::learned::{FrameKl, PixelNoise};
use tetrad_denoise::{DenoiseConfig, Denoiser, LoopDenoiser};

#[allow(dead_code)]
mod common;
use common::{pupil_frame, pupil_mean};

const H: usize = 32;
const W: usize = 32;

/// The noiseless mean of `common::pupil_frame` at `phase`, row-major.
fn noiseless(phase: f64, level: f64) -> Vec<f32> {
    (0..H * W)
        .map(|i| pupil_mean(H, W, level, phase, (i / W, i % W)) as f32)
        .collect()
}

/// A basis trained on the drifting pattern, written to a temporary file.
fn basis_file() -> (tempfile::TempDir, std::path::PathBuf, FrameKl) {
    let frames: Vec<f32> = (0..200)
        .flat_map(|i| noiseless(0.05 * i as f64, 6.0 + 0.01 * i as f64))
        .collect();
    let kl = FrameKl::fit(&frames, (H, W), 8, serde_json::json!({"test": true})).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("kl.npz");
    std::fs::write(&path, kl.to_npz()).unwrap();
    (dir, path, kl)
}

fn config(path: &std::path::Path, extra: &str) -> DenoiseConfig {
    DenoiseConfig::from_toml_str(&format!(
        "basis = \"kl:{}\"\nalpha = 1.0\n{extra}",
        path.display()
    ))
    .unwrap()
}

fn own_estimate(kl: &FrameKl, frame: &Array2<f32>, noise: PixelNoise<'_>, alpha: f32) -> Vec<f32> {
    let mut out = vec![0f32; H * W];
    kl.estimate(frame.as_slice().unwrap(), noise, alpha, None, &mut out)
        .unwrap();
    out
}

#[test]
fn every_entry_point_is_the_bases_wiener_estimate() {
    let (_dir, path, kl) = basis_file();
    let d = Denoiser::new(config(&path, "sigma = 1.5\n")).unwrap();
    assert_eq!(d.frame_kl().map(FrameKl::len), Some(kl.len()));
    let frame = pupil_frame(H, W, 6.0, 0.3, 4);
    let want = own_estimate(&kl, &frame, PixelNoise::Sigma(1.5), 1.0);
    let got = d.denoise(frame.view()).unwrap();
    assert_eq!(got.frame.as_slice().unwrap(), &want[..]);
    assert_eq!(got.sigma, 1.5);
    let mut out = Array2::zeros((H, W));
    d.denoise_into(frame.view(), out.view_mut()).unwrap();
    assert_eq!(out.as_slice().unwrap(), &want[..]);
    let (outs, _) = d
        .denoise_at_alphas(frame.view(), None, &[0.5, 2.0])
        .unwrap();
    for (o, a) in outs.iter().zip([0.5f32, 2.0]) {
        let w = own_estimate(&kl, &frame, PixelNoise::Sigma(1.5), a);
        assert_eq!(o.as_slice().unwrap(), &w[..], "alpha {a}");
    }
    // the loop mode: the same estimate on every frame (nothing is kept from one to the next)
    let mut lm = LoopDenoiser::from_denoiser(
        Denoiser::new(config(&path, "sigma = 1.5\nloop_refresh = 4\n")).unwrap(),
    )
    .unwrap();
    for t in 0..6 {
        let f = pupil_frame(H, W, 6.0, 0.1 * t as f64, 10 + t);
        let w = own_estimate(&kl, &f, PixelNoise::Sigma(1.5), 1.0);
        assert_eq!(
            lm.denoise(f.view()).unwrap().frame.as_slice().unwrap(),
            &w[..]
        );
    }
}

#[test]
fn the_estimate_is_closer_to_the_truth_than_the_frame() {
    let (_dir, path, _) = basis_file();
    // σ from the estimator and the photon + read variance map both set sensible weights
    for extra in ["", "noise = \"map\"\n[detector]\nron = 0.8\n"] {
        let d = Denoiser::new(config(&path, extra)).unwrap();
        let (mut noisy, mut den) = (0.0, 0.0);
        for s in 0..5 {
            let phase = 0.37 + 0.8 * s as f64;
            let frame = pupil_frame(H, W, 6.0, phase, 50 + s);
            let truth = noiseless(phase, 6.0);
            let out = d.denoise(frame.view()).unwrap().frame;
            for ((x, y), t) in frame.iter().zip(out.iter()).zip(&truth) {
                noisy += f64::from(x - t).powi(2);
                den += f64::from(y - t).powi(2);
            }
        }
        assert!(
            den < 0.2 * noisy,
            "{extra:?}: error {den:.0} vs noisy {noisy:.0}"
        );
    }
}

#[test]
fn out_of_scope_keys_and_wrong_frames_are_errors_naming_the_key() {
    let (_dir, path, _) = basis_file();
    for (extra, key) in [
        ("pupils = \"hadamard\"\n", "pupils"),
        ("noise = \"gat\"\n", "noise"),
        ("shrinkage = \"soft\"\n", "shrinkage"),
    ] {
        let text = format!("basis = \"kl:{}\"\n{extra}", path.display());
        // the config's own check; Denoiser::new checks a config built in code the same way
        let e = DenoiseConfig::from_toml_str(&text).unwrap_err().to_string();
        assert!(
            e.contains(&format!("'{key}'")) && e.contains("kl:"),
            "{extra}: {e}"
        );
        let mut c =
            DenoiseConfig::from_toml_str(&format!("basis = \"kl:{}\"\n", path.display())).unwrap();
        match key {
            "pupils" => c.pupils = tetrad_denoise::PupilTransform::Hadamard,
            "noise" => c.noise = tetrad_denoise::NoiseKind::Gat,
            _ => c.shrinkage = tetrad_denoise::Shrinkage::Soft,
        }
        let e = Denoiser::new(c).unwrap_err().to_string();
        assert!(
            e.contains(&format!("'{key}'")) && e.contains("kl:"),
            "{extra}: {e}"
        );
    }
    let d = Denoiser::new(config(&path, "sigma = 1.0\n")).unwrap();
    let small = pupil_frame(24, 32, 6.0, 0.0, 1);
    let e = d.denoise(small.view()).unwrap_err().to_string();
    assert!(
        e.contains("'basis'") && e.contains("32x32") && e.contains("24x32"),
        "{e}"
    );
    let e = Denoiser::new(config(std::path::Path::new("/nonexistent/kl.npz"), ""))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/kl.npz"), "{e}");
    // a tile basis file named as kl: and a kl file named as pca: say which prefix to use
    let tile =
        DenoiseConfig::from_toml_str(&format!("basis = \"pca:{}\"\n", path.display())).unwrap();
    let e = Denoiser::new(tile).unwrap_err().to_string();
    assert!(e.contains("use kl:"), "{e}");
}
