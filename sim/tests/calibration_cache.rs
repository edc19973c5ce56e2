//! The calibration cache: bit-identical to a fresh calibration, hit by what does not change the
//! calibration, missed by every key that does, extended by more modes, and robust to a damaged
//! file.

use tetrad_sim::{
    CalibrationCache, CalibrationSource, ModalBasisConfig, NoProcessing, ScaoConfig, System, preset,
};

fn small() -> ScaoConfig {
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    cfg.control.modes = Some(24);
    cfg.run.iterations = 30;
    cfg.run.discard = 5;
    cfg.run.magnitude = 11.0;
    cfg
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn same_calibration(a: &System, b: &System) {
    assert_eq!(bits(&a.m2c), bits(&b.m2c), "modal basis");
    assert_eq!(a.n_modes_available, b.n_modes_available);
    assert_eq!(a.n_modes, b.n_modes);
    assert_eq!(a.geometry, b.geometry);
    assert_eq!(bits(&a.geometry.reference), bits(&b.geometry.reference));
    assert_eq!(
        bits(&a.interaction),
        bits(&b.interaction),
        "interaction matrix"
    );
    assert_eq!(
        a.flat_norm_per_photon.to_bits(),
        b.flat_norm_per_photon.to_bits()
    );
    let s: Vec<f64> = (0..a.geometry.reference.len())
        .map(|i| ((i * 37 % 11) as f64 - 5.0) * 1e-3)
        .collect();
    assert_eq!(
        bits(&a.reconstructor.solve(&s)),
        bits(&b.reconstructor.solve(&s)),
        "reconstructor"
    );
}

fn files(dir: &std::path::Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.count())
}

#[test]
fn a_cached_calibration_is_bit_identical_to_a_fresh_one_and_runs_the_same_loop() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = CalibrationCache::new(tmp.path().join("cal"), "test");
    let fresh = System::new(small()).unwrap();
    assert_eq!(fresh.calibration_source, CalibrationSource::Fresh);
    let stored = System::new_cached(small(), Some(&cache)).unwrap();
    assert_eq!(stored.calibration_source, CalibrationSource::Stored);
    assert_eq!(files(cache.dir()), 1);
    let cached = System::new_cached(small(), Some(&cache)).unwrap();
    assert_eq!(cached.calibration_source, CalibrationSource::Cached);
    same_calibration(&fresh, &stored);
    same_calibration(&fresh, &cached);
    let run = |s: &System| {
        let mut r = s.run(&mut NoProcessing, |_| {}).unwrap();
        r.ms_per_iteration_median = 0.0; // a timing
        r
    };
    assert_eq!(
        run(&fresh),
        run(&cached),
        "the loop on a cached calibration"
    );

    // what does not enter a calibration is a hit: magnitude, seeds, r0, gain, frame rate
    let mut other = small();
    other.run.magnitude = 15.0;
    other.run.atmosphere_seed = 77;
    other.atmosphere.r0 *= 0.8;
    other.control.gain = 0.3;
    other.telescope.frequency = 500.0;
    let hit = System::new_cached(other.clone(), Some(&cache)).unwrap();
    assert_eq!(hit.calibration_source, CalibrationSource::Cached);
    same_calibration(&System::new(other).unwrap(), &hit);
    assert_eq!(files(cache.dir()), 1);

    // fewer modes: a hit that slices; more: the missing columns only, then a hit
    let mut fewer = small();
    fewer.control.modes = Some(10);
    let f = System::new_cached(fewer.clone(), Some(&cache)).unwrap();
    assert_eq!(f.calibration_source, CalibrationSource::Cached);
    same_calibration(&System::new(fewer).unwrap(), &f);
    let mut more = small();
    more.control.modes = Some(40);
    let m = System::new_cached(more.clone(), Some(&cache)).unwrap();
    assert_eq!(
        m.calibration_source,
        CalibrationSource::Extended { from: 24 }
    );
    same_calibration(&System::new(more.clone()).unwrap(), &m);
    let again = System::new_cached(more, Some(&cache)).unwrap();
    assert_eq!(again.calibration_source, CalibrationSource::Cached);
    same_calibration(&m, &again);
    assert_eq!(files(cache.dir()), 1);

    // a damaged file is a miss: recalibrated, replaced, the same bits
    let path = std::fs::read_dir(cache.dir())
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    let repaired = System::new_cached(small(), Some(&cache)).unwrap();
    assert_eq!(repaired.calibration_source, CalibrationSource::Stored);
    same_calibration(&fresh, &repaired);
    std::fs::write(&path, &bytes[..100]).unwrap();
    let repaired = System::new_cached(small(), Some(&cache)).unwrap();
    assert_eq!(repaired.calibration_source, CalibrationSource::Stored);
    same_calibration(&fresh, &repaired);
}

