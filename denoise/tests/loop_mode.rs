//! The loop mode (`LoopDenoiser`): refresh every frame = the per-frame filter bit for bit; a
//! refreshed frame = the per-frame filter; reused frames use the kept matches and σ̂; size
//! changes and resets refresh; rotation and spatio-temporal groups; out-of-scope configs are
//! errors; no thread-count dependence.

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
        let mut lm = LoopDenoiser::new(denoiser(toml), LoopConfig::with_refresh(1)).unwrap();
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
        let mut lm = LoopDenoiser::new(denoiser(toml), LoopConfig::with_refresh(3)).unwrap();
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
        let mut lm = LoopDenoiser::new(denoiser(toml), LoopConfig::with_refresh(4)).unwrap();
        for i in 0..6 {
            let got = lm.denoise(f.view()).unwrap();
            assert_eq!(bits(&got.frame), bits(&want.frame), "{toml:?} repeat {i}");
        }
    }
}

#[test]
fn size_changes_and_resets_refresh() {
    let reference = denoiser("");
    let mut lm = LoopDenoiser::new(denoiser(""), LoopConfig::with_refresh(10)).unwrap();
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
fn out_of_scope_configs_and_bad_frames_are_errors() {
    let err = |toml: &str| {
        LoopDenoiser::new(denoiser(toml), LoopConfig::with_refresh(2))
            .unwrap_err()
            .to_string()
    };
    assert!(err("noise = \"map\"\n").contains("'noise'"));
    assert!(err("pupils = \"hadamard\"\n").contains("'pupils'"));
    let bad = denoiser("").with_bad_pixels(Array2::from_elem((48, 48), true));
    let e = LoopDenoiser::new(bad, LoopConfig::with_refresh(2)).unwrap_err();
    assert!(e.to_string().contains("bad_pixels"));
    let e = LoopDenoiser::new(denoiser(""), LoopConfig::with_refresh(0)).unwrap_err();
    assert!(e.to_string().contains("loop_refresh"));
    let mut lm = LoopDenoiser::new(denoiser(""), LoopConfig::with_refresh(3)).unwrap();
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

/// A loop config from a filter config's TOML (its loop keys).
fn looped(toml: &str) -> LoopDenoiser {
    LoopDenoiser::from_denoiser(denoiser(toml)).unwrap()
}

#[test]
fn rotation_filters_one_translation_per_frame_in_turn() {
    // with matches and σ̂ fresh on every frame, frame n is the per-frame filter with the one
    // translation n mod 3, bit for bit
    let singles = [
        "translations = [0.0]\n",
        "translations = [0.25]\n",
        "translations = [0.5]\n",
    ];
    for extra in ["", "noise = \"gat\"\n", "basis = \"dct\"\n"] {
        let mut lm = looped(&format!("loop_rotate = true\n{extra}"));
        assert!(lm.config().rotate && lm.config().refresh == 1);
        for t in 0..7u64 {
            let f = frame(48, 48, t as f64, 400 + t);
            let want = denoiser(&format!("{}{extra}", singles[(t % 3) as usize]))
                .denoise(f.view())
                .unwrap();
            let got = lm.denoise(f.view()).unwrap();
            assert_eq!(bits(&got.frame), bits(&want.frame), "{extra:?} frame {t}");
            assert_eq!(got.sigma.to_bits(), want.sigma.to_bits());
        }
    }
}

#[test]
fn rotated_matches_are_reused_while_young_and_sigma_has_its_own_interval() {
    // refresh 4 with 3 translations: translation i is matched at its first use and reused at
    // the next (3 frames later, younger than 4), matched again at the one after (6 frames)
    let toml = "loop_rotate = true\nloop_refresh = 4\nloop_sigma_refresh = 5\n";
    let mut lm = looped(toml);
    let reference = denoiser("");
    let mut sigmas = Vec::new();
    for t in 0..12u64 {
        let f = frame(48, 48, t as f64, 500 + t);
        let got = lm.denoise(f.view()).unwrap();
        let per_frame = reference.denoise(f.view()).unwrap().sigma;
        if t % 5 == 0 {
            assert_eq!(got.sigma.to_bits(), per_frame.to_bits(), "σ̂ refresh at {t}");
        } else {
            assert_eq!(
                got.sigma.to_bits(),
                sigmas[(t - t % 5) as usize],
                "kept σ̂ at {t}"
            );
        }
        sigmas.push(got.sigma.to_bits());
        // a frame whose translation was matched on this frame and whose σ̂ is fresh is the
        // single-translation filter
        let matched_here = (t / 3) % 2 == 0;
        if matched_here && t % 5 == 0 {
            let one = [
                "translations = [0.0]\n",
                "translations = [0.25]\n",
                "translations = [0.5]\n",
            ];
            let want = denoiser(one[(t % 3) as usize]).denoise(f.view()).unwrap();
            assert_eq!(bits(&got.frame), bits(&want.frame), "frame {t}");
        }
    }
}

/// A static four-pupil signal (e-), and that signal plus fresh white noise of σ `sd`.
fn static_signal(h: usize, w: usize) -> Array2<f32> {
    let centres = [(0.27, 0.27), (0.27, 0.73), (0.73, 0.73), (0.73, 0.27)];
    Array2::from_shape_fn((h, w), |(r, c)| {
        let (y, x) = (r as f64 / h as f64, c as f64 / w as f64);
        let inside = |(cy, cx): &(f64, f64)| ((y - cy).powi(2) + (x - cx).powi(2)) < 0.04;
        let level = 30.0 * (1.0 + 0.3 * (9.0 * x).sin() * (7.0 * y).cos());
        (centres.iter().filter(|c| inside(c)).count() as f64 * level) as f32
    })
}

fn noisy(signal: &Array2<f32>, sd: f64, seed: u64) -> Array2<f32> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let n = Normal::new(0.0, sd).unwrap();
    signal.mapv(|s| s + n.sample(&mut rng) as f32)
}

fn rms(a: &Array2<f32>, b: &Array2<f32>) -> f64 {
    let s: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    (s / a.len() as f64).sqrt()
}

#[test]
fn temporal_groups_start_spatial_and_use_the_history() {
    let signal = static_signal(48, 48);
    for (l, p) in [(1usize, 8usize), (3, 4), (1, 4), (3, 2)] {
        let toml = format!("temporal = {l}\ntemporal_positions = {p}\nsigma = 3.0\n");
        let mut lm = looped(&toml);
        assert_eq!(
            (lm.config().temporal, lm.config().temporal_positions),
            (l, p)
        );
        let spatial = denoiser("sigma = 3.0\n");
        let (mut err_t, mut err_s) = (0.0, 0.0);
        for t in 0..(l as u64 + 12) {
            let f = noisy(&signal, 3.0, 600 + t);
            let got = lm.denoise(f.view()).unwrap();
            let want = spatial.denoise(f.view()).unwrap();
            if (t as usize) < l {
                // no history yet: spatial groups, the per-frame filter's bits
                assert_eq!(bits(&got.frame), bits(&want.frame), "L {l} frame {t}");
            } else {
                assert_ne!(bits(&got.frame), bits(&want.frame), "L {l} frame {t}");
                err_t += rms(&got.frame, &signal);
                err_s += rms(&want.frame, &signal);
            }
        }
        // a static scene with fresh noise: blocks of earlier frames at the same place carry the
        // same signal, so the spatio-temporal groups denoise it better than spatial ones
        // (measured: 0.92, 0.89, 0.96, 0.97 of the spatial filter's error for these four)
        assert!(
            err_t < 0.98 * err_s,
            "L {l} P {p}: {err_t} vs spatial {err_s}"
        );
    }
}

#[test]
fn temporal_groups_ignore_a_shuffled_past_only_through_their_weights() {
    // the current frame's output depends on the history (it is in the groups) ...
    let signal = static_signal(48, 48);
    let run = |past_seed: u64| {
        let mut lm = looped("temporal = 1\nsigma = 3.0\n");
        lm.denoise(noisy(&signal, 3.0, past_seed).view()).unwrap();
        lm.denoise(noisy(&signal, 3.0, 99).view()).unwrap().frame
    };
    let (a, b) = (run(1), run(2));
    assert_ne!(bits(&a), bits(&b));
    // ... but only as side information: the output stays an estimate of the current frame
    let now = noisy(&signal, 3.0, 99);
    assert!(rms(&a, &now) < 3.0 && rms(&b, &now) < 3.0);
}

#[test]
fn loop_variants_give_the_same_bits_at_one_and_two_threads() {
    for toml in [
        "loop_refresh = 4\n",
        "loop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20\n",
        "temporal = 1\n",
        "temporal = 3\nloop_refresh = 2\nnoise = \"gat\"\n",
        "temporal = 1\nloop_rotate = true\nbasis = \"dct\"\n",
    ] {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut lm = looped(toml);
                (0..9u64)
                    .flat_map(|t| {
                        bits(
                            &lm.denoise(frame(48, 48, t as f64, 700 + t).view())
                                .unwrap()
                                .frame,
                        )
                    })
                    .collect::<Vec<u32>>()
            })
        };
        assert_eq!(run(1), run(2), "{toml:?}");
    }
}

