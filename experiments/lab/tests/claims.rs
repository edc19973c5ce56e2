//! The numbers in the reports' prose against the committed raw data: every claim of
//! `results/claims.toml` is recomputed (see `tetrad_lab::claims`), and every one of them is shown
//! to fail when its number is changed by hand.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tetrad_lab::claims::{self, ClaimsFile};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn claims_file() -> ClaimsFile {
    let path = root().join("results/claims.toml");
    let text = std::fs::read_to_string(&path).expect("results/claims.toml");
    claims::parse(&text, "results/claims.toml").expect("the claims file parses")
}

#[test]
fn the_reports_prose_matches_the_committed_data() {
    let root = root();
    let o = claims::check_file(&root, &root.join("results/claims.toml")).unwrap();
    println!(
        "claims: {} claims, {} numbers, {} reports: {}",
        o.claims,
        o.numbers,
        o.reports.len(),
        o.reports.join(", ")
    );
    let list: Vec<String> = o.failures.iter().map(ToString::to_string).collect();
    assert!(
        o.failures.is_empty(),
        "{} of {} checks disagree with the data:\n{}",
        o.failures.len(),
        o.numbers,
        list.join("\n")
    );
    // the coverage this file promises (it may grow, not shrink silently)
    for r in [
        "results/figures/paper/fig4/fig4.md",
        "results/figures/paper/fig5/fig5.md",
        "results/figures/paper/fig9-10/fig9-10.md",
        "results/summary.md",
        "results/loop-mode/README.md",
        "results/predictive/README.md",
    ] {
        assert!(o.reports.iter().any(|x| x == r), "no claim of {r}");
    }
    assert!(
        o.claims >= 70 && o.numbers >= 300,
        "{} claims, {} numbers",
        o.claims,
        o.numbers
    );
}

/// The last digit of a written number moved by 5 (`6.4` → `6.9`, `−0.1` → `−0.6`).
fn altered(n: &str) -> String {
    let mut c: Vec<char> = n.chars().collect();
    let i = c.iter().rposition(char::is_ascii_digit).expect("a digit");
    let d = c[i].to_digit(10).unwrap();
    c[i] = char::from_digit((d + 5) % 10, 10).unwrap();
    c.into_iter().collect()
}

#[test]
fn every_number_fails_when_changed_by_hand() {
    let root = root();
    let all = claims_file();
    let mut cache: BTreeMap<PathBuf, String> = BTreeMap::new();
    let mut read = |p: &Path| -> String {
        cache
            .entry(p.to_path_buf())
            .or_insert_with(|| std::fs::read_to_string(p).unwrap())
            .clone()
    };
    let mut tried = 0;
    for c in &all.claim {
        for (i, k) in c.checks.iter().enumerate() {
            let Some(n) = &k.number else { continue };
            let new = altered(n);
            // the report edited by hand at this number, and the claim's text with it
            let text = c.text.replacen(n.as_str(), &new, 1);
            let report = read(&root.join(&c.report));
            let edited = claims::replace_fragment(&report, &c.text, &text)
                .unwrap_or_else(|| panic!("{}: the text is not in {}", c.id, c.report));
            let mut one = ClaimsFile {
                data: all
                    .data
                    .iter()
                    .filter(|(name, _)| k.calc.contains(name.as_str()))
                    .map(|(a, b)| (a.clone(), b.clone()))
                    .collect(),
                claim: vec![c.clone()],
            };
            one.claim[0].text = text;
            one.claim[0].checks = vec![claims::Check {
                number: Some(new.clone()),
                ..c.checks[i].clone()
            }];
            let report_path = root.join(&c.report);
            let o = claims::check(&one, &root, &mut |p: &Path| {
                if p == report_path {
                    Ok(edited.clone())
                } else {
                    Ok(read(p))
                }
            });
            assert!(
                o.failures
                    .iter()
                    .any(|f| f.number.as_deref() == Some(new.as_str())
                        && f.message.contains("the data give")),
                "{}: {n} → {new} was not caught: {:#?}",
                c.id,
                o.failures
            );
            tried += 1;
        }
    }
    assert!(tried >= 300, "{tried} numbers changed");
}
