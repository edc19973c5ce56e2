//! The `elt-scao` preset: it validates, its pupil, DM and photometry are what its file says
//! (checked against geometry, not against itself), and the loop runs 20 steps at full optical
//! scale (39 m pupil, 240² detector, the whole M4-like DM) on a 20-mode low-order basis — the
//! preset's own KL basis takes minutes to compute, too long for the test suite (its cost is in
//! results/elt).

use tetrad_sim::optics::dm::Dm;
use tetrad_sim::{ModalBasisConfig, NoProcessing, ScaoConfig, System, preset};

fn elt() -> ScaoConfig {
    ScaoConfig::from_toml_str(preset("elt-scao").unwrap()).unwrap()
}

#[test]
fn the_elt_preset_validates_and_its_pupil_dm_and_photons_scale_from_the_vlt() {
    let cfg = elt().check().unwrap();
    let tel = &cfg.telescope;
    // the annulus: sampled area within 1 % of π/4 D² (1 − ε²)
    let annulus = std::f64::consts::PI / 4.0 * tel.diameter.powi(2) * (1.0 - 0.28f64.powi(2));
    assert!((tel.area() / annulus - 1.0).abs() < 0.01, "{}", tel.area());
    // the same photons per unit area as vlt-paper at the same magnitude
    let vlt = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    let per_area =
        |c: &ScaoConfig| c.photometry.photons_per_frame(12.0, &c.telescope) / c.telescope.area();
    assert!((per_area(&cfg) / per_area(&vlt) - 1.0).abs() < 1e-9);
    // the DM: the actuators over the annulus and its 0.75-pitch margins, none in the hole
    let dm = Dm::new(&cfg.dm, tel);
    let pitch = tel.diameter / (cfg.dm.actuators - 1) as f64;
    let (r_out, r_in) = (
        tel.diameter / 2.0 + 0.75 * pitch,
        0.28 * tel.diameter / 2.0 - 0.75 * pitch,
    );
    let expected = std::f64::consts::PI * (r_out.powi(2) - r_in.powi(2)) / pitch.powi(2);
    let na = dm.n_actuators() as f64;
    assert!(
        (na / expected - 1.0).abs() < 0.02,
        "{na} actuators, {expected:.0} expected"
    );
    assert!(
        (4000.0..5400.0).contains(&na),
        "{na} actuators: M4 has about 5300"
    );
}

#[test]
fn the_elt_preset_runs_20_steps_at_full_scale_on_a_low_order_basis() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = elt();
    // 20 low-order modes as actuator commands: the 2-D polynomials of degree 1 to 5 at the
    // actuator positions (unit pupil radius), each scaled to unit RMS command
    let (n_act, positions) = {
        let dm = Dm::new(&cfg.dm, &cfg.telescope);
        let n = cfg.dm.actuators;
        let c = (n - 1) as f64 / 2.0;
        let pos: Vec<(f64, f64)> = dm
            .valid
            .iter()
            .map(|&k| (((k % n) as f64 - c) / c, ((k / n) as f64 - c) / c))
            .collect();
        (dm.n_actuators(), pos)
    };
    let powers: Vec<(i32, i32)> = (1..=5)
        .flat_map(|deg| (0..=deg).map(move |i| (i, deg - i)))
        .take(20)
        .collect();
    let mut m2c = vec![0f32; n_act * 20];
    for (k, (px, py)) in powers.iter().enumerate() {
        let col: Vec<f64> = positions
            .iter()
            .map(|(x, y)| x.powi(*px) * y.powi(*py))
            .collect();
        let rms = (col.iter().map(|v| v * v).sum::<f64>() / n_act as f64).sqrt();
        for (a, v) in col.iter().enumerate() {
            m2c[a * 20 + k] = (v / rms) as f32;
        }
    }
    let path = tmp.path().join("m2c.npy");
    tetrad_io::npy::write_f32_atomic(&path, &[n_act as u64, 20], m2c.into_iter()).unwrap();
    cfg.control.modal_basis = ModalBasisConfig::File { path };
    cfg.control.modes = None; // Table 2 × 21.9 at mag 12 = 7227, capped at the basis's 20
    cfg.run.magnitude = 12.0;
    cfg.run.iterations = 20;
    cfg.run.discard = 5;
    let sys = System::new(cfg).unwrap();
    assert_eq!(sys.n_modes, 20);
    assert_eq!(sys.pyramid.detector_size(), 240);
    // valid pixels: one 100 px pupil's annulus (π/4 · 100² · (1 − 0.28²) ≈ 7240 px), within 3 %
    let n_valid = sys.geometry.n_valid() as f64;
    assert!(
        (n_valid / 7240.0 - 1.0).abs() < 0.03,
        "{n_valid} valid pixels"
    );
    let r = sys.run(&mut NoProcessing, |_| {}).unwrap();
    assert!(!r.diverged);
    assert_eq!(r.residual_rms_nm_per_step.len(), 20);
    assert!(
        r.residual_rms_nm_per_step
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    );
    // closing the loop on the low-order modes (most of the turbulence's variance) lowers the
    // residual from the uncorrected first steps
    let steps = &r.residual_rms_nm_per_step;
    assert!(steps[19] < 0.9 * steps[0], "{steps:?}");
}

#[test]
fn an_obstruction_outside_zero_to_one_is_an_error_naming_the_key() {
    for bad in [1.0, -0.1, f64::NAN] {
        let mut cfg = elt();
        cfg.telescope.obstruction = bad;
        let err = cfg.check().expect_err("an error").to_string();
        assert!(err.contains("telescope.obstruction"), "{bad}: {err}");
    }
}
