//! Learned bases: PCA (linfa vs faer), orthonormal tile transforms, files, OMP and K-SVD.
#![allow(clippy::needless_range_loop)]

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal, StandardUniform};
use rand_pcg::Pcg64Mcg;
use tetrad_bases::learned::train::{
    KsvdParams, extract_tiles, fit_pca, ksvd, learn_unitary, pca_faer,
};
use tetrad_bases::learned::{
    BasisMetadata, FORMAT, LearnedBasis, LearnedKind, Omp, OmpScratch, TileClasses, VERSION,
};
use tetrad_bases::{BasisError, BasisSpec, CoefficientNoise, VolumeShape};

/// Tiles drawn from a known 6-dimensional subspace with decaying variances, plus a little noise.
fn synthetic_tiles(count: usize, seed: u64) -> Vec<f32> {
    let dim = 64;
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let basis: Vec<Vec<f64>> = (0..6)
        .map(|k| {
            (0..dim)
                .map(|i| {
                    let (y, x) = ((i / 8) as f64, (i % 8) as f64);
                    ((k + 1) as f64 * 0.37 * (y + 1.3 * x)).cos() + 0.1 * k as f64
                })
                .collect()
        })
        .collect();
    let mut out = Vec::with_capacity(count * dim);
    for _ in 0..count {
        let c: Vec<f64> = (0..6)
            .map(|k| {
                ({
                    let u: f64 = StandardUniform.sample(&mut rng);
                    u
                } - 0.5)
                    * 4.0
                    / (k + 1) as f64
            })
            .collect();
        for i in 0..dim {
            let v: f64 = (0..6).map(|k| c[k] * basis[k][i]).sum();
            out.push(
                (v + 0.01
                    * ({
                        let u: f64 = StandardUniform.sample(&mut rng);
                        u
                    } - 0.5)) as f32,
            );
        }
    }
    out
}

#[test]
fn linfa_pca_agrees_with_a_faer_svd() {
    let tiles = synthetic_tiles(3000, 1);
    let (atoms, energy) = fit_pca(&tiles, 64, 6).unwrap();
    let (fa, fe) = pca_faer(&tiles, 64, 6).unwrap();
    // reproducible: the same tiles give the same bits
    assert_eq!(fit_pca(&tiles, 64, 6).unwrap().0, atoms);
    for k in 0..6 {
        let dot: f64 = (0..64)
            .map(|i| f64::from(atoms[k * 64 + i]) * f64::from(fa[k * 64 + i]))
            .sum();
        assert!(dot.abs() > 0.999, "atom {k}: |<linfa, faer>| = {dot}");
        let rel = (energy[k] - fe[k]).abs() / fe[k];
        assert!(rel < 1e-3, "energy {k}: {} vs {}", energy[k], fe[k]);
    }
    // energies decrease, and the completed basis is orthonormal
    assert!(energy.windows(2).take(5).all(|w| w[0] >= w[1]));
    let basis = tetrad_bases::learned::TileBasis {
        label: "t".into(),
        block: 8,
        frame: (16, 16),
        classes: TileClasses::Shared,
        keys: vec![(0, 0)],
        matrices: vec![atoms],
        depth_levels: 1,
        keep: 64,
    };
    assert!(basis.orthonormality_error() < 1e-4);
}

fn tile_file(seed: u64, classes: TileClasses) -> LearnedBasis {
    // 16x16 frames with structure, 4 tile positions
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let frames: Vec<f32> = (0..40 * 256)
        .map(|i| {
            let (y, x) = (((i % 256) / 16) as f32, (i % 16) as f32);
            10.0 + (0.3 * y).sin() * 5.0 + (0.5 * x).cos() * 3.0 + {
                let u: f32 = StandardUniform.sample(&mut rng);
                u
            }
        })
        .collect();
    let tiles = extract_tiles(&frames, (16, 16), 8, &[0], classes, true).unwrap();
    let keys = tiles.class_keys();
    let (mut atoms, mut energy) = (Vec::new(), Vec::new());
    for &k in &keys {
        let (a, e) = fit_pca(&tiles.class(k), 64, 4).unwrap();
        atoms.push(a);
        energy.push(e);
    }
    LearnedBasis {
        metadata: BasisMetadata {
            format: FORMAT.into(),
            version: VERSION,
            kind: LearnedKind::Pca,
            block: 8,
            frame_rows: 16,
            frame_cols: 16,
            classes,
            training: serde_json::json!({"seed": seed}),
            keep: None,
            pupils: None,
        },
        keys,
        atoms,
        energy,
    }
}

