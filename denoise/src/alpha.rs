//! α schemes: which threshold factors the filter runs a frame at (the third plug point of the
//! filter, beside the basis and the noise model).
//!
//! - [`GlobalAlpha`] — one α for every frame (the paper; the `alpha` key). Bit-identical to the
//!   filter without a scheme.
//! - [`AlphaTable`] — α as a function of the **measured flux** of the frame (the sum of its pixels,
//!   e-; it follows the star and the seeing without being told a magnitude) or of the
//!   **magnitude** the caller states ([`FrameContext::magnitude`]); linear interpolation between
//!   the points, clamped at the ends.
//! - [`PerModeAlpha`] — α_k for each controlled mode k of a modal measurement (α_k = 0: the noisy
//!   frame). The filter runs once per frame at the distinct non-zero α_k (one block matching, one
//!   noise estimate, one forward transform: [`crate::Denoiser::denoise_at_alphas`]); the caller
//!   computes slopes for each estimate and takes mode k from the estimate at α_k
//!   ([`AlphaScheme::mode_alphas`]). The denoiser knows no slopes: that part lives with the loop.
//!
//! In a config file (`[alpha_scheme]` table of the filter config):
//!
//! ```toml
//! [alpha_scheme]
//! kind = "table"
//! by = "flux"                                   # or "magnitude"
//! points = [[150.0, 2.5], [400.0, 1.75], [900.0, 1.0]]
//! ```
//!
//! ```toml
//! [alpha_scheme]
//! kind = "per_mode"
//! alphas = [0.0, 0.0, 1.75, 1.75, 2.5]          # one per controlled mode
//! ```
//!
//! ```
//! use tetrad_denoise::{AlphaSchemeConfig, FrameContext};
//! let s = AlphaSchemeConfig::from_toml_str(
//!     "kind = \"table\"\nby = \"flux\"\npoints = [[100.0, 2.0], [300.0, 1.0]]",
//! ).unwrap().build(1.75);
//! let ctx = FrameContext { flux: 200.0, magnitude: None };
//! assert_eq!(s.frame_alphas(&ctx), vec![1.5]);
//! ```

use std::fmt::Debug;

use serde::{Deserialize, Serialize};

use crate::DenoiseError;

/// What an α scheme may look at for one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameContext {
    /// Measured flux of the frame: the sum of its pixels (e-, bad pixels replaced).
    pub flux: f64,
    /// Guide-star magnitude, when the caller knows it (a simulation, an observation log).
    pub magnitude: Option<f64>,
}

/// The α values a frame is filtered at.
pub trait AlphaScheme: Send + Sync + Debug {
    /// Short name for results.
    fn name(&self) -> String;
    /// The distinct α values (> 0, ascending) at which the filter must produce estimates of this
    /// frame. A scheme whose only α is 0 returns an empty list (the noisy frame is used).
    fn frame_alphas(&self, ctx: &FrameContext) -> Vec<f64>;
    /// Per-mode α_k of a modal scheme (None for frame schemes).
    fn mode_alphas(&self) -> Option<&[f64]> {
        None
    }
    /// Whether the scheme needs [`FrameContext::magnitude`].
    fn needs_magnitude(&self) -> bool {
        false
    }
    /// Whether the scheme reads [`FrameContext::flux`] (the filter then sums the frame).
    fn needs_flux(&self) -> bool {
        false
    }
    /// The one α of a frame filtered to a single estimate (the per-frame filter, the loop
    /// mode, the C handle), when the scheme can tell it from `ctx`; None: the caller's `alpha`
    /// key (a per-mode scheme, or a table by magnitude without a magnitude).
    fn single_alpha(&self, ctx: &FrameContext) -> Option<f64> {
        let _ = ctx;
        None
    }
}

/// One α for every frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalAlpha(pub f64);

impl AlphaScheme for GlobalAlpha {
    fn name(&self) -> String {
        format!("global(alpha={})", self.0)
    }
    fn frame_alphas(&self, _ctx: &FrameContext) -> Vec<f64> {
        // α = 0 with a global scheme is the filter at a zero threshold (not the noisy frame):
        // the historic behaviour of the `alpha` key
        vec![self.0]
    }
    fn single_alpha(&self, _ctx: &FrameContext) -> Option<f64> {
        Some(self.0)
    }
}

/// The variable an [`AlphaTable`] is indexed by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableAxis {
    /// The frame's measured flux (sum of the pixels, e-).
    Flux,
    /// The guide-star magnitude given by the caller.
    Magnitude,
}

