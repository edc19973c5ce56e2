mod common;
use std::hint::black_box;
use std::time::Instant;
use tetrad_noise::*;

fn t<F: FnMut()>(label: &str, mut f: F) {
    for _ in 0..50 { f(); }
    let reps = 200;
    let mut best = f64::MAX;
    for _ in 0..20 {
        let s = Instant::now();
        for _ in 0..reps { f(); }
        best = best.min(s.elapsed().as_secs_f64() * 1e6 / reps as f64);
    }
    println!("{label}: {best:.1} us");
}

#[test]
#[ignore]
fn prof() {
    let (frame, _) = common::four_pupils(5.0, 1.0, 12);
    for p in [2usize, 4, 8] {
        t(&format!("chen p={p}"), || { black_box(chen_sigma(black_box(frame.view()), p).unwrap()); });
    }
    let n = 64;
    let a: Vec<f64> = (0..n*n).map(|k| { let (i, j) = (k / n, k % n); 1.0 / (1.0 + (i as f64 - j as f64).abs()) + if i == j {1.0} else {0.0} }).collect();
    t("eig64", || { black_box(linalg::symmetric_eigenvalues(black_box(&a), n).unwrap()); });
    t("tridiag64", || { let mut b = a.clone(); black_box(linalg::tridiagonalize(black_box(&mut b), n).unwrap()); });
}
#[test]
#[ignore]
fn prof2() {
    let (frame, _) = common::four_pupils(5.0, 1.0, 12);
    t("cov p=8", || { black_box(chen::tmp_cov(black_box(frame.view()), 8)); });
    let c = chen::tmp_cov(frame.view(), 8);
    t("eig real cov", || { black_box(linalg::symmetric_eigenvalues(black_box(&c), 64).unwrap()); });
    t("tridiag real cov", || { let mut b = c.clone(); black_box(linalg::tridiagonalize(black_box(&mut b), 64).unwrap()); });
}
