//! Fuzz test of the sweep grid reader: at least 100 000 mutated and random TOML
//! texts derived from the grids in `experiments/grids/` go through `Grid::from_toml_str` (at
//! the `paper` scale, the `quick` scale or an odd scale name), and grids that parse through
//! `Grid::point_count` and, for the small ones, `Grid::expand`; each must give an error or a
//! valid result — never a panic, an abort, or an allocation larger than the input warrants.
//!
//! Expansion resolves every point into full loop and denoiser configs (≈ 0.1–1 ms a point), so
//! it runs on the valid grids and on the mutated grids of at most [`EXPAND_MAX`] points
//! (expanding every mutated grid would take minutes, not because of any one input: no case
//! takes more than a fraction of a second); larger ones check `point_count`
//! (bounded by `MAX_POINTS`, so a small file cannot expand to billions of points), and one
//! fixed input checks that a grid past the limit is an error naming the grid.
//!
//! **Allocation bound.** Parsing allocates the TOML document tree, its copies (scales merged,
//! axes and variants extracted) and range expansions (≤ 100 000 values per range, 32 bytes a
//! value). The largest single buffer is the `toml` lexer's token list or the document tree's
//! arrays: at worst 48 bytes per input byte (see the config fuzz tests), or a range's values.
//! Expansion adds per point a `Point` and its resolved configs, and a few constant-size tables
//! (the preset). So the largest single allocation must stay below `64 × text length + 4 MiB`
//! (the constant covers a 100 000-value range, 3.2 MB) plus `2 × points × size_of::<Point>()`
//! when expanded, and the bytes held at once below `256 × text length + 8 MiB` plus
//! `points × (64 KiB + 64 × text length)` (a point's configs may copy values of the text).

use std::time::Instant;

#[path = "../../bases/tests/fuzz_support/mod.rs"]
mod fuzz_support;

use fuzz_support::{Counting, Report, measure, text, toml_case};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use tetrad_experiments::sweep::{Grid, MAX_POINTS, Point};

#[global_allocator]
static ALLOC: Counting = Counting;

/// Inputs fed to the reader.
const CASES: u64 = 100_000;

/// Grids of at most this many points are expanded.
const EXPAND_MAX: usize = 12;

/// Largest single allocation allowed (see the module docs).
fn single_bound(len: usize, points: usize) -> usize {
    64 * len + (4 << 20) + 2 * points * std::mem::size_of::<Point>()
}

/// Most bytes held at once allowed (see the module docs).
fn peak_bound(len: usize, points: usize) -> usize {
    256 * len + (8 << 20) + points * ((64 << 10) + 64 * len)
}

fn grids() -> Vec<String> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("grids");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .expect("grids folder")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    names.sort();
    names
        .iter()
        .map(|p| std::fs::read_to_string(p).expect("grid"))
        .collect()
}

#[test]
fn grid_reader_survives_mutated_and_random_texts() {
    let _g = fuzz_support::LOCK.lock();
    let t0 = Instant::now();
    let mut seeds = grids();
    assert!(seeds.len() >= 5, "the grids are found");
    // small grids derived from the real ones (one seed), so that expansion runs often
    let small: Vec<String> = seeds
        .iter()
        .map(|g| {
            g.lines()
                .map(|l| {
                    if l.starts_with("seeds = ") {
                        "seeds = [1]".to_string()
                    } else if l.starts_with('"') && l.contains("= [") && !l.contains("[[") {
                        // an axis: its first two values
                        let (k, v) = l.split_once("= [").unwrap_or((l, ""));
                        let vals: Vec<&str> = v.trim_end_matches(']').split(',').take(2).collect();
                        format!("{k}= [{}]", vals.join(","))
                    } else {
                        l.to_string()
                    }
                })
                .collect::<Vec<_>>()
                .join("\n")
        })
        .collect();
    seeds.extend(small);
    for s in &seeds {
        Grid::from_toml_str(s, "seed.toml", "paper").expect("seed grids parse");
    }
    let extra: Vec<String> = [
        "vlt-paper",
        "paper",
        "quick",
        "noisy",
        "denoised",
        "run.magnitude",
        "denoise.alpha",
        "denoise.block",
        "control.gain",
        "control.controller.kind",
        "telescope.frequency",
        "a..b",
        ".",
        "denoise.",
        "run.iterations.x",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    // a grid past the point limit (three 100-value ranges: 10⁶ points) and a range whose
    // length is infinite are errors that say why
    let over = "name = \"over\"\nseeds = [1]\n[axes]\n\"run.magnitude\" = { from = 0, to = 99, step = 1 }\n\
                \"denoise.alpha\" = { from = 0, to = 99, step = 1 }\n\"control.gain\" = { from = 0, to = 99, step = 1 }\n";
    let e = Grid::from_toml_str(over, "over.toml", "paper")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("over.toml") && e.contains("'over'") && e.contains("limit"),
        "{e}"
    );
    let inf = "name = \"inf\"\nseeds = [1]\n[axes]\n\"run.magnitude\" = { from = -1e308, to = 1e308, step = 1e-300 }\n";
    let e = Grid::from_toml_str(inf, "inf.toml", "paper")
        .unwrap_err()
        .to_string();
    assert!(e.contains("too long"), "{e}");
    let fixed = [over.to_string(), inf.to_string()];

    let scales = ["paper", "quick", "huge", ""];
    let mut rng = Pcg64Mcg::seed_from_u64(0x1343);
    let mut report = Report::new("Grid::from_toml_str + expand");
    let (mut expanded, mut points_total) = (0u64, 0usize);
    for case in 0..CASES {
        let input = toml_case(&mut rng, case, &fixed, &seeds, &extra);
        let scale = scales[rng.random_range(0..scales.len())];
        // the valid grids themselves are expanded whatever their size
        let expand_max = if (case as usize) < fixed.len() + seeds.len() {
            MAX_POINTS
        } else {
            EXPAND_MAX
        };
        let tc = Instant::now();
        let m = measure(case, input.as_bytes(), || {
            let g = match Grid::from_toml_str(&input, "fuzz.toml", scale) {
                Ok(g) => g,
                Err(_) => return None,
            };
            let n = g.point_count().expect("a parsed grid is within the limit");
            assert!(n <= MAX_POINTS);
            if n <= expand_max {
                if let Ok(p) = g.expand() {
                    assert_eq!(p.len(), n, "expand makes point_count points");
                    return Some(Some(n));
                }
                return Some(None);
            }
            Some(None)
        });
        let dt = tc.elapsed().as_secs_f64();
        if dt > 0.5 {
            eprintln!("[grid] slow case {case}: {dt:.1} s");
        }
        let points = match &m.outcome {
            Ok(Some(p)) => {
                report.accepted += 1;
                if let Some(n) = p {
                    expanded += 1;
                    points_total += n;
                }
                p.unwrap_or(0)
            }
            _ => 0,
        };
        report.check(
            &m,
            input.len(),
            single_bound(input.len(), points),
            peak_bound(input.len(), points),
            || format!("scale {scale:?}, {}", text(&input)),
        );
    }
    eprintln!("[grid] {expanded} grids expanded ({points_total} points)");
    report.finish(t0.elapsed());
    report.require_accepted(6_000);
    assert!(
        expanded >= 1_500,
        "{expanded} grids expanded, at least 1500 expected"
    );
}
