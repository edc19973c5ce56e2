//! Cross-pupil transform: the four quadrants of a PyWFS frame as orthonormal Hadamard channels.
//!
//! A PyWFS frame holds four images of the same pupil. On a frame split at its centre into the
//! quadrants `Q1` (top-left), `Q2` (top-right), `Q3` (bottom-right) and `Q4` (bottom-left), with
//! the pupils placed alike in their quadrants (true of the `vlt-paper` preset and of the OOPAO
//! frames: 20 px pupils 2 px from the outer edges), pixel `(r, c)` of each quadrant sees the same
//! point of the pupil. The four values at that point are replaced by
//!
//! ```text
//! S = (Q1 + Q2 + Q3 + Q4) / 2   → top-left      (pupil intensity: smooth, flux)
//! X = (Q1 − Q2 − Q3 + Q4) / 2   → top-right     (left − right: the x slope signal)
//! C = (Q1 − Q2 + Q3 − Q4) / 2   → bottom-right  (cross term: not used by the slopes)
//! Y = (Q1 + Q2 − Q3 − Q4) / 2   → bottom-left   (top − bottom: the y slope signal)
//! ```
//!
//! The 4×4 matrix is orthonormal, so white noise of variance σ² stays white with variance σ²
//! (α·σ̂ keeps its meaning), and a per-pixel variance map becomes `(v1 + v2 + v3 + v4)/4` in all
//! four channels (exact for each channel; the small covariances between channels of unequal
//! pixel variances are neglected by the threshold). The slope signal then lives in two channels
//! whose noiseless content is small and smooth, while the pupil intensity, which carries most
//! of the flux and none of the slope signal, is isolated in one.
//!
//! The filter applies the transform to the whole frame (config `pupils = "hadamard"`), denoises
//! the channel image like any frame with the ≥ 0 clip off (the channels X, C, Y are signed),
//! transforms back, and then clips the pixel frame to ≥ 0 when `clip_negative` is on. Frames
//! must have an even number of rows and columns.

use ndarray::{Array2, ArrayView2};

use crate::DenoiseError;

/// Check that a frame can be split into four equal quadrants.
pub fn check_even((rows, cols): (usize, usize)) -> Result<(), DenoiseError> {
    if !rows.is_multiple_of(2) || !cols.is_multiple_of(2) {
        return Err(DenoiseError::Parameter {
            key: "pupils".into(),
            reason: format!(
                "\"hadamard\" splits the frame into four equal quadrants and needs an even \
                 number of rows and columns; the frame is {rows}x{cols}"
            ),
        });
    }
    Ok(())
}

/// Apply `f` to the four values at each point of the quadrants, in the order Q1 (top-left), Q2
/// (top-right), Q3 (bottom-right), Q4 (bottom-left), writing its four results to the same
/// positions of a new image. The image must have even sides ([`check_even`]).
fn map_quadrants(image: ArrayView2<'_, f32>, f: impl Fn([f32; 4]) -> [f32; 4]) -> Array2<f32> {
    let (h, w) = image.dim();
    let (hr, hc) = (h / 2, w / 2);
    let mut out = Array2::<f32>::zeros((h, w));
    for r in 0..hr {
        for c in 0..hc {
            let p = [(r, c), (r, c + hc), (r + hr, c + hc), (r + hr, c)];
            for (i, v) in p.into_iter().zip(f(p.map(|i| image[i]))) {
                out[i] = v;
            }
        }
    }
    out
}

/// Forward transform (pixel quadrants → Hadamard channels: S top-left, X top-right, C
/// bottom-right, Y bottom-left). The frame must have even sides ([`check_even`]).
pub fn forward(frame: ArrayView2<'_, f32>) -> Array2<f32> {
    map_quadrants(frame, |q| {
        [
            0.5 * ((q[0] + q[1]) + (q[2] + q[3])),
            0.5 * ((q[0] - q[1]) - (q[2] - q[3])),
            0.5 * ((q[0] - q[1]) + (q[2] - q[3])),
            0.5 * ((q[0] + q[1]) - (q[2] + q[3])),
        ]
    })
}

