//! Fuzz test of the loop config reader: at least 100 000 mutated and random TOML
//! texts derived from the `vlt-paper` preset go through `ScaoConfig::from_toml_str`, and every
//! config that parses through `ScaoConfig::validate` and the controller's construction
//! (`ControllerConfig::build`); each must give an error or a valid result — never a panic, an
//! abort, or an allocation larger than the input warrants. A `System` is not built: it
//! legitimately allocates per the config (screens, FFT planes, influence functions).
//!
//! Valid texts: the preset and variants (per-mode gains, CLOSE, an EMCCD detector with defects
//! and an ADC, a modal-basis file, another normalisation, explicit modes). Mutations: numbers
//! replaced by huge / negative / NaN / inf / 0 / overflowing values, values replaced by other
//! types, strings replaced, keys deleted / duplicated / renamed, lines swapped, syntax and
//! random Unicode inserted, byte-level mutations with invalid UTF-8 converted lossily, random
//! text.
//!
//! **Allocation bound.** Parsing allocates the TOML document tree and the config (lists such as
//! `layers` and `gains` copied from the text). The largest single buffer is the `toml` lexer's
//! token list: at worst one 24-byte token per input byte, in a `Vec` that may have doubled while
//! growing from its estimate (at most 8/7 × 24 bytes per input byte); the document tree's arrays: one
//! 48-byte value per 2 input bytes (`0,`), in a `Vec` that may have doubled: 48 bytes per input
//! byte. Validation only formats error messages;
//! the controller copies its gain list. So the largest single allocation must stay below
//! `64 × text length + 64 KiB`, and the bytes held at once below `256 × text length + 1 MiB`.
//! One input has a 60 000-value gain list (one token per byte) to hold the bound to its worst
//! case.

#[path = "../../bases/tests/fuzz_support/mod.rs"]
mod fuzz_support;

use std::time::Instant;

use fuzz_support::{Counting, Report, measure, text, toml_case};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use tetrad_sim::control::CloseConfig;
use tetrad_sim::{ControllerConfig, ModalBasisConfig, Normalisation, ScaoConfig, preset};

#[global_allocator]
static ALLOC: Counting = Counting;

/// Inputs fed to the reader.
const CASES: u64 = 110_000;

/// Largest single allocation allowed for a text of `len` bytes (see the module docs).
fn single_bound(len: usize) -> usize {
    64 * len + (64 << 10)
}

/// Most bytes held at once allowed for a text of `len` bytes (see the module docs).
fn peak_bound(len: usize) -> usize {
    256 * len + (1 << 20)
}

/// Valid config texts.
fn seeds() -> Vec<String> {
    let text = preset("vlt-paper").expect("preset");
    let base = ScaoConfig::from_toml_str(text).expect("preset parses");
    base.validate().expect("preset validates");
    let mut out = vec![text.to_string()];
    let mut v = |f: &dyn Fn(&mut ScaoConfig)| {
        let mut c = base.clone();
        f(&mut c);
        c.validate().expect("seed configs are valid");
        out.push(toml::to_string(&c).expect("serialise"));
    };
    v(&|c| {
        c.control.modes = Some(20);
        c.control.controller = ControllerConfig::Gains {
            gains: (0..20).map(|i| 0.5 - 0.01 * f64::from(i)).collect(),
        };
    });
    v(&|c| {
        c.control.controller = ControllerConfig::Close(CloseConfig::default());
        c.control.normalisation = Normalisation::Mean;
    });
    v(&|c| {
        c.detector.em_gain = 300.0;
        c.detector.hot_pixels = 3;
        c.detector.dead_pixels = 2;
        c.detector.adc_step = 0.5;
        c.detector.adc_bits = 14;
        c.detector.dark_current = 0.01;
        c.control.normalisation = Normalisation::Calibrated;
    });
    v(&|c| {
        c.control.modal_basis = ModalBasisConfig::File {
            path: "data/oopao-vlt/M2C_KL.npy".into(),
        };
        c.telescope.frequency = 500.0;
        c.atmosphere.layers.truncate(1);
    });
    out
}

#[test]
fn loop_config_reader_survives_mutated_and_random_texts() {
    let _g = fuzz_support::LOCK.lock();
    let t0 = Instant::now();
    let seeds = seeds();
    // the worst case of the bound, fed once (too slow to mutate 100 000 times)
    let big = {
        let mut c = ScaoConfig::from_toml_str(&seeds[0]).expect("preset");
        c.control.controller = ControllerConfig::Gains {
            gains: vec![0.0; 60_000],
        };
        toml::to_string(&c)
            .expect("serialise")
            .replace("0.0,", "0,")
    };
    let extra: Vec<String> = [
        "kl",
        "file",
        "integrator",
        "gains",
        "close",
        "frame",
        "mean",
        "calibrated",
        "data/oopao-vlt/M2C_KL.npy",
        "/nonexistent.npy",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut rng = Pcg64Mcg::seed_from_u64(0x1342);
    let mut report = Report::new("ScaoConfig::from_toml_str + validate");
    let mut valid = 0u64;
    for case in 0..CASES {
        let input = toml_case(&mut rng, case, std::slice::from_ref(&big), &seeds, &extra);
        let m = measure(case, input.as_bytes(), || {
            let cfg = match ScaoConfig::from_toml_str(&input) {
                Ok(c) => c,
                Err(_) => return (false, false),
            };
            let ok =
                cfg.validate().is_ok() && cfg.control.controller.build(cfg.control.gain).is_ok();
            (true, ok)
        });
        if let Ok((parsed, ok)) = m.outcome {
            report.accepted += u64::from(parsed);
            valid += u64::from(ok);
        }
        report.check(
            &m,
            input.len(),
            single_bound(input.len()),
            peak_bound(input.len()),
            || text(&input),
        );
    }
    eprintln!("[loop config] {valid} parsed configs validated");
    report.finish(t0.elapsed());
    report.require_accepted(3_500);
    assert!(
        valid >= 3_000,
        "{valid} configs validated, at least 3000 expected"
    );
}
