//! `tetrad train-pca`, `tetrad train-dict` and `tetrad experiment compare-bases`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use ndarray::Array3;
use tetrad_bases::learned::{LearnedBasis, TileClasses};
use tetrad_denoise::{BasisKind, BasisSpec, DenoiseConfig, Denoiser, PupilTransform};
use tetrad_experiments::learned::{
    EVAL_SEED_LIMIT, Trainer, TrainingFrames, record_loop_frames, train_basis, training_frames,
};
use tetrad_experiments::loop_run::load_config;
use tetrad_experiments::npy::write_bytes_atomic;
use tetrad_experiments::reference::{
    FrameSet, OopaoReference, Score, default_data_dir, score_frames,
};
use tetrad_io::read_frames;

use tetrad_experiments::cache::cached;

use super::common::{check_frames, pool, progress_bar};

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

/// Simulated (or loaded) noiseless training frames in the representation of `--pupils`, and the
/// metadata describing them.
fn frames_for(a: &TrainArgs) -> Result<(Vec<f32>, (usize, usize), serde_json::Value)> {
    let (mut frames, dims, meta) = raw_frames(a)?;
    to_pupils(&mut frames, dims, a.pupils)?;
    Ok((frames, dims, meta))
}

use tetrad_experiments::learned::{
    frames_to_pupils as to_pupils, pad_frames_to_block, training_shifts as shifts,
};

/// [`frames_for`] before the pupil transform.
fn raw_frames(a: &TrainArgs) -> Result<(Vec<f32>, (usize, usize), serde_json::Value)> {
    if a.block == 0 || a.block > 64 {
        bail!("--block must be in 1..=64");
    }
    if let Some(p) = &a.frames_from {
        let f = read_frames(p).with_context(|| format!("training frames {}", p.display()))?;
        let data = f.data;
        let n = data.dim().0;
        if n == 0 {
            bail!("{}: no frame", p.display());
        }
        check_frames(&data, p)?;
        let meta = serde_json::json!({"frames_from": p.display().to_string(), "frames": n});
        // pad as the filter does (mirror at the bottom and right, to a multiple of the block),
        // so the basis is trained on the geometry the filter will plan for
        let (out, dims) = pad_frames_to_block(data.view(), a.block);
        return Ok((out, dims, meta));
    }
    if a.mags.is_empty() || a.frames == 0 {
        bail!("--mags and --frames must not be empty / zero");
    }
    let base = load_config(&a.preset, None)?;
    let t = TrainingFrames {
        preset: a.preset.clone(),
        mags: a.mags.clone(),
        frames_per_mag: a.frames,
        stride: a.stride,
        discard: a.discard,
        seed: a.seed,
    };
    let steps = (a.discard + a.frames * a.stride) as u64;
    let pb = progress_bar(
        steps * a.mags.len() as u64,
        "simulating training frames",
        "",
    );
    let (frames, dims) = training_frames(&base, &t, |i, s| {
        pb.set_position(i as u64 * steps + s as u64 + 1)
    })?;
    pb.finish_and_clear();
    Ok((frames, dims, serde_json::to_value(&t)?))
}

fn save(lb: &LearnedBasis, out: &Path) -> Result<()> {
    write_bytes_atomic(out, &lb.to_npz()).with_context(|| format!("writing {}", out.display()))
}

/// Fit `trainer` on `frames` with a progress bar labelled `label`; the training metadata records
/// `meta`, the trainer and the tile shifts. Returns the basis and the fit time (s).
fn fit(
    frames: &[f32],
    dims: (usize, usize),
    block: usize,
    meta: &serde_json::Value,
    trainer: &Trainer,
    label: &str,
    pupils: PupilTransform,
) -> Result<(LearnedBasis, f64)> {
    let sh = shifts(block);
    let training = serde_json::json!({"frames": meta, "trainer": trainer, "shifts": sh});
    let t0 = Instant::now();
    let pb = progress_bar(0, label, "");
    let mut lb = train_basis(frames, dims, block, &sh, trainer, training, |i, n| {
        pb.set_length(n as u64);
        pb.set_position(i as u64);
    })?;
    pb.finish_and_clear();
    if pupils != PupilTransform::Frame {
        lb.metadata.pupils = Some(pupils.name().into());
    }
    Ok((lb, t0.elapsed().as_secs_f64()))
}

