//! What one call of the filter path is asked to do ([`FilterRequest`]): the α values, the noise
//! level (one σ or a per-pixel variance map), the clip, which translations, where the block
//! matches come from (fresh, fresh and kept, or reused from the caller's kept ones), the
//! earlier frames of spatio-temporal groups, and whether it runs on the calling thread or the
//! rayon pool. The per-frame entry points of [`Denoiser`](super::Denoiser) ask for every
//! translation with fresh matches; the loop mode asks for the rest from its series state.

use std::collections::VecDeque;

use ndarray::ArrayView2;

use crate::DenoiseError;
use crate::matching::Matches;

/// The noise level the filter thresholds at.
#[derive(Clone, Copy, Debug)]
pub(crate) enum NoiseLevel<'a> {
    /// White noise of this σ (e-).
    Uniform(f32),
    /// Independent noise of this variance per pixel (frame shape): each coefficient is
    /// thresholded at α times its own σ; `sigma` (the RMS σ) sets the aggregation ε.
    Map {
        variance: ArrayView2<'a, f32>,
        sigma: f32,
    },
}

impl NoiseLevel<'_> {
    /// σ̂ of the frame (the RMS σ̂ for a map).
    pub(crate) fn sigma(&self) -> f32 {
        match *self {
            NoiseLevel::Uniform(s) | NoiseLevel::Map { sigma: s, .. } => s,
        }
    }
}

/// Which of the config's translations are filtered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Translations {
    /// All of them (numerators and weights summed in order).
    All,
    /// Only the one of this index (the loop mode's rotation).
    Only(usize),
}

impl Translations {
    /// The indices of the selected translations among `count`.
    pub(crate) fn range(self, count: usize) -> std::ops::Range<usize> {
        match self {
            Translations::All => 0..count,
            Translations::Only(i) => i.min(count)..(i + 1).min(count),
        }
    }
}

/// Where the block matches of each translation come from.
#[derive(Debug)]
pub(crate) enum MatchSource<'a> {
    /// Matched on this frame (the per-frame filter).
    Fresh,
    /// Matched on this frame and kept in the caller's list (one entry per translation; the
    /// list grows to the translations' count).
    Keep(&'a mut Vec<Matches>),
    /// The caller's kept matches, one per translation (no block matching, no norm map).
    Reuse(&'a [Matches]),
}

impl MatchSource<'_> {
    /// Whether this frame block-matches (and so needs the norm map).
    pub(crate) fn matches_frame(&self) -> bool {
        !matches!(self, MatchSource::Reuse(_))
    }
}

/// One translation's source of matches (see [`MatchSource`]).
pub(crate) enum MatchSlot<'a> {
    Fresh,
    Keep(&'a mut Matches),
    Reuse(&'a Matches),
}

/// Spatio-temporal groups: the padded earlier frames of the series, most recent first (L of
/// them), and the matched positions P that take their blocks in those frames too.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Temporal<'a> {
    pub(crate) history: &'a VecDeque<Vec<f32>>,
    pub(crate) positions: usize,
}

/// Where the filter runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Parallelism {
    /// On the calling thread, in order (translations, cycle spins, tile rows of matching).
    Calling,
    /// On the current rayon pool: translations, cycle spins and the tile rows of block matching
    /// in parallel, and on frames of 96² pixels or more the groups of aggregation (by tile
    /// rows) and their adding-in (by bands of image rows). The same bits as
    /// [`Parallelism::Calling`] at any thread count.
    Pool,
}

/// One call of the filter path.
#[derive(Debug)]
pub(crate) struct FilterRequest<'a> {
    /// The α values (one estimate each, in order; at least one).
    pub(crate) alphas: &'a [f64],
    pub(crate) noise: NoiseLevel<'a>,
    /// Clip the filtered groups to ≥ 0 as aggregation reads them.
    pub(crate) clip: bool,
    pub(crate) translations: Translations,
    pub(crate) matches: MatchSource<'a>,
    /// Spatio-temporal groups (None: spatial groups, the paper).
    pub(crate) temporal: Option<Temporal<'a>>,
    pub(crate) parallelism: Parallelism,
}

impl<'a> FilterRequest<'a> {
    /// The per-frame filter: every translation, fresh matches, spatial groups.
    pub(crate) fn per_frame(
        alphas: &'a [f64],
        noise: NoiseLevel<'a>,
        clip: bool,
        parallelism: Parallelism,
    ) -> Self {
        FilterRequest {
            alphas,
            noise,
            clip,
            translations: Translations::All,
            matches: MatchSource::Fresh,
            temporal: None,
            parallelism,
        }
    }
}

/// σ and the α values must be finite and ≥ 0 (the parameter errors of the filter).
pub(crate) fn check_levels(sigma: f32, alphas: &[f64]) -> Result<(), DenoiseError> {
    if !sigma.is_finite() || sigma < 0.0 {
        return Err(DenoiseError::Parameter {
            key: "sigma".into(),
            reason: format!("must be finite and ≥ 0, got {sigma}"),
        });
    }
    if let Some(a) = alphas.iter().find(|a| !a.is_finite() || **a < 0.0) {
        return Err(DenoiseError::Parameter {
            key: "alpha".into(),
            reason: format!("must be finite and ≥ 0, got {a}"),
        });
    }
    Ok(())
}
