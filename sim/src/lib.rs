//! # tetrad-sim
//!
//! The SCAO closed-loop simulator of tetrad. For now it holds the pyramid WFS slope conventions
//! ([`slopes`]) shared by the loop and the denoiser scoring; the loop itself (atmosphere, PyWFS
//! optics, DM, control, science path) comes with its own issue.
#![warn(missing_docs)]

pub mod slopes;

pub use slopes::{SlopeError, SlopeGeometry};