/// Inverse transform (Hadamard channels → pixel quadrants), the transpose of [`forward`].
pub fn inverse(channels: ArrayView2<'_, f32>) -> Array2<f32> {
    map_quadrants(channels, |[s, x, cc, y]| {
        [
            0.5 * ((s + x) + (y + cc)),
            0.5 * ((s - x) + (y - cc)),
            0.5 * ((s - x) - (y - cc)),
            0.5 * ((s + x) - (y + cc)),
        ]
    })
}

/// Per-pixel variance map → the variance of every channel: the mean of the four quadrant
/// variances at that point, in all four channels.
pub fn variance(v: ArrayView2<'_, f32>) -> Array2<f32> {
    map_quadrants(v, |q| [0.25 * ((q[0] + q[1]) + (q[2] + q[3])); 4])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(h: usize, w: usize) -> Array2<f32> {
        Array2::from_shape_fn((h, w), |(r, c)| {
            ((r * 31 + c * 17) % 23) as f32 - 7.5 + 0.01 * r as f32
        })
    }

    #[test]
    fn inverse_undoes_forward_and_norm_is_kept() {
        let f = frame(10, 14);
        let g = forward(f.view());
        let back = inverse(g.view());
        for (a, b) in f.iter().zip(back.iter()) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        let n = |a: &Array2<f32>| a.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>();
        assert!((n(&f) - n(&g)).abs() < 1e-6 * n(&f));
    }

    #[test]
    fn channels_hold_sum_and_slope_differences() {
        // quadrants 1, 2, 3, 4 constant: S = 5, X = (1-2-3+4)/2 = 0, Y = (1+2-3-4)/2 = -2,
        // C = (1-2+3-4)/2 = -1
        let f = Array2::from_shape_fn((4, 6), |(r, c)| match (r < 2, c < 3) {
            (true, true) => 1.0,
            (true, false) => 2.0,
            (false, false) => 3.0,
            (false, true) => 4.0,
        });
        let g = forward(f.view());
        assert_eq!(g[(0, 0)], 5.0);
        assert_eq!(g[(1, 4)], 0.0);
        assert_eq!(g[(3, 2)], -2.0);
        assert_eq!(g[(2, 5)], -1.0);
        // four identical pupils: all of it in S
        let same = Array2::from_shape_fn((4, 6), |(r, c)| ((r % 2) * 3 + c % 3) as f32);
        let g = forward(same.view());
        for r in 0..4 {
            for c in 0..6 {
                if r >= 2 || c >= 3 {
                    assert_eq!(g[(r, c)], 0.0, "({r}, {c})");
                } else {
                    assert_eq!(g[(r, c)], 2.0 * same[(r, c)]);
                }
            }
        }
    }

    #[test]
    fn white_noise_variance_is_kept_and_maps_average() {
        // the transform of independent noise with variances v has channel variances mean(v):
        // check with the exact rule Σ_j H_ij² v_j, H_ij² = 1/4
        let v = Array2::from_shape_fn((4, 4), |(r, c)| 1.0 + (r * 4 + c) as f32);
        let m = variance(v.view());
        assert_eq!(m[(0, 0)], 0.25 * (1.0 + 3.0 + 11.0 + 9.0));
        assert_eq!(m[(0, 0)], m[(0, 2)]);
        assert_eq!(m[(0, 0)], m[(2, 2)]);
        assert_eq!(m[(0, 0)], m[(2, 0)]);
    }

    #[test]
    fn odd_frames_are_refused() {
        assert!(check_even((48, 48)).is_ok());
        let e = check_even((47, 48)).unwrap_err().to_string();
        assert!(e.contains("pupils") && e.contains("47x48"), "{e}");
    }
}
