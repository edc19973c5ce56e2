//! The filter's parameters: one serde struct with the paper's defaults, loadable from TOML.

use serde::{Deserialize, Serialize};
use tetrad_bases::{BasisKind, BasisSpec, Shrinkage};
use tetrad_noise::{DetectorNoise, EstimatorKind};

use crate::DenoiseError;
use crate::alpha::AlphaSchemeConfig;

/// How block matching computes the inner products ⟨reference, candidate⟩.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MatchingMethod {
    /// Pick the faster of the two for the block and window size (see [`crate::matching`]).
    #[default]
    Auto,
    /// Direct sliding inner products (fastest for small blocks and windows).
    Direct,
    /// One FFT cross-correlation per reference block over its search window.
    Fft,
}

/// Which noise model sets the thresholds (see the crate docs, "Noise models").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum NoiseKind {
    /// One σ̂ per frame from `estimator` (or the fixed `sigma`): the paper's filter.
    #[default]
    Global,
    /// Per-pixel photon + read variance map from `detector` on a pilot, propagated exactly to
    /// every coefficient.
    Map,
    /// Generalised Anscombe transform with `detector`'s parameters, filter at σ = 1, exact
    /// unbiased inverse.
    Gat,
    /// Per-pixel variance `a·ŝ + b` with `(a, b)` fitted blindly on each frame.
    Fit,
}

impl NoiseKind {
    /// Config / CLI name.
    pub fn name(self) -> &'static str {
        match self {
            NoiseKind::Global => "global",
            NoiseKind::Map => "map",
            NoiseKind::Gat => "gat",
            NoiseKind::Fit => "fit",
        }
    }
}

impl std::str::FromStr for NoiseKind {
    type Err = DenoiseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [
            NoiseKind::Global,
            NoiseKind::Map,
            NoiseKind::Gat,
            NoiseKind::Fit,
        ]
        .into_iter()
        .find(|k| k.name() == s)
        .ok_or_else(|| DenoiseError::Parameter {
            key: "noise".into(),
            reason: format!("unknown noise model '{s}' (global, map, gat, fit)"),
        })
    }
}

/// Where the pilot signal estimate ŝ of the `map` and `fit` models comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PilotKind {
    /// The frame smoothed by a Gaussian of `pilot_smoothing` px (self-contained, default).
    #[default]
    Smooth,
    /// The previous denoised frame (inside a loop; the caller passes it, see
    /// [`crate::Denoiser::denoise_with_pilot`]; the first frame falls back to `smooth`).
    Previous,
    /// The running mean of the loop's raw frames (passed by the caller likewise).
    Mean,
}

/// How the four pupils of the frame enter the filter (see [`crate::pupils`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PupilTransform {
    /// The frame as it is: the four pupils are one image (the paper).
    #[default]
    Frame,
    /// The four frame quadrants replaced by their orthonormal Hadamard channels (pupil sum,
    /// x and y slope differences, cross term) before filtering, transformed back after; the
    /// ≥ 0 clip then applies to the pixel frame.
    Hadamard,
}

impl PupilTransform {
    /// Config / CLI name.
    pub fn name(self) -> &'static str {
        match self {
            PupilTransform::Frame => "frame",
            PupilTransform::Hadamard => "hadamard",
        }
    }
}

impl std::str::FromStr for PupilTransform {
    type Err = DenoiseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [PupilTransform::Frame, PupilTransform::Hadamard]
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| DenoiseError::Parameter {
                key: "pupils".into(),
                reason: format!("unknown pupil transform '{s}' (frame, hadamard)"),
            })
    }
}

