//! The claim checker: numbers written in the prose of a report, recomputed from the committed
//! raw data beside it.
//!
//! A claims file (`results/claims.toml`) names data sets and claims:
//!
//! ```toml
//! [data]
//! fig5 = { csv = "results/figures/paper/fig5/merged.csv" }
//! control = { json = "results/control/control.json", path = "cells" }
//! tuned_noisy = { toml = "sim/presets/vlt-paper-tuned.toml", path = "noisy" }
//! bases_rel = { markdown = "results/compare-bases.md", table = 2 }
//!
//! [[claim]]
//! id = "fig5-span-15"
//! report = "results/figures/paper/fig5/fig5.md"
//! text = "it spans 6.4 points at magnitude 15"
//! checks = [
//!   { number = "6.4", calc = 'span(list(mean(fig5[run.magnitude=15, processor=denoised, denoise.alpha=1].sr_marechal_2200nm), mean(fig5[run.magnitude=15, processor=denoised, denoise.alpha=2.5].sr_marechal_2200nm))) * 100' },
//! ]
//! ```
//!
//! Each claim's `text` must occur in its report verbatim (runs of white space count as one
//! space, so a sentence may wrap), each `number` must occur in the `text`, and the value of
//! `calc` must round to the number as written: `|written − value| ≤` half a unit of its last
//! written digit (or `tol` where a check gives one). A claim in words — "on every seed", "the
//! best α" — is a check with a `value` instead (`{ value = 3, note = "every seed", calc = … }`):
//! the value the words stand for, which `calc` must give.
//!
//! `calc` is an expression over *selections*. `name[k=v, k!=v, k<=v, …].field` takes the records
//! of data set `name` whose fields match (`=` and `!=` compare numbers as numbers where both
//! are — `15` matches `15.0` — else text; `<`, `<=`, `>`, `>=` compare numbers) and
//! yields the field's values, each with a key: the record's `seed` (CSV, or the data set's `key`
//! column) or its row, or the index in an array-valued JSON/TOML field (the control
//! experiment's per-seed arrays). Quote a field or value with `"…"` when it holds `,` `]` `=` or
//! `-`. Arithmetic `+ − * /` works element-wise on values with the same keys — so a paired
//! difference per seed is `a[…].x − b[…].x` — and broadcasts a single value. Functions: `mean`,
//! `min`, `max`, `span` (max − min), `sum`, `count`, `median` reduce to one value; `abs`, and
//! `gt(x, t)` / `lt(x, t)` (1 where x > t, resp. x < t, else 0) act per element; `list(a, b, …)`
//! joins values (keys `0.k`, `1.k`, …), e.g. to take the span of several seed means.
//!
//! CSV: a header row and quoted fields (RFC 4180). Markdown: the `table`-th pipe table of the
//! file (from 1); a cell's value is the first number in it (`−` and `+` understood), the k-th
//! number is field `column#k` (k ≥ 2: `"OOPAO mag 14#2"` is the `0.68` of `0.494 / 0.68 / -163`),
//! and its text with `` ` `` and `*` removed is what filters match. JSON and TOML: `path` (dotted) leads to an
//! array of records (or one record); nested tables are fields with dotted names (`halo.mean`).
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::Value;

use crate::LabError;

/// A claims file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimsFile {
    /// Data sets by name.
    #[serde(default)]
    pub data: BTreeMap<String, DataSpec>,
    /// The claims.
    #[serde(default)]
    pub claim: Vec<Claim>,
}

/// Where a data set comes from: exactly one of `csv`, `json`, `toml`, `markdown` (paths
/// relative to the repository root).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSpec {
    /// A CSV file with a header row.
    pub csv: Option<String>,
    /// A JSON file.
    pub json: Option<String>,
    /// A TOML file.
    pub toml: Option<String>,
    /// A Markdown file (its pipe tables).
    pub markdown: Option<String>,
    /// JSON / TOML: dotted path to the array of records.
    pub path: Option<String>,
    /// Markdown: which table, from 1.
    pub table: Option<usize>,
    /// The field, or fields, that key a record (default `seed` where the records have it;
    /// e.g. `["run.magnitude", "seed"]` to pair over several magnitudes at once).
    pub key: Option<KeySpec>,
}

/// One key field or several.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum KeySpec {
    /// One field.
    One(String),
    /// Several fields, joined with `/`.
    Many(Vec<String>),
}

/// One claim: a fragment of a report and the numbers in it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// A name for messages.
    pub id: String,
    /// The report, relative to the repository root.
    pub report: String,
    /// The fragment, verbatim (white space runs count as one space).
    pub text: String,
    /// The numbers in the fragment and how each is recomputed.
    pub checks: Vec<Check>,
}

/// One number of a claim: a `number` written in the text, or, for a claim in words ("on every
/// seed", "the best α"), a `value` the words stand for (with a `note` saying which words).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Check {
    /// The number as written in the text (`−1.9`, `+0.4`, `6.4`).
    pub number: Option<String>,
    /// The value a claim in words stands for (e.g. 3 seeds of 3).
    pub value: Option<f64>,
    /// Which words a `value` stands for.
    pub note: Option<String>,
    /// The expression that recomputes it.
    pub calc: String,
    /// Tolerance; default half a unit of the number's last digit (1e-9 for a `value`).
    pub tol: Option<f64>,
}

