//! The scratch-reusing estimators (`*_with`, `NoiseModel::global_sigma_with`) give the bits of
//! the allocating ones on many frames, sizes, layouts and parameters, whatever the scratch
//! served before; they report the same errors; and once warmed up on a frame size they make no
//! heap allocation (counted per thread by this test's own global allocator).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ndarray::{Array2, ArrayView2, s};
use tetrad_noise::{
    ChenPca, FixedSigma, Mad, Multilayer, MultilayerParams, NoiseError, NoiseModel, NoiseScratch,
    chen_sigma, chen_sigma_with, mad_sigma, mad_sigma_with, multilayer_sigma,
    multilayer_sigma_with,
};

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
fn allocations_of<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = ALLOCATIONS.with(Cell::get);
    let value = f();
    (value, ALLOCATIONS.with(Cell::get) - before)
}

/// Frames of several kinds: white noise, smooth blobs, four pupils at low and high flux,
/// integer photon counts, a constant and an all-zero frame.
fn frames(rows: usize, cols: usize, seed: u64) -> Vec<Array2<f32>> {
    let clean = common::blobs(rows, cols);
    let mut out = vec![
        common::add_gaussian(&Array2::zeros((rows, cols)), 1.3, seed),
        common::add_gaussian(&clean, 2.0, seed + 1),
        common::add_gaussian(&common::flat(rows, cols), 0.5, seed + 2),
    ];
    for (k, level) in [0.3f32, 5.0, 30.0].into_iter().enumerate() {
        let f = common::add_gaussian(&clean, 1.0, seed + 3 + k as u64);
        out.push(f.mapv(|v| (v * level).round() / level.max(1.0)));
    }
    out.push(Array2::from_elem((rows, cols), 7.25));
    out.push(Array2::zeros((rows, cols)));
    out
}

/// Frame sizes in an order that makes the scratch grow, shrink and grow again.
const SIZES: &[(usize, usize)] = &[
    (48, 48),
    (9, 13),
    (64, 64),
    (37, 50),
    (4, 4),
    (16, 24),
    (48, 48),
    (5, 31),
    (128, 96),
];

fn bits(r: &Result<f64, NoiseError>) -> Result<u64, NoiseError> {
    r.clone().map(f64::to_bits)
}

/// Every estimator on `frame`, through the allocating path and through `scratch`.
fn compare(frame: ArrayView2<'_, f32>, scratch: &mut NoiseScratch) {
    let dim = frame.dim();
    assert_eq!(
        bits(&mad_sigma_with(frame, scratch)),
        bits(&mad_sigma(frame)),
        "mad, {dim:?}"
    );
    for patch in [1, 2, 3, 5, 8, 11] {
        assert_eq!(
            bits(&chen_sigma_with(frame, patch, scratch)),
            bits(&chen_sigma(frame, patch)),
            "chen p={patch}, {dim:?}"
        );
    }
    for (levels, patch) in [(3, 8), (1, 8), (5, 4), (2, 3), (4, 12)] {
        let params = MultilayerParams { levels, patch };
        assert_eq!(
            bits(&multilayer_sigma_with(frame, &params, scratch)),
            bits(&multilayer_sigma(frame, &params).map(|r| r.sigma)),
            "multilayer {params:?}, {dim:?}"
        );
    }
    // the models: `estimate`'s constant map holds the scratch path's σ as f32
    let models: [&dyn NoiseModel; 5] = [
        &Mad,
        &ChenPca::default(),
        &ChenPca { patch: 3 },
        &Multilayer::default(),
        &FixedSigma { sigma: 1.75 },
    ];
    for model in models {
        let fast = model
            .global_sigma_with(frame, scratch)
            .expect("a built-in global model");
        match (fast, model.estimate(frame)) {
            (Ok(s), Ok(e)) => {
                let map_bits = e.uniform_sigma().map(f32::to_bits);
                assert_eq!(Some((s as f32).to_bits()), map_bits, "{}", model.name());
            }
            (Err(a), Err(b)) => assert_eq!(format!("{a:?}"), format!("{b:?}"), "{}", model.name()),
            (a, b) => panic!("{}: {a:?} vs {b:?}", model.name()),
        }
    }
}

