//! The paper's figures as experiments on the sweep runner ([`crate::sweep`]): each is a grid
//! file under `experiments/grids/` (compiled in, so the binary runs anywhere) and a report
//! function that turns the merged results into Markdown, JSON and PNG plots. Adding a figure
//! means adding a grid, a report module and one entry of [`EXPERIMENTS`].
//!
//! `tetrad experiment NAME [--scale quick|paper] --out DIR [--runs RUNS] [--jobs N]` runs the
//! grid into `DIR` (resuming: finished runs are kept), merges it, takes the experiment's
//! [`Measurements`] ([`crate::measure`]: what it measures beside the grid's loops) and writes
//! the report. A report is a pure function of its [`ReportInput`]: it runs no loop and times
//! nothing, so its unit tests see exactly what a user's run would write from the same input.

use std::path::Path;

use anyhow::Result;

use crate::sweep::Merged;

mod common;
mod draw;
mod fig11_12;
mod fig13;
mod fig14;
mod fig3;
mod fig4;
mod fig5;
mod fig6_8;
mod fig9_10;
mod loop_mode;
mod modes;

/// Frame metrics of one processor at one magnitude: (magnitude, processor, (modal gain of the
/// denoised slopes, modal error ratio, modal gain of the noisy slopes)).
pub type FrameMetric = (f64, String, Option<(f64, f64, f64)>);

/// What an experiment measures beside the loops of its grid (by [`crate::measure`]), for its
/// report; empty for the experiments that measure nothing else.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Measurements {
    /// `loop-mode`: per processor, the median ms per frame of its filter at 1 and 2 threads on
    /// the shipped stack of loop frames (None where it could not be timed).
    pub filter_ms: Vec<(String, Option<(f64, f64)>)>,
    /// `loop-mode`: per magnitude and processor, the modal gain of the denoised slopes, the
    /// modal error ratio and the noisy slopes' modal gain on frames of the loop closed through
    /// the per-frame filter (None where they could not be scored).
    pub frame_metrics: Vec<FrameMetric>,
    /// `modes`: the paper's Table 2 (modes controlled at 1 kHz) at each magnitude.
    pub table2_modes: Vec<(f64, usize)>,
}

/// What a report gets.
pub struct ReportInput<'a> {
    /// The merged results of the experiment's grid.
    pub merged: &'a Merged,
    /// The output folder (the report writes `NAME.md`, `NAME.json` and PNGs here).
    pub out: &'a Path,
    /// The run folder (per-run JSON with the per-step residual; PSF images).
    pub runs: &'a Path,
    /// `quick` or `paper`.
    pub scale: &'a str,
    /// What the experiment measured beside its grid.
    pub measured: &'a Measurements,
}

/// One experiment: a grid and its report.
pub struct Experiment {
    /// Name (`tetrad experiment NAME`).
    pub name: &'static str,
    /// One line on what it shows.
    pub about: &'static str,
    /// The grid file's text.
    pub grid: &'static str,
    /// The report: writes its files into `input.out` and returns the Markdown.
    pub report: fn(&ReportInput) -> Result<String>,
}

/// Every figure experiment, in the paper's order.
pub const EXPERIMENTS: &[Experiment] = &[
    Experiment {
        name: "fig3",
        about: "Fig. 3: the noisy loop's SR vs magnitude at 250, 500 and 1000 Hz; residual RMS vs iteration at 1 kHz",
        grid: fig3::GRID,
        report: fig3::report,
    },
    Experiment {
        name: "fig4",
        about: "Fig. 4: noisy vs denoised (α 1.75) SR vs magnitude and the paired ΔSR",
        grid: fig4::GRID,
        report: fig4::report,
    },
    Experiment {
        name: "fig5",
        about: "Fig. 5: the best α vs magnitude (denoised loops on an α axis)",
        grid: fig5::GRID,
        report: fig5::report,
    },
    Experiment {
        name: "fig6-8",
        about: "Figs. 6–8: residual variance per KL mode at mag 14.5 (turbulence, noisy, denoised), the ratio per mode vs α, the per-mode best α",
        grid: fig6_8::GRID,
        report: fig6_8::report,
    },
    Experiment {
        name: "fig9-10",
        about: "Figs. 9–10: long-exposure K-band PSFs at mag 14.5, noisy vs denoised: images, radial profiles, FWHM, contrast",
        grid: fig9_10::GRID,
        report: fig9_10::report,
    },
    Experiment {
        name: "fig11-12",
        about: "Figs. 11–12: RON 0.1 / 1 / 3 e- × magnitude × α: SR per RON and maps of ΔSR and SR_den/SR_noisy",
        grid: fig11_12::GRID,
        report: fig11_12::report,
    },
    Experiment {
        name: "fig13",
        about: "Fig. 13: seeing median / JQ1 / JQ4 × magnitude, noisy vs denoised",
        grid: fig13::GRID,
        report: fig13::report,
    },
    Experiment {
        name: "fig14",
        about: "Fig. 14: modulation 1–4 λ/D under JQ1 with 30 modes, noisy vs denoised at the best α",
        grid: fig14::GRID,
        report: fig14::report,
    },
    Experiment {
        name: "modes",
        about: "§4.7: the number of controlled KL modes, noisy vs denoised, at a few magnitudes",
        grid: modes::GRID,
        report: modes::report,
    },
    Experiment {
        name: "loop-mode",
        about: "The per-frame filter vs its loop modes (reused matches, one translation per frame, running σ̂) and spatio-temporal groups: paired SR, modal gain, ms per frame",
        grid: loop_mode::GRID,
        report: loop_mode::report,
    },
];

/// The experiment called `name`.
pub fn find(name: &str) -> Option<&'static Experiment> {
    EXPERIMENTS.iter().find(|e| e.name == name)
}

#[cfg(test)]
mod tests;
