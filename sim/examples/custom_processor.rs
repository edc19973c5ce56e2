//! Your own frame processor in the bundled closed loop (`tetrad-sim`): a temporal smoother
//! that replaces each detector frame by an exponential moving average of the frames so far,
//! run against the noisy loop on the same atmosphere and noise draws (a paired comparison).
//!
//! ```sh
//! cargo run --release -p tetrad-sim --example custom_processor
//! ```
//!
//! A [`FrameProcessor`] is told that a run starts ([`FrameProcessor::begin`]: where state kept
//! across frames starts afresh) and then changes each frame in place before the slopes. Here
//! averaging lowers the noise and delays the signal: the loop's SR shows which wins.

use ndarray::{Array2, ArrayViewMut2};
use tetrad_sim::{
    FrameProcessor, NoProcessing, Processed, ProcessorError, RunStart, ScaoConfig, System, preset,
};

/// `out(t) = w · frame(t) + (1 − w) · out(t − 1)`, per pixel.
struct MovingAverage {
    /// Weight of the new frame, in (0, 1].
    weight: f32,
    /// The average so far (None before the first frame of a run).
    average: Option<Array2<f32>>,
}

impl FrameProcessor for MovingAverage {
    fn name(&self) -> String {
        format!("moving-average(w={})", self.weight)
    }

    fn begin(&mut self, _run: &RunStart) -> Result<(), ProcessorError> {
        self.average = None; // a new run: forget the previous one's frames
        Ok(())
    }

    fn process(&mut self, mut frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError> {
        let w = self.weight;
        match &mut self.average {
            Some(avg) if avg.dim() == frame.dim() => {
                avg.zip_mut_with(&frame, |a, &f| *a = w * f + (1.0 - w) * *a);
                frame.assign(avg);
            }
            Some(avg) => {
                return Err(format!("frame {:?} after frames {:?}", frame.dim(), avg.dim()).into());
            }
            None => self.average = Some(frame.to_owned()),
        }
        Ok(Processed::InPlace)
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The paper's VLT system (sim/presets/vlt-paper.toml) at a faint magnitude, short run.
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").expect("built-in preset"))?;
    cfg.run.magnitude = 15.5;
    cfg.run.iterations = 300;
    cfg.run.discard = 100;
    cfg.control.modes = Some(40);
    let system = System::new(cfg)?; // calibration: modal basis, interaction matrix, reconstructor

    let noisy = system.run(&mut NoProcessing, |_| {})?;
    let mut smoother = MovingAverage {
        weight: 0.7,
        average: None,
    };
    let smoothed = system.run(&mut smoother, |_| {})?;
    for r in [&noisy, &smoothed] {
        println!(
            "{:<24} SR(2.2 µm) {:.3}  residual {:6.1} nm RMS  {:.2} ms/step{}",
            r.processor,
            r.sr_marechal_2200nm,
            r.residual_rms_nm,
            r.ms_per_iteration_median,
            if r.diverged { "  (diverged)" } else { "" }
        );
    }
    Ok(())
}
