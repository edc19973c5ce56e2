//! The denoiser on frames from an independent simulator (OOPAO, the paper's VLT system):
//! our slopes agree with OOPAO's, and the modal error ratio and modal gain with the defaults
//! and α = 1.75 agree with an independent numpy implementation of the paper's method on the
//! same frames (mean-square ratio 0.49 / 0.067, gain 0.67 / 0.17 at mag 14 / 16; see
//! `data/oopao-vlt/README.md`).

use tetrad_denoise::{DenoiseConfig, Denoiser};
use tetrad_experiments::reference::{
    ModalProjector, OopaoReference, default_data_dir, score_denoiser,
};

fn reference() -> OopaoReference {
    OopaoReference::load(&default_data_dir()).expect("reference data in data/oopao-vlt")
}

#[test]
fn our_slopes_equal_oopao_slopes() {
    let r = reference();
    for mag in [14, 16] {
        let set = r.magnitude(mag).unwrap();
        for i in 0..20 {
            let ours = r
                .geometry
                .slopes(set.noisy.index_axis(ndarray::Axis(0), i))
                .unwrap();
            let theirs = set.noisy_slopes_first20.row(i);
            let scale = theirs.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let err = ours
                .iter()
                .zip(theirs)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                err < 1e-5 * scale.max(1e-3),
                "mag {mag} frame {i}: max diff {err} (scale {scale})"
            );
        }
    }
}

#[test]
fn modal_projection_inverts_the_interaction_matrix() {
    let r = reference();
    let p = ModalProjector::new(r.im.view(), 125).unwrap();
    let m: Vec<f64> = (0..125)
        .map(|i| ((i * 37 % 11) as f64 - 5.0) * 1e-9)
        .collect();
    let s = r.im.dot(&ndarray::Array1::from(m.clone()));
    let back = p.project(s.as_slice().unwrap());
    let err = back
        .iter()
        .zip(&m)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-6 * 5e-9, "{err}");
}

#[test]
fn modal_error_ratio_and_gain_match_the_independent_numpy_filter() {
    let r = reference();
    let d = Denoiser::new(DenoiseConfig::default()).unwrap();
    assert_eq!(d.config().alpha, 1.75);
    // numpy's figures are quoted as RMS ratios to two digits (0.70, 0.26): their squares'
    // rounding intervals, widened by 0.005 for the two codes' different σ estimates; gains
    // quoted to two digits, allowed ±0.015.
    for (mag, ratio_range, gain) in [(14, (0.478, 0.502), 0.67), (16, (0.061, 0.074), 0.17)] {
        let set = r.magnitude(mag).unwrap();
        let s = &score_denoiser(&r, &set, &d, &[1.75]).unwrap()[0];
        eprintln!(
            "mag {mag}: modal error ratio {:.4}, modal gain {:.4} (noisy {:.3}), zero-signal floor {:.4}, flux change {:+.1} e-, sigma {:.3}",
            s.modal_error_ratio,
            s.modal_gain,
            s.modal_gain_noisy,
            s.zero_signal_ratio,
            s.flux_change_mean,
            s.sigma_mean
        );
        assert_eq!(s.frames, 200);
        assert!(
            s.modal_error_ratio >= ratio_range.0 && s.modal_error_ratio <= ratio_range.1,
            "mag {mag}: ratio {} outside numpy's {ratio_range:?}",
            s.modal_error_ratio
        );
        assert!(
            (s.modal_gain - gain).abs() <= 0.015,
            "mag {mag}: modal gain {} vs numpy {gain}",
            s.modal_gain
        );
        // at mag 16 an output with no signal at all scores the zero-signal floor (0.074): the
        // filter must beat it (at mag 14 the floor, 0.18, is below the filter's 0.49: the
        // filter is not meant to beat it there)
        assert!(
            mag != 16 || s.modal_error_ratio < s.zero_signal_ratio,
            "mag {mag}: ratio {} not below the zero-signal floor {}",
            s.modal_error_ratio,
            s.zero_signal_ratio
        );
        assert!(
            (s.modal_gain_noisy - 1.0).abs() < 0.1,
            "noisy slopes are unbiased"
        );
    }
}

