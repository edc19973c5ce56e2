//! The loop mode (`LoopDenoiser`): refresh every frame = the per-frame filter bit for bit; a
//! refreshed frame = the per-frame filter; reused frames use the kept matches and σ̂; size
//! changes and resets refresh; out-of-scope configs are errors; no thread-count dependence.

use ndarray::Array2;
use tetrad_denoise::{LoopConfig, LoopDenoiser};

mod common;
use common::{denoiser, pupil_frame};

/// A four-pupil-like noisy frame whose pattern drifts slowly with `t` (a loop's time series).
fn frame(h: usize, w: usize, t: f64, seed: u64) -> Array2<f32> {
    pupil_frame(h, w, 6.0, 0.05 * t, seed)
}

fn bits(a: &Array2<f32>) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}

const CONFIGS: [&str; 5] = [
    "",
    "noise = \"gat\"\n",
    "block = 4\ngroup_size = 8\nsearch_window = 16\nlevels = 2\n",
    "basis = \"dct\"\ncycle_spin = false\n",
    "sigma = 1.3\ntranslations = [0.0, 0.5]\n",
];

#[test]
fn refresh_every_frame_is_the_per_frame_filter() {
    for toml in CONFIGS {
        let reference = denoiser(toml);
        let mut lm = LoopDenoiser::new(denoiser(toml), LoopConfig { refresh: 1 }).unwrap();
        for t in 0..5 {
            let f = frame(48, 48, t as f64, 100 + t);
            let want = reference.denoise(f.view()).unwrap();
            let got = lm.denoise(f.view()).unwrap();
            assert_eq!(
                bits(&got.frame),
                bits(&want.frame),
                "config {toml:?} frame {t}"
            );
            assert_eq!(got.sigma.to_bits(), want.sigma.to_bits());
        }
        assert_eq!(lm.frames(), 5);
    }
}

#[test]
fn refreshed_frames_are_the_per_frame_filter_and_reused_frames_keep_sigma() {
    for toml in CONFIGS {
        let reference = denoiser(toml);
        let mut lm = LoopDenoiser::new(denoiser(toml), LoopConfig { refresh: 3 }).unwrap();
        let mut kept_sigma = 0.0;
        for t in 0..8u64 {
            let f = frame(48, 48, t as f64, 200 + t);
            let want = reference.denoise(f.view()).unwrap();
            let got = lm.denoise(f.view()).unwrap();
            if t % 3 == 0 {
                assert_eq!(bits(&got.frame), bits(&want.frame), "{toml:?} refresh {t}");
                kept_sigma = got.sigma;
            } else {
                // the σ̂ of the last refresh, and an estimate near the per-frame one
                assert_eq!(got.sigma.to_bits(), kept_sigma.to_bits(), "{toml:?} {t}");
                assert!(got.frame.iter().all(|v| v.is_finite()));
                let d: f64 = got
                    .frame
                    .iter()
                    .zip(&want.frame)
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum();
                let n: f64 = want.frame.iter().map(|b| f64::from(*b).powi(2)).sum();
                assert!(
                    (d / n).sqrt() < 0.2,
                    "{toml:?} frame {t}: {}",
                    (d / n).sqrt()
                );
            }
        }
    }
}

#[test]
fn a_repeated_frame_reuses_exactly_its_own_matches() {
    // the same frame again: the kept matches and σ̂ are the frame's own, so the bits are the
    // per-frame filter's on every frame of the interval
    for toml in CONFIGS {
        let reference = denoiser(toml);
        let f = frame(40, 56, 0.0, 7);
        let want = reference.denoise(f.view()).unwrap();
        let mut lm = LoopDenoiser::new(denoiser(toml), LoopConfig { refresh: 4 }).unwrap();
        for i in 0..6 {
            let got = lm.denoise(f.view()).unwrap();
            assert_eq!(bits(&got.frame), bits(&want.frame), "{toml:?} repeat {i}");
        }
    }
}

#[test]
fn size_changes_and_resets_refresh() {
    let reference = denoiser("");
    let mut lm = LoopDenoiser::new(denoiser(""), LoopConfig { refresh: 10 }).unwrap();
    lm.denoise(frame(48, 48, 0.0, 1).view()).unwrap();
    lm.denoise(frame(48, 48, 1.0, 2).view()).unwrap();
    // a new size: refreshed, so the per-frame filter
    let g = frame(32, 40, 2.0, 3);
    let got = lm.denoise(g.view()).unwrap();
    assert_eq!(
        bits(&got.frame),
        bits(&reference.denoise(g.view()).unwrap().frame)
    );
    lm.denoise(frame(32, 40, 3.0, 4).view()).unwrap();
    lm.reset();
    assert_eq!(lm.frames(), 0);
    let h = frame(32, 40, 4.0, 5);
    let got = lm.denoise(h.view()).unwrap();
    assert_eq!(
        bits(&got.frame),
        bits(&reference.denoise(h.view()).unwrap().frame)
    );
}

#[test]
fn the_thread_pool_does_not_change_the_bits() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut lm = LoopDenoiser::new(denoiser(""), LoopConfig { refresh: 4 }).unwrap();
            (0..9u64)
                .flat_map(|t| {
                    let out = lm.denoise(frame(48, 48, t as f64, 300 + t).view()).unwrap();
                    bits(&out.frame)
                })
                .collect::<Vec<u32>>()
        })
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn out_of_scope_configs_and_bad_frames_are_errors() {
    let err = |toml: &str| {
        LoopDenoiser::new(denoiser(toml), LoopConfig { refresh: 2 })
            .unwrap_err()
            .to_string()
    };
    assert!(err("noise = \"map\"\n").contains("'noise'"));
    assert!(err("pupils = \"hadamard\"\n").contains("'pupils'"));
    let bad = denoiser("").with_bad_pixels(Array2::from_elem((48, 48), true));
    let e = LoopDenoiser::new(bad, LoopConfig { refresh: 2 }).unwrap_err();
    assert!(e.to_string().contains("bad_pixels"));
    let e = LoopDenoiser::new(denoiser(""), LoopConfig { refresh: 0 }).unwrap_err();
    assert!(e.to_string().contains("loop.refresh"));
    let mut lm = LoopDenoiser::new(denoiser(""), LoopConfig { refresh: 3 }).unwrap();
    let first = lm.denoise(frame(48, 48, 0.0, 1).view()).unwrap();
    let mut nan = frame(48, 48, 1.0, 2);
    nan[[3, 4]] = f32::NAN;
    assert!(
        lm.denoise(nan.view())
            .unwrap_err()
            .to_string()
            .contains("row 3, col 4")
    );
    let mut out = Array2::<f32>::zeros((40, 48));
    assert!(
        lm.denoise_into(frame(48, 48, 2.0, 3).view(), out.view_mut())
            .is_err()
    );
    // a rejected frame leaves the series as it was: the next frame reuses the kept σ̂, and
    // the interval's end refreshes
    assert_eq!(lm.frames(), 1);
    let next = lm.denoise(frame(48, 48, 3.0, 4).view()).unwrap();
    assert_eq!(next.sigma.to_bits(), first.sigma.to_bits());
    lm.denoise(frame(48, 48, 4.0, 5).view()).unwrap();
    let f = frame(48, 48, 5.0, 6);
    let got = lm.denoise(f.view()).unwrap();
    assert_eq!(
        bits(&got.frame),
        bits(&denoiser("").denoise(f.view()).unwrap().frame)
    );
}
