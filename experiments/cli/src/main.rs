//! `tetrad`: denoise PyWFS frames, benchmark the denoiser, score it on the OOPAO reference frames.
//!
//! This file holds the command-line parser and the dispatch; each command lives in its own
//! module under [`cmd`].

mod cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "tetrad",
    version = tetrad_experiments::provenance::LONG_VERSION,
    about = "Full-frame denoising of pyramid WFS frames"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Keep the loops' calibrations (modal basis, valid pixels, interaction matrix) in DIR and
    /// reuse them in every loop with the same calibration key, bit-identical; `off`: calibrate
    /// every loop. Default: none, except `sweep`, the figure experiments and `experiment
    /// control`, which use RUNS/calibration.
    #[arg(long, global = true, value_name = "DIR|off")]
    calibration_cache: Option<std::path::PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Denoise one frame [H, W] or a stack [N, H, W] (.npy float32, float64 or integer counts,
    /// or FITS; electrons).
    Denoise(cmd::denoise::Args),
    /// Benchmarks (print JSON on stdout).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Run the SCAO closed loop (noisy, or with the denoiser as frame processor).
    Simulate(Box<cmd::simulate::Args>),
    /// The built-in demonstration: short vlt-paper loops, noisy vs denoised, at a few
    /// magnitudes; prints a table and writes a PNG plot of SR vs magnitude.
    Quickstart(cmd::quickstart::Args),
    /// Train an orthonormal tile basis (PCA, optionally refined by unitary transform learning)
    /// from noiseless frames of the bundled loop (or --frames-from).
    TrainPca(cmd::learned::TrainPcaArgs),
    /// Train a K-SVD dictionary from noiseless frames of the bundled loop (or --frames-from).
    TrainDict(cmd::learned::TrainDictArgs),
    /// Tune the noisy and the denoised loop per magnitude on training seeds (≥ 1000): OMGI
    /// per-mode gains, controlled modes, normalisation, α; the α table and per-mode α_k of the
    /// fixed-gain denoised loop. Writes a TOML file for `simulate --tuned`.
    Tune(cmd::tune::Args),
    /// Run a grid of closed loops (resumable, --shard i/n), merge the results, or write a
    /// SLURM job array: `tetrad sweep GRID.toml --out DIR`, `tetrad sweep merge DIR`,
    /// `tetrad sweep slurm GRID.toml --out DIR [--submit]`.
    Sweep(cmd::sweep::Args),
    /// Experiments (Markdown report, JSON and PNG in --out): compare-noise, compare-bases,
    /// control, headroom, and the paper's figures on the sweep runner (`tetrad experiment list`; e.g.
    /// `tetrad experiment fig4 --scale quick --out DIR`).
    #[command(after_help = format!("Figure experiments (tetrad experiment NAME [--scale quick|paper] --out DIR [--runs DIR] [--jobs N]):\n{}", cmd::figure::list()))]
    Experiment {
        #[command(subcommand)]
        what: ExperimentCommand,
    },
    /// Score the denoiser on the bundled OOPAO frames (mag 14 and 16): modal error ratio, modal
    /// gain and flux change for several α.
    Evaluate(cmd::evaluate::Args),
}

#[derive(Subcommand)]
enum ExperimentCommand {
    /// Noise models (global σ, variance map with three pilots, GAT, blind fit) on the OOPAO
    /// frames (mag 14, 16) and on frames of our loop (RON 0.1, 1, 3 e-, an EMCCD).
    CompareNoise(cmd::compare_noise::Args),
    /// bior1.5, bior4.4, DCT, PCA variants, a learned unitary transform and a K-SVD dictionary
    /// (trained on our loop's frames) on the OOPAO frames and on our loop's frames.
    CompareBases(cmd::learned::CompareBasesArgs),
    /// Paired closed loops of noisy and denoised loops with fixed and tuned modal control,
    /// α tables and per-mode α (configurations A–J; K and L with --predictive), on evaluation seeds.
    Control(cmd::control::Args),
    /// The estimation limit of each mode at the operating points of the tuned noisy loop:
    /// Cramér–Rao and Bayesian bounds, every estimator's error and modal SNR on the same
    /// frames, SR ceilings under OMGI control.
    Headroom(cmd::headroom::Args),
    /// A figure experiment: NAME [--scale quick|paper] --out DIR [--runs DIR] [--jobs N]
    /// (`tetrad experiment list` lists them).
    #[command(external_subcommand)]
    Figure(Vec<String>),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Time the denoiser per frame.
    Denoise(Box<cmd::bench::Args>),
    /// Make pyramid frames of the paper's system scaled to any detector size (noiseless and
    /// noisy at each magnitude), for timing the denoiser at ELT frame sizes.
    Frames(cmd::bench::FramesArgs),
}

/// Runs the command; errors are printed on stderr with their causes, exit status 1.
fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes joined by ": ", leaving out a cause whose text already ends the
/// message (errors such as "FILE: CAUSE" that also report CAUSE as their source).
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.ends_with(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

/// Let every option that takes a value accept a negative number (`--alpha -1` reaches the
/// option's own check and its message, instead of clap's advice to write `-- -1`).
fn negative_numbers(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| {
        if a.get_action().takes_values() {
            a.allow_negative_numbers(true)
        } else {
            a
        }
    })
    .mut_subcommands(negative_numbers)
}

/// Parses the command line and runs the command.
fn run() -> Result<()> {
    use clap::{CommandFactory, FromArgMatches};
    let matches = negative_numbers(Cli::command()).get_matches();
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    cmd::common::choose_calibration_cache(cli.calibration_cache.as_deref());
    match cli.command {
        Command::Denoise(a) => cmd::denoise::run(&a),
        Command::Bench {
            what: BenchCommand::Denoise(a),
        } => cmd::bench::run(&a),
        Command::Bench {
            what: BenchCommand::Frames(a),
        } => cmd::bench::frames(&a),
        Command::Simulate(a) => cmd::simulate::run(&a),
        Command::Quickstart(a) => cmd::quickstart::run(&a),
        Command::TrainPca(a) => cmd::learned::train_pca(&a),
        Command::TrainDict(a) => cmd::learned::train_dict(&a),
        Command::Tune(a) => cmd::tune::run(&a),
        Command::Experiment { what } => match what {
            ExperimentCommand::CompareNoise(a) => cmd::compare_noise::run(&a),
            ExperimentCommand::CompareBases(a) => cmd::learned::compare_bases(&a),
            ExperimentCommand::Control(a) => cmd::control::run(&a),
            ExperimentCommand::Headroom(a) => cmd::headroom::run(&a),
            ExperimentCommand::Figure(a) => cmd::figure::run(&a),
        },
        Command::Evaluate(a) => cmd::evaluate::run(&a),
        Command::Sweep(a) => cmd::sweep::run(&a),
    }
}
