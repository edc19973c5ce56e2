//! Fuzz test of the filter config reader: at least 100 000 mutated and random TOML
//! texts derived from valid configs go through `DenoiseConfig::from_toml_str`, and every config
//! that parses through `Denoiser::new`; each must give an error or a valid result (a parsed
//! config validates; a built denoiser exists) — never a panic, an abort, or an allocation
//! larger than the input warrants.
//!
//! Valid texts: the default config's `to_toml_string()` and variants (α table and per-mode
//! schemes, the `map` / `gat` / `fit` noise models with a `[detector]` table, every built-in
//! basis, learned `pca:` and `dict:` basis files written to a temporary folder, fixed σ,
//! Hadamard pupils, other translations). Mutations: numbers replaced by huge / negative / NaN
//! / inf / 0 / overflowing values, whole values replaced by other types, strings replaced (by
//! other enum names and basis specs among others), keys deleted, duplicated or renamed, lines
//! swapped, syntax and random Unicode inserted, byte-level mutations with invalid UTF-8
//! converted lossily, random text.
//!
//! **Allocation bound.** Parsing allocates the TOML document tree and the config (strings and
//! lists copied from the text). The largest single buffer is the `toml` lexer's token list: at
//! worst one 24-byte token per input byte, in a `Vec` that may have doubled while growing from
//! its estimate (at most 8/7 × 24 bytes per input byte); the document tree's arrays: one
//! 48-byte value per 2 input bytes (`0,`), in a `Vec` that may have doubled: 48 bytes per input
//! byte. `Denoiser::new` allocates the
//! aggregation window (block² f32 and block f64, block ≤ 256 by validation: at most 258 KiB),
//! the basis (built-ins hold a few filter taps; a learned file is read and decoded — the files
//! here are below 40 KiB, so at most 2 × 40 KiB) and the noise model (fixed parameters).
//! So the largest single allocation of a case must stay below `64 × text length + 512 KiB`,
//! and the bytes it holds at once below `256 × text length + 2 MiB`. One input is a 60 000-value
//! `translations` list (one token per byte) to hold the bound to its worst case.
//!
//! A `pca:` / `dict:` path other than the test's own files is only opened when it does not
//! exist (an error), so that a mutated path never reads an arbitrary file (`/dev/zero`).

#[path = "../../bases/tests/fuzz_support/mod.rs"]
mod fuzz_support;

use std::path::Path;
use std::time::Instant;

use fuzz_support::{Counting, Report, measure, text, toml_case};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use tetrad_bases::BasisSpec;
use tetrad_bases::learned::{
    BasisMetadata, FORMAT, LearnedBasis, LearnedKind, TileClasses, VERSION,
};
use tetrad_denoise::alpha::TableAxis;
use tetrad_denoise::{AlphaSchemeConfig, DenoiseConfig, Denoiser};

#[global_allocator]
static ALLOC: Counting = Counting;

/// Inputs fed to the reader.
const CASES: u64 = 110_000;

/// Largest single allocation allowed for a text of `len` bytes (see the module docs).
fn single_bound(len: usize) -> usize {
    64 * len + (512 << 10)
}

/// Most bytes held at once allowed for a text of `len` bytes (see the module docs).
fn peak_bound(len: usize) -> usize {
    256 * len + (2 << 20)
}

/// Learned basis files for block 8 on 16×16 frames: an identity PCA basis and a dictionary of
/// 80 unit atoms.
fn write_bases(dir: &Path) -> (String, String) {
    let metadata = |kind| BasisMetadata {
        format: FORMAT.into(),
        version: VERSION,
        kind,
        block: 8,
        frame_rows: 16,
        frame_cols: 16,
        classes: TileClasses::Shared,
        training: serde_json::json!({"fuzz": true}),
        keep: None,
        pupils: None,
    };
    let pca = LearnedBasis {
        metadata: metadata(LearnedKind::Pca),
        keys: vec![(0, 0)],
        atoms: vec![(0..64 * 64).map(|i| f32::from(i % 65 == 0)).collect()],
        energy: vec![vec![1.0; 64]],
    };
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut atoms = Vec::new();
    for _ in 0..80 {
        let a: Vec<f32> = (0..64).map(|_| rng.random::<f32>() - 0.5).collect();
        let n = a.iter().map(|v| v * v).sum::<f32>().sqrt();
        atoms.extend(a.iter().map(|v| v / n));
    }
    let dict = LearnedBasis {
        metadata: metadata(LearnedKind::Dict),
        keys: vec![(0, 0)],
        atoms: vec![atoms],
        energy: vec![vec![1.0; 80]],
    };
    let (p, d) = (dir.join("pca8.npz"), dir.join("dict8.npz"));
    std::fs::write(&p, pca.to_npz()).expect("write pca");
    std::fs::write(&d, dict.to_npz()).expect("write dict");
    (p.display().to_string(), d.display().to_string())
}

