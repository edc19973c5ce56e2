//! # tetrad-denoise
//!
//! The full-frame collaborative filter of Schwartz et al., "Full frame denoising for pyramid
//! wavefront sensors" (§2.1), with the details of its reference \[6\] (G-BM3D, Sanders & Larkin):
//!
//! 1. **Block matching** ([`matching`]): the frame (all four pupils as one image, periodic
//!    boundaries) is tiled by non-overlapping N×N reference blocks; for each, the K − 1 nearest
//!    blocks in an M_loc × M_loc window (squared Euclidean distance from a norm map and
//!    inner products, direct or by FFT) join it, the reference first.
//! 2. **Volume** (`filter/assembly.rs`, with the frame's mirror padding): a frame-sized volume
//!    of depth K; slice 0 is the frame, slice k holds the k-th match of every tile at that
//!    tile's position.
//! 3. **One 3D transform** of the whole volume through the [`tetrad_bases::Basis`] plug point
//!    (default bior1.5 × Haar, 3 levels), hard threshold at α·σ̂·(subband noise gain), the
//!    approximation band untouched, inverse transform (the threshold is
//!    [`tetrad_bases::VolumeTransform::shrink`]; the filter's side is in `filter/shrinkage.rs`).
//! 4. **Cycle spinning** (`filter/shrinkage.rs`): a second pass on the volume shifted by
//!    (1, 1, 1), un-shifted and averaged; then clip to ≥ 0 (switchable).
//! 5. **Aggregation** (`filter/aggregation.rs`): each group's blocks are added back at their
//!    matched positions with weight 1/(TV₃D(group) + ε) times a separable sine window.
//! 6. **Translations** (`filter/translations.rs`) 0, N/4, N/2 of the frame (in parallel);
//!    numerators and weights are summed over translations, then divided.
//!
//! [`Denoiser`] and its results (`filter.rs`) run these stages on each frame, with the noise
//! model, the bad pixels and the α scheme below.
//!
//! ## Noise models (`noise` key)
//!
//! - `global` (default, the paper): one σ̂ per frame from `estimator` (or `sigma`); the
//!   threshold of coefficient `c` is α·σ̂·(subband gain). Bit-identical to the filter before
//!   per-pixel models existed.
//! - `map`: per-pixel variance `v = g·F·(max(ŝ, 0) + dark + background) + RON² (+ Δ²/12)`
//!   from the `[detector]` table on a pilot ŝ (`pilot = "smooth"`: the frame smoothed by a
//!   Gaussian of `pilot_smoothing` px; `previous` / `mean`: passed by the caller through
//!   [`Denoiser::denoise_with_pilot`], e.g. the loop's previous denoised frame or running mean
//!   frame). The variance map is assembled into a variance volume with the same matches and
//!   cycle-spin shift as the data and propagated exactly to every coefficient
//!   (`VolumeTransform::coefficient_variance`, `Var(c) = Σ ψ² v`); each coefficient is
//!   thresholded at α times its own σ.
//! - `fit`: as `map`, with `v = a·max(ŝ, 0) + b` fitted blindly on each frame
//!   (`tetrad_noise::fit`).
//! - `gat`: generalised Anscombe transform with the `[detector]` parameters, the filter at
//!   σ = 1, exact unbiased inverse (`tetrad_noise::gat`, validity range there: unbiased to 1 %
//!   from 2 counts per pixel, stabilisation itself poor below ≈ 1 count).
//!
//! **ε of the aggregation weight** with a per-pixel model: `tv_epsilon · σ_rms`, σ_rms = √(mean
//! of v over the frame), the per-pixel counterpart of the global σ̂ (ε only regularises the
//! inverse-TV weight; a per-group ε from the group's own variance would change the relative
//! weights of bright and dark groups, which the TV already does).
//!
//! **Bad pixels** ([`Denoiser::with_bad_pixels`]): marked pixels are not trusted. Before noise
//! estimation, block matching and filtering they are replaced by the Gaussian-weighted mean
//! (σ = 1 px) of their good neighbours, and they are left out of the blind fit and of the
//! smoothed pilot; the output there is the filter's estimate. A map of another shape than the
//! frame is an error.
//!
//! ## Pupils (`pupils` key)
//!
//! `frame` (default): the four pupils are one image, as in the paper. `hadamard`: the frame's
//! four quadrants are replaced by their orthonormal Hadamard channels (pupil sum, x and y slope
//! differences, cross term) before noise-map assembly, matching and filtering, and transformed
//! back after; the ≥ 0 clip is then applied to the pixel frame instead of inside the
//! aggregation (the channels are signed). σ̂ is still estimated on the pixel frame (the
//! transform is orthonormal). See [`pupils`].
//!
//! Frames of any size ≥ one block are accepted: they are padded by mirror reflection (bottom,
//! right) to a multiple of lcm(N, 2^levels) and cropped back.
//!
//! **Reused buffers.** [`Denoiser::denoise_into`] filters into a caller's buffer on the
//! calling thread with buffers kept in the denoiser: the bits of [`Denoiser::denoise`], and no
//! heap allocation per frame after the first of a size for a fixed `sigma` or `gat` (the scope
//! is in its docs). The C API (`tetrad-capi`) runs it for handles with `threads = 1`.
//!
//! ```
//! use ndarray::Array2;
//! use tetrad_denoise::{DenoiseConfig, Denoiser};
//!
//! let frame = Array2::from_shape_fn((48, 48), |(r, c)| ((r * 7 + c * 3) % 5) as f32);
//! let denoiser = Denoiser::new(DenoiseConfig::default()).unwrap();
//! let out = denoiser.denoise(frame.view()).unwrap();
//! assert_eq!(out.frame.dim(), (48, 48));
//! assert!(out.frame.iter().all(|v| v.is_finite()));
//! ```
#![warn(missing_docs)]

pub mod alpha;
mod config;
mod error;
mod filter;
pub mod matching;
mod noise;
pub mod pupils;

pub use alpha::{AlphaScheme, AlphaSchemeConfig, FrameContext, TableAxis};
pub use config::{DenoiseConfig, MatchingMethod, NoiseKind, PilotKind, PupilTransform};
pub use error::DenoiseError;
pub use filter::{Denoised, Denoiser, LoopConfig, LoopDenoiser, SchemeEstimates, Workspace};
pub use tetrad_bases::{BasisKind, BasisSpec, Shrinkage};
pub use tetrad_noise::EstimatorKind;