/// All parameters of the collaborative filter (paper §2.1, details from G-BM3D).
///
/// Defaults: 8×8 reference tiles, 32×32 search window, K = 16, bior1.5 × Haar with 3 levels on
/// every axis, α = 1.75, cycle spinning on, clip to ≥ 0 on, translations 0, N/4, N/2, sine
/// window, σ from the paper's multilayer estimator.
///
/// **What α multiplies.** A transform coefficient `c` is set to zero when
/// `|c| < α · σ̂ · g`, where `σ̂` is the estimated per-pixel noise standard deviation of the frame
/// (e-) and `g` is the exact noise gain of the coefficient's subband (its standard deviation for
/// unit white noise; 1 for orthonormal bases, 1.00–1.15 for bior1.5). So α is the threshold in
/// units of the coefficient's own noise σ. G-BM3D's level-dependent factors (3.3, 3.0, 2.7) are
/// not applied.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DenoiseConfig {
    /// Reference block (tile) size N.
    pub block: usize,
    /// Search window M_loc: candidate offsets −M/2 … M/2−1 around each tile (clamped to the frame).
    pub search_window: usize,
    /// Blocks per group K (the reference first), the depth of the volume.
    pub group_size: usize,
    /// Sparse basis of the 3D transform: `bior1.5`, `bior4.4`, `haar`, `dct`, or a learned basis
    /// file `pca:FILE.npz` / `dict:FILE.npz` (see [`tetrad_bases::learned`]); or `kl:FILE.npz`,
    /// a whole-frame KL basis ([`tetrad_bases::learned::frame`]), which replaces the
    /// collaborative filter by the frame's Wiener (LMMSE) estimate in that basis: the noise
    /// model sets the weights, α scales the noise in them (1 = LMMSE), and the block, matching,
    /// translation, cycle-spin, clip, shrinkage and loop-mode keys do not apply.
    pub basis: BasisSpec,
    /// Wavelet levels along rows and columns.
    pub levels: usize,
    /// Haar levels along the group depth.
    pub depth_levels: usize,
    /// Threshold factor α (see the struct docs).
    pub alpha: f64,
    /// How coefficients are shrunk at the threshold: `hard` (the paper, default), `soft` or
    /// `garrote` ([`tetrad_bases::Shrinkage`]; not with a `dict:` basis, which codes sparsely).
    /// Left out of the config's text at its default, so run names from before the key hold.
    #[serde(skip_serializing_if = "Shrinkage::is_hard")]
    pub shrinkage: Shrinkage,
    /// BM3D's second, Wiener stage (G-BM3D's, which the paper left out): the first stage's
    /// estimate (thresholded at α with `shrinkage`) is the pilot; block matching is redone on
    /// the pilot, the noisy blocks are grouped at the pilot's matches, and every coefficient is
    /// weighted by `p² / (p² + σ²)` with `p` the pilot's coefficient and `σ` its noise (the
    /// noise model's, α = 1), then aggregated as in the first stage. About twice the cost; in
    /// the loop mode the second stage matches afresh on every frame. Not with a `dict:` or
    /// `kl:` basis, nor with spatio-temporal groups. Default false (left out of the config's
    /// text).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub wiener: bool,
    /// α scheme (`[alpha_scheme]`: `global` — the `alpha` key, default —, `table` by flux or
    /// magnitude, `per_mode`); see [`crate::alpha`].
    pub alpha_scheme: AlphaSchemeConfig,
    /// Second pass on the volume circularly shifted by (1, 1, 1), averaged with the first.
    pub cycle_spin: bool,
    /// Clip the filtered volume to ≥ 0 before aggregation (G-BM3D does).
    pub clip_negative: bool,
    /// Frame translations as fractions of N (0, N/4, N/2 by default), each a full pass of block
    /// matching, filtering and aggregation; their numerators and weights are summed.
    pub translations: Vec<f64>,
    /// ε of the aggregation weight 1/(TV₃D + ε), in units of σ̂ (ε = tv_epsilon·σ̂, at least 1e-6).
    pub tv_epsilon: f64,
    /// Weight the aggregated blocks with the separable sine window (G-BM3D); uniform otherwise.
    pub sine_window: bool,
    /// Block-matching method.
    pub matching: MatchingMethod,
    /// Noise estimator used when `sigma` is not given.
    pub estimator: EstimatorKind,
    /// Fixed noise σ (e-), bypassing the estimator.
    pub sigma: Option<f64>,
    /// Noise model: `global` (default, the paper), `map`, `gat`, `fit`.
    pub noise: NoiseKind,
    /// Pilot of the `map` and `fit` models.
    pub pilot: PilotKind,
    /// Gaussian std (px) of the `smooth` pilot.
    pub pilot_smoothing: f64,
    /// Detector parameters of the `map` and `gat` models (`[detector]` table: gain,
    /// excess_factor, ron, dark, background, quantization_step).
    pub detector: DetectorNoise,
    /// `frame` (default, the paper) or `hadamard`: filter the cross-pupil Hadamard channels of
    /// the four frame quadrants (see [`crate::pupils`]).
    pub pupils: PupilTransform,
    /// Loop mode (`loop_refresh = R`): where frames come as a time series — the loop's frame
    /// processor, a stack given to `tetrad denoise` — filter them with
    /// [`crate::LoopDenoiser`], refreshing the block matches and σ̂ every R frames. Absent (the
    /// default): the per-frame filter. A single-frame call ignores it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loop_refresh: Option<usize>,
    /// Loop mode: σ̂ is re-estimated every `loop_sigma_refresh` frames (absent: every
    /// `loop_refresh` frames; 1 when only other loop keys are set).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loop_sigma_refresh: Option<usize>,
    /// Loop mode: filter one translation per frame, the config's translations in turn
    /// (frame n uses translation n mod T), instead of all of them on every frame. The loop's
    /// integrator then averages the translations over time. Default false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub loop_rotate: bool,
    /// Spatio-temporal groups (`temporal = L`, loop mode only): each group takes, beside blocks
    /// of the current frame, the blocks at the same positions in the previous L (noisy) frames
    /// of the series (causal). Absent: spatial groups (the paper).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temporal: Option<usize>,
    /// Spatio-temporal groups: how many of a group's matched positions also take their blocks
    /// from the previous L frames (P, the mix). The group is then the P positions × (L + 1)
    /// frames followed by `group_size − P·L` further spatial matches of the current frame.
    /// Absent: `group_size / (L + 1)` (every position has its history, no spatial-only blocks).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temporal_positions: Option<usize>,
}