#[test]
fn scratch_path_is_bit_identical_to_the_allocating_path() {
    let mut scratch = NoiseScratch::new();
    for (i, &(rows, cols)) in SIZES.iter().enumerate() {
        for frame in frames(rows, cols, 100 + 10 * i as u64) {
            compare(frame.view(), &mut scratch);
            // non-contiguous views: transposed, and every other column of a wider frame
            compare(frame.t(), &mut scratch);
            let wide = Array2::from_shape_fn((rows, 2 * cols), |(r, c)| {
                if c % 2 == 0 {
                    frame[[r, c / 2]]
                } else {
                    f32::NAN
                }
            });
            compare(wide.slice(s![.., ..;2]), &mut scratch);
        }
        // a fresh scratch gives the same bits as a used one
        let f = &frames(rows, cols, 7)[1];
        let mut fresh = NoiseScratch::default();
        for patch in [2, 8] {
            assert_eq!(
                bits(&chen_sigma_with(f.view(), patch, &mut fresh)),
                bits(&chen_sigma_with(f.view(), patch, &mut scratch))
            );
        }
    }
}

/// Equal results, errors compared by their `Debug` text (a NaN pixel value is not `==` to
/// itself).
#[track_caller]
fn assert_same<T: std::fmt::Debug>(a: T, b: T) {
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
}

#[test]
fn scratch_path_reports_the_same_errors() {
    let mut scratch = NoiseScratch::default();
    let mut nan = common::add_gaussian(&common::blobs(20, 20), 1.0, 3);
    nan[[11, 6]] = f32::NAN;
    let mut inf = nan.clone();
    inf[[11, 6]] = 1.0;
    inf[[19, 19]] = f32::NEG_INFINITY;
    // valid for MAD, too small for the others (or for large patches)
    let tiny = Array2::<f32>::ones((3, 9));
    let one = Array2::<f32>::ones((1, 1));
    for frame in [&nan, &inf, &tiny, &one] {
        let f = frame.view();
        assert_same(mad_sigma_with(f, &mut scratch), mad_sigma(f));
        for patch in [0, 1, 4, 33] {
            assert_same(
                chen_sigma_with(f, patch, &mut scratch),
                chen_sigma(f, patch),
            );
        }
        for (levels, patch) in [(0, 8), (3, 0), (3, 40), (3, 8)] {
            let params = MultilayerParams { levels, patch };
            assert_same(
                multilayer_sigma_with(f, &params, &mut scratch),
                multilayer_sigma(f, &params).map(|r| r.sigma),
            );
        }
        // a failed estimate leaves the scratch usable
        let good = common::add_gaussian(&common::blobs(24, 24), 1.0, 9);
        compare(good.view(), &mut scratch);
    }
    let bad_fixed = FixedSigma { sigma: -1.0 };
    let f = tiny.view();
    assert_same(
        bad_fixed.global_sigma_with(f, &mut scratch),
        Some(bad_fixed.estimate(f).map(|_| 0.0)),
    );
}

#[test]
fn no_allocation_after_the_first_frame_of_a_size() {
    let params = MultilayerParams::default();
    for &(rows, cols) in &[(48, 48), (37, 50), (128, 96), (48, 48)] {
        let set = frames(rows, cols, 55);
        let mut scratch = NoiseScratch::default();
        // warm-up on one frame of the size
        let warm = set[0].view();
        mad_sigma_with(warm, &mut scratch).unwrap();
        chen_sigma_with(warm, 8, &mut scratch).unwrap();
        multilayer_sigma_with(warm, &params, &mut scratch).unwrap();
        let models: [&dyn NoiseModel; 3] = [&Mad, &ChenPca::default(), &Multilayer::default()];
        let (_, n) = allocations_of(|| {
            for f in &set {
                let f = f.view();
                mad_sigma_with(f, &mut scratch).unwrap();
                chen_sigma_with(f, 8, &mut scratch).unwrap();
                multilayer_sigma_with(f, &params, &mut scratch).unwrap();
                for model in models {
                    model.global_sigma_with(f, &mut scratch).unwrap().unwrap();
                }
            }
        });
        assert_eq!(n, 0, "{n} allocations on {rows}x{cols} frames");
        // ... and for contrast, the allocating multilayer path allocates
        let (_, n) = allocations_of(|| multilayer_sigma(warm, &params).unwrap());
        assert!(n > 0);
    }
}
