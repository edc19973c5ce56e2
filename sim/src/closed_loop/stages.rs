//! The stages of one loop step, each a method of the calibrated [`System`]: the residual, the
//! detector frame, the measurement (frame processor, slopes, reconstructor) and the DM commands.
//! [`super::LoopState::step`] runs them in order.

use rand_distr::Normal;
use rand_pcg::Pcg64Mcg;

use crate::System;
use crate::detector::Defect;
use crate::error::SimError;
use crate::optics::atmosphere::Atmosphere;
use crate::processor::{FrameProcessor, Processed, ProcessorError};
use crate::slopes::SlopeNorm;

impl System {
    /// Stage 1: the atmosphere at step `step`, the DM shape of the applied commands, and the
    /// residual `atmosphere − DM` (buffers: atmosphere, DM, residual OPD). A boiling `atm` must
    /// have been advanced to `step` ([`Atmosphere::advance`]).
    pub fn residual_into(
        &self,
        atm: &Atmosphere,
        step: usize,
        applied: &[f64],
        (atm_opd, dm_opd, residual): (&mut [f64], &mut [f64], &mut [f64]),
    ) {
        let tel = &self.config.telescope;
        let res = tel.resolution;
        let t = step as f64 / tel.frequency;
        atm.opd_into(t, res, atm_opd);
        self.dm.opd_into(applied, dm_opd);
        for p in 0..res * res {
            residual[p] = atm_opd[p] - dm_opd[p];
        }
    }

    /// Stage 2: the WFS frame of a residual — the noiseless expectation (e-) and the frame the
    /// detector reads (photon and read noise and the detector effects of the config).
    pub fn read_frame(
        &self,
        residual: &[f64],
        photons: f64,
        defects: &[Defect],
        rng: &mut Pcg64Mcg,
        ron: &Normal<f64>,
    ) -> (Vec<f64>, ndarray::Array2<f32>) {
        let d = self.pyramid.detector_size();
        let expected = self.pyramid.frame(residual, photons);
        let mut frame = ndarray::Array2::<f32>::zeros((d, d));
        for ((f, &e), &defect) in frame.iter_mut().zip(&expected).zip(defects) {
            let v = crate::detector::read_pixel(&self.config.detector, e, defect, rng, ron);
            *f = v as f32;
        }
        (expected, frame)
    }

    /// Stage 3: frame processor → slopes (with the loop's normalisation) → modal measurement.
    /// With a processor that returns several estimates ([`crate::ModalFrames`]) each estimate is
    /// reconstructed and mode k is taken from its own estimate.
    pub(crate) fn measure(
        &self,
        processor: &mut dyn FrameProcessor,
        frame: &mut ndarray::Array2<f32>,
        norm: &mut SlopeNorm,
        step: usize,
    ) -> Result<Vec<f64>, SimError> {
        let processed =
            processor
                .process(frame.view_mut())
                .map_err(|source| SimError::Processor {
                    name: processor.name(),
                    step,
                    source,
                })?;
        let divisor = norm.update(&self.geometry, frame.view());
        let reconstruct = |f: ndarray::ArrayView2<'_, f32>| -> Result<Vec<f64>, SimError> {
            if let Some(wls) = &self.pixel_wls {
                let pixels: Vec<f32> = f.iter().copied().collect();
                return Ok(wls.estimate(&pixels).0);
            }
            let s = match divisor {
                None => self.geometry.slopes(f)?,
                Some(n) => self.geometry.slopes_with_norm(f, n)?,
            };
            Ok(self.reconstructor.solve(&s))
        };
        let mf = match processed {
            Processed::InPlace => return reconstruct(frame.view()),
            Processed::Modal(mf) => mf,
        };
        if mf.mode_source.len() != self.n_modes
            || mf
                .mode_source
                .iter()
                .any(|s| s.is_some_and(|i| i >= mf.frames.len()))
        {
            return Err(SimError::Processor {
                name: processor.name(),
                step,
                source: ProcessorError(format!(
                    "modal estimates: {} mode sources over {} estimates for {} modes",
                    mf.mode_source.len(),
                    mf.frames.len(),
                    self.n_modes
                )),
            });
        }
        // the frame as the processor left it is reconstructed only when a mode is taken from it
        let primary = if mf.mode_source.iter().any(Option::is_none) {
            reconstruct(frame.view())?
        } else {
            Vec::new()
        };
        let others = mf
            .frames
            .iter()
            .map(|f| reconstruct(f.view()))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(mf
            .mode_source
            .iter()
            .enumerate()
            .map(|(k, src)| match src {
                None => primary[k],
                Some(i) => others[*i][k],
            })
            .collect())
    }

    /// Stage 5: `cmd += factor · M2C · increment` on the controlled modes.
    pub fn apply_increment(&self, increment: &[f64], factor: f64, cmd: &mut [f64]) {
        let (nm, na_modes) = (self.n_modes, self.n_modes_available);
        for (i, c) in cmd.iter_mut().enumerate() {
            let row = &self.m2c[i * na_modes..i * na_modes + nm];
            let mut u = 0.0;
            for (m, r) in increment.iter().zip(row) {
                u += m * r;
            }
            // residual = atmosphere − DM, so the DM follows the reconstructed modes
            *c += factor * u;
        }
    }
}
