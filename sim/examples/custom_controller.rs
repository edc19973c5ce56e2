//! Your own modal controller in the bundled closed loop (`tetrad-sim`): a leaky integrator
//! with per-mode gains, `u_k(t) = (1 − ℓ) · u_k(t − 1) + g_k · m_k(t)`, against the preset's
//! integrator (gain 0.4) on the same atmosphere and noise draws.
//!
//! ```sh
//! cargo run --release -p tetrad-sim --example custom_controller
//! ```
//!
//! A [`Controller`] turns the modal measurement `m` into a command increment and a factor `s`;
//! the loop applies `u += s · increment` (through the modes-to-commands matrix). The leak pulls
//! the command slowly back to zero, so modes the sensor sees badly (noise, unseen modes) do not
//! wander; [`Controller::reset`] starts each run from a flat mirror.

use tetrad_sim::control::{ControlError, Controller, Integrator};
use tetrad_sim::{NoProcessing, RunOptions, ScaoConfig, System, preset};

/// The leaky integrator; keeps its own copy of the modal command.
struct LeakyIntegrator {
    /// Gain of each mode (a shorter list: its last gain for the remaining modes).
    gains: Vec<f64>,
    /// Leak ℓ per step, in [0, 1).
    leak: f64,
    /// The modal command u(t − 1).
    command: Vec<f64>,
}

impl LeakyIntegrator {
    fn gain(&self, k: usize) -> f64 {
        self.gains
            .get(k)
            .or(self.gains.last())
            .copied()
            .unwrap_or(0.0)
    }
}

impl Controller for LeakyIntegrator {
    fn name(&self) -> String {
        format!("leaky-integrator(leak={})", self.leak)
    }

    fn reset(&mut self, n_modes: usize) -> Result<(), ControlError> {
        if !(0.0..1.0).contains(&self.leak) {
            return Err(ControlError::Invalid {
                key: "leak".into(),
                value: self.leak,
                reason: "must be in [0, 1)".into(),
            });
        }
        self.command = vec![0.0; n_modes];
        Ok(())
    }

    fn update(&mut self, m: &[f64], increment: &mut [f64]) -> f64 {
        for (k, inc) in increment.iter_mut().enumerate() {
            *inc = match (self.command.get(k), m.get(k)) {
                (Some(&u), Some(&mk)) => {
                    let next = (1.0 - self.leak) * u + self.gain(k) * mk;
                    self.command[k] = next;
                    next - u
                }
                _ => 0.0, // a mode the controller was not reset for
            };
        }
        1.0 // the loop applies u += 1 · increment
    }

    fn gains(&self) -> Vec<f64> {
        (0..self.command.len()).map(|k| self.gain(k)).collect()
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The paper's VLT system (sim/presets/vlt-paper.toml) at magnitude 15, 70 modes (Table 2).
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").expect("built-in preset"))?;
    cfg.run.magnitude = 15.0;
    cfg.run.iterations = 300;
    cfg.run.discard = 100;
    let system = System::new(cfg)?;
    let options = RunOptions::default();

    let mut integrator = Integrator::new(0.4);
    let (plain, _) = system.run_controlled(&mut NoProcessing, &mut integrator, &options, |_| {})?;
    // higher gains on the 10 lowest modes (strong turbulence, strong signal), 0.3 above
    let mut gains = vec![0.5; 10];
    gains.push(0.3);
    let mut leaky = LeakyIntegrator {
        gains,
        leak: 0.01,
        command: Vec::new(),
    };
    let (mine, _) = system.run_controlled(&mut NoProcessing, &mut leaky, &options, |_| {})?;
    for r in [&plain, &mine] {
        println!(
            "{:<28} SR(2.2 µm) {:.3}  residual {:6.1} nm RMS  gains {:.2}..{:.2}{}",
            r.controller,
            r.sr_marechal_2200nm,
            r.residual_rms_nm,
            r.final_gains.iter().copied().fold(f64::INFINITY, f64::min),
            r.final_gains.iter().copied().fold(0.0, f64::max),
            if r.diverged { "  (diverged)" } else { "" }
        );
    }
    Ok(())
}
