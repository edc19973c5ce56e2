//! Detector effects beyond photon and read noise: EMCCD gain with its excess noise, dark
//! current, sky background, hot and dead pixels, ADC quantisation. All default to off, and
//! with every effect off the random draws and the frames are exactly those of the plain
//! photon + read-noise detector (same seed → same frames as before these keys existed).
//!
//! Per pixel, in this order:
//! 1. mean `μ = e + dark + background (+ hot_pixel_rate on hot pixels)` (e- per frame);
//! 2. photo-electrons `n ~ Poisson(μ)` (when `photon_noise`);
//! 3. EM register (`em_gain` G > 1): `Gamma(n, G)` electrons (the continuous limit of the
//!    stochastic multiplication, excess-noise factor F² = 2 at high gain);
//! 4. read noise `N(0, ron²)` at the output amplifier (rounded to whole electrons when
//!    `round_read_noise`), then division by G: frames are in photo-electron units, so the
//!    effective read noise is `ron/G`;
//! 5. ADC (`adc_step` > 0, e- per ADU at the amplifier): rounded to the step and clipped to
//!    `[−2^(bits−1), 2^(bits−1) − 1]` ADU;
//! 6. calibration: the mean dark + background (`dark + background`, not the hot-pixel excess)
//!    is subtracted, as a reduction pipeline subtracts its dark and sky frames;
//! 7. dead pixels read exactly 0.
//!
//! Hot and dead pixel positions are drawn once per run from their own generator seeded with
//! `noise_seed` (so the photon and read noise draws do not move when they are switched on):
//! see [`defect_map`].

use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Gamma, Normal, Poisson};
use rand_pcg::Pcg64Mcg;

use serde::{Deserialize, Serialize};

/// Detector parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Gaussian read-out noise (e- RMS).
    pub ron: f64,
    /// Round the read noise to whole electrons, as OOPAO does (variance 1.083 e-² at 1 e-).
    pub round_read_noise: bool,
    /// Poisson photon noise.
    pub photon_noise: bool,
    /// EMCCD multiplication gain G (1 = no EM register; see [`crate::detector`]).
    #[serde(default = "one")]
    pub em_gain: f64,
    /// Dark current (e- per pixel per frame); its mean is subtracted, its shot noise stays.
    #[serde(default)]
    pub dark_current: f64,
    /// Sky background (e- per pixel per frame); subtracted like the dark.
    #[serde(default)]
    pub background: f64,
    /// Number of hot pixels (positions drawn from the noise seed).
    #[serde(default)]
    pub hot_pixels: usize,
    /// Extra dark current of a hot pixel (e- per frame, not subtracted).
    #[serde(default = "default_hot_rate")]
    pub hot_pixel_rate: f64,
    /// Number of dead pixels (read 0).
    #[serde(default)]
    pub dead_pixels: usize,
    /// ADC step in e- per ADU at the amplifier (0 = no quantisation).
    #[serde(default)]
    pub adc_step: f64,
    /// ADC bits (signed range).
    #[serde(default = "default_adc_bits")]
    pub adc_bits: u32,
}

fn one() -> f64 {
    1.0
}
fn default_hot_rate() -> f64 {
    200.0
}
fn default_adc_bits() -> u32 {
    16
}

/// Kind of a defective pixel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Defect {
    /// Working pixel.
    Good,
    /// Extra dark current `hot_pixel_rate`.
    Hot,
    /// Reads 0.
    Dead,
}

/// The hot and dead pixels of a `d × d` detector, row-major, drawn from `seed` (distinct
/// positions; hot first, then dead).
pub fn defect_map(cfg: &DetectorConfig, d: usize, seed: u64) -> Vec<Defect> {
    let mut map = vec![Defect::Good; d * d];
    let want = cfg.hot_pixels + cfg.dead_pixels;
    if want == 0 {
        return map;
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0xDEFE_C7ED_0000_0001);
    let mut placed = 0;
    while placed < want.min(d * d) {
        let p = rng.random_range(0..d * d);
        if map[p] == Defect::Good {
            map[p] = if placed < cfg.hot_pixels {
                Defect::Hot
            } else {
                Defect::Dead
            };
            placed += 1;
        }
    }
    map
}

