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
use tetrad_bases::learned::train::extract_tiles;
use tetrad_bases::learned::{LearnedBasis, TileClasses};
use tetrad_sim::SlopeGeometry;
use tetrad_sim::{NoProcessing, RunOptions, ScaoConfig, SimError};

use crate::progress::Progress;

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
    record_frames_with(cfg, stride, &mut NoProcessing, progress)
}

/// [`record_frames`] of the loop closed through `processor` (e.g. a denoiser): the frames
/// recorded are the detector frames the processor is given.
pub fn record_frames_with(
    cfg: &ScaoConfig,
    stride: usize,
    processor: &mut dyn tetrad_sim::FrameProcessor,
    progress: impl FnMut(usize),
) -> Result<LoopFrames, RecordError> {
    let sys = crate::run::system(cfg)?;
    let opts = RunOptions {
        frame_stride: Some(stride.max(1)),
        ..Default::default()
    };
    let (_, rec) = sys.run_with(processor, &opts, progress)?;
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

/// What to train: the checked trainer parameters of the bases crate
/// ([`tetrad_bases::learned::fit::TrainerParams`]).
pub use tetrad_bases::learned::fit::TrainerParams as Trainer;

/// Train a basis on `frames` (`[frames][rows·cols]`): cut the tiles at `shifts` and fit the
/// checked `trainer` on them. `training` is stored in the metadata.
pub fn train_basis(
    frames: &[f32],
    dims: (usize, usize),
    block: usize,
    shifts: &[usize],
    trainer: &Trainer,
    training: serde_json::Value,
    progress: impl FnMut(usize, usize),
) -> Result<LearnedBasis> {
    let checked = trainer.check(block)?;
    let tiles = extract_tiles(frames, dims, block, shifts, trainer.classes(), true)?;
    if tiles.is_empty() {
        bail!("no training tile (all frames empty?)");
    }
    let fitted = checked.fit(&tiles, progress)?;
    Ok(fitted.into_basis(block, dims, training))
}

/// Mirror-pad every frame of `data` (`[N, H, W]`) at the bottom and right to a multiple of
/// `block`, as the filter pads a frame before planning, so a basis trained on the result fits
/// the geometry the filter plans for. Returns `[frames][rows·cols]` and `(rows, cols)`.
pub fn pad_frames_to_block(
    data: ndarray::ArrayView3<'_, f32>,
    block: usize,
) -> (Vec<f32>, (usize, usize)) {
    let (n, h, w) = data.dim();
    let block = block.max(1);
    let (hp, wp) = (h.div_ceil(block) * block, w.div_ceil(block) * block);
    let reflect = |i: usize, n: usize| {
        let m = i % (2 * n);
        if m < n { m } else { 2 * n - 1 - m }
    };
    let mut out = Vec::with_capacity(n * hp * wp);
    for fr in data.outer_iter() {
        for y in 0..hp {
            for x in 0..wp {
                out.push(fr[[reflect(y, h), reflect(x, w)]]);
            }
        }
    }
    (out, (hp, wp))
}

/// Replace every frame of `frames` (`[frames][rows·cols]`) by its `pupils` representation
/// (nothing to do for `frame`).
pub fn frames_to_pupils(
    frames: &mut [f32],
    dims: (usize, usize),
    pupils: tetrad_denoise::PupilTransform,
) -> Result<()> {
    if pupils == tetrad_denoise::PupilTransform::Frame || frames.is_empty() {
        return Ok(());
    }
    tetrad_denoise::pupils::check_even(dims)
        .context("training frames (after padding to the block)")?;
    for f in frames.chunks_exact_mut(dims.0 * dims.1) {
        let view = ndarray::ArrayView2::from_shape(dims, &*f)?;
        let h = tetrad_denoise::pupils::forward(view);
        f.copy_from_slice(h.as_slice().context("contiguous channel image")?);
    }
    Ok(())
}

/// The tile shifts of training: the default filter's translations for `block`.
pub fn training_shifts(block: usize) -> Vec<usize> {
    tetrad_denoise::DenoiseConfig {
        block,
        ..tetrad_denoise::DenoiseConfig::default()
    }
    .translation_pixels()
}

/// Options of [`train_tile_basis_on_stack`] (the keys of `tetrad train-pca`).
#[derive(Clone, Debug, PartialEq)]
pub struct StackTraining {
    /// Tile size N (the filter's block size), 1..=64.
    pub block: usize,
    /// Leading PCA components fitted by linfa (the basis is completed to N² atoms).
    pub components: usize,
    /// Tile classes.
    pub classes: TileClasses,
    /// Rounds of unitary transform learning after PCA (0: plain PCA).
    pub unitary_iterations: usize,
    /// Coefficients kept per tile in unitary learning.
    pub sparsity: usize,
    /// Atoms the filter keeps (None: all N²).
    pub keep: Option<usize>,
    /// Frame representation the tiles are cut from.
    pub pupils: tetrad_denoise::PupilTransform,
}

impl Default for StackTraining {
    fn default() -> Self {
        StackTraining {
            block: 8,
            components: 12,
            classes: TileClasses::Shared,
            unitary_iterations: 0,
            sparsity: 8,
            keep: None,
            pupils: tetrad_denoise::PupilTransform::Frame,
        }
    }
}

/// Train a PCA (or unitary) tile basis on a stack of noiseless frames `[N, H, W]` given by the
/// caller (the `--frames-from` path of `tetrad train-pca`, and the Python module's
/// `train_pca`): pad to the block, change to the pupil representation, cut tiles at the
/// training shifts and fit. `meta` is stored as the training frames' description.
pub fn train_tile_basis_on_stack(
    data: ndarray::ArrayView3<'_, f32>,
    opts: &StackTraining,
    meta: serde_json::Value,
) -> Result<LearnedBasis> {
    if opts.block == 0 || opts.block > 64 {
        bail!("block must be in 1..=64, got {}", opts.block);
    }
    if let Some(k) = opts.keep
        && (k == 0 || k > opts.block * opts.block)
    {
        bail!("keep must be in 1..={}, got {k}", opts.block * opts.block);
    }
    let (n, h, w) = data.dim();
    if n == 0 {
        bail!("no training frame");
    }
    if h < opts.block || w < opts.block {
        bail!(
            "frames are {h}x{w}, smaller than one {0}x{0} block",
            opts.block
        );
    }
    if let Some(((i, r, c), v)) = data.indexed_iter().find(|(_, v)| !v.is_finite()) {
        bail!("frame {i}: pixel (row {r}, col {c}) is not finite ({v})");
    }
    let (mut frames, dims) = pad_frames_to_block(data, opts.block);
    frames_to_pupils(&mut frames, dims, opts.pupils)?;
    let trainer = Trainer::Tile {
        classes: opts.classes,
        components: opts.components,
        unitary_iterations: opts.unitary_iterations,
        sparsity: opts.sparsity,
    };
    let sh = training_shifts(opts.block);
    let training = serde_json::json!({"frames": meta, "trainer": trainer, "shifts": sh});
    let mut lb = train_basis(
        &frames,
        dims,
        opts.block,
        &sh,
        &trainer,
        training,
        |_, _| {},
    )?;
    if opts.pupils != tetrad_denoise::PupilTransform::Frame {
        lb.metadata.pupils = Some(opts.pupils.name().into());
    }
    lb.metadata.keep = opts.keep;
    Ok(lb)
}

/// Where a basis's training frames come from: closed loops of a preset (noiseless frames at
/// several magnitudes, seeds ≥ [`EVAL_SEED_LIMIT`]) or a file of noiseless frames; and the
/// representation the tiles are cut from. What `tetrad train-pca` and `train-dict` take.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingInput {
    /// Loop preset the training frames are simulated with.
    pub preset: String,
    /// Guide-star magnitudes of the training loops.
    pub mags: Vec<f64>,
    /// Recorded frames per magnitude.
    pub frames: usize,
    /// Loop steps between recorded frames.
    pub stride: usize,
    /// Loop steps before the first recorded frame.
    pub discard: usize,
    /// Tile size N (the filter's block size), 1..=64.
    pub block: usize,
    /// First seed.
    pub seed: u64,
    /// Train on these frames instead (.npy or FITS, `[N, H, W]` or `[H, W]`, noiseless, e-).
    pub frames_from: Option<std::path::PathBuf>,
    /// Frame representation the tiles are cut from.
    pub pupils: tetrad_denoise::PupilTransform,
}

