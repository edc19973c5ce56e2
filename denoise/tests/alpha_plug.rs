//! The α scheme is a plug point on every path: a scheme of the caller's, set with
//! `Denoiser::with_alpha_scheme`, decides the α of the per-frame filter, of `denoise_into`, of
//! the loop mode and of `denoise_scheme`.

use ndarray::Array2;
use tetrad_denoise::alpha::{AlphaScheme, FrameContext};
use tetrad_denoise::{LoopConfig, LoopDenoiser};

mod common;
use common::{denoiser, pupil_frame};

/// α from the frame's flux, by a rule no config can express: 1 + flux / (2·10⁴).
#[derive(Debug)]
struct FluxRule;

impl FluxRule {
    fn alpha(flux: f64) -> f64 {
        1.0 + flux / 2e4
    }
}

impl AlphaScheme for FluxRule {
    fn name(&self) -> String {
        "flux-rule".into()
    }
    fn frame_alphas(&self, ctx: &FrameContext) -> Vec<f64> {
        vec![Self::alpha(ctx.flux)]
    }
    fn needs_flux(&self) -> bool {
        true
    }
    fn single_alpha(&self, ctx: &FrameContext) -> Option<f64> {
        Some(Self::alpha(ctx.flux))
    }
}

fn bits(a: &Array2<f32>) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn a_plugged_alpha_scheme_sets_alpha_on_every_path() {
    let frames: Vec<Array2<f32>> = (0..4)
        .map(|t| pupil_frame(48, 48, 6.0 + t as f64, 0.05 * t as f64, 300 + t))
        .collect();
    let plain = denoiser("");
    let plugged = denoiser("").with_alpha_scheme(Box::new(FluxRule));
    assert_eq!(plugged.alpha_scheme().name(), "flux-rule");
    let mut series = LoopDenoiser::new(
        denoiser("").with_alpha_scheme(Box::new(FluxRule)),
        LoopConfig::with_refresh(1),
    )
    .unwrap();
    for f in &frames {
        let flux: f64 = f.iter().map(|&v| f64::from(v)).sum();
        let alpha = FluxRule::alpha(flux);
        assert!(
            (alpha - 1.75).abs() > 0.05,
            "the rule must differ from the default α"
        );
        let (want, sigma) = plain.denoise_at_alphas(f.view(), None, &[alpha]).unwrap();
        let got = plugged.denoise(f.view()).unwrap();
        assert_eq!(bits(&got.frame), bits(&want[0]), "denoise");
        assert_eq!(got.sigma.to_bits(), sigma.to_bits());
        let mut out = Array2::zeros(f.dim());
        plugged.denoise_into(f.view(), out.view_mut()).unwrap();
        assert_eq!(bits(&out), bits(&want[0]), "denoise_into");
        let est = plugged.denoise_scheme(f.view(), None, None).unwrap();
        assert_eq!(est.alphas, vec![alpha]);
        assert_eq!(bits(&est.frames[0]), bits(&want[0]), "denoise_scheme");
        let s = series.denoise(f.view()).unwrap();
        assert_eq!(bits(&s.frame), bits(&want[0]), "loop mode");
        // and the default scheme's α differs: the plug point was used
        let default = plain.denoise(f.view()).unwrap();
        assert_ne!(bits(&default.frame), bits(&want[0]));
    }
}
