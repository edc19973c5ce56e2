//! The whole-frame KL basis: its Wiener estimate against the LMMSE estimate of a known Gaussian
//! model (closed form, dense solve), its fit against the model it was drawn from, its MSE
//! against theory, and its files.
#![allow(clippy::needless_range_loop)]

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use tetrad_bases::BasisError;
use tetrad_bases::learned::npz::{self, NpyArray};
use tetrad_bases::learned::{FrameKl, LearnedBasis, PixelNoise};

const ROWS: usize = 6;
const COLS: usize = 8;
const D: usize = ROWS * COLS;
const FLUX: f64 = 1000.0;
const SIGMA: f64 = 3.0;

/// A known model: a positive mean of unit sum, 6 orthonormal components orthogonal to the
/// all-ones vector (so every frame's sum is its flux), decaying variances.
struct Model {
    mean: Vec<f64>,
    u: Vec<Vec<f64>>,
    lambda: Vec<f64>,
}

fn model() -> Model {
    let mean: Vec<f64> = (0..D)
        .map(|i| 1.0 + 0.5 * ((i as f64) * 0.7).sin())
        .collect();
    let s: f64 = mean.iter().sum();
    let mean = mean.iter().map(|v| v / s).collect();
    let ones = vec![1.0 / (D as f64).sqrt(); D];
    let mut u: Vec<Vec<f64>> = Vec::new();
    for k in 0..6 {
        let mut v: Vec<f64> = (0..D)
            .map(|i| {
                let (y, x) = ((i / COLS) as f64, (i % COLS) as f64);
                ((k + 1) as f64 * 0.41 * (y + 1.7 * x) + 0.3 * k as f64).cos()
            })
            .collect();
        for b in std::iter::once(&ones).chain(u.iter()) {
            let d: f64 = v.iter().zip(b).map(|(a, b)| a * b).sum();
            for (a, b) in v.iter_mut().zip(b) {
                *a -= d * b;
            }
        }
        let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        u.push(v.iter().map(|a| a / n).collect());
    }
    let lambda = vec![4e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6];
    Model { mean, u, lambda }
}

/// A noiseless frame at `FLUX` and its noisy copy.
fn draw(m: &Model, rng: &mut Pcg64Mcg) -> (Vec<f64>, Vec<f64>) {
    let mut x: Vec<f64> = m.mean.iter().map(|v| FLUX * v).collect();
    for (uk, &l) in m.u.iter().zip(&m.lambda) {
        let a: f64 = StandardNormal.sample(rng);
        let a = a * l.sqrt() * FLUX;
        for (xi, ui) in x.iter_mut().zip(uk) {
            *xi += a * ui;
        }
    }
    let y = x
        .iter()
        .map(|v| {
            let n: f64 = StandardNormal.sample(rng);
            v + SIGMA * n
        })
        .collect();
    (x, y)
}

/// The LMMSE estimate f μ + C (C + σ²I)⁻¹ (y − f μ), C = f² U Λ Uᵀ, by a dense Gaussian
/// elimination (independent of the basis code).
fn lmmse(m: &Model, y: &[f64]) -> Vec<f64> {
    let mut c = vec![vec![0.0; D]; D];
    for (uk, &l) in m.u.iter().zip(&m.lambda) {
        for i in 0..D {
            for j in 0..D {
                c[i][j] += FLUX * FLUX * l * uk[i] * uk[j];
            }
        }
    }
    let r: Vec<f64> = y.iter().zip(&m.mean).map(|(y, mu)| y - FLUX * mu).collect();
    // solve (C + σ² I) z = r
    let mut a: Vec<Vec<f64>> = (0..D)
        .map(|i| {
            let mut row = c[i].clone();
            row[i] += SIGMA * SIGMA;
            row.push(r[i]);
            row
        })
        .collect();
    for p in 0..D {
        let piv = (p..D)
            .max_by(|&i, &j| a[i][p].abs().total_cmp(&a[j][p].abs()))
            .unwrap();
        a.swap(p, piv);
        for i in p + 1..D {
            let f = a[i][p] / a[p][p];
            for j in p..=D {
                a[i][j] -= f * a[p][j];
            }
        }
    }
    let mut z = vec![0.0; D];
    for i in (0..D).rev() {
        let s: f64 = (i + 1..D).map(|j| a[i][j] * z[j]).sum();
        z[i] = (a[i][D] - s) / a[i][i];
    }
    (0..D)
        .map(|i| FLUX * m.mean[i] + (0..D).map(|j| c[i][j] * z[j]).sum::<f64>())
        .collect()
}