/// What went wrong with one claim.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// The claim's id.
    pub id: String,
    /// The report.
    pub report: String,
    /// The number concerned, if any.
    pub number: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.number {
            Some(n) => write!(f, "{} ({}): {}: {}", self.id, self.report, n, self.message),
            None => write!(f, "{} ({}): {}", self.id, self.report, self.message),
        }
    }
}

/// The outcome of a check of a claims file.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    /// Claims checked.
    pub claims: usize,
    /// Numbers checked.
    pub numbers: usize,
    /// The reports covered (sorted, unique).
    pub reports: Vec<String>,
    /// The failures.
    pub failures: Vec<Failure>,
}

/// Parse a claims file's text.
pub fn parse(text: &str, name: &str) -> Result<ClaimsFile, LabError> {
    toml::from_str(text).map_err(|e| LabError::Invalid {
        path: PathBuf::from(name),
        message: e.to_string(),
    })
}

/// Check the claims file at `file` against the repository at `root`.
pub fn check_file(root: &Path, file: &Path) -> Result<Outcome, LabError> {
    let text = std::fs::read_to_string(file).map_err(crate::io(file))?;
    let claims = parse(&text, &file.display().to_string())?;
    Ok(check(&claims, root, &mut |p: &Path| {
        std::fs::read_to_string(p)
    }))
}

/// Check `claims` with files read by `read` (paths joined to `root`): a test can hand in an
/// altered copy of a report.
pub fn check(
    claims: &ClaimsFile,
    root: &Path,
    read: &mut dyn FnMut(&Path) -> std::io::Result<String>,
) -> Outcome {
    let mut files: BTreeMap<String, Result<String, String>> = BTreeMap::new();
    let mut load = |rel: &str| -> Result<String, String> {
        files
            .entry(rel.to_string())
            .or_insert_with(|| read(&root.join(rel)).map_err(|e| format!("{rel}: {e}")))
            .clone()
    };
    let mut sets: BTreeMap<String, Result<Vec<Record>, String>> = BTreeMap::new();
    for (name, spec) in &claims.data {
        sets.insert(name.clone(), load_set(spec, &mut load));
    }
    let mut out = Outcome {
        claims: claims.claim.len(),
        ..Outcome::default()
    };
    let mut reports: Vec<String> = Vec::new();
    for c in &claims.claim {
        reports.push(c.report.clone());
        let fail = |number: Option<&str>, message: String| Failure {
            id: c.id.clone(),
            report: c.report.clone(),
            number: number.map(str::to_string),
            message,
        };
        match load(&c.report) {
            Err(e) => out.failures.push(fail(None, e)),
            Ok(report) => {
                if !squash(&report).contains(&squash(&c.text)) {
                    out.failures.push(fail(
                        None,
                        format!("the text is not in the report: \"{}\"", c.text),
                    ));
                }
            }
        }
        if c.checks.is_empty() {
            out.failures
                .push(fail(None, "a claim needs at least one check".into()));
        }
        for k in &c.checks {
            out.numbers += 1;
            let (label, written, digits, tol0) = match (&k.number, k.value) {
                (Some(n), None) => {
                    if !squash(&c.text).contains(&squash(n)) {
                        out.failures.push(fail(
                            Some(n),
                            "the number is not in the claim's text".into(),
                        ));
                        continue;
                    }
                    let Some((w, d)) = parse_written(n) else {
                        out.failures.push(fail(Some(n), "not a number".into()));
                        continue;
                    };
                    (n.clone(), w, d, 0.5 * 10f64.powi(-(d as i32)))
                }
                (None, Some(v)) => {
                    let label = format!("{v} ({})", k.note.as_deref().unwrap_or("in words"));
                    (label, v, 3, 0.0)
                }
                _ => {
                    out.failures.push(fail(
                        None,
                        "a check needs exactly one of `number` and `value`".into(),
                    ));
                    continue;
                }
            };
            match eval_str(&k.calc, &sets) {
                Err(e) => out
                    .failures
                    .push(fail(Some(&label), format!("calc `{}`: {e}", k.calc))),
                Ok(v) => {
                    let tol = k.tol.unwrap_or(tol0 + 1e-9 * v.abs().max(1.0));
                    if !v.is_finite() || (written - v).abs() > tol {
                        out.failures.push(fail(
                            Some(&label),
                            format!(
                                "the data give {v:.prec$} ({v}), the text says {label} (calc `{}`)",
                                k.calc,
                                prec = digits + 1
                            ),
                        ));
                    }
                }
            }
        }
    }
    reports.sort();
    reports.dedup();
    out.reports = reports;
    out
}

