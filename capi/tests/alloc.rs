//! After a warm-up call on a frame size, a `threads = 1` handle denoises further frames of that
//! size through the C API without a single heap allocation (counted per thread by this test's
//! own global allocator), for the configurations the header documents: the default config (the
//! `paper` σ̂ estimator on every frame) included.

mod common;
use common::frame;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ffi::CString;

use tetrad::{TetradStatus, tetrad_denoise, tetrad_denoise_f64, tetrad_denoise_strided};

/// The system allocator, counting the allocations (and reallocations) of each thread.
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: nothing to count during thread teardown
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every method forwards to `System` with the caller's arguments.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made on this thread by `f`.
fn allocations_of(f: impl FnOnce()) -> u64 {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

fn new_handle(toml: &str, threads: u32) -> *mut tetrad::TetradDenoiser {
    let c = CString::new(toml).unwrap();
    // SAFETY: a NUL-terminated string.
    let h = unsafe { tetrad::tetrad_new(c.as_ptr(), threads) };
    assert!(!h.is_null(), "config {toml:?}");
    h
}

/// The configurations of the header's zero-allocation guarantee.
const ZERO_ALLOCATION: &[&str] = &[
    // the defaults: the `paper` σ̂ estimator per frame
    "",
    "estimator = \"chen\"",
    "estimator = \"mad\"",
    "estimator = \"paper\"\nbasis = \"haar\"\ncycle_spin = false",
    "estimator = \"chen\"\nblock = 4\nlevels = 2\ngroup_size = 8",
    "noise = \"global\"\nmatching = \"fft\"",
    "sigma = 2.0",
    "noise = \"gat\"",
    "sigma = 2.0\nbasis = \"haar\"",
    "sigma = 2.0\nbasis = \"bior4.4\"",
    "sigma = 2.0\nbasis = \"dct\"",
    "sigma = 1.5\nblock = 4\nlevels = 2\ncycle_spin = false\ngroup_size = 8",
    "sigma = 2.0\nmatching = \"fft\"",
    "sigma = 2.0\nalpha = 2.5\ntranslations = [0.0, 0.5]\nsine_window = false",
    // BM3D's Wiener stage (its pilot and buffers are the scratch's)
    "wiener = true",
    "sigma = 2.0\nwiener = true\nbasis = \"dct\"",
];

#[test]
fn no_allocation_after_the_first_frame_of_a_size() {
    for toml in ZERO_ALLOCATION {
        let h = new_handle(toml, 1);
        for (rows, cols) in [(48, 48), (37, 50), (48, 48)] {
            let frames: Vec<Vec<f32>> = (0..6).map(|i| frame(rows, cols, i)).collect();
            let mut out = vec![0f32; rows * cols];
            let mut sigma = 0f32;
            let run = |f: &[f32], out: &mut [f32], sigma: &mut f32| {
                // SAFETY: buffers of rows × cols floats.
                let s =
                    unsafe { tetrad_denoise(h, f.as_ptr(), rows, cols, out.as_mut_ptr(), sigma) };
                assert_eq!(s, TetradStatus::Ok);
            };
            // warm-up: buffers grow to this size
            run(&frames[0], &mut out, &mut sigma);
            let n = allocations_of(|| {
                for f in &frames[1..] {
                    run(f, &mut out, &mut sigma);
                }
            });
            assert_eq!(
                n, 0,
                "{n} allocations in 5 frames of {rows}x{cols}, config {toml:?}"
            );
            assert!(out.iter().all(|v| v.is_finite()));
        }
        // SAFETY: a live handle.
        unsafe { tetrad::tetrad_free(h) };
    }
}

#[test]
fn no_allocation_with_strides_or_doubles() {
    let h = new_handle("sigma = 2.5", 1);
    let (rows, cols, stride) = (48, 48, 64);
    let f = frame(rows, cols, 3);
    let mut padded = vec![0f32; rows * stride];
    for r in 0..rows {
        padded[r * stride..r * stride + cols].copy_from_slice(&f[r * cols..(r + 1) * cols]);
    }
    let mut out = vec![0f32; rows * stride];
    let f64s: Vec<f64> = f.iter().map(|&v| f64::from(v)).collect();
    let mut out64 = vec![0f64; rows * cols];
    let mut sigma64 = 0f64;
    let strided = |out: &mut [f32]| {
        // SAFETY: (rows − 1)·stride + cols floats each.
        let s = unsafe {
            tetrad_denoise_strided(
                h,
                padded.as_ptr(),
                rows,
                cols,
                stride,
                out.as_mut_ptr(),
                stride,
                std::ptr::null_mut(),
            )
        };
        assert_eq!(s, TetradStatus::Ok);
    };
    let doubles = |out: &mut [f64], sigma: &mut f64| {
        // SAFETY: rows × cols doubles each.
        let s =
            unsafe { tetrad_denoise_f64(h, f64s.as_ptr(), rows, cols, out.as_mut_ptr(), sigma) };
        assert_eq!(s, TetradStatus::Ok);
    };
    strided(&mut out);
    doubles(&mut out64, &mut sigma64);
    let n = allocations_of(|| {
        for _ in 0..3 {
            strided(&mut out);
            doubles(&mut out64, &mut sigma64);
        }
    });
    assert_eq!(n, 0);
    assert_eq!(sigma64, 2.5);
    for r in 0..rows {
        for c in 0..cols {
            assert_eq!(out[r * stride + c] as f64, out64[r * cols + c]);
        }
    }
    // SAFETY: a live handle.
    unsafe { tetrad::tetrad_free(h) };
}

/// The default config (the `paper` σ̂ estimator on every frame) through the strided and the
/// `double` entry points: no allocation after the warm-up, and the same bits (σ̂ included).
#[test]
fn no_allocation_with_the_default_estimator_strided_or_doubles() {
    let h = new_handle("", 1);
    let (rows, cols, stride) = (48, 48, 61);
    let frames: Vec<Vec<f32>> = (0..4).map(|i| frame(rows, cols, 20 + i)).collect();
    let padded: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| {
            let mut p = vec![f32::NAN; rows * stride];
            for r in 0..rows {
                p[r * stride..r * stride + cols].copy_from_slice(&f[r * cols..(r + 1) * cols]);
            }
            p
        })
        .collect();
    let f64s: Vec<Vec<f64>> = frames
        .iter()
        .map(|f| f.iter().map(|&v| f64::from(v)).collect())
        .collect();
    let mut out = vec![0f32; rows * stride];
    let mut out64 = vec![0f64; rows * cols];
    let mut plain = vec![0f32; rows * cols];
    let (mut sigma, mut sigma64, mut sigma_plain) = (0f32, 0f64, 0f32);
    let mut run = |i: usize| {
        // SAFETY: (rows − 1)·stride + cols floats, rows × cols doubles and floats.
        let s = unsafe {
            tetrad_denoise_strided(
                h,
                padded[i].as_ptr(),
                rows,
                cols,
                stride,
                out.as_mut_ptr(),
                stride,
                &mut sigma,
            )
        };
        assert_eq!(s, TetradStatus::Ok);
        // SAFETY: as above.
        let s = unsafe {
            tetrad_denoise_f64(
                h,
                f64s[i].as_ptr(),
                rows,
                cols,
                out64.as_mut_ptr(),
                &mut sigma64,
            )
        };
        assert_eq!(s, TetradStatus::Ok);
        // SAFETY: as above.
        let s = unsafe {
            tetrad_denoise(
                h,
                frames[i].as_ptr(),
                rows,
                cols,
                plain.as_mut_ptr(),
                &mut sigma_plain,
            )
        };
        assert_eq!(s, TetradStatus::Ok);
        assert_eq!(sigma.to_bits(), sigma_plain.to_bits());
        assert_eq!(f64::from(sigma), sigma64);
        for r in 0..rows {
            for c in 0..cols {
                let v = plain[r * cols + c];
                assert_eq!(out[r * stride + c].to_bits(), v.to_bits());
                assert_eq!(out64[r * cols + c], f64::from(v));
            }
        }
    };
    run(0);
    let n = allocations_of(|| (1..4).for_each(&mut run));
    assert_eq!(n, 0, "{n} allocations in 3 frames of each entry point");
    // SAFETY: a live handle.
    unsafe { tetrad::tetrad_free(h) };
}

