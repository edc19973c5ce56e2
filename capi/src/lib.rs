//! # tetrad-capi
//!
//! C ABI of the denoiser (work in progress).
#![warn(missing_docs)]
