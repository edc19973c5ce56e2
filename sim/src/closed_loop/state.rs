//! The loop's state and its one step: the stages in order.

use std::collections::VecDeque;

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::Normal;
use rand_pcg::Pcg64Mcg;

use super::observer::{Needs, Observer, RunContext, StepView};
use crate::System;
use crate::control::Controller;
use crate::detector::Defect;
use crate::error::SimError;
use crate::optics::atmosphere::Atmosphere;
use crate::processor::FrameProcessor;
use crate::slopes::SlopeNorm;

/// How a step ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepOutcome {
    /// The step ran; the loop goes on.
    Continue,
    /// The residual exceeded `control.divergence_nm` (the step was not observed) or the new
    /// commands were not finite (the step was observed): the run stops here.
    Diverged,
}

/// Everything that changes from one step to the next: the atmosphere, the noise generator, the
/// phase buffers, the slope normalisation, the commands and the delay line.
pub struct LoopState<'s> {
    system: &'s System,
    atm: Atmosphere,
    rng: Pcg64Mcg,
    ron: Normal<f64>,
    defects: Vec<Defect>,
    photons: f64,
    pupil_px: Vec<usize>,
    atm_opd: Vec<f64>,
    dm_opd: Vec<f64>,
    residual: Vec<f64>,
    cmd: Vec<f64>,
    increment: Vec<f64>,
    pending: VecDeque<Vec<f64>>,
    applied: Vec<f64>,
    norm: SlopeNorm,
    needs: Needs,
    raw: Option<Array2<f32>>,
    step: usize,
}

impl<'s> LoopState<'s> {
    /// The state at step 0 of a run of `system` (atmosphere and noise from the run's seeds).
    pub fn new(system: &'s System) -> Result<Self, SimError> {
        let cfg = &system.config;
        let tel = &cfg.telescope;
        let res = tel.resolution;
        let d = system.pyramid.detector_size();
        let atm = Atmosphere::for_loop(
            cfg.atmosphere.clone(),
            tel.pixel(),
            cfg.run.atmosphere_seed,
            res,
            1.0 / tel.frequency,
        )?;
        let rng = Pcg64Mcg::seed_from_u64(cfg.run.noise_seed);
        let ron = Normal::new(0.0, cfg.detector.ron.max(0.0)).map_err(|e| SimError::Config {
            key: "detector.ron".into(),
            reason: e.to_string(),
        })?;
        let photons = system.photons_per_frame();
        let na = system.dm.n_actuators();
        let pupil = tel.pupil();
        Ok(LoopState {
            system,
            atm,
            rng,
            ron,
            defects: crate::detector::defect_map(&cfg.detector, d, cfg.run.noise_seed),
            photons,
            pupil_px: (0..res * res).filter(|&p| pupil[p] > 0.0).collect(),
            atm_opd: vec![0.0; res * res],
            dm_opd: vec![0.0; res * res],
            residual: vec![0.0; res * res],
            cmd: vec![0.0; na],
            increment: vec![0.0; system.n_modes],
            pending: (0..cfg.control.delay - 1).map(|_| vec![0.0; na]).collect(),
            applied: vec![0.0; na],
            norm: SlopeNorm::new(cfg.control.normalisation, system.calibrated_norm(photons)),
            needs: Needs::default(),
            raw: None,
            step: 0,
        })
    }

    /// The run's constants for [`Observer::begin`].
    pub fn context(&self) -> RunContext<'_> {
        RunContext {
            system: self.system,
            pupil_pixels: &self.pupil_px,
            photons: self.photons,
            n_modes: self.system.n_modes,
        }
    }

    /// Keep what the observers of the run need.
    pub fn set_needs(&mut self, needs: Needs) {
        self.needs = needs;
    }

    /// The next step's index.
    pub fn step_index(&self) -> usize {
        self.step
    }

    /// Photons per frame (noise-free expectation).
    pub fn photons(&self) -> f64 {
        self.photons
    }

    /// One loop step, the stages in order: atmosphere and DM → residual
    /// ([`System::residual_into`]) → science RMS and the divergence check → WFS frame and
    /// detector ([`System::read_frame`]) → frame processor → slopes → modal measurement
    /// (`System::measure`) → controller ([`Controller::update`]) → DM commands
    /// ([`System::apply_increment`]); then the observers see the step, and the commands enter the
    /// delay line.
    pub fn step(
        &mut self,
        processor: &mut dyn FrameProcessor,
        controller: &mut dyn Controller,
        observers: &mut [&mut dyn Observer],
    ) -> Result<StepOutcome, SimError> {
        let sys = self.system;
        let cfg = &sys.config;
        let step = self.step;
        sys.residual_into(
            &self.atm,
            step,
            &self.applied,
            (&mut self.atm_opd, &mut self.dm_opd, &mut self.residual),
        );
        // science: piston-removed residual
        let n_pupil = self.pupil_px.len() as f64;
        let mean = self.pupil_px.iter().map(|&p| self.residual[p]).sum::<f64>() / n_pupil;
        let var = self
            .pupil_px
            .iter()
            .map(|&p| (self.residual[p] - mean).powi(2))
            .sum::<f64>()
            / n_pupil;
        let rms = var.sqrt() * 1e9;
        if !(rms.is_finite() && rms <= cfg.control.divergence_nm) {
            return Ok(StepOutcome::Diverged);
        }
        // WFS frame and detector
        let (expected, mut frame) = sys.read_frame(
            &self.residual,
            self.photons,
            &self.defects,
            &mut self.rng,
            &self.ron,
        );
        if self.needs.raw_frame {
            match self.raw.as_mut() {
                Some(r) if r.dim() == frame.dim() => r.assign(&frame),
                _ => self.raw = Some(frame.clone()),
            }
        }
        let modal = sys.measure(processor, &mut frame, &mut self.norm, step)?;
        let factor = controller.update(&modal, &mut self.increment);
        sys.apply_increment(&self.increment, factor, &mut self.cmd);
        let view = StepView {
            step,
            recorded: step >= cfg.run.discard,
            atmosphere: &self.atm_opd,
            dm: &self.dm_opd,
            residual: &self.residual,
            piston: mean,
            residual_rms_nm: rms,
            expected_frame: &expected,
            raw_frame: if self.needs.raw_frame {
                self.raw.as_ref()
            } else {
                None
            },
            frame: &frame,
            measurement: &modal,
            increment: &self.increment,
            factor,
            commands: &self.cmd,
        };
        for o in observers.iter_mut() {
            o.observe(&view);
        }
        if !self.cmd.iter().all(|c| c.is_finite()) {
            return Ok(StepOutcome::Diverged);
        }
        self.pending.push_back(self.cmd.clone());
        self.applied = self.pending.pop_front().unwrap_or_default();
        self.step += 1;
        // the boiling layers' state of the next step
        self.atm.advance();
        Ok(StepOutcome::Continue)
    }
}