#[test]
fn tile_basis_reconstructs_preserves_energy_and_round_trips_through_its_file() {
    let lb = tile_file(3, TileClasses::Position);
    assert_eq!(lb.keys.len(), 4);
    let bytes = lb.to_npz();
    let back = LearnedBasis::from_npz(&bytes, "mem").unwrap();
    assert_eq!(back, lb);
    let shape = VolumeShape {
        depth: 4,
        rows: 16,
        cols: 16,
    };
    let p1 = lb.to_basis(2).plan(shape).unwrap();
    let p2 = back.to_basis(2).plan(shape).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let v: Vec<f32> = (0..shape.len()).map(|_| { let u: f32 = StandardUniform.sample(&mut rng); u } * 4.0).collect();
    let (mut a, mut b) = (v.clone(), v.clone());
    let mut s = Vec::new();
    p1.forward(&mut a, &mut s).unwrap();
    p2.forward(&mut b, &mut s).unwrap();
    assert_eq!(a, b, "saved and loaded bases give identical coefficients");
    let e0: f64 = v.iter().map(|x| f64::from(*x).powi(2)).sum();
    let e1: f64 = a.iter().map(|x| f64::from(*x).powi(2)).sum();
    assert!((e0 - e1).abs() / e0 < 1e-5, "Parseval {e0} {e1}");
    p1.inverse(&mut a, &mut s).unwrap();
    assert!(v.iter().zip(&a).all(|(x, y)| (x - y).abs() < 1e-4));
    // a translated grid needs positions the basis was not trained for
    let err = lb.to_basis(2).plan_at(shape, (2, 2)).unwrap_err();
    assert!(matches!(err, BasisError::Mismatch(_)), "{err}");
    assert!(lb.to_basis(2).plan_at(shape, (8, 8)).is_ok());
}

#[test]
fn tile_variance_propagation_matches_monte_carlo() {
    let lb = tile_file(4, TileClasses::Shared);
    let shape = VolumeShape {
        depth: 4,
        rows: 16,
        cols: 16,
    };
    let plan = lb.to_basis(2).plan(shape).unwrap();
    let var: Vec<f32> = (0..shape.len())
        .map(|i| 0.2 + (i % 37) as f32 * 0.1)
        .collect();
    let mut pred = vec![0f32; shape.len()];
    plan.coefficient_variance(&var, &mut pred).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let trials = 4000;
    let mut acc = vec![0f64; shape.len()];
    let mut s = Vec::new();
    let normal = StandardNormal;
    for _ in 0..trials {
        let mut v: Vec<f32> = var
            .iter()
            .map(|&q| {
                let z: f64 = normal.sample(&mut rng);
                (z * f64::from(q).sqrt()) as f32
            })
            .collect();
        plan.forward(&mut v, &mut s).unwrap();
        for (a, c) in acc.iter_mut().zip(&v) {
            *a += f64::from(*c).powi(2);
        }
    }
    // compare the mean over groups of 16 coefficients (per-coefficient MC error ~2.2 %)
    let mut worst = 0f64;
    for (pc, ac) in pred.chunks(64).zip(acc.chunks(64)) {
        let p: f64 = pc.iter().map(|&x| f64::from(x)).sum();
        let m: f64 = ac.iter().sum::<f64>() / trials as f64;
        worst = worst.max((m / p - 1.0).abs());
    }
    assert!(worst < 0.05, "worst relative error {worst}");
}