/// `report` with the first occurrence of `fragment` (white space runs as one space, as the
/// checker matches) replaced by `new`; `None` where the fragment is not in it. A test changes a
/// committed number by hand with it.
pub fn replace_fragment(report: &str, fragment: &str, new: &str) -> Option<String> {
    let f = squash(fragment);
    if f.is_empty() {
        return None;
    }
    // the squashed report, and for each of its bytes the original bytes of its character
    let mut sq = String::new();
    let mut map: Vec<(usize, usize)> = Vec::new();
    let mut space: Option<(usize, usize)> = None;
    for (i, c) in report.char_indices() {
        let end = i + c.len_utf8();
        if c.is_whitespace() {
            match &mut space {
                Some(s) => s.1 = end,
                None if !sq.is_empty() => space = Some((i, end)),
                None => {}
            }
            continue;
        }
        if let Some(s) = space.take() {
            sq.push(' ');
            map.push(s);
        }
        sq.push(c);
        map.extend(std::iter::repeat_n((i, end), c.len_utf8()));
    }
    let at = sq.find(&f)?;
    let (start, end) = (map[at].0, map[at + f.len() - 1].1);
    Some(format!("{}{new}{}", &report[..start], &report[end..]))
}

/// White space runs as one space, trimmed.
fn squash(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A number as written: its value and the digits after the point.
fn parse_written(s: &str) -> Option<(f64, usize)> {
    let t = s.trim().replace('−', "-").replace('+', "");
    let t = t.trim_end_matches('%').trim();
    let v: f64 = t.parse().ok()?;
    let digits = t.split_once('.').map_or(0, |(_, f)| f.len());
    Some((v, digits))
}

// ---------------------------------------------------------------------------------------------
// Data sets

#[derive(Debug, Clone)]
enum Field {
    Text(String),
    Num(f64),
    Array(Vec<f64>),
}

impl Field {
    fn text(&self) -> String {
        match self {
            Field::Text(s) => s.clone(),
            Field::Num(v) => v.to_string(),
            Field::Array(a) => format!("{a:?}"),
        }
    }

    fn values(&self) -> Option<Vec<f64>> {
        match self {
            Field::Num(v) => Some(vec![*v]),
            Field::Array(a) => Some(a.clone()),
            Field::Text(s) => first_number(s).map(|v| vec![v]),
        }
    }
}

#[derive(Debug, Clone)]
struct Record {
    key: String,
    fields: BTreeMap<String, Field>,
}

fn load_set(
    spec: &DataSpec,
    load: &mut dyn FnMut(&str) -> Result<String, String>,
) -> Result<Vec<Record>, String> {
    let given = [&spec.csv, &spec.json, &spec.toml, &spec.markdown]
        .iter()
        .filter(|x| x.is_some())
        .count();
    if given != 1 {
        return Err("a data set needs exactly one of csv, json, toml, markdown".into());
    }
    let rows: Vec<BTreeMap<String, Field>> = if let Some(p) = &spec.csv {
        let text = load(p)?;
        csv_rows(&text).map_err(|e| format!("{p}: {e}"))?
    } else if let Some(p) = &spec.markdown {
        let text = load(p)?;
        let n = spec.table.unwrap_or(1);
        md_table(&text, n).ok_or_else(|| format!("{p}: no table {n}"))?
    } else {
        let (p, doc) = if let Some(p) = &spec.json {
            let text = load(p)?;
            let v: Value = serde_json::from_str(&text).map_err(|e| format!("{p}: {e}"))?;
            (p, v)
        } else {
            let p = spec.toml.as_ref().ok_or("no file")?;
            let text = load(p)?;
            let v: toml::Value = toml::from_str(&text).map_err(|e| format!("{p}: {e}"))?;
            let v = serde_json::to_value(v).map_err(|e| format!("{p}: {e}"))?;
            (p, v)
        };
        let mut node = &doc;
        if let Some(path) = &spec.path {
            for part in path.split('.') {
                node = node
                    .get(part)
                    .ok_or_else(|| format!("{p}: no `{part}` on the path `{path}`"))?;
            }
        }
        let items: Vec<&Value> = match node {
            Value::Array(a) => a.iter().collect(),
            other => vec![other],
        };
        items
            .into_iter()
            .map(|it| {
                let obj = it
                    .as_object()
                    .ok_or_else(|| format!("{p}: a record is not a table"))?;
                let mut fields = BTreeMap::new();
                flatten("", obj, &mut fields);
                Ok(fields)
            })
            .collect::<Result<_, String>>()?
    };
    let key: Vec<String> = match &spec.key {
        None => vec!["seed".into()],
        Some(KeySpec::One(k)) => vec![k.clone()],
        Some(KeySpec::Many(k)) => k.clone(),
    };
    rows.into_iter()
        .enumerate()
        .map(|(i, fields)| {
            let parts: Option<Vec<String>> =
                key.iter().map(|k| fields.get(k).map(Field::text)).collect();
            let key = match parts {
                Some(p) => p.join("/"),
                None if spec.key.is_none() => i.to_string(),
                None => return Err(format!("a record lacks a key field of {key:?}")),
            };
            Ok(Record { key, fields })
        })
        .collect()
}

/// Nested tables as dotted field names (`halo.mean`).
fn flatten(prefix: &str, obj: &serde_json::Map<String, Value>, out: &mut BTreeMap<String, Field>) {
    for (k, v) in obj {
        let name = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            Value::Object(o) => flatten(&name, o, out),
            other => {
                out.insert(name, json_field(other));
            }
        }
    }
}

