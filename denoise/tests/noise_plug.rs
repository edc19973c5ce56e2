//! The noise model is a plug point on every path: `Denoiser::with_parts` takes any
//! `NoiseModel`, and the filter asks its `frame_noise` with the frame, the caller's pilot and
//! the good-pixel mask — whatever the config's `noise` key says.

use std::sync::{Arc, Mutex};

use ndarray::{Array2, ArrayView2};
use tetrad_noise::{
    DetectorNoise, FrameInput, FrameNoise, NoiseError, NoiseEstimate, NoiseModel, PhotonReadMap,
};

mod common;
use common::{denoiser, pupil_frame};

/// The photon + read map of a 1 e- detector, recording what the filter gave it.
#[derive(Debug, Default)]
struct Recording {
    seen: Mutex<Vec<(bool, bool)>>,
}

impl Recording {
    fn inner() -> PhotonReadMap {
        PhotonReadMap {
            detector: DetectorNoise::default(),
            pilot_smoothing: 1.5,
        }
    }
}

impl NoiseModel for Recording {
    fn name(&self) -> &str {
        "recording"
    }
    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        Self::inner().estimate(frame)
    }
    fn frame_noise(&self, input: &FrameInput<'_>) -> Result<FrameNoise, NoiseError> {
        self.seen
            .lock()
            .unwrap()
            .push((input.pilot.is_some(), input.good.is_some()));
        Self::inner().frame_noise(input)
    }
}

fn bits(a: &Array2<f32>) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn a_plugged_noise_model_gets_the_pilot_and_the_mask() {
    let config = tetrad_denoise::DenoiseConfig::from_toml_str("noise = \"map\"\n").unwrap();
    let basis = config
        .basis
        .build_for(
            config.block,
            config.levels,
            config.depth_levels,
            Some("frame"),
        )
        .unwrap();
    let model = Arc::new(Recording::default());
    let mut bad = Array2::from_elem((48, 48), false);
    bad[[20, 21]] = true;
    let plugged = tetrad_denoise::Denoiser::with_parts(config, basis, model.clone())
        .unwrap()
        .with_bad_pixels(bad.clone());
    let builtin = denoiser("noise = \"map\"\n").with_bad_pixels(bad);
    let frame = pupil_frame(48, 48, 8.0, 0.3, 41);
    let pilot = pupil_frame(48, 48, 8.0, 0.3, 42);
    // the same map model through the plug point gives the built-in map model's bits
    let got = plugged
        .denoise_with_pilot(frame.view(), Some(pilot.view()))
        .unwrap();
    let want = builtin
        .denoise_with_pilot(frame.view(), Some(pilot.view()))
        .unwrap();
    assert_eq!(bits(&got.frame), bits(&want.frame));
    assert_eq!(got.sigma.to_bits(), want.sigma.to_bits());
    let seen = model.seen.lock().unwrap().clone();
    assert!(!seen.is_empty());
    assert!(seen.iter().all(|&(p, g)| p && g), "{seen:?}");
    // and a pilot changes the map's result (the plugged model used it)
    let without = plugged.denoise(frame.view()).unwrap();
    assert_ne!(bits(&without.frame), bits(&got.frame));
}

#[test]
fn the_default_frame_noise_is_the_estimate() {
    let frame = pupil_frame(48, 48, 8.0, 0.1, 7);
    let mad = tetrad_noise::Mad;
    let input = FrameInput {
        frame: frame.view(),
        pilot: None,
        good: None,
    };
    let s = mad.estimate(frame.view()).unwrap().uniform_sigma().unwrap();
    assert_eq!(mad.frame_noise(&input).unwrap(), FrameNoise::Uniform(s));
    // a per-pixel model gives its variance map
    let m = Recording::inner();
    let v = m.variance_map(frame.view(), None, None).unwrap();
    assert_eq!(m.frame_noise(&input).unwrap(), FrameNoise::Variance(v));
}