/// Valid config texts.
fn seeds(pca: &str, dict: &str) -> Vec<String> {
    let d = DenoiseConfig::default();
    let mut out = vec![d.to_toml_string()];
    let mut v = |f: &dyn Fn(&mut DenoiseConfig)| {
        let mut c = DenoiseConfig::default();
        f(&mut c);
        c.validate().expect("seed configs are valid");
        out.push(c.to_toml_string());
    };
    v(&|c| c.basis = "dct".parse().expect("dct"));
    v(&|c| {
        c.wiener = true;
        c.shrinkage = tetrad_denoise::Shrinkage::Soft;
    });
    v(&|c| {
        c.basis = "haar".parse().expect("haar");
        c.sigma = Some(2.5);
        c.translations = vec![0.0];
        c.cycle_spin = false;
    });
    v(&|c| {
        c.basis = "bior4.4".parse().expect("bior4.4");
        c.noise = "map".parse().expect("map");
        c.detector.ron = 3.0;
        c.detector.quantization_step = 0.5;
    });
    v(&|c| {
        c.noise = "gat".parse().expect("gat");
        c.detector.excess_factor = 2.0;
        c.detector.dark = 0.1;
    });
    v(&|c| {
        c.noise = "fit".parse().expect("fit");
        c.pilot_smoothing = 2.0;
        c.pupils = "hadamard".parse().expect("hadamard");
        c.block = 4;
        c.group_size = 8;
    });
    v(&|c| {
        c.basis = BasisSpec::Tile(pca.into());
        c.levels = 0;
    });
    v(&|c| c.basis = BasisSpec::Dict(dict.into()));
    v(&|c| {
        c.alpha_scheme = AlphaSchemeConfig::Table {
            by: TableAxis::Flux,
            points: vec![[150.0, 2.5], [400.0, 1.75], [900.0, 1.0]],
        }
    });
    v(&|c| {
        c.alpha_scheme = AlphaSchemeConfig::PerMode {
            alphas: vec![0.0, 0.0, 1.75, 1.75, 2.5],
        }
    });
    let mut out2 = out.clone();
    out2.push("block = 16\nsearch_window = 48\ngroup_size = 32\nmatching = \"fft\"\n".into());
    out2.push(String::new());
    for s in &out2 {
        DenoiseConfig::from_toml_str(s).expect("seed texts parse");
    }
    out2
}

#[test]
fn filter_config_reader_survives_mutated_and_random_texts() {
    let _g = fuzz_support::LOCK.lock();
    let t0 = Instant::now();
    let dir = tempfile::tempdir().expect("temp dir");
    let (pca, dict) = write_bases(dir.path());
    let seeds = seeds(&pca, &dict);
    // the worst case of the bound, fed once (too slow to mutate 100 000 times)
    let big = format!("translations = [{}0]\n", "0,".repeat(60_000));
    let mut extra: Vec<String> = [
        "bior1.5",
        "bior4.4",
        "haar",
        "dct",
        "global",
        "map",
        "gat",
        "fit",
        "table",
        "per_mode",
        "flux",
        "magnitude",
        "frame",
        "hadamard",
        "fft",
        "direct",
        "auto",
        "paper",
        "chen",
        "mad",
        "smooth",
        "previous",
        "mean",
        "pca:",
        "dict:",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    extra.extend([
        format!("pca:{pca}"),
        format!("dict:{dict}"),
        format!("pca:{dict}"),
        format!("dict:{pca}"),
        format!("pca:{}", dir.path().display()),
        format!("kl:{pca}"),
        format!("kl:{}", dir.path().display()),
    ]);
    let own = [Path::new(&pca), Path::new(&dict)];
    let mut rng = Pcg64Mcg::seed_from_u64(0x1341);
    let mut report = Report::new("DenoiseConfig::from_toml_str + Denoiser::new");
    let mut built = 0u64;
    for case in 0..CASES {
        let input = toml_case(&mut rng, case, std::slice::from_ref(&big), &seeds, &extra);
        let m = measure(case, input.as_bytes(), || {
            let cfg = match DenoiseConfig::from_toml_str(&input) {
                Ok(c) => c,
                Err(_) => return (false, false),
            };
            assert!(cfg.validate().is_ok(), "a parsed config validates");
            // open only the test's own files or paths that do not exist
            let path = match &cfg.basis {
                BasisSpec::Tile(p) | BasisSpec::Dict(p) | BasisSpec::Frame(p) => Some(p.clone()),
                BasisSpec::Builtin(_) => None,
            };
            if let Some(p) = path
                && !own.contains(&p.as_path())
                && p.exists()
            {
                return (true, false);
            }
            (true, Denoiser::new(cfg).is_ok())
        });
        if let Ok((parsed, b)) = m.outcome {
            report.accepted += u64::from(parsed);
            built += u64::from(b);
        }
        report.check(
            &m,
            input.len(),
            single_bound(input.len()),
            peak_bound(input.len()),
            || text(&input),
        );
    }
    eprintln!("[denoise config] {built} denoisers built");
    report.finish(t0.elapsed());
    report.require_accepted(5_000);
    assert!(
        built >= 5_000,
        "{built} denoisers built, at least 5000 expected"
    );
}
