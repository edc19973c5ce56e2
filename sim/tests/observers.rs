//! Observers written outside the simulator: they record what the loop itself never records, and
//! watching changes nothing in the run.

use tetrad_sim::closed_loop::{Needs, RunContext};
use tetrad_sim::control::Integrator;
use tetrad_sim::{NoProcessing, Observer, ScaoConfig, SimError, StepView, System, preset};

/// The detected flux of every raw frame (before the frame processor), the RMS of the DM
/// commands and the RMS of the measurement error (measured − true residual coefficient of the
/// first controlled mode, from the system's own modal basis).
#[derive(Default)]
struct Diagnostics {
    photons: f64,
    tip: Vec<f64>,
    pupil: Vec<usize>,
    flux: Vec<f64>,
    command_rms: Vec<f64>,
    tip_error: Vec<f64>,
    tip_truth: Vec<f64>,
    tip_open_loop: Vec<f64>,
    begun: usize,
}

impl Observer for Diagnostics {
    fn needs(&self) -> Needs {
        Needs { raw_frame: true }
    }

    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        self.photons = run.photons;
        self.tip = run.system.mode_opds(1).remove(0);
        self.pupil = run.pupil_pixels.to_vec();
        self.begun += 1;
        Ok(())
    }

    fn observe(&mut self, s: &StepView<'_>) {
        let raw = s.raw_frame.expect("a raw frame when asked for");
        self.flux.push(raw.iter().map(|&v| f64::from(v)).sum());
        let n = s.commands.len() as f64;
        self.command_rms
            .push((s.commands.iter().map(|c| c * c).sum::<f64>() / n).sqrt());
        let truth = tetrad_sim::closed_loop::project(s.residual, &self.tip, &self.pupil);
        self.tip_error.push(s.measurement[0] - truth);
        self.tip_truth.push(truth);
        self.tip_open_loop.push(tetrad_sim::closed_loop::project(
            s.atmosphere,
            &self.tip,
            &self.pupil,
        ));
    }
}

fn small(mag: f64) -> System {
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    cfg.run.magnitude = mag;
    cfg.run.iterations = 60;
    cfg.run.discard = 10;
    cfg.control.modes = Some(20);
    System::new(cfg).unwrap()
}

#[test]
fn an_outside_observer_records_flux_commands_and_measurement_error() {
    let sys = small(12.0);
    let mut diag = Diagnostics::default();
    let mut ctl = Integrator::new(sys.config.control.gain);
    let watched = sys
        .run_observed(&mut NoProcessing, &mut ctl, &mut [&mut diag])
        .unwrap();
    assert_eq!(diag.begun, 1);
    assert_eq!(diag.flux.len(), 60);
    assert_eq!(diag.command_rms.len(), 60);
    // the raw frames carry the star's photons with Poisson and read noise: the mean over the
    // run is within 5 σ of the expectation (σ of a 60-frame mean of ~2300 pixels at RON 1 e-)
    let mean = diag.flux.iter().sum::<f64>() / 60.0;
    let sigma = ((diag.photons + 1.083 * 48.0 * 48.0) / 60.0).sqrt();
    assert!(
        (mean - diag.photons).abs() < 5.0 * sigma,
        "flux {mean} vs {} ± {sigma}",
        diag.photons
    );
    // the DM starts flat and the commands arrive after the delay
    assert!(diag.command_rms[0] > 0.0);
    assert!(diag.command_rms.iter().all(|c| c.is_finite()));
    // the view is consistent: the measured tip follows the true residual tip, so its error is
    // a small fraction of the turbulence's own tip (aliasing of the 336 uncontrolled modes and
    // noise keep it from zero)
    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt();
    let (err, truth, open) = (
        rms(&diag.tip_error[10..]),
        rms(&diag.tip_truth[10..]),
        rms(&diag.tip_open_loop[10..]),
    );
    eprintln!("tip: error {err:.3e}, residual {truth:.3e}, turbulence {open:.3e} m RMS");
    assert!(
        err.is_finite() && err < 0.2 * open,
        "tip error {err} vs turbulence {open}"
    );
    assert!(
        truth < 0.5 * open,
        "the loop does not correct tip: {truth} vs {open}"
    );
    // watching changes nothing: the same run without the observer gives the same bits
    let mut ctl = Integrator::new(sys.config.control.gain);
    let plain = sys
        .run_observed(&mut NoProcessing, &mut ctl, &mut [])
        .unwrap();
    assert_eq!(
        watched.residual_rms_nm_per_step,
        plain.residual_rms_nm_per_step
    );
    assert_eq!(
        watched.sr_long_exposure_k.to_bits(),
        plain.sr_long_exposure_k.to_bits()
    );
    assert_eq!(watched.final_gains, plain.final_gains);
}

/// An observer that refuses to start stops the run before its first step with its error.
struct Refuses;

impl Observer for Refuses {
    fn begin(&mut self, _run: &RunContext<'_>) -> Result<(), SimError> {
        Err(SimError::Config {
            key: "observer".into(),
            reason: "refused".into(),
        })
    }
    fn observe(&mut self, _s: &StepView<'_>) {
        panic!("observed a step after refusing to begin");
    }
}

#[test]
fn an_observer_error_at_begin_stops_the_run() {
    let sys = small(12.0);
    let mut ctl = Integrator::new(sys.config.control.gain);
    let err = sys
        .run_observed(&mut NoProcessing, &mut ctl, &mut [&mut Refuses])
        .unwrap_err();
    assert!(err.to_string().contains("refused"), "{err}");
}