fn json_field(v: &Value) -> Field {
    match v {
        Value::Number(n) => n
            .as_f64()
            .map_or_else(|| Field::Text(n.to_string()), Field::Num),
        Value::String(s) => Field::Text(s.clone()),
        Value::Array(a) if a.iter().all(Value::is_number) => {
            Field::Array(a.iter().filter_map(Value::as_f64).collect())
        }
        other => Field::Text(other.to_string()),
    }
}

/// RFC 4180 rows of a CSV text with a header.
fn csv_rows(text: &str) -> Result<Vec<BTreeMap<String, Field>>, String> {
    let mut rows: Vec<Vec<String>> = Vec::new();
    let mut row: Vec<String> = Vec::new();
    let mut cell = String::new();
    let mut quoted = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if quoted {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    cell.push('"');
                }
                '"' => quoted = false,
                _ => cell.push(c),
            }
            continue;
        }
        match c {
            '"' => quoted = true,
            ',' => row.push(std::mem::take(&mut cell)),
            '\r' => {}
            '\n' => {
                row.push(std::mem::take(&mut cell));
                rows.push(std::mem::take(&mut row));
            }
            _ => cell.push(c),
        }
    }
    if quoted {
        return Err("an unterminated quote".into());
    }
    if !cell.is_empty() || !row.is_empty() {
        row.push(cell);
        rows.push(row);
    }
    let mut it = rows.into_iter();
    let head = it.next().ok_or("empty")?;
    it.enumerate()
        .map(|(i, r)| {
            if r.len() != head.len() {
                return Err(format!(
                    "row {} has {} fields, the header {}",
                    i + 2,
                    r.len(),
                    head.len()
                ));
            }
            Ok(head
                .iter()
                .cloned()
                .zip(r.into_iter().map(Field::Text))
                .collect())
        })
        .collect()
}

/// The `n`-th pipe table (from 1) of a Markdown text.
fn md_table(text: &str, n: usize) -> Option<Vec<BTreeMap<String, Field>>> {
    let cells = |line: &str| -> Vec<String> {
        let t = line.trim();
        let t = t.strip_prefix('|').unwrap_or(t);
        let t = t.strip_suffix('|').unwrap_or(t);
        t.split('|').map(|c| c.trim().to_string()).collect()
    };
    let lines: Vec<&str> = text.lines().collect();
    let mut found = 0;
    let mut i = 0;
    while i + 1 < lines.len() {
        let is_rule = |l: &str| {
            let t = l.trim();
            t.starts_with('|') && t.chars().all(|c| matches!(c, '|' | '-' | ':' | ' '))
        };
        if lines[i].trim().starts_with('|') && is_rule(lines[i + 1]) {
            found += 1;
            let head: Vec<String> = cells(lines[i]).iter().map(|c| plain(c)).collect();
            let mut j = i + 2;
            let mut rows = Vec::new();
            while j < lines.len() && lines[j].trim().starts_with('|') {
                let mut row = BTreeMap::new();
                for (h, c) in head.iter().zip(cells(lines[j])) {
                    let c = plain(&c);
                    for (k, v) in all_numbers(&c).into_iter().enumerate().skip(1) {
                        row.insert(format!("{h}#{}", k + 1), Field::Num(v));
                    }
                    row.insert(h.clone(), Field::Text(c));
                }
                rows.push(row);
                j += 1;
            }
            if found == n {
                return Some(rows);
            }
            i = j;
        } else {
            i += 1;
        }
    }
    None
}

/// A cell without its Markdown emphasis and code marks.
fn plain(s: &str) -> String {
    s.replace(['`', '*'], "").trim().to_string()
}

/// The first number in a text (`−` as minus, a leading `+` allowed).
fn first_number(s: &str) -> Option<f64> {
    all_numbers(s).first().copied()
}

