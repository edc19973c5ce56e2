//! `Denoiser::denoise_into` (the calling-thread path with reused buffers) gives the bits of
//! `Denoiser::denoise` for every configuration, frame size and memory layout.

use ndarray::{Array2, ShapeBuilder};
use tetrad_denoise::{DenoiseError, Denoiser, Workspace};

mod common;
use common::{denoiser, pupil_frame};

/// A four-pupil-like noisy frame (Poisson + Gaussian read noise), some pixels negative.
fn frame(h: usize, w: usize, level: f64, seed: u64) -> Array2<f32> {
    pupil_frame(h, w, level, 0.0, seed)
}

/// `denoise_into` on `d` (whose buffers may hold an earlier frame of another size) equals
/// `denoise` on a fresh denoiser of the same config, bit for bit, σ̂ included.
fn check(toml: &str, d: &Denoiser, f: &Array2<f32>) {
    let reference = denoiser(toml).denoise(f.view()).unwrap();
    let mut out = Array2::from_elem(f.dim(), f32::NAN);
    let sigma = d.denoise_into(f.view(), out.view_mut()).unwrap();
    assert_same_bits(toml, (sigma, &out), &reference);
}

/// σ̂ and every pixel of `got` are those of `reference`, bit for bit.
fn assert_same_bits(toml: &str, got: (f32, &Array2<f32>), reference: &tetrad_denoise::Denoised) {
    assert_eq!(got.0.to_bits(), reference.sigma.to_bits(), "σ̂ of {toml:?}");
    let same = got
        .1
        .iter()
        .zip(&reference.frame)
        .all(|(a, b)| a.to_bits() == b.to_bits());
    assert!(same, "config {toml:?}, frame {:?}", got.1.dim());
}

const CONFIGS: &[&str] = &[
    "",
    "sigma = 2.5",
    "cycle_spin = false",
    "clip_negative = false\nsine_window = false",
    "translations = [0.0, 0.5, 0.5, 1.0]",
    "alpha = 0.0",
    "tv_epsilon = 0.0\nsigma = 0.0",
    "block = 4\nlevels = 2",
    "block = 6\nlevels = 1\nsearch_window = 12",
    "group_size = 8",
    "group_size = 32\ndepth_levels = 4",
    "matching = \"fft\"",
    "block = 12\nlevels = 2\nsearch_window = 40\nmatching = \"fft\"",
    "basis = \"haar\"",
    "basis = \"bior4.4\"",
    "basis = \"dct\"",
    "estimator = \"mad\"",
    "estimator = \"chen\"",
    "noise = \"gat\"",
    "noise = \"gat\"\ncycle_spin = false\nblock = 4\nlevels = 2",
    "noise = \"map\"",
    "noise = \"fit\"",
    "pupils = \"hadamard\"",
    "[alpha_scheme]\nkind = \"table\"\nby = \"flux\"\npoints = [[1000.0, 2.5], [40000.0, 1.0]]",
];

#[test]
fn denoise_into_equals_denoise_for_every_config_and_size() {
    let sizes = [(48, 48), (45, 53), (8, 8), (20, 36), (48, 48)];
    for toml in CONFIGS {
        // one denoiser for all sizes: its buffers go from size to size and back
        let d = denoiser(toml);
        for (i, &(h, w)) in sizes.iter().enumerate() {
            let block = d.config().block;
            if h < block || w < block || (toml.contains("hadamard") && (h % 2 + w % 2) > 0) {
                continue;
            }
            check(toml, &d, &frame(h, w, 30.0, i as u64 + 1));
        }
    }
}

#[test]
fn a_callers_workspace_serves_every_config_and_size_with_the_same_bits() {
    // one workspace, owned by the test, goes from denoiser to denoiser and size to size
    let mut ws = Workspace::new();
    let sizes = [(48, 48), (45, 53), (20, 36)];
    for toml in CONFIGS {
        let d = denoiser(toml);
        for (i, &(h, w)) in sizes.iter().enumerate() {
            let block = d.config().block;
            if h < block || w < block || (toml.contains("hadamard") && (h % 2 + w % 2) > 0) {
                continue;
            }
            let f = frame(h, w, 30.0, i as u64 + 11);
            let reference = d.denoise(f.view()).unwrap();
            let mut out = Array2::from_elem(f.dim(), f32::NAN);
            let sigma = d
                .denoise_into_workspace(f.view(), &mut ws, out.view_mut())
                .unwrap();
            assert_same_bits(toml, (sigma, &out), &reference);
        }
    }
}

