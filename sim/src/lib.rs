//! # tetrad-sim
//!
//! The SCAO closed-loop simulator of tetrad, built up piece by piece: von Kármán frozen-flow
//! turbulence ([`atmosphere`]), and the pyramid WFS slope conventions ([`slopes`]) shared by the
//! loop and the denoiser scoring. The PyWFS optics, DM, control and science path come with the
//! closed-loop issue.
#![warn(missing_docs)]

pub mod atmosphere;
pub mod dm;
mod fft;
pub mod kl;
pub mod linalg;
pub mod pyramid;
pub mod scao;
pub mod slopes;

pub use slopes::{SlopeError, SlopeGeometry};
