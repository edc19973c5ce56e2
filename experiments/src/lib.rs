//! # tetrad-experiments
//!
//! The `tetrad` command line and the pieces it is made of: `.npy` input/output ([`npy`], now
//! [`tetrad_io::npy`], re-exported; FITS and the choice by extension are in [`tetrad_io`]), the
//! OOPAO reference frames and the modal scores of a denoiser ([`reference`](mod@reference)).
#![warn(missing_docs)]

pub mod cache;
pub mod compare_noise;
pub mod control;
pub mod control_experiment;
pub mod figures;
pub mod learned;
pub mod loop_run;
pub use tetrad_io::npy;
pub mod plot;
pub mod reference;
pub mod run;
pub mod sweep;