#[test]
fn any_input_and_output_layout() {
    let d = denoiser("");
    let f = frame(40, 56, 25.0, 7);
    let reference = d.denoise(f.view()).unwrap();
    // a transposed (column-major) input and a column-major output
    let ft = f.t().to_owned();
    let mut out = Array2::from_elem((40, 56).f(), 0f32);
    d.denoise_into(ft.t(), out.view_mut()).unwrap();
    assert_eq!(out, reference.frame);
    // a strided input (every other column of a wider frame) into a strided output
    let wide = Array2::from_shape_fn((40, 112), |(r, c)| f[[r, c / 2]]);
    let mut big = Array2::from_elem((40, 112), -1f32);
    d.denoise_into(
        wide.slice(ndarray::s![.., ..;2]),
        big.slice_mut(ndarray::s![.., 1..;2]),
    )
    .unwrap();
    assert_eq!(big.slice(ndarray::s![.., 1..;2]), reference.frame);
    assert!(big.slice(ndarray::s![.., ..;2]).iter().all(|&v| v == -1.0));
}

#[test]
fn bad_pixels_take_the_general_path_with_the_same_result() {
    let f = frame(48, 48, 30.0, 3);
    let mut bad = Array2::from_elem((48, 48), false);
    bad[[10, 11]] = true;
    bad[[30, 5]] = true;
    let d = denoiser("").with_bad_pixels(bad.clone());
    let reference = denoiser("").with_bad_pixels(bad).denoise(f.view()).unwrap();
    let mut out = Array2::zeros((48, 48));
    let sigma = d.denoise_into(f.view(), out.view_mut()).unwrap();
    assert_eq!((out, sigma), (reference.frame, reference.sigma));
}

#[test]
fn shared_denoiser_on_two_threads_gives_the_single_thread_bits() {
    let d = denoiser("");
    let frames: Vec<Array2<f32>> = (0..6).map(|i| frame(48, 48, 20.0, 100 + i)).collect();
    let expected: Vec<Array2<f32>> = frames
        .iter()
        .map(|f| d.denoise(f.view()).unwrap().frame)
        .collect();
    std::thread::scope(|s| {
        for half in frames.chunks(3).zip(expected.chunks(3)) {
            let d = &d;
            s.spawn(move || {
                for _ in 0..3 {
                    for (f, e) in half.0.iter().zip(half.1) {
                        let mut out = Array2::zeros(f.dim());
                        d.denoise_into(f.view(), out.view_mut()).unwrap();
                        assert_eq!(&out, e);
                    }
                }
            });
        }
    });
}

#[test]
fn errors_match_denoise() {
    let d = denoiser("");
    let mut out = Array2::zeros((4, 4));
    let small = Array2::<f32>::zeros((4, 4));
    let e1 = d.denoise_into(small.view(), out.view_mut()).unwrap_err();
    let e2 = d.denoise(small.view()).unwrap_err();
    assert_eq!(e1.to_string(), e2.to_string());
    assert!(matches!(e1, DenoiseError::FrameTooSmall { .. }));
    let mut f = frame(16, 16, 10.0, 1);
    f[[3, 9]] = f32::NAN;
    let mut out = Array2::zeros((16, 16));
    let e = d.denoise_into(f.view(), out.view_mut()).unwrap_err();
    assert_eq!(e.to_string(), d.denoise(f.view()).unwrap_err().to_string());
    // an output of another shape
    let f = frame(16, 16, 10.0, 1);
    let mut out = Array2::zeros((16, 17));
    let e = d.denoise_into(f.view(), out.view_mut()).unwrap_err();
    assert_eq!(e.to_string(), "output is 16x17 but the frame is 16x16");
}