#[test]
fn bad_basis_files_are_errors() {
    let lb = tile_file(5, TileClasses::Shared);
    let bytes = lb.to_npz();
    // corrupt a byte in the middle
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x55;
    assert!(LearnedBasis::from_npz(&bad, "x").is_err());
    assert!(LearnedBasis::from_npz(&bytes[..bytes.len() - 30], "x").is_err());
    // wrong version
    let mut v2 = lb.clone();
    v2.metadata.version = 99;
    let e = LearnedBasis::from_npz(&v2.to_npz(), "v2").unwrap_err();
    assert!(e.to_string().contains("version"), "{e}");
    // not orthonormal
    let mut skew = lb.clone();
    skew.atoms[0][3] += 0.5;
    let e = LearnedBasis::from_npz(&skew.to_npz(), "skew").unwrap_err();
    assert!(e.to_string().contains("orthonormal"), "{e}");
    // wrong block size and wrong frame geometry, through a file
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.npz");
    std::fs::write(&path, &bytes).unwrap();
    let spec: BasisSpec = format!("pca:{}", path.display()).parse().unwrap();
    let e = spec.build(16, 3, 2).unwrap_err();
    assert!(e.to_string().contains("block"), "{e}");
    let basis = spec.build(8, 3, 2).unwrap();
    let e = basis
        .plan(VolumeShape {
            depth: 4,
            rows: 48,
            cols: 48,
        })
        .unwrap_err();
    assert!(e.to_string().contains("16x16"), "{e}");
    let dict_spec: BasisSpec = format!("dict:{}", path.display()).parse().unwrap();
    assert!(dict_spec.build(8, 3, 2).is_err());
    // trained on the detector frame: refused for the Hadamard channels, and the other way round
    assert!(spec.build_for(8, 3, 2, Some("frame")).is_ok());
    let e = spec.build_for(8, 3, 2, Some("hadamard")).unwrap_err();
    assert!(
        e.to_string().contains("'frame'") && e.to_string().contains("'hadamard'"),
        "{e}"
    );
    let mut had = lb.clone();
    had.metadata.pupils = Some("hadamard".into());
    let had_path = dir.path().join("h.npz");
    std::fs::write(&had_path, had.to_npz()).unwrap();
    let had_spec: BasisSpec = format!("pca:{}", had_path.display()).parse().unwrap();
    assert!(had_spec.build_for(8, 3, 2, Some("hadamard")).is_ok());
    assert!(had_spec.build_for(8, 3, 2, Some("frame")).is_err());
    assert_eq!(
        LearnedBasis::from_npz(&had.to_npz(), "h").unwrap().metadata,
        had.metadata
    );
    let missing: BasisSpec = "pca:/nonexistent/basis.npz".parse().unwrap();
    assert!(missing.build(8, 3, 2).is_err());
}

#[test]
fn omp_recovers_a_sparse_signal_and_ksvd_learns() {
    let dim = 64;
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let na = 128;
    let mut atoms: Vec<f32> = (0..na * dim).map(|_| { let u: f32 = StandardUniform.sample(&mut rng); u } - 0.5).collect();
    for a in atoms.chunks_mut(dim) {
        let n = a.iter().map(|v| v * v).sum::<f32>().sqrt();
        a.iter_mut().for_each(|v| *v /= n);
    }
    let omp = Omp::new(&atoms, dim);
    let y: Vec<f32> = (0..dim)
        .map(|i| 3.0 * atoms[5 * dim + i] - 2.0 * atoms[77 * dim + i] + atoms[100 * dim + i])
        .collect();
    let mut s = OmpScratch::default();
    let mut approx = vec![0f32; dim];
    let k = omp.code(&y, 1e-8, 10, &mut s, &mut approx);
    assert_eq!(k, 3);
    let mut sup = s.support().to_vec();
    sup.sort();
    assert_eq!(sup, vec![5, 77, 100]);
    assert!(y.iter().zip(&approx).all(|(a, b)| (a - b).abs() < 1e-4));
    // below the error target: no atom
    assert_eq!(omp.code(&y, 1e9, 10, &mut s, &mut approx), 0);
    assert!(approx.iter().all(|&v| v == 0.0));

    // K-SVD on the synthetic tiles lowers the 2-sparse error below the initial DCT's
    let tiles = synthetic_tiles(600, 2);
    let err = |d: &[f32]| -> f64 {
        let omp = Omp::new(d, dim);
        let mut s = OmpScratch::default();
        let mut ap = vec![0f32; dim];
        tiles
            .chunks(dim)
            .map(|y| {
                omp.code(y, 0.0, 2, &mut s, &mut ap);
                y.iter()
                    .zip(&ap)
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum::<f64>()
            })
            .sum()
    };
    let init = tetrad_bases::learned::train::overcomplete_dct(8, 100);
    let mut calls = 0;
    let (d, _) = ksvd(
        &tiles,
        8,
        &KsvdParams {
            atoms: 100,
            sparsity: 2,
            iterations: 4,
        },
        |_| calls += 1,
    )
    .unwrap();
    assert_eq!(calls, 4);
    let (e0, e1) = (err(&init), err(&d));
    assert!(e1 < 0.7 * e0, "K-SVD error {e1} vs DCT {e0}");
    // deterministic
    let (d2, _) = ksvd(
        &tiles,
        8,
        &KsvdParams {
            atoms: 100,
            sparsity: 2,
            iterations: 4,
        },
        |_| {},
    )
    .unwrap();
    assert_eq!(d, d2);
}

