//! The C API called from Rust: results equal the Rust denoiser bit for bit for every thread
//! mode, one handle per thread works, and every misuse gives its code and message.

mod common;
use common::frame;
use std::ffi::{CStr, CString};

use ndarray::Array2;
use tetrad::{
    TetradDenoiser, TetradStatus, tetrad_denoise, tetrad_denoise_f64, tetrad_denoise_strided,
    tetrad_free, tetrad_last_error, tetrad_new, tetrad_reset, tetrad_version,
};
use tetrad_denoise::{DenoiseConfig, Denoiser};

fn new(toml: &str, threads: u32) -> *mut TetradDenoiser {
    let c = CString::new(toml).unwrap();
    // SAFETY: a NUL-terminated string.
    unsafe { tetrad_new(c.as_ptr(), threads) }
}

fn last_error() -> String {
    // SAFETY: never NULL, NUL-terminated.
    unsafe { CStr::from_ptr(tetrad_last_error()) }
        .to_str()
        .unwrap()
        .to_string()
}

/// Denoise through the C API: (status, output, σ̂).
fn denoise(
    h: *mut TetradDenoiser,
    f: &[f32],
    rows: usize,
    cols: usize,
) -> (TetradStatus, Vec<f32>, f32) {
    let mut out = vec![0f32; rows * cols];
    let mut sigma = -1f32;
    // SAFETY: rows × cols floats (the callers pass frames of that length).
    let s = unsafe { tetrad_denoise(h, f.as_ptr(), rows, cols, out.as_mut_ptr(), &mut sigma) };
    (s, out, sigma)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn every_thread_mode_gives_the_rust_bits() {
    let d = Denoiser::new(DenoiseConfig::default()).unwrap();
    let frames: Vec<Vec<f32>> = (0..3).map(|i| frame(48, 48, i)).collect();
    for threads in [1, 0, 2] {
        let h = new("", threads);
        assert!(!h.is_null());
        for f in &frames {
            let expected = d
                .denoise(Array2::from_shape_vec((48, 48), f.clone()).unwrap().view())
                .unwrap();
            let (s, out, sigma) = denoise(h, f, 48, 48);
            assert_eq!(s, TetradStatus::Ok);
            assert_eq!(last_error(), "");
            assert_eq!(
                bits(&out),
                bits(expected.frame.as_slice().unwrap()),
                "threads {threads}"
            );
            assert_eq!(sigma.to_bits(), expected.sigma.to_bits());
        }
        // SAFETY: a live handle.
        unsafe { tetrad_free(h) };
    }
}

#[test]
fn the_wiener_stage_and_soft_shrinkage_give_the_rust_bits() {
    for toml in [
        "wiener = true\n",
        "shrinkage = \"soft\"\nalpha = 1.0\nwiener = true\n",
    ] {
        let d = Denoiser::new(DenoiseConfig::from_toml_str(toml).unwrap()).unwrap();
        let h = new(toml, 1);
        assert!(!h.is_null(), "{toml}: {}", last_error());
        for i in 0..2 {
            let f = frame(48, 48, 30 + i);
            let expected = d
                .denoise(Array2::from_shape_vec((48, 48), f.clone()).unwrap().view())
                .unwrap();
            let (s, out, _) = denoise(h, &f, 48, 48);
            assert_eq!(s, TetradStatus::Ok);
            assert_eq!(
                bits(&out),
                bits(expected.frame.as_slice().unwrap()),
                "{toml}"
            );
        }
        // SAFETY: a live handle.
        unsafe { tetrad_free(h) };
    }
    assert!(new("wiener = true\nloop_refresh = 4\ntemporal = 1\n", 1).is_null());
    assert!(last_error().contains("wiener"), "{}", last_error());
}

#[test]
fn one_handle_per_thread_gives_the_single_thread_bits() {
    let frames: Vec<Vec<f32>> = (0..8).map(|i| frame(48, 48, 10 + i)).collect();
    let single = new("", 1);
    let expected: Vec<Vec<u32>> = frames
        .iter()
        .map(|f| bits(&denoise(single, f, 48, 48).1))
        .collect();
    // SAFETY: a live handle.
    unsafe { tetrad_free(single) };
    std::thread::scope(|s| {
        for (fs, es) in frames.chunks(4).zip(expected.chunks(4)) {
            s.spawn(move || {
                let h = new("", 1);
                for _ in 0..2 {
                    for (f, e) in fs.iter().zip(es) {
                        let (st, out, _) = denoise(h, f, 48, 48);
                        assert_eq!(st, TetradStatus::Ok);
                        assert_eq!(&bits(&out), e);
                    }
                }
                // SAFETY: a live handle, used by this thread only.
                unsafe { tetrad_free(h) };
            });
        }
    });
}

#[test]
fn strided_and_double_variants_agree() {
    let h = new("", 1);
    let (rows, cols, stride) = (40, 44, 50);
    let f = frame(rows, cols, 5);
    let (_, plain, sigma) = denoise(h, &f, rows, cols);
    let mut padded = vec![f32::NAN; rows * stride];
    for r in 0..rows {
        padded[r * stride..r * stride + cols].copy_from_slice(&f[r * cols..(r + 1) * cols]);
    }
    let mut out = vec![-7f32; rows * stride];
    let mut s2 = 0f32;
    // SAFETY: (rows − 1)·stride + cols floats each.
    let st = unsafe {
        tetrad_denoise_strided(
            h,
            padded.as_ptr(),
            rows,
            cols,
            stride,
            out.as_mut_ptr(),
            stride,
            &mut s2,
        )
    };
    assert_eq!(st, TetradStatus::Ok, "{}", last_error());
    for r in 0..rows {
        assert_eq!(
            bits(&out[r * stride..r * stride + cols]),
            bits(&plain[r * cols..(r + 1) * cols])
        );
        assert!(
            out[r * stride + cols..(r + 1) * stride]
                .iter()
                .all(|&v| v == -7.0)
        );
    }
    assert_eq!(s2, sigma);
    let f64s: Vec<f64> = f.iter().map(|&v| f64::from(v)).collect();
    let mut out64 = vec![0f64; rows * cols];
    let mut s64 = 0f64;
    // SAFETY: rows × cols doubles each.
    let st =
        unsafe { tetrad_denoise_f64(h, f64s.as_ptr(), rows, cols, out64.as_mut_ptr(), &mut s64) };
    assert_eq!(st, TetradStatus::Ok);
    assert!(out64.iter().zip(&plain).all(|(a, &b)| *a == f64::from(b)));
    assert_eq!(s64, f64::from(sigma));
    // SAFETY: a live handle.
    unsafe { tetrad_free(h) };
}

#[test]
fn errors_have_codes_and_the_rust_messages() {
    // SAFETY: a static NUL-terminated string.
    let v = unsafe { CStr::from_ptr(tetrad_version()) };
    assert_eq!(v.to_str().unwrap(), env!("CARGO_PKG_VERSION"));

    // configuration errors: NULL handle, message as the Rust error's Display
    for toml in ["alpha = ", "nosuchkey = 1", "alpha = -1.0", "block = 0"] {
        assert!(new(toml, 1).is_null());
        let expected = DenoiseConfig::from_toml_str(toml).unwrap_err().to_string();
        assert_eq!(last_error(), expected);
    }
    // SAFETY: NULL is allowed (and rejected).
    assert!(unsafe { tetrad_new(std::ptr::null(), 1) }.is_null());
    assert!(last_error().contains("NULL"));
    let bad_utf8 = [0xffu8, 0];
    // SAFETY: NUL-terminated bytes.
    assert!(unsafe { tetrad_new(bad_utf8.as_ptr().cast(), 1) }.is_null());
    assert!(last_error().contains("UTF-8"));

    let h = new("", 1);
    let f = frame(16, 16, 1);
    let mut out = vec![0f32; 256];
    // NULL handle, input, output
    let null_h = std::ptr::null_mut();
    // SAFETY: every pointer is NULL or a 16 × 16 buffer.
    unsafe {
        let n = std::ptr::null_mut();
        assert_eq!(
            tetrad_denoise(null_h, f.as_ptr(), 16, 16, out.as_mut_ptr(), n),
            TetradStatus::NullPointer
        );
        assert_eq!(last_error(), "handle is NULL");
        assert_eq!(
            tetrad_denoise(h, std::ptr::null(), 16, 16, out.as_mut_ptr(), n),
            TetradStatus::NullPointer
        );
        assert_eq!(last_error(), "in is NULL");
        assert_eq!(
            tetrad_denoise(h, f.as_ptr(), 16, 16, n, n),
            TetradStatus::NullPointer
        );
        assert_eq!(last_error(), "out is NULL");
        // zero sizes
        assert_eq!(
            tetrad_denoise(h, f.as_ptr(), 0, 16, out.as_mut_ptr(), n),
            TetradStatus::InvalidArgument
        );
        assert_eq!(
            last_error(),
            "frame of 0x16 pixels: rows and cols must be at least 1"
        );
        // overflowing sizes
        assert_eq!(
            tetrad_denoise(h, f.as_ptr(), usize::MAX, 2, out.as_mut_ptr(), n),
            TetradStatus::InvalidArgument
        );
        // in place
        assert_eq!(
            tetrad_denoise(h, out.as_ptr(), 16, 16, out.as_mut_ptr(), n),
            TetradStatus::InvalidArgument
        );
        assert!(last_error().contains("overlap"));
        // misaligned
        let bytes = f.as_ptr().cast::<u8>().add(1).cast::<f32>();
        assert_eq!(
            tetrad_denoise(h, bytes, 4, 4, out.as_mut_ptr(), n),
            TetradStatus::InvalidArgument
        );
        // stride too small
        assert_eq!(
            tetrad_denoise_strided(h, f.as_ptr(), 8, 16, 15, out.as_mut_ptr(), 16, n),
            TetradStatus::InvalidArgument
        );
    }
    let d = Denoiser::new(DenoiseConfig::default()).unwrap();
    // a frame smaller than a block
    let tiny = frame(4, 6, 2);
    let (s, _, _) = denoise(h, &tiny, 4, 6);
    assert_eq!(s, TetradStatus::FrameTooSmall);
    let rust = d
        .denoise(Array2::from_shape_vec((4, 6), tiny).unwrap().view())
        .unwrap_err();
    assert_eq!(last_error(), rust.to_string());
    assert_eq!(
        last_error(),
        "frame of 4x6 pixels is smaller than one 8x8 block"
    );
    // a non-finite pixel
    let mut nan = frame(16, 16, 3);
    nan[5 * 16 + 7] = f32::INFINITY;
    let (s, _, _) = denoise(h, &nan, 16, 16);
    assert_eq!(s, TetradStatus::NonFinite);
    assert_eq!(last_error(), "pixel (row 5, col 7) is not finite (inf)");
    // a double beyond float's range
    let mut big = vec![1f64; 256];
    big[3] = 1e300;
    let mut out64 = vec![0f64; 256];
    // SAFETY: 16 × 16 doubles each.
    let s = unsafe {
        tetrad_denoise_f64(
            h,
            big.as_ptr(),
            16,
            16,
            out64.as_mut_ptr(),
            std::ptr::null_mut(),
        )
    };
    assert_eq!(s, TetradStatus::NonFinite);
    assert_eq!(last_error(), "pixel (row 0, col 3) is not finite (inf)");
    // a success clears the message
    let (s, _, _) = denoise(h, &frame(16, 16, 4), 16, 16);
    assert_eq!(s, TetradStatus::Ok);
    assert_eq!(last_error(), "");
    // SAFETY: a live handle; NULL is ignored.
    unsafe {
        tetrad_free(h);
        tetrad_free(std::ptr::null_mut());
    }
}

#[test]
fn an_own_pool_of_three_threads_gives_the_same_bits() {
    // any n > 1 builds its own pool; results as above
    let h = new("sigma = 2.0", 3);
    assert!(!h.is_null());
    let f = frame(24, 24, 9);
    let one = new("sigma = 2.0", 1);
    assert_eq!(
        bits(&denoise(h, &f, 24, 24).1),
        bits(&denoise(one, &f, 24, 24).1)
    );
    // SAFETY: live handles.
    unsafe {
        tetrad_free(h);
        tetrad_free(one);
    }
}

#[test]
fn a_loop_mode_handle_filters_its_calls_as_one_series() {
    let toml = "temporal = 3\nloop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20\n";
    let frames: Vec<Vec<f32>> = (0..8).map(|i| frame(48, 48, 50 + i)).collect();
    let series = || {
        let cfg = DenoiseConfig::from_toml_str(toml).unwrap();
        let mut lm =
            tetrad_denoise::LoopDenoiser::from_denoiser(Denoiser::new(cfg).unwrap()).unwrap();
        frames
            .iter()
            .map(|f| {
                let a = Array2::from_shape_vec((48, 48), f.clone()).unwrap();
                bits(lm.denoise(a.view()).unwrap().frame.as_slice().unwrap())
            })
            .collect::<Vec<_>>()
    };
    let want = series();
    for threads in [1, 0, 2] {
        let h = new(toml, threads);
        assert!(!h.is_null(), "{}", last_error());
        for round in 0..2 {
            for (i, f) in frames.iter().enumerate() {
                let (s, out, _) = denoise(h, f, 48, 48);
                assert_eq!(s, TetradStatus::Ok);
                assert_eq!(
                    bits(&out),
                    want[i],
                    "threads {threads} round {round} frame {i}"
                );
            }
            // a new series: the same bits again
            // SAFETY: a live handle.
            assert_eq!(unsafe { tetrad_reset(h) }, TetradStatus::Ok);
        }
        // SAFETY: a live handle, freed once.
        unsafe { tetrad_free(h) };
    }
    // SAFETY: NULL is an error code, not a crash.
    assert_eq!(
        unsafe { tetrad_reset(std::ptr::null_mut()) },
        TetradStatus::NullPointer
    );
    // out-of-scope loop configs are refused at construction with the key
    assert!(new("temporal = 1\nnoise = \"map\"\n", 1).is_null());
    assert!(last_error().contains("'noise'"), "{}", last_error());
}