/// Read one pixel of expected signal `e` (e-) with defect `defect`.
/// The variance (e-², in the frame's photo-electron units) of a working pixel of expected
/// signal `signal` e- per frame, as the loop's detector draws it (module docs): the shot noise
/// of the signal, dark and background (Poisson; through an EM register `Gamma(n, G)/G`, so
/// with photon noise the excess factor F² = 2), the read noise at the amplifier divided by G
/// (the variance of the rounded normal when `round_read_noise`) and the ADC step's Δ²/12
/// divided by G². The Fisher information of a frame ([`crate::bounds`]) weighs each pixel by it.
pub fn pixel_variance(cfg: &DetectorConfig, signal: f64) -> f64 {
    let mean = signal.max(0.0) + cfg.dark_current + cfg.background;
    let em = cfg.em_gain > 1.0;
    let shot = match (cfg.photon_noise, em) {
        (true, true) => 2.0 * mean,
        (true, false) | (false, true) => mean,
        (false, false) => 0.0,
    };
    let ron2 = if cfg.ron <= 0.0 {
        0.0
    } else if cfg.round_read_noise {
        tetrad_noise::map::rounded_normal_variance(cfg.ron)
    } else {
        cfg.ron * cfg.ron
    };
    let quantisation = cfg.adc_step * cfg.adc_step / 12.0;
    let g2 = cfg.em_gain * cfg.em_gain;
    shot + (ron2 + quantisation) / g2
}

pub(crate) fn read_pixel(
    cfg: &DetectorConfig,
    e: f64,
    defect: Defect,
    rng: &mut Pcg64Mcg,
    ron: &Normal<f64>,
) -> f64 {
    let calibrated = cfg.dark_current + cfg.background;
    let mut extra = calibrated;
    if defect == Defect::Hot {
        extra += cfg.hot_pixel_rate;
    }
    let mean = if extra != 0.0 { e + extra } else { e };
    let mut v = if cfg.photon_noise && mean > 0.0 {
        Poisson::new(mean).map(|p| p.sample(rng)).unwrap_or(mean)
    } else {
        mean
    };
    let g = cfg.em_gain;
    if g > 1.0 {
        v = if v > 0.0 {
            Gamma::new(v, g).map(|d| d.sample(rng)).unwrap_or(v * g)
        } else {
            0.0
        };
    }
    if cfg.ron > 0.0 {
        let r: f64 = ron.sample(rng);
        v += if cfg.round_read_noise { r.round() } else { r };
    }
    if cfg.adc_step > 0.0 {
        let half = (1u64 << (cfg.adc_bits - 1)) as f64;
        let adu = (v / cfg.adc_step).round().clamp(-half, half - 1.0);
        v = adu * cfg.adc_step;
    }
    if g > 1.0 {
        v /= g;
    }
    if calibrated != 0.0 {
        v -= calibrated;
    }
    if defect == Defect::Dead {
        v = 0.0;
    }
    v
}