/// Outside the guarantee the results are the same, with allocations per frame; printed for
/// the record (`cargo test -- --nocapture`).
#[test]
fn allocations_outside_the_guarantee_are_reported() {
    for (toml, threads) in [
        ("", 0),
        ("sigma = 2.0", 0),
        ("sigma = 2.0", 2),
        ("noise = \"map\"", 1),
    ] {
        let h = new_handle(toml, threads);
        let f = frame(48, 48, 1);
        let mut out = vec![0f32; 48 * 48];
        let run = |out: &mut [f32]| {
            // SAFETY: 48 × 48 floats each.
            let s = unsafe {
                tetrad_denoise(
                    h,
                    f.as_ptr(),
                    48,
                    48,
                    out.as_mut_ptr(),
                    std::ptr::null_mut(),
                )
            };
            assert_eq!(s, TetradStatus::Ok);
        };
        run(&mut out);
        let n = allocations_of(|| run(&mut out));
        println!(
            "config {toml:?}, threads {threads}: {n} allocations per frame on the calling \
             thread (a pool's threads not counted)"
        );
        // SAFETY: a live handle.
        unsafe { tetrad::tetrad_free(h) };
    }
}

#[test]
fn loop_mode_handles_allocate_nothing_once_their_series_is_warm() {
    // the loop modes and spatio-temporal groups: after the first frames of a series (the
    // history of L frames and every translation's kept matches), no allocation per frame
    for toml in [
        "loop_refresh = 5",
        "loop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20",
        "temporal = 3",
        "temporal = 3\nloop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20",
        "temporal = 1\nnoise = \"gat\"",
    ] {
        let h = new_handle(toml, 1);
        let frames: Vec<Vec<f32>> = (0..30).map(|i| frame(48, 48, 900 + i)).collect();
        let mut out = vec![0f32; 48 * 48];
        let mut sigma = 0f32;
        let mut run = |f: &[f32]| {
            // SAFETY: buffers of 48 × 48 floats.
            let s = unsafe { tetrad_denoise(h, f.as_ptr(), 48, 48, out.as_mut_ptr(), &mut sigma) };
            assert_eq!(s, TetradStatus::Ok);
        };
        for f in &frames[..10] {
            run(f);
        }
        let n = allocations_of(|| {
            for f in &frames[10..] {
                run(f);
            }
        });
        assert_eq!(n, 0, "{n} allocations in 20 warm frames, config {toml:?}");
        // SAFETY: a live handle.
        unsafe { tetrad::tetrad_free(h) };
    }
}