/// The numbers in a text, in order: `0.494 / 0.68 / -163`, `+1.4 [+1.0, +2.2]`.
fn all_numbers(s: &str) -> Vec<f64> {
    let s = s.replace('−', "-");
    let b: Vec<char> = s.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit()
            || ((b[i] == '-' || b[i] == '+') && b.get(i + 1).is_some_and(|c| c.is_ascii_digit()));
        if starts {
            let mut j = i + 1;
            while j < b.len() && (b[j].is_ascii_digit() || b[j] == '.') {
                j += 1;
            }
            let t: String = b[i..j].iter().collect();
            if let Ok(v) = t.replace('+', "").parse() {
                out.push(v);
            }
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Expressions

/// Values with keys (a seed, a row, an array index); one value is a scalar.
type Vals = Vec<(String, f64)>;

type Sets = BTreeMap<String, Result<Vec<Record>, String>>;

fn eval_str(src: &str, sets: &Sets) -> Result<f64, String> {
    let mut p = Parser {
        s: src.chars().collect(),
        i: 0,
        sets,
    };
    let v = p.expr()?;
    p.ws();
    if p.i != p.s.len() {
        return Err(format!("unexpected `{}`", p.rest()));
    }
    match v.as_slice() {
        [(_, x)] => Ok(*x),
        _ => Err(format!(
            "the expression gives {} values, not one (reduce it with mean, min, …)",
            v.len()
        )),
    }
}

struct Parser<'a> {
    s: Vec<char>,
    i: usize,
    sets: &'a Sets,
}

impl Parser<'_> {
    fn rest(&self) -> String {
        self.s[self.i..].iter().take(30).collect()
    }

    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<char> {
        self.ws();
        self.s.get(self.i).copied()
    }

    fn eat(&mut self, c: char) -> Result<(), String> {
        if self.peek() == Some(c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!("expected `{c}` at `{}`", self.rest()))
        }
    }

    fn expr(&mut self) -> Result<Vals, String> {
        let mut a = self.term()?;
        while let Some(c @ ('+' | '-' | '−')) = self.peek() {
            self.i += 1;
            let b = self.term()?;
            a = binary(&a, &b, |x, y| if c == '+' { x + y } else { x - y })?;
        }
        Ok(a)
    }

    fn term(&mut self) -> Result<Vals, String> {
        let mut a = self.unary()?;
        while let Some(c @ ('*' | '/')) = self.peek() {
            self.i += 1;
            let b = self.unary()?;
            a = binary(&a, &b, |x, y| if c == '*' { x * y } else { x / y })?;
        }
        Ok(a)
    }

    fn unary(&mut self) -> Result<Vals, String> {
        if matches!(self.peek(), Some('-' | '−')) {
            self.i += 1;
            let v = self.unary()?;
            return Ok(v.into_iter().map(|(k, x)| (k, -x)).collect());
        }
        self.atom()
    }

    fn ident(&mut self) -> String {
        self.ws();
        let start = self.i;
        while self.i < self.s.len() && (self.s[self.i].is_alphanumeric() || self.s[self.i] == '_') {
            self.i += 1;
        }
        self.s[start..self.i].iter().collect()
    }

    /// A quoted string, or bare text up to one of `stop` (trimmed).
    fn word(&mut self, stop: &[char]) -> Result<String, String> {
        self.ws();
        if self.s.get(self.i) == Some(&'"') {
            self.i += 1;
            let start = self.i;
            while self.i < self.s.len() && self.s[self.i] != '"' {
                self.i += 1;
            }
            if self.i == self.s.len() {
                return Err("an unterminated quote".into());
            }
            let w: String = self.s[start..self.i].iter().collect();
            self.i += 1;
            return Ok(w);
        }
        let start = self.i;
        while self.i < self.s.len() && !stop.contains(&self.s[self.i]) {
            self.i += 1;
        }
        Ok(self.s[start..self.i]
            .iter()
            .collect::<String>()
            .trim()
            .to_string())
    }

    fn atom(&mut self) -> Result<Vals, String> {
        match self.peek() {
            Some('(') => {
                self.i += 1;
                let v = self.expr()?;
                self.eat(')')?;
                return Ok(v);
            }
            Some(c) if c.is_ascii_digit() || c == '.' => {
                let start = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_digit()
                        || self.s[self.i] == '.'
                        || self.s[self.i] == 'e'
                        || (matches!(self.s[self.i], '-' | '+')
                            && self.s.get(self.i.wrapping_sub(1)) == Some(&'e')))
                {
                    self.i += 1;
                }
                let t: String = self.s[start..self.i].iter().collect();
                let v: f64 = t.parse().map_err(|_| format!("bad number `{t}`"))?;
                return Ok(vec![(String::new(), v)]);
            }
            None => return Err("unexpected end".into()),
            _ => {}
        }
        let name = self.ident();
        if name.is_empty() {
            return Err(format!("unexpected `{}`", self.rest()));
        }
        match self.peek() {
            Some('(') => {
                self.i += 1;
                let mut args = Vec::new();
                if self.peek() != Some(')') {
                    loop {
                        args.push(self.expr()?);
                        if self.peek() == Some(',') {
                            self.i += 1;
                        } else {
                            break;
                        }
                    }
                }
                self.eat(')')?;
                call(&name, args)
            }
            Some('[' | '.') => self.selection(&name),
            _ => Err(format!("`{name}` is neither a function nor a selection")),
        }
    }

    fn selection(&mut self, name: &str) -> Result<Vals, String> {
        let set = match self.sets.get(name) {
            None => return Err(format!("no data set `{name}`")),
            Some(Err(e)) => return Err(e.clone()),
            Some(Ok(s)) => s,
        };
        let mut filters: Vec<(String, Op, String)> = Vec::new();
        if self.peek() == Some('[') {
            self.i += 1;
            if self.peek() != Some(']') {
                loop {
                    let k = self.word(&['=', '!', '<', '>', ']', ','])?;
                    let op = match self.peek() {
                        Some('!') => Op::Ne,
                        Some('<') => Op::Lt,
                        Some('>') => Op::Gt,
                        _ => Op::Eq,
                    };
                    if op != Op::Eq {
                        self.i += 1;
                    }
                    let eq = self.s.get(self.i) == Some(&'=');
                    if eq {
                        self.i += 1;
                    } else if matches!(op, Op::Eq | Op::Ne) {
                        return Err(format!("expected `=` at `{}`", self.rest()));
                    }
                    let op = match (op, eq) {
                        (Op::Lt, true) => Op::Le,
                        (Op::Gt, true) => Op::Ge,
                        (op, _) => op,
                    };
                    let v = self.word(&[',', ']'])?;
                    filters.push((k, op, v));
                    if self.peek() == Some(',') {
                        self.i += 1;
                    } else {
                        break;
                    }
                }
            }
            self.eat(']')?;
        }
        self.eat('.')?;
        let field = self.word(&[' ', ',', ')', '+', '-', '*', '/', '\t', '\n'])?;
        if field.is_empty() {
            return Err(format!("no field after `{name}[…].`"));
        }
        let mut out = Vals::new();
        for r in set {
            let mut ok = true;
            for (k, op, v) in &filters {
                let f = r
                    .fields
                    .get(k)
                    .ok_or_else(|| format!("`{name}` has no field `{k}`"))?;
                if !op.holds(f, v)? {
                    ok = false;
                    break;
                }
            }
            if !ok {
                continue;
            }
            let f = r
                .fields
                .get(&field)
                .ok_or_else(|| format!("`{name}` has no field `{field}`"))?;
            let vals = f
                .values()
                .ok_or_else(|| format!("`{name}`.`{field}` = `{}` is no number", f.text()))?;
            match f {
                Field::Array(_) => out.extend(
                    vals.into_iter()
                        .enumerate()
                        .map(|(i, x)| (i.to_string(), x)),
                ),
                _ => out.extend(vals.into_iter().map(|x| (r.key.clone(), x))),
            }
        }
        if out.is_empty() {
            return Err(format!("`{name}` has no record matching {filters:?}"));
        }
        Ok(out)
    }
}