#[test]
fn unitary_learning_keeps_orthonormality_and_sparsifies() {
    let tiles = synthetic_tiles(1500, 3);
    let (pca, _) = fit_pca(&tiles, 64, 4).unwrap();
    let w = learn_unitary(&tiles, 64, &pca, 4, 5).unwrap();
    let basis = tetrad_bases::learned::TileBasis {
        label: "w".into(),
        block: 8,
        frame: (8, 8),
        classes: TileClasses::Shared,
        keys: vec![(0, 0)],
        matrices: vec![w.clone()],
        depth_levels: 0,
        keep: 64,
    };
    assert!(basis.orthonormality_error() < 1e-4);
    // 4-term approximation error does not grow
    let resid = |m: &[f32]| -> f64 {
        tiles
            .chunks(64)
            .map(|x| {
                let mut c: Vec<f64> = (0..64)
                    .map(|u| {
                        (0..64)
                            .map(|i| f64::from(m[u * 64 + i]) * f64::from(x[i]))
                            .sum()
                    })
                    .collect();
                let tot: f64 = c.iter().map(|v| v * v).sum();
                c.sort_by(|a, b| b.abs().total_cmp(&a.abs()));
                tot - c[..4].iter().map(|v| v * v).sum::<f64>()
            })
            .sum()
    };
    assert!(resid(&w) <= resid(&pca) * 1.0001);
}

#[test]
fn dictionary_shrink_codes_tiles_to_the_noise_level() {
    // a dictionary made of the shared PCA basis atoms (unit norm): coding a noiseless volume with a
    // zero noise level reproduces it; a large noise level zeroes it
    let lb = tile_file(6, TileClasses::Shared);
    let dict = LearnedBasis {
        metadata: BasisMetadata {
            kind: LearnedKind::Dict,
            ..lb.metadata.clone()
        },
        ..lb.clone()
    };
    let back = LearnedBasis::from_npz(&dict.to_npz(), "d").unwrap();
    let shape = VolumeShape {
        depth: 2,
        rows: 16,
        cols: 16,
    };
    let plan = back.to_basis(1).plan(shape).unwrap();
    let v: Vec<f32> = (0..shape.len()).map(|i| (i % 13) as f32).collect();
    let mut c = v.clone();
    let mut s = Vec::new();
    plan.forward(&mut c, &mut s).unwrap();
    let mut exact = c.clone();
    plan.shrink(&mut exact, CoefficientNoise::Uniform(0.0), 1.75);
    plan.inverse(&mut exact, &mut s).unwrap();
    // at most N²/2 = 32 atoms per tile: close, not exact
    let err: f32 = v.iter().zip(&exact).map(|(a, b)| (a - b).powi(2)).sum();
    let tot: f32 = v.iter().map(|a| a * a).sum();
    assert!(err < 0.05 * tot, "{err} of {tot}");
    let before = c.clone();
    plan.shrink(&mut c, CoefficientNoise::Uniform(1e6), 1.75);
    // depth details (slice 1 of 2 with one Haar level) are zeroed; the approximation slice keeps
    // each tile's mean and nothing else
    let (k, cols) = (shape.depth, shape.cols);
    for ty in 0..2 {
        for tx in 0..2 {
            let at = |v: &[f32], a: usize, b: usize, z: usize| {
                v[((ty * 8 + a) * cols + tx * 8 + b) * k + z]
            };
            let mean: f32 = (0..64).map(|i| at(&before, i / 8, i % 8, 0)).sum::<f32>() / 64.0;
            for i in 0..64 {
                assert_eq!(at(&c, i / 8, i % 8, 1), 0.0);
                assert!((at(&c, i / 8, i % 8, 0) - mean).abs() < 1e-4);
            }
        }
    }
}