impl Default for DenoiseConfig {
    fn default() -> Self {
        DenoiseConfig {
            block: 8,
            search_window: 32,
            group_size: 16,
            basis: BasisSpec::Builtin(BasisKind::Bior15),
            levels: 3,
            depth_levels: 3,
            alpha: 1.75,
            shrinkage: Shrinkage::Hard,
            wiener: false,
            alpha_scheme: AlphaSchemeConfig::Global,
            cycle_spin: true,
            clip_negative: true,
            translations: vec![0.0, 0.25, 0.5],
            tv_epsilon: 1.0,
            sine_window: true,
            matching: MatchingMethod::Auto,
            estimator: EstimatorKind::Paper,
            sigma: None,
            noise: NoiseKind::Global,
            pilot: PilotKind::Smooth,
            pilot_smoothing: 1.5,
            detector: DetectorNoise::default(),
            pupils: PupilTransform::Frame,
            loop_refresh: None,
            loop_sigma_refresh: None,
            loop_rotate: false,
            temporal: None,
            temporal_positions: None,
        }
    }
}

impl DenoiseConfig {
    /// Parse a TOML document; unknown keys are errors naming the key.
    pub fn from_toml_str(text: &str) -> Result<Self, DenoiseError> {
        let cfg: DenoiseConfig =
            toml::from_str(text).map_err(|e| DenoiseError::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Serialise to TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Check every parameter; the error names the offending key.
    pub fn validate(&self) -> Result<(), DenoiseError> {
        let bad = |key: &str, why: String| {
            Err(DenoiseError::Parameter {
                key: key.into(),
                reason: why,
            })
        };
        if self.block == 0 || self.block > 256 {
            return bad("block", format!("must be in 1..=256, got {}", self.block));
        }
        if self.search_window == 0 {
            return bad("search_window", "must be ≥ 1".into());
        }
        if self.group_size == 0 || self.group_size > 1024 {
            return bad(
                "group_size",
                format!("must be in 1..=1024, got {}", self.group_size),
            );
        }
        if self.levels > 8 {
            return bad("levels", format!("must be ≤ 8, got {}", self.levels));
        }
        if self.depth_levels > 10 || !self.group_size.is_multiple_of(1usize << self.depth_levels) {
            return bad(
                "depth_levels",
                format!(
                    "group_size {} must be a multiple of 2^depth_levels = 2^{}",
                    self.group_size, self.depth_levels
                ),
            );
        }
        if !self.alpha.is_finite() || self.alpha < 0.0 {
            return bad(
                "alpha",
                format!("must be finite and ≥ 0, got {}", self.alpha),
            );
        }
        self.alpha_scheme.validate()?;
        if !self.shrinkage.is_hard() && matches!(self.basis, BasisSpec::Dict(_)) {
            return bad(
                "shrinkage",
                format!(
                    "'{}' needs a thresholded basis: a dict: basis codes sparsely (hard only)",
                    self.shrinkage
                ),
            );
        }
        if self.wiener {
            let no = |what: &str| {
                bad(
                    "wiener",
                    format!("the Wiener stage does not work with {what}; set wiener = false"),
                )
            };
            match &self.basis {
                BasisSpec::Dict(_) => return no("a sparse-coded (dict:) basis"),
                BasisSpec::Frame(_) => return no("a whole-frame KL (kl:) basis"),
                _ => {}
            }
            if self.temporal.is_some() {
                return no("spatio-temporal groups (temporal)");
            }
        }
        if let BasisSpec::Frame(p) = &self.basis {
            let why = |what: &str| {
                format!(
                    "{what} with basis kl:{}: a whole-frame KL basis is a linear (Wiener) \
                     estimate of the frame in the pixel domain",
                    p.display()
                )
            };
            if !self.shrinkage.is_hard() {
                return bad("shrinkage", why("has no threshold to shape"));
            }
            if self.pupils != PupilTransform::Frame {
                return bad("pupils", why("must be 'frame'"));
            }
            if self.noise == NoiseKind::Gat {
                return bad(
                    "noise",
                    why("'gat' is not supported (use global, map or fit)"),
                );
            }
        }
        if self.translations.is_empty() {
            return bad(
                "translations",
                "needs at least one translation (use [0.0])".into(),
            );
        }
        if let Some(t) = self
            .translations
            .iter()
            .find(|t| !t.is_finite() || **t < 0.0)
        {
            return bad(
                "translations",
                format!("fractions of the block must be finite and ≥ 0, got {t}"),
            );
        }
        if !self.tv_epsilon.is_finite() || self.tv_epsilon < 0.0 {
            return bad(
                "tv_epsilon",
                format!("must be finite and ≥ 0, got {}", self.tv_epsilon),
            );
        }
        if let Some(s) = self.sigma
            && (!s.is_finite() || s < 0.0)
        {
            return bad("sigma", format!("must be finite and ≥ 0, got {s}"));
        }
        if !self.pilot_smoothing.is_finite()
            || self.pilot_smoothing < 0.0
            || self.pilot_smoothing > 64.0
        {
            return bad(
                "pilot_smoothing",
                format!(
                    "must be finite and in 0..=64 px, got {}",
                    self.pilot_smoothing
                ),
            );
        }
        if self.loop_refresh == Some(0) {
            return bad(
                "loop_refresh",
                "must be ≥ 1 (1 = refresh every frame)".into(),
            );
        }
        if self.loop_sigma_refresh == Some(0) {
            return bad(
                "loop_sigma_refresh",
                "must be ≥ 1 (1 = estimate σ̂ on every frame)".into(),
            );
        }
        if let Some(l) = self.temporal {
            let k = self.group_size;
            if l == 0 || l >= k {
                return bad(
                    "temporal",
                    format!("must be in 1..group_size = 1..{k} (frames of history), got {l}"),
                );
            }
            if self.block != 8 || k != 16 {
                return bad(
                    "temporal",
                    format!(
                        "spatio-temporal groups need block = 8 and group_size = 16, got {} and {k}",
                        self.block
                    ),
                );
            }
            let p = self.temporal_positions.unwrap_or(k / (l + 1));
            if p == 0 || p * (l + 1) > k {
                return bad(
                    "temporal_positions",
                    format!(
                        "must be in 1..={} for group_size {k} and temporal = {l} \
                         (P·(L + 1) ≤ group_size), got {p}",
                        k / (l + 1)
                    ),
                );
            }
        } else if self.temporal_positions.is_some() {
            return bad(
                "temporal_positions",
                "needs `temporal` (the frames of history) as well".into(),
            );
        }
        if let Err(tetrad_noise::NoiseError::InvalidParameter { name, reason }) =
            self.detector.validate()
        {
            return bad(&format!("detector.{name}"), reason);
        }
        Ok(())
    }

    /// The loop mode this config asks for: `Some` when any loop key is set (`loop_refresh`,
    /// `loop_sigma_refresh`, `loop_rotate`, `temporal`), with the defaults filled in.
    pub fn loop_config(&self) -> Option<crate::LoopConfig> {
        let any = self.loop_refresh.is_some()
            || self.loop_sigma_refresh.is_some()
            || self.loop_rotate
            || self.temporal.is_some();
        any.then(|| {
            let refresh = self.loop_refresh.unwrap_or(1);
            let temporal = self.temporal.unwrap_or(0);
            crate::LoopConfig {
                refresh,
                sigma_refresh: self.loop_sigma_refresh.unwrap_or(refresh),
                rotate: self.loop_rotate,
                temporal,
                temporal_positions: self
                    .temporal_positions
                    .unwrap_or(self.group_size / (temporal + 1)),
            }
        })
    }

    /// Translations in pixels (rounded fractions of the block size), duplicates removed in order.
    pub fn translation_pixels(&self) -> Vec<usize> {
        let mut out: Vec<usize> = Vec::new();
        for t in &self.translations {
            let p = (t * self.block as f64).round() as usize;
            if !out.contains(&p) {
                out.push(p);
            }
        }
        out
    }
}
