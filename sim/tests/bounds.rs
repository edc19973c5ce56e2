//! The Cramér–Rao bound of a frame against the estimators it bounds, at a fixed residual in the
//! linear regime (magnitude 12): the pixel-domain weighted least squares reaches it on many
//! noise draws, and the loop's slope least squares does not beat it.

use rand::SeedableRng;
use rand_distr::Normal;
use rand_pcg::Pcg64Mcg;
use tetrad_sim::bounds::{Flux, PixelWls};
use tetrad_sim::detector::{Defect, defect_map};
use tetrad_sim::{ScaoConfig, System, preset};

const MODES: usize = 20;
const CHECKED: usize = 10;
const DRAWS: usize = 10_000;

fn system() -> System {
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    cfg.run.magnitude = 12.0;
    cfg.control.modes = Some(MODES);
    System::new(cfg).unwrap()
}

/// A small residual: 15 nm RMS on each of the first ten modes, alternating in sign.
fn residual(sys: &System) -> Vec<f64> {
    let modes = sys.mode_opds(10);
    let mut r = vec![0.0; modes[0].len()];
    for (k, m) in modes.iter().enumerate() {
        let a = if k % 2 == 0 { 15e-9 } else { -15e-9 };
        r.iter_mut().zip(m).for_each(|(x, v)| *x += a * v);
    }
    r
}

fn var(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64
}

#[test]
fn the_pixel_wls_reaches_the_crb_and_slope_least_squares_does_not_beat_it() {
    let sys = system();
    let res = residual(&sys);
    let photons = sys.photons_per_frame();
    let op = sys.operating_point(&res, photons, MODES).unwrap();
    let crb = op.fisher(Flux::Nuisance).crb().unwrap();
    let crb_known = op.fisher(Flux::Known).crb().unwrap();
    let wls = PixelWls::new(&op).unwrap();

    // the Jacobian: the WLS of the expected frame of a slightly moved residual recovers the move
    let modes = sys.mode_opds(MODES);
    let step = 2e-9;
    let moved: Vec<f64> = res
        .iter()
        .zip(&modes[3])
        .map(|(r, m)| r + step * m)
        .collect();
    let mf: Vec<f32> = sys
        .pyramid
        .frame(&moved, photons)
        .iter()
        .map(|&v| v as f32)
        .collect();
    let (est, _) = wls.estimate(&mf);
    assert!(
        (est[3] / step - 1.0).abs() < 0.02,
        "mode 4 moved by {step}: {est:?}"
    );
    assert!(
        est.iter()
            .enumerate()
            .all(|(k, e)| k == 3 || e.abs() < 0.05 * step)
    );

    // noise draws of the frame at the operating point
    let d = sys.pyramid.detector_size();
    let defects = defect_map(&sys.config.detector, d, 1);
    assert!(defects.iter().all(|&x| x == Defect::Good));
    let ron = Normal::new(0.0, sys.config.detector.ron).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(12);
    let mut wls_est: Vec<Vec<f64>> = (0..CHECKED).map(|_| Vec::with_capacity(DRAWS)).collect();
    let mut ls_est: Vec<Vec<f64>> = (0..CHECKED).map(|_| Vec::with_capacity(DRAWS)).collect();
    for _ in 0..DRAWS {
        let (_, frame) = sys.read_frame(&res, photons, &defects, &mut rng, &ron);
        let flat: Vec<f32> = frame.iter().copied().collect();
        let (a, _) = wls.estimate(&flat);
        let s = sys.geometry.slopes(frame.view()).unwrap();
        let m = sys.reconstructor.solve(&s);
        for k in 0..CHECKED {
            wls_est[k].push(a[k]);
            ls_est[k].push(m[k]);
        }
    }
    // the slope least squares' sensitivity at the operating point (its optical gain), from
    // the slopes of the moved expected frames
    let sens: Vec<f64> = (0..CHECKED)
        .map(|k| {
            let frame_of = |sign: f64| {
                let o: Vec<f64> = res
                    .iter()
                    .zip(&modes[k])
                    .map(|(r, m)| r + sign * step * m)
                    .collect();
                let f = sys.pyramid.frame(&o, photons);
                let a = ndarray::Array2::from_shape_fn((d, d), |(r, c)| f[r * d + c] as f32);
                sys.reconstructor
                    .solve(&sys.geometry.slopes(a.view()).unwrap())[k]
            };
            (frame_of(1.0) - frame_of(-1.0)) / (2.0 * step)
        })
        .collect();
    for k in 0..CHECKED {
        let v = var(&wls_est[k]);
        assert!(
            (v / crb[k] - 1.0).abs() < 0.05,
            "mode {}: WLS variance {v:.3e} against the CRB {:.3e}",
            k + 1,
            crb[k]
        );
        assert!(crb_known[k] <= crb[k] * (1.0 + 1e-9));
        let ls = var(&ls_est[k]) / (sens[k] * sens[k]);
        assert!(
            ls >= 0.95 * crb[k],
            "mode {}: slope least squares {ls:.3e} below the CRB {:.3e}",
            k + 1,
            crb[k]
        );
        println!(
            "mode {:2}: CRB {:.3e} m², WLS {:.3e} ({:+.1} %), slope LS (gain {:.3}) {:.3e} (efficiency {:.2})",
            k + 1,
            crb[k],
            v,
            100.0 * (v / crb[k] - 1.0),
            sens[k],
            ls,
            crb[k] / ls
        );
    }
}

#[test]
fn the_loop_measures_with_the_pixel_wls_when_asked() {
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    cfg.run.magnitude = 12.0;
    cfg.run.iterations = 300;
    cfg.run.discard = 100;
    cfg.control.modes = Some(30);
    // the default is left out of the config's text, so configs and run names are unchanged
    let text = toml::to_string(&cfg).unwrap();
    assert!(!text.contains("measurement"), "{text}");
    let slopes = System::new(cfg.clone())
        .unwrap()
        .run(&mut tetrad_sim::NoProcessing, |_| {})
        .unwrap();
    cfg.control.measurement = tetrad_sim::Measurement::PixelWls;
    assert!(
        toml::to_string(&cfg)
            .unwrap()
            .contains("measurement = \"pixel-wls\"")
    );
    let sys = System::new(cfg.clone()).unwrap();
    assert!(sys.pixel_wls.is_some());
    let wls = sys.run(&mut tetrad_sim::NoProcessing, |_| {}).unwrap();
    println!(
        "mag 12, 30 modes: SR {:.3} with slopes, {:.3} with the pixel WLS",
        slopes.sr_marechal_2200nm, wls.sr_marechal_2200nm
    );
    // the loop closes on the pixel WLS as well as on the slopes (same seeds, same gain)
    assert!(!wls.diverged);
    assert!(
        wls.sr_marechal_2200nm > 0.8 * slopes.sr_marechal_2200nm,
        "{} vs {}",
        wls.sr_marechal_2200nm,
        slopes.sr_marechal_2200nm
    );
    // a bad value names the key
    let bad = preset("vlt-paper")
        .unwrap()
        .replace("[control]", "[control]\nmeasurement = \"pixels\"");
    let e = ScaoConfig::from_toml_str(&bad).unwrap_err().to_string();
    assert!(e.contains("measurement") || e.contains("pixels"), "{e}");
}
