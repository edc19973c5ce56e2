//! The pyramid WFS against OOPAO: the flat-wavefront frame of the VLT system.

use std::path::Path;

use tetrad_sim::optics::pyramid::{Pyramid, PyramidConfig};
use tetrad_sim::optics::telescope::{Photometry, TelescopeConfig};

fn read_f32(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    npy.into_vec::<f32>().unwrap()
}

#[test]
fn flat_frame_matches_oopao() {
    let tel = TelescopeConfig {
        diameter: 8.0,
        obstruction: 0.0,
        resolution: 80,
        frequency: 1000.0,
    };
    let cfg = PyramidConfig {
        fft_size: 192,
        face_shift: 48,
        modulation: 3.0,
        modulation_points: 20,
        binning: 4,
    };
    let pyr = Pyramid::new(&cfg, &tel, 790e-9);
    let area = tel.area();
    let phot = Photometry {
        wavelength: 790e-9,
        zero_point: 1e10,
        throughput: 0.7,
    };
    let photons = phot.photons_per_frame(10.0, &tel);
    eprintln!("area {area:.3} m², photons at mag 10: {photons:.1}");
    let frame = pyr.frame(&vec![0.0; 80 * 80], 35308.0);
    assert_eq!(frame.len(), 48 * 48);
    let sum: f64 = frame.iter().sum();
    assert!((sum - 35308.0).abs() < 1e-6 * 35308.0);
    let reference = read_f32(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/oopao-vlt/ref_frame_flat_mag10.npy"),
    );
    let r: Vec<f64> = reference.iter().map(|&v| v as f64).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (ma, mb) = (mean(&frame), mean(&r));
    let cov: f64 = frame.iter().zip(&r).map(|(a, b)| (a - ma) * (b - mb)).sum();
    let va: f64 = frame.iter().map(|a| (a - ma).powi(2)).sum();
    let vb: f64 = r.iter().map(|b| (b - mb).powi(2)).sum();
    let corr = cov / (va * vb).sqrt();
    let peak = r.iter().copied().fold(0.0, f64::max);
    let max_diff = frame
        .iter()
        .zip(&r)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "correlation with OOPAO's flat frame: {corr:.6}, largest pixel difference {:.3} % of the peak",
        100.0 * max_diff / peak
    );
    for row in [2usize, 10, 21, 24] {
        let ours: Vec<String> = (0..24)
            .map(|c| format!("{:.1}", frame[row * 48 + c]))
            .collect();
        let theirs: Vec<String> = (0..24).map(|c| format!("{:.1}", r[row * 48 + c])).collect();
        eprintln!(
            "row {row}\n ours   {}\n theirs {}",
            ours.join(" "),
            theirs.join(" ")
        );
    }
    assert!(corr > 0.9999, "correlation {corr}");
    assert!(
        max_diff < 0.01 * peak,
        "largest pixel difference {max_diff} e- (peak {peak})"
    );
}