/// α by linear interpolation in a table, clamped at its ends.
#[derive(Clone, Debug, PartialEq)]
pub struct AlphaTable {
    /// What the table is indexed by.
    pub by: TableAxis,
    /// (x, α) points, x strictly increasing.
    pub points: Vec<[f64; 2]>,
}

impl AlphaTable {
    /// α at `x` (linear interpolation, clamped).
    pub fn alpha_at(&self, x: f64) -> f64 {
        let p = &self.points;
        if p.is_empty() {
            return 0.0;
        }
        if x.is_nan() || x <= p[0][0] {
            // also NaN: the first point
            return p[0][1];
        }
        let last = p[p.len() - 1];
        if x >= last[0] {
            return last[1];
        }
        let i = p.partition_point(|q| q[0] <= x);
        let (a, b) = (p[i - 1], p[i]);
        a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])
    }
}

impl AlphaScheme for AlphaTable {
    fn name(&self) -> String {
        match self.by {
            TableAxis::Flux => "table(flux)".into(),
            TableAxis::Magnitude => "table(magnitude)".into(),
        }
    }
    fn frame_alphas(&self, ctx: &FrameContext) -> Vec<f64> {
        let x = match self.by {
            TableAxis::Flux => ctx.flux,
            TableAxis::Magnitude => ctx.magnitude.unwrap_or(f64::NAN),
        };
        vec![self.alpha_at(x)]
    }
    fn needs_magnitude(&self) -> bool {
        self.by == TableAxis::Magnitude
    }
    fn needs_flux(&self) -> bool {
        self.by == TableAxis::Flux
    }
    fn single_alpha(&self, ctx: &FrameContext) -> Option<f64> {
        match (self.by, ctx.magnitude) {
            (TableAxis::Flux, _) => Some(self.alpha_at(ctx.flux)),
            (TableAxis::Magnitude, Some(m)) => Some(self.alpha_at(m)),
            (TableAxis::Magnitude, None) => None,
        }
    }
}

/// α_k per controlled mode (α_k = 0: the noisy frame).
#[derive(Clone, Debug, PartialEq)]
pub struct PerModeAlpha {
    /// α_k, one per mode.
    pub alphas: Vec<f64>,
}

impl AlphaScheme for PerModeAlpha {
    fn name(&self) -> String {
        "per-mode".into()
    }
    fn frame_alphas(&self, _ctx: &FrameContext) -> Vec<f64> {
        distinct_positive(&self.alphas)
    }
    fn mode_alphas(&self) -> Option<&[f64]> {
        Some(&self.alphas)
    }
}

/// The distinct values > 0 of `v`, ascending.
pub fn distinct_positive(v: &[f64]) -> Vec<f64> {
    let mut out: Vec<f64> = v.iter().copied().filter(|a| *a > 0.0).collect();
    out.sort_by(f64::total_cmp);
    out.dedup();
    out
}

/// The α scheme of a filter config (`[alpha_scheme]`, `kind` = `global`, `table`, `per_mode`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum AlphaSchemeConfig {
    /// The config's `alpha` for every frame (default).
    #[default]
    Global,
    /// α(flux) or α(magnitude), linear, clamped.
    Table {
        /// `flux` (sum of the frame's pixels, e-) or `magnitude`.
        by: TableAxis,
        /// `[[x, alpha], …]`, x strictly increasing, α finite and ≥ 0.
        points: Vec<[f64; 2]>,
    },
    /// α_k per controlled mode.
    PerMode {
        /// One α per mode, finite and ≥ 0 (0: the noisy frame for that mode).
        alphas: Vec<f64>,
    },
}

impl AlphaSchemeConfig {
    /// Parse a TOML document holding the scheme's keys (`kind`, …) at the top level.
    pub fn from_toml_str(text: &str) -> Result<Self, DenoiseError> {
        let s: AlphaSchemeConfig =
            toml::from_str(text).map_err(|e| DenoiseError::Config(format!("alpha scheme: {e}")))?;
        s.validate()?;
        Ok(s)
    }

