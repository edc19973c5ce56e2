//! The whole-frame KL basis: principal components of noiseless closed-loop frames over the
//! whole detector frame (the four pupils together, where the modal signal lives), applied as a
//! projection with per-component Wiener weights — the linear minimum mean-square-error (LMMSE)
//! estimate of the frame under the training frames' second-order statistics.
//!
//! ## Model
//! A frame `x` (e-, `D = rows·cols` pixels) with flux `f` is modelled as `x = f·(μ + a) + n`:
//! `μ` the mean of the training frames normalised to unit flux (each divided by its sum), `a`
//! zero-mean with covariance `Σₖ λₖ uₖuₖᵀ` (the leading `K` eigenpairs of the normalised frames'
//! covariance), `n` the detector noise with per-pixel variance `vₚ`. The estimate is
//!
//! `x̂ = f·(μ + Σₖ wₖ cₖ uₖ)`, `cₖ = uₖᵀ(x/f − μ)`, `wₖ = λₖ / (λₖ + α²·σₖ²/f²)`,
//!
//! with `σₖ² = Σₚ uₖₚ² vₚ` the noise variance of coefficient `k` (`σ²` for a global σ). With
//! white noise (a global σ) and α = 1 this is exactly the LMMSE estimate
//! `f μ + f²C (f²C + σ²I)⁻¹ (x − f μ)` for the rank-`K` prior `C`; with a per-pixel variance map
//! it is the diagonal (per-component) approximation of it. The part of the frame outside the
//! span of the `K` components is dropped (its prior variance is taken as zero). α scales the
//! noise in the weights (α = 1: LMMSE; larger: smoother).
//!
//! The flux `f` is the sum of the frame's pixels unless the caller knows it
//! ([`FrameKl::estimate`]). A frame whose flux is not positive is returned unchanged.
//!
//! ## File
//! The same `tetrad-basis` `.npz` format as the tile bases ([`super`]), with `kind = "framekl"`
//! in the metadata and the members `mean` (f32 `[D]`), `components` (f32 `[K, D]`, orthonormal
//! rows) and `eigenvalues` (f32 `[K]`, positive, descending). Named `kl:FILE.npz` in a config.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::npz::{self, NpyArray};
use super::{FORMAT, VERSION};
use crate::BasisError;

/// The metadata kind of a whole-frame KL file.
pub const FRAME_KL_KIND: &str = "framekl";

/// The JSON metadata of a whole-frame KL file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameKlMetadata {
    /// Always [`FORMAT`].
    pub format: String,
    /// File format version ([`VERSION`]).
    pub version: u32,
    /// Always [`FRAME_KL_KIND`].
    pub kind: String,
    /// Frame rows.
    pub frame_rows: usize,
    /// Frame columns.
    pub frame_cols: usize,
    /// Training configuration (preset, magnitudes, frames, seed, …), free form.
    pub training: serde_json::Value,
}

/// How the noise of a frame is given to [`FrameKl::estimate`].
#[derive(Clone, Copy, Debug)]
pub enum PixelNoise<'a> {
    /// One standard deviation (e-) for every pixel.
    Sigma(f32),
    /// The variance (e-²) of each pixel, row-major, the frame's length.
    Variance(&'a [f32]),
}

/// A whole-frame KL basis (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct FrameKl {
    /// Metadata.
    pub metadata: FrameKlMetadata,
    /// Mean of the unit-flux training frames, `[D]`.
    pub mean: Vec<f32>,
    /// Components, `[K][D]` row-major, orthonormal.
    pub components: Vec<f32>,
    /// Variance of the unit-flux training frames along each component, `[K]`, descending.
    pub eigenvalues: Vec<f32>,
}

