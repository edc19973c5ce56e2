//! The phase screens against theory: the von Kármán structure function.

use tetrad_sim::optics::atmosphere::{PhaseScreen, R0_WAVELENGTH, von_karman_structure_function};

#[test]
fn structure_function_matches_von_karman_from_0_2_to_4_m() {
    let (n, dx, r0, l0) = (512, 0.1, 0.15, 25.0);
    let lags = [2usize, 5, 10, 20, 40];
    let mut d = vec![0.0f64; lags.len()];
    let mut count = 0usize;
    let k = 2.0 * std::f64::consts::PI / R0_WAVELENGTH; // OPD → phase at 500 nm
    for seed in 0..8u64 {
        let (a, b) = PhaseScreen::pair(n, dx, r0, l0, 1000 + seed);
        for s in [a, b] {
            for (li, &lag) in lags.iter().enumerate() {
                let mut acc = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        let p = s.opd[i * n + j];
                        let px = s.opd[i * n + (j + lag) % n];
                        let py = s.opd[((i + lag) % n) * n + j];
                        acc += ((px - p) * k).powi(2) + ((py - p) * k).powi(2);
                    }
                }
                d[li] += acc / (2 * n * n) as f64;
            }
            count += 1;
        }
    }
    for (li, &lag) in lags.iter().enumerate() {
        let r = lag as f64 * dx;
        let measured = d[li] / count as f64;
        let theory = von_karman_structure_function(r, r0, l0);
        let rel = measured / theory - 1.0;
        eprintln!(
            "r = {r:.1} m: D = {measured:.3} rad², von Kármán {theory:.3} ({:+.1} %)",
            100.0 * rel
        );
        assert!(rel.abs() < 0.03, "r = {r} m: {measured} vs {theory}");
    }
}
