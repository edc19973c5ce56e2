//! The scratch of the filter path: every buffer of one call, kept between calls by the caller
//! (the denoiser's pool, or a loop-mode series). Buffers grow on the first frame of a size and
//! are then reused: their contents are always overwritten or zeroed before use, so a scratch
//! carries nothing from one frame to the next. What a call needs beyond the buffers every call
//! has is [`ScratchNeeds::of`] its request; [`Scratch::reserve`] makes room for it.
//!
//! The heavy buffers (a translation's volumes, and the transforms' scratch) are taken from
//! small pools as the translations and cycle spins start and given back as they end, so that
//! work that runs one after the other on a thread reuses the same, warm, buffers (one set on
//! the calling thread; on the pool as many as run at once).

use std::sync::Mutex;

use tetrad_noise::NoiseScratch;

use super::aggregation::AggBuffers;
use super::assembly::BlockIndex;
use super::plan::FramePlan;
use super::request::{FilterRequest, Parallelism};
use crate::matching::{MatchScratch, Matches};

/// What one call of the filter path needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ScratchNeeds {
    /// Per-translation results kept until they are summed in order: none on the calling thread
    /// (each translation is summed as it ends), one per filtered translation on the pool.
    pub(crate) parts: usize,
    /// Estimates per translation (one per α).
    pub(crate) alphas: usize,
}

impl ScratchNeeds {
    /// The needs of `request` on a frame of `plan`.
    pub(crate) fn of(plan: &FramePlan, request: &FilterRequest<'_>) -> Self {
        let selected = request.translations.range(plan.translations.len()).len();
        ScratchNeeds {
            parts: match request.parallelism {
                Parallelism::Calling => 0,
                Parallelism::Pool => selected,
            },
            alphas: request.alphas.len(),
        }
    }
}

/// Numerator and weight images, one pair per α.
pub(crate) type NumWeights = Vec<(Vec<f32>, Vec<f32>)>;

/// Every buffer of one call of the filter path.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    /// The GAT-stabilised frame (`gat` model), frame shape.
    pub(crate) stabilised: Vec<f32>,
    /// The σ̂ estimator's buffers ([`tetrad_noise::NoiseModel::global_sigma_with`]).
    pub(crate) noise: NoiseScratch,
    /// The padded frame and its block norms.
    pub(crate) padded: Vec<f32>,
    pub(crate) norms: Vec<f32>,
    /// The padded per-pixel variance (a variance map).
    pub(crate) variance: Vec<f32>,
    /// The norm map's row sums.
    pub(crate) norm_scratch: MatchScratch,
    /// Per α: numerator and weight summed over translations.
    pub(crate) sums: NumWeights,
    /// On the pool: per filtered translation, its images rolled back, until they are summed.
    pub(crate) parts: Vec<NumWeights>,
    /// The translations' buffers (a pool).
    pub(crate) translations: Mutex<Vec<TranslationScratch>>,
    /// The transforms' scratch (a pool).
    pub(crate) transforms: Mutex<Vec<Vec<f32>>>,
    /// The Wiener stage: the first stage's estimate (frame shape) and it padded.
    pub(crate) pilot: Vec<f32>,
    pub(crate) pilot_padded: Vec<f32>,
}

impl Scratch {
    /// Room for `needs` (nothing is dropped: the buffers stay warm).
    pub(crate) fn reserve(&mut self, needs: ScratchNeeds) {
        if self.sums.len() < needs.alphas {
            self.sums.resize_with(needs.alphas, Default::default);
        }
        if self.parts.len() < needs.parts {
            self.parts.resize_with(needs.parts, Vec::new);
        }
        for part in &mut self.parts[..needs.parts] {
            if part.len() < needs.alphas {
                part.resize_with(needs.alphas, Default::default);
            }
        }
    }

    /// The padded frame of the last call.
    pub(crate) fn padded(&self) -> &[f32] {
        &self.padded
    }
}

/// Take a buffer set from `pool` (a new one when it is empty).
pub(crate) fn take<T: Default>(pool: &Mutex<Vec<T>>) -> T {
    pool.lock()
        .unwrap_or_else(|e| e.into_inner())
        .pop()
        .unwrap_or_default()
}

/// Give a buffer set back to `pool`.
pub(crate) fn give<T>(pool: &Mutex<Vec<T>>, value: T) {
    pool.lock().unwrap_or_else(|e| e.into_inner()).push(value);
}

/// The buffers of one translation.
#[derive(Debug, Default)]
pub(crate) struct TranslationScratch {
    /// The translated frame, its norms and its variance.
    pub(crate) g: Vec<f32>,
    pub(crate) g_norms: Vec<f32>,
    pub(crate) g_var: Vec<f32>,
    /// Fresh matches, and the spatial matches before their spatio-temporal expansion.
    pub(crate) matches: Matches,
    pub(crate) spatial: Matches,
    pub(crate) match_scratch: MatchScratch,
    /// Block pixel indices (the generic kernels only).
    pub(crate) index: BlockIndex,
    /// The frame (or the stack of frames) extended for blocks, and the variance extended.
    pub(crate) ext: Vec<f32>,
    pub(crate) var_ext: Vec<f32>,
    /// The earlier frames, translated like this one (spatio-temporal groups).
    pub(crate) history_g: Vec<Vec<f32>>,
    /// The Wiener stage's pilot, translated, and extended for blocks.
    pub(crate) pilot_g: Vec<f32>,
    pub(crate) pilot_ext: Vec<f32>,
    /// The two cycle spins.
    pub(crate) spins: [SpinScratch; 2],
    /// Per α: the aggregation's images and buffers.
    pub(crate) agg: Vec<AggBuffers>,
}

impl TranslationScratch {
    /// Room for `alphas` estimates.
    pub(crate) fn reserve(&mut self, alphas: usize) {
        if self.agg.len() < alphas {
            self.agg.resize_with(alphas, AggBuffers::default);
        }
        for spin in &mut self.spins {
            if spin.coefs.len() < alphas {
                spin.coefs.resize_with(alphas, Vec::new);
            }
        }
    }
}

/// The buffers of one cycle spin of one translation.
#[derive(Debug, Default)]
pub(crate) struct SpinScratch {
    /// Per α: the volume, transformed, thresholded and inverted.
    pub(crate) coefs: Vec<Vec<f32>>,
    /// The Wiener stage: the pilot's volume, transformed.
    pub(crate) pilot: Vec<f32>,
    /// The variance volume and the coefficients' σ (a variance map).
    pub(crate) var_volume: Vec<f32>,
    pub(crate) sd: Vec<f32>,
    /// The generic assembly's per-tile index buffers.
    pub(crate) index: (Vec<usize>, Vec<usize>),
}
