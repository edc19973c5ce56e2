//! `coefficient_variance` of the built-in bases against the brute-force sum Σ T² v over the
//! explicit analysis matrix, against σ²·gain² for constant variance, and against Monte Carlo.

use tetrad_bases::{Basis, BasisKind, SeparableWavelet, VolumeShape, VolumeTransform, Wavelet};

/// splitmix64 → uniform in (0, 1).
fn uniform(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Standard normal by Box–Muller.
fn normal(state: &mut u64) -> f64 {
    let (u1, u2) = (uniform(state), uniform(state));
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A strongly non-uniform variance volume: bright disks on a faint background, varying along
/// depth too (like a variance volume assembled from a PyWFS frame).
fn variance_volume(shape: VolumeShape) -> Vec<f32> {
    let mut v = vec![0f32; shape.len()];
    let (r, c) = (shape.rows as f64, shape.cols as f64);
    for y in 0..shape.rows {
        for x in 0..shape.cols {
            for z in 0..shape.depth {
                let (fy, fx) = (y as f64 / r, x as f64 / c);
                let d1 = ((fy - 0.3).powi(2) + (fx - 0.3).powi(2)).sqrt();
                let d2 = ((fy - 0.7).powi(2) + (fx - 0.65).powi(2)).sqrt();
                let mut s = 0.2 + 0.05 * z as f64;
                if d1 < 0.2 {
                    s += 9.0 * (1.0 - d1 / 0.2);
                }
                if d2 < 0.15 {
                    s += 25.0;
                }
                v[(y * shape.cols + x) * shape.depth + z] = s as f32;
            }
        }
    }
    v
}

fn plans() -> Vec<std::sync::Arc<dyn VolumeTransform>> {
    let shape = VolumeShape {
        depth: 8,
        rows: 16,
        cols: 16,
    };
    let mut out = Vec::new();
    for kind in [
        BasisKind::Bior15,
        BasisKind::Bior44,
        BasisKind::Haar,
        BasisKind::Dct,
    ] {
        out.push(kind.build(8, 3, 3).plan(shape).unwrap());
    }
    // unequal levels per axis: axes that run out of levels carry their approximation band
    for (spatial, depth_levels, levels) in [
        (Wavelet::Bior15, 1, 3),
        (Wavelet::Bior15, 3, 1),
        (Wavelet::Bior44, 2, 0),
        (Wavelet::Haar, 0, 2),
    ] {
        out.push(
            SeparableWavelet::new(spatial, levels, depth_levels)
                .plan(shape)
                .unwrap(),
        );
    }
    out.push(BasisKind::Dct.build(4, 3, 2).plan(shape).unwrap());
    out
}

#[test]
fn equals_brute_force_sum_over_the_analysis_matrix() {
    for plan in plans() {
        let shape = plan.shape();
        let n = shape.len();
        let v = variance_volume(shape);
        // reference: transform each unit impulse (column j of T), accumulate T_ij² v_j in f64
        let mut reference = vec![0f64; n];
        let mut e = vec![0f32; n];
        let mut scratch = Vec::new();
        for j in 0..n {
            e.fill(0.0);
            e[j] = 1.0;
            plan.forward(&mut e, &mut scratch).unwrap();
            for (r, t) in reference.iter_mut().zip(&e) {
                *r += f64::from(*t).powi(2) * f64::from(v[j]);
            }
        }
        let mut got = vec![0f32; n];
        plan.coefficient_variance(&v, &mut got).unwrap();
        let worst = got
            .iter()
            .zip(&reference)
            .map(|(g, r)| (f64::from(*g) - r).abs() / r)
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-4,
            "{}: worst relative error {worst}",
            plan.name()
        );
    }
}

#[test]
fn constant_variance_gives_sigma_squared_gain_squared() {
    for plan in plans() {
        let shape = plan.shape();
        let sigma2 = 2.5f32;
        let v = vec![sigma2; shape.len()];
        let mut got = vec![0f32; shape.len()];
        plan.coefficient_variance(&v, &mut got).unwrap();
        let mut checked = 0;
        for (g, gain) in got.iter().zip(plan.noise_gains()) {
            if *gain > 0.0 {
                let want = sigma2 * gain * gain;
                assert!(
                    (g - want).abs() <= 1e-4 * want,
                    "{}: {g} vs {want}",
                    plan.name()
                );
                checked += 1;
            }
        }
        assert!(checked > shape.len() / 2);
    }
}

#[test]
fn wrong_lengths_are_errors() {
    let plan = BasisKind::Bior15
        .build(8, 3, 3)
        .plan(VolumeShape {
            depth: 8,
            rows: 16,
            cols: 16,
        })
        .unwrap();
    let mut out = vec![0f32; 10];
    assert!(plan.coefficient_variance(&[1.0; 10], &mut out).is_err());
    let mut out = vec![0f32; plan.shape().len()];
    assert!(plan.coefficient_variance(&[1.0; 10], &mut out).is_err());
}

/// Monte Carlo: Gaussian noise of the non-uniform variance, transformed; the sample variance of
/// every coefficient against the propagated one. Reports (and bounds) the pooled ratio per
/// subband and the spread of per-coefficient ratios.
#[test]
fn agrees_with_monte_carlo_within_5_percent() {
    let shape = VolumeShape {
        depth: 16,
        rows: 32,
        cols: 32,
    };
    let draws = 1000;
    for kind in [BasisKind::Bior15, BasisKind::Bior44, BasisKind::Dct] {
        let plan = kind.build(8, 3, 3).plan(shape).unwrap();
        let n = shape.len();
        let v = variance_volume(shape);
        let sd: Vec<f64> = v.iter().map(|x| f64::from(*x).sqrt()).collect();
        let mut predicted = vec![0f32; n];
        plan.coefficient_variance(&v, &mut predicted).unwrap();
        let mut acc = vec![0f64; n];
        let mut x = vec![0f32; n];
        let mut scratch = Vec::new();
        let mut state = 12345u64;
        for _ in 0..draws {
            for (xi, s) in x.iter_mut().zip(&sd) {
                *xi = (s * normal(&mut state)) as f32;
            }
            plan.forward(&mut x, &mut scratch).unwrap();
            for (a, c) in acc.iter_mut().zip(&x) {
                *a += f64::from(*c).powi(2);
            }
        }
        // pooled over coefficients of equal predicted variance decile (≈ 1/10 of all), the ratio
        // of Monte Carlo to propagated variance; a uniform-σ model would be off by up to 50×
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| predicted[a].total_cmp(&predicted[b]));
        for chunk in order.chunks(n.div_ceil(10)) {
            let mc: f64 = chunk.iter().map(|&i| acc[i] / draws as f64).sum();
            let pr: f64 = chunk.iter().map(|&i| f64::from(predicted[i])).sum();
            let ratio = mc / pr;
            eprintln!("{kind:?}: decile ratio {ratio:.4}");
            assert!((ratio - 1.0).abs() < 0.05, "{kind:?}: decile ratio {ratio}");
        }
        // per coefficient: the ratio's RMS deviation matches the sampling scatter √(2/draws)
        let dev: f64 = (0..n)
            .map(|i| (acc[i] / draws as f64 / f64::from(predicted[i]) - 1.0).powi(2))
            .sum::<f64>()
            / n as f64;
        let expected = (2.0 / draws as f64).sqrt();
        assert!(
            dev.sqrt() < 1.2 * expected,
            "{kind:?}: per-coefficient RMS deviation {} vs sampling {expected}",
            dev.sqrt()
        );
        eprintln!(
            "{kind:?}: per-coefficient RMS deviation {:.4} (sampling {expected:.4})",
            dev.sqrt()
        );
    }
}