impl TrainingInput {
    /// The training frames (`[frames][rows·cols]`) in the representation of `pupils`, their
    /// `(rows, cols)` and the metadata that describes them.
    pub fn frames(
        &self,
        progress: &dyn Progress,
    ) -> Result<(Vec<f32>, (usize, usize), serde_json::Value)> {
        let (mut frames, dims, meta) = self.raw_frames(progress)?;
        frames_to_pupils(&mut frames, dims, self.pupils)?;
        Ok((frames, dims, meta))
    }

    /// [`TrainingInput::frames`] before the pupil transform.
    pub fn raw_frames(
        &self,
        progress: &dyn Progress,
    ) -> Result<(Vec<f32>, (usize, usize), serde_json::Value)> {
        if self.block == 0 || self.block > 64 {
            bail!("--block must be in 1..=64");
        }
        if let Some(p) = &self.frames_from {
            let f = tetrad_io::read_frames(p)
                .with_context(|| format!("training frames {}", p.display()))?;
            let data = f.data;
            let n = data.dim().0;
            if n == 0 {
                bail!("{}: no frame", p.display());
            }
            check_finite_frames(&data, p)?;
            let meta = serde_json::json!({"frames_from": p.display().to_string(), "frames": n});
            // pad as the filter does (mirror at the bottom and right, to a multiple of the
            // block), so the basis is trained on the geometry the filter will plan for
            let (out, dims) = pad_frames_to_block(data.view(), self.block);
            return Ok((out, dims, meta));
        }
        if self.mags.is_empty() || self.frames == 0 {
            bail!("--mags and --frames must not be empty / zero");
        }
        let base = crate::loop_run::load_config(&self.preset, None)?;
        let t = TrainingFrames {
            preset: self.preset.clone(),
            mags: self.mags.clone(),
            frames_per_mag: self.frames,
            stride: self.stride,
            discard: self.discard,
            seed: self.seed,
        };
        let steps = (self.discard + self.frames * self.stride) as u64;
        progress.stage("simulating training frames", steps * self.mags.len() as u64);
        let (frames, dims) = training_frames(&base, &t, |i, s| {
            progress.set_position(i as u64 * steps + s as u64 + 1)
        })?;
        progress.finish();
        Ok((frames, dims, serde_json::to_value(&t)?))
    }
}

