//! Committed results and the grids said to have made them: every run of a results CSV is named
//! by the hash of its resolved run spec (steps, seeds, processor, preset values), so a grid that
//! expands to exactly the CSV's hashes is the provenance of its data.

use std::collections::BTreeSet;
use std::path::Path;

use tetrad_experiments::sweep::Grid;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The hash column of a merged CSV (the second field; the first, the point name, is quoted).
fn csv_hashes(path: &Path) -> BTreeSet<String> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let rest = l.rsplit_once('"').map_or(l, |(_, r)| r);
            rest.trim_start_matches(',')
                .split(',')
                .next()
                .unwrap()
                .to_string()
        })
        .collect()
}

#[test]
fn the_long_loop_grid_makes_exactly_the_runs_of_long_csv() {
    let grid = Grid::load(&root().join("results/loop-mode/long-grid.toml"), "paper").unwrap();
    let points = grid.expand().unwrap();
    let ours: BTreeSet<String> = points.iter().map(|p| p.hash.clone()).collect();
    let theirs = csv_hashes(&root().join("results/loop-mode/long.csv"));
    assert_eq!(theirs.len(), 27);
    assert_eq!(ours, theirs);
    // and the step count the report states
    for p in &points {
        let spec = serde_json::to_value(p.spec.as_ref().unwrap()).unwrap();
        let text = spec.to_string();
        assert!(text.contains("\"iterations\":3000"), "{}", p.name);
        assert!(text.contains("\"discard\":200"), "{}", p.name);
    }
}

/// The cluster recipe of docs/cli.md: `tetrad sweep slurm experiments/grids/NAME.toml`, then
/// `tetrad experiment NAME --runs RUNS` finds every run in the cache. It does when the grid
/// file and the grid compiled into the binary expand to the same run hashes, at both scales.
#[test]
fn every_figure_grid_file_makes_the_runs_of_its_experiment() {
    for e in tetrad_experiments::figures::EXPERIMENTS {
        // fig6-8 is fig6_8.toml, loop-mode is loop-mode.toml
        let file = [e.name.replace('-', "_"), e.name.to_string()]
            .iter()
            .map(|n| root().join(format!("experiments/grids/{n}.toml")))
            .find(|p| p.exists())
            .unwrap_or_else(|| panic!("no grid file for {}", e.name));
        for scale in ["quick", "paper"] {
            let from_file: BTreeSet<String> = Grid::load(&file, scale)
                .unwrap()
                .expand()
                .unwrap()
                .into_iter()
                .map(|p| p.hash)
                .collect();
            let built_in: BTreeSet<String> = Grid::from_toml_str(e.grid, e.name, scale)
                .unwrap()
                .expand()
                .unwrap()
                .into_iter()
                .map(|p| p.hash)
                .collect();
            assert!(!from_file.is_empty());
            assert_eq!(from_file, built_in, "{} at {scale} scale", e.name);
        }
    }
}