#[test]
fn every_calibration_key_changes_the_cache_file() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = CalibrationCache::new(tmp.path(), "test");
    let key = |c: &ScaoConfig| cache.key_of(&c.clone().check().unwrap()).unwrap();
    let base = small();
    let (base_text, base_path) = key(&base);
    let basis_file = tmp.path().join("m2c.npy");
    // key_of hashes the file's bytes (it is read as a basis only when calibrating)
    let write_basis = |v: f64| std::fs::write(&basis_file, v.to_le_bytes()).unwrap();
    type Change = Box<dyn Fn(&mut ScaoConfig)>;
    let changes: Vec<(&str, Change)> = vec![
        (
            "telescope.diameter",
            Box::new(|c| c.telescope.diameter *= 1.01),
        ),
        (
            "telescope.obstruction",
            Box::new(|c| c.telescope.obstruction += 0.01),
        ),
        (
            "telescope.resolution",
            Box::new(|c| c.telescope.resolution += 4),
        ),
        (
            "pyramid.modulation",
            Box::new(|c| c.pyramid.modulation += 0.5),
        ),
        (
            "pyramid.modulation_points",
            Box::new(|c| c.pyramid.modulation_points += 4),
        ),
        ("pyramid.fft_size", Box::new(|c| c.pyramid.fft_size += 16)),
        (
            "pyramid.face_shift",
            Box::new(|c| c.pyramid.face_shift += 1),
        ),
        ("pyramid.binning", Box::new(|c| c.pyramid.binning = 2)),
        ("dm.actuators", Box::new(|c| c.dm.actuators += 1)),
        ("dm.coupling", Box::new(|c| c.dm.coupling += 0.01)),
        (
            "dm.valid_margin_pitch",
            Box::new(|c| c.dm.valid_margin_pitch += 0.1),
        ),
        (
            "photometry.wavelength",
            Box::new(|c| c.photometry.wavelength *= 1.01),
        ),
        ("atmosphere.l0", Box::new(|c| c.atmosphere.l0 += 1.0)),
        (
            "control.push_pull",
            Box::new(|c| c.control.push_pull *= 2.0),
        ),
        (
            "control.valid_modulation",
            Box::new(|c| c.control.valid_modulation += 1.0),
        ),
        (
            "control.valid_light_ratio",
            Box::new(|c| c.control.valid_light_ratio += 0.01),
        ),
    ];
    let mut paths = vec![base_path.clone()];
    for (name, change) in &changes {
        let mut c = base.clone();
        change(&mut c);
        let (text, path) = key(&c);
        assert_ne!(text, base_text, "{name} is not in the key");
        assert!(
            !paths.contains(&path),
            "{name}: the same file as another key"
        );
        paths.push(path);
    }
    // the code version, and a basis file's content (same path, other bytes)
    let (_, other_code) = CalibrationCache::new(tmp.path(), "other code")
        .key_of(&base.clone().check().unwrap())
        .unwrap();
    assert!(!paths.contains(&other_code));
    let mut from_file = base.clone();
    from_file.control.modal_basis = ModalBasisConfig::File {
        path: basis_file.clone(),
    };
    write_basis(1.0);
    let (_, first) = key(&from_file);
    write_basis(2.0);
    let (_, second) = key(&from_file);
    assert_ne!(first, second, "the basis file's bytes are not in the key");
    assert!(!paths.contains(&first));
    // what a calibration does not depend on keeps the key
    let mut same = base.clone();
    same.run.magnitude = 16.0;
    same.run.noise_seed = 5;
    same.control.modes = Some(3);
    same.detector.ron = 3.0;
    assert_eq!(key(&same), (base_text, base_path));
}
