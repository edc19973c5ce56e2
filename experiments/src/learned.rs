//! Learned bases from our simulator: noiseless closed-loop frames, PCA / unitary / K-SVD training,
//! and the frames of our loop used to compare bases.
//!
//! **Training frames** come from closed loops of the preset at each training magnitude (the
//! closed-loop residual, and so the frame, depends on the magnitude: the loop runs with its noise
//! and its controlled modes, and the *noiseless expectation* of every recorded frame is kept).
//! Magnitude `i` of the list uses atmosphere seed `seed + 10·i` and noise seed `seed + 10·i + 1`.
//! **Evaluation frames** of `compare-bases` use seeds below [`EVAL_SEED_LIMIT`]; training seeds
//! must be at or above it, so the two never share a seed (checked).

use anyhow::{Context, Result, bail};
use ndarray::{Array2, Array3};
use tetrad_bases::learned::train::{
    KsvdParams, TrainingTiles, extract_tiles, fit_pca, ksvd, learn_unitary,
};
use tetrad_bases::learned::{
    BasisMetadata, FORMAT, LearnedBasis, LearnedKind, TileClasses, VERSION,
};
use tetrad_sim::SlopeGeometry;
use tetrad_sim::scao::{NoProcessing, RunOptions, ScaoConfig, SimError, System};

/// Evaluation runs use seeds below this; training seeds start at or above it.
pub const EVAL_SEED_LIMIT: u64 = 1000;

/// Frames recorded from one closed loop.
#[derive(Clone, Debug)]
pub struct LoopFrames {
    /// Guide-star magnitude.
    pub mag: f64,
    /// Atmosphere seed (noise seed + 1).
    pub seed: u64,
    /// Controlled modes.
    pub n_modes: usize,
    /// Noisy frames `[frames, side, side]`.
    pub noisy: Array3<f32>,
    /// Their noiseless expectations.
    pub noiseless: Array3<f32>,
    /// Slope geometry of the loop.
    pub geometry: SlopeGeometry,
    /// Interaction matrix `[slopes, n_modes]`.
    pub im: Array2<f64>,
}

impl LoopFrames {
    /// Noiseless slopes `[frames, slopes]` and valid flux per frame.
    pub fn noiseless_slopes_and_flux(&self) -> Result<(Array2<f64>, Vec<f64>)> {
        let nf = self.noiseless.dim().0;
        let ns = self.geometry.reference.len();
        let mut slopes = Array2::zeros((nf, ns));
        let mut flux = Vec::with_capacity(nf);
        for (i, f) in self.noiseless.outer_iter().enumerate() {
            let s = self.geometry.slopes(f)?;
            slopes.row_mut(i).assign(&ndarray::Array1::from(s));
            flux.push(self.geometry.valid_flux(f));
        }
        Ok((slopes, flux))
    }
}

/// Errors recording the frames of a loop.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The loop could not be built or run.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The recorded frames do not have the loop's frame size.
    #[error("recorded frames: {0}")]
    Shape(#[from] ndarray::ShapeError),
}

/// Run the noisy loop of `cfg` (no frame processor) and record its frames, one every `stride`
/// steps after the discarded ones, with their noiseless expectations, the loop's geometry and
/// its interaction matrix.
pub fn record_frames(
    cfg: &ScaoConfig,
    stride: usize,
    progress: impl FnMut(usize),
) -> Result<LoopFrames, RecordError> {
    let sys = System::new(cfg.clone())?;
    let opts = RunOptions {
        frame_stride: Some(stride.max(1)),
        ..Default::default()
    };
    let (_, rec) = sys.run_with(&mut NoProcessing, &opts, progress)?;
    let f = rec.frames.unwrap_or_default();
    let side = f.side;
    let nf = f.steps.len();
    let noisy = Array3::from_shape_vec((nf, side, side), f.noisy)?;
    let noiseless = Array3::from_shape_vec((nf, side, side), f.noiseless)?;
    let im = Array2::from_shape_vec((sys.geometry.reference.len(), sys.n_modes), sys.interaction)?;
    Ok(LoopFrames {
        mag: cfg.run.magnitude,
        seed: cfg.run.atmosphere_seed,
        n_modes: sys.n_modes,
        noisy,
        noiseless,
        geometry: sys.geometry,
        im,
    })
}

/// Run the loop of `base` at `mag` with atmosphere seed `seed` (noise seed `seed + 1`) and record
/// `frames` frames, one every `stride` steps after `discard` steps.
pub fn record_loop_frames(
    base: &ScaoConfig,
    mag: f64,
    seed: u64,
    frames: usize,
    stride: usize,
    discard: usize,
    progress: impl FnMut(usize),
) -> Result<LoopFrames> {
    if frames == 0 || stride == 0 {
        bail!("frames and stride must be ≥ 1");
    }
    let mut cfg = base.clone();
    cfg.run.magnitude = mag;
    cfg.run.atmosphere_seed = seed;
    cfg.run.noise_seed = seed + 1;
    cfg.run.discard = discard;
    cfg.run.iterations = discard + frames * stride;
    let lf = record_frames(&cfg, stride, progress).context("recording the loop's frames")?;
    if lf.noisy.dim().0 == 0 {
        bail!("the loop recorded no frames");
    }
    Ok(lf)
}

/// How training frames are made.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainingFrames {
    /// Preset name.
    pub preset: String,
    /// Magnitudes.
    pub mags: Vec<f64>,
    /// Frames per magnitude.
    pub frames_per_mag: usize,
    /// Steps between recorded frames.
    pub stride: usize,
    /// Steps discarded before recording.
    pub discard: usize,
    /// First seed.
    pub seed: u64,
}