/// A filter's comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Eq,
    Ne,
    Lt,
    Le,
    Gt,
    Ge,
}

impl Op {
    fn holds(self, f: &Field, v: &str) -> Result<bool, String> {
        match self {
            Op::Eq => Ok(same(f, v)),
            Op::Ne => Ok(!same(f, v)),
            _ => {
                let x = f
                    .values()
                    .and_then(|x| x.first().copied())
                    .ok_or_else(|| format!("`{}` is no number", f.text()))?;
                let y: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("`{v}` is no number"))?;
                Ok(match self {
                    Op::Lt => x < y,
                    Op::Le => x <= y,
                    Op::Gt => x > y,
                    _ => x >= y,
                })
            }
        }
    }
}

/// Whether a field matches a filter value: as numbers where both are, else as text.
fn same(f: &Field, v: &str) -> bool {
    let text = match f {
        Field::Num(x) => return v.trim().parse::<f64>().is_ok_and(|y| (x - y).abs() < 1e-9),
        other => other.text(),
    };
    match (text.trim().parse::<f64>(), v.trim().parse::<f64>()) {
        (Ok(x), Ok(y)) => (x - y).abs() < 1e-9,
        _ => plain(&text) == plain(v),
    }
}

fn binary(a: &Vals, b: &Vals, op: impl Fn(f64, f64) -> f64) -> Result<Vals, String> {
    match (a.len(), b.len()) {
        (1, _) => Ok(b.iter().map(|(k, y)| (k.clone(), op(a[0].1, *y))).collect()),
        (_, 1) => Ok(a.iter().map(|(k, x)| (k.clone(), op(*x, b[0].1))).collect()),
        _ => {
            let bm: BTreeMap<&String, f64> = b.iter().map(|(k, v)| (k, *v)).collect();
            let am: BTreeMap<&String, f64> = a.iter().map(|(k, v)| (k, *v)).collect();
            if am.len() != a.len() || bm.len() != b.len() {
                return Err(
                    "paired values with repeated keys (filter further, or key the data set \
                     by more fields)"
                        .into(),
                );
            }
            if bm.len() != a.len() {
                return Err(format!(
                    "paired values of different length ({} and {})",
                    a.len(),
                    b.len()
                ));
            }
            a.iter()
                .map(|(k, x)| {
                    bm.get(k)
                        .map(|y| (k.clone(), op(*x, *y)))
                        .ok_or_else(|| format!("key `{k}` on one side only"))
                })
                .collect()
        }
    }
}