#[test]
fn quarter_classes_split_the_frame_into_its_four_quarters() {
    let dims = (48, 48);
    let q = TileClasses::Quarter;
    assert_eq!(q.key((0, 0), dims), (0, 0));
    assert_eq!(q.key((23, 40), dims), (0, 1));
    assert_eq!(q.key((24, 8), dims), (1, 0));
    assert_eq!(q.key((47, 47), dims), (1, 1));
    // positions past the frame wrap, as the filter's translated grid does
    assert_eq!(q.key((50, 74), dims), (0, 1));
    assert_eq!("quarter".parse::<TileClasses>(), Ok(TileClasses::Quarter));
    assert_eq!(q.name(), "quarter");
}

#[test]
fn checked_trainer_params_fit_what_the_kernels_fit() {
    use tetrad_bases::learned::fit::{PcaParams, TrainerParams, UnitaryParams};
    use tetrad_bases::learned::train::TrainingTiles;
    let tiles = synthetic_tiles(1500, 3);
    // the kernels
    let (pca, pca_energy) = fit_pca(&tiles, 64, 4).unwrap();
    let otl = learn_unitary(&tiles, 64, &pca, 4, 3).unwrap();
    // the checked parameters, one step at a time and as the composite trainer
    let p = PcaParams { components: 4 }
        .check(64)
        .unwrap()
        .fit(&tiles)
        .unwrap();
    assert_eq!((&p.atoms, &p.energy), (&pca, &pca_energy));
    let u = UnitaryParams {
        sparsity: 4,
        iterations: 3,
    }
    .check(64)
    .unwrap()
    .fit(&tiles, &p.atoms)
    .unwrap();
    assert_eq!(u.atoms, otl);
    let params = TrainerParams::Tile {
        classes: TileClasses::Shared,
        components: 4,
        unitary_iterations: 3,
        sparsity: 4,
    };
    let t = TrainingTiles {
        block: 8,
        keys: vec![(0, 0); tiles.len() / 64],
        tiles: tiles.clone(),
    };
    let fitted = params.check(8).unwrap().fit(&t, |_, _| {}).unwrap();
    assert_eq!(fitted.kind, LearnedKind::Otl);
    assert_eq!(fitted.atoms, vec![otl]);
    assert_eq!(fitted.energy[0], u.energy);
    // the parameters are what a basis file's metadata holds, in the form older files have
    let json = serde_json::to_string(&params).unwrap();
    assert_eq!(
        json,
        r#"{"Tile":{"classes":"shared","components":4,"unitary_iterations":3,"sparsity":4}}"#
    );
    assert_eq!(
        serde_json::from_str::<TrainerParams>(&json).unwrap(),
        params
    );
}

#[test]
fn trainer_params_are_checked_before_fitting() {
    use tetrad_bases::learned::fit::{KsvdParams, TrainerParams, UnitaryParams};
    let tile = TrainerParams::Tile {
        classes: TileClasses::Shared,
        components: 4,
        unitary_iterations: 2,
        sparsity: 0,
    };
    for block in [0, 65] {
        let e = tile.check(block).unwrap_err().to_string();
        assert!(e.contains("block must be in 1..=64"), "{e}");
    }
    let e = tile.check(8).unwrap_err().to_string();
    assert!(e.contains("sparsity must be in 1..=64"), "{e}");
    assert!(
        UnitaryParams {
            sparsity: 65,
            iterations: 1
        }
        .check(64)
        .is_err()
    );
    let dict = TrainerParams::Dict {
        atoms: 32,
        sparsity: 4,
        iterations: 2,
        max_tiles: 100,
    };
    let e = dict.check(8).unwrap_err().to_string();
    assert!(e.contains("atoms ≥ N² = 64"), "{e}");
    assert!(
        KsvdParams {
            atoms: 64,
            sparsity: 0,
            iterations: 1
        }
        .check(8)
        .is_err()
    );
}