/// Noiseless frames `[frames][rows·cols]` and their `(rows, cols)`, with a progress callback
/// `(magnitude index, steps done)`.
pub fn training_frames(
    base: &ScaoConfig,
    t: &TrainingFrames,
    mut progress: impl FnMut(usize, usize),
) -> Result<(Vec<f32>, (usize, usize))> {
    if t.seed < EVAL_SEED_LIMIT {
        bail!(
            "training seeds must be ≥ {EVAL_SEED_LIMIT} (evaluation runs use the seeds below), got {}",
            t.seed
        );
    }
    let mut all = Vec::new();
    let mut dims = (0, 0);
    for (i, &m) in t.mags.iter().enumerate() {
        let lf = record_loop_frames(
            base,
            m,
            t.seed + 10 * i as u64,
            t.frames_per_mag,
            t.stride,
            t.discard,
            |s| progress(i, s),
        )?;
        let (_, r, c) = lf.noiseless.dim();
        dims = (r, c);
        all.extend(lf.noiseless.iter().copied());
    }
    Ok((all, dims))
}

/// What to train.
#[derive(Clone, Debug, serde::Serialize)]
pub enum Trainer {
    /// PCA with `components` leading atoms from linfa, then `unitary_iterations` rounds of
    /// unitary transform learning at `sparsity` (0 rounds: plain PCA).
    Tile {
        /// Tile classes.
        classes: TileClasses,
        /// Leading PCA components from linfa.
        components: usize,
        /// Unitary-learning rounds.
        unitary_iterations: usize,
        /// Kept coefficients per tile in unitary learning.
        sparsity: usize,
    },
    /// K-SVD.
    Dict {
        /// Atoms.
        atoms: usize,
        /// Training sparsity.
        sparsity: usize,
        /// Iterations.
        iterations: usize,
        /// At most this many tiles (an evenly spaced subset).
        max_tiles: usize,
    },
}

/// Train a basis on `frames` (`[frames][rows·cols]`). `training` is stored in the metadata.
pub fn train_basis(
    frames: &[f32],
    dims: (usize, usize),
    block: usize,
    shifts: &[usize],
    trainer: &Trainer,
    training: serde_json::Value,
    mut progress: impl FnMut(usize, usize),
) -> Result<LearnedBasis> {
    let classes = match trainer {
        Trainer::Tile { classes, .. } => *classes,
        Trainer::Dict { .. } => TileClasses::Shared,
    };
    let tiles = extract_tiles(frames, dims, block, shifts, classes, true)?;
    if tiles.is_empty() {
        bail!("no training tile (all frames empty?)");
    }
    let dim = block * block;
    let mut keys = Vec::new();
    let mut atoms = Vec::new();
    let mut energy = Vec::new();
    let kind = match trainer {
        Trainer::Tile {
            components,
            unitary_iterations,
            sparsity,
            ..
        } => {
            let class_keys = tiles.class_keys();
            for (ci, &k) in class_keys.iter().enumerate() {
                let t = tiles.class(k);
                if t.len() / dim < 2 * dim {
                    bail!(
                        "class {k:?} has only {} training tiles for {dim} dimensions; use more frames \
                         or fewer classes",
                        t.len() / dim
                    );
                }
                let (mut a, mut e) = fit_pca(&t, dim, *components)?;
                if *unitary_iterations > 0 {
                    a = learn_unitary(&t, dim, &a, *sparsity, *unitary_iterations)?;
                    e = mean_square_coefficients(&t, &a, dim);
                }
                keys.push(k);
                atoms.push(a);
                energy.push(e);
                progress(ci + 1, class_keys.len());
            }
            if *unitary_iterations > 0 {
                LearnedKind::Otl
            } else {
                LearnedKind::Pca
            }
        }
        Trainer::Dict {
            atoms: na,
            sparsity,
            iterations,
            max_tiles,
        } => {
            let sub = subsample(&tiles, *max_tiles);
            let (a, e) = ksvd(
                &sub.tiles,
                block,
                &KsvdParams {
                    atoms: *na,
                    sparsity: *sparsity,
                    iterations: *iterations,
                },
                |it| progress(it, *iterations),
            )?;
            keys.push((0, 0));
            atoms.push(a);
            energy.push(e);
            LearnedKind::Dict
        }
    };
    Ok(LearnedBasis {
        metadata: BasisMetadata {
            format: FORMAT.into(),
            version: VERSION,
            kind,
            block,
            frame_rows: dims.0,
            frame_cols: dims.1,
            classes,
            training,
            keep: None,
            pupils: None,
        },
        keys,
        atoms,
        energy,
    })
}

/// An evenly spaced subset of at most `max` tiles.
fn subsample(t: &TrainingTiles, max: usize) -> TrainingTiles {
    let n = t.len();
    if n <= max || max == 0 {
        return t.clone();
    }
    let d = t.dim();
    let mut out = TrainingTiles {
        block: t.block,
        ..Default::default()
    };
    for j in 0..max {
        let i = j * n / max;
        out.tiles.extend_from_slice(&t.tiles[i * d..(i + 1) * d]);
        out.keys.push(t.keys[i]);
    }
    out
}

fn mean_square_coefficients(tiles: &[f32], atoms: &[f32], dim: usize) -> Vec<f32> {
    let count = (tiles.len() / dim).max(1);
    let mut e = vec![0f64; atoms.len() / dim];
    for x in tiles.chunks_exact(dim) {
        for (u, eu) in e.iter_mut().enumerate() {
            let c: f64 = atoms[u * dim..(u + 1) * dim]
                .iter()
                .zip(x)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            *eu += c * c;
        }
    }
    e.iter().map(|v| (v / count as f64) as f32).collect()
}
