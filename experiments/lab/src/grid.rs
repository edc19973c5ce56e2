//! The generic part of a grid file: a TOML table with named scales, axes of values (lists or
//! ranges), dotted-key overrides, seeds, and the cartesian product of the axes.
//!
//! What the keys mean (a loop config, a denoiser config) is the caller's: this module parses,
//! checks and expands values, and every error names the file and the key.
//!
//! ```
//! use tetrad_lab::grid::{axes_of, combinations, parse_scaled};
//!
//! let text = r#"
//! name = "demo"
//! [axes]
//! "run.magnitude" = { from = 14.0, to = 15.0, step = 0.5 }
//! "denoise.alpha" = [1.5, 2.5]
//! [scales.small.axes]
//! "run.magnitude" = [15.0]
//! "#;
//! let top = parse_scaled(text, "demo.toml", "paper", &["name", "axes", "scales"]).unwrap();
//! let axes = axes_of(&top, "demo.toml").unwrap();
//! assert_eq!(axes[0].values.len(), 3); // 14, 14.5, 15
//! assert_eq!(combinations(&axes).len(), 3 * 2);
//! let small = parse_scaled(text, "demo.toml", "small", &["name", "axes", "scales"]).unwrap();
//! assert_eq!(axes_of(&small, "demo.toml").unwrap()[0].values.len(), 1);
//! ```

use std::collections::BTreeSet;

use serde::Serialize;

use crate::LabError;

/// An axis: a dotted key and its values, in file order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GridAxis {
    /// Dotted key (`run.magnitude`, `denoise.alpha`).
    pub key: String,
    /// Values, in order.
    pub values: Vec<toml::Value>,
}

/// A parse error of `file`.
pub fn parse_error(file: &str, message: String) -> LabError {
    LabError::Parse {
        file: file.to_string(),
        message,
    }
}

/// An error of `key` in `file`.
pub fn key_error(file: &str, key: &str, message: String) -> LabError {
    LabError::Key {
        file: file.to_string(),
        key: key.to_string(),
        message,
    }
}

