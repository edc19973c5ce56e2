//! The telescope pupil and the source photometry.

use serde::{Deserialize, Serialize};

/// Telescope: circular pupil sampled on a square grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelescopeConfig {
    /// Diameter (m).
    pub diameter: f64,
    /// Central obstruction (fraction of the diameter).
    pub obstruction: f64,
    /// Pixels across the pupil.
    pub resolution: usize,
    /// Loop rate (Hz): one WFS frame per loop step.
    pub frequency: f64,
}

impl TelescopeConfig {
    /// Pupil pixel size (m).
    pub fn pixel(&self) -> f64 {
        self.diameter / self.resolution as f64
    }

    /// Pupil transmission (0/1), row-major `resolution²`: pixel centres within the annulus.
    pub fn pupil(&self) -> Vec<f64> {
        let n = self.resolution;
        let c = (n as f64 - 1.0) / 2.0;
        let r_out = n as f64 / 2.0;
        let r_in = self.obstruction * r_out;
        (0..n * n)
            .map(|k| {
                let (i, j) = ((k / n) as f64 - c, (k % n) as f64 - c);
                let r = (i * i + j * j).sqrt();
                if r <= r_out && r >= r_in { 1.0 } else { 0.0 }
            })
            .collect()
    }

    /// Collecting area (m²) from the sampled pupil.
    pub fn area(&self) -> f64 {
        self.pupil().iter().sum::<f64>() * self.pixel().powi(2)
    }
}

/// Source photometry: photons on the WFS per frame from the magnitude.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Photometry {
    /// WFS band centre (m).
    pub wavelength: f64,
    /// Photons s⁻¹ m⁻² for a magnitude-0 star in the band (above the atmosphere).
    pub zero_point: f64,
    /// Total throughput to the WFS detector (optics × QE).
    pub throughput: f64,
}

impl Photometry {
    /// Photons per frame on the whole WFS detector.
    pub fn photons_per_frame(&self, magnitude: f64, tel: &TelescopeConfig) -> f64 {
        self.zero_point * 10f64.powf(-0.4 * magnitude) * tel.area() * self.throughput
            / tel.frequency
    }
}