/// Options of `tetrad train-pca`.
#[derive(Args, Clone, Debug)]
pub struct TrainPcaArgs {
    #[command(flatten)]
    train: TrainArgs,
    /// Leading PCA components fitted by linfa (the basis is completed to N² atoms).
    #[arg(long, default_value_t = 12)]
    components: usize,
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

/// `tetrad train-pca`.
pub fn train_pca(args: &TrainPcaArgs) -> Result<()> {
    let classes: TileClasses = args
        .classes
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--classes: {e}"))?;
    let (a, components, unitary_iterations, sparsity, keep) = (
        &args.train,
        args.components,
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
    let (frames, dims, meta) = pool.install(|| frames_for(a))?;
    let trainer = Trainer::Tile {
        classes,
        components,
        unitary_iterations,
        sparsity,
    };
    let (mut lb, secs) =
        pool.install(|| fit(&frames, dims, a.block, &meta, &trainer, "fitting", a.pupils))?;
    lb.metadata.keep = keep;
    let tiles = frames.len() / (dims.0 * dims.1)
        * shifts(a.block).len()
        * (dims.0 / a.block)
        * (dims.1 / a.block);
    save(&lb, &a.out)?;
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
    let (frames, dims, meta) = pool.install(|| frames_for(a))?;
    let trainer = Trainer::Dict {
        atoms,
        sparsity,
        iterations,
        max_tiles,
    };
    let (lb, secs) = pool.install(|| {
        fit(
            &frames,
            dims,
            a.block,
            &meta,
            &trainer,
            "K-SVD iterations",
            a.pupils,
        )
    })?;
    save(&lb, &a.out)?;
    eprintln!(
        "dictionary of {atoms} atoms trained in {secs:.1} s → {}",
        a.out.display()
    );
    Ok(())
}

/// One evaluation data set.
struct Dataset {
    name: String,
    mag: u32,
    n_modes: usize,
    noisy: Array3<f32>,
    noiseless_slopes: ndarray::Array2<f64>,
    flux: Vec<f64>,
    geometry: tetrad_sim::SlopeGeometry,
    im: ndarray::Array2<f64>,
}

/// Training frames, their dims and metadata, and the same frames in Hadamard channels.
type TrainingSet = (Vec<f32>, (usize, usize), serde_json::Value, Vec<f32>);

/// One row of the comparison.
#[derive(serde::Serialize, serde::Deserialize)]
struct Row {
    basis: String,
    dataset: String,
    score: Score,
    ms_per_frame: f64,
}

/// Median ms per frame of `denoiser` over `frames` on the current thread pool (3 passes).
fn time_per_frame(denoiser: &Denoiser, frames: &Array3<f32>) -> Result<f64> {
    let mut t = Vec::new();
    for _ in 0..3 {
        for f in frames.outer_iter() {
            let t0 = Instant::now();
            denoiser.denoise(f)?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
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

/// `tetrad experiment compare-bases`.
pub fn compare_bases(a: &CompareBasesArgs) -> Result<()> {
    if a.eval_seed + 10 * a.eval_mags.len() as u64 >= EVAL_SEED_LIMIT {
        bail!("--eval-seed must leave the evaluation seeds below {EVAL_SEED_LIMIT}");
    }
    std::fs::create_dir_all(a.out.join("bases"))
        .with_context(|| format!("creating {}", a.out.display()))?;
    let pool = pool(a.threads)?;
    let base = load_config("vlt-paper", None)?;
    // 1. training (seeds ≥ 1000)
    let train = TrainArgs {
        preset: "vlt-paper".into(),
        mags: vec![12.0, 13.0, 14.0, 15.0, 16.0],
        frames: a.train_frames,
        stride: 10,
        discard: 100,
        block: 8,
        seed: EVAL_SEED_LIMIT,
        frames_from: None,
        pupils: PupilTransform::Frame,
        threads: a.threads,
        out: PathBuf::new(),
    };
    let runs = a.runs.clone().unwrap_or_else(|| a.out.join("runs"));
    let training = std::cell::OnceCell::new();
    let training_set = || -> Result<&TrainingSet> {
        if training.get().is_none() {
            let (frames, dims, meta) = pool.install(|| frames_for(&train))?;
            let mut had_frames = frames.clone();
            to_pupils(&mut had_frames, dims, PupilTransform::Hadamard)?;
            let _ = training.set((frames, dims, meta, had_frames));
        }
        Ok(training.get().expect("set above"))
    };
    // the train-pca / train-dict defaults: 12 linfa components, unitary sparsity 8
    let tile = |classes, unitary_iterations| Trainer::Tile {
        classes,
        components: 12,
        unitary_iterations,
        sparsity: 8,
    };
    let dict = Trainer::Dict {
        atoms: 256,
        sparsity: 4,
        iterations: 10,
        max_tiles: 10_000,
    };
    let (fr, had) = (PupilTransform::Frame, PupilTransform::Hadamard);
    let trainers: Vec<(&str, Trainer, PupilTransform)> = vec![
        ("pca-shared", tile(TileClasses::Shared, 0), fr),
        ("pca-quadrant", tile(TileClasses::Quadrant, 0), fr),
        ("pca-position", tile(TileClasses::Position, 0), fr),
        ("otl-shared", tile(TileClasses::Shared, 10), fr),
        ("dict-ksvd", dict, fr),
        ("hadamard pca-shared", tile(TileClasses::Shared, 0), had),
        ("hadamard pca-quarter", tile(TileClasses::Quarter, 0), had),
    ];
    let mut specs: Vec<(String, BasisSpec, PupilTransform)> = vec![
        ("bior1.5".into(), BasisKind::Bior15.into(), fr),
        ("bior4.4".into(), BasisKind::Bior44.into(), fr),
        ("dct".into(), BasisKind::Dct.into(), fr),
        ("hadamard bior1.5".into(), BasisKind::Bior15.into(), had),
        ("hadamard dct".into(), BasisKind::Dct.into(), had),
    ];
    for (name, trainer, pupils) in &trainers {
        let label = format!("training {name}");
        let path = a
            .out
            .join("bases")
            .join(format!("{}.npz", name.replace(' ', "-")));
        let key = serde_json::json!({
            "basis": name, "trainer": format!("{trainer:?}"), "pupils": format!("{pupils:?}"),
            "train_frames": a.train_frames, "mags": &train.mags, "seed": train.seed,
            "file": &path,
        });
        let cache = path.exists().then_some(runs.as_path());
        let secs: f64 = cached(cache, "compare-bases-training", &key, || {
            let (frames, dims, meta, had_frames) = training_set()?;
            let f = if *pupils == had { had_frames } else { frames };
            let (lb, secs) = pool.install(|| fit(f, *dims, 8, meta, trainer, &label, *pupils))?;
            save(&lb, &path)?;
            Ok(secs)
        })?;
        eprintln!("trained {name} in {secs:.1} s");
        let spec = match trainer {
            Trainer::Dict { .. } => BasisSpec::Dict(path),
            _ => BasisSpec::Tile(path),
        };
        specs.push((name.to_string(), spec, *pupils));
    }
    // 2. evaluation sets: OOPAO (independent simulator) and our loop (seeds < 1000)
    let mut sets = Vec::new();
    let reference = OopaoReference::load(&default_data_dir())?;
    for mag in [14u32, 16] {
        let s = reference.magnitude(mag)?;
        sets.push(Dataset {
            name: format!("OOPAO mag {mag}"),
            mag,
            n_modes: s.n_modes,
            noisy: s.noisy,
            noiseless_slopes: s.noiseless_slopes,
            flux: s.noiseless_valid_flux,
            geometry: reference.geometry.clone(),
            im: reference.im.clone(),
        });
    }
    for (i, &m) in a.eval_mags.iter().enumerate() {
        let steps = 100 + a.eval_frames * 5;
        let pb = progress_bar(steps as u64, &format!("loop frames, mag {m}"), "");
        let lf = pool.install(|| {
            record_loop_frames(
                &base,
                m,
                a.eval_seed + 10 * i as u64,
                a.eval_frames,
                5,
                100,
                |_| pb.inc(1),
            )
        })?;
        pb.finish_and_clear();
        let (slopes, flux) = lf.noiseless_slopes_and_flux()?;
        sets.push(Dataset {
            name: format!("loop mag {m}"),
            mag: m.round() as u32,
            n_modes: lf.n_modes,
            noisy: lf.noisy,
            noiseless_slopes: slopes,
            flux,
            geometry: lf.geometry,
            im: lf.im,
        });
    }
    // 3. scores and timings
    let one = super::common::pool(Some(1))?;
    let mut rows = Vec::new();
    let pb = progress_bar((specs.len() * sets.len()) as u64, "scoring", "");
    for (name, spec, pupils) in &specs {
        let cfg = DenoiseConfig {
            basis: spec.clone(),
            alpha: a.alpha,
            pupils: *pupils,
            ..DenoiseConfig::default()
        };
        let file_hash = match spec {
            BasisSpec::Tile(p) | BasisSpec::Dict(p) => std::fs::read(p)
                .map(|b| format!("{:016x}", tetrad_lab::fnv1a(&b)))
                .unwrap_or_default(),
            _ => String::new(),
        };
        let key = |what: &str| {
            serde_json::json!({
                "basis": name, "config": &cfg, "file_hash": &file_hash, "what": what,
                "eval_frames": a.eval_frames, "eval_seed": a.eval_seed, "eval_mags": &a.eval_mags,
            })
        };
        let denoiser = Denoiser::new(cfg.clone()).with_context(|| format!("basis {name}"))?;
        let timing_frames = sets[0].noisy.slice(ndarray::s![..20, .., ..]).to_owned();
        let ms: f64 = cached(Some(&runs), "compare-bases-timing", &key("timing"), || {
            one.install(|| time_per_frame(&denoiser, &timing_frames))
        })?;
        for d in &sets {
            let row: Row = cached(Some(&runs), "compare-bases-score", &key(&d.name), || {
                let set = FrameSet {
                    mag: d.mag,
                    n_modes: d.n_modes,
                    noisy: &d.noisy,
                    noiseless_slopes: &d.noiseless_slopes,
                    noiseless_valid_flux: &d.flux,
                };
                let score = pool
                    .install(|| score_frames(&set, &d.geometry, d.im.view(), &denoiser, &[a.alpha]))
                    .with_context(|| format!("basis {name} on {}", d.name))?
                    .remove(0);
                Ok(Row {
                    basis: name.clone(),
                    dataset: d.name.clone(),
                    score,
                    ms_per_frame: ms,
                })
            })?;
            rows.push(row);
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    // 4. table, JSON, plot
    let mut md = format!(
        "# compare-bases (α = {}, defaults otherwise)\n\nModal error ratio (lower is better) / \
         modal gain / mean flux change (denoised − noiseless, e- over the valid pixels). \
         ms per frame: median, 1 thread, 20 OOPAO mag-14 frames.\n\n| basis | ms/frame |",
        a.alpha
    );
    for d in &sets {
        md.push_str(&format!(" {} |", d.name));
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---|".repeat(sets.len()));
    md.push('\n');
    for (name, _, _) in &specs {
        let r: Vec<&Row> = rows.iter().filter(|r| &r.basis == name).collect();
        md.push_str(&format!("| {name} | {:.2} |", r[0].ms_per_frame));
        for x in &r {
            md.push_str(&format!(
                " {:.3} / {:.2} / {:+.0} |",
                x.score.modal_error_ratio, x.score.modal_gain, x.score.flux_change_mean
            ));
        }
        md.push('\n');
    }
    md.push_str("\nRatio relative to bior1.5 (negative = better):\n\n| basis |");
    for d in &sets {
        md.push_str(&format!(" {} |", d.name));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(sets.len()));
    md.push('\n');
    for (name, _, _) in &specs {
        md.push_str(&format!("| {name} |"));
        for d in &sets {
            let get = |b: &str| {
                rows.iter()
                    .find(|r| r.basis == b && r.dataset == d.name)
                    .map_or(f64::NAN, |r| r.score.modal_error_ratio)
            };
            md.push_str(&format!(
                " {:+.1} % |",
                100.0 * (get(name) / get("bior1.5") - 1.0)
            ));
        }
        md.push('\n');
    }
    md.push_str(
        "\nFloors of the modal error ratio on each frame set, whatever the basis: an output with \
         no modal signal (flat pupils) / the oracle per-mode Wiener shrinkage of the noisy slopes \
         (true per-mode signal and noise energies of these frames):\n\n|",
    );
    for d in &sets {
        md.push_str(&format!(" {} |", d.name));
    }
    md.push_str("\n|");
    md.push_str(&"---|".repeat(sets.len()));
    md.push_str("\n|");
    for d in &sets {
        match rows.iter().find(|r| r.dataset == d.name) {
            Some(r) => md.push_str(&format!(
                " {:.3} / {:.3} |",
                r.score.zero_signal_ratio, r.score.oracle_wiener_ratio
            )),
            None => md.push_str(" – |"),
        }
    }
    md.push('\n');
    print!("{md}");
    write_bytes_atomic(&a.out.join("compare-bases.md"), md.as_bytes())?;
    write_bytes_atomic(
        &a.out.join("compare-bases.json"),
        serde_json::to_string_pretty(&rows)?.as_bytes(),
    )?;
    let groups: Vec<String> = sets.iter().map(|d| d.name.clone()).collect();
    let series: Vec<(String, Vec<f64>)> = specs
        .iter()
        .map(|(name, _, _)| {
            (
                name.clone(),
                sets.iter()
                    .map(|d| {
                        rows.iter()
                            .find(|r| &r.basis == name && r.dataset == d.name)
                            .map_or(f64::NAN, |r| r.score.modal_error_ratio)
                    })
                    .collect(),
            )
        })
        .collect();
    tetrad_experiments::plot::bars(
        &a.out.join("compare-bases.png"),
        "Modal error ratio by basis (lower is better)",
        "modal error ratio",
        &groups,
        &series,
    )
    .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