#[test]
fn temporal_and_loop_keys_are_checked() {
    let err = |toml: &str| {
        tetrad_denoise::DenoiseConfig::from_toml_str(toml)
            .unwrap_err()
            .to_string()
    };
    assert!(err("temporal = 0\n").contains("'temporal'"));
    assert!(err("temporal = 16\n").contains("'temporal'"));
    assert!(err("temporal = 1\nblock = 4\ngroup_size = 8\nlevels = 2\n").contains("block = 8"));
    assert!(err("temporal = 1\ntemporal_positions = 9\n").contains("'temporal_positions'"));
    assert!(err("temporal_positions = 2\n").contains("needs `temporal`"));
    assert!(err("loop_sigma_refresh = 0\n").contains("'loop_sigma_refresh'"));
    let e = LoopDenoiser::new(
        denoiser(""),
        LoopConfig {
            temporal: 1,
            temporal_positions: 8,
            ..LoopConfig::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("'temporal'"), "{e}");
    let c = tetrad_denoise::DenoiseConfig::from_toml_str("temporal = 3\n").unwrap();
    let lc = c.loop_config().unwrap();
    assert_eq!(
        (
            lc.refresh,
            lc.sigma_refresh,
            lc.temporal,
            lc.temporal_positions
        ),
        (1, 1, 3, 4)
    );
    assert_eq!(lc.spatial_matches(16), 4);
    assert!(
        tetrad_denoise::DenoiseConfig::default()
            .loop_config()
            .is_none()
    );
}

#[test]
fn frames_of_240_pixels_give_the_same_bits_at_one_two_and_four_threads() {
    // an ELT-size frame (240², where aggregation runs in bands of rows on the pool): the
    // per-frame filter and the loop mode on the pool (`set_parallel`) against one thread and
    // against the loop mode on the calling thread
    let frames: Vec<Array2<f32>> = (0..4u64)
        .map(|t| pupil_frame(240, 240, 20.0, 0.05 * t as f64, 900 + t))
        .collect();
    let toml = "loop_rotate = true\nloop_refresh = 2\nloop_sigma_refresh = 3\n";
    let run = |threads: usize, parallel: bool| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let den = denoiser("");
            let per_frame = bits(&den.denoise(frames[0].view()).unwrap().frame);
            let mut lm = looped(toml);
            lm.set_parallel(parallel);
            assert_eq!(lm.parallel(), parallel);
            let series: Vec<u32> = frames
                .iter()
                .flat_map(|f| bits(&lm.denoise(f.view()).unwrap().frame))
                .collect();
            (per_frame, series)
        })
    };
    let one = run(1, false);
    assert!(one.0.iter().any(|&b| f32::from_bits(b) > 1.0));
    for threads in [1, 2, 4] {
        assert_eq!(run(threads, true), one, "{threads} threads");
    }
}
