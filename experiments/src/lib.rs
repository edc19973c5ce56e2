//! # tetrad-experiments
//!
//! The studies of tetrad, on the lab's machinery ([`tetrad_lab`]): the loop cases and their
//! frame processors ([`loop_run`], [`run`], [`control`]), tuning, the OOPAO reference frames
//! and the modal scores of a denoiser ([`reference`](mod@reference)), learned bases from the
//! loop ([`learned`]), the studies ([`control_experiment`], [`compare_bases`],
//! [`compare_noise`]), sweeps of closed loops ([`sweep`]) and the paper's figures as
//! experiments ([`figures`], with what they measure beside their loops in [`measure`]).
//! The command line (`tetrad`) is the `tetrad-cli` crate; `.npy` input/output is
//! [`tetrad_io::npy`], re-exported as [`npy`].
#![warn(missing_docs)]

pub mod cache;
pub mod compare_bases;
pub mod compare_noise;
pub mod control;
pub mod control_experiment;
pub mod figures;
pub mod headroom;
pub mod learned;
pub mod loop_run;
pub mod measure;
pub use tetrad_io::npy;
pub mod plot;
pub mod predictive;
pub mod progress;
pub mod provenance;
pub mod reference;
pub mod run;
pub mod simulate;
pub mod sweep;
