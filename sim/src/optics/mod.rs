//! The optics of the loop: what the light goes through before the detector.
//!
//! - [`telescope`]: the pupil and the source photometry (photons per frame from the magnitude);
//! - [`atmosphere`]: von Kármán phase screens, frozen-flow layers, the theoretical structure
//!   function;
//! - [`pyramid`]: the modulated pyramid WFS (FFT optics);
//! - [`dm`]: a Gaussian-influence DM on a Fried grid; [`kl`]: its Karhunen–Loève modes.

pub mod atmosphere;
pub mod dm;
pub(crate) mod fft;
pub mod kl;
pub mod pyramid;
pub mod telescope;