/// Parse a grid's TOML at its top level (scale `paper`) or at `scale`: the keys of the table
/// `[scales.NAME]` override the top level's (`set` and `axes` are merged key by key); `paper`
/// with no `[scales.paper]` is the top level. Every top-level key must be one of `top_keys`.
/// The `scales` table is removed from the result.
pub fn parse_scaled(
    text: &str,
    source: &str,
    scale: &str,
    top_keys: &[&str],
) -> Result<toml::Table, LabError> {
    let kerr = |key: &str, message: String| key_error(source, key, message);
    let mut top: toml::Table =
        toml::from_str(text).map_err(|e| parse_error(source, e.to_string()))?;
    for k in top.keys() {
        if !top_keys.contains(&k.as_str()) {
            return Err(kerr(
                k,
                format!("unknown key (known: {})", top_keys.join(", ")),
            ));
        }
    }
    let scales = match top.remove("scales") {
        Some(toml::Value::Table(t)) => t,
        Some(_) => return Err(kerr("scales", "must be a table of tables".into())),
        None => toml::Table::new(),
    };
    match scales.get(scale) {
        Some(toml::Value::Table(over)) => {
            for (k, v) in over {
                if !top_keys.contains(&k.as_str()) || k == "scales" || k == "name" {
                    return Err(kerr(&format!("scales.{scale}.{k}"), "unknown key".into()));
                }
                match (k.as_str(), top.get_mut(k), v) {
                    ("set" | "axes", Some(toml::Value::Table(base)), toml::Value::Table(o)) => {
                        for (kk, vv) in o {
                            base.insert(kk.clone(), vv.clone());
                        }
                    }
                    _ => {
                        top.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        Some(_) => return Err(kerr(&format!("scales.{scale}"), "must be a table".into())),
        None if scale == "paper" => {}
        None => {
            let known: Vec<_> = scales.keys().cloned().collect();
            return Err(kerr(
                "scales",
                format!(
                    "no scale '{scale}' (this grid has: paper{}{})",
                    if known.is_empty() { "" } else { ", " },
                    known.join(", ")
                ),
            ));
        }
    }
    Ok(top)
}

/// The `seeds` key: a list or a range of distinct integers ≥ 0, at least one.
pub fn seeds_of(top: &toml::Table, source: &str) -> Result<Vec<u64>, LabError> {
    let kerr = |message: String| key_error(source, "seeds", message);
    let seeds = match top.get("seeds") {
        None => return Err(kerr("required (a list or { from, to, step })".into())),
        Some(v) => values(v)
            .map_err(kerr)?
            .iter()
            .map(|s| match s {
                toml::Value::Integer(i) if *i >= 0 => Ok(*i as u64),
                other => Err(kerr(format!("seeds must be integers ≥ 0, got {other}"))),
            })
            .collect::<Result<Vec<_>, _>>()?,
    };
    if seeds.is_empty() {
        return Err(kerr("empty: give at least one seed".into()));
    }
    if seeds.iter().collect::<BTreeSet<_>>().len() != seeds.len() {
        return Err(kerr("a seed is listed twice".into()));
    }
    Ok(seeds)
}

/// The `set` key: a table of dotted keys with finite values (empty when absent).
pub fn set_of(top: &toml::Table, source: &str) -> Result<toml::Table, LabError> {
    let set = match top.get("set") {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t.clone(),
        Some(_) => {
            return Err(key_error(
                source,
                "set",
                "must be a table of dotted keys".into(),
            ));
        }
    };
    for (k, v) in &set {
        check_finite(v).map_err(|m| key_error(source, &format!("set.\"{k}\""), m))?;
    }
    Ok(set)
}

/// The `axes` key: a table of dotted keys, each a list or a range of finite values, none empty
/// (no axes when absent). Axes keep the file's order.
pub fn axes_of(top: &toml::Table, source: &str) -> Result<Vec<GridAxis>, LabError> {
    match top.get("axes") {
        None => Ok(Vec::new()),
        Some(toml::Value::Table(t)) => t
            .iter()
            .map(|(k, v)| {
                let label = format!("axes.\"{k}\"");
                let values = values(v).map_err(|m| key_error(source, &label, m))?;
                if values.is_empty() {
                    return Err(key_error(source, &label, "empty axis".into()));
                }
                for x in &values {
                    check_finite(x).map_err(|m| key_error(source, &label, m))?;
                }
                Ok(GridAxis {
                    key: k.clone(),
                    values,
                })
            })
            .collect(),
        Some(_) => Err(key_error(
            source,
            "axes",
            "must be a table of dotted keys".into(),
        )),
    }
}

/// Every combination of one value per axis, as `(axis index, value index)` lists: the
/// cartesian product in axis order, the last axis varying fastest (one empty combination when
/// there are no axes).
pub fn combinations(axes: &[GridAxis]) -> Vec<Vec<(usize, usize)>> {
    let mut combos: Vec<Vec<(usize, usize)>> = vec![Vec::new()];
    for (ai, a) in axes.iter().enumerate() {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                (0..a.values.len()).map(move |vi| {
                    let mut c = c.clone();
                    c.push((ai, vi));
                    c
                })
            })
            .collect();
    }
    combos
}

/// The product of `factors`, or None when it overflows.
pub fn product(factors: &[usize]) -> Option<usize> {
    factors
        .iter()
        .try_fold(1usize, |acc, &k| acc.checked_mul(k))
}

/// The last segment of a dotted key.
pub fn short_key(k: &str) -> &str {
    k.rsplit('.').next().unwrap_or(k)
}

/// A JSON value as it is written in a point's name or a CSV cell: strings without quotes.
pub fn plain(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A TOML value as JSON.
pub fn json_of(v: &toml::Value) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

/// Whether every float in a value (arrays and tables included) is finite.
pub fn check_finite(v: &toml::Value) -> Result<(), String> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Err(format!("non-finite value {f}")),
        toml::Value::Array(a) => a.iter().try_for_each(check_finite),
        toml::Value::Table(t) => t.values().try_for_each(check_finite),
        _ => Ok(()),
    }
}

/// The values of a list, or of a range `{ from, to, step }` (inclusive of `to` within 1e-9 of
/// a step; integers when all three are integers, else floats rounded to 1e-9).
pub fn values(v: &toml::Value) -> Result<Vec<toml::Value>, String> {
    match v {
        toml::Value::Array(a) => Ok(a.clone()),
        toml::Value::Table(t) => {
            for k in t.keys() {
                if !["from", "to", "step"].contains(&k.as_str()) {
                    return Err(format!("unknown range key '{k}' (from, to, step)"));
                }
            }
            let num = |k: &str| -> Result<(f64, bool), String> {
                match t.get(k) {
                    Some(toml::Value::Integer(i)) => Ok((*i as f64, true)),
                    Some(toml::Value::Float(f)) => Ok((*f, false)),
                    Some(_) => Err(format!("range '{k}' must be a number")),
                    None => Err(format!("range needs '{k}'")),
                }
            };
            let (from, fi) = num("from")?;
            let (to, ti) = num("to")?;
            let (step, si) = num("step")?;
            if !(from.is_finite() && to.is_finite() && step.is_finite()) {
                return Err("non-finite range".into());
            }
            if step <= 0.0 {
                return Err(format!("range step must be > 0, got {step}"));
            }
            if to < from {
                return Err(format!("empty range: to ({to}) < from ({from})"));
            }
            // counted in f64 first: a span of ±1e308 or a tiny step gives ∞ (or more values
            // than usize holds), which must be "too long", not wrap around to an empty range
            let steps = ((to - from) / step + 1e-9).floor();
            if steps.is_nan() || steps >= 100_000.0 {
                return Err(format!(
                    "range of {} values is too long (at most 100000)",
                    steps + 1.0
                ));
            }
            let n = steps as usize + 1;
            let ints = fi && ti && si;
            Ok((0..n)
                .map(|i| {
                    let x = from + i as f64 * step;
                    if ints {
                        toml::Value::Integer(x.round() as i64)
                    } else {
                        toml::Value::Float((x * 1e9).round() / 1e9)
                    }
                })
                .collect())
        }
        _ => Err("must be a list or a range { from, to, step }".into()),
    }
}

/// Set `a.b.c` in a table, making the tables on the way. Numbers adapt to the type already
/// there (an integer given for a float key becomes a float).
pub fn set_dotted(t: &mut toml::Table, key: &str, v: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err("empty key segment".into());
    }
    let mut cur = t;
    for (i, p) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            let v = match (cur.get(*p), v) {
                (Some(toml::Value::Float(_)), toml::Value::Integer(i)) => {
                    toml::Value::Float(i as f64)
                }
                (_, v) => v,
            };
            cur.insert((*p).to_string(), v);
            return Ok(());
        }
        let next = cur
            .entry((*p).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match next {
            toml::Value::Table(t) => t,
            _ => return Err(format!("'{p}' is not a table")),
        };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_inclusive_and_typed() {
        let v: toml::Value = toml::from_str::<toml::Table>("r = { from = 1, to = 7, step = 3 }")
            .unwrap()["r"]
            .clone();
        assert_eq!(
            values(&v).unwrap(),
            vec![
                toml::Value::Integer(1),
                toml::Value::Integer(4),
                toml::Value::Integer(7)
            ]
        );
        let f: toml::Value =
            toml::from_str::<toml::Table>("r = { from = 0.1, to = 0.3, step = 0.1 }").unwrap()["r"]
                .clone();
        assert_eq!(
            values(&f).unwrap(),
            vec![
                toml::Value::Float(0.1),
                toml::Value::Float(0.2),
                toml::Value::Float(0.3)
            ]
        );
        let long: toml::Value =
            toml::from_str::<toml::Table>("r = { from = 0.0, to = 1e300, step = 1e-300 }").unwrap()
                ["r"]
                .clone();
        assert!(values(&long).unwrap_err().contains("too long"));
    }

    #[test]
    fn dotted_keys_adapt_integers_to_floats() {
        let mut t: toml::Table = toml::from_str("[run]\nmagnitude = 10.0\n").unwrap();
        set_dotted(&mut t, "run.magnitude", toml::Value::Integer(15)).unwrap();
        assert_eq!(t["run"]["magnitude"], toml::Value::Float(15.0));
        set_dotted(&mut t, "a.b", toml::Value::Integer(2)).unwrap();
        assert_eq!(t["a"]["b"], toml::Value::Integer(2));
        assert!(set_dotted(&mut t, "run.magnitude.x", toml::Value::Integer(1)).is_err());
        assert!(set_dotted(&mut t, "run..x", toml::Value::Integer(1)).is_err());
    }

    #[test]
    fn combinations_vary_the_last_axis_fastest() {
        let axis = |k: &str, n: i64| GridAxis {
            key: k.into(),
            values: (0..n).map(toml::Value::Integer).collect(),
        };
        let c = combinations(&[axis("a", 2), axis("b", 3)]);
        assert_eq!(c.len(), 6);
        assert_eq!(c[0], vec![(0, 0), (1, 0)]);
        assert_eq!(c[1], vec![(0, 0), (1, 1)]);
        assert_eq!(c[5], vec![(0, 1), (1, 2)]);
        assert_eq!(combinations(&[]), vec![Vec::<(usize, usize)>::new()]);
        assert_eq!(product(&[usize::MAX, 2]), None);
    }

    #[test]
    fn seeds_and_scales_name_the_key() {
        let e = |text: &str, scale: &str| {
            parse_scaled(text, "g.toml", scale, &["name", "seeds", "scales"])
                .and_then(|t| seeds_of(&t, "g.toml"))
                .unwrap_err()
                .to_string()
        };
        assert!(e("seeds = [1, 1]", "paper").contains("key 'seeds': a seed is listed twice"));
        assert!(e("seeds = [-1]", "paper").contains("integers ≥ 0"));
        assert!(e("seedz = [1]", "paper").contains("key 'seedz': unknown key"));
        assert!(e("seeds = [1]", "huge").contains("no scale 'huge'"));
        let t = parse_scaled(
            "seeds = [1]\n[scales.small]\nseeds = [2, 3]\n",
            "g.toml",
            "small",
            &["seeds", "scales"],
        )
        .unwrap();
        assert_eq!(seeds_of(&t, "g.toml").unwrap(), vec![2, 3]);
    }
}