/// Check every pixel of every frame of `path` before any work, so errors name the frame.
pub fn check_finite_frames(frames: &Array3<f32>, path: &std::path::Path) -> Result<()> {
    for (i, f) in frames.outer_iter().enumerate() {
        if let Some(((r, c), v)) = f.indexed_iter().find(|(_, v)| !v.is_finite()) {
            bail!(
                "{}: frame {i}, pixel (row {r}, col {c}) is not finite ({v})",
                path.display()
            );
        }
    }
    Ok(())
}

/// Fit `trainer` on `frames` (tiles of size `block` cut at [`training_shifts`]), reporting
/// progress in the caller's current stage (its length is set here); the training metadata records `meta`, the trainer and the
/// shifts, and the basis's pupils `pupils`. Returns the basis and the fit time (s).
pub fn fit_basis(
    frames: &[f32],
    dims: (usize, usize),
    block: usize,
    meta: &serde_json::Value,
    trainer: &Trainer,
    pupils: tetrad_denoise::PupilTransform,
    progress: &dyn Progress,
) -> Result<(LearnedBasis, f64)> {
    let sh = training_shifts(block);
    let training = serde_json::json!({"frames": meta, "trainer": trainer, "shifts": sh});
    let t0 = std::time::Instant::now();
    let mut lb = train_basis(frames, dims, block, &sh, trainer, training, |i, n| {
        progress.set_length(n as u64);
        progress.set_position(i as u64);
    })?;
    progress.finish();
    if pupils != tetrad_denoise::PupilTransform::Frame {
        lb.metadata.pupils = Some(pupils.name().into());
    }
    Ok((lb, t0.elapsed().as_secs_f64()))
}

/// Write a basis as `.npz`, atomically.
pub fn save_basis(lb: &LearnedBasis, out: &std::path::Path) -> Result<()> {
    crate::npy::write_bytes_atomic(out, &lb.to_npz())
        .with_context(|| format!("writing {}", out.display()))
}

/// Fit a whole-frame KL basis ([`tetrad_bases::learned::FrameKl`]) with `components`
/// components on noiseless `frames` (`[N][rows·cols]`, e-, in the detector's frame
/// representation); the training metadata records `meta`. Returns the basis and the fit time
/// (s).
pub fn fit_frame_kl(
    frames: &[f32],
    dims: (usize, usize),
    components: usize,
    meta: &serde_json::Value,
) -> Result<(tetrad_bases::learned::FrameKl, f64)> {
    let training = serde_json::json!({"frames": meta, "components": components});
    let t0 = std::time::Instant::now();
    let kl = tetrad_bases::learned::FrameKl::fit(frames, dims, components, training)?;
    Ok((kl, t0.elapsed().as_secs_f64()))
}

/// Write a whole-frame KL basis as `.npz`, atomically.
pub fn save_frame_kl(kl: &tetrad_bases::learned::FrameKl, out: &std::path::Path) -> Result<()> {
    crate::npy::write_bytes_atomic(out, &kl.to_npz())
        .with_context(|| format!("writing {}", out.display()))
}