    /// Check the values; the error names the key, the index and the value.
    pub fn validate(&self) -> Result<(), DenoiseError> {
        let bad = |key: String, reason: String| Err(DenoiseError::Parameter { key, reason });
        match self {
            AlphaSchemeConfig::Global => Ok(()),
            AlphaSchemeConfig::Table { points, .. } => {
                if points.is_empty() {
                    return bad(
                        "alpha_scheme.points".into(),
                        "needs at least one [x, alpha] point".into(),
                    );
                }
                for (i, p) in points.iter().enumerate() {
                    if !p[0].is_finite() {
                        return bad(
                            format!("alpha_scheme.points[{i}]"),
                            format!("x must be finite, got {}", p[0]),
                        );
                    }
                    if !(p[1].is_finite() && p[1] >= 0.0) {
                        return bad(
                            format!("alpha_scheme.points[{i}]"),
                            format!("alpha must be finite and ≥ 0, got {}", p[1]),
                        );
                    }
                    if i > 0 && p[0] <= points[i - 1][0] {
                        return bad(
                            format!("alpha_scheme.points[{i}]"),
                            format!(
                                "x must increase strictly, got {} after {}",
                                p[0],
                                points[i - 1][0]
                            ),
                        );
                    }
                }
                Ok(())
            }
            AlphaSchemeConfig::PerMode { alphas } => {
                if alphas.is_empty() {
                    return bad(
                        "alpha_scheme.alphas".into(),
                        "needs one alpha per controlled mode (empty list)".into(),
                    );
                }
                for (i, a) in alphas.iter().enumerate() {
                    if !(a.is_finite() && *a >= 0.0) {
                        return bad(
                            format!("alpha_scheme.alphas[{i}]"),
                            format!("must be finite and ≥ 0, got {a}"),
                        );
                    }
                }
                Ok(())
            }
        }
    }

    /// The scheme, with `alpha` the config's global α.
    pub fn build(&self, alpha: f64) -> Box<dyn AlphaScheme> {
        match self {
            AlphaSchemeConfig::Global => Box::new(GlobalAlpha(alpha)),
            AlphaSchemeConfig::Table { by, points } => Box::new(AlphaTable {
                by: *by,
                points: points.clone(),
            }),
            AlphaSchemeConfig::PerMode { alphas } => Box::new(PerModeAlpha {
                alphas: alphas.clone(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_interpolates_and_clamps() {
        let t = AlphaTable {
            by: TableAxis::Flux,
            points: vec![[100.0, 3.0], [200.0, 2.0], [400.0, 1.0]],
        };
        assert_eq!(t.alpha_at(50.0), 3.0);
        assert_eq!(t.alpha_at(100.0), 3.0);
        assert_eq!(t.alpha_at(150.0), 2.5);
        assert_eq!(t.alpha_at(300.0), 1.5);
        assert_eq!(t.alpha_at(1e9), 1.0);
        assert_eq!(t.alpha_at(f64::NAN), 3.0);
        let one = AlphaTable {
            by: TableAxis::Magnitude,
            points: vec![[15.0, 1.2]],
        };
        assert_eq!(one.alpha_at(3.0), 1.2);
        assert_eq!(one.alpha_at(30.0), 1.2);
    }

    #[test]
    fn per_mode_alphas_are_distinct_positive_sorted() {
        let s = PerModeAlpha {
            alphas: vec![0.0, 2.5, 1.0, 2.5, 0.0, 1.0],
        };
        assert_eq!(s.frame_alphas(&FrameContext::default()), vec![1.0, 2.5]);
        assert_eq!(s.mode_alphas().unwrap().len(), 6);
    }

    #[test]
    fn bad_schemes_name_key_index_and_value() {
        let cases = [
            (
                "kind = \"table\"\nby = \"flux\"\npoints = []",
                "alpha_scheme.points",
            ),
            (
                "kind = \"table\"\nby = \"flux\"\npoints = [[1.0, 1.0], [1.0, 2.0]]",
                "alpha_scheme.points[1]",
            ),
            (
                "kind = \"table\"\nby = \"flux\"\npoints = [[1.0, -1.0]]",
                "alpha_scheme.points[0]",
            ),
            (
                "kind = \"per_mode\"\nalphas = [1.0, nan]",
                "alpha_scheme.alphas[1]",
            ),
            ("kind = \"per_mode\"\nalphas = [1.0, -2.0]", "-2"),
            ("kind = \"per_mode\"\nalpha = [1.0]", "alpha"),
            ("kind = \"tabel\"", "tabel"),
            (
                "kind = \"table\"\nby = \"seeing\"\npoints = [[1.0, 1.0]]",
                "seeing",
            ),
        ];
        for (text, needle) in cases {
            let e = AlphaSchemeConfig::from_toml_str(text)
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{text:?}: {e}");
        }
    }
}
