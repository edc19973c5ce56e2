//! Boiling turbulence (`atmosphere.boiling`, `atmosphere.layers[i].boiling`): the statistics stay
//! von Kármán, the band's temporal correlation follows the memory, a memory of 1 is today's
//! frozen flow number for number, bad values and repeating screens are errors naming the key,
//! and the same seed gives the same fields.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use tetrad_sim::optics::atmosphere::{
    Atmosphere, AtmosphereConfig, Layer, R0_WAVELENGTH, boiling_grid, von_karman_psd,
    von_karman_structure_function,
};
use tetrad_sim::{ModalBasisConfig, NoProcessing, ScaoConfig, System, preset};

fn vlt() -> ScaoConfig {
    ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap()
}

/// OPD → phase at 500 nm.
const K: f64 = 2.0 * std::f64::consts::PI / R0_WAVELENGTH;

/// Phase structure function (rad², mean of the x and y increments) of an `n × n` OPD at
/// `lags` pixels: over the pupil (`periodic` false) or around a periodic screen.
fn structure_function(p: &[f64], n: usize, lags: &[usize], periodic: bool) -> Vec<f64> {
    lags.iter()
        .map(|&lag| {
            let (mut acc, mut count) = (0.0, 0usize);
            for i in 0..n {
                for j in 0..n {
                    let (jx, iy) = (j + lag, i + lag);
                    if periodic {
                        let px = p[i * n + jx % n];
                        let py = p[(iy % n) * n + j];
                        acc +=
                            ((px - p[i * n + j]) * K).powi(2) + ((py - p[i * n + j]) * K).powi(2);
                        count += 2;
                    } else {
                        if jx < n {
                            acc += ((p[i * n + jx] - p[i * n + j]) * K).powi(2);
                            count += 1;
                        }
                        if iy < n {
                            acc += ((p[iy * n + j] - p[i * n + j]) * K).powi(2);
                            count += 1;
                        }
                    }
                }
            }
            acc / count as f64
        })
        .collect()
}