impl FrameKl {
    /// Frame shape `(rows, cols)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.metadata.frame_rows, self.metadata.frame_cols)
    }

    /// Number of components `K`.
    pub fn len(&self) -> usize {
        self.eigenvalues.len()
    }

    /// True when there is no component (never for a loaded or fitted basis).
    pub fn is_empty(&self) -> bool {
        self.eigenvalues.is_empty()
    }

    /// Build from its parts, checked as a file is (shapes, finiteness, orthonormality to 1e-3,
    /// positive eigenvalues).
    pub fn from_parts(
        (rows, cols): (usize, usize),
        mean: Vec<f32>,
        components: Vec<f32>,
        eigenvalues: Vec<f32>,
        training: serde_json::Value,
    ) -> Result<Self, BasisError> {
        let kl = FrameKl {
            metadata: FrameKlMetadata {
                format: FORMAT.into(),
                version: VERSION,
                kind: FRAME_KL_KIND.into(),
                frame_rows: rows,
                frame_cols: cols,
                training,
            },
            mean,
            components,
            eigenvalues,
        };
        kl.check().map_err(BasisError::Training)?;
        Ok(kl)
    }

    /// Fit on noiseless frames (`[N][rows·cols]`, e-): each normalised to unit flux, their mean
    /// and the leading `components` eigenpairs of their covariance (faer, sequential: the same
    /// bits at any thread count; through the N×N Gram matrix when N < D). Components whose
    /// variance is below 1e-12 of the largest are not kept.
    pub fn fit(
        frames: &[f32],
        (rows, cols): (usize, usize),
        components: usize,
        training: serde_json::Value,
    ) -> Result<Self, BasisError> {
        let d = rows * cols;
        if d == 0 || frames.is_empty() || !frames.len().is_multiple_of(d) {
            return Err(BasisError::Training(format!(
                "{} training values do not make whole {rows}x{cols} frames",
                frames.len()
            )));
        }
        let n = frames.len() / d;
        if n < 2 {
            return Err(BasisError::Training(
                "a frame KL basis needs at least 2 training frames".into(),
            ));
        }
        if components == 0 {
            return Err(BasisError::Training("components must be ≥ 1".into()));
        }
        let mut x = vec![0.0f64; n * d];
        for (i, (f, row)) in frames.chunks(d).zip(x.chunks_mut(d)).enumerate() {
            if let Some(p) = f.iter().position(|v| !v.is_finite()) {
                return Err(BasisError::Training(format!(
                    "training frame {i}, pixel {p} is not finite"
                )));
            }
            let flux: f64 = f.iter().map(|&v| f64::from(v)).sum();
            if flux.is_nan() || flux <= 0.0 {
                return Err(BasisError::Training(format!(
                    "training frame {i} has no positive flux (sum {flux})"
                )));
            }
            for (o, &v) in row.iter_mut().zip(f) {
                *o = f64::from(v) / flux;
            }
        }
        let mut mean = vec![0.0f64; d];
        for row in x.chunks(d) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v;
            }
        }
        for m in &mut mean {
            *m /= n as f64;
        }
        for row in x.chunks_mut(d) {
            for (v, m) in row.iter_mut().zip(&mean) {
                *v -= m;
            }
        }
        // eigenpairs of C = YᵀY / n (Y: n × d, centred)
        let (values, vectors): (Vec<f64>, Vec<Vec<f64>>) = if n < d {
            let mut g = vec![0.0f64; n * n];
            for i in 0..n {
                for j in 0..=i {
                    let s: f64 = x[i * d..(i + 1) * d]
                        .iter()
                        .zip(&x[j * d..(j + 1) * d])
                        .map(|(a, b)| a * b)
                        .sum::<f64>()
                        / n as f64;
                    g[i * n + j] = s;
                    g[j * n + i] = s;
                }
            }
            let (vals, vecs) = super::train::symmetric_eigen(&g, n)?;
            // descending; u = Yᵀ v / √(n λ)
            (0..n)
                .rev()
                .map(|c| {
                    let lam = vals[c].max(0.0);
                    let mut u = vec![0.0f64; d];
                    for i in 0..n {
                        let vi = vecs[i * n + c];
                        for (o, y) in u.iter_mut().zip(&x[i * d..(i + 1) * d]) {
                            *o += vi * y;
                        }
                    }
                    let norm = u.iter().map(|v| v * v).sum::<f64>().sqrt();
                    if norm > 0.0 {
                        for v in &mut u {
                            *v /= norm;
                        }
                    }
                    (lam, u)
                })
                .unzip()
        } else {
            let mut c = vec![0.0f64; d * d];
            for row in x.chunks(d) {
                for i in 0..d {
                    let ri = row[i];
                    if ri == 0.0 {
                        continue;
                    }
                    for j in 0..=i {
                        c[i * d + j] += ri * row[j];
                    }
                }
            }
            for i in 0..d {
                for j in 0..=i {
                    let v = c[i * d + j] / n as f64;
                    c[i * d + j] = v;
                    c[j * d + i] = v;
                }
            }
            let (vals, vecs) = super::train::symmetric_eigen(&c, d)?;
            (0..d)
                .rev()
                .map(|k| (vals[k].max(0.0), (0..d).map(|p| vecs[p * d + k]).collect()))
                .unzip()
        };
        let top = values.first().copied().unwrap_or(0.0);
        let keep = values
            .iter()
            .take(components)
            .take_while(|&&l| top > 0.0 && l > 1e-12 * top)
            .count();
        if keep == 0 {
            return Err(BasisError::Training(
                "the training frames do not vary (every normalised frame is the mean)".into(),
            ));
        }
        Self::from_parts(
            (rows, cols),
            mean.iter().map(|&v| v as f32).collect(),
            vectors[..keep]
                .iter()
                .flat_map(|u| u.iter().map(|&v| v as f32))
                .collect(),
            values[..keep].iter().map(|&v| v as f32).collect(),
            training,
        )
    }

    /// The estimate of `frame` (row-major, the basis's shape) into `out` (same length), with
    /// the noise `noise`, the factor α on the noise in the weights, and the flux `flux` (the
    /// frame's sum when None). Returns the flux used. A flux that is not positive leaves the
    /// frame as it is.
    pub fn estimate(
        &self,
        frame: &[f32],
        noise: PixelNoise<'_>,
        alpha: f32,
        flux: Option<f64>,
        out: &mut [f32],
    ) -> Result<f64, BasisError> {
        let d = self.mean.len();
        let (rows, cols) = self.dims();
        if frame.len() != d || out.len() != d {
            return Err(BasisError::Mismatch(format!(
                "the frame KL basis is for {rows}x{cols} frames ({d} pixels); the frame has {} \
                 pixels",
                frame.len()
            )));
        }
        if let PixelNoise::Variance(v) = noise
            && v.len() != d
        {
            return Err(BasisError::Mismatch(format!(
                "variance map of {} pixels for a {rows}x{cols} frame KL basis",
                v.len()
            )));
        }
        let f = flux.unwrap_or_else(|| frame.iter().map(|&v| f64::from(v)).sum());
        if !(f > 0.0 && f.is_finite()) {
            out.copy_from_slice(frame);
            return Ok(f);
        }
        let inv = 1.0 / f;
        let a2 = f64::from(alpha) * f64::from(alpha);
        // out ← μ (unit flux), then + Σ wₖ cₖ uₖ, then × f
        for (o, &m) in out.iter_mut().zip(&self.mean) {
            *o = m;
        }
        for (u, &lam) in self.components.chunks(d).zip(&self.eigenvalues) {
            let mut c = 0.0f64;
            for ((&x, &m), &uk) in frame.iter().zip(&self.mean).zip(u) {
                c += f64::from(uk) * (f64::from(x) * inv - f64::from(m));
            }
            let noise_var = match noise {
                PixelNoise::Sigma(s) => f64::from(s) * f64::from(s),
                PixelNoise::Variance(v) => u
                    .iter()
                    .zip(v)
                    .map(|(&uk, &vp)| f64::from(uk) * f64::from(uk) * f64::from(vp.max(0.0)))
                    .sum(),
            } * inv
                * inv;
            let lam = f64::from(lam);
            let w = lam / (lam + a2 * noise_var);
            let wc = (w * c) as f32;
            for (o, &uk) in out.iter_mut().zip(u) {
                *o += wc * uk;
            }
        }
        let ff = f as f32;
        for o in out.iter_mut() {
            *o *= ff;
        }
        Ok(f)
    }

    /// Consistency of the parts.
    fn check(&self) -> Result<(), String> {
        let (rows, cols) = self.dims();
        let d = rows * cols;
        let k = self.eigenvalues.len();
        if d == 0 {
            return Err("frame of zero pixels".into());
        }
        if self.mean.len() != d {
            return Err(format!(
                "mean has {} values, expected {d} ({rows}x{cols})",
                self.mean.len()
            ));
        }
        if k == 0 || self.components.len() != k * d {
            return Err(format!(
                "components has {} values, expected {k} × {d} with at least one component",
                self.components.len()
            ));
        }
        if let Some(i) = self.mean.iter().position(|v| !v.is_finite()) {
            return Err(format!("mean value {i} is not finite"));
        }
        if let Some(i) = self.components.iter().position(|v| !v.is_finite()) {
            return Err(format!("components value {i} is not finite"));
        }
        if let Some(i) = self
            .eigenvalues
            .iter()
            .position(|&v| !(v.is_finite() && v > 0.0))
        {
            return Err(format!(
                "eigenvalue {i} is {} (must be positive and finite)",
                self.eigenvalues[i]
            ));
        }
        let e = row_orthonormality_error(&self.components, d);
        if e > 1e-3 {
            return Err(format!(
                "components are not orthonormal (max |UUᵀ − I| = {e:.2e})"
            ));
        }
        Ok(())
    }

    /// Serialise to `.npz` bytes.
    pub fn to_npz(&self) -> Vec<u8> {
        let d = self.mean.len();
        let k = self.eigenvalues.len();
        let mut m = BTreeMap::new();
        let meta = serde_json::to_vec_pretty(&self.metadata).unwrap_or_default();
        m.insert("metadata".to_string(), NpyArray::bytes(meta));
        m.insert("mean".into(), NpyArray::f32(vec![d], self.mean.clone()));
        m.insert(
            "components".into(),
            NpyArray::f32(vec![k, d], self.components.clone()),
        );
        m.insert(
            "eigenvalues".into(),
            NpyArray::f32(vec![k], self.eigenvalues.clone()),
        );
        npz::write_npz(&m)
    }

    /// Parse `.npz` bytes (`source` names the file in errors).
    pub fn from_npz(bytes: &[u8], source: &str) -> Result<Self, BasisError> {
        let bad = |why: String| super::file_error(source, why);
        let archive = super::Archive::open(bytes, source)?;
        let get = |name: &str| archive.get(name);
        let probe = archive.metadata()?;
        let kind = probe.get("kind").and_then(|k| k.as_str()).unwrap_or("?");
        if kind != FRAME_KL_KIND {
            return Err(BasisError::Mismatch(format!(
                "{source} holds a '{kind}' tile basis, not a whole-frame KL basis; use \
                 {}:{source}",
                if kind == "dict" { "dict" } else { "pca" }
            )));
        }
        let metadata: FrameKlMetadata =
            serde_json::from_value(probe).map_err(|e| bad(format!("metadata: {e}")))?;
        let d = metadata.frame_rows * metadata.frame_cols;
        let mean = get("mean")?;
        if mean.shape != [d] {
            return Err(bad(format!(
                "mean has shape {:?}, expected [{d}] for {}x{} frames",
                mean.shape, metadata.frame_rows, metadata.frame_cols
            )));
        }
        let comps = get("components")?;
        if comps.shape.len() != 2 || comps.shape[1] != d || comps.shape[0] == 0 {
            return Err(bad(format!(
                "components has shape {:?}, expected [K ≥ 1, {d}]",
                comps.shape
            )));
        }
        let k = comps.shape[0];
        let eig = get("eigenvalues")?;
        if eig.shape != [k] {
            return Err(bad(format!(
                "eigenvalues has shape {:?}, expected [{k}]",
                eig.shape
            )));
        }
        let kl = FrameKl {
            metadata,
            mean: mean.to_f32(),
            components: comps.to_f32(),
            eigenvalues: eig.to_f32(),
        };
        kl.check().map_err(bad)?;
        Ok(kl)
    }

    /// Load a file.
    pub fn load(path: &Path) -> Result<Self, BasisError> {
        let bytes = std::fs::read(path)
            .map_err(|e| BasisError::File(format!("{}: {e}", path.display())))?;
        Self::from_npz(&bytes, &path.display().to_string())
    }
}

/// `max |U Uᵀ − I|` of the rows (length `d`) of `u`.
fn row_orthonormality_error(u: &[f32], d: usize) -> f64 {
    let rows: Vec<&[f32]> = u.chunks(d).collect();
    let mut worst = 0f64;
    for (i, a) in rows.iter().enumerate() {
        for (j, b) in rows.iter().enumerate().take(i + 1) {
            let dot: f64 = a
                .iter()
                .zip(*b)
                .map(|(&x, &y)| f64::from(x) * f64::from(y))
                .sum();
            let e = if i == j { dot - 1.0 } else { dot };
            worst = worst.max(e.abs());
        }
    }
    worst
}
