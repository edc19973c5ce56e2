//! `tetrad train-pca`, `tetrad train-dict` and `tetrad experiment compare-bases`.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use tetrad_bases::learned::TileClasses;
use tetrad_denoise::PupilTransform;
use tetrad_experiments::compare_bases::CompareBases;
use tetrad_experiments::learned::{
    Trainer, TrainingInput, fit_basis, fit_frame_kl, save_basis, save_frame_kl,
    training_shifts as shifts,
};
use tetrad_experiments::progress::Progress;

use super::common::{Bars, pool};

/// Options shared by the training commands.
#[derive(Args, Clone, Debug)]
pub struct TrainArgs {
    /// Loop preset the training frames are simulated with.
    #[arg(long, default_value = "vlt-paper")]
    preset: String,
    /// Guide-star magnitudes of the training loops.
    #[arg(long, value_delimiter = ',', default_value = "12,13,14,15,16")]
    mags: Vec<f64>,
    /// Recorded frames per magnitude.
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Loop steps between recorded frames.
    #[arg(long, default_value_t = 10)]
    stride: usize,
    /// Loop steps before the first recorded frame.
    #[arg(long, default_value_t = 100)]
    discard: usize,
    /// Tile size N (the filter's block size).
    #[arg(long, default_value_t = 8)]
    block: usize,
    /// First seed (≥ 1000: evaluation runs use the seeds below).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Train on these frames instead (.npy or FITS, [N, H, W] or [H, W], noiseless, e-).
    #[arg(long)]
    frames_from: Option<PathBuf>,
    /// Frame representation the tiles are cut from: frame (default) or hadamard (the
    /// cross-pupil Hadamard channels; the basis is then for `--pupils hadamard` only).
    #[arg(long, default_value = "frame")]
    pupils: PupilTransform,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Output basis file (.npz, written atomically).
    #[arg(long)]
    out: PathBuf,
}

impl TrainArgs {
    /// Where the training frames come from.
    fn input(&self) -> TrainingInput {
        TrainingInput {
            preset: self.preset.clone(),
            mags: self.mags.clone(),
            frames: self.frames,
            stride: self.stride,
            discard: self.discard,
            block: self.block,
            seed: self.seed,
            frames_from: self.frames_from.clone(),
            pupils: self.pupils,
        }
    }
}

/// Options of `tetrad train-pca`.
#[derive(Args, Clone, Debug)]
pub struct TrainPcaArgs {
    #[command(flatten)]
    train: TrainArgs,
    /// What the PCA is of: `tile` (default: a tile basis for the collaborative filter, used as
    /// `pca:FILE.npz`) or `frame` (a whole-frame KL basis of the noiseless frames, all four
    /// pupils together, applied as a Wiener estimate of the frame: `kl:FILE.npz`; --block,
    /// --classes, --unitary-iterations, --sparsity and --keep do not apply).
    #[arg(long, default_value = "tile", value_parser = ["tile", "frame"])]
    scope: String,
    /// Leading PCA components: fitted by linfa and completed to N² atoms for a tile basis
    /// (default 12); the components kept for a frame basis (default 200).
    #[arg(long)]
    components: Option<usize>,
    /// Tile classes: shared (one basis), quadrant (per tile position modulo the pupil
    /// quadrant, shared by the four pupils), position (per tile position), quarter (per
    /// quarter of the frame: per pupil, or per Hadamard channel with --pupils hadamard).
    #[arg(long, default_value = "shared")]
    classes: String,
    /// Rounds of unitary transform learning after PCA (0: plain PCA).
    #[arg(long, default_value_t = 0)]
    unitary_iterations: usize,
    /// Coefficients kept per tile in unitary learning.
    #[arg(long, default_value_t = 8)]
    sparsity: usize,
    /// Atoms the filter keeps (the others are always zeroed: a projection on the leading
    /// atoms); default all N².
    #[arg(long)]
    keep: Option<usize>,
}

/// `tetrad train-pca --scope frame`.
fn train_frame_kl(args: &TrainPcaArgs) -> Result<()> {
    let a = &args.train;
    if args.keep.is_some() {
        bail!("--keep applies to tile bases, not to --scope frame (use --components)");
    }
    if a.pupils != PupilTransform::Frame {
        bail!("--scope frame needs --pupils frame: the KL basis is of the detector frame");
    }
    let components = args.components.unwrap_or(200);
    if components == 0 {
        bail!("--components must be ≥ 1");
    }
    let pool = pool(a.threads)?;
    let bars = Bars::default();
    // block 1: the frames as the detector gives them (no padding to a tile multiple)
    let input = TrainingInput {
        block: 1,
        ..a.input()
    };
    let (frames, dims, meta) = pool.install(|| input.raw_frames(&bars))?;
    eprintln!(
        "fitting a {components}-component frame KL basis on {} frames of {}x{} …",
        frames.len() / (dims.0 * dims.1),
        dims.0,
        dims.1
    );
    let (kl, secs) = fit_frame_kl(&frames, dims, components, &meta)?;
    save_frame_kl(&kl, &a.out)?;
    let total: f64 = kl.eigenvalues.iter().map(|&v| f64::from(v)).sum();
    eprintln!(
        "frame KL basis: {} components (variance {:.3e} per unit-flux frame), fit in {:.2} s → \
         {}",
        kl.len(),
        total,
        secs,
        a.out.display()
    );
    Ok(())
}