/// Check the detector keys; the error names the key.
pub(crate) fn validate(cfg: &DetectorConfig, pixels: usize) -> Result<(), (String, String)> {
    let nonneg = [
        ("detector.ron", cfg.ron),
        ("detector.dark_current", cfg.dark_current),
        ("detector.background", cfg.background),
        ("detector.hot_pixel_rate", cfg.hot_pixel_rate),
        ("detector.adc_step", cfg.adc_step),
    ];
    for (k, v) in nonneg {
        if !(v.is_finite() && v >= 0.0) {
            return Err((k.into(), format!("must be finite and ≥ 0, got {v}")));
        }
    }
    if !(cfg.em_gain.is_finite() && cfg.em_gain >= 1.0) {
        return Err((
            "detector.em_gain".into(),
            format!(
                "must be finite and ≥ 1 (1 = no EM register), got {}",
                cfg.em_gain
            ),
        ));
    }
    if !(1..=32).contains(&cfg.adc_bits) {
        return Err((
            "detector.adc_bits".into(),
            format!("must be in 1..=32, got {}", cfg.adc_bits),
        ));
    }
    if cfg.hot_pixels.saturating_add(cfg.dead_pixels) > pixels {
        return Err((
            "detector.hot_pixels".into(),
            format!(
                "{} hot + {} dead pixels on a detector of {pixels}",
                cfg.hot_pixels, cfg.dead_pixels
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> DetectorConfig {
        DetectorConfig {
            ron: 1.0,
            round_read_noise: true,
            photon_noise: true,
            em_gain: 1.0,
            dark_current: 0.0,
            background: 0.0,
            hot_pixels: 0,
            hot_pixel_rate: 200.0,
            dead_pixels: 0,
            adc_step: 0.0,
            adc_bits: 16,
        }
    }

    fn moments(cfg: &DetectorConfig, e: f64, n: usize) -> (f64, f64) {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let ron = Normal::new(0.0, cfg.ron).unwrap();
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let v = read_pixel(cfg, e, Defect::Good, &mut rng, &ron);
            s += v;
            s2 += v * v;
        }
        let m = s / n as f64;
        (m, s2 / n as f64 - m * m)
    }

    #[test]
    fn defaults_reproduce_the_plain_detector_draw_for_draw() {
        let cfg = base();
        let ron = Normal::new(0.0, 1.0).unwrap();
        let (mut a, mut b) = (Pcg64Mcg::seed_from_u64(5), Pcg64Mcg::seed_from_u64(5));
        for i in 0..2000 {
            let e = (i % 13) as f64 * 0.37;
            let got = read_pixel(&cfg, e, Defect::Good, &mut a, &ron);
            let mut want = if e > 0.0 {
                Poisson::new(e).unwrap().sample(&mut b)
            } else {
                e
            };
            let r: f64 = ron.sample(&mut b);
            want += r.round();
            assert_eq!(got.to_bits(), want.to_bits());
        }
    }

    #[test]
    fn emccd_excess_noise_dark_background_and_adc() {
        let n = 200_000;
        // EMCCD, G = 300, ron 30 e- at the output: mean e, variance ≈ 2e + (30/300)²
        let em = DetectorConfig {
            em_gain: 300.0,
            ron: 30.0,
            round_read_noise: false,
            ..base()
        };
        let (m, v) = moments(&em, 4.0, n);
        assert!((m - 4.0).abs() < 0.03, "{m}");
        let want = 2.0 * 4.0 + 0.01;
        assert!((v - want).abs() < 0.03 * want, "{v} vs {want}");
        // dark + background: subtracted in the mean, present in the variance
        let db = DetectorConfig {
            dark_current: 0.5,
            background: 1.5,
            round_read_noise: false,
            ..base()
        };
        let (m, v) = moments(&db, 3.0, n);
        assert!((m - 3.0).abs() < 0.02, "{m}");
        assert!((v - 6.0).abs() < 0.1, "{v}");
        // ADC: every value a multiple of the step
        let adc = DetectorConfig {
            adc_step: 2.0,
            ..base()
        };
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let ron = Normal::new(0.0, 1.0).unwrap();
        for _ in 0..1000 {
            let v = read_pixel(&adc, 5.0, Defect::Good, &mut rng, &ron);
            assert_eq!(v % 2.0, 0.0);
        }
        assert_eq!(read_pixel(&adc, 5.0, Defect::Dead, &mut rng, &ron), 0.0);
        assert!(read_pixel(&adc, 5.0, Defect::Hot, &mut rng, &ron) > 100.0);
    }

    #[test]
    fn defects_and_validation() {
        let cfg = DetectorConfig {
            hot_pixels: 5,
            dead_pixels: 3,
            ..base()
        };
        let m = defect_map(&cfg, 48, 7);
        assert_eq!(m.iter().filter(|d| **d == Defect::Hot).count(), 5);
        assert_eq!(m.iter().filter(|d| **d == Defect::Dead).count(), 3);
        assert_eq!(m, defect_map(&cfg, 48, 7));
        let e = validate(
            &DetectorConfig {
                em_gain: 0.5,
                ..base()
            },
            100,
        )
        .unwrap_err();
        assert_eq!(e.0, "detector.em_gain");
        let e = validate(
            &DetectorConfig {
                dark_current: f64::NAN,
                ..base()
            },
            100,
        )
        .unwrap_err();
        assert_eq!(e.0, "detector.dark_current");
        assert!(validate(&cfg, 4).is_err());
        assert!(validate(&base(), 100).is_ok());
    }

    #[test]
    fn pixel_variance_is_the_drawn_variance() {
        // the analytic variance against 200 000 draws of read_pixel, for the plain detector,
        // unrounded read noise, an EMCCD, dark + background and an ADC
        let cases: [(DetectorConfig, f64); 5] = [
            (base(), 7.3),
            (
                DetectorConfig {
                    round_read_noise: false,
                    ron: 2.5,
                    ..base()
                },
                3.1,
            ),
            (
                DetectorConfig {
                    em_gain: 100.0,
                    ron: 10.0,
                    ..base()
                },
                4.0,
            ),
            (
                DetectorConfig {
                    dark_current: 1.5,
                    background: 2.0,
                    ..base()
                },
                0.8,
            ),
            (
                DetectorConfig {
                    adc_step: 2.0,
                    round_read_noise: false,
                    ..base()
                },
                12.0,
            ),
        ];
        for (cfg, e) in cases {
            let (_, var) = moments(&cfg, e, 200_000);
            let want = pixel_variance(&cfg, e);
            assert!(
                (var / want - 1.0).abs() < 0.02,
                "{cfg:?} at {e} e-: drawn {var}, model {want}"
            );
        }
    }
}
