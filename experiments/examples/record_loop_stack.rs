//! Writes `data/loop-vlt/frames_mag15_loop200.npy`, the stack of consecutive loop frames that
//! `tetrad bench denoise --loop-mode` is timed on: 200 consecutive noisy detector
//! frames (e-, f32, 48×48) of the bundled `vlt-paper` loop at magnitude 15, 1 kHz, after 200
//! discarded steps, on training seed 1001 (atmosphere; noise seed 1002), without a frame
//! processor. Run once from the repository root:
//!
//! ```sh
//! cargo run --release -p tetrad-experiments --example record_loop_stack
//! ```

use anyhow::Result;
use tetrad_experiments::learned::record_loop_frames;
use tetrad_experiments::loop_run::{load_config, repo_root};

fn main() -> Result<()> {
    let base = load_config("vlt-paper", None)?;
    let lf = record_loop_frames(&base, 15.0, 1001, 200, 1, 200, |_| {})?;
    let path = repo_root().join("data/loop-vlt/frames_mag15_loop200.npy");
    tetrad_io::write_frames_atomic(&path, &lf.noisy, false)?;
    println!("wrote {} ({:?})", path.display(), lf.noisy.dim());
    Ok(())
}
