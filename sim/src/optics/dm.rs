//! Deformable mirror: Gaussian influence functions with mechanical coupling on a Fried grid.

use serde::{Deserialize, Serialize};

use super::telescope::TelescopeConfig;

/// DM parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DmConfig {
    /// Actuators across the grid (Fried geometry: the outer actuators sit on the pupil edge).
    pub actuators: usize,
    /// Mechanical coupling: an influence function's value at one pitch from its actuator.
    pub coupling: f64,
    /// Actuators within this distance (in pitches) beyond the pupil's outer radius, and inside
    /// its central obstruction's, are controlled.
    pub valid_margin_pitch: f64,
}

/// A DM sampled on the pupil grid: OPD = Σ_k c_k·IF_k (m of OPD per unit command).
#[derive(Clone, Debug)]
pub struct Dm {
    /// Controlled actuators (row-major indices into the `actuators²` grid).
    pub valid: Vec<usize>,
    res: usize,
    /// Pupil pixels (indices into `res²`).
    pupil_px: Vec<usize>,
    /// Influence functions at the pupil pixels, pixel-major: `[pixel][actuator]`.
    ifs: Vec<f64>,
}

impl Dm {
    /// Build the influence functions on the telescope's pupil grid.
    pub fn new(cfg: &DmConfig, tel: &TelescopeConfig) -> Self {
        let n = cfg.actuators.max(2);
        let pitch = tel.diameter / (n - 1) as f64;
        let c = (n - 1) as f64 / 2.0;
        // within the margin of the pupil's annulus: outside the outer edge, and (with a
        // central obstruction) inside the inner one, an actuator does not reach the light
        let r_in = tel.obstruction * tel.diameter / 2.0 - cfg.valid_margin_pitch * pitch;
        let valid: Vec<usize> = (0..n * n)
            .filter(|&k| {
                let (i, j) = ((k / n) as f64 - c, (k % n) as f64 - c);
                let r = (i * i + j * j).sqrt() * pitch;
                r <= tel.diameter / 2.0 + cfg.valid_margin_pitch * pitch && r >= r_in
            })
            .collect();
        let res = tel.resolution;
        let pupil = tel.pupil();
        let pupil_px: Vec<usize> = (0..res * res).filter(|&p| pupil[p] > 0.0).collect();
        let px = tel.pixel();
        let pc = (res as f64 - 1.0) / 2.0;
        let ln_c = cfg.coupling.ln();
        let mut ifs = Vec::with_capacity(pupil_px.len() * valid.len());
        for &p in &pupil_px {
            let (y, x) = (((p / res) as f64 - pc) * px, ((p % res) as f64 - pc) * px);
            for &a in &valid {
                let (ay, ax) = (((a / n) as f64 - c) * pitch, ((a % n) as f64 - c) * pitch);
                let r2 = ((y - ay).powi(2) + (x - ax).powi(2)) / (pitch * pitch);
                ifs.push((ln_c * r2).exp());
            }
        }
        Dm {
            valid,
            res,
            pupil_px,
            ifs,
        }
    }

    /// Controlled actuators.
    pub fn n_actuators(&self) -> usize {
        self.valid.len()
    }

    /// Length of an OPD on the pupil grid (`resolution²`), the `out` of [`Dm::opd_into`].
    pub fn opd_len(&self) -> usize {
        self.res * self.res
    }

    /// Pupil pixels.
    pub fn pupil_pixels(&self) -> &[usize] {
        &self.pupil_px
    }

    /// Influence functions, `[pupil pixel][actuator]`.
    pub fn influence(&self) -> &[f64] {
        &self.ifs
    }

    /// OPD (m) on the `res²` grid for actuator commands `cmd`.
    pub fn opd_into(&self, cmd: &[f64], out: &mut [f64]) {
        out[..self.res * self.res].fill(0.0);
        let na = self.valid.len();
        for (row, &p) in self.ifs.chunks_exact(na).zip(&self.pupil_px) {
            // eight independent partial sums (vectorised), added in a fixed order
            let mut acc = [0.0f64; 8];
            let (head, tail) = row.split_at(na - na % 8);
            for (r8, c8) in head.chunks_exact(8).zip(cmd.chunks_exact(8)) {
                for l in 0..8 {
                    acc[l] += r8[l] * c8[l];
                }
            }
            let mut s = acc.iter().sum::<f64>();
            for (a, c) in tail.iter().zip(&cmd[na - na % 8..]) {
                s += a * c;
            }
            out[p] = s;
        }
    }
}