/// The cross-pupil Hadamard representation (`pupils = "hadamard"`) on the OOPAO frames: at
/// mag 14 it lowers the modal error ratio well below the paper's filter (0.26 against 0.49 at
/// α = 1.75) while shrinking the signal more (modal gain 0.41 against 0.68); at mag 16 both sit
/// at the floor set by the signal itself (≈ 0.07, see results/summary.md).
#[test]
fn hadamard_pupils_lower_the_mag14_error_and_keep_mag16() {
    let r = reference();
    let plain = Denoiser::new(DenoiseConfig::default()).unwrap();
    let had = Denoiser::new(DenoiseConfig {
        pupils: tetrad_denoise::PupilTransform::Hadamard,
        ..DenoiseConfig::default()
    })
    .unwrap();
    for mag in [14, 16] {
        let set = r.magnitude(mag).unwrap();
        let p = &score_denoiser(&r, &set, &plain, &[1.75]).unwrap()[0];
        let h = &score_denoiser(&r, &set, &had, &[1.75]).unwrap()[0];
        eprintln!(
            "mag {mag}: frame {:.3} (gain {:.3}), hadamard {:.3} (gain {:.3})",
            p.modal_error_ratio, p.modal_gain, h.modal_error_ratio, h.modal_gain
        );
        if mag == 14 {
            assert!(
                h.modal_error_ratio < 0.7 * p.modal_error_ratio,
                "mag 14: hadamard {} vs frame {}",
                h.modal_error_ratio,
                p.modal_error_ratio
            );
            assert!(h.modal_gain > 0.3 && h.modal_gain < p.modal_gain);
        } else {
            assert!(
                (h.modal_error_ratio / p.modal_error_ratio - 1.0).abs() < 0.15,
                "mag 16: hadamard {} vs frame {}",
                h.modal_error_ratio,
                p.modal_error_ratio
            );
        }
    }
}

/// The floors printed beside the modal error ratio agree with an independent numpy computation
/// from OOPAO's own slopes (`data/oopao-vlt/floors.py`: mag 14 0.1837 / 0.1539, mag 16
/// 0.0739 / 0.0683), and the paper's filter sits above the mag-14 floors and at the mag-16 one.
#[test]
fn modal_error_floors_match_numpy() {
    let r = reference();
    let d = Denoiser::new(DenoiseConfig::default()).unwrap();
    for (mag, zero, wiener) in [(14, 0.1837, 0.1539), (16, 0.0739, 0.0683)] {
        let set = r.magnitude(mag).unwrap();
        let s = &score_denoiser(&r, &set, &d, &[1.75]).unwrap()[0];
        assert!(
            (s.zero_signal_ratio - zero).abs() < 5e-4,
            "mag {mag}: {} vs numpy {zero}",
            s.zero_signal_ratio
        );
        assert!(
            (s.oracle_wiener_ratio - wiener).abs() < 5e-4,
            "mag {mag}: {} vs numpy {wiener}",
            s.oracle_wiener_ratio
        );
        assert!(s.oracle_wiener_ratio < s.zero_signal_ratio);
    }
}

/// Scoring runs the configured noise model (it once scored every model with a global σ̂): on
/// OOPAO mag 14 the per-pixel map lowers the ratio (0.38 against 0.49 for the global σ̂).
#[test]
fn scores_use_the_configured_noise_model() {
    let r = reference();
    let set = r.magnitude(14).unwrap();
    let score = |noise| {
        let d = Denoiser::new(DenoiseConfig {
            noise,
            ..DenoiseConfig::default()
        })
        .unwrap();
        score_denoiser(&r, &set, &d, &[1.75]).unwrap()[0].modal_error_ratio
    };
    let (global, map) = (
        score(tetrad_denoise::NoiseKind::Global),
        score(tetrad_denoise::NoiseKind::Map),
    );
    assert!(map < 0.9 * global, "map {map} vs global {global}");
}
