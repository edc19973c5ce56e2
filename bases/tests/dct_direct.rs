//! The tile DCT against an independent reference: the orthonormal DCT-II of every N×N tile as
//! a direct sum in f64 (`X[u][v] = s(u)·s(v)·Σₓ Σᵧ x[x][y]·cos(π(2x+1)u/2N)·cos(π(2y+1)v/2N)`,
//! `s(0) = √(1/N)`, `s(u > 0) = √(2/N)`), followed along depth by the multi-level orthonormal
//! Haar (approximation first, details after, the next level on the approximation).
//!
//! Tolerance: the transform works in f32 (the public boundary of the filter), so agreement to
//! ~1e-12 is out of reach; the error of an f32 sum of n products is below about n·ε·Σ|terms|
//! (ε = 2⁻²⁴ ≈ 6e-8), and a random-walk sum of such roundings stays near √n·ε. Each
//! coefficient goes through two passes of N products (the matrix entries themselves rounded
//! to f32) and the Haar levels, a few tens of roundings: we assert 5e-7 of the RMS input on
//! the RMS error (measured ≈ 1e-7) and 2e-6 of the largest input on the worst coefficient
//! (measured ≈ 4e-7), far below any error of the formula (a wrong sign, scale, index or
//! transposition gives an error of the order of the coefficients).

use tetrad_bases::{Basis, TileDct, VolumeShape};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
}

/// The direct-sum reference: tile DCT-II on each slice, then `levels` of depth Haar, in f64.
/// Layout as the bases': voxel (row, col, z) at `(row·cols + col)·depth + z`.
fn reference(x: &[f64], shape: VolumeShape, n: usize, levels: usize) -> Vec<f64> {
    let (rows, cols, k) = (shape.rows, shape.cols, shape.depth);
    let pi = std::f64::consts::PI;
    let s = |u: usize| {
        if u == 0 {
            (1.0 / n as f64).sqrt()
        } else {
            (2.0 / n as f64).sqrt()
        }
    };
    let mut out = vec![0.0; x.len()];
    for z in 0..k {
        for ty in (0..rows).step_by(n) {
            for tx in (0..cols).step_by(n) {
                for u in 0..n {
                    for v in 0..n {
                        let mut acc = 0.0;
                        for a in 0..n {
                            for b in 0..n {
                                let cu =
                                    (pi * (2 * a + 1) as f64 * u as f64 / (2 * n) as f64).cos();
                                let cv =
                                    (pi * (2 * b + 1) as f64 * v as f64 / (2 * n) as f64).cos();
                                acc += x[((ty + a) * cols + tx + b) * k + z] * cu * cv;
                            }
                        }
                        out[((ty + u) * cols + tx + v) * k + z] = s(u) * s(v) * acc;
                    }
                }
            }
        }
    }
    let h = std::f64::consts::FRAC_1_SQRT_2;
    for run in out.chunks_exact_mut(k) {
        for l in 0..levels {
            let m = k >> l;
            let y = run[..m].to_vec();
            for o in 0..m / 2 {
                run[o] = h * (y[2 * o] + y[2 * o + 1]);
                run[m / 2 + o] = h * (y[2 * o] - y[2 * o + 1]);
            }
        }
    }
    out
}

fn check(n: usize, depth: usize, levels: usize, rows: usize, cols: usize, seed: &mut u64) {
    let shape = VolumeShape { depth, rows, cols };
    let plan = TileDct {
        block: n,
        depth_levels: levels,
    }
    .plan(shape)
    .unwrap();
    // inputs exactly representable in f32, so both sides see the same numbers
    let x: Vec<f32> = (0..shape.len())
        .map(|_| (100.0 * lcg(seed)) as f32)
        .collect();
    let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
    let want = reference(&x64, shape, n, levels);
    let mut got = x.clone();
    plan.forward(&mut got, &mut Vec::new()).unwrap();
    let rms_in = (x64.iter().map(|v| v * v).sum::<f64>() / x64.len() as f64).sqrt();
    let max_in = x64.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff: Vec<f64> = got
        .iter()
        .zip(&want)
        .map(|(g, w)| f64::from(*g) - w)
        .collect();
    let rms_err = (diff.iter().map(|d| d * d).sum::<f64>() / diff.len() as f64).sqrt();
    let max_err = diff.iter().fold(0.0f64, |m, d| m.max(d.abs()));
    eprintln!(
        "N {n}, depth {depth}, levels {levels}, {rows}x{cols}: RMS error {:.2e}, max {:.2e} (relative to the input)",
        rms_err / rms_in,
        max_err / max_in
    );
    assert!(
        rms_err <= 5e-7 * rms_in,
        "N {n} depth {depth} levels {levels}: RMS error {rms_err:e} vs RMS input {rms_in}"
    );
    assert!(
        max_err <= 2e-6 * max_in,
        "N {n} depth {depth} levels {levels}: max error {max_err:e} vs max input {max_in}"
    );
    // and the inverse is the transpose (DCT-III, Haar synthesis): back to the input
    plan.inverse(&mut got, &mut Vec::new()).unwrap();
    let back = got
        .iter()
        .zip(&x)
        .map(|(g, v)| (g - v).abs())
        .fold(0.0f32, f32::max);
    assert!(
        f64::from(back) <= 2e-6 * max_in,
        "N {n}: inverse error {back}"
    );
}

#[test]
fn tile_dct_equals_a_direct_dct_ii_sum() {
    let mut seed = 2024;
    // the fixed 8×16 kernel (default geometry), the generic path at other sizes and depths,
    // with and without the depth Haar, on frames of several tiles
    for (n, depth, levels, rows, cols) in [
        (8, 16, 0, 16, 24),
        (8, 16, 3, 16, 24),
        (8, 4, 2, 8, 16),
        (4, 16, 0, 12, 8),
        (16, 2, 1, 16, 32),
        (5, 1, 0, 10, 15),
    ] {
        check(n, depth, levels, rows, cols, &mut seed);
    }
}

/// The lowest atoms by hand: a constant tile is all DC (N·mean), a tile `cos(π(2x+1)/2N)`
/// along rows is all in coefficient (1, 0).
#[test]
fn tile_dct_of_known_tiles() {
    let n = 8;
    let shape = VolumeShape {
        depth: 1,
        rows: n,
        cols: n,
    };
    let plan = TileDct {
        block: n,
        depth_levels: 0,
    }
    .plan(shape)
    .unwrap();
    let mut c = vec![3.0f32; n * n];
    plan.forward(&mut c, &mut Vec::new()).unwrap();
    assert!((c[0] - 3.0 * n as f32).abs() < 1e-5, "DC {}", c[0]);
    assert!(c[1..].iter().all(|v| v.abs() < 1e-5), "{c:?}");
    let pi = std::f64::consts::PI;
    let mut t: Vec<f32> = (0..n * n)
        .map(|i| (pi * (2 * (i / n) + 1) as f64 / (2 * n) as f64).cos() as f32)
        .collect();
    plan.forward(&mut t, &mut Vec::new()).unwrap();
    // Σₓ cos² = N/2 per column, times s(1) = √(2/N) and s(0)·N = √N along the rows of each column
    let want = ((n as f64 / 2.0) * (2.0 / n as f64).sqrt() * (n as f64).sqrt()) as f32;
    for (i, v) in t.iter().enumerate() {
        let expect = if i == n { want } else { 0.0 };
        assert!(
            (v - expect).abs() < 1e-5,
            "coefficient {i}: {v} vs {expect}"
        );
    }
}