fn call(name: &str, args: Vec<Vals>) -> Result<Vals, String> {
    let one = |v: f64| Ok(vec![(String::new(), v)]);
    let single = |args: &[Vals]| -> Result<Vec<f64>, String> {
        match args {
            [a] => Ok(a.iter().map(|(_, v)| *v).collect()),
            _ => Err(format!("`{name}` takes one argument")),
        }
    };
    match name {
        "mean" | "min" | "max" | "span" | "sum" | "count" | "median" => {
            let mut v = single(&args)?;
            if v.is_empty() {
                return Err(format!("`{name}` of nothing"));
            }
            let n = v.len() as f64;
            let min = v.iter().copied().fold(f64::INFINITY, f64::min);
            let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            match name {
                "mean" => one(v.iter().sum::<f64>() / n),
                "min" => one(min),
                "max" => one(max),
                "span" => one(max - min),
                "sum" => one(v.iter().sum()),
                "count" => one(n),
                _ => {
                    v.sort_by(f64::total_cmp);
                    let m = v.len() / 2;
                    one(if v.len() % 2 == 1 {
                        v[m]
                    } else {
                        0.5 * (v[m - 1] + v[m])
                    })
                }
            }
        }
        "abs" => match args.as_slice() {
            [a] => Ok(a.iter().map(|(k, x)| (k.clone(), x.abs())).collect()),
            _ => Err("`abs` takes one argument".into()),
        },
        "gt" | "lt" => match args.as_slice() {
            [a, t] if t.len() == 1 => {
                let t = t[0].1;
                Ok(a.iter()
                    .map(|(k, x)| {
                        let hit = if name == "gt" { *x > t } else { *x < t };
                        (k.clone(), if hit { 1.0 } else { 0.0 })
                    })
                    .collect())
            }
            _ => Err(format!("`{name}(x, t)` takes values and one threshold")),
        },
        "list" => Ok(args
            .into_iter()
            .enumerate()
            .flat_map(|(i, a)| a.into_iter().map(move |(k, v)| (format!("{i}.{k}"), v)))
            .collect()),
        _ => Err(format!("no function `{name}`")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV: &str = "name,seed,processor,run.magnitude,sr\n\
        \"a,b\",1,noisy,15.0,0.50\n\
        \"a,c\",11,noisy,15.0,0.52\n\
        x,1,denoised,15.0,0.55\n\
        y,11,denoised,15.0,0.56\n";

    const REPORT: &str = "# R\n\nThe denoiser gains +4.5 points at\nmagnitude 15 (seeds +4.0 to +5.0).\n\n\
        | basis | mag 16 |\n|---|---|\n| `bior1.5` | +0.0 % |\n| pca | −2.3 % |\n";

    const CLAIMS: &str = r#"
[data]
d = { csv = "d.csv" }
t = { markdown = "r.md", table = 1 }
j = { json = "c.json", path = "cells" }

[[claim]]
id = "gain"
report = "r.md"
text = "gains +4.5 points at magnitude 15 (seeds +4.0 to +5.0)"
checks = [
  { number = "+4.5", calc = 'mean(d[processor=denoised, run.magnitude=15].sr - d[processor=noisy, run.magnitude=15].sr) * 100' },
  { number = "+4.0", calc = 'min(d[processor=denoised].sr - d[processor=noisy].sr) * 100' },
  { number = "+5.0", calc = 'max(d[processor=denoised].sr - d[processor=noisy].sr) * 100' },
]

[[claim]]
id = "table"
report = "r.md"
text = "| pca | −2.3 % |"
checks = [ { number = "−2.3", calc = 'mean(t[basis=pca]."mag 16")' } ]

[[claim]]
id = "json"
report = "r.md"
text = "+4.0 to +5.0"
checks = [
  { number = "+5.0", calc = 'span(list(mean(j[config=A].sr), mean(j[config="B x"].sr))) * 100 + 4' },
  { number = "+4.0", calc = 'sum(gt(j[config=A].sr, 0.3)) * 2' },
]
"#;

    const JSON: &str =
        r#"{"cells": [{"config": "A", "sr": [0.5, 0.52]}, {"config": "B x", "sr": [0.51, 0.53]}]}"#;

    fn run(report: &str) -> Outcome {
        let claims = parse(CLAIMS, "claims.toml").unwrap();
        let report = report.to_string();
        check(&claims, Path::new("/repo"), &mut |p: &Path| match p
            .file_name()
            .and_then(|n| n.to_str())
        {
            Some("d.csv") => Ok(CSV.to_string()),
            Some("r.md") => Ok(report.clone()),
            Some("c.json") => Ok(JSON.to_string()),
            _ => Err(std::io::Error::new(std::io::ErrorKind::NotFound, "no")),
        })
    }

    #[test]
    fn claims_that_match_their_data_pass() {
        let o = run(REPORT);
        assert!(o.failures.is_empty(), "{:#?}", o.failures);
        assert_eq!((o.claims, o.numbers), (3, 6));
        assert_eq!(o.reports, vec!["r.md".to_string()]);
    }

    #[test]
    fn a_number_changed_by_hand_fails_its_claim() {
        // +4.5 → +4.7: the text no longer matches what the data give.
        let o = run(&REPORT.replace("+4.5", "+4.7"));
        assert_eq!(o.failures.len(), 1, "{:#?}", o.failures);
        assert_eq!(o.failures[0].id, "gain");
        assert!(o.failures[0].message.contains("not in the report"));
        // A claims entry whose number disagrees with the data fails with the data's value.
        let mut claims = parse(CLAIMS, "c").unwrap();
        claims.claim[0].text = claims.claim[0].text.replace("+4.5", "+4.7");
        claims.claim[0].checks[0].number = Some("+4.7".into());
        let o = check(&claims, Path::new("/"), &mut |p: &Path| match p
            .file_name()
            .and_then(|n| n.to_str())
        {
            Some("d.csv") => Ok(CSV.into()),
            Some("c.json") => Ok(JSON.into()),
            _ => Ok(REPORT.replace("+4.5", "+4.7")),
        });
        assert_eq!(o.failures.len(), 1, "{:#?}", o.failures);
        assert_eq!(o.failures[0].number.as_deref(), Some("+4.7"));
        assert!(
            o.failures[0].message.contains("the data give 4.50"),
            "{}",
            o.failures[0]
        );
    }

    #[test]
    fn a_table_cell_changed_by_hand_fails() {
        // The claim's text is gone, and the table (its data) no longer gives its number.
        let o = run(&REPORT.replace("−2.3 %", "−2.1 %"));
        assert_eq!(o.failures.len(), 2, "{:#?}", o.failures);
        assert!(o.failures.iter().all(|f| f.id == "table"));
        assert!(
            o.failures[1].message.contains("the data give -2.10"),
            "{}",
            o.failures[1]
        );
    }

    #[test]
    fn rounding_is_half_a_unit_of_the_last_digit() {
        assert_eq!(parse_written("−2.30"), Some((-2.3, 2)));
        assert_eq!(parse_written("+14"), Some((14.0, 0)));
        let sets = Sets::new();
        assert_eq!(eval_str("(1 + 2) * -3 / 2", &sets), Ok(-4.5));
        assert!(eval_str("nope(1)", &sets).is_err());
        assert!(eval_str("d[x=1].y", &sets).is_err());
    }

    #[test]
    fn broken_calcs_and_missing_files_are_failures_not_panics() {
        let claims = parse(
            r#"
[data]
d = { csv = "d.csv" }
[[claim]]
id = "x"
report = "gone.md"
text = "1.0"
checks = [
  { number = "1.0", calc = 'mean(d[processor=nobody].sr' },
  { number = "2", calc = "1" },
  { value = 2, note = "two seeds", calc = 'count(d[processor=noisy].sr)' },
  { value = 3, calc = 'count(d[processor=noisy].sr)' },
]
"#,
            "c",
        )
        .unwrap();
        let o = check(&claims, Path::new("/"), &mut |p: &Path| {
            if p.ends_with("d.csv") {
                Ok(CSV.into())
            } else {
                Err(std::io::Error::new(std::io::ErrorKind::NotFound, "gone"))
            }
        });
        // the report, the broken calc, the number absent from the text and the wrong value (the
        // right value passes)
        assert_eq!(o.failures.len(), 4, "{:#?}", o.failures);
        assert!(
            o.failures[3].message.contains("the data give 3.0000")
                || o.failures[3].message.contains("the data give 2.0000"),
            "{}",
            o.failures[3]
        );
    }

    #[test]
    fn filters_compare_numbers_and_keys_pair_records() {
        let csv =
            "seed,processor,m,sr\n1,a,14,1\n1,b,14,2\n1,a,15,3\n1,b,15,5\n2,a,15,4\n2,b,15,7\n";
        let json =
            r#"{"cells": [{"p": "a", "halo": {"mean": 2.0}}, {"p": "b", "halo": {"mean": 3.0}}]}"#;
        let claims = parse(
            r#"
[data]
d = { csv = "d.csv", key = ["m", "seed"] }
j = { json = "j.json", path = "cells" }
"#,
            "c",
        )
        .unwrap();
        let mut sets = Sets::new();
        let mut load = |p: &str| -> Result<String, String> {
            Ok(if p == "d.csv" {
                csv.into()
            } else {
                json.into()
            })
        };
        for (n, spec) in &claims.data {
            sets.insert(n.clone(), load_set(spec, &mut load));
        }
        assert_eq!(eval_str("count(d[m>=15].sr)", &sets), Ok(4.0));
        assert_eq!(eval_str("count(d[m<15, processor!=b].sr)", &sets), Ok(1.0));
        // paired over (m, seed): (2 − 1) + (5 − 3) + (7 − 4)
        assert_eq!(
            eval_str("sum(d[processor=b].sr - d[processor=a].sr)", &sets),
            Ok(6.0)
        );
        assert_eq!(
            eval_str("j[p=b].halo.mean / j[p=a].halo.mean", &sets),
            Ok(1.5)
        );
        assert!(
            eval_str("d[m=15].sr", &sets).is_err(),
            "several values are not one number"
        );
        assert!(eval_str("mean(d[m=15, processor=a].sr - d[processor=b].sr)", &sets).is_err());
    }

    #[test]
    fn a_wrapped_fragment_is_replaced_in_place() {
        let r = "a b\n  c d\n\n| t |\n";
        assert_eq!(
            replace_fragment(r, "b c", "X").as_deref(),
            Some("a X d\n\n| t |\n")
        );
        assert_eq!(
            replace_fragment(r, "b  c d", "Y").as_deref(),
            Some("a Y\n\n| t |\n")
        );
        assert_eq!(replace_fragment(r, "e", "Z"), None);
        assert_eq!(replace_fragment(r, "  ", "Z"), None);
    }

    #[test]
    fn csv_quotes_and_markdown_cells() {
        let rows = csv_rows("a,b\n\"x,\"\"y\"\"\",2\n").unwrap();
        assert_eq!(rows[0]["a"].text(), "x,\"y\"");
        assert!(csv_rows("a,b\n1\n").is_err());
        assert_eq!(first_number("ratio −0.4 %"), Some(-0.4));
        assert_eq!(first_number("0.494 / 0.68 / -163"), Some(0.494));
        assert_eq!(first_number("+1.4 [+1.4, +1.4]"), Some(1.4));
        assert_eq!(first_number("–"), None);
        assert_eq!(
            all_numbers("0.996 [0.984, 1.008]"),
            vec![0.996, 0.984, 1.008]
        );
        let t = md_table("x\n\n| a | b |\n|---|---|\n| `r` | 0.5 / −0.25 |\n", 1).unwrap();
        assert_eq!(t[0]["a"].text(), "r");
        assert!(matches!(t[0]["b#2"], Field::Num(v) if v == -0.25));
    }
}