fn exact_basis(m: &Model) -> FrameKl {
    FrameKl::from_parts(
        (ROWS, COLS),
        m.mean.iter().map(|&v| v as f32).collect(),
        m.u.iter().flatten().map(|&v| v as f32).collect(),
        m.lambda.iter().map(|&v| v as f32).collect(),
        serde_json::json!({"synthetic": true}),
    )
    .unwrap()
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

#[test]
fn wiener_weights_in_the_kl_basis_are_the_lmmse_estimate() {
    let m = model();
    let kl = exact_basis(&m);
    let mut rng = Pcg64Mcg::seed_from_u64(7);
    let mut out = vec![0f32; D];
    let mut worst = 0f64;
    for _ in 0..50 {
        let (_, y) = draw(&m, &mut rng);
        let want = lmmse(&m, &y);
        kl.estimate(
            &f32s(&y),
            PixelNoise::Sigma(SIGMA as f32),
            1.0,
            Some(FLUX),
            &mut out,
        )
        .unwrap();
        for (o, w) in out.iter().zip(&want) {
            worst = worst.max((f64::from(*o) - w).abs() / FLUX.sqrt());
        }
        // a uniform variance map is the global σ
        let var = vec![(SIGMA * SIGMA) as f32; D];
        let mut out2 = vec![0f32; D];
        kl.estimate(
            &f32s(&y),
            PixelNoise::Variance(&var),
            1.0,
            Some(FLUX),
            &mut out2,
        )
        .unwrap();
        for (a, b) in out.iter().zip(&out2) {
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{a} vs {b}");
        }
    }
    // f32 storage: agreement to a few 1e-6 of the per-pixel signal scale
    assert!(worst < 1e-4, "KL Wiener vs dense LMMSE: worst {worst:.2e}");
}

#[test]
fn fitted_basis_recovers_the_model_and_reaches_the_lmmse_error() {
    let m = model();
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let n = 20_000;
    let mut frames = Vec::with_capacity(n * D);
    for _ in 0..n {
        let (x, _) = draw(&m, &mut rng);
        frames.extend(x.iter().map(|&v| v as f32));
    }
    let kl = FrameKl::fit(&frames, (ROWS, COLS), 20, serde_json::json!({})).unwrap();
    // rank 6: the rest of the spectrum is rounding and is not kept
    assert_eq!(kl.len(), 6, "eigenvalues {:?}", kl.eigenvalues);
    for (k, (&got, &want)) in kl.eigenvalues.iter().zip(&m.lambda).enumerate() {
        // sampling error of a variance from 20 000 draws: √(2/n) ≈ 1 %
        let rel = (f64::from(got) - want).abs() / want;
        assert!(rel < 0.04, "λ_{k}: {got} vs {want} ({rel:.3})");
    }
    // the fitted components span the model's: |Uᵀ u_k| = 1
    for (k, uk) in m.u.iter().enumerate() {
        let proj: f64 = kl
            .components
            .chunks(D)
            .map(|c| {
                let d: f64 = c.iter().zip(uk).map(|(a, b)| f64::from(*a) * b).sum();
                d * d
            })
            .sum();
        assert!((proj - 1.0).abs() < 1e-3, "model component {k}: {proj}");
    }
    // Monte-Carlo MSE against theory: Σₖ f²λₖσ² / (f²λₖ + σ²) (the out-of-span noise is
    // removed exactly, the signal has none)
    let theory: f64 = m
        .lambda
        .iter()
        .map(|&l| FLUX * FLUX * l * SIGMA * SIGMA / (FLUX * FLUX * l + SIGMA * SIGMA))
        .sum();
    let draws = 4000;
    let mut out = vec![0f32; D];
    let mut se = 0.0;
    for _ in 0..draws {
        let (x, y) = draw(&m, &mut rng);
        kl.estimate(
            &f32s(&y),
            PixelNoise::Sigma(SIGMA as f32),
            1.0,
            Some(FLUX),
            &mut out,
        )
        .unwrap();
        se += out
            .iter()
            .zip(&x)
            .map(|(o, x)| (f64::from(*o) - x).powi(2))
            .sum::<f64>();
    }
    let mse = se / draws as f64;
    let noisy = D as f64 * SIGMA * SIGMA;
    assert!(
        (mse / theory - 1.0).abs() < 0.05,
        "MSE {mse:.2} vs LMMSE theory {theory:.2} (noisy {noisy:.0})"
    );
    // the frame's own sum as the flux: the same estimate to the noise of the sum
    let (_, y) = draw(&m, &mut rng);
    let mut own = vec![0f32; D];
    let f = kl
        .estimate(
            &f32s(&y),
            PixelNoise::Sigma(SIGMA as f32),
            1.0,
            None,
            &mut own,
        )
        .unwrap();
    assert!((f - FLUX).abs() < 6.0 * SIGMA * (D as f64).sqrt());
}

#[test]
fn alpha_zero_is_the_projection_and_no_flux_passes_the_frame() {
    let m = model();
    let kl = exact_basis(&m);
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let (_, y) = draw(&m, &mut rng);
    let mut out = vec![0f32; D];
    kl.estimate(&f32s(&y), PixelNoise::Sigma(3.0), 0.0, Some(FLUX), &mut out)
        .unwrap();
    // projection: f μ + U Uᵀ (y − f μ)
    let r: Vec<f64> = y.iter().zip(&m.mean).map(|(y, mu)| y - FLUX * mu).collect();
    for i in 0..D {
        let p: f64 =
            m.u.iter()
                .map(|u| u[i] * u.iter().zip(&r).map(|(a, b)| a * b).sum::<f64>())
                .sum();
        let want = FLUX * m.mean[i] + p;
        assert!((f64::from(out[i]) - want).abs() < 1e-3, "pixel {i}");
    }
    let dark = vec![-1.0f32; D];
    kl.estimate(&dark, PixelNoise::Sigma(3.0), 1.0, None, &mut out)
        .unwrap();
    assert_eq!(out, dark);
    // wrong sizes are errors, not panics
    let e = kl
        .estimate(&dark[..10], PixelNoise::Sigma(3.0), 1.0, None, &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("6x8"), "{e}");
    let e = kl
        .estimate(&dark, PixelNoise::Variance(&[1.0; 3]), 1.0, None, &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("variance map"), "{e}");
}

#[test]
fn files_round_trip_and_bad_files_name_the_member() {
    let m = model();
    let kl = exact_basis(&m);
    let bytes = kl.to_npz();
    assert_eq!(FrameKl::from_npz(&bytes, "ok.npz").unwrap(), kl);
    // a frame KL file is not a tile basis, and a tile file is not a frame KL basis
    let e = LearnedBasis::from_npz(&bytes, "kl.npz").unwrap_err();
    assert!(matches!(e, BasisError::Mismatch(_)), "{e}");
    assert!(e.to_string().contains("use kl:kl.npz"), "{e}");

    let mut arrays = npz::read_npz(&bytes).unwrap();
    let edit = |f: &dyn Fn(&mut std::collections::BTreeMap<String, NpyArray>)| {
        let mut a = arrays.clone();
        f(&mut a);
        FrameKl::from_npz(&npz::write_npz(&a), "bad.npz")
            .unwrap_err()
            .to_string()
    };
    let e = edit(&|a| {
        a.remove("eigenvalues");
    });
    assert!(
        e.contains("bad.npz") && e.contains("'eigenvalues.npy' is missing"),
        "{e}"
    );
    let e = edit(&|a| {
        a.insert("eigenvalues".into(), NpyArray::f32(vec![5], vec![1.0; 5]));
    });
    assert!(e.contains("eigenvalues has shape [5]"), "{e}");
    let e = edit(&|a| {
        let mut l: Vec<f32> = m.lambda.iter().map(|&v| v as f32).collect();
        l[2] = -1.0;
        a.insert("eigenvalues".into(), NpyArray::f32(vec![6], l));
    });
    assert!(e.contains("eigenvalue 2 is -1"), "{e}");
    let e = edit(&|a| {
        a.insert("mean".into(), NpyArray::f32(vec![D - 1], vec![0.0; D - 1]));
    });
    assert!(e.contains("mean has shape"), "{e}");
    let e = edit(&|a| {
        let mut c: Vec<f32> = m.u.iter().flatten().map(|&v| v as f32).collect();
        c[D] += 0.5;
        a.insert("components".into(), NpyArray::f32(vec![6, D], c));
    });
    assert!(e.contains("not orthonormal"), "{e}");
    let e = edit(&|a| {
        let mut c: Vec<f32> = m.u.iter().flatten().map(|&v| v as f32).collect();
        c[3] = f32::NAN;
        a.insert("components".into(), NpyArray::f32(vec![6, D], c));
    });
    assert!(e.contains("components value 3 is not finite"), "{e}");
    arrays.clear();
    assert!(FrameKl::from_npz(b"not a zip", "junk.npz").is_err());
    let e = FrameKl::load(std::path::Path::new("/nonexistent/kl.npz")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/kl.npz"), "{e}");
}

#[test]
fn fit_rejects_frames_it_cannot_use() {
    let e = FrameKl::fit(&[1.0; D], (ROWS, COLS), 4, serde_json::json!({})).unwrap_err();
    assert!(e.to_string().contains("at least 2"), "{e}");
    let mut frames = vec![1.0f32; 3 * D];
    frames[D + 5] = f32::INFINITY;
    let e = FrameKl::fit(&frames, (ROWS, COLS), 4, serde_json::json!({})).unwrap_err();
    assert!(e.to_string().contains("frame 1, pixel 5"), "{e}");
    let e = FrameKl::fit(&vec![0.0; 3 * D], (ROWS, COLS), 4, serde_json::json!({})).unwrap_err();
    assert!(e.to_string().contains("no positive flux"), "{e}");
    let e = FrameKl::fit(&vec![1.0; 3 * D], (ROWS, COLS), 4, serde_json::json!({})).unwrap_err();
    assert!(e.to_string().contains("do not vary"), "{e}");
    let e = FrameKl::fit(
        &vec![1.0; 3 * D + 1],
        (ROWS, COLS),
        4,
        serde_json::json!({}),
    )
    .unwrap_err();
    assert!(e.to_string().contains("whole 6x8 frames"), "{e}");
}

#[test]
fn gram_and_covariance_paths_agree() {
    // n < D takes the Gram path, n ≥ D the covariance path: the same leading eigenpairs
    let m = model();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut frames = Vec::new();
    for _ in 0..60 {
        let (x, _) = draw(&m, &mut rng);
        frames.extend(x.iter().map(|&v| v as f32));
    }
    let few = FrameKl::fit(&frames[..40 * D], (ROWS, COLS), 6, serde_json::json!({})).unwrap();
    // the same 40 frames, repeated to 80 (≥ D): the same covariance
    let twice: Vec<f32> = frames[..40 * D]
        .iter()
        .chain(&frames[..40 * D])
        .copied()
        .collect();
    let many = FrameKl::fit(&twice, (ROWS, COLS), 6, serde_json::json!({})).unwrap();
    assert_eq!(few.len(), many.len());
    for (a, b) in few.eigenvalues.iter().zip(&many.eigenvalues) {
        assert!((a - b).abs() <= 1e-4 * a, "{a} vs {b}");
    }
    for (k, (a, b)) in few
        .components
        .chunks(D)
        .zip(many.components.chunks(D))
        .enumerate()
    {
        let d: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        assert!(
            (d.abs() - 1.0).abs() < 1e-3,
            "component {k}: |⟨a, b⟩| = {d}"
        );
    }
}