/// `tetrad train-pca`.
pub fn train_pca(args: &TrainPcaArgs) -> Result<()> {
    if args.scope == "frame" {
        return train_frame_kl(args);
    }
    let components = args.components.unwrap_or(12);
    let classes: TileClasses = args
        .classes
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--classes: {e}"))?;
    let (a, components, unitary_iterations, sparsity, keep) = (
        &args.train,
        components,
        args.unitary_iterations,
        args.sparsity,
        args.keep,
    );
    if a.block == 0 || a.block > 64 {
        bail!("--block must be in 1..=64");
    }
    if let Some(k) = keep
        && (k == 0 || k > a.block * a.block)
    {
        bail!("--keep must be in 1..={}", a.block * a.block);
    }
    let pool = pool(a.threads)?;
    let bars = Bars::default();
    let (frames, dims, meta) = pool.install(|| a.input().frames(&bars))?;
    let trainer = Trainer::Tile {
        classes,
        components,
        unitary_iterations,
        sparsity,
    };
    bars.stage("fitting", 0);
    let (mut lb, secs) =
        pool.install(|| fit_basis(&frames, dims, a.block, &meta, &trainer, a.pupils, &bars))?;
    lb.metadata.keep = keep;
    let tiles = frames.len() / (dims.0 * dims.1)
        * shifts(a.block).len()
        * (dims.0 / a.block)
        * (dims.1 / a.block);
    save_basis(&lb, &a.out)?;
    eprintln!(
        "{:?} basis: {} classes, {} tiles, fit in {:.2} s → {}",
        lb.metadata.kind,
        lb.keys.len(),
        tiles,
        secs,
        a.out.display()
    );
    Ok(())
}

/// Options of `tetrad train-dict`.
#[derive(Args, Clone, Debug)]
pub struct TrainDictArgs {
    #[command(flatten)]
    train: TrainArgs,
    /// Atoms.
    #[arg(long, default_value_t = 256)]
    atoms: usize,
    /// Atoms per tile in the training sparse coding.
    #[arg(long, default_value_t = 4)]
    sparsity: usize,
    /// K-SVD iterations.
    #[arg(long, default_value_t = 10)]
    iterations: usize,
    /// At most this many training tiles (evenly spaced subset).
    #[arg(long, default_value_t = 10_000)]
    max_tiles: usize,
}

/// `tetrad train-dict`.
pub fn train_dict(args: &TrainDictArgs) -> Result<()> {
    let (a, atoms, sparsity, iterations, max_tiles) = (
        &args.train,
        args.atoms,
        args.sparsity,
        args.iterations,
        args.max_tiles,
    );
    let pool = pool(a.threads)?;
    let bars = Bars::default();
    let (frames, dims, meta) = pool.install(|| a.input().frames(&bars))?;
    let trainer = Trainer::Dict {
        atoms,
        sparsity,
        iterations,
        max_tiles,
    };
    bars.stage("K-SVD iterations", 0);
    let (lb, secs) =
        pool.install(|| fit_basis(&frames, dims, a.block, &meta, &trainer, a.pupils, &bars))?;
    save_basis(&lb, &a.out)?;
    eprintln!(
        "dictionary of {atoms} atoms trained in {secs:.1} s → {}",
        a.out.display()
    );
    Ok(())
}

/// Options of `tetrad experiment compare-bases`.
#[derive(Args, Clone, Debug)]
pub struct CompareBasesArgs {
    /// Output folder (table, JSON, PNG, trained bases).
    #[arg(long)]
    out: PathBuf,
    /// Frames per magnitude of the loop evaluation sets.
    #[arg(long, default_value_t = 100)]
    eval_frames: usize,
    /// Magnitudes of the loop evaluation sets.
    #[arg(long, value_delimiter = ',', default_value = "12,13,14,15,16")]
    eval_mags: Vec<f64>,
    /// First seed of the loop evaluation sets (< 1000; training uses seeds ≥ 1000).
    #[arg(long, default_value_t = 1)]
    eval_seed: u64,
    /// Training frames per magnitude (training magnitudes 12–16, seeds ≥ 1000).
    #[arg(long, default_value_t = 60)]
    train_frames: usize,
    /// Threshold factor α for every basis.
    #[arg(long, default_value_t = 1.75)]
    alpha: f64,
    /// Worker threads for scoring (timings always run on 1 thread).
    #[arg(long)]
    threads: Option<usize>,
    /// Run folder (default OUT/runs): each training and each score is kept there, so a
    /// killed run resumes and a rerun reuses the finished pieces (the frames are simulated
    /// again: they are deterministic).
    #[arg(long)]
    runs: Option<PathBuf>,
}

/// `tetrad experiment compare-bases`: the study ([`CompareBases`]) with progress bars; prints
/// the table and writes it with the JSON and the plot.
pub fn compare_bases(a: &CompareBasesArgs) -> Result<()> {
    let pool = pool(a.threads)?;
    let runs = a.runs.clone().unwrap_or_else(|| a.out.join("runs"));
    let study = CompareBases {
        eval_frames: a.eval_frames,
        eval_mags: a.eval_mags.clone(),
        eval_seed: a.eval_seed,
        train_frames: a.train_frames,
        alpha: a.alpha,
    };
    let report = study.run(&a.out, &runs, &pool, &Bars::default())?;
    print!("{}", report.markdown());
    report.write(&a.out)?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
