//! Invalid input is reported with typed errors, never a panic; edge cases give finite σ.

use ndarray::Array2;
use tetrad_noise::*;

fn every_model() -> Vec<Box<dyn NoiseModel>> {
    let mut models: Vec<Box<dyn NoiseModel>> = EstimatorKind::ALL
        .iter()
        .map(EstimatorKind::build)
        .collect();
    models.push(Box::new(FixedSigma { sigma: 1.0 }));
    models
}

fn ramp(rows: usize, cols: usize) -> Array2<f32> {
    Array2::from_shape_fn((rows, cols), |(r, c)| ((r * 31 + c * 17) % 11) as f32)
}

#[test]
fn non_finite_pixel_is_reported_with_its_position() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut frame = ramp(48, 48);
        frame[[17, 30]] = bad;
        frame[[40, 2]] = bad; // later in row-major order: not the one reported
        for model in every_model() {
            match model.estimate(frame.view()) {
                Err(NoiseError::NonFinite {
                    row: 17, col: 30, ..
                }) => {}
                other => panic!(
                    "{}: expected NonFinite at (17, 30), got {other:?}",
                    model.name()
                ),
            }
        }
        let err = chen_sigma(frame.view(), 8).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("row 17") && msg.contains("col 30"), "{msg}");
        assert!(matches!(
            mad_sigma(frame.view()),
            Err(NoiseError::NonFinite {
                row: 17,
                col: 30,
                ..
            })
        ));
        assert!(matches!(
            multilayer_sigma(frame.view(), &MultilayerParams::default()),
            Err(NoiseError::NonFinite {
                row: 17,
                col: 30,
                ..
            })
        ));
    }
    // A non-finite pixel in the odd last row, which the Haar band drops, is still an error.
    let mut odd = ramp(5, 5);
    odd[[4, 4]] = f32::NAN;
    assert!(matches!(
        mad_sigma(odd.view()),
        Err(NoiseError::NonFinite { row: 4, col: 4, .. })
    ));
}

#[test]
fn frames_too_small() {
    let frame = ramp(7, 20);
    assert!(matches!(
        chen_sigma(frame.view(), 8),
        Err(NoiseError::FrameTooSmall {
            rows: 7,
            cols: 20,
            min: 8
        })
    ));
    assert!(chen_sigma(ramp(8, 8).view(), 8).is_ok());
    let msg = chen_sigma(frame.view(), 8).unwrap_err().to_string();
    assert!(msg.contains("7x20"), "{msg}");
    assert!(matches!(
        multilayer_sigma(ramp(3, 10).view(), &MultilayerParams::default()),
        Err(NoiseError::FrameTooSmall { min: 4, .. })
    ));
    assert!(multilayer_sigma(ramp(4, 4).view(), &MultilayerParams::default()).is_ok());
    assert!(matches!(
        mad_sigma(ramp(1, 9).view()),
        Err(NoiseError::FrameTooSmall { min: 2, .. })
    ));
    assert!(mad_sigma(ramp(2, 2).view()).is_ok());
    for empty in [Array2::<f32>::zeros((0, 0)), Array2::zeros((0, 48))] {
        for kind in EstimatorKind::ALL {
            assert!(matches!(
                kind.build().estimate(empty.view()),
                Err(NoiseError::FrameTooSmall { .. })
            ));
        }
    }
}

#[test]
fn invalid_parameters() {
    let frame = ramp(16, 16);
    for patch in [0usize, 33] {
        assert!(matches!(
            chen_sigma(frame.view(), patch),
            Err(NoiseError::InvalidParameter { name: "patch", .. })
        ));
        assert!(ChenPca { patch }.estimate(frame.view()).is_err());
    }
    let params = MultilayerParams {
        levels: 0,
        patch: 8,
    };
    assert!(matches!(
        Multilayer { params }.estimate(frame.view()),
        Err(NoiseError::InvalidParameter { name: "levels", .. })
    ));
    for sigma in [-1.0f32, f32::NAN, f32::INFINITY] {
        assert!(FixedSigma::new(sigma).is_err());
        assert!(FixedSigma { sigma }.estimate(frame.view()).is_err());
    }
}

#[test]
fn all_zero_and_constant_frames_give_zero() {
    for (rows, cols) in [(48, 48), (8, 8), (9, 12), (31, 17)] {
        let zero = Array2::<f32>::zeros((rows, cols));
        for kind in EstimatorKind::ALL {
            let e = kind.build().estimate(zero.view()).unwrap();
            assert_eq!(e.uniform_sigma(), Some(0.0), "{kind} on {rows}x{cols}");
        }
        let report = multilayer_sigma(zero.view(), &MultilayerParams::default()).unwrap();
        assert_eq!(report.sigma, 0.0);
        assert!(!report.fell_back_to_pca);
        let constant = Array2::<f32>::from_elem((rows, cols), 7.25);
        for kind in EstimatorKind::ALL {
            let s = kind.build().estimate(constant.view()).unwrap().mean_sigma();
            assert!(s.is_finite() && s.abs() < 1e-5, "{kind}: {s}");
        }
    }
    // The multilayer and MAD estimators also work below the 8×8 default Chen patch.
    let tiny = Array2::<f32>::zeros((4, 5));
    assert_eq!(
        multilayer_sigma(tiny.view(), &MultilayerParams::default())
            .unwrap()
            .sigma,
        0.0
    );
    assert_eq!(mad_sigma(tiny.view()).unwrap(), 0.0);
}

#[test]
fn patch_one_is_the_standard_deviation() {
    // With 1×1 patches the covariance is the frame variance.
    let frame = ramp(12, 13);
    let n = frame.len() as f64;
    let mean = frame.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = frame
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / n;
    let got = chen_sigma(frame.view(), 1).unwrap();
    assert!((got - var.sqrt()).abs() < 1e-12, "{got} vs {}", var.sqrt());
}

#[test]
fn extreme_but_finite_values() {
    let mut frame = ramp(48, 48);
    frame[[3, 3]] = 1e30;
    frame[[4, 4]] = -1e30;
    for model in every_model() {
        let s = model.estimate(frame.view()).unwrap().mean_sigma();
        assert!(!s.is_nan(), "{}: {s}", model.name());
    }
    // Big but small enough for f32 σ: finite.
    let mut frame = ramp(48, 48);
    frame[[3, 3]] = 1e15;
    for model in every_model() {
        let s = model.estimate(frame.view()).unwrap().mean_sigma();
        assert!(s.is_finite(), "{}: {s}", model.name());
    }
}