/// Mean and standard error of the mean over the rows of `v`, per column.
fn mean_se(v: &[Vec<f64>], col: usize) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().map(|r| r[col]).sum::<f64>() / n;
    let var = v.iter().map(|r| (r[col] - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

#[test]
fn structure_function_stays_von_karman_at_t0_and_after_10_s() {
    // the vlt-paper atmosphere (5 layers, 51.2 m screens at 0.05 m, 80 px pupil at 0.1 m) with
    // a memory of 0.99 per ms: after 10 s the band is B to within 0.99^10000 ≈ 1e-44
    let cfg = vlt();
    let (n, dx, f) = (
        cfg.telescope.resolution,
        cfg.telescope.pixel(),
        cfg.telescope.frequency,
    );
    let (r0, l0) = (cfg.atmosphere.r0, cfg.atmosphere.l0);
    let frozen_cfg = cfg.atmosphere.clone();
    let mut boiling_cfg = frozen_cfg.clone();
    boiling_cfg.boiling = 0.99;
    let lags = [2usize, 5, 10, 20];
    let (seeds, burn, snapshots, gap) = (8u64, 10_000usize, 60usize, 50usize);
    let m = frozen_cfg.screen_pixels;
    // per seed: D at t = 0 (the whole periodic screens at the pupil sampling), D of the boiled
    // pupil after 10 s, D of the frozen pupil at the same times
    let per_seed: Vec<[Vec<f64>; 3]> = (0..seeds)
        .into_par_iter()
        .map(|s| {
            let seed = 7_000 + s;
            let frozen = Atmosphere::new(frozen_cfg.clone(), dx, seed);
            let mut boiled =
                Atmosphere::for_loop(boiling_cfg.clone(), dx, seed, n, 1.0 / f).unwrap();
            assert!(boiled.boils());
            // t = 0: the boiled field is the frozen one, F_rest + F_band = F to rounding
            let (mut a, mut b) = (vec![0.0; n * n], vec![0.0; n * n]);
            boiled.opd_into(0.0, n, &mut a);
            frozen.opd_into(0.0, n, &mut b);
            let rms = (b.iter().map(|v| v * v).sum::<f64>() / (n * n) as f64).sqrt();
            let diff = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(diff <= 1e-12 * rms, "seed {seed}: {diff} vs rms {rms}");
            let mut full = vec![0.0; m * m];
            frozen.opd_into(0.0, m, &mut full);
            let d0 = structure_function(&full, m, &lags, true);
            for _ in 0..burn {
                boiled.advance();
            }
            let (mut db, mut df) = (vec![0.0; lags.len()], vec![0.0; lags.len()]);
            for _ in 0..snapshots {
                for _ in 0..gap {
                    boiled.advance();
                }
                let t = boiled.step() as f64 / f;
                boiled.opd_into(t, n, &mut a);
                frozen.opd_into(t, n, &mut b);
                let (sa, sb) = (
                    structure_function(&a, n, &lags, false),
                    structure_function(&b, n, &lags, false),
                );
                for l in 0..lags.len() {
                    db[l] += sa[l] / snapshots as f64;
                    df[l] += sb[l] / snapshots as f64;
                }
            }
            [d0, db, df]
        })
        .collect();
    let pick = |k: usize| per_seed.iter().map(|d| d[k].clone()).collect::<Vec<_>>();
    let (d0, db, df) = (pick(0), pick(1), pick(2));
    let ratio: Vec<Vec<f64>> = db
        .iter()
        .zip(&df)
        .map(|(b, f)| b.iter().zip(f).map(|(x, y)| x / y).collect())
        .collect();
    for (l, &lag) in lags.iter().enumerate() {
        let r = lag as f64 * dx;
        let vk = von_karman_structure_function(r, r0, l0);
        let ((m0, s0), (mb, sb), (mf, sf), (mr, sr)) = (
            mean_se(&d0, l),
            mean_se(&db, l),
            mean_se(&df, l),
            mean_se(&ratio, l),
        );
        let pc = |x: f64| 100.0 * (x / vk - 1.0);
        eprintln!(
            "r = {r:.1} m: von Kármán {vk:.2} rad²; t = 0 {:+.2} ± {:.2} %; boiled after 10 s \
             {:+.2} ± {:.2} % (vs t = 0 {:+.2} %); frozen at the same times {:+.2} ± {:.2} % \
             (boiled / frozen {:+.2} ± {:.2} %)",
            pc(m0),
            100.0 * s0 / vk,
            pc(mb),
            100.0 * sb / vk,
            100.0 * (mb / m0 - 1.0),
            pc(mf),
            100.0 * sf / vk,
            100.0 * (mr - 1.0),
            100.0 * sr,
        );
        assert!(pc(m0).abs() < 3.0, "t = 0, r = {r} m: {m0} vs {vk}");
        assert!(pc(mb).abs() < 3.0, "after 10 s, r = {r} m: {mb} vs {vk}");
    }
}

/// A single layer of the whole Cn², wind 0, memory `a` per ms.
fn still_layer(a: f64) -> AtmosphereConfig {
    let mut c = vlt().atmosphere;
    c.layers = vec![Layer {
        altitude: 0.0,
        cn2_fraction: 1.0,
        wind_speed: 0.0,
        wind_direction_deg: 0.0,
        boiling: None,
    }];
    c.boiling = a;
    c
}

/// The stationary variance (m² of OPD) of the boiling field of one layer of the whole Cn²: the
/// von Kármán spectrum summed over the band 1/(N_b·dx) ≤ |f| ≤ 1/(4·dx) of the N_b grid.
fn band_variance(n: usize, dx: f64, r0: f64, l0: f64) -> f64 {
    let nb = boiling_grid(n);
    let df = 1.0 / (nb as f64 * dx);
    let hi = nb as f64 / 4.0;
    let k = hi as i64;
    let mut v = 0.0;
    for r in -k..=k {
        for c in -k..=k {
            let q = (r * r + c * c) as f64;
            if q >= 1.0 && q <= hi * hi * (1.0 + 1e-12) {
                v += von_karman_psd(q.sqrt() * df, r0, l0) * df * df;
            }
        }
    }
    v / (K * K)
}

#[test]
fn temporal_correlation_of_the_band_follows_the_memory() {
    // wind 0: F_rest stands still, so opd(t + τ) − opd(t) is the band's increment, whose mean
    // square is 2V(1 − ρ(τ)) with V the band's variance; after a burn-in of 3/(1 − a) steps the
    // band is B (stationary, V from the spectrum), and ρ(τ) must be a^τ
    let cfg = vlt();
    let (n, dx) = (cfg.telescope.resolution, cfg.telescope.pixel());
    let v = band_variance(n, dx, cfg.atmosphere.r0, cfg.atmosphere.l0);
    assert_eq!(boiling_grid(n), 128);
    eprintln!("stationary band variance {:.1} rad² at 500 nm", v * K * K);
    // (memory, lags, steps measured per seed, snapshot stride)
    for (a, lags, window, every) in [
        (0.99, [1usize, 10, 50, 100], 5_000usize, 1usize),
        (0.999, [10, 100, 500, 1000], 12_000, 10),
    ] {
        let burn = (3.0 / (1.0 - a)) as usize;
        let seeds = 6u64;
        let per_seed: Vec<Vec<f64>> = (0..seeds)
            .into_par_iter()
            .map(|s| {
                let mut atm = Atmosphere::for_loop(still_layer(a), dx, 500 + s, n, 1e-3).unwrap();
                for _ in 0..burn {
                    atm.advance();
                }
                let depth = lags.iter().max().unwrap() / every + 1;
                let mut history: VecDeque<Vec<f64>> = VecDeque::with_capacity(depth + 1);
                let (mut acc, mut count) = (vec![0.0; lags.len()], vec![0usize; lags.len()]);
                for step in 0..window {
                    if step % every == 0 {
                        let mut out = vec![0.0; n * n];
                        atm.opd_into(atm.step() as f64 * 1e-3, n, &mut out);
                        history.push_front(out);
                        history.truncate(depth);
                        for (l, &lag) in lags.iter().enumerate() {
                            if let Some(old) = history.get(lag / every) {
                                let d: f64 = history[0]
                                    .iter()
                                    .zip(old)
                                    .map(|(x, y)| (x - y).powi(2))
                                    .sum();
                                acc[l] += d / (n * n) as f64;
                                count[l] += 1;
                            }
                        }
                    }
                    atm.advance();
                }
                (0..lags.len())
                    .map(|l| 1.0 - acc[l] / count[l] as f64 / (2.0 * v))
                    .collect()
            })
            .collect();
        for (l, &lag) in lags.iter().enumerate() {
            let (rho, se) = mean_se(&per_seed, l);
            let want = a.powi(lag as i32);
            eprintln!(
                "a = {a}, τ = {lag} ms: ρ = {rho:.4} ± {se:.4}, a^τ = {want:.4} ({:+.1} σ)",
                (rho - want) / se
            );
            // within sampling error: 4 standard errors (of 6 seeds), and at least 1e-3
            assert!(
                (rho - want).abs() < (4.0 * se).max(1e-3),
                "a = {a}, τ = {lag}: {rho} ± {se} vs {want}"
            );
        }
    }
}

#[test]
fn the_boiling_band_moves_with_the_wind() {
    // 20 m/s for 25 ms is 5 pupil pixels, 10 screen pixels: the frozen part at t + τ is the one
    // at t shifted by 5 pixels, with the same bilinear weights, so in the wind's frame the
    // increment is the band's alone and its correlation must be a^τ; a boiling field moving the
    // other way (or not at all) would give the band's correlation over 1 m (0.5 m) times that,
    // about 0.6 (0.7) instead of 0.78
    let cfg = vlt();
    let (n, dx) = (cfg.telescope.resolution, cfg.telescope.pixel());
    let v = band_variance(n, dx, cfg.atmosphere.r0, cfg.atmosphere.l0);
    let (a, lag, shift) = (0.99, 25usize, 5usize);
    for direction in [0.0, 90.0] {
        let mut c = still_layer(a);
        c.layers[0].wind_speed = 20.0;
        c.layers[0].wind_direction_deg = direction;
        let per_seed: Vec<Vec<f64>> = (0..8u64)
            .into_par_iter()
            .map(|s| {
                let mut atm = Atmosphere::for_loop(c.clone(), dx, 900 + s, n, 1e-3).unwrap();
                for _ in 0..300 {
                    atm.advance();
                }
                let mut history: VecDeque<Vec<f64>> = VecDeque::new();
                let (mut acc, mut count) = (0.0, 0usize);
                for _ in 0..1_000 {
                    let mut out = vec![0.0; n * n];
                    atm.opd_into(atm.step() as f64 * 1e-3, n, &mut out);
                    history.push_front(out);
                    history.truncate(lag + 1);
                    if let Some(old) = history.get(lag) {
                        let new = &history[0];
                        for i in 0..n - shift {
                            for j in 0..n - shift {
                                let (now, then) = if direction == 0.0 {
                                    (new[i * n + j], old[i * n + j + shift])
                                } else {
                                    (new[i * n + j], old[(i + shift) * n + j])
                                };
                                acc += (now - then).powi(2);
                                count += 1;
                            }
                        }
                    }
                    atm.advance();
                }
                vec![1.0 - acc / count as f64 / (2.0 * v)]
            })
            .collect();
        let (rho, se) = mean_se(&per_seed, 0);
        let want = a.powi(lag as i32);
        eprintln!(
            "wind 20 m/s towards {direction}°, τ = {lag} ms, in the wind's frame: ρ = {rho:.4} ± \
             {se:.4}, a^τ = {want:.4}"
        );
        // 4 standard errors (of 8 seeds), at least 0.01: far from the 0.6 to 0.7 of a band
        // that does not follow the wind
        assert!(
            (rho - want).abs() < (4.0 * se).max(0.01),
            "{direction}°: {rho} ± {se} vs {want}"
        );
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_memory_of_one_is_todays_frozen_flow_bit_for_bit() {
    let cfg = vlt();
    let (n, dx, f) = (
        cfg.telescope.resolution,
        cfg.telescope.pixel(),
        cfg.telescope.frequency,
    );
    let frozen = Atmosphere::new(cfg.atmosphere.clone(), dx, 3);
    let mut explicit = cfg.atmosphere.clone();
    explicit.boiling = 1.0;
    explicit.layers[2].boiling = Some(1.0);
    let mut mixed_frozen = cfg.atmosphere.clone();
    mixed_frozen.layers[0].cn2_fraction = 0.0;
    // layer 0 boils but weighs nothing: its pair partner (layer 1, the other half of the same
    // FFT) and the other layers must be untouched
    let mut mixed = mixed_frozen.clone();
    mixed.layers[0].boiling = Some(0.9);
    let reference_mixed = Atmosphere::new(mixed_frozen, dx, 3);
    let mut atms: Vec<Atmosphere> = [cfg.atmosphere.clone(), explicit, mixed]
        .into_iter()
        .map(|c| Atmosphere::for_loop(c, dx, 3, n, 1.0 / f).unwrap())
        .collect();
    assert!(!atms[0].boils() && !atms[1].boils() && atms[2].boils());
    let (mut want, mut got) = (vec![0.0; n * n], vec![0.0; n * n]);
    for step in 0..1200usize {
        if [0, 1, 7, 250, 1199].contains(&step) {
            let t = step as f64 / f;
            frozen.opd_into(t, n, &mut want);
            for atm in &atms[..2] {
                atm.opd_into(t, n, &mut got);
                assert_eq!(bits(&got), bits(&want), "step {step}");
            }
            reference_mixed.opd_into(t, n, &mut want);
            atms[2].opd_into(t, n, &mut got);
            assert_eq!(bits(&got), bits(&want), "step {step}, mixed");
        }
        for atm in &mut atms {
            atm.advance();
        }
    }
    // the keys stay out of the config's text at their defaults (run hashes unchanged)
    let text = toml::to_string(&cfg).unwrap();
    assert!(
        !text.contains("boiling") && !text.contains("allow_repeat"),
        "{text}"
    );
    let mut c = cfg.clone();
    c.atmosphere.boiling = 0.99;
    c.atmosphere.layers[1].boiling = Some(0.95);
    c.atmosphere.allow_repeat = true;
    let text = toml::to_string(&c).unwrap();
    assert!(text.contains("boiling = 0.99") && text.contains("allow_repeat = true"));
    assert_eq!(ScaoConfig::from_toml_str(&text).unwrap(), c);
}

#[test]
fn bad_memories_and_repeating_screens_are_errors_naming_the_key() {
    let dx = vlt().telescope.pixel();
    for a in [0.0, -0.5, 1.5, f64::NAN, f64::INFINITY] {
        let mut c = vlt();
        c.atmosphere.boiling = a;
        let err = c.validate().expect_err("bad memory").to_string();
        assert!(
            err.contains("'atmosphere.boiling'") && err.contains("(0, 1]"),
            "{err}"
        );
        let err = Atmosphere::for_loop(c.atmosphere.clone(), dx, 1, 80, 1e-3)
            .expect_err("bad memory")
            .to_string();
        assert!(err.contains("'atmosphere.boiling'"), "{err}");
        let mut c = vlt();
        c.atmosphere.layers[3].boiling = Some(a);
        let err = c.validate().expect_err("bad layer memory").to_string();
        assert!(err.contains("'atmosphere.layers[3].boiling'"), "{err}");
        assert!(err.contains(&format!("got {a}")), "{err}");
    }
    // 20 m/s × 1.2 s + 8 m = 32 m ≤ 51.2 m; the limit is 2160 steps (43.2 m + 8 m)
    let mut c = vlt();
    c.validate().unwrap();
    c.run.iterations = 2160;
    c.validate().unwrap();
    c.run.iterations = 3000;
    let err = c.validate().expect_err("repeats").to_string();
    eprintln!("{err}");
    for part in [
        "'atmosphere.screen_pixels'",
        "layer 4",
        "68.0 m",
        "51.2 m",
        "screen_pixels ≥ 680",
        "atmosphere.allow_repeat = true",
    ] {
        assert!(err.contains(part), "{part}: {err}");
    }
    c.atmosphere.screen_pixels = 680;
    c.validate().unwrap();
    c.atmosphere.screen_pixels = 679;
    assert!(c.validate().is_err());
    c.atmosphere.allow_repeat = true;
    c.validate().unwrap();
    c.atmosphere.layers[0].wind_speed = f64::NAN;
    let err = c.validate().expect_err("NaN wind").to_string();
    assert!(err.contains("'atmosphere.layers[0].wind_speed'"), "{err}");
    let parsed = ScaoConfig::from_toml_str(
        &preset("vlt-paper")
            .unwrap()
            .replace("oversampling = 2", "oversampling = 2\nboiling = 2.0"),
    )
    .unwrap();
    let err = System::new(parsed).err().expect("an error").to_string();
    assert!(err.contains("'atmosphere.boiling'"), "{err}");
}

#[test]
fn the_same_seed_gives_the_same_fields() {
    let mut cfg = vlt();
    let (n, dx, f) = (
        cfg.telescope.resolution,
        cfg.telescope.pixel(),
        cfg.telescope.frequency,
    );
    cfg.atmosphere.boiling = 0.98;
    cfg.atmosphere.layers[4].boiling = Some(0.9);
    let make = |seed| Atmosphere::for_loop(cfg.atmosphere.clone(), dx, seed, n, 1.0 / f).unwrap();
    let (mut a, mut b, mut other) = (make(11), make(11), make(12));
    for _ in 0..100 {
        a.advance();
        b.advance();
        other.advance();
    }
    let mut c = a.clone();
    for _ in 0..200 {
        a.advance();
        b.advance();
        c.advance();
        other.advance();
    }
    let field = |atm: &Atmosphere| {
        let mut out = vec![0.0; n * n];
        atm.opd_into(atm.step() as f64 / f, n, &mut out);
        out
    };
    assert_eq!(a.step(), 300);
    assert_eq!(bits(&field(&a)), bits(&field(&b)));
    assert_eq!(bits(&field(&a)), bits(&field(&c)));
    assert_ne!(bits(&field(&a)), bits(&field(&other)));
    // and the loop: the same run twice (on 1 and on 2 threads) gives the same numbers, which
    // differ from frozen flow's once the band has evolved
    let mut cfg = vlt();
    cfg.control.modal_basis = ModalBasisConfig::File {
        path: Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/oopao-vlt/M2C_KL.npy"),
    };
    cfg.run.iterations = 30;
    cfg.run.discard = 5;
    cfg.atmosphere.boiling = 0.95;
    let mut sys = System::new(cfg).unwrap();
    let on = |threads: usize, sys: &System| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| sys.run(&mut NoProcessing, |_| {}).unwrap())
    };
    let (r1, r2) = (on(1, &sys), on(2, &sys));
    assert_eq!(r1.residual_rms_nm_per_step, r2.residual_rms_nm_per_step);
    sys.config.atmosphere.boiling = 1.0;
    let frozen = on(2, &sys);
    let (b, z) = (
        &r1.residual_rms_nm_per_step,
        &frozen.residual_rms_nm_per_step,
    );
    assert!((b[0] - z[0]).abs() < 1e-9 * z[0], "{} vs {}", b[0], z[0]);
    assert!(b[29] != z[29]);
}

/// The cost of boiling per loop step: the vlt-paper atmosphere with a memory of 0.99 on its 5
/// layers against frozen flow, and the loop step itself (`cargo test --release -p tetrad-sim
/// --test boiling -- --ignored --nocapture`; no threshold: it prints).
#[test]
#[ignore = "timing: run on its own with --ignored --nocapture"]
fn boiling_cost_per_step() {
    let cfg = vlt();
    let (n, dx, f) = (
        cfg.telescope.resolution,
        cfg.telescope.pixel(),
        cfg.telescope.frequency,
    );
    let frozen = Atmosphere::new(cfg.atmosphere.clone(), dx, 1);
    let mut bc = cfg.atmosphere.clone();
    bc.boiling = 0.99;
    let t0 = Instant::now();
    let mut boiled = Atmosphere::for_loop(bc, dx, 1, n, 1.0 / f).unwrap();
    let build = t0.elapsed().as_secs_f64();
    // blocks of 100 steps: the median and the fastest block (the least disturbed by other
    // load on the machine)
    let (blocks, per_block) = (30, 100);
    let mut out = vec![0.0; n * n];
    let mut times: [Vec<f64>; 3] = Default::default();
    for block in 0..blocks {
        let (mut t_frozen, mut t_boiled, mut t_advance) = (0.0, 0.0, 0.0);
        for s in block * per_block..(block + 1) * per_block {
            let t = s as f64 / f;
            let c = Instant::now();
            frozen.opd_into(t, n, &mut out);
            t_frozen += c.elapsed().as_secs_f64();
            let c = Instant::now();
            boiled.opd_into(t, n, &mut out);
            t_boiled += c.elapsed().as_secs_f64();
            let c = Instant::now();
            boiled.advance();
            t_advance += c.elapsed().as_secs_f64();
        }
        for (v, x) in times.iter_mut().zip([t_frozen, t_boiled, t_advance]) {
            v.push(1e3 * x / per_block as f64);
        }
    }
    let added: Vec<f64> = (0..blocks)
        .map(|i| times[1][i] + times[2][i] - times[0][i])
        .collect();
    let stats = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2], v[0])
    };
    let [(fm, fl), (bm, bl), (am, al), (dm, dl)] =
        [&times[0], &times[1], &times[2], &added].map(|v| stats(v));
    eprintln!(
        "build {build:.2} s; ms per step, median (fastest) of {blocks} blocks of {per_block}: \
         frozen opd_into {fm:.3} ({fl:.3}), boiling opd_into {bm:.3} ({bl:.3}), advance \
         {am:.3} ({al:.3}): added {dm:.3} ({dl:.3})"
    );
    // the loop step, frozen and boiling (median of 400 steps each, in turn)
    let mut cfg = vlt();
    cfg.control.modal_basis = ModalBasisConfig::File {
        path: Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/oopao-vlt/M2C_KL.npy"),
    };
    cfg.run.iterations = 400;
    cfg.run.discard = 10;
    let mut sys = System::new(cfg).unwrap();
    for round in 0..3 {
        for a in [1.0, 0.99] {
            sys.config.atmosphere.boiling = a;
            let r = sys.run(&mut NoProcessing, |_| {}).unwrap();
            eprintln!(
                "round {round}: loop step, memory {a}: {:.3} ms (median)",
                r.ms_per_iteration_median
            );
        }
    }
}
